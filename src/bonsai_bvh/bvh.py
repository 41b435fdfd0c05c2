"""The BVH: plain numpy arrays plus metadata, and the queries over them.

A :class:`BVH` is what ``bonsai_bvh.build`` returns and ``BVH.load`` reads. It holds only results,
never build state: the binary nodes (structure of arrays, DESIGN.md section 4), the references in
leaf order, a private copy of the mesh, and what the build reported. Wide layouts and leaf
triangles for tracing are derived on first use and cached per width.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _validate
from ._runtime import thread_limit
from .layouts.binary import BinaryNodes
from .layouts.wide import WideNodes, collapse
from .metrics.check import check_bvh
from .metrics.sah import sah_cost
from .traversal import Hits, TraceData, any_hits, closest_hits, make_trace_data
from .traversal.triangle import leaf_triangles

WIDTHS = (2, 4, 8)
DEFAULT_WIDTH = 4


class BVH:
    """A bounding volume hierarchy over a triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float32
        The mesh's vertices (a read-only copy).
    faces : (F, 3) int32
        The mesh's faces (a read-only copy).
    nodes : BinaryNodes
        ``lower, upper (N, 3) float32``, ``first, count (N,) int32``; root at 0; a leaf has
        ``count > 0`` and references ``first .. first + count - 1``; an inner node has ``count == 0``
        and children ``first`` and ``first + 1``.
    prim_ids : (R,) int32
        Face of each leaf reference; a face appears several times when a builder split it.
    ref_lower, ref_upper : (R, 3) float32
        Box of each leaf reference (a clipped part of the face's box after splitting).
    depth : int
        Nodes on the longest root-to-leaf path.
    method : str
        The builder that made the tree.
    options : dict
        The builder options used (``bonsai_bvh.options`` dataclass as a dict).
    build_seconds : float
        Wall-clock time of the build (validation excluded).
    phases : dict[str, float]
        Seconds per build phase, in order.
    build_stats : dict
        Builder-specific statistics (e.g. pruned mini trees, peak reference bytes).
    """

    def __init__(self, vertices, faces, nodes: BinaryNodes, ref_lower, ref_upper, prim_ids, depth: int,
                 method: str, options: dict, build_seconds: float = 0.0, phases: dict | None = None,
                 build_stats: dict | None = None):
        self.vertices = vertices
        self.faces = faces
        self.nodes = nodes
        self.ref_lower = ref_lower
        self.ref_upper = ref_upper
        self.prim_ids = prim_ids
        self.depth = int(depth)
        self.method = method
        self.options = dict(options)
        self.build_seconds = float(build_seconds)
        self.phases = dict(phases or {})
        self.build_stats = dict(build_stats or {})
        self._trace: dict[int, TraceData] = {}
        for a in (vertices, faces, *nodes, ref_lower, ref_upper, prim_ids):
            a.setflags(write=False)

    # ------------------------------------------------------------------ sizes
    @property
    def n_triangles(self) -> int:
        """Number of faces ``F``."""
        return int(self.faces.shape[0])

    @property
    def n_references(self) -> int:
        """Number of leaf references ``R`` (``>= F``; more than ``F`` after triangle splitting)."""
        return int(self.prim_ids.shape[0])

    @property
    def n_nodes(self) -> int:
        """Number of binary nodes ``N``."""
        return int(self.nodes.first.shape[0])

    def __repr__(self) -> str:
        return (f"BVH(method={self.method!r}, triangles={self.n_triangles}, references={self.n_references}, "
                f"nodes={self.n_nodes}, depth={self.depth})")

    # ------------------------------------------------------------------ layouts
    def wide(self, width: int = DEFAULT_WIDTH) -> WideNodes:
        """The ``width``-wide layout (2, 4 or 8) used for tracing (cached)."""
        return self._trace_data(width).wide

    def _trace_data(self, width) -> TraceData:
        if isinstance(width, bool) or width not in WIDTHS:
            raise ValueError(f"width must be one of {WIDTHS}, got {width!r}")
        data = self._trace.get(width)
        if data is None:
            tri = leaf_triangles(self.vertices, self.faces, self.prim_ids)
            data = make_trace_data(collapse(self.nodes, width), tri, self.prim_ids)
            self._trace[width] = data
        return data

    # ------------------------------------------------------------------ queries
    def intersect(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                  n_threads: int | None = None, progress=None) -> Hits:
        """Closest hit of every ray.

        Parameters
        ----------
        origins, directions : (n, 3) array_like
            Ray origins and directions (converted to float32; directions need not be unit length,
            ``t`` is in units of their length). One of them may be a single ``(3,)`` ray.
        t_min, t_max : float or (n,) array_like
            The ray interval; a hit needs ``t_min <= t <= t_max``.
        width : {2, 4, 8}
            Branching factor of the traversed layout (the results do not depend on it).
        n_threads : int, optional
            Threads to trace with (default: Numba's setting).
        progress : callable(stage, fraction), optional

        Returns
        -------
        Hits
            ``t (n,) float32`` (inf for a miss), ``face (n,) int32`` (-1), ``u, v (n,) float32``.
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._trace_data(width)
        with thread_limit(_threads(n_threads)):
            hits, _ = closest_hits(data, org, dirs, tmin, tmax, progress=progress)
        return hits

    def occluded(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                 n_threads: int | None = None, progress=None) -> np.ndarray:
        """Whether each ray hits any face with ``t_min <= t <= t_max`` (shadow / AO rays).

        Parameters are those of :meth:`intersect`. Returns an ``(n,)`` bool array.
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._trace_data(width)
        with thread_limit(_threads(n_threads)):
            hit, _ = any_hits(data, org, dirs, tmin, tmax, progress=progress)
        return hit

    def traversal_stats(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                        any_hit: bool = False, n_threads: int | None = None) -> dict:
        """Trace the rays and count the work per ray.

        Returns a dict with ``node_visits`` and ``triangle_tests`` (``(n,)`` int32 arrays), their
        means ``mean_node_visits`` and ``mean_triangle_tests``, and ``hits`` (the :class:`Hits`, or
        the ``(n,)`` bool array when ``any_hit``).
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._trace_data(width)
        with thread_limit(_threads(n_threads)):
            if any_hit:
                hits, st = any_hits(data, org, dirs, tmin, tmax, stats=True)
            else:
                hits, st = closest_hits(data, org, dirs, tmin, tmax, stats=True)
        return {"node_visits": st[:, 0], "triangle_tests": st[:, 1],
                "mean_node_visits": float(st[:, 0].mean()) if len(st) else 0.0,
                "mean_triangle_tests": float(st[:, 1].mean()) if len(st) else 0.0, "hits": hits}

    def _rays(self, origins, directions, t_min, t_max):
        org, dirs = _validate.as_rays(origins, directions)
        n = org.shape[0]
        tmin = _validate.as_ray_bounds(t_min, n, "t_min", 0.0)
        tmax = _validate.as_ray_bounds(t_max, n, "t_max", np.inf)
        return org, dirs, tmin, tmax

    # ------------------------------------------------------------------ metrics
    def sah(self, traversal_cost: float | None = None, intersection_cost: float | None = None) -> float:
        """SAH cost of the tree (DESIGN.md section 2), by default with the build's constants."""
        ct = self.options.get("traversal_cost", 1.0) if traversal_cost is None else traversal_cost
        ci = self.options.get("intersection_cost", 1.0) if intersection_cost is None else intersection_cost
        return sah_cost(self.nodes.lower, self.nodes.upper, self.nodes.count, ct, ci)

    @property
    def nbytes(self) -> int:
        """Bytes of the tree structure: nodes, leaf references and their boxes (mesh excluded)."""
        return int(sum(a.nbytes for a in self.nodes) + self.prim_ids.nbytes + self.ref_lower.nbytes
                   + self.ref_upper.nbytes)

    def stats(self) -> dict:
        """Statistics as data (JSON-serialisable).

        Keys: ``method``, ``triangles``, ``references``, ``references_per_triangle``, ``nodes``,
        ``leaves``, ``depth``, ``mean_leaf_size``, ``max_leaf_size``, ``sah`` (with the build's
        cost constants), ``bytes`` (tree structure), ``build_seconds``, ``phases`` (seconds by
        phase), ``options``, and the builder's own statistics under ``builder``.
        """
        leaf = self.nodes.count > 0
        sizes = self.nodes.count[leaf]
        return {
            "method": self.method,
            "triangles": self.n_triangles,
            "references": self.n_references,
            "references_per_triangle": self.n_references / self.n_triangles,
            "nodes": self.n_nodes,
            "leaves": int(leaf.sum()),
            "depth": self.depth,
            "mean_leaf_size": float(sizes.mean()),
            "max_leaf_size": int(sizes.max()),
            "sah": self.sah(),
            "bytes": self.nbytes,
            "build_seconds": self.build_seconds,
            "phases": dict(self.phases),
            "options": dict(self.options),
            "builder": dict(self.build_stats),
        }

    def check(self) -> list[str]:
        """Structural problems of the tree (``metrics.check.check_bvh``); ``[]`` when sound."""
        return check_bvh(self.nodes, self.ref_lower, self.ref_upper, self.prim_ids, self.vertices, self.faces,
                         self.options.get("max_leaf_size"))

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write the BVH to ``path`` (a versioned ``.npz`` without pickle); returns the path.

        The file is written to a temporary name and renamed, so an interrupted save never leaves
        a truncated file behind.
        """
        from .serialize import save_bvh

        return save_bvh(self, path)

    @classmethod
    def load(cls, path) -> "BVH":
        """Read a BVH written by :meth:`save`. Every array's shape, dtype and index range and the
        tree's structure are checked before any kernel touches them; a damaged or foreign file
        raises ``ValueError``."""
        from .serialize import load_bvh

        return load_bvh(cls, path)


def _threads(n_threads):
    if n_threads is None:
        return None
    from ._runtime import max_threads

    return _validate.check_int(n_threads, "n_threads", 1, max_threads())
