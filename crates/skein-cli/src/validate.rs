//! `skein validate FILE…`: check scenarios without running them.

use crate::load::{self, BadScenario, Overrides};
use crate::{errln, outln};
use skein::scenario::Severity;

/// Options of `skein validate`.
#[derive(Debug, Clone, Default)]
pub struct ValidateOptions {
    /// Treat warnings as errors.
    pub strict: bool,
    /// Print only problems, not the one-line summary of each valid file.
    pub quiet: bool,
}

fn count(n: usize, what: &str) -> String {
    match (n, what) {
        (1, _) => format!("1 {what}"),
        (_, "topology") => format!("{n} topologies"),
        _ => format!("{n} {what}s"),
    }
}

/// Validates every scenario in `specs` (files or built-in names), printing each problem to
/// stderr and a summary line per valid scenario to stdout. Fails with a [`BadScenario`] (exit
/// status 2) when any scenario has an error, or a warning under `strict`. The verdict covers
/// every scenario even when stdout's reader leaves early (`| head`): checking goes on, only
/// the printing stops.
pub fn run(specs: &[String], opts: &ValidateOptions) -> anyhow::Result<()> {
    let mut failed = Vec::new();
    let mut print = !opts.quiet;
    for spec in specs {
        match load::check(spec, Overrides::default()) {
            Ok(c) => {
                load::print_warnings(&c.warnings);
                let sc = &c.scenario;
                if opts.strict && !c.warnings.is_empty() {
                    errln!("error: {}: {} warnings (--strict)", c.origin, c.warnings.len());
                    failed.push(spec.clone());
                    continue;
                }
                if print {
                    let dwell = c
                        .dwell_s
                        .map_or("no switching".to_string(), |d| format!("dwell time {} s", (d * 1e9).round() / 1e9));
                    let warn = match c.warnings.len() {
                        0 => String::new(),
                        1 => ", 1 warning".into(),
                        n => format!(", {n} warnings"),
                    };
                    let printed = outln!(
                        "{}: ok — `{}`: {}, {} ({dwell}), {}, {} of {} s{warn}",
                        c.origin,
                        sc.name,
                        count(sc.agent_count(), "agent"),
                        count(sc.topologies.len(), "topology"),
                        count(sc.phases.len(), "phase"),
                        count(c.steps as usize, "step"),
                        sc.simulation.dt_s
                    );
                    match printed {
                        Err(e) if crate::out::is_stdout_closed(&e) => print = false,
                        other => other?,
                    }
                }
            }
            Err(r) => {
                for d in &r.diagnostics {
                    let tag = if d.severity == Severity::Error { "error" } else { "warning" };
                    errln!("{tag}: {d}");
                }
                failed.push(spec.clone());
            }
        }
    }
    match failed.len() {
        0 => Ok(()),
        1 if specs.len() == 1 => Err(BadScenario(format!("{}: not a valid scenario", failed[0])).into()),
        n => Err(BadScenario(format!("{n} of {} scenarios are not valid: {}", specs.len(), failed.join(", "))).into()),
    }
}
