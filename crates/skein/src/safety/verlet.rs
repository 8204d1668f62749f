//! Verlet neighbour lists: the agents each agent senses (‖p_i − p_j‖ ≤ R, model §7), kept
//! across steps instead of searched for every step.
//!
//! At a rebuild every agent lists, from a [`SpatialGrid`], the agents within R + s, where the
//! skin s is a fraction of R; the positions are remembered as anchors. As long as no agent has
//! moved more than s/2 from its anchor, every pair now within R was within R + s at the rebuild
//! (triangle inequality), so filtering an agent's list by the exact distance test gives exactly
//! the brute-force neighbour set, in increasing index order. Agents move a few centimetres a
//! step, so a rebuild is needed only every few steps, and between rebuilds an agent checks
//! about (1 + s/R)³ times its true neighbours instead of a 3 × 3 × 3 block of grid cells (about
//! 6.4 times the sensing ball's volume). The rebuild decision depends on positions only, and the
//! filtered lists equal the brute-force ones, so nothing depends on the thread count.
//!
//! The same lists give the run metrics' closest pair: the closest listed pair is the closest
//! pair overall whenever it is within R (every such pair is listed).

use super::grid::SpatialGrid;
use crate::{Vec3, PAR_MIN_AGENTS};
use rayon::prelude::*;

/// Default skin as a fraction of the radius.
pub const DEFAULT_SKIN_FRACTION: f64 = 0.15;

/// The sensing test of a brute-force scan, `‖Δp‖ ≤ R`, decided by squared-distance pre-tests
/// with a relative margin wherever the margin allows (no square root), exactly otherwise.
#[derive(Debug, Clone, Copy)]
pub struct Within {
    r: f64,
    r2_lo: f64,
    r2_hi: f64,
}

impl Within {
    /// The test for radius `r` (m).
    pub fn new(r: f64) -> Self {
        Self { r, r2_lo: r * r * (1.0 - 1e-12), r2_hi: r * r * (1.0 + 1e-12) }
    }

    /// Whether `‖dp‖ ≤ R`, exactly as `dp.norm() <= R` decides it.
    #[inline(always)]
    pub fn test(&self, dp: Vec3) -> bool {
        let d2 = dp.norm_squared();
        d2 <= self.r2_lo || (d2 <= self.r2_hi && dp.norm() <= self.r)
    }

    /// [`Self::test`] given d² = `dp.norm_squared()`, with a branch only for the rare
    /// distances within the margin: for loops where the outcome is unpredictable.
    #[inline(always)]
    pub fn test_branchless(&self, dp: Vec3, d2: f64) -> bool {
        let (sure, near) = (d2 <= self.r2_lo, d2 <= self.r2_hi);
        if near & !sure {
            return dp.norm() <= self.r;
        }
        sure
    }
}

/// One chunk's lists, their ends and its grid-search buffer, in a rebuild.
type ChunkBuffers<'a> = ((&'a mut Vec<u32>, &'a mut Vec<u32>), &'a mut Vec<usize>);

/// Verlet lists at one radius (see the module docs). Allocations are reused.
#[derive(Debug, Clone)]
pub struct NeighbourLists {
    /// Skin s as a fraction of the radius.
    pub skin_fraction: f64,
    /// The distance the agents keep (m; 0 if none): bounds how many a grid block can hold, so
    /// that a rebuild reserves its search buffers once rather than growing them in a crowd.
    pub separation_m: f64,
    radius: f64,
    skin: f64,
    valid: bool,
    anchor: Vec<Vec3>,
    /// The lists, by chunks of `chunk` agents: each chunk's lists one after another (`flat`),
    /// and where each agent's list ends in it (`ends`). Kept across rebuilds, so that a rebuild
    /// allocates only when a chunk's lists are longer than ever before.
    flat: Vec<Vec<u32>>,
    ends: Vec<Vec<u32>>,
    chunk: usize,
    /// Agents listed at the last rebuild.
    agents: usize,
    /// One grid-search buffer per chunk.
    tmp: Vec<Vec<usize>>,
    grid: SpatialGrid,
    /// Rebuilds so far.
    pub rebuilds: u64,
}

impl Default for NeighbourLists {
    fn default() -> Self {
        Self {
            skin_fraction: DEFAULT_SKIN_FRACTION,
            separation_m: 0.0,
            radius: f64::NAN,
            skin: 0.0,
            valid: false,
            anchor: Vec::new(),
            flat: Vec::new(),
            ends: Vec::new(),
            chunk: 1,
            agents: 0,
            tmp: Vec::new(),
            grid: SpatialGrid::new(),
            rebuilds: 0,
        }
    }
}

impl NeighbourLists {
    /// Empty lists (the first [`Self::refresh`] builds them).
    pub fn new() -> Self {
        Self::default()
    }

