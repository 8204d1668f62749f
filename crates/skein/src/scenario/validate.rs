//! Semantic validation of a [`Scenario`]: every check has its own message, carries the key path
//! of what it is about, and says what was expected and what was found.
//!
//! Checks that cost more than reading the scenario (building generated topologies, realising
//! the switching signal, sampling references) run only after the size guards pass, so a
//! scenario that cannot fit in memory is rejected before anything large is allocated.

use super::{CentreKind, CentreSpec, Dwell, Scenario, SwitchingSpec, TopologySpec};
use crate::reference::{ReferenceError, Shape, Transition};
use crate::safety::{CbfKind, FilterMode, ShareRule};
use crate::sim::MAX_STEPS;
use crate::{tidy, Vec3};
use std::collections::{HashMap, HashSet};
use std::fmt;

/// Largest |length| accepted anywhere (m): positions, offsets, radii, bounds. Beyond this a
/// double no longer resolves the centimetres a formation needs, and squares start to overflow.
pub const MAX_LENGTH_M: f64 = 1e6;
/// Largest |speed| accepted for initial velocities and reference velocities (m/s).
pub const MAX_SPEED_MPS: f64 = 1e4;
/// Largest gain, rate (γ, ω) or acceleration bound accepted.
pub const MAX_RATE: f64 = 1e6;
/// Most errors reported before the rest are only counted.
const MAX_REPORTED: usize = 50;

/// How bad a diagnostic is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// The scenario cannot run.
    Error,
    /// It runs, but probably not as intended, or outside what the theory covers.
    Warning,
}

/// One step of a key path.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum PathSeg {
    /// A table key.
    Key(String),
    /// An array index (0-based).
    Index(usize),
}

/// Where in a scenario something is: `phases[1].centre.radius`. Indices are 0-based array
/// positions as in the file; the empty path is the whole scenario.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct KeyPath(pub Vec<PathSeg>);

impl KeyPath {
    /// The whole scenario.
    pub fn root() -> Self {
        Self(Vec::new())
    }

    /// Parses `a.b[2].c` (keys are split on `.`, indices in brackets).
    pub fn parse(s: &str) -> Self {
        let mut segs = Vec::new();
        for part in s.split('.').filter(|p| !p.is_empty()) {
            let (key, rest) = part.split_once('[').map_or((part, ""), |(k, r)| (k, r));
            if !key.is_empty() {
                segs.push(PathSeg::Key(key.to_string()));
            }
            for idx in rest.split('[') {
                if let Ok(i) = idx.trim_end_matches(']').parse() {
                    segs.push(PathSeg::Index(i));
                }
            }
        }
        Self(segs)
    }

    /// This path with a key appended.
    pub fn key(&self, k: impl Into<String>) -> Self {
        let mut v = self.0.clone();
        v.push(PathSeg::Key(k.into()));
        Self(v)
    }

    /// This path with an index appended.
    pub fn index(&self, i: usize) -> Self {
        let mut v = self.0.clone();
        v.push(PathSeg::Index(i));
        Self(v)
    }

    /// The segments.
    pub fn segments(&self) -> &[PathSeg] {
        &self.0
    }

    /// Whether this is the whole scenario.
    pub fn is_root(&self) -> bool {
        self.0.is_empty()
    }
}

impl fmt::Display for KeyPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("(top level)");
        }
        for (k, s) in self.0.iter().enumerate() {
            match s {
                PathSeg::Key(key) if k == 0 => write!(f, "{key}")?,
                PathSeg::Key(key) => write!(f, ".{key}")?,
                PathSeg::Index(i) => write!(f, "[{i}]")?,
            }
        }
        Ok(())
    }
}

/// One problem in a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    /// Error or warning.
    pub severity: Severity,
    /// What it is about.
    pub path: KeyPath,
    /// What is wrong, in words.
    pub message: String,
    /// What a valid scenario has there.
    pub expected: Option<String>,
    /// What this one has.
    pub found: Option<String>,
    /// How to fix it, or a "did you mean".
    pub help: Option<String>,
}

impl Diagnostic {
    /// An error at `path`.
    pub fn error(path: KeyPath, message: impl Into<String>) -> Self {
        Self { severity: Severity::Error, path, message: message.into(), expected: None, found: None, help: None }
    }

    /// A warning at `path`.
    pub fn warning(path: KeyPath, message: impl Into<String>) -> Self {
        Self { severity: Severity::Warning, ..Self::error(path, message) }
    }

    /// Sets what was expected and what was found.
    pub fn expected_found(mut self, expected: impl Into<String>, found: impl Into<String>) -> Self {
        self.expected = Some(expected.into());
        self.found = Some(found.into());
        self
    }

    /// Sets the help text.
    pub fn help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }

    /// The message with expected/found and help, without the path.
    pub fn detail(&self) -> String {
        let mut s = self.message.clone();
        match (&self.expected, &self.found) {
            (Some(e), Some(f)) => s += &format!(": expected {e}, found {f}"),
            (Some(e), None) => s += &format!(": expected {e}"),
            (None, Some(f)) => s += &format!(": found {f}"),
            (None, None) => {}
        }
        if let Some(h) = &self.help {
            s += &format!(" ({h})");
        }
        s
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.detail())
    }
}

/// Everything validation found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Validation {
    /// Errors and warnings in the order found.
    pub diagnostics: Vec<Diagnostic>,
}

impl Validation {
    /// Whether any diagnostic is an error.
    pub fn has_errors(&self) -> bool {
        self.diagnostics.iter().any(|d| d.severity == Severity::Error)
    }
    /// The errors.
    pub fn errors(&self) -> impl Iterator<Item = &Diagnostic> {
        self.diagnostics.iter().filter(|d| d.severity == Severity::Error)
    }
    /// The warnings.
    pub fn warnings(&self) -> impl Iterator<Item = &Diagnostic> {
        self.diagnostics.iter().filter(|d| d.severity == Severity::Warning)
    }
}

impl fmt::Display for Validation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, d) in self.diagnostics.iter().enumerate() {
            if k > 0 {
                writeln!(f)?;
            }
            let tag = if d.severity == Severity::Error { "error" } else { "warning" };
            write!(f, "{tag}: {d}")?;
        }
        Ok(())
    }
}

/// Resource limits for validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Memory a run may need, by [`ResourceEstimate::memory_bytes`] (default 4 GiB).
    pub memory_bytes: f64,
    /// Most agents (default 100 000).
    pub max_agents: usize,
    /// Pair evaluations (steps × sensed pairs) above which a run gets a "will take long"
    /// warning (default 2·10¹¹, hours of CPU).
    pub warn_pair_evaluations: f64,
    /// `trajectory.csv` size above which a warning suggests `record_every` (default 2 GiB).
    pub warn_trajectory_bytes: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            memory_bytes: 4.0 * (1u64 << 30) as f64,
            max_agents: 100_000,
            warn_pair_evaluations: 2e11,
            warn_trajectory_bytes: 2.0 * (1u64 << 30) as f64,
        }
    }
}

/// What a run needs, estimated before anything is built.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResourceEstimate {
    /// Agents N.
    pub agents: usize,
    /// Steps (duration / dt), 0 if those are invalid.
    pub steps: f64,
    /// Samples recorded (steps / record_every + 1).
    pub samples: f64,
    /// Edges over all topologies.
    pub edges: f64,
    /// Pieces of the realised switching signal.
    pub schedule_pieces: f64,
    /// Sensed pairs per step the filter handles (all pairs without a sensing range, else an
    /// estimate from the initial positions).
    pub pairs_per_step: f64,
    /// Environment rows per step (agents × (obstacles + altitude bounds)).
    pub environment_rows: f64,
    /// Estimated peak memory of building and running (bytes).
    pub memory_bytes: f64,
    /// steps × pairs: the run's dominant work.
    pub pair_evaluations: f64,
    /// Estimated size of `trajectory.csv` (bytes).
    pub trajectory_bytes: f64,
}

/// Above this many agents validation warns that the centralized filter will be slow.
pub const CENTRALIZED_WARN_AGENTS: usize = 150;

/// Seconds per step of the centralized filter while it acts, for `n` agents: 2.7 ms at 100
/// agents, 20 ms at 200 and 0.28 s at 400 agents were measured (release build, 2 cores, the
/// sphere-swap crossing), about 2.7 ms·(N/100)^3.5.
pub fn centralized_step_s(n: usize) -> f64 {
    2.7e-3 * (n as f64 / 100.0).powf(3.5)
}

/// Bytes per sensed pair per step: two sample-and-hold rows, their owners, the sparse QP rows
/// and the solver's factorisation (rough, on the generous side).
const BYTES_PER_PAIR: f64 = 1024.0;
/// Bytes per agent: state, references, errors, inputs, filter and deadlock workspaces.
const BYTES_PER_AGENT: f64 = 4096.0;
/// Bytes per edge of a topology (in-neighbour list entry plus build buffers).
const BYTES_PER_EDGE: f64 = 48.0;
/// Bytes per schedule piece (step, mode).
const BYTES_PER_PIECE: f64 = 16.0;
/// CSV bytes per agent and sample: 15 numbers of about 20 characters.
const CSV_BYTES_PER_AGENT_SAMPLE: f64 = 15.0 * 20.0;

fn steps_of(sc: &Scenario) -> f64 {
    let (dt, d) = (sc.simulation.dt_s, sc.simulation.duration_s);
    if dt.is_finite() && dt > 0.0 && d.is_finite() && d > 0.0 {
        (d / dt).round()
    } else {
        0.0
    }
}

