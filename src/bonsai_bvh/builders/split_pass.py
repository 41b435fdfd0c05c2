"""One pass over the rows per level of the SAH guided split partition (Ganestam & Doggett, "SAH
guided spatial split partitioning for fast BVH construction", Eurographics 2016).

``split_partition.py`` decides a group (steps 2-4 of its docstring: a pass over every row to
form DL, DR, OL, OR and the split sets) and then carries the decision out (a second pass, the
Hoare partition, and two more for the children's centroid bounds). Both outcomes, keeping every
straddler whole and splitting some, put each row that does not straddle the plane on its
centroid's side, and the straddlers are few (about 0.5 % of the rows of Crytek Sponza's root).
So this module partitions first and decides afterwards, on the straddlers alone:

1. **Pass** (:func:`pass_group`): Bonsai's midpoint plane of the group; one Hoare partition of
   the rows (32-byte rows of ``kernels/bins.py``, so an exchange is two vector loads and stores)
   by centroid side, every row read once. The rows that lie wholly on one side grow the
   boxes of DL and DR and the centroid bounds of their side (vector registers); the straddlers
   are marked in the rows' flag bytes (``STRADDLER``), which move with their rows.
2. **Decision** (:func:`decide_straddlers`): the marked rows are gathered by a scan of the flag
   bytes, and the costs of keeping all, splitting all and deciding per straddler are computed
   from DL, DR and the straddlers exactly as ``split_partition.evaluate_plane`` does (the same
   formulas on the same boxes, so the same decisions). A straddler chosen for splitting is marked
   ``STRADDLER_SPLIT``. Each straddler is clipped once, here: its two parts are kept for the
   finish (:func:`pass_level` runs the level's passes, counts their straddlers, and then the
   decisions, each group's into its own entries of one array).
3. **Finish** (:func:`finish_group`, after the driver has applied the reference cap and planned
   the growth): KEEP needs no move at all (the pass made the plain partition). SPLIT closes the
   straddlers' holes on each side with rows from the inner end of that side (a few moves), which
   leaves a gap of the straddlers' size between DL and DR; the left parts fill it from the left,
   the right parts from the right and then behind DR (or the right set goes to the level's new
   segment, as in ``apply_group_out``). Then the free space is shared between the children in
   proportion to their sizes, as before, but the right set's order is free: only its first
   ``min(free_left, n_right)`` rows move, to its end, where ``apply_group`` shifts all of it.

A level's groups are taken largest first (the order changes no result). Measured (``ab.py``, 6
scenes, 5-7 rounds, build + structure of bonsais against the decide-then-apply levels): x0.82-0.87
at 1 thread and x0.80-0.92 at 2 for the one pass, then x0.95-0.97 and x0.92-0.95 for the partial
move; Crytek Sponza's split partition 48 -> 20 ms at 2 threads in all. Clipping each straddler
once instead of again in the finish (``ab.py --phases``, 9 rounds): the split partition x0.83 /
x0.91 (Breakfast Room, 1 / 2 threads), x0.91 / x0.88 (Crytek Sponza), x0.99 / x1.02 (Sibenik,
whose levels are dominated by their fixed costs); the whole build x0.96-0.99.

The final groups hold the same references as ``split_partition``'s decide and apply path
(``split_partition(..., one_pass=False)``, kept as the reference for the tests), in another row
order. Only the default kind of level takes this path: the midpoint plane alone, huge rows not set
aside (``huge_mode="aside"`` and the candidate planes of ``partition_planes`` use the two-pass
path).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.bins import ROW, centroid4, copy_row, ref_row, swap_rows
from ..kernels.clip import split_face_box
from ..kernels.jit import inline, kernel, parallel_kernel
from ..kernels.rows import box_area, clear_bounds, grow_box, midpoint_plane, union_area
from ..kernels.simd import load8f, splat8f, vget, vmax
from ..kernels.tasks import new_counter, next_task, workers
from .split_partition import (D_ACTION, D_AXIS, D_EXTRA, D_HUGE, D_KEEP, D_PLANE, D_RIGHT, D_SHRUNK, D_SPLIT,
                              FINAL, INF32, KEEP, MODE_ALL, MODE_MIXED, MODE_PER_REFERENCE, N_DEC, SPLIT)

D_MID = N_DEC
"""Column of a level's decisions (beyond ``split_partition``'s ``N_DEC``): where the pass put the
first row of the right side (the rows ``[b, mid)`` have their centroid left of the plane)."""
N_PASS = N_DEC + 1

STRADDLER, STRADDLER_SPLIT = 2, 3
"""Flag bytes of a straddler between the pass and the finish: kept whole, split. Every other row's
flag is below ``STRADDLER`` (the two-pass path leaves 0 or 1 behind), and the finish clears the
marks, so outside a level no row is marked."""


@inline
def _swap(rows, flags, i, j):
    """Exchange rows ``i`` and ``j`` and their flags."""
    swap_rows(rows, i, j)
    g = flags[i]
    flags[i] = flags[j]
    flags[j] = g


@inline
def _grow_by_row(box, rows, r):
    """Grow ``box`` (6 floats: lower xyz, upper xyz) by the box of row ``r``."""
    grow_box(box, -rows[r, 0], -rows[r, 1], -rows[r, 2], rows[r, 4], rows[r, 5], rows[r, 6])


@inline
def _centroid_into(cb, rows, r):
    """Grow the doubled-centroid bounds ``cb`` by row ``r``'s (``upper - (-lower)``, the scalar
    code's ``lower + upper`` exactly)."""
    for c in range(3):
        x = rows[r, 4 + c] - rows[r, c]
        cb[c] = min(cb[c], x)
        cb[3 + c] = max(cb[3 + c], x)


