//! The speed step (model §7.5): a speed limit held at the end of every hold, hence over it.
//!
//! Under a held input u the velocity over the hold is v + u·τ, affine in τ, and the norm is
//! convex, so ‖v(τ)‖ ≤ max(‖v‖, ‖v + u·dt‖): a limit met at every sample is met throughout.
//! The QP's first-order speed row 2vᵀu ≤ γ(v_max² − ‖v‖²) shapes how an agent approaches the
//! limit but bounds only the input along v, and nothing at v = 0 (a standing start). So after
//! the QP the filter moves the input u* along the segment towards the agent's fallback f (its
//! braking fallback −κv, or the backup barrier's input, clipped to the box), just as far as
//! the end-of-hold speed needs: u = u* + λ(f − u*), λ ∈ [0, 1] the smallest with
//! ‖v + u·dt‖ ≤ v_max. Every row the QP's answer and the fallback both meet, the point between
//! them meets too (each row is a half-space), and the fallback slows the agent
//! (‖v + f·dt‖ ≤ ‖v‖ for κ·dt ≤ 2), so wherever the fallback is feasible — every guaranteed
//! configuration — the step keeps every row and the limit. Where it is not, a row the step
//! breaks makes the step count as infeasible: the limit, like the box, is kept.

use super::{SafetyFilter, SafetySettings};
use crate::Vec3;

/// How much a row may be exceeded, relative to 1 + |bound|, before the speed step is said to
/// break it (rounding of the convex combination of two points that meet it).
const ROW_TOL_REL: f64 = 1e-9;

/// The smallest λ ∈ [0, 1] for which the velocity at the end of a hold of `dt` (s) from `v`
/// (m/s) under u*(λ) = `u` + λ(`f` − `u`) (m/s²) is no faster than `vmax` (m/s) — or, when the
/// fallback `f` itself ends faster than `vmax` (an agent already above the limit), no faster
/// than the fallback's speed. 0 when `u` already meets the limit.
pub fn speed_pull(u: Vec3, f: Vec3, v: Vec3, dt: f64, vmax: f64) -> f64 {
    let a = v + u * dt;
    let aa = a.norm_squared();
    let limit2 = vmax * vmax;
    if aa <= limit2 || !aa.is_finite() {
        return 0.0;
    }
    let b = (f - u) * dt;
    let target2 = limit2.max((a + b).norm_squared());
    // ‖a + λb‖² = target² has a root in (0, 1]: the smaller one, in the stable form.
    let (bb, ab, c) = (b.norm_squared(), a.dot(&b), aa - target2);
    // The fallback ends no slower than u already does: nothing to gain.
    if bb == 0.0 || c <= 0.0 {
        return 0.0;
    }
    let disc = (ab * ab - bb * c).max(0.0);
    let mut lambda = if ab < 0.0 { c / (-ab + disc.sqrt()) } else { 1.0 };
    // Rounding may leave the end speed a hair above the target: step λ up until it is not.
    let mut k = 0;
    while (a + b * lambda).norm_squared() > target2 && lambda < 1.0 && k < 60 {
        lambda = (lambda * (1.0 + 1e-12) + 1e-15).min(1.0);
        k += 1;
    }
    lambda.clamp(0.0, 1.0)
}

impl SafetySettings {
    /// The fallback at velocity `v` (m/s) for the speed step (m/s²): `backup` (the backup
    /// barrier's braking input −a·v̂, which meets every one of its rows) if given, else the
    /// braking fallback −κ·v at step `dt` (s); either clipped to the box |u|∞ ≤ `box_bound`.
    /// −κ·v keeps ‖v + f·dt‖ ≤ ‖v‖ (κ·dt ≤ 0.7); −a·v̂ held for a whole hold may reverse a slow
    /// agent, to at most a·dt: with the backup barrier the limit holds up to max(v_max, a·dt).
    pub(super) fn speed_fallback(&self, v: Vec3, backup: Option<Vec3>, dt: f64, box_bound: f64) -> Vec3 {
        let f = backup.unwrap_or(v * -self.fallback_rate(dt));
        f.map(|x| x.clamp(-box_bound, box_bound))
    }
}

