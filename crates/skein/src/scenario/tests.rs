use super::*;
use crate::reference::Sine;
use crate::safety::{CbfKind, FilterMode, ShareRule};
use crate::sim::{Frame, Observer};

/// model §8's scenario, written in Rust (`scenarios/paper.toml` is held to it below).
fn paper() -> Scenario {
    let ax = |poly: Vec<f64>, sines: Vec<Sine>| AxisSignal { poly, sines };
    let c0 = CentreSpec::axes(
        ax(vec![0.0, 0.5], vec![]),
        ax(vec![], vec![Sine { amplitude: 1.5, omega: 0.1, phase: 0.0 }]),
        ax(vec![2.0, 0.05], vec![]),
    );
    let c1 = CentreSpec { time_shift_s: Some(5.0), ..c0.clone() };
    let edges =
        |e: &[[usize; 2]], name: &str| TopologySpec::Edges { name: name.into(), edges: e.to_vec(), weights: None };
    Scenario {
        name: "paper".into(),
        description: String::new(),
        gains: Gains::PAPER,
        agents: [[0.0, 0.0, 2.0], [2.0, 2.0, 2.0], [-2.0, 2.0, 2.0], [4.0, 4.0, 2.0], [-4.0, 4.0, 2.0]]
            .into_iter()
            .map(AgentSpec::at)
            .collect(),
        topologies: vec![
            edges(&[[1, 2], [1, 3], [2, 4], [3, 5]], "G1"),
            edges(&[[1, 2], [2, 3], [3, 4], [4, 5], [5, 1]], "G2"),
            edges(&[[2, 1], [3, 2], [4, 3], [5, 4], [1, 5]], "G3"),
        ],
        switching: Some(SwitchingSpec::Periodic {
            cycle: vec!["G1".into(), "G2".into(), "G3".into()],
            dwell_s: Dwell::One(3.0),
        }),
        phases: vec![
            PhaseSpec {
                start_s: 0.0,
                centre: c0,
                shape: Shape::Offsets {
                    offsets: vec![
                        [0.0, 0.0, 0.0],
                        [2.0, 2.0, 0.0],
                        [-2.0, 2.0, 0.0],
                        [4.0, 4.0, 0.0],
                        [-4.0, 4.0, 0.0],
                    ],
                },
                transition: Transition::Hard,
            },
            PhaseSpec {
                start_s: 20.0,
                centre: c1,
                shape: Shape::Polygon { radius: 3.0, phase_deg: 72.0 },
                transition: Transition::Smooth { duration_s: 5.0 },
            },
        ],
        safety: SafetySettings::default(),
        simulation: SimSettings {
            dt_s: 0.01,
            duration_s: 50.0,
            record_every: 1,
            windows: vec![[10.0, 20.0], [40.0, 50.0]],
            seed: 0,
        },
        disturbances: None,
        links: None,
        dropouts: Vec::new(),
    }
}

fn errors(sc: &Scenario) -> Vec<String> {
    sc.validate().errors().map(|d| d.to_string()).collect()
}
fn warnings(sc: &Scenario) -> Vec<String> {
    sc.validate().warnings().map(|d| d.to_string()).collect()
}

#[test]
fn paper_validates_cleanly_and_builds() {
    let sc = paper();
    assert_eq!(sc.validate().diagnostics, vec![], "{}", sc.validate());
    let sys = sc.build().unwrap();
    assert_eq!(sys.agents(), 5);
    assert_eq!(sys.steps(), 5000);
}

