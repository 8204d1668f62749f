//! What a run measures at every step, from the true states alone: the closest approach of
//! every pair, the clearance to every obstacle, the floor and the ceiling, tracking errors,
//! and episodes of violation with their likely cause.
//!
//! A step n measures its hold [t_n, t_n + dt]: for a plant whose motion over a hold is the
//! double integrator's parabola under the held acceleration ([`Plant::hold_is_quadratic`]),
//! every pair's and every agent's exact minimum over the hold ([`super::hold`]), so that a pair
//! that dips below D_s between two samples is seen ([`Measured::Continuous`]); for other
//! plants, and at the last sample (no hold follows it), the sample alone
//! ([`Measured::Samples`]). Model §7.8.
//!
//! [`Plant::hold_is_quadratic`]: crate::plant::Plant::hold_is_quadratic

use super::{hold, min_pair_distance, min_pair_distance_with_grid, EXACT_METRICS_MAX_AGENTS};
use crate::safety::verlet::NeighbourLists;
use crate::safety::{Constraint, FilterStep, SafetySettings, SpatialGrid};
use crate::{Vec3, PAR_MIN_AGENTS};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Distances closer than D_s by more than this (m) count as violations; likewise clearances
/// below −this count as breaches.
pub const VIOLATION_TOL_M: f64 = 1e-6;

/// Episodes listed in a summary, per kind; the rest are only counted.
pub const MAX_LISTED_EPISODES: usize = 20;

/// How a run's distances and clearances are measured (`summary.json`'s `measured`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Measured {
    /// Over continuous time: at every step the exact minimum over its hold [t_n, t_n + dt]
    /// under the acceleration the plants integrate (the actuator's output plus the wind), the
    /// last sample as a sample. Exact for plants whose motion over a hold is
    /// p + v·τ + ½·a·τ² ([`crate::plant::Plant::hold_is_quadratic`]).
    #[serde(rename = "continuous (exact under zero-order hold)")]
    Continuous,
    /// At the samples t_n only: the plant cannot say how it moves between them.
    #[serde(rename = "samples")]
    Samples,
}

/// What the metrics measured at one step (every step, recorded or not): over the step's hold
/// [t, t + dt] when the run is measured in continuous time ([`Measured::Continuous`]), at the
/// sample t itself otherwise and at the last sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleMetrics {
    /// The step's closest approach: distance (m) and the two agents (0-based, i < j); `None`
    /// with fewer than two agents.
    pub closest: Option<(f64, usize, usize)>,
    /// When the closest approach is reached (s): t + τ*, τ* ∈ [0, dt] (t at the sample), to
    /// 1 ns.
    pub closest_time_s: f64,
    /// The closest pair at the sample t itself: distance (m) and the two agents (0-based, i < j).
    pub closest_sampled: Option<(f64, usize, usize)>,
    /// Per environment constraint, in the order of [`environment`]: the smallest clearance
    /// over agents over the step (m; negative inside) and that agent (0-based).
    pub clearance: Vec<(f64, usize)>,
    /// Largest tracking error ‖p_i − r_ip‖ over agents at the sample (m).
    pub max_error_m: f64,
    /// What the filter did at this step (nothing when it is off).
    pub filter: FilterStep,
}

/// A static constraint whose clearance the run reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvItem {
    /// What it is.
    pub what: Constraint,
    shape: EnvShape,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum EnvShape {
    Sphere { centre: Vec3, radius: f64 },
    Floor(f64),
    Ceiling(f64),
}

impl EnvItem {
    /// Clearance of a point at `p` (m): distance outside the keep-out set, negative inside.
    pub fn clearance(&self, p: Vec3) -> f64 {
        match self.shape {
            EnvShape::Sphere { centre, radius } => (p - centre).norm() - radius,
            EnvShape::Floor(z) => p.z - z,
            EnvShape::Ceiling(z) => z - p.z,
        }
    }

    /// The smallest clearance (m) of an agent at `p` (m) moving at `v` (m/s) under the held
    /// acceleration `a` (m/s²) over a hold of `dt` (s), exactly, and the earliest time after the
    /// sample (s) at which it is reached.
    /// The end of the hold is taken where the double integrator's step puts the agent
    /// ([`crate::plant::DoubleIntegrator::advance`]), so that a minimum there is the next
    /// sample's clearance to the bit.
    pub fn clearance_over_hold(&self, p: Vec3, v: Vec3, a: Vec3, dt: f64) -> (f64, f64) {
        let end = self.clearance(p + (v * dt + a * (0.5 * dt * dt)));
        match self.shape {
            EnvShape::Sphere { centre, radius } => {
                let r = radius;
                let (d2, tau) = hold::min_sq_over_hold_ending(p - centre, v, a * 0.5, dt, (end + r) * (end + r));
                // At the end itself, the sample's own value (squaring and a root could round).
                if tau == dt {
                    (end, tau)
                } else {
                    (d2.sqrt() - r, tau)
                }
            }
            EnvShape::Floor(z) => hold::lowest_over_hold_ending(p.z - z, v.z, a.z, dt, end),
            EnvShape::Ceiling(z) => hold::lowest_over_hold_ending(z - p.z, -v.z, -a.z, dt, end),
        }
    }

    /// ψ₁ = ḣ + γh of the second-order barrier of this constraint for an agent at `p` (m)
    /// moving at `v` (m/s): h = ‖p − c‖² − r² for a sphere, the signed height for a floor or
    /// ceiling, with γ the hold rate γ_h (model §7.1). The barrier keeps h ≥ 0 from a state with
    /// ψ₁ ≥ 0 while its rows hold.
    pub fn psi1(&self, p: Vec3, v: Vec3, gamma: f64) -> f64 {
        match self.shape {
            EnvShape::Sphere { centre, radius } => {
                let d = p - centre;
                2.0 * d.dot(&v) + gamma * (d.norm_squared() - radius * radius)
            }
            EnvShape::Floor(z) => v.z + gamma * (p.z - z),
            EnvShape::Ceiling(z) => -v.z + gamma * (z - p.z),
        }
    }
}

