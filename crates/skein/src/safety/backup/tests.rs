//! Tests of the backup barrier against independent facts: a brute-force minimum over τ, finite
//! differences along the exact held-input flow, the backup inputs in random crowds, a crowd
//! flying the backup, and the hold margin sampled densely.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type R = ChaCha8Rng;

fn agent(p: Vec3, v: Vec3, a: f64) -> BackupAgent {
    BackupAgent::new(p, v, a).unwrap()
}

/// The backup path from its definition, written independently of the module:
/// p + vt − ½a v̂ t² with t = min(τ, ‖v‖/a) (at t = T this is the stopping point).
fn bf_path(ag: &BackupAgent, tau: f64) -> Vec3 {
    let (p, v, a) = (ag.p(), ag.v(), ag.a());
    let s = v.norm();
    if s == 0.0 {
        return p;
    }
    let t = tau.min(s / a);
    p + v * t - v * (0.5 * a * t * t / s)
}

/// min over τ ≥ 0 of ‖Δ(τ)‖² by dense sampling of [0, max T] (4000 steps, plus both stop
/// times) and golden-section refinement around every sampled local minimum.
fn brute_min(i: &BackupAgent, j: &BackupAgent) -> f64 {
    let f = |t: f64| (bf_path(i, t) - bf_path(j, t)).norm_squared();
    let (ti, tj) = (i.v().norm() / i.a(), j.v().norm() / j.a());
    let tmax = ti.max(tj);
    if tmax == 0.0 {
        return f(0.0);
    }
    let n = 4000;
    let mut ts: Vec<f64> = (0..=n).map(|k| tmax * k as f64 / n as f64).collect();
    ts.extend([ti, tj, 2.0 * tmax]);
    ts.sort_by(f64::total_cmp);
    let fs: Vec<f64> = ts.iter().map(|&t| f(t)).collect();
    let mut best = fs.iter().copied().fold(f64::INFINITY, f64::min);
    for k in 0..ts.len() {
        let left = if k == 0 { f64::INFINITY } else { fs[k - 1] };
        let right = if k + 1 == ts.len() { f64::INFINITY } else { fs[k + 1] };
        if fs[k] <= left && fs[k] <= right {
            let (mut a, mut b) = (ts[k.saturating_sub(1)], ts[(k + 1).min(ts.len() - 1)]);
            let r = 0.5 * (5f64.sqrt() - 1.0);
            let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
            let (mut fc, mut fd) = (f(c), f(d));
            for _ in 0..120 {
                best = best.min(fc).min(fd);
                if fc < fd {
                    b = d;
                    d = c;
                    fd = fc;
                    c = b - r * (b - a);
                    fc = f(c);
                } else {
                    a = c;
                    c = d;
                    fc = fd;
                    d = a + r * (b - a);
                    fd = f(d);
                }
            }
            best = best.min(fc).min(fd);
        }
    }
    best
}

fn unit(rng: &mut R) -> Vec3 {
    loop {
        let x = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let n = x.norm();
        if n > 0.1 && n <= 1.0 {
            return x / n;
        }
    }
}

fn in_box(rng: &mut R, a: f64) -> Vec3 {
    // A third of the time a vertex of the box, the hardest inputs.
    if rng.random_bool(0.33) {
        let s = |rng: &mut R| if rng.random_bool(0.5) { a } else { -a };
        Vec3::new(s(rng), s(rng), s(rng))
    } else {
        Vec3::new(rng.random_range(-a..=a), rng.random_range(-a..=a), rng.random_range(-a..=a))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Family {
    Generic,
    OneStopped,
    BothStopped,
    Parallel,
    Antiparallel,
    InLine,
    HeadOn,
    HeadOnAxis,
    Lockstep,
    SamePoint,
    SameStopTime,
}

const FAMILIES: [Family; 11] = [
    Family::Generic,
    Family::OneStopped,
    Family::BothStopped,
    Family::Parallel,
    Family::Antiparallel,
    Family::InLine,
    Family::HeadOn,
    Family::HeadOnAxis,
    Family::Lockstep,
    Family::SamePoint,
    Family::SameStopTime,
];

/// A random pair of the family (speeds 0–10 m/s, a 0.5–10 m/s², ‖Δp‖ 0–20 m) and a D (m).
fn random_pair(rng: &mut R, fam: Family) -> (BackupAgent, BackupAgent, f64) {
    let pj = Vec3::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0), rng.random_range(0.0..10.0));
    let e = unit(rng);
    let d = rng.random_range(0.0..20.0);
    let (si, sj) = (rng.random_range(0.0..10.0), rng.random_range(0.0..10.0));
    let (ai, mut aj) = (rng.random_range(0.5..10.0), rng.random_range(0.5..10.0));
    let mut pi = pj + unit(rng) * d;
    let (mut vi, mut vj) = (unit(rng) * si, unit(rng) * sj);
    let k = rng.random_range(0.1..2.0);
    match fam {
        Family::Generic => {}
        Family::OneStopped => vi = Vec3::zeros(),
        Family::BothStopped => (vi, vj) = (Vec3::zeros(), Vec3::zeros()),
        Family::Parallel => vj = vi * k,
        Family::Antiparallel => vj = vi * -k,
        Family::InLine => {
            // Parallel or antiparallel along the line joining them (line astern / head-on).
            pi = pj + e * d;
            vi = e * si * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            vj = vi * if rng.random_bool(0.5) { k } else { -k };
        }
        Family::HeadOn | Family::HeadOnAxis => {
            let e = if fam == Family::HeadOnAxis { Vec3::x() } else { e };
            pi = pj + e * d;
            vi = -e * si;
            vj = e * sj;
        }
        Family::Lockstep => {
            vj = vi;
            aj = ai;
        }
        Family::SamePoint => pi = pj,
        Family::SameStopTime => {
            if si > 0.0 && sj > 0.0 {
                aj = (ai * sj / si).clamp(0.5, 10.0);
                vj = vj.normalize() * (aj * si / ai);
            }
        }
    }
    (agent(pi, vi, ai), agent(pj, vj, aj), rng.random_range(0.5..5.0))
}

