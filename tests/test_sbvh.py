"""SBVH (``sbvh``, the paper's BinnedS) specifics: spatial splits happen where sizes mix and lower
the SAH below ``binned``'s, the reference budget holds, unsplitting on and off, split pieces are
conservative and cover their triangles, degenerate input, determinism across thread counts.
(The library-wide checks run on it too: test_builders.py, test_adversarial.py, test_real_scenes.py.)"""

from __future__ import annotations

import json

import numba
import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at, triangle_soup
from reference import assert_hits_match, brute_force_closest

import bonsai_bvh
from bonsai_bvh.builders import sbvh as S
from bonsai_bvh.builders.sbvh import clip_box


def _sample_triangle(tri, k, rng):
    """``k`` points on the triangle ``(3, 3)``, corners and edge midpoints included (float64)."""
    u = rng.random((k, 2))
    u = np.where(u.sum(1, keepdims=True) > 1, 1 - u, u)
    pts = tri[0] + u[:, :1] * (tri[1] - tri[0]) + u[:, 1:] * (tri[2] - tri[0])
    return np.concatenate([pts, tri, (tri + np.roll(tri, 1, axis=0)) / 2])


def _hits_exact(bvh, v, f, n_rays=300, seed=7):
    o, d = rays_at(v, n_rays, seed=seed)
    ref = brute_force_closest(v, f, o, d)
    for width in (2, 4):
        assert_hits_match(bvh.intersect(o, d, width=width), ref, v, f, o, d)
    np.testing.assert_array_equal(bvh.occluded(o, d), ref[1] >= 0)


@pytest.fixture(scope="module")
def mixed():
    return mixed_mesh(seed=0)


@pytest.fixture(scope="module")
def mixed_sbvh(mixed):
    v, f = mixed
    return bonsai_bvh.build(v, f, method="sbvh")


def test_spatial_splits_happen_and_lower_the_sah(mixed, mixed_sbvh):
    v, f = mixed
    bvh = mixed_sbvh
    st = bvh.stats()["builder"]
    assert st["spatial_splits"] > 0 and st["duplicated"] > 0
    assert bvh.n_references > len(f) and st["references"] == bvh.n_references
    assert bvh.sah() < bonsai_bvh.build(v, f, method="binned").sah()
    assert bvh.check() == []
    _hits_exact(bvh, v, f)


def test_stats_are_data(mixed_sbvh):
    st = mixed_sbvh.stats()["builder"]
    for key in ("references", "spatial_splits", "object_splits", "unsplit", "budget_exhausted",
                "peak_reference_bytes", "spatial_tried", "forced_unsplit", "reference_capacity"):
        assert key in st
    json.dumps(st)
    assert st["peak_reference_bytes"] >= st["reference_capacity"] * 28


@pytest.mark.parametrize("seed", [1, 2])
def test_hits_equal_brute_force_on_meshes_that_need_splitting(seed):
    v, f = mixed_mesh(seed=seed)
    bvh = bonsai_bvh.build(v, f, method="sbvh", max_leaf_size=4)
    assert bvh.check() == []
    assert bvh.nodes.count.max() <= 4
    _hits_exact(bvh, v, f, seed=seed)


@pytest.mark.parametrize("name", ["soup", "grid"])
def test_hits_equal_brute_force(name):
    v, f = triangle_soup(1200, seed=4, size=1.0) if name == "soup" else grid_mesh(16, 16)
    bvh = bonsai_bvh.build(v, f, method="sbvh", alpha=0.0)  # spatial splits tried everywhere
    assert bvh.check() == []
    _hits_exact(bvh, v, f)


