"""``bonsai-bvh bench --queries``: the queries of issue 14 against the peers, in the same run, on
the same rays and points.

Per scene (a real mesh; a binned tree, ``threads`` threads for every library):

* **all hits**: ``n_rays`` rays from a sphere around the scene (radius: the box diagonal) aimed
  at random points of its box, so most cross the scene through and through. Ours
  ``intersect_all`` (each crossing once) and with ``unique=False`` (every face the closed test
  touches, Open3D's semantics) against Open3D's ``RaycastingScene.list_intersections``; the
  number of rays whose hit count differs is recorded.
* **closest point**: ``n_points`` points uniform in the box grown by 10 %: ``closest_point``
  against Open3D's ``compute_closest_points`` (float32) and libigl's
  ``point_mesh_squared_distance`` (float64); agreement is the share of points whose distances
  differ by at most 4 float32 ulps of the scene's largest coordinate.
* **contains**: the same points: ``contains`` (winding number) against Open3D's
  ``compute_occupancy`` (ray parity, ``nsamples=1``); a real scene is rarely closed, so only the
  speed and the share of equal answers are recorded there.
* **refit**: the mesh deformed by a smooth wave of amplitude 1 % of the diagonal (a new phase per
  run); ``refit`` (including the layout it re-derives for the next trace) against a rebuild with
  the same method and the same layout derived (and the build alone), medians of ``repeats``, and
  the SAH ratio the refit reports.

And an **adversarial set** for inside/outside with known answers: points on a lattice aligned with
the vertices and edges of an axis-aligned box and of an integer octahedron (rays along an axis
pass exactly through edges), two overlapping spheres (a non-manifold union), a sphere with a small
hole, and an unwelded box (a triangle soup). Wrong signs of ours (winding, parity), Open3D's
``compute_occupancy`` and trimesh's ``contains`` are counted; points within 1e-6 of the surface
are left out (either answer is right there).

Timings are medians of ``repeats`` runs after a warm-up (JIT compilation excluded); the machine
is shared, so read ratios against the peer in the same run rather than absolute times.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..scenes import icosphere


def _median(fn, repeats):
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _peer(name):
    try:
        if name == "open3d":
            import open3d as o3d

            o3d.t.geometry.RaycastingScene  # noqa: B018
            return o3d
        if name == "igl":
            import igl

            return igl
        if name == "trimesh":
            import trimesh

            return trimesh
    except Exception:  # not installed, or a broken binary
        return None
    return None


def _o3d_scene(o3d, v, f, threads):
    s = o3d.t.geometry.RaycastingScene(nthreads=threads)
    s.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                    o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    s.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32)), nthreads=threads)  # the lazy commit
    return s


# ------------------------------------------------------------------------------------ generated meshes
def lattice_box(n=4):
    """The box [0, n]^3 with unit-square sides (2 triangles each), outward, welded."""
    verts, index, faces = [], {}, []

    def vid(p):
        if p not in index:
            index[p] = len(verts)
            verts.append(p)
        return index[p]

    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        for side in (0, n):
            for i in range(n):
                for j in range(n):
                    q = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        p = [0, 0, 0]
                        p[axis], p[u], p[w] = side, i + di, j + dj
                        q.append(vid(tuple(p)))
                    right = (u, w, axis) in ((0, 1, 2), (1, 2, 0), (2, 0, 1))
                    tris = [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                    if right != (side == n):
                        tris = [t[::-1] for t in tris]
                    faces += tris
    return np.array(verts, np.float32), np.array(faces, np.int32)


def octahedron(n=6):
    """``|x| + |y| + |z| = n`` with integer vertices, outward."""
    index, verts, faces = {}, [], []

    def vid(p):
        p = tuple(int(c) for c in p)
        if p not in index:
            index[p] = len(verts)
            verts.append(p)
        return index[p]

    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                s = np.array([sx, sy, sz])
                flip = sx * sy * sz < 0
                for i in range(n):
                    for j in range(n - i):
                        k = n - i - j
                        a, b, c = vid(s * (i, j, k)), vid(s * (i + 1, j, k - 1)), vid(s * (i, j + 1, k - 1))
                        faces.append([a, c, b] if flip else [a, b, c])
                        if k - 1 >= 1 and j + 1 <= n - i - 1:
                            d = vid(s * (i + 1, j + 1, k - 2))
                            faces.append([b, c, d] if flip else [b, d, c])
    return np.array(verts, np.float32), np.array(faces, np.int32)


def adversarial_cases():
    """``[(name, vertices, faces, points (n, 3) float64, truth (n,) bool)]``, surface points left out."""
    cases = []
    v, f = lattice_box(4)
    g = np.arange(-1, 5.01, 0.5)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    inside = (p > 0).all(1) & (p < 4).all(1)
    on = ((p >= 0).all(1) & (p <= 4).all(1)) & ~inside
    cases.append(("box lattice (axis rays through edges)", v, f, p[~on], inside[~on]))
    sv, sf = v[f].reshape(-1, 3), np.arange(3 * len(f), dtype=np.int32).reshape(-1, 3)
    cases.append(("unwelded box (soup)", sv, sf, p[~on], inside[~on]))
    v, f = octahedron(6)
    g = np.arange(-7, 7.01, 1.0)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    l1 = np.abs(p).sum(1)
    cases.append(("octahedron lattice (vertices on axis rays)", v, f, p[l1 != 6], l1[l1 != 6] < 6))
    rng = np.random.default_rng(5)
    a_v, a_f = icosphere(3)
    b_v, b_f = icosphere(3, center=(0.8, 0, 0))
    v = np.concatenate([a_v, b_v])
    f = np.concatenate([a_f, b_f + len(a_v)])
    p = rng.random((20000, 3)) * [3.6, 2.4, 2.4] - [1.2, 1.2, 1.2]
    ra = np.linalg.norm(p, axis=1)
    rb = np.linalg.norm(p - [0.8, 0, 0], axis=1)
    keep = (np.abs(ra - 1) > 0.02) & (np.abs(rb - 1) > 0.02)
    cases.append(("two overlapping spheres (non-manifold)", v, f, p[keep], ((ra < 1) | (rb < 1))[keep]))
    v, f = icosphere(3)
    hole = v[f].mean(1)[:, 2] > 0.97
    p = rng.random((20000, 3)) * 2.4 - 1.2
    r = np.linalg.norm(p, axis=1)
    keep = (r < 0.8) | (r > 1.2)
    cases.append(("sphere with a small hole (open)", v, f[~hole], p[keep], r[keep] < 1))
    return cases


def adversarial(threads: int = 2, log=print) -> list[dict]:
    from ..api import build

    o3d, tm = _peer("open3d"), _peer("trimesh")
    rows = []
    for name, v, f, p, truth in adversarial_cases():
        bvh = build(v, f)
        row = {"case": name, "points": int(len(p)), "triangles": int(len(f))}
        row["ours_winding_wrong"] = int((bvh.contains(p, n_threads=threads) != truth).sum())
        row["ours_parity_wrong"] = int((bvh.contains(p, method="parity", n_threads=threads) != truth).sum())
        if o3d is not None:
            s = _o3d_scene(o3d, v, f, threads)
            occ = s.compute_occupancy(o3d.core.Tensor(p.astype(np.float32)), nthreads=threads).numpy() > 0.5
            row["open3d_wrong"] = int((occ != truth).sum())
        if tm is not None:
            try:
                mesh = tm.Trimesh(v, f, process=False)
                row["trimesh_wrong"] = int((np.asarray(mesh.contains(p)) != truth).sum())
            except Exception as exc:  # rtree missing, or trimesh gave up
                row["trimesh_wrong"] = f"failed: {type(exc).__name__}"
        log(f"  adversarial {name}: {row}")
        rows.append(row)
    return rows


def _rays_through(lo, hi, n, rng):
    diag = float(np.linalg.norm(hi - lo))
    c = (lo + hi) / 2
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = c + u * diag
    tgt = lo + rng.random((n, 3)) * (hi - lo)
    return o.astype(np.float32), (tgt - o).astype(np.float32)


def _deform(v, lo, hi, diag, phase):
    """A smooth deformation (a travelling wave of amplitude 1 % of the diagonal), as a simulation
    moves a mesh between frames."""
    x = (v.astype(np.float64) - lo) / np.maximum(hi - lo, 1e-30)
    w = 2 * np.pi * (x + 0.1 * phase)
    disp = 0.01 * diag * np.stack([np.sin(w[:, 1]), np.sin(w[:, 2]), np.sin(w[:, 0])], 1)
    return (v + disp).astype(np.float32)


def bench_scene(path: str, threads: int = 2, n_rays: int = 250_000, n_points: int = 100_000, repeats: int = 3,
                method: str = "binned", log=print) -> dict:
    from ..api import build
    from ..io import load_mesh

    mesh = load_mesh(path)
    v, f = mesh.vertices, mesh.faces
    lo, hi = mesh.bounds().astype(np.float64)
    diag = float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(14)
    o, d = _rays_through(lo, hi, n_rays, rng)
    pts = lo - 0.05 * (hi - lo) + rng.random((n_points, 3)) * 1.1 * (hi - lo)
    bvh = build(mesh, method=method, n_threads=threads)
    out = {"scene": Path(path).name, "triangles": int(len(f)), "method": method, "threads": threads,
           "rays": n_rays, "points": n_points}
    o3d, igl = _peer("open3d"), _peer("igl")
    log(f"{out['scene']}: {len(f):,} triangles, {threads} threads")

    # all hits
    ah = bvh.intersect_all(o, d, n_threads=threads)
    ah_all = bvh.intersect_all(o, d, unique=False, n_threads=threads)
    r = {"ours_seconds": _median(lambda: bvh.intersect_all(o, d, n_threads=threads), repeats),
         "ours_every_face_seconds": _median(lambda: bvh.intersect_all(o, d, unique=False, n_threads=threads), repeats),
         "ours_count_seconds": _median(lambda: bvh.count(o, d, n_threads=threads), repeats),
         "hits": int(ah.offsets[-1]), "mean_hits_per_ray": float(ah.counts.mean()),
         "max_hits_per_ray": int(ah.counts.max())}
    if o3d is not None:
        s = _o3d_scene(o3d, v, f, threads)
        rays = o3d.core.Tensor(np.hstack([o, d]).astype(np.float32))
        t0 = time.perf_counter()
        li = s.list_intersections(rays, nthreads=threads)
        first = time.perf_counter() - t0
        peer_reps = 1 if first > 5 else repeats
        r["open3d_seconds"] = min(first, _median(lambda: s.list_intersections(rays, nthreads=threads), peer_reps)) \
            if peer_reps > 1 else first
        splits = li["ray_splits"].numpy().astype(np.int64)
        cnt = np.diff(splits)
        r["open3d_hits"] = int(splits[-1])
        r["rays_count_differs_from_open3d_every_face"] = int((cnt != ah_all.counts).sum())
        r["rays_count_differs_from_open3d_unique"] = int((cnt != ah.counts).sum())
        r["speedup_vs_open3d"] = r["open3d_seconds"] / r["ours_seconds"]
    out["intersect_all"] = r
    log(f"  intersect_all: {r}")

    # closest point
    cp = bvh.closest_point(pts, n_threads=threads)
    ulp = 4 * float(np.finfo(np.float32).eps) * float(np.abs(np.concatenate([lo, hi])).max())
    r = {"ours_seconds": _median(lambda: bvh.closest_point(pts, n_threads=threads), repeats), "tolerance": ulp}
    if o3d is not None:
        s = _o3d_scene(o3d, v, f, threads)
        q = o3d.core.Tensor(pts.astype(np.float32))
        res = s.compute_closest_points(q, nthreads=threads)
        r["open3d_seconds"] = _median(lambda: s.compute_closest_points(q, nthreads=threads), repeats)
        dp = np.linalg.norm(res["points"].numpy().astype(np.float64) - pts, axis=1)
        r["open3d_agree"] = float((np.abs(dp - cp.distance) <= ulp).mean())
        r["open3d_max_abs_diff"] = float(np.abs(dp - cp.distance).max())
        r["speedup_vs_open3d"] = r["open3d_seconds"] / r["ours_seconds"]
    if igl is not None:
        v64, f64 = v.astype(np.float64), f.astype(np.int64)
        d2, _, _ = igl.point_mesh_squared_distance(pts, v64, f64)
        r["igl_seconds"] = _median(lambda: igl.point_mesh_squared_distance(pts, v64, f64), repeats)
        di = np.sqrt(d2)
        r["igl_agree"] = float((np.abs(di - cp.distance) <= ulp).mean())
        r["igl_max_abs_diff"] = float(np.abs(di - cp.distance).max())
        r["speedup_vs_igl"] = r["igl_seconds"] / r["ours_seconds"]
    out["closest_point"] = r
    log(f"  closest_point: {r}")

    # contains
    ins = bvh.contains(pts, n_threads=threads)
    r = {"ours_seconds": _median(lambda: bvh.contains(pts, n_threads=threads), repeats),
         "ours_parity_seconds": _median(lambda: bvh.contains(pts, method="parity", n_threads=threads), repeats),
         "inside_share": float(ins.mean())}
    if o3d is not None:
        s = _o3d_scene(o3d, v, f, threads)
        q = o3d.core.Tensor(pts.astype(np.float32))
        occ = s.compute_occupancy(q, nthreads=threads).numpy() > 0.5
        r["open3d_seconds"] = _median(lambda: s.compute_occupancy(q, nthreads=threads), repeats)
        r["open3d_agree"] = float((occ == ins).mean())
        r["speedup_vs_open3d"] = r["open3d_seconds"] / r["ours_seconds"]
    out["contains"] = r
    log(f"  contains: {r}")

    # refit against a rebuild of the same method
    rows = []
    for m in (method, "bonsai", "sbvh"):
        b = build(mesh, method=m, n_threads=threads)
        b.intersect(o[:1000], d[:1000], n_threads=threads)  # a layout refit must re-derive
        moved = [_deform(v, lo, hi, diag, phase) for phase in range(max(1, repeats) + 1)]
        b.refit(moved[0], n_threads=threads)  # warm-up
        ts, reps = [], []
        for mv in moved[1:]:
            t0 = time.perf_counter()
            reps.append(b.refit(mv, n_threads=threads))
            b.intersect(o[:1], d[:1], n_threads=threads)  # whatever the tracer still has to derive
            ts.append(time.perf_counter() - t0)
        rebuild = _median(lambda: build(moved[-1], f, method=m, n_threads=threads), repeats)
        # like for like: until the first ray can be traced (a new tree derives its traced layout then)
        rebuild_layout = _median(lambda: build(moved[-1], f, method=m, n_threads=threads).intersect(
            o[:1], d[:1], n_threads=threads), repeats)
        refit_s = float(np.median(ts))
        rows.append({"method": m, "refit_seconds": refit_s, "rebuild_seconds": rebuild,
                     "rebuild_with_layout_seconds": rebuild_layout, "rebuild_over_refit": rebuild_layout / refit_s,
                     "sah_ratio": reps[-1]["sah_ratio"]})
        log(f"  refit {rows[-1]}")
    out["refit"] = rows
    return out


def run(paths, threads: int = 2, out_dir=None, repeats: int = 3, n_rays: int = 250_000, n_points: int = 100_000,
        log=print) -> dict:
    """Every scene in ``paths`` and the adversarial set; writes ``queries.json`` into ``out_dir``."""
    import numba

    from ..bench.suite import machine

    res = {"machine": machine(), "threads": threads, "load_average_before": list(os.getloadavg()),
           "scenes": [bench_scene(p, threads, n_rays, n_points, repeats, log=log) for p in paths],
           "adversarial": adversarial(threads, log=log), "numba_threads": numba.get_num_threads()}
    res["load_average_after"] = list(os.getloadavg())
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "queries.json").write_text(json.dumps(res, indent=2))
    return res


def table(res: dict) -> str:
    """A plain-text summary of :func:`run`'s result."""
    lines = []
    for sc in res["scenes"]:
        a, c, k = sc["intersect_all"], sc["closest_point"], sc["contains"]
        lines.append(f"{sc['scene']} ({sc['triangles']:,} triangles, {sc['threads']} threads)")
        lines.append(f"  intersect_all {sc['rays']:,} rays: ours {a['ours_seconds']:.3f} s, every face "
                     f"{a['ours_every_face_seconds']:.3f} s, count {a['ours_count_seconds']:.3f} s"
                     + (f"; Open3D {a['open3d_seconds']:.3f} s (x{a['speedup_vs_open3d']:.1f})" if "open3d_seconds" in a
                        else ""))
        lines.append(f"  closest_point {sc['points']:,} points: ours {c['ours_seconds']:.3f} s"
                     + (f"; Open3D {c['open3d_seconds']:.3f} s (x{c['speedup_vs_open3d']:.2f}, agree "
                        f"{c['open3d_agree']:.4f})" if "open3d_seconds" in c else "")
                     + (f"; libigl {c['igl_seconds']:.3f} s (x{c['speedup_vs_igl']:.2f}, agree {c['igl_agree']:.4f})"
                        if "igl_seconds" in c else ""))
        lines.append(f"  contains: ours {k['ours_seconds']:.3f} s (parity {k['ours_parity_seconds']:.3f} s)"
                     + (f"; Open3D occupancy {k['open3d_seconds']:.3f} s (x{k['speedup_vs_open3d']:.2f})"
                        if "open3d_seconds" in k else ""))
        for r in sc["refit"]:
            lines.append(f"  refit {r['method']}: {r['refit_seconds'] * 1e3:.1f} ms; rebuild "
                         f"{r['rebuild_seconds'] * 1e3:.1f} ms, with the traced layout "
                         f"{r['rebuild_with_layout_seconds'] * 1e3:.1f} ms (x{r['rebuild_over_refit']:.1f}); "
                         f"SAH ratio {r['sah_ratio']:.3f}")
    lines.append("adversarial inside/outside (wrong signs):")
    for r in res["adversarial"]:
        lines.append(f"  {r['case']}: {r['points']} points; ours winding {r['ours_winding_wrong']}, parity "
                     f"{r['ours_parity_wrong']}; Open3D {r.get('open3d_wrong', '-')}; trimesh "
                     f"{r.get('trimesh_wrong', '-')}")
    return "\n".join(lines)
