"""SAH guided spatial split partitioning (Ganestam & Doggett, "SAH guided spatial split
partitioning for fast BVH construction", Eurographics 2016), with in-place growing memory.

Bonsai's midpoint partition (``bonsai.py`` phase A) becomes a partition over references that may
split triangles. For each group, level by level (DESIGN.md section 3.2):

1. **Plane**: the middle of the widest axis of the group's centroid bounds (axis ``d``, ``p``);
   with ``partition_planes=k`` (bonsais' default: 0; on the first ``plane_levels=3`` levels) also
   the best of ``k`` object bins over the centroids and the best of ``k`` spatial bins over the
   group's box (triangles clipped into the bins, as the SBVH); each candidate goes through steps
   2-4 and the cheapest outcome wins (:func:`decide_group`).
2. **Sets**: references whose box lies wholly on one side (no ``lower < p < upper``) form the
   disjoint sets **DL / DR** (by centroid side); the others straddle the plane and form the overlap
   sets **OL / OR** (by centroid side).
3. **Split sets**: the triangle of each straddler is clipped at ``p`` and intersected with the
   reference's current box (``kernels/clip.py``), giving **SL** and **SR**.
4. **Costs**: ``A(DL u OL)(|DL|+|OL|) + A(DR u OR)(|DR|+|OR|)`` without splitting and
   ``A(DL u SL)(|DL|+|SL|) + A(DR u SR)(|DR|+|SR|)`` with (areas of union boxes); the cheaper wins,
   while memory allows (``split_mode="all"``: every straddler of a group is split or none).
   ``split_mode="per_reference"`` decides each straddler on its own: does splitting it grow the
   two sides' disjoint boxes ``A(D u part) N_D + A(D u part)`` less than keeping it whole on its
   centroid's side? That assignment is then compared with the plain partition.
   ``split_mode="mixed"`` (bonsais' default) takes the cheapest of keep all, split all and per
   reference.

   **Measured** (issue 13; ``benchmarks/bench_bonsais.py``, the 14 scenes of ``../shared/scenes``,
   work per ray = node visits + triangle tests over 4 views per scene, geometric means relative to
   the full sweep; primary / AO / diffuse rays): per reference 0.892 / 0.889 / 0.869, SAH 0.917 of
   the sweep's, 9.3 % extra references; mixed 0.889 / 0.882 / 0.862, SAH 0.912, 10.0 %; mixed with
   the top tree's treelets 0.887 / 0.874 / 0.855, SAH 0.884; and with 16 candidate planes on the
   first 3 levels 0.852 / 0.865 / 0.856, SAH 0.869, 9.5 % (SBVH: 0.871 / 0.869 / 0.843, SAH 0.916,
   13.1 %). Candidate planes on every level: primary work +1.6 % (Staircase +44 %) against the
   midpoint. ``huge_straddler=0.5`` (keep straddlers of more than half the group's box area whole):
   Classroom's SAH 4.76 -> 3.20, but its AO work 7.19 -> 10.71 (1.36 of the sweep's), the others
   within 1 %; the candidate planes bring Classroom to 3.20 without that loss, so the rule is off.
   ``huge_mode="aside"`` was worse (Classroom 6.37). ``shrink_one_sided`` changed no tree on the 6
   scenes tried (the clipped boxes are tight enough that one-piece straddlers do not occur).

   **Measured again** (commit f03d961's code, the 14 scenes, 4 views of 256 x 256, the tracer's
   8-wide nodes and 4-triangle leaf blocks, geometric means; ``bench_bonsais.py``): against the
   midpoint only, 16 planes on 3 levels give SAH 0.987 but 1.013 / 1.032 / 1.022 of the work per
   primary / AO / diffuse ray, and a build 1.35 times as long (at 4 wide the midpoint does
   1.019 / 0.975 / 0.986 of their work). Against the full sweep, 8-wide: the midpoint 0.849 /
   0.839 / 0.844, worst scene 1.11 / 1.23 / 1.04 (Country Kitchen, Contemporary Bathroom); 16
   planes 0.860 / 0.866 / 0.862, worst 1.23 / 1.65 / 1.22 (Contemporary Bathroom); 16 planes on
   the first level only 0.852 / 0.845 / 0.857, build 0.85; SBVH 0.877 / 0.879 / 0.845. So
   bonsais' default is now ``partition_planes=0``.
5. Recurse until groups hold at most ``T`` references; then Bonsai's phases B-D.

Each level's groups are decided in parallel (:func:`decide_level`); on the levels with candidate
planes, which hold one to a few large groups, the work is spread over (group, candidate) tasks
instead (:func:`decide_level_planes`, the same decisions). The levels with the midpoint plane
alone (bonsais' default: all of them) take one pass over the rows instead of four
(``split_pass.py``: partition by centroid first, then decide on the straddlers, about 1 % of the
rows); :func:`decide_level` and :func:`apply_level` stay as the reference of the tests
(``one_pass=False``), with the same groups and statistics (but for the bytes of the one pass's
side boxes). Between a level's kernels the driver runs two small compiled steps,
:func:`plan_level` (the reference cap, the counts, the growth room) and :func:`next_level` (the
children), instead of about twenty numpy calls per level: Sibenik's bonsais build (T = 512, 17
levels) 34.4 -> 31.8 ms at 2 threads (``benchmarks/ab.py``, paired).

**Memory, in place and growing (the slides).** One segment of ``(1 + growth) N`` rows (references
and a decision flag each), filled in place. Each group owns a slice ``[b, b + cap)`` holding its
``n`` references first. A split group is reordered into ``[left-only | split | right-only]``; each
split reference is overwritten by its part below the plane and its part above is appended behind
the right-only ones, so the left set is ``[b, b + nL + nS)`` and the right set follows it. The
slice's free space is then rebalanced between the children in proportion to their sizes (the
right set moves up). A group whose split does not fit in its slice keeps the slice for its left
set (the old rows of its right set become the left set's free space) and writes its right set
into a new segment with room for it plus ``growth`` ("allocate more memory for the right set +
20 %"): one segment per level that has such groups, holding all of that level's right sets; no
other group moves. Once the total would pass ``max_references`` times the triangle count, groups
fall back to the plain midpoint partition. At the end the groups are gathered, in place in the
first segment when they fit (else into one new array), so that they tile ``[0, R)``.

**Rows.** The one-pass levels hold the segments as the 32-byte rows of ``kernels/bins.py``
(``-lower, face, upper, 0``: a row moves with one vector load and store, a box grows by one
vector maximum); the levels that decide and then apply (candidate planes, huge rows set aside,
the tests' reference) hold ``(n, 3)`` arrays, packed into rows once, at the first one-pass level
or at the end. The result is rows (:class:`Partition`), which Bonsai's mini trees build on
without packing them again. Measured against the ``(n, 3)`` one pass (``ab.py --phases``,
7 rounds, Sibenik, Living Room, Breakfast Room, Crytek Sponza, bonsais, the same trees): the
split partition x0.76-0.89 at 1 thread and x0.79-0.82 at 2, the whole build x0.91-0.99.
``partition_peak_bytes`` is the largest total of the partition's arrays at one time, the
caller's references included (they stay alive); ``partition_allocated_bytes`` adds up every
array the partition allocated.

**Huge rows** (``huge_straddler``, ``huge_mode``): see :func:`decide_group`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..kernels.aabb import half_area
from ..kernels.bins import (ROW, accumulate_xyz_bins, box_from_row, clear_row_bins, coords4, copy_row, pack_rows,
                            ref_row, unpack_rows)
from ..kernels.bins import rows_box as row_union  # (kernels.rows has the (n, 3) arrays' rows_box and swap_rows)
from ..kernels.bins import swap_rows as row_swap
from ..kernels.simd import splat8f, vget, vmax
from ..kernels.clip import split_reference
from ..kernels.jit import kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers
from ..layouts.memory import aligned_empty
from .sbvh import new_spatial_scratch, spatial_bins, spatial_sweep
from ..kernels.rows import (REF_BYTES, box_area, centroid_bounds, clear_bounds, grow_box, midpoint_plane,
                            move_rows_up, partition_plane, rows_box, swap_rows, union_area)

INF32 = np.float32(np.inf)

FINAL, KEEP, SPLIT = -1, 0, 1
"""Actions of a group. A SPLIT is carried out by the per-row ``flags`` (1: split this straddler,
or shrink it to its one piece), whatever the mode decided them."""

MODE_ALL, MODE_PER_REFERENCE, MODE_MIXED = 0, 1, 2
MODES = {"all": MODE_ALL, "per_reference": MODE_PER_REFERENCE, "mixed": MODE_MIXED}

ROW_BYTES = REF_BYTES + 1
"""Bytes of one row of a reference segment of ``(n, 3)`` arrays (the levels that decide and then
apply): the reference and its decision flag."""

PACKED_ROW_BYTES = 4 * ROW + 1
"""Bytes of one row of a segment of 32-byte rows (``kernels/bins.py``; the one-pass levels): the
row and its flag."""

# columns of a level's decisions
D_ACTION, D_AXIS, D_PLANE, D_EXTRA, D_RIGHT, D_KEEP, D_SPLIT, D_HUGE, D_SHRUNK = range(9)
N_DEC = 9


@kernel
def _box_of(lower, upper, r, out):
    for c in range(3):
        out[c] = lower[r, c]
        out[3 + c] = upper[r, c]


@kernel
def evaluate_plane(lower, upper, face, vertices, faces, b, n, axis, plane2, mode, huge, shrink, aside, flags, boxes,
                   out):
    """Steps 2-4 for group ``[b, b + n)`` at the plane ``x[axis] = plane2 / 2``; writes a row of
    decisions to ``out`` (``D_*`` columns): the action (FINAL: the plane does not separate the
    centroids; KEEP; SPLIT), axis, plane (doubled), the references a split adds, the right set's
    size after the action, the two costs, the straddlers kept whole for being huge and the
    one-piece straddlers shrunk. For a SPLIT, ``flags[r]`` says which straddlers are split.

    ``mode``: ``MODE_ALL`` splits every straddler or none; ``MODE_PER_REFERENCE`` decides each
    straddler on its own (its two parts grow the sides' disjoint boxes less than its whole box
    grows its centroid's side); ``MODE_MIXED`` takes the cheapest of keeping all, splitting all and
    the per-reference choice. ``huge``: a straddler whose box has more than ``huge`` times the half
    area of the group's box is never split (``inf``: no such rule). ``shrink``: in the
    per-reference choice, a straddler whose triangle lies on one side of the plane inside its box
    (an earlier piece) takes that one piece's box instead of keeping its loose box.
    ``aside``: huge rows (any, not only straddlers) are instead set aside: left out of every cost
    (pruning would lift them out of the group anyway), a huge straddler always split so that its
    pieces follow the cells of the partition; at the end each huge row becomes a group of its own
    (a leaf of the top tree). ``boxes`` is ``(10, 6)`` float32 scratch."""
    for k in range(N_DEC):
        out[k] = 0.0
    out[D_ACTION] = FINAL
    p = plane2 * np.float32(0.5)
    dl, dr, ol, orr, sl, sr, ml, mr = (boxes[0], boxes[1], boxes[2], boxes[3], boxes[4], boxes[5],
                                       boxes[6], boxes[7])
    whole = boxes[8]
    gb = boxes[9]
    for k in range(10):
        clear_bounds(boxes[k])
    huge_area = np.inf
    if huge < np.inf:
        rows_box(lower, upper, b, b + n, gb)
        huge_area = huge * box_area(gb)
    pieces = np.empty((2, 6), np.float32)
    n_dl = n_dr = n_ol = n_or = n_sl = n_sr = 0
    n_two = 0
    n_huge = 0
    h_two = h_right = 0
    acc_l = splat8f(-INF32)
    acc_r = splat8f(-INF32)
    for r in range(b, b + n):
        left_side = lower[r, axis] + upper[r, axis] < plane2
        if aside and half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1],
                               upper[r, 2]) > huge_area:
            n_huge += 1
            flags[r] = 0
            if lower[r, axis] < p < upper[r, axis]:
                flags[r] = 1
                lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
                h_two += 1 if lok and rok else 0
                h_right += 1 if rok or not lok else 0
            elif not left_side:
                h_right += 1
            continue
        if lower[r, axis] < p < upper[r, axis]:
            # a straddler: the plain partition keeps it whole on its centroid's side ...
            if left_side:
                grow_box(ol, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                n_ol += 1
            else:
                grow_box(orr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                n_or += 1
            flags[r] = 0
            if huge_area < np.inf and half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1],
                                                upper[r, 2]) > huge_area:
                n_huge += 1  # never split: whole on its side in the split sets too
                if left_side:
                    grow_box(sl, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                    n_sl += 1
                else:
                    grow_box(sr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                    n_sr += 1
                continue
            if mode == MODE_PER_REFERENCE:
                continue  # the split sets are needed for the all-or-none cost only
            flags[r] = 1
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
            if not lok and not rok:  # no part found: the row stays as it is and goes right
                grow_box(sr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                n_sr += 1
        elif left_side:  # the disjoint sets' boxes grow in registers (rows -lower, upper)
            acc_l = vmax(acc_l, ref_row(coords4(lower, r), coords4(upper, r)))
            n_dl += 1
        else:
            acc_r = vmax(acc_r, ref_row(coords4(lower, r), coords4(upper, r)))
            n_dr += 1
    grow_box(dl, -vget(acc_l, 0), -vget(acc_l, 1), -vget(acc_l, 2), vget(acc_l, 4), vget(acc_l, 5), vget(acc_l, 6))
    grow_box(dr, -vget(acc_r, 0), -vget(acc_r, 1), -vget(acc_r, 2), vget(acc_r, 4), vget(acc_r, 5), vget(acc_r, 6))
    n_l_keep = n_dl + n_ol
    n_main = n - (n_huge if aside else 0)
    if n_main == 0 or (n_huge == 0 or not aside) and (n_l_keep == 0 or n_l_keep == n_main):
        return  # the midpoint fell on the lower bound (adjacent floats), or only huge rows are left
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
        for r in range(b, b + n):
            if not (lower[r, axis] < p < upper[r, axis]):
                continue
            if aside and half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1],
                                   upper[r, 2]) > huge_area:
                continue
            left_side = lower[r, axis] + upper[r, axis] < plane2
            f = 0
            lok = rok = False
            if not (huge_area < np.inf and half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0],
                                                     upper[r, 1], upper[r, 2]) > huge_area):
                lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
                if lok and rok:
                    d_split = ((union_area(dl, pieces[0]) - a_dl) * n_dl + union_area(dl, pieces[0])
                               + (union_area(dr, pieces[1]) - a_dr) * n_dr + union_area(dr, pieces[1]))
                    _box_of(lower, upper, r, whole)
                    if left_side:
                        d_keep = (union_area(dl, whole) - a_dl) * n_dl + union_area(dl, whole)
                    else:
                        d_keep = (union_area(dr, whole) - a_dr) * n_dr + union_area(dr, whole)
                    if d_split < d_keep:
                        f = 1
                elif shrink and (lok or rok):
                    f = 1
            if mode == MODE_PER_REFERENCE:
                flags[r] = f
            if f == 1 and lok and rok:
                grow_box(ml, pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3], pieces[0, 4], pieces[0, 5])
                grow_box(mr, pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4], pieces[1, 5])
                m_l += 1
                m_r += 1
                extra += 1
            elif f == 1:  # one piece: the row shrinks to it, on its side
                s = 0 if lok else 1
                if lok:
                    grow_box(ml, pieces[s, 0], pieces[s, 1], pieces[s, 2], pieces[s, 3], pieces[s, 4], pieces[s, 5])
                    m_l += 1
                else:
                    grow_box(mr, pieces[s, 0], pieces[s, 1], pieces[s, 2], pieces[s, 3], pieces[s, 4], pieces[s, 5])
                    m_r += 1
                n_shrunk += 1
            elif left_side:
                grow_box(ml, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                m_l += 1
            else:
                grow_box(mr, lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2])
                m_r += 1
        if m_l > 0 and m_r > 0:
            cost_per = box_area(ml) * m_l + box_area(mr) * m_r
    out[D_KEEP] = cost_keep
    if mode == MODE_MIXED and cost_per <= cost_all and cost_per < cost_keep:
        for r in range(b, b + n):  # the per-reference choice wins: its flags
            if lower[r, axis] < p < upper[r, axis] and not (aside and half_area(
                    lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1], upper[r, 2]) > huge_area):
                lok = rok = False
                f = 0
                if not (huge_area < np.inf and half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0],
                                                         upper[r, 1], upper[r, 2]) > huge_area):
                    lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
                    if lok and rok:
                        d_split = ((union_area(dl, pieces[0]) - a_dl) * n_dl + union_area(dl, pieces[0])
                                   + (union_area(dr, pieces[1]) - a_dr) * n_dr + union_area(dr, pieces[1]))
                        _box_of(lower, upper, r, whole)
                        left_side = lower[r, axis] + upper[r, axis] < plane2
                        if left_side:
                            d_keep = (union_area(dl, whole) - a_dl) * n_dl + union_area(dl, whole)
                        else:
                            d_keep = (union_area(dr, whole) - a_dr) * n_dr + union_area(dr, whole)
                        f = 1 if d_split < d_keep else 0
                    elif shrink and (lok or rok):
                        f = 1
                flags[r] = f
    h = n_huge if aside else 0
    if mode == MODE_ALL or (mode == MODE_MIXED and cost_all < cost_per):
        if cost_all < cost_keep:
            out[D_ACTION] = SPLIT
            out[D_EXTRA] = n_two + h_two
            out[D_RIGHT] = n_dr + n_sr + h_right
            out[D_SPLIT] = cost_all
            return
    elif cost_per < cost_keep:
        out[D_ACTION] = SPLIT
        out[D_EXTRA] = extra + h_two
        out[D_RIGHT] = m_r + h_right
        out[D_SPLIT] = cost_per
        out[D_SHRUNK] = n_shrunk
        return
    out[D_SPLIT] = min(cost_all, cost_per)
    if h > 0:  # keep the others whole, but the huge straddlers are split all the same
        for r in range(b, b + n):
            if flags[r] == 1 and not half_area(lower[r, 0], lower[r, 1], lower[r, 2], upper[r, 0], upper[r, 1],
                                               upper[r, 2]) > huge_area:
                flags[r] = 0
        out[D_ACTION] = SPLIT
        out[D_EXTRA] = h_two
        out[D_RIGHT] = n_dr + n_or + h_right
        return
    out[D_ACTION] = KEEP
    out[D_RIGHT] = n_dr + n_or


@kernel
def object_plane(lower, upper, b, n, cb, k):
    """The cheapest of the ``k - 1`` inner boundaries of ``k`` equal centroid bins per axis (binned
    SAH of the plain object split, Wald 2007): ``(axis, plane2, cost)``, axis -1 when none
    separates the centroids. The rows are binned once for all three axes in vector code
    (``kernels.bins.accumulate_xyz_bins``: bins ``floor((l + u - cb) k / extent)`` clamped in
    float, boxes as rows of ``-lower, upper``), then each axis's boundaries are costed from its
    bins' boxes as before."""
    best = np.inf
    best_axis = -1
    best_plane = np.float32(0)
    rb = np.empty(6, np.float32)
    lb = np.empty(6, np.float32)
    rows = np.empty((3, k, 8), np.float32)
    counts = np.empty((3, k), np.int64)
    scales = np.zeros(4, np.float32)  # 0: an axis of no centroid extent, not binned
    for a in range(3):
        ext = cb[3 + a] - cb[a]
        if ext > 0:
            scales[a] = np.float32(k) / ext
    clear_row_bins(rows, counts, k)
    accumulate_xyz_bins(lower, upper, b, b + n, cb, scales, k, rows, counts)
    bins = np.empty((k, 6), np.float32)
    for a in range(3):
        ext = cb[3 + a] - cb[a]
        if not ext > 0:
            continue
        for j in range(k):
            box_from_row(rows[a, j], bins[j])
        for j in range(1, k):  # boundary j: bins [0, j) left
            clear_bounds(lb)
            clear_bounds(rb)
            nl = 0
            for i in range(j):
                nl += counts[a, i]
                grow_box(lb, bins[i, 0], bins[i, 1], bins[i, 2], bins[i, 3], bins[i, 4], bins[i, 5])
            for i in range(j, k):
                grow_box(rb, bins[i, 0], bins[i, 1], bins[i, 2], bins[i, 3], bins[i, 4], bins[i, 5])
            if nl == 0 or nl == n:
                continue
            cost = box_area(lb) * nl + box_area(rb) * (n - nl)
            if cost < best:
                best = cost
                best_axis = a
                best_plane = cb[a] + ext * (np.float32(j) / np.float32(k))
    return best_axis, best_plane, best


@kernel
def spatial_plane(lower, upper, face, vertices, faces, b, n, n_planes):
    """The cheapest of ``n_planes`` spatial bins over the box of rows ``[b, b + n)`` (triangles
    clipped into the bins, as the SBVH's spatial splits; ``sbvh.spatial_bins``): ``(axis,
    plane2)``, the plane doubled, axis -1 when no plane leaves references on both sides."""
    gb = np.empty(6, np.float32)
    rows_box(lower, upper, b, b + n, gb)
    sscratch = new_spatial_scratch(n_planes)
    spatial_bins(lower, upper, face, faces, vertices, b, b + n, gb[:3], gb[3:], n_planes, sscratch, np.int32(-1))
    sa, sk, _ = spatial_sweep(n, n_planes, sscratch)
    if sa < 0:
        return -1, np.float32(0)
    return sa, sscratch[3][sa, sk] * np.float32(2)


@kernel
def decide_group(lower, upper, face, vertices, faces, b, n, cb, t_max, mode, huge, shrink, aside, n_planes, flags,
                 boxes, out, trial):
    """Steps 1-4 for group ``[b, b + n)``: FINAL when it holds at most ``t_max`` references;
    otherwise the candidate planes are evaluated (:func:`evaluate_plane`) and the cheapest
    outcome wins (``min(cost_keep, cost_split)``, the sides' ``A N`` sums): Bonsai's midpoint of
    the widest centroid axis, and with ``n_planes > 0`` the best of ``n_planes`` object bins over
    the centroid bounds and the best of ``n_planes`` spatial bins over the group's box (triangles
    clipped into the bins, as the SBVH's spatial splits; ``sbvh.spatial_bins``). ``trial`` is a
    scratch row like ``out``."""
    for k in range(N_DEC):
        out[k] = 0.0
    out[D_ACTION] = FINAL
    if n <= t_max:
        return
    cand_axis = np.full(3, -1, np.int64)
    cand_plane = np.zeros(3, np.float32)
    cand_axis[0], cand_plane[0] = midpoint_plane(cb)
    if cand_axis[0] < 0:
        # all centroids in one point: the group stays whole, as in Bonsai (a spatial plane would
        # cut every straddler of a star of triangles about that point, level after level)
        return
    if n_planes > 0:
        oa, op, _ = object_plane(lower, upper, b, n, cb, n_planes)
        cand_axis[1] = oa
        cand_plane[1] = op
        cand_axis[2], cand_plane[2] = spatial_plane(lower, upper, face, vertices, faces, b, n, n_planes)
    best = np.inf
    best_c = -1
    last = -1
    for c in range(3):
        if cand_axis[c] < 0:
            continue
        evaluate_plane(lower, upper, face, vertices, faces, b, n, cand_axis[c], cand_plane[c], mode, huge, shrink,
                       aside, flags, boxes, trial)
        last = c
        if trial[D_ACTION] == FINAL:
            continue
        cost = trial[D_SPLIT] if trial[D_ACTION] == SPLIT else trial[D_KEEP]
        if cost < best:
            best = cost
            best_c = c
            for k in range(N_DEC):
                out[k] = trial[k]
    if best_c >= 0 and best_c != last:  # the flags are those of the last plane evaluated: redo the best
        evaluate_plane(lower, upper, face, vertices, faces, b, n, cand_axis[best_c], cand_plane[best_c], mode, huge,
                       shrink, aside, flags, boxes, out)


@parallel_kernel
def decide_level(lower, upper, face, vertices, faces, groups, groups_cb, sel, t_max, mode, huge, shrink, aside,
                 n_planes, flags, out):
    """``decide_group`` for the groups ``sel`` (int64 indices into the level's ``groups``
    ``(b, n, cap)`` and ``groups_cb``) that lie in one segment; row ``g`` of ``out`` (the level's
    decisions, at least ``N_DEC`` columns) gets group ``g``'s ``N_DEC`` decisions."""
    n_g = sel.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            j = next_task(counter, n_g)
            if j < 0:
                break
            g = sel[j]
            boxes = np.empty((10, 6), np.float32)
            trial = np.empty(N_DEC, np.float64)
            decide_group(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], groups_cb[g], t_max, mode,
                         huge, shrink, aside, n_planes, flags, boxes, out[g], trial)


