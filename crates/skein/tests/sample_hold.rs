//! The filter enforces the CBF at sample instants; the sampled trajectory must still never go
//! below D_s (model §7, sample-and-hold robustness in `safety::cbf`).

use proptest::prelude::*;
use skein::plant::DoubleIntegrator;
use skein::safety::{CbfKind, FilterState, SafetyFilter, SafetySettings};
use skein::Vec3;

fn v3(a: [f64; 3]) -> Vec3 {
    Vec3::from(a)
}

/// Runs `steps` filtered steps of agents pushed at each other by constant nominal inputs and
/// returns the smallest sampled pairwise distance.
fn min_sampled_distance(
    settings: SafetySettings,
    p0: Vec<Vec3>,
    v0: Vec<Vec3>,
    u_hat: Vec<Vec3>,
    dt: f64,
    steps: usize,
) -> (f64, u64) {
    let n = p0.len();
    let mut st = FilterState::new(&settings, n);
    let f = SafetyFilter::new(settings).unwrap();
    let (mut p, mut v) = (p0, v0);
    let mut u = vec![Vec3::zeros(); n];
    let mut min_d = f64::INFINITY;
    let mut infeasible = 0;
    for _ in 0..steps {
        let r = f.apply(&p, &v, &u_hat, dt, &mut st, &mut u);
        infeasible += r.infeasible as u64;
        for i in 0..n {
            DoubleIntegrator::advance(&mut p[i], &mut v[i], u[i], dt);
        }
        for i in 0..n {
            for j in (i + 1)..n {
                min_d = min_d.min((p[i] - p[j]).norm());
            }
        }
    }
    (min_d, infeasible)
}

fn vec3_strategy(r: f64) -> impl Strategy<Value = [f64; 3]> {
    [-r..r, -r..r, -r..r]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Three agents converging from random states with random inputs, steps and decay rates.
    #[test]
    fn second_order_cbf_keeps_sampled_distance(
        offs in proptest::collection::vec(vec3_strategy(1.0), 3),
        vel in proptest::collection::vec(vec3_strategy(2.0), 3),
        pull in 0.5f64..4.0,
        dt in 0.002f64..0.05,
        gamma in 0.5f64..5.0,
    ) {
        let ds = 2.0;
        // Start on a triangle of side 6 m, perturbed, moving inwards.
        let base = [v3([-3.0, -1.7, 0.0]), v3([3.0, -1.7, 0.0]), v3([0.0, 3.5, 0.0])];
        let p0: Vec<Vec3> = (0..3).map(|i| base[i] + v3(offs[i])).collect();
        let v0: Vec<Vec3> = (0..3).map(|i| -base[i] * 0.3 + v3(vel[i]) * 0.2).collect();
        let u_hat: Vec<Vec3> = (0..3).map(|i| -base[i].normalize() * pull).collect();
        let settings = SafetySettings { gamma, safety_distance_m: ds, ..SafetySettings::default() };
        // Initially safe with ψ₁ = ḣ + γh ≥ 0 for every pair, which the CBF needs.
        for i in 0..3 {
            for j in (i + 1)..3 {
                let (dp, dv) = (p0[i] - p0[j], v0[i] - v0[j]);
                prop_assume!(2.0 * dp.dot(&dv) + gamma * (dp.norm_squared() - ds * ds) >= 0.0);
            }
        }
        let (min_d, infeasible) = min_sampled_distance(settings, p0, v0, u_hat, dt, (8.0 / dt) as usize);
        prop_assert_eq!(infeasible, 0);
        prop_assert!(min_d >= ds - 1e-9, "min sampled distance {} < D_s", min_d);
    }

    /// The braking-distance CBF under an acceleration box, pairs flying head-on.
    #[test]
    fn braking_cbf_keeps_sampled_distance(
        speed in 0.2f64..3.0,
        lateral in -0.5f64..0.5,
        dt in 0.002f64..0.05,
        amax in 1.0f64..6.0,
    ) {
        let ds = 2.0;
        let settings = SafetySettings { cbf: CbfKind::Braking, gamma: 1.0, accel_max: Some(amax), safety_distance_m: ds, ..SafetySettings::default() };
        let gap = 2.0 * ds + speed * speed / amax;
        let p0 = vec![v3([-gap, lateral, 0.0]), v3([gap, 0.0, 0.0])];
        let v0 = vec![v3([speed, 0.0, 0.0]), v3([-speed, 0.0, 0.0])];
        let u_hat = vec![v3([0.5, 0.0, 0.0]), v3([-0.5, 0.0, 0.0])];
        let (min_d, _) = min_sampled_distance(settings, p0, v0, u_hat, dt, (8.0 / dt) as usize);
        prop_assert!(min_d >= ds - 1e-9, "min sampled distance {} < D_s", min_d);
    }
}