/// Whether `x` breaks the row coeffᵀx ≤ bound by more than rounding.
pub(super) fn breaks(coeff_dot_x: f64, bound: f64) -> f64 {
    let excess = coeff_dot_x - bound;
    if excess > ROW_TOL_REL * (1.0 + bound.abs()) {
        excess
    } else {
        0.0
    }
}

impl SafetyFilter {
    /// The speed step for one agent's own input: `u` (m/s²) moved towards `fallback` just far
    /// enough that v + u·dt is within `vmax` (m/s); returns the input and λ.
    pub(super) fn hold_speed(u: Vec3, fallback: Vec3, v: Vec3, dt: f64, vmax: f64) -> (Vec3, f64) {
        let lambda = speed_pull(u, fallback, v, dt, vmax);
        if lambda > 0.0 {
            (u + (fallback - u) * lambda, lambda)
        } else {
            (u, 0.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The pull reaches the limit exactly (no further than needed) and never beyond the
    /// segment, on random states; from rest it is the projection onto the ball of reachable
    /// velocities along û.
    #[test]
    fn speed_pull_is_the_smallest_step_that_meets_the_limit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
        for case in 0..20000 {
            let vmax = 0.5 + 5.0 * (case % 7) as f64 / 7.0;
            let v = r3(1.0).normalize() * vmax * ((case % 11) as f64 / 10.0);
            let dt: f64 = [0.001, 0.01, 0.05, 0.1][case % 4];
            let u = r3(200.0);
            let kappa = 2.0 * (0.35 / dt).min(3.0);
            let f = v * -kappa;
            let lambda = speed_pull(u, f, v, dt, vmax);
            assert!((0.0..=1.0).contains(&lambda));
            let end = |l: f64| (v + (u + (f - u) * l) * dt).norm();
            assert!(end(lambda) <= vmax * (1.0 + 1e-12), "case {case}: {} > {vmax}", end(lambda));
            if lambda > 0.0 {
                // Not further than needed: a slightly smaller step would break the limit.
                assert!(end(lambda * (1.0 - 1e-6)) > vmax * (1.0 - 1e-6), "case {case}");
            } else {
                assert!(end(0.0) <= vmax, "case {case}");
            }
        }
        // From rest, the fallback is 0: the result is û scaled to reach v_max in one hold.
        let (u, dt, vmax) = (Vec3::new(2000.0, 0.0, 0.0), 0.01, 2.0);
        let (got, _) = SafetyFilter::hold_speed(u, Vec3::zeros(), Vec3::zeros(), dt, vmax);
        assert!((got - Vec3::new(200.0, 0.0, 0.0)).norm() < 1e-9, "{got}");
    }

    /// An agent already faster than the limit is slowed to the speed its fallback reaches, not
    /// asked for the impossible; an input already slower than the fallback is left alone.
    #[test]
    fn an_agent_above_the_limit_is_slowed_to_the_fallback() {
        let (v, dt) = (Vec3::new(3.0, 0.0, 0.0), 0.01);
        let f = v * -0.4;
        let u = Vec3::new(5.0, 1.0, 0.0);
        let lambda = speed_pull(u, f, v, dt, 1.0);
        assert!(lambda > 0.0 && lambda <= 1.0);
        let reach = (v + f * dt).norm();
        let end = (v + (u + (f - u) * lambda) * dt).norm();
        assert!(end <= reach * (1.0 + 1e-12) && end >= reach * (1.0 - 1e-9), "{end} vs {reach}");
        assert_eq!(speed_pull(v * -10.0, f, v, dt, 1.0), 0.0);
    }
}
