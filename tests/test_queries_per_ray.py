"""The per-ray functions for users' own @njit code, and hit points and normals as arrays."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from conftest import mixed_mesh, rays_at

import bonsai_bvh
from bonsai_bvh.queries import any_hit, closest_hit, closest_point


@numba.njit(parallel=True)
def _user_kernel(data, o, d, out_t, out_f, out_any, pts, out_dist, out_pf):
    for i in numba.prange(o.shape[0]):
        t, f, u, v = closest_hit(data, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2], 0.0, np.inf)
        out_t[i] = t
        out_f[i] = f
        out_any[i] = any_hit(data, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2], 0.0, 10.0)
        dist, pf, pu, pv, x, y, z = closest_point(data, pts[i, 0], pts[i, 1], pts[i, 2], np.inf)
        out_dist[i] = dist
        out_pf[i] = pf


@pytest.mark.parametrize("width", [2, 4, 8])
def test_user_njit_code_gets_the_batch_results(width):
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f, method="bonsais")
    o, d = rays_at(v, 2000, seed=3)
    d[0] = [0, 0, 1]  # zero components: an infinite inverse, no ZeroDivisionError
    pts = o.astype(np.float64) + 0.5
    n = len(o)
    out_t, out_f = np.empty(n, np.float32), np.empty(n, np.int64)
    out_any, out_dist, out_pf = np.empty(n, np.bool_), np.empty(n), np.empty(n, np.int64)
    _user_kernel(bvh.query_data(width), o, d, out_t, out_f, out_any, pts, out_dist, out_pf)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(out_t, hits.t)
    np.testing.assert_array_equal(out_f, hits.face)
    np.testing.assert_array_equal(out_any, bvh.occluded(o, d, t_max=10.0))
    cp = bvh.closest_point(pts)
    np.testing.assert_array_equal(out_dist, cp.distance)
    np.testing.assert_array_equal(out_pf, cp.face)


def test_points_and_normals_of_hits():
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f)
    o, d = rays_at(v, 1000, seed=4)
    hits = bvh.intersect(o, d)
    p = hits.points(bvh)
    n = hits.normals(bvh)
    h = hits.hit
    assert p.dtype == np.float32 and p.shape == (len(o), 3)
    assert np.isnan(p[~h]).all() and np.isnan(n[~h]).all()
    scale = float(np.abs(v).max())
    np.testing.assert_allclose(p[h], o[h] + hits.t[h, None] * d[h], atol=1e-4 * scale)
    tri = v[f[hits.face[h]]].astype(np.float64)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    raw = np.cross(e1, e2)
    np.testing.assert_allclose(hits.normals(bvh, normalize=False)[h], raw, rtol=1e-5, atol=1e-6)
    ok = np.linalg.norm(raw, axis=1) > 0
    np.testing.assert_allclose(n[h][ok], raw[ok] / np.linalg.norm(raw[ok], axis=1, keepdims=True), atol=1e-6)
    # the same on a mesh instead of the BVH, and for all hits
    np.testing.assert_array_equal(hits.points(bonsai_bvh.Mesh(v, f)), p)
    ah = bvh.intersect_all(o, d)
    pa = ah.points(bvh)
    first = ah.offsets[:-1][ah.counts > 0]
    np.testing.assert_array_equal(pa[first], p[h])
    np.testing.assert_array_equal(ah.normals(bvh)[first], n[h])
    with pytest.raises(ValueError, match="face ids"):
        hits.points(bonsai_bvh.Mesh(v[:3], f[:1]))
    with pytest.raises(TypeError, match="mesh"):
        hits.points("mesh")
