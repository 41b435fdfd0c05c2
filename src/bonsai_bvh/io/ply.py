"""Stanford PLY reader: ASCII, binary little-endian and binary big-endian.

Positions come from the ``x``, ``y``, ``z`` properties of the ``vertex`` element (any numeric
type), polygons from the list property ``vertex_indices`` (or ``vertex_index``) of the ``face``
element. Every other element and property, list properties included, is skipped correctly.

Speed: binary elements are read with one ``np.frombuffer`` over a structured dtype when their
list properties have a constant length (e.g. all triangles); ASCII elements are parsed with one
C-level number pass per element. Only elements whose list lengths vary walk the rows in Python,
keeping row offsets in compact ``array('q')`` buffers (8 bytes a row, not a Python object each).
"""

from __future__ import annotations

import struct
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._common import FormatError, fan_triangulate, parse_numbers, token_starts, whole_indices

__all__ = ["parse_ply"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_INDEX_NAMES = ("vertex_indices", "vertex_index")
_MAX_HEADER = 1 << 20  # a PLY header is a few hundred bytes; this bounds its lines' Python strings


@dataclass
class _Property:
    name: str
    dtype: np.dtype  # value type (item type for lists)
    count_dtype: np.dtype | None = None  # set for list properties


@dataclass
class _Element:
    name: str
    count: int
    props: list[_Property] = field(default_factory=list)


@dataclass
class _ListColumn:
    """A list property: ``counts[i]`` values per row, all rows' values back to back in ``flat``."""

    counts: np.ndarray
    flat: np.ndarray


def _parse_header(data: bytes) -> tuple[str, list[_Element], int]:
    """Return (format, elements, byte offset of the body)."""
    first = data[:5]
    if not (first.startswith(b"ply\n") or first.startswith(b"ply\r\n")):
        raise FormatError("not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header", 0, _MAX_HEADER)
    if end < 0:
        if len(data) > _MAX_HEADER and data.find(b"end_header") >= 0:
            raise FormatError(f"the header is longer than {_MAX_HEADER >> 20} MiB")
        raise FormatError("the header has no 'end_header' line")
    newline = data.find(b"\n", end)
    body_start = len(data) if newline < 0 else newline + 1
    fmt: str | None = None
    elements: list[_Element] = []
    for number, raw in enumerate(data[:end].decode("latin-1").splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
                if fmt not in _FORMATS:
                    raise FormatError(f"unknown PLY format {fmt!r}")
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise FormatError(f"header line {number}: negative element count")
                elements.append(_Element(words[1], count))
            elif words[0] == "property":
                if not elements:
                    raise FormatError(f"header line {number}: property before any element")
                if words[1] == "list":
                    prop = _Property(words[4], np.dtype(_TYPES[words[3]]), np.dtype(_TYPES[words[2]]))
                    if prop.count_dtype.kind == "f":
                        raise FormatError(f"header line {number}: list count type must be integer")
                else:
                    prop = _Property(words[2], np.dtype(_TYPES[words[1]]))
                elements[-1].props.append(prop)
        except (IndexError, ValueError, KeyError) as exc:
            if isinstance(exc, FormatError):
                raise
            raise FormatError(f"header line {number} is malformed: {raw.strip()!r}") from None
    if fmt is None:
        raise FormatError("the header has no 'format' line")
    return fmt, elements, body_start


def _truncated(elem: _Element, complete: int) -> FormatError:
    return FormatError(f"header says {elem.count} {elem.name} rows but the file ends after {complete}")


def _gather(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices ``starts[i] + 0 .. counts[i]-1`` for every row, concatenated."""
    total = int(counts.sum())
    row = np.repeat(np.arange(counts.size), counts)
    within = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    return starts[row] + within


# --------------------------------------------------------------------------------- binary


def _read_binary(body: bytes, elements: list[_Element], order: str) -> dict[str, dict]:
    buf = np.frombuffer(body, np.uint8)
    pos = 0
    out: dict[str, dict] = {}
    for elem in elements:
        props = [
            _Property(p.name, p.dtype.newbyteorder(order),
                      None if p.count_dtype is None else p.count_dtype.newbyteorder(order))
            for p in elem.props
        ]  # fmt: skip
        columns, pos = _binary_element(body, buf, pos, elem, props, order)
        out.setdefault(elem.name, columns)
    return out


def _binary_element(body, buf, pos, elem, props, order):
    """Fast path: one structured ``frombuffer`` if every list has the first row's length."""
    n, room = elem.count, len(body) - pos
    if not n or not props:
        return {}, pos
    lengths: dict[int, int] = {}  # property index -> list length in the first row
    row_size = 0
    for i, p in enumerate(props):
        if p.count_dtype is None:
            row_size += p.dtype.itemsize
            continue
        if row_size + p.count_dtype.itemsize > room:
            raise _truncated(elem, 0)
        lengths[i] = int(np.frombuffer(body, p.count_dtype, 1, pos + row_size)[0])
        row_size += p.count_dtype.itemsize + max(lengths[i], 0) * p.dtype.itemsize
    if n * row_size > room and not lengths:
        raise _truncated(elem, room // row_size)
    if n * row_size <= room and min(lengths.values(), default=1) > 0:
        fields = []
        for i, p in enumerate(props):
            if p.count_dtype is None:
                fields.append((f"p{i}", p.dtype))
            else:
                fields += [(f"c{i}", p.count_dtype), (f"p{i}", p.dtype, (lengths[i],))]
        table = np.frombuffer(body, np.dtype(fields), n, pos)
        if all(bool((table[f"c{i}"] == c).all()) for i, c in lengths.items()):
            cols = {}
            for i, p in enumerate(props):
                values = table[f"p{i}"]
                if p.count_dtype is None:
                    cols[p.name] = values
                else:
                    cols[p.name] = _ListColumn(np.full(n, lengths[i], np.int64), values.reshape(-1))
            return cols, pos + n * row_size
    return _binary_element_rows(body, buf, pos, elem, props, order)  # lengths vary, or truncated


def _binary_element_rows(body, buf, pos, elem, props, order):
    """General path: walk the rows one by one (list lengths vary)."""
    layout = []  # per property: (kind "s" scalar / "l" list, size or count size, count reader, item size)
    for p in props:
        if p.count_dtype is None:
            layout.append(("s", p.dtype.itemsize, None, 0))
        else:
            cs = p.count_dtype.itemsize
            if cs == 1 and p.count_dtype.kind == "u":
                reader = body.__getitem__
            else:
                unpack = struct.Struct(order + p.count_dtype.char).unpack_from
                reader = lambda at, _u=unpack: _u(body, at)[0]  # noqa: E731
            layout.append(("l", cs, reader, p.dtype.itemsize))
    n, size = elem.count, len(body)
    starts = [array("q") for _ in props]
    counts = [array("q") for _ in props]
    for row in range(n):
        for j, (kind, cs, reader, isz) in enumerate(layout):
            if kind == "s":
                starts[j].append(pos)
                pos += cs
                continue
            if pos + cs > size:
                raise _truncated(elem, row)
            c = reader(pos)
            if c < 0:
                raise FormatError(f"{elem.name} row {row}: negative list length {c}")
            pos += cs
            starts[j].append(pos)
            counts[j].append(c)
            pos += c * isz
        if pos > size:
            raise _truncated(elem, row)
    cols = {}
    for j, p in enumerate(props):
        st = np.asarray(starts[j], np.int64)
        if p.count_dtype is None:
            idx = st[:, None] + np.arange(p.dtype.itemsize)
            cols[p.name] = buf[idx].view(p.dtype).reshape(-1)
        else:
            cnt = np.asarray(counts[j], np.int64)
            item = _gather(st, cnt * p.dtype.itemsize)
            cols[p.name] = _ListColumn(cnt, buf[item].view(p.dtype))
    return cols, pos


# ---------------------------------------------------------------------------------- ASCII


def _read_ascii(body: bytes, elements: list[_Element]) -> dict[str, dict]:
    starts = token_starts(body)
    n_tokens = starts.size
    t = 0
    out: dict[str, dict] = {}

    def text(a: int, b: int) -> bytes:
        return body[starts[a] : (starts[b] if b < n_tokens else len(body))] if a < b else b""

    for elem in elements:
        n, props = elem.count, elem.props
        wanted = elem.name in ("vertex", "face") and elem.name not in out
        integral = all(p.dtype.kind in "iu" for p in props)
        dtype = np.int64 if integral else np.float64
        what = f"{elem.name} rows"
        if not n or not props:
            out.setdefault(elem.name, {})
            continue
        # row layout from the first row (lists assumed constant length, checked below)
        width, count_at, c0, probe = 0, [], [], t
        for p in props:
            if p.count_dtype is None:
                width += 1
                continue
            if probe + width >= n_tokens:
                raise _truncated(elem, 0)
            c = int(_parse_table(text(probe + width, probe + width + 1), np.int64, what)[0])
            count_at.append(width)
            c0.append(c)
            width += 1 + max(c, 0)
        if min(c0, default=0) >= 0 and t + n * width <= n_tokens:
            if not wanted and not count_at:
                t += n * width
                continue
            table = _parse_table(text(t, t + n * width), dtype, what).reshape(n, width)
            if all(bool((table[:, a] == c).all()) for a, c in zip(count_at, c0)):
                t += n * width
                if wanted:
                    out[elem.name] = _ascii_columns(table, props, c0)
                continue
        elif not count_at:
            raise _truncated(elem, (n_tokens - t) // width)
        columns, t = _ascii_rows(text(t, n_tokens), elem, t)
        if wanted:
            out[elem.name] = columns
    return out


def _parse_table(text: bytes, dtype, what: str) -> np.ndarray:
    if dtype is np.int64:
        try:
            return parse_numbers(text, np.int64, what)
        except FormatError:  # e.g. "3.0" in an integer column: accept whole numbers
            return whole_indices(parse_numbers(text, np.float64, what), f"{what}: a value of an integer property")
    return parse_numbers(text, dtype, what)


def _ascii_columns(table: np.ndarray, props: list[_Property], c0: list[int]) -> dict:
    cols, col, it = {}, 0, iter(c0)
    for p in props:
        if p.count_dtype is None:
            cols[p.name] = table[:, col]
            col += 1
        else:
            c = next(it)
            items = table[:, col + 1 : col + 1 + c].reshape(-1)
            cols[p.name] = _ListColumn(np.full(table.shape[0], c, np.int64), items)
            col += 1 + c
    return cols


def _ascii_rows(rest: bytes, elem: _Element, t: int):
    """General ASCII path: parse the rest of the body and walk the rows (list lengths vary)."""
    values = parse_numbers(rest, np.float64, f"{elem.name} rows")
    seq = memoryview(values)  # Python floats on access, without a list of them all
    size = len(seq)
    props = elem.props
    starts = [array("q") for _ in props]
    counts = [array("q") for _ in props]
    pos = 0
    for row in range(elem.count):
        for j, p in enumerate(props):
            if p.count_dtype is None:
                starts[j].append(pos)
                pos += 1
                continue
            if pos >= size:
                raise _truncated(elem, row)
            c = seq[pos]
            if not 0 <= c < 2**31 or c % 1:
                raise FormatError(f"{elem.name} row {row}: bad list length {c!r}")
            c = int(c)
            starts[j].append(pos + 1)
            counts[j].append(c)
            pos += 1 + c
        if pos > size:
            raise _truncated(elem, row)
    cols = {}
    for j, p in enumerate(props):
        st = np.asarray(starts[j], np.int64)
        if p.count_dtype is None:
            cols[p.name] = values[st]
        else:
            cnt = np.asarray(counts[j], np.int64)
            cols[p.name] = _ListColumn(cnt, values[_gather(st, cnt)])
    return cols, t + pos


# ---------------------------------------------------------------------------------- entry


def parse_ply(data: bytes, path: Path, limits=None) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of a PLY file.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) file.
    path : Path
        The file's path (unused except by callers for messages).
    limits : Limits, optional
        The triangles are checked against ``limits.max_triangles`` before they are built.

    Returns
    -------
    vertices : (V, 3) float array
    faces : (F, 3) int64 array
        Polygons fan-triangulated; faces with fewer than 3 corners are dropped.

    Raises
    ------
    FormatError
        On a malformed header, a truncated body, or missing vertex/face data.
    """
    fmt, elements, body_start = _parse_header(data)
    by_name: dict[str, _Element] = {}
    for e in elements:
        by_name.setdefault(e.name, e)
    vertex = by_name.get("vertex")
    if vertex is None:
        raise FormatError("the header declares no 'vertex' element")
    missing = [a for a in "xyz" if a not in {p.name for p in vertex.props}]
    if missing:
        raise FormatError(f"the vertex element has no {', '.join(missing)} property")
    face = by_name.get("face")
    index_name = None
    if face is not None:
        names = {p.name: p for p in face.props}
        index_name = next((n for n in _INDEX_NAMES if n in names and names[n].count_dtype is not None), None)
        if index_name is None:
            raise FormatError("the face element has no 'vertex_indices' list property")
        if names[index_name].dtype.kind == "f":
            raise FormatError(f"face property {index_name!r} has a floating-point type")
    body = data[body_start:]
    order = _FORMATS[fmt]
    columns = _read_ascii(body, elements) if order is None else _read_binary(body, elements, order)
    vcols = columns["vertex"]
    vertices = np.stack([np.asarray(vcols[a], np.float64) for a in "xyz"], axis=1) if vertex.count else np.zeros((0, 3))
    if face is None or not face.count:
        return vertices, np.zeros((0, 3), np.int64)
    lists: _ListColumn = columns["face"][index_name]
    flat = lists.flat
    # ASCII rows parsed as floats (a float property beside the list, or list lengths that vary)
    flat = whole_indices(flat, "a face index") if flat.dtype.kind == "f" else flat.astype(np.int64)
    return vertices, fan_triangulate(lists.counts, flat, limits)
