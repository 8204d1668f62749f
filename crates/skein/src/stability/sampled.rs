//! Sampled-data stability of the protocol: the error system under sample-and-hold at step dt
//! (model §2, §5), which Theorem 1 (continuous time) does not see.
//!
//! # The discrete error system
//! Per axis, agent i has ṗ = v, v̇ = u with u held over each step [t_k, t_k + dt) (model §2), and
//! the protocol computes u_i(t_k) from the errors at t_k:
//!
//! ```text
//!   u_i = r_ia(t_k) − k1·e_i^p − k2·e_i^v − Σ_j a_ij [k3(e_i^p − e_j^p) + k4(e_i^v − e_j^v)]
//! ```
//!
//! With ε_i = [e_i^p, e_i^v] and a feasible reference (ṙ_p = r_v, ṙ_v = r_a), ė_i^p = e_i^v and
//! ė_i^v = u_i − r_ia(t). Integrating exactly over one step (u held),
//!
//! ```text
//!   ε_i(t_k + dt) = A_d ε_i(t_k) + B_d (u_i − r_ia(t_k)) + w_i,
//!   A_d = e^{A dt} = [[1, dt], [0, 1]],   B_d = ∫₀^dt e^{As} B ds = [dt²/2, dt]ᵀ,
//! ```
//!
//! where w_i = −∫₀^dt e^{A(dt−s)} B (r_ia(t_k + s) − r_ia(t_k)) ds is an input of size
//! O(dt²·|ṙ_ia|) from the reference's jerk (zero when r_a is constant over the step); it does
//! not affect stability. Stacking ε = [e1p, e1v, e2p, …] as for F_h ([`super::error_matrix`]):
//!
//! ```text
//!   ε⁺ = Φ_h ε,   Φ_h = I_N ⊗ A_d − (I_N ⊗ B_d)(I_N ⊗ [k1, k2] + L_h ⊗ [k3, k4])
//! ```
//!
//! ([`sampled_error_matrix`]). A Schur form L_h = U T U* turns (U ⊗ I₂)* Φ_h (U ⊗ I₂) block upper
//! triangular with the 2×2 diagonal blocks
//!
//! ```text
//!   Φ(λ) = A_d − B_d [k1 + λk3, k2 + λk4]      (one per eigenvalue λ of L_h, [`mode_matrix`])
//! ```
//!
//! so the spectral radius of the sampled error system is ρ(Φ_h) = max_λ ρ(Φ(λ)), and the
//! discrete closed loop is asymptotically stable iff it is < 1.
//!
//! # One eigenvalue
//! With c1 = k1 + λk3 and c2 = k2 + λk4, the characteristic polynomial of Φ(λ) is
//!
//! ```text
//!   p(z) = (z − 1)² + c2·dt·(z − 1) + (c1·dt²/2)(z + 1).
//! ```
//!
//! It is solved for w = z − 1, w² + (c2·dt + c1·dt²/2)w + c1·dt² = 0 (cancellation-free roots,
//! [`super::quadratic_roots`]), so that ρ = max |1 + w| stays accurate next to 1 at small dt.
//! For real λ (real c1, c2) Jury's test gives the stable set in closed form: ρ < 1 iff c1 > 0,
//! c2·dt < 2 and c1·dt < 2·c2. The λ = 0 mode is therefore stable exactly for
//! dt < min(2/k2, 2k2/k1) — k1 = 1e4, k2 = 2 needs dt < 4e-4 s — and for no dt at all when
//! k2 = 0 (det Φ = 1 + k1·dt²/2 > 1: the continuous mode is marginal, and holding u adds energy).
//!
//! # Which eigenvalues
//! The same as Theorem 1 ([`super::theorem1`], [`included_eigenvalues`]): all of them, λ = 0
//! included, unless k1 = k2 = 0; then the one zero of least modulus is left out — its mode is
//! the swarm's common motion, a discrete double integrator with ρ = 1 at every dt, and what is
//! analysed is the disagreement, exactly as in continuous time.
//!
//! # The largest stable dt
//! [`mode_max_stable_dt`] returns the *first crossing*: the largest dt* such that ρ(Φ(λ)) < 1 for
//! every dt in (0, dt*). It scans dt geometrically (ratio 2^{1/32}, about 2 %) from 10⁻³·T, with
//! T = 1/max(|c2|, √|c1|) the mode's time scale, up to the first unstable dt (halving below the
//! start if that is already unstable), then bisects that bracket to a relative 10⁻¹², returning
//! the stable end. For real λ this is exact (the stable set is an interval, see above); for
//! complex λ an unstable window narrower than one scan ratio could in principle be stepped over.
//! A mode that is not Hurwitz in continuous time (Theorem 1 fails there) has no stable dt near
//! 0, and `None` is returned. The limit for a topology is the smallest over its eigenvalues.

