//! Fixtures the CLI's end-to-end tests share.
#![allow(dead_code)] // each test binary uses its own part

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `skein` binary with `args` in `dir`.
pub fn skein(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skein")).args(args).current_dir(dir).output().expect("skein runs")
}

/// The shipped scenarios.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios")
}

/// `summary.json` in `dir`.
pub fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// A number of summary.json.
pub fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Whether summary `s` was measured between samples (model §7.8).
pub fn continuous(s: &Value) -> bool {
    s["measured"] == "continuous (exact under zero-order hold)"
}

/// A time of summary `s` as the run's texts give it: to 0.1 ms when it was measured between
/// samples (its extremes fall inside holds), else to 0.01 s.
pub fn time_text(s: &Value, t: f64) -> String {
    if continuous(s) {
        format!("{t:.4}")
    } else {
        format!("{t:.2}")
    }
}

/// The figures' note on summary `s`'s closest approach, from its own numbers: "closest D m:
/// UAVs i and j at t = T s", and where it lies between samples, below the samples' minimum,
/// "(between samples; S m at the samples)" (S left out when it reads as D).
pub fn closest_note(s: &Value) -> String {
    let (d, sampled) = (num(&s["min_distance_m"]), num(&s["min_distance_sampled_m"]));
    let pair = s["min_distance_pair"].as_array().unwrap();
    let between = match continuous(s) && sampled > d + 1e-9 {
        true if format!("{sampled:.4}") == format!("{d:.4}") => " (between samples)".to_string(),
        true => format!(" (between samples; {sampled:.4} m at the samples)"),
        false => String::new(),
    };
    let at = time_text(s, num(&s["min_distance_time_s"]));
    format!("closest {d:.4} m: UAVs {} and {} at t = {at} s{between}", pair[0], pair[1])
}
