//! Filter-QP solvers on realistic instances: the dedicated dual active-set solver against Clarabel.
//!
//! Run: `cargo bench -p skein --bench qp -- --warm-up-time 1 --measurement-time 3`.
//!
//! - `five_agents_{1,2,3}_binding/*`: the centralized filter of 5 agents (15 variables), one
//!   second-order CBF row −2Δpᵀ(u_i − u_j) ≤ b per pair (10 rows) from random positions, with
//!   1, 2 or 3 rows binding at the optimum;
//!   the dedicated solver warm (the steady state of a filter running at a fixed rate: the
//!   previous step's active set), cold (warm start off) and Clarabel.
//! - `decentralized/*`: one agent's 3-variable QP with 12 neighbour rows and an acceleration box.
//! - `centralized_100/*`: 100 agents (300 variables), rows to the 3 nearest agents on a line.

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skein::qp::{ClarabelSolver, DualActiveSetSolver, FilterQp, QpSolution, QpSolver, QpStatus};
use std::hint::black_box;

/// Builds a 5-agent instance: a few rows are made violated at û, the rest satisfied with
/// margin. Returns the first one whose solution has exactly `binding` binding rows.
fn five_agents(seed: u64, binding: usize) -> FilterQp {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    loop {
        let pos: Vec<[f64; 3]> = (0..5)
            .map(|_| [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(0.0..3.0)])
            .collect();
        let uhat: Vec<f64> = (0..15).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut qp = FilterQp::new(uhat.clone());
        let violated = rng.random_range(1..=3);
        let mut k = 0;
        for i in 0..5 {
            for j in i + 1..5 {
                let dp: Vec<f64> = (0..3).map(|a| pos[i][a] - pos[j][a]).collect();
                let entries: Vec<(usize, f64)> =
                    (0..3).flat_map(|a| [(3 * i + a, -2.0 * dp[a]), (3 * j + a, 2.0 * dp[a])]).collect();
                let gu: f64 = entries.iter().map(|&(c, v)| v * uhat[c]).sum();
                let margin = if k < violated { -rng.random_range(0.5..3.0) } else { rng.random_range(0.5..10.0) };
                qp.rows.push_row(entries);
                qp.rhs.push(gu + margin);
                k += 1;
            }
        }
        let mut sol = QpSolution::default();
        if DualActiveSetSolver::new().solve(&qp, &mut sol) == QpStatus::Solved
            && sol.active_rows(1e-9).count() == binding
        {
            return qp;
        }
    }
}

fn decentralized(seed: u64) -> FilterQp {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut qp = FilterQp::new(vec![2.5, -1.0, 0.8]);
    qp.lower = vec![-3.0; 3];
    qp.upper = vec![3.0; 3];
    for _ in 0..12 {
        let dp: Vec<f64> = (0..3).map(|_| rng.random_range(-4.0..4.0)).collect();
        let entries: Vec<(usize, f64)> = (0..3).map(|a| (a, -dp[a])).collect();
        let gu: f64 = entries.iter().map(|&(c, v)| v * qp.target[c]).sum();
        qp.rows.push_row(entries);
        qp.rhs.push(gu + rng.random_range(-1.0..4.0));
    }
    qp
}

fn centralized(seed: u64, agents: usize) -> FilterQp {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 3 * agents;
    let mut qp = FilterQp::new((0..n).map(|_| rng.random_range(-3.0..3.0)).collect());
    qp.lower = vec![-4.0; n];
    qp.upper = vec![4.0; n];
    let pos: Vec<[f64; 3]> =
        (0..agents).map(|i| [i as f64 * 1.5 + rng.random_range(-0.3..0.3), rng.random_range(-1.0..1.0), 0.0]).collect();
    for i in 0..agents {
        for j in i + 1..(i + 4).min(agents) {
            let dp: Vec<f64> = (0..3).map(|a| pos[i][a] - pos[j][a]).collect();
            let d2: f64 = dp.iter().map(|v| v * v).sum();
            qp.rows.push_row((0..3).flat_map(|a| [(3 * i + a, -2.0 * dp[a]), (3 * j + a, 2.0 * dp[a])]));
            qp.rhs.push(d2 - 1.0);
        }
    }
    qp
}

fn describe(name: &str, qp: &FilterQp) {
    let mut sol = QpSolution::default();
    let status = DualActiveSetSolver::new().solve(qp, &mut sol);
    let mut oracle = QpSolution::default();
    ClarabelSolver::default().solve(qp, &mut oracle);
    let dx = sol.x.iter().zip(&oracle.x).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
    eprintln!(
        "{name}: {} vars, {} rows, {status:?}, {} binding rows + {} bounds, {} steps (Clarabel {} iterations), \
         |x - x_clarabel| = {dx:.1e}",
        qp.vars(),
        qp.rows.len(),
        sol.active_rows(1e-9).count(),
        sol.lower_mult.iter().chain(&sol.upper_mult).filter(|m| **m > 1e-9).count(),
        sol.iterations,
        oracle.iterations,
    );
}

fn bench_group(c: &mut Criterion, group: &str, qp: &FilterQp) {
    describe(group, qp);
    let mut g = c.benchmark_group(group);
    let mut sol = QpSolution::default();
    let mut warm = DualActiveSetSolver::new();
    g.bench_function("dual_active_set_warm", |b| b.iter(|| warm.solve(black_box(qp), &mut sol)));
    let mut cold = DualActiveSetSolver::new();
    cold.warm_start = false;
    g.bench_function("dual_active_set_cold", |b| b.iter(|| cold.solve(black_box(qp), &mut sol)));
    let mut clarabel = ClarabelSolver::default();
    g.bench_function("clarabel", |b| b.iter(|| clarabel.solve(black_box(qp), &mut sol)));
    g.finish();
}

fn benches(c: &mut Criterion) {
    for binding in 1..=3 {
        bench_group(c, &format!("five_agents_{binding}_binding"), &five_agents(2026, binding));
    }
    bench_group(c, "decentralized", &decentralized(5));
    bench_group(c, "centralized_100", &centralized(3, 100));
}

criterion_group!(qp_benches, benches);
criterion_main!(qp_benches);
