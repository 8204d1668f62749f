//! `skein analyze` and `skein design`: the stability analysis of model §6 as tables and JSON.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use skein::analysis::{human_duration, AnalysisReport, AnalysisSettings, Part, Progress, Stage};
use skein::sim::System;
use skein::stability::{DesignObjective, DesignReport, SpectrumMethod};
use skein_cli::errln;
use std::fmt::Write;
use std::io::IsTerminal;

fn num(v: f64) -> String {
    if v.is_infinite() {
        if v > 0.0 {
            "∞".into()
        } else {
            "−∞".into()
        }
    } else if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

fn cplx(re: f64, im: f64) -> String {
    let re = if re.abs() < 5e-13 { 0.0 } else { re };
    let im = if im.abs() < 5e-13 { 0.0 } else { im };
    if im == 0.0 {
        format!("{re:.4}")
    } else {
        format!("{re:.4} {} {:.4}i", if im < 0.0 { '−' } else { '+' }, im.abs())
    }
}

/// Rows of an eigenvalue table printed in full; longer tables show the slowest modes and every
/// failing one (the JSON report always has all of them).
const MAX_TABLE_ROWS: usize = 12;

/// A list of numbers, the first few and a count of the rest.
fn short_list(v: &[usize]) -> String {
    let shown: Vec<String> = v.iter().take(8).map(|x| x.to_string()).collect();
    let more = if v.len() > 8 { format!(" and {} more", v.len() - 8) } else { String::new() };
    shown.join(", ") + &more
}

fn method_name(m: SpectrumMethod) -> &'static str {
    match m {
        SpectrumMethod::Dense => "dense eigen-decomposition",
        SpectrumMethod::Acyclic => "exact: acyclic graph, eigenvalues = in-degrees",
        SpectrumMethod::Circulant => "exact: circulant graph, DFT of one row",
        SpectrumMethod::Skipped => "NOT computed",
    }
}

