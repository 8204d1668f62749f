use super::pairs::second_order_rows;
use super::relaxation::solve_with_relaxation;
use super::*;
use crate::qp::QpStatus;

fn filter(settings: SafetySettings) -> (SafetyFilter, FilterState) {
    let st = FilterState::new(&settings, 2);
    (SafetyFilter::new(settings).unwrap(), st)
}

/// A solver that calls every QP infeasible, as the dedicated solver can in a crowd of
/// nearly parallel rows.
struct CallsEverythingInfeasible;

impl QpSolver for CallsEverythingInfeasible {
    fn name(&self) -> &'static str {
        "pessimist"
    }
    fn solve(&mut self, _: &FilterQp, _: &mut QpSolution) -> QpStatus {
        QpStatus::Infeasible
    }
}

/// An `Infeasible` verdict counts only when the oracle agrees: a feasible QP is solved (to
/// the closed-form projection onto x₀ ≤ 1), an infeasible one (x₀ ≤ 1 and x₀ ≥ 2) is
/// counted and relaxed.
#[test]
fn infeasible_verdict_is_confirmed_by_the_oracle() {
    let mut qp = FilterQp::new(vec![3.0, 0.0, 0.0]);
    qp.rows.push_row([(0, 1.0)]);
    qp.rhs.push(1.0);
    let (mut sol, mut report) = (QpSolution::default(), FilterStep::default());
    solve_with_relaxation(
        &mut CallsEverythingInfeasible,
        SolverChoice::DualActiveSet,
        &mut qp,
        &mut sol,
        1e6,
        &mut report,
    );
    assert!(!report.infeasible && !report.failed, "{report:?}");
    assert!((sol.x[0] - 1.0).abs() < 1e-7 && sol.x[1].abs() < 1e-7, "{:?}", sol.x);
    qp.rows.push_row([(0, -1.0)]);
    qp.rhs.push(-2.0);
    let (mut sol, mut report) = (QpSolution::default(), FilterStep::default());
    solve_with_relaxation(
        &mut CallsEverythingInfeasible,
        SolverChoice::DualActiveSet,
        &mut qp,
        &mut sol,
        1e6,
        &mut report,
    );
    assert!(report.infeasible && report.max_slack > 0.0, "{report:?}");
}

