"""References the library is tested against, and the assertions that use them.

Two references answer two different questions:

* **Is the answer right?** :func:`float64_hits` decides ray-triangle hits on its own formulation:
  float64 signed volumes (Pluecker tests) of the ray against each edge, and ``t`` from the plane
  equation, with no shear, no watertight rule and no BVH. It classifies every (ray, triangle) pair
  as a clear hit, a clear miss or too close to an edge to tell at float32 precision, and knows how
  far off a float32 ``t`` may be. :func:`check_hits_float64` and :func:`check_any_float64` hold a
  BVH's results against it: the face returned is hit, at a ``t`` within tolerance, inside the
  interval, and no clearly nearer face was missed.
* **Does the BVH lose anything?** :func:`brute_force_closest` runs the library's own per-triangle
  test (``traversal/triangle.py``) on every triangle, with no tree. A traversal that culls
  correctly returns exactly these results, bit for bit (``t``, face, ``u``, ``v``; ties in ``t``
  to the smallest face id), for every builder and width. This is an oracle for the traversal
  only; the triangle test itself is checked by the float64 reference.

``sah_reference`` recomputes the SAH cost from first principles by walking the tree, and
``moller_trumbore`` is a float64 cross-check of a third algorithm.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from bonsai_bvh._validate import c_array
from bonsai_bvh.traversal.triangle import leaf_triangles, ray_setup, watertight

# ---------------------------------------------------------------- the traversal oracle


@njit(parallel=True, cache=False)
def _exhaustive(tri, org, dirs, t_min, t_max, any_hit, out_t, out_f, out_u, out_v):
    n = org.shape[0]
    for i in prange(n):
        ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dirs[i, 0], dirs[i, 1], dirs[i, 2])
        best_t = np.float32(np.inf)
        best_f = -1
        best_u = np.float32(0.0)
        best_v = np.float32(0.0)
        for r in range(tri.shape[0]):
            hit, t, u, v = watertight(tri, r, org[i, 0], org[i, 1], org[i, 2], kx, ky, kz, sx, sy, sz,
                                      t_min[i], t_max[i])
            if hit and (best_f < 0 or t < best_t):
                best_t, best_f, best_u, best_v = t, r, u, v
                if any_hit:
                    break
        out_t[i] = best_t
        out_f[i] = best_f
        out_u[i] = best_u
        out_v[i] = best_v


def _bounds(x, n, default):
    x = np.asarray(default if x is None else x, np.float32)
    return c_array(np.broadcast_to(x, (n,)), np.float32)


def brute_force_closest(vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Closest hit of every ray by the library's triangle test on every triangle (no tree).

    Returns ``(t, face, u, v)``: ``t (n,) float32`` (inf for a miss), ``face (n,) int32`` (-1),
    ``u, v (n,) float32`` (0 for a miss). Ties in ``t`` go to the smallest face id.
    """
    # writable C arrays (the library's own normalisation), so that the kernel compiles once
    v = c_array(vertices, np.float32)
    f = c_array(faces, np.int32)
    tri = leaf_triangles(v, f, np.arange(len(f), dtype=np.int32))
    o = c_array(origins, np.float32).reshape(-1, 3)
    d = c_array(directions, np.float32).reshape(-1, 3)
    n = len(o)
    out = (np.empty(n, np.float32), np.empty(n, np.int32), np.empty(n, np.float32), np.empty(n, np.float32))
    _exhaustive(tri, o, d, _bounds(t_min, n, 0.0), _bounds(t_max, n, np.inf), False, *out)
    return out


class RefHits(NamedTuple):
    """The oracle's ``(t, face, u, v)`` with the field names of ``Hits``, for the float64 checks."""

    t: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray


