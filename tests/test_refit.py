"""BVH.refit: new boxes for moved vertices, exact hits afterwards, the SAH watch and rebuilds."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at
from test_queries_reference import all_hits_f64, closest_f64, every_triangle, icosphere

import bonsai_bvh


def _closest_oracle(v, f, o, d):
    t = np.full(len(o), np.inf, np.float32)
    face = np.full(len(o), -1, np.int32)
    for i in range(len(o)):
        ok, tt = every_triangle(v, f, o[i], d[i])
        if ok.any():
            c = np.flatnonzero(ok)
            m = tt[c].min()
            face[i] = c[tt[c] == m].min()
            t[i] = m
    return t, face


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_hits_exact_after_random_motion(method):
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f, method=method)
    bvh.intersect(*rays_at(v, 10))  # a cached layout that refit must renew
    rng = np.random.default_rng(1)
    moved = (v + rng.standard_normal(v.shape) * 0.3).astype(np.float32)
    rep = bvh.refit(moved)
    assert set(rep) == {"sah", "first_sah", "sah_ratio", "rebuilt", "seconds"} and not rep["rebuilt"]
    assert bvh.check() == []
    np.testing.assert_array_equal(bvh.vertices, moved)
    o, d = rays_at(moved, 400, seed=2)
    hits = bvh.intersect(o, d)
    t, face = _closest_oracle(moved, f, o, d)
    np.testing.assert_array_equal(hits.face, face)
    np.testing.assert_array_equal(hits.t, t)
    # the other queries see the new positions too
    p = rays_at(moved, 40, seed=3)[0].astype(np.float64)
    cp = bvh.closest_point(p)
    for i in range(len(p)):
        assert abs(cp.distance[i] ** 2 - closest_f64(moved, f, p[i]).min()) < 1e-9
    ah = bvh.intersect_all(o[:50], d[:50])
    for i in range(50):
        t_ref, f_ref, m_ref = all_hits_f64(moved, f, o[i], d[i])
        if (np.abs(m_ref) > 1e-4).all():
            assert sorted(ah.of_ray(i)[1].tolist()) == sorted(f_ref.tolist())


def test_split_trees_get_whole_triangle_boxes():
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f, method="sbvh")
    assert bvh.n_references > bvh.n_triangles
    first = bvh.sah()
    rep = bvh.refit(v)  # no motion: every reference gets its whole triangle's box
    tri = v[f[bvh.prim_ids]]
    np.testing.assert_array_equal(bvh.ref_lower, tri.min(1))
    np.testing.assert_array_equal(bvh.ref_upper, tri.max(1))
    assert rep["first_sah"] == pytest.approx(first, rel=1e-12) and rep["sah_ratio"] >= 1.0
    assert bvh.check() == []
    o, d = rays_at(v, 300, seed=4)
    t, face = _closest_oracle(v, f, o, d)
    np.testing.assert_array_equal(bvh.intersect(o, d).face, face)


def test_no_motion_keeps_the_boxes_and_the_ratio_is_one():
    v, f = grid_mesh(16, 16)
    bvh = bonsai_bvh.build(v, f)
    lower, upper = bvh.nodes.lower.copy(), bvh.nodes.upper.copy()
    rep = bvh.refit(v)
    np.testing.assert_array_equal(bvh.nodes.lower, lower)
    np.testing.assert_array_equal(bvh.nodes.upper, upper)
    assert rep["sah_ratio"] == 1.0 and rep["sah"] == rep["first_sah"]


def test_degradation_and_rebuild_above():
    v, f = icosphere(3)
    bvh = bonsai_bvh.build(v, f, method="bonsai", max_leaf_size=4)
    rng = np.random.default_rng(5)
    scrambled = v[rng.permutation(len(v))]  # every face now spans the sphere
    rep = bvh.refit(scrambled)
    assert rep["sah_ratio"] > 1.5 and not rep["rebuilt"]
    first = rep["first_sah"]
    rep2 = bvh.refit(scrambled, rebuild_above=1.5)
    assert rep2["rebuilt"] and rep2["sah_ratio"] > 1.5
    assert bvh.method == "bonsai" and bvh.options["max_leaf_size"] == 4
    assert rep2["sah"] == pytest.approx(bvh.sah(), rel=1e-12) and rep2["first_sah"] == rep2["sah"] != first
    assert bvh.check() == []
    o, d = rays_at(scrambled, 200, seed=6)
    t, face = _closest_oracle(scrambled, f, o, d)
    np.testing.assert_array_equal(bvh.intersect(o, d).face, face)
    # a refit after the rebuild is measured against the new tree
    assert bvh.refit(scrambled)["sah_ratio"] == 1.0


def test_threads_do_not_change_the_boxes():
    v, f = mixed_mesh()
    rng = np.random.default_rng(7)
    moved = (v + rng.standard_normal(v.shape)).astype(np.float32)
    a = bonsai_bvh.build(v, f)
    b = bonsai_bvh.build(v, f)
    a.refit(moved, n_threads=1)
    b.refit(moved, n_threads=2)
    np.testing.assert_array_equal(a.nodes.lower, b.nodes.lower)
    np.testing.assert_array_equal(a.nodes.upper, b.nodes.upper)


def test_bad_input_leaves_the_tree_alone():
    v, f = grid_mesh(4, 4)
    bvh = bonsai_bvh.build(v, f)
    with pytest.raises(ValueError, match="shape"):
        bvh.refit(v[:-1])
    with pytest.raises(ValueError, match="vertices"):
        bvh.refit(np.where(np.arange(len(v))[:, None] == 3, np.nan, v))
    with pytest.raises(ValueError, match="rebuild_above"):
        bvh.refit(v, rebuild_above=0.5)
    with pytest.raises(TypeError, match="vertices"):
        bvh.refit("vertices")
    np.testing.assert_array_equal(bvh.vertices, v)
    assert not bvh.vertices.flags.writeable and not bvh.nodes.lower.flags.writeable
