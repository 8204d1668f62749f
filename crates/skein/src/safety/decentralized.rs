//! The decentralized filter (model §7.3): one small QP per agent over its own input, with its
//! share of every sensed pair's bound, solved in parallel.

use super::relaxation::{reset_vars, solve_with_relaxation};
use super::*;
use rayon::prelude::*;

/// Another agent's state as an agent senses it: its index (0-based), position (m) and
/// velocity (m/s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sensed {
    /// The sensed agent (0-based).
    pub index: usize,
    /// Its position (m).
    pub p: Vec3,
    /// Its velocity (m/s).
    pub v: Vec3,
}

/// What one agent's filter keeps across steps (decentralized mode): kept small, because a swarm
/// has thousands of them and each step touches every one.
#[derive(Default)]
pub struct AgentFilter {
    /// The general solver, made at the agent's first QP the kernel does not finish (or its
    /// first QP, without the kernel); its warm start is this agent's own.
    solver: Option<Box<dyn QpSolver>>,
    /// What the last solve did.
    pub(crate) report: FilterStep,
    /// The most binding constraint of the last solve, if the filter held the agent.
    pub(crate) blocker: Option<Blocker>,
    /// Whether QPs are recorded (see [`FilterState::set_capture`]).
    pub(crate) capture: bool,
    /// QPs recorded while capture is on.
    pub(crate) captured: Vec<FilterQp>,
    /// The constraints active at the agent's last kernel solve, the next one's warm start.
    warm: [RowId; 3],
    warm_len: u8,
}

impl AgentFilter {
    /// The most binding constraint of the last solve, if the filter held the agent.
    pub fn blocker(&self) -> Option<Blocker> {
        self.blocker
    }

    /// Whether the next kernel solve starts from constraints active at the last one.
    pub fn has_warm_start(&self) -> bool {
        self.warm_len > 0
    }
}

impl AsMut<AgentFilter> for AgentFilter {
    fn as_mut(&mut self) -> &mut AgentFilter {
        self
    }
}

/// The world's neighbour structure for the decentralized filter and the metrics: Verlet lists
/// at the sensing range, or a grid, rebuilt from positions each step (never from the filter's
/// results).
#[derive(Default)]
pub struct Neighbourhood {
    grid: SpatialGrid,
    lists: verlet::NeighbourLists,
    /// With the Verlet lists: per agent, the smallest ‖p_i − p_j‖² over its candidates j > i (m²).
    nearest2: Vec<f64>,
    /// Per agent: whether the far-field check failed and the agent was re-solved against every
    /// agent.
    fell_back: Vec<bool>,
    /// The closest listed pair of the last step, when the stage used the Verlet lists.
    closest: Option<Option<(f64, usize, usize)>>,
    /// Each agent's û of the last step, when the caller does not keep it.
    nominal: Vec<Vec3>,
    /// One scratch per chunk of agents, kept across steps so that a step allocates nothing.
    scratch: Vec<StageScratch>,
    /// How neighbours are found (default: [`NeighbourSearch::Auto`]).
    pub search: NeighbourSearch,
    /// Unlimited sensing range: agent-steps at which the far-field check failed and the agent's
    /// QP was re-solved with every other agent (see [`SafetyFilter::apply`]).
    pub far_field_fallbacks: u64,
}

impl Neighbourhood {
    /// The Verlet lists at the sensing range ([`verlet`]). The run metrics refresh them from
    /// the same positions first and read the closest pair off them.
    pub fn lists_mut(&mut self) -> &mut verlet::NeighbourLists {
        &mut self.lists
    }

    /// What [`verlet::NeighbourLists::closest_pair`] would return at the positions of the last
    /// decentralized stage, if that stage used the Verlet lists (found while reading the
    /// candidates, at no extra pass); `None` if it did not. Taken: a second call gives `None`.
    pub fn closest_listed(&mut self) -> Option<Option<(f64, usize, usize)>> {
        self.closest.take()
    }
}

