//! The sweep's figures (SVG, plotters): histogram and empirical CDF of each run's minimum
//! distance with D_s marked, and of each run's tracking error — the largest error over the
//! steady-state windows when the scenario has windows, else the final error (the title says
//! which).
//!
//! Drawn from the rows alone, so that a merged sweep draws the same figures as an unsharded one.

use super::table::{Cell, Row};
use super::Params;
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

/// The figure files, in the order drawn.
pub const FILES: [&str; 4] =
    ["min_distance_hist.svg", "min_distance_cdf.svg", "tracking_error_hist.svg", "tracking_error_cdf.svg"];

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting: {e}")
}

const BAR: RGBColor = RGBColor(31, 119, 180);
const MARK: RGBColor = RGBColor(214, 39, 40);

/// One figure's data: the finite values, what they are, and a vertical mark.
struct Series<'a> {
    values: Vec<f64>,
    what: &'a str,
    unit_label: &'a str,
    mark: Option<(f64, String)>,
    /// Runs without a finite value (left out).
    left_out: usize,
}

/// Draws [`FILES`] into `dir` from `rows`, each file whole or not at all.
pub fn draw_all(dir: &Path, params: &Params, rows: &[Row]) -> Result<()> {
    let names = params.figure_names();
    let col = |name: &str| names.iter().position(|n| n == name);
    let values = |pick: &dyn Fn(&Row) -> Option<f64>| -> (Vec<f64>, usize) {
        let all: Vec<Option<f64>> = rows.iter().map(pick).collect();
        let finite: Vec<f64> = all.iter().flatten().copied().filter(|x| x.is_finite()).collect();
        let left = rows.len() - finite.len();
        (finite, left)
    };
    let md = col("min_distance_m");
    let (mins, left_min) = values(&|r| md.and_then(|j| r.figures[j].number()));
    let windows: Vec<usize> = (0..names.len()).filter(|&j| names[j].starts_with("tracking_max_m[")).collect();
    let fin = col("final_tracking_error_m");
    let (track, what) = if windows.is_empty() {
        (values(&|r| fin.and_then(|j| r.figures[j].number())), "final tracking error per run")
    } else {
        let pick = |r: &Row| {
            windows
                .iter()
                .filter_map(|&j| match r.figures[j] {
                    Cell::Missing => None,
                    c => c.number(),
                })
                .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))))
        };
        (values(&pick), "largest tracking error over the windows, per run")
    };
    let ds = params.safety_distance_m;
    let min_series = Series {
        values: mins,
        what: "minimum pairwise distance per run",
        unit_label: "min distance (m)",
        mark: Some((ds, format!("D_s = {ds} m"))),
        left_out: left_min,
    };
    let track_series =
        Series { values: track.0, what, unit_label: "tracking error (m)", mark: None, left_out: track.1 };
    let title = |s: &Series, kind: &str| {
        let mut t = format!("{}: {kind} of the {} ({} runs)", params.scenario, s.what, s.values.len());
        if s.left_out > 0 {
            t += &format!(", {} without a value", s.left_out);
        }
        t
    };
    let figures: [(&str, String, &Series, bool); 4] = [
        (FILES[0], title(&min_series, "histogram"), &min_series, true),
        (FILES[1], title(&min_series, "empirical CDF"), &min_series, false),
        (FILES[2], title(&track_series, "histogram"), &track_series, true),
        (FILES[3], title(&track_series, "empirical CDF"), &track_series, false),
    ];
    for (file, title, s, hist) in figures {
        let mut svg = String::new();
        if hist {
            histogram(&mut svg, &title, s)?;
        } else {
            cdf(&mut svg, &title, s)?;
        }
        skein_cli::atomic::write(&dir.join(file), svg)?;
    }
    Ok(())
}

/// The x range of `s`: its values and the mark, padded.
fn x_range(s: &Series) -> (f64, f64) {
    let mut lo = s.values.iter().copied().fold(f64::INFINITY, f64::min);
    let mut hi = s.values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if let Some((m, _)) = &s.mark {
        lo = lo.min(*m);
        hi = hi.max(*m);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

fn caption_size(title: &str) -> u32 {
    if title.chars().count() > 80 {
        15
    } else {
        18
    }
}

fn histogram(svg: &mut String, title: &str, s: &Series) -> Result<()> {
    let root = SVGBackend::with_string(svg, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (lo, hi) = x_range(s);
    let n = s.values.len();
    // √n bins (5 to 50) over the values' own range.
    let bins = ((n as f64).sqrt().ceil() as usize).clamp(5, 50);
    let vlo = s.values.iter().copied().fold(f64::INFINITY, f64::min);
    let vhi = s.values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (blo, width) = if n == 0 {
        (lo, (hi - lo) / bins as f64)
    } else if vhi > vlo {
        (vlo, (vhi - vlo) / bins as f64)
    } else {
        // Every run the same: one bar of a small width around it.
        let w = (hi - lo) / 50.0;
        (vlo - w / 2.0, w / bins as f64)
    };
    let mut counts = vec![0u64; bins];
    for &x in &s.values {
        let b = (((x - blo) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(0).max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", caption_size(title)))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, 0.0..top as f64 * 1.1)
        .map_err(err)?;
    chart.configure_mesh().x_desc(s.unit_label).y_desc("runs").draw().map_err(err)?;
    chart
        .draw_series(counts.iter().enumerate().filter(|(_, &c)| c > 0).map(|(b, &c)| {
            let x0 = blo + b as f64 * width;
            Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], BAR.mix(0.8).filled())
        }))
        .map_err(err)?;
    if let Some((m, label)) = &s.mark {
        mark(&mut chart, *m, label, top as f64 * 1.1)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn mark<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, x: f64, label: &str, top: f64) -> Result<()> {
    chart
        .draw_series(DashedLineSeries::new(vec![(x, 0.0), (x, top)], 8, 5, MARK.stroke_width(2)))
        .map_err(err)?
        .label(label.to_string())
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], MARK.stroke_width(2)));
    chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw().map_err(err)?;
    Ok(())
}

fn cdf(svg: &mut String, title: &str, s: &Series) -> Result<()> {
    let root = SVGBackend::with_string(svg, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (lo, hi) = x_range(s);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", caption_size(title)))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, 0.0..1.02)
        .map_err(err)?;
    chart.configure_mesh().x_desc(s.unit_label).y_desc("fraction of runs ≤ x").draw().map_err(err)?;
    let mut v = s.values.clone();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    // A step function: F jumps by 1/n at each value.
    let mut pts = vec![(lo, 0.0)];
    for (k, &x) in v.iter().enumerate() {
        pts.push((x, k as f64 / n));
        pts.push((x, (k + 1) as f64 / n));
    }
    if !v.is_empty() {
        pts.push((hi, 1.0));
    }
    chart.draw_series(LineSeries::new(pts, BAR.stroke_width(2))).map_err(err)?;
    if let Some((m, label)) = &s.mark {
        mark(&mut chart, *m, label, 1.02)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