/// Each semantic check reports its own message at the right key path, with expected/found.
#[test]
fn each_semantic_error_names_its_key_path() {
    type Edit = fn(&mut Scenario);
    let cases: Vec<(Edit, &str, &str)> = vec![
        (
            |s| s.topologies[0] = TopologySpec::Edges { name: "G1".into(), edges: vec![[1, 2], [1, 7]], weights: None },
            "topologies[0].edges[1][1]",
            "unknown agent id: agent 7 does not exist: expected an agent id in 1..=5",
        ),
        (
            |s| s.topologies[1] = TopologySpec::Edges { name: "G2".into(), edges: vec![[3, 3]], weights: None },
            "topologies[1].edges[0]",
            "self-loop",
        ),
        (
            |s| {
                s.topologies[0] = TopologySpec::Edges {
                    name: "G1".into(),
                    edges: vec![[1, 2], [1, 3], [2, 4], [3, 5]],
                    weights: Some(vec![1.0, -2.0, 1.0, 1.0]),
                }
            },
            "topologies[0].weights[1]",
            "must be positive: expected a number > 0, found -2",
        ),
        (
            |s| {
                s.topologies[0] = TopologySpec::Edges {
                    name: "G1".into(),
                    edges: vec![[1, 2], [1, 3], [2, 4], [3, 5]],
                    weights: Some(vec![1.0, 1.0, f64::NAN, 1.0]),
                }
            },
            "topologies[0].weights[2]",
            "found NaN",
        ),
        (|s| s.gains.k3 = -0.5, "gains.k3", "must not be negative"),
        (|s| s.gains.k2 = f64::INFINITY, "gains.k2", "expected a finite number, found inf"),
        (|s| s.phases[1].start_s = -3.0, "phases[1].start_s", "negative"),
        (
            |s| s.phases[1].start_s = 0.0,
            "phases[1].start_s",
            "phases are out of order: expected a start after phases[0].start_s = 0 s, found 0 s",
        ),
        (|s| s.phases[1].start_s = 20.005, "phases[1].start_s", "not a multiple of dt"),
        (
            |s| {
                s.switching =
                    Some(SwitchingSpec::Periodic { cycle: vec!["G1".into(), "G2".into()], dwell_s: Dwell::One(0.001) })
            },
            "switching.dwell_s",
            "shorter than one step: expected at least dt = 0.01 s, found 0.001 s",
        ),
        (
            |s| {
                s.switching = Some(SwitchingSpec::Periodic {
                    cycle: vec!["G1".into(), "G2".into(), "G3".into()],
                    dwell_s: Dwell::One(3.005),
                })
            },
            "switching.dwell_s",
            "not a multiple of dt",
        ),
        (
            |s| {
                s.switching = Some(SwitchingSpec::Table {
                    entries: vec![
                        TableEntry { time_s: 0.0, topology: "G1".into() },
                        TableEntry { time_s: 1.234, topology: "G2".into() },
                    ],
                })
            },
            "switching.entries[1].time_s",
            "a switching instant is not a multiple of dt",
        ),
        (
            |s| {
                s.switching =
                    Some(SwitchingSpec::Periodic { cycle: vec!["G1".into(), "G22".into()], dwell_s: Dwell::One(3.0) })
            },
            "switching.cycle[1]",
            "did you mean `G2`?",
        ),
        (
            |s| s.agents[1].p = [0.5, 0.5, 2.0],
            "agents[1].p",
            "agents 1 and 2 start closer than the safety distance D_s",
        ),
        (|s| s.agents[3].v[1] = f64::NAN, "agents[3].v[1]", "found NaN"),
        (|s| s.agents[0].p[0] = 1e300, "agents[0].p[0]", "out of range"),
        (|s| s.simulation.duration_s = 1e9, "simulation.duration_s", "too many steps to run"),
        (|s| s.simulation.dt_s = 0.0, "simulation.dt_s", "must be positive"),
        (|s| s.simulation.duration_s = 50.005, "simulation.duration_s", "not a multiple of dt"),
        (|s| s.simulation.record_every = 0, "simulation.record_every", "at least 1"),
        (|s| s.simulation.windows[0] = [20.0, 10.0], "simulation.windows[0]", "must end after it starts"),
        (|s| s.safety.gamma = f64::NAN, "safety.gamma", "found NaN"),
        (|s| s.safety.cbf = CbfKind::Braking, "safety.accel_max", "needs an acceleration bound"),
        (|s| s.safety.altitude_min_m = Some(3.0), "agents[0].p[2]", "starts below the floor"),
        (
            |s| s.safety.obstacles = vec![crate::safety::Obstacle { centre: [2.0, 2.0, 2.5], radius: 1.0 }],
            "agents[1].p",
            "starts inside obstacle safety.obstacles[0]",
        ),
        (
            |s| s.phases[1].shape = Shape::Polygon { radius: -3.0, phase_deg: 0.0 },
            "phases[1].shape.radius",
            "must be positive",
        ),
        (
            |s| s.phases[0].shape = Shape::Offsets { offsets: vec![[0.0; 3]; 4] },
            "phases[0].shape.offsets",
            "expected 5 offsets, found 4 offsets",
        ),
        (
            |s| {
                let mut third = s.phases[1].clone();
                third.start_s = 30.0;
                s.phases.push(third);
                s.phases[1].transition = Transition::Smooth { duration_s: 15.0 };
            },
            "phases[1].transition.duration_s",
            "runs into the next phase: expected at most 10 s",
        ),
        (
            |s| {
                s.phases[1].centre = CentreSpec {
                    kind: Some(CentreKind::Circle),
                    origin: Some([0.0; 3]),
                    omega: Some(0.1),
                    ..CentreSpec::default()
                }
            },
            "phases[1].centre.radius",
            "missing required key `radius` for a centre of kind `circle`",
        ),
        (
            |s| s.phases[1].centre = CentreSpec { kind: None, point: Some([0.0; 3]), ..CentreSpec::default() },
            "phases[1].centre.point",
            "add kind = \"constant\"",
        ),
        (|s| s.phases[0].centre.x.as_mut().unwrap().poly[1] = 1e12, "phases[0].centre", "leaves the range"),
        (
            |s| s.topologies.push(TopologySpec::Ring { name: "G1".into(), weight: 1.0, bidirectional: false }),
            "topologies[3].name",
            "already used by topologies[0]",
        ),
        (|s| s.name = "../x".into(), "name", "folder name"),
    ];
    for (edit, path, fragment) in cases {
        let mut sc = paper();
        edit(&mut sc);
        let v = sc.validate();
        let hit = v.errors().find(|d| d.path.to_string() == path);
        let hit = hit.unwrap_or_else(|| panic!("no error at {path}; got:\n{v}"));
        let text = hit.to_string();
        assert!(text.contains(fragment), "{path}: `{text}` lacks `{fragment}`");
        assert!(sc.build().is_err(), "{path}: build must refuse what validate rejects");
    }
}

