//! The paper's figures as SVG (Figs. 2–6), drawn with plotters.
//!
//! Each figure is drawn into memory and written whole or not at all ([`skein_cli::atomic`]).

use crate::record::{PlotData, PLOT_MAX_AGENTS};
use anyhow::{anyhow, Context, Result};
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use skein::Vec3;
use std::path::{Path, PathBuf};

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting: {e}")
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

/// Tableau-10 colours: distinct on white, in print and for most colour-blind readers.
const TABLEAU: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    if i < TABLEAU.len() {
        TABLEAU[i]
    } else {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    }
}

/// Keeps a point only if it lands on another backend pixel than the previous kept one.
///
/// plotters draws integer pixel coordinates, so this removes only repeated vertices: the
/// picture is the same (extremes included, being on their own pixel). `pixel` must be the
/// chart's own mapping (`as_coord_spec().translate`); with `thin` false every point is kept.
fn distinct_pixels<C>(thin: bool, pixel: impl Fn(&C) -> (i32, i32), points: impl Iterator<Item = C>) -> Vec<C> {
    let mut last = None;
    points
        .filter(|p| {
            if !thin {
                return true;
            }
            let px = Some(pixel(p));
            let new = px != last;
            last = px;
            new
        })
        .collect()
}

/// The figures and their file names; each draws one SVG document into the string.
type Figure = fn(&mut String, &PlotData, &[String], f64, bool) -> Result<()>;
const FIGURES: [(&str, Figure); 5] = [
    ("fig2_topology.svg", |p, d, names, _, thin| topology(p, d, names, thin)),
    ("fig3_distances.svg", |p, d, _, ds, thin| distances(p, d, ds, thin)),
    ("fig4_trajectories.svg", |p, d, _, _, thin| trajectories(p, d, thin)),
    ("fig5_tracking_error.svg", |p, d, _, _, thin| tracking_error(p, d, thin)),
    ("fig6_actual_vs_reference.svg", |p, d, _, _, thin| axes(p, d, thin)),
];

/// What [`draw_all`] drew, and what it did not and why.
#[derive(Debug, Default)]
pub struct Drawn {
    /// The files written.
    pub written: Vec<PathBuf>,
    /// The figures not drawn (file names).
    pub skipped: Vec<&'static str>,
    /// Why they were not drawn.
    pub why: String,
}

impl Drawn {
    /// The figures written, by file name.
    pub fn written_names(&self) -> Vec<String> {
        self.written.iter().map(|p| p.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned())).collect()
    }

    /// When some figures were not drawn: which were, which were not, and why.
    pub fn skipped_note(&self) -> Option<String> {
        if self.skipped.is_empty() {
            return None;
        }
        let drew = match self.written_names() {
            w if w.is_empty() => "no figures".to_string(),
            w => w.join(", "),
        };
        Some(format!("drew {drew}; not drawn: {} — {}", self.skipped.join(", "), self.why))
    }
}

/// Draws every figure into `dir`, in parallel, each file whole or not at all; returns the
/// files written and the figures left out (per-agent figures above [`PLOT_MAX_AGENTS`]).
pub fn draw_all(dir: &Path, data: &PlotData, topology_names: &[String], ds: f64) -> Result<Drawn> {
    draw_all_with(dir, data, topology_names, ds, true)
}

/// [`draw_all`], with or without dropping repeated pixels (`thin`).
fn draw_all_with(dir: &Path, data: &PlotData, names: &[String], ds: f64, thin: bool) -> Result<Drawn> {
    let all = || FIGURES.iter().map(|(name, _)| *name).collect();
    if data.t.is_empty() {
        return Ok(Drawn { written: Vec::new(), skipped: all(), why: "the run recorded no samples".into() });
    }
    // Too many agents for per-agent figures: only the topology.
    let (figures, skipped, why) = if data.p.is_empty() {
        let why =
            format!("per-agent figures are drawn for at most {PLOT_MAX_AGENTS} agents; this run has {}", data.agents);
        (&FIGURES[..1], FIGURES[1..].iter().map(|(name, _)| *name).collect(), why)
    } else {
        (&FIGURES[..], Vec::new(), String::new())
    };
    let written = std::thread::scope(|s| {
        let jobs: Vec<_> = figures
            .iter()
            .map(|&(name, draw)| {
                let path = dir.join(name);
                s.spawn(move || {
                    let mut svg = String::new();
                    draw(&mut svg, data, names, ds, thin).with_context(|| format!("cannot draw {}", path.display()))?;
                    skein_cli::atomic::write(&path, svg)?;
                    Ok(path)
                })
            })
            .collect();
        // Join every figure before reporting the first error.
        let done: Vec<_> = jobs.into_iter().map(|j| j.join()).collect();
        done.into_iter()
            .zip(figures)
            .map(|(r, (name, _))| r.unwrap_or_else(|_| Err(anyhow!("plotting {name}: drawing panicked"))))
            .collect::<Result<Vec<PathBuf>>>()
    })?;
    Ok(Drawn { written, skipped, why })
}

