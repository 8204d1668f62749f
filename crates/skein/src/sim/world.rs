//! The world the paper assumes ideal (model §9): measurement noise, wind, actuator limits,
//! lossy and delayed links, link failures and agent dropouts. All off by default; with all off
//! the simulator takes exactly the ideal path, bit for bit.
//!
//! These are the world's stages around the agents' controllers, never the controllers' own:
//! the world decides what each controller sees (its measured state and its in-neighbours'
//! messages as the links deliver them) and what the plant does with the input a controller
//! chose (the actuator's lag and saturation, the wind). The metrics measure the true states.
//!
//! Every random draw comes from a ChaCha8 stream keyed by `simulation.seed` and a stream id
//! made of the purpose and the agent or link, so adding an agent or a link does not reshuffle
//! the others' draws, and the thread count never matters.

use crate::graph::Topology;
use crate::protocol::TrackingError;
use crate::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Disturbances of what agents see and of what their plants do (scenario table
/// `[disturbances]`; model §9).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// Noise on the states each controller uses (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measurement: Option<MeasurementNoise>,
    /// Wind: an acceleration disturbance on every plant (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wind: Option<Wind>,
    /// The actuators' saturation and lag (default: ideal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<Actuator>,
}

/// Gaussian measurement noise, per axis, optionally truncated: controller i uses
/// p̂_i = p_i + n_p and v̂_i = v_i + n_v, n ~ N(0, σ²) per axis with |n| ≤ bound. One draw per
/// agent and step — the agent's own state estimate, which is also what its neighbours sense of
/// it (a shared estimate, as from GNSS or a motion-capture system).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementNoise {
    /// σ of position noise per axis (m) (default: 0).
    #[serde(default)]
    pub position_sigma_m: f64,
    /// σ of velocity noise per axis (m/s) (default: 0).
    #[serde(default)]
    pub velocity_sigma_mps: f64,
    /// Per-axis bound |n_p| ≤ this (m): the Gaussian is truncated there (by rejection); at
    /// least ¼σ (default: none, unbounded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_bound_m: Option<f64>,
    /// Per-axis bound |n_v| ≤ this (m/s), as `position_bound_m` (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_bound_mps: Option<f64>,
}

/// Wind as an acceleration on each plant, not seen by the controllers: w_i = w̄ + g_i, where the
/// gust g_i is a first-order Gauss–Markov (Ornstein–Uhlenbeck, Dryden-like) process per axis,
/// discretised exactly: g ← e^{−dt/τ_g}·g + σ_g·√(1 − e^{−2dt/τ_g})·ξ, ξ ~ N(0, 1), started
/// from its stationary law N(0, σ_g²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    /// The constant part w̄ (m/s²) (default: 0).
    #[serde(default)]
    pub mean_mps2: [f64; 3],
    /// The gusts' stationary σ_g per axis (m/s²) (default: 0, no gusts).
    #[serde(default)]
    pub gust_sigma_mps2: f64,
    /// The gusts' correlation time τ_g (s) (default: 2).
    #[serde(default = "default_gust_tau")]
    pub gust_tau_s: f64,
}

fn default_gust_tau() -> f64 {
    2.0
}

impl Default for Wind {
    fn default() -> Self {
        Self { mean_mps2: [0.0; 3], gust_sigma_mps2: 0.0, gust_tau_s: default_gust_tau() }
    }
}

/// What the actuators make of a commanded acceleration u: a first-order lag
/// ℓ ← ℓ + (1 − e^{−dt/τ_a})(u − ℓ) (ℓ = 0 at t = 0), then a per-axis saturation
/// a = clamp(ℓ, −a_max, a_max); a (plus the wind) is held over the step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actuator {
    /// Per-axis saturation a_max (m/s²) (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_max_mps2: Option<f64>,
    /// Lag time constant τ_a (s); 0 is no lag (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lag_tau_s: Option<f64>,
}

/// The communication links (scenario table `[links]`; model §9): every directed edge j → i of
/// any topology is a link. Each step, every agent sends its (measured) tracking error on each
/// of its links; a message arrives `delay_steps` plus a uniform jitter in {0..jitter_steps}
/// steps later unless lost, and the receiver keeps the newest by send step. The protocol uses
/// the last message received on each edge of the active topology with its age, as it is; with
/// none yet received (or, with `max_age_s`, none recent enough) that neighbour's term is left
/// out of paper eq. 3 for the step — the agent tracks with its own terms — and counted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Links {
    /// Fixed delay (steps) (default: 0: a message is used at the step it is sent).
    #[serde(default)]
    pub delay_steps: u32,
    /// Extra delay, uniform in {0..jitter_steps} (steps) (default: 0).
    #[serde(default)]
    pub jitter_steps: u32,
    /// Packet loss (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss: Option<Loss>,
    /// Messages older than this (s) are not used (default: none: every message is used as it
    /// is, however old).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_age_s: Option<f64>,
    /// Edges down on a schedule (default: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failures: Vec<LinkFailure>,
}

