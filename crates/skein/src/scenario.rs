//! Scenario descriptions: serde data that builds a [`System`] (the file format is documented in
//! `docs/scenario.md`). Agents are numbered from 1 in scenarios, as in the paper; the library
//! uses 0-based indices inside.
//!
//! A scenario is checked in two layers. Deserialization (any serde format; the CLI uses TOML)
//! rejects missing keys, unknown keys and wrong types. [`Scenario::validate`] then checks the
//! meaning — agent ids, weights, spanning trees, dwell times, phase order, initial separation,
//! finiteness of every number, sizes — and returns every problem as a [`Diagnostic`] carrying a
//! key path such as `topologies[2].edges[1]` (array indices 0-based, as in the file) with what
//! was expected and what was found. [`Scenario::build`] validates and assembles the system.

mod validate;

pub use validate::{
    close_pairs, did_you_mean, Diagnostic, KeyPath, Limits, PathSeg, ResourceEstimate, Severity, Validation,
};

use crate::graph::{Edge, Topology};
use crate::plant::{DoubleIntegrator, Plant};
use crate::protocol::Gains;
use crate::reference::{AxisSignal, Centre, FormationPlan, Phase, Shape, Transition, WaypointEnds, WaypointPath};
use crate::safety::SafetySettings;
use crate::sim::{Disturbances, Dropout, Links, Perturbations, SimSettings, System, SystemParts};
use crate::switching::SwitchingSignal;
use crate::Vec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name used in reports and the default output folder (letters, digits, `-`, `_`, `.`).
    pub name: String,
    /// Free text (default: empty).
    #[serde(default)]
    pub description: String,
    /// Protocol gains k1..k4.
    pub gains: Gains,
    /// Agents and their initial states, agent 1 first.
    pub agents: Vec<AgentSpec>,
    /// The topology set.
    pub topologies: Vec<TopologySpec>,
    /// The switching signal over the topologies (default: the first topology for ever).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switching: Option<SwitchingSpec>,
    /// Formation phases in time order.
    pub phases: Vec<PhaseSpec>,
    /// The safety filter (default: model §8's settings).
    #[serde(default)]
    pub safety: SafetySettings,
    /// Step, horizon, windows.
    pub simulation: SimSettings,
    /// Measurement noise, wind and actuators (model §9) (default: none, the ideal world).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbances: Option<Disturbances>,
    /// Delays, loss and failures of the communication links (model §9) (default: perfect,
    /// instantaneous links).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<Links>,
    /// Agents that drop out (model §9) (default: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dropouts: Vec<Dropout>,
}

/// One agent's initial state and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Initial position (m).
    pub p: [f64; 3],
    /// Initial velocity (m/s) (default: at rest).
    #[serde(default)]
    pub v: [f64; 3],
    /// This agent's per-axis acceleration bound (m/s²), enforced by the safety filter together
    /// with `safety.accel_max` (the smaller wins) (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_max: Option<f64>,
}

impl AgentSpec {
    /// An agent at rest at `p`.
    pub fn at(p: [f64; 3]) -> Self {
        Self { p, v: [0.0; 3], accel_max: None }
    }
}

fn one() -> usize {
    1
}
fn unit() -> f64 {
    1.0
}
fn is_false(b: &bool) -> bool {
    !*b
}

