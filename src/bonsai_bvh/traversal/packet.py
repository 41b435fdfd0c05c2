"""Packet traversal of packed wide BVHs for coherent rays (a camera's primary rays): closest hit.

Up to ``PACKET`` rays are traced together when they are coherent (:func:`coherent`: every
direction component of one sign across the packet, none zero, and their spread small). Rays laid
out as an image's rows (:func:`row_width` finds the row length, as a camera gives them:
``rays.Camera.rays``; :func:`image_layout` also when the rays start inside a row) go in tiles of
``TILE_W x TILE_H`` pixels, one row of the tile per group of 8 lanes; other rays, and those after the last full band of ``TILE_H`` rows, in runs of ``RUN``
consecutive rays (:func:`packet_count`, :func:`packet_lanes`). A tile's rays share more boxes than
a row's: with tiles of 8 x 4, packet entries 418K -> 352K on Crytek Sponza's 4 views of 512 x 512
pixels. Time of tiles of 8 x 8 against runs of 32 (bonsais, 2 threads, alternated rounds, same
hits): x0.86 on Crytek Sponza, x0.91 on the Dragon, x0.80 on the Bunny and x0.88 on White Room
(``RUN`` and ``PACKET`` say what else was tried).

The packet descends the tree as one: a node's ``W`` children are tested against the packet's
*interval bounds* (origins in ``[o_min, o_max]``, inverse directions in ``[i_min, i_max]`` per
axis) in one vector pass, the entry of a child being the smallest product over the interval
corners and the exit the largest. Rounding is monotone, so these bounds enclose the entry and
exit every ray of the packet computes for itself in the single-ray tracer: a child that any ray
enters is entered by the packet, and culling is conservative. Each entry's box is then tested by
the rays themselves, eight at a time in the lanes of one vector (the single-ray slab formula,
lane by lane), but only by the rays that entered its parent's box: a ray outside a box is outside
every box within it, as the single-ray tracer reaches a child only through its parent (the
stack keeps each entry's parent's rays as a bit mask). Each ray keeps its own interval and best
hit; the packet culls an entry only when it lies beyond every ray's best hit.

At a leaf, the rays that entered it test its triangles. A group of 8 rays that share one
permutation of the watertight test (dominant axis ``kz`` and ``kx, ky``) tests one triangle at a
time with the rays in the lanes (:func:`leaf_group8`): each lane performs, operation for
operation, what the single-ray block test performs for that ray in that triangle's lane, and
hands the same lanes to the same float64 test; a group of mixed permutations, or one with too
few active rays for the leaf's triangles (``2 cnt > 3 active blocks``), tests ray by ray with
``vector.leaf_closest``. The hits are therefore those of the single-ray tracer, bit for bit.

A packet whose rays change direction signs (the image's middle column or row) is traced as its
two sides (:func:`sign_split`: the rays with its first ray's signs, and the rest) when they are
coherent and have at least ``MIN_RUN`` rays (for runs of 32: Crytek Sponza x1.03, Conference
x1.06). ``closest_packet`` decides coherence as it sets its rays up, from the same numbers. An
incoherent packet is traced ray by ray (``vector.closest_one``), and so are the ``RETRY``
packets after one that did not pay (its boxes entered by fewer than ``MIN_SHARED`` of its rays on
average), so the choice is automatic and per packet once ``intersect(..., packets=True)`` asks for
packets (or ``"auto"`` chooses them). Measured (bonsais, width 8, 2 threads, the 4 views of 512 x 512 primary rays of
``bench.suite.make_rays``, alternated rounds, packets / single rays of the same tree): with the
group leaf test and the parent's rays, against the per-ray leaves before, Crytek Sponza 1.07 ->
1.40-1.53, Conference 0.89 -> 1.02-1.24, Breakfast Room 0.75 -> 0.99-1.05, White Room 0.91 ->
1.00-1.20, the Bunny 0.82 -> 0.87-0.97 and the Dragon 0.83 -> 0.84-0.93 (each ray of a row of pixels takes its
own path through fine geometry: 1.7 rays per packet entry on the Dragon, 25 on Crytek Sponza).
Before the group test, on Breakfast Room, 59 % of a packet's time went to its leaves (22 rays
per leaf, in 3 groups, 3.5 triangles). Tracing a packet's last few rays on their own from the
node where they are left (Embree's hybrid switch, at 4 or 8 rays) was slower on all four scenes
tried; packets of 16 or 64 rays, ``MIN_SHARED`` 2 or 4 and ``RETRY`` 2 were no faster than 32,
8 and 8, and a packet that gives up after 8, 16 or 32 entries that did not pay (its rays then
traced one by one from the start) gained nothing (all of these with runs of 32, before the tiles).
``BVH.intersect(..., packets="auto")``, the default, uses packets when :func:`coherent_share` of
the rays is at least one half. With runs of 32 they lost to single rays on fine geometry seen
whole (the Bunny, the Dragon: 0.84-0.97) and on White Room; with tiles of 8 x 8, in the
benchmark run of c68f210, they were 0.92 (Breakfast Room, White Room) to 1.62 times the single
rays' speed (the Bunny 1.03, the Dragon 1.03; 1.00 to 1.69 in the run of dd0a1cc).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..kernels.simd import (ctz, le_mask, load8f, load_splat8f, popcount, splat8f, store8f, vget, vmax, vmin, vmul,
                            vselect, vsub)
from .triangle import F0, pick, ray_setup
from . import vector
from .vector import (DOWN, F32_INF, UP, block_depth, closer, closest_one, edge_functions, lane_scalar, leaf_closest,
                     leaf_rows, near_far, order_children, ray_scratch)
from .wide import MARGIN, store_hit, widen

PACKET = 64
"""Lanes of a packet (a multiple of 8, at most 64: lane masks are int64): a tile of an image's
rays has ``PACKET`` rays."""
RUN = 32
"""Rays of a packet that is not a tile: a run of consecutive rays (at most ``PACKET``). For
rays in row order, runs of 32 were faster than of 16 or 64 (Crytek Sponza 1.41 of embreex's
rays/s against 1.20 and 1.18); for tiles, 8 x 8 pixels were faster than 8 x 4 (2 threads, same
hits, time x0.86 Crytek Sponza, x0.91 Conference, x0.92 White Room, x0.90 the Bunny, x0.93
Sibenik, x0.95 Breakfast Room, x0.98 the Dragon) and 8 x 2 slower (x1.14-1.19)."""
MIN_SHARED = 8
"""A packet whose boxes were entered by fewer than this many of its rays on average (fine geometry
seen from afar: each ray of a row of pixels takes its own path) is slower than its rays traced one
by one; the next ``RETRY`` packets are then traced ray by ray (their neighbours in the image are
likely the same) before the next packet is tried."""
RETRY = 8
MIN_RUN = 8
"""A run of coherent rays shorter than this (one side of a sign change) is traced ray by ray."""
SPREAD = np.float32(0.12)
"""A packet is coherent when, per axis, its unit directions differ by at most this much (about
7 degrees): wider packets enter too many boxes that few of their rays need."""
TILE_W = 8
"""Columns of a tile of an image's rays (:func:`row_width`): one group of 8 lanes per row."""
TILE_H = PACKET // TILE_W
"""Rows of a tile: a packet is a tile of ``TILE_W x TILE_H`` pixels."""
JUMP = 4.0
"""A step between two consecutive rays' directions more than this many times the steps beside it
is a change of row (:func:`row_width`)."""
N_CHECKS = 16
"""Rows at whose start :func:`row_width` confirms the row length."""
MAX_ROW = 1 << 16
"""The longest row :func:`row_width` looks for."""
LANES = 64
"""Lanes of each row of the packet's SoA scratch (``PACKET`` rounded up to a multiple of 8 fits)."""
R_TMIN, R_CULL, R_OKX, R_SX, R_TMAX = 6, 7, 8, 11, 14
"""Rows of the packet's SoA scratch: origin x, y, z (0-2), inverse direction (3-5), ``t_min`` (6),
the cull distance (7: the widened best hit, or the widened ``t_max``), the origin's permuted
coordinates ``kx, ky, kz`` (8-10), the shear ``sx, sy, sz`` (11-13) and ``t_max`` (14)."""
N_ROWS = 15


