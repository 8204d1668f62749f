//! The world's perturbations (model §9) against independent facts: neutral settings are the
//! ideal run bit for bit, total loss is the protocol without neighbour terms bit for bit, a
//! constant wind leaves the closed-form steady-state error, noise has its σ and its bound,
//! random streams are keyed per agent, failures and dropouts are counted, and the filter
//! avoids an agent that dropped out.

use skein::scenario::{AgentSpec, Scenario};
use skein::sim::{
    Actuator, AfterDropout, Disturbances, Dropout, Frame, LinkFailure, Links, Loss, MeasurementNoise, NoObserver,
    Observer, RunSummary, Wind,
};
use skein::Vec3;

fn paper(duration: f64) -> Scenario {
    Scenario::builtin("paper").unwrap().with_duration(duration)
}

/// Every recorded frame's positions and extra columns.
#[derive(Default)]
struct Trace {
    p: Vec<Vec<Vec3>>,
    extra: Vec<Vec<f64>>,
    columns: Vec<&'static str>,
}

impl Observer for Trace {
    fn frame(&mut self, f: &Frame<'_>) {
        self.p.push(f.p.to_vec());
        self.extra.push(f.extra.to_vec());
        self.columns = f.columns.to_vec();
    }
}

fn run(sc: &Scenario) -> (RunSummary, Trace) {
    let system = sc.build().unwrap_or_else(|e| panic!("{e}"));
    let mut trace = Trace::default();
    let summary = system.run(&mut trace);
    (summary, trace)
}

/// Settings that perturb nothing — σ = 0, calm air, an actuator without lag or saturation,
/// links with no delay and no loss — give the ideal run bit for bit.
#[test]
fn neutral_perturbations_are_the_ideal_run() {
    let ideal = paper(30.0);
    let mut neutral = ideal.clone();
    neutral.disturbances = Some(Disturbances {
        measurement: Some(MeasurementNoise::default()),
        wind: Some(Wind::default()),
        actuator: Some(Actuator { accel_max_mps2: None, lag_tau_s: Some(0.0) }),
    });
    neutral.links = Some(Links { loss: Some(Loss::Bernoulli { p: 0.0 }), ..Links::default() });
    let (a, ta) = run(&ideal);
    let (mut b, tb) = run(&neutral);
    assert_eq!(ta.p, tb.p, "same trajectory, bit for bit");
    assert!(a.qp.active_steps > 100, "the filter had work to do");
    let report = b.perturbations.take().expect("a perturbed run reports");
    assert_eq!(report.max_position_error_m, 0.0);
    assert_eq!(report.messages.as_ref().unwrap().lost, 0);
    assert_eq!(report.messages.as_ref().unwrap().max_age_used_s, 0.0);
    b.end = a.end.clone(); // the end reason says the world is perturbed
    assert_eq!(a, b);
}

/// With every message lost the protocol has only each agent's own terms: the run is exactly
/// the run with k3 = k4 = 0 and perfect links, and the report says every term went without.
#[test]
fn total_loss_is_tracking_on_own_terms() {
    let mut lossy = paper(30.0);
    lossy.links = Some(Links { loss: Some(Loss::Bernoulli { p: 1.0 }), ..Links::default() });
    let mut own = paper(30.0);
    own.gains.k3 = 0.0;
    own.gains.k4 = 0.0;
    let (s, tl) = run(&lossy);
    let (o, to) = run(&own);
    assert_eq!(tl.p, to.p);
    assert_eq!(s.min_distance_m, o.min_distance_m);
    let m = s.perturbations.unwrap().messages.unwrap();
    assert_eq!(m.terms_used, 0);
    assert!(m.terms_without_message > 0);
    assert_eq!(m.lost, m.sent);
    // Each step every agent of G1..G3 has its in-neighbours' terms missing: 4 or 5 per step.
    assert!(m.terms_without_message >= 4 * 3001 && m.terms_without_message <= 5 * 3001);
    // Own terms still track the references (k1 = 1, k2 = 2 are Hurwitz alone).
    assert!(s.tracking_windows[0].max_error_m.unwrap() < 0.05);
}

