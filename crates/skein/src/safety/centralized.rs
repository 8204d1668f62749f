//! The centralized filter: one QP over all 3N inputs (the paper's eq. 41).

use super::relaxation::{reset_vars, solve_with_relaxation};
use super::*;

impl SafetyFilter {
    pub(super) fn apply_centralized(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        st: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        let n = p.len();
        let s = &self.settings;
        let range = s.sensing_range_m.unwrap_or(f64::INFINITY);
        let speed_limit = self.speed_limit(dt);
        st.rows.clear();
        st.owners.clear();
        st.other.clear();
        // Largest violation of any row or bound at û, summed as `FilterQp::max_violation` sums
        // it (so the early exit below decides exactly as `solve_with_relaxation` would).
        let mut worst: f64 = 0.0;
        // The largest deficit of a row that no input enters (backup barrier only).
        let mut unmet: f64 = 0.0;
        let cx = RowContext { settings: s, dt };
        // The rows of every pair within range, i < j.
        for i in 0..n {
            for j in (i + 1)..n {
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                let d = rel.dp.norm();
                if d > range {
                    continue;
                }
                let before = st.rows.len();
                let (ai, aj) = (AgentAt { index: i, p: p[i], v: v[i] }, AgentAt { index: j, p: p[j], v: v[j] });
                let mut out = JointRows { rows: &mut st.rows, other: &mut st.other, unmet: &mut unmet };
                let w = self.barrier.joint_pair_rows(&cx, ai, aj, (u_hat[i], u_hat[j]), &mut out);
                let (pi, pj) = (!st.passive.is_empty() && st.passive[i], !st.passive.is_empty() && st.passive[j]);
                if pi && pj {
                    // Neither takes part: nothing to decide.
                    st.rows.truncate(before);
                    st.other.truncate(before);
                    continue;
                }
                // The one that still cooperates owns the row whole, the other's input taken as
                // zero.
                let (owner, other, towards) = if pi { (j, i, rel.dp) } else { (i, j, -rel.dp) };
                if pi || pj {
                    for k in before..st.rows.len() {
                        if pi {
                            st.rows[k].coeff = st.other[k];
                        }
                        st.other[k] = Vec3::zeros();
                        let r = st.rows[k];
                        worst = worst.max(r.coeff.dot(&u_hat[owner]) - r.bound);
                    }
                } else {
                    worst = worst.max(w);
                }
                let what = Constraint::Agent { index: other };
                st.owners.extend((before..st.rows.len()).map(|_| RowOwner { i: owner, what, towards }));
            }
        }
        let pair_count = st.rows.len();
        for i in 0..n {
            let before = st.rows.len();
            self.environment_rows(i, p[i], v[i], dt, speed_limit, None, &mut st.rows, &mut st.owners, &mut unmet);
            let ui = u_hat[i];
            for r in &st.rows[before..] {
                let c = r.coeff;
                worst = worst.max([c.x * ui.x, c.y * ui.y, c.z * ui.z].iter().sum::<f64>() - r.bound);
            }
            let b = s.qp_bound(i, ui);
            for x in [ui.x, ui.y, ui.z] {
                worst = worst.max(-b - x).max(x - b);
            }
        }
        st.joint_relaxed = unmet > 0.0;
        let mut unenforceable = FilterStep { infeasible: unmet > 0.0, max_slack: unmet, ..FilterStep::default() };
        if worst <= 0.0 {
            // û satisfies everything: nothing to solve, no multipliers, no blockers.
            out.copy_from_slice(u_hat);
            st.blockers.iter_mut().for_each(|b| *b = None);
            if let Some(vmax) = speed_limit {
                self.joint_hold_speed(p, v, u_hat, dt, vmax, st, pair_count, out, &mut unenforceable);
                st.joint_relaxed = unenforceable.infeasible;
            }
            return unenforceable;
        }

        let qp = &mut st.qp;
        qp.target.clear();
        qp.target.extend(u_hat.iter().flat_map(|u| [u.x, u.y, u.z]));
        reset_vars(qp, 3 * n, |k| s.qp_bound(k / 3, u_hat[k / 3]));
        qp.rows.clear();
        qp.rhs.clear();
        for (k, row) in st.rows.iter().enumerate() {
            let owner = st.owners[k];
            let (i, c) = (owner.i, row.coeff);
            if let (true, Constraint::Agent { index: j }) = (k < pair_count, owner.what) {
                let o = st.other[k];
                qp.rows.push_row([
                    (3 * i, c.x),
                    (3 * i + 1, c.y),
                    (3 * i + 2, c.z),
                    (3 * j, o.x),
                    (3 * j + 1, o.y),
                    (3 * j + 2, o.z),
                ]);
            } else {
                qp.rows.push_row([(3 * i, c.x), (3 * i + 1, c.y), (3 * i + 2, c.z)]);
            }
            qp.rhs.push(row.bound);
        }

        let mut report = FilterStep::default();
        if let Some(c) = st.capture.as_mut() {
            if qp.max_violation(&qp.target) > 0.0 {
                c.push(qp.clone());
            }
        }
        solve_with_relaxation(st.solver.as_mut(), s.solver, qp, &mut st.sol, s.slack_weight, &mut report);
        report.infeasible |= unenforceable.infeasible;
        report.max_slack = report.max_slack.max(unenforceable.max_slack);
        st.joint_relaxed = report.infeasible || report.failed;
        for (i, o) in out.iter_mut().enumerate() {
            *o = Vec3::new(st.sol.x[3 * i], st.sol.x[3 * i + 1], st.sol.x[3 * i + 2]);
        }
        if let Some(vmax) = speed_limit {
            self.joint_hold_speed(p, v, u_hat, dt, vmax, st, pair_count, out, &mut report);
            st.joint_relaxed = report.infeasible || report.failed;
        }
        report.active = out.iter().zip(u_hat).any(|(a, b)| (a - b).norm() > 1e-9);
        // Most binding constraint per agent, for deadlock resolution.
        let best = &mut st.blocker_mult;
        best.clear();
        best.resize(n, 0.0);
        st.blockers.iter_mut().for_each(|b| *b = None);
        for (k, owner) in st.owners.iter().enumerate() {
            let m = st.sol.row_mult.get(k).copied().unwrap_or(0.0);
            let pair = match owner.what {
                Constraint::Agent { index } => Some(index),
                _ => None,
            };
            let towards = match pair {
                Some(_) => owner.towards.try_normalize(1e-12).unwrap_or(Vec3::x()),
                None => owner.towards,
            };
            if m > best[owner.i] {
                best[owner.i] = m;
                st.blockers[owner.i] = Some(Blocker { what: owner.what, towards });
            }
            if let Some(j) = pair {
                if m > best[j] {
                    best[j] = m;
                    st.blockers[j] = Some(Blocker { what: Constraint::Agent { index: owner.i }, towards: -towards });
                }
            }
        }
        report
    }

