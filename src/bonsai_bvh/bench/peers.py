"""The peers a Python user would pick instead of bonsai-bvh, behind one small interface.

Each peer is a class with ``available()`` (is its package importable and usable; never raises),
``build(V, F)`` (returns the seconds of the build proper), ``intersect(O, D, threads) -> (t, face)``
and ``occluded(O, D, t_max, threads) -> hit`` on the same float32 rays our tracer gets. ``t`` is
float32 with ``inf`` for a miss, ``face`` int32 with ``-1`` for a miss, and ``t`` is always in units
of the direction's length (directions need not be unit length; all three libraries below keep the
direction as given, which the tests check). ``occluded`` reports any hit with ``0 <= t <= t_max``
(``t_max`` a scalar or one value per ray; a negative or NaN ``t_max`` gives ``False``).

How they are called and where their timings mislead is in ``shared/reference/peers.md``:

* ``embree`` (embreex, Embree 4 at its default medium quality): ``TriangleMesh`` copies the mesh
  element by element before the build, and the build is lazy (it runs inside the first query),
  so the build is timed as the first one-ray query after the copy (the commit; the commit uses
  TBB on all cores). It traces on one thread but releases the GIL; ``threads > 1`` runs that many
  Python threads over chunks.
* ``open3d`` (Open3D ``t.geometry.RaycastingScene``, Embree 4 medium quality, robust flag):
  ``add_triangles`` copies the arrays into Embree buffers, the commit is lazy, so the build is
  timed as the first one-ray ``cast_rays`` after the copy (built on all cores: the scene's
  ``nthreads=0``). Tracing is a TBB ``parallel_for`` over batches of ``rtcIntersect1M``; its
  ``nthreads`` argument is our ``threads``.
* ``mitsuba`` (Mitsuba 3, variant ``llvm_ad_rgb``): ``Scene`` construction commits the Embree
  scene eagerly at ``RTC_BUILD_QUALITY_HIGH`` (spatial splits), on the Dr.Jit thread pool, so the
  build is timed as ``mi.load_dict`` on a mesh whose buffers were filled (and evaluated) before
  the clock starts. It traces Embree packets from JIT-compiled LLVM kernels on the Dr.Jit thread
  pool; ``threads`` is ``dr.set_thread_count`` for the call, restored afterwards. The first query
  of each kind JIT-compiles a kernel (cached in ``DRJIT_CACHE_DIR``, which we point at
  ``<tempdir>/peers-cache/drjit`` unless it is set). ``mi.set_variant`` is process-wide. Mitsuba's
  Embree scene is not robust by default (``RTC_SCENE_FLAG_NONE``): a few rays leak through shared
  edges; ``Mitsuba(robust=True)`` turns robust intersections on, at the price of the spatial splits.
"""

from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np


def _rays(origins, directions):
    o = np.ascontiguousarray(origins, np.float32).reshape(-1, 3)
    d = np.ascontiguousarray(directions, np.float32).reshape(-1, 3)
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} differ in shape")
    return o, d


def _t_max(t_max, n):
    """``(n,)`` float32 copy of ``t_max`` (never a view of the caller's array) and the mask of the
    rays that can have a hit at all (``t_max >= 0``, which is False for NaN)."""
    tm = np.array(np.broadcast_to(np.asarray(t_max, np.float32), (n,)), np.float32)
    return tm, tm >= 0


def _chunks(n, threads, per_thread=8):
    """Contiguous ``slice`` chunks of ``range(n)`` for ``threads`` Python threads."""
    k = max(1, min(n, threads * per_thread))
    bounds = np.linspace(0, n, k + 1).astype(np.int64)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


class Peer:
    name = "peer"
    description = ""

    @classmethod
    def available(cls) -> tuple[bool, str]:
        raise NotImplementedError

    def build(self, vertices, faces) -> float:
        raise NotImplementedError

    def intersect(self, origins, directions, threads: int = 1):
        raise NotImplementedError

    def occluded(self, origins, directions, t_max, threads: int = 1):
        raise NotImplementedError


