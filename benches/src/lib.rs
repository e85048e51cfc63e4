//! Criterion benchmarks live in `benches/`, the models benchmark in `examples/`; this
//! library is empty on purpose.