@parallel_kernel
def decide_level_planes(lower, upper, face, vertices, faces, groups, groups_cb, sel, t_max, mode, huge, shrink,
                        aside, n_planes, flags, cand_flags, out):
    """``decide_level`` for a level with ``n_planes > 0`` candidate planes: the same decisions
    (those of ``decide_group``), with the work spread over (group, candidate) pairs rather than
    groups, since these are the top levels, of one to a few large groups. Three steps, each a
    ``prange``: the candidate planes (midpoint and object bins in one task, spatial bins in
    another), the evaluation of each candidate on its own flags (``cand_flags (3, rows)`` uint8
    scratch), then the cheapest per group and its flags copied to ``flags``. ``sel`` and ``out``
    as for :func:`decide_level`; the candidates and trials are kept by position in ``sel``."""
    n_g = sel.shape[0]
    cand_axis = np.full((n_g, 3), -1, np.int64)
    cand_plane = np.zeros((n_g, 3), np.float32)
    n_task = 2 * n_g
    counter = new_counter()
    for _w in prange(workers(n_task)):  # 1. the candidate planes
        while True:
            task = next_task(counter, n_task)
            if task < 0:
                break
            j = task // 2
            g = sel[j]
            b = groups[g, 0]
            n = groups[g, 1]
            if n <= t_max:
                continue
            cb = groups_cb[g]
            if task % 2 == 1:  # the spatial bins, the longer task, go first
                a0, p0 = midpoint_plane(cb)
                cand_axis[j, 0] = a0
                cand_plane[j, 0] = p0
                oa, op, _ = object_plane(lower, upper, b, n, cb, n_planes)
                cand_axis[j, 1] = oa
                cand_plane[j, 1] = op
            else:
                cand_axis[j, 2], cand_plane[j, 2] = spatial_plane(lower, upper, face, vertices, faces, b, n, n_planes)
    trials = np.zeros((n_g, 3, N_DEC), np.float64)
    n_task = 3 * n_g
    counter = new_counter()
    for _w in prange(workers(n_task)):  # 2. each candidate on its own flags
        while True:
            task = next_task(counter, n_task)
            if task < 0:
                break
            j = task // 3
            g = sel[j]
            c = 2 - task % 3  # the spatial candidate, the longest to evaluate, first
            # all centroids in one point: the group stays whole (see decide_group)
            if groups[g, 1] <= t_max or cand_axis[j, 0] < 0 or cand_axis[j, c] < 0:
                continue
            boxes = np.empty((10, 6), np.float32)
            evaluate_plane(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], cand_axis[j, c],
                           cand_plane[j, c], mode, huge, shrink, aside, cand_flags[c], boxes, trials[j, c])
    for j in prange(n_g):  # 3. the cheapest, chosen as decide_group does (first of equal costs)
        g = sel[j]
        for k in range(N_DEC):
            out[g, k] = 0.0
        out[g, D_ACTION] = FINAL
        if groups[g, 1] <= t_max or cand_axis[j, 0] < 0:
            continue
        best = np.inf
        best_c = -1
        for c in range(3):
            if cand_axis[j, c] < 0 or trials[j, c, D_ACTION] == FINAL:
                continue
            cost = trials[j, c, D_SPLIT] if trials[j, c, D_ACTION] == SPLIT else trials[j, c, D_KEEP]
            if cost < best:
                best = cost
                best_c = c
        if best_c >= 0:
            for k in range(N_DEC):
                out[g, k] = trials[j, best_c, k]
            for r in range(groups[g, 0], groups[g, 0] + groups[g, 1]):
                flags[r] = cand_flags[best_c, r]


