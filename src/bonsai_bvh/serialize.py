"""Saving and loading a BVH: a versioned ``.npz`` of plain arrays, no pickle.

The archive holds the mesh, the binary nodes, the leaf references and a JSON metadata record
(format version, method, options, build report, and a SHA-256 digest of every array).

What ``load`` checks, in this order, before any compiled kernel sees an array:

1. the zip directory: the expected members and nothing else, stored or deflated (no other
   compression, no encryption), their declared sizes within ``max_bytes``;
2. the metadata (read first, at most 1 MiB): format, version, and the type and range of every
   field (``method`` a string; ``options`` a dict of JSON scalars whose cost constants and leaf
   sizes lie in the ranges the builders accept; ``build_seconds`` and every phase a finite number
   >= 0; ``build_stats`` a dict; ``sha256`` 64 hex digits);
3. every array's ``.npy`` header: dtype (little-endian, exact), C order, shape, and that the
   declared shape matches the member's declared size, so that no array is allocated from a
   size the file merely claims;
4. the digest;
5. the structure: every index in range, the nodes form one tree, the leaves tile the references;
6. the geometry (``metrics.check.check_bvh``): every child box inside its parent, every
   reference box non-empty and inside its leaf and inside its triangle's bounding box, every
   face referenced, no leaf larger than the saved ``max_leaf_size``, and the reference boxes of
   each face together reaching its triangle's bounding box on every side.

A file that fails raises :class:`BVHFileError` (a ``ValueError``) naming the file and the first
problem; no check reads out of bounds and none allocates more than the file's declared sizes.

What the digest promises, and what it does not: it detects accidental damage (a truncated
copy, flipped bits, a mixed-up file). It is not a signature: anyone can edit the arrays and
write a matching digest. Steps 5 and 6 make such an edit harmless to the process (no crash, no
read out of bounds) and catch any edit that could make the tree miss a triangle it holds:
shrunk node boxes, moved vertices, swapped references. What they cannot catch is an edit that
gives a consistent, different tree, e.g. different vertex positions with boxes made to match:
the file then loads and answers for the mesh it holds. For faces split into several references,
step 6 checks the pieces' overall bounds, not that they cover every point of the triangle.
Load trees only from sources you would take a mesh from.

Versions: files of format version 1 (the only one so far) are read; ``tests/data/bvh_v1.npz``
is such a file, written by version 0.1 of this library, and the tests keep loading it.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from ._atomic import write_atomic
from .layouts.binary import BinaryNodes
from .metrics.check import check_bvh
from .options import _check_field

__all__ = ["BVHFileError", "save_bvh", "load_bvh", "FORMAT", "VERSION", "READS", "DEFAULT_MAX_BYTES"]

FORMAT = "bonsai-bvh"
VERSION = 1
#: Format versions ``load`` reads.
READS = (1,)
#: Default ``max_bytes`` of ``BVH.load``: the declared sizes of all arrays together (2 GiB, about
#: 20 M triangles); loading takes about twice this at the peak.
DEFAULT_MAX_BYTES = 1 << 31
_MAX_META = 1 << 20

_ARRAYS = {  # name: (dtype, trailing shape)
    "vertices": (np.float32, (3,)),
    "faces": (np.int32, (3,)),
    "node_lower": (np.float32, (3,)),
    "node_upper": (np.float32, (3,)),
    "node_first": (np.int32, ()),
    "node_count": (np.int32, ()),
    "prim_ids": (np.int32, ()),
    "ref_lower": (np.float32, (3,)),
    "ref_upper": (np.float32, (3,)),
}
_MEMBERS = {f"{name}.npy": name for name in ("meta", *_ARRAYS)}
_HEX64 = re.compile(r"[0-9a-f]{64}")


class BVHFileError(ValueError):
    """A file is not a valid bonsai-bvh tree (damaged, foreign, of another version, or hostile).

    The message is ``"<path>: not a valid bonsai-bvh file: <reason>"``.

    Attributes
    ----------
    path : str
    reason : str
    """

    def __init__(self, path, reason: str = "") -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: not a valid bonsai-bvh file: {reason}")

    def __reduce__(self):
        return (type(self), (self.path, self.reason))


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def save_bvh(bvh, path) -> Path:
    """Write ``bvh`` to ``path`` atomically (temporary file in the same folder, then rename).

    ``.npz`` is appended to a name without it; a missing parent folder is created; the file gets
    the permissions of any new file (``0o666`` less the umask), or keeps those of the file it
    replaces. Errors are ``OSError`` naming ``path`` (never the temporary file).
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    arrays = {
        "vertices": bvh.vertices, "faces": bvh.faces,
        "node_lower": bvh.nodes.lower, "node_upper": bvh.nodes.upper,
        "node_first": bvh.nodes.first, "node_count": bvh.nodes.count,
        "prim_ids": bvh.prim_ids, "ref_lower": bvh.ref_lower, "ref_upper": bvh.ref_upper,
    }
    meta = {"format": FORMAT, "version": VERSION, "method": bvh.method, "options": bvh.options,
            "build_seconds": bvh.build_seconds, "phases": bvh.phases, "build_stats": bvh.build_stats,
            "sha256": _digest(arrays)}
    meta_bytes = np.frombuffer(json.dumps(meta, default=_json_default).encode("utf-8"), np.uint8)
    return write_atomic(path, lambda fh: np.savez(fh, meta=meta_bytes, **arrays))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


