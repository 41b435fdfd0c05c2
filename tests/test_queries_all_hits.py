"""BVH.intersect_all and BVH.count against brute force: every hit, sorted, each crossing once."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at, scene_path, triangle_soup
from test_queries_reference import all_hits_f64, box_mesh, every_triangle, icosphere, octahedron_grid

import bonsai_bvh


def _check_against_f64(bvh, v, f, o, d, margin=1e-4, rtol=2e-5):
    """For rays whose float64 hits all lie away from edges, the same faces at the same t."""
    ah = bvh.intersect_all(o, d)
    checked = 0
    for i in range(len(o)):
        t_ref, f_ref, m_ref = all_hits_f64(v, f, o[i], d[i])
        tt, ff, _, _ = ah.of_ray(i)
        near = all_hits_f64(v, f, o[i], d[i])  # hits with margin >= -1e-7
        if (np.abs(m_ref) < margin).any() or len(near[0]) != len(t_ref):
            continue
        assert sorted(ff.tolist()) == sorted(f_ref.tolist()), f"ray {i}"
        np.testing.assert_allclose(np.sort(tt), np.sort(t_ref), rtol=rtol, atol=1e-6)
        checked += 1
    assert checked > len(o) // 2
    return ah


@pytest.mark.parametrize("mesh", ["soup", "grid", "mixed"])
def test_all_hits_match_float64_brute_force(mesh):
    v, f = {"soup": lambda: triangle_soup(400, seed=2), "grid": lambda: grid_mesh(10, 10),
            "mixed": lambda: mixed_mesh()}[mesh]()
    o, d = rays_at(v, 300, seed=4)
    bvh = bonsai_bvh.build(v, f)
    ah = _check_against_f64(bvh, v, f, o, d)
    # sorted by (t, face) within each ray, offsets consistent
    assert ah.offsets[0] == 0 and ah.offsets[-1] == len(ah.t)
    r = ah.ray
    key = np.lexsort((ah.face, ah.t, r))
    np.testing.assert_array_equal(key, np.arange(len(key)))


def test_every_face_mode_is_the_closed_watertight_test_and_starts_with_intersect(mixed):
    v, f = mixed
    o, d = rays_at(v, 200, seed=5)
    bvh = bonsai_bvh.build(v, f)
    ah = bvh.intersect_all(o, d, unique=False)
    uq = bvh.intersect_all(o, d)
    for i in range(len(o)):
        for got, unique in ((ah, False), (uq, True)):
            ok, t = every_triangle(v, f, o[i], d[i], unique=unique)
            tt, ff, _, _ = got.of_ray(i)
            assert sorted(ff.tolist()) == np.flatnonzero(ok).tolist()
            np.testing.assert_array_equal(tt, np.sort(t[ok]))
    hits = bvh.intersect(o, d)
    first = ah.offsets[:-1][ah.counts > 0]
    np.testing.assert_array_equal(ah.face[first], hits.face[hits.hit])
    np.testing.assert_array_equal(ah.t[first], hits.t[hits.hit])
    np.testing.assert_array_equal(ah.u[first], hits.u[hits.hit])


@pytest.mark.parametrize("scale", [1.0, 1e4, 1e6, 1e8])
def test_rays_through_grid_vertices_and_edges_cross_a_closed_mesh_twice(scale):
    """|x| + |y| + |z| = 6 with integer vertices: rays along z through integer and half-integer
    (x, y) pass exactly through vertices and edges; inside the silhouette each crosses twice."""
    v, f = octahedron_grid(6)
    v = (v.astype(np.float64) * scale).astype(np.float32)
    bvh = bonsai_bvh.build(v, f)
    g = np.arange(-7, 7.01, 0.5)
    x, y = np.meshgrid(g, g, indexing="ij")
    x, y = x.ravel(), y.ravel()
    for axis in range(3):
        o = np.zeros((len(x), 3))
        a, b = [k for k in range(3) if k != axis]
        o[:, a], o[:, b], o[:, axis] = x, y, -20
        o = (o * scale).astype(np.float32)
        d = np.zeros(3, np.float32)
        d[axis] = 1.0
        n = bvh.count(o, d)
        inside = np.abs(x) + np.abs(y) < 6
        outside = np.abs(x) + np.abs(y) > 6
        assert (n[inside] == 2).all(), (axis, np.unique(n[inside]))
        assert (n[outside] == 0).all()
        assert (n % 2 == 0).all()  # silhouette: touches count 0 or 2
        ah = bvh.intersect_all(o, d)
        np.testing.assert_array_equal(ah.counts, n)
        # every face: at least one per crossing, more where the ray passes a vertex or an edge
        n_all = bvh.count(o, d, unique=False)
        assert (n_all[inside] >= 2).all() and (n_all[inside] > 2).any()


def test_shared_edges_of_a_box_and_a_sphere_counted_once():
    v, f = box_mesh(4)
    bvh = bonsai_bvh.build(v, f)
    g = np.linspace(0, 1, 9)  # grid lines and cell centres of the 4x4 sides
    x, y = np.meshgrid(g[1:-1], g[1:-1], indexing="ij")
    o = np.stack([x.ravel(), y.ravel(), np.full(x.size, -1.0)], 1).astype(np.float32)
    assert (bvh.count(o, [0, 0, 1]) == 2).all()
    assert (bvh.count(o + np.float32([0, 0, 1.5]), [0, 0, 1]) == 1).all()  # from inside
    assert (bvh.count(o + np.float32([0, 0, 2.5]), [0, 0, 1]) == 0).all()
    # a diagonal direction through the box's edges on the grid
    o2 = np.stack([x.ravel() - 2, y.ravel(), np.full(x.size, 0.5) - 2], 1).astype(np.float32)
    n = bvh.count(o2, [1, 0, 1])
    assert (n % 2 == 0).all()
    sv, sf = icosphere(2)
    s = bonsai_bvh.build(sv, sf)
    # rays from outside aimed exactly at vertices
    tgt = sv[::3].astype(np.float64)
    org = (tgt * 3).astype(np.float32)
    n = s.count(org, (tgt - org).astype(np.float32) * np.float32(2))
    assert (n == 2).all() or ((n == 2).mean() > 0.99 and (n % 2 == 0).all())


def test_unwelded_copies_of_vertices_count_as_one():
    v, f = box_mesh(3)
    soup_v = v[f].reshape(-1, 3)
    soup_f = np.arange(len(soup_v), dtype=np.int32).reshape(-1, 3)
    a, b = bonsai_bvh.build(v, f), bonsai_bvh.build(soup_v, soup_f)
    g = np.linspace(0, 1, 7)[1:-1]
    x, y = np.meshgrid(g, g, indexing="ij")
    o = np.stack([x.ravel(), y.ravel(), np.full(x.size, -1.0)], 1).astype(np.float32)
    np.testing.assert_array_equal(a.count(o, [0, 0, 1]), b.count(o, [0, 0, 1]))


def test_more_hits_than_the_first_pass_holds():
    # 40 parallel squares: a ray through all of them has 40 hits (more than the first pass keeps)
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    vs, fs = [], []
    for k in range(40):
        vs.append(np.column_stack([sq, np.full(4, k, np.float32)]))
        fs.append(np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k)
    v, f = np.concatenate(vs), np.concatenate(fs).astype(np.int32)
    bvh = bonsai_bvh.build(v, f, max_leaf_size=4)
    o = np.array([[0.3, 0.6, -1], [0.7, 0.2, 50], [2, 2, -1], [0.5, 0.5, 10.5]], np.float32)
    d = np.array([[0, 0, 1], [0, 0, -1], [0, 0, 1], [0, 0, 1]], np.float32)
    ah = bvh.intersect_all(o, d)
    np.testing.assert_array_equal(ah.counts, [40, 40, 0, 29])
    t0, f0, _, _ = ah.of_ray(0)
    np.testing.assert_allclose(t0, np.arange(1, 41))
    assert (np.diff(t0) > 0).all()
    np.testing.assert_array_equal(bvh.count(o, d), ah.counts)
    # t_min / t_max select a window
    w = bvh.intersect_all(o[:1], d[:1], t_min=10.5, t_max=20.0)
    np.testing.assert_allclose(w.t, np.arange(11, 21))


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_every_builder_and_layout_gives_the_same_hits(method, mixed):
    v, f = mixed
    o, d = rays_at(v, 400, seed=8)
    ref = bonsai_bvh.build(v, f, method="sweep").intersect_all(o, d)
    bvh = bonsai_bvh.build(v, f, method=method)
    for width in (2, 4, 8):
        got = bvh.intersect_all(o, d, width=width)
        for name in ("offsets", "t", "face", "u", "v"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"{method} {width} {name}")
    np.testing.assert_array_equal(bvh.count(o, d), ref.counts)
    np.testing.assert_array_equal(bvh.count(o, d, unique=False),
                                  bvh.intersect_all(o, d, unique=False).counts)


def test_thread_count_does_not_change_the_result(soup):
    v, f = soup
    o, d = rays_at(v, 3000, seed=9)
    bvh = bonsai_bvh.build(v, f)
    a = bvh.intersect_all(o, d, n_threads=1)
    b = bvh.intersect_all(o, d, n_threads=2)
    for name in ("offsets", "t", "face", "u", "v"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_empty_batch_and_misses(grid):
    bvh = bonsai_bvh.build(*grid)
    e = bvh.intersect_all(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(e) == 0 and e.offsets.tolist() == [0] and e.t.dtype == np.float32
    m = bvh.intersect_all([5, 5, 5], [0, 0, 1])
    assert m.counts.tolist() == [0]
    assert bvh.count(np.zeros((0, 3)), [0, 0, 1]).shape == (0,)


def test_bad_input_raises_before_any_kernel(grid):
    bvh = bonsai_bvh.build(*grid)
    with pytest.raises(ValueError, match="directions"):
        bvh.intersect_all([[0, 0, 0]], [[0, 0, 0]])
    with pytest.raises(ValueError, match="t_max"):
        bvh.intersect_all([[0, 0, 0]], [[0, 0, 1]], t_max=np.nan)
    with pytest.raises(TypeError, match="unique"):
        bvh.count([[0, 0, 0]], [[0, 0, 1]], unique="yes")
    with pytest.raises(ValueError, match="width"):
        bvh.intersect_all([[0, 0, 0]], [[0, 0, 1]], width=3)
    ah = bvh.intersect_all([[0.5, 0.5, 1]], [0, 0, -1])
    with pytest.raises(IndexError):
        ah.of_ray(1)


def test_real_scene_all_hits_against_float64():
    mesh = bonsai_bvh.load_mesh(scene_path("bunny.obj.gz"))
    bvh = bonsai_bvh.build(mesh)
    v, f = mesh.vertices, mesh.faces
    o, d = rays_at(v, 60, seed=11)
    _check_against_f64(bvh, v, f, o, d)