/// The obstacles (in order), the floor and the ceiling of `safety`, as the run reports them.
pub fn environment(safety: &SafetySettings) -> Vec<EnvItem> {
    let mut out: Vec<EnvItem> = safety
        .obstacles
        .iter()
        .enumerate()
        .map(|(k, o)| EnvItem {
            what: Constraint::Obstacle { index: k },
            shape: EnvShape::Sphere { centre: Vec3::from(o.centre), radius: o.radius },
        })
        .collect();
    if let Some(z) = safety.altitude_min_m {
        out.push(EnvItem { what: Constraint::Floor, shape: EnvShape::Floor(z) });
    }
    if let Some(z) = safety.altitude_max_m {
        out.push(EnvItem { what: Constraint::Ceiling, shape: EnvShape::Ceiling(z) });
    }
    out
}

/// Why an episode of violation happened, as far as the run can tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ViolationCause {
    /// The safety filter was off.
    FilterOff,
    /// A QP of an agent involved (any agent, with the centralized filter) was infeasible and
    /// relaxed, or failed, during the episode or in the lookback before it.
    InfeasibleQp,
    /// No QP was relaxed, the sensing range is finite and no sensing-speed cap holds the
    /// agents (the limit is off, or the range is too short for any speed at this step): a pair
    /// was first sensed closing too fast for its barrier (see
    /// [`SafetySettings::sensing_speed_cap`]).
    SensedTooLate,
    /// No QP was relaxed, and the world perturbs what the filter assumes (model §9):
    /// measurement noise, wind, the actuators' lag or saturation, or an agent that dropped out
    /// and no longer filters. The barrier's guarantee is for exact states and inputs; the
    /// robust margin (`safety.robust`) covers bounded errors and disturbances only as far as
    /// its bounds hold.
    Perturbed,
    /// No QP was relaxed under the backup barrier, whose rows are first-order conditions at
    /// the samples: between them a pair (or an agent and an obstacle) can drift below the
    /// keep-out distance by a small amount (measured below 1 % of D_s in the random-scenario
    /// tests; see [`crate::safety::backup`]). Never attributed with any other barrier.
    HoldDrift,
    /// None of the above, and the run diverged later: its closed loop was unstable (see
    /// [`crate::sim::Divergence`]), and sample-and-hold rows do not hold between samples of a
    /// state growing without bound.
    Diverging,
    /// None of the above: a defect of skein, or a configuration outside its guarantees
    /// (initial states, sample-and-hold at extreme speeds). Please report it.
    Unexplained,
}

/// A maximal run of consecutive steps in violation (a pair closer than D_s, or an agent inside
/// an obstacle, below the floor or above the ceiling, at some time of the step: see
/// [`SampleMetrics`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Time of the first step in violation, t_n (s); its hold is [t_n, t_n + dt].
    pub start_s: f64,
    /// Time of the last step in violation (s).
    pub end_s: f64,
    /// Steps in violation.
    pub steps: u64,
    /// The worst value over the episode: the smallest distance (pairs) or clearance
    /// (negative: the depth inside) (m), over continuous time when the run is so measured.
    pub worst_m: f64,
    /// When it was reached (s): t_n + τ*, inside the step's hold.
    pub worst_time_s: f64,
    /// The agents then (1-based): the pair, or the one agent.
    pub agents: Vec<usize>,
    /// The likely cause.
    pub cause: ViolationCause,
    /// The last infeasible or failed step of an agent involved within the lookback or the
    /// episode (s), if any.
    pub last_infeasible_s: Option<f64>,
}

/// Tracks episodes of one kind (pairs, or one environment constraint).
#[derive(Debug, Clone, Default)]
struct Episodes {
    open: Option<Episode>,
    listed: Vec<Episode>,
    count: usize,
    /// Steps in violation over the run.
    steps: u64,
}

/// How the run attributes episodes to infeasible steps.
#[derive(Debug, Clone, Copy)]
struct Attribution {
    cbf: bool,
    /// Whether the centralized filter ran (its QP is joint: a relaxation involves everyone).
    joint: bool,
    /// How far before an episode an infeasible step still counts (s).
    lookback_s: f64,
    /// A finite sensing range with the sensing-speed limit off.
    sensing_unlimited_speed: bool,
    /// The backup barrier is in use.
    backup: bool,
    /// The world perturbs what the filter assumes.
    perturbed: bool,
}

/// Per-agent times of the last relaxed QP.
#[derive(Debug, Clone)]
struct Relaxations {
    agent: Vec<f64>,
    any: f64,
}

impl Relaxations {
    fn last(&self, agents: &[usize], joint: bool) -> f64 {
        if joint {
            self.any
        } else {
            agents.iter().map(|&a| self.agent[a]).fold(f64::NEG_INFINITY, f64::max)
        }
    }
}

impl Episodes {
    /// One step at `t` (s): `worst` (distance or clearance, reached at `worst_t`) for `agents`
    /// (0-based), in violation or not; an infeasible step of those agents counts from `since`
    /// (s) on, or from the episode's start less the lookback if that is earlier.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        t: f64,
        violating: bool,
        (worst, worst_t): (f64, f64),
        agents: &[usize],
        since: f64,
        at: &Attribution,
        rx: &Relaxations,
    ) {
        if !violating {
            self.close();
            return;
        }
        self.steps += 1;
        let ep = self.open.get_or_insert_with(|| Episode {
            start_s: t,
            end_s: t,
            steps: 0,
            worst_m: f64::INFINITY,
            worst_time_s: worst_t,
            agents: Vec::new(),
            cause: ViolationCause::Unexplained,
            last_infeasible_s: None,
        });
        ep.end_s = t;
        ep.steps += 1;
        if worst < ep.worst_m {
            ep.worst_m = worst;
            ep.worst_time_s = worst_t;
            ep.agents = agents.iter().map(|a| a + 1).collect();
        }
        let last = rx.last(agents, at.joint);
        if last >= (ep.start_s - at.lookback_s).min(since) {
            ep.last_infeasible_s = Some(ep.last_infeasible_s.map_or(last, |x: f64| x.max(last)));
        }
        ep.cause = if !at.cbf {
            ViolationCause::FilterOff
        } else if ep.last_infeasible_s.is_some() {
            ViolationCause::InfeasibleQp
        } else if at.sensing_unlimited_speed {
            ViolationCause::SensedTooLate
        } else if at.perturbed {
            ViolationCause::Perturbed
        } else if at.backup {
            ViolationCause::HoldDrift
        } else {
            ViolationCause::Unexplained
        };
    }

    fn close(&mut self) {
        if let Some(ep) = self.open.take() {
            self.push(ep);
        }
    }

    fn push(&mut self, ep: Episode) {
        {
            self.count += 1;
            if self.listed.len() < MAX_LISTED_EPISODES {
                self.listed.push(ep);
            }
        }
    }
}

