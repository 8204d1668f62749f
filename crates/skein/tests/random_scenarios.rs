//! Random valid scenarios nobody tuned for (seeded): every shape, centre, topology and
//! switching kind, every barrier kind, both filter modes and share rules, obstacles, floors,
//! ceilings, acceleration boxes, speed limits, sensing ranges from just above D_s to large, the
//! deadlock rule on and off, steps dt from 0.001 to 0.1 s, γ up to 30 /s, starts as close as
//! 1.001·D_s and standing starts far from the references (nominal inputs far above every cap).
//!
//! What must hold on every one of them (issues 11 and 23):
//! - in every configuration the documentation calls guaranteed ([`guaranteed`], README
//!   "Safety: what is guaranteed"), no pair ever comes closer than D_s and no agent enters an
//!   obstacle or crosses the floor or ceiling — in continuous time, over every hold, computed
//!   here from each recorded step's state and applied input, independently of the summary —
//!   and no QP is ever infeasible;
//! - wherever the filter enforces a speed limit (`speed_max_mps`, the sensing-speed cap), no
//!   agent is ever faster, at any recorded step (the speed step keeps it in every
//!   configuration);
//! - in every other configuration, each episode of violation or breach has a cause the
//!   summary names (an infeasible QP of an agent involved, the filter off, a divergence) —
//!   none is unexplained;
//! - the filter never drives an agent away unnoticed: where the filter-free run converges, the
//!   run completes, and a final tracking error beyond the scenario's own scale (its largest
//!   initial error, plus twice the farthest a reference travels, plus 10·D_s) comes with the
//!   summary naming what holds the worst agent back at the end (runs of that kind are counted
//!   and printed); the deadlock rule never makes tracking diverge where the filter without it
//!   converges;
//! - a run that does not converge as the filter-free run does says why, agent by agent: every
//!   agent it reports off its reference is held by the filter, was held before, is closing on
//!   its reference, is being resolved by the deadlock rule, or follows (through the protocol's
//!   links) an agent that was held.
//!
//! `SKEIN_RANDOM_SCENARIOS=N` runs N scenarios instead of the default (a campaign for release
//! builds); `SKEIN_RANDOM_SEED=S` starts at seed S; `SKEIN_DUMP_SEED=S` prints scenario S as
//! TOML (`the_generator_writes_scenarios_that_read_back`), for `skein run` on a reproducer.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skein::protocol::Gains;
use skein::reference::{AxisSignal, Shape, Sine, Transition, WaypointEnds};
use skein::safety::{CbfKind, Constraint, DeadlockSettings, FilterMode, Obstacle, SafetySettings, ShareRule};
use skein::scenario::{
    AgentSpec, CentreKind, CentreSpec, Dwell, PhaseSpec, Scenario, SwitchingSpec, TableEntry, TopologySpec,
};
use skein::sim::{Frame, NoObserver, Observer, RunStatus, RunSummary, SimSettings, ViolationCause};
use skein::Vec3;
use std::f64::consts::PI;

/// Scenarios per `cargo test` run.
const DEFAULT_COUNT: u64 = 500;

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

fn round(x: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (x * s).round() / s
}

fn unit(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let v = [uniform(rng, -1.0, 1.0), uniform(rng, -1.0, 1.0), uniform(rng, -1.0, 1.0)];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 0.2 && n <= 1.0 {
            return [v[0] / n, v[1] / n, v[2] / n];
        }
    }
}

/// A centre trajectory of every kind, starting near `origin`, moving at most ~1.5 m/s.
fn centre(rng: &mut ChaCha8Rng, origin: [f64; 3], duration: f64) -> CentreSpec {
    let kind = rng.random_range(0..6);
    let mut c = CentreSpec::default();
    match kind {
        0 => c = CentreSpec::constant(origin),
        1 => {
            let d = unit(rng);
            let s = uniform(rng, 0.0, 1.2);
            c.kind = Some(CentreKind::Line);
            c.start = Some(origin);
            c.velocity = Some([round(d[0] * s, 3), round(d[1] * s, 3), round(0.2 * d[2] * s, 3)]);
        }
        2 | 3 => {
            let radius = uniform(rng, 5.0, 20.0);
            c.kind = Some(if kind == 2 { CentreKind::Circle } else { CentreKind::Helix });
            c.origin = Some(origin);
            c.radius = Some(round(radius, 3));
            c.omega = Some(round(uniform(rng, -1.0, 1.0) * 1.2 / radius, 4));
            c.phase_deg = Some(round(uniform(rng, 0.0, 360.0), 2));
            if kind == 3 {
                c.climb = Some(round(uniform(rng, -0.1, 0.1), 3));
            }
        }
        4 => {
            let axis = |rng: &mut ChaCha8Rng, c0: f64| AxisSignal {
                poly: vec![c0, round(uniform(rng, -0.4, 0.4), 3)],
                sines: vec![Sine {
                    amplitude: round(uniform(rng, 0.0, 2.0), 3),
                    omega: round(uniform(rng, 0.05, 0.3), 3),
                    phase: round(uniform(rng, 0.0, 6.0), 3),
                }],
            };
            let (x, y) = (axis(rng, origin[0]), axis(rng, origin[1]));
            let z = AxisSignal { poly: vec![origin[2], round(uniform(rng, -0.05, 0.05), 3)], sines: Vec::new() };
            c = CentreSpec::axes(x, y, z);
        }
        _ => {
            let k = rng.random_range(2..5);
            let mut points = vec![origin];
            for _ in 1..k {
                let last = *points.last().unwrap();
                let d = unit(rng);
                let step = uniform(rng, 3.0, 12.0);
                points.push([
                    round(last[0] + d[0] * step, 3),
                    round(last[1] + d[1] * step, 3),
                    round(last[2] + 0.1 * d[2] * step, 3),
                ]);
            }
            let times: Vec<f64> = (0..k).map(|i| round(duration * i as f64 / (k - 1) as f64, 2)).collect();
            c.kind = Some(CentreKind::Waypoints);
            c.times_s = Some(times);
            c.points = Some(points);
            c.ends = Some(if rng.random_bool(0.5) { WaypointEnds::Rest } else { WaypointEnds::Natural });
        }
    }
    c
}

