//! A small dense SDP solver in pure Rust (no BLAS): the log-det barrier method with damped
//! Newton centering (Boyd & Vandenberghe, *Convex Optimization*, §11.3–11.6).
//!
//! Problem form ([`Sdp`]):
//!
//! ```text
//!   minimise   cᵀx
//!   subject to G_j(x) = D_j + Σ_i x_i G_ji ⪰ 0     (j = 1..J, dense symmetric blocks)
//!              E x = f                           (a few linear equalities)
//! ```
//!
//! with sparse symmetric coefficients G_ji ([`SymCoeff`]). For barrier weight s the centring
//! problem is min s·cᵀx − Σ_j log det G_j(x) on {Ex = f}; its exact minimiser gives the dual
//! point Z_j = G_j(x)⁻¹/s and duality gap ν/s with ν = Σ_j dim G_j. [`Barrier`] exposes the
//! iteration so that callers can stop as soon as a question is decided (see
//! [`super::lyapunov`], which builds a rigorous eigenvalue bound from the dual point);
//! [`solve`] runs phase I (max margin) and phase II to a gap tolerance.
//!
//! The Newton system is assembled densely: for each block, Y_a = W G_a W (W = G⁻¹) and
//! H_ab += ⟨Y_a, G_b⟩ over the variables present in the block. For the Lyapunov LMIs of
//! Theorem 3 with n = 10 and a few modes this is ~1 ms per Newton step in release.

use nalgebra::{DMatrix, DVector};

/// A sparse symmetric coefficient matrix: every nonzero (row, col, value), both triangles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SymCoeff {
    entries: Vec<(usize, usize, f64)>,
}

impl SymCoeff {
    /// The nonzeros of a dense matrix, which must be symmetric (its upper triangle is used).
    pub fn from_dense(m: &DMatrix<f64>) -> Self {
        let mut entries = Vec::new();
        for c in 0..m.ncols() {
            for r in 0..=c {
                let v = m[(r, c)];
                if v != 0.0 {
                    entries.push((r, c, v));
                    if r != c {
                        entries.push((c, r, v));
                    }
                }
            }
        }
        Self { entries }
    }

    /// The symmetric unit E_rc: a 1 at (r, c) and at (c, r).
    pub fn unit(r: usize, c: usize) -> Self {
        if r == c {
            Self { entries: vec![(r, r, 1.0)] }
        } else {
            Self { entries: vec![(r, c, 1.0), (c, r, 1.0)] }
        }
    }

    /// Number of stored nonzeros.
    pub fn nnz(&self) -> usize {
        self.entries.len()
    }

    /// ⟨self, Y⟩ = Σ value·Y[row, col].
    pub fn dot(&self, y: &DMatrix<f64>) -> f64 {
        self.entries.iter().map(|&(r, c, v)| v * y[(r, c)]).sum()
    }

    /// g += a·self.
    pub fn add_to(&self, g: &mut DMatrix<f64>, a: f64) {
        for &(r, c, v) in &self.entries {
            g[(r, c)] += a * v;
        }
    }

    fn merge(&mut self, other: &SymCoeff, scale: f64) {
        for &(r, c, v) in &other.entries {
            match self.entries.iter_mut().find(|(rr, cc, _)| *rr == r && *cc == c) {
                Some(e) => e.2 += scale * v,
                None => self.entries.push((r, c, scale * v)),
            }
        }
        self.entries.retain(|e| e.2 != 0.0);
    }
}

/// Position of (r, c), r ≤ c, in a column-major upper triangle.
fn upper_index(r: usize, c: usize) -> usize {
    c * (c + 1) / 2 + r
}

/// One LMI block G(x) = D + Σ_i x_i G_i ⪰ 0.
#[derive(Debug, Clone, PartialEq)]
pub struct LmiBlock {
    /// Dimension of the block.
    pub size: usize,
    /// The constant D (symmetric).
    pub constant: DMatrix<f64>,
    /// (variable index, G_i), at most one entry per variable.
    pub terms: Vec<(usize, SymCoeff)>,
}

impl LmiBlock {
    /// A block of the given size with D = 0 and no terms.
    pub fn new(size: usize) -> Self {
        Self { size, constant: DMatrix::zeros(size, size), terms: Vec::new() }
    }

    /// Adds scale·coeff to variable `var`'s coefficient.
    pub fn add_term(&mut self, var: usize, coeff: &SymCoeff, scale: f64) {
        match self.terms.iter_mut().find(|(v, _)| *v == var) {
            Some((_, c)) => c.merge(coeff, scale),
            None => {
                let mut c = SymCoeff::default();
                c.merge(coeff, scale);
                self.terms.push((var, c));
            }
        }
    }