#[test]
fn spanning_tree_is_a_warning_unless_the_gains_need_one() {
    let mut sc = paper();
    sc.topologies[2] = TopologySpec::Edges { name: "G3".into(), edges: vec![[1, 2], [3, 4]], weights: None };
    assert!(errors(&sc).is_empty(), "{:?}", errors(&sc));
    let w = warnings(&sc);
    assert!(w.iter().any(|w| w.starts_with("topologies[2]: topology `G3` has no directed spanning tree")), "{w:?}");
    sc.build().unwrap();
    sc.gains = Gains { k1: 0.0, k2: 0.0, k3: 0.5, k4: 1.0 };
    let e = errors(&sc);
    assert!(
        e.iter().any(|e| e.contains("no directed spanning tree") && e.contains("needed when k1 = k2 = 0")),
        "{e:?}"
    );
}

#[test]
fn hard_switch_warns_about_the_jump() {
    let mut sc = paper();
    sc.phases[1].transition = Transition::Hard;
    let w = warnings(&sc);
    assert!(
        w.iter().any(|w| w.starts_with("phases[1].transition: hard formation switch: the reference jumps by")),
        "{w:?}"
    );
    assert!(errors(&sc).is_empty());
}

/// Size guards answer from arithmetic, before anything large is built.
#[test]
fn oversized_scenarios_are_rejected_before_allocating() {
    let mut sc = paper();
    sc.agents = (0..60_000).map(|i| AgentSpec::at([3.0 * i as f64, 0.0, 2.0])).collect();
    sc.topologies = vec![TopologySpec::Complete { name: "G1".into(), weight: 1.0 }];
    sc.switching = None;
    sc.phases.truncate(1);
    sc.phases[0].shape = Shape::Line { spacing: 3.0, direction: [1.0, 0.0, 0.0] };
    let e = errors(&sc);
    assert!(e.iter().any(|e| e.contains("would not fit in memory")), "{e:?}");
    // A sensing range and a sparse graph make the same swarm fit.
    sc.safety.sensing_range_m = Some(5.0);
    sc.safety.mode = crate::safety::FilterMode::Decentralized;
    sc.topologies = vec![TopologySpec::Line { name: "G1".into(), weight: 1.0, bidirectional: false }];
    sc.simulation.duration_s = 0.1;
    sc.simulation.windows.clear();
    assert!(errors(&sc).is_empty(), "{:?}", errors(&sc));
    let est = sc.resources();
    assert!(est.pairs_per_step < 1e6 && est.memory_bytes < 1e9, "{est:?}");
    // Agent count itself is capped.
    sc.agents = (0..100_001).map(|i| AgentSpec::at([3.0 * i as f64, 0.0, 2.0])).collect();
    assert!(errors(&sc).iter().any(|e| e.starts_with("agents: too many agents")));
}

