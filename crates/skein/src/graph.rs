//! Directed weighted communication graphs and their Laplacians (model §3, paper §2.1, Lemma 1).
//!
//! Convention: weight `a_ij > 0` means agent *i receives from* agent *j* (edge j → i).
//! The in-degree is d_i = Σ_j a_ij and the Laplacian is L = D − A, so L·1 = 0.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Errors in building a topology (caller mistakes, not outcomes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    /// An edge names an agent outside `0..n`.
    #[error("edge {from}->{to}: agent index out of range (the topology has {n} agents)")]
    AgentOutOfRange { from: usize, to: usize, n: usize },
    /// An edge from an agent to itself.
    #[error("edge {agent}->{agent} is a self-loop, which a Laplacian cannot represent")]
    SelfLoop { agent: usize },
    /// A weight that is negative, zero, NaN or infinite.
    #[error("edge {from}->{to}: weight {weight} must be finite and > 0")]
    BadWeight { from: usize, to: usize, weight: f64 },
    /// A topology needs at least one agent.
    #[error("a topology needs at least one agent")]
    Empty,
}

/// One directed edge j → i with weight a_ij (0-based agent indices).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// Sender j (0-based).
    pub from: usize,
    /// Receiver i (0-based).
    pub to: usize,
    /// Weight a_ij > 0 (dimensionless).
    pub weight: f64,
}

/// A communication topology G_h: a directed weighted graph on `n` agents.
///
/// Stored as in-neighbour lists, which is what the protocol (model §5) needs per step.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    name: String,
    n: usize,
    /// `in_neighbours[i]` = list of (j, a_ij): agents that i receives from.
    in_neighbours: Vec<Vec<(usize, f64)>>,
}

impl Topology {
    /// Builds a topology from edges j → i. Parallel edges are summed.
    pub fn from_edges(name: impl Into<String>, n: usize, edges: &[Edge]) -> Result<Self, GraphError> {
        if n == 0 {
            return Err(GraphError::Empty);
        }
        let mut in_neighbours: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for e in edges {
            if e.from >= n || e.to >= n {
                return Err(GraphError::AgentOutOfRange { from: e.from, to: e.to, n });
            }
            if e.from == e.to {
                return Err(GraphError::SelfLoop { agent: e.from });
            }
            if !(e.weight.is_finite() && e.weight > 0.0) {
                return Err(GraphError::BadWeight { from: e.from, to: e.to, weight: e.weight });
            }
            let list = &mut in_neighbours[e.to];
            match list.iter_mut().find(|(j, _)| *j == e.from) {
                Some((_, w)) => *w += e.weight,
                None => list.push((e.from, e.weight)),
            }
        }
        for list in &mut in_neighbours {
            list.sort_by_key(|(j, _)| *j);
        }
        Ok(Self { name: name.into(), n, in_neighbours })
    }

    /// Directed ring 0 → 1 → … → n−1 → 0, unit weights.
    pub fn ring(name: impl Into<String>, n: usize) -> Result<Self, GraphError> {
        let edges: Vec<Edge> = (0..n).map(|j| Edge { from: j, to: (j + 1) % n, weight: 1.0 }).collect();
        if n == 1 {
            return Self::from_edges(name, n, &[]);
        }
        Self::from_edges(name, n, &edges)
    }

    /// Star with `centre` sending to every other agent, unit weights.
    pub fn star(name: impl Into<String>, n: usize, centre: usize) -> Result<Self, GraphError> {
        let edges: Vec<Edge> =
            (0..n).filter(|&i| i != centre).map(|i| Edge { from: centre, to: i, weight: 1.0 }).collect();
        if centre >= n {
            return Err(GraphError::AgentOutOfRange { from: centre, to: centre, n });
        }
        Self::from_edges(name, n, &edges)
    }

