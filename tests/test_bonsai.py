"""Bonsai specifics: the midpoint partition respects T and loses nothing, pruning never loses a
face, degenerate scenes terminate. (Hits, invariants and determinism: test_builders.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mixed_mesh, rays_at, triangle_soup
from reference import brute_force_closest

import bonsai_bvh
from bonsai_bvh.builders.bonsai import auto_mini_tree_size, midpoint_groups
from bonsai_bvh.kernels.aabb import face_references


@pytest.mark.parametrize("t", [2, 16, 100, 1024])
def test_groups_respect_t_and_keep_every_reference(t):
    v, f = triangle_soup(5000, seed=1, spread=20)
    lo, hi, face = face_references(v, f)
    lo0, hi0 = lo.copy(), hi.copy()
    groups = midpoint_groups(lo, hi, face, t)
    sizes = groups[:, 1] - groups[:, 0]
    assert groups[0, 0] == 0 and groups[-1, 1] == len(face) and (groups[1:, 0] == groups[:-1, 1]).all()
    assert (sizes >= 1).all() and (sizes <= t).all()
    assert sorted(face.tolist()) == list(range(len(f)))  # a permutation: nothing lost or duplicated
    np.testing.assert_array_equal(lo, lo0[face])  # rows moved together with their face id
    np.testing.assert_array_equal(hi, hi0[face])


def test_unsplittable_group_stays_whole():
    v = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), (50, 1))  # 50 identical faces
    f = np.arange(150, dtype=np.int32).reshape(-1, 3)
    lo, hi, face = face_references(v, f)
    groups = midpoint_groups(lo, hi, face, 4)
    assert groups.tolist() == [[0, 50]]
    bvh = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=4)
    assert bvh.check() == [] and bvh.build_stats["groups_over_size"] == 1


@pytest.mark.parametrize("kw", [dict(pruning_threshold=0.01), dict(pruning_threshold=0.95),
                                dict(pruning_threshold=float("inf")), dict(pruning_repeat=True),
                                dict(mini_tree_size=64, pruning_repeat=True), dict(mini_tree_size=2)])
def test_pruning_never_loses_a_face(kw):
    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method="bonsai", **kw)
    assert bvh.check() == []
    st = bvh.build_stats
    assert st["top_tree_leaves"] >= st["mini_trees"] or st["pruned_nodes"] == 0
    if kw.get("pruning_threshold") == float("inf"):
        assert st["pruned_nodes"] == 0 and st["top_tree_leaves"] == st["mini_trees"]
    o, d = rays_at(v, 150, seed=3)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


def test_pruning_opens_the_big_mini_trees():
    """A few huge triangles among many small ones: pruning must open the groups they spoil."""
    v, f = mixed_mesh(seed=5)
    off = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=64, pruning_threshold=float("inf"))
    on = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=64)
    assert on.build_stats["pruned_nodes"] > 0 and on.build_stats["mini_trees_pruned"] > 0
    assert off.build_stats["mini_trees_pruned"] == 0
    assert on.sah() < off.sah()


def test_repeat_rule_reaches_ten_leaves_per_mini_tree():
    v, f = triangle_soup(20000, seed=2, spread=40)
    bvh = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=512, pruning_repeat=True)
    st = bvh.build_stats
    assert st["top_tree_leaves"] >= 10 * st["mini_trees"] and st["pruning_rounds"] > 1
    assert bvh.check() == []


def test_auto_mini_tree_size():
    assert auto_mini_tree_size(1000) == 512
    assert auto_mini_tree_size(262_205) == 1024
    assert auto_mini_tree_size(262_205, 64) == 4096
    assert auto_mini_tree_size(10_000_000) == 8192
    for n in (10**4, 10**5, 10**6):
        t = auto_mini_tree_size(n)
        assert 512 <= t <= 8192 and t & (t - 1) == 0


@pytest.mark.parametrize("kw, exc", [(dict(mini_tree_size="big"), ValueError), (dict(mini_tree_size=1), ValueError),
                                     (dict(pruning_threshold=0.0), ValueError),
                                     (dict(pruning_threshold=-1.0), ValueError),
                                     (dict(pruning_repeat="yes"), TypeError)])
def test_bonsai_option_checks(kw, exc):
    v, f = triangle_soup(10)
    with pytest.raises(exc):
        bonsai_bvh.build(v, f, method="bonsai", **kw)


def test_bonsai_quality_close_to_sweep():
    """The paper: Bonsai's trees are about as good as the full sweep's."""
    v, f = triangle_soup(30000, seed=8, spread=60, size=0.5)
    sweep = bonsai_bvh.build(v, f, method="sweep").sah()
    bonsai = bonsai_bvh.build(v, f, method="bonsai").sah()
    assert bonsai <= sweep * 1.10
