//! Analytic cases with closed forms, fast paths against their naive references, error cases and
//! thread-count independence.

use ql_eval::{
    Bvh, ChamferConfig, EfrConfig, Estimator, EvalConfig, EvalError, FeatureKind, IouConfig,
    Normalize, Which, WindingNumber, chamfer_hausdorff, edge_flow_continuity, edge_flow_ratio,
    evaluate, feature_lines, goldberg_check, opposite_edge_parallelism, point_cloud_distance,
    point_cloud_distance_naive, point_surface_distance, quality, volume_iou, volume_iou_naive,
    winding_number_naive,
};
use ql_mesh::generators::{
    BoxParams, CylinderParams, GoldbergParams, GridParams, TorusParams, box_mesh, cylinder,
    geodesic_sphere, goldberg, grid, split_quads, torus,
};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::{PolyMesh, Rng, SampleConfig, sample_surface, triangulate_mesh};

fn shifted(m: &PolyMesh, d: [f64; 3]) -> PolyMesh {
    m.map_positions(|p| p + Vector3::from(d)).unwrap()
}

fn scaled(m: &PolyMesh, s: f64) -> PolyMesh {
    m.map_positions(|p| Point3::from(p.coords * s)).unwrap()
}

fn tris(m: &PolyMesh) -> Vec<[Point3<f64>; 3]> {
    let (t, _) = triangulate_mesh(m).unwrap();
    t.faces()
        .map(|f| [t.position(f[0]), t.position(f[1]), t.position(f[2])])
        .collect()
}

fn unit_box(segments: [u32; 3]) -> PolyMesh {
    box_mesh(&BoxParams {
        size: [1.0, 1.0, 1.0],
        segments,
    })
    .unwrap()
}

/// Two concentric spheres of radii 1 and 0.9: CD = HD = 0.1. The polyhedral spheres (20,480
/// faces) are similar, so their gap is 0.1 · r with r in [1 − sagitta, 1], sagitta < 5e-4. The
/// sampled estimator adds the in-plane distance ρ to the nearest sample, 0.1 → √(0.1² + ρ²):
/// with 100,000 samples (spacing ≈ 0.011) the mean excess is below 1e-3 and the largest below
/// 5e-3. The exact estimator has no in-plane term.
#[test]
fn concentric_spheres() {
    let outer = geodesic_sphere(32).unwrap();
    let inner = scaled(&outer, 0.9);
    let sampled = chamfer_hausdorff(&outer, &inner, &ChamferConfig::default()).unwrap();
    assert!((sampled.cd - 0.1).abs() < 1e-3, "sampled CD {}", sampled.cd);
    assert!((sampled.hd - 0.1).abs() < 5e-3, "sampled HD {}", sampled.hd);
    assert!(sampled.cd >= 0.1 * (1.0 - 5e-4));
    let exact = ChamferConfig {
        estimator: Estimator::PointToSurface,
        ..Default::default()
    };
    let exact = chamfer_hausdorff(&outer, &inner, &exact).unwrap();
    assert!((exact.cd - 0.1).abs() < 1e-4, "exact CD {}", exact.cd);
    assert!((exact.hd - 0.1).abs() < 1e-4, "exact HD {}", exact.hd);
    // The exact estimator is never above the sampled one (samples lie on the surface).
    assert!(exact.a_to_b.max <= sampled.a_to_b.max && exact.b_to_a.mean <= sampled.b_to_a.mean);
    // Squared convention: two directions of ≈ 0.01 each.
    assert!((sampled.cd_squared - 0.02).abs() < 4e-4);
}

