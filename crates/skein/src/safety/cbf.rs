//! Control barrier functions for a pair of double integrators (model §7, paper §4.2, eq. 39–40).
//!
//! A barrier sees the relative state Δp = p_i − p_j, Δv = v_i − v_j of agent i with respect to j
//! (or to a fixed obstacle, for which v_j = u_j = 0) and produces linear rows on the relative
//! input Δa = u_i − u_j of the form `coeffᵀ Δa ≤ bound`.
//!
//! ## Sample-and-hold
//! The paper's conditions hold in continuous time; skein applies u at sample instants and holds
//! it for dt. Each kind therefore strengthens its condition so that the pair stays apart over
//! the whole hold, not only at the samples:
//! - [`SecondOrderCbf`] keeps each pair in the safe set C = {h ≥ 0, ψ₁ = ḣ + γ_h·h ≥ 0} over
//!   every hold (γ_h the hold rate, [`super::hold_rate`]): besides the paper's row at the sample
//!   (ψ₂ = ḧ + 2γḣ + γ²h ≥ 0, the method's condition), three *hold rows* ask that the Bernstein
//!   coefficients of a lower bound of ψ₁(τ) on [0, dt] be ≥ 0, which makes ψ₁(τ) ≥ 0, hence
//!   h(τ) ≥ 0, for every τ of the hold (model §7.1; [`SecondOrderTerms::hold`]). The braking
//!   fallback −2γ_h·v of both agents meets every one of these rows from every state of C, which
//!   is what keeps the filter's QPs feasible (model §7.3).
//! - [`BrakingCbf`] is evaluated with the distance inflated by the most the pair can close in one
//!   step, ‖Δv‖·dt + ½·a·dt² (a = a_i + a_j the braking authority), so h ≥ 0 at a sample implies
//!   d ≥ D_s throughout the next hold interval.

use super::pairs::{raise, AgentAt, AgentRows, AgentShare, JointRows, RowContext};
use super::{SafetySettings, Sensed, ShareRule};
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Which barrier the filter enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CbfKind {
    /// h = ‖Δp‖² − D_s², (d/dt + γ)²h ≥ 0 (default).
    #[default]
    SecondOrder,
    /// Braking-distance CBF; needs `accel_max`.
    Braking,
    /// Backup-policy barrier ([`super::backup`]): every pair's straight-line braking paths stay D_s
    /// apart. One backup input per agent serves every pair, obstacle, floor and ceiling at
    /// once, so the QP is feasible in any crowd whenever every barrier is non-negative. Needs
    /// an acceleration bound for every agent (`accel_max`, or each agent's own).
    Backup,
}

impl CbfKind {
    /// The barrier of this kind with decay rate `gamma` (1/s): the one place a kind is matched.
    pub fn barrier(self, gamma: f64) -> Box<dyn Barrier> {
        match self {
            CbfKind::SecondOrder => Box::new(SecondOrderCbf { gamma }),
            CbfKind::Braking => Box::new(BrakingCbf { gamma }),
            CbfKind::Backup => Box::new(super::backup::BackupBarrier { gamma }),
        }
    }

    /// The name scenario files and reports use (the barrier's own).
    pub fn name(self) -> &'static str {
        self.barrier(1.0).name()
    }
}

/// Relative state of agent i with respect to j: Δp = p_i − p_j (m), Δv = v_i − v_j (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relative {
    /// Δp (m).
    pub dp: Vec3,
    /// Δv (m/s).
    pub dv: Vec3,
}

/// One linear row `coeffᵀ (u_i − u_j) ≤ bound` (coeff dimensionless·m, bound m²/s² scale).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CbfRow {
    /// Coefficient on Δa = u_i − u_j.
    pub coeff: Vec3,
    /// Right-hand side.
    pub bound: f64,
}

/// A barrier kind: its value h, the rows enforced at one sample, and what the filter needs of it
/// — one call per agent (decentralized) or per pair (centralized), so that a kind's rows, its
/// fused fast paths and its bounds live with the kind. The defaults serve barriers of the
/// relative state, whose rows are on Δa = u_i − u_j ([`Self::rows`]).
pub trait Barrier: Send + Sync {
    /// Short name for reports and scenario files.
    fn name(&self) -> &'static str;
    /// h(Δp, Δv) for keep-out distance `dist` (m) and braking authority `accel` (m/s²).
    fn h(&self, rel: &Relative, dist: f64, accel: f64) -> f64;
    /// Appends the rows to enforce at this sample for a hold of `dt` (s).
    fn rows(&self, rel: &Relative, dist: f64, accel: f64, dt: f64, out: &mut Vec<CbfRow>);

