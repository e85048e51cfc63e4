//! Maximum-weight matching on general graphs with integer weights.
//!
//! - [`max_weight_matching`]: exact, Edmonds' primal-dual blossom algorithm, each connected
//!   component solved on its own (in parallel); returns the matching and its dual solution.
//!   [`max_weight_matching_reference`] is the same algorithm with the textbook restart after
//!   every augmentation, the reference the tests compare it with.
//! - [`verify_optimal`]: certifies a matching optimal from its duals by complementary
//!   slackness, independently of how it was found.
//! - [`greedy_matching`]: heaviest edge first (the paper's ablation; at least half the optimum).
//! - [`brute_force_matching`]: exhaustive search, the reference for small graphs in tests.
//!
//! Weights are integers so that optimality is exact; edges of weight ≤ 0 never improve a
//! maximum-weight matching and are ignored.

mod blossom;
mod brute;
mod greedy;
mod verify;

pub use brute::brute_force_matching;
pub use greedy::greedy_matching;
pub use verify::verify_optimal;

use rayon::prelude::*;

use crate::Tri2QuadError;

/// An undirected graph with integer edge weights.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Graph {
    n_vertices: usize,
    edges: Vec<(u32, u32, i64)>,
}

impl Graph {
    /// A graph on `n_vertices` vertices.
    ///
    /// # Errors
    /// [`Tri2QuadError::Graph`] for more than 2^30 vertices or edges, an endpoint out of range,
    /// a self-loop, or a weight whose magnitude exceeds 2^52 (duals must stay exact in `i64`).
    pub fn new(n_vertices: usize, edges: Vec<(u32, u32, i64)>) -> Result<Self, Tri2QuadError> {
        if n_vertices > blossom::MAX_SIZE || edges.len() > blossom::MAX_SIZE {
            return Err(Tri2QuadError::Graph(format!(
                "{n_vertices} vertices and {} edges: the solver takes at most 2^30 of each",
                edges.len()
            )));
        }
        for (k, &(u, v, w)) in edges.iter().enumerate() {
            if u as usize >= n_vertices || v as usize >= n_vertices {
                return Err(Tri2QuadError::Graph(format!("edge {k}: ({u}, {v}) has an endpoint out of range ({n_vertices} vertices)")));
            }
            if u == v {
                return Err(Tri2QuadError::Graph(format!("edge {k}: self-loop at vertex {u}")));
            }
            if w.unsigned_abs() > 1 << 52 {
                return Err(Tri2QuadError::Graph(format!("edge {k}: weight {w} exceeds 2^52 in magnitude")));
            }
        }
        Ok(Self { n_vertices, edges })
    }

    /// Number of vertices.
    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }

    /// The edges `(u, v, weight)`.
    pub fn edges(&self) -> &[(u32, u32, i64)] {
        &self.edges
    }

    /// Parses the DIMACS-like `.edge` format of the matching test graphs: `p edge N M`, then
    /// `e U V W` lines with 1-based vertices.
    ///
    /// # Errors
    /// [`Tri2QuadError::Graph`] naming the line.
    pub fn parse_edge_format(text: &str) -> Result<Self, Tri2QuadError> {
        let err = |line: usize, m: &str| Tri2QuadError::Graph(format!("line {line}: {m}"));
        let mut n = None;
        let mut edges = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let t: Vec<&str> = line.split_whitespace().collect();
            match t.as_slice() {
                [] => {}
                ["c", ..] => {}
                ["p", "edge", nv, _] => n = Some(nv.parse::<usize>().map_err(|_| err(i + 1, "bad vertex count"))?),
                ["e", u, v, w] => {
                    let p = |s: &str| s.parse::<i64>().map_err(|_| err(i + 1, "bad number"));
                    let (u, v, w) = (p(u)?, p(v)?, p(w)?);
                    if u < 1 || v < 1 {
                        return Err(err(i + 1, "vertices are 1-based"));
                    }
                    edges.push(((u - 1) as u32, (v - 1) as u32, w));
                }
                _ => return Err(err(i + 1, "expected `p edge N M` or `e U V W`")),
            }
        }
        Self::new(n.ok_or_else(|| err(1, "no `p edge` line"))?, edges)
    }
}

/// A matching: each vertex's partner, if any.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Matching {
    /// `mate[v]` is `v`'s partner.
    pub mate: Vec<Option<u32>>,
    /// Total weight of the matched edges (with multi-edges, the heaviest between each pair).
    pub weight: i64,
}

impl Matching {
    /// The matched pairs `(u, v)` with `u < v`, in order of `u`.
    pub fn pairs(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.mate.iter().enumerate().filter_map(|(u, m)| m.filter(|&v| (u as u32) < v).map(|v| (u as u32, v)))
    }
}

/// A dual solution of the matching LP with odd-set constraints, in doubled units: for every
/// edge `(u, v, w)`, `vertex[u] + vertex[v] + 2·Σ z(B) ≥ 2w` over the blossoms `B` holding both
/// ends. [`verify_optimal`] checks it.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Duals {
    /// One value per vertex.
    pub vertex: Vec<i64>,
    /// The blossoms with their vertex sets (a laminar family of odd sets) and dual values.
    pub blossoms: Vec<(Vec<u32>, i64)>,
}

