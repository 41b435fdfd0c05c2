"""STL reader, binary and ASCII.

STL stores every triangle with its own three corners; bit-identical corners are welded into
shared vertices with ``np.unique`` so the vertex count is that of the surface, not ``3 * F``.

A file is read as binary when its size is exactly ``84 + 50 * n`` bytes for the triangle count
``n`` after its 80-byte header, even if the header starts with ``solid`` as many exporters write
(or at least that size when it does not start with ``solid``); otherwise a file starting with
``solid`` is read as ASCII. ASCII ``outer loop`` blocks with
more than three vertices are fan-triangulated.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._common import FormatError, fan_triangulate, parse_numbers, weld_vertices

__all__ = ["parse_stl"]

_BINARY_TRIANGLE = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
_VERTEX = re.compile(rb"\bvertex[ \t]+([^\r\n]*)", re.I)
_ENDLOOP = re.compile(rb"\bendloop\b", re.I)


def _binary_count(data: bytes) -> int | None:
    if len(data) < 84:
        return None
    return int(np.frombuffer(data, "<u4", 1, 80)[0])


def _parse_binary(data: bytes, n: int) -> np.ndarray:
    complete = (len(data) - 84) // 50
    if complete < n:
        raise FormatError(f"header says {n} triangles but the file ends after {complete}")
    return np.frombuffer(data, _BINARY_TRIANGLE, n, 84)["corners"].reshape(-1, 3)


def _parse_ascii(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    records = _VERTEX.findall(data)
    n = len(records)
    if not n:
        raise FormatError("ASCII STL without any 'vertex' lines")
    corners = parse_numbers(b"\n".join(records), np.float64, "vertex coordinates")
    if corners.size != 3 * n:
        raise FormatError("a 'vertex' line does not have exactly 3 coordinates")
    corners = corners.reshape(n, 3)
    loop_ends = np.fromiter((m.start() for m in _ENDLOOP.finditer(data)), np.int64)
    if loop_ends.size * 3 == n and n % 3 == 0:
        return corners, None
    vertex_at = np.fromiter((m.start() for m in _VERTEX.finditer(data)), np.int64, count=n)
    if not loop_ends.size:
        raise FormatError("ASCII STL without 'endloop' lines and not 3 vertices per facet")
    loop_of_vertex = np.searchsorted(loop_ends, vertex_at)
    if int(loop_of_vertex.max()) >= loop_ends.size:
        raise FormatError("the file ends inside a facet (no closing 'endloop')")
    counts = np.bincount(loop_of_vertex, minlength=loop_ends.size)
    return corners, counts


def parse_stl(data: bytes, path: Path, limits=None) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of a binary or ASCII STL file.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) file.
    path : Path
        The file's path (unused; for the common parser signature).
    limits : Limits, optional
        The triangles are checked against ``limits.max_triangles`` before they are read.

    Returns
    -------
    vertices : (V, 3) float32
        Welded corner positions.
    faces : (F, 3) int64

    Raises
    ------
    FormatError
        On a truncated binary file or unparsable ASCII content.
    """
    n = _binary_count(data)
    looks_ascii = data[:1024].lstrip()[:5].lower() == b"solid"
    if n is not None:
        expected = 84 + 50 * n
        if len(data) == expected or (len(data) > expected and not looks_ascii):
            if limits is not None:
                limits.check_triangles(n, "the binary STL")
            vertices, corner_ids = weld_vertices(_parse_binary(data, n))
            return vertices, corner_ids.reshape(-1, 3)
    if looks_ascii:
        corners, counts = _parse_ascii(data)
        if limits is not None:
            limits.check_triangles(corners.shape[0] // 3 if counts is None else int(np.maximum(counts - 2, 0).sum()),
                                   "the ASCII STL")
        with np.errstate(over="ignore"):  # out-of-range values become inf and are reported later
            vertices, corner_ids = weld_vertices(corners.astype(np.float32))
        if counts is None:
            return vertices, corner_ids.reshape(-1, 3)
        return vertices, fan_triangulate(counts, corner_ids)
    if n is None:
        raise FormatError(f"too short for a binary STL ({len(data)} bytes, need at least 84)")
    if limits is not None and 84 + 50 * n <= len(data):
        limits.check_triangles(n, "the binary STL")
    vertices, corner_ids = weld_vertices(_parse_binary(data, n))  # raises if truncated
    return vertices, corner_ids.reshape(-1, 3)
