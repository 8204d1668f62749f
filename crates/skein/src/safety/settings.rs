//! What the safety filter is configured with: barrier kind, mode, solver, shares, obstacles,
//! limits (model §7), and the bounds derived from them.

use super::robust::{RobustSecondOrderCbf, StateErrors};
use super::{Barrier, CbfKind, Constraint, DeadlockSettings, INPUT_LIMIT_MPS2};
use crate::qp::{ClarabelSolver, DualActiveSetSolver, QpSolver};
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// One QP over all agents, or one small QP per agent with responsibility shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterMode {
    /// One QP over all 3N inputs (the paper's QP; default).
    #[default]
    Centralized,
    /// Agent i solves min ‖u_i − û_i‖² over its own input with share ρ of each pair's bound.
    Decentralized,
}

/// Which solvers run the filter's QPs: a (kernel, general) pair, and the oracle that checks the
/// general solver's verdicts.
///
/// | choice            | kernel (each agent's QP first)    | general solver            | oracle   |
/// |-------------------|-----------------------------------|---------------------------|----------|
/// | `dual-active-set` | the three-variable [`super::project3`] kernel | [`DualActiveSetSolver`], warm-started | Clarabel |
/// | `clarabel`        | none                              | [`ClarabelSolver`]        | none (it is the oracle) |
///
/// The kernel solves a decentralized agent's QP exactly when it can; what it cannot finish
/// (infeasible rows, its step cap) goes to the general solver, which also solves every
/// centralized QP and relaxes infeasible ones. An `Infeasible` verdict of the general solver
/// counts only when the oracle agrees, and a failed relaxed solve is retried by the oracle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverChoice {
    /// The kernel, then the dedicated Goldfarb–Idnani dual active-set solver (default: it
    /// returns Clarabel's optimum, ~100× faster on the filter's QPs).
    #[default]
    DualActiveSet,
    /// Clarabel interior point alone (the oracle).
    Clarabel,
}

impl SolverChoice {
    /// Whether each decentralized agent's QP goes to the three-variable kernel first.
    pub fn kernel(self) -> bool {
        self == SolverChoice::DualActiveSet
    }

    /// A fresh general solver (the same kind serves either filter mode).
    pub fn general(self) -> Box<dyn QpSolver> {
        match self {
            SolverChoice::DualActiveSet => Box::new(DualActiveSetSolver::default()),
            SolverChoice::Clarabel => Box::new(ClarabelSolver::default()),
        }
    }

    /// A fresh oracle for the general solver's verdicts; `None` when the general solver is the
    /// oracle itself.
    pub fn oracle(self) -> Option<Box<dyn QpSolver>> {
        match self {
            SolverChoice::DualActiveSet => Some(Box::new(ClarabelSolver::default())),
            SolverChoice::Clarabel => None,
        }
    }
}

/// How a pair's bound is split between its two agents in decentralized mode (model §7:
/// ρ_ij + ρ_ji = 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShareRule {
    /// Fixed shares ρ_ij + ρ_ji = 1: of each pair (i, j) the agent with the lower index takes
    /// `share` = ρ of the bound and the other takes 1 − ρ, a rule both can compute (default;
    /// ρ = ½ splits each pair evenly).
    #[default]
    Fixed,
    /// Split each pair's bound around a common braking fallback u_i^f = −κ·v_i (κ = 2γ_h,
    /// [`SafetySettings::fallback_rate`]) that both agents can compute from sensed states: for
    /// a row gᵀ(u_i − u_j) ≤ k agent i keeps gᵀu_i ≤ gᵀu_i^f + ½(k − gᵀ(u_i^f − u_j^f)), and j
    /// the mirror image, so the two bounds add up to k exactly (ρ_ij + ρ_ji = 1 as in model
    /// §7.3, with state-dependent shares). For the second-order CBF the fallbacks meet every
    /// row of a pair — the paper's row at the sample and the hold rows — from every state of the
    /// pair's safe set {h ≥ 0, ḣ + γ_h·h ≥ 0} (model §7.1, §7.3), and so do an agent's own
    /// fallback its obstacle, floor, ceiling and speed rows: u_i^f is feasible for agent i's own
    /// QP, and no agent is ever counted on to move out of a neighbour's way when it cannot,
    /// which is what makes fixed shares infeasible in dense crowds. Where a pair's state is in
    /// its safe set only up to the violation tolerance
    /// ([`crate::sim::metrics::VIOLATION_TOL_M`], rounding in a long jam at d = D_s), a row the
    /// fallbacks miss is relaxed to what they achieve; a pair outside it by more keeps its rows,
    /// and an infeasible QP is relaxed and counted as usual.
    Brake,
}

