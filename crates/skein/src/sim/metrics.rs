//! What a run measures at every step, from the true states alone: the closest pair, the
//! clearance to every obstacle, the floor and the ceiling, tracking errors, and episodes of
//! violation with their likely cause.

use super::{min_pair_distance, min_pair_distance_with_grid, EXACT_METRICS_MAX_AGENTS};
use crate::safety::verlet::NeighbourLists;
use crate::safety::{Constraint, FilterStep, SafetySettings, SpatialGrid};
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Distances closer than D_s by more than this (m) count as violations; likewise clearances
/// below −this count as breaches.
pub const VIOLATION_TOL_M: f64 = 1e-6;

/// Episodes listed in a summary, per kind; the rest are only counted.
pub const MAX_LISTED_EPISODES: usize = 20;

/// What the metrics measured at one step (every step, recorded or not).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleMetrics {
    /// The closest pair: distance (m) and the two agents (0-based, i < j); `None` with fewer
    /// than two agents.
    pub closest: Option<(f64, usize, usize)>,
    /// Per environment constraint, in the order of [`environment`]: the smallest clearance
    /// over agents (m; negative inside) and that agent (0-based).
    pub clearance: Vec<(f64, usize)>,
    /// Largest tracking error ‖p_i − r_ip‖ over agents (m).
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

    /// ψ₁ = ḣ + γh of the second-order barrier of this constraint for an agent at `p` (m)
    /// moving at `v` (m/s): h = ‖p − c‖² − r² for a sphere, the signed height for a floor or
    /// ceiling. The barrier keeps h ≥ 0 from a state with ψ₁ ≥ 0 while its rows hold.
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

