//! `cargo xtask`: project automation. It builds and calls the `quadlink` binary rather than
//! linking the library crates (ql-mesh aside: its PNG encoder, and reading and writing the
//! benchmarks' meshes), so it stays light to compile.
//!
//! - `cargo xtask bench info [--runs N]`: times `quadlink info` on a generated 1M-face OBJ and
//!   writes the table into `docs/BENCHMARKS.md`.
//! - `cargo xtask bench token`: anchor sequence lengths per face against MeshGPT's and
//!   QuadGPT's face serialisations, on the generator meshes and every Goldberg class T ≤ 100.
//! - `cargo xtask bench tri2quad [--sizes 20k,200k,2m]`: the Tri-to-Quad operator on a
//!   geodesic sphere and a triangulated 4:1 quad grid: phase times, quad ratio, OEP, recovery.
//! - `cargo xtask bench matching`: the exact matching on every shared graph with a known optimum.
//! - `cargo xtask bench eval [--no-python]`: CD/HD, IoU and EFR timings, beside trimesh + SciPy
//!   on the same sample sets.
//! - `cargo xtask bench assembly`: Stage III on ground-truth anchors in the paper's Table 2
//!   layout (Euclidean and oracle retrieval × ablations), and its throughput.
//! - `cargo xtask bench fit [--runs N]`: `quadlink fit` on jittered tori and artist meshes.
//! - `cargo xtask bench models [--backends flex,ndarray,wgpu] [--no-python] [--dev]`: ql-models'
//!   tiny preset, training and decoding throughput per backend (the `models-bench` example of
//!   `benches/`), beside the same model in PyTorch on CPU.
//! - `cargo xtask data artist | goldberg | primitives`: dataset folders (cleaned, filtered,
//!   de-duplicated, normalised meshes with a manifest; the reserved evaluation meshes left
//!   out). See [`data`].
//! - `cargo xtask train anchors|links --data DIR --out RUN [--preset nano|tiny|paper]`: a training
//!   run (the `train` example of `benches/`: resolved config, manifest hash, loss CSV,
//!   checkpoints, resumable) and its loss plot `RUN/loss.png`; `train export` makes the model
//!   folder `quadlink generate` reads.
//! - `cargo xtask eval --model MODEL --data DIR`: the paper's Table 1 columns on a dataset's
//!   test split, into `docs/RESULTS.md`.

mod assembly;
mod bench;
mod data;
mod fit;
mod eval;
mod evaluate;
mod models;
mod plot;
mod token;
mod train;
mod tri2quad;

use anyhow::{Result, bail};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["data", rest @ ..] => data::run(rest),
        ["train", rest @ ..] => train::run(rest),
        ["eval", rest @ ..] => evaluate::run(rest),
        ["bench", "info", rest @ ..] => bench::info(rest),
        ["bench", "token", rest @ ..] => token::run(rest),
        ["bench", "tri2quad", rest @ ..] => tri2quad::run(rest),
        ["bench", "matching", rest @ ..] => tri2quad::matching(rest),
        ["bench", "eval", rest @ ..] => eval::run(rest),
        ["bench", "assembly", rest @ ..] => assembly::run(rest),
        ["bench", "models", rest @ ..] => models::run(rest),
        ["bench", "fit", rest @ ..] => fit::run(rest),
        _ => bail!("usage: cargo xtask data artist|goldberg|primitives [options] | train anchors|links|export [options] | eval --model MODEL --data DIR [options] | bench info [--runs N] | bench token | bench tri2quad [--sizes 20k,200k,2m] | bench matching | bench eval [--no-python] | bench assembly | bench fit [--runs N] [--quadlink BIN] [--no-docs] | bench models [--backends flex,ndarray,wgpu] [--no-python] [--dev]"),
    }
}
