//! `skein sweep` and `skein sweep-merge`: Monte Carlo campaigns over one scenario.
//!
//! A sweep is N runs of one scenario. Run i (0-based) gets the seed [`run_seed`]`(S, i)`,
//! written into its scenario's `simulation.seed`; every random draw of the run — the values of
//! the `--vary` keys, the `--jitter` of the initial positions — comes from ChaCha8 seeded with
//! that seed, one stream per purpose ([`STREAM_VARY`], [`STREAM_JITTER`]). So a run's result
//! depends on (scenario, S, i, the `--vary`/`--jitter` arguments) only: never on the number of
//! threads, nor on which shard ran it.
//!
//! Each run's scenario is the base scenario's TOML document with the drawn values written in
//! ([`vary::set`]), loaded and validated through the same path as `skein run`
//! ([`load::check_source_system`]). Before any run starts, every `--vary` key is checked (it
//! exists, or is a key the format knows; it is a number) and the scenario is validated with
//! each distribution's representative values (both ends of a uniform, the mean of a normal,
//! every choice), and then every run's own scenario is validated: a bad range fails at once,
//! with the placed diagnostic a bad scenario key gets, and never at run 731.
//!
//! Outputs (module [`table`] for the columns): `runs.csv`, `summary.json`, `timing.csv` and
//! four SVG figures; a shard (`--shard K/N`, or from the environment: see [`shard_from_env`])
//! writes `shard-K-of-N/{runs.csv,timing.csv,shard.json}` under the output folder instead, and
//! [`merge`] joins shards into exactly what the unsharded sweep writes.

pub mod plots;
pub mod table;
pub mod vary;

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use skein::builtin::GENERATED;
use skein::scenario::{KeyPath, PathSeg, Scenario};
use skein::sim::{NoObserver, System};
use skein_cli::digest::fnv1a64;
use skein_cli::load::{self, BadScenario, Overrides, Rejected};
use skein_cli::{atomic, errln};
use std::path::{Path, PathBuf};
use table::{Cell, FigureStats, Row, Timing};
use toml_edit::DocumentMut;
use vary::{Num, Set, VarySpec};

/// Largest `--runs`.
pub const MAX_RUNS: u64 = 10_000_000;

/// The ChaCha8 stream of a run's `--vary` draws (one draw per `--vary`, in the order given).
pub const STREAM_VARY: u64 = 1;
/// The ChaCha8 stream of a run's `--jitter` draws (agent by agent).
pub const STREAM_JITTER: u64 = 2;

/// A violation: a step with a pair closer than D_s minus this (m) at some time of it, as in
/// every run's summary (model §7.8).
pub const VIOLATION_TOLERANCE_M: f64 = 1e-6;

/// The seed rule, as written into summary.json and shard.json.
pub const SEED_RULE: &str = "run_seed(S, i) = splitmix64(S + (i + 1)·0x9E3779B97F4A7C15) >> 1: the (i+1)-th \
                             output of SplitMix64 started from S, top 63 bits; ChaCha8 seeded with it draws the \
                             run's --vary values (stream 1) and --jitter (stream 2)";

/// The percentile definition, as written into summary.json.
pub const PERCENTILE_RULE: &str =
    "nearest rank: p-th percentile = the ⌈p/100·n⌉-th smallest of the n runs with a value (the smallest for p = 0)";

/// SplitMix64's output function.
fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of run `i` of a sweep with base seed `base`: the (i+1)-th output of SplitMix64
/// started from `base`, shifted right by one bit so that it is below 2^63 and fits a TOML
/// integer. Depends on (`base`, `i`) only.
pub fn run_seed(base: u64, i: u64) -> u64 {
    let state = base.wrapping_add(i.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    splitmix64_mix(state) >> 1
}

/// What defines a sweep: the same in every shard of it, in summary.json and in shard.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// The skein version that ran it.
    pub skein_version: String,
    /// The scenario's name.
    pub scenario: String,
    /// FNV-1a 64 of the base scenario's TOML text.
    pub scenario_fnv1a64: String,
    /// The base seed S.
    pub base_seed: u64,
    /// Number of runs N.
    pub runs: u64,
    /// How run i's seed and draws follow from (S, i).
    pub seed_rule: String,
    /// The `--vary` arguments, in order (spaces removed).
    pub vary: Vec<String>,
    /// `--jitter` radius (m), if given.
    pub jitter_m: Option<f64>,
    /// D_s of the base scenario (m).
    pub safety_distance_m: f64,
    /// A violation is a step with a pair closer than D_s minus this (m).
    pub violation_tolerance_m: f64,
    /// The percentile definition of `figures`.
    pub percentiles: String,
    /// The columns of runs.csv.
    pub columns: Vec<String>,
}

impl Params {
    /// The figure columns' names.
    fn figure_names(&self) -> &[String] {
        &self.columns[3 + self.vary.len()..]
    }
}

