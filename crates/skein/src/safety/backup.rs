//! Backup-policy barrier: "every agent brakes in a straight line to a stop" (pure maths; the
//! filter integration is separate).
//!
//! The braking-distance CBF ([`super::cbf::BrakingCbf`]) assumes each pair may brake with
//! a_i + a_j along its own axis; in a crowd an agent cannot give its whole box to several pairs,
//! and the joint QP can go infeasible. This barrier instead asks of each pair that their
//! *backup paths* keep D apart. Because one backup input per agent serves every pair at once, the
//! backup inputs satisfy every pair's row, every obstacle row and every box together.
//!
//! ## The backup and its paths
//! Agent i has position p_i (m), velocity v_i (m/s), speed s_i = ‖v_i‖, direction v̂_i = v_i/s_i
//! (v̂_i = 0 when s_i = 0) and a per-axis input box |u_i|∞ ≤ a_i, with a_i > 0 finite (m/s²).
//! Its backup input is
//!
//! ```text
//!   u_i^b = −a_i v̂_i            (0 once stopped),   ‖u_i^b‖∞ ≤ ‖u_i^b‖₂ = a_i,
//! ```
//!
//! so u^b is inside the box. Under it, v̂_i stays fixed and agent i stops at T_i = s_i/a_i:
//!
//! ```text
//!   p_i^b(τ) = p_i + v̂_i (s_i τ − ½ a_i τ²)     0 ≤ τ ≤ T_i   (= p_i + v_i τ − ½ a_i v̂_i τ²),
//!   p_i^b(τ) = p_i + s_i v_i / (2 a_i)           τ ≥ T_i      (its stopping point).
//! ```
//!
//! ## The barrier
//!
//! ```text
//!   Δ(τ) = p_i^b(τ) − p_j^b(τ),   F(x, τ) = ‖Δ(τ)‖²,   h(x) = min_{τ ≥ 0} F(x, τ) − D²   (m²).
//! ```
//!
//! h ≥ 0 exactly when the pair stays at least D apart if both start braking now. With
//! T_< ≤ T_> the sorted stop times, Δ is a quadratic in τ on \[0, T_<\] (both braking) and on
//! \[T_<, T_>\] (one stopped), and constant on \[T_>, ∞) (both stopped). Each agent's velocity is
//! continuous (it reaches 0 at its stop), so Δ and F are C¹ in τ. On a finite piece starting at
//! τ₀, Δ(τ₀ + σ) = Δ₀ + Wσ + ½Aσ² (W, A the relative velocity and deceleration there) and
//!
//! ```text
//!   g(σ) = ½ F'(τ₀ + σ) = Δᵀ Δ' = Δ₀ᵀW + (‖W‖² + Δ₀ᵀA) σ + (3/2) WᵀA σ² + ½ ‖A‖² σ³
//! ```
//!
//! is a cubic. Its turning points (roots of the quadratic g') split the piece into intervals on
//! which g is monotone; on every interval whose ends differ in sign a safeguarded Newton–bisection
//! finds the root to rounding. The candidates are τ = 0, T_<, T_> and those roots; F is monotone
//! between consecutive candidates, so the smallest F over them is the exact minimum, and the
//! candidates that are no larger than their neighbours are exactly the local minimisers. The
//! minimum of F is evaluated from the paths themselves, not the polynomial.
//!
//! ## Invariance under the backup
//! The backup is time-invariant feedback, so the backup path from x(t) is the tail of the one
//! from x(0): F(x(t), σ) = F(x(0), t + σ) for every σ ≥ 0. Hence
//! h(x(t)) = min_{τ ≥ t} F(x(0), τ) − D² ≥ h(x(0)): under u^b, h never decreases. Differentiating
//! the tail identity at t = 0 gives, for every σ,
//!
//! ```text
//!   ∇ₓF(x, σ) · f(x, u^b) = ∂F/∂τ (x, σ).                                            (★)
//! ```
//!
//! ## The row (Danskin's theorem)
//! The Jacobian of a backup path in the agent's own velocity is symmetric, J_i(τ) = ∂p_i^b/∂v_i:
//!
//! ```text
//!   J_i(τ) = τ I − (a_i τ² / (2 s_i)) (I − v̂_i v̂_iᵀ)     τ < T_i   (braking),
//!   J_i(τ) = (s_i / (2 a_i)) (I + v̂_i v̂_iᵀ)               τ ≥ T_i   (stopped),
//! ```
//!
//! (from ∂v̂/∂v = (I − v̂v̂ᵀ)/s and ∂(s v)/∂v = s(I + v̂v̂ᵀ)); the two agree at τ = T_i, and
//! ‖J_i‖ ≤ s_i/a_i → 0 as v_i → 0, so p^b is C¹ in the state with J_i = 0 at v_i = 0 (units s).
//! F is C¹ in (x, τ) and constant for τ ≥ T_>, so Danskin's theorem applies on \[0, T_>\]: where
//! the argmin τ* is unique, with Δ* = Δ(τ*),
//!
//! ```text
//!   ḣ = 2Δ*ᵀ(v_i − v_j) + 2 (J_i(τ*)Δ*)ᵀ u_i − 2 (J_j(τ*)Δ*)ᵀ u_j,
//! ```
//!
//! and ḣ ≥ −γh (γh a linear class-K function, γ > 0 in 1/s) is the row [`PairRow`]
//!
//! ```text
//!   coeff_iᵀ u_i + coeff_jᵀ u_j ≤ bound,   coeff_i = −2 J_i(τ*) Δ*,  coeff_j = 2 J_j(τ*) Δ*,
//!                                         bound = 2Δ*ᵀ(v_i − v_j) + γ h.
//! ```
//!
//! Note coeff_j ≠ −coeff_i unless J_i(τ*) = J_j(τ*): unlike [`super::cbf`] the row is *not* a row
//! on Δa = u_i − u_j alone.
//!
//! **The guarantee.** By (★), the backup's slack in the row of any local minimiser τ_c of
//! F(x, ·) (with value h_c = F(x, τ_c) − D² ≥ h) is
//!
//! ```text
//!   bound − coeff_iᵀu_i^b − coeff_jᵀu_j^b = ∂F/∂τ(τ_c) + γ h_c = γ h_c   (interior or tail),
//!                                                               ≥ γ h_c   (τ_c = 0),
//! ```
//!
//! which is ≥ 0 whenever h ≥ 0. So with h ≥ 0 for every pair and obstacle, u^b satisfies every
//! row at once and is inside every box: the centralized QP (rows + box) is feasible, and so is
//! every agent's own QP if each pair's bound is split around (u_i^b, u_j^b) ([`split`]).
//! Conditions: a_i finite and > 0 (the box), u^b inside the box (shown above), γh linear.
//!
//! **Ties.** h is a minimum of C¹ functions, so at several argmins it is only directionally
//! differentiable: h'(x; d) = min over the argmins of ∇ₓF(x, τ*)·d. Then ḣ ≥ −γh needs the row
//! of *every* argmin; one row alone is necessary, not sufficient.
//! - [`BackupBarrier::pair_row`] returns the row of the *smallest* τ whose F is within rounding
//!   ([`PairMin`] documents the tolerance) of the minimum: deterministic and one of the valid
//!   linearisations (a Clarke-gradient element), but alone not the whole condition at a tie.
//! - [`BackupBarrier::pair_rows`] returns one row per local minimiser, each with its own value
//!   h_c. By the guarantee above u^b satisfies all of them, so adding them all keeps the QP
//!   feasible and enforces the full condition at isolated ties and as a new minimum takes over.
//!   This is what a filter should enforce.
//! - A *plateau* (Δ constant on an interval) happens when v_i = v_j and a_i = a_j — a lockstep
//!   pair, e.g. a formation cruising. Then every τ ∈ [0, T] is an argmin; `pair_rows` returns the
//!   rows of its two ends (τ = 0, whose coefficients are 0, and τ = T), which cover the condition
//!   when the pair is in line or side by side but not in general. The tie breaks after one hold
//!   (Δv = Δu·dt), so what is lost is O(dt²) per step, like the sample-and-hold error below.
//!
//! Rows whose argmin is τ* = 0 (the pair separating, or at the same point) have
//! coeff_i = coeff_j = 0, as does every row of a pair with both agents stopped: ḣ does not depend
//! on u to first order there (relative degree 2). Such a row reads 0 ≤ bound; it holds whenever
//! h ≥ 0 and is infeasible (no u helps) when h < 0 and the pair is closing.
//!
//! ## Obstacles, floor and ceiling
//! A sphere (centre c, radius r) is agent j fixed at c with v_j = 0 ([`BackupBarrier::sphere_min`];
//! h in m², one coefficient vector on u_i). A half-space nᵀp ≥ c (floor z ≥ z_min: n = e_z,
//! c = z_min; ceiling z ≤ z_max: n = −e_z, c = −z_max) uses F(τ) = nᵀp_i^b(τ) − c, linear in p
//! (h in m). The backup path is a straight segment travelled forwards, so its minimum is at an
//! end: at τ* = 0 when nᵀv > 0, else at the stopping point τ* = T_i, giving
//! h = nᵀp − c + min(0, nᵀv) s/(2a) and the row −(J_i(τ*)n)ᵀu ≤ nᵀv + γh. At the tie nᵀv = 0
//! (moving parallel to the plane, every τ an argmin) the stopping-point row is used: it is the
//! binding one of all the argmins' rows (theirs are (τ − aτ²/2s)·nᵀu ≥ −γh, and that factor is
//! largest at τ = T), so it is the exact condition there. Under u^b its slack is exactly γh.
//!
//! ## Sample-and-hold
//! The filter enforces the rows at samples with u held for dt. Over one hold with inputs in the
//! boxes a pair closes by at most ‖Δv‖dt + ½‖u_i − u_j‖₂dt² ≤ ‖Δv‖dt + ½√3(a_i + a_j)dt², since
//! ‖u‖₂ ≤ √3‖u‖∞. The barrier is therefore evaluated with the inflated distance
//!
//! ```text
//!   D' = D + ‖v_i − v_j‖ dt + ½ √3 (a_i + a_j) dt²,
//! ```
//!
//! ([`hold_distance`]), and h(x; D') ≥ 0 at a sample ⇒ ‖p_i − p_j‖ ≥ D' at the sample (τ = 0 is one of the τ of the
//! minimum) ⇒ ‖p_i(t) − p_j(t)‖ ≥ D for the whole next hold. Likewise r' = r + ‖v_i‖dt +
//! ½√3 a_i dt² for spheres ([`hold_radius`]) and c' = c + max(0, −nᵀv)dt + ½‖n‖₁ a_i dt² for
//! half-spaces ([`hold_offset`]). This matches the braking barrier's `inflated` distance.
//! What it does *not* give: the rows are first-order conditions at the sample, so h(x; D') at
//! the next sample may be below what ḣ ≥ −γh predicts by O(dt²) (and D' itself moves by at most
//! √3(a_i + a_j)dt² per step, its Δv changing by Δu·dt). Holding the exact discrete backup
//! (u = −min(a_i, s_i/dt)·v̂_i, so that the last step stops exactly) keeps every path identical
//! to the continuous backup except in its last step, whose stop lies at most a_i dt²/8 further
//! on: √(h + D²) then loses at most (a_i + a_j)dt²/8 per pair (tested below).