    /// Decentralized: appends agent `me`'s part (by `share`) of the rows of its pair with every
    /// `sensed` agent; returns the largest violation of those rows at its nominal input `ui`
    /// (m/s²), at least 0.
    fn agent_pair_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        ui: Vec3,
        sensed: &[Sensed],
        share: &AgentShare<'_>,
        out: &mut AgentRows<'_>,
    ) -> f64 {
        let s = cx.settings;
        let brake = -s.fallback_rate(cx.dt);
        let mut worst: f64 = 0.0;
        for sj in sensed {
            let (j, dp, dv) = (sj.index, me.p - sj.p, me.v - sj.v);
            let dfall = dv * brake;
            let before = out.rows.len();
            self.rows(&Relative { dp, dv }, s.safety_distance_m, cx.braking_accel(), cx.dt, out.rows);
            for (k, row) in out.rows.iter_mut().enumerate().skip(before) {
                let r = share.take(*row, j, dfall, k > before);
                worst = worst.max(r.coeff.dot(&ui) - r.bound);
                *row = r;
                out.row_j.push(j as u32);
            }
        }
        worst
    }

    /// Centralized: appends the rows of the pair (`i`, `j`), i < j, with their coefficients on
    /// u_i and u_j; returns their largest violation at the nominal inputs `(ui, uj)` (m/s²), at
    /// least 0.
    fn joint_pair_rows(
        &self,
        cx: &RowContext<'_>,
        i: AgentAt,
        j: AgentAt,
        (ui, uj): (Vec3, Vec3),
        out: &mut JointRows<'_>,
    ) -> f64 {
        let before = out.rows.len();
        let rel = Relative { dp: i.p - j.p, dv: i.v - j.v };
        self.rows(&rel, cx.settings.safety_distance_m, cx.braking_accel(), cx.dt, out.rows);
        joint_delta_rows(out, before, ui, uj)
    }

    /// Appends agent `me`'s rows for the obstacle of keep-out radius `radius` (m) centred at
    /// `centre` (m); returns how many of them, the first, the brake split relaxes only by the
    /// drift tolerance (the rest it relaxes to what the fallback achieves; model §7.3). The
    /// default: [`Self::rows`] on the agent's state relative to the centre with its own bound as
    /// the braking authority, one strict row.
    fn obstacle_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        centre: Vec3,
        radius: f64,
        out: &mut Vec<CbfRow>,
    ) -> usize {
        let rel = Relative { dp: me.p - centre, dv: me.v };
        self.rows(&rel, radius, cx.settings.accel_bound(me.index), cx.dt, out);
        1
    }

    /// Appends agent `me`'s rows of the half-space nᵀp ≥ c (a floor or a ceiling; `n` a unit
    /// vector, `c` in m); returns how many of them, the first, the brake split relaxes only by
    /// the drift tolerance, as [`Self::obstacle_rows`]. The default: [`halfspace_rows`], ψ₂ ≥ 0
    /// over the whole hold, one strict row.
    fn halfspace_rows(&self, cx: &RowContext<'_>, me: AgentAt, n: Vec3, c: f64, out: &mut Vec<CbfRow>) -> usize {
        halfspace_rows(cx.settings.gamma, n, c, me.p, me.v, cx.dt, out);
        1
    }

    /// An input (m/s²) that meets every one of the agent's own rows while it is outside their
    /// keep-out sets, to which those rows are relaxed (the backup barrier's); `None` for kinds
    /// without one.
    fn backup_input(&self, _cx: &RowContext<'_>, _me: AgentAt) -> Option<Vec3> {
        None
    }

    /// Whether the kind has a far-field bound ([`Self::far_field_clear`]), so that an unlimited
    /// sensing range may skip far pairs.
    fn has_far_field_bound(&self) -> bool {
        false
    }

    /// Whether, in an agent's decentralized QP, every row of a pair at distance ≥ `d` (m) closing
    /// at most at `w` (m/s), of which the agent keeps share ≥ `rho` of the bound, holds for *any*
    /// input with ‖u_i‖ ≤ `a` (m/s²). Must be sound: `false` when in doubt (the default).
    fn far_field_clear(&self, _cx: &RowContext<'_>, _d: f64, _rho: f64, _a: f64, _w: f64) -> bool {
        false
    }

    /// Whether a pair first sensed at distance `re` (m, the range less two holds of travel)
    /// closing at `w` (m/s) can still be kept D_s apart ([`SafetySettings::sensing_speed_cap`]).
    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, dt: f64) -> bool;

    /// What the kind needs of the settings beyond their common checks: `Err((key, why))` names
    /// the `safety` key at fault.
    fn check_settings(&self, _s: &SafetySettings) -> Result<(), (&'static str, &'static str)> {
        Ok(())
    }

    /// Whether the kind's rows hold only at the samples, so that a pair may drift a little below
    /// the keep-out distance between them without any QP being relaxed (see
    /// [`crate::sim::ViolationCause::HoldDrift`]).
    fn may_drift_between_samples(&self) -> bool {
        false
    }
}

/// For the rows `out.rows[before..]` on Δa = u_i − u_j: their coefficient on u_j, −coeff, and
/// their largest violation at (`ui`, `uj`), at least 0.
fn joint_delta_rows(out: &mut JointRows<'_>, before: usize, ui: Vec3, uj: Vec3) -> f64 {
    let mut worst: f64 = 0.0;
    for r in &out.rows[before..] {
        let c = r.coeff;
        let terms = [c.x * ui.x, c.y * ui.y, c.z * ui.z, -c.x * uj.x, -c.y * uj.y, -c.z * uj.z];
        worst = worst.max(terms.iter().sum::<f64>() - r.bound);
        out.other.push(-c);
    }
    worst
}

/// Second-order (exponential) CBF: h = ‖Δp‖² − D², enforce (d/dt + γ)² h ≥ 0 (model §7.1):
/// −2Δpᵀ(u_i − u_j) ≤ 2‖Δv‖² + 4γΔpᵀΔv + γ²h at the sample, plus the hold rows described in
/// the module docs, which keep the pair in C = {h ≥ 0, ḣ + γ_h·h ≥ 0} over the whole hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondOrderCbf {
    /// Decay rate γ (1/s), > 0.
    pub gamma: f64,
}

impl SecondOrderCbf {
    /// The row ℓ(τ) ≥ 0 of the ψ₂ bound at `tau` (s) into the hold ([`SecondOrderTerms::new`]):
    /// −c(τ)ᵀΔa ≤ k(τ), where ψ₂(τ) ≥ ℓ(τ) = k(τ) + c(τ)ᵀΔa. At τ = 0 it is the paper's row.
    pub fn row_at(&self, rel: &Relative, dist: f64, tau: f64) -> CbfRow {
        let (dp, dv) = (rel.dp, rel.dv);
        let terms = SecondOrderTerms::new(self.gamma, tau);
        let h = dp.norm_squared() - dist * dist;
        terms.row(dp, dv, dp.dot(&dv), dv.norm_squared(), h)
    }

    /// The hold rate γ_h at step `dt` (s) ([`super::hold_rate`]).
    pub fn hold_rate(&self, dt: f64) -> f64 {
        super::hold_rate(self.gamma, dt)
    }
}

/// The parts of a second-order row that depend on γ, τ or dt only, so that a filter computes
/// them once per step rather than once per pair. Every row of the barrier has the form
///
/// ```text
///   −(α Δp + β Δv)ᵀ Δa ≤ α ‖Δv‖² + ε ΔpᵀΔv + η h.
/// ```
///
/// [`Self::new`] gives ℓ(τ) ≥ 0, the linear lower bound of ψ₂ at τ into the hold (the paper's
/// row at τ = 0); [`Self::hold`] the hold rows on ψ₁ (model §7.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondOrderTerms {
    alpha: f64,
    beta: f64,
    eps: f64,
    eta: f64,
}

impl SecondOrderTerms {
    /// The terms of ℓ(τ) for decay rate `gamma` (1/s) at `tau` (s) into the hold. Under a held
    /// Δa, ψ₂(τ) is a polynomial in τ whose ‖Δa‖² terms (3τ² + 2γτ³ + ¼γ²τ⁴) are ≥ 0; dropping
    /// them and collecting the powers of τ,
    ///
    /// ```text
    ///   α = 2 + 4γτ + γ²τ²,  β = 6τ + 6γτ² + γ²τ³,  ε = 4γ + 2γ²τ,  η = γ².
    /// ```
    ///
    /// At τ = 0 it is the paper's row, −2Δpᵀ(u_i − u_j) ≤ 2‖Δv‖² + 4γΔpᵀΔv + γ²h (β = 0,
    /// whose Δv term is then left out).
    pub fn new(gamma: f64, tau: f64) -> Self {
        let (g, g2) = (gamma, gamma * gamma);
        Self {
            alpha: 2.0 + 4.0 * g * tau + g2 * tau * tau,
            beta: 6.0 * tau + 6.0 * g * tau * tau + g2 * tau * tau * tau,
            eps: 4.0 * g + 2.0 * g2 * tau,
            eta: g2,
        }
    }

