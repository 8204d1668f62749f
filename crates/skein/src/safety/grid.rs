//! A uniform spatial grid for neighbour search (model §7: agent i only needs the agents it
//! senses, ‖p_i − p_j‖ ≤ R_sense).
//!
//! Space is cut into cubes of side `cell` ≥ the search radius, so every agent within the radius
//! of a point lies in the 3 × 3 × 3 block of cells around it. Agents are counting-sorted by
//! cell — no comparison sort — with their positions copied into that order, so a query reads
//! nine contiguous runs of memory (one per (y, z) row of the block: the three cells of a row
//! are adjacent in the order). Cells are numbered densely over the bounding box when it holds
//! at most `DENSE_CELLS_PER_AGENT`·N cells. Otherwise (agents spread thinly, e.g. a large hollow
//! shell, where visiting every cell of the box would dominate) agents are grouped by (y, z) row
//! — rows numbered densely, or through a hash table keyed by the row when even the rows are too
//! many — each row sorted by x, and a query finds its three cells of a row by binary search. Building is
//! O(N) (plus the box, bounded by O(N) too), a query O(1) at bounded density — and the safety
//! distance itself bounds the density of agents that are close — so a whole step is O(N).
//!
//! Everything is deterministic: agents inside a cell keep increasing index order,
//! [`SpatialGrid::neighbours_within`] returns its result sorted by index — exactly the list a
//! brute-force scan `for j in 0..N` produces — and the closest-pair search breaks ties towards
//! the smallest (i, j) and reduces in a fixed order, whatever the thread count.

use crate::{Vec3, PAR_MIN_AGENTS};
use rayon::prelude::*;

/// Dense cell numbering is used while the box holds at most this many cells per agent (the
/// build visits every cell); dense row numbering while it holds at most `DENSE_ROWS_PER_AGENT`
/// rows per agent; a hash table of rows beyond.
const DENSE_CELLS_PER_AGENT: usize = 32;
const DENSE_ROWS_PER_AGENT: usize = 32;
/// Hash-mode cell coordinates live in [1, 2^21 − 2] so that ±1 never carries into another
/// axis of the packed key and the key 0 is free to mark empty slots.
const BITS: u32 = 21;
const AXIS_MAX: i64 = (1 << BITS) - 2;

/// How runs of the sorted order are found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum Mode {
    /// Cells numbered densely over the box: a row's three cells are one run.
    #[default]
    Cells,
    /// (y, z) rows numbered densely, each sorted by x (binary search for the cells).
    Rows,
    /// (y, z) rows through a hash table, each sorted by x.
    HashedRows,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    key: u64,
    start: u32,
    end: u32,
}

/// A spatial grid over a set of positions (rebuilt every step; allocations are reused).
#[derive(Debug, Clone, Default)]
pub struct SpatialGrid {
    cell: f64,
    inv_cell: f64,
    origin: Vec3,
    /// Cells along x, y, z (dense mode: the box plus one empty layer on every side).
    dims: [usize; 3],
    mode: Mode,
    /// Each agent's cell coordinates (offset so that every neighbour coordinate is ≥ 0).
    coords: Vec<[u32; 3]>,
    /// Dense mode: run of cell c is `order[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// Hash mode: open-addressing table of (y, z) rows.
    table: Vec<Slot>,
    mask: usize,
    /// Agents sorted by cell, increasing index inside a cell, and their positions.
    order: Vec<u32>,
    sorted_p: Vec<Vec3>,
    /// The same positions by coordinate (for the branch-free distance pass).
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    /// Hash mode: the x cell coordinate of each entry of `order`.
    cxs: Vec<u32>,
    scratch: Vec<u32>,
    built: bool,
}

#[inline]
fn hash(key: u64) -> u64 {
    let h = key.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^ (h >> 29)
}

#[inline]
fn pack(c: [u32; 3]) -> u64 {
    c[0] as u64 | ((c[1] as u64) << BITS) | ((c[2] as u64) << (2 * BITS))
}