@kernel
def _split_row(lower, upper, face, vertices, faces, r, axis, p, pieces, q_lower, q_upper, q_face, q, q_end):
    """Split straddler ``r`` of a splitting group; returns ``(goes_left, q)``.

    With parts on both sides the row becomes its part below the plane (it goes left) and its part
    above is written to row ``q`` of the ``q_*`` arrays (behind the group, or the right set's new
    segment), ``q`` advancing; with one part the row takes that part's box and goes to its side.
    Raises if row ``q`` lies at or past ``q_end``, the end of the room planned for the pieces (a
    decision whose flags and split count disagree: a bug, never a write into the next group)."""
    lok, rok = split_reference(vertices, faces, face[r], axis, p, lower[r], upper[r], pieces)
    s = 0 if lok else 1
    if lok or rok:
        for k in range(3):
            lower[r, k] = pieces[s, k]
            upper[r, k] = pieces[s, 3 + k]
    if lok and rok:
        if q >= q_end:
            raise RuntimeError("split partition: more split pieces than the room planned for them")
        for k in range(3):
            q_lower[q, k] = pieces[1, k]
            q_upper[q, k] = pieces[1, 3 + k]
        q_face[q] = face[r]
        return True, q + 1
    return lok, q


@kernel
def _copy_row(lower, upper, face, r, d_lower, d_upper, d_face, q):
    for k in range(3):
        d_lower[q, k] = lower[r, k]
        d_upper[q, k] = upper[r, k]
    d_face[q] = face[r]


