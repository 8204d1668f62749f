//! Random valid scenarios nobody tuned for (seeded): every shape, centre, topology and
//! switching kind, both barrier kinds, both filter modes and share rules, obstacles, floors,
//! ceilings, acceleration boxes, speed limits, sensing ranges, the deadlock rule on and off.
//!
//! What must hold on every one of them (issue 11):
//! - in every configuration the documentation calls guaranteed ([`guaranteed`], README
//!   "Safety: what is guaranteed"), no pair ever comes closer than D_s, no agent enters an
//!   obstacle or crosses the floor or ceiling, and no QP is ever infeasible;
//! - in every other configuration, each episode of violation or breach has a cause the
//!   summary names (an infeasible QP of an agent involved, the filter off, a divergence) —
//!   none is unexplained;
//! - the filter never drives an agent away: no final tracking error of 100 m or more where
//!   the filter-free run converges, and the deadlock rule never makes tracking diverge where
//!   the filter without it converges;
//! - a run that does not converge as the filter-free run does says why: every agent it
//!   reports off its reference is held by the filter, or still closing on its reference, or
//!   being resolved by the deadlock rule.
//!
//! `SKEIN_RANDOM_SCENARIOS=N` runs N scenarios instead of the default (a campaign for release
//! builds); `SKEIN_RANDOM_SEED=S` starts at seed S.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skein::protocol::Gains;
use skein::reference::{AxisSignal, Shape, Sine, Transition, WaypointEnds};
use skein::safety::{CbfKind, Constraint, DeadlockSettings, FilterMode, Obstacle, SafetySettings, ShareRule};
use skein::scenario::{
    AgentSpec, CentreKind, CentreSpec, Dwell, PhaseSpec, Scenario, SwitchingSpec, TableEntry, TopologySpec,
};
use skein::sim::{NoObserver, RunStatus, RunSummary, SimSettings, ViolationCause};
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
            seed: Some(rng.random()),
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

