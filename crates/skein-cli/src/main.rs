//! `skein`: run, compare and report UAV formation scenarios.
//!
//! Exit status: 0 success; 1 a failure while running (I/O, a run that cannot complete);
//! 2 a bad scenario or command line. A closed stdout (`skein … | head`) is not a failure: the
//! command stops quietly with status 0 (see `skein_cli::out`).
//!
//! Everything is printed through `skein_cli::out`'s macros (never `print!`, which panics on a
//! closed pipe) and every file is written through `skein_cli::atomic` (whole or not at all).

#![warn(clippy::print_stdout, clippy::print_stderr)]

mod analyze;
mod bench;
mod html;
mod mcap;
#[cfg(feature = "parquet")]
mod parquet;
mod plots;
mod record;
mod report;
mod sweep;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use load::BadScenario;
use skein::scenario::Scenario;
use skein::sim::RunSummary;
use skein_cli::{errln, load, out, outln};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "skein",
    version,
    about = "Safe formation flight of UAV swarms: switched formations, switching topologies, CBF-QP safety filter"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario (a TOML file or a built-in name such as `paper`) and write its outputs.
    Run {
        /// Scenario file or built-in name.
        scenario: String,
        /// Output folder (default: out/<scenario name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run without the safety filter.
        #[arg(long)]
        no_cbf: bool,
        /// Override the duration (s).
        #[arg(long, allow_negative_numbers = true)]
        duration: Option<f64>,
        /// Print only errors.
        #[arg(long)]
        quiet: bool,
        /// Do not write trajectory.csv (large swarms).
        #[arg(long)]
        no_trajectory: bool,
        /// Trajectory file format: csv (trajectory.csv) or parquet (trajectory.parquet, one row
        /// per frame and agent; needs a build with `--features parquet`).
        #[arg(long, value_enum, default_value = "csv")]
        trajectory_format: record::TrajectoryFormat,
        /// Also write the run as an MCAP file for Foxglove (README, "Foxglove").
        #[arg(long, value_name = "FILE")]
        mcap: Option<PathBuf>,
        /// Do not draw the figures (Monte Carlo campaigns: summary.json holds every metric).
        #[arg(long)]
        no_figures: bool,
        /// Number of agents of a generated built-in (sphere-swap; default 1000).
        #[arg(long)]
        agents: Option<usize>,
        /// File format of the figures.
        #[arg(long, value_enum, default_value = "svg")]
        format: plots::Format,
        /// Also write report.html: the summary, the analysis, the figures and a 3-D replay, in
        /// one file that opens offline.
        #[arg(long)]
        report: bool,
    },
    /// Write report.html for a finished run from its outputs (summary.json, scenario.toml,
    /// trajectory.csv and the figures in OUT_DIR).
    Report {
        /// The run's output folder.
        dir: PathBuf,
        /// Print only errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Check scenario files without running them: every problem with FILE:LINE:COL, key path,
    /// expected and found. Exit status 2 when any is invalid.
    Validate {
        /// Scenario files or built-in names.
        #[arg(required = true)]
        scenarios: Vec<String>,
        /// Treat warnings as errors.
        #[arg(long)]
        strict: bool,
        /// Print only problems.
        #[arg(long)]
        quiet: bool,
    },
    /// Write a commented starter scenario (default: ./scenario.toml; `-` for stdout).
    Init {
        /// Where to write it.
        path: Option<PathBuf>,
        /// Template: see --list (default: basic).
        #[arg(long, default_value = "basic")]
        template: String,
        /// Overwrite an existing file.
        #[arg(long)]
        force: bool,
        /// List the templates and exit.
        #[arg(long)]
        list: bool,
    },
    /// Stability analysis (model §6): Theorem 1 per topology, the sampled-data check at the
    /// scenario's dt, the references, Theorem 3's Lyapunov certificate and dwell time. Sized
    /// to N: parts past their size limit are skipped and listed in the report (README).
    Analyze {
        /// Scenario file or built-in name.
        scenario: String,
        /// Print the full report as JSON instead of tables.
        #[arg(long)]
        json: bool,
        /// Number of agents of a generated built-in (sphere-swap; default 1000).
        #[arg(long)]
        agents: Option<usize>,
    },
    /// Propose gains k1..k4 satisfying Theorem 1 on every topology with the best certified
    /// rate α (or the smallest dwell time τ*), within bounds.
    Design {
        /// Scenario file or built-in name (its topologies are used).
        scenario: String,
        /// k1 bounds LO,HI (1/s²) (default: 0.1,4).
        #[arg(long, default_value = "0.1,4", value_parser = analyze::parse_range)]
        k1: (f64, f64),
        /// k2 bounds LO,HI (1/s) (default: 0.1,6).
        #[arg(long, default_value = "0.1,6", value_parser = analyze::parse_range)]
        k2: (f64, f64),
        /// k3 bounds LO,HI (1/s²) (default: 0,2).
        #[arg(long, default_value = "0,2", value_parser = analyze::parse_range)]
        k3: (f64, f64),
        /// k4 bounds LO,HI (1/s) (default: 0,3).
        #[arg(long, default_value = "0,3", value_parser = analyze::parse_range)]
        k4: (f64, f64),
        /// What to optimise.
        #[arg(long, value_enum, default_value = "max-alpha")]
        objective: Objective,
        /// Print the full report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Measure speed: per-QP time on the paper's QPs for each solver, per-step time of the
    /// decentralized filter, sphere-swap real-time factors, the whole `skein run paper`.
    Bench {
        /// Print a JSON list of cases (name, median_s, details) instead of a table.
        #[arg(long)]
        json: bool,
        /// Also run the Python peers: the paper written the Robotarium way (bench/peers/, needs
        /// python3 with numpy and cvxopt) and the Python module's SafetyFilter per call against a
        /// numpy + cvxopt QP (bench/python_filter.py; the interpreter is $SKEIN_PYTHON, else
        /// python3, with skein, numpy and cvxopt).
        #[arg(long)]
        peers: bool,
        /// Fewer repetitions and 5 s sphere-swap runs (a smoke test, not a measurement).
        #[arg(long)]
        quick: bool,
        /// Run only these cases: names or name prefixes, comma-separated (e.g.
        /// `qp,filter-step/1000`).
        #[arg(long, value_delimiter = ',', value_parser = bench::parse_case)]
        cases: Vec<String>,
    },
    /// Monte Carlo sweep: N runs of one scenario, run i with seed run_seed(S, i) and its own
    /// draws of the --vary values and --jitter; writes runs.csv, summary.json, timing.csv and
    /// figures (README: "Monte Carlo sweeps").
    Sweep {
        /// Scenario file or built-in name.
        scenario: String,
        /// Number of runs N.
        #[arg(long)]
        runs: u64,
        /// Base seed S (run i's seed is run_seed(S, i)).
        #[arg(long)]
        seed: u64,
        /// Vary a numeric scenario key: KEY=uniform(a,b) | normal(m,s) | choice(x1,x2,…), KEY a
        /// dotted path such as safety.gamma or agents[2].p[0]. Repeatable.
        #[arg(long, value_name = "KEY=DIST", value_parser = sweep::vary::parse_spec)]
        vary: Vec<sweep::vary::VarySpec>,
        /// Move each agent's initial position by a uniform random point in the ball of this
        /// radius (m).
        #[arg(long, value_name = "R")]
        jitter: Option<f64>,
        /// Run only the runs i ≡ K (mod N) and write them to <out>/shard-K-of-N/ (default: from
        /// SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT or JOB_COMPLETION_INDEX/SKEIN_SHARD_COUNT).
        #[arg(long, value_name = "K/N", value_parser = sweep::parse_shard)]
        shard: Option<(u64, u64)>,
        /// Output folder (default: out/<scenario name>-sweep).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Print only errors (and no progress bar).
        #[arg(long)]
        quiet: bool,
    },
    /// Join the shards of a sweep (folders shard-K-of-N/, or folders holding them) into the
    /// files an unsharded sweep writes. Missing shards are an error naming their runs.
    SweepMerge {
        /// Shard folders, or folders holding shard-K-of-N/ folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output folder (default: the folder holding the shards).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Merge the shards that are there; summary.json says which runs are missing.
        #[arg(long)]
        allow_missing: bool,
        /// Print only errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Run with and without the safety filter and print both summaries side by side.
    Compare {
        /// Scenario file or built-in name.
        scenario: String,
        /// Output folder (default: out/<scenario name>-compare); holds cbf/ and no-cbf/.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override the duration (s).
        #[arg(long, allow_negative_numbers = true)]
        duration: Option<f64>,
        /// Print only errors (and no progress bar).
        #[arg(long)]
        quiet: bool,
        /// File format of the figures.
        #[arg(long, value_enum, default_value = "svg")]
        format: plots::Format,
    },
}

/// Gain-design objective.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Objective {
    /// Largest certified rate α.
    MaxAlpha,
    /// Smallest certified dwell time τ* (when every candidate has τ* = 0, ranked by α instead).
    MinDwell,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout has what it wanted (`| head`): stop quietly.
        Err(e) if out::is_stdout_closed(&e) => ExitCode::SUCCESS,
        Err(e) => {
            if e.downcast_ref::<BadScenario>().is_some() {
                errln!("error: {e}");
                ExitCode::from(2)
            } else {
                errln!("error: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            scenario,
            out,
            no_cbf,
            duration,
            quiet,
            no_trajectory,
            trajectory_format,
            mcap,
            no_figures,
            agents,
            format,
            report,
        } => {
            if trajectory_format == record::TrajectoryFormat::Parquet && !cfg!(feature = "parquet") {
                return Err(BadScenario(
                    "--trajectory-format parquet: this skein was built without Parquet support; build it with \
                     `cargo build --release --features parquet` (or use --trajectory-format csv)"
                        .into(),
                )
                .into());
            }
            let overrides = load::Overrides { duration_s: duration, no_trajectory, ..Default::default() };
            let (name, sc, auto_record) = load::load_for_run(&scenario, agents, overrides)?;
            let dir = out.unwrap_or_else(|| Path::new("out").join(&name));
            let outputs = Outputs {
                trajectory: !no_trajectory,
                figures: (!no_figures).then_some(format),
                report,
                format: trajectory_format,
                mcap: mcap.as_deref(),
                auto_record: auto_record.as_ref(),
            };
            let progress = skein_cli::progress::wanted(quiet).then_some("");
            let (summary, figures, _) = run_to(&sc, &dir, !no_cbf, progress, outputs)?;
            note_figures(figures.as_ref());
            if !quiet {
                out!("{}", report::summary_text(&summary, &sc, Some(&dir), figures.as_ref()))?;
                if let Some(a) = &auto_record {
                    outln!("  recording       every {} steps ({})", a.record_every, a.reason)?;
                }
                if report {
                    outln!("  report          {}", dir.join("report.html").display())?;
                }
            }
            diverged(&summary)
        }
        Command::Report { dir, quiet } => {
            let path = report_from(&dir)?;
            if !quiet {
                outln!("wrote {}", path.display())?;
            }
            Ok(())
        }
        Command::Validate { scenarios, strict, quiet } => {
            skein_cli::validate::run(&scenarios, &skein_cli::validate::ValidateOptions { strict, quiet })
        }
        Command::Init { path, template, force, list } => skein_cli::init::run(path.as_deref(), &template, force, list),
        Command::Analyze { scenario, json, agents } => {
            // Analysis never writes trajectory.csv, so its size is no concern here.
            let overrides = load::Overrides { no_trajectory: true, ..Default::default() };
            let (_, sc) = load::load_sized(&scenario, agents, overrides)?;
            let system = sc.build().map_err(|e| BadScenario(format!("scenario `{}`: {e}", sc.name)))?;
            let report = analyze::run_analysis(&system, &skein::analysis::AnalysisSettings::default());
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?)?;
            } else {
                out!("{}", analyze::analysis_text(&report))?;
            }
            Ok(())
        }
        Command::Design { scenario, k1, k2, k3, k4, objective, json } => {
            let (_, sc) = load_with(&scenario, None)?;
            let system = sc.build().map_err(|e| BadScenario(format!("scenario `{}`: {e}", sc.name)))?;
            // Every candidate is scored with Theorem 3's SDP, whose cost grows like N⁶: refuse
            // rather than run for hours (the same limit as `skein analyze`).
            let limit = skein::analysis::MAX_SDP_DIMENSION;
            if 2 * system.agents() > limit {
                anyhow::bail!(
                    "not designing: every candidate is scored with Theorem 3's SDP on {n2}×{n2} blocks (N = {}), past \
                     the limit of {limit}×{limit} (N ≤ {}) that `skein analyze` uses; its cost grows like N⁶",
                    system.agents(),
                    limit / 2,
                    n2 = 2 * system.agents()
                );
            }
            let bounds = skein::stability::GainBounds { k1, k2, k3, k4 };
            let objective = match objective {
                Objective::MaxAlpha => skein::stability::DesignObjective::MaxAlpha,
                Objective::MinDwell => skein::stability::DesignObjective::MinDwell,
            };
            let d = skein::stability::design_gains(system.topologies(), bounds, objective, &Default::default());
            if json {
                outln!("{}", serde_json::to_string_pretty(&d)?)?;
            } else {
                out!("{}", analyze::design_text(&sc.name, &d))?;
            }
            Ok(())
        }
        Command::Bench { json, peers, quick, cases } => bench::run(&bench::Options { json, peers, quick, cases }),
        Command::Sweep { scenario, runs, seed, vary, jitter, shard, out, threads, quiet } => {
            let shard = match shard {
                Some((k, n)) => Some(sweep::Shard { k, n, from: format!("--shard {k}/{n}") }),
                None => sweep::shard_from_env(|k| std::env::var(k).ok()).map_err(BadScenario)?,
            };
            if threads == Some(0) {
                return Err(BadScenario("--threads 0: expected at least 1 thread".into()).into());
            }
            let plan = sweep::Sweep::plan(&scenario, runs, seed, vary, jitter)?;
            let dir = out.unwrap_or_else(|| Path::new("out").join(format!("{}-sweep", plan.params.scenario)));
            let indices = match &shard {
                Some(s) => s.indices(runs),
                None => (0..runs).collect(),
            };
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.unwrap_or(0))
                .build()
                .context("cannot start the worker threads")?;
            let bar =
                skein_cli::progress::wanted(quiet).then(|| skein_cli::progress::bar(indices.len() as u64, "runs"));
            let t0 = std::time::Instant::now();
            let (rows, timing) = pool.install(|| plan.execute(&indices, bar.as_ref()))?;
            let wall = t0.elapsed().as_secs_f64();
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            match shard {
                Some(s) => {
                    let d = sweep::write_shard(&dir, &s, &plan.params, &rows, &timing)?;
                    if !quiet {
                        outln!(
                            "skein sweep {} — shard {} of {} ({}): {} of {} runs in {wall:.1} s; wrote {}/                              (join the shards with `skein sweep-merge {}`)",
                            plan.params.scenario,
                            s.k,
                            s.n,
                            s.from,
                            rows.len(),
                            runs,
                            d.display(),
                            dir.display()
                        )?;
                    }
                }
                None => {
                    let summary = sweep::write_sweep(&dir, &plan.params, &rows, &timing, None)?;
                    if !quiet {
                        out!("{}", sweep::summary_text(&summary, &dir, Some(pool.current_num_threads()), wall))?;
                    }
                }
            }
            Ok(())
        }
        Command::SweepMerge { dirs, out, allow_missing, quiet } => {
            let m = sweep::merge(&dirs, out.as_deref(), allow_missing)?;
            if !quiet {
                outln!("joined {} shards", m.shards)?;
                out!("{}", sweep::summary_text(&m.summary, &m.dir, None, 0.0))?;
            }
            Ok(())
        }
        Command::Compare { scenario, out, duration, quiet, format } => {
            let (name, sc) = load_with(&scenario, duration)?;
            let dir = out.unwrap_or_else(|| Path::new("out").join(format!("{name}-compare")));
            let outputs = Outputs { figures: Some(format), ..Outputs::ALL };
            let bar = skein_cli::progress::wanted(quiet);
            let (with, figures, plot_with) =
                run_to(&sc, &dir.join("cbf"), true, bar.then_some("1/2 with the filter"), outputs)?;
            let (without, _, plot_without) =
                run_to(&sc, &dir.join("no-cbf"), false, bar.then_some("2/2 without the filter"), outputs)?;
            // The paper's Fig. 3a vs 3b: both runs' closest pair on one plot.
            let overlay = plots::draw_compare(&dir, (&plot_with, &with), (&plot_without, &without), format)?;
            // Both runs have the same agents, so the same figures: one note for the two.
            note_figures(figures.as_ref());
            if !quiet {
                out!("{}", report::compare_text(&with, &without, &dir, figures.as_ref(), Some(&overlay)))?;
            }
            diverged(&with).and(diverged(&without))
        }
    }
}

