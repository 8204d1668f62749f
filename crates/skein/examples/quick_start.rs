//! Quick start: fly the paper's scenario (Wei et al., Sensors 2026, §5) with the CBF-QP safety
//! filter and print the headline numbers of the run.
//!
//! ```sh
//! cargo run -p skein --example quick_start
//! ```

use skein::scenario::Scenario;
use skein::sim::NoObserver;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Five UAVs fly a V, switch at 20 s to a pentagon whose slots make their paths cross, while
    // the topology cycles through three digraphs every 3 s (scenarios/paper.toml).
    let scenario = Scenario::builtin("paper")?;
    // `build` validates the scenario (every problem with its key path) and assembles it.
    let system = scenario.build()?;
    // The filter runs as `safety.enabled` says (on here). The observer sees every step; this
    // one ignores them.
    let summary = system.run(&mut NoObserver);

    println!(
        "{}: {} agents, {} s at dt = {} s, D_s = {} m",
        summary.scenario, summary.agents, summary.duration_s, summary.dt_s, summary.safety_distance_m
    );
    // Over continuous time: the exact minimum over every hold between two samples.
    let [i, j] = summary.min_distance_pair;
    println!(
        "  min distance    {:.4} m between UAVs {i} and {j} at t = {:.4} s (the paper reports 2.03 m)",
        summary.min_distance_m, summary.min_distance_time_s
    );
    println!("  violations      {} steps with a pair closer than D_s", summary.violations);
    println!("  at the samples  {:.4} m", summary.min_distance_sampled_m);
    for w in &summary.tracking_windows {
        // A window with no samples in the horizon has no error to report.
        let err = w.max_error_m.map_or("no samples".to_string(), |e| format!("max {e:.4} m"));
        println!("  tracking error  [{}, {}) s: {err}", w.start_s, w.end_s);
    }
    println!("  final error     {:.4} m", summary.final_tracking_error_m);
    println!(
        "  QP ({})  {} solves, {} steps where the filter changed an input, {} infeasible",
        summary.qp.solver, summary.qp.solves, summary.qp.active_steps, summary.qp.infeasible_steps
    );
    Ok(())
}