/// A unit cube against the same cube shifted by ½ along x: intersection ½, union 3/2, IoU ⅓.
/// With 96 cells over the union box (x cells of 1/64) every face lies on a cell boundary, so the
/// voxel count is exact.
#[test]
fn cube_and_shifted_cube_iou_is_exactly_one_third() {
    let a = unit_box([3, 2, 4]);
    let b = shifted(&a, [0.5, 0.0, 0.0]);
    let v = volume_iou(
        &a,
        &b,
        &IouConfig {
            resolution: 96,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!((v.intersection, v.union), (32 * 96 * 96, 96 * 96 * 96));
    assert_eq!(v.iou, Some(1.0 / 3.0));
    // The same in the paper's frame (both normalised by the ground truth's box).
    let config = EvalConfig {
        iou: IouConfig {
            resolution: 96,
            ..Default::default()
        },
        chamfer: ChamferConfig {
            n_samples: 1000,
            ..Default::default()
        },
        ..Default::default()
    };
    assert_eq!(
        evaluate(&a, Some(&b), &config).unwrap().iou,
        Some(1.0 / 3.0)
    );
}

/// The region shortcut (closed meshes) and the per-voxel path agree with the exact per-voxel
/// reference; open meshes take the per-voxel path.
#[test]
fn fast_iou_matches_naive_on_closed_and_open_meshes() {
    let t = torus(&TorusParams {
        major_radius: 1.0,
        minor_radius: 0.45,
        major_segments: 24,
        minor_segments: 12,
    })
    .unwrap();
    let s = shifted(&scaled(&geodesic_sphere(6).unwrap(), 0.8), [0.7, 0.1, 0.2]);
    let open_faces: Vec<Vec<u32>> = t
        .faces()
        .enumerate()
        .filter(|(i, _)| i % 7 != 0)
        .map(|(_, f)| f.to_vec())
        .collect();
    let open = PolyMesh::new(t.positions().to_vec(), open_faces).unwrap();
    let config = IouConfig {
        resolution: 40,
        ..Default::default()
    };
    // Closed meshes: w is 0 or 1 at every voxel centre, far from the threshold, so the far-field
    // error (below 0.05, `winding_numbers`) never flips a voxel and the counts are identical.
    assert_eq!(
        volume_iou(&t, &s, &config).unwrap(),
        volume_iou_naive(&t, &s, &config).unwrap()
    );
    // Open meshes: w passes through ½ near the holes, so a voxel may flip, but only where the
    // exact w is within the far-field error of ½.
    let fast = volume_iou(&open, &s, &config).unwrap();
    let naive = volume_iou_naive(&open, &s, &config).unwrap();
    assert_eq!(fast.inside_gt, naive.inside_gt);
    let (lo, hi) = (
        open.bounding_box()
            .unwrap()
            .0
            .inf(&s.bounding_box().unwrap().0),
        open.bounding_box()
            .unwrap()
            .1
            .sup(&s.bounding_box().unwrap().1),
    );
    let (ta, fast_wn) = (tris(&open), WindingNumber::new(tris(&open), 2.0));
    let mut ambiguous = 0u64;
    for k in 0..40 {
        for j in 0..40 {
            for i in 0..40 {
                let c = Point3::from(
                    lo.coords
                        + (hi - lo).component_mul(&Vector3::new(
                            i as f64 + 0.5,
                            j as f64 + 0.5,
                            k as f64 + 0.5,
                        )) / 40.0,
                );
                let (w, wf) = (winding_number_naive(&ta, &c), fast_wn.eval(&c));
                if (w >= 0.5) != (wf >= 0.5) {
                    assert!(
                        (w - 0.5).abs() < 0.05,
                        "voxel ({i}, {j}, {k}): exact w {w}, fast {wf}"
                    );
                    ambiguous += 1;
                }
            }
        }
    }
    assert!(fast.inside_pred.abs_diff(naive.inside_pred) <= ambiguous);
    assert!(
        ambiguous < naive.inside_pred / 50,
        "{ambiguous} flipped voxels"
    );
}

#[test]
fn winding_numbers() {
    let sphere = geodesic_sphere(8).unwrap();
    let t = tris(&sphere);
    let fast = WindingNumber::new(t.clone(), 2.0);
    assert!((winding_number_naive(&t, &Point3::origin()) - 1.0).abs() < 1e-12);
    assert!(winding_number_naive(&t, &Point3::new(2.0, 0.0, 0.0)).abs() < 1e-12);
    // An open hemisphere-like soup: half the faces.
    let half: Vec<_> = t.iter().copied().filter(|tr| tr[0].z > 0.0).collect();
    let fast_half = WindingNumber::new(half.clone(), 2.0);
    let mut rng = Rng::seed_from_u64(3);
    let mut worst: f64 = 0.0;
    for _ in 0..2000 {
        let q = Point3::new(
            rng.next_f64() * 3.0 - 1.5,
            rng.next_f64() * 3.0 - 1.5,
            rng.next_f64() * 3.0 - 1.5,
        );
        worst = worst.max((fast.eval(&q) - winding_number_naive(&t, &q)).abs());
        worst = worst.max((fast_half.eval(&q) - winding_number_naive(&half, &q)).abs());
    }
    // The first-order (dipole) expansion with beta = 2 (Barill et al.): a few hundredths at
    // worst (0.036 measured here), far from the ½ threshold on closed meshes.
    assert!(worst < 0.05, "largest far-field error {worst}");
    // Block evaluation: a 4×4×4 block of points anywhere gets at least per-point accuracy.
    let mut block_worst: f64 = 0.0;
    for b in 0..50 {
        let corner = Point3::new(rng.next_f64() * 3.0 - 1.5, rng.next_f64() * 3.0 - 1.5, rng.next_f64() * 3.0 - 1.5);
        let h = 0.01 + 0.002 * f64::from(b);
        let pts: Vec<Point3<f64>> = (0..64)
            .map(|i| corner + Vector3::new(f64::from(i % 4), f64::from((i / 4) % 4), f64::from(i / 16)) * h)
            .collect();
        let mut w = vec![0.0; pts.len()];
        fast_half.eval_block(&pts, &mut w);
        for (p, w) in pts.iter().zip(&w) {
            block_worst = block_worst.max((w - winding_number_naive(&half, p)).abs());
        }
    }
    assert!(block_worst < 0.05, "largest block far-field error {block_worst}");
}

/// On a unit-square grid every opposite edge and every edge continuation is parallel.
#[test]
fn square_grid_has_oep_and_efc_one() {
    let g = grid(&GridParams {
        size: [7.0, 3.0],
        segments: [7, 3],
    })
    .unwrap();
    let flow = edge_flow_continuity(&g);
    assert!((opposite_edge_parallelism(&g).unwrap() - 1.0).abs() < 1e-12);
    assert!((flow.efc.unwrap() - 1.0).abs() < 1e-12);
    assert!((flow.efc_cross.unwrap() - 1.0).abs() < 1e-12);
    // 7·3 quads share 6·3 + 7·2 interior edges.
    assert_eq!(flow.n_quad_edges, 18 + 14);
    // At a valence-3 vertex (the corners of a box) the crossing edges meet at 90°: cos = 0.
    let b = unit_box([1, 1, 1]);
    let flow = edge_flow_continuity(&b);
    assert!(flow.efc_cross.unwrap().abs() < 1e-12);
    assert!((flow.efc.unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn quad_mesh_against_itself_is_perfect() {
    let b = box_mesh(&BoxParams {
        size: [2.0, 1.0, 0.6],
        segments: [6, 3, 2],
    })
    .unwrap();
    let c = cylinder(&CylinderParams {
        radius: 0.8,
        height: 1.5,
        radial: 16,
        rings: 4,
    })
    .unwrap();
    let config = EvalConfig::default();
    for (m, n_long, n_loop) in [(&b, 12, 0), (&c, 0, 2)] {
        let e = evaluate(m, Some(m), &config).unwrap();
        assert_eq!((e.cd, e.hd, e.iou), (Some(0.0), Some(0.0), Some(1.0)));
        let efr = e.edge_flow_ratio.as_ref().unwrap();
        assert_eq!((efr.n_long, efr.n_loop), (n_long, n_loop));
        assert!((e.efr.unwrap() - 1.0).abs() < 1e-9, "EFR {:?}", e.efr);
    }
    let exact = ChamferConfig {
        estimator: Estimator::PointToSurface,
        n_samples: 20_000,
        ..Default::default()
    };
    let d = chamfer_hausdorff(&b, &b, &exact).unwrap();
    assert!(d.hd < 1e-12);
}

/// The box has 12 feature lines. Moving the interior vertices of one box edge inward (off every
/// feature line) leaves that line without any near chain: its score is 0, the others keep 1,
/// so EFR drops by exactly one twelfth.
#[test]
fn removing_one_feature_line_drops_efr_by_its_share() {
    let gt = box_mesh(&BoxParams {
        size: [2.0, 2.0, 2.0],
        segments: [8, 8, 8],
    })
    .unwrap();
    let lines = feature_lines(&gt, &EfrConfig::default());
    assert_eq!(lines.len(), 12);
    assert!(
        lines
            .iter()
            .all(|l| l.kind == FeatureKind::Long && l.vertices.len() == 9)
    );
    let edge = &lines[0].vertices;
    let interior: Vec<u32> = edge[1..edge.len() - 1].to_vec();
    let mut positions = gt.positions().to_vec();
    for &v in &interior {
        let p = positions[v as usize];
        // Towards the centre along the two axes the edge does not run along.
        let mut q = p;
        for k in 0..3 {
            if (p[k].abs() - 1.0).abs() < 1e-12 {
                q[k] = p[k] * 0.7;
            }
        }
        positions[v as usize] = q;
    }
    let pred = PolyMesh::new(positions, gt.faces().map(<[u32]>::to_vec).collect()).unwrap();
    let efr = edge_flow_ratio(&pred, &gt, &EfrConfig::default()).unwrap();
    assert!(
        (efr.efr.unwrap() - 11.0 / 12.0).abs() < 1e-12,
        "EFR {:?}",
        efr.efr
    );
    assert_eq!(efr.features[0].score, 0.0);
    // A random split of half the quads keeps every box edge: EFR stays 1.
    let split = split_quads(&gt, 5).unwrap();
    assert!(
        (edge_flow_ratio(&split, &gt, &EfrConfig::default())
            .unwrap()
            .efr
            .unwrap()
            - 1.0)
            .abs()
            < 1e-12
    );
}

/// The k-d tree answers are the O(N²) loop's, bit for bit (its queries run in tree order,
/// each from the previous answer, in runs of 1,024: the larger sets span several runs).
#[test]
fn kdtree_chamfer_matches_brute_force() {
    let a = torus(&TorusParams {
        major_radius: 1.0,
        minor_radius: 0.3,
        major_segments: 20,
        minor_segments: 10,
    })
    .unwrap();
    let b = shifted(&geodesic_sphere(5).unwrap(), [0.3, 0.0, 0.1]);
    for seed in 0..5 {
        let sa = sample_surface(
            &a,
            &SampleConfig {
                n_points: 700 + seed as usize * 631,
                seed,
            },
        )
        .unwrap()
        .points;
        let sb = sample_surface(
            &b,
            &SampleConfig {
                n_points: 500,
                seed: seed + 100,
            },
        )
        .unwrap()
        .points;
        let fast = point_cloud_distance(&sa, &sb).unwrap();
        let naive = point_cloud_distance_naive(&sa, &sb).unwrap();
        for (x, y) in [
            (fast.cd, naive.cd),
            (fast.hd, naive.hd),
            (fast.cd_squared, naive.cd_squared),
        ] {
            assert_eq!(x.to_bits(), y.to_bits(), "{x} vs {y}");
        }
        // The exact estimator against the BVH's naive scan.
        let exact = point_surface_distance(&sa, tris(&a), &sb, tris(&b)).unwrap();
        let (bvh_a, bvh_b) = (Bvh::build(tris(&a)), Bvh::build(tris(&b)));
        let hd_naive = sa
            .iter()
            .map(|p| bvh_b.distance_naive(p))
            .chain(sb.iter().map(|p| bvh_a.distance_naive(p)))
            .fold(0.0, f64::max);
        assert!((exact.hd - hd_naive).abs() <= 1e-12);
    }
}

#[test]
fn bad_input_gets_a_typed_error() {
    let b = unit_box([1, 1, 1]);
    // Meshes cannot hold NaN (ql-mesh rejects it); point sets can.
    let mut points = sample_surface(
        &b,
        &SampleConfig {
            n_points: 10,
            seed: 0,
        },
    )
    .unwrap()
    .points;
    let good = points.clone();
    points[5].y = f64::NAN;
    let err = point_cloud_distance(&good, &points).unwrap_err();
    assert!(
        matches!(
            err,
            EvalError::Degenerate {
                which: Which::Gt,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        "ground-truth mesh: sample 5 has a non-finite coordinate"
    );
    assert!(point_cloud_distance(&[], &good).is_err());
    let no_faces = PolyMesh::new(b.positions().to_vec(), Vec::new()).unwrap();
    let err = chamfer_hausdorff(&no_faces, &b, &ChamferConfig::default()).unwrap_err();
    assert!(
        matches!(
            err,
            EvalError::Mesh {
                which: Which::Pred,
                ..
            }
        ),
        "{err}"
    );
    let err = chamfer_hausdorff(
        &b,
        &b,
        &ChamferConfig {
            n_samples: 0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(
        err,
        EvalError::InvalidConfig {
            field: "n_samples",
            ..
        }
    ));
    let err = volume_iou(
        &b,
        &b,
        &IouConfig {
            resolution: 0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(
        err,
        EvalError::InvalidConfig {
            field: "resolution",
            ..
        }
    ));
    let err = edge_flow_ratio(
        &b,
        &b,
        &EfrConfig {
            tau: -1.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, EvalError::InvalidConfig { field: "tau", .. }));
    // Quality figures never fail, even on a mesh without faces.
    assert_eq!(quality(&no_faces).n_faces, 0);
    // A flat mesh encloses no volume: IoU is undefined, not NaN.
    let g = grid(&GridParams {
        size: [1.0, 1.0],
        segments: [2, 2],
    })
    .unwrap();
    assert_eq!(
        volume_iou(
            &g,
            &g,
            &IouConfig {
                resolution: 8,
                ..Default::default()
            }
        )
        .unwrap()
        .iou,
        None
    );
}

#[test]
fn quality_flags() {
    let b = unit_box([2, 2, 2]);
    let q = quality(&b);
    assert_eq!(q.valence_histogram[3], 8);
    assert!(
        (q.min_angle_deg.unwrap() - 90.0).abs() < 1e-9
            && (q.max_angle_deg.unwrap() - 90.0).abs() < 1e-9
    );
    assert!((q.aspect_ratio.unwrap().max - 1.0).abs() < 1e-12);
    assert!(q.planarity.unwrap().max < 1e-12);
    // Reverse one face: one flipped face, no longer watertight (orientation conflicts), still
    // manifold.
    let mut faces: Vec<Vec<u32>> = b.faces().map(<[u32]>::to_vec).collect();
    faces[3].reverse();
    let flipped = PolyMesh::new(b.positions().to_vec(), faces).unwrap();
    let q = quality(&flipped);
    assert_eq!(q.flipped_faces, 1);
    assert!(!q.watertight && q.manifold);
    // An open grid has boundary and is not watertight.
    let g = quality(
        &grid(&GridParams {
            size: [3.0, 2.0],
            segments: [3, 2],
        })
        .unwrap(),
    );
    assert!(!g.watertight && g.manifold);
    assert_eq!((g.singular_interior, g.boundary_edges), (0, 10));
    // Corners of a grid have valence 2 (boundary singular); edge vertices valence 3 are regular.
    assert_eq!(g.singular_boundary, 4);
    // Two cubes sharing one corner vertex: that vertex is not manifold.
    let a = unit_box([1, 1, 1]);
    let b = shifted(&a, [1.0, 1.0, 1.0]);
    let mut positions = a.positions().to_vec();
    let corner = positions
        .iter()
        .position(|p| *p == Point3::new(0.5, 0.5, 0.5))
        .unwrap() as u32;
    let mut faces: Vec<Vec<u32>> = a.faces().map(<[u32]>::to_vec).collect();
    let base = positions.len() as u32;
    positions.extend_from_slice(b.positions());
    let shared = b
        .positions()
        .iter()
        .position(|p| *p == Point3::new(0.5, 0.5, 0.5))
        .unwrap() as u32;
    faces.extend(b.faces().map(|f| {
        f.iter()
            .map(|&v| if v == shared { corner } else { v + base })
            .collect()
    }));
    let q = quality(&PolyMesh::new(positions, faces).unwrap());
    assert_eq!(
        (q.nonmanifold_vertices, q.manifold, q.nonmanifold_edges),
        (1, false, 0)
    );
}

/// Results do not depend on the number of threads.
#[test]
fn thread_count_independence() {
    let gt = box_mesh(&BoxParams {
        size: [2.0, 1.0, 1.0],
        segments: [8, 4, 4],
    })
    .unwrap();
    let pred = split_quads(&shifted(&gt, [0.01, 0.0, -0.02]), 9).unwrap();
    let config = EvalConfig {
        chamfer: ChamferConfig {
            n_samples: 20_000,
            ..Default::default()
        },
        iou: IouConfig {
            resolution: 48,
            ..Default::default()
        },
        normalize: Normalize::Each,
        ..Default::default()
    };
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut e = pool.install(|| evaluate(&pred, Some(&gt), &config).unwrap());
        e.seconds = Default::default();
        e
    };
    assert_eq!(run(1), run(3));
}

#[test]
fn goldberg_check_accepts_every_small_goldberg_polyhedron_and_rejects_broken_ones() {
    for (m, n) in [(1, 0), (1, 1), (2, 0), (2, 1), (3, 1), (4, 2)] {
        let p = GoldbergParams { m, n };
        let t = p.t() as u32;
        let gp = goldberg(&p).unwrap();
        let check = goldberg_check(&gp);
        assert!(check.is_goldberg(t), "GP({m},{n}): {check:?}");
        assert!(!check.is_goldberg(t + 1), "GP({m},{n}) is not of index {}", t + 1);

        // One face missing: open, and one pentagon or hexagon short.
        let faces: Vec<Vec<u32>> = gp.faces().skip(1).map(<[u32]>::to_vec).collect();
        let open = goldberg_check(&PolyMesh::new(gp.positions().to_vec(), faces.clone()).unwrap());
        assert!(open.boundary_edges > 0 && !open.is_closed_sphere() && !open.is_goldberg(t), "{open:?}");

        // A second copy of the polyhedron: two components, twice the faces.
        let nv = gp.n_vertices() as u32;
        let mut twice: Vec<Vec<u32>> = gp.faces().map(<[u32]>::to_vec).collect();
        twice.extend(gp.faces().map(|f| f.iter().map(|&v| v + nv).collect::<Vec<u32>>()));
        let positions: Vec<_> = gp.positions().iter().chain(gp.positions()).copied().collect();
        let two = goldberg_check(&PolyMesh::new(positions, twice).unwrap());
        assert_eq!((two.components, two.pentagons), (2, 24));
        assert!(!two.is_goldberg(t));
    }
    // Closed and spherical, but not made of pentagons and hexagons: a box.
    let b = goldberg_check(&unit_box([1, 1, 1]));
    assert!(b.is_closed_sphere());
    assert_eq!((b.pentagons, b.hexagons, b.other_faces), (0, 0, 6));
    assert!(!b.is_goldberg(1));
}
