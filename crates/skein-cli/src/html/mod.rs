//! `report.html`: one self-contained page per run — the summary, the analysis verdict, the
//! figures inline and a 3-D replay built on three.js (vendored under `assets/three/`, embedded
//! in the page). The page makes no network request: the scripts run from `blob:` URLs made of
//! text in the page itself, and the replay's samples are JSON in the page.

pub mod csv;
pub mod replay;
pub mod sweep;

use crate::analyze;
use anyhow::{Context, Result};
use serde::Serialize;
use skein::analysis::AnalysisReport;
use skein::sim::{Measured, RunSummary, System};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const THREE: &str = include_str!("../../assets/three/three.module.min.js");
const ORBIT: &str = include_str!("../../assets/three/OrbitControls.js");
const THREE_LICENSE: &str = include_str!("../../assets/three/LICENSE");
const APP: &str = include_str!("../../assets/report/replay.js");
const CSS: &str = include_str!("../../assets/report/report.css");

/// Largest number of agents whose trails and formation outline the replay draws (each is one
/// line per agent).
pub const TRAIL_MAX_AGENTS: usize = 200;
/// Largest number of edges of one topology the replay draws.
pub const EDGE_MAX: usize = 50_000;

/// What a report shows.
pub struct Report<'a> {
    /// The run's summary (summary.json).
    pub summary: &'a RunSummary,
    /// Its system (topologies, safety settings).
    pub system: &'a System,
    /// The terminal summary of the run.
    pub summary_text: String,
    /// The analysis, when it was run.
    pub analysis: Option<AnalysisReport>,
    /// The replay's samples.
    pub samples: replay::Samples,
    /// The SVG figures: file name and document.
    pub figures: Vec<Figure>,
}

/// The scene around the samples, for the replay.
#[derive(Serialize)]
struct Scene<'a> {
    scenario: &'a str,
    safety_distance_m: f64,
    cbf: bool,
    topologies: Vec<TopologyEdges>,
    obstacles: Vec<Sphere>,
    floor_m: Option<f64>,
    ceiling_m: Option<f64>,
    trails: bool,
    min_distance_m: f64,
    min_distance_pair: [usize; 2],
    min_distance_time_s: f64,
    /// Whether the run was measured between samples (its closest approach may lie inside a hold).
    measured_continuous: bool,
    samples: &'a replay::Samples,
}

#[derive(Serialize)]
struct TopologyEdges {
    name: String,
    /// Directed edges [sender, receiver] (0-based); empty when `drawn` is false.
    edges: Vec<[usize; 2]>,
    edge_count: usize,
    drawn: bool,
}

#[derive(Serialize)]
struct Sphere {
    centre: [f64; 3],
    radius_m: f64,
}

/// HTML-escapes text.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// Text for the inside of a `<script>` element: nothing in it may close the element or open
/// an HTML comment (which changes how the parser reads the rest).
fn script_text(s: &str) -> String {
    s.replace("</script", "<\\/script").replace("<!--", "<\\!--")
}

/// JSON that is safe inside a `<script>` element: `<` appears only inside strings, where
/// `\u003c` means the same.
fn script_json<T: Serialize>(v: &T) -> Result<String> {
    Ok(serde_json::to_string(v)?.replace('<', "\\u003c"))
}

/// A figure to inline: its file name and SVG document.
pub type Figure = (String, String);

/// Reads a figure to inline.
pub fn read_figure(path: &Path) -> Result<Figure> {
    let svg = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok((path.file_name().unwrap_or_default().to_string_lossy().into_owned(), svg))
}

/// The SVG figures in `dir` (by name) written no earlier than `summary` (the run's
/// summary.json, written just before its figures), and the names of older ones: an earlier
/// run's, left out.
pub fn figures_in(dir: &Path, summary: &Path) -> Result<(Vec<Figure>, Vec<String>)> {
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let since = modified(summary);
    let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .collect();
    names.sort();
    let (fresh, stale): (Vec<PathBuf>, Vec<PathBuf>) = names.into_iter().partition(|p| match (modified(p), since) {
        (Some(f), Some(s)) => f >= s,
        _ => true,
    });
    let figures = fresh.iter().map(|p| read_figure(p)).collect::<Result<_>>()?;
    Ok((figures, stale.iter().map(|p| p.display().to_string()).collect()))
}