/// Run counts of summary.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Runs in the table.
    pub runs: u64,
    /// Runs that flew their whole horizon.
    pub completed: u64,
    /// Runs that stopped because a state or input was no longer finite.
    pub diverged: u64,
    /// Runs with any violation (a step with a pair closer than D_s − tolerance).
    pub with_violation: u64,
    /// Runs with an infeasible (relaxed) QP at some step.
    pub with_infeasible_steps: u64,
    /// Runs with a failed QP solve at some step.
    pub with_failed_steps: u64,
}

/// Runs left out of a partial merge (`sweep-merge --allow-missing`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Missing {
    /// How many runs are missing.
    pub runs: u64,
    /// The shards (K of N) that were not found.
    pub shards: Vec<u64>,
}

/// summary.json of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSummary {
    /// What the sweep is.
    #[serde(flatten)]
    pub params: Params,
    /// Only in a partial merge: the runs that are not in these files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub missing: Option<Missing>,
    /// Run counts.
    pub counts: Counts,
    /// For each figure of runs.csv: min, nearest-rank p1/p50/p99, max over the runs.
    pub figures: Vec<FigureStats>,
}

/// summary.json's contents for `rows` (in run order).
pub fn summarize(params: &Params, rows: &[Row], missing: Option<Missing>) -> SweepSummary {
    let names = params.figure_names();
    let col = |name: &str| names.iter().position(|n| n == name);
    let positive = |name: &str| {
        let j = col(name);
        rows.iter().filter(|r| j.and_then(|j| r.figures[j].number()).is_some_and(|x| x > 0.0)).count() as u64
    };
    let completed = rows.iter().filter(|r| r.status == "completed").count() as u64;
    SweepSummary {
        params: params.clone(),
        missing,
        counts: Counts {
            runs: rows.len() as u64,
            completed,
            diverged: rows.len() as u64 - completed,
            with_violation: positive("violations"),
            with_infeasible_steps: positive("infeasible_steps"),
            with_failed_steps: positive("failed_steps"),
        },
        figures: names.iter().enumerate().map(|(j, n)| table::stats(n, rows, j)).collect(),
    }
}

/// A sweep ready to run: the base scenario and how each run departs from it.
pub struct Sweep {
    /// Where the scenario came from (a path, or `<built-in NAME>`).
    pub origin: String,
    base: DocumentMut,
    specs: Vec<VarySpec>,
    agents: usize,
    /// What defines the sweep.
    pub params: Params,
}

/// One run's scenario: its seed, the values drawn, its TOML text.
struct RunInput {
    seed: u64,
    varied: Vec<Num>,
    text: String,
}

fn bad(msg: impl Into<String>) -> anyhow::Error {
    BadScenario(msg.into()).into()
}

/// `path` lies inside `other` or the other way round.
fn related(a: &KeyPath, b: &KeyPath) -> bool {
    a.0.starts_with(&b.0) || b.0.starts_with(&a.0)
}

/// A rejected scenario of a `--vary` value as one message: each error about the varied key
/// says which value of which `--vary` it had; an error elsewhere is followed by a note.
/// `added`: the key was not in the file (the error cannot point at a line of it).
fn annotate(mut r: Rejected, spec: &VarySpec, value: Num, word: &str, added: bool) -> String {
    let what = format!("value {value} from `--vary {}`, {word}", spec.arg);
    let mut any = false;
    for d in r.diagnostics.iter_mut() {
        if related(&KeyPath::parse(&d.path), &spec.path) {
            any = true;
            d.detail = format!("{} ({what})", d.detail);
            if added {
                d.origin = format!("--vary {}", spec.arg);
                d.line_col = None;
                d.snippet = None;
            }
        }
    }
    let mut msg = r.message();
    if !any {
        msg += &format!("\nnote: with {what}");
    }
    msg
}

/// The unknown key deserialization reports in `text`, if any: (key, the keys expected there).
fn unknown_key(text: &str) -> Option<(String, Vec<String>)> {
    let e = serde_path_to_error::deserialize::<_, Scenario>(toml::Deserializer::new(text)).err()?;
    let m = e.inner().message().to_string();
    let rest = m.strip_prefix("unknown field ")?;
    let names: Vec<String> = rest.split('`').skip(1).step_by(2).map(str::to_string).collect();
    let (word, expected) = names.split_first()?;
    Some((word.clone(), expected.to_vec()))
}

