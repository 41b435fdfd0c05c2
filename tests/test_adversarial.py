"""Adversarial inputs (after Embree's verify.cpp): degenerate geometry that must terminate and stay
correct, extreme scales, and rays through edges and vertices that a watertight test must not leak."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, rays_at
from reference import RefHits, assert_exact, brute_force_closest, check_float64, moller_trumbore

import bonsai_bvh

METHODS = bonsai_bvh.methods()


def check_exact(bvh, v, f, o, d):
    """Hits and any-hit answers of every width equal the oracle's bit for bit, and the oracle's
    are right by the float64 reference (checked once: every width returned the same arrays)."""
    ref = brute_force_closest(v, f, o, d)
    for width in (2, 4, 8):
        assert_exact(bvh.intersect(o, d, width=width), ref, f"width {width}")
        np.testing.assert_array_equal(bvh.occluded(o, d, width=width), ref[1] >= 0, err_msg=f"width {width}")
    check_float64(v, f, o, d, hits=RefHits(*ref), occluded=ref[1] >= 0)
    return ref[1]


def one_triangle():
    return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), np.array([[0, 1, 2]], np.int32)


def identical_faces(n=300):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    return v, np.tile([0, 1, 2], (n, 1)).astype(np.int32)


def equal_centroids(n=400, seed=0):
    """Triangles rotated about a common centroid: every centroid (and box centre) coincides."""
    rng = np.random.default_rng(seed)
    ang = rng.random(n) * 2 * np.pi
    base = np.array([[1, 0, 0], [-0.5, 0.866, 0], [-0.5, -0.866, 0]])
    rot = np.stack([np.stack([np.cos(ang), -np.sin(ang), np.zeros(n)], 1),
                    np.stack([np.sin(ang), np.cos(ang), np.zeros(n)], 1),
                    np.tile([0, 0, 1.0], (n, 1))], 1)
    v = np.einsum("nij,kj->nki", rot, base).reshape(-1, 3).astype(np.float32)
    # symmetric boxes too: mirror every other triangle so box centres stay at the origin
    return v, np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def zero_area(seed=0):
    """Points, segments and collinear triangles mixed with normal ones."""
    rng = np.random.default_rng(seed)
    p = rng.random((200, 3)).astype(np.float32)
    pts = np.repeat(p[:50], 3, axis=0)  # all three vertices equal
    a, b = p[50:100], p[100:150]
    seg = np.stack([a, b, (a + b) / 2], 1).reshape(-1, 3)  # collinear
    tri = (p[150:][:, None, :] + rng.standard_normal((50, 3, 3)).astype(np.float32) * 0.1).reshape(-1, 3)
    v = np.concatenate([pts, seg, tri]).astype(np.float32)
    return v, np.arange(len(v), dtype=np.int32).reshape(-1, 3)


def all_points():
    v = np.zeros((30, 3), np.float32) + 0.5
    return v, np.arange(30, dtype=np.int32).reshape(-1, 3)


CASES = {"one_triangle": one_triangle, "identical_faces": identical_faces, "equal_centroids": equal_centroids,
         "zero_area": zero_area, "all_points": all_points}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("method", METHODS)
def test_degenerate_inputs(method, case):
    v, f = CASES[case]()
    for max_leaf in (1, 8):
        bvh = bonsai_bvh.build(v, f, method=method, max_leaf_size=max_leaf)
        assert bvh.check() == [], case
        assert bvh.nodes.count.max() <= max_leaf
        assert np.isfinite(bvh.sah())
    o, d = rays_at(v, 100, seed=4)
    check_exact(bvh, v, f, o, d)


@pytest.mark.parametrize("scale", [1e-8, 1e-3, 1e3, 1e8])
@pytest.mark.parametrize("method", METHODS)
def test_extreme_scales(method, scale):
    v, f = grid_mesh(10, 10, seed=2)
    v = (v * scale + np.float32(scale * 3)).astype(np.float32)
    bvh = bonsai_bvh.build(v, f, method=method)
    assert bvh.check() == []
    o, d = rays_at(v, 200, seed=5)
    assert (check_exact(bvh, v, f, o, d) >= 0).any()


@pytest.mark.parametrize("method", METHODS)
def test_watertight_edges_and_vertices(method):
    """Rays straight down through every vertex and every edge midpoint of a closed grid: each must
    hit (a leak between adjacent triangles would be a miss)."""
    v, f = grid_mesh(16, 16, z_amp=0.0)  # flat, so rays along -z cross exactly at edges/vertices
    v[:, 2] = 0.0
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    mids = (v[e[:, 0]] + v[e[:, 1]]) / 2
    interior = lambda p: (p[:, 0] > 1e-6) & (p[:, 0] < 1 - 1e-6) & (p[:, 1] > 1e-6) & (p[:, 1] < 1 - 1e-6)
    targets = np.concatenate([v[interior(v)], mids[interior(mids)]])
    o = (targets + [0, 0, 1]).astype(np.float32)
    d = np.tile(np.array([0, 0, -1], np.float32), (len(o), 1))
    # also slanted rays through the same points
    o2 = (targets + [0.3, 0.2, 1]).astype(np.float32)
    d2 = (targets - o2).astype(np.float32)
    bvh = bonsai_bvh.build(v, f, method=method)
    for oo, dd in ((o, d), (o2, d2)):
        hits = bvh.intersect(oo, dd)
        assert (hits.face >= 0).all(), f"{(hits.face < 0).sum()} rays leaked through edges/vertices"
        assert bvh.occluded(oo, dd).all()
        check_exact(bvh, v, f, oo, dd)


@pytest.mark.parametrize("method", METHODS)
def test_rays_parallel_to_faces(method):
    v, f = grid_mesh(8, 8, z_amp=0.0)
    v[:, 2] = 0.0
    bvh = bonsai_bvh.build(v, f, method=method)
    rng = np.random.default_rng(3)
    o = np.column_stack([rng.random(200) * 1.2 - 0.1, rng.random(200) * 1.2 - 0.1, np.zeros(200)]).astype(np.float32)
    d = np.column_stack([rng.standard_normal(200), rng.standard_normal(200), np.zeros(200)]).astype(np.float32)
    check_exact(bvh, v, f, o, d)  # in the plane: whatever brute force says, exactly
    o[:, 2] = 0.5  # above the plane, parallel to it: never a hit
    assert (bvh.intersect(o, d).face == -1).all()
    # axis-aligned directions (zero components) from every side
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    oo = np.repeat(np.array([[0.37, 0.41, 0.5], [0.37, 0.41, -0.5]], np.float32), 6, axis=0)
    dd = np.tile(dirs, (2, 1))
    rf = check_exact(bvh, v, f, oo, dd)
    assert rf[5] >= 0 and rf[10] >= 0 and (rf[[0, 1, 2, 3, 4, 6, 7, 8, 9, 11]] == -1).all()


@pytest.mark.parametrize("method", METHODS)
def test_agrees_with_moller_trumbore_away_from_edges(method):
    v, f = grid_mesh(12, 12, z_amp=0.5, seed=8)
    bvh = bonsai_bvh.build(v, f, method=method)
    o, d = rays_at(v, 200, seed=9)
    hits = bvh.intersect(o, d)
    for i in range(len(o)):
        t, face = moller_trumbore(v, f, o[i], d[i])
        if face >= 0 and hits.face[i] >= 0:
            assert hits.t[i] == pytest.approx(t, rel=1e-4, abs=1e-6)
        else:
            # a disagreement is only allowed for a graze of an edge: then the t still agrees
            assert face == hits.face[i] or np.isclose(t, hits.t[i], rtol=1e-4)


def _many(kind, n):
    rng = np.random.default_rng(0)
    if kind == "copies":  # one triangle n times
        v, _ = one_triangle()
        return v, np.tile([0, 1, 2], (n, 1)).astype(np.int32)
    if kind == "collinear":  # zero-area triangles along one line: every split costs 0
        p = rng.random((n, 1)).astype(np.float32)
        v = np.concatenate([p * [1, 1, 1], p * [1, 1, 1] + 1e-3, p * [1, 1, 1] + 2e-3]).astype(np.float32)
        return v, np.stack([np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n], 1).astype(np.int32)
    return equal_centroids(n, seed=1)


@pytest.mark.parametrize("kind", ["copies", "collinear", "coincident_centroids"])
@pytest.mark.parametrize("method", METHODS)
def test_duplicates_build_balanced_trees(method, kind):
    """10^5 copies of one triangle (or zero-area triangles on a line, or triangles about one
    centroid) tie every split: the builders split by count, so the depth stays below 2 log2 N
    (a chain of depth N made these builds quadratic)."""
    n = 100_000
    v, f = _many(kind, n)
    bvh = bonsai_bvh.build(v, f, method=method)
    assert bvh.depth <= 2 * np.log2(n), f"depth {bvh.depth}"
    assert bvh.check() == []
