//! End-to-end tests of the `skein` binary, each in its own temporary folder.

use serde_json::Value;

mod common;
use common::*;

fn f(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The numbers of each row of trajectory.csv (header excluded), and the header's columns.
fn read_csv(text: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    let rows = lines.map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect()).collect();
    (header, rows)
}

/// Must show (issue 2): the paper's run keeps D_s, never relaxes a QP, tracks within 0.15 m.
/// The summary's figures are the ones the scenario file and the trajectory give, computed
/// again here from trajectory.csv (every step of the paper is recorded).
#[test]
fn paper_run_is_safe_and_tracks() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "paper", "--out", "o"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("min distance"), "{stdout}");
    let s = summary(&tmp.path().join("o"));
    assert_eq!(s["scenario"], "paper");
    assert_eq!(s["agents"], 5);
    assert_eq!(s["cbf"], true);
    // The violation tolerance of the summary and the README: 1e-6 m below D_s.
    assert!(f(&s, "min_distance_m") >= 2.0 - 1e-6, "{s}");
    assert_eq!(s["violations"], 0);
    assert_eq!(s["qp"]["infeasible_steps"], 0);
    assert_eq!(s["qp"]["failed_steps"], 0);
    let windows = s["tracking_windows"].as_array().unwrap();
    assert_eq!(windows.len(), 2);
    for w in windows {
        assert!(f(w, "max_error_m") <= 0.15, "{w}");
    }
    assert_eq!(s["topology_switches"], 16);
    assert_eq!(s["formation_switches"], 1);
    // What the scenario file says.
    let file: toml::Table = std::fs::read_to_string(scenarios_dir().join("paper.toml")).unwrap().parse().unwrap();
    let (sim, safety) = (&file["simulation"], &file["safety"]);
    assert_eq!(f(&s, "dt_s"), sim["dt_s"].as_float().unwrap());
    assert_eq!(f(&s, "duration_s"), sim["duration_s"].as_float().unwrap());
    assert_eq!(f(&s, "safety_distance_m"), safety["safety_distance_m"].as_float().unwrap());
    assert_eq!(s["steps"].as_f64().unwrap(), (f(&s, "duration_s") / f(&s, "dt_s")).round());

    // The closest pair, its time, the final error and the active steps, from trajectory.csv.
    let csv = std::fs::read_to_string(tmp.path().join("o/trajectory.csv")).unwrap();
    let (header, rows) = read_csv(&csv);
    assert_eq!(header.len(), 2 + 5 * 15);
    assert_eq!(header[2], "p1_x");
    assert_eq!(rows.len(), 5001);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"));
    let vec3 = |row: &[f64], q: &str, i: usize| {
        let c = col(&format!("{q}{i}_x"));
        [row[c], row[c + 1], row[c + 2]]
    };
    let dist =
        |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let norm = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let dt = f(&s, "dt_s");
    // At the samples, and over each hold: p + v·τ + ½·u·τ² between two rows, by dense sampling
    // wherever the hold could reach below the best found so far (d(τ) ≥ d(0) − |Δv|·dt − ½|Δu|·dt²).
    let (mut sampled, mut best, mut best_pair, mut best_t) = (f64::INFINITY, f64::INFINITY, [0, 0], 0.0);
    let mut active = 0;
    for (k, row) in rows.iter().enumerate() {
        for i in 1..=5 {
            for j in i + 1..=5 {
                let dp = sub(vec3(row, "p", i), vec3(row, "p", j));
                sampled = sampled.min(norm(dp));
                let (dv, du) = (sub(vec3(row, "v", i), vec3(row, "v", j)), sub(vec3(row, "u", i), vec3(row, "u", j)));
                let (d, t) = if k + 1 == rows.len() {
                    (norm(dp), 0.0)
                } else if norm(dp) - norm(dv) * dt - 0.5 * norm(du) * dt * dt > best {
                    continue;
                } else {
                    dense(dp, dv, du, dt)
                };
                if d < best {
                    (best, best_pair, best_t) = (d, [i, j], row[0] + t);
                }
            }
        }
        // The filter changed some input at this step (the summary's 1e-9 m/s²).
        active += (1..=5).any(|i| dist(vec3(row, "u", i), vec3(row, "uhat", i)) > 1e-9) as u64;
    }
    assert!((f(&s, "min_distance_sampled_m") - sampled).abs() <= 1e-12, "{s} vs {sampled}");
    // The closest approach over continuous time, to the dense search's 1e-9 m.
    assert!((f(&s, "min_distance_m") - best).abs() <= 1e-9, "{} vs {best}", f(&s, "min_distance_m"));
    assert!(f(&s, "min_distance_m") <= sampled);
    let pair: Vec<u64> = s["min_distance_pair"].as_array().unwrap().iter().map(|i| i.as_u64().unwrap()).collect();
    assert_eq!(pair, best_pair.map(|i| i as u64));
    assert!((f(&s, "min_distance_time_s") - best_t).abs() <= 1e-6, "{} vs {best_t}", f(&s, "min_distance_time_s"));
    let last = rows.last().unwrap();
    let final_error = (1..=5).map(|i| dist(vec3(last, "p", i), vec3(last, "r", i))).fold(0.0, f64::max);
    assert!((f(&s, "final_tracking_error_m") - final_error).abs() <= 1e-12, "{s}");
    assert_eq!(s["qp"]["active_steps"].as_u64(), Some(active));
    // Centralized: one joint QP at most per step, and one at every step the filter acted.
    let solves = s["qp"]["solves"].as_u64().unwrap();
    assert!(solves >= active && solves <= rows.len() as u64, "{solves} solves, {active} active steps");

    // The clock's part lives in timing.json, so that summary.json reproduces; its figures are
    // consistent with one another (the solves happen inside the run loop, one at a time).
    let timing: Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("o/timing.json")).unwrap()).unwrap();
    let (wall, mean, max) = (f(&timing, "wall_time_s"), f(&timing, "mean_solve_us"), f(&timing, "max_solve_us"));
    assert!(mean > 0.0 && mean <= max, "{timing}");
    assert!(solves as f64 * mean * 1e-6 <= wall, "{solves} solves of {mean} µs in {wall} s: {timing}");
    assert!(s.get("wall_time_s").is_none() && s["qp"].get("mean_solve_us").is_none());
    // The printed summary quotes timing.json.
    assert!(stdout.contains(&format!("mean {mean:.1} µs, max {max:.1} µs")), "{stdout}");
    for fig in
        ["fig2_topology", "fig3_distances", "fig4_trajectories", "fig5_tracking_error", "fig6_actual_vs_reference"]
    {
        let svg = std::fs::read_to_string(tmp.path().join(format!("o/{fig}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("polyline"), "{fig}");
    }
}

/// Must show (issue 2): without the filter the formation switch brings UAVs into conflict.
/// `paper` is the paper's method alone (no deadlock rule: no stall events, and the summary
/// says the rule is off); `paper-plus` adds skein's rule, which resolves the stall in the
/// crossing: stall events, the same safety, and the pentagon formed by [40, 50) s.
#[test]
fn paper_is_the_papers_method_and_paper_plus_adds_the_deadlock_rule() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "paper", "--out", "a", "--no-figures", "--no-trajectory"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("deadlocks       rule off"));
    let plain = summary(&tmp.path().join("a"));
    let out = skein(tmp.path(), &["run", "paper-plus", "--out", "b", "--no-figures", "--no-trajectory", "--quiet"]);
    assert!(out.status.success());
    let plus = summary(&tmp.path().join("b"));
    assert_eq!(plain["deadlock_events"], 0);
    assert!(plus["deadlock_events"].as_u64().unwrap() > 0, "{plus}");
    for s in [&plain, &plus] {
        assert_eq!(s["violations"], 0);
        assert_eq!(s["qp"]["infeasible_steps"], 0);
        assert!(f(s, "min_distance_m") >= 2.0 - 1e-6);
    }
    let late = |s: &Value| f(&s["tracking_windows"][1], "max_error_m");
    assert!(late(&plus) < late(&plain), "the rule forms the pentagon sooner: {} vs {}", late(&plus), late(&plain));
}

