//! `quadlink tokenize` and `quadlink detokenize`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use ql_mesh::io::{PlyEncoding, write_atomic, write_ply_labeled_points};
use ql_mesh::nalgebra::Point3;
use ql_mesh::{normalize, read_mesh};
use ql_token::{Layout, TokenClass, Tokens, Vocab, decode, encode};
use serde_json::{Value, json};

use crate::output::refuse_overwrite;

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Mode {
    SingleSeparate,
    Single,
    Dual,
    DualSeparate,
}

impl Mode {
    fn layout(self) -> Layout {
        match self {
            Mode::SingleSeparate => Layout::SingleSeparate,
            Mode::Single => Layout::Single,
            Mode::Dual => Layout::DualMixed,
            Mode::DualSeparate => Layout::DualSeparate,
        }
    }
}

pub fn tokenize(path: &Path, mode: Mode, shared_vocab: bool, as_json: bool) -> Result<()> {
    let mesh = read_mesh(path)?;
    let (unit, transform) = normalize(&mesh).with_context(|| format!("normalising {}", path.display()))?;
    let vocab = Vocab { layout: mode.layout(), axis_aware: !shared_vocab };
    let tokens = encode(&unit, vocab)?;
    if as_json {
        println!("{}", serde_json::to_string(&to_json(&tokens))?);
        return Ok(());
    }
    let c = transform.center;
    println!("{}: {} vertices, {} faces", path.display(), mesh.n_vertices(), mesh.n_faces());
    println!("normalised: centre ({:.6}, {:.6}, {:.6}), scale {:.6}", c.x, c.y, c.z, transform.scale);
    println!(
        "mode {}, {} vocabulary: {} coordinate and separator ids (+3 special: bos {}, eos {}, pad {})",
        vocab.layout,
        if vocab.axis_aware { "axis-aware" } else { "shared" },
        vocab.n_coords_and_sep(),
        vocab.bos(),
        vocab.eos(),
        vocab.pad()
    );
    println!(
        "anchors: {} vertices, {} centroids; collapsed by quantisation: {} vertices, {} centroids",
        tokens.n_vertices, tokens.n_centroids, tokens.collapsed.vertices, tokens.collapsed.centroids
    );
    let per_face = if mesh.n_faces() == 0 { 0.0 } else { tokens.ids.len() as f64 / mesh.n_faces() as f64 };
    println!("tokens: {} ({per_face:.2} per face)", tokens.ids.len());
    let mut point = Vec::with_capacity(3);
    for &t in &tokens.ids {
        if matches!(vocab.classify(t), Some(TokenClass::Sep)) {
            println!("<sep> {t}");
            continue;
        }
        point.push(t.to_string());
        if point.len() == 3 {
            println!("{}", point.join(" "));
            point.clear();
        }
    }
    Ok(())
}

/// The JSON report: exactly the keys documented for `quadlink tokenize --json`.
fn to_json(t: &Tokens) -> Value {
    json!({
        "mode": t.vocab.layout.name(),
        "vocab_size": t.vocab.n_coords_and_sep(),
        "n_vertices": t.n_vertices,
        "n_centroids": t.n_centroids,
        "collapsed": t.collapsed.total(),
        "tokens": t.ids,
    })
}

pub fn detokenize(input: &Path, output: &Path) -> Result<()> {
    refuse_overwrite(output, &[input])?;
    let text = std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let json: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", input.display()))?;
    let field = |key: &str| json.get(key).with_context(|| format!("{}: no `{key}` key", input.display()));
    let mode = field("mode")?.as_str().with_context(|| format!("{}: `mode` is not a string", input.display()))?;
    let layout = Layout::from_name(mode).with_context(|| format!("{}: unknown mode `{mode}`", input.display()))?;
    let vocab_size = field("vocab_size")?.as_u64().with_context(|| format!("{}: `vocab_size` is not a number", input.display()))?;
    let Some(vocab) = [true, false]
        .map(|axis_aware| Vocab { layout, axis_aware })
        .into_iter()
        .find(|v| u64::from(v.n_coords_and_sep()) == vocab_size)
    else {
        bail!("{}: vocab_size {vocab_size} matches neither vocabulary of mode `{mode}`", input.display());
    };
    let tokens: Vec<u32> = field("tokens")?
        .as_array()
        .with_context(|| format!("{}: `tokens` is not an array", input.display()))?
        .iter()
        .enumerate()
        .map(|(i, t)| {
            t.as_u64()
                .and_then(|t| u32::try_from(t).ok())
                .with_context(|| format!("{}: token {i} (`{t}`) is not a token id", input.display()))
        })
        .collect::<Result<_>>()?;
    let anchors = decode(&tokens, vocab).with_context(|| format!("decoding {}", input.display()))?;
    let points: Vec<Point3<f64>> =
        anchors.vertices.iter().chain(&anchors.centroids).map(|q| Point3::from(q.dequantize())).collect();
    let kinds: Vec<u8> = std::iter::repeat_n(0, anchors.vertices.len()).chain(std::iter::repeat_n(1, anchors.centroids.len())).collect();
    write_atomic(output, |out| write_ply_labeled_points(out, &points, "kind", &kinds, PlyEncoding::Ascii))?;
    eprintln!(
        "wrote {} ({} vertices with kind 0, {} centroids with kind 1)",
        output.display(),
        anchors.vertices.len(),
        anchors.centroids.len()
    );
    Ok(())
}
