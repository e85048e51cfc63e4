"""Anchor figures for `cargo xtask bench eval`: CD/HD with SciPy's cKDTree on the sample
sets quadlink wrote, and voxel IoU with trimesh's `contains` on the same grid.

Usage: trimesh_eval.py A.ply B.ply PRED.obj GT.obj RES
Prints one JSON object. Timings exclude file loading.
"""
import json
import sys
import time

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def read_points(path):
    """Vertices (x, y, z) of a binary little-endian PLY whose vertex properties are doubles."""
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    n = int(next(l for l in header if l.startswith("element vertex")).split()[-1])
    props = [l for l in header if l.startswith("property double")]
    arr = np.frombuffer(data, dtype="<f8", count=n * len(props), offset=end).reshape(n, len(props))
    return arr[:, :3].copy()


def chamfer(a, b):
    t0 = time.perf_counter()
    ta, tb = cKDTree(a), cKDTree(b)
    dab, _ = tb.query(a, workers=-1)
    dba, _ = ta.query(b, workers=-1)
    cd = 0.5 * (dab.mean() + dba.mean())
    hd = max(dab.max(), dba.max())
    return cd, hd, time.perf_counter() - t0


def iou(pred, gt, res):
    lo = np.minimum(pred.bounds[0], gt.bounds[0])
    hi = np.maximum(pred.bounds[1], gt.bounds[1])
    step = (hi - lo) / res
    i = np.arange(res) + 0.5
    z, y, x = np.meshgrid(i, i, i, indexing="ij")
    pts = lo + np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1) * step
    t0 = time.perf_counter()
    # In chunks: `contains` holds several arrays per query point (all 128^3 at once needs
    # more than 17 GB; 65,536 at a time still does).
    chunk = 8192
    a = np.concatenate([pred.contains(pts[i:i + chunk]) for i in range(0, len(pts), chunk)])
    b = np.concatenate([gt.contains(pts[i:i + chunk]) for i in range(0, len(pts), chunk)])
    seconds = time.perf_counter() - t0
    return float((a & b).sum() / max((a | b).sum(), 1)), seconds


def main():
    a, b = read_points(sys.argv[1]), read_points(sys.argv[2])
    pred = trimesh.load(sys.argv[3], force="mesh", process=False)
    gt = trimesh.load(sys.argv[4], force="mesh", process=False)
    res = int(sys.argv[5])
    cd, hd, cd_seconds = chamfer(a, b)
    value, iou_seconds = iou(pred, gt, res)
    print(json.dumps({"cd": cd, "hd": hd, "cd_seconds": cd_seconds, "iou": value, "iou_seconds": iou_seconds,
                      "trimesh": trimesh.__version__}))


if __name__ == "__main__":
    main()
