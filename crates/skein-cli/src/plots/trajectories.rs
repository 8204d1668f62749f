//! Fig. 4: the 3-D trajectories over their references, in an isometric drawing with one scale
//! on all three axes, with the obstacles, the floor and the ceiling the run flew around.
//!
//! The drawing is the isometric one of technical drawing: x runs down to the right at 30°, y
//! down to the left at 30°, z straight up, and a metre is the same number of pixels along each
//! of the three ([`Iso::PX_PER_AXIS_M`] per pixel scale). A sphere's outline is the exact image
//! of the sphere under the same map: a circle of radius √(3/2)·r.

use super::{colour, err, Swatch};
use crate::record::PlotData;
use anyhow::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use skein::Vec3;
use std::fmt::Write as _;

/// An obstacle, floor or ceiling to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A keep-out sphere (centre, radius; m).
    Sphere(Vec3, f64),
    /// The floor's altitude (m).
    Floor(f64),
    /// The ceiling's altitude (m).
    Ceiling(f64),
}

/// The obstacles, floor and ceiling of a run's safety settings, in the order the run reports
/// them.
pub fn shapes(safety: &skein::safety::SafetySettings) -> Vec<Shape> {
    let mut out: Vec<Shape> = safety.obstacles.iter().map(|o| Shape::Sphere(Vec3::from(o.centre), o.radius)).collect();
    out.extend(safety.altitude_min_m.map(Shape::Floor));
    out.extend(safety.altitude_max_m.map(Shape::Ceiling));
    out
}

/// The isometric map from metres to pixels.
#[derive(Debug, Clone, Copy)]
pub struct Iso {
    /// Pixels per metre along each axis.
    pub scale: f64,
    /// Pixel position of the world origin.
    origin: (f64, f64),
}

const COS30: f64 = 0.866_025_403_784_438_6;

impl Iso {
    /// Screen coordinates (m, y up) of a point.
    fn uv(p: Vec3) -> (f64, f64) {
        ((p.x - p.y) * COS30, p.z - (p.x + p.y) * 0.5)
    }

    /// The pixel of a point (y down), unrounded.
    pub fn px(&self, p: Vec3) -> (f64, f64) {
        let (u, v) = Self::uv(p);
        (self.origin.0 + u * self.scale, self.origin.1 - v * self.scale)
    }

    fn at(&self, p: Vec3) -> (i32, i32) {
        let (x, y) = self.px(p);
        (x.round().clamp(-1e6, 1e6) as i32, y.round().clamp(-1e6, 1e6) as i32)
    }

    /// The largest map fitting the box `lo..hi` into `w × h` pixels, centred.
    fn fit(lo: Vec3, hi: Vec3, w: f64, h: f64) -> Self {
        let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..8 {
            let c = Vec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let (u, v) = Self::uv(c);
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
        }
        let scale = (w / (u1 - u0).max(1e-9)).min(h / (v1 - v0).max(1e-9));
        let origin = (0.5 * (w - (u1 - u0) * scale) - u0 * scale, 0.5 * (h - (v1 - v0) * scale) + v1 * scale);
        Self { scale, origin }
    }
}

/// Tick values: multiples of a step of 1, 2 or 5 × 10^k inside [lo, hi], about `target` of them.
pub fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return vec![lo];
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let mut out = Vec::new();
    let mut k = (lo / step).ceil();
    while k * step <= hi + 1e-9 * span {
        out.push(k * step + 0.0); // no "-0"
        k += 1.0;
    }
    out
}

/// A tick label: as few decimals as the step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
    format!("{v:.decimals$}")
}

/// Room (px) around the box for tick labels and axis names, and the legend's width.
const MARGIN_PX: f64 = 70.0;
const LEGEND_PX: i32 = 230;

/// Obstacle fill and outline; the floor's and ceiling's planes.
const OBSTACLE: RGBAColor = RGBAColor(214, 39, 40, 0.15);
const OBSTACLE_EDGE: RGBColor = RGBColor(214, 39, 40);
const FLOOR: RGBAColor = RGBAColor(120, 90, 60, 0.15);
const CEILING: RGBAColor = RGBAColor(60, 90, 160, 0.12);
const REFERENCE: RGBColor = RGBColor(110, 110, 110);
const GRID: RGBColor = RGBColor(225, 225, 225);

