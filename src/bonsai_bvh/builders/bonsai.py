"""Bonsai: rapid BVH construction with mini trees (Ganestam, Barringer, Doggett, Akenine-Moller,
"Bonsai: Rapid Bounding Volume Hierarchy Generation using Mini Trees", JCGT 4(3), 2015).

The four phases of DESIGN.md section 3.1:

A. **Partition by midpoints.** Recursively split a group of references at the middle of the
   widest axis of its (doubled) centroid bounds, in place, no SAH, until groups hold at most
   ``T`` references. The plane lies strictly inside the centroid bounds, so both sides are
   non-empty unless all centroids coincide (such a group stays whole, whatever its size).
   Level by level, one ``prange`` over the groups of a level; each partition pass also yields
   the children's centroid bounds. The references are packed once, in parallel, into 32-byte
   rows (``kernels/bins.py``: a row is one vector load, its centroid one subtract, an exchange
   two loads and stores), which phases A and B reorder in place and which are unpacked into the
   reference arrays at the end. Against the scalar partition over ``(n, 3)`` arrays
   (``rows.partition_plane``, the same groups row for row): Breakfast Room 8.7 -> 4.5 + 0.6 ms
   (partition + packing, one thread), Crytek Sponza 5.3 -> 3.0 + 0.4 ms (two threads).
B. **Mini trees in parallel.** ``prange`` over the groups (largest first, handed out one at a
   time). Group ``[b, e)`` owns the pool region ``[2b, 2e - 1)``. By default
   (``mini_trees="binned"``) each group is built by binned SAH on its rows in place
   (``binned.binned_subtree``, the binned builder's vector kernels). With ``mini_trees="sweep"``
   each group is sorted once per axis (radix sort) and built by the paper's "improved sweep"
   (``sweep.sweep_subtree``: full sweep SAH, orders kept by stable partitions). Measured on the
   14 scenes with 4 views each at the tracer's width (8-wide, 4-triangle leaf blocks;
   ``benchmarks/bench_bonsais.py``), binned against sweep mini trees: work per primary / AO /
   diffuse ray 0.996 / 0.996 / 0.998 (bonsai) and 0.991 / 0.995 / 0.996 (bonsais), SAH 0.996 and
   0.999, build time 0.81 and 0.85. The scenes range from 0.94 to 1.04 (bonsai) and 0.87 to 1.06
   (bonsais): with 4-triangle leaves the sweep's exact splits near the leaves no longer pay for
   its sorts and its three passes per axis and level.
C. **Pruning.** A mini-tree node whose box area exceeds ``pruning_threshold`` times the mean
   mini-tree root area is deleted and its children promoted, recursively (a group that mixes a few
   huge triangles with many small ones makes a bad top-tree leaf). What remains are the top tree's
   leaves. ``pruning_repeat`` adds the authors' last variant: multiply the threshold by 0.4 until
   there are ten times as many top-tree leaves as mini trees.
D. **Top tree.** Sweep SAH over the promoted nodes' boxes, one per leaf, then ``top_treelets``
   passes (default 4) of exact treelet restructuring (``treelet.py``, Karras & Aila 2013); each
   top-tree leaf becomes a copy of its promoted node, linked to that node's children in the
   mini-tree pool (``layouts.binary.compact(head=...)``). The treelets, measured on the 14 scenes
   with 4 views each (``benchmarks/bench_bonsais.py``): Bonsai's SAH 0.952 -> 0.913 of the full
   sweep's, work per primary / AO / diffuse ray 1.012 / 0.998 / 0.986 -> 0.977 / 0.961 / 0.961
   (Crytek Sponza 71.96 -> 66.95, Conference 34.60 -> 31.76); BonsaiS's SAH -3 %. That was 2
   passes at 4-wide; measured again at 8-wide with binned mini trees, 4 passes against 2: work per
   ray 0.990 / 0.988 / 0.990 (Crytek Sponza 0.94 / 0.95 / 0.95, Country Kitchen 0.96 / 0.92 /
   0.95, no scene above 1.002), BonsaiS 0.999, build time within noise (1.00 / 1.02); 0 passes do
   3.4-4.2 % more work than 2. Passes after the first search only the treelets that a replacement
   has touched (``treelet.py``), so the later passes cost little (``top_treelet_searches``).

``T`` ("auto"): see :func:`auto_mini_tree_size` (the power of two nearest N/256 in [512, 8192]).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.bins import copy_row, partition_row_plane, rows_box, rows_centroid_bounds, unpack_rows
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.rows import REF_BYTES, midpoint_plane
from ..kernels.sort import argsort_float32
from ..kernels.tasks import new_counter, next_task, workers
from ..layouts.binary import compact, new_pool
from ..layouts.memory import aligned_empty
from ..options import BonsaiOptions
from ..registry import register_builder
from . import topdown
from .binned import binned_subtree, packed_rows
from .common import BuildResult, PhaseTimer, References
from .sweep import pack_boxes, sort_axes, sweep_subtree, write_box


def auto_mini_tree_size(n: int, refs_per_group: int = 256) -> int:
    """The default ``T``: the power of two nearest ``n / refs_per_group``, clamped to [512, 8192].

    Between 512 and 8192 "based on the overall scene size" is all the paper says; the authors'
    code used 8192. Measured on the 13 scenes of ``../shared/scenes`` by the work per ray (node
    visits + triangle tests, which do not depend on timing noise) against the full sweep's, over
    primary, AO and diffuse rays: Bonsai needs 1.011x the sweep's work with ``n / 256`` (1024 on
    Crytek Sponza), 1.029x with ``n / 64``, and any fixed T from 512 to 8192 does no better than
    1.011x (T = 1024). BonsaiS passes its own ``refs_per_group`` (``bonsais.AUTO_REFS_PER_GROUP``)
    and SweepPre its own.
    """
    t = 1 << max(0, int(round(np.log2(max(n, 1) / float(refs_per_group)))))
    return int(min(8192, max(512, t)))


# ---------------------------------------------------------------- phase A: midpoint partition
@kernel
def split_group(rows, b, e, cb, t_max, child_cb):
    """Split group ``[b, e)`` (centroid bounds ``cb``) at the middle of its widest centroid axis;
    returns the split position, or -1 when the group is final (at most ``t_max`` references, or
    centroids that the midpoint cannot separate). ``child_cb`` (``(2, 6)``) receives the halves'
    centroid bounds."""
    if e - b <= t_max:
        return -1
    axis, plane2 = midpoint_plane(cb)
    if axis < 0:
        return -1
    m = partition_row_plane(rows, b, e, axis, plane2, child_cb)
    if m == b or m == e:  # the plane fell on the lower bound (adjacent floats): cannot split
        return -1
    return m


@parallel_kernel
def partition_level(rows, items, items_cb, t_max, children, children_cb):
    """Split every group of a level in parallel; ``children[2i], children[2i+1]`` get the halves
    of group ``i`` as ``(b, e)`` rows, or ``(-1, -1)`` twice when group ``i`` is final."""
    n_t = items.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_t)):
        while True:
            t = next_task(counter, n_t)
            if t < 0:
                break
            b, e = items[t, 0], items[t, 1]
            m = split_group(rows, b, e, items_cb[t], t_max, children_cb[2 * t: 2 * t + 2])
            if m < 0:
                children[2 * t, 0] = -1
                children[2 * t + 1, 0] = -1
            else:
                children[2 * t, 0] = b
                children[2 * t, 1] = m
                children[2 * t + 1, 0] = m
                children[2 * t + 1, 1] = e


def midpoint_groups(rows, t_max: int) -> np.ndarray:
    """Phase A: reorder the 32-byte reference rows (``(n, 8)`` float32, ``kernels/bins.py``) in
    place into groups; returns the groups as ``(G, 2)`` int64 rows ``(b, e)``, in order."""
    n = rows.shape[0]
    cb = np.empty(6, np.float32)
    rows_centroid_bounds(rows, 0, n, cb)
    level = np.array([[0, n]], np.int64)
    level_cb = cb[None].copy()
    final = []
    while level.shape[0]:
        children = np.empty((2 * level.shape[0], 2), np.int64)
        children_cb = np.empty((2 * level.shape[0], 6), np.float32)
        partition_level(rows, level, level_cb, t_max, children, children_cb)
        done = children[0::2, 0] < 0
        final.append(level[done])
        keep = np.repeat(~done, 2)
        level, level_cb = children[keep], children_cb[keep]
    groups = np.concatenate(final)
    return np.ascontiguousarray(groups[np.argsort(groups[:, 0], kind="stable")])


# ---------------------------------------------------------------- phase B: mini trees
@kernel
def build_group(rows, b, e, p_lower, p_upper, p_first, p_count, ct, ci, min_leaf, max_leaf):
    """Sort and build the mini tree of group ``[b, e)`` (rows of the scene's 32-byte row array),
    its root at pool slot ``2b``, with scratch of the group's own size (a copy of its rows, three
    sorted orders, the sweep's areas, flags and partition buffer: 73 bytes per reference, only for
    the groups being built at the moment); then put the group's rows in leaf order, so that
    leaves index rows. The same tree as over scene-wide arrays: the sweep sees the same rows in
    the same order, and only the leaves' first rows are shifted by ``b``."""
    n = e - b
    box = np.empty((n, 8), np.float32)
    for i in range(n):
        copy_row(rows, b + i, box, i)
    orders = np.empty((3, n), np.int32)
    keys = np.empty(n, np.float32)
    sk = np.empty(2 * n, np.uint32)
    so = np.empty(n, np.int32)
    for a in range(3):
        for i in range(n):
            keys[i] = box[i, 4 + a] - box[i, a]
        argsort_float32(keys, orders[a], sk, so)
    write_box(box, orders[0], 0, n, p_lower, p_upper, 2 * b)
    # int64 arguments, as sweep_tasks passes: a literal would compile a second copy
    sweep_subtree(box, orders, 2 * b, np.int64(0), n, np.int64(topdown.START), p_lower, p_upper, p_first, p_count,
                  np.empty(n, np.float32), np.empty(n, np.uint8), np.empty(n, np.int32), ct, ci, min_leaf, max_leaf)
    for s in range(2 * b, 2 * e - 1):  # leaves index rows of the group: local -> global
        if p_count[s] > 0:
            p_first[s] += b
    order = orders[0]
    for k in range(n):  # the group's rows in leaf order, from the copy
        copy_row(box, order[k], rows, b + k)


