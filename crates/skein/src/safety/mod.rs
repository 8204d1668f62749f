//! The CBF-QP safety filter (model §7, paper §4, QP of eq. 41) and deadlock resolution.
//!
//! The filter returns u* = argmin Σ_i ‖u_i − û_i‖² subject to every sensed pair's barrier rows
//! (see [`cbf`]), obstacle and altitude rows and, when set, |u_i|∞ ≤ a_max. Safety does not
//! depend on the communication topology (Remark 3): pairs are chosen by sensing range alone.
//! An infeasible QP is never hidden: the filter re-solves with one slack on every barrier row
//! (weight `slack_weight`), keeps the acceleration box hard, and counts the step.
//! An `Infeasible` verdict of the dedicated solver stands only when the oracle (Clarabel) agrees.

pub mod backup;
pub mod cbf;
pub mod deadlock;
pub mod grid;
pub mod project3;
pub mod verlet;

use crate::qp::{ClarabelSolver, DualActiveSetSolver, FilterQp, QpSolution, QpSolver, QpStatus};
use crate::Vec3;
pub use cbf::{Barrier, BrakingCbf, CbfRow, Relative, SecondOrderCbf, SecondOrderTerms};
pub use deadlock::{DeadlockSettings, DeadlockState};
pub use grid::SpatialGrid;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which barrier the filter enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CbfKind {
    /// h = ‖Δp‖² − D_s², (d/dt + γ)²h ≥ 0 (default).
    #[default]
    SecondOrder,
    /// Braking-distance CBF; needs `accel_max`.
    Braking,
    /// Backup-policy barrier ([`backup`]): every pair's straight-line braking paths stay D_s
    /// apart. One backup input per agent serves every pair, obstacle, floor and ceiling at
    /// once, so the QP is feasible in any crowd whenever every barrier is non-negative. Needs
    /// an acceleration bound for every agent (`accel_max`, or each agent's own).
    Backup,
}

impl CbfKind {
    /// The name scenario files and reports use.
    pub fn name(self) -> &'static str {
        match self {
            CbfKind::SecondOrder => "second-order",
            CbfKind::Braking => "braking",
            CbfKind::Backup => "backup",
        }
    }
}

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

/// Which QP solver runs the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverChoice {
    /// The dedicated Goldfarb–Idnani dual active-set solver, warm-started ([`DualActiveSetSolver`])
    /// (default: it returns Clarabel's optimum, ~100× faster on the filter's QPs).
    #[default]
    DualActiveSet,
    /// Clarabel interior point (the oracle).
    Clarabel,
}

impl SolverChoice {
    /// A fresh solver of this kind (the same kind serves either filter mode).
    pub fn make(self) -> Box<dyn QpSolver> {
        match self {
            SolverChoice::DualActiveSet => Box::new(DualActiveSetSolver::default()),
            SolverChoice::Clarabel => Box::new(ClarabelSolver::default()),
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
    /// Split each pair's bound around a common braking fallback u_i^f = −2γ·v_i that both
    /// agents can compute from sensed states: for a row gᵀ(u_i − u_j) ≤ k agent i keeps
    /// gᵀu_i ≤ gᵀu_i^f + ½(k − gᵀ(u_i^f − u_j^f)), and j the mirror image, so the two bounds
    /// add up to k exactly (ρ_ij + ρ_ji = 1 as in model §7.3, with state-dependent shares).
    /// For the second-order CBF the fallback satisfies every pair's τ = 0 row whenever h ≥ 0
    /// (under Δa = −2γΔv the row reads 0 ≤ 2‖Δv‖² + γ²h), so u_i^f is feasible for agent i's
    /// own QP — no agent is ever counted on to move out of a neighbour's way when it cannot,
    /// which is what makes fixed shares infeasible in dense crowds. The end-of-hold rows (every
    /// row of a pair after its first; see [`cbf`]) are split the same way, but the fallback
    /// meets them only up to terms of order γ²·dt; where it misses one by m, that row's pair
    /// bound is relaxed by m (each agent's half is clipped at the fallback) so that u_i^f stays
    /// feasible. An agent's own obstacle, floor and ceiling rows are relaxed the same way. The
    /// sample-instant rows — the paper's condition — are relaxed only for a pair
    /// that sample-and-hold has left inside D_s by less than the violation tolerance
    /// ([`crate::sim::metrics::VIOLATION_TOL_M`]), to what the fallback achieves there: a long
    /// jam at d = D_s drifts by ~1e-7 m, which would otherwise make the QP infeasible by a
    /// rounding error. A pair inside by more is a violation the run reports, and its QP is
    /// relaxed and counted as infeasible as usual.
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
            agent_accel_max: Vec::new(),
        }
    }
}

/// Errors in safety settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A parameter out of range.
    #[error("safety.{name} = {value} is invalid: {why}")]
    Bad { name: &'static str, value: f64, why: &'static str },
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
        if self.cbf == CbfKind::Backup
            && self.accel_max.is_none()
            && (self.agent_accel_max.is_empty() || self.agent_accel_max.iter().any(|a| a.is_none()))
        {
            return Err(SafetyError::Bad {
                name: "accel_max",
                value: f64::NAN,
                why: "the backup barrier needs an acceleration bound for every agent",
            });
        }
        if self.cbf == CbfKind::Braking && self.accel_max.is_none() {
            return Err(SafetyError::Bad {
                name: "accel_max",
                value: f64::NAN,
                why: "the braking-distance CBF needs an acceleration bound",
            });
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
    /// an unlimited range, or a range too short for any speed.
    ///
    /// A barrier keeps a pair safe only from a state inside its safe set, and a pair enters the
    /// filter only once sensed — at a sample at distance d ∈ (R − 2w·dt, R], w its closing speed
    /// (the factor 2 leaves room for the acceleration term of one step). The cap is the largest
    /// closing speed w for which every such first-sensed state is safe for the barrier in use,
    /// halved (two agents each no faster than w/2 close at most at w) and taken at 95 %: the
    /// speed row is itself a first-order barrier under sample-and-hold, whose speed can exceed
    /// its limit by O(dt²·‖u‖²/v), which the 5 % absorbs for accelerations up to about
    /// √(0.1)·v/dt. With R' = R − 2w·dt:
    /// - second-order: ψ₁ = ḣ + γh ≥ −2R'w + γ(R'² − D_s²) ≥ 0, i.e. w ≤ γ(R'² − D_s²)/(2R');
    /// - braking (a = 2·a_max, D' its inflated distance D_s + w·dt + ½a·dt²):
    ///   h ≥ √(2a(R' − D')) − w ≥ 0;
    /// - backup (a the smallest bound of any agent, D' = D_s + w·dt + √3·a·dt²): the two braking
    ///   paths, each at most (w/2)²/(2a) long, keep D' apart: R' − (w/2)²/a ≥ D'.
    ///
    /// Obstacles need less: an agent first sensing one at clearance R closes on it at most at
    /// w/2, below what its barrier allows.
    pub fn sensing_speed_cap(&self, dt: f64) -> Option<f64> {
        let r = self.sensing_range_m?;
        let d = self.safety_distance_m;
        let g = self.gamma;
        let smallest_bound = self
            .agent_accel_max
            .iter()
            .map(|a| a.unwrap_or(f64::INFINITY))
            .fold(self.accel_max.unwrap_or(f64::INFINITY), f64::min);
        let ok = |w: f64| {
            let re = r - 2.0 * w * dt;
            match self.cbf {
                CbfKind::SecondOrder => re > d && w <= g * (re * re - d * d) / (2.0 * re),
                CbfKind::Braking => {
                    let a = 2.0 * self.accel_max.unwrap_or(f64::INFINITY);
                    let dd = d + w * dt + 0.5 * a * dt * dt;
                    re > dd && w <= (2.0 * a * (re - dd)).sqrt()
                }
                CbfKind::Backup => {
                    let a = smallest_bound;
                    let dd = d + w * dt + 3f64.sqrt() * a * dt * dt;
                    re - 0.25 * w * w / a >= dd
                }
            }
        };
        if !ok(0.0) {
            return None;
        }
        // The condition holds on an interval [0, w*]: bracket, then bisect for w*.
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
        Some(0.95 * 0.5 * lo)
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

    /// How far agent `i` at positions `p` (m) is from the keep-out set of `what`, a
    /// constraint that holds it (m; negative inside): ‖p_i − p_j‖ − D_s for another agent, the
    /// clearance to an obstacle, the floor or the ceiling; +∞ for the speed limit and the box,
    /// which have no geometry.
    pub fn gap(&self, p: &[Vec3], i: usize, what: Constraint) -> f64 {
        match what {
            Constraint::Agent { index } => (p[i] - p[index]).norm() - self.safety_distance_m,
            Constraint::Obstacle { index } => {
                let o = &self.obstacles[index];
                (p[i] - Vec3::from(o.centre)).norm() - o.radius
            }
            Constraint::Floor => self.altitude_min_m.map_or(f64::INFINITY, |z| p[i].z - z),
            Constraint::Ceiling => self.altitude_max_m.map_or(f64::INFINITY, |z| z - p[i].z),
            Constraint::SpeedLimit | Constraint::AccelBox => f64::INFINITY,
        }
    }

    /// The barrier this configuration enforces.
    pub fn barrier(&self) -> Box<dyn Barrier> {
        match self.cbf {
            CbfKind::SecondOrder => Box::new(SecondOrderCbf { gamma: self.gamma }),
            CbfKind::Braking => Box::new(BrakingCbf { gamma: self.gamma }),
            CbfKind::Backup => Box::new(backup::BackupBarrier { gamma: self.gamma }),
        }
    }
}

/// What the filter did in one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterStep {
    /// QPs solved (1 centralized; one per agent with constraints, decentralized).
    pub solves: usize,
    /// Total solver time (s).
    pub solve_time_s: f64,
    /// Longest single solve (s).
    pub max_solve_s: f64,
    /// Whether u* differs from û.
    pub active: bool,
    /// Whether a QP was infeasible and had to be relaxed.
    pub infeasible: bool,
    /// Whether a solver failed outright (the relaxed problem also failed).
    pub failed: bool,
    /// Largest slack used when relaxed.
    pub max_slack: f64,
}

/// What a constraint of the filter is about, as seen from the agent it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Constraint {
    /// The pair with another agent (`index` 0-based).
    Agent {
        /// The other agent (0-based).
        index: usize,
    },
    /// Static obstacle `index` of `safety.obstacles` (0-based).
    Obstacle {
        /// Its position in `safety.obstacles`.
        index: usize,
    },
    /// The floor `safety.altitude_min_m`.
    Floor,
    /// The ceiling `safety.altitude_max_m`.
    Ceiling,
    /// The speed limit (`speed_max_mps` or the sensing-speed limit).
    SpeedLimit,
    /// The acceleration box |u_i|∞ ≤ a_max.
    AccelBox,
}

impl std::fmt::Display for Constraint {
    /// Agents and obstacles 1-based, as scenario files and reports number agents.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Constraint::Agent { index } => write!(f, "agent {}", index + 1),
            Constraint::Obstacle { index } => write!(f, "obstacle {} (safety.obstacles[{index}])", index + 1),
            Constraint::Floor => f.write_str("the floor"),
            Constraint::Ceiling => f.write_str("the ceiling"),
            Constraint::SpeedLimit => f.write_str("the speed limit"),
            Constraint::AccelBox => f.write_str("the acceleration box"),
        }
    }
}

