"""Every hit along each ray (``BVH.intersect_all``) and the number of hits (``BVH.count``).

One traversal of the wide BVH per ray, without culling (every box the ray's interval enters is
opened), collects the hits into a row of ``CAP`` slots per ray; the row is sorted by ``(t, face)``
and repeated hits of one face (a face split into several references by the builder is tested once
per reference, with the same result) are dropped. Rays with more than ``CAP`` hits are traced
again into scratch space of the exact size, so there is no cap on the number of hits and no
re-query with an epsilon. The flat result (``offsets``, then ``t, face, u, v`` per hit) is
gathered in parallel.

Hits are decided per (ray, triangle) pair, never relative to other hits, so the result does not
depend on the builder, the layout or the thread count. ``unique=True`` (the default) uses the
half-open test of ``_common.py``: a crossing through a shared edge or vertex is reported once
(by one of the faces around it); ``unique=False`` uses the closed watertight test of
``intersect`` and reports every face the ray touches (the first hit is then exactly
``intersect``'s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, parallel_kernel
from ..kernels.tasks import new_counter, next_block, next_task, workers
from ..traversal.triangle import ray_setup, watertight
from ._common import BLOCK, F0, chunks, half_open, slab

CAP = 32
"""Hit slots per ray in the first pass; rays with more hits are traced again (on Crytek Sponza with
rays through the whole building, 9.2 hits per ray on average: 6.9 % of the rays have more than 16,
0.05 % more than 32)."""


@batch_kernel
def all_one(bounds, child, count, tri, ref_face, ox, oy, oz, dx, dy, dz, t_min, t_max, unique,
            st_node, st_cnt, out_t, out_f, out_u, out_v, cap):
    """Collect the hits of one ray with ``t_min <= t <= t_max``: the first ``cap`` into
    ``out_*[0:cap]`` (unsorted); returns the number of hits (references, duplicates included).

    A kernel that both passes call, not inlined into them: a ray's whole traversal without culling
    costs far more than the call, and inlining its 300 blocks into each pass took seconds of
    compilation each (``kernels.jit.batch_kernel``); compiled once, it serves both."""
    width = child.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    k = 0
    st_node[0] = 0
    st_cnt[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                if unique:
                    hit, t, u, v = half_open(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                else:
                    hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                if hit:
                    if k < cap:
                        out_t[k] = t
                        out_f[k] = ref_face[r]
                        out_u[k] = u
                        out_v[k] = v
                    k += 1
            continue
        node = st_node[sp]
        for c in range(width):
            if count[node, c] < 0:
                continue
            t0, t1 = slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, t_max)
            if t0 <= t1:
                st_node[sp] = child[node, c]
                st_cnt[sp] = count[node, c]
                sp += 1
    return k


@inline
def sort_unique(ts, fs, us, vs, n):
    """Sort the first ``n`` hits by ``(t, face)`` (insertion sort: rows are short) and drop repeats
    of a face at the same ``t``; returns the number kept."""
    for i in range(1, n):
        t = ts[i]
        f = fs[i]
        u = us[i]
        v = vs[i]
        j = i
        while j > 0 and (ts[j - 1] > t or (ts[j - 1] == t and fs[j - 1] > f)):
            ts[j] = ts[j - 1]
            fs[j] = fs[j - 1]
            us[j] = us[j - 1]
            vs[j] = vs[j - 1]
            j -= 1
        ts[j] = t
        fs[j] = f
        us[j] = u
        vs[j] = v
    m = 0
    for i in range(n):
        if m > 0 and fs[i] == fs[m - 1] and ts[i] == ts[m - 1]:
            continue
        ts[m] = ts[i]
        fs[m] = fs[i]
        us[m] = us[i]
        vs[m] = vs[i]
        m += 1
    return m


@batch_kernel
def _pass1_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, block, counter,
                  buf_t, buf_f, buf_u, buf_v, raw, final):
    """One worker of ``_pass1``: blocks of rays taken from ``counter`` until none is left."""
    n = org.shape[0]
    cap = buf_t.shape[1]
    st_node = np.empty(n_stack, np.int32)
    st_cnt = np.empty(n_stack, np.int32)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            k = all_one(bounds, child, count, tri, ref_face, org[i, 0], org[i, 1], org[i, 2],
                        dirs[i, 0], dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], unique, st_node, st_cnt,
                        buf_t[i], buf_f[i], buf_u[i], buf_v[i], cap)
            raw[i] = k
            if k <= cap:
                final[i] = sort_unique(buf_t[i], buf_f[i], buf_u[i], buf_v[i], k)
            else:
                final[i] = -1


@parallel_kernel
def _pass1(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, block,
           buf_t, buf_f, buf_u, buf_v, raw, final):
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        _pass1_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, block, counter,
                      buf_t, buf_f, buf_u, buf_v, raw, final)


@batch_kernel
def _pass2_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, rays, starts,
                  counter, sc_t, sc_f, sc_u, sc_v, final):
    """One worker of ``_pass2``: rays of ``rays`` taken one by one from ``counter``."""
    st_node = np.empty(n_stack, np.int32)
    st_cnt = np.empty(n_stack, np.int32)
    while True:
        j = next_task(counter, rays.shape[0])
        if j < 0:
            break
        i = rays[j]
        b = starts[j]
        e = starts[j + 1]
        k = all_one(bounds, child, count, tri, ref_face, org[i, 0], org[i, 1], org[i, 2],
                    dirs[i, 0], dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], unique, st_node, st_cnt,
                    sc_t[b:e], sc_f[b:e], sc_u[b:e], sc_v[b:e], e - b)
        final[i] = sort_unique(sc_t[b:e], sc_f[b:e], sc_u[b:e], sc_v[b:e], k)


@parallel_kernel
def _pass2(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, rays, starts,
           sc_t, sc_f, sc_u, sc_v, final):
    """Trace the rays ``rays`` (those over the cap) again into their exact-size scratch rows."""
    counter = new_counter()
    for _w in prange(workers(rays.shape[0])):
        _pass2_worker(bounds, child, count, tri, ref_face, org, dirs, t_min, t_max, unique, n_stack, rays, starts,
                      counter, sc_t, sc_f, sc_u, sc_v, final)


@parallel_kernel
def _gather(offsets, final, buf_t, buf_f, buf_u, buf_v, over, starts, sc_t, sc_f, sc_u, sc_v,
            out_t, out_f, out_u, out_v):
    n = final.shape[0]
    for i in prange(n):
        o = offsets[i]
        m = final[i]
        j = over[i]
        if j < 0:
            for k in range(m):
                out_t[o + k] = buf_t[i, k]
                out_f[o + k] = buf_f[i, k]
                out_u[o + k] = buf_u[i, k]
                out_v[o + k] = buf_v[i, k]
        else:
            b = starts[j]
            for k in range(m):
                out_t[o + k] = sc_t[b + k]
                out_f[o + k] = sc_f[b + k]
                out_u[o + k] = sc_u[b + k]
                out_v[o + k] = sc_v[b + k]


@batch_kernel
def count_one(bounds, child, count, tri, ox, oy, oz, dx, dy, dz, t_min, t_max, unique, st_node, st_cnt):
    """Number of hits of one ray (for trees with one reference per face); called per ray, as
    ``all_one``."""
    width = child.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    k = 0
    st_node[0] = 0
    st_cnt[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                if unique:
                    hit, t, u, v = half_open(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                else:
                    hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                if hit:
                    k += 1
            continue
        node = st_node[sp]
        for c in range(width):
            if count[node, c] < 0:
                continue
            t0, t1 = slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, t_max)
            if t0 <= t1:
                st_node[sp] = child[node, c]
                st_cnt[sp] = count[node, c]
                sp += 1
    return k


@batch_kernel
def _count_worker(bounds, child, count, tri, org, dirs, t_min, t_max, unique, n_stack, block, counter, out):
    """One worker of ``_count_batch``: blocks of rays taken from ``counter`` until none is left."""
    n = org.shape[0]
    st_node = np.empty(n_stack, np.int32)
    st_cnt = np.empty(n_stack, np.int32)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            out[i] = count_one(bounds, child, count, tri, org[i, 0], org[i, 1], org[i, 2],
                               dirs[i, 0], dirs[i, 1], dirs[i, 2], t_min[i], t_max[i], unique, st_node, st_cnt)


@parallel_kernel
def _count_batch(bounds, child, count, tri, org, dirs, t_min, t_max, unique, n_stack, block, out):
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        _count_worker(bounds, child, count, tri, org, dirs, t_min, t_max, unique, n_stack, block, counter, out)


@dataclass(frozen=True)
class AllHits:
    """Every hit of a batch of ``n`` rays, flat and sorted by ``t`` within each ray.

    The hits of ray ``i`` are ``offsets[i] .. offsets[i+1] - 1``; ties in ``t`` are ordered by face.

    Attributes
    ----------
    offsets : (n + 1,) int64
        Start of each ray's hits; ``offsets[-1]`` is the number of hits ``H``.
    t : (H,) float32
        Distance along the ray in units of the direction's length.
    face : (H,) int32
        Face hit.
    u, v : (H,) float32
        Barycentric coordinates, ``P = (1 - u - v) v0 + u v1 + v v2``.
    """

    offsets: np.ndarray
    t: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def counts(self) -> np.ndarray:
        """``(n,)`` int64: hits per ray."""
        return np.diff(self.offsets)

    @property
    def ray(self) -> np.ndarray:
        """``(H,)`` int64: the ray of each hit."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.counts)

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def of_ray(self, i: int):
        """``(t, face, u, v)`` arrays of the hits of ray ``i``."""
        n = len(self)
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not -n <= i < n:
            raise IndexError(f"ray index must be an integer in [{-n}, {n}), got {i!r}")
        i = int(i) % n
        s = slice(int(self.offsets[i]), int(self.offsets[i + 1]))
        return self.t[s], self.face[s], self.u[s], self.v[s]

    def points(self, mesh) -> np.ndarray:
        """``(H, 3)`` float32 positions of the hits on ``mesh`` (the BVH, or its mesh)."""
        from .geometry import hit_points

        return hit_points(mesh, self.face, self.u, self.v)

    def normals(self, mesh, normalize: bool = True) -> np.ndarray:
        """``(H, 3)`` float32 geometric normals ``(v1 - v0) x (v2 - v0)`` of the faces hit (unit
        length unless ``normalize=False``)."""
        from .geometry import face_normals

        return face_normals(mesh, self.face, normalize)


