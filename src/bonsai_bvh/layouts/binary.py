"""The binary BVH layout every builder produces (structure of arrays), and its compaction.

Node ``i`` has a box ``lower[i], upper[i]`` and ``first[i], count[i]``:

* ``count[i] > 0``: a leaf over the references ``first[i] .. first[i] + count[i] - 1``;
* ``count[i] == 0``: an inner node whose children are ``first[i]`` and ``first[i] + 1``.

The root is node 0. Builders write nodes into a pool whose unused slots keep ``count = -1`` (each
parallel task owns a region, ``builders/topdown.py``) and references into arrays that may have
gaps (BonsaiS keeps free space between groups). :func:`compact` squeezes both out in linear passes
that keep the pool's order: sibling pairs stay adjacent, each subtree stays contiguous (a parent
sits just before or just after its subtree), and when the leaves already tile the reference arrays
they are used as they are.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ..kernels.jit import kernel, parallel_kernel
from .memory import aligned_empty


class BinaryNodes(NamedTuple):
    """Binary BVH nodes.

    Attributes
    ----------
    lower, upper : (N, 3) float32
        Node boxes.
    first : (N,) int32
        First child (inner node) or first reference (leaf).
    count : (N,) int32
        0 for an inner node, the number of references for a leaf.
    """

    lower: np.ndarray
    upper: np.ndarray
    first: np.ndarray
    count: np.ndarray


class NodePool(NamedTuple):
    """Scratch node storage a builder writes into (same fields as :class:`BinaryNodes`); slots
    it does not use keep ``count = -1``."""

    lower: np.ndarray
    upper: np.ndarray
    first: np.ndarray
    count: np.ndarray


def new_pool(capacity: int, workspace=None) -> NodePool:
    """A node pool of ``capacity`` unused nodes (boxes uninitialised, count = -1), from
    ``workspace`` (``builders/workspace.py``) when one is given."""
    capacity = max(int(capacity), 1)
    if workspace is None:
        pool = NodePool(aligned_empty((capacity, 3), np.float32), aligned_empty((capacity, 3), np.float32),
                        aligned_empty(capacity, np.int32), aligned_empty(capacity, np.int32))
        pool.count.fill(-1)
        return pool
    pool = NodePool(workspace.take("pool.lower", (capacity, 3)), workspace.take("pool.upper", (capacity, 3)),
                    workspace.take("pool.first", capacity, np.int32), workspace.take("pool.count", capacity, np.int32))
    pool.count.fill(-1)
    return pool


@kernel
def _renumber(count, root, offset):
    """New index of every used slot (count >= 0; -1 for unused): ``root`` (if >= 0) gets ``offset``,
    the others follow in pool order. Returns the mapping and the number of used slots."""
    n = count.shape[0]
    new = np.empty(n, np.int32)
    k = offset
    if root >= 0:
        new[root] = k
        k += 1
    for i in range(n):
        if i == root:
            continue
        if count[i] >= 0:
            new[i] = k
            k += 1
        else:
            new[i] = -1
    return new, k - offset


@parallel_kernel
def _copy_nodes(p_lower, p_upper, p_first, p_count, new, lower, upper, first, count):
    """Copy the used slots to their new index, children renumbered."""
    n = p_count.shape[0]
    for i in prange(n):
        j = new[i]
        if j < 0:
            continue
        for k in range(3):
            lower[j, k] = p_lower[i, k]
            upper[j, k] = p_upper[i, k]
        c = p_count[i]
        count[j] = c
        first[j] = new[p_first[i]] if c == 0 else p_first[i]


@kernel
def _copy_head(h_lower, h_upper, h_first, h_count, link, new_main, lower, upper, first, count):
    """Copy the head nodes to the front; a linked inner node's children are main-pool slots."""
    for i in range(h_count.shape[0]):
        for k in range(3):
            lower[i, k] = h_lower[i, k]
            upper[i, k] = h_upper[i, k]
        c = h_count[i]
        count[i] = c
        if c == 0 and link[i]:
            first[i] = new_main[h_first[i]]
        else:
            first[i] = h_first[i]


