//! A dedicated [`QpSolver`] for the filter QP: the Goldfarb–Idnani dual active-set method
//! specialised to a diagonal Hessian.
//!
//! # Method
//!
//! Scaling the variables by √w (y_k = √w_k · x_k) turns the objective into ½‖y − ŷ‖², so the
//! Hessian is the identity and the unconstrained minimiser is ŷ. Every row and every finite
//! bound becomes a constraint n_c·y ≤ b_c with n_c = g_c / √w (a bound x_i ≤ hi_i has the single
//! entry 1/√w_i, a bound x_i ≥ lo_i the entry −1/√w_i and b_c = −lo_i); the multipliers of the
//! scaled problem are those of the original one. With unit weights the scaled rows are the
//! caller's and are read in place.
//!
//! Goldfarb–Idnani keeps a *dual feasible* pair: an active set A with multipliers λ_A ≥ 0 and
//! y = ŷ − N_A λ_A with N_Aᵀ y = b_A. Each major step picks the most violated constraint p
//! (largest violation over ‖n_p‖) and raises its multiplier along
//!
//! ```text
//!   z = (I − Q₁Q₁ᵀ) n_p          primal direction: y ← y − t z
//!   r = R⁻¹ Q₁ᵀ n_p              dual direction:   λ_A ← λ_A − t r,  λ_p ← λ_p + t
//! ```
//!
//! where N_A = Q₁R is a thin QR factorisation. The full step t₂ = s_p/‖z‖² makes p tight and p
//! joins A; if some λ_j reaches zero first (the partial step t₁ = min_{r_j>0} λ_j/r_j), j leaves A
//! and the step is repeated. When n_p depends linearly on the active normals (z = 0) only the
//! dual step is possible, so a dependent row never enters A — duplicate or parallel rows, and
//! more binding rows than variables, are handled by construction. When z = 0 and no r_j is
//! positive the dual is unbounded along a ray: the constraints are infeasible.
//!
//! The factorisation is kept as explicit Q₁ (n × |A|) and upper-triangular R, updated in O(n·|A|)
//! per step: a new column by classical Gram–Schmidt with DGKS re-orthogonalisation, a removed
//! column by Givens rotations on R and Q₁. There is no n × n work, so the cost scales with the
//! active set rather than with the number of variables.
//!
//! # Numerics
//!
//! - A row is violated when n·y − b > 10⁻¹² (1 + |b| + Σ_k |n_k y_k|): relative to the size of
//!   the terms summed. x̂ is returned at once (zero multipliers, nothing factorised) when it
//!   passes that test for every row and bound.
//! - n_p counts as dependent on the active normals when ‖z‖ ≤ 10⁻¹⁰ ‖n_p‖, and r_j as positive
//!   when r_j ‖n_j‖ > 10⁻¹² ‖n_p‖.
//! - The iterate moves along directions computed afresh each step, so a few steps accumulate no
//!   visible error. A solve of at least `POLISH_AFTER` steps ends by recomputing (y, λ) from the
//!   active set's factorisation with one step of iterative refinement (which also removes the
//!   cancellation in y = ŷ − Nλ when multipliers are large), then re-checks feasibility.
//! - The violation scan skips rows that provably cannot have become violated since they were
//!   last evaluated (slack > ‖n‖₂ × distance travelled by y since then).
//! - Each step (add or drop) counts as an iteration; past the cap (default 100 + 10 × number of
//!   constraints) the solve returns `Failed`.
//!
//! # Warm start
//!
//! The active set of the previous solve is kept. When the next problem has the same number of
//! variables, those constraints (still in range, still finite) are factorised first, the
//! equality-constrained minimiser and its multipliers are computed, constraints with negative
//! multipliers are dropped one by one, and Goldfarb–Idnani continues from that dual feasible
//! point. The optimum of a strictly convex QP is unique, so this changes only the work; any
//! outcome other than `Solved` from a warm start is discarded and the problem is re-solved cold,
//! so the reported status is always the cold one.
//!
//! # Allocation
//!
//! All scratch lives in the solver and is reused: after the first solve of a given size (and
//! number of rows and nonzeros) no allocation happens.

use super::{FilterQp, QpSolution, QpSolver, QpStatus, SparseRows};

/// A row (or bound) is violated when n·y − b exceeds this times 1 + |b| + Σ|n_k y_k|, i.e.
/// relative to the size of the terms summed (a few hundred ulps of them).
const FEAS_TOL: f64 = 1e-12;
/// A solve that took at least this many steps ends by recomputing (y, λ) from its active set.
const POLISH_AFTER: usize = 6;
/// A constraint normal is taken as linearly dependent on the active ones when the part of it
/// orthogonal to them is below this fraction of its norm.
const DEP_TOL: f64 = 1e-10;
/// A component r_j of the dual direction counts as positive when r_j‖n_j‖ exceeds this fraction
/// of ‖n_p‖ (r is dimensionless after that scaling).
const POS_TOL: f64 = 1e-12;

/// A constraint by identity, independent of the numbering of one problem (for warm starts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Con {
    Row(usize),
    Upper(usize),
    Lower(usize),
}

/// The scaled problem. Constraint c is row c for c < m, the upper bound of variable c − m for
/// m ≤ c < m + n and the lower bound of variable c − m − n for m + n ≤ c < m + 2n.
#[derive(Debug, Clone, Default)]
struct Data {
    n: usize,
    m: usize,
    /// The weights that `sw` and `inv_sw` were computed from.
    weights: Vec<f64>,
    /// √w.
    sw: Vec<f64>,
    /// 1/√w.
    inv_sw: Vec<f64>,
    /// Every weight is 1: the scaled rows are the caller's, read in place (no copy).
    unit: bool,
    /// The rows' scaled values (the caller's times 1/√w of their column) at the rows' offsets;
    /// empty with unit weights.
    ent: Vec<f64>,
    /// The bound normals' single entries: column `bcol[j]`, value `bval[j]`, with (i, 1/√w_i) for
    /// each upper bound, then (i, −1/√w_i) for each lower bound (kept while the weights do not
    /// change).
    bcol: Vec<usize>,
    bval: Vec<f64>,
    /// Euclidean norm of every scaled row.
    nrm: Vec<f64>,
    /// Scratch of n zeros.
    acc: Vec<f64>,
    /// Per column, the last value of `stamp` whose row named it (finds repeated columns).
    mark: Vec<u64>,
    /// Counts rows over all solves, so `mark` never needs clearing.
    stamp: u64,
    /// Number of finite bounds.
    finite_bounds: usize,
    /// √w ∘ x̂.
    yhat: Vec<f64>,
    /// Variables with a finite bound.
    bounded: Vec<usize>,
}

/// The scaled problem together with the caller's data.
#[derive(Clone, Copy)]
struct Prob<'a> {
    qp: &'a FilterQp,
    rows: &'a SparseRows,
    /// The rows' scaled values (the caller's with unit weights, else `d.ent`).
    vals: &'a [f64],
    d: &'a Data,
}

impl<'a> Prob<'a> {
    /// The columns and scaled values of constraint c's normal.
    #[inline(always)]
    fn normal(&self, c: usize) -> (&'a [usize], &'a [f64]) {
        let m = self.d.m;
        if c < m {
            let r = self.rows.offsets[c]..self.rows.offsets[c + 1];
            (&self.rows.cols[r.clone()], &self.vals[r])
        } else {
            (&self.d.bcol[c - m..c - m + 1], &self.d.bval[c - m..c - m + 1])
        }
    }

    /// Right-hand side b_c (±∞ for an absent bound).
    #[inline(always)]
    fn b(&self, c: usize) -> f64 {
        let (m, n) = (self.d.m, self.d.n);
        if c < m {
            self.qp.rhs[c]
        } else if c < m + n {
            self.qp.upper[c - m]
        } else {
            -self.qp.lower[c - m - n]
        }
    }

    /// ‖n_c‖₂.
    #[inline(always)]
    fn nrm(&self, c: usize) -> f64 {
        let (m, n) = (self.d.m, self.d.n);
        if c < m {
            self.d.nrm[c]
        } else if c < m + n {
            self.d.inv_sw[c - m]
        } else {
            self.d.inv_sw[c - m - n]
        }
    }

