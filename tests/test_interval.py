"""The ray interval ``[t_min, t_max]`` is closed and honoured exactly, by ``intersect``,
``occluded`` and ``traversal_stats``, for scalar and per-ray bounds, over several chunks.

Properties that need no reference at all come first: asking again with ``t_max = hits.t`` (or the
point interval ``[t, t]``) finds the same hit, and ``t_max`` one float below the closest hit finds
nothing. The rest is compared with the triangle test on every triangle (bit for bit) and with the
independent float64 reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at, triangle_soup
from reference import brute_force_closest, check_any_float64, check_hits_float64

import bonsai_bvh
from bonsai_bvh import traversal

METHODS = bonsai_bvh.methods()
WIDTHS = (2, 4, 8)


def stacked(n=200):
    """``n`` identical coplanar triangles plus a few more: one leaf of ties (the smallest id wins)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]], np.float32)
    f = np.concatenate([np.tile([0, 1, 2], (n, 1)), np.tile([3, 4, 5], (5, 1))]).astype(np.int32)
    return v, f


MESHES = {"grid": lambda: grid_mesh(16, 16, seed=4), "soup": lambda: triangle_soup(800, seed=8),
          "mixed": mixed_mesh, "stacked": stacked}


@pytest.fixture(scope="module", params=list(MESHES))
def case(request):
    v, f = MESHES[request.param]()
    o, d = rays_at(v, 400, seed=13)
    if request.param == "stacked":  # rays down through the stack
        rng = np.random.default_rng(2)
        o = np.column_stack([rng.random(400) * 0.6, rng.random(400) * 0.6, np.full(400, 2.0)]).astype(np.float32)
        d = np.column_stack([rng.standard_normal(400) * 0.1, rng.standard_normal(400) * 0.1,
                             -np.ones(400)]).astype(np.float32)
    return request.param, v, f, o, d


@pytest.mark.parametrize("method", METHODS)
def test_asking_again_with_t_max_at_the_hit_finds_it(method, case):
    name, v, f, o, d = case
    bvh = bonsai_bvh.build(v, f, method=method)
    for width in WIDTHS:
        hits = bvh.intersect(o, d, width=width)
        hit = hits.face >= 0
        assert hit.sum() > 50, name
        t = np.where(hit, hits.t, np.float32(1.0))
        again = bvh.intersect(o, d, t_max=t, width=width)
        np.testing.assert_array_equal(again.face[hit], hits.face[hit])
        np.testing.assert_array_equal(again.t[hit], hits.t[hit])
        np.testing.assert_array_equal(bvh.occluded(o, d, t_max=t, width=width)[hit], True)
        # the point interval [t, t]: the same hit, and occluded
        point = bvh.intersect(o, d, t_min=t, t_max=t, width=width)
        np.testing.assert_array_equal(point.face[hit], hits.face[hit])
        np.testing.assert_array_equal(point.t[hit], hits.t[hit])
        np.testing.assert_array_equal(bvh.occluded(o, d, t_min=t, t_max=t, width=width)[hit], True)
        # one float below the closest hit there is nothing
        below = np.nextafter(t, np.float32(-np.inf))
        assert (bvh.intersect(o, d, t_max=below, width=width).face[hit] == -1).all()
        assert not bvh.occluded(o, d, t_max=below, width=width)[hit].any()
        st = bvh.traversal_stats(o, d, t_max=below, width=width)
        assert (st["hits"].face[hit] == -1).all()


