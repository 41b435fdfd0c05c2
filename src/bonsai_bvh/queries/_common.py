"""What the query modules share: point validation, chunking, the bottom-up node order, the slab
test, and the half-open ("each crossing once") ray-triangle test.

The half-open test is the watertight test of ``traversal/triangle.py`` (Woop, Benthin, Wald 2013)
with a tie rule for the edge functions that come out exactly zero: the ray is moved, in the
sheared 2D frame of the watertight test, by an infinitesimal ``(eps, eps**2)`` (simulation of
simplicity, Edelsbrunner & Muecke 1990). An edge function ``E`` that is exactly 0 then takes the
sign of its derivative along that motion, which is a float32 difference of two sheared vertex
coordinates (exactly signed, and exactly negated in the triangle on the other side of the edge).
So a ray through a shared edge or vertex of a consistently oriented mesh is reported by exactly
one of the faces around it where the surface is crossed, and by none or two where it only
touches (a silhouette edge): crossings counted this way have the right parity on closed meshes.
It depends on the vertex coordinates only, not on indices: unwelded copies of a vertex behave
like one vertex.
"""

from __future__ import annotations

import numpy as np

from .. import _validate
from ..kernels.jit import inline, kernel
from ..traversal.triangle import watertight

CHUNK = 1 << 16
"""Rays or points per kernel call (Ctrl-C and progress between calls)."""
BLOCK = 32
"""Rays or points per ``prange`` iteration."""

F0 = np.float32(0.0)
F1 = np.float32(1.0)
ROBUST = np.float32(1.0 + 2.0 * 3.0 * 2.0**-24 / (1.0 - 3.0 * 2.0**-24))
"""Widening of a slab exit against rounding (Ize 2013), as in ``traversal/wide.py``."""


def chunks(n: int, size: int = CHUNK):
    """``(begin, end)`` of consecutive chunks of ``range(n)``."""
    for b in range(0, n, size):
        yield b, min(n, b + size)


def as_points(points, name: str = "points") -> np.ndarray:
    """Return query points as a C-contiguous ``(n, 3)`` float64 array (a single ``(3,)`` point is
    one row). Raises ``TypeError`` for non-numeric input and ``ValueError`` for a wrong shape or a
    non-finite value, naming ``name`` and what was received."""
    arr = _validate._as_real_array(points, name)
    if arr.shape == (3,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3) or (3,), got {arr.shape}")
    out = _validate.c_array(arr, np.float64)
    if not np.isfinite(out).all():
        bad = int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])
        raise ValueError(f"{name} must be finite, got {arr[bad].tolist()} at row {bad}")
    return out


def check_bool(value, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_nonneg(value, name: str, allow_inf: bool = True) -> float:
    """A real ``>= 0`` (``inf`` allowed when ``allow_inf``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if np.isnan(v) or v < 0 or (np.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be >= 0{' (inf allowed)' if allow_inf else ' and finite'}, got {value!r}")
    return v


# ---------------------------------------------------------------------------------------- tree order
@kernel
def _post_order(first, count):
    """Post-order of the binary nodes (children before parents; each subtree a contiguous run
    ending at its root), every node's depth (root 0) and subtree size."""
    n = first.shape[0]
    post = np.empty(n, np.int32)
    depth = np.zeros(n, np.int32)
    size = np.ones(n, np.int32)
    stack = np.empty(n + 1, np.int64)
    opened = np.zeros(n, np.bool_)
    stack[0] = 0
    sp = 1
    k = 0
    while sp > 0:
        i = stack[sp - 1]
        if count[i] == 0 and not opened[i]:
            opened[i] = True
            c = first[i]
            depth[c] = depth[i] + 1
            depth[c + 1] = depth[i] + 1
            stack[sp] = c + 1
            stack[sp + 1] = c
            sp += 2
            continue
        sp -= 1
        if count[i] == 0:
            size[i] = 1 + size[first[i]] + size[first[i] + 1]
        post[k] = i
        k += 1
    return post, depth, size


class TreeSchedule:
    """How to visit a binary tree bottom-up in parallel with one fork: the subtrees rooted at the
    first depth that has at least ``MIN_SUBTREES`` nodes are processed in a ``prange`` (each a
    contiguous run of the post-order), then the few nodes above them serially, in post-order.

    Attributes
    ----------
    post : (N,) int32
        Post-order of the nodes.
    sub_start, sub_end : (K,) int64
        Each subtree's run ``post[sub_start[k]:sub_end[k]]``.
    top : (T,) int32
        The nodes above the subtrees, children before parents.
    """

    MIN_SUBTREES = 256

    def __init__(self, nodes):
        post, depth, size = _post_order(nodes.first, nodes.count)
        counts = np.bincount(depth)
        deep = np.flatnonzero(counts >= self.MIN_SUBTREES)
        cut = int(deep[0]) if deep.size else int(depth.max()) + 1
        pos = np.empty(len(post), np.int64)
        pos[post] = np.arange(len(post))
        roots = np.flatnonzero(depth == cut)
        end = pos[roots] + 1
        order = np.argsort(end)
        self.sub_end = np.ascontiguousarray(end[order])
        self.sub_start = np.ascontiguousarray(self.sub_end - size[roots][order])
        self.post = post
        self.top = np.ascontiguousarray(post[depth[post] < cut])


def owner_references(prim_ids: np.ndarray, n_faces: int) -> np.ndarray:
    """``(R,) bool``: the first reference (in leaf order) of each face. Queries that must count a
    face once (winding numbers) use only these when a builder split faces into several references."""
    own = np.zeros(prim_ids.shape[0], np.bool_)
    if prim_ids.shape[0] == n_faces:
        own[:] = True
        return own
    _, first = np.unique(prim_ids, return_index=True)
    own[first] = True
    return own


# ---------------------------------------------------------------------------------------- ray tests
@inline
def slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_lo, t_hi):
    """Entry and exit of the ray in child box ``c`` of wide ``node`` (``bounds (N, 6, W)``),
    clipped to ``[t_lo, t_hi]``; closed boxes, NaN-safe (a ray in a face plane is inside)."""
    t0 = t_lo
    t1 = np.float32(np.inf)
    a = (bounds[node, nx, c] - ox) * ix
    t0 = a if a > t0 else t0
    a = (bounds[node, ny, c] - oy) * iy
    t0 = a if a > t0 else t0
    a = (bounds[node, nz, c] - oz) * iz
    t0 = a if a > t0 else t0
    a = (bounds[node, fx, c] - ox) * ix
    t1 = a if a < t1 else t1
    a = (bounds[node, fy, c] - oy) * iy
    t1 = a if a < t1 else t1
    a = (bounds[node, fz, c] - oz) * iz
    t1 = a if a < t1 else t1
    t1 = t1 * ROBUST
    return t0, (t1 if t1 < t_hi else t_hi)


