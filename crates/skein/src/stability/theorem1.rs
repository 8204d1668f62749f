//! Theorem 1(b) per topology (SPEC §5): for every eigenvalue λ = a + i·b of L_h the quadratic
//! z² + (k2 + λk4)z + (k1 + λk3) must be Hurwitz, checked with Lemma 2's margins.

use super::lemma2::{hurwitz_margins, quadratic_roots, Cplx};
use crate::graph::Topology;
use crate::protocol::Gains;
use nalgebra::{Complex, DMatrix, DVector, Schur};
use serde::Serialize;

/// Lemma 2 applied to one eigenvalue λ of L_h.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EigenCheck {
    /// The eigenvalue λ = a + i·b.
    pub lambda: Cplx,
    /// Whether λ enters the test. Only false for the one zero eigenvalue (the one of least
    /// modulus) that the consensus case k1 = k2 = 0 excludes.
    pub included: bool,
    /// a1 = k2 + a·k4.
    pub a1: f64,
    /// b1 = b·k4.
    pub b1: f64,
    /// a2 = k1 + a·k3.
    pub a2: f64,
    /// b2 = b·k3.
    pub b2: f64,
    /// Lemma 2's first margin m1 = a1 (1/s).
    pub m1: f64,
    /// Lemma 2's second margin m2 = a1²a2 + a1b1b2 − b2² (1/s⁴).
    pub m2: f64,
    /// m1 > 0 and m2 > 0.
    pub hurwitz: bool,
    /// Both roots of z² + (a1 + i·b1)z + (a2 + i·b2), slowest (largest real part) first.
    pub roots: [Cplx; 2],
}

/// The verdict of Theorem 1(b) on one topology.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Theorem1 {
    /// Every included eigenvalue passes Lemma 2 (and, when k1 = k2 = 0, G_h has a spanning tree).
    pub holds: bool,
    /// min over included eigenvalues of min(m1, m2). Positive iff every quadratic passes
    /// Lemma 2; its size mixes units (m1 in 1/s, m2 in 1/s⁴), so compare it only with itself.
    /// +∞ when no eigenvalue is included (one agent in the consensus case).
    pub min_margin: f64,
    /// −max Re(root) over the included eigenvalues' quadratics (1/s): the topology's decay rate,
    /// equal to −max Re(eig F_h) on the analysed error coordinates. Positive iff `holds`
    /// (up to the spanning-tree requirement). +∞ when no eigenvalue is included.
    pub decay_rate: f64,
}

/// Theorem 1(b)'s checker output for one topology.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopologyReport {
    /// The topology's name.
    pub name: String,
    /// Number of agents N.
    pub agents: usize,
    /// Whether G_h has a directed spanning tree.
    pub spanning_tree: bool,
    /// Roots of directed spanning trees, **1-based** agent numbers (as the paper and the CLI
    /// count agents; the library's `Topology` is 0-based).
    pub roots: Vec<usize>,
    /// True in the consensus case k1 = k2 = 0 (one zero eigenvalue excluded, spanning tree
    /// required).
    pub consensus_only: bool,
    /// The eigenvalues of L_h (nalgebra's `complex_eigenvalues`), sorted by real then imaginary
    /// part.
    pub eigenvalues: Vec<Cplx>,
    /// Lemma 2 for each eigenvalue, in the order of `eigenvalues`.
    pub checks: Vec<EigenCheck>,
    /// The verdict.
    pub theorem1: Theorem1,
}

/// True when the gains are the consensus case k1 = k2 = 0 (SPEC §4).
pub fn is_consensus_only(gains: &Gains) -> bool {
    gains.k1 == 0.0 && gains.k2 == 0.0
}

