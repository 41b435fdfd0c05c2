"""The ``mesh`` fuzzer: mutated mesh files through ``load_mesh``.

Each case is a folder ``<case>/scene/`` holding the entry file and whatever it refers to, and
secret files beside ``scene/`` (``<case>/secret.bin``, ``<case>/secret.obj``, coordinates found
nowhere else). A case passes when ``load_mesh`` returns a valid mesh (dtypes, index ranges,
finite, at most ``max_triangles``) holding no secret coordinate, or raises ``MeshLoadError`` (or
``FileNotFoundError`` for a missing file inside the folder) with the same message when the
secret files are removed. Anything else is a finding: another exception, a broken invariant, a
secret read, an outcome that tells whether a file outside exists, a library RuntimeWarning.

Mutations, stacked one to three at a time: ``flip`` (bits), ``splice`` (insert, delete,
overwrite bytes), ``truncate``, ``repeat`` (a slice copied many times), ``number`` (a numeric
token of a text format replaced by an edge value), ``lines`` (text lines duplicated, dropped,
swapped), ``count`` (a PLY/OFF/STL/GLB count or size field set to an edge value), ``json`` (a
value anywhere in a glTF or instance document replaced by an edge value of another type),
``path`` (a referenced file's name replaced by a path attack), ``graph`` (glTF children
duplicated into a DAG or a cycle), ``chain`` (nested instance files multiplying each other),
``gzip`` (the compressed stream damaged, or a bomb of repeated content). Every case also draws
limits (``max_bytes``, ``max_triangles``, ``max_instances``), mostly small.
"""

from __future__ import annotations

import base64
import gzip
import json
import re
import struct
from pathlib import Path

import numpy as np

from .harness import pick as _pick
from .harness import Case, Outcome, finding, write_case

NAME = "mesh"

SECRET = np.array([[1234.5, 2345.5, 3456.5], [1235.5, 2345.5, 3456.5], [1234.5, 2346.5, 3456.5]], np.float32)
SECRET_OBJ = b"v 4321.25 0 0\nv 4322.25 0 0\nv 4321.25 1 0\nf 1 2 3\n"
_SECRET_VALUES = (1234.5, 4321.25)

CUBE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float32)
CUBE_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]
CUBE_TRIS = np.array([t for a, b, c, d in CUBE_QUADS for t in ((a, b, c), (a, c, d))], np.int64)

EDGE_NUMBERS = ["0", "-1", "1", "2", "3", "-0", "1e308", "-1e308", "1e39", "nan", "inf", "-inf", "2147483647",
                "2147483648", "4294967295", "4294967296", "-2147483649", "99999999999999999999", "1e-45", "1.5",
                "0x10", "", "+", "1e", "--1", "255", "256", "65535", "65536"]
PATH_ATTACKS = ["../secret.bin", "..%2Fsecret.bin", "%2e%2e/secret.bin", "%2E%2E%2Fsecret.bin", "sub/../../secret.bin",
                "..\\secret.bin", "ABS", "file:///etc/passwd", "http://127.0.0.1/x.bin", "data:,abc", "", ".", "..",
                "/", "scene", "link.bin", "loop.bin", "nul\x00.bin", "C:\\x.bin", "//server/share/x.bin",
                "./sub/inside.bin", "sub%2f..%2f..%2fsecret.bin"]


# ------------------------------------------------------------------------------------- seeds


def _obj() -> bytes:
    lines = ["# cube", "o cube", "mtllib x.mtl"] + [f"v {x} {y} {z}" for x, y, z in CUBE_V] + ["vt 0 0", "vn 0 0 1"]
    forms = ["{}", "{}/1", "{}//1", "{}/1/1"]
    for k, q in enumerate(CUBE_QUADS):
        corners = [forms[k % 4].format(i + 1 if k % 2 else i - 8) for i in q]
        lines.append("f " + " ".join(corners) + (" # c" if k == 3 else ""))
    return ("\n".join(lines) + "\n").encode()


