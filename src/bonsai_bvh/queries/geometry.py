"""Hit positions and geometric normals as arrays, computed in compiled code.

``hit_points(mesh, face, u, v)`` interpolates the face's vertices with the hit's barycentric
coordinates, ``P = (1 - u - v) v0 + u v1 + v v2`` (a point on the triangle, unlike ``o + t d``,
which rounding moves off it); ``face_normals(mesh, face)`` is ``(v1 - v0) x (v2 - v0)`` (the
winding's side, unit length unless asked otherwise; zero for a degenerate face). Rows whose face
is -1 (a miss) are NaN. Sums are formed in float64 and rounded once to float32.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .. import _validate
from ..kernels.jit import parallel_kernel


@parallel_kernel
def _points(vertices, faces, face, u, v, out):
    for i in prange(face.shape[0]):
        f = face[i]
        if f < 0:
            for k in range(3):
                out[i, k] = np.nan
            continue
        uu = np.float64(u[i])
        vv = np.float64(v[i])
        ww = 1.0 - uu - vv
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        for k in range(3):
            out[i, k] = np.float32(ww * np.float64(vertices[a, k]) + uu * np.float64(vertices[b, k])
                                   + vv * np.float64(vertices[c, k]))


@parallel_kernel
def _normals(vertices, faces, face, normalize, out):
    for i in prange(face.shape[0]):
        f = face[i]
        if f < 0:
            for k in range(3):
                out[i, k] = np.nan
            continue
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        e1x = np.float64(vertices[b, 0]) - vertices[a, 0]
        e1y = np.float64(vertices[b, 1]) - vertices[a, 1]
        e1z = np.float64(vertices[b, 2]) - vertices[a, 2]
        e2x = np.float64(vertices[c, 0]) - vertices[a, 0]
        e2y = np.float64(vertices[c, 1]) - vertices[a, 1]
        e2z = np.float64(vertices[c, 2]) - vertices[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if normalize:
            ln = np.sqrt(nx * nx + ny * ny + nz * nz)
            if ln > 0.0:
                nx /= ln
                ny /= ln
                nz /= ln
        out[i, 0] = np.float32(nx)
        out[i, 1] = np.float32(ny)
        out[i, 2] = np.float32(nz)


def _mesh_arrays(mesh):
    if not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
        raise TypeError(f"mesh must be a BVH or a mesh with 'vertices' and 'faces', got {type(mesh).__name__}")
    if hasattr(mesh, "prim_ids") and hasattr(mesh, "nodes"):  # a BVH: its arrays are already checked
        return mesh.vertices, mesh.faces
    return _validate.as_mesh_arrays(mesh.vertices, mesh.faces)


def _face_ids(face, n_faces):
    f = np.ascontiguousarray(face, dtype=np.int32)
    if f.ndim != 1:
        raise ValueError(f"face must have shape (n,), got {f.shape}")
    if f.size and (f.max() >= n_faces or f.min() < -1):
        raise ValueError(f"face ids must be in [-1, {n_faces - 1}] for this mesh, got {int(f.min())}..{int(f.max())}")
    return f


def hit_points(mesh, face, u, v) -> np.ndarray:
    """``(n, 3)`` float32 positions ``(1 - u - v) v0 + u v1 + v v2`` of hits ``(face, u, v)`` on
    ``mesh`` (a BVH or anything with ``vertices`` and ``faces``); NaN rows where ``face == -1``."""
    vert, faces = _mesh_arrays(mesh)
    f = _face_ids(face, faces.shape[0])
    uu = np.ascontiguousarray(u, dtype=np.float32)
    vv = np.ascontiguousarray(v, dtype=np.float32)
    if uu.shape != f.shape or vv.shape != f.shape:
        raise ValueError(f"face, u and v must have the same shape, got {f.shape}, {uu.shape}, {vv.shape}")
    out = np.empty((f.shape[0], 3), np.float32)
    _points(vert, faces, f, uu, vv, out)
    return out


def face_normals(mesh, face, normalize: bool = True) -> np.ndarray:
    """``(n, 3)`` float32 geometric normals ``(v1 - v0) x (v2 - v0)`` of ``face`` on ``mesh``
    (unit length when ``normalize``; zero for a degenerate face); NaN rows where ``face == -1``."""
    vert, faces = _mesh_arrays(mesh)
    f = _face_ids(face, faces.shape[0])
    out = np.empty((f.shape[0], 3), np.float32)
    _normals(vert, faces, f, bool(normalize), out)
    return out
