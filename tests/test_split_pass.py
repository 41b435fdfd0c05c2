"""The one-pass levels of BonsaiS's split partition (``builders/split_pass.py``) against the
decide-then-apply levels (``split_partition(..., one_pass=False)``: a full scan of the rows to
decide, then the partition), and its kernels against numpy."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, scene_path, triangle_soup

from bonsai_bvh.builders.common import References
from bonsai_bvh.builders.split_partition import split_partition
from bonsai_bvh.kernels.aabb import face_references


def _groups(part):
    """Each final group's rows ``(face, lower xyz, upper xyz)``, sorted: what a group holds, whatever
    the order of its rows."""
    out = []
    for b, n in part.groups:
        rows = np.column_stack([part.face[b:b + n].astype(np.float64), part.lower[b:b + n], part.upper[b:b + n]])
        out.append(rows[np.lexsort(rows.T[::-1])])
    return out


def _pack(lo, hi, fc):
    """The 32-byte rows of ``kernels/bins.py`` that the one-pass kernels work on."""
    rows = np.zeros((len(fc), 8), np.float32)
    rows[:, :3], rows[:, 4:7] = -lo, hi
    rows.view(np.int32)[:, 3] = fc
    return rows


def _unpack(rows):
    return -rows[:, :3], rows[:, 4:7].copy(), rows.view(np.int32)[:, 3].copy()


def _both(v, f, t, growth=0.2, max_references=2.0, loose=0.0, **kw):
    """Both paths on the mesh's references; ``loose`` > 0 grows every reference box by that fraction
    of its extent on each side (a box larger than its triangle: a straddler may then have its
    triangle on one side only, and splitting shrinks it to one piece)."""
    parts = []
    for one_pass in (False, True):
        lo, hi, fc = face_references(v, f)
        if loose:
            ext = hi - lo
            lo, hi = (lo - loose * ext).astype(np.float32), (hi + loose * ext).astype(np.float32)
        parts.append(split_partition(References(lo, hi, fc), (v, f), t, growth, max_references, one_pass=one_pass,
                                     **kw))
    return parts


def _assert_same(a, b, n_faces, plane_groups=0):
    ga, gb = _groups(a), _groups(b)
    assert len(ga) == len(gb)
    np.testing.assert_array_equal(a.groups, b.groups)  # same sizes at the same places
    for x, y in zip(ga, gb):
        np.testing.assert_array_equal(x, y)
    # the same splits, growths, levels and bytes, but for the one pass's boxes of the sides (4 x 6
    # float32 per group of every level, counted with the level's arrays)
    by = ("partition_allocated_bytes", "partition_peak_bytes", "straddlers_clipped", "straddler_bytes", "rows_repacked")
    assert {k: v for k, v in a.stats.items() if k not in by} == {k: v for k, v in b.stats.items() if k not in by}
    extra = b.stats["partition_allocated_bytes"] - a.stats["partition_allocated_bytes"]
    # the levels hold 1 + 2 (splits + keeps) groups in all (every group not final has two
    # children); those of the levels with candidate planes (``plane_groups``) have no side boxes.
    # The one pass also holds each level's straddlers until its finish: 58 bytes a straddler (its
    # row, its clipped parts, two flags) and 8 per group (+ 1 per level), and every reference a
    # split adds was a straddler
    s = b.stats["straddlers_clipped"]
    assert s >= a.stats["references_after_partition"] - n_faces
    assert b.stats["straddler_bytes"] >= 58 * s + 8 * (1 + 2 * (a.stats["split_steps"] + a.stats["plain_steps"]))
    assert a.stats["straddlers_clipped"] == 0 and a.stats["straddler_bytes"] == 0
    # The decide-then-apply path holds (n, 3) arrays (29 bytes a row with its flag) and packs them
    # into 32-byte rows at the end (32 bytes a row allocated, 28 freed); the one pass holds rows
    # (33 bytes a row) from the start, or after the candidate planes' levels (then it packs the
    # segments made until then): every row it did not pack is 28 bytes fewer
    seg_rows = a.stats["reference_capacity"] + a.stats["grown_rows"]
    assert a.stats["rows_repacked"] == seg_rows
    assert (b.stats["rows_repacked"] > 0) == (plane_groups > 0)
    levels = 96 * (1 + 2 * (a.stats["split_steps"] + a.stats["plain_steps"]) - plane_groups)
    assert extra == levels + b.stats["straddler_bytes"] - 28 * (seg_rows - b.stats["rows_repacked"])
    assert b.stats["partition_peak_bytes"] >= n_faces * 28 + 33 * a.stats["reference_capacity"]
    assert b.stats["partition_peak_bytes"] <= a.stats["partition_peak_bytes"] + levels + b.stats[
        "straddler_bytes"] + 4 * seg_rows


CASES = {
    "mixed": (lambda: mixed_mesh(seed=2), dict(t=16, mode="mixed")),
    "soup-all": (lambda: triangle_soup(3000, seed=31, spread=20), dict(t=64, mode="all")),
    "soup-per-reference": (lambda: triangle_soup(3000, seed=31, spread=20), dict(t=64, mode="per_reference")),
    "grid-keeps": (lambda: grid_mesh(40, 40, z_amp=0.4, seed=5), dict(t=32, mode="mixed")),  # no split pays
    "huge-and-shrink": (lambda: triangle_soup(3000, seed=3, spread=20),
                        dict(t=64, mode="mixed", huge=0.5, shrink=True)),
    "no-growth-capped": (lambda: triangle_soup(3000, seed=4, spread=20),
                         dict(t=32, mode="mixed", growth=0.0, max_references=1.05)),
    "after-candidate-planes": (lambda: mixed_mesh(seed=5), dict(t=16, mode="mixed", n_planes=8, plane_levels=2)),
    "loose-boxes-all": (lambda: triangle_soup(2000, seed=8, spread=20), dict(t=32, mode="all", loose=0.4)),
    "loose-boxes-shrink": (lambda: triangle_soup(2000, seed=8, spread=20),
                           dict(t=32, mode="per_reference", shrink=True, loose=0.4)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_one_pass_partition_equals_decide_then_apply(case):
    """Every level partitioned first and decided on its straddlers gives the groups of the full
    decide-then-apply levels: the same references in each, the same statistics (splits, levels,
    growths, bytes). The cases cover the three split modes, huge straddlers kept whole, one-piece
    shrinking, growth into new segments and the reference cap, and levels after candidate planes."""
    make, kw = CASES[case]
    v, f = make()
    kw = dict(kw)
    a, b = _both(v, f, kw.pop("t"), **kw)
    if case == "grid-keeps":
        assert a.stats["split_steps"] == 0 and a.stats["plain_steps"] > 10
    else:
        assert a.stats["split_steps"] > 0, "the case should split"
    if case == "loose-boxes-shrink":
        assert a.stats["one_piece_shrunk"] > 10
    if case == "no-growth-capped":
        assert a.stats["references_after_partition"] <= 1.05 * len(f) and a.stats["growths"] > 0
    # the levels with candidate planes hold 1, 2, 4, ... groups: none is final that high up
    _assert_same(a, b, len(f), 2 ** kw["plane_levels"] - 1 if kw.get("n_planes") else 0)


def test_one_pass_partition_equals_decide_then_apply_on_a_real_scene():
    from bonsai_bvh.io import load_mesh

    m = load_mesh(scene_path("sponza_dabrovic.obj.gz"))
    v, f = np.ascontiguousarray(m.vertices, np.float32), np.ascontiguousarray(m.faces, np.int32)
    a, b = _both(v, f, 512, mode="mixed")
    assert a.stats["growths"] > 0 and a.stats["split_steps"] > 10
    _assert_same(a, b, len(f))


def test_marked_rows_finds_every_mark():
    """Eight flags at a time, any start and end: the rows marked 2 or 3, not those left at 0 or 1."""
    from bonsai_bvh.builders.split_pass import marked_rows

    rng = np.random.default_rng(4)
    flags = rng.choice(np.array([0, 1, 2, 3], np.uint8), 1000, p=[0.6, 0.3, 0.05, 0.05]).astype(np.uint8)
    flags[64:200] = 0
    for b, e in [(0, 1000), (3, 997), (7, 9), (8, 16), (64, 200), (63, 201), (500, 500), (999, 1000)]:
        np.testing.assert_array_equal(marked_rows(flags, b, e), b + np.flatnonzero(flags[b:e] >= 2))


def test_pass_group_partitions_by_centroid_and_bounds_the_disjoint_rows():
    """``pass_group``: rows ``[b, mid)`` have their centroid below the midpoint plane and the others
    not; the same rows as before; the straddlers marked and only they; the boxes and centroid
    bounds of the rows wholly on one side equal numpy's."""
    from bonsai_bvh.builders.split_pass import STRADDLER, pass_group
    from bonsai_bvh.kernels.rows import centroid_bounds, midpoint_plane

    v, f = mixed_mesh(seed=9)
    lo, hi, fc = face_references(v, f)
    n = len(fc)
    b, m = 37, n - 80  # a group inside the arrays
    cb = np.empty(6, np.float32)
    centroid_bounds(lo, hi, b, b + m, cb)
    axis, plane2 = midpoint_plane(cb)
    p = plane2 * np.float32(0.5)
    flags = np.zeros(-(-n // 8) * 8, np.uint8)
    flags[b + m:] = 1  # rows outside the group: never touched
    before = np.column_stack([fc[b:b + m], lo[b:b + m], hi[b:b + m]])
    rows = _pack(lo, hi, fc)
    side = np.empty((4, 6), np.float32)
    got_axis, got_plane, mid, n_dl, n_dr, n_st = pass_group(rows, b, m, cb, 8, flags, side)
    l2, h2, f2 = _unpack(rows)
    assert (got_axis, got_plane) == (axis, plane2)
    after = np.column_stack([f2[b:b + m], l2[b:b + m], h2[b:b + m]])
    key = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731
    np.testing.assert_array_equal(key(after), key(before))
    np.testing.assert_array_equal(l2[:b], lo[:b])
    np.testing.assert_array_equal(f2[b + m:], fc[b + m:])
    c = l2[b:b + m, axis] + h2[b:b + m, axis]
    assert (c[:mid - b] < plane2).all() and not (c[mid - b:] < plane2).any()
    strad = (l2[b:b + m, axis] < p) & (p < h2[b:b + m, axis])
    np.testing.assert_array_equal(flags[b:b + m] == STRADDLER, strad)
    assert n_st == strad.sum() > 0
    assert (flags[:b] == 0).all() and (flags[b + m:] == 1).all()
    left = np.arange(m) < mid - b
    for k, sel in ((0, left & ~strad), (1, ~left & ~strad)):
        assert sel.sum() == (n_dl, n_dr)[k] > 0
        rl, rh = l2[b:b + m][sel], h2[b:b + m][sel]
        np.testing.assert_array_equal(side[k], np.concatenate([rl.min(0), rh.max(0)]))
        cen = rl + rh
        np.testing.assert_array_equal(side[2 + k], np.concatenate([cen.min(0), cen.max(0)]))
    # a group of at most t_max references is left alone
    rows = _pack(lo, hi, fc)
    assert pass_group(rows, b, m, cb, m, flags, side)[0] == -1
    np.testing.assert_array_equal(_unpack(rows)[2], fc)


def test_finish_raises_beyond_the_planned_room():
    """A SPLIT whose marks ask for more pieces than the room planned for them (a builder bug)
    raises instead of writing into the next group's rows or past a new segment."""
    from bonsai_bvh.builders.split_pass import STRADDLER_SPLIT, finish_group, pass_group
    from bonsai_bvh.builders.split_partition import SPLIT
    from bonsai_bvh.kernels.clip import split_reference
    from bonsai_bvh.kernels.rows import centroid_bounds

    v, f = mixed_mesh(seed=11)
    lo, hi, fc = face_references(v, f)
    n = len(fc)
    room = 2
    for out in (False, True):
        size = n + room + 8
        l2, h2 = np.zeros((size, 3), np.float32), np.zeros((size, 3), np.float32)
        f2 = np.full(size, -1, np.int32)
        l2[:n], h2[:n], f2[:n] = lo, hi, fc
        flags = np.zeros(-(-size // 8) * 8, np.uint8)
        cb = np.empty(6, np.float32)
        centroid_bounds(l2, h2, 0, n, cb)
        side = np.empty((4, 6), np.float32)
        rows = _pack(l2, h2, f2)
        axis, plane2, mid, _, _, _ = pass_group(rows, 0, n, cb, 8, flags, side)
        l2, h2, f2 = _unpack(rows)
        marked = flags >= 2
        assert marked.sum() > 4
        flags[marked] = STRADDLER_SPLIT  # split them all, whatever the room
        st = np.flatnonzero(marked)
        parts = np.empty((st.size, 2, 6), np.float32)
        l_ok, r_ok = np.zeros(st.size, bool), np.zeros(st.size, bool)
        for t, r in enumerate(st):
            l_ok[t], r_ok[t] = split_reference(v, f, f2[r], axis, plane2 * np.float32(0.5), l2[r], h2[r], parts[t])
        children = np.zeros((2, 3), np.int64)
        ccb = np.empty((2, 6), np.float32)
        d_rows = np.full((12, 8), -1, np.int32).view(np.float32)
        if out:
            with pytest.raises(RuntimeError, match="than the room planned"):
                finish_group(rows, 0, n, n, SPLIT, mid, flags, side, st, parts, l_ok, r_ok, d_rows, 0, 8, children, ccb)
            assert (d_rows.view(np.int32) == -1).all()
        else:
            with pytest.raises(RuntimeError, match="more split pieces than the room"):
                finish_group(rows, 0, n, n + room, SPLIT, mid, flags, side, st, parts, l_ok, r_ok, d_rows, -1, 0,
                             children, ccb)
            assert (rows.view(np.int32)[n:, 3] == -1).all()  # nothing written past the group's slice


def test_split_row_equals_split_reference():
    """``split_row`` (a 32-byte row's face and box) gives the parts and flags of
    ``clip.split_reference`` (the face and box as arrays) on every axis, for planes through the
    box, on its faces and outside it, and for boxes smaller than their triangle's."""
    from bonsai_bvh.builders.split_pass import split_row
    from bonsai_bvh.kernels.clip import split_reference

    v, f = mixed_mesh(seed=13)
    lo, hi, fc = face_references(v, f)
    rng = np.random.default_rng(13)
    ext = hi - lo
    lo = (lo + 0.2 * ext * (rng.random(lo.shape) < 0.3)).astype(np.float32)  # some boxes cut short
    rows = _pack(lo, hi, fc)
    ints = rows.view(np.int32)
    got, want = np.empty((2, 6), np.float32), np.empty((2, 6), np.float32)
    n_two = 0
    for r in range(0, len(fc), 7):
        for axis in range(3):
            for p in (lo[r, axis], hi[r, axis], np.float32(0.5) * (lo[r, axis] + hi[r, axis]),
                      np.float32(lo[r, axis] + 0.3 * ext[r, axis]), np.float32(hi[r, axis] + 1)):
                a = split_row(v, f, rows, ints, r, axis, np.float32(p), got)
                b = split_reference(v, f, fc[r], axis, np.float32(p), lo[r], hi[r], want)
                assert a == b
                for k in (0, 1):
                    if a[k]:
                        np.testing.assert_array_equal(got[k], want[k])
                n_two += a[0] and a[1]
    assert n_two > 50


def test_groups_by_segment_equal_a_stable_sort():
    """``split_partition.by_segment`` (a counting sort of a level's groups by segment) against
    numpy's stable argsort, segments left empty included."""
    from bonsai_bvh.builders.split_partition import by_segment

    rng = np.random.default_rng(3)
    for n_g, n_segs in ((1, 1), (5, 1), (40, 3), (200, 9)):
        level = np.zeros((n_g, 4), np.int64)
        level[:, 0] = rng.integers(0, max(1, n_segs - 1), n_g)  # the last segment stays empty
        order, start = by_segment(level, n_segs)
        np.testing.assert_array_equal(order, np.argsort(level[:, 0], kind="stable"))
        np.testing.assert_array_equal(start, np.concatenate([[0], np.cumsum(np.bincount(level[:, 0], minlength=n_segs))]))