/// Packet loss on every link, drawn independently per link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Loss {
    /// Each message lost with probability `p`, independently.
    Bernoulli {
        /// Loss probability in [0, 1].
        p: f64,
    },
    /// A two-state Gilbert–Elliott channel per link: each step the channel moves good → bad
    /// with probability `p_gb` and bad → good with `p_bg`, then loses the message with
    /// probability `loss_good` or `loss_bad`. Mean loss (p_gb·l_B + p_bg·l_G)/(p_gb + p_bg),
    /// mean burst in the bad state 1/p_bg steps. Every link starts good.
    GilbertElliott {
        /// P(good → bad) per step.
        p_gb: f64,
        /// P(bad → good) per step.
        p_bg: f64,
        /// Loss probability in the good state (default: 0).
        #[serde(default)]
        loss_good: f64,
        /// Loss probability in the bad state (default: 1).
        #[serde(default = "one")]
        loss_bad: f64,
    },
}

fn one() -> f64 {
    1.0
}

impl Loss {
    /// The long-run fraction of messages lost.
    pub fn mean(&self) -> f64 {
        match *self {
            Loss::Bernoulli { p } => p,
            Loss::GilbertElliott { p_gb, p_bg, loss_good, loss_bad } if p_gb + p_bg > 0.0 => {
                (p_gb * loss_bad + p_bg * loss_good) / (p_gb + p_bg)
            }
            Loss::GilbertElliott { loss_good, .. } => loss_good,
        }
    }
}

/// An edge `from` → `to` (1-based agents) down over [start_s, end_s): nothing travels on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkFailure {
    /// The sender (1-based).
    pub from: usize,
    /// The receiver (1-based).
    pub to: usize,
    /// Down from (s).
    pub start_s: f64,
    /// Up again at (s); `inf` for never.
    pub end_s: f64,
}

/// An agent that drops out at `at_s` (scenario array `[[dropouts]]`): from then on it sends no
/// messages and no longer runs the formation protocol or the safety filter; its autopilot does
/// what `then` says. The others still sense it, and their filters must avoid it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dropout {
    /// The agent (1-based).
    pub agent: usize,
    /// When (s).
    pub at_s: f64,
    /// What it does from then on.
    pub then: AfterDropout,
    /// With `hover`: the braking time constant τ_h of u = −v̂/τ_h (s) (default: 1).
    #[serde(default = "default_hover_tau", skip_serializing_if = "is_default_hover_tau")]
    pub hover_tau_s: f64,
}

fn default_hover_tau() -> f64 {
    1.0
}
fn is_default_hover_tau(t: &f64) -> bool {
    *t == default_hover_tau()
}

/// What a dropped-out agent does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AfterDropout {
    /// Keeps applying the last input it applied before the dropout, for ever.
    Hold,
    /// Brakes to rest and stays: u = −v̂/τ_h on its own measured velocity.
    Hover,
}

/// Everything the world perturbs; [`Perturbations::default`] is the ideal world.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Perturbations {
    /// Measurement noise, wind, actuators.
    pub disturbances: Disturbances,
    /// Links; `None` is perfect, instantaneous communication.
    pub links: Option<Links>,
    /// Agents that drop out.
    pub dropouts: Vec<Dropout>,
}

impl Perturbations {
    /// Whether anything is perturbed.
    pub fn any(&self) -> bool {
        let d = &self.disturbances;
        d.measurement.is_some()
            || d.wind.is_some()
            || d.actuator.is_some()
            || self.links.is_some()
            || !self.dropouts.is_empty()
    }

    /// Whether what the safety filter assumes is perturbed: its states are measured with
    /// noise, the plant is disturbed or does not do exactly what it is told, or an agent stops
    /// running its filter. (Links alone carry the protocol's messages, not the filter's.)
    pub fn affect_safety(&self) -> bool {
        let d = &self.disturbances;
        d.measurement.is_some() || d.wind.is_some() || d.actuator.is_some() || !self.dropouts.is_empty()
    }
}

