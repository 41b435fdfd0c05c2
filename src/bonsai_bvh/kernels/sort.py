"""Stable LSD radix argsort of float32 keys (three passes of 11, 11 and 10 bits).

The sweep builders sort references once per axis by centroid (the "improved sweep" of Bonsai,
whose authors used a radix sort for the same purpose). Radix sorting is linear and stable, so
equal keys keep the input order and the result is deterministic.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel


@kernel
def _float_keys(values, out):
    u = values.view(np.uint32)
    for i in range(values.shape[0]):
        b = u[i]
        if b & np.uint32(0x80000000):
            out[i] = ~b
        else:
            out[i] = b | np.uint32(0x80000000)


@kernel
def argsort_float32(values, order, scratch_keys, scratch_order):
    """Write into ``order`` the permutation that sorts ``values`` stably.

    Parameters
    ----------
    values : (n,) float32, C-contiguous
    order : (n,) int32, written
    scratch_keys : (2 * n,) uint32, scratch
    scratch_order : (n,) int32, scratch
    """
    n = values.shape[0]
    if n <= 32:
        # insertion sort: faster than three counting passes on a handful of keys
        for i in range(n):
            order[i] = i
        for i in range(1, n):
            j = i
            vi = values[order[i]]
            oi = order[i]
            while j > 0 and values[order[j - 1]] > vi:
                order[j] = order[j - 1]
                j -= 1
            order[j] = oi
        return
    keys = scratch_keys[:n]
    keys2 = scratch_keys[n:2 * n]
    _float_keys(values, keys)
    src_o = scratch_order
    dst_o = order
    for i in range(n):
        src_o[i] = i
    src_k = keys
    dst_k = keys2
    counts = np.zeros(2048, np.int64)
    shift = 0
    for p in range(3):
        bits = 11 if p < 2 else 10
        mask = np.uint32((1 << bits) - 1)
        counts[:] = 0
        for i in range(n):
            counts[(src_k[i] >> np.uint32(shift)) & mask] += 1
        total = 0
        for b in range((1 << bits)):
            c = counts[b]
            counts[b] = total
            total += c
        for i in range(n):
            d = (src_k[i] >> np.uint32(shift)) & mask
            pos = counts[d]
            counts[d] = pos + 1
            dst_k[pos] = src_k[i]
            dst_o[pos] = src_o[i]
        src_k, dst_k = dst_k, src_k
        src_o, dst_o = dst_o, src_o
        shift += bits
    # three passes, scratch -> order -> scratch -> order: the result is in ``order``
