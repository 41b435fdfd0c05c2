"""The traceable structure of the SIMD tracer: one aligned record per wide node, and leaf triangles
in SoA blocks of four.

**Node records** (``(N, 8 W)`` float32, 64-byte aligned; 128 bytes for ``W = 4``, 256 for ``W = 8``,
as Embree's BVH4 / BVH8 nodes): floats ``[0, 6W)`` are the six bound rows of the children (lower
x, y, z, upper x, y, z; ``W`` floats each, so one row is one vector load), then ``W`` int32
``child`` and ``W`` int32 ``count`` stored as their bit patterns. ``child`` is the wide node index
of an inner child (``count == 0``), or the first leaf block of a leaf child (``count`` = its
triangles); an empty slot has ``count == -1`` and bounds ``+inf / -inf``, which no ray enters.
The tracer picks the near and far row of each axis once per ray from the direction's signs.

**Leaf blocks** (``(B, 40)`` float32, 64-byte aligned, 160 bytes each): the triangles of a leaf
child in blocks of 4, structure of arrays: rows ``v0.x, v0.y, v0.z, v1.x, ..., v2.z`` of 4
floats, then 4 int32 face ids; a leaf of ``c`` triangles takes ``ceil(c / 4)`` consecutive blocks,
the unused lanes of its last block hold zeros and face ``-1`` and are masked by the count. The
vector watertight test reads one row per coordinate (``traversal/vector.py``).

Making this structure is part of what a build costs before it can trace (Embree's commit includes
it); ``BVH`` makes it on first use and reports the seconds as the ``pack`` phase.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ..kernels.jit import inline, kernel, parallel_kernel
from ..kernels.simd import prefetch
from .memory import aligned_empty

BLOCK = 4
"""Triangles per leaf block."""
BLOCK_FLOATS = 10 * BLOCK
"""Floats per leaf block: 9 coordinate rows and one row of face ids."""


class PackedBVH(NamedTuple):
    """Node records and leaf blocks of a ``W``-wide BVH (see the module docstring).

    Attributes
    ----------
    nodes : (N, 8 W) float32
    blocks : (B, 40) float32
    width : int
    depth : int
        Wide nodes on the longest root-to-leaf path.
    """

    nodes: np.ndarray
    blocks: np.ndarray
    width: int
    depth: int

    @property
    def nbytes(self) -> int:
        return int(self.nodes.nbytes + self.blocks.nbytes)


@kernel
def _block_offsets(count, first_block):
    """First leaf block of every leaf child (in node order); returns the number of blocks."""
    nb = 0
    for i in range(count.shape[0]):
        for c in range(count.shape[1]):
            k = count[i, c]
            if k > 0:
                first_block[i, c] = nb
                nb += (k + 3) // 4
            else:
                first_block[i, c] = -1
    return nb


@inline
def _ask_faces(child, count, ref_face, faces, i):
    """Ask for the face rows of wide node ``i``'s leaf triangles (``simd.prefetch``)."""
    for c in range(child.shape[1]):
        first = child[i, c]
        for j in range(max(0, count[i, c])):
            prefetch(faces, 3 * ref_face[first + j])


@inline
def _ask_vertices(child, count, ref_face, faces, vertices, i):
    """Ask for the vertex rows of wide node ``i``'s leaf triangles."""
    for c in range(child.shape[1]):
        first = child[i, c]
        for j in range(max(0, count[i, c])):
            f = ref_face[first + j]
            for corner in range(3):
                prefetch(vertices, 3 * faces[f, corner])


@parallel_kernel
def _pack(bounds, child, count, first_block, vertices, faces, ref_face, nodes, blocks):
    """Node ``i``'s record and its leaves' blocks, in parallel over the nodes. The triangles'
    faces and vertices are gathered in no order (missing the caches after a build); so node
    ``i`` asks for the face rows of node ``i + 2`` and the vertex rows of node ``i + 1``
    (whose face rows it asked for before)."""
    n, _, w = bounds.shape
    ints = nodes.view(np.int32)
    bints = blocks.view(np.int32)
    for i in prange(n):
        if i + 2 < n:
            _ask_faces(child, count, ref_face, faces, i + 2)
        if i + 1 < n:
            _ask_vertices(child, count, ref_face, faces, vertices, i + 1)
        for r in range(6):
            for c in range(w):
                nodes[i, r * w + c] = bounds[i, r, c]
        for c in range(w):
            k = count[i, c]
            ints[i, 6 * w + c] = first_block[i, c] if k > 0 else child[i, c]
            ints[i, 7 * w + c] = k
            if k <= 0:
                continue
            first = child[i, c]
            for j in range(k):
                b = first_block[i, c] + j // 4
                lane = j % 4
                f = ref_face[first + j]
                for corner in range(3):
                    vi = faces[f, corner]
                    for a in range(3):
                        blocks[b, (3 * corner + a) * 4 + lane] = vertices[vi, a]
                bints[b, 36 + lane] = f
            for j in range(k, ((k + 3) // 4) * 4):  # padding lanes of the last block
                b = first_block[i, c] + j // 4
                lane = j % 4
                for row in range(9):
                    blocks[b, row * 4 + lane] = 0.0
                bints[b, 36 + lane] = -1


def pack(wide, vertices: np.ndarray, faces: np.ndarray, ref_face: np.ndarray) -> PackedBVH:
    """Node records and leaf blocks of the wide BVH ``wide`` (``layouts.wide.WideNodes``) whose
    leaves index ``ref_face`` (the face of each reference, in leaf order)."""
    first_block = np.empty(wide.count.shape, np.int32)
    nb = int(_block_offsets(wide.count, first_block))
    w = wide.width
    # written once and then only read by the tracers: ordinary pages when new (layouts/memory.py)
    nodes = aligned_empty((wide.count.shape[0], 8 * w), huge_pages=False)
    blocks = aligned_empty((max(nb, 1), BLOCK_FLOATS), huge_pages=False)
    _pack(wide.bounds, wide.child, wide.count, first_block, vertices, faces, ref_face, nodes, blocks)
    return PackedBVH(nodes, blocks, w, int(wide.depth))
