//! Theorem 3 (model §6): multiple Lyapunov functions V_h = εᵀP_hε for ε̇ = F_σ ε.
//!
//! A certificate is (α > 0, μ ≥ 1, P_1..P_M) with
//!
//! ```text
//!   P_h ≻ 0,   F_hᵀP_h + P_hF_h + αP_h ⪯ 0,   P_h ⪯ μ·P_g   (all h, g)
//! ```
//!
//! and then every switching signal with dwell time τ_d > ln μ / α is exponentially stable with
//! V(t) ≤ e^{−(α − ln μ/τ_d)(t − t0)} V(t0). μ = 1 means one common P: any switching is stable.
//!
//! # The LMI feasibility problems
//! All inequalities are homogeneous in the P_h, so the solver works on the scale-free
//! *margin* problem (trace normalisation makes it bounded and well posed):
//!
//! ```text
//!   maximise t  s.t.  P_h ⪰ tI,   −w_h(F_hᵀP_h + P_hF_h + αP_h) ⪰ tI,   (μP_g − P_h)/μ ⪰ tI  (h ≠ g),
//!                     Σ_h tr P_h = 1
//! ```
//!
//! with w_h = 1/(2‖F_h‖_F + α) balancing the blocks. The strict LMIs are feasible iff t* > 0.
//! (μ = 1 uses one variable P for all modes instead, since the strict pair constraints would
//! contradict each other.) Decisions are rigorous in both directions:
//! - *feasible*: an iterate with t > 0 whose original inequalities pass a plain eigenvalue
//!   check;
//! - *infeasible*: from the barrier's dual point Z_j ⪰ 0 (normalised to Σ tr Z_j = 1) the
//!   Lagrangian gives, for every feasible point with t ≥ 0, t ≤ Σ_h ⟨S_h, P_h⟩ ≤ max_h λ_max(S_h)
//!   where S_h collects 𝒢*(Z) on P_h; if that eigenvalue bound is < 0 no such point exists.
//! - otherwise (|t*| below `margin_tol`, or t* < `robust_margin` when deciding) the instance is
//!   *undecided* and treated as infeasible by the searches, which is conservative: a reported
//!   certificate is always verified.
//!
//! The protocol's error systems are structured: the consensus subspace {1 ⊗ w} is invariant
//! under every F_h, so a certificate of the quotient (disagreement) system, extended by zero,
//! satisfies all inequalities non-strictly. Whenever that quotient problem is feasible and the
//! full one is not, t* = 0 exactly and no dual certificate can prove infeasibility; such
//! instances end up undecided, which is why the searches treat "undecided" as "infeasible".
//!
//! # Searches
//! - Best common α on (0, cap), cap = 2·min_h decay_h (V̇ ≤ −αV forces α ≤ 2·decay of every
//!   mode). First an optimistic probe at cap·(1 − `alpha_rel_tol`) — for the protocol the
//!   own-tracking mode z² + k2z + k1 often sets the cap, and then one solve settles it. Else
//!   existence at α = 0, then bisection. After a feasible solve the lower end jumps to the
//!   certified rate of the returned P (a generalised eigenvalue, usually well above the trial
//!   α); after a proven-infeasible one the upper end moves down as far as the same dual point
//!   still proves infeasibility (cheap eigenvalue checks).
//! - μ*(α): bisection on ln μ. The upper end starts from the individual Lyapunov solutions
//!   (F_h + α/2)ᵀP_h + P_h(F_h + α/2) = −I (always feasible) and drops after each feasible
//!   solve to the returned set's actual μ (a generalised eigenvalue); after a proven-infeasible
//!   solve the lower end rises while the dual bound stays negative (it increases with μ).
//!   Brackets are shared across α through [`DwellKnowledge`]: a certificate is feasible at
//!   every smaller α, an infeasible (α, μ) stays infeasible at larger α and smaller μ.
//! - τ* = min_α ln μ*(α)/α: a grid of `alpha_grid` points over (0, cap) walked downwards,
//!   then golden-section refinement around the best grid point, then a polish of the best
//!   certificate's α at `mu_rel_tol`. Every evaluation yields a certified (α(P), μ(P)), and τ*
//!   is the best certified ln μ(P)/α(P) found — an upper bound on the true minimum, up to the
//!   search's resolution.

use super::lmi::{
    lyapunov_solve, max_eig, min_eig, Barrier, Centering, LmiBlock, Sdp, SdpSettings, SymCoeff, SymLayout,
};
use super::theorem1::matrix_eigenvalues;
use super::{error_system, Coordinates};
use crate::graph::Topology;
use crate::protocol::Gains;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Settings of the Theorem 3 searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmiSettings {
    /// The barrier solver's settings.
    pub sdp: SdpSettings,
    /// Margins |t*| below this (at trace normalisation Σ tr P_h = 1) are undecided.
    pub margin_tol: f64,
    /// When deciding, stop as undecided once the dual bound shows t* < `robust_margin`
    /// (unless a verified t > 0 was already found). Such instances are at best marginally
    /// feasible; the searches treat them as infeasible, which moves the found boundary by a
    /// negligible, conservative amount. Structured error systems have a whole band of
    /// instances with t* = 0 exactly (a certificate of a quotient system, e.g. the
    /// disagreement dynamics, extended by zero), so this saves many Newton steps.
    pub robust_margin: f64,
    /// Bisection on α stops at relative bracket width `alpha_rel_tol`.
    pub alpha_rel_tol: f64,
    /// Bisection on ln μ stops at relative width `mu_rel_tol` (final refinement).
    pub mu_rel_tol: f64,
    /// Same, for the coarse α grid of the dwell-time search.
    pub mu_rel_tol_coarse: f64,
    /// Number of α grid points for τ*.
    pub alpha_grid: usize,
    /// Golden-section iterations refining τ* around the best grid point.
    pub refine_iters: usize,
    /// Relative safety margin applied to reported α (down) and μ (up) before verification.
    pub backoff: f64,
    /// A mode counts as Hurwitz only if its decay rate exceeds `stable_tol`·(1 + ‖F_h‖_F):
    /// computed eigenvalues of a marginal mode with Jordan blocks scatter by ~√ε·‖F‖.
    pub stable_tol: f64,
    /// When no common P exists, the multiple-Lyapunov (dwell-time) search runs only if its
    /// unknowns M·n(n+1)/2 are at most this many; otherwise it is skipped and reported as such
    /// ([`LyapunovReport::dwell_search_skipped`]). Its solve time grows like the cube of the
    /// unknowns and it needs tens of solves. (default: unlimited)
    pub max_dwell_unknowns: usize,
}

impl Default for LmiSettings {
    fn default() -> Self {
        Self {
            sdp: SdpSettings::default(),
            margin_tol: 1e-9,
            robust_margin: 1e-7,
            alpha_rel_tol: 1e-4,
            mu_rel_tol: 1e-4,
            mu_rel_tol_coarse: 5e-3,
            alpha_grid: 6,
            refine_iters: 8,
            backoff: 1e-8,
            stable_tol: 1e-6,
            max_dwell_unknowns: usize::MAX,
        }
    }
}