/// What happened at one environment constraint over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvironmentReport {
    /// The constraint.
    pub constraint: Constraint,
    /// The smallest clearance over agents and the run (m; negative: the deepest penetration),
    /// over continuous time when the run is so measured ([`Measured`]); `null` if nothing was
    /// measured.
    pub min_clearance_m: Option<f64>,
    /// The agent (1-based) of it.
    pub agent: usize,
    /// When (s): t_n + τ*, inside a step's hold.
    pub time_s: f64,
    /// The smallest clearance at the samples alone (m), for comparison: it can only be larger
    /// than `min_clearance_m`; `null` if nothing was measured.
    pub min_clearance_sampled_m: Option<f64>,
    /// The deepest penetration (m), 0 when there was none.
    pub max_depth_m: f64,
    /// Steps at which some agent was inside by more than [`VIOLATION_TOL_M`] at some time of
    /// the step.
    pub breach_steps: u64,
    /// Episodes of breach (the first [`MAX_LISTED_EPISODES`]).
    pub episodes: Vec<Episode>,
    /// How many episodes there were.
    pub episode_count: usize,
}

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

#[derive(Clone)]
pub(super) struct Metrics {
    grid: SpatialGrid,
    /// With the Verlet lists, per agent i a lower bound on min_{j>i} ‖p_i − p_j‖ when it was
    /// taken, plus `drift` then (m): less the present `drift`, a bound now. Agents whose bound
    /// exceeds a hold's search radius are not read. Empty when the last step did not keep them.
    far: Vec<f64>,
    /// How much closer than their bounds pairs can have come since: twice the reach of every
    /// hold since the bounds were taken (m).
    drift: f64,
    /// Whether the last step kept the bounds (searched its hold through the lists).
    far_kept: bool,
    /// Scratch: the agents whose lists a hold's search reads, and what each gave.
    rows: Vec<u32>,
    row_out: Vec<(Option<PairMin>, f64)>,
    /// Scratch for the grid search over sub-intervals of a hold: positions and velocities.
    sub_p: Vec<Vec3>,
    sub_v: Vec<Vec3>,
    last_min: f64,
    /// How distances are measured.
    pub mode: Measured,
    /// The closest approach over the run (m), its pair (0-based) and when (s).
    pub min_d: f64,
    pub min_pair: (usize, usize),
    pub min_t: f64,
    /// The closest pair over the samples alone (m), its pair (0-based) and when (s).
    pub sampled_min_d: f64,
    pub sampled_min_pair: (usize, usize),
    pub sampled_min_t: f64,
    pub windows: Vec<TrackingWindow>,
    /// The last step's measurements.
    pub sample: SampleMetrics,
    ds: f64,
    env: Vec<EnvItem>,
    env_min: Vec<(f64, usize, f64)>,
    env_min_sampled: Vec<f64>,
    env_episodes: Vec<Episodes>,
    pairs: Episodes,
    attribution: Attribution,
    relaxed: Relaxations,
    any_measured: bool,
    /// Per environment constraint and agent (k·N + i): since when ψ₁ < 0, if it is.
    env_lost: Vec<Option<f64>>,
    /// The hold rate γ_h of ψ₁ = ḣ + γ_h·h (1/s).
    gamma: f64,
    dt: f64,
}

/// A pair's minimum over a hold: squared distance f (m²), the pair (i < j) and τ* (s). Pairs
/// compare by (f, i, j), so that every search order gives the brute-force scan's answer.
#[derive(Debug, Clone, Copy)]
struct PairMin {
    f: f64,
    i: usize,
    j: usize,
    tau: f64,
}

impl PairMin {
    fn min(self, o: PairMin) -> PairMin {
        if (o.f, o.i, o.j) < (self.f, self.i, self.j) {
            o
        } else {
            self
        }
    }
    fn pick(a: Option<PairMin>, b: Option<PairMin>) -> Option<PairMin> {
        match (a, b) {
            (Some(x), Some(y)) => Some(x.min(y)),
            (x, None) => x,
            (None, y) => y,
        }
    }
}

/// One hold of the swarm: the samples' positions (m) and velocities (m/s), the accelerations
/// held over it (m/s²), its length (s), and the distance (m) a pair must be able to come
/// within to be solved exactly.
struct HoldScan<'a> {
    p: &'a [Vec3],
    v: &'a [Vec3],
    a: &'a [Vec3],
    dt: f64,
    bound: f64,
}

impl HoldScan<'_> {
    /// Pair (i, j)'s exact minimum over the hold, unless its lower bound
    /// ‖Δp‖ − ‖Δv‖·dt − ½‖Δa‖·dt² (the triangle inequality on Δp(τ)) exceeds the bound.
    #[inline]
    fn pair(&self, i: usize, j: usize) -> Option<PairMin> {
        let (dp, dv, da) = (self.p[i] - self.p[j], self.v[i] - self.v[j], self.a[i] - self.a[j]);
        let dt = self.dt;
        let reach = dv.norm() * dt + 0.5 * da.norm() * dt * dt;
        let lim = self.bound + reach;
        if dp.norm_squared() > lim * lim {
            return None;
        }
        Some(self.solve(i, j))
    }

    /// Pair (i, j)'s exact minimum over the hold.
    #[inline]
    fn solve(&self, i: usize, j: usize) -> PairMin {
        let (dp, dv, da) = (self.p[i] - self.p[j], self.v[i] - self.v[j], self.a[i] - self.a[j]);
        let (f, tau) = hold::min_sq_over_hold_ending(dp, dv, da * 0.5, self.dt, self.end(i, j));
        PairMin { f, i, j, tau }
    }

    /// The pair's squared distance at the next sample, as the plants' step computes it
    /// ([`crate::plant::DoubleIntegrator::advance`]) and the next step's metrics will (m²).
    #[inline]
    fn end(&self, i: usize, j: usize) -> f64 {
        let dt = self.dt;
        let at = |k: usize| self.p[k] + (self.v[k] * dt + self.a[k] * (0.5 * dt * dt));
        (at(i) - at(j)).norm_squared()
    }
}