/// An agent's most binding constraint at the last filter step (the largest QP multiplier).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blocker {
    /// What it is.
    pub what: Constraint,
    /// Unit direction from the agent towards it (for the speed limit: along the velocity).
    pub towards: Vec3,
}

/// The filter never returns an input beyond this (m/s² per axis, about 1000 g) or beyond the
/// nominal input it was given, whichever is larger ([`SafetySettings::qp_bound`]): without
/// it, rows of agents at almost the same altitude (vertical coefficients ~1e-9) can make a QP
/// "feasible" only at an input of 1e8 m/s², which the filter would then apply. With it, such a
/// QP is infeasible, relaxed and counted like any other. A nominal input larger than this is
/// passed on, never clipped (an unstable protocol diverges as it would without the filter).
pub const INPUT_LIMIT_MPS2: f64 = 1e4;

/// Who a QP row belongs to: agent `i`, held by `what`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RowOwner {
    i: usize,
    what: Constraint,
    /// Direction from agent i towards what blocks it: a unit vector for environment rows,
    /// p_j − p_i (normalised only when used) for pair rows.
    towards: Vec3,
}

/// What one agent keeps across steps (decentralized mode): kept small, because a swarm has
/// thousands of them and each step touches every one.
#[derive(Default)]
struct AgentSlot {
    /// The general solver, made at the agent's first QP the kernel does not finish (or its
    /// first QP, without the kernel); its warm start is this agent's own.
    solver: Option<Box<dyn QpSolver>>,
    report: FilterStep,
    blocker: Option<Blocker>,
    /// Whether the far-field check failed and the agent was re-solved against every agent.
    fell_back: bool,
    /// QPs recorded while capture is on.
    captured: Vec<FilterQp>,
    /// The constraints active at the agent's last kernel solve, the next one's warm start.
    warm: [RowId; 3],
    warm_len: u8,
    /// With the Verlet lists: the smallest ‖p_i − p_j‖² over the candidates j > i (m²).
    nearest2: f64,
}

/// A constraint of an agent's QP by identity, so that the next step can find it again: the
/// `k`-th row of the pair with neighbour `j`, the `e`-th environment row, or box row `b`
/// (+x, −x, +y, −y, +z, −z).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum RowId {
    #[default]
    None,
    Pair {
        /// The neighbour.
        j: u32,
        /// Which of the pair's rows.
        k: u8,
    },
    Env(u16),
    Box(u8),
}

impl RowId {
    /// The identity of constraint `c` of the kernel's numbering (rows, then the box), for rows
    /// whose first `pairs` belong to the neighbours `row_j` (grouped, increasing j).
    fn of(c: usize, row_j: &[u32], pairs: usize, m: usize) -> Self {
        if c < pairs {
            let j = row_j[c];
            let first = row_j[..c].iter().rev().take_while(|&&x| x == j).count();
            RowId::Pair { j, k: first as u8 }
        } else if c < m {
            RowId::Env((c - pairs) as u16)
        } else {
            RowId::Box((c - m) as u8)
        }
    }

    /// Where this constraint is in the kernel's numbering now, if it still exists.
    fn find(self, row_j: &[u32], pairs: usize, m: usize) -> Option<usize> {
        match self {
            RowId::None => None,
            RowId::Pair { j, k } => {
                let c = row_j[..pairs].partition_point(|&x| x < j) + k as usize;
                (c < pairs && row_j[c] == j).then_some(c)
            }
            RowId::Env(e) => (pairs + (e as usize) < m).then_some(pairs + e as usize),
            RowId::Box(b) => Some(m + b as usize),
        }
    }
}

/// A worker's buffers for one agent's QP at a time. Everything is overwritten for each agent,
/// so nothing depends on which worker solved which agent; sharing them keeps them in cache.
#[derive(Default)]
struct AgentScratch {
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    /// Sensed neighbours of this step, increasing index.
    neighbours: Vec<usize>,
    /// The neighbour behind each pair row.
    row_j: Vec<u32>,
    /// Sensed Verlet candidates j with p_i − p_j (the first entries in use).
    sensed: Vec<(usize, Vec3)>,
    /// The three-variable dual active-set kernel.
    projector: project3::Projector,
}

/// How the decentralized filter finds the agents each agent senses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NeighbourSearch {
    /// Brute force up to [`BRUTE_FORCE_MAX_AGENTS`] agents, the spatial grid above (default).
    #[default]
    Auto,
    /// Always the spatial grid ([`SpatialGrid`]).
    Grid,
    /// Always a scan over every other agent (O(N) per agent, O(N²) per step).
    BruteForce,
}

/// Interior braking-path times at which the backup barrier adds rows besides its minimisers.
const BACKUP_SAMPLES: usize = 4;

/// Largest row violation (in the rows' units, m/s² for most) of the oracle's answer that still
/// counts as feasible when it overrules an `Infeasible` verdict of the dedicated solver.
const ORACLE_FEASIBILITY_TOL: f64 = 1e-7;

/// Largest swarm for which [`NeighbourSearch::Auto`] scans every pair: below this the grid's
/// bookkeeping costs more than it saves.
pub const BRUTE_FORCE_MAX_AGENTS: usize = 32;

/// The filter's mutable workspace: solvers (with warm starts), QP buffers, last blockers.
pub struct FilterState {
    solver: Box<dyn QpSolver>,
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    /// Centralized: each pair row's coefficient on u_j (−coeff for rows on Δa = u_i − u_j).
    other: Vec<Vec3>,
    agents: Vec<AgentSlot>,
    grid: SpatialGrid,
    lists: verlet::NeighbourLists,
    capture: Option<Vec<FilterQp>>,
    /// Per agent: its most binding constraint in the last step, if the filter held it.
    pub blockers: Vec<Option<Blocker>>,
    /// How the decentralized filter finds neighbours (default: [`NeighbourSearch::Auto`]).
    pub neighbour_search: NeighbourSearch,
    /// The closest listed pair of the last step, when the filter used the Verlet lists (see
    /// [`FilterState::closest_listed`]).
    closest: Option<Option<(f64, usize, usize)>>,
    /// Decentralized, unlimited sensing range: agent-steps at which the far-field check failed
    /// and the agent's QP was re-solved with every other agent (see [`SafetyFilter::apply`]).
    pub far_field_fallbacks: u64,
    /// Centralized: whether the last step's joint QP was relaxed or failed.
    joint_relaxed: bool,
}

impl FilterState {
    /// A workspace for `n` agents.
    pub fn new(settings: &SafetySettings, n: usize) -> Self {
        let agents = if settings.mode == FilterMode::Decentralized {
            (0..n).map(|_| AgentSlot::default()).collect()
        } else {
            Vec::new()
        };
        Self {
            solver: settings.solver.make(),
            qp: FilterQp::new(vec![0.0; 3 * n]),
            sol: QpSolution::default(),
            owners: Vec::new(),
            rows: Vec::new(),
            other: Vec::new(),
            agents,
            grid: SpatialGrid::new(),
            lists: verlet::NeighbourLists::new(),
            capture: None,
            blockers: vec![None; n],
            neighbour_search: NeighbourSearch::Auto,
            closest: None,
            far_field_fallbacks: 0,
            joint_relaxed: false,
        }
    }

    /// The decentralized filter's neighbour lists at the sensing range ([`verlet`]). The run
    /// metrics refresh them from the same positions first and read the closest pair off them.
    pub fn lists_mut(&mut self) -> &mut verlet::NeighbourLists {
        &mut self.lists
    }

    /// What [`verlet::NeighbourLists::closest_pair`] would return at the positions of the last
    /// [`SafetyFilter::apply`], if that step used the Verlet lists (found while reading the
    /// candidates, at no extra pass); `None` if it did not. Taken: a second call gives `None`.
    pub fn closest_listed(&mut self) -> Option<Option<(f64, usize, usize)>> {
        self.closest.take()
    }

    /// Calls `f` with every agent whose QP was relaxed (infeasible) or failed at the last
    /// [`SafetyFilter::apply`]: every agent when the centralized QP was, since it is joint.
    pub fn for_each_relaxed(&self, mut f: impl FnMut(usize)) {
        if self.agents.is_empty() {
            if self.joint_relaxed {
                (0..self.blockers.len()).for_each(f);
            }
        } else {
            for (i, a) in self.agents.iter().enumerate() {
                if a.report.infeasible || a.report.failed {
                    f(i);
                }
            }
        }
    }

    /// Name of the solver in use.
    pub fn solver_name(&self) -> &'static str {
        self.solver.name()
    }

    /// Starts (or stops) recording every QP handed to the solver, as stated before any
    /// relaxation — the instances benchmarks and solver tests replay. Decentralized QPs are kept
    /// per agent and returned agent by agent.
    pub fn set_capture(&mut self, on: bool) {
        self.capture = if on { Some(self.capture.take().unwrap_or_default()) } else { None };
    }

    /// The QPs recorded since capture started (capture stays on).
    pub fn take_captured(&mut self) -> Vec<FilterQp> {
        let mut all = self.capture.as_mut().map(std::mem::take).unwrap_or_default();
        for a in &mut self.agents {
            all.append(&mut a.captured);
        }
        all
    }
}

/// The safety filter: settings plus the barrier they select. Immutable during a run.
pub struct SafetyFilter {
    settings: SafetySettings,
    barrier: Box<dyn Barrier>,
    /// Decentralized agents use the three-variable kernel ([`project3`]) first.
    kernel: bool,
}

impl SafetyFilter {
    /// Builds a filter from validated settings.
    pub fn new(settings: SafetySettings) -> Result<Self, SafetyError> {
        settings.validate()?;
        let barrier = settings.barrier();
        let kernel = settings.solver == SolverChoice::DualActiveSet;
        Ok(Self { settings, barrier, kernel })
    }

    /// The settings.
    pub fn settings(&self) -> &SafetySettings {
        &self.settings
    }

    /// The barrier value h for agents at relative state `rel` (for reports and tests).
    pub fn barrier(&self) -> &dyn Barrier {
        self.barrier.as_ref()
    }

    /// Agent `i` as the backup barrier sees it (`None` for a state that is not finite, which
    /// the simulator reports).
    fn backup_agent(&self, i: usize, p: &[Vec3], v: &[Vec3]) -> Option<backup::BackupAgent> {
        backup::BackupAgent::new(p[i], v[i], self.settings.accel_bound(i)).ok()
    }

