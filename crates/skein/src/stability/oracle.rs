//! Clarabel's interior-point SDP solver as an independent oracle for [`super::lmi`] (feature
//! `sdp-oracle`; links system OpenBLAS through `openblas-src`).
//!
//! [`solve_with_clarabel`] solves the same [`Sdp`] data: each block G(x) = D + Σ x_i G_i ⪰ 0
//! becomes a PSD triangle cone with s = svec(G(x)) (upper triangle, column-major, off-diagonal
//! entries scaled by √2, as Clarabel expects), i.e. b = svec(D) and column i of A = −svec(G_i);
//! equalities become a zero cone. The searches below repeat the Theorem 3 bisections with
//! Clarabel's verdicts, for comparison in the tests.
//!
//! # Margin rule for the comparisons
//! Verdicts are compared only on instances whose optimal margin (Clarabel's t*, at the trace
//! normalisation of [`super::lyapunov`]) satisfies |t*| ≥ 1e-6: closer to the feasibility
//! boundary both solvers may legitimately disagree within their tolerances. Searched optima
//! (best common α, μ*(α)) are compared with relative tolerances a few times the searches'
//! own, and only where the optimum is ≥ 1e-3 (not at the edge of existence).

use super::lmi::Sdp;
use super::lyapunov::build_margin;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, PSDTriangleConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::DMatrix;
// Links the system OpenBLAS that Clarabel's SDP code calls.
use openblas_src as _;

/// Clarabel's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleSolution {
    /// Clarabel's status.
    pub status: SolverStatus,
    /// Its x.
    pub x: Vec<f64>,
    /// cᵀx.
    pub objective: f64,
}

impl OracleSolution {
    /// Solved (or almost solved).
    pub fn solved(&self) -> bool {
        matches!(self.status, SolverStatus::Solved | SolverStatus::AlmostSolved)
    }

    /// Proven primal infeasible (or almost).
    pub fn infeasible(&self) -> bool {
        matches!(self.status, SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible)
    }
}

fn svec_index(r: usize, c: usize) -> usize {
    c * (c + 1) / 2 + r
}

/// Solves an [`Sdp`] with Clarabel (tolerances 1e-9, chordal decomposition off).
pub fn solve_with_clarabel(sdp: &Sdp) -> OracleSolution {
    let n = sdp.nvars;
    let sqrt2 = 2f64.sqrt();
    let mut triplets: Vec<(usize, usize, f64)> = Vec::new();
    let mut b: Vec<f64> = Vec::new();
    let mut cones: Vec<SupportedConeT<f64>> = Vec::new();
    if !sdp.equalities.is_empty() {
        for (row, rhs) in &sdp.equalities {
            let k = b.len();
            for &(i, v) in row {
                triplets.push((k, i, v));
            }
            b.push(*rhs);
        }
        cones.push(ZeroConeT(sdp.equalities.len()));
    }
    for blk in &sdp.blocks {
        let m = blk.size;
        let base = b.len();
        let scale = |r: usize, c: usize| if r == c { 1.0 } else { sqrt2 };
        for c in 0..m {
            for r in 0..=c {
                b.push(blk.constant[(r, c)] * scale(r, c));
            }
        }
        for (var, coeff) in &blk.terms {
            let mut dense = DMatrix::zeros(m, m);
            coeff.add_to(&mut dense, 1.0);
            for c in 0..m {
                for r in 0..=c {
                    let v = dense[(r, c)];
                    if v != 0.0 {
                        triplets.push((base + svec_index(r, c), *var, -v * scale(r, c)));
                    }
                }
            }
        }
        cones.push(PSDTriangleConeT(m));
    }
    let rows = b.len();
    let a = CscMatrix::new_from_triplets(
        rows,
        n,
        triplets.iter().map(|t| t.0).collect(),
        triplets.iter().map(|t| t.1).collect(),
        triplets.iter().map(|t| t.2).collect(),
    );
    let p = CscMatrix::zeros((n, n));
    let settings = DefaultSettings {
        verbose: false,
        tol_gap_abs: 1e-9,
        tol_gap_rel: 1e-9,
        tol_feas: 1e-9,
        max_iter: 300,
        chordal_decomposition_enable: false,
        ..DefaultSettings::default()
    };
    let fail = |status| OracleSolution { status, x: vec![0.0; n], objective: f64::NAN };
    let Ok(mut solver) = DefaultSolver::new(&p, &sdp.objective, &a, &b, &cones, settings) else {
        return fail(SolverStatus::NumericalError);
    };
    solver.solve();
    let sol = &solver.solution;
    let x = sol.x.clone();
    let objective = sdp.objective.iter().zip(&x).map(|(c, v)| c * v).sum();
    OracleSolution { status: sol.status, x, objective }
}

/// Clarabel's optimal margin t* of the Theorem 3 margin problem at (α, μ) (μ = None: one
/// common P). None if Clarabel did not solve it.
pub fn clarabel_margin(f: &[DMatrix<f64>], alpha: f64, mu: Option<f64>) -> Option<f64> {
    let lmi = build_margin(f, alpha, mu);
    let s = solve_with_clarabel(&lmi.sdp);
    s.solved().then(|| s.x[lmi.t])
}

