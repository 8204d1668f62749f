//! The robust second-order barrier (model §7, "Robust margins"): the rows of
//! [`super::SecondOrderCbf`] computed on *measured* states and tightened so that they imply the
//! condition on the *true* ones, for bounded measurement errors and a bounded disturbance.
//!
//! ## What is bounded
//! Each agent's controller sees p̂_i = p_i + ε_i, v̂_i = v_i + η_i with ‖ε_i‖ ≤ β_p,
//! ‖η_i‖ ≤ β_v, and its plant gets an unknown acceleration w_i(t) with ‖w_i(t)‖ ≤ d on top of
//! the held input u_i ([`super::RobustMargin`]). Of a pair the relative errors are bounded by
//! E_p = 2β_p, E_v = 2β_v and the relative disturbance by D = 2d ([`StateErrors`]); of one agent
//! against a fixed obstacle, by β_p, β_v and d.
//!
//! ## SPEC: the sample row (τ = 0)
//! With h = ‖Δp‖² − D_s² of the true Δp = Δp̂ − e_p, Δv = Δv̂ − e_v (‖e_p‖ ≤ E_p,
//! ‖e_v‖ ≤ E_v) and the true relative acceleration Δu + Δw,
//!
//! ```text
//!   ψ₂ = 2‖Δv‖² + 4γΔpᵀΔv + γ²(‖Δp‖² − D_s²) + 2Δpᵀ(Δu + Δw).
//! ```
//!
//! Each term is bounded below on the measured state alone (each bound holds for every error in
//! its ball, so their sum bounds the sum):
//! - ‖Δv‖² ≥ (‖Δv̂‖ − E_v)² when ‖Δv̂‖ ≥ E_v, else ≥ 0 — the exact minimum over the ball. As
//!   ‖Δv̂‖² − π_v: π_v = E_v(2‖Δv̂‖ − E_v), or ‖Δv̂‖² inside the ball;
//! - ΔpᵀΔv = (Δp̂ − e_p)ᵀ(Δv̂ − e_v) ≥ Δp̂ᵀΔv̂ − π_pv, π_pv = E_p‖Δv̂‖ + E_v‖Δp̂‖ + E_pE_v;
//! - ‖Δp‖² ≥ ‖Δp̂‖² − π_h, π_h = E_p(2‖Δp̂‖ − E_p) (or ‖Δp̂‖² when ‖Δp̂‖ < E_p): the barrier's
//!   zero moves out to D' = D_s + E_p — the "inflate D_s by the error bound" margin;
//! - 2ΔpᵀΔw ≥ −2D‖Δp‖ ≥ −2D(‖Δp̂‖ + E_p);
//! - 2ΔpᵀΔu = 2Δp̂ᵀΔu − 2e_pᵀΔu ≥ 2Δp̂ᵀΔu − 2E_p‖Δu‖.
//!
//! The last term is the only one in Δu that is not linear: ‖Δu‖ multiplies an error in the
//! row's *coefficient*. A box would bound it by √3(a_i + a_j), a large constant; skein instead
//! uses ‖x‖ ≤ |n̂ᵀx| + |t̂₁ᵀx| + |t̂₂ᵀx| = max over the eight s = ±n̂ ± t̂₁ ± t̂₂ of sᵀx for an
//! orthonormal frame (n̂, t̂₁, t̂₂) whose n̂ is along the row's coefficient ĉ. It needs no box,
//! is exact for inputs along n̂ and at most √3 too large elsewhere; inputs far enough along ĉ
//! meet all eight rows whenever ‖ĉ‖ > κ, so a pair's rows stay feasible (without a box) while
//! ‖Δp̂‖ > E_p. The sample row
//! −2Δp̂ᵀΔu + 2E_p‖Δu‖ ≤ k̂(0) becomes the eight linear rows
//!
//! ```text
//!   (−2Δp̂ + κ s)ᵀΔu ≤ k̂(0),   κ = 2E_p,
//!   k̂(0) = 2‖Δv̂‖² + 4γΔp̂ᵀΔv̂ + γ²(‖Δp̂‖² − D_s²) − [2π_v + 4γπ_pv + γ²π_h + 2D(‖Δp̂‖ + E_p)],
//! ```
//!
//! whose conjunction implies the true ψ₂ ≥ 0. With every margin 0 the penalty in brackets is 0
//! and κ = 0: one row, the plain one bit for bit.
//!
//! ## SPEC: the end-of-hold row (τ = dt)
//! Under the held Δu and a disturbance Δw(t) (any measurable one with ‖Δw‖ ≤ D, not only a
//! held one), let W₁(τ) = ∫₀^τ Δw, W₂(τ) = ∫₀^τ W₁ (‖W₁‖ ≤ Dτ, ‖W₂‖ ≤ Dτ²/2) and
//! P = Δp + Δvτ + ½Δuτ², V = Δv + Δuτ the undisturbed path from the true state. Then
//! Δp(τ) = P + W₂, Δv(τ) = V + W₁, and ψ₂(τ) is the undisturbed ψ₂⁰(τ) plus
//!
//! ```text
//!   4VᵀW₁ + 2‖W₁‖² + 2PᵀΔw + 2W₂ᵀΔu + 2W₂ᵀΔw + 4γ(PᵀW₁ + W₂ᵀV + W₂ᵀW₁) + γ²(2PᵀW₂ + ‖W₂‖²).
//! ```
//!
//! With ‖P‖ ≤ P̄ + V̄τ + ½‖Δu‖τ², ‖V‖ ≤ V̄ + ‖Δu‖τ, P̄ = ‖Δp̂‖ + E_p, V̄ = ‖Δv̂‖ + E_v, that is at least
//! −δ(τ) − D(6τ² + 4γτ³ + ½γ²τ⁴)‖Δu‖, with
//!
//! ```text
//!   δ(τ) = D[α(P̄ + V̄τ) + (4τ + 2γτ²)V̄] + D²τ²(1 + 2γτ),   α = 2 + 4γτ + γ²τ².
//! ```
//!
//! ψ₂⁰(τ) ≥ ℓ(τ) = α‖Δv‖² + εΔpᵀΔv + γ²(‖Δp‖² − D_s²) + (αΔp + βΔv)ᵀΔu on the true state
//! ([`super::SecondOrderTerms`]: its ‖Δu‖² terms are ≥ 0 and dropped), and the terms are bounded
//! as at the sample (α, ε, γ² > 0), the coefficient's error by ‖αe_p + βe_v‖ ≤ αE_p + βE_v. So
//! ψ₂(τ) ≥ k̂(τ) + ĉ(τ)ᵀΔu − κ(τ)‖Δu‖ with
//!
//! ```text
//!   ĉ(τ) = αΔp̂ + βΔv̂,   κ(τ) = αE_p + βE_v + D(6τ² + 4γτ³ + ½γ²τ⁴),
//!   k̂(τ) = α‖Δv̂‖² + εΔp̂ᵀΔv̂ + γ²(‖Δp̂‖² − D_s²) − [απ_v + επ_pv + γ²π_h + δ(τ)],
//! ```
//!
//! and the eight rows (−ĉ(τ) + κ(τ)s)ᵀΔu ≤ k̂(τ) imply the true ψ₂(τ) ≥ 0. At τ = 0 this is the
//! sample row above. skein enforces both ends, as for the plain barrier: ψ₂ ≥ 0 in between up to
//! the curvature of the bound between the two ends.
//!
//! ## Obstacles, floor and ceiling
//! An obstacle is the pair rows with one agent's errors (β_p, β_v, d) and the obstacle fixed.
//! A half-space h = nᵀp − c has no error in its coefficient: h ≥ nᵀp̂ − c − β_p,
//! nᵀv ≥ nᵀv̂ − β_v, and the disturbance adds nᵀΔw + 2γnᵀW₁ + γ²nᵀW₂ ≥ −d·q(τ),
//! q(τ) = 1 + 2γτ + ½γ²τ², so ψ₂(τ) ≥ q(τ)(nᵀu − d) + â₀ + â₁τ: the plain half-space rows on the
//! shifted state with d·q(τ) taken off each bound. The worst τ of the hold is the plain one, so
//! ψ₂ ≥ 0 holds over the whole hold exactly.

