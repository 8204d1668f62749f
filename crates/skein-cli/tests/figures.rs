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
    let note = format!("breach: {depth:.4} m inside (UAV {agent} at t = {} s)", time_text(&s, time));
    // The deepest point lies inside a hold: the note says so, with the depth at the samples.
    let sampled = f(&e["min_clearance_sampled_m"]);
    assert!(continuous(&s) && sampled >= -depth, "{e}");
    let note = match sampled > -depth + 1e-9 {
        true => format!("{note} (between samples; {:.4} m inside at the samples)", -sampled),
        false => note,
    };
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
    let closest = closest_note(&s);
    for want in [
        "Closest pair of 60 agents: min over i &lt; j of ‖p_i − p_j‖",
        "D_s = 2 m",
        "closest pair (between samples too)",
        "distance (m)",
        "t (s)",
        &closest,
    ] {
        assert!(texts.iter().any(|t| t == want), "{want}: {texts:?}");
    }
}

/// Every `points="…"` list of the elements whose opening tag starts with `tag` and contains
/// `has`, as (x, y) pixels.
fn point_lists(svg: &str, tag: &str, has: &str) -> Vec<Vec<(f64, f64)>> {
    svg.split('<')
        .filter(|e| e.starts_with(tag) && e.contains(has))
        .filter_map(|e| {
            let s = &e[e.find("points=\"")? + 8..];
            let list = s[..s.find('"')?].split_whitespace().map(|v| {
                let (x, y) = v.split_once(',').unwrap();
                (x.parse().unwrap(), y.parse().unwrap())
            });
            Some(list.collect())
        })
        .collect()
}

/// The least-squares affine map [x y z 1] → value over the rows (normal equations, solved by
/// Gaussian elimination with partial pivoting).
fn fit_affine(rows: &[([f64; 3], f64)]) -> [f64; 4] {
    let mut m = [[0.0f64; 5]; 4];
    for (p, v) in rows {
        let a = [p[0], p[1], p[2], 1.0];
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] += a[i] * a[j];
            }
            m[i][4] += a[i] * v;
        }
    }
    for c in 0..4 {
        let piv = (c..4).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs())).unwrap();
        m.swap(c, piv);
        for r in 0..4 {
            if r != c {
                let f = m[r][c] / m[c][c];
                let pivot = m[c];
                for (x, p) in m[r].iter_mut().zip(pivot).skip(c) {
                    *x -= f * p;
                }
            }
        }
    }
    [0, 1, 2, 3].map(|i| m[i][4] / m[i][i])
}

/// Four agents stacked 6 m apart in altitude over a 12 m square (so that their starts alone
/// span all three axes), flying along x past two obstacles above a floor.
const TALL: &str = r#"
name = "tall"
[gains]
k1 = 1.0
k2 = 2.0
k3 = 0.5
k4 = 1.0
[[agents]]
p = [0.0, 0.0, 2.0]
[[agents]]
p = [12.0, 0.0, 8.0]
[[agents]]
p = [0.0, 12.0, 14.0]
[[agents]]
p = [12.0, 12.0, 20.0]
[[topologies]]
kind = "ring"
name = "ring"
[[phases]]
start_s = 0.0
centre = { kind = "line", start = [6.0, 6.0, 11.0], velocity = [1.0, 0.0, 0.0] }
shape = { kind = "offsets", offsets = [[-6, -6, -9], [6, -6, -3], [-6, 6, 3], [6, 6, 9]] }
[safety]
safety_distance_m = 2.0
altitude_min_m = 0.5
obstacles = [{ centre = [15.0, 25.0, 5.0], radius = 2.0 }, { centre = [5.0, -10.0, 15.0], radius = 1.5 }]
[simulation]
dt_s = 0.01
duration_s = 10.0
"#;

