"""The decorator arguments of every compiled kernel, set in one place.

Kernels are cached on disk (compilation happens once per installation) with the package-wide
freshness test of :mod:`bonsai_bvh.kernels.cache`: a kernel is recompiled when its own module or
any package module it imports changes (Numba alone looks at the decorated function's file only).
``nogil=True`` so that kernels can run beside Python threads, ``error_model="numpy"`` so that a
division by zero gives inf/NaN as in numpy instead of raising. No fastmath: the watertight
ray-triangle test and the slab test rely on IEEE semantics (inf, NaN-safe comparisons, no
contraction into FMA), and a prototype measured no gain from it (DESIGN.md section 6).
"""

import re
import warnings

from numba import njit
from numba.core.errors import NumbaPerformanceWarning

from . import cache

JIT = dict(nogil=True, error_model="numpy")
"""Arguments of every serial kernel (caching is attached by the decorators below)."""

PJIT = dict(JIT, parallel=True)
"""Arguments of every parallel (``prange``) driver. Never call one from inside another."""

WJIT = dict(JIT, parallel=dict(comprehension=False, prange=False, numpy=False, reduction=False, setitem=False,
                               stencil=False, fusion=False, inplace_binop=False))
"""Arguments of every batch kernel (:func:`batch_kernel`): Numba's parallel pipeline with every conversion to
a parallel loop turned off, so that the kernel stays serial and its IR is simplified as a
``prange`` body's is."""


_NO_PARFOR = re.escape("\nThe keyword argument 'parallel=True' was specified but no transformation")
"""The start of the warning Numba gives for a ``parallel`` kernel without a parallel loop."""


def _make(opts, fn=None, **extra):
    if fn is None:
        return lambda f: cache.enable(njit(**opts, **extra)(f))
    return cache.enable(njit(**opts, **extra)(fn))


def _quiet(dispatcher):
    """``dispatcher`` (a :func:`batch_kernel`), made to compile without the warning that it holds no
    parallel loop: it has none by design. Numba compiles through ``dispatcher.compile`` both on a
    first call and when another kernel calling it is compiled; the filter holds only meanwhile
    (Numba's compiler lock is held too), so that users' own kernels still get the warning."""
    compile_ = dispatcher.compile

    def compile(sig):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_NO_PARFOR, category=NumbaPerformanceWarning)
            return compile_(sig)

    dispatcher.compile = compile
    return dispatcher


def kernel(fn=None, **extra):
    """``@njit`` with the project's arguments (serial kernel), cached."""
    return _make(JIT, fn, **extra)


def parallel_kernel(fn=None, **extra):
    """``@njit(parallel=True)`` with the project's arguments (``prange`` driver), cached."""
    return _make(PJIT, fn, **extra)


def batch_kernel(fn=None, **extra):
    """A serial kernel that holds inlined per-item code: a driver's per-thread worker (what each
    worker of ``for _w in prange(workers(n))`` runs, ``kernels/tasks.py``), a builder's subtree
    build, or a per-ray function called rather than inlined.

    *Why workers.* The per-item code (a ray's traversal, a node's step) is inlined into the
    worker, not into the ``prange`` driver: Numba's parallel passes copy and rescan the whole IR of
    the function that holds the ``prange``. Numba's IR inliner is the other cost: it copies the
    callee block by block, each copy with the callee's whole scope (time ~ blocks x variables), and
    again at every level of nesting. So the per-ray function is inlined straight into the worker's
    loop, and the rare or heavy paths are called instead (``vector.lane_scalar``,
    ``all_hits.all_one``). Cold compilation of the SIMD any-hit tracer (both widths) went from
    78 s to 26 s this way.

    *Why the parallel pipeline.* Compiled through it with every parallel conversion off
    (:data:`WJIT`): its ``simplify`` (copy propagation, dead code removal) removes the copies of
    array variables that IR inlining makes, and with them most reference counting. A worker
    compiled as a plain serial kernel had 39 ``NRT_incref`` and 67 ``NRT_decref`` calls against
    17 and 43, and traced AO rays 1.26x slower (Crytek Sponza, BonsaiS, 8-wide, 1 and 2 threads);
    with :data:`WJIT` as fast as the inlined ``prange`` body. A batch kernel holds no ``prange``
    and makes no parallel loop, so calling it from a ``prange`` body nests nothing.
    """
    if fn is None:
        return lambda f: batch_kernel(f, **extra)
    return _quiet(_make(WJIT, fn, **extra))


def inline(fn):
    """A helper inlined into its callers at the Numba IR level.

    Needed for what a worker (:func:`batch_kernel`) calls per item: plain ``@njit`` callees are
    reached through a real call (every array argument passed as a struct of seven words), which
    LLVM cannot inline. Inlining the ray traversal into its batch loop made it several times
    faster per ray. The same holds for a
    builder's per-node step (``split_node``, called once per node with 15 to 30 arguments, most
    of them arrays): LLVM leaves a function that large out of line, and each call passes every
    array as a struct and unpacks the scratch tuples again. Inlining the binned builder's node step
    and its binning, sweep and partition made the binned build 12-17 % faster (Breakfast Room,
    Crytek Sponza, 1 and 2 threads, alternated in one process), the SBVH's node step 5-6 %, the
    sweep's 3 % (Bonsai's mini trees); cold compilation of the four main builders took 76 s
    instead of 64. Its callers' cache stamps include its module (``kernels/cache.py``), so editing
    it recompiles them.

    The price is cold compilation (see :func:`batch_kernel` for where it goes and how the
    tracers and builders keep it down).
    """
    return _make(JIT, fn, inline="always")
