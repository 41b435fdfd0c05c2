"""Dynamic scheduling (``kernels/tasks.py``): every task is handed out exactly once, whatever the
thread count, and a long task does not hold back the tasks queued behind it."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import njit, prange

from bonsai_bvh._runtime import thread_limit
from bonsai_bvh.kernels.tasks import fetch_add, new_counter, next_block, next_task, workers


@njit(parallel=True)
def _take_all(n_tasks, spins, done, ran_on):
    counter = new_counter()
    for _w in prange(workers(n_tasks)):
        while True:
            i = next_task(counter, n_tasks)
            if i < 0:
                break
            x = 0.0
            for _k in range(spins[i]):  # some work, so that the workers overlap
                x = x * 0.999 + 1.0
            done[i] += 1 if x >= 0.0 else 2
            ran_on[i] = numba.np.ufunc.parallel._get_thread_id()


@njit(parallel=True)
def _take_blocks(n_items, block, done):
    counter = new_counter()
    for _w in prange(workers((n_items + block - 1) // block)):
        while True:
            lo, hi = next_block(counter, n_items, block)
            if lo >= hi:
                break
            for i in range(lo, hi):
                done[i] += 1


@njit(parallel=True)
def _hammer(counter, per_worker, n_workers):
    for _ in prange(n_workers):
        for _k in range(per_worker):
            fetch_add(counter, 1)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("n_tasks", [1, 7, 3000])
def test_every_task_runs_once(threads, n_tasks):
    rng = np.random.default_rng(n_tasks)
    spins = rng.integers(0, 2000, n_tasks)
    done = np.zeros(n_tasks, np.int64)
    ran_on = np.full(n_tasks, -1, np.int64)
    with thread_limit(min(threads, numba.config.NUMBA_NUM_THREADS)):
        _take_all(n_tasks, spins, done, ran_on)
    np.testing.assert_array_equal(done, 1)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("n_items, block", [(0, 4), (1, 4), (4, 4), (5, 4), (1000, 64), (1000, 1), (999, 1000)])
def test_every_item_of_every_block_runs_once(threads, n_items, block):
    done = np.zeros(n_items + 8, np.int64)  # room behind the items: a block running past them shows
    with thread_limit(min(threads, numba.config.NUMBA_NUM_THREADS)):
        _take_blocks(n_items, block, done)
    np.testing.assert_array_equal(done[:n_items], 1)
    np.testing.assert_array_equal(done[n_items:], 0)


def test_the_counter_is_atomic():
    counter = np.zeros(1, np.int64)
    with thread_limit(min(2, numba.config.NUMBA_NUM_THREADS)):
        _hammer(counter, 200_000, 8)
    assert counter[0] == 8 * 200_000


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two Numba threads")
def test_a_long_first_task_leaves_the_rest_to_the_other_thread():
    """Numba's own prange gives each of 2 threads one half of the iterations: the thread that
    starts with the long task 0 would still run tasks 1-99 of its half afterwards."""
    n = 200
    spins = np.full(n, 2_000, np.int64)
    spins[0] = 60_000_000  # tens of milliseconds: the other thread meanwhile takes all the others
    done = np.zeros(n, np.int64)
    ran_on = np.full(n, -1, np.int64)
    with thread_limit(2):
        _take_all(n, spins, done, ran_on)
    np.testing.assert_array_equal(done, 1)
    assert (ran_on == ran_on[0]).sum() < n // 2
