//! The shipped example scenarios (scenarios/*.toml), `skein validate` and `skein init`.
//! `paper` and `head-on` are run by tests/cli.rs; every other example is run here, each with
//! a check of what it is there to show.

use serde_json::Value;
use std::path::Path;
use std::process::Output;

mod common;
use common::*;

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn scenario(name: &str) -> String {
    scenarios_dir().join(format!("{name}.toml")).to_str().unwrap().to_string()
}

fn f(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn window(s: &Value, k: usize) -> f64 {
    f(&s["tracking_windows"][k], "max_error_m")
}

/// Runs `args` in a fresh folder, asserting success; returns (folder, summary of out/).
fn run(args: &[&str]) -> (tempfile::TempDir, Value, String) {
    let tmp = tempfile::tempdir().unwrap();
    let mut all = vec!["run"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", "o", "--quiet"]);
    let out = skein(tmp.path(), &all);
    let (_, err) = text(&out);
    assert!(out.status.success(), "{args:?}: {err}");
    let s = summary(&tmp.path().join("o"));
    (tmp, s, err)
}

/// Trajectory rows: (t, per agent position) from trajectory.csv.
fn positions(dir: &Path, agents: usize) -> Vec<(f64, Vec<[f64; 3]>)> {
    let csv = std::fs::read_to_string(dir.join("o/trajectory.csv")).unwrap();
    csv.lines()
        .skip(1)
        .map(|l| {
            let c: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (c[0], (0..agents).map(|i| [c[2 + 15 * i], c[3 + 15 * i], c[4 + 15 * i]]).collect())
        })
        .collect()
}

/// Every file in scenarios/ is a built-in of the same name with the same text, and validates.
#[test]
fn every_shipped_scenario_is_a_builtin_and_validates() {
    let mut names = Vec::new();
    for e in std::fs::read_dir(scenarios_dir()).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let name = p.file_stem().unwrap().to_str().unwrap().to_string();
            let builtin = skein::builtin::FILES.iter().find(|(n, _)| *n == name);
            let (_, t) = builtin.unwrap_or_else(|| panic!("scenarios/{name}.toml is not a built-in"));
            assert_eq!(*t, std::fs::read_to_string(&p).unwrap(), "{name}");
            names.push(name);
        }
    }
    names.sort();
    assert!(names.len() >= 6, "{names:?}");
    assert_eq!(names.len(), skein::builtin::FILES.len());
    let tmp = tempfile::tempdir().unwrap();
    let files: Vec<String> = names.iter().map(|n| scenario(n)).collect();
    let mut args = vec!["validate"];
    args.extend(files.iter().map(String::as_str));
    let out = skein(tmp.path(), &args);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(stdout.lines().filter(|l| l.contains(": ok — ")).count(), names.len(), "{stdout}");
    // Only the scenarios that are there to be flagged have warnings: a hard switch, a broken
    // tree, and survey's acceleration box under the second-order barrier (no guarantee).
    let warned: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warned.len(), 3, "{stderr}");
    assert!(warned.iter().any(|w| w.contains("survey.toml:") && w.contains("does not know the acceleration box")));
    assert!(warned.iter().any(|w| w.contains("hard-switch.toml:") && w.contains("hard formation switch")));
    assert!(warned.iter().any(|w| w.contains("broken-tree.toml:") && w.contains("no directed spanning tree")));
    // Built-in names work too.
    let out = skein(tmp.path(), &["validate", "paper", "head-on"]);
    assert!(out.status.success());
    assert!(text(&out).0.contains("<built-in paper>: ok — `paper`: 5 agents, 3 topologies (dwell time 3 s), 2 phases"));
}

/// 20 agents swap to their antipodes through the sphere's centre: no pair ever closer than
/// D_s, the jam at the centre is resolved, and everyone ends at its antipode.
#[test]
fn sphere_swap_reaches_every_antipode_safely() {
    let (tmp, s, _) = run(&[&scenario("sphere-swap-20")]);
    assert_eq!(s["agents"], 20);
    assert_eq!(s["violations"], 0, "{s}");
    assert!(f(&s, "min_distance_m") >= 2.0 - 1e-6, "{s}");
    assert_eq!(s["qp"]["infeasible_steps"], 0);
    assert!(s["deadlock_events"].as_u64().unwrap() > 0, "the centre does jam");
    assert!(window(&s, 0) < 0.05, "{s}");
    let rows = positions(tmp.path(), 20);
    let (first, last) = (&rows[0].1, &rows[rows.len() - 1].1);
    for i in 0..20 {
        let anti = [-first[i][0], -first[i][1], 20.0 - first[i][2]];
        let miss = (0..3).map(|k| (last[i][k] - anti[k]).powi(2)).sum::<f64>().sqrt();
        assert!(miss < 0.05, "agent {} ends {miss} m from its antipode", i + 1);
    }
}