/// The magnitude L (m) of the terms of Δ: ‖Δp‖ + both stopping distances + D.
fn length_scale(i: &BackupAgent, j: &BackupAgent, dist: f64) -> f64 {
    let sd = |a: &BackupAgent| a.v().norm_squared() / (2.0 * a.a());
    (i.p() - j.p()).norm() + sd(i) + sd(j) + dist
}

/// h against the brute-force minimum on 550 random states per family (6050 in all): equal to
/// 1e-9·L², and the brute force never below the solver's value by more than rounding.
#[test]
fn h_equals_brute_force_minimum_on_random_states() {
    let mut rng = R::seed_from_u64(1);
    let mut worst = 0.0f64;
    for fam in FAMILIES {
        for case in 0..550 {
            let (i, j, dist) = random_pair(&mut rng, fam);
            let m = BackupBarrier::pair_min(&i, &j, dist);
            let f = m.h + dist * dist;
            let bf = brute_min(&i, &j);
            let l = length_scale(&i, &j, dist);
            let err = (f - bf).abs() / (l * l);
            worst = worst.max(err);
            assert!(err <= 1e-9, "{fam:?} #{case}: min {f} vs brute force {bf} (L = {l})");
            let round = 1e-12 * l * (l + i.p().amax() + j.p().amax());
            assert!(bf >= f - round, "{fam:?} #{case}: brute force found {bf} < {f}");
            // The reported argmin, Δ* and piece are consistent with the paths.
            let d = bf_path(&i, m.tau) - bf_path(&j, m.tau);
            assert!((d - m.delta).norm() <= 1e-12 * (l + i.p().amax() + j.p().amax()), "{fam:?} #{case}");
            let (ti, tj) = (i.stop_time(), j.stop_time());
            assert!(m.tau >= 0.0 && m.tau <= ti.max(tj));
            let piece = match (m.tau < ti, m.tau < tj) {
                (true, true) => Piece::BothBraking,
                (true, false) => Piece::IBraking,
                (false, true) => Piece::JBraking,
                (false, false) => Piece::BothStopped,
            };
            assert_eq!(m.piece, piece);
            assert!(m.h.is_finite() && m.delta.iter().all(|c| c.is_finite()));
        }
    }
    assert!(worst <= 1e-9, "{worst}");
}

/// Sphere obstacles are the pair problem with a fixed agent; check against the brute force.
#[test]
fn sphere_min_equals_brute_force_minimum() {
    let mut rng = R::seed_from_u64(2);
    for case in 0..1500 {
        let (i, _, _) = random_pair(&mut rng, if case % 5 == 0 { Family::OneStopped } else { Family::Generic });
        let centre = i.p() + unit(&mut rng) * rng.random_range(0.0..20.0);
        let r = rng.random_range(0.5..5.0);
        let m = BackupBarrier::sphere_min(&i, centre, r);
        let fixed = agent(centre, Vec3::zeros(), 1.0);
        let bf = brute_min(&i, &fixed);
        let l = length_scale(&i, &fixed, r);
        assert!((m.h + r * r - bf).abs() <= 1e-9 * l * l, "#{case}");
        assert!(bf >= m.h + r * r - 1e-12 * l * (l + i.p().amax() + centre.amax()), "#{case}");
        assert!(matches!(m.piece, Piece::IBraking | Piece::BothStopped), "{:?}", m.piece);
    }
}

