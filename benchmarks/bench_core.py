"""Build time and primary-ray throughput of every method beside Embree (embreex), in one run.

    python benchmarks/bench_core.py MESH [MESH ...] [--methods sweep,binned] [--threads 1,2]
        [--size 1024] [--repeats 5] [--json out.json]

For each mesh: a pinhole camera framing the scene (``--size`` squared rays). For each method and
thread count: one warm-up build (JIT compilation excluded), then the median of ``--repeats``
builds, and the median of 3 traces of the primary rays (4-wide BVH). Embree is built (the lazy
commit timed, not embreex's element-by-element copy) and traces the same rays on 1 thread and on
``t`` Python threads. The ratios are against Embree at the same thread count: build ``x`` = our
build time / Embree's (lower is better), trace ``x`` = our rays/s / Embree's (higher is better).
"mismatch" is the fraction of rays whose face differs from Embree's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

import numpy as np

import bonsai_bvh
from bonsai_bvh.bench.peers import EmbreeX
from bonsai_bvh.bench.suite import _median_time
from bonsai_bvh.rays import frame_scene


def bench_mesh(path, methods, threads, size, repeats):
    mesh = bonsai_bvh.load_mesh(path)
    lo, hi = mesh.bounds()
    o, d = frame_scene(lo, hi, size, size).rays()
    rows = []
    embree = None
    ok, why = EmbreeX.available()
    if ok:
        peer = EmbreeX()
        peer.build(mesh.vertices, mesh.faces)
        b = float(np.median([peer.build(mesh.vertices, mesh.faces) for _ in range(repeats)]))
        et, ef = peer.intersect(o, d)
        embree = {"build_s": b, "rays_per_s": {}}
        for t in threads:
            embree["rays_per_s"][t] = len(o) / _median_time(lambda: peer.intersect(o, d, threads=t), 3)
        rows.append(("embree", None, b, None, embree["rays_per_s"], None))
    else:
        print(f"  embree skipped: {why}", file=sys.stderr)
    for m in methods:
        for t in threads:
            bonsai_bvh.build(mesh, method=m, n_threads=t)  # warm-up
            builds = [bonsai_bvh.build(mesh, method=m, n_threads=t) for _ in range(repeats)]
            bvh = builds[-1]
            bt = float(np.median([x.build_seconds for x in builds]))
            hits = bvh.intersect(o, d, n_threads=t)
            rate = len(o) / _median_time(lambda: bvh.intersect(o, d, n_threads=t), 3)
            mism = float((hits.face != ef).mean()) if embree else None
            rows.append((m, t, bt, bvh.stats(), {t: rate}, mism))
    return mesh, rows, embree


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("meshes", nargs="+")
    ap.add_argument("--methods", default=",".join(bonsai_bvh.methods()))
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    threads = [int(x) for x in a.threads.split(",")]
    out = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                       "python": platform.python_version(), "numba": __import__("numba").__version__},
           "scenes": []}
    for path in a.meshes:
        mesh, rows, embree = bench_mesh(path, methods, threads, a.size, a.repeats)
        print(f"\n{mesh.name}: {mesh.n_triangles:,} triangles, {a.size}x{a.size} primary rays")
        print(f"{'method':>8} {'thr':>3} {'build ms':>9} {'x Embree':>8} {'SAH':>8} {'Mrays/s':>8} "
              f"{'x Embree':>8} {'mismatch':>8}")
        scene = {"mesh": mesh.name, "triangles": mesh.n_triangles, "rows": []}
        for m, t, bt, st, rate, mism in rows:
            if m == "embree":
                for tt, r in rate.items():
                    print(f"{m:>8} {tt:>3} {bt * 1e3:9.1f} {'':>8} {'':>8} {r / 1e6:8.2f}")
                scene["embree"] = {"build_s": bt, "rays_per_s": rate}
                continue
            r = rate[t]
            bx = f"{bt / embree['build_s']:8.2f}" if embree else f"{'-':>8}"
            tx = f"{r / embree['rays_per_s'][t]:8.2f}" if embree else f"{'-':>8}"
            mm = f"{mism:8.1e}" if mism is not None else f"{'-':>8}"
            print(f"{m:>8} {t:>3} {bt * 1e3:9.1f} {bx} {st['sah']:8.2f} {r / 1e6:8.2f} {tx} {mm}")
            scene["rows"].append({"method": m, "threads": t, "build_s": bt, "rays_per_s": r, "mismatch": mism,
                                  "stats": st})
        out["scenes"].append(scene)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2, default=str)


if __name__ == "__main__":
    main()
