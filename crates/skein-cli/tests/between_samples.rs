//! Issue 25 end to end: a pair that comes within D_s only between two samples. `skein run`
//! reports the dip in summary.json and in its printed summary, and the dip is what anyone
//! finds by recomputing the held motion from trajectory.csv — p + v·τ + ½·a·τ² per step, a the
//! acceleration the plants integrate (the applied input u, or in a perturbed world the
//! actuator's output plus the wind) — by dense sampling, to 1e-9 m.

use serde_json::Value;
use std::path::Path;

mod common;
use common::*;

/// Two agents pass each other 1.9996 m apart, lined up halfway between two samples (see
/// crates/skein/tests/between_samples.rs); no filter.
const PASS: &str = r#"
name = "pass-between-samples"
[gains]
k1 = 0.1
k2 = 0.1
k3 = 0.0
k4 = 0.0
[[agents]]
p = [-0.275, 0.0, 2.0]
v = [5.0, 0.0, 0.0]
[[agents]]
p = [0.275, 2.0007, 2.0]
v = [-5.0, -0.02, 0.0]
[[topologies]]
kind = "ring"
name = "ring"
[[phases]]
start_s = 0.0
centre = { x = { poly = [0.0] }, y = { poly = [0.0] }, z = { poly = [2.0] } }
shape = { kind = "offsets", offsets = [[-0.275, 0.0, 0.0], [0.275, 2.0007, 0.0]] }
[safety]
enabled = false
safety_distance_m = 2.0
[simulation]
dt_s = 0.01
duration_s = 0.2
"#;

/// trajectory.csv: its header and rows of numbers.
fn csv(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    let rows = lines.map(|l| l.split(',').map(|x| x.parse().unwrap()).collect()).collect();
    (header, rows)
}

/// Per step, the pair's smallest distance over its hold recomputed from trajectory.csv (the
/// last row: the row itself), and the rows' own smallest distance. `command`: take the
/// commanded input u as the held acceleration even in a perturbed world (wrongly).
fn recompute_with(dir: &Path, dt: f64, command: bool) -> (Vec<f64>, f64) {
    let (header, rows) = csv(dir);
    let col = |name: String| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("{name}"));
    let perturbed = !command && header.iter().any(|h| h == "adel_x1");
    let q = |row: &[f64], name: &str, i: usize| {
        ["x", "y", "z"].map(|ax| match name {
            // What the plant integrates: the actuator's output plus the wind.
            "a" if perturbed => row[col(format!("adel_{ax}{i}"))] + row[col(format!("wind_{ax}{i}"))],
            "a" => row[col(format!("u{i}_{ax}"))],
            _ => row[col(format!("{name}{i}_{ax}"))],
        })
    };
    let rel = |row: &[f64], name: &str| {
        let (a, b) = (q(row, name, 1), q(row, name, 2));
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    };
    let mut holds = Vec::new();
    let mut sampled = f64::INFINITY;
    for (k, row) in rows.iter().enumerate() {
        let dp = rel(row, "p");
        let at_sample = dp.iter().map(|x| x * x).sum::<f64>().sqrt();
        sampled = sampled.min(at_sample);
        let last = k + 1 == rows.len();
        holds.push(if last { at_sample } else { dense(dp, rel(row, "v"), rel(row, "a"), dt).0 });
    }
    (holds, sampled)
}

fn recompute(dir: &Path, dt: f64) -> (Vec<f64>, f64) {
    recompute_with(dir, dt, false)
}

/// Runs `file` into `dir/o`; returns summary.json and what it printed.
fn run(dir: &Path, file: &str) -> (Value, String) {
    let out = skein(dir, &["run", file, "--out", "o", "--no-figures"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    (summary(&dir.join("o")), String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn a_dip_between_samples_is_in_the_summary_and_in_trajectory_csv() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("pass.toml"), PASS).unwrap();
    let (s, stdout) = run(tmp.path(), "pass.toml");
    let (ds, dt) = (num(&s["safety_distance_m"]), num(&s["dt_s"]));
    let (holds, sampled) = recompute(&tmp.path().join("o"), dt);
    let want = holds.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(sampled > ds && want < ds - 1e-4, "the construction: samples {sampled} m, held motion {want} m");
    assert!(continuous(&s), "{}", s["measured"]);
    let got = num(&s["min_distance_m"]);
    assert!((got - want).abs() <= 1e-9, "summary.json {got} m, recomputed from trajectory.csv {want} m");
    assert_eq!(num(&s["min_distance_sampled_m"]), sampled);
    let steps = holds.iter().filter(|&&d| d < ds - 1e-6).count();
    assert_eq!(s["violations"], steps as u64);
    assert_eq!(s["violation_episodes"][0]["steps"], steps as u64);
    assert_eq!(s["violation_episodes"][0]["cause"], "filter-off");
    // The printed summary says it, in the summary's own numbers.
    let t = time_text(&s, num(&s["min_distance_time_s"]));
    for line in [
        format!("  min distance    {got:.4} m between UAVs 1 and 2 at t = {t} s (BELOW D_s)"),
        format!(
            "  violations      {steps} step{} with a pair closer than D_s in 1 episode (filter off ×1)",
            if steps == 1 { "" } else { "s" }
        ),
        format!(
            "  measured        between samples too, exact under zero-order hold; at the samples alone the minimum is \
             {sampled:.4} m"
        ),
    ] {
        assert!(stdout.lines().any(|l| l == line), "{line:?} in:\n{stdout}");
    }
}

/// In a perturbed world the plants integrate the actuator's lagged output plus gusty wind, not
/// the command: the closest approach is that motion's, recomputed from trajectory.csv's
/// `adel_*` and `wind_*` columns.
#[test]
fn the_hold_is_what_the_plants_integrate() {
    let tmp = tempfile::tempdir().unwrap();
    let world = "[disturbances.wind]\nmean_mps2 = [0.5, 0.0, 0.0]\ngust_sigma_mps2 = 30.0\ngust_tau_s = 0.05\n\
                 [disturbances.actuator]\nlag_tau_s = 0.05\n";
    std::fs::write(tmp.path().join("gusty.toml"), format!("{PASS}{world}")).unwrap();
    let (s, _) = run(tmp.path(), "gusty.toml");
    let (ds, dt) = (num(&s["safety_distance_m"]), num(&s["dt_s"]));
    let (holds, sampled) = recompute(&tmp.path().join("o"), dt);
    let want = holds.iter().copied().fold(f64::INFINITY, f64::min);
    let got = num(&s["min_distance_m"]);
    assert!((got - want).abs() <= 1e-9, "summary.json {got} m, recomputed {want} m");
    assert!(got < num(&s["min_distance_sampled_m"]) && num(&s["min_distance_sampled_m"]) == sampled);
    assert_eq!(s["violations"], holds.iter().filter(|&&d| d < ds - 1e-6).count() as u64);
    // The command alone gives another answer: the lag and the wind are in the hold.
    let (by_command, _) = recompute_with(&tmp.path().join("o"), dt, true);
    let off = by_command.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((off - got).abs() > 1e-6, "the command's parabola {off} m, the plants' {got} m");
}
