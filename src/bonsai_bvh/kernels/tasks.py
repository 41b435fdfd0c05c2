"""Dynamic scheduling of parallel loops: workers that take the next task from a shared counter.

Numba splits a ``prange`` into one contiguous run of iterations per thread. ``parallel_chunksize``
was meant to hand them out one at a time, but with Numba 0.68 (OpenMP and workqueue layers alike)
iteration ``i`` of 550 still ran on thread ``i // 275`` at 2 threads, with or without it. Tasks
sorted largest first (Bonsai's mini trees, the builders' subtrees) then put the large half on one
thread: 550 loops of random lengths, sorted, ran 1.36x faster on 2 threads than on 1, and 2.0x
when interleaved; Bonsai's mini trees of Country Kitchen (1M triangles) 1.25x.

So each such loop is a ``prange`` over :func:`workers` workers, each of which takes task after
task with :func:`next_task` (an atomic fetch-and-add on a one-element ``int64`` array, LLVM's
``atomicrmw``, generic IR for every target) until none is left::

    counter = new_counter()
    for w in prange(workers(n)):
        while True:
            i = next_task(counter, n)
            if i < 0:
                break
            ...  # task i

Which thread runs a task must not change what it writes (each task owns its outputs), so results
stay independent of the thread count.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from .jit import inline


@intrinsic
def fetch_add(typingctx, counter, value):
    """``counter[0] += value`` atomically (``counter``: 1-D int64 array); returns the old value."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1):
        return None
    sig = types.int64(counter, types.int64)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [context.get_constant(types.intp, 0)])
        val = context.cast(builder, args[1], signature.args[1], types.int64)
        return builder.atomic_rmw("add", ptr, val, "monotonic")

    return sig, codegen


@inline
def new_counter():
    """A task counter at 0 (allocate it before the ``prange``, so that every worker shares it)."""
    return np.zeros(1, np.int64)


MAX_WORKERS = 1024
"""Workers a loop starts at most: Numba hands each thread a contiguous run of them, and the first
worker of a thread keeps taking tasks until none is left (the others then find none), so any
thread count up to this gets work. Asking Numba for its thread count inside a kernel would stop
the kernel from being cached (a dynamic global)."""


@inline
def workers(n_tasks):
    """How many workers to start for ``n_tasks`` tasks."""
    return max(1, min(MAX_WORKERS, n_tasks))


@inline
def next_task(counter, n_tasks):
    """The next task's index, or -1 when all ``n_tasks`` have been taken."""
    i = fetch_add(counter, 1)
    return i if i < n_tasks else -1


@inline
def next_block(counter, n_items, block):
    """The next block of ``block`` items of ``n_items`` as ``(lo, hi)``: items ``lo .. hi - 1``;
    ``lo >= hi`` when every item has been taken. The loop of a worker over blocks of rays::

        while True:
            lo, hi = next_block(counter, n, block)
            if lo >= hi:
                break
            for i in range(lo, hi):
                ...  # item i
    """
    lo = fetch_add(counter, 1) * block
    return lo, min(n_items, lo + block)
