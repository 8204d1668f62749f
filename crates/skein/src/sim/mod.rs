//! The fixed-step simulator (model §2–§7 together).
//!
//! A [`System`] is immutable structure (agents, topologies, switching signal, formation plan,
//! gains, safety filter, step); a [`SimState`] holds what evolves. One step k, at t = k·dt:
//!
//! ```text
//! σ   ← schedule.mode_at_step(k)                 // switches sit on step boundaries
//! r_i ← plan.reference(i, t)                     // model §4
//! e_i ← (p_i − r_ip, v_i − r_iv)
//! measure min distance, violations, tracking windows at t
//! û   ← protocol(gains, G_σ, e, r_a)             // paper eq. 3
//! û   ← deadlock rule(û)                         // model §7, only with the filter on
//! u*  ← filter(p, v, û) or û                     // CBF-QP, paper eq. 41
//! observer.frame(t, p, v, u*, û, r)
//! (p, v) ← exact sample-and-hold step under u*   // model §2 (not at the last sample)
//! ```

pub mod metrics;

use crate::dynamics::{DoubleIntegrator, Dynamics};
use crate::graph::Topology;
use crate::protocol::{protocol_inputs, Gains, TrackingError};
use crate::reference::{FormationPlan, RefState};
use crate::safety::{
    Blocker, Constraint, DeadlockState, FilterState, FilterStep, SafetyError, SafetyFilter, SafetySettings, SpatialGrid,
};
use crate::switching::{Schedule, SwitchingError, SwitchingSignal};
use crate::{Vec3, PAR_MIN_AGENTS};
use metrics::Metrics;
pub use metrics::{EnvironmentReport, Episode, SampleMetrics, TrackingWindow, ViolationCause};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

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

