//! Stability analysis: the paper's Lemma 2 and Theorems 1 and 3 (model §6), with checkable
//! certificates, and a gain design on top.
//!
//! - [`lemma2`]: the Hurwitz test of a complex quadratic and its closed-form roots;
//! - [`theorem1`]: per-topology check of Theorem 1(b) from the Laplacian spectrum;
//! - [`lmi`]: a small dense SDP solver in pure Rust (log-det barrier, Newton centering);
//! - [`lyapunov`]: Theorem 3 — a common Lyapunov function and its best rate α, otherwise the
//!   smallest certified dwell time τ* = min_α ln μ*(α)/α with multiple Lyapunov functions, and
//!   an independent eigenvalue check of every certificate;
//! - [`design`]: a gain search that keeps Theorem 1 on every topology and maximises the
//!   certified rate;
//! - [`sampled`]: the protocol under sample-and-hold at step dt — the spectral radius of the
//!   discrete error system per topology and the largest stable dt;
//! - `oracle` (feature `sdp-oracle`): the same SDPs solved by Clarabel, to test [`lmi`].
//!
//! # Error coordinates
//! Per axis the stacked error ε = [e1p, e1v, e2p, e2v, …] obeys ε̇ = F_h ε with
//! F_h = I_N ⊗ [[0, 1], [−k1, −k2]] − L_h ⊗ [[0, 0], [k3, k4]] ([`error_matrix`]).
//!
//! When k1, k2 > 0 (the paper's case) everything is done on this full 2N×2N system.
//!
//! When k1 = k2 = 0 (pure formation consensus) the consensus subspace {1 ⊗ w : w ∈ R²} is
//! invariant under every F_h and carries the double integrator, so it is marginal and no
//! Lyapunov inequality can hold on the full system. The analysis then uses the *disagreement*
//! system: with Q an N×(N−1) orthonormal basis of 1^⊥ ([`disagreement_basis`], Helmert
//! columns), η = (Qᵀ ⊗ I₂)ε obeys exactly η̇ = F̃_h η with
//!
//! ```text
//!   F̃_h = (Qᵀ ⊗ I₂) F_h (Q ⊗ I₂) = I ⊗ [[0, 1], [0, 0]] − (QᵀL_hQ) ⊗ [[0, 0], [k3, k4]]
//! ```
//!
//! ([`reduced_error_matrix`]), because F_h maps the consensus subspace into itself and
//! Qᵀ1 = 0. η is the error modulo a common offset, so η → 0 means the agents agree on their
//! errors (the shape is kept). The eigenvalues of QᵀL_hQ are those of L_h without one zero, and
//! Q is the same for all modes, so Theorem 3 applies to F̃_h under any switching. In the mixed
//! cases (only one of k1, k2 zero) λ = 0 stays in and Theorem 1 fails, as it should.

// `!(x > 0.0)` is used on purpose throughout: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod design;
pub mod lemma2;
pub mod lmi;
pub mod lyapunov;
#[cfg(feature = "sdp-oracle")]
pub mod oracle;
pub mod sampled;
pub mod theorem1;

pub use design::{design_gains, DesignObjective, DesignReport, DesignSettings, GainBounds};
pub use lemma2::{hurwitz_margins, is_hurwitz, quadratic_roots, Cplx};
pub use lyapunov::{
    analyse_switching, analyse_topologies, analyse_topologies_observed, find_certificate, verify_certificate,
    CertificateCheck, LmiOutcome, LmiSettings, LyapunovReport, Work,
};
pub use theorem1::{
    check_topology, check_topology_sized, laplacian_eigenvalues, laplacian_spectrum, EigenCheck, Spectrum,
    SpectrumMethod, Theorem1, TopologyReport, MAX_DENSE_AGENTS,
};

use crate::graph::Topology;
use crate::protocol::Gains;
use nalgebra::DMatrix;
use serde::Serialize;

/// F = I_N ⊗ [[0, 1], [−k1, −k2]] − L ⊗ [[0, 0], [k3, k4]] (2N×2N, ε = [e1p, e1v, e2p, …]).
pub fn error_matrix(laplacian: &DMatrix<f64>, gains: &Gains) -> DMatrix<f64> {
    let n = laplacian.nrows();
    let mut f = DMatrix::zeros(2 * n, 2 * n);
    for i in 0..n {
        f[(2 * i, 2 * i + 1)] = 1.0;
        f[(2 * i + 1, 2 * i)] = -gains.k1;
        f[(2 * i + 1, 2 * i + 1)] = -gains.k2;
        for j in 0..n {
            f[(2 * i + 1, 2 * j)] -= laplacian[(i, j)] * gains.k3;
            f[(2 * i + 1, 2 * j + 1)] -= laplacian[(i, j)] * gains.k4;
        }
    }
    f
}

