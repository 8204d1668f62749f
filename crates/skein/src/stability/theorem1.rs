//! Theorem 1(b) per topology (model §6): for every eigenvalue λ = a + i·b of L_h the quadratic
//! z² + (k2 + λk4)z + (k1 + λk3) must be Hurwitz, checked with Lemma 2's margins.
//!
//! # Where the eigenvalues come from, and what that costs
//! A dense eigen-decomposition of L (real Schur, [`matrix_eigenvalues`]) is O(N³) in time and
//! O(N²) in memory: measured 0.3 s at N = 500 and 2.6 s at N = 1000 on one core, so about
//! 45 minutes at N = 10 000. Two common structures give the spectrum exactly at
//! any N in O(N + E) instead ([`laplacian_spectrum`], [`SpectrumMethod`]):
//! - **acyclic** graphs (trees, stars, directed paths, leader–follower chains): ordering the
//!   agents topologically makes L triangular, so its eigenvalues are the in-degrees d_i;
//! - **circulant** graphs, where a_ij depends only on (i − j) mod N (directed and
//!   bidirectional rings, complete graphs with one weight): with c_m = a_{i, i−m},
//!   λ_k = Σ_m c_m (1 − e^{2πi·km/N}), k = 0..N−1 (DFT of the first row).
//!
//! Other graphs are decomposed densely up to a caller's limit (analyses use
//! [`MAX_DENSE_AGENTS`]) and otherwise reported as [`SpectrumMethod::Skipped`], with no
//! Theorem-1 verdict rather than a guessed one.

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

/// Largest N whose Laplacian spectrum `skein analyze` decomposes densely when no structure
/// applies ([`check_topology_sized`]; scenario validation uses a smaller limit): about 0.3 s of
/// real Schur on one core (2.6 s at N = 1000).
pub const MAX_DENSE_AGENTS: usize = 500;

/// How the eigenvalues of a Laplacian were obtained (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SpectrumMethod {
    /// Dense real Schur decomposition of L ([`laplacian_eigenvalues`]), O(N³).
    Dense,
    /// The graph has no directed cycle: the eigenvalues are the in-degrees d_i (exact).
    Acyclic,
    /// L is circulant: λ_k = Σ_m c_m (1 − e^{2πi·km/N}) (exact up to rounding of the sines).
    Circulant,
    /// Not computed: N is above the dense limit and no structure applies.
    Skipped,
}

/// A Laplacian spectrum and how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// The method used.
    pub method: SpectrumMethod,
    /// The eigenvalues, sorted by real then imaginary part; empty when skipped.
    pub eigenvalues: Vec<Complex<f64>>,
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
    /// How `eigenvalues` were obtained; `skipped` means they were not (module docs).
    pub spectrum: SpectrumMethod,
    /// The eigenvalues of L_h, sorted by real then imaginary part; empty when skipped.
    pub eigenvalues: Vec<Cplx>,
    /// Lemma 2 for each eigenvalue, in the order of `eigenvalues`.
    pub checks: Vec<EigenCheck>,
    /// The verdict; `None` when the spectrum was skipped (Theorem 1 was not decided).
    pub theorem1: Option<Theorem1>,
}

/// True when the gains are the consensus case k1 = k2 = 0 (model §5).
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

/// The exact spectrum of L from the graph's structure, when it is acyclic or circulant
/// (module docs); `None` otherwise. O(N + E) (plus a sort).
pub fn structured_eigenvalues(topology: &Topology) -> Option<(SpectrumMethod, Vec<Complex<f64>>)> {
    let n = topology.agents();
    let degree = |i: usize| topology.in_neighbours(i).iter().map(|(_, w)| w).sum::<f64>();
    let acyclic = is_acyclic(topology);
    let mut eig: Vec<Complex<f64>> = if acyclic {
        // Topological order makes L lower triangular: its diagonal, the in-degrees.
        (0..n).map(|i| Complex::new(degree(i), 0.0)).collect()
    } else {
        let offsets = circulant_offsets(topology)?;
        (0..n)
            .map(|k| {
                offsets.iter().fold(Complex::new(0.0, 0.0), |acc, &(m, c)| {
                    // Reduce k·m mod N in integers so that k = 0 gives exactly 0, and use
                    // 1 − cos θ = 2 sin²(θ/2) to keep small eigenvalues accurate.
                    let r = ((k as u128 * m as u128) % n as u128) as f64;
                    let theta = 2.0 * std::f64::consts::PI * r / n as f64;
                    let half = (0.5 * theta).sin();
                    acc + Complex::new(2.0 * c * half * half, -c * theta.sin())
                })
            })
            .collect()
    };
    eig.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    let method = if acyclic { SpectrumMethod::Acyclic } else { SpectrumMethod::Circulant };
    Some((method, eig))
}