impl Perturbations {
    /// The checks a [`crate::sim::System`] needs to run (scenario validation makes them too,
    /// placed at their lines): for `n` agents, every σ, bound, time constant, probability, agent
    /// and time in range — a bound below σ/4 would make the truncated draws (rejection) crawl,
    /// a negative one would never end.
    pub fn check(&self, n: usize) -> Result<(), super::SimError> {
        use super::SimError;
        let bad = |key: &str, v: f64, why: &str| Err(SimError::bad(key, v, why));
        let d = &self.disturbances;
        if let Some(m) = d.measurement {
            for (key, sigma, bkey, bound) in [
                ("position_sigma_m", m.position_sigma_m, "position_bound_m", m.position_bound_m),
                ("velocity_sigma_mps", m.velocity_sigma_mps, "velocity_bound_mps", m.velocity_bound_mps),
            ] {
                if !(sigma.is_finite() && sigma >= 0.0) {
                    return bad(&format!("disturbances.measurement.{key}"), sigma, "must be finite and ≥ 0");
                }
                if let Some(b) = bound.filter(|b| !(b.is_finite() && *b > 0.0 && *b >= 0.25 * sigma)) {
                    return bad(&format!("disturbances.measurement.{bkey}"), b, "must be finite, > 0 and ≥ σ/4");
                }
            }
        }
        if let Some(w) = d.wind {
            if let Some(&x) = w.mean_mps2.iter().find(|x| !x.is_finite()) {
                return bad("disturbances.wind.mean_mps2", x, "must be finite");
            }
            if !(w.gust_sigma_mps2.is_finite() && w.gust_sigma_mps2 >= 0.0) {
                return bad("disturbances.wind.gust_sigma_mps2", w.gust_sigma_mps2, "must be finite and ≥ 0");
            }
            if !(w.gust_tau_s.is_finite() && w.gust_tau_s > 0.0) {
                return bad("disturbances.wind.gust_tau_s", w.gust_tau_s, "must be finite and > 0");
            }
        }
        if let Some(a) = d.actuator {
            if let Some(m) = a.accel_max_mps2.filter(|m| !(m.is_finite() && *m > 0.0)) {
                return bad("disturbances.actuator.accel_max_mps2", m, "must be finite and > 0");
            }
            if let Some(t) = a.lag_tau_s.filter(|t| !(t.is_finite() && *t >= 0.0)) {
                return bad("disturbances.actuator.lag_tau_s", t, "must be finite and ≥ 0");
            }
        }
        if let Some(l) = &self.links {
            let probabilities: Vec<(&str, f64)> = match l.loss {
                None => Vec::new(),
                Some(Loss::Bernoulli { p }) => vec![("p", p)],
                Some(Loss::GilbertElliott { p_gb, p_bg, loss_good, loss_bad }) => {
                    vec![("p_gb", p_gb), ("p_bg", p_bg), ("loss_good", loss_good), ("loss_bad", loss_bad)]
                }
            };
            for (key, p) in probabilities {
                if !(0.0..=1.0).contains(&p) {
                    return bad(&format!("links.loss.{key}"), p, "must be a probability in [0, 1]");
                }
            }
            if let Some(a) = l.max_age_s.filter(|a| a.is_nan() || *a <= 0.0) {
                return bad("links.max_age_s", a, "must be > 0");
            }
            for (k, f) in l.failures.iter().enumerate() {
                if !(1..=n).contains(&f.from) || !(1..=n).contains(&f.to) {
                    return bad(&format!("links.failures[{k}]"), f.from.max(f.to) as f64, "no such agent");
                }
                if !(f.start_s >= 0.0 && f.end_s > f.start_s) {
                    return bad(&format!("links.failures[{k}].end_s"), f.end_s, "must come after start_s ≥ 0");
                }
            }
        }
        for (k, x) in self.dropouts.iter().enumerate() {
            if !(1..=n).contains(&x.agent) {
                return bad(&format!("dropouts[{k}].agent"), x.agent as f64, "no such agent");
            }
            if !(x.at_s.is_finite() && x.at_s >= 0.0) {
                return bad(&format!("dropouts[{k}].at_s"), x.at_s, "must be finite and ≥ 0");
            }
            if !(x.hover_tau_s.is_finite() && x.hover_tau_s > 0.0) {
                return bad(&format!("dropouts[{k}].hover_tau_s"), x.hover_tau_s, "must be finite and > 0");
            }
        }
        Ok(())
    }
}

