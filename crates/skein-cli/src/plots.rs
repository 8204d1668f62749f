//! The paper's figures as SVG (Figs. 2–6), drawn with plotters.

use crate::record::PlotData;
use anyhow::{anyhow, Result};
use plotters::coord::Shift;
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

/// Draws every figure into `dir`; returns the files written.
pub fn draw_all(dir: &Path, data: &PlotData, topology_names: &[String], ds: f64) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    if data.t.is_empty() {
        return Ok(out);
    }
    let f = dir.join("fig2_topology.svg");
    topology(&f, data, topology_names)?;
    out.push(f);
    if data.p.is_empty() {
        return Ok(out); // too many agents for per-agent figures
    }
    let f = dir.join("fig3_distances.svg");
    distances(&f, data, ds)?;
    out.push(f);
    let f = dir.join("fig4_trajectories.svg");
    trajectories(&f, data)?;
    out.push(f);
    let f = dir.join("fig5_tracking_error.svg");
    tracking_error(&f, data)?;
    out.push(f);
    let f = dir.join("fig6_actual_vs_reference.svg");
    axes(&f, data)?;
    out.push(f);
    Ok(out)
}

fn t_range(data: &PlotData) -> std::ops::Range<f64> {
    data.t[0]..data.t[data.t.len() - 1].max(data.t[0] + 1e-9)
}

/// Fig. 2: the active topology σ(t).
fn topology(path: &Path, data: &PlotData, names: &[String]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 300)).into_drawing_area();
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
    chart.draw_series(LineSeries::new(pts, BLUE.stroke_width(2))).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 3: every pairwise distance with the D_s line.
fn distances(path: &Path, data: &PlotData, ds: f64) -> Result<()> {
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
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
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
            let s = chart
                .draw_series(LineSeries::new(
                    (0..data.t.len()).map(|k| (data.t[k], dist(k, i, j))),
                    col.stroke_width(1),
                ))
                .map_err(err)?;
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
fn trajectories(path: &Path, data: &PlotData) -> Result<()> {
    let n = data.p[0].len();
    let all = || data.p.iter().chain(&data.r).flat_map(|v| v.iter());
    let (x, y, z) = (range(all().map(|p| p.x)), range(all().map(|p| p.y)), range(all().map(|p| p.z)));
    let root = SVGBackend::new(path, (900, 700)).into_drawing_area();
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
        chart
            .draw_series(LineSeries::new(
                data.r.iter().map(|r| (r[i].x, r[i].z, r[i].y)),
                RGBColor(170, 170, 170).stroke_width(1),
            ))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(data.p.iter().map(|p| (p[i].x, p[i].z, p[i].y)), col.stroke_width(2)))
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
fn tracking_error(path: &Path, data: &PlotData) -> Result<()> {
    let n = data.p[0].len();
    let e = |k: usize, i: usize| (data.p[k][i] - data.r[k][i]).norm();
    let hi = (0..data.t.len()).flat_map(|k| (0..n).map(move |i| (k, i))).map(|(k, i)| e(k, i)).fold(0.0, f64::max);
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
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
        chart
            .draw_series(LineSeries::new((0..data.t.len()).map(|k| (data.t[k], e(k, i))), col.stroke_width(2)))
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
fn axes(path: &Path, data: &PlotData) -> Result<()> {
    let n = data.p[0].len();
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((3, 1));
    let pick: [fn(&Vec3) -> f64; 3] = [|v| v.x, |v| v.y, |v| v.z];
    for (ax, (area, get)) in panels.iter().zip(pick).enumerate() {
        axis_panel(area, data, n, ["x", "y", "z"][ax], get)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn axis_panel(area: &Area<'_>, data: &PlotData, n: usize, name: &str, get: fn(&Vec3) -> f64) -> Result<()> {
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
        chart
            .draw_series(DashedLineSeries::new(
                (0..data.t.len()).map(|k| (data.t[k], get(&data.r[k][i]))),
                6,
                4,
                col.stroke_width(1),
            ))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                (0..data.t.len()).map(|k| (data.t[k], get(&data.p[k][i]))),
                col.stroke_width(2),
            ))
            .map_err(err)?;
    }
    Ok(())
}
