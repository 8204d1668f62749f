//! The run observer of the CLI: streams `trajectory.csv`, keeps decimated data for the figures,
//! and drives the progress bar.
//!
//! The simulation thread only copies each frame's numbers into a chunk; a writer thread formats
//! chunks (shortest round-trip decimal, so every value parses back to the exact f64) and writes
//! them, overlapping the run on a second core. The file is written under a temporary name and
//! appears as `trajectory.csv` only when its last row is written ([`skein_cli::atomic`]).

use anyhow::{anyhow, Context, Result};
use indicatif::ProgressBar;
use skein::safety::SpatialGrid;
use skein::sim::{Frame, Observer, SampleMetrics};
use skein::Vec3;
use skein_cli::atomic::AtomicFile;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, sync_channel, Receiver, Sender, SyncSender};
use std::thread::JoinHandle;

/// Largest agent count for which per-agent figures are drawn.
pub const PLOT_MAX_AGENTS: usize = 50;
/// Samples kept for figures: the steps are cut into intervals of equal length, one sample each.
const PLOT_SAMPLES: u64 = 2500;
/// Values per chunk handed to the writer thread (about 0.5 MB of f64).
const CHUNK_VALUES: usize = 1 << 16;
/// Chunks in flight: bounds memory if writing is slower than simulating.
const CHUNKS_IN_FLIGHT: usize = 4;
/// Quantities per agent in a row, in column order.
const QUANTITIES: [&str; 5] = ["p", "v", "u", "uhat", "r"];

/// Data the figures need, decimated: one sample per interval of steps.
///
/// A sample's time, topology and positions are those of the first frame of its interval; its
/// minima and flags are over every frame of the interval, so that no breach, close pass or
/// infeasible step falls between samples. (Frames are what the run records: with
/// `simulation.record_every` = k, every k-th step.)
#[derive(Default)]
pub struct PlotData {
    /// Agents of the run (the per-agent samples below are kept only up to [`PLOT_MAX_AGENTS`]).
    pub agents: usize,
    /// Times (s).
    pub t: Vec<f64>,
    /// Active topology (0-based).
    pub mode: Vec<usize>,
    /// Positions per sample (m); empty above [`PLOT_MAX_AGENTS`] agents.
    pub p: Vec<Vec<Vec3>>,
    /// Reference positions per sample (m).
    pub r: Vec<Vec<Vec3>>,
    /// Per sample, the closest approach min_{i<j} ‖p_i − p_j‖ (m) of each step
    /// ([`SampleMetrics::closest`]: over the step's hold when the run is measured between
    /// samples), smallest over the interval; +∞ with fewer than two agents. Kept at any number
    /// of agents.
    pub closest: Vec<f64>,
    /// Per environment constraint (in the order of [`skein::sim::metrics::environment`]), per
    /// sample, the smallest clearance over agents (m; negative inside) of each step (likewise
    /// over its hold), smallest over the interval. Kept at any number of agents.
    pub clearance: Vec<Vec<f64>>,
    /// Per sample, whether the filter was infeasible (relaxed) or failed at some frame of the
    /// interval.
    pub infeasible: Vec<bool>,
    /// Per sample, the distribution over agents of each agent's distance to its nearest
    /// neighbour at the sample's first frame (m) — [min, p5, median, p95, max], see
    /// [`Spread`] — from the agents with finite positions; NaN with fewer than two. Kept at
    /// any number of agents, at O(N) per sample (a spatial grid).
    pub nearest: Vec<Spread>,
    /// Per sample, the distribution over agents of the tracking error ‖p_i − r_ip‖ at the
    /// sample's first frame (m), from the agents with finite errors. Kept at any number of
    /// agents.
    pub error: Vec<Spread>,
    /// Per sample, the largest tracking error over agents, largest over the interval (m).
    pub error_max: Vec<f64>,
    /// Scratch for the nearest-neighbour search.
    grid: SpatialGrid,
    scratch: Vec<f64>,
}

/// A distribution over agents at one sample: [min, p5, median, p95, max], each percentile the
/// value of rank round(q·(n − 1)) in increasing order (an agent's own value, no interpolation).
pub type Spread = [f64; 5];

