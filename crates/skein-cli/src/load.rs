//! Finding, parsing and validating scenarios: a built-in name or a TOML file.
//!
//! Every command that takes a scenario goes through [`check_source`]: read (bounded), parse,
//! apply command-line overrides, validate ([`Scenario::check`]), and place every diagnostic in
//! the file (`FILE:LINE:COL: key.path: …`). Nothing is run, and nothing large is allocated,
//! before a scenario has passed.

use crate::diagnostics::{Located, SourceMap};
// Built-ins are the library's tables (TOML texts, and generated for `--agents N`): one list.
use skein::builtin::{FILES, GENERATED};
use skein::scenario::{Diagnostic, KeyPath, Limits, Scenario, Severity};
use skein::sim::System;
use std::io::Read;
use std::path::Path;

/// Largest scenario file read (bytes).
pub const MAX_FILE_BYTES: u64 = 16 * 1024 * 1024;

/// A scenario that failed to load: the message is complete and names the file.
#[derive(Debug)]
pub struct BadScenario(pub String);

impl std::fmt::Display for BadScenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadScenario {}

/// Settings given on the command line that replace the file's.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Overrides {
    /// `--duration` (s).
    pub duration_s: Option<f64>,
    /// `--no-trajectory`: trajectory.csv is not written, so its size is no concern.
    pub no_trajectory: bool,
    /// Choose `simulation.record_every` when the file does not set it and the trajectory
    /// would be larger than [`AUTO_RECORD_BYTES`] (`skein run`, `skein compare`).
    pub auto_record_every: bool,
}

/// Estimated size of trajectory.csv (the validation's estimate,
/// [`skein::scenario::ResourceEstimate::trajectory_bytes`]) above which a scenario file that
/// does not set `simulation.record_every` is recorded at every k-th step, k the smallest that
/// keeps the estimate at most this (bytes).
pub const AUTO_RECORD_BYTES: f64 = 100e6;

/// A `simulation.record_every` that skein chose, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoRecord {
    /// The value chosen.
    pub record_every: usize,
    /// Why, for summary.json and the printed summary (starts with "auto: ").
    pub reason: String,
}

/// summary.json's text: the run's summary, then, when skein chose `simulation.record_every`,
/// the value and why, and last `scenario_fnv1a64`, the FNV-1a 64 ([`crate::digest`]) of
/// `scenario_toml`, the scenario as it ran written as `scenario.toml` (`skein run` and the
/// Python module write the same), by which `skein report` knows the two files belong together.
pub fn summary_json(
    summary: &skein::sim::RunSummary,
    auto: Option<&AutoRecord>,
    scenario_toml: &str,
) -> serde_json::Result<String> {
    #[derive(serde::Serialize)]
    struct Written<'a> {
        #[serde(flatten)]
        summary: &'a skein::sim::RunSummary,
        #[serde(skip_serializing_if = "Option::is_none")]
        record_every: Option<usize>,
        #[serde(skip_serializing_if = "Option::is_none")]
        record_every_chosen: Option<&'a str>,
        scenario_fnv1a64: String,
    }
    serde_json::to_string_pretty(&Written {
        summary,
        record_every: auto.map(|a| a.record_every),
        record_every_chosen: auto.map(|a| a.reason.as_str()),
        scenario_fnv1a64: crate::digest::fnv1a64(scenario_toml.as_bytes()),
    })
}

/// What summary.json holds beside the [`skein::sim::RunSummary`] (see [`summary_json`]), as
/// read back; absent fields are `None` (an older skein's summary has no hash).
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
pub struct SummaryExtras {
    /// `simulation.record_every`, when skein chose it.
    pub record_every: Option<usize>,
    /// FNV-1a 64 of the scenario.toml the run wrote.
    pub scenario_fnv1a64: Option<String>,
}

/// Whether the scenario `text` sets `simulation.record_every` itself.
fn sets_record_every(text: &str) -> bool {
    toml::from_str::<toml::Table>(text)
        .ok()
        .is_some_and(|t| t.get("simulation").and_then(|s| s.get("record_every")).is_some())
}

