//! The safety filter's quadratic programs and the solvers behind a small trait (model §7).
//!
//! Every filter QP has the form
//!
//! ```text
//!   minimise   ½ Σ_k w_k (x_k − x̂_k)²
//!   subject to G x ≤ h            (sparse rows: CBF constraints)
//!              lo ≤ x ≤ hi         (optional per-variable bounds: acceleration box, slack ≥ 0)
//! ```
//!
//! with positive diagonal weights `w` (1 for accelerations; a large weight for a slack).
//! A solver only sees this data, so the filter never depends on which one runs.

mod clarabel_backend;
mod dual_active_set;

pub use clarabel_backend::ClarabelSolver;
pub use dual_active_set::DualActiveSetSolver;

/// Sparse rows of G in compressed-row form.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SparseRows {
    /// Row k occupies `cols[offsets[k]..offsets[k+1]]` and the same range of `vals`.
    pub offsets: Vec<usize>,
    /// Column (variable) index of each entry.
    pub cols: Vec<usize>,
    /// Value of each entry.
    pub vals: Vec<f64>,
}

impl SparseRows {
    /// No rows.
    pub fn new() -> Self {
        Self { offsets: vec![0], cols: Vec::new(), vals: Vec::new() }
    }

    /// Removes every row, keeping the allocations.
    pub fn clear(&mut self) {
        self.offsets.clear();
        self.offsets.push(0);
        self.cols.clear();
        self.vals.clear();
    }

    /// Appends a row given as (column, value) pairs.
    pub fn push_row(&mut self, entries: impl IntoIterator<Item = (usize, f64)>) {
        for (c, v) in entries {
            self.cols.push(c);
            self.vals.push(v);
        }
        self.offsets.push(self.cols.len());
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Entries of row k as (column, value).
    pub fn row(&self, k: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.offsets[k]..self.offsets[k + 1];
        self.cols[r.clone()].iter().copied().zip(self.vals[r].iter().copied())
    }

    /// g_kᵀ x.
    pub fn dot(&self, k: usize, x: &[f64]) -> f64 {
        self.row(k).map(|(c, v)| v * x[c]).sum()
    }
}

/// One filter QP (see the module docs for the problem it states).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilterQp {
    /// The unfiltered point x̂ (for accelerations: the protocol input û, m/s²).
    pub target: Vec<f64>,
    /// Positive diagonal weights w (dimensionless).
    pub weights: Vec<f64>,
    /// Constraint rows G.
    pub rows: SparseRows,
    /// Right-hand sides h, one per row.
    pub rhs: Vec<f64>,
    /// Per-variable lower bounds (−∞ for none).
    pub lower: Vec<f64>,
    /// Per-variable upper bounds (+∞ for none).
    pub upper: Vec<f64>,
}

impl FilterQp {
    /// An unconstrained problem with unit weights around `target`.
    pub fn new(target: Vec<f64>) -> Self {
        let n = target.len();
        Self {
            target,
            weights: vec![1.0; n],
            rows: SparseRows::new(),
            rhs: Vec::new(),
            lower: vec![f64::NEG_INFINITY; n],
            upper: vec![f64::INFINITY; n],
        }
    }

    /// Number of variables.
    pub fn vars(&self) -> usize {
        self.target.len()
    }

    /// Whether any variable has a finite bound.
    pub fn has_bounds(&self) -> bool {
        self.lower.iter().any(|v| v.is_finite()) || self.upper.iter().any(|v| v.is_finite())
    }

    /// Largest violation of any row or bound at `x` (0 when feasible).
    pub fn max_violation(&self, x: &[f64]) -> f64 {
        let mut worst: f64 = 0.0;
        for k in 0..self.rows.len() {
            worst = worst.max(self.rows.dot(k, x) - self.rhs[k]);
        }
        for (i, &xi) in x.iter().enumerate() {
            worst = worst.max(self.lower[i] - xi).max(xi - self.upper[i]);
        }
        worst
    }

    /// Objective ½ Σ w (x − x̂)².
    pub fn objective(&self, x: &[f64]) -> f64 {
        0.5 * x.iter().zip(&self.target).zip(&self.weights).map(|((a, b), w)| w * (a - b) * (a - b)).sum::<f64>()
    }

    /// KKT residuals of a candidate primal–dual pair: `(stationarity, primal, dual, complementarity)`,
    /// each an ∞-norm. `row_mult` are the multipliers of G x ≤ h; `lower_mult`, `upper_mult`
    /// those of the bounds (all ≥ 0 at a KKT point).
    pub fn kkt_residuals(&self, x: &[f64], row_mult: &[f64], lower_mult: &[f64], upper_mult: &[f64]) -> [f64; 4] {
        let n = self.vars();
        let mut grad: Vec<f64> = (0..n).map(|i| self.weights[i] * (x[i] - self.target[i])).collect();
        for (k, &m) in row_mult.iter().enumerate() {
            for (c, v) in self.rows.row(k) {
                grad[c] += m * v;
            }
        }
        for i in 0..n {
            grad[i] += upper_mult[i] - lower_mult[i];
        }
        let stat = grad.iter().fold(0.0f64, |a, g| a.max(g.abs()));
        let primal = self.max_violation(x);
        let dual = row_mult.iter().chain(lower_mult).chain(upper_mult).fold(0.0f64, |a, &m| a.max(-m));
        let mut comp: f64 = 0.0;
        for (k, &m) in row_mult.iter().enumerate() {
            comp = comp.max((m * (self.rhs[k] - self.rows.dot(k, x))).abs());
        }
        for i in 0..n {
            if self.lower[i].is_finite() {
                comp = comp.max((lower_mult[i] * (x[i] - self.lower[i])).abs());
            }
            if self.upper[i].is_finite() {
                comp = comp.max((upper_mult[i] * (self.upper[i] - x[i])).abs());
            }
        }
        [stat, primal, dual, comp]
    }
}