/// The [`Spread`] of `values` (reordered); NaN everywhere when empty.
pub fn spread(values: &mut [f64]) -> Spread {
    let n = values.len();
    if n == 0 {
        return [f64::NAN; 5];
    }
    let mut out = [0.0; 5];
    for (k, q) in [0.0, 0.05, 0.5, 0.95, 1.0].into_iter().enumerate() {
        let rank = (q * (n - 1) as f64).round() as usize;
        out[k] = *values.select_nth_unstable_by(rank, f64::total_cmp).1;
    }
    out
}

/// Agents up to which the nearest neighbours are found by scanning every pair.
const NEAREST_SCAN_MAX_AGENTS: usize = 64;

/// Each finite position's distance to its nearest other finite position, written into `out`
/// (cleared first), in the order of `p` less the non-finite ones. Above
/// [`NEAREST_SCAN_MAX_AGENTS`] agents the library's [`SpatialGrid`] is built with cells of side
/// `cell`: an agent whose nearest candidate in the 27 cells around it is within one cell side
/// has its exact nearest neighbour (every agent that close is a candidate); the others are
/// searched again with the side doubled. Each round is O(N) at bounded density.
fn nearest_distances(p: &[Vec3], mut cell: f64, grid: &mut SpatialGrid, out: &mut Vec<f64>) {
    out.clear();
    let finite: Vec<Vec3> = p.iter().copied().filter(|q| q.iter().all(|c| c.is_finite())).collect();
    let n = finite.len();
    if n < 2 {
        return;
    }
    if n <= NEAREST_SCAN_MAX_AGENTS {
        for i in 0..n {
            let d2 = (0..n)
                .filter(|&j| j != i)
                .map(|j| (finite[i] - finite[j]).norm_squared())
                .fold(f64::INFINITY, f64::min);
            out.push(d2.sqrt());
        }
        return;
    }
    out.resize(n, f64::NAN);
    let mut open: Vec<usize> = (0..n).collect();
    while !open.is_empty() {
        if !grid.build(&finite, cell) {
            // Positions too spread for the grid's cell coordinates: scan every pair for the rest.
            for &i in &open {
                let d2 = (0..n)
                    .filter(|&j| j != i)
                    .map(|j| (finite[i] - finite[j]).norm_squared())
                    .fold(f64::INFINITY, f64::min);
                out[i] = d2.sqrt();
            }
            return;
        }
        let side = grid.cell_size();
        let (g, pts) = (&*grid, &finite);
        let best = |i: usize| {
            let mut d2 = f64::INFINITY;
            g.for_each_candidate(i, |j, q| {
                if j != i {
                    d2 = d2.min((pts[i] - q).norm_squared());
                }
            });
            d2.sqrt()
        };
        let found: Vec<f64> = if open.len() >= 2048 {
            use rayon::prelude::*;
            open.par_iter().map(|&i| best(i)).collect()
        } else {
            open.iter().map(|&i| best(i)).collect()
        };
        let mut rest = Vec::new();
        for (&i, d) in open.iter().zip(found) {
            if d <= side {
                out[i] = d;
            } else {
                rest.push(i);
            }
        }
        open = rest;
        cell = side * 2.0;
    }
}

impl PlotData {
    /// Starts a sample at frame `f`.
    fn open(&mut self, f: &Frame<'_>, keep_agents: bool) {
        self.t.push(f.t);
        self.mode.push(f.mode);
        if keep_agents {
            self.p.push(f.p.to_vec());
            self.r.push(f.r.iter().map(|r| r.p).collect());
        }
        let m = f.metrics;
        self.closest.push(m.closest.map_or(f64::INFINITY, |c| c.0));
        if self.clearance.len() < m.clearance.len() {
            self.clearance.resize(m.clearance.len(), Vec::new());
        }
        for (k, series) in self.clearance.iter_mut().enumerate() {
            series.push(m.clearance.get(k).map_or(f64::INFINITY, |c| c.0));
        }
        self.infeasible.push(m.filter.infeasible || m.filter.failed);
        // The grid's cells start at 1.5× the last sample's median spacing (a few times the
        // closest pair's distance at the first), so that most agents are settled in one round.
        let cell = match self.nearest.last() {
            Some(s) if s[2].is_finite() && s[2] > 0.0 => 1.5 * s[2],
            _ => m.closest.map_or(1.0, |c| 4.0 * c.0).max(1e-3),
        };
        let mut values = std::mem::take(&mut self.scratch);
        nearest_distances(f.p, cell, &mut self.grid, &mut values);
        self.nearest.push(spread(&mut values));
        values.clear();
        values.extend(f.p.iter().zip(f.r).map(|(p, r)| (p - r.p).norm()).filter(|e| e.is_finite()));
        self.error.push(spread(&mut values));
        self.error_max.push(m.max_error_m);
        self.scratch = values;
    }

