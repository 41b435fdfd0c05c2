"""The vector layer (``kernels/simd.py``) against numpy, lane by lane, NaN and infinity included,
and the generated code: the node test compiles to packed vector instructions where the CPU has them."""

from __future__ import annotations

import platform
import re

import numpy as np
import pytest
from numba import njit

from bonsai_bvh.builders.sbvh import _lower_bins
from bonsai_bvh.kernels import simd as S
from bonsai_bvh.kernels.bins import count_into_bin

SPECIAL = np.array([0.0, -0.0, 1.5, -2.25, np.inf, -np.inf, np.nan, 3e38, -1e-40, 7.0], np.float32)


def operands(lanes, seed):
    rng = np.random.default_rng(seed)
    a = rng.choice(SPECIAL, 64 * lanes).astype(np.float32)
    b = rng.choice(SPECIAL, 64 * lanes).astype(np.float32)
    a[::3] = rng.standard_normal(len(a[::3]))
    b[1::3] = a[1::3]  # equal lanes too
    return a, b


@njit(cache=False)
def _binary8(a, b, out):
    for i in range(0, a.shape[0], 8):
        x, y = S.load8f(a, i), S.load8f(b, i)
        S.store8f(out[0], i, S.vadd(x, y))
        S.store8f(out[1], i, S.vsub(x, y))
        S.store8f(out[2], i, S.vmul(x, y))
        S.store8f(out[3], i, S.vdiv(x, y))
        S.store8f(out[4], i, S.vmax(x, y))
        S.store8f(out[5], i, S.vmin(x, y))
        S.store8f(out[6], i, S.vabs(x))
        S.store8f(out[7], i, S.select_gt(x, y, x, y))


@njit(cache=False)
def _binary4(a, b, out):
    for i in range(0, a.shape[0], 4):
        x, y = S.load4f(a, i), S.load4f(b, i)
        S.store4f(out[0], i, S.vadd(x, y))
        S.store4f(out[1], i, S.vsub(x, y))
        S.store4f(out[2], i, S.vmul(x, y))
        S.store4f(out[3], i, S.vdiv(x, y))
        S.store4f(out[4], i, S.vmax(x, y))
        S.store4f(out[5], i, S.vmin(x, y))
        S.store4f(out[6], i, S.vabs(x))
        S.store4f(out[7], i, S.select_gt(x, y, x, y))


@pytest.mark.parametrize("lanes", [4, 8])
def test_arithmetic_min_max_abs_select(lanes):
    a, b = operands(lanes, lanes)
    out = np.empty((8, len(a)), np.float32)
    (_binary8 if lanes == 8 else _binary4)(a, b, out)
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(out[0], a + b)
        np.testing.assert_array_equal(out[1], a - b)
        np.testing.assert_array_equal(out[2], a * b)
        np.testing.assert_array_equal(out[3], a / b)
        # max/min are "a if a > b else b": a NaN in a gives b, a NaN in b gives b
        np.testing.assert_array_equal(out[4], np.where(a > b, a, b))
        np.testing.assert_array_equal(out[5], np.where(a < b, a, b))
        np.testing.assert_array_equal(out[6], np.abs(a))
        np.testing.assert_array_equal(out[7], np.where(a > b, a, b))
    nan_a = np.isnan(a) & ~np.isnan(b)
    assert nan_a.any() and (out[4][nan_a] == b[nan_a]).all()  # the slab test relies on this


@njit(cache=False)
def _masks8(a, b, out):
    for i in range(0, a.shape[0], 8):
        x, y = S.load8f(a, i), S.load8f(b, i)
        k = i // 8
        out[0, k] = S.lt_mask(x, y)
        out[1, k] = S.le_mask(x, y)
        out[2, k] = S.gt_mask(x, y)
        out[3, k] = S.ge_mask(x, y)
        out[4, k] = S.eq_mask(x, y)
        out[5, k] = S.ne_mask(x, y)