    /// n_c · y.
    #[inline(always)]
    fn dot(&self, c: usize, y: &[f64]) -> f64 {
        let (cols, vals) = self.normal(c);
        cols.iter().zip(vals).map(|(&i, v)| v * y[i]).sum()
    }

    /// Largest ℓ1 norm of a scaled normal with a finite right-hand side (only needed after a long
    /// solve, so computed then rather than per solve).
    fn max_nrm1(&self) -> f64 {
        let (m, d) = (self.d.m, self.d);
        let mut worst = d.bounded.iter().fold(0.0f64, |a, &i| a.max(d.inv_sw[i]));
        for k in 0..m {
            if self.qp.rhs[k].is_finite() {
                worst = worst.max(self.normal(k).1.iter().map(|v| v.abs()).sum::<f64>());
            }
        }
        worst
    }
}

/// The active set, its factorisation and the iterate.
#[derive(Debug, Clone, Default)]
struct Work {
    n: usize,
    /// Scaled iterate.
    y: Vec<f64>,
    /// Part of the entering normal orthogonal to the active normals.
    z: Vec<f64>,
    /// Q₁ᵀ n_p.
    d1: Vec<f64>,
    /// R⁻¹ Q₁ᵀ n_p.
    r: Vec<f64>,
    /// Scratch of length n.
    tmp: Vec<f64>,
    /// Q₁, column-major with stride n (column j at j·n).
    q1: Vec<f64>,
    /// R, column-major with stride n (R[i, j] at j·n + i), upper triangular, positive diagonal.
    rr: Vec<f64>,
    /// Active constraints in factorisation order.
    active: Vec<usize>,
    /// Their multipliers.
    lam: Vec<f64>,
    /// Membership flags over all m + 2n constraints.
    is_active: Vec<bool>,
    /// Σ ‖Δy‖₂ over every change of y since `reset` (a clock for `slack`).
    travel: f64,
    /// Per row: its slack b − n·y when last evaluated exactly (−∞: never), …
    slack: Vec<f64>,
    /// … and `travel` at that moment. Since |n·Δy| ≤ ‖n‖₂‖Δy‖₂, a row with
    /// slack − ‖n‖·(travel − seen) > 0 is still satisfied and the scan skips it.
    seen: Vec<f64>,
    /// Steps taken (adds, drops, warm-start factorisation work) in this solve.
    iters: usize,
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[inline]
fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

impl Work {
    /// Empty active set, y = ŷ.
    fn reset(&mut self, d: &Data) {
        let n = d.n;
        self.n = n;
        self.y.clear();
        self.y.extend_from_slice(&d.yhat);
        self.z.resize(n, 0.0);
        self.d1.resize(n, 0.0);
        self.r.resize(n, 0.0);
        self.tmp.resize(n, 0.0);
        self.q1.resize(n * n, 0.0);
        self.rr.resize(n * n, 0.0);
        self.active.clear();
        self.active.reserve(n);
        self.lam.clear();
        self.lam.reserve(n);
        self.is_active.clear();
        self.is_active.resize(d.m + 2 * n, false);
        self.travel = 0.0;
        self.slack.clear();
        self.slack.resize(d.m, f64::NEG_INFINITY);
        self.seen.clear();
        self.seen.resize(d.m, 0.0);
    }

    /// Splits n_c against the active normals: d1 = Q₁ᵀ n_c and z = n_c − Q₁ d1, re-orthogonalised
    /// (DGKS) when cancellation is large. Returns ‖z‖.
    fn project(&mut self, p: &Prob, c: usize) -> f64 {
        let n = self.n;
        let q = self.active.len();
        let (cols, vals) = p.normal(c);
        // Disjoint borrows of the fields, so the compiler keeps their pointers in registers.
        let Work { z, d1, tmp, q1, .. } = self;
        let z = &mut z[..n];
        z.fill(0.0);
        for (&i, &v) in cols.iter().zip(vals) {
            z[i] += v;
        }
        if q == 0 {
            return dot(z, z).sqrt();
        }
        // q ≥ 1 implies n ≥ 1; `max(1)` only spares `chunks_exact` a zero size.
        let (q1, d1, tmp) = (&q1[..q * n], &mut d1[..q], &mut tmp[..q]);
        for (dj, col) in d1.iter_mut().zip(q1.chunks_exact(n.max(1))) {
            *dj = cols.iter().zip(vals).map(|(&i, v)| v * col[i]).sum();
        }
        for (&dj, col) in d1.iter().zip(q1.chunks_exact(n.max(1))) {
            axpy(-dj, col, z);
        }
        let mut before = p.nrm(c);
        let mut zn = dot(z, z).sqrt();
        for _ in 0..2 {
            if zn == 0.0 || zn > std::f64::consts::FRAC_1_SQRT_2 * before {
                break;
            }
            for ((t, dj), col) in tmp.iter_mut().zip(d1.iter_mut()).zip(q1.chunks_exact(n.max(1))) {
                let cj = dot(col, z);
                *t = cj;
                *dj += cj;
            }
            for (&t, col) in tmp.iter().zip(q1.chunks_exact(n.max(1))) {
                axpy(-t, col, z);
            }
            before = zn;
            zn = dot(z, z).sqrt();
        }
        zn
    }

    /// r = R⁻¹ d1.
    fn solve_r(&mut self) {
        let (n, q) = (self.n, self.active.len());
        self.r[..q].copy_from_slice(&self.d1[..q]);
        Self::solve_r_in_place(&self.rr, n, q, &mut self.r);
    }

    /// Appends constraint c (whose `project` left d1, z and ‖z‖ = zn > 0) with multiplier `lam`.
    fn add(&mut self, c: usize, zn: f64, lam: f64) {
        let (n, q) = (self.n, self.active.len());
        let inv = 1.0 / zn;
        for (qi, zi) in self.q1[q * n..q * n + n].iter_mut().zip(&self.z[..n]) {
            *qi = zi * inv;
        }
        let col = &mut self.rr[q * n..q * n + q + 1];
        col[..q].copy_from_slice(&self.d1[..q]);
        col[q] = zn;
        self.active.push(c);
        self.lam.push(lam);
        self.is_active[c] = true;
    }

    /// Removes the l-th active constraint and restores the triangular factor by Givens rotations.
    fn drop_active(&mut self, l: usize) {
        let (n, q) = (self.n, self.active.len());
        self.is_active[self.active[l]] = false;
        self.active.remove(l);
        self.lam.remove(l);
        let rr = &mut self.rr;
        // Column k of the new R is column k + 1 of the old one (rows 0..=k+1).
        for k in l..q - 1 {
            rr.copy_within((k + 1) * n..(k + 1) * n + k + 2, k * n);
        }
        for j in l..q - 1 {
            let a = rr[j * n + j];
            let b = rr[j * n + j + 1];
            let rho = (a * a + b * b).sqrt();
            if rho == 0.0 {
                continue;
            }
            let (c, s) = (a / rho, b / rho);
            rr[j * n + j] = rho;
            rr[j * n + j + 1] = 0.0;
            for k in j + 1..q - 1 {
                let (x, w) = (rr[k * n + j], rr[k * n + j + 1]);
                rr[k * n + j] = c * x + s * w;
                rr[k * n + j + 1] = c * w - s * x;
            }
            let (left, right) = self.q1.split_at_mut((j + 1) * n);
            for (x, w) in left[j * n..].iter_mut().zip(&mut right[..n]) {
                let (xv, wv) = (*x, *w);
                *x = c * xv + s * wv;
                *w = c * wv - s * xv;
            }
        }
    }

    /// v ← R⁻ᵀ v on the first q entries (forward substitution; Rᵀ is lower triangular).
    fn solve_rt_in_place(rr: &[f64], n: usize, q: usize, v: &mut [f64]) {
        for j in 0..q {
            let col = &rr[j * n..j * n + j + 1];
            v[j] = (v[j] - dot(&col[..j], &v[..j])) / col[j];
        }
    }