/// The exact maximum-weight matching and its duals.
///
/// Each connected component (over edges of positive weight) is solved independently by the
/// blossom algorithm, in parallel with rayon; components are merged in vertex order, so the
/// result does not depend on the number of threads.
///
/// ```
/// use ql_tri2quad::matching::{Graph, max_weight_matching, verify_optimal};
///
/// // A path a–b–c–d: the two outer edges (3 + 3) beat the middle one (5).
/// let g = Graph::new(4, vec![(0, 1, 3), (1, 2, 5), (2, 3, 3)])?;
/// let (m, duals) = max_weight_matching(&g);
/// assert_eq!(m.weight, 6);
/// assert_eq!(m.pairs().collect::<Vec<_>>(), vec![(0, 1), (2, 3)]);
/// verify_optimal(&g, &m, &duals)?;
/// # Ok::<(), ql_tri2quad::Tri2QuadError>(())
/// ```
pub fn max_weight_matching(graph: &Graph) -> (Matching, Duals) {
    solve(graph, blossom::Mode::Heap)
}

/// The same matching by the textbook stage structure (every augmentation restarts the search
/// from scratch): slower, kept as the reference the tests compare [`max_weight_matching`] with.
pub fn max_weight_matching_reference(graph: &Graph) -> (Matching, Duals) {
    solve(graph, blossom::Mode::Restart)
}

fn solve(graph: &Graph, mode: blossom::Mode) -> (Matching, Duals) {
    let n = graph.n_vertices;
    // Edges of weight ≤ 0 never improve a matching; without any, the graph's own list serves.
    let positive: std::borrow::Cow<'_, [(u32, u32, i64)]> = if graph.edges.iter().all(|e| e.2 > 0) {
        std::borrow::Cow::Borrowed(&graph.edges)
    } else {
        std::borrow::Cow::Owned(graph.edges.iter().copied().filter(|e| e.2 > 0).collect())
    };
    let components = match components(n, &positive) {
        Components::Whole => {
            // One component holding every vertex: solved in place, nothing to renumber.
            let solution = blossom::solve_on_big_stack(n, &positive, mode);
            let matching = Matching { weight: matching_weight(graph, &solution.mate), mate: solution.mate };
            return (matching, Duals { vertex: solution.dual, blossoms: solution.blossoms });
        }
        Components::Parts(parts) => parts,
    };
    let solved: Vec<(Vec<u32>, blossom::Solution)> = components
        .into_par_iter()
        .map(|c| {
            let solution = match c.vertices.len() {
                // Two vertices (every component of a triangulated quad grid): matched, each
                // with the heaviest edge's weight as its dual (in doubled units), which makes that
                // edge tight and covers the others: what the solver would return, without its
                // setup. The reference mode always runs the solver.
                2 if mode == blossom::Mode::Heap => {
                    let w = c.edges.iter().map(|e| e.2).max().unwrap_or(0);
                    blossom::Solution { mate: vec![Some(1), Some(0)], dual: vec![w, w], blossoms: Vec::new() }
                }
                n => blossom::solve_on_big_stack(n, &c.edges, mode),
            };
            (c.vertices, solution)
        })
        .collect();
    let mut mate = vec![None; n];
    let mut vertex = vec![0; n];
    let mut blossoms = Vec::new();
    for (vertices, solution) in solved {
        for (i, &v) in vertices.iter().enumerate() {
            mate[v as usize] = solution.mate[i].map(|j| vertices[j as usize]);
            vertex[v as usize] = solution.dual[i];
        }
        for (members, z) in solution.blossoms {
            blossoms.push((members.into_iter().map(|i| vertices[i as usize]).collect(), z));
        }
    }
    let matching = Matching { weight: matching_weight(graph, &mate), mate };
    (matching, Duals { vertex, blossoms })
}

/// The weight of a mate array: for each matched pair, its heaviest edge.
pub(crate) fn matching_weight(graph: &Graph, mate: &[Option<u32>]) -> i64 {
    // A matched pair is named by its smaller vertex.
    let mut best = vec![i64::MIN; mate.len()];
    for &(u, v, w) in &graph.edges {
        if mate[u as usize] == Some(v) {
            let slot = &mut best[u.min(v) as usize];
            *slot = (*slot).max(w);
        }
    }
    best.into_iter().filter(|&w| w != i64::MIN).sum()
}

/// A connected component: its vertices (ascending) and its edges in local indices.
struct Component {
    vertices: Vec<u32>,
    edges: Vec<blossom::Edge>,
}

enum Components {
    /// The graph is connected and every vertex has an edge.
    Whole,
    /// The components with at least one edge.
    Parts(Vec<Component>),
}

/// Connected components with at least one edge.
fn components(n: usize, edges: &[blossom::Edge]) -> Components {
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut v: u32) -> u32 {
        while p[v as usize] != v {
            p[v as usize] = p[p[v as usize] as usize];
            v = p[v as usize];
        }
        v
    }
    for &(u, v, _) in edges {
        let (a, b) = (find(&mut parent, u), find(&mut parent, v));
        if a != b {
            parent[a.max(b) as usize] = a.min(b);
        }
    }
    let mut has_edge = vec![false; n];
    for &(u, v, _) in edges {
        has_edge[u as usize] = true;
        has_edge[v as usize] = true;
    }
    if n > 0 && has_edge.iter().all(|&h| h) && (0..n as u32).all(|v| find(&mut parent, v) == 0) {
        return Components::Whole;
    }
    let mut id = vec![u32::MAX; n];
    let mut local = vec![0u32; n];
    let mut out: Vec<Component> = Vec::new();
    for v in 0..n as u32 {
        if !has_edge[v as usize] {
            continue;
        }
        let r = find(&mut parent, v) as usize;
        if id[r] == u32::MAX {
            id[r] = out.len() as u32;
            out.push(Component { vertices: Vec::new(), edges: Vec::new() });
        }
        let c = &mut out[id[r] as usize];
        local[v as usize] = c.vertices.len() as u32;
        c.vertices.push(v);
    }
    for &(u, v, w) in edges {
        let c = id[find(&mut parent, u) as usize] as usize;
        out[c].edges.push((local[u as usize], local[v as usize], w));
    }
    Components::Parts(out)
}
