//! The CBF-QP safety filter (SPEC §6, paper §4, QP of eq. 41) and deadlock resolution.
//!
//! The filter returns u* = argmin Σ_i ‖u_i − û_i‖² subject to every sensed pair's barrier rows
//! (see [`cbf`]), obstacle and altitude rows and, when set, |u_i|∞ ≤ a_max. Safety does not
//! depend on the communication topology (Remark 3): pairs are chosen by sensing range alone.
//! An infeasible QP is never hidden: the filter re-solves with one slack on every barrier row
//! (weight `slack_weight`), keeps the acceleration box hard, and counts the step.

pub mod cbf;
pub mod deadlock;

use crate::qp::{ClarabelSolver, FilterQp, QpSolution, QpSolver, QpStatus};
use crate::Vec3;
pub use cbf::{Barrier, BrakingCbf, CbfRow, Relative, SecondOrderCbf};
pub use deadlock::{DeadlockSettings, DeadlockState};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which barrier the filter enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CbfKind {
    /// h = ‖Δp‖² − D_s², (d/dt + γ)²h ≥ 0 (default).
    #[default]
    SecondOrder,
    /// Braking-distance CBF; needs `accel_max`.
    Braking,
}

/// One QP over all agents, or one small QP per agent with responsibility shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterMode {
    /// One QP over all 3N inputs (the paper's QP; default).
    #[default]
    Centralized,
    /// Agent i solves min ‖u_i − û_i‖² over its own input with share ρ of each pair's bound.
    Decentralized,
}

/// Which QP solver runs the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverChoice {
    /// Clarabel interior point (default; the oracle).
    #[default]
    Clarabel,
    /// The dedicated Goldfarb–Idnani dual active-set solver, warm-started from the last step.
    DualActiveSet,
}

impl SolverChoice {
    /// A fresh solver of this kind.
    pub fn make(self) -> Box<dyn QpSolver> {
        match self {
            SolverChoice::Clarabel => Box::new(ClarabelSolver::default()),
            SolverChoice::DualActiveSet => Box::new(crate::qp::DualActiveSetSolver::default()),
        }
    }
}

/// A static spherical obstacle: agents keep at least `radius` from `centre`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre (m).
    pub centre: [f64; 3],
    /// Keep-out radius, clearance included (m).
    pub radius: f64,
}

/// Settings of the safety filter (SPEC §6). Defaults follow the paper (SPEC §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySettings {
    /// Whether the filter runs (default: true). Metrics are measured either way.
    pub enabled: bool,
    /// Barrier kind (default: second-order).
    pub cbf: CbfKind,
    /// Decay rate γ (1/s) (default: 2).
    pub gamma: f64,
    /// Safety distance D_s (m) (default: 2).
    pub safety_distance_m: f64,
    /// Sensing range R_sense (m); `None` is unlimited (default).
    pub sensing_range_m: Option<f64>,
    /// Per-axis acceleration bound a_max (m/s²); `None` for no box (default).
    pub accel_max: Option<f64>,
    /// Centralized or decentralized (default: centralized).
    pub mode: FilterMode,
    /// QP solver (default: clarabel).
    pub solver: SolverChoice,
    /// Agent i's share ρ_ij of each pair's bound in decentralized mode (default: 0.5).
    pub share: f64,
    /// Weight of the slack used when a QP is infeasible (default: 1e6).
    pub slack_weight: f64,
    /// Static spherical obstacles (default: none).
    pub obstacles: Vec<Obstacle>,
    /// Floor: keep z ≥ this (m) (default: none).
    pub altitude_min_m: Option<f64>,
    /// Ceiling: keep z ≤ this (m) (default: none).
    pub altitude_max_m: Option<f64>,
    /// Deadlock detection and resolution.
    pub deadlock: DeadlockSettings,
    /// Per-agent per-axis acceleration bounds (m/s²); agent i's box is the smaller of its entry
    /// and `accel_max` (see [`SafetySettings::accel_bound`]). Empty for none. Filled from the
    /// scenario's `[[agents]]`, never read from the `[safety]` table. The braking-distance
    /// barrier assumes `accel_max` for every agent, so scenarios reject smaller entries with it.
    #[serde(skip)]
    pub agent_accel_max: Vec<Option<f64>>,
}

