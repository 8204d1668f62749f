//! `skein init [PATH] [--template NAME]`: write a commented starter scenario.
//!
//! The `full` template shows every key with its default. Its hand-written head
//! (`templates/full.toml`: name, gains, agents, topologies, switching, phases) is followed by
//! the `[safety]`, `[safety.deadlock]` and `[simulation]` tables rendered here from the defaults
//! in code — [`SafetySettings::default()`] (with its [`DeadlockSettings`]) and the serde
//! defaults of [`SimSettings`] — so the values shown are the values skein uses. Only each key's
//! comment is kept by hand ([`SAFETY_KEYS`], [`DEADLOCK_KEYS`], [`SIMULATION_KEYS`]); a key
//! without one is still rendered, and the tests fail naming it.
//!
//! [`DeadlockSettings`]: skein::safety::DeadlockSettings

use crate::atomic::AtomicFile;
use crate::load::BadScenario;
use crate::{errln, out};
use anyhow::Context;
use serde_json::Value;
use skein::safety::SafetySettings;
use skein::sim::SimSettings;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Where a template's text comes from.
#[derive(Debug, Clone, Copy)]
pub enum Source {
    /// A shipped file, as is.
    Text(&'static str),
    /// `templates/full.toml` followed by the tables rendered from the defaults ([`full`]).
    Full,
}

/// Templates: (name, what it shows, text). Every one validates without warnings (tested).
pub const TEMPLATES: &[(&str, &str, Source)] = &[
    (
        "basic",
        "four agents: a line that turns into a square, ring/star topologies (the default)",
        Source::Text(include_str!("../templates/basic.toml")),
    ),
    ("full", "every key of the format with its default value, commented", Source::Full),
    (
        "paper",
        "the paper's five-UAV simulation (docs/model.md §8)",
        Source::Text(include_str!("../../../scenarios/paper.toml")),
    ),
    (
        "head-on",
        "four agents swapping places on a line: a symmetric deadlock",
        Source::Text(include_str!("../../../scenarios/head-on.toml")),
    ),
    (
        "obstacles",
        "a formation flying past static obstacles above a floor",
        Source::Text(include_str!("../../../scenarios/obstacles.toml")),
    ),
];

/// How the full template documents one key of a rendered table.
#[derive(Debug, Clone, Copy)]
pub struct KeyDoc {
    /// The key.
    pub key: &'static str,
    /// Its comment.
    pub doc: &'static str,
    /// For a key unset by default (`None`): a value to show, commented out.
    pub example: Option<&'static str>,
}

const fn key(key: &'static str, doc: &'static str) -> KeyDoc {
    KeyDoc { key, doc, example: None }
}

const fn unset(key: &'static str, example: &'static str, doc: &'static str) -> KeyDoc {
    KeyDoc { key, doc, example: Some(example) }
}

/// The comments of `[safety]` ([`SafetySettings`]), in the order shown.
pub const SAFETY_KEYS: &[KeyDoc] = &[
    key("enabled", "whether the filter runs; the metrics are measured either way"),
    key("cbf", "or \"braking\" (braking-distance barrier; needs accel_max), or \"backup\" (jointly feasible; a bound for every agent)"),
    key("gamma", "decay rate γ (1/s)"),
    key("safety_distance_m", "D_s (m)"),
    unset("sensing_range_m", "10.0", "R_sense (m); unset: unlimited"),
    unset("accel_max", "5.0", "per-axis bound for every agent (m/s²); unset: none"),
    key("mode", "or \"decentralized\" (one QP per agent)"),
    key("solver", "or \"clarabel\" (the general conic solver, the oracle)"),
    key("share", "decentralized: the lower index's share ρ of each pair's bound (the other takes 1 − ρ), in (0, 1)"),
    key("share_rule", "or \"brake\": split each pair's bound around a braking fallback"),
    key("slack_weight", "weight of the slack when a QP is infeasible"),
    key("obstacles", "[{ centre = [x, y, z], radius = r }] (m)"),
    unset("altitude_min_m", "0.5", "floor (m); unset: none"),
    unset("altitude_max_m", "50.0", "ceiling (m); unset: none"),
    unset("speed_max_mps", "8.0", "speed limit ‖v_i‖ ≤ v_max (m/s); unset: none"),
    key("sensing_speed_limit", "with a sensing range, hold agents to the speed the range can protect (false: off)"),
    unset(
        "robust",
        "{ position_error_m = 0.1, velocity_error_mps = 0.1, disturbance_mps2 = 0.5 }",
        "second-order barrier on measured states, tightened for these error and disturbance bounds (docs/model.md §7.10); unset: none",
    ),
];

/// The comments of `[safety.deadlock]` ([`skein::safety::DeadlockSettings`]).
pub const DEADLOCK_KEYS: &[KeyDoc] = &[
    key("enabled", "whether stalls are detected and resolved"),
    key("error_m", "tracking error above which an agent can be stalled (m)"),
    key("progress_mps", "closing speed on the reference below which there is no progress (m/s)"),
    key("modification_mps2", "filter modification ‖u* − û‖ that counts as blocking (m/s²)"),
    key("hold_s", "how long a stall must last to be a deadlock (s)"),
    key("lateral_gain", "lateral acceleration as a multiple of ‖û‖"),
    key("max_accel_mps2", "largest lateral acceleration (m/s²)"),
    key("max_s", "longest one resolution pushes (s)"),
    key("proximity", "a stall counts only while the blocker is within (1 + proximity)·D_s"),
];

/// The comments of `[simulation]` ([`SimSettings`]).
pub const SIMULATION_KEYS: &[KeyDoc] = &[
    key("dt_s", "control step dt (s)"),
    key("duration_s", "required: the horizon (s), a multiple of dt_s"),
    key("record_every", "record every this many steps"),
    key(
        "windows",
        "steady-state windows [start, end) (s) whose largest tracking error is reported, e.g. [[15.0, 20.0]]",
    ),
    key("seed", "seed of every random topology or switching signal without its own seed, and of every perturbation"),
];

/// The duration of the full template's run (s): `duration_s` has no default.
pub const FULL_DURATION_S: f64 = 20.0;

/// The `[simulation]` settings the full template shows: the serde defaults, with
/// [`FULL_DURATION_S`].
pub fn full_simulation() -> SimSettings {
    toml::from_str(&format!("duration_s = {FULL_DURATION_S:?}")).expect("duration_s is the one required key")
}

/// The full template: `templates/full.toml` and the rendered `[safety]`, `[safety.deadlock]`
/// and `[simulation]` tables.
pub fn full() -> String {
    let mut o = include_str!("../templates/full.toml").to_string();
    let safety = serde_json::to_value(SafetySettings::default()).expect("settings serialize");
    let sim = serde_json::to_value(full_simulation()).expect("settings serialize");
    o.push('\n');
    table(
        &mut o,
        "safety",
        "the CBF-QP safety filter (docs/model.md §7); every key may be left out",
        &safety,
        SAFETY_KEYS,
    );
    if let Some(d) = safety.get("deadlock") {
        o.push('\n');
        table(&mut o, "safety.deadlock", "the stall rule (a roundabout nudge)", d, DEADLOCK_KEYS);
    }
    o.push('\n');
    table(&mut o, "simulation", "required", &sim, SIMULATION_KEYS);
    o
}

/// One `[header]` table of `values` (a serialized settings struct), keys in the order of `docs`
/// and then any key `docs` lacks; sub-tables are left to the caller. `None` values are shown
/// commented out, with the documented example.
fn table(o: &mut String, header: &str, about: &str, values: &Value, docs: &[KeyDoc]) {
    let _ = writeln!(o, "{:<31} # {about}", format!("[{header}]"));
    let Some(values) = values.as_object() else { return };
    let undocumented = values.keys().filter(|k| !docs.iter().any(|d| d.key == k.as_str()));
    let keys: Vec<&str> = docs
        .iter()
        .map(|d| d.key)
        .filter(|k| values.contains_key(*k))
        .chain(undocumented.map(String::as_str))
        .collect();
    for k in keys {
        let v = &values[k];
        if v.is_object() {
            continue;
        }
        let doc = docs.iter().find(|d| d.key == k);
        let comment = doc.map_or("(not documented yet)", |d| d.doc);
        let line = match (v, doc.and_then(|d| d.example)) {
            (Value::Null, example) => format!("# {k} = {}", example.unwrap_or("…")),
            (v, _) => format!("{k} = {}", toml_value(v)),
        };
        let _ = writeln!(o, "{line:<31} # {comment}");
    }
}

/// `v` as a TOML value (inline).
fn toml_value(v: &Value) -> String {
    toml::Value::try_from(v).map_or_else(|e| format!("\"<{e}>\""), |t| t.to_string())
}

/// The template's text with `name` set (the first top-level `name = …` line replaced).
pub fn render(template: &str, name: Option<&str>) -> Option<String> {
    let (_, _, source) = TEMPLATES.iter().find(|(n, _, _)| *n == template)?;
    let text = match source {
        Source::Text(t) => t.to_string(),
        Source::Full => full(),
    };
    let Some(name) = name else { return Some(text) };
    let mut done = false;
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        if !done && line.starts_with("name = ") {
            out.push_str(&format!("name = {name:?}"));
            done = true;
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    Some(out)
}

/// A scenario name from a file stem, when it is a plain one.
fn name_from(path: &Path) -> Option<String> {
    let stem = path.file_stem()?.to_str()?;
    let ok = !stem.is_empty()
        && stem.len() <= 100
        && stem.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        && stem != "scenario";
    ok.then(|| stem.to_string())
}

/// Runs `skein init`. Writes to `path` (default `scenario.toml`; `-` is stdout), refusing to
/// overwrite an existing file without `force`. With `list`, prints the templates.
/// A template that does not exist or a file that exists is a [`BadScenario`] (exit status 2);
/// a failed write is an I/O error (exit status 1). The file is written whole or not at all
/// ([`crate::atomic`]).
pub fn run(path: Option<&Path>, template: &str, force: bool, list: bool) -> anyhow::Result<()> {
    if list {
        for (name, what, _) in TEMPLATES {
            crate::outln!("{name:<10} {what}")?;
        }
        return Ok(());
    }
    if !TEMPLATES.iter().any(|(n, _, _)| *n == template) {
        let names: Vec<&str> = TEMPLATES.iter().map(|(n, _, _)| *n).collect();
        let hint = skein::scenario::did_you_mean(template, names.iter().copied())
            .map_or(String::new(), |s| format!("; did you mean `{s}`?"));
        return Err(BadScenario(format!(
            "--template {template}: unknown template: expected one of {}{hint}",
            names.join(", ")
        ))
        .into());
    }
    let path = path.unwrap_or(Path::new("scenario.toml"));
    if path == Path::new("-") {
        return out!("{}", render(template, None).expect("template exists"));
    }
    let text = render(template, name_from(path).as_deref()).expect("template exists");
    let exists = || BadScenario(format!("{}: already exists (pass --force to overwrite it)", path.display()));
    if path.exists() && !force {
        return Err(exists().into());
    }
    let mut file = if force { AtomicFile::create(path) } else { AtomicFile::create_new(path) }?;
    file.write_all(text.as_bytes()).with_context(|| format!("cannot write {}", path.display()))?;
    if let Err(e) = file.commit() {
        // Created by someone else since the check above: still not ours to overwrite.
        let raced = e.downcast_ref::<std::io::Error>().is_some_and(|e| e.kind() == std::io::ErrorKind::AlreadyExists);
        return Err(if raced && !force { exists().into() } else { e });
    }
    errln!("wrote {} (template `{template}`); check it with `skein validate {}`", path.display(), path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use skein::safety::DeadlockSettings;

    /// The keys of a serialized settings struct, `None` fields included, sub-tables as
    /// `table.key`.
    fn keys(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
        for (k, v) in v.as_object().expect("a table") {
            match v {
                Value::Object(_) => keys(&format!("{prefix}{k}."), v, out),
                _ => out.push((format!("{prefix}{k}"), v.clone())),
            }
        }
    }

    /// The key lines of each `[table]` of a TOML text: (table, key, commented out, comment).
    fn key_lines(text: &str) -> Vec<(String, String, bool, String)> {
        let mut table = String::new();
        let mut out = Vec::new();
        for line in text.lines() {
            if let Some(h) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
                table = h.trim_matches(['[', ']']).to_string();
                continue;
            }
            let (commented, body) = match line.strip_prefix("# ") {
                Some(b) => (true, b),
                None => (false, line),
            };
            let Some((k, rest)) = body.split_once(" = ") else { continue };
            if k.contains(' ') || k.is_empty() {
                continue;
            }
            let comment = rest.split_once(" # ").map_or("", |(_, c)| c).trim().to_string();
            out.push((table.clone(), k.to_string(), commented, comment));
        }
        out
    }

    /// Regression: the template once claimed defaults but set `solver = "clarabel"` and
    /// omitted keys. Parsed back, its safety, deadlock and simulation settings equal the
    /// defaults in code, field by field.
    #[test]
    fn full_template_values_are_the_defaults() {
        let text = render("full", None).unwrap();
        let sc = crate::load::parse("full", &text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        let (mut got, mut want) = (Vec::new(), Vec::new());
        keys("safety.", &serde_json::to_value(&sc.safety).unwrap(), &mut got);
        keys("safety.", &serde_json::to_value(SafetySettings::default()).unwrap(), &mut want);
        keys("simulation.", &serde_json::to_value(&sc.simulation).unwrap(), &mut got);
        keys("simulation.", &serde_json::to_value(full_simulation()).unwrap(), &mut want);
        for (k, w) in &want {
            let g = got.iter().find(|(gk, _)| gk == k).map(|(_, v)| v);
            assert_eq!(g, Some(w), "{k}: the full template gives {g:?}, the default in code is {w}");
        }
        assert_eq!(sc.safety.deadlock, DeadlockSettings::default());
        assert_eq!(sc.simulation, full_simulation());
        assert_eq!(sc.simulation.duration_s, FULL_DURATION_S);
        assert!(text.contains("\nsolver = \"dual-active-set\""), "{text}");
    }

    /// Every key the defaults serialize (unset ones included) is in the full template, in its
    /// table, with its comment — so a new setting without documentation fails here, by name.
    #[test]
    fn full_template_documents_every_key() {
        let text = render("full", None).unwrap();
        let lines = key_lines(&text);
        let mut all = Vec::new();
        keys("safety.", &serde_json::to_value(SafetySettings::default()).unwrap(), &mut all);
        keys("simulation.", &serde_json::to_value(full_simulation()).unwrap(), &mut all);
        let mut missing = Vec::new();
        for (path, value) in &all {
            let (table, key) = path.rsplit_once('.').unwrap();
            let docs = match table {
                "safety" => SAFETY_KEYS,
                "safety.deadlock" => DEADLOCK_KEYS,
                "simulation" => SIMULATION_KEYS,
                other => panic!("{path}: a table the full template does not render ({other})"),
            };
            let shown = lines.iter().find(|(t, k, _, _)| t == table && k == key);
            let Some(doc) = docs.iter().find(|d| d.key == key) else {
                missing.push(format!(
                    "{path} (default {value}) has no comment in the full template: add it to {} in \
                     crates/skein-cli/src/init.rs",
                    match table {
                        "safety" => "SAFETY_KEYS",
                        "safety.deadlock" => "DEADLOCK_KEYS",
                        _ => "SIMULATION_KEYS",
                    }
                ));
                continue;
            };
            let (_, _, commented, comment) = shown.unwrap_or_else(|| panic!("{path} is not in the template:\n{text}"));
            assert_eq!(*commented, value.is_null(), "{path}: shown commented out exactly when unset");
            assert_eq!(comment, doc.doc, "{path}");
            if value.is_null() {
                assert!(doc.example.is_some(), "{path} is unset by default: give it an example value");
            }
        }
        assert!(missing.is_empty(), "undocumented settings:\n{}", missing.join("\n"));
        // And no comment for a key that no longer exists.
        for (table, docs) in
            [("safety", SAFETY_KEYS), ("safety.deadlock", DEADLOCK_KEYS), ("simulation", SIMULATION_KEYS)]
        {
            for d in docs {
                let path = format!("{table}.{}", d.key);
                assert!(all.iter().any(|(k, _)| *k == path), "{path} is documented but not a setting");
            }
        }
    }

    /// The key scan above finds what it must (it would otherwise pass on any text).
    #[test]
    fn key_lines_reads_tables_and_commented_keys() {
        let lines = key_lines("[a]    # x\nk = 1    # one\n# u = 2  # two\n\n[a.b]\nj = \"s\"\n# prose = words here\n");
        let got: Vec<(&str, &str, bool, &str)> =
            lines.iter().map(|(t, k, c, d)| (t.as_str(), k.as_str(), *c, d.as_str())).collect();
        assert_eq!(
            got,
            [("a", "k", false, "one"), ("a", "u", true, "two"), ("a.b", "j", false, ""), ("a.b", "prose", true, "")]
        );
    }

    /// An undocumented key is still rendered (the template stays complete), marked as such.
    #[test]
    fn undocumented_keys_are_rendered_anyway() {
        let mut o = String::new();
        let v = serde_json::json!({ "a": 1.5, "b": null, "c": "x" });
        table(&mut o, "t", "about", &v, &[key("c", "the c")]);
        assert_eq!(
            o,
            format!(
                "{:<31} # about\n{:<31} # the c\n{:<31} # (not documented yet)\n{:<31} # (not documented yet)\n",
                "[t]", "c = \"x\"", "a = 1.5", "# b = …"
            )
        );
    }
}