    /// Complete digraph, unit weights on every ordered pair.
    pub fn complete(name: impl Into<String>, n: usize) -> Result<Self, GraphError> {
        let mut edges = Vec::new();
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    edges.push(Edge { from: j, to: i, weight: 1.0 });
                }
            }
        }
        Self::from_edges(name, n, &edges)
    }

    /// Directed path 0 → 1 → … → n−1, unit weights.
    pub fn line(name: impl Into<String>, n: usize) -> Result<Self, GraphError> {
        let edges: Vec<Edge> = (1..n).map(|i| Edge { from: i - 1, to: i, weight: 1.0 }).collect();
        Self::from_edges(name, n, &edges)
    }

    /// The topology's name (e.g. "G1").
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of agents N.
    pub fn agents(&self) -> usize {
        self.n
    }

    /// In-neighbours of agent `i` with weights: (j, a_ij).
    pub fn in_neighbours(&self, i: usize) -> &[(usize, f64)] {
        &self.in_neighbours[i]
    }

    /// All edges j → i, ordered by receiver then sender.
    pub fn edges(&self) -> Vec<Edge> {
        let mut out = Vec::new();
        for (i, list) in self.in_neighbours.iter().enumerate() {
            for &(j, w) in list {
                out.push(Edge { from: j, to: i, weight: w });
            }
        }
        out
    }

    /// Weighted adjacency matrix A with A[(i, j)] = a_ij.
    pub fn adjacency(&self) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(self.n, self.n);
        for (i, list) in self.in_neighbours.iter().enumerate() {
            for &(j, w) in list {
                a[(i, j)] = w;
            }
        }
        a
    }

    /// Laplacian L = D − A (model §3), with D the diagonal of in-degrees.
    pub fn laplacian(&self) -> DMatrix<f64> {
        let mut l = -self.adjacency();
        for i in 0..self.n {
            l[(i, i)] = self.in_neighbours[i].iter().map(|(_, w)| w).sum();
        }
        l
    }

    /// Roots of directed spanning trees: agents from which every agent is reachable
    /// along edge directions (j → i), ascending. Empty when the graph has no spanning tree.
    ///
    /// O(N + E): a depth-first pass finds a node of a source strongly connected component
    /// (the last one to finish); the graph has a spanning tree iff that node reaches everyone,
    /// and then the roots are exactly the nodes that reach it back.
    pub fn spanning_tree_roots(&self) -> Vec<usize> {
        let n = self.n;
        let mut out: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, list) in self.in_neighbours.iter().enumerate() {
            for &(j, _) in list {
                out[j].push(i);
            }
        }
        // Iterative DFS over all nodes; the last node to finish lies in a source component.
        let mut visited = vec![false; n];
        let mut last_finished = 0;
        let mut stack: Vec<(usize, usize)> = Vec::new();
        for s in 0..n {
            if visited[s] {
                continue;
            }
            visited[s] = true;
            stack.push((s, 0));
            while let Some(top) = stack.last_mut() {
                let (k, next) = *top;
                if let Some(&m) = out[k].get(next) {
                    top.1 += 1;
                    if !visited[m] {
                        visited[m] = true;
                        stack.push((m, 0));
                    }
                } else {
                    stack.pop();
                    last_finished = k;
                }
            }
        }
        let reach = |adj: &dyn Fn(usize) -> Vec<usize>, from: usize| {
            let mut seen = vec![false; n];
            let mut queue = vec![from];
            seen[from] = true;
            while let Some(k) = queue.pop() {
                for m in adj(k) {
                    if !seen[m] {
                        seen[m] = true;
                        queue.push(m);
                    }
                }
            }
            seen
        };
        let forward = reach(&|k| out[k].clone(), last_finished);
        if !forward.iter().all(|&s| s) {
            return Vec::new();
        }
        let backward = reach(&|k| self.in_neighbours[k].iter().map(|&(j, _)| j).collect(), last_finished);
        (0..n).filter(|&k| backward[k]).collect()
    }

    /// Whether G has a directed spanning tree (Lemma 1: then 0 is a simple eigenvalue of L).
    pub fn has_spanning_tree(&self) -> bool {
        !self.spanning_tree_roots().is_empty()
    }

    /// Agents that some spanning-tree root cannot reach, for messages: when the graph has no
    /// spanning tree, the agents that agent `from` (0-based) does not reach.
    pub fn unreached_from(&self, from: usize) -> Vec<usize> {
        let mut out: Vec<Vec<usize>> = vec![Vec::new(); self.n];
        for (i, list) in self.in_neighbours.iter().enumerate() {
            for &(j, _) in list {
                out[j].push(i);
            }
        }
        let mut seen = vec![false; self.n];
        let mut queue = vec![from];
        seen[from] = true;
        while let Some(k) = queue.pop() {
            for &m in &out[k] {
                if !seen[m] {
                    seen[m] = true;
                    queue.push(m);
                }
            }
        }
        (0..self.n).filter(|&k| !seen[k]).collect()
    }

    /// Number of edges (after merging parallel ones).
    pub fn edge_count(&self) -> usize {
        self.in_neighbours.iter().map(|l| l.len()).sum()
    }
}

