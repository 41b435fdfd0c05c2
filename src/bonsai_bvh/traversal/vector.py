"""SIMD ray traversal of packed wide BVHs (``layouts/packed.py``): closest hit, any hit, statistics.

One ray at a time, its ``W`` child boxes in one vector pass and its leaf triangles four at a time
(``kernels/simd.py``). The answers are those of the scalar tracer (``traversal/wide.py``) bit for
bit: the same float32 operations in the same order, lane by lane, and the same rules.

* **Node test** (``node_test4`` / ``node_test8``): six vector loads (the near and far rows of each
  axis, chosen once per ray from the direction's signs), subtract, multiply, three ``vmax`` into the
  entry and three ``vmin`` into the exit (a NaN from a ray lying in a face plane is ignored, as in
  the scalar slab), the exit widened by ``2 gamma(3)`` of its magnitude, one compare into a bit
  mask, and the entry distances stored for ordering.
* **Prefetch**: the line of a node's child indices and counts is asked for before its boxes are
  tested, so that its load overlaps the test (measured interleaved, bonsais, 2 threads, 512 x 512
  rays of 8 scenes: x0.95-1.22, geometric mean about x1.04; the most on the Dragon, x1.10-1.22,
  and the composite's AO rays, x1.12, whose trees do not fit in the caches).
* **Control flow** (as Embree): no child hit pops the stack; one is visited next without a push;
  two are ordered by one compare; more are sorted by entry distance (insertion into a small
  array). Closest hit visits the nearest next and pushes the rest far to near (popped entries
  farther than the best hit so far are skipped); any hit visits the farthest next.
* **Leaf blocks** (``leaf_closest`` / ``leaf_any``): the watertight test of
  ``traversal/triangle.py`` on four triangles at once (the permuted rows ``kx, ky, kz`` chosen
  once per ray), in two halves: the edge functions (``block_edges``), and only when a lane lies
  within or on its edges the depths, with their division (``block_depth``), as Embree leaves a
  block once no lane is inside. Lanes that need more than float32 (an edge function exactly 0, a
  ``t`` near zero or not finite) are handed to the scalar ``watertight9``, which decides them as
  it always does (``lane_scalar``, called rather than inlined: it is rare). Among hits the
  smallest ``t`` wins, ties to the smallest face id.

``closest_batch`` / ``any_batch`` start one ``closest_worker`` / ``any_worker`` per ``prange``
iteration (``kernels.jit.batch_kernel``), each with its own stack, taking blocks of rays in turn,
as the scalar drivers do; ``traversal/__init__.py`` chooses between them.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_block, workers
from ..kernels.simd import (ctz, eq_mask, ge_mask, gt_mask, le_mask, load4f, load8f, lt_mask, prefetch,
                            splat4f, splat8f, splat_as, store4f, store8f, vabs, vadd, vdiv, vget, vmax, vmin, vmul,
                            vsub)
from .triangle import F0, F1, NEAR_ZERO, pick, ray_setup, watertight9
from .wide import MARGIN, ROBUST, store_any, store_hit, widen

F32_INF = np.float32(np.inf)
UP = np.float32(1.0) + ROBUST
DOWN = np.float32(1.0) - ROBUST


# ---------------------------------------------------------------- node tests
@inline
def node_test8(nodes, base, n0, n1, n2, f0, f1, f2, ox, oy, oz, ix, iy, iz, t_lo, t_hi, dist):
    """Entry/exit of the ray in the 8 child boxes of the record at ``nodes.flat[base:]``; returns
    the bit mask of the children entered (within ``[t_lo, t_hi]``) and stores their entries in
    ``dist[0:8]``. ``n0, n1, n2`` and ``f0, f1, f2`` are the per-ray offsets of the near and far
    rows of each axis (``near_far``), scalars so that they stay in registers."""
    vx, vy, vz = splat8f(ox), splat8f(oy), splat8f(oz)
    wx, wy, wz = splat8f(ix), splat8f(iy), splat8f(iz)
    t0 = vmax(vmul(vsub(load8f(nodes, base + n0), vx), wx), splat8f(t_lo))
    t0 = vmax(vmul(vsub(load8f(nodes, base + n1), vy), wy), t0)
    t0 = vmax(vmul(vsub(load8f(nodes, base + n2), vz), wz), t0)
    t1 = vmin(vmul(vsub(load8f(nodes, base + f0), vx), wx), splat8f(F32_INF))
    t1 = vmin(vmul(vsub(load8f(nodes, base + f1), vy), wy), t1)
    t1 = vmin(vmul(vsub(load8f(nodes, base + f2), vz), wz), t1)
    t1 = vmax(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))  # widened: x UP above 0, x DOWN below
    t1 = vmin(t1, splat8f(t_hi))
    store8f(dist, 0, t0)
    return le_mask(t0, t1)


@inline
def node_test4(nodes, base, n0, n1, n2, f0, f1, f2, ox, oy, oz, ix, iy, iz, t_lo, t_hi, dist):
    """``node_test8`` for 4 children."""
    vx, vy, vz = splat4f(ox), splat4f(oy), splat4f(oz)
    wx, wy, wz = splat4f(ix), splat4f(iy), splat4f(iz)
    t0 = vmax(vmul(vsub(load4f(nodes, base + n0), vx), wx), splat4f(t_lo))
    t0 = vmax(vmul(vsub(load4f(nodes, base + n1), vy), wy), t0)
    t0 = vmax(vmul(vsub(load4f(nodes, base + n2), vz), wz), t0)
    t1 = vmin(vmul(vsub(load4f(nodes, base + f0), vx), wx), splat4f(F32_INF))
    t1 = vmin(vmul(vsub(load4f(nodes, base + f1), vy), wy), t1)
    t1 = vmin(vmul(vsub(load4f(nodes, base + f2), vz), wz), t1)
    t1 = vmax(vmul(t1, splat4f(UP)), vmul(t1, splat4f(DOWN)))  # widened: x UP above 0, x DOWN below
    t1 = vmin(t1, splat4f(t_hi))
    store4f(dist, 0, t0)
    return le_mask(t0, t1)


@inline
def node_test(width, nodes, base, rows, ox, oy, oz, ix, iy, iz, t_lo, t_hi, dist):
    n0, n1, n2, f0, f1, f2 = rows
    if width == 8:
        return node_test8(nodes, base, n0, n1, n2, f0, f1, f2, ox, oy, oz, ix, iy, iz, t_lo, t_hi, dist)
    return node_test4(nodes, base, n0, n1, n2, f0, f1, f2, ox, oy, oz, ix, iy, iz, t_lo, t_hi, dist)


# ---------------------------------------------------------------- leaf blocks
@inline
def edge_functions(akx, aky, akz, bkx, bky, bkz, ckx, cky, ckz, sx, sy, valid):
    """The watertight test's sheared edge functions, one (ray, triangle) pair per lane, from the
    vertices' permuted coordinates relative to the ray's origin and the ray's shear ``sx, sy``
    (vectors of 4 or 8 lanes; a lane may hold another ray, ``packet.leaf_group8``, or another
    triangle, ``block_edges``). Returns ``(u, v, w, zero, inside)``: the edge functions and the
    bit masks (within ``valid``) of the lanes with an edge function exactly 0 and of those
    strictly inside their three edges."""
    a_x = vsub(akx, vmul(sx, akz))
    a_y = vsub(aky, vmul(sy, akz))
    b_x = vsub(bkx, vmul(sx, bkz))
    b_y = vsub(bky, vmul(sy, bkz))
    c_x = vsub(ckx, vmul(sx, ckz))
    c_y = vsub(cky, vmul(sy, ckz))
    u = vsub(vmul(c_x, b_y), vmul(c_y, b_x))
    v = vsub(vmul(a_x, c_y), vmul(a_y, c_x))
    w = vsub(vmul(b_x, a_y), vmul(b_y, a_x))
    z = splat_as(u, F0)
    zero = (eq_mask(u, z) | eq_mask(v, z) | eq_mask(w, z)) & valid
    neg = lt_mask(u, z) | lt_mask(v, z) | lt_mask(w, z)
    pos = gt_mask(u, z) | gt_mask(v, z) | gt_mask(w, z)
    inside = valid & ~zero & ~(neg & pos)
    return u, v, w, zero, inside


@inline
def block_edges(blocks, base, rk, okx, oky, okz, sx, sy, sz, valid):
    """The first half of the vector watertight test of the 4 triangles of the block at
    ``blocks.flat[base:]``: the sheared edge functions (:func:`edge_functions`).

    ``rk`` holds the row offsets of the permuted coordinates ``kx, ky, kz`` of the three vertices
    (9 entries), ``okx, oky, okz`` the origin's permuted coordinates. Returns ``(u, v, w, za, zb,
    zc, zero, inside)``: the edge functions, the vertices' scaled depths, and the bit masks of the
    lanes with an edge function exactly 0 and of those strictly inside their three edges."""
    ox4, oy4, oz4 = splat4f(okx), splat4f(oky), splat4f(okz)
    sz4 = splat4f(sz)
    akx = vsub(load4f(blocks, base + rk[0]), ox4)
    aky = vsub(load4f(blocks, base + rk[1]), oy4)
    akz = vsub(load4f(blocks, base + rk[2]), oz4)
    bkx = vsub(load4f(blocks, base + rk[3]), ox4)
    bky = vsub(load4f(blocks, base + rk[4]), oy4)
    bkz = vsub(load4f(blocks, base + rk[5]), oz4)
    ckx = vsub(load4f(blocks, base + rk[6]), ox4)
    cky = vsub(load4f(blocks, base + rk[7]), oy4)
    ckz = vsub(load4f(blocks, base + rk[8]), oz4)
    u, v, w, zero, inside = edge_functions(akx, aky, akz, bkx, bky, bkz, ckx, cky, ckz, splat4f(sx), splat4f(sy),
                                           valid)
    return u, v, w, vmul(sz4, akz), vmul(sz4, bkz), vmul(sz4, ckz), zero, inside


@inline
def block_depth(u, v, w, za, zb, zc, zero, inside, t_min, t_max):
    """The second half (``block_edges`` or ``edge_functions`` gives its arguments): the hit
    distances, ``t_min`` and ``t_max`` vectors of the lanes' width (each lane's ray's interval).
    Returns ``(hit, special, t, u, v)``: the bit masks of the lanes hit in ``[t_min, t_max]`` and
    of the lanes the scalar test must decide, and the lanes' ``t, u, v`` (meaningful where
    ``hit``)."""
    det = vadd(vadd(u, v), w)
    rcp = vdiv(splat_as(u, F1), det)
    t = vmul(vadd(vadd(vmul(u, za), vmul(v, zb)), vmul(w, zc)), rcp)
    at = vabs(t)
    near = le_mask(at, vmul(splat_as(u, NEAR_ZERO), vadd(vadd(vabs(za), vabs(zb)), vabs(zc))))
    finite = lt_mask(at, splat_as(u, F32_INF))
    special = zero | (inside & (near | ~finite))
    regular = inside & ~special
    ok = regular & ge_mask(t, t_min) & le_mask(t, t_max)
    return ok, special, t, vmul(v, rcp), vmul(w, rcp)


@kernel
def lane_scalar(blocks, blk, lane, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """The scalar watertight test of lane ``lane`` of block ``blk``. A kernel of its own, called,
    not inlined: it runs only for the rare lanes float32 cannot decide, and inlining its 67
    blocks into each tracer cost seconds of compilation each (Numba's IR inliner copies a callee
    block by block, each copy with the callee's whole scope)."""
    return watertight9(blocks[blk, lane], blocks[blk, 4 + lane], blocks[blk, 8 + lane], blocks[blk, 12 + lane],
                       blocks[blk, 16 + lane], blocks[blk, 20 + lane], blocks[blk, 24 + lane], blocks[blk, 28 + lane],
                       blocks[blk, 32 + lane], ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)


# ---------------------------------------------------------------- per ray
@inline
def near_far(width, ix, iy, iz):
    """The offsets of the near and far bound rows of each axis in a node record, from the signs
    of the inverse direction: ``(near x, near y, near z, far x, far y, far z)``."""
    n0 = 0 if ix >= F0 else 3 * width
    n1 = width if iy >= F0 else 4 * width
    n2 = 2 * width if iz >= F0 else 5 * width
    return n0, n1, n2, 3 * width - n0, 5 * width - n1, 7 * width - n2


@inline
def leaf_rows(kx, ky, kz, rk):
    """``rk``: the offsets in a leaf block of the rows of the permuted coordinates ``kx, ky, kz``
    of the three vertices (9 entries, chosen once per ray)."""
    for corner in range(3):
        rk[3 * corner] = (3 * corner + kx) * 4
        rk[3 * corner + 1] = (3 * corner + ky) * 4
        rk[3 * corner + 2] = (3 * corner + kz) * 4


@inline
def closer(t, f, best_t, best_f):
    """Whether hit ``(t, f)`` replaces the best one so far ``(best_t, best_f)`` (``best_f < 0``:
    none yet): the smaller ``t``, and of equal ones the smaller face id, so that the answer does not
    depend on the order in which the triangles are tested (brute force's rule)."""
    return t < best_t or best_f < 0 or (t == best_t and f < best_f)


@inline
def leaf_closest(blocks, first, cnt, rk, ox, oy, oz, okx, oky, okz, kx, ky, kz, sx, sy, sz, t_min, t_max,
                 best_t, best_f, best_u, best_v):
    """The leaf of ``cnt`` triangles from block ``first``: the best hit so far updated."""
    bints = blocks.view(np.int32)
    for blk in range(first, first + (cnt + 3) // 4):
        left = cnt - 4 * (blk - first)
        valid = np.int64(15) if left >= 4 else (np.int64(1) << left) - 1
        u, v, w, za, zb, zc, zero, inside = block_edges(blocks, blk * 40, rk, okx, oky, okz, sx, sy, sz, valid)
        if (zero | inside) == 0:  # no lane within or on its edges: no hit, the depths are not needed
            continue
        # tested against the ray's own interval, not the best hit so far, so that each (ray,
        # triangle) pair gives the same answer whatever the visiting order
        ok, special, t, u, v = block_depth(u, v, w, za, zb, zc, zero, inside, splat4f(t_min), splat4f(t_max))
        while special != 0:
            lane = ctz(special)
            special &= special - 1
            h, ts, us, vs = lane_scalar(blocks, blk, lane, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
            if h:
                f = bints[blk, 36 + lane]
                if closer(ts, f, best_t, best_f):
                    best_t, best_f, best_u, best_v = ts, f, us, vs
        while ok != 0:
            lane = ctz(ok)
            ok &= ok - 1
            ts = vget(t, lane)
            f = bints[blk, 36 + lane]
            if closer(ts, f, best_t, best_f):
                best_t, best_f, best_u, best_v = ts, f, vget(u, lane), vget(v, lane)
    return best_t, best_f, best_u, best_v


@inline
def leaf_any(blocks, first, cnt, rk, ox, oy, oz, okx, oky, okz, kx, ky, kz, sx, sy, sz, t_min, t_max):
    """Whether the leaf of ``cnt`` triangles from block ``first`` has a hit in ``[t_min, t_max]``.
    Returns ``(hit, tests)``: ``tests`` counts the triangles up to the first hit in leaf order, as
    the scalar tracer does (the block tests four at once, the count stays comparable)."""
    for blk in range(first, first + (cnt + 3) // 4):
        left = cnt - 4 * (blk - first)
        valid = np.int64(15) if left >= 4 else (np.int64(1) << left) - 1
        u, v, w, za, zb, zc, zero, inside = block_edges(blocks, blk * 40, rk, okx, oky, okz, sx, sy, sz, valid)
        if (zero | inside) == 0:  # no lane within or on its edges
            continue
        ok, special, t, u, v = block_depth(u, v, w, za, zb, zc, zero, inside, splat4f(t_min), splat4f(t_max))
        lowest = ctz(ok) if ok != 0 else 4
        while special != 0:  # special lanes below the first plain hit, in lane order
            lane = ctz(special)
            special &= special - 1
            if lane > lowest:
                break
            h, ts, us, vs = lane_scalar(blocks, blk, lane, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
            if h:
                lowest = lane
                break
        if lowest < 4:
            return True, 4 * (blk - first) + lowest + 1
    return False, cnt


@inline
def order_children(ints, node, width, mask, dist, hd, hc, hn, hs, slots):
    """The children of ``mask`` sorted near to far by entry distance into ``hd, hc, hn`` (insertion,
    stable in child order) and, if ``slots`` (a constant: the packet tracer's), their slots
    ``node * 8 + c`` into ``hs``; returns how many."""
    nh = 0
    while mask != 0:
        c = ctz(mask)
        mask &= mask - 1
        t0 = dist[c]
        j = nh
        while j > 0 and hd[j - 1] > t0:
            hd[j] = hd[j - 1]
            hc[j] = hc[j - 1]
            hn[j] = hn[j - 1]
            if slots:
                hs[j] = hs[j - 1]
            j -= 1
        hd[j] = t0
        hc[j] = ints[node, 6 * width + c]
        hn[j] = ints[node, 7 * width + c]
        if slots:
            hs[j] = node * 8 + c
        nh += 1
    return nh


@inline
def closest_one(nodes, blocks, width, ox, oy, oz, dx, dy, dz, t_min, t_max, st_node, st_cnt, st_t, dist,
                hd, hc, hn, hs, rk):
    """Closest hit of one ray: ``(t, face, u, v, node_visits, triangle_tests)``; ``face = -1`` and
    ``t = inf`` for a miss. ``st_*`` is the stack (``stack_size`` entries), ``dist, hd, hc, hn``
    scratch of ``W`` entries and ``rk`` 9 int64 entries."""
    stride = 8 * width  # the record of a node: (N, 8 W) float32
    ints = nodes.view(np.int32)
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    leaf_rows(kx, ky, kz, rk)
    rows = near_far(width, ix, iy, iz)
    okx = pick(ox, oy, oz, kx)
    oky = pick(ox, oy, oz, ky)
    okz = pick(ox, oy, oz, kz)
    best_t = t_max
    cull = widen(t_max, MARGIN)
    best_f = -1
    best_u = F0
    best_v = F0
    visits = 0
    tests = 0
    cur = 0  # the root
    cnt = 0
    sp = 0
    if t_min > cull:  # an empty interval (the scalar tracer culls the root entry)
        return F32_INF, -1, F0, F0, 0, 0
    while True:
        if cnt == 0:  # an inner node: test its children
            visits += 1
            prefetch(nodes, cur * stride + 6 * width)  # the children's line, read after the test
            mask = node_test(width, nodes, cur * stride, rows, ox, oy, oz, ix, iy, iz, t_min, cull, dist)
            if mask != 0:
                node = cur
                k = ctz(mask)
                rest = mask & (mask - 1)
                if rest == 0:  # one child: visit it without a push
                    cur = ints[node, 6 * width + k]
                    cnt = ints[node, 7 * width + k]
                    continue
                k2 = ctz(rest)
                if rest & (rest - 1) == 0:  # two: one compare, the nearer next, the farther pushed
                    if dist[k2] < dist[k]:
                        k, k2 = k2, k
                    st_node[sp] = ints[node, 6 * width + k2]
                    st_cnt[sp] = ints[node, 7 * width + k2]
                    st_t[sp] = dist[k2]
                    sp += 1
                    cur = ints[node, 6 * width + k]
                    cnt = ints[node, 7 * width + k]
                    continue
                nh = order_children(ints, node, width, mask, dist, hd, hc, hn, hs, False)
                for j in range(nh - 1, 0, -1):  # far to near, the nearest visited next
                    st_node[sp] = hc[j]
                    st_cnt[sp] = hn[j]
                    st_t[sp] = hd[j]
                    sp += 1
                cur = hc[0]
                cnt = hn[0]
                continue
        else:  # a leaf: its blocks of 4 triangles
            tests += cnt
            best_t, best_f, best_u, best_v = leaf_closest(blocks, cur, cnt, rk, ox, oy, oz, okx, oky, okz, kx, ky,
                                                          kz, sx, sy, sz, t_min, t_max, best_t, best_f, best_u,
                                                          best_v)
            if best_f >= 0:
                cull = widen(best_t, MARGIN)
        # pop the next entry that can still hold a hit as near as the best so far
        found = False
        while sp > 0:
            sp -= 1
            if st_t[sp] <= cull:
                found = True
                break
        if not found:
            break
        cur = st_node[sp]
        cnt = st_cnt[sp]
    if best_f < 0:
        return F32_INF, -1, F0, F0, visits, tests
    return best_t, best_f, best_u, best_v, visits, tests


@inline
def any_one(nodes, blocks, width, ox, oy, oz, dx, dy, dz, t_min, t_max, st_node, st_cnt, dist, hd, hc, hn, hs, rk):
    """Whether the ray hits any triangle with ``t_min <= t <= t_max``: ``(hit, node_visits,
    triangle_tests)``. Children are visited far to near, as in the scalar tracer (any hit ends the
    search; see ``traversal/wide.py`` for why far first)."""
    stride = 8 * width  # the record of a node: (N, 8 W) float32
    ints = nodes.view(np.int32)
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    leaf_rows(kx, ky, kz, rk)
    rows = near_far(width, ix, iy, iz)
    okx = pick(ox, oy, oz, kx)
    oky = pick(ox, oy, oz, ky)
    okz = pick(ox, oy, oz, kz)
    cull = widen(t_max, MARGIN)
    visits = 0
    tests = 0
    cur = 0
    cnt = 0
    sp = 0
    while True:
        if cnt == 0:
            visits += 1
            prefetch(nodes, cur * stride + 6 * width)  # the children's line, read after the test
            mask = node_test(width, nodes, cur * stride, rows, ox, oy, oz, ix, iy, iz, t_min, cull, dist)
            if mask != 0:
                node = cur
                k = ctz(mask)
                rest = mask & (mask - 1)
                if rest == 0:  # one child: visit it without a push
                    cur = ints[node, 6 * width + k]
                    cnt = ints[node, 7 * width + k]
                    continue
                k2 = ctz(rest)
                if rest & (rest - 1) == 0:  # two: the farther next, the nearer pushed
                    if dist[k2] < dist[k]:
                        k, k2 = k2, k
                    st_node[sp] = ints[node, 6 * width + k]
                    st_cnt[sp] = ints[node, 7 * width + k]
                    sp += 1
                    cur = ints[node, 6 * width + k2]
                    cnt = ints[node, 7 * width + k2]
                    continue
                nh = order_children(ints, node, width, mask, dist, hd, hc, hn, hs, False)
                for j in range(nh - 1):  # near to far, the farthest visited next
                    st_node[sp] = hc[j]
                    st_cnt[sp] = hn[j]
                    sp += 1
                cur = hc[nh - 1]
                cnt = hn[nh - 1]
                continue
        else:
            hit, k = leaf_any(blocks, cur, cnt, rk, ox, oy, oz, okx, oky, okz, kx, ky, kz, sx, sy, sz, t_min, t_max)
            tests += k
            if hit:
                return True, visits, tests
        if sp == 0:
            break
        sp -= 1
        cur = st_node[sp]
        cnt = st_cnt[sp]
    return False, visits, tests


@inline
def ray_scratch(n_stack):
    """The per-worker scratch of ``closest_one`` / ``any_one`` (``any_one`` leaves ``st_t`` unused):
    the traversal stack of ``n_stack`` entries (node, count, entry distance), a node's 8 entry
    distances, the sorted hit children (distance, child, count, slot) and the triangle rows ``rk``."""
    return (np.empty(n_stack, np.int32), np.empty(n_stack, np.int32), np.empty(n_stack, np.float32),
            np.empty(8, np.float32), np.empty(8, np.float32), np.empty(8, np.int32), np.empty(8, np.int32),
            np.empty(8, np.int32), np.empty(9, np.int64))


# The drivers call their worker with the width as a literal, so that each width is compiled on its
# own (and only the widths traced are): the record stride, row offsets and the node test's branch
# fold into constants, and the loop keeps more of its values in registers (AO rays, bonsais,
# 8-wide, one thread: 3 % more rays/s on White Room and Crytek Sponza). The per-ray function is
# inlined straight into the worker's loop: each level of IR inlining copies the inlined code again.
@batch_kernel
def closest_worker(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face, out_u,
                   out_v, out_stats):
    """One worker of ``closest_batch``: blocks of rays taken from ``counter`` until none is left."""
    n = org.shape[0]
    st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = ray_scratch(n_stack)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            t, f, u, v, vis, tst = closest_one(nodes, blocks, width, org[i, 0], org[i, 1], org[i, 2], dirs[i, 0],
                                               dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], st_node, st_cnt, st_t,
                                               dist, hd, hc, hn, hs, rk)
            store_hit(i, t, f, u, v, vis, tst, out_t, out_face, out_u, out_v, out_stats)


@batch_kernel
def any_worker(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, counter, out_hit, out_stats):
    """One worker of ``any_batch`` (see ``closest_worker``)."""
    n = org.shape[0]
    st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = ray_scratch(n_stack)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            h, vis, tst = any_one(nodes, blocks, width, org[i, 0], org[i, 1], org[i, 2], dirs[i, 0], dirs[i, 1],
                                  dirs[i, 2], t_min[i], t_max[i], st_node, st_cnt, dist, hd, hc, hn, hs, rk)
            store_any(i, h, vis, tst, out_hit, out_stats)


@parallel_kernel
def closest_batch(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, out_t, out_face, out_u, out_v,
                  out_stats):
    """Closest hits of every ray, in blocks of ``block`` rays that the ``prange`` workers
    (``closest_worker``) take in turn. ``out_stats`` is ``(n, 2)`` int32 (node visits, triangle
    tests) or ``(0, 2)`` to skip."""
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        if width == 8:
            closest_worker(nodes, blocks, 8, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face, out_u,
                           out_v, out_stats)
        else:
            closest_worker(nodes, blocks, 4, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face, out_u,
                           out_v, out_stats)


@parallel_kernel
def any_batch(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, out_hit, out_stats):
    """Any-hit of every ray, in blocks of ``block`` rays (see ``closest_batch``)."""
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        if width == 8:
            any_worker(nodes, blocks, 8, org, dirs, t_min, t_max, n_stack, block, counter, out_hit, out_stats)
        else:
            any_worker(nodes, blocks, 4, org, dirs, t_min, t_max, n_stack, block, counter, out_hit, out_stats)