    /// Makes the lists valid for positions `p` (m) and sensing radius `radius` (m), rebuilding
    /// when an agent moved too far, the radius or agent count changed, or nothing is built.
    /// Returns false — lists unusable, use another search — for non-finite input.
    pub fn refresh(&mut self, p: &[Vec3], radius: f64) -> bool {
        if !(radius.is_finite() && radius > 0.0) {
            self.valid = false;
            return false;
        }
        if self.valid && radius == self.radius && p.len() == self.anchor.len() {
            // f64::max ignores NaN: count a NaN displacement as infinite.
            let far = |(q, a): (&Vec3, &Vec3)| {
                let d = (q - a).norm();
                if d.is_nan() {
                    f64::INFINITY
                } else {
                    d
                }
            };
            let moved = if p.len() >= PAR_MIN_AGENTS {
                p.par_iter().zip(&self.anchor).map(far).reduce(|| 0.0, f64::max)
            } else {
                p.iter().zip(&self.anchor).map(far).fold(0.0, f64::max)
            };
            // A margin for the rounding of the computed norms (relative ~1e-16).
            let limit = self.skin - 1e-9 * (radius + self.skin);
            // Non-finite positions force a rebuild, which rejects them.
            if 2.0 * moved <= limit {
                return true;
            }
        }
        self.rebuild(p, radius)
    }

    fn rebuild(&mut self, p: &[Vec3], radius: f64) -> bool {
        self.valid = false;
        let skin = self.skin_fraction.max(0.0) * radius;
        let reach = radius + skin;
        if !self.grid.build(p, reach) {
            return false;
        }
        let n = p.len();
        let chunk = if n >= PAR_MIN_AGENTS { super::chunk_len(n) } else { n.max(1) };
        let chunks = n.div_ceil(chunk);
        for v in [&mut self.flat, &mut self.ends] {
            if v.len() < chunks {
                v.resize_with(chunks, Vec::new);
            }
        }
        if self.tmp.len() < chunks {
            self.tmp.resize_with(chunks, Vec::new);
        }
        self.chunk = chunk;
        // A 3×3×3 block of cells of side `reach` holds at most as many agents `separation_m`
        // apart as a ball of radius 1.5·reach around one of them.
        if self.separation_m > 0.0 {
            let k = super::packing_bound(1.5 * reach, self.separation_m, n);
            self.tmp[..chunks].iter_mut().for_each(|t| super::reserve_total(t, k));
        }
        let grid = &self.grid;
        let fill = |(c, ((flat, ends), tmp)): (usize, ChunkBuffers<'_>)| {
            flat.clear();
            ends.clear();
            let searched = tmp.capacity();
            for i in c * chunk..((c + 1) * chunk).min(n) {
                grid.neighbours_within(p, i, reach, tmp);
                flat.extend(tmp.iter().map(|&j| j as u32));
                ends.push(flat.len() as u32);
            }
            // Headroom for the next rebuild: a crowd's lists and cells grow a little at a time.
            if flat.capacity() < flat.len() + flat.len() / 4 {
                flat.reserve(flat.len() / 2);
            }
            if tmp.capacity() > searched {
                tmp.reserve(tmp.capacity() * 3 / 2 - tmp.len());
            }
        };
        let (flat, ends, tmp) = (&mut self.flat[..chunks], &mut self.ends[..chunks], &mut self.tmp[..chunks]);
        if n >= PAR_MIN_AGENTS {
            flat.par_iter_mut().zip(ends.par_iter_mut()).zip(tmp.par_iter_mut()).enumerate().for_each(fill);
        } else {
            flat.iter_mut().zip(ends.iter_mut()).zip(tmp.iter_mut()).enumerate().for_each(fill);
        }
        self.agents = n;
        self.anchor.clear();
        self.anchor.extend_from_slice(p);
        self.radius = radius;
        self.skin = skin;
        self.valid = true;
        self.rebuilds += 1;
        true
    }

    /// Agent i's neighbours within the radius of the last [`Self::refresh`] at positions `p`
    /// (which must be the positions refreshed for): exactly `{ j ≠ i : ‖p_i − p_j‖ ≤ R }`, in
    /// increasing order — the test and order of a brute-force scan.
    pub fn neighbours(&self, p: &[Vec3], i: usize, out: &mut Vec<usize>) {
        debug_assert!(self.valid);
        out.clear();
        let pi = p[i];
        let within = Within::new(self.radius);
        out.extend(self.candidates(i).iter().map(|&j| j as usize).filter(|&j| within.test(pi - p[j])));
    }

    /// Agent i's candidates: a superset of its neighbours within the radius (every agent within
    /// radius + skin at the last rebuild), increasing index. Callers keep those j that pass
    /// [`Within`] at the radius — exactly what [`Self::neighbours`] returns.
    pub fn candidates(&self, i: usize) -> &[u32] {
        debug_assert!(self.valid);
        let (c, k) = (i / self.chunk, i % self.chunk);
        let ends = &self.ends[c];
        let start = if k == 0 { 0 } else { ends[k - 1] as usize };
        &self.flat[c][start..ends[k] as usize]
    }

