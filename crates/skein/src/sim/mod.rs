//! The fixed-step simulator (model §2–§7 together): a thin world around N agent controllers.
//!
//! A [`System`] is immutable structure (agents, topologies, switching signal, formation plan,
//! the agents' controller, the plant, step); a [`SimState`] holds what evolves. A run is a loop
//! over [`System::step`], whose stages at step k, t = k·dt, are:
//!
//! ```text
//! σ   ← schedule.mode_at_step(k)                 // switches sit on step boundaries
//! 1. observe    r_i ← plan.reference(i, t); e_i ← (p̂_i − r_ip, v̂_i − r_iv)     model §4
//!               (p̂, v̂ the measured states: the truth, or with noise, model §9); every
//!               agent sends e_i on its links, which deliver, delay or lose it (model §9)
//! 2. control    û_i ← protocol(e_i, messages e_j of G_σ's in-neighbours)       paper eq. 3
//!               û_i ← deadlock rule(û_i)             model §7, only with the filter on
//!               u*_i ← filter: agent i's QP against what it senses (decentralized, after
//!                      the world's neighbour search), or one joint QP (centralized)
//!               dropped-out agents: u*_i ← their autopilot's input (model §9)
//!    actuate    a_i ← actuator(u*_i) (lag, saturation); w_i ← wind          model §9
//! 3. measure    closest approach, violations, clearances over the hold [t, t + dt] that the
//!               applied a_i + w_i now fix (exact minima for a double integrator; the sample
//!               alone for other plants and at the last sample); tracking windows at t (true
//!               states; model §7.8)
//! 4. record     observer.frame(t, p, v, u*, û, r, and what the world perturbed)
//! 5. integrate  plant step of every agent under a_i + w_i (u*_i in an ideal world) for dt
//!               model §2 (not at the last sample)
//! ```
//!
//! Stage 2 runs the [`AgentController`] stages over the swarm: [`AgentController::protocol`],
//! [`AgentController::nominal`], then the same per-agent filter solve that
//! [`AgentController::control`] makes.

pub mod hold;
pub mod metrics;
pub mod world;

use crate::agent::{AgentController, AgentState, Observation, HELD_REL};
use crate::graph::Topology;
use crate::plant::{DoubleIntegrator, Plant};
use crate::protocol::{protocol_input, Gains, TrackingError};
use crate::reference::{FormationPlan, RefState};
use crate::safety::{
    AgentStages, Blocker, Constraint, FilterMode, FilterState, FilterStep, SafetyError, SafetySettings, Sensed,
    SpatialGrid,
};
use crate::switching::{Schedule, SwitchingError, SwitchingSignal};
use crate::{Vec3, PAR_MIN_AGENTS};
use metrics::Metrics;
pub use metrics::{EnvironmentReport, Episode, Measured, SampleMetrics, TrackingWindow, ViolationCause};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
pub use world::{
    Actuator, AfterDropout, Disturbances, Dropout, LinkFailure, Links, Loss, MeasurementNoise, MessageReport,
    PerturbationReport, Perturbations, Wind,
};
use world::{World, WorldState};

/// Largest number of steps a run may take (guards against durations that cannot finish).
pub const MAX_STEPS: u64 = 100_000_000;

/// Step, horizon, recording and measurement settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Control step dt (s) (default: 0.01).
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Duration (s); a multiple of dt.
    pub duration_s: f64,
    /// Record every this many steps (default: 1).
    #[serde(default = "default_record_every")]
    pub record_every: usize,
    /// Steady-state windows [start, end) (s) over which the largest tracking error is reported.
    #[serde(default)]
    pub windows: Vec<[f64; 2]>,
    /// Seed for anything random in the run (default: 0).
    #[serde(default)]
    pub seed: u64,
}

fn default_dt() -> f64 {
    0.01
}
fn default_record_every() -> usize {
    1
}

