"""SAH guided spatial split partitioning (Ganestam & Doggett, "SAH guided spatial split
partitioning for fast BVH construction", Eurographics 2016), with in-place growing memory.

Bonsai's midpoint partition (``bonsai.py`` phase A) becomes a partition over references that may
split triangles. For each group, level by level (DESIGN.md section 3.2):

1. **Plane**: the middle of the widest axis of the group's centroid bounds (axis ``d``, ``p``).
2. **Sets**: references whose box lies wholly on one side (no ``lower < p < upper``) form the
   disjoint sets **DL / DR** (by centroid side); the others straddle the plane and form the overlap
   sets **OL / OR** (by centroid side).
3. **Split sets**: the triangle of each straddler is clipped at ``p`` and intersected with the
   reference's current box (``kernels/clip.py``), giving **SL** and **SR**.
4. **Costs**: ``A(DL u OL)(|DL|+|OL|) + A(DR u OR)(|DR|+|OR|)`` without splitting and
   ``A(DL u SL)(|DL|+|SL|) + A(DR u SR)(|DR|+|SR|)`` with (areas of union boxes); the cheaper wins,
   while memory allows (``split_mode="all"``: every straddler of a group is split or none).
   The design notes leave open whether to split all straddlers or decide per reference; by
   default (``split_mode="per_reference"``) each straddler is decided on its own: splitting it
   grows the two sides' disjoint boxes ``A(D u part) N_D + A(D u part)`` less than keeping it
   whole on its centroid's side? The mixed assignment is then compared with the plain partition.
   Measured on the 14 scenes of ``../shared/scenes`` (geometric means) with the benchmark's
   cameras inside the rooms and groups of N/64: per reference gives SAH 34.71 against 34.88, 7.2 % extra references
   against 8.4 %, and 0.968 / 0.935 / 0.895 against 0.977 / 0.936 / 0.894 of the full sweep's trace
   work per ray (node visits + triangle tests; primary / AO / diffuse rays); with cameras outside
   (13 scenes) SAH 33.12 against 33.32 and 0.933 against 0.954 of the work. The partition is 17 %
   slower (4 % of the build).
5. Recurse until groups hold at most ``T`` references; then Bonsai's phases B-D.

**Memory.** One array for ``(1 + growth) N`` references, filled in place. Each group owns a slice
``[b, b + cap)`` holding its ``n`` references first. A split group is reordered into
``[left-only | split | right-only]``; each split reference is overwritten by its part below the
plane and its part above is appended behind the right-only ones, so the left set is
``[b, b + nL + nS)`` and the right set follows it. The slice's free space is then rebalanced
between the children in proportion to their sizes (the right set moves up). When a level's splits
do not fit in their slices, the array is reallocated with room for them plus ``growth`` (the final
groups give their slack back at the same time); once the total would pass ``max_references`` times
the triangle count, groups fall back to the plain midpoint partition. The peak bytes of the
reference arrays are reported.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..kernels.clip import split_reference
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.rows import (REF_BYTES, box_area, centroid_bounds, clear_bounds, grow_box, midpoint_plane,
                            move_rows_up, partition_plane, swap_rows, union_area)

INF32 = np.float32(np.inf)

FINAL, KEEP, SPLIT = -1, 0, 1


@kernel
def decide_group(lower, upper, face, vertices, faces, b, n, cb, t_max, per_reference, flags, boxes):
    """Steps 1-4 for group ``[b, b + n)``. Returns ``(action, axis, plane2, extra, cost_keep,
    cost_split)``: ``action`` FINAL (at most ``t_max`` references, or centroids the midpoint cannot
    separate), KEEP or SPLIT; ``extra`` the references a split adds. With ``per_reference``,
    ``flags[r]`` records which straddlers to split. ``boxes`` is ``(10, 6)`` float32 scratch."""
    if n <= t_max:
        return FINAL, -1, np.float32(0), 0, 0.0, 0.0
    axis, plane2 = midpoint_plane(cb)
    if axis < 0:
        return FINAL, -1, np.float32(0), 0, 0.0, 0.0
    p = plane2 * np.float32(0.5)
    dl, dr, ol, orr, sl, sr, ml, mr = (boxes[0], boxes[1], boxes[2], boxes[3], boxes[4], boxes[5],
                                       boxes[6], boxes[7])
    for k in range(8):
        clear_bounds(boxes[k])
    pieces = np.empty((2, 6), np.float32)
    n_dl = n_dr = n_ol = n_or = n_sl = n_sr = 0
    n_two = 0
    for r in range(b, b + n):
        left_side = lower[r, axis] + upper[r, axis] < plane2
        if lower[r, axis] < p < upper[r, axis]:
            # a straddler: the plain partition keeps it whole on its centroid's side ...
            if left_side:
                grow_box(ol, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                n_ol += 1
            else:
                grow_box(orr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                n_or += 1
            # ... splitting gives its parts on both sides
            lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
            if lok:
                grow_box(sl, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
                n_sl += 1
            if rok:
                grow_box(sr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
                n_sr += 1
            if lok and rok:
                n_two += 1
        elif left_side:
            grow_box(dl, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
            n_dl += 1
        else:
            grow_box(dr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
            n_dr += 1
    n_l_keep = n_dl + n_ol
    if n_l_keep == 0 or n_l_keep == n:  # the midpoint fell on the lower bound (adjacent floats)
        return FINAL, -1, np.float32(0), 0, 0.0, 0.0
    cost_keep = union_area(dl, ol) * n_l_keep + union_area(dr, orr) * (n_dr + n_or)
    if not per_reference:
        cost_split = union_area(dl, sl) * (n_dl + n_sl) + union_area(dr, sr) * (n_dr + n_sr)
        extra = n_two
    else:
        # each straddler on its own: splitting grows the disjoint boxes by its two parts, keeping
        # grows one of them by its whole box; split when that is cheaper (SAH increase of the sides)
        for k in range(6):
            ml[k] = dl[k]
            mr[k] = dr[k]
        a_dl = box_area(dl)
        a_dr = box_area(dr)
        m_l = n_dl
        m_r = n_dr
        extra = 0
        whole = boxes[8]
        for r in range(b, b + n):
            if not (lower[r, axis] < p < upper[r, axis]):
                continue
            flags[r] = 0
            left_side = lower[r, axis] + upper[r, axis] < plane2
            lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
            if lok and rok:
                d_split = ((union_area(dl, pieces[0]) - a_dl) * n_dl + union_area(dl, pieces[0])
                           + (union_area(dr, pieces[1]) - a_dr) * n_dr + union_area(dr, pieces[1]))
                for c in range(3):
                    whole[c] = lower[r, c]
                    whole[3 + c] = upper[r, c]
                if left_side:
                    d_keep = (union_area(dl, whole) - a_dl) * n_dl + union_area(dl, whole)
                else:
                    d_keep = (union_area(dr, whole) - a_dr) * n_dr + union_area(dr, whole)
                if d_split < d_keep:
                    flags[r] = 1
            if flags[r] == 1:
                grow_box(ml, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
                grow_box(mr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
                m_l += 1
                m_r += 1
                extra += 1
            elif left_side:
                grow_box(ml, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                m_l += 1
            else:
                grow_box(mr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                m_r += 1
        cost_split = box_area(ml) * m_l + box_area(mr) * m_r
    if cost_split < cost_keep:
        return SPLIT, axis, plane2, extra, cost_keep, cost_split
    return KEEP, axis, plane2, 0, cost_keep, cost_split


@parallel_kernel
def decide_level(lower, upper, face, vertices, faces, groups, groups_cb, t_max, per_reference, flags, out):
    """``decide_group`` for every group of a level; ``out`` rows: action, axis, plane2 (as float),
    extra, cost_keep, cost_split."""
    for g in prange(groups.shape[0]):
        boxes = np.empty((10, 6), np.float32)
        a, ax, pl, ex, ck, cs = decide_group(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1],
                                             groups_cb[g], t_max, per_reference, flags, boxes)
        out[g, 0] = a
        out[g, 1] = ax
        out[g, 2] = pl
        out[g, 3] = ex
        out[g, 4] = ck
        out[g, 5] = cs


@kernel
def _split_row(lower, upper, face, vertices, faces, r, axis, p, pieces, q):
    """Split straddler ``r`` of a splitting group; returns ``(goes_left, q)``.

    With parts on both sides the row becomes its part below the plane (it goes left) and its part
    above is written to row ``q`` (behind the group: the right set), ``q`` advancing; with one part
    the row takes that part's box and goes to its side.
    """
    lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
    s = 0 if lok else 1
    if lok or rok:
        for k in range(3):
            lower[r, k] = pieces[s, k]
            upper[r, k] = pieces[s, 3 + k]
    if lok and rok:
        for k in range(3):
            lower[q, k] = pieces[1, k]
            upper[q, k] = pieces[1, 3 + k]
        face[q] = face[r]
        return True, q + 1
    return lok, q


@kernel
def apply_group(lower, upper, face, vertices, faces, b, n, cap, action, axis, plane2, per_reference, flags,
                children, children_cb):
    """Carry out a KEEP or SPLIT of group ``[b, b + n)`` in its slice ``[b, b + cap)``; writes the two
    children as ``(b, n, cap)`` rows and their centroid bounds."""
    p = plane2 * np.float32(0.5)
    if action == KEEP:
        m = partition_plane(lower, upper, face, b, b + n, axis, plane2, children_cb[0], children_cb[1])
        n_left = m - b
        n_right = n - n_left
    else:
        pieces = np.empty((2, 6), np.float32)
        # Hoare partition, every row classified exactly once (a classification may rewrite the row):
        # straddlers chosen for splitting through _split_row, every other row by its centroid. The
        # test is written out in both scans: behind a helper called per row, the loop ran eight
        # times slower (a real call with a dozen array arguments), and so did keeping the
        # children's centroid bounds up to date here (they are computed afterwards)
        split_all = not per_reference
        q = b + n
        i = b
        j = b + n - 1
        while True:
            while i <= j:
                if lower[i, axis] < p < upper[i, axis] and (split_all or flags[i] == 1):
                    left, q = _split_row(lower, upper, face, vertices, faces, i, axis, p, pieces, q)
                else:
                    left = lower[i, axis] + upper[i, axis] < plane2
                if not left:
                    break
                i += 1
            while j > i:
                if lower[j, axis] < p < upper[j, axis] and (split_all or flags[j] == 1):
                    left, q = _split_row(lower, upper, face, vertices, faces, j, axis, p, pieces, q)
                else:
                    left = lower[j, axis] + upper[j, axis] < plane2
                if left:
                    break
                j -= 1
            if i >= j:
                break
            swap_rows(lower, upper, face, i, j)
            i += 1
            j -= 1
        n_left = i - b
        n_right = q - i
        centroid_bounds(lower, upper, b, i, children_cb[0])
        centroid_bounds(lower, upper, i, q, children_cb[1])
    # rebalance the free space between the children, in proportion to their sizes
    used = n_left + n_right
    free = cap - used
    free_left = free * n_left // used
    if free_left > 0:
        move_rows_up(lower, upper, face, b + n_left, b + n_left + free_left, n_right)
    children[0, 0] = b
    children[0, 1] = n_left
    children[0, 2] = n_left + free_left
    children[1, 0] = b + n_left + free_left
    children[1, 1] = n_right
    children[1, 2] = cap - n_left - free_left


@parallel_kernel
def apply_level(lower, upper, face, vertices, faces, groups, decisions, per_reference, flags, children,
                children_cb):
    """``apply_group`` for every group of a level that is split (action KEEP or SPLIT)."""
    for g in prange(groups.shape[0]):
        a = int(decisions[g, 0])
        if a == FINAL:
            continue
        apply_group(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], groups[g, 2], a,
                    int(decisions[g, 1]), np.float32(decisions[g, 2]), per_reference, flags,
                    children[2 * g:2 * g + 2], children_cb[2 * g:2 * g + 2])


@parallel_kernel
def relocate(lower, upper, face, groups, new_b, n_lower, n_upper, n_face):
    """Copy every group's rows to its offset in the new arrays."""
    for g in prange(groups.shape[0]):
        b, n, d = groups[g, 0], groups[g, 1], new_b[g]
        for k in range(n):
            for c in range(3):
                n_lower[d + k, c] = lower[b + k, c]
                n_upper[d + k, c] = upper[b + k, c]
            n_face[d + k] = face[b + k]


