//! Human-readable summaries for the terminal.

use crate::plots::Drawn;
use skein::scenario::Scenario;
use skein::sim::{Measured, RunSummary};
use std::fmt::Write;
use std::path::Path;

fn opt(v: Option<f64>) -> String {
    v.map_or("no samples".into(), |e| format!("{} m", metres(e)))
}

/// A length to 0.1 mm, in scientific notation once it is too large to read in full.
fn metres(v: f64) -> String {
    if v.is_finite() && v.abs() >= 1e6 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// Whether the run was measured between samples too.
fn continuous(s: &RunSummary) -> bool {
    s.measured == Measured::Continuous
}

/// A time to 0.01 s at the samples, or to 0.1 ms inside a hold.
fn when(s: &RunSummary, t: f64) -> String {
    if continuous(s) {
        format!("{t:.4}")
    } else {
        format!("{t:.2}")
    }
}

/// What a violation counts: steps (their holds) or samples.
fn counted(s: &RunSummary) -> &'static str {
    if continuous(s) {
        "steps"
    } else {
        "samples"
    }
}

/// Why there is no closest pair, when there is none (fewer than two agents; the summary's
/// distance is then infinite and its pair meaningless).
fn no_pairs(s: &RunSummary) -> Option<&'static str> {
    match s.agents {
        0 => Some("no agents"),
        1 => Some("one agent"),
        _ => None,
    }
}

fn agents(n: usize) -> String {
    if n == 1 {
        "1 agent".into()
    } else {
        format!("{n} agents")
    }
}

/// The lines naming the figures drawn and not drawn, when some were not.
fn figures_lines(o: &mut String, figures: Option<&Drawn>) {
    let Some(f) = figures.filter(|f| !f.skipped.is_empty()) else { return };
    let drew = f.written_names();
    let drew = if drew.is_empty() { "none".to_string() } else { drew.join(", ") };
    let _ = writeln!(o, "  figures         drawn: {drew}");
    let _ = writeln!(o, "                  not drawn: {}", f.skipped.join(", "));
    let _ = writeln!(o, "                  ({})", f.why);
}

/// The short summary printed after `skein run`; `figures` is what was drawn (none with
/// `--no-figures`).
pub fn summary_text(s: &RunSummary, sc: &Scenario, dir: Option<&Path>, figures: Option<&Drawn>) -> String {
    let mut o = String::new();
    let safety = &sc.safety;
    let filter = if s.cbf {
        format!("CBF on ({}, γ = {}, D_s = {} m)", safety.cbf.name(), safety.gamma, s.safety_distance_m)
    } else {
        format!("CBF off (D_s = {} m measured only)", s.safety_distance_m)
    };
    let _ = writeln!(
        o,
        "skein run {} — {}, {} s at dt = {} s, {}",
        s.scenario,
        agents(s.agents),
        s.duration_s,
        s.dt_s,
        filter
    );
    if let Some(why) = no_pairs(s) {
        let _ = writeln!(o, "  min distance    — ({why}: no pairs)");
    } else {
        let verdict = if s.min_distance_m >= s.safety_distance_m - 1e-6 { "≥ D_s" } else { "BELOW D_s" };
        let _ = writeln!(
            o,
            "  min distance    {:.4} m between UAVs {} and {} at t = {} s ({verdict})",
            s.min_distance_m,
            s.min_distance_pair[0],
            s.min_distance_pair[1],
            when(s, s.min_distance_time_s)
        );
    }
    let with_pair = match (continuous(s), s.violations == 1) {
        (true, true) => "step with a pair",
        (true, false) => "steps with a pair",
        (false, true) => "sample",
        (false, false) => "samples",
    };
    let _ = writeln!(
        o,
        "  violations      {} {with_pair} closer than D_s{}",
        s.violations,
        episodes_text(s.violation_episode_count, &s.violation_episodes)
    );
    if continuous(s) {
        let sampled = match no_pairs(s) {
            Some(_) => String::new(),
            None => format!("; at the samples alone the minimum is {:.4} m", s.min_distance_sampled_m),
        };
        let _ = writeln!(o, "  measured        between samples too, exact under zero-order hold{sampled}");
    } else {
        let _ = writeln!(o, "  measured        at the samples only (the plant does not say how it moves between them)");
    }
    for e in &s.environment {
        let name = e.constraint.to_string();
        match e.min_clearance_m {
            None => {}
            Some(c) if e.breach_steps == 0 => {
                let _ =
                    writeln!(o, "  {name:<15} min clearance {c:.4} m (UAV {} at t = {} s)", e.agent, when(s, e.time_s));
            }
            Some(_) => {
                let _ = writeln!(
                    o,
                    "  {name:<15} BREACHED: {:.4} m inside (UAV {} at t = {} s), {} {}{}",
                    e.max_depth_m,
                    e.agent,
                    when(s, e.time_s),
                    e.breach_steps,
                    counted(s),
                    episodes_text(e.episode_count, &e.episodes)
                );
            }
        }
    }
    for w in &s.tracking_windows {
        let _ = writeln!(o, "  tracking error  [{}, {}) s: max {}", w.start_s, w.end_s, opt(w.max_error_m));
    }
    let _ = writeln!(o, "  final error     {} m", metres(s.final_tracking_error_m));
    if let Some(end) = s.end.as_ref().filter(|e| e.off_reference > 0) {
        let _ = writeln!(o, "  at the end      {}", end.reason);
    }
    if let Some(d) = &s.divergence {
        let _ = writeln!(o, "  DIVERGED        {d}; the run stopped there (metrics cover the steps before)");
    }
    if s.cbf {
        let (q, t) = (&s.qp, &s.timing);
        let _ = writeln!(
            o,
            "  QP ({})   {} solves, {} active steps, {} infeasible, {} failed; mean {:.1} µs, max {:.1} µs",
            q.solver, q.solves, q.active_steps, q.infeasible_steps, q.failed_steps, t.mean_solve_us, t.max_solve_us
        );
        if sc.safety.deadlock.enabled {
            let _ = writeln!(o, "  deadlocks       {} resolved stall events", s.deadlock_events);
        } else {
            let _ = writeln!(o, "  deadlocks       rule off (safety.deadlock.enabled = false)");
        }
    }
    if let Some(p) = &s.perturbations {
        perturbation_lines(&mut o, p);
    }
    let _ = writeln!(o, "  switches        {} topology, {} formation", s.topology_switches, s.formation_switches);
    let _ = writeln!(o, "  wall time       {:.3} s", s.timing.wall_time_s);
    figures_lines(&mut o, figures);
    if let Some(d) = dir {
        let _ = writeln!(o, "  outputs         {}/", d.display());
    }
    o
}

