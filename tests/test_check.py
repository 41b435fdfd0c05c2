"""``BVH.check`` (``metrics/check.py``) reports each kind of damage: one corrupted copy of a sound
tree per problem, and the problem named in the report."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import triangle_soup

import bonsai_bvh
from bonsai_bvh.layouts.binary import BinaryNodes
from bonsai_bvh.metrics.check import check_bvh


@pytest.fixture(scope="module")
def tree():
    v, f = triangle_soup(300, seed=2)
    bvh = bonsai_bvh.build(v, f, method="binned", max_leaf_size=4)
    assert bvh.check() == []
    return bvh


def arrays(bvh):
    n = bvh.nodes
    return dict(lower=n.lower.copy(), upper=n.upper.copy(), first=n.first.copy(), count=n.count.copy(),
                ref_lower=bvh.ref_lower.copy(), ref_upper=bvh.ref_upper.copy(), prim_ids=bvh.prim_ids.copy(),
                vertices=bvh.vertices, faces=bvh.faces)


def run(a):
    return check_bvh(BinaryNodes(a["lower"], a["upper"], a["first"], a["count"]), a["ref_lower"], a["ref_upper"],
                     a["prim_ids"], a["vertices"], a["faces"], a.get("max_leaf_size", 4))


def inner_nodes(a):
    return np.flatnonzero(a["count"] == 0)


def leaves(a):
    return np.flatnonzero(a["count"] > 0)


def negative_count(a):
    a["count"][leaves(a)[0]] = -3


def child_out_of_range(a):
    a["first"][inner_nodes(a)[-1]] = len(a["first"]) - 1  # its second child would be node n


def root_is_a_child(a):
    i = inner_nodes(a)[-1]
    a["first"][i] = 0  # children 0 and 1: the root gets a parent


def shared_child(a):
    i, j = inner_nodes(a)[1], inner_nodes(a)[2]
    a["first"][j] = a["first"][i]  # two parents for one pair, none for the other


def cycle(a):
    # two nodes that are each other's only parent chain, cut off from the root: node k's children
    # are (k, k + 1), so every node still has one parent
    n = len(a["first"])
    for key in ("lower", "upper"):
        a[key] = np.concatenate([a[key], a[key][:2]])
    a["first"] = np.concatenate([a["first"], [n, 0]]).astype(np.int32)
    a["count"] = np.concatenate([a["count"], [0, 1]]).astype(np.int32)


def leaf_past_the_end(a):
    last = leaves(a)[np.argmax(a["first"][leaves(a)])]
    a["count"][last] += 1  # reads one reference past R


def leaves_overlap(a):
    l0, l1 = leaves(a)[:2]
    a["first"][l1] = a["first"][l0]  # two leaves share references, others are not covered


def face_without_reference(a):
    a["prim_ids"][a["prim_ids"] == 7] = 8


def leaf_too_large(a):
    a["max_leaf_size"] = int(a["count"].max()) - 1  # the tree is sound, the limit is lower


def child_sticks_out(a):
    c = a["first"][0]
    a["upper"][c] = a["upper"][0] + 1


def reference_sticks_out_of_leaf(a):
    leaf = leaves(a)[3]
    a["lower"][leaf] = a["ref_upper"][a["first"][leaf]] - 1e-3 + 1.0  # the leaf box no longer holds its first ref
    a["upper"][leaf] = np.maximum(a["upper"][leaf], a["lower"][leaf])


def empty_reference(a):
    a["ref_lower"][5] = a["ref_upper"][5] + 1


def reference_outside_its_triangle(a):
    r = 9
    a["ref_upper"][r] += 0.5  # grown beyond the triangle's box (the leaf and parents grown too)
    a["upper"][:] = np.maximum(a["upper"], a["upper"].max(0) + 0.5)


def face_out_of_range(a):
    a["prim_ids"][0] = len(a["faces"])


CASES = {
    negative_count: "negative count", child_out_of_range: "children out of range",
    root_is_a_child: "children out of range", shared_child: "not the child of exactly one node",
    cycle: "not reachable from the root", leaf_past_the_end: "reference range is out of bounds",
    leaves_overlap: "do not tile", face_without_reference: "faces have no reference",
    leaf_too_large: "more than max_leaf_size", child_sticks_out: "child boxes stick out of their parent",
    reference_sticks_out_of_leaf: "reference boxes stick out of their leaf", empty_reference: "reference boxes are empty",
    reference_outside_its_triangle: "stick out of their triangle's box", face_out_of_range: "names a face out of range",
}


@pytest.mark.parametrize("damage", list(CASES), ids=lambda fn: fn.__name__)
def test_check_reports_each_problem(tree, damage):
    a = arrays(tree)
    damage(a)
    problems = run(a)
    assert any(CASES[damage] in p for p in problems), problems


def test_a_sound_tree_has_no_problems(tree):
    assert run(arrays(tree)) == []


def test_no_nodes():
    a = dict(lower=np.zeros((0, 3), np.float32), upper=np.zeros((0, 3), np.float32), first=np.zeros(0, np.int32),
             count=np.zeros(0, np.int32), ref_lower=np.zeros((0, 3), np.float32), ref_upper=np.zeros((0, 3), np.float32),
             prim_ids=np.zeros(0, np.int32), vertices=np.zeros((3, 3), np.float32), faces=np.zeros((1, 3), np.int32))
    assert run(a) == ["the tree has no nodes"]
