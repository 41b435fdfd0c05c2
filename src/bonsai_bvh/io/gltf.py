"""glTF 2.0 reader (``.gltf`` JSON and ``.glb`` binary), geometry only.

Every mesh primitive reachable from the default scene's node graph is read (without a
``scene``/``scenes``, every root node; without nodes, every mesh untransformed), transformed to
world space with the node transforms (``matrix``, or ``translation``/``rotation``/``scale``)
and concatenated. Primitive modes 4 (triangles), 5 (strip) and 6 (fan) are read, indexed or not;
points and lines are skipped. Accessors may use any ``componentType``, ``byteOffset``,
``byteStride``, ``normalized`` integer positions (KHR_mesh_quantization) and ``sparse``
substitution. Buffers come from the GLB ``BIN`` chunk, ``data:`` base64 URIs, or files next to
the ``.gltf``. Where a node's transform mirrors (negative determinant) the triangle winding is
reversed, as the glTF specification asks, so that front faces stay front faces.
"""

from __future__ import annotations

import base64
import errno
import json
import struct
from pathlib import Path
from urllib.parse import unquote, unquote_to_bytes

import numpy as np

from ._common import FormatError

__all__ = ["parse_gltf", "parse_glb"]

_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE = {"i1": 127.0, "u1": 255.0, "i2": 32767.0, "u2": 65535.0}
_UNSUPPORTED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression")
_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942
_MAX_IMPLICIT = 1 << 26  # elements of an all-zero accessor (no bufferView); guards corrupt counts


class _Document:
    """A parsed glTF JSON document plus lazy access to its buffers."""

    def __init__(self, doc: dict, path: Path, bin_chunk: bytes | None):
        if not isinstance(doc, dict):
            raise FormatError("the glTF JSON is not an object")
        version = str(doc.get("asset", {}).get("version", "2.0"))
        if not version.startswith("2"):
            raise FormatError(f"glTF version {version} is not supported (only 2.x)")
        required = [e for e in doc.get("extensionsRequired", []) if e in _UNSUPPORTED]
        if required:
            raise FormatError(f"requires the unsupported extension {required[0]}")
        self.doc, self.path, self.bin_chunk = doc, path, bin_chunk
        self._buffers: dict[int, bytes] = {}

    def item(self, kind: str, index) -> dict:
        items = self.doc.get(kind, [])
        if not isinstance(index, int) or not 0 <= index < len(items):
            raise FormatError(f"{kind} index {index!r} is out of range ({len(items)} {kind})")
        return items[index]

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            self._buffers[index] = self._load_buffer(index, self.item("buffers", index))
        return self._buffers[index]

    def _load_buffer(self, index: int, spec: dict) -> bytes:
        uri = spec.get("uri")
        if uri is None:
            if self.bin_chunk is None or index != 0:
                raise FormatError(f"buffer {index} has no uri and there is no GLB BIN chunk")
            data = self.bin_chunk
        elif uri.startswith("data:"):
            header, _, payload = uri.partition(",")
            try:
                data = base64.b64decode(payload) if header.endswith(";base64") else unquote_to_bytes(payload)
            except ValueError:
                raise FormatError(f"buffer {index} has an invalid base64 data URI") from None
        else:
            file = self.path.parent / unquote(uri)
            if not file.is_file():
                raise FileNotFoundError(
                    errno.ENOENT, f"{self.path}: buffer {index} refers to a missing file", str(file)
                )
            data = file.read_bytes()
        length = int(spec.get("byteLength", len(data)))
        if len(data) < length:
            raise FormatError(f"buffer {index} has {len(data)} bytes but byteLength says {length}")
        return data

    def accessor(self, index: int) -> np.ndarray:
        """Read accessor `index` as a (count, width) array of its component type."""
        acc = self.item("accessors", index)
        code = _COMPONENT.get(acc.get("componentType"))
        width = _WIDTH.get(acc.get("type"))
        if code is None or width is None:
            raise FormatError(f"accessor {index} has an unknown componentType or type")
        dtype = np.dtype("<" + code)
        count = int(acc["count"])
        if count < 0:
            raise FormatError(f"accessor {index} has a negative count")
        if "bufferView" in acc:
            out = self._strided(acc["bufferView"], int(acc.get("byteOffset", 0)), count, width, dtype,
                                f"accessor {index}").copy()  # fmt: skip
        elif count <= _MAX_IMPLICIT:
            out = np.zeros((count, width), dtype)
        else:
            raise FormatError(f"accessor {index} has no bufferView and an implausible count {count}")
        sparse = acc.get("sparse")
        if sparse:
            n = int(sparse["count"])
            idx_spec, val_spec = sparse["indices"], sparse["values"]
            idx_dtype = np.dtype("<" + _COMPONENT[idx_spec["componentType"]])
            rows = self._strided(idx_spec["bufferView"], int(idx_spec.get("byteOffset", 0)), n, 1, idx_dtype,
                                 f"accessor {index} sparse indices", packed=True).reshape(-1)  # fmt: skip
            values = self._strided(val_spec["bufferView"], int(val_spec.get("byteOffset", 0)), n, width, dtype,
                                   f"accessor {index} sparse values", packed=True)  # fmt: skip
            if n and int(rows.max()) >= count:
                raise FormatError(f"accessor {index}: a sparse index is out of range")
            out[rows.astype(np.int64)] = values
        if acc.get("normalized") and code in _NORMALIZE:
            out = np.maximum(out / _NORMALIZE[code], -1.0)
        return out

    def _strided(self, view_index, offset, count, width, dtype, what, packed=False) -> np.ndarray:
        view = self.item("bufferViews", view_index)
        data = self.buffer(view.get("buffer"))
        start = int(view.get("byteOffset", 0)) + offset
        element = dtype.itemsize * width
        stride = element if packed else int(view.get("byteStride") or element)
        end_view = int(view.get("byteOffset", 0)) + int(view.get("byteLength", len(data)))
        end = start + (count - 1) * stride + element if count else start
        if offset < 0 or stride < element or end > min(end_view, len(data)):
            raise FormatError(f"{what} reaches past the end of its buffer view")
        if not count:
            return np.zeros((0, width), dtype)
        return np.ndarray((count, width), dtype, buffer=data, offset=start, strides=(stride, dtype.itemsize))

    def primitive_triangles(self, prim: dict, where: str) -> tuple[np.ndarray, np.ndarray] | None:
        mode = prim.get("mode", 4)
        if mode not in (4, 5, 6):
            return None  # points / lines
        attributes = prim.get("attributes", {})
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
        else:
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


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        m = np.asarray(node["matrix"], np.float64)
        if m.shape != (16,):
            raise FormatError("a node matrix does not have 16 numbers")
        return m.reshape(4, 4).T  # glTF stores column-major
    t = np.asarray(node.get("translation", [0.0, 0.0, 0.0]), np.float64)
    q = np.asarray(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), np.float64)
    s = np.asarray(node.get("scale", [1.0, 1.0, 1.0]), np.float64)
    if t.shape != (3,) or q.shape != (4,) or s.shape != (3,):
        raise FormatError("a node translation/rotation/scale does not have 3/4/3 numbers")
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


