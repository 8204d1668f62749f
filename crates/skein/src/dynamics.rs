//! Agent dynamics behind a small trait (model §2).

use crate::Vec3;

/// A point-mass model advanced under an input held constant over one step.
pub trait Dynamics: Send + Sync {
    /// Advances position `p` (m) and velocity `v` (m/s) by `dt` (s) under input `u` (m/s²).
    fn step(&self, p: &mut Vec3, v: &mut Vec3, u: Vec3, dt: f64);
}

/// The double integrator ṗ = v, v̇ = u, stepped exactly under sample-and-hold:
/// p⁺ = p + v·dt + ½u·dt², v⁺ = v + u·dt (model §2; no integration error).
#[derive(Debug, Clone, Copy, Default)]
pub struct DoubleIntegrator;

impl Dynamics for DoubleIntegrator {
    fn step(&self, p: &mut Vec3, v: &mut Vec3, u: Vec3, dt: f64) {
        *p += *v * dt + u * (0.5 * dt * dt);
        *v += u * dt;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Many small exact steps under a constant input equal the closed form p0 + v0 t + ½ u t².
    #[test]
    fn exact_step_matches_analytic_solution() {
        let (p0, v0, u) = (Vec3::new(1.0, -2.0, 0.5), Vec3::new(0.3, 0.0, -1.0), Vec3::new(-0.7, 2.0, 0.1));
        let (mut p, mut v) = (p0, v0);
        let dt = 0.037;
        for _ in 0..1000 {
            DoubleIntegrator.step(&mut p, &mut v, u, dt);
        }
        let t = 37.0;
        assert!((p - (p0 + v0 * t + u * (0.5 * t * t))).norm() < 1e-9 * (1.0 + p.norm()));
        assert!((v - (v0 + u * t)).norm() < 1e-11 * (1.0 + v.norm()));
        // A time-varying input: one step equals the integral of the held input exactly,
        // so splitting a step in two with the same input changes nothing.
        let (mut p1, mut v1) = (p0, v0);
        DoubleIntegrator.step(&mut p1, &mut v1, u, 0.2);
        let (mut p2, mut v2) = (p0, v0);
        DoubleIntegrator.step(&mut p2, &mut v2, u, 0.1);
        DoubleIntegrator.step(&mut p2, &mut v2, u, 0.1);
        assert!((p1 - p2).norm() < 1e-15 && (v1 - v2).norm() < 1e-15);
    }
}
