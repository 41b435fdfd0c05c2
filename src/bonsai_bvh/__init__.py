"""bonsai-bvh: fast BVH construction and ray tracing over triangle meshes, in Python with Numba.

Builders: ``sweep`` and ``binned`` SAH, ``bonsai`` mini trees (Ganestam, Barringer, Doggett,
Akenine-Moller, JCGT 2015) and ``bonsais``, SAH guided spatial split partitioning (Ganestam &
Doggett, Eurographics 2016), with the splitting baselines the paper compares against.

>>> import bonsai_bvh
>>> mesh = bonsai_bvh.scenes.demo()
>>> bvh = bonsai_bvh.build(mesh.vertices, mesh.faces, method="binned")
>>> hits = bvh.intersect(origins, directions)          # hits.t, hits.face, hits.u, hits.v
"""

from ._version import __version__
from ._runtime import clear_cache
from .api import Builder, build, method_options, methods
from .bvh import BVH
from .layouts.memory import release as release_memory
from .mesh import Mesh
from .traversal import Hits
from .queries import AllHits, ClosestPoints
from .scene import Scene, SceneHits


__all__ = ["build", "Builder", "methods", "method_options", "BVH", "Hits", "Mesh", "load_mesh", "scenes", "clear_cache",
           "__version__", "AllHits", "ClosestPoints", "Scene", "SceneHits",
           "release_memory"]


def __getattr__(name):
    # load_mesh and scenes import lazily: they are not needed to build or trace
    import importlib

    if name == "load_mesh":
        return importlib.import_module(".io", __name__).load_mesh
    if name == "scenes":
        return importlib.import_module(".scenes", __name__)
    raise AttributeError(f"module 'bonsai_bvh' has no attribute {name!r}")