impl SpatialGrid {
    /// An empty grid (build it before querying).
    pub fn new() -> Self {
        Self::default()
    }

    /// The side of a cell actually used (m): the requested one, enlarged if the positions span
    /// more than 2^21 cells along an axis.
    pub fn cell_size(&self) -> f64 {
        self.cell
    }

    /// Whether the last [`build`](Self::build) succeeded.
    pub fn is_built(&self) -> bool {
        self.built
    }

    /// Bins `p` into cubes of side at least `cell` (m). Returns false (and the grid is unusable)
    /// when a position is not finite or `cell` is not positive and finite; callers then fall
    /// back to a brute-force scan.
    pub fn build(&mut self, p: &[Vec3], cell: f64) -> bool {
        self.built = false;
        let n = p.len();
        if !(cell.is_finite() && cell > 0.0) || n >= u32::MAX as usize / 2 {
            return false;
        }
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for q in p {
            if !q.iter().all(|c| c.is_finite()) {
                return false;
            }
            lo = lo.inf(q);
            hi = hi.sup(q);
        }
        if n == 0 {
            lo = Vec3::zeros();
            hi = Vec3::zeros();
        }
        let span = hi - lo;
        let cell = cell.max(span.max() / (AXIS_MAX - 4) as f64);
        self.cell = cell;
        self.inv_cell = 1.0 / cell;
        self.origin = lo;
        // Box in cells, one empty layer on each side.
        let mut dims = [0usize; 3];
        let mut total: f64 = 1.0;
        for a in 0..3 {
            let k = (span[a] * self.inv_cell).floor() + 3.0;
            dims[a] = k as usize;
            total *= k;
        }
        self.dims = dims;
        let rows = dims[1] as f64 * dims[2] as f64;
        self.mode = if total <= (DENSE_CELLS_PER_AGENT * n.max(64)) as f64 {
            Mode::Cells
        } else if rows <= (DENSE_ROWS_PER_AGENT * n.max(64)) as f64 {
            Mode::Rows
        } else {
            Mode::HashedRows
        };
        self.coords.clear();
        self.coords.extend(p.iter().map(|q| {
            // x − o ≥ 0, so truncation is the floor (and `as` saturates).
            let c = |x: f64, o: f64| (((x - o) * self.inv_cell) as i64 + 1).clamp(1, AXIS_MAX) as u32;
            [c(q.x, lo.x), c(q.y, lo.y), c(q.z, lo.z)]
        }));
        self.order.clear();
        self.order.resize(n, 0);
        match self.mode {
            Mode::Cells | Mode::Rows => {
                // Counting sort by cell (or by row), increasing index inside each.
                let id_of = |c: &[u32; 3]| match self.mode {
                    Mode::Cells => Self::dense_id(dims, *c),
                    _ => c[2] as usize * dims[1] + c[1] as usize,
                };
                let count = if self.mode == Mode::Cells { dims[0] * dims[1] * dims[2] } else { dims[1] * dims[2] };
                self.start.clear();
                self.start.resize(count + 1, 0);
                for c in &self.coords {
                    self.start[id_of(c)] += 1;
                }
                // Exclusive prefix sums, the running total kept in a register (a sum carried
                // through memory stalls on store forwarding at every cell).
                let mut acc = 0u32;
                for v in self.start.iter_mut() {
                    let c = *v;
                    *v = acc;
                    acc += c;
                }
                self.scratch.clear();
                self.scratch.extend_from_slice(&self.start[..count]);
                for (i, c) in self.coords.iter().enumerate() {
                    let id = id_of(c);
                    let r = self.scratch[id];
                    self.order[r as usize] = i as u32;
                    self.scratch[id] += 1;
                }
                if self.mode == Mode::Rows {
                    for k in 0..count {
                        let (a, b) = (self.start[k] as usize, self.start[k + 1] as usize);
                        if b - a > 1 {
                            let coords = &self.coords;
                            self.order[a..b].sort_by_key(|&i| coords[i as usize][0]);
                        }
                    }
                }
            }
            Mode::HashedRows => {
                let cap = (2 * n).next_power_of_two().max(16);
                self.table.clear();
                self.table.resize(cap, Slot::default());
                self.mask = cap - 1;
                self.scratch.clear();
                for k in 0..n {
                    let c = self.coords[k];
                    let s = self.find_or_insert(pack([0, c[1], c[2]]));
                    self.table[s].end += 1; // a count for now
                    self.scratch.push(s as u32);
                }
                let mut run = 0u32;
                for s in &mut self.table {
                    if s.key != 0 {
                        let count = s.end;
                        s.start = run;
                        s.end = run;
                        run += count;
                    }
                }
                for i in 0..n {
                    let s = self.scratch[i] as usize;
                    let r = self.table[s].end;
                    self.order[r as usize] = i as u32;
                    self.table[s].end += 1;
                }
                for k in 0..self.table.len() {
                    let slot = self.table[k];
                    if slot.key != 0 && slot.end - slot.start > 1 {
                        let coords = &self.coords;
                        self.order[slot.start as usize..slot.end as usize].sort_by_key(|&i| coords[i as usize][0]);
                    }
                }
            }
        }
        if self.mode != Mode::Cells {
            self.cxs.clear();
            self.cxs.extend(self.order.iter().map(|&i| self.coords[i as usize][0]));
        }
        self.sorted_p.clear();
        self.sorted_p.extend(self.order.iter().map(|&i| p[i as usize]));
        self.xs.clear();
        self.ys.clear();
        self.zs.clear();
        self.xs.extend(self.sorted_p.iter().map(|q| q.x));
        self.ys.extend(self.sorted_p.iter().map(|q| q.y));
        self.zs.extend(self.sorted_p.iter().map(|q| q.z));
        self.built = true;
        true
    }