/// Eigenvalues of a real square matrix by nalgebra's real Schur decomposition, sorted by real
/// then imaginary part.
///
/// `DMatrix::complex_eigenvalues` runs the QR iteration without an iteration cap, and on some
/// exactly structured matrices (error matrices F_h with repeated eigenvalues, Laplacians of
/// graphs with many zero eigenvalues) it never converges: with the deflation tolerance ε a
/// subdiagonal next to zero diagonal entries never counts as negligible. So this calls
/// `Schur::try_new` with an iteration cap: first 30·n iterations at ε (a healthy QR iteration
/// needs 3–4 per eigenvalue, so a stall is given up early), then 200·n at the deflation
/// tolerance 1e-14 (which ends those stalls), then on an orthogonally similar matrix QᵀMQ (Q a
/// fixed Householder reflector, same spectrum) and with looser tolerances. All NaN if every
/// attempt fails.
pub fn matrix_eigenvalues(m: &DMatrix<f64>) -> Vec<Complex<f64>> {
    let n = m.nrows();
    let cap = 200 * n.max(1);
    let attempt = |a: DMatrix<f64>, eps: f64, cap: usize| Schur::try_new(a, eps, cap).map(|s| s.complex_eigenvalues());
    let mut eig = attempt(m.clone(), f64::EPSILON, 30 * n.max(1));
    if eig.is_none() {
        eig = attempt(m.clone(), 1e-14, cap);
    }
    if eig.is_none() && n > 1 {
        // Householder reflector H = I − 2vvᵀ/vᵀv with an irregular v: symmetric, orthogonal.
        let v = DVector::from_fn(n, |i, _| 1.0 + 0.37 * (i as f64) + 0.11 * ((i * i) % 7) as f64);
        let h = DMatrix::<f64>::identity(n, n) - (&v * v.transpose()) * (2.0 / v.norm_squared());
        let similar = &h * m * &h;
        for eps in [f64::EPSILON, 1e-14, 1e-12, 1e-10] {
            eig = attempt(similar.clone(), eps, cap).or_else(|| attempt(m.clone(), eps, cap));
            if eig.is_some() {
                break;
            }
        }
    }
    let mut eig: Vec<Complex<f64>> = match eig {
        Some(e) => e.iter().copied().collect(),
        None => vec![Complex::new(f64::NAN, f64::NAN); n],
    };
    eig.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    eig
}

/// Eigenvalues of L_h, sorted by real then imaginary part.
///
/// L·1 = 0 exactly, but the computed zero eigenvalue carries round-off (~1e-16, and
/// ~√ε for a defective zero), which Lemma 2 would read as a tiny positive or negative margin.
/// Computed eigenvalues with |λ| ≤ 1e-9·max(1, ‖L‖_F) are therefore set to exactly 0; every
/// other value is nalgebra's, unchanged.
pub fn laplacian_eigenvalues(topology: &Topology) -> Vec<Complex<f64>> {
    let l = topology.laplacian();
    let tol = 1e-9 * l.norm().max(1.0);
    let mut eig = matrix_eigenvalues(&l);
    for z in &mut eig {
        if z.norm() <= tol {
            *z = Complex::new(0.0, 0.0);
        }
    }
    eig.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    eig
}