/// What the perturbations did over a run (`summary.json`, `perturbations`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PerturbationReport {
    /// The largest ‖p̂_i − p_i‖ that a controller used (m).
    pub max_position_error_m: f64,
    /// The largest ‖v̂_i − v_i‖ that a controller used (m/s).
    pub max_velocity_error_mps: f64,
    /// The largest ‖w_i‖ of the wind (m/s²).
    pub max_wind_mps2: f64,
    /// Agent-steps at which the actuator saturated (some axis of the lagged command beyond
    /// a_max).
    pub saturated_agent_steps: u64,
    /// The largest ‖a_i − u*_i‖ between the acceleration the actuator delivered (before the
    /// wind) and the filtered command (m/s²).
    pub max_actuator_deviation_mps2: f64,
    /// Messages: with `[links]`, what travelled on them.
    pub messages: Option<MessageReport>,
    /// The agents that dropped out, in time order.
    pub dropouts: Vec<Dropout>,
}

/// What travelled on the links.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MessageReport {
    /// Links (directed edges of any topology).
    pub links: usize,
    /// Messages sent.
    pub sent: u64,
    /// Of those, lost.
    pub lost: u64,
    /// Messages not sent because their link was down (a failure) or their sender had dropped
    /// out.
    pub not_sent: u64,
    /// The largest age of a message the protocol used (s).
    pub max_age_used_s: f64,
    /// Neighbour terms of paper eq. 3 left out because no message (recent enough) had arrived
    /// on the edge, summed over agents and steps.
    pub terms_without_message: u64,
    /// Neighbour terms used, summed over agents and steps.
    pub terms_used: u64,
}

/// Recorded columns of the measured state: p̂ (m), v̂ (m/s).
pub const MEASURED_COLUMNS: [&str; 6] = ["pmeas_x", "pmeas_y", "pmeas_z", "vmeas_x", "vmeas_y", "vmeas_z"];
/// Recorded columns of what the plant got: the actuator's acceleration a (m/s²) and the wind
/// w (m/s²); the plant integrates a + w over the step.
pub const PLANT_INPUT_COLUMNS: [&str; 6] = ["adel_x", "adel_y", "adel_z", "wind_x", "wind_y", "wind_z"];

/// Stream purposes (the high bits of a stream id).
const MEASUREMENT: u64 = 1;
const GUST: u64 = 2;
const LINK: u64 = 3;

/// The stream of draws for `purpose` and `index` (an agent, or a link's (from, to)).
fn stream(seed: u64, purpose: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((purpose << 56) ^ index);
    rng
}

/// A standard normal draw truncated to |x| ≤ `bound` (in σ units) by rejection.
fn normal(rng: &mut ChaCha8Rng, bound: f64) -> f64 {
    loop {
        let x: f64 = rng.sample(StandardNormal);
        if x.abs() <= bound {
            return x;
        }
    }
}

fn noise(rng: &mut ChaCha8Rng, sigma: f64, bound: Option<f64>) -> Vec3 {
    let b = bound.map_or(f64::INFINITY, |b| b / sigma);
    Vec3::new(normal(rng, b), normal(rng, b), normal(rng, b)) * sigma
}

/// One directed link j → i.
#[derive(Clone)]
struct Link {
    from: usize,
    rng: ChaCha8Rng,
    bad: bool,
    /// Messages in flight: (arrival step, send step, error).
    flight: Vec<(u64, u64, TrackingError)>,
    /// The newest message received: (send step, error).
    latest: Option<(u64, TrackingError)>,
    /// Steps [k0, k1) when it is down.
    down: Vec<(u64, u64)>,
}

/// A link as configured: sender, receiver (0-based), and the steps [k0, k1) it is down.
type LinkSpec = (usize, usize, Vec<(u64, u64)>);

/// The world's configuration, compiled for a system of `n` agents and step dt.
#[derive(Debug, Clone)]
pub(crate) struct World {
    pub cfg: Perturbations,
    /// The links messages travel on: `[links]`, or perfect ones when agents drop out (their
    /// neighbours keep the last message they sent, as with any link).
    pub links_cfg: Option<Links>,
    dt: f64,
    /// Links by receiver: (sender, link index), by sender.
    by_receiver: Vec<Vec<(usize, usize)>>,
    links: Vec<LinkSpec>,
    /// Per agent, its dropout (step, what).
    dropout: Vec<Option<(u64, Dropout)>>,
}

/// The world's state during a run.
#[derive(Clone)]
pub(crate) struct WorldState {
    meas_rng: Vec<ChaCha8Rng>,
    /// What the controllers use: p̂, v̂ (with noise), empty without.
    pub p: Vec<Vec3>,
    pub v: Vec<Vec3>,
    gust_rng: Vec<ChaCha8Rng>,
    gust: Vec<Vec3>,
    /// The wind at this step (m/s²).
    pub wind: Vec<Vec3>,
    lag: Vec<Vec3>,
    /// What each actuator delivers at this step, before the wind (m/s²).
    pub delivered: Vec<Vec3>,
    links: Vec<Link>,
    /// The inputs dropped-out agents hold.
    held: Vec<Option<Vec3>>,
    /// The commands of the last step actuated (m/s²).
    last_cmd: Vec<Vec3>,
    report: PerturbationReport,
}

