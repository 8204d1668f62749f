//! Scenario descriptions: serde data that builds a [`System`] (the file format is documented in
//! `docs/scenario.md`). Agents are numbered from 1 in scenarios, as in the paper; the library
//! uses 0-based indices inside.

use crate::graph::{Edge, GraphError, Topology};
use crate::protocol::Gains;
use crate::reference::{Centre, FormationPlan, Phase, ReferenceError, Shape, Transition};
use crate::safety::SafetySettings;
use crate::sim::{SimError, SimSettings, System, SystemParts};
use crate::switching::SwitchingSignal;
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name used in reports and the default output folder.
    pub name: String,
    /// Free text (default: empty).
    #[serde(default)]
    pub description: String,
    /// Agents and their initial states, agent 1 first.
    pub agents: Vec<AgentSpec>,
    /// Protocol gains k1..k4.
    pub gains: Gains,
    /// The topology set.
    pub topologies: Vec<TopologySpec>,
    /// The switching signal over the topologies (default: the first topology for ever).
    #[serde(default)]
    pub switching: Option<SwitchingSpec>,
    /// Formation phases in time order.
    pub phases: Vec<PhaseSpec>,
    /// The safety filter (default: SPEC §7's settings).
    #[serde(default)]
    pub safety: SafetySettings,
    /// Step, horizon, windows.
    pub simulation: SimSettings,
}

/// One agent's initial state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Initial position (m).
    pub p: [f64; 3],
    /// Initial velocity (m/s) (default: at rest).
    #[serde(default)]
    pub v: [f64; 3],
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
        #[serde(default)]
        weights: Option<Vec<f64>>,
    },
    /// Directed ring 1 → 2 → … → N → 1.
    Ring {
        /// Name.
        name: String,
    },
    /// Star: `centre` sends to everyone.
    Star {
        /// Name.
        name: String,
        /// The centre agent, 1-based (default: 1).
        #[serde(default = "one")]
        centre: usize,
    },
    /// Every ordered pair.
    Complete {
        /// Name.
        name: String,
    },
    /// Path 1 → 2 → … → N.
    Line {
        /// Name.
        name: String,
    },
}

fn one() -> usize {
    1
}

impl TopologySpec {
    /// The topology's name.
    pub fn name(&self) -> &str {
        match self {
            TopologySpec::Edges { name, .. }
            | TopologySpec::Ring { name }
            | TopologySpec::Star { name, .. }
            | TopologySpec::Complete { name }
            | TopologySpec::Line { name } => name,
        }
    }

    /// Builds the topology for `n` agents.
    pub fn build(&self, n: usize) -> Result<Topology, ScenarioError> {
        let name = self.name().to_string();
        let ctx = |e: GraphError| ScenarioError::Topology { name: name.clone(), source: e };
        match self {
            TopologySpec::Edges { edges, weights, .. } => {
                if let Some(w) = weights {
                    if w.len() != edges.len() {
                        return Err(ScenarioError::Invalid(format!(
                            "topology {name}: {} weights for {} edges",
                            w.len(),
                            edges.len()
                        )));
                    }
                }
                let mut list = Vec::with_capacity(edges.len());
                for (k, e) in edges.iter().enumerate() {
                    if e[0] == 0 || e[1] == 0 || e[0] > n || e[1] > n {
                        return Err(ScenarioError::Invalid(format!(
                            "topology {name}: edge [{}, {}] names an agent outside 1..{n}",
                            e[0], e[1]
                        )));
                    }
                    let weight = weights.as_ref().map_or(1.0, |w| w[k]);
                    list.push(Edge { from: e[0] - 1, to: e[1] - 1, weight });
                }
                Topology::from_edges(name.clone(), n, &list).map_err(ctx)
            }
            TopologySpec::Ring { .. } => Topology::ring(name.clone(), n).map_err(ctx),
            TopologySpec::Star { centre, .. } => {
                if *centre == 0 || *centre > n {
                    return Err(ScenarioError::Invalid(format!(
                        "topology {name}: star centre {centre} is outside 1..{n}"
                    )));
                }
                Topology::star(name.clone(), n, centre - 1).map_err(ctx)
            }
            TopologySpec::Complete { .. } => Topology::complete(name.clone(), n).map_err(ctx),
            TopologySpec::Line { .. } => Topology::line(name.clone(), n).map_err(ctx),
        }
    }
}

/// A single dwell or one per entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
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

/// The switching signal, naming topologies (SPEC §2).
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
        /// Seed (default: 0).
        #[serde(default)]
        seed: u64,
    },
}