impl Sweep {
    /// Loads the scenario `spec` as `skein run` does (warnings to stderr), checks every `--vary`
    /// key and the scenario at each distribution's representative values, and the jitter.
    /// Every problem is a [`BadScenario`] (exit status 2) naming the `--vary` argument and the
    /// key path; all are reported at once.
    pub fn plan(spec: &str, runs: u64, base_seed: u64, specs: Vec<VarySpec>, jitter_m: Option<f64>) -> Result<Sweep> {
        if runs == 0 || runs > MAX_RUNS {
            bail!(BadScenario(format!("--runs {runs}: expected 1 to {MAX_RUNS} runs")));
        }
        if let Some(r) = jitter_m {
            if !(r.is_finite() && r >= 0.0) {
                bail!(BadScenario(format!("--jitter {r}: expected a finite radius ≥ 0 (m)")));
            }
        }
        let overrides = Overrides { no_trajectory: true, ..Default::default() };
        // The base scenario, exactly as `skein run` loads it; a generated built-in has no text,
        // so its serialized form is the document.
        let (checked, origin, text) = if GENERATED.iter().any(|g| g.0 == spec) {
            let c = load::check_sized(spec, None, overrides).map_err(BadScenario::from)?;
            let text = toml::to_string(&c.scenario).context("cannot write the built-in scenario as TOML")?;
            let origin = c.origin.clone();
            (c, origin, text)
        } else {
            let (origin, text) = load::read_source(spec).map_err(BadScenario::from)?;
            let c = load::check_source(&origin, &text, overrides).map_err(BadScenario::from)?;
            (c, origin, text)
        };
        load::print_warnings(&checked.warnings);
        let sc = &checked.scenario;
        let base: DocumentMut =
            text.parse().map_err(|e| bad(format!("{origin}: cannot edit the scenario's TOML document: {e}")))?;

        let mut problems: Vec<String> = Vec::new();
        for (k, s) in specs.iter().enumerate() {
            if specs[..k].iter().any(|o| o.path == s.path) {
                problems.push(format!("--vary {}: {} is varied twice", s.arg, s.key));
                continue;
            }
            if s.path == KeyPath::parse("simulation.seed") {
                problems.push(format!(
                    "--vary {}: simulation.seed is run i's seed, set from --seed by the seed rule; vary --seed instead",
                    s.arg
                ));
                continue;
            }
            if jitter_m.is_some()
                && matches!(s.path.segments().first(), Some(PathSeg::Key(k)) if k == "agents")
                && s.path.segments().get(2) == Some(&PathSeg::Key("p".into()))
            {
                problems.push(format!("--vary {}: {} is moved by --jitter too; use one or the other", s.arg, s.key));
                continue;
            }
            for (value, word) in s.dist.representatives() {
                let mut doc = base.clone();
                let added = match vary::set(&mut doc, &s.path, value) {
                    Ok(set) => set == Set::Added,
                    Err(e) => {
                        problems.push(format!("--vary {}: {origin}: {}: {e}", s.arg, s.key));
                        break;
                    }
                };
                let text = doc.to_string();
                if added {
                    if let Some((word, expected)) = unknown_key(&text) {
                        if s.path.segments().contains(&PathSeg::Key(word.clone())) {
                            let hint = skein::scenario::did_you_mean(&word, expected.iter().map(String::as_str))
                                .map_or(String::new(), |m| format!(" (did you mean `{m}`?)"));
                            problems.push(format!(
                                "--vary {}: {origin}: {}: no such key `{word}` in the scenario format{hint}; keys there: {}",
                                s.arg,
                                s.key,
                                expected.join(", ")
                            ));
                            break;
                        }
                    }
                }
                if let Err(r) = load::check_source(&origin, &text, overrides) {
                    problems.push(annotate(r, s, value, &word, added));
                    break;
                }
            }
        }
        if !problems.is_empty() {
            let n = problems.len();
            let mut msg = problems.join("\nerror: ");
            if n > 1 {
                msg += &format!("\n{n} problems with --vary; no run was started");
            }
            bail!(BadScenario(msg));
        }
        let agents = sc.agents.len();
        if jitter_m.is_some() {
            for a in 0..agents {
                for axis in 0..3 {
                    let p = KeyPath::parse(&format!("agents[{a}].p[{axis}]"));
                    if vary::get(&base, &p).is_none() {
                        bail!(BadScenario(format!("--jitter: {origin}: {p}: not a number in the scenario's text")));
                    }
                }
            }
        }
        let windows = sc.simulation.windows.clone();
        let vary_keys: Vec<String> = specs.iter().map(|s| s.key.clone()).collect();
        let params = Params {
            skein_version: env!("CARGO_PKG_VERSION").to_string(),
            scenario: sc.name.clone(),
            scenario_fnv1a64: fnv1a64(text.as_bytes()),
            base_seed,
            runs,
            seed_rule: SEED_RULE.into(),
            vary: specs.iter().map(|s| s.arg.clone()).collect(),
            jitter_m,
            safety_distance_m: sc.safety.safety_distance_m,
            violation_tolerance_m: VIOLATION_TOLERANCE_M,
            percentiles: PERCENTILE_RULE.into(),
            columns: table::header(&vary_keys, &table::figure_columns(&windows)),
        };
        Ok(Sweep { origin, base, specs, agents, params })
    }

    /// Run i's seed, values and scenario text.
    fn input(&self, i: u64) -> RunInput {
        let seed = run_seed(self.params.base_seed, i);
        let mut doc = self.base.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(STREAM_VARY);
        let varied: Vec<Num> = self.specs.iter().map(|s| s.dist.draw(&mut rng)).collect();
        for (s, v) in self.specs.iter().zip(&varied) {
            // The path was checked by `plan`.
            let _ = vary::set(&mut doc, &s.path, *v);
        }
        if let Some(r) = self.params.jitter_m {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(STREAM_JITTER);
            for a in 0..self.agents {
                let d = ball_point(&mut rng, r);
                for (axis, dx) in d.iter().enumerate() {
                    let p = KeyPath::parse(&format!("agents[{a}].p[{axis}]"));
                    let x = vary::get(&doc, &p).unwrap_or(0.0);
                    let _ = vary::set(&mut doc, &p, Num::Float(x + dx));
                }
            }
        }
        let _ = vary::set(&mut doc, &KeyPath::parse("simulation.seed"), Num::Int(seed as i64));
        RunInput { seed, varied, text: doc.to_string() }
    }