@kernel
def apply_group(lower, upper, face, vertices, faces, b, n, cap, action, axis, plane2, flags, children, children_cb):
    """Carry out a KEEP or SPLIT of group ``[b, b + n)`` in its slice ``[b, b + cap)`` (the split
    fits); writes the two children as ``(b, n, cap)`` rows and their centroid bounds."""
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
        q = b + n
        i = b
        j = b + n - 1
        while True:
            while i <= j:
                if lower[i, axis] < p < upper[i, axis] and flags[i] == 1:
                    left, q = _split_row(lower, upper, face, vertices, faces, i, axis, p, pieces, lower, upper, face, q,
                                         b + cap)
                else:
                    left = lower[i, axis] + upper[i, axis] < plane2
                if not left:
                    break
                i += 1
            while j > i:
                if lower[j, axis] < p < upper[j, axis] and flags[j] == 1:
                    left, q = _split_row(lower, upper, face, vertices, faces, j, axis, p, pieces, lower, upper, face, q,
                                         b + cap)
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


@kernel
def apply_group_out(lower, upper, face, vertices, faces, b, n, cap, axis, plane2, flags, d_lower, d_upper,
                    d_face, d, d_cap, children, children_cb):
    """Carry out the SPLIT of a group whose split does not fit in its slice: the left set stays at
    the front of the slice ``[b, b + cap)`` and keeps all of it (the right set's old rows are its
    free space); the right set (right-only rows and the upper parts of split rows) is written to
    rows ``[d, d + d_cap)`` of the new segment ``d_*`` (the slides' "allocate more memory for the
    right set + 20 %"). One stable pass: rows keep their order on both sides."""
    p = plane2 * np.float32(0.5)
    pieces = np.empty((2, 6), np.float32)
    w = b
    q = d
    for r in range(b, b + n):
        if lower[r, axis] < p < upper[r, axis] and flags[r] == 1:
            left, q = _split_row(lower, upper, face, vertices, faces, r, axis, p, pieces, d_lower, d_upper, d_face, q,
                                 d + d_cap)
        else:
            left = lower[r, axis] + upper[r, axis] < plane2
        if left:
            if w != r:
                _copy_row(lower, upper, face, r, lower, upper, face, w)
            w += 1
        else:
            if q >= d + d_cap:
                raise RuntimeError("split partition: a right set larger than the room planned for it")
            _copy_row(lower, upper, face, r, d_lower, d_upper, d_face, q)
            q += 1
    centroid_bounds(lower, upper, b, w, children_cb[0])
    centroid_bounds(d_lower, d_upper, d, q, children_cb[1])
    children[0, 0] = b
    children[0, 1] = w - b
    children[0, 2] = cap
    children[1, 0] = d
    children[1, 1] = q - d
    children[1, 2] = d_cap


