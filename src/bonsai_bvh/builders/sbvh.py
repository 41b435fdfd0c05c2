"""SBVH: spatial splits in a binned SAH builder (Stich, Friedrich, Dietrich, "Spatial Splits in
Bounding Volume Hierarchies", HPG 2009); the paper's BinnedS.

Top down; at every node (``split_node``):

1. the best **object split**: binned SAH over the reference centroids (the vector kernels of
   ``kernels/bins.py``, the binned builder's: ``n_bins`` bins, fewer on small nodes; each
   reference's row assembled from the ``lower, upper`` arrays, ``accumulate_xyz_bins``);
2. when the two children of that split overlap by at least ``alpha * A(root)`` (half area of the
   intersection box; Stich et al.'s lambda test; no object split at all counts as overlapping)
   and the node's slice has free rows, the best **spatial split**: ``spatial_bins`` equal bins
   over the node's box (not the centroid bounds) on every axis (``min(spatial_bins, max(4, n))`` on
   nodes of ``n < spatial_bins`` references). Each reference enters the bin of its lower bound,
   leaves from the bin of its upper bound and grows every bin in between by the box of its
   triangle's part inside it (``chop_into_bins8``, eight bins at a time in vector code; the
   scalar ``chop_into_bins`` is its reference); a sweep over the bin planes gives the cheapest
   ``A_L N_L + A_R N_R``;
3. the cheaper of the two, then the leaf rule of ``kernels/sah.py``;
4. a spatial split is carried out with **reference unsplitting** (Stich et al. section 4.4):
   references wholly on one side go there; each straddler is split in two (``clip_box``) unless
   keeping it whole on the left or on the right is cheaper, judged against the children of the
   split with every straddler duplicated: ``A(B1 u B) N1 + A(B2) (N2 - 1)`` and
   ``A(B1) (N1 - 1) + A(B2 u B) N2`` against ``A(B1) N1 + A(B2) N2``. On Crytek Sponza this gives
   an SAH of 62.7 with 1.174 references per triangle, against 62.9 with 1.183 without unsplitting
   (Aila & Laine's sequential variant, which judges each straddler against the sets built so far,
   was 0.6 worse than this one). The exact cost of the resulting partition is compared with the
   object split once more; a spatial split that would leave a side empty, or got dearer than the
   object split, is dropped;
5. no valid split above ``max_leaf_size``: split at the median, as ``binned`` does.

A reference's side of a plane is decided by the spatial bins of its bounds (``spatial_bin``: wholly
left when its upper bound's bin is below the plane, wholly right when its lower bound's bin is at
or above it, else straddling), in the sweep and in the partition alike, so their counts agree.
The bins' boxes only estimate the SAH and are computed in float32; the references a split creates
are clipped exactly: the triangle's polygon is cut at the plane (crossing points in float64,
rounded outwards to float32) and intersected with the reference's box, so a piece always holds
the part of the triangle it stands for and never grows beyond its parent reference.

**Memory: slices with free rows.** One set of reference arrays of ``floor(max_references * F)``
rows holds everything; this is the budget, so the total never exceeds it. Each work item owns a
contiguous slice ``[b, b + cap)`` with its ``n`` references first and ``cap - n`` free rows behind
(the root: all ``F`` references, the whole capacity). A spatial split is tried only where the
slice has free rows and duplicates only while they fit (the remaining straddlers are kept whole
on their cheaper side, "forced unsplits"): once a slice is full, its subtree uses object splits
only (``budget_exhausted_nodes`` counts the nodes that would have tried a spatial split). The
right parts of duplicated references are appended behind the node's references. The free rows
are shared between the children in proportion to the sums of their references' box areas (the
demand for splits follows the size of the triangles, as in Embree's per-triangle budgets
``~ N A_i / sum A``). Measured with ``max_references=2``: in proportion to the children's counts,
Crytek Sponza reached an SAH of 64.6 with 1.20 references per triangle (subtrees that wanted to
split ran dry while others kept free rows); to ``A(child) N(child)``, 62.9 with 1.25; to the area
sums, 62.7 with 1.17 (Breakfast Room 24.3 -> 22.2, against 21.8 without any budget). The smaller
child's rows move up behind the other's share (an object split partitions the smaller side last).

**variant="binneds"**: Embree 2.7's BinnedS, the baseline of the paper's memory claim. Spatial
splits are tried only where the object children overlap by at least 0.2 of the node's area
(``alpha`` is ignored), with no unsplitting. Each triangle gets a budget of
``4 + min(123, ceil(10 N A_i / sum A))`` references (``binneds_budgets``), carried in bits 24-30
of the face id and halved at each duplication; a reference whose budget is spent goes whole to
its centroid's side. There is no global cap: the arrays hold the sum of the budgets, 6.3 N on the
composite scene (2560 MiB allocated against bonsais' 862 MiB, BENCHMARKS.md).

**Nodes.** A subtree whose slice has ``cap`` rows has at most ``cap`` leaves, hence ``2 cap - 1``
nodes: it owns a pool region of that size, and the children's regions follow from their slices'
sizes exactly as in ``topdown.py`` (with capacities in place of counts). Every slot follows from
the parent's alone; the pool holds ``2 floor(max_references F) - 1`` slots.

**Parallelism.** The nodes above ``task_threshold(F)`` references are split level by level, one
``prange`` over the nodes of a level; the subtrees below are independent (disjoint slices and pool
regions) and built depth first as parallel tasks, largest first. A node's split depends on its
own rows and slice only, never on the order in which nodes are built, so the tree is the same for
any thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..kernels.aabb import half_area, half_area32, union_box
from ..kernels.clip import clip_box, tri_coords
from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..kernels.rows import (REF_BYTES, box_area, centroid_bounds, grow_box, grown_area, move_rows_up,
                            rows_box, swap_rows)
from ..kernels.sah import make_leaf, small_leaf
from ..kernels.simd import (ge_mask, gt_mask, le_mask, load8f, lt_mask, splat4f, splat8f, store8f, vadd, vget, vmax,
                            vmin, vmul, vselect, vsub)
from ..layouts.binary import new_pool
from ..layouts.memory import aligned_empty
from ..options import SBVHOptions
from ..registry import register_builder
from . import topdown
from ..kernels.bins import (accumulate_xyz_bins, bin_index, bin_index4, box_from_row, clear_row_bins, coords4, ref_row,
                            sweep_row_bins)
from .binned import bin_scales, bins_for
from .common import BuildResult, PhaseTimer, References
from .topdown import START, child_pair

INF32 = np.float32(np.inf)

# decisions for a straddler of a spatial split (flags)
WHOLE_LEFT, WHOLE_RIGHT, DUPLICATE, PIECE_LEFT, PIECE_RIGHT = 1, 2, 3, 4, 5

# statistics counters (per worker)
(ST_SPATIAL, ST_OBJECT, ST_MEDIAN, ST_UNSPLIT, ST_FORCED, ST_EXHAUSTED, ST_TRIED, ST_REJECTED, ST_DUP,
 ST_BINNED) = range(10)
N_STATS = 10

# per-node outcome
LEAF, SPLIT = 0, 1

# the ``unsplitting`` argument of the kernels is a set of bits
UNSPLIT, BUDGETS = 1, 2
BUDGET_SHIFT = 24
FACE_MASK = np.int32((1 << BUDGET_SHIFT) - 1)
"""With per-triangle budgets (``variant="binneds"``) each reference's face id carries its remaining
split budget in bits 24-30 (Embree 2.7 kept it in the top 8 bits of the geometry id); the budget
moves with the row through every partition and swap."""


SPAD = 8
"""Padding behind the spatial bins and planes of each axis: the vector chop reads and writes eight
bins (and nine planes) from any bin of a node, masked to those the reference spans."""


@kernel
def new_spatial_scratch(sb):
    """Scratch of one worker for spatial binning: bin boxes ``(3, 6, sb + SPAD)`` float32 (per
    axis six rows over the bins: lower a, b, c, upper a, b, c of the permuted coordinates), entry
    and exit counts ``(3, sb)``, bin planes ``(3, sb + 1 + SPAD)`` float32, suffix costs ``(3, sb)``
    float64 and suffix counts ``(3, sb)``, per-axis ``(origin, 1 / width, valid)`` ``(3, 3)``
    float32, the two children's boxes ``(2, 6)`` float32 and those of the split with every
    straddler duplicated ``(2, 6)`` float32, and per axis and bin the box of the references
    wholly inside that bin ``(3, sb, 8)`` float32 as rows ``-lower xyz, 0, upper xyz, 0`` (not
    permuted). The padding is zeros (lanes the vector chop masks)."""
    return (np.zeros((3, 6, sb + SPAD), np.float32), np.empty((3, sb), np.int64), np.empty((3, sb), np.int64),
            np.zeros((3, sb + 1 + SPAD), np.float32), np.empty((3, sb), np.float64), np.empty((3, sb), np.int64),
            np.empty((3, 3), np.float32), np.empty((2, 6), np.float32), np.empty((2, 6), np.float32),
            np.empty((3, sb, 8), np.float32))


@kernel
def new_object_scratch(n_bins):
    """Scratch of one worker for the object bins: bins ``(3, n_bins, 8)`` as rows ``-lower xyz, 0,
    upper xyz, 0`` (``kernels/bins.py``), counts ``(3, n_bins)``, suffix costs ``(3, n_bins)``,
    child boxes ``(2, 6)`` (lower xyz, upper xyz), child centroid bounds ``(2, 6)``, bin scales
    ``(4,)`` (the last 0: a vector load reads four) and the child boxes as rows ``(2, 8)``."""
    return (np.empty((3, n_bins, 8), np.float32), np.empty((3, n_bins), np.int64), np.empty((3, n_bins), np.float32),
            np.empty((2, 6), np.float32), np.empty((2, 6), np.float32), np.zeros(4, np.float32),
            np.empty((2, 8), np.float32))


@kernel
def spatial_bin(x, org, inv, last):
    """Spatial bin of coordinate ``x``: ``floor((x - org) * inv)`` clamped to ``[0, last]``. The
    binning (its vector form, ``kernels.bins.bin_index4``, on three axes at once) and the
    partition both place references by this formula, so their counts agree.

    The clamp is done on the float before the cast: converting NaN or a float beyond the int64
    range is undefined in LLVM (``fptosi`` gives poison), and huge or non-finite coordinates
    (``check_finite=False``, extents near float32's limit) produce both. NaN goes to bin 0."""
    v = (x - org) * inv
    if not v > 0:  # also NaN
        return 0
    if v >= last:
        return last
    return int(v)


@inline
def sorted_triangle(vertices, faces, fc, a):
    """Triangle ``fc`` with its coordinates permuted so that axis ``a`` comes first and its vertices
    sorted along it (``u, v, w``: ``a0 <= a1 <= a2``), and the slopes of the other two coordinates
    along its edges ``uw``, ``uv``, ``vw`` (0 on an edge of no extent along the axis): ``(a0, b0,
    c0, a1, b1, c1, a2, b2, c2, suwb, suwc, suvb, suvc, svwb, svwc)``."""
    x0, y0, z0, x1, y1, z1, x2, y2, z2 = tri_coords(vertices, faces, fc)
    if a == 0:
        a0, b0, c0, a1, b1, c1, a2, b2, c2 = x0, y0, z0, x1, y1, z1, x2, y2, z2
    elif a == 1:
        a0, b0, c0, a1, b1, c1, a2, b2, c2 = y0, z0, x0, y1, z1, x1, y2, z2, x2
    else:
        a0, b0, c0, a1, b1, c1, a2, b2, c2 = z0, x0, y0, z1, x1, y1, z2, x2, y2
    if a0 > a1:
        a0, b0, c0, a1, b1, c1 = a1, b1, c1, a0, b0, c0
    if a1 > a2:
        a1, b1, c1, a2, b2, c2 = a2, b2, c2, a1, b1, c1
    if a0 > a1:
        a0, b0, c0, a1, b1, c1 = a1, b1, c1, a0, b0, c0
    zero = np.float32(0)
    duw = a2 - a0
    duv = a1 - a0
    dvw = a2 - a1
    suwb = (b2 - b0) / duw if duw > zero else zero
    suwc = (c2 - c0) / duw if duw > zero else zero
    suvb = (b1 - b0) / duv if duv > zero else zero
    suvc = (c1 - c0) / duv if duv > zero else zero
    svwb = (b2 - b1) / dvw if dvw > zero else zero
    svwc = (c2 - c1) / dvw if dvw > zero else zero
    return a0, b0, c0, a1, b1, c1, a2, b2, c2, suwb, suwc, suvb, suvc, svwb, svwc


@kernel
def chop_into_bins(vertices, faces, fc, a, f, x, la, lb, lc, ha, hb, hc, planes, bins):
    """Grow the bins ``f .. x`` of axis ``a`` by the parts of reference ``(l, h)`` (triangle ``fc``)
    inside them, one bin after the other: the scalar reference of :func:`chop_into_bins8`, which
    the builders use (``tests/test_sbvh.py`` compares the two). Coordinates are permuted so that the
    axis comes first (``la, lb, lc``: the axis, the next and the one after), and so are the bins'
    boxes (half areas do not change); ``bins[a]`` holds six rows over the bins.

    The part in bin ``j`` is bounded by the triangle's vertices inside the slab ``[p_j, p_j+1]``
    and the points where its edges cross the slab's two planes (the first slab open downwards, the
    last upwards), intersected with the reference's box: the box of clipping the reference at one
    plane after the other, or tighter. With the vertices sorted along the axis (``u <= v <= w``), a
    plane strictly inside ``(u, w)`` crosses the long edge ``uw`` and one short edge; the crossing
    point of an edge is linear in the plane, from a slope computed once; each plane's points serve
    the two slabs beside it. These boxes only estimate the SAH of the planes, so they are computed
    in float32 without outward rounding; the references a split creates are clipped exactly
    (``clip_box``).
    """
    a0, b0, c0, a1, b1, c1, a2, b2, c2, suwb, suwc, suvb, suvc, svwb, svwc = sorted_triangle(vertices, faces, fc, a)
    pok = False
    pb0 = pc0 = INF32
    pb1 = pc1 = -INF32
    for j in range(f, x + 1):
        lo_p = planes[a, j]
        hi_p = planes[a, j + 1]
        first = j == f
        final = j == x
        alo = bb0 = bc0 = INF32
        ahi = bb1 = bc1 = -INF32
        if pok:  # crossing points of the plane below
            alo = ahi = lo_p
            bb0, bc0, bb1, bc1 = pb0, pc0, pb1, pc1
        pok = False
        if not final and a0 < hi_p < a2:  # crossing points of the plane above
            t = hi_p - a0
            qb = b0 + t * suwb
            qc = c0 + t * suwc
            if hi_p < a1:
                rb = b0 + t * suvb
                rc = c0 + t * suvc
            elif hi_p > a1:
                t2 = hi_p - a1
                rb = b1 + t2 * svwb
                rc = c1 + t2 * svwc
            else:  # through v, which the vertex test adds
                rb, rc = qb, qc
            pok = True
            pb0 = min(qb, rb)
            pb1 = max(qb, rb)
            pc0 = min(qc, rc)
            pc1 = max(qc, rc)
            alo = min(alo, hi_p)
            ahi = hi_p
            bb0 = min(bb0, pb0)
            bb1 = max(bb1, pb1)
            bc0 = min(bc0, pc0)
            bc1 = max(bc1, pc1)
        # the vertices inside the slab
        if (first or a0 >= lo_p) and (final or a0 <= hi_p):
            alo = min(alo, a0)
            ahi = max(ahi, a0)
            bb0 = min(bb0, b0)
            bb1 = max(bb1, b0)
            bc0 = min(bc0, c0)
            bc1 = max(bc1, c0)
        if (first or a1 >= lo_p) and (final or a1 <= hi_p):
            alo = min(alo, a1)
            ahi = max(ahi, a1)
            bb0 = min(bb0, b1)
            bb1 = max(bb1, b1)
            bc0 = min(bc0, c1)
            bc1 = max(bc1, c1)
        if (first or a2 >= lo_p) and (final or a2 <= hi_p):
            alo = min(alo, a2)
            ahi = max(ahi, a2)
            bb0 = min(bb0, b2)
            bb1 = max(bb1, b2)
            bc0 = min(bc0, c2)
            bc1 = max(bc1, c2)
        alo = max(alo, la)
        ahi = min(ahi, ha)
        bb0 = max(bb0, lb)
        bb1 = min(bb1, hb)
        bc0 = max(bc0, lc)
        bc1 = min(bc1, hc)
        if alo <= ahi and bb0 <= bb1 and bc0 <= bc1:
            bins[a, 0, j] = min(bins[a, 0, j], alo)
            bins[a, 1, j] = min(bins[a, 1, j], bb0)
            bins[a, 2, j] = min(bins[a, 2, j], bc0)
            bins[a, 3, j] = max(bins[a, 3, j], ahi)
            bins[a, 4, j] = max(bins[a, 4, j], bb1)
            bins[a, 5, j] = max(bins[a, 5, j], bc1)


@inline
def _crossing8(p, a0, b0, c0, a1, b1, c1, suwb, suwc, suvb, suvc, svwb, svwc):
    """Where the edges of the sorted triangle cross the planes ``p`` (8 lanes; meaningful where
    ``a0 < p < a2``): the long edge ``uw`` and the short edge ``uv`` below ``v``, ``vw`` above it,
    ``uw`` twice through ``v``. Returns the bounds ``(b lo, b hi, c lo, c hi)`` of the two points,
    each coordinate by the scalar code's formula."""
    t = vsub(p, a0)
    qb = vadd(b0, vmul(t, suwb))
    qc = vadd(c0, vmul(t, suwc))
    t2 = vsub(p, a1)
    below = lt_mask(p, a1)
    above = gt_mask(p, a1)
    rb = vselect(below, vadd(b0, vmul(t, suvb)), vselect(above, vadd(b1, vmul(t2, svwb)), qb))
    rc = vselect(below, vadd(c0, vmul(t, suvc)), vselect(above, vadd(c1, vmul(t2, svwc)), qc))
    return vmin(qb, rb), vmax(qb, rb), vmin(qc, rc), vmax(qc, rc)


@inline
def _grow8(m, lo, hi, v):
    """``(min(lo, v), max(hi, v))`` in the lanes of mask ``m``, ``(lo, hi)`` elsewhere."""
    return vselect(m, vmin(lo, v), lo), vselect(m, vmax(hi, v), hi)


@inline
def _lower_bins(bins, off, m, v):
    """The lower bounds ``bins.flat[off : off + 8]`` lowered to ``v`` in the lanes of mask ``m``."""
    old = load8f(bins, off)
    store8f(bins, off, vselect(m, vmin(old, v), old))


@inline
def _upper_bins(bins, off, m, v):
    """The upper bounds ``bins.flat[off : off + 8]`` raised to ``v`` in the lanes of mask ``m``."""
    old = load8f(bins, off)
    store8f(bins, off, vselect(m, vmax(old, v), old))


@inline
def chop_into_bins8(vertices, faces, fc, a, f, x, la, lb, lc, ha, hb, hc, planes, bins):
    """:func:`chop_into_bins` eight bins at a time (``kernels/simd.py``): lane ``k`` is bin
    ``j0 + k``, its slab's planes are two vector loads, and every branch of the scalar code is a
    lane mask. The first bin's slab is open downwards (its lower plane taken as -inf) and the last
    one's upwards, which also rules out their outer crossing points; the crossing points of each
    plane are computed for both slabs beside it instead of carried over. The same floats as the
    scalar kernel, lane by lane. A reference spans 4.7 bins on average (Breakfast Room) and the
    scalar loop took a third of the SBVH's build."""
    a0, b0, c0, a1, b1, c1, a2, b2, c2, suwb, suwc, suvb, suvc, svwb, svwc = sorted_triangle(vertices, faces, fc, a)
    inf8 = splat8f(INF32)
    ninf8 = splat8f(-INF32)
    A0, B0, C0 = splat8f(a0), splat8f(b0), splat8f(c0)
    A1, B1, C1 = splat8f(a1), splat8f(b1), splat8f(c1)
    A2, B2, C2 = splat8f(a2), splat8f(b2), splat8f(c2)
    SUWB, SUWC, SUVB, SUVC = splat8f(suwb), splat8f(suwc), splat8f(suvb), splat8f(suvc)
    SVWB, SVWC = splat8f(svwb), splat8f(svwc)
    LA, LB, LC, HA, HB, HC = splat8f(la), splat8f(lb), splat8f(lc), splat8f(ha), splat8f(hb), splat8f(hc)
    pstride = planes.shape[1]
    bstride = bins.shape[2]
    for j0 in range(f, x + 1, 8):
        r = x - j0  # lane of the last bin, when below 8
        valid = 255 if r >= 7 else (1 << (r + 1)) - 1
        final = (1 << r) if r < 8 else 0
        first = 1 if j0 == f else 0
        lo_p = load8f(planes, a * pstride + j0)
        hi_p = load8f(planes, a * pstride + j0 + 1)
        lo_v = vselect(first, ninf8, lo_p)
        hi_v = vselect(final, inf8, hi_p)
        # 1. crossing points of the plane below (none in the first bin) ...
        cross_lo = lt_mask(A0, lo_v) & lt_mask(lo_v, A2)
        pb0, pb1, pc0, pc1 = _crossing8(lo_p, A0, B0, C0, A1, B1, C1, SUWB, SUWC, SUVB, SUVC, SVWB, SVWC)
        alo = vselect(cross_lo, lo_p, inf8)
        ahi = vselect(cross_lo, lo_p, ninf8)
        bb0 = vselect(cross_lo, pb0, inf8)
        bb1 = vselect(cross_lo, pb1, ninf8)
        bc0 = vselect(cross_lo, pc0, inf8)
        bc1 = vselect(cross_lo, pc1, ninf8)
        # ... and of the plane above (none in the last)
        cross_hi = lt_mask(A0, hi_v) & lt_mask(hi_v, A2)
        qb0, qb1, qc0, qc1 = _crossing8(hi_p, A0, B0, C0, A1, B1, C1, SUWB, SUWC, SUVB, SUVC, SVWB, SVWC)
        alo = vselect(cross_hi, vmin(alo, hi_p), alo)
        ahi = vselect(cross_hi, hi_p, ahi)
        bb0 = vselect(cross_hi, vmin(bb0, qb0), bb0)
        bb1 = vselect(cross_hi, vmax(bb1, qb1), bb1)
        bc0 = vselect(cross_hi, vmin(bc0, qc0), bc0)
        bc1 = vselect(cross_hi, vmax(bc1, qc1), bc1)
        # 2. the vertices inside each slab
        m = ge_mask(A0, lo_v) & le_mask(A0, hi_v)
        alo, ahi = _grow8(m, alo, ahi, A0)
        bb0, bb1 = _grow8(m, bb0, bb1, B0)
        bc0, bc1 = _grow8(m, bc0, bc1, C0)
        m = ge_mask(A1, lo_v) & le_mask(A1, hi_v)
        alo, ahi = _grow8(m, alo, ahi, A1)
        bb0, bb1 = _grow8(m, bb0, bb1, B1)
        bc0, bc1 = _grow8(m, bc0, bc1, C1)
        m = ge_mask(A2, lo_v) & le_mask(A2, hi_v)
        alo, ahi = _grow8(m, alo, ahi, A2)
        bb0, bb1 = _grow8(m, bb0, bb1, B2)
        bc0, bc1 = _grow8(m, bc0, bc1, C2)
        # 3. within the reference's box; grow the bins whose part is not empty
        alo = vmax(alo, LA)
        ahi = vmin(ahi, HA)
        bb0 = vmax(bb0, LB)
        bb1 = vmin(bb1, HB)
        bc0 = vmax(bc0, LC)
        bc1 = vmin(bc1, HC)
        ok = valid & le_mask(alo, ahi) & le_mask(bb0, bb1) & le_mask(bc0, bc1)
        if ok != 0:
            off = a * 6 * bstride + j0
            _lower_bins(bins, off, ok, alo)
            _lower_bins(bins, off + bstride, ok, bb0)
            _lower_bins(bins, off + 2 * bstride, ok, bc0)
            _upper_bins(bins, off + 3 * bstride, ok, ahi)
            _upper_bins(bins, off + 4 * bstride, ok, bb1)
            _upper_bins(bins, off + 5 * bstride, ok, bc1)


@kernel
def spatial_bins(lower, upper, face, faces, vertices, b, e, node_lo, node_hi, sb, sscratch, fmask):
    """Bin rows ``[b, e)`` into ``sb`` equal spatial bins over the node box on every axis of
    non-zero extent: per bin the box of the reference parts inside it (coordinates permuted, the
    axis first), the references entering it (by their lower bound) and leaving from it (by their
    upper bound).

    One pass over the rows: the bins of a reference's bounds on the three axes are one vector
    computation; a reference inside one bin grows that bin's row of ``sscratch[9]`` with one
    vector maximum (merged into the permuted bins at the end), one spanning several is chopped
    into them (``chop_into_bins8``). The same bins as one scalar pass per axis."""
    bins, n_in, n_out, planes, axes, singles = (sscratch[0], sscratch[1], sscratch[2], sscratch[3], sscratch[6],
                                                sscratch[9])
    for a in range(3):
        ext = node_hi[a] - node_lo[a]
        w = ext / np.float32(sb)
        inv = np.float32(1) / w
        ok = ext > 0 and ext < INF32 and inv < INF32  # (NaN fails ext > 0)
        axes[a, 2] = np.float32(1) if ok else np.float32(0)
        axes[a, 0] = node_lo[a] if ok else np.float32(0)
        axes[a, 1] = inv if ok else np.float32(0)
        if not ok:
            continue
        for j in range(sb):
            planes[a, j] = node_lo[a] + np.float32(j) * w
            n_in[a, j] = 0
            n_out[a, j] = 0
            for c in range(3):
                bins[a, c, j] = INF32
                bins[a, 3 + c, j] = -INF32
            for c in range(8):
                singles[a, j, c] = -INF32
        planes[a, 0] = node_lo[a]
        planes[a, sb] = node_hi[a]
    last = sb - 1
    # the bin formula of spatial_bin on all three axes at once (kernels.bins.bin_index4: the same
    # clamp in float before the conversion); an axis that is not binned has origin and scale 0
    org4 = coords4(axes.T, 0)
    inv4 = coords4(axes.T, 1)
    last4 = splat4f(np.float32(last))
    for i in range(b, e):
        lo4 = coords4(lower, i)
        hi4 = coords4(upper, i)
        f4 = bin_index4(lo4, org4, inv4, last4)
        x4 = vmax(bin_index4(hi4, org4, inv4, last4), f4)
        row = ref_row(lo4, hi4)
        for a in range(3):
            if axes[a, 2] == 0:
                continue
            f = vget(f4, a)
            x = vget(x4, a)
            n_in[a, f] += 1
            n_out[a, x] += 1
            if f == x:  # (written out: through kernels.bins.grow_row the SBVH was 1.0-1.03x slower
                #            with simd's volatile stores, 2.6x before them: the masked-store fold)
                off = (a * singles.shape[1] + f) * 8
                store8f(singles, off, vmax(load8f(singles, off), row))
            else:  # the reference spans several bins; coordinates permuted, the axis first
                a1 = (a + 1) % 3
                a2 = (a + 2) % 3
                chop_into_bins8(vertices, faces, face[i] & fmask, a, f, x, lower[i, a], lower[i, a1], lower[i, a2],
                                upper[i, a], upper[i, a1], upper[i, a2], planes, bins)
    for a in range(3):  # the references inside one bin, permuted
        if axes[a, 2] == 0:
            continue
        for c in range(3):
            ca = (a + c) % 3
            for j in range(sb):
                bins[a, c, j] = min(bins[a, c, j], -singles[a, j, ca])
                bins[a, 3 + c, j] = max(bins[a, 3 + c, j], singles[a, j, 4 + ca])


@kernel
def spatial_bins_for(n, sb):
    """Spatial bins used for a node of ``n`` references: ``min(sb, max(4, n))``. On the smallest
    nodes more bins than references hardly ever find a better plane, while every bin a reference
    spans costs a chop (measured on Crytek Sponza: the same SAH, a fifth less build time)."""
    return min(sb, max(4, n))


@kernel
def spatial_sweep(n, sb, sscratch):
    """Cheapest bin plane over the three axes: ``(axis, plane index k, sum_an)`` (axis -1 when no
    plane leaves references on both sides)."""
    bins, n_in, n_out = sscratch[0], sscratch[1], sscratch[2]
    rcost, rcount, axes = sscratch[4], sscratch[5], sscratch[6]
    best = np.inf
    best_axis = -1
    best_k = -1
    for a in range(3):
        if axes[a, 2] == 0:
            continue
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        cnt = 0
        bb = bins[a]
        for j in range(sb - 1, 0, -1):
            lx = min(lx, bb[0, j])
            ly = min(ly, bb[1, j])
            lz = min(lz, bb[2, j])
            ux = max(ux, bb[3, j])
            uy = max(uy, bb[4, j])
            uz = max(uz, bb[5, j])
            cnt += n_out[a, j]
            rcost[a, j] = half_area(lx, ly, lz, ux, uy, uz) * cnt
            rcount[a, j] = cnt
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        nl = 0
        for k in range(1, sb):
            lx = min(lx, bb[0, k - 1])
            ly = min(ly, bb[1, k - 1])
            lz = min(lz, bb[2, k - 1])
            ux = max(ux, bb[3, k - 1])
            uy = max(uy, bb[4, k - 1])
            uz = max(uz, bb[5, k - 1])
            nl += n_in[a, k - 1]
            if nl == 0 or rcount[a, k] == 0:
                continue
            cost = half_area(lx, ly, lz, ux, uy, uz) * nl + rcost[a, k]
            if cost < best:
                best = cost
                best_axis = a
                best_k = k
    return best_axis, best_k, best


@kernel
def partition_bins(lower, upper, face, b, e, axis, split_bin, cmin, scale, nb, child_cb, flip):
    """Hoare partition of rows ``[b, e)`` by centroid bin (``binned.partition_rows``), the rows of
    bins below ``split_bin`` first, or (``flip``) last. Returns ``(boundary, area_below,
    area_above)``: the sums of the half areas of the references' boxes on both sides; the centroid
    bounds of the rows below / above ``split_bin`` go to ``child_cb[0]`` / ``child_cb[1]``. Both
    sides' bounds are kept in locals and written once (``rows.partition_plane``)."""
    l0 = l1 = l2 = r0 = r1 = r2 = INF32  # the first side's bounds (l, h), the second's (r, s)
    h0 = h1 = h2 = s0 = s1 = s2 = -INF32
    a_first = 0.0
    a_second = 0.0
    i = b
    j = e - 1
    while True:
        while i <= j:
            if (bin_index(lower[i, axis] + upper[i, axis], cmin, scale, nb) < split_bin) == flip:
                break
            c0, c1, c2 = lower[i, 0] + upper[i, 0], lower[i, 1] + upper[i, 1], lower[i, 2] + upper[i, 2]
            l0, l1, l2, h0, h1, h2 = min(l0, c0), min(l1, c1), min(l2, c2), max(h0, c0), max(h1, c1), max(h2, c2)
            a_first += half_area32(lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
            i += 1
        while i <= j:
            if (bin_index(lower[j, axis] + upper[j, axis], cmin, scale, nb) < split_bin) != flip:
                break
            c0, c1, c2 = lower[j, 0] + upper[j, 0], lower[j, 1] + upper[j, 1], lower[j, 2] + upper[j, 2]
            r0, r1, r2, s0, s1, s2 = min(r0, c0), min(r1, c1), min(r2, c2), max(s0, c0), max(s1, c1), max(s2, c2)
            a_second += half_area32(lower[j, 0], lower[j, 1], lower[j, 2], upper[j, 0], upper[j, 1], upper[j, 2])
            j -= 1
        if i >= j:
            break
        swap_rows(lower, upper, face, i, j)
        c0, c1, c2 = lower[i, 0] + upper[i, 0], lower[i, 1] + upper[i, 1], lower[i, 2] + upper[i, 2]
        l0, l1, l2, h0, h1, h2 = min(l0, c0), min(l1, c1), min(l2, c2), max(h0, c0), max(h1, c1), max(h2, c2)
        c0, c1, c2 = lower[j, 0] + upper[j, 0], lower[j, 1] + upper[j, 1], lower[j, 2] + upper[j, 2]
        r0, r1, r2, s0, s1, s2 = min(r0, c0), min(r1, c1), min(r2, c2), max(s0, c0), max(s1, c1), max(s2, c2)
        a_first += half_area32(lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
        a_second += half_area32(lower[j, 0], lower[j, 1], lower[j, 2], upper[j, 0], upper[j, 1], upper[j, 2])
        i += 1
        j -= 1
    k = 1 if flip else 0
    child_cb[k, 0], child_cb[k, 1], child_cb[k, 2] = l0, l1, l2
    child_cb[k, 3], child_cb[k, 4], child_cb[k, 5] = h0, h1, h2
    child_cb[1 - k, 0], child_cb[1 - k, 1], child_cb[1 - k, 2] = r0, r1, r2
    child_cb[1 - k, 3], child_cb[1 - k, 4], child_cb[1 - k, 5] = s0, s1, s2
    if flip:
        return i, a_second, a_first
    return i, a_first, a_second


@kernel
def rows_area(lower, upper, b, e):
    """Sum of the half areas of the boxes of rows ``[b, e)``."""
    t = 0.0
    for i in range(b, e):
        t += half_area32(lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
    return t


@kernel
def _write_row(lower, upper, r, v0, v1, v2, v3, v4, v5):
    lower[r, 0] = v0
    lower[r, 1] = v1
    lower[r, 2] = v2
    upper[r, 0] = v3
    upper[r, 1] = v4
    upper[r, 2] = v5


@kernel
def spatial_partition(lower, upper, face, flags, faces, vertices, b, n, cap, axis, k, sb, sscratch, unsplitting,
                      stats):
    """Three-way partition of rows ``[b, b + n)`` at plane ``k`` of the spatial bins of ``axis``
    (by the bins of the references' bounds, as in the sweep), then the unsplitting decisions of the
    straddlers (written to ``flags``; rows are reordered, not changed). Returns ``(lt, gt, n_left, n_right,
    extra, cost)``: rows ``[b, lt)`` wholly left, ``[gt, b + n)`` wholly right, the straddlers in
    between; the children's counts, the references the split adds and its ``A_L N_L + A_R N_R``
    (inf when a side is empty). ``sscratch[7][0], [1]`` receive the children's boxes."""
    planes = sscratch[3]
    axes = sscratch[6]
    sides = sscratch[7]
    p = planes[axis, k]
    budgets = (unsplitting & BUDGETS) != 0
    fmask = FACE_MASK if budgets else np.int32(-1)
    unsplitting = unsplitting & UNSPLIT
    org = axes[axis, 0]
    inv = axes[axis, 1]
    last = sb - 1
    lt = b
    i = b
    gt = b + n
    while i < gt:
        if spatial_bin(upper[i, axis], org, inv, last) < k:
            swap_rows(lower, upper, face, i, lt)
            lt += 1
            i += 1
        elif spatial_bin(lower[i, axis], org, inv, last) >= k:
            gt -= 1
            swap_rows(lower, upper, face, i, gt)
        else:
            i += 1
    lb = sides[0]
    rb = sides[1]
    rows_box(lower, upper, b, lt, lb)
    rows_box(lower, upper, gt, b + n, rb)
    nl = lt - b
    nr = b + n - gt
    free = cap - n
    extra = 0
    # the children of the split with every straddler duplicated (Stich et al.'s B1, B2, N1, N2)
    fb = sscratch[8]
    for c in range(6):
        fb[0, c] = lb[c]
        fb[1, c] = rb[c]
    f_nl = nl
    f_nr = nr
    if unsplitting:
        for r in range(lt, gt):
            x0, y0, z0, x1, y1, z1, x2, y2, z2 = tri_coords(vertices, faces, face[r] & fmask)
            lok, rok, L0, L1, L2, L3, L4, L5, R0, R1, R2, R3, R4, R5 = clip_box(
                x0, y0, z0, x1, y1, z1, x2, y2, z2, axis, p, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0],
                upper[r, 1], upper[r, 2])
            if lok:
                grow_box(fb[0], L0, L1, L2, L3, L4, L5)
                f_nl += 1
            if rok:
                grow_box(fb[1], R0, R1, R2, R3, R4, R5)
                f_nr += 1
    fa_l = box_area(fb[0])
    fa_r = box_area(fb[1])
    c_split = fa_l * f_nl + fa_r * f_nr
    for r in range(lt, gt):
        l0, l1, l2 = lower[r, 0], lower[r, 1], lower[r, 2]
        h0, h1, h2 = upper[r, 0], upper[r, 1], upper[r, 2]
        x0, y0, z0, x1, y1, z1, x2, y2, z2 = tri_coords(vertices, faces, face[r] & fmask)
        lok, rok, L0, L1, L2, L3, L4, L5, R0, R1, R2, R3, R4, R5 = clip_box(
            x0, y0, z0, x1, y1, z1, x2, y2, z2, axis, p, l0, l1, l2, h0, h1, h2)
        if lok and rok and budgets and (face[r] >> BUDGET_SHIFT) <= 1:
            # its budget is spent: it cannot be split, and goes whole to its centroid's side (Embree
            # bins such a reference by its centre)
            stats[ST_FORCED] += 1
            if l0 + h0 < p + p if axis == 0 else (l1 + h1 < p + p if axis == 1 else l2 + h2 < p + p):
                d = WHOLE_LEFT
                grow_box(lb, l0, l1, l2, h0, h1, h2)
                nl += 1
            else:
                d = WHOLE_RIGHT
                grow_box(rb, l0, l1, l2, h0, h1, h2)
                nr += 1
        elif lok and rok:
            # unsplitting (Stich et al. 4.4): keep it whole on a side when that is cheaper than the split
            c_wl = grown_area(fb[0], l0, l1, l2, h0, h1, h2) * f_nl + fa_r * (f_nr - 1)
            c_wr = fa_l * (f_nl - 1) + grown_area(fb[1], l0, l1, l2, h0, h1, h2) * f_nr
            d = WHOLE_LEFT if c_wl <= c_wr else WHOLE_RIGHT
            if extra < free:
                if not unsplitting or c_split < min(c_wl, c_wr):
                    d = DUPLICATE
                else:
                    stats[ST_UNSPLIT] += 1
            else:
                stats[ST_FORCED] += 1
            if d == DUPLICATE:
                grow_box(lb, L0, L1, L2, L3, L4, L5)
                grow_box(rb, R0, R1, R2, R3, R4, R5)
                nl += 1
                nr += 1
                extra += 1
            elif d == WHOLE_LEFT:
                grow_box(lb, l0, l1, l2, h0, h1, h2)
                nl += 1
            else:
                grow_box(rb, l0, l1, l2, h0, h1, h2)
                nr += 1
        elif lok:  # the triangle's part inside the box lies below the plane
            d = PIECE_LEFT
            grow_box(lb, L0, L1, L2, L3, L4, L5)
            nl += 1
        elif rok:
            d = PIECE_RIGHT
            grow_box(rb, R0, R1, R2, R3, R4, R5)
            nr += 1
        else:  # no part found (a conservative box beside its triangle): keep it whole, left
            d = WHOLE_LEFT
            grow_box(lb, l0, l1, l2, h0, h1, h2)
            nl += 1
        flags[r] = d
    if nl == 0 or nr == 0:
        return lt, gt, nl, nr, extra, np.inf
    return lt, gt, nl, nr, extra, box_area(lb) * nl + box_area(rb) * nr


@kernel
def spatial_apply(lower, upper, face, flags, faces, vertices, lt, gt, end, axis, p, fmask):
    """Carry out the decisions of ``spatial_partition`` on the straddlers ``[lt, gt)`` (rows
    ``[gt, end)`` are wholly right): left-going straddlers stay in front, right-going ones join the
    right set, a duplicate keeps its left part in its row and appends its right part behind
    ``end``. Returns ``(m, q)``: the left set is ``[.., m)``, the right set ``[m, q)``."""
    q = end
    i = lt
    k = gt
    while i < k:
        d = flags[i]
        if d == WHOLE_LEFT:
            i += 1
            continue
        if d == WHOLE_RIGHT:
            k -= 1
            swap_rows(lower, upper, face, i, k)
            flags[i] = flags[k]
            continue
        fc = face[i]
        x0, y0, z0, x1, y1, z1, x2, y2, z2 = tri_coords(vertices, faces, fc & fmask)
        lok, rok, L0, L1, L2, L3, L4, L5, R0, R1, R2, R3, R4, R5 = clip_box(
            x0, y0, z0, x1, y1, z1, x2, y2, z2, axis, p,
            lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
        if d == PIECE_RIGHT:
            _write_row(lower, upper, i, R0, R1, R2, R3, R4, R5)
            k -= 1
            swap_rows(lower, upper, face, i, k)
            flags[i] = flags[k]
            continue
        if d == DUPLICATE:
            _write_row(lower, upper, q, R0, R1, R2, R3, R4, R5)
            if fmask != -1:  # budgets: floor(n / 2) stays with the left part, ceil(n / 2) goes right
                bud = fc >> BUDGET_SHIFT
                face[i] = (fc & fmask) | ((bud // 2) << BUDGET_SHIFT)
                fc = (fc & fmask) | ((bud - bud // 2) << BUDGET_SHIFT)
            face[q] = fc
            q += 1
        _write_row(lower, upper, i, L0, L1, L2, L3, L4, L5)
        i += 1
    return i, q


@inline
def split_node(lower, upper, face, flags, faces, vertices, s, side, b, n, cap, cb, p_lower, p_upper, p_first,
               p_count, n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, scratch, sscratch,
               kids, kids_cb, stats):
    """Decide and carry out the split of one node: pool slot ``s`` (at ``side`` of its region, box
    already written) over rows ``[b, b + n)`` of its slice ``[b, b + cap)``, centroid bounds ``cb``.

    Returns ``LEAF`` or ``SPLIT``; for a split, ``kids[0], kids[1]`` receive the children's
    ``(slot, side, b, n, cap)`` and ``kids_cb`` their centroid bounds."""
    bins, bins_n, rarea, child, child_cb, scales, child_rows = scratch
    sides = sscratch[7]
    e = b + n
    if small_leaf(n, min_leaf):
        p_first[s] = b
        p_count[s] = n
        return LEAF
    node_lo = p_lower[s]
    node_hi = p_upper[s]
    area = half_area(node_lo[0], node_lo[1], node_lo[2], node_hi[0], node_hi[1], node_hi[2])
    # 1. object split
    nb = bins_for(n, n_bins)
    bin_scales(cb, nb, scales)
    clear_row_bins(bins, bins_n, nb)
    accumulate_xyz_bins(lower, upper, b, e, cb, scales, nb, bins, bins_n)
    axis, split_bin, obj_cost = sweep_row_bins(n, nb, scales, bins, bins_n, rarea, child_rows)
    if axis >= 0:
        box_from_row(child_rows[0], child[0])
        box_from_row(child_rows[1], child[1])
    # 2. spatial split where the object split's children overlap
    if axis >= 0:
        overlap = half_area(max(child[0, 0], child[1, 0]), max(child[0, 1], child[1, 1]),
                            max(child[0, 2], child[1, 2]), min(child[0, 3], child[1, 3]),
                            min(child[0, 4], child[1, 4]), min(child[0, 5], child[1, 5]))
    else:
        overlap = np.inf
    s_axis = -1
    s_k = -1
    s_cost = np.inf
    sbn = sb
    # alpha_area < 0: Embree's test, relative to the node (overlap >= -alpha_area * A(node))
    if (overlap >= alpha_area if alpha_area >= 0 else overlap >= -alpha_area * area) and area > 0:
        if cap > n:
            stats[ST_TRIED] += 1
            stats[ST_BINNED] += n
            sbn = spatial_bins_for(n, sb)
            spatial_bins(lower, upper, face, faces, vertices, b, e, node_lo, node_hi, sbn, sscratch,
                         FACE_MASK if (unsplitting & BUDGETS) != 0 else np.int32(-1))
            s_axis, s_k, s_cost = spatial_sweep(n, sbn, sscratch)
        else:
            stats[ST_EXHAUSTED] += 1
    # 3. the cheaper, the leaf rule
    spatial = s_axis >= 0 and s_cost < obj_cost
    if make_leaf(n, s_cost if spatial else obj_cost, area, ct, ci, max_leaf):
        p_first[s] = b
        p_count[s] = n
        return LEAF
    nl = nr = 0
    m = q = 0
    if spatial:
        p = sscratch[3][s_axis, s_k]
        lt, gt, nl, nr, extra, cost = spatial_partition(lower, upper, face, flags, faces, vertices, b, n, cap,
                                                        s_axis, s_k, sbn, sscratch, unsplitting, stats)
        if cost < obj_cost:
            m, q = spatial_apply(lower, upper, face, flags, faces, vertices, lt, gt, e, s_axis, p,
                                 FACE_MASK if (unsplitting & BUDGETS) != 0 else np.int32(-1))
            stats[ST_SPATIAL] += 1
            stats[ST_DUP] += extra
            for k in range(6):
                child[0, k] = sides[0, k]
                child[1, k] = sides[1, k]
            centroid_bounds(lower, upper, b, m, child_cb[0])
            centroid_bounds(lower, upper, m, q, child_cb[1])
        else:  # unsplitting made it dearer than the object split (or left a side empty)
            stats[ST_REJECTED] += 1
            spatial = False
            if make_leaf(n, obj_cost, area, ct, ci, max_leaf):
                p_first[s] = b
                p_count[s] = n
                return LEAF
    flip = False
    object_split = False
    wl = wr = 0.0
    if not spatial:
        if axis >= 0:
            # (the rows may have been reordered by a rejected spatial split; the bins still hold)
            n_below = 0
            for j in range(split_bin):
                n_below += bins_n[axis, j]
            flip = cap > n and 2 * n_below < n  # the left set is the smaller: it goes behind, and moves
            m, wl, wr = partition_bins(lower, upper, face, b, e, axis, split_bin, cb[axis], scales[axis], nb,
                                       child_cb, flip)
            object_split = True
            stats[ST_OBJECT] += 1
        else:  # no SAH split (all centroids in one point): median of the range
            m = (b + e) // 2
            rows_box(lower, upper, b, m, child[0])
            rows_box(lower, upper, m, e, child[1])
            centroid_bounds(lower, upper, b, m, child_cb[0])
            centroid_bounds(lower, upper, m, e, child_cb[1])
            stats[ST_MEDIAN] += 1
        q = e
    # rows [b, m) and [m, q): the left and the right set, or (flip) the right and the left set
    nl = q - m if flip else m - b
    nr = q - nl - b
    # share the free rows between the children in proportion to the sums of their references' areas
    used = nl + nr
    free = cap - used
    if not object_split:
        wl = rows_area(lower, upper, b, m)
        wr = rows_area(lower, upper, m, q)
    # (the area sums are float32 and overflow to inf from extents of about 2e19; inf / inf is NaN,
    # and int(NaN) is undefined: it gave a huge negative capacity and writes out of bounds, so the
    # share is used only when it is a number in [0, 1], else the counts decide)
    share = wl / (wl + wr) if wl + wr > 0 else -1.0
    if share >= 0.0 and share <= 1.0:
        fl = min(free, max(0, int(free * share)))
    else:
        fl = free * nl // used
    cl = nl + fl
    if not flip:  # [left | right | free] -> [left | free_l | right | free_r]
        if fl > 0:
            move_rows_up(lower, upper, face, m, m + fl, nr)
        bl = b
        br = b + cl
    else:  # [right | left | free] -> [right | free_r | left | free_l]
        fr = free - fl
        if fr > 0:
            move_rows_up(lower, upper, face, m, m + fr, nl)
        br = b
        bl = b + nr + fr
    c = child_pair(s, side, 0, cl, cap)
    p_first[s] = c
    p_count[s] = 0
    for k in range(3):
        p_lower[c, k] = child[0, k]
        p_upper[c, k] = child[0, 3 + k]
        p_lower[c + 1, k] = child[1, k]
        p_upper[c + 1, k] = child[1, 3 + k]
    kids[0, 0] = c
    kids[0, 1] = topdown.END
    kids[0, 2] = bl
    kids[0, 3] = nl
    kids[0, 4] = cl
    kids[1, 0] = c + 1
    kids[1, 1] = START
    kids[1, 2] = br
    kids[1, 3] = nr
    kids[1, 4] = cap - cl
    for k in range(6):
        kids_cb[0, k] = child_cb[0, k]
        kids_cb[1, k] = child_cb[1, k]
    return SPLIT


@batch_kernel
def build_subtree(lower, upper, face, flags, faces, vertices, item, item_cb, p_lower, p_upper, p_first,
                  p_count, n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, stats):
    """Build the whole subtree of work item ``item`` (``slot, side, b, n, cap``; centroid bounds
    ``item_cb``) depth first."""
    scratch = new_object_scratch(n_bins)
    sscratch = new_spatial_scratch(sb)
    kids = np.empty((2, 5), np.int64)
    kids_cb = np.empty((2, 6), np.float32)
    stack = np.empty((64, 5), np.int64)
    stack_cb = np.empty((64, 6), np.float32)
    stack[0] = item
    stack_cb[0] = item_cb
    sp = 1
    while sp > 0:
        sp -= 1
        r = split_node(lower, upper, face, flags, faces, vertices, stack[sp, 0], stack[sp, 1], stack[sp, 2],
                       stack[sp, 3], stack[sp, 4], stack_cb[sp], p_lower, p_upper, p_first, p_count, n_bins, sb, ct,
                       ci, min_leaf, max_leaf, alpha_area, unsplitting, scratch, sscratch, kids, kids_cb, stats)
        if r == LEAF:
            stats[N_STATS] += 1
            continue
        if sp + 2 > stack.shape[0]:  # spatial splits can make the tree deeper than log2(n)
            size = 2 * stack.shape[0]
            grown = np.empty((size, 5), np.int64)
            grown[:sp] = stack[:sp]
            stack = grown
            grown_cb = np.empty((size, 6), np.float32)
            grown_cb[:sp] = stack_cb[:sp]
            stack_cb = grown_cb
        # the larger child first, so that the smaller is built first and the stack stays short
        big = 0 if kids[0, 3] >= kids[1, 3] else 1
        for t in range(2):
            k = big if t == 0 else 1 - big
            for c in range(5):
                stack[sp, c] = kids[k, c]
            for c in range(6):
                stack_cb[sp, c] = kids_cb[k, c]
            sp += 1


@parallel_kernel
def build_tasks(lower, upper, face, flags, faces, vertices, tasks, tasks_cb, p_lower, p_upper, p_first, p_count,
                n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, stats):
    """Build the subtrees of ``tasks`` in parallel; ``stats[t]`` receives task ``t``'s counters."""
    n_t = tasks.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_t)):
        while True:
            t = next_task(counter, n_t)
            if t < 0:
                break
            build_subtree(lower, upper, face, flags, faces, vertices, tasks[t], tasks_cb[t], p_lower, p_upper,
                          p_first, p_count, n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, stats[t])


@batch_kernel
def split_level_worker(lower, upper, face, flags, faces, vertices, items, items_cb, p_lower, p_upper, p_first,
                       p_count, n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, counter, children,
                       children_cb, stats):
    """One worker of ``split_level``: items taken from ``counter`` until none is left."""
    n_t = items.shape[0]
    while True:
        t = next_task(counter, n_t)
        if t < 0:
            break
        scratch = new_object_scratch(n_bins)
        sscratch = new_spatial_scratch(sb)
        kids = children[2 * t:2 * t + 2]
        kids_cb = children_cb[2 * t:2 * t + 2]
        r = split_node(lower, upper, face, flags, faces, vertices, items[t, 0], items[t, 1], items[t, 2],
                       items[t, 3], items[t, 4], items_cb[t], p_lower, p_upper, p_first, p_count, n_bins, sb, ct,
                       ci, min_leaf, max_leaf, alpha_area, unsplitting, scratch, sscratch, kids, kids_cb, stats[t])
        if r == LEAF:
            stats[t, N_STATS] += 1
            kids[0, 0] = -1
            kids[1, 0] = -1


@parallel_kernel
def split_level(lower, upper, face, flags, faces, vertices, items, items_cb, p_lower, p_upper, p_first, p_count,
                n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, children, children_cb, stats):
    """Split every node of one level of the top of the tree in parallel: ``children[2t], [2t+1]``
    receive item ``t``'s children (slot -1 when it became a leaf), ``stats[t]`` its counters."""
    counter = new_counter()
    for _w in prange(workers(items.shape[0])):
        split_level_worker(lower, upper, face, flags, faces, vertices, items, items_cb, p_lower, p_upper, p_first,
                           p_count, n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting, counter, children,
                           children_cb, stats)


@kernel
def _copy_refs(src_lower, src_upper, src_face, lower, upper, face):
    for i in range(src_face.shape[0]):
        for c in range(3):
            lower[i, c] = src_lower[i, c]
            upper[i, c] = src_upper[i, c]
        face[i] = src_face[i]


BINNEDS_OVERLAP = 0.2
"""``variant="binneds"``: spatial splits are tried where the best object split's children overlap
by at least this fraction of the node's area (Embree 2.7's BinnedS)."""


def binneds_budgets(lower, upper):
    """Embree 2.7's per-triangle split budget (BVH8): ``4 + min(123, max(1, ceil(10 N A_i / sum A)))``
    references, ``A_i`` the half area of triangle ``i``'s box."""
    d = np.maximum(upper.astype(np.float64) - lower.astype(np.float64), 0.0)
    a = d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]
    a = np.where(np.isfinite(a), a, 0.0)
    total = a.sum()
    share = np.ceil(10.0 * len(a) * a / total) if total > 0 else np.zeros(len(a))
    return (4 + np.minimum(123, np.maximum(1, share))).astype(np.int64)


STAT_NAMES = ("spatial_splits", "object_splits", "median_splits", "unsplit", "forced_unsplit",
              "budget_exhausted_nodes", "spatial_tried", "spatial_rejected", "duplicated",
              "spatial_binned_references", "leaves")


@register_builder("sbvh", SBVHOptions, summary="SBVH: binned SAH with spatial splits and reference unsplitting "
                  "(the paper's BinnedS)", reference="Stich, Friedrich, Dietrich, Spatial splits in BVHs, HPG 2009",
                  splits=True)
def build_sbvh(refs: References, geometry, opts: SBVHOptions, progress, workspace=None) -> BuildResult:
    """Build an SBVH (see the module docstring). Statistics: ``references`` (in leaves),
    ``reference_capacity`` (the budget, ``floor(max_references F)``), ``spatial_splits``,
    ``object_splits``, ``median_splits``, ``duplicated`` (references added by splits), ``unsplit``
    (straddlers kept whole because that was cheaper), ``forced_unsplit`` (kept whole because the
    slice was full), ``budget_exhausted_nodes`` (nodes that would have tried a spatial split but had
    no free rows), ``budget_exhausted`` (either of the last two happened), ``spatial_tried``,
    ``spatial_rejected`` (chosen by the sweep, dearer than the object split after unsplitting),
    ``spatial_binned_references`` (the work of spatial binning), ``leaves``, ``parallel_tasks``,
    ``peak_reference_bytes`` (the reference arrays and decision flags of the build)."""
    timer = PhaseTimer(progress)
    vertices, faces = geometry
    n0 = refs.face.shape[0]
    ct, ci, min_leaf, max_leaf = opts.cost_args()
    n_bins = int(opts.n_bins)
    sb = int(opts.spatial_bins)
    binneds = opts.variant == "binneds"
    unsplitting = int(bool(opts.unsplitting) and not binneds) * UNSPLIT
    if binneds:
        if n0 >= 1 << BUDGET_SHIFT:
            raise ValueError(f"variant='binneds' keeps split budgets in the face ids: at most {(1 << BUDGET_SHIFT) - 1} "
                             f"triangles, got {n0}")
        budgets = binneds_budgets(refs.lower, refs.upper)
        cap_total = int(budgets.sum())  # no global cap: room for every triangle's whole budget
        unsplitting |= BUDGETS
    else:
        cap_total = max(n0, int(math.floor(float(opts.max_references) * n0)))
    with timer.phase("top levels"):
        if cap_total == n0:
            lower, upper, face = refs  # no room to grow: the build's own arrays
        else:
            lower = aligned_empty((cap_total, 3), np.float32)
            upper = aligned_empty((cap_total, 3), np.float32)
            face = aligned_empty(cap_total, np.int32)
            _copy_refs(refs.lower, refs.upper, refs.face, lower, upper, face)
        flags = np.zeros(cap_total, np.uint8)
        pool = new_pool(2 * cap_total - 1, workspace)
        lo, hi = union_box(refs.lower, refs.upper)
        pool.lower[0], pool.upper[0] = lo, hi
        alpha_area = float(opts.alpha) * half_area(lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])
        if binneds:
            face[:n0] |= budgets.astype(np.int32) << BUDGET_SHIFT
            alpha_area = -BINNEDS_OVERLAP  # relative to the node
        cb = np.empty(6, np.float32)
        centroid_bounds(lower, upper, 0, n0, cb)
        root = np.array([0, START, 0, n0, cap_total], np.int64)
        args = (n_bins, sb, ct, ci, min_leaf, max_leaf, alpha_area, unsplitting)
        # the top of the tree, level by level (one prange over a level's nodes), down to the tasks
        threshold = topdown.task_threshold(n0)
        level, level_cb = root[None], cb[None].copy()
        tasks, tasks_cb, top_stats = [], [], np.zeros(N_STATS + 1, np.int64)
        while level.shape[0]:
            children = np.empty((2 * level.shape[0], 5), np.int64)
            children_cb = np.empty((2 * level.shape[0], 6), np.float32)
            level_stats = np.zeros((level.shape[0], N_STATS + 1), np.int64)
            split_level(lower, upper, face, flags, faces, vertices, level, level_cb, *pool, *args, children,
                        children_cb, level_stats)
            top_stats += level_stats.sum(axis=0)
            keep = children[:, 0] >= 0
            children, children_cb = children[keep], children_cb[keep]
            small = children[:, 3] <= threshold
            tasks.append(children[small])
            tasks_cb.append(children_cb[small])
            level, level_cb = np.ascontiguousarray(children[~small]), np.ascontiguousarray(children_cb[~small])
        tasks, tasks_cb = np.concatenate(tasks), np.concatenate(tasks_cb)
        order = np.argsort(-tasks[:, 3], kind="stable")
        tasks, tasks_cb = np.ascontiguousarray(tasks[order]), np.ascontiguousarray(tasks_cb[order])
    with timer.phase("subtrees"):
        task_stats = np.zeros((tasks.shape[0], N_STATS + 1), np.int64)
        build_tasks(lower, upper, face, flags, faces, vertices, tasks, tasks_cb, *pool, *args, task_stats)
    totals = top_stats + task_stats.sum(axis=0)
    if binneds:
        face &= FACE_MASK
    leaf = pool.count > 0
    n_refs = int(pool.count[leaf].sum())
    stats = {name: int(v) for name, v in zip(STAT_NAMES, totals)}
    stats.update(references=n_refs, reference_capacity=int(cap_total),
                 budget_exhausted=bool(stats["budget_exhausted_nodes"] > 0 or stats["forced_unsplit"] > 0),
                 peak_reference_bytes=int(cap_total * (REF_BYTES + 1)), parallel_tasks=int(tasks.shape[0]),
                 peak_bytes=int(n0 * REF_BYTES + (cap_total * REF_BYTES if cap_total > n0 else 0) + flags.nbytes
                                + sum(a.nbytes for a in pool)),
                 allocated_bytes=int((cap_total * REF_BYTES if cap_total > n0 else 0) + flags.nbytes
                                     + sum(a.nbytes for a in pool)))
    return BuildResult(pool, 0, References(lower, upper, face), timer.phases, stats)
