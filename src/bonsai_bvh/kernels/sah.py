"""The one SAH cost model (DESIGN.md section 2), shared by every builder and by the metrics.

``SAH(tree) = (C_t * sum_inner A(n) + C_i * sum_leaves A(l) * N(l)) / A(root)``

A builder that has found a split of a node with box area ``A`` into two children with
``sum_an = A_L * N_L + A_R * N_R`` compares

    leaf cost   C_i * N
    split cost  C_t + C_i * sum_an / A

and makes a leaf when the leaf is not dearer and ``N <= max_leaf_size`` (a split is forced above
that). Nodes of at most ``min_leaf_size`` references become leaves without evaluating any split
(Embree's ``minLeafSize``): the smallest nodes are the most numerous, and their split search is
the fixed per-node cost that dominates a build's bottom levels. Areas are half areas everywhere;
the ratio does not depend on the factor 2.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel


@kernel
def split_cost(sum_an, area, ct, ci):
    """Expected cost of a node split with ``sum_an = A_L N_L + A_R N_R`` (relative to the node)."""
    if area <= 0.0:
        return np.inf
    return ct + ci * sum_an / area


@kernel
def leaf_cost(n, ci):
    """Expected cost of a leaf holding ``n`` references (relative to the node)."""
    return ci * n


@kernel
def small_leaf(n, min_leaf_size):
    """``True`` when a node of ``n`` references is a leaf without any split search."""
    return n <= max(1, min_leaf_size)


@kernel
def make_leaf(n, sum_an, area, ct, ci, max_leaf_size):
    """The leaf rule: ``True`` when a node of ``n`` references and box area ``area`` becomes a leaf.

    ``sum_an`` is ``A_L N_L + A_R N_R`` of the best split found (``inf`` when none was found).
    A node of one reference is always a leaf; above ``max_leaf_size`` a split is forced; a node of
    zero area (all its references in one point) gains nothing by splitting.
    """
    if n <= 1:
        return True
    if n > max_leaf_size:
        return False
    if area <= 0.0:
        return True
    return leaf_cost(n, ci) <= split_cost(sum_an, area, ct, ci)