MINI_TREE_SCRATCH_BYTES = 32 + 12 + 4 + 4 + 4 + 8 + 4 + 1 + 4
"""Bytes per reference of ``build_group``'s scratch: the copy of its rows, orders, sort keys and
buffers, the sweep's areas, flags and partition buffer."""

BINNED_MINI_TREE_SCRATCH_BYTES = 0
"""Bytes per reference of ``build_group_binned``'s scratch: none (it builds on the scene's rows in
place; its bins and stack do not grow with the group)."""


@kernel
def build_group_binned(rows, b, e, p_lower, p_upper, p_first, p_count, n_bins, ct, ci, min_leaf, max_leaf):
    """The mini tree of group ``[b, e)`` by binned SAH over its 32-byte rows, in place
    (``binned.py``'s vector kernels), root at pool slot ``2b``; the group's rows end in leaf
    order."""
    cb = np.empty(6, np.float32)
    rows_centroid_bounds(rows, b, e, cb)
    box = np.empty(8, np.float32)
    rows_box(rows, b, e, box)
    for k in range(3):
        p_lower[2 * b, k] = -box[k]
        p_upper[2 * b, k] = box[4 + k]
    # int64 arguments, as binned_tasks passes: a literal would compile a second copy
    binned_subtree(rows, 2 * b, b, e, np.int64(topdown.START), cb, p_lower, p_upper, p_first, p_count,
                   n_bins, ct, ci, min_leaf, max_leaf)


