"""Bonsai's parameters on the real scenes: mini-tree size T (512 ... 8192 and "auto") and the
pruning variants (threshold 0.95, none, the repeat-until-10x rule), with SAH, build time and ray
throughput, to choose the defaults by measurement.

    python benchmarks/bench_bonsai_params.py [SCENE ...] [--json out.json]

Build time: median of 3 after a warm-up, 2 threads. Rays: 512x512 primary rays framing the scene
and 2^18 random rays in its box, closest hit; Mrays/s is the best of 3.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import bonsai_bvh
from bonsai_bvh.rays import frame_scene, random_rays

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def rate(bvh, o, d):
    bvh.intersect(o, d)
    best = min(_timed(lambda: bvh.intersect(o, d)) for _ in range(3))
    return len(o) / best / 1e6


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run(path, variants):
    mesh = bonsai_bvh.load_mesh(path)
    lo, hi = mesh.bounds()
    o, d = frame_scene(lo, hi, 512, 512).rays()
    ro, rd = random_rays(lo, hi, 1 << 18, np.random.default_rng(0))
    rows = []
    for method, kw in variants:
        bonsai_bvh.build(mesh, method=method, n_threads=2, **kw)
        builds = [bonsai_bvh.build(mesh, method=method, n_threads=2, **kw) for _ in range(3)]
        bvh = builds[-1]
        row = {"method": method, "options": {k: (str(v) if v == float("inf") else v) for k, v in kw.items()},
               "build_ms": float(np.median([b.build_seconds for b in builds]) * 1e3), "sah": bvh.sah(),
               "primary_mrays": rate(bvh, o, d), "random_mrays": rate(bvh, ro, rd),
               "stats": {k: bvh.build_stats.get(k) for k in ("mini_tree_size", "mini_trees", "top_tree_leaves",
                                                              "pruned_nodes")}}
        rows.append(row)
        print(f"  {method:7s} {json.dumps(row['options']):48s} build {row['build_ms']:8.1f} ms  SAH {row['sah']:8.2f}"
              f"  primary {row['primary_mrays']:6.2f}  random {row['random_mrays']:6.2f} Mrays/s  {row['stats']}",
              flush=True)
    return {"scene": Path(path).name, "triangles": mesh.n_triangles, "rows": rows}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="*")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    paths = a.scenes or sorted(str(p) for p in SCENES.iterdir() if p.suffix in (".gz", ".json"))
    variants = [("sweep", {})] + [("bonsai", {"mini_tree_size": t}) for t in (512, 1024, 2048, 4096, 8192)]
    variants += [("bonsai", {}), ("bonsai", {"pruning_threshold": float("inf")}), ("bonsai", {"pruning_repeat": True})]
    out = []
    for p in paths:
        print(Path(p).name, flush=True)
        out.append(run(p, variants))
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