use super::cbf::CbfRow;
use super::pairs::{AgentAt, AgentRows, AgentShare, JointRows, RowContext};
use super::{SafetySettings, Sensed, ShareRule};
use crate::Vec3;

/// Caller mistakes in building a [`BackupAgent`] or a [`BackupBarrier`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackupError {
    /// A parameter out of range.
    #[error("backup barrier: {name} = {value} is invalid: {why}")]
    Bad {
        /// Which parameter.
        name: &'static str,
        /// The offending value (a component, for vectors).
        value: f64,
        /// What it must be.
        why: &'static str,
    },
}

/// One agent as the backup barrier sees it: position p (m), velocity v (m/s) and braking
/// authority a (m/s²), the per-axis bound |u|∞ ≤ a. Built by [`BackupAgent::new`], which checks
/// that a is finite and > 0: the backup needs a box (a = ∞ has no stopping path).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackupAgent {
    p: Vec3,
    v: Vec3,
    a: f64,
    /// s = ‖v‖ (m/s).
    s: f64,
    /// v̂ = v/s, or 0 when s = 0.
    dir: Vec3,
}

impl BackupAgent {
    /// The agent at position `p` (m) with velocity `v` (m/s) and box `|u|∞ ≤ a` (m/s²).
    /// Errors unless p and v are finite and a is finite and > 0.
    pub fn new(p: Vec3, v: Vec3, a: f64) -> Result<Self, BackupError> {
        if !(a.is_finite() && a > 0.0) {
            return Err(BackupError::Bad {
                name: "a",
                value: a,
                why: "must be finite and > 0 (the backup needs a box)",
            });
        }
        for (name, x) in [("p", p), ("v", v)] {
            if let Some(&c) = x.iter().find(|c| !c.is_finite()) {
                return Err(BackupError::Bad { name, value: c, why: "must be finite" });
            }
        }
        Ok(Self::unchecked(p, v, a))
    }