def brute_force_any(vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Whether each ray hits any triangle in ``[t_min, t_max]`` (library test, no tree)."""
    return brute_force_closest(vertices, faces, origins, directions, t_min, t_max)[1] >= 0


def assert_exact(hits, ref, msg=""):
    """The BVH's ``hits`` equal the oracle's ``ref = (t, face, u, v)`` bit for bit."""
    np.testing.assert_array_equal(hits.face, ref[1], err_msg=msg)
    np.testing.assert_array_equal(hits.t, ref[0], err_msg=msg)
    np.testing.assert_array_equal(hits.u, ref[2], err_msg=msg)
    np.testing.assert_array_equal(hits.v, ref[3], err_msg=msg)


def assert_hits_match(hits, ref, vertices, faces, origins, directions, t_min=0.0, t_max=np.inf, exact=True):
    """The BVH's ``hits`` equal the oracle's ``ref = (t, face, u, v)`` bit for bit, and are right
    by the float64 reference. (``exact`` is kept for old call sites and must be True: a correct
    traversal never differs from the oracle.)"""
    assert exact, "hits are compared exactly"
    assert_exact(hits, ref)
    check_hits_float64(hits, vertices, faces, origins, directions, t_min, t_max)


# ---------------------------------------------------------------- the independent float64 reference

EDGE_TOL = 2e-5
"""Relative distance from an edge (signed volume over |d| |a_j| |a_k|) under which float32 input
cannot tell a hit from a miss; such pairs may go either way."""
T_TOL = 2e-5
"""Tolerance of a float32 ``t``, relative to the triangle's largest distance from the origin in
units of the direction's length."""


class Float64Hits:
    """float64 classification of one ray against all triangles (see :func:`float64_hits`)."""

    def __init__(self, clear_hit, clear_miss, t, t_tol):
        self.clear_hit, self.clear_miss, self.t, self.t_tol = clear_hit, clear_miss, t, t_tol


def _cross(a, b):
    """Row-wise cross product of ``(F, 3)`` float64 arrays (``np.cross`` without its axis shuffling)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], 1)


def _norm(x):
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def triangle_normals(tri64):
    """``(n, |n|)`` of the triangles ``tri64 (F, 3, 3) float64``: the unnormalised normal
    ``(b - a) x (c - a)`` and its length, which do not depend on the ray (for :func:`float64_hits`)."""
    n = _cross(tri64[:, 1] - tri64[:, 0], tri64[:, 2] - tri64[:, 0])
    return n, _norm(n)


def float64_hits(tri64, o, d, normals=None):
    """Classify one ray against the triangles ``tri64 (F, 3, 3) float64``.

    Returns a :class:`Float64Hits` with ``clear_hit, clear_miss (F,) bool`` (neither: the ray
    passes within ``EDGE_TOL`` of an edge or a vertex, lies in the plane, or the triangle is
    degenerate), ``t (F,)`` the plane crossing (``nan`` where parallel) and ``t_tol (F,)``.
    ``normals`` is ``triangle_normals(tri64)`` when the caller classifies many rays.
    """
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    a = tri64 - o  # (F, 3, 3): vertices relative to the origin
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    # signed volume of (o, o + d, edge j-k) for the edge opposite vertex i
    s0 = _cross(a1, a2) @ d
    s1 = _cross(a2, a0) @ d
    s2 = _cross(a0, a1) @ d
    r0, r1, r2 = _norm(a0), _norm(a1), _norm(a2)
    dn = float(np.sqrt(d @ d))
    scale = np.stack([r1 * r2, r2 * r0, r0 * r1], 1) * dn
    s = np.stack([s0, s1, s2], 1)
    pos = s > EDGE_TOL * scale
    neg = s < -EDGE_TOL * scale
    n, nn = triangle_normals(tri64) if normals is None else normals
    den = n @ d
    grazing = np.abs(den) <= EDGE_TOL * nn * dn  # in (or nearly in) the plane
    clear_hit = (pos.all(1) | neg.all(1)) & ~grazing & (nn > 0)
    clear_miss = pos.any(1) & neg.any(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den != 0, np.einsum("ij,ij->i", n, a0) / den, np.nan)
    t_tol = T_TOL * np.maximum(np.maximum(r0, r1), r2) / dn
    return Float64Hits(clear_hit, clear_miss, t, t_tol)


def _per_ray(x, n):
    return np.broadcast_to(np.asarray(x, np.float64), (n,))


def _check_closest(i, ref, inside, g, t, lo, hi):
    """Closest hit ``(face g, t)`` of ray ``i`` against its float64 classification ``ref``
    (``inside``: the faces whose crossing is clearly in ``[lo, hi]``)."""
    if g >= 0:
        assert lo <= t <= hi, f"ray {i}: t = {t} outside [{lo}, {hi}]"
        assert not ref.clear_miss[g], f"ray {i}: face {g} is returned but the ray clearly misses it"
        if np.isfinite(ref.t[g]):
            assert abs(t - ref.t[g]) <= ref.t_tol[g], (
                f"ray {i}: face {g} at t = {t}, float64 says {ref.t[g]} (tolerance {ref.t_tol[g]})")
        nearer = ref.clear_hit & inside & (ref.t + ref.t_tol < t)
        assert not nearer.any(), (f"ray {i}: face {int(np.flatnonzero(nearer)[0])} is clearly hit at "
                                  f"t = {ref.t[nearer][0]}, nearer than face {g} at {t}")
    else:
        missed = ref.clear_hit & inside
        assert not missed.any(), (f"ray {i}: a miss, but face {int(np.flatnonzero(missed)[0])} is clearly hit "
                                  f"at t = {ref.t[missed][0]}")


def _check_any(i, ref, inside, occluded, lo, hi):
    """Any-hit answer ``occluded`` of ray ``i`` against its float64 classification ``ref``."""
    outside = (ref.t + ref.t_tol < lo) | (ref.t - ref.t_tol > hi)
    if (ref.clear_hit & inside).any():
        assert occluded, f"ray {i}: not occluded, but a face is clearly hit inside the interval"
    elif (ref.clear_miss | outside).all():
        assert not occluded, f"ray {i}: occluded, but every face is clearly missed or outside the interval"


def check_float64(vertices, faces, origins, directions, t_min=0.0, t_max=np.inf, *, hits=None, occluded=None):
    """Assert that closest ``hits`` (with ``t`` and ``face``) and any-hit answers ``occluded (n,)
    bool`` (either may be None) are right by the float64 reference, classifying each ray once.

    Closest hits: the face returned is not clearly missed, its ``t`` is inside ``[t_min, t_max]``
    and within tolerance of the float64 plane crossing, and no face is clearly hit clearly inside
    the interval and clearly nearer (for a miss: none is clearly hit inside it). Any hit: True
    where some face is clearly hit clearly inside the interval, False where every face is clearly
    missed or clearly outside it."""
    tri64 = np.asarray(vertices, np.float64)[np.asarray(faces)]
    normals = triangle_normals(tri64)
    n = len(origins)
    lo, hi = _per_ray(t_min, n), _per_ray(t_max, n)
    for i in range(n):
        ref = float64_hits(tri64, origins[i], directions[i], normals)
        inside = (ref.t - ref.t_tol >= lo[i]) & (ref.t + ref.t_tol <= hi[i])  # clearly in the interval
        if hits is not None:
            _check_closest(i, ref, inside, int(hits.face[i]), float(hits.t[i]), lo[i], hi[i])
        if occluded is not None:
            _check_any(i, ref, inside, bool(occluded[i]), lo[i], hi[i])


def check_hits_float64(hits, vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Assert that closest ``hits`` are right by the float64 reference (``check_float64``)."""
    check_float64(vertices, faces, origins, directions, t_min, t_max, hits=hits)


def check_any_float64(occluded, vertices, faces, origins, directions, t_min=0.0, t_max=np.inf):
    """Assert that any-hit results are right by the float64 reference (``check_float64``)."""
    check_float64(vertices, faces, origins, directions, t_min, t_max, occluded=occluded)


# ---------------------------------------------------------------- other references


def moller_trumbore(vertices, faces, o, d):
    """float64 Moller-Trumbore closest hit of one ray: ``(t, face)``, ``(inf, -1)`` for a miss."""
    tri = vertices[faces].astype(np.float64)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - tri[:, 0]
        u = (s * p).sum(1) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = (q * e2).sum(1) * inv
    ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0)
    if not ok.any():
        return np.inf, -1
    c = np.flatnonzero(ok)
    j = c[np.argmin(t[c])]
    return t[j], int(j)


def sah_reference(bvh, ct=1.0, ci=1.0):
    """SAH cost by an explicit walk from the root, with full (not half) areas, float64."""
    lower = bvh.nodes.lower.astype(np.float64)
    upper = bvh.nodes.upper.astype(np.float64)

    def area(i):
        d = np.maximum(upper[i] - lower[i], 0)
        return 2 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])

    root = area(0)
    total = 0.0
    stack = [0]
    while stack:
        i = stack.pop()
        a = area(i) / root if root > 0 else 1.0
        c = int(bvh.nodes.count[i])
        if c > 0:
            total += ci * a * c
        else:
            total += ct * a
            f = int(bvh.nodes.first[i])
            stack += [f, f + 1]
    return total