use super::cbf::{halfspace_rows, SecondOrderCbf};
use super::pairs::{raise, AgentAt, AgentRows, AgentShare, RowContext};
use super::{Barrier, CbfRow, Relative, RobustMargin, SafetySettings, Sensed};
use crate::Vec3;

/// Bounds on the errors of one relative state as the filter sees it: of a pair, twice each
/// agent's bound ([`RobustMargin::pair`]); of one agent against something fixed, its own
/// ([`RobustMargin::agent`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StateErrors {
    /// E_p ≥ ‖Δp̂ − Δp‖ (m).
    pub position_m: f64,
    /// E_v ≥ ‖Δv̂ − Δv‖ (m/s).
    pub velocity_mps: f64,
    /// D ≥ ‖Δw‖, the relative disturbance acceleration (m/s²).
    pub disturbance_mps2: f64,
}

/// The second-order barrier with robust margins (see the module docs): chosen by
/// [`SafetySettings::barrier`] when `safety.robust` is set with `cbf = "second-order"`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustSecondOrderCbf {
    /// Decay rate γ (1/s), > 0.
    pub gamma: f64,
    /// Each agent's error and disturbance bounds.
    pub margin: RobustMargin,
}

/// Eight unit-ball-covering vectors s = ±n̂ ± t̂₁ ± t̂₂ of an orthonormal frame with n̂ along `c`
/// (the world axes when c = 0), so that ‖x‖ ≤ max_s sᵀx. The set depends on c only up to sign:
/// the two agents of a pair, whose coefficients are opposite, build the same set.
fn cover(c: Vec3) -> [Vec3; 8] {
    let (n, t1, t2) = match c.try_normalize(0.0) {
        Some(n) => {
            // The axis least along n (chosen by |n| alone, so −c gives the same axis).
            let k = if n.x.abs() <= n.y.abs() && n.x.abs() <= n.z.abs() {
                0
            } else if n.y.abs() <= n.z.abs() {
                1
            } else {
                2
            };
            let t1 = n.cross(&Vec3::ith(k, 1.0)).normalize();
            (n, t1, n.cross(&t1))
        }
        None => (Vec3::x(), Vec3::y(), Vec3::z()),
    };
    let mut out = [Vec3::zeros(); 8];
    for (k, s) in out.iter_mut().enumerate() {
        let sign = |b: usize| if k & b == 0 { 1.0 } else { -1.0 };
        *s = n * sign(1) + t1 * sign(2) + t2 * sign(4);
    }
    out
}