/// A run that diverged is a failure while running (exit status 1), after its outputs and
/// summary are written: the message names the step, time, agent and value.
fn diverged(summary: &RunSummary) -> Result<()> {
    match &summary.divergence {
        Some(d) => Err(anyhow::anyhow!("{}: {d}", summary.scenario)),
        None => Ok(()),
    }
}

/// Loads a scenario, applies a duration override and validates the result (warnings go to
/// stderr; any error is a [`BadScenario`], exit status 2).
fn load_with(spec: &str, duration: Option<f64>) -> Result<(String, Scenario)> {
    Ok(load::load_with(spec, load::Overrides { duration_s: duration, ..Default::default() })?)
}

/// Which optional outputs a run writes (summary.json, timing.json and scenario.toml are always
/// written).
#[derive(Debug, Clone, Copy)]
pub struct Outputs<'a> {
    /// trajectory.csv (or .parquet, by `format`).
    pub trajectory: bool,
    /// The figures, in this format.
    pub figures: Option<plots::Format>,
    /// report.html.
    pub report: bool,
    /// The trajectory's file format.
    pub format: record::TrajectoryFormat,
    /// `--mcap FILE`.
    pub mcap: Option<&'a Path>,
    /// `simulation.record_every` as skein chose it: said in summary.json.
    pub auto_record: Option<&'a load::AutoRecord>,
}

