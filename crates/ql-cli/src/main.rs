//! `quadlink`: the QuadLink command-line tool. Argument parsing and output only; every
//! algorithm lives in the library crates.

mod generate;
mod info;
mod output;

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
    /// Print counts, face arities, quad ratio, boundary and non-manifold edges, components and
    /// the bounding box of a mesh (OBJ, PLY or OFF).
    Info {
        /// The mesh file.
        mesh: PathBuf,
        /// Print JSON instead of a table.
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
        /// Output mesh (.obj, .ply or .off).
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Write a quad-dominant primitive.
    Primitive {
        #[command(subcommand)]
        kind: generate::Primitive,
        /// Output mesh (.obj, .ply or .off); required.
        #[arg(short, long, global = true)]
        output: Option<PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info { mesh, json } => info::run(&mesh, json),
        Command::Goldberg { m, n, output } => generate::goldberg(m, n, &output),
        Command::Primitive { kind, output } => {
            let output = output.ok_or_else(|| anyhow::anyhow!("`quadlink primitive` needs `-o OUT`"))?;
            generate::primitive(&kind, &output)
        }
    }
}