def test_pieces_cover_every_triangle(mixed, mixed_sbvh):
    v, f = mixed
    bvh = mixed_sbvh
    rng = np.random.default_rng(1)
    order = np.argsort(bvh.prim_ids, kind="stable")
    starts = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)))
    ends = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)), side="right")
    split = np.flatnonzero(ends - starts > 1)
    assert split.size > 0
    for fc in split:
        refs = order[starts[fc]:ends[fc]]
        pts = _sample_triangle(v[f[fc]].astype(np.float64), 60, rng)
        covered = np.zeros(len(pts), bool)
        for r in refs:
            covered |= ((pts >= bvh.ref_lower[r]) & (pts <= bvh.ref_upper[r])).all(1)
        assert covered.all(), f"face {fc}: {(~covered).sum()} points of its triangle in none of its pieces"


def test_clip_box_is_conservative():
    rng = np.random.default_rng(0)
    for _ in range(300):
        scale = rng.choice([1e-3, 1.0, 1e3])
        v = (rng.standard_normal((3, 3)) * scale + rng.standard_normal(3) * scale * rng.choice([0, 10])).astype(
            np.float32)
        lo, hi = v.min(0), v.max(0)
        rlo = (lo + (hi - lo) * rng.random(3) * 0.3).astype(np.float32)  # an already clipped reference
        rhi = (hi - (hi - lo) * rng.random(3) * 0.3).astype(np.float32)
        axis = int(rng.integers(3))
        p = np.float32(rlo[axis] + (rhi[axis] - rlo[axis]) * rng.random())
        res = clip_box(*v.ravel(), axis, p, *rlo, *rhi)
        oks, boxes = res[:2], np.array(res[2:], np.float32).reshape(2, 6)
        for s in range(2):
            if oks[s]:
                assert (boxes[s, :3] >= rlo).all() and (boxes[s, 3:] <= rhi).all()
                assert (boxes[s, 3 + axis] <= p) if s == 0 else (boxes[s, axis] >= p)
        pts = _sample_triangle(v.astype(np.float64), 200, rng)
        for q in pts[((pts >= rlo) & (pts <= rhi)).all(1)]:
            s = 0 if q[axis] <= p else 1
            assert oks[s], "a part holding triangle points was reported empty"
            assert (q >= boxes[s, :3]).all() and (q <= boxes[s, 3:]).all()


@pytest.mark.parametrize("cap", [1.0, 1.02, 1.2, 2.0])
def test_reference_budget_holds(mixed, cap):
    v, f = mixed
    bvh = bonsai_bvh.build(v, f, method="sbvh", max_references=cap, alpha=0.0)
    st = bvh.stats()["builder"]
    assert bvh.n_references <= int(np.floor(cap * len(f)))
    assert st["reference_capacity"] == max(len(f), int(np.floor(cap * len(f))))
    assert bvh.check() == []
    if cap == 1.0:
        assert bvh.n_references == len(f) and st["spatial_splits"] == 0 and st["spatial_tried"] == 0
    if cap == 1.02:
        assert st["budget_exhausted"]
    _hits_exact(bvh, v, f, n_rays=120)


def test_alpha_one_means_no_spatial_splits(mixed):
    v, f = mixed
    bvh = bonsai_bvh.build(v, f, method="sbvh", alpha=1.0)
    assert bvh.n_references == len(f)
    assert bvh.stats()["builder"]["spatial_splits"] == 0
    # then it is a binned builder: the same SAH as binned's
    assert bvh.sah() == pytest.approx(bonsai_bvh.build(v, f, method="binned").sah(), rel=1e-6)


@pytest.mark.parametrize("unsplitting", [True, False])
def test_unsplitting_on_and_off(mixed, unsplitting):
    v, f = mixed
    bvh = bonsai_bvh.build(v, f, method="sbvh", unsplitting=unsplitting)
    st = bvh.stats()["builder"]
    assert bvh.check() == []
    assert st["spatial_splits"] > 0
    assert (st["unsplit"] > 0) if unsplitting else (st["unsplit"] == 0)
    _hits_exact(bvh, v, f, n_rays=200)


