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
from ..kernels.sah import make_leaf, small_leaf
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
def sweep_axis(lower, upper, order, b, e, areas):
    """Best split of positions ``[b, e)`` along one sorted ``order``: returns ``(m, sum_an)``, the
    left child being ``order[b:m]`` and ``sum_an = A_L N_L + A_R N_R`` (half areas).
    ``areas[b:e]`` is scratch (float64)."""
    best = np.inf
    best_m = (b + e) // 2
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
            best_m = k
    return best_m, best


@kernel
def sweep_node(lower, upper, orders, b, e, areas):
    """Best sweep split over the three axes: ``(axis, m, sum_an)`` (the first axis wins ties)."""
    best = np.inf
    best_axis = 0
    best_m = (b + e) // 2
    for a in range(3):
        m, cost = sweep_axis(lower, upper, orders[a], b, e, areas)
        if cost < best:
            best = cost
            best_axis = a
            best_m = m
    return best_axis, best_m, best


@parallel_kernel
def sweep_root(lower, upper, orders):
    """``sweep_node`` of the root, its three axes in parallel (same result as the serial one)."""
    n = lower.shape[0]
    ms = np.empty(3, np.int64)
    costs = np.empty(3, np.float64)
    for a in prange(3):
        ms[a], costs[a] = sweep_axis(lower, upper, orders[a], 0, n, np.empty(n, np.float64))
    best_axis = 0
    for a in range(1, 3):
        if costs[a] < costs[best_axis]:
            best_axis = a
    return best_axis, ms[best_axis], costs[best_axis]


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
def split_node(lower, upper, orders, s, b, e, side, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
               ct, ci, min_leaf, max_leaf, axis, m, sum_an):
    """Decide and carry out the split of the node at pool slot ``s`` over positions ``[b, e)``.

    ``axis < 0`` means: find the split here; otherwise ``(axis, m, sum_an)`` was found by the caller.
    Returns the split position and the left child's slot, or ``(-1, -1)`` for a leaf.
    """
    n = e - b
    area = half_area(p_lower[s, 0], p_lower[s, 1], p_lower[s, 2], p_upper[s, 0], p_upper[s, 1], p_upper[s, 2])
    if small_leaf(n, min_leaf):
        p_first[s] = b
        p_count[s] = n
        return -1, -1
    if n > 1 and axis < 0:
        axis, m, sum_an = sweep_node(lower, upper, orders, b, e, areas)
    if make_leaf(n, sum_an, area, ct, ci, max_leaf):
        p_first[s] = b
        p_count[s] = n
        return -1, -1
    stable_partition(orders, axis, b, m, e, flag, tmp)
    c = child_pair(s, side, b, m, e)
    p_first[s] = c
    p_count[s] = 0
    write_box(lower, upper, orders[axis], b, m, p_lower, p_upper, c)
    write_box(lower, upper, orders[axis], m, e, p_lower, p_upper, c + 1)
    return m, c


@kernel
def sweep_subtree(lower, upper, orders, slot, b, e, side, p_lower, p_upper, p_first, p_count,
                  areas, flag, tmp, ct, ci, min_leaf, max_leaf):
    """Build the whole subtree over positions ``[b, e)`` rooted at pool ``slot`` (box already written).

    ``flag`` (indexed by reference) and ``areas[b:e]``, ``tmp[b:e]`` are scratch; subtrees over
    disjoint ranges may be built concurrently.
    """
    stack = new_stack()
    sp = push(stack, 0, slot, b, e, side)
    while sp > 0:
        sp -= 1
        s = stack[sp, 0]
        b0 = stack[sp, 1]
        e0 = stack[sp, 2]
        m, c = split_node(lower, upper, orders, s, b0, e0, stack[sp, 3], p_lower, p_upper, p_first, p_count,
                          areas, flag, tmp, ct, ci, min_leaf, max_leaf, -1, 0, np.inf)
        if m >= 0:
            sp = push_children(stack, sp, c, b0, m, e0)


@parallel_kernel
def sweep_tasks(lower, upper, orders, tasks, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
                ct, ci, min_leaf, max_leaf):
    """Build the subtrees of ``tasks`` (rows ``slot, b, e, side``) in parallel."""
    for t in prange(tasks.shape[0]):
        sweep_subtree(lower, upper, orders, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3],
                      p_lower, p_upper, p_first, p_count, areas, flag, tmp, ct, ci, min_leaf, max_leaf)


@parallel_kernel
def sweep_level(lower, upper, orders, items, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
                ct, ci, min_leaf, max_leaf, children):
    """Split every node of one level in parallel (see ``binned.binned_level``)."""
    for t in prange(items.shape[0]):
        s, b, e, sd = items[t, 0], items[t, 1], items[t, 2], items[t, 3]
        m, c = split_node(lower, upper, orders, s, b, e, sd, p_lower, p_upper, p_first, p_count,
                          areas, flag, tmp, ct, ci, min_leaf, max_leaf, -1, 0, np.inf)
        topdown.write_children(children, t, m, c, b, e)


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
    args = opts.cost_args()
    with timer.phase("sort"):
        orders = np.empty((3, n), np.int32)
        sort_axes(refs.lower, refs.upper, orders)
    with timer.phase("top levels"):
        pool = topdown.root_pool(refs.lower, refs.upper)
        areas = np.empty(n, np.float64)
        flag = np.empty(n, np.uint8)
        tmp = np.empty(n, np.int32)
        scratch = (areas, flag, tmp)
        threshold = topdown.task_threshold(n)
        if n > threshold:
            axis, m, sum_an = sweep_root(refs.lower, refs.upper, orders)
            m, c = split_node(refs.lower, refs.upper, orders, 0, 0, n, START, *pool, *scratch, *args,
                              axis, m, sum_an)
            items = topdown.children_items(m, c, 0, n)
        else:
            items = topdown.root_item(n)

        def split_level(level, aux):
            children = np.empty((2 * level.shape[0], 4), np.int64)
            sweep_level(refs.lower, refs.upper, orders, level, *pool, *scratch, *args, children)
            return children, np.empty((children.shape[0], 0), np.float32)

        tasks, _ = topdown.breadth_first(items, np.empty((len(items), 0), np.float32), threshold, split_level)
    with timer.phase("subtrees"), topdown.dynamic_schedule():
        sweep_tasks(refs.lower, refs.upper, orders, tasks, *pool, *scratch, *args)
    with timer.phase("gather"):
        leaf_refs = References(*gather_refs(refs.lower, refs.upper, refs.face, orders[0]))
    return BuildResult(pool, 0, leaf_refs, timer.phases)


@register_builder("sweep", SweepOptions, summary="full sweep SAH from the root (the paper's SweepSAH)",
                  reference="Ganestam et al., Bonsai, JCGT 4(3) 2015 (improved sweep); MacDonald & Booth 1990")
def build_sweep(refs: References, geometry, opts: SweepOptions, progress) -> BuildResult:
    return sweep_build(refs, opts, PhaseTimer(progress))
