"""networkx's exact maximum-weight matching on a graph dumped by `quadlink tri2quad
--dump-graph`: the reference objective of `cargo xtask bench tri2quad --python`.

Usage: python networkx_matching.py GRAPH.edge; prints {"weight": ..., "seconds": ...} as JSON.
"""
import json
import sys
import time

import networkx as nx

g = nx.Graph()
with open(sys.argv[1]) as f:
    for line in f:
        t = line.split()
        if t and t[0] == "e":
            u, v, w = int(t[1]), int(t[2]), int(t[3])
            if not g.has_edge(u, v) or g[u][v]["weight"] < w:
                g.add_edge(u, v, weight=w)
start = time.perf_counter()
m = nx.max_weight_matching(g, maxcardinality=False)
seconds = time.perf_counter() - start
print(json.dumps({"weight": sum(g[u][v]["weight"] for u, v in m), "seconds": seconds}))