use super::lemma2::{hurwitz_margins, quadratic_roots, Cplx};
use super::theorem1::{is_consensus_only, laplacian_spectrum, Spectrum, SpectrumMethod};
use crate::graph::Topology;
use crate::protocol::Gains;
use nalgebra::{Complex, DMatrix};
use serde::Serialize;

/// Largest N whose Laplacian scenario validation decomposes densely for the sampled-data
/// check when the graph has no structure (acyclic, circulant): a few milliseconds. Above it
/// only what holds for every Laplacian is checked (the λ = 0 mode).
pub const VALIDATION_MAX_DENSE_AGENTS: usize = 64;

/// Φ(λ) = A_d − B_d [k1 + λk3, k2 + λk4] (module docs), rows of a complex 2×2 matrix; `dt_s` in s.
pub fn mode_matrix(lambda: Complex<f64>, gains: &Gains, dt_s: f64) -> [[Complex<f64>; 2]; 2] {
    let (c1, c2) = coefficients(lambda, gains);
    let h = dt_s;
    let one = Complex::new(1.0, 0.0);
    [[one - c1 * (0.5 * h * h), one * h - c2 * (0.5 * h * h)], [-c1 * h, one - c2 * h]]
}

fn coefficients(lambda: Complex<f64>, gains: &Gains) -> (Complex<f64>, Complex<f64>) {
    (Complex::new(gains.k1, 0.0) + lambda * gains.k3, Complex::new(gains.k2, 0.0) + lambda * gains.k4)
}

/// Both eigenvalues of Φ(λ) at step `dt_s` (s), largest modulus first.
pub fn mode_roots(lambda: Complex<f64>, gains: &Gains, dt_s: f64) -> [Complex<f64>; 2] {
    let (c1, c2) = coefficients(lambda, gains);
    let h = dt_s;
    let one = Complex::new(1.0, 0.0);
    // w = z − 1: w² + (c2·h + c1·h²/2)w + c1·h² = 0.
    let [w1, w2] = quadratic_roots(c2 * h + c1 * (0.5 * h * h), c1 * (h * h));
    let (z1, z2) = (one + w1, one + w2);
    if z1.norm() >= z2.norm() {
        [z1, z2]
    } else {
        [z2, z1]
    }
}

/// ρ(Φ(λ)) at step `dt_s` (s): the largest root modulus (dimensionless, < 1 means stable).
pub fn mode_spectral_radius(lambda: Complex<f64>, gains: &Gains, dt_s: f64) -> f64 {
    mode_roots(lambda, gains, dt_s)[0].norm()
}

