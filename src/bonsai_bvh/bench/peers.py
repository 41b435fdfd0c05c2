"""The peers a Python user would pick instead of bonsai-bvh, behind one small interface.

Each peer is a class with ``available()`` (is its package importable), ``build(V, F)`` (returns the
seconds of the build proper) and ``intersect(O, D) -> (t, face)`` on the same float32 rays our
tracer gets. How they are called and where their timings mislead is in
``shared/reference/peers.md``:

* ``embree`` (embreex, Embree 4 at its default medium quality): ``TriangleMesh`` copies the mesh
  element by element before the build, and the build is lazy (it runs inside the first query),
  so the build is timed as the first one-ray query after the copy (the commit). It traces on one
  thread but releases the GIL; ``threads > 1`` runs that many Python threads over chunks.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np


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


class EmbreeX(Peer):
    """Embree 4 (medium quality, binned SAH, BVH8) through the ``embreex`` package."""

    name = "embree"
    description = "Embree 4 medium quality (embreex)"

    @classmethod
    def available(cls):
        try:
            import embreex  # noqa: F401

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
        t = np.where(r["primID"] >= 0, r["tfar"], np.inf).astype(np.float32)
        return t, r["primID"].astype(np.int32)

    def intersect(self, origins, directions, threads: int = 1):
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        if threads <= 1:
            return self._run(o, d)
        chunks = np.array_split(np.arange(len(o)), threads * 8)
        with ThreadPoolExecutor(threads) as ex:
            parts = list(ex.map(lambda idx: self._run(o[idx], d[idx]), chunks))
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def occluded(self, origins, directions, t_max, threads: int = 1):
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        r = self.scene.run(o, d, dists=np.ascontiguousarray(np.broadcast_to(t_max, len(o)), np.float32),
                           query="OCCLUDED")
        return np.asarray(r) != -1


PEERS = {"embree": EmbreeX}
