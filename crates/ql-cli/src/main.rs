//! `quadlink`: the QuadLink command-line tool. Argument parsing and output only; every
//! algorithm lives in the library crates.

#[cfg(feature = "models")]
mod bundled;
mod clean;
mod eval;
mod fit;
mod generate;
mod info;
mod output;
#[cfg(feature = "models")]
mod pipeline;
mod reassemble;
mod tokens;
mod tri2quad;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Point clouds and triangle meshes to production-ready quad-dominant meshes.
#[derive(Debug, Parser)]
#[command(name = "quadlink", version, about, max_term_width = 100)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate a quad-dominant mesh from a point cloud (or a mesh, sampled): Stage I anchors,
    /// Stage II links, Stage III faces; prints QR, and CD/HD when the input is a mesh.
    #[cfg(feature = "models")]
    Generate(pipeline::Args),
    /// Generate from a bundled example shape (one the shipped model was trained on) with the
    /// model that ships with the repository, and write the input and the result as OBJ and as
    /// PNG renders to look at.
    #[cfg(feature = "models")]
    Demo(pipeline::DemoArgs),
    /// Print counts, face arities, quad ratio, boundary and non-manifold edges, components and
    /// the bounding box of a mesh (OBJ, PLY, OFF or AC3D).
    Info {
        /// The mesh file.
        mesh: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Weld coincident vertices, drop degenerate and duplicate faces and unused vertices, and
    /// print what changed (including OBJ faces and AC3D polygons that could not be faces,
    /// which other commands refuse).
    Clean {
        /// The mesh file.
        mesh: PathBuf,
        /// Output mesh (.obj, .ply, .off or .ac).
        #[arg(short, long)]
        output: PathBuf,
        /// Welding distance as a fraction of the bounding-box diagonal.
        #[arg(long, default_value_t = 1e-6)]
        weld_tolerance: f64,
        /// Also scale and centre the result into [-1, 1]^3 (longest side; the codec's frame).
        #[arg(long)]
        normalize: bool,
        /// Print the counts (and the result's `fingerprint`, `bbox_diagonal` of the input) as JSON.
        #[arg(long)]
        json: bool,
    },
    /// List the models of a Sweet Home 3D furniture catalog (.sh3f): number, name, the OBJ's
    /// path inside it (read it as `CATALOG.sh3f!PATH`), creator and license.
    Catalog {
        /// The catalog.
        catalog: PathBuf,
        /// Print JSON (`license`, `pieces`: `number`, `name`, `model`, `creator`, `license`).
        #[arg(long)]
        json: bool,
    },
    /// Write the Goldberg polyhedron GP(m, n): 12 pentagons and 10T − 10 hexagons.
    Goldberg {
        /// First frequency (m ≥ 1).
        #[arg(long)]
        m: u32,
        /// Second frequency (0 ≤ n ≤ m).
        #[arg(long, default_value_t = 0)]
        n: u32,
        /// Output mesh (.obj, .ply, .off or .ac).
        #[arg(short, long)]
        output: PathBuf,
        /// Rotate it by a uniformly random rotation drawn with this seed.
        #[arg(long)]
        rotation_seed: Option<u64>,
    },
    /// Print a mesh's anchor token sequence (vertices and face centroids, normalised to
    /// [-1, 1]^3 and quantised to 1024 levels) and its statistics.
    Tokenize {
        /// The mesh file.
        mesh: PathBuf,
        /// Sequence layout.
        #[arg(long, value_enum, default_value_t = tokens::Mode::SingleSeparate)]
        mode: tokens::Mode,
        /// One coordinate vocabulary for all axes instead of the axis-aware one.
        #[arg(long)]
        shared_vocab: bool,
        /// Print JSON (`mode`, `vocab_size`, `n_vertices`, `n_centroids`, `collapsed`, `tokens`).
        #[arg(long)]
        json: bool,
    },
    /// Decode the JSON of `quadlink tokenize --json` into a PLY of anchors (property `kind`:
    /// 0 vertex, 1 centroid).
    Detokenize {
        /// The tokens JSON.
        tokens: PathBuf,
        /// Output PLY.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// The paper's metrics: CD, HD, IoU and EFR against a ground truth; QR, OEP, EFC and quality
    /// figures of the prediction alone. With --pairs, many pairs in parallel.
    Eval(eval::Args),
    /// Draw points uniformly by area on a mesh's surface (seeded) and write them with their
    /// face normals as a point cloud (.ply, .obj or .off without faces).
    Sample {
        /// The mesh file.
        mesh: PathBuf,
        /// Number of points.
        #[arg(short = 'n', long, default_value_t = 100_000)]
        points: usize,
        /// Seed of the sampler.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output point cloud.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Assemble a mesh's own anchors (vertices, face centroids) again with Stage III and report
    /// how much came back (`recon_rate`, `face_accuracy`, `conflicts`, `seconds`).
    Reassemble(reassemble::Args),
    /// Merge triangle pairs into quads by an exact maximum-weight matching (the Tri-to-Quad
    /// operator); also converts a directory or manifest of meshes in parallel.
    Tri2quad(tri2quad::Args),
    /// Solve a maximum-weight matching graph file (`p edge N M`, `e U V W` lines) exactly and
    /// print its weight, certificate verdict and time as JSON.
    Matching {
        /// The graph file.
        graph: PathBuf,
        /// Greedy instead of exact.
        #[arg(long)]
        greedy: bool,
    },
    /// Move a mesh's vertices, faces kept, closer to a point cloud or another mesh's surface
    /// (matches pull along the target's normals, each vertex at most --radius levels on every
    /// axis) and print how far the mesh was from it before and after; what `generate
    /// --fit-radius` does to its candidates. Not in the paper.
    Fit(fit::Args),
    /// Render a mesh to a PNG to look at: flat shading, quads blue, triangles orange, larger
    /// polygons green, edges dark, faces seen from behind darker.
    Render {
        /// The mesh file.
        mesh: PathBuf,
        /// Output PNG.
        #[arg(short, long)]
        output: PathBuf,
        /// Image size `W,H` in pixels.
        #[arg(long, default_value = "800,600", value_parser = generate::parse_list::<usize, 2>)]
        size: [usize; 2],
        /// Direction the camera looks from, `X,Y,Z`.
        #[arg(long, default_value = "1.2,-1.6,1", value_parser = generate::parse_list::<f64, 3>)]
        view: [f64; 3],
    },
    /// Write a quad-dominant primitive.
    Primitive {
        #[command(subcommand)]
        kind: generate::Primitive,
        /// Output mesh (.obj, .ply, .off or .ac); required.
        #[arg(short, long, global = true)]
        output: Option<PathBuf>,
        /// Split every quad along a random diagonal chosen with this seed (a triangulated
        /// mesh with known quads, for testing `tri2quad`).
        #[arg(long, global = true)]
        split_seed: Option<u64>,
        /// Rotate it by a uniformly random rotation drawn with this seed.
        #[arg(long, global = true)]
        rotation_seed: Option<u64>,
        /// Move every vertex by a random offset of up to this fraction of the mean edge length
        /// in each coordinate (before any split), drawn with `--jitter-seed`.
        #[arg(long, global = true)]
        jitter: Option<f64>,
        /// The seed of `--jitter`.
        #[arg(long, global = true, default_value_t = 0)]
        jitter_seed: u64,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// An error and its causes on one line, `outer: cause: …`, each cause once: the library errors
/// print their source in their own message (`path: No such file or directory`) so that a
/// caller printing only `{}` still sees it, and the chain would repeat it.
fn report(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        #[cfg(feature = "models")]
        Command::Generate(args) => pipeline::run(&args),
        #[cfg(feature = "models")]
        Command::Demo(args) => pipeline::demo(&args),
        Command::Info { mesh, json } => info::run(&mesh, json),
        Command::Clean { mesh, output, weld_tolerance, normalize, json } => clean::run(&mesh, &output, weld_tolerance, normalize, json),
        Command::Catalog { catalog, json } => clean::catalog(&catalog, json),
        Command::Tokenize { mesh, mode, shared_vocab, json } => tokens::tokenize(&mesh, mode, shared_vocab, json),
        Command::Detokenize { tokens: input, output } => tokens::detokenize(&input, &output),
        Command::Eval(args) => eval::run(&args),
        Command::Fit(args) => fit::run(&args),
        Command::Reassemble(args) => reassemble::run(&args),
        Command::Sample { mesh, points, seed, output } => generate::sample(&mesh, points, seed, &output),
        Command::Tri2quad(args) => tri2quad::run(&args),
        Command::Matching { graph, greedy } => tri2quad::matching(&graph, greedy),
        Command::Render { mesh, output, size, view } => generate::render(&mesh, &output, size, view),
        Command::Goldberg { m, n, output, rotation_seed } => generate::goldberg(m, n, rotation_seed, &output),
        Command::Primitive { kind, output, split_seed, rotation_seed, jitter, jitter_seed } => {
            let output = output.ok_or_else(|| anyhow::anyhow!("`quadlink primitive` needs `-o OUT`"))?;
            generate::primitive(&kind, generate::Variation { split_seed, rotation_seed, jitter: jitter.map(|j| (j, jitter_seed)) }, &output)
        }
    }
}
