//! `quadlink goldberg`, `quadlink primitive` and `quadlink sample`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use ql_mesh::generators::{self as shapes, CapStyle};

use crate::output::{refuse_overwrite, write_mesh};

#[derive(Debug, Subcommand)]
pub enum Primitive {
    /// An axis-aligned box of quads centred at the origin.
    Box {
        /// Edge lengths `X,Y,Z`.
        #[arg(long, default_value = "1,1,1", value_parser = parse_list::<f64, 3>)]
        size: [f64; 3],
        /// Quad counts per axis `NX,NY,NZ`.
        #[arg(long, default_value = "4,4,4", value_parser = parse_list::<u32, 3>)]
        segments: [u32; 3],
    },
    /// A flat grid of quads in the xy plane (an open surface).
    Grid {
        /// Extent `X,Y`.
        #[arg(long, default_value = "4,1", value_parser = parse_list::<f64, 2>)]
        size: [f64; 2],
        /// Quad counts `NX,NY`.
        #[arg(long, default_value = "16,4", value_parser = parse_list::<u32, 2>)]
        segments: [u32; 2],
    },
    /// A class-I geodesic sphere of 20·F² triangles (isotropic; no quads).
    Geosphere {
        /// Subdivisions per icosahedron edge.
        #[arg(long, default_value_t = 8)]
        frequency: u32,
    },
    /// A cylinder along z: quad rings and triangle-fan caps.
    Cylinder(Revolved),
    /// A cone along z: quad rows, a triangle fan at the tip and a fan base.
    Cone(Revolved),
    /// A torus around z.
    Torus {
        #[arg(long, default_value_t = 1.0)]
        major_radius: f64,
        #[arg(long, default_value_t = 0.3)]
        minor_radius: f64,
        #[arg(long, default_value_t = 24)]
        major_segments: u32,
        #[arg(long, default_value_t = 12)]
        minor_segments: u32,
    },
    /// A surface of revolution of an (r, z) profile around z; r = 0 makes a pole.
    Lathe {
        /// Profile points `r,z;r,z;...`.
        #[arg(long, default_value = "0,-0.5;0.3,-0.5;0.5,-0.2;0.35,0.2;0.4,0.5;0,0.5")]
        profile: String,
        #[arg(long, default_value_t = 16)]
        segments: u32,
    },
    /// A counter-clockwise polygon in the xy plane extruded along z.
    Extrude {
        /// Outline points `x,y;x,y;...`.
        #[arg(long, default_value = "0,0;1,0;1,0.4;0.4,0.4;0.4,1;0,1")]
        polygon: String,
        #[arg(long, default_value_t = 0.5)]
        height: f64,
        #[arg(long, default_value_t = 2)]
        rings: u32,
        /// How the ends are closed.
        #[arg(long, value_enum, default_value_t = Caps::Ngon)]
        caps: Caps,
    },
}

/// The parameters cylinders and cones share.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct Revolved {
    #[arg(long, default_value_t = 0.5)]
    radius: f64,
    #[arg(long, default_value_t = 1.0)]
    height: f64,
    /// Vertices per ring.
    #[arg(long, default_value_t = 16)]
    radial: u32,
    /// Rows along the height.
    #[arg(long, default_value_t = 4)]
    rings: u32,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Caps {
    Ngon,
    Triangulated,
    Open,
}

pub fn goldberg(m: u32, n: u32, rotation_seed: Option<u64>, output: &Path) -> Result<()> {
    let mesh = shapes::goldberg(&shapes::GoldbergParams { m, n })?;
    write_mesh(output, &rotated(mesh, rotation_seed)?)
}

fn rotated(mesh: ql_mesh::PolyMesh, seed: Option<u64>) -> Result<ql_mesh::PolyMesh> {
    Ok(match seed {
        Some(seed) => ql_mesh::rotate_randomly(&mesh, seed)?,
        None => mesh,
    })
}

/// What `quadlink primitive` does to the generated mesh, in this order: jitter its vertices
/// (fraction of the mean edge length, seed), split its quads (seed), rotate it (seed).
#[derive(Clone, Copy, Debug, Default)]
pub struct Variation {
    pub split_seed: Option<u64>,
    pub rotation_seed: Option<u64>,
    pub jitter: Option<(f64, u64)>,
}