fn t_range(data: &PlotData) -> std::ops::Range<f64> {
    data.t[0]..data.t[data.t.len() - 1].max(data.t[0] + 1e-9)
}

/// Fig. 2: the active topology σ(t).
fn topology(svg: &mut String, data: &PlotData, names: &[String], thin: bool) -> Result<()> {
    let root = SVGBackend::with_string(svg, (900, 300)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let m = names.len().max(1) as i32;
    let mut chart = ChartBuilder::on(&root)
        .caption("Active communication topology σ(t)", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(t_range(data), 0i32..m + 1)
        .map_err(err)?;
    let labels = names.to_vec();
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_labels(m as usize + 2)
        .y_label_formatter(&|y| {
            if *y >= 1 && (*y as usize) <= labels.len() {
                labels[*y as usize - 1].clone()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(err)?;
    // A step plot: hold each mode until the next sample.
    let mut pts = Vec::with_capacity(2 * data.t.len());
    for k in 0..data.t.len() {
        let y = data.mode[k] as i32 + 1;
        if k > 0 {
            pts.push((data.t[k], data.mode[k - 1] as i32 + 1));
        }
        pts.push((data.t[k], y));
    }
    let spec = chart.as_coord_spec();
    let pts = distinct_pixels(thin, |p| spec.translate(p), pts.into_iter());
    chart.draw_series(LineSeries::new(pts, BLUE.stroke_width(2))).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 3: every pairwise distance with the D_s line.
fn distances(svg: &mut String, data: &PlotData, ds: f64, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let dist = |k: usize, i: usize, j: usize| (data.p[k][i] - data.p[k][j]).norm();
    let mut hi: f64 = ds;
    for k in 0..data.t.len() {
        for i in 0..n {
            for j in (i + 1)..n {
                hi = hi.max(dist(k, i, j));
            }
        }
    }
    let root = SVGBackend::with_string(svg, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Pairwise distances ‖p_i − p_j‖", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(t_range(data), 0.0..hi * 1.05)
        .map_err(err)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("distance (m)").draw().map_err(err)?;
    let mut c = 0;
    for i in 0..n {
        for j in (i + 1)..n {
            let col = colour(c);
            c += 1;
            let spec = chart.as_coord_spec();
            let pts =
                distinct_pixels(thin, |p| spec.translate(p), (0..data.t.len()).map(|k| (data.t[k], dist(k, i, j))));
            let s = chart.draw_series(LineSeries::new(pts, col.stroke_width(1))).map_err(err)?;
            if n <= 6 {
                s.label(format!("{}–{}", i + 1, j + 1))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col));
            }
        }
    }
    let t = t_range(data);
    chart
        .draw_series(DashedLineSeries::new(vec![(t.start, ds), (t.end, ds)], 8, 5, BLACK.stroke_width(2)))
        .map_err(err)?
        .label(format!("D_s = {ds} m"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 4: 3-D trajectories (solid) and references (dashed grey).
fn trajectories(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let all = || data.p.iter().chain(&data.r).flat_map(|v| v.iter());
    let (x, y, z) = (range(all().map(|p| p.x)), range(all().map(|p| p.y)), range(all().map(|p| p.z)));
    let root = SVGBackend::with_string(svg, (900, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Trajectories (x, y, altitude z)", ("sans-serif", 20))
        .margin(12)
        .build_cartesian_3d(x.0..x.1, z.0..z.1, y.0..y.1)
        .map_err(err)?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.6;
        pb.pitch = 0.35;
        pb.scale = 0.85;
        pb.into_matrix()
    });
    chart.configure_axes().draw().map_err(err)?;
    for i in 0..n {
        let col = colour(i);
        let spec = chart.as_coord_spec();
        let refs = distinct_pixels(thin, |p| spec.translate(p), data.r.iter().map(|r| (r[i].x, r[i].z, r[i].y)));
        let path = distinct_pixels(thin, |p| spec.translate(p), data.p.iter().map(|p| (p[i].x, p[i].z, p[i].y)));
        chart.draw_series(LineSeries::new(refs, RGBColor(170, 170, 170).stroke_width(1))).map_err(err)?;
        chart
            .draw_series(LineSeries::new(path, col.stroke_width(2)))
            .map_err(err)?
            .label(format!("UAV {}", i + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col));
        let (s, e) = (data.p[0][i], data.p[data.p.len() - 1][i]);
        chart
            .draw_series([Circle::new((s.x, s.z, s.y), 4, col.filled()), Circle::new((e.x, e.z, e.y), 4, col)])
            .map_err(err)?;
    }
    if n <= 12 {
        chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw().map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 5: tracking error ‖p_i − r_ip‖ per agent.
fn tracking_error(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let e = |k: usize, i: usize| (data.p[k][i] - data.r[k][i]).norm();
    let hi = (0..data.t.len()).flat_map(|k| (0..n).map(move |i| (k, i))).map(|(k, i)| e(k, i)).fold(0.0, f64::max);
    let root = SVGBackend::with_string(svg, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Tracking error ‖p_i − r_ip‖", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(t_range(data), 0.0..(hi * 1.05).max(1e-3))
        .map_err(err)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("error (m)").draw().map_err(err)?;
    for i in 0..n {
        let col = colour(i);
        let spec = chart.as_coord_spec();
        let pts = distinct_pixels(thin, |p| spec.translate(p), (0..data.t.len()).map(|k| (data.t[k], e(k, i))));
        chart
            .draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(err)?
            .label(format!("UAV {}", i + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col));
    }
    if n <= 12 {
        chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw().map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 6: actual (solid) vs reference (dashed) per axis.
fn axes(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let root = SVGBackend::with_string(svg, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((3, 1));
    let pick: [fn(&Vec3) -> f64; 3] = [|v| v.x, |v| v.y, |v| v.z];
    for (ax, (area, get)) in panels.iter().zip(pick).enumerate() {
        axis_panel(area, data, n, ["x", "y", "z"][ax], get, thin)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn axis_panel(area: &Area<'_>, data: &PlotData, n: usize, name: &str, get: fn(&Vec3) -> f64, thin: bool) -> Result<()> {
    let (lo, hi) = range(data.p.iter().chain(&data.r).flat_map(|v| v.iter().map(get)));
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{name}: actual (solid) and reference (dashed)"), ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(t_range(data), lo..hi)
        .map_err(err)?;
    chart.configure_mesh().x_desc("t (s)").y_desc(format!("{name} (m)")).draw().map_err(err)?;
    for i in 0..n {
        let col = colour(i);
        let spec = chart.as_coord_spec();
        // Dashes are laid out along the pixel path, which skips zero-length steps: unchanged.
        let refs =
            distinct_pixels(thin, |p| spec.translate(p), (0..data.t.len()).map(|k| (data.t[k], get(&data.r[k][i]))));
        let path =
            distinct_pixels(thin, |p| spec.translate(p), (0..data.t.len()).map(|k| (data.t[k], get(&data.p[k][i]))));
        chart.draw_series(DashedLineSeries::new(refs, 6, 4, col.stroke_width(1))).map_err(err)?;
        chart.draw_series(LineSeries::new(path, col.stroke_width(2))).map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A figure-sized data set: slow curves, jitter below a pixel and one sharp one-sample dip
    /// of UAVs 1 and 2 (the kind of minimum fig. 3 must keep).
    fn data() -> PlotData {
        let mut d = PlotData::default();
        let mut seed = 12345u64;
        let mut noise = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for k in 0..2500 {
            let t = k as f64 * 0.02;
            d.t.push(t);
            d.mode.push((k / 300) % 3);
            let mut p = Vec::new();
            let mut r = Vec::new();
            for i in 0..5 {
                let c = Vec3::new(4.0 * i as f64 + (0.3 * t).sin(), 2.0 * (0.1 * t + i as f64).cos(), 3.0 + 0.01 * t);
                r.push(c);
                p.push(c + Vec3::new(noise(), noise(), noise()) * 1e-3 * (-0.1 * t).exp());
            }
            if k == 1234 {
                p[1] = p[0] + Vec3::new(0.05, 0.0, 0.0);
            }
            d.p.push(p);
            d.r.push(r);
        }
        d
    }

    /// Every `points="…"` list, as vertices.
    fn polylines(svg: &str) -> Vec<Vec<&str>> {
        svg.split("points=\"").skip(1).map(|s| s[..s.find('"').unwrap()].split_whitespace().collect()).collect()
    }

    /// The SVG with every points list blanked, for comparing everything else.
    fn without_points(svg: &str) -> String {
        let mut out = String::new();
        for (k, s) in svg.split("points=\"").enumerate() {
            out.push_str(if k == 0 { s } else { &s[s.find('"').unwrap()..] });
        }
        out
    }

    fn collapse<'a>(v: &[&'a str]) -> Vec<&'a str> {
        let mut out: Vec<&str> = v.to_vec();
        out.dedup();
        out
    }

    /// Dropping repeated pixels changes nothing but repeated vertices, in every figure.
    #[test]
    fn thinning_only_drops_repeated_vertices() {
        let (data, names) = (data(), vec!["G1".to_string(), "G2".to_string(), "G3".to_string()]);
        let (full, thin) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let a = draw_all_with(full.path(), &data, &names, 2.0, false).unwrap().written;
        let b = draw_all_with(thin.path(), &data, &names, 2.0, true).unwrap().written;
        assert_eq!(a.len(), 5);
        assert_eq!(b.len(), 5);
        let (mut before, mut after) = (0, 0);
        for (fa, fb) in a.iter().zip(&b) {
            assert_eq!(fa.file_name(), fb.file_name());
            let (sa, sb) = (std::fs::read_to_string(fa).unwrap(), std::fs::read_to_string(fb).unwrap());
            let name = fa.file_name().unwrap().to_string_lossy();
            assert_eq!(without_points(&sa), without_points(&sb), "{name}: text outside the polylines");
            let (pa, pb) = (polylines(&sa), polylines(&sb));
            assert_eq!(pa.len(), pb.len(), "{name}: polyline count");
            for (k, (x, y)) in pa.iter().zip(&pb).enumerate() {
                assert_eq!(collapse(x), collapse(y), "{name}: polyline {k}");
                before += x.len();
                after += y.len();
            }
        }
        assert!(after * 2 < before, "thinning drops repeated vertices: {before} → {after}");
    }

    /// Solid series keep no repeated vertex, and the one-sample dip of fig. 3 is drawn exactly.
    #[test]
    fn distance_dip_is_kept() {
        let data = data();
        let draw = |thin: bool| {
            let mut svg = String::new();
            distances(&mut svg, &data, 2.0, thin).unwrap();
            svg
        };
        let (full, thin) = (draw(false), draw(true));
        // The first polyline of 2500 vertices (one per sample) is the 1–2 distance.
        let raw = polylines(&full).into_iter().find(|l| l.len() == 2500).expect("the 1–2 distance series");
        let kept = polylines(&thin).into_iter().find(|l| collapse(l) == collapse(&raw)).expect("thinned 1–2");
        assert_eq!(collapse(&kept), kept, "no repeated vertex left");
        let y = |v: &str| v.split(',').nth(1).unwrap().parse::<i32>().unwrap();
        let lowest = raw.iter().map(|v| y(v)).max().unwrap();
        assert_eq!(y(raw[1234]), lowest, "sample 1234 is the dip (largest y pixel)");
        assert!(y(raw[1233]) < lowest && y(raw[1235]) < lowest);
        let at = kept.iter().position(|v| *v == raw[1234]).expect("dip vertex kept");
        assert_eq!(kept[at - 1..=at + 1], raw[1233..=1235], "the dip with its neighbours");
    }

    /// Above PLOT_MAX_AGENTS agents only the topology is drawn, and the rest is named with why.
    #[test]
    fn per_agent_figures_skipped_above_the_limit_are_named() {
        let mut data = data();
        data.p.clear();
        data.r.clear();
        data.agents = PLOT_MAX_AGENTS + 10;
        let dir = tempfile::tempdir().unwrap();
        let drawn = draw_all(dir.path(), &data, &["G1".to_string(), "G2".into(), "G3".into()], 2.0).unwrap();
        assert_eq!(drawn.written_names(), ["fig2_topology.svg"]);
        assert_eq!(drawn.skipped.len(), 4);
        let note = drawn.skipped_note().unwrap();
        assert!(note.starts_with("drew fig2_topology.svg; not drawn: fig3_distances.svg, "), "{note}");
        assert!(note.ends_with("at most 50 agents; this run has 60"), "{note}");
        let mut files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        files.sort();
        assert_eq!(files, ["fig2_topology.svg"]);
        // All five: nothing to say.
        let drawn = draw_all(dir.path(), &self::data(), &["G1".to_string(), "G2".into(), "G3".into()], 2.0).unwrap();
        assert_eq!(drawn.written.len(), 5);
        assert!(drawn.skipped_note().is_none());
    }
}
