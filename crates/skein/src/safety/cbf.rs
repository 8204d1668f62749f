//! Control barrier functions for a pair of double integrators (model §7, paper §4.2, eq. 39–40).
//!
//! A barrier sees the relative state Δp = p_i − p_j, Δv = v_i − v_j of agent i with respect to j
//! (or to a fixed obstacle, for which v_j = u_j = 0) and produces linear rows on the relative
//! input Δa = u_i − u_j of the form `coeffᵀ Δa ≤ bound`.
//!
//! ## Sample-and-hold robustness
//! The paper's conditions hold in continuous time; skein applies u at sample instants and holds
//! it for dt. Each kind therefore strengthens its condition so that the *sampled* trajectory
//! never goes below D_s:
//! - [`SecondOrderCbf`] enforces ψ₂ = ḧ + 2γḣ + γ²h ≥ 0 at *both ends* of the hold interval.
//!   Under a held Δa, ψ₂(τ) is a polynomial in τ whose ‖Δa‖² terms all have non-negative
//!   coefficients (3τ², 2γτ³, γ²τ⁴/4); dropping them leaves a lower bound ℓ(τ) that is linear in
//!   Δa, so `ℓ(0) ≥ 0` (the paper's row exactly) and `ℓ(dt) ≥ 0` are two linear rows. ψ₂ then
//!   stays ≥ 0 across the step up to the O(dt²) curvature of ℓ, hence ψ₁ = ḣ + γh and h stay ≥ 0.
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
        let brake = -2.0 * s.gamma;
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
    /// `centre` (m); returns how many of them are rows at the sample (the rest, end-of-hold
    /// rows, which the brake split may relax). The default: [`Self::rows`] on the agent's state
    /// relative to the centre with its own bound as the braking authority, one sample row.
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
    /// vector, `c` in m).
    fn halfspace_rows(&self, cx: &RowContext<'_>, me: AgentAt, n: Vec3, c: f64, out: &mut Vec<CbfRow>) {
        halfspace_rows(cx.settings.gamma, n, c, me.p, me.v, cx.dt, out);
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

/// Second-order (exponential) CBF: h = ‖Δp‖² − D², enforce (d/dt + γ)² h ≥ 0 (model §7):
/// −2Δpᵀ(u_i − u_j) ≤ 2‖Δv‖² + 4γΔpᵀΔv + γ²h at the sample, plus the end-of-hold row
/// described in the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondOrderCbf {
    /// Decay rate γ (1/s), > 0.
    pub gamma: f64,
}

impl SecondOrderCbf {
    /// ℓ(τ) ≥ 0 as a row: −c(τ)ᵀΔa ≤ k(τ), where ψ₂(τ) ≥ ℓ(τ) = k(τ) + c(τ)ᵀΔa.
    pub fn row_at(&self, rel: &Relative, dist: f64, tau: f64) -> CbfRow {
        let (dp, dv) = (rel.dp, rel.dv);
        let terms = SecondOrderTerms::new(self.gamma, tau);
        let h = dp.norm_squared() - dist * dist;
        terms.row(dp, dv, dp.dot(&dv), dv.norm_squared(), h)
    }
}

/// The parts of the second-order row ℓ(τ) ≥ 0 that depend on γ and τ only, so that a filter
/// computes them once per step rather than once per pair. Collecting the powers of τ,
///
/// ```text
///   c(τ) = α Δp + β Δv,         α = 2 + 4γτ + γ²τ²,  β = 6τ + 6γτ² + γ²τ³,
///   k(τ) = α ‖Δv‖² + ε ΔpᵀΔv + γ² h,                 ε = 4γ + 2γ²τ,
/// ```
///
/// and the row is −c(τ)ᵀΔa ≤ k(τ). At τ = 0 it is the paper's row, −2Δpᵀ(u_i − u_j) ≤
/// 2‖Δv‖² + 4γΔpᵀΔv + γ²h (β = 0, whose Δv term is then left out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondOrderTerms {
    alpha: f64,
    beta: f64,
    eps: f64,
    g2: f64,
}

impl SecondOrderTerms {
    /// The terms for decay rate `gamma` (1/s) at `tau` (s) into the hold.
    pub fn new(gamma: f64, tau: f64) -> Self {
        let (g, g2) = (gamma, gamma * gamma);
        Self {
            alpha: 2.0 + 4.0 * g * tau + g2 * tau * tau,
            beta: 6.0 * tau + 6.0 * g * tau * tau + g2 * tau * tau * tau,
            eps: 4.0 * g + 2.0 * g2 * tau,
            g2,
        }
    }

    /// The row for Δp (m), Δv (m/s), ΔpᵀΔv, ‖Δv‖² and h = ‖Δp‖² − D² (m²).
    #[inline(always)]
    pub fn row(&self, dp: Vec3, dv: Vec3, pv: f64, vv: f64, h: f64) -> CbfRow {
        if self.beta == 0.0 {
            return self.row_without_dv(dp, pv, vv, h);
        }
        CbfRow { coeff: -(dp * self.alpha + dv * self.beta), bound: self.alpha * vv + self.eps * pv + self.g2 * h }
    }