/// A time to the first step at or after it.
fn step_at(t: f64, dt: f64) -> u64 {
    if t.is_infinite() {
        u64::MAX
    } else {
        crate::step_index(t.max(0.0), dt).unwrap_or_else(|| (t.max(0.0) / dt).ceil() as u64)
    }
}

impl World {
    /// Compiles `cfg` for agents whose topologies are `topologies` (validated settings).
    pub fn new(cfg: Perturbations, topologies: &[Topology], n: usize, dt: f64) -> Self {
        let mut by_receiver: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        let mut links = Vec::new();
        let links_cfg = cfg.links.clone().or_else(|| (!cfg.dropouts.is_empty()).then(Links::default));
        if let Some(l) = &links_cfg {
            let mut edges = std::collections::BTreeSet::new();
            for g in topologies {
                for i in 0..n {
                    for &(j, _) in g.in_neighbours(i) {
                        edges.insert((i, j));
                    }
                }
            }
            for (i, j) in edges {
                let down = l
                    .failures
                    .iter()
                    .filter(|f| f.to == i + 1 && f.from == j + 1)
                    .map(|f| (step_at(f.start_s, dt), step_at(f.end_s, dt)))
                    .collect();
                by_receiver[i].push((j, links.len()));
                links.push((j, i, down));
            }
        }
        let mut dropout = vec![None; n];
        for d in &cfg.dropouts {
            if (1..=n).contains(&d.agent) {
                dropout[d.agent - 1] = Some((step_at(d.at_s, dt), *d));
            }
        }
        Self { cfg, links_cfg, dt, by_receiver, links, dropout }
    }

    /// A fresh world state for a run seeded by `seed`.
    pub fn state(&self, seed: u64, n: usize) -> WorldState {
        let d = &self.cfg.disturbances;
        let meas = d.measurement.is_some();
        let per_agent =
            |purpose, on: bool| if on { (0..n).map(|i| stream(seed, purpose, i as u64)).collect() } else { Vec::new() };
        let mut gust_rng: Vec<ChaCha8Rng> = per_agent(GUST, d.wind.is_some_and(|w| w.gust_sigma_mps2 > 0.0));
        // Gusts start from their stationary law.
        let gust = match d.wind {
            Some(w) if w.gust_sigma_mps2 > 0.0 => {
                gust_rng.iter_mut().map(|r| noise(r, w.gust_sigma_mps2, None)).collect()
            }
            _ => vec![Vec3::zeros(); n],
        };
        let links = self
            .links
            .iter()
            .map(|(from, to, down)| Link {
                from: *from,
                rng: stream(seed, LINK, ((*from as u64) << 28) | *to as u64),
                bad: false,
                flight: Vec::new(),
                latest: None,
                down: down.clone(),
            })
            .collect();
        let mut dropouts: Vec<Dropout> = self.cfg.dropouts.clone();
        dropouts.sort_by(|a, b| a.at_s.total_cmp(&b.at_s).then(a.agent.cmp(&b.agent)));
        WorldState {
            meas_rng: per_agent(MEASUREMENT, meas),
            p: if meas { vec![Vec3::zeros(); n] } else { Vec::new() },
            v: if meas { vec![Vec3::zeros(); n] } else { Vec::new() },
            gust_rng,
            gust,
            wind: vec![Vec3::zeros(); n],
            lag: vec![Vec3::zeros(); n],
            delivered: vec![Vec3::zeros(); n],
            links,
            held: vec![None; n],
            last_cmd: vec![Vec3::zeros(); n],
            report: PerturbationReport {
                messages: self
                    .links_cfg
                    .as_ref()
                    .map(|_| MessageReport { links: self.links.len(), ..MessageReport::default() }),
                dropouts,
                ..PerturbationReport::default()
            },
        }
    }

    /// Whether agent `i` has dropped out by step `k`.
    pub fn dropped(&self, i: usize, k: u64) -> bool {
        self.dropout[i].is_some_and(|(at, _)| k >= at)
    }

    /// Whether any agent has a dropout at all.
    pub fn has_dropouts(&self) -> bool {
        !self.cfg.dropouts.is_empty()
    }