def _collect(gl: _Document) -> tuple[np.ndarray, np.ndarray]:
    doc = gl.doc
    nodes = doc.get("nodes", [])
    if doc.get("scenes"):
        roots = gl.item("scenes", doc.get("scene", 0)).get("nodes", [])
    elif nodes:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    else:
        roots = []
    placements: list[tuple[int, np.ndarray]] = []  # (mesh index, world matrix)
    stack = [(r, np.eye(4), ()) for r in reversed(roots)]
    while stack:
        index, parent, ancestors = stack.pop()
        if index in ancestors:
            raise FormatError(f"the node graph has a cycle through node {index}")
        node = gl.item("nodes", index)
        world = parent @ _node_matrix(node)
        if "mesh" in node:
            placements.append((node["mesh"], world))
        for child in reversed(node.get("children", [])):
            stack.append((child, world, ancestors + (index,)))
    if not doc.get("scenes") and not nodes:
        placements = [(i, np.eye(4)) for i in range(len(doc.get("meshes", [])))]
    vertices, faces, offset = [], [], 0
    cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray] | None] = {}
    for mesh_index, world in placements:
        for p, prim in enumerate(gl.item("meshes", mesh_index).get("primitives", [])):
            key = (mesh_index, p)
            if key not in cache:
                cache[key] = gl.primitive_triangles(prim, f"mesh {mesh_index} primitive {p}")
            if cache[key] is None:
                continue
            pos, tri = cache[key]
            vertices.append(pos @ world[:3, :3].T + world[:3, 3])
            faces.append((tri[:, ::-1] if np.linalg.det(world[:3, :3]) < 0 else tri) + offset)
            offset += pos.shape[0]
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def _load_json(text: bytes, what: str) -> dict:
    try:
        return json.loads(text.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{what} is not valid JSON ({exc})") from None


def parse_gltf(data: bytes, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse a ``.gltf`` (JSON) file; external buffers are read relative to ``path``.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) JSON file.
    path : Path
        The file's path, used to resolve external buffer URIs.

    Returns
    -------
    vertices : (V, 3) float64
        World-space positions of all primitives.
    faces : (F, 3) int64

    Raises
    ------
    FormatError
        On invalid JSON or inconsistent accessors/buffers.
    FileNotFoundError
        If an external buffer file is missing.
    """
    if data[:4] == b"glTF":
        return parse_glb(data, path)
    return _collect(_Document(_load_json(data, "the file"), path, None))


def parse_glb(data: bytes, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse a binary ``.glb`` container (see :func:`parse_gltf` for the returns)."""
    if len(data) < 20 or data[:4] != b"glTF":
        raise FormatError("not a GLB file (no 'glTF' magic)")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise FormatError(f"GLB container version {version} is not supported (only 2)")
    if length > len(data):
        raise FormatError(f"header says {length} bytes but the file has {len(data)}")
    chunks, at = [], 12
    while at + 8 <= length:
        size, kind = struct.unpack_from("<II", data, at)
        if at + 8 + size > length:
            raise FormatError(f"chunk at byte {at} says {size} bytes but the file ends first")
        chunks.append((kind, data[at + 8 : at + 8 + size]))
        at += 8 + size  # chunk lengths include their padding
    if not chunks or chunks[0][0] != _GLB_JSON:
        raise FormatError("the first GLB chunk is not JSON")
    binary = next((c for k, c in chunks[1:] if k == _GLB_BIN), None)
    return _collect(_Document(_load_json(chunks[0][1], "the JSON chunk"), path, binary))