@inline
def run_lanes(b, e, lr):
    """Lanes ``0 .. e - b - 1`` of ``lr`` (lane -> ray) hold rays ``b .. e - 1`` (at most ``PACKET``),
    the others -1; returns the bit mask of those lanes."""
    for j in range(PACKET):
        lr[j] = b + j if j < e - b else -1
    return _low_bits(e - b)


@inline
def _low_bits(k):
    """The mask of lanes ``0 .. k - 1`` (``k <= 64``)."""
    return (np.int64(1) << k) - 1 if k < 64 else np.int64(-1)


@inline
def _unit(x, y, z):
    """The unit direction of ``(x, y, z)`` (one square root, one division)."""
    r = np.float32(1.0) / np.sqrt(x * x + y * y + z * z)
    return x * r, y * r, z * r


TINY = np.float32(1e-18)
"""A packet's unit directions are larger than this in every component, so that every inverse is
finite and of moderate size for the interval bounds."""


@inline
def _unit_ok(ux, uy, uz):
    """Every component of a unit direction above ``TINY`` in magnitude (NaN fails)."""
    return abs(ux) > TINY and abs(uy) > TINY and abs(uz) > TINY


@inline
def _axis_ok(lo, hi):
    """The unit components ``[lo, hi]`` of a packet's rays on one axis: of one strict sign, and
    spread by at most ``SPREAD``."""
    return (lo > F0 or hi < F0) and hi - lo <= SPREAD