    /// Folds the metrics `m` of a step into the last sample: its minima and flags.
    fn fold(&mut self, m: &SampleMetrics) {
        let last = |v: &mut Vec<f64>, x: f64| {
            if let Some(y) = v.last_mut() {
                *y = y.min(x);
            }
        };
        last(&mut self.closest, m.closest.map_or(f64::INFINITY, |c| c.0));
        for (series, c) in self.clearance.iter_mut().zip(&m.clearance) {
            last(series, c.0);
        }
        if let Some(b) = self.infeasible.last_mut() {
            *b |= m.filter.infeasible || m.filter.failed;
        }
        if let Some(e) = self.error_max.last_mut() {
            *e = e.max(m.max_error_m);
        }
    }
}

/// Rows on their way to the writer: per row t then the agents' values, and the 0-based topology.
#[derive(Default)]
struct Chunk {
    values: Vec<f64>,
    modes: Vec<usize>,
}

/// `trajectory.csv` being written by its own thread.
pub struct TrajectoryWriter {
    path: PathBuf,
    handle: Option<JoinHandle<Result<()>>>,
}

impl TrajectoryWriter {
    /// Waits until every row is written and the file is in place under its name; any error
    /// names the file, and then no file of that name was written.
    pub fn wait(mut self) -> Result<()> {
        let handle = self.handle.take().expect("joined only here or on drop");
        match handle.join() {
            Ok(r) => r,
            Err(_) => Err(anyhow!("the writer of {} panicked", self.path.display())),
        }
    }
}

impl Drop for TrajectoryWriter {
    // An early return elsewhere must not end the process while rows are still being written.
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The simulation side of the CSV stream.
struct Csv {
    width: usize,
    rows_per_chunk: usize,
    chunk: Chunk,
    tx: Option<SyncSender<Chunk>>,
    /// Emptied chunks coming back for reuse.
    spare: Receiver<Chunk>,
    writer: TrajectoryWriter,
}

/// How trajectory rows are written: `trajectory.csv`, or `trajectory.parquet` (long form; cargo
/// feature `parquet`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum TrajectoryFormat {
    /// trajectory.csv (one row per frame, columns per agent).
    #[default]
    Csv,
    /// trajectory.parquet (one row per frame and agent); needs a build with `--features parquet`.
    Parquet,
}

impl TrajectoryFormat {
    /// The file name written.
    pub fn file_name(self) -> &'static str {
        match self {
            TrajectoryFormat::Csv => "trajectory.csv",
            TrajectoryFormat::Parquet => "trajectory.parquet",
        }
    }
}

/// The writer thread of trajectory.parquet: each chunk's rows in long form.
#[cfg(feature = "parquet")]
fn write_parquet(
    file: AtomicFile,
    agents: usize,
    columns: &[String],
    rx: Receiver<Chunk>,
    back: Sender<Chunk>,
) -> Result<AtomicFile> {
    let mut pq = crate::parquet::ParquetTrajectory::new(file, agents, columns)?;
    while let Ok(mut chunk) = rx.recv() {
        pq.push_rows(&chunk.values, &chunk.modes)?;
        chunk.values.clear();
        chunk.modes.clear();
        let _ = back.send(chunk);
    }
    pq.finish()
}