@parallel_kernel
def build_mini_trees(rows, groups, p_lower, p_upper, p_first, p_count, binned, n_bins, ct, ci, min_leaf, max_leaf):
    """``build_group_binned`` (binned SAH) or ``build_group`` (sweep SAH) for every group ``(b, e)`` in parallel,
    each worker taking the next group in the given order (``kernels/tasks.py``)."""
    n = groups.shape[0]
    counter = new_counter()
    for _w in prange(workers(n)):
        while True:
            g = next_task(counter, n)
            if g < 0:
                break
            if binned:
                build_group_binned(rows, groups[g, 0], groups[g, 1], p_lower, p_upper, p_first, p_count, n_bins,
                                   ct, ci, min_leaf, max_leaf)
            else:
                build_group(rows, groups[g, 0], groups[g, 1], p_lower, p_upper, p_first, p_count, ct, ci,
                            min_leaf, max_leaf)


# ---------------------------------------------------------------- phase C: pruning
@kernel
def slot_area(p_lower, p_upper, s):
    return half_area(p_lower[s, 0], p_lower[s, 1], p_lower[s, 2], p_upper[s, 0], p_upper[s, 1], p_upper[s, 2])


@kernel
def prune(p_lower, p_upper, p_first, p_count, roots, thr, out, deleted):
    """Promote, from every mini tree, the highest nodes whose area is at most ``thr`` (or that are
    leaves); the inner nodes above them are deleted. Writes the promoted slots to ``out`` and
    marks deleted slots in ``deleted`` (if it is non-empty); returns how many were promoted (``out``
    may be shorter, or empty to count them)."""
    k = 0
    mark = deleted.shape[0] > 0
    stack = np.empty(128, np.int64)
    for g in range(roots.shape[0]):
        sp = 0
        stack[0] = roots[g]
        sp = 1
        while sp > 0:
            sp -= 1
            s = stack[sp]
            if p_count[s] == 0 and slot_area(p_lower, p_upper, s) > thr:
                if mark:
                    deleted[s] = 1
                if sp + 2 > stack.shape[0]:
                    grown = np.empty(stack.shape[0] * 2, np.int64)
                    grown[:sp] = stack[:sp]
                    stack = grown
                stack[sp] = p_first[s] + 1
                stack[sp + 1] = p_first[s]
                sp += 2
            else:
                if k < out.shape[0]:
                    out[k] = s
                k += 1
    return k