/// A bound on how far any agent moves relative to a common frame over a hold of `dt` (s)
/// (m): ‖h_v‖·dt + ½‖h_a‖·dt², h_v and h_a the half-diagonals of the bounding boxes of the
/// velocities and the accelerations, so that ‖v_i − c_v‖ ≤ ‖h_v‖ and ‖a_i − c_a‖ ≤ ‖h_a‖ for
/// every agent (c the boxes' centres). A swarm that moves together has a small reach; a
/// pair's relative displacement over the hold is at most twice it. One pass, no root per agent.
fn swarm_reach(v: &[Vec3], a: &[Vec3], dt: f64) -> f64 {
    // Per axis: lower and upper ends of v, then of a (plain compares: a NaN makes the box
    // empty, and the result not finite).
    let (mut lo, mut hi) = ([f64::INFINITY; 6], [f64::NEG_INFINITY; 6]);
    for (vi, ai) in v.iter().zip(a) {
        let x = [vi.x, vi.y, vi.z, ai.x, ai.y, ai.z];
        for k in 0..6 {
            lo[k] = if x[k] < lo[k] { x[k] } else { lo[k] };
            hi[k] = if x[k] > hi[k] { x[k] } else { hi[k] };
        }
    }
    let half = |k: usize| Vec3::new(hi[k] - lo[k], hi[k + 1] - lo[k + 1], hi[k + 2] - lo[k + 2]).norm() * 0.5;
    let r = half(0) * dt + 0.5 * half(3) * dt * dt;
    // Empty or not finite: unbounded.
    if r.is_finite() {
        r
    } else {
        f64::INFINITY
    }
}

/// The time τ (s) into the hold of the step at `t` (s), to 1 ns (binary noise dropped: the
/// end of the hold at t = 0.07 reads 0.08, not 0.08000000000000002); `t` itself at τ = 0.
fn inside(t: f64, tau: f64) -> f64 {
    if tau > 0.0 {
        crate::tidy(t + tau)
    } else {
        t
    }
}

/// Agents per rayon task in the searches: a pair test is a few nanoseconds.
const PAR_CHUNK: usize = 512;

/// Lists read on one thread below this many (the pool's overhead would exceed the work), and
/// lists per rayon task above: reading one is some 150 ns in a crowd.
const PAR_MIN_ROWS: usize = 128;
const PAR_ROWS_CHUNK: usize = 64;

/// Past this drift (m) the lists' per-agent bounds are taken again, before rounding in their
/// running sum could matter.
const MAX_DRIFT_M: f64 = 1e3;

/// Sub-intervals of a hold searched apart at most: past this, cells grow with the reach.
const MAX_SUB_INTERVALS: usize = 16;

impl Metrics {
    /// Metrics for `n` agents at step `dt` (s), measured as `mode` says; `perturbed` when the
    /// world perturbs what the filter assumes (for the causes of violations).
    pub fn new(
        windows: &[[f64; 2]],
        safety: &SafetySettings,
        cbf: bool,
        (n, dt): (usize, f64),
        perturbed: bool,
        mode: Measured,
    ) -> Self {
        let env = environment(safety);
        let env_len = env.len();
        // The range has no speed cap: turned off, or too short for any speed at this step.
        let sensing_unlimited_speed =
            safety.sensing_range_m.is_some() && (!safety.sensing_speed_limit || safety.sensing_speed_cap(dt).is_none());
        Self {
            grid: SpatialGrid::new(),
            far: Vec::new(),
            drift: 0.0,
            far_kept: false,
            rows: Vec::new(),
            row_out: Vec::new(),
            sub_p: Vec::new(),
            sub_v: Vec::new(),
            last_min: f64::INFINITY,
            mode,
            min_d: f64::INFINITY,
            min_pair: (0, 0),
            min_t: 0.0,
            sampled_min_d: f64::INFINITY,
            sampled_min_pair: (0, 0),
            sampled_min_t: 0.0,
            windows: windows.iter().map(|w| TrackingWindow { start_s: w[0], end_s: w[1], max_error_m: None }).collect(),
            sample: SampleMetrics { clearance: vec![(f64::INFINITY, 0); env.len()], ..SampleMetrics::default() },
            ds: safety.safety_distance_m,
            env_min: vec![(f64::INFINITY, 0, 0.0); env.len()],
            env_min_sampled: vec![f64::INFINITY; env.len()],
            env_episodes: vec![Episodes::default(); env.len()],
            env,
            pairs: Episodes::default(),
            attribution: Attribution {
                cbf,
                joint: safety.mode == crate::safety::FilterMode::Centralized,
                lookback_s: (5.0 / safety.gamma).max(2.0),
                sensing_unlimited_speed,
                backup: safety.barrier().may_drift_between_samples(),
                perturbed,
            },
            relaxed: Relaxations { agent: vec![f64::NEG_INFINITY; n], any: f64::NEG_INFINITY },
            any_measured: false,
            env_lost: vec![None; env_len * n],
            // The safe set the filter keeps is that of the hold rate (model §7.1).
            gamma: safety.hold_rate(dt),
            dt,
        }
    }

    /// Notes that agent `i`'s QP was relaxed (or failed) at `t`.
    pub fn relaxed(&mut self, i: usize, t: f64) {
        self.relaxed.agent[i] = t;
        self.relaxed.any = t;
    }