/// What the world's perturbations did, one line per kind that was on.
fn perturbation_lines(o: &mut String, p: &skein::sim::PerturbationReport) {
    if p.max_position_error_m > 0.0 || p.max_velocity_error_mps > 0.0 {
        let _ = writeln!(
            o,
            "  measurement     largest error {:.4} m, {:.4} m/s",
            p.max_position_error_m, p.max_velocity_error_mps
        );
    }
    if p.max_wind_mps2 > 0.0 {
        let _ = writeln!(o, "  wind            largest {:.4} m/s²", p.max_wind_mps2);
    }
    if p.max_actuator_deviation_mps2 > 0.0 || p.saturated_agent_steps > 0 {
        let _ = writeln!(
            o,
            "  actuators       delivered up to {:.4} m/s² off the command; saturated at {} agent-steps",
            p.max_actuator_deviation_mps2, p.saturated_agent_steps
        );
    }
    if let Some(m) = &p.messages {
        let lost = if m.sent > 0 { 100.0 * m.lost as f64 / m.sent as f64 } else { 0.0 };
        let _ = writeln!(
            o,
            "  links           {} links: {} sent, {} lost ({lost:.1} %), {} not sent (link down or sender out); oldest used {:.3} s",
            m.links, m.sent, m.lost, m.not_sent, m.max_age_used_s
        );
        let total = m.terms_used + m.terms_without_message;
        if m.terms_without_message > 0 {
            let _ = writeln!(
                o,
                "                  {} of {total} neighbour terms had no message and were left out (agents tracked on their own terms)",
                m.terms_without_message
            );
        }
    }
    for d in &p.dropouts {
        let then = match d.then {
            skein::sim::AfterDropout::Hold => "holds its last input",
            skein::sim::AfterDropout::Hover => "hovers",
        };
        let _ = writeln!(o, "  dropout         UAV {} at {} s: stops sending and {then}", d.agent, d.at_s);
    }
}