    fn unchecked(p: Vec3, v: Vec3, a: f64) -> Self {
        let s = v.norm();
        let dir = if s > 0.0 { v / s } else { Vec3::zeros() };
        Self { p, v, a, s, dir }
    }

    /// A fixed point (an obstacle's centre): v = 0; its a is never used.
    fn fixed(p: Vec3) -> Self {
        Self::unchecked(p, Vec3::zeros(), 1.0)
    }

    /// Position p (m).
    pub fn p(&self) -> Vec3 {
        self.p
    }

    /// Velocity v (m/s).
    pub fn v(&self) -> Vec3 {
        self.v
    }

    /// Braking authority a (m/s²), the box |u|∞ ≤ a.
    pub fn a(&self) -> f64 {
        self.a
    }

    /// Stop time T = ‖v‖/a (s) under the backup.
    pub fn stop_time(&self) -> f64 {
        self.s / self.a
    }

    /// Stopping point p + ‖v‖v/(2a) (m).
    pub fn stop_point(&self) -> Vec3 {
        self.p + self.dir * (self.s * self.s / (2.0 * self.a))
    }

    /// The backup input u^b = −a·v̂ (m/s²), 0 when stopped; inside the box.
    pub fn backup_input(&self) -> Vec3 {
        -self.dir * self.a
    }

    /// The backup input to hold for a step of `dt` (s): −min(a, ‖v‖/dt)·v̂ (m/s²), which stops
    /// the agent exactly at the end of its last step instead of overshooting zero speed.
    pub fn backup_input_held(&self, dt: f64) -> Vec3 {
        -self.dir * self.a.min(self.s / dt)
    }

    /// The backup path p^b(τ) (m) at `tau` ≥ 0 (s).
    pub fn path(&self, tau: f64) -> Vec3 {
        if tau >= self.stop_time() {
            self.stop_point()
        } else {
            self.p + self.dir * (self.s * tau - 0.5 * self.a * tau * tau)
        }
    }

    /// The backup velocity at `tau` (m/s).
    fn path_velocity(&self, tau: f64) -> Vec3 {
        if tau >= self.stop_time() {
            Vec3::zeros()
        } else {
            self.dir * (self.s - self.a * tau)
        }
    }

    /// The backup acceleration on a piece starting at `tau` (m/s²).
    fn path_accel(&self, tau: f64) -> Vec3 {
        if tau >= self.stop_time() {
            Vec3::zeros()
        } else {
            -self.dir * self.a
        }
    }

    /// J(τ)x with J(τ) = ∂p^b(τ)/∂v (s), see the module docs; J is symmetric and 0 at v = 0.
    pub fn path_jacobian_times(&self, tau: f64, x: Vec3) -> Vec3 {
        if self.s == 0.0 {
            return Vec3::zeros();
        }
        let (alpha, beta) = if tau < self.stop_time() {
            let k = self.a * tau * tau / (2.0 * self.s);
            (tau - k, k)
        } else {
            let k = self.s / (2.0 * self.a);
            (k, k)
        };
        x * alpha + self.dir * (beta * self.dir.dot(&x))
    }
}

/// Which agents are still braking at the argmin τ* (an agent with τ* ≥ T counts as stopped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Piece {
    /// τ* < T_i and τ* < T_j.
    BothBraking,
    /// Agent i braking, j stopped (always the case against a sphere while i moves).
    IBraking,
    /// Agent j braking, i stopped.
    JBraking,
    /// τ* ≥ T_i and τ* ≥ T_j (also: both already stopped, where τ* = 0).
    BothStopped,
}

/// The minimum of F(τ) = ‖Δ(τ)‖² over τ ≥ 0 for a pair (or an agent and a sphere).
///
/// τ* is the smallest candidate whose F lies within the rounding tolerance
/// 64ε·L(L + ‖p_i‖∞ + ‖p_j‖∞) of the least (L = ‖Δp‖ + both stopping distances + D, ε the
/// machine epsilon), so `h` may exceed the exact minimum by at most that much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairMin {
    /// h = ‖Δ(τ*)‖² − D² (m²).
    pub h: f64,
    /// τ* (s), in [0, max(T_i, T_j)].
    pub tau: f64,
    /// Δ* = p_i^b(τ*) − p_j^b(τ*) (m).
    pub delta: Vec3,
    /// Which piece τ* lies on.
    pub piece: Piece,
}