impl Default for SafetySettings {
    fn default() -> Self {
        Self {
            enabled: true,
            cbf: CbfKind::SecondOrder,
            gamma: 2.0,
            safety_distance_m: 2.0,
            sensing_range_m: None,
            accel_max: None,
            mode: FilterMode::Centralized,
            solver: SolverChoice::Clarabel,
            share: 0.5,
            slack_weight: 1e6,
            obstacles: Vec::new(),
            altitude_min_m: None,
            altitude_max_m: None,
            deadlock: DeadlockSettings::default(),
            agent_accel_max: Vec::new(),
        }
    }
}

/// Errors in safety settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A parameter out of range.
    #[error("safety.{name} = {value} is invalid: {why}")]
    Bad { name: &'static str, value: f64, why: &'static str },
}

impl SafetySettings {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), SafetyError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SafetyError::Bad { name, value: v, why: "must be finite and > 0" })
            }
        };
        pos("gamma", self.gamma)?;
        pos("safety_distance_m", self.safety_distance_m)?;
        pos("slack_weight", self.slack_weight)?;
        if let Some(r) = self.sensing_range_m {
            pos("sensing_range_m", r)?;
        }
        if let Some(a) = self.accel_max {
            pos("accel_max", a)?;
        }
        for a in self.agent_accel_max.iter().flatten() {
            pos("agent_accel_max", *a)?;
        }
        if !(self.share.is_finite() && self.share > 0.0 && self.share < 1.0) {
            return Err(SafetyError::Bad { name: "share", value: self.share, why: "must be in (0, 1)" });
        }
        if self.cbf == CbfKind::Braking && self.accel_max.is_none() {
            return Err(SafetyError::Bad {
                name: "accel_max",
                value: f64::NAN,
                why: "the braking-distance CBF needs an acceleration bound",
            });
        }
        for o in &self.obstacles {
            pos("obstacles.radius", o.radius)?;
            if !o.centre.iter().all(|c| c.is_finite()) {
                return Err(SafetyError::Bad { name: "obstacles.centre", value: f64::NAN, why: "must be finite" });
            }
        }
        for (name, v) in [("altitude_min_m", self.altitude_min_m), ("altitude_max_m", self.altitude_max_m)] {
            if let Some(v) = v {
                if !v.is_finite() {
                    return Err(SafetyError::Bad { name, value: v, why: "must be finite" });
                }
            }
        }
        if let (Some(lo), Some(hi)) = (self.altitude_min_m, self.altitude_max_m) {
            if lo >= hi {
                return Err(SafetyError::Bad { name: "altitude_max_m", value: hi, why: "must exceed altitude_min_m" });
            }
        }
        self.deadlock.validate()
    }

    /// Agent `i`'s per-axis acceleration bound (m/s²): the smaller of `accel_max` and its own
    /// entry in `agent_accel_max`; +∞ when neither is set.
    pub fn accel_bound(&self, i: usize) -> f64 {
        let own = self.agent_accel_max.get(i).copied().flatten().unwrap_or(f64::INFINITY);
        own.min(self.accel_max.unwrap_or(f64::INFINITY))
    }

    /// The barrier this configuration enforces.
    pub fn barrier(&self) -> Box<dyn Barrier> {
        match self.cbf {
            CbfKind::SecondOrder => Box::new(SecondOrderCbf { gamma: self.gamma }),
            CbfKind::Braking => Box::new(BrakingCbf { gamma: self.gamma }),
        }
    }
}

/// What the filter did in one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterStep {
    /// QPs solved (1 centralized; one per agent with constraints, decentralized).
    pub solves: usize,
    /// Total solver time (s).
    pub solve_time_s: f64,
    /// Longest single solve (s).
    pub max_solve_s: f64,
    /// Whether u* differs from û.
    pub active: bool,
    /// Whether a QP was infeasible and had to be relaxed.
    pub infeasible: bool,
    /// Whether a solver failed outright (the relaxed problem also failed).
    pub failed: bool,
    /// Largest slack used when relaxed.
    pub max_slack: f64,
}