    /// Whether the plant gets something other than the filtered command (actuator or wind).
    pub fn perturbs_plant(&self) -> bool {
        let d = &self.cfg.disturbances;
        d.actuator.is_some() || d.wind.is_some()
    }

    /// The world's recorded columns per agent: the measured state (with noise), then the
    /// acceleration the actuator delivered and the wind (with either).
    pub fn columns(&self) -> Vec<&'static str> {
        let mut c = Vec::new();
        if self.cfg.disturbances.measurement.is_some() {
            c.extend(MEASURED_COLUMNS);
        }
        if self.perturbs_plant() {
            c.extend(PLANT_INPUT_COLUMNS);
        }
        c
    }

    /// Agent `i`'s values of [`Self::columns`], appended to `out`.
    pub fn values(&self, ws: &WorldState, i: usize, out: &mut Vec<f64>) {
        if self.cfg.disturbances.measurement.is_some() {
            out.extend_from_slice(ws.p[i].as_slice());
            out.extend_from_slice(ws.v[i].as_slice());
        }
        if self.perturbs_plant() {
            out.extend_from_slice(ws.delivered[i].as_slice());
            out.extend_from_slice(ws.wind[i].as_slice());
        }
    }

    /// Measurement: p̂, v̂ from the true states, when there is noise.
    pub fn measure(&self, ws: &mut WorldState, p: &[Vec3], v: &[Vec3]) {
        let Some(m) = self.cfg.disturbances.measurement else { return };
        let r = &mut ws.report;
        for i in 0..p.len() {
            let rng = &mut ws.meas_rng[i];
            // Always the same draws per agent and step, whatever the σ.
            let np = if m.position_sigma_m > 0.0 {
                noise(rng, m.position_sigma_m, m.position_bound_m)
            } else {
                Vec3::zeros()
            };
            let nv = if m.velocity_sigma_mps > 0.0 {
                noise(rng, m.velocity_sigma_mps, m.velocity_bound_mps)
            } else {
                Vec3::zeros()
            };
            ws.p[i] = p[i] + np;
            ws.v[i] = v[i] + nv;
            r.max_position_error_m = r.max_position_error_m.max(np.norm());
            r.max_velocity_error_mps = r.max_velocity_error_mps.max(nv.norm());
        }
    }

    /// Communication at step `k`: every agent that has not dropped out sends its error
    /// `errors[j]` on each link that is up; messages arrive as the links decide.
    pub fn communicate(&self, ws: &mut WorldState, k: u64, errors: &[TrackingError]) {
        let Some(cfg) = &self.links_cfg else { return };
        let m = ws.report.messages.as_mut().expect("links have a report");
        for link in &mut ws.links {
            let j = link.from;
            // The same draws every step, sent or not, so that streams stay aligned.
            let (u1, u2): (f64, f64) = (link.rng.random(), link.rng.random());
            let jitter = if cfg.jitter_steps > 0 { link.rng.random_range(0..=cfg.jitter_steps) } else { 0 };
            let down = link.down.iter().any(|&(a, b)| k >= a && k < b);
            if down || self.dropped(j, k) {
                m.not_sent += 1;
            } else {
                m.sent += 1;
                let lost = match cfg.loss {
                    None => false,
                    Some(Loss::Bernoulli { p }) => u2 < p,
                    Some(Loss::GilbertElliott { p_gb, p_bg, loss_good, loss_bad }) => {
                        link.bad = if link.bad { u1 >= p_bg } else { u1 < p_gb };
                        u2 < if link.bad { loss_bad } else { loss_good }
                    }
                };
                if lost {
                    m.lost += 1;
                } else {
                    let arrive = k + cfg.delay_steps as u64 + jitter as u64;
                    link.flight.push((arrive, k, errors[j]));
                }
            }
            // Deliver what has arrived: the newest by send step wins.
            let latest = &mut link.latest;
            link.flight.retain(|&(arrive, sent, e)| {
                if arrive > k {
                    return true;
                }
                if latest.is_none_or(|(s, _)| sent > s) {
                    *latest = Some((sent, e));
                }
                false
            });
        }
    }

    /// The message agent `i` uses from `j` at step `k`: the last received, if recent enough.
    pub fn message(&self, ws: &mut WorldState, i: usize, j: usize, k: u64) -> Option<TrackingError> {
        let idx = self.by_receiver[i].binary_search_by_key(&j, |&(from, _)| from).ok()?;
        let link = &ws.links[self.by_receiver[i][idx].1];
        let m = ws.report.messages.as_mut().expect("links have a report");
        let used = link.latest.and_then(|(sent, e)| {
            let age = (k - sent) as f64 * self.dt;
            self.links_cfg.as_ref().and_then(|l| l.max_age_s).is_none_or(|a| age <= a).then_some((age, e))
        });
        match used {
            Some((age, e)) => {
                m.terms_used += 1;
                m.max_age_used_s = m.max_age_used_s.max(age);
                Some(e)
            }
            None => {
                m.terms_without_message += 1;
                None
            }
        }
    }

    /// Dropped-out agents at step `k`: their input becomes their autopilot's (hold: the input
    /// of the step before the dropout; hover on what they measure of their own velocity — `v`,
    /// the true velocities, without measurement noise), in `u` and `u_hat` alike.
    pub fn override_dropped(&self, ws: &mut WorldState, k: u64, v: &[Vec3], u: &mut [Vec3], u_hat: &mut [Vec3]) {
        for (i, d) in self.dropout.iter().enumerate() {
            let Some((at, d)) = d else { continue };
            if k < *at {
                continue;
            }
            let input = match d.then {
                // The input it applied at the step before (none at t = 0).
                AfterDropout::Hold => *ws.held[i].get_or_insert(ws.last_cmd[i]),
                AfterDropout::Hover => -(if ws.v.is_empty() { v[i] } else { ws.v[i] }) / d.hover_tau_s,
            };
            u[i] = input;
            u_hat[i] = input;
        }
    }

    /// The actuators and the wind at step `k`: from the commanded inputs `u`, what each plant
    /// gets over the step, into `ws.delivered` (actuator) and `ws.wind`.
    pub fn actuate(&self, ws: &mut WorldState, u: &[Vec3]) {
        // A dropout that holds takes the command of the step before.
        if self.has_dropouts() {
            ws.last_cmd.copy_from_slice(u);
        }
        if !self.perturbs_plant() {
            return;
        }
        let d = &self.cfg.disturbances;
        let r = &mut ws.report;
        match d.actuator {
            Some(a) => {
                let alpha = match a.lag_tau_s {
                    Some(tau) if tau > 0.0 => 1.0 - (-self.dt / tau).exp(),
                    _ => 1.0,
                };
                for ((l, d), &ui) in ws.lag.iter_mut().zip(&mut ws.delivered).zip(u) {
                    // No lag is exactly the command.
                    *l = if alpha == 1.0 { ui } else { *l + (ui - *l) * alpha };
                    let mut out = *l;
                    if let Some(m) = a.accel_max_mps2 {
                        if out.amax() > m {
                            r.saturated_agent_steps += 1;
                            out = out.map(|x| x.clamp(-m, m));
                        }
                    }
                    *d = out;
                    r.max_actuator_deviation_mps2 = r.max_actuator_deviation_mps2.max((out - ui).norm());
                }
            }
            None => ws.delivered.copy_from_slice(u),
        }
        if let Some(w) = d.wind {
            let mean = Vec3::from(w.mean_mps2);
            let gusts = w.gust_sigma_mps2 > 0.0;
            let decay = (-self.dt / w.gust_tau_s).exp();
            let kick = w.gust_sigma_mps2 * (1.0 - decay * decay).sqrt();
            for i in 0..u.len() {
                ws.wind[i] = mean + ws.gust[i];
                r.max_wind_mps2 = r.max_wind_mps2.max(ws.wind[i].norm());
                if gusts {
                    let xi = noise(&mut ws.gust_rng[i], 1.0, None);
                    ws.gust[i] = ws.gust[i] * decay + xi * kick;
                }
            }
        }
    }
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link").field("from", &self.from).field("latest", &self.latest).finish()
    }
}

