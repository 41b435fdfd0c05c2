"""Full sweep SAH ("SweepSAH", the greedy top-down ground truth of Bonsai, JCGT 2015).

At every node every split position between consecutive reference centroids on each of the three
axes is evaluated with the SAH. The "improved sweep" of Bonsai keeps this at O(n) per level:
the references are sorted once per axis (radix sort of the centroids), and when a node is split the
two other axes' orders are split by a flag-driven *stable* partition, so they stay sorted and are
never sorted again. The whole build is O(n log n).

The same serial worker, :func:`sweep_subtree`, builds the mini trees of Bonsai and BonsaiS with
``mini_trees="sweep"`` (their default is binned SAH, ``builders/bonsai.py``).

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
from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..kernels.simd import load8f, row_half_area, splat8f, vmax
from ..kernels.sah import make_leaf, small_leaf
from ..kernels.sort import argsort_float32
from ..options import SweepOptions
from ..registry import register_builder
from . import topdown
from .common import BuildResult, PhaseTimer, References
from .topdown import START, child_pair, new_stack, push, push_children

INF32 = np.float32(np.inf)
U = np.uint64
"""Indices known to be non-negative are cast to ``U``: Numba then leaves out the negative-index
wraparound (a shift, two ands and an add per access), which was a third of the instructions of
the sweep's inner loops. The mini trees of Bonsai (Breakfast Room, 1 thread) about 9 % faster."""


@parallel_kernel
def pack_boxes(lower, upper):
    """The references' boxes packed as ``(R, 8)`` float32 rows ``-lower, 0, upper, 0``.

    One 32-byte row per reference is one cache line half instead of two separate rows, and with the
    lower corner negated every box union is a maximum of the same lanes: the sweep's gathers run
    twice as fast as over separate ``lower, upper`` arrays (measured). Twice the centroid on axis
    ``a`` is ``box[i, 4 + a] - box[i, a]``.
    """
    n = lower.shape[0]
    box = np.empty((n, 8), np.float32)
    for i in prange(n):
        for a in range(3):
            box[i, a] = -lower[i, a]
            box[i, 4 + a] = upper[i, a]
        box[i, 3] = 0
        box[i, 7] = 0
    return box


@parallel_kernel
def sort_axes(box, orders):
    """``orders[a]`` = references sorted by centroid on axis ``a`` (stable), the 3 axes in parallel.

    Parameters
    ----------
    box : (R, 8) float32 (``pack_boxes``)
    orders : (3, R) int32, written
    """
    n = box.shape[0]
    for a in prange(3):
        keys = np.empty(n, np.float32)
        for i in range(n):
            keys[i] = box[i, 4 + a] - box[i, a]
        argsort_float32(keys, orders[a], np.empty(2 * n, np.uint32), np.empty(n, np.int32))


@inline
def sweep_axis(box, order, b, e, areas):
    """Best split of positions ``[b, e)`` along one sorted ``order``: returns ``(m, sum_an)``, the
    left child being ``order[b:m]`` and ``sum_an = A_L N_L + A_R N_R`` (half areas, float32).
    Ties go to the split nearest the middle. ``areas[b:e]`` is float32 scratch."""
    best = INF32
    best_m = (b + e) // 2
    # 1. prefix areas: areas[k] = A(box of order[b..k]); the running box is one vector max per
    #    reference over its 32-byte row (kernels/simd.py), the same floats as six scalar maxima
    run = splat8f(-INF32)
    for k in range(U(b), U(max(e - 1, b))):  # unsigned: no negative-index wraparound per load
        run = vmax(load8f(box, U(order[k]) * U(8)), run)
        areas[k] = row_half_area(run)
    # 2. suffix boxes, and the cost of splitting before position k; among equal costs the most
    #    balanced split wins (coincident or zero-area references tie everywhere, and taking the
    #    first would build a chain of depth n)
    mid2 = b + e
    best_off = e - b
    run = splat8f(-INF32)
    for k in range(e - 1, b, -1):
        uk = U(k)
        run = vmax(load8f(box, U(order[uk]) * U(8)), run)
        cost = areas[uk - U(1)] * np.float32(k - b) + row_half_area(run) * np.float32(e - k)
        if cost <= best:
            off = abs(2 * k - mid2)
            if cost < best or off < best_off:
                best = cost
                best_m = k
                best_off = off
    return best_m, best