class EmbreeX(Peer):
    """Embree 4 (medium quality, binned SAH, BVH8) through the ``embreex`` package.

    Conventions checked on embreex 4.4.0.post1 (``tests/test_peers.py``): ``run(..., output=1)``
    returns ``tfar`` in units of ``|d|`` and ``primID = -1`` on a miss, and writes ``tfar`` back
    into a ``dists`` array passed to it; ``run(..., query='OCCLUDED')`` returns int32 ``0`` for an
    occluded ray and ``-1`` for a free one, and tests ``tnear = 0 <= t <= dists``. It decides
    "occluded" from ``tfar < 0`` after ``rtcOccluded1``, so a negative ``dists`` (an invalid ray
    that Embree leaves untouched) comes back as *occluded*; we mask those rays out ourselves.
    ``run`` also needs *writable* float32 buffers: a read-only ``dists`` (e.g. a
    ``np.broadcast_to`` view of a per-ray float32 ``t_max``) raises "buffer source array is
    read-only", so ``occluded`` always passes its own copy.
    """

    name = "embree"
    description = "Embree 4 medium quality (embreex)"

    @classmethod
    def available(cls):
        try:
            import embreex  # noqa: F401
            from embreex.mesh_construction import TriangleMesh  # noqa: F401
            from embreex.rtcore_scene import EmbreeScene  # noqa: F401

            return True, ""
        except Exception as exc:  # ImportError, or a broken binary
            return False, f"embreex not importable ({exc}); pip install embreex"

    def build(self, vertices, faces) -> float:
        from embreex.mesh_construction import TriangleMesh
        from embreex.rtcore_scene import EmbreeScene

        self.scene = EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.int32))
        o = np.zeros((1, 3), np.float32)
        d = np.array([[0, 0, 1]], np.float32)
        t0 = time.perf_counter()
        self.scene.run(o, d, output=1)  # the lazy commit: the BVH build
        return time.perf_counter() - t0

    def _run(self, o, d):
        r = self.scene.run(o, d, output=1)
        face = r["primID"].astype(np.int32)
        t = np.where(face >= 0, r["tfar"], np.inf).astype(np.float32)
        return t, face

    def _occluded(self, o, d, tm, ok):
        r = self.scene.run(o, d, dists=tm, query="OCCLUDED")  # tm is our own copy
        return (np.asarray(r) != -1) & ok

    def _parallel(self, fn, threads, n, *arrays):
        if threads <= 1 or n < 2:
            return [fn(*arrays)]
        with ThreadPoolExecutor(threads) as ex:
            return list(ex.map(lambda s: fn(*(a[s] for a in arrays)), _chunks(n, threads)))

    def intersect(self, origins, directions, threads: int = 1):
        o, d = _rays(origins, directions)
        if len(o) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)
        parts = self._parallel(self._run, threads, len(o), o, d)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def occluded(self, origins, directions, t_max, threads: int = 1):
        o, d = _rays(origins, directions)
        tm, ok = _t_max(t_max, len(o))
        if len(o) == 0:
            return np.zeros(0, bool)
        return np.concatenate(self._parallel(self._occluded, threads, len(o), o, d, tm, ok))


