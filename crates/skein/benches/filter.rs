//! One step of the decentralized safety filter at fixed density, N = 10 … 10000.
//!
//! Run: `cargo bench -p skein --bench filter -- --warm-up-time 1 --measurement-time 5`.
//!
//! The swarm is [`skein::builtin::jittered_swarm`] at 3 m spacing with the sphere-swap filter
//! settings (decentralized, R_sense = 4 m, brake-split shares, γ = 12, the dedicated solver):
//! the same local density for every N, so a step should cost O(N) — compare the per-agent
//! times (`skein bench` prints them). Each iteration is one `SafetyFilter::apply` on the same
//! state (the solvers' warm starts carry over, as in a run).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use skein::builtin::{jittered_swarm, SphereSwap};
use skein::safety::{FilterState, SafetyFilter};
use skein::Vec3;
use std::hint::black_box;

fn decentralized_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("decentralized_step");
    for n in [10usize, 100, 1000, 10000] {
        let settings = SphereSwap::new(n).safety;
        let filter = SafetyFilter::new(settings.clone()).expect("valid settings");
        let mut state = FilterState::new(&settings, n);
        let (p, v, u_hat) = jittered_swarm(n, 3.0, 1);
        let mut out = vec![Vec3::zeros(); n];
        if n >= 10000 {
            group.sample_size(20);
        }
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(filter.apply(&p, &v, black_box(&u_hat), 0.01, &mut state, &mut out)))
        });
    }
    group.finish();
}

criterion_group!(benches, decentralized_step);
criterion_main!(benches);