/// A constant wind w on an agent holding a fixed point leaves the steady-state error w / k1
/// of ë + k2 ė + k1 e = w (filter off), to rounding.
#[test]
fn constant_wind_leaves_the_closed_form_offset() {
    let mut sc = Scenario::from_toml_str(
        r#"
name = "hover"
[gains]
k1 = 1.5
k2 = 2.0
k3 = 0.0
k4 = 0.0
[[agents]]
p = [0.0, 0.0, 5.0]
[[topologies]]
kind = "edges"
name = "none"
edges = []
[[phases]]
start_s = 0.0
centre.x = { poly = [0.0] }
centre.y = { poly = [0.0] }
centre.z = { poly = [5.0] }
shape = { kind = "offsets", offsets = [[0, 0, 0]] }
[safety]
enabled = false
[simulation]
dt_s = 0.01
duration_s = 40.0
"#,
    )
    .unwrap();
    let w = [0.3, -0.2, 0.1];
    sc.disturbances =
        Some(Disturbances { wind: Some(Wind { mean_mps2: w, ..Wind::default() }), ..Disturbances::default() });
    let (s, t) = run(&sc);
    let end = t.p.last().unwrap()[0] - Vec3::new(0.0, 0.0, 5.0);
    let want = Vec3::from(w) / 1.5;
    assert!((end - want).norm() < 1e-9, "offset {end:?}, closed form {want:?}");
    assert!((s.final_tracking_error_m - want.norm()).abs() < 1e-9);
    assert!((s.perturbations.unwrap().max_wind_mps2 - Vec3::from(w).norm()).abs() < 1e-15);
    // The recorded columns: the actuator's output (the command) and the wind.
    assert_eq!(t.columns, ["adel_x", "adel_y", "adel_z", "wind_x", "wind_y", "wind_z"]);
    assert_eq!(&t.extra.last().unwrap()[3..6], &w);
}

/// Measurement noise as recorded: each axis has the σ asked for (unbounded), and a bound is
/// never exceeded.
#[test]
fn measurement_noise_has_its_sigma_and_bound() {
    let mut sc = paper(20.0);
    sc.safety.enabled = false;
    let sigma = 0.05;
    sc.disturbances = Some(Disturbances {
        measurement: Some(MeasurementNoise {
            position_sigma_m: sigma,
            velocity_sigma_mps: 0.02,
            position_bound_m: None,
            velocity_bound_mps: Some(0.03),
        }),
        ..Disturbances::default()
    });
    let (s, t) = run(&sc);
    assert_eq!(&t.columns[..3], &["pmeas_x", "pmeas_y", "pmeas_z"]);
    let (mut sum2, mut count) = (0.0, 0.0);
    for (p, extra) in t.p.iter().zip(&t.extra) {
        for i in 0..5 {
            let row = &extra[6 * i..6 * i + 6];
            for ax in 0..3 {
                let e = row[ax] - p[i][ax];
                sum2 += e * e;
                count += 1.0;
            }
        }
    }
    let got = (sum2 / count).sqrt();
    assert!((got - sigma).abs() < 0.002, "σ {got} (from {count} draws)");
    let r = s.perturbations.unwrap();
    assert!(r.max_velocity_error_mps <= 0.03 * 3f64.sqrt() + 1e-15);
    assert!(r.max_position_error_m > 3.0 * sigma, "an unbounded Gaussian goes past 3σ in 5·10⁴ draws");
}