class Open3D(Peer):
    """Embree 4 (medium quality, robust) through Open3D's ``t.geometry.RaycastingScene``.

    ``cast_rays`` takes one float32 ``(n, 6)`` tensor ``[o, d]``; ``t_hit`` is in units of
    ``|d|`` (inf for a miss) and ``primitive_ids`` is uint32 with ``2**32 - 1`` for a miss.
    ``test_occlusions`` takes one scalar ``tfar``; for a per-ray ``t_max`` the directions are
    scaled by ``t_max`` and traced with ``tfar = 1`` (``t`` in ``[0, t_max]`` is ``s`` in
    ``[0, 1]``), and rays with an infinite (or > 1e30) ``t_max`` are traced with ``tfar = inf``.
    """

    name = "open3d"
    description = "Embree 4 medium quality (Open3D RaycastingScene)"

    @classmethod
    def available(cls):
        try:
            import open3d as o3d

            o3d.t.geometry.RaycastingScene  # noqa: B018
            return True, ""
        except Exception as exc:  # ImportError (e.g. libusb-1.0.so.0 missing), or a broken binary
            return False, (f"open3d not importable ({type(exc).__name__}: {exc}); pip install open3d "
                           "(it needs the system libusb-1.0-0)")

    def build(self, vertices, faces) -> float:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=0)  # build threads: all cores
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
        ray = o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32))
        t0 = time.perf_counter()
        self.scene.cast_rays(ray, nthreads=0)  # the lazy commit: the BVH build
        return time.perf_counter() - t0

    def _tensor(self, o, d):
        return self._o3d.core.Tensor(np.ascontiguousarray(np.hstack([o, d]), np.float32))

    def intersect(self, origins, directions, threads: int = 1):
        o, d = _rays(origins, directions)
        if len(o) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)
        ans = self.scene.cast_rays(self._tensor(o, d), nthreads=max(1, int(threads)))
        t = ans["t_hit"].numpy().astype(np.float32, copy=False)
        hit = np.isfinite(t)
        face = np.where(hit, ans["primitive_ids"].numpy().astype(np.int64), -1).astype(np.int32)
        return np.where(hit, t, np.float32(np.inf)).astype(np.float32), face

    def _test(self, o, d, tfar, threads):
        if len(o) == 0:
            return np.zeros(0, bool)
        r = self.scene.test_occlusions(self._tensor(o, d), tnear=0.0, tfar=float(tfar), nthreads=threads)
        return r.numpy().astype(bool)

    def occluded(self, origins, directions, t_max, threads: int = 1):
        o, d = _rays(origins, directions)
        tm, ok = _t_max(t_max, len(o))
        threads = max(1, int(threads))
        out = np.zeros(len(o), bool)
        if len(o) == 0 or not ok.any():
            return out
        if ok.all() and np.all(tm == tm[0]):  # one scalar interval: the library's own tfar
            return self._test(o, d, tm[0], threads)
        inf = ok & (tm > 1e30)  # inf, or so large that scaling d by it would overflow float32
        zero = ok & (tm == 0)
        fin = ok & ~inf & ~zero
        out[inf] = self._test(o[inf], d[inf], np.inf, threads)
        out[zero] = self._test(o[zero], d[zero], 0.0, threads)
        out[fin] = self._test(o[fin], d[fin] * tm[fin, None], 1.0, threads)
        return out


def _drjit_cache_dir():
    # Dr.Jit reads DRJIT_CACHE_DIR when it is first imported; keep its kernel cache out of $HOME
    # and out of the repository
    os.environ.setdefault("DRJIT_CACHE_DIR", os.path.join(tempfile.gettempdir(), "peers-cache", "drjit"))