/// Random scenario number `seed`; it may fail validation (then it is skipped and counted).
fn scenario(seed: u64) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rng = &mut rng;
    let n = if rng.random_bool(0.7) { rng.random_range(3..=12) } else { rng.random_range(13..=32) };
    let ds = round(uniform(rng, 0.5, 3.0), 3);
    let dt = if rng.random_bool(0.75) { 0.01 } else { 0.02 };
    let duration = round((uniform(rng, 14.0, 30.0) / dt).round() * dt, 2);
    let gains = Gains {
        k1: round(uniform(rng, 0.3, 2.0), 3),
        k2: round(uniform(rng, 1.0, 3.0), 3),
        k3: round(uniform(rng, 0.0, 1.2), 3),
        k4: round(uniform(rng, 0.0, 1.2), 3),
    };
    let origin =
        [round(uniform(rng, -10.0, 10.0), 3), round(uniform(rng, -10.0, 10.0), 3), round(uniform(rng, 10.0, 30.0), 3)];
    // Initial positions: a jittered lattice around the origin, at least 1.04·D_s apart.
    let lattice = ds * uniform(rng, 1.3, 3.0);
    let side = (n as f64).cbrt().ceil() as usize;
    let mut agents: Vec<AgentSpec> = (0..n)
        .map(|k| {
            let (x, y, z) = ((k % side) as f64, ((k / side) % side) as f64, (k / (side * side)) as f64);
            let j = |rng: &mut ChaCha8Rng| uniform(rng, -0.1, 0.1);
            AgentSpec::at([
                round(origin[0] + (x + j(rng) - side as f64 / 2.0) * lattice, 4),
                round(origin[1] + (y + j(rng) - side as f64 / 2.0) * lattice, 4),
                round(origin[2] + (z + j(rng)) * lattice, 4),
            ])
        })
        .collect();
    let topologies: Vec<TopologySpec> =
        (0..rng.random_range(1..=3)).map(|k| topology(rng, n, format!("G{}", k + 1))).collect();
    let names: Vec<String> = topologies.iter().map(|t| t.name().to_string()).collect();
    let switching = match (names.len(), rng.random_range(0..3)) {
        (1, _) => None,
        (_, 0) => Some(SwitchingSpec::Periodic {
            cycle: names.clone(),
            dwell_s: Dwell::One(round((uniform(rng, 0.5, 4.0) / dt).round() * dt, 2)),
        }),
        (_, 1) => {
            let mut t = 0.0;
            let mut entries = Vec::new();
            while t < duration {
                entries.push(TableEntry {
                    time_s: round(t, 2),
                    topology: names[rng.random_range(0..names.len())].clone(),
                });
                t += round((uniform(rng, 0.5, 6.0) / dt).round() * dt, 2);
            }
            Some(SwitchingSpec::Table { entries })
        }
        _ => {
            let lo = round((uniform(rng, 0.5, 2.0) / dt).round() * dt, 2);
            Some(SwitchingSpec::Random {
                topologies: Vec::new(),
                min_dwell_s: lo,
                max_dwell_s: round(lo + 2.0, 2),
                seed: Some(rng.random()),
            })
        }
    };
    let phase_count = rng.random_range(1..=3);
    let first = centre(rng, origin, duration);
    let mut phases = Vec::new();
    for k in 0..phase_count {
        let start = if k == 0 { 0.0 } else { round(((duration * k as f64 / phase_count as f64) / dt).round() * dt, 2) };
        let transition = if k == 0 || rng.random_bool(0.3) {
            Transition::Hard
        } else {
            Transition::Smooth { duration_s: round((uniform(rng, 1.0, 6.0) / dt).round() * dt, 2) }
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
    let safety = SafetySettings {
        cbf,
        gamma: round(if cbf == CbfKind::SecondOrder { uniform(rng, 0.5, 10.0) } else { uniform(rng, 0.5, 8.0) }, 3),
        safety_distance_m: ds,
        sensing_range_m: rng.random_bool(0.3).then(|| round(ds * uniform(rng, 1.5, 5.0), 3)),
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
        speed_max_mps: rng.random_bool(0.15).then(|| round(uniform(rng, 1.0, 6.0), 3)),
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
            windows: vec![[round(duration - 5.0, 2), duration]],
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
    let at_rest = sc.agents.iter().all(|a| a.v == [0.0; 3]);
    let range_ok = s.sensing_range_m.is_none() || s.sensing_speed_limit;
    if !(s.enabled && at_rest && range_ok) {
        return None;
    }
    if s.cbf != CbfKind::SecondOrder || boxed {
        return None;
    }
    match (s.mode, s.share_rule) {
        (FilterMode::Decentralized, ShareRule::Brake) => Some("second-order, decentralized, brake-split shares"),
        (FilterMode::Centralized, _)
            if s.obstacles.is_empty()
                && s.altitude_max_m.is_none()
                && s.sensing_range_m.is_none()
                && s.speed_max_mps.is_none() =>
        {
            Some("second-order, centralized, pairs and a floor only")
        }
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

/// Everything that is wrong with one scenario's runs, in words.
fn check(seed: u64, sc: &Scenario) -> Option<Vec<String>> {
    let (system, _) = sc.check().ok()?;
    let with = system.run(&mut NoObserver);
    let off = Scenario { safety: SafetySettings { enabled: false, ..sc.safety.clone() }, ..sc.clone() };
    let without = off.build().expect("the same scenario without the filter").run(&mut NoObserver);
    let mut wrong = Vec::new();
    let breaches: u64 = with.environment.iter().map(|e| e.breach_steps).sum();
    // The backup barrier: never infeasible while every pair and obstacle is outside its
    // keep-out set (its backup inputs serve every row at once), and what its first-order rows
    // let slip between samples is small; only a pair that slipped inside can make it infeasible.
    if sc.safety.cbf == CbfKind::Backup && guaranteed_inputs(sc) {
        let depth = (with.safety_distance_m - with.min_distance_m).max(0.0);
        let env_depth = with.environment.iter().map(|e| e.max_depth_m).fold(0.0, f64::max);
        let slipped = with.violations > 0 || breaches > 0;
        if (with.qp.infeasible_steps > 0 && !slipped) || with.qp.failed_steps > 0 {
            wrong.push(format!(
                "backup barrier, but {} infeasible and {} failed steps with nothing inside a keep-out set",
                with.qp.infeasible_steps, with.qp.failed_steps
            ));
        }
        if depth > 0.01 * with.safety_distance_m || env_depth > 0.01 * with.safety_distance_m {
            wrong
                .push(format!("backup barrier drifts {depth:.3e} m below D_s, {env_depth:.3e} m into the environment"));
        }
    }
    if let Some(class) = guaranteed(sc) {
        if with.violations > 0 || breaches > 0 || with.qp.infeasible_steps > 0 || with.qp.failed_steps > 0 {
            wrong.push(format!(
                "guaranteed ({class}) but {} violations (min {:.6} m), {breaches} breach samples, {} infeasible and {} failed steps",
                with.violations, with.min_distance_m, with.qp.infeasible_steps, with.qp.failed_steps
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
    let converges =
        |r: &RunSummary| r.status == RunStatus::Completed && r.final_tracking_error_m < 0.1 * r.safety_distance_m;
    if converges(&without) {
        // An agent held back at the end by a speed limit or the acceleration box lags by what
        // that limit allows (the summary names it): the limit, not the filter driving it away.
        let limited = with.end.as_ref().is_some_and(|e| {
            e.agents.first().is_some_and(|a| matches!(a.held_by, Some(Constraint::SpeedLimit | Constraint::AccelBox)))
        });
        if with.status != RunStatus::Completed || (with.final_tracking_error_m >= 100.0 && !limited) {
            wrong.push(format!(
                "the filter drives agents away: final error {:.3e} m ({:?}) where the filter-free run ends at {:.3e} m",
                with.final_tracking_error_m, with.status, without.final_tracking_error_m
            ));
        }
        if let Some(end) = &with.end {
            for a in &end.agents {
                // Held now, held before (then released), closing, pushed by the deadlock
                // rule, or never held while others were (the protocol couples errors): each is
                // a cause the summary states.
                let accounted = a.held_by.is_some()
                    || a.last_held_s.is_some()
                    || a.error_rate_mps < 0.0
                    || a.deadlock_active
                    || end.held + end.released > 0;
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
        if converges(&plain) && (with.status != RunStatus::Completed || with.final_tracking_error_m >= 100.0) {
            wrong.push(format!(
                "the deadlock rule drives agents away: {:.3e} m with it, {:.3e} m without",
                with.final_tracking_error_m, plain.final_tracking_error_m
            ));
        }
    }
    if wrong.is_empty() {
        return Some(Vec::new());
    }
    Some(wrong.into_iter().map(|w| format!("seed {seed} [{}]: {w}", describe(sc))).collect())
}

#[test]
fn random_scenarios_keep_the_safety_promises() {
    let count = std::env::var("SKEIN_RANDOM_SCENARIOS").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_COUNT);
    let first = std::env::var("SKEIN_RANDOM_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0u64);
    let (mut valid, mut guaranteed_runs, mut problems) = (0, 0, Vec::new());
    let results: Vec<(u64, Scenario, Option<Vec<String>>)> = {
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
    for (_, sc, r) in results {
        if let Some(w) = r {
            valid += 1;
            guaranteed_runs += guaranteed(&sc).is_some() as usize;
            problems.extend(w);
        }
    }
    eprintln!("{valid} of {count} random scenarios valid, {guaranteed_runs} in guaranteed configurations");
    assert!(valid * 10 >= count as usize * 8, "only {valid} of {count} generated scenarios are valid");
    assert!(guaranteed_runs * 8 >= valid, "too few guaranteed configurations to test: {guaranteed_runs}");
    assert!(problems.is_empty(), "{} problems:\n{}", problems.len(), problems.join("\n"));
}

/// Writes scenario `SKEIN_DUMP_SEED` as JSON to stdout (for `skein run` on a reproducer).
#[test]
fn dump_one() {
    if let Some(seed) = std::env::var("SKEIN_DUMP_SEED").ok().and_then(|v| v.parse().ok()) {
        println!("{}", serde_json::to_string(&scenario(seed)).unwrap());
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
        rows.push((ra, rb));
    }
    let stat = |f: &dyn Fn(&RunSummary) -> f64, pick: usize| -> (f64, usize) {
        let v: Vec<f64> = rows.iter().map(|(a, b)| f(if pick == 0 { a } else { b })).collect();
        (v.iter().sum::<f64>(), v.iter().filter(|x| **x > 0.0).count())
    };
    let depth = |r: &RunSummary| (r.safety_distance_m - r.min_distance_m).max(0.0);
    for (name, pick) in [("braking", 0), ("backup", 1)] {
        let (viol, runs_v) = stat(&|r| r.violations as f64, pick);
        let (inf, runs_i) = stat(&|r| r.qp.infeasible_steps as f64, pick);
        let worst = rows.iter().map(|(a, b)| depth(if pick == 0 { a } else { b })).fold(0.0, f64::max);
        let breach = stat(&|r| r.environment.iter().map(|e| e.breach_steps).sum::<u64>() as f64, pick);
        eprintln!(
            "{name:8} {} scenarios: {viol} violation samples in {runs_v} runs, {inf} infeasible steps in {runs_i} runs, \
             worst depth {worst:.4} m, {} breach samples in {} runs",
            rows.len(),
            breach.0,
            breach.1
        );
    }
}