/// The box drawn: every position and reference, every obstacle whole, and the floor and
/// ceiling when they lie within one horizontal span of the flight (a ceiling far above is
/// named in the legend instead); the same margin on every axis.
fn bounds(data: &PlotData, shapes: &[Shape]) -> (Vec3, Vec3) {
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    for q in data.p.iter().chain(&data.r).flatten().filter(|q| q.iter().all(|c| c.is_finite())) {
        lo = lo.inf(q);
        hi = hi.sup(q);
    }
    if !lo.x.is_finite() {
        (lo, hi) = (Vec3::zeros(), Vec3::repeat(1.0));
    }
    for s in shapes {
        if let Shape::Sphere(c, r) = *s {
            lo = lo.inf(&(c - Vec3::repeat(r)));
            hi = hi.sup(&(c + Vec3::repeat(r)));
        }
    }
    let reach = (hi.x - lo.x).max(hi.y - lo.y).max(1.0);
    for s in shapes {
        if let Shape::Floor(z) | Shape::Ceiling(z) = *s {
            if z > lo.z - reach && z < hi.z + reach {
                lo.z = lo.z.min(z);
                hi.z = hi.z.max(z);
            }
        }
    }
    let pad = 0.04 * (hi - lo).max().max(1.0);
    (lo - Vec3::repeat(pad), hi + Vec3::repeat(pad))
}

