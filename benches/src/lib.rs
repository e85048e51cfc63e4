//! Criterion benchmarks live in `benches/`; this library is empty on purpose. The models
//! benchmark and the training program, which need burn, are the examples of `ql-model-runs`
//! (`benches/models/`).