@inline
def coherent(dirs, lr, sel):
    """Whether the rays of the lanes in ``sel`` (ray ``lr[j]`` in lane ``j``) may be traced as a
    packet: each direction component has one strict sign over them (no zero, so every inverse is
    finite and of one sign) and their unit directions (:func:`_unit`) exceed ``TINY`` in every
    component and spread by at most ``SPREAD`` per axis. ``closest_packet`` decides the same from
    the same numbers as it sets its rays up (:func:`_unit_ok`, :func:`_axis_ok`)."""
    lo0 = lo1 = lo2 = np.float32(np.inf)
    hi0 = hi1 = hi2 = np.float32(-np.inf)
    m = sel
    while m != 0:
        i = lr[ctz(m)]
        m &= m - 1
        ux, uy, uz = _unit(dirs[i, 0], dirs[i, 1], dirs[i, 2])
        if not _unit_ok(ux, uy, uz):
            return False
        lo0, hi0 = min(lo0, ux), max(hi0, ux)
        lo1, hi1 = min(lo1, uy), max(hi1, uy)
        lo2, hi2 = min(lo2, uz), max(hi2, uz)
    return _axis_ok(lo0, hi0) and _axis_ok(lo1, hi1) and _axis_ok(lo2, hi2)


@kernel
def coherent_share(dirs, n_samples):
    """The share of at most ``n_samples`` runs of ``RUN`` consecutive rays, evenly spaced over
    ``dirs`` (all of them when there are fewer runs), that are :func:`coherent`: what
    ``packets="auto"`` decides on; 0 for no rays."""
    n = dirs.shape[0]
    n_runs = (n + RUN - 1) // RUN
    k = max(1, n_samples)
    step = max(1, (n_runs + k - 1) // k)
    lr = np.empty(PACKET, np.int64)
    hits = 0
    tried = 0
    for r in range(0, n_runs, step):
        b = r * RUN
        tried += 1
        if coherent(dirs, lr, run_lanes(b, min(n, b + RUN), lr)):
            hits += 1
    return hits / max(1, tried)


@inline
def _step(dirs, i):
    """How far ray ``i + 1``'s direction is from ray ``i``'s (L1, float64)."""
    s = 0.0
    for a in range(3):
        s += abs(np.float64(dirs[i + 1, a]) - np.float64(dirs[i, a]))
    return s


@inline
def _row_break(dirs, i):
    """Whether the step from ray ``i`` to ``i + 1`` is a jump: more than ``JUMP`` times the steps
    on either side of it (``1 <= i <= n - 3``)."""
    return _step(dirs, i) > JUMP * max(_step(dirs, i - 1), _step(dirs, i + 1))


@inline
def _first_break(dirs):
    """The ray just after the first jump of the directions (:func:`_row_break`) within the first
    ``MAX_ROW`` rays: the first row's length, or where a slice that starts inside a row reaches
    the next row; 0 when there is none."""
    for i in range(1, min(dirs.shape[0] - 2, MAX_ROW)):
        if _step(dirs, i - 1) > 0.0 and _row_break(dirs, i):
            return i + 1
    return 0


@inline
def _rows_of(dirs, w):
    """``w`` when the rays are rows of ``w`` (at least ``TILE_W`` rays, ``TILE_H`` rows or more, a
    row starting at each of ``N_CHECKS`` spread rows), else 0."""
    n = dirs.shape[0]
    if w < TILE_W or n < TILE_H * w:
        return 0
    rows = n // w
    for k in range(1, N_CHECKS + 1):
        r = max(1, k * (rows - 1) // N_CHECKS)
        if r * w + 1 >= n - 1 or not _row_break(dirs, r * w - 1):
            return 0
    return w


@kernel
def row_width(dirs):
    """The row length ``W`` of rays laid out as an image in row-major order (a camera's rays,
    ``rays.Camera.rays``), or 0 when they do not look like one. ``W`` is where the directions
    first jump (:func:`_row_break`: the step from one row's last pixel to the next row's first is
    about ``W`` pixels long), confirmed at the first pixel of ``N_CHECKS`` rows spread over the
    rays; at least ``TILE_W``, at most ``MAX_ROW`` and with ``TILE_H`` rows or more. Only the
    tracing's speed depends on it (tiles of ``TILE_W x TILE_H`` pixels make packets), never its
    results."""
    return _rows_of(dirs, _first_break(dirs))


@kernel
def image_layout(dirs):
    """``(start, W)``: rays ``[start, n)`` laid out as an image's rows of ``W`` rays
    (:func:`row_width`), the rays before ``start`` the end of a row cut off; ``(0, 0)`` when the
    rays do not look like an image. ``start`` is 0 when the rays start at a row, as a whole
    camera's do; a slice of a camera's rays that starts inside a row (a Dask chunk of
    ``dask.intersect`` whose first ray is not at a row's start, a caller's own slicing) has its
    first row cut: ``start`` is where the directions first jump (:func:`_first_break`), at most
    ``MAX_ROW`` rays in, and the rows are confirmed from there on. Only the tracing's speed
    depends on it, never its results."""
    s = _first_break(dirs)
    if _rows_of(dirs, s) > 0:
        return 0, s
    if s == 0:
        return 0, 0
    w = _rows_of(dirs[s:], _first_break(dirs[s:]))
    return (s, w) if w > 0 else (0, 0)


@inline
def packet_count(n, row):
    """How ``n`` rays are cut into packets: ``(n_tiles, per_row, tiled, n_packets)``. With rows of
    ``row`` rays (:func:`row_width`; 0: none), each band of ``TILE_H`` rows is cut into ``per_row``
    tiles of ``TILE_W`` columns (the last one narrower when ``row`` is not a multiple), ``n_tiles``
    in all, covering the first ``tiled`` rays; the rest, and all rays when ``row`` is 0, go in runs
    of ``RUN`` consecutive rays."""
    per_row = (row + TILE_W - 1) // TILE_W if row > 0 else 0
    bands = n // row // TILE_H if row > 0 else 0
    tiled = bands * TILE_H * row
    n_tiles = bands * per_row
    return n_tiles, per_row, tiled, n_tiles + (n - tiled + RUN - 1) // RUN


@inline
def packet_lanes(p, n, row, n_tiles, per_row, tiled, lr):
    """Packet ``p``'s rays (see :func:`packet_count`) into ``lr`` (lane -> ray, -1 for none); returns
    the bit mask of its lanes. A tile's row ``g`` fills the lanes of group ``g`` (``8 g ..``), so that
    a group of 8 is 8 neighbouring pixels of one row."""
    if p >= n_tiles:
        b = tiled + (p - n_tiles) * RUN
        return run_lanes(b, min(n, b + RUN), lr)
    band = p // per_row
    x0 = TILE_W * (p - band * per_row)
    wl = min(TILE_W, row - x0)
    sel = np.int64(0)
    for g in range(TILE_H):
        r0 = (TILE_H * band + g) * row + x0
        for c in range(TILE_W):
            j = 8 * g + c
            if c < wl:
                lr[j] = r0 + c
                sel |= np.int64(1) << j
            else:
                lr[j] = -1
    return sel


@inline
def _same_signs(dirs, i, k):
    return (np.sign(dirs[i, 0]) == np.sign(dirs[k, 0]) and np.sign(dirs[i, 1]) == np.sign(dirs[k, 1])
            and np.sign(dirs[i, 2]) == np.sign(dirs[k, 2]))


@inline
def sign_split(lr, sel, dirs):
    """The lanes ``sel`` of a packet that is not :func:`coherent`, split by the direction signs of
    their first ray (zero counting as a sign of its own: the image's middle column or row, where a
    component changes sign): ``(a, c)``, the lanes that share them and the rest, each 0 when it
    has fewer than ``MIN_RUN`` rays, and ``a`` 0 when it is all of ``sel`` (one sign pattern, so a
    zero component or a wide spread: ray by ray). Each side is then tried as a packet."""
    k = lr[ctz(sel)]
    a = np.int64(0)
    m = sel
    while m != 0:
        j = ctz(m)
        m &= m - 1
        if _same_signs(dirs, lr[j], k):
            a |= np.int64(1) << j
    c = sel & ~a
    if popcount(a) < MIN_RUN or c == 0:
        a = np.int64(0)
    if popcount(c) < MIN_RUN:
        c = np.int64(0)
    return a, c


@inline
def _corner_min(x0, x1, i0, i1):
    return vmin(vmin(vmul(x0, i0), vmul(x0, i1)), vmin(vmul(x1, i0), vmul(x1, i1)))


@inline
def _corner_max(x0, x1, i0, i1):
    return vmax(vmax(vmul(x0, i0), vmul(x0, i1)), vmax(vmul(x1, i0), vmul(x1, i1)))


@inline
def packet_node_test8(nodes, base, o_near, o_far, pb, t_lo, t_hi, dist):
    """The packet's interval test of the 8 children of the record at ``nodes.flat[base:]``.
    ``pb`` holds per axis ``o_min, o_max, i_min, i_max`` (12 floats, axis-major). Returns the bit
    mask of the children the packet may enter within ``[t_lo, t_hi]`` and stores their interval
    entries in ``dist``."""
    t0 = splat8f(t_lo)
    t1 = splat8f(F32_INF)
    for a in range(3):
        omin, omax = splat8f(pb[4 * a]), splat8f(pb[4 * a + 1])
        i0, i1 = splat8f(pb[4 * a + 2]), splat8f(pb[4 * a + 3])
        near = load8f(nodes, base + o_near[a])
        far = load8f(nodes, base + o_far[a])
        t0 = vmax(_corner_min(vsub(near, omax), vsub(near, omin), i0, i1), t0)
        t1 = vmin(_corner_max(vsub(far, omax), vsub(far, omin), i0, i1), t1)
    t1 = vmax(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))  # widened: x UP above 0, x DOWN below
    t1 = vmin(t1, splat8f(t_hi))
    store8f(dist, 0, t0)
    return le_mask(t0, t1)


@inline
def rays_enter_box8(nodes, node, slot, width, o_near_row, o_far_row, rays, g):
    """Bit mask of the rays ``8 g .. 8 g + 7`` that enter child ``slot`` of record
    ``node`` within their own ``[t_min, cull]``: the single-ray slab test, one ray per lane.
    ``rays`` is the packet's SoA scratch (rows ``R_*``)."""
    k = 8 * g
    t0 = load8f(rays, R_TMIN * LANES + k)
    t1 = splat8f(F32_INF)
    q0 = node * nodes.shape[1] + slot
    for a in range(3):
        near = load_splat8f(nodes, q0 + o_near_row[a])
        far = load_splat8f(nodes, q0 + o_far_row[a])
        o = load8f(rays, a * LANES + k)
        inv = load8f(rays, (3 + a) * LANES + k)
        t0 = vmax(vmul(vsub(near, o), inv), t0)
        t1 = vmin(vmul(vsub(far, o), inv), t1)
    t1 = vmax(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))  # widened: x UP above 0, x DOWN below
    t1 = vmin(t1, load8f(rays, R_CULL * LANES + k))
    return le_mask(t0, t1)  # lanes past the packet: the caller's parent mask has no bit for them


