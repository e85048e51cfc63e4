//! Writing results: never over an input, always atomically.

use std::path::Path;

use anyhow::{Context, Result, bail};
use ql_mesh::PolyMesh;

/// Fails if `output` names the same file as any of `inputs` (after resolving links).
pub fn refuse_overwrite(output: &Path, inputs: &[&Path]) -> Result<()> {
    let Ok(out) = output.canonicalize() else { return Ok(()) };
    for input in inputs {
        if input.canonicalize().is_ok_and(|i| i == out) {
            bail!("refusing to write {}: it is an input of this command", output.display());
        }
    }
    Ok(())
}

/// Writes a mesh atomically (format from the extension) and says so on stderr.
pub fn write_mesh(output: &Path, mesh: &PolyMesh) -> Result<()> {
    ql_mesh::write_mesh(output, mesh).with_context(|| format!("writing {}", output.display()))?;
    eprintln!("wrote {} ({} vertices, {} faces)", output.display(), mesh.n_vertices(), mesh.n_faces());
    Ok(())
}

/// Writes pretty JSON atomically, never over one of `inputs`.
pub fn write_json(path: &Path, value: &serde_json::Value, inputs: &[&Path]) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_text(path, &text, inputs)
}

/// Writes a text file atomically, never over one of `inputs`.
pub fn write_text(path: &Path, text: &str, inputs: &[&Path]) -> Result<()> {
    refuse_overwrite(path, inputs)?;
    ql_mesh::io::write_atomic(path, |out| std::io::Write::write_all(out, text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A spinner with a message and the time elapsed, on stderr (indicatif hides it when stderr is
/// not a terminal). Call `finish_and_clear` when the step is done.
pub fn spinner(message: &str) -> Result<indicatif::ProgressBar> {
    let bar = indicatif::ProgressBar::new_spinner().with_style(indicatif::ProgressStyle::with_template("{spinner} {msg} {elapsed}")?);
    bar.set_message(message.to_string());
    bar.enable_steady_tick(std::time::Duration::from_millis(100));
    Ok(bar)
}
