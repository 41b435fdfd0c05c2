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

from ..kernels.jit import inline, parallel_kernel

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


@inline
def _sah_terms(i, lower, upper, count):
    """Node ``i``'s share of the unnormalised SAH sums: ``(half area if inner, half area * count if
    leaf)``, float64, 0 for an empty extent (as ``metrics.sah.half_areas``)."""
    dx = max(np.float64(upper[i, 0]) - lower[i, 0], 0.0)
    dy = max(np.float64(upper[i, 1]) - lower[i, 1], 0.0)
    dz = max(np.float64(upper[i, 2]) - lower[i, 2], 0.0)
    a = dx * dy + dy * dz + dz * dx
    if count[i] == 0:
        return a, 0.0
    return 0.0, a * count[i]


@inline
def _sah_total(lower, upper, count, part_inner, part_leaf, traversal_cost, intersection_cost):
    """The SAH from the per-subtree partial sums (added in order, so the value is the same for any
    thread count); when the root has no area every ratio counts as 1 (``metrics.sah``)."""
    inner = 0.0
    leaf = 0.0
    for s in range(part_inner.shape[0]):
        inner += part_inner[s]
        leaf += part_leaf[s]
    root, _ = _sah_terms(0, lower, upper, count)
    if count[0] > 0:
        _, root = _sah_terms(0, lower, upper, count)
        root /= count[0]
    if root <= 0.0:
        n_inner = 0
        n_refs = 0
        for i in range(count.shape[0]):
            if count[i] == 0:
                n_inner += 1
            else:
                n_refs += count[i]
        return traversal_cost * n_inner + intersection_cost * n_refs
    return (traversal_cost * inner + intersection_cost * leaf) / root


@parallel_kernel
def refit_boxes(vertices, faces, prim_ids, first, count, post, sub_start, sub_end, top, ref_lower, ref_upper,
                lower, upper, traversal_cost, intersection_cost):
    """New reference boxes (whole triangle boxes) and node boxes: the subtrees of the schedule
    (``_common.TreeSchedule``) in parallel, then the nodes above them. Returns the refit tree's SAH
    (the value :func:`schedule_sah` gives for the same boxes)."""
    k_sub = sub_start.shape[0]
    part_inner = np.zeros(k_sub + 1, np.float64)
    part_leaf = np.zeros(k_sub + 1, np.float64)
    for s in prange(k_sub):
        pi = 0.0
        pl = 0.0
        for k in range(sub_start[s], sub_end[s]):
            i = post[k]
            _refit_node(i, vertices, faces, prim_ids, first, count, ref_lower, ref_upper, lower, upper)
            a, b = _sah_terms(i, lower, upper, count)
            pi += a
            pl += b
        part_inner[s] = pi
        part_leaf[s] = pl
    pi = 0.0
    pl = 0.0
    for k in range(top.shape[0]):
        i = top[k]
        _refit_node(i, vertices, faces, prim_ids, first, count, ref_lower, ref_upper, lower, upper)
        a, b = _sah_terms(i, lower, upper, count)
        pi += a
        pl += b
    part_inner[k_sub] = pi
    part_leaf[k_sub] = pl
    return _sah_total(lower, upper, count, part_inner, part_leaf, traversal_cost, intersection_cost)


@parallel_kernel
def schedule_sah(lower, upper, count, post, sub_start, sub_end, top, traversal_cost, intersection_cost):
    """SAH cost of the tree (DESIGN.md section 2, half areas, float64) summed subtree by subtree as
    :func:`refit_boxes` sums it: ``metrics.sah.sah_cost`` up to the summation order."""
    k_sub = sub_start.shape[0]
    part_inner = np.zeros(k_sub + 1, np.float64)
    part_leaf = np.zeros(k_sub + 1, np.float64)
    for s in prange(k_sub):
        pi = 0.0
        pl = 0.0
        for k in range(sub_start[s], sub_end[s]):
            a, b = _sah_terms(post[k], lower, upper, count)
            pi += a
            pl += b
        part_inner[s] = pi
        part_leaf[s] = pl
    pi = 0.0
    pl = 0.0
    for k in range(top.shape[0]):
        a, b = _sah_terms(top[k], lower, upper, count)
        pi += a
        pl += b
    part_inner[k_sub] = pi
    part_leaf[k_sub] = pl
    return _sah_total(lower, upper, count, part_inner, part_leaf, traversal_cost, intersection_cost)
