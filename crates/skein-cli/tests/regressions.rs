//! Regression tests named after what broke: the reproducers of issues 11 and 23 (copied into
//! tests/regressions/, each with its own `description` of what it showed), run through the
//! binary as a user would. Every one must either fly with no violation or report each
//! violation with its cause, never fly away, and never end in a summary that lies.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/regressions").join(format!("{name}.toml"))
}

/// Runs `name` (its text changed by `edit`) in a temp folder; returns the output and summary.
fn run(name: &str, edit: impl Fn(String) -> String) -> (Output, Value) {
    run_keeping(name, edit, None)
}

/// [`run`], writing `trajectory.csv` into `keep` (a folder) when given.
fn run_keeping(name: &str, edit: impl Fn(String) -> String, keep: Option<&Path>) -> (Output, Value) {
    let tmp = tempfile::tempdir().unwrap();
    let text = edit(std::fs::read_to_string(file(name)).unwrap());
    std::fs::write(tmp.path().join("s.toml"), text).unwrap();
    let mut args = vec!["run", "s.toml", "--quiet", "--no-figures", "--out"];
    let out_dir = keep.map_or("o".to_string(), |k| k.to_str().unwrap().to_string());
    args.push(&out_dir);
    if keep.is_none() {
        args.push("--no-trajectory");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_skein")).args(&args).current_dir(tmp.path()).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    let text = std::fs::read_to_string(tmp.path().join(&out_dir).join("summary.json"))
        .unwrap_or_else(|e| panic!("{name}: {e}: {stderr}"));
    (out, serde_json::from_str(&text).unwrap())
}

fn as_is(s: String) -> String {
    s
}

/// The same scenario with skein's deadlock rule switched on.
fn rule_on(s: String) -> String {
    assert!(s.contains("[safety]\n") && !s.contains("deadlock ="));
    s.replace("[safety]\n", "[safety]\ndeadlock = { enabled = true }\n")
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// What every reproducer must show, whatever else it shows: no episode without a cause, no
/// fly-away, and a divergence only where it says so.
fn honest(name: &str, s: &Value) {
    let mut episodes: Vec<&Value> = s["violation_episodes"].as_array().unwrap().iter().collect();
    for e in s["environment"].as_array().unwrap() {
        episodes.extend(e["episodes"].as_array().unwrap());
    }
    for e in episodes {
        assert_ne!(e["cause"], "unexplained", "{name}: {e}");
    }
    // A worst agent the summary names as held back at the end (by another agent, a speed
    // limit, the box, …) is explained: a lag, not a fly-away.
    let held = !s["end"]["agents"][0]["held_by"].is_null();
    if s["status"] == "completed" && !held {
        assert!(f(&s["final_tracking_error_m"]) < 100.0, "{name}: flies away: {s}");
    }
}

/// `episodes` is not empty and every one of them has `cause` (an empty list proves nothing).
fn all_caused_by(episodes: &Value, cause: &str) -> bool {
    let e = episodes.as_array().unwrap_or_else(|| panic!("not a list of episodes: {episodes}"));
    !e.is_empty() && e.iter().all(|e| e["cause"] == cause)
}

/// The run has violation episodes, and every one has `cause`.
fn episodes_caused_by(s: &Value, cause: &str) -> bool {
    all_caused_by(&s["violation_episodes"], cause)
}

/// Every violation of the run is in an episode with `cause`: none and no episode, or some and
/// episodes that all have it (so that neither a violation without an episode nor an episode
/// without a violation passes).
fn every_violation_caused_by(s: &Value, cause: &str) -> bool {
    match s["violations"].as_u64().unwrap() {
        0 => s["violation_episode_count"] == 0 && s["violation_episodes"].as_array().unwrap().is_empty(),
        _ => s["violation_episode_count"].as_u64().unwrap() > 0 && episodes_caused_by(s, cause),
    }
}

#[test]
fn every_reproducer_is_honest() {
    for entry in std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/regressions")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        let (_, s) = run(&name, as_is);
        honest(&name, &s);
    }
}

/// The deadlock rule drove three scenarios millions of metres away (final errors 1e6, 117
/// and 7e11 m); now it converges where the filter without it does. (The rule's own bounds —
/// a push fixed per event, capped, timed — are unit-tested in safety/deadlock.rs, and the
/// random-scenario property test compares runs with and without it.)
#[test]
fn flyaway_deadlock_rule_is_bounded() {
    let (_, off) = run("ctrl_flyaway_n3_deadlock_off", as_is);
    assert!(f(&off["final_tracking_error_m"]) < 1e-3, "{off}");
    for (name, converged) in [("flyaway_deadlock_n3", 0.05), ("flyaway_deadlock_n8", 0.01)] {
        let (out, s) = run(name, rule_on);
        assert!(out.status.success());
        // The agents never come within 1.5·D_s of each other: the filter brakes them from
        // afar, which is no deadlock, so the rule (its proximity test) stays out of it.
        assert_eq!(s["deadlock_events"], 0, "{name}");
        assert_eq!(s["violations"], 0, "{name}");
        assert!(f(&s["final_tracking_error_m"]) < converged, "{name}: {s}");
    }
    // Sixteen agents under γ = 0.63: the barrier holds the knot apart with or without the
    // rule (so neither converges in 41 s), and the summary says so; the rule no longer makes
    // it worse.
    let (_, with) = run("flyaway_deadlock_n16", rule_on);
    let (_, without) = run("flyaway_deadlock_n16", as_is);
    honest("flyaway_deadlock_n16", &with);
    // No worse means no worse: no slack. (Today the rule does not fire here at all, and the two
    // runs end at the same 11.0 m.)
    assert!(f(&with["final_tracking_error_m"]) <= f(&without["final_tracking_error_m"]), "{with}\n{without}");
    assert!(with["end"]["held"].as_u64().unwrap() > 0, "{}", with["end"]);
    assert!(with["end"]["reason"].as_str().unwrap().contains("the safety filter holds"), "{}", with["end"]);
    // With a faster barrier the same swarm converges, with the rule on.
    let (_, fast) = run("flyaway_deadlock_n16", |t| rule_on(t).replace("gamma = 0.63", "gamma = 2.0"));
    assert!(f(&fast["final_tracking_error_m"]) < 0.01, "{fast}");
}

/// k1 = 1e4 and 1e6 made the state NaN while the run exited 0 with "≥ D_s" and a final error
/// of 0. Now the run stops at the first non-finite value, exits 1 naming the step, time and
/// agent, says diverged, and validation warns that dt is too large for the gains.
#[test]
fn nan_lie_runs_say_diverged() {
    for name in ["nan_lie_k1_1e4_paper", "nan_lie_k1_1e6_paper"] {
        let (out, s) = run(name, as_is);
        assert_eq!(out.status.code(), Some(1), "{name}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("simulation.dt_s"), "{name}: the dt warning: {stderr}");
        assert!(stderr.contains("diverged at step") && stderr.contains("agent"), "{name}: {stderr}");
        assert_eq!(s["status"], "diverged");
        let d = &s["divergence"];
        let (step, t) = (d["step"].as_u64().unwrap(), f(&d["time_s"]));
        assert!((t - step as f64 * 0.01).abs() < 1e-9 && t < 50.0, "{d}");
        assert!(s["end"].is_null());
        assert!(every_violation_caused_by(&s, "diverging"), "{s}");
    }
}

/// An agent went 2.86 m into a 3 m obstacle while the summary said 0 violations.
#[test]
fn obstacle_penetration_is_reported() {
    let (out, s) = run("obstacle_penetration_unreported", as_is);
    assert!(String::from_utf8_lossy(&out.stderr).contains("does not know the acceleration box"));
    let e = &s["environment"][0];
    assert_eq!(e["constraint"]["kind"], "obstacle");
    assert!(f(&e["max_depth_m"]) > 2.0, "{e}");
    assert!(f(&e["min_clearance_m"]) < -2.0, "{e}");
    assert!(e["breach_steps"].as_u64().unwrap() > 10, "{e}");
    assert!(f(&e["time_s"]) > 0.0 && e["agent"].as_u64().unwrap() >= 1);
    assert!(all_caused_by(&e["episodes"], "infeasible-qp"), "{e}");
    assert!(s["qp"]["infeasible_steps"].as_u64().unwrap() > 0);
    // The braking barrier, sized to the box, keeps it clear.
    let (_, b) = run("ctrl_obstacle_braking", as_is);
    assert_eq!(b["environment"][0]["breach_steps"], 0);
    assert!(f(&b["environment"][0]["min_clearance_m"]) >= 0.0);
}

/// Fixed shares other than ½ gave both agents of a pair `share` of its bound (adding to 2ρ):
/// violations with every QP feasible.
#[test]
fn uneven_shares_add_up_to_the_pair() {
    for name in ["viol_share07_paper", "viol_share0319_n7_dec"] {
        let (_, s) = run(name, as_is);
        assert_eq!(s["violations"], 0, "{name}: {s}");
        assert!(f(&s["min_distance_m"]) >= 2.0 - 1e-6, "{name}");
    }
    // Fixed shares in a head-on swap can be infeasible: then every violation says so.
    let (_, s) = run("viol_share03_headon", as_is);
    assert!(every_violation_caused_by(&s, "infeasible-qp"), "{s}");
}

/// A pair first sensed closing faster than its barrier can absorb collided with every QP
/// feasible; the sensing-speed cap now holds agents to what the range can protect.
#[test]
fn sensing_range_keeps_pairs_apart() {
    for (name, ds) in [("viol_sense_2agents", 2.0), ("viol_sense_n28", 0.5)] {
        let (_, s) = run(name, as_is);
        assert_eq!(s["violations"], 0, "{name}: {s}");
        assert!(f(&s["min_distance_m"]) >= ds - 1e-6, "{name}");
        // With the cap off, the old collision comes back, and is put down to sensing.
        let (out, off) = run(name, |t| t.replace("[safety]\n", "[safety]\nsensing_speed_limit = false\n"));
        assert!(String::from_utf8_lossy(&out.stderr).contains("sensing_speed_limit"), "{name}: the warning");
        assert!(off["violations"].as_u64().unwrap() > 0, "{name}: {off}");
        assert!(episodes_caused_by(&off, "sensed-too-late"), "{name}: {off}");
    }
}

/// The second-order barrier with an acceleration box: honest but avoidable violations, each
/// with the infeasible steps that caused it; validation points to the braking barrier.
#[test]
fn second_order_with_a_box_warns_and_explains() {
    let (out, s) = run("viol_amax_secondorder_2agents", as_is);
    assert!(String::from_utf8_lossy(&out.stderr).contains("cbf = \"braking\""));
    assert!(s["violations"].as_u64().unwrap() > 0);
    assert!(episodes_caused_by(&s, "infeasible-qp"), "{s}");
}

/// Issue 23: six random scenarios in the configurations the README calls guaranteed collided,
/// slipped between samples or broke a speed limit — a standing start 2000 m from the reference
/// beating the sensing-speed cap in one step, a speed limit of 1 m/s reached at 5 m/s, pairs
/// sliding below D_s between samples at γ·dt up to 1.4, pairs first sensed inside a hold at
/// dt = 0.05. Each now flies with no violation, no breach and no infeasible step, its closest
/// approach at least D_s, and no recorded speed above the limit the filter enforces.
#[test]
fn guaranteed_configurations_hold_on_the_issue_23_reproducers() {
    let names = [
        "guar_standing_start_sensing",
        "guar_speed_limit_first_step",
        "guar_large_dt_brake_slip",
        "guar_sensing_dt005_n10",
        "guar_sensing_dt005_gamma28_n33",
        "guar_gamma24_speedlimit_n26",
    ];
    for name in names {
        let keep = tempfile::tempdir().unwrap();
        let (out, s) = run_keeping(name, as_is, Some(keep.path()));
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        honest(name, &s);
        assert_eq!(s["violations"], 0, "{name}: {s}");
        assert_eq!(s["qp"]["infeasible_steps"], 0, "{name}");
        assert_eq!(s["qp"]["failed_steps"], 0, "{name}");
        for e in s["environment"].as_array().unwrap() {
            assert_eq!(e["breach_steps"], 0, "{name}: {e}");
        }
        let ds = f(&s["safety_distance_m"]);
        assert!(f(&s["min_distance_m"]) >= ds - 1e-6, "{name}: {}", s["min_distance_m"]);
        if name == "guar_standing_start_sensing" {
            // Agent 1's reference lies straight behind agent 2 and the deadlock rule is off: it
            // ends 2 km short, pinned at D_s, and the end record says why.
            let reason = s["end"]["reason"].as_str().unwrap();
            assert!(f(&s["final_tracking_error_m"]) > 1000.0, "{name}: {}", s["end"]);
            assert!(reason.contains("held by other agents with the deadlock rule off"), "{name}: {reason}");
        }
        // The speed limit the filter enforces, from the scenario that ran, at every recorded
        // step of trajectory.csv.
        let sc: toml::Value =
            toml::from_str(&std::fs::read_to_string(keep.path().join("scenario.toml")).unwrap()).unwrap();
        let safety = &sc["safety"];
        let limit = safety.get("speed_max_mps").and_then(|v| v.as_float());
        let csv = std::fs::read_to_string(keep.path().join("trajectory.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let n = s["agents"].as_u64().unwrap() as usize;
        let col = |k: &str| header.iter().position(|h| *h == k).unwrap_or_else(|| panic!("{name}: no column {k}"));
        let cols: Vec<[usize; 3]> =
            (1..=n).map(|i| [col(&format!("v{i}_x")), col(&format!("v{i}_y")), col(&format!("v{i}_z"))]).collect();
        let mut fastest: f64 = 0.0;
        for line in lines {
            let row: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            for c in &cols {
                fastest = fastest.max((row[c[0]].powi(2) + row[c[1]].powi(2) + row[c[2]].powi(2)).sqrt());
            }
        }
        if let Some(limit) = limit {
            assert!(fastest <= limit * (1.0 + 1e-9), "{name}: {fastest} m/s above the limit {limit} m/s");
        }
        if name == "guar_standing_start_sensing" {
            // R = 5 m, D_s = 2 m, γ = 2 /s at dt = 0.01 s: the cap is about 2.1 m/s (model §7.5),
            // and the agent 2000 m away flies at it instead of 20 m/s after its first step —
            // into the agent sitting between it and its reference, which holds it (the summary
            // says so: a head-on deadlock, with the deadlock rule off).
            assert!(fastest < 2.2 && fastest > 1.9, "{name}: fastest {fastest} m/s");
            assert_eq!(s["end"]["agents"][0]["held_by"]["kind"], "agent", "{name}");
        }
    }
}
