"""glTF 2.0 reader (``.gltf`` JSON and ``.glb`` binary), geometry only.

Every mesh primitive reachable from the default scene's node graph is read (without a
``scene``/``scenes``, every root node; without nodes, every mesh untransformed), transformed to
world space with the node transforms (``matrix``, or ``translation``/``rotation``/``scale``)
and concatenated. Primitive modes 4 (triangles), 5 (strip) and 6 (fan) are read, indexed or not;
points and lines are skipped. Accessors may use any ``componentType``, ``byteOffset``,
``byteStride``, ``normalized`` integer positions (KHR_mesh_quantization) and ``sparse``
substitution (sparse indices of an unsigned type, as the specification requires). Buffers come
from the GLB ``BIN`` chunk, ``data:`` base64 URIs, or files in the ``.gltf``'s folder (see
``load_mesh``'s ``allow_outside``). Where a node's transform mirrors (negative determinant) the
triangle winding is reversed, as the glTF specification asks, so that front faces stay front faces.

Hostile files: before any buffer is read, the node graph is checked for cycles and the node
placements and triangles it expands to are counted (a node listed as the child of several nodes,
which the specification forbids but exporters write, counts once per path from a root), against
``max_instances`` and ``max_triangles``; accessor data counts against ``max_bytes``. Only the
vertices that a primitive's indices use are kept, so the vertices are bounded by the triangles.
The triangles come in the order of a depth-first walk of the scene, primitive by primitive.
"""

from __future__ import annotations

import base64
import binascii
import json
import struct
from pathlib import Path
from urllib.parse import unquote_to_bytes

import numpy as np

from ._common import FormatError
from ._limits import Limits, place, read_bytes, resolve_reference

__all__ = ["parse_gltf", "parse_glb"]

_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_UNSIGNED_INDEX = (5121, 5123, 5125)  # the only componentTypes glTF allows for indices and sparse indices
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE = {"i1": 127.0, "u1": 255.0, "i2": 32767.0, "u2": 65535.0}
_UNSUPPORTED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression")
_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942