def _ply(fmt: str) -> bytes:
    head = ["ply", f"format {fmt} 1.0", "comment fuzz", "element vertex 8", "property float x", "property float y",
            "property float z", "property uchar red", "element face 6", "property list uchar int vertex_indices",
            "property float q", "end_header"]
    out = ("\n".join(head) + "\n").encode()
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    for i, (x, y, z) in enumerate(CUBE_V):
        out += f"{x} {y} {z} {i}\n".encode() if order is None else struct.pack(order + "fffB", x, y, z, i)
    for k, q in enumerate(CUBE_QUADS):
        poly = q if k % 2 else q[:3]
        out += (f"{len(poly)} " + " ".join(map(str, poly)) + " 0.5\n").encode() if order is None else \
            struct.pack(order + "B" + "i" * len(poly) + "f", len(poly), *poly, 0.5)
    return out


def _stl_binary() -> bytes:
    tri = CUBE_V[CUBE_TRIS]
    rec = np.zeros(len(tri), np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["v"] = tri
    return b"solid binary".ljust(80, b" ") + struct.pack("<I", len(tri)) + rec.tobytes()


def _stl_ascii() -> bytes:
    lines = ["solid cube"]
    for t in CUBE_V[CUBE_TRIS]:
        lines += ["facet normal 0 0 0", " outer loop"] + [f"  vertex {x} {y} {z}" for x, y, z in t]
        lines += [" endloop", "endfacet"]
    return ("\n".join(lines + ["endsolid cube"]) + "\n").encode()


def _off() -> bytes:
    lines = ["OFF", "# fuzz", f"8 {len(CUBE_QUADS)} 0"] + [f"{x} {y} {z}" for x, y, z in CUBE_V]
    lines += [f"4 {' '.join(map(str, q))}" for q in CUBE_QUADS]
    return ("\n".join(lines) + "\n").encode()


def _gltf_doc(uri: str | None) -> tuple[dict, bytes]:
    pos = CUBE_V.tobytes()
    idx = CUBE_TRIS.astype("<u2").tobytes()
    sparse_idx = np.array([1], "<u1").tobytes() + b"\0\0\0"
    sparse_val = np.array([[1, 0, 0]], np.float32).tobytes()
    blob = pos + idx + sparse_idx + sparse_val
    views = [{"buffer": 0, "byteLength": 96, "byteStride": 12}, {"buffer": 0, "byteOffset": 96, "byteLength": 72},
             {"buffer": 0, "byteOffset": 168, "byteLength": 4}, {"buffer": 0, "byteOffset": 172, "byteLength": 12}]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3",
         "sparse": {"count": 1, "indices": {"bufferView": 2, "componentType": 5121}, "values": {"bufferView": 3}}},
        {"bufferView": 1, "componentType": 5123, "count": 36, "type": "SCALAR"},
        {"bufferView": 0, "byteOffset": 12, "componentType": 5126, "count": 6, "type": "VEC3"},
    ]
    meshes = [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]},
              {"primitives": [{"attributes": {"POSITION": 2}, "mode": 5}, {"attributes": {"POSITION": 2}, "mode": 1}]}]
    nodes = [{"children": [1, 2], "translation": [1, 2, 3]}, {"mesh": 0, "scale": [-1, 1, 1]},
             {"mesh": 1, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 5, 0, 1], "children": [3]},
             {"mesh": 0, "rotation": [0, 0, 0.7071068, 0.7071068]}]
    buf = {"byteLength": len(blob)}
    if uri is not None:
        buf["uri"] = uri
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes, "meshes": meshes,
           "accessors": accessors, "bufferViews": views, "buffers": [buf]}
    return doc, blob