    /// Hold row `k` ∈ {1, 2, 3} for the hold rate `gh` = γ_h (1/s) and the hold `dt` = T (s).
    /// Under a held Δa, ψ₁(τ) = ḣ + γ_h·h along Δp(τ) = Δp + Δvτ + ½Δaτ² is
    ///
    /// ```text
    ///   ψ₁(τ) = m(τ) + (τ³ + ¼γ_hτ⁴)‖Δa‖²,
    ///   m(τ)  = A(τ)‖Δv‖² + E(τ)ΔpᵀΔv + γ_h·h + (A(τ)Δp + B(τ)Δv)ᵀΔa,
    ///   A(τ)  = 2τ + γ_hτ²,  B(τ) = 3τ² + γ_hτ³,  E(τ) = 2 + 2γ_hτ,
    /// ```
    ///
    /// so ψ₁ ≥ m, a cubic in τ whose coefficients are affine in Δa. A cubic whose four
    /// Bernstein coefficients on [0, T] are ≥ 0 is ≥ 0 on [0, T]; the first is ψ₁(0), which
    /// the safe set gives, and row k asks that the k-th be ≥ 0. Its terms are the k-th Bernstein
    /// coefficients of A, B and E (x = γ_hT):
    ///
    /// ```text
    ///   k = 1:  α = 2T/3,            β = 0,           ε = 2 + 2x/3
    ///   k = 2:  α = 4T/3 + γ_hT²/3,  β = T²,          ε = 2 + 4x/3
    ///   k = 3:  α = 2T + γ_hT²,      β = 3T² + γ_hT³, ε = 2 + 2x     (m(T) itself)
    /// ```
    ///
    /// with η = γ_h. (Bernstein coefficient k of τʲ on [0, T] is C(k, j)/C(3, j)·Tʲ.) Outside
    /// the safe set, where ψ₁(0) < 0, the filter lifts each bound by −ψ₁(0): m(τ) ≥ ψ₁(0),
    /// no worse rather than an immediate recovery (`second_order_pair`).
    pub fn hold(gh: f64, dt: f64, k: u8) -> Self {
        let (t, x) = (dt, gh * dt);
        let (alpha, beta, eps) = match k {
            1 => (2.0 * t / 3.0, 0.0, 2.0 + 2.0 * x / 3.0),
            2 => (4.0 * t / 3.0 + gh * t * t / 3.0, t * t, 2.0 + 4.0 * x / 3.0),
            _ => (2.0 * t + gh * t * t, 3.0 * t * t + gh * t * t * t, 2.0 + 2.0 * x),
        };
        Self { alpha, beta, eps, eta: gh }
    }

    /// The row for Δp (m), Δv (m/s), ΔpᵀΔv, ‖Δv‖² and h = ‖Δp‖² − D² (m²).
    #[inline(always)]
    pub fn row(&self, dp: Vec3, dv: Vec3, pv: f64, vv: f64, h: f64) -> CbfRow {
        if self.beta == 0.0 {
            return self.row_without_dv(dp, pv, vv, h);
        }
        CbfRow { coeff: -(dp * self.alpha + dv * self.beta), bound: self.alpha * vv + self.eps * pv + self.eta * h }
    }

    /// [`Self::row`] for terms known to have β = 0 (the sample row, hold row 1), without
    /// testing it.
    #[inline(always)]
    pub fn row_without_dv(&self, dp: Vec3, pv: f64, vv: f64, h: f64) -> CbfRow {
        debug_assert!(self.beta == 0.0);
        CbfRow { coeff: -(dp * self.alpha), bound: self.alpha * vv + self.eps * pv + self.eta * h }
    }

    /// Whether, in a pair's state, its row holds for every input with ‖Δa‖ ≤ `a` (m/s²) of
    /// which the agent keeps share ≥ `rho` of the bound, at every pair at distance ≥ `d` (m)
    /// closing at most at `w` (m/s): the bound is ≥ η(d² − D²) − ε·d·w (its ‖Δv‖² term is
    /// ≥ 0) and the coefficient ‖αΔp + βΔv‖ ≤ αd + βw, so the row holds when
    /// f(d) = ρ(η(d² − D²) − εdw) − a(αd + βw) > 0. f is a quadratic in d with f(0) < 0, so
    /// f(d) > 0 at one d > 0 implies it at every larger d.
    fn far_clear(&self, d: f64, dist2: f64, rho: f64, a: f64, w: f64) -> bool {
        let f = rho * (self.eta * (d * d - dist2) - self.eps * d * w) - a * (self.alpha * d + self.beta * w);
        f > 1e-9 * (1.0 + rho * self.eta * d * d)
    }
}

/// The per-step constants of a pair's second-order rows: the paper's row at the sample, the
/// three hold rows (when dt > 0), and D² (m²).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairTerms {
    sample: SecondOrderTerms,
    hold: Option<[SecondOrderTerms; 3]>,
    /// γ_h (1/s).
    gh: f64,
    dist2: f64,
    /// How far outside the safe set a state may be and still count as in it: h ≥ −`h_tol`
    /// (m²), ψ₁ ≥ −`psi_tol` (m²/s) — what the violation tolerance allows over one hold.
    h_tol: f64,
    psi_tol: f64,
}

impl PairTerms {
    pub(crate) fn new(gamma: f64, dist: f64, dt: f64) -> Self {
        let gh = super::hold_rate(gamma, dt);
        let tol = crate::sim::metrics::VIOLATION_TOL_M;
        let rate = if dt > 0.0 { gh + 1.0 / dt } else { gh };
        Self {
            sample: SecondOrderTerms::new(gamma, 0.0),
            hold: (dt > 0.0).then(|| [1, 2, 3].map(|k| SecondOrderTerms::hold(gh, dt, k))),
            gh,
            dist2: dist * dist,
            h_tol: 2.0 * dist * tol,
            psi_tol: 2.0 * dist * tol * rate,
        }
    }

    /// Every row's terms: the sample row's, then the hold rows'.
    fn all(&self) -> impl Iterator<Item = &SecondOrderTerms> {
        std::iter::once(&self.sample).chain(self.hold.iter().flatten())
    }
}

/// A pair's second-order rows ([`second_order_pair`]): the paper's row at the sample first,
/// then the hold rows that are not implied by it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairRows {
    rows: [CbfRow; 4],
    len: u8,
    /// Whether the pair's state is in its safe set up to the violation tolerance (see
    /// [`PairTerms`]); the brake split may then relax any row its fallback misses, a rounding
    /// matter there (model §7.3).
    pub(crate) in_safe_set: bool,
}

