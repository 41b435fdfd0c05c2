"""The decorator arguments of every compiled kernel, set in one place.

Kernels are cached on disk (compilation happens once per installation) with the package-wide
freshness test of :mod:`bonsai_bvh.kernels.cache`: a kernel is recompiled when its own module or
any package module it imports changes (Numba alone looks at the decorated function's file only).
``nogil=True`` so that kernels can run beside Python threads, ``error_model="numpy"`` so that a
division by zero gives inf/NaN as in numpy instead of raising. No fastmath: the watertight
ray-triangle test and the slab test rely on IEEE semantics (inf, NaN-safe comparisons, no
contraction into FMA), and a prototype measured no gain from it (DESIGN.md section 6).
"""

from numba import njit

from . import cache

JIT = dict(nogil=True, error_model="numpy")
"""Arguments of every serial kernel (caching is attached by the decorators below)."""

PJIT = dict(JIT, parallel=True)
"""Arguments of every parallel (``prange``) driver. Never call one from inside another."""


def _make(opts, fn=None, **extra):
    if fn is None:
        return lambda f: cache.enable(njit(**opts, **extra)(f))
    return cache.enable(njit(**opts, **extra)(fn))


def kernel(fn=None, **extra):
    """``@njit`` with the project's arguments (serial kernel), cached."""
    return _make(JIT, fn, **extra)


def parallel_kernel(fn=None, **extra):
    """``@njit(parallel=True)`` with the project's arguments (``prange`` driver), cached."""
    return _make(PJIT, fn, **extra)


def inline(fn):
    """A helper inlined into its callers at the Numba IR level.

    Needed for what a ``prange`` body calls per item: the body of a parallel loop is compiled as a
    separate function, and plain ``@njit`` callees are then reached through a real call (every
    array argument passed as a struct of seven words), which LLVM cannot inline. Inlining the ray
    traversal into its batch driver made it several times faster per ray. The same holds for a
    builder's per-node step (``split_node``, called once per node with 15 to 30 arguments, most
    of them arrays): LLVM leaves a function that large out of line, and each call passes every
    array as a struct and unpacks the scratch tuples again. Inlining the binned builder's node step
    and its binning, sweep and partition made the binned build 12-17 % faster (Breakfast Room,
    Crytek Sponza, 1 and 2 threads, alternated in one process), the SBVH's node step 5-6 %, the
    sweep's 3 % (Bonsai's mini trees); cold compilation of the four main builders took 76 s
    instead of 64. Its callers' cache stamps include its module (``kernels/cache.py``), so editing
    it recompiles them.

    The price is cold compilation: Numba's parallel passes copy and rescan the whole IR of the
    function that holds the ``prange`` (``copy_propagate``, ``deepcopy``), most of the 106 s the
    SIMD closest-hit driver takes. Moving the inlined code into a serial worker kernel called
    once per thread cut that to 33 s, but traced 8-30 % slower (``benchmarks/ab.py --trace``,
    Breakfast Room and Crytek Sponza): Numba compiles a ``prange`` body with ``noalias`` on its
    array arguments and a serial kernel without. Not done until a serial worker gets ``noalias``.
    """
    return _make(JIT, fn, inline="always")