/// `simulation.seed` seeds every random topology and switching signal without a seed of its
/// own (the k-th random topology with seed + k), and nothing that has one.
#[test]
fn simulation_seed_reaches_everything_random_without_its_own_seed() {
    let mut sc = paper();
    let random = |k: usize, seed| TopologySpec::Random {
        name: format!("rnd{k}"),
        seed,
        root: 1,
        probability: 0.4,
        weight: 0.5,
        weight_max: Some(1.5),
    };
    sc.topologies = vec![random(0, None), random(1, None), random(2, Some(5))];
    sc.switching = Some(SwitchingSpec::Random { topologies: vec![], min_dwell_s: 1.0, max_dwell_s: 4.0, seed: None });
    let build = |sc: &Scenario| {
        let tops = sc.build_topologies().unwrap();
        let sys = sc.build().unwrap();
        (tops, sys.schedule().switch_times())
    };
    sc.simulation.seed = 0;
    let (a, sa) = build(&sc);
    sc.simulation.seed = 99;
    let (b, sb) = build(&sc);
    assert_ne!(a[0], b[0], "the first unseeded topology follows simulation.seed");
    assert_ne!(a[1], b[1], "and the second");
    assert_ne!(a[0].laplacian(), a[1].laplacian(), "two unseeded topologies differ (seed + k)");
    assert_eq!(a[2], b[2], "a topology with its own seed keeps it");
    assert_ne!(sa, sb, "unseeded random switching follows simulation.seed");
    // The same as spelling the seeds out.
    sc.topologies = vec![random(0, Some(99)), random(1, Some(100)), random(2, Some(5))];
    sc.switching =
        Some(SwitchingSpec::Random { topologies: vec![], min_dwell_s: 1.0, max_dwell_s: 4.0, seed: Some(99) });
    sc.simulation.seed = 0;
    let (c, sc_times) = build(&sc);
    assert_eq!((&c[0], &c[1]), (&b[0], &b[1]));
    assert_eq!(sc_times, sb);
}