impl PairRows {
    /// The rows, the sample row first.
    #[inline(always)]
    pub(crate) fn rows(&self) -> &[CbfRow] {
        &self.rows[..self.len as usize]
    }
}

/// Exactly the rows of [`SecondOrderCbf::rows`] for Δp, Δv (same operations in the same order,
/// so the same bits — a unit test holds it to that), with the quantities every row shares
/// computed once: the paper's row at the sample and, when dt > 0, the hold rows. Hold row 1 has
/// the sample row's coefficient direction (−Δp) and is left out when the sample row implies it
/// (its bound, scaled to the same coefficient, is no smaller), which both agents of a pair
/// decide alike (every quantity is even in (Δp, Δv)).
#[inline(always)]
pub(crate) fn second_order_pair(t: &PairTerms, dp: Vec3, dv: Vec3) -> PairRows {
    let (pv, vv) = (dp.dot(&dv), dv.norm_squared());
    let h = dp.norm_squared() - t.dist2;
    let r0 = t.sample.row_without_dv(dp, pv, vv, h);
    let mut rows = [r0; 4];
    let mut len = 1;
    let psi1 = 2.0 * pv + t.gh * h;
    if let Some([k1, k2, k3]) = &t.hold {
        // Outside the safe set (ψ₁ < 0, which only a perturbed world or a start outside it
        // gives) the hold rows ask that ψ₁ not fall below where it is, m(τ) ≥ ψ₁(0), rather
        // than a recovery within one hold: the sample row's ψ₂ ≥ 0 brings it back at rate γ.
        let lift = (-psi1).max(0.0);
        let lifted = |mut r: CbfRow| {
            r.bound += lift;
            r
        };
        let r1 = lifted(k1.row_without_dv(dp, pv, vv, h));
        // r1 = (A₁/2)·(coefficient of r0) ≤ its bound: implied by r0 when 2·b₁ ≥ A₁·b₀.
        if 2.0 * r1.bound < k1.alpha * r0.bound {
            rows[len] = r1;
            len += 1;
        }
        rows[len] = lifted(k2.row(dp, dv, pv, vv, h));
        rows[len + 1] = lifted(k3.row(dp, dv, pv, vv, h));
        len += 2;
    }
    let in_safe_set = h >= -t.h_tol && psi1 >= -t.psi_tol;
    PairRows { rows, len: len as u8, in_safe_set }
}

impl Barrier for SecondOrderCbf {
    fn name(&self) -> &'static str {
        "second-order"
    }

    fn h(&self, rel: &Relative, dist: f64, _accel: f64) -> f64 {
        rel.dp.norm_squared() - dist * dist
    }

    fn rows(&self, rel: &Relative, dist: f64, _accel: f64, dt: f64, out: &mut Vec<CbfRow>) {
        let terms = PairTerms::new(self.gamma, dist, dt);
        out.extend_from_slice(second_order_pair(&terms, rel.dp, rel.dv).rows());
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
        // The same rows as `rows`, with the per-step terms computed once.
        let s = cx.settings;
        let terms = PairTerms::new(s.gamma, s.safety_distance_m, cx.dt);
        let brake = -s.fallback_rate(cx.dt);
        let (rows, row_j) = (&mut *out.rows, &mut *out.row_j);
        // One loop per share rule, so that the rule is not tested per row.
        match share.rule {
            ShareRule::Fixed => {
                let take = |r, j, _, _| share.take_fixed(r, j);
                second_order_sensed(&terms, sensed, me.p, me.v, ui, brake, take, rows, row_j)
            }
            ShareRule::Brake => {
                let take = |r, j, d, e| if share.is_passive(j) { r } else { share.take_brake(r, d, e) };
                second_order_sensed(&terms, sensed, me.p, me.v, ui, brake, take, rows, row_j)
            }
        }
    }

    fn joint_pair_rows(
        &self,
        cx: &RowContext<'_>,
        i: AgentAt,
        j: AgentAt,
        (ui, uj): (Vec3, Vec3),
        out: &mut JointRows<'_>,
    ) -> f64 {
        let before = out.rows.len();
        let terms = PairTerms::new(self.gamma, cx.settings.safety_distance_m, cx.dt);
        out.rows.extend_from_slice(second_order_pair(&terms, i.p - j.p, i.v - j.v).rows());
        joint_delta_rows(out, before, ui, uj)
    }

    /// The sample row and the hold rows, for a fixed point: the brake split relaxes them to
    /// what the fallback achieves only while the agent is in the obstacle's safe set up to the
    /// violation tolerance (model §7.3); else none of them but by the drift tolerance.
    fn obstacle_rows(
        &self,
        cx: &RowContext<'_>,
        me: AgentAt,
        centre: Vec3,
        radius: f64,
        out: &mut Vec<CbfRow>,
    ) -> usize {
        let terms = PairTerms::new(self.gamma, radius, cx.dt);
        let rows = second_order_pair(&terms, me.p - centre, me.v);
        out.extend_from_slice(rows.rows());
        if rows.in_safe_set {
            0
        } else {
            rows.rows().len()
        }
    }

    fn halfspace_rows(&self, cx: &RowContext<'_>, me: AgentAt, n: Vec3, c: f64, out: &mut Vec<CbfRow>) -> usize {
        let (row, in_safe_set) = second_order_halfspace_row(self.gamma, n, c, me.p, me.v, cx.dt);
        out.push(row);
        usize::from(!in_safe_set)
    }

    fn has_far_field_bound(&self) -> bool {
        true
    }

    /// Every row: the sample row and the three hold rows ([`SecondOrderTerms`]'s bound).
    fn far_field_clear(&self, cx: &RowContext<'_>, d: f64, rho: f64, a: f64, w: f64) -> bool {
        let terms = PairTerms::new(self.gamma, cx.settings.safety_distance_m, cx.dt);
        let clear = terms.all().all(|k| k.far_clear(d, terms.dist2, rho, a, w));
        clear
    }

    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, dt: f64) -> bool {
        let (d, g) = (s.safety_distance_m, self.hold_rate(dt));
        re > d && w <= g * (re * re - d * d) / (2.0 * re)
    }
}

