"""The benchmark's camera search (``views.py``): inside a room it finds an eye inside the room
that sees walls everywhere; inside a closed object, or around an open one, it finds none."""

from __future__ import annotations

import numpy as np
import pytest

import bonsai_bvh
from bonsai_bvh.bench import suite
from bonsai_bvh.views import fibonacci_directions, inside_view


def box(lo, hi, inward: bool):
    """12 triangles of the box ``[lo, hi]``, normals pointing in or out."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]  # outward
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    f = np.array(f)
    if inward:
        f = f[:, ::-1]
    return v, f


def room():
    """A 10 x 4 x 6 room (inward walls) with a table-like block inside (outward faces)."""
    rv, rf = box((0, 0, 0), (10, 4, 6), inward=True)
    bv, bf = box((6, 0, 2), (8, 1, 4), inward=False)
    return np.vstack([rv, bv]), np.vstack([rf, bf + len(rv)])


def test_outward_box_normals_point_out():
    v, f = box((0, 0, 0), (1, 1, 1), inward=False)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(((tri.mean(axis=1) - 0.5) * n).sum(axis=1) > 0)


def test_fibonacci_directions_are_unit_and_spread():
    d = fibonacci_directions(256)
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert abs(d.mean(axis=0)).max() < 0.02  # no hemisphere favoured


def test_inside_view_finds_the_room():
    v, f = room()
    bvh = bonsai_bvh.build(v, f)
    found = inside_view(bvh, v.min(0), v.max(0), 32, 32)
    assert found is not None
    cam, info = found
    eye = np.array(cam.eye)
    assert np.all(eye > v.min(0)) and np.all(eye < v.max(0))
    assert not (np.all(eye > [6, 0, 2]) and np.all(eye < [8, 1, 4]))  # not inside the block
    o, d = cam.rays()
    assert np.all(bvh.intersect(o, d).face >= 0)  # a closed room: every primary ray hits
    assert abs(np.dot(info["direction"], [0, 1, 0])) < 1e-9  # looks horizontally
    again = inside_view(bvh, v.min(0), v.max(0), 32, 32)[0]
    assert again == cam  # deterministic


def test_no_inside_view_in_a_closed_object():
    v, f = box((0, 0, 0), (3, 2, 1), inward=False)
    bvh = bonsai_bvh.build(v, f)
    assert inside_view(bvh, v.min(0), v.max(0), 16, 16) is None  # sees the backs of its faces


def test_make_rays_views():
    v, f = room()
    mesh = bonsai_bvh.Mesh(v.astype(np.float32), f.astype(np.int32))
    auto = suite.make_rays(mesh, 24, 0.1)
    assert auto["view"]["kind"] == "inside"
    assert np.all(bonsai_bvh.build(mesh).intersect(*auto["primary"][:2]).face >= 0)
    out = suite.make_rays(mesh, 24, 0.1, view="outside")
    assert out["view"]["kind"] == "outside"
    assert not np.allclose(out["view"]["eye"], auto["view"]["eye"])
    ov, of = box((0, 0, 0), (3, 2, 1), inward=False)
    obj = bonsai_bvh.Mesh(ov.astype(np.float32), of.astype(np.int32))
    assert suite.make_rays(obj, 24, 0.1)["view"]["kind"] == "outside"
    with pytest.raises(ValueError, match="no viewpoint inside a room"):
        suite.make_rays(obj, 24, 0.1, view="inside")
    with pytest.raises(ValueError, match="view must be one of"):
        suite.make_rays(obj, 24, 0.1, view="top")
