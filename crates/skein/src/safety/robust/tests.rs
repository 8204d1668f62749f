//! The robust rows against the true condition: sampled worst cases (with an adversary that
//! searches the error balls), the end of the hold under an exactly propagated disturbed state,
//! zero margins giving the plain rows bit for bit, and a closed loop with noise and a
//! disturbance in which the margin is what keeps the true distance above D_s.

use super::*;
use crate::plant::DoubleIntegrator;
use crate::safety::project3::{Outcome, Projector};
use crate::safety::{CbfKind, FilterMode, FilterState, SafetyFilter, SecondOrderCbf};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn unit(rng: &mut ChaCha8Rng) -> Vec3 {
    loop {
        let v = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

/// A point of the ball of radius `r`: on its boundary half the time.
fn in_ball(rng: &mut ChaCha8Rng, r: f64) -> Vec3 {
    let s = if rng.random_bool(0.5) { 1.0 } else { rng.random_range(0.0f64..1.0).cbrt() };
    unit(rng) * (r * s)
}

/// ψ₂ = ḧ + 2γḣ + γ²h of h = ‖Δp‖² − D² at a true state under relative acceleration `a`,
/// with the scale of its terms (for a relative tolerance).
fn psi2(g: f64, dist: f64, dp: Vec3, dv: Vec3, a: Vec3) -> (f64, f64) {
    let terms =
        [2.0 * dv.norm_squared(), 4.0 * g * dp.dot(&dv), g * g * (dp.norm_squared() - dist * dist), 2.0 * dp.dot(&a)];
    (terms.iter().sum(), 1.0 + terms.iter().map(|t| t.abs()).sum::<f64>() + g * g * dist * dist)
}

/// The rows' lower bound on ψ₂ at input Δu: min over rows of bound − coeffᵀΔu.
fn lower(rows: &[CbfRow], du: Vec3) -> f64 {
    rows.iter().map(|r| r.bound - r.coeff.dot(&du)).fold(f64::INFINITY, f64::min)
}

/// The smallest of `f` over blocks x_k in balls of radius `radii[k]`, from each start, by
/// projected normalised-gradient descent (finite differences): an adversary for the errors.
fn adversary<const K: usize>(f: &dyn Fn(&[Vec3; K]) -> f64, radii: [f64; K], starts: &[[Vec3; K]]) -> f64 {
    let mut best = f64::INFINITY;
    let project = |x: &mut [Vec3; K]| {
        for (v, r) in x.iter_mut().zip(radii) {
            let n = v.norm();
            if n > r {
                *v *= r / n;
            }
        }
    };
    for start in starts {
        let mut x = *start;
        project(&mut x);
        let mut fx = f(&x);
        best = best.min(fx);
        for it in 0..40 {
            let step = 0.5 * 0.9f64.powi(it);
            let mut grad = [Vec3::zeros(); K];
            for k in 0..K {
                for c in 0..3 {
                    let h = 1e-6 * (1.0 + radii[k]);
                    let mut y = x;
                    y[k][c] += h;
                    grad[k][c] = (f(&y) - fx) / h;
                }
            }
            let mut y = x;
            for k in 0..K {
                if let Some(d) = grad[k].try_normalize(1e-300) {
                    y[k] -= d * (step * radii[k]);
                }
            }
            project(&mut y);
            let fy = f(&y);
            if fy < fx {
                x = y;
                fx = fy;
                best = best.min(fx);
            }
        }
    }
    best
}

/// A random case: γ, D_s, the pair's error bounds, dt and a measured relative state (at
/// times head-on, or inside the inflated distance).
struct Case {
    g: f64,
    dist: f64,
    e: StateErrors,
    dt: f64,
    rel: Relative,
}

fn case(rng: &mut ChaCha8Rng, k: usize) -> Case {
    let g = rng.random_range(0.3..8.0);
    let dist = rng.random_range(0.5..3.0);
    let pick = |rng: &mut ChaCha8Rng, hi: f64| if rng.random_bool(0.2) { 0.0 } else { rng.random_range(0.0..hi) };
    let e = StateErrors { position_m: pick(rng, 0.6), velocity_mps: pick(rng, 1.0), disturbance_mps2: pick(rng, 4.0) };
    let dt = [0.005, 0.01, 0.05, 0.1][k % 4];
    let n = unit(rng);
    let d = e.position_m + rng.random_range(0.01..3.0 * dist);
    let dv = match k % 3 {
        0 => -n * rng.random_range(0.0..6.0),
        1 => n * rng.random_range(-1.0..1.0) + unit(rng) * rng.random_range(0.0..3.0),
        _ => unit(rng) * rng.random_range(0.0..6.0),
    };
    Case { g, dist, e, dt, rel: Relative { dp: n * d, dv } }
}

/// Inputs to try: arbitrary ones, and the closest point of the rows to a random target (on
/// their boundary, where the rows are tight), when they are feasible.
fn inputs(rng: &mut ChaCha8Rng, rows: &[CbfRow]) -> (Vec<Vec3>, Vec<Vec3>) {
    let any: Vec<Vec3> = (0..3).map(|_| unit(rng) * rng.random_range(0.0..30.0)).collect();
    let mut feasible = Vec::new();
    let mut proj = Projector::default();
    for _ in 0..3 {
        let target = unit(rng) * rng.random_range(0.0..30.0);
        if proj.solve(target, rows, f64::INFINITY) == Outcome::Solved {
            feasible.push(proj.u);
        }
    }
    (any, feasible)
}

/// Error starts for the adversary: aligned with Δp̂, Δv̂ and Δu (either sign), and random.
fn starts<const K: usize>(rng: &mut ChaCha8Rng, rel: &Relative, du: Vec3, radii: [f64; K]) -> Vec<[Vec3; K]> {
    let dirs = [rel.dp, rel.dv, du, -rel.dp, -rel.dv, -du];
    let mut out = Vec::new();
    for d in dirs {
        let d = d.try_normalize(1e-12).unwrap_or(Vec3::x());
        out.push(std::array::from_fn(|k| d * radii[k] * if k % 2 == 0 { 1.0 } else { -1.0 }));
        out.push(std::array::from_fn(|k| d * radii[k]));
    }
    // Worst-looking by hand: e_p along Δu (the coefficient's error), e_v and Δw against Δp.
    let (np, nu) = (rel.dp.try_normalize(1e-12).unwrap_or(Vec3::x()), du.try_normalize(1e-12).unwrap_or(Vec3::y()));
    out.push(std::array::from_fn(|k| [nu, -np, -np, -np][k % 4] * radii[k]));
    out.push(std::array::from_fn(|k| [np, np, -np, -np][k % 4] * radii[k]));
    for _ in 0..3 {
        out.push(std::array::from_fn(|k| in_ball(rng, radii[k])));
    }
    out
}

/// At the sample: for thousands of measured states and inputs, the true ψ₂ over every error
/// in the balls (‖e_p‖ ≤ E_p, ‖e_v‖ ≤ E_v, ‖Δw‖ ≤ D; sampled, aligned and searched by an
/// adversary) is at least the rows' lower bound, and ≥ 0 for inputs that meet the rows.
#[test]
fn sample_rows_imply_the_true_condition_for_every_error_in_the_bounds() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut feasible_checked = 0;
    for k in 0..3000 {
        let c = case(&mut rng, k);
        let cbf = RobustSecondOrderCbf { gamma: c.g, margin: RobustMargin::default() };
        let mut rows = Vec::new();
        cbf.rows_at(&c.rel, c.dist, 0.0, c.e, &mut rows);
        let (any, feasible) = inputs(&mut rng, &rows);
        let radii = [c.e.position_m, c.e.velocity_mps, c.e.disturbance_mps2];
        for (du, must_hold) in any.iter().map(|u| (*u, false)).chain(feasible.iter().map(|u| (*u, true))) {
            let ell = lower(&rows, du);
            let truth = |x: &[Vec3; 3]| psi2(c.g, c.dist, c.rel.dp - x[0], c.rel.dv - x[1], du + x[2]);
            let scale = truth(&[Vec3::zeros(); 3]).1;
            let worst = adversary(&|x| truth(x).0, radii, &starts(&mut rng, &c.rel, du, radii));
            assert!(worst >= ell - 1e-9 * scale, "case {k}: ψ₂ = {worst} below the rows' bound {ell}");
            if must_hold {
                feasible_checked += 1;
                assert!(ell >= -1e-9 * scale, "case {k}: a feasible input's bound {ell}");
                assert!(worst >= -1e-9 * scale, "case {k}: true ψ₂ = {worst} < 0 at a feasible input");
            }
        }
    }
    assert!(feasible_checked > 5000, "{feasible_checked} feasible inputs checked");
}

/// State after `dt` under Δu held and the disturbance w₁ on [0, t₁), w₂ on [t₁, dt], and ψ₂ at
/// dt (its acceleration there Δu + w₂), exactly.
fn psi2_after_hold(c: &Case, dp: Vec3, dv: Vec3, du: Vec3, w1: Vec3, w2: Vec3, t1: f64) -> (f64, f64) {
    let (a1, a2, t2) = (du + w1, du + w2, c.dt - t1);
    let (p1, v1) = (dp + dv * t1 + a1 * (0.5 * t1 * t1), dv + a1 * t1);
    let (p2, v2) = (p1 + v1 * t2 + a2 * (0.5 * t2 * t2), v1 + a2 * t2);
    psi2(c.g, c.dist, p2, v2, a2)
}

/// At the end of the hold: the true ψ₂(dt), the state propagated exactly from the true
/// sample under Δu and a disturbance held over the step (or switching once within it), is
/// at least the end-of-hold rows' lower bound for every error in the bounds; ≥ 0 for inputs
/// that meet those rows.
#[test]
fn end_of_hold_rows_lower_bound_the_true_condition_after_the_hold() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for k in 0..2000 {
        let c = case(&mut rng, k);
        let cbf = RobustSecondOrderCbf { gamma: c.g, margin: RobustMargin::default() };
        let mut rows = Vec::new();
        cbf.rows_at(&c.rel, c.dist, c.dt, c.e, &mut rows);
        let (any, feasible) = inputs(&mut rng, &rows);
        let ed = c.e.disturbance_mps2;
        let radii = [c.e.position_m, c.e.velocity_mps, ed, ed];
        let t1 = if k % 2 == 0 { c.dt } else { rng.random_range(0.0..c.dt) };
        for (du, must_hold) in any.iter().map(|u| (*u, false)).chain(feasible.iter().map(|u| (*u, true))) {
            let ell = lower(&rows, du);
            let truth = |x: &[Vec3; 4]| psi2_after_hold(&c, c.rel.dp - x[0], c.rel.dv - x[1], du, x[2], x[3], t1);
            let scale = truth(&[Vec3::zeros(); 4]).1;
            let worst = adversary(&|x| truth(x).0, radii, &starts(&mut rng, &c.rel, du, radii));
            assert!(worst >= ell - 1e-9 * scale, "case {k}: ψ₂(dt) = {worst} below the rows' bound {ell}");
            if must_hold {
                assert!(worst >= -1e-9 * scale, "case {k}: true ψ₂(dt) = {worst} < 0 at a feasible input");
            }
        }
    }
}