/// A topology: explicit edges or a generator. Agents are 1-based here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TopologySpec {
    /// Explicit edges `[from, to]` (from sends to `to`: a_{to,from} > 0).
    Edges {
        /// Name, referenced by the switching signal.
        name: String,
        /// Edges [from, to], 1-based.
        edges: Vec<[usize; 2]>,
        /// Weights, one per edge (default: all 1).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        weights: Option<Vec<f64>>,
    },
    /// Directed ring 1 → 2 → … → N → 1 (both ways with `bidirectional`).
    Ring {
        /// Name.
        name: String,
        /// Weight of every edge (default: 1).
        #[serde(default = "unit")]
        weight: f64,
        /// Add every edge in both directions (default: false).
        #[serde(default, skip_serializing_if = "is_false")]
        bidirectional: bool,
    },
    /// Star: `centre` sends to everyone.
    Star {
        /// Name.
        name: String,
        /// The centre agent, 1-based (default: 1).
        #[serde(default = "one")]
        centre: usize,
        /// Weight of every edge (default: 1).
        #[serde(default = "unit")]
        weight: f64,
    },
    /// Every ordered pair.
    Complete {
        /// Name.
        name: String,
        /// Weight of every edge (default: 1).
        #[serde(default = "unit")]
        weight: f64,
    },
    /// Path 1 → 2 → … → N (both ways with `bidirectional`).
    Line {
        /// Name.
        name: String,
        /// Weight of every edge (default: 1).
        #[serde(default = "unit")]
        weight: f64,
        /// Add every edge in both directions (default: false).
        #[serde(default, skip_serializing_if = "is_false")]
        bidirectional: bool,
    },
    /// Every agent receives from its `k` nearest agents at their initial positions.
    KNearest {
        /// Name.
        name: String,
        /// Number of neighbours each agent receives from.
        k: usize,
        /// Weight of every edge (default: 1).
        #[serde(default = "unit")]
        weight: f64,
        /// Also add each edge the other way (default: false).
        #[serde(default, skip_serializing_if = "is_false")]
        mutual: bool,
    },
    /// A seeded random digraph with a spanning tree rooted at `root`, plus extra edges.
    Random {
        /// Name.
        name: String,
        /// Seed (default: `simulation.seed` + k for the k-th random topology, k from 0, so
        /// that one `simulation.seed` varies every random part of a campaign).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        seed: Option<u64>,
        /// The spanning tree's root, 1-based (default: 1).
        #[serde(default = "one")]
        root: usize,
        /// Probability of each further ordered pair being an edge (default: 0, a tree).
        #[serde(default)]
        probability: f64,
        /// Edge weight, or the low end of the weight range (default: 1).
        #[serde(default = "unit")]
        weight: f64,
        /// High end of a uniform weight range (default: `weight`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        weight_max: Option<f64>,
    },
}

/// A scenario part that does not assemble: what is wrong, and the key path it concerns —
/// relative to the part whose builder returned it ([`TopologySpec::build`],
/// [`CentreSpec::build`]), or full ([`Scenario`]'s builders).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct BuildError {
    /// The key path (empty: the part itself).
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl BuildError {
    fn at(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self { key: key.into(), message: message.into() }
    }

    /// The same error with its key under `prefix`.
    fn under(self, prefix: &str) -> Self {
        let key = if self.key.is_empty() { prefix.to_string() } else { format!("{prefix}.{}", self.key) };
        Self { key, ..self }
    }
}

impl TopologySpec {
    /// The topology's name.
    pub fn name(&self) -> &str {
        match self {
            TopologySpec::Edges { name, .. }
            | TopologySpec::Ring { name, .. }
            | TopologySpec::Star { name, .. }
            | TopologySpec::Complete { name, .. }
            | TopologySpec::Line { name, .. }
            | TopologySpec::KNearest { name, .. }
            | TopologySpec::Random { name, .. } => name,
        }
    }