def _int(value, what: str, low: int = 0) -> int:
    """A JSON integer ``>= low`` (``true``, ``1.5`` and strings are refused)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise FormatError(f"{what} must be an integer >= {low}, got {value!r}")
    return value


def _dict(value, what: str) -> dict:
    if not isinstance(value, dict):
        raise FormatError(f"{what} is not a JSON object")
    return value


def _list(value, what: str) -> list:
    if not isinstance(value, list):
        raise FormatError(f"{what} is not a JSON list")
    return value


class _Document:
    """A parsed glTF JSON document plus lazy, budgeted access to its buffers and accessors."""

    def __init__(self, doc: dict, path: Path, bin_chunk: bytes | None, limits: Limits):
        if not isinstance(doc, dict):
            raise FormatError("the glTF JSON is not an object")
        asset = _dict(doc.get("asset", {}), "asset")
        version = str(asset.get("version", "2.0"))
        if not version.startswith("2"):
            raise FormatError(f"glTF version {version} is not supported (only 2.x)")
        required = [e for e in _list(doc.get("extensionsRequired", []), "extensionsRequired") if e in _UNSUPPORTED]
        if required:
            raise FormatError(f"requires the unsupported extension {required[0]}")
        self.doc, self.path, self.bin_chunk, self.limits = doc, path, bin_chunk, limits
        self._buffers: dict[int, bytes] = {}
        self._accessors: dict[int, np.ndarray] = {}
        self._accessor_bytes = 0

    def items(self, kind: str) -> list:
        return _list(self.doc.get(kind, []), kind)

    def item(self, kind: str, index) -> dict:
        items = self.items(kind)
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
            raise FormatError(f"{kind} index {index!r} is out of range ({len(items)} {kind})")
        return _dict(items[index], f"{kind} {index}")

    def buffer(self, index) -> bytes:
        spec = self.item("buffers", index)
        if index not in self._buffers:
            self._buffers[index] = self._load_buffer(index, spec)
        return self._buffers[index]

    def _load_buffer(self, index: int, spec: dict) -> bytes:
        uri = spec.get("uri")
        what = f"buffer {index}'s uri"
        if uri is None:
            if self.bin_chunk is None or index != 0:
                raise FormatError(f"buffer {index} has no uri and there is no GLB BIN chunk")
            data = self.bin_chunk
        elif isinstance(uri, str) and uri.startswith("data:"):
            header, _, payload = uri.partition(",")
            try:
                data = (base64.b64decode(payload, validate=False) if header.endswith(";base64")
                        else unquote_to_bytes(payload))
            except (ValueError, binascii.Error):
                raise FormatError(f"buffer {index} has an invalid base64 data URI") from None
        else:
            file = resolve_reference(uri, self.path, what, self.limits, uri=True)
            data = read_bytes(file, False, self.limits, f"buffer {index}")
        length = _int(spec.get("byteLength", len(data)), f"buffer {index}'s byteLength")
        if len(data) < length:
            raise FormatError(f"buffer {index} has {len(data)} bytes but byteLength says {length}")
        return data

    def accessor_count(self, index) -> tuple[dict, int]:
        acc = self.item("accessors", index)
        return acc, _int(acc.get("count"), f"accessor {index}'s count")

    def accessor(self, index: int) -> np.ndarray:
        """Accessor `index` as a (count, width) array of its component type (read once, cached)."""
        if index not in self._accessors:
            self._accessors[index] = self._read_accessor(index)
        return self._accessors[index]

    def _take(self, n: int, what: str) -> None:
        """Accessor data counts against max_bytes, separately from the bytes of the files."""
        self._accessor_bytes += n
        if self._accessor_bytes > self.limits.max_bytes:
            from ._limits import LimitExceeded, _hint

            raise LimitExceeded(f"{what} would take the accessor data past max_bytes={self.limits.max_bytes:,} "
                                f"({_hint('max_bytes')})")

    def _read_accessor(self, index: int) -> np.ndarray:
        acc, count = self.accessor_count(index)
        code = _COMPONENT.get(acc.get("componentType"))
        width = _WIDTH.get(acc.get("type"))
        if code is None or width is None:
            raise FormatError(f"accessor {index} has an unknown componentType or type")
        dtype = np.dtype("<" + code)
        self._take(count * width * dtype.itemsize, f"accessor {index} ({count:,} x {width} x {dtype.itemsize} bytes)")
        offset = _int(acc.get("byteOffset", 0), f"accessor {index}'s byteOffset")
        if "bufferView" in acc:
            out = self._strided(acc["bufferView"], offset, count, width, dtype, f"accessor {index}").copy()
        else:
            out = np.zeros((count, width), dtype)
        sparse = acc.get("sparse")
        if sparse:
            sparse = _dict(sparse, f"accessor {index}'s sparse")
            n = _int(sparse.get("count"), f"accessor {index}'s sparse count", 1)
            if n > count:
                raise FormatError(f"accessor {index}: sparse count {n} exceeds the accessor's count {count}")
            idx_spec = _dict(sparse["indices"], f"accessor {index}'s sparse indices")
            val_spec = _dict(sparse["values"], f"accessor {index}'s sparse values")
            kind = idx_spec.get("componentType")
            if kind not in _UNSIGNED_INDEX:
                raise FormatError(f"accessor {index}: sparse indices have componentType {kind!r}; glTF allows only "
                                  f"the unsigned 5121, 5123 and 5125")
            idx_dtype = np.dtype("<" + _COMPONENT[kind])
            rows = self._strided(idx_spec.get("bufferView"), _int(idx_spec.get("byteOffset", 0), "byteOffset"), n, 1,
                                 idx_dtype, f"accessor {index} sparse indices", packed=True).reshape(-1)
            values = self._strided(val_spec.get("bufferView"), _int(val_spec.get("byteOffset", 0), "byteOffset"), n,
                                   width, dtype, f"accessor {index} sparse values", packed=True)
            if int(rows.max()) >= count:
                raise FormatError(f"accessor {index}: a sparse index is out of range")
            out[rows.astype(np.int64)] = values
        if acc.get("normalized") and code in _NORMALIZE:
            out = np.maximum(out / _NORMALIZE[code], -1.0)
        return out

    def _strided(self, view_index, offset, count, width, dtype, what, packed=False) -> np.ndarray:
        view = self.item("bufferViews", view_index)
        data = self.buffer(view.get("buffer"))
        view_offset = _int(view.get("byteOffset", 0), f"bufferView {view_index}'s byteOffset")
        start = view_offset + offset
        element = dtype.itemsize * width
        stride = element if packed else _int(view.get("byteStride") or element, f"bufferView {view_index}'s byteStride")
        end_view = view_offset + _int(view.get("byteLength", len(data)), f"bufferView {view_index}'s byteLength")
        end = start + (count - 1) * stride + element if count else start
        if stride < element or end > min(end_view, len(data)):
            raise FormatError(f"{what} reaches past the end of its buffer view")
        if not count:
            return np.zeros((0, width), dtype)
        return np.ndarray((count, width), dtype, buffer=data, offset=start, strides=(stride, dtype.itemsize))

    def primitive_triangle_count(self, prim: dict) -> int:
        """Triangles a primitive holds, from its accessors' counts alone (no data read)."""
        mode = prim.get("mode", 4)
        attributes = _dict(prim.get("attributes", {}), "a primitive's attributes")
        if mode not in (4, 5, 6) or "POSITION" not in attributes:
            return 0
        _, n = self.accessor_count(prim["indices"] if "indices" in prim else attributes["POSITION"])
        return n // 3 if mode == 4 else max(n - 2, 0)

    def primitive_triangles(self, prim: dict, where: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(positions (V, 3) float64 of the vertices used, triangles (F, 3) int64 into them)."""
        mode = prim.get("mode", 4)
        if mode not in (4, 5, 6):
            return None  # points / lines
        attributes = _dict(prim.get("attributes", {}), f"{where}'s attributes")
        if "POSITION" not in attributes:
            return None
        positions = self.accessor(attributes["POSITION"])
        if positions.shape[1] != 3:
            raise FormatError(f"{where}: POSITION accessor is not VEC3")
        if "indices" in prim:
            ids = self.accessor(prim["indices"])
            if ids.shape[1] != 1 or ids.dtype.kind != "u":
                raise FormatError(f"{where}: indices accessor is not an unsigned SCALAR")
            ids = ids.reshape(-1).astype(np.int64)
            if ids.size and int(ids.max()) >= positions.shape[0]:
                raise FormatError(
                    f"{where}: index {int(ids.max())} is out of range ({positions.shape[0]} positions)"
                )
            tri = _assemble(ids, mode)
            used, tri = np.unique(tri, return_inverse=True)  # keep only the vertices the triangles use
            return positions[used].astype(np.float64), tri.reshape(-1, 3)
        ids = np.arange(positions.shape[0], dtype=np.int64)
        return positions.astype(np.float64), _assemble(ids, mode)


def _assemble(ids: np.ndarray, mode: int) -> np.ndarray:
    """Triangles of a primitive as (F, 3) indices, for mode 4 (list), 5 (strip) or 6 (fan)."""
    if mode == 4:
        return ids[: ids.size - ids.size % 3].reshape(-1, 3)
    n = max(ids.size - 2, 0)
    i = np.arange(n)
    if mode == 5:  # triangle i = (p[i], p[i+1+i%2], p[i+2-i%2]) keeps a consistent winding
        odd = i % 2
        return np.stack([ids[i], ids[i + 1 + odd], ids[i + 2 - odd]], axis=1)
    return np.stack([ids[i + 1], ids[i + 2], np.repeat(ids[:1], n)], axis=1)


def _numbers(value, what: str) -> np.ndarray:
    if isinstance(value, (str, bytes, dict)):
        raise FormatError(f"a node {what} is not a list of numbers")
    try:
        return np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"a node {what} is not a list of numbers") from None


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        m = _numbers(node["matrix"], "matrix")
        if m.shape != (16,):
            raise FormatError("a node matrix does not have 16 numbers")
        return m.reshape(4, 4).T  # glTF stores column-major
    t = _numbers(node.get("translation", [0.0, 0.0, 0.0]), "translation")
    q = _numbers(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), "rotation")
    s = _numbers(node.get("scale", [1.0, 1.0, 1.0]), "scale")
    if t.shape != (3,) or q.shape != (4,) or s.shape != (3,):
        raise FormatError("a node translation/rotation/scale does not have 3/4/3 numbers")
    with np.errstate(over="ignore", invalid="ignore"):
        x, y, z, w = q / (np.linalg.norm(q) or 1.0)
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    m = np.eye(4)
    m[:3, :3] = rot * s[None, :]
    m[:3, 3] = t
    return m


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for stacks of 4x4 matrices, as four broadcast multiply-adds (numpy's stacked
    matmul loops matrix by matrix, about a microsecond each)."""
    out = a[:, :, 0, None] * b[:, None, 0, :]
    for j in (1, 2, 3):
        out += a[:, :, j, None] * b[:, None, j, :]
    return out


class _Graph:
    """The node graph of the default scene, checked and counted before it is walked."""

    def __init__(self, gl: _Document):
        doc = gl.doc
        nodes = gl.items("nodes")
        self.children = []
        for i in range(len(nodes)):
            kids = _list(gl.item("nodes", i).get("children", []), f"node {i}'s children")
            for c in kids:
                if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(nodes):
                    raise FormatError(f"node {i} has a child {c!r} out of range ({len(nodes)} nodes)")
            self.children.append(kids)
        if doc.get("scenes"):
            scene = gl.item("scenes", doc.get("scene", 0))
            roots = _list(scene.get("nodes", []), "the scene's nodes")
            for r in roots:
                if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r < len(nodes):
                    raise FormatError(f"the scene lists a node {r!r} out of range ({len(nodes)} nodes)")
        elif nodes:
            has_parent = {c for kids in self.children for c in kids}
            roots = [i for i in range(len(nodes)) if i not in has_parent]
        else:
            roots = []
        self.roots = roots
        self.mesh = [gl.item("nodes", i).get("mesh") for i in range(len(nodes))]
        self.state = [0] * len(nodes)  # 0 not reached, 1 on the current path, 2 counted
        self._count(gl)

    def _count(self, gl: _Document) -> None:
        """Per node: visits (node placements) and triangles below it, each path counted; cycles refused."""
        n = len(self.children)
        mesh_tris: dict[int, int] = {}
        visits = [0] * n
        tris = [0] * n
        state = self.state
        for root in self.roots:
            if state[root] == 2:
                continue
            stack = [(root, 0)]
            state[root] = 1
            while stack:
                node, k = stack[-1]
                kids = self.children[node]
                if k < len(kids):
                    stack[-1] = (node, k + 1)
                    c = kids[k]
                    if state[c] == 1:
                        raise FormatError(f"the node graph has a cycle through node {c}")
                    if state[c] == 0:
                        state[c] = 1
                        stack.append((c, 0))
                    continue
                stack.pop()
                m = self.mesh[node]
                own = 0
                if m is not None:
                    if isinstance(m, bool) or not isinstance(m, int):
                        raise FormatError(f"node {node}'s mesh {m!r} is not an index")
                    if m not in mesh_tris:
                        mesh = gl.item("meshes", m)
                        prims = _list(mesh.get("primitives", []), f"mesh {m}'s primitives")
                        mesh_tris[m] = sum(gl.primitive_triangle_count(_dict(p, f"mesh {m} primitive"))
                                           for p in prims)
                    own = mesh_tris[m]
                visits[node] = 1 + sum(visits[c] for c in kids)
                tris[node] = own + sum(tris[c] for c in kids)
                state[node] = 2
        self.visits, self.tris = visits, tris
        self.total_visits = sum(visits[r] for r in self.roots)
        self.total_tris = sum(tris[r] for r in self.roots)

    def placements(self, gl: _Document) -> tuple[np.ndarray, np.ndarray]:
        """(mesh index (P,), world matrix (P, 4, 4)) of every node placement with a mesh, depth first.

        Walks the graph level by level with arrays; the depth-first order comes from each
        placement's pre-order position, computed from the subtree sizes."""
        n = len(self.children)
        reached = [self.state[i] == 2 for i in range(n)]
        local = np.tile(np.eye(4), (n, 1, 1))
        for i in range(n):
            if reached[i]:
                local[i] = _node_matrix(gl.item("nodes", i))
        mesh_of = np.array([self.mesh[i] if reached[i] and self.mesh[i] is not None else -1 for i in range(n)],
                           np.int64)
        degree = np.array([len(k) for k in self.children], np.int64)
        ptr = np.concatenate([[0], np.cumsum(degree)]).astype(np.int64)
        flat = np.array([c for k in self.children for c in k], np.int64)
        visits = np.array(self.visits, np.int64)
        # pre-order offset of each child edge below its parent: 1 + visits of the siblings before it
        sub = visits[flat] if flat.size else np.zeros(0, np.int64)
        before = np.cumsum(sub) - sub
        edge_offset = 1 + before - np.repeat(np.append(before, 0)[ptr[:-1]], degree)
        roots = np.array(self.roots, np.int64)
        root_visits = visits[roots] if roots.size else np.zeros(0, np.int64)
        node, key = roots, np.cumsum(root_visits) - root_visits
        world = np.broadcast_to(np.eye(4), (roots.size, 4, 4))
        meshes, worlds, keys = [], [], []
        while node.size:
            world = _compose(world, local[node])
            has_mesh = mesh_of[node] >= 0
            if has_mesh.any():
                meshes.append(mesh_of[node[has_mesh]])
                worlds.append(world[has_mesh])
                keys.append(key[has_mesh])
            deg = degree[node]
            parent = np.repeat(np.arange(node.size), deg)
            edge = np.repeat(ptr[node], deg) + (np.arange(int(deg.sum())) - np.repeat(np.cumsum(deg) - deg, deg))
            node, key, world = flat[edge], key[parent] + edge_offset[edge], world[parent]
        if not meshes:
            return np.zeros(0, np.int64), np.zeros((0, 4, 4))
        order = np.argsort(np.concatenate(keys), kind="stable")
        return np.concatenate(meshes)[order], np.concatenate(worlds)[order]


def _collect(gl: _Document) -> tuple[np.ndarray, np.ndarray]:
    limits = gl.limits
    if not gl.doc.get("scenes") and not gl.items("nodes"):  # no nodes: every mesh once, untransformed
        n_meshes = len(gl.items("meshes"))
        limits.check_instances(n_meshes, "the file")
        limits.check_triangles(sum(gl.primitive_triangle_count(_dict(p, "a primitive")) for m in range(n_meshes)
                                   for p in _list(gl.item("meshes", m).get("primitives", []), "primitives")),
                               "the meshes")
        mesh_ids, worlds = np.arange(n_meshes, dtype=np.int64), np.tile(np.eye(4), (n_meshes, 1, 1))
    else:
        graph = _Graph(gl)
        limits.check_instances(graph.total_visits, "the node graph")
        limits.check_triangles(graph.total_tris, "the scene")
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            mesh_ids, worlds = graph.placements(gl)  # huge transforms overflow to inf: refused as non-finite vertices
    if not mesh_ids.size:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    # each placed mesh once: its primitives' vertices and triangles, concatenated
    distinct, mesh_code = np.unique(mesh_ids, return_inverse=True)
    parts = []
    for m in distinct.tolist():
        pos_list, tri_list, offset = [], [], 0
        prims = _list(gl.item("meshes", m).get("primitives", []), f"mesh {m}'s primitives")
        for p, prim in enumerate(prims):
            got = gl.primitive_triangles(_dict(prim, f"mesh {m} primitive {p}"), f"mesh {m} primitive {p}")
            if got is None:
                continue
            pos_list.append(got[0])
            tri_list.append(got[1] + offset)
            offset += got[0].shape[0]
        parts.append((np.concatenate(pos_list), np.concatenate(tri_list)) if pos_list
                     else (np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    return place(parts, mesh_code.reshape(-1), worlds)


def _load_json(text: bytes, what: str, limits: Limits) -> dict:
    limits.check_json(len(text), what)
    try:
        return json.loads(bytes(text).decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{what} is not valid JSON ({exc})") from None


def parse_gltf(data: bytes, path: Path, limits: Limits | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Parse a ``.gltf`` (JSON) file; external buffers are read from ``path``'s folder.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) JSON file.
    path : Path
        The file's path, used to resolve external buffer URIs.
    limits : Limits, optional
        Byte budget, triangle and placement maxima, and whether buffers may lie outside the
        folder (default: ``load_mesh``'s defaults).

    Returns
    -------
    vertices : (V, 3) float64
        World-space positions of the vertices that the placed primitives use.
    faces : (F, 3) int64

    Raises
    ------
    FormatError
        On invalid JSON, inconsistent accessors/buffers, a node cycle, a buffer outside the
        folder; ``LimitExceeded`` (a FormatError) when a limit would be passed.
    FileNotFoundError
        If an external buffer file inside the folder is missing.
    """
    limits = limits or Limits()
    if data[:4] == b"glTF":
        return parse_glb(data, path, limits)
    return _collect(_Document(_load_json(data, "the file", limits), path, None, limits))


def parse_glb(data: bytes, path: Path, limits: Limits | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Parse a binary ``.glb`` container (see :func:`parse_gltf` for the parameters and returns)."""
    limits = limits or Limits()
    if len(data) < 20 or data[:4] != b"glTF":
        raise FormatError("not a GLB file (no 'glTF' magic)")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise FormatError(f"GLB container version {version} is not supported (only 2)")
    if length > len(data):
        raise FormatError(f"header says {length} bytes but the file has {len(data)}")
    view = memoryview(data)
    js = binary = None
    at = 12
    while at + 8 <= length and binary is None:
        size, kind = struct.unpack_from("<II", data, at)
        if at + 8 + size > length:
            raise FormatError(f"chunk at byte {at} says {size} bytes but the file ends first")
        if js is None:
            if kind != _GLB_JSON:
                raise FormatError("the first GLB chunk is not JSON")
            js = view[at + 8 : at + 8 + size]
        elif kind == _GLB_BIN:
            binary = view[at + 8 : at + 8 + size]
        at += 8 + size  # chunk lengths include their padding
    if js is None:
        raise FormatError("the first GLB chunk is not JSON")
    return _collect(_Document(_load_json(js, "the JSON chunk", limits), path, binary, limits))