/// Errors in assembling a system (caller mistakes), each at the scenario key it concerns.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A value out of range at `key` (e.g. `simulation.dt_s`, `phases[2].start_s`, `gains.k3`).
    #[error("{key} = {value}: {why}")]
    Bad {
        /// The scenario key path.
        key: String,
        /// The value found.
        value: f64,
        /// What is wrong with it.
        why: String,
    },
    /// Parts whose sizes do not agree: `key` is `agents`, `phases` or `topologies[k]`.
    #[error("{key}: {why}")]
    Mismatch {
        /// The scenario key path.
        key: String,
        /// What does not agree.
        why: String,
    },
    /// Switching signal error.
    #[error("switching: {0}")]
    Switching(#[from] SwitchingError),
    /// Safety settings error.
    #[error("{0}")]
    Safety(#[from] SafetyError),
}

impl SimError {
    /// The scenario key path the error concerns.
    pub fn key(&self) -> String {
        match self {
            SimError::Bad { key, .. } | SimError::Mismatch { key, .. } => key.clone(),
            SimError::Switching(_) => "switching".into(),
            SimError::Safety(e) => e.key(),
        }
    }

    pub(crate) fn bad(key: impl Into<String>, value: f64, why: impl Into<String>) -> Self {
        SimError::Bad { key: key.into(), value, why: why.into() }
    }

    fn mismatch(key: impl Into<String>, why: impl Into<String>) -> Self {
        SimError::Mismatch { key: key.into(), why: why.into() }
    }
}

/// Everything about a run that does not change while it runs; `P` is the vehicle model.
pub struct System<P: Plant = DoubleIntegrator> {
    /// Scenario name, for reports.
    pub name: String,
    initial_p: Vec<Vec3>,
    initial_v: Vec<Vec3>,
    topologies: Vec<Topology>,
    signal: SwitchingSignal,
    schedule: Schedule,
    plan: FormationPlan,
    controller: AgentController,
    sim: SimSettings,
    steps: u64,
    plant: P,
    world: World,
    /// The recorded columns beyond the standard ones: the plant's, then the world's.
    columns: Vec<&'static str>,
}

/// The parts a [`System`] is built from.
pub struct SystemParts {
    /// Scenario name.
    pub name: String,
    /// Initial positions (m).
    pub initial_p: Vec<Vec3>,
    /// Initial velocities (m/s).
    pub initial_v: Vec<Vec3>,
    /// Topology set G_h.
    pub topologies: Vec<Topology>,
    /// Switching signal σ over the topology set.
    pub switching: SwitchingSignal,
    /// Formation plan (references).
    pub plan: FormationPlan,
    /// Gains k1..k4.
    pub gains: Gains,
    /// Safety filter settings.
    pub safety: SafetySettings,
    /// Step and horizon.
    pub sim: SimSettings,
    /// What the world perturbs (model §9); the default is the ideal world.
    pub perturbations: Perturbations,
}

impl System {
    /// Validates and assembles a system with double-integrator agents.
    pub fn new(parts: SystemParts) -> Result<Self, SimError> {
        System::with_plant(parts, DoubleIntegrator)
    }
}

impl<P: Plant> System<P> {
    /// Validates and assembles a system whose agents are `plant`s.
    pub fn with_plant(parts: SystemParts, plant: P) -> Result<Self, SimError> {
        let n = parts.initial_p.len();
        let sim = parts.sim;
        if !(sim.dt_s.is_finite() && sim.dt_s > 0.0) {
            return Err(SimError::bad("simulation.dt_s", sim.dt_s, "must be finite and > 0"));
        }
        if !(sim.duration_s.is_finite() && sim.duration_s > 0.0) {
            return Err(SimError::bad("simulation.duration_s", sim.duration_s, "must be finite and > 0"));
        }
        let steps_f = (sim.duration_s / sim.dt_s).round();
        if steps_f > MAX_STEPS as f64 {
            let why = format!("needs {steps_f:.0} steps of dt = {} s; at most {MAX_STEPS} are allowed", sim.dt_s);
            return Err(SimError::bad("simulation.duration_s", sim.duration_s, why));
        }
        if !crate::on_step_boundary(sim.duration_s, sim.dt_s) {
            let why = format!("is not a multiple of dt = {} s", sim.dt_s);
            return Err(SimError::bad("simulation.duration_s", sim.duration_s, why));
        }
        if sim.record_every == 0 {
            return Err(SimError::bad("simulation.record_every", 0.0, "must be ≥ 1"));
        }
        for (k, w) in sim.windows.iter().enumerate() {
            if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) {
                let why = format!("window [{}, {}) must have start < end", w[0], w[1]);
                return Err(SimError::bad(format!("simulation.windows[{k}]"), w[0], why));
            }
        }
        if n == 0 {
            return Err(SimError::mismatch("agents", "a scenario needs at least one agent"));
        }
        if parts.initial_v.len() != n || parts.plan.agents() != n {
            let why = format!(
                "{n} initial positions, {} initial velocities and a plan for {} agents",
                parts.initial_v.len(),
                parts.plan.agents()
            );
            return Err(SimError::mismatch("agents", why));
        }
        if parts.topologies.is_empty() {
            return Err(SimError::mismatch("topologies", "at least one topology is needed"));
        }
        for (k, g) in parts.topologies.iter().enumerate() {
            if g.agents() != n {
                let why = format!("topology {} has {} agents, the scenario {n}", g.name(), g.agents());
                return Err(SimError::mismatch(format!("topologies[{k}]"), why));
            }
        }
        for (k, ph) in parts.plan.phases().iter().enumerate() {
            if !crate::on_step_boundary(ph.start_s, sim.dt_s) {
                let why = format!("does not start on a step boundary (dt = {} s)", sim.dt_s);
                return Err(SimError::bad(format!("phases[{k}].start_s"), ph.start_s, why));
            }
        }
        let schedule = parts.switching.schedule(parts.topologies.len(), sim.duration_s, sim.dt_s)?;
        for (name, k) in ["k1", "k2", "k3", "k4"].into_iter().zip(parts.gains.as_array()) {
            if !(k.is_finite() && k >= 0.0) {
                return Err(SimError::bad(format!("gains.{name}"), k, "gains must be finite and ≥ 0"));
            }
        }
        parts.perturbations.check(n)?;
        let world = World::new(parts.perturbations, &parts.topologies, n, sim.dt_s);
        let mut columns = plant.columns().to_vec();
        columns.extend(world.columns());
        Ok(Self {
            world,
            columns,
            name: parts.name,
            initial_p: parts.initial_p,
            initial_v: parts.initial_v,
            topologies: parts.topologies,
            signal: parts.switching,
            schedule,
            plan: parts.plan,
            controller: AgentController::new(parts.gains, parts.safety, sim.dt_s)?,
            sim,
            steps: steps_f as u64,
            plant,
        })
    }

    /// Number of agents N.
    pub fn agents(&self) -> usize {
        self.initial_p.len()
    }
    /// Number of steps.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// The topology set.
    pub fn topologies(&self) -> &[Topology] {
        &self.topologies
    }
    /// The realised switching signal.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }
    /// The switching signal as described.
    pub fn switching_signal(&self) -> &SwitchingSignal {
        &self.signal
    }
    /// The formation plan.
    pub fn plan(&self) -> &FormationPlan {
        &self.plan
    }
    /// The gains.
    pub fn gains(&self) -> &Gains {
        self.controller.gains()
    }
    /// Safety settings.
    pub fn safety(&self) -> &SafetySettings {
        self.controller.safety_filter().settings()
    }
    /// The controller every agent runs.
    pub fn controller(&self) -> &AgentController {
        &self.controller
    }
    /// The vehicle model.
    pub fn plant(&self) -> &P {
        &self.plant
    }
    /// Simulation settings.
    pub fn sim(&self) -> &SimSettings {
        &self.sim
    }
    /// Initial positions (m).
    pub fn initial_positions(&self) -> &[Vec3] {
        &self.initial_p
    }
    /// What the world perturbs.
    pub fn perturbations(&self) -> &Perturbations {
        &self.world.cfg
    }
    /// Names of the recorded columns after each agent's standard ones ([`Frame::extra`]): the
    /// plant's ([`Plant::columns`]), then the world's (measured state, delivered acceleration,
    /// wind — each only when it is perturbed).
    pub fn columns(&self) -> &[&'static str] {
        &self.columns
    }

    /// A fresh state at t = 0.
    pub fn initial_state(&self) -> SimState<P> {
        let n = self.agents();
        let safety = self.safety();
        let plant: Vec<P::State> =
            self.initial_p.iter().zip(&self.initial_v).map(|(&p, &v)| self.plant.initial(p, v)).collect();
        let p = plant.iter().map(|s| self.plant.position(s)).collect();
        let v = plant.iter().map(|s| self.plant.velocity(s)).collect();
        let cbf = safety.enabled;
        let solver = if cbf { safety.solver.general().name().to_string() } else { "none".into() };
        SimState {
            step: 0,
            plant,
            p,
            v,
            agents: (0..n).map(|i| self.controller.state(i)).collect(),
            filter: FilterState::new(safety, n),
            world: self.world.state(self.sim.seed, n),
            work: Work {
                refs: vec![RefState::default(); n],
                errors: vec![TrackingError::default(); n],
                ep: vec![Vec3::zeros(); n],
                ev: vec![Vec3::zeros(); n],
                u_hat: vec![Vec3::zeros(); n],
                protocol: vec![Vec3::zeros(); n],
                received: Vec::new(),
                u: vec![Vec3::zeros(); n],
                held: Vec::new(),
                metrics: Metrics::new(
                    &self.sim.windows,
                    safety,
                    cbf,
                    (n, self.sim.dt_s),
                    self.world.cfg.affect_safety(),
                    if self.plant.hold_is_quadratic() { Measured::Continuous } else { Measured::Samples },
                ),
                qp: QpStats { solver, ..QpStats::default() },
                divergence: None,
                wall_s: 0.0,
                extra: Vec::new(),
                done: None,
            },
        }
    }

    /// Runs the whole horizon, with the safety filter on or off as `safety.enabled` says,
    /// reporting frames to `observer`.
    pub fn run(&self, observer: &mut dyn Observer) -> RunSummary {
        let mut state = self.initial_state();
        self.run_from(&mut state, observer)
    }

    /// Runs from `state` to the end of the horizon, or until the state or an input is no longer
    /// finite: then the run stops at that step and the summary says `diverged`, with every
    /// metric measured up to then. A loop over [`Self::step`].
    pub fn run_from(&self, st: &mut SimState<P>, observer: &mut dyn Observer) -> RunSummary {
        let wall = Instant::now();
        while self.step(st, observer) == StepOutcome::Continue {
            if st.step.is_multiple_of(256) {
                observer.progress(st.step - 1, self.steps);
            }
        }
        observer.progress(st.step, self.steps);
        st.work.wall_s += wall.elapsed().as_secs_f64();
        self.summary(st)
    }

    /// One step k at t = k·dt, as named stages over plain data (see the module docs):
    /// observe, control, measure, record and integrate. Returns whether the run goes on.
    ///
    /// ```
    /// use skein::scenario::Scenario;
    /// use skein::sim::{NoObserver, StepOutcome};
    ///
    /// let system = Scenario::builtin("paper")?.with_duration(2.0).build()?;
    /// let mut state = system.initial_state();
    /// while system.step(&mut state, &mut NoObserver) == StepOutcome::Continue {}
    /// assert_eq!(state.step, system.steps()); // the last sample is measured, not advanced
    /// assert_eq!(system.summary(&state), system.run(&mut NoObserver));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn step(&self, st: &mut SimState<P>, observer: &mut dyn Observer) -> StepOutcome {
        // A finished run stays finished: its last sample is measured once.
        if let Some(done) = st.work.done {
            return done;
        }
        let outcome = self.step_once(st, observer);
        if outcome != StepOutcome::Continue {
            st.work.done = Some(outcome);
        }
        outcome
    }

    fn step_once(&self, st: &mut SimState<P>, observer: &mut dyn Observer) -> StepOutcome {
        let k = st.step;
        let t = k as f64 * self.sim.dt_s;
        // The state a step left behind must be finite before anything is measured on it.
        if let Some(d) = Divergence::find(k, t, &[(Quantity::Position, &st.p), (Quantity::Velocity, &st.v)]) {
            st.work.divergence = Some(d);
            return StepOutcome::Diverged;
        }
        let mode = self.schedule.mode_at_step(k);
        if self.world.has_dropouts() {
            // The filters know who has dropped out (a real swarm detects the silence).
            let n = self.agents();
            st.filter.passive.resize(n, false);
            (0..n).for_each(|i| st.filter.passive[i] = self.world.dropped(i, k));
        }
        self.observe(st, t);
        let (report, bad) = self.control(st, t, mode);
        if self.world.has_dropouts() {
            self.world.override_dropped(&mut st.world, k, &st.v, &mut st.work.u, &mut st.work.u_hat);
        }
        self.world.actuate(&mut st.world, &st.work.u);
        // No hold follows the last sample, nor a step whose input is not finite.
        self.measure(st, t, report, k < self.steps && bad.is_none());
        let recorded = k.is_multiple_of(self.sim.record_every as u64) || k == self.steps || bad.is_some();
        if recorded && !self.columns.is_empty() {
            st.work.extra.clear();
            for (i, s) in st.plant.iter().enumerate() {
                self.plant.values(s, &mut st.work.extra);
                self.world.values(&st.world, i, &mut st.work.extra);
            }
        }
        let w = &st.work;
        if recorded {
            observer.frame(&Frame {
                step: k,
                t,
                mode,
                p: &st.p,
                v: &st.v,
                u: &w.u,
                u_hat: &w.u_hat,
                r: &w.refs,
                metrics: &w.metrics.sample,
                extra: &w.extra,
                columns: &self.columns,
            });
        }
        observer.metrics(k, t, &w.metrics.sample);
        if bad.is_some() {
            st.work.divergence = bad;
            return StepOutcome::Diverged;
        }
        if k == self.steps {
            return StepOutcome::Finished;
        }
        self.integrate(st);
        StepOutcome::Continue
    }

    /// Stage 1, observe: every agent's reference and tracking error at t (the world's truth;
    /// messages carry these errors as they are).
    fn observe(&self, st: &mut SimState<P>, t: f64) {
        let w = &mut st.work;
        // The centres once per step, then each agent's offset and blend.
        let at = self.plan.at(t);
        if self.agents() >= PAR_MIN_AGENTS {
            w.refs.par_iter_mut().enumerate().for_each(|(i, r)| *r = self.plan.reference_from(&at, i));
        } else {
            w.refs.iter_mut().enumerate().for_each(|(i, r)| *r = self.plan.reference_from(&at, i));
        }
        self.world.measure(&mut st.world, &st.p, &st.v);
        let (sp, sv) = st.world.seen(&st.p, &st.v);
        for i in 0..st.p.len() {
            w.ep[i] = st.p[i] - w.refs[i].p;
            w.ev[i] = st.v[i] - w.refs[i].v;
            // What the agent's controller uses (and sends): its measured error.
            w.errors[i] = TrackingError { ep: sp[i] - w.refs[i].p, ev: sv[i] - w.refs[i].v };
        }
        self.world.communicate(&mut st.world, st.step, &w.errors);
    }

    /// Agent i's observation for the deadlock rule: time, own state and reference, and — the one
    /// sensed state the rule reads — its last `blocker`, if that is an agent it senses (the rule
    /// reads no messages).
    fn deadlock_observation(
        &self,
        (p, v): (&[Vec3], &[Vec3]),
        w: &Work,
        t: f64,
        i: usize,
        blocker: Option<Blocker>,
        obs: &mut Observation,
    ) {
        obs.t = t;
        obs.p = p[i];
        obs.v = v[i];
        obs.reference = w.refs[i];
        obs.sensed.clear();
        if let Some(Blocker { what: Constraint::Agent { index: j }, .. }) = blocker {
            let range = self.safety().sensing_range_m.unwrap_or(f64::INFINITY);
            if (p[i] - p[j]).norm() <= range {
                obs.sensed.push(Sensed { index: j, p: p[j], v: v[j] });
            }
        }
    }

    /// Stage 2, control: the agents' controller stages over the swarm — each agent's protocol
    /// input from its in-neighbours' messages ([`AgentController::protocol`]'s
    /// [`protocol_input`], on the errors as received), then (filter on) its deadlock rule
    /// ([`AgentController::nominal`]) and the filter: per agent against what it senses
    /// (decentralized, the solve [`AgentController::control`] makes), or one joint QP
    /// (centralized). Returns what the filter did and the first input that is not finite.
    fn control(&self, st: &mut SimState<P>, t: f64, mode: usize) -> (FilterStep, Option<Divergence>) {
        let n = self.agents();
        let (k, dt) = (st.step, self.sim.dt_s);
        let g = &self.topologies[mode];
        let safety = self.safety();
        let ctrl = &self.controller;
        // Protocol inputs first: a diverging one stops the run before any filter sees it.
        let w = &mut st.work;
        if self.world.links_cfg.is_some() {
            // Each neighbour's last message received on its link, if there is one.
            let ws = &mut st.world;
            let received = &mut w.received;
            for i in 0..n {
                received.clear();
                for &(j, a) in g.in_neighbours(i) {
                    if let Some(e) = self.world.message(ws, i, j, k) {
                        received.push((a, e));
                    }
                }
                w.u_hat[i] = protocol_input(ctrl.gains(), w.errors[i], w.refs[i].a, received.iter().copied());
            }
        } else {
            for i in 0..n {
                let messages = g.in_neighbours(i).iter().map(|&(j, a)| (a, w.errors[j]));
                w.u_hat[i] = protocol_input(ctrl.gains(), w.errors[i], w.refs[i].a, messages);
            }
        }
        let bad = Divergence::find(k, t, &[(Quantity::ProtocolInput, &w.u_hat)]);
        if bad.is_some() || !safety.enabled {
            w.u.copy_from_slice(&w.u_hat);
            return (FilterStep::default(), bad);
        }
        // With a finite sensing range the decentralized stage runs each agent's deadlock rule
        // and record in its parallel pass, against what the agent senses; otherwise they run
        // here, agent by agent.
        let fused = safety.mode == FilterMode::Decentralized && safety.sensing_range_m.is_some();
        // The filter sees what the agents measure.
        let (sp, sv) = st.world.seen(&st.p, &st.v);
        if safety.deadlock.enabled && !fused {
            let mut obs = Observation::default();
            for i in 0..n {
                let blocker = st.agents[i].blocker();
                self.deadlock_observation((sp, sv), &st.work, t, i, blocker, &mut obs);
                st.work.u_hat[i] = ctrl.nominal(&mut st.agents[i], &obs, st.work.u_hat[i]);
            }
        }
        let (w, filter) = (&mut st.work, ctrl.safety_filter());
        let report = match safety.mode {
            FilterMode::Decentralized if fused => {
                let (p, v, refs) = (sp, sv, &w.refs[..]);
                let deadlock = safety.deadlock.enabled;
                let nominal = |i: usize, a: &mut AgentState, sensed: &[Sensed], protocol: Vec3| {
                    if !deadlock {
                        return protocol;
                    }
                    let obs = Observation {
                        t,
                        p: p[i],
                        v: v[i],
                        reference: refs[i],
                        neighbours: Vec::new(),
                        sensed: Vec::new(),
                    };
                    ctrl.nominal_sensing(a, &obs, sensed, protocol)
                };
                let applied = |a: &mut AgentState, u: Vec3, u_hat: Vec3| ctrl.record(a, t, u, u_hat);
                let stages = AgentStages { nominal: &nominal, applied: &applied };
                w.protocol.copy_from_slice(&w.u_hat);
                let hood = &mut st.filter.neighbours;
                let stage = Some((&stages, &mut w.u_hat[..]));
                let passive = &st.filter.passive;
                filter.apply_decentralized(p, v, &w.protocol, dt, hood, &mut st.agents, &mut w.u, stage, passive)
            }
            FilterMode::Decentralized => {
                let hood = &mut st.filter.neighbours;
                let passive = &st.filter.passive;
                filter.apply_decentralized(sp, sv, &w.u_hat, dt, hood, &mut st.agents, &mut w.u, None, passive)
            }
            FilterMode::Centralized => {
                let r = filter.apply(sp, sv, &w.u_hat, dt, &mut st.filter, &mut w.u);
                st.agents.iter_mut().zip(&st.filter.blockers).for_each(|(a, b)| a.set_blocker(*b));
                r
            }
        };
        if !fused {
            for (i, a) in st.agents.iter_mut().enumerate() {
                ctrl.record(a, t, w.u[i], w.u_hat[i]);
            }
        }
        w.qp.add(&report);
        if report.infeasible || report.failed {
            match safety.mode {
                FilterMode::Centralized if st.filter.joint_relaxed() => (0..n).for_each(|i| w.metrics.relaxed(i, t)),
                FilterMode::Centralized => {}
                FilterMode::Decentralized => {
                    for (i, a) in st.agents.iter().enumerate() {
                        let r = a.filter_report();
                        if r.infeasible || r.failed {
                            w.metrics.relaxed(i, t);
                        }
                    }
                }
            }
        }
        (report, Divergence::find(k, t, &[(Quantity::FilteredInput, &w.u)]))
    }

    /// Stage 3, measure: closest approach, violations and clearances over the step (its hold
    /// when `hold`, under what the plants integrate: the actuators' output plus the wind),
    /// tracking windows at t, from the true states and the world's neighbour structure.
    fn measure(&self, st: &mut SimState<P>, t: f64, report: FilterStep, hold: bool) {
        let safety = self.safety();
        let w = &mut st.work;
        let held = if !hold {
            None
        } else if self.world.perturbs_plant() {
            // Exactly what `integrate` hands each plant.
            w.held.clear();
            w.held.extend((0..st.p.len()).map(|i| st.world.applied(i)));
            Some(&w.held[..])
        } else {
            Some(&w.u[..])
        };
        // The decentralized stage found the closest listed pair while reading the lists — of
        // the measured positions, which are not the truth when measurements are noisy.
        let truth = st.world.p.is_empty();
        let closest = if safety.enabled && truth { st.filter.neighbours.closest_listed() } else { None };
        let range = if truth { safety.sensing_range_m } else { None };
        let lists = st.filter.neighbours.lists_mut();
        w.metrics.measure(t, &st.p, &st.v, held, &w.ep, closest, lists, range, report);
    }

    /// Stage 5, integrate: every plant under its input for dt.
    fn integrate(&self, st: &mut SimState<P>) {
        let dt = self.sim.dt_s;
        let perturbed = self.world.perturbs_plant();
        for (i, (s, &u)) in st.plant.iter_mut().zip(&st.work.u).enumerate() {
            let a = if perturbed { st.world.applied(i) } else { u };
            self.plant.step(s, a, dt);
            st.p[i] = self.plant.position(s);
            st.v[i] = self.plant.velocity(s);
        }
        st.step += 1;
    }

    /// The summary of the run so far (the whole run, after [`Self::run_from`]).
    pub fn summary(&self, st: &SimState<P>) -> RunSummary {
        let n = self.agents();
        let dt = self.sim.dt_s;
        let safety = self.safety();
        let cbf = safety.enabled;
        let ds = safety.safety_distance_m;
        let w = &st.work;
        let m = &w.metrics;
        let horizon = crate::tidy(self.steps as f64 * dt);
        let final_error = m.sample.max_error_m;
        let divergence = w.divergence.clone();
        let end = if divergence.is_none() && m.measured() {
            let filter = cbf.then_some(&st.agents[..]);
            let mut end = EndState::assess(&w.ep, &w.ev, &w.u_hat, &w.u, filter, ds);
            // An agent held back by another with no rule to go around it stays stuck.
            let blocked = end.agents.iter().filter(|a| matches!(a.held_by, Some(Constraint::Agent { .. }))).count();
            if blocked > 0 && !safety.deadlock.enabled {
                end.reason.push_str(&format!(
                    "; {blocked} of them are held by other agents with the deadlock rule off (`safety.deadlock`): \
                     a jam the protocol and the filter do not undo by themselves"
                ));
            }
            if end.off_reference > 0 && self.world.cfg.any() {
                end.reason.push_str(
                    "; the world is perturbed (see `perturbations`): wind, noise, actuator limits, lost messages or \
                     dropouts keep errors from vanishing whatever the filter does",
                );
            }
            Some(end)
        } else {
            None
        };
        let (min_d, min_pair, min_t) = (m.min_d, m.min_pair, m.min_t);
        let (sampled_d, sampled_pair, sampled_t) = (m.sampled_min_d, m.sampled_min_pair, m.sampled_min_t);
        let (violations, violation_episodes, violation_episode_count, environment, tracking_windows) =
            m.clone().finish(divergence.is_some());
        RunSummary {
            scenario: self.name.clone(),
            agents: n,
            dt_s: dt,
            duration_s: horizon,
            steps: self.steps,
            status: if divergence.is_some() { RunStatus::Diverged } else { RunStatus::Completed },
            divergence,
            cbf,
            safety_distance_m: ds,
            measured: m.mode,
            min_distance_m: min_d,
            min_distance_pair: [min_pair.0 + 1, min_pair.1 + 1],
            min_distance_time_s: min_t,
            min_distance_sampled_m: sampled_d,
            min_distance_sampled_pair: [sampled_pair.0 + 1, sampled_pair.1 + 1],
            min_distance_sampled_time_s: sampled_t,
            violations,
            violation_episodes,
            violation_episode_count,
            environment,
            tracking_windows,
            final_tracking_error_m: final_error,
            end,
            timing: w.qp.timing(w.wall_s),
            qp: w.qp.clone().finish(),
            topology_switches: self.schedule.switch_times().iter().filter(|&&t| t < horizon).count(),
            formation_switches: self.plan.phases().iter().skip(1).filter(|p| p.start_s < horizon).count(),
            deadlock_events: st.agents.iter().map(|a| a.deadlock().events).sum(),
            perturbations: self.world.cfg.any().then(|| st.world.report().clone()),
        }
    }
}

