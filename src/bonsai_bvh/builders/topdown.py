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

**Work items** are rows ``(slot, begin, end, side)`` of an int64 stack; the larger child is pushed
first so that the smaller is built first and the stack stays within ``log2(n) + 1`` items
(madmann91/bvh ``top_down_sah_builder.h``).
"""

from __future__ import annotations

import numpy as np

from ..kernels.jit import kernel

START = 0
END = 1

MIN_TASK = 256
"""Subtrees smaller than this are never deferred as parallel tasks (so there are at most R / 256)."""


def task_threshold(n_refs: int) -> int:
    """Subtrees at most this large are deferred and built as independent parallel tasks.

    It depends on the scene size only, never on the thread count, so the tasks (and hence the
    tree) are the same whatever the number of threads.
    """
    return max(2048, n_refs // 64)


def new_tasks(n_refs: int) -> np.ndarray:
    """Room for every task a build over ``n_refs`` references can defer (disjoint, >= MIN_TASK each)."""
    return np.empty((n_refs // MIN_TASK + 1, 4), np.int64)


@kernel
def child_pair(slot, side, b, m, e):
    """Pool index of the left child of the node at ``slot`` (at ``side``) over ``[b, e)`` split at ``m``;
    the right child is the next index."""
    if side == END:
        return slot - 2 * (e - m)
    return slot + 2 * (m - b) - 1


@kernel
def new_stack(n):
    """A work stack for a subtree of ``n`` references (grows when needed)."""
    cap = 8
    while (1 << (cap - 4)) < n:
        cap += 1
    return np.empty((cap + 4, 4), np.int64)


@kernel
def push(stack, sp, slot, b, e, side):
    """Push a work item; returns the (possibly grown) stack and the new stack pointer."""
    if sp >= stack.shape[0]:
        grown = np.empty((stack.shape[0] * 2, 4), np.int64)
        grown[:sp] = stack[:sp]
        stack = grown
    stack[sp, 0] = slot
    stack[sp, 1] = b
    stack[sp, 2] = e
    stack[sp, 3] = side
    return stack, sp + 1


@kernel
def push_children(stack, sp, c, b, m, e):
    """Push the two children of a split node (pair at ``c``), the larger first."""
    if (m - b) >= (e - m):
        stack, sp = push(stack, sp, c, b, m, END)
        stack, sp = push(stack, sp, c + 1, m, e, START)
    else:
        stack, sp = push(stack, sp, c + 1, m, e, START)
        stack, sp = push(stack, sp, c, b, m, END)
    return stack, sp


def split_tasks(tasks: np.ndarray, n_tasks: int) -> np.ndarray:
    """The deferred tasks, largest first (so that ``prange`` balances them better)."""
    t = tasks[:n_tasks]
    size = t[:, 2] - t[:, 1]
    return np.ascontiguousarray(t[np.argsort(-size, kind="stable")])
