"""PyMeshLab's tri-to-quad filter, timed: the anchor of `cargo xtask bench tri2quad --python`.

Usage: python pymeshlab_tri2quad.py IN.obj OUT.obj; prints {"seconds": ...} as JSON.
"""
import json
import sys
import time

import pymeshlab

ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
start = time.perf_counter()
ms.meshing_tri_to_quad_dominant(level=2)
seconds = time.perf_counter() - start
ms.save_current_mesh(sys.argv[2], save_polygonal=True)
print(json.dumps({"seconds": seconds}))