    /// The kind as written in files.
    pub fn kind(&self) -> &'static str {
        match self {
            TopologySpec::Edges { .. } => "edges",
            TopologySpec::Ring { .. } => "ring",
            TopologySpec::Star { .. } => "star",
            TopologySpec::Complete { .. } => "complete",
            TopologySpec::Line { .. } => "line",
            TopologySpec::KNearest { .. } => "k-nearest",
            TopologySpec::Random { .. } => "random",
        }
    }

    /// Upper bound on the number of edges this topology has for `n` agents (for size guards).
    pub fn edge_bound(&self, n: usize) -> f64 {
        let n = n as f64;
        match self {
            TopologySpec::Edges { edges, .. } => edges.len() as f64,
            TopologySpec::Ring { bidirectional, .. } | TopologySpec::Line { bidirectional, .. } => {
                n * if *bidirectional { 2.0 } else { 1.0 }
            }
            TopologySpec::Star { .. } => n,
            TopologySpec::Complete { .. } => n * (n - 1.0).max(0.0),
            TopologySpec::KNearest { k, mutual, .. } => {
                n * (*k as f64).min((n - 1.0).max(0.0)) * if *mutual { 2.0 } else { 1.0 }
            }
            TopologySpec::Random { probability, .. } => {
                let p = if probability.is_finite() { probability.clamp(0.0, 1.0) } else { 1.0 };
                n + p * n * (n - 1.0).max(0.0)
            }
        }
    }

    /// Builds the topology for agents at `initial` positions (the number of agents is
    /// `initial.len()`); a random topology without a seed of its own uses `default_seed`
    /// ([`Scenario::topology`] passes the one `simulation.seed` implies). Call
    /// [`Scenario::validate`] first for messages with key paths.
    pub fn build(&self, initial: &[Vec3], default_seed: u64) -> Result<Topology, BuildError> {
        let n = initial.len();
        let name = self.name().to_string();
        let in_range = |id: usize, what: &str, key: &str| {
            if id == 0 || id > n {
                Err(BuildError::at(key, format!("topology {name}: {what} {id} is outside 1..={n}")))
            } else {
                Ok(id - 1)
            }
        };
        let both = |edges: Vec<Edge>, bidirectional: bool| {
            if !bidirectional {
                return edges;
            }
            let back: Vec<Edge> = edges.iter().map(|e| Edge { from: e.to, to: e.from, weight: e.weight }).collect();
            let mut all = edges;
            for b in back {
                if !all.iter().any(|e| e.from == b.from && e.to == b.to) {
                    all.push(b);
                }
            }
            all
        };
        let r = match self {
            TopologySpec::Edges { edges, weights, .. } => {
                if let Some(w) = weights {
                    if w.len() != edges.len() {
                        let why = format!("topology {name}: {} weights for {} edges", w.len(), edges.len());
                        return Err(BuildError::at("weights", why));
                    }
                }
                let mut list = Vec::with_capacity(edges.len());
                for (k, e) in edges.iter().enumerate() {
                    let weight = weights.as_ref().map_or(1.0, |w| w[k]);
                    let key = format!("edges[{k}]");
                    list.push(Edge {
                        from: in_range(e[0], "agent", &key)?,
                        to: in_range(e[1], "agent", &key)?,
                        weight,
                    });
                }
                Topology::from_edges(name.clone(), n, &list)
            }
            TopologySpec::Ring { weight, bidirectional, .. } => {
                let edges: Vec<Edge> = if n < 2 {
                    Vec::new()
                } else {
                    (0..n).map(|j| Edge { from: j, to: (j + 1) % n, weight: *weight }).collect()
                };
                Topology::from_edges(name.clone(), n, &both(edges, *bidirectional && n > 2))
            }
            TopologySpec::Star { centre, weight, .. } => {
                let c = in_range(*centre, "star centre", "centre")?;
                let edges: Vec<Edge> =
                    (0..n).filter(|&i| i != c).map(|i| Edge { from: c, to: i, weight: *weight }).collect();
                Topology::from_edges(name.clone(), n, &edges)
            }
            TopologySpec::Complete { weight, .. } => {
                let mut edges = Vec::with_capacity(n * n.saturating_sub(1));
                for i in 0..n {
                    for j in (0..n).filter(|&j| j != i) {
                        edges.push(Edge { from: j, to: i, weight: *weight });
                    }
                }
                Topology::from_edges(name.clone(), n, &edges)
            }
            TopologySpec::Line { weight, bidirectional, .. } => {
                let edges: Vec<Edge> = (1..n).map(|i| Edge { from: i - 1, to: i, weight: *weight }).collect();
                Topology::from_edges(name.clone(), n, &both(edges, *bidirectional))
            }
            TopologySpec::KNearest { k, weight, mutual, .. } => {
                Topology::k_nearest(name.clone(), initial, *k, *weight, *mutual)
            }
            TopologySpec::Random { seed, root, probability, weight, weight_max, .. } => {
                let r = in_range(*root, "root", "root")?;
                let hi = weight_max.unwrap_or(*weight);
                if !(hi.is_finite() && hi >= *weight) {
                    let why = format!("topology {name}: weight_max {hi} is below weight {weight}");
                    return Err(BuildError::at("weight_max", why));
                }
                Topology::random_spanning(name.clone(), n, r, *probability, *weight, hi, seed.unwrap_or(default_seed))
            }
        };
        r.map_err(|e| BuildError::at("", format!("topology {name}: {e}")))
    }
}