/// Obstacles: the pair rows with one agent's errors (the obstacle fixed) bound the true ψ₂;
/// floor and ceiling: any input meeting the rows keeps the true ψ₂ ≥ 0 over the whole hold
/// for the worst errors along n and the worst disturbance, held or not.
#[test]
fn obstacle_and_halfspace_rows_hold_for_one_agents_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for k in 0..1500 {
        let c = case(&mut rng, k);
        let settings = SafetySettings { gamma: c.g, ..SafetySettings::default() };
        let margin = RobustMargin {
            position_error_m: c.e.position_m / 2.0,
            velocity_error_mps: c.e.velocity_mps / 2.0,
            disturbance_mps2: c.e.disturbance_mps2 / 2.0,
        };
        let cbf = RobustSecondOrderCbf { gamma: c.g, margin };
        let cx = RowContext { settings: &settings, dt: c.dt };
        let centre = unit(&mut rng) * 5.0;
        let me = AgentAt { index: 0, p: centre + c.rel.dp, v: c.rel.dv };
        let mut rows = Vec::new();
        let n0 = cbf.obstacle_rows(&cx, me, centre, c.dist, &mut rows);
        let (sample, hold) = rows.split_at(n0);
        let a = margin.agent();
        let radii = [a.position_m, a.velocity_mps, a.disturbance_mps2, a.disturbance_mps2];
        let (any, _) = inputs(&mut rng, &rows);
        for u in any {
            let at0 = |x: &[Vec3; 4]| psi2(c.g, c.dist, c.rel.dp - x[0], c.rel.dv - x[1], u + x[2]).0;
            let worst = adversary(&at0, radii, &starts(&mut rng, &c.rel, u, radii));
            let scale = psi2(c.g, c.dist, c.rel.dp, c.rel.dv, u).1;
            assert!(worst >= lower(sample, u) - 1e-9 * scale, "obstacle case {k} at the sample");
            let at_dt = |x: &[Vec3; 4]| psi2_after_hold(&c, c.rel.dp - x[0], c.rel.dv - x[1], u, x[2], x[3], c.dt).0;
            let worst = adversary(&at_dt, radii, &starts(&mut rng, &c.rel, u, radii));
            assert!(worst >= lower(hold, u) - 1e-9 * scale, "obstacle case {k} at the end of the hold");
        }
        // A floor at z = 0 (n = ẑ) or a ceiling at z = 0 (n = −ẑ), h measured ≥ 0.
        let n = if k % 2 == 0 { Vec3::z() } else { -Vec3::z() };
        let (h, nv) = (rng.random_range(0.0..3.0), rng.random_range(-5.0..5.0));
        let me = AgentAt { index: 0, p: n * h + unit(&mut rng), v: n * nv + unit(&mut rng) };
        let mut rows = Vec::new();
        cbf.halfspace_rows(&cx, me, n, 0.0, &mut rows);
        // The smallest nᵀu the rows allow (coeff = −n·q).
        let need = rows.iter().map(|r| r.bound / r.coeff.dot(&n)).fold(f64::NEG_INFINITY, f64::max);
        let (g, d) = (c.g, margin.disturbance_mps2);
        // The worst true state: errors β_p, β_v against n; the disturbance −d along n.
        let (h0, nv0) = (n.dot(&me.p) - margin.position_error_m, n.dot(&me.v) - margin.velocity_error_mps);
        for s in 0..=100 {
            let t = c.dt * s as f64 / 100.0;
            let a = need - d;
            let (hz, vz) = (h0 + nv0 * t + 0.5 * a * t * t, nv0 + a * t);
            let psi = a + 2.0 * g * vz + g * g * hz;
            assert!(
                psi >= -1e-9 * (1.0 + g * g * (h0.abs() + nv0.abs() + need.abs())),
                "half-space case {k} τ = {t}: ψ₂ = {psi}"
            );
        }
    }
}

