"""Every builder on real scenes from ../shared/scenes (skipped when the folder is absent):
structural invariants, and hits against brute force on camera and random rays."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import scene_path
from reference import assert_hits_match, brute_force_closest

import bonsai_bvh
from bonsai_bvh.rays import frame_scene, random_rays

SCENES = ["bunny.obj.gz", "sibenik.ply.gz", "conference.ply.gz", "crytek_sponza.ply.gz"]
METHODS = bonsai_bvh.methods()


@pytest.fixture(scope="module", params=SCENES)
def scene(request):
    mesh = bonsai_bvh.load_mesh(scene_path(request.param))
    lo, hi = mesh.bounds()
    cam = frame_scene(lo, hi, 96, 96)
    o, d = cam.rays()
    pick = np.random.default_rng(0).choice(len(o), 40, replace=False)
    ro, rd = random_rays(lo, hi, 40, np.random.default_rng(1))
    o = np.concatenate([o[pick], ro])
    d = np.concatenate([d[pick], rd])
    return mesh, o, d, brute_force_closest(mesh.vertices, mesh.faces, o, d)


@pytest.mark.parametrize("method", METHODS)
def test_real_scene(method, scene):
    mesh, o, d, ref = scene
    bvh = bonsai_bvh.build(mesh, method=method)
    assert bvh.check() == []
    assert (ref[1] >= 0).sum() > 20
    hits = bvh.intersect(o, d)
    # real scenes hold coplanar duplicates (conference): near-ties may pick another face at the same t
    assert_hits_match(hits, ref, mesh.vertices, mesh.faces, o, d, exact=False)
    assert (hits.face == ref[1]).mean() >= 0.97
    np.testing.assert_array_equal(bvh.occluded(o, d), ref[1] >= 0)
