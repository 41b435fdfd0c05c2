"""The kernel decorators (``kernels/jit.py``): a batch kernel compiles through the parallel
pipeline without warning that it has no parallel loop, and the warning is silenced for it alone."""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit
from numba.core.errors import NumbaPerformanceWarning

from bonsai_bvh.kernels.jit import WJIT, _quiet


def _perf_warnings(fn, *args):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args)
    return out, [w for w in caught if issubclass(w.category, NumbaPerformanceWarning)]


def _add_one(a):
    for i in range(a.shape[0]):
        a[i] += 1.0
    return a.sum()  # parallel=True would make this reduction a parallel loop


def _loop_only(a):
    for i in range(a.shape[0]):
        a[i] += 1.0


def _uncached_batch_kernel(fn):
    """``batch_kernel(fn)`` without the disk cache (it caches package modules only), so that it
    is compiled here and now: the same options and the same quieting."""
    return _quiet(njit(**WJIT)(fn))


def test_batch_kernel_compiles_quietly_and_serially():
    k = _uncached_batch_kernel(_add_one)
    a = np.zeros(5)
    total, caught = _perf_warnings(k, a)
    assert caught == [], [str(w.message) for w in caught]
    assert total == 5.0 and np.array_equal(a, np.ones(5))
    # every conversion to a parallel loop is off: the kernel holds no parfor
    assert all(v is False for v in WJIT["parallel"].values())
    # the library's batch kernels are made the same way: quieted, with the package cache
    from bonsai_bvh.kernels.cache import PackageFunctionCache
    from bonsai_bvh.traversal import vector

    for k in (vector.any_worker, vector.closest_worker):
        assert "compile" in vars(k) and isinstance(k._cache, PackageFunctionCache)
        assert k.targetoptions["parallel"] == WJIT["parallel"]


def test_users_parallel_kernels_still_warn():
    # the same pipeline as a user's own kernel, outside bonsai_bvh's decorators: Numba's warning
    # must reach the user (the filter holds only while a batch kernel compiles)
    _uncached_batch_kernel(_add_one)(np.zeros(2))
    user = njit(parallel=True)(_loop_only)
    _, caught = _perf_warnings(user, np.zeros(3))
    assert caught, "a user's parallel=True kernel without a parallel loop no longer warns"