/// Theorem 1(b) from precomputed Laplacian eigenvalues (used by the gain design's grid, which
/// re-checks many gains on the same graphs).
pub fn theorem1_from_eigenvalues(
    eigenvalues: &[Complex<f64>],
    spanning_tree: bool,
    gains: &Gains,
) -> (Vec<EigenCheck>, Theorem1) {
    let consensus = is_consensus_only(gains);
    // The excluded zero eigenvalue: the one of least modulus.
    let excluded = if consensus {
        eigenvalues.iter().enumerate().min_by(|a, b| a.1.norm().total_cmp(&b.1.norm())).map(|(i, _)| i)
    } else {
        None
    };
    let mut checks = Vec::with_capacity(eigenvalues.len());
    let mut min_margin = f64::INFINITY;
    let mut max_re = f64::NEG_INFINITY;
    let mut all_hurwitz = true;
    for (idx, lam) in eigenvalues.iter().enumerate() {
        let (a, b) = (lam.re, lam.im);
        let a1 = gains.k2 + a * gains.k4;
        let b1 = b * gains.k4;
        let a2 = gains.k1 + a * gains.k3;
        let b2 = b * gains.k3;
        let (m1, m2) = hurwitz_margins(a1, b1, a2, b2);
        let hurwitz = m1 > 0.0 && m2 > 0.0;
        let roots = quadratic_roots(Complex::new(a1, b1), Complex::new(a2, b2));
        let included = excluded != Some(idx);
        if included {
            min_margin = min_margin.min(m1.min(m2));
            max_re = max_re.max(roots[0].re);
            all_hurwitz &= hurwitz;
        }
        checks.push(EigenCheck {
            lambda: (*lam).into(),
            included,
            a1,
            b1,
            a2,
            b2,
            m1,
            m2,
            hurwitz,
            roots: [roots[0].into(), roots[1].into()],
        });
    }
    let holds = all_hurwitz && (!consensus || spanning_tree);
    let decay_rate = if max_re == f64::NEG_INFINITY { f64::INFINITY } else { -max_re };
    (checks, Theorem1 { holds, min_margin, decay_rate })
}