def choose_pruning(pool, roots, threshold: float, repeat: bool):
    """Phase C's threshold: ``threshold`` times the mean mini-tree root area (half areas, as in the
    pool), lowered by 0.4 per round with ``repeat`` until there are 10 promoted nodes per mini tree
    (or nothing is left to open). Returns ``(threshold_area, rounds)``."""
    d = np.maximum(pool.upper[roots].astype(np.float64) - pool.lower[roots].astype(np.float64), 0.0)
    mean = float((d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]).mean())
    thr = threshold * mean
    out = np.empty(0, np.int64)  # count only
    no_marks = np.zeros(0, np.uint8)
    rounds = 1
    if repeat:
        k = prune(pool.lower, pool.upper, pool.first, pool.count, roots, thr, out, no_marks)
        while k < 10 * len(roots) and rounds < 64:  # 0.4**64 ~ 1e-26: every inner node is open by then
            thr *= 0.4
            rounds += 1
            k = prune(pool.lower, pool.upper, pool.first, pool.count, roots, thr, out, no_marks)
    return thr, rounds


@kernel
def free_slots(p_count, deleted, promoted):
    """Mark the deleted and the promoted slots unused (the top tree's copies replace them)."""
    for s in range(deleted.shape[0]):
        if deleted[s]:
            p_count[s] = -1
    for i in range(promoted.shape[0]):
        p_count[promoted[i]] = -1


