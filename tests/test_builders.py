"""Every registered builder, on generated meshes: exact hits against brute force, structural
invariants, the SAH recomputed independently, determinism across thread counts."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from conftest import grid_mesh, mixed_mesh, rays_at, triangle_soup
from reference import brute_force_closest, sah_reference

import bonsai_bvh

METHODS = bonsai_bvh.methods()
MESHES = {
    "soup": lambda: triangle_soup(1500, seed=3),
    "grid": lambda: grid_mesh(20, 20),
    "mixed": lambda: mixed_mesh(),
}


@pytest.fixture(scope="module", params=list(MESHES))
def mesh(request):
    v, f = MESHES[request.param]()
    o, d = rays_at(v, 300, seed=7)
    return v, f, o, d, brute_force_closest(v, f, o, d)


@pytest.mark.parametrize("method", METHODS)
def test_hits_equal_brute_force(method, mesh):
    v, f, o, d, (rt, rf, ru, rv) = mesh
    bvh = bonsai_bvh.build(v, f, method=method)
    assert (rf >= 0).mean() > 0.2, "the ray set should hit something"
    for width in (2, 4, 8):
        hits = bvh.intersect(o, d, width=width)
        np.testing.assert_array_equal(hits.face, rf, err_msg=f"{method} width {width}")
        np.testing.assert_array_equal(hits.t, rt)
        np.testing.assert_array_equal(hits.u, ru)
        np.testing.assert_array_equal(hits.v, rv)
        np.testing.assert_array_equal(bvh.occluded(o, d, width=width), rf >= 0)


@pytest.mark.parametrize("method", METHODS)
def test_ray_interval(method, mesh):
    v, f, o, d, (rt, rf, _, _) = mesh
    bvh = bonsai_bvh.build(v, f, method=method)
    t_max = np.where(rf >= 0, rt * 0.999, 1.0).astype(np.float32)  # just before the first hit
    np.testing.assert_array_equal(bvh.occluded(o, d, t_max=t_max), brute_force_closest(v, f, o, d, 0, t_max)[1] >= 0)
    t_min = np.where(rf >= 0, rt * 1.001, 0.0).astype(np.float32)  # just after it: the next hit or a miss
    exp = brute_force_closest(v, f, o, d, t_min, np.inf)
    hits = bvh.intersect(o, d, t_min=t_min)
    np.testing.assert_array_equal(hits.face, exp[1])
    np.testing.assert_array_equal(hits.t, exp[0])


@pytest.mark.parametrize("method", METHODS)
def test_invariants_and_sah(method, mesh):
    v, f = mesh[0], mesh[1]
    for max_leaf in (1, 4, 8):
        bvh = bonsai_bvh.build(v, f, method=method, max_leaf_size=max_leaf)
        assert bvh.check() == []
        assert bvh.nodes.count.max() <= max_leaf
        assert bvh.sah() == pytest.approx(sah_reference(bvh), rel=1e-9)
        st = bvh.stats()
        for key in ("method", "triangles", "references", "nodes", "leaves", "depth", "sah", "bytes",
                    "build_seconds", "phases"):
            assert key in st
        assert st["triangles"] == len(f) and st["nodes"] == bvh.n_nodes
        assert st["leaves"] == (bvh.n_nodes + 1) // 2
        assert st["bytes"] > 0 and st["build_seconds"] > 0 and st["phases"]
        assert abs(sum(st["phases"].values()) - st["build_seconds"]) < 0.05 + 0.05 * st["build_seconds"]


@pytest.mark.parametrize("method", METHODS)
def test_sah_costs_change_the_tree(method, mesh):
    v, f = mesh[0], mesh[1]
    cheap = bonsai_bvh.build(v, f, method=method, traversal_cost=0.0)
    dear = bonsai_bvh.build(v, f, method=method, traversal_cost=8.0, max_leaf_size=32)
    assert dear.nodes.count[dear.nodes.count > 0].mean() > cheap.nodes.count[cheap.nodes.count > 0].mean()
    assert dear.sah() == pytest.approx(sah_reference(dear, ct=8.0), rel=1e-9)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs at least 2 Numba threads")
@pytest.mark.parametrize("method", METHODS)
def test_thread_count_does_not_change_the_tree(method):
    v, f = triangle_soup(20000, seed=11, spread=30)  # large enough for parallel tasks
    a = bonsai_bvh.build(v, f, method=method, n_threads=1)
    b = bonsai_bvh.build(v, f, method=method, n_threads=2)
    for x, y in zip(a.nodes, b.nodes):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.prim_ids, b.prim_ids)
    np.testing.assert_array_equal(a.ref_lower, b.ref_lower)
    assert a.check() == []


@pytest.mark.parametrize("method", METHODS)
def test_larger_mesh_parallel_paths(method):
    """A mesh above the parallel task threshold, so the breadth-first levels and tasks run."""
    v, f = triangle_soup(40000, seed=5, spread=50, size=0.3)
    bvh = bonsai_bvh.build(v, f, method=method)
    assert bvh.check() == []
    o, d = rays_at(v, 120, seed=2)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


def test_sweep_is_at_least_as_good_as_binned(mesh):
    v, f = mesh[0], mesh[1]
    assert bonsai_bvh.build(v, f, method="sweep").sah() <= bonsai_bvh.build(v, f, method="binned").sah() * 1.02
