//! `cargo xtask`: project automation. It builds and calls the `quadlink` binary rather than
//! linking the library crates, so it stays light to compile.
//!
//! - `cargo xtask bench info [--runs N]`: times `quadlink info` on a generated 1M-face OBJ and
//!   writes the table into `docs/BENCHMARKS.md`.
//! - `cargo xtask bench token`: anchor sequence lengths per face against MeshGPT's and
//!   QuadGPT's face serialisations, on the generator meshes and every Goldberg class T ≤ 100.

mod bench;
mod token;

use anyhow::{Result, bail};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["bench", "info", rest @ ..] => bench::info(rest),
        ["bench", "token", rest @ ..] => token::run(rest),
        _ => bail!("usage: cargo xtask bench info [--runs N] | cargo xtask bench token"),
    }
}