@kernel
def _leaves_tile(first, count, n_refs):
    """Whether the leaves' reference ranges cover ``[0, n_refs)`` exactly once each."""
    seen = np.zeros(n_refs, np.uint8)
    total = 0
    for i in range(first.shape[0]):
        c = count[i]
        if c > 0:
            total += c
            if first[i] < 0 or first[i] + c > n_refs:
                return False
            for r in range(first[i], first[i] + c):
                if seen[r]:
                    return False
                seen[r] = 1
    return total == n_refs


@kernel
def _gather_leaf_refs(first, count, ref_lower, ref_upper, ref_face):
    """References of every leaf, in node order, and each leaf's new first reference."""
    total = 0
    for i in range(first.shape[0]):
        if count[i] > 0:
            total += count[i]
    lo = np.empty((total, 3), np.float32)
    hi = np.empty((total, 3), np.float32)
    fc = np.empty(total, np.int32)
    new_first = np.zeros(first.shape[0], np.int32)
    k = 0
    for i in range(first.shape[0]):
        c = count[i]
        if c > 0:
            new_first[i] = k
            f = first[i]
            for j in range(c):
                for a in range(3):
                    lo[k + j, a] = ref_lower[f + j, a]
                    hi[k + j, a] = ref_upper[f + j, a]
                fc[k + j] = ref_face[f + j]
            k += c
    return lo, hi, fc, new_first


@kernel
def tree_depth(first, count):
    """Nodes on the longest root-to-leaf path."""
    stack = np.empty((128, 2), np.int64)
    stack[0, 0] = 0
    stack[0, 1] = 1
    sp = 1
    depth = 0
    while sp > 0:
        sp -= 1
        i = stack[sp, 0]
        d = stack[sp, 1]
        if d > depth:
            depth = d
        if count[i] == 0:
            if sp + 2 > stack.shape[0]:
                grown = np.empty((stack.shape[0] * 2, 2), np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            stack[sp, 0] = first[i]
            stack[sp, 1] = d + 1
            stack[sp + 1, 0] = first[i] + 1
            stack[sp + 1, 1] = d + 1
            sp += 2
    return depth


def compact(pool: NodePool, root: int, ref_lower, ref_upper, ref_face, head=None):
    """Compact a node pool into the final layout.

    Parameters
    ----------
    pool : NodePool
        The used slots (``count >= 0``) form one tree rooted at slot ``root`` (or, with ``head``,
        the subtrees the head links to); leaves index into the reference arrays.
    root : int
        Pool slot of the root node (ignored with ``head``).
    ref_lower, ref_upper : (R, 3) float32
    ref_face : (R,) int32
        References as the builder left them (gaps allowed).
    head : (NodePool, (H,) bool), optional
        Nodes to place first, already compact, root at 0 (Bonsai's top tree): an inner head node
        whose ``link`` flag is set has its children at pool slots ``first, first + 1``.

    Returns
    -------
    nodes : BinaryNodes
        Root at 0, sibling pairs adjacent, subtrees contiguous.
    refs : tuple of (lower (M, 3) float32, upper (M, 3) float32, face (M,) int32)
        The references in leaf order (the input arrays themselves when the leaves tile them),
        ``M`` = number of references in leaves.

    The depth of the tree is not computed here (``tree_depth``, on demand: ``BVH.depth``); it is
    not needed to trace, and its walk took 1.9 ms of Breakfast Room's 3.4 ms compaction.
    """
    h = 0 if head is None else head[0].count.shape[0]
    new, m = _renumber(pool.count, root if head is None else -1, h)
    n = h + m
    lower = aligned_empty((n, 3), np.float32)
    upper = aligned_empty((n, 3), np.float32)
    first = aligned_empty(n, np.int32)
    count = aligned_empty(n, np.int32)
    _copy_nodes(pool.lower, pool.upper, pool.first, pool.count, new, lower, upper, first, count)
    if head is not None:
        hp, link = head
        _copy_head(hp.lower, hp.upper, hp.first, hp.count, link, new, lower, upper, first, count)
    refs = (ref_lower, ref_upper, ref_face)
    if not _leaves_tile(first, count, ref_face.shape[0]):
        lo, hi, fc, new_first = _gather_leaf_refs(first, count, ref_lower, ref_upper, ref_face)
        leaf = count > 0
        first[leaf] = new_first[leaf]
        refs = (lo, hi, fc)
    return BinaryNodes(lower, upper, first, count), refs
