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

from ._common import FormatError, describe_token, fan_triangulate, line_token_counts, parse_numbers

__all__ = ["parse_off"]

_KEYWORD = re.compile(rb"(ST)?C?N?OFF")
_COMMENT = re.compile(rb"#[^\n]*")


def _rows(lines: list[bytes], what: str, dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse lines of numbers: (flat values, tokens per line, index of each line's first value)."""
    text = b"\n".join(lines)
    counts = line_token_counts(text, len(lines))
    flat = parse_numbers(text, dtype, what)
    if flat.size != int(counts.sum()):
        raise FormatError(f"{what} could not be parsed")
    return flat, counts, np.cumsum(counts) - counts


def parse_off(data: bytes, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of an OFF file.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) file.
    path : Path
        The file's path (unused; for the common parser signature).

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
    if b"#" in data:
        data = _COMMENT.sub(b"", data)
    lines = [line for line in data.split(b"\n") if line.strip()]
    if not lines:
        raise FormatError("empty OFF file")
    head = lines[0].split()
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
        head, rest = lines[1].split(), 2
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
        flat, counts, starts = _rows(lines[rest : rest + nv], "vertex coordinates", np.float64)
        short = np.flatnonzero(counts < 3)
        if short.size:
            raise FormatError(f"vertex line {short[0] + 1} has fewer than 3 coordinates")
        vertices = flat[starts[:, None] + np.arange(3)]
    if not nf:
        return vertices, np.zeros((0, 3), np.int64)
    flat, counts, starts = _rows(lines[rest + nv : rest + nv + nf], "face rows", np.float64)
    sizes = flat[starts]
    if not np.array_equal(sizes, np.round(sizes)) or bool((sizes < 0).any()):
        raise FormatError("a face line does not start with a corner count")
    bad = np.flatnonzero(sizes + 1 > counts)
    if bad.size:
        raise FormatError(f"face line {bad[0] + 1} has fewer indices than its count says")
    sizes = sizes.astype(np.int64)
    row = np.repeat(np.arange(nf), sizes)
    within = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    corners = flat[starts[row] + 1 + within]
    if not np.array_equal(corners, np.round(corners)):
        raise FormatError("a face index is not an integer")
    return vertices, fan_triangulate(sizes, corners.astype(np.int64))