    /// Validates run i's scenario and assembles its system.
    fn check_run(&self, i: u64, input: &RunInput) -> std::result::Result<System, String> {
        let overrides = Overrides { no_trajectory: true, ..Default::default() };
        load::check_source_system(&self.origin, &input.text, overrides).map(|(_, sys)| sys).map_err(|r| {
            let mut what = format!("run {i} (seed {})", input.seed);
            for (s, v) in self.specs.iter().zip(&input.varied) {
                what += &format!(", {} = {v}", s.key);
            }
            if let Some(r) = self.params.jitter_m {
                what += &format!(", initial positions jittered within {r} m");
            }
            format!("{what}: {}", r.message())
        })
    }

    /// Runs run i: its row and its wall time.
    fn run_one(&self, i: u64) -> std::result::Result<(Row, Timing), String> {
        let input = self.input(i);
        let system = self.check_run(i, &input)?;
        let s = system.run(&mut NoObserver);
        let row = Row {
            run: i,
            seed: input.seed,
            varied: input
                .varied
                .iter()
                .map(|v| match v {
                    Num::Int(i) => Cell::Int(*i),
                    Num::Float(x) => Cell::Float(*x),
                })
                .collect(),
            status: table::status_word(s.status).to_string(),
            figures: table::figure_cells(&s),
        };
        Ok((row, Timing { run: i, seed: input.seed, wall_s: s.timing.wall_time_s }))
    }

    /// Validates every run of `indices` (in parallel), then runs them, each with
    /// [`NoObserver`]; rows in the order of `indices`. Call inside the thread pool the runs
    /// should use. A run whose scenario is invalid (a combination of values, or a jitter, that
    /// validation rejects) stops the sweep before any run starts.
    pub fn execute(&self, indices: &[u64], bar: Option<&indicatif::ProgressBar>) -> Result<(Vec<Row>, Vec<Timing>)> {
        let mut bad_runs: Vec<(u64, String)> =
            indices.par_iter().filter_map(|&i| self.check_run(i, &self.input(i)).err().map(|e| (i, e))).collect();
        if !bad_runs.is_empty() {
            bad_runs.sort_by_key(|b| b.0);
            let n = bad_runs.len();
            let mut msg = bad_runs.iter().take(3).map(|b| b.1.clone()).collect::<Vec<_>>().join("\nerror: ");
            msg += &format!("\n{n} of {} runs have an invalid scenario; no run was started", indices.len());
            bail!(BadScenario(msg));
        }
        let done: Vec<std::result::Result<(Row, Timing), String>> = indices
            .par_iter()
            .map(|&i| {
                let r = self.run_one(i);
                if let Some(b) = bar {
                    b.inc(1);
                }
                r
            })
            .collect();
        let mut rows = Vec::with_capacity(done.len());
        let mut timing = Vec::with_capacity(done.len());
        for d in done {
            let (r, t) = d.map_err(|e| anyhow::anyhow!(e))?;
            rows.push(r);
            timing.push(t);
        }
        Ok((rows, timing))
    }
}

/// A point uniform in the ball of radius `r` (m), by rejection from the cube.
fn ball_point(rng: &mut ChaCha8Rng, r: f64) -> [f64; 3] {
    use rand::Rng;
    loop {
        let p: [f64; 3] = [0, 1, 2].map(|_| 2.0 * rng.random::<f64>() - 1.0);
        if p.iter().map(|x| x * x).sum::<f64>() <= 1.0 {
            return p.map(|x| x * r);
        }
    }
}

/// Which shard a sweep runs: runs i with i ≡ `k` (mod `n`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shard {
    /// K, 0 ≤ K < N.
    pub k: u64,
    /// N ≥ 1.
    pub n: u64,
    /// Where it came from, for messages (`--shard`, or the environment variables).
    pub from: String,
}

impl Shard {
    /// The shard's folder under the sweep's output folder.
    pub fn dir_name(&self) -> String {
        format!("shard-{}-of-{}", self.k, self.n)
    }
    /// Its run indices among `runs`.
    pub fn indices(&self, runs: u64) -> Vec<u64> {
        (self.k..runs).step_by(self.n as usize).collect()
    }
}

