//! Directed weighted communication graphs and their Laplacians (SPEC §2, paper §2.1, Lemma 1).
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
/// Stored as in-neighbour lists, which is what the protocol (SPEC §4) needs per step.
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

    /// Laplacian L = D − A (SPEC §2), with D the diagonal of in-degrees.
    pub fn laplacian(&self) -> DMatrix<f64> {
        let mut l = -self.adjacency();
        for i in 0..self.n {
            l[(i, i)] = self.in_neighbours[i].iter().map(|(_, w)| w).sum();
        }
        l
    }

    /// Roots of directed spanning trees: agents from which every agent is reachable
    /// along edge directions (j → i). Empty when the graph has no spanning tree.
    pub fn spanning_tree_roots(&self) -> Vec<usize> {
        // Out-neighbour lists, then a BFS from each candidate: O(N·(N+E)), fine for the
        // sizes a stability analysis handles.
        let mut out: Vec<Vec<usize>> = vec![Vec::new(); self.n];
        for (i, list) in self.in_neighbours.iter().enumerate() {
            for &(j, _) in list {
                out[j].push(i);
            }
        }
        let mut roots = Vec::new();
        let mut seen = vec![false; self.n];
        let mut queue = Vec::with_capacity(self.n);
        for r in 0..self.n {
            seen.iter_mut().for_each(|s| *s = false);
            queue.clear();
            queue.push(r);
            seen[r] = true;
            let mut count = 1;
            while let Some(k) = queue.pop() {
                for &m in &out[k] {
                    if !seen[m] {
                        seen[m] = true;
                        count += 1;
                        queue.push(m);
                    }
                }
            }
            if count == self.n {
                roots.push(r);
            }
        }
        roots
    }

    /// Whether G has a directed spanning tree (Lemma 1: then 0 is a simple eigenvalue of L).
    pub fn has_spanning_tree(&self) -> bool {
        !self.spanning_tree_roots().is_empty()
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
        // G1 of SPEC §7 (0-based): 0→1, 0→2, 1→3, 2→4.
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
}