/// Appends agent i's part, by `take` ([`AgentShare`]), of the second-order rows of every sensed
/// agent to `rows` (with j in `row_j`); returns the largest violation at û_i = `ui`,
/// at least 0. `brake` = −κ, the fallback's rate; `take`'s last argument says whether the pair
/// is in its safe set (see [`PairRows::in_safe_set`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn second_order_sensed(
    terms: &PairTerms,
    sensed: &[Sensed],
    pi: Vec3,
    vi: Vec3,
    ui: Vec3,
    brake: f64,
    take: impl Fn(CbfRow, usize, Vec3, bool) -> CbfRow,
    rows: &mut Vec<CbfRow>,
    row_j: &mut Vec<u32>,
) -> f64 {
    let mut worst = 0.0;
    for sj in sensed {
        let (j, dp, dv) = (sj.index, pi - sj.p, vi - sj.v);
        // u_i^f − u_j^f = −κ·Δv.
        let dfall = dv * brake;
        let pair = second_order_pair(terms, dp, dv);
        for &r in pair.rows() {
            let r = take(r, j, dfall, pair.in_safe_set);
            raise(&mut worst, r.coeff.dot(&ui) - r.bound);
            rows.push(r);
            row_j.push(j as u32);
        }
    }
    worst
}

/// The second-order row of a half-space nᵀp ≥ c (a floor or a ceiling; `n` a unit vector, `c`
/// in m) for an agent at `p` (m) with velocity `v` (m/s), and whether the agent is in its safe
/// set up to the violation tolerance. With h = nᵀp − c, both the paper's condition at the
/// sample, ψ₂(0) = nᵀu + 2γnᵀv + γ²h ≥ 0, and ψ₁(τ) = ḣ + γ_h·h ≥ 0 over the hold bound nᵀu
/// from below. ψ₁(τ) = ψ₁(0) + (nᵀu + γ_hnᵀv)τ + ½γ_hnᵀu·τ² is exactly linear in u, and
/// quadratic in τ: it is ≥ 0 on [0, T] when its Bernstein coefficients are, ψ₁(0) (the safe
/// set's) and
///
/// ```text
///   b₁ = (T/2)·nᵀu + (1 + x/2)nᵀv + γ_h·h,   b₂ = T(1 + x/2)·nᵀu + (1 + x)nᵀv + γ_h·h,
/// ```
///
/// x = γ_hT. All three conditions are lower bounds on nᵀu, so the row is the tightest:
/// −nᵀu ≤ min(2γnᵀv + γ²h, b₁'s, b₂'s). Then h ≥ 0 over the whole hold (model §7.6). Outside
/// the safe set (ψ₁(0) < 0) the hold conditions are ψ₁(τ) ≥ ψ₁(0) instead (b₁, b₂ ≥ ψ₁(0)).
pub fn second_order_halfspace_row(gamma: f64, n: Vec3, c: f64, p: Vec3, v: Vec3, dt: f64) -> (CbfRow, bool) {
    let (g, nv) = (gamma, n.dot(&v));
    let h = n.dot(&p) - c;
    let mut bound = 2.0 * g * nv + g * g * h;
    let gh = super::hold_rate(g, dt);
    let tol = crate::sim::metrics::VIOLATION_TOL_M;
    let mut psi_tol = tol * gh;
    let psi1 = nv + gh * h;
    if dt > 0.0 {
        let x = gh * dt;
        // Outside the safe set, ψ₁ must only not fall below where it is (as for pairs).
        let lift = (-psi1).max(0.0);
        bound = bound.min(((1.0 + 0.5 * x) * nv + gh * h + lift) / (0.5 * dt));
        bound = bound.min(((1.0 + x) * nv + gh * h + lift) / (dt * (1.0 + 0.5 * x)));
        psi_tol += tol / dt;
    }
    let in_safe_set = h >= -tol && psi1 >= -psi_tol;
    (CbfRow { coeff: -n, bound }, in_safe_set)
}

/// Braking-distance CBF (Wang, Ames & Egerstedt 2017; model §7): with a = a_i + a_j, d = ‖Δp‖,
/// h = √(2a(d − D)) + ΔpᵀΔv/d, enforce ḣ ≥ −γh³:
/// −Δpᵀ(u_i − u_j) ≤ γh³d + ‖Δv‖² − (ΔpᵀΔv)²/d² + a·ΔpᵀΔv/√(2a(d − D)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakingCbf {
    /// Decay gain γ (units making γh³ an acceleration/velocity rate), > 0.
    pub gamma: f64,
}

impl BrakingCbf {
    fn inflated(rel: &Relative, dist: f64, accel: f64, dt: f64) -> f64 {
        dist + rel.dv.norm() * dt + 0.5 * accel * dt * dt
    }
}

impl Barrier for BrakingCbf {
    fn name(&self) -> &'static str {
        "braking"
    }

    fn h(&self, rel: &Relative, dist: f64, accel: f64) -> f64 {
        let d = rel.dp.norm();
        (2.0 * accel * (d - dist)).max(0.0).sqrt() * (d - dist).signum() + rel.dp.dot(&rel.dv) / d
    }

    fn rows(&self, rel: &Relative, dist: f64, accel: f64, dt: f64, out: &mut Vec<CbfRow>) {
        let d = rel.dp.norm();
        let dist = Self::inflated(rel, dist, accel, dt);
        let pv = rel.dp.dot(&rel.dv);
        let gap = d - dist;
        if gap <= 1e-12 {
            // Inside the inflated distance the root term has no derivative: demand full braking
            // apart, which is infeasible under the box unless already separating (and is counted).
            out.push(CbfRow { coeff: -rel.dp, bound: -accel * d });
            return;
        }
        let root = (2.0 * accel * gap).sqrt();
        let h = root + pv / d;
        let bound = self.gamma * h * h * h * d + rel.dv.norm_squared() - pv * pv / (d * d) + accel * pv / root;
        out.push(CbfRow { coeff: -rel.dp, bound });
    }

    fn has_far_field_bound(&self) -> bool {
        true
    }

    /// With A = a_i + a_j, the inflated distance D' = D + w·dt + ½A·dt², and r = √(2A(d − D')),
    /// h ≥ r − w and the bound ≥ γ(r − w)³d − A·w·d/r, so the row holds when
    /// ρ·(γ(r − w)³ − A·w/r) > a — increasing in d.
    fn far_field_clear(&self, cx: &RowContext<'_>, d: f64, rho: f64, a: f64, w: f64) -> bool {
        let (g, dd, t) = (cx.settings.gamma, cx.settings.safety_distance_m, cx.dt);
        let acc = cx.braking_accel();
        let gap = d - (dd + w * t + 0.5 * acc * t * t);
        if gap <= 0.0 || acc <= 0.0 {
            return false;
        }
        let root = (2.0 * acc * gap).sqrt();
        if root <= w {
            return false;
        }
        let h = root - w;
        rho * (g * h * h * h - acc * w / root) - a > 1e-9 * (1.0 + a)
    }

    fn check_settings(&self, s: &SafetySettings) -> Result<(), (&'static str, &'static str)> {
        match s.accel_max {
            Some(_) => Ok(()),
            None => Err(("accel_max", "the braking-distance CBF needs an acceleration bound")),
        }
    }

    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, dt: f64) -> bool {
        let a = 2.0 * s.accel_max.unwrap_or(f64::INFINITY);
        let dd = s.safety_distance_m + w * dt + 0.5 * a * dt * dt;
        re > dd && w <= (2.0 * a * (re - dd)).sqrt()
    }
}

