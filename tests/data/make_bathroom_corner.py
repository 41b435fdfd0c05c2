"""How ``bathroom_corner.ply.gz`` was made (run from the repository root with ../shared beside it).

A corner of "Contemporary Bathroom" by Mareck, from ``../shared/scenes/contemporary_bathroom.ply.gz``
(released under CC0, public domain; see LICENSE-bathroom_corner.txt): the triangles whose three
vertices lie in the lowest 30 % of the scene's x and z extents, every height. About 28K triangles of
a real interior (walls, fittings, small detailed objects), small enough to ship with the tests so that
a machine without ../shared still tests a real mesh.
"""

import gzip
from pathlib import Path

import numpy as np

import bonsai_bvh

src = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "contemporary_bathroom.ply.gz"
mesh = bonsai_bvh.load_mesh(src)
v, f = mesh.vertices, mesh.faces
lo, hi = v.min(0), v.max(0)
box_hi = lo + (hi - lo) * np.array([0.3, 1.0, 0.3], np.float32)
keep = ((v[f] >= lo) & (v[f] <= box_hi)).all(axis=(1, 2))
used, inverse = np.unique(f[keep], return_inverse=True)
verts = np.ascontiguousarray(v[used], "<f4")
faces = inverse.reshape(-1, 3).astype("<i4")
header = (f"ply\nformat binary_little_endian 1.0\ncomment corner of Contemporary Bathroom by Mareck (CC0)\n"
          f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
          f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
rows = np.empty(len(faces), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
rows["n"] = 3
rows["i"] = faces
out = Path(__file__).with_name("bathroom_corner.ply.gz")
out.write_bytes(gzip.compress(header + verts.tobytes() + rows.tobytes(), 9, mtime=0))
print(out, len(verts), "vertices", len(faces), "triangles", out.stat().st_size, "bytes")