@njit(cache=False)
def _masks4(a, b, out):
    for i in range(0, a.shape[0], 4):
        x, y = S.load4f(a, i), S.load4f(b, i)
        k = i // 4
        out[0, k] = S.lt_mask(x, y)
        out[1, k] = S.le_mask(x, y)
        out[2, k] = S.gt_mask(x, y)
        out[3, k] = S.ge_mask(x, y)
        out[4, k] = S.eq_mask(x, y)
        out[5, k] = S.ne_mask(x, y)


def _bits(cond, lanes):
    c = cond.reshape(-1, lanes).astype(np.int64)
    return (c << np.arange(lanes)).sum(axis=1)


@pytest.mark.parametrize("lanes", [4, 8])
def test_compares_give_ordered_bit_masks(lanes):
    a, b = operands(lanes, 10 + lanes)
    out = np.empty((6, len(a) // lanes), np.int64)
    (_masks8 if lanes == 8 else _masks4)(a, b, out)
    with np.errstate(invalid="ignore"):
        for got, want in zip(out, (a < b, a <= b, a > b, a >= b, a == b, a != b)):
            np.testing.assert_array_equal(got, _bits(want, lanes))


@njit(cache=False)
def _vselect(a, b, masks, out8, out4):
    for j in range(masks.shape[0]):
        m = masks[j]
        S.store8f(out8, 8 * j, S.vselect(m, S.load8f(a, 8 * j), S.load8f(b, 8 * j)))
        S.store4f(out4, 4 * j, S.vselect(m & 15, S.load4f(a, 4 * j), S.load4f(b, 4 * j)))
        # compares' masks combined as integers: x where the two differ (ordered), else y
        x, y = S.load8f(a, 8 * j), S.load8f(b, 8 * j)
        S.store8f(out8, 8 * (masks.shape[0] + j), S.vselect(S.lt_mask(x, y) | S.gt_mask(x, y), x, y))


def test_vselect_takes_the_lanes_of_the_mask():
    a, b = operands(8, 77)
    n = len(a) // 8
    masks = np.random.default_rng(3).integers(0, 256, n).astype(np.int64)
    masks[:4] = [0, 255, 1, 128]
    out8 = np.empty(16 * n, np.float32)
    out4 = np.empty(4 * n, np.float32)
    _vselect(a, b, masks, out8, out4)
    bits8 = ((masks[:, None] >> np.arange(8)) & 1).astype(bool).ravel()
    np.testing.assert_array_equal(out8[:8 * n], np.where(bits8, a, b))
    bits4 = ((masks[:, None] >> np.arange(4)) & 1).astype(bool).ravel()
    np.testing.assert_array_equal(out4, np.where(bits4, a[:4 * n], b[:4 * n]))
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(out8[8 * n:], np.where((a < b) | (a > b), a, b))  # equal or NaN: b


@njit(cache=False)
def _concat(a, b, out, iout):
    S.store8f(out, 0, S.vconcat(S.load4f(a, 0), S.load4f(b, 0)))
    S.store8i(iout, 0, S.vconcat(S.load4i(a, 0), S.load4i(b, 0)))


def test_vconcat_puts_the_second_vector_in_the_upper_lanes():
    a = np.array([1.5, -0.0, np.nan, np.inf], np.float32)
    b = np.array([-1.0, 2.0, 3e38, -np.inf], np.float32)
    out, iout = np.empty(8, np.float32), np.empty(8, np.int32)
    _concat(a, b, out, iout)
    np.testing.assert_array_equal(out, np.concatenate([a, b]))
    np.testing.assert_array_equal(iout, np.concatenate([a, b]).view(np.int32))


@njit(cache=False)
def _lanes_and_bits(a, ia, out_f, out_i, masks, counts, firsts):
    v = S.load8f(a, 0)
    iv = S.load8i(ia, 0)
    for k in range(8):
        out_f[k] = S.vget(v, k)
        out_i[k] = S.vget(iv, k)
    w = S.vset(v, 3, np.float32(42.0))
    out_f[8] = S.vget(w, 3)
    out_f[9] = S.vget(S.splat8f(np.float32(2.5)), 7)
    out_i[8] = S.vget(S.vadd(S.splat8i(3), iv), 0)
    for j in range(masks.shape[0]):
        m = masks[j]
        counts[j] = S.popcount(m)
        firsts[j] = S.ctz(m) if m != 0 else -1


def test_lanes_splat_int_vectors_and_bit_walks():
    a = np.arange(8, dtype=np.float32) * 1.5
    ia = np.arange(8, dtype=np.int32) * -3
    out_f = np.empty(10, np.float32)
    out_i = np.empty(9, np.int32)
    masks = np.array([1, 0b1011000, 0xFF, 0x80, 0, (1 << 40) | 4], np.int64)
    counts = np.empty(len(masks), np.int64)
    firsts = np.empty(len(masks), np.int64)
    _lanes_and_bits(a, ia, out_f, out_i, masks, counts, firsts)
    np.testing.assert_array_equal(out_f[:8], a)
    np.testing.assert_array_equal(out_i[:8], ia)
    assert out_f[8] == 42.0 and out_f[9] == 2.5 and out_i[8] == 3
    np.testing.assert_array_equal(counts, [bin(int(m)).count("1") for m in masks])
    np.testing.assert_array_equal(firsts, [(int(m) & -int(m)).bit_length() - 1 if m else -1 for m in masks])


@njit(cache=False)
def _load_splat(a, i, out_f, out_i):
    S.store8f(out_f, 0, S.load_splat8f(a, i))
    S.store4f(out_f, 8, S.load_splat4f(a, i + 1))
    S.store8i(out_i, 0, S.load_splat8i(a, i))
    S.store4i(out_i, 8, S.load_splat4i(a, i + 1))


@njit(cache=False)
def _splat_as(a, x, out):
    S.store8f(out, 0, S.splat_as(S.load8f(a, 0), x))
    S.store4f(out, 8, S.splat_as(S.load4f(a, 0), x))


def test_load_splat_puts_one_element_in_every_lane():
    a = np.array([[1.5, -0.0], [np.nan, -np.inf], [3e38, 7.0]], np.float32)  # 2-D: flat indices
    for i in range(a.size - 1):
        out_f, out_i = np.empty(12, np.float32), np.empty(12, np.int32)
        _load_splat(a, i, out_f, out_i)
        flat = a.reshape(-1)
        np.testing.assert_array_equal(out_f, [flat[i]] * 8 + [flat[i + 1]] * 4)
        np.testing.assert_array_equal(out_i, np.array([flat[i]] * 8 + [flat[i + 1]] * 4, np.float32).view(np.int32))


def test_splat_as_takes_the_vectors_width():
    a = np.arange(8, dtype=np.float32)
    for x in (np.float32(2.5), np.float32(-np.inf), np.float32(np.nan)):
        out = np.empty(12, np.float32)
        _splat_as(a, x, out)
        np.testing.assert_array_equal(out, np.full(12, x))


@njit(cache=False)
def _compress(a, mask, out):
    return S.compress8f(out, 0, S.load8f(a, 0), mask)


def test_compress_store():
    a = np.arange(8, dtype=np.float32) + 10
    for mask in (0, 1, 0b10110010, 0xFF, 0x80):
        out = np.full(8, -1, np.float32)
        n = _compress(a, mask, out)
        want = a[[k for k in range(8) if mask >> k & 1]]
        assert n == len(want)
        np.testing.assert_array_equal(out[:n], want)
        assert (out[n:] == -1).all()


def test_int_loads_reinterpret_a_float_record():
    rec = np.zeros(16, np.float32)
    rec.view(np.int32)[8:] = np.arange(8) - 4
    out_f = np.empty(10, np.float32)
    out_i = np.empty(9, np.int32)
    _lanes_and_bits(rec, rec[8:].view(np.int32).copy(), out_f, out_i, np.zeros(1, np.int64), np.empty(1, np.int64),
                    np.empty(1, np.int64))
    np.testing.assert_array_equal(out_i[:8], np.arange(8) - 4)


@njit(cache=False)
def _bitcasts(f, i, out_i, out_f, out_i4, out_f4):
    S.store8i(out_i, 0, S.as_ints(S.load8f(f, 0)))
    S.store8f(out_f, 0, S.as_floats(S.load8i(i, 0)))
    S.store4i(out_i4, 0, S.as_ints(S.load4f(f, 0)))
    S.store4f(out_f4, 0, S.as_floats(S.vadd(S.as_ints(S.load4f(f, 0)), S.load4i(i, 0))))


def test_bitcasts_keep_the_bits():
    """``as_ints`` / ``as_floats`` reinterpret the bits (numpy's ``view``), NaN and infinity
    included, and int arithmetic on them is arithmetic on the bits (the bins count that way)."""
    f = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.5, -1e-40, 3e38], np.float32)
    i = np.array([0, 1, -1, 7, 2**31 - 1, -(2**31), 12345, 0x7F800000], np.int32)
    out_i, out_f = np.empty(8, np.int32), np.empty(8, np.float32)
    out_i4, out_f4 = np.empty(4, np.int32), np.empty(4, np.float32)
    _bitcasts(f, i, out_i, out_f, out_i4, out_f4)
    np.testing.assert_array_equal(out_i, f.view(np.int32))
    np.testing.assert_array_equal(out_f.view(np.int32), i)
    np.testing.assert_array_equal(out_i4, f[:4].view(np.int32))
    np.testing.assert_array_equal(out_f4.view(np.int32), f[:4].view(np.int32) + i[:4])