/// A single dwell or one per entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, expecting = "a dwell in seconds, or a list of dwells (one per cycle entry)")]
pub enum Dwell {
    /// The same dwell for every entry (s).
    One(f64),
    /// One dwell per entry (s).
    Each(Vec<f64>),
}

/// One row of an explicit switching table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableEntry {
    /// Switch time (s).
    pub time_s: f64,
    /// Topology name active from then on.
    pub topology: String,
}

/// The switching signal, naming topologies (model §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SwitchingSpec {
    /// Cycle through `cycle`, `dwell_s` in each.
    Periodic {
        /// Topology names in cycle order.
        cycle: Vec<String>,
        /// Dwell per entry (s).
        dwell_s: Dwell,
    },
    /// Explicit (time, topology) table; the first at 0 s.
    Table {
        /// Entries in time order.
        entries: Vec<TableEntry>,
    },
    /// Seeded random switching with a minimum dwell.
    Random {
        /// Topology names to draw from (default: all).
        #[serde(default)]
        topologies: Vec<String>,
        /// Minimum dwell (s).
        min_dwell_s: f64,
        /// Maximum dwell (s).
        max_dwell_s: f64,
        /// Seed (default: `simulation.seed`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        seed: Option<u64>,
    },
}

/// Centre trajectory kinds (`kind` of a phase's `centre`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CentreKind {
    /// Per-axis polynomial plus sums of sinusoids (`x`, `y`, `z`); the default when `kind` is
    /// left out.
    Axes,
    /// A fixed `point`.
    Constant,
    /// `start + velocity·t`.
    Line,
    /// Horizontal circle about `origin`: `radius`, `omega`, `phase_deg`.
    Circle,
    /// A circle that climbs at `climb` m/s.
    Helix,
    /// A C² cubic spline through `points` at `times_s`.
    Waypoints,
}

impl CentreKind {
    /// Name as written in files.
    pub fn as_str(self) -> &'static str {
        match self {
            CentreKind::Axes => "axes",
            CentreKind::Constant => "constant",
            CentreKind::Line => "line",
            CentreKind::Circle => "circle",
            CentreKind::Helix => "helix",
            CentreKind::Waypoints => "waypoints",
        }
    }

    /// The keys this kind takes: (required, optional), besides `kind` and `time_shift_s`.
    pub fn keys(self) -> (&'static [&'static str], &'static [&'static str]) {
        match self {
            CentreKind::Axes => (&[], &["x", "y", "z"]),
            CentreKind::Constant => (&["point"], &[]),
            CentreKind::Line => (&["start", "velocity"], &[]),
            CentreKind::Circle => (&["origin", "radius", "omega"], &["phase_deg"]),
            CentreKind::Helix => (&["origin", "radius", "omega", "climb"], &["phase_deg"]),
            CentreKind::Waypoints => (&["times_s", "points"], &["ends"]),
        }
    }

    /// Every kind.
    pub const ALL: [CentreKind; 6] = [
        CentreKind::Axes,
        CentreKind::Constant,
        CentreKind::Line,
        CentreKind::Circle,
        CentreKind::Helix,
        CentreKind::Waypoints,
    ];
}

/// A phase's centre trajectory c_k(t) as written in a file: `kind` plus that kind's keys
/// (see [`CentreKind::keys`]); all evaluated at t + `time_shift_s`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CentreSpec {
    /// The kind (default: `axes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<CentreKind>,
    /// axes: x(t) (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<AxisSignal>,
    /// axes: y(t) (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<AxisSignal>,
    /// axes: z(t) (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<AxisSignal>,
    /// constant: the point (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point: Option<[f64; 3]>,
    /// line: position at t = 0 (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<[f64; 3]>,
    /// line: velocity (m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 3]>,
    /// circle, helix: the circle's centre (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<[f64; 3]>,
    /// circle, helix: radius (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// circle, helix: angular rate (rad/s; positive is counter-clockwise seen from above).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<f64>,
    /// circle, helix: angle at t = 0 (deg from +x) (default: 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase_deg: Option<f64>,
    /// helix: climb rate (m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub climb: Option<f64>,
    /// waypoints: times (s), strictly increasing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub times_s: Option<Vec<f64>>,
    /// waypoints: points (m), one per time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<Vec<[f64; 3]>>,
    /// waypoints: `rest` (zero velocity at the ends; default) or `natural`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ends: Option<WaypointEnds>,
    /// Evaluate the centre at t + shift (s) (default: 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_shift_s: Option<f64>,
}