/// Two agents flying at each other: the filter must change the inputs so that the sampled
/// distance never drops below D_s, and h(x⁺) ≥ 0 after every filtered step.
#[test]
fn head_on_pair_never_goes_below_safety_distance() {
    for mode in [FilterMode::Centralized, FilterMode::Decentralized] {
        let settings = SafetySettings { mode, ..SafetySettings::default() };
        let (f, mut st) = filter(settings);
        let mut p = vec![Vec3::new(-5.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0)];
        let mut v = vec![Vec3::new(2.0, 0.0, 0.0), Vec3::new(-2.0, 0.0, 0.0)];
        let dt = 0.01;
        let mut min_d = f64::INFINITY;
        for _ in 0..1000 {
            // A nominal input that pushes them together.
            let uh = vec![Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
            let mut u = vec![Vec3::zeros(); 2];
            let r = f.apply(&p, &v, &uh, dt, &mut st, &mut u);
            assert!(!r.infeasible);
            for i in 0..2 {
                crate::plant::DoubleIntegrator::advance(&mut p[i], &mut v[i], u[i], dt);
            }
            min_d = min_d.min((p[0] - p[1]).norm());
        }
        assert!(min_d >= 2.0 - 1e-9, "{mode:?}: {min_d}");
        assert!(min_d < 2.2, "{mode:?}: the filter should let them come close: {min_d}");
    }
}

/// With an acceleration box too small to brake, the QP is infeasible: the step is counted,
/// relaxed, and the box still holds.
#[test]
fn infeasible_step_is_reported_and_box_holds() {
    let settings = SafetySettings { accel_max: Some(0.1), ..SafetySettings::default() };
    let (f, mut st) = filter(settings);
    let p = vec![Vec3::new(-1.2, 0.0, 0.0), Vec3::new(1.2, 0.0, 0.0)];
    let v = vec![Vec3::new(3.0, 0.0, 0.0), Vec3::new(-3.0, 0.0, 0.0)];
    let uh = vec![Vec3::zeros(); 2];
    let mut u = vec![Vec3::zeros(); 2];
    let r = f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
    assert!(r.infeasible && r.max_slack > 0.0);
    assert!(u.iter().all(|a| a.amax() <= 0.1 + 1e-7), "{u:?}");
    // It brakes as hard as allowed, apart.
    assert!(u[0].x < -0.099 && u[1].x > 0.099);
}

#[test]
fn floor_and_obstacle_rows_keep_agent_out() {
    let settings = SafetySettings {
        altitude_min_m: Some(0.5),
        obstacles: vec![Obstacle { centre: [3.0, 0.0, 2.0], radius: 1.0 }],
        ..SafetySettings::default()
    };
    let mut st = FilterState::new(&settings, 1);
    let f = SafetyFilter::new(settings).unwrap();
    let mut p = vec![Vec3::new(0.0, 0.0, 2.0)];
    let mut v = vec![Vec3::new(1.0, 0.0, -1.0)];
    let (mut zmin, mut dmin) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..800 {
        let uh = vec![Vec3::new(0.5, 0.0, -0.5)];
        let mut u = vec![Vec3::zeros()];
        f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
        crate::plant::DoubleIntegrator::advance(&mut p[0], &mut v[0], u[0], 0.01);
        zmin = zmin.min(p[0].z);
        dmin = dmin.min((p[0] - Vec3::new(3.0, 0.0, 2.0)).norm());
    }
    assert!(zmin >= 0.5 - 1e-9, "{zmin}");
    assert!(dmin >= 1.0 - 1e-9, "{dmin}");
}

/// The sensing-speed cap at coarse steps (model §7.5): two agents each no faster than the cap
/// at two samples, apart by more than R at the first, are at the second — wherever the pair
/// crossed into the range inside the hold — in the safe set ψ₁ = ḣ + γ_h·h ≥ 0 if sensed, and
/// beyond D_s throughout the hold. Searched with the most aggressive held inputs: the speed ball
/// at the end of the hold pushed along random directions, for every dt up to 0.1 s.
#[test]
fn the_sensing_speed_cap_covers_a_pair_first_sensed_inside_a_hold() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
    let mut checked = 0;
    for case in 0..40000 {
        let dt = [0.01, 0.05, 0.1][case % 3];
        let (ds, gamma) = (rng.random_range(0.5..3.0), rng.random_range(0.3..30.0));
        let range = ds * rng.random_range(1.05..6.0);
        let s =
            SafetySettings { gamma, safety_distance_m: ds, sensing_range_m: Some(range), ..SafetySettings::default() };
        let Some(cap) = s.sensing_speed_cap(dt) else { continue };
        let gh = s.hold_rate(dt);
        let r3 = |rng: &mut rand_chacha::ChaCha8Rng| {
            Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
        };
        let ball = |x: Vec3| x.try_normalize(1e-12).unwrap_or(Vec3::x());
        // At the first sample: just outside the range, both at (up to) the cap, closing.
        let dir = ball(r3(&mut rng));
        let pj = Vec3::zeros();
        let pi = pj + dir * range * (1.0 + 1e-9);
        let vi = ball(-dir + r3(&mut rng) * 0.3) * cap * rng.random_range(0.9..1.0);
        let vj = ball(dir + r3(&mut rng) * 0.3) * cap * rng.random_range(0.9..1.0);
        // Any velocities at the next sample within the cap: the end of the hold v + u·dt.
        let (wi, wj) = (ball(-dir + r3(&mut rng) * 0.5) * cap, ball(dir + r3(&mut rng) * 0.5) * cap);
        let (ui, uj) = ((wi - vi) / dt, (wj - vj) / dt);
        let (dp, dv, da) = (pi - pj, vi - vj, ui - uj);
        let mut closest = f64::INFINITY;
        for k in 0..=400 {
            let t = dt * k as f64 / 400.0;
            closest = closest.min((dp + dv * t + da * (0.5 * t * t)).norm());
        }
        assert!(closest > ds, "case {case}: {closest} within D_s = {ds} inside the hold (dt {dt})");
        let (p1, v1) = (dp + dv * dt + da * (0.5 * dt * dt), wi - wj);
        if p1.norm() <= range {
            checked += 1;
            let psi = 2.0 * p1.dot(&v1) + gh * (p1.norm_squared() - ds * ds);
            assert!(
                psi >= -1e-9 * (1.0 + gh * range * range),
                "case {case}: first sensed outside the safe set, ψ₁ = {psi} (dt {dt}, cap {cap})"
            );
        }
    }
    assert!(checked > 10000, "only {checked} pairs entered the range");
}

