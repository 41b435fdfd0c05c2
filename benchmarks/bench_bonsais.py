"""Compare builder configurations by deterministic measures: SAH, references per triangle, trace
work per ray (node visits + triangle tests at ``--width``, by default the tracer's own: 8 with
AVX2, else 4) over several views per scene, and build time (median of ``--repeats`` builds after a
warm-up) and the builder's own memory report.

    python benchmarks/bench_bonsais.py [SCENE ...] --config NAME=METHOD[:JSON options] ... \\
        [--size 256] [--views 4] [--repeats 3] [--width 4] [--json out.json]

Each scene's rays (``suite.make_rays`` with ``n_views`` cameras: the chosen one and the same
turned by equal steps about the vertical axis, ``views.camera_set``) are made once and shared by
every configuration. Scenes are names in ``../shared/scenes`` or paths. The issue 13 measurements
in BENCHMARKS.md come from this script (the commands are listed there).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import bonsai_bvh
from bonsai_bvh.bench.report import WORK_SETS
from bonsai_bvh.bench.suite import make_rays

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def scene_paths(names):
    if not names:
        return sorted(str(p) for p in SCENES.iterdir() if p.suffix in (".gz", ".json"))
    out = []
    for n in names:
        p = Path(n)
        if not p.exists():
            hits = sorted(SCENES.glob(n + "*"))
            if not hits:
                raise SystemExit(f"no scene {n!r}")
            p = hits[0]
        out.append(str(p))
    return out


def parse_config(text: str):
    name, _, rest = text.partition("=")
    method, _, opts = rest.partition(":")
    return name, method or name, json.loads(opts) if opts else {}


def work(bvh, rays, width=None):
    """Node visits + triangle tests per ray for each of ``report.WORK_SETS`` (``width``: that of the
    BVH traced, default the tracer's on this machine)."""
    out = []
    kw = {} if width is None else {"width": width}
    for name, kind in WORK_SETS:
        o, d, tmax = rays[name]
        st = bvh.traversal_stats(o, d, t_max=tmax, any_hit=kind == "any", **kw)
        out.append(st["mean_node_visits"] + st["mean_triangle_tests"])
    return out


def measure(mesh, rays, method, options, repeats, width=None):
    bonsai_bvh.build(mesh, method=method, **options)  # warm-up
    times = []
    bvh = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        bvh = bonsai_bvh.build(mesh, method=method, **options)
        times.append(time.perf_counter() - t0)
    st = bvh.build_stats
    mem = {k: v for k, v in st.items() if "bytes" in k}
    return {"sah": bvh.sah(), "references_per_triangle": bvh.n_references / bvh.n_triangles,
            "build_seconds": float(np.median(times)), "work": work(bvh, rays, width), "tree_bytes": bvh.nbytes,
            "memory": mem, "stats": {k: v for k, v in st.items() if isinstance(v, (int, float, bool))}}


def geomean(xs):
    return math.exp(sum(math.log(x) for x in xs) / len(xs))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="*")
    ap.add_argument("--config", action="append", required=True, help="NAME=METHOD[:JSON options]")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--width", type=int, help="BVH width of the work counts (default: the tracer's, 8 with AVX2)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    configs = [parse_config(c) for c in a.config]
    rows = []
    for p in scene_paths(a.scenes):
        mesh = bonsai_bvh.load_mesh(p)
        rays = make_rays(mesh, a.size, 0.1, n_views=a.views)
        res = {"scene": Path(p).name, "triangles": mesh.n_triangles, "views": rays["views"], "configs": {}}
        for name, method, opts in configs:
            r = measure(mesh, rays, method, opts, a.repeats, a.width)
            res["configs"][name] = dict(r, method=method, options=opts)
            print(f"{res['scene'][:22]:>22} {name:>14}: SAH {r['sah']:7.2f} refs {r['references_per_triangle']:.3f} "
                  f"work {' / '.join(f'{w:6.2f}' for w in r['work'])} build {r['build_seconds'] * 1e3:7.1f} ms "
                  f"peak {r['memory'].get('peak_bytes', 0) / 2**20:6.1f} MiB", flush=True)
        rows.append(res)
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1))
    if len(configs) > 1 and rows:
        base = configs[0][0]
        print(f"geometric means against {base}: SAH, refs, work primary / ao / diffuse, build time")
        for name, _, _ in configs:
            def rel(key, i=None):
                def val(c):
                    return c[key] if i is None else c[key][i]
                return geomean([val(r["configs"][name]) / val(r["configs"][base]) for r in rows])
            ws = " / ".join(f"{rel('work', i):.4f}" for i in range(3))
            print(f"{name:>14}: SAH {rel('sah'):.4f}  refs {rel('references_per_triangle'):.4f}  work {ws}  "
                  f"build {rel('build_seconds'):.3f}")


if __name__ == "__main__":
    main()