/// A static spherical obstacle: agents keep at least `radius` from `centre`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre (m).
    pub centre: [f64; 3],
    /// Keep-out radius, clearance included (m).
    pub radius: f64,
}

/// `[safety.robust]`: bounds on what the filter cannot see (model §7, "Robust margins"). With
/// it set, the second-order barrier's rows are computed on the measured states and tightened
/// so that they imply the condition on the true ones ([`super::robust`]). Each bound is
/// finite and ≥ 0 (default 0); all three 0 gives the plain rows exactly.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustMargin {
    /// β_p: bound on each agent's position error ‖p̂_i − p_i‖ (Euclidean, m).
    pub position_error_m: f64,
    /// β_v: bound on each agent's velocity error ‖v̂_i − v_i‖ (m/s).
    pub velocity_error_mps: f64,
    /// d: bound on each agent's disturbance acceleration ‖w_i‖ (m/s²), acting on the plant on
    /// top of the held input.
    pub disturbance_mps2: f64,
}

impl RobustMargin {
    /// The keys under `safety.robust` with their values.
    pub fn parameters(&self) -> [(&'static str, f64); 3] {
        [
            ("position_error_m", self.position_error_m),
            ("velocity_error_mps", self.velocity_error_mps),
            ("disturbance_mps2", self.disturbance_mps2),
        ]
    }

    /// Checks that every bound is finite and ≥ 0 (errors keyed `safety.robust.…`).
    pub fn validate(&self) -> Result<(), SafetyError> {
        for (key, v) in self.parameters() {
            if !(v.is_finite() && v >= 0.0) {
                let name = match key {
                    "position_error_m" => "robust.position_error_m",
                    "velocity_error_mps" => "robust.velocity_error_mps",
                    _ => "robust.disturbance_mps2",
                };
                return Err(SafetyError::Bad { name, value: v, why: "must be finite and ≥ 0" });
            }
        }
        Ok(())
    }

    /// The bounds on a pair's relative state: E_p = 2β_p, E_v = 2β_v, D = 2d.
    pub fn pair(&self) -> StateErrors {
        StateErrors {
            position_m: 2.0 * self.position_error_m,
            velocity_mps: 2.0 * self.velocity_error_mps,
            disturbance_mps2: 2.0 * self.disturbance_mps2,
        }
    }

    /// The bounds on one agent's state against something fixed: β_p, β_v, d.
    pub fn agent(&self) -> StateErrors {
        StateErrors {
            position_m: self.position_error_m,
            velocity_mps: self.velocity_error_mps,
            disturbance_mps2: self.disturbance_mps2,
        }
    }
}

/// Settings of the safety filter (model §7). Defaults follow the paper (model §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySettings {
    /// Whether the filter runs (default: true). Metrics are measured either way.
    pub enabled: bool,
    /// Barrier kind (default: second-order).
    pub cbf: CbfKind,
    /// Decay rate γ (1/s) (default: 2).
    pub gamma: f64,
    /// Safety distance D_s (m) (default: 2).
    pub safety_distance_m: f64,
    /// Sensing range R_sense (m); `None` is unlimited (default).
    pub sensing_range_m: Option<f64>,
    /// Per-axis acceleration bound a_max (m/s²); `None` for no box (default).
    pub accel_max: Option<f64>,
    /// Centralized or decentralized (default: centralized).
    pub mode: FilterMode,
    /// QP solver (default: dual-active-set; clarabel is the oracle).
    pub solver: SolverChoice,
    /// Decentralized, fixed shares: the share ρ of each pair's bound taken by the pair's agent
    /// with the lower index; the other takes 1 − ρ (default: 0.5).
    pub share: f64,
    /// How decentralized shares are split (default: fixed, see [`ShareRule::Fixed`]).
    pub share_rule: ShareRule,
    /// Weight of the slack used when a QP is infeasible (default: 1e6).
    pub slack_weight: f64,
    /// Static spherical obstacles (default: none).
    pub obstacles: Vec<Obstacle>,
    /// Floor: keep z ≥ this (m) (default: none).
    pub altitude_min_m: Option<f64>,
    /// Ceiling: keep z ≤ this (m) (default: none).
    pub altitude_max_m: Option<f64>,
    /// Speed limit ‖v_i‖ ≤ v_max (m/s), enforced as a first-order CBF on each agent's own input,
    /// 2v_iᵀu_i ≤ γ(v_max² − ‖v_i‖²) (default: none). See also `sensing_speed_limit`.
    pub speed_max_mps: Option<f64>,
    /// With a finite sensing range, hold every agent to [`SafetySettings::sensing_speed_cap`],
    /// the speed below which no pair can be first sensed already closing too fast for its
    /// barrier — the condition under which a finite range keeps the CBF's guarantee (default:
    /// true; false turns it off, and then pairs sensed too late can collide with every QP
    /// feasible).
    pub sensing_speed_limit: bool,
    /// Deadlock detection and resolution.
    pub deadlock: DeadlockSettings,
    /// `[safety.robust]`: measurement-error and disturbance bounds the second-order barrier's
    /// rows are tightened for (default: none, the plain rows). Only with `cbf = "second-order"`.
    pub robust: Option<RobustMargin>,
    /// Per-agent per-axis acceleration bounds (m/s²); agent i's box is the smaller of its entry
    /// and `accel_max` (see [`SafetySettings::accel_bound`]). Empty for none. Filled from the
    /// scenario's `[[agents]]`, never read from the `[safety]` table. The braking-distance
    /// barrier assumes `accel_max` for every agent, so scenarios reject smaller entries with it.
    #[serde(skip)]
    pub agent_accel_max: Vec<Option<f64>>,
}