    /// [`Self::row`] for terms known to have β = 0 (those at τ = 0), without testing it.
    #[inline(always)]
    pub fn row_without_dv(&self, dp: Vec3, pv: f64, vv: f64, h: f64) -> CbfRow {
        debug_assert!(self.beta == 0.0);
        CbfRow { coeff: -(dp * self.alpha), bound: self.alpha * vv + self.eps * pv + self.g2 * h }
    }
}

impl Barrier for SecondOrderCbf {
    fn name(&self) -> &'static str {
        "second-order"
    }

    fn h(&self, rel: &Relative, dist: f64, _accel: f64) -> f64 {
        rel.dp.norm_squared() - dist * dist
    }

    fn rows(&self, rel: &Relative, dist: f64, _accel: f64, dt: f64, out: &mut Vec<CbfRow>) {
        out.push(self.row_at(rel, dist, 0.0));
        if dt > 0.0 {
            out.push(self.row_at(rel, dist, dt));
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
        // The same rows as `rows`, with the per-step terms computed once.
        let s = cx.settings;
        let terms = PairTerms::new(s.gamma, s.safety_distance_m, cx.dt);
        let brake = -2.0 * s.gamma;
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
        // The barrier's own rows, with the τ = 0 row's vanishing terms left out.
        let before = out.rows.len();
        let terms = PairTerms::new(self.gamma, cx.settings.safety_distance_m, cx.dt);
        let (r0, r1) = second_order_pair(&terms, i.p - j.p, i.v - j.v);
        out.rows.push(r0);
        out.rows.extend(r1);
        joint_delta_rows(out, before, ui, uj)
    }

    fn has_far_field_bound(&self) -> bool {
        true
    }

    /// Both rows (τ = 0 and τ = dt; the τ = dt bound is the weaker): the bound
    /// k(τ) ≥ γ²(d² − D²) − (4γ + 2γ²τ)·d·w (the ‖Δv‖² terms are ≥ 0) and the coefficient
    /// ‖c(τ)‖ ≤ d(2 + 4γτ + γ²τ²) + w(6τ + 6γτ² + γ²τ³), so the row holds when
    /// f(d) = ρ·γ²(d² − D²) − ρ(4γ + 2γ²τ)dw − a·‖c‖ > 0. f is a quadratic in d whose smaller
    /// root is ≤ 0, so f(d) > 0 for one d > 0 implies it for every larger d.
    fn far_field_clear(&self, cx: &RowContext<'_>, d: f64, rho: f64, a: f64, w: f64) -> bool {
        let (g, dd, t) = (cx.settings.gamma, cx.settings.safety_distance_m, cx.dt);
        let lead = rho * g * g * (d * d - dd * dd);
        let cross = rho * (4.0 * g + 2.0 * g * g * t) * d * w;
        let coeff = d * (2.0 + 4.0 * g * t + g * g * t * t) + w * (6.0 * t + 6.0 * g * t * t + g * g * t * t * t);
        lead - cross - a * coeff > 1e-9 * (1.0 + rho * g * g * d * d)
    }

    fn sensing_speed_ok(&self, s: &SafetySettings, w: f64, re: f64, _dt: f64) -> bool {
        let (d, g) = (s.safety_distance_m, s.gamma);
        re > d && w <= g * (re * re - d * d) / (2.0 * re)
    }
}

/// The per-step constants of the second-order rows: the terms at the sample and at the end
/// of the hold (when dt > 0), and D² (m²).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairTerms {
    sample: SecondOrderTerms,
    hold: Option<SecondOrderTerms>,
    dist2: f64,
}

impl PairTerms {
    pub(crate) fn new(gamma: f64, dist: f64, dt: f64) -> Self {
        Self {
            sample: SecondOrderTerms::new(gamma, 0.0),
            hold: (dt > 0.0).then(|| SecondOrderTerms::new(gamma, dt)),
            dist2: dist * dist,
        }
    }
}

/// Exactly the rows of [`SecondOrderCbf::rows`] for Δp, Δv (same operations in the same order,
/// so the same bits — a unit test holds it to that), with the quantities both rows share
/// computed once: the row at the sample and, when dt > 0, the end-of-hold row.
#[inline(always)]
pub(crate) fn second_order_pair(t: &PairTerms, dp: Vec3, dv: Vec3) -> (CbfRow, Option<CbfRow>) {
    let (pv, vv) = (dp.dot(&dv), dv.norm_squared());
    let h = dp.norm_squared() - t.dist2;
    (t.sample.row_without_dv(dp, pv, vv, h), t.hold.map(|k| k.row(dp, dv, pv, vv, h)))
}

/// Appends agent i's part, by `take` ([`AgentShare`]), of the second-order rows of every sensed
/// agent to `rows` (with j in `row_j`); returns the largest violation at û_i = `ui`,
/// at least 0. `brake` = −2γ.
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
        // u_i^f − u_j^f = −2γ·Δv.
        let dfall = dv * brake;
        let (r0, r1) = second_order_pair(terms, dp, dv);
        let r0 = take(r0, j, dfall, false);
        raise(&mut worst, r0.coeff.dot(&ui) - r0.bound);
        rows.push(r0);
        row_j.push(j as u32);
        if let Some(r1) = r1 {
            let r1 = take(r1, j, dfall, true);
            raise(&mut worst, r1.coeff.dot(&ui) - r1.bound);
            rows.push(r1);
            row_j.push(j as u32);
        }
    }
    worst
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
