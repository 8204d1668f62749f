//! Built-in scenarios: the TOML texts of the repository's `scenarios/` folder ([`FILES`]) and
//! scenarios generated in code for a chosen number of agents ([`GENERATED`]). Load one by name
//! with [`Scenario::builtin`].
//!
//! # `sphere-swap`
//!
//! N agents start on a spherical shell (a Fibonacci lattice, [`Shape::Sphere`]) and fly to
//! their antipodes, every straight path through the centre at the same time — the hardest
//! crossing there is, and a certain deadlock for a plain CBF-QP. It scales: the shell radius
//! grows with N so that the shell area per agent stays fixed,
//!
//! ```text
//!   4π R² = N · A   ⇒   R = √(N·A / 4π),    A = area_per_agent_m2 (default 16 m²),
//! ```
//!
//! i.e. neighbours on the shell stay about √A ≈ 4 m apart for any N, and whatever crowd forms
//! at the centre is held apart by the safety distance itself, so every agent senses a bounded
//! number of others. (R is never below 2·D_s, which matters only for a handful of agents.)
//! The reference is a smooth phase change (model §4) from the shell to the antipodal shell
//! over T = 3.75·R / v_peak (so the quintic blend's peak reference speed is v_peak, default
//! 2 m/s), starting at 1 s, then `settle_s` of hold; the centre is fixed at (0, 0, R + 2) so
//! every agent stays above z = 2 m. Samples are recorded every 10 steps (0.1 s); metrics are
//! measured at every step.
//!
//! The safety filter is decentralized (model §7: each agent solves its own 3-variable QP) with
//! a finite sensing range, R_sense = 4 m = 2·D_s, so that even a crowd packed at D_s = 2 m
//! leaves each agent a few dozen sensed neighbours. Three choices follow from the crossing:
//! - **A speed limit from the sensing range**, as in every scenario with a finite range. The
//!   CBF only protects a pair from the moment it is sensed, and only if ψ₁ = ḣ + γh ≥ 0 then:
//!   at distance R closing at w that needs w ≤ γ(R² − D²)/(2R). Agents that fell behind their
//!   reference in the jam sprint after it (the protocol feeds back k1·e), so each agent is
//!   held to [`SafetySettings::sensing_speed_cap`] (7.4 m/s with γ = 12 /s, R = 4 m, D = 2 m,
//!   dt = 0.01 s).
//! - **Brake-split shares** ([`ShareRule::Brake`]): with fixed half shares a dense crowd closing
//!   from all sides makes agents' own QPs infeasible (each is counted on to get out of the way
//!   of neighbours on opposite sides); splitting every pair's bound around the common braking
//!   fallback keeps every agent's QP feasible.
//! - The dedicated dual active-set solver, and the general deadlock rule of
//!   [`crate::safety::deadlock`], switched on with its default parameters (nothing is tuned
//!   to this scenario).
//!
//! The formation protocol uses the paper's gains on a directed ring 1 → 2 → … → N → 1.

use crate::protocol::Gains;
use crate::reference::{Shape, Transition};
use crate::safety::{DeadlockSettings, FilterMode, SafetySettings, ShareRule, SolverChoice};
use crate::scenario::{AgentSpec, CentreSpec, PhaseSpec, Scenario, TopologySpec};
use crate::sim::SimSettings;
use crate::{tidy, Vec3};

/// Built-in scenarios given as TOML texts: (name, text). The files `scenarios/NAME.toml` of
/// the repository are these very texts, compiled in.
pub const FILES: &[(&str, &str)] = &[
    ("paper", include_str!("../../../scenarios/paper.toml")),
    ("paper-plus", include_str!("../../../scenarios/paper-plus.toml")),
    ("paper-robust", include_str!("../../../scenarios/paper-robust.toml")),
    ("head-on", include_str!("../../../scenarios/head-on.toml")),
    ("sphere-swap-20", include_str!("../../../scenarios/sphere-swap-20.toml")),
    ("hard-switch", include_str!("../../../scenarios/hard-switch.toml")),
    ("broken-tree", include_str!("../../../scenarios/broken-tree.toml")),
    ("obstacles", include_str!("../../../scenarios/obstacles.toml")),
    ("survey", include_str!("../../../scenarios/survey.toml")),
];

/// A scenario generator: the scenario for a number of agents.
pub type Generator = fn(usize) -> Scenario;

