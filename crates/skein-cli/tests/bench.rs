//! `skein bench` and the generated `sphere-swap` built-in, end to end (small and quick).

use serde_json::Value;

mod common;
use common::*;

/// The JSON is a list of cases, each with a name and its median seconds.
#[test]
fn bench_json_lists_named_cases_with_medians() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["bench", "--json", "--quick", "--cases", "filter-step/10,qp/paper/dual"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cases: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let cases = cases.as_array().expect("a list");
    let names: Vec<&str> = cases.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["qp/paper/dual-active-set", "filter-step/10"]);
    for c in cases {
        let m = c["median_s"].as_f64().unwrap();
        assert!(m > 0.0 && m < 1.0, "{c}");
    }
    let qp = &cases[0];
    assert!(qp["speedup_vs_clarabel"].as_f64().unwrap() > 1.0, "{qp}");
    assert!(qp["max_kkt_residual"].as_f64().unwrap() < 1e-8, "{qp}");
    assert_eq!(cases[1]["agents"], 10);
}

/// `sweep/paper-robust` reports runs per second and the projection to 1000 runs.
#[test]
fn bench_sweep_reports_runs_per_second() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["bench", "--json", "--quick", "--cases", "sweep/paper-robust"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cases: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let c = &cases[0];
    assert_eq!(c["name"], "sweep/paper-robust");
    assert_eq!(c["runs"], 4);
    assert_eq!(c["completed"], 4);
    assert!(c["runs_per_s"].as_f64().unwrap() > 0.0, "{c}");
    assert!(c["projected_1000_runs_s"].as_f64().unwrap() > 0.0, "{c}");
}

/// An unknown case is a command-line error (exit status 2, issue 11), before anything runs;
/// the message lists the prefixes and cases, and suggests the nearest.
#[test]
fn bench_refuses_unknown_cases() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["bench", "--cases", "no-such-case"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(out.stdout.is_empty());
    assert!(err.contains("`no-such-case` matches no case"), "{err}");
    assert!(err.contains("prefixes: qp, filter-step, sphere-swap, run, sweep, peer;"), "{err}");
    assert!(err.contains("cases: qp/paper/clarabel, qp/paper/dual-active-set, filter-step/10,"), "{err}");
    assert!(!err.contains("bench: "), "nothing ran: {err}");
    // One bad entry among good ones, an empty entry, and a near miss.
    let out = skein(tmp.path(), &["bench", "--quick", "--cases", "filter-step/10,nosuch"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("`nosuch` matches no case"));
    let out = skein(tmp.path(), &["bench", "--quick", "--cases", "filter-step/10,"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("an empty case name selects nothing"));
    let out = skein(tmp.path(), &["bench", "--cases", "filterstep/10"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("(did you mean `filter-step/10`?)"));
}

/// `--agents` sizes the generated built-in; the run is safe and lands on the antipodes.
#[test]
fn sphere_swap_runs_with_agents() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "sphere-swap", "--agents", "12", "--no-trajectory", "--quiet", "--out", "o"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s: Value = serde_json::from_str(&std::fs::read_to_string(tmp.path().join("o/summary.json")).unwrap()).unwrap();
    assert_eq!(s["scenario"], "sphere-swap");
    assert_eq!(s["agents"], 12);
    assert_eq!(s["violations"], 0);
    assert_eq!(s["qp"]["infeasible_steps"], 0);
    assert_eq!(s["qp"]["solver"], "dual-active-set");
    assert!(s["final_tracking_error_m"].as_f64().unwrap() < 0.05, "{s}");
    // Only generated built-ins take --agents.
    let out = skein(tmp.path(), &["run", "paper", "--agents", "3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--agents applies only to sphere-swap"));
}
