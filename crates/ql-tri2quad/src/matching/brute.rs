//! Exhaustive maximum-weight matching, the reference for tests.

use super::{Graph, Matching, matching_weight};
use crate::Tri2QuadError;

/// The maximum-weight matching by exhaustive search over edge subsets (branching on the lowest
/// unmatched vertex). Exponential: for graphs of at most 20 vertices.
///
/// # Errors
/// [`Tri2QuadError::Graph`] for a graph of more than 20 vertices.
pub fn brute_force_matching(graph: &Graph) -> Result<Matching, Tri2QuadError> {
    let n = graph.n_vertices();
    if n > 20 {
        return Err(Tri2QuadError::Graph(format!("brute force is for at most 20 vertices, got {n}")));
    }
    let mut adj: Vec<Vec<(usize, i64)>> = vec![Vec::new(); n];
    for &(u, v, w) in graph.edges() {
        if w > 0 {
            adj[u as usize].push((v as usize, w));
            adj[v as usize].push((u as usize, w));
        }
    }
    fn search(v: usize, used: &mut Vec<bool>, adj: &[Vec<(usize, i64)>], mate: &mut Vec<Option<u32>>) -> (i64, Vec<Option<u32>>) {
        let n = used.len();
        let Some(v) = (v..n).find(|&u| !used[u]) else { return (0, mate.clone()) };
        used[v] = true;
        // Leave v unmatched.
        let mut best = search(v + 1, used, adj, mate);
        for &(u, w) in &adj[v] {
            if used[u] {
                continue;
            }
            used[u] = true;
            mate[v] = Some(u as u32);
            mate[u] = Some(v as u32);
            let (sub, m) = search(v + 1, used, adj, mate);
            if sub + w > best.0 {
                best = (sub + w, m);
            }
            mate[v] = None;
            mate[u] = None;
            used[u] = false;
        }
        used[v] = false;
        best
    }
    let (_, mate) = search(0, &mut vec![false; n], &adj, &mut vec![None; n]);
    Ok(Matching { weight: matching_weight(graph, &mate), mate })
}