/// The draws are keyed per agent: with agents uncoupled (no neighbour terms, no filter) agent
/// 1's noisy, gusty run is the same whether there are two agents or three, and another seed
/// changes it.
#[test]
fn streams_are_keyed_per_agent_and_seed() {
    let make = |n: usize, seed: u64| {
        let mut sc = Scenario::from_toml_str(&format!(
            r#"
name = "apart"
[gains]
k1 = 1.0
k2 = 2.0
k3 = 0.0
k4 = 0.0
{}
[[topologies]]
kind = "edges"
name = "none"
edges = []
[[phases]]
start_s = 0.0
centre.x = {{ poly = [0.0, 1.0] }}
centre.y = {{ poly = [0.0] }}
centre.z = {{ poly = [5.0] }}
shape = {{ kind = "offsets", offsets = [{}] }}
[safety]
enabled = false
[simulation]
duration_s = 5.0
seed = {seed}
"#,
            "[[agents]]\np = [0.0, 0.0, 5.0]\n".repeat(n),
            (0..n).map(|i| format!("[0, {}, 0]", 10 * i)).collect::<Vec<_>>().join(", ")
        ))
        .unwrap();
        sc.agents.iter_mut().enumerate().for_each(|(i, a)| *a = AgentSpec::at([0.0, 10.0 * i as f64, 5.0]));
        sc.disturbances = Some(Disturbances {
            measurement: Some(MeasurementNoise {
                position_sigma_m: 0.1,
                velocity_sigma_mps: 0.1,
                ..Default::default()
            }),
            wind: Some(Wind { gust_sigma_mps2: 0.5, ..Wind::default() }),
            actuator: None,
        });
        let (_, t) = run(&sc);
        t.p.iter().map(|p| p[0]).collect::<Vec<_>>()
    };
    let two = make(2, 7);
    assert!(two == make(3, 7), "agent 1's run depends on the others' draws");
    assert!(two != make(2, 8), "the seed changes nothing");
}

/// A link failure stops exactly its steps' messages; a dropout stops all of an agent's, and
/// the agent then hovers to rest while the others' filters keep D_s from it — in both modes.
#[test]
fn failures_and_dropouts_are_counted_and_avoided() {
    let mut sc = paper(10.0);
    sc.links =
        Some(Links { failures: vec![LinkFailure { from: 1, to: 2, start_s: 1.0, end_s: 2.5 }], ..Links::default() });
    let (s, _) = run(&sc);
    let m = s.perturbations.unwrap().messages.unwrap();
    assert_eq!(m.not_sent, 150, "[1, 2.5) s at dt = 0.01 s");
    assert_eq!(m.lost, 0);

    for mode in ["centralized", "decentralized"] {
        let mut sc = paper(40.0);
        sc.safety.mode = if mode == "centralized" {
            skein::safety::FilterMode::Centralized
        } else {
            skein::safety::FilterMode::Decentralized
        };
        // UAV 3 drops out in the crossing.
        sc.dropouts = vec![Dropout { agent: 3, at_s: 21.0, then: AfterDropout::Hover, hover_tau_s: 1.0 }];
        sc.links = Some(Links::default());
        let system = sc.build().unwrap();
        let mut st = system.initial_state();
        while system.step(&mut st, &mut NoObserver) == skein::sim::StepOutcome::Continue {}
        let s = system.summary(&st);
        assert!(st.velocities()[2].norm() < 1e-3, "{mode}: hovered to rest");
        assert_eq!(s.violations, 0, "{mode}: the others avoid it (min {} m)", s.min_distance_m);
        let m = s.perturbations.unwrap().messages.unwrap();
        // UAV 3 sends on its out-links of any topology (3→5 in G1, 3→4 in G2, 3→2 in G3).
        assert_eq!(m.not_sent, 3 * (4001 - 2100), "{mode}");
        // Perfect links or none: a dropped-out agent sends nothing either way.
        let mut without = sc.clone();
        without.links = None;
        let (a, b) = (run(&sc).1, run(&without).1);
        assert!(a.p == b.p, "{mode}: a dropped agent still sent without [links]");
    }
}