/// Whether a run goes on after a [`System::step`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// The next step can be taken.
    Continue,
    /// The last sample of the horizon was measured.
    Finished,
    /// A state or an input stopped being finite (see [`RunSummary::divergence`]).
    Diverged,
}

/// What evolves during a run.
pub struct SimState<P: Plant = DoubleIntegrator> {
    /// Current step k (t = k·dt).
    pub step: u64,
    /// Every agent's plant state.
    plant: Vec<P::State>,
    /// Positions of the plant states (m).
    p: Vec<Vec3>,
    /// Velocities of the plant states (m/s).
    v: Vec<Vec3>,
    /// Every agent's controller state.
    pub agents: Vec<AgentState>,
    /// The world's filter workspace: the joint QP (centralized) and the neighbour structure.
    pub filter: FilterState,
    /// The world's perturbations: noise and gust streams, actuator lags, links in flight.
    world: WorldState,
    work: Work,
}

impl<P: Plant> SimState<P> {
    /// Positions (m).
    pub fn positions(&self) -> &[Vec3] {
        &self.p
    }
    /// Velocities (m/s).
    pub fn velocities(&self) -> &[Vec3] {
        &self.v
    }
    /// Every agent's plant state.
    pub fn plant_states(&self) -> &[P::State] {
        &self.plant
    }
    /// What the agents' controllers use of positions (m) and velocities (m/s): the measured
    /// states under measurement noise, the true ones without.
    pub fn measured(&self) -> (&[Vec3], &[Vec3]) {
        self.world.seen(&self.p, &self.v)
    }
    /// Starts or stops recording every QP the filter solves ([`FilterState::set_capture`]).
    pub fn set_capture(&mut self, on: bool) {
        self.filter.set_capture(on);
        self.agents.iter_mut().for_each(|a| a.set_capture(on));
    }
    /// The QPs recorded since capture started, the joint ones first, then agent by agent.
    pub fn take_captured(&mut self) -> Vec<crate::qp::FilterQp> {
        let mut all = self.filter.take_captured();
        for a in &mut self.agents {
            all.append(&mut a.take_captured());
        }
        all
    }
}