/// Independent derivation of ∂p^b/∂v: central differences of the path in each velocity
/// component, on both pieces and near v = 0, match J(τ)x.
#[test]
fn path_jacobian_matches_finite_differences() {
    let mut rng = R::seed_from_u64(3);
    for case in 0..500 {
        let speed = if case % 10 == 0 { rng.random_range(0.0..1e-3) } else { rng.random_range(0.0..10.0) };
        let a = rng.random_range(0.5..10.0);
        let (p, v) = (Vec3::new(1.0, -2.0, 3.0), unit(&mut rng) * speed);
        let ag = agent(p, v, a);
        let t = ag.stop_time();
        // Before, after and far after the stop.
        for tau in [0.0, rng.random_range(0.0..=1.0) * t, t * rng.random_range(1.0..3.0)] {
            let x = unit(&mut rng);
            let e = 1e-6;
            let path = |dv: f64| bf_path(&agent(p, v + x * dv, a), tau);
            let fd = (path(e) - path(-e)) / (2.0 * e);
            let j = ag.path_jacobian_times(tau, x);
            assert!((fd - j).norm() <= 1e-6 * (1.0 + tau), "#{case} τ={tau}: {fd} vs {j}");
        }
    }
    // J → 0 as v → 0 and J = 0 at v = 0.
    let still = agent(Vec3::zeros(), Vec3::zeros(), 2.0);
    assert_eq!(still.path_jacobian_times(1.0, Vec3::x()), Vec3::zeros());
    let slow = agent(Vec3::zeros(), Vec3::new(1e-9, 0.0, 0.0), 2.0);
    assert!(slow.path_jacobian_times(1e-10, Vec3::x()).norm() <= 1e-9);
}

/// The exact double-integrator state after holding `u` for `t` (s; negative runs backwards).
fn flow(ag: &BackupAgent, u: Vec3, t: f64) -> BackupAgent {
    agent(ag.p() + ag.v() * t + u * (0.5 * t * t), ag.v() + u * t, ag.a())
}

/// d/dt h(x(t)) at t = 0 along the exact flow under held (u_i, u_j), by central differences,
/// Richardson-extrapolated,
/// equals 2Δ*ᵀΔv + ∇h·u, which is (bound − γh) − coeff_iᵀu_i − coeff_jᵀu_j; away from argmin
/// switches (no second local minimum within 1e-4·L² of the first).
#[test]
fn row_matches_finite_differences_of_h_along_held_inputs() {
    let bar = BackupBarrier { gamma: 1.7 };
    let mut rng = R::seed_from_u64(4);
    let (mut checked, mut skipped) = (0, 0);
    let mut rows = Vec::new();
    for case in 0..4000 {
        let fam = FAMILIES[case % FAMILIES.len()];
        if matches!(fam, Family::Lockstep | Family::BothStopped | Family::SamePoint) {
            continue; // plateaus and Δ* = 0: ties everywhere; covered elsewhere
        }
        let (i, j, dist) = random_pair(&mut rng, fam);
        let l = length_scale(&i, &j, dist);
        rows.clear();
        let m = bar.pair_rows(&i, &j, dist, &mut rows);
        let near_tie = rows.iter().skip(1).any(|r| {
            let dc = bf_path(&i, r.tau) - bf_path(&j, r.tau);
            dc.norm_squared() - dist * dist - m.h < 1e-7 * (1.0 + l * l)
        });
        if near_tie {
            skipped += 1;
            continue;
        }
        let (ui, uj) = (in_box(&mut rng, i.a()), in_box(&mut rng, j.a()));
        let h = |t: f64| BackupBarrier::pair_min(&flow(&i, ui, t), &flow(&j, uj, t), dist).h;
        // Central differences, Richardson-extrapolated: where an agent is stopped, h is C¹ but
        // not C² (its stopping offset ‖v‖v/2a is odd in t along the flow), so a plain central
        // difference is only O(e) there; 2D(e/2) − D(e) removes that term.
        let central = |e: f64| (h(e) - h(-e)) / (2.0 * e);
        let e = 1e-6;
        let fd = 2.0 * central(0.5 * e) - central(e);
        let row = rows[0];
        let predicted = (row.bound - bar.gamma * m.h) - row.coeff_i.dot(&ui) - row.coeff_j.dot(&uj);
        let drift = 2.0 * m.delta.dot(&(i.v() - j.v()));
        assert!((row.bound - bar.gamma * m.h - drift).abs() <= 1e-12 * l * l, "#{case}");
        let scale = 1.0 + l * ((i.v() - j.v()).norm() + i.a() + j.a());
        assert!((fd - predicted).abs() <= 1e-6 * scale, "{fam:?} #{case}: fd {fd} vs row {predicted} ({m:?})");
        checked += 1;
    }
    assert!(checked > 2500 && skipped < checked / 20, "checked {checked}, skipped {skipped}");
}