class Partition:
    """The result of :func:`split_partition`: the reference arrays (with gaps), the final groups as
    ``(G, 2)`` rows ``(b, n)``, and statistics."""

    def __init__(self, lower, upper, face, groups, stats):
        self.lower, self.upper, self.face, self.groups, self.stats = lower, upper, face, groups, stats


def split_partition(refs, geometry, t_max: int, growth: float, max_references: float,
                    per_reference: bool) -> Partition:
    """Run the SAH guided split partition over ``refs`` until groups hold at most ``t_max``
    references (see the module docstring)."""
    n0 = refs.face.shape[0]
    cap_total = max(n0, int(math.floor(max_references * n0)))
    capacity = min(cap_total + 1, int(math.ceil((1.0 + growth) * n0)) + 1)
    lower = np.empty((capacity, 3), np.float32)
    upper = np.empty((capacity, 3), np.float32)
    face = np.empty(capacity, np.int32)
    lower[:n0], upper[:n0], face[:n0] = refs.lower, refs.upper, refs.face
    flags = np.zeros(capacity, np.uint8)
    peak = capacity * REF_BYTES
    vertices, faces = geometry
    cb = np.empty(6, np.float32)
    centroid_bounds(lower, upper, 0, n0, cb)
    level = np.array([[0, n0, capacity]], np.int64)
    level_cb = cb[None].copy()
    final_groups = []  # rows (b, n, cap) that no longer change
    total = n0
    n_split = n_keep = growths = levels = 0
    while level.shape[0]:
        levels += 1
        dec = np.empty((level.shape[0], 6), np.float64)
        decide_level(lower, upper, face, vertices, faces, level, level_cb, t_max, per_reference, flags, dec)
        action = dec[:, 0].astype(np.int64)
        extra = dec[:, 3].astype(np.int64)
        # the hard cap: splits in group order while the total stays within it, the rest keep
        for g in np.flatnonzero(action == SPLIT):
            if total + extra[g] > cap_total:
                action[g] = KEEP
                extra[g] = 0
                dec[g, 0] = KEEP
            else:
                total += extra[g]
        n_split += int((action == SPLIT).sum())
        n_keep += int((action == KEEP).sum())
        final_groups.extend(level[action == FINAL].tolist())
        need = level[:, 1] + extra
        short = (action == SPLIT) & (need > level[:, 2])
        if short.any():
            # grow: room for every split of this level plus `growth`; final groups give back their slack
            growths += 1
            fin = np.array(final_groups, np.int64).reshape(-1, 3)
            caps_active = np.where(short, np.ceil(need * (1.0 + growth)).astype(np.int64), level[:, 2])
            all_groups = np.concatenate([fin, level])
            caps = np.concatenate([fin[:, 1], caps_active])
            new_b = np.concatenate([[0], np.cumsum(caps)[:-1]]).astype(np.int64)
            new_cap = int(caps.sum()) + 1
            peak = max(peak, (lower.shape[0] + new_cap) * REF_BYTES)
            n_lower = np.empty((new_cap, 3), np.float32)
            n_upper = np.empty((new_cap, 3), np.float32)
            n_face = np.empty(new_cap, np.int32)
            relocate(lower, upper, face, np.ascontiguousarray(all_groups), new_b, n_lower, n_upper, n_face)
            lower, upper, face = n_lower, n_upper, n_face
            flags = np.zeros(new_cap, np.uint8)
            if per_reference:  # the flags were per row: decide this level again at the new offsets
                moved = np.column_stack([new_b[len(fin):], level[:, 1], caps_active])
                decide_level(lower, upper, face, vertices, faces, moved, level_cb, t_max, per_reference, flags,
                             np.empty_like(dec))
            final_groups = np.column_stack([new_b[:len(fin)], fin[:, 1], fin[:, 1]]).tolist()
            level = np.column_stack([new_b[len(fin):], level[:, 1], caps_active]).astype(np.int64)
        children = np.zeros((2 * level.shape[0], 3), np.int64)
        children_cb = np.empty((2 * level.shape[0], 6), np.float32)
        apply_level(lower, upper, face, vertices, faces, np.ascontiguousarray(level), dec, per_reference, flags,
                    children, children_cb)
        keep = np.repeat(action != FINAL, 2)
        level, level_cb = children[keep], children_cb[keep]
    groups = np.array(final_groups, np.int64).reshape(-1, 3)
    groups = groups[np.argsort(groups[:, 0], kind="stable")]
    stats = {"references_after_partition": int(groups[:, 1].sum()), "split_steps": n_split, "plain_steps": n_keep,
             "partition_levels": levels, "growths": growths, "reference_capacity": int(lower.shape[0]),
             "peak_reference_bytes": int(peak)}
    return Partition(lower, upper, face, np.ascontiguousarray(groups[:, :2]), stats)