/// A step's buffers and the run's accumulators.
struct Work {
    refs: Vec<RefState>,
    errors: Vec<TrackingError>,
    ep: Vec<Vec3>,
    ev: Vec<Vec3>,
    u_hat: Vec<Vec3>,
    /// The protocol inputs, when a stage turns them into û in place.
    protocol: Vec<Vec3>,
    /// One agent's messages as received (weight, error), with lossy links.
    received: Vec<(f64, TrackingError)>,
    u: Vec<Vec3>,
    /// What the plants integrate over the hold, in a world that perturbs it (m/s²).
    held: Vec<Vec3>,
    metrics: Metrics,
    qp: QpStats,
    divergence: Option<Divergence>,
    wall_s: f64,
    /// The plant's further columns at the last recorded frame.
    extra: Vec<f64>,
    /// How the run ended, once it has.
    done: Option<StepOutcome>,
}

/// One recorded sample, borrowed from the simulator.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Step index k.
    pub step: u64,
    /// Time t (s).
    pub t: f64,
    /// Active topology (0-based).
    pub mode: usize,
    /// Positions (m).
    pub p: &'a [Vec3],
    /// Velocities (m/s).
    pub v: &'a [Vec3],
    /// Applied (filtered) inputs u* (m/s²).
    pub u: &'a [Vec3],
    /// Protocol inputs û (m/s²), after any deadlock perturbation.
    pub u_hat: &'a [Vec3],
    /// References.
    pub r: &'a [RefState],
    /// What the metrics measured at this step.
    pub metrics: &'a SampleMetrics,
    /// The further columns ([`System::columns`], named in `columns`), agent by agent:
    /// `columns.len()` values per agent (none for the double integrator in an ideal world).
    pub extra: &'a [f64],
    /// Their names ([`System::columns`]).
    pub columns: &'a [&'static str],
}