# ------------------------------------------------------------------------------------ reading


def load_bvh(cls, path, max_bytes: int = DEFAULT_MAX_BYTES):
    """Read and verify a file written by :func:`save_bvh`; returns ``cls(...)``.

    Parameters
    ----------
    cls : type
        ``BVH``.
    path : str or os.PathLike
    max_bytes : int
        Most bytes of array data, by the zip directory's declared sizes, summed over the arrays.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    BVHFileError
        If the file fails any check of the module docstring; the message names the first.
    """
    path = Path(path)
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)) or max_bytes < 1:
        raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
    if not path.exists():
        raise FileNotFoundError(2, "no such file", str(path))
    if path.is_dir():
        raise BVHFileError(path, "is a directory")
    try:
        with zipfile.ZipFile(path) as z:
            members = _members(path, z, int(max_bytes))
            meta = _check_meta(path, _read_meta(path, z, members["meta"]))
            headers = {name: _header(path, z, members[name], name) for name in _ARRAYS}
            _check_lengths(path, headers)
            raw = {name: _read_array(path, z, members[name], headers[name], name) for name in _ARRAYS}
    except BVHFileError:
        raise
    except MemoryError:
        raise BVHFileError(path, "not enough memory to read the arrays") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, KeyError,
            NotImplementedError, RuntimeError) as exc:
        raise BVHFileError(path, f"{type(exc).__name__}: {exc}") from None
    if meta["sha256"] != _digest(raw):
        raise BVHFileError(path, "checksum mismatch (the file is damaged or was altered)")
    try:
        depth = _check_structure(path, raw)
        nodes = BinaryNodes(*(raw[k] for k in ("node_lower", "node_upper", "node_first", "node_count")))
        _check_geometry(path, nodes, raw, meta["options"].get("max_leaf_size"))
    except MemoryError:
        raise BVHFileError(path, "not enough memory to verify the tree") from None
    return cls(raw["vertices"], raw["faces"], nodes, raw["ref_lower"], raw["ref_upper"], raw["prim_ids"], depth,
               meta["method"], meta["options"], meta["build_seconds"], meta["phases"], meta["build_stats"])


def _members(path, z: zipfile.ZipFile, max_bytes: int) -> dict[str, zipfile.ZipInfo]:
    infos = z.infolist()
    names = [i.filename for i in infos]
    if len(set(names)) != len(names):
        raise BVHFileError(path, "the archive lists a member twice")
    missing = sorted(_MEMBERS[m] for m in set(_MEMBERS) - set(names))
    if missing:
        raise BVHFileError(path, f"missing arrays {missing}")
    extra = sorted(set(names) - set(_MEMBERS))
    if extra:
        raise BVHFileError(path, f"unexpected members {extra[:5]}")
    out, total = {}, 0
    for info in infos:
        name = _MEMBERS[info.filename]
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise BVHFileError(path, f"member {info.filename} uses compression method {info.compress_type} "
                                     f"(only stored and deflated are read)")
        if info.flag_bits & 0x1:
            raise BVHFileError(path, f"member {info.filename} is encrypted")
        total += info.file_size
        out[name] = info
    if out["meta"].file_size > _MAX_META:
        raise BVHFileError(path, f"the metadata declares {out['meta'].file_size:,} bytes (at most {_MAX_META:,})")
    if total > max_bytes:
        raise BVHFileError(path, f"the arrays declare {total:,} bytes, more than max_bytes={max_bytes:,} "
                                 f"(BVH.load(path, max_bytes=...) raises it)")
    return out


