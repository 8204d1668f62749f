//! Exact extremes over one zero-order hold (model §2, §7.8).
//!
//! Under a held acceleration a double integrator moves on a parabola: over the hold
//! τ ∈ [0, dt] after a sample, p(τ) = p + v·τ + ½·a·τ². A pair's relative position is then
//! Δp(τ) = Δp + Δv·τ + ½·Δa·τ², and its squared distance the quartic
//!
//! ```text
//! f(τ) = ‖A + B·τ + C·τ²‖²,   A = Δp, B = Δv, C = ½·Δa,
//! ½·f'(τ) = g(τ) = (A + B·τ + C·τ²)·(B + 2C·τ)            (a cubic)
//! g'(τ) = ‖B + 2C·τ‖² + 2·(A + B·τ + C·τ²)·C               (a quadratic)
//! ```
//!
//! f's minimum on [0, dt] is at an end or at a root of g where g turns from negative to
//! positive. [`min_sq_over_hold`] cuts [0, dt] at the roots of g' (closed form) into pieces on
//! which g is monotone, so that each piece holds at most one root; a root is found by Newton's
//! method kept inside its bracket (bisection whenever a step would leave it), and f is
//! evaluated at both ends, at the cuts and at those roots. Most holds need no cut: a cheap
//! bound shows g' ≥ 0 all over [0, dt], and g's one sign change, if any, is the minimum. f is flat at its minimum, so an
//! error δ in τ moves the value by about f''·δ²/2: the value is exact to rounding.
//!
//! The same routine gives an agent's distance to a fixed point (an obstacle's centre), and
//! [`lowest_over_hold`] a height's minimum over the hold (z(τ) is a quadratic).

use crate::Vec3;

/// The smallest ‖A + B·τ + C·τ²‖² over τ ∈ [0, `h`] (m²) and the earliest τ (s) where it is
/// reached. With A = Δp (m), B = Δv (m/s), C = ½·Δa (m/s²) this is a pair's closest approach
/// over a hold of length `h` (s). A value that is not finite anywhere but at τ = 0 (an input
/// too large to square) leaves the answer at τ = 0; `h` that is not positive and finite gives
/// τ = 0.
pub fn min_sq_over_hold(a: Vec3, b: Vec3, c: Vec3, h: f64) -> (f64, f64) {
    min_sq_over_hold_ending(a, b, c, h, (a + (b + c * h) * h).norm_squared())
}

/// [`min_sq_over_hold`] with the value at τ = `h` given (m²): the next sample's squared
/// distance as the plants' own step computes it, so that a minimum at the end of a hold is
/// that sample's value to the bit (the polynomial's rounding differs in the last place).
pub fn min_sq_over_hold_ending(a: Vec3, b: Vec3, c: Vec3, h: f64, end: f64) -> (f64, f64) {
    let f = |t: f64| (a + (b + c * t) * t).norm_squared();
    let mut best = (a.norm_squared(), 0.0);
    if !(h.is_finite() && h > 0.0) {
        return best;
    }
    // Ties keep the earliest τ: candidates come in increasing order and replace only if lower.
    let mut consider = |t: f64| {
        let v = if t == h { end } else { f(t) };
        if v < best.0 {
            best = (v, t);
        }
    };
    let g = |t: f64| (a + (b + c * t) * t).dot(&(b + c * (2.0 * t)));
    let dg = |t: f64| (b + c * (2.0 * t)).norm_squared() + 2.0 * (a + (b + c * t) * t).dot(&c);
    let (qa, qb, qc) = (6.0 * c.norm_squared(), 6.0 * b.dot(&c), b.norm_squared() + 2.0 * a.dot(&c));
    // Most holds: g' = qa·τ² + qb·τ + qc ≥ qc + min(qb, 0)·h ≥ 0 on [0, h], so g rises and f
    // has one minimum — at the start if g(0) ≥ 0 (the pair is not closing), at the end if
    // g(h) ≤ 0 (closing all through), else at g's one root.
    if qc + qb.min(0.0) * h >= 0.0 {
        let g0 = g(0.0);
        if g0 >= 0.0 {
            return best;
        }
        let gh = g(h);
        if gh > 0.0 {
            consider(root(&g, &dg, 0.0, h));
        }
        consider(h);
        return best;
    }
    // Cuts: the roots of g'(τ) = 6‖C‖²τ² + 6(B·C)τ + ‖B‖² + 2A·C inside (0, h).
    let mut cuts = [0.0, h, h, h];
    let mut n = 1;
    if qa > 0.0 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc >= 0.0 {
            // The stable pair of formulas: no cancellation in either root.
            let q = -0.5 * (qb + disc.sqrt().copysign(qb));
            let mut r = [q / qa, if q != 0.0 { qc / q } else { q / qa }];
            if r[0] > r[1] {
                r.swap(0, 1);
            }
            for t in r {
                if t > cuts[n - 1] && t < h {
                    cuts[n] = t;
                    n += 1;
                }
            }
        }
    }
    cuts[n] = h;
    let mut gl = g(0.0);
    for k in 0..n {
        let (l, r) = (cuts[k], cuts[k + 1]);
        if k > 0 {
            consider(l);
        }
        let gr = g(r);
        if gl < 0.0 && gr > 0.0 {
            consider(root(&g, &dg, l, r));
        }
        gl = gr;
    }
    consider(h);
    best
}

