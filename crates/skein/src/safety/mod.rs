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
mod centralized;
pub mod deadlock;
mod decentralized;
mod environment;
pub mod grid;
mod pairs;
pub mod project3;
mod relaxation;
pub mod robust;
mod settings;
pub mod speed;
pub mod verlet;

use crate::qp::{FilterQp, QpSolution, QpSolver};
use crate::Vec3;
pub use cbf::{Barrier, BrakingCbf, CbfKind, CbfRow, Relative, SecondOrderCbf, SecondOrderTerms};
pub use deadlock::{DeadlockAgent, DeadlockSettings};
pub(crate) use decentralized::AgentStages;
pub use decentralized::{AgentFilter, AgentScratch, NeighbourSearch, Neighbourhood, Sensed, BRUTE_FORCE_MAX_AGENTS};
pub use grid::SpatialGrid;
pub use pairs::{AgentAt, AgentRows, AgentShare, JointRows, RowContext};
pub use robust::{RobustSecondOrderCbf, StateErrors};
use serde::{Deserialize, Serialize};
pub use settings::{
    hold_rate, FilterMode, Obstacle, RobustMargin, SafetyError, SafetySettings, ShareRule, SolverChoice,
    HOLD_RATE_DT_MAX, ROBUST_NEEDS_SECOND_ORDER,
};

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

/// The filter's mutable workspace over a whole swarm: the centralized QP's solver (with its warm
/// start) and buffers, or each agent's [`AgentFilter`] and the neighbour structure, and the
/// last blockers.
pub struct FilterState {
    solver: Box<dyn QpSolver>,
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    /// Centralized: each pair row's coefficient on u_j (−coeff for rows on Δa = u_i − u_j).
    other: Vec<Vec3>,
    /// Decentralized: each agent's own filter.
    agents: Vec<AgentFilter>,
    capture: Option<Vec<FilterQp>>,
    /// Per agent: its most binding constraint in the last step, if the filter held it.
    pub blockers: Vec<Option<Blocker>>,
    /// Centralized: per agent, the largest multiplier among its rows (the blocker's).
    blocker_mult: Vec<f64>,
    /// Decentralized: how agents find whom they sense, and what that cost.
    pub neighbours: Neighbourhood,
    /// Centralized: whether the last step's joint QP was relaxed or failed.
    joint_relaxed: bool,
    /// Per agent, whether it no longer cooperates (it dropped out, model §9): the others take
    /// its pairs' rows whole, with its acceleration taken as zero. Empty when all cooperate.
    pub passive: Vec<bool>,
}

impl FilterState {
    /// A workspace for `n` agents.
    pub fn new(settings: &SafetySettings, n: usize) -> Self {
        Self {
            solver: settings.solver.general(),
            qp: FilterQp::new(vec![0.0; 3 * n]),
            sol: QpSolution::default(),
            owners: Vec::new(),
            rows: Vec::new(),
            other: Vec::new(),
            agents: Vec::new(),
            capture: None,
            blockers: vec![None; n],
            blocker_mult: vec![0.0; n],
            neighbours: Neighbourhood::default(),
            joint_relaxed: false,
            passive: Vec::new(),
        }
    }

    /// Centralized: whether the last step's joint QP was relaxed (infeasible) or failed, which
    /// concerns every agent, since it is joint.
    pub fn joint_relaxed(&self) -> bool {
        self.joint_relaxed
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
        self.agents.iter_mut().for_each(|a| a.capture = on);
    }

    /// The QPs recorded since capture started (capture stays on).
    pub fn take_captured(&mut self) -> Vec<FilterQp> {
        self.take_captured_by_agent().into_iter().map(|(_, q)| q).collect()
    }

    /// [`Self::take_captured`], each QP with the agent it is that agent's own (decentralized)
    /// or `None` (the joint QP over all 3N inputs, centralized).
    pub fn take_captured_by_agent(&mut self) -> Vec<(Option<usize>, FilterQp)> {
        let mut all: Vec<(Option<usize>, FilterQp)> =
            self.capture.as_mut().map(std::mem::take).unwrap_or_default().into_iter().map(|q| (None, q)).collect();
        for (i, a) in self.agents.iter_mut().enumerate() {
            all.extend(a.captured.drain(..).map(|q| (Some(i), q)));
        }
        all
    }
}

