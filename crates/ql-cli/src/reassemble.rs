//! `quadlink reassemble`: a mesh's own anchors (vertices and face centroids) assembled again
//! by Stage III, with how much of the original came back — the paper's ablation protocol.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ql_assembly::{AssemblyConfig, AssemblyInput, NoFace, Retrieval, assemble, oracle_embedding};
use ql_mesh::{PolyMesh, normalize, read_mesh, vertex_centroid};
use serde_json::json;

use crate::output::{refuse_overwrite, write_json, write_mesh};

/// Arguments of `quadlink reassemble`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The mesh whose anchors are reassembled.
    mesh: PathBuf,
    /// Output mesh (same vertices as the input).
    #[arg(short, long)]
    output: PathBuf,
    /// Retrieval space: the positions, or an oracle embedding that encodes face membership.
    #[arg(long, value_enum, default_value_t = Space::Euclidean)]
    retrieval: Space,
    /// Skip the geometric verification (the paper's "w/o geometry").
    #[arg(long)]
    no_geometry: bool,
    /// Skip the centroid tolerance (the paper's "w/o centroid").
    #[arg(long)]
    no_centroid: bool,
    /// Refuse a face that overlaps an admitted one (not in the paper;
    /// `ql_assembly::AssemblyConfig::refuse_overlaps`), as `generate` does where the model's
    /// `decoding.json` says so.
    #[arg(long)]
    refuse_overlaps: bool,
    /// Arities in the order tried, e.g. `4,3` (default) or `6,5` (Goldberg).
    #[arg(long, value_delimiter = ',', default_values_t = [4, 3])]
    arities: Vec<usize>,
    /// Vertices retrieved per centroid.
    #[arg(long, default_value_t = 20)]
    top_k: usize,
    /// Largest candidate pool.
    #[arg(long, default_value_t = 20)]
    pool_max: usize,
    /// Dimension of the oracle embedding.
    #[arg(long, default_value_t = 64)]
    dim: usize,
    /// Seed of the oracle embedding (and of the surface sample the learned link model sees).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model folder for `--retrieval model` (its `links/` checkpoint embeds the anchors);
    /// default: `$QUADLINK_MODEL`, else the model compiled into this binary (`models/nano`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The `--retrieval` choices.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Space {
    /// Positions (k-d tree).
    Euclidean,
    /// Oracle membership embedding (blocked brute force).
    Oracle,
    /// The learned Stage II link embedding of a trained model (`--model`; the paper's latent
    /// retrieval).
    #[cfg(feature = "models")]
    Model,
}

fn sorted_sets(mesh: &PolyMesh) -> HashSet<Vec<u32>> {
    mesh.faces()
        .map(|f| {
            let mut s = f.to_vec();
            s.sort_unstable();
            s
        })
        .collect()
}

