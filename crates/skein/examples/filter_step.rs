//! One step of the decentralized safety filter on a crowd, driven from code: N agents (default
//! 1000) at the density of sphere-swap's crossing (`builtin::jittered_swarm`: each senses about
//! a dozen others and some rows bind), with sphere-swap's filter settings.
//!
//! ```sh
//! cargo run --release -p skein --example filter_step -- 1000
//! ```
//!
//! It is also the instruction-count guard's case `filter-step/1000` (bench/instructions.py):
//! callgrind counts only [`measured_step`], one step after three warm-up steps have built the
//! neighbour lists and the warm starts, with `RAYON_NUM_THREADS=1`.

use skein::builtin::{jittered_swarm, SphereSwap};
use skein::safety::{FilterState, FilterStep, SafetyFilter};
use skein::Vec3;

/// The step the guard counts: the filter's answer for every agent, in `out` (m/s²).
#[inline(never)]
fn measured_step(
    filter: &SafetyFilter,
    (p, v, u_hat): (&[Vec3], &[Vec3], &[Vec3]),
    st: &mut FilterState,
    out: &mut [Vec3],
) -> FilterStep {
    filter.apply(p, v, u_hat, 0.01, st, out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n = match std::env::args().nth(1) {
        None => 1000,
        Some(a) => a.parse().map_err(|_| format!("expected a number of agents, found `{a}`"))?,
    };
    let settings = SphereSwap::new(n).safety;
    let filter = SafetyFilter::new(settings.clone())?;
    let mut st = FilterState::new(&settings, n);
    let (p, v, u_hat) = jittered_swarm(n, 3.0, 1);
    let mut out = vec![Vec3::zeros(); n];
    for _ in 0..3 {
        filter.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
    }
    // Inside the pool, so that the counted call and the work it spreads run on one thread
    // (callgrind counts a function's instructions on the thread that called it).
    let pool = rayon::ThreadPoolBuilder::new().build()?;
    let step = pool.install(|| measured_step(&filter, (&p, &v, &u_hat), &mut st, &mut out));
    let modified = out.iter().zip(&u_hat).filter(|(a, b)| (*a - *b).norm() > 1e-9).count();
    println!("{n} agents: {} QP solves, {modified} inputs changed, infeasible: {}", step.solves, step.infeasible);
    Ok(())
}
