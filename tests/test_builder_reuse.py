"""``bonsai_bvh.Builder`` keeps its scratch memory across builds: the trees are those of
``bonsai_bvh.build``, each BVH stays independent of the builder and of the next builds, and the
page faults of a build are reported."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rays_at, triangle_soup

import bonsai_bvh


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_builder_builds_the_same_trees_and_keeps_them_apart(method):
    builder = bonsai_bvh.Builder(method, max_leaf_size=6)
    meshes = [triangle_soup(n, seed=s) for n, s in ((3000, 1), (3100, 2), (1200, 3), (4000, 4))]
    kept = []
    for v, f in meshes:
        got = builder.build(v, f)
        want = bonsai_bvh.build(v, f, method=method, max_leaf_size=6)
        for a, b in zip(got.nodes, want.nodes):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(got.prim_ids, want.prim_ids)
        np.testing.assert_array_equal(got.ref_lower, want.ref_lower)
        assert got.check() == []
        assert not builder.workspace.owns(got.ref_lower) and not builder.workspace.owns(got.nodes.lower)
        kept.append((got, got.nodes.lower.copy(), got.prim_ids.copy(), v, f))
    for bvh, lower, prim, v, f in kept:  # later builds did not touch earlier trees
        np.testing.assert_array_equal(bvh.nodes.lower, lower)
        np.testing.assert_array_equal(bvh.prim_ids, prim)
        o, d = rays_at(v, 50, seed=3)
        np.testing.assert_array_equal(bvh.intersect(o, d).face,
                                      bonsai_bvh.build(v, f, method=method, max_leaf_size=6).intersect(o, d).face)
    assert builder.workspace.reused > 0
    st = kept[-1][0].stats()["builder"]
    assert st["workspace_bytes"] == builder.workspace.nbytes > 0
    assert isinstance(st["page_faults"], int) and st["page_faults"] >= 0


def test_builder_checks_its_options_once():
    with pytest.raises(TypeError, match="unknown option 'max_leafsize'"):
        bonsai_bvh.Builder("binned", max_leafsize=4)
    with pytest.raises(ValueError, match="unknown method"):
        bonsai_bvh.Builder("fastest")
    b = bonsai_bvh.Builder("bonsai")
    assert b.method == "bonsai" and "workspace" in repr(b)
    with pytest.raises(ValueError, match="vertices must be finite"):
        b.build(np.full((3, 3), np.nan), [[0, 1, 2]])


def test_build_reports_page_faults():
    """The count is the process's minor faults over the build (``ru_minflt``); touching a fresh
    64 MiB array (mmap'd: every page faults once, 4 KiB or, with transparent huge pages, 2 MiB:
    at least 32) must move the counter the build reads."""
    from bonsai_bvh.api import _page_faults

    v, f = triangle_soup(2000, seed=5)
    st = bonsai_bvh.build(v, f).stats()["builder"]
    assert isinstance(st["page_faults"], int) and st["page_faults"] >= 0
    before = _page_faults()
    a = np.ones(2**24, np.float32)
    assert _page_faults() - before >= 16 and a[-1] == 1