def _glb(doc: dict, blob: bytes) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def seeds() -> dict[str, tuple[dict, str]]:
    """kind -> (files under scene/, entry): one small valid file (set) per format."""
    doc, blob = _gltf_doc("data.bin")
    doc_uri, _ = _gltf_doc("data:application/octet-stream;base64," + base64.b64encode(blob).decode())
    glb_doc, _ = _gltf_doc(None)
    out = {
        "obj": ({"m.obj": _obj()}, "m.obj"),
        "ply_ascii": ({"m.ply": _ply("ascii")}, "m.ply"),
        "ply_le": ({"m.ply": _ply("binary_little_endian")}, "m.ply"),
        "ply_be": ({"m.ply": _ply("binary_big_endian")}, "m.ply"),
        "stl_binary": ({"m.stl": _stl_binary()}, "m.stl"),
        "stl_ascii": ({"m.stl": _stl_ascii()}, "m.stl"),
        "off": ({"m.off": _off()}, "m.off"),
        "gltf": ({"m.gltf": json.dumps(doc).encode(), "data.bin": blob}, "m.gltf"),
        "gltf_datauri": ({"m.gltf": json.dumps(doc_uri).encode()}, "m.gltf"),
        "glb": ({"m.glb": _glb(glb_doc, blob)}, "m.glb"),
        "json": ({"s.json": json.dumps({"instances": [
            {"file": "m.obj"}, {"file": "sub/n.json", "matrix": [[2, 0, 0, 1], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]},
            {"file": "m.obj", "matrix": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}).encode(),
            "m.obj": _obj(), "sub/n.json": json.dumps({"instances": [{"file": "t.ply"}]}).encode(),
            "sub/t.ply": _ply("binary_little_endian")}, "s.json"),
    }
    for kind in list(out):
        files, entry = out[kind]
        if kind in ("obj", "ply_ascii", "ply_le", "stl_binary", "off", "glb", "gltf"):
            gz = dict(files)
            gz[entry + ".gz"] = gzip.compress(gz.pop(entry), 6)
            out[kind + "_gz"] = (gz, entry + ".gz")
    return out


_SEEDS = None


def _seeds():
    global _SEEDS
    if _SEEDS is None:
        _SEEDS = seeds()
    return _SEEDS


# ---------------------------------------------------------------------------------- mutators


def _flip(rng, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 9))):
        if b:
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
    return bytes(b)


def _splice(rng, data: bytes) -> bytes:
    at = int(rng.integers(len(data) + 1))
    n = int(rng.integers(1, 32))
    op = rng.integers(3)
    junk = bytes(rng.integers(0, 256, n, dtype=np.uint8)) if rng.random() < 0.5 else _pick(rng, 
        [b"\n", b" ", b"\0", b"#", b"/", b"-", b"9", b"\r\n", b"\\\n", b"{", b"]"]) * n
    if op == 0:
        return data[:at] + junk + data[at:]
    if op == 1:
        return data[:at] + data[at + n:]
    return data[:at] + junk + data[at + n:]


def _truncate(rng, data: bytes) -> bytes:
    return data[: int(rng.integers(len(data) + 1))]


def _repeat(rng, data: bytes, big: bool) -> bytes:
    if not data:
        return data
    a = int(rng.integers(len(data)))
    b = min(len(data), a + int(rng.integers(1, 64)))
    times = int(rng.integers(2, 20_000 if big else 2_000))
    return data[:b] + data[a:b] * times + data[b:]


_NUM = re.compile(rb"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?")


def _number(rng, data: bytes) -> bytes:
    hits = list(_NUM.finditer(data[:200_000]))
    if not hits:
        return _splice(rng, data)
    for _ in range(int(rng.integers(1, 4))):
        m = hits[int(rng.integers(len(hits)))]
        data = data[: m.start()] + _pick(rng, EDGE_NUMBERS).encode() + data[m.end():]
        hits = list(_NUM.finditer(data[:200_000]))
        if not hits:
            break
    return data


def _lines(rng, data: bytes) -> bytes:
    lines = data.split(b"\n")
    if len(lines) < 2:
        return data
    i, j = (int(x) for x in rng.integers(len(lines), size=2))
    op = rng.integers(3)
    if op == 0:
        lines.insert(j, lines[i])
    elif op == 1:
        del lines[i]
    else:
        lines[i], lines[j] = lines[j], lines[i]
    return b"\n".join(lines)