    /// Calls `take` with each row of the pair (`bi`, `bj`) under the backup barrier: one per
    /// local minimiser of the pair's braking-path distance and [`BACKUP_SAMPLES`] more at
    /// interior path times (which cover a flat or shifting minimum), with D_s inflated for the
    /// hold and the hold term ([`backup::with_hold_term`]). While the pair is outside D_s, a
    /// bound the backup inputs miss (the inflated h a little below 0 after a hold, the hold
    /// term, an interior time where the distance still falls) is raised to what they achieve,
    /// so the QP stays feasible; a pair already inside D_s keeps its rows as they are, so that
    /// the relaxation, if needed, pulls it back out (and is counted).
    fn backup_pair_rows(
        &self,
        bi: &backup::BackupAgent,
        bj: &backup::BackupAgent,
        dt: f64,
        mut take: impl FnMut(backup::PairRow),
    ) {
        let s = &self.settings;
        let bb = backup::BackupBarrier { gamma: s.gamma };
        let dist = backup::hold_distance(bi, bj, s.safety_distance_m, dt);
        let outside = (bi.p() - bj.p()).norm() >= s.safety_distance_m;
        let (ub_i, ub_j) = (bi.backup_input(), bj.backup_input());
        let mut each = |r: backup::PairRow, delta: Vec3| {
            let mut r = backup::with_hold_term(r, delta, dt);
            if outside {
                r.bound = r.bound.max(r.coeff_i.dot(&ub_i) + r.coeff_j.dot(&ub_j));
            }
            take(r);
        };
        bb.each_pair_row(bi, bj, dist, &mut each);
        let t_hi = bi.stop_time().max(bj.stop_time());
        if t_hi > 0.0 {
            for k in 1..=BACKUP_SAMPLES {
                let (r, delta) = bb.row_at_tau(bi, bj, dist, t_hi * k as f64 / (BACKUP_SAMPLES + 1) as f64);
                each(r, delta);
            }
        }
    }

    /// Braking authority a_i + a_j of a pair (m/s²): the box guarantees a_max along any direction.
    fn braking_accel(&self) -> f64 {
        self.settings.accel_max.map_or(0.0, |a| 2.0 * a)
    }