@inline
def _tie_sign(e, d1, d2):
    """Sign of an edge function ``e``; when it is 0, of its derivative ``d1 eps + d2 eps**2``."""
    if e > F0:
        return 1
    if e < F0:
        return -1
    if d1 > F0:
        return 1
    if d1 < F0:
        return -1
    if d2 > F0:
        return 1
    if d2 < F0:
        return -1
    return 0


@inline
def half_open(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """The watertight test of triangle row ``r`` of ``tri`` ((R, 9) float32) with the tie rule of
    the module docstring. Returns ``(hit, t, u, v)`` of ``triangle.watertight`` where the ray
    passes through the triangle's interior, and where it passes exactly through an edge or a
    vertex, a hit only when the tie rule gives the triangle that edge or vertex."""
    hit, t, bu, bv = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
    if not hit:
        return hit, t, bu, bv
    # the edge functions again (exactly signed: float32, and float64 where one is 0)
    ax = tri[r, 0] - ox
    ay = tri[r, 1] - oy
    az = tri[r, 2] - oz
    bx = tri[r, 3] - ox
    by = tri[r, 4] - oy
    bz = tri[r, 5] - oz
    cx = tri[r, 6] - ox
    cy = tri[r, 7] - oy
    cz = tri[r, 8] - oz
    akz = ax if kz == 0 else (ay if kz == 1 else az)
    bkz = bx if kz == 0 else (by if kz == 1 else bz)
    ckz = cx if kz == 0 else (cy if kz == 1 else cz)
    a_x = (ax if kx == 0 else (ay if kx == 1 else az)) - sx * akz
    a_y = (ax if ky == 0 else (ay if ky == 1 else az)) - sy * akz
    b_x = (bx if kx == 0 else (by if kx == 1 else bz)) - sx * bkz
    b_y = (bx if ky == 0 else (by if ky == 1 else bz)) - sy * bkz
    c_x = (cx if kx == 0 else (cy if kx == 1 else cz)) - sx * ckz
    c_y = (cx if ky == 0 else (cy if ky == 1 else cz)) - sy * ckz
    u = c_x * b_y - c_y * b_x
    v = a_x * c_y - a_y * c_x
    w = b_x * a_y - b_y * a_x
    if u == F0 or v == F0 or w == F0:
        u = np.float32(np.float64(c_x) * np.float64(b_y) - np.float64(c_y) * np.float64(b_x))
        v = np.float32(np.float64(a_x) * np.float64(c_y) - np.float64(a_y) * np.float64(c_x))
        w = np.float32(np.float64(b_x) * np.float64(a_y) - np.float64(b_y) * np.float64(a_x))
    if u != F0 and v != F0 and w != F0:
        return hit, t, bu, bv
    su = _tie_sign(u, c_y - b_y, b_x - c_x)
    sv = _tie_sign(v, a_y - c_y, c_x - a_x)
    sw = _tie_sign(w, b_y - a_y, a_x - b_x)
    if su == 0 or su != sv or su != sw:
        return False, F0, F0, F0
    return hit, t, bu, bv