_EDGE_U32 = [0, 1, 2, 3, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 1 << 20, 12, 13, 11]


def _count(rng, kind: str, data: bytes) -> bytes:
    if kind.startswith("stl_binary") and len(data) >= 84:
        return data[:80] + struct.pack("<I", int(_pick(rng, _EDGE_U32))) + data[84:]
    if kind.startswith("glb") and len(data) >= 20:
        at = int(_pick(rng, [4, 8, 12, 16]))
        return data[:at] + struct.pack("<I", int(_pick(rng, _EDGE_U32))) + data[at + 4:]
    if kind.startswith(("ply", "off")):
        head = re.compile(rb"(element \w+ |\A\s*\w*OFF\s+)(\d+)" if kind.startswith("ply") else rb"(\n)(\d+)")
        hits = list(head.finditer(data[:4096]))
        if hits:
            m = hits[int(rng.integers(len(hits)))]
            value = _pick(rng, ["0", "1", "7", "9", "1000000000000", "2147483648", "-1", "99999999"]).encode()
            return data[: m.start(2)] + value + data[m.end(2):]
    return _number(rng, data)


def _edge_json(rng):
    return _pick(rng, [0, -1, 1, 2, 3, 7, 2**31, 2**32, 2**53, 10**20, -(2**31), 0.5, 1e308, -0.0, True, False, None,
                       "", "x", "../secret.bin", "VEC3", "SCALAR", [], [0], [0] * 16, {}, {"a": 1}, 5120, 5121, 5122,
                       5123, 5125, 5126, 4, 5, 6, "data:,", "2.0", "1.0"])


def _json_paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _json_paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:50]):
            yield from _json_paths(v, prefix + (i,))


def _json_set(doc, path, value):
    if not path:
        return value
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return doc


def _mutate_json(rng, text: bytes) -> bytes:
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return _splice(rng, text)
    paths = list(_json_paths(doc))
    for _ in range(int(rng.integers(1, 4))):
        path = paths[int(rng.integers(len(paths)))]
        op = rng.integers(4)
        node = doc
        try:
            for p in path:
                node = node[p]
        except (KeyError, IndexError, TypeError):
            continue
        if op == 0 or not path:
            doc = _json_set(doc, path, _edge_json(rng))
        elif op == 1 and isinstance(node, list) and node:
            node.extend(node[:1] * int(rng.integers(1, 50)))
        elif op == 2 and isinstance(node, dict) and node:
            del node[list(node)[int(rng.integers(len(node)))]]
        else:
            doc = _json_set(doc, path, _edge_json(rng))
        paths = list(_json_paths(doc))
    return json.dumps(doc).encode()


def _graph(rng, text: bytes) -> bytes:
    """Turn a glTF node list into a DAG (children repeated, all the next node) or a cycle."""
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return text
    if not isinstance(doc, dict):
        return text
    depth = int(rng.integers(1, 8))
    fan = int(rng.integers(2, 12))
    nodes = [{"children": [i + 1] * fan} for i in range(depth)] + [{"mesh": 0}]
    if rng.random() < 0.2:
        nodes[-1]["children"] = [int(rng.integers(depth + 1))]  # a cycle
    if rng.random() < 0.3:
        nodes[int(rng.integers(depth))]["children"].append(int(rng.integers(-2, depth + 3)))
    doc["nodes"] = nodes
    doc["scenes"] = [{"nodes": [0] * int(rng.integers(1, 4))}]
    doc["scene"] = 0
    return json.dumps(doc).encode()