impl Default for SafetySettings {
    fn default() -> Self {
        Self {
            enabled: true,
            cbf: CbfKind::SecondOrder,
            gamma: 2.0,
            safety_distance_m: 2.0,
            sensing_range_m: None,
            accel_max: None,
            mode: FilterMode::Centralized,
            solver: SolverChoice::DualActiveSet,
            share: 0.5,
            share_rule: ShareRule::Fixed,
            slack_weight: 1e6,
            obstacles: Vec::new(),
            altitude_min_m: None,
            altitude_max_m: None,
            speed_max_mps: None,
            sensing_speed_limit: true,
            deadlock: DeadlockSettings::default(),
            robust: None,
            agent_accel_max: Vec::new(),
        }
    }
}

/// Why `safety.robust` is refused with another barrier kind.
pub const ROBUST_NEEDS_SECOND_ORDER: &str =
    "the robust margin applies to the second-order barrier (cbf = \"second-order\"); the braking and backup barriers have none";

/// The largest γ_h·dt for which the braking fallback −2γ_h·v keeps every second-order hold row
/// (model §7.1): the fallback meets them from every state of the safe set exactly when
/// 2 − 5x − 2x² ≥ 0, x = γ_h·dt, i.e. x ≤ (√41 − 5)/4 ≈ 0.3508; 0.35 leaves rounding room.
pub const HOLD_RATE_DT_MAX: f64 = 0.35;

/// The hold rate γ_h = min(γ, [`HOLD_RATE_DT_MAX`]/dt) (1/s) for decay rate `gamma` (1/s) at
/// step `dt` (s); γ for dt ≤ 0. The second-order barrier keeps every pair in the safe set
/// {h ≥ 0, ḣ + γ_h·h ≥ 0} over every hold (model §7.1): the set of the decay rate γ itself
/// while γ·dt ≤ 0.35, a smaller one at coarser steps, where braking within one hold cannot
/// keep the larger set.
pub fn hold_rate(gamma: f64, dt: f64) -> f64 {
    if dt > 0.0 {
        gamma.min(HOLD_RATE_DT_MAX / dt)
    } else {
        gamma
    }
}

/// Errors in safety settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A parameter out of range.
    #[error("safety.{name} = {value} is invalid: {why}")]
    Bad {
        /// The key under `safety`.
        name: &'static str,
        /// The value found.
        value: f64,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A setting that does not go with the rest (no single value is at fault).
    #[error("safety.{name}: {why}")]
    Conflict {
        /// The key under `safety`.
        name: &'static str,
        /// What it conflicts with.
        why: &'static str,
    },
}

