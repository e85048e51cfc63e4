//! Solves maximum-weight matching graphs in the `.edge` format (`p edge N M`, then `e U V W`
//! lines, 1-based; `quadlink tri2quad --dump-graph` writes it) and prints, per graph, the
//! matching weight, the certificate's verdict and the best solve time over `--runs` runs.
//!
//! ```text
//! cargo run --release -p ql-tri2quad --example solve_graph -- [--runs N] [--reference] GRAPH.edge...
//! ```

use std::time::Instant;

use ql_tri2quad::matching::{Graph, max_weight_matching, max_weight_matching_reference, verify_optimal};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut runs = 1;
    let mut reference = false;
    let mut paths = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--runs" => runs = args.next().ok_or("--runs needs a value")?.parse()?,
            "--reference" => reference = true,
            _ => paths.push(a),
        }
    }
    if paths.is_empty() {
        return Err("usage: solve_graph [--runs N] [--reference] GRAPH.edge...".into());
    }
    for path in paths {
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?;
        let graph = Graph::parse_edge_format(&text).map_err(|e| format!("{path}: {e}"))?;
        let mut best = f64::INFINITY;
        let mut result = None;
        for _ in 0..runs.max(1) {
            let t = Instant::now();
            let solved = if reference { max_weight_matching_reference(&graph) } else { max_weight_matching(&graph) };
            best = best.min(t.elapsed().as_secs_f64());
            result = Some(solved);
        }
        let (matching, duals) = result.expect("at least one run");
        let t = Instant::now();
        let certified = verify_optimal(&graph, &matching, &duals);
        let verify = t.elapsed().as_secs_f64();
        println!(
            "{path}: {} vertices, {} edges, weight {}, certified {}, solve {best:.3} s (best of {runs}), certificate {verify:.3} s",
            graph.n_vertices(),
            graph.edges().len(),
            matching.weight,
            certified.is_ok(),
        );
    }
    Ok(())
}
