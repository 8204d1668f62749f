//! One agent's controller, fed by plain data (model §5 and §7): the formation protocol, the
//! deadlock rule and the agent's own share of the safety filter.
//!
//! An [`AgentController`] is the structure every agent shares (gains, safety settings, step);
//! an [`AgentState`] is what one agent carries from step to step (its filter's warm start,
//! deadlock timers, last blocker, when the filter last held it). One call,
//! [`AgentController::control`], turns what the agent knows at a sample — an [`Observation`] —
//! into a [`Command`]:
//!
//! ```text
//! e_i  = (p_i − r_ip, v_i − r_iv)
//! û_i  = r_ia − k1·e_ip − k2·e_iv − Σ_j a_ij (k3 (e_ip − e_jp) + k4 (e_iv − e_jv))   paper eq. 3
//! û_i ← deadlock rule(û_i)                 model §7, only with the filter on
//! u*_i = agent i's filter QP at û_i         model §7.3 (decentralized shares)
//! ```
//!
//! The simulator runs the same three stages over the whole swarm ([`crate::sim::System::step`]),
//! with the world's neighbour search between them; a test drives N controllers by hand through
//! a run and reproduces the simulator's trajectory bit for bit. In centralized mode the filter
//! stage is one joint QP over the swarm ([`crate::safety::SafetyFilter::apply`]) and
//! [`AgentController::record`] hands each agent its part of the result.
//!
//! ```
//! use skein::agent::{AgentController, Observation};
//! use skein::protocol::Gains;
//! use skein::safety::{FilterMode, SafetySettings, Sensed};
//! use skein::Vec3;
//!
//! let safety = SafetySettings { mode: FilterMode::Decentralized, ..SafetySettings::default() };
//! let ctrl = AgentController::new(Gains::PAPER, safety, 0.01).unwrap();
//! let mut me = ctrl.state(0);
//! // Agent 0 heads for x = 5 m; agent 1 sits 2.5 m ahead of it, in the way.
//! let mut obs = Observation::at(0.0, Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0));
//! obs.reference.p = Vec3::new(5.0, 0.0, 0.0);
//! obs.sensed.push(Sensed { index: 1, p: Vec3::new(2.5, 0.0, 0.0), v: Vec3::zeros() });
//! let cmd = ctrl.control(&mut me, &obs);
//! assert!(cmd.u.x < cmd.u_hat.x, "the filter brakes agent 0");
//! assert!(cmd.report.filter.active);
//! ```

use crate::protocol::{protocol_input, Gains, TrackingError};
use crate::reference::RefState;
use crate::safety::{
    AgentFilter, AgentScratch, Blocker, Constraint, DeadlockAgent, FilterStep, SafetyError, SafetyFilter,
    SafetySettings, Sensed,
};
use crate::Vec3;

/// A message from an in-neighbour j of the active topology: its tracking error as received and
/// the weight a_ij of the edge j → i.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Message {
    /// The sender j (0-based).
    pub from: usize,
    /// Edge weight a_ij (> 0).
    pub weight: f64,
    /// The sender's tracking error e_j = (p_j − r_jp, v_j − r_jv) (m, m/s).
    pub error: TrackingError,
}

/// What one agent knows at a sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// Time t (s).
    pub t: f64,
    /// Its own measured position (m).
    pub p: Vec3,
    /// Its own measured velocity (m/s).
    pub v: Vec3,
    /// Its reference at t: r_ip (m), r_iv (m/s), r_ia (m/s²).
    pub reference: RefState,
    /// Messages of its in-neighbours in the active topology, in the topology's order.
    pub neighbours: Vec<Message>,
    /// The agents it senses (within the sensing range R_sense, or all with an unlimited range),
    /// in increasing index.
    pub sensed: Vec<Sensed>,
}

impl Observation {
    /// An agent at `p` (m) with velocity `v` (m/s) at `t` (s), a zero reference, no messages and
    /// nothing sensed: fill in the rest.
    pub fn at(t: f64, p: Vec3, v: Vec3) -> Self {
        Self { t, p, v, ..Self::default() }
    }

    /// The agent's tracking error e_i against its reference (m, m/s).
    pub fn error(&self) -> TrackingError {
        TrackingError { ep: self.p - self.reference.p, ev: self.v - self.reference.v }
    }
}

