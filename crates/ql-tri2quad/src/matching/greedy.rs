//! Greedy matching: heaviest edge first.

use super::{Graph, Matching, matching_weight};

/// Matches edges in order of decreasing weight (ties by edge index), skipping edges with a
/// matched endpoint or weight ≤ 0. A ½-approximation of the maximum-weight matching, and the
/// paper's greedy ablation.
///
/// ```
/// use ql_tri2quad::matching::{Graph, greedy_matching};
/// let g = Graph::new(4, vec![(0, 1, 3), (1, 2, 5), (2, 3, 3)])?;
/// assert_eq!(greedy_matching(&g).weight, 5);
/// # Ok::<(), ql_tri2quad::Tri2QuadError>(())
/// ```
pub fn greedy_matching(graph: &Graph) -> Matching {
    let mut order: Vec<usize> = (0..graph.edges().len()).filter(|&k| graph.edges()[k].2 > 0).collect();
    order.sort_by_key(|&k| (std::cmp::Reverse(graph.edges()[k].2), k));
    let mut mate = vec![None; graph.n_vertices()];
    for k in order {
        let (u, v, _) = graph.edges()[k];
        if mate[u as usize].is_none() && mate[v as usize].is_none() {
            mate[u as usize] = Some(v);
            mate[v as usize] = Some(u);
        }
    }
    Matching { weight: matching_weight(graph, &mate), mate }
}