impl Outputs<'static> {
    /// trajectory.csv and the figures as SVG.
    pub const ALL: Outputs<'static> = Outputs {
        trajectory: true,
        figures: Some(plots::Format::Svg),
        report: false,
        format: record::TrajectoryFormat::Csv,
        mcap: None,
        auto_record: None,
    };
}

/// Says on stderr which figures were not drawn and why (with --quiet too, like warnings).
fn note_figures(figures: Option<&plots::Drawn>) {
    if let Some(note) = figures.and_then(plots::Drawn::skipped_note) {
        errln!("note: figures: {note}");
    }
}

/// Builds and runs one scenario, writing summary.json, timing.json, scenario.toml and the
/// chosen `outputs` into `dir`, each file whole or not at all (`skein_cli::atomic`), with a
/// progress bar labelled `progress` when given. Returns the summary, when figures were asked
/// for what was drawn, and the figures' data (empty without figures).
pub fn run_to(
    sc: &Scenario,
    dir: &Path,
    cbf: bool,
    progress: Option<&str>,
    outputs: Outputs<'_>,
) -> Result<(RunSummary, Option<plots::Drawn>, record::PlotData)> {
    // Without the filter: the same scenario with `safety.enabled = false`, said in the summary.
    let off;
    let sc = if cbf {
        sc
    } else {
        off = Scenario { safety: skein::safety::SafetySettings { enabled: false, ..sc.safety.clone() }, ..sc.clone() };
        &off
    };
    let system = sc.build().map_err(|e| BadScenario(format!("scenario `{}`: {e}", sc.name)))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let csv = outputs.trajectory.then(|| dir.join(outputs.format.file_name()));
    let columns = system.columns();
    let trajectory = csv.as_deref().map(|p| (p, outputs.format));
    let mut rec =
        record::Recorder::with_format(system.agents(), system.steps(), trajectory, columns, progress.is_some())?;
    rec.label(progress.unwrap_or_default());
    rec.keep_plot_data(outputs.figures.is_some());
    if outputs.report {
        rec.replay = Some(html::replay::Replay::new(system.agents(), system.steps()));
    }
    if let Some(path) = outputs.mcap {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create folder {}", parent.display()))?;
        }
        rec.write_mcap(mcap::McapStream::start(path, mcap::RunInfo::of(&system))?);
    }
    let summary = system.run(&mut rec);
    // The figures and summary are made while the writer threads finish trajectory.csv and the
    // MCAP file.
    let replay = rec.replay.take();
    let mcap = rec.take_mcap();
    let (plot, csv) = rec.finish();
    // The scenario as run (with the filter off when it was), so that `skein report` and a
    // rerun start from exactly what ran; summary.json holds its hash.
    let toml = toml::to_string(sc).context("cannot write the scenario as TOML")?;
    let json = load::summary_json(&summary, outputs.auto_record, &toml)?;
    let timing = serde_json::to_string_pretty(&summary.timing)?;
    let written = skein_cli::atomic::write(&dir.join("summary.json"), json + "\n")
        .and_then(|()| skein_cli::atomic::write(&dir.join("timing.json"), timing + "\n"))
        .and_then(|()| skein_cli::atomic::write(&dir.join("scenario.toml"), toml));
    let names: Vec<String> = system.topologies().iter().map(|t| t.name().to_string()).collect();
    let drawn = written.and_then(|()| match outputs.figures {
        Some(format) => plots::draw_all(dir, &plot, &names, &summary, &sc.safety, format).map(Some),
        None => Ok(None),
    });
    let csv = csv.map_or(Ok(()), record::TrajectoryWriter::wait);
    let mcap = mcap.map_or(Ok(()), |m| m.wait().map(drop));
    csv.and(mcap)?;
    let drawn = drawn?;
    if let Some(replay) = replay {
        let figures = match &drawn {
            Some(d) => d.written_names().into_iter().zip(d.svg.iter().cloned()).collect(),
            None => Vec::new(),
        };
        let text = report::summary_text(&summary, sc, Some(dir), drawn.as_ref());
        write_report(dir, &summary, &system, text, replay, figures)?;
    }
    Ok((summary, drawn, plot))
}