/// The human report: a table per topology, the sampled-data check, the reference checks,
/// Theorem 3, what was skipped, and a verdict.
pub fn analysis_text(r: &AnalysisReport) -> String {
    let mut o = String::new();
    let g = &r.gains;
    let _ = writeln!(
        o,
        "skein analyze {} — {} agents, gains k1 = {}, k2 = {}, k3 = {}, k4 = {}",
        r.scenario, r.agents, g.k1, g.k2, g.k3, g.k4
    );
    for t in &r.topologies {
        let _ = writeln!(o);
        let tree = if t.spanning_tree { format!("yes, roots {}", short_list(&t.roots)) } else { "NO".into() };
        let _ = writeln!(o, "Topology {} — spanning tree: {tree}", t.name);
        let _ = writeln!(o, "  spectrum: {}", method_name(t.spectrum));
        let Some(th) = &t.theorem1 else {
            let _ = writeln!(o, "  Theorem 1(b): NOT DECIDED (the spectrum was not computed; see Skipped below)");
            continue;
        };
        let _ = writeln!(o, "  {:<22} {:>10} {:>12} {:>24}  Lemma 2", "eigenvalue λ of L", "m1", "m2", "slowest root");
        // Long tables: the slowest modes and every failing one, in the JSON's order.
        let mut rows: Vec<usize> = (0..t.checks.len()).collect();
        if rows.len() > MAX_TABLE_ROWS {
            rows.sort_by(|&a, &b| t.checks[b].roots[0].re.total_cmp(&t.checks[a].roots[0].re));
            let failing = rows.iter().filter(|&&k| t.checks[k].included && !t.checks[k].hurwitz).count();
            rows.truncate(MAX_TABLE_ROWS.max(failing));
            rows.sort_unstable();
        }
        for &k in &rows {
            let c = &t.checks[k];
            let status = if !c.included {
                "excluded (consensus)"
            } else if c.hurwitz {
                "Hurwitz"
            } else {
                "NOT Hurwitz"
            };
            let _ = writeln!(
                o,
                "  {:<22} {:>10} {:>12} {:>24}  {status}",
                cplx(c.lambda.re, c.lambda.im),
                num(c.m1),
                num(c.m2),
                cplx(c.roots[0].re, c.roots[0].im)
            );
        }
        if rows.len() < t.checks.len() {
            let _ = writeln!(
                o,
                "  … {} more eigenvalues (shown: the {} slowest modes and any failing one; all in --json)",
                t.checks.len() - rows.len(),
                rows.len()
            );
        }
        let _ = writeln!(
            o,
            "  Theorem 1(b): {} (min margin {}, decay rate {} 1/s)",
            if th.holds { "holds" } else { "FAILS" },
            num(th.min_margin),
            num(th.decay_rate)
        );
    }
    let _ = writeln!(o);
    let dt = r.sampled.first().map_or(0.0, |s| s.check.dt_s);
    let _ =
        writeln!(o, "Sampled data (sample-and-hold at dt = {dt} s; spectral radius ρ of the discrete error system):");
    for s in &r.sampled {
        let c = &s.check;
        let at = c.at_lambda.map_or(String::new(), |z| format!(" at λ = {}", cplx(z.re, z.im)));
        let limit = match (c.max_stable_dt_s, c.limiting_lambda) {
            (Some(d), Some(z)) => format!("largest stable dt {} s (set by λ = {})", num(d), cplx(z.re, z.im)),
            _ if c.eigenvalues == 0 => "nothing to check".into(),
            _ => "no dt is stable (Theorem 1 fails)".into(),
        };
        let partial = if s.complete { "" } else { " [λ = 0 only: ρ is a lower bound, the dt an upper bound]" };
        let _ = writeln!(
            o,
            "  {}: ρ = {}{at} — {}; {limit}{partial}",
            s.name,
            num(c.spectral_radius),
            if c.stable { "stable" } else { "UNSTABLE" }
        );
    }
    let _ = writeln!(o);
    let f = &r.feasibility;
    let _ = writeln!(
        o,
        "References (Theorem 1(a)): {} — max ‖r_v − dr_p/dt‖ = {} m/s, max ‖r_a − dr_v/dt‖ = {} m/s² ({} instants per phase)",
        if f.holds { "feasible" } else { "NOT feasible" },
        num(f.max_velocity_mismatch),
        num(f.max_acceleration_mismatch),
        f.samples_per_phase
    );
    for c in &r.continuity {
        let _ = writeln!(
            o,
            "  phase change at {} s: {} (position jump {} m, velocity jump {} m/s)",
            c.time_s,
            if c.continuous { "continuous" } else { "JUMPS — breaks the continuity Theorems 2–3 assume" },
            num(c.position_jump_m),
            num(c.velocity_jump_mps)
        );
    }
    let _ = writeln!(o);
    match &r.lyapunov {
        None => {
            let _ = writeln!(o, "Theorem 3 on {}: NOT COMPUTED (see Skipped below)", r.modes.join(", "));
        }
        Some(l) => {
            let dwell = l.schedule_dwell_s.map_or("no switching".to_string(), |d| format!("{} s", num(d)));
            if l.dwell_search_skipped {
                let _ = writeln!(
                    o,
                    "Theorem 3 on {}: no common Lyapunov function; the dwell-time search was NOT RUN (see Skipped below)",
                    l.modes.join(", ")
                );
            } else if !l.certified {
                let _ = writeln!(
                    o,
                    "Theorem 3 on {}: no certificate (a mode is not Hurwitz or the LMIs are infeasible)",
                    l.modes.join(", ")
                );
            } else if l.common_exists {
                let _ = writeln!(
                    o,
                    "Theorem 3 on {}: a common Lyapunov function exists, α = {} 1/s; any switching is stable (schedule dwell {dwell})",
                    l.modes.join(", "),
                    num(l.alpha)
                );
            } else {
                let _ = writeln!(
                    o,
                    "Theorem 3 on {}: no common Lyapunov function; α = {} 1/s, μ = {}, τ* = {} s; schedule dwell {dwell}: {}",
                    l.modes.join(", "),
                    num(l.alpha),
                    num(l.mu),
                    l.min_dwell_s.map_or("–".into(), num),
                    if l.dwell_ok { "τ_d > τ*, certified" } else { "NOT certified" }
                );
            }
            let _ = writeln!(
                o,
                "  certificate re-checked with plain eigenvalues: {}",
                if l.check.ok { "ok" } else { "FAILED" }
            );
        }
    }
    if !r.skipped.is_empty() {
        let _ = writeln!(o);
        let _ = writeln!(o, "Skipped (not computed, or only in part):");
        for s in &r.skipped {
            let _ = writeln!(o, "  - {} on {}: {}", part_name(s.part), s.topologies.join(", "), s.reason);
        }
    }
    let _ = writeln!(o);
    let _ = writeln!(o, "Verdict: {}", verdict(r));
    o
}

fn part_name(p: Part) -> &'static str {
    match p {
        Part::Theorem1 => "Theorem 1(b)",
        Part::SampledData => "sampled data",
        Part::Theorem3 => "Theorem 3",
    }
}

