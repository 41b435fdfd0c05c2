"""The pool of large buffers (``layouts/memory.py``): a buffer is handed out again only when no
array refers to it any more, and the BVHs of one-shot builds stay intact while later builds reuse
the memory of dropped ones."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from conftest import rays_at, triangle_soup

import bonsai_bvh
from bonsai_bvh.layouts import memory


@pytest.fixture
def pool(monkeypatch):
    """An empty pool that takes every size (so that small test meshes use it)."""
    monkeypatch.setattr(memory, "_buffers", [])
    monkeypatch.setattr(memory, "MIN_BYTES", 0)
    return memory


def _addr(a):
    return a.__array_interface__["data"][0]


@pytest.mark.parametrize("huge_pages", [True, False])
def test_buffers_come_back_only_when_unreferenced(pool, huge_pages):
    n = (1 << 22) + 100  # the mmap path from 4 MiB when huge_pages is False
    a = pool.take(n, huge_pages)
    assert a.dtype == np.uint8 and a.shape == (n,) and _addr(a) % 64 == 0
    a[:] = 7
    where = _addr(a)
    views = [a[10:20], a.view(np.int32)[5:9].reshape(2, 2), np.asarray(a)[::3]]
    del a
    b = pool.take(n, huge_pages)  # the first buffer is still referenced by the views
    assert _addr(b) != where
    for i in range(len(views)):
        views.pop()
        gc.collect()
        c = pool.take(n, huge_pages)
        assert (_addr(c) == where) == (not views)
        del c
    st = pool.stats()
    assert st["bytes"] - st["free_bytes"] == n + 64  # only b's buffer is in use


def test_a_buffer_held_by_a_compiled_kernel_result_stays_taken(pool):
    from numba import njit

    @njit
    def middle(x):
        return x[4:-4]

    a = pool.take(4096).view(np.float32)
    where = _addr(a)
    m = middle(a)
    del a
    assert _addr(pool.take(4096)) != where
    del m
    assert _addr(pool.take(4096)) == where


def test_sizes_and_limits(pool, monkeypatch):
    big = pool.take(1 << 20)
    where = _addr(big)
    del big
    small = pool.take(1 << 10)  # not handed a buffer over twice its size
    assert _addr(small) != where
    assert _addr(pool.take(3 << 18)) == where  # 768 KiB fits 1 MiB
    monkeypatch.setattr(memory, "LIMIT_BYTES", 1 << 20)
    keep = pool.take(1 << 21)  # a new buffer: the free ones beyond the limit are dropped first
    st = pool.stats()
    assert st["free_bytes"] <= 1 << 20 and st["bytes"] - st["free_bytes"] >= keep.nbytes
    assert pool.release() == st["free_bytes"] and pool.stats()["free_bytes"] == 0
    assert pool.stats()["buffers"] == 2  # `keep` and `small` are still in use


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_kept_bvhs_survive_the_reuse_of_dropped_ones(pool, method):
    v, f = triangle_soup(2500, seed=11)
    o, d = rays_at(v, 200, seed=12)
    kept = []
    for round_ in range(4):
        bvh = bonsai_bvh.build(v, f, method=method, max_leaf_size=6)
        want = bvh.intersect(o, d)  # makes the traceable structure too
        if round_ % 2 == 0:
            kept.append((bvh, want, bvh.nodes.lower.copy(), bvh.prim_ids.copy()))
        del bvh
        gc.collect()
    assert pool.stats()["reused"] > 0
    for bvh, want, lower, prim in kept:
        np.testing.assert_array_equal(bvh.nodes.lower, lower)
        np.testing.assert_array_equal(bvh.prim_ids, prim)
        got = bvh.intersect(o, d)
        np.testing.assert_array_equal(got.face, want.face)
        np.testing.assert_array_equal(got.t, want.t)
        assert bvh.check() == []
