//! The exact matching against known optima, brute force, and rustworkx-core as an oracle.

use std::path::PathBuf;

use proptest::prelude::*;
use ql_tri2quad::matching::{
    Graph, brute_force_matching, greedy_matching, max_weight_matching, max_weight_matching_reference, verify_optimal,
};

fn graphs_dir() -> PathBuf {
    // The shared data sits beside the checkout (`../shared`), in CI as in development.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/matching-graphs");
    assert!(dir.is_dir(), "missing {}: the matching test graphs are part of the shared data", dir.display());
    dir
}

#[test]
fn every_test_graph_reaches_its_known_optimum() {
    let mut names: Vec<PathBuf> = std::fs::read_dir(graphs_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "edge"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 12, "expected the 12 graphs of the shared data");
    for path in names {
        let graph = Graph::parse_edge_format(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let out = std::fs::read_to_string(path.with_extension("out")).unwrap();
        let optimum: i64 = out.lines().find_map(|l| l.strip_prefix("s ")).unwrap().trim().parse().unwrap();
        let (m, duals) = max_weight_matching(&graph);
        assert_eq!(m.weight, optimum, "{}", path.display());
        verify_optimal(&graph, &m, &duals).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let greedy = greedy_matching(&graph);
        assert!(greedy.weight <= m.weight && 2 * greedy.weight >= m.weight, "{}", path.display());
    }
}

fn random_graph(max_n: usize, max_w: i64) -> impl Strategy<Value = Graph> {
    (2..=max_n).prop_flat_map(move |n| {
        proptest::collection::vec((0..n as u32, 0..n as u32, 1..=max_w), 0..3 * n)
            .prop_map(move |edges| Graph::new(n, edges.into_iter().filter(|e| e.0 != e.1).collect()).unwrap())
    })
}

/// Graphs with a few hubs joined to most vertices plus random edges, weights from a small
/// range (many ties): high-degree vertices and equal event times, the cases where the solver
/// examines single edges instead of rescanning a vertex.
fn hub_graph(max_n: usize, max_w: i64) -> impl Strategy<Value = Graph> {
    (4..=max_n).prop_flat_map(move |n| {
        let hubs = proptest::collection::vec((0..n as u32, proptest::collection::vec((0..n as u32, 1..=max_w), n / 2..n)), 1..4);
        let random = proptest::collection::vec((0..n as u32, 0..n as u32, 1..=max_w), 0..2 * n);
        (hubs, random).prop_map(move |(hubs, random)| {
            let mut edges: Vec<(u32, u32, i64)> = hubs.into_iter().flat_map(|(h, spokes)| spokes.into_iter().map(move |(v, w)| (h, v, w))).collect();
            edges.extend(random);
            Graph::new(n, edges.into_iter().filter(|e| e.0 != e.1).collect()).unwrap()
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn hub_graphs_equal_brute_force_and_reference(small in hub_graph(14, 4), large in hub_graph(70, 6)) {
        let (m, duals) = max_weight_matching(&small);
        verify_optimal(&small, &m, &duals).unwrap();
        prop_assert_eq!(m.weight, brute_force_matching(&small).unwrap().weight);
        let (m, duals) = max_weight_matching(&large);
        verify_optimal(&large, &m, &duals).unwrap();
        prop_assert_eq!(m.weight, max_weight_matching_reference(&large).0.weight);
    }

    #[test]
    fn blossom_equals_brute_force(graph in random_graph(14, 20)) {
        let (m, duals) = max_weight_matching(&graph);
        let brute = brute_force_matching(&graph).unwrap();
        prop_assert_eq!(m.weight, brute.weight);
        verify_optimal(&graph, &m, &duals).unwrap();
        let (r, reference_duals) = max_weight_matching_reference(&graph);
        prop_assert_eq!(r.weight, brute.weight);
        verify_optimal(&graph, &r, &reference_duals).unwrap();
        prop_assert!(greedy_matching(&graph).weight <= m.weight);
    }

    #[test]
    fn blossom_equals_rustworkx(graph in random_graph(80, 1000)) {
        let (m, duals) = max_weight_matching(&graph);
        verify_optimal(&graph, &m, &duals).unwrap();
        prop_assert_eq!(m.weight, max_weight_matching_reference(&graph).0.weight);
        let mut g = rustworkx_core::petgraph::graph::UnGraph::<(), i128>::new_undirected();
        let nodes: Vec<_> = (0..graph.n_vertices()).map(|_| g.add_node(())).collect();
        for &(u, v, w) in graph.edges() {
            g.add_edge(nodes[u as usize], nodes[v as usize], i128::from(w));
        }
        let pairs = rustworkx_core::max_weight_matching::max_weight_matching(
            &g, false, |e| Ok::<i128, std::convert::Infallible>(*e.weight()), true,
        ).unwrap();
        // The oracle's weight: for each pair, the heaviest parallel edge.
        let oracle: i64 = pairs.iter().map(|&(a, b)| {
            let (a, b) = (a as u32, b as u32);
            graph.edges().iter().filter(|e| (e.0 == a && e.1 == b) || (e.0 == b && e.1 == a)).map(|e| e.2).max().unwrap()
        }).sum();
        prop_assert_eq!(m.weight, oracle);
    }
}

#[test]
fn certificate_rejects_a_suboptimal_matching() {
    let g = Graph::new(4, vec![(0, 1, 3), (1, 2, 5), (2, 3, 3)]).unwrap();
    let (m, duals) = max_weight_matching(&g);
    let greedy = greedy_matching(&g);
    assert!(verify_optimal(&g, &m, &duals).is_ok());
    assert!(verify_optimal(&g, &greedy, &duals).is_err());
}

#[test]
fn odd_cycles_form_blossoms() {
    // A triangle with a pendant edge, and a pentagon: both need blossoms.
    let g = Graph::new(8, vec![(0, 1, 6), (1, 2, 6), (2, 0, 6), (2, 3, 2), (3, 4, 4), (4, 5, 4), (5, 6, 4), (6, 7, 4), (7, 3, 4)]).unwrap();
    let (m, duals) = max_weight_matching(&g);
    assert_eq!(m.weight, brute_force_matching(&g).unwrap().weight);
    verify_optimal(&g, &m, &duals).unwrap();
}

#[test]
fn certificate_names_each_violation() {
    use ql_tri2quad::Tri2QuadError;
    let g = Graph::new(8, vec![(0, 1, 6), (1, 2, 6), (2, 0, 6), (2, 3, 2), (3, 4, 4), (4, 5, 4), (5, 6, 4), (6, 7, 4), (7, 3, 4)]).unwrap();
    let (m, duals) = max_weight_matching(&g);
    verify_optimal(&g, &m, &duals).unwrap();
    let message = |m: &ql_tri2quad::matching::Matching, d: &ql_tri2quad::matching::Duals| match verify_optimal(&g, m, d) {
        Err(Tri2QuadError::NotOptimal(s)) => s,
        other => panic!("expected a violation, got {other:?}"),
    };
    // A vertex dual lowered below its edges' weights: an edge is no longer covered.
    let mut low = duals.clone();
    let v = (0..8).find(|&v| low.vertex[v] > 0).unwrap();
    low.vertex[v] = 0;
    let got = message(&m, &low);
    assert!(got.contains("not covered") || got.contains("unmatched"), "{got}");
    // Every vertex dual raised: matched edges are no longer tight.
    let mut high = duals.clone();
    high.vertex.iter_mut().for_each(|y| *y += 2);
    assert!(message(&m, &high).contains("not tight"), "{}", message(&m, &high));
    // A negative dual, a negative blossom dual and an even blossom.
    let mut negative = duals.clone();
    negative.vertex[0] = -1;
    assert!(message(&m, &negative).contains("negative dual"));
    let mut blossoms = duals.clone();
    blossoms.blossoms.push((vec![0, 1, 2], -2));
    assert!(message(&m, &blossoms).contains("negative dual"));
    let mut even = duals.clone();
    even.blossoms.push((vec![0, 1], 0));
    assert!(message(&m, &even).contains("odd sets"));
    // Two overlapping blossoms are not laminar.
    let mut crossing = duals.clone();
    crossing.blossoms.extend([(vec![3, 4, 5, 6, 7], 0), (vec![2, 3, 4], 0)]);
    assert!(message(&m, &crossing).contains("laminar"), "{}", message(&m, &crossing));
    // A broken mate array.
    let mut one_sided = m.clone();
    let (u, _) = one_sided.pairs().next().unwrap();
    one_sided.mate[u as usize] = None;
    assert!(message(&one_sided, &duals).contains("not symmetric"));
}