/// Parses `K/N` (`--shard`; clap's value parser).
pub fn parse_shard(s: &str) -> std::result::Result<(u64, u64), String> {
    let Some((k, n)) = s.split_once('/') else {
        return Err(format!("expected K/N (e.g. 0/4: shard K of N, 0 ≤ K < N), found `{s}`"));
    };
    let k: u64 = k.trim().parse().map_err(|_| format!("K `{k}` is not a non-negative integer (expected K/N)"))?;
    let n: u64 = n.trim().parse().map_err(|_| format!("N `{n}` is not a positive integer (expected K/N)"))?;
    if n == 0 || k >= n {
        return Err(format!("expected 0 ≤ K < N, found K = {k}, N = {n}"));
    }
    Ok((k, n))
}

/// The shard the environment asks for, when `--shard` is not given:
///
/// - a Slurm array job: `SLURM_ARRAY_TASK_ID` − `SLURM_ARRAY_TASK_MIN` (0 when unset) of
///   `SLURM_ARRAY_TASK_COUNT`; the array must be contiguous (`--array=A-B`, step 1);
/// - a Kubernetes Indexed Job: `JOB_COMPLETION_INDEX` of `SKEIN_SHARD_COUNT` (Kubernetes sets
///   the index only; set the count to the Job's `completions`).
///
/// `None` when neither is set. A bad value is an error naming the variable, and so are both
/// kinds at once (which would be a guess): `SLURM_ARRAY_TASK_ID` with `JOB_COMPLETION_INDEX`
/// or `SKEIN_SHARD_COUNT`.
pub fn shard_from_env(get: impl Fn(&str) -> Option<String>) -> std::result::Result<Option<Shard>, String> {
    let slurm = get("SLURM_ARRAY_TASK_ID");
    let k8s = ["JOB_COMPLETION_INDEX", "SKEIN_SHARD_COUNT"].into_iter().find_map(|v| get(v).map(|x| (v, x)));
    if let (Some(id), Some((var, value))) = (&slurm, &k8s) {
        return Err(format!(
            "both a Slurm array task (SLURM_ARRAY_TASK_ID={id:?}) and a Kubernetes Indexed Job ({var}={value:?}) \
             are in the environment: which shard to run would be a guess; unset the variables of the one this \
             is not, or pass --shard K/N"
        ));
    }
    let int = |name: &str| -> std::result::Result<Option<u64>, String> {
        match get(name) {
            None => Ok(None),
            Some(v) => {
                v.trim().parse::<u64>().map(Some).map_err(|_| format!("{name}={v:?}: expected a non-negative integer"))
            }
        }
    };
    if let Some(id) = int("SLURM_ARRAY_TASK_ID")? {
        let Some(count) = int("SLURM_ARRAY_TASK_COUNT")? else {
            return Err("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: expected both from a Slurm \
                        array job (or pass --shard K/N)"
                .into());
        };
        if count == 0 {
            return Err("SLURM_ARRAY_TASK_COUNT=0: expected at least 1".into());
        }
        let min = int("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        if let Some(step) = int("SLURM_ARRAY_TASK_STEP")? {
            if step != 1 {
                return Err(format!(
                    "SLURM_ARRAY_TASK_STEP={step}: the array must be contiguous (--array=0-{}), or pass --shard K/N",
                    count - 1
                ));
            }
        }
        if id < min || id - min >= count {
            return Err(format!(
                "SLURM_ARRAY_TASK_ID={id} with SLURM_ARRAY_TASK_MIN={min} and SLURM_ARRAY_TASK_COUNT={count}: \
                 expected an id in {min}..={}; the array must be contiguous (--array={min}-{}), or pass --shard K/N",
                min + count - 1,
                min + count - 1
            ));
        }
        let from = format!("SLURM_ARRAY_TASK_ID={id} (min {min}, count {count})");
        return Ok(Some(Shard { k: id - min, n: count, from }));
    }
    match (int("JOB_COMPLETION_INDEX")?, int("SKEIN_SHARD_COUNT")?) {
        (None, None) => Ok(None),
        (Some(_), None) => Err("JOB_COMPLETION_INDEX is set but SKEIN_SHARD_COUNT is not: set SKEIN_SHARD_COUNT to \
                                the Indexed Job's completions (or pass --shard K/N)"
            .into()),
        (None, Some(_)) => Err("SKEIN_SHARD_COUNT is set but JOB_COMPLETION_INDEX is not: expected both (a \
                                Kubernetes Indexed Job), or pass --shard K/N"
            .into()),
        (Some(_), Some(0)) => Err("SKEIN_SHARD_COUNT=0: expected at least 1".into()),
        (Some(k), Some(n)) if k >= n => {
            Err(format!("JOB_COMPLETION_INDEX={k} with SKEIN_SHARD_COUNT={n}: expected an index below the count"))
        }
        (Some(k), Some(n)) => {
            Ok(Some(Shard { k, n, from: format!("JOB_COMPLETION_INDEX={k} of SKEIN_SHARD_COUNT={n}") }))
        }
    }
}

/// shard.json: which shard of which sweep a folder holds. Written last, after runs.csv and
/// timing.csv, so that a folder with a shard.json holds a finished shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// K.
    pub shard: u64,
    /// N.
    pub shards: u64,
    /// Runs in this shard.
    pub shard_runs: u64,
    /// FNV-1a 64 of the shard's runs.csv as written ([`skein_cli::digest`]): `sweep-merge`
    /// refuses a runs.csv changed since.
    pub runs_csv_fnv1a64: String,
    /// FNV-1a 64 of the shard's timing.csv as written.
    pub timing_csv_fnv1a64: String,
    /// The sweep.
    pub sweep: Params,
}