/// The root of `g` in (lo, hi), given g(lo) < 0 < g(hi) and g monotone there: Newton's method
/// from the middle, falling back to bisection whenever a step leaves the bracket.
fn root(g: &impl Fn(f64) -> f64, dg: &impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    let mut x = 0.5 * (lo + hi);
    for _ in 0..200 {
        let gx = g(x);
        if gx == 0.0 || !gx.is_finite() {
            return x;
        }
        if gx < 0.0 {
            lo = x;
        } else {
            hi = x;
        }
        let newton = x - gx / dg(x);
        let next = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
        // Converged: the step is below rounding at x, or the bracket has closed.
        if (next - x).abs() <= 4.0 * f64::EPSILON * x.abs() || next <= lo || next >= hi {
            return next.clamp(lo, hi);
        }
        x = next;
    }
    x
}

/// A pair's closest approach over a hold of `dt` (s): relative position `dp` (m), velocity
/// `dv` (m/s) and held acceleration `da` (m/s²) at the sample. Returns the distance (m) and the
/// time after the sample (s) at which it is reached (the earliest, on ties).
pub fn pair_over_hold(dp: Vec3, dv: Vec3, da: Vec3, dt: f64) -> (f64, f64) {
    let (d2, tau) = min_sq_over_hold(dp, dv, da * 0.5, dt);
    (d2.sqrt(), tau)
}

/// The lowest value of z + v·τ + ½·a·τ² over τ ∈ [0, `dt`] (a height in m, its rate in m/s,
/// the held acceleration in m/s²), and the earliest τ (s) where it is reached.
pub fn lowest_over_hold(z: f64, v: f64, a: f64, dt: f64) -> (f64, f64) {
    lowest_over_hold_ending(z, v, a, dt, z + dt * (v + 0.5 * a * dt))
}