/// The hard switch: validate flags the jump with its size and place; the jump is real (the
/// error right after it is metres); the run stays safe and settles; blending it removes the
/// warning.
#[test]
fn hard_switch_is_flagged_and_flown_safely() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["validate", &scenario("hard-switch")]);
    let (_, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(
            "hard-switch.toml:44:1: phases[1].transition: hard formation switch: the reference jumps by 8.371 m"
        ),
        "{err}"
    );
    let (_, s, run_err) = run(&[&scenario("hard-switch")]);
    assert!(run_err.contains("hard formation switch"), "run prints the warning too: {run_err}");
    assert_eq!(s["violations"], 0);
    assert!(f(&s, "min_distance_m") >= 2.0 - 1e-6);
    assert!(window(&s, 0) < 0.01 && window(&s, 1) < 0.05, "{s}");
    // Right after the jump the error is the jump itself.
    let jumpy = std::fs::read_to_string(scenario("hard-switch"))
        .unwrap()
        .replace("windows = [[10.0, 15.0], [30.0, 35.0]]", "windows = [[15.0, 15.05]]");
    std::fs::write(tmp.path().join("j.toml"), jumpy.clone()).unwrap();
    let out = skein(tmp.path(), &["run", "j.toml", "--out", "j", "--quiet", "--duration", "16"]);
    assert!(out.status.success());
    assert!(window(&summary(&tmp.path().join("j")), 0) > 5.0);
    // A smooth transition instead: no warning.
    let smooth = jumpy.replace(
        "shape = { kind = \"polygon\", radius = 3.0, phase_deg = 45.0 }",
        "shape = { kind = \"polygon\", radius = 3.0, phase_deg = 45.0 }\ntransition = { kind = \"smooth\", duration_s = 6.0 }",
    );
    std::fs::write(tmp.path().join("s.toml"), smooth).unwrap();
    let out = skein(tmp.path(), &["validate", "s.toml", "--strict"]);
    assert!(out.status.success(), "{}", text(&out).1);
}

/// A topology without a spanning tree: a warning with k1, k2 > 0 (and the formation still
/// tracks), an error with k1 = k2 = 0.
#[test]
fn broken_tree_warns_and_still_tracks() {
    let (_, s, err) = run(&[&scenario("broken-tree")]);
    assert!(
        err.contains("broken-tree.toml:38:1: topologies[2]: topology `split` has no directed spanning tree"),
        "{err}"
    );
    assert_eq!(s["topology_switches"], 15);
    assert!(window(&s, 0) < 0.01, "{s}");
    let tmp = tempfile::tempdir().unwrap();
    let consensus = std::fs::read_to_string(scenario("broken-tree"))
        .unwrap()
        .replace("k1 = 1.0", "k1 = 0.0")
        .replace("k2 = 2.0", "k2 = 0.0");
    std::fs::write(tmp.path().join("c.toml"), consensus).unwrap();
    let out = skein(tmp.path(), &["run", "c.toml", "--out", "o"]);
    assert_eq!(out.status.code(), Some(2));
    let (_, err) = text(&out);
    assert!(
        err.starts_with("error: c.toml:38:1: topologies[2]: topology `split` has no directed spanning tree"),
        "{err}"
    );
    assert!(err.contains("needed when k1 = k2 = 0"), "{err}");
}

/// Obstacles and a floor: every sample of every agent stays outside both obstacles and above
/// the floor, while without the filter the nominal paths go through both.
#[test]
fn obstacles_and_floor_are_respected() {
    let obstacles = [([15.0, 0.8, 2.2], 2.0), ([27.0, -1.5, 2.5], 1.5)];
    let clearance = |dir: &Path| {
        let (mut obs, mut floor) = (f64::INFINITY, f64::INFINITY);
        for (_, ps) in positions(dir, 4) {
            for p in ps {
                floor = floor.min(p[2] - 1.0);
                for (c, r) in obstacles {
                    let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
                    obs = obs.min(d - r);
                }
            }
        }
        (obs, floor)
    };
    let (tmp, s, _) = run(&[&scenario("obstacles")]);
    assert_eq!(s["violations"], 0);
    assert_eq!(s["qp"]["infeasible_steps"], 0);
    assert!(window(&s, 0) < 0.01, "the formation re-forms after the obstacles: {s}");
    let (obs, floor) = clearance(tmp.path());
    assert!(obs >= -1e-6 && floor >= -1e-6, "clearance {obs} m, above floor {floor} m");
    let (tmp, _, _) = run(&[&scenario("obstacles"), "--no-cbf"]);
    let (obs, floor) = clearance(tmp.path());
    assert!(obs < -0.5 && floor < -0.1, "without the filter: clearance {obs} m, above floor {floor} m");
}

