//! # skein — safe formation flight of UAV swarms
//!
//! A library implementation of Wei, Zhang, Song & Guo, *Formation Control for UAVs Considering
//! Safety Constraints Based on Control Barrier Functions with Switched Trajectories and
//! Switching Communication Topologies* (Sensors 2026). The model it implements is
//! `docs/model.md` in the repository, cited throughout as "model §n":
//!
//! - [`graph`]: directed topologies, Laplacians, spanning trees (model §3, Lemma 1);
//! - [`protocol`]: the formation protocol, paper eq. 3 (model §5);
//! - [`agent`]: one agent's controller (protocol, deadlock rule, its own filter) fed by plain
//!   data, the unit the simulator runs N of;
//! - [`plant`]: the vehicle model behind a trait with its own state (model §2);
//! - [`switching`]: switching signals σ(t) and their schedules (model §3);
//! - [`reference`](mod@reference): switched references, shapes and smooth phase changes (model §4);
//! - [`safety`]: barrier kinds, the CBF-QP filter and deadlock resolution (model §7);
//! - [`qp`]: the safety filter's QPs and solvers behind the [`qp::QpSolver`] trait (model §7);
//! - [`sim`]: the fixed-step simulator and its run summary;
//! - [`scenario`]: serde scenario descriptions that build a [`sim::System`];
//! - [`builtin`]: the built-in scenarios: the shipped files, and ones generated in code such as
//!   the scalable `sphere-swap`.
//!
//! The crate does no I/O: scenario types are serde data, and progress is reported through
//! callbacks handed in by the caller.

pub mod agent;
pub mod analysis;
pub mod builtin;
pub mod graph;
pub mod plant;
pub mod protocol;
pub mod qp;
pub mod reference;
pub mod safety;
pub mod scenario;
pub mod sim;
pub mod stability;
pub mod switching;

/// A 3-D vector (m, m/s or m/s² depending on context).
pub type Vec3 = nalgebra::Vector3<f64>;

/// `v` rounded to 1 ns (or 1e-9 of its unit) to drop binary noise, so that 14 689 × 0.01 s
/// reads 146.89 and 2.0100000000000002 reads 2.01; non-finite or huge values pass unchanged.
pub(crate) fn tidy(v: f64) -> f64 {
    if v.is_finite() && v.abs() < 1e12 {
        (v * 1e9).round() / 1e9
    } else {
        v
    }
}

/// The step index k of time `t` (s) on the grid of step `dt` (s): `Some(k)` when t = k·dt to
/// within 1e-9 of max(|t|, 1) s and k ≥ 0 — the one test of "on a step boundary" that
/// validation, switching schedules and the simulator share.
pub fn step_index(t: f64, dt: f64) -> Option<u64> {
    let k = (t / dt).round();
    ((k * dt - t).abs() <= 1e-9 * t.abs().max(1.0) && k >= 0.0).then_some(k as u64)
}

/// Whether `t` (s) lies on the step grid of `dt` (s), negative times included (validation
/// reports those as negative, not as off the grid).
pub(crate) fn on_step_boundary(t: f64, dt: f64) -> bool {
    step_index(t.abs(), dt).is_some()
}

/// Below this many agents per-agent loops (references, neighbour lists, closest pairs) run on one
/// thread: the rayon pool's overhead would exceed the work.
pub(crate) const PAR_MIN_AGENTS: usize = 256;
