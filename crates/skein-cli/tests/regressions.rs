//! Regression tests named after what broke: the reproducers of issue 11 (copied into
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
    let tmp = tempfile::tempdir().unwrap();
    let text = edit(std::fs::read_to_string(file(name)).unwrap());
    std::fs::write(tmp.path().join("s.toml"), text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(["run", "s.toml", "--quiet", "--no-trajectory", "--no-figures", "--out", "o"])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    let text =
        std::fs::read_to_string(tmp.path().join("o/summary.json")).unwrap_or_else(|e| panic!("{name}: {e}: {stderr}"));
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
    if s["status"] == "completed" {
        assert!(f(&s["final_tracking_error_m"]) < 100.0, "{name}: flies away: {s}");
    }
}

fn episodes_caused_by(s: &Value, cause: &str) -> bool {
    s["violation_episodes"].as_array().unwrap().iter().all(|e| e["cause"] == cause)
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
    assert!(f(&with["final_tracking_error_m"]) <= f(&without["final_tracking_error_m"]) + 1.0, "{with}");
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
        assert!(episodes_caused_by(&s, "diverging") || s["violations"] == 0, "{s}");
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
    assert!(e["episodes"].as_array().unwrap().iter().all(|x| x["cause"] == "infeasible-qp"), "{e}");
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
    assert!(episodes_caused_by(&s, "infeasible-qp"), "{s}");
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
