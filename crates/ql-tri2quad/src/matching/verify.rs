//! The optimality certificate.

use rayon::prelude::*;

use super::{Duals, Graph, Matching};
use crate::Tri2QuadError;

/// Certifies that `matching` is a maximum-weight matching of `graph` by LP duality
/// (complementary slackness on Edmonds' odd-set formulation), in O(V + E · depth):
///
/// 1. `mate` is symmetric and every matched pair is an edge;
/// 2. all duals are non-negative, and blossoms are odd sets forming a laminar family;
/// 3. every edge of positive weight is covered: `y_u + y_v + 2·Σ z(B ∋ u, v) ≥ 2w`;
/// 4. every matched edge is tight (equality, for its heaviest parallel edge);
/// 5. every unmatched vertex has dual 0;
/// 6. every blossom with positive dual is full: it holds `(|B| − 1) / 2` matched edges.
///
/// Together these prove the matching's weight equals the dual objective, an upper bound on
/// every matching.
///
/// # Errors
/// [`Tri2QuadError::NotOptimal`] naming the first violated condition.
pub fn verify_optimal(graph: &Graph, matching: &Matching, duals: &Duals) -> Result<(), Tri2QuadError> {
    let fail = |m: String| Err(Tri2QuadError::NotOptimal(m));
    let n = graph.n_vertices();
    if matching.mate.len() != n || duals.vertex.len() != n {
        return fail(format!("sizes differ: {n} vertices, {} mates, {} duals", matching.mate.len(), duals.vertex.len()));
    }
    for (u, &m) in matching.mate.iter().enumerate() {
        if let Some(v) = m
            && (v as usize >= n || matching.mate[v as usize] != Some(u as u32) || v as usize == u)
        {
            return fail(format!("mate of vertex {u} is not symmetric"));
        }
    }
    if let Some(v) = duals.vertex.iter().position(|&y| y < 0) {
        return fail(format!("vertex {v} has negative dual {}", duals.vertex[v]));
    }
    // Each vertex's chain of blossoms, outermost first (blossoms sorted by decreasing size);
    // none at all without blossoms (most mesh graphs).
    let mut order: Vec<usize> = (0..duals.blossoms.len()).collect();
    order.sort_by_key(|&b| std::cmp::Reverse(duals.blossoms[b].0.len()));
    let mut chain: Vec<Vec<u32>> = if duals.blossoms.is_empty() { Vec::new() } else { vec![Vec::new(); n] };
    for &b in &order {
        let (members, z) = &duals.blossoms[b];
        if *z < 0 {
            return fail(format!("blossom {b} has negative dual {z}"));
        }
        if members.len() % 2 == 0 || members.len() < 3 {
            return fail(format!("blossom {b} has {} vertices; blossoms are odd sets of at least 3", members.len()));
        }
        // Laminar: all members must share the same enclosing chain when this blossom is added.
        if members.iter().any(|&v| v as usize >= n) {
            return fail(format!("blossom {b} has a vertex out of range"));
        }
        let parent = chain[members[0] as usize].last().copied();
        if members.iter().any(|&v| chain[v as usize].last().copied() != parent) {
            return fail(format!("blossom {b} is not laminar with the larger blossoms"));
        }
        for &v in members {
            chain[v as usize].push(b as u32);
        }
    }
    let inside = |u: usize, v: usize| -> i64 {
        if chain.is_empty() {
            return 0;
        }
        chain[u].iter().zip(&chain[v]).take_while(|(a, b)| a == b).map(|(&b, _)| duals.blossoms[b as usize].1).sum()
    };
    let slack = |u: u32, v: u32, w: i64| duals.vertex[u as usize] + duals.vertex[v as usize] + 2 * inside(u as usize, v as usize) - 2 * w;
    // Conditions 3 and 4, the edges in parallel: per edge, -1 if it is not covered, 1 if it is
    // matched and tight; the first uncovered edge in edge order is the one reported.
    let verdict: Vec<i8> = graph
        .edges()
        .par_iter()
        .with_min_len(4096)
        .map(|&(u, v, w)| match slack(u, v, w) {
            _ if w <= 0 => 0,
            s if s < 0 => -1,
            s => i8::from(matching.mate[u as usize] == Some(v) && s == 0),
        })
        .collect();
    let mut tight_matched = vec![false; n];
    for (k, (&(u, v, w), &c)) in graph.edges().iter().zip(&verdict).enumerate() {
        if c < 0 {
            return fail(format!("edge {k} ({u}, {v}) is not covered: slack {}", slack(u, v, w)));
        }
        if c > 0 {
            tight_matched[u as usize] = true;
            tight_matched[v as usize] = true;
        }
    }
    for (u, &tight) in tight_matched.iter().enumerate() {
        match matching.mate[u] {
            Some(_) if !tight => return fail(format!("the matched edge at vertex {u} is not tight")),
            None if duals.vertex[u] != 0 => return fail(format!("unmatched vertex {u} has dual {}", duals.vertex[u])),
            _ => {}
        }
    }
    for (b, (members, z)) in duals.blossoms.iter().enumerate() {
        if *z == 0 {
            continue;
        }
        let set: std::collections::HashSet<u32> = members.iter().copied().collect();
        let matched_inside = members.iter().filter(|&&v| matching.mate[v as usize].is_some_and(|m| set.contains(&m))).count() / 2;
        if matched_inside != (members.len() - 1) / 2 {
            return fail(format!("blossom {b} with positive dual holds {matched_inside} matched edges, not {}", (members.len() - 1) / 2));
        }
    }
    Ok(())
}