/// Built-in scenarios generated in code for a chosen number of agents: (name, generator,
/// default number of agents). [`Scenario::builtin`] uses the default.
pub const GENERATED: &[(&str, Generator, usize)] = &[("sphere-swap", sphere_swap, 1000)];

/// Every built-in name: [`FILES`] first, then [`GENERATED`], in table order.
pub(crate) const NAMES: &[&str] = &{
    let mut names = [""; FILES.len() + GENERATED.len()];
    let mut k = 0;
    while k < FILES.len() {
        names[k] = FILES[k].0;
        k += 1;
    }
    while k < names.len() {
        names[k] = GENERATED[k - FILES.len()].0;
        k += 1;
    }
    names
};

/// Parameters of the `sphere-swap` scenario (see the module docs; defaults in brackets).
#[derive(Debug, Clone, PartialEq)]
pub struct SphereSwap {
    /// Number of agents N.
    pub agents: usize,
    /// Shell area per agent A (m²) \[default: 16\].
    pub area_per_agent_m2: f64,
    /// Peak reference speed v_peak of the swap (m/s) \[default: 2\].
    pub peak_speed_mps: f64,
    /// Hold after the swap (s) \[default: 30\].
    pub settle_s: f64,
    /// Protocol gains [the paper's: k1 = 1, k2 = 2, k3 = 0.5, k4 = 1].
    pub gains: Gains,
    /// The safety filter [decentralized, R_sense = 4 m, γ = 12, brake-split shares, dual
    /// active-set, D_s = 2 m, deadlock rule on with a push of up to 1000 m/s², the
    /// sensing-speed limit]
    pub safety: SafetySettings,
    /// Control step (s) \[default: 0.01\].
    pub dt_s: f64,
}

impl SphereSwap {
    /// The defaults for `agents` agents.
    pub fn new(agents: usize) -> Self {
        Self {
            agents,
            area_per_agent_m2: 16.0,
            peak_speed_mps: 2.0,
            settle_s: 30.0,
            gains: Gains::PAPER,
            safety: SafetySettings {
                mode: FilterMode::Decentralized,
                sensing_range_m: Some(4.0),
                gamma: 12.0,
                share_rule: ShareRule::Brake,
                solver: SolverChoice::DualActiveSet,
                // Agents that fall behind in the jam have nominal inputs of about k1·2R
                // (230 m/s² at 10 000 agents): the default cap of 100 m/s² on the push
                // would leave a 10 000-agent jam unresolved at the end of the hold.
                deadlock: DeadlockSettings { max_accel_mps2: 1000.0, ..DeadlockSettings::on() },
                ..SafetySettings::default()
            },
            dt_s: 0.01,
        }
    }

    /// Shell radius R = max(√(N·A / 4π), 2·D_s) (m).
    pub fn radius_m(&self) -> f64 {
        (self.agents as f64 * self.area_per_agent_m2 / (4.0 * std::f64::consts::PI))
            .sqrt()
            .max(2.0 * self.safety.safety_distance_m)
    }

    /// Length of the smooth swap T = 3.75·R / v_peak, rounded up to a whole number of steps (s).
    pub fn swap_s(&self) -> f64 {
        let t = 3.75 * self.radius_m() / self.peak_speed_mps;
        tidy((t / self.dt_s).ceil() * self.dt_s)
    }

    /// When the swap starts (s).
    pub const START_S: f64 = 1.0;

    /// Whole horizon: start + swap + settle, a whole number of steps (s).
    pub fn duration_s(&self) -> f64 {
        let steps = ((Self::START_S + self.swap_s() + self.settle_s) / self.dt_s - 1e-9).ceil();
        tidy(steps * self.dt_s)
    }

    /// Start of the steady-state window (s): the last third of the settle time. The reference
    /// is still at the end of the swap, but a crowd that jammed in the middle needs the first
    /// part of the hold to untangle, and a window that opened when the reference stopped
    /// would measure the jam, not the formation.
    pub fn window_start_s(&self) -> f64 {
        let start = Self::START_S + self.swap_s() + self.settle_s * 2.0 / 3.0;
        tidy((start / self.dt_s).round() * self.dt_s)
    }

