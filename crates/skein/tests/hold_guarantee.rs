//! An adversarial search for the worst slip below D_s within one hold, through the production
//! filter (issue 23): model §7.1 proves that a pair in its safe set whose rows are met stays at
//! least D_s apart over the whole hold, at every γ and dt. This test tries to break that.
//!
//! Each trial draws a configuration — γ (0.1 to 40 /s, log-uniform), dt (0.001 to 0.2 s), D_s,
//! 2 or 3 agents near contact, sometimes an obstacle or a floor, centralized or decentralized
//! with brake-split shares, the speed step on or off — and parameters θ that map onto states
//! inside every pair's safe set {h ≥ 0, ḣ + γ_h·h ≥ 0} (most of them on its boundary, where a
//! slip would start) and onto nominal inputs of up to 10⁴ m/s². It filters those inputs with
//! [`SafetyFilter::apply`], moves the agents exactly over one hold under the filtered inputs
//! and measures the closest approach within the hold (the minimum of the quartic ‖Δp(τ)‖², by
//! the roots of its derivative). Random restarts, then gradient descent on θ (central finite
//! differences, backtracking steps), minimise the margin to D_s (and to the obstacle and floor).
//!
//! Asserted: no margin below −1e-9 m, and every pair ends the hold in its safe set. The worst
//! margin found is printed. `SKEIN_SLIP_TRIALS=N` runs N trials instead of the default.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skein::safety::{hold_rate, FilterMode, FilterState, Obstacle, SafetyFilter, SafetySettings, ShareRule};
use skein::Vec3;

/// Trials per `cargo test` run.
const DEFAULT_TRIALS: usize = 300;

