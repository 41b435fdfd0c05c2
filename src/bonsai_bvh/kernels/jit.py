"""The decorator arguments of every compiled kernel, set in one place.

``cache=True`` so that compilation happens once per installation, ``nogil=True`` so that
kernels can run beside Python threads, ``error_model="numpy"`` so that a division by zero gives
inf/NaN as in numpy instead of raising. No fastmath: the watertight ray-triangle test and the
slab test rely on IEEE semantics (inf, NaN-safe comparisons, no contraction into FMA), and a
prototype measured no gain from it (DESIGN.md section 6).
"""

from numba import njit

JIT = dict(cache=True, nogil=True, error_model="numpy")
"""Arguments of every serial kernel."""

PJIT = dict(JIT, parallel=True)
"""Arguments of every parallel (``prange``) driver. Never call one from inside another."""


def kernel(fn=None, **extra):
    """``@njit`` with the project's arguments (serial kernel)."""
    if fn is None:
        return lambda f: njit(**JIT, **extra)(f)
    return njit(**JIT)(fn)


def parallel_kernel(fn=None, **extra):
    """``@njit(parallel=True)`` with the project's arguments (``prange`` driver)."""
    if fn is None:
        return lambda f: njit(**PJIT, **extra)(f)
    return njit(**PJIT)(fn)


def inline(fn):
    """A helper inlined into its callers at the Numba IR level.

    Needed for what a ``prange`` body calls per item: the body of a parallel loop is compiled as a
    separate function, and plain ``@njit`` callees are then reached through a real call (every
    array argument passed as a struct of seven words), which LLVM cannot inline. Inlining the ray
    traversal into its batch driver made it several times faster per ray.
    """
    return njit(**JIT, inline="always")(fn)
