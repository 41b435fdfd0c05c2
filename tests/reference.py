"""Naive references the library is tested against (numpy only, no BVH, no Numba).

``brute_force_closest`` tests every ray against every triangle with an independent numpy
transcription of the watertight test (Woop, Benthin, Wald 2013), in the same float32 operation
order as the kernel, so the expected ``t`` and ``face`` are bit-for-bit those a correct BVH
traversal must return (ties in ``t`` go to the smallest face id). ``moller_trumbore`` is a float64
cross-check of a different algorithm, for rays far from edges. ``sah_reference`` recomputes the
SAH cost from first principles by walking the tree.
"""

from __future__ import annotations

import numpy as np

f32 = np.float32


def _setup(d):
    dx, dy, dz = (f32(c) for c in d)
    ad = np.abs(np.array([dx, dy, dz], np.float32))
    kz = 0
    if ad[1] > ad[0]:
        kz = 1
        if ad[2] > ad[1]:
            kz = 2
    elif ad[2] > ad[0]:
        kz = 2
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dv = np.array([dx, dy, dz], np.float32)
    if dv[kz] < 0:
        kx, ky = ky, kx
    sx = f32(dv[kx] / dv[kz])
    sy = f32(dv[ky] / dv[kz])
    sz = f32(f32(1.0) / dv[kz])
    return kx, ky, kz, sx, sy, sz


def watertight_all(tri, o, d, t_min, t_max):
    """Watertight test of one ray against all triangles ``tri (F, 3, 3) float32``.

    Returns ``(hit (F,) bool, t (F,) float32, u, v)``.
    """
    kx, ky, kz, sx, sy, sz = _setup(d)
    o = o.astype(np.float32)
    A = tri[:, 0, :] - o
    B = tri[:, 1, :] - o
    C = tri[:, 2, :] - o
    akz, bkz, ckz = A[:, kz], B[:, kz], C[:, kz]
    ax = A[:, kx] - sx * akz
    ay = A[:, ky] - sy * akz
    bx = B[:, kx] - sx * bkz
    by = B[:, ky] - sy * bkz
    cx = C[:, kx] - sx * ckz
    cy = C[:, ky] - sy * ckz
    u = cx * by - cy * bx
    v = ax * cy - ay * cx
    w = bx * ay - by * ax
    z = (u == 0) | (v == 0) | (w == 0)
    if z.any():
        d64 = lambda p, q, r, s: (p.astype(np.float64) * q.astype(np.float64)
                                  - r.astype(np.float64) * s.astype(np.float64)).astype(np.float32)
        u[z] = d64(cx[z], by[z], cy[z], bx[z])
        v[z] = d64(ax[z], cy[z], ay[z], cx[z])
        w[z] = d64(bx[z], ay[z], by[z], ax[z])
    ok = ~(((u < 0) | (v < 0) | (w < 0)) & ((u > 0) | (v > 0) | (w > 0)))
    det = u + v + w
    ok &= det != 0
    ts = u * (sz * akz) + v * (sz * bkz) + w * (sz * ckz)
    with np.errstate(invalid="ignore", over="ignore"):
        lo = f32(t_min) * det
        hi = f32(t_max) * det
        pos = det > 0
        ok &= np.where(pos, ~((ts < lo) | (ts > hi)), ~((ts > lo) | (ts < hi)))
    with np.errstate(divide="ignore", invalid="ignore"):
        rcp = f32(1.0) / det
        t = ts * rcp
        uu = v * rcp
        vv = w * rcp
    ok &= (t >= f32(t_min)) & (t <= f32(t_max))
    if t_min >= 0:
        ok &= ~np.signbit(t)  # -0.0: a hit behind the origin rounded to zero
    return ok, t, uu, vv


