"""The compaction's scans (``layouts/binary.py``): the renumbering of the pool and the test whether
the leaves tile the references, against naive Python on pools and leaf sets generated here."""

from __future__ import annotations

import numpy as np
import pytest

from bonsai_bvh.layouts import binary


def naive_renumber(count, root, offset):
    new = np.full(len(count), -1, np.int64)
    k = offset
    if root >= 0:
        new[root] = k
        k += 1
    for i, c in enumerate(count):
        if i != root and c >= 0:
            new[i] = k
            k += 1
    return new, k - offset


@pytest.mark.parametrize("n", [1, 2, 63, 64, 65, 1000, 4099])
@pytest.mark.parametrize("root_at", [None, "start", "middle", "end"])
def test_renumber_equals_the_serial_scan(n, root_at):
    rng = np.random.default_rng(n)
    count = rng.integers(-1, 3, n).astype(np.int32)
    root = {None: -1, "start": 0, "middle": n // 2, "end": n - 1}[root_at]
    if root >= 0:
        count[root] = 0
    for offset in (0, 5):
        new, m = binary._renumber(count, root, offset)
        want, want_m = naive_renumber(count, root, offset)
        assert m == want_m
        np.testing.assert_array_equal(new, want)


def naive_tile(first, count, n_refs):
    seen = np.zeros(n_refs, int)
    for f, c in zip(first, count):
        if c > 0:
            if f < 0 or f + c > n_refs:
                return False
            seen[f:f + c] += 1
    return bool((seen == 1).all())


def leaves(sizes, rng, n_inner):
    """Nodes: the leaves of ``sizes`` over consecutive ranges, shuffled among ``n_inner`` inner
    nodes (count 0) and unused slots (count -1)."""
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    count = np.asarray(sizes, np.int32)
    first = np.concatenate([first, rng.integers(0, 50, n_inner).astype(np.int32)])
    count = np.concatenate([count, rng.integers(-1, 1, n_inner).astype(np.int32)])
    p = rng.permutation(len(first))
    return first[p].copy(), count[p].copy()


@pytest.mark.parametrize("seed", range(6))
def test_leaves_tile_equals_the_naive_test(seed):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 9, 200 + 37 * seed)
    n_refs = int(sizes.sum())
    first, count = leaves(sizes, rng, 150)
    cases = [(first, count, n_refs)]
    leaf = np.flatnonzero(count > 0)
    a, b = leaf[0], leaf[1]
    f2 = first.copy()
    f2[a] = first[b]  # two leaves over the same range, one range uncovered: the sizes still add up
    cases.append((f2, count, n_refs))
    f3 = first.copy()
    f3[a] += 1  # shifted by one: an overlap and a gap
    cases.append((f3, count, n_refs))
    c4 = count.copy()
    c4[a] += 1  # one reference too many
    cases.append((first, c4, n_refs))
    cases.append((first, count, n_refs + 3))  # references left out (BonsaiS's gaps)
    f5 = first.copy()
    f5[a] = n_refs - 1  # past the end
    cases.append((f5, count, n_refs))
    for fi, co, nr in cases:
        got = binary._leaves_tile(fi, co, nr)
        assert got == naive_tile(fi, co, nr)
    assert binary._leaves_tile(first, count, n_refs)
    assert not binary._leaves_tile(f2, count, n_refs)