impl Csv {
    fn start_as(path: &Path, agents: usize, columns: &[&str], format: TrajectoryFormat) -> Result<Self> {
        #[cfg(not(feature = "parquet"))]
        if format == TrajectoryFormat::Parquet {
            anyhow::bail!(
                "cannot write {}: this skein was built without Parquet support; build it with \
                 `cargo build --release --features parquet` (or use --trajectory-format csv)",
                path.display()
            );
        }
        let file = AtomicFile::create(path)?;
        let mut header = String::from("t_s,topology");
        for i in 1..=agents {
            for q in QUANTITIES {
                for ax in ["x", "y", "z"] {
                    header.push_str(&format!(",{q}{i}_{ax}"));
                }
            }
            // The plant's own columns, after the agent's standard ones.
            for c in columns {
                header.push_str(&format!(",{c}{i}"));
            }
        }
        header.push('\n');
        let width = 1 + (3 * QUANTITIES.len() + columns.len()) * agents;
        let (tx, rx) = sync_channel::<Chunk>(CHUNKS_IN_FLIGHT);
        let (back_tx, back_rx) = channel::<Chunk>();
        let name = path.display().to_string();
        #[cfg(feature = "parquet")]
        let owned: Vec<String> = columns.iter().map(|c| c.to_string()).collect();
        let handle = std::thread::Builder::new()
            .name(format.file_name().into())
            .spawn(move || {
                // On error the file is dropped, which removes it: nothing half-written remains.
                let file = match format {
                    TrajectoryFormat::Csv => {
                        write_rows(file, header.as_bytes(), width, rx, back_tx).map_err(anyhow::Error::from)
                    }
                    #[cfg(feature = "parquet")]
                    TrajectoryFormat::Parquet => write_parquet(file, agents, &owned, rx, back_tx),
                    #[cfg(not(feature = "parquet"))]
                    TrajectoryFormat::Parquet => unreachable!("refused above"),
                }
                .with_context(|| format!("cannot write {name}"))?;
                file.commit()
            })
            .context("cannot start the trajectory writer thread")?;
        Ok(Self {
            width,
            rows_per_chunk: (CHUNK_VALUES / width).max(1),
            chunk: Chunk::default(),
            tx: Some(tx),
            spare: back_rx,
            writer: TrajectoryWriter { path: path.to_path_buf(), handle: Some(handle) },
        })
    }

    fn push(&mut self, f: &Frame<'_>) {
        if self.tx.is_none() {
            return; // the writer stopped on an error; finish() reports it
        }
        if self.chunk.values.capacity() == 0 {
            self.chunk = self.spare.try_recv().unwrap_or_else(|_| Chunk {
                values: Vec::with_capacity(self.rows_per_chunk * self.width),
                modes: Vec::with_capacity(self.rows_per_chunk),
            });
        }
        // Rows are cut by width alone: every frame must carry the header's agents.
        let k = f.columns.len();
        debug_assert_eq!(1 + (3 * QUANTITIES.len() + k) * f.p.len(), self.width);
        let v = &mut self.chunk.values;
        v.push(f.t);
        for i in 0..f.p.len() {
            for q in [&f.p[i], &f.v[i], &f.u[i], &f.u_hat[i], &f.r[i].p] {
                v.extend_from_slice(q.as_slice());
            }
            v.extend_from_slice(&f.extra[k * i..k * (i + 1)]);
        }
        self.chunk.modes.push(f.mode);
        if self.chunk.modes.len() >= self.rows_per_chunk {
            self.send();
        }
    }

    fn send(&mut self) {
        let chunk = std::mem::take(&mut self.chunk);
        if chunk.modes.is_empty() {
            return;
        }
        if let Some(tx) = &self.tx {
            if tx.send(chunk).is_err() {
                self.tx = None; // receiver gone: the writer returned its error
            }
        }
    }

    /// Hands over the last rows and closes the stream.
    fn close(mut self) -> TrajectoryWriter {
        self.send();
        drop(self.tx.take());
        self.writer
    }
}

/// The writer thread: formats chunks and writes them in order, header first; returns the file,
/// complete, for its commit.
///
/// When the run outpaces it, chunks queue up; it then formats the queued ones in parallel
/// (plain threads, not rayon's pool, which the simulation may be using).
fn write_rows(
    mut file: AtomicFile,
    header: &[u8],
    width: usize,
    rx: Receiver<Chunk>,
    back: Sender<Chunk>,
) -> std::io::Result<AtomicFile> {
    file.write_all(header)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(CHUNKS_IN_FLIGHT);
    let mut outs: Vec<Vec<u8>> = vec![Vec::new(); threads];
    let mut batch = Vec::with_capacity(threads);
    while let Ok(first) = rx.recv() {
        batch.push(first);
        while batch.len() < threads {
            match rx.try_recv() {
                Ok(c) => batch.push(c),
                Err(_) => break,
            }
        }
        let (head, rest) = outs.split_at_mut(1);
        let mut unspawned = Vec::new();
        std::thread::scope(|s| {
            for (k, (chunk, out)) in batch[1..].iter().zip(rest.iter_mut()).enumerate() {
                let job = std::thread::Builder::new().spawn_scoped(s, move || format_rows(chunk, width, out));
                if job.is_err() {
                    unspawned.push(k + 1);
                }
            }
            format_rows(&batch[0], width, &mut head[0]);
        });
        // No thread to be had: format here, each chunk still into its own place.
        for k in unspawned {
            format_rows(&batch[k], width, &mut outs[k]);
        }
        for out in &outs[..batch.len()] {
            file.write_all(out)?;
        }
        for mut chunk in batch.drain(..) {
            chunk.values.clear();
            chunk.modes.clear();
            let _ = back.send(chunk); // the recorder may already be gone
        }
    }
    file.flush()?;
    Ok(file)
}

