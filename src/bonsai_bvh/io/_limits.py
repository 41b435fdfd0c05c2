"""What one ``load_mesh`` call may read and build, and where referenced files may lie.

A :class:`Limits` travels with one call of ``load_mesh`` through every parser and every file the
mesh refers to (glTF buffers, instance files): the bytes read are counted against one shared
budget, the triangles and placements against the call's maxima, so that a small file cannot make
the loader allocate without bound. :func:`resolve_reference` confines referenced paths to the
referring file's folder.
"""

from __future__ import annotations

import gzip
import os
import re
import stat
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from ._common import FormatError

__all__ = ["Limits", "LimitExceeded", "resolve_reference", "read_bytes", "place", "DEFAULT_MAX_BYTES",
           "DEFAULT_MAX_TRIANGLES", "DEFAULT_MAX_INSTANCES", "MAX_NESTING", "JSON_FRACTION"]

#: Default ``max_bytes``: 512 MiB of file content (after decompression) per ``load_mesh`` call;
#: the largest test scene is 34 MB decompressed; parsing peaks at up to 16 times the bytes (30 for
#: ASCII PLY whose lists vary in length), so the default bounds a decompression bomb near 8 GB.
DEFAULT_MAX_BYTES = 1 << 29
#: Default ``max_triangles``: 2**25 = 33,554,432 triangles (the largest test scene has 2.9 M).
DEFAULT_MAX_TRIANGLES = 1 << 25
#: Default ``max_instances``: mesh placements (glTF nodes with a mesh, instance entries) per file.
DEFAULT_MAX_INSTANCES = 1_000_000
#: Instance files nested deeper than this (a.json -> b.json -> ...) are refused.
MAX_NESTING = 8
#: A JSON document (glTF, instance file) may hold at most ``max_bytes // JSON_FRACTION`` bytes:
#: Python's JSON objects take up to about 20 times their text.
JSON_FRACTION = 16

_CHUNK = 1 << 24
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
_DRIVE = re.compile(r"^[A-Za-z]:")


class LimitExceeded(FormatError):
    """A limit of :class:`Limits` would be passed; the message names it and its keyword."""


@dataclass
class _Budget:
    left: int


@dataclass
class Limits:
    """Limits of one ``load_mesh`` call (see ``load_mesh`` for their meaning).

    ``child(...)`` gives the limits for a file the mesh refers to: the same byte budget (shared),
    the triangles still allowed, and one more level of nesting.
    """

    max_bytes: int = DEFAULT_MAX_BYTES
    max_triangles: int = DEFAULT_MAX_TRIANGLES
    max_instances: int = DEFAULT_MAX_INSTANCES
    allow_outside: bool = False
    depth: int = 0
    budget: _Budget = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        if self.budget is None:
            self.budget = _Budget(self.max_bytes)

    def child(self, max_triangles: int) -> "Limits":
        return Limits(self.max_bytes, max_triangles, self.max_instances, self.allow_outside, self.depth + 1,
                      self.budget)

    def take_bytes(self, n: int, what: str) -> None:
        """Count ``n`` bytes of content against the budget; raise before it is passed."""
        if n > self.budget.left:
            raise LimitExceeded(f"{what} would take the bytes read past max_bytes={self.max_bytes:,} "
                                f"({_hint('max_bytes')})")
        self.budget.left -= n

    def check_json(self, n: int, what: str) -> None:
        cap = self.max_bytes // JSON_FRACTION
        if n > cap:
            raise LimitExceeded(f"{what} holds {n:,} bytes of JSON, more than max_bytes / {JSON_FRACTION} = {cap:,} "
                                f"({_hint('max_bytes')})")

    def check_triangles(self, n: int, what: str = "the mesh") -> None:
        if n > self.max_triangles:
            raise LimitExceeded(f"{what} would expand to {n:,} triangles, more than max_triangles="
                                f"{self.max_triangles:,} ({_hint('max_triangles')})")

    def check_instances(self, n: int, what: str) -> None:
        if n > self.max_instances:
            raise LimitExceeded(f"{what} places meshes {n:,} times, more than max_instances={self.max_instances:,} "
                                f"({_hint('max_instances')})")