def brute_force_closest(vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Closest hit of every ray by testing every triangle. Returns ``(t, face, u, v)`` arrays."""
    tri = np.ascontiguousarray(vertices[faces], dtype=np.float32)
    n = len(origins)
    t_min = np.broadcast_to(np.asarray(t_min, np.float32), (n,))
    t_max = np.broadcast_to(np.asarray(t_max, np.float32), (n,))
    out_t = np.full(n, np.inf, np.float32)
    out_f = np.full(n, -1, np.int32)
    out_u = np.zeros(n, np.float32)
    out_v = np.zeros(n, np.float32)
    for i in range(n):
        ok, t, u, v = watertight_all(tri, origins[i], directions[i], t_min[i], t_max[i])
        if ok.any():
            cand = np.flatnonzero(ok)
            tc = t[cand]
            best = cand[tc == tc.min()].min()  # smallest t, then smallest face id
            out_t[i], out_f[i], out_u[i], out_v[i] = t[best], best, u[best], v[best]
    return out_t, out_f, out_u, out_v


def assert_hits_match(hits, ref, vertices, faces, origins, directions, t_min=0.0, t_max=np.inf, exact=True):
    """Compare BVH hits with ``brute_force_closest``'s ``ref = (t, face, u, v)``.

    ``exact``: face, t, u, v bit-for-bit equal. Otherwise (for coplanar stacks of triangles hit at
    grazing angles, where several faces' hits lie within float error of each other, so the visiting
    order may pick another) hit/miss must agree everywhere, and where the face differs the face
    returned must itself be hit, at the ``t`` returned, within 1e-5 of the scene size of the best.
    """
    rt, rf = ref[0], ref[1]
    if exact:
        np.testing.assert_array_equal(hits.face, rf)
        np.testing.assert_array_equal(hits.t, rt)
        np.testing.assert_array_equal(hits.u, ref[2])
        np.testing.assert_array_equal(hits.v, ref[3])
        return
    np.testing.assert_array_equal(hits.face >= 0, rf >= 0)
    scale = float(np.abs(vertices).max()) + float(np.abs(origins).max())
    tri = np.ascontiguousarray(vertices[faces], dtype=np.float32)
    for i in np.flatnonzero(hits.face != rf):
        ok, t, _, _ = watertight_all(tri[hits.face[i]:hits.face[i] + 1], origins[i], directions[i],
                                     np.float32(np.broadcast_to(t_min, len(origins))[i]),
                                     np.float32(np.broadcast_to(t_max, len(origins))[i]))
        assert ok[0] and t[0] == hits.t[i], f"ray {i}: face {hits.face[i]} is not hit at t={hits.t[i]}"
        dn = float(np.linalg.norm(directions[i]))
        assert abs(float(hits.t[i]) - float(rt[i])) * dn <= 1e-5 * scale, (
            f"ray {i}: t={hits.t[i]} (face {hits.face[i]}) against the best t={rt[i]} (face {rf[i]})")


def brute_force_any(vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Whether each ray hits any triangle in ``[t_min, t_max]``."""
    t, f, _, _ = brute_force_closest(vertices, faces, origins, directions, t_min, t_max)
    return f >= 0


def moller_trumbore(vertices, faces, o, d):
    """float64 Moller-Trumbore closest hit of one ray: ``(t, face)``, ``(inf, -1)`` for a miss."""
    tri = vertices[faces].astype(np.float64)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - tri[:, 0]
        u = (s * p).sum(1) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = (q * e2).sum(1) * inv
    ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0)
    if not ok.any():
        return np.inf, -1
    c = np.flatnonzero(ok)
    j = c[np.argmin(t[c])]
    return t[j], int(j)


def sah_reference(bvh, ct=1.0, ci=1.0):
    """SAH cost by an explicit walk from the root, with full (not half) areas, float64."""
    lower = bvh.nodes.lower.astype(np.float64)
    upper = bvh.nodes.upper.astype(np.float64)

    def area(i):
        d = np.maximum(upper[i] - lower[i], 0)
        return 2 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])

    root = area(0)
    total = 0.0
    stack = [0]
    while stack:
        i = stack.pop()
        a = area(i) / root if root > 0 else 1.0
        c = int(bvh.nodes.count[i])
        if c > 0:
            total += ci * a * c
        else:
            total += ct * a
            f = int(bvh.nodes.first[i])
            stack += [f, f + 1]
    return total
