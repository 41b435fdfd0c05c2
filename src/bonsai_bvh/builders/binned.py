"""Binned SAH (Wald, "On fast construction of SAH-based bounding volume hierarchies", 2007).

Embree's default builder ("BinnedSAH" in the paper): at every node the reference centroids are
projected into ``n_bins`` equal bins per axis over the node's centroid bounds; the SAH is evaluated
at the ``n_bins - 1`` bin boundaries of each axis and the cheapest wins. Work per node is O(n) plus
O(n_bins); nodes with few references use fewer bins (``min(n_bins, max(4, n))``), since clearing and
sweeping the bins is the fixed cost that dominates near the leaves (DESIGN.md section 6).

Steps of one node (``binned_subtree``):

1. centroid bounds of the node;
2. bin every reference on every axis (count and box per bin);
3. sweep the bins left to right (prefix boxes) and right to left (the cost of every boundary);
4. the leaf rule of ``kernels/sah.py``; no valid split above ``max_leaf_size`` -> median split;
5. in-place partition of the reference indices by bin, child boxes from the bin sweep.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.sah import make_leaf
from ..layouts.binary import new_pool
from ..options import BinnedOptions
from ..registry import register_builder
from . import topdown
from .common import BuildResult, PhaseTimer, References
from .sweep import gather_refs, write_box
from .topdown import START, child_pair, new_stack, push, push_children

INF32 = np.float32(np.inf)


@kernel
def bin_of(c, cmin, scale, nb):
    """Bin of centroid coordinate ``c``: ``floor((c - cmin) * scale)`` clamped to ``[0, nb)``."""
    x = int((c - cmin) * scale)
    if x < 0:
        return 0
    if x >= nb:
        return nb - 1
    return x


@kernel
def binned_node(lower, upper, cen, idx, b, e, n_bins, bins_lo, bins_hi, bins_n, rarea, out_lo, out_hi):
    """Best binned split of the references ``idx[b:e]``.

    Returns ``(axis, split_bin, sum_an, cmin_axis, scale_axis, nb)``: references whose bin on
    ``axis`` is below ``split_bin`` go left. ``sum_an`` is ``inf`` when no split exists (all
    centroids in one bin). The child boxes are written to ``out_lo[0:2], out_hi[0:2]``.
    ``bins_*`` and ``rarea`` are scratch of ``n_bins`` entries per axis.
    """
    n = e - b
    nb = min(n_bins, max(4, n))
    # 1. centroid bounds
    cmin = np.empty(3, np.float32)
    cmax = np.empty(3, np.float32)
    for a in range(3):
        cmin[a] = INF32
        cmax[a] = -INF32
    for k in range(b, e):
        i = idx[k]
        for a in range(3):
            cmin[a] = min(cmin[a], cen[i, a])
            cmax[a] = max(cmax[a], cen[i, a])
    scale = np.zeros(3, np.float32)
    for a in range(3):
        ext = cmax[a] - cmin[a]
        if ext > 0:
            scale[a] = np.float32(nb) / ext * np.float32(0.9999)
    # 2. binning
    for a in range(3):
        for j in range(nb):
            bins_n[a, j] = 0
            for c in range(3):
                bins_lo[a, j, c] = INF32
                bins_hi[a, j, c] = -INF32
    for k in range(b, e):
        i = idx[k]
        for a in range(3):
            if scale[a] == 0:
                continue
            j = bin_of(cen[i, a], cmin[a], scale[a], nb)
            bins_n[a, j] += 1
            for c in range(3):
                bins_lo[a, j, c] = min(bins_lo[a, j, c], lower[i, c])
                bins_hi[a, j, c] = max(bins_hi[a, j, c], upper[i, c])
    # 3. sweep
    best = np.inf
    best_axis = -1
    best_bin = -1
    for a in range(3):
        if scale[a] == 0:
            continue
        # right to left: rarea[j] = area of bins j..nb-1, with its count in the running sum
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        for j in range(nb - 1, 0, -1):
            lx = min(lx, bins_lo[a, j, 0])
            ly = min(ly, bins_lo[a, j, 1])
            lz = min(lz, bins_lo[a, j, 2])
            ux = max(ux, bins_hi[a, j, 0])
            uy = max(uy, bins_hi[a, j, 1])
            uz = max(uz, bins_hi[a, j, 2])
            rarea[j] = half_area(lx, ly, lz, ux, uy, uz)
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        nl = 0
        for j in range(nb - 1):
            lx = min(lx, bins_lo[a, j, 0])
            ly = min(ly, bins_lo[a, j, 1])
            lz = min(lz, bins_lo[a, j, 2])
            ux = max(ux, bins_hi[a, j, 0])
            uy = max(uy, bins_hi[a, j, 1])
            uz = max(uz, bins_hi[a, j, 2])
            nl += bins_n[a, j]
            nr = n - nl
            if nl == 0 or nr == 0:
                continue
            cost = half_area(lx, ly, lz, ux, uy, uz) * nl + rarea[j + 1] * nr
            if cost < best:
                best = cost
                best_axis = a
                best_bin = j + 1
    if best_axis < 0:
        return -1, -1, np.inf, np.float32(0), np.float32(0), nb
    # child boxes of the winner
    for s in range(2):
        for c in range(3):
            out_lo[s, c] = INF32
            out_hi[s, c] = -INF32
    for j in range(nb):
        s = 0 if j < best_bin else 1
        for c in range(3):
            out_lo[s, c] = min(out_lo[s, c], bins_lo[best_axis, j, c])
            out_hi[s, c] = max(out_hi[s, c], bins_hi[best_axis, j, c])
    return best_axis, best_bin, best, cmin[best_axis], scale[best_axis], nb


@kernel
def partition_by_bin(cen, idx, b, e, axis, split_bin, cmin, scale, nb):
    """In-place partition of ``idx[b:e]``: references with bin < ``split_bin`` first; returns the split."""
    i = b
    j = e - 1
    while True:
        while i <= j and bin_of(cen[idx[i], axis], cmin, scale, nb) < split_bin:
            i += 1
        while i <= j and bin_of(cen[idx[j], axis], cmin, scale, nb) >= split_bin:
            j -= 1
        if i >= j:
            break
        t = idx[i]
        idx[i] = idx[j]
        idx[j] = t
        i += 1
        j -= 1
    return i


@kernel
def binned_subtree(lower, upper, cen, idx, slot, b, e, side, p_lower, p_upper, p_first, p_count,
                   n_bins, ct, ci, max_leaf, defer_lo, defer_hi, tasks, n_tasks):
    """Build the subtree over ``idx[b:e]`` rooted at pool ``slot`` (box already written); see
    ``sweep.sweep_subtree`` for the deferral of tasks. Returns the new number of tasks."""
    bins_lo = np.empty((3, n_bins, 3), np.float32)
    bins_hi = np.empty((3, n_bins, 3), np.float32)
    bins_n = np.empty((3, n_bins), np.int64)
    rarea = np.empty(n_bins, np.float64)
    child_lo = np.empty((2, 3), np.float32)
    child_hi = np.empty((2, 3), np.float32)
    stack = new_stack(e - b)
    stack, sp = push(stack, 0, slot, b, e, side)
    while sp > 0:
        sp -= 1
        s = stack[sp, 0]
        b0 = stack[sp, 1]
        e0 = stack[sp, 2]
        sd = stack[sp, 3]
        n = e0 - b0
        if defer_lo <= n <= defer_hi and s != slot:
            tasks[n_tasks, 0] = s
            tasks[n_tasks, 1] = b0
            tasks[n_tasks, 2] = e0
            tasks[n_tasks, 3] = sd
            n_tasks += 1
            continue
        area = half_area(p_lower[s, 0], p_lower[s, 1], p_lower[s, 2], p_upper[s, 0], p_upper[s, 1], p_upper[s, 2])
        axis = -1
        split_bin = -1
        sum_an = np.inf
        cmin = np.float32(0)
        scale = np.float32(0)
        nb = 0
        if n > 1:
            axis, split_bin, sum_an, cmin, scale, nb = binned_node(
                lower, upper, cen, idx, b0, e0, n_bins, bins_lo, bins_hi, bins_n, rarea, child_lo, child_hi)
        if make_leaf(n, sum_an, area, ct, ci, max_leaf):
            p_first[s] = b0
            p_count[s] = n
            continue
        if axis >= 0:
            m = partition_by_bin(cen, idx, b0, e0, axis, split_bin, cmin, scale, nb)
        else:
            m = (b0 + e0) // 2  # no SAH split (all centroids in one bin): median of the range
        c = child_pair(s, sd, b0, m, e0)
        p_first[s] = c
        p_count[s] = 0
        if axis >= 0:
            for k in range(3):
                p_lower[c, k] = child_lo[0, k]
                p_upper[c, k] = child_hi[0, k]
                p_lower[c + 1, k] = child_lo[1, k]
                p_upper[c + 1, k] = child_hi[1, k]
        else:
            write_box(lower, upper, idx, b0, m, p_lower, p_upper, c)
            write_box(lower, upper, idx, m, e0, p_lower, p_upper, c + 1)
        stack, sp = push_children(stack, sp, c, b0, m, e0)
    return n_tasks


@parallel_kernel
def binned_tasks(lower, upper, cen, idx, tasks, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, max_leaf):
    """Build every deferred subtree of ``tasks`` in parallel."""
    dummy = np.empty((1, 4), np.int64)
    for t in prange(tasks.shape[0]):
        binned_subtree(lower, upper, cen, idx, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3],
                       p_lower, p_upper, p_first, p_count, n_bins, ct, ci, max_leaf, 1, 0, dummy, 0)


@parallel_kernel
def centroids(lower, upper):
    """Twice the centroid of every reference box, ``(R, 3)`` float32."""
    n = lower.shape[0]
    cen = np.empty((n, 3), np.float32)
    for i in prange(n):
        for a in range(3):
            cen[i, a] = lower[i, a] + upper[i, a]
    return cen


def binned_build(refs: References, opts, timer: PhaseTimer) -> BuildResult:
    """Binned SAH over ``refs`` from the root (shared by ``binned`` and ``binned_pre``)."""
    n = refs.face.shape[0]
    ct, ci, max_leaf = float(opts.traversal_cost), float(opts.intersection_cost), int(opts.max_leaf_size)
    with timer.phase("binning"):
        cen = centroids(refs.lower, refs.upper)
        idx = np.arange(n, dtype=np.int32)
        pool = new_pool(2 * n - 1)
        pool.lower[0] = refs.lower.min(axis=0)
        pool.upper[0] = refs.upper.max(axis=0)
        tasks = topdown.new_tasks(n)
        n_tasks = binned_subtree(refs.lower, refs.upper, cen, idx, 0, 0, n, START, *pool, int(opts.n_bins),
                                 ct, ci, max_leaf, topdown.MIN_TASK, topdown.task_threshold(n), tasks, 0)
        if n_tasks:
            binned_tasks(refs.lower, refs.upper, cen, idx, topdown.split_tasks(tasks, n_tasks), *pool,
                         int(opts.n_bins), ct, ci, max_leaf)
    with timer.phase("gather"):
        leaf_refs = References(*gather_refs(refs.lower, refs.upper, refs.face, idx))
    return BuildResult(pool, 0, leaf_refs, timer.phases)


@register_builder("binned", BinnedOptions, summary="binned SAH, 32 bins (Embree's default, the paper's BinnedSAH)",
                  reference="Wald, On fast construction of SAH-based BVHs, IEEE RT 2007")
def build_binned(refs: References, geometry, opts: BinnedOptions, progress) -> BuildResult:
    return binned_build(refs, opts, PhaseTimer(progress))