@inline
def _put_box(rows, ints, q, box, fc):
    """Row ``q`` = the reference of face ``fc`` with ``box`` (6 floats: lower xyz, upper xyz)."""
    for c in range(3):
        rows[q, c] = -box[c]
        rows[q, 4 + c] = box[3 + c]
    ints[q, 3] = fc
    rows[q, 7] = 0.0


@kernel
def split_row(vertices, faces, rows, ints, r, axis, p, out):
    """``clip.split_face_box`` of row ``r`` (its face's triangle and its box) at ``x[axis] = p``:
    ``out[0]`` and ``out[1]`` the parts below and above (6 floats each), returns
    ``(left_ok, right_ok)``."""
    return split_face_box(vertices, faces, ints[r, 3], axis, p, -rows[r, 0], -rows[r, 1], -rows[r, 2], rows[r, 4],
                          rows[r, 5], rows[r, 6], out)


@kernel
def _box_from_acc(acc, box):
    for c in range(3):
        box[c] = -vget(acc, c)
        box[3 + c] = vget(acc, 4 + c)


HIGH_BITS = np.uint64(0xFEFEFEFEFEFEFEFE)
"""Every bit of eight flag bytes but their lowest: a word of flags with one of these bits set holds
a mark (``STRADDLER`` or ``STRADDLER_SPLIT``)."""


@kernel
def marked_rows(flags, b, e):
    """Positions of the rows of ``[b, e)`` marked ``STRADDLER`` or ``STRADDLER_SPLIT``, ascending
    (int64 array). ``flags`` must hold a multiple of 8 bytes (the segments are padded so): it is
    read eight flags at a time, and only the words with a mark are looked at byte by byte (a
    byte scan of Crytek Sponza's root took 0.3 ms, about as long as deciding its 1249
    straddlers)."""
    words = flags.view(np.uint64)
    out = np.empty(64, np.int64)
    k = 0
    for w in range(b >> 3, (e + 7) >> 3):
        if words[w] & HIGH_BITS == 0:
            continue
        for r in range(max(w << 3, b), min((w << 3) + 8, e)):
            if flags[r] >= STRADDLER:
                if k == out.shape[0]:
                    grown = np.empty(2 * k, np.int64)
                    grown[:k] = out
                    out = grown
                out[k] = r
                k += 1
    return out[:k]


