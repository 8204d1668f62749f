//! The decentralized filter's QP in its own shape: the Euclidean projection of û ∈ R³ onto a
//! polyhedron { u : a_kᵀu ≤ b_k } (plus an optional box |u|∞ ≤ a_max), solved exactly by the
//! Goldfarb–Idnani dual active-set method specialised to three variables and an identity
//! Hessian.
//!
//! Normals entering the active set are scaled to unit length. Starting from u = û with no
//! active constraint (dual feasible), each major step takes the most violated constraint p and
//! raises its multiplier along the primal direction z = (I − N(NᵀN)⁻¹Nᵀ)n_p and the dual
//! direction r = (NᵀN)⁻¹Nᵀn_p, N the active normals (at most three, linearly independent): the
//! full step t₂ = violation / zᵀn_p makes p tight and p joins the active set; a multiplier that
//! reaches zero first (t₁ = min λ_j / r_j over r_j > 0) leaves it. When n_p depends on the
//! active normals (‖z‖ tiny) only the dual step is possible; if no multiplier can absorb it the
//! constraints are infeasible (a nonnegative combination of them says 0 ≤ negative). The
//! linear algebra is explicit 1 × 1, 2 × 2 and 3 × 3 work, and there is nothing to allocate.
//!
//! **Warm start.** [`Projector::solve_warm`] first takes a guessed active set — in the filter,
//! the constraints active at the agent's previous step — as equalities: the same full steps,
//! without the checks, give the projection onto their planes and its multipliers. If those
//! are all ≥ 0 the point is dual feasible and the method carries on from it (usually to find
//! nothing violated: one scan instead of one per constraint); otherwise it starts cold. The
//! optimum is the same either way; its last bits may differ with the path.
//!
//! The answer is the unique optimum of the strictly convex QP; the filter's tests hold it to
//! Clarabel's KKT conditions. Anything this kernel does not finish (infeasible rows, the
//! iteration cap) goes to the general solvers, which relax and report (model §7).

use super::cbf::CbfRow;
use crate::Vec3;

/// A row is violated when aᵀu − b exceeds this times 1 + |b| + Σ|a_k u_k|.
const FEAS_TOL: f64 = 1e-12;
/// n_p counts as dependent on the active normals when ‖z‖ is below this (‖n_p‖ = 1).
const DEP_TOL: f64 = 1e-9;
/// Major plus minor steps allowed before giving up.
const MAX_STEPS: usize = 200;

/// How a projection ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// `u` is the optimum; `mult` holds the row multipliers.
    Solved,
    /// The rows (with the box) admit no point.
    Infeasible,
    /// The step limit was reached (not expected; callers fall back to a general solver).
    Failed,
}

/// Scratch and answer of [`Projector::solve`].
#[derive(Debug, Clone, Default)]
pub struct Projector {
    /// The optimum.
    pub u: Vec3,
    /// Multipliers of the rows given (not of the box), ≥ 0, in the rows' own scale.
    pub mult: Vec<f64>,
    /// Major and minor steps of the last solve.
    pub steps: usize,
    /// The constraints active at the optimum (rows by index, then the box rows +x, −x, +y, −y,
    /// +z, −z as `rows.len()` + 0…5), for warm starts.
    pub active: Vec<usize>,
    /// Whether the last solve's warm start was taken (dual feasible).
    pub warm_taken: bool,
}

/// Constraint k: rows first, then the box rows +x, −x, +y, −y, +z, −z.
#[inline]
fn constraint(rows: &[CbfRow], box_bound: f64, k: usize) -> (Vec3, f64) {
    if k < rows.len() {
        (rows[k].coeff, rows[k].bound)
    } else {
        let j = k - rows.len();
        let mut e = Vec3::zeros();
        e[j / 2] = if j & 1 == 0 { 1.0 } else { -1.0 };
        (e, box_bound)
    }
}

impl Projector {
    /// Projects `target` onto { u : coeffᵀu ≤ bound for every row, |u|∞ ≤ `box_bound` }.
    pub fn solve(&mut self, target: Vec3, rows: &[CbfRow], box_bound: f64) -> Outcome {
        self.solve_warm(target, rows, box_bound, &[])
    }