pub fn run(a: &Args) -> Result<()> {
    refuse_overwrite(&a.output, &[&a.mesh])?;
    if let Some(j) = &a.json {
        refuse_overwrite(j, &[&a.mesh])?;
    }
    let config = AssemblyConfig {
        top_k: a.top_k,
        pool_max: a.pool_max,
        arities: a.arities.clone(),
        geometry: !a.no_geometry,
        centroid: !a.no_centroid,
        refuse_overlaps: a.refuse_overlaps,
        ..Default::default()
    };
    let original = read_mesh(&a.mesh)?;
    let (mesh, _) = normalize(&original).with_context(|| format!("normalising {}", a.mesh.display()))?;
    let centroids: Vec<_> = (0..mesh.n_faces()).map(|f| vertex_centroid(&mesh.face_positions(f))).collect();
    let (ev, ec, dim) = match a.retrieval {
        Space::Oracle => {
            let (v, c) = oracle_embedding(&mesh, a.dim, a.seed);
            (v, c, a.dim.max(4))
        }
        Space::Euclidean => (Vec::new(), Vec::new(), 0),
        #[cfg(feature = "models")]
        Space::Model => learned_embedding(a, &mesh, &centroids)?,
    };
    let retrieval = match a.retrieval {
        Space::Euclidean => Retrieval::Euclidean,
        _ => Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim },
    };
    let out = assemble(&AssemblyInput { vertices: mesh.positions(), centroids: &centroids, retrieval }, &config)?;
    // The same faces over the input's own (unnormalised) vertices.
    let faces: Vec<Vec<u32>> = out.mesh.faces().map(<[u32]>::to_vec).collect();
    let result = PolyMesh::new(original.positions().to_vec(), faces)?;
    write_mesh(&a.output, &result)?;

    let truth = sorted_sets(&original);
    let reproduced = sorted_sets(&result).intersection(&truth).count();
    let face_accuracy = if truth.is_empty() { None } else { Some(reproduced as f64 / original.n_faces() as f64) };
    let count = |r: NoFace| out.outcomes.iter().filter(|o| o.face == Err(r)).count();
    let mut arity_counts = std::collections::BTreeMap::new();
    for f in result.faces() {
        *arity_counts.entry(f.len().to_string()).or_insert(0usize) += 1;
    }
    let rejections = out.outcomes.iter().fold([0u64; 6], |mut acc, o| {
        let r = &o.rejections;
        for (i, v) in [r.centroid, r.degenerate, r.angle, r.convexity, r.dihedral, r.planarity].into_iter().enumerate() {
            acc[i] += u64::from(v);
        }
        acc
    });
    let report = json!({
        "recon_rate": out.recon_rate,
        "face_accuracy": face_accuracy,
        "conflicts": out.conflicts.total(),
        "seconds": out.seconds,
        "centroids": centroids.len(),
        "faces": result.n_faces(),
        "faces_by_arity": arity_counts,
        "reproduced_faces": reproduced,
        "conflict_resolution": {
            "duplicate_faces": out.conflicts.duplicate_faces,
            "overused_edges": out.conflicts.overused_edges,
            "overlapping_faces": out.conflicts.overlapping_faces,
            "resolved": out.conflicts.resolved,
            "dropped": out.conflicts.dropped,
        },
        "no_face": {
            "too_few_vertices": count(NoFace::TooFewVertices),
            "exhausted": count(NoFace::Exhausted),
            "conflict": count(NoFace::Conflict),
        },
        "candidates_tested": out.outcomes.iter().map(|o| u64::from(o.tested)).sum::<u64>(),
        "rejected": {
            "centroid": rejections[0], "degenerate": rejections[1], "angle": rejections[2],
            "convexity": rejections[3], "dihedral": rejections[4], "planarity": rejections[5],
        },
    });
    println!(
        "recon_rate {} face_accuracy {} conflicts {} seconds {:.3}",
        out.recon_rate.map_or("-".into(), |r| format!("{r:.4}")),
        face_accuracy.map_or("-".into(), |r| format!("{r:.4}")),
        out.conflicts.total(),
        out.seconds
    );
    if let Some(path) = &a.json {
        write_json(path, &report, &[&a.mesh, &a.output as &Path])?;
    }
    Ok(())
}

/// The trained link model's embeddings of a normalised mesh's own anchors (only the folder's
/// `links/` checkpoint is loaded).
#[cfg(feature = "models")]
fn learned_embedding(a: &Args, mesh: &PolyMesh, centroids: &[ql_mesh::nalgebra::Point3<f64>]) -> Result<(Vec<f32>, Vec<f32>, usize)> {
    let device = ql_models::Backend::Flex.device()?;
    let (links, config) = crate::pipeline::ModelSource::resolve(a.model.as_deref())?.load_links(&device)?;
    let s = ql_mesh::sample_surface(mesh, &ql_mesh::SampleConfig { n_points: config.encoder.n_points, seed: a.seed })?;
    let points: Vec<f32> = s.points.iter().zip(&s.normals).flat_map(|(p, n)| [p.x, p.y, p.z, n.x, n.y, n.z].map(|v| v as f32)).collect();
    let (v, c) = ql_models::pipeline::embed_anchors(&links, &device, &points, mesh.positions(), centroids);
    Ok((v, c, links.embed_dim()))
}
