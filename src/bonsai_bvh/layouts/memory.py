"""Large arrays on pages that are already mapped: a process-wide pool of buffers that the arrays of
finished builds give back when they die, as Embree keeps its memory in pools that it reuses.

Every first touch of a fresh 4 KiB page is a page fault. On this project's 2-core KVM machines a
fault costs about 3 microseconds (64 MiB of fresh anonymous pages: 45-50 ms to touch, 25 ms with
``MAP_POPULATE``; the same 64 MiB already mapped: about 4 ms), so the arrays of one build and its
traceable structure paid more in faults than some of the compiled phases took: making the
structure of Breakfast Room (270K triangles) took 21-26 ms, of which about 4,900 faults (one per
page of its node records and leaf blocks). Transparent huge pages would cut the faults 512-fold,
but under Linux's default ``defrag=madvise`` an advised fault may compact memory first: packing
the 2.9M-triangle composite took 0.2-0.33 s with the advice against 0.16 s without here, and
1.1 s against 0.16 s on another machine. glibc recycles freed blocks below its mmap threshold (at
most 32 MiB), not larger ones.

So the large arrays (at least :data:`MIN_BYTES`) of the builders' workspaces, the binary nodes,
the wide nodes and the packed records come from :func:`take`: a free buffer of the pool that is
large enough (and not more than twice as large) when there is one, else a new one. A buffer is
free when no array refers to it any more: the pool holds each buffer's owner object and compares
its reference count with the pool's own references (CPython counts every view, numpy's and
Numba's, as a reference to the owner). Free buffers are kept up to :data:`LIMIT_BYTES` in all,
the least recently used dropped first; :func:`release` gives all free ones back to the OS.
"""

from __future__ import annotations

import mmap
import sys
import threading

import numpy as np

ALIGN = 64
MIN_BYTES = 1 << 20
"""Smaller arrays are plain ``np.empty`` (the allocator recycles them well)."""
LIMIT_BYTES = 1 << 30
"""Free buffers the pool keeps at most, in bytes, for the next builds."""
HUGE_ADVICE_BYTES = 1 << 22
"""numpy advises the kernel to back allocations of at least this size with transparent huge pages
(``madvise(MADV_HUGEPAGE)``, numpy >= 1.20 on Linux)."""

_lock = threading.Lock()
_buffers: list = []  # [owner, nbytes, huge_pages], least recently taken first
_counts = {"taken": 0, "reused": 0, "bytes_reused": 0, "bytes_new": 0}


def _new_owner(n: int, huge_pages: bool):
    if huge_pages or n < HUGE_ADVICE_BYTES:
        return np.empty(n, np.uint8)
    return mmap.mmap(-1, n)  # ordinary pages: no huge-page advice, no compaction on fault


def _raw(owner) -> np.ndarray:
    return owner if isinstance(owner, np.ndarray) else np.frombuffer(owner, np.uint8)


def _is_free(i: int) -> bool:
    # references: the pool's list entry and getrefcount's argument
    return sys.getrefcount(_buffers[i][0]) == 2


def _trim() -> None:
    free = [i for i in range(len(_buffers)) if _is_free(i)]
    total = sum(_buffers[i][1] for i in free)
    drop = set()
    for i in free:  # least recently taken first
        if total <= LIMIT_BYTES:
            break
        total -= _buffers[i][1]
        drop.add(i)
    if drop:
        _buffers[:] = [b for i, b in enumerate(_buffers) if i not in drop]


def take(nbytes: int, huge_pages: bool = True) -> np.ndarray:
    """A 1-D uint8 array of ``nbytes`` bytes (uninitialised) whose data starts on a 64-byte
    boundary: a view of a free pooled buffer when one fits, else of a new buffer that joins the
    pool (``huge_pages``: from ``np.empty``, which advises huge pages from 4 MiB; else from an
    anonymous ``mmap``). Below :data:`MIN_BYTES` a plain ``np.empty``, not pooled."""
    n = int(nbytes) + ALIGN
    if n < MIN_BYTES:
        raw = np.empty(n, np.uint8)
    else:
        with _lock:
            _counts["taken"] += 1
            best = -1
            for i in range(len(_buffers)):
                size = _buffers[i][1]
                if n <= size <= 2 * n and (best < 0 or size < _buffers[best][1]) and _is_free(i):
                    best = i
            if best >= 0:
                entry = _buffers.pop(best)
                _counts["reused"] += 1
                _counts["bytes_reused"] += entry[1]
            else:
                _trim()
                entry = [_new_owner(n, huge_pages), n, huge_pages]
                _counts["bytes_new"] += n
            _buffers.append(entry)  # most recently taken last
            raw = _raw(entry[0])
            del entry
    off = (-raw.ctypes.data) % ALIGN
    return raw[off:off + int(nbytes)]


def aligned_empty(shape, dtype=np.float32, huge_pages: bool = True) -> np.ndarray:
    """An uninitialised C-contiguous array of ``shape`` and ``dtype`` whose data starts on a
    64-byte boundary, from :func:`take` (pooled from :data:`MIN_BYTES`)."""
    dtype = np.dtype(dtype)
    shape = tuple(int(s) for s in (shape if isinstance(shape, tuple) else (shape,)))
    n = int(np.prod(shape)) * dtype.itemsize
    return take(n, huge_pages).view(dtype).reshape(shape)


def release() -> int:
    """Give every free buffer of the pool back to the OS; returns the bytes released."""
    with _lock:
        keep, freed = [], 0
        for i in range(len(_buffers)):
            if _is_free(i):
                freed += _buffers[i][1]
            else:
                keep.append(_buffers[i])
        _buffers[:] = keep
    return int(freed)


def stats() -> dict:
    """The pool's state: ``buffers``, ``bytes`` (held), ``free_bytes``, and counts since the start
    of the process: ``taken`` (requests of at least MIN_BYTES), ``reused`` (served by a free
    buffer), ``bytes_reused``, ``bytes_new``."""
    with _lock:
        free = sum(_buffers[i][1] for i in range(len(_buffers)) if _is_free(i))
        return dict(buffers=len(_buffers), bytes=int(sum(b[1] for b in _buffers)), free_bytes=int(free),
                    **_counts)