/// Validation places every bad perturbation value at its key.
#[test]
fn bad_perturbations_are_placed_at_their_keys() {
    let text = skein::builtin::FILES.iter().find(|f| f.0 == "paper").unwrap().1.to_string()
        + r#"
[disturbances.measurement]
position_sigma_m = -0.1
velocity_sigma_mps = 0.2
velocity_bound_mps = 0.01
[disturbances.wind]
gust_tau_s = 0.0
[disturbances.actuator]
accel_max_mps2 = 0.0
[links]
delay_steps = 1000000
loss = { model = "gilbert-elliott", p_gb = 1.5, p_bg = 0.2 }
failures = [{ from = 1, to = 9, start_s = 3.0, end_s = 2.0 }]
[[dropouts]]
agent = 6
at_s = -1.0
then = "hover"
"#;
    let sc = Scenario::from_toml_str(&text).unwrap();
    let v = sc.validate();
    let keys: Vec<String> = v.errors().map(|d| d.path.to_string()).collect();
    for want in [
        "disturbances.measurement.position_sigma_m",
        "disturbances.measurement.velocity_bound_mps",
        "disturbances.wind.gust_tau_s",
        "disturbances.actuator.accel_max_mps2",
        "links.delay_steps",
        "links.loss.p_gb",
        "links.failures[0].to",
        "links.failures[0]",
        "dropouts[0].agent",
        "dropouts[0].at_s",
    ] {
        assert!(keys.iter().any(|k| k == want), "{want} not in {keys:?}");
    }
    // An unknown key is a deserialisation error, as everywhere.
    let typo = text.replace("gust_tau_s = 0.0", "gust_tau = 1.0");
    assert!(Scenario::from_toml_str(&typo).unwrap_err().to_string().contains("gust_tau"));
}

/// A system assembled in code, bypassing scenario validation, still refuses perturbations it
/// could not run — a negative noise bound would make the truncated draws loop for ever — with
/// the key.
#[test]
fn systems_refuse_perturbations_they_cannot_run() {
    let mut sc = paper(1.0);
    sc.disturbances = Some(Disturbances {
        measurement: Some(MeasurementNoise {
            position_sigma_m: 0.1,
            position_bound_m: Some(-1.0),
            ..Default::default()
        }),
        ..Disturbances::default()
    });
    assert!(sc.build().is_err(), "validation refuses it");
    // The parts as the scenario would build them, handed to System::new directly.
    let system_parts = skein::sim::SystemParts {
        name: "x".into(),
        initial_p: sc.initial_positions(),
        initial_v: vec![Vec3::zeros(); 5],
        topologies: sc.build_topologies().unwrap(),
        switching: sc.switching_signal().unwrap(),
        plan: sc.build_plan().unwrap(),
        gains: sc.gains,
        safety: sc.safety_settings(),
        sim: sc.simulation.clone(),
        perturbations: sc.perturbations(),
    };
    let e = skein::sim::System::new(system_parts).err().expect("System::new refuses a negative bound");
    assert_eq!(e.key(), "disturbances.measurement.position_bound_m", "{e}");
}

