//! Volumetric IoU on a voxel grid, inside/outside by the generalised winding number.
//!
//! The grid spans the union of the two meshes' bounding boxes, each axis cut into
//! `resolution` equal cells (so voxels are boxes, not necessarily cubes). A voxel is inside a
//! mesh when the winding number at its centre is at least `threshold` (½): for a closed,
//! outward-oriented mesh that is exactly point-in-solid; for open, non-manifold or
//! inconsistently oriented production meshes it is still a meaningful, stable answer (Jacobson
//! et al. 2013). A mesh with inward-facing orientation has winding number −1 inside and is
//! reported empty, as it encloses no positive volume.
//!
//! # Closed meshes: one evaluation per region
//!
//! When every edge of a mesh has exactly two faces running opposite ways, its winding number
//! is an integer that changes only across the surface. Then only the voxels whose cell may
//! touch the surface (centre within half a cell diagonal of a triangle: a conservative test)
//! are evaluated one by one; every other voxel takes the value of its 6-connected region of
//! untouched voxels, evaluated once at the region's first voxel. Two adjacent untouched
//! voxels cannot be separated by the surface (the segment between their centres lies in their
//! two cells), so this is the same answer with an order of magnitude fewer evaluations. Open
//! and non-manifold meshes, where the winding number varies continuously off the surface,
//! are evaluated at every voxel, in blocks of 4³ voxels that share one tree traversal
//! ([`WindingNumber::eval_block`]).

use std::collections::VecDeque;

use ql_mesh::nalgebra::Point3;
use ql_mesh::{PolyMesh, mesh_stats};
use rayon::prelude::*;

use crate::bvh::point_triangle_dist2;

use crate::error::{EvalError, Which, check_finite};
use crate::triangles;
use crate::winding::{WindingNumber, winding_number_naive};

/// Configuration of [`volume_iou`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IouConfig {
    /// Cells per axis of the grid over the union box. Default 128.
    pub resolution: usize,
    /// Winding-number threshold for "inside". Default 0.5.
    pub threshold: f64,
    /// Far-field acceptance ratio of the fast winding number. Default 2.0 (Barill et al.).
    pub beta: f64,
}

impl Default for IouConfig {
    fn default() -> Self {
        Self {
            resolution: 128,
            threshold: 0.5,
            beta: 2.0,
        }
    }
}

/// The voxel counts behind an IoU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeIou {
    /// `intersection / union`; `None` when neither mesh encloses a voxel (also when the union
    /// box is flat: it holds no volume).
    pub iou: Option<f64>,
    /// Voxels inside both.
    pub intersection: u64,
    /// Voxels inside either.
    pub union: u64,
    /// Voxels inside the prediction.
    pub inside_pred: u64,
    /// Voxels inside the ground truth.
    pub inside_gt: u64,
    /// Cells per axis.
    pub resolution: usize,
}

/// The voxel-centre grid over the union box of two meshes.
#[derive(Clone, Copy, Debug)]
struct Grid {
    lo: Point3<f64>,
    step: [f64; 3],
    n: usize,
}

impl Grid {
    fn new(a: &PolyMesh, b: &PolyMesh, n: usize) -> Result<Self, EvalError> {
        let (alo, ahi) = a.bounding_box().ok_or(EvalError::Degenerate {
            which: Which::Pred,
            message: "no vertices".into(),
        })?;
        let (blo, bhi) = b.bounding_box().ok_or(EvalError::Degenerate {
            which: Which::Gt,
            message: "no vertices".into(),
        })?;
        let (lo, hi) = (alo.inf(&blo), ahi.sup(&bhi));
        let step = [0, 1, 2].map(|k| (hi[k] - lo[k]) / n as f64);
        Ok(Self { lo, step, n })
    }

    fn center(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::new(
            self.lo.x + (i as f64 + 0.5) * self.step[0],
            self.lo.y + (j as f64 + 0.5) * self.step[1],
            self.lo.z + (k as f64 + 0.5) * self.step[2],
        )
    }
}

fn check(config: &IouConfig) -> Result<(), EvalError> {
    if config.resolution == 0 || config.resolution > 4096 {
        return Err(EvalError::config(
            "resolution",
            format!("{} is outside 1..=4096", config.resolution),
        ));
    }
    if config.beta.is_nan() || config.beta < 1.0 {
        return Err(EvalError::config(
            "beta",
            format!("{} is below 1 (the far field would be wrong)", config.beta),
        ));
    }
    Ok(())
}

impl Grid {
    /// A union box of zero extent along an axis holds no volume (its voxel centres would lie
    /// on the surface, where the winding number is undefined).
    fn is_flat(&self) -> bool {
        self.step.iter().any(|&s| s <= 0.0)
    }