    /// v ← R⁻¹ v on the first q entries (column-oriented back substitution).
    fn solve_r_in_place(rr: &[f64], n: usize, q: usize, v: &mut [f64]) {
        for k in (0..q).rev() {
            let col = &rr[k * n..k * n + k + 1];
            v[k] /= col[k];
            let vk = v[k];
            for j in 0..k {
                v[j] -= col[j] * vk;
            }
        }
    }

    /// Recomputes the equality-constrained minimiser of the active set from scratch,
    /// R λ = Q₁ᵀ ŷ − R⁻ᵀ b_A and y = ŷ − N_A λ, then refines once: with large multipliers
    /// (a heavy slack weight) y = ŷ − N_A λ cancels digits, and the step y ← y + N_A δ,
    /// λ ← λ − δ with RᵀR δ = b_A − N_Aᵀ y brings the active rows back to rounding level.
    /// Returns false on non-finite values.
    fn polish(&mut self, p: &Prob) -> bool {
        let (n, q) = (self.n, self.active.len());
        let Work { y, tmp, q1, rr, active, lam, .. } = self;
        let (active, tmp, lam, yhat) = (&active[..q], &mut tmp[..q], &mut lam[..q], &p.d.yhat[..n]);
        for (t, &c) in tmp.iter_mut().zip(active) {
            *t = p.b(c);
        }
        Self::solve_rt_in_place(rr, n, q, tmp);
        for ((l, &t), col) in lam.iter_mut().zip(tmp.iter()).zip(q1.chunks_exact(n.max(1))) {
            *l = dot(col, yhat) - t;
        }
        Self::solve_r_in_place(rr, n, q, lam);
        let y = &mut y[..n];
        y.copy_from_slice(yhat);
        for (&c, &lj) in active.iter().zip(lam.iter()) {
            let (cols, vals) = p.normal(c);
            for (&i, &v) in cols.iter().zip(vals) {
                y[i] -= lj * v;
            }
        }
        for (t, &c) in tmp.iter_mut().zip(active) {
            *t = p.b(c) - p.dot(c, y);
        }
        Self::solve_rt_in_place(rr, n, q, tmp);
        Self::solve_r_in_place(rr, n, q, tmp);
        for ((&c, l), &dj) in active.iter().zip(lam.iter_mut()).zip(tmp.iter()) {
            *l -= dj;
            let (cols, vals) = p.normal(c);
            for (&i, &v) in cols.iter().zip(vals) {
                y[i] += dj * v;
            }
        }
        // Any NaN or infinity makes the sum non-finite.
        (lam.iter().sum::<f64>() + y.iter().sum::<f64>()).is_finite()
    }

    /// The inactive constraint with the largest violation per unit normal, if any is violated.
    /// Rows that cannot have become violated since their last exact evaluation are skipped.
    fn most_violated(&mut self, p: &Prob) -> Option<usize> {
        let d = p.d;
        let (m, n) = (d.m, d.n);
        let y = &self.y[..];
        let mut best = None;
        let mut best_ratio = 0.0;
        // Slices of known length m: no bounds checks per row.
        let travel = self.travel;
        let (offsets, rhs, nrm) = (&p.rows.offsets[..=m], &p.qp.rhs[..m], &d.nrm[..m]);
        let (is_active, slack, seen) = (&self.is_active[..m], &mut self.slack[..m], &mut self.seen[..m]);
        for c in 0..m {
            if is_active[c] || slack[c] - nrm[c] * (travel - seen[c]) > 0.0 {
                continue;
            }
            let r = offsets[c]..offsets[c + 1];
            let (cols, vals) = (&p.rows.cols[r.clone()], &p.vals[r]);
            let mut s = 0.0;
            for (&i, &v) in cols.iter().zip(vals) {
                s += v * y[i];
            }
            let bc = rhs[c];
            let viol = s - bc;
            slack[c] = -viol;
            seen[c] = travel;
            // The size of the terms matters only for a positive excess (most rows have none).
            if viol > 0.0
                && viol
                    > FEAS_TOL * (1.0 + bc.abs() + cols.iter().zip(vals).map(|(&i, v)| (v * y[i]).abs()).sum::<f64>())
            {
                let ratio = if nrm[c] > 0.0 { viol / nrm[c] } else { f64::INFINITY };
                if ratio > best_ratio {
                    best_ratio = ratio;
                    best = Some(c);
                }
            }
        }
        for &i in &d.bounded {
            let x = y[i] * d.inv_sw[i];
            let (hi, lo) = (p.qp.upper[i], p.qp.lower[i]);
            let (cu, cl) = (m + i, m + n + i);
            if !self.is_active[cu] && x - hi > FEAS_TOL * (1.0 + hi.abs() + x.abs()) {
                let ratio = (x - hi) / d.inv_sw[i];
                if ratio > best_ratio {
                    best_ratio = ratio;
                    best = Some(cu);
                }
            }
            if !self.is_active[cl] && lo - x > FEAS_TOL * (1.0 + lo.abs() + x.abs()) {
                let ratio = (lo - x) / d.inv_sw[i];
                if ratio > best_ratio {
                    best_ratio = ratio;
                    best = Some(cl);
                }
            }
        }
        best
    }

    /// Goldfarb–Idnani from the current dual feasible pair, taking at most `cap` steps.
    /// `polished`: (y, λ) were just recomputed from the active set (no need to again at the end).
    fn run(&mut self, p: &Prob, cap: usize, mut polished: bool) -> QpStatus {
        let start = self.iters;
        let limit = start + cap;
        loop {
            let Some(c) = self.most_violated(p) else {
                // After many steps, recompute (y, λ) from the final active set: the updates
                // accumulate rounding that the fresh solve removes. (After a few the updates are
                // as accurate: y moves along directions computed afresh every step.) If that moved
                // y by δ, no row's value moved by more than δ·max‖n‖₁; when that is a tenth of the
                // tolerance the scan just done still holds (violations ≤ 1.1 × tolerance), else
                // scan again.
                if polished || self.iters - start < POLISH_AFTER {
                    return QpStatus::Solved;
                }
                self.z.copy_from_slice(&self.y);
                if !self.polish(p) {
                    return QpStatus::Failed;
                }
                for l in &mut self.lam {
                    *l = l.max(0.0);
                }
                let (mut moved, mut moved2) = (0.0f64, 0.0);
                for (u, v) in self.y.iter().zip(&self.z) {
                    moved = moved.max((u - v).abs());
                    moved2 += (u - v) * (u - v);
                }
                self.travel += moved2.sqrt();
                if moved * p.max_nrm1() <= 0.1 * FEAS_TOL {
                    return QpStatus::Solved;
                }
                polished = true;
                continue;
            };
            polished = false;
            let nc = p.nrm(c);
            if nc == 0.0 {
                // A violated zero row: 0 ≤ h with h < 0.
                return QpStatus::Infeasible;
            }
            let mut lam_p = 0.0;
            loop {
                self.iters += 1;
                if self.iters > limit {
                    return QpStatus::Failed;
                }
                let zn = self.project(p, c);
                self.solve_r();
                let q = self.active.len();
                let dependent = q == self.n || zn.is_nan() || zn <= DEP_TOL * nc;
                let (mut t1, mut l) = (f64::INFINITY, usize::MAX);
                for j in 0..q {
                    let rj = self.r[j];
                    if rj * p.nrm(self.active[j]) > POS_TOL * nc {
                        let t = self.lam[j] / rj;
                        if t < t1 {
                            t1 = t;
                            l = j;
                        }
                    }
                }
                let s = (p.dot(c, &self.y) - p.b(c)).max(0.0);
                let t2 = if dependent { f64::INFINITY } else { s / (zn * zn) };
                if t1.is_infinite() && t2.is_infinite() {
                    return QpStatus::Infeasible;
                }
                let t = t1.min(t2);
                if !dependent {
                    axpy(-t, &self.z[..self.n], &mut self.y);
                    self.travel += t * zn;
                }
                for j in 0..q {
                    self.lam[j] = (self.lam[j] - t * self.r[j]).max(0.0);
                }
                lam_p += t;
                if t2 <= t1 {
                    self.add(c, zn, lam_p);
                    break;
                }
                self.lam[l] = 0.0;
                self.drop_active(l);
            }
        }
    }