/// The caption of a figure, from its file name.
fn caption(name: &str) -> String {
    let stem = name.rsplit_once('.').map_or(name, |(stem, _)| stem);
    let (num, rest) = match stem.strip_prefix("fig").and_then(|s| s.split_once('_')) {
        Some((n, rest)) => (format!("Fig. {n}"), rest),
        None => (String::new(), stem),
    };
    let words = rest.replace('_', " ");
    if num.is_empty() {
        words
    } else {
        format!("{num} — {words}")
    }
}

/// An `<svg>` element from an SVG document (any XML prolog dropped).
fn inline_svg(svg: &str) -> &str {
    svg.find("<svg").map_or(svg, |i| &svg[i..])
}

fn scene<'a>(r: &'a Report<'a>) -> Scene<'a> {
    let safety = r.system.safety();
    let topologies = r
        .system
        .topologies()
        .iter()
        .map(|t| {
            let edge_count = t.edge_count();
            let drawn = edge_count <= EDGE_MAX;
            let edges = if drawn { t.edges().iter().map(|e| [e.from, e.to]).collect() } else { Vec::new() };
            TopologyEdges { name: t.name().to_string(), edges, edge_count, drawn }
        })
        .collect();
    Scene {
        scenario: &r.summary.scenario,
        safety_distance_m: r.summary.safety_distance_m,
        cbf: r.summary.cbf,
        topologies,
        obstacles: safety.obstacles.iter().map(|o| Sphere { centre: o.centre, radius_m: o.radius }).collect(),
        floor_m: safety.altitude_min_m,
        ceiling_m: safety.altitude_max_m,
        trails: r.summary.agents <= TRAIL_MAX_AGENTS,
        min_distance_m: r.summary.min_distance_m,
        min_distance_pair: r.summary.min_distance_pair,
        min_distance_time_s: r.summary.min_distance_time_s,
        measured_continuous: r.summary.measured == Measured::Continuous,
        samples: &r.samples,
    }
}

/// One headline number, as a card (red when `bad`).
fn card(o: &mut String, label: &str, value: &str, bad: bool) {
    let class = if bad { "card bad" } else { "card" };
    let _ = write!(
        o,
        "<div class=\"{class}\"><div class=\"label\">{}</div><div class=\"value\">{}</div></div>",
        escape(label),
        escape(value)
    );
}

/// Headline numbers of the run, as cards.
fn cards(o: &mut String, s: &RunSummary) {
    let mut card = |label: &str, value: String, bad: bool| card(o, label, &value, bad);
    let continuous = s.measured == Measured::Continuous;
    if s.agents >= 2 {
        let below = s.min_distance_m < s.safety_distance_m - 1e-6;
        let (digits, between) = match continuous {
            true if s.min_distance_sampled_m > s.min_distance_m + 1e-9 => {
                let (at_samples, exact) =
                    (format!("{:.4}", s.min_distance_sampled_m), format!("{:.4}", s.min_distance_m));
                let more = if at_samples == exact { String::new() } else { format!("; {at_samples} m at the samples") };
                (4, format!(", between samples{more}"))
            }
            true => (4, String::new()),
            false => (2, String::new()),
        };
        card(
            "closest pair",
            format!(
                "{:.4} m (UAVs {} and {}, t = {:.digits$} s{between}){}",
                s.min_distance_m,
                s.min_distance_pair[0],
                s.min_distance_pair[1],
                s.min_distance_time_s,
                if below { " — below D_s" } else { "" }
            ),
            below,
        );
    }
    card("safety distance D_s", format!("{} m", s.safety_distance_m), false);
    card("final tracking error", format!("{:.4} m", s.final_tracking_error_m), false);
    let (label, measured) = match continuous {
        true => ("steps below D_s", "between samples too (exact under zero-order hold)"),
        false => ("samples below D_s", "at the samples only"),
    };
    card(label, s.violations.to_string(), s.violations > 0);
    card("distances measured", measured.into(), false);
    card(
        "infeasible QP steps",
        format!("{} (failed: {})", s.qp.infeasible_steps, s.qp.failed_steps),
        s.qp.infeasible_steps + s.qp.failed_steps > 0,
    );
    card(
        "status",
        serde_json::to_value(s.status).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
        s.divergence.is_some(),
    );
}

