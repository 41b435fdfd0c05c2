"""Every builder on real scenes from ../shared/scenes (skipped when the folder is absent):
structural invariants, and hits on camera and random rays exactly those of the triangle test on
every triangle (widths 2, 4 and 8), and right by the independent float64 reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import scene_path
from reference import RefHits, brute_force_closest, check_float64

import bonsai_bvh
from bonsai_bvh.rays import frame_scene, random_rays

DATA = Path(__file__).resolve().parent / "data"
SCENES = ["bathroom_corner", "bunny.obj.gz", "sibenik.ply.gz", "conference.ply.gz", "crytek_sponza.ply.gz"]
"""``bathroom_corner`` ships with the tests (tests/data, CC0): a real mesh even without ../shared."""
METHODS = bonsai_bvh.methods()


@pytest.fixture(scope="module", params=SCENES)
def scene(request):
    path = DATA / "bathroom_corner.ply.gz" if request.param == "bathroom_corner" else scene_path(request.param)
    mesh = bonsai_bvh.load_mesh(path)
    lo, hi = mesh.bounds()
    cam = frame_scene(lo, hi, 96, 96)
    o, d = cam.rays()
    pick = np.random.default_rng(0).choice(len(o), 40, replace=False)
    ro, rd = random_rays(lo, hi, 40, np.random.default_rng(1))
    o = np.concatenate([o[pick], ro])
    d = np.concatenate([d[pick], rd])
    ref = brute_force_closest(mesh.vertices, mesh.faces, o, d)
    # the float64 check of the oracle itself, once per scene (it is the slow part)
    check_float64(mesh.vertices, mesh.faces, o, d, hits=RefHits(*ref), occluded=ref[1] >= 0)
    return mesh, o, d, ref


@pytest.mark.parametrize("method", METHODS)
def test_real_scene(method, scene):
    mesh, o, d, ref = scene
    bvh = bonsai_bvh.build(mesh, method=method)
    assert bvh.check() == []
    assert (ref[1] >= 0).sum() > 20
    for width in (2, 4, 8):
        hits = bvh.intersect(o, d, width=width)
        for got, want in zip((hits.t, hits.face, hits.u, hits.v), ref):
            np.testing.assert_array_equal(got, want, err_msg=f"width {width}")
        np.testing.assert_array_equal(bvh.occluded(o, d, width=width), ref[1] >= 0)