def test_native_lanes():
    assert S.native_lanes() in (4, 8)


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the assembly check reads x86 mnemonics")
def test_the_node_test_compiles_to_packed_vector_instructions():
    """The 8-wide node test of the SIMD tracer: packed subtracts, multiplies, min/max and one
    compare into a mask (AVX: ``vsubps``... on ymm or zmm registers; SSE: ``subps`` twice)."""
    from bonsai_bvh.traversal.vector import node_test8

    @njit(cache=False)
    def probe(nodes, near, far, o, dist):
        return node_test8(nodes, 0, near[0], near[1], near[2], far[0], far[1], far[2], o[0], o[1], o[2], o[3], o[4], o[5],
                         o[6], o[7], dist)

    nodes = np.random.default_rng(0).random(64).astype(np.float32)
    near = np.array([0, 8, 16], np.int64)
    far = np.array([24, 32, 40], np.int64)
    o = np.array([0.5, 0.5, 0.5, 1, 1, 1, 0, np.inf], np.float32)
    probe(nodes, near, far, o, np.empty(8, np.float32))
    asm = probe.inspect_asm(probe.signatures[0])
    if S.native_lanes() == 8:
        for op, least in (("vsubps", 6), ("vmulps", 6), ("vmaxps", 3), ("vminps", 3)):
            assert len(re.findall(rf"\b{op}\b", asm)) >= least, op
        assert re.search(r"\bvcmp\w*ps\b", asm)
        assert not re.search(r"\bvsubss\b", asm), "scalar subtracts left in the node test"
    else:
        assert len(re.findall(r"\bsubps\b", asm)) >= 12


