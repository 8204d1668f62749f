//! The paper's figures as SVG (Figs. 2–6), and the clearance to obstacles, floor and ceiling
//! (Fig. 7), drawn with plotters.
//!
//! Each figure is drawn into memory and written whole or not at all ([`skein_cli::atomic`]).

use crate::record::{PlotData, PLOT_MAX_AGENTS};
use anyhow::{anyhow, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use skein::safety::SafetySettings;
use skein::sim::{EnvironmentReport, Measured, RunSummary};
use skein::Vec3;
use std::path::{Path, PathBuf};

mod compare;
pub mod render;
mod trajectories;
pub use compare::draw_compare;
pub use render::Format;
pub use trajectories::Shape;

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

/// What the run's summary says about its extremes, measured at every step whether recorded
/// or not, and the scene the run flew in. The figures mark these, so that a figure never says
/// less than the summary.
#[derive(Debug, Clone)]
pub struct Extremes {
    /// D_s (m).
    pub safety_distance_m: f64,
    /// The closest pair over the run: distance (m), the pair (1-based) and when (s); `None`
    /// with fewer than two agents.
    pub closest: Option<(f64, [usize; 2], f64)>,
    /// The smallest pairwise distance at the samples alone (m), when the run was measured
    /// between samples too: a closest approach below it lies between two samples.
    pub closest_sampled: Option<f64>,
    /// Whether the run was measured between samples (its extremes' times fall inside holds and
    /// are given to 0.1 ms; at the samples, to 0.01 s).
    pub continuous: bool,
    /// Per obstacle, floor and ceiling (in the order of [`PlotData::clearance`]).
    pub environment: Vec<EnvironmentReport>,
    /// The obstacles, floor and ceiling to draw in fig. 4.
    pub shapes: Vec<Shape>,
}

impl Extremes {
    /// The extremes a run's summary reports, in the scene of `safety`.
    pub fn of(s: &RunSummary, safety: &SafetySettings) -> Self {
        let pairs = s.agents >= 2 && s.min_distance_m.is_finite();
        let continuous = s.measured == Measured::Continuous;
        Self {
            safety_distance_m: s.safety_distance_m,
            closest: pairs.then_some((s.min_distance_m, s.min_distance_pair, s.min_distance_time_s)),
            closest_sampled: (pairs && continuous).then_some(s.min_distance_sampled_m),
            continuous,
            environment: s.environment.clone(),
            shapes: trajectories::shapes(safety),
        }
    }
}

/// What every figure is drawn from.
struct Inputs<'a> {
    data: &'a PlotData,
    topologies: &'a [String],
    marks: &'a Extremes,
    /// Drop repeated pixels ([`distinct_pixels`]).
    thin: bool,
}

/// Which runs a figure is drawn for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Needs {
    /// Any run with samples (above [`PLOT_MAX_AGENTS`] agents drawn from aggregates over agents).
    Samples,
    /// Per-agent data: at most [`PLOT_MAX_AGENTS`] agents.
    Agents,
    /// An obstacle, a floor or a ceiling (at any number of agents).
    Environment,
}