fn analysis_section(o: &mut String, a: Option<&AnalysisReport>) {
    o.push_str("<section id=\"analysis\"><h2>Stability analysis</h2>");
    let Some(a) = a else {
        o.push_str("<p class=\"note\">Not run for this report.</p></section>");
        return;
    };
    let verdict = analyze::verdict(a);
    let mut chars = verdict.chars();
    let verdict: String = chars.next().map(|c| c.to_uppercase().chain(chars).collect()).unwrap_or_default();
    let _ = write!(o, "<p class=\"verdict\">{}</p>", escape(&verdict));
    o.push_str("<table><thead><tr><th>topology</th><th>spanning tree</th><th>Theorem 1(b)</th><th>min margin</th><th>decay rate (1/s)</th></tr></thead><tbody>");
    for t in &a.topologies {
        let (holds, margin, rate) = match &t.theorem1 {
            Some(th) => (
                if th.holds { "holds" } else { "fails" }.to_string(),
                format!("{:.4}", th.min_margin),
                format!("{:.4}", th.decay_rate),
            ),
            None => ("not decided (spectrum skipped)".into(), "—".into(), "—".into()),
        };
        let _ = write!(
            o,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&t.name),
            if t.spanning_tree { "yes" } else { "no" },
            escape(&holds),
            margin,
            rate
        );
    }
    o.push_str("</tbody></table>");
    if let Some(l) = &a.lyapunov {
        let dwell = |v: Option<f64>| v.map_or("—".to_string(), |d| format!("{d:.4} s"));
        let _ = write!(
            o,
            "<table><tbody><tr><th>Theorem 3</th><td>{}</td></tr><tr><th>certified rate α</th><td>{:.4} 1/s (μ = {:.4})</td></tr>\
             <tr><th>smallest dwell time τ*</th><td>{}</td></tr><tr><th>the schedule's dwell τ_d</th><td>{}</td></tr>\
             <tr><th>τ_d &gt; τ*</th><td>{}</td></tr></tbody></table>",
            if l.common_exists { "a common Lyapunov function exists" } else { "multiple Lyapunov functions (no common one)" },
            l.alpha,
            l.mu,
            dwell(l.min_dwell_s),
            l.schedule_dwell_s.map_or("never switches".to_string(), |d| format!("{d:.4} s")),
            if l.dwell_ok { "yes" } else { "no" }
        );
    }
    let _ = write!(
        o,
        "<details><summary>Full analysis</summary><pre>{}</pre></details></section>",
        escape(&analyze::analysis_text(a))
    );
}

/// The page's head and header, up to the opening of `<main>`: the content policy forbids
/// every request (scripts run only from the page's own text and `blob:` URLs made of it).
fn open_page(o: &mut String, title: &str, heading: &str, sub: &str) {
    let _ = write!(
        o,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; script-src 'unsafe-inline' blob:; style-src 'unsafe-inline'; img-src data: blob:\">\
         <title>{}</title><style>{CSS}</style></head><body><header><h1>{}</h1><p class=\"sub\">{}</p></header><main>",
        escape(title),
        escape(heading),
        escape(sub)
    );
}

/// The figures as `<figure>` elements with their captions.
fn figures_section(o: &mut String, figures: &[Figure]) {
    o.push_str("<section id=\"figures\"><h2>Figures</h2>");
    if figures.is_empty() {
        o.push_str("<p class=\"note\">No figures were drawn.</p>");
    }
    for (name, svg) in figures {
        let _ = write!(
            o,
            "<figure data-file=\"{}\">{}<figcaption>{}</figcaption></figure>",
            escape(name),
            inline_svg(svg),
            escape(&caption(name))
        );
    }
    o.push_str("</section>");
}