pub fn verdict(r: &AnalysisReport) -> String {
    let failing: Vec<&str> =
        r.topologies.iter().filter(|t| t.theorem1.is_some_and(|t| !t.holds)).map(|t| t.name.as_str()).collect();
    if !failing.is_empty() {
        return format!("not certified — Theorem 1 fails on {}.", failing.join(", "));
    }
    let undecided: Vec<&str> = r.topologies.iter().filter(|t| t.theorem1.is_none()).map(|t| t.name.as_str()).collect();
    if !undecided.is_empty() {
        return format!(
            "not certified — Theorem 1 was not decided on {} (spectrum not computed at this size).",
            undecided.join(", ")
        );
    }
    if !r.feasibility.holds {
        return "not certified — the references are not feasible (Theorem 1(a)).".into();
    }
    let caveat = if r.continuous() {
        String::new()
    } else {
        " (but a hard phase change makes the reference jump, which Theorems 2–3 exclude)".to_string()
    };
    let unstable: Vec<String> = r
        .sampled
        .iter()
        .filter(|s| !s.check.stable)
        .map(|s| format!("{} (ρ = {})", s.name, num(s.check.spectral_radius)))
        .collect();
    let sampled = if unstable.is_empty() {
        String::new()
    } else {
        let dt = r.sampled.iter().filter_map(|s| s.check.max_stable_dt_s).fold(f64::INFINITY, f64::min);
        let fix = if dt.is_finite() { format!("; it needs dt < {} s", num(dt)) } else { String::new() };
        format!(
            " But under sample-and-hold at dt = {} s the discrete closed loop is UNSTABLE on {}: a simulation at this step diverges{fix}.",
            r.sampled[0].check.dt_s,
            unstable.join(", ")
        )
    };
    let Some(l) = &r.lyapunov else {
        // Theorem 3 skipped: a signal that never switches is a fixed topology, which Theorem 1
        // alone settles.
        if r.modes.len() == 1 {
            let rate = r
                .topologies
                .iter()
                .find(|t| t.name == r.modes[0])
                .and_then(|t| t.theorem1)
                .map_or(String::new(), |t| format!(" at decay rate {} 1/s", num(t.decay_rate)));
            return format!(
                "exponentially stable{rate}: the topology never switches and Theorem 1 holds on it (Theorem 3 was not computed and is not needed){caveat}.{sampled}"
            );
        }
        return format!(
            "not certified — Theorem 1 holds on every topology, but Theorem 3 was not computed for the switching between {} (SDP past the size limit).{sampled}",
            r.modes.join(", ")
        );
    };
    if !l.dwell_ok {
        return match l.min_dwell_s {
            Some(t) => {
                format!("not certified — the schedule switches faster than the certified dwell time τ* = {} s.", num(t))
            }
            None if l.dwell_search_skipped => "not certified — no common Lyapunov function exists, and the dwell-time search was too large to run (see Skipped).".into(),
            None => "not certified — no Lyapunov certificate was found for the topology set.".into(),
        } + &sampled;
    }
    let rate = l.guaranteed_rate.map_or(String::new(), |a| format!(" at rate {} 1/s", num(a)));
    if l.common_exists {
        format!("exponentially stable under any switching{rate}: Theorem 1 holds on every topology and a common Lyapunov function exists{caveat}.{sampled}")
    } else {
        format!("exponentially stable for this schedule{rate}: Theorem 1 holds on every topology and τ_d > τ*{caveat}.{sampled}")
    }
}