/// The figures, their file names (without the extension) and what they need; each draws one
/// SVG document into the string.
type Figure = fn(&mut String, &Inputs<'_>) -> Result<()>;
const FIGURES: [(&str, Needs, Figure); 6] = [
    ("fig2_topology", Needs::Samples, |s, i| topology(s, i.data, i.topologies, i.thin)),
    // Above PLOT_MAX_AGENTS agents, the closest pair and the nearest-neighbour distribution.
    ("fig3_distances", Needs::Samples, |s, i| match i.data.p.is_empty() {
        true => closest_pair(s, i.data, i.marks, i.thin),
        false => distances(s, i.data, i.marks, i.thin),
    }),
    ("fig4_trajectories", Needs::Agents, |s, i| trajectories::draw(s, i.data, &i.marks.shapes, i.thin).map(|_| ())),
    // Above PLOT_MAX_AGENTS agents, percentiles over agents.
    ("fig5_tracking_error", Needs::Samples, |s, i| match i.data.p.is_empty() {
        true => error_percentiles(s, i.data, i.thin),
        false => tracking_error(s, i.data, i.thin),
    }),
    ("fig6_actual_vs_reference", Needs::Agents, |s, i| axes(s, i.data, i.thin)),
    ("fig7_clearance", Needs::Environment, |s, i| clearance(s, i.data, i.marks, i.thin)),
];

/// The figures drawn from aggregates over agents above [`PLOT_MAX_AGENTS`] agents.
const AGGREGATES: [&str; 2] = ["fig3_distances", "fig5_tracking_error"];

/// What [`draw_all`] drew, and what it did not and why.
#[derive(Debug, Default)]
pub struct Drawn {
    /// The files written.
    pub written: Vec<PathBuf>,
    /// Their SVG documents, in the same order, whatever the files' format (report.html
    /// inlines them).
    pub svg: Vec<String>,
    /// The figures not drawn (file names).
    pub skipped: Vec<String>,
    /// Why they were not drawn, and which figures drawn show aggregates over agents instead.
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

/// Draws every figure of the run summarised by `summary`, flown in the scene of `safety`, into
/// `dir` in `format`, in parallel, each file whole or not at all; returns the files written and
/// the figures left out (per-agent figures above [`PLOT_MAX_AGENTS`] agents, where figs. 3 and
/// 5 show aggregates over agents instead). `fig7_clearance` is drawn only for a run with an
/// obstacle, a floor or a ceiling.
pub fn draw_all(
    dir: &Path,
    data: &PlotData,
    topology_names: &[String],
    summary: &RunSummary,
    safety: &SafetySettings,
    format: Format,
) -> Result<Drawn> {
    draw_all_with(dir, data, topology_names, &Extremes::of(summary, safety), true, format)
}

/// [`draw_all`] with the summary's extremes, with or without dropping repeated pixels (`thin`).
fn draw_all_with(
    dir: &Path,
    data: &PlotData,
    names: &[String],
    marks: &Extremes,
    thin: bool,
    format: Format,
) -> Result<Drawn> {
    let file = |stem: &str| format!("{stem}.{}", format.extension());
    let applies = |need: Needs| need != Needs::Environment || !marks.environment.is_empty();
    let all = FIGURES.iter().filter(|f| applies(f.1));
    if data.t.is_empty() {
        let skipped = all.map(|f| file(f.0)).collect();
        return Ok(Drawn { written: Vec::new(), svg: Vec::new(), skipped, why: "the run recorded no samples".into() });
    }
    // Too many agents for per-agent figures: figs. 3 and 5 become aggregates over agents.
    let per_agent = !data.p.is_empty();
    let (figures, skipped): (Vec<_>, Vec<_>) = all.partition(|f| per_agent || f.1 != Needs::Agents);
    let skipped: Vec<String> = skipped.into_iter().map(|f: &(&str, Needs, Figure)| file(f.0)).collect();
    let why = match skipped.is_empty() {
        true => String::new(),
        false => format!(
            "per-agent figures are drawn for at most {PLOT_MAX_AGENTS} agents; this run has {}; \
             aggregates over agents instead: {} (the closest pair, and each agent's distance to its \
             nearest neighbour: min, p5, median, p95, max), {} (tracking error: median, p95, max)",
            data.agents,
            file(AGGREGATES[0]),
            file(AGGREGATES[1]),
        ),
    };
    let inputs = Inputs { data, topologies: names, marks, thin };
    let written = std::thread::scope(|s| {
        let jobs: Vec<_> = figures
            .iter()
            .map(|&&(name, _, draw)| {
                let path = dir.join(file(name));
                let inputs = &inputs;
                s.spawn(move || {
                    let mut svg = String::new();
                    draw(&mut svg, inputs).with_context(|| format!("cannot draw {}", path.display()))?;
                    write_figure(&path, svg.clone(), format)?;
                    Ok((path, svg))
                })
            })
            .collect();
        // Join every figure before reporting the first error.
        let done: Vec<_> = jobs.into_iter().map(|j| j.join()).collect();
        done.into_iter()
            .zip(&figures)
            .map(|(r, (name, _, _))| r.unwrap_or_else(|_| Err(anyhow!("plotting {name}: drawing panicked"))))
            .collect::<Result<Vec<(PathBuf, String)>>>()
    })?;
    let (written, svg) = written.into_iter().unzip();
    Ok(Drawn { written, svg, skipped, why })
}

/// Writes the SVG document `svg` to `path` in `format`, whole or not at all.
fn write_figure(path: &Path, svg: String, format: Format) -> Result<()> {
    let bytes = render::encode(svg, format).with_context(|| format!("cannot draw {}", path.display()))?;
    skein_cli::atomic::write(path, bytes)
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
        .y_label_area_size(90)
        .build_cartesian_2d(t_range(data), 0i32..m + 1)
        .map_err(err)?;
    let labels = names.to_vec();
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("topology σ(t)")
        .axis_desc_style(("sans-serif", 16))
        .label_style(("sans-serif", 14))
        .bold_line_style(GRID_LINE)
        .light_line_style(TRANSPARENT)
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

/// Pairs up to which fig. 3 gives every pair its own colour and legend entry (five agents);
/// beyond, every pair is drawn in grey under the closest pair and the smallest over pairs.
const PAIRS_IN_COLOUR: usize = 10;
/// Light grey, for the many pairs of a larger swarm.
const PAIR_GREY: RGBColor = RGBColor(185, 185, 185);
/// The width (px) of a legend column to the right of a chart.
const LEGEND_COLUMN_PX: u32 = 270;

/// Fig. 3: every pairwise distance with the D_s line, the infeasible steps and the run's
/// closest approach as the summary reports it; the legend in a column to the right. Up to
/// [`PAIRS_IN_COLOUR`] pairs each has its colour; beyond, the pairs are grey, with the pair of
/// the closest approach in colour and, in black, the smallest distance over pairs at each
/// sample (the smallest over each sample's interval, of each step's closest approach: over its
/// hold when the run is measured between samples). The pairs' own curves are their distances
/// at the recorded samples; a closest approach between samples is marked where the summary
/// puts it, and its note says so.
fn distances(svg: &mut String, data: &PlotData, marks: &Extremes, thin: bool) -> Result<()> {
    let ds = marks.safety_distance_m;
    let n = data.p[0].len();
    let pairs: Vec<(usize, usize)> = (0..n).flat_map(|i| ((i + 1)..n).map(move |j| (i, j))).collect();
    let coloured = pairs.len() <= PAIRS_IN_COLOUR;
    let dist = |k: usize, i: usize, j: usize| (data.p[k][i] - data.p[k][j]).norm();
    let mut hi: f64 = ds;
    for k in 0..data.t.len() {
        for &(i, j) in &pairs {
            let d = dist(k, i, j);
            if d.is_finite() {
                hi = hi.max(d);
            }
        }
    }
    let hi = hi * 1.05;
    let closest = marks.closest.filter(|c| c.1[0] >= 1 && c.1[1] <= n);
    let highlight = closest.map(|c| (c.1[0] - 1, c.1[1] - 1));
    let mut legend: Vec<(String, Swatch)> = vec![(format!("D_s = {ds} m"), Swatch::Dashed(BLACK))];
    let (w, h) = (900 + LEGEND_COLUMN_PX, 520);
    let root = SVGBackend::with_string(svg, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let caption = match coloured {
        true => "Pairwise distances ‖p_i − p_j‖".to_string(),
        false => format!("Pairwise distances ‖p_i − p_j‖ of the {} pairs of {n} agents", pairs.len()),
    };
    let mut chart = ChartBuilder::on(&left)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range(data), 0.0..hi)
        .map_err(err)?;
    mesh(&mut chart, "distance (m)")?;
    draw_infeasible(&mut chart, data, 0.0, hi, false)?;
    let series =
        |i: usize, j: usize| (0..data.t.len()).map(move |k| (data.t[k], dist(k, i, j))).filter(|p| p.1.is_finite());
    for (c, &(i, j)) in pairs.iter().enumerate() {
        let spec = chart.as_coord_spec();
        let pts = distinct_pixels(thin, |p| spec.translate(p), series(i, j));
        if coloured {
            let col = colour(c);
            chart.draw_series(LineSeries::new(pts, col.stroke_width(2))).map_err(err)?;
            legend.push((format!("UAVs {}–{}", i + 1, j + 1), Swatch::Line(col)));
        } else if Some((i, j)) != highlight {
            chart.draw_series(LineSeries::new(pts, PAIR_GREY.stroke_width(1))).map_err(err)?;
        }
    }
    if !coloured {
        legend.push((format!("each of the {} pairs", pairs.len()), Swatch::Line(PAIR_GREY)));
        let spec = chart.as_coord_spec().clone();
        let points = data.t.iter().zip(&data.closest).filter(|(_, d)| d.is_finite()).map(|(&t, &d)| (t, d));
        let pts = distinct_pixels(thin, |p| spec.translate(p), points);
        chart.draw_series(LineSeries::new(pts, BLACK.stroke_width(1))).map_err(err)?;
        legend.push((marks.over("smallest over pairs"), Swatch::Line(BLACK)));
        if let Some((i, j)) = highlight {
            let pts = distinct_pixels(thin, |p| spec.translate(p), series(i, j));
            chart.draw_series(LineSeries::new(pts, CLOSEST.stroke_width(2))).map_err(err)?;
            legend.push((format!("UAVs {}–{} (closest approach)", i + 1, j + 1), Swatch::Line(CLOSEST)));
        }
    }
    let t = t_range(data);
    chart
        .draw_series(DashedLineSeries::new(vec![(t.start, ds), (t.end, ds)], 8, 5, BLACK.stroke_width(2)))
        .map_err(err)?;
    if data.infeasible.contains(&true) {
        legend.push((INFEASIBLE_LABEL.into(), Swatch::Band(INFEASIBLE)));
    }
    if let Some((d, [i, j], at)) = closest {
        let recorded = data.closest.iter().copied().fold(f64::INFINITY, f64::min);
        let note = between_samples(recorded, d, marks.closest_sampled, distance_at_samples);
        let text = format!("closest {d:.4} m: UAVs {i} and {j} at t = {} s{note}", marks.time(at));
        let col = if coloured { colour(pairs.iter().position(|&p| p == (i - 1, j - 1)).unwrap_or(0)) } else { CLOSEST };
        annotate(&mut chart, data, vec![Note { at: (at, d), text, col }])?;
    }
    draw_legend_column(&side, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The colour of the closest pair among grey pairs.
const CLOSEST: RGBColor = RGBColor(214, 39, 40);

/// The grid, ticks and axis names of a time chart, in the figures' sizes.
fn mesh(chart: &mut Chart2d<'_, '_>, y: &str) -> Result<()> {
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y)
        .axis_desc_style(("sans-serif", 16))
        .label_style(("sans-serif", 14))
        .bold_line_style(GRID_LINE)
        .light_line_style(TRANSPARENT)
        .draw()
        .map_err(err)
}

/// The grid of the time charts: light, under the data.
const GRID_LINE: RGBColor = RGBColor(225, 225, 225);

type Chart2d<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Grey, for the time spans with an infeasible QP.
const INFEASIBLE: RGBAColor = RGBAColor(90, 90, 90, 0.25);
/// Pale red, for the region inside a keep-out set.
const INSIDE: RGBAColor = RGBAColor(214, 39, 40, 0.08);
const INFEASIBLE_LABEL: &str = "infeasible QP (relaxed)";

/// The time spans [t_a, t_b] of consecutive samples whose interval had an infeasible (or
/// failed) QP; a sample stands for the time up to the next sample's.
fn infeasible_spans(data: &PlotData) -> Vec<(f64, f64)> {
    let (t, flag) = (&data.t, &data.infeasible);
    let n = t.len().min(flag.len());
    let mut spans = Vec::new();
    let mut k = 0;
    while k < n {
        if !flag[k] {
            k += 1;
            continue;
        }
        let start = t[k];
        while k < n && flag[k] {
            k += 1;
        }
        spans.push((start, if k < t.len() { t[k] } else { t[t.len() - 1] }));
    }
    spans
}

/// Shades, full height from `lo` to `hi`, the time spans where a QP was infeasible (at least
/// 2 px wide, so that a single step shows); with a plotters legend entry when `label` is set
/// and there are any.
fn draw_infeasible(chart: &mut Chart2d<'_, '_>, data: &PlotData, lo: f64, hi: f64, label: bool) -> Result<()> {
    let spans = infeasible_spans(data);
    if spans.is_empty() {
        return Ok(());
    }
    let t = t_range(data);
    let px = chart.plotting_area().dim_in_pixel().0.max(1) as f64;
    let min_width = 2.0 * (t.end - t.start) / px;
    let style = INFEASIBLE.filled();
    let bands = spans.into_iter().map(move |(a, b)| {
        let b = b.max(a + min_width).min(t.end);
        Rectangle::new([((b - min_width).min(a), lo), (b, hi)], style)
    });
    let drawn = chart.draw_series(bands).map_err(err)?;
    if label {
        drawn.label(INFEASIBLE_LABEL).legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], style));
    }
    Ok(())
}

/// What a legend entry below a chart shows beside its text.
enum Swatch {
    Line(RGBColor),
    Dashed(RGBColor),
    Band(RGBAColor),
    /// A disc: fill and outline.
    Disc(RGBAColor, RGBColor),
    /// A start marker (a filled dot) and an end marker (an open square).
    Start,
    End,
}

/// Entries per legend row below a chart, and the height of a row (px).
const LEGEND_COLUMNS: usize = 2;
const LEGEND_ROW_PX: u32 = 20;

/// The height (px) of a legend of `entries` entries below a chart.
fn legend_height(entries: usize) -> u32 {
    LEGEND_ROW_PX * entries.div_ceil(LEGEND_COLUMNS) as u32 + 16
}

/// Draws one legend entry with its swatch's left end at (x, y) (the row's middle).
fn draw_entry(area: &Area<'_>, x: i32, y: i32, label: &str, swatch: &Swatch) -> Result<()> {
    let font = TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    match swatch {
        Swatch::Line(c) => area.draw(&PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(2))),
        Swatch::Dashed(c) => {
            area.draw(&PathElement::new(vec![(x, y), (x + 9, y)], c.stroke_width(2))).map_err(err)?;
            area.draw(&PathElement::new(vec![(x + 15, y), (x + 24, y)], c.stroke_width(2)))
        }
        Swatch::Band(c) => area.draw(&Rectangle::new([(x, y - 7), (x + 24, y + 7)], c.filled())),
        Swatch::Disc(fill, edge) => {
            area.draw(&Circle::new((x + 12, y), 7, fill.filled())).map_err(err)?;
            area.draw(&Circle::new((x + 12, y), 7, edge.stroke_width(1)))
        }
        Swatch::Start => {
            area.draw(&Circle::new((x + 12, y), 5, RGBColor(90, 90, 90).filled())).map_err(err)?;
            area.draw(&Circle::new((x + 12, y), 5, BLACK.stroke_width(1)))
        }
        Swatch::End => {
            area.draw(&Rectangle::new([(x + 7, y - 5), (x + 17, y + 5)], RGBColor(90, 90, 90).stroke_width(2)))
        }
    }
    .map_err(err)?;
    area.draw(&Text::new(label.to_string(), (x + 32, y), font)).map_err(err)?;
    Ok(())
}