/// Two summaries side by side (paper Fig. 3a vs 3b); `figures` is what each run drew, `overlay`
/// the figure of both runs' closest pair.
pub fn compare_text(
    with: &RunSummary,
    without: &RunSummary,
    dir: &Path,
    figures: Option<&Drawn>,
    overlay: Option<&Path>,
) -> String {
    let mut o = String::new();
    let _ =
        writeln!(o, "skein compare {} — {}, D_s = {} m", with.scenario, agents(with.agents), with.safety_distance_m);
    let _ = writeln!(o, "  {:<26} {:>18} {:>18}", "", "with CBF", "without CBF");
    let row = |o: &mut String, k: &str, a: String, b: String| {
        let _ = writeln!(o, "  {k:<26} {a:>18} {b:>18}");
    };
    let distance = |s: &RunSummary| match no_pairs(s) {
        Some(_) => "—".to_string(),
        None => format!("{:.4}", s.min_distance_m),
    };
    row(&mut o, "min distance (m)", distance(with), distance(without));
    let pair = |s: &RunSummary| match no_pairs(s) {
        Some(why) => format!("none: {why}"),
        None => {
            format!("{}–{} at {} s", s.min_distance_pair[0], s.min_distance_pair[1], when(s, s.min_distance_time_s))
        }
    };
    row(&mut o, "closest pair", pair(with), pair(without));
    let violations = format!("violations ({})", counted(with));
    row(&mut o, &violations, with.violations.to_string(), without.violations.to_string());
    for (a, b) in with.tracking_windows.iter().zip(&without.tracking_windows) {
        row(&mut o, &format!("tracking [{}, {}) s", a.start_s, a.end_s), opt(a.max_error_m), opt(b.max_error_m));
    }
    row(
        &mut o,
        "final error (m)",
        format!("{:.4}", with.final_tracking_error_m),
        format!("{:.4}", without.final_tracking_error_m),
    );
    row(&mut o, "infeasible QP steps", with.qp.infeasible_steps.to_string(), "-".into());
    figures_lines(&mut o, figures);
    if let Some(p) = overlay {
        let _ = writeln!(o, "  overlay: {} (closest pair with and without the filter, D_s marked)", p.display());
    }
    let _ = writeln!(o, "  outputs: {}/cbf/ and {}/no-cbf/", dir.display(), dir.display());
    o
}

/// ", in N episodes (causes)" for a violation count, or nothing without episodes.
fn episodes_text(count: usize, listed: &[skein::sim::Episode]) -> String {
    use skein::sim::ViolationCause as C;
    if count == 0 {
        return String::new();
    }
    let mut causes: Vec<(C, usize)> = Vec::new();
    for e in listed {
        match causes.iter_mut().find(|(c, _)| *c == e.cause) {
            Some((_, k)) => *k += 1,
            None => causes.push((e.cause, 1)),
        }
    }
    let name = |c: C| match c {
        C::FilterOff => "filter off",
        C::InfeasibleQp => "infeasible QP",
        C::SensedTooLate => "sensed too late (sensing_speed_limit = false)",
        C::Perturbed => "perturbed world: noise, wind, actuators or a dropout",
        C::Diverging => "the run diverged",
        C::HoldDrift => "sample-and-hold drift of the backup barrier",
        C::Unexplained => "UNEXPLAINED",
    };
    let list: Vec<String> = causes.iter().map(|(c, k)| format!("{} ×{k}", name(*c))).collect();
    let more = if count > listed.len() { format!(", first {} listed", listed.len()) } else { String::new() };
    format!(" in {count} episode{} ({}{more})", if count == 1 { "" } else { "s" }, list.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The printed summary says how the run was measured, and counts what it measured: steps
    /// (their holds) between samples, samples for a plant measured at the samples only.
    #[test]
    fn the_summary_says_how_distances_were_measured() {
        let sc = Scenario::builtin("head-on").unwrap().with_duration(3.0);
        let mut s = sc.build().unwrap().run(&mut skein::sim::NoObserver);
        s.violations = 3;
        let text = summary_text(&s, &sc, None, None);
        let at = format!("at t = {:.4} s", s.min_distance_time_s);
        assert!(text.contains(&format!("  min distance    {:.4} m between UAVs", s.min_distance_m)), "{text}");
        assert!(text.contains(&at), "{text}");
        assert!(text.contains("  violations      3 steps with a pair closer than D_s\n"), "{text}");
        let sampled = format!("at the samples alone the minimum is {:.4} m", s.min_distance_sampled_m);
        assert!(
            text.contains(&format!("  measured        between samples too, exact under zero-order hold; {sampled}"))
        );
        s.measured = Measured::Samples;
        let text = summary_text(&s, &sc, None, None);
        assert!(text.contains(&format!("at t = {:.2} s", s.min_distance_time_s)), "{text}");
        assert!(text.contains("  violations      3 samples closer than D_s\n"), "{text}");
        assert!(text.contains("  measured        at the samples only"), "{text}");
        s.violations = 1;
        assert!(summary_text(&s, &sc, None, None).contains("  violations      1 sample closer than D_s\n"));
        s.measured = Measured::Continuous;
        assert!(summary_text(&s, &sc, None, None).contains("  violations      1 step with a pair closer than D_s\n"));
    }
}
