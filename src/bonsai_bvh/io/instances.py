"""Scene-instance files: a JSON list of mesh files, each placed with a 4x4 matrix.

Format::

    {"instances": [{"file": "crytek_sponza.ply.gz", "matrix": [[1,0,0,0], [0,1,0,0], [0,0,1,0], [0,0,0,1]]},
                   {"file": "dragon_vrip.ply.gz",   "matrix": [[...], [...], [...], [...]]}]}

``file`` is relative to the JSON file's folder (any format ``load_mesh`` reads, including other
instance files); ``matrix`` is row-major and optional (identity), applied as
``world = M @ [x, y, z, 1]`` (a projective last row is honoured by dividing by ``w``). The
instances are concatenated in order with their face indices offset. Each distinct file is loaded
once however many instances use it. Where a matrix mirrors (negative determinant) the triangle
winding is reversed so that orientation is kept. Other keys in the JSON are ignored.
"""

from __future__ import annotations

import contextvars
import errno
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..mesh import Mesh
from ._common import FormatError
from .errors import MeshLoadError

__all__ = ["parse_instances"]

# the instance files being loaded on this thread / task, to report a file that includes itself
_ACTIVE: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("bonsai_bvh_instances", default=())


def _matrix(raw, where: str) -> np.ndarray:
    if raw is None:
        return np.eye(4)
    try:
        m = np.asarray(raw, np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{where}: 'matrix' is not a 4x4 list of numbers") from None
    if m.shape == (16,):
        m = m.reshape(4, 4)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise FormatError(f"{where}: 'matrix' must be 4x4 finite numbers (got shape {m.shape})")
    return m


def parse_instances(
    data: bytes, path: Path, load: Callable[[Path], Mesh]
) -> tuple[np.ndarray, np.ndarray]:
    """Parse a scene-instance JSON file and assemble its instances.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) JSON file.
    path : Path
        The JSON file's path; instance files are resolved relative to its folder.
    load : callable
        ``load(path) -> Mesh`` for the instance files (``bonsai_bvh.io.load_mesh``).

    Returns
    -------
    vertices : (V, 3) float64
        World-space positions of all instances, concatenated.
    faces : (F, 3) int64

    Raises
    ------
    FormatError
        On invalid JSON, a bad matrix, or a file that includes itself.
    FileNotFoundError
        If an instance file does not exist (the message names it and this JSON file).
    MeshLoadError
        If an instance file cannot be loaded (the message names both files).
    """
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"not valid JSON ({exc})") from None
    instances = doc.get("instances") if isinstance(doc, dict) else None
    if not isinstance(instances, list):
        raise FormatError("expected a JSON object with an 'instances' list")
    me = path.resolve()
    active = _ACTIVE.get()
    if me in active:
        raise FormatError("the instance file includes itself (directly or through other files)")
    token = _ACTIVE.set(active + (me,))
    try:
        return _assemble(instances, path, load)
    finally:
        _ACTIVE.reset(token)


def _assemble(instances: list, path: Path, load: Callable[[Path], Mesh]) -> tuple[np.ndarray, np.ndarray]:
    meshes: dict[Path, Mesh] = {}
    vertices, faces, offset = [], [], 0
    for i, inst in enumerate(instances):
        where = f"instance {i}"
        if not isinstance(inst, dict) or not isinstance(inst.get("file"), str):
            raise FormatError(f"{where} has no 'file' string")
        matrix = _matrix(inst.get("matrix"), where)
        file = (path.parent / inst["file"]).resolve()
        if file not in meshes:
            if not file.is_file():
                raise FileNotFoundError(errno.ENOENT, f"{path}: {where} refers to a missing file", str(file))
            try:
                meshes[file] = load(file)
            except MeshLoadError as exc:
                raise MeshLoadError(path, f"{where} ({inst['file']}): {exc}") from exc
        mesh = meshes[file]
        v = mesh.vertices.astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
        if not np.array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0]):
            w = mesh.vertices.astype(np.float64) @ matrix[3, :3] + matrix[3, 3]
            if not (np.abs(w) > 0).all():
                raise FormatError(f"{where}: the matrix sends a vertex to infinity (w = 0)")
            v /= w[:, None]
        tri = mesh.faces[:, ::-1] if np.linalg.det(matrix[:3, :3]) < 0 else mesh.faces
        vertices.append(v)
        faces.append(tri.astype(np.int64) + offset)
        offset += v.shape[0]
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(vertices), np.concatenate(faces)