    /// G(x).
    pub fn eval(&self, x: &[f64]) -> DMatrix<f64> {
        let mut g = self.constant.clone();
        for (var, c) in &self.terms {
            c.add_to(&mut g, x[*var]);
        }
        g
    }
}

/// minimise cᵀx s.t. every block ⪰ 0 and E x = f.
#[derive(Debug, Clone, PartialEq)]
pub struct Sdp {
    /// Number of scalar variables.
    pub nvars: usize,
    /// Objective c (length `nvars`).
    pub objective: Vec<f64>,
    /// The LMI blocks.
    pub blocks: Vec<LmiBlock>,
    /// Equalities Σ coef·x_i = rhs, as ((index, coef) list, rhs).
    pub equalities: Vec<(Vec<(usize, f64)>, f64)>,
}

impl Sdp {
    /// An empty problem with `nvars` variables and zero objective.
    pub fn new(nvars: usize) -> Self {
        Self { nvars, objective: vec![0.0; nvars], blocks: Vec::new(), equalities: Vec::new() }
    }

    /// ν = Σ dim G_j, the barrier parameter.
    pub fn nu(&self) -> f64 {
        self.blocks.iter().map(|b| b.size).sum::<usize>() as f64
    }

    /// Smallest eigenvalue over all blocks at x.
    pub fn min_block_eigenvalue(&self, x: &[f64]) -> f64 {
        self.blocks.iter().map(|b| min_eig(&b.eval(x))).fold(f64::INFINITY, f64::min)
    }

    /// The adjoint map: (𝒢*(Z))_i = Σ_j ⟨G_ji, Z_j⟩.
    pub fn adjoint(&self, z: &[DMatrix<f64>]) -> Vec<f64> {
        let mut out = vec![0.0; self.nvars];
        for (blk, zj) in self.blocks.iter().zip(z) {
            for (var, c) in &blk.terms {
                out[*var] += c.dot(zj);
            }
        }
        out
    }

    fn equality_matrix(&self) -> (DMatrix<f64>, DVector<f64>) {
        let p = self.equalities.len();
        let mut e = DMatrix::zeros(p, self.nvars);
        let mut f = DVector::zeros(p);
        for (k, (row, rhs)) in self.equalities.iter().enumerate() {
            for &(i, v) in row {
                e[(k, i)] += v;
            }
            f[k] = *rhs;
        }
        (e, f)
    }
}

/// Smallest eigenvalue of a symmetric matrix (nalgebra's symmetric eigensolver).
pub fn min_eig(m: &DMatrix<f64>) -> f64 {
    if m.nrows() == 0 {
        return f64::INFINITY;
    }
    m.clone().symmetric_eigen().eigenvalues.iter().copied().fold(f64::INFINITY, f64::min)
}

/// Largest eigenvalue of a symmetric matrix.
pub fn max_eig(m: &DMatrix<f64>) -> f64 {
    if m.nrows() == 0 {
        return f64::NEG_INFINITY;
    }
    m.clone().symmetric_eigen().eigenvalues.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SdpSettings {
    /// Stop when the duality gap ν/s is below this (absolute, in objective units).
    pub gap_tol: f64,
    /// Centring ends when half the squared Newton decrement is below this.
    pub center_tol: f64,
    /// Factor by which s grows after each centring.
    pub s_factor: f64,
    /// Cap on Newton steps over a whole solve.
    pub max_newton: usize,
}

impl Default for SdpSettings {
    fn default() -> Self {
        Self { gap_tol: 1e-9, center_tol: 1e-9, s_factor: 12.0, max_newton: 600 }
    }
}

/// Why a centring stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Centering {
    /// The Newton decrement fell below the tolerance (or no further progress was possible
    /// with an already tiny decrement).
    Centered,
    /// The caller's early-stop test fired.
    EarlyStop,
    /// The Newton-step budget ran out.
    StepLimit,
    /// A numerical failure (singular Newton system, line search found no decrease).
    Failed,
}

/// The barrier iteration on an [`Sdp`], started from a strictly feasible point.
#[derive(Debug, Clone)]
pub struct Barrier<'a> {
    sdp: &'a Sdp,
    /// Current iterate (strictly feasible, E x = f).
    pub x: DVector<f64>,
    /// Current barrier weight s.
    pub s: f64,
    /// Newton steps taken so far.
    pub newton_steps: usize,
    e: DMatrix<f64>,
    /// Per-block precomputation for the Hessian.
    cache: Vec<BlockCache>,
}