@pytest.mark.parametrize("method", ["binned", "bonsais", "sbvh"])
def test_bounds_against_the_references(method, case):
    name, v, f, o, d = case
    bvh = bonsai_bvh.build(v, f, method=method)
    first = brute_force_closest(v, f, o, d)
    hit = first[1] >= 0
    rng = np.random.default_rng(5)
    just_after = np.where(hit, np.nextafter(first[0], np.float32(np.inf)), np.float32(0.0))
    scale = float(np.abs(v).max() + np.abs(o).max())
    bounds = [
        (0.0, np.inf),
        (0.0, float(np.median(first[0][hit]))),                              # scalar t_max
        (just_after, np.inf),                                                # per-ray t_min: the next hit
        (rng.random(len(o)).astype(np.float32) * scale, np.inf),             # random per-ray t_min
        (0.0, (rng.random(len(o)) * scale).astype(np.float32)),              # random per-ray t_max
        (-np.inf, np.inf),                                                   # behind the origin too
        (-scale, -1e-3 * scale),                                             # only behind it
    ]
    for t_min, t_max in bounds:
        ref = brute_force_closest(v, f, o, d, t_min, t_max)
        for width in WIDTHS:
            hits = bvh.intersect(o, d, t_min=t_min, t_max=t_max, width=width)
            for got, want in zip((hits.t, hits.face, hits.u, hits.v), ref):
                np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(bvh.occluded(o, d, t_min=t_min, t_max=t_max, width=width), ref[1] >= 0)
        check_hits_float64(hits, v, f, o, d, t_min, t_max)
        check_any_float64(ref[1] >= 0, v, f, o, d, t_min, t_max)


def test_stacked_ties_go_to_the_smallest_face_at_every_bound():
    v, f = stacked()
    bvh = bonsai_bvh.build(v, f, method="sweep", max_leaf_size=64)
    o = np.array([[0.2, 0.2, 2.0], [0.2, 0.2, -1.0]], np.float32)
    d = np.array([[0, 0, -1.0], [0, 0, 1.0]], np.float32)
    h = bvh.intersect(o, d)
    np.testing.assert_array_equal(h.face, [200, 0])  # the z = 0.5 copies from above, z = 0 from below
    np.testing.assert_allclose(h.t, [1.5, 1.0], rtol=1e-6)
    only = bvh.intersect(o, d, t_min=h.t, t_max=h.t)
    np.testing.assert_array_equal(only.face, [200, 0])
    far = bvh.intersect(o, d, t_min=np.nextafter(h.t, np.float32(np.inf)))
    np.testing.assert_array_equal(far.face, [0, 200])
    np.testing.assert_allclose(far.t, [2.0, 1.5], rtol=1e-6)


@pytest.mark.parametrize("method", ["binned", "bonsai", "sbvh"])
def test_results_do_not_depend_on_chunking(method, monkeypatch):
    v, f = triangle_soup(600, seed=21)
    o, d = rays_at(v, 1000, seed=3)
    rng = np.random.default_rng(8)
    t_min = (rng.random(len(o)) * 2).astype(np.float32)
    t_max = (t_min + rng.random(len(o)) * 30).astype(np.float32)
    bvh = bonsai_bvh.build(v, f, method=method)
    whole = bvh.intersect(o, d, t_min=t_min, t_max=t_max)
    whole_any = bvh.occluded(o, d, t_min=t_min, t_max=t_max)
    whole_st = bvh.traversal_stats(o, d, t_min=t_min, t_max=t_max)
    ref = brute_force_closest(v, f, o, d, t_min, t_max)
    np.testing.assert_array_equal(whole.face, ref[1])
    assert (ref[1] >= 0).sum() > 100 and (ref[1] < 0).sum() > 100
    for chunk in (1, 7, 256):
        monkeypatch.setattr(traversal, "CHUNK", chunk)
        part = bvh.intersect(o, d, t_min=t_min, t_max=t_max)
        for got, want in zip((part.t, part.face, part.u, part.v), (whole.t, whole.face, whole.u, whole.v)):
            np.testing.assert_array_equal(got, want, err_msg=f"CHUNK={chunk}")
        np.testing.assert_array_equal(bvh.occluded(o, d, t_min=t_min, t_max=t_max), whole_any)
        st = bvh.traversal_stats(o, d, t_min=t_min, t_max=t_max)
        np.testing.assert_array_equal(st["node_visits"], whole_st["node_visits"])
        np.testing.assert_array_equal(st["triangle_tests"], whole_st["triangle_tests"])


