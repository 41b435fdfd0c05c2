"""Embree-style pre-splitting of triangles, then binned SAH: the paper's BinnedPre.

Embree 2.6/2.7 ``presplit.h`` (``tri_builder=binned_sah2_presplit``), in the spirit of Karras &
Aila 2013: before the build, large triangles are cut into several references along the planes of
a global power-of-two grid over the scene box, then the ordinary binned SAH builder
(``binned.py``) runs over the references.

1. **Budget.** ``M = floor(presplit_factor * N)`` references in all. ``A_i`` is the surface area
   of triangle ``i``'s box, ``A = sum A_i``. Starting from ``f = M / N``:
   ``n_i = clamp(ceil(f N A_i / A), 1, 4096)``; while ``N + sum(n_i - 1) > M``, ``f *= 0.9``
   (at most 100 rounds; when even the last does not fit, no triangle is split).
2. **Pieces.** Each triangle with ``n_i > 1`` is cut into (at most) ``n_i`` pieces with a max-heap
   keyed by the area of a *scene cell*: it starts as ``(cell = scene box, piece = the triangle's
   box)``; the item of largest cell is popped and its cell halved at the centre of its largest
   axis. When the plane lies below 10% or above 90% of the piece's extent on that axis, the piece
   stays whole and descends into the half cell holding it; otherwise the triangle is clipped at
   the plane (``kernels/clip.py``, conservative, intersected with the piece's box) and both parts
   go back on the heap with their half cells. Every plane is thus the centre of a cell of the
   power-of-two grid over the scene box.
3. **Binned SAH** (``binned.binned_build``) over all pieces.

Choices where Embree is silent or asserts instead:

* a clip with an empty side (the triangle misses that half of the piece's box) creates no piece:
  the whole piece goes to the non-empty side with its half cell;
* a plane on the piece's own boundary (zero or one-ulp extent on that axis) counts as "outside the
  10-90% window" (the piece descends), so no zero-progress duplicate pieces are made;
* a cell that can no longer be halved in float32 retires its item (kept as a finished piece), and
  a triangle stops after ``16 n_i + 512`` heap steps; such a triangle ends with fewer than ``n_i``
  pieces and the unused slots are squeezed out (``budget_unused`` in the stats).

Parallelism: the budget is a parallel count per round; the pieces of triangle ``i`` are written at
the exclusive prefix sum of the ``n_i``, by a ``prange`` over chunks of triangles of about equal
piece counts (handed out one at a time), each chunk with one heap scratch. The output depends
neither on the thread count nor on the chunking.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..kernels.aabb import half_area, union_box
from ..kernels.clip import split_reference
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..options import BinnedPreOptions
from ..registry import register_builder
from .binned import binned_build
from .common import BuildResult, PhaseTimer, References

MAX_PIECES = 4096  # Embree's clamp of n_i
MAX_ROUNDS = 100  # rounds of f *= 0.9 (Embree 2.7: 10, the bonsai branch: 100)
SHRINK = 0.9
N_CHUNKS = 64  # fixed chunk count of the reductions (results independent of the thread count)

F32_HALF = np.float32(0.5)
F32_LO_W = np.float32(0.9)
F32_HI_W = np.float32(0.1)

# columns of one heap item (float32): cell lower xyz, cell upper xyz, piece lower xyz, piece upper xyz, key
CELL_LO, CELL_HI, REF_LO, REF_HI, KEY = 0, 3, 6, 9, 12
ITEM = 13


# ----------------------------------------------------------------------------------------------
# budget
# ----------------------------------------------------------------------------------------------


@parallel_kernel
def box_areas(lower, upper, areas):
    """``areas[i]`` = half area of box ``i`` (float64); returns their sum, reduced over a fixed
    number of chunks in chunk order (the same value for every thread count)."""
    n = lower.shape[0]
    step = (n + N_CHUNKS - 1) // N_CHUNKS
    part = np.zeros(N_CHUNKS, np.float64)
    for k in prange(N_CHUNKS):
        s = 0.0
        for i in range(k * step, min(n, (k + 1) * step)):
            a = half_area(lower[i, 0], lower[i, 1], lower[i, 2], upper[i, 0], upper[i, 1], upper[i, 2])
            areas[i] = a
            s += a
        part[k] = s
    total = 0.0
    for k in range(N_CHUNKS):
        total += part[k]
    return total


@parallel_kernel
def piece_counts(areas, scale, counts):
    """``counts[i] = clamp(ceil(scale * areas[i]), 1, 4096)``; returns ``sum(counts - 1)``."""
    n = areas.shape[0]
    step = (n + N_CHUNKS - 1) // N_CHUNKS
    part = np.zeros(N_CHUNKS, np.int64)
    for k in prange(N_CHUNKS):
        s = 0
        for i in range(k * step, min(n, (k + 1) * step)):
            x = np.ceil(min(scale * areas[i], np.float64(MAX_PIECES)))
            c = 1
            if x > 1.0:
                c = int(x)
            counts[i] = c
            s += c - 1
        part[k] = s
    return part.sum()


def piece_budget(lower: np.ndarray, upper: np.ndarray, factor: float):
    """Pieces per triangle for the budget ``floor(factor * N)`` (step 1 of the module docstring).

    Returns ``(counts (N,) int64, f, rounds)``: ``f`` the factor that produced ``counts`` (0 when
    nothing is split because the budget allows no splits or no round fitted) and ``rounds`` the
    number of rounds evaluated.
    """
    n = lower.shape[0]
    budget = int(math.floor(factor * n))
    counts = np.ones(n, np.int64)
    if budget <= n or n == 0:
        return counts, 0.0, 0
    areas = np.empty(n, np.float64)
    total = box_areas(lower, upper, areas)
    if not total > 0.0:  # all boxes flat: nothing to share out
        return counts, 0.0, 0
    f = budget / n
    for rounds in range(1, MAX_ROUNDS + 1):
        extra = piece_counts(areas, f * n / total, counts)
        if n + extra <= budget:
            return counts, f, rounds
        f *= SHRINK
    counts[:] = 1
    return counts, 0.0, MAX_ROUNDS


# ----------------------------------------------------------------------------------------------
# the heap of one triangle
# ----------------------------------------------------------------------------------------------


@kernel
def cell_key(pool, s):
    """Half area of item ``s``'s cell (float32), written to its key column."""
    dx = pool[s, CELL_HI] - pool[s, CELL_LO]
    dy = pool[s, CELL_HI + 1] - pool[s, CELL_LO + 1]
    dz = pool[s, CELL_HI + 2] - pool[s, CELL_LO + 2]
    pool[s, KEY] = dx * dy + dy * dz + dz * dx