/// Agents per chunk at least in the parallel passes: one agent's step is about a microsecond in
/// a crowd, a rayon task some hundreds of nanoseconds of scheduling.
const MIN_AGENTS_PER_CHUNK: usize = 16;

/// Chunks per worker thread: enough for rayon to even out crowded and empty chunks.
const CHUNKS_PER_THREAD: usize = 8;

/// Agents per chunk of a parallel pass over `n` agents on this pool. Each chunk keeps its own
/// scratch from step to step, so that a steady-state step allocates nothing.
pub(crate) fn chunk_len(n: usize) -> usize {
    n.div_ceil(CHUNKS_PER_THREAD * rayon::current_num_threads()).max(MIN_AGENTS_PER_CHUNK)
}

/// At least `k` of capacity in `v`, without reallocating when it already has that much.
pub(crate) fn reserve_total<T>(v: &mut Vec<T>, k: usize) {
    if v.capacity() < k {
        v.reserve(k - v.len());
    }
}

/// How many agents at least `d` (m) apart fit within `r` (m) of one agent: balls of radius
/// d/2 in the ball of radius r + d/2, a bound on what an agent senses while the swarm keeps
/// D_s. Infinite or huge radii give `cap`.
pub(crate) fn packing_bound(r: f64, d: f64, cap: usize) -> usize {
    let k = (2.0 * r / d + 1.0).powi(3);
    if k.is_finite() && k < cap as f64 {
        k.ceil() as usize
    } else {
        cap
    }
}

/// The safety filter: settings plus the barrier they select. Immutable during a run.
pub struct SafetyFilter {
    settings: SafetySettings,
    barrier: Box<dyn Barrier>,
    /// Decentralized agents use the three-variable kernel ([`project3`]) first.
    kernel: bool,
    /// The speed limit at the first step length asked for: (dt, limit).
    speed_limit_at: std::sync::OnceLock<(f64, Option<f64>)>,
}

impl SafetyFilter {
    /// Builds a filter from validated settings.
    pub fn new(settings: SafetySettings) -> Result<Self, SafetyError> {
        settings.validate()?;
        let barrier = settings.barrier();
        let kernel = settings.solver.kernel();
        Ok(Self { settings, barrier, kernel, speed_limit_at: std::sync::OnceLock::new() })
    }

    /// The settings.
    pub fn settings(&self) -> &SafetySettings {
        &self.settings
    }

    /// The speed limit the filter enforces at step `dt` (s), in m/s
    /// ([`SafetySettings::speed_limit`]). Kept for the first `dt` asked for: the sensing-speed
    /// cap is a bisection over a barrier built for it, which no step should repeat.
    pub fn speed_limit(&self, dt: f64) -> Option<f64> {
        let &(at, limit) = self.speed_limit_at.get_or_init(|| (dt, self.settings.speed_limit(dt)));
        if at.to_bits() == dt.to_bits() {
            limit
        } else {
            self.settings.speed_limit(dt)
        }
    }

    /// The barrier value h for agents at relative state `rel` (for reports and tests).
    pub fn barrier(&self) -> &dyn Barrier {
        self.barrier.as_ref()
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
            FilterMode::Decentralized => {
                // Made at the first decentralized step: a simulator keeps its agents' filters
                // in their own states and never needs these.
                let capture = state.capture.is_some();
                state.agents.resize_with(p.len(), || {
                    let mut a = AgentFilter::default();
                    a.capture = capture;
                    a
                });
                let hood = &mut state.neighbours;
                let r = self.apply_decentralized(p, v, u_hat, dt, hood, &mut state.agents, out, None, &state.passive);
                state.blockers.iter_mut().zip(&state.agents).for_each(|(b, a)| *b = a.blocker);
                r
            }
        }
    }
}

#[cfg(test)]
mod tests;