/// Chooses `record_every` for `sc` (which records every step) when its trajectory would be
/// larger than [`AUTO_RECORD_BYTES`], and sets it.
fn auto_record(sc: &mut Scenario) -> Option<AutoRecord> {
    let est = sc.resources();
    // (NaN estimates, from settings validation rejects, choose nothing.)
    let large = est.trajectory_bytes.partial_cmp(&AUTO_RECORD_BYTES) == Some(std::cmp::Ordering::Greater);
    if sc.simulation.record_every != 1 || !large || est.samples < 2.0 {
        return None;
    }
    // Bytes per recorded sample, and the samples the cap allows: steps / k + 1 of them.
    let per_sample = est.trajectory_bytes / est.samples;
    let allowed = (AUTO_RECORD_BYTES / per_sample).floor() - 1.0;
    if allowed.is_nan() || allowed < 1.0 {
        return None; // not even two samples fit: decimating cannot help
    }
    let k = (est.steps / allowed).ceil().max(2.0);
    if !(k.is_finite() && k < usize::MAX as f64) {
        return None;
    }
    let k = k as usize;
    sc.simulation.record_every = k;
    let after = sc.resources().trajectory_bytes;
    let reason = format!(
        "auto: simulation.record_every is not set and trajectory.csv would be about {:.0} MB recording every step \
         ({} agents, {} samples); recording one step in {k} keeps it to about {:.0} MB (at most {:.0} MB); \
         set simulation.record_every to choose",
        est.trajectory_bytes / 1e6,
        est.agents,
        est.samples,
        after / 1e6,
        AUTO_RECORD_BYTES / 1e6,
    );
    Some(AutoRecord { record_every: k, reason })
}

impl Overrides {
    /// The validation limits under these overrides.
    fn limits(&self) -> Limits {
        let mut limits = Limits::default();
        if self.no_trajectory {
            limits.warn_trajectory_bytes = f64::INFINITY;
        }
        limits
    }
}

/// A scenario that passed validation.
#[derive(Debug)]
pub struct Checked {
    /// Where it came from (file path or `<built-in NAME>`).
    pub origin: String,
    /// The scenario, overrides applied.
    pub scenario: Scenario,
    /// Warnings, placed in the file.
    pub warnings: Vec<Located>,
    /// Steps of the run.
    pub steps: u64,
    /// Dwell time τ_d of the realised switching signal (s), if it switches.
    pub dwell_s: Option<f64>,
    /// `simulation.record_every` as skein chose it ([`Overrides::auto_record_every`]).
    pub auto_record: Option<AutoRecord>,
}

/// A scenario that did not: every diagnostic (errors and warnings), placed in the file.
#[derive(Debug)]
pub struct Rejected {
    /// Where it came from.
    pub origin: String,
    /// Errors and warnings, errors first.
    pub diagnostics: Vec<Located>,
}

impl Rejected {
    /// One error at `origin`, with no place in a text and no key path.
    pub fn one(origin: &str, detail: impl Into<String>) -> Self {
        Self {
            origin: origin.to_string(),
            diagnostics: vec![Located {
                severity: Severity::Error,
                origin: origin.to_string(),
                line_col: None,
                path: String::new(),
                detail: detail.into(),
                snippet: None,
            }],
        }
    }

    /// The errors.
    pub fn errors(&self) -> impl Iterator<Item = &Located> {
        self.diagnostics.iter().filter(|d| d.severity == Severity::Error)
    }

    /// The whole report as one message: the first error, then each further one on its own
    /// `error:` line (the caller prints the first `error: `).
    pub fn message(&self) -> String {
        let mut out = String::new();
        let errors: Vec<&Located> = self.errors().collect();
        for (k, d) in errors.iter().enumerate() {
            if k > 0 {
                out.push_str("\nerror: ");
            }
            out.push_str(&d.to_string());
        }
        if errors.len() > 1 {
            out.push_str(&format!("\n{}: {} errors", self.origin, errors.len()));
        }
        out
    }
}

impl From<Rejected> for BadScenario {
    fn from(r: Rejected) -> Self {
        BadScenario(r.message())
    }
}

/// "not a built-in scenario (built-ins: …)", with the closest name to `spec` when there is one.
pub fn not_builtin(spec: &str) -> String {
    let names = Scenario::builtin_names();
    let mut msg = format!("not a built-in scenario (built-ins: {})", names.join(", "));
    if let Some(s) = skein::scenario::did_you_mean(spec, names.iter().copied()) {
        msg += &format!("; did you mean `{s}`?");
    }
    msg
}