/// Rows of a half-space constraint nᵀp ≥ c (a floor or ceiling; model §7) with the second-order
/// form on the linear barrier h = nᵀp − c. Under a held input,
/// ψ₂(τ) = nᵀu·q(τ) + a₀ + a₁τ, q(τ) = 1 + 2γτ + ½γ²τ², a₀ = 2γnᵀv + γ²h, a₁ = γ²nᵀv,
/// is exactly linear in u for each τ, so ψ₂ ≥ 0 over the whole hold is the single condition
/// nᵀu ≥ max over τ ∈ [0, dt] of −(a₀ + a₁τ)/q(τ). The rows are that condition at τ = 0 (the
/// paper's row at the sample) and at the τ ∈ (0, dt] where the maximum is attained — dt, or an
/// interior root of ½a₁γ²τ² + γ²a₀τ + (2γa₀ − a₁) = 0 (where the ratio's derivative vanishes).
/// Then ψ₂ ≥ 0 for the whole hold, hence ψ₁ and h stay ≥ 0 exactly, not only at the samples.
pub fn halfspace_rows(gamma: f64, n: Vec3, c: f64, p: Vec3, v: Vec3, dt: f64, out: &mut Vec<CbfRow>) {
    let (g, nv) = (gamma, n.dot(&v));
    let h = n.dot(&p) - c;
    let (a0, a1) = (2.0 * g * nv + g * g * h, g * g * nv);
    let q = |t: f64| 1.0 + 2.0 * g * t + 0.5 * g * g * t * t;
    // ψ₂(τ) ≥ 0  ⇔  −q(τ)·nᵀu ≤ a₀ + a₁τ.
    let row = |t: f64| CbfRow { coeff: -n * q(t), bound: a0 + a1 * t };
    out.push(row(0.0));
    if dt <= 0.0 {
        return;
    }
    let need = |t: f64| -(a0 + a1 * t) / q(t);
    let mut tau = dt;
    let (qa, qb, qc) = (0.5 * a1 * g * g, g * g * a0, 2.0 * g * a0 - a1);
    let roots: [f64; 2] = if qa.abs() > 1e-300 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc >= 0.0 {
            let r = -0.5 * (qb + disc.sqrt().copysign(qb));
            [r / qa, if r != 0.0 { qc / r } else { f64::NAN }]
        } else {
            [f64::NAN; 2]
        }
    } else if qb.abs() > 1e-300 {
        [-qc / qb, f64::NAN]
    } else {
        [f64::NAN; 2]
    };
    for t in roots {
        if t > 0.0 && t < dt && need(t) > need(tau) {
            tau = t;
        }
    }
    out.push(row(tau));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(dp: [f64; 3], dv: [f64; 3]) -> Relative {
        Relative { dp: Vec3::from(dp), dv: Vec3::from(dv) }
    }

    /// h along the held-input trajectory Δp(τ) = Δp + Δvτ + ½Δaτ².
    fn h_at(r: &Relative, da: Vec3, tau: f64, dist: f64) -> f64 {
        (r.dp + r.dv * tau + da * (0.5 * tau * tau)).norm_squared() - dist * dist
    }

    /// The τ = 0 row is the paper's condition ḧ + 2γḣ + γ²h ≥ 0, with ḣ, ḧ from finite
    /// differences of h along a held input.
    #[test]
    fn second_order_row_matches_finite_differences_of_h() {
        let cbf = SecondOrderCbf { gamma: 2.0 };
        let cases = [
            rel([3.0, 0.5, -0.2], [-1.0, 0.3, 0.0]),
            rel([-2.1, 0.1, 0.4], [0.5, -0.7, 0.2]),
            rel([0.0, 2.5, 0.0], [0.0, -2.0, 0.1]),
        ];
        let das = [Vec3::new(0.3, -1.2, 0.5), Vec3::new(-2.0, 0.0, 1.0), Vec3::zeros()];
        for r in &cases {
            for &da in &das {
                let e = 1e-4;
                let h0 = h_at(r, da, 0.0, 2.0);
                let (hp, hm) = (h_at(r, da, e, 2.0), h_at(r, da, -e, 2.0));
                let hd = (hp - hm) / (2.0 * e);
                let hdd = (hp - 2.0 * h0 + hm) / (e * e);
                let psi2 = hdd + 4.0 * hd + 4.0 * h0;
                let row = cbf.row_at(r, 2.0, 0.0);
                // ψ₂ = bound − coeffᵀΔa.
                assert!((row.bound - row.coeff.dot(&da) - psi2).abs() < 1e-5, "{psi2}");
            }
        }
    }

    /// ℓ(τ) is a lower bound of the true ψ₂(τ) under a held input, tight when Δa = 0.
    #[test]
    fn end_of_hold_row_lower_bounds_psi2() {
        let cbf = SecondOrderCbf { gamma: 1.5 };
        let r = rel([2.5, -0.4, 0.3], [-1.2, 0.6, 0.0]);
        let dt = 0.05;
        for da in [Vec3::new(1.0, 2.0, -3.0), Vec3::new(-4.0, 0.5, 0.0), Vec3::zeros()] {
            let e = 1e-4;
            let h = |t: f64| h_at(&r, da, t, 2.0);
            let (hp, h0, hm) = (h(dt + e), h(dt), h(dt - e));
            let psi2 = (hp - 2.0 * h0 + hm) / (e * e) + 3.0 * (hp - hm) / (2.0 * e) + 2.25 * h0;
            let row = cbf.row_at(&r, 2.0, dt);
            let ell = row.bound - row.coeff.dot(&da);
            assert!(ell <= psi2 + 1e-5, "ℓ={ell} ψ₂={psi2}");
            if da == Vec3::zeros() {
                assert!((ell - psi2).abs() < 1e-5);
            }
        }
    }

    use rand::{Rng, SeedableRng};

    /// ψ₁(τ) = ḣ + γ_h·h along the exact held path Δp(τ) = Δp + Δvτ + ½Δaτ².
    fn psi1_along(r: &Relative, da: Vec3, tau: f64, dist: f64, gh: f64) -> f64 {
        let (p, v) = (r.dp + r.dv * tau + da * (0.5 * tau * tau), r.dv + da * tau);
        2.0 * p.dot(&v) + gh * (p.norm_squared() - dist * dist)
    }

    /// A random pair state in the safe set C = {h ≥ 0, ψ₁ ≥ 0}, often on its boundary (h = 0
    /// or ψ₁ = 0), where a slip would start.
    fn state_in_safe_set(rng: &mut rand_chacha::ChaCha8Rng, dist: f64, gh: f64) -> Relative {
        let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
        let dir = r3(1.0).normalize();
        let (gap, speed) = (r3(1.0).x.abs(), r3(1.0).y.abs() * 8.0);
        let d = dist * (1.0 + [0.0, 1e-9, 1e-3, 0.3][(gap * 4.0) as usize % 4] * gap);
        let dp = dir * d;
        let mut dv = r3(1.0).normalize() * speed;
        let psi = 2.0 * dp.dot(&dv) + gh * (d * d - dist * dist);
        if psi < 0.0 || speed > 7.0 {
            // Onto ψ₁ = 0: remove the excess closing speed along Δp.
            dv += dir * (-psi / (2.0 * d));
        }
        Relative { dp, dv }
    }

    /// The hold rows are the Bernstein coefficients 1..3, on [0, dt], of the part of ψ₁(τ) that
    /// is affine in Δa — computed here from the held path alone: m(τ) = ψ₁(τ; 0) +
    /// ½(ψ₁(τ; Δa) − ψ₁(τ; −Δa)), sampled, interpolated by a cubic and converted.
    #[test]
    fn hold_rows_are_the_bernstein_coefficients_of_the_psi1_bound() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(41);
        for case in 0..3000 {
            let (g, dt, dist) = (rng.random_range(0.1..60.0), rng.random_range(0.001..0.2), rng.random_range(0.3..4.0));
            let gh = super::super::hold_rate(g, dt);
            let mut r3 = |s: f64| Vec3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s));
            let (r, da) = (Relative { dp: r3(5.0), dv: r3(5.0) }, r3(50.0));
            let m = |tau: f64| {
                psi1_along(&r, Vec3::zeros(), tau, dist, gh)
                    + 0.5 * (psi1_along(&r, da, tau, dist, gh) - psi1_along(&r, -da, tau, dist, gh))
            };
            // Bernstein basis of degree 3 on [0, dt] at four nodes; solve for the coefficients.
            let nodes = [0.0, dt / 3.0, 2.0 * dt / 3.0, dt];
            let basis = |t: f64, k: usize| {
                let s = t / dt;
                [1.0, 3.0, 3.0, 1.0][k] * s.powi(k as i32) * (1.0 - s).powi(3 - k as i32)
            };
            let a = nalgebra::Matrix4::from_fn(|i, k| basis(nodes[i], k));
            let y = nalgebra::Vector4::from_fn(|i, _| m(nodes[i]));
            let b = a.lu().solve(&y).expect("the Bernstein basis is a basis");
            let scale = 1.0 + y.amax() + da.norm() * (r.dp.norm() + r.dv.norm()) * dt;
            // m is a cubic: the interpolant reproduces it anywhere else.
            let t = 0.77 * dt;
            let at_t: f64 = (0..4).map(|k| b[k] * basis(t, k)).sum();
            assert!((at_t - m(t)).abs() <= 1e-9 * scale, "case {case}: m is not a cubic");
            assert!((b[0] - psi1_along(&r, Vec3::zeros(), 0.0, dist, gh)).abs() <= 1e-9 * scale);
            for k in 1..=3u8 {
                let row = SecondOrderTerms::hold(gh, dt, k).row(
                    r.dp,
                    r.dv,
                    r.dp.dot(&r.dv),
                    r.dv.norm_squared(),
                    r.dp.norm_squared() - dist * dist,
                );
                let slack = row.bound - row.coeff.dot(&da);
                assert!(
                    (slack - b[k as usize]).abs() <= 1e-9 * scale,
                    "case {case} row {k}: {slack} vs {}",
                    b[k as usize]
                );
            }
        }
    }

    /// From every state of the safe set, the braking fallbacks Δa = −2γ_h·Δv meet every row of
    /// the pair — the paper's row at the sample (with the user's γ) and the hold rows — at any
    /// γ and dt: what makes the brake split feasible (model §7.3).
    #[test]
    fn the_fallback_meets_every_row_from_the_safe_set() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(43);
        for case in 0..20000 {
            let (g, dt, dist) =
                (rng.random_range(0.05..80.0), rng.random_range(0.0005..0.3), rng.random_range(0.3..4.0));
            let gh = super::super::hold_rate(g, dt);
            let r = state_in_safe_set(&mut rng, dist, gh);
            let mut rows = Vec::new();
            SecondOrderCbf { gamma: g }.rows(&r, dist, 0.0, dt, &mut rows);
            let fallback = r.dv * (-2.0 * gh);
            for (k, row) in rows.iter().enumerate() {
                let slack = row.bound - row.coeff.dot(&fallback);
                let scale = 1.0 + row.bound.abs() + row.coeff.norm() * fallback.norm();
                assert!(slack >= -1e-12 * scale, "case {case} row {k}: γ {g} dt {dt} slack {slack}");
            }
        }
    }

    /// The theorem of model §7.1, tried adversarially: from a state of the safe set, every
    /// input that meets every row — the fallback pushed along random directions to the
    /// boundary of the rows' polyhedron, where the most aggressive inputs lie — keeps h ≥ 0 over
    /// the whole hold (dense sampling and the exact minimum of the quartic) and ends the hold in
    /// the safe set.
    #[test]
    fn inputs_that_meet_the_rows_keep_the_pair_apart_over_the_hold() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(47);
        let mut worst: f64 = 0.0;
        for case in 0..6000 {
            let (g, dt, dist) =
                (rng.random_range(0.05..60.0), rng.random_range(0.001..0.2), rng.random_range(0.3..4.0));
            let gh = super::super::hold_rate(g, dt);
            let r = state_in_safe_set(&mut rng, dist, gh);
            let mut rows = Vec::new();
            SecondOrderCbf { gamma: g }.rows(&r, dist, 0.0, dt, &mut rows);
            let f = r.dv * (-2.0 * gh);
            let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                .normalize();
            // The largest step along `dir` that keeps every row.
            let mut step: f64 = 1e4;
            for row in &rows {
                let rate = row.coeff.dot(&dir);
                if rate > 0.0 {
                    step = f64::min(step, (row.bound - row.coeff.dot(&f)).max(0.0) / rate);
                }
            }
            let da = f + dir * step;
            let d2 = |t: f64| (r.dp + r.dv * t + da * (0.5 * t * t)).norm_squared();
            let mut min2 = f64::INFINITY;
            for k in 0..=2000 {
                min2 = min2.min(d2(dt * k as f64 / 2000.0));
            }
            let slip = dist - min2.sqrt();
            worst = worst.max(slip);
            assert!(slip <= 1e-9 * (1.0 + dist), "case {case}: γ {g} dt {dt}: {slip:.3e} m below D_s");
            let end = psi1_along(&r, da, dt, dist, gh);
            let scale = 1.0 + gh * dist * dist + dist * r.dv.norm();
            assert!(end >= -1e-9 * scale, "case {case}: leaves the safe set, ψ₁(dt) = {end}");
        }
        assert!(worst <= 1e-9, "worst slip {worst:.3e} m");
    }

    /// The half-space row keeps h ≥ 0 over the whole hold for every input it admits, and the
    /// fallback −2γ_h·v meets it from every state of the half-space's safe set.
    #[test]
    fn halfspace_row_holds_over_the_hold_and_admits_the_fallback() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(53);
        for case in 0..20000 {
            let (g, dt) = (rng.random_range(0.05..80.0), rng.random_range(0.0005..0.3));
            let gh = super::super::hold_rate(g, dt);
            let n = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                .normalize();
            let h0 = [0.0, 1e-6, 0.5, 3.0][case % 4] * rng.random_range(0.0..1.0);
            let mut nv = rng.random_range(-6.0..6.0);
            if nv + gh * h0 < 0.0 || case % 5 == 0 {
                nv = -gh * h0; // on ψ₁ = 0
            }
            let lateral = n.cross(&Vec3::new(0.3, -0.2, 0.9)).normalize() * rng.random_range(-3.0..3.0);
            let (p, v) = (n * h0, n * nv + lateral);
            let (row, inside) = second_order_halfspace_row(g, n, 0.0, p, v, dt);
            assert!(inside, "case {case}");
            let fallback = v * (-2.0 * gh);
            assert!(row.bound - row.coeff.dot(&fallback) >= -1e-12 * (1.0 + row.bound.abs() + g * g), "case {case}");
            // The most aggressive admitted input towards the boundary, plus any lateral part.
            let u = n * (-row.bound) + lateral * rng.random_range(-50.0..50.0);
            assert!(row.coeff.dot(&u) - row.bound <= 1e-12 * (1.0 + row.bound.abs() + u.norm()), "case {case}");
            for k in 0..=1000 {
                let t = dt * k as f64 / 1000.0;
                let h = n.dot(&(p + v * t + u * (0.5 * t * t)));
                assert!(h >= -1e-9, "case {case}: h({t}) = {h}");
            }
            let end = n.dot(&(v + u * dt)) + gh * n.dot(&(p + v * dt + u * (0.5 * dt * dt)));
            assert!(end >= -1e-9 * (1.0 + g), "case {case}: ψ₁(dt) = {end}");
        }
    }

    /// The braking row equals d·(ḣ + γh³) ≥ 0 with ḣ by finite differences (dt = 0, no inflation).
    #[test]
    fn braking_row_matches_finite_differences_of_h() {
        let cbf = BrakingCbf { gamma: 0.7 };
        let (dist, accel) = (2.0, 3.0);
        let r = rel([3.5, 1.0, 0.0], [-1.0, 0.2, 0.3]);
        let mut rows = Vec::new();
        cbf.rows(&r, dist, accel, 0.0, &mut rows);
        let da = Vec3::new(0.4, -0.8, 0.1);
        let e = 1e-6;
        let hh = |t: f64| {
            let rr = Relative { dp: r.dp + r.dv * t + da * (0.5 * t * t), dv: r.dv + da * t };
            cbf.h(&rr, dist, accel)
        };
        let hdot = (hh(e) - hh(-e)) / (2.0 * e);
        let h0 = hh(0.0);
        let d = r.dp.norm();
        let lhs = rows[0].bound - rows[0].coeff.dot(&da);
        assert!((lhs - d * (hdot + 0.7 * h0 * h0 * h0)).abs() < 1e-6, "{lhs}");
    }

    #[test]
    fn halfspace_rows_match_finite_differences() {
        let n = Vec3::new(0.0, 0.0, 1.0);
        let (p, v, u) = (Vec3::new(0.0, 0.0, 1.3), Vec3::new(0.0, 0.0, -0.8), Vec3::new(0.1, 0.0, 0.4));
        let mut rows = Vec::new();
        halfspace_rows(2.0, n, 0.5, p, v, 0.1, &mut rows);
        let z = |t: f64| (p + v * t + u * (0.5 * t * t)).z - 0.5;
        let e = 1e-4;
        let psi2 = |tau: f64| {
            (z(tau + e) - 2.0 * z(tau) + z(tau - e)) / (e * e)
                + 4.0 * (z(tau + e) - z(tau - e)) / (2.0 * e)
                + 4.0 * z(tau)
        };
        // The sample row is ψ₂(0) exactly.
        assert!((rows[0].bound - rows[0].coeff.dot(&u) - psi2(0.0)).abs() < 1e-5);
        // The hold row is ψ₂ at some τ in (0, dt], and the tightest of them.
        assert_eq!(rows.len(), 2);
        let row = rows[1];
        let found = (1..=1000).map(|k| k as f64 * 1e-4).any(|t| (row.bound - row.coeff.dot(&u) - psi2(t)).abs() < 1e-5);
        assert!(found, "the hold row is ψ₂ at a τ of the hold");
    }

    /// Any input that meets both rows keeps ψ₂ ≥ 0 over the whole hold, hence h ≥ 0 between
    /// the samples too — on random states, with the tightest inputs the rows allow.
    #[test]
    fn halfspace_rows_hold_over_the_whole_hold() {
        let mut seed = 11u64;
        let mut next = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..3000 {
            let (g, dt) = (0.3 + 10.0 * next(), [0.01, 0.02, 0.1][case % 3]);
            let (h0, nv) = (3.0 * next(), 6.0 * (next() - 0.5));
            let n = Vec3::z();
            let (p, v) = (Vec3::new(0.0, 0.0, h0), Vec3::new(0.0, 0.0, nv));
            let mut rows = Vec::new();
            halfspace_rows(g, n, 0.0, p, v, dt, &mut rows);
            // The smallest nᵀu the rows allow (coeff = −n·q, so nᵀu ≥ −bound/q).
            let w = rows.iter().map(|r| -r.bound / (-r.coeff.z)).fold(f64::NEG_INFINITY, f64::max);
            for k in 0..=200 {
                let t = dt * k as f64 / 200.0;
                let q = 1.0 + 2.0 * g * t + 0.5 * g * g * t * t;
                let psi2 = w * q + 2.0 * g * nv + g * g * h0 + g * g * nv * t;
                assert!(psi2 >= -1e-9 * (1.0 + g * g * (h0 + nv.abs())), "case {case} τ = {t}: ψ₂ = {psi2}");
            }
        }
    }
}