def intersect_all(wide, tri, ref_face, org, dirs, t_min, t_max, unique: bool, n_stack: int,
                  progress=None) -> AllHits:
    """All hits of the validated rays through ``wide`` (a ``WideNodes``) and its leaf triangles."""
    n = org.shape[0]
    parts = []
    total = 0
    for b, e in chunks(n):
        m = e - b
        buf_t = np.empty((m, CAP), np.float32)
        buf_f = np.empty((m, CAP), np.int32)
        buf_u = np.empty((m, CAP), np.float32)
        buf_v = np.empty((m, CAP), np.float32)
        raw = np.empty(m, np.int64)
        final = np.empty(m, np.int64)
        o, d, lo, hi = org[b:e], dirs[b:e], t_min[b:e], t_max[b:e]
        _pass1(wide.bounds, wide.child, wide.count, tri, ref_face, o, d, lo, hi, unique, n_stack, BLOCK,
               buf_t, buf_f, buf_u, buf_v, raw, final)
        over_rays = np.flatnonzero(final < 0).astype(np.int64)
        over = np.full(m, -1, np.int64)
        over[over_rays] = np.arange(len(over_rays))
        starts = np.zeros(len(over_rays) + 1, np.int64)
        np.cumsum(raw[over_rays], out=starts[1:])
        sc = starts[-1]
        sc_t = np.empty(sc, np.float32)
        sc_f = np.empty(sc, np.int32)
        sc_u = np.empty(sc, np.float32)
        sc_v = np.empty(sc, np.float32)
        if len(over_rays):
            _pass2(wide.bounds, wide.child, wide.count, tri, ref_face, o, d, lo, hi, unique, n_stack,
                   over_rays, starts, sc_t, sc_f, sc_u, sc_v, final)
        offsets = np.zeros(m + 1, np.int64)
        np.cumsum(final, out=offsets[1:])
        h = int(offsets[-1])
        out_t = np.empty(h, np.float32)
        out_f = np.empty(h, np.int32)
        out_u = np.empty(h, np.float32)
        out_v = np.empty(h, np.float32)
        _gather(offsets, final, buf_t, buf_f, buf_u, buf_v, over, starts, sc_t, sc_f, sc_u, sc_v,
                out_t, out_f, out_u, out_v)
        parts.append((offsets[:-1] + total, out_t, out_f, out_u, out_v))
        total += h
        if progress is not None:
            progress("intersect_all", e / n)
    offsets = np.empty(n + 1, np.int64)
    offsets[-1] = total
    if parts:
        offsets[:-1] = np.concatenate([p[0] for p in parts])
        cat = [np.concatenate([p[k] for p in parts]) for k in range(1, 5)]
    else:
        cat = [np.zeros(0, np.float32), np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros(0, np.float32)]
    return AllHits(offsets, *cat)


def count_hits(wide, tri, org, dirs, t_min, t_max, unique: bool, n_stack: int, progress=None) -> np.ndarray:
    """``(n,)`` int32 hits per validated ray, for a tree with one reference per face."""
    n = org.shape[0]
    out = np.empty(n, np.int32)
    for b, e in chunks(n):
        _count_batch(wide.bounds, wide.child, wide.count, tri, org[b:e], dirs[b:e], t_min[b:e], t_max[b:e],
                     unique, n_stack, BLOCK, out[b:e])
        if progress is not None:
            progress("count", e / n)
    return out