class Mitsuba(Peer):
    """Embree 3 at HIGH quality (spatial splits) through Mitsuba 3's ``llvm_ad_rgb`` variant.

    ``Ray3f`` keeps the direction as given (no normalisation), so ``PreliminaryIntersection3f.t``
    is in units of ``|d|``; a miss has ``t = inf`` and an undefined ``prim_index``. ``ray_test``
    honours a per-ray ``maxt``. Mitsuba reports a hit from ``t != maxt``, so a NaN ``maxt`` would
    come back as a hit (masked out here). ``coherent`` is the Embree coherent-rays hint passed to
    ``ray_intersect_preliminary`` / ``ray_test`` (True suits primary rays).

    ``robust``: Mitsuba's scene property ``embree_use_robust_intersections`` (default False, as a
    Mitsuba user gets it: the scene flag is ``RTC_SCENE_FLAG_NONE``). Without it a few rays through
    shared edges and vertices pass between the triangles (3 of 2^20 primary rays on the bunny hit
    a face behind the right one); with it the hits are those of embreex and Open3D, but the build
    is no longer a spatial-split one as far as timings tell: on the bunny 16 instead of 62 ms, and
    on a sliver-heavy scene (100k small triangles + 666 long thin ones) the build drops from 355 to
    67 ms and single-thread tracing from 0.74 to 0.27 Mrays/s, near embreex's medium 0.19.
    """

    name = "mitsuba"
    description = "Embree 3 high quality, SBVH, packets from LLVM kernels (Mitsuba 3 llvm_ad_rgb)"
    variant = "llvm_ad_rgb"

    def __init__(self, coherent: bool = True, robust: bool = False):
        self.coherent = bool(coherent)
        self.robust = bool(robust)

    @classmethod
    def _modules(cls):
        _drjit_cache_dir()
        import drjit as dr
        import mitsuba as mi

        if mi.variant() != cls.variant:
            mi.set_variant(cls.variant)
        return dr, mi

    @classmethod
    def available(cls):
        try:
            _drjit_cache_dir()
            import drjit as dr
            import mitsuba as mi
        except Exception as exc:
            return False, f"mitsuba not importable ({type(exc).__name__}: {exc}); pip install mitsuba"
        try:
            if cls.variant not in mi.variants():
                return False, f"mitsuba {mi.__version__} has no {cls.variant} variant ({mi.variants()})"
            if not dr.has_backend(dr.JitBackend.LLVM):
                return False, "drjit's LLVM backend is unavailable (libLLVM not found; set DRJIT_LIBLLVM_PATH)"
            cls._modules()
            return True, ""
        except Exception as exc:  # e.g. a missing libLLVM surfacing at set_variant
            return False, f"mitsuba {cls.variant} unusable ({type(exc).__name__}: {exc})"

    def build(self, vertices, faces) -> float:
        dr, mi = self._modules()
        self._dr, self._mi = dr, mi
        v = np.ascontiguousarray(vertices, np.float32)
        f = np.ascontiguousarray(faces, np.uint32)
        mesh = mi.Mesh("mesh", vertex_count=len(v), face_count=len(f), has_vertex_normals=False)
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(v.ravel())
        p["faces"] = mi.UInt32(f.ravel())
        p.update()
        dr.eval(p["vertex_positions"], p["faces"])
        dr.sync_thread()
        t0 = time.perf_counter()
        scene = {"type": "scene", "shape": mesh}
        if self.robust:
            scene["embree_use_robust_intersections"] = True
        self.scene = mi.load_dict(scene)  # eager Embree commit (HIGH)
        dr.sync_thread()
        return time.perf_counter() - t0

    def _ray(self, o, d, t_max=None):
        mi = self._mi
        ot, dt = np.ascontiguousarray(o.T), np.ascontiguousarray(d.T)
        ray = mi.Ray3f(o=mi.Point3f(ot[0], ot[1], ot[2]), d=mi.Vector3f(dt[0], dt[1], dt[2]))
        if t_max is not None:
            ray.maxt = mi.Float(t_max)  # an array, never a literal: one kernel for all t_max
        return ray

    def _with_threads(self, threads, fn):
        dr = self._dr
        old = dr.thread_count()
        dr.set_thread_count(max(1, int(threads)))
        try:
            return fn()
        finally:
            dr.set_thread_count(old)

    def intersect(self, origins, directions, threads: int = 1):
        o, d = _rays(origins, directions)
        if len(o) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)

        def run():
            pi = self.scene.ray_intersect_preliminary(self._ray(o, d), coherent=self.coherent)
            self._dr.eval(pi.t, pi.prim_index)
            return np.array(pi.t, np.float32), np.array(pi.prim_index, np.int64)

        t, prim = self._with_threads(threads, run)
        hit = np.isfinite(t)
        return np.where(hit, t, np.float32(np.inf)).astype(np.float32), np.where(hit, prim, -1).astype(np.int32)

    def occluded(self, origins, directions, t_max, threads: int = 1):
        o, d = _rays(origins, directions)
        tm, ok = _t_max(t_max, len(o))
        if len(o) == 0:
            return np.zeros(0, bool)

        def run():
            return np.array(self.scene.ray_test(self._ray(o, d, np.where(ok, tm, -1.0).astype(np.float32)),
                                                coherent=self.coherent), bool)

        return self._with_threads(threads, run) & ok


PEERS = {"embree": EmbreeX, "open3d": Open3D, "mitsuba": Mitsuba}


def available_peers() -> dict[str, tuple[bool, str]]:
    """``{name: (available, reason)}`` for every peer in :data:`PEERS` (imports each package)."""
    return {name: cls.available() for name, cls in PEERS.items()}
