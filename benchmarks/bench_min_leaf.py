"""min_leaf_size 1 / 2 / 4 on every scene of ../shared/scenes (how the default was chosen).

    python benchmarks/bench_min_leaf.py bonsai [out.json]

For each scene: the build with the traceable structure at width 8 (median of 3), then primary rays
of a 256 x 256 view from ``views.choose_camera``, their diffuse bounces and AO rays (bounces bounded
at 0.1 of the diagonal), each min_leaf_size's trees traced in turn, best of 3 rounds (the SIMD
tracer, the process's threads). Prints each size's build time and rays/s relative to
min_leaf_size=4, per scene and as geometric means.
"""
import sys, time, json, numpy as np, bonsai_bvh, glob
from bonsai_bvh.views import choose_camera
from bonsai_bvh.rays import secondary_rays
method = sys.argv[1]; sizes = (1, 2, 4)
out = []
for path in sorted(glob.glob("../shared/scenes/*.*z")) + sorted(glob.glob("../shared/scenes/*.json")):
    try:
        mesh = bonsai_bvh.load_mesh(path)
    except Exception as e:  # a scene this machine cannot load is named, then skipped
        print(f"skipped {path}: {e}", file=sys.stderr)
        continue
    bv, bt = {}, {}
    for m in sizes:
        ts = []
        for r in range(3):
            t0 = time.perf_counter(); b = bonsai_bvh.build(mesh, method=method, min_leaf_size=m); b.prepare(8); ts.append(time.perf_counter() - t0)
        bv[m], bt[m] = b, float(np.median(ts))
    cam, info = choose_camera(bv[4], *mesh.bounds(), 256, 256, "auto")
    o, d = cam.rays(); h = bv[4].intersect(o, d)
    diag = float(np.linalg.norm(np.subtract(*mesh.bounds()[::-1])))
    so, sd, _ = secondary_rays(mesh.vertices, mesh.faces, o, d, h, np.random.default_rng(1), offset=1e-4 * diag)
    best = {}
    for r in range(3):
        for m, b in bv.items():
            for name, f in (("prim", lambda: b.intersect(o, d)), ("diff", lambda: b.intersect(so, sd)), ("ao", lambda: b.occluded(so, sd, t_max=0.1 * diag))):
                t0 = time.perf_counter(); f(); dt = time.perf_counter() - t0
                best[(m, name)] = min(best.get((m, name), 9), dt)
    row = {"scene": path.split("/")[-1], "build": bt, "trace": {f"{m}/{n}": best[(m, n)] for m in sizes for n in ("prim", "diff", "ao")}}
    out.append(row)
    print(row["scene"][:22].ljust(22), " ".join(f"ml{m}: build {bt[m]/bt[4]:.2f} " + "/".join(f"{best[(4,n)]/best[(m,n)]:.2f}" for n in ("prim","diff","ao")) for m in sizes), flush=True)
json.dump(out, open(sys.argv[2] if len(sys.argv) > 2 else f"min_leaf_{method}.json", "w"), indent=1)
g = lambda x: float(np.exp(np.mean(np.log(x))))
for m in sizes:
    print(f"geomean ml{m}: build x{g([r['build'][m]/r['build'][4] for r in out]):.3f} of ml4; speed", "/".join(f"{g([r['trace'][f'4/{n}']/r['trace'][f'{m}/{n}'] for r in out]):.3f}" for n in ("prim","diff","ao")), "of ml4")
