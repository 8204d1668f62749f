//! An agent's own rows: obstacles, floor, ceiling and the speed limit (model §7.5, §7.6).

use super::*;

impl SafetyFilter {
    /// Appends agent i's environment rows (obstacles, floor, ceiling, the speed limit
    /// `speed_limit`) on its own input. With `fallback` (the brake split's u_i^f and its drift
    /// tolerance) each constraint's rows are relaxed to what the fallback achieves as pair rows
    /// are (see [`ShareRule::Brake`]): the rows the barrier marks loose by any miss (the
    /// second-order barrier's, while the agent is in the constraint's safe set up to the
    /// violation tolerance), the strict ones only by the drift — so the fallback stays feasible
    /// for the agent's own QP.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn environment_rows(
        &self,
        i: usize,
        p: Vec3,
        v: Vec3,
        dt: f64,
        speed_limit: Option<f64>,
        fallback: Option<(Vec3, f64)>,
        rows: &mut Vec<CbfRow>,
        owners: &mut Vec<RowOwner>,
        unmet: &mut f64,
    ) {
        let s = &self.settings;
        // Nothing to add (sphere-swap, the paper): skip the backup input and the row scan.
        if s.obstacles.is_empty() && s.altitude_min_m.is_none() && s.altitude_max_m.is_none() && speed_limit.is_none() {
            return;
        }
        let start = rows.len();
        // Rows before these may have no owners (decentralized pair rows): owners[k − offset].
        let offset = rows.len() - owners.len();
        // The first `strict` rows of a constraint are relaxed only by the drift, the rest to
        // whatever the fallback achieves (the barrier says which: `obstacle_rows`).
        let relax = |rows: &mut [CbfRow], strict: usize| {
            if let Some((fi, drift)) = fallback {
                for (k, r) in rows.iter_mut().enumerate() {
                    let miss = r.coeff.dot(&fi) - r.bound;
                    if miss > 0.0 && (k >= strict || miss <= drift) {
                        r.bound += miss;
                    }
                }
            }
        };
        // The backup barrier: the agent's own braking path; while the agent is outside the
        // real keep-out set its rows (for the hold-inflated one) are relaxed to what the backup
        // input achieves, so that input stays feasible for every row.
        let cx = RowContext { settings: s, dt };
        let me = AgentAt { index: i, p, v };
        let backup = self.barrier.backup_input(&cx, me);
        let backup_relax = |rows: &mut [CbfRow], outside: bool| {
            if let (Some(ub), true) = (backup, outside) {
                rows.iter_mut().for_each(|r| r.bound = r.bound.max(r.coeff.dot(&ub)));
            }
        };
        for (k, o) in s.obstacles.iter().enumerate() {
            let c = Vec3::from(o.centre);
            let rel = Relative { dp: p - c, dv: v };
            if s.sensing_range_m.is_some_and(|r| rel.dp.norm() - o.radius > r) {
                continue;
            }
            let before = rows.len();
            let strict = self.barrier.obstacle_rows(&cx, me, c, o.radius, rows);
            relax(&mut rows[before..], strict);
            backup_relax(&mut rows[before..], rel.dp.norm() >= o.radius);
            let towards = (c - p).try_normalize(1e-12).unwrap_or(Vec3::x());
            let what = Constraint::Obstacle { index: k };
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what, towards }));
        }
        let up = Vec3::z();
        if let Some(zmin) = s.altitude_min_m {
            let before = rows.len();
            let strict = self.barrier.halfspace_rows(&cx, me, up, zmin, rows);
            relax(&mut rows[before..], strict);
            backup_relax(&mut rows[before..], p.z >= zmin);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what: Constraint::Floor, towards: -up }));
        }
        if let Some(zmax) = s.altitude_max_m {
            let before = rows.len();
            let strict = self.barrier.halfspace_rows(&cx, me, -up, -zmax, rows);
            relax(&mut rows[before..], strict);
            backup_relax(&mut rows[before..], p.z <= zmax);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, what: Constraint::Ceiling, towards: up }));
        }
        if let Some(vm) = speed_limit {
            // h = v_max² − ‖v‖², ḣ + γh ≥ 0 at the sample: −2vᵀu + γ(v_max² − ‖v‖²) ≥ 0. It
            // shapes how the speed approaches the limit; the limit itself is held at the end of
            // the hold by the speed step (`SafetyFilter::hold_speed`). The brake-split fallback
            // −κv meets it (−2κ‖v‖² ≤ γ(v_max² − ‖v‖²) within the limit), so it never costs
            // feasibility there.
            rows.push(CbfRow { coeff: v * 2.0, bound: s.gamma * (vm * vm - v.norm_squared()) });
            let towards = v.try_normalize(1e-12).unwrap_or(Vec3::x());
            owners.push(RowOwner { i, what: Constraint::SpeedLimit, towards });
        }
        // A row no input enters (a stopped agent's speed row, the backup barrier of a stopped
        // or receding agent) cannot go into a QP: it is left out if it holds, and its deficit
        // is reported (as an infeasible step) if it does not.
        let mut k = start;
        while k < rows.len() {
            if rows[k].coeff.norm_squared() == 0.0 {
                *unmet = unmet.max(-rows[k].bound);
                rows.remove(k);
                owners.remove(k - offset);
            } else {
                k += 1;
            }
        }
    }
}