/// One formation phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseSpec {
    /// Start time t_k (s); the first phase starts at 0.
    pub start_s: f64,
    /// Centre trajectory c_k(t).
    pub centre: Centre,
    /// Formation shape (offsets from the centre).
    pub shape: Shape,
    /// How this phase begins (default: hard).
    #[serde(default)]
    pub transition: Transition,
}

/// Errors in a scenario (caller mistakes), each naming what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// A semantic error described in words.
    #[error("{0}")]
    Invalid(String),
    /// A topology could not be built.
    #[error("topology {name}: {source}")]
    Topology { name: String, source: GraphError },
    /// A phase or shape is invalid.
    #[error("phases: {0}")]
    Reference(#[from] ReferenceError),
    /// The assembled system is invalid.
    #[error("{0}")]
    System(#[from] SimError),
}

impl Scenario {
    /// Number of agents.
    pub fn agent_count(&self) -> usize {
        self.agents.len()
    }

    fn mode_index(&self, name: &str) -> Result<usize, ScenarioError> {
        self.topologies.iter().position(|t| t.name() == name).ok_or_else(|| {
            let known: Vec<&str> = self.topologies.iter().map(|t| t.name()).collect();
            ScenarioError::Invalid(format!(
                "switching names topology `{name}`, which is not defined (defined: {})",
                known.join(", ")
            ))
        })
    }

    /// The switching signal with topology names resolved to indices.
    pub fn switching_signal(&self) -> Result<SwitchingSignal, ScenarioError> {
        Ok(match &self.switching {
            None => SwitchingSignal::Table { entries: vec![(0.0, 0)] },
            Some(SwitchingSpec::Periodic { cycle, dwell_s }) => SwitchingSignal::Periodic {
                modes: cycle.iter().map(|n| self.mode_index(n)).collect::<Result<_, _>>()?,
                dwell_s: match dwell_s {
                    Dwell::One(d) => vec![*d],
                    Dwell::Each(v) => {
                        if v.len() != cycle.len() {
                            return Err(ScenarioError::Invalid(format!(
                                "switching: {} dwells for a cycle of {}",
                                v.len(),
                                cycle.len()
                            )));
                        }
                        v.clone()
                    }
                },
            },
            Some(SwitchingSpec::Table { entries }) => SwitchingSignal::Table {
                entries: entries
                    .iter()
                    .map(|e| Ok((e.time_s, self.mode_index(&e.topology)?)))
                    .collect::<Result<_, ScenarioError>>()?,
            },
            Some(SwitchingSpec::Random { topologies, min_dwell_s, max_dwell_s, seed }) => SwitchingSignal::Random {
                modes: if topologies.is_empty() {
                    (0..self.topologies.len()).collect()
                } else {
                    topologies.iter().map(|n| self.mode_index(n)).collect::<Result<_, _>>()?
                },
                min_dwell_s: *min_dwell_s,
                max_dwell_s: *max_dwell_s,
                seed: *seed,
            },
        })
    }

    /// The topology set.
    pub fn build_topologies(&self) -> Result<Vec<Topology>, ScenarioError> {
        let n = self.agent_count();
        let mut seen = std::collections::HashSet::new();
        for t in &self.topologies {
            if !seen.insert(t.name()) {
                return Err(ScenarioError::Invalid(format!("topology name `{}` is used twice", t.name())));
            }
        }
        self.topologies.iter().map(|t| t.build(n)).collect()
    }

    /// The formation plan.
    pub fn build_plan(&self) -> Result<FormationPlan, ScenarioError> {
        let n = self.agent_count();
        let phases = self
            .phases
            .iter()
            .map(|ph| {
                Ok(Phase {
                    start_s: ph.start_s,
                    centre: ph.centre.clone(),
                    offsets: ph.shape.offsets(n)?,
                    transition: ph.transition,
                })
            })
            .collect::<Result<Vec<_>, ReferenceError>>()?;
        Ok(FormationPlan::new(n, phases)?)
    }

    /// Validates everything and assembles the system.
    pub fn build(&self) -> Result<System, ScenarioError> {
        for (k, a) in self.agents.iter().enumerate() {
            if !a.p.iter().chain(&a.v).all(|c| c.is_finite()) {
                return Err(ScenarioError::Invalid(format!("agents[{}]: initial state must be finite", k + 1)));
            }
        }
        let parts = SystemParts {
            name: self.name.clone(),
            initial_p: self.agents.iter().map(|a| Vec3::from(a.p)).collect(),
            initial_v: self.agents.iter().map(|a| Vec3::from(a.v)).collect(),
            topologies: self.build_topologies()?,
            switching: self.switching_signal()?,
            plan: self.build_plan()?,
            gains: self.gains,
            safety: self.safety.clone(),
            sim: self.simulation.clone(),
        };
        Ok(System::new(parts)?)
    }
}
