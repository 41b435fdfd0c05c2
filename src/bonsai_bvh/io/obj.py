"""Wavefront OBJ reader (geometry only).

Reads ``v`` records (``x y z``; a ``w`` or vertex colours after them are ignored) and ``f``
records in every corner form (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``), with 1-based or negative
(relative) indices; polygons are fan-triangulated. Everything else (``vt``, ``vn``, ``g``, ``o``,
``s``, ``usemtl``, ``mtllib``, ``l``, ``p``, comments ...) is ignored. Backslash line
continuations are joined.

The records are picked out by their first two bytes and the numbers parsed in one vectorised
pass per record kind, so the cost is a few C-level passes over the text. No Python object is made
per line (a file of millions of short lines costs arrays, not lists), so the peak memory stays a
small multiple of the text.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._common import FormatError, fan_triangulate, parse_numbers, scan_lines, select_lines, token_counts, token_starts

__all__ = ["parse_obj"]

_TAB_SLASH_TO_SPACE = bytes.maketrans(b"\t/", b"  ")


def _records(data: bytes) -> tuple[bytes, np.ndarray, bytes, np.ndarray, np.ndarray]:
    """(text of the ``v`` records, numbers on each, text of the ``f`` records, corners of each,
    and the number of ``v`` records before each ``f`` record); comments and record letters blanked."""
    text, starts, ends = scan_lines(data)
    head = text[starts]
    second = text[starts + 1]  # a non-blank line has at least its first byte and a newline
    is_v = (head == ord("v")) & (second == 32)
    is_f = (head == ord("f")) & (second == 32)
    del head, second
    text[starts[is_v | is_f]] = 32  # blank the record letters
    v_ids, f_ids = np.flatnonzero(is_v), np.flatnonzero(is_f)
    v_text = select_lines(text, starts[v_ids], ends[v_ids], v_ids)
    f_text = select_lines(text, starts[f_ids], ends[f_ids], f_ids)
    kept = np.flatnonzero(is_v | is_f)
    counts = token_counts(text, starts[kept], ends[kept])
    kept_v = is_v[kept]
    base = np.cumsum(kept_v)[~kept_v]
    return v_text, counts[kept_v], f_text, counts[~kept_v], base


def _vertices(text: bytes, counts: np.ndarray) -> np.ndarray:
    n = counts.size
    if not n:
        return np.zeros((0, 3), np.float64)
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


def _corners(text: bytes, counts: np.ndarray) -> np.ndarray:
    """The raw vertex index of every corner (``counts`` corners per face, in order)."""
    if b"/" not in text:
        flat = parse_numbers(text, np.int64, "face indices")
        if flat.size != int(counts.sum()):
            raise FormatError("face indices could not be parsed")
        return flat
    # v/vt/vn corners: split at the slashes; a corner's vertex index is the number at its start
    corner_at = token_starts(text)
    if corner_at.size != int(counts.sum()):
        raise FormatError("face indices could not be parsed")
    spaced = text.translate(_TAB_SLASH_TO_SPACE)
    number_at = token_starts(spaced)
    numbers = parse_numbers(spaced, np.int64, "face indices")
    if numbers.size != number_at.size:
        raise FormatError("face indices could not be parsed")
    which = np.minimum(np.searchsorted(number_at, corner_at), max(number_at.size - 1, 0))
    if number_at.size == 0 or not np.array_equal(number_at[which], corner_at):
        raise FormatError("a face corner has no vertex index (e.g. '/2' or '//3')")
    return numbers[which]


def parse_obj(data: bytes, path: Path, limits=None) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of an OBJ file.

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
        0-based, fan-triangulated; ``f`` records with fewer than 3 corners are dropped.

    Raises
    ------
    FormatError
        On unparsable numbers or an index of 0 (OBJ indices start at 1).
    """
    if b"\\" in data:
        data = data.replace(b"\\\r\n", b" ").replace(b"\\\n", b" ")
    v_text, v_counts, f_text, counts, base = _records(data)
    del data
    vertices = _vertices(v_text, v_counts)
    del v_text
    if not counts.size:
        return vertices, np.zeros((0, 3), np.int64)
    if limits is not None:  # before the corners are parsed
        limits.check_triangles(int(np.maximum(counts - 2, 0).sum()), "the faces")
    flat = _corners(f_text, counts)
    del f_text
    if flat.size and int(flat.min()) <= 0:
        if bool((flat == 0).any()):
            raise FormatError("a face uses vertex index 0 (OBJ indices start at 1)")
        flat = np.where(flat < 0, flat + np.repeat(base, counts), flat - 1)
    else:
        flat -= 1
    return vertices, fan_triangulate(counts, flat, limits)
