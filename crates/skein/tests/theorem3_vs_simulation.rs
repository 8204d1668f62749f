//! Analysis agrees with simulation (issue 3): for a topology set without a common Lyapunov
//! function and a schedule with τ_d > τ*, V(t) = εᵀP_σ(t)ε stays under Theorem 3's bound
//! V(t) ≤ e^{−(α − ln μ/τ_d)t} V(0), and the engine's error trajectory converges to the exact
//! switched solution at first order in dt.

use nalgebra::DMatrix;
use skein::graph::{Edge, Topology};
use skein::protocol::Gains;
use skein::reference::{Centre, FormationPlan, Phase, Shape, Transition};
use skein::safety::SafetySettings;
use skein::sim::{Frame, Observer, SimSettings, System, SystemParts};
use skein::stability::{analyse_topologies, error_system, LmiSettings};
use skein::switching::SwitchingSignal;
use skein::Vec3;

fn e(from: usize, to: usize, weight: f64) -> Edge {
    Edge { from, to, weight }
}

/// Two 3-agent digraphs and weakly damped gains, found by a random search, whose switching
/// admits no common quadratic Lyapunov function.
fn fixture() -> (Vec<Topology>, Gains) {
    let g0 = Topology::from_edges("G0", 3, &[e(1, 0, 1.2), e(0, 1, 3.4), e(0, 2, 3.6), e(1, 2, 3.8)]).unwrap();
    let g1 = Topology::from_edges("G1", 3, &[e(1, 0, 3.6), e(2, 0, 4.1), e(0, 1, 1.6)]).unwrap();
    (vec![g0, g1], Gains { k1: 0.7, k2: 0.45, k3: 2.6, k4: 0.08 })
}

const P0: [[f64; 3]; 3] = [[0.8, -0.5, 0.3], [-1.0, 0.4, -0.2], [0.3, 0.9, 0.6]];
const V0: [[f64; 3]; 3] = [[0.2, 0.0, -0.3], [-0.4, 0.3, 0.1], [0.0, -0.2, 0.5]];

fn system(dt: f64, dwell: f64, duration: f64) -> System {
    let (topologies, gains) = fixture();
    // A fixed centre with zero offsets: the reference is r = 0, so ε is the state itself.
    let plan = FormationPlan::new(
        3,
        vec![Phase {
            start_s: 0.0,
            centre: Centre::constant(Vec3::zeros()),
            offsets: Shape::Offsets { offsets: vec![[0.0; 3]; 3] }.offsets(3).unwrap(),
            transition: Transition::Hard,
        }],
    )
    .unwrap();
    System::new(SystemParts {
        name: "theorem3".into(),
        initial_p: P0.iter().map(|p| Vec3::from(*p)).collect(),
        initial_v: V0.iter().map(|v| Vec3::from(*v)).collect(),
        topologies,
        switching: SwitchingSignal::Periodic { modes: vec![0, 1], dwell_s: vec![dwell] },
        plan,
        gains,
        safety: SafetySettings { enabled: false, ..SafetySettings::default() },
        sim: SimSettings { dt_s: dt, duration_s: duration, record_every: 1, windows: vec![], seed: 0 },
        perturbations: Default::default(),
    })
    .unwrap()
}

/// Per-axis stacked errors ε_axis = [e1p, e1v, e2p, e2v, e3p, e3v] at every recorded step.
#[derive(Default)]
struct Errors(Vec<(f64, usize, [DMatrix<f64>; 3])>);

impl Observer for Errors {
    fn frame(&mut self, f: &Frame<'_>) {
        let axis = |a: usize| {
            DMatrix::from_iterator(6, 1, (0..3).flat_map(|i| [f.p[i][a] - f.r[i].p[a], f.v[i][a] - f.r[i].v[a]]))
        };
        self.0.push((f.t, f.mode, [axis(0), axis(1), axis(2)]));
    }
}

fn v_of(p: &[DMatrix<f64>], mode: usize, eps: &[DMatrix<f64>; 3]) -> f64 {
    eps.iter().map(|x| (x.transpose() * &p[mode] * x)[(0, 0)]).sum()
}

#[test]
fn lyapunov_bound_holds_along_the_switched_solution() {
    let (topologies, gains) = fixture();
    let report = analyse_topologies(&topologies, &gains, &LmiSettings::default());
    assert!(report.certified && !report.common_exists, "the fixture must need multiple Lyapunov functions");
    let tau_star = report.min_dwell_s.unwrap();
    assert!(tau_star > 0.5 && tau_star.is_finite(), "τ* = {tau_star}");
    let dwell = (tau_star * 1.5 * 10.0).ceil() / 10.0;
    assert!(report.dwell_ok(dwell));
    let rate = report.guaranteed_rate(dwell).unwrap();
    assert!(rate > 0.0);
    let p = report.p_matrices();
    let f = error_system(&topologies, &gains).matrices;

    // The exact switched solution by matrix exponentials, piece by piece, on the dt = 0.01 grid.
    let dt = 0.01;
    let duration = 6.0 * dwell;
    let sys = system(dt, dwell, duration);
    let mut exact: [DMatrix<f64>; 3] =
        std::array::from_fn(|a| DMatrix::from_iterator(6, 1, (0..3).flat_map(|i| [P0[i][a], V0[i][a]])));
    let v0 = v_of(&p, 0, &exact);
    let steps = sys.steps();
    let mut exact_traj = Vec::with_capacity(steps as usize + 1);
    for k in 0..=steps {
        let mode = sys.schedule().mode_at_step(k);
        let v = v_of(&p, mode, &exact);
        let t = k as f64 * dt;
        let bound = (-rate * t).exp() * v0;
        assert!(v <= bound * (1.0 + 1e-9), "t = {t}: V = {v} > bound {bound}");
        exact_traj.push(exact.clone());
        let phi = (&f[mode] * dt).exp();
        exact = std::array::from_fn(|a| &phi * &exact[a]);
    }
    // V must actually decrease a lot: the bound is not vacuous.
    let v_end = v_of(&p, sys.schedule().mode_at_step(steps), &exact_traj[steps as usize]);
    assert!(v_end < 0.2 * v0, "V(T)/V(0) = {}", v_end / v0);

    // The engine (sample-and-hold protocol, exact double-integrator steps) converges to it.
    let err_at = |dt: f64| {
        let sys = system(dt, dwell, duration);
        let mut obs = Errors::default();
        sys.run(&mut obs);
        let stride = (0.01 / dt).round() as usize;
        let mut worst: f64 = 0.0;
        for (k, ex) in exact_traj.iter().enumerate() {
            let (_, _, sim) = &obs.0[k * stride];
            for a in 0..3 {
                worst = worst.max((&sim[a] - &ex[a]).amax());
            }
        }
        worst
    };
    let (e1, e2) = (err_at(0.002), err_at(0.001));
    // A small fraction of the initial error (whose largest entry is 1), and first order.
    assert!(e1 < 0.1, "engine error {e1} at dt = 0.002");
    let order = (e1 / e2).log2();
    assert!((0.8..1.2).contains(&order), "first-order convergence expected, got order {order} ({e1}, {e2})");
}