/// Draws fig. 4 into `svg`; returns the map used (for tests).
pub fn draw(svg: &mut String, data: &PlotData, shapes: &[Shape], thin: bool) -> Result<Iso> {
    let n = data.p.first().map_or(0, |p| p.len());
    let (lo, hi) = bounds(data, shapes);
    // The width sets the scale; the height follows the box (within limits).
    let w = 1000u32;
    let probe = Iso::fit(lo, hi, (w as i32 - LEGEND_PX) as f64 - 2.0 * MARGIN_PX, 1e6);
    let box_px = (0..8)
        .map(|k| {
            let c = Vec3::new([lo.x, hi.x][k & 1], [lo.y, hi.y][(k >> 1) & 1], [lo.z, hi.z][(k >> 2) & 1]);
            probe.px(c).1
        })
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    let h = ((box_px.1 - box_px.0) + 2.0 * MARGIN_PX + 40.0).clamp(420.0, 900.0) as u32;
    let canvas = SVGBackend::with_string(svg, (w, h)).into_drawing_area();
    canvas.fill(&WHITE).map_err(err)?;
    let root = canvas
        .titled("Trajectories (solid) and references (dashed), one scale on x, y and z", ("sans-serif", 20))
        .map_err(err)?;
    let (plot, side) = root.split_horizontally(w as i32 - LEGEND_PX);
    let (pw, ph) = plot.dim_in_pixel();
    let mut iso = Iso::fit(lo, hi, pw as f64 - 2.0 * MARGIN_PX, ph as f64 - 2.0 * MARGIN_PX);
    iso.origin = (iso.origin.0 + MARGIN_PX, iso.origin.1 + MARGIN_PX);
    let c = |x: f64, y: f64, z: f64| Vec3::new(x, y, z);

    // Back planes with a grid: the floor of the box (z = lo), the walls x = lo.x and y = lo.y.
    let (tx, ty, tz) = (ticks(lo.x, hi.x, 6), ticks(lo.y, hi.y, 6), ticks(lo.z, hi.z, 5));
    let line = |a: Vec3, b: Vec3, col: RGBColor, wpx: u32| {
        plot.draw(&PathElement::new(vec![iso.at(a), iso.at(b)], col.stroke_width(wpx)))
    };
    for &x in &tx {
        line(c(x, lo.y, lo.z), c(x, hi.y, lo.z), GRID, 1).map_err(err)?;
        line(c(x, lo.y, lo.z), c(x, lo.y, hi.z), GRID, 1).map_err(err)?;
    }
    for &y in &ty {
        line(c(lo.x, y, lo.z), c(hi.x, y, lo.z), GRID, 1).map_err(err)?;
        line(c(lo.x, y, lo.z), c(lo.x, y, hi.z), GRID, 1).map_err(err)?;
    }
    for &z in &tz {
        line(c(lo.x, lo.y, z), c(hi.x, lo.y, z), GRID, 1).map_err(err)?;
        line(c(lo.x, lo.y, z), c(lo.x, hi.y, z), GRID, 1).map_err(err)?;
    }
    let edge = RGBColor(90, 90, 90);
    for (a, b) in [
        (c(lo.x, lo.y, lo.z), c(hi.x, lo.y, lo.z)),
        (c(lo.x, lo.y, lo.z), c(lo.x, hi.y, lo.z)),
        (c(lo.x, lo.y, lo.z), c(lo.x, lo.y, hi.z)),
        (c(lo.x, hi.y, lo.z), c(hi.x, hi.y, lo.z)),
        (c(hi.x, lo.y, lo.z), c(hi.x, hi.y, lo.z)),
        (c(lo.x, hi.y, lo.z), c(lo.x, hi.y, hi.z)),
        (c(hi.x, lo.y, lo.z), c(hi.x, lo.y, hi.z)),
        (c(lo.x, lo.y, hi.z), c(hi.x, lo.y, hi.z)),
        (c(lo.x, lo.y, hi.z), c(lo.x, hi.y, hi.z)),
    ] {
        line(a, b, edge, 1).map_err(err)?;
    }

    // Ticks and labels on the three front edges of the floor and the left vertical edge.
    let font = |h: HPos, v: VPos| TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(h, v));
    let step = |t: &[f64]| if t.len() > 1 { t[1] - t[0] } else { 1.0 };
    let tick = |p: Vec3, d: (i32, i32), text: String, f: TextStyle| -> Result<()> {
        let (x, y) = iso.at(p);
        plot.draw(&PathElement::new(vec![(x, y), (x + d.0 / 2, y + d.1 / 2)], edge.stroke_width(1))).map_err(err)?;
        plot.draw(&Text::new(text, (x + d.0, y + d.1), f)).map_err(err)
    };
    // x along y = hi.y (its outward side is down-left), y along x = hi.x (down-right), z up the
    // edge x = lo.x, y = hi.y (the box's leftmost).
    for &x in &tx {
        tick(c(x, hi.y, lo.z), (-10, 12), tick_label(x, step(&tx)), font(HPos::Right, VPos::Top))?;
    }
    for &y in &ty {
        tick(c(hi.x, y, lo.z), (10, 12), tick_label(y, step(&ty)), font(HPos::Left, VPos::Top))?;
    }
    for &z in &tz {
        tick(c(lo.x, hi.y, z), (-12, 0), tick_label(z, step(&tz)), font(HPos::Right, VPos::Center))?;
    }
    let name = TextStyle::from(("sans-serif", 17).into_font());
    let mid = |a: Vec3, b: Vec3, d: (i32, i32)| {
        let (x, y) = iso.at((a + b) * 0.5);
        (x + d.0, y + d.1)
    };
    plot.draw(&Text::new(
        "x (m)",
        mid(c(lo.x, hi.y, lo.z), c(hi.x, hi.y, lo.z), (-62, 34)),
        name.pos(Pos::new(HPos::Center, VPos::Center)),
    ))
    .map_err(err)?;
    plot.draw(&Text::new(
        "y (m)",
        mid(c(hi.x, lo.y, lo.z), c(hi.x, hi.y, lo.z), (62, 34)),
        name.pos(Pos::new(HPos::Center, VPos::Center)),
    ))
    .map_err(err)?;
    let zl = name.clone().transform(FontTransform::Rotate270).pos(Pos::new(HPos::Center, VPos::Center));
    plot.draw(&Text::new("z (m)", mid(c(lo.x, hi.y, lo.z), c(lo.x, hi.y, hi.z), (-55, 0)), zl)).map_err(err)?;

    // The floor and the ceiling as planes over the box, the obstacles as their outlines.
    let mut legend: Vec<(String, Swatch)> = Vec::new();
    for s in shapes {
        match *s {
            Shape::Floor(z) | Shape::Ceiling(z) => {
                let floor = matches!(s, Shape::Floor(_));
                let what = if floor { "floor" } else { "ceiling" };
                if z < lo.z || z > hi.z {
                    legend.push((
                        format!("{what} z = {z} m (out of view)"),
                        Swatch::Band(if floor { FLOOR } else { CEILING }),
                    ));
                    continue;
                }
                let col = if floor { FLOOR } else { CEILING };
                let quad = [c(lo.x, lo.y, z), c(hi.x, lo.y, z), c(hi.x, hi.y, z), c(lo.x, hi.y, z)].map(|p| iso.at(p));
                plot.draw(&Polygon::new(quad.to_vec(), col.filled())).map_err(err)?;
                let mut edge = quad.to_vec();
                edge.push(quad[0]);
                plot.draw(&PathElement::new(edge, col.mix(3.0).stroke_width(1))).map_err(err)?;
                legend.push((format!("{what} z = {z} m"), Swatch::Band(col)));
            }
            Shape::Sphere(..) => {}
        }
    }
    let spheres: Vec<(Vec3, f64)> =
        shapes.iter().filter_map(|s| if let Shape::Sphere(c, r) = *s { Some((c, r)) } else { None }).collect();
    for (k, &(centre, r)) in spheres.iter().enumerate() {
        let (x, y) = iso.at(centre);
        let radius = (r * 1.5f64.sqrt() * iso.scale).round().max(1.0) as i32;
        plot.draw(&Circle::new((x, y), radius, OBSTACLE.filled())).map_err(err)?;
        plot.draw(&Circle::new((x, y), radius, OBSTACLE_EDGE.stroke_width(1))).map_err(err)?;
        // Its footprint on the box's floor (a shadow, to place it in depth).
        let (sx, sy) = iso.at(Vec3::new(centre.x, centre.y, lo.z));
        plot.draw(&PathElement::new(vec![(x, y), (sx, sy)], OBSTACLE_EDGE.mix(0.5).stroke_width(1))).map_err(err)?;
        plot.draw(&Circle::new((sx, sy), 3, OBSTACLE_EDGE.mix(0.5).filled())).map_err(err)?;
        plot.draw(&Text::new(format!("{}", k + 1), (x, y), font(HPos::Center, VPos::Center).color(&OBSTACLE_EDGE)))
            .map_err(err)?;
    }
    if !spheres.is_empty() {
        let what = if spheres.len() == 1 { "obstacle" } else { "obstacles" };
        legend.push((what.into(), Swatch::Disc(OBSTACLE, OBSTACLE_EDGE)));
    }

    // References dashed under the trajectories, then each trajectory with its start and end:
    // written as SVG directly, at a tenth of a pixel. (plotters rounds every vertex to a whole
    // pixel, which on these slanted paths draws a staircase; the decimated samples themselves are
    // smooth.)
    let base = plot.get_base_pixel();
    let mut paths = String::new();
    for i in 0..n {
        let refs = points(&iso, base, thin, data.r.iter().map(|r| r[i]));
        polyline(&mut paths, &refs, REFERENCE, 1.0, Some((6, 4)));
    }
    for i in 0..n {
        let path = points(&iso, base, thin, data.p.iter().map(|p| p[i]));
        polyline(&mut paths, &path, colour(i), 2.0, None);
    }
    let last = data.p.len().saturating_sub(1);
    for i in 0..n {
        let at = |q: Vec3| {
            let (x, y) = iso.px(q);
            (x + base.0 as f64, y + base.1 as f64)
        };
        let (s, e) = (data.p[0][i], data.p[last][i]);
        if s.iter().all(|c| c.is_finite()) {
            let (x, y) = at(s);
            let _ = writeln!(
                paths,
                r##"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="{}" stroke="#000000" stroke-width="1"/>"##,
                hex(colour(i))
            );
        }
        if e.iter().all(|c| c.is_finite()) {
            let (x, y) = at(e);
            let _ = writeln!(
                paths,
                r##"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="#FFFFFF" stroke="{}" stroke-width="2"/>"##,
                x - 5.0,
                y - 5.0,
                hex(colour(i))
            );
        }
    }

    let mut entries: Vec<(String, Swatch)> = Vec::new();
    if n <= 12 {
        entries.extend((0..n).map(|i| (format!("UAV {}", i + 1), Swatch::Line(colour(i)))));
    } else {
        entries.push((format!("UAVs 1–{n}, a colour each"), Swatch::Line(colour(0))));
    }
    entries.push(("reference".into(), Swatch::Dashed(REFERENCE)));
    entries.push(("start".into(), Swatch::Start));
    entries.push(("end".into(), Swatch::End));
    entries.extend(legend);
    super::draw_legend_column(&side, &entries)?;
    root.present().map_err(err)?;
    drop((plot, side, root, canvas));
    let end = svg.rfind("</svg>").ok_or_else(|| anyhow::anyhow!("plotting: no </svg> in fig. 4"))?;
    svg.insert_str(end, &paths);
    Ok(iso)
}