#[test]
fn paper_without_filter_collides() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "paper", "--no-cbf", "--out", "o", "--quiet"]);
    assert!(out.status.success());
    assert!(out.stdout.is_empty(), "--quiet prints nothing");
    let s = summary(&tmp.path().join("o"));
    assert_eq!(s["cbf"], false);
    assert!(f(&s, "min_distance_m") < 2.0);
    assert!(s["violations"].as_u64().unwrap() > 0);
}

/// Must show (issue 2): the symmetric head-on swap ends with everyone at its goal, safely.
#[test]
fn head_on_swap_resolves_deadlock() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "head-on", "--out", "o", "--quiet"]);
    assert!(out.status.success());
    let s = summary(&tmp.path().join("o"));
    assert_eq!(s["violations"], 0);
    assert!(f(&s, "min_distance_m") >= 2.0 - 1e-6);
    assert!(f(&s, "final_tracking_error_m") < 0.05, "{s}");
    assert!(s["deadlock_events"].as_u64().unwrap() > 0, "the swap does stall and get resolved");
}

/// Regression guard for the rule itself: with deadlock handling off the same swap stalls.
#[test]
fn head_on_without_deadlock_rule_stalls() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(scenarios_dir().join("head-on.toml")).unwrap();
    assert!(text.contains("deadlock = { enabled = true }"), "head-on switches the rule on");
    let text = text.replace("deadlock = { enabled = true }", "deadlock = { enabled = false }");
    std::fs::write(tmp.path().join("h.toml"), text).unwrap();
    let out = skein(tmp.path(), &["run", "h.toml", "--out", "o", "--quiet"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&tmp.path().join("o"));
    assert_eq!(s["violations"], 0);
    assert!(f(&s, "final_tracking_error_m") > 1.0, "{s}");
}