    /// [`Self::solve`] starting from the guessed active set `warm` (numbered as
    /// [`Self::active`]; unknown or repeated indices are skipped). See the module docs.
    pub fn solve_warm(&mut self, target: Vec3, rows: &[CbfRow], box_bound: f64, warm: &[usize]) -> Outcome {
        let m = rows.len();
        let total = if box_bound.is_finite() { m + 6 } else { m };
        self.mult.clear();
        self.mult.resize(m, 0.0);
        self.active.clear();
        self.warm_taken = false;
        let mut u = target;
        // Active set: constraint indices, their unit normals, scales and multipliers (of the
        // unit-normal constraints).
        let mut act: [usize; 3] = [0; 3];
        let mut nrm = [Vec3::zeros(); 3];
        let mut scl = [1.0f64; 3];
        let mut lam = [0.0f64; 3];
        let mut q = 0usize;
        self.steps = 0;
        if !warm.is_empty() {
            // The guessed constraints as equalities, by full steps; kept only if dual feasible.
            for &p in warm {
                if q == 3 || p >= total || act[..q].contains(&p) {
                    continue;
                }
                let (ap, bp) = constraint(rows, box_bound, p);
                let sp = ap.norm();
                if !(sp > 0.0 && sp.is_finite()) {
                    continue;
                }
                let (np, bp) = (ap / sp, bp / sp);
                let (z, r) = directions(&nrm[..q], np);
                let zn = z.norm();
                if zn.is_nan() || zn <= DEP_TOL {
                    continue;
                }
                let t = (np.dot(&u) - bp) / z.dot(&np);
                u -= z * t;
                for j in 0..q {
                    lam[j] -= t * r[j];
                }
                act[q] = p;
                nrm[q] = np;
                scl[q] = sp;
                lam[q] = t;
                q += 1;
            }
            self.warm_taken = q > 0 && lam[..q].iter().all(|&l| l >= 0.0) && u.iter().all(|x| x.is_finite());
            if !self.warm_taken {
                u = target;
                q = 0;
            }
        }
        loop {
            // The most violated constraint (any violated one would do; the optimum is unique).
            let mut p = usize::MAX;
            let mut worst = 0.0;
            for (k, r) in rows.iter().enumerate() {
                let v = r.coeff.dot(&u) - r.bound;
                if v > worst {
                    let mag = (r.coeff.x * u.x).abs() + (r.coeff.y * u.y).abs() + (r.coeff.z * u.z).abs();
                    if v > FEAS_TOL * (1.0 + r.bound.abs() + mag) && !act[..q].contains(&k) {
                        worst = v;
                        p = k;
                    }
                }
            }
            if box_bound.is_finite() {
                for k in m..total {
                    let (a, b) = constraint(rows, box_bound, k);
                    let v = a.dot(&u) - b;
                    if v > worst && v > FEAS_TOL * (1.0 + b.abs() + u.amax()) && !act[..q].contains(&k) {
                        worst = v;
                        p = k;
                    }
                }
            }
            if p == usize::MAX {
                break;
            }
            let (ap, bp) = constraint(rows, box_bound, p);
            let sp = ap.norm();
            if !(sp > 0.0 && sp.is_finite()) {
                // A zero row violated: 0 ≤ bound < 0.
                return Outcome::Infeasible;
            }
            let (np, bp) = (ap / sp, bp / sp);
            let mut lam_p = 0.0;
            loop {
                self.steps += 1;
                if self.steps > MAX_STEPS {
                    return Outcome::Failed;
                }
                let (z, r) = directions(&nrm[..q], np);
                // Partial step: the first active multiplier to reach zero.
                let mut t1 = f64::INFINITY;
                let mut drop = usize::MAX;
                for j in 0..q {
                    if r[j] > 1e-14 {
                        let t = lam[j] / r[j];
                        if t < t1 {
                            t1 = t;
                            drop = j;
                        }
                    }
                }
                let t2 = if z.norm() > DEP_TOL { (np.dot(&u) - bp) / z.dot(&np) } else { f64::INFINITY };
                if t1.is_infinite() && t2.is_infinite() {
                    return Outcome::Infeasible;
                }
                let t = t1.min(t2);
                if t2.is_finite() {
                    u -= z * t;
                }
                for j in 0..q {
                    lam[j] -= t * r[j];
                }
                lam_p += t;
                if t2 <= t1 {
                    act[q] = p;
                    nrm[q] = np;
                    scl[q] = sp;
                    lam[q] = lam_p;
                    q += 1;
                    break;
                }
                // Drop the blocking constraint and retry p.
                for j in drop..q - 1 {
                    act[j] = act[j + 1];
                    nrm[j] = nrm[j + 1];
                    scl[j] = scl[j + 1];
                    lam[j] = lam[j + 1];
                }
                q -= 1;
            }
        }
        self.u = u;
        for j in 0..q {
            if act[j] < m {
                self.mult[act[j]] = lam[j].max(0.0) / scl[j];
            }
        }
        self.active.extend_from_slice(&act[..q]);
        Outcome::Solved
    }
}