/// `#RRGGBB`, as plotters writes colours.
fn hex(c: RGBColor) -> String {
    format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
}

/// The pixels (to a tenth) of the finite points of a path, offset by `base`; with `thin`, a
/// vertex on the same tenth of a pixel as the one before is dropped.
fn points(iso: &Iso, base: (i32, i32), thin: bool, path: impl Iterator<Item = Vec3>) -> Vec<(f64, f64)> {
    let tenth = |q: Vec3| {
        let (x, y) = iso.px(q);
        (((x + base.0 as f64) * 10.0).round() / 10.0, ((y + base.1 as f64) * 10.0).round() / 10.0)
    };
    let mut out: Vec<(f64, f64)> = Vec::new();
    for q in path.filter(|q| q.iter().all(|c| c.is_finite())) {
        let p = tenth(q);
        if !(thin && out.last() == Some(&p)) {
            out.push(p);
        }
    }
    out
}

/// Writes an SVG polyline (round joins), dashed when `dash` is (dash, gap) in pixels.
fn polyline(svg: &mut String, points: &[(f64, f64)], col: RGBColor, width: f64, dash: Option<(u32, u32)>) {
    if points.len() < 2 {
        return;
    }
    let dash = dash.map_or(String::new(), |(a, b)| format!(r#" stroke-dasharray="{a} {b}""#));
    let _ = write!(
        svg,
        r#"<polyline fill="none" stroke="{}" stroke-width="{width}" stroke-linejoin="round" stroke-linecap="round"{dash} points=""#,
        hex(col)
    );
    for (k, (x, y)) in points.iter().enumerate() {
        let _ = write!(svg, "{}{x:.1},{y:.1}", if k == 0 { "" } else { " " });
    }
    svg.push_str("\"/>\n");
}
