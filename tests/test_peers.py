"""The benchmark peers (embreex, Open3D, Mitsuba 3) against our tracer on a small height field.

Every test of a peer skips, with the peer's own reason, when its package is not installed or not
usable here. The hits must agree with ``bonsai_bvh`` (same face for >= 99 % of rays, the same
``t`` where both hit the same face), for unit and non-unit directions, with 1 and 2 threads.
"""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from conftest import grid_mesh, rays_at

import bonsai_bvh
from bonsai_bvh.bench import peers
from bonsai_bvh.bench.peers import PEERS, available_peers

V, F = grid_mesh(20, 20)  # 800 triangles in the unit square, heights in [0, 0.3]
O, D = rays_at(V, 2000, seed=5)
RTOL, ATOL = 1e-4, 1e-6  # the scene is unit sized: ATOL only matters for rays starting on a face


@pytest.fixture(scope="module")
def ref():
    bvh = bonsai_bvh.build(V, F)
    return bvh, bvh.intersect(O, D)


@pytest.fixture(scope="module", params=list(PEERS))
def peer(request):
    cls = PEERS[request.param]
    ok, why = cls.available()
    if not ok:
        pytest.skip(f"peer {request.param} unavailable: {why}")
    p = cls()
    seconds = p.build(V, F)
    assert isinstance(seconds, float) and 0 <= seconds < 60
    return p


def assert_hits_match(t, face, ref_t, ref_face):
    n = len(ref_t)
    assert t.shape == (n,) and face.shape == (n,)
    assert t.dtype == np.float32 and face.dtype == np.int32
    assert np.array_equal(face < 0, np.isinf(t)), "a miss must be face -1 with t = inf"
    assert np.all(t[face >= 0] >= 0)
    same = face == ref_face
    assert same.mean() >= 0.99, f"only {same.mean():.4f} of the rays hit the same face"
    both = same & (face >= 0)
    assert both.sum() > n // 4  # the test means something: plenty of hits
    np.testing.assert_allclose(t[both], ref_t[both], rtol=RTOL, atol=ATOL)
    # where both hit (a different face included: grazing a shared edge), t agrees for >= 99 %
    hit2 = (face >= 0) & (ref_face >= 0)
    close = np.abs(t[hit2] - ref_t[hit2]) <= ATOL + RTOL * ref_t[hit2]
    assert close.mean() >= 0.99


def test_available_peers_lists_every_peer():
    av = available_peers()
    assert set(av) == set(PEERS) >= {"embree", "open3d", "mitsuba"}
    for name, (ok, why) in av.items():
        assert isinstance(ok, bool) and isinstance(why, str)
        assert ok or why, f"{name}: unavailable without a reason"


def test_intersect_matches_bonsai(peer, ref):
    _, hits = ref
    t, face = peer.intersect(O, D)
    assert_hits_match(t, face, hits.t, hits.face)


def test_non_unit_directions(peer, ref):
    bvh, hits = ref
    s = np.random.default_rng(2).uniform(0.05, 20.0, len(D)).astype(np.float32)
    d2 = D * s[:, None]
    t2, face2 = peer.intersect(O, d2)
    h2 = bvh.intersect(O, d2)
    assert_hits_match(t2, face2, h2.t, h2.face)
    # t is in units of |d|: scaling d by s divides t by s
    t1, face1 = peer.intersect(O, D)
    both = (face1 >= 0) & (face1 == face2)
    assert both.mean() > 0.25
    np.testing.assert_allclose(t2[both] * s[both], t1[both], rtol=RTOL, atol=ATOL)
    # and so does the occlusion interval
    tm = np.float32(0.5)
    assert (peer.occluded(O, d2, tm / s) == peer.occluded(O, D, tm)).mean() >= 0.99


def test_threads_give_the_same_answer(peer):
    t1, f1 = peer.intersect(O, D, threads=1)
    t2, f2 = peer.intersect(O, D, threads=2)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(t1, t2)
    tm = np.random.default_rng(4).uniform(0, 2, len(O)).astype(np.float32)
    np.testing.assert_array_equal(peer.occluded(O, D, tm, threads=1), peer.occluded(O, D, tm, threads=2))


@pytest.mark.parametrize("kind", ["scalar", "per_ray", "inf"])
def test_occluded_matches_bonsai(peer, ref, kind):
    bvh, hits = ref
    rng = np.random.default_rng(3)
    tm = {"scalar": np.float32(0.8), "inf": np.float32(np.inf),
          "per_ray": rng.uniform(0, 2.5, len(O)).astype(np.float32)}[kind]
    tm_before = np.array(tm, copy=True)
    occ = peer.occluded(O, D, tm)
    assert occ.shape == (len(O),) and occ.dtype == bool
    np.testing.assert_array_equal(tm, tm_before)  # the caller's t_max is left alone
    want = bvh.occluded(O, D, t_max=tm)
    assert 0.1 < want.mean() < 1.0
    assert (occ == want).mean() >= 0.99, f"occluded agrees for only {(occ == want).mean():.4f}"
    for threads in (1, 2):  # the occlusion interval is that of the closest hit
        t, face = peer.intersect(O, D, threads=threads)
        assert (peer.occluded(O, D, tm, threads=threads) == ((face >= 0) & (t <= tm))).mean() >= 0.99


