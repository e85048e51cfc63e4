//! Writing results atomically.

use std::path::Path;

use anyhow::{Context, Result};
use ql_mesh::PolyMesh;

/// Writes a mesh atomically (format from the extension) and says so on stderr.
pub fn write_mesh(output: &Path, mesh: &PolyMesh) -> Result<()> {
    ql_mesh::write_mesh(output, mesh).with_context(|| format!("writing {}", output.display()))?;
    eprintln!("wrote {} ({} vertices, {} faces)", output.display(), mesh.n_vertices(), mesh.n_faces());
    Ok(())
}