impl CentreSpec {
    /// The kind, `axes` when left out.
    pub fn kind(&self) -> CentreKind {
        self.kind.unwrap_or(CentreKind::Axes)
    }

    /// Keys that are set, besides `kind` and `time_shift_s`.
    pub fn keys_set(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        let mut add = |set: bool, k: &'static str| {
            if set {
                v.push(k)
            }
        };
        add(self.x.is_some(), "x");
        add(self.y.is_some(), "y");
        add(self.z.is_some(), "z");
        add(self.point.is_some(), "point");
        add(self.start.is_some(), "start");
        add(self.velocity.is_some(), "velocity");
        add(self.origin.is_some(), "origin");
        add(self.radius.is_some(), "radius");
        add(self.omega.is_some(), "omega");
        add(self.phase_deg.is_some(), "phase_deg");
        add(self.climb.is_some(), "climb");
        add(self.times_s.is_some(), "times_s");
        add(self.points.is_some(), "points");
        add(self.ends.is_some(), "ends");
        v
    }

    /// The evaluable centre. Call [`Scenario::validate`] first for messages with key paths.
    pub fn build(&self) -> Result<Centre, BuildError> {
        let kind = self.kind();
        let (required, optional) = kind.keys();
        for k in self.keys_set() {
            if !required.contains(&k) && !optional.contains(&k) {
                return Err(BuildError::at(
                    k,
                    format!("key `{k}` does not apply to a centre of kind `{}`", kind.as_str()),
                ));
            }
        }
        let missing = |k: &str| BuildError::at(k, format!("missing required key `{k}`"));
        let need3 = |v: Option<[f64; 3]>, k: &str| v.map(Vec3::from).ok_or_else(|| missing(k));
        let need = |v: Option<f64>, k: &str| v.ok_or_else(|| missing(k));
        let mut c = match kind {
            CentreKind::Axes => Centre {
                x: self.x.clone().unwrap_or_default(),
                y: self.y.clone().unwrap_or_default(),
                z: self.z.clone().unwrap_or_default(),
                ..Centre::default()
            },
            CentreKind::Constant => Centre::constant(need3(self.point, "point")?),
            CentreKind::Line => Centre::line(need3(self.start, "start")?, need3(self.velocity, "velocity")?),
            CentreKind::Circle | CentreKind::Helix => {
                let climb = if kind == CentreKind::Helix { need(self.climb, "climb")? } else { 0.0 };
                Centre::helix(
                    need3(self.origin, "origin")?,
                    need(self.radius, "radius")?,
                    need(self.omega, "omega")?,
                    self.phase_deg.unwrap_or(0.0) * PI / 180.0,
                    climb,
                )
            }
            CentreKind::Waypoints => {
                let times = self.times_s.clone().ok_or_else(|| missing("times_s"))?;
                let points = self.points.clone().ok_or_else(|| missing("points"))?;
                let path = WaypointPath::new(times, points, self.ends.unwrap_or_default());
                Centre::waypoints(path.map_err(|e| BuildError::at("points", e.to_string()))?)
            }
        };
        c.time_shift_s = self.time_shift_s.unwrap_or(0.0);
        Ok(c)
    }

    /// A fixed point.
    pub fn constant(p: [f64; 3]) -> Self {
        Self { kind: Some(CentreKind::Constant), point: Some(p), ..Self::default() }
    }

    /// Per-axis signals.
    pub fn axes(x: AxisSignal, y: AxisSignal, z: AxisSignal) -> Self {
        Self { kind: None, x: Some(x), y: Some(y), z: Some(z), ..Self::default() }
    }
}

/// One formation phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseSpec {
    /// Start time t_k (s); the first phase starts at 0.
    pub start_s: f64,
    /// Centre trajectory c_k(t).
    pub centre: CentreSpec,
    /// Formation shape (offsets from the centre).
    pub shape: Shape,
    /// How this phase begins (default: hard).
    #[serde(default)]
    pub transition: Transition,
}

