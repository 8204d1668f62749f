//! The run observer of the CLI: streams `trajectory.csv`, keeps decimated data for the figures,
//! and drives the progress bar.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use skein::sim::{Frame, Observer};
use skein::Vec3;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// Largest agent count for which per-agent figures are drawn.
pub const PLOT_MAX_AGENTS: usize = 50;
/// Samples kept for figures (decimated evenly).
const PLOT_SAMPLES: u64 = 2500;

/// Data the figures need, decimated.
#[derive(Default)]
pub struct PlotData {
    /// Times (s).
    pub t: Vec<f64>,
    /// Active topology (0-based).
    pub mode: Vec<usize>,
    /// Positions per sample (m).
    pub p: Vec<Vec<Vec3>>,
    /// Reference positions per sample (m).
    pub r: Vec<Vec<Vec3>>,
}

/// Records a run.
pub struct Recorder {
    csv: Option<csv::Writer<BufWriter<File>>>,
    csv_error: Option<anyhow::Error>,
    plot_every: u64,
    keep_agents: bool,
    /// What the figures draw.
    pub plot: PlotData,
    bar: Option<ProgressBar>,
    row: Vec<String>,
}

impl Recorder {
    /// A recorder for `agents` agents over `steps` steps; writes `csv_path` when given.
    pub fn new(agents: usize, steps: u64, csv_path: Option<&Path>, progress: bool) -> Result<Self> {
        let csv = match csv_path {
            Some(path) => {
                let f = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
                let mut w = csv::Writer::from_writer(BufWriter::new(f));
                let mut header = vec!["t_s".to_string(), "topology".to_string()];
                for i in 1..=agents {
                    for q in ["p", "v", "u", "uhat", "r"] {
                        for ax in ["x", "y", "z"] {
                            header.push(format!("{q}{i}_{ax}"));
                        }
                    }
                }
                w.write_record(&header)?;
                Some(w)
            }
            None => None,
        };
        let bar = progress.then(|| {
            let b = ProgressBar::new(steps);
            b.set_style(
                ProgressStyle::with_template("{spinner} {bar:40} {pos}/{len} steps  {elapsed_precise} eta {eta}")
                    .expect("static template"),
            );
            b
        });
        Ok(Self {
            csv,
            csv_error: None,
            plot_every: (steps / PLOT_SAMPLES).max(1),
            keep_agents: agents <= PLOT_MAX_AGENTS,
            plot: PlotData::default(),
            bar,
            row: Vec::new(),
        })
    }

    /// Flushes the CSV and reports any write error that happened during the run.
    pub fn finish(mut self) -> Result<PlotData> {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        if let Some(e) = self.csv_error.take() {
            return Err(e);
        }
        if let Some(mut w) = self.csv.take() {
            w.flush().context("cannot write trajectory.csv")?;
        }
        Ok(self.plot)
    }
}

impl Observer for Recorder {
    fn frame(&mut self, f: &Frame<'_>) {
        if let Some(w) = self.csv.as_mut().filter(|_| self.csv_error.is_none()) {
            self.row.clear();
            self.row.push(format!("{}", f.t));
            self.row.push(format!("{}", f.mode + 1));
            for i in 0..f.p.len() {
                for q in [f.p[i], f.v[i], f.u[i], f.u_hat[i], f.r[i].p] {
                    for c in q.iter() {
                        self.row.push(format!("{c}"));
                    }
                }
            }
            if let Err(e) = w.write_record(&self.row) {
                self.csv_error = Some(anyhow::Error::new(e).context("cannot write trajectory.csv"));
            }
        }
        if f.step % self.plot_every == 0 {
            self.plot.t.push(f.t);
            self.plot.mode.push(f.mode);
            if self.keep_agents {
                self.plot.p.push(f.p.to_vec());
                self.plot.r.push(f.r.iter().map(|r| r.p).collect());
            }
        }
    }

    fn progress(&mut self, step: u64, _total: u64) {
        if let Some(b) = &self.bar {
            b.set_position(step);
        }
    }
}