/// Receives frames, per-step metrics and progress from a run. Every method defaults to doing
/// nothing.
pub trait Observer {
    /// A recorded sample.
    fn frame(&mut self, _frame: &Frame<'_>) {}
    /// What the metrics measured at step `step` (t in s), at every step, recorded or not
    /// (after the step's frame, if it has one): for figures that must not lose an extreme
    /// between recorded samples.
    fn metrics(&mut self, _step: u64, _t: f64, _metrics: &SampleMetrics) {}
    /// Progress: `step` of `total`.
    fn progress(&mut self, _step: u64, _total: u64) {}
}

/// An observer that ignores everything.
pub struct NoObserver;
impl Observer for NoObserver {}

/// QP statistics of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct QpReport {
    /// Solver name.
    pub solver: String,
    /// QPs actually solved (steps where û already satisfied everything need none).
    pub solves: u64,
    /// Steps at which the filter changed some input.
    pub active_steps: u64,
    /// Steps at which a QP was infeasible and relaxed.
    pub infeasible_steps: u64,
    /// Steps at which a solver failed outright.
    pub failed_steps: u64,
    /// Largest slack used by a relaxed QP.
    pub max_slack: f64,
}

/// How long a run took: the clock's part of a run, kept out of [`RunSummary`]'s serialized
/// form so that a summary reproduces byte for byte (the CLI writes it to `timing.json`).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct RunTiming {
    /// Wall-clock time of the run loop (s).
    pub wall_time_s: f64,
    /// Mean time per QP solve (µs).
    pub mean_solve_us: f64,
    /// Longest QP solve (µs).
    pub max_solve_us: f64,
}