/// Errors in assembling a system (caller mistakes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A step or duration out of range.
    #[error("simulation.{name} = {value}: {why}")]
    Bad { name: &'static str, value: f64, why: String },
    /// Sizes that do not agree.
    #[error("{0}")]
    Mismatch(String),
    /// Switching signal error.
    #[error("switching: {0}")]
    Switching(#[from] SwitchingError),
    /// Safety settings error.
    #[error("{0}")]
    Safety(#[from] SafetyError),
}

/// Everything about a run that does not change while it runs.
pub struct System {
    /// Scenario name, for reports.
    pub name: String,
    initial_p: Vec<Vec3>,
    initial_v: Vec<Vec3>,
    topologies: Vec<Topology>,
    signal: SwitchingSignal,
    schedule: Schedule,
    plan: FormationPlan,
    gains: Gains,
    filter: SafetyFilter,
    sim: SimSettings,
    steps: u64,
    dynamics: Box<dyn Dynamics>,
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
}

fn multiple_of(t: f64, dt: f64) -> bool {
    let k = (t / dt).round();
    (k * dt - t).abs() <= 1e-9 * t.abs().max(1.0)
}

impl System {
    /// Validates and assembles a system with double-integrator agents.
    pub fn new(parts: SystemParts) -> Result<Self, SimError> {
        let n = parts.initial_p.len();
        let sim = parts.sim;
        if !(sim.dt_s.is_finite() && sim.dt_s > 0.0) {
            return Err(SimError::Bad { name: "dt_s", value: sim.dt_s, why: "must be finite and > 0".into() });
        }
        if !(sim.duration_s.is_finite() && sim.duration_s > 0.0) {
            return Err(SimError::Bad {
                name: "duration_s",
                value: sim.duration_s,
                why: "must be finite and > 0".into(),
            });
        }
        let steps_f = (sim.duration_s / sim.dt_s).round();
        if steps_f > MAX_STEPS as f64 {
            return Err(SimError::Bad {
                name: "duration_s",
                value: sim.duration_s,
                why: format!("needs {steps_f:.0} steps of dt = {} s; at most {MAX_STEPS} are allowed", sim.dt_s),
            });
        }
        if !multiple_of(sim.duration_s, sim.dt_s) {
            return Err(SimError::Bad {
                name: "duration_s",
                value: sim.duration_s,
                why: format!("is not a multiple of dt = {} s", sim.dt_s),
            });
        }
        if sim.record_every == 0 {
            return Err(SimError::Bad { name: "record_every", value: 0.0, why: "must be ≥ 1".into() });
        }
        for w in &sim.windows {
            if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) {
                return Err(SimError::Bad {
                    name: "windows",
                    value: w[0],
                    why: format!("window [{}, {}) must have start < end", w[0], w[1]),
                });
            }
        }
        if n == 0 {
            return Err(SimError::Mismatch("a scenario needs at least one agent".into()));
        }
        if parts.initial_v.len() != n || parts.plan.agents() != n {
            return Err(SimError::Mismatch(format!(
                "{n} initial positions, {} initial velocities and a plan for {} agents",
                parts.initial_v.len(),
                parts.plan.agents()
            )));
        }
        if parts.topologies.is_empty() {
            return Err(SimError::Mismatch("at least one topology is needed".into()));
        }
        for g in &parts.topologies {
            if g.agents() != n {
                return Err(SimError::Mismatch(format!(
                    "topology {} has {} agents, the scenario {n}",
                    g.name(),
                    g.agents()
                )));
            }
        }
        for (k, ph) in parts.plan.phases().iter().enumerate() {
            if !multiple_of(ph.start_s, sim.dt_s) {
                return Err(SimError::Bad {
                    name: "phases.start_s",
                    value: ph.start_s,
                    why: format!("phase {k} does not start on a step boundary (dt = {} s)", sim.dt_s),
                });
            }
        }
        let schedule = parts.switching.schedule(parts.topologies.len(), sim.duration_s, sim.dt_s)?;
        let filter = SafetyFilter::new(parts.safety)?;
        for k in [parts.gains.k1, parts.gains.k2, parts.gains.k3, parts.gains.k4] {
            if !(k.is_finite() && k >= 0.0) {
                return Err(SimError::Bad { name: "gains", value: k, why: "gains must be finite and ≥ 0".into() });
            }
        }
        Ok(Self {
            name: parts.name,
            initial_p: parts.initial_p,
            initial_v: parts.initial_v,
            topologies: parts.topologies,
            signal: parts.switching,
            schedule,
            plan: parts.plan,
            gains: parts.gains,
            filter,
            sim,
            steps: steps_f as u64,
            dynamics: Box::new(DoubleIntegrator),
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
        &self.gains
    }
    /// Safety settings.
    pub fn safety(&self) -> &SafetySettings {
        self.filter.settings()
    }
    /// Simulation settings.
    pub fn sim(&self) -> &SimSettings {
        &self.sim
    }
    /// Initial positions (m).
    pub fn initial_positions(&self) -> &[Vec3] {
        &self.initial_p
    }

    /// A fresh state at t = 0.
    pub fn initial_state(&self) -> SimState {
        let n = self.agents();
        SimState {
            step: 0,
            p: self.initial_p.clone(),
            v: self.initial_v.clone(),
            filter: FilterState::new(self.filter.settings(), n),
            deadlock: DeadlockState::new(n),
            modification: vec![0.0; n],
            last_held_s: vec![f64::NEG_INFINITY; n],
        }
    }

    /// Runs the whole horizon with the filter as configured (or off when `cbf` is false),
    /// reporting frames to `observer`.
    pub fn run(&self, cbf: bool, observer: &mut dyn Observer) -> RunSummary {
        let mut state = self.initial_state();
        self.run_from(&mut state, cbf, observer)
    }

    /// Runs from `state` to the end of the horizon, or until the state or an input is no longer
    /// finite: then the run stops at that step and the summary says `diverged`, with every
    /// metric measured up to then.
    pub fn run_from(&self, st: &mut SimState, cbf: bool, observer: &mut dyn Observer) -> RunSummary {
        let wall = Instant::now();
        let n = self.agents();
        let dt = self.sim.dt_s;
        let cbf = cbf && self.filter.settings().enabled;
        let safety = self.filter.settings();
        let ds = safety.safety_distance_m;
        let mut refs = vec![RefState::default(); n];
        let mut errors = vec![TrackingError::default(); n];
        let mut ref_acc = vec![Vec3::zeros(); n];
        let mut u_hat = vec![Vec3::zeros(); n];
        let mut u = vec![Vec3::zeros(); n];
        let mut ep = vec![Vec3::zeros(); n];
        let mut ev = vec![Vec3::zeros(); n];
        let mut near = vec![false; n];
        let mut m = Metrics::new(&self.sim.windows, safety, cbf, n, dt);
        let solver = if cbf { st.filter.solver_name().to_string() } else { "none".into() };
        let mut qp = QpStats { solver, ..QpStats::default() };
        let mut divergence = None;

        while st.step <= self.steps {
            let k = st.step;
            let t = k as f64 * dt;
            // The state a step left behind must be finite before anything is measured on it.
            if let Some(d) = Divergence::find(k, t, &[(Quantity::Position, &st.p), (Quantity::Velocity, &st.v)]) {
                divergence = Some(d);
                break;
            }
            let mode = self.schedule.mode_at_step(k);
            // The centres once per step, then each agent's offset and blend.
            let at = self.plan.at(t);
            if n >= PAR_MIN_AGENTS {
                refs.par_iter_mut().enumerate().for_each(|(i, r)| *r = self.plan.reference_from(&at, i));
            } else {
                refs.iter_mut().enumerate().for_each(|(i, r)| *r = self.plan.reference_from(&at, i));
            }
            for i in 0..n {
                ep[i] = st.p[i] - refs[i].p;
                ev[i] = st.v[i] - refs[i].v;
                errors[i] = TrackingError { ep: ep[i], ev: ev[i] };
                ref_acc[i] = refs[i].a;
            }
            protocol_inputs(&self.gains, &self.topologies[mode], &errors, &ref_acc, &mut u_hat);
            let mut bad = Divergence::find(k, t, &[(Quantity::ProtocolInput, &u_hat)]);
            let mut report = FilterStep::default();
            if bad.is_none() && cbf {
                if safety.deadlock.enabled {
                    let reach = safety.deadlock.proximity * ds;
                    for (i, b) in st.filter.blockers.iter().enumerate() {
                        near[i] = b.is_some_and(|b| {
                            let gap = safety.gap(&st.p, i, b.what);
                            gap < reach
                        });
                    }
                }
                st.deadlock.resolve(
                    &safety.deadlock,
                    &ep,
                    &ev,
                    &st.modification,
                    &st.filter.blockers,
                    &near,
                    dt,
                    &mut u_hat,
                );
                report = self.filter.apply(&st.p, &st.v, &u_hat, dt, &mut st.filter, &mut u);
                qp.add(&report);
                for i in 0..n {
                    st.modification[i] = (u[i] - u_hat[i]).norm();
                    if st.modification[i] > HELD_REL * (1.0 + u_hat[i].norm()) {
                        st.last_held_s[i] = t;
                    }
                }
                if report.infeasible || report.failed {
                    st.filter.for_each_relaxed(|i| m.relaxed(i, t));
                }
                bad = Divergence::find(k, t, &[(Quantity::FilteredInput, &u)]);
            } else {
                u.copy_from_slice(&u_hat);
            }
            // After the filter, which may have found the closest pair on its way.
            let closest = if cbf { st.filter.closest_listed() } else { None };
            m.measure(t, &st.p, &st.v, &ep, closest, st.filter.lists_mut(), safety.sensing_range_m, report);
            if k.is_multiple_of(self.sim.record_every as u64) || k == self.steps || bad.is_some() {
                observer.frame(&Frame {
                    step: k,
                    t,
                    mode,
                    p: &st.p,
                    v: &st.v,
                    u: &u,
                    u_hat: &u_hat,
                    r: &refs,
                    metrics: &m.sample,
                });
            }
            observer.metrics(k, t, &m.sample);
            if bad.is_some() {
                divergence = bad;
                break;
            }
            if k == self.steps {
                break;
            }
            for ((p, v), &ui) in st.p.iter_mut().zip(st.v.iter_mut()).zip(&u) {
                self.dynamics.step(p, v, ui, dt);
            }
            st.step += 1;
            if k.is_multiple_of(256) {
                observer.progress(k, self.steps);
            }
        }
        observer.progress(st.step, self.steps);

        let horizon = crate::tidy(self.steps as f64 * dt);
        let final_error = m.sample.max_error_m;
        let end = if divergence.is_none() && m.measured() {
            let filter = cbf.then_some((&st.filter.blockers[..], &st.last_held_s[..]));
            Some(EndState::assess(&ep, &ev, &u_hat, &u, filter, ds, &st.deadlock))
        } else {
            None
        };
        let (min_d, min_pair, min_t) = (m.min_d, m.min_pair, m.min_t);
        let (violations, violation_episodes, violation_episode_count, environment, tracking_windows) =
            m.finish(divergence.is_some());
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
            min_distance_m: min_d,
            min_distance_pair: [min_pair.0 + 1, min_pair.1 + 1],
            min_distance_time_s: min_t,
            violations,
            violation_episodes,
            violation_episode_count,
            environment,
            tracking_windows,
            final_tracking_error_m: final_error,
            end,
            timing: qp.timing(wall.elapsed().as_secs_f64()),
            qp: qp.finish(),
            topology_switches: self.schedule.switch_times().iter().filter(|&&t| t < horizon).count(),
            formation_switches: self.plan.phases().iter().skip(1).filter(|p| p.start_s < horizon).count(),
            deadlock_events: st.deadlock.events,
        }
    }
}

/// What evolves during a run.
pub struct SimState {
    /// Current step k (t = k·dt).
    pub step: u64,
    /// Positions (m).
    pub p: Vec<Vec3>,
    /// Velocities (m/s).
    pub v: Vec<Vec3>,
    /// Filter workspace (solvers, warm starts).
    pub filter: FilterState,
    /// Deadlock timers.
    pub deadlock: DeadlockState,
    /// ‖u*_i − û_i‖ of the last step (m/s²).
    pub modification: Vec<f64>,
    /// The last time the filter changed each agent's input (s); −∞ if it never did.
    pub last_held_s: Vec<f64>,
}

/// The filter holds an agent when it changes its input by more than this fraction of
/// 1 + ‖û_i‖ (m/s²): above rounding, below anything physical.
const HELD_REL: f64 = 1e-9;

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

#[derive(Default)]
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
    /// Smallest pairwise distance over all samples (m); +∞ → `null` for one agent.
    pub min_distance_m: f64,
    /// The pair attaining it (1-based).
    pub min_distance_pair: [usize; 2],
    /// When (s).
    pub min_distance_time_s: f64,
    /// Samples at which some pair is closer than D_s − 1e-6 m.
    pub violations: u64,
    /// Episodes of violation (consecutive samples with some pair closer than D_s), the first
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
    fn assess(
        ep: &[Vec3],
        ev: &[Vec3],
        u_hat: &[Vec3],
        u: &[Vec3],
        filter: Option<(&[Option<Blocker>], &[f64])>,
        ds: f64,
        deadlock: &DeadlockState,
    ) -> Self {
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
            let (held_by, last_held_s) = match filter {
                Some((blockers, last)) if change > HELD_REL * (1.0 + u_hat[i].norm()) => {
                    // A changed input with no row multiplier is the box's doing.
                    (Some(blockers[i].map_or(Constraint::AccelBox, |b| b.what)), Some(last[i]))
                }
                Some((_, last)) => (None, last[i].is_finite().then_some(last[i])),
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
                deadlock_active: deadlock.is_active(i),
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
                    held + released > 0 || filter.is_some_and(|(_, last)| last.iter().any(|t| t.is_finite()));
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