    /// Appends agent i's environment rows (obstacles, floor, ceiling, the speed limit
    /// `speed_limit`) on its own input. With `fallback` (the brake split's u_i^f and its drift
    /// tolerance) each constraint's rows are relaxed to what the fallback achieves as pair rows
    /// are (see [`ShareRule::Brake`]): end-of-hold rows by any miss, sample rows by a drift
    /// below the violation tolerance — so the fallback stays feasible for the agent's own QP.
    #[allow(clippy::too_many_arguments)]
    fn environment_rows(
        &self,
        i: usize,
        p: Vec3,
        v: Vec3,
        dt: f64,
        speed_limit: Option<f64>,
        fallback: Option<(Vec3, f64)>,
        rows: &mut Vec<CbfRow>,
        owners: &mut Vec<RowOwner>,
        unmet: &mut f64,
    ) {
        let s = &self.settings;
        let start = rows.len();
        // Rows before these may have no owners (decentralized pair rows): owners[k − offset].
        let offset = rows.len() - owners.len();
        let relax = |rows: &mut [CbfRow]| {
            if let Some((fi, drift)) = fallback {
                for (k, r) in rows.iter_mut().enumerate() {
                    let miss = r.coeff.dot(&fi) - r.bound;
                    if miss > 0.0 && (k > 0 || miss <= drift) {
                        r.bound += miss;
                    }
                }
            }
        };
        // The backup barrier: the agent's own braking path; while the agent is outside the
        // real keep-out set its rows (for the hold-inflated one) are relaxed to what the backup
        // input achieves, so that input stays feasible for every row.
        let backup =
            (s.cbf == CbfKind::Backup).then(|| backup::BackupAgent::new(p, v, s.accel_bound(i)).ok()).flatten();
        let backup_relax = |rows: &mut [CbfRow], outside: bool| {
            if let (Some(a), true) = (backup, outside) {
                let ub = a.backup_input();
                rows.iter_mut().for_each(|r| r.bound = r.bound.max(r.coeff.dot(&ub)));
            }
        };
        for (k, o) in s.obstacles.iter().enumerate() {
            let c = Vec3::from(o.centre);
            let rel = Relative { dp: p - c, dv: v };
            if s.sensing_range_m.is_some_and(|r| rel.dp.norm() - o.radius > r) {
                continue;
            }
            let before = rows.len();
            self.barrier.rows(&rel, o.radius, s.accel_bound(i), dt, rows);
            relax(&mut rows[before..]);
            backup_relax(&mut rows[before..], rel.dp.norm() >= o.radius);
            let towards = (c - p).try_normalize(1e-12).unwrap_or(Vec3::x());
            let what = Constraint::Obstacle { index: k };
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what, towards }));
        }
        let up = Vec3::z();
        let bb = backup::BackupBarrier { gamma: s.gamma };
        if let Some(zmin) = s.altitude_min_m {
            let before = rows.len();
            match backup {
                // With the hold term of a half-space nᵀp ≥ c: ½dt²·nᵀu over one hold.
                Some(a) => {
                    let mut r = bb.floor_row(&a, zmin + backup::hold_offset(&a, up, dt)).1;
                    r.coeff -= up * (0.5 * dt);
                    rows.push(r)
                }
                None => cbf::halfspace_rows(s.gamma, up, zmin, p, v, dt, rows),
            }
            relax(&mut rows[before..]);
            backup_relax(&mut rows[before..], p.z >= zmin);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what: Constraint::Floor, towards: -up }));
        }
        if let Some(zmax) = s.altitude_max_m {
            let before = rows.len();
            match backup {
                Some(a) => {
                    let mut r = bb.ceiling_row(&a, zmax - backup::hold_offset(&a, -up, dt)).1;
                    r.coeff += up * (0.5 * dt);
                    rows.push(r)
                }
                None => cbf::halfspace_rows(s.gamma, -up, -zmax, p, v, dt, rows),
            }
            relax(&mut rows[before..]);
            backup_relax(&mut rows[before..], p.z <= zmax);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what: Constraint::Ceiling, towards: up }));
        }
        if let Some(vm) = speed_limit {
            // h = v_max² − ‖v‖², ḣ + γh ≥ 0 at the sample: −2vᵀu + γ(v_max² − ‖v‖²) ≥ 0. The
            // brake-split fallback −2γv meets it (−4γ‖v‖² ≤ γ(v_max² − ‖v‖²)), so it never
            // costs feasibility there.
            rows.push(CbfRow { coeff: v * 2.0, bound: s.gamma * (vm * vm - v.norm_squared()) });
            let towards = v.try_normalize(1e-12).unwrap_or(Vec3::x());
            owners.push(RowOwner { i, what: Constraint::SpeedLimit, towards });
        }
        // A row no input enters (a stopped agent's speed row, the backup barrier of a stopped
        // or receding agent) cannot go into a QP: it is left out if it holds, and its deficit
        // is reported (as an infeasible step) if it does not.
        let mut k = start;
        while k < rows.len() {
            if rows[k].coeff.norm_squared() == 0.0 {
                *unmet = unmet.max(-rows[k].bound);
                rows.remove(k);
                owners.remove(k - offset);
            } else {
                k += 1;
            }
        }
    }

    /// Filters the protocol inputs `u_hat` (m/s²) into safe inputs `out` for agents at
    /// positions `p` (m) and velocities `v` (m/s), input held for `dt` (s).
    pub fn apply(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        state: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        match self.settings.mode {
            FilterMode::Centralized => self.apply_centralized(p, v, u_hat, dt, state, out),
            FilterMode::Decentralized => self.apply_decentralized(p, v, u_hat, dt, state, out),
        }
    }

    fn apply_centralized(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        st: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        let n = p.len();
        let s = &self.settings;
        let range = s.sensing_range_m.unwrap_or(f64::INFINITY);
        let speed_limit = s.speed_limit(dt);
        st.rows.clear();
        st.owners.clear();
        st.other.clear();
        // Largest violation of any row or bound at û, summed as `FilterQp::max_violation` sums
        // it (so the early exit below decides exactly as `solve_with_relaxation` would).
        let mut worst: f64 = 0.0;
        // The largest deficit of a row that no input enters (backup barrier only).
        let mut unmet: f64 = 0.0;
        let terms = PairTerms::new(s.gamma, s.safety_distance_m, dt);
        // Pair rows on Δa = u_i − u_j, i < j.
        for i in 0..n {
            for j in (i + 1)..n {
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                let d = rel.dp.norm();
                if d > range {
                    continue;
                }
                let before = st.rows.len();
                match s.cbf {
                    // The barrier's own rows, with the τ = 0 row's vanishing terms left out.
                    CbfKind::SecondOrder => {
                        let (r0, r1) = second_order_pair(&terms, rel.dp, rel.dv);
                        st.rows.push(r0);
                        st.rows.extend(r1);
                    }
                    CbfKind::Braking => {
                        self.barrier.rows(&rel, s.safety_distance_m, self.braking_accel(), dt, &mut st.rows)
                    }
                    CbfKind::Backup => {
                        // Rows on u_i and u_j separately; the coefficient on u_j goes to `other`.
                        // A row no input enters (a pair already inside D_s, stopped or
                        // separating) cannot go into the QP: if it fails, the step is infeasible.
                        let (bi, bj) = (self.backup_agent(i, p, v), self.backup_agent(j, p, v));
                        if let (Some(bi), Some(bj)) = (bi, bj) {
                            self.backup_pair_rows(&bi, &bj, dt, |r| {
                                if r.coeff_i.norm_squared() + r.coeff_j.norm_squared() > 0.0 {
                                    st.rows.push(CbfRow { coeff: r.coeff_i, bound: r.bound });
                                    st.other.push(r.coeff_j);
                                } else {
                                    unmet = unmet.max(-r.bound);
                                }
                            });
                        }
                        let towards = -rel.dp;
                        let (ui, uj) = (u_hat[i], u_hat[j]);
                        for (r, cj) in st.rows[before..].iter().zip(&st.other[before..]) {
                            worst = worst.max(r.coeff.dot(&ui) + cj.dot(&uj) - r.bound);
                            st.owners.push(RowOwner { i, what: Constraint::Agent { index: j }, towards });
                        }
                        continue;
                    }
                }
                let towards = -rel.dp;
                let (ui, uj) = (u_hat[i], u_hat[j]);
                for r in &st.rows[before..] {
                    let c = r.coeff;
                    let terms = [c.x * ui.x, c.y * ui.y, c.z * ui.z, -c.x * uj.x, -c.y * uj.y, -c.z * uj.z];
                    worst = worst.max(terms.iter().sum::<f64>() - r.bound);
                    st.owners.push(RowOwner { i, what: Constraint::Agent { index: j }, towards });
                    st.other.push(-c);
                }
            }
        }
        let pair_count = st.rows.len();
        for i in 0..n {
            let before = st.rows.len();
            self.environment_rows(i, p[i], v[i], dt, speed_limit, None, &mut st.rows, &mut st.owners, &mut unmet);
            let ui = u_hat[i];
            for r in &st.rows[before..] {
                let c = r.coeff;
                worst = worst.max([c.x * ui.x, c.y * ui.y, c.z * ui.z].iter().sum::<f64>() - r.bound);
            }
            let b = s.qp_bound(i, ui);
            for x in [ui.x, ui.y, ui.z] {
                worst = worst.max(-b - x).max(x - b);
            }
        }
        st.joint_relaxed = unmet > 0.0;
        let unenforceable = FilterStep { infeasible: unmet > 0.0, max_slack: unmet, ..FilterStep::default() };
        if worst <= 0.0 {
            // û satisfies everything: nothing to solve, no multipliers, no blockers.
            out.copy_from_slice(u_hat);
            st.blockers.iter_mut().for_each(|b| *b = None);
            return unenforceable;
        }

        let qp = &mut st.qp;
        qp.target.clear();
        qp.target.extend(u_hat.iter().flat_map(|u| [u.x, u.y, u.z]));
        reset_vars(qp, 3 * n, |k| s.qp_bound(k / 3, u_hat[k / 3]));
        qp.rows.clear();
        qp.rhs.clear();
        for (k, row) in st.rows.iter().enumerate() {
            let owner = st.owners[k];
            let (i, c) = (owner.i, row.coeff);
            if let (true, Constraint::Agent { index: j }) = (k < pair_count, owner.what) {
                let o = st.other[k];
                qp.rows.push_row([
                    (3 * i, c.x),
                    (3 * i + 1, c.y),
                    (3 * i + 2, c.z),
                    (3 * j, o.x),
                    (3 * j + 1, o.y),
                    (3 * j + 2, o.z),
                ]);
            } else {
                qp.rows.push_row([(3 * i, c.x), (3 * i + 1, c.y), (3 * i + 2, c.z)]);
            }
            qp.rhs.push(row.bound);
        }

        let mut report = FilterStep::default();
        if let Some(c) = st.capture.as_mut() {
            if qp.max_violation(&qp.target) > 0.0 {
                c.push(qp.clone());
            }
        }
        solve_with_relaxation(st.solver.as_mut(), qp, &mut st.sol, s.slack_weight, &mut report);
        report.infeasible |= unenforceable.infeasible;
        report.max_slack = report.max_slack.max(unenforceable.max_slack);
        st.joint_relaxed = report.infeasible || report.failed;
        for (i, o) in out.iter_mut().enumerate() {
            *o = Vec3::new(st.sol.x[3 * i], st.sol.x[3 * i + 1], st.sol.x[3 * i + 2]);
        }
        report.active = out.iter().zip(u_hat).any(|(a, b)| (a - b).norm() > 1e-9);
        // Most binding constraint per agent, for deadlock resolution.
        let mut best = vec![0.0f64; n];
        st.blockers.iter_mut().for_each(|b| *b = None);
        for (k, owner) in st.owners.iter().enumerate() {
            let m = st.sol.row_mult.get(k).copied().unwrap_or(0.0);
            let pair = match owner.what {
                Constraint::Agent { index } => Some(index),
                _ => None,
            };
            let towards = match pair {
                Some(_) => owner.towards.try_normalize(1e-12).unwrap_or(Vec3::x()),
                None => owner.towards,
            };
            if m > best[owner.i] {
                best[owner.i] = m;
                st.blockers[owner.i] = Some(Blocker { what: owner.what, towards });
            }
            if let Some(j) = pair {
                if m > best[j] {
                    best[j] = m;
                    st.blockers[j] = Some(Blocker { what: Constraint::Agent { index: owner.i }, towards: -towards });
                }
            }
        }
        report
    }

    /// The decentralized filter (model §7): agent i solves min ‖u_i − û_i‖² over its own input,
    /// with share ρ of every sensed pair's bound, independently of the others.
    ///
    /// **Neighbours.** With a finite sensing range R the agents within R are found with a
    /// [`SpatialGrid`] of cell R, built once per step — O(N) per step at bounded density — and
    /// the neighbour list equals a brute-force scan's, in the same order, so both give
    /// bit-identical inputs. With an *unlimited* range every pair is sensed; the grid then uses a
    /// cut-off radius r below which rows are built, and skipping the pairs beyond r is exact
    /// only when none of their rows could bind. That is checked, not assumed: for the barrier
    /// in use a lower bound on each far row's slack at any u_i with ‖u_i‖ ≤ a, for pairs at
    /// distance ≥ r closing at most at w = ‖v_i‖ + max_j ‖v_j‖, is positive (see
    /// [`Self::far_field_clear`]); r is chosen a priori from max‖û‖ and the fastest agent, and
    /// after the solve each agent checks the bound with a = ‖u*_i‖. If it holds, u*_i satisfies
    /// every skipped row, so it is the optimum of the full QP; if not (counted in
    /// [`FilterState::far_field_fallbacks`]) the agent is re-solved against every other agent.
    /// Cost then depends on speeds and inputs: give large swarms a finite range.
    ///
    /// **Parallelism.** Agents are solved in parallel with rayon. Each agent's answer depends
    /// only on the shared positions, velocities and inputs and on its own solver's warm start,
    /// so results are bit-identical for any number of threads.
    fn apply_decentralized(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        st: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        let s = &self.settings;
        let n = p.len();
        let use_grid = match st.neighbour_search {
            NeighbourSearch::Auto => n > BRUTE_FORCE_MAX_AGENTS,
            NeighbourSearch::Grid => true,
            NeighbourSearch::BruteForce => false,
        };
        // The backup barrier has no far-field bound: with an unlimited range it scans every
        // pair (give large swarms a sensing range).
        let use_grid = use_grid && !(s.cbf == CbfKind::Backup && s.sensing_range_m.is_none());
        // Search radius and whether skipped far pairs must be checked after the solve.
        let vmax = v.iter().map(|x| x.norm()).fold(0.0, f64::max);
        let (radius, check_far) = match s.sensing_range_m {
            Some(r) => (r, false),
            None if use_grid => {
                // A guess (checked after the solve): twice the largest nominal input, or what
                // the largest box allows.
                let boxed = (0..n).map(|i| s.accel_bound(i)).fold(0.0, f64::max) * 3f64.sqrt();
                let a0 = (2.0 * u_hat.iter().map(|u| u.norm()).fold(0.0, f64::max) + 1.0).min(boxed);
                (self.far_field_radius(a0, 2.0 * vmax, dt), true)
            }
            None => (f64::INFINITY, false),
        };
        // A finite range: Verlet lists (exact, reused across steps). Unlimited: the grid at the
        // far-field radius, rebuilt every step.
        let lists = if use_grid && !check_far && st.lists.refresh(p, radius) { Some(&st.lists) } else { None };
        let grid = if use_grid && lists.is_none() && st.grid.build(p, radius) { Some(&st.grid) } else { None };
        let range = s.sensing_range_m.unwrap_or(f64::INFINITY);
        let speed_limit = s.speed_limit(dt);
        let capture = st.capture.is_some();
        let each = |w: &mut AgentScratch, (i, (a, o)): (usize, (&mut AgentSlot, &mut Vec3))| {
            a.report = FilterStep::default();
            a.fell_back = false;
            match (lists, grid) {
                // Filtered inside `solve_agent`, with the rows.
                (Some(_), _) => w.neighbours.clear(),
                (None, Some(g)) => g.neighbours_within(p, i, radius, &mut w.neighbours),
                (None, None) => {
                    w.neighbours.clear();
                    w.neighbours.extend((0..n).filter(|&j| j != i && (p[i] - p[j]).norm() <= range));
                }
            }
            let listed = lists.map(|l| (l.candidates(i), radius));
            *o = self.solve_agent(i, p, v, u_hat, dt, a, w, capture, listed, speed_limit);
            if check_far && grid.is_some() && !self.far_field_clear(radius, o.norm(), v[i].norm() + vmax, dt) {
                a.fell_back = true;
                let first = a.report;
                w.neighbours.clear();
                w.neighbours.extend((0..n).filter(|&j| j != i));
                *o = self.solve_agent(i, p, v, u_hat, dt, a, w, capture, None, speed_limit);
                a.report.solves += first.solves;
                a.report.solve_time_s += first.solve_time_s;
                a.report.max_solve_s = a.report.max_solve_s.max(first.max_solve_s);
            }
        };
        st.agents.par_iter_mut().zip(out.par_iter_mut()).enumerate().for_each_init(AgentScratch::default, each);
        st.closest = lists.map(|l| closest_listed(l, p, &st.agents));
        let mut report = FilterStep::default();
        for (i, a) in st.agents.iter().enumerate() {
            report.solves += a.report.solves;
            report.solve_time_s += a.report.solve_time_s;
            report.max_solve_s = report.max_solve_s.max(a.report.max_solve_s);
            report.active |= a.report.active;
            report.infeasible |= a.report.infeasible;
            report.failed |= a.report.failed;
            report.max_slack = report.max_slack.max(a.report.max_slack);
            st.far_field_fallbacks += a.fell_back as u64;
            st.blockers[i] = a.blocker;
        }
        report
    }

    /// Appends agent i's share of the rows of every sensed pair `(j, Δp = p_i − p_j)` to
    /// `rows` (with j in `row_j`); returns the largest violation of those rows at û_i.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pair_rows(
        &self,
        sensed: impl Iterator<Item = (usize, Vec3)>,
        (p, v): (&[Vec3], &[Vec3]),
        vi: Vec3,
        ui: Vec3,
        dt: f64,
        share: AgentShare,
        rows: &mut Vec<CbfRow>,
        row_j: &mut Vec<u32>,
        unmet: &mut f64,
    ) -> f64 {
        let s = &self.settings;
        let brake = -2.0 * s.gamma;
        let mut worst: f64 = 0.0;
        match s.cbf {
            // The same rows as `SecondOrderCbf::rows`, with the per-step terms computed once.
            CbfKind::SecondOrder => {
                let terms = PairTerms::new(s.gamma, s.safety_distance_m, dt);
                // One loop per share rule, so that the rule is not tested per row.
                match share.rule {
                    ShareRule::Fixed => {
                        let take = |r, j, _, _| share.take_fixed(r, j);
                        worst = second_order_sensed(&terms, sensed, v, vi, ui, brake, take, rows, row_j);
                    }
                    ShareRule::Brake => {
                        let take = |r, _, d, e| share.take_brake(r, d, e);
                        worst = second_order_sensed(&terms, sensed, v, vi, ui, brake, take, rows, row_j);
                    }
                }
            }
            CbfKind::Braking => {
                for (j, dp) in sensed {
                    let dv = vi - v[j];
                    let dfall = dv * brake;
                    let before = rows.len();
                    self.barrier.rows(&Relative { dp, dv }, s.safety_distance_m, self.braking_accel(), dt, rows);
                    for (k, row) in rows.iter_mut().enumerate().skip(before) {
                        let r = share.take(*row, j, dfall, k > before);
                        worst = worst.max(r.coeff.dot(&ui) - r.bound);
                        *row = r;
                        row_j.push(j as u32);
                    }
                }
            }
            // Each pair's row split around the two backup inputs, ρ_ij to i and ρ_ji to j
            // (the fixed shares; ½ each with the brake rule): both backups meet their halves.
            // A half no input of i enters is left out if it holds and counted if it fails.
            CbfKind::Backup => {
                let i = share.i;
                let Some(bi) = self.backup_agent(i, p, v) else { return worst };
                for (j, _) in sensed {
                    let Some(bj) = self.backup_agent(j, p, v) else { continue };
                    let rho = match share.rule {
                        ShareRule::Fixed => share.fixed_share(j),
                        ShareRule::Brake => 0.5,
                    };
                    let (ub_i, ub_j) = (bi.backup_input(), bj.backup_input());
                    self.backup_pair_rows(&bi, &bj, dt, |r| {
                        let (mine, _) = backup::split(&r, ub_i, ub_j, rho);
                        if mine.coeff.norm_squared() > 0.0 {
                            worst = worst.max(mine.coeff.dot(&ui) - mine.bound);
                            rows.push(mine);
                            row_j.push(j as u32);
                        } else {
                            *unmet = unmet.max(-mine.bound);
                        }
                    });
                }
            }
        }
        worst
    }

    /// Builds and solves agent i's QP in the scratch `w`, against the Verlet candidates
    /// `listed` (the candidate list and the sensing radius) or else `w.neighbours`; returns u*_i.
    /// When û_i already satisfies every row and the box, no QP is built at all.
    #[allow(clippy::too_many_arguments)]
    fn solve_agent(
        &self,
        i: usize,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        a: &mut AgentSlot,
        w: &mut AgentScratch,
        capture: bool,
        listed: Option<(&[u32], f64)>,
        speed_limit: Option<f64>,
    ) -> Vec3 {
        let s = &self.settings;
        w.rows.clear();
        w.owners.clear();
        w.row_j.clear();
        a.report = FilterStep::default();
        a.blocker = None;
        let (pi, vi, ui) = (p[i], v[i], u_hat[i]);
        let drift = 2.0 * s.gamma * s.gamma * s.safety_distance_m * crate::sim::metrics::VIOLATION_TOL_M;
        let share = AgentShare { rule: s.share_rule, i, share: s.share, fi: vi * (-2.0 * s.gamma), drift };
        // The largest deficit of a row no input of i enters (backup barrier only).
        let mut unmet = 0.0f64;
        // Largest violation of any row at û_i, as `FilterQp::max_violation` measures it.
        let mut worst = match listed {
            // Verlet candidates: the brute-force test, `‖p_i − p_j‖ ≤ R`, first, without a
            // branch per candidate (a third fail it, unpredictably); the candidates above i
            // also give the closest-pair metric its minimum.
            Some((candidates, range)) => {
                let within = verlet::Within::new(range);
                w.sensed.resize(candidates.len(), (0, Vec3::zeros()));
                let above = candidates.partition_point(|&j| j as usize <= i);
                let mut k = 0;
                let mut nearest2 = f64::INFINITY;
                for (c, &j) in candidates.iter().enumerate() {
                    let dp = pi - p[j as usize];
                    let d2 = dp.norm_squared();
                    if c >= above {
                        nearest2 = nearest2.min(d2);
                    }
                    w.sensed[k] = (j as usize, dp);
                    k += within.test_branchless(dp, d2) as usize;
                }
                a.nearest2 = nearest2;
                let sensed = w.sensed[..k].iter().copied();
                self.pair_rows(sensed, (p, v), vi, ui, dt, share, &mut w.rows, &mut w.row_j, &mut unmet)
            }
            None => {
                let sensed = w.neighbours.iter().map(|&j| (j, pi - p[j]));
                self.pair_rows(sensed, (p, v), vi, ui, dt, share, &mut w.rows, &mut w.row_j, &mut unmet)
            }
        };
        let pairs = w.rows.len();
        let fallback = (s.share_rule == ShareRule::Brake).then_some((share.fi, share.drift));
        self.environment_rows(i, pi, vi, dt, speed_limit, fallback, &mut w.rows, &mut w.owners, &mut unmet);
        for r in &w.rows[pairs..] {
            worst = worst.max(r.coeff.dot(&ui) - r.bound);
        }
        let box_bound = s.qp_bound(i, ui);
        if box_bound.is_finite() {
            worst = worst.max(ui.amax() - box_bound);
        }
        if unmet > 0.0 {
            a.report.infeasible = true;
            a.report.max_slack = unmet;
        }
        if worst <= 0.0 {
            return ui;
        }
        // The general solvers' form of the QP: needed to record it, without the kernel, or
        // when the kernel does not finish.
        let built = capture || !self.kernel;
        if built {
            agent_qp(&mut w.qp, ui, &w.rows, box_bound);
            if capture {
                a.captured.push(w.qp.clone());
            }
        }
        let mut report = FilterStep::default();
        let mut o = None;
        if self.kernel {
            // The common case: the exact three-variable kernel. What it cannot finish
            // (infeasible rows, the step cap) goes to the general solver, which relaxes.
            // Warm start: the constraints active at this agent's last kernel solve.
            let m = w.rows.len();
            let mut warm = [0usize; 3];
            let mut nw = 0;
            for id in &a.warm[..a.warm_len as usize] {
                if let Some(c) = id.find(&w.row_j, pairs, m) {
                    warm[nw] = c;
                    nw += 1;
                }
            }
            // The TSC clock: a vDSO clock read costs a few percent of a crowd's step.
            let t0 = quanta::Instant::now();
            let outcome = w.projector.solve_warm(ui, &w.rows, box_bound, &warm[..nw]);
            let el = t0.elapsed().as_secs_f64();
            report.solves += 1;
            report.solve_time_s += el;
            report.max_solve_s = el;
            a.warm_len = 0;
            if outcome == project3::Outcome::Solved {
                for &c in &w.projector.active {
                    a.warm[a.warm_len as usize] = RowId::of(c, &w.row_j, pairs, m);
                    a.warm_len += 1;
                }
                o = Some(w.projector.u);
            } else if !built {
                agent_qp(&mut w.qp, ui, &w.rows, box_bound);
            }
        }
        // The blocker: the row with the largest multiplier (the first on ties), if positive.
        let mut best = (0.0, usize::MAX);
        let mut consider = |k: usize, m: f64| {
            if m > best.0 || (m == best.0 && m > 0.0 && k < best.1) {
                best = (m, k);
            }
        };
        let o = match o {
            Some(o) => {
                // Only active rows have multipliers.
                let mult = &w.projector.mult;
                w.projector.active.iter().filter(|&&c| c < mult.len()).for_each(|&c| consider(c, mult[c]));
                o
            }
            None => {
                let solver = a.solver.get_or_insert_with(|| s.solver.make());
                solve_with_relaxation(solver.as_mut(), &mut w.qp, &mut w.sol, s.slack_weight, &mut report);
                w.sol.row_mult.iter().enumerate().for_each(|(k, &m)| consider(k, m));
                Vec3::new(w.sol.x[0], w.sol.x[1], w.sol.x[2])
            }
        };
        report.active = (o - ui).norm() > 1e-9;
        if unmet > 0.0 {
            report.infeasible = true;
            report.max_slack = report.max_slack.max(unmet);
        }
        a.report = report;
        if best.1 < pairs {
            let j = w.row_j[best.1] as usize;
            let towards = (p[j] - p[i]).try_normalize(1e-12).unwrap_or(Vec3::x());
            a.blocker = Some(Blocker { what: Constraint::Agent { index: j }, towards });
        } else if best.1 != usize::MAX {
            let owner = w.owners[best.1 - pairs];
            a.blocker = Some(Blocker { what: owner.what, towards: owner.towards });
        }
        o
    }

    /// Whether, in agent i's decentralized QP, every pair row of an agent j at distance ≥ `d`
    /// (m) with ‖v_i‖ + ‖v_j‖ ≤ `w` (m/s; so ‖Δv‖ ≤ w too) is satisfied by *any* input with
    /// ‖u_i‖ ≤ `a` (m/s²). Agent i keeps at least min(ρ, 1 − ρ)·k of a pair row gᵀΔa ≤ k with fixed
    /// shares (k > 0 here); with
    /// brake-split shares it keeps gᵀu_i^f + ½(k − gᵀ(u_i^f − u_j^f)) ≥ ½k − γ‖g‖w (clipping the
    /// end-of-hold rows only raises it), which is the fixed-share bound with ρ = ½ and a
    /// raised by γw. With that:
    ///
    /// - Second-order rows (both τ = 0 and τ = dt; the τ = dt bound is the weaker): the bound
    ///   k(τ) ≥ γ²(d² − D²) − (4γ + 2γ²τ)·d·w (the ‖Δv‖² terms are ≥ 0) and the coefficient
    ///   ‖c(τ)‖ ≤ d(2 + 4γτ + γ²τ²) + w(6τ + 6γτ² + γ²τ³), so the row holds when
    ///   f(d) = ρ·γ²(d² − D²) − ρ(4γ + 2γ²τ)dw − a·‖c‖ > 0. f is a quadratic in d whose smaller
    ///   root is ≤ 0, so f(d) > 0 for one d > 0 implies it for every larger d.
    /// - Braking rows: with A = a_i + a_j, the inflated distance D' = D + w·dt + ½A·dt², and
    ///   r = √(2A(d − D')), h ≥ r − w and the bound ≥ γ(r − w)³d − A·w·d/r, so the row holds
    ///   when ρ·(γ(r − w)³ − A·w/r) > a — increasing in d.
    pub fn far_field_clear(&self, d: f64, a: f64, w: f64, dt: f64) -> bool {
        let s = &self.settings;
        let (g, dd, t) = (s.gamma, s.safety_distance_m, dt);
        let (rho, a) = match s.share_rule {
            // The smaller of the pair's two shares.
            ShareRule::Fixed => (s.share.min(1.0 - s.share), a),
            ShareRule::Brake => (0.5, a + g * w),
        };
        if !(d.is_finite() && a.is_finite() && w.is_finite()) {
            return false;
        }
        match s.cbf {
            CbfKind::SecondOrder => {
                let lead = rho * g * g * (d * d - dd * dd);
                let cross = rho * (4.0 * g + 2.0 * g * g * t) * d * w;
                let coeff =
                    d * (2.0 + 4.0 * g * t + g * g * t * t) + w * (6.0 * t + 6.0 * g * t * t + g * g * t * t * t);
                lead - cross - a * coeff > 1e-9 * (1.0 + rho * g * g * d * d)
            }
            CbfKind::Braking => {
                let acc = self.braking_accel();
                let gap = d - (dd + w * t + 0.5 * acc * t * t);
                if gap <= 0.0 || acc <= 0.0 {
                    return false;
                }
                let root = (2.0 * acc * gap).sqrt();
                if root <= w {
                    return false;
                }
                let h = root - w;
                rho * (g * h * h * h - acc * w / root) - a > 1e-9 * (1.0 + a)
            }
            // No bound is derived for it: it never skips a pair (see `apply_decentralized`).
            CbfKind::Backup => false,
        }
    }

    /// A radius, within 0.1 % of the smallest, at which [`Self::far_field_clear`] holds for
    /// inputs up to `a` and speeds ‖v_i‖ + ‖v_j‖ up to `w` (bracketed by doubling from 2·D_s,
    /// then bisected); +∞ if none below 2^40·D_s.
    fn far_field_radius(&self, a: f64, w: f64, dt: f64) -> f64 {
        let mut lo = 0.0;
        let mut hi = 2.0 * self.settings.safety_distance_m;
        let mut found = false;
        for _ in 0..40 {
            if self.far_field_clear(hi, a, w, dt) {
                found = true;
                break;
            }
            lo = hi;
            hi *= 2.0;
        }
        if !found {
            return f64::INFINITY;
        }
        while hi - lo > 1e-3 * hi {
            let mid = 0.5 * (lo + hi);
            if self.far_field_clear(mid, a, w, dt) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        hi
    }
}

