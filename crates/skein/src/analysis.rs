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

/// Theorem 3 as `skein analyze` reports it: the certificate plus the schedule's own dwell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LyapunovSummary {
    /// A common quadratic Lyapunov function exists (any switching is stable).
    pub common_exists: bool,
    /// Its best certified rate α (1/s).
    pub common_alpha: Option<f64>,
    /// A verified certificate is reported.
    pub certified: bool,
    /// The certificate's α (1/s).
    pub alpha: f64,
    /// The certificate's μ (1 with a common P).
    pub mu: f64,
    /// Smallest certified dwell time τ* = ln μ/α (s); 0 with a common P.
    pub min_dwell_s: Option<f64>,
    /// The switching signal's dwell τ_d (s); `None` when it never switches.
    pub schedule_dwell_s: Option<f64>,
    /// τ_d > τ* (or no switching at all, or a common P).
    pub dwell_ok: bool,
    /// Guaranteed decay rate of V, α − ln μ/τ_d (1/s), when `dwell_ok`.
    pub guaranteed_rate: Option<f64>,
    /// −max Re eig(F_h) per topology (1/s).
    pub decay_rates: Vec<f64>,
    /// Error coordinates of the matrices (full ε, or the disagreement η when k1 = k2 = 0).
    pub coordinates: Option<crate::stability::Coordinates>,
    /// Topologies the switching signal uses, in the order of `P` (Theorem 3 is about these).
    pub modes: Vec<String>,
    /// The P_h (2N×2N per axis, rows), certifying `alpha` and `mu`.
    #[serde(rename = "P")]
    pub p: Vec<Vec<Vec<f64>>>,
    /// The certificate re-checked with plain eigenvalues.
    pub check: crate::stability::CertificateCheck,
}

/// Everything `skein analyze` reports (SPEC §5).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalysisReport {
    /// Scenario name.
    pub scenario: String,
    /// Gains analysed.
    pub gains: crate::protocol::Gains,
    /// Theorem 1(b) per topology.
    pub topologies: Vec<crate::stability::TopologyReport>,
    /// Theorem 1(a) on the references.
    pub feasibility: Feasibility,
    /// Jumps at phase changes.
    pub continuity: Vec<Continuity>,
    /// Theorem 3.
    pub lyapunov: LyapunovSummary,
}

impl AnalysisReport {
    /// Theorem 1 holds on every topology (false where it was not decided).
    pub fn theorem1_holds(&self) -> bool {
        self.topologies.iter().all(|t| t.theorem1.is_some_and(|t| t.holds))
    }

    /// Every reference change is continuous.
    pub fn continuous(&self) -> bool {
        self.continuity.iter().all(|c| c.continuous)
    }
}

/// Analyses a whole system: Theorem 1 per topology, the references, and Theorem 3 on the
/// topology set with the realised switching signal's dwell.
pub fn analyze(system: &crate::sim::System, settings: &crate::stability::LmiSettings) -> AnalysisReport {
    use crate::stability::{analyse_topologies, check_topology, error_system, verify_certificate};
    let gains = *system.gains();
    let topologies: Vec<_> = system.topologies().iter().map(|t| check_topology(t, &gains)).collect();
    let horizon = system.steps() as f64 * system.sim().dt_s;
    // Only the modes the signal actually uses matter for Theorem 3.
    let mut used: Vec<usize> = system.schedule().pieces().map(|(_, m)| m).collect();
    used.sort_unstable();
    used.dedup();
    let set: Vec<_> = used.iter().map(|&m| system.topologies()[m].clone()).collect();
    let report = analyse_topologies(&set, &gains, settings);
    let check = verify_certificate(&error_system(&set, &gains).matrices, &report);
    let schedule_dwell_s = system.schedule().dwell_time();
    let dwell_ok = report.certified && (report.common_exists || schedule_dwell_s.is_none_or(|d| report.dwell_ok(d)));
    let guaranteed_rate = if !dwell_ok {
        None
    } else if report.common_exists || schedule_dwell_s.is_none() {
        Some(report.alpha)
    } else {
        schedule_dwell_s.and_then(|d| report.guaranteed_rate(d))
    };
    AnalysisReport {
        scenario: system.name.clone(),
        gains,
        topologies,
        feasibility: feasibility(system.plan(), horizon, 2000),
        continuity: continuity(system.plan()),
        lyapunov: LyapunovSummary {
            common_exists: report.common_exists,
            common_alpha: report.common_alpha,
            certified: report.certified,
            alpha: report.alpha,
            mu: report.mu,
            min_dwell_s: report.min_dwell_s,
            schedule_dwell_s,
            dwell_ok,
            guaranteed_rate,
            decay_rates: report.decay_rates.clone(),
            coordinates: report.coordinates,
            modes: set.iter().map(|t| t.name().to_string()).collect(),
            p: report.p.clone(),
            check,
        },
    }
}
