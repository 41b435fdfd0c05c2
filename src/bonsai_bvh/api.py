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
    v, f = _validate.as_mesh_arrays(vertices, faces, check_finite=check_finite)
    # the BVH keeps private copies: later edits of the caller's arrays cannot desynchronise it
    v = np.array(v, dtype=np.float32, order="C", copy=True)
    f = np.array(f, dtype=np.int32, order="C", copy=True)
    progress = progress or no_progress
    with thread_limit(opts.n_threads):
        t0 = time.perf_counter()
        timer = PhaseTimer(progress)
        with timer.phase("references"):
            refs = References(*face_references(v, f))
        result = spec.fn(refs, Geometry(v, f), opts, progress)
        with timer.phase("compact"):
            nodes, leaf_refs, depth = compact(result.pool, result.root, *result.refs, head=result.head)
        seconds = time.perf_counter() - t0
    phases = {"references": timer.phases["references"], **result.phases, "compact": timer.phases["compact"]}
    return BVH(v, f, nodes, leaf_refs[0], leaf_refs[1], leaf_refs[2], depth, method, opts.as_dict(),
               seconds, phases, result.stats)


def methods() -> list[str]:
    """Names of the registered builders."""
    from .registry import methods as _methods

    return _methods()


def method_options(method: str) -> type[BuildOptions]:
    """The options dataclass of ``method`` (``.describe()`` lists its fields and defaults)."""
    return get_builder(method).options_cls