/// Formats the rows of `chunk` into `out` (cleared first).
fn format_rows(chunk: &Chunk, width: usize, out: &mut Vec<u8>) {
    let mut num = ryu::Buffer::new();
    out.clear();
    for (row, mode) in chunk.values.chunks_exact(width).zip(&chunk.modes) {
        push_f64(out, &mut num, row[0]);
        out.push(b',');
        out.extend_from_slice((mode + 1).to_string().as_bytes());
        for &x in &row[1..] {
            out.push(b',');
            push_f64(out, &mut num, x);
        }
        out.push(b'\n');
    }
}

/// Appends the shortest decimal that parses back to exactly `x`; NaN, inf and -inf as std
/// prints them; integral values without the ".0" (as std's Display, e.g. `2`, `-0`).
fn push_f64(out: &mut Vec<u8>, num: &mut ryu::Buffer, x: f64) {
    let s = num.format(x).as_bytes();
    out.extend_from_slice(s.strip_suffix(b".0").unwrap_or(s));
}

/// Records a run.
pub struct Recorder {
    csv: Option<Csv>,
    /// `--mcap`: the MCAP stream, when asked for.
    mcap: Option<crate::mcap::McapStream>,
    /// Steps per plot interval.
    plot_every: u64,
    /// The interval of the last sample (step / plot_every).
    interval: Option<u64>,
    plot_on: bool,
    keep_agents: bool,
    /// What the figures draw.
    pub plot: PlotData,
    bar: Option<ProgressBar>,
    /// The 3-D replay's samples, when a report is asked for.
    pub replay: Option<crate::html::replay::Replay>,
}

impl Recorder {
    /// Names the run on its progress bar (`skein compare`'s two runs).
    pub fn label(&self, name: &str) {
        if let Some(b) = &self.bar {
            b.set_message(name.to_string());
        }
    }

    /// Whether to keep the decimated samples the figures draw (default: yes).
    pub fn keep_plot_data(&mut self, keep: bool) {
        self.plot_on = keep;
    }

    /// A recorder for `agents` agents over `steps` steps; writes `csv_path` when given.
    #[cfg_attr(not(test), allow(dead_code))] // the binary uses `with_format`
    pub fn new(agents: usize, steps: u64, csv_path: Option<&Path>, columns: &[&str], progress: bool) -> Result<Self> {
        Self::with_format(agents, steps, csv_path.map(|p| (p, TrajectoryFormat::Csv)), columns, progress)
    }

    /// [`Recorder::new`], writing the trajectory at the path given in the format given.
    pub fn with_format(
        agents: usize,
        steps: u64,
        trajectory: Option<(&Path, TrajectoryFormat)>,
        columns: &[&str],
        progress: bool,
    ) -> Result<Self> {
        let csv = trajectory.map(|(p, format)| Csv::start_as(p, agents, columns, format)).transpose()?;
        let bar = progress.then(|| skein_cli::progress::bar(steps, "steps"));
        Ok(Self {
            csv,
            mcap: None,
            plot_every: (steps / PLOT_SAMPLES).max(1),
            interval: None,
            plot_on: true,
            keep_agents: agents <= PLOT_MAX_AGENTS,
            plot: PlotData { agents, ..PlotData::default() },
            bar,
            replay: None,
        })
    }

    /// Also writes every recorded frame to `stream` (`--mcap`).
    pub fn write_mcap(&mut self, stream: crate::mcap::McapStream) {
        self.mcap = Some(stream);
    }

    /// Closes the MCAP stream, if any: its writer still finishing the file (call
    /// [`crate::mcap::McapWriter::wait`]).
    pub fn take_mcap(&mut self) -> Option<crate::mcap::McapWriter> {
        self.mcap.take().map(crate::mcap::McapStream::close)
    }