#[test]
fn settings_are_validated() {
    let bad = SafetySettings { gamma: -1.0, ..SafetySettings::default() };
    assert!(bad.validate().is_err());
    let braking = SafetySettings { cbf: CbfKind::Braking, ..SafetySettings::default() };
    assert!(braking.validate().is_err());
    let ok = SafetySettings { cbf: CbfKind::Braking, accel_max: Some(3.0), ..SafetySettings::default() };
    assert!(ok.validate().is_ok());
}

mod decentralized {
    use super::*;
    use crate::builtin::{jittered_swarm, SphereSwap};
    use crate::plant::DoubleIntegrator;
    use rand::{Rng, SeedableRng};

    fn bits(u: &[Vec3]) -> Vec<[u64; 3]> {
        u.iter().map(|x| [x.x.to_bits(), x.y.to_bits(), x.z.to_bits()]).collect()
    }

    /// Runs `steps` filtered steps from a jittered swarm and returns every step's inputs.
    fn trajectory(settings: &SafetySettings, n: usize, search: NeighbourSearch, steps: usize) -> Vec<Vec<Vec3>> {
        let f = SafetyFilter::new(settings.clone()).unwrap();
        let mut st = FilterState::new(settings, n);
        st.neighbours.search = search;
        let (mut p, mut v, u_hat) = jittered_swarm(n, 2.5, 3);
        let mut out = vec![Vec3::zeros(); n];
        let mut all = Vec::new();
        for _ in 0..steps {
            f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
            for i in 0..n {
                DoubleIntegrator::advance(&mut p[i], &mut v[i], out[i], 0.01);
            }
            all.push(out.clone());
        }
        all
    }

    /// The kernel, warm-started step to step from each agent's last active set, against
    /// Clarabel on every agent's QP along a crowded trajectory: the same inputs to the
    /// interior-point method's accuracy, and the warm starts really taken.
    #[test]
    fn warm_started_kernel_matches_clarabel_along_a_trajectory() {
        let settings = SphereSwap::new(60).safety;
        let oracle_settings = SafetySettings { solver: SolverChoice::Clarabel, ..settings.clone() };
        let (f, g) =
            (SafetyFilter::new(settings.clone()).unwrap(), SafetyFilter::new(oracle_settings.clone()).unwrap());
        let n = 60;
        let (mut sf, mut sg) = (FilterState::new(&settings, n), FilterState::new(&oracle_settings, n));
        let (mut p, mut v, u_hat) = jittered_swarm(n, 2.3, 11);
        let (mut a, mut b) = (vec![Vec3::zeros(); n], vec![Vec3::zeros(); n]);
        let mut modified = 0;
        for _ in 0..40 {
            f.apply(&p, &v, &u_hat, 0.01, &mut sf, &mut a);
            g.apply(&p, &v, &u_hat, 0.01, &mut sg, &mut b);
            for i in 0..n {
                let scale = 1.0 + b[i].norm();
                assert!((a[i] - b[i]).norm() <= 1e-6 * scale, "agent {i}: {} vs {}", a[i], b[i]);
                modified += ((a[i] - u_hat[i]).norm() > 1e-6) as usize;
                DoubleIntegrator::advance(&mut p[i], &mut v[i], a[i], 0.01);
            }
        }
        let warm = sf.agents.iter().filter(|x| x.has_warm_start()).count();
        assert!(modified > 200 && warm > 5, "{modified} modified inputs, {warm} agents with a warm start");
    }