/// Kahn's algorithm: true when the graph has no directed cycle.
fn is_acyclic(topology: &Topology) -> bool {
    let n = topology.agents();
    let mut indegree: Vec<usize> = (0..n).map(|i| topology.in_neighbours(i).len()).collect();
    let mut out: Vec<Vec<usize>> = vec![Vec::new(); n];
    for i in 0..n {
        for &(j, _) in topology.in_neighbours(i) {
            out[j].push(i);
        }
    }
    let mut ready: Vec<usize> = (0..n).filter(|&i| indegree[i] == 0).collect();
    let mut seen = 0;
    while let Some(j) = ready.pop() {
        seen += 1;
        for &i in &out[j] {
            indegree[i] -= 1;
            if indegree[i] == 0 {
                ready.push(i);
            }
        }
    }
    seen == n
}

/// When a_ij depends only on m = (i − j) mod N: the offsets m with their weights c_m.
fn circulant_offsets(topology: &Topology) -> Option<Vec<(usize, f64)>> {
    let n = topology.agents();
    let row = |i: usize| {
        let mut r: Vec<(usize, f64)> = topology.in_neighbours(i).iter().map(|&(j, w)| ((i + n - j) % n, w)).collect();
        r.sort_by_key(|&(m, _)| m);
        r
    };
    let first = row(0);
    (1..n).all(|i| row(i) == first).then_some(first)
}

/// How [`laplacian_spectrum`] would obtain the spectrum, without computing it: O(N + E).
pub fn spectrum_method(topology: &Topology, max_dense_agents: usize) -> SpectrumMethod {
    if is_acyclic(topology) {
        SpectrumMethod::Acyclic
    } else if circulant_offsets(topology).is_some() {
        SpectrumMethod::Circulant
    } else if topology.agents() <= max_dense_agents {
        SpectrumMethod::Dense
    } else {
        SpectrumMethod::Skipped
    }
}

