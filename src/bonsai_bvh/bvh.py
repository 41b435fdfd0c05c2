"""The BVH: plain numpy arrays plus metadata, and the queries over them.

A :class:`BVH` is what ``bonsai_bvh.build`` returns and ``BVH.load`` reads. It holds only results,
never build state: the binary nodes (structure of arrays, DESIGN.md section 4), the references in
leaf order, a private copy of the mesh, and what the build reported. Wide layouts and leaf
triangles for tracing are derived on first use and cached per width.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import _validate
from ._runtime import thread_limit
from .layouts.binary import BinaryNodes, tree_depth
from .layouts.wide import WideNodes, collapse
from .metrics.check import check_bvh
from .metrics.sah import sah_cost
from .kernels.simd import native_lanes
from .layouts.packed import PackedBVH, pack
from .traversal import Hits, TraceData, any_hits, closest_hits, make_trace_data
from .traversal.triangle import leaf_triangles

WIDTHS = (2, 4, 8)
DEFAULT_WIDTH = 8 if native_lanes() == 8 else 4
"""8 where a vector register holds 8 floats (AVX and wider), else 4 (SSE, NEON). Measured with
bonsais, one thread, cameras inside: the SIMD tracer at width 8 traced primary / diffuse / AO rays
at 1.63 / 1.37 / 1.22 times width 4 on Crytek Sponza, 1.43 / 1.54 / 1.42 on Conference and
0.98 / 1.01 / 0.83 on Living Room."""
TRACERS = ("auto", "simd", "scalar")
"""``auto``: the SIMD tracer (``traversal/vector.py``) for widths 4 and 8, the scalar one for 2;
``scalar``: the scalar reference tracer (``traversal/wide.py``) at any width. Same results."""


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
        Nodes on the longest root-to-leaf path (computed on first use: a walk of the tree that
        tracing does not need, so a build does not pay for it).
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

    def __init__(self, vertices, faces, nodes: BinaryNodes, ref_lower, ref_upper, prim_ids, depth: int | None,
                 method: str, options: dict, build_seconds: float = 0.0, phases: dict | None = None,
                 build_stats: dict | None = None):
        self.vertices = vertices
        self.faces = faces
        self.nodes = nodes
        self.ref_lower = ref_lower
        self.ref_upper = ref_upper
        self.prim_ids = prim_ids
        self._depth = None if depth is None else int(depth)
        self.method = method
        self.options = dict(options)
        self.build_seconds = float(build_seconds)
        self.phases = dict(phases or {})
        self.build_stats = dict(build_stats or {})
        self._trace: dict = {}
        self.trace_phases: dict[str, float] = {}
        for a in (vertices, faces, *nodes, ref_lower, ref_upper, prim_ids):
            a.setflags(write=False)

    # ------------------------------------------------------------------ sizes
    @property
    def depth(self) -> int:
        """Nodes on the longest root-to-leaf path (1 for a single leaf)."""
        if self._depth is None:
            self._depth = int(tree_depth(self.nodes.first, self.nodes.count))
        return self._depth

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
        """The ``width``-wide layout (2, 4 or 8) collapsed from the binary tree (cached)."""
        return self._derive(("wide", _check_width(width)))

    def _trace_data(self, width) -> TraceData:
        """What the scalar tracer (and the queries) read: the wide layout and leaf triangles."""
        return self._derive(("scalar", _check_width(width)))

    def _packed(self, width) -> PackedBVH:
        """What the SIMD tracer reads: node records and leaf blocks (``layouts/packed.py``)."""
        return self._derive(("packed", _check_width(width)))

    def _derive(self, key):
        """A structure derived from the tree, made on first use and cached in ``self._trace``
        (refit drops and remakes them); the seconds each took are kept in ``self.trace_phases``."""
        data = self._trace.get(key)
        if data is None:
            kind, width = key
            t0 = time.perf_counter()
            if kind == "wide":
                data = collapse(self.nodes, width)
                phase = "collapse"
            elif kind == "scalar":
                wide = self.wide(width)
                t0 = time.perf_counter()
                data = make_trace_data(wide, leaf_triangles(self.vertices, self.faces, self.prim_ids), self.prim_ids)
                phase = "leaf triangles"
            else:
                wide = self.wide(width)
                t0 = time.perf_counter()
                data = pack(wide, self.vertices, self.faces, self.prim_ids)
                phase = "pack"
            self.trace_phases[f"{phase} (width {width})"] = time.perf_counter() - t0
            self._trace[key] = data
        return data

    def _tracer(self, width, tracer):
        """The structure ``intersect`` & co. trace for ``width`` and ``tracer``."""
        width = _check_width(width)
        if tracer not in TRACERS:
            raise ValueError(f"tracer must be one of {TRACERS}, got {tracer!r}")
        if tracer == "scalar" or (tracer == "auto" and width == 2):
            return self._trace_data(width)
        if width == 2:
            raise ValueError("tracer='simd' traces widths 4 and 8, got width=2")
        return self._packed(width)

    def prepare(self, width: int = DEFAULT_WIDTH, tracer: str = "auto") -> dict:
        """Make the structure that tracing at ``width`` reads now rather than on the first query,
        and return the seconds each step took (``collapse``, then ``pack`` for the SIMD tracer or
        ``leaf triangles`` for the scalar one). With the build, this is what Embree's commit does."""
        before = dict(self.trace_phases)
        self._tracer(width, tracer)
        return {k: v for k, v in self.trace_phases.items() if k not in before}

    # ------------------------------------------------------------------ queries
    def intersect(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                  n_threads: int | None = None, progress=None, tracer: str = "auto", packets="auto") -> Hits:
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
        tracer : {"auto", "simd", "scalar"}
            The SIMD tracer (widths 4 and 8, the default) or the scalar reference (any width);
            the results do not depend on it.
        packets : {"auto", True, False}
            With the SIMD tracer at width 8, trace rays that are coherent (directions of one
            sign per axis, within about 7 degrees of each other) as one packet
            (``traversal/packet.py``): tiles of 8 x 8 pixels when the rays are an image's rows
            (a camera's rays in row order, as ``Camera.rays`` gives them, or a slice of them
            that starts inside a row; the row length is found from the directions,
            ``packet.image_layout``), else runs of 32 consecutive rays; the others, and the 8
            packets after one whose boxes were entered by fewer than 8 of its rays on average,
            ray by ray. Same results either way. ``"auto"`` (the default) uses
            packets when at least half of 64 runs of 32 sampled across the rays are coherent
            (``packet.coherent_share``): camera rays in row order, not the bounces of a path
            tracer. Measured on the primary rays of the benchmark's 14 scenes (the run of
            BENCHMARKS.md): 0.92 (Breakfast Room, White Room) to 1.62 (the composite) times the
            single-ray speed, 1.18 on the geometric mean (1.00 to 1.69 and 1.22 in a run before
            it); the most on interiors with large faces seen from inside. Forced on incoherent
            rays, 1 to 4 % slower than ray by ray. At width 4 and
            with ``tracer="scalar"`` there are no packets: the rays are traced one by one.

        Returns
        -------
        Hits
            ``t (n,) float32`` (inf for a miss), ``face (n,) int32`` (-1), ``u, v (n,) float32``.
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._tracer(width, tracer)
        _check_packets(packets)
        with thread_limit(_threads(n_threads)):
            hits, _ = closest_hits(data, org, dirs, tmin, tmax, progress=progress, packets=packets)
        return hits

    def occluded(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                 n_threads: int | None = None, progress=None, tracer: str = "auto") -> np.ndarray:
        """Whether each ray hits any face with ``t_min <= t <= t_max`` (shadow / AO rays).

        Parameters are those of :meth:`intersect`. Returns an ``(n,)`` bool array.
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._tracer(width, tracer)
        with thread_limit(_threads(n_threads)):
            hit, _ = any_hits(data, org, dirs, tmin, tmax, progress=progress)
        return hit

    def traversal_stats(self, origins, directions, t_min=0.0, t_max=np.inf, *, width: int = DEFAULT_WIDTH,
                        any_hit: bool = False, n_threads: int | None = None, tracer: str = "auto") -> dict:
        """Trace the rays and count the work per ray.

        Returns a dict with ``node_visits`` and ``triangle_tests`` (``(n,)`` int32 arrays), their
        means ``mean_node_visits`` and ``mean_triangle_tests``, and ``hits`` (the :class:`Hits`, or
        the ``(n,)`` bool array when ``any_hit``).
        """
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        data = self._tracer(width, tracer)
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

    # ================================================================== queries (issue 14)
    # intersect_all, count, winding_number, contains, closest_point, signed_distance, refit,
    # query_data and pickling. The kernels live in bonsai_bvh/queries/ (one module per query);
    # these methods validate, choose threads and cache what a query derives from the tree.

    def _qcache(self) -> dict:
        c = self.__dict__.get("_query_cache")
        if c is None:
            c = self.__dict__["_query_cache"] = {}
        return c

    def _leaf_tri(self) -> np.ndarray:
        """``(R, 9)`` float32 leaf triangles for the query kernels (our own copy, cached)."""
        c = self._qcache()
        if "tri" not in c:
            c["tri"] = leaf_triangles(self.vertices, self.faces, self.prim_ids)
        return c["tri"]

    def query_data(self, width: int = DEFAULT_WIDTH):
        """The arrays that ``bonsai_bvh.queries.closest_hit``, ``any_hit`` and ``closest_point``
        take inside your own ``@numba.njit`` code (a :class:`~bonsai_bvh.queries.QueryData`)."""
        from .queries.per_ray import QueryData

        w = self.wide(width)
        return QueryData(w.bounds, w.child, w.count, self._leaf_tri(), self.prim_ids, w.depth * w.width + 2)

    def intersect_all(self, origins, directions, t_min=0.0, t_max=np.inf, *, unique: bool = True,
                      width: int = DEFAULT_WIDTH, n_threads: int | None = None, progress=None):
        """Every hit along every ray, sorted by ``t``, with no cap on their number.

        Parameters
        ----------
        origins, directions, t_min, t_max, width, n_threads, progress
            As for :meth:`intersect`.
        unique : bool
            True (default): a crossing through an edge or a vertex shared by several faces is
            reported once, by one of them (a tie rule on the exact edge functions, see
            ``queries/_common.py``: it depends on vertex positions only, so unwelded copies of a
            vertex count as one). Where the ray only touches the surface at a shared edge (a
            silhouette) it is reported by none or by two faces, so the count has the parity of the
            crossings on a closed mesh. On an open mesh's boundary edge, a ray exactly through it
            may be reported or not. False: every face the closed watertight test of
            :meth:`intersect` hits, so a ray through a shared edge reports both faces and the first
            hit of each ray is exactly ``intersect``'s.

        Returns
        -------
        AllHits
            ``offsets (n + 1,) int64`` and, per hit, ``t (H,) float32``, ``face (H,) int32``,
            ``u, v (H,) float32``; ray ``i``'s hits are ``offsets[i]:offsets[i + 1]``, sorted by
            ``(t, face)``. A face split by the builder into several references is reported once.
        """
        from .queries.all_hits import intersect_all

        unique = _check_bool(unique, "unique")
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        w = self.wide(width)
        tri = self._leaf_tri()
        with thread_limit(_threads(n_threads)):
            return intersect_all(w, tri, self.prim_ids, org, dirs, tmin, tmax, unique, w.depth * w.width + 2,
                                 progress=progress)

    def count(self, origins, directions, t_min=0.0, t_max=np.inf, *, unique: bool = True,
              width: int = DEFAULT_WIDTH, n_threads: int | None = None, progress=None) -> np.ndarray:
        """Number of hits of every ray: ``(n,)`` int32, the ``counts`` of :meth:`intersect_all`
        with the same arguments, without storing the hits."""
        from .queries.all_hits import count_hits

        unique = _check_bool(unique, "unique")
        if self.n_references != self.n_triangles:  # split faces: duplicates must be seen to be dropped
            return self.intersect_all(origins, directions, t_min, t_max, unique=unique, width=width,
                                      n_threads=n_threads, progress=progress).counts.astype(np.int32)
        org, dirs, tmin, tmax = self._rays(origins, directions, t_min, t_max)
        w = self.wide(width)
        with thread_limit(_threads(n_threads)):
            return count_hits(w, self._leaf_tri(), org, dirs, tmin, tmax, unique, w.depth * w.width + 2,
                              progress=progress)

    def winding_number(self, points, *, accuracy: float = 2.0, n_threads: int | None = None,
                       progress=None) -> np.ndarray:
        """Generalised winding number of the mesh at each point (``queries/winding.py``).

        1 inside and 0 outside a closed mesh whose faces wind counter-clockwise seen from outside
        (-1 inside when they wind the other way), k inside k overlapping closed shells, and a
        smooth "inside-ness" around open meshes (it jumps by 1 across the surface; on the surface
        itself rounding decides which side a point reads as). Far parts of the tree are summed by
        their second-order expansion (Barill et al. 2018), near ones exactly.

        Parameters
        ----------
        points : (n, 3) or (3,) array_like
            Query points (converted to float64).
        accuracy : float
            Barill's beta, ``>= 1``: a node is expanded when the point is farther than
            ``accuracy`` times its radius; larger is more exact and slower. The error falls about
            as ``accuracy ** -2``: on spheres of 320 to 5,120 faces at most 0.06 at 2 (the
            default), 0.0099 at 4, 0.0028 at 8 (far below the 0.5 that decides ``contains`` on a
            closed mesh).

        Returns
        -------
        (n,) float64
        """
        from .queries._common import as_points
        from .queries.winding import winding_numbers

        pts = as_points(points)
        acc = _validate.check_float(accuracy, "accuracy", 1.0)
        with thread_limit(_threads(n_threads)):
            return winding_numbers(self.nodes, self.depth, self._leaf_tri(), self._winding_data(), pts, acc,
                                   progress=progress)

    def _winding_data(self):
        from .queries.winding import winding_data

        c = self._qcache()
        if "winding" not in c:
            c["winding"] = winding_data(self.nodes, self._leaf_tri(), self.prim_ids, self.n_triangles)
        return c["winding"]

    def contains(self, points, *, method: str = "winding", accuracy: float = 2.0, surface_distance: float = 0.0,
                 width: int = DEFAULT_WIDTH, n_threads: int | None = None, progress=None) -> np.ndarray:
        """Whether each point is inside the mesh: ``(n,)`` bool.

        Parameters
        ----------
        points : (n, 3) or (3,) array_like
        method : {"winding", "parity"}
            ``"winding"`` (default): winding number ``>= 0.5`` (:meth:`winding_number`); right for
            closed meshes, inside either shell where closed shells overlap (non-manifold unions),
            and a best guess across the holes of an open mesh; faces wound inwards read as
            outside. ``"parity"``: an odd number of exact crossings (:meth:`count` with
            ``unique=True``) along a ray from the point rounded to float32; exact for closed
            meshes whatever their orientation, meaningless for open ones, and overlapping shells
            cancel.
        accuracy : float
            For ``"winding"``, see :meth:`winding_number`.
        surface_distance : float
            Points within this distance of the surface count as inside (0: no such test). Either
            method decides a point on the surface (to rounding) either way, so pass a small
            tolerance when on-surface points must be inside.
        """
        from .queries._common import as_points, check_nonneg

        if method not in ("winding", "parity"):
            raise ValueError(f"method must be 'winding' or 'parity', got {method!r}")
        pts = as_points(points)
        tol = check_nonneg(surface_distance, "surface_distance", allow_inf=False)
        if method == "winding":
            inside = self.winding_number(pts, accuracy=accuracy, n_threads=n_threads, progress=progress) >= 0.5
        else:
            from .queries.winding import PARITY_DIRECTION

            with np.errstate(over="ignore"):
                org = pts.astype(np.float32)
            n = self.count(org, PARITY_DIRECTION, 0.0, np.inf, unique=True, width=width, n_threads=n_threads,
                           progress=progress)
            inside = (n % 2) == 1
        if tol > 0:
            inside |= self.closest_point(pts, max_distance=tol, width=width, n_threads=n_threads).face >= 0
        return inside

    def closest_point(self, points, max_distance: float = np.inf, *, width: int = DEFAULT_WIDTH,
                      n_threads: int | None = None, progress=None):
        """The closest point on the mesh to each query point (``queries/closest.py``).

        Parameters
        ----------
        points : (n, 3) or (3,) array_like
            Query points (converted to float64).
        max_distance : float
            Only faces within this distance are considered (``inf``: no limit); a smaller value
            makes the query cheaper.

        Returns
        -------
        ClosestPoints
            ``point (n, 3) float64``, ``face (n,) int32`` (-1 where no face is within
            ``max_distance``), ``u, v (n,) float64`` (``point = (1 - u - v) v0 + u v1 + v v2``)
            and ``distance (n,) float64`` (``inf`` for none). Ties go to the smallest face id.
        """
        from .queries._common import as_points, check_nonneg
        from .queries.closest import closest_points

        pts = as_points(points)
        md = check_nonneg(max_distance, "max_distance")
        w = self.wide(width)
        with thread_limit(_threads(n_threads)):
            return closest_points(w, self._leaf_tri(), self.prim_ids, pts, md, w.depth * w.width + 2,
                                  progress=progress)

    def signed_distance(self, points, *, accuracy: float = 2.0, width: int = DEFAULT_WIDTH,
                        n_threads: int | None = None) -> np.ndarray:
        """Distance to the surface, negative inside: ``(n,)`` float64. The sign is the winding
        number's (``contains(method="winding")``), so it is right for closed meshes whatever
        ray would have been unlucky, and a best guess near the holes of open ones."""
        from .queries._common import as_points

        pts = as_points(points)
        d = self.closest_point(pts, width=width, n_threads=n_threads).distance
        inside = self.winding_number(pts, accuracy=accuracy, n_threads=n_threads) >= 0.5
        return np.where(inside, -d, d)

    def refit(self, vertices, *, rebuild_above: float | None = None, n_threads: int | None = None) -> dict:
        """Move the mesh's vertices and recompute every box, bottom-up in parallel (same tree).

        The faces (topology) stay; hits stay exact. A reference's new box is its face's whole
        new triangle box, also for trees whose builder split faces (a clipped part's box is no
        longer valid after the motion): such trees lose what the splits gained, which the
        reported SAH ratio shows. The BVH is changed in place: do not refit while another
        thread queries it.

        Parameters
        ----------
        vertices : (V, 3) array_like
            New positions, as many as before (converted to float32, checked like ``build``'s).
        rebuild_above : float, optional
            Rebuild with the same method and options instead when the refit tree's SAH exceeds
            ``rebuild_above`` times the first SAH (e.g. 1.5).
        n_threads : int, optional

        Returns
        -------
        dict
            ``sah`` (of the tree now), ``first_sah`` (of the tree as first built, or as loaded),
            ``sah_ratio`` (refit SAH over ``first_sah``, before any rebuild), ``rebuilt`` (bool)
            and ``seconds``.
        """
        import time

        from .queries._common import TreeSchedule
        from .queries.refit import refit_boxes, schedule_sah

        v = _validate.as_vertices(vertices)
        if v.shape != self.vertices.shape:
            raise ValueError(f"vertices must have shape {self.vertices.shape} (the same mesh), got {v.shape}")
        if rebuild_above is not None:
            rebuild_above = _validate.check_float(rebuild_above, "rebuild_above", 1.0)
        ct = float(self.options.get("traversal_cost", 1.0))
        ci = float(self.options.get("intersection_cost", 1.0))
        c = self._qcache()
        if "schedule" not in c:
            c["schedule"] = TreeSchedule(self.nodes)
        sch = c["schedule"]
        first_sah = self.__dict__.get("_first_sah")
        if first_sah is None:
            first_sah = self._first_sah = schedule_sah(self.nodes.lower, self.nodes.upper, self.nodes.count, sch.post,
                                                       sch.sub_start, sch.sub_end, sch.top, ct, ci)
        v = np.array(v, dtype=np.float32, order="C", copy=True)
        t0 = time.perf_counter()
        n, r = self.n_nodes, self.n_references
        lower = np.empty((n, 3), np.float32)
        upper = np.empty((n, 3), np.float32)
        ref_lower = np.empty((r, 3), np.float32)
        ref_upper = np.empty((r, 3), np.float32)
        with thread_limit(_threads(n_threads)):
            sah = refit_boxes(v, self.faces, self.prim_ids, self.nodes.first, self.nodes.count, sch.post,
                              sch.sub_start, sch.sub_end, sch.top, ref_lower, ref_upper, lower, upper, ct, ci)
        nodes = BinaryNodes(lower, upper, self.nodes.first, self.nodes.count)
        ratio = sah / first_sah if first_sah > 0 else 1.0
        rebuilt = rebuild_above is not None and ratio > rebuild_above
        derived = list(self._trace)
        if rebuilt:
            from .api import build

            opts = dict(self.options)
            if n_threads is not None:
                opts["n_threads"] = n_threads
            new = build(v, self.faces, method=self.method, **opts)
            self.__dict__.update({k: getattr(new, k) for k in ("vertices", "nodes", "ref_lower", "ref_upper",
                                                               "prim_ids", "_depth", "build_seconds", "phases",
                                                               "build_stats")})
            sch = TreeSchedule(new.nodes)
            self._first_sah = sah = schedule_sah(new.nodes.lower, new.nodes.upper, new.nodes.count, sch.post,
                                                 sch.sub_start, sch.sub_end, sch.top, ct, ci)
            self._query_cache = {"schedule": sch}
        else:
            for a in (v, lower, upper, ref_lower, ref_upper):
                a.setflags(write=False)
            self.vertices, self.nodes, self.ref_lower, self.ref_upper = v, nodes, ref_lower, ref_upper
            self._query_cache = {"schedule": sch}
        self._trace = {}
        with thread_limit(_threads(n_threads)):
            for key in derived:  # re-derive the layouts that were in use, so the next query pays nothing
                self._derive(key)
        return {"sah": float(sah), "first_sah": float(first_sah if not rebuilt else self._first_sah),
                "sah_ratio": float(ratio), "rebuilt": bool(rebuilt), "seconds": time.perf_counter() - t0}

    def __reduce__(self):
        """Pickle support (``pickle.dumps(bvh)``, multiprocessing): the arrays ``save`` writes and
        the metadata, nothing derived (so as compact as :meth:`save`); the tree's structure is
        checked again on unpickling. Unpickling runs whatever code a pickle names: unpickle only
        data from processes you trust, and use :meth:`save` / :meth:`load` (which never execute
        code from a file) for anything else."""
        state = {"vertices": self.vertices, "faces": self.faces, "node_lower": self.nodes.lower,
                 "node_upper": self.nodes.upper, "node_first": self.nodes.first, "node_count": self.nodes.count,
                 "prim_ids": self.prim_ids, "ref_lower": self.ref_lower, "ref_upper": self.ref_upper,
                 "method": self.method, "options": self.options, "build_seconds": self.build_seconds,
                 "phases": self.phases, "build_stats": self.build_stats,
                 "first_sah": self.__dict__.get("_first_sah")}
        return (_bvh_from_state, (type(self), state))

    # ================================================================== end of queries (issue 14)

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
        phase), ``options``, and the builder's own statistics under ``builder``: counts that depend
        only on the mesh and the options, plus two measurements of the building process,
        ``page_faults`` (minor faults during the build, where ``resource`` exists) and, for a
        :class:`~bonsai_bvh.Builder`, ``workspace_bytes``.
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

        The file is written to a temporary name in the same folder and renamed, so an
        interrupted save never leaves a truncated file behind; a missing parent folder is
        created, the file gets the permissions of any new file (the umask applies), and errors
        are ``OSError`` naming ``path``.
        """
        from .serialize import save_bvh

        return save_bvh(self, path)

    @classmethod
    def load(cls, path, *, max_bytes: int | None = None) -> "BVH":
        """Read a BVH written by :meth:`save`.

        The zip directory, the metadata (every field's type), every array's header, dtype,
        shape and index range, the digest, the tree's structure and its boxes (children inside
        parents, references inside leaves and covering their triangles) are checked before any
        kernel touches them (``serialize``'s docstring lists the checks and what the digest does
        not promise). ``max_bytes`` (default ``serialize.DEFAULT_MAX_BYTES``, 2 GiB) bounds the
        declared size of the arrays. A damaged, foreign or hostile file raises
        ``serialize.BVHFileError`` (a ``ValueError``)."""
        from .serialize import DEFAULT_MAX_BYTES, load_bvh

        return load_bvh(cls, path, DEFAULT_MAX_BYTES if max_bytes is None else max_bytes)


def _check_width(width):
    if isinstance(width, bool) or width not in WIDTHS:
        raise ValueError(f"width must be one of {WIDTHS}, got {width!r}")
    return int(width)


def _threads(n_threads):
    if n_threads is None:
        return None
    from ._runtime import max_threads

    return _validate.check_int(n_threads, "n_threads", 1, max_threads())


# ====================================================================== queries (issue 14)
def _check_packets(value):
    """``packets`` of the ray queries: True, False or "auto"."""
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"packets must be True, False or 'auto', got {value!r}")
        return value
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"packets must be True, False or 'auto', got {value!r} ({type(value).__name__})")
    return bool(value)


def _check_bool(value, name):
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def _bvh_from_state(cls, state):
    """Rebuild a pickled BVH, checking dtypes, shapes and the tree's structure as ``load`` does."""
    from .serialize import _ARRAYS, _check_structure

    arrays = {}
    for name, (dtype, tail) in _ARRAYS.items():
        a = np.ascontiguousarray(state[name])
        if a.dtype != dtype or a.shape[1:] != tail or a.ndim != 1 + len(tail):
            raise ValueError(f"pickled BVH: array {name} has dtype {a.dtype} and shape {a.shape}")
        arrays[name] = a
    depth = _check_structure("pickled BVH", arrays)
    nodes = BinaryNodes(arrays["node_lower"], arrays["node_upper"], arrays["node_first"], arrays["node_count"])
    bvh = cls(arrays["vertices"], arrays["faces"], nodes, arrays["ref_lower"], arrays["ref_upper"],
              arrays["prim_ids"], depth, str(state["method"]), dict(state["options"]), float(state["build_seconds"]),
              dict(state["phases"]), dict(state["build_stats"]))
    if state.get("first_sah") is not None:
        bvh._first_sah = float(state["first_sah"])
    return bvh