/// A maximal run of consecutive samples in violation (pairs closer than D_s, or an agent
/// inside an obstacle, below the floor or above the ceiling).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// First sample in violation (s).
    pub start_s: f64,
    /// Last sample in violation (s).
    pub end_s: f64,
    /// Samples in violation.
    pub samples: u64,
    /// The worst value over the episode: the smallest distance (pairs) or clearance
    /// (negative: the depth inside) (m).
    pub worst_m: f64,
    /// When it was reached (s).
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
    /// Samples in violation over the run.
    samples: u64,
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
    /// One sample: `worst` (distance or clearance) for `agents` (0-based), in violation or not.
    /// One sample: `worst` (distance or clearance) for `agents` (0-based), in violation or not;
    /// an infeasible step of those agents counts from `since` (s) on, or from the episode's
    /// start less the lookback if that is earlier.
    #[allow(clippy::too_many_arguments)]
    fn sample(
        &mut self,
        t: f64,
        violating: bool,
        worst: f64,
        agents: &[usize],
        since: f64,
        at: &Attribution,
        rx: &Relaxations,
    ) {
        if !violating {
            self.close();
            return;
        }
        self.samples += 1;
        let ep = self.open.get_or_insert_with(|| Episode {
            start_s: t,
            end_s: t,
            samples: 0,
            worst_m: f64::INFINITY,
            worst_time_s: t,
            agents: Vec::new(),
            cause: ViolationCause::Unexplained,
            last_infeasible_s: None,
        });
        ep.end_s = t;
        ep.samples += 1;
        if worst < ep.worst_m {
            ep.worst_m = worst;
            ep.worst_time_s = t;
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
    /// The smallest clearance over agents and samples (m; negative: the deepest penetration);
    /// `null` if nothing was measured.
    pub min_clearance_m: Option<f64>,
    /// The agent (1-based) and time (s) of it.
    pub agent: usize,
    /// When (s).
    pub time_s: f64,
    /// The deepest penetration (m), 0 when there was none.
    pub max_depth_m: f64,
    /// Samples at which some agent was inside by more than [`VIOLATION_TOL_M`].
    pub breach_samples: u64,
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
    last_min: f64,
    pub min_d: f64,
    pub min_pair: (usize, usize),
    pub min_t: f64,
    pub windows: Vec<TrackingWindow>,
    /// The last sample's measurements.
    pub sample: SampleMetrics,
    ds: f64,
    env: Vec<EnvItem>,
    env_min: Vec<(f64, usize, f64)>,
    env_episodes: Vec<Episodes>,
    pairs: Episodes,
    attribution: Attribution,
    relaxed: Relaxations,
    measured: bool,
    /// Per environment constraint and agent (k·N + i): since when ψ₁ < 0, if it is.
    env_lost: Vec<Option<f64>>,
    gamma: f64,
    dt: f64,
}

impl Metrics {
    /// Metrics for `n` agents at step `dt` (s); `perturbed` when the world perturbs what the
    /// filter assumes (for the causes of violations).
    pub fn new(windows: &[[f64; 2]], safety: &SafetySettings, cbf: bool, n: usize, dt: f64, perturbed: bool) -> Self {
        let env = environment(safety);
        let env_len = env.len();
        // The range has no speed cap: turned off, or too short for any speed at this step.
        let sensing_unlimited_speed =
            safety.sensing_range_m.is_some() && (!safety.sensing_speed_limit || safety.sensing_speed_cap(dt).is_none());
        Self {
            grid: SpatialGrid::new(),
            last_min: f64::INFINITY,
            min_d: f64::INFINITY,
            min_pair: (0, 0),
            min_t: 0.0,
            windows: windows.iter().map(|w| TrackingWindow { start_s: w[0], end_s: w[1], max_error_m: None }).collect(),
            sample: SampleMetrics { clearance: vec![(f64::INFINITY, 0); env.len()], ..SampleMetrics::default() },
            ds: safety.safety_distance_m,
            env_min: vec![(f64::INFINITY, 0, 0.0); env.len()],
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
            measured: false,
            env_lost: vec![None; env_len * n],
            gamma: safety.gamma,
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
        self.measured
    }

    /// Records one sample. The minimum distance is exact at every size: a scan of every pair up
    /// to [`EXACT_METRICS_MAX_AGENTS`] agents; above, with a finite sensing range R, the closest
    /// pair within R from the filter's Verlet lists at R — `listed`, when the filter found it
    /// while reading them at this step, or read off the lists (refreshed here) — else
    /// [`min_pair_distance_with_grid`] on the metrics' own grid, starting from cells 1.25× the
    /// last sample's minimum (distances change little in one step, so the first round usually
    /// succeeds with few agents per cell).
    #[allow(clippy::too_many_arguments)]
    pub fn measure(
        &mut self,
        t: f64,
        p: &[Vec3],
        v: &[Vec3],
        ep: &[Vec3],
        listed: Option<Option<(f64, usize, usize)>>,
        lists: &mut NeighbourLists,
        range: Option<f64>,
        filter: FilterStep,
    ) {
        self.measured = true;
        let ds = self.ds;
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
        let (at, rx) = (self.attribution, &self.relaxed);
        match closest {
            Some((d, i, j)) => {
                if d < self.min_d {
                    self.min_d = d;
                    self.min_pair = (i, j);
                    self.min_t = t;
                }
                self.pairs.sample(t, d < ds - VIOLATION_TOL_M, d, &[i, j], f64::INFINITY, &at, rx);
            }
            None => self.pairs.sample(t, false, f64::INFINITY, &[], f64::INFINITY, &at, rx),
        }
        let n = p.len();
        for (k, item) in self.env.iter().enumerate() {
            let (mut worst, mut agent) = (f64::INFINITY, 0);
            for (i, q) in p.iter().enumerate() {
                let c = item.clearance(*q);
                if c < worst {
                    worst = c;
                    agent = i;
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
                self.env_min[k] = (worst, agent, t);
            }
            let since = self.env_lost[k * n + agent].map_or(f64::INFINITY, |t0| t0 - 2.0 * self.dt);
            self.env_episodes[k].sample(t, worst < -VIOLATION_TOL_M, worst, &[agent], since, &at, rx);
        }
        let e = ep.iter().map(|e| e.norm()).fold(0.0, f64::max);
        let eps = 1e-9;
        for w in &mut self.windows {
            if t >= w.start_s - eps && t < w.end_s - eps {
                w.max_error_m = Some(w.max_error_m.map_or(e, |m| m.max(e)));
            }
        }
        self.sample.closest = closest;
        self.sample.max_error_m = e;
        self.sample.filter = filter;
    }

    /// Closes open episodes; returns (pair violation samples, listed pair episodes, their
    /// count, environment reports, tracking windows). In a run that `diverged`, episodes with
    /// no other cause are put down to the divergence.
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
            .zip(self.env_episodes)
            .map(|((item, (c, agent, time_s)), mut eps)| {
                eps.close();
                EnvironmentReport {
                    constraint: item.what,
                    min_clearance_m: c.is_finite().then_some(c),
                    agent: agent + 1,
                    time_s,
                    max_depth_m: if c.is_finite() { (-c).max(0.0) } else { 0.0 },
                    breach_samples: eps.samples,
                    episodes: eps.listed,
                    episode_count: eps.count,
                }
            })
            .collect();
        (self.pairs.samples, self.pairs.listed, self.pairs.count, env, self.windows)
    }
}
