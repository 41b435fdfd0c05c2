"""Ray traversal of a ``W``-wide BVH: closest hit, any hit, and traversal statistics.

Three layers (the stumpy pattern): ``closest_one`` / ``any_one`` trace one ray (serial, callable
from tests), ``closest_batch`` / ``any_batch`` run them over blocks of rays with ``prange`` (one
``closest_worker`` / ``any_worker`` per thread, ``kernels.jit.worker``), and
``traversal/__init__.py`` validates, chunks and reports progress from Python.

Per ray: precomputed inverse direction and watertight shear (``triangle.ray_setup``); a slab
test per child (``slab``) that is conservative against float rounding and treats boxes as closed,
also for rays parallel to a face and lying in its plane; hit children
sorted near to far and pushed far-first, so the nearest is visited first (ordered traversal);
an entry popped farther than the best hit so far is skipped. Any-hit rays visit the farthest
child first (``any_one`` says why). The stack lives in arrays allocated
once per worker and sized from the tree depth, so it cannot overflow.

Ties are broken by face id: among hits at the same ``t`` the smallest face wins. The result is
therefore the same for every builder, layout and thread count, and equal to brute force.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, parallel_kernel
from ..kernels.tasks import new_counter, next_block, workers
from .triangle import ray_setup, watertight

ROBUST = np.float32(2.0 * 3.0 * 2.0**-24 / (1.0 - 3.0 * 2.0**-24))
"""A box's exit distance is widened by ``|exit| * ROBUST`` (``2 gamma(3)``, Ize 2013): entry and
exit are each within ``gamma(3)`` of the exact values, whatever their sign."""
MARGIN = np.float32(2.0**-16)
"""Boxes are culled only when they start beyond ``best_t + |best_t| * MARGIN`` (and, for any hit,
beyond ``t_max`` widened alike): a hit on a box face may be computed an ulp or two nearer than
the box entry, and a near-tie must still be looked at."""
F0 = np.float32(0.0)


@inline
def widen(t, rel):
    """``t`` moved towards +inf by ``|t| * rel``: an upper bound that stays one for negative ``t``
    too (``t * (1 + rel)`` alone would shrink it); infinities stay as they are."""
    return t * (np.float32(1.0) + rel) if t > F0 else t * (np.float32(1.0) - rel)


@inline
def slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_lo, t_hi):
    """Entry and exit distance of the ray in child box ``c`` of ``node``, clipped to ``[t_lo, t_hi]``
    (a miss when entry > exit). Each axis tightens the interval with ``a if a > t0 else t0``, which
    ignores a NaN (a ray lying in the box's face plane: ``0 * inf``), so such a ray is inside the
    slab. The exit is widened by ``2 gamma(3)`` of its magnitude against rounding (Ize 2013)."""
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
    t1 = widen(t1, ROBUST)
    return t0, (t1 if t1 < t_hi else t_hi)


def stack_size(depth: int, width: int) -> int:
    """Stack entries one ray needs in a tree of ``depth`` wide nodes: at most ``W`` per level."""
    return depth * width + 2


@inline
def closest_one(bounds, child, count, tri, ref_face, ox, oy, oz, dx, dy, dz, t_min, t_max,
                st_node, st_cnt, st_t, hit_d, hit_c, hit_n, e0, e1):
    """Closest hit of one ray. Returns ``(t, face, u, v, node_visits, triangle_tests)``;
    ``face = -1`` and ``t = inf`` for a miss. ``st_*`` is the stack (``stack_size`` entries) and
    ``hit_*`` scratch for the children of one node (``W`` entries), allocated by the caller."""
    width = child.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    best_t = t_max
    cull = widen(t_max, MARGIN)
    best_f = -1
    best_u = F0
    best_v = F0
    visits = 0
    tests = 0
    st_node[0] = 0
    st_cnt[0] = 0
    st_t[0] = t_min
    sp = 1
    while sp > 0:
        sp -= 1
        if st_t[sp] > cull:
            continue
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                tests += 1
                # tested against the ray's own interval, not the best hit so far, so that each
                # (ray, triangle) pair gives the same answer whatever the visiting order
                hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                if hit and t <= best_t:
                    f = ref_face[r]
                    if t < best_t or best_f < 0 or f < best_f:
                        best_t = t
                        best_f = f
                        best_u = u
                        best_v = v
                        cull = widen(best_t, MARGIN)
            continue
        node = st_node[sp]
        visits += 1
        nh = 0
        # all the slab tests first, in a loop over contiguous rows that the compiler can vectorise
        for c in range(width):
            e0[c], e1[c] = slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, cull)
        for c in range(width):
            t0 = e0[c]
            if t0 <= e1[c]:
                # insertion into the hit list, sorted by entry distance (near first)
                j = nh
                while j > 0 and hit_d[j - 1] > t0:
                    hit_d[j] = hit_d[j - 1]
                    hit_c[j] = hit_c[j - 1]
                    hit_n[j] = hit_n[j - 1]
                    j -= 1
                hit_d[j] = t0
                hit_c[j] = child[node, c]
                hit_n[j] = count[node, c]
                nh += 1
        # push far to near so that the nearest is popped first
        for j in range(nh - 1, -1, -1):
            st_node[sp] = hit_c[j]
            st_cnt[sp] = hit_n[j]
            st_t[sp] = hit_d[j]
            sp += 1
    if best_f < 0:
        return np.float32(np.inf), -1, F0, F0, visits, tests
    return best_t, best_f, best_u, best_v, visits, tests


@inline
def any_one(bounds, child, count, tri, ox, oy, oz, dx, dy, dz, t_min, t_max, st_node, st_cnt, hit_d, hit_c, hit_n,
            e0, e1):
    """Whether the ray hits any triangle with ``t_min <= t <= t_max``.
    Returns ``(hit, node_visits, triangle_tests)``.

    The children a ray enters are visited far to near: measured on Crytek Sponza, Conference and
    Living Room with bonsais at width 8, the work per ray (node visits + triangle tests) fell from
    9.1 / 5.9 / 7.7 (children in slot order) to 7.3 / 4.9 / 5.7 for primary rays and from 6.5 /
    6.8 / 6.8 to 5.5 / 4.8 / 5.6 for diffuse bounces, and stayed within 2 % for short AO rays;
    near to far was worse than either (rays that start on a surface first search the boxes around
    their origin, which hold no occluder)."""
    width = child.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    visits = 0
    tests = 0
    cull = widen(t_max, MARGIN)
    st_node[0] = 0
    st_cnt[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                tests += 1
                hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                if hit:
                    return True, visits, tests
            continue
        node = st_node[sp]
        visits += 1
        nh = 0
        for c in range(width):
            e0[c], e1[c] = slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, cull)
        for c in range(width):
            t0 = e0[c]
            if t0 <= e1[c]:
                j = nh
                while j > 0 and hit_d[j - 1] > t0:
                    hit_d[j] = hit_d[j - 1]
                    hit_c[j] = hit_c[j - 1]
                    hit_n[j] = hit_n[j - 1]
                    j -= 1
                hit_d[j] = t0
                hit_c[j] = child[node, c]
                hit_n[j] = count[node, c]
                nh += 1
        # push near to far so that the farthest is popped first
        for j in range(nh):
            st_node[sp] = hit_c[j]
            st_cnt[sp] = hit_n[j]
            sp += 1
    return False, visits, tests


@inline
def store_hit(i, t, f, u, v, vis, tst, out_t, out_face, out_u, out_v, out_stats):
    """Ray ``i``'s closest hit into the output arrays, and its work counts where ``out_stats`` has
    rows (``(0, 2)`` skips them)."""
    out_t[i] = t
    out_face[i] = f
    out_u[i] = u
    out_v[i] = v
    if out_stats.shape[0] > 0:
        out_stats[i, 0] = vis
        out_stats[i, 1] = tst


@inline
def store_any(i, h, vis, tst, out_hit, out_stats):
    """Ray ``i``'s any-hit answer and work counts (see ``store_hit``)."""
    out_hit[i] = h
    if out_stats.shape[0] > 0:
        out_stats[i, 0] = vis
        out_stats[i, 1] = tst


@inline
def ray_scratch(n_stack, width):
    """The scratch of ``closest_one`` / ``any_one`` (``any_one`` leaves ``st_t`` unused): the
    traversal stack of ``n_stack`` entries (node, count, entry distance), then per child of a
    ``width``-wide node its entry distance, child and count (the hit children) and the slab
    test's two distances ``e0, e1``."""
    return (np.empty(n_stack, np.int32), np.empty(n_stack, np.int32), np.empty(n_stack, np.float32),
            np.empty(width, np.float32), np.empty(width, np.int32), np.empty(width, np.int32),
            np.empty(width, np.float32), np.empty(width, np.float32))


@batch_kernel
def closest_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, n_stack, block, counter,
                   out_t, out_face, out_u, out_v, out_stats):
    """One worker of ``closest_batch``: blocks of rays taken from ``counter`` until none is left,
    with its own stack and scratch."""
    n = org.shape[0]
    st_node, st_cnt, st_t, hit_d, hit_c, hit_n, e0, e1 = ray_scratch(n_stack, child.shape[1])
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            t, f, u, v, vis, tst = closest_one(bounds, child, count, tri, ref_face,
                                               org[i, 0], org[i, 1], org[i, 2], dirs[i, 0], dirs[i, 1], dirs[i, 2],
                                               t_min[i], t_max[i], st_node, st_cnt, st_t, hit_d, hit_c, hit_n, e0,
                                               e1)
            store_hit(i, t, f, u, v, vis, tst, out_t, out_face, out_u, out_v, out_stats)