/// A pair's row `coeff_iᵀu_i + coeff_jᵀu_j ≤ bound`, the condition ḣ ≥ −γh (module docs):
/// coeff_i = −2J_i(τ*)Δ*, coeff_j = 2J_j(τ*)Δ* (m·s), bound = 2Δ*ᵀ(v_i − v_j) + γh (m²/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRow {
    /// Coefficient on u_i (m·s).
    pub coeff_i: Vec3,
    /// Coefficient on u_j (m·s).
    pub coeff_j: Vec3,
    /// Right-hand side (m²/s).
    pub bound: f64,
    /// The τ of the linearisation (s).
    pub tau: f64,
}

impl PairRow {
    /// bound − coeff_iᵀu_i − coeff_jᵀu_j (m²/s): ≥ 0 iff (u_i, u_j) meets the row.
    pub fn slack(&self, u_i: Vec3, u_j: Vec3) -> f64 {
        self.bound - self.coeff_i.dot(&u_i) - self.coeff_j.dot(&u_j)
    }
}

/// The minimum of F(τ) = nᵀp^b(τ) − c over τ ≥ 0 for a half-space nᵀp ≥ c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfspaceMin {
    /// h = nᵀp^b(τ*) − c (m; for a unit n, the signed clearance of the backup path).
    pub h: f64,
    /// τ* (s): 0 when nᵀv > 0, else the stop time T.
    pub tau: f64,
}

/// The backup-policy barrier (module docs) with decay rate γ for the row ḣ ≥ −γh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackupBarrier {
    /// Decay rate γ (1/s), finite and > 0.
    pub gamma: f64,
}

/// Up to 3 candidates at piece ends plus ≤ 3 roots on each of 2 pieces.
const MAX_CANDIDATES: usize = 12;

#[derive(Debug, Clone, Copy)]
struct Candidate {
    tau: f64,
    f: f64,
    delta: Vec3,
}

/// The candidates for the minimum of F over τ ≥ 0, in increasing τ (module docs).
struct Candidates {
    items: [Candidate; MAX_CANDIDATES],
    len: usize,
    /// Rounding tolerance on F (m²).
    tol: f64,
    /// Index of the chosen argmin.
    best: usize,
}

impl Candidates {
    fn slice(&self) -> &[Candidate] {
        &self.items[..self.len]
    }

    /// Whether candidate k is no larger than its neighbours (within `tol`): a local minimiser.
    fn is_local_min(&self, k: usize) -> bool {
        let c = self.slice();
        (k == 0 || c[k].f <= c[k - 1].f + self.tol) && (k + 1 == c.len() || c[k].f <= c[k + 1].f + self.tol)
    }
}

/// Solves the minimum of ‖p_i^b(τ) − p_j^b(τ)‖² over τ ≥ 0 (module docs).
fn candidates(i: &BackupAgent, j: &BackupAgent, dist: f64) -> Candidates {
    let (ti, tj) = (i.stop_time(), j.stop_time());
    let (t_lo, t_hi) = (ti.min(tj), ti.max(tj));
    // Candidates closer than `merge` (s) are one point (F differs by rounding between them): a
    // root is dropped next to an earlier candidate, and a piece end replaces a root just before
    // it. This matters at T_>, where g = 0 exactly and rounding may report a root next to it
    // (which would otherwise pass for a second local minimum). τ = 0 is always kept.
    let merge = 1e-12 * t_hi;
    let mut taus = [0.0; MAX_CANDIDATES];
    let mut n = 1;
    let mut push = |t: f64, is_end: bool, taus: &mut [f64; MAX_CANDIDATES]| {
        if t - taus[n - 1] <= merge && !(is_end && n == 1) {
            if is_end {
                taus[n - 1] = t;
            }
        } else if n < MAX_CANDIDATES {
            taus[n] = t;
            n += 1;
        } else {
            debug_assert!(false, "more candidates than the cubic allows");
        }
    };
    for (t0, t1) in [(0.0, t_lo), (t_lo, t_hi)] {
        if t1 > t0 {
            let d0 = i.path(t0) - j.path(t0);
            let w = i.path_velocity(t0) - j.path_velocity(t0);
            let acc = i.path_accel(t0) - j.path_accel(t0);
            piece_roots(d0, w, acc, t1 - t0, |s| push((t0 + s).clamp(t0, t1), false, &mut taus));
            push(t1, true, &mut taus);
        }
    }
    let dp = i.p - j.p;
    let l = dp.norm() + i.s * i.s / (2.0 * i.a) + j.s * j.s / (2.0 * j.a) + dist;
    let tol = 64.0 * f64::EPSILON * l * (l + i.p.amax() + j.p.amax());
    let blank = Candidate { tau: 0.0, f: 0.0, delta: Vec3::zeros() };
    let mut out = Candidates { items: [blank; MAX_CANDIDATES], len: n, tol, best: 0 };
    let mut fmin = f64::INFINITY;
    for (item, &tau) in out.items.iter_mut().zip(&taus[..n]) {
        let delta = i.path(tau) - j.path(tau);
        let f = delta.norm_squared();
        *item = Candidate { tau, f, delta };
        fmin = fmin.min(f);
    }
    out.best = out.slice().iter().position(|c| c.f <= fmin + tol).unwrap_or(0);
    out
}