/// The unsharded outputs of a sweep: runs.csv, timing.csv, summary.json and the figures in
/// `dir`, each file whole or not at all. Returns the summary.
pub fn write_sweep(
    dir: &Path,
    params: &Params,
    rows: &[Row],
    timing: &[Timing],
    missing: Option<Missing>,
) -> Result<SweepSummary> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let summary = summarize(params, rows, missing);
    atomic::write(&dir.join("runs.csv"), table::runs_csv(&params.columns, rows))?;
    atomic::write(&dir.join("timing.csv"), table::timing_csv(timing))?;
    atomic::write(&dir.join("summary.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
    plots::draw_all(dir, params, rows)?;
    // The page holds nothing that depends on threads or shards (no wall time), so that it too
    // is the same however the sweep was run.
    let figures = plots::FILES.iter().map(|f| crate::html::read_figure(&dir.join(f))).collect::<Result<Vec<_>>>()?;
    // Its folder is the page's own: named relatively, so that it moves with the page.
    let text = summary_text(&summary, Path::new("."), None, 0.0);
    atomic::write(&dir.join("report.html"), crate::html::sweep::page(&summary, rows, &figures, &text))?;
    Ok(summary)
}

/// A shard's outputs in `dir/shard-K-of-N/`: runs.csv, timing.csv, then shard.json.
pub fn write_shard(dir: &Path, shard: &Shard, params: &Params, rows: &[Row], timing: &[Timing]) -> Result<PathBuf> {
    let d = dir.join(shard.dir_name());
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create output folder {}", d.display()))?;
    let (runs_csv, timing_csv) = (table::runs_csv(&params.columns, rows), table::timing_csv(timing));
    let m = Manifest {
        shard: shard.k,
        shards: shard.n,
        shard_runs: rows.len() as u64,
        runs_csv_fnv1a64: fnv1a64(runs_csv.as_bytes()),
        timing_csv_fnv1a64: fnv1a64(timing_csv.as_bytes()),
        sweep: params.clone(),
    };
    atomic::write(&d.join("runs.csv"), runs_csv)?;
    atomic::write(&d.join("timing.csv"), timing_csv)?;
    atomic::write(&d.join("shard.json"), serde_json::to_string_pretty(&m)? + "\n")?;
    Ok(d)
}

/// A shard found by [`merge`].
struct Found {
    dir: PathBuf,
    manifest: Manifest,
}

/// The shard folders under `dir`: `dir` itself when it holds shard.json, else its
/// subfolders that do, in name order.
fn shard_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.join("shard.json").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let entries = std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let mut out: Vec<PathBuf> =
        entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.join("shard.json").is_file()).collect();
    out.sort();
    Ok(out)
}

/// Compact text of a list of run indices.
fn list_runs(v: &[u64]) -> String {
    const SHOWN: usize = 12;
    let mut s = v.iter().take(SHOWN).map(u64::to_string).collect::<Vec<_>>().join(", ");
    if v.len() > SHOWN {
        s += &format!(", … ({} in all, the last {})", v.len(), v[v.len() - 1]);
    }
    s
}

/// What [`merge`] wrote.
pub struct Merged {
    /// The folder.
    pub dir: PathBuf,
    /// The summary written.
    pub summary: SweepSummary,
    /// Shards joined.
    pub shards: usize,
}