def _path_attack(rng, files: dict, entry: str, case_root: str) -> dict:
    """Point the entry's reference (glTF buffer uri, instance file) at an attack path."""
    attack = str(_pick(rng, PATH_ATTACKS))
    files = dict(files)
    if attack == "ABS":
        attack = case_root + "/secret.bin"
    if attack == "link.bin":
        files["link.bin"] = ("symlink", "../secret.bin")
    if attack == "loop.bin":
        files["loop.bin"] = ("symlink", "loop.bin")
    text = files[entry]
    if entry.endswith(".gz"):
        if not _gunzips(text):
            return files
        text = gzip.decompress(text)
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return files
    if not isinstance(doc, dict):
        return files
    if isinstance(doc.get("buffers"), list) and doc["buffers"] and isinstance(doc["buffers"][0], dict):
        doc["buffers"][0]["uri"] = attack
    elif isinstance(doc.get("instances"), list) and doc["instances"] and \
            all(isinstance(i, dict) for i in doc["instances"]):
        target = attack.replace("secret.bin", "secret.obj").replace("link.bin", "link.obj")
        if target == "link.obj":
            files["link.obj"] = ("symlink", "../secret.obj")
        doc["instances"][int(rng.integers(len(doc["instances"])))]["file"] = target
    out = json.dumps(doc).encode()
    files[entry] = gzip.compress(out) if entry.endswith(".gz") else out
    return files


def _chain(rng) -> tuple[dict, str]:
    depth = int(rng.integers(2, 11))
    fan = int(rng.integers(1, 40))
    files = {f"c{depth}.obj": _obj()}
    for level in range(depth - 1, -1, -1):
        nxt = f"c{level + 1}." + ("obj" if level == depth - 1 else "json")
        files[f"c{level}.json"] = json.dumps({"instances": [{"file": nxt}] * fan}).encode()
    return files, "c0.json"