/// The spectrum of L_h: exact from structure when the graph is acyclic or circulant (any N),
/// otherwise dense when N ≤ `max_dense_agents`, otherwise skipped (module docs).
pub fn laplacian_spectrum(topology: &Topology, max_dense_agents: usize) -> Spectrum {
    if let Some((method, eigenvalues)) = structured_eigenvalues(topology) {
        return Spectrum { method, eigenvalues };
    }
    if topology.agents() <= max_dense_agents {
        return Spectrum { method: SpectrumMethod::Dense, eigenvalues: laplacian_eigenvalues(topology) };
    }
    Spectrum { method: SpectrumMethod::Skipped, eigenvalues: Vec::new() }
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

/// Theorem 1(b) checker for one topology under the given gains, at any cost: the spectrum is
/// exact from structure or dense ([`laplacian_spectrum`] without a limit), so the verdict is
/// always `Some`.
pub fn check_topology(topology: &Topology, gains: &Gains) -> TopologyReport {
    check_topology_sized(topology, gains, usize::MAX)
}

/// [`check_topology`] that decomposes L densely only up to `max_dense_agents` agents (e.g.
/// [`MAX_DENSE_AGENTS`]); past that, without structure, the report has
/// `spectrum = Skipped`, no eigenvalues and `theorem1 = None`.
pub fn check_topology_sized(topology: &Topology, gains: &Gains, max_dense_agents: usize) -> TopologyReport {
    check_topology_with(topology, gains, laplacian_spectrum(topology, max_dense_agents))
}

/// Theorem 1(b) on `topology` from its already computed `spectrum` ([`laplacian_spectrum`]).
pub fn check_topology_with(topology: &Topology, gains: &Gains, spectrum: Spectrum) -> TopologyReport {
    let roots0 = topology.spanning_tree_roots();
    let spanning_tree = !roots0.is_empty();
    let (checks, theorem1) = match spectrum.method {
        SpectrumMethod::Skipped => (Vec::new(), None),
        _ => {
            let (c, t) = theorem1_from_eigenvalues(&spectrum.eigenvalues, spanning_tree, gains);
            (c, Some(t))
        }
    };
    TopologyReport {
        name: topology.name().to_string(),
        agents: topology.agents(),
        spanning_tree,
        roots: roots0.iter().map(|r| r + 1).collect(),
        consensus_only: is_consensus_only(gains),
        spectrum: spectrum.method,
        eigenvalues: spectrum.eigenvalues.into_iter().map(Cplx::from).collect(),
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
            assert!(r.theorem1.unwrap().holds, "{}: {:?}", r.name, r.theorem1);
            assert!(r.theorem1.unwrap().min_margin > 0.0);
            assert!(r.spanning_tree);
            assert!(r.checks.iter().all(|c| c.included && c.hurwitz));
            // The decay rate equals −max Re eig(F_h) of the full 2N×2N error matrix.
            let f = error_matrix(&g.laplacian(), &Gains::PAPER);
            let max_re = matrix_eigenvalues(&f).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (r.theorem1.unwrap().decay_rate + max_re).abs() < 1e-6,
                "{}: {} vs {}",
                r.name,
                r.theorem1.unwrap().decay_rate,
                -max_re
            );
        }
        let r = check_topology(&paper_topologies()[0], &Gains::PAPER);
        assert_eq!(r.roots, vec![1]);
        // G1's eigenvalues are 0 and 1 (×4): λ = 1 gives z² + 3z + 1.5, slowest root
        // (−3 + √3)/2; λ = 0 gives (z + 1)². So the decay rate is (3 − √3)/2.
        assert!((r.theorem1.unwrap().decay_rate - (3.0 - 3f64.sqrt()) / 2.0).abs() < 1e-6);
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
        assert!(ring.theorem1.unwrap().holds);
        // No spanning tree: two zero eigenvalues, one of them still included -> fails.
        let split = Topology::from_edges(
            "split",
            4,
            &[Edge { from: 0, to: 1, weight: 1.0 }, Edge { from: 2, to: 3, weight: 1.0 }],
        )
        .unwrap();
        let r = check_topology(&split, &gains);
        assert!(!r.spanning_tree && !r.theorem1.unwrap().holds);
        // k1 = 0 alone keeps λ = 0, whose quadratic z² + k2 z has a root at 0: fails.
        let r = check_topology(&Topology::ring("r", 5).unwrap(), &Gains { k1: 0.0, k2: 1.0, k3: 1.0, k4: 1.0 });
        assert!(!r.theorem1.unwrap().holds);
        assert!(r.theorem1.unwrap().decay_rate.abs() < 1e-9);
    }

    /// Large neighbour gains with small own gains can fail Theorem 1 on a ring (complex λ).
    #[test]
    fn theorem1_can_fail_on_a_ring() {
        // λ = 1 − e^{2πi/N}: with k4 = 0 the quadratic is z² + k2 z + (k1 + λk3); a large k3
        // and a small k2 put a root in the right half-plane.
        let gains = Gains { k1: 0.1, k2: 0.1, k3: 5.0, k4: 0.0 };
        let r = check_topology(&Topology::ring("r", 6).unwrap(), &gains);
        assert!(!r.theorem1.unwrap().holds);
        assert!(r.theorem1.unwrap().min_margin < 0.0);
        assert!(r.theorem1.unwrap().decay_rate < 0.0);
        for c in &r.checks {
            assert_eq!(c.hurwitz, c.roots[0].re < 0.0);
        }
    }

    /// The exact spectra from structure agree with the dense decomposition.
    #[test]
    fn structured_spectra_match_the_dense_ones() {
        let e = |from: usize, to: usize, weight: f64| Edge { from, to, weight };
        let mut cases: Vec<(Topology, SpectrumMethod)> = Vec::new();
        for n in [2, 3, 5, 8] {
            cases.push((Topology::ring("ring", n).unwrap(), SpectrumMethod::Circulant));
            cases.push((Topology::complete("k", n).unwrap(), SpectrumMethod::Circulant));
            cases.push((Topology::star("s", n, n - 1).unwrap(), SpectrumMethod::Acyclic));
            cases.push((Topology::line("l", n).unwrap(), SpectrumMethod::Acyclic));
            // Weighted circulant with two offsets, and a bidirectional ring.
            let two: Vec<Edge> = (0..n).flat_map(|j| [e(j, (j + 1) % n, 1.5), e(j, (j + 3) % n, 0.4)]).collect();
            if n > 3 {
                cases.push((Topology::from_edges("two", n, &two).unwrap(), SpectrumMethod::Circulant));
            }
            let both: Vec<Edge> = (0..n).flat_map(|j| [e(j, (j + 1) % n, 0.7), e((j + 1) % n, j, 0.7)]).collect();
            if n > 2 {
                cases.push((Topology::from_edges("both", n, &both).unwrap(), SpectrumMethod::Circulant));
            }
        }
        // A weighted DAG that is neither a tree nor a path.
        let dag = [e(0, 1, 1.5), e(0, 2, 0.7), e(1, 2, 2.0), e(2, 3, 0.4), e(1, 3, 1.0), e(4, 3, 3.0)];
        cases.push((Topology::from_edges("dag", 5, &dag).unwrap(), SpectrumMethod::Acyclic));
        for (t, want) in &cases {
            let (method, eig) = structured_eigenvalues(t).unwrap_or_else(|| panic!("{} has structure", t.name()));
            assert_eq!(method, *want, "{} (N = {})", t.name(), t.agents());
            // Power sums tr(L^k) = Σ λ^k for k = 1..N fix the multiset (Newton's identities),
            // independently of any eigen-solver.
            let l = t.laplacian();
            let mut lk = l.clone();
            for k in 1..=t.agents() {
                let sum: Complex<f64> = eig.iter().map(|z| z.powu(k as u32)).sum();
                let scale = eig.iter().map(|z| z.norm().powi(k as i32)).sum::<f64>().max(1.0);
                assert!((sum - Complex::new(lk.trace(), 0.0)).norm() < 1e-12 * scale, "{} k = {k}", t.name());
                lk = &lk * &l;
            }
            // Circulant Laplacians are normal, so the dense QR is accurate for them; trees have
            // Jordan blocks (in-degree 1 repeated), where it is off by ε^{1/k}.
            if method == SpectrumMethod::Circulant {
                assert_same_multiset(&eig, &laplacian_eigenvalues(t), 1e-9);
            }
            // L·1 = 0 shows up as an exact zero.
            assert!(eig.iter().any(|z| z.re == 0.0 && z.im == 0.0), "{}", t.name());
        }
        // A graph with a cycle that is not circulant has no structured spectrum.
        let g = Topology::from_edges("w", 3, &[e(0, 1, 1.0), e(1, 2, 1.0), e(2, 0, 2.0)]).unwrap();
        assert!(structured_eigenvalues(&g).is_none());
        assert_eq!(laplacian_spectrum(&g, 2).method, SpectrumMethod::Skipped);
        assert!(laplacian_spectrum(&g, 2).eigenvalues.is_empty());
        assert_eq!(laplacian_spectrum(&g, 3).method, SpectrumMethod::Dense);
        let r = check_topology_sized(&g, &Gains::PAPER, 2);
        assert!(r.theorem1.is_none() && r.checks.is_empty());
    }

    /// Large rings and trees get their exact spectrum without any dense matrix: the ring's
    /// slowest nonzero eigenvalue 1 − e^{2πi/N} is resolved even at N = 10⁵ (|λ| ≈ 6e-5).
    #[test]
    fn structured_spectra_at_large_n() {
        let n = 100_000;
        let ring = Topology::ring("ring", n).unwrap();
        let s = laplacian_spectrum(&ring, 0);
        assert_eq!(s.method, SpectrumMethod::Circulant);
        assert_eq!(s.eigenvalues.len(), n);
        assert_eq!(s.eigenvalues.iter().filter(|z| z.norm() == 0.0).count(), 1);
        let want = Complex::new(1.0, 0.0) - Complex::from_polar(1.0, 2.0 * PI / n as f64);
        let best = s.eigenvalues.iter().map(|z| (z - want).norm() / want.norm()).fold(f64::INFINITY, f64::min);
        assert!(best < 1e-9, "{best}");
        let r = check_topology_sized(&ring, &Gains::PAPER, 0);
        assert!(r.theorem1.unwrap().holds);
        let star = laplacian_spectrum(&Topology::star("s", n, 0).unwrap(), 0);
        assert_eq!(star.method, SpectrumMethod::Acyclic);
        assert_eq!(star.eigenvalues.iter().filter(|z| z.re == 1.0).count(), n - 1);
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