def _degenerate_meshes():
    rng = np.random.default_rng(5)
    same = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), (40, 1))  # one triangle 40 times
    star = []  # triangles symmetric about the origin: all centroids equal
    for k in range(30):
        a = rng.standard_normal(3)
        b = rng.standard_normal(3)
        star += [a, b, -a - b]
    points = np.repeat(rng.random((20, 3)), 3, axis=0)  # zero-area faces (all three vertices equal)
    line = np.stack([np.linspace(0, 1, 90), np.linspace(0, 2, 90), np.zeros(90)], 1)  # collinear vertices
    flat = grid_mesh(8, 8, z_amp=0.0)  # every box flat in z
    out = {"same": same, "star": np.array(star, np.float32), "points": points.astype(np.float32),
           "line": line.astype(np.float32)}
    meshes = {k: (v, np.arange(len(v), dtype=np.int32).reshape(-1, 3)) for k, v in out.items()}
    meshes["flat"] = flat
    big = np.array([[-10, -10, 0], [10, -10, 0], [0, 10, 0]], np.float32)  # huge over a degenerate pile
    vv = np.concatenate([big, same])
    meshes["big_over_same"] = (vv, np.arange(len(vv), dtype=np.int32).reshape(-1, 3))
    return meshes


@pytest.mark.parametrize("name", list(_degenerate_meshes()))
@pytest.mark.parametrize("max_leaf", [1, 4])
def test_degenerate_input_terminates_and_stays_correct(name, max_leaf):
    v, f = _degenerate_meshes()[name]
    for kw in ({}, {"alpha": 0.0, "max_references": 4.0}):
        bvh = bonsai_bvh.build(v, f, method="sbvh", max_leaf_size=max_leaf, **kw)
        assert bvh.check() == []
        assert bvh.nodes.count.max() <= max_leaf
        assert bvh.n_references <= int(np.floor(kw.get("max_references", 2.0) * len(f)))
        o, d = rays_at(v, 60, seed=3)
        ref = brute_force_closest(v, f, o, d)
        assert_hits_match(bvh.intersect(o, d), ref, v, f, o, d)


def _large_mixed():
    """Above the parallel task threshold, with splitting to do: a soup under long thin slivers."""
    v, f = triangle_soup(9000, seed=8, spread=40, size=0.3)
    rng = np.random.default_rng(2)
    s = []
    for _ in range(60):
        p, q = rng.random(3) * 40, rng.random(3) * 40
        s += [p, q, q + rng.standard_normal(3) * 0.05]
    s = np.array(s, np.float32)
    return np.concatenate([v, s]), np.concatenate([f, len(v) + np.arange(len(s), dtype=np.int32).reshape(-1, 3)])


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs at least 2 Numba threads")
def test_thread_count_does_not_change_the_tree():
    v, f = _large_mixed()
    a = bonsai_bvh.build(v, f, method="sbvh", n_threads=1)
    b = bonsai_bvh.build(v, f, method="sbvh", n_threads=2)
    assert a.stats()["builder"]["parallel_tasks"] > 1 and a.stats()["builder"]["spatial_splits"] > 0
    for x, y in zip(a.nodes, b.nodes):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.prim_ids, b.prim_ids)
    np.testing.assert_array_equal(a.ref_lower, b.ref_lower)
    np.testing.assert_array_equal(a.ref_upper, b.ref_upper)
    measured = {"page_faults", "workspace_bytes"}  # this process's memory, not the tree's
    sa, sb = ({k: v for k, v in x.stats()["builder"].items() if k not in measured} for x in (a, b))
    assert sa == sb and len(sa) > 5
    assert a.check() == []
    _hits_exact(a, v, f, n_rays=100)


