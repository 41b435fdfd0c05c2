"""Collapse a binary BVH into a ``W``-wide one (4 or 8) for tracing.

SAH-greedy collapse: a wide node starts from the two children of a binary inner node and keeps
opening the inner child with the largest surface area until it holds ``W`` children or only
leaves. A shallower tree means fewer pops and box tests per ray (+23 % to +45 % rays/s for
4-wide on Crytek Sponza in the prototype of DESIGN.md section 6). The child boxes are stored as
``(node, 6, W)`` so that one node's ``W`` slab tests read contiguous memory per plane.

The collapse runs in parallel (:func:`collapse`): the top of the tree on one thread, then the
subtrees below it by parallel workers, each into blocks of scratch records, then copied to their
final numbers; one thread collapses the subtrees in place, one after the other, into the same
arrays. Measured (bonsai trees, 8-wide, alternated with the serial collapse in one process): the
Dragon 19.5 -> 11.8 ms at 2 threads, Country Kitchen 21.3 -> 14.8, Crytek Sponza 2.4 -> 1.8;
at one thread as before.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import fetch_add, new_counter, next_task, workers
from .memory import aligned_empty

SUBTREES = 64
"""Subtrees collapsed in parallel, at most: the top of the tree is collapsed on one thread down to
the depth at which up to this many wide nodes can wait below it (``W ** depth >= SUBTREES``: depth
2 for ``W = 8``). A constant, so that the numbering does not depend on the thread count."""
ALL_DEPTHS = 1 << 30
"""A depth no tree reaches."""
SCRATCH_BLOCK = 64
"""Records per block of the scratch that the parallel subtrees take their records from."""


class WideNodes(NamedTuple):
    """A ``W``-wide BVH (root at 0).

    Attributes
    ----------
    bounds : (N, 6, W) float32
        Child boxes: rows 0-2 the lower x, y, z, rows 3-5 the upper x, y, z. Empty slots hold
        ``+inf`` lower and ``-inf`` upper bounds, which no ray hits.
    child : (N, W) int32
        Wide node index of an inner child, first reference of a leaf child.
    count : (N, W) int32
        0 for an inner child, the number of references of a leaf child, -1 for an empty slot.
    depth : int
        Nodes on the longest root-to-leaf path (leaf children not counted).
    """

    bounds: np.ndarray
    child: np.ndarray
    count: np.ndarray
    depth: int

    @property
    def width(self) -> int:
        return int(self.child.shape[1])


@inline
def _slot_area(lower, upper, count, c):
    """Half area of binary node ``c`` as a slot of a wide node; -1 for a leaf (never opened)."""
    if count[c] > 0:
        return -1.0
    return half_area(lower[c, 0], lower[c, 1], lower[c, 2], upper[c, 0], upper[c, 1], upper[c, 2])


@kernel
def _collapse_dfs(lower, upper, first, count, width, tasks, t, max_depth, shift, direct, table, blocks, out_bounds,
                  out_child, out_count, deferred):
    """Collapse the subtree below ``tasks[t]`` (binary node, wide node, depth), depth first: each
    wide node is filled (step 1), its inner children numbered in slot order and pushed (step 2),
    the last pushed next. The subtree's wide nodes are numbered locally from 0 (its root); node
    ``i`` is given the number ``shift + i`` in the records, and its record goes

    * with ``direct``: to ``tasks[t, 1]`` (the root) and ``shift + i``, the final places;
    * else to scratch blocks of ``SCRATCH_BLOCK`` records taken from ``blocks`` as the numbers
      reach them (``table[t, j]``: the subtree's ``j``-th block).

    Inner children deeper than ``max_depth`` are numbered but not collapsed: they go to
    ``deferred`` (rows as ``tasks``). Returns ``(wide nodes numbered, depth, deferred)``.

    One function on purpose: with the filling (step 1) or the writing (step 2) in a helper, inlined
    or called, the same loop took 1.2-1.5x the time (the Dragon, one thread)."""
    n_bin = first.shape[0]
    if not direct:
        table[t, 0] = fetch_add(blocks, 1)
    stack = np.empty((64, 3), np.int64)  # (binary node, local wide node, depth)
    stack[0, 0] = tasks[t, 0]
    stack[0, 1] = 0
    stack[0, 2] = tasks[t, 2]
    sp = 1
    next_loc = 1
    depth = 0
    n_def = 0
    slots = np.empty(width, np.int64)
    areas = np.empty(width, np.float64)  # half area of each inner slot, -1 for a leaf slot
    while sp > 0:
        sp -= 1
        b = stack[sp, 0]
        loc = stack[sp, 1]
        d = stack[sp, 2]
        if d > depth:
            depth = d
        if direct:
            r = tasks[t, 1] if loc == 0 else shift + loc
        else:
            r = table[t, loc // SCRATCH_BLOCK] * SCRATCH_BLOCK + loc % SCRATCH_BLOCK
        # 1. gather the children of the wide node: open the inner slot of the largest area (the
        #    first of equal ones) until the node is full or holds only leaves; the selection takes
        #    the first slot of the largest area without branching on each comparison (the
        #    largest-area search mispredicts)
        if count[b] > 0 or n_bin == 1:
            ns = 1
            slots[0] = b
        else:
            ns = 2
            f0 = first[b]
            slots[0] = f0
            slots[1] = f0 + 1
            areas[0] = _slot_area(lower, upper, count, f0)
            areas[1] = _slot_area(lower, upper, count, f0 + 1)
            while ns < width:
                best = 0
                best_a = areas[0]
                for s in range(1, ns):
                    a = areas[s]
                    better = a > best_a
                    best = s if better else best
                    best_a = a if better else best_a
                if best_a < 0.0:  # only leaves
                    break
                c = first[slots[best]]
                slots[best] = c
                slots[ns] = c + 1
                areas[best] = _slot_area(lower, upper, count, c)
                areas[ns] = _slot_area(lower, upper, count, c + 1)
                ns += 1
        # 2. write the slots; inner children get the next numbers and go on the stack (or, below
        #    max_depth, to the deferred subtrees)
        if sp + width > stack.shape[0]:
            grown = np.empty((stack.shape[0] * 2, 3), np.int64)
            grown[:sp] = stack[:sp]
            stack = grown
        for s in range(ns):
            c = slots[s]
            for k in range(3):
                out_bounds[r, k, s] = lower[c, k]
                out_bounds[r, 3 + k, s] = upper[c, k]
            cc = count[c]
            if cc > 0:
                out_child[r, s] = first[c]
                out_count[r, s] = cc
            else:
                out_child[r, s] = shift + next_loc
                out_count[r, s] = 0
                if d < max_depth:
                    if not direct and next_loc % SCRATCH_BLOCK == 0:
                        table[t, next_loc // SCRATCH_BLOCK] = fetch_add(blocks, 1)
                    stack[sp, 0] = c
                    stack[sp, 1] = next_loc
                    stack[sp, 2] = d + 1
                    sp += 1
                else:
                    deferred[n_def, 0] = c
                    deferred[n_def, 1] = shift + next_loc
                    deferred[n_def, 2] = d + 1
                    n_def += 1
                next_loc += 1
        for s in range(ns, width):  # empty slots
            for k in range(3):
                out_bounds[r, k, s] = np.inf
                out_bounds[r, 3 + k, s] = -np.inf
            out_child[r, s] = 0
            out_count[r, s] = -1
    return next_loc, depth, n_def


@batch_kernel
def _subtree_worker(lower, upper, first, count, width, tasks, s_bounds, s_child, s_count, table, n_local,
                    depths, blocks, counter):
    """One worker of :func:`_collapse_subtrees`: subtree after subtree into the scratch."""
    none = np.empty((0, 3), np.int64)
    while True:
        t = next_task(counter, tasks.shape[0])
        if t < 0:
            break
        n, d, _ = _collapse_dfs(lower, upper, first, count, width, tasks, t, ALL_DEPTHS, 0, False, table, blocks,
                                s_bounds, s_child, s_count, none)
        n_local[t] = n
        depths[t] = d


@parallel_kernel
def _collapse_subtrees(lower, upper, first, count, width, tasks, s_bounds, s_child, s_count, table, n_local,
                       depths):
    """Collapse the subtrees below ``tasks`` (rows: binary node, wide node, depth) in parallel,
    into scratch (:func:`_place_subtrees` then numbers them)."""
    counter = new_counter()
    blocks = new_counter()
    for _w in prange(workers(tasks.shape[0])):
        _subtree_worker(lower, upper, first, count, width, tasks, s_bounds, s_child, s_count, table, n_local,
                        depths, blocks, counter)


@kernel
def _collapse_subtrees_serial(lower, upper, first, count, width, tasks, n_top, out_bounds, out_child, out_count):
    """The same subtrees one after the other, straight to their final places and numbers (what the
    parallel path's scratch and copy give); returns ``(wide nodes in all, depth)``."""
    none_t = np.empty((0, 0), np.int64)
    none = np.empty((0, 3), np.int64)
    blocks = np.zeros(1, np.int64)
    shift = n_top - 1
    depth = 0
    for t in range(tasks.shape[0]):
        n, d, _ = _collapse_dfs(lower, upper, first, count, width, tasks, t, ALL_DEPTHS, shift, True, none_t, blocks,
                                out_bounds, out_child, out_count, none)
        shift += n - 1
        depth = max(depth, d)
    return shift + 1, depth


@batch_kernel
def _place_worker(tasks, s_bounds, s_child, s_count, table, n_local, base, out_bounds, out_child, out_count,
                  counter):
    """One worker of :func:`_place_subtrees`."""
    width = s_child.shape[1]
    while True:
        t = next_task(counter, tasks.shape[0])
        if t < 0:
            break
        off = base[t] - 1
        for loc in range(n_local[t]):
            r = table[t, loc // SCRATCH_BLOCK] * SCRATCH_BLOCK + loc % SCRATCH_BLOCK
            w = tasks[t, 1] if loc == 0 else off + loc
            for a in range(6):
                for s in range(width):
                    out_bounds[w, a, s] = s_bounds[r, a, s]
            for s in range(width):
                cc = s_count[r, s]
                out_count[w, s] = cc
                out_child[w, s] = off + s_child[r, s] if cc == 0 else s_child[r, s]


@parallel_kernel
def _place_subtrees(tasks, s_bounds, s_child, s_count, table, n_local, base, out_bounds, out_child, out_count):
    """Copy each subtree's records from the scratch to their numbers: its root to the wide node
    its parent named (``tasks[t, 1]``), local node ``i > 0`` to ``base[t] + i - 1``; inner children
    renumbered alike."""
    counter = new_counter()
    for _w in prange(workers(tasks.shape[0])):
        _place_worker(tasks, s_bounds, s_child, s_count, table, n_local, base, out_bounds, out_child, out_count,
                      counter)


def collapse(nodes, width: int) -> WideNodes:
    """Collapse binary ``nodes`` (``layouts.binary.BinaryNodes``) into a ``width``-wide BVH.

    A single-leaf binary tree becomes one wide node with one leaf child. Wide nodes are numbered
    depth first (a node's inner children consecutively, in slot order, when it is written): first
    the top of the tree, on one thread, whose deepest nodes leave up to ``SUBTREES`` subtrees
    below them; then those subtrees, collapsed in parallel (into scratch, then copied to their
    numbers) or, on one thread, one after the other in place, each numbered after the previous
    one. The numbering does not depend on the thread count.
    """
    if width not in (2, 4, 8):
        raise ValueError(f"width must be 2, 4 or 8, got {width!r}")
    lower, upper, first, count = nodes.lower, nodes.upper, nodes.first, nodes.count
    n_bin = first.shape[0]
    cap = (n_bin - 1) // 2 + 1  # every wide node opens a distinct binary inner node (or is the root leaf)
    bounds = aligned_empty((cap, 6, width), np.float32)
    child = aligned_empty((cap, width), np.int32)
    cnt = aligned_empty((cap, width), np.int32)
    # the top: the wide nodes down to top_depth, on one thread; the inner children below them are
    # numbered and deferred
    top_depth = 1
    while width ** top_depth < SUBTREES:
        top_depth += 1
    root = np.zeros((1, 3), np.int64)
    root[0, 2] = 1
    deferred = np.empty((min(width ** top_depth, cap), 3), np.int64)
    none_t = np.empty((0, 0), np.int64)
    n_top, depth, n_def = _collapse_dfs(lower, upper, first, count, width, root, 0, top_depth, 0, True, none_t,
                                        np.zeros(1, np.int64), bounds, child, cnt, deferred)
    n_wide, depth = int(n_top), int(depth)
    if n_def:
        # the subtrees below: one after the other on one thread; else in parallel into scratch,
        # then each to its numbers (the same arrays)
        tasks = np.ascontiguousarray(deferred[:n_def])
        if numba.get_num_threads() == 1:
            n_wide, d = _collapse_subtrees_serial(lower, upper, first, count, width, tasks, n_top, bounds, child, cnt)
            n_wide, depth = int(n_wide), max(depth, int(d))
        else:
            n_scratch = cap + n_def * SCRATCH_BLOCK  # every subtree's last block may be part empty
            s_bounds = aligned_empty((n_scratch, 6, width), np.float32)
            s_child = aligned_empty((n_scratch, width), np.int32)
            s_count = aligned_empty((n_scratch, width), np.int32)
            table = np.empty((n_def, cap // SCRATCH_BLOCK + 2), np.int64)
            n_local = np.empty(n_def, np.int64)
            depths = np.empty(n_def, np.int64)
            _collapse_subtrees(lower, upper, first, count, width, tasks, s_bounds, s_child, s_count, table, n_local,
                               depths)
            base = n_top + np.concatenate([[0], np.cumsum(n_local - 1)[:-1]]).astype(np.int64)
            _place_subtrees(tasks, s_bounds, s_child, s_count, table, n_local, base, bounds, child, cnt)
            n_wide += int((n_local - 1).sum())
            depth = max(depth, int(depths.max()))
    return WideNodes(bounds[:n_wide], child[:n_wide], cnt[:n_wide], int(depth))
