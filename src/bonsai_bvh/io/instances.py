"""Scene-instance files: a JSON list of mesh files, each placed with a 4x4 matrix.

Format::

    {"instances": [{"file": "crytek_sponza.ply.gz", "matrix": [[1,0,0,0], [0,1,0,0], [0,0,1,0], [0,0,0,1]]},
                   {"file": "dragon_vrip.ply.gz",   "matrix": [[...], [...], [...], [...]]}]}

``file`` is a relative path inside the JSON file's folder (any format ``load_mesh`` reads,
including other instance files, nested at most 8 deep; ``load_mesh(..., allow_outside=True)``
also reads absolute paths and paths through ``..``); ``matrix`` is row-major and optional
(identity), applied as ``world = M @ [x, y, z, 1]`` (a projective last row is honoured by dividing
by ``w``). The instances are concatenated in order with their face indices offset. Each distinct
file is loaded once however many instances use it. Where a matrix mirrors (negative determinant)
the triangle winding is reversed so that orientation is kept. Other keys in the JSON are ignored.

Limits: the entries count against ``max_instances``; every placed file's triangles count
against ``max_triangles`` before its copy is made, and a file placed by this one is loaded with
only the triangles still allowed, so a chain of files that multiply each other stops at the
limit, not at the memory's end.
"""

from __future__ import annotations

import contextvars
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..mesh import Mesh
from ._common import FormatError
from ._limits import Limits, place, resolve_reference
from .errors import MeshLimitError, MeshLoadError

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
    data: bytes, path: Path, load: Callable[[Path, Limits], Mesh], limits: Limits | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Parse a scene-instance JSON file and assemble its instances.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) JSON file.
    path : Path
        The JSON file's path; instance files are resolved relative to its folder.
    load : callable
        ``load(path, limits) -> Mesh`` for the instance files (``bonsai_bvh.io._load``).
    limits : Limits, optional
        The call's limits (default: ``load_mesh``'s defaults).

    Returns
    -------
    vertices : (V, 3) float64
        World-space positions of all instances, concatenated.
    faces : (F, 3) int64

    Raises
    ------
    FormatError
        On invalid JSON, a bad matrix, a file that includes itself, a file outside the folder;
        ``LimitExceeded`` (a FormatError) when a limit would be passed.
    FileNotFoundError
        If an instance file inside the folder does not exist (the message names it and this JSON file).
    MeshLoadError
        If an instance file cannot be loaded (the message names both files); ``MeshLimitError``
        when it passes a limit.
    """
    limits = limits or Limits()
    limits.check_json(len(data), "the instance file")
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"not valid JSON ({exc})") from None
    instances = doc.get("instances") if isinstance(doc, dict) else None
    if not isinstance(instances, list):
        raise FormatError("expected a JSON object with an 'instances' list")
    limits.check_instances(len(instances), "the instance file")
    me = path.resolve()
    active = _ACTIVE.get()
    if me in active:
        raise FormatError("the instance file includes itself (directly or through other files)")
    token = _ACTIVE.set(active + (me,))
    try:
        return _assemble(instances, path, load, limits)
    finally:
        _ACTIVE.reset(token)


def _assemble(instances: list, path: Path, load, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    meshes: dict[Path, Mesh] = {}
    placed: list[tuple[Path, np.ndarray]] = []
    total = 0
    for i, inst in enumerate(instances):
        where = f"instance {i}"
        if not isinstance(inst, dict) or not isinstance(inst.get("file"), str):
            raise FormatError(f"{where} has no 'file' string")
        matrix = _matrix(inst.get("matrix"), where)
        file = resolve_reference(inst["file"], path, f"{where}'s file", limits, uri=False)
        if file not in meshes:
            try:
                meshes[file] = load(file, limits.child(limits.max_triangles - total))
            except MeshLimitError as exc:
                raise MeshLimitError(path, f"{where} ({inst['file']}): {exc.reason}") from None
            except MeshLoadError as exc:
                raise MeshLoadError(path, f"{where} ({inst['file']}): {exc}") from exc
        total += meshes[file].n_triangles
        limits.check_triangles(total, f"the instances up to {where}")
        placed.append((file, matrix))
    if not placed:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    code = {f: i for i, f in enumerate(meshes)}
    parts = [(mesh.vertices, mesh.faces) for mesh in meshes.values()]
    try:
        return place(parts, np.array([code[f] for f, _ in placed], np.int64), np.stack([m for _, m in placed]))
    except FormatError as exc:  # "placement k" is instance k here
        raise FormatError(str(exc).replace("placement", "instance", 1)) from None