def _hint(keyword: str) -> str:
    """How to raise a limit, in the library and on the command line."""
    return f"raise it with load_mesh(..., {keyword}=...) or --{keyword.replace('_', '-')} on the command line"


def resolve_reference(ref, referrer: Path, what: str, limits: Limits, *, uri: bool) -> Path:
    """The path of a file that ``referrer`` refers to, confined to ``referrer``'s folder.

    Parameters
    ----------
    ref : str
        The reference as written in the file: a glTF buffer ``uri`` (``uri=True``: percent-escapes
        are decoded first) or an instance file's ``file`` (a plain relative path).
    referrer : Path
        The file holding the reference; relative references start in its folder.
    what : str
        What the reference is, for messages (``"buffer 0's uri"``).
    limits : Limits
        ``limits.allow_outside`` lifts the confinement.

    Returns
    -------
    Path
        The resolved path of an existing regular file.

    Raises
    ------
    FormatError
        For a URI scheme (``http:``, ``file:`` ...), an absolute path, a ``..`` component or a
        symbolic link leading outside the folder (unless ``allow_outside``), a path that is not
        a regular file. The message never says whether a file outside the folder exists.
    FileNotFoundError
        For a missing file inside the folder (or anywhere, with ``allow_outside``).
    """
    if not isinstance(ref, str) or not ref:
        raise FormatError(f"{what} is not a non-empty string")
    text = unquote(ref) if uri else ref
    if "\x00" in text:
        raise FormatError(f"{what} contains a NUL character")
    if uri and _SCHEME.match(ref) and not _DRIVE.match(ref):
        raise FormatError(f"{what} names a URI scheme ({ref.split(':', 1)[0]!r}); only relative file paths and "
                          f"data: URIs are read")
    folder = referrer.parent
    parts = re.split(r"[\\/]", text)
    absolute = text.startswith(("/", "\\")) or _DRIVE.match(text) is not None
    if not limits.allow_outside:
        hint = f"only files inside the folder of {referrer.name} are read (allow_outside=True reads any)"
        if absolute:
            raise FormatError(f"{what} is an absolute path; {hint}")
        if ".." in parts:
            raise FormatError(f"{what} leaves the folder through '..'; {hint}")
    try:
        target = Path(text) if absolute else folder / Path(*[p for p in parts if p not in ("", ".")] or ["."])
        resolved = target.resolve()
        if not limits.allow_outside and not resolved.is_relative_to(folder.resolve()):
            raise FormatError(f"{what} leads outside the folder through a symbolic link; {hint}")
        info = resolved.stat()
    except FileNotFoundError:
        raise FileNotFoundError(2, f"{referrer}: {what} refers to a missing file", str(target)) from None
    except (OSError, RuntimeError) as exc:  # a symlink loop, a component that is a file, ...
        raise FormatError(f"{what} cannot be opened ({type(exc).__name__})") from None
    if not stat.S_ISREG(info.st_mode):
        raise FormatError(f"{what} is not a regular file")
    return resolved


def read_bytes(path: Path, gzipped: bool, limits: Limits, what: str) -> bytes:
    """The content of ``path`` (gunzipped when ``gzipped``), counted against ``limits``' byte budget.

    The size of a plain regular file is checked before reading; gzip data (and any stream) is
    read in chunks of 16 MiB and refused as soon as it passes the budget, so a decompression
    bomb costs at most the budget.

    Raises
    ------
    LimitExceeded
        When the content would pass the budget.
    FormatError
        When the gzip data cannot be decompressed.
    """
    if not gzipped:
        with open(path, "rb") as fh:
            info = os.fstat(fh.fileno())
            if stat.S_ISREG(info.st_mode):
                limits.take_bytes(info.st_size, what)
                data = fh.read(info.st_size + 1)
                if len(data) > info.st_size:  # grew while we read it
                    limits.take_bytes(len(data) - info.st_size, what)
                return data
            return _read_stream(fh, limits, what)
    try:
        with gzip.open(path, "rb") as stream:
            return _read_stream(stream, limits, what + " (decompressed)")
    except (OSError, EOFError, zlib.error) as exc:
        raise FormatError(f"cannot decompress the gzip data ({exc})") from None