/// A constraint of an agent's QP by identity, so that the next step can find it again: the
/// `k`-th row of the pair with neighbour `j`, the `e`-th environment row, or box row `b`
/// (+x, −x, +y, −y, +z, −z).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) enum RowId {
    #[default]
    None,
    Pair {
        /// The neighbour.
        j: u32,
        /// Which of the pair's rows.
        k: u8,
    },
    Env(u16),
    Box(u8),
}

impl RowId {
    /// The identity of constraint `c` of the kernel's numbering (rows, then the box), for rows
    /// whose first `pairs` belong to the neighbours `row_j` (grouped, increasing j).
    pub(super) fn of(c: usize, row_j: &[u32], pairs: usize, m: usize) -> Self {
        if c < pairs {
            let j = row_j[c];
            let first = row_j[..c].iter().rev().take_while(|&&x| x == j).count();
            RowId::Pair { j, k: first as u8 }
        } else if c < m {
            RowId::Env((c - pairs) as u16)
        } else {
            RowId::Box((c - m) as u8)
        }
    }

    /// Where this constraint is in the kernel's numbering now, if it still exists.
    pub(super) fn find(self, row_j: &[u32], pairs: usize, m: usize) -> Option<usize> {
        match self {
            RowId::None => None,
            RowId::Pair { j, k } => {
                let c = row_j[..pairs].partition_point(|&x| x < j) + k as usize;
                (c < pairs && row_j[c] == j).then_some(c)
            }
            RowId::Env(e) => (pairs + (e as usize) < m).then_some(pairs + e as usize),
            RowId::Box(b) => Some(m + b as usize),
        }
    }
}

/// A worker's buffers for one agent's QP at a time. Everything is overwritten for each agent,
/// One agent's QP buffers, reused from agent to agent (everything is overwritten for each, so
/// nothing depends on which agent used them last); sharing them keeps them in cache.
#[derive(Default)]
pub struct AgentScratch {
    qp: FilterQp,
    sol: QpSolution,
    owners: Vec<RowOwner>,
    rows: Vec<CbfRow>,
    /// The neighbour behind each pair row.
    row_j: Vec<u32>,
    /// The three-variable dual active-set kernel.
    projector: project3::Projector,
}

/// One agent's slots in the decentralized stage: its filter, its output, its nearest listed
/// distance² and whether it fell back to every agent.
type StageItem<'a, A> = (((&'a mut A, &'a mut Vec3), &'a mut Vec3), (&'a mut f64, &'a mut bool));

impl StageScratch {
    /// Room for an agent that senses up to `agents` others, so that a crowd's steps do not
    /// grow the buffers one new largest neighbourhood at a time.
    fn reserve(&mut self, agents: usize) {
        let rows = 4 * agents + 16;
        super::reserve_total(&mut self.neighbours, agents);
        super::reserve_total(&mut self.sensed, agents);
        super::reserve_total(&mut self.kept, agents);
        let a = &mut self.agent;
        super::reserve_total(&mut a.rows, rows);
        super::reserve_total(&mut a.row_j, rows);
        super::reserve_total(&mut a.owners, rows);
        super::reserve_total(&mut a.projector.mult, rows);
        super::reserve_total(&mut a.projector.active, 16);
    }
}

/// Agent i's deadlock stage: (i, its state, what it senses, its protocol input) → û_i (m/s²).
pub(crate) type NominalStage<'a, A> = dyn Fn(usize, &mut A, &[Sensed], Vec3) -> Vec3 + Sync + 'a;

/// An agent's own stages around its filter solve, run in the decentralized stage's parallel pass
/// ([`SafetyFilter::apply_decentralized`]).
pub(crate) struct AgentStages<'a, A> {
    /// û_i of agent i from what it senses and its protocol input (the deadlock rule).
    pub nominal: &'a NominalStage<'a, A>,
    /// The agent applies u*_i instead of û_i (its record).
    pub applied: &'a (dyn Fn(&mut A, Vec3, Vec3) + Sync),
}

