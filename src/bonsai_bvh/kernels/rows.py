"""In-place operations on reference rows: the ``lower, upper (R, 3)`` boxes and ``face (R,)`` ids
that the partitioning builders (binned, Bonsai, BonsaiS) move around.

Centroids are kept doubled (``lower + upper``) everywhere: comparisons and bounds need no
multiplication by 0.5.
"""

from __future__ import annotations

import numpy as np

from .aabb import half_area
from .jit import kernel

INF32 = np.float32(np.inf)
REF_BYTES = 3 * 4 + 3 * 4 + 4
"""Bytes of one reference row: lower, upper, face."""


@kernel
def centroid_bounds(lower, upper, b, e, cb):
    """``cb[0:3], cb[3:6]`` = bounds of (twice) the centroids of rows ``[b, e)``."""
    l0 = l1 = l2 = INF32
    u0 = u1 = u2 = -INF32
    for i in range(b, e):
        c0 = lower[i, 0] + upper[i, 0]
        c1 = lower[i, 1] + upper[i, 1]
        c2 = lower[i, 2] + upper[i, 2]
        l0 = min(l0, c0)
        l1 = min(l1, c1)
        l2 = min(l2, c2)
        u0 = max(u0, c0)
        u1 = max(u1, c1)
        u2 = max(u2, c2)
    cb[0] = l0
    cb[1] = l1
    cb[2] = l2
    cb[3] = u0
    cb[4] = u1
    cb[5] = u2


@kernel
def swap_rows(lower, upper, face, i, j):
    """Exchange rows ``i`` and ``j`` of the three arrays."""
    for c in range(3):
        t = lower[i, c]
        lower[i, c] = lower[j, c]
        lower[j, c] = t
        t = upper[i, c]
        upper[i, c] = upper[j, c]
        upper[j, c] = t
    f = face[i]
    face[i] = face[j]
    face[j] = f


@kernel
def add_centroid(cb, lower, upper, i):
    """Grow the centroid bounds ``cb`` (6 floats) by row ``i``."""
    for c in range(3):
        x = lower[i, c] + upper[i, c]
        cb[c] = min(cb[c], x)
        cb[3 + c] = max(cb[3 + c], x)


@kernel
def rows_box(lower, upper, b, e, box):
    """``box[0:3], box[3:6]`` = union box of rows ``[b, e)``."""
    for c in range(3):
        box[c] = INF32
        box[3 + c] = -INF32
    for i in range(b, e):
        for c in range(3):
            box[c] = min(box[c], lower[i, c])
            box[3 + c] = max(box[3 + c], upper[i, c])


@kernel
def clear_bounds(cb):
    """Make the 6-float bounds ``cb`` empty."""
    for c in range(3):
        cb[c] = INF32
        cb[3 + c] = -INF32


@kernel
def midpoint_plane(cb):
    """Bonsai's plane: the widest axis of the doubled centroid bounds ``cb`` and the middle of that
    extent, ``(axis, plane2)`` in doubled-centroid units; axis -1 when all centroids coincide."""
    axis = 0
    ext = cb[3] - cb[0]
    for a in range(1, 3):
        if cb[3 + a] - cb[a] > ext:
            ext = cb[3 + a] - cb[a]
            axis = a
    if not ext > 0:
        return -1, np.float32(0)
    return axis, (cb[axis] + cb[3 + axis]) * np.float32(0.5)