/// Random perturbed worlds nobody tuned — every kind of perturbation at random strengths, both
/// filter modes, with and without the robust margin — never panic or hang, reproduce bit for
/// bit, keep their reports consistent with their settings, and explain every violation (in a
/// world that perturbs the filter's assumptions, `perturbed`; never `unexplained`).
/// `SKEIN_RANDOM_WORLDS=N` runs N instead of 40.
#[test]
fn random_perturbed_worlds_are_reported_truthfully() {
    use rand::{Rng, SeedableRng};
    use skein::sim::ViolationCause;
    let count: u64 = std::env::var("SKEIN_RANDOM_WORLDS").ok().and_then(|v| v.parse().ok()).unwrap_or(40);
    for case in 0..count {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(case);
        let mut sc = paper(30.0);
        sc.simulation.seed = rng.random();
        if rng.random_bool(0.5) {
            sc.safety.mode = skein::safety::FilterMode::Decentralized;
        }
        let bound = rng.random_bool(0.5).then(|| rng.random_range(0.02..0.3));
        let sigma = rng.random_range(0.0..0.1);
        let measurement = rng.random_bool(0.7).then(|| MeasurementNoise {
            position_sigma_m: sigma,
            velocity_sigma_mps: rng.random_range(0.0..0.1),
            position_bound_m: bound.map(|b: f64| b.max(0.25 * sigma)),
            velocity_bound_mps: None,
        });
        let wind = rng.random_bool(0.6).then(|| Wind {
            mean_mps2: [rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-0.2..0.2)],
            gust_sigma_mps2: rng.random_range(0.0..0.5),
            gust_tau_s: rng.random_range(0.2..5.0),
        });
        let actuator = rng.random_bool(0.4).then(|| Actuator {
            accel_max_mps2: rng.random_bool(0.5).then(|| rng.random_range(3.0..20.0)),
            lag_tau_s: rng.random_bool(0.5).then(|| rng.random_range(0.0..0.3)),
        });
        sc.disturbances = Some(Disturbances { measurement, wind, actuator });
        let full_loss = rng.random_bool(0.1);
        if rng.random_bool(0.7) {
            let loss = if full_loss {
                Some(Loss::Bernoulli { p: 1.0 })
            } else if rng.random_bool(0.5) {
                Some(Loss::Bernoulli { p: rng.random_range(0.0..0.5) })
            } else {
                Some(Loss::GilbertElliott {
                    p_gb: rng.random_range(0.0..0.1),
                    p_bg: rng.random_range(0.05..0.5),
                    loss_good: rng.random_range(0.0..0.05),
                    loss_bad: rng.random_range(0.5..1.0),
                })
            };
            let start = rng.random_range(0.0..25.0);
            sc.links = Some(Links {
                delay_steps: rng.random_range(0..6),
                jitter_steps: rng.random_range(0..4),
                loss,
                max_age_s: rng.random_bool(0.3).then(|| rng.random_range(0.05..2.0)),
                failures: vec![LinkFailure {
                    from: 1,
                    to: 2,
                    start_s: start,
                    end_s: start + rng.random_range(0.5..5.0),
                }],
            });
        }
        if rng.random_bool(0.3) {
            let then = if rng.random_bool(0.5) { AfterDropout::Hover } else { AfterDropout::Hold };
            sc.dropouts = vec![Dropout {
                agent: rng.random_range(1..=5),
                at_s: rng.random_range(0.0..28.0),
                then,
                hover_tau_s: 1.0,
            }];
        }
        if rng.random_bool(0.3) {
            sc.safety.robust = Some(skein::safety::RobustMargin {
                position_error_m: bound.map_or(0.1, |b| b * 3f64.sqrt()),
                velocity_error_mps: 0.0,
                disturbance_mps2: 0.0,
            });
        }
        let what = format!("case {case} (mode {:?}, robust {})", sc.safety.mode, sc.safety.robust.is_some());
        let system = sc.build().unwrap_or_else(|e| panic!("{what}: {e}"));
        let s = system.run(&mut NoObserver);
        assert_eq!(s, system.run(&mut NoObserver), "{what}: not reproducible");
        // Nothing drawn on: the ideal world, with no report.
        let Some(r) = s.perturbations.as_ref() else {
            assert!(!sc.perturbations().any(), "{what}: a perturbed run reports");
            assert!(s.violation_episodes.iter().all(|e| e.cause != ViolationCause::Unexplained), "{what}");
            continue;
        };
        if let Some(b) = sc.disturbances.as_ref().and_then(|d| d.measurement).and_then(|m| m.position_bound_m) {
            assert!(r.max_position_error_m <= b * 3f64.sqrt() + 1e-12, "{what}");
        }
        if let Some(m) = &r.messages {
            assert!(m.lost <= m.sent, "{what}");
            assert_eq!((m.sent + m.not_sent) % (system.steps() + 1), 0, "{what}: every link, every step");
            if full_loss && sc.links.is_some() {
                assert_eq!(m.terms_used, 0, "{what}");
            }
        }
        for e in &s.violation_episodes {
            assert_ne!(e.cause, ViolationCause::Unexplained, "{what}: {e:?}");
        }
    }
}
