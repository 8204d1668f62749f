//! A custom [`Observer`]: watch a run step by step. This one records the closest pair's distance
//! at every step and counts, per agent, the recorded steps at which the safety filter changed
//! that agent's input; it prints the closest distance per second as a text sparkline.
//!
//! ```sh
//! cargo run -p skein --example observer
//! ```

use skein::scenario::Scenario;
use skein::sim::{Frame, Observer, SampleMetrics};

/// What this observer keeps.
struct Watch {
    /// Bucket width (s).
    bucket_s: f64,
    /// Per bucket, the smallest closest-pair distance seen in it (m).
    closest: Vec<f64>,
    /// Per agent, recorded steps at which u_i ≠ û_i.
    modified: Vec<u64>,
    /// Recorded steps at which some input was changed.
    active_frames: u64,
}

impl Watch {
    /// Buckets of `bucket_s` (s) over a run of `duration_s` (s).
    fn new(duration_s: f64, bucket_s: f64) -> Self {
        let buckets = ((duration_s / bucket_s).ceil() as usize).max(1);
        Self { bucket_s, closest: vec![f64::INFINITY; buckets], modified: Vec::new(), active_frames: 0 }
    }
}

impl Observer for Watch {
    // Called for every recorded sample (every `simulation.record_every` steps).
    fn frame(&mut self, frame: &Frame<'_>) {
        if self.modified.is_empty() {
            self.modified = vec![0; frame.u.len()];
        }
        let mut any = false;
        for (i, (u, u_hat)) in frame.u.iter().zip(frame.u_hat).enumerate() {
            // The filter returns û itself where û is already safe: any difference is the filter's.
            if u != u_hat {
                self.modified[i] += 1;
                any = true;
            }
        }
        self.active_frames += u64::from(any);
    }

    // Called at every step, recorded or not, so no closest approach is missed: each step's
    // closest approach is over its hold, between samples too.
    fn metrics(&mut self, _step: u64, t: f64, metrics: &SampleMetrics) {
        let Some((d, _, _)) = metrics.closest else { return };
        // The last sample, at the horizon itself, belongs to the last bucket.
        let k = ((t / self.bucket_s) as usize).min(self.closest.len() - 1);
        self.closest[k] = self.closest[k].min(d);
    }
}

/// One character per value, from ▁ at `lo` to █ at `hi`.
fn sparkline(values: &[f64], lo: f64, hi: f64) -> String {
    const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    values
        .iter()
        .map(|v| {
            let x = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
            BARS[(x * 7.0).round() as usize]
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The paper's scenario to 30 s: the V, and the crossing into the pentagon from 20 s.
    let scenario = Scenario::builtin("paper")?.with_duration(30.0);
    let d_s = scenario.safety.safety_distance_m;
    let system = scenario.build()?;

    let mut watch = Watch::new(scenario.simulation.duration_s, 1.0);
    let summary = system.run(&mut watch);

    let hi = watch.closest.iter().copied().fold(d_s, f64::max);
    println!("closest pair per second, ▁ = D_s = {d_s} m … █ = {hi:.2} m:");
    println!("  {}", sparkline(&watch.closest, d_s, hi));
    let ticks: String = (0..watch.closest.len()).map(|k| if k % 10 == 0 { '|' } else { ' ' }).collect();
    println!("  {ticks}  (| every 10 s from 0)");
    println!("seconds with the closest pair within 0.1 m of D_s:");
    for (k, d) in watch.closest.iter().enumerate().filter(|(_, d)| **d < d_s + 0.1) {
        println!("  [{k:>2}, {:>2}) s: {d:.4} m", k + 1);
    }

    println!("steps at which the filter changed an agent's input:");
    for (i, m) in watch.modified.iter().enumerate() {
        println!("  UAV {}: {m}", i + 1);
    }
    // Every step is recorded here (record_every = 1), so the count matches the run's own.
    println!(
        "steps with some input changed: {} counted, {} in the summary; min distance {:.4} m, {} violations",
        watch.active_frames, summary.qp.active_steps, summary.min_distance_m, summary.violations
    );
    Ok(())
}
