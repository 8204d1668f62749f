//! The fixed-step simulator (SPEC §1–§6 together).
//!
//! A [`System`] is immutable structure (agents, topologies, switching signal, formation plan,
//! gains, safety filter, step); a [`SimState`] holds what evolves. One step k, at t = k·dt:
//!
//! ```text
//! σ   ← schedule.mode_at_step(k)                 // switches sit on step boundaries
//! r_i ← plan.reference(i, t)                     // SPEC §3
//! e_i ← (p_i − r_ip, v_i − r_iv)
//! measure min distance, violations, tracking windows at t
//! û   ← protocol(gains, G_σ, e, r_a)             // paper eq. 3
//! û   ← deadlock rule(û)                         // SPEC §6, only with the filter on
//! u*  ← filter(p, v, û) or û                     // CBF-QP, paper eq. 41
//! observer.frame(t, p, v, u*, û, r)
//! (p, v) ← exact sample-and-hold step under u*   // SPEC §1 (not at the last sample)
//! ```

use crate::dynamics::{DoubleIntegrator, Dynamics};
use crate::graph::Topology;
use crate::protocol::{protocol_inputs, Gains, TrackingError};
use crate::reference::{FormationPlan, RefState};
use crate::safety::verlet::NeighbourLists;
use crate::safety::{DeadlockState, FilterState, SafetyError, SafetyFilter, SafetySettings, SpatialGrid};
use crate::switching::{Schedule, SwitchingError, SwitchingSignal};
use crate::{Vec3, PAR_MIN_AGENTS};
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
        }
    }

    /// Runs the whole horizon with the filter as configured (or off when `cbf` is false),
    /// reporting frames to `observer`.
    pub fn run(&self, cbf: bool, observer: &mut dyn Observer) -> RunSummary {
        let mut state = self.initial_state();
        self.run_from(&mut state, cbf, observer)
    }

    /// Runs from `state` to the end of the horizon.
    pub fn run_from(&self, st: &mut SimState, cbf: bool, observer: &mut dyn Observer) -> RunSummary {
        let wall = Instant::now();
        let n = self.agents();
        let dt = self.sim.dt_s;
        let cbf = cbf && self.filter.settings().enabled;
        let ds = self.filter.settings().safety_distance_m;
        let mut refs = vec![RefState::default(); n];
        let mut errors = vec![TrackingError::default(); n];
        let mut ref_acc = vec![Vec3::zeros(); n];
        let mut u_hat = vec![Vec3::zeros(); n];
        let mut u = vec![Vec3::zeros(); n];
        let mut ep = vec![Vec3::zeros(); n];
        let mut ev = vec![Vec3::zeros(); n];
        let mut m = Metrics::new(&self.sim.windows);
        let mut qp = QpStats::default();
        qp.solver = if cbf { st.filter.solver_name().to_string() } else { "none".into() };

        while st.step <= self.steps {
            let k = st.step;
            let t = k as f64 * dt;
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
            if cbf {
                let s = self.filter.settings();
                st.deadlock.resolve(&s.deadlock, &ep, &ev, &st.modification, &st.filter.blockers, dt, &mut u_hat);
                let rep = self.filter.apply(&st.p, &st.v, &u_hat, dt, &mut st.filter, &mut u);
                qp.add(&rep);
                for i in 0..n {
                    st.modification[i] = (u[i] - u_hat[i]).norm();
                }
            } else {
                u.copy_from_slice(&u_hat);
            }
            // After the filter, which may have found the closest pair on its way.
            let closest = if cbf { st.filter.closest_listed() } else { None };
            m.measure(t, &st.p, &ep, ds, closest, st.filter.lists_mut(), self.filter.settings().sensing_range_m);
            if k % self.sim.record_every as u64 == 0 || k == self.steps {
                observer.frame(&Frame { step: k, t, mode, p: &st.p, v: &st.v, u: &u, u_hat: &u_hat, r: &refs });
            }
            if k == self.steps {
                m.final_error = ep.iter().map(|e| e.norm()).fold(0.0, f64::max);
                break;
            }
            for i in 0..n {
                let (p, v) = (&mut st.p[i], &mut st.v[i]);
                self.dynamics.step(p, v, u[i], dt);
            }
            st.step += 1;
            if k % 256 == 0 {
                observer.progress(k, self.steps);
            }
        }
        observer.progress(self.steps, self.steps);

        let horizon = self.steps as f64 * dt;
        RunSummary {
            scenario: self.name.clone(),
            agents: n,
            dt_s: dt,
            duration_s: horizon,
            steps: self.steps,
            cbf,
            safety_distance_m: ds,
            min_distance_m: m.min_d,
            min_distance_pair: [m.min_pair.0 + 1, m.min_pair.1 + 1],
            min_distance_time_s: m.min_t,
            violations: m.violations,
            tracking_windows: m.windows,
            final_tracking_error_m: m.final_error,
            qp: qp.finish(),
            topology_switches: self.schedule.switch_times().iter().filter(|&&t| t < horizon).count(),
            formation_switches: self.plan.phases().iter().skip(1).filter(|p| p.start_s < horizon).count(),
            deadlock_events: st.deadlock.events,
            wall_time_s: wall.elapsed().as_secs_f64(),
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
}

/// Receives frames and progress from a run. Both methods default to doing nothing.
pub trait Observer {
    /// A recorded sample.
    fn frame(&mut self, _frame: &Frame<'_>) {}
    /// Progress: `step` of `total`.
    fn progress(&mut self, _step: u64, _total: u64) {}
}

/// An observer that ignores everything.
pub struct NoObserver;
impl Observer for NoObserver {}

/// The largest tracking error inside one steady-state window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingWindow {
    /// Window start (s).
    pub start_s: f64,
    /// Window end (s), exclusive.
    pub end_s: f64,
    /// max over agents and samples in the window of ‖p_i − r_ip‖ (m); `null` if no sample fell in it.
    pub max_error_m: Option<f64>,
}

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
    /// Mean time per QP solve (µs).
    pub mean_solve_us: f64,
    /// Longest QP solve (µs).
    pub max_solve_us: f64,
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
    fn finish(self) -> QpReport {
        QpReport {
            solver: self.solver,
            solves: self.solves,
            active_steps: self.active,
            infeasible_steps: self.infeasible,
            failed_steps: self.failed,
            max_slack: self.max_slack,
            mean_solve_us: if self.solves > 0 { 1e6 * self.total_s / self.solves as f64 } else { 0.0 },
            max_solve_us: 1e6 * self.max_s,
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
    /// Steps simulated.
    pub steps: u64,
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
    /// Largest tracking error per steady-state window.
    pub tracking_windows: Vec<TrackingWindow>,
    /// Largest ‖p_i − r_ip‖ at the last sample (m).
    pub final_tracking_error_m: f64,
    /// QP statistics.
    pub qp: QpReport,
    /// Topology switches inside the horizon.
    pub topology_switches: usize,
    /// Formation (phase) switches inside the horizon.
    pub formation_switches: usize,
    /// Times an agent entered deadlock resolution.
    pub deadlock_events: usize,
    /// Wall-clock time of the run (s).
    pub wall_time_s: f64,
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

struct Metrics {
    grid: SpatialGrid,
    last_min: f64,
    min_d: f64,
    min_pair: (usize, usize),
    min_t: f64,
    violations: u64,
    windows: Vec<TrackingWindow>,
    final_error: f64,
}

impl Metrics {
    fn new(windows: &[[f64; 2]]) -> Self {
        Self {
            grid: SpatialGrid::new(),
            last_min: f64::INFINITY,
            min_d: f64::INFINITY,
            min_pair: (0, 0),
            min_t: 0.0,
            violations: 0,
            windows: windows.iter().map(|w| TrackingWindow { start_s: w[0], end_s: w[1], max_error_m: None }).collect(),
            final_error: 0.0,
        }
    }

    /// Records one sample. The minimum distance is exact at every size: a scan of every pair up
    /// to [`EXACT_METRICS_MAX_AGENTS`] agents; above, with a finite sensing range R, the closest
    /// pair within R from the filter's Verlet lists at R — `listed`, when the filter found it
    /// while reading them at this step, or read off the lists (refreshed here) — else [`min_pair_distance_with_grid`] on the metrics' own grid, starting from
    /// cells 1.25× the last sample's minimum (distances change little in one step, so the first
    /// round usually succeeds with few agents per cell).
    #[allow(clippy::too_many_arguments)]
    fn measure(
        &mut self,
        t: f64,
        p: &[Vec3],
        ep: &[Vec3],
        ds: f64,
        listed: Option<Option<(f64, usize, usize)>>,
        lists: &mut NeighbourLists,
        range: Option<f64>,
    ) {
        let closest = if p.len() <= EXACT_METRICS_MAX_AGENTS {
            min_pair_distance(p)
        } else {
            let near = match (listed, range) {
                (Some(found), _) => found,
                (None, Some(r)) if lists.refresh(p, r) => lists.closest_pair(p),
                _ => None,
            };
            near.or_else(|| {
                let start = if self.last_min.is_finite() { (1.25 * self.last_min).max(0.1 * ds) } else { 2.0 * ds };
                min_pair_distance_with_grid(p, start, &mut self.grid)
            })
        };
        self.last_min = closest.map_or(f64::INFINITY, |c| c.0);
        if let Some((d, i, j)) = closest {
            if d < self.min_d {
                self.min_d = d;
                self.min_pair = (i, j);
                self.min_t = t;
            }
            if d < ds - 1e-6 {
                self.violations += 1;
            }
        }
        let eps = 1e-9;
        for w in &mut self.windows {
            if t >= w.start_s - eps && t < w.end_s - eps {
                let e = ep.iter().map(|e| e.norm()).fold(0.0, f64::max);
                w.max_error_m = Some(w.max_error_m.map_or(e, |m| m.max(e)));
            }
        }
    }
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
