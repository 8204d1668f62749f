//! A sweep's `report.html`: its counts, the percentiles of every column, the distributions
//! (histograms and CDFs) inline, and the runs closest to collision, with the seeds that
//! reproduce them. Static: no script at all.

use super::{card, escape, figures_section, open_page, Figure};
use crate::sweep::table::{Cell, Row};
use crate::sweep::SweepSummary;
use std::fmt::Write as _;

/// How many of the closest runs the page lists.
pub const CLOSEST_RUNS: usize = 20;

fn cell(c: &Cell) -> String {
    match c {
        Cell::Float(x) => format!("{x:.4}"),
        other => other.text(),
    }
}

/// The page.
pub fn page(s: &SweepSummary, rows: &[Row], figures: &[Figure], summary_text: &str) -> String {
    let p = &s.params;
    let c = &s.counts;
    let mut o = String::new();
    let mut sub = format!("sweep of {} runs · base seed {} · skein {}", c.runs, p.base_seed, p.skein_version);
    if !p.vary.is_empty() {
        sub += &format!(" · varied: {}", p.vary.join(", "));
    }
    if let Some(j) = p.jitter_m {
        sub += &format!(" · initial positions jittered within {j} m");
    }
    open_page(&mut o, &format!("skein sweep — {}", p.scenario), &format!("{} — sweep", p.scenario), &sub);
    o.push_str("<section id=\"summary\"><h2>Summary</h2><div class=\"cards\">");
    let mut card = |label: &str, value: String, bad: bool| card(&mut o, label, &value, bad);
    card("runs", format!("{} ({} completed)", c.runs, c.completed), false);
    card("diverged", c.diverged.to_string(), c.diverged > 0);
    card(
        &format!("runs closer than D_s = {} m", p.safety_distance_m),
        c.with_violation.to_string(),
        c.with_violation > 0,
    );
    card("runs with infeasible QPs", c.with_infeasible_steps.to_string(), c.with_infeasible_steps > 0);
    card("runs with failed QPs", c.with_failed_steps.to_string(), c.with_failed_steps > 0);
    if let Some(m) = &s.missing {
        card("runs missing (partial merge)", format!("{} (shards {:?})", m.runs, m.shards), true);
    }
    o.push_str("</div>");
    let _ = write!(
        o,
        "<details><summary>The sweep's summary</summary><pre>{}</pre></details></section>",
        escape(summary_text)
    );

    o.push_str("<section id=\"percentiles\"><h2>Every column over the runs</h2><table><thead><tr><th>column</th><th>runs with a value</th><th>min</th><th>p1</th><th>p50</th><th>p99</th><th>max</th></tr></thead><tbody>");
    for f in &s.figures {
        let _ = write!(
            o,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&f.name),
            f.count,
            cell(&f.min),
            cell(&f.p1),
            cell(&f.p50),
            cell(&f.p99),
            cell(&f.max)
        );
    }
    let _ = write!(o, "</tbody></table><p class=\"note\">{}</p></section>", escape(&p.percentiles));

    figures_section(&mut o, figures);

    // The closest runs first: the ones a reader wants to fly again.
    let names = &p.columns[3 + p.vary.len()..];
    let md = names.iter().position(|n| n == "min_distance_m");
    let mut order: Vec<&Row> = rows.iter().collect();
    if let Some(j) = md {
        let key = |r: &Row| r.figures[j].number().unwrap_or(f64::INFINITY);
        order.sort_by(|a, b| key(a).total_cmp(&key(b)).then(a.run.cmp(&b.run)));
    }
    let shown = order.len().min(CLOSEST_RUNS);
    let _ = write!(
        o,
        "<section id=\"runs\"><h2>The {shown} runs closest to collision</h2><p class=\"note\">Run i flies with \
         <code>simulation.seed</code> = its seed (and its varied values): set them in the scenario to fly it alone. \
         Every run is in runs.csv.</p><table><thead><tr><th>run</th><th>seed</th>"
    );
    for k in &p.vary {
        let _ = write!(o, "<th>{}</th>", escape(k));
    }
    o.push_str("<th>status</th>");
    for n in names {
        let _ = write!(o, "<th>{}</th>", escape(n));
    }
    o.push_str("</tr></thead><tbody>");
    for r in &order[..shown] {
        let _ = write!(o, "<tr><td>{}</td><td>{}</td>", r.run, r.seed);
        for v in &r.varied {
            let _ = write!(o, "<td>{}</td>", cell(v));
        }
        let _ = write!(o, "<td>{}</td>", escape(&r.status));
        for v in &r.figures {
            let _ = write!(o, "<td>{}</td>", cell(v));
        }
        o.push_str("</tr>");
    }
    o.push_str("</tbody></table></section></main><footer>This page is self-contained: it loads nothing.</footer></body></html>\n");
    o
}