/// How a solve ended. Infeasibility is an outcome, not an error (the filter relaxes and counts it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// An optimal point was found.
    Solved,
    /// The constraints admit no point.
    Infeasible,
    /// The solver stopped without an answer (iteration limit, numerical trouble).
    Failed,
}

/// A solver's answer, reused across steps to avoid allocation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct QpSolution {
    /// The minimiser (meaningful when `Solved`).
    pub x: Vec<f64>,
    /// Multipliers of the rows G x ≤ h (≥ 0).
    pub row_mult: Vec<f64>,
    /// Multipliers of the lower bounds (≥ 0).
    pub lower_mult: Vec<f64>,
    /// Multipliers of the upper bounds (≥ 0).
    pub upper_mult: Vec<f64>,
    /// Solver iterations used.
    pub iterations: usize,
}

impl QpSolution {
    /// Rows whose multiplier exceeds `tol`, i.e. the binding constraints.
    pub fn active_rows(&self, tol: f64) -> impl Iterator<Item = usize> + '_ {
        self.row_mult.iter().enumerate().filter(move |(_, &m)| m > tol).map(|(k, _)| k)
    }
}

/// A solver for [`FilterQp`]. Implementations may keep warm-start state between calls.
pub trait QpSolver: Send {
    /// A short name for reports ("clarabel", "dual-active-set").
    fn name(&self) -> &'static str;
    /// Solves `qp`, writing the answer into `out` (resized as needed).
    fn solve(&mut self, qp: &FilterQp, out: &mut QpSolution) -> QpStatus;
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A QP with a closed form: projecting x̂ onto one half-space gᵀx ≤ h gives
    /// x = x̂ − max(0, gᵀx̂ − h)/‖g‖² · g, with multiplier max(0, gᵀx̂ − h)/‖g‖².
    pub(crate) fn check_halfspace_projection(solver: &mut dyn QpSolver) {
        let target = vec![1.0, 2.0, -0.5];
        let g = [1.0, -1.0, 2.0];
        for h in [-3.0, -1.0, 0.0, 5.0] {
            let mut qp = FilterQp::new(target.clone());
            qp.rows.push_row(g.iter().copied().enumerate());
            qp.rhs.push(h);
            let mut sol = QpSolution::default();
            assert_eq!(solver.solve(&qp, &mut sol), QpStatus::Solved);
            let gx: f64 = g.iter().zip(&target).map(|(a, b)| a * b).sum();
            let lam = (gx - h).max(0.0) / 6.0;
            for i in 0..3 {
                assert!((sol.x[i] - (target[i] - lam * g[i])).abs() < 1e-7, "h={h} x={:?}", sol.x);
            }
            assert!((sol.row_mult[0] - lam).abs() < 1e-6);
        }
    }

    /// Box-clipping closed form and a detected infeasibility.
    pub(crate) fn check_box_and_infeasible(solver: &mut dyn QpSolver) {
        let mut qp = FilterQp::new(vec![3.0, -4.0, 0.2]);
        qp.lower = vec![-1.0; 3];
        qp.upper = vec![1.0; 3];
        let mut sol = QpSolution::default();
        assert_eq!(solver.solve(&qp, &mut sol), QpStatus::Solved);
        for (x, e) in sol.x.iter().zip([1.0, -1.0, 0.2]) {
            assert!((x - e).abs() < 1e-7);
        }
        // x0 ≥ 2 contradicts x0 ≤ 1.
        qp.rows.push_row([(0, -1.0)]);
        qp.rhs.push(-2.0);
        assert_eq!(solver.solve(&qp, &mut sol), QpStatus::Infeasible);
    }

    #[test]
    fn clarabel_halfspace_projection() {
        check_halfspace_projection(&mut ClarabelSolver::default());
    }

    #[test]
    fn clarabel_box_and_infeasible() {
        check_box_and_infeasible(&mut ClarabelSolver::default());
    }

    #[test]
    fn clarabel_satisfies_kkt_on_two_rows() {
        let mut qp = FilterQp::new(vec![0.0, 0.0]);
        qp.weights = vec![1.0, 4.0];
        qp.rows.push_row([(0, -1.0), (1, -1.0)]);
        qp.rhs.push(-1.0);
        qp.rows.push_row([(0, 1.0)]);
        qp.rhs.push(0.5);
        let mut sol = QpSolution::default();
        assert_eq!(ClarabelSolver::default().solve(&qp, &mut sol), QpStatus::Solved);
        // With only the first row, x = λ(1/w1, 1/w2) and x0 + x1 = 1 give x0 = 0.8 > 0.5,
        // so the second row binds too.
        let r = qp.kkt_residuals(&sol.x, &sol.row_mult, &sol.lower_mult, &sol.upper_mult);
        assert!(r.iter().all(|v| *v < 1e-7), "{r:?}");
        // Both bind: x = (0.5, 0.5), λ1 = w2·x1 = 2, λ2 = λ1 − w1·x0 = 1.5.
        assert!((sol.x[0] - 0.5).abs() < 1e-7 && (sol.x[1] - 0.5).abs() < 1e-7);
        assert!((sol.row_mult[0] - 2.0).abs() < 1e-6 && (sol.row_mult[1] - 1.5).abs() < 1e-6);
    }
}