def _flip(d):
    return np.ascontiguousarray(-d)


@pytest.mark.parametrize("method", ["binned", "bonsais"])
def test_origins_on_a_surface_hit_it_at_zero_whatever_the_direction(method):
    """An origin exactly on a triangle hits it at t = +0.0 for a direction and its opposite."""
    # a flat grid at z = 0: every origin with z = 0 inside it lies exactly on a triangle
    v, f = grid_mesh(20, 20, z_amp=0.0)
    v[:, 2] = 0
    rng = np.random.default_rng(11)
    n = 2000
    o = np.column_stack([rng.random(n) * 0.98 + 0.01, rng.random(n) * 0.98 + 0.01, np.zeros(n)]).astype(np.float32)
    d = rng.standard_normal((n, 3)).astype(np.float32)
    # a bumpy grid: the origins are its vertices, each exactly on several triangles
    v2, f2 = grid_mesh(20, 20, z_amp=0.4, seed=6)
    inner = (v2[:, 0] > 0) & (v2[:, 0] < 1) & (v2[:, 1] > 0) & (v2[:, 1] < 1)
    o2 = v2[inner]
    d2 = rng.standard_normal((len(o2), 3)).astype(np.float32)
    for (vv, ff, oo, dd) in ((v, f, o, d), (v2, f2, o2, d2)):
        bvh = bonsai_bvh.build(vv, ff, method=method)
        for t_max in (np.inf, 0.0):
            a = bvh.intersect(oo, dd, t_max=t_max)
            b = bvh.intersect(oo, _flip(dd), t_max=t_max)
            assert (a.face >= 0).all() and (b.face >= 0).all()
            assert (a.t == 0).all() and (b.t == 0).all() and not np.signbit(a.t).any()
            assert bvh.occluded(oo, dd, t_max=t_max).all() and bvh.occluded(oo, _flip(dd), t_max=t_max).all()
            # [0, 0] on a surface: the slab test must keep boxes of zero length along the interval
            assert bvh.occluded(oo, dd, t_min=0.0, t_max=0.0).all()
        ref = brute_force_closest(vv, ff, oo, dd)
        np.testing.assert_array_equal(a.face, ref[1])
        check_hits_float64(bvh.intersect(oo, dd), vv, ff, oo, dd)
    # just above the flat grid, the sign of the direction decides
    bvh = bonsai_bvh.build(v, f, method=method)
    lifted = (o + np.float32([0, 0, 1e-3])).astype(np.float32)
    up = np.where(d[:, 2:3] > 0, d, -d).astype(np.float32)
    assert not bvh.occluded(lifted, up).any()
    land = lifted[:, :2] - up[:, :2] * (1e-3 / up[:, 2:3])  # where the downward ray meets z = 0
    inside = ((land > 1e-3) & (land < 1 - 1e-3)).all(axis=1)
    assert inside.sum() > 1000 and bvh.occluded(lifted, _flip(up))[inside].all()


def test_t_is_finite_and_right_at_extreme_but_valid_scales():
    """Tiny triangles (edge functions underflow float32) and huge ones (products near float32's
    limit) are hit, with finite t, wherever the float64 reference says so."""
    v1, f = grid_mesh(6, 6, z_amp=0.5, seed=1)
    o1, d = rays_at(v1, 200, seed=7)  # unit-scale directions: t scales with the mesh
    o1 = o1 / np.abs(o1).max()
    for s in (1e-30, 1e-22, 1e-12, 1e12, 1e17, 1.7e18):
        v = (v1 * s).astype(np.float32)
        o = (o1 * s).astype(np.float32)
        bvh = bonsai_bvh.build(v, f)
        hits = bvh.intersect(o, d)
        assert np.isfinite(hits.t[hits.face >= 0]).all()
        assert (hits.face >= 0).sum() > 20, s
        check_hits_float64(hits, v, f, o, d)
        ref = brute_force_closest(v, f, o, d)
        np.testing.assert_array_equal(hits.face, ref[1])