    /// The closest pair found while reading the candidates is the lists' own, which is the
    /// brute-force one: along a jittered swarm's trajectory, and on an exact lattice where
    /// every nearest pair ties.
    #[test]
    fn closest_listed_pair_is_the_brute_force_one() {
        let settings = SphereSwap::new(300).safety;
        let f = SafetyFilter::new(settings.clone()).unwrap();
        let n = 300;
        let mut st = FilterState::new(&settings, n);
        let (mut p, mut v, u_hat) = jittered_swarm(n, 2.4, 7);
        let mut out = vec![Vec3::zeros(); n];
        let check = |p: &[Vec3], st: &mut FilterState, what: &str| {
            let found = st.neighbours.closest_listed().expect("the filter used the lists");
            assert_eq!(found, st.neighbours.lists_mut().closest_pair(p), "{what}");
            assert_eq!(found, crate::sim::min_pair_distance(p).filter(|c| c.0 <= 4.0), "{what}");
            assert_eq!(st.neighbours.closest_listed(), None, "taken once");
        };
        for step in 0..30 {
            f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
            check(&p, &mut st, &format!("step {step}"));
            for i in 0..n {
                DoubleIntegrator::advance(&mut p[i], &mut v[i], out[i], 0.01);
            }
        }
        let lattice: Vec<Vec3> =
            (0..n).map(|i| Vec3::new((i % 7) as f64, (i / 7 % 7) as f64, (i / 49) as f64) * 2.5).collect();
        let still = vec![Vec3::zeros(); n];
        f.apply(&lattice, &still, &u_hat, 0.01, &mut st, &mut out);
        check(&lattice, &mut st, "lattice");
    }