@inline
def sweep_node(box, orders, b, e, areas):
    """Best sweep split over the three axes: ``(axis, m, sum_an)`` (the first axis wins ties)."""
    best = INF32
    best_axis = 0
    best_m = (b + e) // 2
    for a in range(3):
        m, cost = sweep_axis(box, orders[a], b, e, areas)
        if cost < best:
            best = cost
            best_axis = a
            best_m = m
    return best_axis, best_m, np.float64(best)


@parallel_kernel
def sweep_root(box, orders):
    """``sweep_node`` of the root, its three axes in parallel (same result as the serial one)."""
    n = box.shape[0]
    ms = np.empty(3, np.int64)
    costs = np.empty(3, np.float32)
    for a in prange(3):
        ms[a], costs[a] = sweep_axis(box, orders[a], 0, n, np.empty(n, np.float32))
    best_axis = 0
    for a in range(1, 3):
        if costs[a] < costs[best_axis]:
            best_axis = a
    return best_axis, ms[best_axis], np.float64(costs[best_axis])


@inline
def stable_partition(orders, axis, b, m, e, flag, tmp):
    """Split the orders of the two axes other than ``axis`` so that the references of
    ``orders[axis, b:m]`` come first, keeping both orders sorted. ``flag`` is indexed by reference,
    ``tmp[b:e]`` is scratch."""
    ub, um, ue = U(b), U(m), U(e)  # unsigned indices: no negative-index wraparound per access
    oa = orders[axis]
    for k in range(ub, um):
        flag[U(oa[k])] = 1
    for k in range(um, ue):
        flag[U(oa[k])] = 0
    for a in range(3):
        if a == axis:
            continue
        # branchless: each reference is written to both sides and only its own side's cursor
        # moves (along the other axes the flags are random, and a branch mispredicts half the
        # time; measured about a fifth off Bonsai's mini-tree phase on Crytek Sponza)
        o = orders[a]
        left = ub
        right = ub
        for k in range(ub, ue):
            i = o[k]
            f = U(flag[U(i)])
            o[left] = i
            tmp[right] = i
            left += f
            right += U(1) - f
        for k in range(ub, right):
            o[left + k - ub] = tmp[k]


@inline
def write_box(box, order, b, e, p_lower, p_upper, slot):
    """Pool box ``slot`` = union of the references ``order[b:e]``."""
    a0 = a1 = a2 = a4 = a5 = a6 = -INF32
    for k in range(b, e):
        i = order[k]
        a0 = max(a0, box[i, 0])
        a1 = max(a1, box[i, 1])
        a2 = max(a2, box[i, 2])
        a4 = max(a4, box[i, 4])
        a5 = max(a5, box[i, 5])
        a6 = max(a6, box[i, 6])
    p_lower[slot, 0] = -a0
    p_lower[slot, 1] = -a1
    p_lower[slot, 2] = -a2
    p_upper[slot, 0] = a4
    p_upper[slot, 1] = a5
    p_upper[slot, 2] = a6


@inline
def split_node(box, orders, s, b, e, side, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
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
        axis, m, sum_an = sweep_node(box, orders, b, e, areas)
    if make_leaf(n, sum_an, area, ct, ci, max_leaf):
        p_first[s] = b
        p_count[s] = n
        return -1, -1
    stable_partition(orders, axis, b, m, e, flag, tmp)
    c = child_pair(s, side, b, m, e)
    p_first[s] = c
    p_count[s] = 0
    write_box(box, orders[axis], b, m, p_lower, p_upper, c)
    write_box(box, orders[axis], m, e, p_lower, p_upper, c + 1)
    return m, c


@batch_kernel
def sweep_subtree(box, orders, slot, b, e, side, p_lower, p_upper, p_first, p_count,
                  areas, flag, tmp, ct, ci, min_leaf, max_leaf):
    """Build the whole subtree over positions ``[b, e)`` rooted at pool ``slot`` (box already written).

    ``box`` is ``pack_boxes``'s layout. ``flag`` (indexed by reference) and ``areas[b:e]`` (float32),
    ``tmp[b:e]`` are scratch; subtrees over
    disjoint ranges may be built concurrently.
    """
    stack = new_stack()
    sp = push(stack, 0, slot, b, e, side)
    while sp > 0:
        sp -= 1
        s = stack[sp, 0]
        b0 = stack[sp, 1]
        e0 = stack[sp, 2]
        m, c = split_node(box, orders, s, b0, e0, stack[sp, 3], p_lower, p_upper, p_first, p_count,
                          areas, flag, tmp, ct, ci, min_leaf, max_leaf, -1, 0, np.inf)
        if m >= 0:
            sp = push_children(stack, sp, c, b0, m, e0)


@parallel_kernel
def sweep_tasks(box, orders, tasks, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
                ct, ci, min_leaf, max_leaf):
    """Build the subtrees of ``tasks`` (rows ``slot, b, e, side``) in parallel."""
    n_t = tasks.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_t)):
        while True:
            t = next_task(counter, n_t)
            if t < 0:
                break
            sweep_subtree(box, orders, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3],
                          p_lower, p_upper, p_first, p_count, areas, flag, tmp, ct, ci, min_leaf, max_leaf)