    /// The radius R of the last refresh (m).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The closest pair (d, i, j), i < j, at positions `p` (as refreshed for) when it is within
    /// the radius — then it is exactly what [`crate::sim::min_pair_distance`] reports, ties
    /// towards the smallest (i, j) included. `None` when no pair is within the radius.
    pub fn closest_pair(&self, p: &[Vec3]) -> Option<(f64, usize, usize)> {
        debug_assert!(self.valid);
        let best_of = |i: usize| {
            let list = self.candidates(i);
            let mut best: Option<(f64, u32, u32)> = None;
            let pi = p[i];
            // Lists are increasing: the j > i are a suffix.
            let after = list.partition_point(|&j| j as usize <= i);
            for &j in &list[after..] {
                let d2 = (pi - p[j as usize]).norm_squared();
                if best.is_none_or(|(bd, _, _)| d2 < bd) {
                    best = Some((d2, i as u32, j));
                }
            }
            best
        };
        // Lexicographic minimum over (d², i, j): the same whatever the reduction order.
        let pick = |a: Option<(f64, u32, u32)>, b: Option<(f64, u32, u32)>| match (a, b) {
            (Some(x), Some(y)) => Some(if (y.0, y.1, y.2) < (x.0, x.1, x.2) { y } else { x }),
            (x, None) => x,
            (None, y) => y,
        };
        let best = if p.len() >= PAR_MIN_AGENTS {
            (0..self.agents).into_par_iter().with_min_len(64).map(best_of).reduce(|| None, pick)
        } else {
            (0..self.agents).map(best_of).fold(None, pick)
        };
        let (d2, i, j) = best?;
        let d = d2.sqrt();
        (d <= self.radius).then_some((d, i as usize, j as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::min_pair_distance;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(p: &[Vec3], i: usize, r: f64) -> Vec<usize> {
        (0..p.len()).filter(|&j| j != i && (p[i] - p[j]).norm() <= r).collect()
    }

    /// Along random walks (steps small and large, so lists are both reused and rebuilt) the
    /// lists give exactly the brute-force neighbours and closest pair at every step.
    #[test]
    fn lists_match_brute_force_along_random_walks() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for case in 0..12 {
            let n = [5, 40, 300][case % 3];
            let side = [6.0, 20.0][case % 2];
            let r = 4.0;
            let mut p: Vec<Vec3> = (0..n)
                .map(|_| {
                    Vec3::new(rng.random_range(0.0..side), rng.random_range(0.0..side), rng.random_range(0.0..side))
                })
                .collect();
            let mut lists = NeighbourLists::new();
            let mut out = Vec::new();
            for step in 0..60 {
                let jump = if step % 17 == 16 { 1.0 } else { 0.04 };
                for q in &mut p {
                    *q += Vec3::new(rng.random_range(-jump..jump), rng.random_range(-jump..jump), 0.0);
                }
                if step == 30 {
                    // A pair exactly at the radius, and a tie in the closest pair.
                    p[1] = p[0] + Vec3::new(r, 0.0, 0.0);
                }
                assert!(lists.refresh(&p, r));
                for i in 0..n {
                    lists.neighbours(&p, i, &mut out);
                    assert_eq!(out, brute(&p, i, r), "case {case} step {step} agent {i}");
                }
                let want = min_pair_distance(&p).filter(|c| c.0 <= r);
                assert_eq!(lists.closest_pair(&p), want, "case {case} step {step}");
            }
            assert!(lists.rebuilds >= 2 && lists.rebuilds < 60, "{} rebuilds", lists.rebuilds);
        }
    }

    /// The branch-free form decides like the plain one, near the radius included.
    #[test]
    fn branchless_within_test_agrees() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let within = Within::new(4.0);
        for k in 0..20000 {
            let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            // Half the points within a few ulps of the radius, the rest anywhere in 0..8 m.
            let len =
                if k % 2 == 0 { 4.0 * (1.0 + rng.random_range(-4e-16..4e-16)) } else { rng.random_range(0.0..8.0) };
            let dp = dir.try_normalize(1e-9).unwrap_or(Vec3::x()) * len;
            assert_eq!(within.test_branchless(dp, dp.norm_squared()), within.test(dp), "{dp:?}");
            assert_eq!(within.test(dp), dp.norm() <= 4.0, "{dp:?}");
        }
        for bad in [Vec3::new(f64::NAN, 0.0, 0.0), Vec3::new(f64::INFINITY, 0.0, 0.0)] {
            assert!(!within.test_branchless(bad, bad.norm_squared()) && !within.test(bad));
        }
    }

    #[test]
    fn non_finite_positions_are_refused() {
        let mut lists = NeighbourLists::new();
        let mut p = vec![Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0)];
        assert!(lists.refresh(&p, 4.0));
        p[1].x = f64::NAN;
        assert!(!lists.refresh(&p, 4.0));
        assert!(!lists.refresh(&[Vec3::zeros()], f64::INFINITY));
    }
}
