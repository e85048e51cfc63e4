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
//! - `cargo xtask bench generate [--runs N] [--quadlink BIN]`: `quadlink generate` with the
//!   shipped model, end to end, on clouds of 10k to 1M points and on meshes, with where the time
//!   goes.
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
mod eval;
mod evaluate;
mod fit;
mod generate;
mod models;
mod plot;
mod token;
mod train;
mod tri2quad;

use anyhow::{Result, bail};

/// Every command xtask runs, with its main options (`usage` gives one command's in full).
const USAGE: &str = "usage: cargo xtask data artist|goldberg|primitives [options] | train anchors|links|export|score|plot [options] | eval --model MODEL --data DIR [options] | bench info [--runs N] | bench token | bench tri2quad [--sizes 20k,200k,2m] | bench matching | bench eval [--no-python] | bench assembly | bench fit [--runs N] [--quadlink BIN] [--no-docs] | bench generate [--runs N] [--quadlink BIN] [--no-docs] | bench models [--backends flex,ndarray,wgpu] [--no-python] [--dev]
  (`cargo xtask COMMAND --help` prints a command's options)";

/// The usage text for `args` (the command line after `cargo xtask`): the named command's when
/// there is one, else the list of them all.
fn usage(args: &[&str]) -> String {
    match args {
        ["data", ..] => data::USAGE.into(),
        ["train", ..] => train::usage(),
        ["eval", ..] => evaluate::USAGE.into(),
        ["bench", "info", ..] => bench::INFO_USAGE.into(),
        ["bench", "token", ..] => token::USAGE.into(),
        ["bench", "tri2quad", ..] => tri2quad::USAGE.into(),
        ["bench", "matching", ..] => tri2quad::MATCHING_USAGE.into(),
        ["bench", "eval", ..] => eval::USAGE.into(),
        ["bench", "assembly", ..] => assembly::USAGE.into(),
        ["bench", "models", ..] => models::USAGE.into(),
        ["bench", "fit", ..] => fit::USAGE.into(),
        ["bench", "generate", ..] => generate::USAGE.into(),
        _ => USAGE.into(),
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let words: Vec<&str> = args.iter().map(String::as_str).collect();
    // `--help` anywhere (no option takes it as its value), or `help COMMAND…`: the usage on
    // stdout and success, as a user asking for it expects.
    if let ["help", rest @ ..] = words.as_slice() {
        println!("{}", usage(rest));
        return Ok(());
    }
    if words.iter().any(|w| matches!(*w, "--help" | "-h")) {
        println!("{}", usage(&words));
        return Ok(());
    }
    match words.as_slice() {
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
        ["bench", "generate", rest @ ..] => generate::run(rest),
        _ => bail!(USAGE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    /// The options a parser's `match` arms name: a `"--name"` literal followed by `=>` or `|`,
    /// or opening a `("--name", Some(value))` tuple pattern.
    fn parsed_options(source: &str) -> BTreeSet<&str> {
        let mut found = BTreeSet::new();
        for (start, _) in source.match_indices("\"--") {
            let name_end = start + 1 + source[start + 1..].find('"').expect("an unterminated literal");
            let name = &source[start + 1..name_end];
            let after = source[name_end + 1..].trim_start();
            let tuple = source[..start].ends_with('(') && after.starts_with(", Some(");
            if after.starts_with("=>") || after.starts_with('|') || tuple {
                found.insert(name);
            }
        }
        found.remove("--help");
        found
    }

    #[test]
    fn every_option_a_command_parses_is_in_its_usage() {
        let commands = [
            ("data", include_str!("data.rs"), usage(&["data"])),
            ("eval", include_str!("evaluate.rs"), usage(&["eval"])),
            ("train (the example)", include_str!("../../benches/models/examples/train.rs"), usage(&["train"])),
            ("bench tri2quad", include_str!("tri2quad.rs"), usage(&["bench", "tri2quad"])),
            ("bench models", include_str!("models.rs"), usage(&["bench", "models"])),
            // Both take `bench::TimedRuns`'s options.
            ("bench fit", include_str!("bench.rs"), usage(&["bench", "fit"])),
            ("bench generate", include_str!("bench.rs"), usage(&["bench", "generate"])),
        ];
        for (command, source, text) in &commands {
            let options = parsed_options(source);
            assert!(options.len() >= 3, "{command}: found only {options:?}; has the parser's form changed?");
            for option in options {
                let listed = text.match_indices(option).any(|(i, _)| !text[i + option.len()..].starts_with(|c: char| c.is_ascii_alphanumeric() || c == '-'));
                assert!(listed, "{command} parses `{option}`, which its usage does not list:\n{text}");
            }
        }
    }

    #[test]
    fn help_names_the_command_asked_about() {
        assert!(usage(&["train", "export", "--help"]).contains("cargo xtask train export --anchors"));
        assert!(usage(&["bench", "matching"]).starts_with("usage: cargo xtask bench matching"));
        assert!(usage(&["data", "primitives"]).contains("data primitives [--count 500]"));
        assert_eq!(usage(&["nonsense"]), USAGE);
        assert_eq!(usage(&[]), USAGE);
    }
}
