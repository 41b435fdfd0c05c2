"""Vectorised helpers shared by the format parsers: number parsing, token bookkeeping, polygons.

Parsers raise :class:`FormatError` (a plain ``ValueError``) with a reason only; ``load_mesh`` adds
the path and re-raises it as :class:`~bonsai_bvh.io.errors.MeshLoadError`.
"""

from __future__ import annotations

import re
import warnings

import numpy as np

__all__ = [
    "FormatError",
    "parse_numbers",
    "token_starts",
    "line_token_counts",
    "fan_triangulate",
    "weld_vertices",
    "describe_token",
]

_NUMBER = re.compile(rb"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(nan|inf|infinity)", re.I)
_TOKEN = re.compile(rb"[^\x00-\x20]+")


class FormatError(ValueError):
    """The content of a file does not follow its format; the message is the reason only."""


def describe_token(token: bytes, limit: int = 24) -> str:
    """Return a short printable rendering of a (possibly binary) token for error messages."""
    text = token[:limit].decode("latin-1")
    text = "".join(ch if ch.isprintable() else "?" for ch in text)
    return repr(text + ("..." if len(token) > limit else ""))


def parse_numbers(text: bytes, dtype: type | np.dtype, what: str) -> np.ndarray:
    """Parse whitespace-separated numbers with one C-level pass.

    Parameters
    ----------
    text : bytes
        ASCII numbers separated by any whitespace (spaces, tabs, newlines).
    dtype : numpy dtype
        ``np.float64`` for coordinates, ``np.int64`` for indices and counts.
    what : str
        What the numbers are, for the error message (e.g. ``"vertex coordinates"``).

    Returns
    -------
    (N,) ndarray of `dtype`

    Raises
    ------
    FormatError
        If a token is not a number of that kind; the message quotes the first bad token.
    """
    if not text.strip():
        return np.empty(0, dtype)
    try:
        with warnings.catch_warnings():  # numpy < 2 only warns (and stops early) on a bad token
            warnings.simplefilter("error", DeprecationWarning)
            return np.fromstring(text, dtype=dtype, sep=" ")
    except (ValueError, DeprecationWarning):
        pass
    integral = np.dtype(dtype).kind in "iu"
    for match in _TOKEN.finditer(text):
        token = match.group()
        ok = token.lstrip(b"+-").isdigit() if integral else _NUMBER.fullmatch(token) is not None
        if not ok:
            raise FormatError(f"{what}: {describe_token(token)} is not a number") from None
    raise FormatError(f"{what}: could not parse the numbers") from None


def token_starts(text: bytes) -> np.ndarray:
    """Byte offsets of the starts of whitespace-separated tokens.

    Parameters
    ----------
    text : bytes

    Returns
    -------
    (T,) int64
        Offset of the first byte of each token; bytes ``<= 0x20`` count as whitespace.
    """
    buf = np.frombuffer(text, np.uint8)
    if buf.size == 0:
        return np.empty(0, np.int64)
    ws = buf <= 32
    starts = np.flatnonzero(ws[:-1] & ~ws[1:]) + 1
    if not ws[0]:
        starts = np.concatenate([np.zeros(1, starts.dtype), starts])
    return starts.astype(np.int64, copy=False)


def line_token_counts(text: bytes, n_lines: int, starts: np.ndarray | None = None) -> np.ndarray:
    """Number of whitespace-separated tokens on each ``\\n``-separated line.

    Parameters
    ----------
    text : bytes
        ``n_lines`` lines joined with ``b"\\n"`` (no trailing newline needed).
    n_lines : int
    starts : (T,) int64, optional
        ``token_starts(text)`` if already computed.

    Returns
    -------
    (n_lines,) int64
    """
    if starts is None:
        starts = token_starts(text)
    if starts.size == 0:
        return np.zeros(n_lines, np.int64)
    newlines = np.flatnonzero(np.frombuffer(text, np.uint8) == 10)
    line_of_token = np.searchsorted(newlines, starts)
    if line_of_token[-1] >= n_lines:
        raise FormatError("internal error: more lines than expected")
    return np.bincount(line_of_token, minlength=n_lines).astype(np.int64, copy=False)


def fan_triangulate(counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Split polygons into triangle fans ``(p0, p[i], p[i+1])``.

    Parameters
    ----------
    counts : (P,) integer array
        Number of corners of each polygon; polygons with fewer than 3 corners yield nothing.
    flat : (sum(counts),) integer array
        The corner indices of all polygons, one after the other.

    Returns
    -------
    (F, 3) int64
        ``F = sum(max(counts - 2, 0))`` triangles, in polygon order.
    """
    counts = np.asarray(counts, np.int64)
    flat = np.asarray(flat, np.int64)
    if int(counts.sum()) != flat.size:
        raise FormatError("polygon corner counts do not match the number of indices")
    if counts.size and bool((counts == 3).all()):
        return flat.reshape(-1, 3)
    starts = np.cumsum(counts) - counts
    n_tri = np.maximum(counts - 2, 0)
    total = int(n_tri.sum())
    poly = np.repeat(np.arange(counts.size), n_tri)
    k = np.arange(total) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    first = starts[poly]
    return np.stack([flat[first], flat[first + k + 1], flat[first + k + 2]], axis=1)


def weld_vertices(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertex positions (``-0.0`` and ``0.0`` count as equal).

    Parameters
    ----------
    corners : (N, 3) float32
        Polygon corners, e.g. three per triangle (a "triangle soup").

    Returns
    -------
    vertices : (V, 3) float32
        The distinct positions.
    inverse : (N,) int64
        Index into `vertices` of each corner.
    """
    corners = np.ascontiguousarray(corners, np.float32) + np.float32(0.0)  # -0.0 -> 0.0
    keys = corners.view(np.dtype((np.void, 12))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return corners[first], inverse.reshape(-1).astype(np.int64)