@njit(cache=False)
def _row_area(rows, out):
    for i in range(rows.shape[0]):
        out[i] = S.row_half_area(S.load8f(rows, 8 * i))


def test_row_half_area_is_the_scalar_formula():
    rng = np.random.default_rng(4)
    lo = rng.standard_normal((200, 3)).astype(np.float32)
    hi = (lo + rng.random((200, 3)).astype(np.float32) * 3).astype(np.float32)
    rows = np.zeros((200, 8), np.float32)
    rows[:, :3], rows[:, 4:7] = -lo, hi
    out = np.empty(200, np.float32)
    _row_area(rows, out)
    d = (hi + (-lo)).astype(np.float32)
    want = (d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2]) + d[:, 2] * d[:, 0]
    np.testing.assert_array_equal(out, want.astype(np.float32))


@njit(cache=False)
def _prefetch_sum(a):
    s = np.float32(0)
    for i in range(a.shape[0]):
        S.prefetch(a, min(i + 16, a.shape[0] - 1))
        s += a[i]
    return s


def test_prefetch_changes_nothing_and_compiles_to_a_prefetch():
    """``prefetch`` is a hint: the sum is the plain one; on x86-64 the loop holds a ``prefetcht0``
    (arm64: ``prfm``)."""
    a = np.random.default_rng(5).random(1000).astype(np.float32)
    expect = np.float32(0)
    for x in a:
        expect += x
    assert _prefetch_sum(a) == expect
    asm = _prefetch_sum.inspect_asm(_prefetch_sum.signatures[0])
    if platform.machine() in ("x86_64", "AMD64"):
        assert re.search(r"\bprefetcht0\b", asm)
    elif platform.machine() in ("arm64", "aarch64"):
        assert re.search(r"\bprfm\b", asm)