/// The resource estimate of a scenario (see [`ResourceEstimate`]).
pub fn estimate(sc: &Scenario) -> ResourceEstimate {
    let n = sc.agents.len();
    let nf = n as f64;
    let steps = steps_of(sc);
    let samples = steps / sc.simulation.record_every.max(1) as f64 + 1.0;
    let edges: f64 = sc.topologies.iter().map(|t| t.edge_bound(n)).sum();
    let dt = sc.simulation.dt_s;
    let min_dwell = match &sc.switching {
        None => f64::INFINITY,
        Some(SwitchingSpec::Periodic { dwell_s: Dwell::One(d), .. }) => *d,
        Some(SwitchingSpec::Periodic { dwell_s: Dwell::Each(v), .. }) => {
            v.iter().copied().fold(f64::INFINITY, f64::min)
        }
        Some(SwitchingSpec::Table { .. }) => f64::INFINITY,
        Some(SwitchingSpec::Random { min_dwell_s, .. }) => *min_dwell_s,
    };
    let table = match &sc.switching {
        Some(SwitchingSpec::Table { entries }) => entries.len() as f64,
        _ => 0.0,
    };
    let duration = sc.simulation.duration_s;
    let per_dwell = if min_dwell.is_finite() && min_dwell > 0.0 && dt > 0.0 {
        (duration / min_dwell.max(dt)).min(steps)
    } else {
        0.0
    };
    let schedule_pieces = 1.0 + table + if per_dwell.is_finite() { per_dwell } else { steps };
    let all_pairs = nf * (nf - 1.0).max(0.0) / 2.0;
    let pairs = match sc.safety.sensing_range_m {
        _ if !sc.safety.enabled => 0.0,
        None => all_pairs,
        Some(r) if r.is_finite() && r > 0.0 => all_pairs.min(nf * sensed_neighbours_estimate(sc, r)),
        Some(_) => all_pairs,
    };
    let env_per_agent = sc.safety.obstacles.len() as f64
        + sc.safety.altitude_min_m.is_some() as u8 as f64
        + sc.safety.altitude_max_m.is_some() as u8 as f64;
    let environment_rows = if sc.safety.enabled { nf * env_per_agent } else { 0.0 };
    // Centralized: one QP with every pair; decentralized: each agent's QP holds its own pairs
    // (every pair twice) but they are solved one agent at a time per thread.
    let pair_rows = match sc.safety.mode {
        FilterMode::Centralized => pairs,
        FilterMode::Decentralized => 2.0 * pairs,
    };
    let phases_offsets = sc.phases.len() as f64 * nf * 24.0;
    let memory_bytes = nf * BYTES_PER_AGENT
        + edges * BYTES_PER_EDGE
        + schedule_pieces * BYTES_PER_PIECE
        + phases_offsets
        + (pair_rows + environment_rows / 2.0) * BYTES_PER_PAIR;
    ResourceEstimate {
        agents: n,
        steps,
        samples,
        edges,
        schedule_pieces,
        pairs_per_step: pairs,
        environment_rows,
        memory_bytes,
        pair_evaluations: steps * (all_pairs.min(pairs.max(nf)) + environment_rows),
        trajectory_bytes: samples * nf * CSV_BYTES_PER_AGENT_SAMPLE,
    }
}

/// Mean number of agents within `r` of an agent at the initial positions, from a sample of at
/// most 256 agents (O(256·N)).
fn sensed_neighbours_estimate(sc: &Scenario, r: f64) -> f64 {
    let n = sc.agents.len();
    if n < 2 {
        return 0.0;
    }
    let stride = (n / 256).max(1);
    let (mut count, mut sampled) = (0.0, 0.0);
    for i in (0..n).step_by(stride) {
        let pi = Vec3::from(sc.agents[i].p);
        count += sc.agents.iter().filter(|a| (Vec3::from(a.p) - pi).norm() <= r).count() as f64 - 1.0;
        sampled += 1.0;
    }
    // Agents converge into formations: allow for a denser crowd than at the start.
    (4.0 * count / sampled).clamp(1.0, n as f64 - 1.0) / 2.0
}

/// The candidate closest to `word`, if it is close enough to be a likely typo: case-blind
/// edit distance with adjacent transpositions (optimal string alignment, so `rign` is one edit
/// from `ring`) of at most a third of the longer name, ties to the first candidate.
pub fn did_you_mean<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    if word.chars().count() > 64 {
        return None;
    }
    let lower = word.to_lowercase();
    let mut best: Option<(usize, &str)> = None;
    for c in candidates.into_iter().take(1000) {
        if c.chars().count() > 64 {
            continue;
        }
        let d = strsim::osa_distance(&lower, &c.to_lowercase());
        let limit = (c.chars().count().max(word.chars().count()) / 3).max(1);
        if d <= limit && !matches!(best, Some((bd, _)) if d >= bd) {
            best = Some((d, c));
        }
    }
    best.map(|(_, c)| c)
}

/// Pairs of points closer than `d` (i < j, with their distance), at most `max` of them, found
/// with a hash grid of cell `d`: O(N) for well-spread points.
pub fn close_pairs(points: &[Vec3], d: f64, max: usize) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    if !(d.is_finite() && d > 0.0) || points.len() < 2 || max == 0 {
        return out;
    }
    let cell = |p: &Vec3| -> (i64, i64, i64) {
        ((p.x / d).floor() as i64, (p.y / d).floor() as i64, (p.z / d).floor() as i64)
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        if p.iter().all(|c| c.is_finite()) {
            grid.entry(cell(p)).or_default().push(i);
        }
    }
    for (i, p) in points.iter().enumerate() {
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        let (cx, cy, cz) = cell(p);
        for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                for dz in -1..=1i64 {
                    let key = (cx.saturating_add(dx), cy.saturating_add(dy), cz.saturating_add(dz));
                    for &j in grid.get(&key).map_or(&[][..], |v| v.as_slice()) {
                        if j > i {
                            let dist = (points[j] - p).norm();
                            if dist < d {
                                out.push((i, j, dist));
                                if out.len() >= max {
                                    return out;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    out
}

fn num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v}")
    }
}

fn list(ids: &[usize]) -> String {
    let shown: Vec<String> = ids.iter().take(8).map(|i| i.to_string()).collect();
    let more = if ids.len() > 8 { format!(" and {} more", ids.len() - 8) } else { String::new() };
    shown.join(", ") + &more
}

struct Checker<'a> {
    sc: &'a Scenario,
    limits: &'a Limits,
    out: Vec<Diagnostic>,
    errors: usize,
    suppressed: usize,
    /// dt when it is valid.
    dt: Option<f64>,
    /// The horizon when it is valid.
    duration: Option<f64>,
}

impl Checker<'_> {
    fn push(&mut self, d: Diagnostic) {
        if d.severity == Severity::Error {
            self.errors += 1;
        }
        if self.out.len() < MAX_REPORTED {
            self.out.push(d);
        } else {
            self.suppressed += 1;
        }
    }

    fn error(&mut self, path: KeyPath, msg: impl Into<String>, expected: impl Into<String>, found: impl Into<String>) {
        self.push(Diagnostic::error(path, msg).expected_found(expected, found));
    }

    /// A finite number with |v| ≤ `max`; returns whether it is.
    fn finite(&mut self, path: KeyPath, v: f64, what: &str, max: f64) -> bool {
        if !v.is_finite() {
            self.error(path, format!("{what} must be a finite number"), "a finite number", num(v));
            false
        } else if v.abs() > max {
            self.error(path, format!("{what} is out of range"), format!("at most {max:e} in magnitude"), num(v));
            false
        } else {
            true
        }
    }

    /// A finite number > 0 and ≤ `max`.
    fn positive(&mut self, path: KeyPath, v: f64, what: &str, max: f64) -> bool {
        if !self.finite(path.clone(), v, what, max) {
            return false;
        }
        if v <= 0.0 {
            self.error(path, format!("{what} must be positive"), "a number > 0", num(v));
            return false;
        }
        true
    }

    /// A finite number ≥ 0 and ≤ `max`.
    fn non_negative(&mut self, path: KeyPath, v: f64, what: &str, max: f64) -> bool {
        if !self.finite(path.clone(), v, what, max) {
            return false;
        }
        if v < 0.0 {
            self.error(path, format!("{what} must not be negative"), "a number ≥ 0", num(v));
            return false;
        }
        true
    }

    fn vec3(&mut self, path: KeyPath, v: &[f64; 3], what: &str, max: f64) -> bool {
        let mut ok = true;
        for (k, c) in v.iter().enumerate() {
            ok &= self.finite(path.index(k), *c, what, max);
        }
        ok
    }

    fn time(&mut self, path: KeyPath, t: f64, what: &str) -> bool {
        if !self.finite(path.clone(), t, what, f64::MAX) {
            return false;
        }
        if t < 0.0 {
            self.error(path, format!("{what} is negative"), "a time ≥ 0 s", format!("{} s", num(t)));
            return false;
        }
        true
    }

    fn on_step(&mut self, path: KeyPath, t: f64, what: &str) {
        if let Some(dt) = self.dt {
            if !crate::on_step_boundary(t, dt) {
                let k = (t / dt).floor();
                self.push(
                    Diagnostic::error(path, format!("{what} is not a multiple of dt"))
                        .expected_found(format!("a multiple of dt = {dt} s"), format!("{} s", num(t)))
                        .help(format!("nearest steps: {} s and {} s", tidy(k * dt), tidy((k + 1.0) * dt))),
                );
            }
        }
    }
}

/// Runs every check.
pub fn validate(sc: &Scenario, limits: &Limits) -> Validation {
    let mut c = Checker { sc, limits, out: Vec::new(), errors: 0, suppressed: 0, dt: None, duration: None };
    c.check_name();
    c.check_simulation();
    let sizes_ok = c.check_agents_and_size();
    c.check_gains();
    c.check_safety();
    let names = c.check_topology_specs();
    c.check_switching(&names);
    let plan_ok = c.check_phases();
    c.check_perturbations(sizes_ok);
    if sizes_ok {
        c.check_initial_states();
        c.check_topology_graphs();
        c.check_sampled_stability();
        if plan_ok {
            c.check_plan();
            c.check_speeds();
        }
    }
    if c.suppressed > 0 {
        let n = c.suppressed;
        c.out.push(Diagnostic::error(KeyPath::root(), format!("{n} further problems not shown")));
    }
    Validation { diagnostics: c.out }
}

/// The most steps a link may delay a message by.
pub const MAX_DELAY_STEPS: u32 = 100_000;