@kernel
def pass_group(rows, b, n, cb, t_max, flags, side_cb):
    """Step 1 for group ``[b, b + n)`` of the 32-byte rows ``rows`` (``kernels/bins.py``): returns
    ``(axis, plane2, mid, n_dl, n_dr, n_st)`` after the Hoare partition by centroid side of the
    midpoint plane (``axis`` -1, rows untouched, when the group holds at most ``t_max``
    references or all its centroids coincide); ``mid`` is the first row of the right side,
    ``n_st`` the number of straddlers marked. ``side_cb`` (float32 ``(4, 6)``) gets the boxes of
    DL and DR, then the doubled-centroid bounds of the left and the right rows that do not
    straddle. A row's box grows its side with one vector maximum, its centroid is one vector
    subtract, an exchange two 32-byte loads and stores."""
    if n <= t_max:
        return -1, np.float32(0), b, 0, 0, 0
    axis, plane2 = midpoint_plane(cb)
    if axis < 0:
        return -1, np.float32(0), b, 0, 0, 0
    p = plane2 * np.float32(0.5)
    box_l = splat8f(-INF32)
    box_r = splat8f(-INF32)
    cen_l = splat8f(-INF32)
    cen_r = splat8f(-INF32)
    n_dl = n_dr = 0
    i = b
    j = b + n - 1
    # Hoare partition, every row classified exactly once where it lies: the classification adds it
    # to its side (a straddler is only marked), so a swap afterwards changes nothing of it. The
    # classification is written out in both scans: as one helper inlined at the Numba IR level
    # (returning the side and the seven accumulators) the split partition took 1.8-2.7x as long
    while True:
        stop_i = False
        while i <= j:
            c4 = centroid4(rows, i)
            left = vget(c4, axis) < plane2
            if -rows[i, axis] < p < rows[i, 4 + axis]:
                flags[i] = STRADDLER
            else:
                row = load8f(rows, ROW * i)
                if left:
                    box_l = vmax(box_l, row)
                    cen_l = vmax(cen_l, ref_row(c4, c4))
                    n_dl += 1
                else:
                    box_r = vmax(box_r, row)
                    cen_r = vmax(cen_r, ref_row(c4, c4))
                    n_dr += 1
            if not left:
                stop_i = True
                break
            i += 1
        if not stop_i:
            break
        stop_j = False
        while j > i:
            c4 = centroid4(rows, j)
            left = vget(c4, axis) < plane2
            if -rows[j, axis] < p < rows[j, 4 + axis]:
                flags[j] = STRADDLER
            else:
                row = load8f(rows, ROW * j)
                if left:
                    box_l = vmax(box_l, row)
                    cen_l = vmax(cen_l, ref_row(c4, c4))
                    n_dl += 1
                else:
                    box_r = vmax(box_r, row)
                    cen_r = vmax(cen_r, ref_row(c4, c4))
                    n_dr += 1
            if left:
                stop_j = True
                break
            j -= 1
        if not stop_j:  # j == i: row i is the first of the right side
            break
        _swap(rows, flags, i, j)
        i += 1
        j -= 1
    _box_from_acc(box_l, side_cb[0])
    _box_from_acc(box_r, side_cb[1])
    _box_from_acc(cen_l, side_cb[2])
    _box_from_acc(cen_r, side_cb[3])
    return axis, plane2, i, n_dl, n_dr, n - n_dl - n_dr