#[test]
fn generated_topologies_and_centre_kinds_build() {
    let mut sc = paper();
    sc.topologies = vec![
        TopologySpec::KNearest { name: "near".into(), k: 2, weight: 1.0, mutual: false },
        TopologySpec::Random {
            name: "rnd".into(),
            seed: Some(3),
            root: 2,
            probability: 0.3,
            weight: 0.5,
            weight_max: Some(1.5),
        },
        TopologySpec::Ring { name: "ring".into(), weight: 2.0, bidirectional: true },
        TopologySpec::Star { name: "star".into(), centre: 3, weight: 1.0 },
        TopologySpec::Complete { name: "all".into(), weight: 1.0 },
        TopologySpec::Line { name: "line".into(), weight: 1.0, bidirectional: false },
    ];
    sc.switching =
        Some(SwitchingSpec::Random { topologies: vec![], min_dwell_s: 1.0, max_dwell_s: 4.0, seed: Some(9) });
    sc.phases[1].centre = CentreSpec {
        kind: Some(CentreKind::Waypoints),
        times_s: Some(vec![20.0, 30.0, 45.0]),
        points: Some(vec![[10.0, 0.0, 3.0], [20.0, 5.0, 4.0], [25.0, 0.0, 3.0]]),
        ..CentreSpec::default()
    };
    sc.phases[1].transition = Transition::Smooth { duration_s: 5.0 };
    assert_eq!(sc.validate().diagnostics, vec![], "{}", sc.validate());
    let tops = sc.build_topologies().unwrap();
    assert!(tops.iter().all(|t| t.has_spanning_tree()));
    assert_eq!(tops[2].edge_count(), 10);
    assert!(tops[1].spanning_tree_roots().contains(&1));
    let sys = sc.build().unwrap();
    let r = sys.plan().reference(0, 45.0);
    let slot = sys.plan().phases()[1].offsets[0];
    assert!((r.p - slot - Vec3::new(25.0, 0.0, 3.0)).norm() < 1e-9, "{:?}", r.p);
    assert!(r.v.norm() < 1e-12, "the path rests at its last waypoint");
    // Every centre kind evaluates to what it says.
    let circle = CentreSpec {
        kind: Some(CentreKind::Helix),
        origin: Some([1.0, 2.0, 3.0]),
        radius: Some(4.0),
        omega: Some(0.5),
        phase_deg: Some(90.0),
        climb: Some(0.2),
        ..CentreSpec::default()
    }
    .build()
    .unwrap();
    let at0 = circle.eval(0.0);
    assert!((at0.p - Vec3::new(1.0, 6.0, 3.0)).norm() < 1e-12, "{:?}", at0.p);
    assert!((circle.eval(10.0).p.z - 5.0).abs() < 1e-12);
    let line = CentreSpec {
        kind: Some(CentreKind::Line),
        start: Some([1.0, 0.0, 0.0]),
        velocity: Some([0.0, 2.0, 0.0]),
        ..CentreSpec::default()
    };
    assert_eq!(line.build().unwrap().eval(3.0).p, Vec3::new(1.0, 6.0, 0.0));
    assert_eq!(CentreSpec::constant([1.0, 2.0, 3.0]).build().unwrap().eval(7.0).v, Vec3::zeros());
}

/// Per-agent acceleration bounds reach the filter's box (the smaller of agent and global).
#[test]
fn per_agent_acceleration_bounds_are_enforced() {
    struct MaxInput(Vec<f64>);
    impl Observer for MaxInput {
        fn frame(&mut self, f: &Frame<'_>) {
            for (m, u) in self.0.iter_mut().zip(f.u) {
                *m = m.max(u.amax());
            }
        }
    }
    let mut sc = paper();
    sc.simulation.duration_s = 25.0;
    sc.simulation.windows.clear();
    sc.agents[1].accel_max = Some(0.4);
    sc.agents[2].accel_max = Some(5.0);
    sc.safety.accel_max = Some(1.0);
    let sys = sc.build().unwrap();
    let mut obs = MaxInput(vec![0.0; 5]);
    sys.run(&mut obs);
    assert!(obs.0[1] <= 0.4 + 1e-6, "{:?}", obs.0);
    assert!(obs.0.iter().all(|&m| m <= 1.0 + 1e-6), "{:?}", obs.0);
    assert!(obs.0[1] > 0.3, "agent 2 does use its authority: {:?}", obs.0);
    // The braking barrier assumes the global bound for everyone: smaller agent bounds are refused.
    sc.safety.cbf = CbfKind::Braking;
    assert!(errors(&sc).iter().any(|e| e.starts_with("agents[1].accel_max: the braking-distance CBF")));
}

#[test]
fn key_paths_parse_and_print() {
    for s in ["phases[1].centre.x.poly[2]", "name", "topologies[0].edges[3][1]", "switching.cycle[0]"] {
        assert_eq!(KeyPath::parse(s).to_string(), s);
    }
    assert_eq!(KeyPath::root().to_string(), "(top level)");
    assert_eq!(validate::did_you_mean("raduis", ["radius", "phase_deg"]), Some("radius"));
    assert_eq!(validate::did_you_mean("zzzz", ["radius", "phase_deg"]), None);
}