/// By (★) the backup's slack in the row of a local minimiser τ_c is exactly γh_c when τ_c > 0
/// and at least γh_c at τ_c = 0: a check of the coefficients and drift against ∂F/∂τ = 0.
#[test]
fn backup_slack_is_gamma_h_at_every_local_minimiser() {
    let bar = BackupBarrier { gamma: 0.8 };
    let mut rng = R::seed_from_u64(5);
    let mut rows = Vec::new();
    for case in 0..3000 {
        let fam = FAMILIES[case % FAMILIES.len()];
        let (i, j, dist) = random_pair(&mut rng, fam);
        let l = length_scale(&i, &j, dist);
        rows.clear();
        bar.pair_rows(&i, &j, dist, &mut rows);
        for r in &rows {
            let hc = (bf_path(&i, r.tau) - bf_path(&j, r.tau)).norm_squared() - dist * dist;
            let slack = r.slack(i.backup_input(), j.backup_input());
            let tol = 1e-9 * (1.0 + l * l);
            if r.tau > 0.0 {
                assert!((slack - bar.gamma * hc).abs() <= tol, "{fam:?} #{case}: slack {slack}, γh {}", bar.gamma * hc);
            } else {
                assert!(slack >= bar.gamma * hc - tol, "{fam:?} #{case}");
            }
        }
    }
}

/// A random crowd of `n` agents with every pair, sphere, floor and ceiling h ≥ 0.
struct Crowd {
    agents: Vec<BackupAgent>,
    dist: f64,
    spheres: Vec<(Vec3, f64)>,
    floor: f64,
    ceiling: f64,
}

fn random_crowd(rng: &mut R, n: usize) -> Crowd {
    let dist = rng.random_range(0.5..2.0);
    let side = 3.0 * dist * (n as f64).cbrt() + 4.0;
    let (floor, ceiling) = (0.0, 2.0 * side);
    let spheres: Vec<(Vec3, f64)> = (0..2)
        .map(|_| {
            let c =
                Vec3::new(rng.random_range(-side..side), rng.random_range(-side..side), rng.random_range(2.0..side));
            (c, rng.random_range(0.5..3.0))
        })
        .collect();
    let mut agents: Vec<BackupAgent> = Vec::with_capacity(n);
    while agents.len() < n {
        let mut cap = 10.0;
        for attempt in 0.. {
            if attempt % 300 == 299 {
                cap *= 0.5;
            }
            let p = Vec3::new(
                rng.random_range(-side..side),
                rng.random_range(-side..side),
                rng.random_range(0.5..1.5 * side),
            );
            let v = if rng.random_bool(0.2) { Vec3::zeros() } else { unit(rng) * rng.random_range(0.0..cap) };
            let c = agent(p, v, rng.random_range(0.5..10.0));
            let ok = agents.iter().all(|o| BackupBarrier::pair_min(&c, o, dist).h >= 0.0)
                && spheres.iter().all(|&(s, r)| BackupBarrier::sphere_min(&c, s, r).h >= 0.0)
                && BackupBarrier::halfspace_min(&c, Vec3::z(), floor).h >= 0.0
                && BackupBarrier::halfspace_min(&c, -Vec3::z(), -ceiling).h >= 0.0;
            if ok {
                agents.push(c);
                break;
            }
        }
    }
    Crowd { agents, dist, spheres, floor, ceiling }
}

/// Joint feasibility: in random crowds of 5–40 agents with every h ≥ 0, the backup inputs meet
/// every pair's rows (all local minimisers), every sphere, floor and ceiling row, and every box.
#[test]
fn backup_inputs_meet_every_row_and_box_in_random_crowds() {
    let bar = BackupBarrier { gamma: 2.0 };
    let mut rng = R::seed_from_u64(6);
    let mut rows = Vec::new();
    let mut single = Vec::new();
    let (mut pair_rows, mut tight) = (0usize, 0usize);
    for trial in 0..24 {
        let n = 5 + (trial * 35) / 23;
        let crowd = random_crowd(&mut rng, n);
        let ub: Vec<Vec3> = crowd.agents.iter().map(|a| a.backup_input()).collect();
        for (k, a) in crowd.agents.iter().enumerate() {
            // Independently: −a v/‖v‖, inside the box.
            let s = a.v().norm();
            let expect = if s > 0.0 { -a.v() * (a.a() / s) } else { Vec3::zeros() };
            assert!((ub[k] - expect).norm() <= 1e-12 * a.a());
            assert!(ub[k].amax() <= a.a() * (1.0 + 1e-15));
            for x in (k + 1)..n {
                let b = &crowd.agents[x];
                rows.clear();
                let m = bar.pair_rows(a, b, crowd.dist, &mut rows);
                assert!(m.h >= 0.0);
                let l = length_scale(a, b, crowd.dist);
                let scale = 1.0 + bar.gamma * l * l + l * (a.v().norm() + b.v().norm());
                for r in &rows {
                    let slack = r.slack(ub[k], ub[x]);
                    assert!(slack >= -1e-9 * scale, "trial {trial}: pair ({k}, {x}) slack {slack}");
                    pair_rows += 1;
                    tight += (r.coeff_i.norm() + r.coeff_j.norm() > 0.0) as usize;
                }
            }
            single.clear();
            for &(c, r) in &crowd.spheres {
                bar.sphere_rows(a, c, r, &mut single);
            }
            single.push(bar.floor_row(a, crowd.floor).1);
            single.push(bar.ceiling_row(a, crowd.ceiling).1);
            let l = length_scale(a, a, 0.0) + crowd.ceiling;
            for r in &single {
                let slack = r.bound - r.coeff.dot(&ub[k]);
                assert!(slack >= -1e-9 * (1.0 + bar.gamma * l * l), "trial {trial}: agent {k} slack {slack}");
            }
        }
    }
    assert!(tight > pair_rows / 4, "too few rows that constrain u: {tight} of {pair_rows}");
}