/// Draws a legend into `area` (below the chart, so that it never covers data): two columns,
/// row by row.
fn draw_legend(area: &Area<'_>, entries: &[(String, Swatch)]) -> Result<()> {
    let column_px = (area.dim_in_pixel().0 as i32 - 80) / LEGEND_COLUMNS as i32;
    for (k, (label, swatch)) in entries.iter().enumerate() {
        let x = 70 + column_px * (k % LEGEND_COLUMNS) as i32;
        let y = 8 + (LEGEND_ROW_PX as i32) * (k / LEGEND_COLUMNS) as i32 + LEGEND_ROW_PX as i32 / 2;
        draw_entry(area, x, y, label, swatch)?;
    }
    Ok(())
}

/// Draws a legend into `area` (a column right of the chart, so that it never covers data): one
/// entry a row from the top, under a thin frame.
fn draw_legend_column(area: &Area<'_>, entries: &[(String, Swatch)]) -> Result<()> {
    let top = 48;
    let rows = entries.len() as i32;
    let (w, _) = area.dim_in_pixel();
    let frame = [(4, top - 6), (w as i32 - 8, top + rows * LEGEND_ROW_PX as i32 + 6)];
    area.draw(&Rectangle::new(frame, RGBColor(160, 160, 160).stroke_width(1))).map_err(err)?;
    for (k, (label, swatch)) in entries.iter().enumerate() {
        let y = top + (LEGEND_ROW_PX as i32) * k as i32 + LEGEND_ROW_PX as i32 / 2;
        draw_entry(area, 14, y, label, swatch)?;
    }
    Ok(())
}