@kernel
def heap_push(heap, size, pool, s):
    """Push item ``s`` onto the max-heap ``heap[:size]`` (keyed by ``pool[:, KEY]``); returns the new size."""
    key = pool[s, KEY]
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if pool[heap[p], KEY] >= key:
            break
        heap[i] = heap[p]
        i = p
    heap[i] = s
    return size + 1


@kernel
def heap_pop(heap, size, pool):
    """Pop the item of largest key; returns ``(item, new size)``."""
    top = heap[0]
    size -= 1
    if size > 0:
        last = heap[size]
        key = pool[last, KEY]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= size:
                break
            if c + 1 < size and pool[heap[c + 1], KEY] > pool[heap[c], KEY]:
                c += 1
            if pool[heap[c], KEY] <= key:
                break
            heap[i] = heap[c]
            i = c
        heap[i] = last
    return top, size


@kernel
def split_triangle(vertices, faces, fid, target, lower, upper, row, scene_lo, scene_hi, pool, heap, clip):
    """Cut triangle ``fid`` (its reference: row ``row`` of ``lower, upper``) into at most
    ``target`` pieces on the scene grid (step 2 of the module docstring).

    The pieces are left in ``pool[:count]`` (piece box in columns ``REF_LO, REF_HI``). Returns
    ``(count, steps, one_sided)``: heap steps taken and clips that found one side empty.
    """
    for c in range(3):
        pool[0, CELL_LO + c] = scene_lo[c]
        pool[0, CELL_HI + c] = scene_hi[c]
        pool[0, REF_LO + c] = lower[row, c]
        pool[0, REF_HI + c] = upper[row, c]
    cell_key(pool, 0)
    heap[0] = 0
    size = 1
    count = 1
    steps = 0
    one_sided = 0
    max_steps = 16 * target + 512
    while count < target and size > 0 and steps < max_steps:
        steps += 1
        s, size = heap_pop(heap, size, pool)
        # the cell's largest axis and its centre
        ex = pool[s, CELL_HI] - pool[s, CELL_LO]
        ey = pool[s, CELL_HI + 1] - pool[s, CELL_LO + 1]
        ez = pool[s, CELL_HI + 2] - pool[s, CELL_LO + 2]
        dim = 0
        if ey > ex and ey >= ez:
            dim = 1
        elif ez > ex and ez > ey:
            dim = 2
        clo = pool[s, CELL_LO + dim]
        chi = pool[s, CELL_HI + dim]
        centre = F32_HALF * (clo + chi)
        if not (centre > clo and centre < chi):
            continue  # the cell cannot be halved any more in float32: the piece is final
        rl = pool[s, REF_LO + dim]
        rh = pool[s, REF_HI + dim]
        wlo = F32_LO_W * rl + F32_HI_W * rh
        whi = F32_HI_W * rl + F32_LO_W * rh
        if centre < wlo or centre <= rl:  # plane left of the piece: continue in the right half cell
            pool[s, CELL_LO + dim] = centre
        elif centre > whi or centre >= rh:  # right of it: the left half cell
            pool[s, CELL_HI + dim] = centre
        else:
            left_ok, right_ok = split_reference(vertices, faces, fid, dim, centre, pool[s, REF_LO:REF_LO + 3],
                                                pool[s, REF_HI:REF_HI + 3], clip)
            if left_ok and right_ok:
                t = count
                count += 1
                for c in range(3):
                    pool[t, CELL_LO + c] = pool[s, CELL_LO + c]
                    pool[t, CELL_HI + c] = pool[s, CELL_HI + c]
                    pool[t, REF_LO + c] = clip[1, c]
                    pool[t, REF_HI + c] = clip[1, 3 + c]
                    pool[s, REF_LO + c] = clip[0, c]
                    pool[s, REF_HI + c] = clip[0, 3 + c]
                pool[t, CELL_LO + dim] = centre
                pool[s, CELL_HI + dim] = centre
                cell_key(pool, t)
                size = heap_push(heap, size, pool, t)
            elif left_ok or right_ok:  # the triangle misses one half of the piece: no new piece
                one_sided += 1
                side = 0 if left_ok else 1
                for c in range(3):
                    pool[s, REF_LO + c] = clip[side, c]
                    pool[s, REF_HI + c] = clip[side, 3 + c]
                if left_ok:
                    pool[s, CELL_HI + dim] = centre
                else:
                    pool[s, CELL_LO + dim] = centre
            else:
                continue  # cannot happen for a non-empty piece; keep it as it is, final
        cell_key(pool, s)
        size = heap_push(heap, size, pool, s)
    return count, steps, one_sided