/// Who a QP row belongs to: agent `i`, and the other agent `j` (`None` for obstacles/altitude).
#[derive(Debug, Clone, Copy, PartialEq)]
struct RowOwner {
    i: usize,
    j: Option<usize>,
    /// Unit direction from agent i towards what blocks it.
    towards: Vec3,
}

/// Per-agent QP workspace (decentralized mode).
struct AgentQp {
    solver: Box<dyn QpSolver>,
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    report: FilterStep,
    blocker: Option<Vec3>,
}

/// The filter's mutable workspace: solvers (with warm starts), QP buffers, last blockers.
pub struct FilterState {
    solver: Box<dyn QpSolver>,
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    agents: Vec<AgentQp>,
    /// Per agent: direction (unit) towards its most binding constraint in the last step.
    pub blockers: Vec<Option<Vec3>>,
}

impl FilterState {
    /// A workspace for `n` agents.
    pub fn new(settings: &SafetySettings, n: usize) -> Self {
        let agents = if settings.mode == FilterMode::Decentralized {
            (0..n)
                .map(|_| AgentQp {
                    solver: settings.solver.make(),
                    qp: FilterQp::new(vec![0.0; 3]),
                    sol: QpSolution::default(),
                    owners: Vec::new(),
                    rows: Vec::new(),
                    report: FilterStep::default(),
                    blocker: None,
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            solver: settings.solver.make(),
            qp: FilterQp::new(vec![0.0; 3 * n]),
            sol: QpSolution::default(),
            owners: Vec::new(),
            rows: Vec::new(),
            agents,
            blockers: vec![None; n],
        }
    }

    /// Name of the solver in use.
    pub fn solver_name(&self) -> &'static str {
        self.solver.name()
    }
}

/// The safety filter: settings plus the barrier they select. Immutable during a run.
pub struct SafetyFilter {
    settings: SafetySettings,
    barrier: Box<dyn Barrier>,
}

impl SafetyFilter {
    /// Builds a filter from validated settings.
    pub fn new(settings: SafetySettings) -> Result<Self, SafetyError> {
        settings.validate()?;
        let barrier = settings.barrier();
        Ok(Self { settings, barrier })
    }

    /// The settings.
    pub fn settings(&self) -> &SafetySettings {
        &self.settings
    }

    /// The barrier value h for agents at relative state `rel` (for reports and tests).
    pub fn barrier(&self) -> &dyn Barrier {
        self.barrier.as_ref()
    }

    /// Braking authority a_i + a_j of a pair (m/s²): the box guarantees a_max along any direction.
    fn braking_accel(&self) -> f64 {
        self.settings.accel_max.map_or(0.0, |a| 2.0 * a)
    }