/// A point to mark with a dot of its colour and a note beside it.
struct Note {
    at: (f64, f64),
    text: String,
    col: RGBColor,
}

/// Pixel rows between stacked notes, and a generous width per character of 14 px text.
const NOTE_ROW_PX: i32 = 17;
const NOTE_CHAR_PX: i32 = 8;

/// Marks each note's point with a dot and writes its text below it: to the right of points
/// in the left half of the time axis, to the left otherwise. A note that would overlap one
/// already written moves down a row, with a leader line to its dot.
fn annotate(chart: &mut Chart2d<'_, '_>, data: &PlotData, notes: Vec<Note>) -> Result<()> {
    let t = t_range(data);
    let mut placed: Vec<(i32, i32, i32)> = Vec::new(); // (left, right, top) in pixels
    for note in notes {
        let right = note.at.0 < 0.5 * (t.start + t.end);
        let (x, y) = chart.backend_coord(&note.at);
        let width = NOTE_CHAR_PX * note.text.chars().count() as i32;
        let (dx, h) = if right { (8, HPos::Left) } else { (-8, HPos::Right) };
        let (left, right_px) = if right { (x + dx, x + dx + width) } else { (x + dx - width, x + dx) };
        // Below the point, or above it when the point is too near the bottom (the ticks).
        let bottom = chart.plotting_area().get_pixel_range().1.end;
        let step = if y + 7 + 2 * NOTE_ROW_PX > bottom { -NOTE_ROW_PX } else { NOTE_ROW_PX };
        let mut dy = if step < 0 { -7 - NOTE_ROW_PX } else { 7 };
        while placed.iter().any(|&(l, r, top)| left < r && l < right_px && (y + dy - top).abs() < NOTE_ROW_PX) {
            dy += step;
        }
        placed.push((left, right_px, y + dy));
        let font = TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(h, VPos::Top));
        let leader = PathElement::new(vec![(0, 0), (dx, dy)], note.col.stroke_width(1));
        chart
            .draw_series(std::iter::once(
                EmptyElement::at(note.at)
                    + leader
                    + Circle::new((0, 0), 5, note.col.filled())
                    + Circle::new((0, 0), 5, BLACK.stroke_width(1))
                    + Text::new(note.text, (dx, dy), font),
            ))
            .map_err(err)?;
    }
    Ok(())
}

/// " (between samples; <the samples' extreme>)" when the summary's extreme `exact` lies
/// inside a hold, below the smallest value at the samples `sampled` (said by `shown`, and left
/// out when it reads as the extreme itself); else " (between recorded samples)" when it lies
/// below every recorded value (a run recording every k-th step); else nothing.
fn between_samples(recorded: f64, exact: f64, sampled: Option<f64>, shown: impl Fn(f64) -> String) -> String {
    match sampled {
        Some(s) if s > exact + 1e-9 => match (shown(s), shown(exact)) {
            (a, b) if a == b => " (between samples)".into(),
            (a, _) => format!(" (between samples; {a})"),
        },
        _ if recorded > exact + 1e-9 => " (between recorded samples)".into(),
        _ => String::new(),
    }
}

/// A distance at the samples, for [`between_samples`].
fn distance_at_samples(d: f64) -> String {
    format!("{d:.4} m at the samples")
}

/// A clearance at the samples, for [`between_samples`] of a breach.
fn depth_at_samples(c: f64) -> String {
    if c < 0.0 {
        format!("{:.4} m inside at the samples", -c)
    } else {
        "outside at every sample".into()
    }
}

/// A time of a summary's (s), as the terminal summary gives it: to 0.1 ms when the run was
/// measured between samples (`continuous`), else to 0.01 s.
fn time_text(continuous: bool, t: f64) -> String {
    if continuous {
        format!("{t:.4}")
    } else {
        format!("{t:.2}")
    }
}

impl Extremes {
    fn time(&self, t: f64) -> String {
        time_text(self.continuous, t)
    }

    /// A curve's label, saying when its values are minima over each step's hold.
    fn over(&self, label: &str) -> String {
        if self.continuous {
            format!("{label} (between samples too)")
        } else {
            label.to_string()
        }
    }
}

/// Pale blue bands of a distribution over agents: min–max and p5–p95.
const SPREAD_OUTER: RGBAColor = RGBAColor(31, 119, 180, 0.12);
const SPREAD_INNER: RGBAColor = RGBAColor(31, 119, 180, 0.30);

/// Draws the bands min–max and p5–p95 of `spread` over time (samples with a finite spread).
fn draw_spread(
    chart: &mut Chart2d<'_, '_>,
    data: &PlotData,
    spread: &[crate::record::Spread],
    thin: bool,
) -> Result<()> {
    let spec = chart.as_coord_spec().clone();
    let finite = || data.t.iter().zip(spread).filter(|(_, s)| s.iter().all(|v| v.is_finite()));
    for (col, a, b) in [(SPREAD_OUTER, 0, 4), (SPREAD_INNER, 1, 3)] {
        let upper = distinct_pixels(thin, |p| spec.translate(p), finite().map(|(&t, s)| (t, s[b])));
        let lower = distinct_pixels(thin, |p| spec.translate(p), finite().map(|(&t, s)| (t, s[a])));
        if upper.is_empty() {
            continue;
        }
        let band: Vec<(f64, f64)> = upper.into_iter().chain(lower.into_iter().rev()).collect();
        chart.draw_series(std::iter::once(Polygon::new(band, col.filled()))).map_err(err)?;
    }
    Ok(())
}