impl RobustSecondOrderCbf {
    /// Appends the robust rows at `tau` (s) into the hold for the measured relative state
    /// `rel`, keep-out distance `dist` (m) and error bounds `e`: one row when κ(τ) = 0 (then
    /// the plain row with its bound lowered by the penalty), else the eight rows
    /// (−ĉ + κs)ᵀΔa ≤ k̂ (module docs). Returns how many rows it appended.
    pub fn rows_at(&self, rel: &Relative, dist: f64, tau: f64, e: StateErrors, out: &mut Vec<CbfRow>) -> usize {
        let plain = SecondOrderCbf { gamma: self.gamma }.row_at(rel, dist, tau);
        let (g, t) = (self.gamma, tau);
        let alpha = 2.0 + 4.0 * g * t + g * g * t * t;
        let beta = 6.0 * t + 6.0 * g * t * t + g * g * t * t * t;
        let eps = 4.0 * g + 2.0 * g * g * t;
        let (ep, ev, dd) = (e.position_m, e.velocity_mps, e.disturbance_mps2);
        let (np, nv) = (rel.dp.norm(), rel.dv.norm());
        // ‖Δv‖² ≥ ‖Δv̂‖² − π_v, ΔpᵀΔv ≥ Δp̂ᵀΔv̂ − π_pv, ‖Δp‖² ≥ ‖Δp̂‖² − π_h.
        let pi_v = if nv >= ev { ev * (2.0 * nv - ev) } else { rel.dv.norm_squared() };
        let pi_pv = ep * nv + ev * np + ep * ev;
        let pi_h = if np >= ep { ep * (2.0 * np - ep) } else { rel.dp.norm_squared() };
        let (pbar, vbar) = (np + ep, nv + ev);
        let delta = dd * (alpha * (pbar + vbar * t) + (4.0 * t + 2.0 * g * t * t) * vbar)
            + dd * dd * t * t * (1.0 + 2.0 * g * t);
        let kappa = alpha * ep + beta * ev + dd * t * t * (6.0 + 4.0 * g * t + 0.5 * g * g * t * t);
        let bound = plain.bound - (alpha * pi_v + eps * pi_pv + g * g * pi_h + delta);
        if kappa == 0.0 {
            out.push(CbfRow { coeff: plain.coeff, bound });
            return 1;
        }
        out.extend(cover(plain.coeff).iter().map(|s| CbfRow { coeff: plain.coeff + s * kappa, bound }));
        8
    }