/// Outcome of one LMI feasibility problem ([`find_certificate`]).
#[derive(Debug, Clone, PartialEq)]
pub enum LmiOutcome {
    /// Strictly feasible: P_h (one per mode; equal when μ = 1), scaled so that
    /// min_h λ_min(P_h) = 1, and the margin t reached at trace normalisation.
    Feasible {
        /// The matrices P_h.
        p: Vec<DMatrix<f64>>,
        /// The margin t > 0 reached (at Σ tr P_h = 1).
        margin: f64,
    },
    /// Proven infeasible: the dual eigenvalue bound on the margin is negative.
    Infeasible {
        /// Upper bound on the optimal margin t* (< 0).
        bound: f64,
    },
    /// Undecided: the margin is within `margin_tol` of 0, or the solver failed.
    Failed {
        /// Best primal margin found.
        lower: f64,
        /// Best dual bound found.
        upper: f64,
        /// What happened.
        reason: String,
    },
}

/// How far to push one margin solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SolveMode {
    /// Stop as soon as the sign of t* is decided.
    Decide,
    /// Run to the gap tolerance (optimal margin, for comparisons).
    Optimize,
}

/// Result of one margin solve.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct MarginSolve {
    pub outcome: LmiOutcome,
    /// Best primal margin (t of the last iterate).
    pub lower: f64,
    /// Best rigorous upper bound (min over dual points seen).
    pub upper: f64,
    pub newton_steps: usize,
    /// The dual point (one PSD matrix per block) that gave `upper`.
    pub dual: Vec<DMatrix<f64>>,
}

/// The margin SDP of the module docs.
pub(crate) struct MarginLmi {
    pub sdp: Sdp,
    pub layout: SymLayout,
    pub t: usize,
    /// Blocks without the −tI term, to verify a feasible point (same order as `sdp.blocks`).
    pub plain: Vec<LmiBlock>,
}

/// Builds the margin problem; `mu = None` means one common P.
pub(crate) fn build_margin(f: &[DMatrix<f64>], alpha: f64, mu: Option<f64>) -> MarginLmi {
    let m = f.len();
    let n = f[0].nrows();
    let count = if mu.is_some() { m } else { 1 };
    let layout = SymLayout::new(n, count, 0);
    let t = layout.len();
    let mut sdp = Sdp::new(t + 1);
    sdp.objective[t] = -1.0;
    let trace_row: Vec<(usize, f64)> =
        (0..count).flat_map(|h| (0..n).map(move |k| (h, k))).map(|(h, k)| (layout.index(h, k, k), 1.0)).collect();
    sdp.equalities.push((trace_row, 1.0));
    let mut plain = Vec::new();
    for h in 0..count {
        let mut b = LmiBlock::new(n);
        layout.add_lyapunov_term(&mut b, h, 1.0, None, 1.0);
        plain.push(b);
    }
    for (h, fh) in f.iter().enumerate() {
        let v = if mu.is_some() { h } else { 0 };
        let w = 1.0 / (2.0 * fh.norm() + alpha.abs()).max(1e-300);
        let mut b = LmiBlock::new(n);
        layout.add_lyapunov_term(&mut b, v, alpha, Some(fh), -w);
        plain.push(b);
    }
    if let Some(mu) = mu {
        for h in 0..m {
            for g in 0..m {
                if h != g {
                    let mut b = LmiBlock::new(n);
                    layout.add_lyapunov_term(&mut b, g, 1.0, None, 1.0);
                    layout.add_lyapunov_term(&mut b, h, 1.0, None, -1.0 / mu);
                    plain.push(b);
                }
            }
        }
    }
    let id = SymCoeff::from_dense(&DMatrix::identity(n, n));
    for b in &plain {
        let mut bt = b.clone();
        bt.add_term(t, &id, -1.0);
        sdp.blocks.push(bt);
    }
    MarginLmi { sdp, layout, t, plain }
}

impl MarginLmi {
    fn count(&self) -> usize {
        self.layout.offsets.len()
    }

    /// max_h λ_max(S_h) from a dual point (see the module docs); +∞ if unusable.
    fn dual_bound(&self, z: &[DMatrix<f64>]) -> f64 {
        let tr: f64 = z.iter().map(|m| m.trace()).sum();
        if !(tr > 0.0) || !tr.is_finite() {
            return f64::INFINITY;
        }
        let zn: Vec<DMatrix<f64>> = z.iter().map(|m| m / tr).collect();
        let g = self.sdp.adjoint(&zn);
        (0..self.count()).map(|h| max_eig(&self.layout.adjoint_matrix(h, &g))).fold(f64::NEG_INFINITY, f64::max)
    }

    /// Whether x passes the original (t-free) inequalities by plain eigenvalues.
    fn verify(&self, x: &[f64]) -> bool {
        self.plain.iter().all(|b| min_eig(&b.eval(x)) > 0.0)
    }

    fn matrices(&self, x: &[f64], modes: usize) -> Vec<DMatrix<f64>> {
        let ps: Vec<DMatrix<f64>> = (0..self.count()).map(|h| self.layout.matrix(h, x)).collect();
        let ps = if ps.len() == modes { ps } else { vec![ps[0].clone(); modes] };
        normalise(ps)
    }
}

/// Scales all P_h by one factor so that min_h λ_min(P_h) = 1.
fn normalise(ps: Vec<DMatrix<f64>>) -> Vec<DMatrix<f64>> {
    let lo = ps.iter().map(min_eig).fold(f64::INFINITY, f64::min);
    if lo > 0.0 && lo.is_finite() {
        ps.into_iter().map(|p| p / lo).collect()
    } else {
        ps
    }
}