/// Generated topologies, waypoint and helix centres, per-agent limits: safe, feasible, the
/// tighter bounds hold, and the formation tracks in both phases. Validation says the box has
/// no guarantee under the second-order barrier; on this scenario the filter stays feasible.
#[test]
fn survey_uses_generators_and_per_agent_limits() {
    let (tmp, s, err) = run(&[&scenario("survey")]);
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(warnings[0].contains("safety.accel_max: the second-order CBF does not know the acceleration box"), "{err}");
    assert_eq!(s["violations"], 0);
    assert!(f(&s, "min_distance_m") >= 2.0 - 1e-6);
    assert_eq!(s["qp"]["infeasible_steps"], 0);
    assert!(s["topology_switches"].as_u64().unwrap() > 15, "random switching switches");
    assert!(window(&s, 0) < 0.01 && window(&s, 1) < 0.2, "{s}");
    let csv = std::fs::read_to_string(tmp.path().join("o/trajectory.csv")).unwrap();
    let (mut tight, mut loose) = (0.0f64, 0.0f64);
    for l in csv.lines().skip(1) {
        let c: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        for i in 0..8 {
            let u = (0..3).map(|k| c[2 + 15 * i + 6 + k].abs()).fold(0.0, f64::max);
            if i == 4 || i == 7 {
                tight = tight.max(u);
            } else {
                loose = loose.max(u);
            }
        }
    }
    assert!(tight <= 2.0 + 1e-6 && loose <= 4.0 + 1e-6, "max |u|: {tight} (agents 5, 8), {loose} (others)");
}

