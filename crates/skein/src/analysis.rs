//! Checks on a scenario's references that the stability results assume (SPEC §3, §5):
//! feasibility (Theorem 1(a)) and continuity at phase changes (Theorems 2–3).

use crate::reference::FormationPlan;
use serde::{Deserialize, Serialize};

/// Finite-difference step for the feasibility check (s).
const FD_STEP_S: f64 = 1e-4;
/// Mismatch below which a reference counts as feasible (m/s, m/s²): far above the central
/// difference's truncation and rounding error for smooth references, far below any modelling slip.
pub const FEASIBILITY_TOL: f64 = 1e-5;

/// Theorem 1(a) in one phase: how far the reference's stated derivatives are from the
/// derivatives of its position and velocity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseFeasibility {
    /// Phase index k (0-based).
    pub phase: usize,
    /// Phase start (s).
    pub start_s: f64,
    /// Phase end (s): the next phase's start, or the horizon.
    pub end_s: f64,
    /// max over agents and samples of ‖r_iv − d r_ip/dt‖ (m/s).
    pub max_velocity_mismatch: f64,
    /// max over agents and samples of ‖r_ia − d r_iv/dt‖ (m/s²).
    pub max_acceleration_mismatch: f64,
}

/// Theorem 1(a) over the whole plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feasibility {
    /// Whether every mismatch is below [`FEASIBILITY_TOL`].
    pub holds: bool,
    /// Largest velocity mismatch over phases (m/s).
    pub max_velocity_mismatch: f64,
    /// Largest acceleration mismatch over phases (m/s²).
    pub max_acceleration_mismatch: f64,
    /// Per phase.
    pub phases: Vec<PhaseFeasibility>,
}

/// The reference's jump at one phase change (SPEC §3 continuity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Continuity {
    /// Phase index k ≥ 1 that starts here.
    pub phase: usize,
    /// t_k (s).
    pub time_s: f64,
    /// max over agents of ‖r_ip(t_k⁺) − r_ip(t_k⁻)‖ (m).
    pub position_jump_m: f64,
    /// max over agents of ‖r_iv(t_k⁺) − r_iv(t_k⁻)‖ (m/s).
    pub velocity_jump_mps: f64,
    /// False when a jump breaks the continuity that Theorems 2–3 assume.
    pub continuous: bool,
}

/// Checks Theorem 1(a) on `samples` instants per phase over [0, horizon_s] by central
/// differences of the reference itself (never of the simulation).
pub fn feasibility(plan: &FormationPlan, horizon_s: f64, samples: usize) -> Feasibility {
    let phases = plan.phases();
    let mut out = Vec::with_capacity(phases.len());
    let h = FD_STEP_S;
    for (k, ph) in phases.iter().enumerate() {
        let end = phases.get(k + 1).map_or(horizon_s, |n| n.start_s).max(ph.start_s);
        let (mut mv, mut ma) = (0.0f64, 0.0f64);
        // Stay 2h inside the phase so every difference sees one phase only.
        let (lo, hi) = (ph.start_s + 2.0 * h, end - 2.0 * h);
        if hi > lo {
            for s in 0..samples {
                let t = lo + (hi - lo) * (s as f64 + 0.5) / samples as f64;
                for i in 0..plan.agents() {
                    let (r, rp, rm) = (plan.reference(i, t), plan.reference(i, t + h), plan.reference(i, t - h));
                    mv = mv.max((r.v - (rp.p - rm.p) / (2.0 * h)).norm());
                    ma = ma.max((r.a - (rp.v - rm.v) / (2.0 * h)).norm());
                }
            }
        }
        out.push(PhaseFeasibility {
            phase: k,
            start_s: ph.start_s,
            end_s: end,
            max_velocity_mismatch: mv,
            max_acceleration_mismatch: ma,
        });
    }
    let mv = out.iter().map(|p| p.max_velocity_mismatch).fold(0.0, f64::max);
    let ma = out.iter().map(|p| p.max_acceleration_mismatch).fold(0.0, f64::max);
    Feasibility {
        holds: mv < FEASIBILITY_TOL && ma < FEASIBILITY_TOL,
        max_velocity_mismatch: mv,
        max_acceleration_mismatch: ma,
        phases: out,
    }
}

/// The jump at every phase change; `continuous` when both jumps are below 1e-9.
pub fn continuity(plan: &FormationPlan) -> Vec<Continuity> {
    (1..plan.phases().len())
        .map(|k| {
            let (pj, vj) = plan.jump_at(k);
            Continuity {
                phase: k,
                time_s: plan.phases()[k].start_s,
                position_jump_m: pj,
                velocity_jump_mps: vj,
                continuous: pj < 1e-9 && vj < 1e-9,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Centre, Phase, Shape, Transition};
    use crate::Vec3;

    fn plan(transition: Transition, shift: f64) -> FormationPlan {
        let c = Centre::helix(Vec3::new(0.0, 0.0, 2.0), 4.0, 0.3, 0.0, 0.1);
        let p0 = Phase {
            start_s: 0.0,
            centre: c.clone(),
            offsets: Shape::Polygon { radius: 2.0, phase_deg: 0.0 }.offsets(4).unwrap(),
            transition: Transition::Hard,
        };
        let p1 = Phase {
            start_s: 10.0,
            centre: Centre { time_shift_s: shift, ..c },
            offsets: Shape::Line { spacing: 2.5, direction: [1.0, 0.0, 0.0] }.offsets(4).unwrap(),
            transition,
        };
        FormationPlan::new(4, vec![p0, p1]).unwrap()
    }

    #[test]
    fn analytic_references_are_feasible() {
        let f = feasibility(&plan(Transition::Smooth { duration_s: 4.0 }, 2.0), 30.0, 400);
        assert!(f.holds, "{f:?}");
        assert_eq!(f.phases.len(), 2);
        assert_eq!(f.phases[1].end_s, 30.0);
    }

    #[test]
    fn hard_switch_is_flagged_and_smooth_is_not() {
        let hard = continuity(&plan(Transition::Hard, 2.0));
        assert_eq!(hard.len(), 1);
        assert!(!hard[0].continuous && hard[0].position_jump_m > 0.5 && hard[0].velocity_jump_mps > 0.0);
        let smooth = continuity(&plan(Transition::Smooth { duration_s: 4.0 }, 2.0));
        assert!(smooth[0].continuous, "{smooth:?}");
    }
}
