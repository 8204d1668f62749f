//! Issue 25: the closest approach a run reports is the true one, between samples too. Two
//! agents pass each other so that they come within D_s only inside a hold, both samples around
//! it outside: the summary reports the dip, and its depth is what a brute-force dense sampling
//! of the held motion — p + v·τ + ½·u·τ² from each recorded frame — finds, to 1e-9 m.

use skein::plant::{DoubleIntegrator, Plant, PointMass};
use skein::scenario::Scenario;
use skein::sim::{Frame, Measured, Observer, RunSummary, ViolationCause};
use skein::Vec3;

/// Agent 1 flies +x at 5 m/s, agent 2 −x at 5 m/s and slowly closer across their paths (about
/// 1.9996 m apart there): they line up at about t = 0.055 s, halfway between two samples, whose
/// distances are above 2.0001 m. Small gains pull each back towards a reference at rest, so the held inputs
/// differ and the relative motion over a hold is a true parabola. No filter: only the metrics
/// are on trial.
const PASS: &str = r#"
name = "pass-between-samples"
[gains]
k1 = 0.1
k2 = 0.1
k3 = 0.0
k4 = 0.0
[[agents]]
p = [-0.275, 0.0, 2.0]
v = [5.0, 0.0, 0.0]
[[agents]]
p = [0.275, 2.0007, 2.0]
v = [-5.0, -0.02, 0.0]
[[topologies]]
kind = "ring"
name = "ring"
[[phases]]
start_s = 0.0
centre = { x = { poly = [0.0] }, y = { poly = [0.0] }, z = { poly = [2.0] } }
shape = { kind = "offsets", offsets = [[-0.275, 0.0, 0.0], [0.275, 2.0007, 0.0]] }
[safety]
enabled = false
safety_distance_m = 2.0
[simulation]
dt_s = 0.01
duration_s = 0.2
"#;

/// One recorded frame: t (s), and per agent p (m), v (m/s), the applied input u (m/s²).
type Recorded = (f64, Vec<Vec3>, Vec<Vec3>, Vec<Vec3>);

/// Every recorded frame.
#[derive(Default)]
struct Frames(Vec<Recorded>);

impl Observer for Frames {
    fn frame(&mut self, f: &Frame<'_>) {
        self.0.push((f.t, f.p.to_vec(), f.v.to_vec(), f.u.to_vec()));
    }
}