/// The largest dt* (s) such that ρ(Φ(λ)) < 1 for every dt in (0, dt*) (module docs: a scan and
/// a bisection); `None` when no small dt is stable (the continuous mode is not Hurwitz).
pub fn mode_max_stable_dt(lambda: Complex<f64>, gains: &Gains) -> Option<f64> {
    let (c1, c2) = coefficients(lambda, gains);
    let (m1, m2) = hurwitz_margins(c2.re, c2.im, c1.re, c1.im);
    if !(m1 > 0.0 && m2 > 0.0) {
        return None;
    }
    // Hurwitz implies c1 ≠ 0 (else a root at 0), so T is finite.
    let t = 1.0 / c2.norm().max(c1.norm().sqrt());
    let stable = |h: f64| mode_spectral_radius(lambda, gains, h) < 1.0;
    let mut lo = 1e-3 * t;
    // Continuous stability makes small enough steps stable: go down if the start is not.
    let mut halvings = 0;
    while !stable(lo) {
        lo *= 0.5;
        halvings += 1;
        if halvings > 200 {
            return None;
        }
    }
    let ratio = 2f64.powf(1.0 / 32.0);
    let mut hi = lo * ratio;
    // ρ grows without bound as dt → ∞ (det Φ ~ c1·dt²/2), so this ends within a few T.
    let mut steps = 0;
    while stable(hi) {
        lo = hi;
        hi *= ratio;
        steps += 1;
        if steps > 4000 {
            return Some(lo);
        }
    }
    while hi - lo > 1e-12 * hi {
        let mid = 0.5 * (lo + hi);
        if stable(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// Φ_h for the stacked error ε = [e1p, e1v, e2p, …] (2N×2N real, module docs), built directly
/// from the Kronecker form.
pub fn sampled_error_matrix(laplacian: &DMatrix<f64>, gains: &Gains, dt_s: f64) -> DMatrix<f64> {
    let n = laplacian.nrows();
    let h = dt_s;
    let bd = [0.5 * h * h, h];
    let mut phi = DMatrix::zeros(2 * n, 2 * n);
    for i in 0..n {
        phi[(2 * i, 2 * i)] = 1.0;
        phi[(2 * i, 2 * i + 1)] = h;
        phi[(2 * i + 1, 2 * i + 1)] = 1.0;
        for j in 0..n {
            // Row block i of K = I ⊗ [k1, k2] + L ⊗ [k3, k4], times B_d.
            let own = if i == j { 1.0 } else { 0.0 };
            let kp = own * gains.k1 + laplacian[(i, j)] * gains.k3;
            let kv = own * gains.k2 + laplacian[(i, j)] * gains.k4;
            for (r, b) in bd.iter().enumerate() {
                phi[(2 * i + r, 2 * j)] -= b * kp;
                phi[(2 * i + r, 2 * j + 1)] -= b * kv;
            }
        }
    }
    phi
}

/// The eigenvalues that enter the test, by Theorem 1's convention (module docs): all of them,
/// unless k1 = k2 = 0, then without the one of least modulus (the zero).
pub fn included_eigenvalues(eigenvalues: &[Complex<f64>], gains: &Gains) -> Vec<Complex<f64>> {
    let excluded = if is_consensus_only(gains) {
        eigenvalues.iter().enumerate().min_by(|a, b| a.1.norm().total_cmp(&b.1.norm())).map(|(i, _)| i)
    } else {
        None
    };
    eigenvalues.iter().enumerate().filter(|(i, _)| Some(*i) != excluded).map(|(_, z)| *z).collect()
}

/// The sampled-data verdict on a set of eigenvalues (those that enter the test).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledCheck {
    /// The step dt (s).
    pub dt_s: f64,
    /// Number of eigenvalues λ checked.
    pub eigenvalues: usize,
    /// max over them of ρ(Φ(λ)) at `dt_s` (dimensionless); 0 when none was checked.
    pub spectral_radius: f64,
    /// The λ attaining `spectral_radius` (None when none was checked).
    pub at_lambda: Option<Cplx>,
    /// `spectral_radius` < 1: the discrete closed loop is asymptotically stable.
    pub stable: bool,
    /// The largest dt* (s) with ρ < 1 on all of (0, dt*), the smallest over the eigenvalues of
    /// [`mode_max_stable_dt`]. None when some eigenvalue has no stable dt (Theorem 1 fails for
    /// it) or none was checked.
    pub max_stable_dt_s: Option<f64>,
    /// The λ that sets `max_stable_dt_s`.
    pub limiting_lambda: Option<Cplx>,
}

/// ρ(Φ(λ)) at `dt_s` maximised over `eigenvalues`, with the λ attaining it. O(N).
pub fn spectral_radius(eigenvalues: &[Complex<f64>], gains: &Gains, dt_s: f64) -> (f64, Option<Complex<f64>>) {
    let mut best = (0.0, None);
    for &lam in eigenvalues {
        let rho = mode_spectral_radius(lam, gains, dt_s);
        // NaN (non-finite gains or dt) counts as unstable.
        let rho = if rho.is_nan() { f64::INFINITY } else { rho };
        if best.1.is_none() || rho > best.0 {
            best = (rho, Some(lam));
        }
    }
    best
}

/// The largest stable dt over `eigenvalues` (s), with the limiting λ: None when some λ has no
/// stable dt, or the list is empty. About 400 root evaluations per eigenvalue.
pub fn max_stable_dt(eigenvalues: &[Complex<f64>], gains: &Gains) -> Option<(f64, Complex<f64>)> {
    let mut best: Option<(f64, Complex<f64>)> = None;
    for &lam in eigenvalues {
        let dt = mode_max_stable_dt(lam, gains)?;
        if best.is_none_or(|(b, _)| dt < b) {
            best = Some((dt, lam));
        }
    }
    best
}

/// [`spectral_radius`] and [`max_stable_dt`] on `eigenvalues` (already filtered by
/// [`included_eigenvalues`]).
pub fn check_sampled(eigenvalues: &[Complex<f64>], gains: &Gains, dt_s: f64) -> SampledCheck {
    let (rho, at) = spectral_radius(eigenvalues, gains, dt_s);
    let limit = max_stable_dt(eigenvalues, gains);
    SampledCheck {
        dt_s,
        eigenvalues: eigenvalues.len(),
        spectral_radius: rho,
        at_lambda: at.map(Cplx::from),
        stable: rho < 1.0,
        max_stable_dt_s: limit.map(|l| l.0),
        limiting_lambda: limit.map(|l| Cplx::from(l.1)),
    }
}

/// The sampled-data check of one topology.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledReport {
    /// The topology's name.
    pub name: String,
    /// How its Laplacian spectrum was obtained ([`laplacian_spectrum`]).
    pub spectrum: SpectrumMethod,
    /// Every eigenvalue Theorem 1 includes was checked. False when the spectrum was skipped:
    /// then only λ = 0 was (an eigenvalue of every Laplacian; nothing when k1 = k2 = 0), so
    /// `spectral_radius` is a lower bound on ρ(Φ_h) and `max_stable_dt_s` an upper bound on
    /// the topology's limit.
    pub complete: bool,
    /// The verdict.
    #[serde(flatten)]
    pub check: SampledCheck,
}

/// The sampled-data check of `topology` at step `dt_s` (s), with a dense eigen-decomposition
/// only up to `max_dense_agents` agents (structured spectra at any N; module docs).
pub fn check_topology_sampled(topology: &Topology, gains: &Gains, dt_s: f64, max_dense_agents: usize) -> SampledReport {
    check_spectrum_sampled(topology.name(), &laplacian_spectrum(topology, max_dense_agents), gains, dt_s)
}

/// The sampled-data check of the topology `name` from its already computed `spectrum`.
pub fn check_spectrum_sampled(name: &str, spectrum: &Spectrum, gains: &Gains, dt_s: f64) -> SampledReport {
    let complete = spectrum.method != SpectrumMethod::Skipped;
    let eig = if complete { included_eigenvalues(&spectrum.eigenvalues, gains) } else { zero_mode(gains) };
    SampledReport {
        name: name.to_string(),
        spectrum: spectrum.method,
        complete,
        check: check_sampled(&eig, gains, dt_s),
    }
}

/// What is known without the spectrum: λ = 0, when it enters the test.
pub fn zero_mode(gains: &Gains) -> Vec<Complex<f64>> {
    if is_consensus_only(gains) {
        Vec::new()
    } else {
        vec![Complex::new(0.0, 0.0)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;
    use crate::stability::error_matrix;
    use crate::stability::theorem1::{laplacian_eigenvalues, matrix_eigenvalues};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rho_of(m: &DMatrix<f64>) -> f64 {
        matrix_eigenvalues(m).iter().map(|z| z.norm()).fold(0.0, f64::max)
    }

    fn weighted() -> Topology {
        let e = |from: usize, to: usize, weight: f64| Edge { from, to, weight };
        Topology::from_edges("w", 4, &[e(0, 1, 1.5), e(1, 2, 0.7), e(2, 3, 2.0), e(3, 0, 0.4), e(0, 2, 1.0)]).unwrap()
    }

    /// A_d and B_d are the zero-order hold of (A, B): the exponential of [[A, B], [0, 0]]·dt
    /// is [[A_d, B_d], [0, 1]]; and Φ_h equals the ZOH of the stacked plant (I ⊗ A, I ⊗ B)
    /// closed with u = −(I ⊗ [k1, k2] + L ⊗ [k3, k4])ε, the feedback inside F_h.
    #[test]
    fn stacked_matrix_is_the_zero_order_hold_of_the_error_system() {
        let gains = Gains { k1: 0.8, k2: 1.1, k3: 0.6, k4: 0.9 };
        let g = weighted();
        let l = g.laplacian();
        let n = g.agents();
        for dt in [0.01, 0.1, 0.7] {
            // Augmented exponential of the stacked plant ẋ = (I ⊗ A)x + (I ⊗ B)u.
            let mut aug = DMatrix::<f64>::zeros(3 * n, 3 * n);
            for i in 0..n {
                aug[(2 * i, 2 * i + 1)] = dt;
                aug[(2 * i + 1, 2 * n + i)] = dt;
            }
            let ex = aug.exp();
            let ad = ex.view((0, 0), (2 * n, 2 * n)).into_owned();
            let bd = ex.view((0, 2 * n), (2 * n, n)).into_owned();
            // K from F_h = I ⊗ A − (I ⊗ B) K: K's rows are F_h's odd rows, negated, without the
            // plant's part (A has no entries in those rows).
            let f = error_matrix(&l, &gains);
            let k = DMatrix::from_fn(n, 2 * n, |i, j| -f[(2 * i + 1, j)]);
            let zoh = &ad - &bd * &k;
            let phi = sampled_error_matrix(&l, &gains, dt);
            assert!((&zoh - &phi).norm() < 1e-12 * (1.0 + phi.norm()), "dt {dt}: {}", (&zoh - &phi).norm());
        }
    }

    /// ρ(Φ_h) of the stacked 2N×2N matrix equals the maximum over the Laplacian's eigenvalues
    /// of the 2×2 modes' ρ, and each 2×2 mode's roots are the eigenvalues of Φ(λ).
    #[test]
    fn per_eigenvalue_radius_equals_the_stacked_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let topologies = [weighted(), Topology::ring("ring", 7).unwrap(), Topology::complete("k", 4).unwrap()];
        for t in &topologies {
            for _ in 0..20 {
                let gains = Gains {
                    k1: rng.random_range(0.1..5.0),
                    k2: rng.random_range(0.1..5.0),
                    k3: rng.random_range(0.0..3.0),
                    k4: rng.random_range(0.0..3.0),
                };
                let dt = rng.random_range(0.001..0.8);
                let eig = laplacian_eigenvalues(t);
                let (rho, _) = spectral_radius(&eig, &gains, dt);
                let direct = rho_of(&sampled_error_matrix(&t.laplacian(), &gains, dt));
                assert!((rho - direct).abs() < 1e-12, "{}: {rho} vs {direct} at dt {dt}, {gains:?}", t.name());
            }
        }
        // The closed-form roots are the eigenvalues of the 2×2 complex Φ(λ).
        let gains = Gains { k1: 2.0, k2: 0.7, k3: 1.3, k4: 0.4 };
        for lam in [Complex::new(0.0, 0.0), Complex::new(1.0, 0.0), Complex::new(0.3, -1.7), Complex::new(2.5, 0.9)] {
            for dt in [1e-4, 0.05, 0.9] {
                let m = mode_matrix(lam, &gains, dt);
                let tr = m[0][0] + m[1][1];
                let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
                for z in mode_roots(lam, &gains, dt) {
                    let r = z * z - tr * z + det;
                    assert!(r.norm() < 1e-13, "λ {lam}, dt {dt}: residual {r}");
                }
                let [z1, z2] = mode_roots(lam, &gains, dt);
                assert!((z1 + z2 - tr).norm() < 1e-13 && (z1 * z2 - det).norm() < 1e-13);
            }
        }
    }

    /// Jury's closed form for real λ: stable iff c1 > 0, c2·dt < 2 and c1·dt < 2·c2.
    #[test]
    fn real_modes_follow_the_jury_closed_form() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..300 {
            let gains = Gains {
                k1: rng.random_range(0.01..100.0),
                k2: rng.random_range(0.01..20.0),
                k3: rng.random_range(0.0..5.0),
                k4: rng.random_range(0.0..5.0),
            };
            let lam = if rng.random_bool(0.3) { 0.0 } else { rng.random_range(0.0..4.0) };
            let (c1, c2) = (gains.k1 + lam * gains.k3, gains.k2 + lam * gains.k4);
            let limit = (2.0 / c2).min(2.0 * c2 / c1);
            let got = mode_max_stable_dt(Complex::new(lam, 0.0), &gains).unwrap();
            assert!((got - limit).abs() <= 1e-10 * limit, "{gains:?} λ {lam}: {got} vs {limit}");
            let z = Complex::new(lam, 0.0);
            assert!(mode_spectral_radius(z, &gains, limit * (1.0 - 1e-6)) < 1.0);
            assert!(mode_spectral_radius(z, &gains, limit * (1.0 + 1e-6)) > 1.0);
        }
        // λ = 0 with k2 = 0: det Φ = 1 + k1·dt²/2 > 1 for every dt (continuous mode marginal).
        let g = Gains { k1: 1.0, k2: 0.0, k3: 0.5, k4: 1.0 };
        for dt in [1e-6, 1e-3, 0.01, 0.5] {
            let rho = mode_spectral_radius(Complex::new(0.0, 0.0), &g, dt);
            assert!((rho * rho - (1.0 + 0.5 * dt * dt)).abs() < 1e-12, "dt {dt}: ρ² = {}", rho * rho);
        }
        assert_eq!(mode_max_stable_dt(Complex::new(0.0, 0.0), &g), None);
    }

    /// The first crossing for complex λ, against a fine brute-force scan of ρ.
    #[test]
    fn complex_modes_first_crossing_matches_a_dense_scan() {
        let gains = Gains::PAPER;
        let ring = laplacian_eigenvalues(&Topology::ring("r", 5).unwrap());
        for lam in ring.iter().copied().chain([Complex::new(0.4, 2.0), Complex::new(3.0, -1.0)]) {
            let dt = mode_max_stable_dt(lam, &gains).unwrap();
            // Every dt on a grid 2000 times finer than dt* below it is stable; just above, not.
            for k in 1..2000 {
                let h = dt * k as f64 / 2000.0;
                assert!(mode_spectral_radius(lam, &gains, h) < 1.0, "λ {lam}: unstable at {h} < {dt}");
            }
            assert!(mode_spectral_radius(lam, &gains, dt * (1.0 + 1e-9)) >= 1.0 - 1e-12);
        }
    }

    /// The paper's gains are stable at the paper's dt = 0.01 s on G1–G3; k1 = 1e4 or 1e6 is
    /// not (λ = 0 alone needs dt < 2k2/k1), and the reported limit is that closed form.
    #[test]
    fn paper_gains_at_the_paper_step_and_stiff_k1() {
        let e = |f: usize, t: usize| Edge { from: f - 1, to: t - 1, weight: 1.0 };
        let set = [
            Topology::from_edges("G1", 5, &[e(1, 2), e(1, 3), e(2, 4), e(3, 5)]).unwrap(),
            Topology::from_edges("G2", 5, &[e(1, 2), e(2, 3), e(3, 4), e(4, 5), e(5, 1)]).unwrap(),
            Topology::from_edges("G3", 5, &[e(2, 1), e(3, 2), e(4, 3), e(5, 4), e(1, 5)]).unwrap(),
        ];
        for t in &set {
            let r = check_topology_sampled(t, &Gains::PAPER, 0.01, usize::MAX);
            assert!(r.complete && r.check.stable, "{r:?}");
            assert!(r.check.spectral_radius < 1.0 && r.check.max_stable_dt_s.unwrap() > 0.01);
            // And the direct stacked matrix agrees.
            let direct = rho_of(&sampled_error_matrix(&t.laplacian(), &Gains::PAPER, 0.01));
            assert!((direct - r.check.spectral_radius).abs() < 1e-9);
            for k1 in [1e4, 1e6] {
                let g = Gains { k1, ..Gains::PAPER };
                let r = check_topology_sampled(t, &g, 0.01, usize::MAX);
                assert!(!r.check.stable && r.check.spectral_radius > 1.0, "{k1}: {r:?}");
                // G1's Laplacian has a Jordan block (λ = 1, four times), so the dense
                // eigenvalues of Φ_h are only good to about ε^{1/4} here; the 1e-12 comparison
                // is the one on non-defective graphs above.
                let direct = rho_of(&sampled_error_matrix(&t.laplacian(), &g, 0.01));
                assert!(
                    (direct - r.check.spectral_radius).abs() < 1e-6 * direct,
                    "{} {k1}: {direct} vs {:?}",
                    t.name(),
                    r.check
                );
                let dt = r.check.max_stable_dt_s.unwrap();
                assert!(dt <= 2.0 * g.k2 / g.k1 * (1.0 + 1e-9), "{k1}: {dt}");
                assert!(check_sampled(&included_eigenvalues(&laplacian_eigenvalues(t), &g), &g, 0.99 * dt).stable);
            }
        }
        // Without the spectrum, λ = 0 alone already shows it.
        let g = Gains { k1: 1e4, ..Gains::PAPER };
        let zero = check_sampled(&zero_mode(&g), &g, 0.01);
        assert!(!zero.stable);
        assert!((zero.max_stable_dt_s.unwrap() - 2.0 * g.k2 / g.k1).abs() < 1e-15);
        assert!(zero_mode(&Gains { k1: 0.0, k2: 0.0, k3: 1.0, k4: 1.0 }).is_empty());
    }

    /// The consensus case drops the common-motion zero like Theorem 1, and a large ring's
    /// structured spectrum gives the check at any N.
    #[test]
    fn consensus_exclusion_and_large_rings() {
        let g = Gains { k1: 0.0, k2: 0.0, k3: 1.0, k4: 1.5 };
        let ring = Topology::ring("r", 6).unwrap();
        let eig = laplacian_eigenvalues(&ring);
        assert_eq!(included_eigenvalues(&eig, &g).len(), 5);
        assert_eq!(included_eigenvalues(&eig, &Gains::PAPER).len(), 6);
        let r = check_topology_sampled(&ring, &g, 0.01, usize::MAX);
        assert!(r.check.stable && r.check.eigenvalues == 5);
        let big = check_topology_sampled(&Topology::ring("big", 10_000).unwrap(), &Gains::PAPER, 0.01, 0);
        assert_eq!(big.spectrum, SpectrumMethod::Circulant);
        assert!(big.complete && big.check.stable && big.check.eigenvalues == 10_000);
    }
}