/// A shape of every kind for `n` agents whose slots are about `spacing` apart.
fn shape(rng: &mut ChaCha8Rng, n: usize, spacing: f64) -> Shape {
    let spacing = round(spacing, 3);
    match rng.random_range(0..6) {
        0 => Shape::Wedge {
            spacing,
            half_angle_deg: round(uniform(rng, 25.0, 70.0), 2),
            heading_deg: round(uniform(rng, 0.0, 360.0), 2),
        },
        1 => Shape::Line { spacing, direction: unit(rng) },
        2 => {
            // Neighbouring slots of an N-gon of radius s are 2s·sin(π/N) apart.
            let radius = spacing / (2.0 * (PI / n.max(3) as f64).sin());
            Shape::Polygon { radius: round(radius, 3), phase_deg: round(uniform(rng, 0.0, 360.0), 2) }
        }
        3 => Shape::Grid { columns: rng.random_range(1..=((n as f64).sqrt().ceil() as usize + 1)), spacing },
        4 => {
            // A Fibonacci sphere of N points on radius R has neighbours about R·√(4π/N) apart.
            let radius = (spacing / (4.0 * PI / n as f64).sqrt()).max(spacing);
            Shape::Sphere { radius: round(radius, 3) }
        }
        _ => {
            // Offsets: a jittered cube lattice, shuffled, so agents cross to reach their slots.
            let side = (n as f64).cbrt().ceil() as usize;
            let mut slots: Vec<[f64; 3]> = (0..side * side * side)
                .map(|k| {
                    let (x, y, z) = ((k % side) as f64, ((k / side) % side) as f64, (k / (side * side)) as f64);
                    [
                        round((x + uniform(rng, -0.1, 0.1)) * spacing, 3),
                        round((y + uniform(rng, -0.1, 0.1)) * spacing, 3),
                        round((z + uniform(rng, -0.1, 0.1)) * spacing * 0.5, 3),
                    ]
                })
                .collect();
            for i in (1..slots.len()).rev() {
                slots.swap(i, rng.random_range(0..=i));
            }
            slots.truncate(n);
            Shape::Offsets { offsets: slots }
        }
    }
}

fn topology(rng: &mut ChaCha8Rng, n: usize, name: String) -> TopologySpec {
    let weight = round(uniform(rng, 0.3, 1.5), 3);
    match rng.random_range(0..7) {
        0 => TopologySpec::Ring { name, weight, bidirectional: rng.random_bool(0.5) },
        1 => TopologySpec::Line { name, weight, bidirectional: rng.random_bool(0.5) },
        2 => TopologySpec::Star { name, centre: rng.random_range(1..=n), weight },
        3 => TopologySpec::Complete { name, weight: round(weight / n as f64 * 3.0, 3).max(0.05) },
        4 => TopologySpec::KNearest { name, k: rng.random_range(1..4.min(n)), weight, mutual: rng.random_bool(0.5) },
        5 => TopologySpec::Random {
            name,
            seed: Some(rng.random::<u64>() >> 1),
            root: rng.random_range(1..=n),
            probability: round(uniform(rng, 0.0, 0.3), 3),
            weight,
            weight_max: None,
        },
        _ => {
            // A random tree plus a few edges, as explicit [from, to] pairs.
            let mut edges = Vec::new();
            for to in 2..=n {
                edges.push([rng.random_range(1..to), to]);
            }
            for _ in 0..rng.random_range(0..n) {
                let (a, b) = (rng.random_range(1..=n), rng.random_range(1..=n));
                if a != b && !edges.contains(&[a, b]) {
                    edges.push([a, b]);
                }
            }
            TopologySpec::Edges { name, edges, weights: None }
        }
    }
}

/// A step validation accepts, from 0.001 to 0.1 s; the paper's 0.01 s most often.
fn step(rng: &mut ChaCha8Rng) -> f64 {
    const STEPS: [f64; 10] = [0.001, 0.002, 0.005, 0.01, 0.02, 0.025, 0.04, 0.05, 0.08, 0.1];
    if rng.random_bool(0.3) {
        0.01
    } else {
        STEPS[rng.random_range(0..STEPS.len())]
    }
}

/// `x` (s) moved to the nearest multiple of `dt`, written with few digits.
fn on_grid(x: f64, dt: f64) -> f64 {
    round((x / dt).round() * dt, 6)
}