    /// Factorises the constraints of a previous active set that still exist in this problem,
    /// solves for their multipliers and drops negative ones until the pair is dual feasible.
    /// Returns false when nothing usable remains or numbers went bad.
    fn warm(&mut self, p: &Prob, prev: &[Con]) -> bool {
        self.reset(p.d);
        let (m, n) = (p.d.m, p.d.n);
        for &con in prev {
            let c = match con {
                Con::Row(k) if k < m => k,
                Con::Upper(i) if i < n => m + i,
                Con::Lower(i) if i < n => m + n + i,
                _ => continue,
            };
            if self.is_active[c] || !p.b(c).is_finite() || p.nrm(c) == 0.0 || self.active.len() == n {
                continue;
            }
            self.iters += 1;
            let zn = self.project(p, c);
            if zn > DEP_TOL * p.nrm(c) {
                self.add(c, zn, 0.0);
            }
        }
        if self.active.is_empty() {
            return false;
        }
        loop {
            if !self.polish(p) {
                return false;
            }
            let mut worst = (0.0, usize::MAX);
            for (j, &l) in self.lam.iter().enumerate() {
                if l < worst.0 {
                    worst = (l, j);
                }
            }
            if worst.1 == usize::MAX {
                return true;
            }
            self.iters += 1;
            self.drop_active(worst.1);
        }
    }
}

/// Goldfarb–Idnani dual active-set solver for [`FilterQp`] (see the module docs).
///
/// Exact and finite: it returns the QP's optimum (to rounding), its multipliers, or a
/// certificate-backed `Infeasible`. It keeps the previous active set for warm starts and all
/// its scratch between calls.
#[derive(Debug, Clone)]
pub struct DualActiveSetSolver {
    /// Try the previous call's active set first when the variable count is unchanged.
    pub warm_start: bool,
    /// Step limit per solve; `None` means 100 + 10 × (rows + finite bounds).
    pub max_iterations: Option<usize>,
    data: Data,
    work: Work,
    prev: Vec<Con>,
    prev_n: usize,
}

impl Default for DualActiveSetSolver {
    fn default() -> Self {
        Self::new()
    }
}

impl DualActiveSetSolver {
    /// A solver with warm starts on and the default step limit.
    pub fn new() -> Self {
        Self {
            warm_start: true,
            max_iterations: None,
            data: Data::default(),
            work: Work::default(),
            prev: Vec::new(),
            prev_n: usize::MAX,
        }
    }

    /// Forgets the stored active set (the next solve starts cold).
    pub fn reset_warm_start(&mut self) {
        self.prev.clear();
        self.prev_n = usize::MAX;
    }

    /// Fills the scaled problem from `qp` (inputs already validated).
    fn prepare(&mut self, qp: &FilterQp) {
        let d = &mut self.data;
        let (n, m) = (qp.vars(), qp.rows.len());
        d.n = n;
        d.m = m;
        if d.weights != qp.weights {
            // The weights rarely change between steps: keep their square roots.
            d.weights.clear();
            d.weights.extend_from_slice(&qp.weights);
            d.unit = qp.weights.iter().all(|&w| w == 1.0);
            d.sw.clear();
            d.sw.extend(qp.weights.iter().map(|w| w.sqrt()));
            d.inv_sw.clear();
            d.inv_sw.extend(d.sw.iter().map(|s| 1.0 / s));
            d.bcol.clear();
            d.bcol.extend((0..n).chain(0..n));
            d.bval.clear();
            d.bval.extend(d.inv_sw.iter().copied());
            d.bval.extend(d.inv_sw.iter().map(|&s| -s));
        }
        d.yhat.clear();
        d.yhat.extend(qp.target.iter().zip(&d.sw).map(|(t, s)| t * s));
        d.ent.clear();
        if !d.unit {
            d.ent.extend(qp.rows.cols.iter().zip(&qp.rows.vals).map(|(&c, v)| v * d.inv_sw[c]));
        }
        let vals = if d.unit { &qp.rows.vals[..] } else { &d.ent[..] };
        d.nrm.resize(m, 0.0);
        d.acc.resize(n, 0.0);
        d.mark.resize(n, 0);
        // Locals, so that the stores into `mark` need not be assumed to move the other arrays.
        let (acc, mark) = (&mut d.acc[..], &mut d.mark[..]);
        let (offsets, mut stamp) = (&qp.rows.offsets, d.stamp);
        for (k, nrm) in d.nrm.iter_mut().enumerate() {
            let r = offsets[k]..offsets[k + 1];
            let (cols, vals) = (&qp.rows.cols[r.clone()], &vals[r]);
            stamp += 1;
            let (mut s2, mut repeated) = (0.0, false);
            for (&c, &v) in cols.iter().zip(vals) {
                s2 += v * v;
                repeated |= mark[c] == stamp;
                mark[c] = stamp;
            }
            if repeated {
                // ‖n_k‖₂ must be exact (the scan's skipping relies on it) also when a row names a
                // column twice: sum such entries in `acc` (all zero between uses) before squaring.
                s2 = 0.0;
                for (&c, &v) in cols.iter().zip(vals) {
                    acc[c] += v;
                }
                for &c in cols {
                    s2 += acc[c] * acc[c];
                    acc[c] = 0.0;
                }
            }
            *nrm = s2.sqrt();
        }
        d.stamp = stamp;
        d.bounded.clear();
        d.finite_bounds = 0;
        for i in 0..n {
            let (lo, hi) = (qp.lower[i].is_finite(), qp.upper[i].is_finite());
            if lo || hi {
                d.bounded.push(i);
                d.finite_bounds += usize::from(lo) + usize::from(hi);
            }
        }
    }
}

/// Checks shapes and values. `Err(status)` ends the solve at once.
fn validate(qp: &FilterQp) -> Result<(), QpStatus> {
    let n = qp.vars();
    let m = qp.rows.len();
    let r = &qp.rows;
    if qp.weights.len() != n
        || qp.lower.len() != n
        || qp.upper.len() != n
        || qp.rhs.len() != m
        || r.offsets.first() != Some(&0)
        || r.offsets[m] != r.cols.len()
        || r.cols.len() != r.vals.len()
    {
        return Err(QpStatus::Failed);
    }
    // One pass over each array, without branches in the loops (`&`/`|` on bools).
    let (mut ok, mut infeasible) = (true, false);
    for (((&w, &t), &lo), &hi) in qp.weights.iter().zip(&qp.target).zip(&qp.lower).zip(&qp.upper) {
        ok &= (w > 0.0) & w.is_finite() & t.is_finite() & !lo.is_nan() & !hi.is_nan();
        // Bounds that contradict each other.
        infeasible |= (lo > hi) | (lo == f64::INFINITY) | (hi == f64::NEG_INFINITY);
    }
    for (o, &h) in r.offsets.windows(2).zip(&qp.rhs) {
        ok &= (o[0] <= o[1]) & !h.is_nan();
        // A row no point satisfies.
        infeasible |= h == f64::NEG_INFINITY;
    }
    // Separate folds over the columns and the values, which the compiler can vectorise.
    ok &= r.cols.iter().fold(true, |ok, &c| ok & (c < n));
    ok &= r.vals.iter().fold(true, |ok, v| ok & v.is_finite());
    if !ok {
        Err(QpStatus::Failed)
    } else if infeasible {
        Err(QpStatus::Infeasible)
    } else {
        Ok(())
    }
}

/// Whether x̂ satisfies every row and bound (with the solver's feasibility tolerance).
fn target_feasible(qp: &FilterQp) -> bool {
    let x = &qp.target;
    let r = &qp.rows;
    for k in 0..r.len() {
        let (mut s, mut a) = (0.0, 0.0);
        for e in r.offsets[k]..r.offsets[k + 1] {
            let t = r.vals[e] * x[r.cols[e]];
            s += t;
            a += t.abs();
        }
        let h = qp.rhs[k];
        if s - h > FEAS_TOL * (1.0 + h.abs() + a) {
            return false;
        }
    }
    x.iter().zip(qp.lower.iter().zip(&qp.upper)).all(|(&xi, (&lo, &hi))| {
        xi - hi <= FEAS_TOL * (1.0 + hi.abs() + xi.abs()) && lo - xi <= FEAS_TOL * (1.0 + lo.abs() + xi.abs())
    })
}

impl QpSolver for DualActiveSetSolver {
    fn name(&self) -> &'static str {
        "dual-active-set"
    }

