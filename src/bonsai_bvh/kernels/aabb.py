"""Axis-aligned boxes: half surface area, unions and the per-face references.

Boxes are stored as ``lower (n, 3) float32`` and ``upper (n, 3) float32``. An empty box has
``lower = +inf`` and ``upper = -inf`` and area 0. The half area ``dx*dy + dy*dz + dz*dx`` is the
area convention used inside every builder and by the SAH metric (DESIGN.md section 2).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .jit import kernel, parallel_kernel

F32_INF = np.float32(np.inf)


@kernel
def half_area(lx, ly, lz, ux, uy, uz):
    """Half the surface area of the box, as float64; 0 for an empty box."""
    dx = np.float64(ux) - np.float64(lx)
    dy = np.float64(uy) - np.float64(ly)
    dz = np.float64(uz) - np.float64(lz)
    if dx < 0.0 or dy < 0.0 or dz < 0.0:
        return 0.0
    return dx * dy + dy * dz + dz * dx


@kernel
def half_area32(lx, ly, lz, ux, uy, uz):
    """Half area in float32 without the emptiness test (the caller never uses an empty box's
    value): the builders' inner loops."""
    dx = ux - lx
    dy = uy - ly
    dz = uz - lz
    return dx * dy + dy * dz + dz * dx


@kernel
def box_half_area(lo, hi):
    """Half area of the box given as two ``(3,)`` arrays."""
    return half_area(lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])


@kernel
def rows_half_area(lower, upper, out):
    """``out[i]`` = half area of box ``i`` for ``(n, 3)`` boxes."""
    for i in range(lower.shape[0]):
        out[i] = half_area(lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
    return out


@kernel
def bounds_of_rows(lower, upper, index, begin, end, out_lo, out_hi):
    """Union box of the rows ``index[begin:end]`` written into ``out_lo, out_hi`` (``(3,)``)."""
    lx = ly = lz = F32_INF
    ux = uy = uz = -F32_INF
    for k in range(begin, end):
        i = index[k]
        lx = min(lx, lower[i, 0])
        ly = min(ly, lower[i, 1])
        lz = min(lz, lower[i, 2])
        ux = max(ux, upper[i, 0])
        uy = max(uy, upper[i, 1])
        uz = max(uz, upper[i, 2])
    out_lo[0] = lx
    out_lo[1] = ly
    out_lo[2] = lz
    out_hi[0] = ux
    out_hi[1] = uy
    out_hi[2] = uz


@parallel_kernel
def union_box(lower, upper):
    """Union of all the boxes ``lower, upper (n, 3)``: two ``(3,)`` float32 arrays, reduced over
    64 chunks in parallel (numpy's ``min(axis=0)`` on an ``(n, 3)`` array is strided and slow)."""
    n = lower.shape[0]
    k = 64
    step = (n + k - 1) // k
    part = np.empty((k, 6), np.float32)
    for c in prange(k):
        lx = ly = lz = F32_INF
        ux = uy = uz = -F32_INF
        for i in range(c * step, min(n, (c + 1) * step)):
            lx = min(lx, lower[i, 0])
            ly = min(ly, lower[i, 1])
            lz = min(lz, lower[i, 2])
            ux = max(ux, upper[i, 0])
            uy = max(uy, upper[i, 1])
            uz = max(uz, upper[i, 2])
        part[c, 0] = lx
        part[c, 1] = ly
        part[c, 2] = lz
        part[c, 3] = ux
        part[c, 4] = uy
        part[c, 5] = uz
    lo = np.empty(3, np.float32)
    hi = np.empty(3, np.float32)
    for a in range(3):
        lo[a] = part[:, a].min()
        hi[a] = part[:, 3 + a].max()
    return lo, hi


@parallel_kernel
def face_boxes(vertices, faces, lower, upper):
    """Bounding box of every triangle: ``lower[i], upper[i]`` of face ``i``.

    Parameters
    ----------
    vertices : (V, 3) float32
    faces : (F, 3) int32, indices already checked
    lower, upper : (F, 3) float32, written
    """
    for i in prange(faces.shape[0]):
        a = faces[i, 0]
        b = faces[i, 1]
        c = faces[i, 2]
        for k in range(3):
            va = vertices[a, k]
            vb = vertices[b, k]
            vc = vertices[c, k]
            lower[i, k] = min(va, min(vb, vc))
            upper[i, k] = max(va, max(vb, vc))


def face_references(vertices: np.ndarray, faces: np.ndarray, out=None):
    """The initial references: one per face, its bounding box and its id.

    ``out``: three arrays ``(F, 3), (F, 3) float32, (F,) int32`` to write into (a workspace's).

    Returns
    -------
    lower, upper : (F, 3) float32
    face : (F,) int32, ``arange(F)``
    """
    n = faces.shape[0]
    if out is None:
        lower = np.empty((n, 3), np.float32)
        upper = np.empty((n, 3), np.float32)
        face = np.arange(n, dtype=np.int32)
    else:
        lower, upper, face = out
        face[:] = np.arange(n, dtype=np.int32)
    face_boxes(vertices, faces, lower, upper)
    return lower, upper, face