/// A scenario that does not validate or assemble: every problem found, with key paths.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ScenarioError(pub Validation);

/// A scenario that could not be loaded: TOML that is not a scenario, or an unknown built-in
/// name. (A scenario that loads can still fail [`Scenario::validate`].)
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LoadError {
    /// The text is not TOML, or not a scenario: a syntax error, a missing or unknown key, a
    /// value of the wrong type.
    #[error("{}{message}", line_col.map_or(String::new(), |(l, c)| format!("line {l}, column {c}: ")))]
    Toml {
        /// toml's message, without its position.
        message: String,
        /// Where in the text (1-based line and column, the column counted in characters), when
        /// toml knows.
        line_col: Option<(usize, usize)>,
    },
    /// No built-in scenario has this name.
    #[error(
        "`{name}` is not a built-in scenario (built-ins: {}){}",
        Scenario::builtin_names().join(", "),
        suggestion.as_ref().map_or(String::new(), |s| format!("; did you mean `{s}`?"))
    )]
    UnknownBuiltin {
        /// The name asked for.
        name: String,
        /// The closest built-in name, if one is close.
        suggestion: Option<String>,
    },
}

/// 1-based line and column (in characters) of byte offset `at` of `text`.
fn line_col(text: &str, at: usize) -> (usize, usize) {
    let mut at = at.min(text.len());
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

impl Scenario {
    /// Parses a scenario from TOML text (the format of `docs/scenario.md`). This checks the
    /// syntax, the keys and the types only; [`Scenario::validate`] and [`Scenario::build`]
    /// check the meaning.
    ///
    /// ```
    /// use skein::scenario::{LoadError, Scenario};
    ///
    /// let text = r#"
    /// name = "pair"
    /// gains = { k1 = 1.0, k2 = 2.0, k3 = 0.5, k4 = 1.0 }
    /// agents = [{ p = [0.0, 0.0, 2.0] }, { p = [4.0, 0.0, 2.0] }]
    /// topologies = [{ kind = "complete", name = "all" }]
    /// simulation = { duration_s = 1.0 }
    ///
    /// [[phases]]
    /// start_s = 0.0
    /// centre = { kind = "constant", point = [2.0, 0.0, 2.0] }
    /// shape = { kind = "line", spacing = 3.0, direction = [1.0, 0.0, 0.0] }
    /// "#;
    /// let scenario = Scenario::from_toml_str(text)?;
    /// assert_eq!(scenario.agent_count(), 2);
    /// let summary = scenario.build()?.run(&mut skein::sim::NoObserver);
    /// assert_eq!(summary.violations, 0);
    ///
    /// // A misspelt key is reported with its place in the text.
    /// let err = Scenario::from_toml_str("name = \"x\"\ngians = {}\n").unwrap_err();
    /// assert!(matches!(err, LoadError::Toml { line_col: Some((2, 1)), .. }), "{err}");
    /// assert!(err.to_string().contains("unknown field `gians`"));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_toml_str(text: &str) -> Result<Scenario, LoadError> {
        toml::from_str(text).map_err(|e| LoadError::Toml {
            message: e.message().trim().to_string(),
            line_col: e.span().map(|s| line_col(text, s.start)),
        })
    }

    /// A built-in scenario by name: one of [`Scenario::builtin_names`] — the files of the
    /// repository's `scenarios/` folder (such as `paper`, the paper's Section 5 simulation) and
    /// the generated `sphere-swap` at its default size (see [`crate::builtin`]). An unknown
    /// name is an error that lists the built-ins and suggests the closest.
    ///
    /// ```
    /// use skein::scenario::Scenario;
    ///
    /// // The paper's scenario, cut to its first second.
    /// let paper = Scenario::builtin("paper")?.with_duration(1.0);
    /// let summary = paper.build()?.run(&mut skein::sim::NoObserver);
    /// assert_eq!(summary.agents, 5);
    /// assert!(summary.min_distance_m >= 2.0);
    ///
    /// let err = Scenario::builtin("papr").unwrap_err();
    /// assert!(err.to_string().contains("did you mean `paper`?"));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn builtin(name: &str) -> Result<Scenario, LoadError> {
        if let Some((_, text)) = crate::builtin::FILES.iter().find(|(n, _)| *n == name) {
            return Scenario::from_toml_str(text);
        }
        if let Some((_, make, agents)) = crate::builtin::GENERATED.iter().find(|g| g.0 == name) {
            return Ok(make(*agents));
        }
        Err(LoadError::UnknownBuiltin {
            name: name.to_string(),
            suggestion: did_you_mean(name, Scenario::builtin_names().iter().copied()).map(str::to_string),
        })
    }

    /// The names [`Scenario::builtin`] knows: the TOML files first, then the generated ones.
    pub fn builtin_names() -> &'static [&'static str] {
        crate::builtin::NAMES
    }

    /// This scenario with a horizon of `duration_s` (s; a multiple of `simulation.dt_s`).
    /// Steady-state windows are left as they are: a window past the new end is measured up to
    /// the end, or has no samples at all, and validation warns of either.
    pub fn with_duration(mut self, duration_s: f64) -> Self {
        self.simulation.duration_s = duration_s;
        self
    }

    /// This scenario with `simulation.seed` = `seed`, which seeds every random part (random
    /// topologies and switching without a seed of their own).
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.simulation.seed = seed;
        self
    }

    /// Number of agents.
    pub fn agent_count(&self) -> usize {
        self.agents.len()
    }

    /// Initial positions (m).
    pub fn initial_positions(&self) -> Vec<Vec3> {
        self.agents.iter().map(|a| Vec3::from(a.p)).collect()
    }

    fn mode_index(&self, name: &str) -> Result<usize, BuildError> {
        self.topologies.iter().position(|t| t.name() == name).ok_or_else(|| {
            BuildError::at("switching", format!("switching names topology `{name}`, which is not defined"))
        })
    }

    /// The switching signal with topology names resolved to indices.
    pub fn switching_signal(&self) -> Result<SwitchingSignal, BuildError> {
        Ok(match &self.switching {
            None => SwitchingSignal::Table { entries: vec![(0.0, 0)] },
            Some(SwitchingSpec::Periodic { cycle, dwell_s }) => SwitchingSignal::Periodic {
                modes: cycle.iter().map(|n| self.mode_index(n)).collect::<Result<_, _>>()?,
                dwell_s: match dwell_s {
                    Dwell::One(d) => vec![*d],
                    Dwell::Each(v) => {
                        if v.len() != cycle.len() {
                            let why = format!("switching: {} dwells for a cycle of {}", v.len(), cycle.len());
                            return Err(BuildError::at("switching.dwell_s", why));
                        }
                        v.clone()
                    }
                },
            },
            Some(SwitchingSpec::Table { entries }) => SwitchingSignal::Table {
                entries: entries
                    .iter()
                    .map(|e| Ok((e.time_s, self.mode_index(&e.topology)?)))
                    .collect::<Result<_, BuildError>>()?,
            },
            Some(SwitchingSpec::Random { topologies, min_dwell_s, max_dwell_s, seed }) => SwitchingSignal::Random {
                modes: if topologies.is_empty() {
                    (0..self.topologies.len()).collect()
                } else {
                    topologies.iter().map(|n| self.mode_index(n)).collect::<Result<_, _>>()?
                },
                min_dwell_s: *min_dwell_s,
                max_dwell_s: *max_dwell_s,
                seed: seed.unwrap_or(self.simulation.seed),
            },
        })
    }

    /// The topology set.
    pub fn build_topologies(&self) -> Result<Vec<Topology>, BuildError> {
        let initial = self.initial_positions();
        (0..self.topologies.len()).map(|k| self.topology(k, &initial)).collect()
    }

    /// Topology `k` for agents at `initial`, a random one without its own seed seeded from
    /// `simulation.seed` (+ the number of random topologies before it).
    pub fn topology(&self, k: usize, initial: &[Vec3]) -> Result<Topology, BuildError> {
        let before = self.topologies[..k].iter().filter(|t| matches!(t, TopologySpec::Random { .. })).count();
        let seed = self.simulation.seed.wrapping_add(before as u64);
        self.topologies[k].build(initial, seed).map_err(|e| e.under(&format!("topologies[{k}]")))
    }

    /// The formation plan.
    pub fn build_plan(&self) -> Result<FormationPlan, BuildError> {
        let n = self.agent_count();
        let phases = self
            .phases
            .iter()
            .enumerate()
            .map(|(k, ph)| {
                Ok(Phase {
                    start_s: ph.start_s,
                    centre: ph.centre.build().map_err(|e| e.under(&format!("phases[{k}].centre")))?,
                    offsets: ph
                        .shape
                        .offsets(n)
                        .map_err(|e| BuildError::at(format!("phases[{k}].shape"), e.to_string()))?,
                    transition: ph.transition,
                })
            })
            .collect::<Result<Vec<_>, BuildError>>()?;
        FormationPlan::new(n, phases).map_err(|e| BuildError::at("phases", e.to_string()))
    }

    /// What the world perturbs: `[disturbances]`, `[links]` and `[[dropouts]]` together.
    pub fn perturbations(&self) -> Perturbations {
        Perturbations {
            disturbances: self.disturbances.clone().unwrap_or_default(),
            links: self.links.clone(),
            dropouts: self.dropouts.clone(),
        }
    }

    /// The safety settings with the agents' own acceleration bounds filled in.
    pub fn safety_settings(&self) -> SafetySettings {
        let mut s = self.safety.clone();
        s.agent_accel_max = if self.agents.iter().any(|a| a.accel_max.is_some()) {
            self.agents.iter().map(|a| a.accel_max).collect()
        } else {
            Vec::new()
        };
        s
    }

    /// Checks everything without building, with the default [`Limits`].
    pub fn validate(&self) -> Validation {
        self.validate_with(&Limits::default())
    }

    /// Checks everything without building: every problem, with key paths.
    pub fn validate_with(&self, limits: &Limits) -> Validation {
        validate::validate(self, limits)
    }

    /// What a run of this scenario needs (memory, work, output size); see [`Limits`].
    pub fn resources(&self) -> ResourceEstimate {
        validate::estimate(self)
    }

    /// Validates (default [`Limits`]) and assembles the system, returning the warnings too.
    pub fn check(&self) -> Result<(System, Validation), ScenarioError> {
        self.check_with(&Limits::default())
    }

    /// Validates and assembles the system, returning the warnings too. Anything the assembly
    /// still rejects is reported as a diagnostic at the closest key path.
    pub fn check_with(&self, limits: &Limits) -> Result<(System, Validation), ScenarioError> {
        let mut v = self.validate_with(limits);
        if v.has_errors() {
            return Err(ScenarioError(v));
        }
        match self.assemble(DoubleIntegrator) {
            Ok(system) => Ok((system, v)),
            Err(d) => {
                v.diagnostics.push(*d);
                Err(ScenarioError(v))
            }
        }
    }

    /// Validates and assembles the system.
    pub fn build(&self) -> Result<System, ScenarioError> {
        self.check().map(|(s, _)| s)
    }

    /// Validates and assembles the system with agents that are `plant`s instead of the
    /// double integrator (see `examples/custom_plant.rs`).
    pub fn build_with_plant<P: Plant>(&self, plant: P) -> Result<System<P>, ScenarioError> {
        let mut v = self.validate();
        if v.has_errors() {
            return Err(ScenarioError(v));
        }
        self.assemble(plant).map_err(|d| {
            v.diagnostics.push(*d);
            ScenarioError(v)
        })
    }

    fn assemble<P: Plant>(&self, plant: P) -> Result<System<P>, Box<Diagnostic>> {
        let at = |path: &str, e: String| Box::new(Diagnostic::error(KeyPath::parse(path), e));
        let placed = |e: BuildError| at(&e.key, e.message);
        let parts = SystemParts {
            name: self.name.clone(),
            initial_p: self.initial_positions(),
            initial_v: self.agents.iter().map(|a| Vec3::from(a.v)).collect(),
            topologies: self.build_topologies().map_err(placed)?,
            switching: self.switching_signal().map_err(placed)?,
            plan: self.build_plan().map_err(placed)?,
            gains: self.gains,
            safety: self.safety_settings(),
            sim: self.simulation.clone(),
            perturbations: self.perturbations(),
        };
        System::with_plant(parts, plant).map_err(|e| at(&e.key(), e.to_string()))
    }
}

#[cfg(test)]
mod tests;