    /// The scenario.
    pub fn scenario(&self) -> Scenario {
        let n = self.agents;
        let r = self.radius_m();
        let safety = self.safety.clone();
        let shell = Shape::Sphere { radius: r }.offsets(n).unwrap_or_default();
        let centre = CentreSpec::constant([0.0, 0.0, r + 2.0]);
        let start: Vec<[f64; 3]> = shell.iter().map(|o| [o.x, o.y, o.z]).collect();
        let goal: Vec<[f64; 3]> = shell.iter().map(|o| [-o.x, -o.y, -o.z]).collect();
        let swap = self.swap_s();
        Scenario {
            name: "sphere-swap".into(),
            description: format!(
                "{n} agents on a shell of radius {r:.1} m fly to their antipodes through the centre in {swap:.1} s"
            ),
            agents: start.iter().map(|o| AgentSpec::at([o[0], o[1], o[2] + r + 2.0])).collect(),
            gains: self.gains,
            topologies: vec![TopologySpec::Ring { name: "ring".into(), weight: 1.0, bidirectional: false }],
            switching: None,
            phases: vec![
                PhaseSpec {
                    start_s: 0.0,
                    centre: centre.clone(),
                    shape: Shape::Offsets { offsets: start },
                    transition: Transition::Hard,
                },
                PhaseSpec {
                    start_s: Self::START_S,
                    centre,
                    shape: Shape::Offsets { offsets: goal },
                    transition: Transition::Smooth { duration_s: swap },
                },
            ],
            safety,
            simulation: SimSettings {
                dt_s: self.dt_s,
                duration_s: self.duration_s(),
                record_every: 10,
                windows: vec![[self.window_start_s(), self.duration_s()]],
                seed: 0,
            },
            disturbances: None,
            links: None,
            dropouts: Vec::new(),
        }
    }
}

/// The `sphere-swap` scenario for `n` agents with the default parameters ([`SphereSwap`]).
pub fn sphere_swap(n: usize) -> Scenario {
    SphereSwap::new(n).scenario()
}

/// A swarm state for filter benchmarks: `n` agents on a cubic lattice of `spacing` (m),
/// jittered by up to ±15 % of it (so no two start closer than 0.7·spacing), with random
/// velocities up to 1 m/s and random nominal inputs up to 3 m/s², seeded. At spacing 3 m and
/// the sphere-swap filter (D_s = 2 m, R_sense = 4 m) each agent senses about a dozen others and
/// some rows bind — the density of a crowded crossing, fixed for every N.
pub fn jittered_swarm(n: usize, spacing: f64, seed: u64) -> (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let side = (n as f64).cbrt().ceil() as usize;
    let ball = |r: f64, rng: &mut rand_chacha::ChaCha8Rng| loop {
        let q = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if q.norm_squared() <= 1.0 {
            return q * r;
        }
    };
    let mut p = Vec::with_capacity(n);
    let mut v = Vec::with_capacity(n);
    let mut u = Vec::with_capacity(n);
    for k in 0..n {
        let (x, y, z) = (k % side, (k / side) % side, k / (side * side));
        let jitter =
            Vec3::new(rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15));
        p.push((Vec3::new(x as f64, y as f64, z as f64) + jitter) * spacing);
        v.push(ball(1.0, &mut rng));
        u.push(ball(3.0, &mut rng));
    }
    (p, v, u)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_on_the_shell_is_fixed() {
        for n in [100, 1000, 10000] {
            let s = SphereSwap::new(n);
            let r = s.radius_m();
            let area = 4.0 * std::f64::consts::PI * r * r / n as f64;
            assert!((area - 16.0).abs() < 1e-9, "{n}: {area}");
            let sc = s.scenario();
            assert_eq!(sc.agents.len(), n);
            let (sys, _) = sc.check().expect("validates");
            assert_eq!(sys.agents(), n);
        }
    }

    /// A small swap through the centre: never closer than D_s, no infeasible step, every
    /// agent at its antipode by the end (the deadlock rule unpicks the jam).
    #[test]
    fn small_swap_is_safe_and_reaches_the_goals() {
        let sys = sphere_swap(20).build().unwrap();
        let r = sys.run(&mut crate::sim::NoObserver);
        assert_eq!(r.violations, 0, "{r:?}");
        assert_eq!(r.qp.infeasible_steps, 0);
        assert_eq!(r.qp.failed_steps, 0);
        assert!(r.min_distance_m >= 2.0 - 1e-6);
        assert!(r.final_tracking_error_m < 0.05, "{}", r.final_tracking_error_m);
        assert!(r.deadlock_events > 0, "the crossing should need the deadlock rule");
    }
}
