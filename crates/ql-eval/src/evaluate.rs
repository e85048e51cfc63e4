//! [`evaluate`]: every metric of the paper for one (prediction, ground truth) pair.

use std::time::Instant;

use ql_mesh::{Normalization, PolyMesh};

use crate::chamfer::{ChamferConfig, SurfaceDistance, chamfer_hausdorff};
use crate::efr::{Efr, EfrConfig, edge_flow_ratio};
use crate::error::{EvalError, Which};
use crate::iou::{IouConfig, VolumeIou, volume_iou};
use crate::quality::{Quality, quality};
use crate::topology::{EdgeFlow, edge_flow_continuity, opposite_edge_parallelism, quad_ratio};

/// The frame the geometric metrics are computed in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Normalize {
    /// Both meshes mapped by the ground truth's normalisation to `[-1, 1]^3` (centre of its
    /// bounding box, largest extent 2). The default: a prediction that is too large or off
    /// centre is penalised, as it should be, and distances read in the ground truth's box.
    #[default]
    GroundTruth,
    /// Each mesh normalised by its own bounding box: compares shapes up to translation and
    /// uniform scale (for generators whose output frame is arbitrary).
    Each,
    /// The meshes as given.
    None,
}

/// Configuration of [`evaluate`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EvalConfig {
    /// Frame of CD, HD, IoU and EFR. Default [`Normalize::GroundTruth`].
    pub normalize: Normalize,
    /// CD / HD sampling and estimator.
    pub chamfer: ChamferConfig,
    /// IoU grid.
    pub iou: IouConfig,
    /// EFR thresholds.
    pub efr: EfrConfig,
}

/// Seconds spent per metric.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Normalisation.
    pub normalize: f64,
    /// CD and HD (sampling included).
    pub chamfer: f64,
    /// IoU.
    pub iou: f64,
    /// EFR.
    pub efr: f64,
    /// QR, OEP, EFC and the quality figures.
    pub topology: f64,
}

/// The result of [`evaluate`]. Metrics that need a ground truth are `None` without one.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// Chamfer distance, `surface.cd`.
    pub cd: Option<f64>,
    /// Hausdorff distance, `surface.hd`.
    pub hd: Option<f64>,
    /// Volumetric IoU (`None` also when neither mesh encloses volume).
    pub iou: Option<f64>,
    /// Edge Flow Ratio (`None` also when the ground truth has no feature line).
    pub efr: Option<f64>,
    /// Quad ratio of the prediction.
    pub qr: Option<f64>,
    /// Opposite-edge parallelism of the prediction.
    pub oep: Option<f64>,
    /// Edge-flow continuity of the prediction.
    pub efc: Option<f64>,
    /// CD / HD in full.
    pub surface: Option<SurfaceDistance>,
    /// IoU voxel counts.
    pub volume: Option<VolumeIou>,
    /// EFR per feature line.
    pub edge_flow_ratio: Option<Efr>,
    /// EFC in full.
    pub edge_flow: EdgeFlow,
    /// Quality figures of the prediction.
    pub quality: Quality,
    /// Time per metric.
    pub seconds: Timings,
}

/// Maps both meshes into the frame `mode` asks for.
///
/// # Errors
/// [`EvalError::Degenerate`] if a mesh whose box is needed has no vertices or zero extent.
pub fn normalize_pair(
    pred: &PolyMesh,
    gt: &PolyMesh,
    mode: Normalize,
) -> Result<(PolyMesh, PolyMesh), EvalError> {
    let of = |m: &PolyMesh, which| {
        Normalization::of_mesh(m).map_err(|source| EvalError::Mesh { which, source })
    };
    let map = |m: &PolyMesh, n: Normalization, which| {
        m.map_positions(|p| n.apply(p))
            .map_err(|source| EvalError::Mesh { which, source })
    };
    match mode {
        Normalize::GroundTruth => {
            let n = of(gt, Which::Gt)?;
            Ok((map(pred, n, Which::Pred)?, map(gt, n, Which::Gt)?))
        }
        Normalize::Each => Ok((
            map(pred, of(pred, Which::Pred)?, Which::Pred)?,
            map(gt, of(gt, Which::Gt)?, Which::Gt)?,
        )),
        Normalize::None => Ok((pred.clone(), gt.clone())),
    }
}

/// Evaluates a prediction, against a ground truth when one is given.
///
/// # Errors
/// Those of [`chamfer_hausdorff`], [`volume_iou`], [`edge_flow_ratio`] and
/// [`normalize_pair`]; none without a ground truth.
///
/// ```
/// use ql_eval::{evaluate, EvalConfig, ChamferConfig, IouConfig};
/// use ql_mesh::generators::{box_mesh, BoxParams};
///
/// let b = box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [4, 2, 2] })?;
/// let config = EvalConfig {
///     chamfer: ChamferConfig { n_samples: 2000, ..Default::default() },
///     iou: IouConfig { resolution: 32, ..Default::default() },
///     ..Default::default()
/// };
/// let e = evaluate(&b, Some(&b), &config)?;
/// assert_eq!((e.cd, e.hd, e.iou, e.qr), (Some(0.0), Some(0.0), Some(1.0), Some(1.0)));
/// assert!(evaluate(&b, None, &config)?.cd.is_none());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn evaluate(
    pred: &PolyMesh,
    gt: Option<&PolyMesh>,
    config: &EvalConfig,
) -> Result<Evaluation, EvalError> {
    let mut seconds = Timings::default();
    let clock = Instant::now();
    let quality = quality(pred);
    let (qr, oep, edge_flow) = (
        quad_ratio(pred),
        opposite_edge_parallelism(pred),
        edge_flow_continuity(pred),
    );
    seconds.topology = clock.elapsed().as_secs_f64();
    let (mut surface, mut volume, mut efr) = (None, None, None);
    if let Some(gt) = gt {
        let clock = Instant::now();
        let (p, g) = normalize_pair(pred, gt, config.normalize)?;
        seconds.normalize = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        surface = Some(chamfer_hausdorff(&p, &g, &config.chamfer)?);
        seconds.chamfer = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        volume = Some(volume_iou(&p, &g, &config.iou)?);
        seconds.iou = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        efr = Some(edge_flow_ratio(&p, &g, &config.efr)?);
        seconds.efr = clock.elapsed().as_secs_f64();
    }
    Ok(Evaluation {
        cd: surface.map(|s| s.cd),
        hd: surface.map(|s| s.hd),
        iou: volume.and_then(|v| v.iou),
        efr: efr.as_ref().and_then(|e| e.efr),
        qr,
        oep,
        efc: edge_flow.efc,
        surface,
        volume,
        edge_flow_ratio: efr,
        edge_flow,
        quality,
        seconds,
    })
}