    #[inline]
    fn dense_id(dims: [usize; 3], c: [u32; 3]) -> usize {
        (c[2] as usize * dims[1] + c[1] as usize) * dims[0] + c[0] as usize
    }

    fn find_or_insert(&mut self, key: u64) -> usize {
        let mut s = hash(key) as usize & self.mask;
        loop {
            let slot = &mut self.table[s];
            if slot.key == key {
                return s;
            }
            if slot.key == 0 {
                slot.key = key;
                return s;
            }
            s = (s + 1) & self.mask;
        }
    }

    #[inline]
    fn find(&self, key: u64) -> Option<(u32, u32)> {
        let mut s = hash(key) as usize & self.mask;
        loop {
            let slot = &self.table[s];
            if slot.key == key {
                return Some((slot.start, slot.end));
            }
            if slot.key == 0 {
                return None;
            }
            s = (s + 1) & self.mask;
        }
    }

    /// Calls `f(range)` with the runs of `order` covering cells x0 − 1 ..= x0 + 1 of the row
    /// (y, z) (coordinates already offset; the caller guarantees y, z are valid rows).
    #[inline]
    fn row_runs(&self, c: [u32; 3], mut f: impl FnMut(std::ops::Range<usize>)) {
        if self.mode == Mode::Cells {
            let d = self.dims;
            if c[1] as usize >= d[1] || c[2] as usize >= d[2] {
                return;
            }
            let id = Self::dense_id(d, c);
            // Cells x − 1 … x + 1 are consecutive ids (x ≥ 1 and x + 1 < dims[0] always hold).
            f(self.start[id - 1] as usize..self.start[id + 2] as usize);
        } else if let Some(r) = self.x_range(c, c[0] - 1, c[0] + 1) {
            f(r);
        }
    }

