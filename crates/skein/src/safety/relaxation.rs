//! Solving a filter QP honestly: the oracle confirms an `Infeasible` verdict, an infeasible QP
//! is re-solved with one slack on every row and counted, a failed solve is said.

use super::{FilterStep, SolverChoice};
use crate::qp::{FilterQp, QpSolution, QpSolver, QpStatus};
use std::time::Instant;

/// Largest row violation (in the rows' units, m/s² for most) of the oracle's answer that still
/// counts as feasible when it overrules an `Infeasible` verdict of the dedicated solver.
pub(super) const ORACLE_FEASIBILITY_TOL: f64 = 1e-7;

/// Resets a QP's variables to `n` unit-weight inputs with the box |x_k| ≤ `bound(k)`.
pub(super) fn reset_vars(qp: &mut FilterQp, n: usize, bound: impl Fn(usize) -> f64) {
    qp.target.truncate(n);
    qp.weights.clear();
    qp.weights.resize(n, 1.0);
    qp.lower.clear();
    qp.lower.extend((0..n).map(|k| -bound(k)));
    qp.upper.clear();
    qp.upper.extend((0..n).map(&bound));
}

/// `solver.solve(qp, sol)`, counted and timed in `report`.
pub(super) fn timed_solve(
    solver: &mut dyn QpSolver,
    qp: &FilterQp,
    sol: &mut QpSolution,
    report: &mut FilterStep,
) -> QpStatus {
    let t0 = Instant::now();
    let status = solver.solve(qp, sol);
    let dt = t0.elapsed().as_secs_f64();
    report.solves += 1;
    report.solve_time_s += dt;
    report.max_solve_s = report.max_solve_s.max(dt);
    status
}

/// Solves `qp` with `solver`, the general solver of `choice`; on infeasibility re-solves with
/// one slack s ≥ 0 on every row (cost ½·w·s²), recording what happened in `report`. Leaves `qp`
/// as it was given. When nothing constrains the target (no violated row or bound) the solver is
/// skipped. The oracle of `choice` confirms an `Infeasible` verdict and retries a failed
/// relaxed solve.
pub(super) fn solve_with_relaxation(
    solver: &mut dyn QpSolver,
    choice: SolverChoice,
    qp: &mut FilterQp,
    sol: &mut QpSolution,
    slack_weight: f64,
    report: &mut FilterStep,
) {
    let n = qp.vars();
    if qp.max_violation(&qp.target) <= 0.0 {
        sol.x.clear();
        sol.x.extend_from_slice(&qp.target);
        sol.row_mult.clear();
        sol.row_mult.resize(qp.rows.len(), 0.0);
        return;
    }
    let status = timed_solve(solver, qp, sol, report);
    if status == QpStatus::Solved {
        return;
    }
    if status == QpStatus::Infeasible {
        // The dedicated solver's verdict rests on a dependence test with a tolerance; in a
        // crowd of nearly parallel rows it can call a feasible QP infeasible. A step is counted
        // infeasible only when the oracle agrees.
        if let Some(mut oracle) = choice.oracle() {
            let verdict = timed_solve(oracle.as_mut(), qp, sol, report);
            if verdict == QpStatus::Solved && qp.max_violation(&sol.x) <= ORACLE_FEASIBILITY_TOL {
                return;
            }
        }
    }
    report.infeasible |= status == QpStatus::Infeasible;
    // Relax: variable n is the slack, with every barrier row gaining −s.
    let mut relaxed = FilterQp::new(qp.target.clone());
    relaxed.target.push(0.0);
    relaxed.weights = qp.weights.clone();
    relaxed.weights.push(slack_weight);
    relaxed.lower = qp.lower.clone();
    relaxed.lower.push(0.0);
    relaxed.upper = qp.upper.clone();
    relaxed.upper.push(f64::INFINITY);
    for k in 0..qp.rows.len() {
        relaxed.rows.push_row(qp.rows.row(k).chain([(n, -1.0)]));
    }
    relaxed.rhs = qp.rhs.clone();
    let t0 = Instant::now();
    let mut status = solver.solve(&relaxed, sol);
    if status != QpStatus::Solved {
        // The relaxed problem is always feasible; a second failure is the solver's. Try the
        // oracle before giving up, and say so.
        if let Some(mut oracle) = choice.oracle() {
            status = oracle.solve(&relaxed, sol);
        }
        report.failed = true;
    }
    let dt = t0.elapsed().as_secs_f64();
    report.solves += 1;
    report.solve_time_s += dt;
    report.max_solve_s = report.max_solve_s.max(dt);
    if status == QpStatus::Solved {
        report.max_slack = report.max_slack.max(sol.x[n]);
        sol.x.truncate(n);
        sol.row_mult.truncate(qp.rows.len());
    } else {
        // Nothing solved: hold the target clipped to the box, and the step is marked failed.
        sol.x.clear();
        sol.x.extend(qp.target.iter().zip(qp.lower.iter().zip(&qp.upper)).map(|(t, (lo, hi))| t.clamp(*lo, *hi)));
        sol.row_mult.clear();
        sol.row_mult.resize(qp.rows.len(), 0.0);
        report.failed = true;
    }
}