    /// The rows at the sample and, when dt > 0, at the end of the hold; returns how many are
    /// the sample's.
    fn both_ends(&self, rel: &Relative, dist: f64, dt: f64, e: StateErrors, out: &mut Vec<CbfRow>) -> usize {
        let n0 = self.rows_at(rel, dist, 0.0, e, out);
        if dt > 0.0 {
            self.rows_at(rel, dist, dt, e, out);
        }
        n0
    }
}

impl Barrier for RobustSecondOrderCbf {
    fn name(&self) -> &'static str {
        "second-order"
    }

    /// The smallest true h of a pair consistent with the measured `rel`:
    /// (‖Δp̂‖ − E_p)₊² − D² (m²).
    fn h(&self, rel: &Relative, dist: f64, _accel: f64) -> f64 {
        let d = (rel.dp.norm() - self.margin.pair().position_m).max(0.0);
        d * d - dist * dist
    }

    /// A pair's rows on Δa = u_i − u_j, with the pair's errors ([`RobustMargin::pair`]); `accel`
    /// is not used (the ‖Δu‖ term needs no box).
    fn rows(&self, rel: &Relative, dist: f64, _accel: f64, dt: f64, out: &mut Vec<CbfRow>) {
        self.both_ends(rel, dist, dt, self.margin.pair(), out);
    }

    /// The default's rows with the sample's rows (all eight) marked as such, so that the brake
    /// split relaxes only end-of-hold rows.
    fn agent_pair_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        ui: Vec3,
        sensed: &[Sensed],
        share: &AgentShare,
        out: &mut AgentRows<'_>,
    ) -> f64 {
        let s = cx.settings;
        let e = self.margin.pair();
        let brake = -s.fallback_rate(cx.dt);
        let mut worst: f64 = 0.0;
        for sj in sensed {
            let rel = Relative { dp: me.p - sj.p, dv: me.v - sj.v };
            let dfall = rel.dv * brake;
            let start = out.rows.len();
            let n0 = self.both_ends(&rel, s.safety_distance_m, cx.dt, e, out.rows);
            for (k, row) in out.rows.iter_mut().enumerate().skip(start) {
                let r = share.take(*row, sj.index, dfall, k >= start + n0);
                raise(&mut worst, r.coeff.dot(&ui) - r.bound);
                *row = r;
                out.row_j.push(sj.index as u32);
            }
        }
        worst
    }

    /// The pair rows with one agent's errors ([`RobustMargin::agent`]).
    fn obstacle_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        centre: Vec3,
        radius: f64,
        out: &mut Vec<CbfRow>,
    ) -> usize {
        let rel = Relative { dp: me.p - centre, dv: me.v };
        self.both_ends(&rel, radius, cx.dt, self.margin.agent(), out)
    }

    /// The plain half-space rows on the state shifted by the errors along n, each bound lowered
    /// by d·q(τ) (module docs).
    fn halfspace_rows(&self, cx: &RowContext<'_>, me: AgentAt, n: Vec3, c: f64, out: &mut Vec<CbfRow>) -> usize {
        let m = self.margin;
        let before = out.len();
        let (p, v) = (me.p - n * m.position_error_m, me.v - n * m.velocity_error_mps);
        halfspace_rows(cx.settings.gamma, n, c, p, v, cx.dt, out);
        // coeff = −q(τ)·n, so q(τ) = −coeffᵀn (n a unit vector).
        for r in &mut out[before..] {
            r.bound += m.disturbance_mps2 * r.coeff.dot(&n);
        }
        1
    }

    /// The plain condition on the worst true state consistent with the measured one: closer
    /// by E_p and closing faster by E_v.
    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, dt: f64) -> bool {
        let e = self.margin.pair();
        SecondOrderCbf { gamma: self.gamma }.sensing_speed_ok(s, w + e.velocity_mps, re - e.position_m, dt)
    }
}

#[cfg(test)]
mod tests;