_HUGE_SCRIPT = r"""
import numpy as np, bonsai_bvh
cases = []
for s in (4e19, 1e21, 1e30, 3e37):
    tri = np.array([[0, 0, 0], [s, s, 0], [0, s, s]], np.float64)
    cases.append(np.concatenate([tri + [i * s, 0, 0] for i in range(32)]))  # issue 10's reproducer
rng = np.random.default_rng(0)
for k in range(12):  # random triangles at scales 2e19 .. 3e38 (float32 half areas overflow)
    s = 10.0 ** rng.uniform(19.3, 38.4)
    cases.append(rng.standard_normal((3 * 40, 3)) * min(s, 3e38 / 4))
inf_case = rng.standard_normal((3 * 40, 3))
inf_case[5, 0] = np.inf  # an infinite vertex, only with check_finite=False
cases.append(inf_case)
for v in cases:
    v = np.clip(v, -3.4e38, 3.4e38).astype(np.float32) if np.isfinite(v).all() else v.astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    for m, kw in (("sbvh", {}), ("sbvh", {"alpha": 0.0, "max_references": 4.0}), ("bonsais", {}),
                  ("sweep_pre", {}), ("bonsai", {})):
        bvh = bonsai_bvh.build(v, f, method=m, check_finite=False, mini_tree_size=4, **kw) if m != "sbvh" else \
            bonsai_bvh.build(v, f, method=m, check_finite=False, **kw)
        assert bvh.n_references <= 4 * len(f), (m, bvh.n_references)
        if np.isfinite(v).all():
            assert bvh.check() == [], (m, bvh.check())
print("ok", len(cases))
"""


def test_huge_and_infinite_coordinates_do_not_corrupt_memory():
    """Issue 10, finding 1: box half areas that overflow float32 (extents from about 2e19) made the
    SBVH's share of free rows ``int(NaN)``, a huge negative capacity, and it wrote out of bounds
    (segfaults, corrupt trees). Run in a child process, so that a crash fails this test and not
    the test run."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _HUGE_SCRIPT], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-2000:]}"
    assert r.stdout.strip().startswith("ok")


def test_binneds_variant_keeps_embree_budgets():
    """``variant="binneds"``: Embree 2.7's BinnedS (the paper's baseline): per-triangle budgets of
    4 + min(123, ceil(10 N A_i / sum A)) references, room for all of them (no global cap), spatial
    splits tried where the object children overlap by 0.2 of the node, no unsplitting."""
    from bonsai_bvh.builders.sbvh import binneds_budgets
    from bonsai_bvh.kernels.aabb import face_references

    v, f = mixed_mesh(seed=1)
    bvh = bonsai_bvh.build(v, f, method="sbvh", variant="binneds", max_leaf_size=2)
    st = bvh.stats()["builder"]
    lo, hi, _ = face_references(v, f)
    budgets = binneds_budgets(lo, hi)
    assert st["reference_capacity"] == budgets.sum() and budgets.min() >= 4 and budgets.max() <= 127
    assert st["spatial_splits"] > 0 and st["unsplit"] == 0
    per_face = np.bincount(bvh.prim_ids, minlength=len(f))
    assert (per_face >= 1).all() and (per_face <= budgets).all()
    assert bvh.check() == []
    _hits_exact(bvh, v, f, n_rays=200)
    with pytest.raises(ValueError):
        bonsai_bvh.build(v, f, method="sbvh", variant="embree")


@numba.njit(cache=False)
def _chop_all(vertices, faces, lo, hi, node_lo, node_hi, sb, vector, sscratch):
    """Spatial bins of axis 0-2 over the node box grown by every reference's parts (``chop`` of
    each reference over the bins it spans, as ``sbvh.spatial_bins`` does), by the vector or the
    scalar chop; returns the bins ``(3, 6, sb)``."""
    bins, planes = sscratch[0], sscratch[3]
    for a in range(3):
        w = (node_hi[a] - node_lo[a]) / np.float32(sb)
        for j in range(sb):
            planes[a, j] = node_lo[a] + np.float32(j) * w
            for c in range(3):
                bins[a, c, j] = np.float32(np.inf)
                bins[a, 3 + c, j] = -np.float32(np.inf)
        planes[a, 0] = node_lo[a]
        planes[a, sb] = node_hi[a]
    for a in range(3):
        inv = np.float32(1) / ((node_hi[a] - node_lo[a]) / np.float32(sb))
        a1 = (a + 1) % 3
        a2 = (a + 2) % 3
        for i in range(faces.shape[0]):
            la, lb, lc = lo[i, a], lo[i, a1], lo[i, a2]
            ha, hb, hc = hi[i, a], hi[i, a1], hi[i, a2]
            f = S.spatial_bin(la, node_lo[a], inv, sb - 1)
            x = max(S.spatial_bin(ha, node_lo[a], inv, sb - 1), f)
            if vector:
                S.chop_into_bins8(vertices, faces, i, a, f, x, la, lb, lc, ha, hb, hc, planes, bins)
            else:
                S.chop_into_bins(vertices, faces, i, a, f, x, la, lb, lc, ha, hb, hc, planes, bins)
    return bins[:, :, :sb].copy()


def _chop_case(seed):
    """Triangles in [-1, 1]^3 with 2-16 bins: random, snapped to the bin planes (vertices and edges
    on planes, equal coordinates), with two vertices of equal x, and references clipped to a
    sub-box of their triangle's box (as deeper in an SBVH)."""
    from bonsai_bvh.builders.sbvh import new_spatial_scratch

    rng = np.random.default_rng(seed)
    n, sb = 60, int(rng.integers(2, 17))
    v = rng.uniform(-1, 1, (3 * n, 3)).astype(np.float32)
    if seed % 3 == 1:
        v = (np.round(v * sb / 2) / (sb / 2)).astype(np.float32)
    if seed % 5 == 2:
        v[1::3, 0] = v[0::3, 0]
    f = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    lo, hi = v[f].min(1), v[f].max(1)
    if seed % 2:
        t0, t1 = rng.uniform(0, 0.4, lo.shape), rng.uniform(0, 0.4, lo.shape)
        lo, hi = (lo + (hi - lo) * t0).astype(np.float32), (hi - (hi - lo) * t1).astype(np.float32)
    node = (np.full(3, -1, np.float32), np.full(3, 1, np.float32))
    return v, f, lo, hi, node, sb, new_spatial_scratch


