"""Structural invariants of a finished BVH, checked from its arrays (numpy only, no kernels).

:func:`check_bvh` returns a list of human-readable problems (empty when the tree is sound):

* the nodes form one tree rooted at 0: every node but the root is the child of exactly one inner
  node and every node is reachable from the root (so nothing is shared, unreachable or cyclic);
* the leaves' reference ranges tile ``[0, R)`` exactly, and every face has at least one reference;
* every child box lies inside its parent's box and every reference box inside its leaf's box;
* every reference box is non-empty and lies inside the bounding box of its face's triangle
  (split pieces never grow beyond their triangle);
* no leaf holds more than ``max_leaf_size`` references (when given).
"""

from __future__ import annotations

import numpy as np


def reachable(first, count) -> int:
    """Nodes reached from the root, level by level (for a tree: all of them); numpy only."""
    inner = count == 0
    seen = 0
    frontier = np.zeros(1, np.int64)
    for _ in range(first.shape[0]):  # a tree has fewer levels than nodes
        if not frontier.size:
            break
        seen += frontier.size
        c = first[frontier[inner[frontier]]].astype(np.int64)
        frontier = np.concatenate([c, c + 1])
    return seen


def _inside(in_lo, in_hi, out_lo, out_hi) -> np.ndarray:
    return (in_lo >= out_lo).all(axis=1) & (in_hi <= out_hi).all(axis=1)


def check_bvh(nodes, ref_lower, ref_upper, prim_ids, vertices, faces, max_leaf_size=None) -> list[str]:
    """Problems of the tree (see the module docstring); ``[]`` when there are none.

    Parameters
    ----------
    nodes : BinaryNodes
    ref_lower, ref_upper : (R, 3) float32
    prim_ids : (R,) int32
    vertices : (V, 3) float32
    faces : (F, 3) int32
    max_leaf_size : int, optional
    """
    problems: list[str] = []
    lower, upper, first, count = nodes
    n = first.shape[0]
    r = prim_ids.shape[0]
    if n == 0:
        return ["the tree has no nodes"]
    inner = count == 0
    leaf = ~inner
    # one tree rooted at 0
    if (count < 0).any():
        problems.append(f"{int((count < 0).sum())} nodes have a negative count")
    bad = inner & ((first < 1) | (first + 1 >= n))
    if bad.any():
        problems.append(f"{int(bad.sum())} inner nodes have children out of range, e.g. node "
                        f"{int(np.flatnonzero(bad)[0])}")
        return problems
    parents = np.zeros(n, np.int64)
    np.add.at(parents, first[inner], 1)
    np.add.at(parents, first[inner] + 1, 1)
    # (the root cannot be a child: children are at index >= 1, checked above)
    wrong = np.flatnonzero(parents[1:] != 1) + 1
    if wrong.size:
        problems.append(f"{wrong.size} nodes are not the child of exactly one node (unreachable or shared), "
                        f"e.g. node {int(wrong[0])}")
        return problems
    if reachable(first, count) != n:
        problems.append("some nodes are not reachable from the root (a cycle)")
    # leaves tile the references, every face is referenced
    lf, lc = first[leaf].astype(np.int64), count[leaf].astype(np.int64)
    if (lf < 0).any() or (lf + lc > r).any():
        problems.append("a leaf's reference range is out of bounds")
        return problems
    order = np.argsort(lf, kind="stable")
    starts, ends = lf[order], lf[order] + lc[order]
    if starts.size and (starts[0] != 0 or ends[-1] != r or (starts[1:] != ends[:-1]).any()):
        problems.append("the leaves' reference ranges do not tile [0, R) exactly")
        return problems
    if ((prim_ids < 0) | (prim_ids >= faces.shape[0])).any():
        problems.append("a reference names a face out of range")
        return problems
    missing = np.setdiff1d(np.arange(faces.shape[0]), prim_ids)
    if missing.size:
        problems.append(f"{missing.size} faces have no reference, e.g. face {int(missing[0])}")
    if max_leaf_size is not None and lc.size and lc.max() > max_leaf_size:
        problems.append(f"a leaf holds {int(lc.max())} references, more than max_leaf_size={max_leaf_size}")
    # boxes nest
    par = np.flatnonzero(inner)
    for side in (0, 1):
        ch = first[par] + side
        ok = _inside(lower[ch], upper[ch], lower[par], upper[par])
        if not ok.all():
            problems.append(f"{int((~ok).sum())} child boxes stick out of their parent, e.g. node {int(ch[~ok][0])}")
    owner = np.repeat(np.flatnonzero(leaf)[order], lc[order])  # leaf of each reference (ranges tile [0, R))
    ok = _inside(ref_lower, ref_upper, lower[owner], upper[owner])
    if not ok.all():
        problems.append(f"{int((~ok).sum())} reference boxes stick out of their leaf")
    if not (ref_lower <= ref_upper).all():
        problems.append(f"{int((~(ref_lower <= ref_upper).all(axis=1)).sum())} reference boxes are empty")
    tri = vertices[faces[prim_ids]]  # (R, 3, 3)
    ok = _inside(ref_lower, ref_upper, tri.min(axis=1), tri.max(axis=1))
    if not ok.all():
        problems.append(f"{int((~ok).sum())} reference boxes stick out of their triangle's box, e.g. reference "
                        f"{int(np.flatnonzero(~ok)[0])}")
    return problems
