"""The closest point on the mesh to each query point (``BVH.closest_point``).

A traversal of the wide BVH ordered by box distance: the children of a node whose boxes are no
farther than the best squared distance so far are pushed far to near, so the nearest box is opened
first, and an entry popped farther than the best is skipped. The point-triangle distance is
Ericson's region test (Real-Time Collision Detection, 5.1.5) in float64 (degenerate triangles fall
back to their three edges), so the result does not depend on the visiting order: ties in the
distance go to the smallest face id, whatever the builder, layout or thread count.

Query points are float64; box distances are computed in float64 from the float32 boxes (exact
enough that no box holding the closest point is skipped).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, parallel_kernel
from ..kernels.tasks import new_counter, next_block, workers
from ._common import BLOCK, chunks


@inline
def _segment(ax, ay, az, bx, by, bz, px, py, pz):
    """Closest point of segment ``ab`` to ``p``: parameter ``s`` in [0, 1] and squared distance."""
    ex = bx - ax
    ey = by - ay
    ez = bz - az
    ee = ex * ex + ey * ey + ez * ez
    s = 0.0
    if ee > 0.0:
        s = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / ee
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    qx = ax + s * ex - px
    qy = ay + s * ey - py
    qz = az + s * ez - pz
    return s, qx * qx + qy * qy + qz * qz


@inline
def point_triangle(tri, r, px, py, pz):
    """Closest point of triangle row ``r`` of ``tri`` ((R, 9) float32) to ``p`` (float64).

    Returns ``(d2, u, v, qx, qy, qz)``: the squared distance, the barycentric coordinates of the
    closest point and the point itself, ``Q = (1 - u - v) v0 + u v1 + v v2``.
    """
    ax = np.float64(tri[r, 0])
    ay = np.float64(tri[r, 1])
    az = np.float64(tri[r, 2])
    bx = np.float64(tri[r, 3])
    by = np.float64(tri[r, 4])
    bz = np.float64(tri[r, 5])
    cx = np.float64(tri[r, 6])
    cy = np.float64(tri[r, 7])
    cz = np.float64(tri[r, 8])
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    apx = px - ax
    apy = py - ay
    apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    u = 0.0
    v = 0.0
    done = False
    if d1 <= 0.0 and d2 <= 0.0:
        done = True  # vertex a
    if not done:
        bpx = px - bx
        bpy = py - by
        bpz = pz - bz
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        if d3 >= 0.0 and d4 <= d3:
            u = 1.0
            done = True  # vertex b
        if not done:
            vc = d1 * d4 - d3 * d2
            if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
                u = d1 / (d1 - d3)
                done = True  # edge ab
            if not done:
                cpx = px - cx
                cpy = py - cy
                cpz = pz - cz
                d5 = abx * cpx + aby * cpy + abz * cpz
                d6 = acx * cpx + acy * cpy + acz * cpz
                if d6 >= 0.0 and d5 <= d6:
                    v = 1.0
                    done = True  # vertex c
                if not done:
                    vb = d5 * d2 - d1 * d6
                    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
                        v = d2 / (d2 - d6)
                        done = True  # edge ac
                    if not done:
                        va = d3 * d6 - d5 * d4
                        e43 = d4 - d3
                        e56 = d5 - d6
                        if va <= 0.0 and e43 >= 0.0 and e56 >= 0.0 and e43 + e56 > 0.0:
                            s = e43 / (e43 + e56)
                            u = 1.0 - s
                            v = s
                            done = True  # edge bc
                        if not done:
                            den = va + vb + vc
                            if den > 0.0:
                                u = vb / den
                                v = vc / den
                                done = True  # inside the face
    if not done:
        # a degenerate (or numerically flat) triangle: the nearest of its three edges
        s1, e1 = _segment(ax, ay, az, bx, by, bz, px, py, pz)
        s2, e2 = _segment(ax, ay, az, cx, cy, cz, px, py, pz)
        s3, e3 = _segment(bx, by, bz, cx, cy, cz, px, py, pz)
        u = s1
        v = 0.0
        best = e1
        if e2 < best:
            best = e2
            u = 0.0
            v = s2
        if e3 < best:
            u = 1.0 - s3
            v = s3
    w = 1.0 - u - v
    qx = w * ax + u * bx + v * cx
    qy = w * ay + u * by + v * cy
    qz = w * az + u * bz + v * cz
    ex = qx - px
    ey = qy - py
    ez = qz - pz
    return ex * ex + ey * ey + ez * ez, u, v, qx, qy, qz


@inline
def _box_d2(bounds, node, c, px, py, pz):
    d = 0.0
    lo = np.float64(bounds[node, 0, c])
    hi = np.float64(bounds[node, 3, c])
    e = lo - px if lo > px else (px - hi if px > hi else 0.0)
    d += e * e
    lo = np.float64(bounds[node, 1, c])
    hi = np.float64(bounds[node, 4, c])
    e = lo - py if lo > py else (py - hi if py > hi else 0.0)
    d += e * e
    lo = np.float64(bounds[node, 2, c])
    hi = np.float64(bounds[node, 5, c])
    e = lo - pz if lo > pz else (pz - hi if pz > hi else 0.0)
    d += e * e
    return d


@inline
def closest_one(bounds, child, count, tri, ref_face, px, py, pz, max_d2, st_node, st_cnt, st_d, hit_d, hit_c,
                hit_n):
    """Closest point of the mesh to ``p`` within squared distance ``max_d2``.

    Returns ``(d2, face, u, v, qx, qy, qz)``; ``face = -1``, ``d2 = inf`` and ``q`` NaN when
    nothing is that near.
    ``st_*`` is the stack (``stack_size`` entries), ``hit_*`` scratch for ``W`` children.
    """
    width = child.shape[1]
    best = max_d2
    best_f = -1
    best_u = 0.0
    best_v = 0.0
    bqx = np.nan
    bqy = np.nan
    bqz = np.nan
    st_node[0] = 0
    st_cnt[0] = 0
    st_d[0] = 0.0
    sp = 1
    while sp > 0:
        sp -= 1
        if st_d[sp] > best:
            continue
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                d2, u, v, qx, qy, qz = point_triangle(tri, r, px, py, pz)
                if d2 <= best:
                    f = ref_face[r]
                    if d2 < best or best_f < 0 or f < best_f:
                        best = d2
                        best_f = f
                        best_u = u
                        best_v = v
                        bqx = qx
                        bqy = qy
                        bqz = qz
            continue
        node = st_node[sp]
        nh = 0
        for c in range(width):
            if count[node, c] < 0:
                continue
            d = _box_d2(bounds, node, c, px, py, pz)
            if d <= best:
                j = nh
                while j > 0 and hit_d[j - 1] > d:
                    hit_d[j] = hit_d[j - 1]
                    hit_c[j] = hit_c[j - 1]
                    hit_n[j] = hit_n[j - 1]
                    j -= 1
                hit_d[j] = d
                hit_c[j] = child[node, c]
                hit_n[j] = count[node, c]
                nh += 1
        for j in range(nh - 1, -1, -1):
            st_node[sp] = hit_c[j]
            st_cnt[sp] = hit_n[j]
            st_d[sp] = hit_d[j]
            sp += 1
    if best_f < 0:
        return np.inf, -1, 0.0, 0.0, np.nan, np.nan, np.nan
    return best, best_f, best_u, best_v, bqx, bqy, bqz


@batch_kernel
def _closest_worker(bounds, child, count, tri, ref_face, pts, max_d2, n_stack, block, counter, out_p, out_f, out_u,
                    out_v, out_d):
    """One worker of ``_closest_batch``: blocks of points taken from ``counter`` until none is left."""
    n = pts.shape[0]
    width = child.shape[1]
    st_node = np.empty(n_stack, np.int32)
    st_cnt = np.empty(n_stack, np.int32)
    st_d = np.empty(n_stack, np.float64)
    hit_d = np.empty(width, np.float64)
    hit_c = np.empty(width, np.int32)
    hit_n = np.empty(width, np.int32)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            px = pts[i, 0]
            py = pts[i, 1]
            pz = pts[i, 2]
            d2, f, u, v, qx, qy, qz = closest_one(bounds, child, count, tri, ref_face, px, py, pz, max_d2,
                                                  st_node, st_cnt, st_d, hit_d, hit_c, hit_n)
            out_f[i] = f
            out_u[i] = u
            out_v[i] = v
            out_d[i] = np.sqrt(d2)
            out_p[i, 0] = qx
            out_p[i, 1] = qy
            out_p[i, 2] = qz


@parallel_kernel
def _closest_batch(bounds, child, count, tri, ref_face, pts, max_d2, n_stack, block, out_p, out_f, out_u, out_v,
                   out_d):
    counter = new_counter()
    for _w in prange(workers((pts.shape[0] + block - 1) // block)):
        _closest_worker(bounds, child, count, tri, ref_face, pts, max_d2, n_stack, block, counter, out_p, out_f,
                        out_u, out_v, out_d)


class ClosestPoints(NamedTuple):
    """The closest point on the mesh of each of ``n`` query points.

    Attributes
    ----------
    point : (n, 3) float64
        The closest point, ``(1 - u - v) v0 + u v1 + v v2`` of ``face``; NaN where none was
        within ``max_distance``.
    face : (n,) int32
        The face it lies on (the smallest id among faces at the same distance); -1 for none.
    u, v : (n,) float64
        Its barycentric coordinates; 0 for none.
    distance : (n,) float64
        Euclidean distance from the query point; ``inf`` for none.
    """

    point: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    distance: np.ndarray


def closest_points(wide, tri, ref_face, pts, max_distance: float, n_stack: int, progress=None) -> ClosestPoints:
    """Closest points of the validated ``(n, 3)`` float64 points."""
    n = pts.shape[0]
    out_p = np.empty((n, 3), np.float64)
    out_f = np.empty(n, np.int32)
    out_u = np.empty(n, np.float64)
    out_v = np.empty(n, np.float64)
    out_d = np.empty(n, np.float64)
    max_d2 = np.inf if np.isinf(max_distance) else float(max_distance) ** 2
    for b, e in chunks(n):
        _closest_batch(wide.bounds, wide.child, wide.count, tri, ref_face, pts[b:e], max_d2, n_stack, BLOCK,
                       out_p[b:e], out_f[b:e], out_u[b:e], out_v[b:e], out_d[b:e])
        if progress is not None:
            progress("closest_point", e / n)
    return ClosestPoints(out_p, out_f, out_u, out_v, out_d)