@parallel_kernel
def apply_level(lower, upper, face, vertices, faces, groups, sel, decisions, out_b, out_cap, flags, d_lower, d_upper,
                d_face, children, children_cb):
    """``apply_group`` (or ``apply_group_out`` where ``out_b >= 0``: the right set goes to the new
    segment ``d_*`` at ``out_b``, ``out_cap`` rows) for the groups ``sel`` of a level (indices into
    its arrays, as for :func:`decide_level`) that lie in one segment and are split (action KEEP or
    SPLIT); group ``g``'s children go to rows ``2 g, 2 g + 1`` of ``children`` and
    ``children_cb``."""
    n_g = sel.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            j = next_task(counter, n_g)
            if j < 0:
                break
            g = sel[j]
            a = int(decisions[g, D_ACTION])
            if a == FINAL:
                continue
            if out_b[g] >= 0:
                apply_group_out(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], groups[g, 2],
                                int(decisions[g, D_AXIS]), np.float32(decisions[g, D_PLANE]), flags, d_lower, d_upper,
                                d_face, out_b[g], out_cap[g], children[2 * g:2 * g + 2], children_cb[2 * g:2 * g + 2])
            else:
                apply_group(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], groups[g, 2], a,
                            int(decisions[g, D_AXIS]), np.float32(decisions[g, D_PLANE]), flags,
                            children[2 * g:2 * g + 2], children_cb[2 * g:2 * g + 2])