/// How a block's Hessian is assembled. Terms whose coefficient is a multiple of a symmetric
/// unit E_kl ("unit" terms, e.g. P ⪰ tI and P_h ⪯ μP_g) use the closed form
/// tr(W E_kl W E_pq) from four entries of W; the others ("general", e.g. Lyapunov terms) use
/// dense products.
#[derive(Debug, Clone)]
struct BlockCache {
    /// Indices (into `terms`) of the general terms.
    general: Vec<usize>,
    /// (term index, k, l, value) of the unit terms, k ≤ l.
    unit: Vec<(usize, usize, usize, f64)>,
    /// General coefficients side by side: n × (n·k_g), columns a·n.. = G_a.
    hstack: DMatrix<f64>,
    /// General coefficients' upper triangles as columns (n(n+1)/2 × k_g), off-diagonal
    /// entries doubled, so that ⟨G_b, Y⟩ = column b · (upper triangle of Y) for symmetric Y.
    usvec: DMatrix<f64>,
}

impl BlockCache {
    fn new(b: &LmiBlock) -> Self {
        let n = b.size;
        let mut general = Vec::new();
        let mut unit = Vec::new();
        for (i, (_, c)) in b.terms.iter().enumerate() {
            match c.entries.as_slice() {
                [(r, cc, v)] if r == cc => unit.push((i, *r, *r, *v)),
                [(r, cc, v), (r2, c2, v2)] if r != cc && r == c2 && cc == r2 && v == v2 => {
                    unit.push((i, (*r).min(*cc), (*r).max(*cc), *v))
                }
                _ => general.push(i),
            }
        }
        let kg = general.len();
        let mut hstack = DMatrix::zeros(n, n * kg);
        let mut usvec = DMatrix::zeros(n * (n + 1) / 2, kg);
        for (a, &i) in general.iter().enumerate() {
            for &(r, cc, v) in &b.terms[i].1.entries {
                hstack[(r, a * n + cc)] += v;
                if r <= cc {
                    usvec[(upper_index(r, cc), a)] += if r == cc { v } else { 2.0 * v };
                }
            }
        }
        Self { general, unit, hstack, usvec }
    }
}

/// tr(W E_kl W E_pq) for symmetric W, with E_kk = e_k e_kᵀ and E_kl = e_k e_lᵀ + e_l e_kᵀ.
fn unit_pair(w: &DMatrix<f64>, k: usize, l: usize, p: usize, q: usize) -> f64 {
    match (k == l, p == q) {
        (true, true) => w[(k, p)] * w[(k, p)],
        (true, false) => 2.0 * w[(k, p)] * w[(k, q)],
        (false, true) => 2.0 * w[(k, p)] * w[(l, p)],
        (false, false) => 2.0 * (w[(l, p)] * w[(q, k)] + w[(l, q)] * w[(p, k)]),
    }
}

impl<'a> Barrier<'a> {
    /// Starts at `x0`, which must make every block positive definite (returns None otherwise).
    /// Equalities are assumed to hold at `x0`.
    pub fn new(sdp: &'a Sdp, x0: Vec<f64>, s0: f64) -> Option<Self> {
        let (e, _) = sdp.equality_matrix();
        let cache = sdp.blocks.iter().map(BlockCache::new).collect();
        let b = Self { sdp, x: DVector::from_vec(x0), s: s0, newton_steps: 0, e, cache };
        b.barrier(&b.x)?;
        Some(b)
    }

    /// ν/s: the duality gap on the central path.
    pub fn gap(&self) -> f64 {
        self.sdp.nu() / self.s
    }

    /// The dual point Z_j = G_j(x)⁻¹/s (positive definite).
    pub fn dual(&self) -> Vec<DMatrix<f64>> {
        self.sdp
            .blocks
            .iter()
            .map(|b| {
                let g = b.eval(self.x.as_slice());
                match g.cholesky() {
                    Some(c) => c.inverse() / self.s,
                    None => DMatrix::zeros(b.size, b.size),
                }
            })
            .collect()
    }

    /// The barrier part −Σ log det G_j(x), or None outside the interior.
    fn barrier(&self, x: &DVector<f64>) -> Option<f64> {
        let mut f = 0.0;
        for b in &self.sdp.blocks {
            let g = b.eval(x.as_slice());
            let ch = g.cholesky()?;
            let l = ch.l_dirty();
            for i in 0..b.size {
                let d = l[(i, i)];
                if !(d > 0.0) {
                    return None;
                }
                f -= 2.0 * d.ln();
            }
        }
        if f.is_finite() {
            Some(f)
        } else {
            None
        }
    }

