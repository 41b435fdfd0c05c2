"""Pickling a BVH: as compact as save, checked again on unpickling, the same hits afterwards."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from conftest import mixed_mesh, rays_at

import bonsai_bvh


@pytest.mark.parametrize("method", ["binned", "sbvh"])
def test_round_trip_and_size(method, tmp_path):
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f, method=method)
    o, d = rays_at(v, 500)
    before = bvh.intersect(o, d)
    bvh.closest_point(o[:10])  # caches (layouts, triangles) must not travel
    data = pickle.dumps(bvh, protocol=pickle.HIGHEST_PROTOCOL)
    saved = bvh.save(tmp_path / "t.npz").stat().st_size
    assert len(data) <= saved * 1.01, (len(data), saved)
    back = pickle.loads(data)
    for name in ("vertices", "faces", "prim_ids", "ref_lower", "ref_upper"):
        np.testing.assert_array_equal(getattr(back, name), getattr(bvh, name))
    for a, b in zip(back.nodes, bvh.nodes):
        np.testing.assert_array_equal(a, b)
    assert (back.method, back.options, back.depth, back.build_stats) == (bvh.method, bvh.options, bvh.depth,
                                                                          bvh.build_stats)
    assert not back.vertices.flags.writeable
    after = back.intersect(o, d)
    np.testing.assert_array_equal(after.t, before.t)
    np.testing.assert_array_equal(after.face, before.face)
    c = copy.deepcopy(bvh)
    np.testing.assert_array_equal(c.intersect(o, d).face, before.face)


def test_refit_state_travels():
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f)
    first = bvh.sah()
    bvh.refit((v * 1.5 + 1).astype(np.float32))
    back = pickle.loads(pickle.dumps(bvh))
    assert back.refit(back.vertices)["first_sah"] == pytest.approx(first, rel=1e-12)


def test_damaged_state_is_refused():
    v, f = mixed_mesh()
    bvh = bonsai_bvh.build(v, f)
    fn, (cls, state) = bvh.__reduce__()
    bad = dict(state, node_first=np.full_like(state["node_first"], 10**6))
    with pytest.raises(ValueError, match="pickled BVH"):
        fn(cls, bad)
    bad = dict(state, prim_ids=state["prim_ids"].astype(np.int64))
    with pytest.raises(ValueError, match="prim_ids"):
        fn(cls, bad)
