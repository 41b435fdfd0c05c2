"""The public entry point: methods and options checked, input validated and coerced, results typed."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, triangle_soup
from reference import brute_force_closest

import bonsai_bvh
from bonsai_bvh.options import BinnedOptions, SweepOptions

V, F = grid_mesh(6, 6)


def test_registry_lists_methods():
    m = bonsai_bvh.methods()
    assert "sweep" in m and "binned" in m
    for name in m:
        assert issubclass(bonsai_bvh.method_options(name), bonsai_bvh.options.BuildOptions)


def test_unknown_method_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown method 'bogus'.*valid methods: .*binned"):
        bonsai_bvh.build(V, F, method="bogus")
    with pytest.raises(TypeError, match="method must be a string"):
        bonsai_bvh.build(V, F, method=3)


def test_unknown_option_lists_valid_ones():
    with pytest.raises(TypeError, match=r"unknown option 'max_leafsize' for method 'binned'; valid options: .*max_leaf_size"):
        bonsai_bvh.build(V, F, method="binned", max_leafsize=4)
    with pytest.raises(TypeError, match="n_bins"):
        bonsai_bvh.build(V, F, method="sweep", n_bins=8)  # binned's option, not sweep's


@pytest.mark.parametrize("kw, exc, text", [
    (dict(max_leaf_size=0), ValueError, "max_leaf_size must be in"),
    (dict(max_leaf_size=2.5), TypeError, "max_leaf_size must be an integer"),
    (dict(max_leaf_size=True), TypeError, "max_leaf_size must be an integer"),
    (dict(intersection_cost=0.0), ValueError, "intersection_cost must be >"),
    (dict(traversal_cost=float("nan")), ValueError, "traversal_cost must be finite"),
    (dict(traversal_cost="1"), TypeError, "traversal_cost must be a real number"),
    (dict(n_threads=0), ValueError, "n_threads must be in"),
    (dict(n_threads=10**6), ValueError, "n_threads must be in"),
    (dict(n_bins=1), ValueError, "n_bins must be in"),
    (dict(min_leaf_size=9, max_leaf_size=8), ValueError, "min_leaf_size"),
])
def test_bad_option_values(kw, exc, text):
    with pytest.raises(exc, match=text):
        bonsai_bvh.build(V, F, method="binned", **kw)


def test_options_object():
    bvh = bonsai_bvh.build(V, F, method="binned", options=BinnedOptions(n_bins=8, max_leaf_size=2))
    assert bvh.options["n_bins"] == 8 and bvh.options["max_leaf_size"] == 2
    with pytest.raises(TypeError, match="takes options of type BinnedOptions"):
        bonsai_bvh.build(V, F, method="binned", options=SweepOptions())
    with pytest.raises(TypeError, match="either options= or keyword options"):
        bonsai_bvh.build(V, F, method="binned", options=BinnedOptions(), n_bins=4)
    with pytest.raises(dataclass_error()):
        BinnedOptions().n_bins = 3  # frozen


def dataclass_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def _one_past_the_end(row):
    """``F`` with one index of ``row`` equal to ``len(V)``: the first index past the end."""
    f = F.copy()
    f[row, 1] = len(V)
    return f


@pytest.mark.parametrize("vertices, faces, exc, text", [
    (np.zeros((4, 2)), F[:1], ValueError, r"vertices must have shape \(V, 3\), got \(4, 2\)"),
    (V, _one_past_the_end(3), ValueError, "faces index out of range: row 3"),
    (np.zeros((0, 3)), np.zeros((0, 3), int), ValueError, "vertices is empty"),
    (V, np.zeros((0, 3), int), ValueError, "faces is empty"),
    (V, F.reshape(-1), ValueError, r"faces must have shape \(F, 3\)"),
    (V, F + len(V), ValueError, "faces index out of range: row 0"),
    (V, -F - 1, ValueError, "faces index out of range"),
    (np.where(np.arange(len(V))[:, None] == 5, np.nan, V), F, ValueError, "vertices must be finite.*row 5"),
    (np.full_like(V, np.inf), F, ValueError, "vertices must be finite"),
    (V.astype(np.float64) * 1e39, F, ValueError, r"vertices must lie within \+-1.8e\+18"),
    (V.astype(np.float64) * 1e41, F, ValueError, r"vertices must lie within"),  # beyond float32 too
    (np.where(np.arange(len(V))[:, None] == 7, 2e18, V), F, ValueError, r"must lie within.*row 7"),
    (V.astype(np.complex64), F, TypeError, "vertices must have a real or integer dtype"),
    (V.astype(bool), F, TypeError, "vertices must have a real or integer dtype"),
    (V, F.astype(np.float64) + 0.5, TypeError, "faces must hold integer vertex indices"),
    ([[0, 0], [1]], F, TypeError, "vertices must be convertible"),
    (V, None, TypeError, "faces is required"),
])
def test_bad_input(vertices, faces, exc, text):
    with pytest.raises(exc, match=text):
        bonsai_bvh.build(vertices, faces)


def test_input_dtypes_are_coerced():
    o, d = np.array([[0.3, 0.4, 2.0]]), np.array([[0.0, 0.0, -1.0]])
    ref = bonsai_bvh.build(V, F).intersect(o, d)
    for vd, fd in ((np.float64, np.int64), (np.float16, np.uint16), (np.int32, np.int8)):
        vv = (V * 8).astype(vd) if np.issubdtype(vd, np.integer) else V.astype(vd)
        bvh = bonsai_bvh.build(vv, F.astype(fd) if fd != np.int8 else (F % 100).astype(fd))
        assert bvh.vertices.dtype == np.float32 and bvh.faces.dtype == np.int32
        assert bvh.vertices.flags.c_contiguous and bvh.faces.flags.c_contiguous
    hits = bonsai_bvh.build(V.astype(np.float64), F.astype(np.int64)).intersect(o, d)
    assert hits.face[0] == ref.face[0] and hits.t[0] == ref.t[0]
    # non-contiguous input
    bvh = bonsai_bvh.build(np.asfortranarray(V), F[:, [0, 1, 2]])
    assert bvh.check() == []


def test_mesh_objects_are_accepted():
    bvh = bonsai_bvh.build(bonsai_bvh.Mesh(V, F))
    assert bvh.n_triangles == len(F)
    trimesh = pytest.importorskip("trimesh")
    tm = trimesh.Trimesh(V, F, process=False)
    assert bonsai_bvh.build(tm, method="sweep").n_triangles == len(F)


def test_bvh_keeps_private_copies():
    v = V.copy()
    bvh = bonsai_bvh.build(v, F)
    v[:] = 0  # the caller edits its array afterwards
    o, d = np.array([[0.3, 0.4, 2.0]], np.float32), np.array([[0.0, 0.0, -1.0]], np.float32)
    assert bvh.intersect(o, d).face[0] >= 0
    with pytest.raises(ValueError):
        bvh.nodes.lower[0, 0] = 1  # results are read-only


def test_hits_object_and_ray_arguments():
    bvh = bonsai_bvh.build(V, F)
    o, d = np.array([0.3, 0.4, 2.0]), np.array([0.0, 0.0, -1.0])
    h = bvh.intersect(o, d)  # a single (3,) ray
    assert len(h) == 1 and h.t.dtype == np.float32 and h.face.dtype == np.int32
    assert h.u.dtype == np.float32 and h.v.dtype == np.float32 and h.hit[0]
    many = bvh.intersect(o, np.tile(d, (5, 1)))  # origin broadcast
    assert many.t.shape == (5,) and (many.t == h.t[0]).all()
    miss = bvh.intersect(o, -d)
    assert miss.face[0] == -1 and np.isinf(miss.t[0]) and miss.u[0] == 0
    # barycentrics reproduce the hit point
    tri = bvh.vertices[bvh.faces[h.face[0]]].astype(np.float64)
    p = (1 - h.u[0] - h.v[0]) * tri[0] + h.u[0] * tri[1] + h.v[0] * tri[2]
    np.testing.assert_allclose(p, o + h.t[0] * d, atol=1e-5)


@pytest.mark.parametrize("args, exc, text", [
    ((np.zeros((3, 2)), np.ones((3, 3))), ValueError, r"origins must have shape \(n, 3\)"),
    ((np.zeros((3, 3)), np.ones((4, 3))), ValueError, "same number of rays"),
    ((np.zeros((1, 3)), np.zeros((1, 3))), ValueError, "directions must be non-zero"),
    ((np.full((1, 3), np.nan), np.ones((1, 3))), ValueError, "origins must be finite"),
    ((np.zeros((1, 3)), np.full((1, 3), np.inf)), ValueError, "directions must be finite"),
    ((np.zeros((1, 3), complex), np.ones((1, 3))), TypeError, "origins must have a real"),
    ((np.full((1, 3), 3e18), np.ones((1, 3))), ValueError, r"origins must lie within \+-1.8e\+18"),
    ((np.zeros((1, 3)), np.full((1, 3), 1e-30)), ValueError, "directions must have a component of magnitude"),
    ((np.zeros((1, 3)), np.full((1, 3), 1e-44)), ValueError, "directions must have a component"),  # denormal
])
def test_bad_rays(args, exc, text):
    bvh = bonsai_bvh.build(V, F)
    with pytest.raises(exc, match=text):
        bvh.intersect(*args)
    with pytest.raises(exc, match=text):
        bvh.occluded(*args)


@pytest.mark.parametrize("threads", [1, 2])
def test_bad_rays_found_in_a_large_batch(threads):
    """The one-pass check (``kernels/scan.py``) scans parts of 16384 rows in parallel: a bad row in
    any part is found, and the first bad row of the whole batch is the one reported, whichever part
    holds it and whatever the threads."""
    bvh = bonsai_bvh.build(V, F)
    n = 50_000
    o, d = np.zeros((n, 3)), np.ones((n, 3))
    o2, d2 = o.copy(), d.copy()
    d2[[20001, 40000]] = 0  # two bad directions in two parts: the first is reported
    with pytest.raises(ValueError, match="directions must be non-zero, got .* at row 20001"):
        bvh.intersect(o2, d2, n_threads=threads)
    o2[[45000, 30000]] = 5e18  # and bad origins in parts 2 and 1: origins are checked first
    with pytest.raises(ValueError, match=r"origins must lie within .* at row 30000"):
        bvh.occluded(o2, d2, n_threads=threads)
    d3 = d.copy()
    d3[16384, 2] = np.nan  # the first row of the second part
    with pytest.raises(ValueError, match="directions must be finite, got .* at row 16384"):
        bvh.intersect(o, d3, n_threads=threads)
    assert bvh.intersect(o, d, n_threads=threads).face.shape == (n,)  # and a good batch passes


def test_bad_ray_bounds_and_width():
    bvh = bonsai_bvh.build(V, F)
    o, d = np.zeros((2, 3)), np.ones((2, 3))
    with pytest.raises(ValueError, match=r"t_max must be a scalar or have shape \(2,\)"):
        bvh.intersect(o, d, t_max=np.ones(3))
    with pytest.raises(ValueError, match="t_min must not be NaN"):
        bvh.intersect(o, d, t_min=np.nan)
    with pytest.raises(ValueError, match="width must be one of"):
        bvh.intersect(o, d, width=3)
    with pytest.raises(ValueError, match="n_threads must be in"):
        bvh.intersect(o, d, n_threads=0)


def test_empty_ray_batch():
    bvh = bonsai_bvh.build(V, F)
    h = bvh.intersect(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(h) == 0
    assert bvh.occluded(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)


def test_traversal_stats():
    v, f = triangle_soup(3000, seed=9)
    bvh = bonsai_bvh.build(v, f)
    o, d = np.array([[5.0, 5.0, -20.0]] * 4, np.float32), np.array([[0, 0, 1.0]] * 4, np.float32)
    d[1] = [0, 0, -1.0]  # pointing away from everything
    st = bvh.traversal_stats(o, d)
    assert st["node_visits"].shape == (4,) and st["triangle_tests"].dtype == np.int32
    assert st["node_visits"][1] == 1 and st["triangle_tests"][1] == 0  # only the root is visited
    assert st["triangle_tests"][0] > 0 and st["mean_node_visits"] > 0
    ref = brute_force_closest(v, f, o, d)
    np.testing.assert_array_equal(st["hits"].face, ref[1])
    anyst = bvh.traversal_stats(o, d, any_hit=True)
    assert (anyst["triangle_tests"] <= st["triangle_tests"]).all()
    np.testing.assert_array_equal(anyst["hits"], ref[1] >= 0)


def test_progress_callback_sees_the_phases():
    seen = []
    bvh = bonsai_bvh.build(V, F, progress=lambda stage, frac: seen.append((stage, frac)))
    stages = [s for s, _ in seen]
    assert "references" in stages and "compact" in stages
    assert set(bvh.phases) >= {"references", "compact"}
    assert all(0.0 <= fr <= 1.0 for _, fr in seen)
