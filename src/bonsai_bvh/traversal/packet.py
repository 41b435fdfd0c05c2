"""Packet traversal of packed wide BVHs for coherent rays (a camera's primary rays): closest hit.

Up to ``PACKET`` consecutive rays are traced together when they are coherent (:func:`coherent`:
every direction component of one sign across the packet, none zero, and their spread small).
The packet descends the tree as one: a node's ``W`` children are tested against the packet's
*interval bounds* (origins in ``[o_min, o_max]``, inverse directions in ``[i_min, i_max]`` per
axis) in one vector pass, the entry of a child being the smallest product over the interval
corners and the exit the largest. Rounding is monotone, so these bounds enclose the entry and
exit every ray of the packet computes for itself in the single-ray tracer: a child that any ray
enters is entered by the packet, and culling is conservative. At a leaf, the rays test the leaf's
box themselves, eight at a time in the lanes of one vector (the single-ray slab formula, lane by
lane), and those that enter it run the single-ray leaf test (``vector.leaf_closest``). Each ray
keeps its own interval and best hit; the packet culls an entry only when it lies beyond every
ray's best hit. The hits are therefore those of the single-ray tracer, bit for bit.

An incoherent packet is traced ray by ray (``vector.closest_one``), and so are the ``RETRY``
packets after one that did not pay (its boxes entered by fewer than ``MIN_SHARED`` of its rays on
average), so the choice is automatic and per packet once ``intersect(..., packets=True)`` asks for
packets. Measured interleaved against embreex (bonsais, width 8, 2 threads, 512 x 512 primary
rays of ``bench.suite.make_rays``), packets / single rays: Crytek Sponza 1.59-1.73 / 1.27, White
Room 0.90 / 0.89, Stanford Bunny 0.88 / 0.96, Dragon 0.74 / 0.80, where without the rule the
Bunny and the Dragon gave 0.82 and 0.54 (each ray of a row of pixels takes its own path through
fine geometry: 1.4 single-ray node visits per packet entry on the Dragon, 15 on Crytek Sponza).
Tracing a packet's last few rays on their own from the node where they are left (Embree's hybrid
switch, at 4 or 8 rays) was slower on all four. Packets stay off by default.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..kernels.simd import (ctz, le_mask, load8f, splat8f, store8f, vmax, vmin, vmul, vsub)
from .triangle import F0, pick, ray_setup
from . import vector
from .vector import DOWN, F32_INF, UP, closest_one, leaf_closest, leaf_rows, near_far, order_children, ray_scratch
from .wide import MARGIN, store_hit, widen

PACKET = 32
"""Rays per packet (a multiple of 8)."""
MIN_SHARED = 8
"""A packet whose boxes were entered by fewer than this many of its rays on average (fine geometry
seen from afar: each ray of a row of pixels takes its own path) is slower than its rays traced one
by one; the next ``RETRY`` packets are then traced ray by ray (their neighbours in the image are
likely the same) before the next packet is tried."""
RETRY = 8
SPREAD = np.float32(0.12)
"""A packet is coherent when, per axis, its unit directions differ by at most this much (about
7 degrees): wider packets enter too many boxes that few of their rays need."""


@inline
def coherent(dirs, b, e):
    """Whether rays ``[b, e)`` may be traced as a packet: each direction component has one strict
    sign over the packet (no zero, so every inverse is finite and of one sign) and the unit
    directions spread by at most ``SPREAD`` per axis."""
    sgn = np.empty(3, np.int64)
    lo = np.full(3, np.float32(np.inf))
    hi = np.full(3, np.float32(-np.inf))
    for i in range(b, e):
        x, y, z = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        n = np.sqrt(x * x + y * y + z * z)
        for a in range(3):
            c = dirs[i, a]
            s = 1 if c > F0 else (-1 if c < F0 else 0)
            if s == 0:
                return False
            if i == b:
                sgn[a] = s
            elif s != sgn[a]:
                return False
            u = c / n
            if not abs(u) > np.float32(1e-18):  # 1 / c must be finite for the interval bounds
                return False
            lo[a] = min(lo[a], u)
            hi[a] = max(hi[a], u)
    for a in range(3):
        if hi[a] - lo[a] > SPREAD:
            return False
    return True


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
def rays_enter_box8(nodes, node, slot, width, o_near_row, o_far_row, rays, g, n_rays):
    """Bit mask of the rays ``8 g .. 8 g + 7`` (of ``n_rays``) that enter child ``slot`` of record
    ``node`` within their own ``[t_min, cull]``: the single-ray slab test, one ray per lane.
    ``rays`` is the packet's SoA scratch (rows ox, oy, oz, ix, iy, iz, t_min, cull)."""
    k = 8 * g
    t0 = load8f(rays, 6 * 64 + k)
    t1 = splat8f(F32_INF)
    for a in range(3):
        near = splat8f(nodes[node, o_near_row[a] + slot])
        far = splat8f(nodes[node, o_far_row[a] + slot])
        o = load8f(rays, a * 64 + k)
        inv = load8f(rays, (3 + a) * 64 + k)
        t0 = vmax(vmul(vsub(near, o), inv), t0)
        t1 = vmin(vmul(vsub(far, o), inv), t1)
    t1 = vmax(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))  # widened: x UP above 0, x DOWN below
    t1 = vmin(t1, load8f(rays, 7 * 64 + k))
    m = le_mask(t0, t1)
    left = n_rays - k
    if left < 8:
        m &= (np.int64(1) << left) - 1
    return m


