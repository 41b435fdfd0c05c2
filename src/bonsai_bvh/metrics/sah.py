"""The SAH cost of a finished tree (DESIGN.md section 2), recomputed from its node arrays.

``SAH = (C_t * sum_inner A(n) + C_i * sum_leaves A(l) N(l)) / A(root)`` with half areas. The
builders minimise the same quantity through ``kernels/sah.py``; this module is the independent
check that reads only the output. When the root box has zero area (every reference in one
point) every node's box is that point and each ratio ``A(n) / A(root)`` is taken as 1.
"""

from __future__ import annotations

import numpy as np


def half_areas(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Half surface areas of ``(n, 3)`` boxes, float64 (0 for empty boxes)."""
    d = np.maximum(upper.astype(np.float64) - lower.astype(np.float64), 0.0)
    return d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]


def sah_cost(lower, upper, count, traversal_cost: float = 1.0, intersection_cost: float = 1.0) -> float:
    """SAH cost of a binary (or wide, given per-node boxes and counts) tree.

    Parameters
    ----------
    lower, upper : (N, 3) float32
        Node boxes, root at 0.
    count : (N,) int32
        References per leaf, 0 for inner nodes.
    """
    area = half_areas(lower, upper)
    root = area[0]
    ratio = area / root if root > 0 else np.ones_like(area)
    inner = count == 0
    return float(traversal_cost * ratio[inner].sum() + intersection_cost * (ratio[~inner] * count[~inner]).sum())