/// Reads `spec`: a built-in scenario name, or a path to a TOML file (at most
/// [`MAX_FILE_BYTES`], UTF-8). Returns (origin, text).
pub fn read_source(spec: &str) -> Result<(String, String), Rejected> {
    if let Some((name, text)) = FILES.iter().find(|(n, _)| *n == spec) {
        return Ok((format!("<built-in {name}>"), text.to_string()));
    }
    let path = Path::new(spec);
    if !path.exists() {
        return Err(Rejected::one(spec, format!("no such file, and {}", not_builtin(spec))));
    }
    if path.is_dir() {
        return Err(Rejected::one(spec, "is a folder, not a scenario file"));
    }
    let file = std::fs::File::open(path).map_err(|e| Rejected::one(spec, format!("cannot read: {e}")))?;
    // Bounded read: special files (pipes, /dev/zero) have no meaningful length.
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Rejected::one(spec, format!("cannot read: {e}")))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(Rejected::one(
            spec,
            format!("too large for a scenario file: expected at most {} MiB, found more", MAX_FILE_BYTES >> 20),
        ));
    }
    let text = text_of(spec, bytes)?;
    Ok((spec.to_string(), text))
}

/// UTF-8 text of `bytes`, or a message naming where it stops being text.
pub fn text_of(origin: &str, bytes: Vec<u8>) -> Result<String, Rejected> {
    String::from_utf8(bytes).map_err(|e| {
        let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let text = String::from_utf8_lossy(good);
        let line = text.matches('\n').count() + 1;
        let col = text.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        let mut r = Rejected::one(origin, "not UTF-8 text: a scenario file must be UTF-8 encoded TOML");
        r.diagnostics[0].line_col = Some((line, col));
        r
    })
}

/// Parses, applies `overrides` and validates `text`; `origin` names it in messages.
pub fn check_source(origin: &str, text: &str, overrides: Overrides) -> Result<Checked, Rejected> {
    check_source_system(origin, text, overrides).map(|(checked, _)| checked)
}

/// [`check_source`], also returning the system validation assembled (so that a caller who
/// runs it does not build it again).
pub fn check_source_system(origin: &str, text: &str, overrides: Overrides) -> Result<(Checked, System), Rejected> {
    let mut sc = match deserialize(origin, text) {
        Ok(sc) => sc,
        Err(d) => return Err(Rejected { origin: origin.to_string(), diagnostics: vec![*d] }),
    };
    let mut overridden: Vec<(KeyPath, &str)> = Vec::new();
    if let Some(d) = overrides.duration_s {
        sc.simulation.duration_s = d;
        overridden.push((KeyPath::parse("simulation.duration_s"), "--duration"));
    }
    let auto = if overrides.auto_record_every && !sets_record_every(text) { auto_record(&mut sc) } else { None };
    let map = SourceMap::new(text);
    let place = |d: &Diagnostic| match overridden.iter().find(|(p, _)| *p == d.path) {
        Some((_, flag)) => Located {
            severity: d.severity,
            origin: flag.to_string(),
            line_col: None,
            path: d.path.to_string(),
            detail: d.detail(),
            snippet: None,
        },
        None => map.place(origin, d),
    };
    match sc.check_with(&overrides.limits()) {
        Ok((system, v)) => {
            let warnings = v.warnings().map(place).collect();
            let checked = Checked {
                origin: origin.to_string(),
                steps: system.steps(),
                dwell_s: system.schedule().dwell_time(),
                scenario: sc,
                warnings,
                auto_record: auto,
            };
            Ok((checked, system))
        }
        Err(e) => {
            let mut diagnostics: Vec<Located> = e.0.errors().map(place).collect();
            diagnostics.extend(e.0.warnings().map(place));
            Err(Rejected { origin: origin.to_string(), diagnostics })
        }
    }
}

/// [`check_source`] on raw bytes (checks UTF-8 first).
pub fn check_bytes(origin: &str, bytes: &[u8], overrides: Overrides) -> Result<Checked, Rejected> {
    let text = text_of(origin, bytes.to_vec())?;
    check_source(origin, &text, overrides)
}

/// Reads and checks `spec` with `overrides`.
pub fn check(spec: &str, overrides: Overrides) -> Result<Checked, Rejected> {
    check_sized(spec, None, overrides)
}