/// `skein sweep-merge`: joins the shards found in `inputs` (shard folders, or folders holding
/// `shard-K-of-N/` folders) into the files the unsharded sweep writes, in `out` (default: the
/// folder holding the shards). Refuses shards of different sweeps and duplicate shards
/// ([`BadScenario`], exit status 2); with shards missing it names them and their runs and
/// writes nothing (exit status 1), unless `allow_missing`: then the files hold the runs
/// present and summary.json says what is missing.
pub fn merge(inputs: &[PathBuf], out: Option<&Path>, allow_missing: bool) -> Result<Merged> {
    let mut found: Vec<Found> = Vec::new();
    for dir in inputs {
        let dirs = shard_dirs(dir)?;
        if dirs.is_empty() {
            bail!(BadScenario(format!(
                "{}: no shard here (no shard.json, and no folder with one such as shard-0-of-4/)",
                dir.display()
            )));
        }
        for d in dirs {
            let path = d.join("shard.json");
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            let manifest: Manifest = serde_json::from_str(&text)
                .map_err(|e| bad(format!("{}: not a shard manifest of this skein: {e}", path.display())))?;
            found.push(Found { dir: d, manifest });
        }
    }
    let first = &found[0];
    let params = first.manifest.sweep.clone();
    let n = first.manifest.shards;
    for f in &found[1..] {
        let (a, b) = (&first.manifest, &f.manifest);
        let mut diffs = Vec::new();
        if a.shards != b.shards {
            diffs.push(format!("shards: {} vs {}", a.shards, b.shards));
        }
        let (va, vb) = (serde_json::to_value(&a.sweep)?, serde_json::to_value(&b.sweep)?);
        if let (Some(ma), Some(mb)) = (va.as_object(), vb.as_object()) {
            for (k, x) in ma {
                if mb.get(k) != Some(x) {
                    diffs.push(format!("{k}: {x} vs {}", mb.get(k).unwrap_or(&serde_json::Value::Null)));
                }
            }
        }
        if !diffs.is_empty() {
            bail!(BadScenario(format!(
                "{} and {} are shards of different sweeps: {}",
                first.dir.display(),
                f.dir.display(),
                diffs.join("; ")
            )));
        }
    }
    let mut by_k: Vec<Option<&Found>> = vec![None; n as usize];
    for f in &found {
        let k = f.manifest.shard;
        if k >= n {
            bail!(BadScenario(format!("{}: shard {k} of {n} is out of range", f.dir.display())));
        }
        if let Some(other) = by_k[k as usize] {
            bail!(BadScenario(format!(
                "shard {k} of {n} is given twice: {} and {}",
                other.dir.display(),
                f.dir.display()
            )));
        }
        by_k[k as usize] = Some(f);
    }
    let missing_shards: Vec<u64> = (0..n).filter(|k| by_k[*k as usize].is_none()).collect();
    let missing_runs: Vec<u64> = (0..params.runs).filter(|i| missing_shards.contains(&(i % n))).collect();
    if !missing_shards.is_empty() && !allow_missing {
        let shards: Vec<String> = missing_shards.iter().map(|k| format!("{k}")).collect();
        bail!(
            "missing {} of {n} shards ({}): runs {} of {} are not there; nothing was written (rerun those shards \
             with --shard K/{n}, or merge what is there with --allow-missing)",
            missing_shards.len(),
            shards.join(", "),
            list_runs(&missing_runs),
            params.runs
        );
    }
    let out_dir = match out {
        Some(o) => o.to_path_buf(),
        None => {
            let parents: Vec<PathBuf> =
                found.iter().map(|f| f.dir.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf)).collect();
            if parents.iter().any(|p| *p != parents[0]) {
                bail!(BadScenario("the shards are in different folders: give --out DIR".into()));
            }
            parents[0].clone()
        }
    };
    let mut rows: Vec<Row> = Vec::new();
    let mut timing: Vec<Timing> = Vec::new();
    for f in by_k.iter().flatten() {
        let (k, d) = (f.manifest.shard, &f.dir);
        // Each table as the shard wrote it: its hash is the manifest's.
        let read = |name: &str, want: &str| -> Result<String> {
            let p = d.join(name);
            let text = std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
            let got = fnv1a64(text.as_bytes());
            if got != want {
                bail!(BadScenario(format!(
                    "{}: shard {k} of {n}'s {name} is not the one it wrote (its FNV-1a 64 is {got}, {} says {want}): \
                     it was changed after the shard ran; rerun the shard with --shard {k}/{n}",
                    p.display(),
                    d.join("shard.json").display()
                )));
            }
            Ok(text)
        };
        let m = &f.manifest;
        let r = table::parse_runs_csv(&read("runs.csv", &m.runs_csv_fnv1a64)?, &params.columns, params.vary.len())
            .map_err(|e| bad(format!("{}: {e}", d.join("runs.csv").display())))?;
        let t = table::parse_timing_csv(&read("timing.csv", &m.timing_csv_fnv1a64)?)
            .map_err(|e| bad(format!("{}: {e}", d.join("timing.csv").display())))?;
        let expected = Shard { k, n, from: String::new() }.indices(params.runs);
        let got: Vec<u64> = r.iter().map(|r| r.run).collect();
        if got != expected || t.iter().map(|t| t.run).collect::<Vec<_>>() != expected {
            bail!(BadScenario(format!(
                "{}: shard {k} of {n} should hold runs {} but its files hold {}",
                d.display(),
                list_runs(&expected),
                list_runs(&got)
            )));
        }
        if let Some(row) = r.iter().find(|row| row.seed != run_seed(params.base_seed, row.run)) {
            bail!(BadScenario(format!(
                "{}: run {} has seed {}, but the seed rule gives {}",
                d.display(),
                row.run,
                row.seed,
                run_seed(params.base_seed, row.run)
            )));
        }
        rows.extend(r);
        timing.extend(t);
    }
    rows.sort_by_key(|r| r.run);
    timing.sort_by_key(|t| t.run);
    let missing = (!missing_shards.is_empty())
        .then(|| Missing { runs: missing_runs.len() as u64, shards: missing_shards.clone() });
    let summary = write_sweep(&out_dir, &params, &rows, &timing, missing)?;
    if !missing_shards.is_empty() {
        errln!(
            "warning: partial merge: {} of {} runs are missing (shards {}); summary.json says so under `missing`",
            missing_runs.len(),
            params.runs,
            missing_shards.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(Merged { dir: out_dir, summary, shards: found.len() })
}

/// A few lines for the terminal: counts and the headline figures.
pub fn summary_text(s: &SweepSummary, dir: &Path, threads: Option<usize>, wall_s: f64) -> String {
    let p = &s.params;
    let c = &s.counts;
    let mut out = format!("skein sweep {} — {} runs, base seed {}", p.scenario, c.runs, p.base_seed);
    if let Some(t) = threads {
        out += &format!(", {t} threads");
    }
    if wall_s > 0.0 {
        out += &format!(", {:.1} s ({:.1} runs/s)", wall_s, c.runs as f64 / wall_s);
    }
    out += "\n";
    out += &format!(
        "  runs            {} completed, {} diverged; {} with violations, {} with infeasible steps, {} with failed steps\n",
        c.completed, c.diverged, c.with_violation, c.with_infeasible_steps, c.with_failed_steps
    );
    for f in &s.figures {
        let headline =
            f.name.starts_with("min_distance") || f.name.starts_with("tracking_max") || f.name.starts_with("final_");
        if headline && f.count == 0 {
            out += &format!("  {:<30} no run has a value\n", f.name);
        } else if headline {
            out += &format!(
                "  {:<30} min {}  p50 {}  p99 {}  max {}\n",
                f.name,
                fmt_cell(f.min),
                fmt_cell(f.p50),
                fmt_cell(f.p99),
                fmt_cell(f.max)
            );
        }
    }
    out += &format!("  outputs in {}/: runs.csv, summary.json, timing.csv, figures, report.html\n", dir.display());
    out
}

fn fmt_cell(c: Cell) -> String {
    match c {
        Cell::Float(x) => format!("{x:.4}"),
        other => other.text(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_seeds_fit_toml_and_depend_on_base_and_index() {
        let mut seen = std::collections::HashSet::new();
        for base in [0u64, 1, 7, u64::MAX] {
            for i in 0..1000 {
                let s = run_seed(base, i);
                assert!(s < 1 << 63);
                assert!(seen.insert(s), "collision at {base}, {i}");
            }
        }
        // SplitMix64's reference outputs from seed 0 (first output 0xe220a8397b1dcdaf).
        assert_eq!(run_seed(0, 0), 0xe220_a839_7b1d_cdaf >> 1);
        assert_eq!(run_seed(0, 1), 0x6e78_9e6a_a1b9_65f4 >> 1);
    }

    #[test]
    fn shards_from_slurm_and_kubernetes() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| pairs.iter().find(|p| p.0 == k).map(|p| p.1.to_string())
        };
        assert_eq!(shard_from_env(env(&[])), Ok(None));
        let s = shard_from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_MIN", "3"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!((s.k, s.n), (2, 4));
        let s = shard_from_env(env(&[("JOB_COMPLETION_INDEX", "1"), ("SKEIN_SHARD_COUNT", "4")])).unwrap().unwrap();
        assert_eq!((s.k, s.n), (1, 4));
        let e = |pairs| shard_from_env(env(pairs)).unwrap_err();
        assert!(e(&[("SLURM_ARRAY_TASK_ID", "x"), ("SLURM_ARRAY_TASK_COUNT", "4")])
            .starts_with("SLURM_ARRAY_TASK_ID=\"x\""));
        assert!(e(&[("SLURM_ARRAY_TASK_ID", "1")]).contains("SLURM_ARRAY_TASK_COUNT is not"));
        assert!(e(&[("SLURM_ARRAY_TASK_ID", "9"), ("SLURM_ARRAY_TASK_COUNT", "4")]).contains("contiguous"));
        assert!(e(&[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_STEP", "2")])
            .starts_with("SLURM_ARRAY_TASK_STEP=2"));
        assert!(e(&[("JOB_COMPLETION_INDEX", "1")]).contains("SKEIN_SHARD_COUNT is not"));
        assert!(e(&[("JOB_COMPLETION_INDEX", "4"), ("SKEIN_SHARD_COUNT", "4")]).contains("below the count"));
        assert!(
            e(&[("JOB_COMPLETION_INDEX", "0"), ("SKEIN_SHARD_COUNT", "-1")]).starts_with("SKEIN_SHARD_COUNT=\"-1\"")
        );
        // Both kinds at once: refused, naming both variables.
        for k8s in ["JOB_COMPLETION_INDEX", "SKEIN_SHARD_COUNT"] {
            let pairs: &'static [(&'static str, &'static str)] = match k8s {
                "JOB_COMPLETION_INDEX" => {
                    &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("JOB_COMPLETION_INDEX", "2")]
                }
                _ => &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SKEIN_SHARD_COUNT", "4")],
            };
            let msg = e(pairs);
            assert!(msg.contains("SLURM_ARRAY_TASK_ID=\"1\"") && msg.contains(&format!("{k8s}=")), "{msg}");
        }
        assert_eq!(parse_shard("1/4"), Ok((1, 4)));
        assert!(parse_shard("4/4").is_err() && parse_shard("1").is_err() && parse_shard("a/2").is_err());
        assert_eq!(Shard { k: 1, n: 4, from: String::new() }.indices(10), vec![1, 5, 9]);
    }
}
