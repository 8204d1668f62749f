//! What a barrier's filter rows are built from and go into, shared by both filter modes and
//! every barrier kind ([`super::Barrier`]'s filter methods).

use super::*;

/// What every row of one step depends on besides the agents: the settings and the hold dt.
#[derive(Debug, Clone, Copy)]
pub struct RowContext<'a> {
    /// The filter's settings.
    pub settings: &'a SafetySettings,
    /// The hold (s).
    pub dt: f64,
}

impl RowContext<'_> {
    /// Braking authority a_i + a_j of a pair (m/s²): the box guarantees a_max along any
    /// direction; 0 without a box.
    pub fn braking_accel(&self) -> f64 {
        self.settings.accel_max.map_or(0.0, |a| 2.0 * a)
    }
}

/// An agent as its rows see it: index (0-based), position (m), velocity (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentAt {
    /// Its index (0-based).
    pub index: usize,
    /// Position (m).
    pub p: Vec3,
    /// Velocity (m/s).
    pub v: Vec3,
}

/// Where one agent's pair rows go (decentralized): the rows on its own input, the neighbour
/// behind each, and the largest deficit of a row no input of the agent enters (m/s²), which
/// cannot go into a QP and is counted instead.
pub struct AgentRows<'a> {
    /// Rows coeffᵀu_i ≤ bound.
    pub rows: &'a mut Vec<CbfRow>,
    /// The neighbour behind each row, grouped by neighbour in the sensed order.
    pub row_j: &'a mut Vec<u32>,
    /// Largest deficit of a row left out because no input enters it.
    pub unmet: &'a mut f64,
}

/// Where a pair's rows go in the joint QP (centralized): each row's coefficient on u_i in
/// `rows` (with the bound), on u_j in `other`, and the largest deficit of a row neither input
/// enters.
pub struct JointRows<'a> {
    /// Rows, with their coefficient on u_i.
    pub rows: &'a mut Vec<CbfRow>,
    /// Each row's coefficient on u_j.
    pub other: &'a mut Vec<Vec3>,
    /// Largest deficit of a row left out because no input enters it.
    pub unmet: &'a mut f64,
}

/// How agent i takes its part of a pair row (model §7.3): a fixed share of the bound — ρ when i
/// is the pair's lower index, 1 − ρ otherwise, so the two parts add up to the bound — or the
/// brake split around the common fallback u^f = −κv, κ = 2γ_h (`fi` = u_i^f, m/s²).
///
/// Against an agent that no longer cooperates (`passive`: it dropped out, model §9) agent i
/// takes the whole row, with the other's acceleration taken as zero: it no longer takes any
/// part, and what it does is unknown.
#[derive(Debug, Clone, Copy)]
pub struct AgentShare<'a> {
    /// The share rule.
    pub rule: ShareRule,
    /// Agent i's index.
    pub i: usize,
    /// ρ, the lower index's share.
    pub share: f64,
    /// Agent i's brake fallback u_i^f = −κv_i (m/s²), κ = [`SafetySettings::fallback_rate`].
    pub fi: Vec3,
    /// The brake split's largest miss of a strict row tolerated as drift:
    /// 2γ²D_s·[`crate::sim::metrics::VIOLATION_TOL_M`] (m²/s², a sample row's γ²h at that
    /// depth).
    pub drift: f64,
    /// Per agent, whether it no longer cooperates; empty when every agent does.
    pub passive: &'a [bool],
}

impl AgentShare<'_> {
    /// Whether agent `j` no longer cooperates.
    #[inline(always)]
    pub fn is_passive(&self, j: usize) -> bool {
        !self.passive.is_empty() && self.passive[j]
    }

    /// Agent i's part of the row `r` of its pair with agent `j`, where `dfall` = u_i^f − u_j^f
    /// and `relax` says that the brake split may relax the row to what the fallbacks achieve,
    /// whatever their miss (see [`ShareRule::Brake`]); otherwise only a miss up to the drift.
    #[inline(always)]
    pub fn take(&self, r: CbfRow, j: usize, dfall: Vec3, relax: bool) -> CbfRow {
        match self.rule {
            ShareRule::Fixed => self.take_fixed(r, j),
            _ if self.is_passive(j) => r,
            ShareRule::Brake => self.take_brake(r, dfall, relax),
        }
    }

    /// Agent i's fixed share of its pair with `j`: ρ if i < j, else 1 − ρ.
    #[inline(always)]
    pub fn fixed_share(&self, j: usize) -> f64 {
        if self.is_passive(j) {
            1.0
        } else if self.i < j {
            self.share
        } else {
            1.0 - self.share
        }
    }

    /// [`Self::take`] under [`ShareRule::Fixed`].
    #[inline(always)]
    pub fn take_fixed(&self, r: CbfRow, j: usize) -> CbfRow {
        CbfRow { coeff: r.coeff, bound: r.bound * self.fixed_share(j) }
    }

    /// [`Self::take`] under [`ShareRule::Brake`]: agent i keeps gᵀu_i ≤ gᵀu_i^f + ½m of the
    /// row gᵀ(u_i − u_j) ≤ k, m = k − gᵀ(u_i^f − u_j^f) the fallbacks' slack (j keeps the
    /// mirror image, so the two add up to k). A miss m < 0 is relaxed to 0 when `relax`, or
    /// when it is within the drift.
    #[inline(always)]
    pub fn take_brake(&self, r: CbfRow, dfall: Vec3, relax: bool) -> CbfRow {
        let slack = r.bound - r.coeff.dot(&dfall);
        let slack = if relax || slack >= -self.drift { slack.max(0.0) } else { slack };
        CbfRow { coeff: r.coeff, bound: r.coeff.dot(&self.fi) + 0.5 * slack }
    }
}

/// `*worst = worst.max(x)` for a `worst` that is never NaN, without `f64::max`'s NaN fix-up
/// (a NaN `x` leaves `worst` as it is, as `f64::max` would).
#[inline(always)]
pub(crate) fn raise(worst: &mut f64, x: f64) {
    if x > *worst {
        *worst = x;
    }
}

/// [`super::cbf::second_order_pair`] appended to a vector.
#[cfg(test)]
pub(super) fn second_order_rows(g: f64, dist: f64, rel: &Relative, dt: f64, out: &mut Vec<CbfRow>) {
    let rows = super::cbf::second_order_pair(&super::cbf::PairTerms::new(g, dist, dt), rel.dp, rel.dv);
    out.extend_from_slice(rows.rows());
}
