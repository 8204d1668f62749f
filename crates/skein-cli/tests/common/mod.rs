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

/// The smallest ‖dp + dv·τ + ½·da·τ²‖ over τ ∈ [0, h] by dense sampling (20 001 points, then a
/// golden-section search around the best), and where.
pub fn dense(dp: [f64; 3], dv: [f64; 3], da: [f64; 3], h: f64) -> (f64, f64) {
    let d = |t: f64| (0..3).map(|k| (dp[k] + dv[k] * t + 0.5 * da[k] * t * t).powi(2)).sum::<f64>().sqrt();
    let m = 20_000usize;
    let best =
        (0..=m).map(|k| (d(h * k as f64 / m as f64), k)).fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a });
    let (mut lo, mut hi) = (h * best.1.saturating_sub(1) as f64 / m as f64, h * (best.1 + 1).min(m) as f64 / m as f64);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..200 {
        let (x1, x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
        if d(x1) <= d(x2) {
            hi = x2;
        } else {
            lo = x1;
        }
    }
    let t = 0.5 * (lo + hi);
    if d(t) < best.0 {
        (d(t), t)
    } else {
        (best.0, h * best.1 as f64 / m as f64)
    }
}
