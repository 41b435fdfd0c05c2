"""Binned SAH (Wald, "On fast construction of SAH-based bounding volume hierarchies", 2007).

Embree's default builder ("BinnedSAH" in the paper): at every node the reference centroids are
projected into equal bins per axis over the node's centroid bounds; the SAH is evaluated at the bin
boundaries of each axis and the cheapest wins. Work per node is O(n) plus O(bins).

Steps of one node (``binned_node`` and ``split_node``):

1. centroid bounds of the node;
2. bin every reference on every axis (count and box per bin);
3. sweep the bins right to left (suffix boxes), then left to right (the cost of every boundary);
4. the leaf rule of ``kernels/sah.py``; no valid split above ``max_leaf_size`` -> median split;
5. in-place partition of the references themselves by bin (the rows of ``lower, upper, face`` move,
   so later passes read memory in order), child boxes from the bin sweep.

Small nodes use fewer bins, Embree's ``min(n_bins, 4 + n // 20)``: clearing and sweeping 3 x 32
bins is the fixed cost that dominates near the leaves (DESIGN.md section 6), and nodes below about
30 references are most of a tree's nodes. Measured on the 14 scenes with 4 views each at the
tracer's width (8-wide, 4-triangle leaf blocks; ``benchmarks/bench_bonsais.py``) against the
earlier ``min(n_bins, max(4, n // 2))``: work per primary / AO / diffuse ray 0.971 / 0.974 /
0.990 for binned (Sponza Dabrovic 0.68 / 0.72 / 0.84, every other scene within 0.95-1.02),
1.000 / 1.000 / 1.002 for bonsai's mini trees, 1.008 / 1.002 / 1.006 for bonsais', 0.999 / 1.003
/ 1.003 for the SBVH's object bins; SAH +0.2 to +0.3 %. (With single-triangle leaves and 4-wide
nodes it had been measured without a gain in build time, and not taken.)

The build runs on 32-byte reference rows with the vector kernels of ``kernels/bins.py`` (one
vector computation of the three bin indices and three vector maxima into the bins per reference,
32-byte row swaps in the partition): the same trees as the scalar kernels below, which stay as
their reference (the SBVH bins with the same vector kernels, ``accumulate_xyz_bins``). Measured
on Crytek Sponza against the scalar build (same trees): 105-107 -> 83-84 ms at 2 threads.

Parallelism (``parallel.py``): the root's binning runs over chunks in parallel, the levels of the
top of the tree are built breadth first with one ``prange`` over the nodes of a level, and the
subtrees below ``task_threshold`` references are built depth first as parallel tasks.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.aabb import half_area, half_area32
from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..kernels.sah import make_leaf, small_leaf
from ..options import BinnedOptions
from ..registry import register_builder
from . import topdown
from .common import BuildResult, PhaseTimer, References
from ..kernels.bins import (accumulate_row_bins, bin_index, clear_row_bins, merge_row_bins, pack_rows, partition_row_bins,
                            read_bin_counts, rows_box, rows_centroid_bounds, sweep_row_bins, unpack_rows)
from ..kernels.rows import add_centroid, grow_box, swap_rows
from .topdown import child_pair, new_stack, push, push_children

INF32 = np.float32(np.inf)


@kernel
def new_scratch(n_bins):
    """Scratch of one worker: bin boxes ``(3, n_bins, 6)`` float32 (lower xyz, upper xyz), bin
    counts ``(3, n_bins)``, suffix costs ``(3, n_bins)``, child boxes ``(2, 6)`` and child centroid
    bounds ``(2, 6)`` (lower xyz, upper xyz), bin scales ``(3,)``."""
    return (np.empty((3, n_bins, 6), np.float32), np.empty((3, n_bins), np.int64), np.empty((3, n_bins), np.float32),
            np.empty((2, 6), np.float32), np.empty((2, 6), np.float32), np.empty(3, np.float32))


@inline
def bins_for(n, n_bins):
    """Bins used for a node of ``n`` references: Embree's ``min(n_bins, 4 + n // 20)``."""
    return min(n_bins, 4 + n // 20)


@inline
def bin_scales(cb, nb, scales):
    """Per-axis bin scale into ``scales``: 0 for an axis of zero centroid extent, and for one so
    small (denormal) that the scale overflows float32: every centroid but the lowest would land in
    the last bin, and peeling one reference off per level builds a chain (found by the api fuzzer:
    depth 73 for 94 triangles of coordinates near 1e-42). Such an axis counts as flat; when all
    three are, the node is split at the median."""
    k = np.float32(nb) * np.float32(0.9999)
    for a in range(3):
        ext = cb[3 + a] - cb[a]
        s = k / ext if ext > 0 else np.float32(0)
        scales[a] = s if s < np.float32(np.inf) else np.float32(0)


@kernel
def clear_bins(bins, bins_n, nb):
    for a in range(3):
        for j in range(nb):
            bins_n[a, j] = 0
            for c in range(3):
                bins[a, j, c] = INF32
                bins[a, j, 3 + c] = -INF32


@kernel
def accumulate_bins(lower, upper, b, e, cb, scales, nb, bins, bins_n):
    """Add rows ``[b, e)`` to the bins (which must be cleared or hold earlier rows)."""
    s0, s1, s2 = scales[0], scales[1], scales[2]
    m0, m1, m2 = cb[0], cb[1], cb[2]
    for i in range(b, e):
        lx, ly, lz = lower[i, 0], lower[i, 1], lower[i, 2]
        ux, uy, uz = upper[i, 0], upper[i, 1], upper[i, 2]
        for a in range(3):
            if a == 0:
                s, c, m = s0, lx + ux, m0
            elif a == 1:
                s, c, m = s1, ly + uy, m1
            else:
                s, c, m = s2, lz + uz, m2
            if s == 0:
                continue
            j = bin_index(c, m, s, nb)
            bins_n[a, j] += 1
            grow_box(bins[a, j], lx, ly, lz, ux, uy, uz)


@kernel
def sweep_bins(n, nb, scales, bins, bins_n, rarea, child):
    """Cheapest bin boundary over the three axes. Returns ``(axis, split_bin, sum_an)``, axis -1
    when no boundary leaves both sides non-empty. ``child[0], child[1]`` receive the child boxes.

    Areas and costs are float32 and the loops branch-free (the near-leaf nodes are many, and this
    sweep is most of their cost); ``rarea`` (``(3, n_bins)`` float32 scratch) holds the suffix
    costs ``A_R N_R``.
    """
    for a in range(3):
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        cnt = 0
        for j in range(nb - 1, 0, -1):
            bb = bins[a, j]
            lx = min(lx, bb[0])
            ly = min(ly, bb[1])
            lz = min(lz, bb[2])
            ux = max(ux, bb[3])
            uy = max(uy, bb[4])
            uz = max(uz, bb[5])
            cnt += bins_n[a, j]
            rarea[a, j] = half_area32(lx, ly, lz, ux, uy, uz) * np.float32(cnt)
    best = INF32
    best_axis = -1
    best_bin = -1
    best_off = n + 1
    for a in range(3):
        if scales[a] == 0:
            continue
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        nl = 0
        for j in range(nb - 1):
            bb = bins[a, j]
            lx = min(lx, bb[0])
            ly = min(ly, bb[1])
            lz = min(lz, bb[2])
            ux = max(ux, bb[3])
            uy = max(uy, bb[4])
            uz = max(uz, bb[5])
            nl += bins_n[a, j]
            cost = half_area32(lx, ly, lz, ux, uy, uz) * np.float32(nl) + rarea[a, j + 1]
            # equal costs go to the most balanced split: when the areas underflow float32 (a mesh
            # of size 1e-30) every cost is 0, and the first boundary peels a few references off
            # per level (the api fuzzer: binned_pre depth 38 for 112 references)
            if 0 < nl < n and cost <= best:
                off = abs(2 * nl - n)
                if cost < best or off < best_off:
                    best = cost
                    best_axis = a
                    best_bin = j + 1
                    best_off = off
    if best_axis >= 0:
        for sd in range(2):
            for c in range(3):
                child[sd, c] = INF32
                child[sd, 3 + c] = -INF32
        for j in range(nb):
            bb = bins[best_axis, j]
            grow_box(child[0 if j < best_bin else 1], bb[0], bb[1], bb[2], bb[3], bb[4], bb[5])
    return best_axis, best_bin, np.float64(best)


@kernel
def partition_rows(lower, upper, face, b, e, axis, split_bin, cmin, scale, nb, child_cb):
    """Hoare partition of rows ``[b, e)``: bin < ``split_bin`` first; returns the split position.
    The centroid bounds of both sides are accumulated into ``child_cb[0], child_cb[1]``."""
    for sd in range(2):
        for c in range(3):
            child_cb[sd, c] = INF32
            child_cb[sd, 3 + c] = -INF32
    left = child_cb[0]
    right = child_cb[1]
    i = b
    j = e - 1
    while True:
        while i <= j and bin_index(lower[i, axis] + upper[i, axis], cmin, scale, nb) < split_bin:
            add_centroid(left, lower, upper, i)
            i += 1
        while i <= j and bin_index(lower[j, axis] + upper[j, axis], cmin, scale, nb) >= split_bin:
            add_centroid(right, lower, upper, j)
            j -= 1
        if i >= j:
            break
        swap_rows(lower, upper, face, i, j)
        add_centroid(left, lower, upper, i)
        add_centroid(right, lower, upper, j)
        i += 1
        j -= 1
    return i


# ---------------------------------------------------------------- the build, over 32-byte rows
@kernel
def new_row_scratch(n_bins):
    """Scratch of one worker for the row kernels (``kernels/bins.py``): bins ``(3, n_bins, 8)``,
    counts ``(3, n_bins)``, suffix costs ``(3, n_bins)``, child rows ``(2, 8)``, child centroid
    bounds ``(2, 6)``, bin scales ``(4,)`` (the last 0: a vector load reads four)."""
    scales = np.zeros(4, np.float32)
    return (np.empty((3, n_bins, 8), np.float32), np.empty((3, n_bins), np.int64), np.empty((3, n_bins), np.float32),
            np.empty((2, 8), np.float32), np.empty((2, 6), np.float32), scales)


@inline
def split_node(rows, s, b, e, side, cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf,
               scratch, binned):
    """Decide and carry out the split of one node (pool slot ``s`` over rows ``[b, e)`` whose
    centroid bounds are ``cb``, 6 floats).

    When ``binned`` is True the bins in ``scratch`` already hold the node's references (the root,
    binned in parallel). Returns the split position ``m`` and the left child's slot ``c``, or
    ``(-1, -1)`` when the node became a leaf; the children's centroid bounds are left in
    ``scratch[4]``.
    """
    bins, bins_n, rarea, child, child_cb, scales = scratch
    n = e - b
    if small_leaf(n, min_leaf):
        p_first[s] = b
        p_count[s] = n
        return -1, -1
    area = half_area(p_lower[s, 0], p_lower[s, 1], p_lower[s, 2], p_upper[s, 0], p_upper[s, 1], p_upper[s, 2])
    nb = bins_for(n, n_bins)
    bin_scales(cb, nb, scales)
    if not binned:
        clear_row_bins(bins, bins_n, nb)
        accumulate_row_bins(rows, b, e, cb, scales, nb, bins, bins_n)
    axis, split_bin, sum_an = sweep_row_bins(n, nb, scales, bins, bins_n, rarea, child)
    if make_leaf(n, sum_an, area, ct, ci, max_leaf):
        p_first[s] = b
        p_count[s] = n
        return -1, -1
    if axis >= 0:
        m = partition_row_bins(rows, b, e, axis, split_bin, cb[axis], scales[axis], nb, child_cb)
    else:
        m = (b + e) // 2  # no SAH split (all centroids in one point): median of the range
        rows_box(rows, b, m, child[0])
        rows_box(rows, m, e, child[1])
        for sd in range(2):
            for k in range(6):
                child_cb[sd, k] = cb[k]
    c = child_pair(s, side, b, m, e)
    p_first[s] = c
    p_count[s] = 0
    for k in range(3):
        p_lower[c, k] = -child[0, k]
        p_upper[c, k] = child[0, 4 + k]
        p_lower[c + 1, k] = -child[1, k]
        p_upper[c + 1, k] = child[1, 4 + k]
    return m, c


@batch_kernel
def binned_subtree(rows, slot, b, e, side, cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf,
                   max_leaf):
    """Build the whole subtree over rows ``[b, e)`` rooted at pool ``slot`` (box already written,
    centroid bounds ``cb``)."""
    topdown.warm_region(p_lower, p_upper, p_first, p_count, slot, side, e - b)
    scratch = new_row_scratch(n_bins)
    child_cb = scratch[4]
    stack = new_stack()
    stack_cb = np.empty((stack.shape[0], 6), np.float32)
    sp = push(stack, 0, slot, b, e, side)
    stack_cb[0] = cb
    while sp > 0:
        sp -= 1
        s = stack[sp, 0]
        b0 = stack[sp, 1]
        e0 = stack[sp, 2]
        m, c = split_node(rows, s, b0, e0, stack[sp, 3], stack_cb[sp], p_lower, p_upper, p_first, p_count, n_bins,
                          ct, ci, min_leaf, max_leaf, scratch, False)
        if m >= 0:
            sp = push_children(stack, sp, c, b0, m, e0)
            # push_children pushes the larger child first; its centroid bounds go with it
            if (m - b0) >= (e0 - m):
                stack_cb[sp - 2] = child_cb[0]
                stack_cb[sp - 1] = child_cb[1]
            else:
                stack_cb[sp - 2] = child_cb[1]
                stack_cb[sp - 1] = child_cb[0]


@parallel_kernel
def binned_tasks(rows, tasks, tasks_cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf):
    """Build the subtrees of ``tasks`` (rows ``slot, b, e, side``; centroid bounds ``tasks_cb``) in parallel."""
    n_t = tasks.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_t)):
        while True:
            t = next_task(counter, n_t)
            if t < 0:
                break
            binned_subtree(rows, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3], tasks_cb[t], p_lower, p_upper,
                           p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf)


