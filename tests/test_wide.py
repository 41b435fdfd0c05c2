"""The collapse of a binary BVH into a wide one (``layouts/wide.py``) against an independent
reference: a recursive collapse written here in plain Python, float64 areas, that opens the
inner child of the largest area (the first of equal ones) until the node is full or holds only
leaves. The wide tree must be that tree whatever its numbering; the numbering must cover every
wide node once and must not depend on the thread count, nor on how many subtrees are collapsed
in parallel (``SUBTREES``)."""

from __future__ import annotations

import numpy as np
import pytest

import bonsai_bvh
from bonsai_bvh._runtime import thread_limit
from bonsai_bvh.layouts import wide as wide_mod
from bonsai_bvh.layouts.wide import collapse

from conftest import grid_mesh, mixed_mesh, triangle_soup


def _area64(lo, hi):
    d = np.maximum(np.asarray(hi, np.float64) - np.asarray(lo, np.float64), 0.0)
    return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]


def reference_collapse(nodes, width):
    """The wide tree as nested tuples: one ``(slots, ...)`` per wide node, a slot being
    ``("leaf", first, count, box)`` or ``("inner", box, subtree)``."""
    lower, upper, first, count = nodes.lower, nodes.upper, nodes.first, nodes.count

    def node(b):
        if count[b] > 0 or len(first) == 1:
            slots = [b]
        else:
            slots = [int(first[b]), int(first[b]) + 1]
            while len(slots) < width:
                areas = [(-1.0 if count[c] > 0 else _area64(lower[c], upper[c])) for c in slots]
                best = max(range(len(slots)), key=lambda s: (areas[s], -s))  # the first of equal ones
                if areas[best] < 0.0:
                    break
                c = int(first[slots[best]])
                slots[best] = c
                slots.append(c + 1)
        out = []
        for c in slots:
            box = (tuple(lower[c].tolist()), tuple(upper[c].tolist()))
            if count[c] > 0:
                out.append(("leaf", int(first[c]), int(count[c]), box))
            else:
                out.append(("inner", box, node(c)))
        return tuple(out)

    return node(0)


def as_tree(w):
    """The same nested form read from ``WideNodes``; also checks that every wide node is reached
    exactly once and that empty slots follow the used ones."""
    seen = np.zeros(w.child.shape[0], np.int64)

    def node(i):
        seen[i] += 1
        out = []
        width = w.child.shape[1]
        used = int((w.count[i] >= 0).sum())
        assert (w.count[i, :used] >= 0).all() and (w.count[i, used:] == -1).all()
        assert np.isinf(w.bounds[i, :, used:]).all()
        for s in range(used):
            box = (tuple(w.bounds[i, :3, s].tolist()), tuple(w.bounds[i, 3:, s].tolist()))
            if w.count[i, s] > 0:
                out.append(("leaf", int(w.child[i, s]), int(w.count[i, s]), box))
            else:
                out.append(("inner", box, node(int(w.child[i, s]))))
        assert used <= width
        return tuple(out)

    tree = node(0)
    assert (seen == 1).all(), "a wide node reached twice, or never"
    return tree


def _depth(tree):
    return 1 + max([_depth(s[2]) for s in tree if s[0] == "inner"], default=0)


def _meshes():
    v, f = mixed_mesh(seed=3)
    yield "mixed", v, f
    v, f = triangle_soup(6000, seed=5)
    yield "soup", v, f
    v, f = grid_mesh(60, 50, seed=2)  # equal boxes: ties of equal areas
    yield "grid", v, f


@pytest.mark.parametrize("method", ["binned", "bonsai", "sbvh"])
def test_collapse_is_the_reference_tree(method):
    for name, v, f in _meshes():
        bvh = bonsai_bvh.build(v, f, method=method)
        for width in (2, 4, 8):
            w = collapse(bvh.nodes, width)
            ref = reference_collapse(bvh.nodes, width)
            assert as_tree(w) == ref, (name, width)
            assert w.depth == _depth(ref), (name, width)
            assert w.child.shape[0] > 4 * wide_mod.SUBTREES or width == 2 or name == "mixed"


def test_collapse_numbering_does_not_depend_on_threads_or_subtrees(monkeypatch):
    """The same arrays at 1 thread (the subtrees one after the other, in place) and 2 (in parallel,
    through scratch); the same tree, and a full numbering, when the top is just the root
    (``SUBTREES`` 1), two levels, or the whole tree (no subtree is left to the parallel part)."""
    v, f = triangle_soup(8000, seed=9)
    bvh = bonsai_bvh.build(v, f, method="bonsai")
    ref = reference_collapse(bvh.nodes, 8)
    with thread_limit(1):
        a = collapse(bvh.nodes, 8)
    with thread_limit(2):
        b = collapse(bvh.nodes, 8)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    assert a.depth == b.depth
    for n_sub in (1, 3, 10**9):
        for t in (1, 2):
            monkeypatch.setattr(wide_mod, "SUBTREES", n_sub)
            with thread_limit(t):
                c = collapse(bvh.nodes, 8)
            assert as_tree(c) == ref and c.depth == a.depth, (n_sub, t)


def test_collapse_of_a_single_leaf_and_of_tiny_trees():
    v, f = triangle_soup(1, seed=1)
    bvh = bonsai_bvh.build(v, f, method="binned")
    w = collapse(bvh.nodes, 8)
    assert w.child.shape[0] == 1 and w.count[0, 0] == 1 and (w.count[0, 1:] == -1).all() and w.depth == 1
    for n in (2, 5, 9, 40):
        v, f = triangle_soup(n, seed=n)
        bvh = bonsai_bvh.build(v, f, method="binned", min_leaf_size=1, max_leaf_size=1)
        for width in (2, 4, 8):
            assert as_tree(collapse(bvh.nodes, width)) == reference_collapse(bvh.nodes, width)