impl WorldState {
    /// What the controllers use of positions: p̂ with noise, else the truth.
    pub fn seen<'a>(&'a self, p: &'a [Vec3], v: &'a [Vec3]) -> (&'a [Vec3], &'a [Vec3]) {
        if self.p.is_empty() {
            (p, v)
        } else {
            (&self.p, &self.v)
        }
    }
    /// What the plant gets over the step: the actuator's output plus the wind (m/s²).
    pub fn applied(&self, i: usize) -> Vec3 {
        self.delivered[i] + self.wind[i]
    }
    /// The report so far.
    pub fn report(&self) -> &PerturbationReport {
        &self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;

    /// The gusts' discretisation keeps the stationary σ and the correlation e^{−dt/τ}: sample
    /// moments over a long run match the closed forms.
    #[test]
    fn gusts_have_their_stationary_law() {
        let wind = Wind { mean_mps2: [0.0; 3], gust_sigma_mps2: 0.7, gust_tau_s: 0.5 };
        let cfg = Perturbations {
            disturbances: Disturbances { wind: Some(wind), ..Disturbances::default() },
            ..Perturbations::default()
        };
        let dt = 0.05;
        let world = World::new(cfg, &[], 1, dt);
        let mut ws = world.state(11, 1);
        let (mut s1, mut s2, mut lag1) = (0.0, 0.0, 0.0);
        let mut prev = None;
        let steps = 400_000;
        for _ in 0..steps {
            world.actuate(&mut ws, &[Vec3::zeros()]);
            let x = ws.wind[0].x;
            s1 += x;
            s2 += x * x;
            if let Some(p) = prev {
                lag1 += x * p;
            }
            prev = Some(x);
        }
        let n = steps as f64;
        let var = s2 / n - (s1 / n).powi(2);
        let rho = (lag1 / (n - 1.0)) / var;
        assert!((var.sqrt() - 0.7).abs() < 0.02, "σ = {}", var.sqrt());
        assert!((rho - (-dt / 0.5f64).exp()).abs() < 0.01, "ρ = {rho}");
    }

    /// The actuator's lag is the closed-form first-order response ℓ_k = u(1 − e^{−k·dt/τ}) to a
    /// step, and its saturation clamps per axis and is counted.
    #[test]
    fn actuator_lag_and_saturation_match_closed_forms() {
        let (dt, tau) = (0.01, 0.3);
        let act = Actuator { accel_max_mps2: Some(2.0), lag_tau_s: Some(tau) };
        let cfg = Perturbations {
            disturbances: Disturbances { actuator: Some(act), ..Disturbances::default() },
            ..Perturbations::default()
        };
        let world = World::new(cfg, &[], 1, dt);
        let mut ws = world.state(0, 1);
        let u = Vec3::new(1.0, -3.0, 0.5);
        for k in 1..=200 {
            world.actuate(&mut ws, &[u]);
            let l = u * (1.0 - (-(k as f64) * dt / tau).exp());
            let want = l.map(|x| x.clamp(-2.0, 2.0));
            assert!((ws.delivered[0] - want).norm() < 1e-12, "step {k}");
        }
        // −3·(1 − e^{−k dt/τ}) passes −2 after k = τ ln 3 / dt ≈ 33 steps.
        let sat = ws.report.saturated_agent_steps;
        assert!(sat == 200 - 32 || sat == 200 - 33, "{sat}");
    }

    /// A Gilbert–Elliott channel loses the closed-form mean fraction, in bursts of mean 1/p_bg.
    #[test]
    fn gilbert_elliott_loss_matches_its_closed_form() {
        let loss = Loss::GilbertElliott { p_gb: 0.02, p_bg: 0.2, loss_good: 0.01, loss_bad: 0.9 };
        let links = Links { loss: Some(loss), ..Links::default() };
        let cfg = Perturbations { links: Some(links), ..Perturbations::default() };
        let g = Topology::from_edges("g", 2, &[Edge { from: 0, to: 1, weight: 1.0 }]).unwrap();
        let world = World::new(cfg, &[g], 2, 0.01);
        let mut ws = world.state(5, 2);
        let e = [TrackingError::default(); 2];
        for k in 0..400_000 {
            world.communicate(&mut ws, k, &e);
        }
        let m = ws.report.messages.clone().unwrap();
        let got = m.lost as f64 / m.sent as f64;
        assert!((got - loss.mean()).abs() < 0.005, "lost {got}, closed form {}", loss.mean());
    }

    /// Delayed messages arrive after exactly the delay, the newest wins, and nothing is used
    /// before the first arrives.
    #[test]
    fn delayed_messages_arrive_in_order() {
        let links = Links { delay_steps: 3, ..Links::default() };
        let cfg = Perturbations { links: Some(links), ..Perturbations::default() };
        let g = Topology::from_edges("g", 2, &[Edge { from: 0, to: 1, weight: 1.0 }]).unwrap();
        let world = World::new(cfg, &[g], 2, 0.1);
        let mut ws = world.state(0, 2);
        for k in 0..10u64 {
            let e = [TrackingError { ep: Vec3::new(k as f64, 0.0, 0.0), ev: Vec3::zeros() }; 2];
            world.communicate(&mut ws, k, &e);
            let got = world.message(&mut ws, 1, 0, k);
            if k < 3 {
                assert_eq!(got, None);
            } else {
                assert_eq!(got.unwrap().ep.x, (k - 3) as f64);
            }
        }
        let m = ws.report.messages.unwrap();
        assert_eq!((m.terms_without_message, m.terms_used), (3, 7));
        assert!((m.max_age_used_s - 0.3).abs() < 1e-12);
    }
}