    fn empty(&self) -> VolumeIou {
        VolumeIou {
            iou: None,
            intersection: 0,
            union: 0,
            inside_pred: 0,
            inside_gt: 0,
            resolution: self.n,
        }
    }

    fn linear(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.n + j) * self.n + i
    }

    fn voxel(&self, idx: usize) -> (usize, usize, usize) {
        (
            idx % self.n,
            (idx / self.n) % self.n,
            idx / (self.n * self.n),
        )
    }
}

/// Whether a mesh is closed: every edge has two faces, running opposite ways.
fn is_closed(mesh: &PolyMesh) -> bool {
    let s = mesh_stats(mesh);
    s.faces > 0 && s.boundary_edges == 0 && s.nonmanifold_edges == 0 && s.orientation_conflicts == 0
}

/// Inside flags of every voxel (linear index), by [`WindingNumber`]: per voxel, or per region
/// for a closed mesh (module doc).
fn inside_grid(grid: &Grid, wn: &WindingNumber, closed: bool, threshold: f64) -> Vec<bool> {
    let n = grid.n;
    let total = n * n * n;
    if !closed {
        return inside_blocks(grid, wn, threshold);
    }
    // 1. Voxels whose cell may touch a triangle.
    let half_diag2 = 0.25 * grid.step.iter().map(|s| s * s).sum::<f64>() * (1.0 + 1e-9);
    let cell = |x: f64, k: usize| -> isize {
        let s = grid.step[k];
        if s > 0.0 {
            ((x - grid.lo[k]) / s).floor() as isize
        } else {
            0
        }
    };
    let clamp = |c: isize| c.clamp(0, n as isize - 1) as usize;
    let mut near = vec![false; total];
    for t in wn.triangles() {
        let lo = t[0].inf(&t[1]).inf(&t[2]);
        let hi = t[0].sup(&t[1]).sup(&t[2]);
        let r = [0, 1, 2].map(|k| (clamp(cell(lo[k], k) - 1), clamp(cell(hi[k], k) + 1)));
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    let idx = grid.linear(i, j, k);
                    if !near[idx] && point_triangle_dist2(&grid.center(i, j, k), t) <= half_diag2 {
                        near[idx] = true;
                    }
                }
            }
        }
    }
    // 2. Regions of untouched voxels, each represented by its first voxel.
    let mut region = vec![u32::MAX; total];
    let mut representatives = Vec::new();
    let mut queue = VecDeque::new();
    for seed in 0..total {
        if near[seed] || region[seed] != u32::MAX {
            continue;
        }
        let id = representatives.len() as u32;
        representatives.push(seed);
        region[seed] = id;
        queue.push_back(seed);
        while let Some(idx) = queue.pop_front() {
            let (i, j, k) = grid.voxel(idx);
            let mut visit = |ii: usize, jj: usize, kk: usize| {
                let m = grid.linear(ii, jj, kk);
                if !near[m] && region[m] == u32::MAX {
                    region[m] = id;
                    queue.push_back(m);
                }
            };
            if i > 0 {
                visit(i - 1, j, k)
            }
            if i + 1 < n {
                visit(i + 1, j, k)
            }
            if j > 0 {
                visit(i, j - 1, k)
            }
            if j + 1 < n {
                visit(i, j + 1, k)
            }
            if k > 0 {
                visit(i, j, k - 1)
            }
            if k + 1 < n {
                visit(i, j, k + 1)
            }
        }
    }
    // 3. Evaluate the representatives and the touched voxels.
    let eval = |idx: usize| {
        let (i, j, k) = grid.voxel(idx);
        wn.eval(&grid.center(i, j, k)) >= threshold
    };
    let region_inside: Vec<bool> = representatives.par_iter().map(|&idx| eval(idx)).collect();
    (0..total)
        .into_par_iter()
        .with_min_len(4096)
        .map(|idx| {
            if near[idx] {
                eval(idx)
            } else {
                region_inside[region[idx] as usize]
            }
        })
        .collect()
}

/// Edge of the voxel blocks evaluated together by [`WindingNumber::eval_block`].
const BLOCK: usize = 4;