    /// Appends agent i's environment rows (obstacles, floor, ceiling) on its own input.
    fn environment_rows(
        &self,
        i: usize,
        p: Vec3,
        v: Vec3,
        dt: f64,
        rows: &mut Vec<CbfRow>,
        owners: &mut Vec<RowOwner>,
    ) {
        let s = &self.settings;
        for o in &s.obstacles {
            let c = Vec3::from(o.centre);
            let rel = Relative { dp: p - c, dv: v };
            if s.sensing_range_m.is_some_and(|r| rel.dp.norm() - o.radius > r) {
                continue;
            }
            let before = rows.len();
            self.barrier.rows(&rel, o.radius, self.braking_accel() * 0.5, dt, rows);
            let towards = (c - p).try_normalize(1e-12).unwrap_or(Vec3::x());
            owners.extend((before..rows.len()).map(|_| RowOwner { i, j: None, towards }));
        }
        let up = Vec3::z();
        if let Some(zmin) = s.altitude_min_m {
            let before = rows.len();
            cbf::halfspace_rows(s.gamma, up, zmin, p, v, dt, rows);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, j: None, towards: -up }));
        }
        if let Some(zmax) = s.altitude_max_m {
            let before = rows.len();
            cbf::halfspace_rows(s.gamma, -up, -zmax, p, v, dt, rows);
            owners.extend((before..rows.len()).map(|_| RowOwner { i, j: None, towards: up }));
        }
    }

    /// Filters the protocol inputs `u_hat` (m/s²) into safe inputs `out` for agents at
    /// positions `p` (m) and velocities `v` (m/s), input held for `dt` (s).
    pub fn apply(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        state: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        match self.settings.mode {
            FilterMode::Centralized => self.apply_centralized(p, v, u_hat, dt, state, out),
            FilterMode::Decentralized => self.apply_decentralized(p, v, u_hat, dt, state, out),
        }
    }

    fn apply_centralized(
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
        st.rows.clear();
        st.owners.clear();
        // Pair rows on Δa = u_i − u_j, i < j.
        let mut pair_rows: Vec<(usize, usize)> = Vec::new();
        for i in 0..n {
            for j in (i + 1)..n {
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                let d = rel.dp.norm();
                if d > range {
                    continue;
                }
                let before = st.rows.len();
                self.barrier.rows(&rel, s.safety_distance_m, self.braking_accel(), dt, &mut st.rows);
                let towards = (-rel.dp).try_normalize(1e-12).unwrap_or(Vec3::x());
                for _ in before..st.rows.len() {
                    st.owners.push(RowOwner { i, j: Some(j), towards });
                    pair_rows.push((i, j));
                }
            }
        }
        let pair_count = st.rows.len();
        for i in 0..n {
            self.environment_rows(i, p[i], v[i], dt, &mut st.rows, &mut st.owners);
        }

        let qp = &mut st.qp;
        qp.target.clear();
        qp.target.extend(u_hat.iter().flat_map(|u| [u.x, u.y, u.z]));
        reset_vars(qp, 3 * n, |k| s.accel_bound(k / 3));
        qp.rows.clear();
        qp.rhs.clear();
        for (k, row) in st.rows.iter().enumerate() {
            let owner = st.owners[k];
            let (i, c) = (owner.i, row.coeff);
            if k < pair_count {
                let j = pair_rows[k].1;
                qp.rows.push_row([
                    (3 * i, c.x),
                    (3 * i + 1, c.y),
                    (3 * i + 2, c.z),
                    (3 * j, -c.x),
                    (3 * j + 1, -c.y),
                    (3 * j + 2, -c.z),
                ]);
            } else {
                qp.rows.push_row([(3 * i, c.x), (3 * i + 1, c.y), (3 * i + 2, c.z)]);
            }
            qp.rhs.push(row.bound);
        }

        let mut report = FilterStep::default();
        solve_with_relaxation(st.solver.as_mut(), qp, &mut st.sol, s.slack_weight, &mut report);
        for (i, o) in out.iter_mut().enumerate() {
            *o = Vec3::new(st.sol.x[3 * i], st.sol.x[3 * i + 1], st.sol.x[3 * i + 2]);
        }
        report.active = out.iter().zip(u_hat).any(|(a, b)| (a - b).norm() > 1e-9);
        // Most binding constraint per agent, for deadlock resolution.
        let mut best = vec![0.0f64; n];
        st.blockers.iter_mut().for_each(|b| *b = None);
        for (k, owner) in st.owners.iter().enumerate() {
            let m = st.sol.row_mult.get(k).copied().unwrap_or(0.0);
            if m > best[owner.i] {
                best[owner.i] = m;
                st.blockers[owner.i] = Some(owner.towards);
            }
            if let Some(j) = owner.j {
                if m > best[j] {
                    best[j] = m;
                    st.blockers[j] = Some(-owner.towards);
                }
            }
        }
        report
    }

    fn apply_decentralized(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        st: &mut FilterState,
        out: &mut [Vec3],
    ) -> FilterStep {
        let s = &self.settings;
        let range = s.sensing_range_m.unwrap_or(f64::INFINITY);
        st.agents.par_iter_mut().zip(out.par_iter_mut()).enumerate().for_each(|(i, (a, o))| {
            a.rows.clear();
            a.owners.clear();
            for j in 0..p.len() {
                if j == i {
                    continue;
                }
                let rel = Relative { dp: p[i] - p[j], dv: v[i] - v[j] };
                if rel.dp.norm() > range {
                    continue;
                }
                let before = a.rows.len();
                self.barrier.rows(&rel, s.safety_distance_m, self.braking_accel(), dt, &mut a.rows);
                let towards = (-rel.dp).try_normalize(1e-12).unwrap_or(Vec3::x());
                for r in &mut a.rows[before..] {
                    r.bound *= s.share;
                }
                a.owners.extend((before..a.rows.len()).map(|_| RowOwner { i, j: Some(j), towards }));
            }
            self.environment_rows(i, p[i], v[i], dt, &mut a.rows, &mut a.owners);
            let qp = &mut a.qp;
            qp.target.clear();
            qp.target.extend([u_hat[i].x, u_hat[i].y, u_hat[i].z]);
            reset_vars(qp, 3, |_| s.accel_bound(i));
            qp.rows.clear();
            qp.rhs.clear();
            for row in &a.rows {
                qp.rows.push_row([(0, row.coeff.x), (1, row.coeff.y), (2, row.coeff.z)]);
                qp.rhs.push(row.bound);
            }
            a.report = FilterStep::default();
            solve_with_relaxation(a.solver.as_mut(), qp, &mut a.sol, s.slack_weight, &mut a.report);
            *o = Vec3::new(a.sol.x[0], a.sol.x[1], a.sol.x[2]);
            a.report.active = (*o - u_hat[i]).norm() > 1e-9;
            a.blocker = None;
            let mut best = 0.0;
            for (k, owner) in a.owners.iter().enumerate() {
                let m = a.sol.row_mult.get(k).copied().unwrap_or(0.0);
                if m > best {
                    best = m;
                    a.blocker = Some(owner.towards);
                }
            }
        });
        let mut report = FilterStep::default();
        for (i, a) in st.agents.iter().enumerate() {
            report.solves += a.report.solves;
            report.solve_time_s += a.report.solve_time_s;
            report.max_solve_s = report.max_solve_s.max(a.report.max_solve_s);
            report.active |= a.report.active;
            report.infeasible |= a.report.infeasible;
            report.failed |= a.report.failed;
            report.max_slack = report.max_slack.max(a.report.max_slack);
            st.blockers[i] = a.blocker;
        }
        report
    }
}