/// Calls `found(σ)` for each root σ ∈ (0, len), increasing, of g(σ) = ΔᵀΔ' with
/// Δ(σ) = d0 + wσ + ½accσ² (a cubic; module docs). Roots at the ends are not reported.
fn piece_roots(d0: Vec3, w: Vec3, acc: Vec3, len: f64, mut found: impl FnMut(f64)) {
    let g = |s: f64| (d0 + w * s + acc * (0.5 * s * s)).dot(&(w + acc * s));
    let dg = |s: f64| (w + acc * s).norm_squared() + (d0 + w * s + acc * (0.5 * s * s)).dot(&acc);
    // g'(σ) = q0 + q1σ + q2σ²: its roots split [0, len] into intervals where g is monotone.
    let (q0, q1, q2) = (w.norm_squared() + d0.dot(&acc), 3.0 * w.dot(&acc), 1.5 * acc.norm_squared());
    let mut breaks = [0.0, len, len, len];
    let mut nb = 1;
    for r in quadratic_roots(q2, q1, q0) {
        if r > 0.0 && r < len {
            breaks[nb] = r;
            nb += 1;
        }
    }
    breaks[1..nb].sort_by(f64::total_cmp);
    breaks[nb] = len;
    let mut lo = 0.0;
    let mut g_lo = g(0.0);
    for &hi in &breaks[1..=nb] {
        if hi <= lo {
            continue;
        }
        let g_hi = g(hi);
        if g_lo == 0.0 && lo > 0.0 {
            found(lo);
        }
        if (g_lo < 0.0 && g_hi > 0.0) || (g_lo > 0.0 && g_hi < 0.0) {
            found(bracketed_root(&g, &dg, lo, hi, g_lo));
        }
        lo = hi;
        g_lo = g_hi;
    }
}

/// The real roots of q2σ² + q1σ + q0 (stable form), NaN in place of a missing root.
fn quadratic_roots(q2: f64, q1: f64, q0: f64) -> [f64; 2] {
    const NONE: f64 = f64::NAN;
    if q2 == 0.0 {
        return if q1 != 0.0 { [-q0 / q1, NONE] } else { [NONE, NONE] };
    }
    let disc = q1 * q1 - 4.0 * q2 * q0;
    if disc < 0.0 {
        return [NONE, NONE];
    }
    let r = -0.5 * (q1 + disc.sqrt().copysign(q1));
    if r == 0.0 {
        return [0.0, NONE];
    }
    [r / q2, q0 / r]
}

/// A root of g in (lo, hi), where g(lo) = `g_lo` and g(hi) have opposite signs: Newton steps
/// from the midpoint, replaced by bisection whenever they leave the bracket or fail to halve it.
fn bracketed_root(g: &impl Fn(f64) -> f64, dg: &impl Fn(f64) -> f64, lo: f64, hi: f64, g_lo: f64) -> f64 {
    let (mut a, mut b) = (lo, hi);
    let mut x = 0.5 * (a + b);
    let mut width = b - a;
    for _ in 0..200 {
        let gx = g(x);
        if gx == 0.0 {
            return x;
        }
        if (gx < 0.0) == (g_lo < 0.0) {
            a = x;
        } else {
            b = x;
        }
        if b - a <= 2.0 * f64::EPSILON * b.abs().max(a.abs()) {
            return 0.5 * (a + b);
        }
        let newton = x - gx / dg(x);
        let halved = b - a <= 0.5 * width;
        width = b - a;
        let next = if newton > a && newton < b && halved { newton } else { 0.5 * (a + b) };
        if (next - x).abs() <= f64::EPSILON * x.abs() {
            return next;
        }
        x = next;
    }
    x
}

impl BackupBarrier {
    /// Checks γ (finite, > 0).
    pub fn validate(&self) -> Result<(), BackupError> {
        if self.gamma.is_finite() && self.gamma > 0.0 {
            Ok(())
        } else {
            Err(BackupError::Bad { name: "gamma", value: self.gamma, why: "must be finite and > 0" })
        }
    }

    /// h = min_τ ‖p_i^b(τ) − p_j^b(τ)‖² − D² (m²), its argmin and piece, for keep-out distance
    /// `dist` = D (m, finite, ≥ 0; pass [`hold_distance`] for a sampled filter).
    pub fn pair_min(i: &BackupAgent, j: &BackupAgent, dist: f64) -> PairMin {
        debug_assert!(dist.is_finite() && dist >= 0.0);
        let c = candidates(i, j, dist);
        Self::pair_min_at(i, j, dist, &c.slice()[c.best])
    }

    fn pair_min_at(i: &BackupAgent, j: &BackupAgent, dist: f64, c: &Candidate) -> PairMin {
        let piece = match (c.tau < i.stop_time(), c.tau < j.stop_time()) {
            (true, true) => Piece::BothBraking,
            (true, false) => Piece::IBraking,
            (false, true) => Piece::JBraking,
            (false, false) => Piece::BothStopped,
        };
        PairMin { h: c.f - dist * dist, tau: c.tau, delta: c.delta, piece }
    }

    fn row_at(&self, i: &BackupAgent, j: &BackupAgent, m: &PairMin) -> PairRow {
        PairRow {
            coeff_i: -i.path_jacobian_times(m.tau, m.delta) * 2.0,
            coeff_j: j.path_jacobian_times(m.tau, m.delta) * 2.0,
            bound: 2.0 * m.delta.dot(&(i.v - j.v)) + self.gamma * m.h,
            tau: m.tau,
        }
    }

    /// The row of the condition d/dt F(x, τ) ≥ −γ(F(x, τ) − D²) at a fixed `tau` (s), with Δ(τ):
    /// one of the conditions whose minimum over τ is the barrier's, for covering a flat or
    /// shifting minimum between its candidates.
    pub fn row_at_tau(&self, i: &BackupAgent, j: &BackupAgent, dist: f64, tau: f64) -> (PairRow, Vec3) {
        let delta = i.path(tau) - j.path(tau);
        let m = PairMin { h: delta.norm_squared() - dist * dist, tau, delta, piece: Piece::BothBraking };
        (self.row_at(i, j, &m), delta)
    }

