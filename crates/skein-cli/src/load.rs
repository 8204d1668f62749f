//! Finding and parsing scenarios: a built-in name or a TOML file.

use anyhow::{Context, Result};
use skein::scenario::Scenario;
use std::path::Path;

/// Built-in scenarios: (name, TOML text). The files under scenarios/ are these very texts.
pub const BUILTINS: &[(&str, &str)] = &[
    ("paper", include_str!("../../../scenarios/paper.toml")),
    ("head-on", include_str!("../../../scenarios/head-on.toml")),
];

/// A scenario that failed to load: the message is complete and names the file.
#[derive(Debug)]
pub struct BadScenario(pub String);

impl std::fmt::Display for BadScenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadScenario {}

/// Parses TOML text into a scenario; `origin` names the file in messages.
pub fn parse(origin: &str, text: &str) -> Result<Scenario, BadScenario> {
    toml::from_str::<Scenario>(text).map_err(|e| BadScenario(format!("{origin}: {e}")))
}

/// Loads `spec`: a built-in scenario name, or a path to a TOML file.
pub fn load(spec: &str) -> Result<(String, Scenario)> {
    if let Some((name, text)) = BUILTINS.iter().find(|(n, _)| *n == spec) {
        let sc = parse(&format!("<built-in {name}>"), text)?;
        return Ok((sc.name.clone(), sc));
    }
    let path = Path::new(spec);
    if !path.exists() {
        let names: Vec<&str> = BUILTINS.iter().map(|(n, _)| *n).collect();
        return Err(BadScenario(format!(
            "{spec}: no such file, and not a built-in scenario (built-ins: {})",
            names.join(", ")
        ))
        .into());
    }
    let meta = std::fs::metadata(path).with_context(|| format!("{spec}: cannot read"))?;
    if meta.len() > 16 * 1024 * 1024 {
        return Err(BadScenario(format!(
            "{spec}: {} bytes is too large for a scenario file (limit 16 MiB)",
            meta.len()
        ))
        .into());
    }
    let bytes = std::fs::read(path).with_context(|| format!("{spec}: cannot read"))?;
    let text = String::from_utf8(bytes).map_err(|e| BadScenario(format!("{spec}: not UTF-8 text ({e})")))?;
    let sc = parse(spec, &text)?;
    Ok((sc.name.clone(), sc))
}
