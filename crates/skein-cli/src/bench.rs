//! `skein bench`: the speed of the safety filter and of whole runs, measured in one process
//! (issue 5). Every case reports its median time in seconds and a few case-specific fields.
//!
//! Cases (select with `--cases NAME-OR-PREFIX,…`; all but the `peer/` ones run by default):
//! - `qp/paper/<solver>`: one filter QP of the paper's run, per solver. The instances are the
//!   QPs the paper scenario actually hands its solver (recorded with
//!   [`FilterState::set_capture`]); each solver replays them in run order (so warm starts see
//!   what they would in a run), every solve timed. The dedicated solver's answers are compared
//!   with Clarabel's (largest difference, largest KKT residual).
//! - `filter-step/<N>`: one step of the decentralized filter (the sphere-swap settings) for N
//!   agents of a jittered lattice at 3 m spacing ([`jittered_swarm`]) — fixed density, so the
//!   cost per agent should not grow with N.
//! - `sphere-swap/<N>`: the whole built-in scenario at dt = 0.01 s (every step timed), with its
//!   real-time factor, cost per agent-step and safety outcome, from the median wall time of its
//!   runs (three for N = 1000, whose few seconds the machine's load swings most; one for
//!   10000); `sphere-swap/10000` also reports its cost per agent-step relative to
//!   `sphere-swap/1000` when both ran.
//! - `run/paper…`: `skein run paper` as a separate process (this very binary), all outputs
//!   written; variants without trajectory.csv, with summary.json alone (`--no-trajectory
//!   --no-figures`: like the Python peer, numbers only) and with Clarabel instead of the
//!   default solver.
//! - `sweep/paper-robust`: a Monte Carlo sweep of the built-in `paper-robust` (64 runs of 50 s:
//!   noise, gusts and bursty loss drawn from each run's seed) on every core, in process: runs
//!   per second and the time 1000 runs would take.
//! - `peer/python-paper` (with `--peers`): the Python reference of bench/peers/ (numpy + a
//!   cvxopt QP each step), as a process, with its ratio to `skein run paper`. Skipped, with a
//!   note, when python3 cannot import numpy and cvxopt.
//! - `peer/python-filter` (with `--peers`): bench/python_filter.py — one call of the `skein`
//!   Python module's `SafetyFilter.filter` on the paper's states where the filter acts,
//!   including the Python call overhead, against the numpy + cvxopt peer's QP on the same states
//!   (rows built and solved), with the ratio and the largest difference of the answers. The
//!   interpreter is `$SKEIN_PYTHON`, else python3; skipped, with a note, when it cannot import
//!   skein, numpy and cvxopt — an error instead when `SKEIN_REQUIRE_PYTHON_FILTER=1`.
//!
//! `--quick` cuts repetitions and runs only the first 5 s of sphere-swap (for smoke tests).

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::{json, Map, Value};
use skein::builtin::{jittered_swarm, SphereSwap};
use skein::qp::{FilterQp, QpSolution, QpStatus};
use skein::safety::{FilterState, SafetyFilter, SolverChoice};
use skein::sim::{Frame, NoObserver, Observer};
use skein::Vec3;
use skein_cli::{atomic, errln, load, out, outln};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The Python reference, embedded so `skein bench --peers` works from any folder.
const PYTHON_PEER: &str = include_str!("../../../bench/peers/paper_robotarium.py");
/// The Python-module filter against its numpy + cvxopt peer, embedded likewise.
const PYTHON_FILTER: &str = include_str!("../../../bench/python_filter.py");
/// The rows both peers build (docs/model.md §7.1 in numpy), written beside them.
const CBF_ROWS: &str = include_str!("../../skein-py/tests/cbf_rows.py");

/// One measured case.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    /// Case name, e.g. `filter-step/1000`.
    pub name: String,
    /// Median time of the unit the case measures (s).
    pub median_s: f64,
    /// Case-specific fields.
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// Command-line options of `skein bench`.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Print the cases as a JSON list instead of a table.
    pub json: bool,
    /// Also run the Python peers (`peer/…` cases).
    pub peers: bool,
    /// Fewer repetitions and short sphere-swap runs.
    pub quick: bool,
    /// Name prefixes of the cases to run (all when empty).
    pub cases: Vec<String>,
}

