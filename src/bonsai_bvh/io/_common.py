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
    "scan_lines",
    "select_lines",
    "whole_indices",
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


def whole_indices(values: np.ndarray, what: str) -> np.ndarray:
    """Numbers parsed as floats that must be integers (indices, counts), as int64.

    Refuses fractions, non-finite values and magnitudes over 2**53 (where a float64 is no
    longer exact), so that the cast never truncates or overflows silently.

    Raises
    ------
    FormatError
        Naming `what` and the first bad value.
    """
    values = np.asarray(values, np.float64)
    bad = ~(np.isfinite(values) & (np.abs(values) <= 2.0**53))
    if not bad.any():
        bad = values != np.round(values)
    if bad.any():
        raise FormatError(f"{what}: {describe_token(repr(float(values[bad][0])).encode())} is not an integer")
    return values.astype(np.int64)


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
    buf = np.frombuffer(text, np.uint8)
    if buf.size == 0:
        return np.zeros(n_lines, np.int64)
    if starts is not None:
        newlines = np.flatnonzero(buf == 10)
        line_of_token = np.searchsorted(newlines, starts)
        if line_of_token.size and line_of_token[-1] >= n_lines:
            raise FormatError("internal error: more lines than expected")
        return np.bincount(line_of_token, minlength=n_lines).astype(np.int64, copy=False)
    # without the token offsets: one bool a byte and one offset a line, no array a token
    solid = buf > 32
    first = solid.copy()
    first[1:] &= ~solid[:-1]
    del solid
    line_at = np.concatenate([np.zeros(1, np.int64), np.flatnonzero(buf == 10) + 1])
    line_at = line_at[line_at < buf.size]
    if line_at.size > n_lines:
        raise FormatError("internal error: more lines than expected")
    counts = np.add.reduceat(first, line_at, dtype=np.int64)
    counts[np.diff(np.append(line_at, buf.size)) == 0] = 0
    return np.concatenate([counts, np.zeros(n_lines - counts.size, np.int64)])