@kernel
def decide_straddlers(rows, vertices, faces, n, axis, plane2, mid, n_dl, n_dr, st, mode, huge, shrink, flags, side_cb,
                      out, parts, l_ok, r_ok):
    """Steps 2-4 for a group after :func:`pass_group`, on its straddlers ``st`` (positions,
    ascending; those below ``mid`` have their centroid on the left): the decision row ``out`` (the
    ``D_*`` columns of ``split_partition``), and ``flags[r] = STRADDLER_SPLIT`` for each straddler
    a SPLIT splits (or shrinks to its one piece). The same costs as
    ``split_partition.evaluate_plane`` without huge rows set aside.

    Each straddler ``st[t]`` is clipped here once, into ``parts[t]`` (float32 ``(2, 6)``: the
    parts below and above the plane) and ``l_ok[t]``, ``r_ok[t]`` (bool: the part exists); a huge
    straddler is not clipped (both False). :func:`finish_group` takes its pieces from there."""
    p = plane2 * np.float32(0.5)
    ints = rows.view(np.int32)
    boxes = np.empty((8, 6), np.float32)
    ol, orr, sl, sr, ml, mr, whole, gb = (boxes[0], boxes[1], boxes[2], boxes[3], boxes[4], boxes[5], boxes[6],
                                          boxes[7])
    for k in range(8):
        clear_bounds(boxes[k])
    dl = side_cb[0]
    dr = side_cb[1]
    n_s = st.shape[0]
    n_ol = 0
    for t in range(n_s):  # the plain partition keeps each straddler whole on its centroid's side
        r = st[t]
        if r < mid:
            _grow_by_row(ol, rows, r)
            n_ol += 1
        else:
            _grow_by_row(orr, rows, r)
    n_or = n_s - n_ol
    huge_area = np.inf
    if huge < np.inf:  # the box of every row of the group
        for k in range(6):
            gb[k] = dl[k]
        for bx in (dr, ol, orr):
            grow_box(gb, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5])
        huge_area = huge * box_area(gb)
    # each straddler clipped once: its two parts serve both costs below and the finish
    is_huge = np.zeros(n_s, np.bool_)
    for t in range(n_s):
        r = st[t]
        if huge_area < np.inf and half_area(-rows[r, 0], -rows[r, 1], -rows[r, 2], rows[r, 4], rows[r, 5],
                                            rows[r, 6]) > huge_area:
            is_huge[t] = True
            l_ok[t] = r_ok[t] = False
        else:
            l_ok[t], r_ok[t] = split_row(vertices, faces, rows, ints, r, axis, p, parts[t])
    n_sl = n_sr = n_two = n_huge = 0
    for t in range(n_s):
        r = st[t]
        left_side = r < mid
        if is_huge[t]:
            n_huge += 1  # never split: whole on its side in the split sets too
            if left_side:
                _grow_by_row(sl, rows, r)
                n_sl += 1
            else:
                _grow_by_row(sr, rows, r)
                n_sr += 1
            continue
        if mode == MODE_PER_REFERENCE:
            continue  # the split sets are needed for the all-or-none cost only
        flags[r] = STRADDLER_SPLIT
        lok = l_ok[t]
        rok = r_ok[t]
        pieces = parts[t]
        if lok:
            grow_box(sl, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
            n_sl += 1
        if rok:
            grow_box(sr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
            n_sr += 1
        if lok and rok:
            n_two += 1
        if not lok and not rok:  # no part found: the row stays as it is and goes right
            _grow_by_row(sr, rows, r)
            n_sr += 1
    for k in range(N_PASS):
        out[k] = 0.0
    out[D_ACTION] = FINAL
    out[D_MID] = mid
    n_l_keep = n_dl + n_ol
    if n_l_keep == 0 or n_l_keep == n:
        for t in range(n_s):  # the midpoint fell on the lower bound (adjacent floats): no marks left
            flags[st[t]] = 0
        return
    out[D_AXIS] = axis
    out[D_PLANE] = plane2
    out[D_HUGE] = n_huge
    cost_keep = union_area(dl, ol) * n_l_keep + union_area(dr, orr) * (n_dr + n_or)
    cost_all = np.inf
    if mode != MODE_PER_REFERENCE and n_dl + n_sl > 0 and n_dr + n_sr > 0:
        cost_all = union_area(dl, sl) * (n_dl + n_sl) + union_area(dr, sr) * (n_dr + n_sr)
    cost_per = np.inf
    extra = 0
    n_shrunk = 0
    per_flag = np.zeros(n_s, np.uint8)
    if mode != MODE_ALL:
        # each straddler on its own: splitting grows the disjoint boxes by its two parts, keeping
        # grows one of them by its whole box; split when that is cheaper (SAH increase of the sides)
        for k in range(6):
            ml[k] = dl[k]
            mr[k] = dr[k]
        a_dl = box_area(dl)
        a_dr = box_area(dr)
        m_l = n_dl
        m_r = n_dr
        for t in range(n_s):
            r = st[t]
            left_side = r < mid
            f = 0
            lok = l_ok[t]
            rok = r_ok[t]
            pieces = parts[t]
            if not is_huge[t]:
                if lok and rok:
                    d_split = ((union_area(dl, pieces[0]) - a_dl) * n_dl + union_area(dl, pieces[0])
                               + (union_area(dr, pieces[1]) - a_dr) * n_dr + union_area(dr, pieces[1]))
                    for k in range(3):
                        whole[k] = -rows[r, k]
                        whole[3 + k] = rows[r, 4 + k]
                    if left_side:
                        d_keep = (union_area(dl, whole) - a_dl) * n_dl + union_area(dl, whole)
                    else:
                        d_keep = (union_area(dr, whole) - a_dr) * n_dr + union_area(dr, whole)
                    if d_split < d_keep:
                        f = 1
                elif shrink and (lok or rok):
                    f = 1
            per_flag[t] = f
            if f == 1 and lok and rok:
                grow_box(ml, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
                grow_box(mr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
                m_l += 1
                m_r += 1
                extra += 1
            elif f == 1:  # one piece: the row shrinks to it, on its side
                if lok:
                    grow_box(ml, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
                    m_l += 1
                else:
                    grow_box(mr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
                    m_r += 1
                n_shrunk += 1
            elif left_side:
                _grow_by_row(ml, rows, r)
                m_l += 1
            else:
                _grow_by_row(mr, rows, r)
                m_r += 1
        if m_l > 0 and m_r > 0:
            cost_per = box_area(ml) * m_l + box_area(mr) * m_r
    out[D_KEEP] = cost_keep
    if mode == MODE_PER_REFERENCE or (mode == MODE_MIXED and cost_per <= cost_all and cost_per < cost_keep):
        for t in range(n_s):  # the per-reference choice: its flags
            flags[st[t]] = STRADDLER_SPLIT if per_flag[t] == 1 else STRADDLER
    if mode == MODE_ALL or (mode == MODE_MIXED and cost_all < cost_per):
        if cost_all < cost_keep:
            out[D_ACTION] = SPLIT
            out[D_EXTRA] = n_two
            out[D_RIGHT] = n_dr + n_sr
            out[D_SPLIT] = cost_all
            return
    elif cost_per < cost_keep:
        out[D_ACTION] = SPLIT
        out[D_EXTRA] = extra
        out[D_RIGHT] = m_r
        out[D_SPLIT] = cost_per
        out[D_SHRUNK] = n_shrunk
        return
    out[D_SPLIT] = min(cost_all, cost_per)
    out[D_ACTION] = KEEP
    out[D_RIGHT] = n_dr + n_or


@inline
def _largest_first(groups, sel):
    """Positions in ``sel`` of its groups, largest first."""
    sizes = np.empty(sel.shape[0], np.int64)
    for j in range(sel.shape[0]):
        sizes[j] = -groups[sel[j], 1]
    return np.argsort(sizes)


@parallel_kernel
def pass_level(rows, vertices, faces, groups, groups_cb, sel, t_max, mode, huge, shrink, flags, out, side_cb):
    """Steps 1-4 (:func:`pass_group`, :func:`decide_straddlers`) for the groups ``sel`` (int64
    indices into the level's ``groups`` ``(b, n, cap)`` and ``groups_cb``) that lie in one segment
    (its 32-byte rows and flags): row ``g`` of ``out`` gets group ``g``'s ``N_PASS`` decisions, and
    ``side_cb[g]`` its ``(4, 6)`` block (the boxes of DL and DR, the centroid bounds of the two
    sides' disjoint rows); the arrays are the whole level's, so a level in several segments needs
    no copies. The groups are taken largest first (a level often holds one group far larger than
    the others; the order changes no result).

    Returns the straddlers for :func:`finish_level`: ``(rows, parts, l_ok, r_ok, first)``, int64
    ``(S,)``, float32 ``(S, 2, 6)``, bool ``(S,)`` twice and int64 ``(len(sel) + 1,)``, where the
    straddlers of group ``sel[j]``, ascending by row, are entries ``[first[j], first[j + 1])``:
    their rows and clipped parts. The passes run first and count the straddlers, then the
    decisions, each group's into its entries (clipping a straddler again in the finish took about
    a third of the finish on Crytek Sponza)."""
    n_g = sel.shape[0]
    order = _largest_first(groups, sel)
    p_axis = np.empty(n_g, np.int64)
    p_plane = np.empty(n_g, np.float32)
    p_mid = np.empty(n_g, np.int64)
    p_dl = np.empty(n_g, np.int64)
    p_dr = np.empty(n_g, np.int64)
    n_st = np.zeros(n_g, np.int64)
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            k = next_task(counter, n_g)
            if k < 0:
                break
            j = order[k]
            g = sel[j]
            axis, plane2, mid, n_dl, n_dr, m = pass_group(rows, groups[g, 0], groups[g, 1], groups_cb[g], t_max,
                                                          flags, side_cb[g])
            p_axis[j], p_plane[j], p_mid[j], p_dl[j], p_dr[j] = axis, plane2, mid, n_dl, n_dr
            if axis < 0:
                for c in range(N_PASS):
                    out[g, c] = 0.0
                out[g, D_ACTION] = FINAL
            else:
                n_st[j] = m
    first = np.zeros(n_g + 1, np.int64)
    for j in range(n_g):
        first[j + 1] = first[j] + n_st[j]
    total = first[n_g]
    st_rows = np.empty(total, np.int64)
    parts = np.empty((total, 2, 6), np.float32)
    l_ok = np.zeros(total, np.bool_)
    r_ok = np.zeros(total, np.bool_)
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            k = next_task(counter, n_g)
            if k < 0:
                break
            j = order[k]
            if p_axis[j] < 0:
                continue
            g = sel[j]
            b = groups[g, 0]
            n = groups[g, 1]
            f0 = first[j]
            f1 = first[j + 1]
            st = st_rows[f0:f1]
            st[:] = marked_rows(flags, b, b + n)
            decide_straddlers(rows, vertices, faces, n, p_axis[j], p_plane[j], p_mid[j], p_dl[j], p_dr[j], st, mode,
                              huge, shrink, flags, side_cb[g], out[g], parts[f0:f1], l_ok[f0:f1], r_ok[f0:f1])
    return st_rows, parts, l_ok, r_ok, first


@kernel
def finish_group(rows, b, n, cap, action, mid, flags, side_cb, st, parts, l_ok, r_ok, d_rows, d, d_cap, children,
                 children_cb):
    """Step 3 (see the module docstring) for a group of the 32-byte rows ``rows`` that
    :func:`pass_group` partitioned and the driver decided ``action`` (KEEP or SPLIT) for: the two
    children as ``(b, n, cap)`` rows and their centroid bounds. ``st``: the rows of the group
    marked a straddler (int64, ascending; the marks were read once, by :func:`pass_level`, and no
    row has moved since); ``parts``, ``l_ok``, ``r_ok``: their pieces, as
    :func:`decide_straddlers` clipped them (read for those marked ``STRADDLER_SPLIT``).
    ``d >= 0``: the SPLIT does not fit in the slice ``[b, b + cap)``; the left set keeps all of it
    and the right set goes to rows ``[d, d + d_cap)`` of ``d_rows``."""
    n_s = st.shape[0]
    e = b + n
    for k in range(6):
        children_cb[0, k] = side_cb[2, k]
        children_cb[1, k] = side_cb[3, k]
    if action == KEEP:
        for t in range(n_s):
            r = st[t]
            flags[r] = 0
            _centroid_into(children_cb[0] if r < mid else children_cb[1], rows, r)
        n_left = mid - b
        n_right = n - n_left
    else:
        # the straddlers' rows, set aside
        s_rows = np.empty((n_s, 8), np.float32)
        s_split = np.empty(n_s, np.bool_)
        n_ol = 0
        for t in range(n_s):
            r = st[t]
            copy_row(rows, r, s_rows, t)
            s_split[t] = flags[r] == STRADDLER_SPLIT
            flags[r] = 0
            if r < mid:
                n_ol += 1
        s_ints = s_rows.view(np.int32)
        n_dl = mid - b - n_ol
        n_dr = e - mid - (n_s - n_ol)
        # close the holes: DL to [b, b + n_dl) with rows from the inner end of the left side, DR to
        # [e - n_dr, e) with rows from the inner end of the right side
        top = n_ol - 1
        k = mid - 1
        for t in range(n_ol):
            h = st[t]
            if h >= b + n_dl:
                break
            while top >= 0 and st[top] == k:
                top -= 1
                k -= 1
            copy_row(rows, k, rows, h)
            k -= 1
        r0 = e - n_dr
        bottom = n_ol
        k = mid
        for t in range(n_s - 1, n_ol - 1, -1):
            h = st[t]
            if h < r0:
                break
            while bottom < n_s and st[bottom] == k:
                bottom += 1
                k += 1
            copy_row(rows, k, rows, h)
            k += 1
        # the straddlers' outcomes as rows, in their order: left rows, right rows
        l_rows = np.empty((n_s, 8), np.float32)
        r_rows = np.empty((n_s, 8), np.float32)
        l_ints = l_rows.view(np.int32)
        r_ints = r_rows.view(np.int32)
        n_lo = n_ro = 0
        for t in range(n_s):
            lok = rok = False
            if s_split[t]:
                lok = l_ok[t]
                rok = r_ok[t]
            pieces = parts[t]
            if lok or rok:
                if lok:
                    _put_box(l_rows, l_ints, n_lo, pieces[0], s_ints[t, 3])
                    n_lo += 1
                if rok:
                    _put_box(r_rows, r_ints, n_ro, pieces[1], s_ints[t, 3])
                    n_ro += 1
            elif st[t] < mid and not s_split[t]:  # kept whole on the left
                copy_row(s_rows, t, l_rows, n_lo)
                n_lo += 1
            else:  # kept whole on the right, or no part found (then it goes right)
                copy_row(s_rows, t, r_rows, n_ro)
                n_ro += 1
        g0 = b + n_dl
        for t in range(n_lo):
            copy_row(l_rows, t, rows, g0 + t)
            _centroid_into(children_cb[0], l_rows, t)
        for t in range(n_ro):
            _centroid_into(children_cb[1], r_rows, t)
        n_left = n_dl + n_lo
        n_right = n_dr + n_ro
        if d >= 0:
            if n_right > d_cap:
                raise RuntimeError("split partition: a right set larger than the room planned for it")
            for t in range(n_ro):
                copy_row(r_rows, t, d_rows, d + t)
            for t in range(n_dr):
                copy_row(rows, r0 + t, d_rows, d + n_ro + t)
            children[0, 0] = b
            children[0, 1] = n_left
            children[0, 2] = cap
            children[1, 0] = d
            children[1, 1] = n_right
            children[1, 2] = d_cap
            return
        if e + (n_ro - (n_s - n_lo)) > b + cap:
            raise RuntimeError("split partition: more split pieces than the room planned for them")
        # right rows: the rest of the gap, then behind DR
        q = g0 + n_lo
        for t in range(n_ro):
            if q == r0:
                q = e
            copy_row(r_rows, t, rows, q)
            q += 1
    # rebalance the free space between the children, in proportion to their sizes: the right set
    # starts free_left rows later. Its order is free, so only its first rows move, to its end
    # (min(free_left, n_right) rows, where shifting it all moved n_right)
    used = n_left + n_right
    free = cap - used
    free_left = free * n_left // used
    k = min(free_left, n_right)
    src = b + n_left
    dst = b + n_left + max(n_right, free_left)
    for t in range(k):
        copy_row(rows, src + t, rows, dst + t)
    children[0, 0] = b
    children[0, 1] = n_left
    children[0, 2] = n_left + free_left
    children[1, 0] = b + n_left + free_left
    children[1, 1] = n_right
    children[1, 2] = cap - n_left - free_left


@parallel_kernel
def finish_level(rows, groups, sel, decisions, out_b, out_cap, flags, side_cb, st_rows, parts, l_ok, r_ok, first,
                 d_rows, children, children_cb):
    """:func:`finish_group` for the groups ``sel`` of a level (indices into its arrays, as for
    :func:`pass_level`) that lie in one segment (its 32-byte rows and flags) and are split (action
    KEEP or SPLIT); ``out_b[g] >= 0`` sends the right set of group ``g`` to ``d_rows`` at
    ``out_b[g]`` (``out_cap[g]`` rows); its children go to rows ``2 g, 2 g + 1`` of ``children``
    and ``children_cb``. ``st_rows``, ``parts``, ``l_ok``, ``r_ok``, ``first``: the straddlers as
    :func:`pass_level` returned them for ``sel``. The groups are taken largest first, as in
    :func:`pass_level`."""
    n_g = sel.shape[0]
    order = _largest_first(groups, sel)
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            k = next_task(counter, n_g)
            if k < 0:
                break
            j = order[k]
            g = sel[j]
            a = int(decisions[g, D_ACTION])
            if a == FINAL:
                continue
            f0 = first[j]
            f1 = first[j + 1]
            finish_group(rows, groups[g, 0], groups[g, 1], groups[g, 2], a, int(decisions[g, D_MID]), flags,
                         side_cb[g], st_rows[f0:f1], parts[f0:f1], l_ok[f0:f1], r_ok[f0:f1], d_rows, out_b[g],
                         out_cap[g], children[2 * g:2 * g + 2], children_cb[2 * g:2 * g + 2])