@parallel_kernel
def sweep_level(box, orders, items, p_lower, p_upper, p_first, p_count, areas, flag, tmp,
                ct, ci, min_leaf, max_leaf, children):
    """Split every node of one level in parallel (see ``binned.binned_level``)."""
    counter = new_counter()
    for _w in prange(workers(items.shape[0])):
        level_worker(box, orders, items, p_lower, p_upper, p_first, p_count, areas, flag, tmp, ct, ci, min_leaf,
                     max_leaf, counter, children)


@batch_kernel
def level_worker(box, orders, items, p_lower, p_upper, p_first, p_count, areas, flag, tmp, ct, ci, min_leaf,
                 max_leaf, counter, children):
    """One worker of ``sweep_level``: items taken from ``counter`` until none is left."""
    n_t = items.shape[0]
    while True:
        t = next_task(counter, n_t)
        if t < 0:
            break
        s, b, e, sd = items[t, 0], items[t, 1], items[t, 2], items[t, 3]
        m, c = split_node(box, orders, s, b, e, sd, p_lower, p_upper, p_first, p_count,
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


def sweep_build(refs: References, opts, timer: PhaseTimer, workspace=None) -> BuildResult:
    """Sweep SAH over ``refs`` from the root (shared by ``sweep`` and ``sweep_pre``)."""
    n = refs.face.shape[0]
    args = opts.cost_args()
    with timer.phase("sort"):
        box = pack_boxes(refs.lower, refs.upper)
        orders = np.empty((3, n), np.int32)
        sort_axes(box, orders)
    with timer.phase("top levels"):
        pool = topdown.root_pool(refs.lower, refs.upper, workspace)
        areas = np.empty(n, np.float32)
        flag = np.empty(n, np.uint8)
        tmp = np.empty(n, np.int32)
        scratch = (areas, flag, tmp)
        threshold = topdown.task_threshold(n)
        if n > threshold:
            axis, m, sum_an = sweep_root(box, orders)
            m, c = split_node(box, orders, 0, 0, n, START, *pool, *scratch, *args,
                              axis, m, sum_an)
            items = topdown.children_items(m, c, 0, n)
        else:
            items = topdown.root_item(n)

        def split_level(level, aux):
            children = np.empty((2 * level.shape[0], 4), np.int64)
            sweep_level(box, orders, level, *pool, *scratch, *args, children)
            return children, np.empty((children.shape[0], 0), np.float32)

        tasks, _ = topdown.breadth_first(items, np.empty((len(items), 0), np.float32), threshold, split_level)
    with timer.phase("subtrees"):
        sweep_tasks(box, orders, tasks, *pool, *scratch, *args)
    with timer.phase("gather"):
        leaf_refs = References(*gather_refs(refs.lower, refs.upper, refs.face, orders[0]))
    return BuildResult(pool, 0, leaf_refs, timer.phases)


@register_builder("sweep", SweepOptions, summary="full sweep SAH from the root (the paper's SweepSAH)",
                  reference="Ganestam et al., Bonsai, JCGT 4(3) 2015 (improved sweep); MacDonald & Booth 1990")
def build_sweep(refs: References, geometry, opts: SweepOptions, progress, workspace=None) -> BuildResult:
    return sweep_build(refs, opts, PhaseTimer(progress), workspace)