/// Runs the analysis with feedback on stderr: a warning with the time estimate when the work
/// that remains after sizing is long (over 2 s), and a progress spinner when stderr is a
/// terminal.
pub fn run_analysis(system: &System, settings: &AnalysisSettings) -> AnalysisReport {
    let plan = skein::analysis::plan(system, settings);
    let mut parts = Vec::new();
    // Every part worth naming; the warning itself only when the total is long.
    if plan.dense_spectra_s > 0.1 {
        parts.push(format!(
            "dense Laplacian spectra at N = {} ≈ {}",
            plan.agents,
            human_duration(plan.dense_spectra_s)
        ));
    }
    if plan.references_s > 0.1 {
        parts.push(format!("reference checks ≈ {}", human_duration(plan.references_s)));
    }
    if plan.sdp.run && plan.sdp.seconds_per_solve > 0.1 {
        let mut part = format!(
            "Theorem 3 SDP with {d}×{d} blocks ≈ {} per solve, one to about fifteen solves for a common Lyapunov function",
            human_duration(plan.sdp.seconds_per_solve),
            d = plan.sdp.dimension,
        );
        if plan.sdp.modes.len() > 1 && plan.sdp.dwell_allowed {
            part += &format!(
                ", and if there is none, tens of dwell-time solves of ≈ {}",
                human_duration(plan.sdp.seconds_per_dwell_solve)
            );
        }
        parts.push(part);
    }
    if plan.minimum_s() > 2.0 {
        errln!("warning: this analysis will take at least {}: {}", human_duration(plan.minimum_s()), parts.join("; "));
    }
    if !std::io::stderr().is_terminal() {
        return skein::analysis::analyze(system, settings);
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template("{spinner} {msg}  {elapsed}").expect("static template"));
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    let report = skein::analysis::analyze_with_progress(system, settings, &mut |p: Progress| {
        let msg = match (p.stage, p.total) {
            (Stage::Spectra, Some(t)) => format!("Laplacian spectra and Theorem 1: {}/{t} topologies", p.done),
            (Stage::References, _) => "reference checks".to_string(),
            (Stage::Theorem3, _) => format!("Theorem 3 SDP, solves done: {}", p.done),
            (stage, _) => format!("{stage:?}"),
        };
        bar.set_message(msg);
    });
    bar.finish_and_clear();
    report
}

/// The human report of a gain design.
pub fn design_text(scenario: &str, d: &DesignReport) -> String {
    let mut o = String::new();
    let b = &d.bounds;
    let obj = match d.objective {
        DesignObjective::MaxAlpha => "maximise the certified rate α",
        DesignObjective::MinDwell => "minimise the certified dwell time τ*",
    };
    let _ = writeln!(o, "skein design {scenario} — {obj} on {}", d.topologies.join(", "));
    let _ = writeln!(
        o,
        "  bounds: k1 ∈ [{}, {}], k2 ∈ [{}, {}], k3 ∈ [{}, {}], k4 ∈ [{}, {}]",
        b.k1.0, b.k1.1, b.k2.0, b.k2.1, b.k3.0, b.k3.1, b.k4.0, b.k4.1
    );
    let _ = writeln!(
        o,
        "  searched: {} grid points ({} satisfy Theorem 1 everywhere), {} LMI evaluations",
        d.grid_points, d.grid_feasible, d.lmi_evaluations
    );
    if d.coupling_required {
        let _ = writeln!(
            o,
            "  neighbour coupling kept: gains with k3 = k4 = 0 are not considered (the bounds allow k3 or k4 > 0)"
        );
    } else {
        let _ = writeln!(
            o,
            "  the bounds force k3 = k4 = 0: no neighbour coupling, agents track their references independently"
        );
    }
    if !d.found {
        let _ = writeln!(o, "  no gains in the box satisfy Theorem 1 on every topology with a verified certificate.");
        return o;
    }
    if let Some(dg) = &d.degenerate {
        let _ = writeln!(o, "  objective degenerate: {}; the design {} instead", dg.reason, dg.instead);
    }
    let g = &d.gains;
    let _ = writeln!(o, "  proposed: k1 = {}, k2 = {}, k3 = {}, k4 = {}", num(g.k1), num(g.k2), num(g.k3), num(g.k4));
    for (name, t) in d.topologies.iter().zip(&d.theorem1) {
        let _ = writeln!(
            o,
            "    {name}: Theorem 1 {}, decay rate {} 1/s",
            if t.holds { "holds" } else { "FAILS" },
            num(t.decay_rate)
        );
    }
    if let Some(l) = &d.lyapunov {
        if l.common_exists {
            let _ = writeln!(o, "  common Lyapunov function: α = {} 1/s (any switching)", num(l.alpha));
        } else {
            let _ = writeln!(
                o,
                "  α = {} 1/s, μ = {}, τ* = {} s",
                num(l.alpha),
                num(l.mu),
                l.min_dwell_s.map_or("–".into(), num)
            );
        }
    }
    let _ = writeln!(
        o,
        "  paste into the scenario:\n    [gains]\n    k1 = {}\n    k2 = {}\n    k3 = {}\n    k4 = {}",
        g.k1, g.k2, g.k3, g.k4
    );
    o
}

/// Parses "LO,HI" into a range.
pub fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("`{s}`: expected LO,HI"))?;
    let lo: f64 = a.trim().parse().map_err(|_| format!("`{a}` is not a number"))?;
    let hi: f64 = b.trim().parse().map_err(|_| format!("`{b}` is not a number"))?;
    if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && lo <= hi) {
        return Err(format!("`{s}`: need finite 0 ≤ LO ≤ HI"));
    }
    Ok((lo, hi))
}
