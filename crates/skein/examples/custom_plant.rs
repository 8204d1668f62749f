//! A custom plant: the paper's formation flown by vehicles whose acceleration lags the command
//! (a first-order actuator, ȧ = (u − a)/τ), through the same controllers and filter. The filter
//! assumes the double integrator of model §2; the run shows what a lag the model ignores does
//! to the safety distance — measured, not assumed.
//!
//! Between samples this vehicle does not move on the double integrator's parabola (its
//! acceleration relaxes towards the command within the hold), so it keeps
//! `Plant::hold_is_quadratic`'s default, false: its runs are measured at the samples, and
//! their summaries say `measured: samples`.
//!
//! ```sh
//! cargo run -p skein --example custom_plant
//! ```

use skein::plant::{DoubleIntegrator, Plant};
use skein::scenario::Scenario;
use skein::sim::{Measured, NoObserver, RunSummary};
use skein::Vec3;

/// A point mass whose acceleration follows the command through a first-order lag of time
/// constant `tau_s` (s).
struct LaggedPointMass {
    tau_s: f64,
}

/// Its state: position (m), velocity (m/s) and the acceleration it is producing (m/s²).
#[derive(Clone, Copy)]
struct LagState {
    p: Vec3,
    v: Vec3,
    a: Vec3,
}

impl Plant for LaggedPointMass {
    type State = LagState;

    fn initial(&self, p: Vec3, v: Vec3) -> LagState {
        LagState { p, v, a: Vec3::zeros() }
    }
    fn position(&self, s: &LagState) -> Vec3 {
        s.p
    }
    fn velocity(&self, s: &LagState) -> Vec3 {
        s.v
    }

    /// The exact step under a held command u: with d = a₀ − u and E = e^(−dt/τ),
    /// a = u + dE, v = v₀ + u·dt + dτ(1 − E), p = p₀ + v₀dt + ½u·dt² + dτ(dt − τ(1 − E)).
    fn step(&self, s: &mut LagState, u: Vec3, dt: f64) {
        let tau = self.tau_s;
        let e = (-dt / tau).exp();
        let d = s.a - u;
        s.p += s.v * dt + u * (0.5 * dt * dt) + d * (tau * (dt - tau * (1.0 - e)));
        s.v += u * dt + d * (tau * (1.0 - e));
        s.a = u + d * e;
    }

    fn columns(&self) -> &'static [&'static str] {
        &["a_x", "a_y", "a_z"]
    }
    fn values(&self, s: &LagState, out: &mut Vec<f64>) {
        out.extend_from_slice(s.a.as_slice());
    }
}

fn show(what: &str, s: &RunSummary) {
    let window = s.tracking_windows.last().and_then(|w| w.max_error_m).unwrap_or(f64::NAN);
    let measured = if s.measured == Measured::Continuous { "continuous" } else { "samples" };
    println!(
        "  {what:<22} {:>9.4} m {:>11} {:>14.4} m {:>10} {measured:>11}",
        s.min_distance_m, s.violations, window, s.qp.active_steps
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The closed-form step against fine explicit integration of ȧ = (u − a)/τ, v̇ = a, ṗ = v.
    let lag = LaggedPointMass { tau_s: 0.1 };
    let s0 = LagState { p: Vec3::new(1.0, 2.0, 3.0), v: Vec3::new(0.5, -1.0, 0.0), a: Vec3::new(0.0, 1.0, -2.0) };
    let u = Vec3::new(2.0, -1.0, 0.5);
    let mut exact = s0;
    lag.step(&mut exact, u, 0.01);
    let mut fine = s0;
    let h = 0.01 / 100_000.0;
    for _ in 0..100_000 {
        let a = fine.a;
        fine.p += fine.v * h + a * (0.5 * h * h);
        fine.v += a * h;
        fine.a += (u - a) * (h / lag.tau_s);
    }
    let gap = (exact.p - fine.p).norm() + (exact.v - fine.v).norm() + (exact.a - fine.a).norm();
    assert!(gap < 1e-6, "closed-form step is off by {gap:e}");

    let scenario = Scenario::builtin("paper")?;
    println!(
        "{}: min distance, violations, max error in the last window, filter-active steps, how measured",
        scenario.name
    );
    show("double integrator", &scenario.build()?.run(&mut NoObserver));
    for tau_s in [0.05, 0.2] {
        let system = scenario.build_with_plant(LaggedPointMass { tau_s })?;
        let s = system.run(&mut NoObserver);
        // Its motion between samples is not the parabola the metrics solve: samples only.
        assert_eq!(s.measured, Measured::Samples);
        show(&format!("lag τ = {tau_s} s"), &s);
    }
    // The same seam serves the paper's own model: identical to `build()`.
    let same = scenario.build_with_plant(DoubleIntegrator)?.run(&mut NoObserver);
    assert_eq!(same, scenario.build()?.run(&mut NoObserver));
    Ok(())
}