    /// Gradient s·c − 𝒢*(W) and Hessian H_ab = Σ_j tr(W_j G_ja W_j G_jb) of the centring
    /// objective at the current x (None outside the interior).
    fn gradient_hessian(&self) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let m = self.sdp.nvars;
        let mut g = DVector::from_iterator(m, self.sdp.objective.iter().map(|c| c * self.s));
        let mut h = DMatrix::<f64>::zeros(m, m);
        for (b, bc) in self.sdp.blocks.iter().zip(&self.cache) {
            let n = b.size;
            let gm = b.eval(self.x.as_slice());
            let w = gm.cholesky()?.inverse();
            for (var, c) in &b.terms {
                g[*var] -= c.dot(&w);
            }
            let kg = bc.general.len();
            if kg > 0 {
                // Y_a = W G_a W for the general terms with two matrix products: W·[G_1 … G_k],
                // then the blocks W G_a stacked vertically times W.
                let wg = &w * &bc.hstack;
                let mut v = DMatrix::zeros(n * kg, n);
                for a in 0..kg {
                    v.view_mut((a * n, 0), (n, n)).copy_from(&wg.view((0, a * n), (n, n)));
                }
                let y = v * &w;
                // General × general: H_ab = ⟨G_b, Y_a⟩ as one product over upper triangles.
                let mut yu = DMatrix::zeros(n * (n + 1) / 2, kg);
                for a in 0..kg {
                    let mut col = yu.column_mut(a);
                    for c in 0..n {
                        for r in 0..=c {
                            col[upper_index(r, c)] = y[(a * n + r, c)];
                        }
                    }
                }
                let hb = bc.usvec.transpose() * yu;
                for (a, &ia) in bc.general.iter().enumerate() {
                    let va = b.terms[ia].0;
                    for (bb, &ib) in bc.general.iter().enumerate() {
                        h[(b.terms[ib].0, va)] += hb[(bb, a)];
                    }
                    // General × unit: ⟨v E_pq, Y_a⟩.
                    for &(ib, p, q, val) in &bc.unit {
                        let yv = y[(a * n + p, q)];
                        let t = if p == q { val * yv } else { 2.0 * val * yv };
                        let vb = b.terms[ib].0;
                        h[(va, vb)] += t;
                        h[(vb, va)] += t;
                    }
                }
            }
            // Unit × unit in closed form.
            for (x, &(ia, k, l, va)) in bc.unit.iter().enumerate() {
                let ra = b.terms[ia].0;
                for &(ib, p, q, vb) in &bc.unit[x..] {
                    let t = va * vb * unit_pair(&w, k, l, p, q);
                    let rb = b.terms[ib].0;
                    h[(ra, rb)] += t;
                    if ia != ib {
                        h[(rb, ra)] += t;
                    }
                }
            }
        }
        Some((g, h))
    }

    /// Newton direction and gradient at the current x.
    fn newton(&self) -> Option<(DVector<f64>, DVector<f64>)> {
        let (g, h) = self.gradient_hessian()?;
        let m = self.sdp.nvars;
        // Cholesky with a tiny, growing regularisation if H is numerically singular.
        let scale = (0..m).map(|i| h[(i, i)].abs()).fold(0.0, f64::max).max(1e-300);
        let mut reg = 0.0;
        let chol = loop {
            let mut hr = h.clone();
            for i in 0..m {
                hr[(i, i)] += reg;
            }
            if let Some(c) = hr.cholesky() {
                break c;
            }
            reg = if reg == 0.0 { 1e-14 * scale } else { reg * 100.0 };
            if reg > 1e-4 * scale {
                return None;
            }
        };
        let v = chol.solve(&g);
        let dx = if self.e.nrows() > 0 {
            let u = chol.solve(&self.e.transpose());
            let s = &self.e * &u;
            let w = s.lu().solve(&(&self.e * &v))?;
            -v + u * w
        } else {
            -v
        };
        Some((dx, g))
    }

    /// The s that best centres the current point: argmin_s ‖s·c + ∇φ(x)‖ in the (projected)
    /// H⁻¹ norm, the usual initialisation heuristic. None if it is not positive.
    pub fn suggest_s(&mut self) -> Option<f64> {
        // dx(s) = −K(s·c + ∇φ) with K the projected inverse Hessian, so d0 = dx(0) = −K∇φ and
        // d0 − dx(1) = Kc; the minimiser is s = −cᵀK∇φ / cᵀKc = cᵀd0 / cᵀ(d0 − d1).
        let s_old = self.s;
        self.s = 0.0;
        let d0 = self.newton().map(|(dx, _)| dx);
        self.s = 1.0;
        let d1 = self.newton().map(|(dx, _)| dx);
        self.s = s_old;
        let (d0, d1) = (d0?, d1?);
        let c = DVector::from_column_slice(&self.sdp.objective);
        let s = c.dot(&d0) / c.dot(&(&d0 - d1));
        (s.is_finite() && s > 0.0).then_some(s)
    }

    /// Damped Newton centring at the current s. `early` is called after every step with the
    /// new iterate; returning true stops with [`Centering::EarlyStop`].
    pub fn center(&mut self, tol: f64, max_steps: usize, early: &mut dyn FnMut(&DVector<f64>) -> bool) -> Centering {
        let start = self.newton_steps;
        let mut prev = f64::INFINITY;
        loop {
            if self.newton_steps - start >= max_steps {
                return Centering::StepLimit;
            }
            let Some((dx, g)) = self.newton() else { return Centering::Failed };
            let gdx = g.dot(&dx);
            let lambda2 = -gdx;
            if !lambda2.is_finite() {
                return Centering::Failed;
            }
            // Converged, or stalled deep in the quadratic region (where an exact step would
            // square the decrement): round-off has taken over.
            if lambda2 * 0.5 <= tol || (lambda2 < 1e-6 && lambda2 > 0.25 * prev) {
                return Centering::Centered;
            }
            prev = lambda2;
            let Some(phi0) = self.barrier(&self.x) else { return Centering::Failed };
            // The objective's change s·a·cᵀdx is computed directly (not as a difference of two
            // large values), so the Armijo test stays meaningful when s is large.
            let cdx: f64 = self.sdp.objective.iter().zip(dx.iter()).map(|(c, d)| c * d).sum();
            let mut a = 1.0;
            let mut accepted = false;
            while a > 1e-14 {
                let x1 = &self.x + &dx * a;
                if let Some(phi1) = self.barrier(&x1) {
                    let change = self.s * a * cdx + (phi1 - phi0);
                    if change < 0.0 && change <= 0.25 * a * gdx {
                        self.x = x1;
                        accepted = true;
                        break;
                    }
                }
                a *= 0.5;
            }
            self.newton_steps += 1;
            if !accepted {
                // No decrease found: at a small decrement that is round-off, not failure.
                return if lambda2 < 1e-3 { Centering::Centered } else { Centering::Failed };
            }
            if early(&self.x) {
                return Centering::EarlyStop;
            }
        }
    }
}