@batch_kernel
def any_worker(bounds, child, count, tri, org, dirs, t_min, t_max, n_stack, block, counter, out_hit, out_stats):
    """One worker of ``any_batch`` (see ``closest_worker``)."""
    n = org.shape[0]
    st_node, st_cnt, _, hit_d, hit_c, hit_n, e0, e1 = ray_scratch(n_stack, child.shape[1])
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            h, vis, tst = any_one(bounds, child, count, tri, org[i, 0], org[i, 1], org[i, 2],
                                  dirs[i, 0], dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], st_node, st_cnt,
                                  hit_d, hit_c, hit_n, e0, e1)
            store_any(i, h, vis, tst, out_hit, out_stats)


@parallel_kernel
def closest_batch(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, n_stack, block,
                  out_t, out_face, out_u, out_v, out_stats):
    """Closest hits of every ray, in blocks of ``block`` rays that the ``prange`` workers
    (``closest_worker``) take in turn. ``out_stats`` is ``(n, 2)`` int32 (node visits, triangle
    tests) or ``(0, 2)`` to skip."""
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        closest_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, n_stack, block, counter,
                       out_t, out_face, out_u, out_v, out_stats)


@parallel_kernel
def any_batch(bounds, child, count, tri, org, dirs, t_min, t_max, n_stack, block, out_hit, out_stats):
    """Any-hit of every ray, in blocks of ``block`` rays (see ``closest_batch``)."""
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        any_worker(bounds, child, count, tri, org, dirs, t_min, t_max, n_stack, block, counter, out_hit, out_stats)