/// Timings never make two summaries of the same run differ: two runs are equal when what they
/// measured is, whatever the clock said.
impl PartialEq for RunTiming {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

#[derive(Default, Clone)]
struct QpStats {
    solver: String,
    solves: u64,
    active: u64,
    infeasible: u64,
    failed: u64,
    max_slack: f64,
    total_s: f64,
    max_s: f64,
}

impl QpStats {
    fn add(&mut self, r: &crate::safety::FilterStep) {
        self.solves += r.solves as u64;
        self.active += r.active as u64;
        self.infeasible += r.infeasible as u64;
        self.failed += r.failed as u64;
        self.max_slack = self.max_slack.max(r.max_slack);
        self.total_s += r.solve_time_s;
        self.max_s = self.max_s.max(r.max_solve_s);
    }
    fn timing(&self, wall_s: f64) -> RunTiming {
        RunTiming {
            wall_time_s: wall_s,
            mean_solve_us: if self.solves > 0 { 1e6 * self.total_s / self.solves as f64 } else { 0.0 },
            max_solve_us: 1e6 * self.max_s,
        }
    }
    fn finish(self) -> QpReport {
        QpReport {
            solver: self.solver,
            solves: self.solves,
            active_steps: self.active,
            infeasible_steps: self.infeasible,
            failed_steps: self.failed,
            max_slack: self.max_slack,
        }
    }
}

/// The truth of a run (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Scenario name.
    pub scenario: String,
    /// Number of agents.
    pub agents: usize,
    /// Step (s).
    pub dt_s: f64,
    /// Horizon simulated (s).
    pub duration_s: f64,
    /// Steps of the horizon.
    pub steps: u64,
    /// How the run ended.
    pub status: RunStatus,
    /// Where it diverged, if it did: the first value that was not finite, or a position or
    /// speed beyond [`RUNAWAY_POSITION_M`] or [`RUNAWAY_SPEED_MPS`].
    pub divergence: Option<Divergence>,
    /// Whether the safety filter ran.
    pub cbf: bool,
    /// D_s (m).
    pub safety_distance_m: f64,
    /// How distances and clearances were measured: `"continuous (exact under zero-order
    /// hold)"` — over every hold [t_n, t_n + dt], exactly, for a plant whose motion over a
    /// hold is the double integrator's ([`Plant::hold_is_quadratic`]) — or `"samples"` — at
    /// the samples t_n only, for any other plant (model §7.8).
    pub measured: Measured,
    /// The closest approach of any pair over the run (m), as `measured` says: over continuous
    /// time, the smallest ‖p_i(t) − p_j(t)‖ over every pair and every t of the horizon;
    /// +∞ → `null` for one agent.
    pub min_distance_m: f64,
    /// The pair attaining it (1-based).
    pub min_distance_pair: [usize; 2],
    /// When (s): t_n + τ*, inside the hold of step n (τ* ∈ [0, dt]).
    pub min_distance_time_s: f64,
    /// The smallest pairwise distance at the samples alone (m), for comparison: never below
    /// `min_distance_m`, equal to it when `measured` is `"samples"`; `null` for one agent.
    pub min_distance_sampled_m: f64,
    /// The pair attaining it (1-based).
    pub min_distance_sampled_pair: [usize; 2],
    /// When (s): a sample time t_n.
    pub min_distance_sampled_time_s: f64,
    /// Steps n at which some pair is closer than D_s − 1e-6 m at some time of the step: over
    /// its hold [t_n, t_n + dt] (continuous), at t_n (samples, and the last step).
    pub violations: u64,
    /// Episodes of violation (consecutive steps in violation), the first
    /// [`metrics::MAX_LISTED_EPISODES`], each with its likely cause.
    pub violation_episodes: Vec<Episode>,
    /// How many episodes of violation there were.
    pub violation_episode_count: usize,
    /// Per obstacle, floor and ceiling: the smallest clearance and the breaches.
    pub environment: Vec<EnvironmentReport>,
    /// Largest tracking error per steady-state window.
    pub tracking_windows: Vec<TrackingWindow>,
    /// Largest ‖p_i − r_ip‖ at the last sample measured (m): the end of the horizon, or the
    /// last step before the run diverged.
    pub final_tracking_error_m: f64,
    /// Which agents are off their references at the end, and why; `null` for a run that
    /// diverged.
    pub end: Option<EndState>,
    /// QP statistics.
    pub qp: QpReport,
    /// Topology switches inside the horizon.
    pub topology_switches: usize,
    /// Formation (phase) switches inside the horizon.
    pub formation_switches: usize,
    /// Times an agent entered deadlock resolution.
    pub deadlock_events: usize,
    /// What the world's perturbations did (model §9): the largest measurement error and
    /// message age, losses, wind, saturation, dropouts; absent in an ideal world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbations: Option<PerturbationReport>,
    /// How long it took (not serialized: `timing.json`, so that summaries are reproducible).
    #[serde(skip)]
    pub timing: RunTiming,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// Every step of the horizon ran.
    Completed,
    /// A state or input stopped being finite; the run stopped there.
    Diverged,
}

