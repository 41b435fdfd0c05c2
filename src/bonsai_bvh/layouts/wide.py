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
from ..kernels.jit import kernel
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


@kernel
def _collapse(lower, upper, first, count, width, out_bounds, out_child, out_count):
    n_bin = first.shape[0]
    # work items: (binary node, wide node, depth)
    stack = np.empty((64, 3), np.int64)
    sp = 0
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
        # gather the children of the wide node
        if count[b] > 0 or n_bin == 1:
            ns = 1
            slots[0] = b
        else:
            ns = 2
            slots[0] = first[b]
            slots[1] = first[b] + 1
            for s in range(2):
                c = slots[s]
                areas[s] = -1.0 if count[c] > 0 else half_area(lower[c, 0], lower[c, 1], lower[c, 2],
                                                                 upper[c, 0], upper[c, 1], upper[c, 2])
            while ns < width:
                # open the inner child with the largest area (the first of equal ones)
                best = -1
                best_a = -1.0
                for s in range(ns):
                    if areas[s] > best_a:
                        best_a = areas[s]
                        best = s
                if best < 0:
                    break
                c = slots[best]
                slots[best] = first[c]
                slots[ns] = first[c] + 1
                for s in (best, ns):
                    k = slots[s]
                    areas[s] = -1.0 if count[k] > 0 else half_area(lower[k, 0], lower[k, 1], lower[k, 2],
                                                                     upper[k, 0], upper[k, 1], upper[k, 2])
                ns += 1
        for s in range(width):
            if s < ns:
                c = slots[s]
                for k in range(3):
                    out_bounds[w, k, s] = lower[c, k]
                    out_bounds[w, 3 + k, s] = upper[c, k]
                if count[c] > 0:
                    out_child[w, s] = first[c]
                    out_count[w, s] = count[c]
                else:
                    if sp >= stack.shape[0]:
                        grown = np.empty((stack.shape[0] * 2, 3), np.int64)
                        grown[:sp] = stack[:sp]
                        stack = grown
                    out_child[w, s] = next_wide
                    out_count[w, s] = 0
                    stack[sp, 0] = c
                    stack[sp, 1] = next_wide
                    stack[sp, 2] = d + 1
                    sp += 1
                    next_wide += 1
            else:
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