/// A worker's buffers in the decentralized stage.
#[derive(Default)]
struct StageScratch {
    /// Grid neighbours of this step, increasing index.
    neighbours: Vec<usize>,
    /// The agents sensed this step, increasing index.
    sensed: Vec<Sensed>,
    /// Verlet candidates within range (the first entries in use).
    kept: Vec<u32>,
    agent: AgentScratch,
}

/// How the decentralized filter finds the agents each agent senses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NeighbourSearch {
    /// Brute force up to [`BRUTE_FORCE_MAX_AGENTS`] agents, the spatial grid above (default).
    #[default]
    Auto,
    /// Always the spatial grid ([`SpatialGrid`]).
    Grid,
    /// Always a scan over every other agent (O(N) per agent, O(N²) per step).
    BruteForce,
}

/// Largest swarm for which [`NeighbourSearch::Auto`] scans every pair: below this the grid's
/// bookkeeping costs more than it saves.
pub const BRUTE_FORCE_MAX_AGENTS: usize = 32;

impl SafetyFilter {
    /// The decentralized filter (model §7): agent i solves min ‖u_i − û_i‖² over its own input,
    /// with share ρ of every sensed pair's bound, independently of the others — each through
    /// [`Self::solve_agent`], the same call an agent's own controller makes.
    ///
    /// **Neighbours.** With a finite sensing range R the agents within R are found with Verlet
    /// lists at R (O(N) per step at bounded density), and each agent's sensed list equals a
    /// brute-force scan's, in the same order, so both give bit-identical inputs. With an
    /// *unlimited* range every pair is sensed; the grid then uses a cut-off radius r below which
    /// rows are built, and skipping the pairs beyond r is exact only when none of their rows
    /// could bind. That is checked, not assumed: for the barrier in use a lower bound on each far
    /// row's slack at any u_i with ‖u_i‖ ≤ a, for pairs at distance ≥ r closing at most at
    /// w = ‖v_i‖ + max_j ‖v_j‖, is positive (see [`Self::far_field_clear`]); r is chosen a priori
    /// from max‖û‖ and the fastest agent, and after the solve each agent checks the bound with
    /// a = ‖u*_i‖. If it holds, u*_i satisfies every skipped row, so it is the optimum of the full
    /// QP; if not (counted in [`Neighbourhood::far_field_fallbacks`]) the agent is re-solved
    /// against every other agent. Cost then depends on speeds and inputs: give large swarms a
    /// finite range.
    ///
    /// **Parallelism.** Agents are solved in parallel with rayon. Each agent's answer depends
    /// only on the shared positions, velocities and inputs and on its own solver's warm start,
    /// so results are bit-identical for any number of threads.
    ///
    /// **Agents' own stages.** With `stages`, each agent's deadlock rule runs in the same
    /// parallel pass, right before its solve and against what it senses, and the agent records
    /// what it applied right after: `u_hat` holds the protocol inputs and `nominal` receives
    /// each û_i. Only with a finite sensing range (the far-field radius needs every û first).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn apply_decentralized<A: AsMut<AgentFilter> + Send>(
        &self,
        p: &[Vec3],
        v: &[Vec3],
        u_hat: &[Vec3],
        dt: f64,
        hood: &mut Neighbourhood,
        agents: &mut [A],
        out: &mut [Vec3],
        stages: Option<(&AgentStages<'_, A>, &mut [Vec3])>,
        passive: &[bool],
    ) -> FilterStep {
        let s = &self.settings;
        let n = p.len();
        let use_grid = match hood.search {
            NeighbourSearch::Auto => n > BRUTE_FORCE_MAX_AGENTS,
            NeighbourSearch::Grid => true,
            NeighbourSearch::BruteForce => false,
        };
        // A barrier without a far-field bound scans every pair with an unlimited range (give
        // large swarms a sensing range).
        let use_grid = use_grid && (self.barrier.has_far_field_bound() || s.sensing_range_m.is_some());
        // Search radius and whether skipped far pairs must be checked after the solve.
        let vmax = v.iter().map(|x| x.norm()).fold(0.0, f64::max);
        let (radius, check_far) = match s.sensing_range_m {
            Some(r) => (r, false),
            None if use_grid => {
                // A guess (checked after the solve): twice the largest nominal input, or what
                // the largest box allows.
                let boxed = (0..n).map(|i| s.accel_bound(i)).fold(0.0, f64::max) * 3f64.sqrt();
                let a0 = (2.0 * u_hat.iter().map(|u| u.norm()).fold(0.0, f64::max) + 1.0).min(boxed);
                (self.far_field_radius(a0, 2.0 * vmax, dt), true)
            }
            None => (f64::INFINITY, false),
        };
        // A finite range: Verlet lists (exact, reused across steps). Unlimited: the grid at the
        // far-field radius, rebuilt every step.
        let Neighbourhood { grid, lists, nearest2, fell_back, nominal: spare, scratch, .. } = hood;
        lists.separation_m = s.safety_distance_m;
        let lists = if use_grid && !check_far && lists.refresh(p, radius) { Some(&*lists) } else { None };
        let grid = if use_grid && lists.is_none() && grid.build(p, radius) { Some(&*grid) } else { None };
        nearest2.resize(n, f64::INFINITY);
        fell_back.resize(n, false);
        spare.resize(n, Vec3::zeros());
        let range = s.sensing_range_m.unwrap_or(f64::INFINITY);
        let speed_limit = self.speed_limit(dt);
        debug_assert!(!(check_far && stages.is_some()), "agents' own stages need a finite sensing range");
        let (stages, nominal) = match stages {
            Some((st, nominal)) => (Some(st), nominal),
            None => (None, &mut spare[..]),
        };
        let each = |w: &mut StageScratch, (i, (((agent, o), nom), (near2, fell))): (usize, StageItem<'_, A>)| {
            *fell = false;
            let pi = p[i];
            let sensed = &mut w.sensed;
            sensed.clear();
            match (lists, grid) {
                // The brute-force test, `‖p_i − p_j‖ ≤ R`, without a branch per candidate (a
                // third fail it, unpredictably); the candidates above i also give the
                // closest-pair metric its minimum.
                (Some(l), _) => {
                    let within = verlet::Within::new(radius);
                    let candidates = l.candidates(i);
                    // Indices first (kept only grows, so it is not rewritten per agent), then
                    // the states of the sensed ones alone.
                    let kept = &mut w.kept;
                    if kept.len() < candidates.len() {
                        kept.resize(candidates.len(), 0);
                    }
                    let above = candidates.partition_point(|&j| j as usize <= i);
                    let mut k = 0;
                    let mut best = f64::INFINITY;
                    for (c, &j) in candidates.iter().enumerate() {
                        let dp = pi - p[j as usize];
                        let d2 = dp.norm_squared();
                        if c >= above {
                            best = best.min(d2);
                        }
                        kept[k] = j;
                        k += within.test_branchless(dp, d2) as usize;
                    }
                    sensed.extend(kept[..k].iter().map(|&j| {
                        let j = j as usize;
                        Sensed { index: j, p: p[j], v: v[j] }
                    }));
                    *near2 = best;
                }
                (None, Some(g)) => {
                    g.neighbours_within(p, i, radius, &mut w.neighbours);
                    sensed.extend(w.neighbours.iter().map(|&j| Sensed { index: j, p: p[j], v: v[j] }));
                }
                (None, None) => {
                    sensed.extend((0..n).filter(|&j| j != i && (pi - p[j]).norm() <= range).map(|j| Sensed {
                        index: j,
                        p: p[j],
                        v: v[j],
                    }))
                }
            }
            let ui = match stages {
                Some(st) => (st.nominal)(i, agent, &w.sensed, u_hat[i]),
                None => u_hat[i],
            };
            *nom = ui;
            let a = agent.as_mut();
            *o = self.solve_agent(i, pi, v[i], ui, &w.sensed, dt, a, &mut w.agent, speed_limit, passive);
            if check_far && grid.is_some() && !self.far_field_clear(radius, o.norm(), v[i].norm() + vmax, dt) {
                *fell = true;
                let first = a.report;
                w.sensed.clear();
                w.sensed.extend((0..n).filter(|&j| j != i).map(|j| Sensed { index: j, p: p[j], v: v[j] }));
                *o = self.solve_agent(i, pi, v[i], u_hat[i], &w.sensed, dt, a, &mut w.agent, speed_limit, passive);
                a.report.solves += first.solves;
                a.report.solve_time_s += first.solve_time_s;
                a.report.max_solve_s = a.report.max_solve_s.max(first.max_solve_s);
            }
            if let Some(st) = stages {
                (st.applied)(agent, *o, ui);
            }
        };
        // Chunks of agents, each with its own scratch kept from step to step.
        let chunk = super::chunk_len(n);
        if scratch.len() < n.div_ceil(chunk) {
            scratch.resize_with(n.div_ceil(chunk), StageScratch::default);
        }
        // The candidates reach the radius plus the Verlet skin.
        let expect = super::packing_bound(
            radius * (1.0 + lists.map_or(0.0, |l| l.skin_fraction)),
            s.safety_distance_m,
            n.min(4096),
        );
        scratch.iter_mut().for_each(|w| w.reserve(expect));
        agents
            .par_chunks_mut(chunk)
            .zip(out.par_chunks_mut(chunk))
            .zip(nominal.par_chunks_mut(chunk))
            .zip(nearest2.par_chunks_mut(chunk).zip(fell_back.par_chunks_mut(chunk)))
            .zip(scratch.par_iter_mut())
            .enumerate()
            .for_each(|(c, ((((agents, out), nominal), (near2, fell)), w))| {
                let items = agents.iter_mut().zip(out).zip(nominal).zip(near2.iter_mut().zip(fell.iter_mut()));
                for (k, item) in items.enumerate() {
                    each(w, (c * chunk + k, item));
                }
            });
        hood.closest = lists.is_some().then(|| closest_listed(&hood.lists, p, &hood.nearest2));
        let mut report = FilterStep::default();
        for (a, fell) in agents.iter_mut().zip(&hood.fell_back) {
            let a = a.as_mut();
            report.solves += a.report.solves;
            report.solve_time_s += a.report.solve_time_s;
            report.max_solve_s = report.max_solve_s.max(a.report.max_solve_s);
            report.active |= a.report.active;
            report.infeasible |= a.report.infeasible;
            report.failed |= a.report.failed;
            report.max_slack = report.max_slack.max(a.report.max_slack);
            hood.far_field_fallbacks += *fell as u64;
        }
        report
    }

