//! The distributed formation protocol (paper eq. 3, model §5).
//!
//! ```text
//! u_i = r_ia − k1·e_i^p − k2·e_i^v − Σ_j a_ij^σ(t) [ k3·(e_i^p − e_j^p) + k4·(e_i^v − e_j^v) ]
//! ```
//! with e_i^p = p_i − r_ip and e_i^v = v_i − r_iv.

use crate::graph::Topology;
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Protocol gains k1..k4 (model §5). All must be finite and ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Own position-error gain k1 (1/s²).
    pub k1: f64,
    /// Own velocity-error gain k2 (1/s).
    pub k2: f64,
    /// Neighbour position-error gain k3 (1/s²).
    pub k3: f64,
    /// Neighbour velocity-error gain k4 (1/s).
    pub k4: f64,
}

impl Gains {
    /// The paper's gains as model §8 fixes them: k1 = 1, k2 = 2, k3 = 0.5, k4 = 1.
    pub const PAPER: Gains = Gains { k1: 1.0, k2: 2.0, k3: 0.5, k4: 1.0 };

    /// The gains as an array [k1, k2, k3, k4].
    pub fn as_array(&self) -> [f64; 4] {
        [self.k1, self.k2, self.k3, self.k4]
    }
}

/// Per-agent tracking errors e^p = p − r_p (m) and e^v = v − r_v (m/s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrackingError {
    /// Position error e^p (m).
    pub ep: Vec3,
    /// Velocity error e^v (m/s).
    pub ev: Vec3,
}

/// Computes û_i for every agent under the active topology (paper eq. 3).
///
/// `errors[i]` are the agents' tracking errors and `ref_acc[i]` their reference accelerations
/// r_ia (m/s²); the result goes to `out` (m/s²).
pub fn protocol_inputs(
    gains: &Gains,
    topology: &Topology,
    errors: &[TrackingError],
    ref_acc: &[Vec3],
    out: &mut [Vec3],
) {
    for (i, o) in out.iter_mut().enumerate() {
        let neighbours = topology.in_neighbours(i).iter().map(|&(j, a)| (a, errors[j]));
        *o = protocol_input(gains, errors[i], ref_acc[i], neighbours);
    }
}

/// One agent's input, paper eq. 3 (m/s²): its reference acceleration `ref_acc` (m/s²), its own
/// error `e` and, for each in-neighbour j, the edge weight a_ij and the neighbour's error e_j:
/// û_i = r_ia − k1·e_ip − k2·e_iv − Σ_j a_ij (k3 (e_ip − e_jp) + k4 (e_iv − e_jv)).
#[inline]
pub fn protocol_input(
    gains: &Gains,
    e: TrackingError,
    ref_acc: Vec3,
    neighbours: impl Iterator<Item = (f64, TrackingError)>,
) -> Vec3 {
    let mut u = ref_acc - e.ep * gains.k1 - e.ev * gains.k2;
    for (a, ej) in neighbours {
        u -= ((e.ep - ej.ep) * gains.k3 + (e.ev - ej.ev) * gains.k4) * a;
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;
    use nalgebra::DMatrix;

    /// The stacked per-axis closed loop must be ε̇ = F ε with
    /// F = I ⊗ [[0,1],[−k1,−k2]] − L ⊗ [[0,0],[k3,k4]] (model §5).
    #[test]
    fn protocol_matches_stacked_error_matrix() {
        let g = Topology::from_edges(
            "t",
            3,
            &[
                Edge { from: 0, to: 1, weight: 1.0 },
                Edge { from: 1, to: 2, weight: 2.0 },
                Edge { from: 2, to: 0, weight: 0.5 },
            ],
        )
        .unwrap();
        let k = Gains { k1: 1.3, k2: 0.7, k3: 0.4, k4: 1.1 };
        let errs: Vec<TrackingError> = (0..3)
            .map(|i| TrackingError {
                ep: Vec3::new(0.3 * i as f64 - 0.2, 1.0, -0.5 * i as f64),
                ev: Vec3::new(0.1, -0.4 * i as f64, 0.25),
            })
            .collect();
        let racc = vec![Vec3::zeros(); 3];
        let mut u = vec![Vec3::zeros(); 3];
        protocol_inputs(&k, &g, &errs, &racc, &mut u);
        let l = g.laplacian();
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -k.k1, -k.k2]);
        let b = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, k.k3, k.k4]);
        let f = DMatrix::<f64>::identity(3, 3).kronecker(&a) - l.kronecker(&b);
        for axis in 0..3 {
            let eps = DMatrix::from_iterator(6, 1, errs.iter().flat_map(|e| [e.ep[axis], e.ev[axis]]));
            let deps = &f * eps;
            for (i, ui) in u.iter().enumerate() {
                // ė^v_i = u_i − r_ia = u_i here.
                assert!((deps[2 * i + 1] - ui[axis]).abs() < 1e-12);
                assert!((deps[2 * i] - errs[i].ev[axis]).abs() < 1e-12);
            }
        }
    }
}
