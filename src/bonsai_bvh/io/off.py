"""Object File Format (OFF) reader, ASCII.

Accepts the ``OFF`` header and its variants with per-vertex extras (``COFF``, ``NOFF``,
``CNOFF``, ``STOFF`` ...): only the first three numbers of a vertex line are used. The counts
``nv nf ne`` may follow the keyword on the same line. Face lines are ``n i0 .. i(n-1)``,
optionally followed by a colour, and are fan-triangulated. ``#`` comments and blank lines are
ignored. Rows are taken one per line; the numbers are parsed in one vectorised pass per section.
Binary OFF (``OFF BINARY``) and higher-dimensional variants (``4OFF``, ``nOFF``) are rejected.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._common import (FormatError, describe_token, fan_triangulate, parse_numbers, scan_lines, select_lines,
                      token_counts, whole_indices)

__all__ = ["parse_off"]

_KEYWORD = re.compile(rb"(ST)?C?N?OFF")


class _Lines:
    """The non-blank lines of a text (comments blanked) as offsets, no Python object per line."""

    def __init__(self, data: bytes):
        self.text, self.starts, self.ends = scan_lines(data)

    def __len__(self) -> int:
        return int(self.ends.size)

    def line(self, i: int) -> bytes:
        return self.text[self.starts[i] : self.ends[i]].tobytes()

    def block(self, a: int, b: int) -> tuple[bytes, np.ndarray]:
        """The numbers' text of lines ``a .. b-1`` and the tokens on each line."""
        ids = np.arange(a, b)
        return (select_lines(self.text, self.starts[a:b], self.ends[a:b], ids),
                token_counts(self.text, self.starts[a:b], self.ends[a:b]))


def _rows(block: tuple[bytes, np.ndarray], what: str, dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse lines of numbers: (flat values, tokens per line, index of each line's first value)."""
    text, counts = block
    flat = parse_numbers(text, dtype, what)
    if flat.size != int(counts.sum()):
        raise FormatError(f"{what} could not be parsed")
    return flat, counts, np.cumsum(counts) - counts


def _uniform_faces(flat: np.ndarray, counts: np.ndarray, nf: int, limits) -> np.ndarray | None:
    """Faces when every face line has the same number of numbers and corners (e.g. all triangles)."""
    width = int(counts[0])
    if width < 1 or not bool((counts == width).all()):
        return None
    table = flat.reshape(nf, width)
    size = table[0, 0]
    if not size == round(size) or not 3 <= size <= width - 1 or not bool((table[:, 0] == size).all()):
        return None
    size = int(size)
    if limits is not None:
        limits.check_triangles(nf * (size - 2), "the faces")
    corners = whole_indices(table[:, 1 : 1 + size], "a face index")
    return fan_triangulate(np.full(nf, size, np.int64), corners.reshape(-1), limits)


def parse_off(data: bytes, path: Path, limits=None) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of an OFF file.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) file.
    path : Path
        The file's path (unused; for the common parser signature).
    limits : Limits, optional
        The triangles are checked against ``limits.max_triangles`` before they are built.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        Fan-triangulated; faces with fewer than 3 corners are dropped.

    Raises
    ------
    FormatError
        On a missing header, wrong counts, or a truncated file.
    """
    lines = _Lines(data)
    del data
    if not len(lines):
        raise FormatError("empty OFF file")
    head = lines.line(0).split()
    keyword = head[0]
    if _KEYWORD.fullmatch(keyword) is None:
        if keyword.endswith(b"OFF"):
            raise FormatError(f"unsupported OFF variant {describe_token(keyword)}")
        raise FormatError(f"not an OFF file (first word is {describe_token(keyword)}, expected 'OFF')")
    if len(head) > 1 and head[1].upper() == b"BINARY":
        raise FormatError("binary OFF is not supported")
    rest = 1
    if len(head) == 1:
        if len(lines) < 2:
            raise FormatError("the file ends before the vertex/face counts")
        head, rest = lines.line(1).split(), 2
    else:
        head = head[1:]
    try:
        nv, nf = int(head[0]), int(head[1])
    except (IndexError, ValueError):
        raise FormatError("the counts line must start with two integers 'nv nf'") from None
    if nv < 0 or nf < 0:
        raise FormatError("negative vertex or face count")
    available = len(lines) - rest
    if available < nv:
        raise FormatError(f"header says {nv} vertices but the file ends after {available}")
    if available < nv + nf:
        raise FormatError(f"header says {nf} faces but the file ends after {available - nv}")
    vertices = np.zeros((0, 3))
    if nv:
        flat, counts, starts = _rows(lines.block(rest, rest + nv), "vertex coordinates", np.float64)
        short = np.flatnonzero(counts < 3)
        if short.size:
            raise FormatError(f"vertex line {short[0] + 1} has fewer than 3 coordinates")
        vertices = flat[starts[:, None] + np.arange(3)]
    if not nf:
        return vertices, np.zeros((0, 3), np.int64)
    flat, counts, starts = _rows(lines.block(rest + nv, rest + nv + nf), "face rows", np.float64)
    fast = _uniform_faces(flat, counts, nf, limits)
    if fast is not None:
        return vertices, fast
    sizes = flat[starts]
    if not np.array_equal(sizes, np.round(sizes)) or bool((sizes < 0).any()):
        raise FormatError("a face line does not start with a corner count")
    bad = np.flatnonzero(sizes + 1 > counts)
    if bad.size:
        raise FormatError(f"face line {bad[0] + 1} has fewer indices than its count says")
    sizes = whole_indices(sizes, "a face corner count")
    if limits is not None:
        limits.check_triangles(int(np.maximum(sizes - 2, 0).sum()), "the faces")
    row = np.repeat(np.arange(nf), sizes)
    within = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    corners = whole_indices(flat[starts[row] + 1 + within], "a face index")
    return vertices, fan_triangulate(sizes, corners, limits)
