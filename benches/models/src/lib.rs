//! The training program (`examples/train.rs`, what `cargo xtask train` runs) and the models
//! benchmark (`examples/models-bench.rs`, what `cargo xtask bench models` runs) are this
//! package's examples; this library is empty on purpose. They live apart from the criterion
//! benchmarks of `ql-benches` because they need burn and those do not.