/// Random scenario number `seed`; it may fail validation (then it is skipped and counted).
fn scenario(seed: u64) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rng = &mut rng;
    let n = if rng.random_bool(0.7) { rng.random_range(3..=12) } else { rng.random_range(13..=32) };
    let ds = round(uniform(rng, 0.5, 3.0), 3);
    let dt = step(rng);
    // At most 2500 steps: 2.5 s at dt = 0.001, up to 30 s at the coarser steps.
    let duration = on_grid(uniform(rng, 14.0, 30.0).min(2500.0 * dt), dt);
    let gains = Gains {
        k1: round(uniform(rng, 0.3, 2.0), 3),
        k2: round(uniform(rng, 1.0, 3.0), 3),
        k3: round(uniform(rng, 0.0, 1.2), 3),
        k4: round(uniform(rng, 0.0, 1.2), 3),
    };
    let origin =
        [round(uniform(rng, -10.0, 10.0), 3), round(uniform(rng, -10.0, 10.0), 3), round(uniform(rng, 10.0, 30.0), 3)];
    // Initial positions: a jittered lattice around the origin, its cells at least 1.001·D_s
    // apart after the jitter (often just that: the tightest starts the barrier allows).
    let tight = rng.random_bool(0.3);
    let lattice = if tight { ds * uniform(rng, 1.001, 1.05) } else { ds * uniform(rng, 1.3, 3.0) };
    let jitter = ((lattice - 1.001 * ds) / (2.0 * 3f64.sqrt() * lattice)).min(0.1);
    let side = (n as f64).cbrt().ceil() as usize;
    let mut agents: Vec<AgentSpec> = (0..n)
        .map(|k| {
            let (x, y, z) = ((k % side) as f64, ((k / side) % side) as f64, (k / (side * side)) as f64);
            let j = |rng: &mut ChaCha8Rng| uniform(rng, -jitter, jitter.max(1e-12));
            AgentSpec::at([
                round(origin[0] + (x + j(rng) - side as f64 / 2.0) * lattice, 6),
                round(origin[1] + (y + j(rng) - side as f64 / 2.0) * lattice, 6),
                round(origin[2] + (z + j(rng)) * lattice, 6),
            ])
        })
        .collect();
    // Standing starts far from the references: their nominal inputs are k1 times that far.
    if rng.random_bool(0.15) {
        let far = if rng.random_bool(0.5) { uniform(rng, 50.0, 300.0) } else { uniform(rng, 300.0, 2000.0) };
        let d = unit(rng);
        for a in agents.iter_mut().take(rng.random_range(1..=2)) {
            for (c, dc) in a.p.iter_mut().zip(d) {
                *c = round(*c + far * dc, 6);
            }
            a.p[2] = a.p[2].max(origin[2]);
        }
    }
    let topologies: Vec<TopologySpec> =
        (0..rng.random_range(1..=3)).map(|k| topology(rng, n, format!("G{}", k + 1))).collect();
    let names: Vec<String> = topologies.iter().map(|t| t.name().to_string()).collect();
    let switching = match (names.len(), rng.random_range(0..3)) {
        (1, _) => None,
        (_, 0) => Some(SwitchingSpec::Periodic {
            cycle: names.clone(),
            dwell_s: Dwell::One(on_grid(uniform(rng, 0.5, 4.0), dt).max(dt)),
        }),
        (_, 1) => {
            let mut t = 0.0;
            let mut entries = Vec::new();
            while t < duration {
                entries.push(TableEntry {
                    time_s: round(t, 6),
                    topology: names[rng.random_range(0..names.len())].clone(),
                });
                t += on_grid(uniform(rng, 0.5, 6.0), dt).max(dt);
            }
            Some(SwitchingSpec::Table { entries })
        }
        _ => {
            let lo = on_grid(uniform(rng, 0.5, 2.0), dt).max(dt);
            Some(SwitchingSpec::Random {
                topologies: Vec::new(),
                min_dwell_s: lo,
                max_dwell_s: round(lo + on_grid(2.0, dt), 6),
                seed: Some(rng.random::<u64>() >> 1),
            })
        }
    };
    let phase_count = rng.random_range(1..=3);
    let first = centre(rng, origin, duration);
    let mut phases = Vec::new();
    for k in 0..phase_count {
        let start = if k == 0 { 0.0 } else { on_grid(duration * k as f64 / phase_count as f64, dt) };
        let transition = if k == 0 || rng.random_bool(0.3) {
            Transition::Hard
        } else {
            Transition::Smooth { duration_s: on_grid(uniform(rng, 1.0, 6.0), dt).max(dt) }
        };
        // Usually the same centre (a formation change), sometimes a new one.
        let c = if k == 0 || rng.random_bool(0.7) { first.clone() } else { centre(rng, origin, duration) };
        let spacing = ds * uniform(rng, 1.2, 3.0);
        phases.push(PhaseSpec { start_s: start, centre: c, shape: shape(rng, n, spacing), transition });
    }
    let cbf = match rng.random_range(0..10) {
        0..=5 => CbfKind::SecondOrder,
        6 | 7 => CbfKind::Braking,
        _ => CbfKind::Backup,
    };
    let mode = if rng.random_bool(0.5) { FilterMode::Centralized } else { FilterMode::Decentralized };
    let accel_max = (cbf != CbfKind::SecondOrder || rng.random_bool(0.25)).then(|| round(uniform(rng, 1.0, 8.0), 3));
    if accel_max.is_some() && cbf != CbfKind::Braking && rng.random_bool(0.3) {
        // Per-agent bounds, some tighter.
        for a in agents.iter_mut() {
            if rng.random_bool(0.5) {
                a.accel_max = Some(round(uniform(rng, 1.0, 8.0), 3));
            }
        }
    }
    let zmin = agents.iter().map(|a| a.p[2]).fold(f64::INFINITY, f64::min);
    let zmax = agents.iter().map(|a| a.p[2]).fold(f64::NEG_INFINITY, f64::max);
    let mut obstacles = Vec::new();
    if rng.random_bool(0.3) {
        for _ in 0..rng.random_range(1..=2) {
            // On the way: somewhere near the origin, clear of every initial position.
            let radius = round(uniform(rng, 0.5, 3.0), 3);
            let d = unit(rng);
            let r = uniform(rng, 0.0, 15.0);
            let c =
                [round(origin[0] + d[0] * r, 3), round(origin[1] + d[1] * r, 3), round(origin[2] + 0.3 * d[2] * r, 3)];
            let clear = agents.iter().all(|a| {
                let q = [a.p[0] - c[0], a.p[1] - c[1], a.p[2] - c[2]];
                (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() > radius + ds
            });
            if clear {
                obstacles.push(Obstacle { centre: c, radius });
            }
        }
    }
    // γ log-uniform up to 30 /s for the second-order barrier (γ·dt up to 3).
    let gamma = if cbf == CbfKind::SecondOrder {
        (uniform(rng, 0.5f64.ln(), 30f64.ln())).exp()
    } else {
        uniform(rng, 0.5, 8.0)
    };
    // Ranges from just above D_s (a cap near zero: agents that barely move) to 5·D_s.
    let range = rng.random_bool(0.3).then(|| {
        let f = if rng.random_bool(0.2) { uniform(rng, 1.005, 1.2) } else { uniform(rng, 1.2, 5.0) };
        round(ds * f, 4)
    });
    let safety = SafetySettings {
        cbf,
        gamma: round(gamma, 3),
        safety_distance_m: ds,
        sensing_range_m: range,
        accel_max,
        mode,
        share_rule: if mode == FilterMode::Decentralized && rng.random_bool(0.5) {
            ShareRule::Brake
        } else {
            ShareRule::Fixed
        },
        share: if rng.random_bool(0.5) { 0.5 } else { round(uniform(rng, 0.2, 0.8), 3) },
        obstacles,
        altitude_min_m: rng.random_bool(0.25).then(|| round(zmin - uniform(rng, 0.5, 5.0), 3)),
        altitude_max_m: rng.random_bool(0.2).then(|| round(zmax + uniform(rng, 0.5, 5.0), 3)),
        speed_max_mps: rng.random_bool(0.2).then(|| round(uniform(rng, 0.1, 6.0), 3)),
        sensing_speed_limit: rng.random_bool(0.85),
        deadlock: if rng.random_bool(0.5) { DeadlockSettings::on() } else { DeadlockSettings::default() },
        ..SafetySettings::default()
    };
    Scenario {
        name: format!("random-{seed}"),
        description: String::new(),
        gains,
        agents,
        topologies,
        switching,
        phases,
        safety,
        simulation: SimSettings {
            dt_s: dt,
            duration_s: duration,
            record_every: 1,
            windows: vec![[on_grid((duration - 5.0).max(0.0), dt), duration]],
            seed,
        },
        disturbances: None,
        links: None,
        dropouts: Vec::new(),
    }
}

