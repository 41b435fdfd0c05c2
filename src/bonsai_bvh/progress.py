"""Progress reporting for the command line, and the first-run compilation notice.

``Progress`` is a ``progress(stage, fraction)`` callback: with ``tqdm`` installed it shows a bar
per stage that appears only once the stage has run for a second (``tqdm(delay=1)``); without it,
a stage that took over a second is reported on one line when it ends. ``prepare_kernels`` loads
or compiles every kernel on a one-triangle scene and says which it was, so the Numba
compilation of a fresh install (a minute or so) is announced rather than silent.
"""

from __future__ import annotations

import sys
import time

import numpy as np


class Progress:
    """A ``progress(stage, fraction)`` callback writing to ``stream`` (stderr by default)."""

    def __init__(self, stream=None, enabled: bool = True, prefix: str = ""):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.prefix = prefix
        self._stage = None
        self._t0 = 0.0
        self._bar = None
        try:
            from tqdm import tqdm

            self._tqdm = tqdm
        except ImportError:
            self._tqdm = None

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        if stage != self._stage:
            self._close()
            self._stage = stage
            self._t0 = time.perf_counter()
            if self._tqdm is not None:
                self._bar = self._tqdm(total=100, desc=f"{self.prefix}{stage}", delay=1.0, leave=False,
                                       file=self.stream, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}")
        if self._bar is not None:
            self._bar.n = int(round(100 * fraction))
            self._bar.refresh()
        if fraction >= 1.0:
            self._close()

    def _close(self):
        if self._stage is None:
            return
        dt = time.perf_counter() - self._t0
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if dt > 1.0:
            print(f"  {self.prefix}{self._stage}: {dt:.1f} s", file=self.stream)
        self._stage = None

    def close(self):
        self._close()


def _dispatchers():
    from numba.core.dispatcher import Dispatcher

    seen = []
    for name, mod in list(sys.modules.items()):
        if not name.startswith("bonsai_bvh"):
            continue
        for obj in vars(mod).values():
            if isinstance(obj, Dispatcher) and obj not in seen:
                seen.append(obj)
    return seen


def prepare_kernels(methods, stream=None) -> tuple[float, int]:
    """Load (or, on the first run, compile) the kernels of ``methods`` and of the traversal.

    Prints a notice before and a summary after; returns ``(seconds, kernels_compiled)``.
    """
    from .api import build

    stream = stream or sys.stderr
    print("Preparing the Numba kernels (a fresh install compiles them once, three to five minutes on 2 cores; "
          "later runs load them from the cache)...", file=stream, flush=True)
    t0 = time.perf_counter()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1]], np.float32)
    f = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    o = np.array([[0.2, 0.2, 1.0]], np.float32)
    d = np.array([[0.0, 0.0, -1.0]], np.float32)
    for m in methods:
        bvh = build(v, f, method=m)
        for w in (2, 4, 8):
            bvh.intersect(o, d, width=w)
            bvh.occluded(o, d, width=w)
            bvh.traversal_stats(o, d, width=w)
    dt = time.perf_counter() - t0
    compiled = sum(1 for disp in _dispatchers() if sum(disp.stats.cache_misses.values()) > 0)
    if compiled:
        print(f"  compiled {compiled} kernels in {dt:.1f} s (cached for the next runs)", file=stream)
    else:
        print(f"  loaded the cached kernels in {dt:.1f} s", file=stream)
    return dt, compiled