/// `skein report DIR`: report.html from a finished run's outputs. Figures older than its
/// summary.json are from an earlier run into the same folder and are left out (the page says
/// so). The files must be one run's: scenario.toml the one summary.json was written from (its
/// `scenario_fnv1a64`), and trajectory.csv the frames that run recorded (its steps every
/// `record_every`, at t = k·dt, finite); anything else is refused naming the file and what
/// does not fit (exit status 1).
fn report_from(dir: &Path) -> Result<PathBuf> {
    let file = |name: &str| dir.join(name);
    let read = |name: &str| {
        std::fs::read_to_string(file(name)).with_context(|| {
            format!("cannot read {} (is {} the output folder of `skein run`?)", file(name).display(), dir.display())
        })
    };
    let summary_text = read("summary.json")?;
    let not_summary = || format!("{}: not a skein summary", file("summary.json").display());
    let mut summary: RunSummary = serde_json::from_str(&summary_text).with_context(not_summary)?;
    let extras: load::SummaryExtras = serde_json::from_str(&summary_text).with_context(not_summary)?;
    // Wall time is kept out of summary.json (so that summaries reproduce), in timing.json.
    if let Ok(text) = std::fs::read_to_string(file("timing.json")) {
        summary.timing = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a skein run's timing", file("timing.json").display()))?;
    }
    if !file("scenario.toml").exists() {
        anyhow::bail!(
            "{} has no scenario.toml (an older skein wrote this folder): rerun with `skein run … --report`",
            dir.display()
        );
    }
    let spec = file("scenario.toml").display().to_string();
    let scenario_bytes = std::fs::read(file("scenario.toml")).with_context(|| format!("cannot read {spec}"))?;
    let Some(want) = extras.scenario_fnv1a64 else {
        anyhow::bail!(
            "{} has no scenario_fnv1a64 (an older skein wrote this folder), so scenario.toml cannot be checked \
             against it: rerun with `skein run … --report`",
            file("summary.json").display()
        );
    };
    let got = skein_cli::digest::fnv1a64(&scenario_bytes);
    if got != want {
        anyhow::bail!(
            "{spec} is not the scenario {} was written from (its FNV-1a 64 is {got}, the summary's \
             scenario_fnv1a64 is {want}): it was changed after the run, or the two files are not from the same run",
            file("summary.json").display()
        );
    }
    // Its warnings were printed when it ran.
    let sc = load::check_sized(&spec, None, load::Overrides { no_trajectory: true, ..Default::default() })
        .map_err(BadScenario::from)?
        .scenario;
    let system = sc.build().map_err(|e| BadScenario(format!("scenario `{}`: {e}", sc.name)))?;
    if system.agents() != summary.agents || system.steps() != summary.steps {
        anyhow::bail!(
            "{} runs {} agents over {} steps, but {} says {} over {}: they are not from the same run",
            spec,
            system.agents(),
            system.steps(),
            file("summary.json").display(),
            summary.agents,
            summary.steps
        );
    }
    let every = system.sim().record_every;
    if let Some(k) = extras.record_every.filter(|&k| k != every) {
        anyhow::bail!(
            "{} says skein chose record_every = {k}, but {spec} records {}: they are not from the same run",
            file("summary.json").display(),
            html::csv::every_steps(every as u64)
        );
    }
    let csv = file("trajectory.csv");
    if !csv.exists() {
        anyhow::bail!("{} has no trajectory.csv (run without --no-trajectory, or with --report)", dir.display());
    }
    let frames = html::csv::Frames::of(&summary, every as u64, system.sim().dt_s);
    let replay = html::csv::read(&csv, summary.agents, summary.steps, &frames)?;
    let (figures, stale) = html::figures_in(dir, &file("summary.json"))?;
    for f in &stale {
        errln!("note: {f} is older than summary.json (an earlier run's): left out of the report");
    }
    let text = report::summary_text(&summary, &sc, Some(dir), None);
    write_report(dir, &summary, &system, text, replay, figures)
}

/// Analyses `system` and writes report.html into `dir`: what `run --report` and `skein report`
/// share, so that both give the same page from the same run.
fn write_report(
    dir: &Path,
    summary: &RunSummary,
    system: &skein::sim::System,
    summary_text: String,
    replay: html::replay::Replay,
    figures: Vec<html::Figure>,
) -> Result<PathBuf> {
    let analysis = analyze::run_analysis(system, &skein::analysis::AnalysisSettings::default());
    let page =
        html::Report { summary, system, summary_text, analysis: Some(analysis), samples: replay.finish(), figures };
    html::write(dir, &page)
}