    /// The minimum and the Danskin row at τ* ([`PairRow`]; at a tie the smallest τ*, see the
    /// module docs — prefer [`Self::pair_rows`] in a filter).
    pub fn pair_row(&self, i: &BackupAgent, j: &BackupAgent, dist: f64) -> (PairMin, PairRow) {
        let m = Self::pair_min(i, j, dist);
        (m, self.row_at(i, j, &m))
    }

    /// Appends one row per local minimiser of F(x, ·), the global one (that of
    /// [`Self::pair_row`]) first, each with its own value h_c ≥ h; returns the global minimum.
    /// u^b meets every one of them with slack ≥ γh_c (module docs).
    pub fn pair_rows(&self, i: &BackupAgent, j: &BackupAgent, dist: f64, out: &mut Vec<PairRow>) -> PairMin {
        self.each_row(i, j, dist, |r| out.push(r))
    }

    /// Calls `row` for the row of every local minimiser, the global one first (what
    /// [`Self::pair_rows`] collects, without a vector), with Δ* of that minimiser.
    pub fn each_pair_row(
        &self,
        i: &BackupAgent,
        j: &BackupAgent,
        dist: f64,
        mut row: impl FnMut(PairRow, Vec3),
    ) -> PairMin {
        let c = candidates(i, j, dist);
        let best = Self::pair_min_at(i, j, dist, &c.slice()[c.best]);
        row(self.row_at(i, j, &best), best.delta);
        for k in 0..c.len {
            if k != c.best && c.is_local_min(k) {
                let m = Self::pair_min_at(i, j, dist, &c.slice()[k]);
                row(self.row_at(i, j, &m), m.delta);
            }
        }
        best
    }

    /// Calls `row` for the row of every local minimiser, the global one first.
    fn each_row(&self, i: &BackupAgent, j: &BackupAgent, dist: f64, mut row: impl FnMut(PairRow)) -> PairMin {
        debug_assert!(dist.is_finite() && dist >= 0.0);
        let c = candidates(i, j, dist);
        let best = Self::pair_min_at(i, j, dist, &c.slice()[c.best]);
        row(self.row_at(i, j, &best));
        for k in 0..c.len {
            if k != c.best && c.is_local_min(k) {
                let m = Self::pair_min_at(i, j, dist, &c.slice()[k]);
                row(self.row_at(i, j, &m));
            }
        }
        best
    }

    /// h = min_τ ‖p_i^b(τ) − centre‖² − radius² (m²) for a sphere of `radius` (m) at `centre`
    /// (m); [`PairMin::piece`] is `IBraking` or `BothStopped`.
    pub fn sphere_min(i: &BackupAgent, centre: Vec3, radius: f64) -> PairMin {
        Self::pair_min(i, &BackupAgent::fixed(centre), radius)
    }

    /// The sphere's row `coeffᵀu_i ≤ bound` (coeff m·s, bound m²/s) at τ*.
    pub fn sphere_row(&self, i: &BackupAgent, centre: Vec3, radius: f64) -> (PairMin, CbfRow) {
        let (m, r) = self.pair_row(i, &BackupAgent::fixed(centre), radius);
        (m, CbfRow { coeff: r.coeff_i, bound: r.bound })
    }

    /// Appends the sphere's row at every local minimiser (as [`Self::pair_rows`]).
    pub fn sphere_rows(&self, i: &BackupAgent, centre: Vec3, radius: f64, out: &mut Vec<CbfRow>) -> PairMin {
        self.each_row(i, &BackupAgent::fixed(centre), radius, |r| out.push(CbfRow { coeff: r.coeff_i, bound: r.bound }))
    }

    /// h = min_τ nᵀp^b(τ) − c (m) for the half-space nᵀp ≥ c (n dimensionless, c in m).
    pub fn halfspace_min(i: &BackupAgent, n: Vec3, c: f64) -> HalfspaceMin {
        if i.s > 0.0 && n.dot(&i.v) <= 0.0 {
            HalfspaceMin { h: n.dot(&i.stop_point()) - c, tau: i.stop_time() }
        } else {
            HalfspaceMin { h: n.dot(&i.p) - c, tau: 0.0 }
        }
    }

    /// The half-space row `coeffᵀu_i ≤ bound` (coeff s, bound m/s): −(J(τ*)n)ᵀu ≤ nᵀv + γh,
    /// with the stopping point as τ* at the tie nᵀv = 0 (module docs).
    pub fn halfspace_row(&self, i: &BackupAgent, n: Vec3, c: f64) -> (HalfspaceMin, CbfRow) {
        let m = Self::halfspace_min(i, n, c);
        let row = CbfRow { coeff: -i.path_jacobian_times(m.tau, n), bound: n.dot(&i.v) + self.gamma * m.h };
        (m, row)
    }

    /// The floor z ≥ `z_min` (m) as [`Self::halfspace_row`] with n = e_z.
    pub fn floor_row(&self, i: &BackupAgent, z_min: f64) -> (HalfspaceMin, CbfRow) {
        self.halfspace_row(i, Vec3::z(), z_min)
    }

    /// The ceiling z ≤ `z_max` (m) as [`Self::halfspace_row`] with n = −e_z, c = −z_max.
    pub fn ceiling_row(&self, i: &BackupAgent, z_max: f64) -> (HalfspaceMin, CbfRow) {
        self.halfspace_row(i, -Vec3::z(), -z_max)
    }
}

/// The row `row` of a pair with its hold term: the part of h's change over one hold that the
/// held input makes through position. Along a held (u_i, u_j), h(x(dt)) = h + dt·ḣ + ½dt²·ḧ + …
/// and ḧ holds 2Δ*ᵀ(u_i − u_j); so the condition h(x(dt)) ≥ (1 − γ·dt)·h, to second order in dt
/// in the input, reads ḣ + dt·Δ*ᵀ(u_i − u_j) ≥ −γh: coeff_i − dt·Δ*, coeff_j + dt·Δ*. Without
/// it a stopped agent's input would not enter its rows at all (J = 0 at v = 0) and it could
/// creep into a neighbour one hold at a time. `delta` = Δ* at the row's τ (m), `dt` (s).
pub fn with_hold_term(row: PairRow, delta: Vec3, dt: f64) -> PairRow {
    PairRow { coeff_i: row.coeff_i - delta * dt, coeff_j: row.coeff_j + delta * dt, ..row }
}

