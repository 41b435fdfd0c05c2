"""The ``npz`` fuzzer: damaged and tampered tree files through ``BVH.load``.

Seeds: trees of every builder over a small soup with one large triangle (so the splitting
builders split), saved with ``BVH.save``. A case passes when ``load`` raises ``BVHFileError``, or
returns a tree that ``check()`` finds sound, whose ``stats()`` is JSON, and whose hits at widths
2, 4 and 8 equal those of a tree freshly built over the mesh it holds (the library promises the
same hits for every builder and layout). Anything else is a finding: another exception, a crash,
a loaded tree that answers wrongly.

Mutations: ``bytes`` (flips, splices, truncation of the archive), ``member`` (a member dropped,
doubled, added, recompressed with deflate/bzip2/lzma, an unknown method id, a lying size in the
zip directory), ``header`` (a ``.npy`` header's shape, dtype or order changed, the data kept),
``tamper`` (array elements set to edge values, boxes shrunk or grown a little, rows swapped,
an array's dtype or length changed, then the digest recomputed), ``damage`` (the same without
the digest), ``meta`` (a metadata field set to an edge value of another type or dropped).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from .harness import pick as _pick
from .harness import Case, Outcome, finding

NAME = "npz"
METHODS = ("sweep", "binned", "bonsai", "bonsais", "sweep_pre", "binned_pre", "sbvh")
_ARRAYS = ("vertices", "faces", "node_lower", "node_upper", "node_first", "node_count", "prim_ids", "ref_lower",
           "ref_upper")
_SEEDS: dict | None = None


def _mesh():
    rng = np.random.default_rng(17)
    c = rng.random((90, 3)) * 6
    v = (c[:, None, :] + rng.standard_normal((90, 3, 3)) * 0.4).reshape(-1, 3)
    v = np.concatenate([v, [[-1, -1, 3], [8, -1, 3], [-1, 8, 3.5]]]).astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    return v, f


def seeds() -> dict[str, bytes]:
    """method -> bytes of a saved tree."""
    global _SEEDS
    if _SEEDS is None:
        import tempfile

        import bonsai_bvh

        v, f = _mesh()
        _SEEDS = {}
        with tempfile.TemporaryDirectory() as tmp:
            for m in METHODS:
                p = bonsai_bvh.build(v, f, method=m, max_leaf_size=int(2 + METHODS.index(m) % 4)).save(
                    Path(tmp) / f"{m}.npz")
                _SEEDS[m] = p.read_bytes()
    return _SEEDS


def warm_up() -> None:
    """Build the seeds and load (or compile) the tracing kernels before the first timed case."""
    import bonsai_bvh

    seeds()
    v, f = _mesh()
    o, d = _rays(v)
    bvh = bonsai_bvh.build(v, f, method="sweep")
    for width in (2, 4, 8):
        bvh.intersect(o, d, width=width)


def _members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def _zip(members: dict[str, bytes], compression=zipfile.ZIP_STORED, extra: list | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as z:
        for name, blob in list(members.items()) + (extra or []):
            z.writestr(name, blob)
    return buf.getvalue()


def _arrays(members) -> dict[str, np.ndarray]:
    return {name[:-4]: np.load(io.BytesIO(blob), allow_pickle=False) for name, blob in members.items()}


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _redigest(arrays: dict) -> None:
    from bonsai_bvh import serialize

    meta = json.loads(bytes(arrays["meta"]).decode())
    try:
        meta["sha256"] = serialize._digest(arrays)
    except Exception:  # noqa: BLE001 - an array too broken to hash: keep the old digest
        pass
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)


def _edge_value(rng, a: np.ndarray, n_nodes: int, n_refs: int, n_faces: int, n_verts: int):
    if a.dtype.kind == "f":
        return _pick(rng, [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e38, -1e38, 3e38, 1e-45, 0.5, -1.0])
    return int(_pick(rng, [0, 1, -1, 2, n_nodes, n_nodes - 1, n_nodes - 2, n_refs, n_refs + 1, n_refs - 1, n_faces,
                           n_faces - 1, n_verts, n_verts - 1, 2**31 - 1, -(2**31), 255, 256]))


def _tamper(rng, arrays: dict) -> str:
    n, r = arrays["node_first"].shape[0], arrays["prim_ids"].shape[0]
    nf, nv = arrays["faces"].shape[0], arrays["vertices"].shape[0]
    name = str(_pick(rng, _ARRAYS))
    a = arrays[name].copy()
    op = int(rng.integers(6))
    if op <= 1 and a.size:  # edge values
        for _ in range(int(rng.integers(1, 4))):
            a.reshape(-1)[int(rng.integers(a.size))] = _edge_value(rng, a, n, r, nf, nv)
    elif op == 2 and a.dtype.kind == "f" and a.size:  # a box or vertex nudged by a little
        k = int(rng.integers(a.shape[0]))
        a[k] += _pick(rng, [-1, 1]) * _pick(rng, [1e-6, 1e-3, 0.1, 1.0]) * (np.abs(a[k]) + 1)
    elif op == 3 and a.shape[0] > 1:  # rows swapped
        i, j = (int(x) for x in rng.integers(a.shape[0], size=2))
        a[[i, j]] = a[[j, i]]
    elif op == 4:  # another dtype
        a = a.astype(_pick(rng, [np.int64, np.float64, np.int16, np.uint32, np.float32, np.int32]))
    else:  # another length
        keep = int(rng.integers(0, a.shape[0] + 2))
        a = np.concatenate([a, a[:2]])[:keep] if a.shape[0] else a
    arrays[name] = a
    return f"{name}:{op}"


def _meta(rng, arrays: dict) -> str:
    meta = json.loads(bytes(arrays["meta"]).decode())
    key = str(_pick(rng, ["format", "version", "method", "options", "build_seconds", "phases", "build_stats", "sha256",
                          "options.max_leaf_size", "options.traversal_cost", "options.intersection_cost"]))
    value = _pick(rng, [None, True, 0, -1, 1, 2, 1.5, 1e308, "", "x", "bonsai-bvh", [], [1], {}, {"a": "b"},
                        {"a": [1]}, "0" * 64, "NaN"])
    if "." in key:
        top, sub = key.split(".")
        if isinstance(meta.get(top), dict):
            meta[top][sub] = value
    elif rng.random() < 0.15:
        meta.pop(key, None)
    else:
        meta[key] = value
    text = json.dumps(meta)
    if value == "NaN":
        text = text.replace('"NaN"', "NaN")
    arrays["meta"] = np.frombuffer(text.encode(), np.uint8)
    return key


def _patch_directory(rng, data: bytes) -> bytes:
    """Set a field of a central-directory entry (sizes, method) to an edge value."""
    b = bytearray(data)
    at = [i for i in range(len(b) - 46) if b[i : i + 4] == b"PK\x01\x02"]
    if not at:
        return data
    i = at[int(rng.integers(len(at)))]
    field, width = [(10, 2), (20, 4), (24, 4), (8, 2)][int(rng.integers(4))]  # method, comp size, size, flags
    value = int(_pick(rng, [0, 1, 8, 9, 12, 14, 99, 0xFFFF, 0xFFFFFFFF, 1 << 31, 1 << 40 & 0xFFFFFFFF]))
    b[i + field : i + field + width] = (value & ((1 << (8 * width)) - 1)).to_bytes(width, "little")
    return bytes(b)


def make_case(seed: int, index: int) -> Case:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile's "Duplicate name" for the doubled members
        return _make_case(seed, index)


def _make_case(seed: int, index: int) -> Case:
    rng = np.random.default_rng([seed, index, 0x0B1])
    table = seeds()
    kind = str(_pick(rng, sorted(table)))
    data = table[kind]
    members = _members(data)
    mutation = str(_pick(rng, ["bytes", "member", "header", "tamper", "tamper", "tamper", "damage", "meta", "meta"]))
    detail = mutation
    if mutation == "bytes":
        b = bytearray(data)
        op = int(rng.integers(3))
        if op == 0:
            for _ in range(int(rng.integers(1, 9))):
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        elif op == 1:
            del b[int(rng.integers(len(b))):]
        else:
            at = int(rng.integers(len(b)))
            b[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
        data = bytes(b)
    elif mutation == "member":
        op = int(rng.integers(6))
        names = sorted(members)
        victim = names[int(rng.integers(len(names)))]
        if op == 0:
            members.pop(victim)
            data = _zip(members)
        elif op == 1:
            data = _zip(members, extra=[(victim, members[victim])])
        elif op == 2:
            data = _zip(members, extra=[("extra.npy", members[victim])])
        elif op == 3:
            data = _zip(members, _pick(rng, [zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA]))
        else:
            data = _patch_directory(rng, _zip(members, zipfile.ZIP_STORED if op == 4 else zipfile.ZIP_DEFLATED))
        detail = f"member:{op}"
    elif mutation == "header":
        names = sorted(members)
        victim = names[int(rng.integers(len(names)))]
        blob = members[victim]
        a = np.load(io.BytesIO(blob), allow_pickle=False)
        shape = list(a.shape)
        op = int(rng.integers(4))
        if op == 0:
            shape[0] = int(_pick(rng, [0, 1, shape[0] + 1, 10**12, 2**31, 2**62]))
        elif op == 1:
            shape = shape[:-1] if len(shape) > 1 else shape + [3]
        descr = _pick(rng, ["<f4", "<i4", ">f4", ">i4", "<f8", "<i8", "|u1", "|O", "<U3", "|V12"]) if op == 2 else \
            np.lib.format.dtype_to_descr(a.dtype)
        header = {"descr": descr, "fortran_order": bool(op == 3), "shape": tuple(shape)}
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, header)
        start = blob.index(b"\n") + 1
        members[victim] = buf.getvalue() + blob[start:]
        data = _zip(members)
        detail = f"header:{victim}:{op}"
    elif mutation in ("tamper", "damage", "meta"):
        arrays = _arrays(members)
        detail = _tamper(rng, arrays) if mutation != "meta" else _meta(rng, arrays)
        if mutation == "tamper":
            _redigest(arrays)
        members = {f"{k}.npy": _npy(np.asarray(v)) for k, v in arrays.items()}
        data = _zip(members)
        detail = f"{mutation}:{detail}"
    kwargs = {"max_bytes": int(_pick(rng, [1 << 30, 1 << 20, 60_000]))} if rng.random() < 0.3 else {}
    return Case({"t.npz": data}, "t.npz", kwargs, kind, detail.split(":")[0])


def _rays(v: np.ndarray, n: int = 96):
    rng = np.random.default_rng(5)
    lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
    ext = np.maximum(hi - lo, 1e-3)
    target = v[rng.integers(0, len(v), n)].astype(np.float64)
    origin = (lo + hi) / 2 + rng.standard_normal((n, 3)) * ext * 2
    return origin.astype(np.float32), (target - origin).astype(np.float32)


def run_case(case: Case, folder: Path) -> Outcome:
    import bonsai_bvh
    from bonsai_bvh.serialize import BVHFileError

    path = folder / case.entry
    path.write_bytes(case.files[case.entry])
    try:
        bvh = bonsai_bvh.BVH.load(path, **case.kwargs)
    except BVHFileError as exc:
        return Outcome("refused", exc.reason[:120])
    except Exception as exc:  # noqa: BLE001
        return finding(exc)
    try:
        problems = bvh.check()
        if problems:
            return Outcome("finding", f"a loaded tree has problems: {problems[:2]}")
        json.dumps(bvh.stats())
        o, d = _rays(bvh.vertices)
        fresh = bonsai_bvh.build(bvh.vertices, bvh.faces, method="sweep").intersect(o, d)
        for width in (2, 4, 8):
            hits = bvh.intersect(o, d, width=width)
            if not (np.array_equal(hits.face, fresh.face) and np.array_equal(hits.t, fresh.t)):
                bad = int(np.flatnonzero((hits.face != fresh.face) | (hits.t != fresh.t))[0])
                return Outcome("finding", f"a loaded tree answers wrongly at width {width}: ray {bad} hits face "
                                          f"{hits.face[bad]} at {hits.t[bad]}, a fresh tree face {fresh.face[bad]} "
                                          f"at {fresh.t[bad]}")
    except Exception as exc:  # noqa: BLE001
        return finding(exc)
    return Outcome("ok", f"{bvh.n_triangles} triangles")


__all__ = ["NAME", "make_case", "run_case", "seeds", "warm_up"]