/// [`check`], with `agents` sizing a generated built-in ([`GENERATED`]); refused for any
/// other scenario. A generated scenario has no text, so its diagnostics name key paths only.
pub fn check_sized(spec: &str, agents: Option<usize>, overrides: Overrides) -> Result<Checked, Rejected> {
    let Some((name, make, default)) = GENERATED.iter().find(|g| g.0 == spec) else {
        if agents.is_some() {
            let names: Vec<&str> = GENERATED.iter().map(|g| g.0).collect();
            return Err(Rejected::one(spec, format!("--agents applies only to {}", names.join(", "))));
        }
        let (origin, text) = read_source(spec)?;
        return check_source(&origin, &text, overrides);
    };
    let origin = format!("<built-in {name}>");
    let n = agents.unwrap_or(*default);
    if n == 0 {
        return Err(Rejected::one(&origin, "--agents must be at least 1"));
    }
    let mut sc = make(n);
    let mut flagged = Vec::new();
    if let Some(d) = overrides.duration_s {
        sc.simulation.duration_s = d;
        flagged.push(KeyPath::parse("simulation.duration_s"));
    }
    let place = |d: &Diagnostic| Located {
        severity: d.severity,
        origin: if flagged.contains(&d.path) { "--duration".to_string() } else { origin.clone() },
        line_col: None,
        path: d.path.to_string(),
        detail: d.detail(),
        snippet: None,
    };
    match sc.check_with(&overrides.limits()) {
        Ok((system, v)) => Ok(Checked {
            origin: origin.clone(),
            steps: system.steps(),
            dwell_s: system.schedule().dwell_time(),
            warnings: v.warnings().map(place).collect(),
            scenario: sc,
            // A generated scenario sets its own record_every.
            auto_record: None,
        }),
        Err(e) => {
            let mut diagnostics: Vec<Located> = e.0.errors().map(place).collect();
            diagnostics.extend(e.0.warnings().map(place));
            Err(Rejected { origin, diagnostics })
        }
    }
}

/// Parses TOML text into a scenario without semantic validation; `origin` names the file.
pub fn parse(origin: &str, text: &str) -> Result<Scenario, BadScenario> {
    deserialize(origin, text).map_err(|d| BadScenario(d.to_string()))
}

/// `toml::from_str`, recording the key path where serde failed, for the message.
fn deserialize(origin: &str, text: &str) -> Result<Scenario, Box<Located>> {
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let at = crate::diagnostics::key_path(e.path());
        Box::new(SourceMap::new(text).from_toml_error(origin, e.inner(), &at))
    })
}

/// Prints warnings to stderr, one `warning:` block each.
pub fn print_warnings(warnings: &[Located]) {
    for w in warnings {
        crate::errln!("warning: {w}");
    }
}

/// Loads and validates `spec` (a built-in name or a file), printing any warnings to stderr.
pub fn load_with(spec: &str, overrides: Overrides) -> Result<(String, Scenario), BadScenario> {
    load_sized(spec, None, overrides)
}

/// [`load_with`], with `agents` sizing a generated built-in (`run --agents`).
pub fn load_sized(spec: &str, agents: Option<usize>, overrides: Overrides) -> Result<(String, Scenario), BadScenario> {
    let checked = check_sized(spec, agents, overrides)?;
    print_warnings(&checked.warnings);
    Ok((checked.scenario.name.clone(), checked.scenario))
}

/// [`load_sized`] for a run: with [`Overrides::auto_record_every`], and the record_every
/// chosen, if skein chose it.
pub fn load_for_run(
    spec: &str,
    agents: Option<usize>,
    overrides: Overrides,
) -> Result<(String, Scenario, Option<AutoRecord>), BadScenario> {
    let checked = check_sized(spec, agents, Overrides { auto_record_every: true, ..overrides })?;
    print_warnings(&checked.warnings);
    Ok((checked.scenario.name.clone(), checked.scenario, checked.auto_record))
}