    fn solve(&mut self, qp: &FilterQp, out: &mut QpSolution) -> QpStatus {
        let n = qp.vars();
        let m = qp.rows.len();
        out.x.clear();
        out.x.extend_from_slice(&qp.target);
        for v in [&mut out.row_mult, &mut out.lower_mult, &mut out.upper_mult] {
            v.clear();
        }
        out.row_mult.resize(m, 0.0);
        out.lower_mult.resize(n, 0.0);
        out.upper_mult.resize(n, 0.0);
        out.iterations = 0;
        if let Err(status) = validate(qp) {
            return status;
        }
        if target_feasible(qp) {
            self.prev.clear();
            self.prev_n = n;
            return QpStatus::Solved;
        }

        self.prepare(qp);
        let cap = self.max_iterations.unwrap_or(100 + 10 * (m + self.data.finite_bounds));
        let vals = if self.data.unit { &qp.rows.vals[..] } else { &self.data.ent[..] };
        let p = Prob { qp, rows: &qp.rows, vals, d: &self.data };
        let work = &mut self.work;
        work.iters = 0;
        let mut status = None;
        if self.warm_start && self.prev_n == n && !self.prev.is_empty() && work.warm(&p, &self.prev) {
            let s = work.run(&p, cap, true);
            if s == QpStatus::Solved {
                status = Some(s);
            }
        }
        let status = status.unwrap_or_else(|| {
            work.reset(p.d);
            work.run(&p, cap, false)
        });
        out.iterations = work.iters;
        for ((x, y), s) in out.x.iter_mut().zip(&work.y).zip(&self.data.inv_sw) {
            *x = y * s;
        }
        if status != QpStatus::Solved {
            return status;
        }
        self.prev.clear();
        self.prev_n = n;
        for (&c, &l) in work.active.iter().zip(&work.lam) {
            let l = l.max(0.0);
            if c < m {
                out.row_mult[c] = l;
                self.prev.push(Con::Row(c));
            } else if c < m + n {
                out.upper_mult[c - m] = l;
                self.prev.push(Con::Upper(c - m));
            } else {
                out.lower_mult[c - m - n] = l;
                self.prev.push(Con::Lower(c - m - n));
            }
        }
        status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::tests::{check_box_and_infeasible, check_halfspace_projection};
    use crate::qp::{ClarabelSolver, SparseRows};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Clarabel's answer is trusted as an oracle for x only when its own KKT residuals are below
    /// this …
    const ORACLE_KKT: f64 = 1e-9;
    /// … and its expected error, residual / margin, is below this. At a strictly complementary
    /// optimum with margin δ (every constraint has multiplier or slack ≥ δ) an interior point's x
    /// is off by about its complementarity residual over δ; on degenerate instances (a constraint
    /// tight with a zero multiplier) by about the square root of it.
    const ORACLE_ERR: f64 = 1e-7;

    /// min over rows and finite bounds of max(multiplier, slack / ‖g‖) at our solution.
    fn complementarity_margin(qp: &FilterQp, sol: &QpSolution) -> f64 {
        let mut margin = f64::INFINITY;
        for k in 0..qp.rows.len() {
            let norm = qp.rows.row(k).map(|(_, v)| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                let slack = (qp.rhs[k] - qp.rows.dot(k, &sol.x)) / norm;
                margin = margin.min(sol.row_mult[k].max(slack));
            }
        }
        for i in 0..qp.vars() {
            if qp.lower[i].is_finite() {
                margin = margin.min(sol.lower_mult[i].max(sol.x[i] - qp.lower[i]));
            }
            if qp.upper[i].is_finite() {
                margin = margin.min(sol.upper_mult[i].max(qp.upper[i] - sol.x[i]));
            }
        }
        margin
    }

    /// Clarabel with tolerances tighter than its default here, so that it is a fair 1e-6 oracle
    /// on badly scaled instances (a slack weight of 1e3 against rows of size 10).
    fn oracle_solver() -> ClarabelSolver {
        let mut c = ClarabelSolver::default();
        c.settings.tol_gap_abs = 1e-12;
        c.settings.tol_gap_rel = 1e-12;
        c.settings.tol_feas = 1e-12;
        c.settings.tol_ktratio = 1e-10;
        c
    }

    /// How a comparison with Clarabel went (for the callers' statistics).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Oracle {
        /// Same status, and x compared to 1e-6 (or both infeasible).
        Agrees,
        /// Same status; Clarabel's x too inaccurate to compare, objectives compared instead.
        Weak,
        /// Clarabel's status differs but its own answer fails verification: ours stands.
        Wrong,
    }

    /// Solves with ours and with Clarabel and asserts: our status is Clarabel's unless Clarabel's
    /// answer fails its own check (a "solution" that violates the constraints, or a failure where
    /// ours is a verified KKT point); when solved, our KKT residuals ≤ 1e-8 and all multipliers ≥ 0;
    /// ‖x − x_clarabel‖∞ ≤ 1e-6 whenever Clarabel's answer is accurate enough to say so, else our
    /// objective is no worse than Clarabel's (up to what its infeasibility buys).
    fn compare(qp: &FilterQp, ours: &mut DualActiveSetSolver, ctx: &str) -> (QpStatus, QpSolution, Oracle) {
        let mut sol = QpSolution::default();
        let status = ours.solve(qp, &mut sol);
        let mut oracle = QpSolution::default();
        let mut expect = oracle_solver().solve(qp, &mut oracle);
        if expect == QpStatus::Failed {
            // The tight tolerances can be out of reach; Clarabel's defaults then decide.
            expect = ClarabelSolver::default().solve(qp, &mut oracle);
        }
        assert_eq!(sol.row_mult.len(), qp.rows.len());
        assert_eq!((sol.x.len(), sol.lower_mult.len(), sol.upper_mult.len()), (qp.vars(), qp.vars(), qp.vars()));
        assert_ne!(status, QpStatus::Failed, "{ctx}: failed\n{qp:?}");
        let rc = qp.kkt_residuals(&oracle.x, &oracle.row_mult, &oracle.lower_mult, &oracle.upper_mult);
        let mut verdict = Oracle::Agrees;
        if status != expect {
            let clarabel_wrong = match expect {
                QpStatus::Solved => rc[1] > 1e-6,
                QpStatus::Failed => status == QpStatus::Solved,
                QpStatus::Infeasible => false,
            };
            assert!(clarabel_wrong, "{ctx}: ours {status:?}, Clarabel {expect:?} with residuals {rc:?}\n{qp:?}");
            verdict = Oracle::Wrong;
        }
        if status == QpStatus::Solved {
            let r = qp.kkt_residuals(&sol.x, &sol.row_mult, &sol.lower_mult, &sol.upper_mult);
            assert!(r.iter().all(|v| *v <= 1e-8), "{ctx}: KKT residuals {r:?}\n{qp:?}");
            assert!(sol.row_mult.iter().chain(&sol.lower_mult).chain(&sol.upper_mult).all(|m| *m >= 0.0));
            if verdict == Oracle::Wrong {
                return (status, sol, verdict);
            }
            let worst = rc.iter().fold(0.0f64, |a, v| a.max(*v));
            let accurate = worst <= ORACLE_KKT && worst <= ORACLE_ERR * complementarity_margin(qp, &sol);
            let dx = sol.x.iter().zip(&oracle.x).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
            if accurate {
                assert!(dx <= 1e-6, "{ctx}: |x − x_clarabel|∞ = {dx:e}, ours {r:?}, clarabel {rc:?}\n{qp:?}");
            } else {
                // Our point is a KKT point, hence the optimum; Clarabel's may be slightly infeasible,
                // by at most what our multipliers price: f(x_c) ≥ f* − Σ λ*_k (g_k x_c − h_k)⁺.
                verdict = Oracle::Weak;
                let mut price = 0.0;
                for k in 0..qp.rows.len() {
                    price += sol.row_mult[k] * (qp.rows.dot(k, &oracle.x) - qp.rhs[k]).max(0.0);
                }
                for i in 0..qp.vars() {
                    price += sol.lower_mult[i] * (qp.lower[i] - oracle.x[i]).max(0.0);
                    price += sol.upper_mult[i] * (oracle.x[i] - qp.upper[i]).max(0.0);
                }
                let (fo, fc) = (qp.objective(&sol.x), qp.objective(&oracle.x));
                assert!(
                    fo <= fc + price + 1e-10 * (1.0 + fc.abs()),
                    "{ctx}: objective {fo} > Clarabel's {fc} + {price}\n{qp:?}"
                );
            }
        }
        (status, sol, verdict)
    }