# ---------------------------------------------------------------- phase D: top tree
@kernel
def link_top_leaves(h_first, h_count, order, promoted, p_first, p_count, link):
    """Turn every top-tree leaf (one reference: a promoted node) into a copy of that node."""
    for i in range(h_count.shape[0]):
        if h_count[i] > 0:
            u = promoted[order[h_first[i]]]
            if p_count[u] == 0:
                h_count[i] = 0
                h_first[i] = p_first[u]
                link[i] = True
            else:
                h_count[i] = p_count[u]
                h_first[i] = p_first[u]


def top_tree(pool, promoted: np.ndarray, opts):
    """Sweep SAH over the promoted nodes (one per leaf), then ``opts.top_treelets`` passes of
    treelet restructuring (``treelet.py``); returns ``((head_pool, link), treelets replaced, treelet
    searches run)``."""
    k = promoted.shape[0]
    lo = np.ascontiguousarray(pool.lower[promoted])
    hi = np.ascontiguousarray(pool.upper[promoted])
    box = pack_boxes(lo, hi)
    orders = np.empty((3, k), np.int32)
    sort_axes(box, orders)
    top = topdown.root_pool(lo, hi)
    ct, ci = float(opts.traversal_cost), float(opts.intersection_cost)
    sweep_subtree(box, orders, 0, 0, k, topdown.START, *top, np.empty(k, np.float32), np.empty(k, np.uint8),
                  np.empty(k, np.int32), ct, ci, 1, 1)
    head_nodes, _ = compact(top, 0, lo, hi, np.arange(k, dtype=np.int32))
    replaced = searched = 0
    if int(opts.top_treelets) > 0:
        from ..layouts.binary import BinaryNodes
        from .treelet import optimize

        (h_lo, h_hi, h_fi, h_co), replaced, searched = optimize(head_nodes, 7, int(opts.top_treelets))
        head_nodes = BinaryNodes(h_lo, h_hi, h_fi, h_co)
    h_first = head_nodes.first.copy()
    h_count = head_nodes.count.copy()
    link = np.zeros(h_count.shape[0], np.bool_)
    link_top_leaves(h_first, h_count, orders[0], promoted, pool.first, pool.count, link)
    from ..layouts.binary import NodePool

    return (NodePool(head_nodes.lower, head_nodes.upper, h_first, h_count), link), replaced, searched