/// Solves one margin problem.
pub(crate) fn solve_margin(lmi: &MarginLmi, modes: usize, mode: SolveMode, settings: &LmiSettings) -> MarginSolve {
    let n = lmi.layout.n;
    let count = lmi.count();
    let nt = (n * count) as f64;
    let mut x0 = vec![0.0; lmi.sdp.nvars];
    for h in 0..count {
        for k in 0..n {
            x0[lmi.layout.index(h, k, k)] = 1.0 / nt;
        }
    }
    let lam = lmi.plain.iter().map(|b| min_eig(&b.eval(&x0))).fold(f64::INFINITY, f64::min);
    x0[lmi.t] = lam - 1.0 / nt;
    let nu = lmi.sdp.nu();
    let fail = |lower: f64, upper: f64, steps: usize, reason: &str| MarginSolve {
        outcome: LmiOutcome::Failed { lower, upper, reason: reason.to_string() },
        lower,
        upper,
        newton_steps: steps,
        dual: Vec::new(),
    };
    let Some(mut bar) = Barrier::new(&lmi.sdp, x0, nu * nt) else {
        return fail(f64::NEG_INFINITY, f64::INFINITY, 0, "no interior starting point");
    };

    let mut upper = f64::INFINITY;
    let mut best_dual: Vec<DMatrix<f64>> = Vec::new();
    let tol = settings.margin_tol;
    loop {
        let budget = settings.sdp.max_newton.saturating_sub(bar.newton_steps);
        let c = bar.center(settings.sdp.center_tol, budget, &mut |_: &DVector<f64>| false);
        let t = bar.x[lmi.t];
        // Any interior point gives a positive definite dual point, hence a valid bound.
        let z = bar.dual();
        let u = lmi.dual_bound(&z);
        if u < upper {
            upper = u;
            best_dual = z;
        }
        if c != Centering::Centered {
            let reason = if c == Centering::StepLimit { "Newton step limit" } else { "numerical failure" };
            if t > 0.0 && lmi.verify(bar.x.as_slice()) {
                // Still a valid (verified) point.
                return MarginSolve {
                    outcome: LmiOutcome::Feasible { p: lmi.matrices(bar.x.as_slice(), modes), margin: t },
                    lower: t,
                    upper,
                    newton_steps: bar.newton_steps,
                    dual: best_dual,
                };
            }
            if upper < -tol {
                return MarginSolve {
                    outcome: LmiOutcome::Infeasible { bound: upper },
                    lower: t,
                    upper,
                    newton_steps: bar.newton_steps,
                    dual: best_dual,
                };
            }
            let mut out = fail(t, upper, bar.newton_steps, reason);
            out.dual = best_dual;
            return out;
        }
        let converged = bar.gap() < settings.sdp.gap_tol || upper - t < 0.5 * tol;
        let decided_pos = t > 0.0 && lmi.verify(bar.x.as_slice());
        let decided_neg = upper < -tol;
        // t* ≤ upper < robust_margin: at best marginally feasible; stop (undecided).
        let too_small = upper < settings.robust_margin;
        let done = match mode {
            SolveMode::Decide => decided_pos || decided_neg || too_small || converged,
            SolveMode::Optimize => converged,
        };
        if done {
            let outcome = if decided_pos {
                LmiOutcome::Feasible { p: lmi.matrices(bar.x.as_slice(), modes), margin: t }
            } else if decided_neg {
                LmiOutcome::Infeasible { bound: upper }
            } else {
                LmiOutcome::Failed { lower: t, upper, reason: "margin within tolerance of zero".into() }
            };
            return MarginSolve { outcome, lower: t, upper, newton_steps: bar.newton_steps, dual: best_dual };
        }
        bar.s *= settings.sdp.s_factor;
    }
}

/// Whether the dual point `z` of a margin problem also proves infeasibility of the problem at
/// (α, μ) (the Lagrangian bound holds for any PSD dual point; module docs).
fn dual_proves_infeasible(f: &[DMatrix<f64>], alpha: f64, mu: Option<f64>, z: &[DMatrix<f64>], tol: f64) -> bool {
    let lmi = build_margin(f, alpha, mu);
    z.len() == lmi.sdp.blocks.len() && lmi.dual_bound(z) < -tol
}