def test_occluded_odd_t_max(peer, ref):
    bvh, hits = ref
    n = len(O)
    outside = slice(0, n // 2)  # rays from outside the box: no hit at t = 0
    o, d = O[outside], D[outside]
    assert not peer.occluded(o, d, np.float32(-1.0)).any()
    assert not peer.occluded(o, d, np.float32(0.0)).any()
    assert not peer.occluded(o, d, np.full(len(o), np.nan, np.float32)).any()
    # a mix: negative and NaN are never occluded, the rest is as bonsai says
    k = np.arange(len(o)) % 5
    tm = np.select([k == 0, k == 1, k == 2, k == 3], [-1.0, np.nan, np.inf, 0.0], 1.5).astype(np.float32)
    occ = peer.occluded(o, d, tm)
    assert not occ[k <= 1].any()
    want = bvh.occluded(o, d, t_max=np.where(k <= 1, 0, tm).astype(np.float32)) & (k > 1)
    assert (occ == want).mean() >= 0.99
    assert occ[k == 2].any() and occ[k == 4].any()


def test_empty_ray_batch(peer):
    e = np.zeros((0, 3), np.float32)
    t, face = peer.intersect(e, e)
    assert t.shape == (0,) and face.shape == (0,) and t.dtype == np.float32 and face.dtype == np.int32
    assert peer.occluded(e, e, 1.0).shape == (0,)


# ---------------------------------------------------------------------------- availability checks
class _Broken(types.ModuleType):
    """A module whose every attribute raises, like a binary that imports but cannot load a library."""

    def __getattr__(self, name):
        raise OSError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")


@pytest.mark.parametrize("name,modules", [("embree", ["embreex", "embreex.mesh_construction", "embreex.rtcore_scene"]),
                                          ("open3d", ["open3d"]), ("mitsuba", ["mitsuba"])])
def test_available_reports_a_missing_package(monkeypatch, name, modules):
    for m in modules:
        monkeypatch.setitem(sys.modules, m, None)  # import raises ImportError
    ok, why = PEERS[name].available()
    assert ok is False and why


def test_available_reports_a_broken_binary(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", _Broken("open3d"))
    ok, why = peers.Open3D.available()
    assert ok is False and "libusb" in why


def test_available_reports_a_missing_llvm(monkeypatch):
    fake_dr = types.ModuleType("drjit")
    fake_dr.JitBackend = types.SimpleNamespace(LLVM="llvm")
    fake_dr.has_backend = lambda backend: False
    fake_mi = types.ModuleType("mitsuba")
    fake_mi.__version__ = "0"
    fake_mi.variants = lambda: ["scalar_rgb", "llvm_ad_rgb"]
    monkeypatch.setitem(sys.modules, "drjit", fake_dr)
    monkeypatch.setitem(sys.modules, "mitsuba", fake_mi)
    ok, why = peers.Mitsuba.available()
    assert ok is False and "LLVM" in why

    def set_variant(v):
        raise ImportError("libLLVM.so: cannot open shared object file")

    fake_dr.has_backend = lambda backend: True
    fake_mi.variant = lambda: None
    fake_mi.set_variant = set_variant
    ok, why = peers.Mitsuba.available()
    assert ok is False and "libLLVM" in why


# ------------------------------------------------------------------------ embreex's own conventions
def test_embreex_run_conventions():
    """What EmbreeX relies on, checked on the installed embreex (4.4.0.post1 when written)."""
    ok, why = peers.EmbreeX.available()
    if not ok:
        pytest.skip(f"peer embree unavailable: {why}")
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    tri = np.array([[0, 0, 5], [1, 0, 5], [0, 1, 5]], np.float32)
    sc = EmbreeScene()
    TriangleMesh(sc, tri, np.array([[0, 1, 2]], np.int32))
    o = np.array([[0.2, 0.2, 0]] * 4 + [[5, 5, 0]], np.float32)
    d = np.array([[0, 0, 1], [0, 0, 2], [0, 0, 2], [0, 0, 2], [0, 0, 1]], np.float32)
    r = sc.run(o, d, output=1)
    np.testing.assert_allclose(r["tfar"][:4], [5, 2.5, 2.5, 2.5], rtol=1e-6)  # units of |d|
    assert list(r["primID"]) == [0, 0, 0, 0, -1]
    # OCCLUDED: 0 = occluded, -1 = free; the interval is [0, dists] in units of |d|, ends included
    dists = np.array([5.0, 2.6, 2.5, 2.4, 10.0], np.float32)
    occ = sc.run(o, d, dists=dists.copy(), query="OCCLUDED")
    assert occ.dtype == np.int32 and list(occ) == [0, 0, 0, -1, -1]
    # the pitfall EmbreeX masks: a negative tfar comes back as occluded
    assert list(sc.run(o[:1], d[:1], dists=np.float32([-1.0]), query="OCCLUDED")) == [0]
    assert list(peers_occluded_negative(sc, o[:1], d[:1])) == [False]
    # output=1 writes the hit distances back into the dists array it was given
    dd = np.full(5, 7.0, np.float32)
    sc.run(o, d, dists=dd, output=1)
    np.testing.assert_allclose(dd, [5, 2.5, 2.5, 2.5, 7], rtol=1e-6)


def peers_occluded_negative(scene, o, d):
    p = peers.EmbreeX()
    p.scene = scene
    return p.occluded(o, d, -1.0)
