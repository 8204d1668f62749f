//! Pair rows shared by both filter modes: the second-order rows with their per-step terms
//! computed once, and the backup barrier's rows of a pair.

use super::*;

/// The per-step constants of the second-order rows: the terms at the sample and at the end
/// of the hold (when dt > 0), and D² (m²).
#[derive(Debug, Clone, Copy)]
pub(super) struct PairTerms {
    sample: SecondOrderTerms,
    hold: Option<SecondOrderTerms>,
    dist2: f64,
}

impl PairTerms {
    pub(super) fn new(gamma: f64, dist: f64, dt: f64) -> Self {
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
pub(super) fn second_order_pair(t: &PairTerms, dp: Vec3, dv: Vec3) -> (CbfRow, Option<CbfRow>) {
    let (pv, vv) = (dp.dot(&dv), dv.norm_squared());
    let h = dp.norm_squared() - t.dist2;
    (t.sample.row_without_dv(dp, pv, vv, h), t.hold.map(|k| k.row(dp, dv, pv, vv, h)))
}

impl SafetyFilter {
    /// Agent `i` as the backup barrier sees it (`None` for a state that is not finite, which
    /// the simulator reports).
    pub(super) fn backup_agent(&self, i: usize, p: &[Vec3], v: &[Vec3]) -> Option<backup::BackupAgent> {
        backup::BackupAgent::new(p[i], v[i], self.settings.accel_bound(i)).ok()
    }

    /// Calls `take` with each row of the pair (`bi`, `bj`) under the backup barrier: one per
    /// local minimiser of the pair's braking-path distance and [`BACKUP_SAMPLES`] more at
    /// interior path times (which cover a flat or shifting minimum), with D_s inflated for the
    /// hold and the hold term ([`backup::with_hold_term`]). While the pair is outside D_s, a
    /// bound the backup inputs miss (the inflated h a little below 0 after a hold, the hold
    /// term, an interior time where the distance still falls) is raised to what they achieve,
    /// so the QP stays feasible; a pair already inside D_s keeps its rows as they are, so that
    /// the relaxation, if needed, pulls it back out (and is counted).
    pub(super) fn backup_pair_rows(
        &self,
        bi: &backup::BackupAgent,
        bj: &backup::BackupAgent,
        dt: f64,
        mut take: impl FnMut(backup::PairRow),
    ) {
        let s = &self.settings;
        let bb = backup::BackupBarrier { gamma: s.gamma };
        let dist = backup::hold_distance(bi, bj, s.safety_distance_m, dt);
        let outside = (bi.p() - bj.p()).norm() >= s.safety_distance_m;
        let (ub_i, ub_j) = (bi.backup_input(), bj.backup_input());
        let mut each = |r: backup::PairRow, delta: Vec3| {
            let mut r = backup::with_hold_term(r, delta, dt);
            if outside {
                r.bound = r.bound.max(r.coeff_i.dot(&ub_i) + r.coeff_j.dot(&ub_j));
            }
            take(r);
        };
        bb.each_pair_row(bi, bj, dist, &mut each);
        let t_hi = bi.stop_time().max(bj.stop_time());
        if t_hi > 0.0 {
            for k in 1..=BACKUP_SAMPLES {
                let (r, delta) = bb.row_at_tau(bi, bj, dist, t_hi * k as f64 / (BACKUP_SAMPLES + 1) as f64);
                each(r, delta);
            }
        }
    }

    /// Braking authority a_i + a_j of a pair (m/s²): the box guarantees a_max along any direction.
    pub(super) fn braking_accel(&self) -> f64 {
        self.settings.accel_max.map_or(0.0, |a| 2.0 * a)
    }
}

/// [`second_order_pair`] appended to a vector.
#[cfg(test)]
pub(super) fn second_order_rows(g: f64, dist: f64, rel: &Relative, dt: f64, out: &mut Vec<CbfRow>) {
    let (r0, r1) = second_order_pair(&PairTerms::new(g, dist, dt), rel.dp, rel.dv);
    out.push(r0);
    out.extend(r1);
}