/// Largest x in [a, b] (a proven) for which `proves(x)` still holds, by bisection on cheap
/// eigenvalue bounds (the bound is monotone in the parameters used here).
fn extend_proof(a: f64, b: f64, proves: impl Fn(f64) -> bool) -> f64 {
    if proves(b) {
        return b;
    }
    let (mut lo, mut hi) = (a, b);
    for _ in 0..20 {
        let mid = 0.5 * (lo + hi);
        if proves(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Decides the LMIs of Theorem 3 at given α and μ: P_h ≻ 0, F_hᵀP_h + P_hF_h + αP_h ≺ 0 and
/// (μ > 1) P_h ≺ μP_g for h ≠ g. μ = 1 asks for one common P. Feasible results pass a plain
/// eigenvalue check of the strict inequalities.
pub fn find_certificate(f: &[DMatrix<f64>], alpha: f64, mu: f64, settings: &LmiSettings) -> LmiOutcome {
    if f.is_empty() {
        return LmiOutcome::Failed { lower: 0.0, upper: 0.0, reason: "no modes".into() };
    }
    let lmi = build_margin(f, alpha, if mu <= 1.0 || f.len() == 1 { None } else { Some(mu) });
    solve_margin(&lmi, f.len(), SolveMode::Decide, settings).outcome
}

/// The optimal margin t* of the problem at (α, μ) (module docs), bracketed by a primal value
/// and a rigorous dual bound: `(lower, upper)`. μ = 1 (or one mode) means one common P.
/// Useful to see how far an instance is from the feasibility boundary.
pub fn optimal_margin(f: &[DMatrix<f64>], alpha: f64, mu: f64, settings: &LmiSettings) -> (f64, f64) {
    if f.is_empty() {
        return (f64::NEG_INFINITY, f64::INFINITY);
    }
    let lmi = build_margin(f, alpha, if mu <= 1.0 || f.len() == 1 { None } else { Some(mu) });
    let s = solve_margin(&lmi, f.len(), SolveMode::Optimize, settings);
    (s.lower, s.upper)
}

/// The best rate a set of P_h certifies: min_h λ_min(P_h^{-1/2}(−F_hᵀP_h − P_hF_h)P_h^{-1/2})
/// (a generalised eigenvalue). None when some P_h is not positive definite.
pub fn certified_rate(f: &[DMatrix<f64>], p: &[DMatrix<f64>]) -> Option<f64> {
    let mut best = f64::INFINITY;
    for (fh, ph) in f.iter().zip(p) {
        let l = ph.clone().cholesky()?.l();
        let q = -(fh.transpose() * ph + ph * fh);
        let li = l.clone().try_inverse()?;
        let m = &li * q * li.transpose();
        best = best.min(min_eig(&((&m + m.transpose()) * 0.5)));
    }
    Some(best)
}

/// The smallest μ with P_h ⪯ μP_g for all h, g: max(1, max_{h≠g} λ_max(P_g^{-1/2}P_hP_g^{-1/2})).
pub fn certified_mu(p: &[DMatrix<f64>]) -> Option<f64> {
    let mut mu: f64 = 1.0;
    for (g, pg) in p.iter().enumerate() {
        let li = pg.clone().cholesky()?.l().try_inverse()?;
        for (h, ph) in p.iter().enumerate() {
            if h != g {
                let m = &li * ph * li.transpose();
                mu = mu.max(max_eig(&((&m + m.transpose()) * 0.5)));
            }
        }
    }
    Some(mu)
}

/// −max Re(eig F) for each mode.
pub fn decay_rates(f: &[DMatrix<f64>]) -> Vec<f64> {
    f.iter().map(|m| -matrix_eigenvalues(m).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)).collect()
}

/// 2·min_h decay_h when every mode is Hurwitz (see [`LmiSettings::stable_tol`]), else 0.
pub fn alpha_cap(f: &[DMatrix<f64>], settings: &LmiSettings) -> f64 {
    let mut cap = f64::INFINITY;
    for (fh, d) in f.iter().zip(decay_rates(f)) {
        if !(d > settings.stable_tol * (1.0 + fh.norm())) {
            return 0.0;
        }
        cap = cap.min(2.0 * d);
    }
    if cap.is_finite() {
        cap
    } else {
        0.0
    }
}

/// Counters of the work done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Work {
    /// SDP margin solves.
    pub solves: usize,
    /// Newton steps over all solves.
    pub newton_steps: usize,
}

impl Work {
    fn add(&mut self, s: &MarginSolve) {
        self.solves += 1;
        self.newton_steps += s.newton_steps;
    }
    fn merge(&mut self, o: Work) {
        self.solves += o.solves;
        self.newton_steps += o.newton_steps;
    }
}

/// Result of the best-common-α search.
#[derive(Debug, Clone, PartialEq)]
pub struct CommonAlpha {
    /// A common P with F_hᵀP + PF_h ≺ 0 for all h exists.
    pub exists: bool,
    /// The certified rate of `p` (0 when none exists).
    pub alpha: f64,
    /// The common P (normalised, λ_min = 1).
    pub p: Option<DMatrix<f64>>,
    /// Upper end of the final bracket (no common P was found above it).
    pub alpha_upper: f64,
    /// Work done.
    pub work: Work,
}

/// Whether a common P exists (strict LMIs at α = 0), with a certifying P.
pub fn common_exists(f: &[DMatrix<f64>], settings: &LmiSettings) -> (Option<DMatrix<f64>>, Work) {
    common_exists_obs(f, settings, &mut || {})
}

/// [`common_exists`], calling `obs` after every SDP solve (progress).
fn common_exists_obs(
    f: &[DMatrix<f64>],
    settings: &LmiSettings,
    obs: &mut dyn FnMut(),
) -> (Option<DMatrix<f64>>, Work) {
    let mut work = Work::default();
    if !(alpha_cap(f, settings) > 0.0) {
        return (None, work);
    }
    let s = solve_margin(&build_margin(f, 0.0, None), f.len(), SolveMode::Decide, settings);
    work.add(&s);
    obs();
    match s.outcome {
        LmiOutcome::Feasible { p, .. } => (Some(p[0].clone()), work),
        _ => (None, work),
    }
}

/// The best rate α of a common Lyapunov function (see the module docs).
pub fn best_common_alpha(f: &[DMatrix<f64>], settings: &LmiSettings) -> CommonAlpha {
    best_common_alpha_obs(f, settings, &mut || {})
}

/// [`best_common_alpha`], calling `obs` after every SDP solve (progress).
fn best_common_alpha_obs(f: &[DMatrix<f64>], settings: &LmiSettings, obs: &mut dyn FnMut()) -> CommonAlpha {
    let upper0 = alpha_cap(f, settings);
    let rate = |p: &DMatrix<f64>| certified_rate(f, &vec![p.clone(); f.len()]).unwrap_or(0.0);
    let mut work = Work::default();
    if !(upper0 > 0.0) {
        return CommonAlpha { exists: false, alpha: 0.0, p: None, alpha_upper: 0.0, work };
    }
    // Optimistic probe just below the cap: often the slowest mode alone limits α (e.g. the
    // λ = 0 mode z² + k2 z + k1 of the protocol), and then one solve settles the search.
    let probe = upper0 * (1.0 - settings.alpha_rel_tol);
    let s = solve_margin(&build_margin(f, probe, None), f.len(), SolveMode::Decide, settings);
    work.add(&s);
    obs();
    if let LmiOutcome::Feasible { p, .. } = s.outcome {
        let p = p[0].clone();
        let alpha = rate(&p);
        return CommonAlpha { exists: alpha > 0.0, alpha, p: Some(p), alpha_upper: upper0, work };
    }
    let (p0, w0) = common_exists_obs(f, settings, obs);
    work.merge(w0);
    let Some(mut p) = p0 else {
        return CommonAlpha { exists: false, alpha: 0.0, p: None, alpha_upper: upper0, work };
    };
    let mut lo = rate(&p).max(0.0);
    let mut hi = probe;
    while hi - lo > settings.alpha_rel_tol * hi {
        let mid = 0.5 * (lo + hi);
        let s = solve_margin(&build_margin(f, mid, None), f.len(), SolveMode::Decide, settings);
        work.add(&s);
        obs();
        match s.outcome {
            LmiOutcome::Feasible { p: ps, .. } => {
                let r = rate(&ps[0]);
                p = ps[0].clone();
                lo = r.max(mid).min(hi);
            }
            LmiOutcome::Infeasible { .. } => {
                // The same dual point may prove infeasibility at smaller α too.
                let tol = settings.margin_tol;
                hi = extend_proof(mid, lo, |a| dual_proves_infeasible(f, a, None, &s.dual, tol));
            }
            LmiOutcome::Failed { .. } => hi = mid,
        }
    }
    let alpha = rate(&p);
    CommonAlpha { exists: alpha > 0.0, alpha, p: Some(p), alpha_upper: hi, work }
}

/// One certified multiple-Lyapunov set.
#[derive(Debug, Clone, PartialEq)]
pub struct DwellCertificate {
    /// Certified rate α(P) (≥ the trial α).
    pub alpha: f64,
    /// Certified μ(P).
    pub mu: f64,
    /// ln μ / α (s).
    pub tau: f64,
    /// The P_h.
    pub p: Vec<DMatrix<f64>>,
}

fn certificate_of(f: &[DMatrix<f64>], p: Vec<DMatrix<f64>>) -> Option<DwellCertificate> {
    let alpha = certified_rate(f, &p)?;
    let mu = certified_mu(&p)?;
    if !(alpha > 0.0) {
        return None;
    }
    Some(DwellCertificate { alpha, mu, tau: mu.ln() / alpha, p })
}

/// What the dwell-time search has learnt so far: certificates (each feasible at every α up to
/// its own α(P), with its μ(P)) and proven-or-undecided infeasible points (α, ln μ) (each
/// infeasible at every larger α and smaller μ). They bracket ln μ*(α) at any new α.
#[derive(Debug, Clone, Default)]
pub struct DwellKnowledge {
    certificates: Vec<DwellCertificate>,
    infeasible: Vec<(f64, f64)>,
}

impl DwellKnowledge {
    /// (lower bound on ln μ*(α), best certificate valid at α).
    fn bracket(&self, alpha: f64) -> (f64, Option<&DwellCertificate>) {
        let lo = self.infeasible.iter().filter(|(a, _)| *a <= alpha).map(|(_, m)| *m).fold(0.0, f64::max);
        let hi = self.certificates.iter().filter(|c| c.alpha >= alpha).min_by(|x, y| x.mu.total_cmp(&y.mu));
        (lo, hi)
    }

    /// The certificate with the smallest τ.
    pub fn best(&self) -> Option<&DwellCertificate> {
        self.certificates.iter().min_by(|x, y| x.tau.total_cmp(&y.tau))
    }

    fn add(&mut self, c: DwellCertificate) {
        // Keep only certificates not dominated (larger-or-equal α with smaller-or-equal μ).
        if self.certificates.iter().any(|d| d.alpha >= c.alpha && d.mu <= c.mu) {
            return;
        }
        self.certificates.retain(|d| !(c.alpha >= d.alpha && c.mu <= d.mu));
        self.certificates.push(c);
    }
}

/// μ*(α) by bisection on ln μ (module docs), bracketed by what `known` already holds; every
/// solve's result is added to `known`. Returns the smallest certified ln μ at α, or None when
/// α is not below 2·decay of every mode.
pub fn min_mu(
    f: &[DMatrix<f64>],
    alpha: f64,
    rel_tol: f64,
    settings: &LmiSettings,
    known: &mut DwellKnowledge,
) -> (Option<f64>, Work) {
    min_mu_obs(f, alpha, rel_tol, settings, known, &mut || {})
}

/// [`min_mu`], calling `obs` after every SDP solve (progress).
fn min_mu_obs(
    f: &[DMatrix<f64>],
    alpha: f64,
    rel_tol: f64,
    settings: &LmiSettings,
    known: &mut DwellKnowledge,
    obs: &mut dyn FnMut(),
) -> (Option<f64>, Work) {
    let mut work = Work::default();
    let n = f[0].nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut init = Vec::with_capacity(f.len());
    for fh in f {
        let shifted = fh + &id * (0.5 * alpha);
        match lyapunov_solve(&shifted, &id) {
            Some(p) if min_eig(&p) > 0.0 => init.push(p),
            _ => return (None, work),
        }
    }
    match certificate_of(f, normalise(init)) {
        Some(c) if c.alpha >= alpha => known.add(c),
        _ => return (None, work),
    }
    let (mut lo, cert) = known.bracket(alpha);
    let Some(cert) = cert else { return (None, work) };
    let mut hi = cert.mu.ln();
    while hi - lo > rel_tol * hi && hi > 1e-12 {
        let mid = 0.5 * (lo + hi);
        let s = solve_margin(&build_margin(f, alpha, Some(mid.exp())), f.len(), SolveMode::Decide, settings);
        work.add(&s);
        obs();
        let proven = matches!(s.outcome, LmiOutcome::Infeasible { .. });
        let cert = match s.outcome {
            LmiOutcome::Feasible { p, .. } => certificate_of(f, p),
            _ => None,
        };
        match cert {
            Some(c) => {
                hi = c.mu.ln().min(mid).max(lo);
                known.add(c);
            }
            None => {
                // A proof at μ = e^mid also covers larger μ while its eigenvalue bound stays
                // negative (the bound grows with μ): push the lower end up cheaply.
                lo = if proven {
                    let tol = settings.margin_tol;
                    extend_proof(mid, hi, |m| dual_proves_infeasible(f, alpha, Some(m.exp()), &s.dual, tol))
                } else {
                    mid
                };
                known.infeasible.push((alpha, lo));
            }
        }
    }
    (Some(hi), work)
}

/// τ* = min over α of ln μ*(α)/α (module docs). None when some mode is not Hurwitz.
///
/// The grid is walked from the largest α down, so that each certificate (feasible for every
/// smaller α) starts the next bracket; the golden-section refinement reuses every bracket
/// learnt so far, and the best certificate's α is finally polished with `mu_rel_tol`.
pub fn min_dwell(f: &[DMatrix<f64>], settings: &LmiSettings) -> (Option<DwellCertificate>, Work) {
    min_dwell_obs(f, settings, &mut || {})
}

/// [`min_dwell`], calling `obs` after every SDP solve (progress).
fn min_dwell_obs(
    f: &[DMatrix<f64>],
    settings: &LmiSettings,
    obs: &mut dyn FnMut(),
) -> (Option<DwellCertificate>, Work) {
    let cap = alpha_cap(f, settings);
    let mut work = Work::default();
    if !(cap > 0.0) {
        return (None, work);
    }
    let mut known = DwellKnowledge::default();
    let k = settings.alpha_grid.max(2);
    let grid: Vec<f64> = (1..=k).map(|i| cap * i as f64 / (k + 1) as f64).collect();
    let mut vals = vec![f64::INFINITY; k];
    let coarse = settings.mu_rel_tol_coarse;
    for i in (0..k).rev() {
        let (r, w) = min_mu_obs(f, grid[i], coarse, settings, &mut known, obs);
        work.merge(w);
        if let Some(ln_mu) = r {
            vals[i] = ln_mu / grid[i];
        }
    }
    if known.best().is_none() {
        return (None, work);
    }
    let best_i = (0..k).min_by(|&a, &b| vals[a].total_cmp(&vals[b])).unwrap_or(0);
    // Golden-section refinement of ln μ*(α)/α on the neighbouring grid interval.
    let mut a = if best_i == 0 { 0.0 } else { grid[best_i - 1] };
    let mut b = if best_i + 1 == k { cap } else { grid[best_i + 1] };
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    let eval = |alpha: f64, tol: f64, work: &mut Work, known: &mut DwellKnowledge, obs: &mut dyn FnMut()| -> f64 {
        let (r, w) = min_mu_obs(f, alpha, tol, settings, known, obs);
        work.merge(w);
        r.map_or(f64::INFINITY, |ln_mu| ln_mu / alpha)
    };
    let mut x1 = b - phi * (b - a);
    let mut x2 = a + phi * (b - a);
    let mut f1 = eval(x1, coarse, &mut work, &mut known, obs);
    let mut f2 = eval(x2, coarse, &mut work, &mut known, obs);
    for _ in 0..settings.refine_iters {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - phi * (b - a);
            f1 = eval(x1, coarse, &mut work, &mut known, obs);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + phi * (b - a);
            f2 = eval(x2, coarse, &mut work, &mut known, obs);
        }
    }
    // Polish at the best certificate's α.
    if let Some(alpha) = known.best().map(|c| c.alpha.min(cap * (1.0 - 1e-9))) {
        eval(alpha, settings.mu_rel_tol, &mut work, &mut known, obs);
    }
    (known.best().cloned(), work)
}