    /// A random filter-like QP: rows touching ≤ 6 variables (often pairwise CBF rows between
    /// 3-variable agents; sometimes naming a column twice), built around a feasible anchor with a strictly feasible direction so
    /// the feasible set has an interior; sometimes bounds, sometimes a large slack weight, and,
    /// with `infeasible`, one extra row that a Farkas combination of others contradicts.
    pub(super) fn random_qp(rng: &mut ChaCha8Rng, n: usize, m: usize, infeasible: bool) -> FilterQp {
        let mut qp = FilterQp::new((0..n).map(|_| rng.random_range(-5.0..5.0)).collect());
        if rng.random_bool(0.5) {
            for w in &mut qp.weights {
                *w = rng.random_range(0.2..5.0);
            }
        }
        if rng.random_bool(0.2) {
            qp.weights[n - 1] = 1e3;
        }
        let spread = if rng.random_bool(0.3) { 0.3 } else { 3.0 };
        let x0: Vec<f64> = qp.target.iter().map(|t| t + rng.random_range(-spread..spread)).collect();
        let dir: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let agents = n / 3;
        for _ in 0..m {
            let mut entries: Vec<(usize, f64)> = Vec::new();
            if agents >= 2 && rng.random_bool(0.6) {
                // −2Δpᵀ(u_i − u_j) ≤ b between two agents.
                let i = rng.random_range(0..agents);
                let j = (i + rng.random_range(1..agents)) % agents;
                for a in 0..3 {
                    let dp = rng.random_range(-2.0..2.0);
                    entries.push((3 * i + a, -2.0 * dp));
                    entries.push((3 * j + a, 2.0 * dp));
                }
            } else {
                let k = rng.random_range(1..=n.min(6));
                let mut cols: Vec<usize> = (0..n).collect();
                for t in 0..k {
                    let s = rng.random_range(t..n);
                    cols.swap(t, s);
                    entries.push((cols[t], rng.random_range(-2.0..2.0)));
                }
                if rng.random_bool(0.1) {
                    // A column named twice (its entries add up).
                    entries.push((entries[0].0, rng.random_range(-1.0..1.0)));
                }
            }
            let gx: f64 = entries.iter().map(|&(c, v)| v * x0[c]).sum();
            let gd: f64 = entries.iter().map(|&(c, v)| v * dir[c]).sum();
            let slack = if rng.random_bool(0.2) {
                if gd > 0.0 {
                    for e in &mut entries {
                        e.1 = -e.1;
                    }
                }
                0.0
            } else {
                rng.random_range(0.0..3.0)
            };
            let gx = if slack == 0.0 && gd > 0.0 { -gx } else { gx };
            qp.rows.push_row(entries);
            qp.rhs.push(gx + slack);
        }
        if rng.random_bool(0.3) {
            for (i, &x) in x0.iter().enumerate() {
                if rng.random_bool(0.7) {
                    qp.lower[i] = x - rng.random_range(0.01..2.0);
                }
                if rng.random_bool(0.7) {
                    qp.upper[i] = x + rng.random_range(0.01..2.0);
                }
            }
        }
        if infeasible {
            // Σ μ_k g_k x ≤ Σ μ_k h_k is implied; add −Σ μ_k g_k x ≤ −Σ μ_k h_k − margin.
            let mut g = vec![0.0; n];
            let mut h = 0.0;
            for _ in 0..rng.random_range(1..=3) {
                let k = rng.random_range(0..qp.rows.len());
                let mu = rng.random_range(0.5..2.0);
                for (c, v) in qp.rows.row(k) {
                    g[c] += mu * v;
                }
                h += mu * qp.rhs[k];
            }
            let margin = rng.random_range(0.1..1.0);
            qp.rows.push_row(g.iter().enumerate().filter(|(_, v)| **v != 0.0).map(|(c, v)| (c, -v)));
            qp.rhs.push(-h - margin);
        }
        qp
    }

    #[test]
    fn halfspace_projection() {
        check_halfspace_projection(&mut DualActiveSetSolver::new());
    }

    #[test]
    fn box_and_infeasible() {
        check_box_and_infeasible(&mut DualActiveSetSolver::new());
        let mut cold = DualActiveSetSolver::new();
        cold.warm_start = false;
        check_box_and_infeasible(&mut cold);
    }

    #[test]
    fn two_rows_closed_form() {
        let mut qp = FilterQp::new(vec![0.0, 0.0]);
        qp.weights = vec![1.0, 4.0];
        qp.rows.push_row([(0, -1.0), (1, -1.0)]);
        qp.rhs.push(-1.0);
        qp.rows.push_row([(0, 1.0)]);
        qp.rhs.push(0.5);
        let mut sol = QpSolution::default();
        assert_eq!(DualActiveSetSolver::new().solve(&qp, &mut sol), QpStatus::Solved);
        assert!((sol.x[0] - 0.5).abs() < 1e-12 && (sol.x[1] - 0.5).abs() < 1e-12, "{:?}", sol.x);
        assert!((sol.row_mult[0] - 2.0).abs() < 1e-12 && (sol.row_mult[1] - 1.5).abs() < 1e-12);
    }

    #[test]
    fn feasible_target_exits_early() {
        let mut qp = FilterQp::new(vec![0.1, -0.2, 0.3]);
        qp.rows.push_row([(0, 1.0), (2, 1.0)]);
        qp.rhs.push(1.0);
        qp.lower = vec![-1.0; 3];
        let mut s = DualActiveSetSolver::new();
        let mut sol = QpSolution { row_mult: vec![7.0; 5], ..Default::default() };
        assert_eq!(s.solve(&qp, &mut sol), QpStatus::Solved);
        assert_eq!(sol.x, qp.target);
        assert_eq!(sol.iterations, 0);
        assert_eq!(sol.row_mult, vec![0.0]);
        assert!(sol.lower_mult.iter().chain(&sol.upper_mult).all(|m| *m == 0.0));
        // Nothing was factorised.
        assert!(s.work.q1.is_empty() && s.data.ent.is_empty());
    }

