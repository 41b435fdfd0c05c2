"""BVH.winding_number and BVH.contains against float64 brute force (Girard solid angles)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import scene_path
from test_queries_reference import box_mesh, icosphere, octahedron_grid, tetrahedron, winding_f64

import bonsai_bvh


def _points(lo, hi, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    return lo - 0.3 * ext + rng.random((n, 3)) * 1.6 * ext


SHAPES = {
    "sphere": (lambda: icosphere(3), lambda p: np.linalg.norm(p, axis=1) - 1.0),
    "cube": (lambda: box_mesh(3), lambda p: np.max(np.abs(p - 0.5), axis=1) - 0.5),
    "tetrahedron": (tetrahedron, lambda p: np.max(np.stack([-p[:, 0], -p[:, 1], -p[:, 2], p.sum(1) - 1], 1), 1)),
}


@pytest.mark.parametrize("shape", list(SHAPES))
def test_closed_shapes(shape):
    make, sdf = SHAPES[shape]
    v, f = make()
    bvh = bonsai_bvh.build(v, f)
    p = _points(v.min(0), v.max(0), 3000, seed=1)
    s = sdf(p)
    if shape == "sphere":  # the icosphere's faces lie inside the unit sphere: the surface's own distance
        s = np.where(np.abs(s) < 0.02, np.nan, s)
    clear = np.abs(s) > 1e-3
    truth = s < 0
    for method in ("winding", "parity"):
        got = bvh.contains(p, method=method)
        np.testing.assert_array_equal(got[clear], truth[clear], err_msg=method)
    w = bvh.winding_number(p)
    ref = winding_f64(v, f, p[:400])
    np.testing.assert_allclose(w[:400], ref, atol=0.05)
    # accuracy: far-field terms only for very far nodes -> the exact sum
    exact = bvh.winding_number(p[:400], accuracy=1e6)
    np.testing.assert_allclose(exact, ref, atol=1e-9)


def test_error_falls_with_accuracy():
    v, f = icosphere(4)
    bvh = bonsai_bvh.build(v, f)
    p = _points(v.min(0), v.max(0), 300, seed=2)
    ref = winding_f64(v, f, p)
    errs = [np.abs(bvh.winding_number(p, accuracy=a) - ref).max() for a in (1.5, 2.0, 4.0, 8.0)]
    # the error falls about as accuracy ** -2 (measured: 0.065, 0.037, 0.0099, 0.0028)
    assert errs[0] > errs[1] > errs[2] > errs[3] and errs[1] < 0.05 and errs[3] < 5e-3


def test_points_on_the_surface():
    for v, f in (icosphere(2), box_mesh(3), tetrahedron()):
        bvh = bonsai_bvh.build(v, f)
        rng = np.random.default_rng(3)
        fi = rng.integers(0, len(f), 500)
        b = rng.random((500, 2))
        b = np.where(b.sum(1, keepdims=True) > 1, 1 - b, b)
        tri = v[f[fi]].astype(np.float64)
        p = tri[:, 0] + b[:, :1] * (tri[:, 1] - tri[:, 0]) + b[:, 1:] * (tri[:, 2] - tri[:, 0])
        p = np.concatenate([p, v.astype(np.float64)])  # and the vertices (corners, edges)
        w = bvh.winding_number(p)
        assert ((w > -0.05) & (w < 1.05)).all()  # 0, 1 or in between on the surface, to the far-field error
        for method in ("winding", "parity"):
            assert bvh.contains(p, method=method, surface_distance=1e-6).all()
        # just off the surface along the normal, the sign is right
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        q = p[:500]
        assert bvh.contains(q - 1e-4 * n).all()
        assert not bvh.contains(q + 1e-4 * n).any()
        assert bvh.contains(q - 1e-4 * n, method="parity").all()
        assert not bvh.contains(q + 1e-4 * n, method="parity").any()


def test_parity_on_grid_aligned_points_of_an_axis_aligned_mesh():
    v, f = octahedron_grid(6)
    bvh = bonsai_bvh.build(v, f)
    g = np.arange(-7, 8, 1.0)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    l1 = np.abs(p).sum(1)
    off = l1 != 6
    truth = l1 < 6
    np.testing.assert_array_equal(bvh.contains(p[off], method="parity"), truth[off])
    np.testing.assert_array_equal(bvh.contains(p[off]), truth[off])


def test_open_mesh_fills_a_small_hole_and_parity_does_not_apply():
    v, f = icosphere(3)
    keep = v[f].mean(1)[:, 2] < 0.95  # a cap cut off the top
    f_open = f[keep]
    bvh = bonsai_bvh.build(v, f_open)
    p = _points([-1, -1, -1], [1, 1, 1], 2000, seed=4)
    r = np.linalg.norm(p, axis=1)
    w = bvh.winding_number(p)
    ref = winding_f64(v, f_open, p[:300])
    np.testing.assert_allclose(w[:300], ref, atol=0.05)
    deep = r < 0.8
    far = r > 1.3
    assert bvh.contains(p[deep]).all() and not bvh.contains(p[far]).any()
    exact = bvh.winding_number(p[deep], accuracy=1e6)
    assert (exact > 0.5).all() and (exact < 1.0).all()  # the hole lets some of the "inside" out


def test_overlapping_shells_non_manifold_union():
    a_v, a_f = icosphere(3)
    b_v, b_f = icosphere(3, center=(0.8, 0, 0))
    v = np.concatenate([a_v, b_v])
    f = np.concatenate([a_f, b_f + len(a_v)])
    bvh = bonsai_bvh.build(v, f)
    p = _points([-1, -1, -1], [1.8, 1, 1], 3000, seed=5)
    ra = np.linalg.norm(p, axis=1)
    rb = np.linalg.norm(p - [0.8, 0, 0], axis=1)
    clear = (np.abs(ra - 1) > 0.02) & (np.abs(rb - 1) > 0.02)
    both = (ra < 1) & (rb < 1)
    union = (ra < 1) | (rb < 1)
    w = bvh.winding_number(p)
    np.testing.assert_allclose(w[clear & both], 2.0, atol=0.1)  # two shells: twice the far-field error
    np.testing.assert_array_equal(bvh.contains(p)[clear], union[clear])
    # parity: the overlap reads as outside (documented)
    par = bvh.contains(p, method="parity")
    assert not par[clear & both].any()


def test_inward_winding_reads_outside():
    v, f = icosphere(2)
    bvh = bonsai_bvh.build(v, f[:, ::-1])
    w = bvh.winding_number([[0, 0, 0], [3, 0, 0]])
    np.testing.assert_allclose(w, [-1, 0], atol=0.1)
    assert not bvh.contains([0, 0, 0])[0]
    assert bvh.contains([0, 0, 0], method="parity")[0]


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_every_builder_counts_each_face_once(method):
    v, f = icosphere(3)
    bvh = bonsai_bvh.build(v, f, method=method)
    p = _points(v.min(0), v.max(0), 500, seed=6)
    ref = winding_f64(v, f, p[:100])
    np.testing.assert_allclose(bvh.winding_number(p[:100], accuracy=1e6), ref, atol=1e-9)
    np.testing.assert_allclose(bvh.winding_number(p[:100]), ref, atol=0.05)
    truth = np.linalg.norm(p, axis=1) < 1
    clear = np.abs(np.linalg.norm(p, axis=1) - 1) > 0.02
    np.testing.assert_array_equal(bvh.contains(p)[clear], truth[clear])


def test_threads_do_not_change_the_result():
    v, f = icosphere(3)
    bvh = bonsai_bvh.build(v, f)
    p = _points(v.min(0), v.max(0), 5000, seed=7)
    np.testing.assert_array_equal(bvh.winding_number(p, n_threads=1), bvh.winding_number(p, n_threads=2))


def test_bad_input():
    bvh = bonsai_bvh.build(*tetrahedron())
    with pytest.raises(ValueError, match="points"):
        bvh.contains([[0, 0]])
    with pytest.raises(ValueError, match="points"):
        bvh.winding_number([[0, np.nan, 0]])
    with pytest.raises(TypeError, match="points"):
        bvh.contains([["a", "b", "c"]])
    with pytest.raises(ValueError, match="accuracy"):
        bvh.winding_number([[0, 0, 0]], accuracy=0.5)
    with pytest.raises(ValueError, match="method"):
        bvh.contains([[0, 0, 0]], method="rays")
    with pytest.raises(ValueError, match="surface_distance"):
        bvh.contains([[0, 0, 0]], surface_distance=-1)
    assert bvh.contains(np.zeros((0, 3))).shape == (0,)
    assert bvh.contains([0.1, 0.1, 0.1]).tolist() == [True]


def test_real_scene_winding_against_brute_force():
    mesh = bonsai_bvh.load_mesh(scene_path("bunny.obj.gz"))
    bvh = bonsai_bvh.build(mesh)
    lo, hi = mesh.bounds()
    p = _points(lo, hi, 40, seed=8)
    ref = winding_f64(mesh.vertices, mesh.faces, p)
    np.testing.assert_allclose(bvh.winding_number(p), ref, atol=0.05)
    got = bvh.contains(p)
    clear = np.abs(ref - 0.5) > 0.05
    np.testing.assert_array_equal(got[clear], ref[clear] > 0.5)