    /// Row modes: the run of row (y, z) of `c` with x in [x0, x1] (rows are sorted by x).
    #[inline]
    fn x_range(&self, c: [u32; 3], x0: u32, x1: u32) -> Option<std::ops::Range<usize>> {
        let (s, e) = if self.mode == Mode::Rows {
            let d = self.dims;
            if c[1] as usize >= d[1] || c[2] as usize >= d[2] {
                return None;
            }
            let k = c[2] as usize * d[1] + c[1] as usize;
            (self.start[k], self.start[k + 1])
        } else {
            self.find(pack([0, c[1], c[2]]))?
        };
        let row = &self.cxs[s as usize..e as usize];
        let lo = row.partition_point(|&x| x < x0);
        let hi = lo + row[lo..].partition_point(|&x| x <= x1);
        Some(s as usize + lo..s as usize + hi)
    }

    /// The run of `order` holding cell `c` (empty when the cell is).
    #[inline]
    fn cell_run(&self, c: [u32; 3]) -> std::ops::Range<usize> {
        if self.mode == Mode::Cells {
            let id = Self::dense_id(self.dims, c);
            self.start[id] as usize..self.start[id + 1] as usize
        } else {
            self.x_range(c, c[0], c[0]).unwrap_or(0..0)
        }
    }

    /// Calls `f(j, p_j)` for every agent j in the 27 cells around agent `i`'s cell (i itself
    /// included), in storage order.
    #[inline]
    pub fn for_each_candidate(&self, i: usize, mut f: impl FnMut(usize, &Vec3)) {
        debug_assert!(self.built);
        let c = self.coords[i];
        for z in c[2] - 1..=c[2] + 1 {
            for y in c[1] - 1..=c[1] + 1 {
                self.row_runs([c[0], y, z], |r| {
                    for k in r {
                        f(self.order[k] as usize, &self.sorted_p[k]);
                    }
                });
            }
        }
    }

    /// Writes into `out` every j ≠ i with ‖p_i − p_j‖ ≤ `radius`, in increasing order. The
    /// distance test is the one a brute-force scan uses, so the result is identical to
    /// `(0..N).filter(|&j| j != i && (p[i] − p[j]).norm() <= radius)`. `radius` must not exceed
    /// the cell size the grid was built with; `p` must be the positions it was built from.
    pub fn neighbours_within(&self, p: &[Vec3], i: usize, radius: f64, out: &mut Vec<usize>) {
        debug_assert!(radius <= self.cell);
        out.clear();
        let pi = p[i];
        // The nine runs to scan (one per row of the block), then one branch-free pass with
        // a squared-distance pre-test carrying a relative margin (candidates mostly fail it,
        // unpredictably), then the exact test on the few that pass.
        let mut runs = [(0usize, 0usize); 9];
        let mut nr = 0;
        let mut total = 0;
        let c = self.coords[i];
        for z in c[2] - 1..=c[2] + 1 {
            for y in c[1] - 1..=c[1] + 1 {
                self.row_runs([c[0], y, z], |r| {
                    total += r.len();
                    runs[nr] = (r.start, r.end);
                    nr += 1;
                });
            }
        }
        out.resize(total, 0);
        let r2 = radius * radius * (1.0 + 1e-12);
        let (xs, ys, zs) = (&self.xs, &self.ys, &self.zs);
        let mut w = 0;
        for &(a, b) in &runs[..nr] {
            for k in a..b {
                let (dx, dy, dz) = (xs[k] - pi.x, ys[k] - pi.y, zs[k] - pi.z);
                out[w] = k;
                w += (dx * dx + dy * dy + dz * dz <= r2) as usize;
            }
        }
        out.truncate(w);
        // Sorted slots to agent indices; the exact test only where the margin could matter.
        let r2_lo = radius * radius * (1.0 - 1e-12);
        let mut keep = 0;
        for t in 0..out.len() {
            let k = out[t];
            let j = self.order[k] as usize;
            let (dx, dy, dz) = (xs[k] - pi.x, ys[k] - pi.y, zs[k] - pi.z);
            let inside = j != i && (dx * dx + dy * dy + dz * dz <= r2_lo || (pi - p[j]).norm() <= radius);
            out[keep] = j;
            keep += inside as usize;
        }
        out.truncate(keep);
        out.sort_unstable();
    }