/// Invariance: a crowd flying the backup with the exact held-input step (the last step stops
/// exactly) never loses more than (a_i + a_j)dt²/8 of √(h + D²) per pair and step — and only in a
/// step where one of them stops; √(h + r²) and the floor/ceiling h likewise; stopped agents stay
/// stopped.
#[test]
fn crowd_flying_the_backup_never_loses_h() {
    let mut rng = R::seed_from_u64(7);
    let dt = 0.01;
    for trial in 0..4 {
        let crowd = random_crowd(&mut rng, 8 + 4 * trial);
        let mut ag = crowd.agents.clone();
        let n = ag.len();
        let clearance = |ag: &[BackupAgent]| -> Vec<f64> {
            let mut out = Vec::new();
            for k in 0..n {
                for x in (k + 1)..n {
                    out.push(BackupBarrier::pair_min(&ag[k], &ag[x], 0.0).h.sqrt());
                }
                for &(c, _) in &crowd.spheres {
                    out.push(BackupBarrier::sphere_min(&ag[k], c, 0.0).h.sqrt());
                }
                out.push(BackupBarrier::halfspace_min(&ag[k], Vec3::z(), crowd.floor).h);
                out.push(BackupBarrier::halfspace_min(&ag[k], -Vec3::z(), -crowd.ceiling).h);
            }
            out
        };
        let mut before = clearance(&ag);
        let steps = (ag.iter().map(|a| a.stop_time()).fold(0.0, f64::max) / dt).ceil() as usize + 20;
        for step in 0..steps {
            // Loss allowed in this step: a_k dt²/8 for each agent in its last (stopping) step.
            let last: Vec<f64> = ag
                .iter()
                .map(|a| {
                    let s = a.v().norm();
                    if s > 0.0 && s <= a.a() * dt {
                        a.a() * dt * dt / 8.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let was_stopped: Vec<bool> = ag.iter().map(|a| a.v() == Vec3::zeros()).collect();
            let next: Vec<BackupAgent> = ag.iter().map(|a| flow(a, a.backup_input_held(dt), dt)).collect();
            for k in 0..n {
                if was_stopped[k] {
                    assert_eq!(next[k], ag[k], "stopped agent {k} moved");
                }
            }
            ag = next;
            let after = clearance(&ag);
            let mut idx = 0;
            for k in 0..n {
                for x in (k + 1)..n {
                    let allow = last[k] + last[x] + 1e-9 * (1.0 + before[idx]);
                    assert!(
                        after[idx] >= before[idx] - allow,
                        "trial {trial} step {step} pair ({k}, {x}): {} → {}",
                        before[idx],
                        after[idx]
                    );
                    idx += 1;
                }
                for _ in 0..crowd.spheres.len() + 2 {
                    let allow = last[k] + 1e-9 * (1.0 + before[idx].abs());
                    assert!(after[idx] >= before[idx] - allow, "trial {trial} step {step} agent {k}");
                    idx += 1;
                }
            }
            before = after;
        }
        for a in &ag {
            assert!(a.v().norm() <= 1e-12, "not stopped: {:?}", a.v());
        }
    }
}

/// The hold margin: pairs with h(D') ≥ 0 stay ≥ D apart over a held step for any inputs in the
/// boxes (vertices included), sampled at 201 instants of the hold; spheres and the floor too.
/// Half of the pairs are put exactly on the boundary h(D') = 0, the tightest state allowed.
#[test]
fn hold_margin_keeps_d_over_the_hold() {
    let mut rng = R::seed_from_u64(8);
    let (mut tested, mut on_boundary) = (0, 0);
    for case in 0..3000 {
        let fam = FAMILIES[case % FAMILIES.len()];
        let (i, j, mut dist) = random_pair(&mut rng, fam);
        let dt = rng.random_range(0.005..0.2);
        let inflation = |dist: f64| hold_distance(&i, &j, dist, dt) - dist;
        if case % 2 == 0 {
            // D such that D' = √(min F): h(D') = 0 up to rounding.
            let d = BackupBarrier::pair_min(&i, &j, 0.0).h.sqrt() - inflation(0.0);
            if d > 0.0 {
                dist = d * (1.0 - 1e-15);
                on_boundary += 1;
            }
        }
        let d2 = hold_distance(&i, &j, dist, dt);
        let expect = dist + (i.v() - j.v()).norm() * dt + 0.5 * 3f64.sqrt() * (i.a() + j.a()) * dt * dt;
        assert!((d2 - expect).abs() <= 1e-12 * d2);
        let ok_pair = BackupBarrier::pair_min(&i, &j, d2).h >= 0.0;
        let centre = j.p();
        let r2 = hold_radius(&i, dist, dt);
        let ok_sphere = BackupBarrier::sphere_min(&i, centre, r2).h >= 0.0;
        let z_min = j.p().z - dist;
        let floor2 = z_min + hold_offset(&i, Vec3::z(), dt);
        let ok_floor = BackupBarrier::halfspace_min(&i, Vec3::z(), floor2).h >= 0.0;
        for _ in 0..20 {
            let (ui, uj) = (in_box(&mut rng, i.a()), in_box(&mut rng, j.a()));
            for k in 0..=200 {
                let t = dt * k as f64 / 200.0;
                let (xi, xj) = (flow(&i, ui, t), flow(&j, uj, t));
                if ok_pair {
                    let d = (xi.p() - xj.p()).norm();
                    assert!(d >= dist - 1e-12 * (1.0 + d), "{fam:?} #{case}: {d} < {dist} at t = {t}");
                }
                if ok_sphere {
                    assert!((xi.p() - centre).norm() >= dist - 1e-12 * (1.0 + dist), "sphere #{case}");
                }
                if ok_floor {
                    assert!(xi.p().z >= z_min - 1e-12 * (1.0 + z_min.abs()), "floor #{case}");
                }
            }
        }
        tested += ok_pair as usize;
    }
    assert!(tested > 1000 && on_boundary > 1000, "{tested}, {on_boundary}");
}

/// The margin is attained: two stopped agents on a diagonal at exactly D', pushed together by
/// opposite box vertices, close by √3(a_i + a_j)dt²/2 and end the hold exactly at D.
#[test]
fn hold_margin_is_tight_for_a_stopped_pair_on_a_diagonal() {
    let (dist, dt, ai, aj) = (2.0, 0.1, 3.0, 5.0);
    let e = Vec3::new(1.0, 1.0, 1.0) / 3f64.sqrt();
    let probe = agent(Vec3::zeros(), Vec3::zeros(), ai);
    let d2 = hold_distance(&probe, &agent(Vec3::zeros(), Vec3::zeros(), aj), dist, dt);
    let (i, j) = (agent(e * d2, Vec3::zeros(), ai), agent(Vec3::zeros(), Vec3::zeros(), aj));
    assert!(BackupBarrier::pair_min(&i, &j, d2).h.abs() < 1e-12);
    let (ui, uj) = (Vec3::new(-ai, -ai, -ai), Vec3::new(aj, aj, aj));
    let end = (flow(&i, ui, dt).p() - flow(&j, uj, dt).p()).norm();
    assert!((end - dist).abs() < 1e-12, "{end}");
}

/// Both agents of a pair must compute the same row for the decentralized split: swapping i and j
/// negates Δ*, swaps the coefficients and leaves h, τ* and the bound bit-for-bit the same.
#[test]
fn pair_is_exactly_mirror_symmetric() {
    let bar = BackupBarrier { gamma: 1.3 };
    let mut rng = R::seed_from_u64(9);
    let (mut ij, mut ji) = (Vec::new(), Vec::new());
    for case in 0..2000 {
        let (i, j, dist) = random_pair(&mut rng, FAMILIES[case % FAMILIES.len()]);
        ij.clear();
        ji.clear();
        let a = bar.pair_rows(&i, &j, dist, &mut ij);
        let b = bar.pair_rows(&j, &i, dist, &mut ji);
        assert_eq!((a.h, a.tau, a.delta), (b.h, b.tau, -b.delta), "#{case}");
        let mirror = match a.piece {
            Piece::IBraking => Piece::JBraking,
            Piece::JBraking => Piece::IBraking,
            p => p,
        };
        assert_eq!(b.piece, mirror);
        assert_eq!(ij.len(), ji.len());
        for (r, s) in ij.iter().zip(&ji) {
            assert_eq!((r.coeff_i, r.coeff_j, r.bound, r.tau), (s.coeff_j, s.coeff_i, s.bound, s.tau), "#{case}");
        }
        assert_eq!(hold_distance(&i, &j, dist, 0.05), hold_distance(&j, &i, dist, 0.05));
    }
}

/// A half-space against a brute force over the path, and its row against finite differences
/// (away from the tie nᵀv = 0); the backup's slack is γh (stopping point) or ≥ γh (τ* = 0).
#[test]
fn halfspace_matches_brute_force_and_finite_differences() {
    let bar = BackupBarrier { gamma: 1.1 };
    let mut rng = R::seed_from_u64(10);
    for case in 0..2000 {
        let (i, _, _) = random_pair(&mut rng, if case % 7 == 0 { Family::OneStopped } else { Family::Generic });
        let n = if case % 3 == 0 {
            unit(&mut rng)
        } else if case % 3 == 1 {
            Vec3::z()
        } else {
            -Vec3::z()
        };
        let c = rng.random_range(-20.0..20.0);
        let (m, row) = bar.halfspace_row(&i, n, c);
        let t = i.stop_time();
        let bf = (0..=2000).map(|k| n.dot(&bf_path(&i, t * k as f64 / 2000.0)) - c).fold(f64::INFINITY, f64::min);
        assert!((m.h - bf).abs() <= 1e-12 * (1.0 + c.abs() + i.p().amax() + t * i.v().norm()), "#{case}");
        let slack = row.bound - row.coeff.dot(&i.backup_input());
        let tol = 1e-12 * (1.0 + i.v().norm() + m.h.abs());
        if m.tau > 0.0 {
            assert!((slack - bar.gamma * m.h).abs() <= tol, "#{case}");
        } else {
            assert!(slack >= bar.gamma * m.h - tol, "#{case}");
        }
        if n.dot(&i.v()).abs() < 1e-3 {
            continue;
        }
        let u = in_box(&mut rng, i.a());
        let h = |t: f64| BackupBarrier::halfspace_min(&flow(&i, u, t), n, c).h;
        let e = 1e-6;
        let fd = (h(e) - h(-e)) / (2.0 * e);
        let predicted = (row.bound - bar.gamma * m.h) - row.coeff.dot(&u);
        assert!((fd - predicted).abs() <= 1e-6 * (1.0 + i.v().norm() + i.a()), "#{case}: {fd} vs {predicted}");
    }
    // Floor and ceiling are the half-spaces e_z·p ≥ z_min and −e_z·p ≥ −z_max.
    let i = agent(Vec3::new(0.0, 0.0, 5.0), Vec3::new(1.0, 0.0, -2.0), 4.0);
    assert_eq!(bar.floor_row(&i, 1.0), bar.halfspace_row(&i, Vec3::z(), 1.0));
    assert_eq!(bar.ceiling_row(&i, 9.0), bar.halfspace_row(&i, -Vec3::z(), -9.0));
    // Descending: the floor's h is the stopping point's height, 5 − 2·√5/8 − 1.
    let (m, _) = bar.floor_row(&i, 1.0);
    assert!((m.h - (4.0 - 2.0 * 5f64.sqrt() / 8.0)).abs() < 1e-14);
    assert_eq!(bar.ceiling_row(&i, 9.0).0, HalfspaceMin { h: 4.0, tau: 0.0 });
}

/// Moving parallel to the plane (the tie nᵀv = 0) the row is the stopping point's, which is the
/// exact condition: it binds a downward input that a τ = 0 row would let through.
#[test]
fn halfspace_tie_uses_the_stopping_point() {
    let bar = BackupBarrier { gamma: 1.0 };
    let i = agent(Vec3::new(0.0, 0.0, 1.0), Vec3::new(3.0, 0.0, 0.0), 2.0);
    let (m, row) = bar.floor_row(&i, 1.0);
    assert_eq!((m.h, m.tau), (0.0, 1.5));
    // coeff = −(s/2a)(n + (nᵀv̂)v̂) = −0.75 e_z: a downward input violates 0.75·u_z ≥ 0.
    assert_eq!(row.coeff, Vec3::new(0.0, 0.0, -0.75));
    assert!(row.bound - row.coeff.dot(&Vec3::new(0.0, 0.0, -1.0)) < 0.0);
    assert!(row.bound - row.coeff.dot(&i.backup_input()) >= 0.0);
}

/// A lockstep pair (same v and a: Δ constant, every τ an argmin) gets the rows at both ends of the
/// plateau; the τ = 0 one has zero coefficients, the τ = T one does not, and u^b meets both.
#[test]
fn lockstep_pair_gets_rows_at_both_ends_of_the_plateau() {
    let bar = BackupBarrier { gamma: 2.0 };
    let v = Vec3::new(4.0, 0.0, 0.0);
    let (i, j) = (agent(Vec3::new(0.0, 3.0, 0.0), v, 2.0), agent(Vec3::zeros(), v, 2.0));
    let mut rows = Vec::new();
    let m = bar.pair_rows(&i, &j, 2.0, &mut rows);
    assert_eq!((m.h, m.tau, m.delta), (5.0, 0.0, Vec3::new(0.0, 3.0, 0.0)));
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0].coeff_i, rows[0].coeff_j), (Vec3::zeros(), Vec3::zeros()));
    assert_eq!(rows[1].tau, 2.0);
    // At τ = T, J = (s/2a)(I + v̂v̂ᵀ) = I + v̂v̂ᵀ for both and Δ* = 3e_y ⊥ v̂, so the row is
    // −6 e_yᵀ(u_i − u_j) ≤ γh.
    assert_eq!((rows[1].coeff_i, rows[1].coeff_j), (Vec3::new(0.0, -6.0, 0.0), Vec3::new(0.0, 6.0, 0.0)));
    for r in &rows {
        assert!(r.slack(i.backup_input(), j.backup_input()) >= bar.gamma * m.h - 1e-12);
    }
}