#[test]
fn brake_shares_with_an_acceleration_box_warn() {
    let mut sc = paper();
    sc.safety.mode = FilterMode::Decentralized;
    sc.safety.share_rule = ShareRule::Brake;
    assert!(warnings(&sc).iter().all(|w| !w.starts_with("safety.share_rule")), "{:?}", warnings(&sc));
    sc.agents[2].accel_max = Some(3.0);
    let w = warnings(&sc);
    assert!(w.iter().any(|w| w.starts_with("safety.share_rule: brake-split shares count on")), "{w:?}");
    assert!(errors(&sc).is_empty());
    sc.safety.speed_max_mps = Some(-1.0);
    assert!(errors(&sc).iter().any(|e| e.starts_with("safety.speed_max_mps")), "{:?}", errors(&sc));
}

fn dt_warnings(sc: &Scenario) -> Vec<String> {
    warnings(sc).into_iter().filter(|w| w.starts_with("simulation.dt_s: the discrete closed loop")).collect()
}

/// ρ of the stacked 2N×2N sampled error matrix of one topology: an independent check of what
/// the warning claims.
fn stacked_radius(sc: &Scenario, k: usize) -> f64 {
    use crate::stability::sampled::sampled_error_matrix;
    let t = sc.topology(k, &sc.initial_positions()).unwrap();
    let phi = sampled_error_matrix(&t.laplacian(), &sc.gains, sc.simulation.dt_s);
    crate::stability::theorem1::matrix_eigenvalues(&phi).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// Regression (issue 11, repro nan_lie_k1_1e4_paper): with k1 = 1e4 the paper's state turned
/// NaN at 36 s while validation said nothing. At dt = 0.01 s the discrete closed loop is
/// unstable on every topology; the λ = 0 mode alone needs dt < 2k2/k1 = 4e-4 s.
#[test]
fn stiff_gains_warn_that_dt_is_too_large() {
    let mut sc = paper();
    sc.gains.k1 = 1e4;
    assert!(errors(&sc).is_empty());
    let w = dt_warnings(&sc);
    assert_eq!(w.len(), 1, "{:?}", warnings(&sc));
    let w = &w[0];
    for needle in ["unstable at this dt", "`G1`", "`G2`", "`G3`", "spectral radius", "at eigenvalue λ =", "4.000e-4 s"]
    {
        assert!(w.contains(needle), "missing `{needle}` in {w}");
    }
    // What it claims holds on the stacked matrices.
    for k in 0..3 {
        assert!(stacked_radius(&sc, k) > 1.0);
    }
    // k1 = 1e6 too, with a smaller limit (2k2/k1 = 4e-6 s).
    sc.gains.k1 = 1e6;
    assert!(dt_warnings(&sc)[0].contains("4.000e-6 s"), "{:?}", dt_warnings(&sc));
    // Below the limit the same gains are stable and nothing is said.
    sc.gains.k1 = 1e4;
    sc.simulation.dt_s = 2e-4;
    assert!(dt_warnings(&sc).is_empty(), "{:?}", dt_warnings(&sc));
    assert!((0..3).all(|k| stacked_radius(&sc, k) < 1.0));
}

#[test]
fn the_paper_gets_no_dt_warning() {
    let sc = paper();
    assert!(dt_warnings(&sc).is_empty());
    assert!((0..3).all(|k| stacked_radius(&sc, k) < 1.0));
}

/// Past the dense size and without structure only λ = 0 is checked: it still catches stiff
/// own gains (and says the limit is an upper bound) and says nothing about the paper's.
#[test]
fn dt_check_on_a_large_unstructured_graph_uses_lambda_zero_only() {
    let mut sc = crate::builtin::sphere_swap(100);
    sc.topologies = vec![TopologySpec::KNearest { name: "kn".into(), k: 3, weight: 1.0, mutual: false }];
    assert!(dt_warnings(&sc).is_empty(), "{:?}", dt_warnings(&sc));
    sc.gains.k1 = 1e4;
    let w = dt_warnings(&sc);
    assert_eq!(w.len(), 1);
    assert!(w[0].contains("spectral radius at least") && w[0].contains("only λ = 0 was checked"), "{}", w[0]);
    // A ring of the same size has an exact spectrum, so nothing is "at least" there.
    sc.topologies = vec![TopologySpec::Ring { name: "ring".into(), weight: 1.0, bidirectional: false }];
    let w = dt_warnings(&sc);
    assert!(w.len() == 1 && !w[0].contains("at least"), "{w:?}");
}

/// scenarios/NAME.toml of the repository, read from disk (not the compiled-in text).
fn shipped(name: &str) -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios").join(format!("{name}.toml"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn builtin_paper_is_the_shipped_file_and_the_scenario_written_in_rust() {
    let builtin = Scenario::builtin("paper").unwrap();
    assert_eq!(builtin, Scenario::from_toml_str(&shipped("paper")).unwrap());
    // The file adds only its description to model §8's scenario.
    assert!(!builtin.description.is_empty());
    assert_eq!(Scenario { description: String::new(), ..builtin }, paper());
}