    /// Whether any sample was measured.
    pub fn measured(&self) -> bool {
        self.any_measured
    }

    /// Measures step t: the sample at t, and with `held` — the accelerations every plant
    /// integrates over the hold that follows (m/s²), in a run measured in continuous time — the
    /// exact minima over that hold.
    ///
    /// The closest pair at the sample is exact at every size: a scan of every pair up to
    /// [`EXACT_METRICS_MAX_AGENTS`] agents; above, with a finite sensing range R, the closest
    /// pair within R from the filter's Verlet lists at R — `listed`, when the filter found it
    /// while reading them at this step, or read off the lists (refreshed here) — else
    /// [`min_pair_distance_with_grid`] on the metrics' own grid, starting from cells 1.25× the
    /// last sample's minimum (distances change little in one step, so the first round usually
    /// succeeds with few agents per cell). Over the hold, see [`Self::closest_over_hold`].
    #[allow(clippy::too_many_arguments)]
    pub fn measure(
        &mut self,
        t: f64,
        p: &[Vec3],
        v: &[Vec3],
        held: Option<&[Vec3]>,
        ep: &[Vec3],
        listed: Option<Option<(f64, usize, usize)>>,
        lists: &mut NeighbourLists,
        range: Option<f64>,
        filter: FilterStep,
    ) {
        self.any_measured = true;
        let far_kept = std::mem::replace(&mut self.far_kept, false);
        let ds = self.ds;
        let held = held.filter(|_| self.mode == Measured::Continuous);
        let (mut grid_fresh, mut lists_ready) = (false, false);
        let sampled = if p.len() <= EXACT_METRICS_MAX_AGENTS {
            min_pair_distance(p)
        } else {
            let near = match (listed, range) {
                (Some(found), r) => {
                    // The filter's stage read the lists, valid at these very positions.
                    lists_ready = held.is_some() && r.is_some();
                    found
                }
                (None, Some(r)) if lists.refresh(p, r) => {
                    lists_ready = true;
                    lists.closest_pair(p)
                }
                _ => None,
            };
            near.or_else(|| {
                let start = if self.last_min.is_finite() { (1.25 * self.last_min).max(0.1 * ds) } else { 2.0 * ds };
                let found = min_pair_distance_with_grid(p, start, &mut self.grid);
                grid_fresh = self.grid.is_built();
                found
            })
        };
        self.last_min = sampled.map_or(f64::INFINITY, |c| c.0);
        let closest = match (sampled, held) {
            (Some(seed), Some(a)) => {
                let lists = lists_ready.then_some(&*lists);
                Some(self.closest_over_hold(p, v, a, seed, (lists, far_kept), grid_fresh))
            }
            (s, _) => s.map(|(d, i, j)| PairMin { f: d, i, j, tau: 0.0 }),
        };
        // `f` is the distance from here on.
        let closest = closest.map(|c| if held.is_some() { PairMin { f: c.f.sqrt(), ..c } } else { c });
        if let Some((d, i, j)) = sampled {
            if d < self.sampled_min_d {
                (self.sampled_min_d, self.sampled_min_pair, self.sampled_min_t) = (d, (i, j), t);
            }
        }
        let (at, rx) = (self.attribution, &self.relaxed);
        match closest {
            Some(c) => {
                let when = inside(t, c.tau);
                if c.f < self.min_d {
                    (self.min_d, self.min_pair, self.min_t) = (c.f, (c.i, c.j), when);
                }
                self.pairs.step(t, c.f < ds - VIOLATION_TOL_M, (c.f, when), &[c.i, c.j], f64::INFINITY, &at, rx);
            }
            None => self.pairs.step(t, false, (f64::INFINITY, t), &[], f64::INFINITY, &at, rx),
        }
        let n = p.len();
        let dt = self.dt;
        for (k, item) in self.env.iter().enumerate() {
            let (mut worst, mut agent, mut tau_w) = (f64::INFINITY, 0, 0.0);
            let mut sampled_worst = f64::INFINITY;
            for (i, q) in p.iter().enumerate() {
                let c = item.clearance(*q);
                sampled_worst = sampled_worst.min(c);
                let (c_hold, tau) = match held {
                    // A sphere is solved exactly only for an agent that could come below the
                    // worst so far within its reach over the hold.
                    Some(a) if matches!(item.shape, EnvShape::Sphere { .. }) => {
                        let reach = v[i].norm() * dt + 0.5 * a[i].norm() * dt * dt;
                        if c - reach <= worst + 1e-9 * (1.0 + worst.abs()) {
                            item.clearance_over_hold(*q, v[i], a[i], dt)
                        } else {
                            (c, 0.0)
                        }
                    }
                    Some(a) => item.clearance_over_hold(*q, v[i], a[i], dt),
                    None => (c, 0.0),
                };
                if c_hold < worst {
                    (worst, agent, tau_w) = (c_hold, i, tau);
                }
                // When this agent's barrier precondition ψ₁ = ḣ + γh ≥ 0 for the constraint was
                // last lost: a breach later is owed to whatever lost it then.
                let lost = &mut self.env_lost[k * n + i];
                if item.psi1(*q, v[i], self.gamma) < 0.0 {
                    lost.get_or_insert(t);
                } else {
                    *lost = None;
                }
            }
            self.sample.clearance[k] = (worst, agent);
            if worst < self.env_min[k].0 {
                self.env_min[k] = (worst, agent, inside(t, tau_w));
            }
            self.env_min_sampled[k] = self.env_min_sampled[k].min(sampled_worst);
            let since = self.env_lost[k * n + agent].map_or(f64::INFINITY, |t0| t0 - 2.0 * self.dt);
            self.env_episodes[k].step(t, worst < -VIOLATION_TOL_M, (worst, inside(t, tau_w)), &[agent], since, &at, rx);
        }
        let e = ep.iter().map(|e| e.norm()).fold(0.0, f64::max);
        let eps = 1e-9;
        for w in &mut self.windows {
            if t >= w.start_s - eps && t < w.end_s - eps {
                w.max_error_m = Some(w.max_error_m.map_or(e, |m| m.max(e)));
            }
        }
        self.sample.closest = closest.map(|c| (c.f, c.i, c.j));
        self.sample.closest_time_s = closest.map_or(t, |c| inside(t, c.tau));
        self.sample.closest_sampled = sampled;
        self.sample.max_error_m = e;
        self.sample.filter = filter;
    }