/// Which value stopped being finite (or ran away).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quantity {
    /// An agent's position p_i.
    Position,
    /// An agent's velocity v_i.
    Velocity,
    /// The protocol's input û_i (paper eq. 3).
    ProtocolInput,
    /// The filtered input u*_i.
    FilteredInput,
}

impl std::fmt::Display for Quantity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Quantity::Position => "position",
            Quantity::Velocity => "velocity",
            Quantity::ProtocolInput => "protocol input û",
            Quantity::FilteredInput => "filtered input u*",
        })
    }
}

/// A position farther than this from the origin (m) counts as diverged: a thousand times what
/// scenario validation admits for positions, references and radii.
pub const RUNAWAY_POSITION_M: f64 = 1e9;
/// A speed above this (m/s) counts as diverged: a thousand times what validation admits.
pub const RUNAWAY_SPEED_MPS: f64 = 1e7;

/// The first non-finite (or runaway) value of a run: where the run stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    /// Step k.
    pub step: u64,
    /// Time t = k·dt (s).
    pub time_s: f64,
    /// The agent (1-based).
    pub agent: usize,
    /// What.
    pub quantity: Quantity,
    /// The value, as text (`NaN`, `inf`, or the vector).
    pub value: String,
}

impl Divergence {
    /// The first agent, in the order of `checks`, with a vector that is not finite — or whose
    /// squared norm overflows (beyond ~1e154), past which distances and errors are no longer
    /// numbers — or, for a position or velocity, beyond [`RUNAWAY_POSITION_M`] or
    /// [`RUNAWAY_SPEED_MPS`].
    fn find(step: u64, t: f64, checks: &[(Quantity, &[Vec3])]) -> Option<Self> {
        for (q, values) in checks {
            let limit = match q {
                Quantity::Position => RUNAWAY_POSITION_M,
                Quantity::Velocity => RUNAWAY_SPEED_MPS,
                _ => f64::INFINITY,
            };
            let bad = |x: &Vec3| {
                let n2 = x.norm_squared();
                !(n2.is_finite() && n2 <= limit * limit)
            };
            if let Some(i) = values.iter().position(bad) {
                let x = values[i];
                return Some(Self {
                    step,
                    time_s: t,
                    agent: i + 1,
                    quantity: *q,
                    value: format!("[{:.3e}, {:.3e}, {:.3e}]", x.x, x.y, x.z),
                });
            }
        }
        None
    }
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the run diverged at step {} (t = {} s): agent {}'s {} is not finite or ran away ({}; positions beyond \
             {RUNAWAY_POSITION_M:e} m or speeds beyond {RUNAWAY_SPEED_MPS:e} m/s count as diverged)",
            self.step, self.time_s, self.agent, self.quantity, self.value
        )
    }
}

/// An agent off its reference at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffReference {
    /// The agent (1-based).
    pub agent: usize,
    /// ‖p_i − r_ip‖ (m).
    pub error_m: f64,
    /// d‖p_i − r_ip‖/dt (m/s): negative while it closes on its reference.
    pub error_rate_mps: f64,
    /// What the filter held it by at the last step, if it held it.
    pub held_by: Option<Constraint>,
    /// ‖u*_i − û_i‖ / ‖û_i‖ at the last step: how much of its nominal input the filter removed.
    pub removed: f64,
    /// The last time the filter changed its input (s), if it ever did.
    pub last_held_s: Option<f64>,
    /// Whether the deadlock rule was pushing it.
    pub deadlock_active: bool,
}

/// Why a run ended where it did (the last sample).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndState {
    /// Agents within this of their references count as on them: 0.1·D_s (m).
    pub tolerance_m: f64,
    /// How many agents were farther.
    pub off_reference: usize,
    /// Of those, how many the filter was holding at the last step.
    pub held: usize,
    /// Of those, how many the filter had held before but no longer did.
    pub released: usize,
    /// Of those, how many the filter never held (they follow neighbours that it did, or the
    /// protocol itself does not converge).
    pub never_held: usize,
    /// The worst of them (at most [`metrics::MAX_LISTED_EPISODES`]), by error.
    pub agents: Vec<OffReference>,
    /// In words.
    pub reason: String,
}