def bonsai_build(refs: References, opts, timer: PhaseTimer, groups=None, t=None, extra_stats=None,
                 held_bytes=None, workspace=None, rows=None) -> BuildResult:
    """Phases A-D over ``refs`` (reordered in place). ``groups`` (``(G, 2)`` rows ``(b, e)``) and
    the ``t`` that made them skip phase A: BonsaiS brings its own partition (its groups tile the
    arrays), as 32-byte ``rows`` (``(R, 8)`` float32, ``kernels/bins.py``; then ``refs`` is None
    and the references are unpacked into new arrays). ``held_bytes``: the bytes of reference
    arrays alive meanwhile (default: ``refs``), for ``peak_bytes`` (the largest total of the
    build's arrays at one time: the partition's, or those references with the node pool, the
    pruning marks and the mini trees' scratch, one group per thread) and ``allocated_bytes``
    (every allocation added up)."""
    own_rows = rows is None  # packed here (counted here) or the partition's (counted by it)
    if own_rows:
        cap = refs.face.shape[0]
        lower, upper, face = refs
    else:  # unpacked at the end into arrays made for it
        cap = rows.shape[0]
        lower, upper = aligned_empty((cap, 3), np.float32), aligned_empty((cap, 3), np.float32)
        face = aligned_empty(cap, np.int32)
    if groups is None:
        t = auto_mini_tree_size(cap) if opts.mini_tree_size == "auto" else int(opts.mini_tree_size)
        with timer.phase("partition"):
            rows = packed_rows(refs, workspace)
            groups = midpoint_groups(rows, t)
    with timer.phase("mini trees"):
        pool = new_pool(2 * cap - 1, workspace)
        by_size = np.ascontiguousarray(groups[np.argsort(-(groups[:, 1] - groups[:, 0]), kind="stable")])
        build_mini_trees(rows, by_size, *pool, opts.mini_trees == "binned", 32, *opts.cost_args())
    with timer.phase("unpack"):
        unpack_rows(rows, lower, upper, face)
    with timer.phase("pruning"):
        roots = np.ascontiguousarray(2 * groups[:, 0])
        thr, rounds = choose_pruning(pool, roots, float(opts.pruning_threshold), bool(opts.pruning_repeat))
        deleted = np.zeros(pool.count.shape[0], np.uint8)
        k = prune(pool.lower, pool.upper, pool.first, pool.count, roots, thr, np.empty(0, np.int64), deleted)
        promoted = np.empty(k, np.int64)
        prune(pool.lower, pool.upper, pool.first, pool.count, roots, thr, promoted, np.zeros(0, np.uint8))
    with timer.phase("top tree"):
        head, treelets, searches = top_tree(pool, promoted, opts)
        free_slots(pool.count, deleted, promoted)
    sizes = groups[:, 1] - groups[:, 0]
    # every array of the build (the partition's, then the mini trees': pool, pruning marks and the
    # scratch of the groups being built, one per thread), beside the caller's references
    extra_stats = dict(extra_stats or {})
    if held_bytes is None:
        held_bytes = cap * REF_BYTES  # the caller's references, reordered in place
    made = rows.nbytes if own_rows else cap * REF_BYTES  # the rows packed here, or the arrays unpacked into
    threads = min(numba.get_num_threads(), len(groups))
    per_ref = BINNED_MINI_TREE_SCRATCH_BYTES if opts.mini_trees == "binned" else MINI_TREE_SCRATCH_BYTES
    scratch = int(np.sort(sizes)[::-1][:threads].sum()) * per_ref
    pool_bytes = sum(a.nbytes for a in pool) + deleted.nbytes
    peak = max(int(extra_stats.get("partition_peak_bytes", 0)), held_bytes + made + pool_bytes + scratch)
    allocated = int(extra_stats.get("partition_allocated_bytes", 0)) + made + pool_bytes + int(sizes.sum()) * per_ref
    stats = {"mini_tree_size": t, "mini_trees": int(len(groups)), "group_size_min": int(sizes.min()),
             "group_size_mean": float(sizes.mean()), "group_size_max": int(sizes.max()),
             "groups_over_size": int((sizes > t).sum()), "pruned_nodes": int(deleted.sum()),
             "mini_trees_pruned": int(deleted[roots].sum()),
             "top_tree_leaves": int(k), "top_treelets_replaced": int(treelets),
             "top_treelet_searches": int(searches), "pruning_threshold_area": float(thr), "pruning_rounds": int(rounds),
             **extra_stats, "peak_bytes": int(peak), "allocated_bytes": int(allocated)}
    return BuildResult(pool, -1, References(lower, upper, face), timer.phases, stats, head=head)


@register_builder("bonsai", BonsaiOptions, summary="Bonsai mini trees: midpoint partition, parallel binned "
                  "(or the paper's sweep) SAH mini trees, pruning, top tree", reference="Ganestam, Barringer, Doggett, Akenine-Moller, "
                  "Bonsai, JCGT 4(3) 2015")
def build_bonsai(refs: References, geometry, opts: BonsaiOptions, progress, workspace=None) -> BuildResult:
    return bonsai_build(refs, opts, PhaseTimer(progress), workspace=workspace)
