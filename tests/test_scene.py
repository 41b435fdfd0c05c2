"""bonsai_bvh.Scene: instances with rotations, scales and reflections against float64 brute force
over the meshes transformed into the world."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rays_at
from test_queries_reference import all_hits_f64, box_mesh, icosphere, tetrahedron

import bonsai_bvh


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _m(lin, t):
    m = np.eye(4)
    m[:3, :3] = lin
    m[:3, 3] = t
    return m


def _instances():
    sphere, box, tet = icosphere(2), box_mesh(2), tetrahedron()
    mats = [
        _m(np.eye(3), [0, 0, 0]),
        _m(_rot([1, 2, 3], 0.7) * 1.5, [3, 0, 0]),                       # rotation and uniform scale
        _m(np.diag([2.0, 0.5, 1.0]) @ _rot([0, 0, 1], 0.3), [0, 3, 0]),  # non-uniform scale
        _m(np.diag([-1.0, 1.0, 1.0]), [0, 0, 3]),                        # reflection
        _m(_rot([1, 0, 0], 2.0) @ np.diag([1, -3, 0.25]), [-3, 1, 2]),   # reflection with scales
    ]
    meshes = [sphere, box, sphere, tet, box]
    return meshes, mats


def _world(meshes, mats):
    out = []
    for (v, f), m in zip(meshes, mats):
        w = v.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        out.append((w, f))
    return out


def test_closest_hits_match_float64_brute_force_over_the_world_meshes():
    meshes, mats = _instances()
    scene = bonsai_bvh.Scene(list(zip(meshes, mats)))
    world = _world(meshes, mats)
    allv = np.concatenate([w for w, _ in world])
    o, d = rays_at(allv.astype(np.float32), 600, seed=1)
    hits = scene.intersect(o, d)
    assert hits.instance.dtype == np.int32 and len(hits) == len(o)
    checked = 0
    for i in range(len(o)):
        best = (np.inf, -1, -1, 1.0)
        for k, (w, f) in enumerate(world):
            t, face, margin = all_hits_f64(w.astype(np.float64), f, o[i], d[i])
            if len(t) and t[0] < best[0]:
                best = (t[0], k, face[0], margin[0])
        t_ref, k_ref, f_ref, m_ref = best
        if k_ref >= 0 and abs(m_ref) < 1e-4:
            continue  # within rounding of an edge: either face is right
        assert hits.instance[i] == k_ref, i
        if k_ref >= 0:
            assert hits.face[i] == f_ref
            np.testing.assert_allclose(hits.t[i], t_ref, rtol=1e-5, atol=1e-6)
        checked += 1
    assert checked > 500 and (hits.instance >= 0).sum() > 150
    np.testing.assert_array_equal(scene.occluded(o, d), hits.hit)
    np.testing.assert_array_equal(scene.occluded(o, d, t_max=hits.t * 0.999), np.zeros(len(o), bool))


def test_points_and_normals_in_the_world():
    meshes, mats = _instances()
    scene = bonsai_bvh.Scene(list(zip(meshes, mats)))
    world = _world(meshes, mats)
    allv = np.concatenate([w for w, _ in world])
    o, d = rays_at(allv.astype(np.float32), 400, seed=2)
    hits = scene.intersect(o, d)
    p = hits.points(scene)
    n = hits.normals(scene)
    h = hits.hit
    assert np.isnan(p[~h]).all() and np.isnan(n[~h]).all()
    np.testing.assert_allclose(p[h], o[h] + hits.t[h, None] * d[h], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(n[h], axis=1), 1, rtol=1e-6)
    for i in np.flatnonzero(h):
        w, f = world[hits.instance[i]]
        tri = w[f[hits.face[i]]]
        e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
        assert abs(n[i] @ e1) < 1e-4 * np.linalg.norm(e1) and abs(n[i] @ e2) < 1e-4 * np.linalg.norm(e2)
        # outward stays outward, reflections included: away from the instance's centre
        c = w.mean(0)
        assert n[i] @ (p[i] - c) > 0


def test_one_bvh_per_mesh_and_bvhs_as_instances():
    v, f = icosphere(1)
    b = bonsai_bvh.build(v, f, method="sweep")
    mats = [_m(np.eye(3), [3 * k, 0, 0]) for k in range(6)]
    scene = bonsai_bvh.Scene([(b, m) for m in mats] + [((v, f), _m(np.eye(3), [0, 5, 0]))])
    assert len(scene.bvhs) == 2 and scene.bvhs[0] is b and scene.n_instances == 7
    o = np.array([[3 * k, 0, -5] for k in range(6)] + [[0, 5, -5]], np.float32)
    hits = scene.intersect(o, [0, 0, 1])
    np.testing.assert_array_equal(hits.instance, np.arange(7))
    ref = b.intersect(np.array([[0, 0, -5]], np.float32), [0, 0, 1])
    assert (hits.t == ref.t[0]).all()
    # a bare mesh is an instance at the identity
    s2 = bonsai_bvh.Scene([bonsai_bvh.Mesh(v, f)])
    np.testing.assert_array_equal(s2.intersect(o[:1], [0, 0, 1]).t, ref.t)


def test_ties_go_to_the_smallest_instance():
    v, f = box_mesh(1)
    scene = bonsai_bvh.Scene([((v, f), np.eye(4)), ((v, f), np.eye(4))])
    hits = scene.intersect([[0.3, 0.4, -1]], [0, 0, 1])
    assert hits.instance[0] == 0


def test_bad_matrices_and_instances():
    v, f = tetrahedron()
    with pytest.raises(ValueError, match="affine"):
        bonsai_bvh.Scene([((v, f), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])])
    with pytest.raises(ValueError, match="singular"):
        bonsai_bvh.Scene([((v, f), np.diag([1.0, 0.0, 1.0, 1.0]))])
    with pytest.raises(ValueError, match="4x4"):
        bonsai_bvh.Scene([((v, f), np.eye(3))])
    with pytest.raises(ValueError, match="finite"):
        bonsai_bvh.Scene([((v, f), np.full((4, 4), np.nan))])
    with pytest.raises(ValueError, match="empty"):
        bonsai_bvh.Scene([])
    with pytest.raises(TypeError, match="mesh"):
        bonsai_bvh.Scene([("bunny.obj", np.eye(4))])
    scene = bonsai_bvh.Scene([((v, f), np.eye(4))])
    with pytest.raises(ValueError, match="directions"):
        scene.intersect([[0, 0, 0]], [[0, 0, 0]])
