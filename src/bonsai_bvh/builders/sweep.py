"""Full sweep SAH ("SweepSAH", the greedy top-down ground truth of Bonsai, JCGT 2015).

At every node every split position between consecutive reference centroids on each of the three
axes is evaluated with the SAH. The "improved sweep" of Bonsai keeps this at O(n) per level:
the references are sorted once per axis (radix sort of the centroids), and when a node is split the
two other axes' orders are split by a flag-driven *stable* partition, so they stay sorted and are
never sorted again. The whole build is O(n log n).

The same serial worker, :func:`sweep_subtree`, builds the mini trees of Bonsai and BonsaiS.

Steps of one node (``sweep_node`` and ``sweep_subtree``):

1. for each axis, left to right, the area of the box of the first ``k`` references;
2. right to left, the cost ``A_L N_L + A_R N_R`` of every split; keep the cheapest;
3. the leaf rule of ``kernels/sah.py``;
4. split: flag the left references, stable-partition the other two orders, write both child boxes.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.sah import make_leaf
from ..kernels.sort import argsort_float32
from ..layouts.binary import new_pool
from ..options import SweepOptions
from ..registry import register_builder
from . import topdown
from .common import BuildResult, PhaseTimer, References
from .topdown import START, child_pair, new_stack, push, push_children

INF32 = np.float32(np.inf)


@parallel_kernel
def sort_axes(lower, upper, orders):
    """``orders[a]`` = references sorted by centroid on axis ``a`` (stable), the 3 axes in parallel.

    Parameters
    ----------
    lower, upper : (R, 3) float32
    orders : (3, R) int32, written
    """
    n = lower.shape[0]
    for a in prange(3):
        keys = np.empty(n, np.float32)
        for i in range(n):
            keys[i] = lower[i, a] + upper[i, a]
        argsort_float32(keys, orders[a], np.empty(2 * n, np.uint32), np.empty(n, np.int32))


@kernel
def sweep_node(lower, upper, orders, b, e, areas):
    """Best sweep split of the references at positions ``[b, e)`` of ``orders``.

    Returns ``(axis, m, sum_an)``: the left child is ``orders[axis, b:m]``, and
    ``sum_an = A_L N_L + A_R N_R`` (half areas). ``areas[b:e]`` is scratch (float64).
    """
    best = np.inf
    best_axis = 0
    best_m = (b + e) // 2
    for a in range(3):
        order = orders[a]
        # 1. prefix areas: areas[k] = A(box of order[b..k])
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        for k in range(b, e - 1):
            i = order[k]
            lx = min(lx, lower[i, 0])
            ly = min(ly, lower[i, 1])
            lz = min(lz, lower[i, 2])
            ux = max(ux, upper[i, 0])
            uy = max(uy, upper[i, 1])
            uz = max(uz, upper[i, 2])
            areas[k] = half_area(lx, ly, lz, ux, uy, uz)
        # 2. suffix boxes, and the cost of splitting before position k
        lx = ly = lz = INF32
        ux = uy = uz = -INF32
        for k in range(e - 1, b, -1):
            i = order[k]
            lx = min(lx, lower[i, 0])
            ly = min(ly, lower[i, 1])
            lz = min(lz, lower[i, 2])
            ux = max(ux, upper[i, 0])
            uy = max(uy, upper[i, 1])
            uz = max(uz, upper[i, 2])
            cost = areas[k - 1] * (k - b) + half_area(lx, ly, lz, ux, uy, uz) * (e - k)
            if cost < best:
                best = cost
                best_axis = a
                best_m = k
    return best_axis, best_m, best


@kernel
def stable_partition(orders, axis, b, m, e, flag, tmp):
    """Split the orders of the two axes other than ``axis`` so that the references of
    ``orders[axis, b:m]`` come first, keeping both orders sorted. ``flag`` is indexed by reference,
    ``tmp[b:e]`` is scratch."""
    for k in range(b, m):
        flag[orders[axis, k]] = 1
    for k in range(m, e):
        flag[orders[axis, k]] = 0
    for a in range(3):
        if a == axis:
            continue
        left = b
        right = b
        for k in range(b, e):
            i = orders[a, k]
            if flag[i]:
                orders[a, left] = i
                left += 1
            else:
                tmp[right] = i
                right += 1
        for k in range(b, right):
            orders[a, left + k - b] = tmp[k]


@kernel
def write_box(lower, upper, order, b, e, p_lower, p_upper, slot):
    """Pool box ``slot`` = union of the references ``order[b:e]``."""
    lx = ly = lz = INF32
    ux = uy = uz = -INF32
    for k in range(b, e):
        i = order[k]
        lx = min(lx, lower[i, 0])
        ly = min(ly, lower[i, 1])
        lz = min(lz, lower[i, 2])
        ux = max(ux, upper[i, 0])
        uy = max(uy, upper[i, 1])
        uz = max(uz, upper[i, 2])
    p_lower[slot, 0] = lx
    p_lower[slot, 1] = ly
    p_lower[slot, 2] = lz
    p_upper[slot, 0] = ux
    p_upper[slot, 1] = uy
    p_upper[slot, 2] = uz


@kernel
def sweep_subtree(lower, upper, orders, slot, b, e, side, p_lower, p_upper, p_first, p_count,
                  areas, flag, tmp, ct, ci, max_leaf, defer_lo, defer_hi, tasks, n_tasks):
    """Build the subtree over positions ``[b, e)`` whose root sits in pool ``slot`` (box already written).

    Nodes below the root with ``defer_lo <= n <= defer_hi`` references are not built but appended to
    ``tasks`` (rows ``slot, b, e, side``), to be built in parallel; everything else is built here.
    Returns the new number of tasks.
    """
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
        axis = 0
        m = b0
        sum_an = np.inf
        if n > 1:
            axis, m, sum_an = sweep_node(lower, upper, orders, b0, e0, areas)
        if make_leaf(n, sum_an, area, ct, ci, max_leaf):
            p_first[s] = b0
            p_count[s] = n
            continue
        stable_partition(orders, axis, b0, m, e0, flag, tmp)
        c = child_pair(s, sd, b0, m, e0)
        p_first[s] = c
        p_count[s] = 0
        write_box(lower, upper, orders[axis], b0, m, p_lower, p_upper, c)
        write_box(lower, upper, orders[axis], m, e0, p_lower, p_upper, c + 1)
        stack, sp = push_children(stack, sp, c, b0, m, e0)
    return n_tasks


@parallel_kernel
def sweep_tasks(lower, upper, orders, tasks, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
                ct, ci, max_leaf):
    """Build every deferred subtree of ``tasks`` in parallel (they own disjoint reference ranges)."""
    dummy = np.empty((1, 4), np.int64)
    for t in prange(tasks.shape[0]):
        sweep_subtree(lower, upper, orders, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3],
                      p_lower, p_upper, p_first, p_count, areas, flag, tmp, ct, ci, max_leaf, 1, 0, dummy, 0)


@kernel
def gather_refs(lower, upper, face, order):
    """The references in the order ``order``."""
    n = order.shape[0]
    lo = np.empty((n, 3), np.float32)
    hi = np.empty((n, 3), np.float32)
    fc = np.empty(n, np.int32)
    for k in range(n):
        i = order[k]
        for a in range(3):
            lo[k, a] = lower[i, a]
            hi[k, a] = upper[i, a]
        fc[k] = face[i]
    return lo, hi, fc


def sweep_build(refs: References, opts, timer: PhaseTimer) -> BuildResult:
    """Sweep SAH over ``refs`` from the root (shared by ``sweep`` and ``sweep_pre``)."""
    n = refs.face.shape[0]
    ct, ci, max_leaf = float(opts.traversal_cost), float(opts.intersection_cost), int(opts.max_leaf_size)
    with timer.phase("sort"):
        orders = np.empty((3, n), np.int32)
        sort_axes(refs.lower, refs.upper, orders)
    with timer.phase("sweep"):
        pool = new_pool(2 * n - 1)
        pool.lower[0] = refs.lower.min(axis=0)
        pool.upper[0] = refs.upper.max(axis=0)
        areas = np.empty(n, np.float64)
        flag = np.empty(n, np.uint8)
        tmp = np.empty(n, np.int32)
        tasks = topdown.new_tasks(n)
        n_tasks = sweep_subtree(refs.lower, refs.upper, orders, 0, 0, n, START, *pool, areas, flag, tmp,
                                ct, ci, max_leaf, topdown.MIN_TASK, topdown.task_threshold(n), tasks, 0)
        if n_tasks:
            sweep_tasks(refs.lower, refs.upper, orders, topdown.split_tasks(tasks, n_tasks), *pool,
                        areas, flag, tmp, ct, ci, max_leaf)
    with timer.phase("gather"):
        leaf_refs = References(*gather_refs(refs.lower, refs.upper, refs.face, orders[0]))
    return BuildResult(pool, 0, leaf_refs, timer.phases)


@register_builder("sweep", SweepOptions, summary="full sweep SAH from the root (the paper's SweepSAH)",
                  reference="Ganestam et al., Bonsai, JCGT 4(3) 2015 (improved sweep); MacDonald & Booth 1990")
def build_sweep(refs: References, geometry, opts: SweepOptions, progress) -> BuildResult:
    return sweep_build(refs, opts, PhaseTimer(progress))