/// The smallest of `d` over [0, h] by brute force: 20 001 evenly spaced samples, then a
/// golden-section search on the two intervals around the best; and where.
fn dense(d: impl Fn(f64) -> f64, h: f64) -> (f64, f64) {
    let m = 20_000;
    let (mut best, mut at, mut k_best) = (d(0.0), 0.0, 0usize);
    for k in 1..=m {
        let t = h * k as f64 / m as f64;
        if d(t) < best {
            (best, at, k_best) = (d(t), t, k);
        }
    }
    let (mut lo, mut hi) = (h * k_best.saturating_sub(1) as f64 / m as f64, h * (k_best + 1).min(m) as f64 / m as f64);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..200 {
        let (x1, x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
        if d(x1) <= d(x2) {
            hi = x2;
        } else {
            lo = x1;
        }
    }
    let t = 0.5 * (lo + hi);
    if d(t) < best {
        (d(t), t)
    } else {
        (best, at)
    }
}

/// What brute force makes of the recorded run: per step, the pair's smallest distance over the
/// hold after its frame (the last frame: the frame itself) and when; and the samples' smallest.
fn brute_force(frames: &Frames, dt: f64) -> (Vec<(f64, f64)>, f64) {
    let n = frames.0.len();
    let mut holds = Vec::new();
    let mut sampled = f64::INFINITY;
    for (k, (t, p, v, u)) in frames.0.iter().enumerate() {
        let (dp, dv, du) = (p[0] - p[1], v[0] - v[1], u[0] - u[1]);
        sampled = sampled.min(dp.norm());
        let (d, tau) =
            if k + 1 < n { dense(|s| (dp + dv * s + du * (0.5 * s * s)).norm(), dt) } else { (dp.norm(), 0.0) };
        holds.push((d, t + tau));
    }
    (holds, sampled)
}

fn run(sc: &Scenario) -> (RunSummary, Frames) {
    let mut frames = Frames::default();
    let summary = sc.build().expect("the scenario builds").run(&mut frames);
    (summary, frames)
}

#[test]
fn a_dip_between_samples_is_reported_at_its_depth() {
    let sc = Scenario::from_toml_str(PASS).unwrap();
    let (s, frames) = run(&sc);
    let dt = s.dt_s;
    let ds = s.safety_distance_m;
    assert_eq!(frames.0.len() as u64, s.steps + 1, "every step recorded");
    // The held inputs differ: the relative motion is not a straight line.
    assert!(frames.0.iter().all(|f| (f.3[0] - f.3[1]).norm() > 0.5), "Δa ≠ 0 at every step");
    let (holds, sampled) = brute_force(&frames, dt);
    let (want, want_t) = holds.iter().copied().fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
    // The construction: every sample outside D_s, the held motion inside it.
    assert!(sampled > ds, "the samples stay {sampled} m apart");
    assert!(want < ds - 1e-4, "the held motion comes within {want} m");

    assert_eq!(s.measured, Measured::Continuous);
    assert!((s.min_distance_m - want).abs() <= 1e-9, "summary {} m, dense sampling {want} m", s.min_distance_m);
    assert_eq!(s.min_distance_pair, [1, 2]);
    // Inside a hold, not at a sample; and the pair is at that distance then.
    let k = (s.min_distance_time_s / dt).floor() as usize;
    let tau = s.min_distance_time_s - frames.0[k].0;
    assert!(tau > 0.1 * dt && tau < 0.9 * dt, "at t = {} s, τ = {tau} s", s.min_distance_time_s);
    assert!((s.min_distance_time_s - want_t).abs() < 1e-6, "{} s vs {want_t} s", s.min_distance_time_s);
    let (_, p, v, u) = &frames.0[k];
    let at = ((p[0] - p[1]) + (v[0] - v[1]) * tau + (u[0] - u[1]) * (0.5 * tau * tau)).norm();
    assert!((at - s.min_distance_m).abs() <= 1e-9, "{at} m at the reported time");
    // The samples' minimum, kept for comparison, is what the frames show.
    assert_eq!(s.min_distance_sampled_m, sampled);
    assert!(s.min_distance_sampled_m >= ds);

    // Violations count the steps whose hold comes within D_s − 1e-6 m: one episode of them.
    let steps = holds.iter().filter(|h| h.0 < ds - 1e-6).count() as u64;
    assert!(steps >= 1);
    assert_eq!(s.violations, steps);
    assert_eq!(s.violation_episode_count, 1);
    let e = &s.violation_episodes[0];
    assert_eq!((e.steps, e.agents.as_slice(), e.cause), (steps, &[1, 2][..], ViolationCause::FilterOff));
    assert!((e.worst_m - want).abs() <= 1e-9 && e.worst_time_s == s.min_distance_time_s, "{e:?}");
    assert!(e.start_s <= e.worst_time_s && e.worst_time_s <= e.end_s + dt, "{e:?}");
    println!(
        "summary: {:.12} m at t = {:.9} s ({} violation steps); dense sampling: {want:.12} m at {want_t:.9} s \
         (|Δ| = {:.1e} m); the samples' minimum {:.12} m",
        s.min_distance_m,
        s.min_distance_time_s,
        s.violations,
        (s.min_distance_m - want).abs(),
        s.min_distance_sampled_m
    );
}

/// A double integrator behind the seam that does not say how it moves between samples.
struct Unsaid;

impl Plant for Unsaid {
    type State = PointMass;
    fn initial(&self, p: Vec3, v: Vec3) -> PointMass {
        DoubleIntegrator.initial(p, v)
    }
    fn position(&self, s: &PointMass) -> Vec3 {
        s.p
    }
    fn velocity(&self, s: &PointMass) -> Vec3 {
        s.v
    }
    fn step(&self, s: &mut PointMass, u: Vec3, dt: f64) {
        DoubleIntegrator.step(s, u, dt)
    }
}

/// A plant that cannot say how it moves between samples is measured at the samples, and the
/// summary says so: the same flight, no dip, no violation, and both minima the samples'.
#[test]
fn a_plant_that_cannot_say_is_measured_at_the_samples() {
    let sc = Scenario::from_toml_str(PASS).unwrap();
    let mut frames = Frames::default();
    let s = sc.build_with_plant(Unsaid).unwrap().run(&mut frames);
    let (_, sampled) = brute_force(&frames, s.dt_s);
    assert_eq!(s.measured, Measured::Samples);
    assert_eq!((s.min_distance_m, s.min_distance_sampled_m), (sampled, sampled));
    assert_eq!((s.violations, s.violation_episode_count), (0, 0));
    let json = serde_json::to_value(&s).unwrap();
    assert_eq!(json["measured"], "samples");
    let (ideal, _) = run(&sc);
    assert_eq!(serde_json::to_value(&ideal).unwrap()["measured"], "continuous (exact under zero-order hold)");
}