@kernel
def partition_plane(lower, upper, face, b, e, axis, plane2, left_cb, right_cb):
    """Hoare partition of rows ``[b, e)`` by doubled centroid: ``lower + upper < plane2`` on ``axis``
    first. Returns the split position; the centroid bounds of the two sides are written to
    ``left_cb`` and ``right_cb``.

    The bounds are kept in locals and written once at the end: grown in ``left_cb`` and
    ``right_cb`` per row (``add_centroid``), every row stored 12 floats, and two groups of a
    level partitioned on two threads wrote rows of the same cache line of the level's bounds
    array. Bonsai's midpoint partition (Crytek Sponza, 8 groups of a level) took as long at 2
    threads as at 1 that way."""
    l0 = l1 = l2 = r0 = r1 = r2 = INF32
    h0 = h1 = h2 = s0 = s1 = s2 = -INF32
    i = b
    j = e - 1
    while True:
        while i <= j:  # rows already on the left
            if not lower[i, axis] + upper[i, axis] < plane2:
                break
            c0 = lower[i, 0] + upper[i, 0]
            c1 = lower[i, 1] + upper[i, 1]
            c2 = lower[i, 2] + upper[i, 2]
            l0, l1, l2 = min(l0, c0), min(l1, c1), min(l2, c2)
            h0, h1, h2 = max(h0, c0), max(h1, c1), max(h2, c2)
            i += 1
        while i <= j:  # rows already on the right
            if lower[j, axis] + upper[j, axis] < plane2:
                break
            c0 = lower[j, 0] + upper[j, 0]
            c1 = lower[j, 1] + upper[j, 1]
            c2 = lower[j, 2] + upper[j, 2]
            r0, r1, r2 = min(r0, c0), min(r1, c1), min(r2, c2)
            s0, s1, s2 = max(s0, c0), max(s1, c1), max(s2, c2)
            j -= 1
        if i >= j:
            break
        # row i belongs right and row j left: exchange them, then grow each side by its new row
        swap_rows(lower, upper, face, i, j)
        c0 = lower[i, 0] + upper[i, 0]
        c1 = lower[i, 1] + upper[i, 1]
        c2 = lower[i, 2] + upper[i, 2]
        l0, l1, l2 = min(l0, c0), min(l1, c1), min(l2, c2)
        h0, h1, h2 = max(h0, c0), max(h1, c1), max(h2, c2)
        c0 = lower[j, 0] + upper[j, 0]
        c1 = lower[j, 1] + upper[j, 1]
        c2 = lower[j, 2] + upper[j, 2]
        r0, r1, r2 = min(r0, c0), min(r1, c1), min(r2, c2)
        s0, s1, s2 = max(s0, c0), max(s1, c1), max(s2, c2)
        i += 1
        j -= 1
    left_cb[0], left_cb[1], left_cb[2], left_cb[3], left_cb[4], left_cb[5] = l0, l1, l2, h0, h1, h2
    right_cb[0], right_cb[1], right_cb[2], right_cb[3], right_cb[4], right_cb[5] = r0, r1, r2, s0, s1, s2
    return i


@kernel
def move_rows_up(lower, upper, face, src, dst, count):
    """Move rows ``[src, src + count)`` to ``[dst, dst + count)``, ``dst >= src`` (copied backwards,
    so the ranges may overlap)."""
    for k in range(count - 1, -1, -1):
        for c in range(3):
            lower[dst + k, c] = lower[src + k, c]
            upper[dst + k, c] = upper[src + k, c]
        face[dst + k] = face[src + k]


@kernel
def grow_box(box, l0, l1, l2, h0, h1, h2):
    """Grow the 6-float box ``box`` (lower xyz, upper xyz) by the box ``l, h``."""
    box[0] = min(box[0], l0)
    box[1] = min(box[1], l1)
    box[2] = min(box[2], l2)
    box[3] = max(box[3], h0)
    box[4] = max(box[4], h1)
    box[5] = max(box[5], h2)


@kernel
def box_area(box):
    """Half area of a 6-float box."""
    return half_area(box[0], box[1], box[2], box[3], box[4], box[5])


@kernel
def grown_area(box, l0, l1, l2, h0, h1, h2):
    """Half area of the 6-float box ``box`` grown by the box ``l, h``."""
    return half_area(min(box[0], l0), min(box[1], l1), min(box[2], l2),
                     max(box[3], h0), max(box[4], h1), max(box[5], h2))


@kernel
def union_area(a, b):
    """Half area of the union of two 6-float boxes."""
    return grown_area(a, b[0], b[1], b[2], b[3], b[4], b[5])
