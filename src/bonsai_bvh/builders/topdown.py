"""Shared machinery of the top-down builders: node slots that need no coordination, and the work stack.

**Node slots.** A subtree over ``n`` references has at most ``2n - 1`` nodes, so it owns a pool
region of that size. A node sits at the *start* of its region (``START``: the root and every right
child) or at its *end* (``END``: every left child). Split into ``nl + nr = n`` references, the
rest of its region is cut into the children's regions of ``2 nl - 1`` and ``2 nr - 1`` slots, and
the two children land side by side:

    node at START, slot s:  left region [s + 1, s + 2 nl),      children at (s + 2 nl - 1, s + 2 nl)
    node at END,   slot s:  right region [s - 2 nr + 1, s),     children at (s - 2 nr, s - 2 nr + 1)

Every node's index follows from its parent's alone, so parallel tasks write disjoint parts of one
``2R - 1`` pool with no counter and no lock, and the layout does not depend on which thread built
what. Holes left by leaves are squeezed out by ``layouts.binary.compact``.

**Work items** are rows ``(slot, begin, end, side)`` of a fixed int64 stack; the larger child is
pushed first so that the smaller is built first and the stack stays within ``log2(n) + 2`` items
(madmann91/bvh ``top_down_sah_builder.h``).
"""

from __future__ import annotations

import numpy as np

from ..kernels.jit import inline, kernel

START = 0
END = 1

def task_threshold(n_refs: int) -> int:
    """Subtrees at most this large are deferred and built as independent parallel tasks.

    It depends on the scene size only, never on the thread count, so the tasks (and hence the
    tree) are the same whatever the number of threads.
    """
    return max(2048, n_refs // 64)


@kernel
def child_pair(slot, side, b, m, e):
    """Pool index of the left child of the node at ``slot`` (at ``side``) over ``[b, e)`` split at ``m``;
    the right child is the next index."""
    if side == END:
        return slot - 2 * (e - m)
    return slot + 2 * (m - b) - 1


@inline
def warm_region(p_lower, p_upper, p_first, p_count, slot, side, n):
    """Write the pool region of a subtree over ``n`` references rooted at ``slot`` (at ``side``),
    its root's slot excepted, in order (``count`` -1: unused until a node lands there), before the
    subtree is built. Its nodes land in that region in no order, and each was a store that missed
    the caches: in order, the lines come in ahead of the stores. Bonsai's mini trees at one
    thread: Crytek Sponza 41.8 -> 36.4 ms, Breakfast Room 42.8 -> 36.6, the Dragon 170 -> 159.
    ``new_pool`` has set ``count`` to -1 already; writing it again here is what brings its lines
    in."""
    lo = slot + 1 if side == START else slot - 2 * n + 2
    hi = slot + 2 * n - 1 if side == START else slot
    for i in range(lo, hi):
        for k in range(3):
            p_lower[i, k] = 0.0
            p_upper[i, k] = 0.0
        p_first[i] = 0
        p_count[i] = -1


STACK = 66
"""Work stack entries: with the larger child pushed first, the items pending at once number at most
``log2(n) + 2`` (each one waits beside a sibling at least as large as what is built meanwhile)."""


@kernel
def new_stack():
    """A work stack (``STACK`` rows ``slot, begin, end, side``); fixed size, so pushing never
    reallocates (a function returning a reallocated array costs reference counting per push)."""
    return np.empty((STACK, 4), np.int64)


@inline
def push(stack, sp, slot, b, e, side):
    """Push a work item; returns the new stack pointer."""
    stack[sp, 0] = slot
    stack[sp, 1] = b
    stack[sp, 2] = e
    stack[sp, 3] = side
    return sp + 1


@inline
def push_children(stack, sp, c, b, m, e):
    """Push the two children of a split node (pair at ``c``), the larger first; returns the new
    stack pointer."""
    if (m - b) >= (e - m):
        sp = push(stack, sp, c, b, m, END)
        return push(stack, sp, c + 1, m, e, START)
    sp = push(stack, sp, c + 1, m, e, START)
    return push(stack, sp, c, b, m, END)


def root_pool(lower: np.ndarray, upper: np.ndarray, workspace=None):
    """A pool of ``2R - 1`` nodes whose root (slot 0) holds the box of all references (from
    ``workspace`` when one is given)."""
    from ..kernels.aabb import union_box
    from ..layouts.binary import new_pool

    pool = new_pool(2 * lower.shape[0] - 1, workspace)
    pool.lower[0], pool.upper[0] = union_box(lower, upper)
    return pool


def root_item(n: int) -> np.ndarray:
    """The work item of the root over ``n`` references."""
    return np.array([[0, 0, n, START]], np.int64)


def children_items(m: int, c: int, b: int, e: int) -> np.ndarray:
    """The work items of the two children at ``(c, c + 1)`` of a node over ``[b, e)`` split at ``m``
    (none when the node became a leaf, ``m < 0``)."""
    if m < 0:
        return np.zeros((0, 4), np.int64)
    return np.array([[c, b, m, END], [c + 1, m, e, START]], np.int64)


@kernel
def write_children(children, t, m, c, b, e):
    """Rows ``2t, 2t + 1`` of ``children``: the two children of a level item split at ``m`` (pair at
    ``c``), or slot -1 in both when the item became a leaf (``m < 0``)."""
    if m < 0:
        children[2 * t, 0] = -1
        children[2 * t + 1, 0] = -1
        return
    children[2 * t, 0] = c
    children[2 * t, 1] = b
    children[2 * t, 2] = m
    children[2 * t, 3] = END
    children[2 * t + 1, 0] = c + 1
    children[2 * t + 1, 1] = m
    children[2 * t + 1, 2] = e
    children[2 * t + 1, 3] = START


def breadth_first(items: np.ndarray, aux: np.ndarray, threshold: int, split_level):
    """Split the top of the tree level by level; return the subtrees left for parallel tasks.

    ``items`` are rows ``(slot, b, e, side)``, ``aux`` one row of per-item floats each (a
    builder's own data, e.g. centroid bounds; may have 0 columns). ``split_level(level, aux)``
    splits every item of a level (a parallel kernel over the level's nodes) and returns their
    children ``(2k, 4)`` and the children's aux rows, slot -1 for an item that became a leaf.
    Items of at most ``threshold`` references are not split here but returned with their aux rows,
    largest first (the dynamically scheduled ``prange`` over them then ends with the small ones).
    """
    tasks, tasks_aux = [], []
    level, level_aux = items, aux
    while level.shape[0]:
        small = (level[:, 2] - level[:, 1]) <= threshold
        tasks.append(level[small])
        tasks_aux.append(level_aux[small])
        if small.all():
            break
        children, children_aux = split_level(np.ascontiguousarray(level[~small]),
                                             np.ascontiguousarray(level_aux[~small]))
        keep = children[:, 0] >= 0
        level, level_aux = children[keep], children_aux[keep]
    t = np.concatenate(tasks)
    ta = np.concatenate(tasks_aux)
    order = np.argsort(-(t[:, 2] - t[:, 1]), kind="stable")
    return np.ascontiguousarray(t[order]), np.ascontiguousarray(ta[order])