@kernel
def presplit_chunk(vertices, faces, lower, upper, face, counts, offsets, b, e, scene_lo, scene_hi,
                   out_lower, out_upper, out_face, made, steps, one_sided):
    """The pieces of triangles ``[b, e)``, written at ``offsets``; ``made[i]`` receives the number
    of pieces of triangle ``i``, ``steps[i]`` its heap steps and ``one_sided[i]`` its one-sided clips."""
    nmax = 1
    for i in range(b, e):
        nmax = max(nmax, counts[i])
    pool = np.empty((nmax, ITEM), np.float32)
    heap = np.empty(nmax, np.int32)
    clip = np.empty((2, 6), np.float32)
    for i in range(b, e):
        o = offsets[i]
        fid = face[i]
        if counts[i] <= 1:
            for c in range(3):
                out_lower[o, c] = lower[i, c]
                out_upper[o, c] = upper[i, c]
            out_face[o] = fid
            made[i] = 1
            steps[i] = 0
            one_sided[i] = 0
            continue
        n, st, os = split_triangle(vertices, faces, fid, counts[i], lower, upper, i, scene_lo, scene_hi, pool, heap,
                                   clip)
        for k in range(n):
            for c in range(3):
                out_lower[o + k, c] = pool[k, REF_LO + c]
                out_upper[o + k, c] = pool[k, REF_HI + c]
            out_face[o + k] = fid
        made[i] = n
        steps[i] = st
        one_sided[i] = os