/// Every file in scenarios/ is a built-in with the same text, and every built-in loads, builds
/// and has the name it is listed under.
#[test]
fn every_builtin_loads_and_builds() {
    let mut files = Vec::new();
    for e in std::fs::read_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            files.push(p.file_stem().unwrap().to_str().unwrap().to_string());
        }
    }
    files.sort();
    let mut listed: Vec<String> = crate::builtin::FILES.iter().map(|(n, _)| n.to_string()).collect();
    listed.sort();
    assert_eq!(files, listed);
    for (name, text) in crate::builtin::FILES {
        assert_eq!(*text, shipped(name), "{name}");
    }
    let names = Scenario::builtin_names();
    let expected: Vec<&str> =
        crate::builtin::FILES.iter().map(|f| f.0).chain(crate::builtin::GENERATED.iter().map(|g| g.0)).collect();
    assert_eq!(names, expected.as_slice());
    for name in names {
        let sc = Scenario::builtin(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(sc.name, *name);
        sc.build().unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    // The generated one at its default size.
    assert_eq!(Scenario::builtin("sphere-swap").unwrap().agent_count(), 1000);
}

#[test]
fn an_unknown_builtin_lists_the_names_and_suggests_the_closest() {
    let err = Scenario::builtin("paper_plus").unwrap_err();
    assert_eq!(err, LoadError::UnknownBuiltin { name: "paper_plus".into(), suggestion: Some("paper-plus".into()) });
    let msg = err.to_string();
    assert!(msg.starts_with("`paper_plus` is not a built-in scenario (built-ins: paper, paper-plus, "), "{msg}");
    assert!(msg.contains("sphere-swap)") && msg.ends_with("; did you mean `paper-plus`?"), "{msg}");
    let err = Scenario::builtin("quadcopter").unwrap_err();
    assert!(matches!(&err, LoadError::UnknownBuiltin { suggestion: None, .. }), "{err}");
    assert!(!err.to_string().contains("did you mean"), "{err}");
    // Names are exact: a file name is not a built-in name.
    assert!(Scenario::builtin("paper.toml").is_err());
}

/// toml's position of an error as its own message prints it: "line L, column C".
fn toml_position(text: &str) -> Option<(usize, usize)> {
    let shown = toml::from_str::<Scenario>(text).unwrap_err().to_string();
    let rest = &shown[shown.find("line ")? + 5..];
    let (line, rest) = rest.split_once(", column ")?;
    let column: String = rest.chars().take_while(char::is_ascii_digit).collect();
    Some((line.parse().ok()?, column.parse().ok()?))
}

#[test]
fn from_toml_str_places_errors_where_toml_does() {
    let paper = shipped("paper");
    let cases = [
        // An unknown key in a table, on line 3 of its own.
        (paper.replacen("k4 = 1.0", "k4 = 1.0\nk5 = 0.0", 1), "unknown field `k5`"),
        // A wrong type.
        (paper.replacen("gamma = 2.0", "gamma = \"two\"", 1), "invalid type: string"),
        // A syntax error after a multi-byte character: the column counts characters.
        (format!("description = \"γ → ∞\" oops\n{paper}"), "expected newline"),
        // A missing key.
        (paper.replacen("duration_s = 50.0", "", 1), "missing field `duration_s`"),
    ];
    for (text, what) in cases {
        let err = Scenario::from_toml_str(&text).unwrap_err();
        let LoadError::Toml { message, line_col } = &err else { panic!("{err:?}") };
        assert!(message.contains(what), "{what}: {message}");
        let (line, column) = line_col.unwrap_or_else(|| panic!("{what}: no position"));
        assert_eq!(Some((line, column)), toml_position(&text), "{what}");
        assert!(err.to_string().starts_with(&format!("line {line}, column {column}: ")), "{err}");
    }
    // The unknown key is placed on its own line.
    let text = paper.replacen("k4 = 1.0", "k4 = 1.0\nk5 = 0.0", 1);
    let line = text.lines().position(|l| l == "k5 = 0.0").unwrap() + 1;
    let err = Scenario::from_toml_str(&text).unwrap_err();
    assert!(matches!(err, LoadError::Toml { line_col: Some((l, 1)), .. } if l == line), "{err}");
}

#[test]
fn from_toml_str_never_panics_on_junk() {
    for text in ["", "\u{0}", "[[[", "name = \"x\"\n[gains]\nk1 = 1e999999", "agents = [{ p = [1, 2] }]"] {
        assert!(Scenario::from_toml_str(text).is_err(), "{text:?}");
    }
}

#[test]
fn with_helpers_set_what_they_say() {
    let sc = Scenario::builtin("paper").unwrap().with_duration(1.0).with_seed(7);
    assert_eq!(sc.simulation.duration_s, 1.0);
    assert_eq!(sc.simulation.seed, 7);
    assert_eq!(sc.build().unwrap().steps(), 100);
}

/// `[safety.robust]` in a scenario file: parsed, validated, and bad values rejected with their
/// key — through the validation path, and an unknown key through serde.
#[test]
fn robust_margin_round_trips_through_a_scenario_file() {
    let paper = shipped("paper");
    let anchor = "deadlock = { enabled = false }\n";
    assert!(paper.contains(anchor));
    let with = |table: &str| paper.replacen(anchor, &format!("{anchor}\n[safety.robust]\n{table}\n"), 1);
    let sc =
        Scenario::from_toml_str(&with("position_error_m = 0.05\nvelocity_error_mps = 0.1\ndisturbance_mps2 = 0.5"))
            .unwrap();
    let m = sc.safety.robust.expect("parsed");
    assert_eq!((m.position_error_m, m.velocity_error_mps, m.disturbance_mps2), (0.05, 0.1, 0.5));
    assert!(errors(&sc).is_empty(), "{:?}", errors(&sc));
    assert!(sc.build().is_ok());
    // Each key must be finite and ≥ 0, keyed.
    for (key, bad) in [("position_error_m", "-0.1"), ("velocity_error_mps", "nan"), ("disturbance_mps2", "inf")] {
        let sc = Scenario::from_toml_str(&with(&format!("{key} = {bad}"))).unwrap();
        let e = errors(&sc);
        assert!(e.iter().any(|e| e.starts_with(&format!("safety.robust.{key}: "))), "{key}: {e:?}");
        assert!(sc.build().is_err(), "{key}");
    }
    // Another barrier kind.
    let mut sc = Scenario::from_toml_str(&with("position_error_m = 0.05")).unwrap();
    sc.safety.cbf = CbfKind::Braking;
    sc.safety.accel_max = Some(5.0);
    let e = errors(&sc);
    assert!(
        e.iter().any(|e| e.starts_with("safety.robust: the robust margin applies to the second-order barrier")),
        "{e:?}"
    );
    // An unknown key is refused by the parser.
    let err = Scenario::from_toml_str(&with("position_eror_m = 0.1")).unwrap_err();
    assert!(err.to_string().contains("unknown field `position_eror_m`"), "{err}");
}