def _read_stream(stream, limits: Limits, what: str) -> bytes:
    chunks, total = [], 0
    while True:
        room = limits.budget.left - total
        chunk = stream.read(min(_CHUNK, room + 1))
        if not chunk:
            break
        total += len(chunk)
        if total > limits.budget.left:
            raise LimitExceeded(f"{what} holds more than the {limits.budget.left:,} bytes left of max_bytes="
                                f"{limits.max_bytes:,} ({_hint('max_bytes')})")
        chunks.append(chunk)
    limits.take_bytes(total, what)
    return b"".join(chunks)


_GROUP_FLOATS = 1 << 23  # float64 temporaries of one group of placements: 64 MiB


def place(parts: list, mesh_of: np.ndarray, matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate transformed copies of meshes: the shared assembly of glTF nodes and instance files.

    Parameters
    ----------
    parts : list
        (vertices (V, 3) float, faces (F, 3) int) of each distinct mesh.
    mesh_of : (P,) int array
        Index into `parts` of each placement, in output order.
    matrices : (P, 4, 4) float64
        Row-major world matrices (``world = M @ [x, y, z, 1]``); a projective last row is
        honoured by dividing by ``w``; a mirroring matrix (negative determinant) reverses the
        winding of its copy.

    Returns
    -------
    vertices : (sum V, 3) float32
    faces : (sum F, 3) int64

    Each mesh's copies are transformed in float64, a group of copies at a time (64 MiB of
    temporaries), and written straight into the float32 result.

    Raises
    ------
    FormatError
        When a projective matrix sends a vertex to infinity (``w = 0``).
    """
    mesh_of = np.asarray(mesh_of, np.int64)
    sizes_v = np.array([p[0].shape[0] for p in parts], np.int64)
    sizes_f = np.array([p[1].shape[0] for p in parts], np.int64)
    n_v, n_f = sizes_v[mesh_of], sizes_f[mesh_of]
    v_at, f_at = np.cumsum(n_v) - n_v, np.cumsum(n_f) - n_f
    vertices = np.empty((int(n_v.sum()), 3), np.float32)
    faces = np.empty((int(n_f.sum()), 3), np.int64)
    if not mesh_of.size:
        return vertices, faces
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # non-finite results are refused later
        mirrored = np.linalg.det(matrices[:, :3, :3]) < 0
    projective = ~np.all(matrices[:, 3] == [0.0, 0.0, 0.0, 1.0], axis=1)
    order = np.argsort(mesh_of, kind="stable")
    bounds = np.flatnonzero(np.diff(mesh_of[order])) + 1
    with np.errstate(over="ignore", invalid="ignore"):
        for rows in np.split(order, bounds):
            v, f = parts[int(mesh_of[rows[0]])]
            v = np.asarray(v, np.float64)
            f = np.asarray(f, np.int64)
            step = max(1, _GROUP_FLOATS // max(3 * v.shape[0], 3 * f.shape[0], 1))
            for g in range(0, rows.size, step):
                sel = rows[g : g + step]
                m = matrices[sel]
                out = np.einsum("vj,pij->pvi", v, m[:, :3, :3]) + m[:, None, :3, 3]  # (p, V, 3)
                proj = projective[sel]
                if proj.any():
                    w = np.einsum("vj,pj->pv", v, m[proj, 3, :3]) + m[proj, 3, 3][:, None]
                    zero = ~(np.abs(w) > 0).all(axis=1)
                    if zero.any():
                        raise FormatError(f"placement {int(sel[proj][np.flatnonzero(zero)[0]])}: the matrix sends a "
                                          f"vertex to infinity (w = 0)")
                    out[proj] /= w[:, :, None]
                vertices[(v_at[sel][:, None] + np.arange(v.shape[0])).reshape(-1)] = out.reshape(-1, 3)
                del out
                tri = f[None, :, :] + v_at[sel][:, None, None]  # (p, F, 3)
                flip = mirrored[sel]
                if flip.any():
                    tri[flip] = tri[flip][:, :, ::-1]
                faces[(f_at[sel][:, None] + np.arange(f.shape[0])).reshape(-1)] = tri.reshape(-1, 3)
    return vertices, faces
