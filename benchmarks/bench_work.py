"""Trace work per ray of every builder on every scene: node visits + triangle tests (4-wide BVH),
for primary, AO (any hit) and diffuse rays. Deterministic, so it compares tree quality where the
timings of a shared machine are too noisy to.

    python benchmarks/bench_work.py [SCENE ...] [--size 256] [--view auto|inside|outside] [--json out.json] [--markdown]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import bonsai_bvh
from bonsai_bvh.bench.report import WORK_SETS, work_markdown
from bonsai_bvh.bench.suite import make_rays
from bonsai_bvh.views import VIEWS

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def work(bvh, rays):
    """Node visits + triangle tests per ray for each of ``report.WORK_SETS`` (as the bench records)."""
    out = []
    for name, kind in WORK_SETS:
        o, d, tmax = rays[name]
        st = bvh.traversal_stats(o, d, t_max=tmax, any_hit=kind == "any")
        out.append(st["mean_node_visits"] + st["mean_triangle_tests"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="*")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json")
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--view", choices=VIEWS, default="auto",
                    help="camera as in `bonsai-bvh bench --view` (default auto: inside a room when there is one)")
    a = ap.parse_args(argv)
    paths = a.scenes or sorted(str(p) for p in SCENES.iterdir() if p.suffix in (".gz", ".json"))
    methods = bonsai_bvh.methods()
    rows = []
    for p in paths:
        mesh = bonsai_bvh.load_mesh(p)
        rays = make_rays(mesh, a.size, 0.1, view=a.view)
        res = {"scene": Path(p).name, "triangles": mesh.n_triangles, "view": rays["view"]["kind"], "methods": {}}
        for m in methods:
            bvh = bonsai_bvh.build(mesh, method=m)
            res["methods"][m] = {"sah": bvh.sah(), "work": work(bvh, rays),
                                 "references_per_triangle": bvh.n_references / bvh.n_triangles}
        rows.append(res)
        print(res["scene"], {m: [round(x, 2) for x in v["work"]] for m, v in res["methods"].items()}, flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1))
    if a.markdown:
        print(work_markdown(rows, methods))



if __name__ == "__main__":
    main()
