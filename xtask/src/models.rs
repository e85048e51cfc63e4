//! `cargo xtask bench models [--backends flex,ndarray,wgpu] [--no-python] [--dev]`: training and
//! decoding throughput of ql-models' tiny preset on each backend, beside the same architecture
//! in PyTorch on CPU (`benches/python/torch_models.py`, in its own venv), into the `models`
//! section of `docs/BENCHMARKS.md`.
//!
//! The `models-bench` example is built in release mode; `--dev` instead takes the copy that
//! `cargo test --workspace` builds (dependencies, burn included, at opt-level 2 with debug
//! assertions), which costs no second build of burn.

use std::process::Command;

use anyhow::{Context, Result, ensure};

use crate::bench::{json_number, machine, python_env, root, target_dir, update_section};

pub(crate) const USAGE: &str = "usage: cargo xtask bench models [--backends flex,ndarray,wgpu] [--no-python] [--dev]";

pub fn run(args: &[&str]) -> Result<()> {
    let mut backends = vec!["flex", "ndarray", "wgpu"];
    // As given, so that the table names the command that made it.
    let mut backends_arg: &str = "";
    let mut python = true;
    let mut dev = false;
    let mut it = args.iter();
    while let Some(&a) = it.next() {
        match a {
            "--backends" => {
                backends_arg = it.next().context("--backends LIST")?;
                backends = backends_arg.split(',').collect();
            }
            "--no-python" => python = false,
            "--dev" => dev = true,
            _ => anyhow::bail!(USAGE),
        }
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    // `cargo test --workspace --no-run` builds every example with the tests' feature set, so the
    // dev copy reuses the test build instead of resolving features anew.
    let build: &[&str] = if dev {
        &["test", "--workspace", "--no-run"]
    } else {
        &["build", "--release", "-p", "ql-model-runs", "--example", "models-bench"]
    };
    let ok = Command::new(&cargo).args(build).current_dir(root()).status()?.success();
    ensure!(ok, "building models-bench failed");
    let bin = target_dir().join(if dev { "debug" } else { "release" }).join("examples/models-bench");
    let profile = if dev { "dev profile, as `cargo test --workspace` builds it: dependencies at opt-level 2 with debug assertions, except burn-flex and gemm, which run without them" } else { "release" };
    let mut rows = Vec::new();
    for backend in backends {
        // wgpu on lavapipe takes seconds per step; two timed steps keep the run in minutes.
        let steps = if backend == "wgpu" { "2" } else { "3" };
        let (decode, uncached) = if backend == "wgpu" { ("64", "16") } else { ("512", "128") };
        println!("models-bench --backend {backend}");
        let out = Command::new(&bin)
            .args(["--backend", backend, "--train-steps", steps, "--decode-tokens", decode, "--uncached-tokens", uncached])
            .env("CUBECL_AUTOTUNE_LEVEL", "minimal")
            .output()?;
        ensure!(out.status.success(), "models-bench --backend {backend} failed: {}", String::from_utf8_lossy(&out.stderr));
        let json = String::from_utf8(out.stdout)?;
        println!("{json}");
        rows.push((format!("burn {backend}"), json));
    }
    if python {
        let py = python_env("xtask-venv-torch", &["torch", "numpy"])?;
        let script = root().join("benches/python/torch_models.py");
        let out = Command::new(py).arg(&script).arg("2").output()?;
        ensure!(out.status.success(), "torch_models.py failed: {}", String::from_utf8_lossy(&out.stderr));
        let json = String::from_utf8(out.stdout)?;
        println!("{json}");
        rows.push(("PyTorch CPU (2 threads)".to_string(), json));
    }
    let num = |json: &str, key: &str| json_number(json, key);
    let fmt = |v: Option<f64>, digits: usize| v.map_or("–".to_string(), |v| format!("{v:.digits$}"));
    let torch_tps = rows.iter().find(|(n, _)| n.starts_with("PyTorch")).and_then(|(_, j)| num(j, "train_tokens_per_s"));
    let mut table = String::from(
        "| backend | parameters | first step (s) | training s/step | training tokens/s | × PyTorch | host decoder, masked | host, all logits | host, 3,000 tokens | host on 2 threads, masked | host on 2 threads, 3,000 tokens | host, 2 sequences at once | device KV cache | no cache |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, j) in &rows {
        let tps = num(j, "train_tokens_per_s");
        let ratio = match (torch_tps, tps) {
            (Some(t), Some(b)) => format!("{:.2}", t / b),
            _ => "–".into(),
        };
        table.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {ratio} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            fmt(num(j, "params"), 0),
            fmt(num(j, "warmup_step_s"), 1),
            fmt(num(j, "train_step_s"), 2),
            fmt(tps, 0),
            fmt(num(j, "decode_host_masked_tokens_per_s"), 0),
            fmt(num(j, "decode_host_tokens_per_s"), 0),
            fmt(num(j, "decode_host_long_tokens_per_s"), 0),
            fmt(num(j, "decode_host_two_threads_masked_tokens_per_s"), 0),
            fmt(num(j, "decode_host_two_threads_long_tokens_per_s"), 0),
            fmt(num(j, "decode_host_two_sequences_tokens_per_s"), 0),
            fmt(num(j, "decode_cached_tokens_per_s"), 0),
            fmt(num(j, "decode_uncached_tokens_per_s"), 0),
        ));
    }
    let backends_flag = if backends_arg.is_empty() { String::new() } else { format!(" --backends {backends_arg}") };
    let flags = format!("{backends_flag}{}", if dev { " --dev" } else { "" });
    let body = format!(
        "Machine: {}. Command: `cargo xtask bench models{}` (the `models-bench` example, {profile}; tiny preset: 2,048 points, \
         batch 4 × 512 tokens, AdamW; decoding batch 1 with the logits on the host per token, in tokens/s over 512 tokens unless \
         said; `CUBECL_AUTOTUNE_LEVEL=minimal`). \"× PyTorch\" is how many times PyTorch's training throughput exceeds burn's. \
         Host decoder: `HostHourglass` (sampling's default; the weights read from the backend's device once), computing only \
         one axis's logits as under the grammar's mask (\"masked\") or all of them; \"3,000 tokens\": masked, over a whole \
         tiny-preset sequence; \"on 2 threads\": one sequence, each step split over two threads \
         (`HostHourglass::start_threads`, the same logits); \"2 sequences at once\": the sum of two masked runs, one per thread. \"device KV cache\": \
         `Hourglass::step` as tensor operations on the backend; \"no cache\": a full forward pass per token.\n\n{table}\n",
        machine(),
        flags,
    );
    // The release profile's table has its own section, so the two profiles' runs stand side by side.
    update_section(if dev { "models" } else { "models-release" }, &body)
}
