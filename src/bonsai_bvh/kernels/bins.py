"""Binned SAH over 32-byte reference rows in vector code (``kernels/simd.py``).

A reference is one row of 8 float32: ``-lx, -ly, -lz, face, ux, uy, uz, 0`` (the face id stored
as its int32 bits). With the lower corner negated, the union of boxes is one 8-lane maximum; the
doubled centroid is ``upper - (-lower)`` in the low four lanes of ``hi - lo``; a row moves with one
32-byte load and store. Per reference, binning is one centroid and bin-index computation for the
three axes at once (subtract, multiply, clamp in float, convert) and three vector maxima into the
bins, each bin's count kept as an int32 in lane 7 of its row (one vector add; a count incremented
in memory was the binning loop's hottest spot); the bin sweep keeps its running boxes in vectors.
The values are those of the scalar kernels of ``builders/binned.py`` (``accumulate_bins``, ``sweep_bins``, ``partition_rows``), which stay as
their reference (``tests/test_bins.py``), so the trees are the same. The SBVH, whose references
are ``(n, 3)`` arrays, bins with ``accumulate_xyz_bins`` and sweeps with ``sweep_row_bins``.

Bin indices clamp in float before the conversion (a NaN or out-of-range centroid goes to the edge
bin; converting it first is undefined).
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import prange
from numba.extending import intrinsic

from .jit import inline, kernel, parallel_kernel
from .simd import (Vec, as_floats, as_ints, load4f, load8f, row_half_area, splat4f, splat8f, splat8i, store8f, vadd,
                   vconcat, vget, vmax, vmin, vmul, vselect, vset, vsub)

INF32 = np.float32(np.inf)
F0 = np.float32(0.0)
ROW = 8


@intrinsic
def vtoint(typingctx, v):
    """``fptosi`` lane by lane: float32 lanes (already in the int32 range) to int32."""
    if not (isinstance(v, Vec) and v.kind == "f"):
        return None
    out = Vec("i", v.lanes)

    def codegen(context, builder, sig, args):
        return builder.fptosi(args[0], ir.VectorType(ir.IntType(32), v.lanes))

    return out(v), codegen


@inline
def pack_row(lower, upper, face, i, rows, k, ints):
    for a in range(3):
        rows[k, a] = -lower[i, a]
        rows[k, 4 + a] = upper[i, a]
    ints[k, 3] = face[i]
    rows[k, 7] = 0.0


@inline
def copy_row(src, r, dst, q):
    """``dst[q] = src[r]`` for 32-byte rows: one vector load and store."""
    store8f(dst, ROW * q, load8f(src, ROW * r))


@inline
def swap_rows(rows, i, j):
    """Exchange rows ``i`` and ``j``: two vector loads and stores."""
    ri = load8f(rows, ROW * i)
    store8f(rows, ROW * i, load8f(rows, ROW * j))
    store8f(rows, ROW * j, ri)


@inline
def unpack_row(rows, k, ints, lower, upper, face, i):
    for a in range(3):
        lower[i, a] = -rows[k, a]
        upper[i, a] = rows[k, 4 + a]
    face[i] = ints[k, 3]


@parallel_kernel
def pack_rows(lower, upper, face, rows):
    """``rows[i] = -lower[i], face[i] (bits), upper[i], 0``, in parallel."""
    ints = rows.view(np.int32)
    for i in prange(lower.shape[0]):
        pack_row(lower, upper, face, i, rows, i, ints)


@parallel_kernel
def unpack_rows(rows, lower, upper, face):
    """The inverse of :func:`pack_rows`, in parallel."""
    ints = rows.view(np.int32)
    for i in prange(rows.shape[0]):
        unpack_row(rows, i, ints, lower, upper, face, i)


@kernel
def pack_range(lower, upper, face, b, e, rows):
    """``pack_rows`` of rows ``[b, e)`` into ``rows[0:e - b]``, serial (inside a parallel task)."""
    ints = rows.view(np.int32)
    for i in range(b, e):
        pack_row(lower, upper, face, i, rows, i - b, ints)


@kernel
def unpack_range(rows, lower, upper, face, b, e):
    """The inverse of :func:`pack_range`, serial."""
    ints = rows.view(np.int32)
    for i in range(b, e):
        unpack_row(rows, i - b, ints, lower, upper, face, i)


@inline
def centroid4(rows, i):
    """Doubled centroid of row ``i`` in lanes 0-2 (``upper + lower``, as the scalar code adds)."""
    return vsub(load4f(rows, ROW * i + 4), load4f(rows, ROW * i))


@kernel
def rows_centroid_bounds(rows, b, e, cb):
    """``cb[0:3], cb[3:6]`` = bounds of the doubled centroids of rows ``[b, e)``."""
    lo = splat4f(INF32)
    hi = splat4f(-INF32)
    for i in range(b, e):
        c = centroid4(rows, i)
        lo = vmin(c, lo)
        hi = vmax(c, hi)
    for a in range(3):
        cb[a] = vget(lo, a)
        cb[3 + a] = vget(hi, a)


@inline
def rows_box(rows, b, e, out):
    """``out`` (8 floats) = the row of the union box of rows ``[b, e)``."""
    acc = splat8f(-INF32)
    for i in range(b, e):
        acc = vmax(load8f(rows, ROW * i), acc)
    store8f(out, 0, acc)


@inline
def clear_row_bins(bins, bins_n, nb):
    """Empty the first ``nb`` bins of each axis: lanes 0-6 of a bin's row -inf (the empty box),
    lane 7 its count 0 (an int32 zero has the bits of 0.0f), and ``bins_n`` 0."""
    for a in range(3):
        for j in range(nb):
            bins_n[a, j] = 0
            for k in range(ROW - 1):
                bins[a, j, k] = -INF32
            bins[a, j, ROW - 1] = F0


@inline
def bin_index4(c, cmin4, scale4, top4):
    """Bins of the centroid lanes: ``(c - cmin) * scale`` clamped to ``[0, nb - 1]`` in float
    (a NaN to 0), then converted."""
    x = vmul(vsub(c, cmin4), scale4)
    x = vmax(x, splat4f(F0))
    x = vmin(x, top4)
    return vtoint(x)


@kernel
def bin_index(c, cmin, scale, nb):
    """Bin of centroid coordinate ``c``: ``floor((c - cmin) * scale)`` clamped to ``[0, nb)``, the
    clamp in float before the conversion (converting NaN or a float beyond int range is undefined):
    the scalar form of :func:`bin_index4`, used by every scalar binning and partition (``binned``'s
    reference kernels, ``sbvh``'s object partition)."""
    x = (c - cmin) * scale
    x = x if x > F0 else F0
    top = np.float32(nb - 1)
    x = x if x < top else top
    return int(x)


@inline
def count_into_bin(bins, off, box, add):
    """Bin row ``bins.flat[off : off + 8]`` grown by the box row ``box`` (lanes 0-6, one vector
    maximum) and its count, lane 7 read as an int32, raised by lane 7 of the int vector ``add``
    (1 for one reference; another bin's count when bins are merged): one vector add and blend, no
    count incremented in memory."""
    old = load8f(bins, off)
    store8f(bins, off, vselect(0x7F, vmax(old, box), as_floats(vadd(as_ints(old), add))))


@inline
def add_to_bins(bins, row, j, use0, use1, use2, one7):
    """Count the reference ``row`` into bin ``j[a]`` (an int vector) of every used axis ``a``."""
    stride = bins.shape[1]
    if use0:
        count_into_bin(bins, vget(j, 0) * ROW, row, one7)
    if use1:
        count_into_bin(bins, (stride + vget(j, 1)) * ROW, row, one7)
    if use2:
        count_into_bin(bins, (2 * stride + vget(j, 2)) * ROW, row, one7)


@inline
def read_bin_counts(bins, bins_n, nb):
    """``bins_n[a, j]`` = the count in lane 7 of bin ``j`` of axis ``a`` (its int32 bits)."""
    stride = bins.shape[1]
    for a in range(3):
        for j in range(nb):
            bins_n[a, j] = vget(as_ints(load8f(bins, (a * stride + j) * ROW)), ROW - 1)


@inline
def accumulate_row_bins(rows, b, e, cb, scales, nb, bins, bins_n):
    """Add rows ``[b, e)`` to the bins of every axis with a non-zero scale (cleared by
    :func:`clear_row_bins` or holding earlier rows), then copy the bins' counts to ``bins_n``.
    A count incremented in memory per reference and axis was the binning loop's hottest spot (its
    load waits on the previous reference's store); it is kept in lane 7 of the bin's row instead,
    an exact int32 (:func:`count_into_bin`)."""
    cmin4 = load4f(cb, 0)  # cb[0:3] (lane 3 is cb[3], unused)
    scale4 = load4f(scales, 0)  # scales has 4 entries, the last 0
    top4 = splat4f(np.float32(nb - 1))
    use0, use1, use2 = scales[0] != F0, scales[1] != F0, scales[2] != F0
    one7 = vset(splat8i(0), ROW - 1, 1)
    for i in range(b, e):
        j = bin_index4(centroid4(rows, i), cmin4, scale4, top4)
        add_to_bins(bins, load8f(rows, ROW * i), j, use0, use1, use2, one7)
    read_bin_counts(bins, bins_n, nb)


@inline
def merge_row_bins(bins, other, nb):
    """``bins`` grown by the bins ``other`` (boxes by maxima, counts added in lane 7): the bins of
    both sets of references. ``read_bin_counts`` copies the counts out once all are merged."""
    stride = bins.shape[1]
    for a in range(3):
        for j in range(nb):
            off = (a * stride + j) * ROW
            new = load8f(other, off)
            count_into_bin(bins, off, new, as_ints(new))


@inline
def coords4(a, i):
    """Row ``i`` of an ``(n, 3)`` float32 array in lanes 0-2 (lane 3 zero), without reading past the
    row (a 4-lane load of the last row would)."""
    return vset(vset(vset(splat4f(F0), 0, a[i, 0]), 1, a[i, 1]), 2, a[i, 2])


@inline
def ref_row(lo, hi):
    """The row ``-lower xyz, 0, upper xyz, 0`` of the box whose corners are lanes 0-2 of ``lo`` and
    ``hi`` (lane 3 zero)."""
    return vconcat(vsub(splat4f(F0), lo), hi)


@inline
def box_from_row(row, box):
    """``box`` (6 floats: lower xyz, upper xyz) = the box of the 8-float ``row``."""
    for c in range(3):
        box[c] = -row[c]
        box[3 + c] = row[4 + c]


@inline
def accumulate_xyz_bins(lower, upper, b, e, cb, scales, nb, bins, bins_n):
    """:func:`accumulate_row_bins` for references kept as ``(n, 3)`` arrays ``lower, upper`` (the
    SBVH's, whose spatial splits write boxes in place): each reference's row ``-lower, 0, upper,
    0`` is assembled in registers, its bins on the three axes are one vector computation and the
    bins grow by vector maxima. The bins of the scalar ``binned.accumulate_bins``, as rows."""
    cmin4 = load4f(cb, 0)
    scale4 = load4f(scales, 0)  # scales has 4 entries, the last 0
    top4 = splat4f(np.float32(nb - 1))
    use0, use1, use2 = scales[0] != F0, scales[1] != F0, scales[2] != F0
    one7 = vset(splat8i(0), ROW - 1, 1)
    for i in range(b, e):
        lo = coords4(lower, i)
        hi = coords4(upper, i)
        j = bin_index4(vadd(lo, hi), cmin4, scale4, top4)
        add_to_bins(bins, ref_row(lo, hi), j, use0, use1, use2, one7)
    read_bin_counts(bins, bins_n, nb)


@inline
def sweep_row_bins(n, nb, scales, bins, bins_n, rarea, child):
    """Cheapest bin boundary over the three axes: ``(axis, split_bin, sum_an)``, axis -1 when no
    boundary leaves both sides non-empty; ``child[0], child[1]`` (rows) receive the child boxes.
    ``rarea`` (``(3, n_bins)`` float32 scratch) holds the suffix costs ``A_R N_R``."""
    stride = bins.shape[1]
    for a in range(3):
        acc = splat8f(-INF32)
        cnt = 0
        for j in range(nb - 1, 0, -1):
            acc = vmax(load8f(bins, (a * stride + j) * ROW), acc)
            cnt += bins_n[a, j]
            rarea[a, j] = row_half_area(acc) * np.float32(cnt)
    best = INF32
    best_axis = -1
    best_bin = -1
    best_off = n + 1
    for a in range(3):
        if scales[a] == 0:
            continue
        acc = splat8f(-INF32)
        nl = 0
        for j in range(nb - 1):
            acc = vmax(load8f(bins, (a * stride + j) * ROW), acc)
            nl += bins_n[a, j]
            cost = row_half_area(acc) * np.float32(nl) + rarea[a, j + 1]
            if 0 < nl < n and cost <= best:  # equal costs: the most balanced split (binned.sweep_bins)
                off = abs(2 * nl - n)
                if cost < best or off < best_off:
                    best = cost
                    best_axis = a
                    best_bin = j + 1
                    best_off = off
    if best_axis >= 0:
        left = splat8f(-INF32)
        right = splat8f(-INF32)
        for j in range(nb):
            r = load8f(bins, (best_axis * stride + j) * ROW)
            if j < best_bin:
                left = vmax(r, left)
            else:
                right = vmax(r, right)
        store8f(child, 0, left)
        store8f(child, ROW, right)
    return best_axis, best_bin, np.float64(best)


@inline
def _row_side(rows, i, axis, by_bins, cmin, scale, nb, split):
    """``(left, c)``: whether row ``i`` belongs on the left, and its doubled centroid ``c`` (a
    vector, :func:`centroid4`). With ``by_bins`` its bin on ``axis`` is below the bin ``split``,
    classified from a scalar subtract (as fast as from the vector here, x0.96-1.10); else its
    centroid there is below the plane ``split``, read from the vector (a scalar subtract first
    took x1.02-1.19 the time of Bonsai's partition)."""
    c = centroid4(rows, i)
    if by_bins:
        return bin_index(rows[i, 4 + axis] - rows[i, axis], cmin, scale, nb) < split, c
    return vget(c, axis) < split, c


@inline
def _partition_rows(rows, b, e, axis, by_bins, cmin, scale, nb, split, child_cb):
    """Hoare partition of rows ``[b, e)``, the rows on the left (:func:`_row_side`) first; returns
    the split position, and ``child_cb[0], child_cb[1]`` (6 floats each) receive the
    doubled-centroid bounds of the two sides. A row's centroid is one vector subtract, its side's
    bounds grow by one vector min and max, an exchange is two 32-byte loads and stores."""
    l_lo = splat4f(INF32)
    l_hi = splat4f(-INF32)
    r_lo = splat4f(INF32)
    r_hi = splat4f(-INF32)
    i = b
    j = e - 1
    while True:
        while i <= j:  # rows already on the left
            left, c = _row_side(rows, i, axis, by_bins, cmin, scale, nb, split)
            if not left:
                break
            l_lo = vmin(c, l_lo)
            l_hi = vmax(c, l_hi)
            i += 1
        while i <= j:  # rows already on the right
            left, c = _row_side(rows, j, axis, by_bins, cmin, scale, nb, split)
            if left:
                break
            r_lo = vmin(c, r_lo)
            r_hi = vmax(c, r_hi)
            j -= 1
        if i >= j:
            break
        # row i belongs right and row j left: exchange them, then grow each side by its new row
        swap_rows(rows, i, j)
        c = centroid4(rows, i)
        l_lo = vmin(c, l_lo)
        l_hi = vmax(c, l_hi)
        c = centroid4(rows, j)
        r_lo = vmin(c, r_lo)
        r_hi = vmax(c, r_hi)
        i += 1
        j -= 1
    for a in range(3):
        child_cb[0, a] = vget(l_lo, a)
        child_cb[0, 3 + a] = vget(l_hi, a)
        child_cb[1, a] = vget(r_lo, a)
        child_cb[1, 3 + a] = vget(r_hi, a)
    return i


@inline
def partition_row_bins(rows, b, e, axis, split_bin, cmin, scale, nb, child_cb):
    """Hoare partition of rows ``[b, e)``: bin < ``split_bin`` first; returns the split position.
    The doubled-centroid bounds of both sides go to ``child_cb[0], child_cb[1]`` (6 floats each)."""
    return _partition_rows(rows, b, e, axis, True, cmin, scale, nb, split_bin, child_cb)


@kernel
def partition_row_plane(rows, b, e, axis, plane2, child_cb):
    """Hoare partition of rows ``[b, e)`` by doubled centroid: ``upper + lower < plane2`` on
    ``axis`` first (Bonsai's midpoint plane); returns the split position. ``child_cb[0]`` and
    ``child_cb[1]`` (6 floats each) receive the centroid bounds of the two sides. The rows and
    bounds of the scalar ``rows.partition_plane`` over ``(n, 3)`` arrays, row for row (its
    reference in ``tests/test_bonsai.py``), with the vector moves and bounds of
    :func:`partition_row_bins` (:func:`_partition_rows`)."""
    return _partition_rows(rows, b, e, axis, False, F0, F0, 1, plane2, child_cb)