pub fn primitive(kind: &Primitive, variation: Variation, output: &Path) -> Result<()> {
    let Variation { split_seed, rotation_seed, jitter } = variation;
    let mesh = match kind {
        Primitive::Grid { size, segments } => shapes::grid(&shapes::GridParams { size: *size, segments: *segments })?,
        &Primitive::Geosphere { frequency } => shapes::geodesic_sphere(frequency)?,
        Primitive::Box { size, segments } => shapes::box_mesh(&shapes::BoxParams { size: *size, segments: *segments })?,
        &Primitive::Cylinder(Revolved { radius, height, radial, rings }) => {
            shapes::cylinder(&shapes::CylinderParams { radius, height, radial, rings })?
        }
        &Primitive::Cone(Revolved { radius, height, radial, rings }) => shapes::cone(&shapes::ConeParams { radius, height, radial, rings })?,
        &Primitive::Torus { major_radius, minor_radius, major_segments, minor_segments } => {
            shapes::torus(&shapes::TorusParams { major_radius, minor_radius, major_segments, minor_segments })?
        }
        Primitive::Lathe { profile, segments } => {
            shapes::lathe(&shapes::LatheParams { profile: parse_points(profile, "--profile")?, segments: *segments })?
        }
        Primitive::Extrude { polygon, height, rings, caps } => {
            let caps = match caps {
                Caps::Ngon => CapStyle::Ngon,
                Caps::Triangulated => CapStyle::Triangulated,
                Caps::Open => CapStyle::Open,
            };
            shapes::extrude(&shapes::ExtrudeParams { polygon: parse_points(polygon, "--polygon")?, height: *height, rings: *rings, caps })?
        }
    };
    let mesh = match jitter {
        Some((amount, seed)) => shapes::jitter(&mesh, amount, seed)?,
        None => mesh,
    };
    let mesh = match split_seed {
        Some(seed) => shapes::split_quads(&mesh, seed)?,
        None => mesh,
    };
    write_mesh(output, &rotated(mesh, rotation_seed)?)
}

fn parse_points(s: &str, flag: &str) -> Result<Vec<[f64; 2]>> {
    s.split(';')
        .enumerate()
        .map(|(i, pair)| {
            let v: Vec<&str> = pair.split(',').collect();
            if v.len() != 2 {
                bail!("{flag}: point {i} `{pair}` is not `a,b`");
            }
            let parse = |t: &str| t.trim().parse::<f64>().with_context(|| format!("{flag}: point {i}: `{t}` is not a number"));
            Ok([parse(v[0])?, parse(v[1])?])
        })
        .collect()
}

/// Parses `N` comma-separated values (`1,2.5,3`), as the size and segment flags take them.
pub fn parse_list<T: std::str::FromStr, const N: usize>(s: &str) -> Result<[T; N], String>
where
    T::Err: std::fmt::Display,
{
    let v: Vec<T> = s.split(',').map(|t| t.trim().parse::<T>().map_err(|e| format!("`{t}`: {e}"))).collect::<Result<_, _>>()?;
    let got = v.len();
    v.try_into().map_err(|_| format!("expected {N} comma-separated values, got {got}"))
}

/// `quadlink sample`: a seeded area-weighted point cloud with normals.
pub fn sample(mesh: &Path, n_points: usize, seed: u64, output: &Path) -> Result<()> {
    refuse_overwrite(output, &[mesh])?;
    let m = ql_mesh::read_mesh(mesh)?;
    let s = ql_mesh::sample_surface(&m, &ql_mesh::SampleConfig { n_points, seed })?;
    let cloud = ql_mesh::PolyMesh::new(s.points, Vec::new())?.with_normals(s.normals)?;
    write_mesh(output, &cloud)
}

/// `quadlink render`: a PNG of a mesh to look at.
pub fn render(mesh: &Path, output: &Path, size: [usize; 2], view: [f64; 3]) -> Result<()> {
    refuse_overwrite(output, &[mesh])?;
    anyhow::ensure!(size[0] > 0 && size[1] > 0 && size[0] * size[1] <= 100_000_000, "--size {}x{} is not a usable image size", size[0], size[1]);
    let m = ql_mesh::read_mesh(mesh)?;
    let config = ql_mesh::RenderConfig { width: size[0], height: size[1], view_from: ql_mesh::nalgebra::Vector3::from(view) };
    ql_mesh::render(&m, &config).write_png(output)?;
    eprintln!("wrote {}", output.display());
    Ok(())
}
