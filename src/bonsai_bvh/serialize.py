"""Saving and loading a BVH: a versioned ``.npz`` of plain arrays, no pickle.

The archive holds the mesh, the binary nodes, the leaf references and a JSON metadata record
(format version, method, options, build report, and a SHA-256 digest of every array). ``load``
trusts nothing in the file: it checks the version, the digest, every array's dtype and shape,
every index range and that the nodes form one tree (one parent per node, all reachable), before
any compiled kernel sees the arrays; the tree depth is recomputed rather than read. A damaged,
foreign or hostile file therefore raises ``ValueError`` and never crashes a kernel.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .layouts.binary import BinaryNodes

FORMAT = "bonsai-bvh"
VERSION = 1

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


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_bvh(bvh, path) -> Path:
    """Write ``bvh`` to ``path`` atomically (temporary file, then rename)."""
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
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent if str(path.parent) else ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, meta=meta_bytes, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _fail(path, reason):
    return ValueError(f"{path}: not a valid bonsai-bvh file: {reason}")


def load_bvh(cls, path):
    """Read and verify a file written by :func:`save_bvh`; returns ``cls(...)``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise _fail(path, "not an .npz (zip) archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            missing = ({"meta"} | set(_ARRAYS)) - names
            if missing:
                raise _fail(path, f"missing arrays {sorted(missing)}")
            raw = {name: z[name] for name in ["meta", *_ARRAYS]}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        if "not a valid bonsai-bvh file" in str(exc):
            raise
        raise _fail(path, f"{type(exc).__name__}: {exc}") from None
    try:
        meta = json.loads(bytes(raw.pop("meta").astype(np.uint8)).decode("utf-8"))
    except Exception as exc:
        raise _fail(path, f"unreadable metadata ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _fail(path, "metadata does not name the bonsai-bvh format")
    if meta.get("version") != VERSION:
        raise _fail(path, f"format version {meta.get('version')!r}, this library reads version {VERSION}")
    for name, (dtype, tail) in _ARRAYS.items():
        a = raw[name]
        if a.dtype != dtype or a.ndim != 1 + len(tail) or a.shape[1:] != tail:
            raise _fail(path, f"array {name} has dtype {a.dtype} and shape {a.shape}, expected {np.dtype(dtype)} "
                              f"and (n, {', '.join(map(str, tail))})".replace(", )", ")"))
    if meta.get("sha256") != _digest(raw):
        raise _fail(path, "checksum mismatch (the file is damaged or was altered)")
    depth = _check_structure(path, raw)
    nodes = BinaryNodes(*(np.ascontiguousarray(raw[k]) for k in ("node_lower", "node_upper", "node_first",
                                                                  "node_count")))
    return cls(np.ascontiguousarray(raw["vertices"]), np.ascontiguousarray(raw["faces"]), nodes,
               np.ascontiguousarray(raw["ref_lower"]), np.ascontiguousarray(raw["ref_upper"]),
               np.ascontiguousarray(raw["prim_ids"]), depth, str(meta.get("method", "?")),
               dict(meta.get("options") or {}), float(meta.get("build_seconds", 0.0)),
               dict(meta.get("phases") or {}), dict(meta.get("build_stats") or {}))


def _check_structure(path, a) -> int:
    """Index ranges and tree shape; returns the depth. Pure numpy, no kernels."""
    v, f = a["vertices"], a["faces"]
    if v.shape[0] == 0 or f.shape[0] == 0:
        raise _fail(path, "empty mesh")
    if not np.isfinite(v).all():
        raise _fail(path, "non-finite vertices")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise _fail(path, "face index out of range")
    first, count = a["node_first"], a["node_count"]
    n = first.shape[0]
    if n == 0 or a["node_lower"].shape[0] != n or a["node_upper"].shape[0] != n or count.shape[0] != n:
        raise _fail(path, "node arrays are empty or of different lengths")
    r = a["prim_ids"].shape[0]
    if a["ref_lower"].shape[0] != r or a["ref_upper"].shape[0] != r or r == 0:
        raise _fail(path, "reference arrays are empty or of different lengths")
    if a["prim_ids"].min() < 0 or a["prim_ids"].max() >= f.shape[0]:
        raise _fail(path, "reference names a face out of range")
    if count.min() < 0:
        raise _fail(path, "negative leaf count")
    inner = count == 0
    fi = first.astype(np.int64)
    if (inner & ((fi < 1) | (fi + 1 >= n))).any():
        raise _fail(path, "an inner node's children are out of range")
    leaf = ~inner
    if (leaf & ((fi < 0) | (fi + count.astype(np.int64) > r))).any():
        raise _fail(path, "a leaf's references are out of range")
    parents = np.zeros(n, np.int64)
    np.add.at(parents, fi[inner], 1)
    np.add.at(parents, fi[inner] + 1, 1)
    if parents[0] != 0 or (parents[1:] != 1).any():
        raise _fail(path, "the nodes do not form one tree")
    # one parent each: walk level by level from the root; all N reached means a tree (no cycle)
    depth = seen = 0
    frontier = np.zeros(1, np.int64)
    while frontier.size and depth <= n:
        depth += 1
        seen += frontier.size
        c = fi[frontier[inner[frontier]]]
        frontier = np.concatenate([c, c + 1])
    if seen != n:
        raise _fail(path, "the nodes do not form one tree")
    return depth