impl SafetyError {
    /// The scenario key path the error concerns (`safety.…`).
    pub fn key(&self) -> String {
        match self {
            SafetyError::Bad { name, .. } | SafetyError::Conflict { name, .. } => format!("safety.{name}"),
        }
    }
}

impl SafetySettings {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), SafetyError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SafetyError::Bad { name, value: v, why: "must be finite and > 0" })
            }
        };
        pos("gamma", self.gamma)?;
        pos("safety_distance_m", self.safety_distance_m)?;
        pos("slack_weight", self.slack_weight)?;
        if let Some(r) = self.sensing_range_m {
            pos("sensing_range_m", r)?;
        }
        if let Some(a) = self.accel_max {
            pos("accel_max", a)?;
        }
        for a in self.agent_accel_max.iter().flatten() {
            pos("agent_accel_max", *a)?;
        }
        if let Some(vm) = self.speed_max_mps {
            pos("speed_max_mps", vm)?;
        }
        if !(self.share.is_finite() && self.share > 0.0 && self.share < 1.0) {
            return Err(SafetyError::Bad { name: "share", value: self.share, why: "must be in (0, 1)" });
        }
        if let Some(m) = &self.robust {
            m.validate()?;
            if self.cbf != CbfKind::SecondOrder {
                return Err(SafetyError::Conflict { name: "robust", why: ROBUST_NEEDS_SECOND_ORDER });
            }
        }
        if let Err((name, why)) = self.barrier().check_settings(self) {
            return Err(SafetyError::Bad { name, value: f64::NAN, why });
        }
        for o in &self.obstacles {
            pos("obstacles.radius", o.radius)?;
            if !o.centre.iter().all(|c| c.is_finite()) {
                return Err(SafetyError::Bad { name: "obstacles.centre", value: f64::NAN, why: "must be finite" });
            }
        }
        for (name, v) in [("altitude_min_m", self.altitude_min_m), ("altitude_max_m", self.altitude_max_m)] {
            if let Some(v) = v {
                if !v.is_finite() {
                    return Err(SafetyError::Bad { name, value: v, why: "must be finite" });
                }
            }
        }
        if let (Some(lo), Some(hi)) = (self.altitude_min_m, self.altitude_max_m) {
            if lo >= hi {
                return Err(SafetyError::Bad { name: "altitude_max_m", value: hi, why: "must exceed altitude_min_m" });
            }
        }
        self.deadlock.validate()
    }

    /// Agent `i`'s per-axis acceleration bound (m/s²): the smaller of `accel_max` and its own
    /// entry in `agent_accel_max`; +∞ when neither is set.
    pub fn accel_bound(&self, i: usize) -> f64 {
        let own = self.agent_accel_max.get(i).copied().flatten().unwrap_or(f64::INFINITY);
        own.min(self.accel_max.unwrap_or(f64::INFINITY))
    }

    /// The box of agent `i`'s QP for nominal input `ui` (m/s²): [`Self::accel_bound`], and
    /// never beyond [`INPUT_LIMIT_MPS2`] or the nominal's own largest component, whichever is
    /// larger — so the filter never invents an input far beyond what it was given.
    pub fn qp_bound(&self, i: usize, ui: Vec3) -> f64 {
        self.accel_bound(i).min(INPUT_LIMIT_MPS2.max(ui.amax()))
    }

    /// The sensing-speed cap (m/s) for a finite sensing range R at step `dt` (s); `None` for
    /// an unlimited range, or a range too short for any speed (model §7.5).
    ///
    /// A barrier keeps a pair safe only from a state inside its safe set, and a pair enters the
    /// filter only once sensed, at a sample. The filter holds every agent's speed to the cap at
    /// every sample, and so over every hold (the velocity is affine in τ under a held input and
    /// the norm is convex, [`crate::safety::SafetyFilter`]'s speed step). Two agents each no
    /// faster than w/2 then close at most at w, by at most w·dt over a hold: a pair not sensed at
    /// one sample (d > R) is at least R − w·dt apart throughout the hold and at the next sample,
    /// where it is first sensed. The cap is half the largest closing speed w for which every
    /// such state is safe for the barrier in use. With R' = R − w·dt:
    /// - second-order: ψ₁ = ḣ + γ_h·h ≥ −2R'w + γ_h(R'² − D_s²) ≥ 0 (ψ₁ is increasing in the
    ///   distance beyond R' ≥ 2w/γ_h), i.e. w ≤ γ_h(R'² − D_s²)/(2R'), with γ_h the hold rate
    ///   ([`hold_rate`]);
    /// - braking (a = 2·a_max, D' its inflated distance D_s + w·dt + ½a·dt²):
    ///   h ≥ √(2a(R' − D')) − w ≥ 0;
    /// - backup (a the smallest bound of any agent, D' = D_s + w·dt + √3·a·dt²): the two braking
    ///   paths, each at most (w/2)²/(2a) long, keep D' apart: R' − (w/2)²/a ≥ D'.
    ///
    /// Obstacles need less: an agent first sensing one at clearance R closes on it at most at
    /// w/2, below what its barrier allows (model §7.5).
    pub fn sensing_speed_cap(&self, dt: f64) -> Option<f64> {
        let r = self.sensing_range_m?;
        let barrier = self.barrier();
        let ok = |w: f64| barrier.sensing_speed_ok(self, w, r - w * dt, dt);
        if !ok(0.0) {
            return None;
        }
        // The condition holds on an interval [0, w*]: bracket, then bisect for w* (from below,
        // so that the cap itself satisfies it).
        let (mut lo, mut hi) = (0.0, 1.0);
        while ok(hi) && hi < 1e9 {
            lo = hi;
            hi *= 2.0;
        }
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if ok(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(0.5 * lo)
    }

    /// The hold rate γ_h (1/s) of the second-order barrier at step `dt` (s): [`hold_rate`] of
    /// `gamma`.
    pub fn hold_rate(&self, dt: f64) -> f64 {
        hold_rate(self.gamma, dt)
    }

    /// The braking fallback's rate κ = 2γ_h (1/s): agent i's fallback input is −κ·v_i (model
    /// §7.3), which the brake split shares each pair's bound around and the speed step falls
    /// back on.
    pub fn fallback_rate(&self, dt: f64) -> f64 {
        2.0 * self.hold_rate(dt)
    }

    /// The speed limit the filter enforces at step `dt` (s): the smaller of `speed_max_mps`
    /// and, with `sensing_speed_limit` and a finite range, [`Self::sensing_speed_cap`].
    pub fn speed_limit(&self, dt: f64) -> Option<f64> {
        let cap = if self.sensing_speed_limit { self.sensing_speed_cap(dt) } else { None };
        match (self.speed_max_mps, cap) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// How far an agent at `p` (m) is from the keep-out set of `what` (m; negative inside):
    /// ‖p − p_j‖ − D_s for another agent at `other` = p_j (+∞ if `other` is `None`), the
    /// clearance to an obstacle, the floor or the ceiling; +∞ for the speed limit and the box,
    /// which have no geometry.
    pub fn gap_from(&self, p: Vec3, other: Option<Vec3>, what: Constraint) -> f64 {
        match what {
            Constraint::Agent { .. } => other.map_or(f64::INFINITY, |q| (p - q).norm() - self.safety_distance_m),
            Constraint::Obstacle { index } => {
                let o = &self.obstacles[index];
                (p - Vec3::from(o.centre)).norm() - o.radius
            }
            Constraint::Floor => self.altitude_min_m.map_or(f64::INFINITY, |z| p.z - z),
            Constraint::Ceiling => self.altitude_max_m.map_or(f64::INFINITY, |z| z - p.z),
            Constraint::SpeedLimit | Constraint::AccelBox => f64::INFINITY,
        }
    }

    /// The smallest acceleration bound of any agent (m/s²; +∞ if none is bounded).
    pub fn smallest_accel_bound(&self) -> f64 {
        self.agent_accel_max
            .iter()
            .map(|a| a.unwrap_or(f64::INFINITY))
            .fold(self.accel_max.unwrap_or(f64::INFINITY), f64::min)
    }

    /// The barrier this configuration enforces: the kind's, or with `robust` set (and the
    /// second-order kind) [`RobustSecondOrderCbf`].
    pub fn barrier(&self) -> Box<dyn Barrier> {
        match (self.robust, self.cbf) {
            (Some(margin), CbfKind::SecondOrder) => Box::new(RobustSecondOrderCbf { gamma: self.gamma, margin }),
            _ => self.cbf.barrier(self.gamma),
        }
    }
}
