"""Thread count and Numba cache housekeeping.

``thread_limit(n)`` sets Numba's thread count for the calls inside it and restores the previous
value in ``finally`` (Numba's setting is per calling thread). ``clear_cache()`` removes the
compiled kernels cached next to the package sources, as stumpy ships ``cache.clear()``:
Numba does not notice when a kernel's callees in other files change.
"""

from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path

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
    """Delete Numba's cache files of this package; returns how many files were removed."""
    root = Path(__file__).resolve().parent
    removed = 0
    for d in root.rglob("__pycache__"):
        for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
            f.unlink(missing_ok=True)
            removed += 1
    cache_dir = numba.config.CACHE_DIR
    if cache_dir:
        for d in Path(cache_dir).glob("**/bonsai_bvh*"):
            shutil.rmtree(d, ignore_errors=True)
    return removed