/// Fig. 4 is drawn at one scale on x, y and z: the map from each
/// agent's recorded start and end (trajectory.csv) to the pixels of its start and end markers
/// (a tenth of a pixel) is affine with columns of equal length within 1 %, z straight up. It
/// names its axes with units, has a legend for agents, references, start and end, and draws
/// the two obstacles at their radius under that scale and the floor.
#[test]
fn trajectories_have_one_scale_and_the_scene() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("tall.toml"), TALL).unwrap();
    let out = skein(tmp.path(), &["run", "tall.toml", "--out", "o", "--quiet"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let svg = figure(tmp.path(), "fig4_trajectories.svg");
    let t = texts(&svg);
    for want in
        ["x (m)", "y (m)", "z (m)", "UAV 1", "UAV 4", "reference", "start", "end", "obstacles", "floor z = 0.5 m"]
    {
        assert!(t.contains(&want), "{want}: {t:?}");
    }
    let csv = std::fs::read_to_string(tmp.path().join("o/trajectory.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    let col = |name: &str| rows[0].iter().position(|h| *h == name).unwrap();
    let at = |row: &[&str], i: usize| {
        [0, 1, 2].map(|a| row[col(&format!("p{i}_{}", ["x", "y", "z"][a]))].parse::<f64>().unwrap())
    };
    let lines: Vec<&str> = svg.lines().collect();
    // The markers are written at a tenth of a pixel, not through plotters (whose elements,
    // the legend's swatches among them, carry an opacity).
    let marker = |tag: &str| lines.iter().filter(|l| l.starts_with(tag) && !l.contains("opacity=")).collect::<Vec<_>>();
    let (starts, ends) = (marker("<circle"), marker("<rect"));
    assert_eq!((starts.len(), ends.len()), (4, 4), "a start and an end marker per agent");
    let mut fit = Vec::new();
    for i in 0..4 {
        let (s, e) = (at(&rows[1], i + 1), at(&rows[rows.len() - 1], i + 1));
        fit.push((s, (attr(starts[i], "cx"), attr(starts[i], "cy"))));
        fit.push((e, (attr(ends[i], "x") + 5.0, attr(ends[i], "y") + 5.0)));
    }
    let u = fit_affine(&fit.iter().map(|(p, px)| (*p, px.0)).collect::<Vec<_>>());
    let v = fit_affine(&fit.iter().map(|(p, px)| (*p, px.1)).collect::<Vec<_>>());
    let per_metre: Vec<f64> = (0..3).map(|a| u[a].hypot(v[a])).collect();
    for a in 1..3 {
        assert!((per_metre[a] / per_metre[0] - 1.0).abs() < 0.01, "px per metre along x, y, z: {per_metre:?}");
    }
    assert!(u[2].abs() < 0.01 * per_metre[2] && v[2] < 0.0, "z is straight up: {u:?} {v:?}");
    // The obstacles: radii 2 m and 1.5 m, drawn as the outline of the sphere, √(3/2)·r (left
    // of the legend, 770 px in, which has a swatch of its own).
    let outlines: Vec<f64> = lines
        .iter()
        .filter(|l| l.starts_with("<circle") && l.contains("fill=\"none\" stroke=\"#D62728\"") && attr(l, "cx") < 770.0)
        .map(|l| attr(l, "r"))
        .collect();
    assert_eq!(outlines.len(), 2, "{outlines:?}");
    for (r_px, r) in outlines.iter().zip([2.0, 1.5]) {
        assert!((r_px - r * 1.5f64.sqrt() * per_metre[0]).abs() <= 0.5 + 1e-9, "{r_px} px for {r} m");
    }
    assert_eq!(point_lists(&svg, "polygon", "fill=\"#785A3C\"").len(), 1, "the floor");
}

/// Fig. 3's legend is beside the chart: every vertex of every curve lies left of its frame.
/// The closest approach is marked as the summary reports it, and each of the ten pairs of the
/// paper's five agents is named.
#[test]
fn distance_legend_is_off_the_curves() {
    let tmp = tempfile::tempdir().unwrap();
    let s = run(tmp.path(), &["run", "paper", "--duration", "30"]);
    let svg = figure(tmp.path(), "fig3_distances.svg");
    let frame = svg.lines().find(|l| l.starts_with("<rect") && l.contains("stroke=\"#A0A0A0\"")).expect("legend frame");
    let left = attr(frame, "x");
    let curves = point_lists(&svg, "polyline", "");
    let long: Vec<&Vec<(f64, f64)>> = curves.iter().filter(|c| c.len() > 2).collect();
    assert!(long.len() >= 10, "ten pair curves");
    let right = long.iter().flat_map(|c| c.iter().map(|p| p.0)).fold(f64::NEG_INFINITY, f64::max);
    assert!(right < left, "curves end at x = {right}, the legend starts at {left}");
    let t = texts(&svg);
    let note = closest_note(&s);
    assert!(t.contains(&note.as_str()), "{note}: {t:?}");
    for i in 1..=5 {
        for j in i + 1..=5 {
            assert!(t.contains(&format!("UAVs {i}–{j}").as_str()), "{i}–{j}: {t:?}");
        }
    }
}

/// At 100 agents figs. 3 and 5 are drawn from aggregates over agents: the nearest-neighbour
/// median lies inside its min–max band at every pixel column, and the tracking error's
/// median, p95 and max are there.
#[test]
fn hundred_agents_draw_aggregates() {
    let tmp = tempfile::tempdir().unwrap();
    run(tmp.path(), &["run", "sphere-swap", "--agents", "100", "--duration", "3"]);
    let svg = figure(tmp.path(), "fig3_distances.svg");
    let band = &point_lists(&svg, "polygon", "opacity=\"0.12\" fill=\"#1F77B4\"")[0];
    let median = point_lists(&svg, "polyline", "stroke=\"#173C78\"").into_iter().max_by_key(|l| l.len()).unwrap();
    assert!(median.len() > 20, "{}", median.len());
    for &(x, y) in &median {
        let ys: Vec<f64> = band.iter().filter(|p| p.0 == x).map(|p| p.1).collect();
        assert!(!ys.is_empty(), "band at x = {x}");
        let (top, bottom) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| (a.min(y), b.max(y)));
        assert!(top <= y && y <= bottom, "median at ({x}, {y}) outside [{top}, {bottom}]");
    }
    let t = texts(&svg);
    assert!(t.contains(&"nearest neighbour: median") && t.contains(&"closest pair (between samples too)"), "{t:?}");
    let t5 = texts_of(tmp.path(), "fig5_tracking_error.svg");
    for want in ["Tracking error ‖p_i − r_ip‖ over 100 agents", "median", "p95", "max (over each interval)"] {
        assert!(t5.iter().any(|t| t == want), "{want}: {t5:?}");
    }
}

/// `skein compare` draws both runs' closest pair on one plot with D_s, each curve's minimum
/// the one its summary reports, and names the file.
#[test]
fn compare_overlays_both_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["compare", "paper", "--duration", "30", "--out", "c"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("overlay: c/compare_distances.svg"), "{stdout}");
    let svg = std::fs::read_to_string(tmp.path().join("c/compare_distances.svg")).unwrap();
    let t = texts(&svg);
    let summary = |d: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join(format!("c/{d}/summary.json"))).unwrap()).unwrap()
    };
    let (with, without) = (summary("cbf"), summary("no-cbf"));
    assert!(f(&without["min_distance_m"]) < 2.0 && f(&with["min_distance_m"]) >= 2.0 - 1e-6);
    for want in [
        "D_s = 2 m".to_string(),
        format!("with the filter: min {:.4} m", f(&with["min_distance_m"])),
        format!("without the filter: min {:.4} m", f(&without["min_distance_m"])),
    ] {
        assert!(t.contains(&want.as_str()), "{want}: {t:?}");
    }
    for colour in ["#1F77B4", "#D62728"] {
        let curves = point_lists(&svg, "polyline", &format!("stroke=\"{colour}\""));
        assert!(curves.iter().any(|c| c.len() > 100), "{colour}: a curve over time");
    }
}