/// The whole page.
pub fn page(r: &Report<'_>) -> Result<String> {
    let s = r.summary;
    let mut o = String::with_capacity(THREE.len() + ORBIT.len() + 4 * r.samples.p.len() / 3 + (1 << 20));
    open_page(
        &mut o,
        &format!("skein — {}", s.scenario),
        &s.scenario,
        &format!(
            "{} agents · {} s at dt = {} s · {} · skein {}",
            s.agents,
            s.duration_s,
            s.dt_s,
            if s.cbf { "CBF filter on" } else { "CBF filter off" },
            env!("CARGO_PKG_VERSION")
        ),
    );
    o.push_str("<section id=\"summary\"><h2>Summary</h2><div class=\"cards\">");
    cards(&mut o, s);
    let _ = write!(
        o,
        "</div><details open><summary>The run's summary</summary><pre>{}</pre></details></section>",
        escape(&r.summary_text)
    );
    o.push_str(
        "<section id=\"replay\"><h2>Replay</h2>\
         <div id=\"viewer\"><div id=\"stage\"></div><div id=\"info\" class=\"panel\" hidden></div>\
         <div id=\"legend\" class=\"panel\"></div></div>\
         <div id=\"controls\"><button id=\"play\" type=\"button\">Play</button>\
         <input id=\"slider\" type=\"range\" min=\"0\" max=\"0\" step=\"1\" value=\"0\" aria-label=\"time\">\
         <span id=\"clock\"></span><label>speed <select id=\"speed\">\
         <option value=\"0.25\">0.25×</option><option value=\"0.5\">0.5×</option><option value=\"1\" selected>1×</option>\
         <option value=\"2\">2×</option><option value=\"5\">5×</option><option value=\"10\">10×</option></select></label>\
         <label><input id=\"follow\" type=\"checkbox\" checked> follow the swarm</label></div>\
         <p id=\"status\" class=\"note\"></p><noscript>The replay needs JavaScript.</noscript></section>",
    );
    analysis_section(&mut o, r.analysis.as_ref());
    figures_section(&mut o, &r.figures);
    let _ = write!(
        o,
        "</main><footer>3-D replay: three.js r169 (MIT licence, embedded below). This page is self-contained: it loads nothing.</footer>"
    );
    let _ = write!(o, "<script type=\"application/json\" id=\"skein-data\">{}</script>", script_json(&scene(r))?);
    let _ = write!(o, "<script type=\"text/plain\" id=\"three-src\">{}</script>", script_text(THREE));
    let _ = write!(o, "<script type=\"text/plain\" id=\"orbit-src\">{}</script>", script_text(ORBIT));
    let _ = write!(o, "<script type=\"text/plain\" id=\"three-license\">{}</script>", script_text(THREE_LICENSE));
    let _ = writeln!(o, "<script type=\"module\">{}</script></body></html>", script_text(APP));
    Ok(o)
}

/// Writes `report.html` into `dir`, whole or not at all; returns its path.
pub fn write(dir: &Path, r: &Report<'_>) -> Result<PathBuf> {
    let path = dir.join("report.html");
    skein_cli::atomic::write(&path, page(r)?)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_closes_a_script_early() {
        let s = script_text("a</script>b<!--c");
        assert!(!s.contains("</script") && !s.contains("<!--"), "{s}");
        let j = script_json(&"</script><b>").unwrap();
        assert!(!j.contains('<'));
        assert_eq!(serde_json::from_str::<String>(&j).unwrap(), "</script><b>");
    }

    #[test]
    fn the_vendored_scripts_need_no_rewriting() {
        // Rewriting would change three.js's code; it must never be needed.
        for s in [THREE, ORBIT, APP] {
            assert_eq!(script_text(s), s);
        }
    }

    #[test]
    fn captions_name_the_figure() {
        assert_eq!(caption("fig3_distances.svg"), "Fig. 3 — distances");
        assert_eq!(caption("compare_distances.svg"), "compare distances");
    }
}