@parallel_kernel
def binned_level(rows, items, items_cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf,
                 children, children_cb):
    """Split every node of one level in parallel; ``children[2i], children[2i+1]`` receive the
    children of item ``i`` (slot -1 when it became a leaf) and ``children_cb`` their centroid bounds."""
    counter = new_counter()
    for _w in prange(workers(items.shape[0])):
        level_worker(rows, items, items_cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf,
                     counter, children, children_cb)


@batch_kernel
def level_worker(rows, items, items_cb, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf,
                 counter, children, children_cb):
    """One worker of ``binned_level``: items taken from ``counter`` until none is left."""
    n_t = items.shape[0]
    while True:
        t = next_task(counter, n_t)
        if t < 0:
            break
        scratch = new_row_scratch(n_bins)
        s, b, e, sd = items[t, 0], items[t, 1], items[t, 2], items[t, 3]
        m, c = split_node(rows, s, b, e, sd, items_cb[t], p_lower, p_upper, p_first, p_count, n_bins, ct, ci,
                          min_leaf, max_leaf, scratch, False)
        topdown.write_children(children, t, m, c, b, e)
        children_cb[2 * t] = scratch[4][0]
        children_cb[2 * t + 1] = scratch[4][1]


@parallel_kernel
def bin_root(rows, n_bins, n_chunks):
    """Centroid bounds and bins of all rows, accumulated over ``n_chunks`` chunks in parallel and
    merged in chunk order (the result does not depend on the thread count). Returns
    ``(scratch, cb)`` ready for ``split_node(..., binned=True)``."""
    n = rows.shape[0]
    nb = bins_for(n, n_bins)
    step = (n + n_chunks - 1) // n_chunks
    part_cb = np.empty((n_chunks, 6), np.float32)
    for k in prange(n_chunks):
        rows_centroid_bounds(rows, min(n, k * step), min(n, (k + 1) * step), part_cb[k])
    cb = np.empty(6, np.float32)
    for a in range(3):
        cb[a] = part_cb[:, a].min()
        cb[3 + a] = part_cb[:, 3 + a].max()
    scratch = new_row_scratch(n_bins)
    bins, bins_n, rarea, child, child_cb, scales = scratch
    bin_scales(cb, nb, scales)
    p_bins = np.empty((n_chunks, 3, n_bins, 8), np.float32)
    p_n = np.empty((n_chunks, 3, n_bins), np.int64)
    for k in prange(n_chunks):
        clear_row_bins(p_bins[k], p_n[k], nb)
        accumulate_row_bins(rows, min(n, k * step), min(n, (k + 1) * step), cb, scales, nb, p_bins[k], p_n[k])
    clear_row_bins(bins, bins_n, nb)
    for k in range(n_chunks):
        merge_row_bins(bins, p_bins[k], nb)
    read_bin_counts(bins, bins_n, nb)
    return scratch, cb


