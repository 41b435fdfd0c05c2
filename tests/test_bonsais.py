"""BonsaiS and SweepPre specifics: split pieces are conservative and cover their triangles, the
reference cap holds, memory grows when it must, and splitting pays where sizes mix.
(Hits against brute force, invariants, degenerate inputs and determinism: test_builders.py,
test_adversarial.py, test_real_scenes.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mixed_mesh, rays_at, triangle_soup
from reference import brute_force_closest

import bonsai_bvh
from bonsai_bvh.kernels.clip import split_reference

SPLITTERS = ["bonsais", "sweep_pre"]


def _sample_triangle(tri, k, rng):
    """``k`` points on the triangle ``(3, 3)``, corners and edge midpoints included."""
    u = rng.random((k, 2))
    u = np.where(u.sum(1, keepdims=True) > 1, 1 - u, u)
    pts = tri[0] + u[:, :1] * (tri[1] - tri[0]) + u[:, 1:] * (tri[2] - tri[0])
    return np.concatenate([pts, tri, (tri + np.roll(tri, 1, axis=0)) / 2])


def test_split_reference_is_conservative_and_exact():
    rng = np.random.default_rng(0)
    for _ in range(400):
        v = (rng.standard_normal((3, 3)) * rng.choice([1e-3, 1.0, 1e3])).astype(np.float32)
        f = np.array([[0, 1, 2]], np.int32)
        lo, hi = v.min(0), v.max(0)
        # the reference may already be a clipped part: shrink its box at random
        rlo = (lo + (hi - lo) * rng.random(3) * 0.3).astype(np.float32)
        rhi = (hi - (hi - lo) * rng.random(3) * 0.3).astype(np.float32)
        axis = int(rng.integers(3))
        p = np.float32(rlo[axis] + (rhi[axis] - rlo[axis]) * rng.random())
        out = np.empty((2, 6), np.float32)
        lok, rok = split_reference(v, f, 0, axis, p, rlo, rhi, out)
        for s, ok in ((0, lok), (1, rok)):
            if ok:
                assert (out[s, :3] >= rlo).all() and (out[s, 3:] <= rhi).all()  # inside the parent reference
                assert (out[s, :3] >= lo).all() and (out[s, 3:] <= hi).all()  # inside the triangle's box
                assert (out[s, 3 + axis] <= p) if s == 0 else (out[s, axis] >= p)
        # every point of the triangle inside the parent box lies in the piece of its side
        pts = _sample_triangle(v.astype(np.float64), 200, rng)
        inside = ((pts >= rlo) & (pts <= rhi)).all(1)
        for q in pts[inside]:
            side = 0 if q[axis] <= p else 1
            ok = lok if side == 0 else rok
            assert ok, "a part holding triangle points was reported empty"
            assert (q >= out[side, :3]).all() and (q <= out[side, 3:]).all()


@pytest.mark.parametrize("method", SPLITTERS)
def test_pieces_cover_every_triangle(method):
    v, f = mixed_mesh(seed=2)
    bvh = bonsai_bvh.build(v, f, method=method)
    assert bvh.n_references > bvh.n_triangles, "this scene needs splitting"
    assert bvh.check() == []  # includes: every piece inside its triangle's box, every face referenced
    rng = np.random.default_rng(1)
    order = np.argsort(bvh.prim_ids, kind="stable")
    starts = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)))
    ends = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)), side="right")
    for face in np.flatnonzero(ends - starts > 1):
        refs = order[starts[face]:ends[face]]
        pts = _sample_triangle(v[f[face]].astype(np.float64), 60, rng)
        covered = np.zeros(len(pts), bool)
        for r in refs:
            covered |= ((pts >= bvh.ref_lower[r]) & (pts <= bvh.ref_upper[r])).all(1)
        assert covered.all(), f"face {face}: {(~covered).sum()} points of its triangle in none of its pieces"


@pytest.mark.parametrize("method", SPLITTERS)
@pytest.mark.parametrize("cap", [1.0, 1.01, 1.1, 2.0])
def test_reference_cap_holds(method, cap):
    v, f = mixed_mesh(seed=3)
    bvh = bonsai_bvh.build(v, f, method=method, max_references=cap, mini_tree_size=16)
    assert bvh.n_references <= int(np.floor(cap * len(f)))
    assert bvh.check() == []
    if cap == 1.0:
        assert bvh.n_references == len(f)


@pytest.mark.parametrize("method", SPLITTERS)
def test_memory_grows_when_splits_do_not_fit(method):
    v, f = mixed_mesh(seed=6)
    bvh = bonsai_bvh.build(v, f, method=method, growth=0.0, mini_tree_size=8)
    st = bvh.build_stats
    assert st["growths"] >= 1 and st["grown_rows"] > 0 and bvh.n_references > len(f)
    assert st["reference_capacity"] == len(f)  # growth 0: no room at first
    assert st["reference_capacity"] + st["grown_rows"] >= bvh.n_references
    # the caller's references, the first segment and every grown one (references and flags)
    assert st["partition_allocated_bytes"] >= len(f) * 28 + (st["reference_capacity"] + st["grown_rows"]) * 29
    assert st["partition_peak_bytes"] >= (len(f) + st["reference_capacity"]) * 28
    o, d = rays_at(v, 150, seed=8)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


@pytest.mark.parametrize("mode", ["all", "per_reference"])
def test_split_modes(mode):
    v, f = mixed_mesh(seed=7)
    bvh = bonsai_bvh.build(v, f, method="bonsais", split_mode=mode)
    assert bvh.check() == []
    o, d = rays_at(v, 150, seed=9)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    np.testing.assert_array_equal(bvh.intersect(o, d).face, rf)


def test_splitting_pays_on_mixed_sizes():
    """The paper's point: big and small triangles don't mix well; splitting improves the tree."""
    v, f = mixed_mesh(seed=1)
    plain = bonsai_bvh.build(v, f, method="bonsai").sah()
    split = bonsai_bvh.build(v, f, method="bonsais")
    assert split.n_references > len(f) and split.sah() < plain
    assert bonsai_bvh.build(v, f, method="sweep_pre").sah() < bonsai_bvh.build(v, f, method="sweep").sah()


def test_no_splits_where_nothing_straddles():
    """A regular grid of small, separated triangles: the SAH never asks for a split."""
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20), np.arange(20), indexing="ij"), -1).reshape(-1, 3)
    base = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0.1]])
    v = (g[:, None, :] + base[None]).reshape(-1, 3).astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    bvh = bonsai_bvh.build(v, f, method="bonsais", mini_tree_size=64)
    assert bvh.n_references == len(f)


@pytest.mark.parametrize("kw, exc", [(dict(growth=-0.1), ValueError), (dict(max_references=0.5), ValueError),
                                     (dict(split_mode="some"), ValueError), (dict(split_mode=3), ValueError)])
def test_bonsais_option_checks(kw, exc):
    v, f = triangle_soup(10)
    with pytest.raises(exc):
        bonsai_bvh.build(v, f, method="bonsais", **kw)


def test_auto_group_sizes_of_the_splitting_builders():
    # 140,000 triangles: bonsais groups of the power of two nearest N/128 (1024), sweep_pre N/64 (2048)
    v, f = triangle_soup(140_000, seed=3, spread=40, size=0.3)
    assert bonsai_bvh.build(v, f, method="bonsais").build_stats["mini_tree_size"] == 1024
    assert bonsai_bvh.build(v, f, method="sweep_pre").build_stats["mini_tree_size"] == 2048


@pytest.mark.parametrize("growth, t", [(0.2, 16), (0.0, 8), (0.05, 32)])
def test_partition_memory_report_matches_what_was_allocated(growth, t):
    """Issue 13: growing copied the finished groups a second time (dead rows, a peak of old + new
    arrays). Now only the right sets of the groups that ran out move, into a new segment with
    ``growth`` room, and the reported peak counts every array of the partition (the caller's
    references, every segment's references and flags, the gathered result). Checked against what
    Python's allocator saw (the partition allocates its large arrays from Python)."""
    import tracemalloc

    from bonsai_bvh.builders.common import References
    from bonsai_bvh.builders.split_partition import split_partition
    from bonsai_bvh.kernels.aabb import face_references

    v, f = mixed_mesh(seed=6)
    refs = References(*face_references(v, f))
    split_partition(References(*(a.copy() for a in refs)), (v, f), t, growth, 2.0)  # compile
    tracemalloc.start()
    part = split_partition(refs, (v, f), t, growth, 2.0)
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    st = part.stats
    input_bytes = len(f) * 28
    assert abs((st["partition_peak_bytes"] - input_bytes) - traced) < 0.1 * traced + 64 * 1024
    r = st["references_after_partition"]
    assert part.groups[:, 1].sum() == r and part.groups[0, 0] == 0
    assert (part.groups[1:, 0] == np.cumsum(part.groups[:-1, 1])).all()  # compact: the groups tile [0, R)
    # each reference is moved by a growth at most once per level, into room for it plus `growth`
    assert st["grown_rows"] <= np.ceil((1 + growth) * r) * st["partition_levels"]
    if growth > 0:
        assert st["grown_rows"] <= 1.5 * r
    assert sorted(set(part.face.tolist())) == list(range(len(f)))  # no face lost


def test_camera_set_turns_the_chosen_camera():
    """The several views behind the work-per-ray figures (``views.camera_set``): the chosen camera
    and the same turned by equal steps about the vertical axis, deterministically."""
    from bonsai_bvh.views import camera_set

    v, f = mixed_mesh(seed=2)
    bvh = bonsai_bvh.build(v, f)
    cams = camera_set(bvh, v.min(0), v.max(0), 16, 16, "outside", 4)
    assert len(cams) == 4 and [c[1]["turn_degrees"] for c in cams] == [0.0, 90.0, 180.0, 270.0]
    centre = (v.min(0).astype(np.float64) + v.max(0)) / 2
    dist = [np.linalg.norm(np.array(c.eye) - centre) for c, _ in cams]
    np.testing.assert_allclose(dist, dist[0], rtol=1e-9)  # walking round the centre
    eyes = np.array([c.eye for c, _ in cams])
    assert len({tuple(np.round(e, 6)) for e in eyes}) == 4
    again = camera_set(bvh, v.min(0), v.max(0), 16, 16, "outside", 4)
    assert [c for c, _ in again] == [c for c, _ in cams]


def test_allocation_counter_sees_the_build():
    """``bench/memory.py --count-allocations``: the preloaded counter sees at least the arrays the
    builder reports allocating, and its peak at least the builder's peak less the references
    allocated before the build."""
    import json
    import subprocess
    import sys

    from bonsai_bvh.bench.memory import counter_library
    from conftest import scene_path

    if counter_library() is None:
        pytest.skip("no C compiler for the allocation counter")
    scene = scene_path("sponza_dabrovic.obj.gz")
    r = subprocess.run([sys.executable, "-m", "bonsai_bvh.bench.memory", str(scene), "--method", "bonsais",
                        "--count-allocations"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    b = out["builder"]
    assert out["heap_allocated_bytes"] >= b["allocated_bytes"]
    assert out["heap_peak_bytes"] >= b["peak_bytes"] - 66454 * 28
    assert out["heap_peak_bytes"] <= out["heap_allocated_bytes"]


@pytest.mark.parametrize("method", SPLITTERS)
@pytest.mark.parametrize("kw", [dict(partition_planes=8), dict(partition_planes=16, plane_levels=2, split_mode="mixed"),
                                dict(partition_planes=4, growth=0.0, mini_tree_size=8),
                                dict(huge_straddler=0.5), dict(huge_straddler=0.3, huge_mode="aside"),
                                dict(shrink_one_sided=True, split_mode="mixed")])
def test_partition_options_keep_trees_exact(method, kw):
    """Binned candidate planes, the huge-straddler rules, one-piece shrinking and the mixed rule:
    sound trees, every face covered, hits equal brute force."""
    v, f = mixed_mesh(seed=7)
    bvh = bonsai_bvh.build(v, f, method=method, **kw)
    assert bvh.check() == []
    assert bvh.n_references <= 2 * len(f)
    o, d = rays_at(v, 200, seed=11)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


def test_huge_straddlers_kept_whole_on_the_stadium():
    """huge_straddler=0.5: a straddler with more than half its group's box area stays whole (the
    ground of a "teapot in a stadium" no longer widens the groups it would be cut into)."""
    v, f = mixed_mesh(seed=1)
    keep = bonsai_bvh.build(v, f, method="bonsais", huge_straddler=0.5, mini_tree_size=64)
    assert keep.build_stats["huge_straddlers_kept"] > 0
    assert keep.check() == []


@pytest.mark.parametrize("mode", ["all", "per_reference", "mixed"])
def test_candidate_planes_in_parallel_decide_as_one_group_at_a_time(mode):
    """``decide_level_planes`` (the top levels' candidate planes spread over (group, candidate)
    tasks) gives every group the decision and the per-row flags of ``decide_group`` run on its
    own, on the root and on four slices of it. (``decide_group`` leaves the flags of earlier
    candidates on rows that do not straddle the chosen plane; ``apply_group`` reads only the
    straddlers'.)"""
    from bonsai_bvh.builders.common import References
    from bonsai_bvh.builders.split_partition import MODES, N_DEC, decide_group, decide_level_planes
    from bonsai_bvh.kernels.aabb import face_references
    from bonsai_bvh.kernels.rows import centroid_bounds

    v, f = mixed_mesh(seed=11)
    refs = References(*face_references(v, f))
    lo, hi, fc = refs.lower.copy(), refs.upper.copy(), refs.face.copy()
    n = len(fc)
    # groups: the whole, and four unequal slices of it (the kernels only read rows)
    cuts = [0, n // 7, n // 3, n // 2, n]
    groups = np.array([[0, n, n]] + [[a, b - a, b - a] for a, b in zip(cuts[:-1], cuts[1:])], np.int64)
    cbs = np.empty((len(groups), 6), np.float32)
    for g, (b, m, _) in enumerate(groups):
        centroid_bounds(lo, hi, b, b + m, cbs[g])
    for sel in ([0], [1, 2, 3, 4], [4, 2]):  # the groups of one segment: indices into the level's arrays
        sel = np.array(sel, np.int64)
        flags = np.zeros(n, np.uint8)
        out = np.full((len(groups), N_DEC + 1), np.nan)  # the level's decisions (split_pass's N_PASS columns)
        decide_level_planes(lo, hi, fc, v, f, groups, cbs, sel, 8, MODES[mode], np.inf, False, False, 16, flags,
                            np.zeros((3, n), np.uint8), out)
        assert np.isnan(out[np.setdiff1d(np.arange(len(groups)), sel)]).all(), "rows of other groups written"
        assert np.isnan(out[:, N_DEC]).all(), "a column past N_DEC written"
        for g in sel:
            b, m = groups[g, 0], groups[g, 1]
            one_flags = np.zeros(n, np.uint8)
            one = np.empty(N_DEC, np.float64)
            decide_group(lo, hi, fc, v, f, b, m, cbs[g], 8, MODES[mode], np.inf, False, False, 16, one_flags,
                         np.empty((10, 6), np.float32), one, np.empty(N_DEC, np.float64))
            np.testing.assert_array_equal(out[g, :N_DEC], one)
            if one[0] == 1:  # a split: the flags of the plane's straddlers (the only ones read)
                axis, p = int(one[1]), np.float32(one[2]) * np.float32(0.5)
                st = (lo[b:b + m, axis] < p) & (p < hi[b:b + m, axis])
                assert st.any()
                np.testing.assert_array_equal(flags[b:b + m][st], one_flags[b:b + m][st])
        assert (out[sel, 0] == 1).any(), "the test should see splits"


def test_split_pieces_beyond_the_planned_room_raise():
    """A SPLIT whose flags ask for more pieces than the room its decision planned (a builder bug)
    raises instead of writing into the rows of the next group or past the arrays."""
    from bonsai_bvh.builders.common import References
    from bonsai_bvh.builders.split_partition import SPLIT, apply_group, apply_group_out
    from bonsai_bvh.kernels.aabb import face_references

    v, f = mixed_mesh(seed=11)
    refs = References(*face_references(v, f))
    n = len(refs.face)
    axis = 0
    plane2 = np.float32(refs.lower[:, 0].min() + refs.upper[:, 0].max())  # twice the middle
    p = plane2 * np.float32(0.5)
    st = (refs.lower[:, axis] < p) & (p < refs.upper[:, axis])
    assert st.sum() > 4
    flags = st.astype(np.uint8)
    children = np.zeros((2, 3), np.int64)
    cb = np.empty((2, 6), np.float32)
    room = 2  # far fewer rows behind the group than straddlers flagged
    lo = np.zeros((n + room + 8, 3), np.float32)
    hi = np.zeros_like(lo)
    fc = np.full(n + room + 8, -1, np.int32)
    lo[:n], hi[:n], fc[:n] = refs.lower, refs.upper, refs.face
    with pytest.raises(RuntimeError, match="more split pieces than the room"):
        apply_group(lo, hi, fc, v, f, 0, n, n + room, SPLIT, axis, plane2, flags, children, cb)
    assert (fc[n + room:] == -1).all()  # nothing written past the group's slice
    # the right set written to a new segment that is too small
    lo[:n], hi[:n], fc[:n] = refs.lower, refs.upper, refs.face
    d_lo = np.zeros((8 + 4, 3), np.float32)
    d_hi = np.zeros_like(d_lo)
    d_fc = np.full(8 + 4, -1, np.int32)
    with pytest.raises(RuntimeError, match="than the room planned"):
        apply_group_out(lo, hi, fc, v, f, 0, n, n, axis, plane2, flags, d_lo, d_hi, d_fc, 0, 8, children, cb)
    assert (d_fc[8:] == -1).all()