    /// Ends recording: the figure data, and the trajectory writer still finishing its rows
    /// (call [`TrajectoryWriter::wait`] to learn whether every row was written).
    pub fn finish(mut self) -> (PlotData, Option<TrajectoryWriter>) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        (self.plot, self.csv.take().map(Csv::close))
    }
}

impl Observer for Recorder {
    fn frame(&mut self, f: &Frame<'_>) {
        if let Some(csv) = &mut self.csv {
            csv.push(f);
        }
        if let Some(r) = &mut self.replay {
            r.push(f.step, f.t, f.mode, |i| [f.p[i], f.r[i].p, f.u[i], f.u_hat[i]]);
        }
        if let Some(m) = &mut self.mcap {
            m.push(f);
        }
        if self.plot_on {
            let interval = f.step / self.plot_every;
            if self.interval == Some(interval) {
                self.plot.fold(f.metrics);
            } else {
                self.interval = Some(interval);
                self.plot.open(f, self.keep_agents);
            }
        }
    }

    // Every step between recorded frames too: a breach or a close pass between frames stays in
    // the figures' minima.
    fn metrics(&mut self, _step: u64, _t: f64, m: &SampleMetrics) {
        if self.plot_on && !self.plot.t.is_empty() {
            self.plot.fold(m);
        }
    }

    fn progress(&mut self, step: u64, _total: u64) {
        if let Some(b) = &self.bar {
            b.set_position(step);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn text(x: f64) -> String {
        let mut out = Vec::new();
        push_f64(&mut out, &mut ryu::Buffer::new(), x);
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn special_values_print_as_std_does() {
        for x in [f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -0.0, 2.0, -3.0, 0.5, 0.1 + 0.2] {
            assert_eq!(text(x), format!("{x}"));
        }
    }

    #[test]
    fn tiny_and_huge_values_round_trip() {
        for x in [1e-10, 5e-324, f64::MIN_POSITIVE, f64::MAX, -f64::MAX, 1e16, 123456789.125, -1.5e-7] {
            let s = text(x);
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), x.to_bits(), "{s}");
        }
        assert_eq!(text(1e-10), "1e-10");
    }

    /// Frames arrive far faster than they are formatted, so chunks queue and are formatted in
    /// parallel: the file must still hold every row, in order, every value exact.
    #[test]
    fn queued_chunks_keep_order_and_values() {
        use skein::reference::RefState;
        let (agents, steps) = (3usize, 20_000u64);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trajectory.csv");
        let mut rec = Recorder::new(agents, steps, Some(&path), &[], false).unwrap();
        let mut seed = 7u64;
        let mut next = move || loop {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let x = f64::from_bits(seed ^ (seed >> 29));
            if x.is_finite() {
                return x;
            }
        };
        let mut want = Vec::new();
        for step in 0..steps {
            let mut v3 = || Vec3::new(next(), next(), next());
            let (p, v, u, uh): (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>, Vec<Vec3>) =
                (0..agents).map(|_| (v3(), v3(), v3(), v3())).fold(Default::default(), |mut a, x| {
                    a.0.push(x.0);
                    a.1.push(x.1);
                    a.2.push(x.2);
                    a.3.push(x.3);
                    a
                });
            let r: Vec<RefState> = (0..agents).map(|_| RefState { p: v3(), ..Default::default() }).collect();
            let t = step as f64 * 0.01;
            let mode = (step as usize / 7) % 4;
            let mut row = vec![t];
            for i in 0..agents {
                for q in [p[i], v[i], u[i], uh[i], r[i].p] {
                    row.extend(q.iter().copied());
                }
            }
            want.push((mode + 1, row));
            rec.frame(&Frame {
                step,
                t,
                mode,
                p: &p,
                v: &v,
                u: &u,
                u_hat: &uh,
                r: &r,
                metrics: &Default::default(),
                extra: &[],
                columns: &[],
            });
        }
        assert!(!path.exists(), "trajectory.csv appears only when complete");
        let (_, csv) = rec.finish();
        csv.unwrap().wait().unwrap();
        let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(files, ["trajectory.csv"], "no temporary file left");
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap().split(',').count(), 2 + 15 * agents);
        let mut n = 0;
        for (line, (mode, row)) in lines.zip(&want) {
            let cells: Vec<&str> = line.split(',').collect();
            assert_eq!(cells[1].parse::<usize>().unwrap(), *mode, "row {n}");
            let values = std::iter::once(cells[0]).chain(cells[2..].iter().copied());
            let got: Vec<u64> = values.map(|c| c.parse::<f64>().unwrap().to_bits()).collect();
            assert_eq!(got, row.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "row {n}");
            n += 1;
        }
        assert_eq!(n, want.len());
    }

