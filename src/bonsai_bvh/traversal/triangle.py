"""Watertight ray-triangle intersection (Woop, Benthin, Wald, "Watertight Ray/Triangle
Intersection", JCGT 2(1), 2013) and the per-ray setup it shares with the slab test.

The ray is transformed so that its dominant axis is z and it points along +z; the triangle's
vertices, relative to the origin, are sheared into that frame, and the three 2D edge functions
``U, V, W`` decide the hit. Edges shared by two triangles give exactly opposite edge functions, so
a ray through an edge or a vertex hits at least one of the triangles: no ray leaks between
adjacent triangles. When an edge function is exactly 0 the test is redone in float64, as the paper
prescribes; so it is when float32 overflows or underflows (tiny triangles, tiny directions).

The ray interval is closed and decided on the returned ``t`` alone (there is no scaled early
rejection that could disagree with it); a hit close to the origin gets its ``t`` from the plane
equation in float64, ``+0.0`` when the origin lies on the triangle's plane: see :func:`watertight`.

All arithmetic is float32 (constants are ``np.float32``; a Python float literal would promote
the expression to float64). ``u, v`` follow Embree: ``P = (1 - u - v) v0 + u v1 + v v2``.

Leaf triangles are stored per reference, reordered into leaf order, as ``(R, 9)`` float32 rows
``v0, v1, v2`` (DESIGN.md section 6: +5-8 % over a lookup through the face index).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import inline, kernel, parallel_kernel

F1 = np.float32(1.0)
F0 = np.float32(0.0)


@inline
def pick(x, y, z, k):
    """Component ``k`` of ``(x, y, z)``."""
    if k == 0:
        return x
    if k == 1:
        return y
    return z


@inline
def ray_setup(dx, dy, dz):
    """Per-ray constants: inverse direction and the watertight shear.

    Returns ``(ix, iy, iz, kx, ky, kz, sx, sy, sz)``. A zero direction component gives an infinite
    inverse; the slab test (``wide.py``) ignores the NaN that ``0 * inf`` gives for a ray lying in a
    box's face plane, so such a ray counts as inside that slab (closed boxes).
    """
    ix = F1 / dx
    iy = F1 / dy
    iz = F1 / dz
    ax = abs(dx)
    ay = abs(dy)
    az = abs(dz)
    kz = 0
    if ay > ax:
        kz = 1
        if az > ay:
            kz = 2
    elif az > ax:
        kz = 2
    kx = kz + 1
    if kx == 3:
        kx = 0
    ky = kx + 1
    if ky == 3:
        ky = 0
    dkz = pick(dx, dy, dz, kz)
    if dkz < F0:
        t = kx
        kx = ky
        ky = t
    sx = pick(dx, dy, dz, kx) / dkz
    sy = pick(dx, dy, dz, ky) / dkz
    sz = F1 / dkz
    return ix, iy, iz, kx, ky, kz, sx, sy, sz


NEAR_ZERO = np.float32(2.0 ** -12)
"""A ``t`` with ``|t| <= NEAR_ZERO * (|z0| + |z1| + |z2|)`` (vertex depths along the ray) may owe
its value, even its sign, to float32 cancellation: it is recomputed by :func:`plane_t`."""
F32_INF = np.float32(np.inf)
EPS64 = 2.0 ** -53


@kernel
def edges64(a_x, a_y, b_x, b_y, c_x, c_y, za, zb, zc):
    """The float64 path of :func:`watertight`, from the same float32 sheared coordinates: for an
    edge function that is exactly 0 in float32 (Woop et al.'s rule: a ray through an edge or a
    vertex), for tiny triangles whose edge functions underflow float32, and for a ``t`` that
    overflows it. Products of float32 numbers are exact in float64, so two triangles sharing an
    edge still get exactly opposite edge functions. Returns ``(hit, t, u, v, near_zero)``: ``hit``
    is the 2D test, ``t`` float32 (possibly inf) and ``near_zero`` asks for :func:`plane_t`."""
    ax, ay, bx, by = np.float64(a_x), np.float64(a_y), np.float64(b_x), np.float64(b_y)
    cx, cy = np.float64(c_x), np.float64(c_y)
    u = cx * by - cy * bx
    v = ax * cy - ay * cx
    w = bx * ay - by * ax
    if (u < 0.0 or v < 0.0 or w < 0.0) and (u > 0.0 or v > 0.0 or w > 0.0):
        return False, F0, F0, F0, False
    det = u + v + w
    if det == 0.0:
        return False, F0, F0, F0, False
    z0, z1, z2 = np.float64(za), np.float64(zb), np.float64(zc)
    t64 = (u * z0 + v * z1 + w * z2) / det
    near = abs(t64) <= np.float64(NEAR_ZERO) * (abs(z0) + abs(z1) + abs(z2))
    return True, np.float32(t64), np.float32(v / det), np.float32(w / det), near


@kernel
def plane_t(x0, y0, z0, x1, y1, z1, x2, y2, z2, ox, oy, oz, kx, ky, kz, sx, sy, sz):
    """``t`` of the ray's crossing of the triangle's plane, in float64 from the original float32
    coordinates (``n . (v0 - o) / n . d``, ``n = (v1 - v0) x (v2 - v0)``), for a hit close to the
    origin, where the sheared float32 ``t`` is mostly rounding. When the numerator is within its
    float64 rounding bound of zero, the origin lies on the plane (as far as float64 can tell from
    float32 input) and ``t = +0.0``, whatever the sign of the direction. The direction is rebuilt
    from the shear constants, so ``-d`` gives exactly ``-t``."""
    a0, a1, a2 = np.float64(x0), np.float64(y0), np.float64(z0)
    e1x, e1y, e1z = np.float64(x1) - a0, np.float64(y1) - a1, np.float64(z1) - a2
    e2x, e2y, e2z = np.float64(x2) - a0, np.float64(y2) - a1, np.float64(z2) - a2
    wx, wy, wz = a0 - np.float64(ox), a1 - np.float64(oy), a2 - np.float64(oz)
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    num = nx * wx + ny * wy + nz * wz
    bound = 8.0 * EPS64 * ((abs(e1y * e2z) + abs(e1z * e2y)) * abs(wx) + (abs(e1z * e2x) + abs(e1x * e2z)) * abs(wy)
                           + (abs(e1x * e2y) + abs(e1y * e2x)) * abs(wz))
    if abs(num) <= bound:
        return F0
    dkz = 1.0 / np.float64(sz)
    d_kx = np.float64(sx) * dkz
    d_ky = np.float64(sy) * dkz
    dx = pick(d_kx, d_ky, dkz, 0 if kx == 0 else (1 if ky == 0 else 2))
    dy = pick(d_kx, d_ky, dkz, 0 if kx == 1 else (1 if ky == 1 else 2))
    dz = pick(d_kx, d_ky, dkz, 0 if kx == 2 else (1 if ky == 2 else 2))
    den = nx * dx + ny * dy + nz * dz
    if den == 0.0:
        return F0
    return np.float32(num / den)


@inline
def watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """Intersect the ray with triangle row ``r`` of ``tri`` ((R, 9) float32): see
    :func:`watertight9`. Returns ``(hit, t, u, v)``."""
    return watertight9(tri[r, 0], tri[r, 1], tri[r, 2], tri[r, 3], tri[r, 4], tri[r, 5], tri[r, 6], tri[r, 7],
                       tri[r, 8], ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)


@inline
def watertight9(x0, y0, z0, x1, y1, z1, x2, y2, z2, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """Intersect the ray with the triangle ``(x0, y0, z0), (x1, ...), (x2, ...)`` (float32).

    Returns ``(hit, t, u, v)``. The interval is closed: a hit needs ``t_min <= t <= t_max``,
    decided on the ``t`` returned, so a query with ``t_max = t`` (or ``t_min = t``) of a hit
    finds that hit again. A ``t`` close to zero relative to the triangle's depth along the ray is
    recomputed in float64 (:func:`plane_t`), and is ``+0.0`` when the origin lies on the
    triangle's plane: a ray starting on a triangle hits it at ``t = 0`` whatever the sign of its
    direction. ``t`` is always finite. The SIMD leaf test (``traversal/vector.py``) computes the
    same float32 values lane by lane and hands its special lanes (a zero edge function, a ``t``
    near zero or not finite) to this function.
    """
    ax = x0 - ox
    ay = y0 - oy
    az = z0 - oz
    bx = x1 - ox
    by = y1 - oy
    bz = z1 - oz
    cx = x2 - ox
    cy = y2 - oy
    cz = z2 - oz
    akz = pick(ax, ay, az, kz)
    bkz = pick(bx, by, bz, kz)
    ckz = pick(cx, cy, cz, kz)
    a_x = pick(ax, ay, az, kx) - sx * akz
    a_y = pick(ax, ay, az, ky) - sy * akz
    b_x = pick(bx, by, bz, kx) - sx * bkz
    b_y = pick(bx, by, bz, ky) - sy * bkz
    c_x = pick(cx, cy, cz, kx) - sx * ckz
    c_y = pick(cx, cy, cz, ky) - sy * ckz
    u = c_x * b_y - c_y * b_x
    v = a_x * c_y - a_y * c_x
    w = b_x * a_y - b_y * a_x
    za = sz * akz
    zb = sz * bkz
    zc = sz * ckz
    if u == F0 or v == F0 or w == F0:
        hit, t, bu, bv, near = edges64(a_x, a_y, b_x, b_y, c_x, c_y, za, zb, zc)
        if not hit:
            return False, F0, F0, F0
    else:
        if (u < F0 or v < F0 or w < F0) and (u > F0 or v > F0 or w > F0):
            return False, F0, F0, F0
        # u, v, w are non-zero and of one sign: det cannot cancel to 0
        det = u + v + w
        rcp = F1 / det
        t = (u * za + v * zb + w * zc) * rcp
        bu = v * rcp
        bv = w * rcp
        near = abs(t) <= NEAR_ZERO * (abs(za) + abs(zb) + abs(zc))
        if not (abs(t) < F32_INF):  # overflow, or det so small that 1 / det overflows
            hit, t, bu, bv, near = edges64(a_x, a_y, b_x, b_y, c_x, c_y, za, zb, zc)
    if near:
        t = plane_t(x0, y0, z0, x1, y1, z1, x2, y2, z2, ox, oy, oz, kx, ky, kz, sx, sy, sz)
    if not (abs(t) < F32_INF) or t < t_min or t > t_max:
        return False, F0, F0, F0
    return True, t, bu, bv


@parallel_kernel
def leaf_triangles(vertices, faces, ref_face):
    """Triangle rows ``(R, 9)`` float32 (v0, v1, v2) for the references in leaf order."""
    n = ref_face.shape[0]
    tri = np.empty((n, 9), np.float32)
    for r in prange(n):
        f = ref_face[r]
        for j in range(3):
            vi = faces[f, j]
            for k in range(3):
                tri[r, 3 * j + k] = vertices[vi, k]
    return tri