/// Degenerate states give finite results: both stopped (τ* = 0, zero rows, bound γh), the same
/// point (h = −D², Δ* = 0) and a stopped agent on another's path.
#[test]
fn degenerate_states_are_finite_and_exact() {
    let bar = BackupBarrier { gamma: 2.0 };
    let still = |p: Vec3| agent(p, Vec3::zeros(), 1.0);
    let (m, r) = bar.pair_row(&still(Vec3::new(3.0, 0.0, 0.0)), &still(Vec3::zeros()), 2.0);
    assert_eq!((m.h, m.tau, m.piece), (5.0, 0.0, Piece::BothStopped));
    assert_eq!((r.coeff_i, r.coeff_j, r.bound), (Vec3::zeros(), Vec3::zeros(), 10.0));

    let moving = agent(Vec3::zeros(), Vec3::new(1.0, 2.0, 0.0), 3.0);
    let (m, r) = bar.pair_row(&moving, &still(Vec3::zeros()), 2.0);
    assert_eq!((m.h, m.tau, m.delta), (-4.0, 0.0, Vec3::zeros()));
    assert_eq!((r.coeff_i, r.bound), (Vec3::zeros(), -8.0));

    // Heading straight at a stopped agent 10 m ahead, stopping after 8 m: the minimum is the
    // stopping point, 2 m short (h = 4 − 1 = 3), on the stopped piece at τ* = T = 4 s.
    let i = agent(Vec3::new(-10.0, 0.0, 0.0), Vec3::new(4.0, 0.0, 0.0), 1.0);
    let m = BackupBarrier::pair_min(&i, &still(Vec3::zeros()), 1.0);
    assert_eq!((m.h, m.tau, m.piece), (3.0, 4.0, Piece::BothStopped));
    // Head-on on one axis, each braking at 1 m/s² from 2 m/s, 3 m apart: they would meet at τ = 1.
    let (a, b) = (
        agent(Vec3::new(3.0, 0.0, 0.0), Vec3::new(-2.0, 0.0, 0.0), 1.0),
        agent(Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0), 1.0),
    );
    let m = BackupBarrier::pair_min(&a, &b, 0.5);
    assert!((m.h + 0.25).abs() < 1e-15 && (m.tau - 1.0).abs() < 1e-7, "{m:?}");
}

