"""Mesh file loading: :func:`load_mesh` reads a file into a validated :class:`~bonsai_bvh.mesh.Mesh`.

The format is chosen by the file's suffix, case-insensitively:

=================  ===============================================================
suffix             format
=================  ===============================================================
``.obj``           Wavefront OBJ (``v`` / ``f`` records)
``.ply``           Stanford PLY, ASCII or binary (either byte order)
``.stl``           STL, ASCII or binary (identical corners welded)
``.off``           Object File Format (also COFF / NOFF ... headers)
``.gltf``/``.glb`` glTF 2.0, every triangle primitive of the default scene, in world space
``.json``          scene instances: ``{"instances": [{"file": ..., "matrix": 4x4}, ...]}``
=================  ===============================================================

Any of them may carry a further ``.gz`` suffix (``bunny.obj.gz``) and is then gunzipped first.
Polygons are fan-triangulated. Parsing is vectorised with numpy, so files of millions of
triangles load in about a second.

Errors: a missing file raises ``FileNotFoundError``; anything else that prevents a usable mesh
(unknown suffix, truncated or corrupt content, no triangles, an index out of range, a non-finite
coordinate) raises :class:`MeshLoadError`, a ``ValueError`` whose message names the file and the
reason. A file that would expand past a limit raises :class:`MeshLimitError` (a
``MeshLoadError``) before it is expanded.

Hostile files: files referred to by a file (glTF buffers, instance files) are read only from the
referring file's folder unless ``allow_outside=True``; what a file expands to (bytes after
decompression, triangles, mesh placements) is counted before it is expanded and bounded by
``max_bytes``, ``max_triangles`` and ``max_instances``.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..mesh import Mesh
from ._common import FormatError
from ._limits import (DEFAULT_MAX_BYTES, DEFAULT_MAX_INSTANCES, DEFAULT_MAX_TRIANGLES, MAX_NESTING, LimitExceeded,
                      Limits, read_bytes)
from .errors import MeshLimitError, MeshLoadError
from .gltf import parse_glb, parse_gltf
from .instances import parse_instances
from .obj import parse_obj
from .off import parse_off
from .ply import parse_ply
from .stl import parse_stl

__all__ = ["MeshLoadError", "MeshLimitError", "SUPPORTED_SUFFIXES", "load_mesh", "DEFAULT_MAX_BYTES",
           "DEFAULT_MAX_TRIANGLES", "DEFAULT_MAX_INSTANCES"]

#: ``parser(data, path, limits) -> (vertices (V, 3), faces (F, 3))``
Parser = Callable[[bytes, Path, Limits], "tuple[np.ndarray, np.ndarray]"]

_PARSERS: dict[str, Parser] = {
    ".obj": parse_obj,
    ".ply": parse_ply,
    ".stl": parse_stl,
    ".off": parse_off,
    ".gltf": parse_gltf,
    ".glb": parse_glb,
    ".json": lambda data, path, limits: parse_instances(data, path, _load, limits),
}

#: File suffixes :func:`load_mesh` understands; each may be followed by ``.gz``.
SUPPORTED_SUFFIXES: tuple[str, ...] = tuple(_PARSERS)

_INT32_MAX = np.iinfo(np.int32).max


def _format_of(path: Path) -> tuple[str, bool]:
    """(format suffix, gzipped?) of a path, lower-cased: ``bunny.OBJ.gz`` -> (".obj", True)."""
    suffixes = [s.lower() for s in path.suffixes]
    gzipped = bool(suffixes) and suffixes[-1] == ".gz"
    if gzipped:
        suffixes = suffixes[:-1]
    return (suffixes[-1] if suffixes else ""), gzipped


def _read(path: Path, gzipped: bool, limits: Limits) -> bytes:
    data = read_bytes(path, gzipped, limits, "the file")
    if not gzipped and data[:2] == b"\x1f\x8b" and path.suffix.lower() in (".obj", ".ply", ".off", ".gltf", ".json"):
        raise FormatError("the file is gzip-compressed but its name does not end in .gz")
    return data


def _validate(path: Path, vertices: np.ndarray, faces: np.ndarray, limits: Limits) -> Mesh:
    """Convert to the Mesh dtypes/layout and check it (every face index valid, finite, non-empty)."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshLoadError(path, f"internal error: got vertices {vertices.shape}, faces {faces.shape}")
    if faces.shape[0] == 0:
        raise MeshLoadError(path, "the file contains no triangles")
    limits.check_triangles(int(faces.shape[0]), "the file")
    n = vertices.shape[0]
    if n > _INT32_MAX:
        raise MeshLoadError(path, f"{n} vertices do not fit 32-bit indices")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= n:
        bad = lo if lo < 0 else hi
        raise MeshLoadError(path, f"a face refers to vertex {bad}, but there are only {n} vertices")
    with np.errstate(over="ignore", invalid="ignore"):
        vertices32 = np.ascontiguousarray(vertices, dtype=np.float32)
    finite = np.isfinite(vertices32).all(axis=1)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        raise MeshLoadError(
            path, f"vertex {first} has a non-finite (or float32-overflowing) coordinate {vertices[first].tolist()}"
        )
    return Mesh(vertices32, np.ascontiguousarray(faces, dtype=np.int32), path.name)


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def load_mesh(path: str | os.PathLike[str], *, allow_outside: bool = False, max_bytes: int = DEFAULT_MAX_BYTES,
              max_triangles: int = DEFAULT_MAX_TRIANGLES, max_instances: int = DEFAULT_MAX_INSTANCES) -> Mesh:
    """Load a triangle mesh file.

    Parameters
    ----------
    path : str or os.PathLike
        A file whose name ends in one of :data:`SUPPORTED_SUFFIXES`, optionally followed by
        ``.gz`` (suffixes are case-insensitive).
    allow_outside : bool, default False
        Whether files that `path` refers to (external glTF buffers, instance files, and what
        they refer to) may lie outside the referring file's folder. By default such a reference
        must be a relative path without ``..`` that stays inside that folder, symbolic links
        included; URI schemes other than ``data:`` are never read.
    max_bytes : int, default 2**30 (1 GiB)
        Most bytes of file content read in all, after decompression, summed over `path` and
        every file it refers to (and zero-filled glTF accessors). A JSON document (glTF,
        instance file) may be at most ``max_bytes // 16`` bytes. Peak memory while parsing is a
        multiple of the bytes read: at worst (millions of very short lines) about 16 times for
        OBJ, OFF and ASCII PLY, 30 times for ASCII PLY whose lists vary in length, 4 to 8 times
        for the binary formats.
    max_triangles : int, default 2**25 (33,554,432)
        Most triangles of the mesh, counted before they are built (declared counts, glTF
        accessor counts times placements, instance files times their triangles).
    max_instances : int, default 1,000,000
        Most mesh placements of one file: glTF nodes with a mesh, counted through the node graph
        before it is walked (a node listed as the child of several nodes counts each time), or
        entries of an instance file. Instance files nest at most 8 deep.

    Returns
    -------
    Mesh
        ``vertices`` (V, 3) float32 and ``faces`` (F, 3) int32, both C-contiguous, every index in
        ``[0, V)``, every coordinate finite, ``1 <= F <= max_triangles``; ``name`` is the file
        name.

    Raises
    ------
    FileNotFoundError
        If `path` (or a file it refers to inside its folder: an instance file, an external glTF
        buffer) does not exist; the message contains the missing path.
    MeshLimitError
        If the file would pass `max_bytes`, `max_triangles` or `max_instances` (the message
        names the limit and the keyword), or memory runs out while loading it.
    MeshLoadError
        If the suffix is not supported (the message lists the supported ones), or the content is
        truncated, corrupt, or holds no triangles, or fails validation, or it refers to a file
        outside its folder without `allow_outside`.
    ValueError
        If a limit is not a positive integer.

    Examples
    --------
    >>> mesh = load_mesh("scenes/bunny.obj.gz")  # doctest: +SKIP
    >>> mesh.n_triangles  # doctest: +SKIP
    69451
    """
    limits = Limits(_positive_int(max_bytes, "max_bytes"), _positive_int(max_triangles, "max_triangles"),
                    _positive_int(max_instances, "max_instances"), bool(allow_outside))
    return _load(Path(path), limits)