@njit(cache=False)
def _grow_bins(rows, idx, bins, masks):
    """Bins grown by the builders' own helpers: ``kernels.bins.count_into_bin`` (one vector maximum
    and a count in lane 7, as every binning kernel) and ``sbvh._lower_bins`` (lane-wise through
    ``vselect``, as the vector chop)."""
    one7 = S.vset(S.splat8i(0), 7, 1)
    for i in range(idx.shape[0]):
        off = 8 * idx[i]
        row = S.load8f(rows, 8 * i)
        count_into_bin(bins[0], off, row, one7)
        _lower_bins(bins[1], off, masks[i], row)


_MASKED_STORE = re.compile(r"maskmov|\bvmov\w*\s+%[xyz]mm\d+,\s*[^%\s]*\([^)]*\)\s*\{%k\d\}")


def test_bin_updates_are_plain_stores():
    """A bin grown by ``store(select(m, x, load p), p)`` stays a load, a blend and a store: LLVM
    22 folds that pattern into a masked store, ``vmaskmovps`` on AVX2, which is microcoded on AMD
    Zen 1-3 and blocks store forwarding (``kernels/simd.py``'s volatile stores keep it out). The
    values are numpy's."""
    rng = np.random.default_rng(6)
    n, nb = 500, 7
    rows = rng.standard_normal((n, 8)).astype(np.float32)
    idx = rng.integers(0, nb, n)
    masks = rng.integers(0, 256, n)
    bins = np.zeros((2, nb, 8), np.float32)
    bins[0], bins[1] = -np.inf, np.inf
    bins[0, :, 7] = 0.0  # an empty bin: count 0
    _grow_bins(rows, idx, bins, masks)
    want = np.zeros_like(bins)
    want[0], want[1] = -np.inf, np.inf
    lanes = (masks[:, None] >> np.arange(8)) & 1 == 1
    for i in range(n):
        want[0, idx[i]] = np.maximum(want[0, idx[i]], rows[i])
        want[1, idx[i]] = np.where(lanes[i], np.minimum(want[1, idx[i]], rows[i]), want[1, idx[i]])
    np.testing.assert_array_equal(bins[0, :, :7], want[0, :, :7])
    np.testing.assert_array_equal(bins[0, :, 7].view(np.int32), np.bincount(idx, minlength=nb))
    np.testing.assert_array_equal(bins[1], want[1])
    if platform.machine() in ("x86_64", "AMD64"):
        asm = _grow_bins.inspect_asm(_grow_bins.signatures[0])
        assert not _MASKED_STORE.search(asm), _MASKED_STORE.search(asm).group(0)
