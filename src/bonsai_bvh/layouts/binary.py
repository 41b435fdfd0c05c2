"""The binary BVH layout every builder produces (structure of arrays), and its compaction.

Node ``i`` has a box ``lower[i], upper[i]`` and ``first[i], count[i]``:

* ``count[i] > 0``: a leaf over the references ``first[i] .. first[i] + count[i] - 1``;
* ``count[i] == 0``: an inner node whose children are ``first[i]`` and ``first[i] + 1``.

The root is node 0. Builders write nodes into a pool that may have holes (each parallel task owns a
region) and references into arrays that may have gaps (BonsaiS keeps free space between groups);
:func:`compact` turns that into the final layout: nodes in depth-first order with sibling pairs
adjacent, references gathered in leaf order, the tree depth measured.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..kernels.jit import kernel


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
    """Scratch node storage a builder writes into (same fields as :class:`BinaryNodes`)."""

    lower: np.ndarray
    upper: np.ndarray
    first: np.ndarray
    count: np.ndarray


def new_pool(capacity: int) -> NodePool:
    """Allocate a node pool of ``capacity`` nodes (uninitialised boxes, count = 0)."""
    capacity = max(int(capacity), 1)
    return NodePool(np.empty((capacity, 3), np.float32), np.empty((capacity, 3), np.float32),
                    np.zeros(capacity, np.int32), np.zeros(capacity, np.int32))


@kernel
def _count_reachable(first, count, root):
    n_nodes = 0
    n_refs = 0
    stack = np.empty(64, np.int64)
    sp = 0
    stack[sp] = root
    sp += 1
    while sp > 0:
        sp -= 1
        i = stack[sp]
        n_nodes += 1
        if count[i] > 0:
            n_refs += count[i]
        else:
            if sp + 2 > stack.shape[0]:
                grown = np.empty(stack.shape[0] * 2, np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            stack[sp] = first[i] + 1
            stack[sp + 1] = first[i]
            sp += 2
    return n_nodes, n_refs


@kernel
def _compact(p_lower, p_upper, p_first, p_count, root, ref_lower, ref_upper, ref_face,
             lower, upper, first, count, o_ref_lower, o_ref_upper, o_ref_face):
    stack = np.empty((64, 3), np.int64)  # (pool index, new index, depth)
    sp = 0
    stack[0, 0] = root
    stack[0, 1] = 0
    stack[0, 2] = 1
    sp = 1
    next_node = 1
    next_ref = 0
    depth = 0
    while sp > 0:
        sp -= 1
        o = stack[sp, 0]
        n = stack[sp, 1]
        d = stack[sp, 2]
        if d > depth:
            depth = d
        for k in range(3):
            lower[n, k] = p_lower[o, k]
            upper[n, k] = p_upper[o, k]
        c = p_count[o]
        if c > 0:
            first[n] = next_ref
            count[n] = c
            f = p_first[o]
            for j in range(c):
                for k in range(3):
                    o_ref_lower[next_ref + j, k] = ref_lower[f + j, k]
                    o_ref_upper[next_ref + j, k] = ref_upper[f + j, k]
                o_ref_face[next_ref + j] = ref_face[f + j]
            next_ref += c
        else:
            first[n] = next_node
            count[n] = 0
            if sp + 2 > stack.shape[0]:
                grown = np.empty((stack.shape[0] * 2, 3), np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            # push the right child first so that the left subtree is laid out first
            stack[sp, 0] = p_first[o] + 1
            stack[sp, 1] = next_node + 1
            stack[sp, 2] = d + 1
            stack[sp + 1, 0] = p_first[o]
            stack[sp + 1, 1] = next_node
            stack[sp + 1, 2] = d + 1
            sp += 2
            next_node += 2
    return depth


def compact(pool: NodePool, root: int, ref_lower, ref_upper, ref_face):
    """Compact a node pool into the final layout.

    Parameters
    ----------
    pool : NodePool
        Nodes reachable from ``root``; leaves index into the reference arrays.
    root : int
        Pool index of the root node.
    ref_lower, ref_upper : (R, 3) float32
    ref_face : (R,) int32
        References as the builder left them (gaps allowed).

    Returns
    -------
    nodes : BinaryNodes
        Depth-first, root at 0, sibling pairs adjacent.
    refs : tuple of (lower (M, 3) float32, upper (M, 3) float32, face (M,) int32)
        The references in leaf order, ``M`` = number of references in leaves.
    depth : int
        Number of nodes on the longest root-to-leaf path (1 for a single leaf).
    """
    n_nodes, n_refs = _count_reachable(pool.first, pool.count, root)
    lower = np.empty((n_nodes, 3), np.float32)
    upper = np.empty((n_nodes, 3), np.float32)
    first = np.empty(n_nodes, np.int32)
    count = np.empty(n_nodes, np.int32)
    o_lower = np.empty((n_refs, 3), np.float32)
    o_upper = np.empty((n_refs, 3), np.float32)
    o_face = np.empty(n_refs, np.int32)
    depth = _compact(pool.lower, pool.upper, pool.first, pool.count, root, ref_lower, ref_upper, ref_face,
                     lower, upper, first, count, o_lower, o_upper, o_face)
    return BinaryNodes(lower, upper, first, count), (o_lower, o_upper, o_face), int(depth)
