"""Wavefront OBJ reader (geometry only).

Reads ``v`` records (``x y z``; a ``w`` or vertex colours after them are ignored) and ``f``
records in every corner form (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``), with 1-based or negative
(relative) indices; polygons are fan-triangulated. Everything else (``vt``, ``vn``, ``g``, ``o``,
``s``, ``usemtl``, ``mtllib``, ``l``, ``p``, comments ...) is ignored. Backslash line
continuations are joined.

The records are picked out by their first two bytes and the numbers parsed in one vectorised
pass per record kind, so the cost is a few C-level passes over the text.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._common import FormatError, fan_triangulate, line_token_counts, parse_numbers, token_starts

__all__ = ["parse_obj"]

_COMMENT = re.compile(rb"#[^\n]*")
_TAB_SLASH_TO_SPACE = bytes.maketrans(b"\t/", b"  ")


def _records(data: bytes) -> tuple[list[bytes], list[bytes], list[bytes]]:
    """(lines, contents of the ``v`` records, contents of the ``f`` records)."""
    if b"\t" in data:
        data = data.replace(b"\t", b" ")
    lines = data.split(b"\n")
    if b"\n " in data or data[:1] == b" ":
        lines = [line.lstrip(b" ") for line in lines]
    v = [line[2:] for line in lines if line[:2] == b"v "]
    f = [line[2:] for line in lines if line[:2] == b"f "]
    return lines, v, f


def _join(records: list[bytes]) -> bytes:
    text = b"\n".join(records)
    return _COMMENT.sub(b"", text) if b"#" in text else text


def _vertices(records: list[bytes]) -> np.ndarray:
    n = len(records)
    if not n:
        return np.zeros((0, 3), np.float64)
    text = _join(records)
    counts = line_token_counts(text, n)
    short = np.flatnonzero(counts < 3)
    if short.size:
        raise FormatError(f"vertex record {short[0] + 1} has fewer than 3 coordinates")
    flat = parse_numbers(text, np.float64, "vertex coordinates")
    if flat.size != int(counts.sum()):
        raise FormatError("vertex coordinates could not be parsed")
    if bool((counts == counts[0]).all()):
        return flat.reshape(n, int(counts[0]))[:, :3]
    starts = np.cumsum(counts) - counts
    return flat[starts[:, None] + np.arange(3)]


def _corners(records: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """(corners per face, the raw vertex index of every corner)."""
    text = _join(records)
    corner_at = token_starts(text)
    counts = line_token_counts(text, len(records), corner_at)
    if b"/" not in text:
        flat = parse_numbers(text, np.int64, "face indices")
        if flat.size != corner_at.size:
            raise FormatError("face indices could not be parsed")
        return counts, flat
    # v/vt/vn corners: split at the slashes; a corner's vertex index is the number at its start
    spaced = text.translate(_TAB_SLASH_TO_SPACE)
    number_at = token_starts(spaced)
    numbers = parse_numbers(spaced, np.int64, "face indices")
    if numbers.size != number_at.size:
        raise FormatError("face indices could not be parsed")
    which = np.minimum(np.searchsorted(number_at, corner_at), max(number_at.size - 1, 0))
    if number_at.size == 0 or not np.array_equal(number_at[which], corner_at):
        raise FormatError("a face corner has no vertex index (e.g. '/2' or '//3')")
    return counts, numbers[which]


def _vertex_base(lines: list[bytes]) -> np.ndarray:
    """Number of ``v`` records before each ``f`` record (for negative indices)."""
    base, seen = [], 0
    for line in lines:
        head = line[:2]
        if head == b"v ":
            seen += 1
        elif head == b"f ":
            base.append(seen)
    return np.asarray(base, np.int64)


def parse_obj(data: bytes, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of an OBJ file.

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
        0-based, fan-triangulated; ``f`` records with fewer than 3 corners are dropped.

    Raises
    ------
    FormatError
        On unparsable numbers or an index of 0 (OBJ indices start at 1).
    """
    if b"\\" in data:
        data = data.replace(b"\\\r\n", b" ").replace(b"\\\n", b" ")
    lines, v_records, f_records = _records(data)
    vertices = _vertices(v_records)
    if not f_records:
        return vertices, np.zeros((0, 3), np.int64)
    counts, flat = _corners(f_records)
    if flat.size and int(flat.min()) <= 0:
        if bool((flat == 0).any()):
            raise FormatError("a face uses vertex index 0 (OBJ indices start at 1)")
        base = np.repeat(_vertex_base(lines), counts)
        flat = np.where(flat < 0, flat + base, flat - 1)
    else:
        flat = flat - 1
    return vertices, fan_triangulate(counts, flat)