def fan_triangulate(counts: np.ndarray, flat: np.ndarray, limits=None) -> np.ndarray:
    """Split polygons into triangle fans ``(p0, p[i], p[i+1])``.

    Parameters
    ----------
    counts : (P,) integer array
        Number of corners of each polygon; polygons with fewer than 3 corners yield nothing.
    flat : (sum(counts),) integer array
        The corner indices of all polygons, one after the other.
    limits : Limits, optional
        When given, ``F`` is checked against ``limits.max_triangles`` before the triangles are built.

    Returns
    -------
    (F, 3) int64
        ``F = sum(max(counts - 2, 0))`` triangles, in polygon order.
    """
    counts = np.asarray(counts, np.int64)
    flat = np.asarray(flat, np.int64)
    if int(counts.sum()) != flat.size:
        raise FormatError("polygon corner counts do not match the number of indices")
    n_tri = np.maximum(counts - 2, 0)
    total = int(n_tri.sum())
    if limits is not None:
        limits.check_triangles(total, "the polygons")
    if counts.size and bool((counts == 3).all()):
        return flat.reshape(-1, 3)
    starts = np.cumsum(counts) - counts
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
    with np.errstate(invalid="ignore"):  # signalling-NaN bit patterns (binary STL) raise "invalid"; refused later
        corners = np.ascontiguousarray(corners, np.float32) + np.float32(0.0)  # -0.0 -> 0.0
    keys = corners.view(np.dtype((np.void, 12))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return corners[first], inverse.reshape(-1).astype(np.int64)


_SCAN_CHUNK = 1 << 22  # bytes per block of scan_lines: bounds its temporaries (about 20 bytes a byte)


def _blank_comments(b: np.ndarray) -> None:
    """In place: every byte from a ``#`` to the end of its line becomes a space."""
    hashes = np.flatnonzero(b == 35)
    if not hashes.size:
        return
    newlines = np.append(np.flatnonzero(b == 10), b.size)
    ends = newlines[np.searchsorted(newlines, hashes)]
    first = np.ones(hashes.size, bool)
    first[1:] = ends[1:] != ends[:-1]  # the first '#' of each line
    hashes, ends = hashes[first], ends[first]
    if hashes.size <= 256:
        for h, e in zip(hashes.tolist(), ends.tolist()):
            b[h:e] = 32
        return
    toggle = np.zeros(b.size + 1, bool)
    toggle[hashes] = True
    toggle[ends] ^= True
    b[np.logical_xor.accumulate(toggle[:-1])] = 32


def scan_lines(data: bytes, comments: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The non-blank lines of a text, as offsets, with no Python object per line.

    Tabs become spaces and, when ``comments``, everything from a ``#`` to the end of its line
    too. The text is scanned in blocks of 4 MiB, so the temporaries are bounded whatever the
    number of lines.

    Parameters
    ----------
    data : bytes
    comments : bool
        Whether ``#`` starts a comment.

    Returns
    -------
    text : (len(data) + 1,) uint8
        The edited text, always ending in a newline.
    starts : (L,) int64
        Offset of the first non-whitespace byte of each non-blank line.
    ends : (L,) int64
        Offset of the newline ending each of those lines.
    """
    text = np.empty(len(data) + 1, np.uint8)
    text[:-1] = np.frombuffer(data, np.uint8)
    text[-1] = 10
    starts, ends = [], []
    a = 0
    while a < text.size:
        e = min(a + _SCAN_CHUNK, text.size)
        if e < text.size:  # end the block after a newline (the text ends in one)
            j = data.find(b"\n", e - 1)
            e = (j if j >= 0 else len(data)) + 1
        b = text[a:e]
        b[b == 9] = 32
        if comments:
            _blank_comments(b)
        nl = np.flatnonzero(b == 10)
        at = np.empty_like(nl)
        at[0] = 0
        at[1:] = nl[:-1] + 1
        c = b[at]
        lead = (c == 32) | ((c >= 9) & (c <= 13))  # lines starting with ASCII whitespace (or empty)
        if lead.any():
            solid = np.flatnonzero((b > 32) | (b < 9) | ((b > 13) & (b < 32)))
            k = np.searchsorted(solid, at[lead])
            at[lead] = np.append(solid, b.size)[k]
        keep = at < nl
        starts.append(at[keep] + a)
        ends.append(nl[keep] + a)
        a = e
    return text, np.concatenate(starts), np.concatenate(ends)


def token_counts(text: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Tokens (runs of bytes > 0x20) in each range ``text[starts[i]:ends[i]]`` (ranges sorted)."""
    if not starts.size:
        return np.zeros(0, np.int64)
    solid = text > 32
    first = solid.copy()
    first[1:] &= ~solid[:-1]
    del solid
    at = np.flatnonzero(first)
    del first
    return np.searchsorted(at, ends) - np.searchsorted(at, starts)


_MAX_RUNS = 1 << 16


def select_lines(text: np.ndarray, starts: np.ndarray, ends: np.ndarray, line_ids: np.ndarray) -> bytes:
    """The bytes ``text[starts[i] : ends[i] + 1]`` of the chosen lines, joined, for number parsing.

    ``line_ids`` are the lines' positions among all non-blank lines: where consecutive lines are
    chosen, the bytes between them (whitespace only) are taken along with them, so a file whose
    records come in a few long runs costs a few slices; otherwise a mask over the text picks
    the bytes (bounded memory, slower). The result holds the same tokens in the same order,
    but not necessarily one line per range.
    """
    if not starts.size:
        return b""
    breaks = np.flatnonzero(np.diff(line_ids) != 1) + 1
    if breaks.size < min(_MAX_RUNS, starts.size // 4 + 16):
        first = np.concatenate([[0], breaks])
        last = np.concatenate([breaks - 1, [starts.size - 1]])
        return b"".join(text[a : b + 1].tobytes() for a, b in zip(starts[first].tolist(), ends[last].tolist()))
    toggle = np.zeros(text.size + 1, bool)
    toggle[starts] ^= True
    toggle[ends + 1] ^= True
    return text[np.logical_xor.accumulate(toggle[:-1])].tobytes()
