"""Per-ray and per-point functions for your own ``@numba.njit`` code.

``bvh.query_data(width)`` returns a :class:`QueryData` (a named tuple of arrays that Numba passes
as a tuple); the functions below take it and one ray or point as scalars. They are compiled
kernels of their own, with this package's settings (so a zero direction component is an infinite
inverse, not the ``ZeroDivisionError`` of Numba's default error model), called from your code.
They give exactly what the batch methods give: ``closest_hit`` and ``any_hit`` are the scalar
traversals of ``traversal/wide.py`` (whose hits are ``BVH.intersect``'s and ``BVH.occluded``'s),
``closest_point`` is ``BVH.closest_point``'s. Each call allocates its traversal stack (a few
hundred bytes); directions must be non-zero and everything finite (the batch methods check this;
these do not).

Example::

    import numba, numpy as np
    import bonsai_bvh
    from bonsai_bvh.queries import closest_hit

    bvh = bonsai_bvh.build(vertices, faces)
    data = bvh.query_data()

    @numba.njit(parallel=True)
    def depth_image(data, eye, dirs, out):
        for i in numba.prange(dirs.shape[0]):
            t, face, u, v = closest_hit(data, eye[0], eye[1], eye[2], dirs[i, 0], dirs[i, 1], dirs[i, 2],
                                        0.0, np.inf)
            out[i] = t

    depth_image(data, eye, dirs, np.empty(len(dirs), np.float32))
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..kernels.jit import kernel
from ..traversal.wide import any_one, closest_one, ray_scratch
from .closest import closest_one as _closest_point_one


class QueryData(NamedTuple):
    """The arrays the per-ray functions read (``BVH.query_data``).

    Attributes
    ----------
    bounds : (N, 6, W) float32
        Child boxes of the ``W``-wide nodes (``WideNodes.bounds``).
    child, count : (N, W) int32
        Child node or first reference; 0 for an inner child, references of a leaf, -1 empty.
    tri : (R, 9) float32
        Triangle vertices of each reference in leaf order.
    ref_face : (R,) int32
        Face of each reference.
    n_stack : int
        Traversal stack entries one ray needs.
    """

    bounds: np.ndarray
    child: np.ndarray
    count: np.ndarray
    tri: np.ndarray
    ref_face: np.ndarray
    n_stack: int


@kernel
def closest_hit(data, ox, oy, oz, dx, dy, dz, t_min, t_max):
    """Closest hit of the ray ``o + t d``, ``t_min <= t <= t_max``: ``(t, face, u, v)`` (float32,
    int, float32, float32); ``(inf, -1, 0, 0)`` for a miss."""
    st_node, st_cnt, st_t, hit_d, hit_c, hit_n, e0, e1 = ray_scratch(data.n_stack, data.child.shape[1])
    t, f, u, v, _, _ = closest_one(data.bounds, data.child, data.count, data.tri, data.ref_face,
                                   np.float32(ox), np.float32(oy), np.float32(oz),
                                   np.float32(dx), np.float32(dy), np.float32(dz),
                                   np.float32(t_min), np.float32(t_max), st_node, st_cnt, st_t,
                                   hit_d, hit_c, hit_n, e0, e1)
    return t, f, u, v


@kernel
def any_hit(data, ox, oy, oz, dx, dy, dz, t_min, t_max):
    """Whether the ray hits any face with ``t_min <= t <= t_max`` (bool)."""
    st_node, st_cnt, _, hit_d, hit_c, hit_n, e0, e1 = ray_scratch(data.n_stack, data.child.shape[1])
    h, _, _ = any_one(data.bounds, data.child, data.count, data.tri,
                      np.float32(ox), np.float32(oy), np.float32(oz),
                      np.float32(dx), np.float32(dy), np.float32(dz),
                      np.float32(t_min), np.float32(t_max), st_node, st_cnt, hit_d, hit_c, hit_n, e0, e1)
    return h


@kernel
def closest_point(data, px, py, pz, max_distance):
    """Closest point of the mesh to ``p`` within ``max_distance`` (``np.inf`` for no limit).

    Returns ``(distance, face, u, v, x, y, z)`` in float64 (``face`` an int): the point is
    ``(1 - u - v) v0 + u v1 + v v2`` of ``face``; ``(inf, -1, 0, 0, nan, nan, nan)`` when no face
    is that near.
    """
    w = data.child.shape[1]
    st_node = np.empty(data.n_stack, np.int32)
    st_cnt = np.empty(data.n_stack, np.int32)
    st_d = np.empty(data.n_stack, np.float64)
    hit_d = np.empty(w, np.float64)
    hit_c = np.empty(w, np.int32)
    hit_n = np.empty(w, np.int32)
    md = np.float64(max_distance)
    d2, f, u, v, x, y, z = _closest_point_one(data.bounds, data.child, data.count, data.tri, data.ref_face,
                                              np.float64(px), np.float64(py), np.float64(pz), md * md,
                                              st_node, st_cnt, st_d, hit_d, hit_c, hit_n)
    return np.sqrt(d2), f, u, v, x, y, z