@kernel
def compact_in_place(rows, src_b, n, dst_b):
    """Move the groups ``(src_b[g], n[g])`` of one segment of 32-byte rows to ``dst_b[g]``, in
    order; every ``dst_b[g] <= src_b[g]`` and groups are given by increasing position, so each
    move goes down over rows already moved or its own (copied forwards, a row at a time)."""
    for g in range(src_b.shape[0]):
        s, d = src_b[g], dst_b[g]
        if s == d:
            continue
        for k in range(n[g]):
            copy_row(rows, s + k, rows, d + k)


@parallel_kernel
def copy_groups(rows, src_b, n, d_rows, dst_b):
    """Copy the groups ``(src_b[g], n[g])`` of 32-byte rows to ``dst_b[g]`` of ``d_rows`` (disjoint
    ranges)."""
    n_g = src_b.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_g)):
        while True:
            g = next_task(counter, n_g)
            if g < 0:
                break
            s, d = src_b[g], dst_b[g]
            d_rows[d:d + n[g]] = rows[s:s + n[g]]


@parallel_kernel
def set_aside(rows, gb, gn, huge, out):
    """Move the 32-byte rows of each group ``(gb[g], gn[g])`` whose box has more than ``huge`` times
    the half area of the group's box behind the others; ``out[g]`` = how many."""
    for g in prange(gb.shape[0]):
        b, n = gb[g], gn[g]
        box = np.empty(ROW, np.float32)
        row_union(rows, b, b + n, box)
        limit = huge * half_area(-box[0], -box[1], -box[2], box[4], box[5], box[6])
        j = b + n
        i = b
        while i < j:
            if half_area(-rows[i, 0], -rows[i, 1], -rows[i, 2], rows[i, 4], rows[i, 5], rows[i, 6]) > limit:
                j -= 1
                row_swap(rows, i, j)
            else:
                i += 1
        out[g] = b + n - j


class Partition:
    """The result of :func:`split_partition`: the references as 32-byte rows (``(R, 8)`` float32,
    ``kernels/bins.py``), compact (the groups tile ``[0, R)``), the final groups as ``(G, 2)`` rows
    ``(b, n)``, and statistics. ``lower``, ``upper``, ``face`` (``(R, 3)`` float32 twice, ``(R,)``
    int32): the same references unpacked, made on first use."""

    def __init__(self, rows, groups, stats):
        self.rows, self.groups, self.stats = rows, groups, stats
        self._refs = None

    def references(self):
        """``(lower, upper, face)`` unpacked from ``rows`` (new arrays, made once)."""
        if self._refs is None:
            n = self.rows.shape[0]
            lower, upper = aligned_empty((n, 3), np.float32), aligned_empty((n, 3), np.float32)
            face = aligned_empty(n, np.int32)
            unpack_rows(self.rows, lower, upper, face)
            self._refs = (lower, upper, face)
        return self._refs

    lower = property(lambda self: self.references()[0])
    upper = property(lambda self: self.references()[1])
    face = property(lambda self: self.references()[2])


class _Ledger:
    """Bytes of the arrays a build holds: current, peak and cumulative (every allocation added)."""

    def __init__(self, start: int = 0):
        self.now = self.peak = int(start)
        self.allocated = 0

    def alloc(self, nbytes: int):
        self.now += int(nbytes)
        self.allocated += int(nbytes)
        self.peak = max(self.peak, self.now)

    def free(self, nbytes: int):
        self.now -= int(nbytes)


@kernel
def by_segment(level, n_segs):
    """A level's groups by segment: ``(order, start)``, int64, where the groups that lie in
    segment ``s`` are ``order[start[s]:start[s + 1]]`` (ascending)."""
    start = np.zeros(n_segs + 1, np.int64)
    for g in range(level.shape[0]):
        start[level[g, 0] + 1] += 1
    for s in range(n_segs):
        start[s + 1] += start[s]
    fill = start[:n_segs].copy()
    order = np.empty(level.shape[0], np.int64)
    for g in range(level.shape[0]):
        s = level[g, 0]
        order[fill[s]] = g
        fill[s] += 1
    return order, start


def _segments(level: np.ndarray, n_segs: int):
    """``(segment, groups)`` for every segment that a level's groups lie in: their rows of the
    level (int64, ascending)."""
    order, start = by_segment(level, n_segs)
    return [(s, order[start[s]:start[s + 1]]) for s in range(n_segs) if start[s + 1] > start[s]]


