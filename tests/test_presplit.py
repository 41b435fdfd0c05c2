"""BinnedPre specifics (Embree-style pre-splitting, then binned SAH): the reference budget, pieces
that stay inside their triangle's box and cover the triangle, split planes on the power-of-two grid
of the scene box, budgets by box area, determinism and termination on degenerate faces.
(Hits against brute force at the defaults, invariants and degenerate inputs for every builder:
test_builders.py, test_adversarial.py, test_real_scenes.py.)"""

from __future__ import annotations

import numba
import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at, triangle_soup
from reference import assert_hits_match, brute_force_closest

import bonsai_bvh
from bonsai_bvh.builders.common import Geometry, References
from bonsai_bvh.builders.presplit import MAX_PIECES, piece_budget, presplit
from bonsai_bvh.kernels.aabb import face_references

METHOD = "binned_pre"


def _pieces_per_face(bvh, n_faces):
    return np.bincount(bvh.prim_ids, minlength=n_faces)


def _sample_triangle(tri, k, rng):
    """``k`` points on the triangle ``(3, 3)``, corners and edge midpoints included."""
    u = rng.random((k, 2))
    u = np.where(u.sum(1, keepdims=True) > 1, 1 - u, u)
    pts = tri[0] + u[:, :1] * (tri[1] - tri[0]) + u[:, 1:] * (tri[2] - tri[0])
    return np.concatenate([pts, tri, (tri + np.roll(tri, 1, axis=0)) / 2])


def _right_triangles(n=120, seed=0):
    """Right triangles in planes z = const with legs along +x and +y from their corner ``(x0, y0)``:
    clipping never moves a piece's lower x / y off the triangle's corner or a split plane."""
    rng = np.random.default_rng(seed)
    corner = rng.random((n, 3)) * [10, 10, 2]
    legs = np.exp(rng.uniform(np.log(0.05), np.log(6.0), (n, 2)))
    legs[:4] = [8, 9]  # a few big ones, so that splitting happens
    v = np.stack([corner, corner + np.c_[legs[:, 0], 0 * legs[:, 0], 0 * legs[:, 0]],
                  corner + np.c_[0 * legs[:, 1], legs[:, 1], 0 * legs[:, 1]]], 1)
    return v.reshape(-1, 3).astype(np.float32), np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def _grid_planes(lo, hi, depth):
    """Every plane of the recursive float32 halving of ``[lo, hi]`` down to ``depth`` levels,
    computed as the builder does (``0.5f * (lo + hi)``)."""
    bounds = np.array([lo, hi], np.float32)
    planes = [bounds]
    for _ in range(depth):
        mid = np.float32(0.5) * (bounds[:-1] + bounds[1:])
        out = np.empty(2 * len(bounds) - 1, np.float32)
        out[0::2], out[1::2] = bounds, mid
        bounds = out
        planes.append(mid)
    return np.unique(np.concatenate(planes))


@pytest.mark.parametrize("factor", [1.0, 1.2, 1.5, 3.0])
def test_budget_respected(factor):
    for v, f in (mixed_mesh(seed=3), triangle_soup(800, seed=2, size=1.5)):
        bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=factor)
        assert bvh.check() == []
        st = bvh.build_stats
        assert bvh.n_references == st["references"] <= int(np.floor(factor * len(f)))
        assert st["presplit_factor"] == factor
        if factor == 1.0:
            assert bvh.n_references == len(f) and st["triangles_split"] == 0
        else:
            assert bvh.n_references > len(f) and st["triangles_split"] > 0
            assert 1 <= st["presplit_iterations"] <= 100 and 0 < st["presplit_f"] <= factor
        assert "presplit" in bvh.phases


def test_pieces_inside_their_triangle_and_cover_it():
    v, f = mixed_mesh(seed=2)
    bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=3.0)
    assert bvh.n_references > 2 * len(f)
    assert bvh.check() == []
    tri = v[f[bvh.prim_ids]]
    assert (bvh.ref_lower >= tri.min(1)).all() and (bvh.ref_upper <= tri.max(1)).all()
    assert (bvh.ref_lower <= bvh.ref_upper).all()
    rng = np.random.default_rng(1)
    order = np.argsort(bvh.prim_ids, kind="stable")
    starts = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)))
    ends = np.searchsorted(bvh.prim_ids[order], np.arange(len(f)), side="right")
    split = np.flatnonzero(ends - starts > 1)
    assert split.size > 10
    for face in split:
        refs = order[starts[face]:ends[face]]
        pts = _sample_triangle(v[f[face]].astype(np.float64), 80, rng)
        covered = np.zeros(len(pts), bool)
        for r in refs:
            covered |= ((pts >= bvh.ref_lower[r]) & (pts <= bvh.ref_upper[r])).all(1)
        assert covered.all(), f"face {face}: {(~covered).sum()} points of its triangle in none of its pieces"
    # pieces do shrink: the big ground triangles are cut into small boxes
    ground = order[starts[0]:ends[0]]
    ext = (bvh.ref_upper[ground] - bvh.ref_lower[ground]).max(1)
    assert ext.max() < 0.5 * 100