/// Resets a QP's variables to `n` unit-weight inputs with the box |x_k| ≤ `bound(k)`.
fn reset_vars(qp: &mut FilterQp, n: usize, bound: impl Fn(usize) -> f64) {
    qp.target.truncate(n);
    qp.weights.clear();
    qp.weights.resize(n, 1.0);
    qp.lower.clear();
    qp.lower.extend((0..n).map(|k| -bound(k)));
    qp.upper.clear();
    qp.upper.extend((0..n).map(&bound));
}

/// Solves `qp`; on infeasibility re-solves with one slack s ≥ 0 on every row (cost ½·w·s²),
/// recording what happened in `report`. Leaves `qp` as it was given. When nothing constrains
/// the target (no violated row or bound) the solver is skipped.
fn solve_with_relaxation(
    solver: &mut dyn QpSolver,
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
    let t0 = Instant::now();
    let status = solver.solve(qp, sol);
    let dt = t0.elapsed().as_secs_f64();
    report.solves += 1;
    report.solve_time_s += dt;
    report.max_solve_s = report.max_solve_s.max(dt);
    if status == QpStatus::Solved {
        return;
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
        status = ClarabelSolver::default().solve(&relaxed, sol);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn filter(settings: SafetySettings) -> (SafetyFilter, FilterState) {
        let st = FilterState::new(&settings, 2);
        (SafetyFilter::new(settings).unwrap(), st)
    }

    /// Two agents flying at each other: the filter must change the inputs so that the sampled
    /// distance never drops below D_s, and h(x⁺) ≥ 0 after every filtered step.
    #[test]
    fn head_on_pair_never_goes_below_safety_distance() {
        for mode in [FilterMode::Centralized, FilterMode::Decentralized] {
            let settings = SafetySettings { mode, ..SafetySettings::default() };
            let (f, mut st) = filter(settings);
            let mut p = vec![Vec3::new(-5.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0)];
            let mut v = vec![Vec3::new(2.0, 0.0, 0.0), Vec3::new(-2.0, 0.0, 0.0)];
            let dt = 0.01;
            let mut min_d = f64::INFINITY;
            for _ in 0..1000 {
                // A nominal input that pushes them together.
                let uh = vec![Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
                let mut u = vec![Vec3::zeros(); 2];
                let r = f.apply(&p, &v, &uh, dt, &mut st, &mut u);
                assert!(!r.infeasible);
                for i in 0..2 {
                    crate::dynamics::Dynamics::step(&crate::dynamics::DoubleIntegrator, &mut p[i], &mut v[i], u[i], dt);
                }
                min_d = min_d.min((p[0] - p[1]).norm());
            }
            assert!(min_d >= 2.0 - 1e-9, "{mode:?}: {min_d}");
            assert!(min_d < 2.2, "{mode:?}: the filter should let them come close: {min_d}");
        }
    }

    /// With an acceleration box too small to brake, the QP is infeasible: the step is counted,
    /// relaxed, and the box still holds.
    #[test]
    fn infeasible_step_is_reported_and_box_holds() {
        let settings = SafetySettings { accel_max: Some(0.1), ..SafetySettings::default() };
        let (f, mut st) = filter(settings);
        let p = vec![Vec3::new(-1.2, 0.0, 0.0), Vec3::new(1.2, 0.0, 0.0)];
        let v = vec![Vec3::new(3.0, 0.0, 0.0), Vec3::new(-3.0, 0.0, 0.0)];
        let uh = vec![Vec3::zeros(); 2];
        let mut u = vec![Vec3::zeros(); 2];
        let r = f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
        assert!(r.infeasible && r.max_slack > 0.0);
        assert!(u.iter().all(|a| a.amax() <= 0.1 + 1e-7), "{u:?}");
        // It brakes as hard as allowed, apart.
        assert!(u[0].x < -0.099 && u[1].x > 0.099);
    }

    #[test]
    fn floor_and_obstacle_rows_keep_agent_out() {
        let settings = SafetySettings {
            altitude_min_m: Some(0.5),
            obstacles: vec![Obstacle { centre: [3.0, 0.0, 2.0], radius: 1.0 }],
            ..SafetySettings::default()
        };
        let mut st = FilterState::new(&settings, 1);
        let f = SafetyFilter::new(settings).unwrap();
        let mut p = vec![Vec3::new(0.0, 0.0, 2.0)];
        let mut v = vec![Vec3::new(1.0, 0.0, -1.0)];
        let (mut zmin, mut dmin) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..800 {
            let uh = vec![Vec3::new(0.5, 0.0, -0.5)];
            let mut u = vec![Vec3::zeros()];
            f.apply(&p, &v, &uh, 0.01, &mut st, &mut u);
            crate::dynamics::Dynamics::step(&crate::dynamics::DoubleIntegrator, &mut p[0], &mut v[0], u[0], 0.01);
            zmin = zmin.min(p[0].z);
            dmin = dmin.min((p[0] - Vec3::new(3.0, 0.0, 2.0)).norm());
        }
        assert!(zmin >= 0.5 - 1e-9, "{zmin}");
        assert!(dmin >= 1.0 - 1e-9, "{dmin}");
    }

    #[test]
    fn settings_are_validated() {
        let bad = SafetySettings { gamma: -1.0, ..SafetySettings::default() };
        assert!(bad.validate().is_err());
        let braking = SafetySettings { cbf: CbfKind::Braking, ..SafetySettings::default() };
        assert!(braking.validate().is_err());
        let ok = SafetySettings { cbf: CbfKind::Braking, accel_max: Some(3.0), ..SafetySettings::default() };
        assert!(ok.validate().is_ok());
    }
}