def _load(path: Path, limits: Limits) -> Mesh:
    """``load_mesh`` under given limits; instance files call it for the files they place."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise FileNotFoundError(errno.ENOENT, "mesh file not found", str(path)) from None
    except OSError as exc:
        raise MeshLoadError(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    if stat.S_ISDIR(info.st_mode):
        raise MeshLoadError(path, "is a directory, not a mesh file")
    suffix, gzipped = _format_of(path)
    parser = _PARSERS.get(suffix)
    if parser is None:
        shown = suffix or "(none)"
        listed = ", ".join(SUPPORTED_SUFFIXES)
        raise MeshLoadError(path, f"unsupported file suffix {shown!r}; supported: {listed} (each optionally + .gz)")
    if suffix == ".json" and limits.depth >= MAX_NESTING:
        raise MeshLoadError(path, f"instance files nest more than {MAX_NESTING} deep")
    try:
        data = _read(path, gzipped, limits)
        vertices, faces = parser(data, path, limits)
        del data
        return _validate(path, vertices, faces, limits)
    except (MeshLoadError, FileNotFoundError):
        raise
    except LimitExceeded as exc:
        raise MeshLimitError(path, str(exc)) from None
    except FormatError as exc:
        raise MeshLoadError(path, str(exc)) from None
    except MemoryError:
        raise MeshLimitError(path, "not enough memory to load the file (lower limits such as max_bytes or "
                                   "max_triangles refuse it earlier)") from None
    except RecursionError:
        raise MeshLoadError(path, "the file is nested too deeply to parse") from None
    except KeyError as exc:
        raise MeshLoadError(path, f"a required field {exc} is missing") from None
    except OSError as exc:
        raise MeshLoadError(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    except Exception as exc:  # noqa: BLE001 - any other parse failure means corrupt content
        raise MeshLoadError(path, f"corrupt or unsupported content ({type(exc).__name__}: {exc})") from exc