/// An N×(N−1) orthonormal basis of the complement of 1: Helmert columns
/// q_k = (1, …, 1, −k, 0, …, 0)/√(k(k+1)) with k ones, k = 1..N−1.
pub fn disagreement_basis(n: usize) -> DMatrix<f64> {
    let mut q = DMatrix::zeros(n, n.saturating_sub(1));
    for k in 1..n {
        let s = 1.0 / ((k * (k + 1)) as f64).sqrt();
        for i in 0..k {
            q[(i, k - 1)] = s;
        }
        q[(k, k - 1)] = -(k as f64) * s;
    }
    q
}

/// The disagreement error matrix F̃ = (Qᵀ ⊗ I₂) F (Q ⊗ I₂), 2(N−1)×2(N−1) (see the module
/// docs), with Q = [`disagreement_basis`].
pub fn reduced_error_matrix(laplacian: &DMatrix<f64>, gains: &Gains) -> DMatrix<f64> {
    let n = laplacian.nrows();
    let q = disagreement_basis(n);
    let t = q.kronecker(&DMatrix::<f64>::identity(2, 2));
    t.transpose() * error_matrix(laplacian, gains) * t
}

/// Which error coordinates an analysis used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Coordinates {
    /// The full 2N-dimensional ε (k1, k2 not both zero).
    Full,
    /// The 2(N−1)-dimensional disagreement η = (Qᵀ ⊗ I₂)ε (k1 = k2 = 0).
    Disagreement,
}

/// The per-axis error system matrices of a set of topologies under given gains.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorSystem {
    /// Full or disagreement coordinates (see the module docs).
    pub coordinates: Coordinates,
    /// F_h (or F̃_h), one per topology, in the order given.
    pub matrices: Vec<DMatrix<f64>>,
}

/// Builds F_h for every topology: full coordinates unless k1 = k2 = 0, then disagreement
/// coordinates.
pub fn error_system(topologies: &[Topology], gains: &Gains) -> ErrorSystem {
    let consensus = theorem1::is_consensus_only(gains);
    let matrices = topologies
        .iter()
        .map(|t| {
            let l = t.laplacian();
            if consensus {
                reduced_error_matrix(&l, gains)
            } else {
                error_matrix(&l, gains)
            }
        })
        .collect();
    ErrorSystem { coordinates: if consensus { Coordinates::Disagreement } else { Coordinates::Full }, matrices }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helmert_basis_is_orthonormal_and_orthogonal_to_ones() {
        for n in 1..8 {
            let q = disagreement_basis(n);
            let qtq = q.transpose() * &q;
            assert!((qtq - DMatrix::<f64>::identity(n - 1, n - 1)).norm() < 1e-12);
            let ones = DMatrix::from_element(n, 1, 1.0);
            assert!((q.transpose() * ones).norm() < 1e-12);
        }
    }

    #[test]
    fn reduced_matrix_drops_exactly_the_consensus_eigenvalues() {
        let g = Topology::ring("r", 5).unwrap();
        let gains = Gains { k1: 0.0, k2: 0.0, k3: 0.7, k4: 1.2 };
        let full = theorem1::matrix_eigenvalues(&error_matrix(&g.laplacian(), &gains));
        let red = theorem1::matrix_eigenvalues(&reduced_error_matrix(&g.laplacian(), &gains));
        assert_eq!(red.len(), full.len() - 2);
        // The full spectrum has the double zero of the consensus double integrator; the
        // reduced one is strictly stable and equals the rest.
        assert_eq!(full.iter().filter(|z| z.norm() < 1e-6).count(), 2);
        assert!(red.iter().all(|z| z.re < -1e-6));
        for z in &red {
            assert!(full.iter().any(|w| (w - z).norm() < 1e-6));
        }
        // Exactness of the quotient: (Qᵀ⊗I) F = F̃ (Qᵀ⊗I).
        let q = disagreement_basis(5).kronecker(&DMatrix::<f64>::identity(2, 2));
        let f = error_matrix(&g.laplacian(), &gains);
        let ft = reduced_error_matrix(&g.laplacian(), &gains);
        assert!((q.transpose() * &f - &ft * q.transpose()).norm() < 1e-12);
    }
}
