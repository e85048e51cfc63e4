//! `cargo xtask train anchors|links --data DIR --out RUN [--preset nano|tiny|paper] [--release] [options]`:
//! runs the `train` example of `benches/` (see its docs for the run folder and the options,
//! which are passed on), then plots `RUN/loss.csv` into `RUN/loss.png`.
//! `cargo xtask train export --anchors RUN_A --links RUN_L --out MODEL [--full]` writes the
//! model folder `quadlink generate --model` reads (half-precision weights unless `--full`; a
//! stage may also come from another model folder, `--links models/nano/links`);
//! `cargo xtask train plot RUN` redraws a run's `loss.png` from its `loss.csv`;
//! `cargo xtask train score --run RUN --data DIR [--split train|test] [--greedy | --mismatched]` reports a
//! Stage I checkpoint's teacher-forced loss per mesh (and how far greedy decoding follows it).
//!
//! By default the example is the copy `cargo test --workspace --no-run` builds (dependencies
//! at opt-level 2, the test build's features), so training costs no second build of burn;
//! `--release` builds it in release mode instead.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail, ensure};

use crate::bench::{root, target_dir};
use crate::plot::log_plot;

/// The forms `cargo xtask train` takes: the `train` example's own (one text for both, so they
/// cannot drift), with `cargo xtask` before each, `--release` and the plot.
pub(crate) fn usage() -> String {
    let example = include_str!("../../benches/models/examples/train-usage.txt");
    let forms = example.replace("usage: train ", "usage: cargo xtask train ").replace("       train ", "       cargo xtask train ");
    format!("{}       cargo xtask train plot RUN\n  --release: build and run the example in the release profile (else the dev build `cargo test --workspace` makes)", forms)
}

pub fn run(args: &[&str]) -> Result<()> {
    if let ["plot", run] = args {
        // The loss plot alone, e.g. for a run that was stopped before its end.
        let run = Path::new(run);
        plot_loss(&run.join("loss.csv"), &run.join("loss.png"))?;
        println!("wrote {}", run.join("loss.png").display());
        return Ok(());
    }
    let release = args.contains(&"--release");
    let pass: Vec<&str> = args.iter().copied().filter(|a| *a != "--release").collect();
    // `export` and `score` write no run folder, so there is no loss curve to plot.
    let no_run_folder = matches!(pass.first(), Some(&"export" | &"score"));
    let out = pass.windows(2).find(|w| w[0] == "--out").map(|w| PathBuf::from(w[1]));
    let out = match out {
        Some(out) => out,
        None if no_run_folder => PathBuf::new(),
        None => bail!("{}", usage()),
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let build: &[&str] = if release { &["build", "--release", "-p", "ql-model-runs", "--example", "train"] } else { &["test", "--workspace", "--no-run"] };
    let ok = Command::new(&cargo).args(build).current_dir(root()).status()?.success();
    ensure!(ok, "building the train example failed");
    let bin = target_dir().join(if release { "release" } else { "debug" }).join("examples/train");
    let status = Command::new(&bin).args(&pass).env("CUBECL_AUTOTUNE_LEVEL", "minimal").status().with_context(|| format!("running {}", bin.display()))?;
    ensure!(status.success(), "training failed ({status})");
    if no_run_folder {
        return Ok(());
    }
    plot_loss(&out.join("loss.csv"), &out.join("loss.png"))?;
    println!("wrote {}", out.join("loss.png").display());
    Ok(())
}

/// Reads `step,loss,…` rows and plots the loss per step (thin) and its 50-step running mean.
pub(crate) fn plot_loss(csv: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let mut f = line.split(',');
        let parse = |v: Option<&str>| v.and_then(|v| v.parse::<f64>().ok()).with_context(|| format!("{}:{}: bad row `{line}`", csv.display(), i + 1));
        points.push((parse(f.next())?, parse(f.next())?));
    }
    ensure!(!points.is_empty(), "{}: no steps", csv.display());
    let window = 50.min(points.len());
    let mean: Vec<(f64, f64)> = (window - 1..points.len()).map(|i| (points[i].0, points[i + 1 - window..=i].iter().map(|p| p.1).sum::<f64>() / window as f64)).collect();
    log_plot(&[(&points, [170, 190, 230]), (&mean, [20, 60, 160])], 800, 450, png)
}