fn bits(rows: &[CbfRow]) -> Vec<[u64; 4]> {
    rows.iter().map(|r| [r.coeff.x.to_bits(), r.coeff.y.to_bits(), r.coeff.z.to_bits(), r.bound.to_bits()]).collect()
}

/// With every margin 0 the robust rows are the ψ₂ rows of the plain second-order barrier at
/// both ends of the hold ([`SecondOrderCbf::row_at`] at τ = 0 and τ = dt), bit for bit — pairs
/// and obstacles — and the floor's rows are the ψ₂-over-the-hold half-space rows
/// ([`crate::safety::cbf::halfspace_rows`]): the construction the robust margin tightens.
#[test]
fn zero_margins_give_the_psi2_rows_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for k in 0..2000 {
        let c = case(&mut rng, k);
        let settings = SafetySettings { gamma: c.g, ..SafetySettings::default() };
        let robust = RobustSecondOrderCbf { gamma: c.g, margin: RobustMargin::default() };
        let plain = SecondOrderCbf { gamma: c.g };
        let psi2_rows = |rel: &Relative| {
            let mut rows = vec![plain.row_at(rel, c.dist, 0.0)];
            if c.dt > 0.0 {
                rows.push(plain.row_at(rel, c.dist, c.dt));
            }
            rows
        };
        let mut a = Vec::new();
        robust.rows(&c.rel, c.dist, 0.0, c.dt, &mut a);
        assert_eq!(bits(&a), bits(&psi2_rows(&c.rel)), "case {k}");
        let cx = RowContext { settings: &settings, dt: c.dt };
        let me = AgentAt { index: 0, p: c.rel.dp, v: c.rel.dv };
        let mut a = Vec::new();
        robust.obstacle_rows(&cx, me, Vec3::zeros(), c.dist, &mut a);
        assert_eq!(bits(&a), bits(&psi2_rows(&c.rel)), "obstacle case {k}");
        let (mut a, mut b) = (Vec::new(), Vec::new());
        robust.halfspace_rows(&cx, me, Vec3::z(), -1.0, &mut a);
        crate::safety::cbf::halfspace_rows(c.g, Vec3::z(), -1.0, me.p, me.v, c.dt, &mut b);
        assert_eq!(bits(&a), bits(&b), "floor case {k}");
    }
}

