//! End-to-end tests of `skein analyze` and `skein design`.

use serde_json::Value;
use std::process::Output;

mod common;
use common::*;

fn json(out: &Output) -> Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

/// Must show (issue 3): Theorem 1 holds on G1–G3 and a common Lyapunov function exists.
#[test]
fn paper_analysis_json() {
    let tmp = tempfile::tempdir().unwrap();
    let r = json(&skein(tmp.path(), &["analyze", "paper", "--json"]));
    let tops = r["topologies"].as_array().unwrap();
    let names: Vec<&str> = tops.iter().map(|t| t["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["G1", "G2", "G3"]);
    for t in tops {
        assert_eq!(t["spanning_tree"], true);
        assert_eq!(t["theorem1"]["holds"], true, "{}", t["name"]);
        assert!(t["theorem1"]["min_margin"].as_f64().unwrap() > 0.0);
        assert!(t["theorem1"]["decay_rate"].as_f64().unwrap() > 0.0);
        let eig = t["eigenvalues"].as_array().unwrap();
        assert_eq!(eig.len(), 5);
        assert!(eig.iter().all(|z| z["re"].is_number() && z["im"].is_number()));
    }
    // G1 is a tree from UAV 1 (1-based roots); the rings are rooted everywhere.
    assert_eq!(tops[0]["roots"], serde_json::json!([1]));
    assert_eq!(tops[1]["roots"], serde_json::json!([1, 2, 3, 4, 5]));
    assert_eq!(r["feasibility"]["holds"], true);
    assert!(r["feasibility"]["max_velocity_mismatch"].as_f64().unwrap() < 1e-6);
    let cont = r["continuity"].as_array().unwrap();
    assert_eq!(cont.len(), 1);
    assert_eq!(cont[0]["time_s"], 20.0);
    assert!(cont[0]["position_jump_m"].as_f64().unwrap() < 1e-9);
    let l = &r["lyapunov"];
    assert_eq!(l["common_exists"], true);
    assert!(l["common_alpha"].as_f64().unwrap() > 0.0);
    assert_eq!(l["alpha"], l["common_alpha"]);
    assert_eq!(l["mu"], 1.0);
    assert_eq!(l["min_dwell_s"], 0.0);
    assert_eq!(l["schedule_dwell_s"], 3.0);
    assert_eq!(l["dwell_ok"], true);
    assert_eq!(l["check"]["ok"], true);
    let p = l["P"].as_array().unwrap();
    assert_eq!(p.len(), 3);
    assert_eq!(p[0].as_array().unwrap().len(), 10, "2N×2N per axis");
}

#[test]
fn paper_analysis_text_has_tables_and_a_verdict() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["analyze", "paper"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "Topology G1",
        "Topology G2",
        "Topology G3",
        "Theorem 1(b): holds",
        "common Lyapunov function exists",
        "Verdict: exponentially stable",
    ] {
        assert!(text.contains(needle), "missing `{needle}` in\n{text}");
    }
}

/// A set that needs multiple Lyapunov functions: the verdict follows the schedule's dwell.
#[test]
fn dwell_time_verdict_follows_the_schedule() {
    let tmp = tempfile::tempdir().unwrap();
    let scenario = |dwell: f64| {
        format!(
            r#"
name = "dwell"
[gains]
k1 = 0.7
k2 = 0.45
k3 = 2.6
k4 = 0.08
[[agents]]
p = [0.0, 0.0, 0.0]
[[agents]]
p = [5.0, 0.0, 0.0]
[[agents]]
p = [0.0, 5.0, 0.0]
[[topologies]]
kind = "edges"
name = "A"
edges = [[2, 1], [1, 2], [1, 3], [2, 3]]
weights = [1.2, 3.4, 3.6, 3.8]
[[topologies]]
kind = "edges"
name = "B"
edges = [[2, 1], [3, 1], [1, 2]]
weights = [3.6, 4.1, 1.6]
[switching]
kind = "periodic"
cycle = ["A", "B"]
dwell_s = {dwell}
[[phases]]
start_s = 0.0
centre = {{ x = {{ poly = [0.0] }} }}
shape = {{ kind = "polygon", radius = 3.0 }}
[simulation]
dt_s = 0.01
duration_s = 20.0
"#
        )
    };
    std::fs::write(tmp.path().join("fast.toml"), scenario(0.5)).unwrap();
    std::fs::write(tmp.path().join("slow.toml"), scenario(4.0)).unwrap();
    let fast = json(&skein(tmp.path(), &["analyze", "fast.toml", "--json"]));
    let slow = json(&skein(tmp.path(), &["analyze", "slow.toml", "--json"]));
    for r in [&fast, &slow] {
        assert_eq!(r["lyapunov"]["common_exists"], false);
        assert_eq!(r["lyapunov"]["check"]["ok"], true);
        let tau = r["lyapunov"]["min_dwell_s"].as_f64().unwrap();
        assert!(tau > 0.5 && tau < 4.0, "τ* = {tau}");
        assert!(r["lyapunov"]["mu"].as_f64().unwrap() > 1.0);
    }
    assert_eq!(fast["lyapunov"]["dwell_ok"], false);
    assert_eq!(slow["lyapunov"]["dwell_ok"], true);
    let text = String::from_utf8_lossy(&skein(tmp.path(), &["analyze", "fast.toml"]).stdout).to_string();
    assert!(text.contains("Verdict: not certified"), "{text}");
}

#[test]
fn design_proposes_gains_that_pass_the_analysis() {
    let tmp = tempfile::tempdir().unwrap();
    let d = json(&skein(
        tmp.path(),
        &["design", "paper", "--json", "--k1", "0.5,2", "--k2", "0.5,3", "--k3", "0,1", "--k4", "0,1.5"],
    ));
    assert_eq!(d["found"], true);
    let g = &d["gains"];
    for (k, (lo, hi)) in [("k1", (0.5, 2.0)), ("k2", (0.5, 3.0)), ("k3", (0.0, 1.0)), ("k4", (0.0, 1.5))] {
        let v = g[k].as_f64().unwrap();
        assert!((lo..=hi).contains(&v), "{k} = {v} outside [{lo}, {hi}]");
    }
    assert!(d["theorem1"].as_array().unwrap().iter().all(|t| t["holds"] == true));
    // The proposal beats the paper's own gains' certified rate within the same box.
    let paper = json(&skein(tmp.path(), &["analyze", "paper", "--json"]));
    let paper_alpha = paper["lyapunov"]["alpha"].as_f64().unwrap();
    let alpha = d["lyapunov"]["alpha"].as_f64().unwrap();
    assert!(alpha >= paper_alpha * (1.0 - 1e-6), "designed α {alpha} < paper α {paper_alpha}");

    let bad = skein(tmp.path(), &["design", "paper", "--k1", "3,1"]);
    assert_eq!(bad.status.code(), Some(2));
}

/// Regression (issue 11): `skein analyze sphere-swap` (1000 agents) ran for more than ten
/// minutes inside Theorem 3's SDP on 2000×2000 blocks. It must finish, decide Theorem 1 on the
/// ring from its exact spectrum, and say in the JSON that the SDP was skipped and why.
#[test]
fn sphere_swap_analysis_finishes_and_reports_the_skipped_sdp() {
    let tmp = tempfile::tempdir().unwrap();
    let r = json(&skein(tmp.path(), &["analyze", "sphere-swap", "--json"]));
    assert_eq!(r["agents"], 1000);
    let t = &r["topologies"][0];
    assert_eq!(t["spectrum"], "circulant");
    assert_eq!(t["eigenvalues"].as_array().unwrap().len(), 1000);
    assert_eq!(t["theorem1"]["holds"], true);
    assert!(r["lyapunov"].is_null());
    let skipped = r["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert_eq!(skipped[0]["part"], "theorem3");
    assert_eq!(skipped[0]["topologies"], serde_json::json!(["ring"]));
    let reason = skipped[0]["reason"].as_str().unwrap();
    assert!(reason.contains("2000×2000") && reason.contains("N ≤ 20"), "{reason}");
    // The sampled-data check at the scenario's dt is there too.
    assert_eq!(r["sampled"][0]["stable"], true);
    assert_eq!(r["sampled"][0]["complete"], true);
}

/// `--agents` sizes the generated built-in, as for `skein run`; the text names what was
/// skipped and still gives a verdict (a fixed topology needs only Theorem 1).
#[test]
fn analyze_agents_flag_and_skipped_text() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["analyze", "sphere-swap", "--agents", "40"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "sphere-swap — 40 agents",
        "spectrum: exact: circulant graph",
        "Theorem 1(b): holds",
        "Theorem 3 on ring: NOT COMPUTED",
        "Skipped (not computed, or only in part):",
        "80×80 blocks",
        "Verdict: exponentially stable",
    ] {
        assert!(text.contains(needle), "missing `{needle}` in\n{text}");
    }
    // A small swarm gets the SDP.
    let small = json(&skein(tmp.path(), &["analyze", "sphere-swap", "--agents", "4", "--json"]));
    assert_eq!(small["agents"], 4);
    assert_eq!(small["skipped"], serde_json::json!([]));
    assert_eq!(small["lyapunov"]["certified"], true);
    // `--agents` only applies to generated built-ins.
    let bad = skein(tmp.path(), &["analyze", "paper", "--agents", "10"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--agents applies only to"));
}

/// Regression (issue 11): `skein design paper --objective min-dwell` proposed k3 = k4 = 0.
/// Every candidate has τ* = 0 there; the report must say the objective is degenerate and what
/// was done instead, and keep the neighbour terms unless the bounds force them off.
#[test]
fn min_dwell_design_on_the_paper_reports_the_degeneracy_and_keeps_coupling() {
    let tmp = tempfile::tempdir().unwrap();
    let d = json(&skein(tmp.path(), &["design", "paper", "--objective", "min-dwell", "--json"]));
    assert_eq!(d["found"], true);
    let (k3, k4) = (d["gains"]["k3"].as_f64().unwrap(), d["gains"]["k4"].as_f64().unwrap());
    assert!(k3 > 0.0 || k4 > 0.0, "neighbour terms dropped: k3 = {k3}, k4 = {k4}");
    assert_eq!(d["coupling_required"], true);
    assert_eq!(d["lyapunov"]["min_dwell_s"], 0.0);
    let dg = &d["degenerate"];
    assert!(dg["reason"].as_str().unwrap().contains("τ* = 0"), "{dg}");
    assert!(dg["instead"].as_str().unwrap().contains("certified rate α"), "{dg}");
    // The proposal passes `skein analyze` (Theorem 1 everywhere, certified).
    assert!(d["theorem1"].as_array().unwrap().iter().all(|t| t["holds"] == true));
    let out = skein(tmp.path(), &["design", "paper", "--objective", "min-dwell", "--k3", "0,0", "--k4", "0,0"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("objective degenerate") && text.contains("the bounds force k3 = k4 = 0"), "{text}");
    assert!(text.contains("k3 = 0.0000, k4 = 0.0000"), "{text}");
}

/// Design scores every candidate with the SDP; past its size it refuses instead of hanging.
#[test]
fn design_refuses_swarms_past_the_sdp_limit() {
    let tmp = tempfile::tempdir().unwrap();
    let big = tmp.path().join("big.toml");
    let mut toml = String::from("name = \"big\"\n[gains]\nk1 = 1.0\nk2 = 2.0\nk3 = 0.5\nk4 = 1.0\n");
    for i in 0..21 {
        toml += &format!("[[agents]]\np = [{}.0, 0.0, 2.0]\n", 5 * i);
    }
    toml += "[[topologies]]\nkind = \"ring\"\nname = \"ring\"\n[[phases]]\nstart_s = 0.0\ncentre = { x = { poly = [0.0] } }\nshape = { kind = \"line\", spacing = 5.0 }\n[simulation]\ndt_s = 0.01\nduration_s = 10.0\n";
    std::fs::write(&big, toml).unwrap();
    let out = skein(tmp.path(), &["design", "big.toml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not designing") && err.contains("42×42") && err.contains("N ≤ 20"), "{err}");
}
