//! A scenario written in Rust instead of TOML: six UAVs in a row fly north, then re-form into
//! a hexagon whose slots make their paths cross. It flies twice, with the CBF-QP safety filter
//! and without, to show what the filter buys.
//!
//! ```sh
//! cargo run -p skein --example in_code
//! ```

use skein::protocol::Gains;
use skein::reference::{Shape, Transition};
use skein::safety::{DeadlockSettings, SafetySettings};
use skein::scenario::{AgentSpec, CentreKind, CentreSpec, Dwell, PhaseSpec, Scenario, SwitchingSpec, TopologySpec};
use skein::sim::{NoObserver, SimSettings};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n = 6;
    // In a row along x, 3 m apart, at rest 2 m up (agents are numbered from 1 in scenarios).
    let agents: Vec<AgentSpec> = (0..n).map(|i| AgentSpec::at([3.0 * i as f64, 0.0, 2.0])).collect();

    // The formation centre moves north at 0.5 m/s from the middle of the row.
    let centre = CentreSpec {
        kind: Some(CentreKind::Line),
        start: Some([7.5, 0.0, 2.0]),
        velocity: Some([0.0, 0.5, 0.0]),
        ..CentreSpec::default()
    };
    let phases = vec![
        // Hold the row (spacing 3 m along x, as the agents start).
        PhaseSpec {
            start_s: 0.0,
            centre: centre.clone(),
            shape: Shape::Line { spacing: 3.0, direction: [1.0, 0.0, 0.0] },
            transition: Transition::Hard,
        },
        // At 5 s, blend over 4 s into a hexagon of radius 4 m. Agent 1, the westmost, takes the
        // eastmost slot (angle 0): paths cross in the middle.
        PhaseSpec {
            start_s: 5.0,
            centre,
            shape: Shape::Polygon { radius: 4.0, phase_deg: 0.0 },
            transition: Transition::Smooth { duration_s: 4.0 },
        },
    ];

    let scenario = Scenario {
        name: "row-to-hexagon".into(),
        description: "six UAVs re-form from a row into a hexagon, paths crossing".into(),
        gains: Gains::PAPER,
        agents,
        // Two digraphs, each with a directed spanning tree, switched every 2 s.
        topologies: vec![
            TopologySpec::Ring { name: "ring".into(), weight: 1.0, bidirectional: false },
            TopologySpec::Star { name: "star".into(), centre: 1, weight: 1.0 },
        ],
        switching: Some(SwitchingSpec::Periodic {
            cycle: vec!["ring".into(), "star".into()],
            dwell_s: Dwell::One(2.0),
        }),
        phases,
        // Model §8's filter (second-order CBF, γ = 2, D_s = 2 m) plus skein's deadlock rule (off
        // by default), which unpicks symmetric encounters a plain CBF-QP can hold for ever.
        safety: SafetySettings { deadlock: DeadlockSettings::on(), ..SafetySettings::default() },
        simulation: SimSettings {
            dt_s: 0.01,
            duration_s: 25.0,
            record_every: 1,
            // The largest tracking error once the hexagon has settled: the filter holds agents
            // back in the crossing for several seconds after the blend ends at 9 s.
            windows: vec![[20.0, 25.0]],
            seed: 0,
        },
        disturbances: None,
        links: None,
        dropouts: Vec::new(),
    };

    // Validation returns every problem with its key path; warnings do not stop a run.
    let validation = scenario.validate();
    for w in validation.warnings() {
        println!("warning: {w}");
    }
    println!("{}: {} agents, {} s", scenario.name, scenario.agent_count(), scenario.simulation.duration_s);
    println!("  filter   min distance   violations   max error [20, 25) s   active steps   deadlock events");
    for cbf in [true, false] {
        // The same scenario with the filter on, then off.
        let mut variant = scenario.clone();
        variant.safety.enabled = cbf;
        let s = variant.build()?.run(&mut NoObserver);
        let window = s.tracking_windows[0].max_error_m.unwrap_or(f64::NAN);
        println!(
            "  {:<6}   {:>10.4} m   {:>10}   {:>18.4} m   {:>12}   {:>15}",
            if cbf { "CBF-QP" } else { "off" },
            s.min_distance_m,
            s.violations,
            window,
            s.qp.active_steps,
            s.deadlock_events
        );
    }
    Ok(())
}