def packed_rows(refs: References, workspace=None) -> np.ndarray:
    """The 32-byte rows (``(n, 8)`` float32, ``kernels/bins.py``) of ``refs``, packed in parallel
    into an array of ``workspace`` (reused by its next build) or a new one: what ``binned``,
    ``binned_pre`` and Bonsai's partition and mini trees build on."""
    n = refs.face.shape[0]
    rows = np.empty((n, 8), np.float32) if workspace is None else workspace.take("rows", (n, 8))
    pack_rows(refs.lower, refs.upper, refs.face, rows)
    return rows


def binned_build(refs: References, opts, timer: PhaseTimer, workspace=None) -> BuildResult:
    """Binned SAH over ``refs`` from the root (shared by ``binned`` and ``binned_pre``), on 32-byte
    rows (``kernels/bins.py``): packed at the start, unpacked into ``refs`` (reordered into leaf
    order) at the end."""
    n = refs.face.shape[0]
    args = (int(opts.n_bins), *opts.cost_args())
    lower, upper, face = refs  # reordered in place (the build owns them)
    with timer.phase("top levels"):
        rows = packed_rows(refs, workspace)
        pool = topdown.root_pool(lower, upper, workspace)
        threshold = topdown.task_threshold(n)
        scratch, cb = bin_root(rows, args[0], 64)
        if n > threshold:
            m, c = split_node(rows, 0, 0, n, topdown.START, cb, *pool, *args, scratch, True)
            items = topdown.children_items(m, c, 0, n)
            items_cb = np.ascontiguousarray(scratch[4][: len(items)])
        else:
            items, items_cb = topdown.root_item(n), cb[None].copy()

        def split_level(level, level_cb):
            children = np.empty((2 * level.shape[0], 4), np.int64)
            children_cb = np.empty((2 * level.shape[0], 6), np.float32)
            binned_level(rows, level, level_cb, *pool, *args, children, children_cb)
            return children, children_cb

        tasks, tasks_cb = topdown.breadth_first(items, items_cb, threshold, split_level)
    with timer.phase("subtrees"):
        binned_tasks(rows, tasks, tasks_cb, *pool, *args)
    with timer.phase("unpack"):
        unpack_rows(rows, lower, upper, face)
    return BuildResult(pool, 0, References(lower, upper, face), timer.phases)


@register_builder("binned", BinnedOptions, summary="binned SAH, 32 bins (Embree's default, the paper's BinnedSAH)",
                  reference="Wald, On fast construction of SAH-based BVHs, IEEE RT 2007")
def build_binned(refs: References, geometry, opts: BinnedOptions, progress, workspace=None) -> BuildResult:
    return binned_build(refs, opts, PhaseTimer(progress), workspace)