/// Two agents head-on, plain double integrators stepped exactly, the filter seeing positions
/// and velocities with bounded noise and the plant pushed by a bounded disturbance, for 200
/// seeds: with the robust margin no true distance — at the samples or within the holds —
/// goes below D_s; with the plain barrier some do, so the margin is what keeps them apart.
#[test]
fn closed_loop_head_on_keeps_the_true_distance_with_the_margin_only() {
    let margin = RobustMargin { position_error_m: 0.05, velocity_error_mps: 0.1, disturbance_mps2: 0.5 };
    let dt = 0.01;
    let run = |robust: Option<RobustMargin>, mode: FilterMode, seed: u64| -> (f64, bool) {
        let settings = SafetySettings { robust, mode, ..SafetySettings::default() };
        let ds = settings.safety_distance_m;
        let f = SafetyFilter::new(settings.clone()).unwrap();
        let mut st = FilterState::new(&settings, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let lateral = rng.random_range(-0.3..0.3);
        let mut p = [Vec3::new(-5.0, 0.0, 0.0), Vec3::new(5.0, lateral, 0.0)];
        let mut v = [Vec3::new(2.0, 0.0, 0.0), Vec3::new(-2.0, 0.0, 0.0)];
        let mut min_d = f64::INFINITY;
        let mut infeasible = false;
        for _ in 0..600 {
            let (ph, vh): (Vec<Vec3>, Vec<Vec3>) = (0..2)
                .map(|i| {
                    (
                        p[i] + in_ball(&mut rng, margin.position_error_m),
                        v[i] + in_ball(&mut rng, margin.velocity_error_mps),
                    )
                })
                .unzip();
            // A nominal input that pushes them together, and a disturbance mostly doing so too.
            let towards = (p[1] - p[0]).normalize();
            let uh = vec![towards * 1.0, -towards * 1.0];
            let mut u = vec![Vec3::zeros(); 2];
            infeasible |= f.apply(&ph, &vh, &uh, dt, &mut st, &mut u).infeasible;
            let w: Vec<Vec3> = [towards, -towards]
                .iter()
                .map(|t| {
                    let w = *t * rng.random_range(0.0..1.0) + unit(&mut rng) * 0.3;
                    w * (margin.disturbance_mps2 / w.norm().max(1.0))
                })
                .collect();
            for s in 1..=10 {
                let tau = dt * s as f64 / 10.0;
                let at = |i: usize| p[i] + v[i] * tau + (u[i] + w[i]) * (0.5 * tau * tau);
                min_d = min_d.min((at(0) - at(1)).norm());
            }
            for i in 0..2 {
                DoubleIntegrator::advance(&mut p[i], &mut v[i], u[i] + w[i], dt);
            }
        }
        (min_d - ds, infeasible)
    };
    let (mut worst_robust, mut plain_below, mut closest) = (f64::INFINITY, 0, f64::INFINITY);
    for seed in 0..200 {
        let mode = if seed % 4 == 3 { FilterMode::Decentralized } else { FilterMode::Centralized };
        let (gap, infeasible) = run(Some(margin), mode, seed);
        assert!(!infeasible, "seed {seed}: the robust QP was infeasible");
        assert!(gap >= -1e-9, "seed {seed} {mode:?}: the true distance went {} m below D_s with the margin", -gap);
        worst_robust = worst_robust.min(gap);
        let (gap, _) = run(None, mode, seed);
        plain_below += (gap < -1e-6) as usize;
        closest = closest.min(gap);
    }
    // Pressed together at rest, the worst-case disturbance term 2D(‖Δp̂‖ + E_p) must be met by
    // γ²h, so the pair rests beyond D' = D_s + E_p (here about 0.5 m beyond D_s).
    eprintln!("robust: closest {worst_robust} m above D_s; plain: {plain_below} of 200 below, closest {closest}");
    assert!(worst_robust < 0.75, "the margin should still let them come close: {worst_robust} m above D_s");
    assert!(plain_below > 20, "without the margin only {plain_below} of 200 seeds went below D_s (closest {closest})");
}

/// The settings: each bound must be finite and ≥ 0, keyed `safety.robust.…`, and the margin
/// needs the second-order barrier.
#[test]
fn robust_settings_are_validated_with_their_keys() {
    let with = |m: RobustMargin| SafetySettings { robust: Some(m), ..SafetySettings::default() };
    let ok = RobustMargin { position_error_m: 0.1, velocity_error_mps: 0.0, disturbance_mps2: 1.0 };
    assert!(with(ok).validate().is_ok());
    for (m, key) in [
        (RobustMargin { position_error_m: -0.1, ..ok }, "safety.robust.position_error_m"),
        (RobustMargin { velocity_error_mps: f64::NAN, ..ok }, "safety.robust.velocity_error_mps"),
        (RobustMargin { disturbance_mps2: f64::INFINITY, ..ok }, "safety.robust.disturbance_mps2"),
    ] {
        let e = with(m).validate().unwrap_err();
        assert_eq!(e.key(), key, "{e}");
    }
    for cbf in [CbfKind::Braking, CbfKind::Backup] {
        let s = SafetySettings { cbf, accel_max: Some(3.0), ..with(ok) };
        let e = s.validate().unwrap_err();
        assert_eq!(e.key(), "safety.robust");
        assert!(
            e.to_string().starts_with("safety.robust: the robust margin applies to the second-order barrier"),
            "{e}"
        );
    }
    // The robust barrier is chosen only with the margin set.
    assert!(
        SafetySettings::default().barrier().h(&Relative { dp: Vec3::x() * 3.0, dv: Vec3::zeros() }, 2.0, 0.0) == 5.0
    );
    let h = with(ok).barrier().h(&Relative { dp: Vec3::x() * 3.0, dv: Vec3::zeros() }, 2.0, 0.0);
    assert!((h - (2.8f64 * 2.8 - 4.0)).abs() < 1e-12, "{h}");
}