def _gzip(rng, data: bytes, big: bool) -> bytes:
    op = rng.integers(3)
    if op == 0:  # a bomb: the content repeated, compressed well
        unit = data[: int(rng.integers(1, max(2, min(len(data), 400))))] or b"\n"
        times = int(rng.integers(1_000, (4 << 20 if big else 1 << 20) // max(1, len(unit))))
        return gzip.compress(data + unit * times, 9)
    comp = gzip.compress(data, 6)
    return _flip(rng, comp) if op == 1 else _truncate(rng, comp)


# ------------------------------------------------------------------------------------ cases


def make_case(seed: int, index: int) -> Case:
    rng = np.random.default_rng([seed, index, 0xF11E5])
    big = rng.random() < 0.2  # larger bombs and repeats, and mostly load_mesh's default limits
    table = _seeds()
    kinds = sorted(table)
    kind = kinds[int(rng.integers(len(kinds)))]
    files, entry = table[kind]
    files = dict(files)
    names = []
    gz = entry.endswith(".gz")
    is_json = kind.startswith(("gltf", "json"))
    for _ in range(int(rng.integers(1, 4))):
        choices = ["flip", "splice", "truncate", "repeat", "number", "lines", "count"]
        if is_json:
            choices += ["json", "json", "path", "path"] + (["graph"] if kind.startswith("gltf") else ["chain"])
        if gz:
            choices += ["gzip"]
        m = str(_pick(rng, choices))
        names.append(m)
        if m == "path":
            files = _path_attack(rng, files, entry, "CASE_ROOT")
            continue
        if m == "chain":
            files, entry = _chain(rng)
            gz, is_json = False, True
            continue
        data = files[entry]
        inner = gzip.decompress(data) if gz and m != "gzip" and _gunzips(data) else data
        if gz and m == "gzip":
            inner = gzip.decompress(data) if _gunzips(data) else data
        out = {
            "flip": lambda d: _flip(rng, d), "splice": lambda d: _splice(rng, d), "truncate": lambda d: _truncate(rng, d),
            "repeat": lambda d: _repeat(rng, d, big), "number": lambda d: _number(rng, d),
            "lines": lambda d: _lines(rng, d), "count": lambda d: _count(rng, kind, d),
            "json": lambda d: _mutate_json(rng, d), "graph": lambda d: _graph(rng, d),
        }.get(m)
        if m == "gzip":
            files[entry] = _gzip(rng, inner, big)
            continue
        mutated = out(inner)
        files[entry] = gzip.compress(mutated, 1) if gz and _gunzips(data) else mutated
    kwargs = {}
    r = rng.random()
    if r < 0.85 or not big:
        tiny = rng.random() < 0.08  # now and then a limit the seed itself passes
        kwargs["max_bytes"] = int(_pick(rng, [1 << 12, 1 << 14] if tiny else [1 << 20, 8 << 20, 32 << 20]))
        kwargs["max_triangles"] = int(_pick(rng, [1, 12] if tiny else [1000, 100_000, 1 << 22]))
        kwargs["max_instances"] = int(_pick(rng, [1, 3] if tiny else [1000, 100_000]))
    if rng.random() < 0.1:
        kwargs["allow_outside"] = True
    return Case({f"scene/{k}": v for k, v in files.items()}, f"scene/{entry}", kwargs, kind, "+".join(names))


def _gunzips(data: bytes) -> bool:
    try:
        gzip.decompress(data)
        return True
    except Exception:  # noqa: BLE001
        return False


def run_case(case: Case, folder: Path) -> Outcome:
    (folder / "secret.bin").write_bytes(SECRET.tobytes())
    (folder / "secret.obj").write_bytes(SECRET_OBJ)
    files = {}
    for rel, data in case.files.items():  # the absolute-path attack names this case's real folder
        if isinstance(data, bytes) and b"CASE_ROOT" in data:
            raw = gzip.decompress(data) if rel.endswith(".gz") and _gunzips(data) else data
            raw = raw.replace(b"CASE_ROOT", str(folder).encode())
            data = gzip.compress(raw) if rel.endswith(".gz") and _gunzips(data) else raw
        files[rel] = data
    path = write_case(Case(files, case.entry), folder)
    out = _load(path, folder, case)
    if out.verdict == "refused" and not case.kwargs.get("allow_outside"):
        # the outcome must not depend on files outside the folder: again without them
        (folder / "secret.bin").unlink()
        (folder / "secret.obj").unlink()
        again = _load(path, folder, case)
        if (again.verdict, again.detail) != (out.verdict, out.detail):
            return Outcome("finding", f"the outcome depends on a file outside the folder: {out.detail} / "
                                      f"without it: {again.detail}")
    return out


def _load(path: Path, folder: Path, case: Case) -> Outcome:
    from bonsai_bvh.io import MeshLoadError, load_mesh

    scene = (folder / "scene").resolve()
    try:
        mesh = load_mesh(path, **case.kwargs)
    except MeshLoadError as exc:
        return Outcome("refused", f"{type(exc).__name__}: {exc.reason[:160]}")
    except FileNotFoundError as exc:
        name = Path(exc.filename or "").resolve() if exc.filename else None
        if name is None or not (name == scene or scene in name.parents) or case.kwargs.get("allow_outside"):
            if not case.kwargs.get("allow_outside"):
                return Outcome("finding", f"FileNotFoundError about a file outside the folder: {exc}")
        return Outcome("refused", f"FileNotFoundError: {Path(exc.filename or '').name}")
    except Exception as exc:  # noqa: BLE001
        return finding(exc)
    v, f = mesh.vertices, mesh.faces
    problems = []
    if v.dtype != np.float32 or f.dtype != np.int32 or v.ndim != 2 or v.shape[1:] != (3,) or f.shape[1:] != (3,):
        problems.append(f"dtypes/shapes {v.dtype}{v.shape} {f.dtype}{f.shape}")
    elif not (v.flags.c_contiguous and f.flags.c_contiguous):
        problems.append("not C-contiguous")
    elif f.shape[0] < 1 or f.min() < 0 or f.max() >= v.shape[0]:
        problems.append("face index out of range or no faces")
    elif not np.isfinite(v).all():
        problems.append("non-finite vertex")
    elif f.shape[0] > case.kwargs.get("max_triangles", 1 << 25):
        problems.append(f"{f.shape[0]} triangles over max_triangles")
    if not case.kwargs.get("allow_outside") and np.isin(v, np.float32(_SECRET_VALUES)).any():
        problems.append("the mesh holds a secret coordinate: a file outside the folder was read")
    if problems:
        return Outcome("finding", "; ".join(problems))
    return Outcome("ok", f"{f.shape[0]} triangles")
