"""The corpus of hostile files in ``tests/data/hostile/``: how each was made and what it must do.

Every file is one that crashed, read outside its folder or ran away with memory or time before
issue 10 was fixed (the reproducers of the issue and the cases the fuzzers found), now with the
error it must raise. ``python -m tests.fuzz.corpus`` rewrites the folder; ``MANIFEST`` is what
``tests/test_fuzz_files.py`` replays. Files that refer outside the folder point at real files
beside it (``../bvh_v1.npz``, ``../bathroom_corner.ply.gz``) or at ``/etc/passwd``, so that a
loader that followed them would read something.
"""

from __future__ import annotations

import base64
import gzip
import io
import json
import struct
import zipfile
from pathlib import Path

import numpy as np

FOLDER = Path(__file__).resolve().parents[1] / "data" / "hostile"
TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)

#: file -> (loader "mesh" or "npz", keyword arguments, expected error class name, regex of its message)
MANIFEST = {
    "gltf_uri_parent.gltf": ("mesh", {}, "MeshLoadError", r"buffer 0's uri leaves the folder through '\.\.'"),
    "gltf_uri_percent.gltf": ("mesh", {}, "MeshLoadError", r"buffer 0's uri leaves the folder through '\.\.'"),
    "gltf_uri_absolute.gltf": ("mesh", {}, "MeshLoadError", r"buffer 0's uri is an absolute path"),
    "gltf_uri_scheme.gltf": ("mesh", {}, "MeshLoadError", r"names a URI scheme \('file'\)"),
    "instance_parent.json": ("mesh", {}, "MeshLoadError", r"instance 0's file leaves the folder through '\.\.'"),
    "gltf_dag_depth6.gltf": ("mesh", {}, "MeshLimitError", r"places meshes 1,111,111 times, more than max_instances"),
    "chain0.json": ("mesh", {}, "MeshLimitError", r"34,000,000 triangles, more than max_triangles=33,554,432"),
    "gltf_sparse_signed.gltf": ("mesh", {}, "MeshLoadError", r"sparse indices have componentType 5120"),
    "gltf_zero_accessor.gltf": ("mesh", {}, "MeshLimitError", r"accessor 0 .* past max_bytes"),
    "bomb.obj.gz": ("mesh", {"max_bytes": 1 << 20}, "MeshLimitError", r"max_bytes=1,048,576"),
    "ply_huge_count.ply": ("mesh", {}, "MeshLoadError", r"header says 1000000000000 vertex rows"),
    "gltf_overflow_matrix.gltf": ("mesh", {}, "MeshLoadError", r"non-finite"),
    "off_inf_index.off": ("mesh", {}, "MeshLoadError", r"a face index: 'inf' is not an integer"),
    "ply_fraction_index.ply": ("mesh", {}, "MeshLoadError", r"'1.5' is not an integer"),
    "npz_huge_header.npz": ("npz", {}, "BVHFileError", r"array vertices declares shape \(1000000000000, 3\)"),
    "npz_lzma.npz": ("npz", {}, "BVHFileError", r"compression method 14"),
    "npz_shrunk_box.npz": ("npz", {}, "BVHFileError", r"stick out of their parent"),
    "npz_moved_vertex.npz": ("npz", {}, "BVHFileError", r"stick out of their triangle's box|not covered"),
    "npz_leaf_past_end.npz": ("npz", {}, "BVHFileError", r"a leaf's references are out of range"),
    "npz_meta_types.npz": ("npz", {}, "BVHFileError", r"option 'traversal_cost' must be a finite number"),
    "npz_meta_bomb.npz": ("npz", {}, "BVHFileError", r"format version 7"),
}