    /// The closest approach over the hold after the sample (squared distance m², pair, τ*),
    /// exactly: the lexicographic minimum of (f, i, j) over every pair, as a scan of every pair
    /// with [`hold::min_sq_over_hold`] gives it. `seed` is the closest pair at the sample; its
    /// minimum over the hold m₀ bounds the answer, so only pairs whose lower bound
    /// ‖Δp‖ − ‖Δv‖·dt − ½‖Δa‖·dt² reaches m₀ are solved, and only pairs within
    /// ρ = m₀ + 2·[`swarm_reach`] at the sample are looked at: every pair up to
    /// [`EXACT_METRICS_MAX_AGENTS`] agents; above, the Verlet lists (`lists`, valid at `p`) when
    /// ρ is within their radius — skipping each agent whose bound on its distance to the agents
    /// above it, taken when its list was last read and lowered by twice each hold's reach since
    /// (kept from the last step if `far_kept`), exceeds ρ — else a spatial grid of cells ρ (the
    /// one the sample's search left, if `grid_fresh` and large enough). When the reach is large against m₀ the grid
    /// search cuts the hold into up to [`MAX_SUB_INTERVALS`] pieces, each searched from its
    /// start with its own smaller reach, so that cells stay near the agents' spacing. O(N) per
    /// step at bounded density and speed.
    fn closest_over_hold(
        &mut self,
        p: &[Vec3],
        v: &[Vec3],
        a: &[Vec3],
        (_, si, sj): (f64, usize, usize),
        (lists, far_kept): (Option<&NeighbourLists>, bool),
        grid_fresh: bool,
    ) -> PairMin {
        let (n, dt) = (p.len(), self.dt);
        let mut scan = HoldScan { p, v, a, dt, bound: f64::INFINITY };
        let first = scan.solve(si, sj);
        let m0 = first.f.sqrt();
        // A margin far above rounding, so that no pair tied with m₀ is left out.
        let margin = 1e-9 * (1.0 + m0);
        scan.bound = m0 + margin;
        let all_pairs = |scan: &HoldScan<'_>| {
            let row = |i: usize| (i + 1..n).filter_map(|j| scan.pair(i, j)).reduce(PairMin::min);
            if n >= PAR_MIN_AGENTS {
                (0..n).into_par_iter().map(row).reduce(|| None, PairMin::pick)
            } else {
                (0..n).map(row).fold(None, PairMin::pick)
            }
        };
        if n <= EXACT_METRICS_MAX_AGENTS {
            return first.min(all_pairs(&scan).unwrap_or(first));
        }
        let reach = swarm_reach(v, a, dt);
        let radius = |reach: f64| (m0 + 2.0 * reach) * (1.0 + 1e-12) + margin;
        if !radius(reach).is_finite() {
            // Inputs too large to bound (beyond ~1e150): every pair.
            return first.min(all_pairs(&scan).unwrap_or(first));
        }
        let found = match lists {
            Some(lists) if radius(reach) <= lists.radius() => {
                let rho = radius(reach);
                // The bounds hold only if every hold since they were taken is in the drift.
                if !far_kept || self.far.len() != n || self.drift > MAX_DRIFT_M {
                    (self.far, self.drift) = (vec![f64::NEG_INFINITY; n], 0.0);
                }
                let (drift, listed) = (self.drift, lists.radius());
                // Only agents with something above them possibly within ρ have their lists read.
                let mut rows = std::mem::take(&mut self.rows);
                rows.clear();
                rows.extend((0..n).filter(|&i| self.far[i] - drift <= rho).map(|i| i as u32));
                // Agent i's best pair, and its new bound (agents off its valid list are farther
                // than the list's radius).
                let row = |&i: &u32| {
                    let i = i as usize;
                    let list = lists.candidates(i);
                    // Lists are increasing: the j > i are a suffix.
                    let after = list.partition_point(|&j| j as usize <= i);
                    let (mut nearest2, mut best) = (f64::INFINITY, None);
                    for j in list[after..].iter().map(|&j| j as usize) {
                        let d2 = (p[i] - p[j]).norm_squared();
                        nearest2 = nearest2.min(d2);
                        if d2 <= rho * rho {
                            best = PairMin::pick(best, scan.pair(i, j));
                        }
                    }
                    (best, nearest2.sqrt().min(listed) + drift)
                };
                let mut found = None;
                if rows.len() >= PAR_MIN_ROWS {
                    let mut out = std::mem::take(&mut self.row_out);
                    rows.par_iter().with_min_len(PAR_ROWS_CHUNK).map(row).collect_into_vec(&mut out);
                    for (&i, &(best, far)) in rows.iter().zip(&out) {
                        self.far[i as usize] = far;
                        found = PairMin::pick(found, best);
                    }
                    self.row_out = out;
                } else {
                    for i in &rows {
                        let (best, far) = row(i);
                        self.far[*i as usize] = far;
                        found = PairMin::pick(found, best);
                    }
                }
                self.rows = rows;
                // By the next sample no pair is closer by more than twice the reach.
                self.drift += 2.0 * reach;
                self.far_kept = true;
                found
            }
            _ => {
                let pieces =
                    ((2.0 * reach) / m0.max(0.1 * self.ds)).ceil().clamp(1.0, MAX_SUB_INTERVALS as f64) as usize;
                let mut best = None;
                for s in 0..pieces {
                    let (t0, len) = (dt * s as f64 / pieces as f64, dt / pieces as f64);
                    // The piece's start: positions and velocities there, and its own reach.
                    let (q, rho) = if s == 0 {
                        (p, radius(swarm_reach(v, a, len)))
                    } else {
                        self.sub_p.clear();
                        self.sub_v.clear();
                        self.sub_p.extend(p.iter().zip(v).zip(a).map(|((p, v), a)| p + v * t0 + a * (0.5 * t0 * t0)));
                        self.sub_v.extend(v.iter().zip(a).map(|(v, a)| v + a * t0));
                        (&self.sub_p[..], radius(swarm_reach(&self.sub_v, a, len)))
                    };
                    let reuse = s == 0 && grid_fresh && self.grid.cell_size() >= rho;
                    if !reuse && !self.grid.build(q, rho) {
                        return first.min(all_pairs(&scan).unwrap_or(first));
                    }
                    let (grid, rho2) = (&self.grid, rho * rho);
                    let row = |i: usize| {
                        let mut best: Option<PairMin> = None;
                        grid.for_each_candidate(i, |j, qj| {
                            if j > i && (q[i] - qj).norm_squared() <= rho2 {
                                best = PairMin::pick(best, scan.pair(i, j));
                            }
                        });
                        best
                    };
                    let here = if n >= PAR_MIN_AGENTS {
                        (0..n).into_par_iter().with_min_len(PAR_CHUNK).map(row).reduce(|| None, PairMin::pick)
                    } else {
                        (0..n).map(row).fold(None, PairMin::pick)
                    };
                    best = PairMin::pick(best, here);
                }
                best
            }
        };
        first.min(found.unwrap_or(first))
    }

    /// Closes open episodes; returns (pair violation steps, listed pair episodes, their count,
    /// environment reports, tracking windows). In a run that `diverged`, episodes with no other
    /// cause are put down to the divergence.
    pub fn finish(mut self, diverged: bool) -> (u64, Vec<Episode>, usize, Vec<EnvironmentReport>, Vec<TrackingWindow>) {
        self.pairs.close();
        if diverged {
            let blame = |eps: &mut Episodes| {
                for e in &mut eps.listed {
                    if e.cause == ViolationCause::Unexplained {
                        e.cause = ViolationCause::Diverging;
                    }
                }
            };
            blame(&mut self.pairs);
            self.env_episodes.iter_mut().for_each(|e| {
                e.close();
                blame(e)
            });
        }
        let env = self
            .env
            .iter()
            .zip(self.env_min)
            .zip(self.env_min_sampled)
            .zip(self.env_episodes)
            .map(|(((item, (c, agent, time_s)), sampled), mut eps)| {
                eps.close();
                EnvironmentReport {
                    constraint: item.what,
                    min_clearance_m: c.is_finite().then_some(c),
                    agent: agent + 1,
                    time_s,
                    min_clearance_sampled_m: sampled.is_finite().then_some(sampled),
                    max_depth_m: if c.is_finite() { (-c).max(0.0) } else { 0.0 },
                    breach_steps: eps.steps,
                    episodes: eps.listed,
                    episode_count: eps.count,
                }
            })
            .collect();
        (self.pairs.steps, self.pairs.listed, self.pairs.count, env, self.windows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::Obstacle;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A swarm of `n` agents in a box holding about one agent per `spacing`³, with velocities
    /// of scale `sv` (a common drift `drift` added) and accelerations of scale `sa`.
    fn swarm(rng: &mut ChaCha8Rng, n: usize, spacing: f64, sv: f64, sa: f64, drift: Vec3) -> [Vec<Vec3>; 3] {
        let side = spacing * (n as f64).cbrt();
        let mut r = |s: f64| {
            if s == 0.0 {
                return Vec3::zeros();
            }
            Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s))
        };
        let p = (0..n).map(|_| r(side)).collect();
        let v = (0..n).map(|_| r(sv) + drift).collect();
        let a = (0..n).map(|_| r(sa)).collect();
        [p, v, a]
    }

    /// The closest approach over the hold by brute force: every pair, the routine of
    /// [`hold::min_sq_over_hold`], the lexicographic minimum of (d², i, j).
    fn brute(p: &[Vec3], v: &[Vec3], a: &[Vec3], dt: f64) -> (f64, usize, usize, f64) {
        let mut best = (f64::INFINITY, 0, 0, 0.0);
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let end = |k: usize| p[k] + (v[k] * dt + a[k] * (0.5 * dt * dt));
                let (f, tau) = hold::min_sq_over_hold_ending(
                    p[i] - p[j],
                    v[i] - v[j],
                    (a[i] - a[j]) * 0.5,
                    dt,
                    (end(i) - end(j)).norm_squared(),
                );
                if (f, i, j) < (best.0, best.1, best.2) {
                    best = (f, i, j, tau);
                }
            }
        }
        (best.0.sqrt(), best.1, best.2, best.3)
    }

    fn metrics(safety: &SafetySettings, n: usize, dt: f64) -> Metrics {
        Metrics::new(&[], safety, false, (n, dt), false, Measured::Continuous)
    }

    /// Every search path of the metrics — the scan of every pair (≤ 64 agents), the Verlet
    /// lists, the grid, the grid over sub-intervals of a fast hold — gives exactly the
    /// brute-force closest approach: distance, pair and τ*, bit for bit (the end of the hold
    /// taken from the agents' next positions, as the next sample has it). Swarms dense and
    /// sparse, slow and fast, drifting together, with and without a sensing range; and the
    /// step's sample is the closest pair at the sample.
    #[test]
    fn closest_approach_over_the_hold_equals_brute_force_on_every_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(2025);
        let safety = SafetySettings::default();
        for case in 0..48 {
            let n = [12, 64, 65, 300, 900][case % 5];
            let (sv, sa) = [(0.5, 2.0), (5.0, 50.0), (60.0, 500.0), (0.0, 0.0)][(case / 5) % 4];
            let spacing = [2.2, 6.0][case % 2];
            let drift = if case % 3 == 0 { Vec3::new(40.0, -10.0, 3.0) } else { Vec3::zeros() };
            let dt = [0.01, 0.05][(case / 2) % 2];
            let [p, v, a] = swarm(&mut rng, n, spacing, sv, sa, drift);
            let want = brute(&p, &v, &a, dt);
            for range in [None, Some(4.0), Some(12.0)] {
                let mut m = metrics(&safety, n, dt);
                let mut lists = NeighbourLists::new();
                let t = 1.5;
                m.measure(t, &p, &v, Some(&a), &vec![Vec3::zeros(); n], None, &mut lists, range, FilterStep::default());
                let got = m.sample.closest.unwrap();
                assert_eq!(
                    (got.0.to_bits(), got.1, got.2),
                    (want.0.to_bits(), want.1, want.2),
                    "case {case} {range:?}"
                );
                assert_eq!(m.sample.closest_time_s, inside(t, want.3), "case {case} {range:?}");
                assert_eq!(m.sample.closest_sampled, min_pair_distance(&p), "case {case}");
                assert!(got.0 <= m.sample.closest_sampled.unwrap().0);
                // Without the hold (the last sample), the sample itself.
                m.measure(t, &p, &v, None, &vec![Vec3::zeros(); n], None, &mut lists, range, FilterStep::default());
                assert_eq!(m.sample.closest, min_pair_distance(&p));
                assert_eq!(m.sample.closest_time_s, t);
            }
        }
    }

    /// Step after step through the Verlet lists, where agents whose bound on their distance to
    /// the agents above them is carried from step to step are not read: every step's closest
    /// approach is still the brute-force one, as the swarm moves, crowds, and a step measured
    /// at its sample alone (which drops the bounds) comes between.
    #[test]
    fn closest_approach_stays_exact_along_a_flight() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let safety = SafetySettings::default();
        for case in 0..6 {
            let n = [300, 700][case % 2];
            let dt = [0.01, 0.05][(case / 2) % 2];
            let [mut p, mut v, _] = swarm(&mut rng, n, 3.0, 2.0, 0.0, Vec3::new(3.0, 0.0, 0.0));
            let mut m = metrics(&safety, n, dt);
            let mut lists = NeighbourLists::new();
            for step in 0..120 {
                // Pulled together, then pushed, with jolts now and then.
                let jolt = if step % 37 == 36 { 400.0 } else { 20.0 };
                let centre = p.iter().sum::<Vec3>() / n as f64;
                let a: Vec<Vec3> = p
                    .iter()
                    .map(|q| {
                        let pull = if step < 60 { (centre - q) * 0.5 } else { (q - centre) * 0.5 };
                        let r = Vec3::new(
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                        );
                        pull + r * jolt
                    })
                    .collect();
                let held = (step % 50 != 25).then_some(&a[..]);
                let t = step as f64 * dt;
                m.measure(t, &p, &v, held, &vec![Vec3::zeros(); n], None, &mut lists, Some(5.0), FilterStep::default());
                let got = m.sample.closest.unwrap();
                let want = match held {
                    Some(a) => brute(&p, &v, a, dt),
                    None => min_pair_distance(&p).map(|(d, i, j)| (d, i, j, 0.0)).unwrap(),
                };
                assert_eq!(
                    (got.0.to_bits(), got.1, got.2),
                    (want.0.to_bits(), want.1, want.2),
                    "case {case} step {step}"
                );
                for i in 0..n {
                    crate::plant::DoubleIntegrator::advance(&mut p[i], &mut v[i], a[i], dt);
                }
            }
        }
    }

    /// Per obstacle, floor and ceiling, the step's smallest clearance over agents is the exact
    /// minimum over the hold (against dense sampling of each agent's parabola) even when every
    /// sample is outside, and the run's minimum and its sampled counterpart are reported.
    #[test]
    fn clearance_over_the_hold_matches_dense_sampling() {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let safety = SafetySettings {
            obstacles: vec![Obstacle { centre: [0.0, 0.0, 5.0], radius: 3.0 }],
            altitude_min_m: Some(0.5),
            altitude_max_m: Some(9.0),
            ..SafetySettings::default()
        };
        let dt = 0.05;
        for case in 0..200 {
            let n = [3, 40, 120][case % 3];
            let [mut p, v, a] = swarm(&mut rng, n, 3.0, 8.0, 80.0, Vec3::zeros());
            p.iter_mut().for_each(|q| q.z += 5.0);
            let mut m = metrics(&safety, n, dt);
            let mut lists = NeighbourLists::new();
            m.measure(0.0, &p, &v, Some(&a), &vec![Vec3::zeros(); n], None, &mut lists, None, FilterStep::default());
            let env = environment(&safety);
            for (k, item) in env.iter().enumerate() {
                let mut want = f64::INFINITY;
                for i in 0..n {
                    for s in 0..=20_000 {
                        let tau = dt * s as f64 / 20_000.0;
                        want = want.min(item.clearance(p[i] + v[i] * tau + a[i] * (0.5 * tau * tau)));
                    }
                }
                let (got, agent) = m.sample.clearance[k];
                // Dense sampling can only miss a little (below 1e-7 m at this spacing).
                assert!(got <= want + 1e-12 && got >= want - 1e-7, "case {case} {:?}: {got} vs {want}", item.what);
                let (c, _) = item.clearance_over_hold(p[agent], v[agent], a[agent], dt);
                assert_eq!(c, got);
            }
        }
        // The reports: continuous minimum at a time inside the hold, the sampled one beside it.
        let p = vec![Vec3::new(0.0, 0.0, 0.6)];
        let (v, a) = (vec![Vec3::new(0.0, 0.0, -1.0)], vec![Vec3::new(0.0, 0.0, 100.0)]);
        let mut m = metrics(&safety, 1, dt);
        let mut lists = NeighbourLists::new();
        m.measure(2.0, &p, &v, Some(&a), &[Vec3::zeros()], None, &mut lists, None, FilterStep::default());
        let (.., env, _) = m.finish(false);
        let floor = env.iter().find(|e| e.constraint == Constraint::Floor).unwrap();
        // z(τ) = 0.6 − τ + 50τ²: lowest at τ = 0.01 s, 0.6 − 0.005 m; the floor at 0.5 m.
        assert!((floor.min_clearance_m.unwrap() - 0.095).abs() < 1e-12, "{floor:?}");
        assert!((floor.time_s - 2.01).abs() < 1e-12 && floor.min_clearance_sampled_m == Some(0.6 - 0.5), "{floor:?}");
    }
}
