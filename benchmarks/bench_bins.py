"""Bin counts of the binned builder on every scene of ../shared/scenes (issue 12: "bin counts
re-measured").

    python benchmarks/bench_bins.py [out.json]

For ``n_bins`` 8, 16 and 32 (the default; a node of N references uses min(n_bins, max(4, N / 2))):
the build with its traceable structure at width 8 (median of 3), the SAH, and the rays/s of
primary rays of a 256 x 256 view from ``views.choose_camera`` and their diffuse bounces (best of 3
rounds, the trees traced in turn), each relative to 32 bins, per scene and as geometric means.
"""
import glob
import json
import sys
import time

import numpy as np

import bonsai_bvh
from bonsai_bvh.rays import secondary_rays
from bonsai_bvh.views import choose_camera

BINS = (8, 16, 32)
out = []
for path in sorted(glob.glob("../shared/scenes/*.*z")) + sorted(glob.glob("../shared/scenes/*.json")):
    mesh = bonsai_bvh.load_mesh(path)
    bv, bt = {}, {}
    for nb in BINS:
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            b = bonsai_bvh.build(mesh, method="binned", n_bins=nb)
            b.prepare(8)
            ts.append(time.perf_counter() - t0)
        bv[nb], bt[nb] = b, float(np.median(ts))
    cam, _ = choose_camera(bv[32], *mesh.bounds(), 256, 256, "auto")
    o, d = cam.rays()
    h = bv[32].intersect(o, d)
    diag = float(np.linalg.norm(np.subtract(*mesh.bounds()[::-1])))
    so, sd, _ = secondary_rays(mesh.vertices, mesh.faces, o, d, h, np.random.default_rng(1), offset=1e-4 * diag)
    best = {}
    for _ in range(3):
        for nb, b in bv.items():
            for name, oo, dd in (("prim", o, d), ("diff", so, sd)):
                t0 = time.perf_counter()
                b.intersect(oo, dd)
                best[(nb, name)] = min(best.get((nb, name), np.inf), time.perf_counter() - t0)
    row = {"scene": path.split("/")[-1], "build": bt, "sah": {nb: bv[nb].sah() for nb in BINS},
           "trace": {f"{nb}/{n}": best[(nb, n)] for nb in BINS for n in ("prim", "diff")}}
    out.append(row)
    print(row["scene"][:22].ljust(22), " ".join(
        f"{nb} bins: build {bt[nb] / bt[32]:.2f} SAH {row['sah'][nb] / row['sah'][32]:.4f} rays/s "
        + "/".join(f"{best[(32, n)] / best[(nb, n)]:.2f}" for n in ("prim", "diff")) for nb in BINS[:-1]), flush=True)
if len(sys.argv) > 1:
    json.dump(out, open(sys.argv[1], "w"), indent=1)


def g(x):
    return float(np.exp(np.mean(np.log(x))))


for nb in BINS:
    print(f"geomean {nb} bins: build x{g([r['build'][nb] / r['build'][32] for r in out]):.3f}, "
          f"SAH x{g([r['sah'][nb] / r['sah'][32] for r in out]):.4f}, rays/s "
          + "/".join(f"{g([r['trace'][f'32/{n}'] / r['trace'][f'{nb}/{n}'] for r in out]):.3f}" for n in ("prim", "diff"))
          + " of 32 bins")