/// The closest listed pair (d, i, j), i < j, from each agent's smallest distance² to its
/// candidates above it: the same answer as [`verlet::NeighbourLists::closest_pair`] (the
/// lexicographic minimum of (d², i, j), and `None` beyond the lists' radius), with one agent's
/// candidates read again to name j.
fn closest_listed(lists: &verlet::NeighbourLists, p: &[Vec3], agents: &[AgentSlot]) -> Option<(f64, usize, usize)> {
    let mut best: Option<(f64, usize)> = None;
    for (i, a) in agents.iter().enumerate() {
        if a.nearest2.is_finite() && best.is_none_or(|(d2, _)| a.nearest2 < d2) {
            best = Some((a.nearest2, i));
        }
    }
    let (d2, i) = best?;
    let j = lists.candidates(i).iter().map(|&j| j as usize).find(|&j| j > i && (p[i] - p[j]).norm_squared() == d2)?;
    let d = d2.sqrt();
    (d <= lists.radius()).then_some((d, i, j))
}

/// The per-step constants of the second-order rows: the terms at the sample and at the end
/// of the hold (when dt > 0), and D² (m²).
#[derive(Debug, Clone, Copy)]
struct PairTerms {
    sample: SecondOrderTerms,
    hold: Option<SecondOrderTerms>,
    dist2: f64,
}

