//! The overlay `skein compare` draws (the paper's Fig. 3a vs 3b): the closest pair's distance
//! over time with and without the safety filter on one plot, with D_s marked.

use super::{
    annotate, between_samples, distance_at_samples, distinct_pixels, draw_infeasible, draw_legend_column, err, mesh,
    t_range, time_text, write_figure, Format, Note, Swatch, CLOSEST, INFEASIBLE, INFEASIBLE_LABEL, LEGEND_COLUMN_PX,
};
use crate::record::PlotData;
use anyhow::Result;
use plotters::prelude::*;
use skein::sim::{Measured, RunSummary};
use std::path::{Path, PathBuf};

/// The overlay's file name (without the extension).
pub const COMPARE_FIGURE: &str = "compare_distances";

/// The colour of the run with the filter (the run without is [`CLOSEST`]'s red).
const WITH: RGBColor = RGBColor(31, 119, 180);

/// Draws the overlay of the closest pair's distance over time of the run with the filter
/// (`with`) and without it (`without`) into `dir` in `format`; returns the file written.
/// Each curve is the smallest distance over each sample's interval (over every step's hold,
/// when the run was measured between samples), and each run's closest
/// approach is marked as its summary reports it. The infeasible steps shaded are those of the
/// run with the filter (the run without has no QP).
pub fn draw_compare(
    dir: &Path,
    with: (&PlotData, &RunSummary),
    without: (&PlotData, &RunSummary),
    format: Format,
) -> Result<PathBuf> {
    let path = dir.join(format!("{COMPARE_FIGURE}.{}", format.extension()));
    let mut svg = String::new();
    overlay(&mut svg, with, without)?;
    write_figure(&path, svg, format)?;
    Ok(path)
}

fn overlay(svg: &mut String, with: (&PlotData, &RunSummary), without: (&PlotData, &RunSummary)) -> Result<()> {
    let ds = with.1.safety_distance_m;
    let runs = [(with, WITH, "with the filter"), (without, CLOSEST, "without the filter")];
    let finite = |d: &PlotData| d.closest.iter().copied().filter(|v| v.is_finite()).collect::<Vec<_>>();
    let hi = runs.iter().flat_map(|r| finite(r.0 .0)).fold(ds, f64::max) * 1.05;
    // The longer of the two time axes (a run that diverged stops early).
    let base = if with.0.t.last() >= without.0.t.last() { with.0 } else { without.0 };
    if base.t.is_empty() {
        anyhow::bail!("neither run recorded a sample");
    }
    let root = SVGBackend::with_string(svg, (900 + LEGEND_COLUMN_PX, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let caption =
        format!("{}: closest pair, min over i < j of ‖p_i − p_j‖, with and without the filter", with.1.scenario);
    let mut chart = ChartBuilder::on(&left)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range(base), 0.0..hi)
        .map_err(err)?;
    mesh(&mut chart, "distance (m)")?;
    let mut legend = Vec::new();
    draw_infeasible(&mut chart, with.0, 0.0, hi, false)?;
    let t = t_range(base);
    chart
        .draw_series(DashedLineSeries::new(vec![(t.start, ds), (t.end, ds)], 8, 5, BLACK.stroke_width(2)))
        .map_err(err)?;
    legend.push((format!("D_s = {ds} m"), Swatch::Dashed(BLACK)));
    let mut notes = Vec::new();
    for ((data, summary), col, name) in runs {
        let spec = chart.as_coord_spec();
        let points = data.t.iter().zip(&data.closest).filter(|(_, d)| d.is_finite()).map(|(&t, &d)| (t, d));
        let pts = distinct_pixels(true, |p| spec.translate(p), points);
        chart.draw_series(LineSeries::new(pts, col.stroke_width(2))).map_err(err)?;
        let pairs = summary.agents >= 2 && summary.min_distance_m.is_finite();
        let d = summary.min_distance_m;
        legend.push((if pairs { format!("{name}: min {d:.4} m") } else { name.to_string() }, Swatch::Line(col)));
        if pairs {
            let recorded = finite(data).into_iter().fold(f64::INFINITY, f64::min);
            let [i, j] = summary.min_distance_pair;
            let continuous = summary.measured == Measured::Continuous;
            let at = summary.min_distance_time_s;
            let sampled = continuous.then_some(summary.min_distance_sampled_m);
            let note = between_samples(recorded, d, sampled, distance_at_samples);
            let text = format!("{d:.4} m: UAVs {i} and {j} at t = {} s{note}", time_text(continuous, at));
            notes.push(Note { at: (at, d), text, col });
        }
    }
    if with.0.infeasible.contains(&true) {
        legend.push((format!("{INFEASIBLE_LABEL}, with the filter"), Swatch::Band(INFEASIBLE)));
    }
    notes.sort_by(|a, b| a.at.1.total_cmp(&b.at.1));
    annotate(&mut chart, base, notes)?;
    draw_legend_column(&side, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}