def _header(path, z: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> tuple[tuple, np.dtype, int]:
    """(shape, dtype, header length) of a member's ``.npy`` header, checked against its declared size."""
    with z.open(info) as fh:
        try:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=10_000)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=10_000)
            else:
                raise BVHFileError(path, f"array {name} has .npy version {version}")
        except BVHFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever numpy says about a bad header
            raise BVHFileError(path, f"array {name} has an unreadable .npy header ({exc})") from None
        at = fh.tell()
    if fortran:
        raise BVHFileError(path, f"array {name} is in Fortran order")
    if dtype.hasobject or dtype.byteorder == ">" or (dtype.byteorder not in "=<|"):
        raise BVHFileError(path, f"array {name} has dtype {dtype.str}")
    count = math.prod(shape)
    if at + count * dtype.itemsize != info.file_size:
        raise BVHFileError(path, f"array {name} declares shape {shape} of {dtype.str} ({count * dtype.itemsize:,} "
                                 f"bytes) but its member holds {info.file_size - at:,}")
    return tuple(shape), dtype, at


def _read_meta(path, z: zipfile.ZipFile, info: zipfile.ZipInfo) -> dict:
    shape, dtype, at = _header(path, z, info, "meta")
    if dtype != np.uint8 or len(shape) != 1:
        raise BVHFileError(path, f"array meta has dtype {dtype} and shape {shape}, expected uint8 (n,)")
    with z.open(info) as fh:
        fh.read(at)
        text = fh.read(shape[0])
    try:
        meta = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise BVHFileError(path, f"unreadable metadata ({type(exc).__name__}: {exc})") from None
    return meta