/// A swarm too large for memory is refused at once, from arithmetic, with the numbers.
/// paper-robust: the perturbations report what they did and stay within their settings, the
/// violations the unmargined filter lets through are attributed to the perturbed world, what
/// the controllers measured is recorded beside the truth within the noise's bound, and the
/// robust position margin at that bound keeps D_s in the same run.
#[test]
fn paper_robust_reports_its_perturbations_and_the_margin_keeps_ds() {
    let (tmp, s, _) = run(&[&scenario("paper-robust")]);
    let p = &s["perturbations"];
    let bound = 0.15 * 3f64.sqrt();
    assert!(f(p, "max_position_error_m") > 0.1 && f(p, "max_position_error_m") <= bound, "{p}");
    assert!(f(p, "max_velocity_error_mps") <= bound);
    assert!(f(p, "max_wind_mps2") > 0.2);
    let m = &p["messages"];
    let lost = f(m, "lost") / f(m, "sent");
    assert!((0.07..0.13).contains(&lost), "10 % bursty loss, got {lost}");
    assert!(f(m, "max_age_used_s") > 0.0);
    let violations = s["violations"].as_u64().unwrap();
    assert!(violations > 0, "the unmargined filter lets pairs in under noise (seed 0)");
    for e in s["violation_episodes"].as_array().unwrap() {
        assert_eq!(e["cause"], "perturbed", "{e}");
    }
    // trajectory.csv: each agent's 15 standard columns, then p̂, v̂, the actuator's output and
    // the wind.
    let csv = std::fs::read_to_string(tmp.path().join("o/trajectory.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(header.len(), 2 + 5 * (15 + 12));
    assert_eq!(&header[17..20], &["pmeas_x1", "pmeas_y1", "pmeas_z1"]);
    assert_eq!(&header[26..29], &["wind_x1", "wind_y1", "wind_z1"]);
    for line in csv.lines().skip(1).step_by(97) {
        let c: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        for i in 0..5 {
            let at = 2 + 27 * i;
            for ax in 0..3 {
                assert!((c[at + 15 + ax] - c[at + ax]).abs() <= 0.15, "agent {} axis {ax}: {line}", i + 1);
            }
        }
    }
    // The same run with the robust position margin at the noise's bound keeps D_s.
    let text =
        std::fs::read_to_string(scenario("paper-robust")).unwrap() + "\n[safety.robust]\nposition_error_m = 0.26\n";
    std::fs::write(tmp.path().join("margin.toml"), text).unwrap();
    let (_, r, _) = run(&[tmp.path().join("margin.toml").to_str().unwrap()]);
    assert_eq!(r["violations"], 0, "{}", r["min_distance_m"]);
    assert_eq!(r["qp"]["infeasible_steps"], 0);
    assert!(f(&r, "min_distance_m") > f(&s, "min_distance_m"));
}

#[test]
fn oversized_swarm_is_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let mut t = String::from("name = \"huge\"\n[gains]\nk1 = 1.0\nk2 = 2.0\nk3 = 0.5\nk4 = 1.0\n");
    for i in 0..5000 {
        t += &format!("[[agents]]\np = [{}.0, 0.0, 2.0]\n", 3 * i);
    }
    t += "[[topologies]]\nkind = \"complete\"\nname = \"all\"\n[[phases]]\nstart_s = 0.0\n";
    t += "centre = { kind = \"constant\", point = [0.0, 0.0, 2.0] }\nshape = { kind = \"line\", spacing = 3.0, direction = [1.0, 0.0, 0.0] }\n";
    t += "[simulation]\nduration_s = 10.0\n";
    std::fs::write(tmp.path().join("huge.toml"), t).unwrap();
    let out = skein(tmp.path(), &["validate", "huge.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let (_, err) = text(&out);
    assert!(err.contains("huge.toml: this scenario would not fit in memory; nothing was allocated"), "{err}");
    assert!(err.contains("5000 agents") && err.contains("GiB"), "{err}");
}

#[test]
fn special_inputs_are_refused_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("bin.toml"), [b'n', b'a', 0xff, 0xfe, b'\n']).unwrap();
    let out = skein(tmp.path(), &["validate", "bin.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("bin.toml:1:3: not UTF-8 text"), "{}", text(&out).1);
    let out = skein(tmp.path(), &["validate", "."]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("is a folder"));
    #[cfg(unix)]
    {
        // A device without end: read at most 16 MiB, then refuse.
        let out = skein(tmp.path(), &["validate", "/dev/zero"]);
        assert_eq!(out.status.code(), Some(2));
        assert!(text(&out).1.contains("too large for a scenario file"), "{}", text(&out).1);
    }
    let out = skein(tmp.path(), &["validate", "papr"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("did you mean `paper`?"), "{}", text(&out).1);
    let out = skein(tmp.path(), &["validate"]);
    assert_eq!(out.status.code(), Some(2), "a missing argument is a command-line error");
    // A failure while running (the output folder cannot be created) is exit status 1.
    std::fs::write(tmp.path().join("file"), "").unwrap();
    let out = skein(tmp.path(), &["run", "hard-switch", "--out", "file/o", "--duration", "1"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out).1);
}

/// Every template validates with no warnings and runs; init refuses to overwrite, names the
/// scenario after the file, and suggests a template for a typo.
#[test]
fn init_writes_valid_templates() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["init", "--list"]);
    let (list, _) = text(&out);
    let names: Vec<String> = list.lines().map(|l| l.split_whitespace().next().unwrap().to_string()).collect();
    assert!(names.len() >= 5 && names.contains(&"basic".to_string()) && names.contains(&"full".to_string()));
    for name in &names {
        let file = format!("t-{name}.toml");
        let out = skein(tmp.path(), &["init", &file, "--template", name]);
        assert!(out.status.success(), "{name}: {}", text(&out).1);
        let out = skein(tmp.path(), &["validate", "--strict", &file]);
        assert!(out.status.success(), "{name}: {}", text(&out).1);
        assert!(text(&out).0.contains(&format!("`t-{name}`")), "the name follows the file: {}", text(&out).0);
    }
    let out = skein(tmp.path(), &["run", "t-basic.toml", "--out", "b", "--quiet"]);
    assert!(out.status.success());
    let s = summary(&tmp.path().join("b"));
    assert_eq!(s["violations"], 0);
    assert!(window(&s, 1) < 0.1, "{s}");
    let out = skein(tmp.path(), &["run", "t-full.toml", "--out", "f", "--quiet", "--duration", "2"]);
    assert!(out.status.success());
    // Default path, no overwrite, --force, stdout.
    assert!(skein(tmp.path(), &["init"]).status.success());
    assert!(tmp.path().join("scenario.toml").exists());
    let out = skein(tmp.path(), &["init"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("already exists"));
    assert!(skein(tmp.path(), &["init", "--force"]).status.success());
    let out = skein(tmp.path(), &["init", "-", "--template", "paper"]);
    assert_eq!(text(&out).0, std::fs::read_to_string(scenario("paper")).unwrap());
    let out = skein(tmp.path(), &["init", "x.toml", "--template", "ful"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("did you mean `full`?"));
}