    /// Frames come only every `record_every` steps, but the metrics of every step reach the
    /// figures: a one-step dip between two recorded frames is in the data, exactly.
    #[test]
    fn metrics_between_recorded_frames_reach_the_figures() {
        let steps = 1000u64;
        let mut rec = Recorder::new(2, steps, None, &[], false).unwrap();
        let (p, r) = ([Vec3::zeros(); 2], [skein::reference::RefState::default(); 2]);
        let quiet = SampleMetrics { closest: Some((3.0, 0, 1)), clearance: vec![(1.0, 0)], ..Default::default() };
        for step in 0..=steps {
            let metrics = if step == 505 {
                SampleMetrics { closest: Some((0.5, 0, 1)), clearance: vec![(-0.25, 1)], ..Default::default() }
            } else {
                quiet.clone()
            };
            let t = step as f64 * 0.01;
            if step % 10 == 0 {
                rec.frame(&Frame {
                    step,
                    t,
                    mode: 0,
                    p: &p,
                    v: &p,
                    u: &p,
                    u_hat: &p,
                    r: &r,
                    metrics: &metrics,
                    extra: &[],
                    columns: &[],
                });
            }
            rec.metrics(step, t, &metrics);
        }
        let (plot, _) = rec.finish();
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(min(&plot.closest), 0.5);
        assert_eq!(min(&plot.clearance[0]), -0.25);
    }

    /// Decimation keeps each interval's smallest distance and clearance and any infeasible
    /// step, not the first frame's: a one-step breach between samples is still in the data,
    /// exactly.
    #[test]
    fn decimation_keeps_each_interval_minimum() {
        use skein::safety::FilterStep;

        let steps = 10_000u64; // 4 steps per sample
        let mut rec = Recorder::new(2, steps, None, &[], false).unwrap();
        let (p, r) = ([Vec3::zeros(); 2], [skein::reference::RefState::default(); 2]);
        let (mut closest, mut floor) = (f64::INFINITY, f64::INFINITY);
        for step in 0..=steps {
            let x = step as f64;
            // Smooth values with one sharp dip each, at steps that are not the first of their interval.
            let d = 3.0 + (x * 1e-3).sin() - if step == 4001 { 2.5 } else { 0.0 };
            let c = 1.0 + (x * 1e-3).cos() - if step == 7003 { 2.0 + 1.0 / 3.0 } else { 0.0 };
            (closest, floor) = (closest.min(d), floor.min(c));
            let metrics = SampleMetrics {
                closest: Some((d, 0, 1)),
                clearance: vec![(c, (step % 2) as usize)],
                filter: FilterStep { infeasible: step == 5002, ..Default::default() },
                ..Default::default()
            };
            let t = x * 0.01;
            rec.frame(&Frame {
                step,
                t,
                mode: 0,
                p: &p,
                v: &p,
                u: &p,
                u_hat: &p,
                r: &r,
                metrics: &metrics,
                extra: &[],
                columns: &[],
            });
        }
        let (plot, _) = rec.finish();
        assert_eq!(plot.t.len(), 2501);
        assert_eq!(plot.t[1000], 40.0, "a sample's time is its interval's first frame");
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(min(&plot.closest).to_bits(), closest.to_bits());
        assert_eq!(plot.closest[1000].to_bits(), closest.to_bits(), "step 4001 is in interval 1000");
        assert_eq!(plot.clearance.len(), 1);
        assert_eq!(min(&plot.clearance[0]).to_bits(), floor.to_bits());
        assert!(floor < 0.0 && plot.clearance[0][1750] == floor, "step 7003 is in interval 1750");
        let flagged: Vec<usize> = (0..plot.infeasible.len()).filter(|&k| plot.infeasible[k]).collect();
        assert_eq!(flagged, [1250], "step 5002 is in interval 1250");
    }

