"""Shared fixtures: seeded generated meshes and rays, and access to the real scenes in ../shared."""

from __future__ import annotations

import os
from pathlib import Path

# at least two Numba threads whatever the machine, so that the thread-count tests run everywhere
# (set before anything imports numba; an explicit NUMBA_NUM_THREADS wins)
os.environ.setdefault("NUMBA_NUM_THREADS", "2")

import numpy as np
import pytest

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def scene_path(name: str) -> Path:
    """Path of a real scene in ``../shared/scenes``; skips the test when it is absent."""
    p = SCENES / name
    if not p.exists():
        pytest.skip(f"real scene {name} not found: {SCENES} is absent (the shared folder sits beside the repo)")
    return p


def triangle_soup(n: int, seed: int = 0, spread: float = 10.0, size: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random triangles in a box, unindexed."""
    rng = np.random.default_rng(seed)
    c = rng.random((n, 3)) * spread
    v = (c[:, None, :] + rng.standard_normal((n, 3, 3)) * size).reshape(-1, 3).astype(np.float32)
    return v, np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def grid_mesh(nx: int, ny: int, z_amp: float = 0.3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A watertight height-field grid of ``2 nx ny`` triangles sharing vertices (and edges)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    zs = z_amp * rng.random(xs.shape)
    v = np.stack([xs, ys, zs], -1).reshape(-1, 3).astype(np.float32)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f.astype(np.int32)


def mixed_mesh(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Huge, tiny and long thin diagonal triangles together (the case triangle splitting is for)."""
    rng = np.random.default_rng(seed)
    parts_v, parts_f = [], []
    off = 0

    def add(v):
        nonlocal off
        v = np.asarray(v, np.float32).reshape(-1, 3)
        parts_v.append(v)
        parts_f.append(np.arange(off, off + len(v)).reshape(-1, 3))
        off += len(v)

    add([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, -50], [50, 0, 50], [-50, 0, 50]])  # ground
    add([[-40, 1, -40], [40, 30, 40], [40, 31, 40]])  # a long thin diagonal sliver
    c = rng.random((1500, 3)) * [20, 10, 20] - [10, -1, 10]
    add(c[:, None, :] + rng.standard_normal((1500, 3, 3)) * 0.2)  # many small ones
    for k in range(30):  # wires
        p = rng.random(3) * [80, 20, 80] - [40, 0, 40]
        q = rng.random(3) * [80, 20, 80] - [40, 0, 40]
        w = rng.standard_normal(3) * 0.02
        add([p, q, q + w])
    return np.concatenate(parts_v), np.concatenate(parts_f).astype(np.int32)


def rays_at(v: np.ndarray, n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``n`` rays: half from outside aimed at random vertices, half random in the bounding box."""
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
    ext = np.maximum(hi - lo, 1e-6)
    k = n // 2
    target = v[rng.integers(0, len(v), k)] + rng.standard_normal((k, 3)) * ext * 0.01
    origin = (lo + hi) / 2 + rng.standard_normal((k, 3)) * ext * 2
    o1, d1 = origin, target - origin
    o2 = lo + rng.random((n - k, 3)) * ext
    d2 = rng.standard_normal((n - k, 3))
    o = np.concatenate([o1, o2]).astype(np.float32)
    d = np.concatenate([d1, d2]).astype(np.float32)
    return o, d


@pytest.fixture(scope="session")
def soup():
    return triangle_soup(2000, seed=3)


@pytest.fixture(scope="session")
def grid():
    return grid_mesh(24, 24)


@pytest.fixture(scope="session")
def mixed():
    return mixed_mesh()