/// z = (I − N(NᵀN)⁻¹Nᵀ)n_p and r = (NᵀN)⁻¹Nᵀn_p for the active normals N (columns `act`).
#[inline]
fn directions(n: &[Vec3], np: Vec3) -> (Vec3, [f64; 3]) {
    match n.len() {
        0 => (np, [0.0; 3]),
        1 => {
            let a = n[0];
            let r = a.dot(&np); // unit normal: aᵀa = 1
            (np - a * r, [r, 0.0, 0.0])
        }
        2 => {
            let (a, b) = (n[0], n[1]);
            let ab = a.dot(&b);
            let det = 1.0 - ab * ab;
            let (pa, pb) = (a.dot(&np), b.dot(&np));
            let r0 = (pa - ab * pb) / det;
            let r1 = (pb - ab * pa) / det;
            // The part of n_p off the plane of a and b, straight from the cross product.
            let c = a.cross(&b);
            let cc = c.norm_squared();
            let z = if cc > 0.0 { c * (c.dot(&np) / cc) } else { np - a * r0 - b * r1 };
            (z, [r0, r1, 0.0])
        }
        _ => {
            // Three independent normals span R³: z = 0 and r solves N r = n_p (Cramer).
            let (a, b, c) = (n[0], n[1], n[2]);
            let bc = b.cross(&c);
            let det = a.dot(&bc);
            let r0 = np.dot(&bc) / det;
            let r1 = a.dot(&np.cross(&c)) / det;
            let r2 = a.dot(&b.cross(&np)) / det;
            (Vec3::zeros(), [r0, r1, r2])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::{ClarabelSolver, FilterQp, QpSolution, QpSolver, QpStatus};
    use rand::{Rng, SeedableRng};

    fn qp_of(target: Vec3, rows: &[CbfRow], box_bound: f64) -> FilterQp {
        let mut qp = FilterQp::new(vec![target.x, target.y, target.z]);
        for r in rows {
            qp.rows.push_row([(0, r.coeff.x), (1, r.coeff.y), (2, r.coeff.z)]);
            qp.rhs.push(r.bound);
        }
        qp.lower = vec![-box_bound; 3];
        qp.upper = vec![box_bound; 3];
        qp
    }

    /// A random instance shaped like the filter's (pairs of nearly parallel rows, some binding,
    /// a box in every third case): target, rows, box bound.
    fn instance(rng: &mut impl Rng, case: usize) -> (Vec3, Vec<CbfRow>, f64) {
        let m = rng.random_range(1..30);
        let mut rows = Vec::new();
        let target = Vec3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
        while rows.len() < m {
            let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let scale = rng.random_range(0.1..20.0);
            let bound = rng.random_range(-3.0..6.0) * scale;
            rows.push(CbfRow { coeff: dir * scale, bound });
            if rng.random_bool(0.5) {
                // A companion row (as a hold row is to a sample row): nearly parallel, nearly
                // the same bound.
                let tilt = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0) * 0.03;
                rows.push(CbfRow { coeff: (dir + tilt) * scale * 1.02, bound: bound * 1.01 + 0.01 });
            }
        }
        let box_bound = if case.is_multiple_of(3) { rng.random_range(0.5..6.0) } else { f64::INFINITY };
        (target, rows, box_bound)
    }

    /// Warm starts — from the previous solve's active set on a slightly moved instance (what
    /// the filter sees step to step), and from arbitrary guesses — end where a cold start
    /// does: the same status, and the same point and multipliers to rounding.
    #[test]
    fn warm_starts_end_where_cold_starts_do() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut cold, mut warm) = (Projector::default(), Projector::default());
        let (mut taken, mut solved) = (0, 0);
        for case in 0..3000 {
            let (target, rows, box_bound) = instance(&mut rng, case);
            if cold.solve(target, &rows, box_bound) != Outcome::Solved {
                continue;
            }
            let guess: Vec<usize> = if case % 4 == 3 {
                (0..rng.random_range(1..5)).map(|_| rng.random_range(0..rows.len() + 8)).collect()
            } else {
                cold.active.clone()
            };
            // The next step: every bound and the target moved a little.
            let moved: Vec<CbfRow> = rows
                .iter()
                .map(|r| CbfRow { coeff: r.coeff, bound: r.bound + rng.random_range(-0.05..0.05) })
                .collect();
            let target = target + Vec3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.0);
            let want = cold.solve(target, &moved, box_bound);
            let got = warm.solve_warm(target, &moved, box_bound, &guess);
            assert_eq!(got, want, "case {case}");
            taken += warm.warm_taken as usize;
            if want == Outcome::Solved {
                solved += 1;
                let scale = 1.0 + cold.u.norm();
                assert!((warm.u - cold.u).norm() <= 1e-9 * scale, "case {case}: {} vs {}", warm.u, cold.u);
                for (a, b) in warm.mult.iter().zip(&cold.mult) {
                    assert!((a - b).abs() <= 1e-7 * (1.0 + b.abs()), "case {case}: multiplier {a} vs {b}");
                }
            }
        }
        assert!(solved > 1000 && taken > 500, "{solved} solved, {taken} warm starts taken");
    }

    /// Random instances shaped like the filter's (pairs of nearly parallel rows, some binding,
    /// sometimes a box), against Clarabel: same status, KKT residuals ≤ 1e-8 and the same point.
    #[test]
    fn agrees_with_clarabel_on_random_instances() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let mut proj = Projector::default();
        let mut clarabel = ClarabelSolver::default();
        let mut sol = QpSolution::default();
        let (mut solved, mut infeasible) = (0, 0);
        for case in 0..3000 {
            let (target, rows, box_bound) = instance(&mut rng, case);
            let qp = qp_of(target, &rows, box_bound);
            let want = clarabel.solve(&qp, &mut sol);
            let got = proj.solve(target, &rows, box_bound);
            match want {
                QpStatus::Solved => {
                    assert_eq!(got, Outcome::Solved, "case {case}");
                    solved += 1;
                    let x = [proj.u.x, proj.u.y, proj.u.z];
                    // Bound multipliers from stationarity (they are not reported).
                    let mut g: Vec<f64> = (0..3).map(|i| x[i] - qp.target[i]).collect();
                    for (k, &l) in proj.mult.iter().enumerate() {
                        for (c, v) in qp.rows.row(k) {
                            g[c] += l * v;
                        }
                    }
                    let upper: Vec<f64> = g.iter().map(|v| (-v).max(0.0)).collect();
                    let lower: Vec<f64> = g.iter().map(|v| v.max(0.0)).collect();
                    let res = qp.kkt_residuals(&x, &proj.mult, &lower, &upper);
                    let scale = 1.0 + rows.iter().map(|r| r.bound.abs()).fold(0.0, f64::max);
                    assert!(res.iter().all(|r| *r <= 1e-8 * scale), "case {case}: {res:?}");
                    // Clarabel's own accuracy is looser on these ill-conditioned pairs: the
                    // kernel's point must be as good (objective) and close.
                    assert!(qp.objective(&x) <= qp.objective(&sol.x) + 1e-8 * scale, "case {case}");
                    for (a, b) in x.iter().zip(&sol.x) {
                        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "case {case}");
                    }
                }
                QpStatus::Infeasible => {
                    assert_eq!(got, Outcome::Infeasible, "case {case}");
                    infeasible += 1;
                }
                QpStatus::Failed => {}
            }
        }
        assert!(solved > 1000 && infeasible > 100, "{solved} solved, {infeasible} infeasible");
    }

    #[test]
    fn closed_forms() {
        let mut proj = Projector::default();
        // Feasible target: unchanged, no multiplier.
        let rows = [CbfRow { coeff: Vec3::new(1.0, 0.0, 0.0), bound: 2.0 }];
        assert_eq!(proj.solve(Vec3::new(1.0, 5.0, 0.0), &rows, f64::INFINITY), Outcome::Solved);
        assert_eq!(proj.u, Vec3::new(1.0, 5.0, 0.0));
        assert_eq!(proj.mult, vec![0.0]);
        // One half-space 2x ≤ 2 from x = 3: x = 1, multiplier (3 − 1)/2 = 1.
        let rows = [CbfRow { coeff: Vec3::new(2.0, 0.0, 0.0), bound: 2.0 }];
        assert_eq!(proj.solve(Vec3::new(3.0, 1.0, 0.0), &rows, f64::INFINITY), Outcome::Solved);
        assert!((proj.u - Vec3::new(1.0, 1.0, 0.0)).norm() < 1e-15 && (proj.mult[0] - 1.0).abs() < 1e-15);
        // A corner of three planes.
        let rows: Vec<CbfRow> = (0..3)
            .map(|a| {
                let mut e = Vec3::zeros();
                e[a] = 1.0;
                CbfRow { coeff: e, bound: 0.0 }
            })
            .collect();
        assert_eq!(proj.solve(Vec3::new(1.0, 2.0, 3.0), &rows, f64::INFINITY), Outcome::Solved);
        assert!(proj.u.norm() < 1e-15);
        // x ≥ 1 and x ≤ 0 contradict; so do x ≥ 3 and the box.
        let rows = [
            CbfRow { coeff: Vec3::new(-1.0, 0.0, 0.0), bound: -1.0 },
            CbfRow { coeff: Vec3::new(1.0, 0.0, 0.0), bound: 0.0 },
        ];
        assert_eq!(proj.solve(Vec3::zeros(), &rows, f64::INFINITY), Outcome::Infeasible);
        let rows = [CbfRow { coeff: Vec3::new(-1.0, 0.0, 0.0), bound: -3.0 }];
        assert_eq!(proj.solve(Vec3::zeros(), &rows, 2.0), Outcome::Infeasible);
    }
}
