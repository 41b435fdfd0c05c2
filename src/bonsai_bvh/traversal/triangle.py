"""Watertight ray-triangle intersection (Woop, Benthin, Wald, "Watertight Ray/Triangle
Intersection", JCGT 2(1), 2013) and the per-ray setup it shares with the slab test.

The ray is transformed so that its dominant axis is z and it points along +z; the triangle's
vertices, relative to the origin, are sheared into that frame, and the three 2D edge functions
``U, V, W`` decide the hit. Edges shared by two triangles give exactly opposite edge functions, so
a ray through an edge or a vertex hits at least one of the triangles: no ray leaks between
adjacent triangles. When an edge function is exactly 0 it is recomputed in float64, as the paper
prescribes.

All arithmetic is float32 (constants are ``np.float32``; a Python float literal would promote
the expression to float64). ``u, v`` follow Embree: ``P = (1 - u - v) v0 + u v1 + v v2``.

Leaf triangles are stored per reference, reordered into leaf order, as ``(R, 9)`` float32 rows
``v0, v1, v2`` (DESIGN.md section 6: +5-8 % over a lookup through the face index).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import inline, parallel_kernel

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


@inline
def watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """Intersect the ray with triangle row ``r`` of ``tri`` ((R, 9) float32).

    Returns ``(hit, t, u, v)``; a hit needs ``t_min <= t <= t_max`` (and ``t`` not ``-0.0`` when
    ``t_min >= 0``).
    """
    ax = tri[r, 0] - ox
    ay = tri[r, 1] - oy
    az = tri[r, 2] - oz
    bx = tri[r, 3] - ox
    by = tri[r, 4] - oy
    bz = tri[r, 5] - oz
    cx = tri[r, 6] - ox
    cy = tri[r, 7] - oy
    cz = tri[r, 8] - oz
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
    if u == F0 or v == F0 or w == F0:
        u = np.float32(np.float64(c_x) * np.float64(b_y) - np.float64(c_y) * np.float64(b_x))
        v = np.float32(np.float64(a_x) * np.float64(c_y) - np.float64(a_y) * np.float64(c_x))
        w = np.float32(np.float64(b_x) * np.float64(a_y) - np.float64(b_y) * np.float64(a_x))
    if (u < F0 or v < F0 or w < F0) and (u > F0 or v > F0 or w > F0):
        return False, F0, F0, F0
    det = u + v + w
    if det == F0:
        return False, F0, F0, F0
    t_scaled = u * (sz * akz) + v * (sz * bkz) + w * (sz * ckz)
    if det > F0:
        if t_scaled < t_min * det or t_scaled > t_max * det:
            return False, F0, F0, F0
    else:
        if t_scaled > t_min * det or t_scaled < t_max * det:
            return False, F0, F0, F0
    rcp = F1 / det
    t = t_scaled * rcp
    # -0.0 passes "t >= 0", but it is a hit behind the origin rounded to zero: with t_min >= 0 the
    # slab test never reaches such a triangle, so brute force must not count it either
    if t < t_min or t > t_max or (t_min >= F0 and np.signbit(t)):
        return False, F0, F0, F0
    return True, t, v * rcp, w * rcp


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
