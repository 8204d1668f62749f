//! The centralized filter: one QP over all 3N inputs (the paper's eq. 41).

use super::pairs::{second_order_pair, PairTerms};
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
        let speed_limit = s.speed_limit(dt);
        st.rows.clear();
        st.owners.clear();
        st.other.clear();
        // Largest violation of any row or bound at û, summed as `FilterQp::max_violation` sums
        // it (so the early exit below decides exactly as `solve_with_relaxation` would).
        let mut worst: f64 = 0.0;
        // The largest deficit of a row that no input enters (backup barrier only).
        let mut unmet: f64 = 0.0;
        let terms = PairTerms::new(s.gamma, s.safety_distance_m, dt);
        // Pair rows on Δa = u_i − u_j, i < j.
        for i in 0..n {
            for j in (i + 1)..n {
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                let d = rel.dp.norm();
                if d > range {
                    continue;
                }
                let before = st.rows.len();
                match s.cbf {
                    // The barrier's own rows, with the τ = 0 row's vanishing terms left out.
                    CbfKind::SecondOrder => {
                        let (r0, r1) = second_order_pair(&terms, rel.dp, rel.dv);
                        st.rows.push(r0);
                        st.rows.extend(r1);
                    }
                    CbfKind::Braking => {
                        self.barrier.rows(&rel, s.safety_distance_m, self.braking_accel(), dt, &mut st.rows)
                    }
                    CbfKind::Backup => {
                        // Rows on u_i and u_j separately; the coefficient on u_j goes to `other`.
                        // A row no input enters (a pair already inside D_s, stopped or
                        // separating) cannot go into the QP: if it fails, the step is infeasible.
                        let (bi, bj) = (self.backup_agent(i, p, v), self.backup_agent(j, p, v));
                        if let (Some(bi), Some(bj)) = (bi, bj) {
                            self.backup_pair_rows(&bi, &bj, dt, |r| {
                                if r.coeff_i.norm_squared() + r.coeff_j.norm_squared() > 0.0 {
                                    st.rows.push(CbfRow { coeff: r.coeff_i, bound: r.bound });
                                    st.other.push(r.coeff_j);
                                } else {
                                    unmet = unmet.max(-r.bound);
                                }
                            });
                        }
                        let towards = -rel.dp;
                        let (ui, uj) = (u_hat[i], u_hat[j]);
                        for (r, cj) in st.rows[before..].iter().zip(&st.other[before..]) {
                            worst = worst.max(r.coeff.dot(&ui) + cj.dot(&uj) - r.bound);
                            st.owners.push(RowOwner { i, what: Constraint::Agent { index: j }, towards });
                        }
                        continue;
                    }
                }
                let towards = -rel.dp;
                let (ui, uj) = (u_hat[i], u_hat[j]);
                for r in &st.rows[before..] {
                    let c = r.coeff;
                    let terms = [c.x * ui.x, c.y * ui.y, c.z * ui.z, -c.x * uj.x, -c.y * uj.y, -c.z * uj.z];
                    worst = worst.max(terms.iter().sum::<f64>() - r.bound);
                    st.owners.push(RowOwner { i, what: Constraint::Agent { index: j }, towards });
                    st.other.push(-c);
                }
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
        let unenforceable = FilterStep { infeasible: unmet > 0.0, max_slack: unmet, ..FilterStep::default() };
        if worst <= 0.0 {
            // û satisfies everything: nothing to solve, no multipliers, no blockers.
            out.copy_from_slice(u_hat);
            st.blockers.iter_mut().for_each(|b| *b = None);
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
        solve_with_relaxation(st.solver.as_mut(), qp, &mut st.sol, s.slack_weight, &mut report);
        report.infeasible |= unenforceable.infeasible;
        report.max_slack = report.max_slack.max(unenforceable.max_slack);
        st.joint_relaxed = report.infeasible || report.failed;
        for (i, o) in out.iter_mut().enumerate() {
            *o = Vec3::new(st.sol.x[3 * i], st.sol.x[3 * i + 1], st.sol.x[3 * i + 2]);
        }
        report.active = out.iter().zip(u_hat).any(|(a, b)| (a - b).norm() > 1e-9);
        // Most binding constraint per agent, for deadlock resolution.
        let mut best = vec![0.0f64; n];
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
}