#[test]
fn an_agent_without_a_box_is_an_error() {
    for a in [f64::INFINITY, 0.0, -1.0, f64::NAN] {
        assert!(matches!(BackupAgent::new(Vec3::zeros(), Vec3::x(), a), Err(BackupError::Bad { name: "a", .. })));
    }
    assert!(BackupAgent::new(Vec3::new(f64::NAN, 0.0, 0.0), Vec3::x(), 1.0).is_err());
    assert!(BackupAgent::new(Vec3::zeros(), Vec3::new(0.0, f64::INFINITY, 0.0), 1.0).is_err());
    assert!(BackupBarrier { gamma: 0.0 }.validate().is_err());
    assert!(BackupBarrier { gamma: 2.0 }.validate().is_ok());
}

/// The split's bounds add up to the pair's, and each agent's backup meets its own half at h ≥ 0.
#[test]
fn split_adds_up_and_admits_the_backup() {
    let bar = BackupBarrier { gamma: 2.0 };
    let mut rng = R::seed_from_u64(11);
    for case in 0..2000 {
        let (i, j, dist) = random_pair(&mut rng, FAMILIES[case % FAMILIES.len()]);
        let (m, row) = bar.pair_row(&i, &j, dist);
        let (ub_i, ub_j) = (i.backup_input(), j.backup_input());
        let share = rng.random_range(0.0..=1.0);
        let (ri, rj) = split(&row, ub_i, ub_j, share);
        let l = length_scale(&i, &j, dist);
        let tol = 1e-12 * (1.0 + l * l);
        assert_eq!((ri.coeff, rj.coeff), (row.coeff_i, row.coeff_j));
        assert!((ri.bound + rj.bound - row.bound).abs() <= tol, "#{case}");
        if m.h >= 0.0 {
            assert!(ri.bound - ri.coeff.dot(&ub_i) >= -tol && rj.bound - rj.coeff.dot(&ub_j) >= -tol, "#{case}");
        }
    }
}