@pytest.mark.parametrize("seed", range(40))
def test_vector_chop_equals_the_scalar_chop(seed):
    v, f, lo, hi, node, sb, scratch = _chop_case(seed)
    want = _chop_all(v, f, lo, hi, *node, sb, False, scratch(16))
    got = _chop_all(v, f, lo, hi, *node, sb, True, scratch(16))
    assert np.isfinite(want).any()
    np.testing.assert_array_equal(got, want)


def _slab_part_box(tri, a, p_lo, p_hi):
    """float64 box of the part of triangle ``tri`` (3, 3) with ``p_lo <= x[a] <= p_hi``
    (Sutherland-Hodgman against the two planes), or None when the part is empty."""
    poly = [np.asarray(q, np.float64) for q in tri]
    for sign, p in ((1.0, p_lo), (-1.0, p_hi)):
        if not np.isfinite(p):
            continue
        out = []
        for k in range(len(poly)):
            s, e = poly[k], poly[(k + 1) % len(poly)]
            ds, de = sign * (s[a] - p), sign * (e[a] - p)
            if ds >= 0:
                out.append(s)
            if (ds > 0 > de) or (ds < 0 < de):
                out.append(s + (e - s) * (ds / (ds - de)))
        poly = out
        if not poly:
            return None
    pts = np.array(poly)
    return pts.min(0), pts.max(0)