def _read_array(path, z: zipfile.ZipFile, info: zipfile.ZipInfo, header, name: str) -> np.ndarray:
    shape, dtype, at = header
    n = math.prod(shape) * dtype.itemsize
    with z.open(info) as fh:
        fh.read(at)
        data = bytearray(n)
        got = fh.readinto(data) if n else 0
        while got < n:
            more = fh.readinto(memoryview(data)[got:])
            if not more:
                raise BVHFileError(path, f"array {name} ends after {got:,} of {n:,} bytes")
            got += more
    return np.frombuffer(data, dtype).reshape(shape)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_meta(path, meta) -> dict:
    """The metadata with every field's type and range checked; unknown fields are ignored."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise BVHFileError(path, "metadata does not name the bonsai-bvh format")
    version = meta.get("version")
    if isinstance(version, bool) or version not in READS:
        raise BVHFileError(path, f"format version {version!r}, this library reads version "
                                 f"{', '.join(map(str, READS))}")
    method = meta.get("method", "?")
    if not isinstance(method, str) or not 0 < len(method) <= 100:
        raise BVHFileError(path, f"metadata field 'method' must be a short string, got {_short(method)}")
    options = meta.get("options") or {}
    if not isinstance(options, dict):
        raise BVHFileError(path, f"metadata field 'options' must be an object, got {_short(options)}")
    for key, value in options.items():
        if not (value is None or isinstance(value, (bool, int, float, str))) or \
                (isinstance(value, float) and not math.isfinite(value) and value != math.inf):
            raise BVHFileError(path, f"option {key!r} must be a JSON number, string, boolean or null, "
                                     f"got {_short(value)}")
    for key in ("traversal_cost", "intersection_cost"):
        if key in options and not (_is_number(options[key]) and options[key] >= 0):
            raise BVHFileError(path, f"option {key!r} must be a finite number >= 0, got {_short(options[key])}")
    for key in ("max_leaf_size", "min_leaf_size"):
        value = options.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise BVHFileError(path, f"option {key!r} must be a positive integer, got {_short(value)}")
    for key, spec in _shared_options().items():  # and in the ranges the builders accept
        if key in options:
            try:
                _check_field(spec, options[key])
            except (TypeError, ValueError) as exc:
                raise BVHFileError(path, f"option {key!r} is out of the builders' range: {exc}") from None
    seconds = meta.get("build_seconds", 0.0)
    if not (_is_number(seconds) and seconds >= 0):
        raise BVHFileError(path, f"metadata field 'build_seconds' must be a finite number >= 0, got {_short(seconds)}")
    phases = meta.get("phases") or {}
    if not isinstance(phases, dict) or not all(_is_number(v) and v >= 0 for v in phases.values()):
        raise BVHFileError(path, f"metadata field 'phases' must map names to seconds >= 0, got {_short(phases)}")
    stats = meta.get("build_stats") or {}
    if not isinstance(stats, dict):
        raise BVHFileError(path, f"metadata field 'build_stats' must be an object, got {_short(stats)}")
    digest = meta.get("sha256")
    if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
        raise BVHFileError(path, f"metadata field 'sha256' must be 64 hex digits, got {_short(digest)}")
    return {"method": method, "options": dict(options), "build_seconds": float(seconds),
            "phases": {str(k): float(v) for k, v in phases.items()}, "build_stats": dict(stats), "sha256": digest}


def _shared_options() -> dict:
    """The options every builder takes and the BVH reads (cost constants, leaf sizes), with their
    ranges from ``options.BuildOptions``; ``n_threads`` depends on the machine and is left out."""
    from dataclasses import fields

    from .options import BuildOptions

    return {f.name: f for f in fields(BuildOptions) if f.name != "n_threads"}


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_lengths(path, headers) -> None:
    """dtypes, trailing shapes and the lengths that must agree, from the headers alone."""
    for name, (dtype, tail) in _ARRAYS.items():
        shape, got, _ = headers[name]
        if got != dtype or len(shape) != 1 + len(tail) or tuple(shape[1:]) != tail:
            want = f"(n, {', '.join(map(str, tail))})".replace(", )", ")")
            raise BVHFileError(path, f"array {name} has dtype {got} and shape {shape}, expected "
                                     f"{np.dtype(dtype)} and {want}")
    n = headers["node_first"][0][0]
    if n == 0 or any(headers[k][0][0] != n for k in ("node_lower", "node_upper", "node_count")):
        raise BVHFileError(path, "node arrays are empty or of different lengths")
    r = headers["prim_ids"][0][0]
    if r == 0 or any(headers[k][0][0] != r for k in ("ref_lower", "ref_upper")):
        raise BVHFileError(path, "reference arrays are empty or of different lengths")
    if headers["vertices"][0][0] == 0 or headers["faces"][0][0] == 0:
        raise BVHFileError(path, "empty mesh")
    if max(n, r, headers["vertices"][0][0], headers["faces"][0][0]) > np.iinfo(np.int32).max:
        raise BVHFileError(path, "more elements than 32-bit indices address")


def _check_structure(path, a) -> int:
    """Index ranges and tree shape; returns the depth. Pure numpy, no kernels."""
    v, f = a["vertices"], a["faces"]
    if not np.isfinite(v).all():
        raise BVHFileError(path, "non-finite vertices")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise BVHFileError(path, "face index out of range")
    first, count = a["node_first"], a["node_count"]
    n = first.shape[0]
    r = a["prim_ids"].shape[0]
    if a["prim_ids"].min() < 0 or a["prim_ids"].max() >= f.shape[0]:
        raise BVHFileError(path, "reference names a face out of range")
    if count.min() < 0:
        raise BVHFileError(path, "negative leaf count")
    inner = count == 0
    fi = first.astype(np.int64)
    if (inner & ((fi < 1) | (fi + 1 >= n))).any():
        raise BVHFileError(path, "an inner node's children are out of range")
    leaf = ~inner
    if (leaf & ((fi < 0) | (fi + count.astype(np.int64) > r))).any():  # references first .. first+count-1 < r
        raise BVHFileError(path, "a leaf's references are out of range")
    parents = np.zeros(n, np.int64)
    np.add.at(parents, fi[inner], 1)
    np.add.at(parents, fi[inner] + 1, 1)
    if parents[0] != 0 or (parents[1:] != 1).any():
        raise BVHFileError(path, "the nodes do not form one tree")
    # one parent each: walk level by level from the root; all N reached means a tree (no cycle)
    depth = seen = 0
    frontier = np.zeros(1, np.int64)
    while frontier.size and depth <= n:
        depth += 1
        seen += frontier.size
        c = fi[frontier[inner[frontier]]]
        frontier = np.concatenate([c, c + 1])
    if seen != n:
        raise BVHFileError(path, "the nodes do not form one tree")
    return depth


def _check_geometry(path, nodes: BinaryNodes, a, max_leaf_size=None) -> None:
    """Boxes nest and cover their triangles (``check_bvh``, plus each face's pieces reaching its
    box), and no leaf holds more references than the saved ``max_leaf_size``, so that
    ``BVH.check()`` of a loaded tree is always ``[]``."""
    problems = check_bvh(nodes, a["ref_lower"], a["ref_upper"], a["prim_ids"], a["vertices"], a["faces"],
                         max_leaf_size)
    if problems:
        raise BVHFileError(path, "; ".join(problems))
    tri = a["vertices"][a["faces"]]  # (F, 3, 3)
    order = np.argsort(a["prim_ids"], kind="stable")
    faces_of = a["prim_ids"][order]
    starts = np.flatnonzero(np.diff(faces_of, prepend=-1))  # every face has a reference (checked above)
    reach_lo = np.minimum.reduceat(a["ref_lower"][order], starts, axis=0)
    reach_hi = np.maximum.reduceat(a["ref_upper"][order], starts, axis=0)
    short = ~((reach_lo <= tri.min(axis=1)).all(axis=1) & (reach_hi >= tri.max(axis=1)).all(axis=1))
    if short.any():
        raise BVHFileError(path, f"{int(short.sum())} faces are not covered by their reference boxes, e.g. face "
                                 f"{int(np.flatnonzero(short)[0])}")