/// Outcome of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdpStatus {
    /// Converged to the gap tolerance.
    Optimal,
    /// Phase I proved (up to its gap) that no strictly feasible point exists.
    Infeasible,
    /// Iteration limit or numerical failure.
    Failed,
}

/// Result of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct SdpSolution {
    /// Status.
    pub status: SdpStatus,
    /// Final iterate (strictly feasible when `status` is `Optimal`).
    pub x: Vec<f64>,
    /// cᵀx.
    pub objective: f64,
    /// Final duality gap estimate ν/s.
    pub gap: f64,
    /// Newton steps over both phases.
    pub newton_steps: usize,
}

/// Least-norm solution of E x = f (zeros when there are no equalities).
fn equality_point(sdp: &Sdp) -> Option<Vec<f64>> {
    let (e, f) = sdp.equality_matrix();
    if e.nrows() == 0 {
        return Some(vec![0.0; sdp.nvars]);
    }
    let eet = &e * e.transpose();
    let y = eet.lu().solve(&f)?;
    Some((e.transpose() * y).as_slice().to_vec())
}

/// Solves an [`Sdp`]: phase I maximises a margin t with G_j(x) ⪰ t·I from a point satisfying the
/// equalities, until t > 0; phase II then follows the central path to `gap_tol`.
/// Phase I reports `Infeasible` when its optimum is below 0 by more than its gap.
pub fn solve(sdp: &Sdp, settings: &SdpSettings) -> SdpSolution {
    let nu = sdp.nu();
    let fail = |x: Vec<f64>, steps| SdpSolution {
        status: SdpStatus::Failed,
        objective: sdp.objective.iter().zip(&x).map(|(c, v)| c * v).sum(),
        x,
        gap: f64::INFINITY,
        newton_steps: steps,
    };
    let Some(x0) = equality_point(sdp) else { return fail(vec![0.0; sdp.nvars], 0) };
    let mut steps = 0;
    let x_feasible = if sdp.min_block_eigenvalue(&x0) > 0.0 {
        x0
    } else {
        // Phase I: min −t s.t. G_j(x) − t I ⪰ 0.
        let mut p1 = sdp.clone();
        let t = sdp.nvars;
        p1.nvars += 1;
        p1.objective = vec![0.0; p1.nvars];
        p1.objective[t] = -1.0;
        for b in &mut p1.blocks {
            let id = SymCoeff::from_dense(&DMatrix::identity(b.size, b.size));
            b.add_term(t, &id, -1.0);
        }
        let lam = sdp.min_block_eigenvalue(&x0);
        let scale = sdp.blocks.iter().map(|b| b.eval(&x0).norm()).fold(1.0, f64::max);
        let mut xs = x0.clone();
        xs.push(lam - 0.1 * scale);
        let Some(mut bar) = Barrier::new(&p1, xs, nu / scale) else { return fail(x0, 0) };
        let found = loop {
            let mut early = |x: &DVector<f64>| x[t] > 0.0;
            let c = bar.center(settings.center_tol, settings.max_newton.saturating_sub(bar.newton_steps), &mut early);
            if bar.x[t] > 0.0 {
                let x: Vec<f64> = bar.x.as_slice()[..sdp.nvars].to_vec();
                if sdp.min_block_eigenvalue(&x) > 0.0 {
                    break x;
                }
            }
            match c {
                Centering::Centered => {}
                _ => return fail(bar.x.as_slice()[..sdp.nvars].to_vec(), bar.newton_steps),
            }
            if bar.x[t] + bar.gap() < 0.0 {
                let x = bar.x.as_slice()[..sdp.nvars].to_vec();
                return SdpSolution {
                    status: SdpStatus::Infeasible,
                    objective: sdp.objective.iter().zip(&x).map(|(c, v)| c * v).sum(),
                    x,
                    gap: bar.gap(),
                    newton_steps: bar.newton_steps,
                };
            }
            bar.s *= settings.s_factor;
        };
        steps += bar.newton_steps;
        found
    };
    // Phase II.
    let obj0: f64 = sdp.objective.iter().zip(&x_feasible).map(|(c, v)| c * v).sum();
    let s0 = nu / obj0.abs().max(1.0);
    let Some(mut bar) = Barrier::new(sdp, x_feasible.clone(), s0) else { return fail(x_feasible, steps) };
    if let Some(s) = bar.suggest_s() {
        bar.s = s.max(1e-8 * s0);
    }
    loop {
        let c = bar.center(settings.center_tol, settings.max_newton.saturating_sub(bar.newton_steps), &mut |_| false);
        if c != Centering::Centered {
            let mut s = fail(bar.x.as_slice().to_vec(), steps + bar.newton_steps);
            s.gap = bar.gap();
            return s;
        }
        if bar.gap() < settings.gap_tol {
            let x = bar.x.as_slice().to_vec();
            return SdpSolution {
                status: SdpStatus::Optimal,
                objective: sdp.objective.iter().zip(&x).map(|(c, v)| c * v).sum(),
                x,
                gap: bar.gap(),
                newton_steps: steps + bar.newton_steps,
            };
        }
        bar.s *= settings.s_factor;
    }
}

