//! [`QpSolver`] backed by Clarabel (interior point, pure Rust). The reference solver and test
//! oracle for every faster dedicated solver.

use super::{FilterQp, QpSolution, QpSolver, QpStatus};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};

/// Clarabel with tight tolerances; builds the problem afresh on every call.
#[derive(Debug, Clone)]
pub struct ClarabelSolver {
    /// Clarabel's settings (default here: silent, `tol_gap_abs = tol_gap_rel = tol_feas = 1e-10`).
    pub settings: DefaultSettings<f64>,
}

impl Default for ClarabelSolver {
    fn default() -> Self {
        let settings = DefaultSettings {
            verbose: false,
            tol_gap_abs: 1e-10,
            tol_gap_rel: 1e-10,
            tol_feas: 1e-10,
            tol_ktratio: 1e-8,
            max_iter: 200,
            ..DefaultSettings::default()
        };
        Self { settings }
    }
}

impl ClarabelSolver {
    /// Its name in reports.
    pub const NAME: &'static str = "clarabel";
}

impl QpSolver for ClarabelSolver {
    fn name(&self) -> &'static str {
        Self::NAME
    }

    fn solve(&mut self, qp: &FilterQp, out: &mut QpSolution) -> QpStatus {
        let n = qp.vars();
        let m_rows = qp.rows.len();
        // P = diag(w) (upper triangle), q = −w∘x̂.
        let p = CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), qp.weights.clone());
        let q: Vec<f64> = qp.weights.iter().zip(&qp.target).map(|(w, t)| -w * t).collect();

        // Constraint rows: G (row k), then +x_i ≤ hi_i and −x_i ≤ −lo_i for finite bounds.
        let mut triplets: Vec<(usize, usize, f64)> = Vec::new();
        let mut b = Vec::with_capacity(m_rows);
        for k in 0..m_rows {
            for (c, v) in qp.rows.row(k) {
                triplets.push((k, c, v));
            }
            b.push(qp.rhs[k]);
        }
        let mut upper_row = vec![usize::MAX; n];
        let mut lower_row = vec![usize::MAX; n];
        for i in 0..n {
            if qp.upper[i].is_finite() {
                upper_row[i] = b.len();
                triplets.push((b.len(), i, 1.0));
                b.push(qp.upper[i]);
            }
            if qp.lower[i].is_finite() {
                lower_row[i] = b.len();
                triplets.push((b.len(), i, -1.0));
                b.push(-qp.lower[i]);
            }
        }
        let m = b.len();
        let a = csc_from_triplets(m, n, &mut triplets);
        let cones = if m > 0 { vec![NonnegativeConeT(m)] } else { vec![] };

        out.x.resize(n, 0.0);
        out.row_mult.clear();
        out.row_mult.resize(m_rows, 0.0);
        out.lower_mult.clear();
        out.lower_mult.resize(n, 0.0);
        out.upper_mult.clear();
        out.upper_mult.resize(n, 0.0);

        let Ok(mut solver) = DefaultSolver::new(&p, &q, &a, &b, &cones, self.settings.clone()) else {
            return QpStatus::Failed;
        };
        solver.solve();
        let sol = &solver.solution;
        out.iterations = sol.iterations as usize;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                out.x.copy_from_slice(&sol.x);
                out.row_mult.copy_from_slice(&sol.z[..m_rows]);
                for i in 0..n {
                    if upper_row[i] != usize::MAX {
                        out.upper_mult[i] = sol.z[upper_row[i]];
                    }
                    if lower_row[i] != usize::MAX {
                        out.lower_mult[i] = sol.z[lower_row[i]];
                    }
                }
                QpStatus::Solved
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => QpStatus::Infeasible,
            _ => QpStatus::Failed,
        }
    }
}

/// Column-compressed matrix from (row, col, value) triplets; duplicates are summed.
fn csc_from_triplets(m: usize, n: usize, t: &mut [(usize, usize, f64)]) -> CscMatrix<f64> {
    t.sort_by_key(|&(r, c, _)| (c, r));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(t.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(t.len());
    let mut last: Option<(usize, usize)> = None;
    for &(r, c, v) in t.iter() {
        if last == Some((r, c)) {
            *nzval.last_mut().expect("a previous entry exists") += v;
            continue;
        }
        rowval.push(r);
        nzval.push(v);
        colptr[c + 1] += 1;
        last = Some((r, c));
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}