@inline
def _hmax8(x):
    """The largest lane of ``x`` (no NaN)."""
    a = max(vget(x, 0), vget(x, 1))
    b = max(vget(x, 2), vget(x, 3))
    c = max(vget(x, 4), vget(x, 5))
    d = max(vget(x, 6), vget(x, 7))
    return max(max(a, b), max(c, d))


@inline
def _take_hit(j, i, t, f, u, v, best, out_face, out_u, out_v, rays):
    """The ray in lane ``j`` (ray ``i``) found ``(t, f, u, v)``: kept when it is ``vector.closer``
    than the ray's best hit, whose cull row then shrinks."""
    if closer(t, f, best[j], out_face[i]):
        best[j] = t
        out_face[i] = f
        out_u[i] = u
        out_v[i] = v
        rays[R_CULL * LANES + j] = widen(t, MARGIN)


@inline
def leaf_group8(blocks, first, cnt, rk, rays, g, m, lr, kx, ky, kz, best, out_face, out_u, out_v):
    """The leaf of ``cnt`` triangles from block ``first`` against the rays of group ``g`` (lanes
    ``8 g .. 8 g + 7`` of the packet's scratch ``rays``) whose bit is set in ``m``, one triangle
    at a time with the rays in the lanes. Every ray of the group has the permutation ``kx, ky, kz``
    (``rk`` its rows, ``vector.leaf_rows``): then each lane computes what the single-ray block test
    computes in that triangle's lane for that ray alone, with the same functions
    (``vector.edge_functions`` and ``block_depth``, here on 8 lanes), so the hits are the
    single-ray ones bit for bit; lanes that float32 cannot decide go to ``vector.lane_scalar`` as
    there. The rays' best hits (and cull rows) are updated; ray ``lr[j]`` is in lane ``j``."""
    k = 8 * g
    ox8 = load8f(rays, R_OKX * LANES + k)
    oy8 = load8f(rays, (R_OKX + 1) * LANES + k)
    oz8 = load8f(rays, (R_OKX + 2) * LANES + k)
    sx8 = load8f(rays, R_SX * LANES + k)
    sy8 = load8f(rays, (R_SX + 1) * LANES + k)
    sz8 = load8f(rays, (R_SX + 2) * LANES + k)
    lo8 = load8f(rays, R_TMIN * LANES + k)
    hi8 = load8f(rays, R_TMAX * LANES + k)
    bints = blocks.view(np.int32)
    stride = blocks.shape[1]
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rk[0], rk[1], rk[2], rk[3], rk[4], rk[5], rk[6], rk[7], rk[8]
    for blk in range(first, first + (cnt + 3) // 4):
        for lane in range(min(4, cnt - 4 * (blk - first))):
            q0 = blk * stride + lane  # the triangle's coordinates, broadcast to every ray's lane
            akx = vsub(load_splat8f(blocks, q0 + r0), ox8)
            aky = vsub(load_splat8f(blocks, q0 + r1), oy8)
            akz = vsub(load_splat8f(blocks, q0 + r2), oz8)
            bkx = vsub(load_splat8f(blocks, q0 + r3), ox8)
            bky = vsub(load_splat8f(blocks, q0 + r4), oy8)
            bkz = vsub(load_splat8f(blocks, q0 + r5), oz8)
            ckx = vsub(load_splat8f(blocks, q0 + r6), ox8)
            cky = vsub(load_splat8f(blocks, q0 + r7), oy8)
            ckz = vsub(load_splat8f(blocks, q0 + r8), oz8)
            u, v, w, zero, inside = edge_functions(akx, aky, akz, bkx, bky, bkz, ckx, cky, ckz, sx8, sy8, m)
            if (zero | inside) == 0:  # no ray within or on the triangle's edges
                continue
            ok, special, t, uu, vv = block_depth(u, v, w, vmul(sz8, akz), vmul(sz8, bkz), vmul(sz8, ckz), zero, inside,
                                                 lo8, hi8)
            f = bints[blk, 36 + lane]
            while special != 0:
                q = ctz(special)
                special &= special - 1
                j = k + q
                h, ts, us, vs = lane_scalar(blocks, blk, lane, rays[j], rays[LANES + j], rays[2 * LANES + j], kx, ky,
                                            kz, rays[R_SX * LANES + j], rays[(R_SX + 1) * LANES + j],
                                            rays[(R_SX + 2) * LANES + j], rays[R_TMIN * LANES + j],
                                            rays[R_TMAX * LANES + j])
                if h:
                    _take_hit(j, lr[j], ts, f, us, vs, best, out_face, out_u, out_v, rays)
            while ok != 0:
                q = ctz(ok)
                ok &= ok - 1
                _take_hit(k + q, lr[k + q], vget(t, q), f, vget(uu, q), vget(vv, q), best, out_face, out_u, out_v,
                          rays)


@kernel
def closest_packet(nodes, blocks, width, org, dirs, t_min, t_max, lr, sel, out_t, out_face, out_u, out_v,
                   st_node, st_cnt, st_slot, st_t, dist, hd, hc, hn, hs, o_near, o_far, rk, rays, pb, best, rkk, grk,
                   act, st_act):
    """Trace the rays of the lanes ``sel`` (a bit mask over the ``PACKET`` lanes, ray ``lr[j]`` in
    lane ``j``) as one packet; writes their hits. Returns ``(entries, active)``: the entries the
    packet visited and, summed over them, the rays that entered each (their ratio over the
    packet's rays is its use of its lanes); ``(-1, 0)``, having written nothing, when the rays are
    not :func:`coherent` (decided from the numbers the setup computes anyway)."""
    n_groups = 0  # up to the last group with a ray (a count known only at run time: a constant
    m = sel  # would have every loop over the groups unrolled, leaf tests and all, 10 % slower)
    while m != 0 and n_groups < PACKET // 8:
        n_groups += 1
        m >>= 8
    stride = nodes.shape[1]
    ints = nodes.view(np.int32)
    # the packet's rays in SoA scratch (rows R_*) and its bounds
    for a in range(3):
        pb[4 * a] = np.float32(np.inf)
        pb[4 * a + 1] = np.float32(-np.inf)
        pb[4 * a + 2] = np.float32(np.inf)
        pb[4 * a + 3] = np.float32(-np.inf)
    lo_t = np.float32(np.inf)
    ok = True
    ulo0 = ulo1 = ulo2 = np.float32(np.inf)  # the unit directions' spread (coherent)
    uhi0 = uhi1 = uhi2 = np.float32(-np.inf)
    if sel != _low_bits(PACKET):  # lanes without a ray: an empty interval
        for j in range(PACKET):
            if (sel >> j) & 1 == 0:
                for a in range(N_ROWS):
                    rays[a * LANES + j] = np.float32(0.0)
                rays[R_TMIN * LANES + j] = np.float32(np.inf)
                rays[R_CULL * LANES + j] = np.float32(-np.inf)
                rays[R_TMAX * LANES + j] = np.float32(-np.inf)
    m = sel
    while m != 0:
        j = ctz(m)
        m &= m - 1
        i = lr[j]
        x, y, z = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(x, y, z)
        ux, uy, uz = _unit(x, y, z)
        ok = ok and _unit_ok(ux, uy, uz)
        ulo0, uhi0 = min(ulo0, ux), max(uhi0, ux)
        ulo1, uhi1 = min(ulo1, uy), max(uhi1, uy)
        ulo2, uhi2 = min(ulo2, uz), max(uhi2, uz)
        o3 = (org[i, 0], org[i, 1], org[i, 2])
        i3 = (ix, iy, iz)
        for a in range(3):
            rays[a * LANES + j] = o3[a]
            rays[(3 + a) * LANES + j] = i3[a]
            pb[4 * a] = min(pb[4 * a], o3[a])
            pb[4 * a + 1] = max(pb[4 * a + 1], o3[a])
            pb[4 * a + 2] = min(pb[4 * a + 2], i3[a])
            pb[4 * a + 3] = max(pb[4 * a + 3], i3[a])
        rays[R_TMIN * LANES + j] = t_min[i]
        rays[R_CULL * LANES + j] = widen(t_max[i], MARGIN)
        rays[R_TMAX * LANES + j] = t_max[i]
        rays[R_SX * LANES + j] = sx
        rays[(R_SX + 1) * LANES + j] = sy
        rays[(R_SX + 2) * LANES + j] = sz
        rays[R_OKX * LANES + j] = pick(o3[0], o3[1], o3[2], kx)
        rays[(R_OKX + 1) * LANES + j] = pick(o3[0], o3[1], o3[2], ky)
        rays[(R_OKX + 2) * LANES + j] = pick(o3[0], o3[1], o3[2], kz)
        rkk[j, 0] = kx
        rkk[j, 1] = ky
        rkk[j, 2] = kz
        lo_t = min(lo_t, t_min[i])
        best[j] = t_max[i]
    if not (ok and _axis_ok(ulo0, uhi0) and _axis_ok(ulo1, uhi1) and _axis_ok(ulo2, uhi2)):
        return -1, 0
    m = sel
    while m != 0:
        j = ctz(m)
        m &= m - 1
        i = lr[j]
        out_face[i] = -1
        out_t[i] = np.float32(np.inf)
        out_u[i] = F0
        out_v[i] = F0
    # a group whose rays share one permutation tests leaves with its rays in the lanes: the
    # permutation's leaf rows and kx, ky, kz (grk[g, 9:12]), or grk[g, 0] = -1 (the group's rays
    # test leaves one by one)
    for g in range(n_groups):
        m = (sel >> (8 * g)) & 255
        if m == 0:
            grk[g, 0] = -1
            continue
        j0 = 8 * g + ctz(m)
        m &= m - 1
        same = True
        while m != 0:
            j = 8 * g + ctz(m)
            m &= m - 1
            if rkk[j, 0] != rkk[j0, 0] or rkk[j, 1] != rkk[j0, 1] or rkk[j, 2] != rkk[j0, 2]:
                same = False
        if same:
            leaf_rows(rkk[j0, 0], rkk[j0, 1], rkk[j0, 2], rk)
            for r in range(9):
                grk[g, r] = rk[r]
            for r in range(3):
                grk[g, 9 + r] = rkk[j0, r]
        else:
            grk[g, 0] = -1
    # the direction signs are the same for every ray: the near / far rows of the first serve all
    i = lr[ctz(sel)]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dirs[i, 0], dirs[i, 1], dirs[i, 2])
    o_near[0], o_near[1], o_near[2], o_far[0], o_far[1], o_far[2] = near_far(width, ix, iy, iz)
    cull = np.float32(-np.inf)
    for j in range(PACKET):
        cull = max(cull, rays[R_CULL * LANES + j])  # empty lanes hold -inf
    cur = 0
    cnt = 0
    sp = 0
    entries = 0
    active = 0
    if lo_t > cull:
        return entries, active
    slot = -1  # the root
    # the entry's parent's active rays, bit j for ray j: a ray outside a box is outside the boxes
    # within it (the slab test is monotone in the bounds, and the rays' cull rows only shrink), so
    # only those rays are tested, as the single-ray tracer reaches a child through its parent only
    pact = sel
    ninf8 = splat8f(np.float32(-np.inf))
    while True:
        # the rays that enter this entry's box, each within its own interval and best hit
        n_act = 0
        cur_act = np.int64(0)
        hi8 = ninf8
        for g in range(n_groups):
            m = (pact >> (8 * g)) & 255
            if slot >= 0 and m != 0:
                m &= rays_enter_box8(nodes, slot // 8, slot % 8, width, o_near, o_far, rays, g)
            act[g] = m
            if m != 0:
                cur_act |= m << (8 * g)
                n_act += popcount(m)
                hi8 = vmax(hi8, vselect(m, load8f(rays, R_CULL * LANES + 8 * g), ninf8))
        t_hi = _hmax8(hi8)
        entries += 1
        active += n_act
        if n_act == 0:
            pass
        elif cnt == 0:
            mask = packet_node_test8(nodes, cur * stride, o_near, o_far, pb, lo_t, t_hi, dist)
            if mask != 0:
                nh = order_children(ints, cur, width, mask, dist, hd, hc, hn, hs, True)  # near to far
                for j in range(nh - 1, 0, -1):
                    st_node[sp] = hc[j]
                    st_cnt[sp] = hn[j]
                    st_slot[sp] = hs[j]
                    st_t[sp] = hd[j]
                    st_act[sp] = cur_act
                    sp += 1
                cur = hc[0]
                cnt = hn[0]
                slot = hs[0]
                pact = cur_act
                continue
        else:
            # a leaf: the active rays test its triangles, a group at a time where its rays share
            # one permutation, else one by one
            for g in range(n_groups):
                m = act[g]
                if m == 0:
                    continue
                if grk[g, 0] >= 0 and 2 * cnt <= 3 * popcount(m) * ((cnt + 3) // 4):
                    leaf_group8(blocks, cur, cnt, grk[g], rays, g, m, lr, grk[g, 9], grk[g, 10], grk[g, 11], best,
                                out_face, out_u, out_v)
                    continue
                while m != 0:
                    j = 8 * g + ctz(m)
                    m &= m - 1
                    i = lr[j]
                    kx1, ky1, kz1 = rkk[j, 0], rkk[j, 1], rkk[j, 2]
                    leaf_rows(kx1, ky1, kz1, rk)
                    bt, bf, bu, bv = leaf_closest(blocks, cur, cnt, rk, rays[j], rays[LANES + j], rays[2 * LANES + j],
                                                  rays[R_OKX * LANES + j], rays[(R_OKX + 1) * LANES + j],
                                                  rays[(R_OKX + 2) * LANES + j], kx1, ky1, kz1,
                                                  rays[R_SX * LANES + j], rays[(R_SX + 1) * LANES + j],
                                                  rays[(R_SX + 2) * LANES + j], rays[R_TMIN * LANES + j],
                                                  rays[R_TMAX * LANES + j], best[j], out_face[i],
                                                  out_u[i], out_v[i])
                    if bf >= 0:
                        best[j] = bt
                        out_face[i] = bf
                        out_u[i] = bu
                        out_v[i] = bv
                        rays[R_CULL * LANES + j] = widen(bt, MARGIN)
            c8 = ninf8
            for g in range(n_groups):
                c8 = vmax(c8, load8f(rays, R_CULL * LANES + 8 * g))  # padding lanes hold -inf
            cull = _hmax8(c8)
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
        slot = st_slot[sp]
        pact = st_act[sp]
    m = sel  # the hits, written once
    while m != 0:
        j = ctz(m)
        m &= m - 1
        i = lr[j]
        if out_face[i] >= 0:
            out_t[i] = best[j]
    return entries, active


@inline
def packet_scratch(n_stack):
    """What ``closest_packet`` needs beyond ``vector.ray_scratch``: the stack's slot ids, the near /
    far row offsets (3 each), the packet's rays in SoA (``N_ROWS`` rows of ``LANES``), its bounds
    (12), the rays' best ``t`` (``LANES``), their permutations ``kx, ky, kz``
    (``LANES`` x 3), the leaf rows and permutation of each group of 8 (8 x 12), the active masks of
    the groups (8), the stack's entries' active rays (bit masks) and the packet's rays by lane
    (``LANES``)."""
    return (np.empty(n_stack, np.int32), np.empty(3, np.int64), np.empty(3, np.int64),
            np.empty(N_ROWS * LANES, np.float32), np.empty(12, np.float32), np.empty(LANES, np.float32),
            np.empty((LANES, 3), np.int64), np.empty((LANES // 8, 12), np.int64), np.empty(LANES // 8, np.int64),
            np.empty(n_stack, np.int64), np.empty(LANES, np.int64))


@inline
def group_size(block):
    """Packets per task: 4 blocks' worth, so that the choice between packet and single rays
    carries from one packet to the next."""
    return max(1, 4 * block // PACKET)


@batch_kernel
def closest_worker(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face, out_u,
                   out_v, out_stats, row):
    """One worker of ``closest_batch``: groups of packets taken from ``counter`` until none is left
    (``width`` is the literal 8)."""
    n = org.shape[0]
    n_tiles, per_row, tiled, n_packets = packet_count(n, row)
    per = group_size(block)
    n_g = (n_packets + per - 1) // per
    st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = ray_scratch(n_stack)
    st_slot, o_near, o_far, rays, pb, best, rkk, grk, act, st_act, lr = packet_scratch(n_stack)
    while True:
        g = next_task(counter, n_g)
        if g < 0:
            break
        wait = 0  # packets to trace ray by ray before the next try as a packet
        for p in range(g * per, min(n_packets, (g + 1) * per)):
            sel = packet_lanes(p, n, row, n_tiles, per_row, tiled, lr)
            rest = sel  # the lanes left to trace ray by ray
            bad = False
            if wait > 0:
                wait -= 1
            else:
                sides = (sel, np.int64(0))  # the whole packet; if it is not coherent, its two sides
                for attempt in range(2):
                    for side in sides:
                        if side != 0 and not bad:
                            entries, active = closest_packet(nodes, blocks, width, org, dirs, t_min, t_max, lr, side,
                                                             out_t, out_face, out_u, out_v, st_node, st_cnt, st_slot,
                                                             st_t, dist, hd, hc, hn, hs, o_near, o_far, rk, rays, pb,
                                                             best, rkk, grk, act, st_act)
                            if entries >= 0:
                                rest &= ~side
                                bad = active < MIN_SHARED * entries  # too few rays per box for the packet to pay
                    if rest != sel:
                        break
                    sides = sign_split(lr, sel, dirs)
            while rest != 0:  # ray by ray, as vector.closest_worker
                i = lr[ctz(rest)]
                rest &= rest - 1
                t, f, u, v, vis, tst = closest_one(nodes, blocks, width, org[i, 0], org[i, 1], org[i, 2],
                                                   dirs[i, 0], dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], st_node,
                                                   st_cnt, st_t, dist, hd, hc, hn, hs, rk)
                store_hit(i, t, f, u, v, vis, tst, out_t, out_face, out_u, out_v, out_stats)
            if bad:
                wait = RETRY


@parallel_kernel
def closest_batch(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, out_t, out_face, out_u, out_v,
                  out_stats, row):
    """Closest hits of every ray: packets (:func:`packet_count`: tiles of ``TILE_W x TILE_H`` pixels
    of rays laid out in rows of ``row``, :func:`row_width`; else, and after the last full band of
    rows, runs of ``RUN`` consecutive rays), taken in groups by the ``prange`` workers
    (``closest_worker``, the scratch allocated once per worker), each traced as one packet, or as
    its two sides (:func:`sign_split`) when it is not coherent, the other rays one by one
    (``vector.closest_one``). The signature is
    ``vector.closest_batch``'s (``out_stats`` unused: no work counts) and ``row``."""
    n_packets = packet_count(org.shape[0], row)[3]
    per = group_size(block)
    counter = new_counter()
    for _w in prange(workers((n_packets + per - 1) // per)):
        if width == 8:
            closest_worker(nodes, blocks, 8, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face,
                           out_u, out_v, out_stats, row)
        else:  # packets are 8-wide: 4-wide nodes are traced ray by ray
            vector.closest_worker(nodes, blocks, 4, org, dirs, t_min, t_max, n_stack, block, counter, out_t,
                                  out_face, out_u, out_v, out_stats)