/// Symmetric-matrix variables laid out in an [`Sdp`]'s scalar vector: matrix h occupies the
/// upper-triangle coordinates P_kl (k ≤ l) starting at `offsets[h]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SymLayout {
    /// Dimension of every matrix variable.
    pub n: usize,
    /// First coordinate of each matrix variable.
    pub offsets: Vec<usize>,
}

impl SymLayout {
    /// `count` symmetric n×n variables starting at coordinate `first`.
    pub fn new(n: usize, count: usize, first: usize) -> Self {
        let len = n * (n + 1) / 2;
        Self { n, offsets: (0..count).map(|h| first + h * len).collect() }
    }

    /// Number of coordinates one matrix variable uses.
    pub fn len_each(&self) -> usize {
        self.n * (self.n + 1) / 2
    }

    /// Total number of coordinates.
    pub fn len(&self) -> usize {
        self.offsets.len() * self.len_each()
    }

    /// Whether there are no matrix variables.
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// Coordinate of entry (k, l) of matrix h.
    pub fn index(&self, h: usize, k: usize, l: usize) -> usize {
        let (k, l) = if k <= l { (k, l) } else { (l, k) };
        // Row-major upper triangle: row k starts after rows 0..k.
        self.offsets[h] + k * self.n - k * (k.saturating_sub(1)) / 2 - k + l
    }