@pytest.mark.parametrize("seed", range(6))
def test_chop_bins_are_the_boxes_of_the_triangles_parts_in_each_slab(seed):
    """Independent of the kernels' formulation: every bin's box is the union, over the triangles
    that reach it, of the box of the triangle's part inside the bin's slab (float64 polygon
    clipping; the first slab a reference reaches open downwards, its last upwards), within the
    reference's box (coordinates permuted with the axis first), up to float32 rounding. A
    reference reaches the bins from its lower bound's to
    its upper bound's (``spatial_bin``, float32 as the kernels compute it): a triangle that only
    touches a bin's upper plane from above does not reach that bin."""
    v, f, lo, hi, node, sb, scratch = _chop_case(seed)
    got = _chop_all(v, f, lo, hi, *node, sb, True, scratch(16))
    # the bin planes as the kernels place them (float32), so that vertices on them fall alike
    w = np.float32(2) / np.float32(sb)
    planes = np.array([np.float32(-1) + np.float32(j) * w for j in range(sb)] + [1.0], np.float64)
    for a in range(3):
        perm = [a, (a + 1) % 3, (a + 2) % 3]
        want = np.stack([np.full((3, sb), np.inf), np.full((3, sb), -np.inf)]).reshape(6, sb)
        inv = np.float32(1) / w
        for t in range(len(f)):
            tri = v[f[t]].astype(np.float64)
            first = S.spatial_bin(lo[t, a], np.float32(-1), inv, sb - 1)
            last = max(S.spatial_bin(hi[t, a], np.float32(-1), inv, sb - 1), first)
            for j in range(first, last + 1):
                box = _slab_part_box(tri, a, -np.inf if j == first else planes[j], np.inf if j == last else planes[j + 1])
                if box is None:
                    continue
                blo, bhi = np.maximum(box[0], lo[t]), np.minimum(box[1], hi[t])  # within the reference
                if (blo <= bhi).all():
                    want[:3, j] = np.minimum(want[:3, j], blo[perm])
                    want[3:, j] = np.maximum(want[3:, j], bhi[perm])
        np.testing.assert_allclose(got[a], want, atol=2e-6, err_msg=f"axis {a}")


@pytest.mark.parametrize("flip", [False, True])
def test_object_partition_against_numpy(flip):
    """``partition_bins``: the boundary, each side's rows (by the bin formula, float32), nothing
    outside ``[b, e)`` moved, each side's centroid bounds and its sum of half areas, against numpy
    (the bounds are kept in locals and written once: a side grown from the wrong row shows here)."""
    from bonsai_bvh.kernels.aabb import face_references

    v, f = triangle_soup(3000, seed=11, spread=20)
    lo, hi, face = face_references(v, f)
    lo0, hi0, face0 = lo.copy(), hi.copy(), face.copy()
    b, e, axis, nb, split = 50, 2950, 1, 16, 7
    c = lo0 + hi0  # doubled centroids, float32 as in the kernel
    cmin = np.float32(c[b:e, axis].min())
    scale = np.float32(nb) / (np.float32(c[b:e, axis].max()) - cmin)
    bins = np.clip((c[b:e, axis] - cmin) * scale, 0, nb - 1).astype(np.int64)  # clamp in float, as bin_index
    first_side = (bins < split) != flip
    cb = np.empty((2, 6), np.float32)
    m, a_below, a_above = S.partition_bins(lo, hi, face, b, e, axis, split, cmin, scale, nb, cb, flip)
    assert m - b == int(first_side.sum())
    np.testing.assert_array_equal(face[:b], face0[:b])
    np.testing.assert_array_equal(face[e:], face0[e:])
    assert sorted(face[b:m].tolist()) == sorted(face0[b:e][first_side].tolist())
    inv = np.argsort(face0)
    np.testing.assert_array_equal(lo, lo0[inv][face])
    np.testing.assert_array_equal(hi, hi0[inv][face])
    d = (hi.astype(np.float64) - lo.astype(np.float64))
    half = d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]
    below, above = (slice(m, e), slice(b, m)) if flip else (slice(b, m), slice(m, e))
    np.testing.assert_allclose([a_below, a_above], [half[below].sum(), half[above].sum()], rtol=1e-5)
    for k, rows in ((0, below), (1, above)):
        cs = lo[rows] + hi[rows]
        np.testing.assert_array_equal(cb[k, :3], cs.min(axis=0))
        np.testing.assert_array_equal(cb[k, 3:], cs.max(axis=0))