    /// The closest pair (d, i, j), i < j, among pairs no farther apart than the cell size, ties
    /// broken towards the smallest (i, j) — the pair a brute-force scan in (i, j) order reports.
    /// `None` when no two agents are within one cell size of each other. Runs on the rayon pool
    /// for large swarms; the reduction is a lexicographic minimum, so the answer does not
    /// depend on the thread count.
    pub fn closest_pair_within_cell(&self) -> Option<(f64, usize, usize)> {
        let n = self.order.len();
        let limit = self.cell * self.cell;
        let (xs, ys, zs) = (&self.xs, &self.ys, &self.zs);
        let best_of = |range: std::ops::Range<usize>| {
            let mut best: Option<(f64, u32, u32)> = None;
            // Candidates farther than the best so far fail at once (a predictable branch).
            let mut bound = limit;
            for s in range {
                let (ps, is) = (self.sorted_p[s], self.order[s]);
                let c = self.coords[is as usize];
                let mut visit = |r: std::ops::Range<usize>| {
                    for k in r {
                        let (dx, dy, dz) = (xs[k] - ps.x, ys[k] - ps.y, zs[k] - ps.z);
                        let d2 = dx * dx + dy * dy + dz * dz;
                        if d2 > bound {
                            continue;
                        }
                        // The exact squared distance, as the brute-force scan computes it.
                        let d2 = (ps - self.sorted_p[k]).norm_squared();
                        if d2 > limit {
                            continue;
                        }
                        let jk = self.order[k];
                        let (a, b) = if is < jk { (is, jk) } else { (jk, is) };
                        let better = match best {
                            None => true,
                            Some((bd, ba, bb)) => d2 < bd || (d2 == bd && (a, b) < (ba, bb)),
                        };
                        if better {
                            best = Some((d2, a, b));
                            // A margin so that rounding in the fast test never hides a tie.
                            bound = d2 * (1.0 + 1e-12);
                        }
                    }
                };
                // Each unordered pair once: later agents of this cell, the next cell of this row,
                // the three cells of the next row, and the nine cells of the next layer.
                let own = self.cell_run(c);
                visit(s + 1..own.end);
                visit(self.cell_run([c[0] + 1, c[1], c[2]]));
                self.row_runs([c[0], c[1] + 1, c[2]], &mut visit);
                for y in c[1] - 1..=c[1] + 1 {
                    self.row_runs([c[0], y, c[2] + 1], &mut visit);
                }
            }
            best
        };
        let pick = |a: Option<(f64, u32, u32)>, b: Option<(f64, u32, u32)>| match (a, b) {
            (Some(x), Some(y)) => Some(if (y.0, y.1, y.2) < (x.0, x.1, x.2) { y } else { x }),
            (x, None) => x,
            (None, y) => y,
        };
        let best = if n >= PAR_MIN_AGENTS {
            let chunk = 128;
            (0..n.div_ceil(chunk))
                .into_par_iter()
                .map(|c| best_of(c * chunk..((c + 1) * chunk).min(n)))
                .reduce(|| None, pick)
        } else {
            best_of(0..n)
        };
        best.map(|(d2, i, j)| (d2.sqrt(), i as usize, j as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(n: usize, side: f64, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Vec3::new(rng.random_range(-side..side), rng.random_range(-side..side), rng.random_range(-side..side))
            })
            .collect()
    }

    #[test]
    fn neighbours_match_brute_force_in_dense_and_hashed_modes() {
        let mut grid = SpatialGrid::new();
        let mut p_far = cloud(150, 5.0, 9);
        p_far.extend(cloud(150, 5.0, 10).into_iter().map(|q| q + Vec3::new(1e4, -3e3, 7e3)));
        // A long thin swarm: too many cells for dense numbering, few rows.
        let thin: Vec<Vec3> =
            cloud(400, 1.0, 11).iter().map(|q| Vec3::new(q.x * 9000.0, q.y * 4.0, q.z * 4.0)).collect();
        let sets = [
            (cloud(300, 10.0, 0), 2.5),
            (cloud(500, 40.0, 1), 6.0),
            (cloud(50, 1.0, 2), 3.0),
            (p_far, 2.0),
            (thin, 3.0),
        ];
        for (k, (p, r)) in sets.iter().enumerate() {
            assert!(grid.build(p, *r));
            let want = [Mode::Cells, Mode::Cells, Mode::Cells, Mode::HashedRows, Mode::Rows][k];
            assert_eq!(grid.mode, want, "set {k}");
            let mut got = Vec::new();
            for i in 0..p.len() {
                grid.neighbours_within(p, i, *r, &mut got);
                let want: Vec<usize> = (0..p.len()).filter(|&j| j != i && (p[i] - p[j]).norm() <= *r).collect();
                assert_eq!(got, want, "set {k} i={i}");
            }
        }
    }

    #[test]
    fn closest_pair_matches_brute_force_and_breaks_ties_alike() {
        let brute = |p: &[Vec3]| {
            let mut best = (f64::INFINITY, 0, 0);
            for i in 0..p.len() {
                for j in i + 1..p.len() {
                    let d = (p[i] - p[j]).norm_squared();
                    if d < best.0 {
                        best = (d, i, j);
                    }
                }
            }
            (best.0.sqrt(), best.1, best.2)
        };
        let mut grid = SpatialGrid::new();
        // Points on an integer lattice: many exact ties at distance 1, in both modes and on
        // both sides of the parallel threshold.
        for side in [5usize, 14] {
            let mut p: Vec<Vec3> = (0..side * side * side)
                .map(|k| Vec3::new((k % side) as f64, ((k / side) % side) as f64, (k / (side * side)) as f64))
                .rev()
                .collect();
            p.extend(cloud(100, 20.0, 7));
            assert!(grid.build(&p, 1.5));
            assert_eq!(grid.closest_pair_within_cell(), Some(brute(&p)), "side {side}");
        }
        let thin: Vec<Vec3> = cloud(300, 1.0, 12).iter().map(|q| Vec3::new(q.x * 9000.0, q.y * 3.0, q.z)).collect();
        assert!(grid.build(&thin, 2.0));
        assert_eq!(grid.mode, Mode::Rows);
        assert_eq!(grid.closest_pair_within_cell(), Some(brute(&thin)));
        let mut far = cloud(40, 3.0, 4);
        far.push(Vec3::new(1e7, 1e7, 1e7));
        assert!(grid.build(&far, 0.7));
        assert_eq!(grid.mode, Mode::HashedRows);
        assert_eq!(grid.closest_pair_within_cell(), Some(brute(&far)));
        // Nothing within a tiny cell.
        let sparse = cloud(20, 100.0, 3);
        assert!(grid.build(&sparse, 1e-3));
        assert_eq!(grid.closest_pair_within_cell(), None);
    }

    #[test]
    fn rejects_non_finite_positions_and_survives_huge_spans() {
        let mut grid = SpatialGrid::new();
        assert!(!grid.build(&[Vec3::new(f64::NAN, 0.0, 0.0)], 1.0));
        assert!(!grid.build(&[Vec3::zeros()], 0.0));
        let p = vec![Vec3::new(-1e12, 0.0, 0.0), Vec3::new(1e12, 0.0, 0.0), Vec3::new(1e12, 0.5, 0.0)];
        assert!(grid.build(&p, 1.0));
        let mut out = Vec::new();
        grid.neighbours_within(&p, 1, 1.0, &mut out);
        assert_eq!(out, vec![2]);
        assert!(grid.build(&[], 1.0));
        assert_eq!(grid.closest_pair_within_cell(), None);
    }
}