@kernel
def plan_level(groups, dec, total, cap_total, growth, out_b, out_cap):
    """Between a level's decisions and their execution, for its groups ``(b, n, cap)``: the hard
    cap (splits in group order while the total of references stays within ``cap_total``, the rest
    become KEEP in ``dec``), and for every split whose slice is too small for it the rows of its
    right set in the new segment (``out_b`` their start there, -1 for the other groups;
    ``out_cap`` the room, the right set plus ``growth``). Returns ``(total, rows of the new
    segment, splits, keeps, huge straddlers kept, one-piece shrinks)``."""
    n_g = groups.shape[0]
    extra = 0
    for g in range(n_g):
        if int(dec[g, D_ACTION]) == SPLIT:
            extra += int(dec[g, D_EXTRA])
    if total + extra <= cap_total:
        total += extra  # all fit (the common case)
    else:
        for g in range(n_g):
            if int(dec[g, D_ACTION]) == SPLIT:
                x = int(dec[g, D_EXTRA])
                if total + x > cap_total:
                    dec[g, D_ACTION] = KEEP
                else:
                    total += x
    rows = n_split = n_keep = n_huge = n_shrunk = 0
    for g in range(n_g):
        a = int(dec[g, D_ACTION])
        out_b[g] = -1
        out_cap[g] = 0
        if a == SPLIT:
            n_split += 1
            n_huge += int(dec[g, D_HUGE])
            n_shrunk += int(dec[g, D_SHRUNK])
            if groups[g, 1] + int(dec[g, D_EXTRA]) > groups[g, 2]:
                need = int(dec[g, D_RIGHT])
                room = max(need, int(np.ceil(need * (1.0 + growth))))
                out_b[g] = rows
                out_cap[g] = room
                rows += room
        elif a == KEEP:
            n_keep += 1
    return total, rows, n_split, n_keep, n_huge, n_shrunk


@kernel
def next_level(level, dec, out_b, new_seg, children, children_cb):
    """The next level's groups ``(segment, b, n, cap)`` and centroid bounds: the two children of
    every group of ``level`` that was split (a right set moved out lies in segment ``new_seg``),
    in order; and the groups that became final, ``(segment, b, n)``."""
    n_g = level.shape[0]
    n_fin = 0
    for g in range(n_g):
        if int(dec[g, D_ACTION]) == FINAL:
            n_fin += 1
    nxt = np.empty((2 * (n_g - n_fin), 4), np.int64)
    nxt_cb = np.empty((2 * (n_g - n_fin), 6), np.float32)
    done = np.empty((n_fin, 3), np.int64)
    k = 0
    f = 0
    for g in range(n_g):
        if int(dec[g, D_ACTION]) == FINAL:
            for c in range(3):
                done[f, c] = level[g, c]
            f += 1
            continue
        for side in range(2):
            nxt[k, 0] = new_seg if (side == 1 and out_b[g] >= 0) else level[g, 0]
            for c in range(3):
                nxt[k, 1 + c] = children[2 * g + side, c]
            for c in range(6):
                nxt_cb[k, c] = children_cb[2 * g + side, c]
            k += 1
    return nxt, nxt_cb, done