impl PairTerms {
    fn new(gamma: f64, dist: f64, dt: f64) -> Self {
        Self {
            sample: SecondOrderTerms::new(gamma, 0.0),
            hold: (dt > 0.0).then(|| SecondOrderTerms::new(gamma, dt)),
            dist2: dist * dist,
        }
    }
}

/// Exactly the rows of [`SecondOrderCbf::rows`] for Δp, Δv (same operations in the same order,
/// so the same bits — a unit test holds it to that), with the quantities both rows share
/// computed once: the row at the sample and, when dt > 0, the end-of-hold row.
#[inline(always)]
fn second_order_pair(t: &PairTerms, dp: Vec3, dv: Vec3) -> (CbfRow, Option<CbfRow>) {
    let (pv, vv) = (dp.dot(&dv), dv.norm_squared());
    let h = dp.norm_squared() - t.dist2;
    (t.sample.row_without_dv(dp, pv, vv, h), t.hold.map(|k| k.row(dp, dv, pv, vv, h)))
}

/// How agent i takes its part of a pair row (model §7): a fixed share of the bound — ρ when i
/// is the pair's lower index, 1 − ρ otherwise, so the two parts add up to the bound — or the
/// brake split around the common fallback u^f = −2γv (`fi` = u_i^f, m/s²).
#[derive(Debug, Clone, Copy)]
struct AgentShare {
    rule: ShareRule,
    /// Agent i's index.
    i: usize,
    /// ρ, the lower index's share.
    share: f64,
    fi: Vec3,
    /// The brake split's largest miss of a sample row tolerated as sample-and-hold drift:
    /// 2γ²D_s·[`crate::sim::metrics::VIOLATION_TOL_M`] (m²/s², the row's γ²h at that depth).
    drift: f64,
}

impl AgentShare {
    /// Agent i's part of the row `r` of its pair with agent `j`, where `dfall` = u_i^f − u_j^f
    /// and `end_of_hold` marks a row after the pair's first, which the brake split may relax
    /// (see [`ShareRule::Brake`]).
    #[inline(always)]
    fn take(&self, r: CbfRow, j: usize, dfall: Vec3, end_of_hold: bool) -> CbfRow {
        match self.rule {
            ShareRule::Fixed => self.take_fixed(r, j),
            ShareRule::Brake => self.take_brake(r, dfall, end_of_hold),
        }
    }

    /// Agent i's fixed share of its pair with `j`: ρ if i < j, else 1 − ρ.
    #[inline(always)]
    fn fixed_share(&self, j: usize) -> f64 {
        if self.i < j {
            self.share
        } else {
            1.0 - self.share
        }
    }

    /// [`Self::take`] under [`ShareRule::Fixed`].
    #[inline(always)]
    fn take_fixed(&self, r: CbfRow, j: usize) -> CbfRow {
        CbfRow { coeff: r.coeff, bound: r.bound * self.fixed_share(j) }
    }

    /// [`Self::take`] under [`ShareRule::Brake`].
    #[inline(always)]
    fn take_brake(&self, r: CbfRow, dfall: Vec3, end_of_hold: bool) -> CbfRow {
        let slack = r.bound - r.coeff.dot(&dfall);
        // End-of-hold rows the fallback itself misses are relaxed by that miss, sample rows
        // only by a drift below the violation tolerance.
        let slack = if end_of_hold || slack >= -self.drift { slack.max(0.0) } else { slack };
        CbfRow { coeff: r.coeff, bound: r.coeff.dot(&self.fi) + 0.5 * slack }
    }
}

/// `*worst = worst.max(x)` for a `worst` that is never NaN, without `f64::max`'s NaN fix-up
/// (a NaN `x` leaves `worst` as it is, as `f64::max` would).
#[inline(always)]
fn raise(worst: &mut f64, x: f64) {
    if x > *worst {
        *worst = x;
    }
}

/// Appends agent i's part, by `take` ([`AgentShare`]), of the second-order rows of every sensed
/// pair `(j, Δp)` to `rows` (with j in `row_j`); returns the largest violation at û_i = `ui`,
/// at least 0. `brake` = −2γ.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn second_order_sensed(
    terms: &PairTerms,
    sensed: impl Iterator<Item = (usize, Vec3)>,
    v: &[Vec3],
    vi: Vec3,
    ui: Vec3,
    brake: f64,
    take: impl Fn(CbfRow, usize, Vec3, bool) -> CbfRow,
    rows: &mut Vec<CbfRow>,
    row_j: &mut Vec<u32>,
) -> f64 {
    let mut worst = 0.0;
    for (j, dp) in sensed {
        let dv = vi - v[j];
        // u_i^f − u_j^f = −2γ·Δv.
        let dfall = dv * brake;
        let (r0, r1) = second_order_pair(terms, dp, dv);
        let r0 = take(r0, j, dfall, false);
        raise(&mut worst, r0.coeff.dot(&ui) - r0.bound);
        rows.push(r0);
        row_j.push(j as u32);
        if let Some(r1) = r1 {
            let r1 = take(r1, j, dfall, true);
            raise(&mut worst, r1.coeff.dot(&ui) - r1.bound);
            rows.push(r1);
            row_j.push(j as u32);
        }
    }
    worst
}

/// [`second_order_pair`] appended to a vector.
#[cfg(test)]
fn second_order_rows(g: f64, dist: f64, rel: &Relative, dt: f64, out: &mut Vec<CbfRow>) {
    let (r0, r1) = second_order_pair(&PairTerms::new(g, dist, dt), rel.dp, rel.dv);
    out.push(r0);
    out.extend(r1);
}

/// Fills `qp` with one agent's QP: target û_i, the box |u|∞ ≤ `box_bound`, one row per `rows`.
fn agent_qp(qp: &mut FilterQp, ui: Vec3, rows: &[CbfRow], box_bound: f64) {
    qp.target.clear();
    qp.target.extend([ui.x, ui.y, ui.z]);
    reset_vars(qp, 3, |_| box_bound);
    qp.rows.clear();
    qp.rhs.clear();
    for row in rows {
        qp.rows.push_row([(0, row.coeff.x), (1, row.coeff.y), (2, row.coeff.z)]);
        qp.rhs.push(row.bound);
    }
}

/// Resets a QP's variables to `n` unit-weight inputs with the box |x_k| ≤ `bound(k)`.
fn reset_vars(qp: &mut FilterQp, n: usize, bound: impl Fn(usize) -> f64) {
    qp.target.truncate(n);
    qp.weights.clear();
    qp.weights.resize(n, 1.0);
    qp.lower.clear();
    qp.lower.extend((0..n).map(|k| -bound(k)));
    qp.upper.clear();
    qp.upper.extend((0..n).map(&bound));
}

/// `solver.solve(qp, sol)`, counted and timed in `report`.
fn timed_solve(solver: &mut dyn QpSolver, qp: &FilterQp, sol: &mut QpSolution, report: &mut FilterStep) -> QpStatus {
    let t0 = Instant::now();
    let status = solver.solve(qp, sol);
    let dt = t0.elapsed().as_secs_f64();
    report.solves += 1;
    report.solve_time_s += dt;
    report.max_solve_s = report.max_solve_s.max(dt);
    status
}