/// Loads and validates `spec` (a built-in name or a file), printing any warnings to stderr.
pub fn load(spec: &str) -> anyhow::Result<(String, Scenario)> {
    Ok(load_with(spec, Overrides::default())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deserialization error is placed by serde's own key path: toml's span alone is the
    /// whole array of tables inside a tagged element, or a header outside the parent's span, and
    /// searching it named the first element or a lookalike value elsewhere.
    #[test]
    fn deserialization_errors_are_placed_at_serdes_key_path() {
        let base = include_str!("../tests/malformed/valid-base.toml");
        let first =
            |text: &str| check_source("t.toml", text, Overrides::default()).unwrap_err().diagnostics[0].headline();
        let polygon =
            "shape = { kind = \"polygon\", radius = 3.0 }\ntransition = { kind = \"smooth\", duration_s = 4.0 }\n";
        assert!(base.contains(polygon) && base.contains("name = \"ring\"\n"));
        let line = |text: &str, what: &str| text[..text.find(what).unwrap()].matches('\n').count() + 1;

        // A `true` in a sub-table, with another `true` earlier in the file.
        let sub =
            "transition = { kind = \"smooth\", duration_s = 4.0 }\n[phases.shape]\nkind = \"polygon\"\nradius = true\n";
        let text = base.replace(polygon, sub).replace("name = \"ring\"\n", "name = \"ring\"\nbidirectional = true\n");
        let l = line(&text, "radius = true");
        assert_eq!(
            first(&text),
            format!("t.toml:{l}:10: phases[1].shape.radius: wrong type: expected a number, found boolean `true`")
        );

        // A sub-table without its tag: the path names it.
        let text = base.replace(polygon, &sub.replace("kind = \"polygon\"\n", ""));
        let l = line(&text, "[phases.shape]");
        assert!(
            first(&text).starts_with(&format!("t.toml:{l}:1: phases[1].shape: missing required key `kind`")),
            "{}",
            first(&text)
        );

        // The second of two tagged elements.
        let text = base.replace("name = \"ring\"\n", "name = 1979-05-27\n");
        let l = line(&text, "[[topologies]]\nkind = \"ring\"");
        assert_eq!(first(&text), format!("t.toml:{l}:1: topologies[1]: wrong type: expected a string, found a table"));
    }

    /// record_every is chosen only for a file that does not set it and whose trajectory would
    /// pass the cap: the smallest k that keeps the estimate under it, said with the numbers.
    #[test]
    fn record_every_is_chosen_only_when_unset_and_large() {
        let text = FILES.iter().find(|f| f.0 == "paper").unwrap().1;
        assert!(!sets_record_every(text) && text.contains("[simulation]\n"));
        let run = |text: &str, duration_s: Option<f64>, auto: bool| {
            let o = Overrides { duration_s, auto_record_every: auto, ..Default::default() };
            check_source("paper.toml", text, o).unwrap()
        };
        // The paper as shipped: 7 MB, untouched.
        assert_eq!(run(text, None, true).auto_record, None);
        assert_eq!(run(text, None, true).scenario.simulation.record_every, 1);
        // 2000 s at dt = 0.01: 200 001 samples of 5 agents, about 300 MB.
        let long = run(text, Some(2000.0), true);
        let a = long.auto_record.clone().expect("chosen");
        let est = |k: usize| {
            let mut sc = long.scenario.clone();
            sc.simulation.record_every = k;
            sc.resources().trajectory_bytes
        };
        assert!(est(1) > AUTO_RECORD_BYTES);
        assert!(est(a.record_every) <= AUTO_RECORD_BYTES && est(a.record_every - 1) > AUTO_RECORD_BYTES, "{a:?}");
        assert_eq!(a.record_every, 4);
        assert_eq!(long.scenario.simulation.record_every, a.record_every);
        assert!(a.reason.starts_with("auto: ") && a.reason.contains("one step in 4"), "{}", a.reason);
        // Not asked for (validate, analyze), or set in the file, even to 1: never changed.
        assert_eq!(run(text, Some(2000.0), false).scenario.simulation.record_every, 1);
        let set = text.replace("[simulation]\n", "[simulation]\nrecord_every = 1\n");
        assert!(sets_record_every(&set));
        let explicit = run(&set, Some(2000.0), true);
        assert_eq!((explicit.auto_record, explicit.scenario.simulation.record_every), (None, 1));
        // A generated scenario sets its own (sphere-swap: 10).
        let o = Overrides { auto_record_every: true, ..Default::default() };
        let c = check_sized("sphere-swap", Some(2000), o).unwrap();
        assert_eq!((c.auto_record, c.scenario.simulation.record_every), (None, 10));
    }

    /// The size warning of trajectory.csv is given unless the run does not write it.
    #[test]
    fn trajectory_size_warning_only_when_it_is_written() {
        let size = |no_trajectory| {
            let o = Overrides { no_trajectory, ..Default::default() };
            let c = check_sized("sphere-swap", Some(10_000), o).unwrap();
            c.warnings.iter().filter(|w| w.to_string().contains("trajectory.csv will be very large")).count()
        };
        assert_eq!(size(false), 1);
        assert_eq!(size(true), 0);
    }
}
