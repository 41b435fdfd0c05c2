"""What every builder takes and returns, and the small Python helpers they share.

A builder is ``fn(refs, geometry, options, progress) -> BuildResult``:

* ``refs`` are the references of DESIGN.md section 2: one box and face id per face; the arrays
  belong to the build, and a builder may reorder them in place and return them;
* ``geometry`` is the triangle mesh, which only the splitting builders look at;
* ``progress(stage, fraction)`` is called between kernel phases (never from inside a kernel);
* the result holds a node pool with its root, the references the leaves point into, the seconds
  spent in each phase and builder-specific statistics (pruned mini trees, peak bytes, ...).

``bonsai_bvh.api.build`` then compacts the pool (``layouts/binary.py``) into the final BVH.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from ..layouts.binary import NodePool

ProgressFn = Callable[[str, float], None]


def no_progress(stage: str, fraction: float) -> None:
    """A progress callback that does nothing."""


class References(NamedTuple):
    """Primitive references: ``lower, upper (R, 3) float32`` boxes and ``face (R,) int32`` ids."""

    lower: np.ndarray
    upper: np.ndarray
    face: np.ndarray


class Geometry(NamedTuple):
    """The triangle mesh: ``vertices (V, 3) float32``, ``faces (F, 3) int32``."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass
class BuildResult:
    """What a builder returns (before compaction)."""

    pool: NodePool
    root: int
    refs: References
    phases: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    head: tuple | None = None  # (NodePool, link) placed before the pool (Bonsai's top tree)


class PhaseTimer:
    """Collects wall-clock seconds per named phase, in order, and reports progress."""

    def __init__(self, progress: ProgressFn | None = None):
        self.phases: dict[str, float] = {}
        self.progress = progress or no_progress

    @contextmanager
    def phase(self, name: str):
        self.progress(name, 0.0)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.phases[name] = self.phases.get(name, 0.0) + time.perf_counter() - t0
            self.progress(name, 1.0)
