"""Refitting a BVH to moved vertices (``BVH.refit``): same tree, new boxes, bottom-up in parallel.

Every reference's box becomes the box of its face's triangle at the new positions, every leaf's
box the union of its references', every inner node's the union of its two children's, one level
of the tree at a time from the deepest (a ``prange`` per level). Hits stay exact: the boxes are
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

from ..kernels.jit import parallel_kernel

F_INF = np.float32(np.inf)


@parallel_kernel
def refit_boxes(vertices, faces, prim_ids, first, count, order, starts, ref_lower, ref_upper, lower, upper):
    """New reference boxes (whole triangle boxes) and node boxes, bottom-up by levels."""
    for r in prange(prim_ids.shape[0]):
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
    for lvl in range(starts.shape[0] - 1):
        for k in prange(starts[lvl], starts[lvl + 1]):
            i = order[k]
            cnt = count[i]
            lx = F_INF
            ly = F_INF
            lz = F_INF
            ux = -F_INF
            uy = -F_INF
            uz = -F_INF
            if cnt > 0:
                for r in range(first[i], first[i] + cnt):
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