@kernel
def closest_packet(nodes, blocks, width, org, dirs, t_min, t_max, b, e, out_t, out_face, out_u, out_v,
                   st_node, st_cnt, st_slot, st_t, dist, hd, hc, hn, hs, o_near, o_far, rk, rays, pb, best, rset, rkk, act):
    """Trace rays ``[b, e)`` (coherent, at most ``PACKET``) as one packet; writes their hits.
    Returns ``(entries, active)``: the entries the packet visited and, summed over them, the
    rays that entered each (their ratio over ``e - b`` is the packet's use of its lanes)."""
    n_rays = e - b
    stride = nodes.shape[1]
    ints = nodes.view(np.int32)
    # the packet's rays in SoA scratch (rows ox, oy, oz, ix, iy, iz, t_min, cull) and its bounds
    for a in range(3):
        pb[4 * a] = np.float32(np.inf)
        pb[4 * a + 1] = np.float32(-np.inf)
        pb[4 * a + 2] = np.float32(np.inf)
        pb[4 * a + 3] = np.float32(-np.inf)
    lo_t = np.float32(np.inf)
    for j in range(n_rays):
        i = b + j
        ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dirs[i, 0], dirs[i, 1], dirs[i, 2])
        o3 = (org[i, 0], org[i, 1], org[i, 2])
        i3 = (ix, iy, iz)
        for a in range(3):
            rays[a * 64 + j] = o3[a]
            rays[(3 + a) * 64 + j] = i3[a]
            pb[4 * a] = min(pb[4 * a], o3[a])
            pb[4 * a + 1] = max(pb[4 * a + 1], o3[a])
            pb[4 * a + 2] = min(pb[4 * a + 2], i3[a])
            pb[4 * a + 3] = max(pb[4 * a + 3], i3[a])
        rays[6 * 64 + j] = t_min[i]
        rays[7 * 64 + j] = widen(t_max[i], MARGIN)
        rset[j, 0] = sx
        rset[j, 1] = sy
        rset[j, 2] = sz
        rset[j, 3] = pick(o3[0], o3[1], o3[2], kx)
        rset[j, 4] = pick(o3[0], o3[1], o3[2], ky)
        rset[j, 5] = pick(o3[0], o3[1], o3[2], kz)
        rkk[j, 0] = kx
        rkk[j, 1] = ky
        rkk[j, 2] = kz
        lo_t = min(lo_t, t_min[i])
        best[j] = t_max[i]
        out_face[i] = -1
        out_t[i] = np.float32(np.inf)
        out_u[i] = F0
        out_v[i] = F0
    for j in range(n_rays, 64):  # lanes past the packet: an empty interval
        for a in range(8):
            rays[a * 64 + j] = np.float32(0.0)
        rays[6 * 64 + j] = np.float32(np.inf)
        rays[7 * 64 + j] = np.float32(-np.inf)
    # the direction signs are the same for every ray: the near / far rows of the first serve all
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dirs[b, 0], dirs[b, 1], dirs[b, 2])
    o_near[0], o_near[1], o_near[2], o_far[0], o_far[1], o_far[2] = near_far(width, ix, iy, iz)
    n_groups = (n_rays + 7) // 8
    cull = np.float32(-np.inf)
    for j in range(n_rays):
        cull = max(cull, rays[7 * 64 + j])
    cur = 0
    cnt = 0
    sp = 0
    entries = 0
    active = 0
    if lo_t > cull:
        return entries, active
    slot = -1  # the root: every ray active
    while True:
        # the rays that enter this entry's box, each within its own interval and best hit
        n_act = 0
        t_hi = np.float32(-np.inf)
        for g in range(n_groups):
            if slot < 0:
                left = n_rays - 8 * g
                m = np.int64(255) if left >= 8 else (np.int64(1) << left) - 1
            else:
                m = rays_enter_box8(nodes, slot // 8, slot % 8, width, o_near, o_far, rays, g, n_rays)
            act[g] = m
            mm = m
            while mm != 0:
                j = 8 * g + ctz(mm)
                mm &= mm - 1
                n_act += 1
                t_hi = max(t_hi, rays[7 * 64 + j])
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
                    sp += 1
                cur = hc[0]
                cnt = hn[0]
                slot = hs[0]
                continue
        else:
            # a leaf: the active rays test its triangles
            for g in range(n_groups):
                m = act[g]
                while m != 0:
                    j = 8 * g + ctz(m)
                    m &= m - 1
                    i = b + j
                    kx1, ky1, kz1 = rkk[j, 0], rkk[j, 1], rkk[j, 2]
                    leaf_rows(kx1, ky1, kz1, rk)
                    bt, bf, bu, bv = leaf_closest(blocks, cur, cnt, rk, org[i, 0], org[i, 1], org[i, 2], rset[j, 3],
                                                  rset[j, 4], rset[j, 5], kx1, ky1, kz1, rset[j, 0], rset[j, 1],
                                                  rset[j, 2], t_min[i], t_max[i], best[j], out_face[i], out_u[i],
                                                  out_v[i])
                    if bf >= 0:
                        best[j] = bt
                        out_face[i] = bf
                        out_u[i] = bu
                        out_v[i] = bv
                        rays[7 * 64 + j] = widen(bt, MARGIN)
            new_cull = np.float32(-np.inf)
            for j in range(n_rays):
                new_cull = max(new_cull, rays[7 * 64 + j])
            cull = new_cull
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
    for j in range(n_rays):
        i = b + j
        if out_face[i] >= 0:
            out_t[i] = best[j]
    return entries, active


@inline
def packet_scratch(n_stack):
    """What ``closest_packet`` needs beyond ``vector.ray_scratch``: the stack's slot ids, the near /
    far row offsets (3 each), the packet's rays in SoA (8 rows of 64), its bounds (12), the rays'
    best ``t`` (64), their triangle-test setup (64 x 6 floats, 64 x 3 ints) and the active masks
    of its groups of 8 (8)."""
    return (np.empty(n_stack, np.int32), np.empty(3, np.int64), np.empty(3, np.int64), np.empty(8 * 64, np.float32),
            np.empty(12, np.float32), np.empty(64, np.float32), np.empty((64, 6), np.float32),
            np.empty((64, 3), np.int64), np.empty(8, np.int64))


@inline
def group_size(block):
    """Packets per task: 4 blocks' worth, so that the choice between packet and single rays
    carries from one packet to the next."""
    return max(1, 4 * block // PACKET)


@batch_kernel
def closest_worker(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face, out_u,
                   out_v, out_stats):
    """One worker of ``closest_batch``: groups of packets taken from ``counter`` until none is left
    (``width`` is the literal 8)."""
    n = org.shape[0]
    n_packets = (n + PACKET - 1) // PACKET
    per = group_size(block)
    n_g = (n_packets + per - 1) // per
    st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = ray_scratch(n_stack)
    st_slot, o_near, o_far, rays, pb, best, rset, rkk, act = packet_scratch(n_stack)
    while True:
        g = next_task(counter, n_g)
        if g < 0:
            break
        wait = 0  # packets to trace ray by ray before the next try as a packet
        for p in range(g * per, min(n_packets, (g + 1) * per)):
            b = p * PACKET
            e = min(n, b + PACKET)
            if wait == 0 and coherent(dirs, b, e):
                entries, active = closest_packet(nodes, blocks, width, org, dirs, t_min, t_max, b, e, out_t,
                                                 out_face, out_u, out_v, st_node, st_cnt, st_slot, st_t, dist,
                                                 hd, hc, hn, hs, o_near, o_far, rk, rays, pb, best, rset, rkk,
                                                 act)
                if active < MIN_SHARED * entries:  # too few rays per box for the packet to pay
                    wait = RETRY
                continue
            wait = max(0, wait - 1)
            for i in range(b, e):  # ray by ray, as vector.closest_worker
                t, f, u, v, vis, tst = closest_one(nodes, blocks, width, org[i, 0], org[i, 1], org[i, 2], dirs[i, 0],
                                                   dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], st_node, st_cnt, st_t,
                                                   dist, hd, hc, hn, hs, rk)
                store_hit(i, t, f, u, v, vis, tst, out_t, out_face, out_u, out_v, out_stats)


@parallel_kernel
def closest_batch(nodes, blocks, width, org, dirs, t_min, t_max, n_stack, block, out_t, out_face, out_u, out_v,
                  out_stats):
    """Closest hits of every ray: groups of packets of ``PACKET`` consecutive rays, taken in
    turn by the ``prange`` workers (``closest_worker``, the scratch allocated once per worker),
    each packet traced as a packet when :func:`coherent`, else ray by ray
    (``vector.closest_one``). The signature is ``vector.closest_batch``'s (``out_stats`` unused:
    no work counts)."""
    n_packets = (org.shape[0] + PACKET - 1) // PACKET
    per = group_size(block)
    counter = new_counter()
    for _w in prange(workers((n_packets + per - 1) // per)):
        if width == 8:
            closest_worker(nodes, blocks, 8, org, dirs, t_min, t_max, n_stack, block, counter, out_t, out_face,
                           out_u, out_v, out_stats)
        else:  # packets are 8-wide: 4-wide nodes are traced ray by ray
            vector.closest_worker(nodes, blocks, 4, org, dirs, t_min, t_max, n_stack, block, counter, out_t,
                                  out_face, out_u, out_v, out_stats)