/// Theorem 1(b) checker for one topology under the given gains.
pub fn check_topology(topology: &Topology, gains: &Gains) -> TopologyReport {
    let eig = laplacian_eigenvalues(topology);
    let roots0 = topology.spanning_tree_roots();
    let spanning_tree = !roots0.is_empty();
    let (checks, theorem1) = theorem1_from_eigenvalues(&eig, spanning_tree, gains);
    TopologyReport {
        name: topology.name().to_string(),
        agents: topology.agents(),
        spanning_tree,
        roots: roots0.iter().map(|r| r + 1).collect(),
        consensus_only: is_consensus_only(gains),
        eigenvalues: eig.into_iter().map(Cplx::from).collect(),
        checks,
        theorem1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;
    use crate::stability::error_matrix;
    use std::f64::consts::PI;

    fn sorted(mut v: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
        v.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
        v
    }

    /// Matches two multisets of complex numbers greedily within `tol`.
    fn assert_same_multiset(got: &[Complex<f64>], want: &[Complex<f64>], tol: f64) {
        assert_eq!(got.len(), want.len());
        let mut used = vec![false; want.len()];
        for g in got {
            let k = (0..want.len())
                .filter(|&k| !used[k])
                .min_by(|&a, &b| (want[a] - g).norm().total_cmp(&(want[b] - g).norm()))
                .unwrap();
            assert!((want[k] - g).norm() < tol, "{g} has no partner in {want:?}");
            used[k] = true;
        }
    }

    #[test]
    fn directed_ring_spectrum_is_one_minus_roots_of_unity() {
        for n in 2..=9 {
            let g = Topology::ring("ring", n).unwrap();
            let want: Vec<Complex<f64>> = (0..n)
                .map(|k| Complex::new(1.0, 0.0) - Complex::from_polar(1.0, 2.0 * PI * k as f64 / n as f64))
                .collect();
            assert_same_multiset(&laplacian_eigenvalues(&g), &want, 1e-9);
        }
    }

    #[test]
    fn star_and_complete_spectra() {
        for n in 2..=8 {
            let star = laplacian_eigenvalues(&Topology::star("s", n, n / 2).unwrap());
            let mut want = vec![Complex::new(1.0, 0.0); n - 1];
            want.push(Complex::new(0.0, 0.0));
            assert_same_multiset(&star, &want, 1e-9);
            let complete = laplacian_eigenvalues(&Topology::complete("k", n).unwrap());
            let mut want = vec![Complex::new(n as f64, 0.0); n - 1];
            want.push(Complex::new(0.0, 0.0));
            assert_same_multiset(&complete, &want, 1e-9);
        }
    }

    fn paper_topologies() -> Vec<Topology> {
        let e = |f: usize, t: usize| Edge { from: f - 1, to: t - 1, weight: 1.0 };
        vec![
            Topology::from_edges("G1", 5, &[e(1, 2), e(1, 3), e(2, 4), e(3, 5)]).unwrap(),
            Topology::from_edges("G2", 5, &[e(1, 2), e(2, 3), e(3, 4), e(4, 5), e(5, 1)]).unwrap(),
            Topology::from_edges("G3", 5, &[e(2, 1), e(3, 2), e(4, 3), e(5, 4), e(1, 5)]).unwrap(),
        ]
    }

    #[test]
    fn paper_set_satisfies_theorem1() {
        for g in paper_topologies() {
            let r = check_topology(&g, &Gains::PAPER);
            assert!(r.theorem1.holds, "{}: {:?}", r.name, r.theorem1);
            assert!(r.theorem1.min_margin > 0.0);
            assert!(r.spanning_tree);
            assert!(r.checks.iter().all(|c| c.included && c.hurwitz));
            // The decay rate equals −max Re eig(F_h) of the full 2N×2N error matrix.
            let f = error_matrix(&g.laplacian(), &Gains::PAPER);
            let max_re = matrix_eigenvalues(&f).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (r.theorem1.decay_rate + max_re).abs() < 1e-6,
                "{}: {} vs {}",
                r.name,
                r.theorem1.decay_rate,
                -max_re
            );
        }
        let r = check_topology(&paper_topologies()[0], &Gains::PAPER);
        assert_eq!(r.roots, vec![1]);
        // G1's eigenvalues are 0 and 1 (×4): λ = 1 gives z² + 3z + 1.5, slowest root
        // (−3 + √3)/2; λ = 0 gives (z + 1)². So the decay rate is (3 − √3)/2.
        assert!((r.theorem1.decay_rate - (3.0 - 3f64.sqrt()) / 2.0).abs() < 1e-6);
    }

    /// The roots of all the quadratics are exactly the eigenvalues of F_h (Kronecker structure).
    #[test]
    fn quadratic_roots_are_the_error_matrix_spectrum() {
        let g = Topology::from_edges(
            "w",
            4,
            &[
                Edge { from: 0, to: 1, weight: 1.5 },
                Edge { from: 1, to: 2, weight: 0.7 },
                Edge { from: 2, to: 3, weight: 2.0 },
                Edge { from: 3, to: 0, weight: 0.4 },
                Edge { from: 0, to: 2, weight: 1.0 },
            ],
        )
        .unwrap();
        let gains = Gains { k1: 0.8, k2: 1.1, k3: 0.6, k4: 0.9 };
        let r = check_topology(&g, &gains);
        let roots: Vec<Complex<f64>> =
            r.checks.iter().flat_map(|c| c.roots.iter().map(|&z| Complex::<f64>::from(z))).collect();
        let f = error_matrix(&g.laplacian(), &gains);
        assert_same_multiset(&sorted(roots), &matrix_eigenvalues(&f), 1e-6);
    }

    /// nalgebra's uncapped `complex_eigenvalues` never returns on this error matrix (the QR
    /// iteration does not converge on the exact ring structure); the capped route with its
    /// similarity-transform fallback must give the Theorem-1 roots.
    #[test]
    fn eigenvalues_of_a_matrix_where_plain_schur_stalls() {
        let gains = Gains { k1: 2.0, k2: 3.0, k3: 0.1, k4: 0.1 };
        let g2 = &paper_topologies()[1];
        let f = error_matrix(&g2.laplacian(), &gains);
        let eig = matrix_eigenvalues(&f);
        assert!(eig.iter().all(|z| z.re.is_finite() && z.im.is_finite()));
        let r = check_topology(g2, &gains);
        let roots: Vec<Complex<f64>> =
            r.checks.iter().flat_map(|c| c.roots.iter().map(|&z| Complex::<f64>::from(z))).collect();
        assert_same_multiset(&sorted(roots), &eig, 1e-6);
    }

    #[test]
    fn consensus_case_excludes_one_zero_and_needs_a_spanning_tree() {
        let gains = Gains { k1: 0.0, k2: 0.0, k3: 1.0, k4: 1.5 };
        let ring = check_topology(&Topology::ring("r", 5).unwrap(), &gains);
        assert!(ring.consensus_only);
        assert_eq!(ring.checks.iter().filter(|c| !c.included).count(), 1);
        let excluded = ring.checks.iter().find(|c| !c.included).unwrap();
        assert!(excluded.lambda.re.abs() < 1e-9 && excluded.lambda.im.abs() < 1e-9);
        assert!(ring.theorem1.holds);
        // No spanning tree: two zero eigenvalues, one of them still included -> fails.
        let split = Topology::from_edges(
            "split",
            4,
            &[Edge { from: 0, to: 1, weight: 1.0 }, Edge { from: 2, to: 3, weight: 1.0 }],
        )
        .unwrap();
        let r = check_topology(&split, &gains);
        assert!(!r.spanning_tree && !r.theorem1.holds);
        // k1 = 0 alone keeps λ = 0, whose quadratic z² + k2 z has a root at 0: fails.
        let r = check_topology(&Topology::ring("r", 5).unwrap(), &Gains { k1: 0.0, k2: 1.0, k3: 1.0, k4: 1.0 });
        assert!(!r.theorem1.holds);
        assert!(r.theorem1.decay_rate.abs() < 1e-9);
    }

    /// Large neighbour gains with small own gains can fail Theorem 1 on a ring (complex λ).
    #[test]
    fn theorem1_can_fail_on_a_ring() {
        // λ = 1 − e^{2πi/N}: with k4 = 0 the quadratic is z² + k2 z + (k1 + λk3); a large k3
        // and a small k2 put a root in the right half-plane.
        let gains = Gains { k1: 0.1, k2: 0.1, k3: 5.0, k4: 0.0 };
        let r = check_topology(&Topology::ring("r", 6).unwrap(), &gains);
        assert!(!r.theorem1.holds);
        assert!(r.theorem1.min_margin < 0.0);
        assert!(r.theorem1.decay_rate < 0.0);
        for c in &r.checks {
            assert_eq!(c.hurwitz, c.roots[0].re < 0.0);
        }
    }

    /// A k-nearest graph with many zero eigenvalues (sources) on which the QR iteration at the
    /// deflation tolerance ε stalls until its cap: the eigenvalues still come out, they satisfy
    /// tr L = Σλ and tr L² = Σλ², and 0 is simple exactly when there is a spanning tree
    /// (Lemma 1).
    #[test]
    fn laplacian_with_many_zero_eigenvalues_where_plain_qr_stalls() {
        let n = 100;
        let pos: Vec<crate::Vec3> = (1..=n)
            .map(|i| crate::Vec3::new(((i * 37) % 101) as f64 + 0.5, ((i * 53) % 97) as f64 + 0.25, (i % 7) as f64))
            .collect();
        let t = Topology::k_nearest("kn", &pos, 3, 1.0, false).unwrap();
        let l = t.laplacian();
        assert!(Schur::try_new(l.clone(), f64::EPSILON, 30 * n).is_none(), "this graph should stall plain QR");
        let eig = laplacian_eigenvalues(&t);
        assert!(eig.iter().all(|z| z.re.is_finite() && z.im.is_finite()));
        let sum: Complex<f64> = eig.iter().sum();
        let sq: Complex<f64> = eig.iter().map(|z| z * z).sum();
        assert!((sum - Complex::new(l.trace(), 0.0)).norm() < 1e-9 * l.trace());
        let l2 = (&l * &l).trace();
        assert!((sq - Complex::new(l2, 0.0)).norm() < 1e-9 * l2);
        let zeros = eig.iter().filter(|z| z.norm() == 0.0).count();
        assert!(zeros >= 1);
        assert_eq!(t.has_spanning_tree(), zeros == 1);
    }
}