def test_split_planes_on_the_scene_grid():
    v, f = _right_triangles()
    lower, upper, face = face_references(v, f)
    refs, st = presplit(References(lower.copy(), upper.copy(), face.copy()), Geometry(v, f), 2.0)
    assert st["triangles_split"] >= 4
    lo, hi = v.min(0), v.max(0)
    moved = 0
    for a in (0, 1):
        grid = _grid_planes(lo[a], hi[a], 16)
        corner = lower[refs.face, a]
        x = refs.lower[:, a]
        off_corner = x != corner
        assert np.isin(x[off_corner], grid).all(), f"axis {a}: a lower bound neither the corner nor a grid plane"
        moved += int(off_corner.sum())
        # and the planes are the coarse ones: a piece is never cut finer than the budget needs
        assert np.isin(x[off_corner], _grid_planes(lo[a], hi[a], 8)).all()
    assert moved > 20


@pytest.mark.parametrize("factor", [1.5, 3.0, 8.0])
@pytest.mark.parametrize("mesh", ["soup", "grid", "mixed"])
def test_hits_equal_brute_force(mesh, factor):
    v, f = {"soup": lambda: triangle_soup(1200, seed=4, size=1.0), "grid": lambda: grid_mesh(16, 16),
            "mixed": lambda: mixed_mesh(seed=5)}[mesh]()
    bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=factor)
    assert bvh.check() == []
    assert bvh.n_references > len(f)
    o, d = rays_at(v, 250, seed=11)
    ref = brute_force_closest(v, f, o, d)
    assert (ref[1] >= 0).mean() > 0.2
    for width in (2, 4, 8):
        assert_hits_match(bvh.intersect(o, d, width=width), ref, v, f, o, d, exact=True)
        np.testing.assert_array_equal(bvh.occluded(o, d, width=width), ref[1] >= 0)


def test_big_triangles_get_more_pieces():
    v, f = mixed_mesh(seed=1)
    lower, upper, _ = face_references(v, f)
    counts, fac, rounds = piece_budget(lower, upper, 1.5)
    assert len(f) + (counts - 1).sum() <= int(1.5 * len(f))
    assert counts.min() >= 1 and counts.max() <= MAX_PIECES
    area = np.array([(d[0] * d[1] + d[1] * d[2] + d[2] * d[0]) for d in (upper - lower).astype(np.float64)])
    order = np.argsort(area, kind="stable")
    assert (np.diff(counts[order]) >= 0).all(), "a larger box got fewer pieces"
    bvh = bonsai_bvh.build(v, f, method=METHOD)
    pieces = _pieces_per_face(bvh, len(f))
    assert bvh.build_stats["budget_unused"] == 0
    np.testing.assert_array_equal(pieces, counts)  # every triangle got its whole share
    # the ground's two halves and the long diagonal sliver have the largest boxes
    assert pieces[:3].min() > pieces[3:].max() and pieces[:3].min() > 10
    small = np.arange(3, 3 + 1500)  # the many small ones
    assert np.median(pieces[small]) == 1


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs at least 2 Numba threads")
def test_deterministic_across_thread_counts():
    v1, f1 = mixed_mesh(seed=4)
    v2, f2 = triangle_soup(6000, seed=8, spread=60, size=1.2)
    v = np.concatenate([v1, v2])
    f = np.concatenate([f1, f2 + len(v1)])
    a = bonsai_bvh.build(v, f, method=METHOD, n_threads=1, presplit_factor=2.0)
    b = bonsai_bvh.build(v, f, method=METHOD, n_threads=2, presplit_factor=2.0)
    assert a.n_references > len(f)
    for x, y in zip(a.nodes, b.nodes):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.prim_ids, b.prim_ids)
    np.testing.assert_array_equal(a.ref_lower, b.ref_lower)
    np.testing.assert_array_equal(a.ref_upper, b.ref_upper)
    # the pre-split itself does not depend on its chunking either
    lower, upper, face = face_references(v, f)
    r1, s1 = presplit(References(lower, upper, face), Geometry(v, f), 2.0, n_chunks=1)
    r2, s2 = presplit(References(lower, upper, face), Geometry(v, f), 2.0, n_chunks=97)
    assert s1 == s2
    for x, y in zip(r1, r2):
        np.testing.assert_array_equal(x, y)