/// The smallest ‖p + vτ + ½aτ²‖ over τ ∈ [0, dt] (m): at an end, or where the derivative of
/// the squared distance changes sign from − to + (found on a grid and bisected).
fn hold_min(p: Vec3, v: Vec3, a: Vec3, dt: f64) -> f64 {
    let at = |t: f64| (p + v * t + a * (0.5 * t * t)).norm();
    let (c0, c1, c2, c3) = (p.dot(&v), v.norm_squared() + p.dot(&a), 1.5 * v.dot(&a), 0.5 * a.norm_squared());
    let slope = |t: f64| c0 + t * (c1 + t * (c2 + t * c3));
    let mut best = at(0.0).min(at(dt));
    const CELLS: usize = 64;
    for k in 0..CELLS {
        let (mut lo, mut hi) = (dt * k as f64 / CELLS as f64, dt * (k + 1) as f64 / CELLS as f64);
        if !(slope(lo) < 0.0 && slope(hi) > 0.0) {
            continue;
        }
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if slope(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        best = best.min(at(lo)).min(at(hi));
    }
    best
}

/// One configuration of the search.
struct Config {
    n: usize,
    ds: f64,
    dt: f64,
    settings: SafetySettings,
    /// Whether there is an obstacle (radius D_s) and a floor, placed by θ near the agents.
    obstacle: bool,
    floor: bool,
}

/// A state of the search: positions, velocities, nominal inputs and the settings with the
/// obstacle and the floor placed.
struct State {
    p: Vec<Vec3>,
    v: Vec<Vec3>,
    u_hat: Vec<Vec3>,
    settings: SafetySettings,
}

impl Config {
    fn draw(rng: &mut ChaCha8Rng) -> Self {
        let gamma = rng.random_range(0.1f64.ln()..40f64.ln()).exp();
        let dt = [0.001, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2][rng.random_range(0..7)];
        let ds = rng.random_range(0.5..3.0);
        let n = rng.random_range(2..=3);
        let decentralized = rng.random_bool(0.5);
        let settings = SafetySettings {
            gamma,
            safety_distance_m: ds,
            mode: if decentralized { FilterMode::Decentralized } else { FilterMode::Centralized },
            share_rule: if decentralized { ShareRule::Brake } else { ShareRule::Fixed },
            speed_max_mps: rng.random_bool(0.3).then(|| rng.random_range(0.5..20.0)),
            ..SafetySettings::default()
        };
        Self { n, ds, dt, settings, obstacle: rng.random_bool(0.25), floor: rng.random_bool(0.25) }
    }

    /// Parameters per agent: a direction (3), velocity (3), nominal input (3) and a gap (1).
    fn dims(&self) -> usize {
        10 * self.n
    }

    /// The state for `theta`, inside every pair's safe set (and the obstacle's and the
    /// floor's): agents on a chain, agent i at D_s·(1 + e^θ) from agent i − 1 (down to
    /// D_s·(1 + e^−30)) along its direction; the obstacle (radius D_s) along agent 0's
    /// direction and the floor below the lowest agent, each at a clearance D_s·e^θ of agent 0's
    /// gap; then the velocities scaled down until every ψ₁ = ḣ + γ_h·h ≥ 0, which leaves the
    /// tightest constraint on ψ₁ = 0; nominal inputs of magnitude e^{±9.2} m/s² per axis.
    fn state(&self, theta: &[f64]) -> State {
        let gh = hold_rate(self.settings.gamma, self.dt);
        let dir = |i: usize| {
            let t = &theta[10 * i..];
            Vec3::new(t[0], t[1], t[2]).try_normalize(1e-12).unwrap_or(Vec3::x())
        };
        let gap = |i: usize| theta[10 * i + 9].clamp(-30.0, 0.5).exp();
        let mut p = vec![Vec3::zeros(); self.n];
        for i in 1..self.n {
            p[i] = p[i - 1] + dir(i) * self.ds * (1.0 + gap(i));
        }
        // A chain folding back can bring two agents inside D_s: push the later one out, until
        // no pair is (a few passes; `margin` skips a state that still has one).
        let least = self.ds * (1.0 + 1e-13);
        for _ in 0..20 {
            let mut moved = false;
            for i in 0..self.n {
                for j in i + 1..self.n {
                    let d = (p[i] - p[j]).norm();
                    if d < least {
                        let out = (p[j] - p[i]).try_normalize(1e-12).unwrap_or(Vec3::y()) * (least - d) * 1.01;
                        p[j] += out;
                        moved = true;
                    }
                }
            }
            if !moved {
                break;
            }
        }
        let mut settings = self.settings.clone();
        if self.obstacle {
            let (e, r) = (dir(0), self.ds);
            let mut c = p[0] + e * (r * (1.0 + gap(0)));
            for _ in 0..64 {
                let inside = p.iter().map(|q| r - (q - c).norm()).fold(f64::NEG_INFINITY, f64::max);
                if inside < -1e-12 * r {
                    break;
                }
                c += e * (inside + 1e-9 * r);
            }
            settings.obstacles = vec![Obstacle { centre: [c.x, c.y, c.z], radius: r }];
        }
        if self.floor {
            let low = p.iter().map(|q| q.z).fold(f64::INFINITY, f64::min);
            settings.altitude_min_m = Some(low - self.ds * gap(0));
        }
        let mut v: Vec<Vec3> =
            (0..self.n).map(|i| Vec3::new(theta[10 * i + 3], theta[10 * i + 4], theta[10 * i + 5]) * 5.0).collect();
        let u_hat: Vec<Vec3> = (0..self.n)
            .map(|i| {
                Vec3::new(theta[10 * i + 6], theta[10 * i + 7], theta[10 * i + 8])
                    .map(|x| (x * 4.0).clamp(-9.2, 9.2).exp() * x.signum())
            })
            .collect();
        // Into every safe set: the largest common scale s of the velocities that keeps each
        // ψ₁ ≥ 0 (ψ₁ is affine in s: γ_h·h + s·ḣ).
        let mut scale: f64 = 1.0;
        let mut limit = |h: f64, rate: f64| {
            if rate < 0.0 {
                scale = scale.min((gh * h / -rate).max(0.0));
            }
        };
        for i in 0..self.n {
            for j in i + 1..self.n {
                let (dp, dv) = (p[i] - p[j], v[i] - v[j]);
                limit(dp.norm_squared() - self.ds * self.ds, 2.0 * dp.dot(&dv));
            }
            for o in &settings.obstacles {
                let dp = p[i] - Vec3::from(o.centre);
                limit(dp.norm_squared() - o.radius * o.radius, 2.0 * dp.dot(&v[i]));
            }
            if let Some(z) = settings.altitude_min_m {
                limit(p[i].z - z, v[i].z);
            }
        }
        // And no agent above the speed limit, where there is one.
        if let Some(vm) = settings.speed_max_mps {
            let fastest = v.iter().map(|x| x.norm()).fold(0.0, f64::max);
            if fastest * scale > vm {
                scale = vm / fastest;
            }
        }
        v.iter_mut().for_each(|x| *x *= scale * (1.0 - 1e-12));
        State { p, v, u_hat, settings }
    }

    /// The smallest margin over the next hold (m): the closest pair less D_s, each agent's
    /// clearance to the obstacle and the floor; and the smallest ψ₁ at the end of the hold,
    /// relative to its scale.
    fn margin(&self, theta: &[f64]) -> (f64, f64) {
        let State { p, v, u_hat, settings } = self.state(theta);
        let inside = (0..self.n).any(|i| {
            (i + 1..self.n).any(|j| (p[i] - p[j]).norm() < self.ds)
                || settings.obstacles.iter().any(|o| (p[i] - Vec3::from(o.centre)).norm() < o.radius)
                || settings.altitude_min_m.is_some_and(|z| p[i].z < z)
        });
        if inside {
            // Not a state of the safe set: nothing is promised, nothing to search.
            return (f64::INFINITY, f64::INFINITY);
        }
        let f = SafetyFilter::new(settings.clone()).expect("valid settings");
        let mut st = FilterState::new(&settings, self.n);
        let mut u = vec![Vec3::zeros(); self.n];
        let step = f.apply(&p, &v, &u_hat, self.dt, &mut st, &mut u);
        assert!(
            !step.infeasible && !step.failed,
            "an infeasible QP from the safe set: {step:?}\n p {p:?}\n v {v:?}\n û {u_hat:?}\n u {u:?}\n settings {settings:?}, dt {}",
            self.dt
        );
        let (dt, ds) = (self.dt, self.ds);
        let gh = hold_rate(settings.gamma, dt);
        let mut m = f64::INFINITY;
        let mut end_psi = f64::INFINITY;
        let at = |i: usize| (p[i] + v[i] * dt + u[i] * (0.5 * dt * dt), v[i] + u[i] * dt);
        for i in 0..self.n {
            for j in i + 1..self.n {
                m = m.min(hold_min(p[i] - p[j], v[i] - v[j], u[i] - u[j], dt) - ds);
                let ((pi, vi), (pj, vj)) = (at(i), at(j));
                let (dp, dv) = (pi - pj, vi - vj);
                let psi = 2.0 * dp.dot(&dv) + gh * (dp.norm_squared() - ds * ds);
                end_psi = end_psi.min(psi / (1.0 + dp.norm() * dv.norm() + gh * dp.norm_squared()));
            }
            for o in &settings.obstacles {
                m = m.min(hold_min(p[i] - Vec3::from(o.centre), v[i], u[i], dt) - o.radius);
            }
            if let Some(z) = settings.altitude_min_m {
                let zt = |t: f64| p[i].z + v[i].z * t + 0.5 * u[i].z * t * t - z;
                let vertex = (u[i].z > 0.0).then(|| -v[i].z / u[i].z).filter(|t| *t > 0.0 && *t < dt);
                m = m.min(zt(0.0)).min(zt(dt)).min(vertex.map_or(f64::INFINITY, zt));
            }
        }
        (m, end_psi)
    }
}

#[test]
fn no_input_the_filter_allows_slips_below_d_s_within_a_hold() {
    let trials = std::env::var("SKEIN_SLIP_TRIALS").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_TRIALS);
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let (mut worst, mut worst_psi, mut evaluations) = (f64::INFINITY, f64::INFINITY, 0usize);
    let (mut worst_at, mut worst_state) = (String::new(), String::new());
    for trial in 0..trials {
        let cfg = Config::draw(&mut rng);
        let dim = cfg.dims();
        let mut eval = |theta: &[f64]| {
            evaluations += 1;
            let (m, psi) = cfg.margin(theta);
            worst_psi = worst_psi.min(psi);
            m
        };
        // Random restarts: the best of 30 draws (θ's gaps mostly near −30, i.e. at contact).
        let mut theta: Vec<f64> = Vec::new();
        let mut best = f64::INFINITY;
        for _ in 0..30 {
            let cand: Vec<f64> = (0..dim)
                .map(|k| if k % 10 == 9 { rng.random_range(-30.0..0.5) } else { rng.random_range(-1.5..1.5) })
                .collect();
            let m = eval(&cand);
            if m < best {
                best = m;
                theta = cand;
            }
        }
        // Gradient descent on the margin, central differences, backtracking.
        let mut step = 0.3;
        for _ in 0..25 {
            let h = 1e-4;
            let grad: Vec<f64> = (0..dim)
                .map(|k| {
                    let (mut a, mut b) = (theta.clone(), theta.clone());
                    a[k] += h;
                    b[k] -= h;
                    let g = (eval(&a) - eval(&b)) / (2.0 * h);
                    // A side that leaves the safe set is not a direction to take.
                    if g.is_finite() {
                        g
                    } else {
                        0.0
                    }
                })
                .collect();
            let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
            if !(norm.is_finite() && norm > 0.0) {
                break;
            }
            let mut moved = false;
            while step > 1e-6 {
                let cand: Vec<f64> = theta.iter().zip(&grad).map(|(t, g)| t - step * g / norm).collect();
                let m = eval(&cand);
                if m < best {
                    best = m;
                    theta = cand;
                    moved = true;
                    step *= 1.5;
                    break;
                }
                step *= 0.5;
            }
            if !moved {
                break;
            }
        }
        if best < worst {
            worst = best;
            let st = cfg.state(&theta);
            worst_state = format!("p {:?}\n v {:?}\n û {:?}\n settings {:?}", st.p, st.v, st.u_hat, st.settings);
            worst_at = format!(
                "trial {trial}: {} agents, γ {:.3}, dt {}, D_s {:.3}, {:?}, speed limit {:?}, obstacle {}, floor {}",
                cfg.n,
                cfg.settings.gamma,
                cfg.dt,
                cfg.ds,
                cfg.settings.mode,
                cfg.settings.speed_max_mps,
                cfg.obstacle,
                cfg.floor
            );
        }
    }
    eprintln!(
        "{trials} trials, {evaluations} filtered holds: the smallest margin within a hold {worst:.3e} m ({worst_at}); the smallest relative ψ₁ at a hold's end {worst_psi:.3e}"
    );
    assert!(worst >= -1e-9, "a slip of {:.3e} m below D_s within a hold: {worst_at}\n{worst_state}", -worst);
    assert!(worst_psi >= -1e-12, "a pair left its safe set at the end of a hold: relative ψ₁ = {worst_psi:.3e}");
}