/// Theorem 3's report: a checkable certificate (α, μ, P_h) for the switched error system.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LyapunovReport {
    /// Error coordinates analysed (None when the matrices were given directly).
    pub coordinates: Option<Coordinates>,
    /// Number of modes M.
    pub modes: usize,
    /// Dimension of ε (or η).
    pub dimension: usize,
    /// −max Re eig(F_h) per mode (1/s).
    pub decay_rates: Vec<f64>,
    /// 2·min_h decay_h: no certificate can have a larger α (0 when some mode is not Hurwitz).
    pub alpha_upper_bound: f64,
    /// A common P exists (any switching is stable).
    pub common_exists: bool,
    /// Certified rate of the common P (Some iff `common_exists`).
    pub common_alpha: Option<f64>,
    /// A verified certificate is reported. False when some mode is unstable or the search
    /// failed; then `alpha` = 0, `mu` = 1, `p` is empty and `min_dwell_s` is None.
    pub certified: bool,
    /// The certificate's α (1/s): `common_alpha` when a common P exists.
    pub alpha: f64,
    /// The certificate's μ (1 when a common P exists).
    pub mu: f64,
    /// ln μ/α (s): 0 when a common P exists; None without a certificate.
    pub min_dwell_s: Option<f64>,
    /// P_h as rows, one per mode (the same P repeated when common), scaled to
    /// min_h λ_min(P_h) = 1.
    pub p: Vec<Vec<Vec<f64>>>,
    /// Work done.
    pub work: Work,
    /// No common P was found and the dwell-time search was not run, because its unknowns
    /// exceeded [`LmiSettings::max_dwell_unknowns`] (then `certified` is false).
    pub dwell_search_skipped: bool,
}

