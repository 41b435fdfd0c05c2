"""Refitting a BVH to moved vertices (``BVH.refit``): same tree, new boxes, bottom-up in parallel.

Every reference's box becomes the box of its face's triangle at the new positions, every leaf's
box the union of its references', every inner node's the union of its two children's: a few
hundred subtrees in parallel (each in post-order), then the nodes above them (one fork and one
join, so a busy machine does not stall the threads at every level). Hits stay exact: the boxes are
conservative for the triangles that the leaves hold.

Trees whose builder split faces (``bonsais``, ``sweep_pre``, ``binned_pre``, ``sbvh``: several
references per face, each box a clipped part of the face's box) are refit the same way: a clipped
part's box is no longer valid once the triangle has moved, and clipping again would cost a
rebuild's share of work, so each reference of a face gets the whole new triangle box. That keeps
hits exact but gives up what the splitting bought: the SAH ratio that ``refit`` reports shows it,
and ``rebuild_above`` rebuilds once it passes a threshold.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import inline, kernel, parallel_kernel

F_INF = np.float32(np.inf)


@inline
def _refit_node(i, vertices, faces, prim_ids, first, count, ref_lower, ref_upper, lower, upper):
    """New box of node ``i`` (and of its references when it is a leaf); children are done."""
    cnt = count[i]
    lx = F_INF
    ly = F_INF
    lz = F_INF
    ux = -F_INF
    uy = -F_INF
    uz = -F_INF
    if cnt > 0:
        for r in range(first[i], first[i] + cnt):
            f = prim_ids[r]
            a = faces[f, 0]
            b = faces[f, 1]
            c = faces[f, 2]
            for k in range(3):
                va = vertices[a, k]
                vb = vertices[b, k]
                vc = vertices[c, k]
                ref_lower[r, k] = min(va, min(vb, vc))
                ref_upper[r, k] = max(va, max(vb, vc))
            lx = min(lx, ref_lower[r, 0])
            ly = min(ly, ref_lower[r, 1])
            lz = min(lz, ref_lower[r, 2])
            ux = max(ux, ref_upper[r, 0])
            uy = max(uy, ref_upper[r, 1])
            uz = max(uz, ref_upper[r, 2])
    else:
        for ch in range(first[i], first[i] + 2):
            lx = min(lx, lower[ch, 0])
            ly = min(ly, lower[ch, 1])
            lz = min(lz, lower[ch, 2])
            ux = max(ux, upper[ch, 0])
            uy = max(uy, upper[ch, 1])
            uz = max(uz, upper[ch, 2])
    lower[i, 0] = lx
    lower[i, 1] = ly
    lower[i, 2] = lz
    upper[i, 0] = ux
    upper[i, 1] = uy
    upper[i, 2] = uz


@parallel_kernel
def refit_boxes(vertices, faces, prim_ids, first, count, post, sub_start, sub_end, top, ref_lower, ref_upper,
                lower, upper):
    """New reference boxes (whole triangle boxes) and node boxes: the subtrees of the schedule
    (``_common.TreeSchedule``) in parallel, then the nodes above them."""
    for s in prange(sub_start.shape[0]):
        for k in range(sub_start[s], sub_end[s]):
            _refit_node(post[k], vertices, faces, prim_ids, first, count, ref_lower, ref_upper, lower, upper)
    for k in range(top.shape[0]):
        _refit_node(top[k], vertices, faces, prim_ids, first, count, ref_lower, ref_upper, lower, upper)


@kernel
def tree_sah(lower, upper, count, traversal_cost, intersection_cost):
    """SAH cost of the binary tree (DESIGN.md section 2, half areas, float64), summed in node order:
    ``metrics.sah.sah_cost`` up to the summation order, without its temporary arrays."""
    n = count.shape[0]
    inner = 0.0
    leaves = 0.0
    root = 0.0
    for i in range(n):
        dx = np.float64(upper[i, 0]) - lower[i, 0]
        dy = np.float64(upper[i, 1]) - lower[i, 1]
        dz = np.float64(upper[i, 2]) - lower[i, 2]
        a = 0.0
        if dx > 0.0 or dy > 0.0 or dz > 0.0:
            dx = max(dx, 0.0)
            dy = max(dy, 0.0)
            dz = max(dz, 0.0)
            a = dx * dy + dy * dz + dz * dx
        if i == 0:
            root = a
        if root <= 0.0:
            a = 1.0
        if count[i] == 0:
            inner += a
        else:
            leaves += a * count[i]
    if root <= 0.0:
        return traversal_cost * inner + intersection_cost * leaves
    return (traversal_cost * inner + intersection_cost * leaves) / root