    #[test]
    fn fused_second_order_rows_match_the_barrier_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..2000 {
            let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
            let rel = Relative { dp: r3(6.0), dv: r3(4.0) };
            let mut rng2 = rand_chacha::ChaCha8Rng::seed_from_u64(rel.dp.x.to_bits());
            let (g, dist, dt) =
                (rng2.random_range(0.1..12.0), rng2.random_range(0.5..3.0), rng2.random_range(0.0..0.1));
            let (mut want, mut got) = (Vec::new(), Vec::new());
            SecondOrderCbf { gamma: g }.rows(&rel, dist, 0.0, dt, &mut want);
            second_order_rows(g, dist, &rel, dt, &mut got);
            assert_eq!(want.len(), got.len());
            for (a, b) in want.iter().zip(&got) {
                assert_eq!(a.bound.to_bits(), b.bound.to_bits());
                assert_eq!(bits(&[a.coeff]), bits(&[b.coeff]));
            }
        }
    }

    /// The same inputs, bit for bit, on 1, 2 and 4 threads.
    #[test]
    fn results_are_identical_for_any_thread_count() {
        let settings = SphereSwap::new(400).safety;
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| trajectory(&settings, 400, NeighbourSearch::Grid, 6))
        };
        let one: Vec<_> = run(1).iter().map(|u| bits(u)).collect();
        for t in [2, 4] {
            let other: Vec<_> = run(t).iter().map(|u| bits(u)).collect();
            assert!(one == other, "{t} threads differ from 1");
        }
    }

    /// With a finite range the grid finds exactly the brute-force neighbours in the same
    /// order, so the inputs are bit-identical, for both share rules.
    #[test]
    fn grid_and_brute_force_give_identical_inputs() {
        for rule in [ShareRule::Brake, ShareRule::Fixed] {
            let settings = SafetySettings { share_rule: rule, ..SphereSwap::new(300).safety };
            let grid = trajectory(&settings, 300, NeighbourSearch::Grid, 5);
            let brute = trajectory(&settings, 300, NeighbourSearch::BruteForce, 5);
            assert!(grid.iter().zip(&brute).all(|(a, b)| bits(a) == bits(b)), "{rule:?}");
            // The filter really acted.
            let (_, _, u_hat) = jittered_swarm(300, 2.5, 3);
            assert!(grid[0].iter().zip(&u_hat).any(|(a, b)| (a - b).norm() > 1e-3));
        }
    }

    /// With an unlimited range the grid skips far pairs only when no skipped row could bind;
    /// the answer is the optimum of the full QP (an agent whose check fails is re-solved
    /// against everyone, and counted).
    #[test]
    fn unlimited_range_grid_is_exact() {
        let settings = SafetySettings { sensing_range_m: None, ..SphereSwap::new(1000).safety };
        let n = 1000;
        let f = SafetyFilter::new(settings.clone()).unwrap();
        let (p, mut v, u_hat) = jittered_swarm(n, 2.5, 8);
        // Two neighbours closing fast: their braking inputs dwarf every nominal input, so
        // the a-priori radius is too small for them and their checks must fail.
        let axis = (p[1] - p[0]).normalize();
        v[0] = axis * 6.0;
        v[1] = -axis * 6.0;
        let mut outs = Vec::new();
        let mut fallbacks = 0;
        for search in [NeighbourSearch::Grid, NeighbourSearch::BruteForce] {
            let mut st = FilterState::new(&settings, n);
            st.neighbours.search = search;
            let mut out = vec![Vec3::zeros(); n];
            f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
            fallbacks += st.neighbours.far_field_fallbacks;
            outs.push(out);
        }
        assert!(fallbacks >= 1, "the oversized input should force a fall-back");
        for (a, b) in outs[0].iter().zip(&outs[1]) {
            assert!((a - b).norm() <= 1e-9 * (1.0 + b.norm()), "{a} vs {b}");
        }
    }

    /// The far-field bound is sound: rows of pairs beyond a cleared radius hold for any input
    /// within the stated norm.
    #[test]
    fn far_field_bound_is_sound() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for rule in [ShareRule::Fixed, ShareRule::Brake] {
            // An uneven split: the pair's smaller share is what the bound may count on.
            let settings =
                SafetySettings { sensing_range_m: None, share_rule: rule, share: 0.7, ..SafetySettings::default() };
            let f = SafetyFilter::new(settings.clone()).unwrap();
            for _ in 0..300 {
                let (a, w, dt) = (rng.random_range(0.0..20.0), rng.random_range(0.0..10.0), 0.01);
                let r = f.far_field_radius(a, w, dt);
                assert!(r.is_finite());
                let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.3).normalize();
                let d = r * rng.random_range(1.0..3.0);
                let mut unit = || {
                    Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                        .normalize()
                };
                let (di, dj) = (unit(), unit());
                let share = rng.random_range(0.0..1.0);
                let total = rng.random_range(0.0..w);
                let (vi, vj) = (di * (share * total), dj * ((1.0 - share) * total));
                let u = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.2).normalize() * a;
                let rel = Relative { dp: dir * d, dv: vi - vj };
                let mut rows = Vec::new();
                second_order_rows(settings.gamma, settings.safety_distance_m, &rel, dt, &mut rows);
                for (k, row) in rows.iter().enumerate() {
                    let mine = match rule {
                        ShareRule::Fixed => settings.share.min(1.0 - settings.share) * row.bound,
                        ShareRule::Brake => {
                            let (fi, fj) = (vi * (-2.0 * settings.gamma), vj * (-2.0 * settings.gamma));
                            let slack = row.bound - row.coeff.dot(&(fi - fj));
                            row.coeff.dot(&fi) + 0.5 * if k > 0 { slack.max(0.0) } else { slack }
                        }
                    };
                    assert!(row.coeff.dot(&u) <= mine, "{rule:?} d={d} r={r} a={a} w={w}");
                }
            }
        }
    }

    /// Agent i's and agent j's parts of every row of their pair, as each agent's own QP
    /// builds them, add up to the pair's whole bound — for fixed shares of any ρ (the lower
    /// index takes ρ, the other 1 − ρ) and both barrier kinds; for the brake split exactly, or
    /// at least the bound where the pair is in its safe set and a row the fallbacks miss by a
    /// rounding error is relaxed.
    #[test]
    fn two_agents_shares_of_a_pair_add_up_to_its_bound() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let dt = 0.01;
        for case in 0..400 {
            let (cbf, accel_max) =
                if case % 2 == 0 { (CbfKind::SecondOrder, None) } else { (CbfKind::Braking, Some(4.0)) };
            let share_rule = if case % 4 < 2 { ShareRule::Fixed } else { ShareRule::Brake };
            let settings = SafetySettings {
                mode: FilterMode::Decentralized,
                cbf,
                accel_max,
                share_rule,
                share: rng.random_range(0.05..0.95),
                gamma: rng.random_range(0.5..8.0),
                ..SafetySettings::default()
            };
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
            let (i, j) = (3usize, 8usize);
            let mut p = vec![Vec3::zeros(); 10];
            let mut v = vec![Vec3::zeros(); 10];
            let (dir, vi, vj) = (r3(1.0), r3(3.0), r3(3.0));
            p[j] = dir.normalize() * rng.random_range(2.5..6.0);
            v[i] = vi;
            v[j] = vj;
            let part = |me: usize, other: usize| {
                let share = AgentShare {
                    rule: share_rule,
                    i: me,
                    share: settings.share,
                    drift: 0.0,
                    fi: v[me] * (-2.0 * settings.gamma),
                    passive: &[],
                };
                let (mut rows, mut row_j) = (Vec::new(), Vec::new());
                let sensed = [Sensed { index: other, p: p[other], v: v[other] }];
                let mut unmet = 0.0;
                let cx = RowContext { settings: &settings, dt };
                let mut out = AgentRows { rows: &mut rows, row_j: &mut row_j, unmet: &mut unmet };
                let me_at = AgentAt { index: me, p: p[me], v: v[me] };
                f.barrier().agent_pair_rows(&cx, me_at, Vec3::zeros(), &sensed, &share, &mut out);
                assert!(row_j.iter().all(|&x| x as usize == other));
                rows
            };
            let (mine, theirs) = (part(i, j), part(j, i));
            let mut whole = Vec::new();
            let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
            f.barrier().rows(
                &rel,
                settings.safety_distance_m,
                RowContext { settings: &settings, dt }.braking_accel(),
                dt,
                &mut whole,
            );
            assert_eq!((mine.len(), theirs.len()), (whole.len(), whole.len()), "case {case}");
            for (k, w) in whole.iter().enumerate() {
                // j's row is on u_j, with the coefficient of −u_j in the pair's row.
                assert!((mine[k].coeff - w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case}");
                assert!((theirs[k].coeff + w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case}");
                let sum = mine[k].bound + theirs[k].bound;
                let tol = 1e-9 * (1.0 + w.bound.abs());
                if share_rule == ShareRule::Brake && k > 0 {
                    assert!(sum >= w.bound - tol, "case {case} row {k}: {sum} < {}", w.bound);
                } else {
                    assert!((sum - w.bound).abs() <= tol, "case {case} row {k}: {sum} vs {}", w.bound);
                }
            }
        }
    }

    /// The pair's second-order rows written out here from model §7.1, independently of the
    /// filter's code: the paper's row at the sample, then the hold rows 1..3 (each lifted by
    /// max(0, −ψ₁) outside the safe set).
    fn model_rows(g: f64, ds: f64, dt: f64, dp: Vec3, dv: Vec3) -> Vec<CbfRow> {
        let gh = g.min(0.35 / dt);
        let (pv, vv, h) = (dp.dot(&dv), dv.norm_squared(), dp.norm_squared() - ds * ds);
        let mut rows = vec![CbfRow { coeff: dp * -2.0, bound: 2.0 * vv + 4.0 * g * pv + g * g * h }];
        let (t, x) = (dt, gh * dt);
        let lift = f64::max(0.0, -(2.0 * pv + gh * h));
        for (a, b, e) in [
            (2.0 * t / 3.0, 0.0, 2.0 + 2.0 * x / 3.0),
            (4.0 * t / 3.0 + gh * t * t / 3.0, t * t, 2.0 + 4.0 * x / 3.0),
            (2.0 * t + gh * t * t, 3.0 * t * t + gh * t * t * t, 2.0 + 2.0 * x),
        ] {
            rows.push(CbfRow { coeff: -(dp * a + dv * b), bound: a * vv + e * pv + gh * h + lift });
        }
        rows
    }

    /// The brake split, as each agent's own QP builds it (the production `agent_pair_rows`),
    /// against the pair's rows of [`model_rows`]: the two agents' parts add up to every row of
    /// the pair (hold row 1 left out only where the sample row implies it), and each agent's
    /// fallback −2γ_h·v meets its own parts, from random states of the pair's safe set at any γ
    /// and dt. Then a dense crowd closing in from every side, inside the safe set, needs no
    /// relaxation with the brake split (equal shares do).
    #[test]
    fn brake_split_sums_to_the_pair_bound_and_stays_feasible() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(29);
        for case in 0..4000 {
            let (g, dt, ds): (f64, f64, f64) =
                (rng.random_range(0.1..40.0), rng.random_range(0.001..0.15), rng.random_range(0.5..3.0));
            let gh = g.min(0.35 / dt);
            let settings = SafetySettings {
                mode: FilterMode::Decentralized,
                share_rule: ShareRule::Brake,
                gamma: g,
                safety_distance_m: ds,
                ..SafetySettings::default()
            };
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
            let (pi, vi, mut vj) = (r3(3.0), r3(4.0), r3(4.0));
            let dir = r3(1.0).normalize();
            let pj = pi + dir * ds * (1.0 + [0.0, 1e-7, 0.05, 1.0][case % 4]);
            // Into the safe set: no closing faster than ψ₁ = 0 allows.
            let (dp, dv) = (pi - pj, vi - vj);
            let psi = 2.0 * dp.dot(&dv) + gh * (dp.norm_squared() - ds * ds);
            if psi < 0.0 {
                vj += dp * (psi / (2.0 * dp.norm_squared()));
            }
            let (p, v) = ([pi, pj], [vi, vj]);
            let part = |me: usize| {
                let other = 1 - me;
                let share = AgentShare {
                    rule: ShareRule::Brake,
                    i: me,
                    share: 0.5,
                    drift: 0.0,
                    fi: v[me] * (-2.0 * gh),
                    passive: &[],
                };
                let (mut rows, mut row_j) = (Vec::new(), Vec::new());
                let sensed = [Sensed { index: other, p: p[other], v: v[other] }];
                let mut unmet = 0.0;
                let cx = RowContext { settings: &settings, dt };
                let mut out = AgentRows { rows: &mut rows, row_j: &mut row_j, unmet: &mut unmet };
                f.barrier().agent_pair_rows(
                    &cx,
                    AgentAt { index: me, p: p[me], v: v[me] },
                    Vec3::zeros(),
                    &sensed,
                    &share,
                    &mut out,
                );
                rows
            };
            let (mine, theirs) = (part(0), part(1));
            let mut whole = model_rows(g, ds, dt, p[0] - p[1], v[0] - v[1]);
            if mine.len() == 3 {
                // Hold row 1 left out: the sample row must imply it (same direction −Δp).
                let (r0, r1) = (whole[0], whole[1]);
                let (lhs, rhs) = (2.0 * r1.bound, (2.0 * dt / 3.0) * r0.bound);
                assert!(lhs - rhs >= -1e-12 * (1.0 + lhs.abs() + rhs.abs()), "case {case}: {lhs} < {rhs}");
                whole.remove(1);
            }
            assert_eq!((mine.len(), theirs.len()), (whole.len(), whole.len()), "case {case}");
            for (k, w) in whole.iter().enumerate() {
                let scale = 1e-9 * (1.0 + w.bound.abs() + w.coeff.norm() * (v[0].norm() + v[1].norm()) * gh);
                assert!((mine[k].coeff - w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case} row {k}");
                assert!((theirs[k].coeff + w.coeff).norm() <= 1e-12 * (1.0 + w.coeff.norm()), "case {case} row {k}");
                let sum = mine[k].bound + theirs[k].bound;
                assert!((sum - w.bound).abs() <= scale, "case {case} row {k}: {sum} vs {}", w.bound);
                for (half, me) in [(&mine[k], 0), (&theirs[k], 1)] {
                    let fallback = v[me] * (-2.0 * gh);
                    assert!(
                        half.coeff.dot(&fallback) <= half.bound + scale,
                        "case {case} row {k}: agent {me}'s fallback"
                    );
                }
            }
        }
        let n = 343;
        // A 7×7×7 lattice 2.1 m apart (every pair outside D_s = 2 m), with jittered speeds.
        let (_, v0, _) = jittered_swarm(n, 2.1, 21);
        let p: Vec<Vec3> =
            (0..n).map(|k| Vec3::new((k % 7) as f64, ((k / 7) % 7) as f64, (k / 49) as f64) * 2.1).collect();
        // Everyone rushes towards the middle, as fast as the safe set allows every pair.
        let mid = p.iter().sum::<Vec3>() / n as f64;
        let settings = SphereSwap::new(n).safety;
        let gh = settings.hold_rate(0.01);
        let mut v: Vec<Vec3> = p.iter().zip(&v0).map(|(q, w)| (mid - q).normalize() * 3.0 + w).collect();
        let outside = |v: &[Vec3]| {
            (0..n).any(|i| {
                (i + 1..n).any(|j| {
                    let (dp, dv) = (p[i] - p[j], v[i] - v[j]);
                    dp.norm() < 2.0 || 2.0 * dp.dot(&dv) + gh * (dp.norm_squared() - 4.0) < 0.0
                })
            })
        };
        for _ in 0..200 {
            if !outside(&v) {
                break;
            }
            v.iter_mut().for_each(|x| *x *= 0.9);
        }
        assert!(!outside(&v), "the crowd starts in every pair's safe set");
        assert!(v.iter().map(|x| x.norm()).fold(0.0, f64::max) > 0.3, "the crowd still closes in");
        let u_hat: Vec<Vec3> = p.iter().map(|q| (mid - q) * 20.0).collect();
        let mut infeasible = Vec::new();
        for rule in [ShareRule::Brake, ShareRule::Fixed] {
            let settings = SafetySettings { share_rule: rule, ..settings.clone() };
            let f = SafetyFilter::new(settings.clone()).unwrap();
            let mut st = FilterState::new(&settings, n);
            let mut out = vec![Vec3::zeros(); n];
            let r = f.apply(&p, &v, &u_hat, 0.01, &mut st, &mut out);
            infeasible.push(r.infeasible);
        }
        assert_eq!(infeasible, vec![false, true], "brake split feasible, equal shares not");
    }
}