def _gltf(uri: str, *, sparse_type: int | None = None) -> dict:
    doc = {"asset": {"version": "2.0"}, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
           "bufferViews": [{"buffer": 0, "byteLength": 36}], "buffers": [{"uri": uri, "byteLength": 36}]}
    if sparse_type is not None:
        blob = TRI.tobytes() + struct.pack("<b", -1) + b"\0\0\0" + np.array([9, 9, 9], np.float32).tobytes()
        doc["buffers"][0] = {"uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
                             "byteLength": len(blob)}
        doc["bufferViews"] += [{"buffer": 0, "byteOffset": 36, "byteLength": 1},
                               {"buffer": 0, "byteOffset": 40, "byteLength": 12}]
        doc["accessors"][0]["sparse"] = {"count": 1, "indices": {"bufferView": 1, "componentType": sparse_type},
                                         "values": {"bufferView": 2}}
    return doc


def _data_uri() -> str:
    return "data:application/octet-stream;base64," + base64.b64encode(TRI.tobytes()).decode()


def _small_tree():
    import bonsai_bvh

    rng = np.random.default_rng(3)
    v = (rng.random((20, 1, 3)) * 4 + rng.standard_normal((20, 3, 3)) * 0.3).reshape(-1, 3).astype(np.float32)
    f = np.arange(60, dtype=np.int32).reshape(-1, 3)
    return bonsai_bvh.build(v, f, method="sweep", max_leaf_size=2)


def _npz_arrays(bvh) -> dict:
    """The arrays of a saved tree, with the measured times zeroed so that the files come out the same."""
    import tempfile

    from bonsai_bvh import serialize

    with tempfile.TemporaryDirectory() as tmp:
        with np.load(bvh.save(Path(tmp) / "t.npz")) as z:
            arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta["build_seconds"] = 0.0
    meta["phases"] = {k: 0.0 for k in meta["phases"]}
    meta["sha256"] = serialize._digest(arrays)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    return arrays


def _entry(name: str) -> zipfile.ZipInfo:
    return zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))


def _npz_write(path: Path, arrays: dict, digest: bool = True, compression=zipfile.ZIP_STORED) -> None:
    from bonsai_bvh import serialize

    arrays = dict(arrays)
    if digest:
        meta = json.loads(bytes(arrays["meta"]).decode())
        meta["sha256"] = serialize._digest(arrays)
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with zipfile.ZipFile(path, "w", compression) as z:
        for k, a in arrays.items():
            b = io.BytesIO()
            np.save(b, np.asarray(a), allow_pickle=False)
            z.writestr(_entry(f"{k}.npy"), b.getvalue(), compress_type=compression)