    /// A plant's own columns follow each agent's standard ones, named `{column}{agent}`, with
    /// each agent's values in its own place.
    #[test]
    fn plant_columns_follow_each_agent() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trajectory.csv");
        const COLUMNS: &[&str] = &["thrust_n", "yaw_rad"];
        let mut rec = Recorder::new(2, 1, Some(&path), COLUMNS, false).unwrap();
        let z = [Vec3::zeros(); 2];
        let r = [skein::reference::RefState::default(); 2];
        for step in 0..2 {
            let extra = [10.0 + step as f64, 0.5, 20.0, -0.25];
            let metrics = Default::default();
            let (p, v, u, u_hat) = (&z[..], &z[..], &z[..], &z[..]);
            let (t, mode, metrics) = (step as f64, 0, &metrics);
            rec.frame(&Frame { step, t, mode, p, v, u, u_hat, r: &r, metrics, extra: &extra, columns: COLUMNS });
        }
        let (_, csv) = rec.finish();
        csv.unwrap().wait().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
        let col = |name: &str| rows[0].iter().position(|h| *h == name).unwrap_or_else(|| panic!("no {name}"));
        assert_eq!(rows[0].len(), 2 + 2 * (15 + 2));
        assert_eq!(col("thrust_n1"), col("r1_z") + 1);
        assert_eq!(col("p2_x"), col("yaw_rad1") + 1);
        assert_eq!(rows[2][col("thrust_n1")], "11");
        assert_eq!(rows[1][col("yaw_rad2")], "-0.25");
        assert_eq!(rows[2][col("thrust_n2")], "20");
    }

    /// An unwritable file is an error naming it, however many rows were still to come.
    #[cfg(target_os = "linux")]
    #[test]
    fn write_error_names_the_file() {
        let path = Path::new("/dev/full");
        let mut rec = Recorder::new(1, 10_000, Some(path), &[], false).unwrap();
        let z = [Vec3::zeros()];
        let r = [skein::reference::RefState::default()];
        for step in 0..10_000 {
            let metrics = Default::default();
            rec.frame(&Frame {
                step,
                t: step as f64,
                mode: 0,
                p: &z,
                v: &z,
                u: &z,
                u_hat: &z,
                r: &r,
                metrics: &metrics,
                extra: &[],
                columns: &[],
            });
        }
        let (_, csv) = rec.finish();
        let e = format!("{:#}", csv.unwrap().wait().unwrap_err());
        assert!(e.starts_with("cannot write /dev/full"), "{e}");
    }

    /// The nearest-neighbour distances through the grid are the brute-force ones, agent by
    /// agent, clustered or spread thin on a shell, from any starting cell; the spread is
    /// ordered and made of the agents' own values.
    #[test]
    fn nearest_distances_equal_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut grid = SpatialGrid::new();
        for case in 0..12 {
            let n = [2, 30, 65, 300, 2500][case % 5];
            let p: Vec<Vec3> = (0..n)
                .map(|_| {
                    let v = Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    );
                    match case % 3 {
                        0 => v * 50.0,
                        1 => v.normalize() * 200.0, // a hollow shell
                        _ => v * if rng.random_bool(0.5) { 0.5 } else { 500.0 }, // a dense core in a sparse cloud
                    }
                })
                .collect();
            let brute: Vec<f64> = (0..n)
                .map(|i| (0..n).filter(|&j| j != i).map(|j| (p[i] - p[j]).norm()).fold(f64::INFINITY, f64::min))
                .collect();
            for cell in [1e-3, 1.0, 40.0] {
                let mut got = Vec::new();
                nearest_distances(&p, cell, &mut grid, &mut got);
                assert_eq!(got.len(), n);
                for i in 0..n {
                    assert!((got[i] - brute[i]).abs() <= 1e-12 * brute[i], "case {case} cell {cell} agent {i}");
                }
                let s = spread(&mut got.clone());
                assert!(s.windows(2).all(|w| w[0] <= w[1]), "{s:?}");
                assert!(s.iter().all(|v| brute.contains(v)));
            }
        }
        let mut got = vec![1.0];
        nearest_distances(&[Vec3::zeros(), Vec3::repeat(f64::NAN)], 1.0, &mut grid, &mut got);
        assert!(got.is_empty(), "one finite agent has no neighbour");
        assert!(spread(&mut got).iter().all(|v| v.is_nan()));
    }

    proptest! {
        #[test]
        fn every_f64_round_trips(bits in any::<u64>()) {
            let x = f64::from_bits(bits);
            let back: f64 = text(x).parse().unwrap();
            if x.is_nan() {
                prop_assert!(back.is_nan());
            } else {
                prop_assert_eq!(back.to_bits(), x.to_bits());
            }
        }
    }
}
