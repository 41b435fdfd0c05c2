"""Tracing rays through a BVH from Python: validated arrays in, numpy arrays out.

Rays are processed in chunks of ``CHUNK`` rays, one parallel kernel call per chunk, so that
Ctrl-C interrupts a long batch between chunks and a progress callback can be reported. Inside a
chunk, ``prange`` runs over blocks of ``BLOCK`` consecutive rays (coherent rays stay together).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..layouts.packed import PackedBVH
from ..layouts.wide import WideNodes
from . import packet, vector
from .wide import any_batch, closest_batch, stack_size

CHUNK = 1 << 16
"""Rays per kernel call."""
BLOCK = 256
"""Rays per task of the ``prange`` workers (``kernels/tasks.py``); each worker allocates its traversal
scratch once (about a dozen small arrays). When scratch was allocated per block of rays: Measured against 32 (interleaved, bonsais, SIMD 8-wide, 2 threads, 384 x 384
rays): 2-20 % more rays/s on Crytek Sponza and Conference, the most on AO rays, whose short
traversals made the allocation a larger share; a chunk of ``CHUNK`` rays still has 256 blocks."""

AUTO_PACKETS = 0.5
"""``packets="auto"`` traces packets when at least this share of the sampled runs of 32 rays is
coherent (``packet.coherent_share``)."""


class TraceData(NamedTuple):
    """What the traversal kernels need: a wide BVH and its leaf triangles.

    Attributes
    ----------
    wide : WideNodes
    tri : (R, 9) float32
        Triangle vertices of each reference, in leaf order.
    ref_face : (R,) int32
        Face id of each reference.
    n_stack : int
        Stack entries per ray (from the tree depth).
    """

    wide: WideNodes
    tri: np.ndarray
    ref_face: np.ndarray
    n_stack: int


def make_trace_data(wide: WideNodes, tri: np.ndarray, ref_face: np.ndarray) -> TraceData:
    return TraceData(wide, tri, ref_face, stack_size(wide.depth, wide.width))


@dataclass(frozen=True)
class Hits:
    """Closest hits of a batch of ``n`` rays.

    Attributes
    ----------
    t : (n,) float32
        Distance along the ray in units of the direction's length; ``inf`` for a miss.
    face : (n,) int32
        Index of the face hit; -1 for a miss.
    u, v : (n,) float32
        Barycentric coordinates of the hit, ``P = (1 - u - v) v0 + u v1 + v v2``; 0 for a miss.
    """

    t: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """``(n,)`` bool, True where the ray hit a face."""
        return self.face >= 0

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def points(self, mesh) -> np.ndarray:
        """``(n, 3)`` float32 hit positions ``(1 - u - v) v0 + u v1 + v v2`` on ``mesh`` (the BVH
        traced, or its mesh), computed in compiled code; NaN rows for misses."""
        from ..queries.geometry import hit_points

        return hit_points(mesh, self.face, self.u, self.v)

    def normals(self, mesh, normalize: bool = True) -> np.ndarray:
        """``(n, 3)`` float32 geometric normals ``(v1 - v0) x (v2 - v0)`` of the faces hit (unit
        length unless ``normalize=False``; the side the face's winding gives); NaN rows for misses."""
        from ..queries.geometry import face_normals

        return face_normals(mesh, self.face, normalize)


def _chunks(n: int, step: int = CHUNK):
    for b in range(0, n, step):
        yield b, min(n, b + step)


def closest_hits(data, org, dirs, t_min, t_max, stats: bool = False, progress=None, packets=False):
    """Closest hits of the (validated) rays through ``data``: a :class:`TraceData` (the scalar
    tracer) or a :class:`~bonsai_bvh.layouts.packed.PackedBVH` (the SIMD tracer, same results;
    with ``packets`` and width 8, coherent rays are traced as packets of 32, see
    ``traversal/packet.py``; ``packets="auto"``: when ``packet.coherent_share`` of the rays is
    at least ``AUTO_PACKETS``; rays laid out as an image's rows, ``packet.image_layout``, go in
    tiles of 8 x 8 pixels, each chunk a whole number of bands of 8 rows, after the end of a row that
    the rays may start inside). Returns ``(Hits, stats)``
    where ``stats`` is an ``(n, 2)`` int32 array of node visits and triangle tests per ray
    (single-ray traversal), or None."""
    n = org.shape[0]
    out_t = np.empty(n, np.float32)
    out_f = np.empty(n, np.int32)
    out_u = np.empty(n, np.float32)
    out_v = np.empty(n, np.float32)
    out_s = np.zeros((n if stats else 0, 2), np.int32)
    packed = isinstance(data, PackedBVH)
    n_stack = stack_size(data.depth, data.width) if packed else data.n_stack
    if packed and not stats and data.width == 8:  # packets are 8-wide, and count no work
        if isinstance(packets, str):  # "auto"
            packets = n > 0 and packet.coherent_share(dirs, 64) >= AUTO_PACKETS
    else:
        packets = False
    start, row = packet.image_layout(dirs) if packets else (0, 0)
    band = packet.TILE_H * row
    step = max(band, CHUNK // band * band) if row else CHUNK
    pieces = [(0, start, 0)] if start else []  # the end of a row that the rays start inside
    pieces += [(start + b, start + e, row) for b, e in _chunks(n - start, step)]
    for b, e, row in pieces:
        args = (org[b:e], dirs[b:e], t_min[b:e], t_max[b:e], n_stack, BLOCK,
                out_t[b:e], out_f[b:e], out_u[b:e], out_v[b:e], out_s[b:e] if stats else out_s)
        if packets:
            packet.closest_batch(data.nodes, data.blocks, data.width, *args, row)
        elif packed:
            vector.closest_batch(data.nodes, data.blocks, data.width, *args)
        else:
            w = data.wide
            closest_batch(w.bounds, w.child, w.count, data.tri, data.ref_face, *args)
        if progress is not None:
            progress("trace", e / n)
    return Hits(out_t, out_f, out_u, out_v), (out_s if stats else None)


def any_hits(data, org, dirs, t_min, t_max, stats: bool = False, progress=None):
    """Any-hit (occlusion) of the (validated) rays (``data`` as for :func:`closest_hits`).
    Returns ``((n,) bool, stats or None)``."""
    n = org.shape[0]
    out_h = np.empty(n, np.bool_)
    out_s = np.zeros((n if stats else 0, 2), np.int32)
    packed = isinstance(data, PackedBVH)
    n_stack = stack_size(data.depth, data.width) if packed else data.n_stack
    for b, e in _chunks(n):
        args = (org[b:e], dirs[b:e], t_min[b:e], t_max[b:e], n_stack, BLOCK, out_h[b:e],
                out_s[b:e] if stats else out_s)
        if packed:
            vector.any_batch(data.nodes, data.blocks, data.width, *args)
        else:
            w = data.wide
            any_batch(w.bounds, w.child, w.count, data.tri, *args)
        if progress is not None:
            progress("trace", e / n)
    return out_h, (out_s if stats else None)