/// `--format png` writes every figure as a PNG twice the SVG's size, drawn (not blank);
/// `--format pdf` a PDF; an unknown format is a command-line error (status 2).
#[test]
fn png_and_pdf_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let base = ["run", "head-on", "--duration", "2", "--quiet", "--no-trajectory", "--format"];
    let out = skein(tmp.path(), &[&base[..], &["png", "--out", "p"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = skein(tmp.path(), &[&base[..], &["svg", "--out", "s"]].concat());
    assert!(out.status.success());
    for name in
        ["fig2_topology", "fig3_distances", "fig4_trajectories", "fig5_tracking_error", "fig6_actual_vs_reference"]
    {
        assert!(!tmp.path().join(format!("p/{name}.svg")).exists());
        let png = std::fs::read(tmp.path().join(format!("p/{name}.png"))).unwrap();
        let img = resvg::tiny_skia::Pixmap::decode_png(&png).unwrap_or_else(|e| panic!("{name}: {e}"));
        let svg = std::fs::read_to_string(tmp.path().join(format!("s/{name}.svg"))).unwrap();
        let head = svg.lines().next().unwrap();
        assert_eq!(
            (img.width() as f64, img.height() as f64),
            (2.0 * attr(head, "width"), 2.0 * attr(head, "height")),
            "{name}"
        );
        let inked = img.pixels().iter().filter(|p| p.red() < 200 || p.green() < 200 || p.blue() < 200).count();
        assert!(inked * 100 > img.pixels().len(), "{name}: {inked} inked pixels");
    }
    let out = skein(tmp.path(), &[&base[..], &["pdf", "--out", "d"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let pdf = std::fs::read(tmp.path().join("d/fig3_distances.pdf")).unwrap();
    let text = String::from_utf8_lossy(&pdf);
    assert!(pdf.starts_with(b"%PDF-") && text.trim_end().ends_with("%%EOF"));
    assert!(text.contains("/MediaBox") && text.contains("/FontFile2"), "a page, with the font embedded");
    let out = skein(tmp.path(), &[&base[..], &["jpg", "--out", "j"]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid value 'jpg'"));
}