def _segment(rows: int, ledger: _Ledger, packed: bool):
    """A segment of ``rows`` rows: ``[rows (n, 8), flags]`` when ``packed`` (32-byte rows, the
    one-pass levels), else ``[lower, upper, face, flags]``."""
    ledger.alloc(rows * (PACKED_ROW_BYTES if packed else ROW_BYTES))
    flags = aligned_empty(-(-rows // 8) * 8, np.uint8)  # padded: split_pass reads it by words
    flags.fill(0)
    if packed:
        return [aligned_empty((rows, ROW), np.float32), flags]
    return [aligned_empty((rows, 3), np.float32), aligned_empty((rows, 3), np.float32), aligned_empty(rows, np.int32),
            flags]


def _pack_segments(segs, ledger: _Ledger) -> int:
    """Turn every segment of ``(n, 3)`` arrays into one of 32-byte rows (its flags kept): once, at
    the first one-pass level after levels that decided and then applied (or at the end). Returns
    the rows packed."""
    packed = 0
    for k, (lo, hi, fc, fl) in enumerate(segs):
        rows = aligned_empty((fc.shape[0], ROW), np.float32)
        pack_rows(lo, hi, fc, rows)
        ledger.alloc(rows.nbytes)
        ledger.free(fc.shape[0] * REF_BYTES)
        segs[k] = [rows, fl]
        packed += fc.shape[0]
    return packed


def split_partition(refs, geometry, t_max: int, growth: float, max_references: float, mode="per_reference",
                    huge: float = np.inf, shrink: bool = False, aside: bool = False, n_planes: int = 0,
                    plane_levels: int = 1 << 30, one_pass: bool = True) -> Partition:
    """Run the SAH guided split partition over ``refs`` until groups hold at most ``t_max``
    references (see the module docstring); ``mode``, ``huge`` and ``shrink`` as in
    :func:`decide_group` (``mode`` a key of ``MODES``, or True / False for per_reference / all).

    ``one_pass``: the levels with the midpoint plane alone and no huge rows set aside are
    partitioned first and decided on their straddlers (``split_pass.py``: one pass over the rows
    per level instead of four); False decides and then applies (:func:`decide_level`,
    :func:`apply_level`), the reference the tests compare with. Both give groups of the same
    references; the rows within a group come in another order."""
    from .split_pass import N_PASS, finish_level, pass_level
    if isinstance(mode, bool):
        mode = "per_reference" if mode else "all"
    mode_i = MODES[mode]
    n0 = refs.face.shape[0]
    cap_total = max(n0, int(math.floor(max_references * n0)))
    capacity = max(n0, min(cap_total, int(math.ceil((1.0 + growth) * n0))))
    # the caller's references stay alive during the build: they are counted too
    ledger = _Ledger(n0 * REF_BYTES)
    def one_pass_level(k):  # whether level k (from 1) partitions first and decides on the straddlers
        return one_pass and not aside and (int(n_planes) if k <= plane_levels else 0) == 0

    # the one-pass levels work on 32-byte rows, the others on (n, 3) arrays; the segments are
    # packed once, at the first one-pass level (the first, unless candidate planes come first)
    packed = one_pass_level(1)
    repacked = 0
    segs = [_segment(capacity, ledger, packed)]
    if packed:
        pack_rows(refs.lower, refs.upper, refs.face, segs[0][0])
    else:
        lower, upper, face, _ = segs[0]
        lower[:n0], upper[:n0], face[:n0] = refs.lower, refs.upper, refs.face
    vertices, faces = geometry
    cb = np.empty(6, np.float32)
    centroid_bounds(refs.lower, refs.upper, 0, n0, cb)
    level = np.array([[0, 0, n0, capacity]], np.int64)  # rows (segment, b, n, cap)
    level_cb = cb[None].copy()
    ledger.alloc(level.nbytes + level_cb.nbytes)  # the level's arrays, of every level, are counted too
    final_groups = []  # rows (segment, b, n) that no longer change
    total = n0
    n_split = n_keep = growths = levels = n_huge = n_shrunk = 0
    grown_rows = n_straddlers = straddler_bytes = 0
    while level.shape[0]:
        levels += 1
        planes = int(n_planes) if levels <= plane_levels else 0
        fused = one_pass_level(levels)
        if fused and not packed:
            repacked += _pack_segments(segs, ledger)
            packed = True
        n_g = level.shape[0]
        dec = np.zeros((n_g, N_PASS), np.float64)
        side = np.empty((n_g, 4, 6), np.float32) if fused else None
        ranges = np.ascontiguousarray(level[:, 1:4])
        out_b = np.empty(n_g, np.int64)
        out_cap = np.empty(n_g, np.int64)
        children = np.zeros((2 * n_g, 3), np.int64)
        children_cb = np.empty((2 * n_g, 6), np.float32)
        scratch = sum(a.nbytes for a in (dec, ranges, out_b, out_cap, children, children_cb)) + (side.nbytes if fused else 0)
        ledger.alloc(scratch)
        parts = _segments(level, len(segs))
        pieces, piece_bytes = [], []  # one_pass: per segment, the straddlers' clipped parts (pass_level's result)
        # 1. decide every group (one_pass: partition by centroid and decide on the straddlers)
        for s, idx in parts:  # the level's arrays, read and written at the rows of the segment's groups
            *refs_s, fl = segs[s]
            args = (*refs_s, vertices, faces, ranges, level_cb, idx, t_max, mode_i, float(huge), bool(shrink))
            if fused:
                pieces.append(pass_level(*args, fl, dec, side))
                piece_bytes.append(sum(a.nbytes for a in pieces[-1]))
                ledger.alloc(piece_bytes[-1])
                n_straddlers += int(pieces[-1][0].shape[0])
                straddler_bytes += piece_bytes[-1]
            elif planes > 0:
                cand_flags = np.zeros((3, fl.shape[0]), np.uint8)
                ledger.alloc(cand_flags.nbytes)
                decide_level_planes(*args, bool(aside), planes, fl, cand_flags, dec)
                ledger.free(cand_flags.nbytes)
                del cand_flags
            else:
                decide_level(*args, bool(aside), 0, fl, dec)
        # 2. the reference cap, the counts and the room of the right sets that need a new segment
        total, seg_rows, k_split, k_keep, k_huge, k_shrunk = plan_level(ranges, dec, total, cap_total,
                                                                         float(growth), out_b, out_cap)
        n_split += k_split
        n_keep += k_keep
        n_huge += k_huge
        n_shrunk += k_shrunk
        new_seg = -1
        if seg_rows > 0:
            growths += 1
            segs.append(_segment(int(seg_rows), ledger, packed))
            grown_rows += int(seg_rows)
            new_seg = len(segs) - 1
        # 3. carry the decisions out (FINAL groups are skipped by the kernels)
        *dest, _ = segs[new_seg] if new_seg >= 0 else segs[0]
        for q, (s, idx) in enumerate(parts):
            *refs_s, fl = segs[s]
            if fused:
                finish_level(*refs_s, ranges, idx, dec, out_b, out_cap, fl, side, *pieces[q], *dest, children,
                             children_cb)
                ledger.free(piece_bytes[q])
            else:
                apply_level(*refs_s, vertices, faces, ranges, idx, dec, out_b, out_cap, fl, *dest, children,
                            children_cb)
        # 4. the next level: the children of the groups that were split; the others are final
        old = level.nbytes + level_cb.nbytes
        level, level_cb, done = next_level(level, dec, out_b, new_seg, children, children_cb)
        ledger.alloc(level.nbytes + level_cb.nbytes + done.nbytes)
        ledger.free(old + scratch)
        final_groups.append(done)
    # gather the groups into one compact array of rows: in place in the first segment when they fit
    if not packed:
        repacked += _pack_segments(segs, ledger)
    groups = np.concatenate(final_groups)  # every level appends its final groups, the first too
    groups = groups[np.lexsort((groups[:, 1], groups[:, 0]))]  # by segment, then position
    sizes = groups[:, 2]
    r_total = int(sizes.sum())
    dst = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    first = groups[:, 0] == 0
    if r_total <= capacity:
        result_bytes = capacity * ROW * 4  # the first segment's rows, less its flags
        out_rows = segs[0][0]
        compact_in_place(out_rows, np.ascontiguousarray(groups[first, 1]), np.ascontiguousarray(sizes[first]),
                         np.ascontiguousarray(dst[first]))
        rest = ~first
    else:
        result_bytes = r_total * ROW * 4
        ledger.alloc(result_bytes)
        out_rows = aligned_empty((r_total, ROW), np.float32)
        rest = np.ones(len(groups), bool)
    for s in np.unique(groups[rest, 0]):
        idx = np.flatnonzero(rest & (groups[:, 0] == s))
        copy_groups(segs[s][0], np.ascontiguousarray(groups[idx, 1]), np.ascontiguousarray(sizes[idx]), out_rows,
                    np.ascontiguousarray(dst[idx]))
    n_aside = 0
    if aside and huge < np.inf and len(groups):
        # every huge row of a final group becomes a group of its own (moved behind the others)
        gb_ = np.ascontiguousarray(dst)
        hs = np.zeros(len(groups), np.int64)
        set_aside(out_rows, gb_, np.ascontiguousarray(sizes), float(huge), hs)
        n_aside = int(hs.sum())
        rows = []
        for b_, n_, h_ in zip(gb_.tolist(), sizes.tolist(), hs.tolist()):
            if n_ - h_ > 0:
                rows.append((b_, n_ - h_))
            rows.extend((b_ + n_ - h_ + i, 1) for i in range(h_))
        dst, sizes = (np.array([x[k] for x in rows], np.int64) for k in (0, 1))
    stats = {"references_after_partition": r_total, "huge_set_aside": n_aside, "split_steps": n_split, "plain_steps": n_keep,
             "partition_levels": levels, "growths": growths, "grown_rows": grown_rows,
             "reference_capacity": int(capacity), "rows_repacked": int(repacked), "huge_straddlers_kept": n_huge, "one_piece_shrunk": n_shrunk,
             "partition_peak_bytes": int(ledger.peak), "partition_allocated_bytes": int(ledger.allocated),
             "partition_result_bytes": int(result_bytes), "straddlers_clipped": n_straddlers,
             "straddler_bytes": straddler_bytes}
    segs.clear()
    groups_out = np.ascontiguousarray(np.column_stack([dst, sizes]))
    return Partition(out_rows[:r_total], groups_out, stats)
