//! The figures that must tell the truth of a run at any size: the clearance to obstacles, floor
//! and ceiling (fig. 7, issue 11), and the closest pair above 50 agents (fig. 3).

use serde_json::Value;
use std::path::Path;

mod common;
use common::*;

/// Runs `args` with `--out o --quiet --no-trajectory` in `dir`, asserting success; returns
/// summary.json.
fn run(dir: &Path, args: &[&str]) -> Value {
    let out = skein(dir, &[args, &["--out", "o", "--quiet", "--no-trajectory"]].concat());
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(dir.join("o/summary.json")).unwrap()).unwrap()
}

fn figure(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join("o").join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The text of every `<text>` element of an SVG document.
fn texts(svg: &str) -> Vec<&str> {
    svg.split("<text").skip(1).map(|s| s[s.find('>').unwrap() + 1..s.find("</text>").unwrap()].trim()).collect()
}

/// The value of attribute `name` in the element `line`.
fn attr(line: &str, name: &str) -> f64 {
    let key = format!(" {name}=\"");
    let rest = &line[line.find(&key).unwrap_or_else(|| panic!("{name} in {line}")) + key.len()..];
    rest[..rest.find('"').unwrap()].parse().unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The obstacle reproducer of issue 11: two agents at 3 m/s straight at a 3 m sphere, the
/// second-order CBF with an acceleration box of 1 m/s².
const OBSTACLE_PENETRATION: &str = r#"
name = "obstacle-penetration"
description = "two agents at 3 m/s straight at a 3 m sphere obstacle, second-order CBF with an acceleration box: one goes 2.86 m inside while the summary says 0 violations; after the fix the breach is reported (depth, agent, time, samples), and validation warns about second-order + accel_max"
[gains]
k1 = 1.0
k2 = 2.0
k3 = 0.5
k4 = 1.0
[[agents]]
p = [0.0, 0.0, 5.0]
v = [3.0, 0.0, 0.0]
[[agents]]
p = [0.0, 5.0, 5.0]
v = [3.0, 0.0, 0.0]
[[topologies]]
kind = "ring"
name = "ring"
[[phases]]
start_s = 0.0
centre = { kind = "line", start = [0.0, 0.0, 5.0], velocity = [3.0, 0.0, 0.0] }
shape = { kind = "offsets", offsets = [[0, 0, 0], [0, 5, 0]] }
[safety]
gamma = 5.0
safety_distance_m = 2.0
accel_max = 1.0
obstacles = [{ centre = [30.0, 0.0, 5.0], radius = 3.0 }]
[simulation]
dt_s = 0.01
duration_s = 30.0
windows = [[25.0, 30.0]]
"#;

/// Regression (issue 11): an agent went 2.86 m inside an obstacle with nothing to show it. Fig. 7
/// now shows the breach as the summary reports it — depth, agent, time — at the very point the
/// recorded curve reaches (its minimum is the summary's, to 1e-9: otherwise the note would say
/// "between recorded samples"), next to the steps where the QP was infeasible.
#[test]
fn obstacle_penetration_shows_in_the_clearance_figure() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("obstacle.toml"), OBSTACLE_PENETRATION).unwrap();
    let s = run(tmp.path(), &["run", "obstacle.toml"]);
    let e = &s["environment"][0];
    let (depth, agent, time) = (f(&e["max_depth_m"]), e["agent"].as_u64().unwrap(), f(&e["time_s"]));
    assert!(depth > 1.0 && f(&e["min_clearance_m"]) == -depth, "{e}");
    assert!(s["qp"]["infeasible_steps"].as_u64().unwrap() > 0);
    let svg = figure(tmp.path(), "fig7_clearance.svg");
    let texts = texts(&svg);
    let note = format!("breach: {depth:.4} m inside (UAV {agent} at t = {time:.2} s)");
    for want in [
        note.as_str(),
        &format!("obstacle 1 (safety.obstacles[0]): {depth:.4} m inside"),
        "keep-out boundary (clearance 0)",
        "inside the keep-out set",
        "infeasible QP (relaxed)",
        "t (s)",
        "clearance (m), negative inside",
        "Clearance to the obstacle: smallest over the 2 agents",
    ] {
        assert!(texts.contains(&want), "{want}: {texts:?}");
    }
    // The dot at the summary's deepest point sits on the lowest vertex of the obstacle's curve.
    let lines: Vec<&str> = svg.lines().collect();
    let dot = lines.iter().find(|l| l.starts_with("<circle")).expect("the breach's dot");
    let curve = lines
        .iter()
        .filter(|l| l.starts_with("<polyline") && l.contains("stroke=\"#1F77B4\""))
        .max_by_key(|l| l.len())
        .expect("the obstacle's curve");
    let points = &curve[curve.find("points=\"").unwrap() + 8..];
    let lowest = points[..points.find('"').unwrap()]
        .split_whitespace()
        .map(|v| v.split(',').nth(1).unwrap().parse::<f64>().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(attr(dot, "cy"), lowest, "{dot}");
    // Fig. 3 (two agents: every pair) carries the same infeasible steps.
    assert!(texts_of(tmp.path(), "fig3_distances.svg").contains(&"infeasible QP (relaxed)".to_string()));
}

fn texts_of(dir: &Path, name: &str) -> Vec<String> {
    texts(&figure(dir, name)).into_iter().map(String::from).collect()
}

/// Without an obstacle, a floor or a ceiling there is no clearance to draw: no fig. 7, and no
/// note about it either.
#[test]
fn no_clearance_figure_without_obstacles_floor_or_ceiling() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["run", "head-on", "--duration", "2", "--out", "o", "--no-trajectory"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!String::from_utf8_lossy(&out.stdout).contains("figures"));
    let mut files: Vec<String> = std::fs::read_dir(tmp.path().join("o"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    let want =
        ["fig2_topology", "fig3_distances", "fig4_trajectories", "fig5_tracking_error", "fig6_actual_vs_reference"];
    let want: Vec<String> = want
        .iter()
        .map(|n| format!("{n}.svg"))
        .chain(["scenario.toml", "summary.json", "timing.json"].map(String::from))
        .collect();
    assert_eq!(files, want);
}

/// Above 50 agents fig. 3 is the closest pair of all agents over time, with D_s and the run's
/// closest approach as the summary reports it.
#[test]
fn sixty_agents_draw_the_closest_pair() {
    let tmp = tempfile::tempdir().unwrap();
    let s = run(tmp.path(), &["run", "sphere-swap", "--agents", "60", "--duration", "3"]);
    let texts = texts_of(tmp.path(), "fig3_distances.svg");
    let pair = s["min_distance_pair"].as_array().unwrap();
    let closest = format!(
        "closest {:.4} m: UAVs {} and {} at t = {:.2} s",
        f(&s["min_distance_m"]),
        pair[0],
        pair[1],
        f(&s["min_distance_time_s"])
    );
    for want in [
        "Closest pair of 60 agents: min over i &lt; j of ‖p_i − p_j‖",
        "D_s = 2 m",
        "closest pair",
        "distance (m)",
        "t (s)",
        &closest,
    ] {
        assert!(texts.iter().any(|t| t == want), "{want}: {texts:?}");
    }
}