/// Generators of topologies from positions or a seed.
impl Topology {
    /// Every agent receives from its `k` nearest other agents at `positions` (ties broken by
    /// the lower index), weight `weight`. With `mutual`, each such edge is added both ways.
    /// O(N² log N): meant for the initial positions of a scenario.
    pub fn k_nearest(
        name: impl Into<String>,
        positions: &[crate::Vec3],
        k: usize,
        weight: f64,
        mutual: bool,
    ) -> Result<Self, GraphError> {
        let n = positions.len();
        if n == 0 {
            return Err(GraphError::Empty);
        }
        let mut edges = Vec::with_capacity(n * k * if mutual { 2 } else { 1 });
        let mut others: Vec<(f64, usize)> = Vec::with_capacity(n);
        for i in 0..n {
            others.clear();
            others.extend((0..n).filter(|&j| j != i).map(|j| ((positions[i] - positions[j]).norm_squared(), j)));
            let take = k.min(others.len());
            if take == 0 {
                continue;
            }
            others.select_nth_unstable_by(take - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(_, j) in &others[..take] {
                edges.push(Edge { from: j, to: i, weight });
                if mutual {
                    edges.push(Edge { from: i, to: j, weight });
                }
            }
        }
        // `mutual` may add an edge twice; keep one copy so the weight stays `weight`.
        edges.sort_by_key(|e| (e.to, e.from));
        edges.dedup_by_key(|e| (e.to, e.from));
        Self::from_edges(name, n, &edges)
    }

    /// A seeded random digraph that always has a spanning tree rooted at `root`: a uniformly
    /// shuffled order of the agents starting at `root`, each later agent receiving from a random
    /// earlier one (the tree), plus every other ordered pair with probability `extra` (0..=1).
    /// Weights are uniform in [`weight_min`, `weight_max`]. Runs in O(N + E) time.
    #[allow(clippy::too_many_arguments)]
    pub fn random_spanning(
        name: impl Into<String>,
        n: usize,
        root: usize,
        extra: f64,
        weight_min: f64,
        weight_max: f64,
        seed: u64,
    ) -> Result<Self, GraphError> {
        use rand::{Rng, SeedableRng};
        if n == 0 {
            return Err(GraphError::Empty);
        }
        if root >= n {
            return Err(GraphError::AgentOutOfRange { from: root, to: root, n });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let weight = |rng: &mut rand_chacha::ChaCha8Rng| {
            if weight_max > weight_min {
                rng.random_range(weight_min..=weight_max)
            } else {
                weight_min
            }
        };
        let mut order: Vec<usize> = (0..n).filter(|&i| i != root).collect();
        for k in (1..order.len()).rev() {
            order.swap(k, rng.random_range(0..=k));
        }
        order.insert(0, root);
        let mut edges = Vec::new();
        for k in 1..n {
            let parent = order[rng.random_range(0..k)];
            edges.push(Edge { from: parent, to: order[k], weight: weight(&mut rng) });
        }
        let extra = if extra.is_finite() { extra.clamp(0.0, 1.0) } else { 0.0 };
        if extra > 0.0 && n > 1 {
            // Walk the N(N−1) ordered pairs with geometric skips: O(number of extra edges).
            let pairs = (n as u64) * (n as u64 - 1);
            let mut idx: u64 = 0;
            loop {
                if extra < 1.0 {
                    let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
                    let skip = (u.ln() / (1.0 - extra).ln()).floor();
                    if !skip.is_finite() || skip >= pairs as f64 {
                        break;
                    }
                    idx += skip as u64;
                }
                if idx >= pairs {
                    break;
                }
                let (to, mut from) = ((idx / (n as u64 - 1)) as usize, (idx % (n as u64 - 1)) as usize);
                if from >= to {
                    from += 1;
                }
                edges.push(Edge { from, to, weight: weight(&mut rng) });
                idx += 1;
            }
        }
        // A tree edge drawn again as an extra edge would be summed: keep the first.
        let mut seen = std::collections::HashSet::with_capacity(edges.len());
        edges.retain(|e| seen.insert((e.from, e.to)));
        Self::from_edges(name, n, &edges)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(from: usize, to: usize) -> Edge {
        Edge { from, to, weight: 1.0 }
    }

    #[test]
    fn laplacian_of_paper_tree_matches_hand_computation() {
        // G1 of model §8 (0-based): 0→1, 0→2, 1→3, 2→4.
        let g = Topology::from_edges("G1", 5, &[e(0, 1), e(0, 2), e(1, 3), e(2, 4)]).unwrap();
        let l = g.laplacian();
        #[rustfmt::skip]
        let expected = DMatrix::from_row_slice(5, 5, &[
             0.0,  0.0,  0.0, 0.0, 0.0,
            -1.0,  1.0,  0.0, 0.0, 0.0,
            -1.0,  0.0,  1.0, 0.0, 0.0,
             0.0, -1.0,  0.0, 1.0, 0.0,
             0.0,  0.0, -1.0, 0.0, 1.0,
        ]);
        assert_eq!(l, expected);
        assert_eq!(g.spanning_tree_roots(), vec![0]);
    }

    #[test]
    fn weighted_laplacian_rows_sum_to_zero() {
        let g = Topology::from_edges(
            "w",
            4,
            &[
                Edge { from: 1, to: 0, weight: 2.5 },
                Edge { from: 2, to: 0, weight: 0.5 },
                Edge { from: 3, to: 2, weight: 1.5 },
                Edge { from: 0, to: 3, weight: 4.0 },
            ],
        )
        .unwrap();
        let l = g.laplacian();
        assert_eq!(l[(0, 0)], 3.0);
        assert_eq!(l[(0, 1)], -2.5);
        for i in 0..4 {
            let s: f64 = (0..4).map(|j| l[(i, j)]).sum();
            assert!(s.abs() < 1e-15);
        }
    }

    #[test]
    fn spanning_tree_detection() {
        // Two disjoint receivers of nobody: no spanning tree.
        let g = Topology::from_edges("split", 4, &[e(0, 1), e(2, 3)]).unwrap();
        assert!(!g.has_spanning_tree());
        // Ring: every node is a root.
        assert_eq!(Topology::ring("r", 5).unwrap().spanning_tree_roots(), vec![0, 1, 2, 3, 4]);
        // Star from 2: only 2.
        assert_eq!(Topology::star("s", 4, 2).unwrap().spanning_tree_roots(), vec![2]);
        // Reversed star (everyone sends to 0): no root unless n = 2.
        let inward = Topology::from_edges("in", 3, &[e(1, 0), e(2, 0)]).unwrap();
        assert!(!inward.has_spanning_tree());
        // A path has its head as the only root.
        assert_eq!(Topology::line("l", 4).unwrap().spanning_tree_roots(), vec![0]);
        // Two strongly connected components, one feeding the other.
        let g = Topology::from_edges("scc", 4, &[e(0, 1), e(1, 0), e(1, 2), e(2, 3), e(3, 2)]).unwrap();
        assert_eq!(g.spanning_tree_roots(), vec![0, 1]);
    }

    #[test]
    fn bad_edges_are_rejected() {
        assert_eq!(Topology::from_edges("x", 3, &[e(0, 3)]), Err(GraphError::AgentOutOfRange { from: 0, to: 3, n: 3 }));
        assert_eq!(Topology::from_edges("x", 3, &[e(1, 1)]), Err(GraphError::SelfLoop { agent: 1 }));
        assert!(matches!(
            Topology::from_edges("x", 3, &[Edge { from: 0, to: 1, weight: f64::NAN }]),
            Err(GraphError::BadWeight { .. })
        ));
        assert!(matches!(
            Topology::from_edges("x", 3, &[Edge { from: 0, to: 1, weight: -1.0 }]),
            Err(GraphError::BadWeight { .. })
        ));
        assert_eq!(Topology::from_edges("x", 0, &[]), Err(GraphError::Empty));
    }

    /// The linear-time spanning-tree search agrees with brute force (BFS from every node) on
    /// seeded random sparse digraphs.
    #[test]
    fn spanning_tree_roots_match_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..300 {
            let n = rng.random_range(1..9);
            let m = rng.random_range(0..2 * n);
            let edges: Vec<Edge> = (0..m)
                .map(|_| (rng.random_range(0..n), rng.random_range(0..n)))
                .filter(|(a, b)| a != b)
                .map(|(a, b)| e(a, b))
                .collect();
            let g = Topology::from_edges("r", n, &edges).unwrap();
            let brute: Vec<usize> = (0..n).filter(|&r| g.unreached_from(r).is_empty()).collect();
            assert_eq!(g.spanning_tree_roots(), brute, "{edges:?}");
        }
    }

    #[test]
    fn k_nearest_links_closest_agents() {
        use crate::Vec3;
        let p: Vec<Vec3> = [0.0, 1.0, 3.0, 7.0].iter().map(|&x| Vec3::new(x, 0.0, 0.0)).collect();
        let g = Topology::k_nearest("k", &p, 1, 2.0, false).unwrap();
        assert_eq!(g.in_neighbours(0), &[(1, 2.0)]);
        assert_eq!(g.in_neighbours(1), &[(0, 2.0)]);
        assert_eq!(g.in_neighbours(2), &[(1, 2.0)]);
        assert_eq!(g.in_neighbours(3), &[(2, 2.0)]);
        assert!(g.has_spanning_tree());
        let m = Topology::k_nearest("m", &p, 1, 1.0, true).unwrap();
        assert_eq!(m.in_neighbours(2), &[(1, 1.0), (3, 1.0)]);
        // Two far-apart clusters: no spanning tree with k = 1.
        let far: Vec<Vec3> = [0.0, 1.0, 100.0, 101.0].iter().map(|&x| Vec3::new(x, 0.0, 0.0)).collect();
        assert!(!Topology::k_nearest("f", &far, 1, 1.0, false).unwrap().has_spanning_tree());
    }

    #[test]
    fn random_spanning_is_seeded_and_rooted() {
        for seed in 0..50 {
            let g = Topology::random_spanning("r", 12, 3, 0.1, 0.5, 2.0, seed).unwrap();
            assert!(g.spanning_tree_roots().contains(&3), "seed {seed}");
            assert!(g.edges().iter().all(|e| (0.5..=2.0).contains(&e.weight)));
            assert_eq!(g, Topology::random_spanning("r", 12, 3, 0.1, 0.5, 2.0, seed).unwrap());
        }
        let tree = Topology::random_spanning("t", 30, 0, 0.0, 1.0, 1.0, 4).unwrap();
        assert_eq!(tree.edge_count(), 29);
        let full = Topology::random_spanning("c", 6, 0, 1.0, 1.0, 1.0, 4).unwrap();
        assert_eq!(full.edge_count(), 30);
        // Large and sparse stays fast (O(N + E)).
        let big = Topology::random_spanning("b", 100_000, 0, 1e-5, 1.0, 1.0, 1).unwrap();
        assert!(big.has_spanning_tree() && big.edge_count() < 300_000);
    }
}