def write(folder: Path = FOLDER) -> None:
    """(Re)write every corpus file into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)

    def put(name, data):
        (folder / name).write_bytes(data if isinstance(data, bytes) else json.dumps(data).encode())

    put("gltf_uri_parent.gltf", _gltf("../bvh_v1.npz"))
    put("gltf_uri_percent.gltf", _gltf("%2e%2e/bvh_v1.npz"))
    put("gltf_uri_absolute.gltf", _gltf("/etc/passwd"))
    put("gltf_uri_scheme.gltf", _gltf("file:///etc/passwd"))
    put("instance_parent.json", {"instances": [{"file": "../bathroom_corner.ply.gz"}]})
    dag = _gltf(_data_uri())
    dag["scenes"] = [{"nodes": [0]}]
    dag["nodes"] = [{"children": [i + 1] * 10} for i in range(6)] + [{"mesh": 0}]
    put("gltf_dag_depth6.gltf", json.dumps(dag, separators=(",", ":")).encode())
    put("chain4.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    for level in range(3, -1, -1):
        nxt = f"chain{level + 1}." + ("obj" if level == 3 else "json")
        put(f"chain{level}.json", json.dumps({"instances": [{"file": nxt}] * 100}, separators=(",", ":")).encode())
    put("gltf_sparse_signed.gltf", _gltf("", sparse_type=5120))
    zeros = _gltf(_data_uri())
    zeros["accessors"][0] = {"componentType": 5126, "count": 1 << 40, "type": "MAT4"}
    zeros["accessors"].append({"bufferView": 0, "componentType": 5121, "count": 3, "type": "SCALAR"})
    zeros["meshes"][0]["primitives"][0]["indices"] = 1
    put("gltf_zero_accessor.gltf", zeros)
    put("bomb.obj.gz", gzip.compress(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * (1 << 20), 9, mtime=0))
    put("ply_huge_count.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
                              b"property float y\nproperty float z\nend_header\n" + b"\0" * 64)
    huge = _gltf(_data_uri())
    huge["scenes"] = [{"nodes": [0]}]
    huge["nodes"] = [{"children": [1], "matrix": [1e308, 0, 0, 0, 0, 1e308, 0, 0, 0, 0, 1e308, 0, 0, 0, 0, 1]},
                     {"mesh": 0, "scale": [1e308, 1e308, 1e308]}]
    put("gltf_overflow_matrix.gltf", huge)
    put("off_inf_index.off", b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n4 0 1 3 inf\n")
    put("ply_fraction_index.ply", b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                                  b"property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
                                  b"end_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1.5 2\n4 0 1 3 2\n")
    arrays = _npz_arrays(_small_tree())
    with zipfile.ZipFile(folder / "npz_huge_header.npz", "w") as z:
        for k, a in arrays.items():
            b = io.BytesIO()
            np.save(b, a, allow_pickle=False)
            blob = b.getvalue()
            if k == "vertices":
                h = io.BytesIO()
                np.lib.format.write_array_header_1_0(h, {"descr": "<f4", "fortran_order": False,
                                                         "shape": (10**12, 3)})
                blob = h.getvalue() + blob[blob.index(b"\n") + 1 :]
            z.writestr(_entry(f"{k}.npy"), blob)
    _npz_write(folder / "npz_lzma.npz", arrays, digest=False, compression=zipfile.ZIP_LZMA)
    a = dict(arrays)
    inner = np.flatnonzero(a["node_count"] == 0)[1]
    up = a["node_upper"].copy()
    up[inner] = (a["node_lower"][inner] + a["node_upper"][inner]) / 2
    a["node_upper"] = up
    _npz_write(folder / "npz_shrunk_box.npz", a)
    a = dict(arrays)
    v = a["vertices"].copy()
    v[a["faces"][5, 0]] += 2.0
    a["vertices"] = v
    _npz_write(folder / "npz_moved_vertex.npz", a)
    a = dict(arrays)
    leaf = np.flatnonzero(a["node_count"] > 0)
    last = leaf[np.argmax(a["node_first"][leaf] + a["node_count"][leaf])]
    c = a["node_count"].copy()
    c[last] += 1
    a["node_count"] = c
    _npz_write(folder / "npz_leaf_past_end.npz", a)
    a = dict(arrays)
    meta = json.loads(bytes(a["meta"]).decode())
    meta["options"]["traversal_cost"] = "x"
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    _npz_write(folder / "npz_meta_types.npz", a)
    a = dict(arrays)
    a["vertices"] = np.zeros((4 << 20, 3), np.float32)  # 48 MiB declared, a few tens of KB deflated
    meta = json.loads(bytes(a["meta"]).decode())
    meta["version"] = 7
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    _npz_write(folder / "npz_meta_bomb.npz", a, digest=False, compression=zipfile.ZIP_DEFLATED)


def replay(name: str) -> BaseException | None:
    """Load corpus file ``name`` as its manifest says; returns the exception (None if it loaded)."""
    loader, kwargs, _, _ = MANIFEST[name]
    try:
        if loader == "mesh":
            from bonsai_bvh.io import load_mesh

            load_mesh(FOLDER / name, **kwargs)
        else:
            import bonsai_bvh

            bonsai_bvh.BVH.load(FOLDER / name, **kwargs)
    except Exception as exc:  # noqa: BLE001
        return exc
    return None


if __name__ == "__main__":
    write()
    for name in sorted(MANIFEST):
        print(f"{name:28s} {(FOLDER / name).stat().st_size:8,d} bytes  {type(replay(name)).__name__}")