/// Best common α by bisection on Clarabel's margin sign (feasible iff t* > `margin`), over
/// (0, cap); None if no common P at α = 0.
pub fn clarabel_common_alpha(f: &[DMatrix<f64>], cap: f64, rel_tol: f64, margin: f64) -> Option<f64> {
    let feasible = |a: f64| clarabel_margin(f, a, None).is_some_and(|t| t > margin);
    if !feasible(0.0) {
        return None;
    }
    let (mut lo, mut hi) = (0.0, cap);
    while hi - lo > rel_tol * hi {
        let mid = 0.5 * (lo + hi);
        if feasible(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// ln μ*(α) by bisection on Clarabel's margin sign, over (0, ln_mu_hi).
pub fn clarabel_min_ln_mu(f: &[DMatrix<f64>], alpha: f64, ln_mu_hi: f64, rel_tol: f64, margin: f64) -> f64 {
    let feasible = |l: f64| clarabel_margin(f, alpha, Some(l.exp())).is_some_and(|t| t > margin);
    let (mut lo, mut hi) = (0.0, ln_mu_hi);
    while hi - lo > rel_tol * hi {
        let mid = 0.5 * (lo + hi);
        if feasible(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stability::lmi::{solve, LmiBlock, SdpSettings, SdpStatus, SymLayout};
    use crate::stability::lyapunov::{
        alpha_cap, best_common_alpha, find_certificate, min_mu, optimal_margin, DwellKnowledge, LmiOutcome, LmiSettings,
    };
    use crate::stability::theorem1::matrix_eigenvalues;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random n×n matrix shifted so that its slowest eigenvalue has real part −d.
    fn shifted(rng: &mut ChaCha8Rng, n: usize, d: f64) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let top = matrix_eigenvalues(&a).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
        a - DMatrix::identity(n, n) * (top + d)
    }

    fn random_modes(rng: &mut ChaCha8Rng, n: usize, m: usize, allow_unstable: bool) -> Vec<DMatrix<f64>> {
        (0..m)
            .map(|_| {
                let d = if allow_unstable { rng.random_range(-0.3..1.0) } else { rng.random_range(0.1..1.0) };
                shifted(rng, n, d)
            })
            .collect()
    }

    /// Lightly damped oscillators seen through different random similarity transforms: each
    /// mode is stable, but a common P often fails to exist (like Liberzon's pair).
    fn oscillatory_modes(rng: &mut ChaCha8Rng, n: usize, m: usize) -> Vec<DMatrix<f64>> {
        let mut a = DMatrix::zeros(n, n);
        for b in 0..n / 2 {
            let (d, w) = (rng.random_range(0.05..0.3), rng.random_range(1.0..3.0));
            a[(2 * b, 2 * b)] = -d;
            a[(2 * b + 1, 2 * b + 1)] = -d;
            a[(2 * b, 2 * b + 1)] = w;
            a[(2 * b + 1, 2 * b)] = -w;
        }
        if n % 2 == 1 {
            a[(n - 1, n - 1)] = -rng.random_range(0.1..0.5);
        }
        (0..m)
            .map(|_| loop {
                let s = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0)) + DMatrix::identity(n, n);
                if let Some(si) = s.clone().try_inverse() {
                    let cond = s.norm() * si.norm();
                    if cond < 30.0 {
                        break &s * &a * si;
                    }
                }
            })
            .collect()
    }

    fn dims(rng: &mut ChaCha8Rng, k: usize) -> usize {
        // Mostly small, some up to 10.
        if k % 5 == 4 {
            rng.random_range(7..=10)
        } else {
            rng.random_range(2..=6)
        }
    }

    /// Optimal margins and feasibility verdicts of the pure-Rust solver against Clarabel on many
    /// random instances (stable and unstable modes, common and multiple P, random α and μ).
    #[test]
    fn margins_and_verdicts_agree_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(2025);
        let settings = LmiSettings::default();
        let (mut compared, mut feas, mut infeas) = (0, 0, 0);
        for k in 0..80 {
            let n = dims(&mut rng, k);
            let m = rng.random_range(1..=3);
            let f = if k % 4 == 1 { oscillatory_modes(&mut rng, n, m) } else { random_modes(&mut rng, n, m, true) };
            let cap = f.iter().map(|fh| alpha_cap(std::slice::from_ref(fh), &settings)).fold(1.0, f64::max);
            let alpha = rng.random_range(0.0..1.2) * cap;
            let mu = if m == 1 || k % 3 == 0 { None } else { Some(rng.random_range(1.05..6.0)) };
            let Some(t_cl) = clarabel_margin(&f, alpha, mu) else { continue };
            let (lower, upper) = optimal_margin(&f, alpha, mu.unwrap_or(1.0), &settings);
            let tol = 1e-6 * (1.0 + t_cl.abs());
            assert!((lower - t_cl).abs() < tol, "k={k} n={n} m={m}: mine [{lower}, {upper}] clarabel {t_cl}");
            assert!(upper >= t_cl - 1e-7, "k={k}: rigorous bound {upper} below clarabel optimum {t_cl}");
            compared += 1;
            if t_cl.abs() < 1e-6 {
                continue;
            }
            match find_certificate(&f, alpha, mu.unwrap_or(1.0), &settings) {
                LmiOutcome::Feasible { .. } => {
                    assert!(t_cl > 0.0, "k={k}: feasible but clarabel t* = {t_cl}");
                    feas += 1;
                }
                LmiOutcome::Infeasible { bound } => {
                    assert!(t_cl < 0.0 && t_cl <= bound + 1e-8, "k={k}: infeasible (bound {bound}), clarabel {t_cl}");
                    infeas += 1;
                }
                LmiOutcome::Failed { lower, upper, .. } => panic!("k={k}: undecided [{lower}, {upper}] at t* = {t_cl}"),
            }
        }
        eprintln!("margins: {compared} compared, verdicts {feas} feasible / {infeas} infeasible");
        assert!(compared >= 75 && feas >= 15 && infeas >= 15, "{compared} {feas} {infeas}");
    }

    #[test]
    fn best_common_alpha_agrees_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let settings = LmiSettings::default();
        let mut compared = 0;
        for k in 0..20 {
            let n = if k % 4 == 3 { rng.random_range(7..=8) } else { rng.random_range(2..=5) };
            let m = rng.random_range(2..=3);
            let f = if k % 3 == 2 { oscillatory_modes(&mut rng, n, m) } else { random_modes(&mut rng, n, m, false) };
            let cap = alpha_cap(&f, &settings);
            let mine = best_common_alpha(&f, &settings);
            let theirs = clarabel_common_alpha(&f, cap, 1e-5, 1e-8);
            match theirs {
                Some(a) if a >= 1e-3 => {
                    assert!(mine.exists, "k={k}: clarabel finds α = {a}");
                    assert!((mine.alpha - a).abs() <= 2e-3 * a, "k={k}: mine {} clarabel {a}", mine.alpha);
                    compared += 1;
                }
                Some(_) => {}
                None => assert!(!mine.exists || mine.alpha < 1e-3, "k={k}: mine {}", mine.alpha),
            }
        }
        eprintln!("common alpha: {compared} compared");
        assert!(compared >= 10, "{compared}");
    }

    #[test]
    fn min_mu_agrees_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let settings = LmiSettings::default();
        let mut compared = 0;
        for k in 0..12 {
            let n = rng.random_range(2..=5);
            let m = rng.random_range(2..=3);
            let f = oscillatory_modes(&mut rng, n, m);
            let alpha = 0.5 * alpha_cap(&f, &settings);
            let mut known = DwellKnowledge::default();
            let (mine, _) = min_mu(&f, alpha, 1e-4, &settings, &mut known);
            let mine = mine.expect("all modes are stable at half the cap");
            if mine < 1e-3 {
                continue; // μ* ≈ 1: a common P nearly exists (boundary).
            }
            let theirs = clarabel_min_ln_mu(&f, alpha, mine * 2.0 + 1.0, 1e-5, 1e-8);
            assert!((mine - theirs).abs() <= 3e-3 * theirs + 1e-5, "k={k}: ln μ* mine {mine} clarabel {theirs}");
            compared += 1;
        }
        eprintln!("min mu: {compared} compared");
        assert!(compared >= 6, "{compared}");
    }

    /// min tr P s.t. F_hᵀP + PF_h ⪯ −I for all modes (non-homogeneous LMIs, phase I and II of
    /// the generic solver).
    #[test]
    fn min_trace_common_lyapunov_agrees_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (mut solved, mut infeasible) = (0, 0);
        for k in 0..30 {
            let n = dims(&mut rng, k).min(8);
            let m = rng.random_range(1..=3);
            let f = random_modes(&mut rng, n, m, k % 4 == 0);
            let lay = SymLayout::new(n, 1, 0);
            let mut sdp = Sdp::new(lay.len());
            for i in 0..n {
                sdp.objective[lay.index(0, i, i)] = 1.0;
            }
            for fh in &f {
                let mut blk = LmiBlock::new(n);
                blk.constant = -DMatrix::identity(n, n);
                lay.add_lyapunov_term(&mut blk, 0, 0.0, Some(fh), -1.0);
                sdp.blocks.push(blk);
            }
            let theirs = solve_with_clarabel(&sdp);
            let mine = solve(&sdp, &SdpSettings::default());
            if theirs.solved() {
                assert_eq!(mine.status, SdpStatus::Optimal, "k={k}: {mine:?}");
                let rel = (mine.objective - theirs.objective).abs() / (1.0 + theirs.objective.abs());
                assert!(rel < 1e-5, "k={k}: mine {} clarabel {}", mine.objective, theirs.objective);
                solved += 1;
            } else if theirs.infeasible() {
                assert_eq!(mine.status, SdpStatus::Infeasible, "k={k}");
                infeasible += 1;
            }
        }
        eprintln!("min trace: {solved} solved, {infeasible} infeasible");
        assert!(solved >= 15 && infeasible >= 3, "{solved} {infeasible}");
    }
}