    /// (k, l) pairs with k ≤ l, in coordinate order.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.n).flat_map(move |k| (k..self.n).map(move |l| (k, l)))
    }

    /// Matrix h read from x.
    pub fn matrix(&self, h: usize, x: &[f64]) -> DMatrix<f64> {
        let mut p = DMatrix::zeros(self.n, self.n);
        for (k, l) in self.pairs() {
            let v = x[self.index(h, k, l)];
            p[(k, l)] = v;
            p[(l, k)] = v;
        }
        p
    }

    /// Writes matrix h (its upper triangle) into x.
    pub fn write(&self, h: usize, p: &DMatrix<f64>, x: &mut [f64]) {
        for (k, l) in self.pairs() {
            x[self.index(h, k, l)] = 0.5 * (p[(k, l)] + p[(l, k)]);
        }
    }

    /// Adds the term  c·P_h + XᵀP_h + P_hX  (X optional) to a block, scaled by `scale`.
    pub fn add_lyapunov_term(&self, block: &mut LmiBlock, h: usize, c: f64, x: Option<&DMatrix<f64>>, scale: f64) {
        let n = self.n;
        for (k, l) in self.pairs() {
            let e = unit_dense(n, k, l);
            let mut g = &e * c;
            if let Some(x) = x {
                g += x.transpose() * &e + &e * x;
            }
            block.add_term(self.index(h, k, l), &SymCoeff::from_dense(&g), scale);
        }
    }

    /// Converts adjoint coordinates g_i = ⟨G_i, Z⟩ of matrix h into the symmetric S with
    /// ⟨S, P_h⟩ = Σ_i g_i x_i (diagonal g_kk, off-diagonal g_kl / 2).
    pub fn adjoint_matrix(&self, h: usize, g: &[f64]) -> DMatrix<f64> {
        let mut s = DMatrix::zeros(self.n, self.n);
        for (k, l) in self.pairs() {
            let v = g[self.index(h, k, l)];
            if k == l {
                s[(k, k)] = v;
            } else {
                s[(k, l)] = 0.5 * v;
                s[(l, k)] = 0.5 * v;
            }
        }
        s
    }
}

fn unit_dense(n: usize, k: usize, l: usize) -> DMatrix<f64> {
    let mut e = DMatrix::zeros(n, n);
    e[(k, l)] = 1.0;
    e[(l, k)] = 1.0;
    e
}