impl Checker<'_> {
    /// A probability in [0, 1].
    fn probability(&mut self, path: KeyPath, v: f64, what: &str) -> bool {
        if !v.is_finite() {
            self.error(path, format!("{what} must be a finite number"), "a probability in [0, 1]", num(v));
            return false;
        }
        if !(0.0..=1.0).contains(&v) {
            self.error(path, format!("{what} must be a probability"), "a number in [0, 1]", num(v));
            return false;
        }
        true
    }

    /// `[disturbances]`, `[links]` and `[[dropouts]]` (model §9).
    fn check_perturbations(&mut self, sizes_ok: bool) {
        let n = self.sc.agents.len();
        if let Some(d) = &self.sc.disturbances {
            let p = KeyPath::root().key("disturbances");
            if let Some(m) = &d.measurement {
                let mp = p.key("measurement");
                let pairs = [
                    ("position_sigma_m", m.position_sigma_m, "position_bound_m", m.position_bound_m, "m"),
                    ("velocity_sigma_mps", m.velocity_sigma_mps, "velocity_bound_mps", m.velocity_bound_mps, "m/s"),
                ];
                for (sk, sigma, bk, bound, unit) in pairs {
                    let ok = self.non_negative(mp.key(sk), sigma, &format!("a noise σ ({unit})"), MAX_LENGTH_M);
                    if let Some(b) = bound {
                        if self.positive(mp.key(bk), b, &format!("a noise bound ({unit})"), MAX_LENGTH_M)
                            && ok
                            && b < 0.25 * sigma
                        {
                            self.push(
                                Diagnostic::error(
                                    mp.key(bk),
                                    "the noise bound is too tight for its σ to mean anything",
                                )
                                .expected_found(
                                    format!("at least σ/4 = {} {unit}", 0.25 * sigma),
                                    format!("{b} {unit}"),
                                )
                                .help("a bound much below σ is nearly uniform noise: lower σ instead"),
                            );
                        }
                    }
                }
                if m.position_sigma_m == 0.0 && m.velocity_sigma_mps == 0.0 {
                    self.push(Diagnostic::warning(mp, "both σ are 0: measurements are exact"));
                }
            }
            if let Some(w) = &d.wind {
                let wp = p.key("wind");
                self.vec3(wp.key("mean_mps2"), &w.mean_mps2, "a wind acceleration (m/s²)", MAX_RATE);
                self.non_negative(wp.key("gust_sigma_mps2"), w.gust_sigma_mps2, "the gusts' σ (m/s²)", MAX_RATE);
                self.positive(wp.key("gust_tau_s"), w.gust_tau_s, "the gusts' correlation time (s)", f64::MAX);
            }
            if let Some(a) = &d.actuator {
                let ap = p.key("actuator");
                if let Some(m) = a.accel_max_mps2 {
                    self.positive(ap.key("accel_max_mps2"), m, "the actuator saturation (m/s²)", MAX_RATE);
                }
                if let Some(t) = a.lag_tau_s {
                    self.non_negative(ap.key("lag_tau_s"), t, "the actuator lag (s)", f64::MAX);
                }
            }
        }
        if let Some(l) = &self.sc.links {
            let p = KeyPath::root().key("links");
            for (k, v) in [("delay_steps", l.delay_steps), ("jitter_steps", l.jitter_steps)] {
                if v > MAX_DELAY_STEPS {
                    self.error(
                        p.key(k),
                        "the delay is too long",
                        format!("at most {MAX_DELAY_STEPS} steps"),
                        v.to_string(),
                    );
                }
            }
            if let Some(a) = l.max_age_s {
                self.positive(p.key("max_age_s"), a, "the largest message age (s)", f64::MAX);
            }
            if let Some(loss) = &l.loss {
                let lp = p.key("loss");
                match *loss {
                    crate::sim::Loss::Bernoulli { p: q } => {
                        self.probability(lp.key("p"), q, "the loss probability");
                    }
                    crate::sim::Loss::GilbertElliott { p_gb, p_bg, loss_good, loss_bad } => {
                        self.probability(lp.key("p_gb"), p_gb, "P(good → bad)");
                        self.probability(lp.key("p_bg"), p_bg, "P(bad → good)");
                        self.probability(lp.key("loss_good"), loss_good, "the good state's loss");
                        self.probability(lp.key("loss_bad"), loss_bad, "the bad state's loss");
                    }
                }
            }
            let edges: Option<HashSet<(usize, usize)>> = sizes_ok
                .then(|| {
                    self.sc
                        .build_topologies()
                        .ok()
                        .map(|gs| gs.iter().flat_map(|g| g.edges()).map(|e| (e.from + 1, e.to + 1)).collect())
                })
                .flatten();
            for (k, f) in l.failures.iter().enumerate() {
                let fp = p.key("failures").index(k);
                let mut ok = true;
                for (key, a) in [("from", f.from), ("to", f.to)] {
                    if !(1..=n).contains(&a) {
                        self.error(fp.key(key), "no such agent", format!("an agent 1..={n}"), a.to_string());
                        ok = false;
                    }
                }
                let t0 = self.time(fp.key("start_s"), f.start_s, "a failure start");
                // `end_s = inf` is a link that never comes back.
                let t1 = f.end_s == f64::INFINITY || self.time(fp.key("end_s"), f.end_s, "a failure end");
                if t0 && t1 && f.end_s <= f.start_s {
                    self.error(
                        fp,
                        "a link failure must end after it starts",
                        "[start_s, end_s) with start_s < end_s",
                        format!("[{}, {})", f.start_s, f.end_s),
                    );
                } else if ok && edges.as_ref().is_some_and(|e| !e.contains(&(f.from, f.to))) {
                    self.push(
                        Diagnostic::warning(fp, "no topology has this edge: its failure changes nothing")
                            .expected_found("an edge from → to of some topology", format!("{} → {}", f.from, f.to)),
                    );
                }
            }
        }
        let mut seen = HashSet::new();
        for (k, d) in self.sc.dropouts.iter().enumerate() {
            let dp = KeyPath::root().key("dropouts").index(k);
            if !(1..=n).contains(&d.agent) {
                self.error(dp.key("agent"), "no such agent", format!("an agent 1..={n}"), d.agent.to_string());
            } else if !seen.insert(d.agent) {
                self.error(
                    dp.key("agent"),
                    "this agent already drops out",
                    "each agent at most once",
                    d.agent.to_string(),
                );
            }
            self.time(dp.key("at_s"), d.at_s, "a dropout time");
            self.positive(dp.key("hover_tau_s"), d.hover_tau_s, "the hover braking time (s)", f64::MAX);
        }
    }

    fn check_name(&mut self) {
        let name = &self.sc.name;
        let p = KeyPath::root().key("name");
        if name.trim().is_empty() {
            self.error(p, "the scenario needs a name (it names the output folder)", "a non-empty name", "\"\"");
        } else if name.chars().count() > 100 {
            self.error(
                p,
                "the name is too long for a folder name",
                "at most 100 characters",
                name.chars().count().to_string() + " characters",
            );
        } else if name == "." || name == ".." || name.chars().any(|ch| ch == '/' || ch == '\\' || ch.is_control()) {
            self.error(
                p,
                "the name must be usable as a folder name (it names out/<name>)",
                "no `/`, `\\`, control characters, and not `.` or `..`",
                format!("{name:?}"),
            );
        }
    }

    fn check_simulation(&mut self) {
        let s = &self.sc.simulation;
        let p = KeyPath::root().key("simulation");
        let dt_ok = self.positive(p.key("dt_s"), s.dt_s, "the step dt_s", f64::MAX);
        let dur_ok = self.positive(p.key("duration_s"), s.duration_s, "the duration", f64::MAX);
        if dt_ok {
            self.dt = Some(s.dt_s);
        }
        if dt_ok && dur_ok {
            let steps = (s.duration_s / s.dt_s).round();
            if steps > MAX_STEPS as f64 {
                self.push(
                    Diagnostic::error(p.key("duration_s"), "too many steps to run")
                        .expected_found(
                            format!("at most {MAX_STEPS} steps"),
                            format!("{steps:.3e} steps ({} s at dt = {} s)", num(s.duration_s), s.dt_s),
                        )
                        .help("shorten the duration or raise dt_s"),
                );
            } else if s.dt_s > s.duration_s {
                self.error(
                    p.key("dt_s"),
                    "the step is longer than the run",
                    format!("at most duration_s = {} s", s.duration_s),
                    format!("{} s", s.dt_s),
                );
            } else {
                self.duration = Some(s.duration_s);
                if !crate::on_step_boundary(s.duration_s, s.dt_s) {
                    self.on_step(p.key("duration_s"), s.duration_s, "the duration");
                    self.duration = None;
                }
            }
        }
        if s.record_every == 0 {
            self.error(p.key("record_every"), "record_every must be at least 1", "an integer ≥ 1", "0");
        }
        for (k, w) in s.windows.iter().enumerate() {
            let wp = p.key("windows").index(k);
            let ok = self.time(wp.index(0), w[0], "a window start") & self.time(wp.index(1), w[1], "a window end");
            if !ok {
                continue;
            }
            if w[0] >= w[1] {
                self.error(
                    wp,
                    "a steady-state window must end after it starts",
                    "[start, end) with start < end",
                    format!("[{}, {})", w[0], w[1]),
                );
            } else if let Some(d) = self.duration {
                if w[0] >= d {
                    self.push(
                        Diagnostic::warning(wp, "this window starts after the run ends and will have no samples")
                            .expected_found(format!("a start before {d} s"), format!("{} s", w[0])),
                    );
                } else if w[1] > d + 1e-9 {
                    self.push(
                        Diagnostic::warning(wp, "this window extends past the end of the run")
                            .expected_found(format!("an end ≤ {d} s"), format!("{} s", w[1])),
                    );
                }
            }
        }
    }

    /// Agent values and the size guards; false when the scenario is too large to check further.
    fn check_agents_and_size(&mut self) -> bool {
        let n = self.sc.agents.len();
        let p = KeyPath::root().key("agents");
        if n == 0 {
            self.error(p, "a scenario needs at least one agent", "one or more [[agents]]", "none");
            return false;
        }
        if n > self.limits.max_agents {
            self.error(p, "too many agents", format!("at most {}", self.limits.max_agents), n.to_string());
            return false;
        }
        let braking = self.sc.safety.cbf == CbfKind::Braking;
        for (i, a) in self.sc.agents.iter().enumerate() {
            let ap = p.index(i);
            self.vec3(ap.key("p"), &a.p, "a position (m)", MAX_LENGTH_M);
            self.vec3(ap.key("v"), &a.v, "a velocity (m/s)", MAX_SPEED_MPS);
            if let Some(amax) = a.accel_max {
                if self.positive(ap.key("accel_max"), amax, "an acceleration bound (m/s²)", MAX_RATE) && braking {
                    if let Some(g) = self.sc.safety.accel_max.filter(|g| amax < *g) {
                        self.push(
                            Diagnostic::error(
                                ap.key("accel_max"),
                                "the braking-distance CBF assumes every agent can brake at safety.accel_max",
                            )
                            .expected_found(format!("at least safety.accel_max = {g} m/s²"), format!("{amax} m/s²"))
                            .help("lower safety.accel_max to the smallest agent bound, or use cbf = \"second-order\""),
                        );
                    }
                }
            }
        }
        let est = estimate(self.sc);
        if est.memory_bytes > self.limits.memory_bytes {
            let gib = |b: f64| format!("{:.1} GiB", b / (1u64 << 30) as f64);
            self.push(
                Diagnostic::error(KeyPath::root(), "this scenario would not fit in memory; nothing was allocated")
                    .expected_found(
                        format!("at most {}", gib(self.limits.memory_bytes)),
                        format!(
                            "about {} ({} agents, {:.3e} sensed pairs per step, {:.3e} edges, {:.3e} switching pieces)",
                            gib(est.memory_bytes),
                            n,
                            est.pairs_per_step,
                            est.edges,
                            est.schedule_pieces
                        ),
                    )
                    .help("use fewer agents, a sensing range (safety.sensing_range_m), sparser topologies or longer dwells"),
            );
            return false;
        }
        let s = &self.sc.safety;
        if s.enabled && s.mode == FilterMode::Centralized && n > CENTRALIZED_WARN_AGENTS {
            let gib = est.memory_bytes / (1u64 << 30) as f64;
            self.push(
                Diagnostic::warning(
                    KeyPath::root().key("safety").key("mode"),
                    format!(
                        "the centralized filter solves one QP over all {} inputs and every pair's rows; its solve \
                         time grows about as N^3.5: expect ~{:.2e} s per step while the filter acts and ~{gib:.2} GiB",
                        3 * n,
                        centralized_step_s(n)
                    ),
                )
                .expected_found(format!("at most {CENTRALIZED_WARN_AGENTS} agents for the centralized filter"), format!("{n} agents"))
                .help("mode = \"decentralized\" (one three-variable QP per agent, O(N) per step with a sensing range; share_rule = \"brake\" keeps every agent's QP feasible)"),
            );
        }
        if est.pair_evaluations > self.limits.warn_pair_evaluations {
            self.push(
                Diagnostic::warning(KeyPath::root().key("simulation"), "this run will take very long").expected_found(
                    format!("at most {:.0e} pair evaluations for a run of minutes", self.limits.warn_pair_evaluations),
                    format!("{:.2e} ({:.0} steps × {:.3e} pairs)", est.pair_evaluations, est.steps, est.pairs_per_step),
                ),
            );
        }
        if est.trajectory_bytes > self.limits.warn_trajectory_bytes {
            self.push(
                Diagnostic::warning(
                    KeyPath::root().key("simulation").key("record_every"),
                    "trajectory.csv will be very large",
                )
                .expected_found(
                    format!("at most {:.1} GiB", self.limits.warn_trajectory_bytes / (1u64 << 30) as f64),
                    format!("about {:.1} GiB", est.trajectory_bytes / (1u64 << 30) as f64),
                )
                .help("raise simulation.record_every, or run with --no-trajectory"),
            );
        }
        true
    }

    fn check_gains(&mut self) {
        let g = self.sc.gains;
        let p = KeyPath::root().key("gains");
        for (k, v) in ["k1", "k2", "k3", "k4"].iter().zip(g.as_array()) {
            self.non_negative(p.key(*k), v, &format!("gain {k}"), MAX_RATE);
        }
        if g.as_array().iter().all(|&k| k == 0.0) {
            self.push(Diagnostic::warning(
                p,
                "all gains are zero: agents only apply the reference acceleration and never correct errors",
            ));
        }
    }

    fn check_safety(&mut self) {
        let s = &self.sc.safety;
        let p = KeyPath::root().key("safety");
        self.positive(p.key("gamma"), s.gamma, "the decay rate γ", MAX_RATE);
        let ds_ok =
            self.positive(p.key("safety_distance_m"), s.safety_distance_m, "the safety distance D_s", MAX_LENGTH_M);
        self.positive(p.key("slack_weight"), s.slack_weight, "the slack weight", 1e15);
        if let Some(r) = s.sensing_range_m {
            if self.positive(p.key("sensing_range_m"), r, "the sensing range", f64::MAX)
                && ds_ok
                && r < s.safety_distance_m
            {
                self.push(
                    Diagnostic::warning(
                        p.key("sensing_range_m"),
                        "agents sense each other only once they are already closer than D_s",
                    )
                    .expected_found(format!("a range ≥ D_s = {} m", s.safety_distance_m), format!("{r} m")),
                );
            }
        }
        if let Some(a) = s.accel_max {
            self.positive(p.key("accel_max"), a, "the acceleration bound", MAX_RATE);
        }
        if !(s.share.is_finite() && s.share > 0.0 && s.share < 1.0) {
            self.error(
                p.key("share"),
                "the responsibility share must lie strictly between 0 and 1",
                "a number in (0, 1)",
                num(s.share),
            );
        }
        if let Some(vm) = s.speed_max_mps {
            self.positive(p.key("speed_max_mps"), vm, "the speed limit", MAX_RATE);
        }
        let boxed = s.accel_max.is_some() || self.sc.agents.iter().any(|a| a.accel_max.is_some());
        if s.enabled && s.cbf == CbfKind::SecondOrder && boxed {
            let path = if s.accel_max.is_some() {
                p.key("accel_max")
            } else {
                let i = self.sc.agents.iter().position(|a| a.accel_max.is_some()).unwrap_or(0);
                KeyPath::root().key("agents").index(i).key("accel_max")
            };
            self.push(
                Diagnostic::warning(
                    path,
                    "the second-order CBF does not know the acceleration box: when braking in time needs more than \
                     the box allows, the QP is infeasible, it is relaxed (each such step is counted) and pairs, \
                     obstacles, the floor and the ceiling can be breached — no safety guarantee",
                )
                .help("cbf = \"braking\" sizes its barrier to the box (it needs one accel_max for every agent)"),
            );
        }
        if s.enabled && s.sensing_range_m.is_some() && !s.sensing_speed_limit {
            self.push(Diagnostic::warning(
                p.key("sensing_speed_limit"),
                "with a finite sensing range and the sensing-speed limit off, a pair first sensed closing faster \
                 than its barrier can absorb collides with every QP feasible: no safety guarantee",
            ));
        }
        if s.mode == FilterMode::Decentralized && s.share_rule == ShareRule::Brake && boxed {
            self.push(Diagnostic::warning(
                p.key("share_rule"),
                "brake-split shares count on every agent braking at 2γ‖v‖, which an acceleration box may not \
                 allow: agents' own QPs can become infeasible (each such step is relaxed and counted)",
            ));
        }
        if s.cbf == CbfKind::Backup && s.accel_max.is_none() {
            let unbounded: Vec<usize> =
                self.sc.agents.iter().enumerate().filter(|(_, a)| a.accel_max.is_none()).map(|(i, _)| i + 1).collect();
            if !unbounded.is_empty() {
                self.push(
                    Diagnostic::error(
                        p.key("accel_max"),
                        "the backup barrier needs an acceleration bound for every agent (its backup brakes at it)",
                    )
                    .expected_found(
                        "safety.accel_max = <m/s²>, or accel_max on every agent",
                        format!("no bound for agents {}", list(&unbounded)),
                    ),
                );
            }
        }
        if s.enabled && s.cbf == CbfKind::Braking && self.sc.agents.len() > 2 {
            self.push(
                Diagnostic::warning(
                    p.key("cbf"),
                    "the braking-distance CBF counts on each pair braking with a_i + a_j along its own axis, which \
                     an agent cannot give several neighbours at once: in a crowd its QP can be infeasible (each such \
                     step is relaxed and counted) and D_s can be lost",
                )
                .help("cbf = \"backup\" (every agent's straight-line braking serves all its pairs at once) keeps the QP feasible"),
            );
        }
        if s.cbf == CbfKind::Braking && s.accel_max.is_none() {
            self.push(
                Diagnostic::error(p.key("accel_max"), "the braking-distance CBF needs an acceleration bound")
                    .expected_found("safety.accel_max = <m/s²>", "no accel_max"),
            );
        }
        for (k, o) in s.obstacles.iter().enumerate() {
            let op = p.key("obstacles").index(k);
            self.vec3(op.key("centre"), &o.centre, "an obstacle centre (m)", MAX_LENGTH_M);
            self.positive(op.key("radius"), o.radius, "an obstacle radius", MAX_LENGTH_M);
        }
        let lo =
            s.altitude_min_m.filter(|v| self.finite(p.key("altitude_min_m"), *v, "the floor altitude", MAX_LENGTH_M));
        let hi =
            s.altitude_max_m.filter(|v| self.finite(p.key("altitude_max_m"), *v, "the ceiling altitude", MAX_LENGTH_M));
        if let (Some(lo), Some(hi)) = (lo, hi) {
            if lo >= hi {
                self.error(
                    p.key("altitude_max_m"),
                    "the ceiling must be above the floor",
                    format!("more than altitude_min_m = {lo} m"),
                    format!("{hi} m"),
                );
            }
        }
        let dp = p.key("deadlock");
        for (k, v) in s.deadlock.parameters() {
            self.non_negative(dp.key(k), v, &format!("deadlock.{k}"), MAX_RATE);
        }
        if let Some(m) = &s.robust {
            let rp = p.key("robust");
            let what = [
                "the position-error bound β_p (m)",
                "the velocity-error bound β_v (m/s)",
                "the disturbance bound d (m/s²)",
            ];
            for ((k, v), what) in m.parameters().into_iter().zip(what) {
                self.non_negative(rp.key(k), v, what, MAX_RATE);
            }
            if s.cbf != CbfKind::SecondOrder {
                self.push(Diagnostic::error(rp, crate::safety::ROBUST_NEEDS_SECOND_ORDER).expected_found(
                    "cbf = \"second-order\" with [safety.robust]",
                    format!("cbf = \"{}\"", s.cbf.name()),
                ));
            }
        }
        // Anything the filter itself still rejects (e.g. settings added later).
        if self.errors == 0 {
            if let Err(e) = self.sc.safety_settings().validate() {
                self.push(Diagnostic::error(KeyPath::parse(&e.key()), e.to_string()));
            }
        }
    }

    /// Per-topology values; returns the defined names (first occurrence).
    fn check_topology_specs(&mut self) -> HashMap<String, usize> {
        let n = self.sc.agents.len();
        let p = KeyPath::root().key("topologies");
        let mut names: HashMap<String, usize> = HashMap::new();
        if self.sc.topologies.is_empty() {
            self.error(p.clone(), "a scenario needs at least one topology", "one or more [[topologies]]", "none");
        }
        for (k, t) in self.sc.topologies.iter().enumerate() {
            let tp = p.index(k);
            let name = t.name();
            if name.trim().is_empty() {
                self.error(
                    tp.key("name"),
                    "a topology needs a name (the switching signal refers to it)",
                    "a non-empty name",
                    "\"\"",
                );
            } else if let Some(&first) = names.get(name) {
                self.error(
                    tp.key("name"),
                    format!("topology name `{name}` is already used by topologies[{first}]"),
                    "a unique name",
                    format!("`{name}`"),
                );
            } else {
                names.insert(name.to_string(), k);
            }
            let weight = |c: &mut Self, w: f64, path: KeyPath| c.positive(path, w, "an edge weight", MAX_RATE);
            let agent = |c: &mut Self, id: usize, path: KeyPath, what: &str| {
                if id == 0 || id > n {
                    c.push(Diagnostic::error(path, format!("{what} {id} does not exist")).expected_found(
                        format!("an agent id in 1..={n} (agents are numbered from 1)"),
                        id.to_string(),
                    ));
                    false
                } else {
                    true
                }
            };
            match t {
                TopologySpec::Edges { edges, weights, .. } => {
                    let mut seen: HashSet<[usize; 2]> = HashSet::with_capacity(edges.len());
                    for (e, edge) in edges.iter().enumerate() {
                        let ep = tp.key("edges").index(e);
                        let ok = agent(self, edge[0], ep.index(0), "unknown agent id: agent")
                            & agent(self, edge[1], ep.index(1), "unknown agent id: agent");
                        if ok && edge[0] == edge[1] {
                            self.push(
                                Diagnostic::error(
                                    ep.clone(),
                                    format!("self-loop: agent {} cannot receive from itself", edge[0]),
                                )
                                .expected_found("[from, to] with from ≠ to", format!("[{}, {}]", edge[0], edge[1])),
                            );
                        } else if ok && !seen.insert(*edge) {
                            self.push(Diagnostic::warning(
                                ep,
                                format!("edge [{}, {}] is listed more than once; its weights add up", edge[0], edge[1]),
                            ));
                        }
                    }
                    if let Some(w) = weights {
                        if w.len() != edges.len() {
                            self.error(
                                tp.key("weights"),
                                "one weight per edge",
                                format!("{} weights", edges.len()),
                                format!("{} weights", w.len()),
                            );
                        }
                        for (e, v) in w.iter().enumerate() {
                            weight(self, *v, tp.key("weights").index(e));
                        }
                    }
                }
                TopologySpec::Ring { weight: w, .. }
                | TopologySpec::Complete { weight: w, .. }
                | TopologySpec::Line { weight: w, .. } => {
                    weight(self, *w, tp.key("weight"));
                }
                TopologySpec::Star { centre, weight: w, .. } => {
                    agent(self, *centre, tp.key("centre"), "star centre: agent");
                    weight(self, *w, tp.key("weight"));
                }
                TopologySpec::KNearest { k: kk, weight: w, .. } => {
                    weight(self, *w, tp.key("weight"));
                    if *kk == 0 {
                        self.error(tp.key("k"), "k-nearest needs k ≥ 1", "an integer ≥ 1", "0");
                    } else if n > 1 && *kk > n - 1 {
                        self.push(
                            Diagnostic::warning(
                                tp.key("k"),
                                "k is more than the number of other agents: every agent receives from all",
                            )
                            .expected_found(format!("at most {}", n - 1), kk.to_string()),
                        );
                    }
                    if n > 20_000 {
                        self.error(
                            tp.key("kind"),
                            "k-nearest compares every pair of agents",
                            "at most 20000 agents",
                            n.to_string(),
                        );
                    }
                }
                TopologySpec::Random { root, probability, weight: w, weight_max, .. } => {
                    agent(self, *root, tp.key("root"), "random topology root: agent");
                    if !(probability.is_finite() && (0.0..=1.0).contains(probability)) {
                        self.error(
                            tp.key("probability"),
                            "an edge probability must be a finite number in [0, 1]",
                            "a number in [0, 1]",
                            num(*probability),
                        );
                    }
                    let w_ok = weight(self, *w, tp.key("weight"));
                    if let Some(hi) = weight_max {
                        if weight(self, *hi, tp.key("weight_max")) && w_ok && hi < w {
                            self.error(
                                tp.key("weight_max"),
                                "the weight range is empty",
                                format!("at least weight = {w}"),
                                num(*hi),
                            );
                        }
                    }
                }
            }
        }
        names
    }

    fn check_switching(&mut self, names: &HashMap<String, usize>) {
        let p = KeyPath::root().key("switching");
        let known: Vec<&str> = self.sc.topologies.iter().map(|t| t.name()).collect();
        let mut used: HashSet<usize> = HashSet::new();
        let mut suggestions = 0;
        let mut resolve = |c: &mut Self, name: &str, path: KeyPath, used: &mut HashSet<usize>| {
            if let Some(&k) = names.get(name) {
                used.insert(k);
                return;
            }
            let mut d =
                Diagnostic::error(path, format!("the switching signal names topology `{name}`, which is not defined"))
                    .expected_found(
                        format!(
                            "one of {}",
                            known.iter().take(12).map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
                        ),
                        format!("`{name}`"),
                    );
            suggestions += 1;
            if suggestions <= 20 {
                if let Some(s) = did_you_mean(name, known.iter().copied()) {
                    d = d.help(format!("did you mean `{s}`?"));
                }
            }
            c.push(d);
        };
        let dwell = |c: &mut Self, d: f64, path: KeyPath, what: &str| {
            if !c.positive(path.clone(), d, what, f64::MAX) {
                return;
            }
            if let Some(dt) = c.dt {
                if d < dt * (1.0 - 1e-9) {
                    c.push(
                        Diagnostic::error(path, format!("{what} is shorter than one step"))
                            .expected_found(format!("at least dt = {dt} s"), format!("{} s", num(d))),
                    );
                    return;
                }
            }
            c.on_step(path, d, what);
        };
        match &self.sc.switching {
            None => {
                used.insert(0);
                if self.sc.topologies.len() > 1 {
                    self.push(
                        Diagnostic::warning(
                            p.clone(),
                            "there is no switching signal, so only the first topology is ever used",
                        )
                        .help("add [switching] with kind = \"periodic\", \"table\" or \"random\""),
                    );
                }
            }
            Some(SwitchingSpec::Periodic { cycle, dwell_s }) => {
                if cycle.is_empty() {
                    self.error(
                        p.key("cycle"),
                        "a periodic signal needs at least one topology in its cycle",
                        "a non-empty list of topology names",
                        "[]",
                    );
                }
                for (k, name) in cycle.iter().enumerate() {
                    resolve(self, name, p.key("cycle").index(k), &mut used);
                }
                match dwell_s {
                    Dwell::One(d) => dwell(self, *d, p.key("dwell_s"), "the dwell"),
                    Dwell::Each(v) => {
                        if v.len() != cycle.len() {
                            self.error(
                                p.key("dwell_s"),
                                "one dwell per cycle entry (or a single number for all)",
                                format!("{} dwells", cycle.len()),
                                format!("{} dwells", v.len()),
                            );
                        }
                        for (k, d) in v.iter().enumerate() {
                            dwell(self, *d, p.key("dwell_s").index(k), "a dwell");
                        }
                    }
                }
            }
            Some(SwitchingSpec::Table { entries }) => {
                if entries.is_empty() {
                    self.error(p.key("entries"), "a switching table needs at least one entry", "an entry at 0 s", "[]");
                }
                for (k, e) in entries.iter().enumerate() {
                    let ep = p.key("entries").index(k);
                    resolve(self, &e.topology, ep.key("topology"), &mut used);
                    if !self.time(ep.key("time_s"), e.time_s, "a switching instant") {
                        continue;
                    }
                    if k == 0 && e.time_s != 0.0 {
                        self.error(
                            ep.key("time_s"),
                            "the first table entry must start at 0 s",
                            "0",
                            format!("{} s", num(e.time_s)),
                        );
                    } else if k > 0 && entries[k - 1].time_s.is_finite() && e.time_s <= entries[k - 1].time_s {
                        self.error(
                            ep.key("time_s"),
                            "switching table entries are out of order",
                            format!("a time after entries[{}] ({} s)", k - 1, entries[k - 1].time_s),
                            format!("{} s", num(e.time_s)),
                        );
                    } else {
                        self.on_step(ep.key("time_s"), e.time_s, "a switching instant");
                        if let Some(d) = self.duration.filter(|d| e.time_s >= *d && k > 0) {
                            self.push(
                                Diagnostic::warning(ep.key("time_s"), "this switch comes after the run ends")
                                    .expected_found(format!("a time before {d} s"), format!("{} s", e.time_s)),
                            );
                        }
                    }
                }
            }
            Some(SwitchingSpec::Random { topologies, min_dwell_s, max_dwell_s, .. }) => {
                if topologies.is_empty() {
                    used.extend(0..self.sc.topologies.len());
                }
                for (k, name) in topologies.iter().enumerate() {
                    resolve(self, name, p.key("topologies").index(k), &mut used);
                }
                let lo = self.positive(p.key("min_dwell_s"), *min_dwell_s, "the minimum dwell", f64::MAX);
                let hi = self.positive(p.key("max_dwell_s"), *max_dwell_s, "the maximum dwell", f64::MAX);
                if lo {
                    if let Some(dt) = self.dt.filter(|dt| *min_dwell_s < dt * (1.0 - 1e-9)) {
                        self.push(
                            Diagnostic::error(p.key("min_dwell_s"), "the minimum dwell is shorter than one step")
                                .expected_found(format!("at least dt = {dt} s"), format!("{min_dwell_s} s")),
                        );
                    }
                }
                if lo && hi && max_dwell_s < min_dwell_s {
                    self.error(
                        p.key("max_dwell_s"),
                        "the dwell range is empty",
                        format!("at least min_dwell_s = {min_dwell_s} s"),
                        format!("{max_dwell_s} s"),
                    );
                }
                let pool = if topologies.is_empty() { self.sc.topologies.len() } else { topologies.len() };
                if pool == 1 {
                    self.push(Diagnostic::warning(
                        p.key("topologies"),
                        "a random signal over one topology never switches",
                    ));
                }
            }
        }
        if self.errors == 0 {
            for (k, t) in self.sc.topologies.iter().enumerate() {
                if !used.contains(&k) {
                    self.push(Diagnostic::warning(
                        KeyPath::root().key("topologies").index(k),
                        format!("topology `{}` is never used by the switching signal", t.name()),
                    ));
                }
            }
        }
    }

    /// Phase values (order, times, centres, shapes); true when the plan can be built.
    fn check_phases(&mut self) -> bool {
        let before = self.errors;
        let p = KeyPath::root().key("phases");
        let phases = &self.sc.phases;
        let n = self.sc.agents.len();
        if phases.is_empty() {
            self.error(p.clone(), "a scenario needs at least one formation phase", "one or more [[phases]]", "none");
        }
        for (k, ph) in phases.iter().enumerate() {
            let pp = p.index(k);
            if self.time(pp.key("start_s"), ph.start_s, "a phase start") {
                if k == 0 && ph.start_s != 0.0 {
                    self.error(
                        pp.key("start_s"),
                        "the first phase must start at 0 s",
                        "0",
                        format!("{} s", num(ph.start_s)),
                    );
                } else if k > 0 && phases[k - 1].start_s.is_finite() && ph.start_s <= phases[k - 1].start_s {
                    self.error(
                        pp.key("start_s"),
                        "phases are out of order",
                        format!("a start after phases[{}].start_s = {} s", k - 1, phases[k - 1].start_s),
                        format!("{} s", num(ph.start_s)),
                    );
                } else {
                    self.on_step(pp.key("start_s"), ph.start_s, "a phase start");
                    if let Some(d) = self.duration.filter(|d| k > 0 && ph.start_s >= *d) {
                        self.push(
                            Diagnostic::warning(
                                pp.key("start_s"),
                                "this phase starts after the run ends and is never flown",
                            )
                            .expected_found(format!("a start before {d} s"), format!("{} s", ph.start_s)),
                        );
                    }
                }
            }
            if let Transition::Smooth { duration_s } = ph.transition {
                let tp = pp.key("transition").key("duration_s");
                if self.positive(tp.clone(), duration_s, "a transition length", f64::MAX) {
                    if k == 0 {
                        self.push(Diagnostic::warning(
                            pp.key("transition"),
                            "the first phase has nothing to blend from; its transition is ignored",
                        ));
                    }
                    if let Some(next) = phases.get(k + 1).filter(|nx| nx.start_s.is_finite() && ph.start_s.is_finite())
                    {
                        if ph.start_s + duration_s > next.start_s + 1e-9 {
                            self.error(
                                tp,
                                "the smooth transition runs into the next phase",
                                format!(
                                    "at most {} s (phases[{}] starts at {} s)",
                                    next.start_s - ph.start_s,
                                    k + 1,
                                    next.start_s
                                ),
                                format!("{duration_s} s"),
                            );
                        }
                    }
                }
            }
            self.check_centre(&ph.centre, pp.key("centre"));
            self.check_shape(&ph.shape, n, pp.key("shape"));
        }
        self.errors == before
    }

    fn check_centre(&mut self, c: &CentreSpec, p: KeyPath) {
        let kind = c.kind();
        let (required, optional) = kind.keys();
        let set = c.keys_set();
        for k in &set {
            if !required.contains(k) && !optional.contains(k) {
                let owners: Vec<&str> = CentreKind::ALL
                    .iter()
                    .filter(|kd| kd.keys().0.contains(k) || kd.keys().1.contains(k))
                    .map(|kd| kd.as_str())
                    .collect();
                let mut allowed: Vec<&str> = required.iter().chain(optional).copied().collect();
                allowed.push("time_shift_s");
                let d = Diagnostic::error(
                    p.key(*k),
                    format!("key `{k}` does not apply to a centre of kind `{}`", kind.as_str()),
                )
                .expected_found(format!("one of: kind, {}", allowed.join(", ")), format!("`{k}`"));
                let hint = if c.kind.is_none() {
                    format!(
                        "`{k}` belongs to kind {}; add kind = \"{}\"",
                        owners.join(" or "),
                        owners.first().copied().unwrap_or("axes")
                    )
                } else {
                    format!("`{k}` belongs to kind {}", owners.join(" or "))
                };
                self.push(d.help(hint));
            }
        }
        for k in required {
            if !set.contains(k) {
                self.push(
                    Diagnostic::error(
                        p.key(*k),
                        format!("missing required key `{k}` for a centre of kind `{}`", kind.as_str()),
                    )
                    .expected_found(format!("keys {}", required.join(", ")), format!("no `{k}`")),
                );
            }
        }
        if kind == CentreKind::Axes && set.is_empty() {
            self.push(Diagnostic::error(p.clone(), "the centre says nothing").expected_found(
                "a `kind` (constant, line, circle, helix, waypoints) or per-axis `x`, `y`, `z` signals",
                "an empty table",
            ));
        }
        if let Some(s) = c.time_shift_s {
            self.finite(p.key("time_shift_s"), s, "the time shift", f64::MAX);
        }
        for (axis, sig) in [("x", &c.x), ("y", &c.y), ("z", &c.z)] {
            let Some(sig) = sig else { continue };
            let ap = p.key(axis);
            for (k, v) in sig.poly.iter().enumerate() {
                self.finite(ap.key("poly").index(k), *v, "a polynomial coefficient", f64::MAX);
            }
            for (k, s) in sig.sines.iter().enumerate() {
                let sp = ap.key("sines").index(k);
                self.finite(sp.key("amplitude"), s.amplitude, "an amplitude (m)", MAX_LENGTH_M);
                self.finite(sp.key("omega"), s.omega, "an angular frequency (rad/s)", MAX_RATE);
                self.finite(sp.key("phase"), s.phase, "a phase (rad)", 1e9);
            }
        }
        for (k, v) in [("point", &c.point), ("start", &c.start), ("origin", &c.origin)] {
            if let Some(v) = v {
                self.vec3(p.key(k), v, "a position (m)", MAX_LENGTH_M);
            }
        }
        if let Some(v) = &c.velocity {
            self.vec3(p.key("velocity"), v, "a velocity (m/s)", MAX_SPEED_MPS);
        }
        if let Some(r) = c.radius {
            self.positive(p.key("radius"), r, "the radius", MAX_LENGTH_M);
        }
        if let Some(w) = c.omega {
            self.finite(p.key("omega"), w, "the angular rate (rad/s)", MAX_RATE);
        }
        if let Some(v) = c.phase_deg {
            self.finite(p.key("phase_deg"), v, "the phase (deg)", 1e9);
        }
        if let Some(v) = c.climb {
            self.finite(p.key("climb"), v, "the climb rate (m/s)", MAX_SPEED_MPS);
        }
        if let (Some(times), Some(points)) = (&c.times_s, &c.points) {
            if times.len() != points.len() {
                self.error(
                    p.key("points"),
                    "one point per waypoint time",
                    format!("{} points", times.len()),
                    format!("{} points", points.len()),
                );
            }
            if times.len() < 2 {
                self.error(
                    p.key("times_s"),
                    "a waypoint path needs at least two waypoints",
                    "two or more times",
                    times.len().to_string(),
                );
            }
            for (k, t) in times.iter().enumerate() {
                if self.finite(p.key("times_s").index(k), *t, "a waypoint time", f64::MAX)
                    && k > 0
                    && times[k - 1].is_finite()
                    && *t <= times[k - 1]
                {
                    self.error(
                        p.key("times_s").index(k),
                        "waypoint times are out of order",
                        format!("a time after {} s", times[k - 1]),
                        format!("{t} s"),
                    );
                }
            }
            for (k, pt) in points.iter().enumerate() {
                self.vec3(p.key("points").index(k), pt, "a waypoint (m)", MAX_LENGTH_M);
            }
        }
    }

    fn check_shape(&mut self, shape: &Shape, n: usize, p: KeyPath) {
        if let Shape::Offsets { offsets } = shape {
            if offsets.len() != n {
                self.error(
                    p.key("offsets"),
                    "an explicit shape needs one offset per agent",
                    format!("{n} offsets"),
                    format!("{} offsets", offsets.len()),
                );
            }
            for (k, o) in offsets.iter().enumerate() {
                self.vec3(p.key("offsets").index(k), o, "an offset (m)", MAX_LENGTH_M);
            }
            return;
        }
        let length =
            |c: &mut Self, v: f64, key: &str| c.positive(p.key(key), v, &format!("the shape's {key}"), MAX_LENGTH_M);
        let ok = match shape {
            Shape::Wedge { spacing, heading_deg, .. } => {
                length(self, *spacing, "spacing")
                    & self.finite(p.key("heading_deg"), *heading_deg, "the heading (deg)", 1e9)
            }
            Shape::Line { spacing, direction } => {
                length(self, *spacing, "spacing")
                    & self.vec3(p.key("direction"), direction, "a direction", MAX_LENGTH_M)
            }
            Shape::Polygon { radius, phase_deg } => {
                length(self, *radius, "radius") & self.finite(p.key("phase_deg"), *phase_deg, "the phase (deg)", 1e9)
            }
            Shape::Grid { spacing, .. } => length(self, *spacing, "spacing"),
            Shape::Sphere { radius } => length(self, *radius, "radius"),
            _ => true,
        };
        if !ok {
            return;
        }
        // The shape's own checks (angles, counts, zero vectors, overall size).
        match shape.offsets(n.min(100_000)) {
            Ok(off) => {
                if off.iter().any(|o| o.amax() > MAX_LENGTH_M) {
                    self.error(
                        p,
                        "the shape is too large",
                        format!("offsets within {MAX_LENGTH_M:e} m"),
                        "larger offsets",
                    );
                }
            }
            Err(ReferenceError::BadShapeParameter { name, value, why }) => {
                self.error(p.key(name), format!("shape parameter `{name}` {why}"), why.to_string(), num(value));
            }
            Err(e) => self.push(Diagnostic::error(p, e.to_string())),
        }
    }

    fn check_initial_states(&mut self) {
        let s = &self.sc.safety;
        let p = KeyPath::root().key("agents");
        let pos = self.sc.initial_positions();
        if !pos.iter().all(|q| q.iter().all(|c| c.is_finite())) {
            return;
        }
        let ds = s.safety_distance_m;
        if !(ds.is_finite() && ds > 0.0) {
            return;
        }
        let close = close_pairs(&pos, ds, 6);
        for (k, &(i, j, d)) in close.iter().enumerate() {
            if k == 5 {
                self.push(Diagnostic::error(
                    p.clone(),
                    "further agents start closer than D_s (only the first five pairs are shown)",
                ));
                break;
            }
            let d = Diagnostic::error(
                p.index(j).key("p"),
                format!("agents {} and {} start closer than the safety distance D_s", i + 1, j + 1),
            )
            .expected_found(format!("at least safety.safety_distance_m = {ds} m"), format!("{d:.4} m"));
            if s.enabled {
                self.push(d.help("the barrier h = ‖Δp‖² − D_s² must start non-negative"));
            } else {
                self.push(Diagnostic {
                    severity: Severity::Warning,
                    ..d.help("the filter is disabled, so this is only measured")
                });
            }
        }
        if s.enabled && s.cbf == CbfKind::SecondOrder && close.is_empty() && s.gamma.is_finite() && s.gamma > 0.0 {
            // ḣ + γ_h·h ≥ 0 at t = 0 puts every pair in the safe set the filter keeps over
            // every hold (model §7.1). A pair at distance d closing at w has ψ₁ ≥ γ_h(d² − D²)
            // − 2dw, ≥ 0 beyond w/γ_h + √(w²/γ_h² + D²): only pairs within that can fail.
            let gh = self.dt.map_or(s.gamma, |dt| s.hold_rate(dt));
            let vel: Vec<Vec3> = self.sc.agents.iter().map(|a| Vec3::from(a.v)).collect();
            let w = 2.0 * vel.iter().map(|x| x.norm()).fold(0.0, f64::max);
            let reach = (w / gh + ((w / gh).powi(2) + ds * ds).sqrt()).max(2.0 * ds);
            // At rest every pair outside D_s has ψ₁ = γ_h·h ≥ 0: nothing to check.
            let limit = if w > 0.0 { 1_000_000 } else { 0 };
            for (i, j, _) in close_pairs(&pos, reach, limit) {
                let (dp, dv) = (pos[i] - pos[j], vel[i] - vel[j]);
                let h = dp.norm_squared() - ds * ds;
                let hdot = 2.0 * dp.dot(&dv);
                if hdot + gh * h < -1e-9 {
                    self.push(
                        Diagnostic::warning(
                            p.index(j).key("v"),
                            format!(
                                "agents {} and {} start closing too fast for the barrier to guarantee safety",
                                i + 1,
                                j + 1
                            ),
                        )
                        .expected_found(
                            format!("ḣ + γ_h·h ≥ 0 at t = 0 (γ_h = {gh} /s)"),
                            format!("{:.4}", hdot + gh * h),
                        ),
                    );
                    break;
                }
            }
        }
        if !s.enabled {
            return;
        }
        for (i, q) in pos.iter().enumerate() {
            for (k, o) in s.obstacles.iter().enumerate() {
                let c = Vec3::from(o.centre);
                if o.radius.is_finite() && (q - c).norm() < o.radius {
                    self.push(
                        Diagnostic::error(
                            p.index(i).key("p"),
                            format!("agent {} starts inside obstacle safety.obstacles[{k}]", i + 1),
                        )
                        .expected_found(
                            format!("at least {} m from its centre", o.radius),
                            format!("{:.4} m", (q - c).norm()),
                        ),
                    );
                }
            }
            if let Some(lo) = s.altitude_min_m.filter(|lo| q.z < *lo) {
                self.push(
                    Diagnostic::error(p.index(i).key("p").index(2), format!("agent {} starts below the floor", i + 1))
                        .expected_found(format!("z ≥ safety.altitude_min_m = {lo} m"), format!("{} m", q.z)),
                );
            }
            if let Some(hi) = s.altitude_max_m.filter(|hi| q.z > *hi) {
                self.push(
                    Diagnostic::error(
                        p.index(i).key("p").index(2),
                        format!("agent {} starts above the ceiling", i + 1),
                    )
                    .expected_found(format!("z ≤ safety.altitude_max_m = {hi} m"), format!("{} m", q.z)),
                );
            }
        }
    }

    /// Builds each valid topology and checks for a spanning tree.
    fn check_topology_graphs(&mut self) {
        let g = self.sc.gains;
        let consensus = g.k1 == 0.0 && g.k2 == 0.0;
        let initial = self.sc.initial_positions();
        if !initial.iter().all(|q| q.iter().all(|c| c.is_finite())) {
            return;
        }
        for (k, spec) in self.sc.topologies.iter().enumerate() {
            let Ok(t) = self.sc.topology(k, &initial) else { continue };
            if initial.len() < 2 || t.has_spanning_tree() {
                continue;
            }
            let no_input: Vec<usize> =
                (0..t.agents()).filter(|&i| t.in_neighbours(i).is_empty()).map(|i| i + 1).collect();
            let why = if no_input.len() >= 2 {
                format!("agents {} receive from nobody, so they cannot agree", list(&no_input))
            } else {
                let root = no_input.first().map_or(0, |r| r - 1);
                let missed: Vec<usize> = t.unreached_from(root).into_iter().map(|i| i + 1).collect();
                format!("agent {} does not reach agents {}", root + 1, list(&missed))
            };
            let path = KeyPath::root().key("topologies").index(k);
            let msg = format!("topology `{}` has no directed spanning tree: {why}", spec.name());
            if consensus {
                self.push(
                    Diagnostic::error(path, msg)
                        .expected_found("a spanning tree (needed when k1 = k2 = 0)", "none")
                        .help("with k1 = k2 = 0 the protocol is pure consensus and Theorem 1 needs a spanning tree in every topology"),
                );
            } else {
                self.push(Diagnostic::warning(path, msg).help(
                    "k1, k2 > 0 still track each agent's own reference, but this topology does not hold the shape together",
                ));
            }
        }
    }

    /// With a finite sensing range and the sensing-speed limit on: whether the references or
    /// the initial velocities ask for more speed than the cap allows (then agents are held to
    /// the cap and lag behind their references).
    fn check_speeds(&mut self) {
        let s = &self.sc.safety;
        let (Some(dt), true) = (self.dt, s.enabled && s.sensing_speed_limit) else { return };
        let Some(cap) = s.sensing_speed_cap(dt) else {
            if let Some(r) = s.sensing_range_m.filter(|r| *r > s.safety_distance_m) {
                self.push(
                    Diagnostic::warning(
                        KeyPath::root().key("safety").key("sensing_range_m"),
                        "the sensing range is too short for any speed at this step: the sensing-speed cap is 0",
                    )
                    .expected_found(format!("a range well above D_s = {} m", s.safety_distance_m), format!("{r} m")),
                );
            }
            return;
        };
        let limit = s.speed_max_mps.map_or(cap, |v| v.min(cap));
        if limit < cap {
            return; // the user's own limit is the tighter one, and says so itself
        }
        let cap_text = || {
            format!(
                "at most the sensing-speed cap {cap:.3} m/s (γ = {}, R_sense = {} m, D_s = {} m, dt = {dt} s)",
                s.gamma,
                s.sensing_range_m.unwrap_or(f64::INFINITY),
                s.safety_distance_m
            )
        };
        for (i, a) in self.sc.agents.iter().enumerate() {
            let speed = Vec3::from(a.v).norm();
            if speed > cap {
                self.push(
                    Diagnostic::warning(
                        KeyPath::root().key("agents").index(i).key("v"),
                        format!("agent {} starts faster than the sensing range can protect", i + 1),
                    )
                    .expected_found(cap_text(), format!("{speed:.3} m/s")),
                );
                break;
            }
        }
        let Ok(plan) = self.sc.build_plan() else { return };
        let horizon = self.duration.unwrap_or(0.0);
        // Every phase and every blend, densely; at most ~2·10⁵ reference evaluations.
        let mut times = Vec::new();
        let phases = plan.phases();
        for (k, ph) in phases.iter().enumerate() {
            let end = phases.get(k + 1).map_or(horizon, |n| n.start_s).min(horizon);
            let blend = match ph.transition {
                Transition::Smooth { duration_s } => Some((ph.start_s, (ph.start_s + duration_s).min(end))),
                Transition::Hard => None,
            };
            for (a, b) in [Some((ph.start_s, end)), blend].into_iter().flatten() {
                if b > a {
                    times.extend((0..=64).map(|j| a + (b - a) * j as f64 / 64.0));
                }
            }
        }
        let n = plan.agents();
        let stride = (n * times.len() / 200_000).max(1);
        let mut worst = (0.0f64, 0usize, 0.0f64);
        for &t in &times {
            let at = plan.at(t);
            for i in (0..n).step_by(stride) {
                let v = plan.reference_from(&at, i).v.norm();
                if v > worst.0 {
                    worst = (v, i, t);
                }
            }
        }
        if worst.0 > cap {
            self.push(
                Diagnostic::warning(
                    KeyPath::root().key("phases"),
                    format!(
                        "the references move faster than the sensing range can protect: agent {} at t = {:.2} s; \
                         agents are held to the cap and will lag behind",
                        worst.1 + 1,
                        worst.2
                    ),
                )
                .expected_found(cap_text(), format!("{:.3} m/s", worst.0))
                .help("raise safety.sensing_range_m or safety.gamma, slow the references, or set safety.sensing_speed_limit = false to fly faster without the guarantee"),
            );
        }
    }

    /// Warns when the protocol's discrete closed loop (sample-and-hold at dt,
    /// [`crate::stability::sampled`]) is unstable on a topology the switching signal uses,
    /// although small enough steps would be stable. Cheap at any N: structured spectra (acyclic,
    /// circulant) at any size, dense ones up to
    /// [`crate::stability::sampled::VALIDATION_MAX_DENSE_AGENTS`] agents, and otherwise only
    /// λ = 0, an eigenvalue of every Laplacian — so it never warns on a guess. Gains for which no
    /// dt is stable (Theorem 1 fails in continuous time) are not a dt problem and are left to
    /// `skein analyze`.
    fn check_sampled_stability(&mut self) {
        use crate::stability::sampled::VALIDATION_MAX_DENSE_AGENTS as MAX_DENSE;
        use crate::stability::sampled::{included_eigenvalues, max_stable_dt, spectral_radius, zero_mode};
        use crate::stability::{laplacian_spectrum, SpectrumMethod};
        let Some(dt) = self.dt else { return };
        let g = self.sc.gains;
        if !g.as_array().iter().all(|k| k.is_finite() && *k >= 0.0) {
            return;
        }
        let initial = self.sc.initial_positions();
        if !initial.iter().all(|q| q.iter().all(|c| c.is_finite())) {
            return;
        }
        // The topologies the signal can activate (without a signal, the first one).
        let all: Vec<&str> = self.sc.topologies.iter().map(|t| t.name()).collect();
        let used: Vec<&str> = match &self.sc.switching {
            None => all.iter().take(1).copied().collect(),
            Some(SwitchingSpec::Periodic { cycle, .. }) => cycle.iter().map(String::as_str).collect(),
            Some(SwitchingSpec::Table { entries }) => entries.iter().map(|e| e.topology.as_str()).collect(),
            Some(SwitchingSpec::Random { topologies, .. }) if topologies.is_empty() => all.clone(),
            Some(SwitchingSpec::Random { topologies, .. }) => topologies.iter().map(String::as_str).collect(),
        };
        let n = initial.len();
        // (name, ρ, λ at ρ, largest stable dt, whether every eigenvalue was checked)
        let mut unstable: Vec<(String, f64, nalgebra::Complex<f64>, f64, bool)> = Vec::new();
        for (k, spec) in self.sc.topologies.iter().enumerate().filter(|(_, t)| used.contains(&t.name())) {
            // k-nearest graphs have no structure to exploit, and building one is O(N² log N).
            let skip_build = n > MAX_DENSE && matches!(spec, TopologySpec::KNearest { .. });
            let spectrum = if skip_build {
                None
            } else {
                self.sc.topology(k, &initial).ok().map(|t| laplacian_spectrum(&t, MAX_DENSE))
            };
            let (eig, complete) = match spectrum {
                Some(s) if s.method != SpectrumMethod::Skipped => (included_eigenvalues(&s.eigenvalues, &g), true),
                _ => (zero_mode(&g), false),
            };
            let (rho, at) = spectral_radius(&eig, &g, dt);
            let Some(at) = at else { continue };
            if rho < 1.0 {
                continue;
            }
            // Only when unstable: the limit costs a few hundred root evaluations per eigenvalue.
            if let Some((limit, _)) = max_stable_dt(&eig, &g) {
                unstable.push((spec.name().to_string(), rho, at, limit, complete));
            }
        }
        if unstable.is_empty() {
            return;
        }
        let lam = |z: nalgebra::Complex<f64>| {
            let clean = |v: f64| if v.abs() < 5e-13 { 0.0 } else { v };
            let (re, im) = (clean(z.re), clean(z.im));
            if im == 0.0 {
                format!("{re:.4}")
            } else {
                format!("{re:.4} {} {:.4}i", if im < 0.0 { '−' } else { '+' }, im.abs())
            }
        };
        let secs = |v: f64| if v < 1e-3 { format!("{v:.3e} s") } else { format!("{v:.4} s") };
        let each: Vec<String> = unstable
            .iter()
            .map(|(name, rho, at, _, complete)| {
                let bound = if *complete { "" } else { "at least " };
                format!("`{name}` (spectral radius {bound}{rho:.4}, at eigenvalue λ = {} of its Laplacian)", lam(*at))
            })
            .collect();
        let limit = unstable.iter().map(|u| u.3).fold(f64::INFINITY, f64::min);
        let partial = unstable.iter().any(|u| !u.4);
        let which = if unstable.len() == 1 { "topology" } else { "topologies" };
        let mut help = format!(
            "under sample-and-hold the errors grow by the spectral radius every step; lower dt_s below {}, or lower the gains (k1 = {}, k2 = {}, k3 = {}, k4 = {})",
            secs(limit),
            g.k1,
            g.k2,
            g.k3,
            g.k4
        );
        if partial {
            help += &format!(
                "; for N = {n} > {MAX_DENSE} without graph structure only λ = 0 was checked, so the largest stable dt is at most this"
            );
        }
        self.push(
            Diagnostic::warning(
                KeyPath::root().key("simulation").key("dt_s"),
                format!(
                    "the discrete closed loop of the protocol is unstable at this dt for {which} {}",
                    each.join(", ")
                ),
            )
            .expected_found(
                format!(
                    "dt_s < {}, the largest stable step for these gains{}",
                    secs(limit),
                    if partial { " (at most)" } else { "" }
                ),
                secs(dt),
            )
            .help(help),
        );
    }

    /// Checks on the assembled plan: reference magnitudes, jumps, shape spacing.
    fn check_plan(&mut self) {
        let Ok(plan) = self.sc.build_plan() else { return };
        let p = KeyPath::root().key("phases");
        let horizon = self.duration.unwrap_or(0.0);
        let phases = plan.phases();
        for (k, ph) in phases.iter().enumerate() {
            // Sample the centre wherever it is used: its phase and the next phase's blend.
            let start = ph.start_s;
            let mut end = phases.get(k + 1).map_or(horizon, |nx| match nx.transition {
                Transition::Smooth { duration_s } => nx.start_s + duration_s,
                Transition::Hard => nx.start_s,
            });
            end = end.min(horizon.max(start));
            for s in 0..=64 {
                let t = start + (end - start) * s as f64 / 64.0;
                let r = ph.centre.eval(t);
                let bad = |v: &Vec3, max: f64| !v.iter().all(|c| c.is_finite() && c.abs() <= max);
                if bad(&r.p, MAX_LENGTH_M) || bad(&r.v, MAX_SPEED_MPS) || bad(&r.a, MAX_RATE) {
                    self.push(
                        Diagnostic::error(p.index(k).key("centre"), "the centre trajectory leaves the range skein can simulate")
                            .expected_found(
                                format!("|position| ≤ {MAX_LENGTH_M:e} m, |velocity| ≤ {MAX_SPEED_MPS:e} m/s, |acceleration| ≤ {MAX_RATE:e} m/s²"),
                                format!("position {:?}, velocity {:?}, acceleration {:?} at t = {t} s", r.p.as_slice(), r.v.as_slice(), r.a.as_slice()),
                            ),
                    );
                    break;
                }
            }
            if k > 0 && ph.transition == Transition::Hard && ph.start_s < horizon.max(f64::MIN_POSITIVE) {
                let (jp, jv) = plan.jump_at(k);
                if jp > 1e-9 || jv > 1e-9 {
                    self.push(
                        Diagnostic::warning(
                            p.index(k).key("transition"),
                            format!(
                                "hard formation switch: the reference jumps by {jp:.3} m in position and {jv:.3} m/s in velocity at t = {} s",
                                ph.start_s
                            ),
                        )
                        .help("Theorems 2–3 assume a continuous reference; transition = { kind = \"smooth\", duration_s = … } blends it"),
                    );
                }
            }
            let ds = self.sc.safety.safety_distance_m;
            if self.sc.safety.enabled && ds.is_finite() && ds > 0.0 {
                if let Some(&(i, j, d)) = close_pairs(&ph.offsets, ds * (1.0 - 1e-9), 1).first() {
                    self.push(
                        Diagnostic::warning(
                            p.index(k).key("shape"),
                            format!("the shape puts agents {} and {} closer than D_s; the filter will keep them from their references", i + 1, j + 1),
                        )
                        .expected_found(format!("slots at least D_s = {ds} m apart"), format!("{d:.4} m")),
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::did_you_mean;

    #[test]
    fn did_you_mean_takes_typos_and_leaves_far_names() {
        let kinds = ["edges", "ring", "star", "complete", "line", "k-nearest", "random"];
        // A swap of two letters is one edit (plain Levenshtein counts two, over the limit of 1).
        assert_eq!(did_you_mean("rign", kinds), Some("ring"));
        assert_eq!(did_you_mean("RING", kinds), Some("ring"), "case does not count");
        assert_eq!(did_you_mean("k-naerest", kinds), Some("k-nearest"));
        assert_eq!(did_you_mean("tree", kinds), None, "two edits from `line`, over the limit");
        assert_eq!(did_you_mean("", kinds), None);
        assert_eq!(did_you_mean("ring", []), None);
        // Ties go to the first candidate.
        assert_eq!(did_you_mean("G0", ["G1", "G2"]), Some("G1"));
        assert_eq!(did_you_mean(&"r".repeat(65), ["r".repeat(65).as_str()]), None, "long input is not compared");
    }
}