/// The inflated distance D' = D + ‖v_i − v_j‖dt + ½√3(a_i + a_j)dt² (m) for keep-out `dist`
/// = D (m) and hold `dt` (s): h(x; D') ≥ 0 at a sample ⇒ ‖p_i − p_j‖ ≥ D over the next hold,
/// for any inputs in the boxes (module docs, "Sample-and-hold").
pub fn hold_distance(i: &BackupAgent, j: &BackupAgent, dist: f64, dt: f64) -> f64 {
    dist + (i.v - j.v).norm() * dt + 0.5 * 3f64.sqrt() * (i.a + j.a) * dt * dt
}

/// The inflated sphere radius r' = r + ‖v_i‖dt + ½√3 a_i dt² (m) for `radius` r (m), hold `dt` (s).
pub fn hold_radius(i: &BackupAgent, radius: f64, dt: f64) -> f64 {
    radius + i.s * dt + 0.5 * 3f64.sqrt() * i.a * dt * dt
}

/// The offset δ (m) to add to c of a half-space nᵀp ≥ c for a hold `dt` (s):
/// δ = max(0, −nᵀv)dt + ½‖n‖₁ a dt² (nᵀu ≤ ‖n‖₁‖u‖∞), so h(x; c + δ) ≥ 0 at a sample ⇒
/// nᵀp ≥ c over the next hold.
pub fn hold_offset(i: &BackupAgent, n: Vec3, dt: f64) -> f64 {
    (-n.dot(&i.v)).max(0.0) * dt + 0.5 * n.lp_norm(1) * i.a * dt * dt
}

/// Splits a pair's row around the backup inputs `ub_i`, `ub_j` (m/s²) for decentralized
/// filtering: with m = [`PairRow::slack`]`(ub_i, ub_j)` (m²/s), agent i keeps
/// coeff_iᵀu_i ≤ coeff_iᵀu_i^b + ρm and agent j keeps coeff_jᵀu_j ≤ coeff_jᵀu_j^b + (1 − ρ)m,
/// ρ = `share` ∈ [0, 1]. The two bounds add up to the pair's, so the pair row holds when both
/// do; when m ≥ 0 (guaranteed at h ≥ 0, module docs) each agent's backup meets its own half.
/// Both agents compute the same split: [`BackupBarrier::pair_min`] is exactly mirror-symmetric.
pub fn split(row: &PairRow, ub_i: Vec3, ub_j: Vec3, share: f64) -> (CbfRow, CbfRow) {
    let m = row.slack(ub_i, ub_j);
    (
        CbfRow { coeff: row.coeff_i, bound: row.coeff_i.dot(&ub_i) + share * m },
        CbfRow { coeff: row.coeff_j, bound: row.coeff_j.dot(&ub_j) + (1.0 - share) * m },
    )
}

