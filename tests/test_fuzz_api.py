"""Short run of the api fuzzer (``tests/fuzz/api.py``: hostile arrays, options and rays through
``build``, the queries and both tracers) and the cases it found, kept as reproducers. The long
run: ``python -m tests.fuzz api --cases 20000``."""

from __future__ import annotations

import numpy as np
from fuzz import api, harness

import bonsai_bvh


def test_api_fuzzer_short_run():
    """150 cases: each raises ValueError / TypeError, or returns a sound tree and the hits of
    testing every triangle."""
    api.warm_up()
    report = harness.run("api", 150, seed=20251215)
    assert report["findings"] == [], harness.summary(report)
    assert report["outcomes"].get("ok", 0) > 30 and report["outcomes"].get("refused", 0) > 30


def test_denormal_coordinates_do_not_chain():
    """Found by the api fuzzer (seed 0, case 72): triangles with coordinates near 1e-42 made the bin
    scale overflow to inf, every centroid but the lowest fell in the last bin, and binned built a
    chain (depth 42 for 46 triangles)."""
    rng = np.random.default_rng(3)
    v = ((rng.random((300, 3)) * 4)[:, None, :] + rng.standard_normal((300, 3, 3)) * 0.3).reshape(-1, 3)
    v = (v * 1e-42).astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    for method in ("binned", "binned_pre"):
        bvh = bonsai_bvh.build(v, f, method=method)
        assert bvh.depth <= 2 * np.log2(len(f)) + 2, (method, bvh.depth)
        assert bvh.check() == []


def test_underflowing_areas_do_not_chain():
    """Found by the api fuzzer's long run (seed 8, cases 17121 and 22233): at coordinates near 1e-30
    the boxes' half areas underflow float32 to 0, every bin boundary costs 0, and the first one won,
    peeling a few references off per level (binned_pre: depth 38 for 112 references; binned and
    sbvh 24 for 100). Equal costs now go to the most balanced boundary, in the scalar and the
    vector bin sweeps alike."""
    rng = np.random.default_rng(0)
    # 100 faces as the fuzzer found them, and 3000: with Embree's 4 + n / 20 bins on small nodes
    # the first boundary peels a fifth to a tenth off per level, which 100 faces do not show
    for n_faces in (100, 3000):
        v = (rng.random((3 * n_faces, 3)) * 1e-30).astype(np.float32)
        f = rng.integers(0, 3 * n_faces, (n_faces, 3)).astype(np.int32)
        for method in bonsai_bvh.methods():
            bvh = bonsai_bvh.build(v, f, method=method)
            assert bvh.depth <= 2 * np.log2(bvh.n_references) + 2, (method, n_faces, bvh.depth)
            assert bvh.check() == []