/// Fig. 3 above [`PLOT_MAX_AGENTS`] agents: the distribution over agents of each agent's
/// distance to its nearest neighbour at every sample (min–max and p5–p95 bands, the median),
/// the closest pair's distance at every sample (the smallest over each sample's interval, of
/// each step's closest approach: over its hold when the run is measured between samples), the
/// D_s line, the infeasible steps and the run's closest approach.
fn closest_pair(svg: &mut String, data: &PlotData, marks: &Extremes, thin: bool) -> Result<()> {
    let ds = marks.safety_distance_m;
    let finite = || data.closest.iter().copied().filter(|d| d.is_finite());
    let recorded = finite().fold(f64::INFINITY, f64::min);
    // Everything drawn is in view, the loneliest agents (max) included.
    let spread_hi = data.nearest.iter().map(|s| s[4]).filter(|v| v.is_finite()).fold(0.0, f64::max);
    let hi = finite().fold(ds, f64::max).max(spread_hi) * 1.05;
    let col = colour(0);
    let median = RGBColor(23, 60, 120);
    let mut legend = vec![
        (format!("D_s = {ds} m"), Swatch::Dashed(BLACK)),
        (marks.over("closest pair"), Swatch::Line(CLOSEST)),
        ("nearest neighbour: median".into(), Swatch::Line(median)),
        ("nearest neighbour: p5–p95".into(), Swatch::Band(SPREAD_INNER)),
        ("nearest neighbour: min–max".into(), Swatch::Band(SPREAD_OUTER)),
    ];
    if data.infeasible.contains(&true) {
        legend.push((INFEASIBLE_LABEL.into(), Swatch::Band(INFEASIBLE)));
    }
    let root = SVGBackend::with_string(svg, (900 + LEGEND_COLUMN_PX, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let caption = format!("Closest pair of {} agents: min over i < j of ‖p_i − p_j‖", data.agents);
    let mut chart = ChartBuilder::on(&left)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range(data), 0.0..hi)
        .map_err(err)?;
    mesh(&mut chart, "distance (m)")?;
    draw_infeasible(&mut chart, data, 0.0, hi, false)?;
    draw_spread(&mut chart, data, &data.nearest, thin)?;
    let t = t_range(data);
    chart
        .draw_series(DashedLineSeries::new(vec![(t.start, ds), (t.end, ds)], 8, 5, BLACK.stroke_width(2)))
        .map_err(err)?;
    let spec = chart.as_coord_spec().clone();
    let mid = data.t.iter().zip(&data.nearest).filter(|(_, s)| s[2].is_finite()).map(|(&t, s)| (t, s[2]));
    let pts = distinct_pixels(thin, |p| spec.translate(p), mid);
    chart.draw_series(LineSeries::new(pts, median.stroke_width(2))).map_err(err)?;
    let points = data.t.iter().zip(&data.closest).filter(|(_, d)| d.is_finite()).map(|(&t, &d)| (t, d));
    let pts = distinct_pixels(thin, |p| spec.translate(p), points);
    chart.draw_series(LineSeries::new(pts, CLOSEST.stroke_width(2))).map_err(err)?;
    if let Some((d, [i, j], at)) = marks.closest {
        let note = between_samples(recorded, d, marks.closest_sampled, distance_at_samples);
        let text = format!("closest {d:.4} m: UAVs {i} and {j} at t = {} s{note}", marks.time(at));
        annotate(&mut chart, data, vec![Note { at: (at, d), text, col: CLOSEST }])?;
    }
    let _ = col;
    draw_legend_column(&side, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}

/// "Clearance to the obstacles and the floor: smallest over the 4 agents", naming what the
/// run has.
fn clearance_caption(env: &[EnvironmentReport], agents: usize) -> String {
    use skein::safety::Constraint as C;
    let obstacles = env.iter().filter(|e| matches!(e.constraint, C::Obstacle { .. })).count();
    let mut what = Vec::new();
    match obstacles {
        0 => {}
        1 => what.push("the obstacle"),
        _ => what.push("the obstacles"),
    }
    for (c, name) in [(C::Floor, "the floor"), (C::Ceiling, "the ceiling")] {
        if env.iter().any(|e| e.constraint == c) {
            what.push(name);
        }
    }
    let what = match what.split_last() {
        Some((last, [])) => last.to_string(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => "nothing".into(),
    };
    let over = match agents {
        1 => "the agent".to_string(),
        n => format!("the {n} agents"),
    };
    format!("Clearance to {what}: smallest over {over}")
}

/// Fig. 7: per obstacle, floor and ceiling, the smallest clearance over the agents at every
/// sample (the smallest over each sample's interval, of each step's smallest: over its hold
/// when the run is measured between samples), with the keep-out boundary, the part
/// inside shaded, each breach's deepest point (from the summary) and the infeasible steps.
fn clearance(svg: &mut String, data: &PlotData, marks: &Extremes, thin: bool) -> Result<()> {
    let env = &marks.environment;
    let series = |k: usize| data.clearance.get(k).map_or(&[][..], |v| &v[..]);
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for (k, e) in env.iter().enumerate() {
        for &c in series(k).iter().filter(|c| c.is_finite()) {
            lo = lo.min(c);
            hi = hi.max(c);
        }
        if let Some(c) = e.min_clearance_m {
            lo = lo.min(c);
        }
    }
    // Room below the deepest point for the notes, and a strip of the inside even without one.
    let breaches = env.iter().filter(|e| e.breach_steps > 0).count();
    let span = (hi - lo).max(1e-3);
    let (lo, hi) = (lo - (0.15 + 0.05 * breaches.saturating_sub(1).min(6) as f64) * span, hi + 0.05 * span);
    let mut legend = vec![
        ("keep-out boundary (clearance 0)".to_string(), Swatch::Line(BLACK)),
        ("inside the keep-out set".into(), Swatch::Band(INSIDE)),
    ];
    if data.infeasible.contains(&true) {
        legend.push((INFEASIBLE_LABEL.into(), Swatch::Band(INFEASIBLE)));
    }
    for (k, e) in env.iter().enumerate() {
        let name = e.constraint.to_string();
        let label = match e.min_clearance_m {
            Some(_) if e.breach_steps > 0 => format!("{name}: {:.4} m inside", e.max_depth_m),
            Some(c) => format!("{name}: min {c:.4} m"),
            None => name,
        };
        legend.push((label, Swatch::Line(colour(k))));
    }
    let root = SVGBackend::with_string(svg, (900, 500 + legend_height(legend.len()))).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(500);
    let mut chart = ChartBuilder::on(&top)
        .caption(clearance_caption(env, data.agents), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(t_range(data), lo..hi)
        .map_err(err)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("clearance (m), negative inside").draw().map_err(err)?;
    let t = t_range(data);
    chart.draw_series(std::iter::once(Rectangle::new([(t.start, lo), (t.end, 0.0)], INSIDE.filled()))).map_err(err)?;
    draw_infeasible(&mut chart, data, lo, hi, false)?;
    chart.draw_series(LineSeries::new(vec![(t.start, 0.0), (t.end, 0.0)], BLACK.stroke_width(2))).map_err(err)?;
    for k in 0..env.len() {
        let col = colour(k);
        let points = || data.t.iter().zip(series(k)).filter(|(_, c)| c.is_finite()).map(|(&t, &c)| (t, c));
        let spec = chart.as_coord_spec();
        let line = distinct_pixels(thin, |p| spec.translate(p), points());
        // The area between the line and zero where it is below: a polygon closed along zero.
        let below = points().any(|(_, c)| c < 0.0).then(|| {
            let mut v = distinct_pixels(thin, |p| spec.translate(p), points().map(|(t, c)| (t, c.min(0.0))));
            let (first, last) = (v[0].0, v[v.len() - 1].0);
            v.extend([(last, 0.0), (first, 0.0)]);
            v
        });
        if let Some(below) = below {
            chart.draw_series(std::iter::once(Polygon::new(below, col.mix(0.35).filled()))).map_err(err)?;
        }
        chart.draw_series(LineSeries::new(line, col.stroke_width(2))).map_err(err)?;
    }
    let mut notes = Vec::new();
    for (k, e) in env.iter().enumerate() {
        if let (Some(c), true) = (e.min_clearance_m, e.breach_steps > 0) {
            let recorded = series(k).iter().copied().fold(f64::INFINITY, f64::min);
            let sampled = e.min_clearance_sampled_m.filter(|_| marks.continuous);
            let text = format!(
                "breach: {:.4} m inside (UAV {} at t = {} s){}",
                e.max_depth_m,
                e.agent,
                marks.time(e.time_s),
                between_samples(recorded, c, sampled, depth_at_samples)
            );
            notes.push(Note { at: (e.time_s, c), text, col: colour(k) });
        }
    }
    // The deepest first, so that it keeps its place next to its dot.
    notes.sort_by(|a, b| a.at.1.total_cmp(&b.at.1));
    annotate(&mut chart, data, notes)?;
    draw_legend(&bottom, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 5: tracking error ‖p_i − r_ip‖ per agent, the legend right of the chart.
fn tracking_error(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let e = |k: usize, i: usize| (data.p[k][i] - data.r[k][i]).norm();
    let hi = (0..data.t.len()).flat_map(|k| (0..n).map(move |i| (k, i))).map(|(k, i)| e(k, i)).fold(0.0, f64::max);
    let root = SVGBackend::with_string(svg, (900 + LEGEND_COLUMN_PX, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let mut chart = ChartBuilder::on(&left)
        .caption("Tracking error ‖p_i − r_ip‖", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range(data), 0.0..(hi * 1.05).max(1e-3))
        .map_err(err)?;
    mesh(&mut chart, "error (m)")?;
    for i in 0..n {
        let col = colour(i);
        let spec = chart.as_coord_spec();
        let pts = (0..data.t.len()).map(|k| (data.t[k], e(k, i))).filter(|p| p.1.is_finite());
        let pts = distinct_pixels(thin, |p| spec.translate(p), pts);
        chart.draw_series(LineSeries::new(pts, col.stroke_width(2))).map_err(err)?;
    }
    draw_legend_column(&side, &agent_legend(n))?;
    root.present().map_err(err)?;
    Ok(())
}

/// One legend entry per agent up to 20, else one for all.
fn agent_legend(n: usize) -> Vec<(String, Swatch)> {
    match n {
        0..=20 => (0..n).map(|i| (format!("UAV {}", i + 1), Swatch::Line(colour(i)))).collect(),
        _ => vec![(format!("UAVs 1–{n}, a colour each"), Swatch::Line(colour(0)))],
    }
}

/// Fig. 5 above [`PLOT_MAX_AGENTS`] agents: the tracking error over agents at every sample —
/// its median and p95 at the sample and its largest over each sample's interval — with the
/// min–max and p5–p95 bands.
fn error_percentiles(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let hi = data.error_max.iter().copied().filter(|v| v.is_finite()).fold(0.0, f64::max);
    let root = SVGBackend::with_string(svg, (900 + LEGEND_COLUMN_PX, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let caption = format!("Tracking error ‖p_i − r_ip‖ over {} agents", data.agents);
    let mut chart = ChartBuilder::on(&left)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range(data), 0.0..(hi * 1.05).max(1e-3))
        .map_err(err)?;
    mesh(&mut chart, "error (m)")?;
    draw_spread(&mut chart, data, &data.error, thin)?;
    let (median, p95) = (RGBColor(23, 60, 120), colour(1));
    let spec = chart.as_coord_spec().clone();
    for (k, col) in [(2, median), (3, p95)] {
        let pts = data.t.iter().zip(&data.error).filter(|(_, s)| s[k].is_finite()).map(|(&t, s)| (t, s[k]));
        let pts = distinct_pixels(thin, |p| spec.translate(p), pts);
        chart.draw_series(LineSeries::new(pts, col.stroke_width(2))).map_err(err)?;
    }
    let pts = data.t.iter().zip(&data.error_max).filter(|(_, v)| v.is_finite()).map(|(&t, &v)| (t, v));
    let pts = distinct_pixels(thin, |p| spec.translate(p), pts);
    chart.draw_series(LineSeries::new(pts, CLOSEST.stroke_width(1))).map_err(err)?;
    let legend = vec![
        ("max (over each interval)".to_string(), Swatch::Line(CLOSEST)),
        ("p95".into(), Swatch::Line(p95)),
        ("median".into(), Swatch::Line(median)),
        ("p5–p95".into(), Swatch::Band(SPREAD_INNER)),
        ("min–max".into(), Swatch::Band(SPREAD_OUTER)),
    ];
    draw_legend_column(&side, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 6: actual (solid) vs reference (dashed) per axis, the agents' legend on the right.
fn axes(svg: &mut String, data: &PlotData, thin: bool) -> Result<()> {
    let n = data.p[0].len();
    let root = SVGBackend::with_string(svg, (900 + LEGEND_COLUMN_PX, 960)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled("Actual (solid) and reference (dashed) positions", ("sans-serif", 20)).map_err(err)?;
    let (left, side) = root.split_horizontally(900);
    let panels = left.split_evenly((3, 1));
    let pick: [fn(&Vec3) -> f64; 3] = [|v| v.x, |v| v.y, |v| v.z];
    for (ax, (area, get)) in panels.iter().zip(pick).enumerate() {
        axis_panel(area, data, n, ["x", "y", "z"][ax], get, thin, ax == 2)?;
    }
    let mut legend = agent_legend(n);
    legend.push(("actual".into(), Swatch::Line(RGBColor(90, 90, 90))));
    legend.push(("reference".into(), Swatch::Dashed(RGBColor(90, 90, 90))));
    draw_legend_column(&side, &legend)?;
    root.present().map_err(err)?;
    Ok(())
}

fn axis_panel(
    area: &Area<'_>,
    data: &PlotData,
    n: usize,
    name: &str,
    get: fn(&Vec3) -> f64,
    thin: bool,
    last: bool,
) -> Result<()> {
    let (lo, hi) = range(data.p.iter().chain(&data.r).flat_map(|v| v.iter().map(get)));
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .margin_right(16)
        .x_label_area_size(if last { 45 } else { 25 })
        .y_label_area_size(75)
        .build_cartesian_2d(t_range(data), lo..hi)
        .map_err(err)?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(format!("{name} (m)"))
        .axis_desc_style(("sans-serif", 16))
        .label_style(("sans-serif", 14))
        .y_labels(6)
        .bold_line_style(GRID_LINE)
        .light_line_style(TRANSPARENT);
    if last {
        mesh.x_desc("t (s)");
    }
    mesh.draw().map_err(err)?;
    for i in 0..n {
        let col = colour(i);
        let spec = chart.as_coord_spec();
        // Dashes are laid out along the pixel path, which skips zero-length steps: unchanged.
        let refs = (0..data.t.len()).map(|k| (data.t[k], get(&data.r[k][i]))).filter(|p| p.1.is_finite());
        let path = (0..data.t.len()).map(|k| (data.t[k], get(&data.p[k][i]))).filter(|p| p.1.is_finite());
        let refs = distinct_pixels(thin, |p| spec.translate(p), refs);
        let path = distinct_pixels(thin, |p| spec.translate(p), path);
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
            d.closest.push(skein::sim::min_pair_distance(&p).unwrap().0);
            // An obstacle entered around t = 20 s (1 m deep at sample 1000), and a floor at z = 0.
            let obstacle = 3.0 - 4.0 * (-((t - 20.0) / 3.0).powi(2)).exp();
            d.clearance.resize(2, Vec::new());
            d.clearance[0].push(obstacle);
            d.clearance[1].push(p.iter().map(|q| q.z).fold(f64::INFINITY, f64::min));
            d.infeasible.push((990..1010).contains(&k) || k == 2000);
            let mut nn: Vec<f64> = (0..5)
                .map(|i| (0..5).filter(|&j| j != i).map(|j| (p[i] - p[j]).norm()).fold(f64::INFINITY, f64::min))
                .collect();
            d.nearest.push(crate::record::spread(&mut nn));
            let mut e: Vec<f64> = p.iter().zip(&r).map(|(a, b)| (a - b).norm()).collect();
            d.error_max.push(e.iter().copied().fold(0.0, f64::max));
            d.error.push(crate::record::spread(&mut e));
            d.p.push(p);
            d.r.push(r);
        }
        d.agents = 5;
        d
    }

    /// The summary's extremes for [`data`]: the obstacle's breach and the floor's clearance.
    fn marks(data: &PlotData) -> Extremes {
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let report = |constraint, c: f64, k: usize, breach_steps| EnvironmentReport {
            constraint,
            min_clearance_m: Some(c),
            agent: 3,
            time_s: data.t[k],
            min_clearance_sampled_m: Some(c),
            max_depth_m: (-c).max(0.0),
            breach_steps,
            episodes: Vec::new(),
            episode_count: breach_steps.min(1) as usize,
        };
        use skein::safety::Constraint as C;
        Extremes {
            safety_distance_m: 2.0,
            closest: Some((min(&data.closest), [1, 2], data.t[1234])),
            closest_sampled: None,
            continuous: false,
            environment: vec![
                report(C::Obstacle { index: 0 }, min(&data.clearance[0]), 1000, 120),
                report(C::Floor, min(&data.clearance[1]), 0, 0),
            ],
            shapes: vec![Shape::Sphere(Vec3::new(8.0, 0.0, 3.0), 1.0), Shape::Floor(0.0)],
        }
    }

    fn names() -> Vec<String> {
        vec!["G1".to_string(), "G2".into(), "G3".into()]
    }

    /// The text of every `<text>` element.
    fn texts(svg: &str) -> Vec<&str> {
        svg.split("<text").skip(1).map(|s| s[s.find('>').unwrap() + 1..s.find("</text>").unwrap()].trim()).collect()
    }

    fn texts_of(svg: &str) -> Vec<String> {
        texts(svg).into_iter().map(String::from).collect()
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
        let data = data();
        let (full, thin) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let a = draw_all_with(full.path(), &data, &names(), &marks(&data), false, Format::Svg).unwrap().written;
        let b = draw_all_with(thin.path(), &data, &names(), &marks(&data), true, Format::Svg).unwrap().written;
        assert_eq!(a.len(), 6);
        assert_eq!(b.len(), 6);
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
                // Fig. 4 writes its paths at a tenth of a pixel: few vertices repeat there.
                if !name.starts_with("fig4") {
                    before += x.len();
                    after += y.len();
                }
            }
        }
        assert!(after * 2 < before, "thinning drops repeated whole pixels: {before} → {after}");
    }

    /// Solid series keep no repeated vertex, and the one-sample dip of fig. 3 is drawn exactly.
    #[test]
    fn distance_dip_is_kept() {
        let data = data();
        let draw = |thin: bool| {
            let mut svg = String::new();
            distances(&mut svg, &data, &marks(&data), thin).unwrap();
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

    /// Above PLOT_MAX_AGENTS agents figs. 3 and 5 are aggregates over agents and fig. 7 is
    /// drawn as always; the per-agent figures not drawn are named, with why and which figures
    /// are aggregates.
    #[test]
    fn per_agent_figures_skipped_above_the_limit_are_named() {
        let mut data = data();
        let marks = marks(&data);
        data.p.clear();
        data.r.clear();
        data.agents = PLOT_MAX_AGENTS + 10;
        let dir = tempfile::tempdir().unwrap();
        let drawn = draw_all_with(dir.path(), &data, &names(), &marks, true, Format::Svg).unwrap();
        let written = ["fig2_topology.svg", "fig3_distances.svg", "fig5_tracking_error.svg", "fig7_clearance.svg"];
        assert_eq!(drawn.written_names(), written);
        assert_eq!(drawn.skipped, ["fig4_trajectories.svg", "fig6_actual_vs_reference.svg"]);
        let note = drawn.skipped_note().unwrap();
        assert!(note.starts_with(&format!("drew {}; not drawn: ", written.join(", "))), "{note}");
        assert!(
            note.ends_with(
                "at most 50 agents; this run has 60; aggregates over agents instead: fig3_distances.svg (the \
                 closest pair, and each agent's distance to its nearest neighbour: min, p5, median, p95, max), \
                 fig5_tracking_error.svg (tracking error: median, p95, max)"
            ),
            "{note}"
        );
        let mut files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        files.sort();
        assert_eq!(files, written);
        let fig3 = std::fs::read_to_string(dir.path().join("fig3_distances.svg")).unwrap();
        let texts = texts(&fig3);
        assert!(texts.contains(&"Closest pair of 60 agents: min over i &lt; j of ‖p_i − p_j‖"), "{texts:?}");
        assert!(texts.contains(&"closest 0.0500 m: UAVs 1 and 2 at t = 24.68 s"), "{texts:?}");
        assert!(texts.contains(&"infeasible QP (relaxed)"), "{texts:?}");
        assert!(texts.contains(&"nearest neighbour: median"), "{texts:?}");
        let fig5 = std::fs::read_to_string(dir.path().join("fig5_tracking_error.svg")).unwrap();
        for want in ["Tracking error ‖p_i − r_ip‖ over 60 agents", "median", "p95", "max (over each interval)"] {
            assert!(texts_of(&fig5).contains(&want.to_string()), "{want}");
        }
        // All six: nothing to say. Without obstacle, floor or ceiling, no fig. 7 and still nothing.
        let data = self::data();
        let drawn = draw_all_with(dir.path(), &data, &names(), &self::marks(&data), true, Format::Svg).unwrap();
        assert_eq!(drawn.written.len(), 6);
        assert!(drawn.skipped_note().is_none());
        let (bare, dir) = (Extremes { environment: Vec::new(), ..self::marks(&data) }, tempfile::tempdir().unwrap());
        let drawn = draw_all_with(dir.path(), &data, &names(), &bare, true, Format::Svg).unwrap();
        assert_eq!(drawn.written.len(), 5);
        assert!(!drawn.written_names().contains(&"fig7_clearance.svg".to_string()));
        assert!(drawn.skipped_note().is_none());
    }

    /// Fig. 7 names each constraint as the summary does, marks the deepest point of a breach
    /// with its depth, agent and time, and shades the infeasible steps: one band for samples
    /// 990–1009 and one, widened to be seen, for sample 2000.
    #[test]
    fn clearance_figure_marks_the_breach_and_the_infeasible_steps() {
        let data = data();
        let mut svg = String::new();
        clearance(&mut svg, &data, &marks(&data), true).unwrap();
        let texts = texts(&svg);
        // The floor's clearance is the lowest altitude of any agent at any sample (z = 0 floor),
        // found here from the positions themselves.
        let lowest = data.p.iter().flatten().map(|q| q.z).fold(f64::INFINITY, f64::min);
        let floor = format!("the floor: min {lowest:.4} m");
        for want in [
            "Clearance to the obstacle and the floor: smallest over the 5 agents",
            "breach: 1.0000 m inside (UAV 3 at t = 20.00 s)",
            "obstacle 1 (safety.obstacles[0]): 1.0000 m inside",
            floor.as_str(),
            "keep-out boundary (clearance 0)",
            "inside the keep-out set",
            "infeasible QP (relaxed)",
            "t (s)",
            "clearance (m), negative inside",
        ] {
            assert!(texts.contains(&want), "{want}: {texts:?}");
        }
        let bands: Vec<&str> = svg.lines().filter(|l| l.starts_with("<rect") && l.contains("#5A5A5A")).collect();
        assert_eq!(bands.len(), 3, "two bands and the legend's swatch: {bands:?}");
        let width = |l: &str| l.split("width=\"").nth(1).unwrap().split('"').next().unwrap().parse::<i32>().unwrap();
        assert!(width(bands[1]) >= 2, "one sample still shows: {}", bands[1]);
    }

    /// A summary extreme below every recorded sample (a run recording every k-th step) is
    /// drawn where the summary puts it, and said to lie between recorded samples.
    #[test]
    fn extremes_between_recorded_samples_are_said_so() {
        let data = data();
        let mut marks = marks(&data);
        marks.environment[0].min_clearance_m = Some(-1.5);
        marks.environment[0].max_depth_m = 1.5;
        marks.closest = Some((0.01, [1, 2], 24.69));
        let (mut fig3, mut fig7) = (String::new(), String::new());
        closest_pair(&mut fig3, &data, &marks, true).unwrap();
        clearance(&mut fig7, &data, &marks, true).unwrap();
        let (t3, t7) = (texts(&fig3), texts(&fig7));
        assert!(t3.contains(&"closest 0.0100 m: UAVs 1 and 2 at t = 24.69 s (between recorded samples)"), "{t3:?}");
        assert!(t7.contains(&"breach: 1.5000 m inside (UAV 3 at t = 20.00 s) (between recorded samples)"), "{t7:?}");
    }

    /// A run measured between samples: an extreme inside a hold, below the smallest value at the
    /// samples, is said to lie between samples with the samples' value beside it, its time to
    /// 0.1 ms, and the curves of step minima say what they are.
    #[test]
    fn extremes_between_samples_are_said_so() {
        let data = data();
        let mut marks = marks(&data);
        marks.continuous = true;
        marks.closest = Some((0.05, [1, 2], 24.6834));
        marks.closest_sampled = Some(0.0612);
        marks.environment[0].min_clearance_sampled_m = Some(-0.75);
        let (mut fig3, mut fig3_all, mut fig7) = (String::new(), String::new(), String::new());
        closest_pair(&mut fig3, &data, &marks, true).unwrap();
        distances(&mut fig3_all, &data, &marks, true).unwrap();
        clearance(&mut fig7, &data, &marks, true).unwrap();
        let (t3, t3a, t7) = (texts(&fig3), texts(&fig3_all), texts(&fig7));
        let note = "closest 0.0500 m: UAVs 1 and 2 at t = 24.6834 s (between samples; 0.0612 m at the samples)";
        assert!(t3.contains(&note) && t3a.contains(&note), "{t3:?} {t3a:?}");
        assert!(t3.contains(&"closest pair (between samples too)"), "{t3:?}");
        let breach =
            "breach: 1.0000 m inside (UAV 3 at t = 20.0000 s) (between samples; 0.7500 m inside at the samples)";
        assert!(t7.contains(&breach), "{t7:?}");
        // At the samples' own minimum there is nothing to say; a difference too small to read is
        // not printed; a breach between samples alone says so.
        for (sampled, note) in [(0.05, ""), (0.05 + 1e-8, " (between samples)")] {
            marks.closest_sampled = Some(sampled);
            let mut again = String::new();
            closest_pair(&mut again, &data, &marks, true).unwrap();
            let want = format!("closest 0.0500 m: UAVs 1 and 2 at t = 24.6834 s{note}");
            assert!(texts(&again).contains(&want.as_str()), "{want}: {:?}", texts(&again));
        }
        marks.environment[0].min_clearance_sampled_m = Some(0.25);
        let mut fig7 = String::new();
        clearance(&mut fig7, &data, &marks, true).unwrap();
        let breach = "breach: 1.0000 m inside (UAV 3 at t = 20.0000 s) (between samples; outside at every sample)";
        assert!(texts(&fig7).contains(&breach), "{:?}", texts(&fig7));
    }
}