/// The backup barrier against a fixed point — how the filter uses it for obstacles through
/// [`super::Barrier`]: `rel` is the agent's position relative to the obstacle's centre and its
/// own velocity, `dist` the obstacle's radius, `accel` the agent's own bound a_i. The rows are
/// [`BackupBarrier::sphere_rows`] at the radius inflated for the hold ([`hold_radius`]), with
/// the hold term ([`with_hold_term`]). Pairs
/// of agents need both agents' velocities and bounds, so the filter builds them with
/// [`BackupBarrier::pair_rows`] directly.
impl super::Barrier for BackupBarrier {
    fn name(&self) -> &'static str {
        "backup"
    }

    fn h(&self, rel: &super::Relative, dist: f64, accel: f64) -> f64 {
        match BackupAgent::new(rel.dp, rel.dv, accel) {
            Ok(a) => Self::sphere_min(&a, Vec3::zeros(), dist).h,
            Err(_) => f64::NAN,
        }
    }

    fn rows(&self, rel: &super::Relative, dist: f64, accel: f64, dt: f64, out: &mut Vec<CbfRow>) {
        // Settings validation guarantees a finite bound; a state that is not finite is the
        // simulator's to report, and gets no rows.
        if let Ok(a) = BackupAgent::new(rel.dp, rel.dv, accel) {
            let radius = hold_radius(&a, dist, dt);
            self.each_pair_row(&a, &BackupAgent::fixed(Vec3::zeros()), radius, |row, delta| {
                let row = with_hold_term(row, delta, dt);
                out.push(CbfRow { coeff: row.coeff_i, bound: row.bound });
            });
        }
    }

    fn agent_pair_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        ui: Vec3,
        sensed: &[Sensed],
        share: &AgentShare<'_>,
        out: &mut AgentRows<'_>,
    ) -> f64 {
        // Each pair's row split around the two backup inputs, ρ_ij to i and ρ_ji to j (the
        // fixed shares; ½ each with the brake rule): both backups meet their halves. A half no
        // input of i enters is left out if it holds and counted if it fails.
        let s = cx.settings;
        let mut worst: f64 = 0.0;
        let Ok(bi) = BackupAgent::new(me.p, me.v, s.accel_bound(me.index)) else { return worst };
        for sj in sensed {
            let j = sj.index;
            let Ok(bj) = BackupAgent::new(sj.p, sj.v, s.accel_bound(j)) else { continue };
            let rho = match share.rule {
                ShareRule::Fixed => share.fixed_share(j),
                ShareRule::Brake if share.is_passive(j) => 1.0,
                ShareRule::Brake => 0.5,
            };
            let (ub_i, ub_j) = (bi.backup_input(), bj.backup_input());
            self.filter_pair_rows(cx, &bi, &bj, |r| {
                let (mine, _) = split(&r, ub_i, ub_j, rho);
                if mine.coeff.norm_squared() > 0.0 {
                    worst = worst.max(mine.coeff.dot(&ui) - mine.bound);
                    out.rows.push(mine);
                    out.row_j.push(j as u32);
                } else {
                    *out.unmet = out.unmet.max(-mine.bound);
                }
            });
        }
        worst
    }

    fn joint_pair_rows(
        &self,
        cx: &RowContext<'_>,
        i: AgentAt,
        j: AgentAt,
        (ui, uj): (Vec3, Vec3),
        out: &mut JointRows<'_>,
    ) -> f64 {
        // Rows on u_i and u_j separately. A row no input enters (a pair already inside D_s,
        // stopped or separating) cannot go into the QP: if it fails, the step is infeasible.
        let s = cx.settings;
        let before = out.rows.len();
        let bi = BackupAgent::new(i.p, i.v, s.accel_bound(i.index));
        let bj = BackupAgent::new(j.p, j.v, s.accel_bound(j.index));
        if let (Ok(bi), Ok(bj)) = (bi, bj) {
            self.filter_pair_rows(cx, &bi, &bj, |r| {
                if r.coeff_i.norm_squared() + r.coeff_j.norm_squared() > 0.0 {
                    out.rows.push(CbfRow { coeff: r.coeff_i, bound: r.bound });
                    out.other.push(r.coeff_j);
                } else {
                    *out.unmet = out.unmet.max(-r.bound);
                }
            });
        }
        let mut worst: f64 = 0.0;
        for (r, cj) in out.rows[before..].iter().zip(&out.other[before..]) {
            worst = worst.max(r.coeff.dot(&ui) + cj.dot(&uj) - r.bound);
        }
        worst
    }

    /// The agent's own braking path against the half-space, with the hold term of nᵀp ≥ c:
    /// ½dt²·nᵀu over one hold. An agent whose state is not finite gets the second-order rows
    /// (the simulator reports it).
    fn halfspace_rows(&self, cx: &RowContext<'_>, me: AgentAt, n: Vec3, c: f64, out: &mut Vec<CbfRow>) -> usize {
        match BackupAgent::new(me.p, me.v, cx.settings.accel_bound(me.index)) {
            Ok(a) => {
                let mut r = self.halfspace_row(&a, n, c + hold_offset(&a, n, cx.dt)).1;
                r.coeff -= n * (0.5 * cx.dt);
                out.push(r)
            }
            Err(_) => super::cbf::halfspace_rows(cx.settings.gamma, n, c, me.p, me.v, cx.dt, out),
        }
        1
    }

    fn backup_input(&self, cx: &RowContext<'_>, me: AgentAt) -> Option<Vec3> {
        BackupAgent::new(me.p, me.v, cx.settings.accel_bound(me.index)).ok().map(|a| a.backup_input())
    }

    /// a the smallest bound of any agent, D' = D_s + w·dt + √3·a·dt²: the two braking paths,
    /// each at most (w/2)²/(2a) long, keep D' apart: R' − (w/2)²/a ≥ D'.
    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, dt: f64) -> bool {
        let a = s.smallest_accel_bound();
        let dd = s.safety_distance_m + w * dt + 3f64.sqrt() * a * dt * dt;
        re - 0.25 * w * w / a >= dd
    }

    fn may_drift_between_samples(&self) -> bool {
        true
    }

    fn check_settings(&self, s: &SafetySettings) -> Result<(), (&'static str, &'static str)> {
        let every_agent = !s.agent_accel_max.is_empty() && s.agent_accel_max.iter().all(|a| a.is_some());
        if s.accel_max.is_none() && !every_agent {
            return Err(("accel_max", "the backup barrier needs an acceleration bound for every agent"));
        }
        Ok(())
    }
}

/// Interior braking-path times at which the backup barrier adds rows besides its minimisers.
const BACKUP_SAMPLES: usize = 4;

impl BackupBarrier {
    /// Calls `take` with each row of the pair (`bi`, `bj`) as the filter enforces it: one per
    /// local minimiser of the pair's braking-path distance and [`BACKUP_SAMPLES`] more at
    /// interior path times (which cover a flat or shifting minimum), with D_s inflated for the
    /// hold and the hold term ([`with_hold_term`]). While the pair is outside D_s, a bound the
    /// backup inputs miss (the inflated h a little below 0 after a hold, the hold term, an
    /// interior time where the distance still falls) is raised to what they achieve, so the QP
    /// stays feasible; a pair already inside D_s keeps its rows as they are, so that the
    /// relaxation, if needed, pulls it back out (and is counted).
    fn filter_pair_rows(&self, cx: &RowContext<'_>, bi: &BackupAgent, bj: &BackupAgent, mut take: impl FnMut(PairRow)) {
        let (ds, dt) = (cx.settings.safety_distance_m, cx.dt);
        let dist = hold_distance(bi, bj, ds, dt);
        let outside = (bi.p() - bj.p()).norm() >= ds;
        let (ub_i, ub_j) = (bi.backup_input(), bj.backup_input());
        let mut each = |r: PairRow, delta: Vec3| {
            let mut r = with_hold_term(r, delta, dt);
            if outside {
                r.bound = r.bound.max(r.coeff_i.dot(&ub_i) + r.coeff_j.dot(&ub_j));
            }
            take(r);
        };
        self.each_pair_row(bi, bj, dist, &mut each);
        let t_hi = bi.stop_time().max(bj.stop_time());
        if t_hi > 0.0 {
            for k in 1..=BACKUP_SAMPLES {
                let (r, delta) = self.row_at_tau(bi, bj, dist, t_hi * k as f64 / (BACKUP_SAMPLES + 1) as f64);
                each(r, delta);
            }
        }
    }
}

#[cfg(test)]
mod tests;