/// The configurations the README calls guaranteed (section "Safety: what is guaranteed"),
/// by name; `None` for best effort.
fn guaranteed(sc: &Scenario) -> Option<&'static str> {
    let s = &sc.safety;
    let boxed = s.accel_max.is_some() || sc.agents.iter().any(|a| a.accel_max.is_some());
    if !guaranteed_inputs(sc) || s.cbf != CbfKind::SecondOrder || boxed {
        return None;
    }
    match (s.mode, s.share_rule) {
        (FilterMode::Decentralized, ShareRule::Brake) => Some("second-order, decentralized, brake-split shares"),
        (FilterMode::Centralized, _) => Some("second-order, centralized"),
        _ => None,
    }
}

/// Agents at rest and, with a sensing range, the sensing-speed limit on: the initial states
/// every guarantee assumes.
fn guaranteed_inputs(sc: &Scenario) -> bool {
    let s = &sc.safety;
    s.enabled && sc.agents.iter().all(|a| a.v == [0.0; 3]) && (s.sensing_range_m.is_none() || s.sensing_speed_limit)
}

fn describe(sc: &Scenario) -> String {
    let s = &sc.safety;
    format!(
        "{} agents, {:?}/{:?}/{:?} share {}, γ {}, D_s {}, R {:?}, a_max {:?}{}, {} obstacles, floor {:?}, ceiling {:?}, v_max {:?}, deadlock {}, dt {}",
        sc.agents.len(),
        s.cbf,
        s.mode,
        s.share_rule,
        s.share,
        s.gamma,
        s.safety_distance_m,
        s.sensing_range_m,
        s.accel_max,
        if sc.agents.iter().any(|a| a.accel_max.is_some()) { " (per agent)" } else { "" },
        s.obstacles.len(),
        s.altitude_min_m,
        s.altitude_max_m,
        s.speed_max_mps,
        s.deadlock.enabled,
        sc.simulation.dt_s
    )
}