/// What the controller decided, and why.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// The input to apply, u*_i (m/s²).
    pub u: Vec3,
    /// The nominal input the filter started from, û_i: the protocol's, plus any deadlock push
    /// (m/s²).
    pub u_hat: Vec3,
    /// The protocol's input alone, paper eq. 3 (m/s²).
    pub protocol: Vec3,
    /// What the filter and the deadlock rule did.
    pub report: AgentReport,
}

/// What one agent's filter and deadlock rule did at a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentReport {
    /// Solves, solve times, whether u* ≠ û, infeasibility (the QP was relaxed) and the slack it
    /// took, solver failure.
    pub filter: FilterStep,
    /// The most binding constraint (largest multiplier), if the filter held the agent.
    pub blocker: Option<Blocker>,
    /// Whether the deadlock rule is pushing the agent sideways.
    pub deadlock_active: bool,
}

/// What one agent carries from step to step.
#[derive(Default)]
pub struct AgentState {
    id: usize,
    filter: AgentFilter,
    deadlock: DeadlockAgent,
    /// ‖u*_i − û_i‖ of the last step (m/s²).
    modification: f64,
    /// The last time the filter changed the input (s); −∞ if it never did.
    last_held_s: f64,
}

impl AgentState {
    /// The agent's index (0-based).
    pub fn id(&self) -> usize {
        self.id
    }
    /// The most binding constraint of its last filter step, if the filter held it.
    pub fn blocker(&self) -> Option<Blocker> {
        self.filter.blocker()
    }
    /// Its deadlock timers.
    pub fn deadlock(&self) -> &DeadlockAgent {
        &self.deadlock
    }
    /// ‖u* − û‖ of its last step (m/s²).
    pub fn modification(&self) -> f64 {
        self.modification
    }
    /// The last time the filter changed its input (s); −∞ if it never did.
    pub fn last_held_s(&self) -> f64 {
        self.last_held_s
    }
    /// What its filter did at the last step.
    pub fn filter_report(&self) -> FilterStep {
        self.filter.report
    }
    /// Starts or stops recording the QPs its filter solves (for benchmarks and solver tests).
    pub fn set_capture(&mut self, on: bool) {
        self.filter.capture = on;
    }
    /// The QPs recorded since capture started.
    pub fn take_captured(&mut self) -> Vec<crate::qp::FilterQp> {
        std::mem::take(&mut self.filter.captured)
    }
    pub(crate) fn set_blocker(&mut self, b: Option<Blocker>) {
        self.filter.blocker = b;
    }
}

impl AsMut<AgentFilter> for AgentState {
    fn as_mut(&mut self) -> &mut AgentFilter {
        &mut self.filter
    }
}

/// The filter holds an agent when it changes its input by more than this fraction of
/// 1 + ‖û_i‖ (m/s²): above rounding, below anything physical.
pub const HELD_REL: f64 = 1e-9;

/// The structure every agent's controller shares: gains k1..k4, the safety filter and the
/// step dt its input is held for. Immutable; agents differ only in their [`AgentState`].
pub struct AgentController {
    gains: Gains,
    filter: SafetyFilter,
    dt: f64,
    speed_limit: Option<f64>,
}

impl AgentController {
    /// A controller with gains `gains`, safety settings `safety` (validated) and step `dt` (s).
    pub fn new(gains: Gains, safety: SafetySettings, dt: f64) -> Result<Self, SafetyError> {
        let filter = SafetyFilter::new(safety)?;
        let speed_limit = filter.speed_limit(dt);
        Ok(Self { gains, filter, dt, speed_limit })
    }

    /// A fresh state for agent `id` (0-based).
    pub fn state(&self, id: usize) -> AgentState {
        AgentState { id, last_held_s: f64::NEG_INFINITY, ..AgentState::default() }
    }

    /// The gains.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }
    /// The safety filter.
    pub fn safety_filter(&self) -> &SafetyFilter {
        &self.filter
    }
    /// The step its inputs are held for (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// One step of agent `st`: protocol, deadlock rule, filter ([`Self::control_with`] with
    /// buffers of its own).
    pub fn control(&self, st: &mut AgentState, obs: &Observation) -> Command {
        self.control_with(st, obs, &mut AgentScratch::default())
    }