#[test]
fn compare_prints_both_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["compare", "paper", "--out", "c", "--duration", "30"]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("with CBF") && stdout.contains("without CBF"), "{stdout}");
    let with = summary(&tmp.path().join("c/cbf"));
    let without = summary(&tmp.path().join("c/no-cbf"));
    assert!(f(&with, "min_distance_m") >= 2.0 - 1e-6, "{with}");
    assert!(f(&without, "min_distance_m") < 2.0);
    assert_eq!(f(&with, "duration_s"), 30.0);
}

/// The shipped file and the built-in are the same scenario.
#[test]
fn shipped_paper_file_equals_builtin() {
    let tmp = tempfile::tempdir().unwrap();
    let file = scenarios_dir().join("paper.toml");
    let a = skein(tmp.path(), &["run", file.to_str().unwrap(), "--out", "a", "--quiet", "--duration", "25"]);
    let b = skein(tmp.path(), &["run", "paper", "--out", "b", "--quiet", "--duration", "25"]);
    assert!(a.status.success() && b.status.success());
    // Byte for byte: nothing in summary.json depends on the clock.
    let read = |d: &str| std::fs::read(tmp.path().join(d).join("summary.json")).unwrap();
    assert!(read("a") == read("b"), "summaries differ");
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "no-such-scenario"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-scenario") && err.contains("built-in"), "{err}");

    std::fs::write(tmp.path().join("bad.toml"), "name = 3\n").unwrap();
    let out = skein(tmp.path(), &["run", "bad.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:1:8: name:"), "{err}");

    let out = skein(tmp.path(), &["run", "paper", "--duration", "-1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("duration"));

    let out = skein(tmp.path(), &["frobnicate"]);
    assert_eq!(out.status.code(), Some(2));
}

/// The dedicated solver (the default) flies the paper run like the oracle, Clarabel, selected
/// per scenario.
#[test]
fn dual_active_set_solver_matches_clarabel_on_the_paper_run() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(scenarios_dir().join("paper.toml")).unwrap();
    let text = text.replace("[safety]\n", "[safety]\nsolver = \"clarabel\"\n");
    std::fs::write(tmp.path().join("p.toml"), text).unwrap();
    let a = skein(tmp.path(), &["run", "paper", "--out", "das", "--quiet", "--no-trajectory"]);
    let b = skein(tmp.path(), &["run", "p.toml", "--out", "cl", "--quiet", "--no-trajectory"]);
    assert!(a.status.success() && b.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let (sa, sb) = (summary(&tmp.path().join("das")), summary(&tmp.path().join("cl")));
    assert_eq!(sa["qp"]["solver"], "dual-active-set");
    assert_eq!(sb["qp"]["solver"], "clarabel");
    assert_eq!(sa["violations"], 0);
    assert_eq!(sa["qp"]["infeasible_steps"], 0);
    assert!((f(&sa, "min_distance_m") - f(&sb, "min_distance_m")).abs() < 1e-4, "{sa} vs {sb}");
    for (wa, wb) in sa["tracking_windows"].as_array().unwrap().iter().zip(sb["tracking_windows"].as_array().unwrap()) {
        assert!(f(wa, "max_error_m") <= 0.15 && f(wb, "max_error_m") <= 0.15);
    }
}

/// `--no-figures --no-trajectory` writes summary.json alone, with the same numbers as a full run.
#[test]
fn summary_only_run_writes_the_same_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let full = skein(tmp.path(), &["run", "head-on", "--out", "full", "--quiet"]);
    let lean = skein(tmp.path(), &["run", "head-on", "--out", "lean", "--quiet", "--no-figures", "--no-trajectory"]);
    assert!(full.status.success() && lean.status.success(), "{}", String::from_utf8_lossy(&lean.stderr));
    let files = |d: &str| {
        let mut v: Vec<String> = std::fs::read_dir(tmp.path().join(d))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(files("lean"), ["scenario.toml", "summary.json", "timing.json"]);
    assert!(files("full").iter().any(|f| f.ends_with(".svg")) && files("full").contains(&"trajectory.csv".to_string()));
    assert_eq!(summary(&tmp.path().join("full")), summary(&tmp.path().join("lean")));
}

/// Regression (issue 11): a one-agent run printed "inf m between UAVs 1 and 1". With no pair
/// there is no distance to report, in `run` and in `compare`.
#[test]
fn one_agent_has_no_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    let scenario = r#"name = "solo"
[gains]
k1 = 1.0
k2 = 2.0
k3 = 0.5
k4 = 1.0
[[agents]]
p = [0.0, 0.0, 2.0]
[[topologies]]
kind = "complete"
name = "alone"
[[phases]]
start_s = 0.0
centre = { kind = "line", start = [0.0, 0.0, 2.0], velocity = [1.0, 0.0, 0.0] }
shape = { kind = "offsets", offsets = [[0.0, 0.0, 0.0]] }
[simulation]
duration_s = 1.0
"#;
    std::fs::write(tmp.path().join("solo.toml"), scenario).unwrap();
    let out = skein(tmp.path(), &["run", "solo.toml", "--out", "o"]);
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("skein run solo — 1 agent, "), "{stdout}");
    assert!(stdout.contains("\n  min distance    — (one agent: no pairs)\n"), "{stdout}");
    assert!(!stdout.contains("inf m") && !stdout.contains("UAVs 1 and 1"), "{stdout}");
    assert_eq!(summary(&tmp.path().join("o"))["agents"], 1);
    let out = skein(tmp.path(), &["compare", "solo.toml", "--out", "c"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let row =
        |k: &str| stdout.lines().find(|l| l.trim_start().starts_with(k)).unwrap_or_else(|| panic!("{k}: {stdout}"));
    assert_eq!(row("min distance").split_whitespace().filter(|w| *w == "—").count(), 2, "{stdout}");
    assert_eq!(row("closest pair").matches("none: one agent").count(), 2, "{stdout}");
    assert!(!stdout.contains(" inf ") && !stdout.contains("1–1"), "{stdout}");
}

/// Above 50 agents the per-agent figures are not drawn and figs. 3 and 5 show aggregates over
/// agents: the summary and stderr say which figures were drawn, which were not, why, and which
/// are aggregates (stderr also under --quiet).
#[test]
fn skipped_figures_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["run", "sphere-swap", "--agents", "60", "--duration", "2", "--no-trajectory", "--out"];
    let out = skein(tmp.path(), &[&args[..], &["o"]].concat());
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    let drawn = "fig2_topology.svg, fig3_distances.svg, fig5_tracking_error.svg";
    let skipped = "fig4_trajectories.svg, fig6_actual_vs_reference.svg";
    let why = "per-agent figures are drawn for at most 50 agents; this run has 60; aggregates over agents \
               instead: fig3_distances.svg (the closest pair, and each agent's distance to its nearest \
               neighbour: min, p5, median, p95, max), fig5_tracking_error.svg (tracking error: median, p95, max)";
    assert!(stdout.contains(&format!("  figures         drawn: {drawn}\n")), "{stdout}");
    assert!(stdout.contains(&format!("not drawn: {skipped}\n")), "{stdout}");
    assert!(stdout.contains(&format!("({why})")), "{stdout}");
    let note = format!("note: figures: drew {drawn}; not drawn: {skipped} — {why}\n");
    assert!(stderr.contains(&note), "{stderr}");
    let mut files: Vec<String> = std::fs::read_dir(tmp.path().join("o"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(
        files,
        [
            "fig2_topology.svg",
            "fig3_distances.svg",
            "fig5_tracking_error.svg",
            "scenario.toml",
            "summary.json",
            "timing.json"
        ]
    );

    let out = skein(tmp.path(), &[&args[..], &["q", "--quiet"]].concat());
    assert!(out.status.success());
    assert!(out.stdout.is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains(&note));
    // Nothing to say when every figure is drawn, or none is asked for.
    let out = skein(tmp.path(), &["run", "sphere-swap", "--agents", "12", "--duration", "1", "--out", "s"]);
    assert!(!String::from_utf8_lossy(&out.stdout).contains("figures"));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("figures"));
    let out = skein(tmp.path(), &[&args[..], &["n", "--no-figures"]].concat());
    assert!(!String::from_utf8_lossy(&out.stdout).contains("figures"));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("figures"));
}

/// Regression (issue 11): `init --template full` claimed defaults but set `solver =
/// "clarabel"`. The file it writes flies with the default solver.
#[test]
fn full_template_uses_the_default_solver() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["init", "f.toml", "--template", "full"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(tmp.path().join("f.toml")).unwrap();
    assert!(text.contains("\nsolver = \"dual-active-set\""), "{text}");
    let out = skein(tmp.path(), &["run", "f.toml", "--out", "o", "--quiet", "--no-figures", "--duration", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&tmp.path().join("o"))["qp"]["solver"], "dual-active-set");
}