/// Solves `qp`; on infeasibility re-solves with one slack s ≥ 0 on every row (cost ½·w·s²),
/// recording what happened in `report`. Leaves `qp` as it was given. When nothing constrains
/// the target (no violated row or bound) the solver is skipped.
fn solve_with_relaxation(
    solver: &mut dyn QpSolver,
    qp: &mut FilterQp,
    sol: &mut QpSolution,
    slack_weight: f64,
    report: &mut FilterStep,
) {
    let n = qp.vars();
    if qp.max_violation(&qp.target) <= 0.0 {
        sol.x.clear();
        sol.x.extend_from_slice(&qp.target);
        sol.row_mult.clear();
        sol.row_mult.resize(qp.rows.len(), 0.0);
        return;
    }
    let status = timed_solve(solver, qp, sol, report);
    if status == QpStatus::Solved {
        return;
    }
    if status == QpStatus::Infeasible && solver.name() != ClarabelSolver::NAME {
        // The dedicated solver's verdict rests on a dependence test with a tolerance; in a
        // crowd of nearly parallel rows it can call a feasible QP infeasible. A step is counted
        // infeasible only when the oracle agrees.
        let oracle = timed_solve(&mut ClarabelSolver::default(), qp, sol, report);
        if oracle == QpStatus::Solved && qp.max_violation(&sol.x) <= ORACLE_FEASIBILITY_TOL {
            return;
        }
    }
    report.infeasible |= status == QpStatus::Infeasible;
    // Relax: variable n is the slack, with every barrier row gaining −s.
    let mut relaxed = FilterQp::new(qp.target.clone());
    relaxed.target.push(0.0);
    relaxed.weights = qp.weights.clone();
    relaxed.weights.push(slack_weight);
    relaxed.lower = qp.lower.clone();
    relaxed.lower.push(0.0);
    relaxed.upper = qp.upper.clone();
    relaxed.upper.push(f64::INFINITY);
    for k in 0..qp.rows.len() {
        relaxed.rows.push_row(qp.rows.row(k).chain([(n, -1.0)]));
    }
    relaxed.rhs = qp.rhs.clone();
    let t0 = Instant::now();
    let mut status = solver.solve(&relaxed, sol);
    if status != QpStatus::Solved {
        // The relaxed problem is always feasible; a second failure is the solver's. Try the
        // oracle before giving up, and say so.
        status = ClarabelSolver::default().solve(&relaxed, sol);
        report.failed = true;
    }
    let dt = t0.elapsed().as_secs_f64();
    report.solves += 1;
    report.solve_time_s += dt;
    report.max_solve_s = report.max_solve_s.max(dt);
    if status == QpStatus::Solved {
        report.max_slack = report.max_slack.max(sol.x[n]);
        sol.x.truncate(n);
        sol.row_mult.truncate(qp.rows.len());
    } else {
        // Nothing solved: hold the target clipped to the box, and the step is marked failed.
        sol.x.clear();
        sol.x.extend(qp.target.iter().zip(qp.lower.iter().zip(&qp.upper)).map(|(t, (lo, hi))| t.clamp(*lo, *hi)));
        sol.row_mult.clear();
        sol.row_mult.resize(qp.rows.len(), 0.0);
        report.failed = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filter(settings: SafetySettings) -> (SafetyFilter, FilterState) {
        let st = FilterState::new(&settings, 2);
        (SafetyFilter::new(settings).unwrap(), st)
    }

    /// A solver that calls every QP infeasible, as the dedicated solver can in a crowd of
    /// nearly parallel rows.
    struct CallsEverythingInfeasible;

    impl QpSolver for CallsEverythingInfeasible {
        fn name(&self) -> &'static str {
            "pessimist"
        }
        fn solve(&mut self, _: &FilterQp, _: &mut QpSolution) -> QpStatus {
            QpStatus::Infeasible
        }
    }

    /// An `Infeasible` verdict counts only when the oracle agrees: a feasible QP is solved (to
    /// the closed-form projection onto x₀ ≤ 1), an infeasible one (x₀ ≤ 1 and x₀ ≥ 2) is
    /// counted and relaxed.
    #[test]
    fn infeasible_verdict_is_confirmed_by_the_oracle() {
        let mut qp = FilterQp::new(vec![3.0, 0.0, 0.0]);
        qp.rows.push_row([(0, 1.0)]);
        qp.rhs.push(1.0);
        let (mut sol, mut report) = (QpSolution::default(), FilterStep::default());
        solve_with_relaxation(&mut CallsEverythingInfeasible, &mut qp, &mut sol, 1e6, &mut report);
        assert!(!report.infeasible && !report.failed, "{report:?}");
        assert!((sol.x[0] - 1.0).abs() < 1e-7 && sol.x[1].abs() < 1e-7, "{:?}", sol.x);
        qp.rows.push_row([(0, -1.0)]);
        qp.rhs.push(-2.0);
        let (mut sol, mut report) = (QpSolution::default(), FilterStep::default());
        solve_with_relaxation(&mut CallsEverythingInfeasible, &mut qp, &mut sol, 1e6, &mut report);
        assert!(report.infeasible && report.max_slack > 0.0, "{report:?}");
    }

    /// Two agents flying at each other: the filter must change the inputs so that the sampled
    /// distance never drops below D_s, and h(x⁺) ≥ 0 after every filtered step.
    #[test]
    fn head_on_pair_never_goes_below_safety_distance() {
        for mode in [FilterMode::Centralized, FilterMode::Decentralized] {
            let settings = SafetySettings { mode, ..SafetySettings::default() };
            let (f, mut st) = filter(settings);
            let mut p = vec![Vec3::new(-5.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0)];
            let mut v = vec![Vec3::new(2.0, 0.0, 0.0), Vec3::new(-2.0, 0.0, 0.0)];
            let dt = 0.01;
            let mut min_d = f64::INFINITY;
            for _ in 0..1000 {
                // A nominal input that pushes them together.
                let uh = vec![Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
                let mut u = vec![Vec3::zeros(); 2];
                let r = f.apply(&p, &v, &uh, dt, &mut st, &mut u);
                assert!(!r.infeasible);
                for i in 0..2 {
                    crate::dynamics::Dynamics::step(&crate::dynamics::DoubleIntegrator, &mut p[i], &mut v[i], u[i], dt);
                }
                min_d = min_d.min((p[0] - p[1]).norm());
            }
            assert!(min_d >= 2.0 - 1e-9, "{mode:?}: {min_d}");
            assert!(min_d < 2.2, "{mode:?}: the filter should let them come close: {min_d}");
        }
    }

    /// With an acceleration box too small to brake, the QP is infeasible: the step is counted,
    /// relaxed, and the box still holds.
    #[test]
    fn infeasible_step_is_reported_and_box_holds() {
        let settings = SafetySettings { accel_max: Some(0.1), ..SafetySettings::default() };
        let (f, mut st) = filter(settings);
        let p = vec![Vec3::new(-1.2, 0.0, 0.0), Vec3::new(1.2, 0.0, 0.0)];
        let v = vec![Vec3::new(3.0, 0.0, 0.0), Vec3::new(-3.0, 0.0, 0.0)];
        let uh = vec![Vec3::zeros(); 2];
        let mut u = vec![Vec3::zeros(); 2];
        let r = f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
        assert!(r.infeasible && r.max_slack > 0.0);
        assert!(u.iter().all(|a| a.amax() <= 0.1 + 1e-7), "{u:?}");
        // It brakes as hard as allowed, apart.
        assert!(u[0].x < -0.099 && u[1].x > 0.099);
    }

    #[test]
    fn floor_and_obstacle_rows_keep_agent_out() {
        let settings = SafetySettings {
            altitude_min_m: Some(0.5),
            obstacles: vec![Obstacle { centre: [3.0, 0.0, 2.0], radius: 1.0 }],
            ..SafetySettings::default()
        };
        let mut st = FilterState::new(&settings, 1);
        let f = SafetyFilter::new(settings).unwrap();
        let mut p = vec![Vec3::new(0.0, 0.0, 2.0)];
        let mut v = vec![Vec3::new(1.0, 0.0, -1.0)];
        let (mut zmin, mut dmin) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..800 {
            let uh = vec![Vec3::new(0.5, 0.0, -0.5)];
            let mut u = vec![Vec3::zeros()];
            f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
            crate::dynamics::Dynamics::step(&crate::dynamics::DoubleIntegrator, &mut p[0], &mut v[0], u[0], 0.01);
            zmin = zmin.min(p[0].z);
            dmin = dmin.min((p[0] - Vec3::new(3.0, 0.0, 2.0)).norm());
        }
        assert!(zmin >= 0.5 - 1e-9, "{zmin}");
        assert!(dmin >= 1.0 - 1e-9, "{dmin}");
    }

    #[test]
    fn settings_are_validated() {
        let bad = SafetySettings { gamma: -1.0, ..SafetySettings::default() };
        assert!(bad.validate().is_err());
        let braking = SafetySettings { cbf: CbfKind::Braking, ..SafetySettings::default() };
        assert!(braking.validate().is_err());
        let ok = SafetySettings { cbf: CbfKind::Braking, accel_max: Some(3.0), ..SafetySettings::default() };
        assert!(ok.validate().is_ok());
    }

    mod decentralized {
        use super::super::*;
        use crate::builtin::{jittered_swarm, SphereSwap};
        use crate::dynamics::{DoubleIntegrator, Dynamics};
        use rand::{Rng, SeedableRng};

        fn bits(u: &[Vec3]) -> Vec<[u64; 3]> {
            u.iter().map(|x| [x.x.to_bits(), x.y.to_bits(), x.z.to_bits()]).collect()
        }

        /// Runs `steps` filtered steps from a jittered swarm and returns every step's inputs.
        fn trajectory(settings: &SafetySettings, n: usize, search: NeighbourSearch, steps: usize) -> Vec<Vec<Vec3>> {
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let mut st = FilterState::new(settings, n);
            st.neighbour_search = search;
            let (mut p, mut v, u_hat) = jittered_swarm(n, 2.5, 3);
            let mut out = vec![Vec3::zeros(); n];
            let mut all = Vec::new();
            for _ in 0..steps {
                f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
                for i in 0..n {
                    DoubleIntegrator.step(&mut p[i], &mut v[i], out[i], 0.01);
                }
                all.push(out.clone());
            }
            all
        }

        /// The kernel, warm-started step to step from each agent's last active set, against
        /// Clarabel on every agent's QP along a crowded trajectory: the same inputs to the
        /// interior-point method's accuracy, and the warm starts really taken.
        #[test]
        fn warm_started_kernel_matches_clarabel_along_a_trajectory() {
            let settings = SphereSwap::new(60).safety;
            let oracle_settings = SafetySettings { solver: SolverChoice::Clarabel, ..settings.clone() };
            let (f, g) =
                (SafetyFilter::new(settings.clone()).unwrap(), SafetyFilter::new(oracle_settings.clone()).unwrap());
            let n = 60;
            let (mut sf, mut sg) = (FilterState::new(&settings, n), FilterState::new(&oracle_settings, n));
            let (mut p, mut v, u_hat) = jittered_swarm(n, 2.3, 11);
            let (mut a, mut b) = (vec![Vec3::zeros(); n], vec![Vec3::zeros(); n]);
            let mut modified = 0;
            for _ in 0..40 {
                f.apply(&p, &v, &u_hat, 0.01, &mut sf, &mut a);
                g.apply(&p, &v, &u_hat, 0.01, &mut sg, &mut b);
                for i in 0..n {
                    let scale = 1.0 + b[i].norm();
                    assert!((a[i] - b[i]).norm() <= 1e-6 * scale, "agent {i}: {} vs {}", a[i], b[i]);
                    modified += ((a[i] - u_hat[i]).norm() > 1e-6) as usize;
                    DoubleIntegrator.step(&mut p[i], &mut v[i], a[i], 0.01);
                }
            }
            let warm = sf.agents.iter().filter(|x| x.warm_len > 0).count();
            assert!(modified > 200 && warm > 5, "{modified} modified inputs, {warm} agents with a warm start");
        }

        /// The closest pair found while reading the candidates is the lists' own, which is the
        /// brute-force one: along a jittered swarm's trajectory, and on an exact lattice where
        /// every nearest pair ties.
        #[test]
        fn closest_listed_pair_is_the_brute_force_one() {
            let settings = SphereSwap::new(300).safety;
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let n = 300;
            let mut st = FilterState::new(&settings, n);
            let (mut p, mut v, u_hat) = jittered_swarm(n, 2.4, 7);
            let mut out = vec![Vec3::zeros(); n];
            let check = |p: &[Vec3], st: &mut FilterState, what: &str| {
                let found = st.closest_listed().expect("the filter used the lists");
                assert_eq!(found, st.lists.closest_pair(p), "{what}");
                assert_eq!(found, crate::sim::min_pair_distance(p).filter(|c| c.0 <= 4.0), "{what}");
                assert_eq!(st.closest_listed(), None, "taken once");
            };
            for step in 0..30 {
                f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
                check(&p, &mut st, &format!("step {step}"));
                for i in 0..n {
                    DoubleIntegrator.step(&mut p[i], &mut v[i], out[i], 0.01);
                }
            }
            let lattice: Vec<Vec3> =
                (0..n).map(|i| Vec3::new((i % 7) as f64, (i / 7 % 7) as f64, (i / 49) as f64) * 2.5).collect();
            let still = vec![Vec3::zeros(); n];
            f.apply(&lattice, &still, &u_hat, 0.01, &mut st, &mut out);
            check(&lattice, &mut st, "lattice");
        }

        #[test]
        fn fused_second_order_rows_match_the_barrier_bit_for_bit() {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            for _ in 0..2000 {
                let mut r3 =
                    |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
                let rel = Relative { dp: r3(6.0), dv: r3(4.0) };
                let mut rng2 = rand_chacha::ChaCha8Rng::seed_from_u64(rel.dp.x.to_bits());
                let (g, dist, dt) =
                    (rng2.random_range(0.1..12.0), rng2.random_range(0.5..3.0), rng2.random_range(0.0..0.1));
                let (mut want, mut got) = (Vec::new(), Vec::new());
                SecondOrderCbf { gamma: g }.rows(&rel, dist, 0.0, dt, &mut want);
                second_order_rows(g, dist, &rel, dt, &mut got);
                assert_eq!(want.len(), got.len());
                for (a, b) in want.iter().zip(&got) {
                    assert_eq!(a.bound.to_bits(), b.bound.to_bits());
                    assert_eq!(bits(&[a.coeff]), bits(&[b.coeff]));
                }
            }
        }

        /// The same inputs, bit for bit, on 1, 2 and 4 threads.
        #[test]
        fn results_are_identical_for_any_thread_count() {
            let settings = SphereSwap::new(400).safety;
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| trajectory(&settings, 400, NeighbourSearch::Grid, 6))
            };
            let one: Vec<_> = run(1).iter().map(|u| bits(u)).collect();
            for t in [2, 4] {
                let other: Vec<_> = run(t).iter().map(|u| bits(u)).collect();
                assert!(one == other, "{t} threads differ from 1");
            }
        }

        /// With a finite range the grid finds exactly the brute-force neighbours in the same
        /// order, so the inputs are bit-identical, for both share rules.
        #[test]
        fn grid_and_brute_force_give_identical_inputs() {
            for rule in [ShareRule::Brake, ShareRule::Fixed] {
                let settings = SafetySettings { share_rule: rule, ..SphereSwap::new(300).safety };
                let grid = trajectory(&settings, 300, NeighbourSearch::Grid, 5);
                let brute = trajectory(&settings, 300, NeighbourSearch::BruteForce, 5);
                assert!(grid.iter().zip(&brute).all(|(a, b)| bits(a) == bits(b)), "{rule:?}");
                // The filter really acted.
                let (_, _, u_hat) = jittered_swarm(300, 2.5, 3);
                assert!(grid[0].iter().zip(&u_hat).any(|(a, b)| (a - b).norm() > 1e-3));
            }
        }

        /// With an unlimited range the grid skips far pairs only when no skipped row could bind;
        /// the answer is the optimum of the full QP (an agent whose check fails is re-solved
        /// against everyone, and counted).
        #[test]
        fn unlimited_range_grid_is_exact() {
            let settings = SafetySettings { sensing_range_m: None, ..SphereSwap::new(1000).safety };
            let n = 1000;
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let (p, mut v, u_hat) = jittered_swarm(n, 2.5, 8);
            // Two neighbours closing fast: their braking inputs dwarf every nominal input, so
            // the a-priori radius is too small for them and their checks must fail.
            let axis = (p[1] - p[0]).normalize();
            v[0] = axis * 6.0;
            v[1] = -axis * 6.0;
            let mut outs = Vec::new();
            let mut fallbacks = 0;
            for search in [NeighbourSearch::Grid, NeighbourSearch::BruteForce] {
                let mut st = FilterState::new(&settings, n);
                st.neighbour_search = search;
                let mut out = vec![Vec3::zeros(); n];
                f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
                fallbacks += st.far_field_fallbacks;
                outs.push(out);
            }
            assert!(fallbacks >= 1, "the oversized input should force a fall-back");
            for (a, b) in outs[0].iter().zip(&outs[1]) {
                assert!((a - b).norm() <= 1e-9 * (1.0 + b.norm()), "{a} vs {b}");
            }
        }

        /// The far-field bound is sound: rows of pairs beyond a cleared radius hold for any input
        /// within the stated norm.
        #[test]
        fn far_field_bound_is_sound() {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            for rule in [ShareRule::Fixed, ShareRule::Brake] {
                // An uneven split: the pair's smaller share is what the bound may count on.
                let settings =
                    SafetySettings { sensing_range_m: None, share_rule: rule, share: 0.7, ..SafetySettings::default() };
                let f = SafetyFilter::new(settings.clone()).unwrap();
                for _ in 0..300 {
                    let (a, w, dt) = (rng.random_range(0.0..20.0), rng.random_range(0.0..10.0), 0.01);
                    let r = f.far_field_radius(a, w, dt);
                    assert!(r.is_finite());
                    let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.3).normalize();
                    let d = r * rng.random_range(1.0..3.0);
                    let mut unit = || {
                        Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                            .normalize()
                    };
                    let (di, dj) = (unit(), unit());
                    let share = rng.random_range(0.0..1.0);
                    let total = rng.random_range(0.0..w);
                    let (vi, vj) = (di * (share * total), dj * ((1.0 - share) * total));
                    let u = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.2).normalize() * a;
                    let rel = Relative { dp: dir * d, dv: vi - vj };
                    let mut rows = Vec::new();
                    second_order_rows(settings.gamma, settings.safety_distance_m, &rel, dt, &mut rows);
                    for (k, row) in rows.iter().enumerate() {
                        let mine = match rule {
                            ShareRule::Fixed => settings.share.min(1.0 - settings.share) * row.bound,
                            ShareRule::Brake => {
                                let (fi, fj) = (vi * (-2.0 * settings.gamma), vj * (-2.0 * settings.gamma));
                                let slack = row.bound - row.coeff.dot(&(fi - fj));
                                row.coeff.dot(&fi) + 0.5 * if k > 0 { slack.max(0.0) } else { slack }
                            }
                        };
                        assert!(row.coeff.dot(&u) <= mine, "{rule:?} d={d} r={r} a={a} w={w}");
                    }
                }
            }
        }

        /// Agent i's and agent j's parts of every row of their pair, as each agent's own QP
        /// builds them, add up to the pair's whole bound — for fixed shares of any ρ (the lower
        /// index takes ρ, the other 1 − ρ) and both barrier kinds; for the brake split exactly at
        /// the sample row and at least the bound at the end-of-hold row, which it may relax.
        #[test]
        fn two_agents_shares_of_a_pair_add_up_to_its_bound() {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
            let dt = 0.01;
            for case in 0..400 {
                let (cbf, accel_max) =
                    if case % 2 == 0 { (CbfKind::SecondOrder, None) } else { (CbfKind::Braking, Some(4.0)) };
                let share_rule = if case % 4 < 2 { ShareRule::Fixed } else { ShareRule::Brake };
                let settings = SafetySettings {
                    mode: FilterMode::Decentralized,
                    cbf,
                    accel_max,
                    share_rule,
                    share: rng.random_range(0.05..0.95),
                    gamma: rng.random_range(0.5..8.0),
                    ..SafetySettings::default()
                };
                let f = SafetyFilter::new(settings.clone()).unwrap();
                let mut r3 =
                    |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
                let (i, j) = (3usize, 8usize);
                let mut p = vec![Vec3::zeros(); 10];
                let mut v = vec![Vec3::zeros(); 10];
                let (dir, vi, vj) = (r3(1.0), r3(3.0), r3(3.0));
                p[j] = dir.normalize() * rng.random_range(2.5..6.0);
                v[i] = vi;
                v[j] = vj;
                let part = |me: usize, other: usize| {
                    let share = AgentShare {
                        rule: share_rule,
                        i: me,
                        share: settings.share,
                        drift: 0.0,
                        fi: v[me] * (-2.0 * settings.gamma),
                    };
                    let (mut rows, mut row_j) = (Vec::new(), Vec::new());
                    let sensed = std::iter::once((other, p[me] - p[other]));
                    let mut unmet = 0.0;
                    f.pair_rows(sensed, (&p, &v), v[me], Vec3::zeros(), dt, share, &mut rows, &mut row_j, &mut unmet);
                    assert!(row_j.iter().all(|&x| x as usize == other));
                    rows
                };
                let (mine, theirs) = (part(i, j), part(j, i));
                let mut whole = Vec::new();
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                f.barrier().rows(&rel, settings.safety_distance_m, f.braking_accel(), dt, &mut whole);
                assert_eq!((mine.len(), theirs.len()), (whole.len(), whole.len()), "case {case}");
                for (k, w) in whole.iter().enumerate() {
                    // j's row is on u_j, with the coefficient of −u_j in the pair's row.
                    assert!((mine[k].coeff - w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case}");
                    assert!((theirs[k].coeff + w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case}");
                    let sum = mine[k].bound + theirs[k].bound;
                    let tol = 1e-9 * (1.0 + w.bound.abs());
                    if share_rule == ShareRule::Brake && k > 0 {
                        assert!(sum >= w.bound - tol, "case {case} row {k}: {sum} < {}", w.bound);
                    } else {
                        assert!((sum - w.bound).abs() <= tol, "case {case} row {k}: {sum} vs {}", w.bound);
                    }
                }
            }
        }

        /// The brake split: the two agents' bounds add up to the pair's bound, and the common
        /// braking fallback is feasible, so a dense crowd closing in from every side needs no
        /// relaxation (equal shares do).
        #[test]
        fn brake_split_sums_to_the_pair_bound_and_stays_feasible() {
            let n = 343;
            let (p, v0, _) = jittered_swarm(n, 2.4, 21);
            // Everyone rushes towards the middle.
            let mid = p.iter().sum::<Vec3>() / n as f64;
            let v: Vec<Vec3> = p.iter().zip(&v0).map(|(q, w)| (mid - q).normalize() * 3.0 + w).collect();
            let u_hat: Vec<Vec3> = p.iter().map(|q| (mid - q) * 2.0).collect();
            let mut infeasible = Vec::new();
            for rule in [ShareRule::Brake, ShareRule::Fixed] {
                let settings = SafetySettings { share_rule: rule, ..SphereSwap::new(n).safety };
                let f = SafetyFilter::new(settings.clone()).unwrap();
                let mut st = FilterState::new(&settings, n);
                let mut out = vec![Vec3::zeros(); n];
                let r = f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
                infeasible.push(r.infeasible);
            }
            assert_eq!(infeasible, vec![false, true], "brake split feasible, equal shares not");
            // Bounds add up (τ = 0 rows exactly; end-of-hold rows unless relaxed).
            let (g, dt) = (8.0, 0.01);
            let (vi, vj) = (Vec3::new(1.0, -2.0, 0.5), Vec3::new(-0.5, 0.3, 2.0));
            let dp = Vec3::new(2.2, 0.4, -0.3);
            let mut rows_i = Vec::new();
            let mut rows_j = Vec::new();
            second_order_rows(g, 2.0, &Relative { dp, dv: vi - vj }, dt, &mut rows_i);
            second_order_rows(g, 2.0, &Relative { dp: -dp, dv: vj - vi }, dt, &mut rows_j);
            let (fi, fj) = (vi * (-2.0 * g), vj * (-2.0 * g));
            let split = |r: &CbfRow, a: Vec3, b: Vec3| r.coeff.dot(&a) + 0.5 * (r.bound - r.coeff.dot(&(a - b)));
            let sum = split(&rows_i[0], fi, fj) + split(&rows_j[0], fj, fi);
            assert!((sum - rows_i[0].bound).abs() <= 1e-12 * (1.0 + sum.abs()));
        }
    }
}
