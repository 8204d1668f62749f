//! `skein analyze` and `skein design`: the stability analysis of SPEC §5 as tables and JSON.

use anyhow::Result;
use skein::analysis::AnalysisReport;
use skein::stability::{DesignObjective, DesignReport};
use std::fmt::Write;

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

/// The human report: a table per topology, the reference checks, Theorem 3, a verdict.
pub fn analysis_text(r: &AnalysisReport) -> String {
    let mut o = String::new();
    let g = &r.gains;
    let n = r.topologies.first().map_or(0, |t| t.agents);
    let _ = writeln!(
        o,
        "skein analyze {} — {n} agents, gains k1 = {}, k2 = {}, k3 = {}, k4 = {}",
        r.scenario, g.k1, g.k2, g.k3, g.k4
    );
    for t in &r.topologies {
        let _ = writeln!(o);
        let roots: Vec<String> = t.roots.iter().map(|x| x.to_string()).collect();
        let tree = if t.spanning_tree { format!("yes, roots {}", roots.join(", ")) } else { "NO".into() };
        let _ = writeln!(o, "Topology {} — spanning tree: {tree}", t.name);
        let _ = writeln!(o, "  {:<22} {:>10} {:>12} {:>24}  Lemma 2", "eigenvalue λ of L", "m1", "m2", "slowest root");
        for c in &t.checks {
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
        // `check_topology` has no size limit, so the verdict is always there.
        let Some(th) = &t.theorem1 else { continue };
        let _ = writeln!(
            o,
            "  Theorem 1(b): {} (min margin {}, decay rate {} 1/s)",
            if th.holds { "holds" } else { "FAILS" },
            num(th.min_margin),
            num(th.decay_rate)
        );
    }
    let _ = writeln!(o);
    let f = &r.feasibility;
    let _ = writeln!(
        o,
        "References (Theorem 1(a)): {} — max ‖r_v − dr_p/dt‖ = {} m/s, max ‖r_a − dr_v/dt‖ = {} m/s²",
        if f.holds { "feasible" } else { "NOT feasible" },
        num(f.max_velocity_mismatch),
        num(f.max_acceleration_mismatch)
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
    let l = &r.lyapunov;
    let _ = writeln!(o);
    let dwell = l.schedule_dwell_s.map_or("no switching".to_string(), |d| format!("{} s", num(d)));
    if !l.certified {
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
    let _ =
        writeln!(o, "  certificate re-checked with plain eigenvalues: {}", if l.check.ok { "ok" } else { "FAILED" });
    let _ = writeln!(o);
    let _ = writeln!(o, "Verdict: {}", verdict(r));
    o
}

fn verdict(r: &AnalysisReport) -> String {
    let failing: Vec<&str> =
        r.topologies.iter().filter(|t| !t.theorem1.is_some_and(|t| t.holds)).map(|t| t.name.as_str()).collect();
    let l = &r.lyapunov;
    if !failing.is_empty() {
        return format!("not certified — Theorem 1 fails on {}.", failing.join(", "));
    }
    if !r.feasibility.holds {
        return "not certified — the references are not feasible (Theorem 1(a)).".into();
    }
    if !l.dwell_ok {
        return match l.min_dwell_s {
            Some(t) => {
                format!("not certified — the schedule switches faster than the certified dwell time τ* = {} s.", num(t))
            }
            None => "not certified — no Lyapunov certificate was found for the topology set.".into(),
        };
    }
    let rate = l.guaranteed_rate.map_or(String::new(), |a| format!(" at rate {} 1/s", num(a)));
    let caveat = if r.continuous() {
        ""
    } else {
        " (but a hard phase change makes the reference jump, which Theorems 2–3 exclude)"
    };
    if l.common_exists {
        format!("exponentially stable under any switching{rate}: Theorem 1 holds on every topology and a common Lyapunov function exists{caveat}.")
    } else {
        format!("exponentially stable for this schedule{rate}: Theorem 1 holds on every topology and τ_d > τ*{caveat}.")
    }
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
    if !d.found {
        let _ = writeln!(o, "  no gains in the box satisfy Theorem 1 on every topology with a verified certificate.");
        return o;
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
