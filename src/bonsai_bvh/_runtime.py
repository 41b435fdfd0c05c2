"""Thread count and Numba cache housekeeping.

``thread_limit(n)`` sets Numba's thread count for the calls inside it and restores the previous
value in ``finally`` (Numba's setting is per calling thread). ``clear_cache()`` removes the
compiled kernels of this package wherever Numba cached them, as stumpy ships ``cache.clear()``
(stale kernels are recompiled anyway: ``kernels/cache.py`` keys each on every module it depends
on; this frees the disk space and forces a clean compile).
"""

from __future__ import annotations

from contextlib import contextmanager

import numba


def max_threads() -> int:
    """The largest thread count Numba allows in this process (``NUMBA_NUM_THREADS``)."""
    return int(numba.config.NUMBA_NUM_THREADS)


@contextmanager
def thread_limit(n_threads: int | None):
    """Run the body with ``n_threads`` Numba threads (``None``: leave the setting alone)."""
    if n_threads is None:
        yield
        return
    old = numba.get_num_threads()
    numba.set_num_threads(int(n_threads))
    try:
        yield
    finally:
        numba.set_num_threads(old)


def clear_cache() -> int:
    """Delete Numba's cache files of this package (``.nbi`` / ``.nbc``, wherever Numba put them);
    returns how many files were removed."""
    from .kernels.cache import cache_dirs

    removed = 0
    for d in cache_dirs():
        for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
            f.unlink(missing_ok=True)
            removed += 1
    return removed