    /// Agent i's filter (model §7.3): builds and solves its QP — min ‖u_i − û_i‖² over its own
    /// input u_i (m/s²), with its share of the rows of every `sensed` agent (increasing index),
    /// its own environment rows and the box — in the scratch `w`, and returns u*_i. Agent i is
    /// at `pi` (m) with velocity `vi` (m/s) and nominal input `ui` = û_i (m/s²), held for `dt`
    /// (s). When û_i already satisfies every row and the box, no QP is built at all. What the
    /// solve did is left in `a` (report, blocker, warm start).
    ///
    /// With a speed limit `speed_limit` (m/s), the answer then goes through the speed step
    /// ([`super::speed`]): moved towards the agent's fallback just far enough that its velocity
    /// at the end of the hold is within the limit.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_agent(
        &self,
        i: usize,
        pi: Vec3,
        vi: Vec3,
        ui: Vec3,
        sensed: &[Sensed],
        dt: f64,
        a: &mut AgentFilter,
        w: &mut AgentScratch,
        speed_limit: Option<f64>,
        passive: &[bool],
    ) -> Vec3 {
        let o = self.solve_agent_qp(i, pi, vi, ui, sensed, dt, a, w, speed_limit, passive);
        let Some(vmax) = speed_limit else { return o };
        let s = &self.settings;
        let box_bound = s.qp_bound(i, ui);
        let backup = self.barrier.backup_input(&RowContext { settings: s, dt }, AgentAt { index: i, p: pi, v: vi });
        let fallback = s.speed_fallback(vi, backup, dt, box_bound);
        let (held, lambda) = Self::hold_speed(o, fallback, vi, dt, vmax);
        if lambda == 0.0 {
            return o;
        }
        // Rows the QP's answer met and the step breaks (only where the fallback breaks them
        // too: best-effort configurations) make the step infeasible; the limit is kept.
        let mut broken = 0.0f64;
        for r in &w.rows {
            if super::speed::breaks(r.coeff.dot(&o), r.bound) == 0.0 {
                broken = broken.max(super::speed::breaks(r.coeff.dot(&held), r.bound));
            }
        }
        if broken > 0.0 {
            a.report.infeasible = true;
            a.report.max_slack = a.report.max_slack.max(broken);
        }
        a.report.active = (held - ui).norm() > 1e-9;
        if a.blocker.is_none() {
            let towards = vi.try_normalize(1e-12).unwrap_or(Vec3::x());
            a.blocker = Some(Blocker { what: Constraint::SpeedLimit, towards });
        }
        held
    }

    /// [`Self::solve_agent`] up to the speed step: the agent's QP and its answer.
    #[allow(clippy::too_many_arguments)]
    fn solve_agent_qp(
        &self,
        i: usize,
        pi: Vec3,
        vi: Vec3,
        ui: Vec3,
        sensed: &[Sensed],
        dt: f64,
        a: &mut AgentFilter,
        w: &mut AgentScratch,
        speed_limit: Option<f64>,
        passive: &[bool],
    ) -> Vec3 {
        let s = &self.settings;
        w.rows.clear();
        w.owners.clear();
        w.row_j.clear();
        a.report = FilterStep::default();
        a.blocker = None;
        let drift = 2.0 * s.gamma * s.gamma * s.safety_distance_m * crate::sim::metrics::VIOLATION_TOL_M;
        let fi = vi * -s.fallback_rate(dt);
        let share = AgentShare { rule: s.share_rule, i, share: s.share, fi, drift, passive };
        // The largest deficit of a row no input of i enters (backup barrier only).
        let mut unmet = 0.0f64;
        // Largest violation of any row at û_i, as `FilterQp::max_violation` measures it.
        let cx = RowContext { settings: s, dt };
        let mut out = AgentRows { rows: &mut w.rows, row_j: &mut w.row_j, unmet: &mut unmet };
        let me = AgentAt { index: i, p: pi, v: vi };
        let mut worst = self.barrier.agent_pair_rows(&cx, me, ui, sensed, &share, &mut out);
        let pairs = w.rows.len();
        let fallback = (s.share_rule == ShareRule::Brake).then_some((share.fi, share.drift));
        self.environment_rows(i, pi, vi, dt, speed_limit, fallback, &mut w.rows, &mut w.owners, &mut unmet);
        for r in &w.rows[pairs..] {
            worst = worst.max(r.coeff.dot(&ui) - r.bound);
        }
        let box_bound = s.qp_bound(i, ui);
        if box_bound.is_finite() {
            worst = worst.max(ui.amax() - box_bound);
        }
        if unmet > 0.0 {
            a.report.infeasible = true;
            a.report.max_slack = unmet;
        }
        if worst <= 0.0 {
            return ui;
        }
        // The general solvers' form of the QP: needed to record it, without the kernel, or
        // when the kernel does not finish.
        let built = a.capture || !self.kernel;
        if built {
            agent_qp(&mut w.qp, ui, &w.rows, box_bound);
            if a.capture {
                a.captured.push(w.qp.clone());
            }
        }
        let mut report = FilterStep::default();
        let mut o = None;
        if self.kernel {
            // The common case: the exact three-variable kernel. What it cannot finish
            // (infeasible rows, the step cap) goes to the general solver, which relaxes.
            // Warm start: the constraints active at this agent's last kernel solve.
            let m = w.rows.len();
            let mut warm = [0usize; 3];
            let mut nw = 0;
            for id in &a.warm[..a.warm_len as usize] {
                if let Some(c) = id.find(&w.row_j, pairs, m) {
                    warm[nw] = c;
                    nw += 1;
                }
            }
            // The TSC clock: a vDSO clock read costs a few percent of a crowd's step.
            let t0 = quanta::Instant::now();
            let outcome = w.projector.solve_warm(ui, &w.rows, box_bound, &warm[..nw]);
            let el = t0.elapsed().as_secs_f64();
            report.solves += 1;
            report.solve_time_s += el;
            report.max_solve_s = el;
            a.warm_len = 0;
            if outcome == project3::Outcome::Solved {
                for &c in &w.projector.active {
                    a.warm[a.warm_len as usize] = RowId::of(c, &w.row_j, pairs, m);
                    a.warm_len += 1;
                }
                o = Some(w.projector.u);
            } else if !built {
                agent_qp(&mut w.qp, ui, &w.rows, box_bound);
            }
        }
        // The blocker: the row with the largest multiplier (the first on ties), if positive.
        let mut best = (0.0, usize::MAX);
        let mut consider = |k: usize, m: f64| {
            if m > best.0 || (m == best.0 && m > 0.0 && k < best.1) {
                best = (m, k);
            }
        };
        let o = match o {
            Some(o) => {
                // Only active rows have multipliers.
                let mult = &w.projector.mult;
                w.projector.active.iter().filter(|&&c| c < mult.len()).for_each(|&c| consider(c, mult[c]));
                o
            }
            None => {
                let solver = a.solver.get_or_insert_with(|| s.solver.general());
                solve_with_relaxation(solver.as_mut(), s.solver, &mut w.qp, &mut w.sol, s.slack_weight, &mut report);
                w.sol.row_mult.iter().enumerate().for_each(|(k, &m)| consider(k, m));
                Vec3::new(w.sol.x[0], w.sol.x[1], w.sol.x[2])
            }
        };
        report.active = (o - ui).norm() > 1e-9;
        if unmet > 0.0 {
            report.infeasible = true;
            report.max_slack = report.max_slack.max(unmet);
        }
        a.report = report;
        if best.1 < pairs {
            let j = w.row_j[best.1] as usize;
            let pj = sensed[sensed.partition_point(|x| x.index < j)].p;
            let towards = (pj - pi).try_normalize(1e-12).unwrap_or(Vec3::x());
            a.blocker = Some(Blocker { what: Constraint::Agent { index: j }, towards });
        } else if best.1 != usize::MAX {
            let owner = w.owners[best.1 - pairs];
            a.blocker = Some(Blocker { what: owner.what, towards: owner.towards });
        }
        o
    }

    /// Whether, in agent i's decentralized QP, every pair row of an agent j at distance ≥ `d`
    /// (m) with ‖v_i‖ + ‖v_j‖ ≤ `w` (m/s; so ‖Δv‖ ≤ w too) is satisfied by *any* input with
    /// ‖u_i‖ ≤ `a` (m/s²). Agent i keeps at least min(ρ, 1 − ρ)·k of a pair row gᵀΔa ≤ k with
    /// fixed shares (k > 0 here); with brake-split shares it keeps
    /// gᵀu_i^f + ½(k − gᵀ(u_i^f − u_j^f)) = ½k + ½gᵀ(u_i^f + u_j^f) ≥ ½k − ½κ‖g‖w (relaxing a
    /// row only raises it), which is the fixed-share bound with ρ = ½ and a raised by ½κw,
    /// κ = [`SafetySettings::fallback_rate`]. With that each barrier kind's
    /// [`Barrier::far_field_clear`] bounds its rows.
    pub fn far_field_clear(&self, d: f64, a: f64, w: f64, dt: f64) -> bool {
        let s = &self.settings;
        let (rho, a) = match s.share_rule {
            // The smaller of the pair's two shares.
            ShareRule::Fixed => (s.share.min(1.0 - s.share), a),
            ShareRule::Brake => (0.5, a + 0.5 * s.fallback_rate(dt) * w),
        };
        if !(d.is_finite() && a.is_finite() && w.is_finite()) {
            return false;
        }
        self.barrier.far_field_clear(&RowContext { settings: s, dt }, d, rho, a, w)
    }

    /// A radius, within 0.1 % of the smallest, at which [`Self::far_field_clear`] holds for
    /// inputs up to `a` and speeds ‖v_i‖ + ‖v_j‖ up to `w` (bracketed by doubling from 2·D_s,
    /// then bisected); +∞ if none below 2^40·D_s.
    pub(super) fn far_field_radius(&self, a: f64, w: f64, dt: f64) -> f64 {
        let mut lo = 0.0;
        let mut hi = 2.0 * self.settings.safety_distance_m;
        let mut found = false;
        for _ in 0..40 {
            if self.far_field_clear(hi, a, w, dt) {
                found = true;
                break;
            }
            lo = hi;
            hi *= 2.0;
        }
        if !found {
            return f64::INFINITY;
        }
        while hi - lo > 1e-3 * hi {
            let mid = 0.5 * (lo + hi);
            if self.far_field_clear(mid, a, w, dt) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        hi
    }
}

