//! The vehicle model behind a seam (model §2): a [`Plant`] has its own state type, exposes
//! position and velocity to the controllers and the metrics, names any further recorded
//! columns, steps under an input held for dt, and says whether its motion over a hold is the
//! double integrator's parabola (then the metrics measure between samples too). The paper's double integrator is the one
//! shipped; a quadrotor fills the same trait with attitude and rates in its state.

use crate::Vec3;

/// A vehicle model: what one agent's physical state is and how an input moves it.
pub trait Plant: Send + Sync {
    /// One agent's state.
    type State: Clone + Send + Sync;

    /// The state at rest-or-moving position `p` (m) and velocity `v` (m/s), as a scenario's
    /// initial conditions give it.
    fn initial(&self, p: Vec3, v: Vec3) -> Self::State;
    /// Its position (m).
    fn position(&self, s: &Self::State) -> Vec3;
    /// Its velocity (m/s).
    fn velocity(&self, s: &Self::State) -> Vec3;
    /// Advances `s` by `dt` (s) under the commanded acceleration `u` (m/s²) held constant.
    fn step(&self, s: &mut Self::State, u: Vec3, dt: f64);
    /// Whether, over every step of `dt` under a held `u`, the position is exactly
    /// p(τ) = p + v·τ + ½·u·τ², τ ∈ [0, dt] (p, v at the step's start): the double integrator's
    /// motion (model §2). When it is, the run's metrics measure every hold exactly, between the
    /// samples too; when it is not (the default) they measure the samples only, and the
    /// summary says so (`measured`, model §7.8).
    fn hold_is_quadratic(&self) -> bool {
        false
    }
    /// Names (with units) of the recorded columns beyond position and velocity, per agent;
    /// none by default.
    fn columns(&self) -> &'static [&'static str] {
        &[]
    }
    /// The values of [`Self::columns`] for `s`, appended to `out`.
    fn values(&self, _s: &Self::State, _out: &mut Vec<f64>) {}
}

/// The double integrator ṗ = v, v̇ = u, stepped exactly under sample-and-hold:
/// p ← p + v·dt + ½u·dt², v ← v + u·dt.
#[derive(Debug, Clone, Copy, Default)]
pub struct DoubleIntegrator;

/// A double integrator's state: position (m) and velocity (m/s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PointMass {
    /// Position (m).
    pub p: Vec3,
    /// Velocity (m/s).
    pub v: Vec3,
}

impl DoubleIntegrator {
    /// The exact step of position `p` (m) and velocity `v` (m/s) under `u` (m/s²) for `dt` (s).
    #[inline]
    pub fn advance(p: &mut Vec3, v: &mut Vec3, u: Vec3, dt: f64) {
        *p += *v * dt + u * (0.5 * dt * dt);
        *v += u * dt;
    }
}

impl Plant for DoubleIntegrator {
    type State = PointMass;
    fn initial(&self, p: Vec3, v: Vec3) -> PointMass {
        PointMass { p, v }
    }
    fn position(&self, s: &PointMass) -> Vec3 {
        s.p
    }
    fn velocity(&self, s: &PointMass) -> Vec3 {
        s.v
    }
    fn step(&self, s: &mut PointMass, u: Vec3, dt: f64) {
        Self::advance(&mut s.p, &mut s.v, u, dt);
    }
    /// True: [`Self::advance`] is that parabola, solved exactly.
    fn hold_is_quadratic(&self) -> bool {
        true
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
            DoubleIntegrator::advance(&mut p, &mut v, u, dt);
        }
        let t = 37.0;
        assert!((p - (p0 + v0 * t + u * (0.5 * t * t))).norm() < 1e-9 * (1.0 + p.norm()));
        assert!((v - (v0 + u * t)).norm() < 1e-11 * (1.0 + v.norm()));
        // A time-varying input: one step equals the integral of the held input exactly,
        // so splitting a step in two with the same input changes nothing.
        let (mut p1, mut v1) = (p0, v0);
        DoubleIntegrator::advance(&mut p1, &mut v1, u, 0.2);
        let (mut p2, mut v2) = (p0, v0);
        DoubleIntegrator::advance(&mut p2, &mut v2, u, 0.1);
        DoubleIntegrator::advance(&mut p2, &mut v2, u, 0.1);
        assert!((p1 - p2).norm() < 1e-15 && (v1 - v2).norm() < 1e-15);
    }
}
