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
reason.
"""

from __future__ import annotations

import errno
import gzip
import os
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..mesh import Mesh
from ._common import FormatError
from .errors import MeshLoadError
from .gltf import parse_glb, parse_gltf
from .instances import parse_instances
from .obj import parse_obj
from .off import parse_off
from .ply import parse_ply
from .stl import parse_stl

__all__ = ["MeshLoadError", "SUPPORTED_SUFFIXES", "load_mesh"]

Parser = Callable[[bytes, Path], "tuple[np.ndarray, np.ndarray]"]

_PARSERS: dict[str, Parser] = {
    ".obj": parse_obj,
    ".ply": parse_ply,
    ".stl": parse_stl,
    ".off": parse_off,
    ".gltf": parse_gltf,
    ".glb": parse_glb,
    ".json": lambda data, path: parse_instances(data, path, load_mesh),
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


def _read(path: Path, gzipped: bool) -> bytes:
    if not gzipped:
        data = path.read_bytes()
        if data[:2] == b"\x1f\x8b" and path.suffix.lower() in (".obj", ".ply", ".off", ".gltf", ".json"):
            raise MeshLoadError(path, "the file is gzip-compressed but its name does not end in .gz")
        return data
    try:
        with gzip.open(path, "rb") as stream:
            return stream.read()
    except (OSError, EOFError, zlib.error) as exc:
        raise MeshLoadError(path, f"cannot decompress the gzip data ({exc})") from None


def _validate(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """Convert to the Mesh dtypes/layout and check it (every face index valid, finite, non-empty)."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshLoadError(path, f"internal error: got vertices {vertices.shape}, faces {faces.shape}")
    if faces.shape[0] == 0:
        raise MeshLoadError(path, "the file contains no triangles")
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


def load_mesh(path: str | os.PathLike[str]) -> Mesh:
    """Load a triangle mesh file.

    Parameters
    ----------
    path : str or os.PathLike
        A file whose name ends in one of :data:`SUPPORTED_SUFFIXES`, optionally followed by
        ``.gz`` (suffixes are case-insensitive).

    Returns
    -------
    Mesh
        ``vertices`` (V, 3) float32 and ``faces`` (F, 3) int32, both C-contiguous, every index in
        ``[0, V)``, every coordinate finite, ``F >= 1``; ``name`` is the file name.

    Raises
    ------
    FileNotFoundError
        If `path` (or a file it refers to: an instance file, an external glTF buffer) does not
        exist; the message contains the missing path.
    MeshLoadError
        If the suffix is not supported (the message lists the supported ones), or the content is
        truncated, corrupt, or holds no triangles, or fails validation.

    Examples
    --------
    >>> mesh = load_mesh("scenes/bunny.obj.gz")  # doctest: +SKIP
    >>> mesh.n_triangles  # doctest: +SKIP
    69451
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "mesh file not found", str(path))
    if path.is_dir():
        raise MeshLoadError(path, "is a directory, not a mesh file")
    suffix, gzipped = _format_of(path)
    parser = _PARSERS.get(suffix)
    if parser is None:
        shown = suffix or "(none)"
        listed = ", ".join(SUPPORTED_SUFFIXES)
        raise MeshLoadError(path, f"unsupported file suffix {shown!r}; supported: {listed} (each optionally + .gz)")
    data = _read(path, gzipped)
    try:
        vertices, faces = parser(data, path)
    except (MeshLoadError, FileNotFoundError):
        raise
    except FormatError as exc:
        raise MeshLoadError(path, str(exc)) from None
    except RecursionError:
        raise MeshLoadError(path, "the file is nested too deeply to parse") from None
    except KeyError as exc:
        raise MeshLoadError(path, f"a required field {exc} is missing") from None
    except MemoryError:
        raise MeshLoadError(path, "not enough memory to parse the file (corrupt sizes?)") from None
    except Exception as exc:  # noqa: BLE001 - any other parse failure means corrupt content
        raise MeshLoadError(path, f"corrupt or unsupported content ({type(exc).__name__}: {exc})") from exc
    return _validate(path, vertices, faces)