def _degenerate_mix(seed=0):
    """Huge triangles among points, collinear faces (a long 3-D diagonal needle among them),
    axis-aligned segments, slivers and a far-away speck that stretches the scene box."""
    rng = np.random.default_rng(seed)
    parts = [np.array([[-20, 0, -20], [20, 0, -20], [20, 0, 20], [-20, 0, -20], [20, 0, 20], [-20, 0, 20]])]
    p = rng.random((40, 3)) * 10
    parts.append(np.repeat(p, 3, axis=0))  # points
    a, b = rng.random((40, 3)) * 20 - 10, rng.random((40, 3)) * 20 - 10
    parts.append(np.stack([a, b, (a + b) / 2], 1).reshape(-1, 3))  # collinear, diagonal: box area > 0
    parts.append(np.array([[-15, -15, -15], [15, 15, 15], [0, 0, 0]]))  # a long needle through the scene
    parts.append(np.array([[-18, 2, 0], [18, 2, 0], [0, 2, 0]]))  # axis-aligned segment
    parts.append(np.array([[-19, 1, -19], [19, 1.0001, 19], [19, 1.0002, 19.0001]]))  # sliver
    parts.append(np.array([[1e6, 1e6, 1e6], [1e6 + 1e-3, 1e6, 1e6], [1e6, 1e6 + 1e-3, 1e6]]))  # far speck
    v = np.concatenate(parts).astype(np.float32)
    return v, np.arange(len(v), dtype=np.int32).reshape(-1, 3)


@pytest.mark.parametrize("factor", [1.5, 4.0, 64.0])
def test_degenerate_faces_terminate(factor):
    v, f = _degenerate_mix()
    bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=factor)
    assert bvh.check() == []
    assert len(f) < bvh.n_references <= int(np.floor(factor * len(f)))
    assert np.isfinite(bvh.sah())
    o, d = rays_at(v[:-3], 150, seed=3)  # aim at the main cluster, not at the speck
    assert_hits_match(bvh.intersect(o, d), brute_force_closest(v, f, o, d), v, f, o, d, exact=True)
    # all-degenerate scenes: nothing to split (every box is flat or a point)
    for v2 in (np.zeros((30, 3), np.float32) + 0.5, np.repeat(np.random.default_rng(0).random((10, 3)), 3, 0)):
        f2 = np.arange(len(v2), dtype=np.int32).reshape(-1, 3)
        bvh = bonsai_bvh.build(v2.astype(np.float32), f2, method=METHOD, presplit_factor=factor)
        assert bvh.check() == [] and bvh.n_references == len(f2)


def test_one_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5]], np.float32)
    f = np.array([[0, 1, 2]], np.int32)
    for factor, expect in ((1.0, 1), (1.9, 1), (3.0, 3), (64.0, 64)):
        bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=factor)
        assert bvh.check() == [] and bvh.n_references == expect
    o = np.array([[0.2, 0.2, 5.0], [0.7, 0.7, 5.0]], np.float32)
    d = np.array([[0, 0, -1], [0, 0, -1]], np.float32)
    hits = bvh.intersect(o, d)
    assert hits.face.tolist() == [0, -1]


def test_cells_at_float_resolution_stop_splitting():
    """Triangles a few ulps wide (far from the origin): the grid runs out of float32 planes before
    the budget is spent; the triangle keeps fewer pieces, the unused slots are squeezed out."""
    base = np.float32(1e6)
    u = np.spacing(base)
    tri = np.array([[base, base, 0], [base + 4 * u, base, 0], [base, base + 4 * u, 1]], np.float32)
    v = np.concatenate([tri, tri + np.array([8 * u, 0, 0], np.float32)]).astype(np.float32)
    f = np.arange(6, dtype=np.int32).reshape(-1, 3)
    bvh = bonsai_bvh.build(v, f, method=METHOD, presplit_factor=64.0)
    st = bvh.build_stats
    assert bvh.check() == []
    assert st["budget_unused"] > 0 and bvh.n_references == st["references"] == 128 - st["budget_unused"]
    assert (_pieces_per_face(bvh, 2) > 1).all()
    o = np.array([[base + u, base + u, -3], [base + 9 * u, base + u, -3]], np.float32)
    d = np.array([[0, 0, 1], [0, 0, 1]], np.float32)
    ref = brute_force_closest(v, f, o, d)
    assert ref[1].tolist() == [0, 1]
    assert_hits_match(bvh.intersect(o, d), ref, v, f, o, d, exact=True)