impl EndState {
    /// Assesses the last step: errors `ep`, `ev`, nominal `u_hat` and applied `u` inputs, and
    /// with the filter its blockers, each agent's last time held, and its settings.
    fn assess(ep: &[Vec3], ev: &[Vec3], u_hat: &[Vec3], u: &[Vec3], agents: Option<&[AgentState]>, ds: f64) -> Self {
        let tolerance_m = 0.1 * ds;
        let mut off: Vec<OffReference> = Vec::new();
        let (mut held, mut released) = (0, 0);
        let mut latest_release = f64::NEG_INFINITY;
        for i in 0..ep.len() {
            let e = ep[i].norm();
            if e <= tolerance_m {
                continue;
            }
            let change = (u[i] - u_hat[i]).norm();
            let removed = change / u_hat[i].norm().max(1e-12);
            let (held_by, last_held_s) = match agents.map(|a| &a[i]) {
                Some(a) if change > HELD_REL * (1.0 + u_hat[i].norm()) => {
                    // A changed input with no row multiplier is the box's doing.
                    (Some(a.blocker().map_or(Constraint::AccelBox, |b| b.what)), Some(a.last_held_s()))
                }
                Some(a) => (None, a.last_held_s().is_finite().then_some(a.last_held_s())),
                None => (None, None),
            };
            if held_by.is_some() {
                held += 1;
            } else if let Some(t) = last_held_s {
                released += 1;
                latest_release = latest_release.max(t);
            }
            off.push(OffReference {
                agent: i + 1,
                error_m: e,
                error_rate_mps: ep[i].dot(&ev[i]) / e,
                held_by,
                removed,
                last_held_s,
                deadlock_active: agents.is_some_and(|a| a[i].deadlock().is_active()),
            });
        }
        let count = off.len();
        let never_held = count - held - released;
        off.sort_by(|a, b| b.error_m.total_cmp(&a.error_m));
        off.truncate(metrics::MAX_LISTED_EPISODES);
        let reason = if count == 0 {
            format!("every agent is within {tolerance_m:.3} m of its reference")
        } else {
            let worst = &off[0];
            let mut parts = vec![format!(
                "{count} agent(s) end more than {tolerance_m:.3} m from their references (worst: agent {}, {:.3} m, {} it at {:.3} m/s)",
                worst.agent,
                worst.error_m,
                if worst.error_rate_mps < 0.0 { "closing on" } else { "moving away from" },
                worst.error_rate_mps.abs()
            )];
            if held > 0 {
                let mut by: Vec<(Constraint, usize)> = Vec::new();
                for a in off.iter().filter_map(|a| a.held_by) {
                    let key = match a {
                        Constraint::Agent { .. } => Constraint::Agent { index: 0 },
                        Constraint::Obstacle { .. } => Constraint::Obstacle { index: 0 },
                        c => c,
                    };
                    match by.iter_mut().find(|(c, _)| *c == key) {
                        Some((_, k)) => *k += 1,
                        None => by.push((key, 1)),
                    }
                }
                let names: Vec<String> = by
                    .iter()
                    .map(|(c, k)| {
                        let what = match c {
                            Constraint::Agent { .. } => "other agents".to_string(),
                            Constraint::Obstacle { .. } => "obstacles".to_string(),
                            c => c.to_string(),
                        };
                        format!("{what} ×{k}")
                    })
                    .collect();
                parts.push(format!("the safety filter holds {held} of them back ({})", names.join(", ")));
            }
            if released > 0 {
                parts.push(format!(
                    "{released} were held by the filter until at most t = {latest_release:.2} s and have not caught up yet"
                ));
            }
            if never_held > 0 {
                let any_held =
                    held + released > 0 || agents.is_some_and(|a| a.iter().any(|a| a.last_held_s().is_finite()));
                parts.push(if any_held {
                    format!("{never_held} were never held themselves but follow neighbours that were (the protocol couples errors)")
                } else {
                    format!("{never_held} were never held: the protocol itself does not bring them to their references here (see `skein analyze`)")
                });
            }
            if off.iter().any(|a| a.held_by == Some(Constraint::SpeedLimit)) {
                parts.push("the speed limit holds them slower than their references move".into());
            }
            parts.join("; ")
        };
        Self { tolerance_m, off_reference: count, held, released, never_held, agents: off, reason }
    }
}

/// Smallest pairwise distance (m) and the pair (0-based), or `None` for fewer than two agents.
/// Scans every pair: O(N²). Ties go to the smallest (i, j).
pub fn min_pair_distance(p: &[Vec3]) -> Option<(f64, usize, usize)> {
    let mut best: Option<(f64, usize, usize)> = None;
    let mut best_sq = f64::INFINITY;
    for i in 0..p.len() {
        for j in (i + 1)..p.len() {
            let d2 = (p[i] - p[j]).norm_squared();
            if d2 < best_sq {
                best_sq = d2;
                best = Some((0.0, i, j));
            }
        }
    }
    best.map(|(_, i, j)| (best_sq.sqrt(), i, j))
}

/// Largest swarm whose run metrics scan every pair; above it they use a [`SpatialGrid`].
pub const EXACT_METRICS_MAX_AGENTS: usize = 64;

/// The same answer as [`min_pair_distance`] — the exact minimum, the same pair on ties — in
/// O(N) at bounded density, using `grid` as scratch. The grid is built with cells of side
/// `start_cell` (m) (the run metrics start from 1.25× the previous sample's minimum, 2·D_s at
/// the first sample): every pair closer than a cell side is found, so whenever some pair is
/// that close the answer is exact at once. When no pair is, the cell side is doubled and the search repeated; a
/// set of points no two of which are within half a cell of each other has at most a bounded
/// number per cell, so each round stays O(N). Falls back to the O(N²) scan when positions are
/// not finite.
pub fn min_pair_distance_with_grid(p: &[Vec3], start_cell: f64, grid: &mut SpatialGrid) -> Option<(f64, usize, usize)> {
    if p.len() < 2 {
        return None;
    }
    let mut cell = start_cell;
    for _ in 0..64 {
        if !grid.build(p, cell) {
            break;
        }
        if let Some(found) = grid.closest_pair_within_cell() {
            return Some(found);
        }
        cell = grid.cell_size() * 2.0;
    }
    min_pair_distance(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The grid path of the run metrics gives exactly the brute-force answer (distance, pair,
    /// tie-break), from any starting cell, dense or sparse, with ties.
    /// After the last sample, further steps change nothing: the run is over.
    #[test]
    fn a_finished_run_stays_finished() {
        let system = crate::scenario::Scenario::builtin("paper").unwrap().with_duration(1.0).build().unwrap();
        let mut st = system.initial_state();
        let mut frames = 0;
        struct Count<'a>(&'a mut usize);
        impl Observer for Count<'_> {
            fn frame(&mut self, _: &Frame<'_>) {
                *self.0 += 1;
            }
        }
        while system.step(&mut st, &mut Count(&mut frames)) == StepOutcome::Continue {}
        let once = system.summary(&st);
        let recorded = frames;
        for _ in 0..3 {
            assert_eq!(system.step(&mut st, &mut Count(&mut frames)), StepOutcome::Finished);
        }
        assert_eq!(frames, recorded, "no frame after the end");
        assert_eq!(st.step, system.steps());
        assert_eq!(system.summary(&st), once);
        assert_eq!(system.run_from(&mut st, &mut NoObserver), once);
    }

    #[test]
    fn grid_min_distance_equals_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut grid = SpatialGrid::new();
        for case in 0..40 {
            let n = rng.random_range(2..600);
            let side = [0.5, 5.0, 50.0, 5e4][case % 4];
            let mut p: Vec<Vec3> = (0..n)
                .map(|_| {
                    Vec3::new(rng.random_range(-side..side), rng.random_range(-side..side), rng.random_range(0.0..side))
                })
                .collect();
            if case % 5 == 0 {
                // Exact ties: a copy of a pair shifted by a lattice vector.
                let d = p[1] - p[0];
                p.push(p[0] + Vec3::new(1000.0, 0.0, 0.0));
                p.push(p[0] + Vec3::new(1000.0, 0.0, 0.0) + d);
            }
            let want = min_pair_distance(&p);
            for start in [1e-3, 0.7, 2.0, 40.0] {
                assert_eq!(min_pair_distance_with_grid(&p, start, &mut grid), want, "case {case} start {start}");
            }
        }
        assert_eq!(min_pair_distance_with_grid(&[Vec3::zeros()], 1.0, &mut grid), None);
    }
}