/// Solution of the Lyapunov equation AᵀP + PA = −Q by the Kronecker linear system
/// (I ⊗ Aᵀ + Aᵀ ⊗ I) vec P = −vec Q; None when it is singular. Fine for n up to ~30.
pub fn lyapunov_solve(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let at = a.transpose();
    let k = id.kronecker(&at) + at.kronecker(&id);
    let rhs = DVector::from_iterator(n * n, q.iter().map(|v| -v));
    let sol = k.lu().solve(&rhs)?;
    let p = DMatrix::from_column_slice(n, n, sol.as_slice());
    Some((&p + p.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn layout_indices_are_a_bijection() {
        for n in 1..7 {
            let lay = SymLayout::new(n, 3, 5);
            let mut seen = vec![false; lay.len() + 5];
            for h in 0..3 {
                for (k, l) in lay.pairs() {
                    let i = lay.index(h, k, l);
                    assert_eq!(i, lay.index(h, l, k));
                    assert!(!seen[i]);
                    seen[i] = true;
                }
            }
            assert!(seen[5..].iter().all(|&s| s));
        }
    }

    fn random_stable(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let shift =
            crate::stability::theorem1::matrix_eigenvalues(&a).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
        a - DMatrix::identity(n, n) * (shift + rng.random_range(0.1..1.0))
    }

    #[test]
    fn lyapunov_equation_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in 1..8 {
            let a = random_stable(&mut rng, n);
            let q = DMatrix::identity(n, n);
            let p = lyapunov_solve(&a, &q).unwrap();
            assert!((a.transpose() * &p + &p * &a + &q).norm() < 1e-9 * p.norm());
            assert!(min_eig(&p) > 0.0);
        }
    }

    /// min tr P s.t. AᵀP + PA ⪯ −I has the Lyapunov solution AᵀP + PA = −I as its optimum
    /// (every feasible P dominates it), an independent closed form for the solver.
    #[test]
    fn min_trace_matches_lyapunov_equation() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in 1..=5 {
            for _ in 0..3 {
                let a = random_stable(&mut rng, n);
                let lay = SymLayout::new(n, 1, 0);
                let mut sdp = Sdp::new(lay.len());
                for (k, l) in lay.pairs() {
                    if k == l {
                        sdp.objective[lay.index(0, k, l)] = 1.0;
                    }
                }
                // −(AᵀP + PA) − I ⪰ 0.
                let mut blk = LmiBlock::new(n);
                blk.constant = -DMatrix::identity(n, n);
                lay.add_lyapunov_term(&mut blk, 0, 0.0, Some(&a), -1.0);
                sdp.blocks.push(blk);
                let sol = solve(&sdp, &SdpSettings::default());
                assert_eq!(sol.status, SdpStatus::Optimal, "{sol:?}");
                let p0 = lyapunov_solve(&a, &DMatrix::identity(n, n)).unwrap();
                let want = p0.trace();
                assert!((sol.objective - want).abs() < 1e-6 * (1.0 + want), "n={n}: {} vs {want}", sol.objective);
                // Every feasible P is P0 + Δ with Δ ⪰ 0 (Aᵀ Δ + Δ A ⪯ 0 and A stable), and
                // ‖Δ‖_F ≤ tr Δ for Δ ⪰ 0: P is within the objective's own gap of P0.
                let p = lay.matrix(0, &sol.x);
                assert!((&p - &p0).norm() < 1e-6 * (1.0 + want), "n={n}: ‖P − P0‖ = {}", (p - p0).norm());
            }
        }
    }

    #[test]
    fn unstable_lyapunov_lmi_is_infeasible() {
        let a = DMatrix::from_row_slice(2, 2, &[0.1, 1.0, 0.0, -1.0]);
        let lay = SymLayout::new(2, 1, 0);
        let mut sdp = Sdp::new(lay.len());
        sdp.objective[lay.index(0, 0, 0)] = 1.0;
        sdp.objective[lay.index(0, 1, 1)] = 1.0;
        let mut blk = LmiBlock::new(2);
        blk.constant = -DMatrix::identity(2, 2);
        lay.add_lyapunov_term(&mut blk, 0, 0.0, Some(&a), -1.0);
        sdp.blocks.push(blk);
        let mut pos = LmiBlock::new(2);
        lay.add_lyapunov_term(&mut pos, 0, 1.0, None, 1.0);
        sdp.blocks.push(pos);
        let sol = solve(&sdp, &SdpSettings::default());
        assert_eq!(sol.status, SdpStatus::Infeasible);
    }

    /// The structured Hessian (unit terms in closed form, general terms by products) equals
    /// the definition Σ_j tr(W_j G_ja W_j G_jb) computed densely.
    #[test]
    fn hessian_matches_its_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 4;
        let lay = SymLayout::new(n, 2, 0);
        let t = lay.len();
        let mut sdp = Sdp::new(t + 1);
        let x_mat = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let id = SymCoeff::from_dense(&DMatrix::identity(n, n));
        // Mixed block: unit terms of P_0, Lyapunov (general) terms of P_1, and t.
        let mut b = LmiBlock::new(n);
        lay.add_lyapunov_term(&mut b, 0, 1.3, None, 1.0);
        lay.add_lyapunov_term(&mut b, 1, 0.2, Some(&x_mat), -0.7);
        b.add_term(t, &id, -1.0);
        b.constant = DMatrix::identity(n, n) * 5.0;
        sdp.blocks.push(b);
        let mut b2 = LmiBlock::new(n);
        lay.add_lyapunov_term(&mut b2, 1, 1.0, None, 1.0);
        lay.add_lyapunov_term(&mut b2, 0, 1.0, None, -0.5);
        b2.constant = DMatrix::identity(n, n) * 3.0;
        sdp.blocks.push(b2);
        let mut x0 = vec![0.0; t + 1];
        for v in x0.iter_mut() {
            *v = rng.random_range(-0.1..0.1);
        }
        let bar = Barrier::new(&sdp, x0.clone(), 1.0).expect("interior");
        let (_, h) = bar.gradient_hessian().unwrap();
        let mut want = DMatrix::<f64>::zeros(t + 1, t + 1);
        for blk in &sdp.blocks {
            let w = blk.eval(&x0).try_inverse().unwrap();
            let dense = |c: &SymCoeff| {
                let mut m = DMatrix::zeros(n, n);
                c.add_to(&mut m, 1.0);
                m
            };
            for (va, ca) in &blk.terms {
                for (vb, cb) in &blk.terms {
                    want[(*va, *vb)] += (&w * dense(ca) * &w * dense(cb)).trace();
                }
            }
        }
        assert!((&h - &want).norm() < 1e-10 * want.norm(), "{}", (&h - &want).norm());
    }

    /// A tiny LP written as 1×1 blocks: min x0 + x1 s.t. x0 ≥ 1, x1 ≥ 2, x0 + x1 ≥ 4 → 4.
    #[test]
    fn scalar_blocks_solve_an_lp() {
        let mut sdp = Sdp::new(2);
        sdp.objective = vec![1.0, 2.0];
        let one = SymCoeff::unit(0, 0);
        for (coefs, rhs) in [(vec![(0, 1.0)], 1.0), (vec![(1, 1.0)], 2.0), (vec![(0, 1.0), (1, 1.0)], 4.0)] {
            let mut b = LmiBlock::new(1);
            b.constant[(0, 0)] = -rhs;
            for (v, c) in coefs {
                b.add_term(v, &one, c);
            }
            sdp.blocks.push(b);
        }
        let sol = solve(&sdp, &SdpSettings::default());
        assert_eq!(sol.status, SdpStatus::Optimal, "{sol:?}");
        // Optimum x = (2, 2), objective 6.
        assert!((sol.objective - 6.0).abs() < 1e-6, "{}", sol.objective);
        assert!((sol.x[0] - 2.0).abs() < 1e-5 && (sol.x[1] - 2.0).abs() < 1e-5);
    }
}