impl LyapunovReport {
    /// Whether a schedule with this dwell time (s) is certified: dwell > min_dwell.
    pub fn dwell_ok(&self, schedule_dwell_s: f64) -> bool {
        match self.min_dwell_s {
            Some(t) => schedule_dwell_s > t,
            None => false,
        }
    }

    /// The guaranteed exponential rate α − ln μ/τ_d of V for dwell τ_d (None if not certified).
    pub fn guaranteed_rate(&self, schedule_dwell_s: f64) -> Option<f64> {
        if !self.dwell_ok(schedule_dwell_s) {
            return None;
        }
        Some(self.alpha - self.mu.ln() / schedule_dwell_s)
    }

    /// The P_h as matrices.
    pub fn p_matrices(&self) -> Vec<DMatrix<f64>> {
        self.p
            .iter()
            .map(|rows| {
                let n = rows.len();
                DMatrix::from_fn(n, n, |i, j| rows[i][j])
            })
            .collect()
    }
}

fn to_rows(p: &DMatrix<f64>) -> Vec<Vec<f64>> {
    let s = (p + p.transpose()) * 0.5;
    (0..s.nrows()).map(|i| (0..s.ncols()).map(|j| s[(i, j)]).collect()).collect()
}

/// Theorem 3 on given mode matrices: common P with its best α if one exists, otherwise the
/// smallest certified dwell time. Every reported certificate has passed
/// [`verify_certificate`].
pub fn analyse_switching(f: &[DMatrix<f64>], settings: &LmiSettings) -> LyapunovReport {
    analyse_switching_obs(f, settings, &mut || {})
}

/// [`analyse_switching`], calling `obs` after every SDP solve (progress).
fn analyse_switching_obs(f: &[DMatrix<f64>], settings: &LmiSettings, obs: &mut dyn FnMut()) -> LyapunovReport {
    let decay = decay_rates(f);
    let upper = alpha_cap(f, settings);
    let mut report = LyapunovReport {
        coordinates: None,
        modes: f.len(),
        dimension: f.first().map_or(0, |m| m.nrows()),
        decay_rates: decay,
        alpha_upper_bound: upper.max(0.0),
        common_exists: false,
        common_alpha: None,
        certified: false,
        alpha: 0.0,
        mu: 1.0,
        min_dwell_s: None,
        p: Vec::new(),
        work: Work::default(),
        dwell_search_skipped: false,
    };
    if f.is_empty() || !(upper > 0.0) {
        return report;
    }
    let common = best_common_alpha_obs(f, settings, obs);
    report.work.merge(common.work);
    let n = report.dimension;
    let candidate = if let (true, Some(p)) = (common.exists, common.p) {
        Some((common.alpha, 1.0, vec![p; f.len()]))
    } else if f.len().saturating_mul(n * (n + 1) / 2) > settings.max_dwell_unknowns {
        report.dwell_search_skipped = true;
        None
    } else {
        let (c, w) = min_dwell_obs(f, settings, obs);
        report.work.merge(w);
        c.map(|c| (c.alpha, c.mu, c.p))
    };
    let Some((alpha, mu, p)) = candidate else { return report };
    let is_common = mu == 1.0;
    // Back off α and μ by a tiny relative margin and verify; never report a failing one.
    let mut backoff = settings.backoff;
    while backoff < 1e-3 {
        let a = alpha * (1.0 - backoff);
        let m = if is_common { 1.0 } else { mu * (1.0 + backoff) };
        report.alpha = a;
        report.mu = m;
        report.p = p.iter().map(to_rows).collect();
        report.certified = true;
        report.common_exists = is_common;
        report.common_alpha = if is_common { Some(a) } else { None };
        report.min_dwell_s = Some(if is_common { 0.0 } else { m.ln() / a });
        if verify_certificate(f, &report).ok {
            return report;
        }
        backoff *= 10.0;
    }
    report.certified = false;
    report.common_exists = false;
    report.common_alpha = None;
    report.alpha = 0.0;
    report.mu = 1.0;
    report.min_dwell_s = None;
    report.p.clear();
    report
}

/// Theorem 3 for topologies under gains: builds F_h (full coordinates, or the disagreement
/// system when k1 = k2 = 0) and runs [`analyse_switching`].
pub fn analyse_topologies(topologies: &[Topology], gains: &Gains, settings: &LmiSettings) -> LyapunovReport {
    analyse_topologies_observed(topologies, gains, settings, &mut || {})
}

/// [`analyse_topologies`], calling `on_solve` after every SDP solve, so that a caller can show
/// progress (the number of solves is not known in advance: from one when the optimistic
/// common-P probe succeeds to about a hundred for a dwell-time search).
pub fn analyse_topologies_observed(
    topologies: &[Topology],
    gains: &Gains,
    settings: &LmiSettings,
    on_solve: &mut dyn FnMut(),
) -> LyapunovReport {
    let sys = error_system(topologies, gains);
    let mut r = analyse_switching_obs(&sys.matrices, settings, on_solve);
    r.coordinates = Some(sys.coordinates);
    r
}

/// The plain-eigenvalue check of a certificate ([`verify_certificate`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CertificateCheck {
    /// Every inequality holds within its tolerance.
    pub ok: bool,
    /// λ_min(P_h) per mode (must be > 0).
    pub p_min_eig: Vec<f64>,
    /// λ_max(F_hᵀP_h + P_hF_h + αP_h) per mode (must be ≤ its tolerance).
    pub lyapunov_max_eig: Vec<f64>,
    /// Tolerance per mode: 1e-9·‖P_h‖₂·(2‖F_h‖₂ + α).
    pub lyapunov_tol: Vec<f64>,
    /// max over h ≠ g of λ_max(P_h − μP_g) (must be ≤ `mu_tol`); −∞ for one mode.
    pub mu_max_eig: f64,
    /// 1e-9·μ·max_g ‖P_g‖₂.
    pub mu_tol: f64,
}