    /// The speed step over the swarm (model §7.5, [`super::speed`]): every agent's input `out`
    /// moved towards its fallback by one common λ, the largest any agent needs for its
    /// end-of-hold speed to be within `vmax` (m/s). A common λ keeps every pair row (on
    /// u_i − u_j) that the QP's answer and the joint fallback both meet; a row the step breaks
    /// (where the fallback breaks it: best effort) makes the step infeasible.
    #[allow(clippy::too_many_arguments)]
    fn joint_hold_speed(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        vmax: f64,
        st: &mut FilterState,
        pair_count: usize,
        out: &mut [Vec3],
        report: &mut FilterStep,
    ) {
        let s = &self.settings;
        let cx = RowContext { settings: s, dt };
        let fallback = |i: usize| {
            let backup = self.barrier.backup_input(&cx, AgentAt { index: i, p: p[i], v: v[i] });
            s.speed_fallback(v[i], backup, dt, s.qp_bound(i, u_hat[i]))
        };
        let lambda =
            (0..out.len()).map(|i| super::speed::speed_pull(out[i], fallback(i), v[i], dt, vmax)).fold(0.0, f64::max);
        if lambda == 0.0 {
            return;
        }
        let before: Vec<Vec3> = out.to_vec();
        for (i, o) in out.iter_mut().enumerate() {
            let f = fallback(i);
            *o += (f - *o) * lambda;
            if st.blockers[i].is_none() {
                let towards = v[i].try_normalize(1e-12).unwrap_or(Vec3::x());
                st.blockers[i] = Some(Blocker { what: Constraint::SpeedLimit, towards });
            }
        }
        let row_at = |k: usize, x: &[Vec3]| {
            let (r, owner) = (st.rows[k], st.owners[k]);
            let mut g = r.coeff.dot(&x[owner.i]);
            if let (true, Constraint::Agent { index: j }) = (k < pair_count, owner.what) {
                g += st.other[k].dot(&x[j]);
            }
            g
        };
        let mut broken = 0.0f64;
        for k in 0..st.rows.len() {
            let bound = st.rows[k].bound;
            if super::speed::breaks(row_at(k, &before), bound) == 0.0 {
                broken = broken.max(super::speed::breaks(row_at(k, out), bound));
            }
        }
        if broken > 0.0 {
            report.infeasible = true;
            report.max_slack = report.max_slack.max(broken);
        }
    }
}
