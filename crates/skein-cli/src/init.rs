//! `skein init [PATH] [--template NAME]`: write a commented starter scenario.

use crate::atomic::AtomicFile;
use crate::load::BadScenario;
use crate::{errln, out};
use anyhow::Context;
use std::io::Write as _;
use std::path::Path;

/// Templates: (name, what it shows, TOML text). Every one validates without warnings (tested).
pub const TEMPLATES: &[(&str, &str, &str)] = &[
    (
        "basic",
        "four agents: a line that turns into a square, ring/star topologies (the default)",
        include_str!("../templates/basic.toml"),
    ),
    ("full", "every key of the format with its default value, commented", include_str!("../templates/full.toml")),
    ("paper", "the paper's five-UAV simulation (SPEC §7)", include_str!("../../../scenarios/paper.toml")),
    (
        "head-on",
        "four agents swapping places on a line: a symmetric deadlock",
        include_str!("../../../scenarios/head-on.toml"),
    ),
    (
        "obstacles",
        "a formation flying past static obstacles above a floor",
        include_str!("../../../scenarios/obstacles.toml"),
    ),
];

/// The template's text with `name` set (the first top-level `name = …` line replaced).
pub fn render(template: &str, name: Option<&str>) -> Option<String> {
    let (_, _, text) = TEMPLATES.iter().find(|(n, _, _)| *n == template)?;
    let Some(name) = name else { return Some(text.to_string()) };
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