/// Recomputes a report's inequalities with plain symmetric eigenvalues: P_h ≻ 0,
/// F_hᵀP_h + P_hF_h + αP_h ⪯ 0 and P_h − μP_g ⪯ 0 for all pairs (relative tolerance 1e-9).
pub fn verify_certificate(f: &[DMatrix<f64>], report: &LyapunovReport) -> CertificateCheck {
    let p = report.p_matrices();
    let mut check = CertificateCheck {
        ok: false,
        p_min_eig: Vec::new(),
        lyapunov_max_eig: Vec::new(),
        lyapunov_tol: Vec::new(),
        mu_max_eig: f64::NEG_INFINITY,
        mu_tol: 0.0,
    };
    if p.len() != f.len() || p.is_empty() || !report.certified {
        return check;
    }
    let norm2 = |m: &DMatrix<f64>| m.clone().singular_values().iter().copied().fold(0.0, f64::max);
    let mut ok = report.alpha.is_finite() && report.mu >= 1.0;
    let mut pmax: f64 = 0.0;
    for (fh, ph) in f.iter().zip(&p) {
        if ph.nrows() != fh.nrows() {
            return check;
        }
        let lo = min_eig(ph);
        let lyap = fh.transpose() * ph + ph * fh + ph * report.alpha;
        let hi = max_eig(&((&lyap + lyap.transpose()) * 0.5));
        let pn = norm2(ph);
        let tol = 1e-9 * pn * (2.0 * norm2(fh) + report.alpha.abs());
        ok &= lo > 0.0 && hi <= tol;
        pmax = pmax.max(pn);
        check.p_min_eig.push(lo);
        check.lyapunov_max_eig.push(hi);
        check.lyapunov_tol.push(tol);
    }
    check.mu_tol = 1e-9 * report.mu * pmax;
    for (h, ph) in p.iter().enumerate() {
        for (g, pg) in p.iter().enumerate() {
            if h != g {
                let d = ph - pg * report.mu;
                check.mu_max_eig = check.mu_max_eig.max(max_eig(&((&d + d.transpose()) * 0.5)));
            }
        }
    }
    ok &= check.mu_max_eig <= check.mu_tol;
    check.ok = ok;
    check
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn paper_topologies() -> Vec<Topology> {
        let e = |f: usize, t: usize| Edge { from: f - 1, to: t - 1, weight: 1.0 };
        vec![
            Topology::from_edges("G1", 5, &[e(1, 2), e(1, 3), e(2, 4), e(3, 5)]).unwrap(),
            Topology::from_edges("G2", 5, &[e(1, 2), e(2, 3), e(3, 4), e(4, 5), e(5, 1)]).unwrap(),
            Topology::from_edges("G3", 5, &[e(2, 1), e(3, 2), e(4, 3), e(5, 4), e(1, 5)]).unwrap(),
        ]
    }

    fn liberzon() -> Vec<DMatrix<f64>> {
        vec![
            DMatrix::from_row_slice(2, 2, &[-0.1, 1.0, -10.0, -0.1]),
            DMatrix::from_row_slice(2, 2, &[-0.1, 10.0, -1.0, -0.1]),
        ]
    }

    #[test]
    fn paper_set_has_a_common_lyapunov_function() {
        let settings = LmiSettings::default();
        let topo = paper_topologies();
        let r = analyse_topologies(&topo, &Gains::PAPER, &settings);
        assert_eq!(r.coordinates, Some(Coordinates::Full));
        assert!(r.common_exists && r.certified, "{r:?}");
        let a = r.common_alpha.unwrap();
        assert!(a > 0.0 && a <= r.alpha_upper_bound);
        assert_eq!(r.mu, 1.0);
        assert_eq!(r.min_dwell_s, Some(0.0));
        assert!(r.dwell_ok(3.0) && r.dwell_ok(0.01));
        let f = error_system(&topo, &Gains::PAPER).matrices;
        let check = verify_certificate(&f, &r);
        assert!(check.ok, "{check:?}");
        // Theorem 1's decay rates are the modes' decay rates.
        for (t, d) in topo.iter().zip(&r.decay_rates) {
            let t1 = super::super::check_topology(t, &Gains::PAPER).theorem1.unwrap();
            assert!((t1.decay_rate - d).abs() < 1e-6);
        }
        eprintln!("paper set: common alpha {a:.6} (bound {:.6}), {:?}", r.alpha_upper_bound, r.work);
    }

    /// Reports are plain serde data with the documented field names.
    #[test]
    fn reports_serialise() {
        let topo = paper_topologies();
        let r = analyse_topologies(&topo, &Gains::PAPER, &LmiSettings::default());
        let v: serde_json::Value = serde_json::to_value(&r).unwrap();
        for key in ["common_exists", "common_alpha", "alpha", "mu", "min_dwell_s", "p", "decay_rates", "certified"] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["coordinates"], "full");
        assert_eq!(v["p"].as_array().unwrap().len(), 3);
        let t = serde_json::to_value(super::super::check_topology(&topo[0], &Gains::PAPER)).unwrap();
        assert_eq!(t["roots"], serde_json::json!([1]));
        assert!(t["theorem1"]["holds"].as_bool().unwrap());
        assert!(t["eigenvalues"][0].get("re").is_some());
        let c = serde_json::to_value(verify_certificate(&error_system(&topo, &Gains::PAPER).matrices, &r)).unwrap();
        assert_eq!(c["ok"], true);
    }

    /// Normal modes (orthogonally similar to rotation-scalings) share P = I, and then the best
    /// common α is exactly 2·min decay — the upper bound is attained.
    #[test]
    fn normal_modes_attain_the_upper_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in [2usize, 4, 6] {
            let modes: Vec<DMatrix<f64>> = (0..3)
                .map(|_| {
                    let mut d = DMatrix::zeros(n, n);
                    for b in 0..n / 2 {
                        let (s, w) = (rng.random_range(0.2..2.0), rng.random_range(-3.0..3.0));
                        d[(2 * b, 2 * b)] = -s;
                        d[(2 * b + 1, 2 * b + 1)] = -s;
                        d[(2 * b, 2 * b + 1)] = w;
                        d[(2 * b + 1, 2 * b)] = -w;
                    }
                    let q = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0)).qr().q();
                    &q * d * q.transpose()
                })
                .collect();
            let c = best_common_alpha(&modes, &LmiSettings::default());
            let bound = 2.0 * decay_rates(&modes).iter().copied().fold(f64::INFINITY, f64::min);
            assert!(c.exists);
            assert!(c.alpha <= bound * (1.0 + 1e-9));
            assert!(c.alpha >= bound * (1.0 - 2e-4), "n={n}: {} vs {bound}", c.alpha);
        }
    }

    /// Single mode: the best α is 2·decay for a diagonalisable F.
    #[test]
    fn single_mode_alpha_is_twice_the_decay_rate() {
        let f = vec![DMatrix::from_row_slice(2, 2, &[-1.0, 3.0, 0.0, -2.5])];
        let r = analyse_switching(&f, &LmiSettings::default());
        assert!(r.common_exists);
        assert!((r.alpha - 2.0).abs() < 3e-4, "{}", r.alpha);
        assert!(verify_certificate(&f, &r).ok);
    }

    #[test]
    fn liberzon_pair_needs_a_dwell_time() {
        let f = liberzon();
        let settings = LmiSettings::default();
        let (common, _) = common_exists(&f, &settings);
        assert!(common.is_none());
        // The infeasibility is proven, not just undecided.
        let out = find_certificate(&f, 0.0, 1.0, &settings);
        assert!(matches!(out, LmiOutcome::Infeasible { bound } if bound < 0.0), "{out:?}");
        let r = analyse_switching(&f, &settings);
        assert!(!r.common_exists && r.certified);
        let tau = r.min_dwell_s.unwrap();
        assert!(tau.is_finite() && tau > 0.0);
        assert!(r.mu > 1.0 && r.alpha > 0.0 && r.alpha < 0.2);
        assert!(verify_certificate(&f, &r).ok);
        assert!(r.dwell_ok(tau * 1.01) && !r.dwell_ok(tau * 0.99));
        eprintln!("liberzon: alpha {} mu {} tau* {tau} {:?}", r.alpha, r.mu, r.work);

        // Consistency with the true dynamics: any periodic switching period T that
        // destabilises (spectral radius of e^{A2 T} e^{A1 T} > 1) must be below τ*.
        let mut destabilising = Vec::new();
        for i in 1..400 {
            let t = 0.01 * i as f64;
            let m = (&f[1] * t).exp() * (&f[0] * t).exp();
            let rho = crate::stability::theorem1::matrix_eigenvalues(&m).iter().map(|z| z.norm()).fold(0.0, f64::max);
            if rho > 1.0 {
                destabilising.push(t);
            }
        }
        assert!(!destabilising.is_empty(), "the pair must be destabilisable by switching");
        assert!(destabilising.iter().all(|&t| t < tau), "{destabilising:?} vs tau* {tau}");
    }

    /// Simulates ε̇ = F_σ ε with dwell > τ* (exact matrix exponentials, sampled finely) and checks
    /// V(t) = εᵀP_σε ≤ e^{−(α − ln μ/τ_d)(t − t0)} V(t0) along the run.
    #[test]
    fn liberzon_simulation_obeys_the_certified_bound() {
        let f = liberzon();
        let r = analyse_switching(&f, &LmiSettings::default());
        let tau = r.min_dwell_s.unwrap();
        let p = r.p_matrices();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for run in 0..6 {
            let dwell = tau * (1.05 + 0.5 * run as f64);
            let rate = r.guaranteed_rate(dwell).unwrap();
            assert!(rate > 0.0);
            let mut x = DMatrix::from_column_slice(2, 1, &[rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]);
            let v0 = (x.transpose() * &p[0] * &x)[(0, 0)];
            let (mut t, mut mode) = (0.0, 0usize);
            let steps_per = 50;
            for _ in 0..30 {
                // Random intervals no shorter than the dwell.
                let len = dwell * (1.0 + if run % 2 == 0 { 0.0 } else { rng.random_range(0.0..1.0) });
                let step = (&f[mode] * (len / steps_per as f64)).exp();
                for _ in 0..steps_per {
                    x = &step * x;
                    t += len / steps_per as f64;
                    let v = (x.transpose() * &p[mode] * &x)[(0, 0)];
                    let bound = (-rate * t).exp() * v0;
                    assert!(v <= bound * (1.0 + 1e-9) + 1e-300, "run {run} t={t}: V={v} > {bound}");
                }
                mode = 1 - mode;
            }
        }
    }

    /// Every certificate must survive an independent check; also random sets of modes.
    #[test]
    fn certificates_verify_on_random_modes() {
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let settings = LmiSettings { alpha_grid: 4, refine_iters: 4, ..LmiSettings::default() };
        let mut dwell_cases = 0;
        for case in 0..12 {
            let n = 2 + case % 3;
            let m = 2 + case % 2;
            let modes: Vec<DMatrix<f64>> = (0..m)
                .map(|_| {
                    let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-2.0..2.0));
                    let shift = crate::stability::theorem1::matrix_eigenvalues(&a)
                        .iter()
                        .map(|z| z.re)
                        .fold(f64::NEG_INFINITY, f64::max);
                    a - DMatrix::identity(n, n) * (shift + rng.random_range(0.05..0.5))
                })
                .collect();
            let r = analyse_switching(&modes, &settings);
            assert!(r.certified, "case {case}: every mode is stable, so a dwell certificate exists");
            let check = verify_certificate(&modes, &r);
            assert!(check.ok, "case {case}: {check:?}");
            if !r.common_exists {
                dwell_cases += 1;
            }
        }
        assert!(dwell_cases > 0);
    }

    #[test]
    fn unstable_mode_gives_no_certificate() {
        let f = vec![DMatrix::from_row_slice(2, 2, &[0.1, 1.0, -1.0, 0.1]), liberzon()[0].clone()];
        let r = analyse_switching(&f, &LmiSettings::default());
        assert!(!r.certified && !r.common_exists && r.min_dwell_s.is_none());
        assert!(!verify_certificate(&f, &r).ok);
        assert!(!r.dwell_ok(100.0));
    }

    #[test]
    fn tampered_certificates_fail_verification() {
        let f = liberzon();
        let r = analyse_switching(&f, &LmiSettings::default());
        let mut bad = r.clone();
        bad.alpha *= 1.5;
        assert!(!verify_certificate(&f, &bad).ok);
        let mut bad = r.clone();
        bad.mu = 1.0 + (r.mu - 1.0) * 0.5;
        assert!(!verify_certificate(&f, &bad).ok);
    }

    /// k1 = k2 = 0: the full system is marginal, the disagreement system has a certificate.
    #[test]
    fn consensus_gains_use_the_disagreement_system() {
        let gains = Gains { k1: 0.0, k2: 0.0, k3: 0.5, k4: 1.0 };
        let topo = paper_topologies();
        let r = analyse_topologies(&topo, &gains, &LmiSettings::default());
        assert_eq!(r.coordinates, Some(Coordinates::Disagreement));
        assert_eq!(r.dimension, 8);
        assert!(r.certified);
        let f = error_system(&topo, &gains).matrices;
        assert!(verify_certificate(&f, &r).ok);
        // On the full 2N system no certificate exists (double integrator on the consensus).
        let full: Vec<DMatrix<f64>> = topo.iter().map(|t| super::super::error_matrix(&t.laplacian(), &gains)).collect();
        assert!(!analyse_switching(&full, &LmiSettings::default()).certified);
    }

    /// The dwell-time search is bounded by `max_dwell_unknowns` (M·n(n+1)/2 = 6 here): past
    /// it the report says it was skipped instead of "no certificate"; and the progress hook
    /// sees every solve the report counts.
    #[test]
    fn dwell_search_cap_and_solve_observer() {
        let f = liberzon();
        let capped = LmiSettings { max_dwell_unknowns: 5, ..LmiSettings::default() };
        let r = analyse_switching(&f, &capped);
        assert!(!r.common_exists && r.dwell_search_skipped && !r.certified && r.min_dwell_s.is_none());
        let open = LmiSettings { max_dwell_unknowns: 6, ..LmiSettings::default() };
        let r = analyse_switching(&f, &open);
        assert!(!r.dwell_search_skipped && r.certified && r.min_dwell_s.unwrap() > 0.0);
        let topo = paper_topologies();
        let mut seen = 0;
        let r = analyse_topologies_observed(&topo, &Gains::PAPER, &LmiSettings::default(), &mut || seen += 1);
        assert!(seen >= 1);
        assert_eq!(seen, r.work.solves);
    }
}
