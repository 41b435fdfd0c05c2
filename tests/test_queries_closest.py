"""BVH.closest_point and BVH.signed_distance against float64 brute force."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, scene_path, triangle_soup
from test_queries_reference import box_mesh, closest_f64, icosphere

import bonsai_bvh


def _points(v, n, seed, spread=0.3):
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0).astype(float), v.max(0).astype(float)
    ext = hi - lo
    return lo - spread * ext + rng.random((n, 3)) * (1 + 2 * spread) * ext


def _check(bvh, v, f, p, cp):
    scale = float(np.abs(v).max()) + float(np.abs(p).max())
    for i in range(len(p)):
        d2 = closest_f64(v, f, p[i])
        best = d2.min()
        assert abs(cp.distance[i] ** 2 - best) <= 1e-9 * scale**2, i
        # the face returned is at the best distance (ties: any of them, the smallest id)
        assert abs(d2[cp.face[i]] - best) <= 1e-9 * scale**2
        tied = np.flatnonzero(np.abs(d2 - best) <= 1e-12 * scale**2)
        assert cp.face[i] <= tied.max()
    # the point lies on its face at (u, v) and at the distance reported
    tri = v[f[cp.face]].astype(np.float64)
    q = (1 - cp.u - cp.v)[:, None] * tri[:, 0] + cp.u[:, None] * tri[:, 1] + cp.v[:, None] * tri[:, 2]
    np.testing.assert_allclose(cp.point, q, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.linalg.norm(cp.point - p, axis=1), cp.distance, rtol=1e-12, atol=1e-12 * scale)
    assert ((cp.u >= 0) & (cp.v >= 0) & (cp.u + cp.v <= 1 + 1e-12)).all()


@pytest.mark.parametrize("mesh", ["soup", "grid", "mixed", "sphere"])
def test_random_points_match_float64_brute_force(mesh):
    v, f = {"soup": lambda: triangle_soup(500, seed=4), "grid": lambda: grid_mesh(12, 12),
            "mixed": mixed_mesh, "sphere": lambda: icosphere(3)}[mesh]()
    bvh = bonsai_bvh.build(v, f)
    p = _points(v, 300, seed=1)
    cp = bvh.closest_point(p)
    assert cp.point.dtype == np.float64 and cp.face.dtype == np.int32 and cp.distance.dtype == np.float64
    _check(bvh, v, f, p, cp)


def test_points_on_the_surface_and_vertices():
    v, f = icosphere(2)
    bvh = bonsai_bvh.build(v, f)
    rng = np.random.default_rng(2)
    fi = rng.integers(0, len(f), 400)
    b = rng.random((400, 2))
    b = np.where(b.sum(1, keepdims=True) > 1, 1 - b, b)
    tri = v[f[fi]].astype(np.float64)
    p = tri[:, 0] + b[:, :1] * (tri[:, 1] - tri[:, 0]) + b[:, 1:] * (tri[:, 2] - tri[:, 0])
    cp = bvh.closest_point(p)
    assert (cp.distance < 1e-12).all()
    np.testing.assert_allclose(cp.point, p, atol=1e-12)
    cv = bvh.closest_point(v)
    assert (cv.distance == 0).all()
    _check(bvh, v, f, p[:100], bvh.closest_point(p[:100]))


def test_max_distance_and_degenerate_faces():
    v, f = box_mesh(2)
    v = np.concatenate([v, [[5, 5, 5], [5, 5, 5], [6, 6, 6]]]).astype(np.float32)  # a point and a segment
    n = len(v)
    f = np.concatenate([f, [[n - 3, n - 2, n - 1]]]).astype(np.int32)
    bvh = bonsai_bvh.build(v, f)
    p = np.array([[0.5, 0.5, 2.0], [5.5, 5.5, 5.6], [20, 20, 20]])
    cp = bvh.closest_point(p, max_distance=1.5)
    assert cp.face[0] >= 0 and abs(cp.distance[0] - 1.0) < 1e-12
    assert cp.face[1] == len(f) - 1  # the degenerate face (a segment) is the nearest
    np.testing.assert_allclose(cp.distance[1], np.linalg.norm(p[1] - [5.5 + 0.1 / 3] * 3 + [0, 0, 0]), rtol=1e-6)
    assert cp.face[2] == -1 and np.isinf(cp.distance[2]) and np.isnan(cp.point[2]).all()
    full = bvh.closest_point(p)
    np.testing.assert_array_equal(full.face[:2], cp.face[:2])
    assert full.face[2] >= 0
    none = bvh.closest_point(p, max_distance=0.0)
    assert (none.face == -1).all()


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_every_builder_and_layout_gives_the_same_points(method, mixed):
    v, f = mixed
    p = _points(v, 500, seed=3)
    ref = bonsai_bvh.build(v, f, method="sweep").closest_point(p)
    bvh = bonsai_bvh.build(v, f, method=method)
    for width in (2, 4, 8):
        got = bvh.closest_point(p, width=width)
        for name in ref._fields:
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"{method} {width} {name}")


def test_threads_do_not_change_the_result(soup):
    v, f = soup
    bvh = bonsai_bvh.build(v, f)
    p = _points(v, 5000, seed=5)
    a, b = bvh.closest_point(p, n_threads=1), bvh.closest_point(p, n_threads=2)
    for name in a._fields:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_large_coordinates():
    v, f = icosphere(2)
    for scale in (1e4, 1e6, 1e8):
        vs = (v.astype(np.float64) * scale).astype(np.float32)
        bvh = bonsai_bvh.build(vs, f)
        p = _points(vs, 50, seed=6)
        _check(bvh, vs, f, p, bvh.closest_point(p))


def test_signed_distance_sphere_and_box():
    v, f = icosphere(3)
    bvh = bonsai_bvh.build(v, f)
    p = _points(v, 2000, seed=7)
    r = np.linalg.norm(p, axis=1)
    sd = bvh.signed_distance(p)
    clear = np.abs(r - 1) > 0.02
    np.testing.assert_array_equal(sd[clear] < 0, r[clear] < 1)
    np.testing.assert_allclose(np.abs(sd), bvh.closest_point(p).distance)
    bv, bf = box_mesh(3)
    b = bonsai_bvh.build(bv, bf)
    q = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.5], [0.1, 0.5, 0.5]])
    np.testing.assert_allclose(b.signed_distance(q), [-0.5, 0.5, -0.1], atol=1e-7)


def test_bad_input(grid):
    bvh = bonsai_bvh.build(*grid)
    with pytest.raises(ValueError, match="points"):
        bvh.closest_point(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="points"):
        bvh.closest_point([[np.inf, 0, 0]])
    with pytest.raises(ValueError, match="max_distance"):
        bvh.closest_point([[0, 0, 0]], max_distance=-1.0)
    with pytest.raises(TypeError, match="max_distance"):
        bvh.closest_point([[0, 0, 0]], max_distance="far")
    e = bvh.closest_point(np.zeros((0, 3)))
    assert e.point.shape == (0, 3) and e.face.shape == (0,)
    assert bvh.closest_point([0.5, 0.5, 1.0]).face.shape == (1,)


def test_real_scene_against_brute_force():
    mesh = bonsai_bvh.load_mesh(scene_path("bunny.obj.gz"))
    v, f = mesh.vertices, mesh.faces
    bvh = bonsai_bvh.build(mesh, method="bonsais")
    p = _points(v, 40, seed=8)
    _check(bvh, v, f, p, bvh.closest_point(p))
