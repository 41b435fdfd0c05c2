"""Collapse a binary BVH into a ``W``-wide one (4 or 8) for tracing.

SAH-greedy collapse: a wide node starts from the two children of a binary inner node and keeps
opening the inner child with the largest surface area until it holds ``W`` children or only
leaves. A shallower tree means fewer pops and box tests per ray (+23 % to +45 % rays/s for
4-wide on Crytek Sponza in the prototype of DESIGN.md section 6). The child boxes are stored as
``(node, 6, W)`` so that one node's ``W`` slab tests read contiguous memory per plane.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..kernels.aabb import half_area
from ..kernels.jit import inline, kernel
from .memory import aligned_empty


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
def _collapse(lower, upper, first, count, width, out_bounds, out_child, out_count):
    """Depth-first over the wide nodes; each one is filled, its inner children numbered in slot
    order and pushed. The selection takes the first slot of the largest area without branching
    on each comparison (the largest-area search mispredicts), and the stack grows once per node
    rather than being checked per slot: 2.7 -> 2.1 ms on Breakfast Room (25,204 wide nodes),
    the same nodes."""
    n_bin = first.shape[0]
    # work items: (binary node, wide node, depth)
    stack = np.empty((64, 3), np.int64)
    next_wide = 1
    depth = 0
    stack[0, 0] = 0
    stack[0, 1] = 0
    stack[0, 2] = 1
    sp = 1
    slots = np.empty(width, np.int64)
    areas = np.empty(width, np.float64)  # half area of each inner slot, -1 for a leaf slot
    while sp > 0:
        sp -= 1
        b = stack[sp, 0]
        w = stack[sp, 1]
        d = stack[sp, 2]
        if d > depth:
            depth = d
        # 1. gather the children of the wide node: open the inner slot of the largest area (the
        #    first of equal ones) until the node is full or holds only leaves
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
        # 2. write the slots; inner children get the next wide indices and go on the stack
        if sp + width > stack.shape[0]:
            grown = np.empty((stack.shape[0] * 2, 3), np.int64)
            grown[:sp] = stack[:sp]
            stack = grown
        for s in range(ns):
            c = slots[s]
            for k in range(3):
                out_bounds[w, k, s] = lower[c, k]
                out_bounds[w, 3 + k, s] = upper[c, k]
            cc = count[c]
            if cc > 0:
                out_child[w, s] = first[c]
                out_count[w, s] = cc
            else:
                out_child[w, s] = next_wide
                out_count[w, s] = 0
                stack[sp, 0] = c
                stack[sp, 1] = next_wide
                stack[sp, 2] = d + 1
                sp += 1
                next_wide += 1
        for s in range(ns, width):  # empty slots
            for k in range(3):
                out_bounds[w, k, s] = np.inf
                out_bounds[w, 3 + k, s] = -np.inf
            out_child[w, s] = 0
            out_count[w, s] = -1
    return next_wide, depth


def collapse(nodes, width: int) -> WideNodes:
    """Collapse binary ``nodes`` (``layouts.binary.BinaryNodes``) into a ``width``-wide BVH.

    A single-leaf binary tree becomes one wide node with one leaf child.
    """
    if width not in (2, 4, 8):
        raise ValueError(f"width must be 2, 4 or 8, got {width!r}")
    n_bin = nodes.first.shape[0]
    cap = (n_bin - 1) // 2 + 1  # every wide node opens a distinct binary inner node (or is the root leaf)
    bounds = aligned_empty((cap, 6, width), np.float32)
    child = aligned_empty((cap, width), np.int32)
    count = aligned_empty((cap, width), np.int32)
    n_wide, depth = _collapse(nodes.lower, nodes.upper, nodes.first, nodes.count, width, bounds, child, count)
    return WideNodes(np.ascontiguousarray(bounds[:n_wide]), np.ascontiguousarray(child[:n_wide]),
                     np.ascontiguousarray(count[:n_wide]), int(depth))