    /// One step of agent `st`, with QP buffers `scratch` that may be reused from agent to agent.
    /// A protocol input that is not finite is passed on untouched (a diverging run is the
    /// simulator's to report, not the filter's to hide). A sensed list out of index order is
    /// sorted first.
    pub fn control_with(&self, st: &mut AgentState, obs: &Observation, scratch: &mut AgentScratch) -> Command {
        let protocol = self.protocol(obs);
        if !protocol.norm_squared().is_finite() {
            return Command { u: protocol, u_hat: protocol, protocol, report: AgentReport::default() };
        }
        let u_hat = self.nominal(st, obs, protocol);
        let sorted;
        let sensed = if obs.sensed.is_sorted_by_key(|s| s.index) {
            &obs.sensed
        } else {
            let mut s = obs.sensed.clone();
            s.sort_by_key(|s| s.index);
            sorted = s;
            &sorted
        };
        let u = self.filter_input(st, obs, sensed, u_hat, scratch);
        Command { u, u_hat, protocol, report: self.report(st) }
    }

    /// The formation protocol, paper eq. 3 (m/s²): the reference acceleration, the agent's own
    /// error feedback and the consensus terms over its in-neighbours' messages.
    pub fn protocol(&self, obs: &Observation) -> Vec3 {
        let neighbours = obs.neighbours.iter().map(|m| (m.weight, m.error));
        protocol_input(&self.gains, obs.error(), obs.reference.a, neighbours)
    }

    /// û_i: the protocol input `protocol` (m/s²) with the deadlock rule's push, when the filter
    /// and the rule are on (model §7). The rule's proximity test reads the agent's last blocker
    /// from `obs`: another agent only if sensed, an obstacle, the floor or the ceiling from the
    /// agent's own position.
    pub fn nominal(&self, st: &mut AgentState, obs: &Observation, protocol: Vec3) -> Vec3 {
        self.nominal_sensing(st, obs, &obs.sensed, protocol)
    }

    /// [`Self::nominal`] with the sensed states given apart from `obs` (`obs.sensed` unread).
    pub(crate) fn nominal_sensing(
        &self,
        st: &mut AgentState,
        obs: &Observation,
        sensed: &[Sensed],
        protocol: Vec3,
    ) -> Vec3 {
        let s = self.filter.settings();
        let mut u_hat = protocol;
        if !s.enabled {
            return u_hat;
        }
        let blocker = st.filter.blocker();
        let mut near = false;
        if s.deadlock.enabled {
            let reach = s.deadlock.proximity * s.safety_distance_m;
            near = blocker.is_some_and(|b| {
                let other = match b.what {
                    Constraint::Agent { index } => match sensed.iter().find(|x| x.index == index) {
                        Some(x) => Some(x.p),
                        None => return false,
                    },
                    _ => None,
                };
                s.gap_from(obs.p, other, b.what) < reach
            });
        }
        let e = obs.error();
        st.deadlock.resolve(&s.deadlock, e.ep, e.ev, st.modification, blocker, near, self.dt, &mut u_hat);
        u_hat
    }

    /// u*_i: agent i's decentralized filter at û_i = `u_hat` (m/s²) against `sensed` (increasing
    /// index), with the agent recorded as held or not ([`Self::record`]); û_i itself when the
    /// filter is off. In centralized mode the filter is the joint stage instead, and this solves
    /// the agent's QP as if it were alone with its sensed neighbours.
    pub fn filter_input(
        &self,
        st: &mut AgentState,
        obs: &Observation,
        sensed: &[Sensed],
        u_hat: Vec3,
        scratch: &mut AgentScratch,
    ) -> Vec3 {
        if !self.filter.settings().enabled {
            return u_hat;
        }
        let u = self.filter.solve_agent(
            st.id,
            obs.p,
            obs.v,
            u_hat,
            sensed,
            self.dt,
            &mut st.filter,
            scratch,
            self.speed_limit,
            &[],
        );
        self.record(st, obs.t, u, u_hat);
        u
    }

    /// Records that agent `st` applies `u` (m/s²) instead of `u_hat` at `t` (s): how much the
    /// filter changed it, and when it last held it (read by the deadlock rule and the end-of-run
    /// report).
    pub fn record(&self, st: &mut AgentState, t: f64, u: Vec3, u_hat: Vec3) {
        st.modification = (u - u_hat).norm();
        if st.modification > HELD_REL * (1.0 + u_hat.norm()) {
            st.last_held_s = t;
        }
    }

    /// What agent `st`'s filter and deadlock rule did at its last step.
    pub fn report(&self, st: &AgentState) -> AgentReport {
        AgentReport { filter: st.filter.report, blocker: st.filter.blocker(), deadlock_active: st.deadlock.is_active() }
    }
}
