//! `skein bench` and the generated `sphere-swap` built-in, end to end (small and quick).

use serde_json::Value;

mod common;
use common::*;

fn num(c: &Value, key: &str) -> f64 {
    c[key].as_f64().unwrap_or_else(|| panic!("{key} is not a number in {c}"))
}

/// Equal up to the JSON round trip of each operand (serde_json reads decimals to within an ulp
/// or so).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * b.abs()
}

/// The JSON is a list of cases, each with a name, its median seconds and what it measured. No
/// speed is asserted (a debug build on a shared machine says nothing about it): the figures are
/// checked against what they are computed from — the paper's QPs are the ones its run solves,
/// the dedicated solver's answers meet the KKT conditions and agree with Clarabel's, the speed-up
/// is the ratio of the two medians printed, the per-agent cost the median over the agents.
#[test]
fn bench_json_lists_named_cases_with_medians() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["bench", "--json", "--quick", "--cases", "filter-step/10,qp"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cases: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let cases = cases.as_array().expect("a list");
    let names: Vec<&str> = cases.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["qp/paper/clarabel", "qp/paper/dual-active-set", "filter-step/10"]);
    for c in cases {
        let m = num(c, "median_s");
        assert!(m.is_finite() && m > 0.0, "{c}");
    }
    // The instances are the QPs `skein run paper` solves: as many as its summary counts.
    let run = skein(tmp.path(), &["run", "paper", "--quiet", "--no-trajectory", "--no-figures", "--out", "paper"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let paper = summary(&tmp.path().join("paper"));
    let solves = paper["qp"]["solves"].as_u64().unwrap();
    assert!(solves > 0, "the paper's filter acts: {paper}");
    let (clarabel, qp) = (&cases[0], &cases[1]);
    for (c, rounds) in [(clarabel, 1), (qp, 3)] {
        assert_eq!(c["instances"].as_u64(), Some(solves), "{c}");
        assert_eq!(c["solves"].as_u64(), Some(rounds * solves), "--quick: {rounds} timed rounds: {c}");
        assert!(num(c, "p90_s") >= num(c, "median_s"), "{c}");
    }
    assert!(close(num(qp, "speedup_vs_clarabel"), num(clarabel, "median_s") / num(qp, "median_s")), "{qp}");
    // The README's claim for the solver: the KKT conditions to 1e-8. Clarabel, an interior
    // point stopped at a duality gap of 1e-10, is the cross-check: its answers on these QPs lie
    // within 1e-6 m/s² of the dedicated solver's (1.6e-7 seen), the agreement the Python suite
    // asks of cvxopt.
    assert!(num(qp, "max_kkt_residual") < 1e-8, "{qp}");
    assert!(num(qp, "max_abs_diff_vs_clarabel") < 1e-6, "{qp}");
    let step = &cases[2];
    assert_eq!(step["agents"], 10);
    assert_eq!(step["steps"], 5, "--quick times 5 steps");
    assert!(close(num(step, "per_agent_s"), num(step, "median_s") / 10.0), "{step}");
    assert!(step["agents_modified"].as_u64().unwrap() <= 10, "{step}");
    assert_eq!(step["infeasible_steps"], 0, "{step}");
}

/// `sweep/paper-robust` reports runs per second and the projection to 1000 runs, both from the
/// wall time it measured, and counts what `skein sweep` counts for the same runs.
#[test]
fn bench_sweep_reports_runs_per_second() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["bench", "--json", "--quick", "--cases", "sweep/paper-robust"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cases: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let c = &cases[0];
    assert_eq!(c["name"], "sweep/paper-robust");
    assert_eq!(c["runs"], 4);
    let wall = num(c, "wall_s");
    assert!(wall.is_finite() && wall > 0.0, "{c}");
    assert!(close(num(c, "runs_per_s"), 4.0 / wall), "{c}");
    assert!(close(num(c, "projected_1000_runs_s"), 1000.0 * wall / 4.0), "{c}");
    assert!(close(num(c, "median_s"), wall / 4.0), "{c}");
    // The same four runs (`--quick`: 5 s each) by `skein sweep`: the same counts.
    let args = ["sweep", "paper-robust", "--runs", "4", "--seed", "1", "--vary", "simulation.duration_s=choice(5)"];
    let out = skein(tmp.path(), &[&args[..], &["--out", "s", "--quiet"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&tmp.path().join("s"));
    assert_eq!(c["completed"], s["counts"]["completed"], "{c}\n{s}");
    assert_eq!(c["with_violation"], s["counts"]["with_violation"], "{c}\n{s}");
    assert_eq!(s["counts"]["runs"], 4);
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