/// [`lowest_over_hold`] with the value at τ = `dt` given: the next sample's, as the plants'
/// own step computes it.
pub fn lowest_over_hold_ending(z: f64, v: f64, a: f64, dt: f64, end: f64) -> (f64, f64) {
    let at = |t: f64| z + t * (v + 0.5 * a * t);
    let mut best = (z, 0.0);
    if !(dt.is_finite() && dt > 0.0) {
        return best;
    }
    // The vertex −v/a is a minimum only for a > 0.
    if a > 0.0 {
        let t = -v / a;
        if t > 0.0 && t < dt && at(t) < best.0 {
            best = (at(t), t);
        }
    }
    if end < best.0 {
        best = (end, dt);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The minimum of `f` over [0, h] by brute force: `m` + 1 evenly spaced samples, then a
    /// golden-section search on the two intervals around the best sample (f is smooth there,
    /// and with m large enough has one minimum per interval). Shares nothing with the routine
    /// under test but f itself.
    fn dense(f: impl Fn(f64) -> f64, h: f64, m: usize) -> (f64, f64) {
        let mut best = (f(0.0), 0.0, 0usize);
        for k in 1..=m {
            let t = h * k as f64 / m as f64;
            let v = f(t);
            if v < best.0 {
                best = (v, t, k);
            }
        }
        let (mut lo, mut hi) =
            (h * best.2.saturating_sub(1) as f64 / m as f64, h * (best.2 + 1).min(m) as f64 / m as f64);
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..200 {
            let (x1, x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
            if f(x1) <= f(x2) {
                hi = x2;
            } else {
                lo = x1;
            }
        }
        let t = 0.5 * (lo + hi);
        if f(t) < best.0 {
            (f(t), t)
        } else {
            (best.0, best.1)
        }
    }

    fn vec(rng: &mut ChaCha8Rng, scale: f64) -> Vec3 {
        Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale
    }

    /// Checks one case against dense sampling: the distance agrees to 1e-9 m (relative to the
    /// scale beyond 1 m), never exceeds any sample, and is the distance at the τ returned.
    fn agrees(dp: Vec3, dv: Vec3, da: Vec3, dt: f64, what: &str) {
        let (d, tau) = pair_over_hold(dp, dv, da, dt);
        let dist = |t: f64| (dp + dv * t + da * (0.5 * t * t)).norm();
        let (want, at) = dense(dist, dt, 4000);
        let scale = 1.0 + dp.norm() + dv.norm() * dt + da.norm() * dt * dt;
        assert!((0.0..=dt).contains(&tau), "{what}: τ = {tau} outside [0, {dt}]");
        assert!((d - dist(tau)).abs() <= 1e-12 * scale, "{what}: {d} is not the distance {} at τ = {tau}", dist(tau));
        assert!(
            (d - want).abs() <= 1e-12 * scale,
            "{what}: {d} m at τ = {tau}, dense sampling {want} m at τ = {at} (dp {dp:?} dv {dv:?} da {da:?} dt {dt})"
        );
    }

    /// Thousands of random holds at scales from a close pass to a fast crossing, and every
    /// degenerate family: Δa = 0, Δv = 0, both zero, a tangent approach (Δp ⊥ Δv, Δa = 0: the
    /// minimum at τ = 0), a pass through each other (minimum 0), minima exactly at either end,
    /// an acceleration that reverses the approach inside the hold, and parallel Δv, Δa.
    #[test]
    fn hold_minimum_matches_dense_sampling() {
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        for case in 0..6000 {
            let dt = [0.01, 0.02, 0.05, 0.1, 1.0][case % 5];
            let sp = [0.1, 2.0, 50.0][case % 3];
            let sv = [0.0, 0.1, 3.0, 30.0, 300.0][rng.random_range(0..5)];
            let sa = [0.0, 1.0, 50.0, 2000.0][rng.random_range(0..4)];
            let (dp, dv, da) = (vec(&mut rng, sp), vec(&mut rng, sv), vec(&mut rng, sa));
            agrees(dp, dv, da, dt, &format!("random #{case}"));
            match case % 8 {
                0 => agrees(dp, dv, Vec3::zeros(), dt, "Δa = 0"),
                1 => agrees(dp, Vec3::zeros(), da, dt, "Δv = 0"),
                2 => agrees(dp, Vec3::zeros(), Vec3::zeros(), dt, "at rest"),
                3 => {
                    // Tangent: moving perpendicular to Δp, the minimum is the sample itself.
                    let t = dp.cross(&vec(&mut rng, 1.0)).normalize() * sv.max(1.0);
                    agrees(dp, t, Vec3::zeros(), dt, "tangent");
                    let (d, tau) = pair_over_hold(dp, t, Vec3::zeros(), dt);
                    // Δp·Δv is zero to rounding, so τ* is zero to rounding.
                    assert!(
                        (d - dp.norm()).abs() <= 1e-15 * dp.norm() && tau <= 1e-9 * dt,
                        "tangent: {d} at τ = {tau}"
                    );
                }
                4 => {
                    // Through each other at τ = s: Δp = −Δv·s − ½Δa·s².
                    let s = dt * rng.random_range(0.05..0.95);
                    let dp = -(dv * s + da * (0.5 * s * s));
                    agrees(dp, dv, da, dt, "collision");
                    assert!(pair_over_hold(dp, dv, da, dt).0 <= 1e-9 * (1.0 + dp.norm()), "collision");
                }
                5 => {
                    // Closing all the way: the minimum exactly at τ = dt.
                    let dir = dp.normalize();
                    let (dv, da) = (-dir * (sv + 0.1), -dir * sa);
                    agrees(dp * 10.0 + dir * (sv * dt + sa * dt * dt), dv, da, dt, "minimum at τ = dt");
                    let (_, tau) = pair_over_hold(dp * 10.0 + dir * (sv * dt + sa * dt * dt), dv, da, dt);
                    assert_eq!(tau, dt, "a pair closing on a line all through the hold is closest at its end");
                }
                6 => {
                    // Closing, then turned back by the acceleration inside the hold.
                    let dir = dp.normalize();
                    let dv = -dir * (sv + 1.0);
                    let da = dir * (4.0 * (sv + 1.0) / dt);
                    agrees(dp, dv, da, dt, "reversed");
                }
                _ => {
                    let dir = vec(&mut rng, 1.0).normalize();
                    agrees(dp, dir * sv, dir * sa, dt, "Δv ∥ Δa");
                    agrees(dp, dir * sv, -dir * sa, dt, "Δv ∥ −Δa");
                }
            }
        }
    }

    /// A pass that dips below 2 m only between samples: by its closed form the minimum is
    /// 1.9996 m at τ = 5 ms, while both samples read 2.000225 m.
    #[test]
    fn a_dip_between_samples_is_found_exactly() {
        let (dp, dv) = (Vec3::new(-0.05, 1.9996, 0.0), Vec3::new(10.0, 0.0, 0.0));
        let (d, tau) = pair_over_hold(dp, dv, Vec3::zeros(), 0.01);
        assert!((d - 1.9996).abs() < 1e-15 && (tau - 0.005).abs() < 1e-15, "{d} at {tau}");
        assert!(dp.norm() > 2.0 && (dp + dv * 0.01).norm() > 2.0);
    }

    /// Heights: the vertex when it is a minimum inside the hold, else the lower end; against
    /// dense sampling.
    #[test]
    fn lowest_height_matches_dense_sampling() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..4000 {
            let dt = [0.01, 0.1, 1.0][case % 3];
            let (z, v, a) =
                (rng.random_range(-5.0..5.0), rng.random_range(-30.0..30.0), rng.random_range(-500.0..500.0));
            let a = if case % 7 == 0 { 0.0 } else { a };
            let (low, tau) = lowest_over_hold(z, v, a, dt);
            let at = |t: f64| z + v * t + 0.5 * a * t * t;
            let (want, _) = dense(at, dt, 2000);
            assert!((low - want).abs() <= 1e-9 * (1.0 + z.abs()), "case {case}: {low} vs {want}");
            assert!((low - at(tau)).abs() <= 1e-12 * (1.0 + z.abs()) && (0.0..=dt).contains(&tau));
        }
        assert_eq!(lowest_over_hold(1.0, 0.0, 0.0, 0.01), (1.0, 0.0));
        assert_eq!(lowest_over_hold(1.0, -1.0, 0.0, 0.5), (0.5, 0.5));
    }

    /// Inputs out of range never panic and leave the sample's value.
    #[test]
    fn degenerate_inputs_keep_the_sample() {
        let dp = Vec3::new(3.0, 0.0, 0.0);
        assert_eq!(pair_over_hold(dp, Vec3::new(-1.0, 0.0, 0.0), Vec3::zeros(), 0.0), (3.0, 0.0));
        assert_eq!(pair_over_hold(dp, Vec3::new(-1.0, 0.0, 0.0), Vec3::zeros(), f64::NAN), (3.0, 0.0));
        let (d, tau) = pair_over_hold(dp, Vec3::new(f64::NAN, 0.0, 0.0), Vec3::zeros(), 0.01);
        assert_eq!((d, tau), (3.0, 0.0));
        let (d, _) = pair_over_hold(dp, Vec3::new(1e300, 0.0, 0.0), Vec3::new(-1e300, 0.0, 0.0), 0.01);
        assert!(d <= 3.0);
    }
}
