"""One pass over a batch of rays that tells whether any row is bad, for ``_validate.as_rays``.

numpy needs five passes and three temporary arrays to check a million rays (about 6 ms, as
long as 10 % of tracing them); this reads each row once and writes nothing. It only says whether
the origins and the directions hold a bad row: which row, and which rule it breaks, the numpy
code in ``_validate.py`` finds and reports.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .jit import parallel_kernel

PART = 1 << 14
"""Rows per parallel part."""


@parallel_kernel
def bad_rays(org, dirs, max_coordinate, min_direction):
    """``(bad_origins, bad_directions)``: whether a row of the float32 ``(n, 3)`` ``org`` holds a
    coordinate that is NaN or of magnitude above ``max_coordinate``, and whether a row of ``dirs``
    holds a component that is not finite or has its largest magnitude below ``min_direction``."""
    n = org.shape[0]
    n_parts = (n + PART - 1) // PART
    bad = np.zeros((n_parts, 2), np.bool_)
    lim = np.float32(max_coordinate)
    short = np.float32(min_direction)
    inf = np.float32(np.inf)
    for p in prange(n_parts):
        ok_o = True
        ok_d = True
        for i in range(p * PART, min(n, (p + 1) * PART)):  # branch-free per row; NaN fails every compare
            a0, a1, a2 = abs(org[i, 0]), abs(org[i, 1]), abs(org[i, 2])
            d0, d1, d2 = abs(dirs[i, 0]), abs(dirs[i, 1]), abs(dirs[i, 2])
            ok_o &= (a0 <= lim) & (a1 <= lim) & (a2 <= lim)
            ok_d &= (d0 < inf) & (d1 < inf) & (d2 < inf) & ((d0 >= short) | (d1 >= short) | (d2 >= short))
        bad[p, 0] = not ok_o
        bad[p, 1] = not ok_d
    return bool(bad[:, 0].any()), bool(bad[:, 1].any())