    #[test]
    fn matches_clarabel_on_seeded_random_instances() {
        // SKEIN_QP_TRIALS / SKEIN_QP_SEED widen the search locally; the defaults keep CI fast.
        let trials: usize = std::env::var("SKEIN_QP_TRIALS").ok().and_then(|v| v.parse().ok()).unwrap_or(3000);
        let seed: u64 = std::env::var("SKEIN_QP_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x5ce1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ours = DualActiveSetSolver::new();
        let (mut infeasible, mut active_total, mut weak, mut wrong) = (0, 0, 0, 0);
        for trial in 0..trials {
            let (n, max_rows) = match trial % 4 {
                0 => (3, 50),
                1 | 2 => (15, 40),
                _ => (rng.random_range(1..=12), 40),
            };
            let m = rng.random_range(1..=max_rows);
            let bad = rng.random_bool(0.12);
            let qp = random_qp(&mut rng, n, m, bad);
            // Alternate a persistent (warm-starting across unrelated problems) and a fresh solver.
            let (status, sol, verdict) = if trial % 2 == 0 {
                compare(&qp, &mut ours, &format!("trial {trial}"))
            } else {
                compare(&qp, &mut DualActiveSetSolver::new(), &format!("trial {trial}"))
            };
            if bad {
                assert_eq!(status, QpStatus::Infeasible, "trial {trial}");
            }
            infeasible += usize::from(status == QpStatus::Infeasible);
            active_total += sol.active_rows(1e-9).count();
            weak += usize::from(verdict == Oracle::Weak);
            wrong += usize::from(verdict == Oracle::Wrong);
        }
        println!(
            "{trials} instances: {infeasible} infeasible, {active_total} active rows; Clarabel's x too inexact to \
             compare on {weak}, Clarabel's status wrong on {wrong}"
        );
        assert!(infeasible > trials / 15 && active_total > trials, "{infeasible} infeasible, {active_total} active");
        // Most instances are checked against Clarabel's x, not only through KKT and the objective
        // (about 9% are degenerate by construction: rows tight at the anchor with zero multipliers).
        assert!(weak + wrong < trials / 8, "Clarabel inexact on {weak} and wrong on {wrong} of {trials}");
    }

    fn qp_strategy() -> impl Strategy<Value = FilterQp> {
        (1usize..=7, 0usize..=12).prop_flat_map(|(n, m)| {
            (
                prop::collection::vec(-5.0f64..5.0, n),
                prop::collection::vec(0.1f64..10.0, n),
                prop::collection::vec(-3.0f64..3.0, n),
                prop::collection::vec((prop::collection::vec((0..n, -2.0f64..2.0), 1..=n.min(6)), 0.0f64..2.0), m),
                prop::collection::vec(prop::option::of((0.0f64..2.0, 0.0f64..2.0)), n),
            )
                .prop_map(|(target, weights, x0, rows, bounds)| {
                    let mut qp = FilterQp::new(target);
                    qp.weights = weights;
                    for (entries, slack) in rows {
                        let gx: f64 = entries.iter().map(|&(c, v)| v * x0[c]).sum();
                        qp.rows.push_row(entries);
                        qp.rhs.push(gx + 0.01 + slack);
                    }
                    for (i, b) in bounds.into_iter().enumerate() {
                        if let Some((lo, hi)) = b {
                            qp.lower[i] = x0[i] - 0.01 - lo;
                            qp.upper[i] = x0[i] + 0.01 + hi;
                        }
                    }
                    qp
                })
        })
    }

    proptest! {
        // PROPTEST_CASES widens the search locally.
        #![proptest_config(ProptestConfig {
            cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256),
            ..ProptestConfig::default()
        })]

        #[test]
        fn proptest_matches_clarabel(qp in qp_strategy()) {
            let (status, _, _) = compare(&qp, &mut DualActiveSetSolver::new(), "proptest");
            prop_assert_eq!(status, QpStatus::Solved);
        }
    }

    #[test]
    fn warm_start_matches_cold_on_slowly_varying_sequence() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut warm_iters, mut cold_iters, mut warm_used) = (0, 0, 0);
        for seq in 0..20 {
            let n = if seq % 2 == 0 { 15 } else { 3 };
            let base = random_qp(&mut rng, n, 30, false);
            let drift: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut warm = DualActiveSetSolver::new();
            for step in 0..40 {
                let t = step as f64 * 0.02;
                let mut qp = base.clone();
                for (x, d) in qp.target.iter_mut().zip(&drift) {
                    *x += t * d;
                }
                for (k, h) in qp.rhs.iter_mut().enumerate() {
                    *h += 0.05 * (t + k as f64).sin();
                }
                let mut cold = DualActiveSetSolver::new();
                cold.warm_start = false;
                let (mut sw, mut sc) = (QpSolution::default(), QpSolution::default());
                let stw = warm.solve(&qp, &mut sw);
                let stc = cold.solve(&qp, &mut sc);
                assert_eq!(stw, stc, "seq {seq} step {step}");
                if stc != QpStatus::Solved {
                    continue;
                }
                let dx = sw.x.iter().zip(&sc.x).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
                assert!(dx <= 1e-10, "seq {seq} step {step}: warm and cold differ by {dx:e}");
                let dm = sw
                    .row_mult
                    .iter()
                    .zip(&sc.row_mult)
                    .chain(sw.lower_mult.iter().zip(&sc.lower_mult))
                    .chain(sw.upper_mult.iter().zip(&sc.upper_mult))
                    .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
                assert!(dm <= 1e-8, "seq {seq} step {step}: multipliers differ by {dm:e}");
                warm_iters += sw.iterations;
                cold_iters += sc.iterations;
                warm_used += usize::from(sw.iterations < sc.iterations);
            }
        }
        assert!(warm_iters < cold_iters && warm_used > 100, "warm {warm_iters} vs cold {cold_iters}, {warm_used}");
    }

    #[test]
    fn warm_start_survives_changed_structure() {
        // The stored active set names rows and bounds that no longer exist or now mean something else.
        let mut s = DualActiveSetSolver::new();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let qp = random_qp(&mut rng, 6, 20, false);
        compare(&qp, &mut s, "first");
        for m in [1, 3, 20, 35] {
            let other = random_qp(&mut rng, 6, m, m == 3);
            compare(&other, &mut s, &format!("m={m}"));
        }
        let boxed = {
            let mut q = FilterQp::new(vec![5.0; 6]);
            q.upper = vec![1.0; 6];
            q
        };
        compare(&boxed, &mut s, "box");
        let mut rows_only = FilterQp::new(vec![5.0; 6]);
        rows_only.rows.push_row([(0, 1.0), (1, 1.0)]);
        rows_only.rhs.push(0.0);
        compare(&rows_only, &mut s, "rows after box");
    }

    #[test]
    fn degenerate_rows() {
        let mut s = DualActiveSetSolver::new();
        let base = FilterQp::new(vec![2.0, 1.0, -1.0]);
        // Duplicate rows: x0 + x1 ≤ 1 three times.
        let mut qp = base.clone();
        for _ in 0..3 {
            qp.rows.push_row([(0, 1.0), (1, 1.0)]);
            qp.rhs.push(1.0);
        }
        let (_, sol, _) = compare(&qp, &mut s, "duplicates");
        assert!((sol.x[0] - 1.0).abs() < 1e-12 && sol.x[1].abs() < 1e-12);
        assert!((sol.row_mult.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Parallel rows with different scale and rhs: the tighter one binds.
        let mut qp = base.clone();
        qp.rows.push_row([(0, 2.0), (1, 2.0)]);
        qp.rhs.push(4.0);
        qp.rows.push_row([(0, 0.5), (1, 0.5)]);
        qp.rhs.push(0.5);
        let (_, sol, _) = compare(&qp, &mut s, "parallel");
        assert!((sol.x[0] - 1.0).abs() < 1e-12 && sol.x[1].abs() < 1e-12 && sol.row_mult[0] == 0.0);
        // Opposite parallel rows pin an equality x0 − x2 = 0.5.
        let mut qp = base.clone();
        qp.rows.push_row([(0, 1.0), (2, -1.0)]);
        qp.rhs.push(0.5);
        qp.rows.push_row([(0, -1.0), (2, 1.0)]);
        qp.rhs.push(-0.5);
        let (_, sol, _) = compare(&qp, &mut s, "equality");
        assert!((sol.x[0] - sol.x[2] - 0.5).abs() < 1e-12);
        // Zero rows with h ≥ 0 are inert, one with h < 0 is infeasible.
        let mut qp = base.clone();
        qp.rows.push_row([]);
        qp.rhs.push(0.0);
        qp.rows.push_row([(1, 0.0)]);
        qp.rhs.push(3.0);
        qp.rows.push_row([(0, 1.0)]);
        qp.rhs.push(0.0);
        let (_, sol, _) = compare(&qp, &mut s, "zero rows");
        assert_eq!(sol.x[0], 0.0);
        qp.rows.push_row([(2, 0.0)]);
        qp.rhs.push(-1e-3);
        assert_eq!(compare(&qp, &mut s, "zero row h<0").0, QpStatus::Infeasible);
        assert_eq!(s.solve(&qp, &mut QpSolution::default()), QpStatus::Infeasible);
        // More binding rows than variables: five planes through the point (0, 0, 0).
        let mut qp = FilterQp::new(vec![1.0, 1.0, 1.0]);
        for g in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]]
        {
            qp.rows.push_row(g.into_iter().enumerate());
            qp.rhs.push(0.0);
        }
        let (_, sol, _) = compare(&qp, &mut s, "overdetermined");
        assert!(sol.x.iter().all(|x| x.abs() < 1e-12), "{:?}", sol.x);
        // The same with a bound duplicating a row and the box pinning a variable (lo = hi).
        qp.lower = vec![0.0, f64::NEG_INFINITY, -2.0];
        qp.upper = vec![0.0, 5.0, 0.0];
        let (_, sol, _) = compare(&qp, &mut s, "bounds + rows");
        assert!(sol.x.iter().all(|x| x.abs() < 1e-12), "{:?}", sol.x);
        // Contradictory bounds and h = −∞.
        let mut qp = base.clone();
        qp.lower[1] = 2.0;
        qp.upper[1] = 1.0;
        assert_eq!(s.solve(&qp, &mut QpSolution::default()), QpStatus::Infeasible);
        let mut qp = base.clone();
        qp.rows.push_row([(0, 1.0)]);
        qp.rhs.push(f64::NEG_INFINITY);
        assert_eq!(s.solve(&qp, &mut QpSolution::default()), QpStatus::Infeasible);
    }

    #[test]
    fn duplicate_columns_in_a_row() {
        // Found by the proptest: row 0 names x0 twice. Its norm must be that of the summed
        // entries, or the scan's skipping rule misses the row becoming violated.
        let mut qp = FilterQp::new(vec![-4.673392600738758, 4.441212228207859, 0.0, 0.0]);
        qp.weights = vec![0.1, 5.043382564822579, 4.820253375684977, 8.522972528059816];
        qp.rows.push_row([(0, 1.4589297331319364), (1, 0.9141740990578535), (0, 1.6680139061726071)]);
        qp.rhs.push(0.01);
        qp.rows.push_row([(1, 0.8048414663971452)]);
        qp.rhs.push(1.1155850389608735);
        for _ in 0..4 {
            qp.rows.push_row([(0, 0.0)]);
            qp.rhs.push(0.01);
        }
        qp.lower[0] = -0.01;
        qp.upper[0] = 0.01;
        let (status, sol, _) = compare(&qp, &mut DualActiveSetSolver::new(), "duplicate columns");
        assert_eq!(status, QpStatus::Solved);
        assert!(sol.row_mult[0] > 0.0);
        // The same row written with merged entries gives the same answer.
        let mut merged = qp.clone();
        merged.rows = SparseRows::new();
        merged.rows.push_row([(0, 1.4589297331319364 + 1.6680139061726071), (1, 0.9141740990578535)]);
        for k in 1..qp.rows.len() {
            merged.rows.push_row(qp.rows.row(k));
        }
        let (_, other, _) = compare(&merged, &mut DualActiveSetSolver::new(), "merged");
        assert!(sol.x.iter().zip(&other.x).all(|(a, b)| (a - b).abs() < 1e-12));
    }

    #[test]
    fn infeasible_pair_of_agents() {
        // Row and its negation with a gap, and a row against the box.
        let mut s = DualActiveSetSolver::new();
        let mut qp = FilterQp::new(vec![0.0; 6]);
        qp.rows.push_row([(0, 1.0), (3, -1.0)]);
        qp.rhs.push(-1.0);
        qp.rows.push_row([(0, -1.0), (3, 1.0)]);
        qp.rhs.push(0.5);
        assert_eq!(compare(&qp, &mut s, "gap").0, QpStatus::Infeasible);
        let mut qp = FilterQp::new(vec![0.0; 6]);
        qp.lower = vec![-1.0; 6];
        qp.upper = vec![1.0; 6];
        qp.rows.push_row([(0, 1.0), (3, -1.0), (4, 1.0)]);
        qp.rhs.push(-3.5);
        assert_eq!(compare(&qp, &mut s, "box").0, QpStatus::Infeasible);
    }

    #[test]
    fn iteration_cap_fails() {
        let mut qp = FilterQp::new(vec![1.0, 1.0, 1.0]);
        for i in 0..3 {
            qp.rows.push_row([(i, 1.0)]);
            qp.rhs.push(0.0);
        }
        let mut s = DualActiveSetSolver { max_iterations: Some(2), ..DualActiveSetSolver::new() };
        assert_eq!(s.solve(&qp, &mut QpSolution::default()), QpStatus::Failed);
        s.max_iterations = Some(3);
        assert_eq!(s.solve(&qp, &mut QpSolution::default()), QpStatus::Solved);
    }

    #[test]
    fn invalid_input_fails() {
        let mut qp = FilterQp::new(vec![1.0, 1.0]);
        qp.weights[1] = 0.0;
        assert_eq!(DualActiveSetSolver::new().solve(&qp, &mut QpSolution::default()), QpStatus::Failed);
        let mut qp = FilterQp::new(vec![1.0, 1.0]);
        qp.rows.push_row([(2, 1.0)]);
        qp.rhs.push(0.0);
        assert_eq!(DualActiveSetSolver::new().solve(&qp, &mut QpSolution::default()), QpStatus::Failed);
    }

    #[test]
    fn centralized_scale_instance() {
        // 100 agents (300 variables), pairwise rows between near neighbours on a line, box bounds.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let agents = 100;
        let n = 3 * agents;
        let mut qp = FilterQp::new((0..n).map(|_| rng.random_range(-3.0..3.0)).collect());
        qp.lower = vec![-4.0; n];
        qp.upper = vec![4.0; n];
        let pos: Vec<[f64; 3]> = (0..agents)
            .map(|i| [i as f64 * 1.5 + rng.random_range(-0.3..0.3), rng.random_range(-1.0..1.0), 0.0])
            .collect();
        for i in 0..agents {
            for j in i + 1..(i + 4).min(agents) {
                let dp: Vec<f64> = (0..3).map(|a| pos[i][a] - pos[j][a]).collect();
                let d2: f64 = dp.iter().map(|v| v * v).sum();
                qp.rows.push_row((0..3).flat_map(|a| [(3 * i + a, -2.0 * dp[a]), (3 * j + a, 2.0 * dp[a])]));
                qp.rhs.push(d2 - 1.0);
            }
        }
        let mut s = DualActiveSetSolver::new();
        let (status, sol, _) = compare(&qp, &mut s, "centralized");
        assert_eq!(status, QpStatus::Solved);
        assert!(sol.active_rows(1e-9).count() > 20, "{}", sol.active_rows(1e-9).count());
    }

    #[test]
    fn steady_state_does_not_reallocate() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let qps: Vec<FilterQp> = (0..50).map(|_| random_qp(&mut rng, 15, 40, false)).collect();
        let mut s = DualActiveSetSolver::new();
        let mut sol = QpSolution::default();
        for qp in &qps {
            s.solve(qp, &mut sol);
        }
        let caps = |s: &DualActiveSetSolver, sol: &QpSolution| {
            let d = &s.data;
            let w = &s.work;
            [
                d.inv_sw.capacity(),
                d.ent.capacity(),
                d.nrm.capacity(),
                d.yhat.capacity(),
                w.y.capacity(),
                w.z.capacity(),
                w.q1.capacity(),
                w.rr.capacity(),
                w.active.capacity(),
                w.lam.capacity(),
                w.is_active.capacity(),
                s.prev.capacity(),
                sol.x.capacity(),
                sol.row_mult.capacity(),
            ]
        };
        let before = caps(&s, &sol);
        for qp in qps.iter().rev() {
            s.solve(qp, &mut sol);
        }
        assert_eq!(before, caps(&s, &sol));
    }
}