/// The smallest ‖p + vτ + ½aτ²‖ over τ ∈ [0, dt] (m): at an end, or where the derivative of
/// the squared distance, 2·(c₀ + c₁τ + c₂τ² + c₃τ³), changes sign from − to + (found on a grid
/// and bisected).
fn hold_min(p: Vec3, v: Vec3, a: Vec3, dt: f64) -> f64 {
    let at = |t: f64| (p + v * t + a * (0.5 * t * t)).norm();
    let (c0, c1, c2, c3) = (p.dot(&v), v.norm_squared() + p.dot(&a), 1.5 * v.dot(&a), 0.5 * a.norm_squared());
    let slope = |t: f64| c0 + t * (c1 + t * (c2 + t * c3));
    let mut best = at(0.0).min(at(dt));
    const CELLS: usize = 32;
    for k in 0..CELLS {
        let (mut lo, mut hi) = (dt * k as f64 / CELLS as f64, dt * (k + 1) as f64 / CELLS as f64);
        if !(slope(lo) < 0.0 && slope(hi) > 0.0) {
            continue;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if slope(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        best = best.min(at(lo)).min(at(hi));
    }
    best
}

/// What this test measures itself from every recorded step: the true closest approach of
/// every pair and the smallest clearance of every agent to each obstacle, the floor and the
/// ceiling over every hold (the recorded state moved exactly under the input held over the
/// next step), and the fastest speed.
struct Watch {
    steps: u64,
    dt: f64,
    obstacles: Vec<(Vec3, f64)>,
    floor: Option<f64>,
    ceiling: Option<f64>,
    /// Smallest distance of a pair over all holds (m), and its step.
    min_pair: (f64, u64),
    /// Smallest clearance over all holds (m; negative inside), and its step.
    min_clear: (f64, u64),
    /// Fastest ‖v_i‖ at any recorded step (m/s), and its step.
    max_speed: (f64, u64),
    /// Recorded frames.
    frames: u64,
}

impl Watch {
    fn new(sc: &Scenario, steps: u64) -> Self {
        let s = &sc.safety;
        Self {
            steps,
            dt: sc.simulation.dt_s,
            obstacles: s.obstacles.iter().map(|o| (Vec3::from(o.centre), o.radius)).collect(),
            floor: s.altitude_min_m,
            ceiling: s.altitude_max_m,
            min_pair: (f64::INFINITY, 0),
            min_clear: (f64::INFINITY, 0),
            max_speed: (0.0, 0),
            frames: 0,
        }
    }
}

impl Observer for Watch {
    fn frame(&mut self, f: &Frame<'_>) {
        self.frames += 1;
        // The last sample has no hold after it.
        let dt = if f.step == self.steps { 0.0 } else { self.dt };
        let n = f.p.len();
        for i in 0..n {
            let speed = f.v[i].norm();
            if speed > self.max_speed.0 {
                self.max_speed = (speed, f.step);
            }
            for j in i + 1..n {
                let (dp, dv, da) = (f.p[i] - f.p[j], f.v[i] - f.v[j], f.u[i] - f.u[j]);
                // No closer than this within the hold: skip pairs that cannot beat the minimum.
                let reach = dv.norm() * dt + 0.5 * da.norm() * dt * dt;
                if dp.norm() - reach < self.min_pair.0 {
                    let d = hold_min(dp, dv, da, dt);
                    if d < self.min_pair.0 {
                        self.min_pair = (d, f.step);
                    }
                }
            }
            let (p, v, a) = (f.p[i], f.v[i], f.u[i]);
            let mut clear = f64::INFINITY;
            for &(c, r) in &self.obstacles {
                clear = clear.min(hold_min(p - c, v, a, dt) - r);
            }
            // z(τ) = z + v_zτ + ½a_zτ²: extremes at the ends or at the vertex.
            let z = |t: f64| p.z + v.z * t + 0.5 * a.z * t * t;
            let vertex = (a.z != 0.0).then(|| -v.z / a.z).filter(|t| *t > 0.0 && *t < dt);
            let zs = [Some(z(0.0)), Some(z(dt)), vertex.map(z)];
            if let Some(lo) = self.floor {
                clear = zs.iter().flatten().fold(clear, |m, &zz| m.min(zz - lo));
            }
            if let Some(hi) = self.ceiling {
                clear = zs.iter().flatten().fold(clear, |m, &zz| m.min(hi - zz));
            }
            if clear < self.min_clear.0 {
                self.min_clear = (clear, f.step);
            }
        }
    }
}

/// The largest acceleration bound of any agent (m/s²): each agent's is the smaller of its own
/// and `safety.accel_max`; +∞ for an agent with neither.
fn largest_bound(sc: &Scenario) -> f64 {
    let global = sc.safety.accel_max.unwrap_or(f64::INFINITY);
    sc.agents.iter().map(|a| a.accel_max.unwrap_or(f64::INFINITY).min(global)).fold(0.0, f64::max)
}

/// Whether agent `i` (0-based) can follow, through the protocol's neighbour terms, an agent in
/// `held`: an upstream path in some topology (edges j → i), with k3 or k4 > 0.
fn follows_held(system: &skein::sim::System, i: usize, held: &[bool]) -> bool {
    let g = system.gains();
    if g.k3 == 0.0 && g.k4 == 0.0 {
        return false;
    }
    let n = system.agents();
    let mut seen = vec![false; n];
    let mut stack = vec![i];
    while let Some(k) = stack.pop() {
        for t in system.topologies() {
            for &(j, _) in t.in_neighbours(k) {
                if !seen[j] {
                    seen[j] = true;
                    if held[j] {
                        return true;
                    }
                    stack.push(j);
                }
            }
        }
    }
    false
}

/// What one scenario's runs showed: everything wrong, in words; the backup barrier's drift
/// below its keep-out distances over the holds (a fraction of D_s) when it flew; whether the
/// filter held an agent beyond the scenario's scale at the end.
struct Outcome {
    wrong: Vec<String>,
    drift: Option<f64>,
    far_held: bool,
}

/// Everything that is wrong with one scenario's runs ([`Outcome`]); `None` for an invalid one.
fn check(seed: u64, sc: &Scenario) -> Option<Outcome> {
    let (system, _) = sc.check().ok()?;
    let mut watch = Watch::new(sc, system.steps());
    let with = system.run(&mut watch);
    let off = Scenario { safety: SafetySettings { enabled: false, ..sc.safety.clone() }, ..sc.clone() };
    let without = off.build().expect("the same scenario without the filter").run(&mut NoObserver);
    let mut wrong = Vec::new();
    let ds = with.safety_distance_m;
    let breaches: u64 = with.environment.iter().map(|e| e.breach_steps).sum();
    if watch.frames != system.steps() + 1 && with.status == RunStatus::Completed {
        wrong.push(format!("{} frames recorded of {} steps", watch.frames, system.steps() + 1));
    }
    // Two independent computations of the closest approach over the holds: the summary's
    // (`measured` continuous) and this test's own; and the samples' minimum is never below.
    if with.status == RunStatus::Completed && (watch.min_pair.0 - with.min_distance_m).abs() > 1e-9 * (1.0 + ds) {
        wrong.push(format!(
            "the watch's closest approach {} differs from the summary's {}",
            watch.min_pair.0, with.min_distance_m
        ));
    }
    if with.min_distance_sampled_m < with.min_distance_m {
        wrong.push(format!(
            "the samples' minimum {} is below the continuous one {}",
            with.min_distance_sampled_m, with.min_distance_m
        ));
    }
    // The backup barrier: never infeasible while every pair and obstacle is outside its
    // keep-out set (its backup inputs serve every row at once), and what its first-order rows
    // let slip between samples is small; only a pair that slipped inside can make it infeasible.
    let mut drift = None;
    let mut far_held = false;
    if sc.safety.cbf == CbfKind::Backup && guaranteed_inputs(sc) {
        let depth = (ds - watch.min_pair.0).max(0.0);
        let env_depth = (-watch.min_clear.0).max(0.0);
        drift = Some(depth.max(env_depth) / ds);
        let slipped = with.violations > 0 || breaches > 0;
        if (with.qp.infeasible_steps > 0 && !slipped) || with.qp.failed_steps > 0 {
            wrong.push(format!(
                "backup barrier, but {} infeasible and {} failed steps with nothing inside a keep-out set",
                with.qp.infeasible_steps, with.qp.failed_steps
            ));
        }
        // The README's bound on the drift: 1 % of D_s at the steps up to 0.02 s, 10 % up to 0.1 s.
        let bound = if sc.simulation.dt_s <= 0.02 { 0.01 } else { 0.1 };
        if depth > bound * ds || env_depth > bound * ds {
            wrong.push(format!(
                "backup barrier drifts {depth:.3e} m below D_s, {env_depth:.3e} m into the environment (over the holds), beyond {} % of D_s",
                100.0 * bound
            ));
        }
    }
    if let Some(class) = guaranteed(sc) {
        if with.violations > 0 || breaches > 0 || with.qp.infeasible_steps > 0 || with.qp.failed_steps > 0 {
            wrong.push(format!(
                "guaranteed ({class}) but {} violations (min {:.6} m), {breaches} breach steps, {} infeasible and {} failed steps",
                with.violations, with.min_distance_m, with.qp.infeasible_steps, with.qp.failed_steps
            ));
        }
        if watch.min_pair.0 < ds - 1e-9 || watch.min_clear.0 < -1e-9 {
            wrong.push(format!(
                "guaranteed ({class}) but between samples a pair comes to {:.9} m (step {}, D_s {ds}) and the closest clearance is {:.3e} m (step {})",
                watch.min_pair.0, watch.min_pair.1, watch.min_clear.0, watch.min_clear.1
            ));
        }
    }
    // Wherever the filter enforces a speed limit, no recorded step is faster (agents start at
    // rest, below every limit).
    if let (true, Some(limit)) = (sc.safety.enabled, sc.safety.speed_limit(sc.simulation.dt_s)) {
        // The backup barrier's speed step falls back on its braking input, which a whole hold
        // can turn into a reversal of up to a·dt (README, "Safety: what is guaranteed").
        let limit = match sc.safety.cbf {
            CbfKind::Backup => limit.max(largest_bound(sc) * sc.simulation.dt_s),
            _ => limit,
        };
        if watch.max_speed.0 > limit * (1.0 + 1e-9) + 1e-12 {
            wrong.push(format!(
                "an agent flies at {:.6} m/s at step {}, above the enforced speed limit {limit:.6} m/s",
                watch.max_speed.0, watch.max_speed.1
            ));
        }
    }
    let unexplained =
        |eps: &[skein::sim::Episode]| eps.iter().filter(|e| e.cause == ViolationCause::Unexplained).count();
    let u = unexplained(&with.violation_episodes)
        + with.environment.iter().map(|e| unexplained(&e.episodes)).sum::<usize>();
    if u > 0 {
        wrong.push(format!(
            "{u} unexplained episodes: pairs {:?}, environment {:?}",
            with.violation_episodes
                .iter()
                .filter(|e| e.cause == ViolationCause::Unexplained)
                .take(3)
                .collect::<Vec<_>>(),
            with.environment
                .iter()
                .flat_map(|e| e.episodes.iter())
                .filter(|e| e.cause == ViolationCause::Unexplained)
                .take(3)
                .collect::<Vec<_>>()
        ));
    }
    let converges = |r: &RunSummary| r.status == RunStatus::Completed && r.final_tracking_error_m < 0.1 * ds;
    // The scenario's own scale: its largest initial tracking error, plus twice the farthest any
    // reference travels from where it starts (an agent held back while its reference moves on
    // lags by up to that), plus 10·D_s.
    let n = system.agents();
    let e0 =
        (0..n).map(|i| (system.initial_positions()[i] - system.plan().reference(i, 0.0).p).norm()).fold(0.0, f64::max);
    let horizon = system.steps() as f64 * sc.simulation.dt_s;
    let travel = (0..=200)
        .map(|k| horizon * k as f64 / 200.0)
        .flat_map(|t| (0..n).map(move |i| (i, t)))
        .map(|(i, t)| (system.plan().reference(i, t).p - system.plan().reference(i, 0.0).p).norm())
        .fold(0.0, f64::max);
    let scale = e0 + 2.0 * travel + 10.0 * ds;
    if converges(&without) {
        // An agent held back at the end by a speed limit or the acceleration box lags by what
        // that limit allows (the summary names it): the limit, not the filter driving it away.
        let limited = with.end.as_ref().is_some_and(|e| {
            e.agents.first().is_some_and(|a| matches!(a.held_by, Some(Constraint::SpeedLimit | Constraint::AccelBox)))
        });
        // Beyond the scale, the summary must name what holds the worst agent back at the end
        // (counted: the README states how often a jam leaves an agent so held).
        let held_far = with.end.as_ref().is_some_and(|e| e.agents.first().is_some_and(|a| a.held_by.is_some()));
        if with.final_tracking_error_m >= scale && held_far && !limited {
            far_held = true;
        }
        if with.status != RunStatus::Completed || (with.final_tracking_error_m >= scale && !limited && !held_far) {
            wrong.push(format!(
                "the filter drives agents away: final error {:.3e} m ({:?}, scale {scale:.3e} m) where the filter-free run ends at {:.3e} m",
                with.final_tracking_error_m, with.status, without.final_tracking_error_m
            ));
        }
        if let Some(end) = &with.end {
            // Held now, held before (then released), closing, pushed by the deadlock rule, or
            // downstream of an agent that was held: each is a cause the summary states, agent
            // by agent. Agents the summary does not list are judged by the listed ones' causes.
            let n = system.agents();
            let mut held = vec![false; n];
            for a in &end.agents {
                held[a.agent - 1] = a.held_by.is_some() || a.last_held_s.is_some();
            }
            for a in &end.agents {
                let accounted = a.held_by.is_some()
                    || a.last_held_s.is_some()
                    || a.error_rate_mps < 0.0
                    || a.deadlock_active
                    || (end.held + end.released > 0 && follows_held(&system, a.agent - 1, &held))
                    || (end.agents.len() < end.off_reference && end.held + end.released > 0);
                if !accounted {
                    wrong.push(format!(
                        "agent {} ends {:.3} m off its reference, unexplained: {a:?}",
                        a.agent, a.error_m
                    ));
                }
            }
            if end.off_reference > 0 && end.reason.is_empty() {
                wrong.push("the end state has no reason".into());
            }
        }
    }
    // The deadlock rule never turns a converging filtered run into a diverging one.
    if sc.safety.deadlock.enabled {
        let mut off = sc.clone();
        off.safety.deadlock.enabled = false;
        let plain = off.build().expect("the same scenario").run(&mut NoObserver);
        if converges(&plain) && (with.status != RunStatus::Completed || with.final_tracking_error_m >= scale) {
            wrong.push(format!(
                "the deadlock rule drives agents away: {:.3e} m with it, {:.3e} m without",
                with.final_tracking_error_m, plain.final_tracking_error_m
            ));
        }
    }
    let wrong = wrong.into_iter().map(|w| format!("seed {seed} [{}]: {w}", describe(sc))).collect();
    Some(Outcome { wrong, drift, far_held })
}

#[test]
fn random_scenarios_keep_the_safety_promises() {
    let count = std::env::var("SKEIN_RANDOM_SCENARIOS").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_COUNT);
    let first = std::env::var("SKEIN_RANDOM_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0u64);
    let results: Vec<(u64, Scenario, Option<Outcome>)> = {
        use rayon::prelude::*;
        (first..first + count)
            .into_par_iter()
            .map(|seed| {
                let sc = scenario(seed);
                let r = check(seed, &sc);
                (seed, sc, r)
            })
            .collect()
    };
    let (mut valid, mut problems) = (0, Vec::new());
    let mut classes: std::collections::BTreeMap<&str, usize> = Default::default();
    let (mut coarse, mut fine, mut large_gdt, mut far, mut tight, mut limited) = (0, 0, 0, 0, 0, 0);
    // The backup barrier's worst drift (fraction of D_s) per step: dt ≤ 0.02 s, and coarser.
    let (mut drift_fine, mut drift_coarse) = (0.0f64, 0.0f64);
    let mut held_far = Vec::new();
    for (seed, sc, r) in results {
        let Some(Outcome { wrong: w, drift, far_held }) = r else { continue };
        valid += 1;
        if far_held {
            held_far.push(seed);
        }
        if let Some(d) = drift {
            if sc.simulation.dt_s <= 0.02 {
                drift_fine = drift_fine.max(d);
            } else {
                drift_coarse = drift_coarse.max(d);
            }
        }
        *classes.entry(guaranteed(&sc).unwrap_or("best effort")).or_default() += 1;
        let dt = sc.simulation.dt_s;
        coarse += (dt >= 0.05) as usize;
        fine += (dt <= 0.002) as usize;
        large_gdt += (sc.safety.cbf == CbfKind::SecondOrder && sc.safety.gamma * dt > 0.35) as usize;
        far += sc.agents.iter().any(|a| (Vec3::from(a.p) - Vec3::from(sc.agents[0].p)).norm() > 45.0) as usize;
        tight += (0..sc.agents.len()).any(|i| {
            (i + 1..sc.agents.len()).any(|j| {
                (Vec3::from(sc.agents[i].p) - Vec3::from(sc.agents[j].p)).norm() < 1.06 * sc.safety.safety_distance_m
            })
        }) as usize;
        limited += sc.safety.speed_limit(dt).is_some() as usize;
        problems.extend(w);
    }
    eprintln!(
        "{valid} of {count} random scenarios valid: {classes:?}; dt ≥ 0.05: {coarse}, dt ≤ 0.002: {fine}, γ·dt > 0.35: {large_gdt}, standing starts far away: {far}, starts within 1.06·D_s: {tight}, a speed limit: {limited}; the backup barrier's worst drift over the holds: {:.3} % of D_s at dt ≤ 0.02 s, {:.3} % above; runs whose worst agent ends held by the filter beyond the scenario's scale: {} {held_far:?}",
        100.0 * drift_fine,
        100.0 * drift_coarse,
        held_far.len()
    );
    let guaranteed_runs: usize = classes.iter().filter(|(k, _)| **k != "best effort").map(|(_, v)| v).sum();
    assert!(valid * 10 >= count as usize * 8, "only {valid} of {count} generated scenarios are valid");
    assert!(guaranteed_runs * 8 >= valid, "too few guaranteed configurations to test: {guaranteed_runs}");
    for (what, k) in [
        ("coarse steps", coarse),
        ("fine steps", fine),
        ("γ·dt > 0.35", large_gdt),
        ("far starts", far),
        ("tight starts", tight),
        ("speed limits", limited),
    ] {
        assert!(k * 40 >= valid, "too few scenarios with {what}: {k} of {valid}");
    }
    assert!(problems.is_empty(), "{} problems:\n{}", problems.len(), problems.join("\n"));
}

/// The generator writes scenarios that validate and read back as they were written: every
/// seed's scenario survives TOML and JSON unchanged (so that a reproducer flown with
/// `skein run` is the scenario this test flew). `SKEIN_DUMP_SEED=S` prints seed S as TOML.
#[test]
fn the_generator_writes_scenarios_that_read_back() {
    for seed in 0..40 {
        let sc = scenario(seed);
        let text = toml::to_string(&sc).expect("a scenario is TOML");
        let back = Scenario::from_toml_str(&text).expect("it reads back");
        assert_eq!(back, sc, "seed {seed} through TOML");
        let json = serde_json::to_string(&sc).unwrap();
        assert_eq!(serde_json::from_str::<Scenario>(&json).unwrap(), sc, "seed {seed} through JSON");
    }
    if let Some(seed) = std::env::var("SKEIN_DUMP_SEED").ok().and_then(|v| v.parse().ok()) {
        println!("{}", toml::to_string(&scenario(seed)).unwrap());
    }
}

/// The test's own hold minimum against dense sampling, on random holds including standing
/// pairs and tangent approaches.
#[test]
fn the_watch_hold_minimum_matches_dense_sampling() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for case in 0..20000 {
        let mut r3 = |s: f64| Vec3::new(uniform(&mut rng, -s, s), uniform(&mut rng, -s, s), uniform(&mut rng, -s, s));
        let (p, mut v, a) = (r3(3.0), r3(6.0), r3(400.0));
        if case % 5 == 0 {
            v = Vec3::zeros();
        }
        let dt = [0.001, 0.01, 0.05, 0.1][case % 4];
        let got = hold_min(p, v, a, dt);
        let dense = (0..=100_000)
            .map(|k| dt * k as f64 / 100_000.0)
            .map(|t| (p + v * t + a * (0.5 * t * t)).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(got <= dense + 1e-12, "case {case}: {got} above a sample {dense}");
        // Dense sampling misses the minimum by at most ‖ṗ‖·(step/2) at its sample spacing.
        let slack = (v.norm() + a.norm() * dt) * dt / 100_000.0;
        assert!(got >= dense - slack - 1e-12, "case {case}: {got} below dense {dense}");
    }
}

/// The braking-distance barrier against the backup barrier on the same random scenarios (every
/// one that flies braking, re-flown with the backup): violations, infeasible steps, worst
/// depth. A measurement, not an assertion; run with `cargo test --release --test
/// random_scenarios braking_against_backup -- --ignored --nocapture`.
#[test]
#[ignore]
fn braking_against_backup() {
    let count = std::env::var("SKEIN_RANDOM_SCENARIOS").ok().and_then(|v| v.parse().ok()).unwrap_or(2000u64);
    let mut rows = Vec::new();
    for seed in 0..count {
        let sc = scenario(seed);
        // At rest, and the sensing-speed cap on with a range: what either barrier assumes.
        if sc.safety.cbf != CbfKind::Braking || !guaranteed_inputs(&sc) {
            continue;
        }
        let mut backup = sc.clone();
        backup.safety.cbf = CbfKind::Backup;
        let (Ok(a), Ok(b)) = (sc.build(), backup.build()) else { continue };
        let (ra, rb) = (a.run(&mut NoObserver), b.run(&mut NoObserver));
        rows.push(((seed, ra), (seed, rb)));
    }
    let stat = |f: &dyn Fn(&RunSummary) -> f64, pick: usize| -> (f64, usize) {
        let v: Vec<f64> = rows.iter().map(|r| f(&pick_of(r, pick).1)).collect();
        (v.iter().sum::<f64>(), v.iter().filter(|x| **x > 0.0).count())
    };
    let depth = |r: &RunSummary| (r.safety_distance_m - r.min_distance_m).max(0.0);
    for (name, pick) in [("braking", 0), ("backup", 1)] {
        let (viol, runs_v) = stat(&|r| r.violations as f64, pick);
        let (inf, runs_i) = stat(&|r| r.qp.infeasible_steps as f64, pick);
        let worst = rows.iter().map(|r| depth(&pick_of(r, pick).1)).fold(0.0, f64::max);
        let breach = stat(&|r| r.environment.iter().map(|e| e.breach_steps).sum::<u64>() as f64, pick);
        eprintln!(
            "{name:8} {} scenarios: {viol} violation steps in {runs_v} runs, {inf} infeasible steps in {runs_i} runs, \
             worst depth {worst:.4} m, {} breach steps in {} runs",
            rows.len(),
            breach.0,
            breach.1
        );
        // Which causes the violation steps carry, and the deepest run's seed.
        let mut causes = std::collections::BTreeMap::<String, (u64, f64)>::new();
        for r in &rows {
            let run = &pick_of(r, pick).1;
            for e in &run.violation_episodes {
                let c = causes.entry(format!("{:?}", e.cause)).or_default();
                (c.0, c.1) = (c.0 + e.steps, c.1.max(run.safety_distance_m - e.worst_m));
            }
        }
        let deepest = rows.iter().max_by(|x, y| depth(&pick_of(x, pick).1).total_cmp(&depth(&pick_of(y, pick).1)));
        eprintln!(
            "{name:8} violation steps by cause (steps, deepest m): {causes:?}; deepest run: seed {:?}",
            deepest.map(|r| r.0 .0)
        );
    }
}

fn pick_of(row: &((u64, RunSummary), (u64, RunSummary)), pick: usize) -> &(u64, RunSummary) {
    if pick == 0 {
        &row.0
    } else {
        &row.1
    }
}
