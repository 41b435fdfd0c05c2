"""The one public entry point for building: ``build(vertices, faces, method=..., **options)``.

Validate the mesh and the options (before any kernel runs), make one reference per face
(``kernels/aabb.py``), run the registered builder, compact its nodes into the final binary layout
(``layouts/binary.py``) and wrap everything in a :class:`~bonsai_bvh.bvh.BVH`.
"""

from __future__ import annotations

import time

import numpy as np

from . import _validate
from ._runtime import thread_limit
from .builders.common import Geometry, PhaseTimer, References, no_progress
from .bvh import BVH
from .kernels.aabb import face_references
from .layouts.binary import compact
from .options import BuildOptions, make_options
from .registry import get_builder

DEFAULT_METHOD = "binned"


def build(vertices, faces=None, method: str = DEFAULT_METHOD, *, options: BuildOptions | None = None,
          progress=None, check_finite: bool = True, **kwargs) -> BVH:
    """Build a BVH over a triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) array_like of real or integer dtype, or a mesh
        Vertex positions, converted once to C-contiguous float32. A mesh object with
        ``vertices`` and ``faces`` attributes (``bonsai_bvh.Mesh``, ``trimesh.Trimesh``) may be
        passed instead of the two arrays.
    faces : (F, 3) array_like of integer dtype
        Vertex indices per triangle, converted to int32. Degenerate faces (zero area, repeated
        vertices) are allowed.
    method : str
        A registered builder (``bonsai_bvh.methods()``), e.g. ``"sweep"`` or ``"binned"``.
    options : BuildOptions, optional
        An options object of the method's class (``bonsai_bvh.method_options(method)``), instead
        of keyword options.
    progress : callable(stage: str, fraction: float), optional
        Called between build phases.
    check_finite : bool
        Reject NaN / inf vertices (default). Turn off only for input known to be finite.
    **kwargs
        The method's options, e.g. ``max_leaf_size=8, traversal_cost=1.0, intersection_cost=1.0,
        n_threads=2``; an unknown name raises ``TypeError`` listing the valid ones.

    Returns
    -------
    BVH

    Raises
    ------
    ValueError
        Unknown method; wrong array shapes, an empty mesh, face indices out of range, non-finite
        vertices; an option out of range.
    TypeError
        Unknown option; non-numeric arrays.
    """
    spec = get_builder(method)
    opts = make_options(spec.options_cls, method, options, kwargs)
    return _build(spec, opts, vertices, faces, progress, check_finite, None)


def _page_faults() -> int | None:
    """Minor page faults of this process so far (``getrusage``), None where there is none."""
    try:
        import resource
    except ImportError:  # Windows
        return None
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)


def _build(spec, opts, vertices, faces, progress, check_finite, workspace) -> BVH:
    """Validate, build with ``spec`` and ``opts`` (scratch from ``workspace`` when given), compact."""
    v, f = _validate.as_mesh_arrays(vertices, faces, check_finite=check_finite)
    # the BVH keeps private copies: later edits of the caller's arrays cannot desynchronise it
    v = np.array(v, dtype=np.float32, order="C", copy=True)
    f = np.array(f, dtype=np.int32, order="C", copy=True)
    progress = progress or no_progress
    kept = workspace is not None  # a Builder's workspace outlives the build
    if not kept:  # a throw-away one: its buffers go back to the pool (layouts/memory.py) with it
        from .builders.workspace import Workspace

        workspace = Workspace()
    faults0 = _page_faults()
    with thread_limit(opts.n_threads):
        t0 = time.perf_counter()
        timer = PhaseTimer(progress)
        with timer.phase("references"):
            n = f.shape[0]
            refs = References(workspace.take("refs.lower", (n, 3)), workspace.take("refs.upper", (n, 3)),
                              workspace.take("refs.face", n, np.int32))
            face_references(v, f, out=refs)
        result = spec.fn(refs, Geometry(v, f), opts, progress, workspace=workspace)
        with timer.phase("compact"):
            nodes, leaf_refs = compact(result.pool, result.root, *result.refs, head=result.head)
            if kept:  # nothing the BVH holds may live in a workspace that is used again
                leaf_refs = tuple(np.array(a, copy=True) if workspace.owns(a) else a for a in leaf_refs)
        seconds = time.perf_counter() - t0
    faults1 = _page_faults()
    phases = {"references": timer.phases["references"], **result.phases, "compact": timer.phases["compact"]}
    stats = dict(result.stats)
    if faults0 is not None:
        stats["page_faults"] = faults1 - faults0
    if kept:
        stats["workspace_bytes"] = workspace.nbytes
    return BVH(v, f, nodes, leaf_refs[0], leaf_refs[1], leaf_refs[2], None, spec.name, opts.as_dict(),
               seconds, phases, stats)


class Builder:
    """A builder kept across builds, for meshes rebuilt again and again (an animation, frame by
    frame): its method and options are checked once, and its scratch memory (the references and
    the node pool, ``builders/workspace.py``) is allocated by the first build and reused by the
    next ones of a mesh of similar size, so they do not page-fault it in again.

    >>> builder = bonsai_bvh.Builder("bonsai", max_leaf_size=8)
    >>> for frame in frames:                       # doctest: +SKIP
    ...     bvh = builder.build(frame.vertices, faces)

    Parameters
    ----------
    method : str
        A registered builder (``bonsai_bvh.methods()``).
    options : BuildOptions, optional
        An options object of the method's class, instead of keyword options.
    **kwargs
        The method's options, checked as ``bonsai_bvh.build`` checks them.

    Each BVH it returns is independent of the builder and of the others (nothing it holds lives in
    the scratch memory). ``build`` is not reentrant: use one builder per thread.
    """

    def __init__(self, method: str = DEFAULT_METHOD, *, options: BuildOptions | None = None, **kwargs):
        from .builders.workspace import Workspace

        self._spec = get_builder(method)
        self.options = make_options(self._spec.options_cls, method, options, kwargs)
        self.workspace = Workspace()

    @property
    def method(self) -> str:
        return self._spec.name

    def build(self, vertices, faces=None, *, progress=None, check_finite: bool = True) -> BVH:
        """Build a BVH over the mesh (as ``bonsai_bvh.build``, with this builder's method and
        options and its scratch memory). ``stats()["builder"]`` reports ``page_faults`` and
        ``workspace_bytes``."""
        return _build(self._spec, self.options, vertices, faces, progress, check_finite, self.workspace)

    def __repr__(self) -> str:
        return f"Builder({self.method!r}, workspace={self.workspace.nbytes} bytes)"


def methods() -> list[str]:
    """Names of the registered builders."""
    from .registry import methods as _methods

    return _methods()


def method_options(method: str) -> type[BuildOptions]:
    """The options dataclass of ``method`` (``.describe()`` lists its fields and defaults)."""
    return get_builder(method).options_cls
