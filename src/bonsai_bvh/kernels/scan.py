"""One pass over a batch of rays that finds the first bad row, for ``_validate.as_rays``.

numpy needs five passes and three temporary arrays to check a million rays (about 6 ms, as
long as 10 % of tracing them); this reads each row once and writes nothing. It only locates the
first offending row: the message (and which rule the row breaks) stays with the numpy code in
``_validate.py``.
"""

from __future__ import annotations

import numpy as np

from numba import prange

from .jit import inline, parallel_kernel

PART = 1 << 14
"""Rows per parallel part (the first bad row overall is the smallest of the parts' first)."""


@inline
def _scan_part(org, dirs, b, e, lim, short):
    inf = np.float32(np.inf)
    for i in range(b, e):  # the common case: no bad row, one predictable branch per row
        a0, a1, a2 = abs(org[i, 0]), abs(org[i, 1]), abs(org[i, 2])
        d0, d1, d2 = abs(dirs[i, 0]), abs(dirs[i, 1]), abs(dirs[i, 2])
        good = (a0 <= lim) & (a1 <= lim) & (a2 <= lim) & (d0 < inf) & (d1 < inf) & (d2 < inf)  # NaN fails
        good &= (d0 >= short) | (d1 >= short) | (d2 >= short)
        if not good:
            return _scan_slow(org, dirs, i, e, lim, short)
    return -1, -1


@inline
def _scan_slow(org, dirs, b, e, lim, short):
    bad_o = -1
    bad_d = -1
    inf = np.float32(np.inf)
    for i in range(b, e):
        if bad_o < 0 and not ((abs(org[i, 0]) <= lim) & (abs(org[i, 1]) <= lim) & (abs(org[i, 2]) <= lim)):
            bad_o = i
        d0, d1, d2 = abs(dirs[i, 0]), abs(dirs[i, 1]), abs(dirs[i, 2])
        if bad_d < 0 and not ((d0 < inf) & (d1 < inf) & (d2 < inf) & ((d0 >= short) | (d1 >= short) | (d2 >= short))):
            bad_d = i
        if bad_o >= 0 and bad_d >= 0:
            break
    return bad_o, bad_d


@parallel_kernel
def first_bad_rays(org, dirs, max_coordinate, min_direction):
    """``(bad_origin, bad_direction)``: the first row of the float32 ``(n, 3)`` ``org`` with a
    coordinate that is NaN or of magnitude above ``max_coordinate``, and the first row of ``dirs``
    with a component that is not finite or whose largest magnitude is below ``min_direction``;
    -1 where every row is good. The same answer for any number of threads."""
    n = org.shape[0]
    n_parts = (n + PART - 1) // PART
    first = np.full((n_parts, 2), -1, np.int64)
    lim = np.float32(max_coordinate)
    short = np.float32(min_direction)
    for p in prange(n_parts):
        bo, bd = _scan_part(org, dirs, p * PART, min(n, (p + 1) * PART), lim, short)
        first[p, 0] = bo
        first[p, 1] = bd
    bad_o = -1
    bad_d = -1
    for p in range(n_parts):
        if bad_o < 0:
            bad_o = first[p, 0]
        if bad_d < 0:
            bad_d = first[p, 1]
    return bad_o, bad_d