/// Inside flags of every voxel, evaluated in blocks of `BLOCK³` voxels (z-slabs in parallel,
/// concatenated in order, so the result does not depend on the thread count).
fn inside_blocks(grid: &Grid, wn: &WindingNumber, threshold: f64) -> Vec<bool> {
    let n = grid.n;
    let slabs: Vec<Vec<bool>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|kb| {
            let (k0, k1) = (kb * BLOCK, ((kb + 1) * BLOCK).min(n));
            let mut flags = vec![false; n * n * (k1 - k0)];
            let mut points = Vec::with_capacity(BLOCK * BLOCK * BLOCK);
            let mut slots = Vec::with_capacity(BLOCK * BLOCK * BLOCK);
            let mut w = vec![0.0; BLOCK * BLOCK * BLOCK];
            for jb in (0..n).step_by(BLOCK) {
                for ib in (0..n).step_by(BLOCK) {
                    points.clear();
                    slots.clear();
                    for k in k0..k1 {
                        for j in jb..(jb + BLOCK).min(n) {
                            for i in ib..(ib + BLOCK).min(n) {
                                points.push(grid.center(i, j, k));
                                slots.push(((k - k0) * n + j) * n + i);
                            }
                        }
                    }
                    let w = &mut w[..points.len()];
                    wn.eval_block(&points, w);
                    for (&slot, &value) in slots.iter().zip(w.iter()) {
                        flags[slot] = value >= threshold;
                    }
                }
            }
            flags
        })
        .collect();
    slabs.concat()
}

/// Counts voxels from two inside-flag grids.
fn count_flags(grid: &Grid, a: &[bool], b: &[bool]) -> VolumeIou {
    let mut c = [0u64; 4];
    for (&a, &b) in a.iter().zip(b) {
        c[0] += u64::from(a && b);
        c[1] += u64::from(a || b);
        c[2] += u64::from(a);
        c[3] += u64::from(b);
    }
    VolumeIou {
        iou: (c[1] > 0).then(|| c[0] as f64 / c[1] as f64),
        intersection: c[0],
        union: c[1],
        inside_pred: c[2],
        inside_gt: c[3],
        resolution: grid.n,
    }
}

/// Inside flags of every voxel by an arbitrary test on its centre (voxels in parallel, in
/// linear order).
fn flags(grid: &Grid, inside: impl Fn(&Point3<f64>) -> bool + Sync) -> Vec<bool> {
    (0..grid.n * grid.n * grid.n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|idx| {
            let (i, j, k) = grid.voxel(idx);
            inside(&grid.center(i, j, k))
        })
        .collect()
}

/// Checks the inputs and lays out the grid; `Err` holds the answer for a flat union box.
fn prepare(pred: &PolyMesh, gt: &PolyMesh, config: &IouConfig) -> Result<Result<Grid, VolumeIou>, EvalError> {
    check(config)?;
    check_finite(pred, Which::Pred)?;
    check_finite(gt, Which::Gt)?;
    let grid = Grid::new(pred, gt, config.resolution)?;
    Ok(if grid.is_flat() { Err(grid.empty()) } else { Ok(grid) })
}

/// Volumetric IoU of two meshes by fast winding numbers (per region on closed meshes, see the
/// module doc).
///
/// # Errors
/// [`EvalError::Degenerate`] for a mesh without vertices or with a non-finite coordinate;
/// [`EvalError::InvalidConfig`] for a resolution outside `1..=4096` or `beta < 1`.
///
/// ```
/// use ql_eval::{volume_iou, IouConfig};
/// use ql_mesh::generators::{box_mesh, BoxParams};
///
/// let cube = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [2, 2, 2] })?;
/// let v = volume_iou(&cube, &cube, &IouConfig { resolution: 16, ..Default::default() })?;
/// assert_eq!(v.iou, Some(1.0));
/// assert_eq!(v.inside_gt, 16 * 16 * 16);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn volume_iou(
    pred: &PolyMesh,
    gt: &PolyMesh,
    config: &IouConfig,
) -> Result<VolumeIou, EvalError> {
    let grid = match prepare(pred, gt, config)? {
        Ok(grid) => grid,
        Err(empty) => return Ok(empty),
    };
    let wa = WindingNumber::new(triangles(pred, Which::Pred)?, config.beta);
    let wb = WindingNumber::new(triangles(gt, Which::Gt)?, config.beta);
    let t = config.threshold;
    let a = inside_grid(&grid, &wa, is_closed(pred), t);
    let b = inside_grid(&grid, &wb, is_closed(gt), t);
    Ok(count_flags(&grid, &a, &b))
}

/// The reference for [`volume_iou`]: the same grid with the exact O(T) winding number at
/// every voxel.
///
/// # Errors
/// As [`volume_iou`].
pub fn volume_iou_naive(
    pred: &PolyMesh,
    gt: &PolyMesh,
    config: &IouConfig,
) -> Result<VolumeIou, EvalError> {
    let grid = match prepare(pred, gt, config)? {
        Ok(grid) => grid,
        Err(empty) => return Ok(empty),
    };
    let (ta, tb) = (triangles(pred, Which::Pred)?, triangles(gt, Which::Gt)?);
    let t = config.threshold;
    let a = flags(&grid, |p| winding_number_naive(&ta, p) >= t);
    let b = flags(&grid, |p| winding_number_naive(&tb, p) >= t);
    Ok(count_flags(&grid, &a, &b))
}