/// The closest listed pair (d, i, j), i < j, from each agent's smallest distance² to its
/// candidates above it: the same answer as [`verlet::NeighbourLists::closest_pair`] (the
/// lexicographic minimum of (d², i, j), and `None` beyond the lists' radius), with one agent's
/// candidates read again to name j.
pub(super) fn closest_listed(
    lists: &verlet::NeighbourLists,
    p: &[Vec3],
    nearest2: &[f64],
) -> Option<(f64, usize, usize)> {
    let mut best: Option<(f64, usize)> = None;
    for (i, &n2) in nearest2.iter().enumerate() {
        if n2.is_finite() && best.is_none_or(|(d2, _)| n2 < d2) {
            best = Some((n2, i));
        }
    }
    let (d2, i) = best?;
    let j = lists.candidates(i).iter().map(|&j| j as usize).find(|&j| j > i && (p[i] - p[j]).norm_squared() == d2)?;
    let d = d2.sqrt();
    (d <= lists.radius()).then_some((d, i, j))
}

/// Fills `qp` with one agent's QP: target û_i, the box |u|∞ ≤ `box_bound`, one row per `rows`.
pub(super) fn agent_qp(qp: &mut FilterQp, ui: Vec3, rows: &[CbfRow], box_bound: f64) {
    qp.target.clear();
    qp.target.extend([ui.x, ui.y, ui.z]);
    reset_vars(qp, 3, |_| box_bound);
    qp.rows.clear();
    qp.rhs.clear();
    for row in rows {
        qp.rows.push_row([(0, row.coeff.x), (1, row.coeff.y), (2, row.coeff.z)]);
        qp.rhs.push(row.bound);
    }
}