/// Every case name, in run order.
pub fn case_names() -> Vec<String> {
    let mut v = vec!["qp/paper/clarabel".to_string(), "qp/paper/dual-active-set".to_string()];
    v.extend([10, 100, 1000, 10000].iter().map(|n| format!("filter-step/{n}")));
    v.extend(["sphere-swap/1000".to_string(), "sphere-swap/10000".to_string()]);
    v.extend(
        [
            "run/paper",
            "run/paper/no-trajectory",
            "run/paper/summary-only",
            "run/paper/clarabel",
            "run/paper/clarabel/no-trajectory",
        ]
        .map(String::from),
    );
    v.push("sweep/paper-robust".into());
    v.push("peer/python-paper".into());
    v.push("peer/python-filter".into());
    v
}

/// Checks one `--cases` entry (clap's value parser, so that a wrong one is a command-line
/// error, exit status 2): a case name or a prefix of one. The message lists what is valid.
pub fn parse_case(s: &str) -> std::result::Result<String, String> {
    let all = case_names();
    if !s.is_empty() && all.iter().any(|n| n.starts_with(s)) {
        return Ok(s.to_string());
    }
    // The first segments (`qp`, `filter-step`, …) select whole groups.
    let mut groups: Vec<String> = Vec::new();
    for n in &all {
        let g = n.split('/').next().unwrap_or(n).to_string();
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    let what =
        if s.is_empty() { "an empty case name selects nothing".to_string() } else { format!("`{s}` matches no case") };
    let hint = skein::scenario::did_you_mean(s, all.iter().chain(&groups).map(String::as_str))
        .map_or(String::new(), |m| format!(" (did you mean `{m}`?)"));
    Err(format!(
        "{what}{hint}; give case names or prefixes of them, comma-separated — prefixes: {}; cases: {}",
        groups.join(", "),
        all.join(", ")
    ))
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn note(opts: &Options, msg: &str) -> Result<()> {
    if opts.json {
        errln!("{msg}");
        Ok(())
    } else {
        outln!("{msg}")
    }
}

/// Runs the selected cases and prints them. `opts.cases` have passed [`parse_case`].
pub fn run(opts: &Options) -> Result<()> {
    let all = case_names();
    // A pattern that names a case exactly selects that case only; otherwise it is a prefix.
    let matches = |c: &str, name: &str| if all.iter().any(|n| n == c) { name == c } else { name.starts_with(c) };
    let wanted = |name: &str| {
        let peer_ok = !name.starts_with("peer/") || opts.peers;
        peer_ok && (opts.cases.is_empty() || opts.cases.iter().any(|c| matches(c, name)))
    };
    let tmp = std::env::temp_dir().join(format!("skein-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let result = run_cases(opts, &wanted, &tmp);
    let _ = std::fs::remove_dir_all(&tmp);
    let cases = result?;
    if opts.json {
        outln!("{}", serde_json::to_string_pretty(&cases)?)
    } else {
        out!("{}", table(&cases))
    }
}

fn run_cases(opts: &Options, wanted: &dyn Fn(&str) -> bool, tmp: &Path) -> Result<Vec<Case>> {
    let mut cases = Vec::new();
    // A bar over the cases on a terminal; otherwise a line per part (none with --json).
    let total = case_names().iter().filter(|n| wanted(n)).count() as u64;
    let bar = skein_cli::progress::wanted(opts.json).then(|| skein_cli::progress::bar(total, "cases"));
    let progress = |name: &str| match &bar {
        Some(b) => b.set_message(name.to_string()),
        None if !opts.json => errln!("bench: {name} …"),
        None => {}
    };
    let say = |c: Case, cases: &mut Vec<Case>| {
        if let Some(b) = &bar {
            b.inc(1);
        }
        cases.push(c)
    };

    // Per-QP time on the paper's recorded instances.
    if wanted("qp/paper/clarabel") || wanted("qp/paper/dual-active-set") {
        progress("recording the paper's QPs");
        let instances = paper_instances()?;
        let rounds_clarabel = if opts.quick { 1 } else { 3 };
        let rounds_dedicated = if opts.quick { 3 } else { 30 };
        progress("qp/paper/clarabel");
        let (clarabel_times, reference) = replay(&instances, SolverChoice::Clarabel, rounds_clarabel)?;
        let clarabel_median = {
            let mut t = clarabel_times.clone();
            median(&mut t)
        };
        if wanted("qp/paper/clarabel") {
            say(qp_case("qp/paper/clarabel", clarabel_times, instances.len(), None), &mut cases);
        }
        if wanted("qp/paper/dual-active-set") {
            progress("qp/paper/dual-active-set");
            let (times, sols) = replay(&instances, SolverChoice::DualActiveSet, rounds_dedicated)?;
            let mut c = qp_case("qp/paper/dual-active-set", times, instances.len(), Some(clarabel_median));
            let (dx, kkt) = agreement(&instances, &sols, &reference);
            c.extra.insert("max_abs_diff_vs_clarabel".into(), json!(dx));
            c.extra.insert("max_kkt_residual".into(), json!(kkt));
            say(c, &mut cases);
        }
    }

    // Per-step time of the decentralized filter.
    for n in [10usize, 100, 1000, 10000] {
        let name = format!("filter-step/{n}");
        if wanted(&name) {
            progress(&name);
            say(filter_step_case(&name, n, opts.quick)?, &mut cases);
        }
    }

    // Whole sphere-swap runs.
    let mut per_agent_step_1000 = None;
    for n in [1000usize, 10000] {
        let name = format!("sphere-swap/{n}");
        if wanted(&name) {
            progress(&name);
            let mut c = sphere_swap_case(&name, n, opts.quick)?;
            let cost = c.extra["per_agent_step_s"].as_f64().unwrap_or(f64::NAN);
            if n == 1000 {
                per_agent_step_1000 = Some(cost);
            } else if let Some(base) = per_agent_step_1000 {
                c.extra.insert("per_agent_step_ratio_vs_1000".into(), json!(cost / base));
            }
            say(c, &mut cases);
        }
    }

    // `skein run paper` as a process.
    let exe = std::env::current_exe().context("cannot find the skein binary")?;
    let reps = if opts.quick { 2 } else { 7 };
    let mut clarabel_file = None;
    for (name, oracle, trajectory, figures) in [
        ("run/paper", false, true, true),
        ("run/paper/no-trajectory", false, false, true),
        ("run/paper/summary-only", false, false, false),
        ("run/paper/clarabel", true, true, true),
        ("run/paper/clarabel/no-trajectory", true, false, true),
    ] {
        if !wanted(name) {
            continue;
        }
        progress(name);
        let spec = if oracle {
            if clarabel_file.is_none() {
                clarabel_file = Some(write_paper_with_clarabel(tmp)?);
            }
            clarabel_file.as_ref().expect("written").display().to_string()
        } else {
            "paper".to_string()
        };
        let out_dir = tmp.join(name.replace('/', "_"));
        let mut args = vec!["run".to_string(), spec, "--quiet".into(), "--out".into()];
        args.push(out_dir.display().to_string());
        if !trajectory {
            args.push("--no-trajectory".into());
        }
        if !figures {
            args.push("--no-figures".into());
        }
        let mut times = Vec::new();
        for _ in 0..reps {
            times.push(time_process(Command::new(&exe).args(&args))?);
        }
        let med = median(&mut times);
        let mut extra = Map::new();
        extra.insert("command".into(), json!(format!("skein {}", args.join(" "))));
        extra.insert("repetitions".into(), json!(reps));
        extra.insert("min_s".into(), json!(times[0]));
        let read_json = |name: &str| -> Option<Value> {
            serde_json::from_str(&std::fs::read_to_string(out_dir.join(name)).ok()?).ok()
        };
        // The run loop's own time (timing.json: the simulation, and the CSV it streams).
        if let Some(v) = read_json("timing.json") {
            extra.insert("simulation_s".into(), v["wall_time_s"].clone());
        }
        if let Some(v) = read_json("summary.json") {
            extra.insert("qp_solver".into(), v["qp"]["solver"].clone());
            extra.insert("violations".into(), v["violations"].clone());
        }
        say(Case { name: name.into(), median_s: med, extra }, &mut cases);
    }

    // A Monte Carlo sweep of the paper on every core.
    if wanted("sweep/paper-robust") {
        progress("sweep/paper-robust");
        say(sweep_case(opts.quick)?, &mut cases);
    }

    // The Python peer.
    if wanted("peer/python-paper") {
        match python_can_import("python3", &["numpy", "cvxopt"]) {
            Err(why) => note(opts, &format!("peer/python-paper skipped: {why}"))?,
            Ok(()) => {
                progress("peer/python-paper (tens of seconds)");
                let script = tmp.join("paper_robotarium.py");
                atomic::write(&script, PYTHON_PEER)?;
                atomic::write(&tmp.join("cbf_rows.py"), CBF_ROWS)?;
                let t0 = Instant::now();
                let out = Command::new("python3").arg(&script).output().context("cannot run python3")?;
                let wall = t0.elapsed().as_secs_f64();
                if !out.status.success() {
                    bail!("the Python peer failed: {}", String::from_utf8_lossy(&out.stderr));
                }
                let mut extra = Map::new();
                if let Ok(Value::Object(m)) = serde_json::from_slice::<Value>(&out.stdout) {
                    extra.insert("peer".into(), Value::Object(m));
                }
                // The simulation loops alone: the peer's own timer against skein's summary.
                let peer_loop = extra.get("peer").and_then(|p| p["wall_time_s"].as_f64());
                for (key, base) in [
                    ("simulation_ratio_vs_run_paper", "run/paper"),
                    ("simulation_ratio_vs_run_paper_clarabel", "run/paper/clarabel"),
                ] {
                    let sim = cases.iter().find(|c| c.name == base).and_then(|c| c.extra.get("simulation_s"));
                    if let (Some(p), Some(s)) = (peer_loop, sim.and_then(Value::as_f64)) {
                        extra.insert(key.into(), json!(p / s));
                    }
                }
                for (key, base) in [
                    ("ratio_vs_run_paper", "run/paper"),
                    ("ratio_vs_run_paper_no_trajectory", "run/paper/no-trajectory"),
                    ("ratio_vs_run_paper_summary_only", "run/paper/summary-only"),
                    ("ratio_vs_run_paper_clarabel", "run/paper/clarabel"),
                    ("ratio_vs_run_paper_clarabel_no_trajectory", "run/paper/clarabel/no-trajectory"),
                ] {
                    if let Some(b) = cases.iter().find(|c| c.name == base) {
                        extra.insert(key.into(), json!(wall / b.median_s));
                    }
                }
                say(Case { name: "peer/python-paper".into(), median_s: wall, extra }, &mut cases);
            }
        }
    }

    // The Python module's filter, per call, against the numpy + cvxopt peer.
    if wanted("peer/python-filter") {
        let python = std::env::var("SKEIN_PYTHON").ok().filter(|s| !s.is_empty()).unwrap_or_else(|| "python3".into());
        let found = python_can_import(&python, &["skein", "numpy", "cvxopt"])
            .map_err(|why| format!("{why}; set SKEIN_PYTHON to an interpreter with skein, numpy and cvxopt"));
        match found {
            Err(why) if std::env::var("SKEIN_REQUIRE_PYTHON_FILTER").is_ok_and(|v| v == "1") => {
                bail!("peer/python-filter: {why} (SKEIN_REQUIRE_PYTHON_FILTER=1 requires this case)")
            }
            Err(why) => note(opts, &format!("peer/python-filter skipped: {why}"))?,
            Ok(()) => {
                progress("peer/python-filter");
                say(python_filter_case(&python, tmp, opts.quick)?, &mut cases);
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(cases)
}

/// The QPs the paper's run hands its solver (centralized, as configured), in run order.
fn paper_instances() -> Result<Vec<FilterQp>> {
    let (_, sc) = load::load("paper")?;
    let sys = sc.build().map_err(|e| anyhow::anyhow!("paper: {e}"))?;
    let mut st = sys.initial_state();
    st.set_capture(true);
    sys.run_from(&mut st, &mut NoObserver);
    let qps = st.take_captured();
    if qps.is_empty() {
        bail!("the paper's run solved no QP");
    }
    Ok(qps)
}

/// Solves every instance in order `rounds` times with a fresh solver of `choice`; returns every
/// solve time and the last round's solutions.
fn replay(qps: &[FilterQp], choice: SolverChoice, rounds: usize) -> Result<(Vec<f64>, Vec<QpSolution>)> {
    let mut solver = choice.general();
    let mut sols = vec![QpSolution::default(); qps.len()];
    // One untimed round: first-touch allocations and caches.
    for (qp, sol) in qps.iter().zip(&mut sols) {
        solver.solve(qp, sol);
    }
    let mut times = Vec::with_capacity(rounds * qps.len());
    for _ in 0..rounds {
        for (k, (qp, sol)) in qps.iter().zip(&mut sols).enumerate() {
            let t0 = Instant::now();
            let status = solver.solve(qp, sol);
            times.push(t0.elapsed().as_secs_f64());
            if status != QpStatus::Solved {
                bail!("{}: paper QP {k} ended {status:?}", solver.name());
            }
        }
    }
    Ok((times, sols))
}

fn qp_case(name: &str, mut times: Vec<f64>, instances: usize, clarabel_median: Option<f64>) -> Case {
    let solves = times.len();
    let mean = times.iter().sum::<f64>() / solves as f64;
    let med = median(&mut times);
    let mut extra = Map::new();
    extra.insert("instances".into(), json!(instances));
    extra.insert("solves".into(), json!(solves));
    extra.insert("mean_s".into(), json!(mean));
    extra.insert("p90_s".into(), json!(quantile(&times, 0.9)));
    if let Some(c) = clarabel_median {
        extra.insert("speedup_vs_clarabel".into(), json!(c / med));
    }
    Case { name: name.into(), median_s: med, extra }
}

/// Largest |x − x_clarabel|∞ and largest KKT residual of `sols` over the instances.
fn agreement(qps: &[FilterQp], sols: &[QpSolution], reference: &[QpSolution]) -> (f64, f64) {
    let mut dx: f64 = 0.0;
    let mut kkt: f64 = 0.0;
    for ((qp, s), r) in qps.iter().zip(sols).zip(reference) {
        for (a, b) in s.x.iter().zip(&r.x) {
            dx = dx.max((a - b).abs());
        }
        let n = qp.vars();
        let pad = |v: &[f64]| if v.len() == n { v.to_vec() } else { vec![0.0; n] };
        let res = qp.kkt_residuals(&s.x, &s.row_mult, &pad(&s.lower_mult), &pad(&s.upper_mult));
        kkt = kkt.max(res.iter().copied().fold(0.0, f64::max));
    }
    (dx, kkt)
}

fn filter_step_case(name: &str, n: usize, quick: bool) -> Result<Case> {
    let settings = SphereSwap::new(n).safety;
    let filter = SafetyFilter::new(settings.clone()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut st = FilterState::new(&settings, n);
    let (p, v, u_hat) = jittered_swarm(n, 3.0, 1);
    let mut out = vec![Vec3::zeros(); n];
    let dt = 0.01;
    for _ in 0..3 {
        filter.apply(&p, &v, &u_hat, dt, &mut st, &mut out);
    }
    let steps = if quick { 5 } else { (2_000_000 / n).clamp(20, 2000) };
    let mut times = Vec::with_capacity(steps);
    let mut solves = 0;
    let mut infeasible = 0;
    for _ in 0..steps {
        let t0 = Instant::now();
        let r = filter.apply(&p, &v, &u_hat, dt, &mut st, &mut out);
        times.push(t0.elapsed().as_secs_f64());
        solves = r.solves;
        infeasible += r.infeasible as usize;
    }
    let modified = out.iter().zip(&u_hat).filter(|(a, b)| (*a - *b).norm() > 1e-9).count();
    let med = median(&mut times);
    let mut extra = Map::new();
    extra.insert("agents".into(), json!(n));
    extra.insert("steps".into(), json!(steps));
    extra.insert("per_agent_s".into(), json!(med / n as f64));
    extra.insert("qp_solves_per_step".into(), json!(solves));
    extra.insert("agents_modified".into(), json!(modified));
    extra.insert("infeasible_steps".into(), json!(infeasible));
    extra.insert("threads".into(), json!(threads()));
    Ok(Case { name: name.into(), median_s: med, extra })
}

/// Times the steps of a run between recorded frames (per step).
struct StepTimer {
    last: Option<(Instant, u64)>,
    steps: Vec<f64>,
}

impl Observer for StepTimer {
    fn frame(&mut self, f: &Frame<'_>) {
        let now = Instant::now();
        if let Some((t, k)) = self.last {
            if f.step > k {
                self.steps.push((now - t).as_secs_f64() / (f.step - k) as f64);
            }
        }
        self.last = Some((now, f.step));
    }
}

/// Runs of `sphere-swap/<n>`: three of the short 1000-agent run, whose single wall time the
/// machine's moment-to-moment load swings most, and one of anything longer.
fn sphere_swap_runs(n: usize, quick: bool) -> usize {
    if quick || n > 1000 {
        1
    } else {
        3
    }
}

fn sphere_swap_case(name: &str, n: usize, quick: bool) -> Result<Case> {
    let params = SphereSwap::new(n);
    let mut sc = params.scenario();
    if quick {
        sc.simulation.duration_s = 5.0;
    }
    let sys = sc.build().map_err(|e| anyhow::anyhow!("sphere-swap: {e}"))?;
    let mut timer = StepTimer { last: None, steps: Vec::with_capacity(sys.steps() as usize) };
    let mut walls = Vec::new();
    let mut s = sys.run(&mut timer);
    walls.push(s.timing.wall_time_s);
    for _ in 1..sphere_swap_runs(n, quick) {
        timer.last = None;
        let again = sys.run(&mut timer);
        walls.push(again.timing.wall_time_s);
        // Runs are deterministic; if one ever differed, report its worse outcome.
        s.violations = s.violations.max(again.violations);
        s.qp.infeasible_steps = s.qp.infeasible_steps.max(again.qp.infeasible_steps);
        s.qp.failed_steps = s.qp.failed_steps.max(again.qp.failed_steps);
        s.min_distance_m = s.min_distance_m.min(again.min_distance_m);
    }
    let wall = median(&mut walls.clone());
    let agent_steps = n as f64 * (s.steps + 1) as f64;
    let med = median(&mut timer.steps);
    let mut extra = Map::new();
    extra.insert("agents".into(), json!(n));
    extra.insert("radius_m".into(), json!(params.radius_m()));
    extra.insert("dt_s".into(), json!(s.dt_s));
    extra.insert("sim_s".into(), json!(s.duration_s));
    extra.insert("runs".into(), json!(walls.len()));
    extra.insert("wall_s_each".into(), json!(walls));
    extra.insert("wall_s".into(), json!(wall));
    extra.insert("real_time_factor".into(), json!(s.duration_s / wall));
    extra.insert("per_agent_step_s".into(), json!(wall / agent_steps));
    extra.insert("violations".into(), json!(s.violations));
    extra.insert("infeasible_steps".into(), json!(s.qp.infeasible_steps));
    extra.insert("failed_steps".into(), json!(s.qp.failed_steps));
    extra.insert("min_distance_m".into(), json!(s.min_distance_m));
    extra.insert("final_tracking_error_m".into(), json!(s.final_tracking_error_m));
    extra.insert("deadlock_events".into(), json!(s.deadlock_events));
    extra.insert("qp_solves".into(), json!(s.qp.solves));
    extra.insert("mean_qp_s".into(), json!(s.timing.mean_solve_us * 1e-6));
    extra.insert("threads".into(), json!(threads()));
    Ok(Case { name: name.into(), median_s: med, extra })
}

/// `sweep/paper-robust`: runs of the built-in `paper-robust` (5 agents, 50 s, measurement
/// noise, gusts and bursty loss) on every core, as `skein sweep paper-robust --runs 64 --seed 1`
/// runs them (validation of every run first, then the runs; no files). The median is the
/// sweep's wall time per run; `runs_per_s` and the time 1000 such runs would take follow.
fn sweep_case(quick: bool) -> Result<Case> {
    let runs: u64 = if quick { 4 } else { 64 };
    let mut vary = Vec::new();
    if quick {
        vary.push(crate::sweep::vary::parse_spec("simulation.duration_s=choice(5)").map_err(anyhow::Error::msg)?);
    }
    let plan = crate::sweep::Sweep::plan("paper-robust", runs, 1, vary, None)?;
    let indices: Vec<u64> = (0..runs).collect();
    let t0 = Instant::now();
    let (rows, timing) = plan.execute(&indices, None)?;
    let wall = t0.elapsed().as_secs_f64();
    let summary = crate::sweep::summarize(&plan.params, &rows, None);
    let mut per_run: Vec<f64> = timing.iter().map(|t| t.wall_s).collect();
    let mut extra = Map::new();
    extra.insert("runs".into(), json!(runs));
    extra.insert("sim_s".into(), json!(if quick { 5.0 } else { 50.0 }));
    extra.insert("wall_s".into(), json!(wall));
    extra.insert("runs_per_s".into(), json!(runs as f64 / wall));
    extra.insert("projected_1000_runs_s".into(), json!(1000.0 * wall / runs as f64));
    extra.insert("median_run_loop_s".into(), json!(median(&mut per_run)));
    extra.insert("completed".into(), json!(summary.counts.completed));
    extra.insert("with_violation".into(), json!(summary.counts.with_violation));
    extra.insert("threads".into(), json!(rayon::current_num_threads()));
    Ok(Case { name: "sweep/paper-robust".into(), median_s: wall / runs as f64, extra })
}

/// The paper scenario with Clarabel instead of the default dedicated solver, as a TOML file in
/// `dir`.
fn write_paper_with_clarabel(dir: &Path) -> Result<PathBuf> {
    let (_, mut sc) = load::load("paper")?;
    sc.safety.solver = SolverChoice::Clarabel;
    let text = toml::to_string(&sc).context("cannot write the paper scenario as TOML")?;
    let path = dir.join("paper-clarabel.toml");
    atomic::write(&path, text)?;
    Ok(path)
}

fn time_process(cmd: &mut Command) -> Result<f64> {
    let t0 = Instant::now();
    let out = cmd.output().context("cannot spawn skein")?;
    let wall = t0.elapsed().as_secs_f64();
    if !out.status.success() {
        bail!("{:?} failed: {}", cmd, String::from_utf8_lossy(&out.stderr));
    }
    Ok(wall)
}

/// Whether `python` can import every module of `modules`; the reason why not otherwise.
fn python_can_import(python: &str, modules: &[&str]) -> std::result::Result<(), String> {
    let names = modules.join(", ");
    match Command::new(python).args(["-c", &format!("import {names}")]).output() {
        Err(e) => Err(format!("{python} not found ({e})")),
        Ok(o) if !o.status.success() => Err(format!(
            "{python} cannot import {names} ({})",
            String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("").trim()
        )),
        Ok(_) => Ok(()),
    }
}

/// `peer/python-filter`: bench/python_filter.py under `python`. Its median is skein's per call
/// on the paper's active states; the peer's time, the ratio and the largest |Δu| come along,
/// with the script's whole report under `python_filter`.
fn python_filter_case(python: &str, tmp: &Path, quick: bool) -> Result<Case> {
    let script = tmp.join("python_filter.py");
    atomic::write(&script, PYTHON_FILTER)?;
    atomic::write(&tmp.join("cbf_rows.py"), CBF_ROWS)?;
    let mut cmd = Command::new(python);
    cmd.arg(&script);
    if quick {
        cmd.arg("--quick");
    }
    let out = cmd.output().with_context(|| format!("cannot run {python}"))?;
    if !out.status.success() {
        bail!("bench/python_filter.py failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim());
    }
    let report: Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("bench/python_filter.py printed no JSON: {}", String::from_utf8_lossy(&out.stdout)))?;
    let us = |k: &str| report[k].as_f64().with_context(|| format!("bench/python_filter.py: no `{k}` in its report"));
    let (skein_us, peer_us) = (us("skein_us_per_call")?, us("peer_us_per_call")?);
    let mut extra = Map::new();
    extra.insert("peer_median_s".into(), json!(peer_us * 1e-6));
    extra.insert("ratio".into(), json!(peer_us / skein_us));
    extra.insert("max_abs_diff".into(), report["max_abs_diff"].clone());
    extra.insert("states".into(), report["states"].clone());
    extra.insert("python".into(), json!(python));
    extra.insert("python_filter".into(), report);
    Ok(Case { name: "peer/python-filter".into(), median_s: skein_us * 1e-6, extra })
}

/// Worker threads the filter's rayon pool uses (RAYON_NUM_THREADS, else the cores).
fn threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn fmt_s(s: f64) -> String {
    if !s.is_finite() {
        format!("{s}")
    } else if s < 1e-6 {
        format!("{:.0} ns", s * 1e9)
    } else if s < 1e-3 {
        format!("{:.2} µs", s * 1e6)
    } else if s < 1.0 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.2} s")
    }
}

fn table(cases: &[Case]) -> String {
    let mut out = String::new();
    let width = cases.iter().map(|c| c.name.len()).max().unwrap_or(4).max(4);
    out += &format!("{:width$}  {:>12}  details\n", "case", "median");
    for c in cases {
        let g = |k: &str| c.extra.get(k).and_then(Value::as_f64);
        let detail = match c.name.as_str() {
            n if n.starts_with("qp/") => {
                let mut d = format!("per QP over {} solves of {} instances", c.extra["solves"], c.extra["instances"]);
                if let Some(x) = g("speedup_vs_clarabel") {
                    d += &format!("; {x:.0}× Clarabel");
                }
                if let (Some(dx), Some(k)) = (g("max_abs_diff_vs_clarabel"), g("max_kkt_residual")) {
                    d += &format!("; |Δx| ≤ {dx:.1e}, KKT ≤ {k:.1e}");
                }
                d
            }
            n if n.starts_with("filter-step/") => format!(
                "per step; {} per agent, {} QPs/step",
                fmt_s(g("per_agent_s").unwrap_or(f64::NAN)),
                c.extra["qp_solves_per_step"]
            ),
            n if n.starts_with("sphere-swap/") => {
                let runs = c.extra.get("runs").and_then(Value::as_u64).unwrap_or(1);
                let of = if runs > 1 { format!(", median of {runs} runs") } else { String::new() };
                let mut d = format!(
                    "per step; {:.1}× real time ({} s simulated in {}{of}), {} per agent-step",
                    g("real_time_factor").unwrap_or(f64::NAN),
                    g("sim_s").unwrap_or(f64::NAN),
                    fmt_s(g("wall_s").unwrap_or(f64::NAN)),
                    fmt_s(g("per_agent_step_s").unwrap_or(f64::NAN)),
                );
                if let Some(r) = g("per_agent_step_ratio_vs_1000") {
                    d += &format!(" ({r:.2}× the 1000-agent cost)");
                }
                d += &format!(
                    "; {} violations, {} infeasible steps, min distance {:.3} m, final error {:.3} m",
                    c.extra["violations"],
                    c.extra["infeasible_steps"],
                    g("min_distance_m").unwrap_or(f64::NAN),
                    g("final_tracking_error_m").unwrap_or(f64::NAN)
                );
                d
            }
            n if n.starts_with("run/") => format!(
                "whole process, median of {} ({}; run loop {})",
                c.extra["repetitions"],
                c.extra.get("qp_solver").and_then(Value::as_str).unwrap_or("?"),
                fmt_s(g("simulation_s").unwrap_or(f64::NAN))
            ),
            "sweep/paper-robust" => format!(
                "per run; {:.1} runs/s on {} threads ({} runs of {} s in {}; 1000 runs ≈ {}), run loop median {}",
                g("runs_per_s").unwrap_or(f64::NAN),
                c.extra["threads"],
                c.extra["runs"],
                g("sim_s").unwrap_or(f64::NAN),
                fmt_s(g("wall_s").unwrap_or(f64::NAN)),
                fmt_s(g("projected_1000_runs_s").unwrap_or(f64::NAN)),
                fmt_s(g("median_run_loop_s").unwrap_or(f64::NAN)),
            ),
            "peer/python-paper" => {
                let mut d = "whole process".to_string();
                for (k, what) in [
                    ("ratio_vs_run_paper", "skein run paper"),
                    ("ratio_vs_run_paper_no_trajectory", "… --no-trajectory"),
                    ("ratio_vs_run_paper_summary_only", "… --no-trajectory --no-figures"),
                    ("ratio_vs_run_paper_clarabel", "skein run paper with Clarabel"),
                ] {
                    if let Some(r) = g(k) {
                        d += &format!("; {r:.0}× {what}");
                    }
                }
                if let Some(r) = g("simulation_ratio_vs_run_paper") {
                    d += &format!("; simulation loops alone {r:.0}×");
                }
                d
            }
            "peer/python-filter" => format!(
                "per call from Python ({} states); peer (numpy+cvxopt) {}, {:.0}× slower; max |Δu| {:.1e} m/s²",
                c.extra["states"],
                fmt_s(g("peer_median_s").unwrap_or(f64::NAN)),
                g("ratio").unwrap_or(f64::NAN),
                g("max_abs_diff").unwrap_or(f64::NAN)
            ),
            _ => String::new(),
        };
        out += &format!("{:width$}  {:>12}  {detail}\n", c.name, fmt_s(c.median_s));
    }
    out
}