@parallel_kernel
def presplit_all(vertices, faces, lower, upper, face, counts, offsets, bounds, scene_lo, scene_hi,
                 out_lower, out_upper, out_face, made, steps, one_sided):
    """``presplit_chunk`` over the chunks ``[bounds[k], bounds[k + 1])`` in parallel."""
    n_k = bounds.shape[0] - 1
    counter = new_counter()
    for _w in prange(workers(n_k)):
        while True:
            k = next_task(counter, n_k)
            if k < 0:
                break
            presplit_chunk(vertices, faces, lower, upper, face, counts, offsets, bounds[k], bounds[k + 1], scene_lo,
                           scene_hi, out_lower, out_upper, out_face, made, steps, one_sided)


@parallel_kernel
def squeeze(out_lower, out_upper, out_face, offsets, made, lower, upper, face):
    """Copy the ``made[i]`` pieces of every triangle from ``offsets`` to the prefix sum of ``made``
    (dropping the unused slots of triangles that stopped early)."""
    n = made.shape[0]
    dst = np.empty(n, np.int64)
    acc = 0
    for i in range(n):
        dst[i] = acc
        acc += made[i]
    for i in prange(n):
        for k in range(made[i]):
            for c in range(3):
                lower[dst[i] + k, c] = out_lower[offsets[i] + k, c]
                upper[dst[i] + k, c] = out_upper[offsets[i] + k, c]
            face[dst[i] + k] = out_face[offsets[i] + k]


def presplit(refs: References, geometry, factor: float, n_chunks: int = 256):
    """Pre-split the triangles of ``refs`` (one reference per face) within the budget
    ``floor(factor * N)``. Returns ``(References, stats)``; the pieces of each triangle are
    contiguous, in triangle order."""
    vertices, faces = geometry
    lower, upper, face = refs
    n = face.shape[0]
    counts, f, rounds = piece_budget(lower, upper, factor)
    stats = {"presplit_factor": float(factor), "presplit_f": float(f), "presplit_iterations": int(rounds)}
    total = int(counts.sum())
    if total == n:
        stats.update(references=int(n), triangles_split=0, budget_unused=0, presplit_steps=0, one_sided_clips=0)
        return refs, stats
    offsets = np.zeros(n, np.int64)
    np.cumsum(counts[:-1], out=offsets[1:])
    # chunks of about equal piece counts (a split triangle costs about its pieces)
    n_chunks = max(1, min(int(n_chunks), n))
    bounds = np.searchsorted(offsets, np.arange(n_chunks + 1, dtype=np.int64) * total // n_chunks, side="left")
    bounds[-1] = n
    bounds = np.unique(bounds)
    scene_lo, scene_hi = union_box(lower, upper)
    out_lower = np.empty((total, 3), np.float32)
    out_upper = np.empty((total, 3), np.float32)
    out_face = np.empty(total, np.int32)
    made = np.empty(n, np.int64)
    steps = np.empty(n, np.int64)
    one_sided = np.empty(n, np.int64)
    presplit_all(vertices, faces, lower, upper, face, counts, offsets, bounds, scene_lo, scene_hi,
                 out_lower, out_upper, out_face, made, steps, one_sided)
    produced = int(made.sum())
    if produced < total:
        lo = np.empty((produced, 3), np.float32)
        hi = np.empty((produced, 3), np.float32)
        fc = np.empty(produced, np.int32)
        squeeze(out_lower, out_upper, out_face, offsets, made, lo, hi, fc)
        out_lower, out_upper, out_face = lo, hi, fc
    stats.update(references=produced, triangles_split=int((made > 1).sum()), budget_unused=total - produced,
                 presplit_steps=int(steps.sum()), one_sided_clips=int(one_sided.sum()))
    return References(out_lower, out_upper, out_face), stats


@register_builder("binned_pre", BinnedPreOptions, summary="Embree-style pre-splitting on a power-of-two scene "
                  "grid, then binned SAH (the paper's BinnedPre)",
                  reference="Embree 2.7 presplit.h (Karras & Aila 2013 style pre-splitting), then binned SAH",
                  splits=True)
def build_binned_pre(refs: References, geometry, opts: BinnedPreOptions, progress, workspace=None) -> BuildResult:
    timer = PhaseTimer(progress)
    with timer.phase("presplit"):
        split_refs, stats = presplit(refs, geometry, float(opts.presplit_factor))
    result = binned_build(split_refs, opts, timer, workspace)
    result.stats.update(stats)
    return result
