"""Independent float64 brute-force references for the queries (numpy only, no BVH, no Numba), and
the generated meshes they are tried on; the tests at the bottom check the references themselves.

Each reference uses its own formulation, not the kernels':

* ``all_hits_f64``: Moller-Trumbore in float64 against every triangle, with the barycentric margin
  of each hit so that tests can leave out rays within rounding of an edge;
* ``winding_f64``: solid angles by Girard's theorem (spherical excess of the three great-circle
  angles), not the Van Oosterom-Strackee formula of ``queries/winding.py``;
* ``closest_f64``: projection onto the face's plane with an inside test by signed areas, else the
  nearest of the three edges (not Ericson's region test of ``queries/closest.py``).
"""

from __future__ import annotations

import numba
import numpy as np

from bonsai_bvh.queries._common import half_open
from bonsai_bvh.scenes import icosphere  # noqa: F401 - the tests' sphere, imported from here by others
from bonsai_bvh.traversal.triangle import ray_setup, watertight


# ------------------------------------------------------------------------------------------- meshes
def box_mesh(n: int = 4, lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0)):
    """A closed, outward-wound axis-aligned box, each side an ``n x n`` grid of quads (2 triangles each)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    verts, faces = [], []
    g = np.linspace(0, 1, n + 1)
    for axis in range(3):
        for side in (0, 1):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            base = len(verts)
            for i in range(n + 1):
                for j in range(n + 1):
                    p = np.zeros(3)
                    p[axis] = side
                    p[u_ax] = g[i]
                    p[v_ax] = g[j]
                    verts.append(lo + p * (hi - lo))
            for i in range(n):
                for j in range(n):
                    a = base + i * (n + 1) + j
                    b, c, d = a + (n + 1), a + (n + 1) + 1, a + 1
                    quad = [[a, b, c], [a, c, d]]
                    # outward: the normal of (a, b, c) is +axis when (u, v, axis) is right-handed
                    right = (u_ax, v_ax, axis) in ((0, 1, 2), (1, 2, 0), (2, 0, 1))
                    if right != bool(side):
                        quad = [[a, c, b], [a, d, c]]
                    faces += quad
    v = np.array(verts)
    f = np.array(faces, np.int32)
    # weld the shared edge vertices of adjacent sides
    _, inv = np.unique(np.round(v, 9), axis=0, return_inverse=True)
    uv = np.zeros((inv.max() + 1, 3))
    uv[inv.ravel()] = v
    return uv.astype(np.float32), inv.ravel()[f].astype(np.int32)


def tetrahedron():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    return v, f


def octahedron_grid(n: int = 6):
    """The closed surface ``|x| + |y| + |z| = n`` with integer vertices: every face a unit-step
    triangle, so rays along an axis through integer points pass exactly through vertices and edges."""
    verts = {}
    faces = []

    def vid(p):
        p = tuple(int(c) for c in p)
        if p not in verts:
            verts[p] = len(verts)
        return verts[p]

    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                # the face x + y + z = n in the octant, in barycentric grid steps
                s = np.array([sx, sy, sz])
                for i in range(n):
                    for j in range(n - i):
                        k = n - i - j
                        a = vid(s * (i, j, k))
                        b = vid(s * (i + 1, j, k - 1))
                        c = vid(s * (i, j + 1, k - 1))
                        tri = [a, b, c]
                        if sx * sy * sz < 0:
                            tri = [a, c, b]
                        faces.append(tri)
                        if j + 1 <= n - i - 1 and k - 1 >= 1:
                            d = vid(s * (i + 1, j + 1, k - 2))
                            tri = [b, d, c]
                            if sx * sy * sz < 0:
                                tri = [b, c, d]
                            faces.append(tri)
    v = np.zeros((len(verts), 3), np.float32)
    for p, i in verts.items():
        v[i] = p
    return v, np.array(faces, np.int32)


# ------------------------------------------------------------------------------------------- references
def all_hits_f64(vertices, faces, o, d, t_min=0.0, t_max=np.inf):
    """Every hit of one ray by float64 Moller-Trumbore: ``(t, face, margin)`` sorted by t, where
    ``margin`` is the smallest barycentric coordinate (near 0: the ray passes near an edge)."""
    tri = vertices[faces].astype(np.float64)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - tri[:, 0]
        u = (s * p).sum(1) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = (q * e2).sum(1) * inv
    margin = np.minimum(np.minimum(u, v), 1 - u - v)
    ok = (det != 0) & (margin >= -1e-7) & (t >= t_min) & (t <= t_max)
    idx = np.flatnonzero(ok)
    order = np.lexsort((idx, t[idx]))
    idx = idx[order]
    return t[idx], idx, margin[idx]


def solid_angles_girard(tri, p):
    """Signed solid angles ``(F,)`` of triangles ``(F, 3, 3)`` seen from ``p``, float64, by the
    spherical excess ``A + B + C - pi`` of the projected triangle (sign: orientation)."""
    a = tri - np.asarray(p, np.float64)
    n = np.linalg.norm(a, axis=2, keepdims=True)
    a = a / np.where(n > 0, n, 1)
    x, y, z = a[:, 0], a[:, 1], a[:, 2]

    def angle(at, b, c):  # angle at vertex ``at`` of the spherical triangle
        nb = np.cross(at, b)
        nc = np.cross(at, c)
        nb_n = np.linalg.norm(nb, axis=1)
        nc_n = np.linalg.norm(nc, axis=1)
        cos = (nb * nc).sum(1) / np.where(nb_n * nc_n > 0, nb_n * nc_n, 1)
        return np.arccos(np.clip(cos, -1, 1))

    excess = angle(x, y, z) + angle(y, z, x) + angle(z, x, y) - np.pi
    sign = np.sign((x * np.cross(y, z)).sum(1))
    return sign * np.maximum(excess, 0)


def winding_f64(vertices, faces, points):
    """Generalised winding numbers ``(n,)`` by summing Girard solid angles over every face."""
    tri = vertices[faces].astype(np.float64)
    return np.array([solid_angles_girard(tri, p).sum() / (4 * np.pi) for p in np.asarray(points, np.float64)])


def _seg_d2(a, b, p):
    ab = b - a
    den = (ab * ab).sum(1)
    s = np.where(den > 0, ((p - a) * ab).sum(1) / np.where(den > 0, den, 1), 0)
    s = np.clip(s, 0, 1)
    q = a + s[:, None] * ab
    return ((q - p) ** 2).sum(1)


def closest_f64(vertices, faces, p):
    """``(d2 (F,), face-wise)`` squared distances from ``p`` to every face, float64: the plane
    projection when it falls inside the face (signed sub-areas), else the nearest edge."""
    tri = vertices[faces].astype(np.float64)
    p = np.asarray(p, np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = (n * n).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = ((p - a) * n).sum(1) / nn
    q = p - h[:, None] * n
    s1 = (np.cross(b - a, q - a) * n).sum(1)
    s2 = (np.cross(c - b, q - b) * n).sum(1)
    s3 = (np.cross(a - c, q - c) * n).sum(1)
    inside = (nn > 0) & (s1 >= 0) & (s2 >= 0) & (s3 >= 0)
    d_plane = np.where(inside, h * h * nn, np.inf)
    pp = np.broadcast_to(p, a.shape)
    d_edge = np.minimum(np.minimum(_seg_d2(a, b, pp), _seg_d2(b, c, pp)), _seg_d2(c, a, pp))
    return np.minimum(d_plane, d_edge)


@numba.njit(cache=False)
def _every_triangle(tri, o, d, t_min, t_max, unique, ok, out_t):
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(d[0], d[1], d[2])
    for r in range(tri.shape[0]):
        if unique:
            h, t, u, v = half_open(tri, r, o[0], o[1], o[2], kx, ky, kz, sx, sy, sz, t_min, t_max)
        else:
            h, t, u, v = watertight(tri, r, o[0], o[1], o[2], kx, ky, kz, sx, sy, sz, t_min, t_max)
        ok[r] = h
        out_t[r] = t


def every_triangle(vertices, faces, o, d, t_min=0.0, t_max=np.inf, unique=False):
    """The library's own per-triangle test (``watertight``, or ``half_open`` with ``unique``) on
    every face, with no tree: ``(hit (F,) bool, t (F,) float32)``. An oracle for the traversal only
    (the triangle test itself is checked against ``all_hits_f64``)."""
    tri = np.ascontiguousarray(vertices[faces].reshape(-1, 9), np.float32)
    ok = np.zeros(len(tri), np.bool_)
    t = np.zeros(len(tri), np.float32)
    _every_triangle(tri, np.asarray(o, np.float32), np.asarray(d, np.float32), np.float32(t_min), np.float32(t_max),
                    unique, ok, t)
    return ok, t


# ------------------------------------------------------------------------------------------- self-tests
def test_winding_reference_on_a_cube():
    v, f = box_mesh(2)
    w = winding_f64(v, f, [[0.5, 0.5, 0.5], [2, 0.5, 0.5], [0.1, 0.2, 0.9]])
    np.testing.assert_allclose(w, [1, 0, 1], atol=1e-12)
    # the octant's triangle seen from the origin covers an eighth of the sphere
    tri = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 1]]], np.float64)
    assert abs(solid_angles_girard(tri, [0, 0, 0])[0] - 4 * np.pi / 8) < 1e-12


def test_meshes_are_closed_and_outward():
    for v, f in (box_mesh(3), icosphere(1), tetrahedron(), octahedron_grid(3)):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, cnt = np.unique(edges, axis=0, return_counts=True)
        assert (cnt == 2).all()
        c = v.astype(np.float64).mean(0)
        assert abs(winding_f64(v, f, [c])[0] - 1) < 1e-9


def test_closest_reference():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    f = np.array([[0, 1, 2]])
    np.testing.assert_allclose(closest_f64(v, f, [0.2, 0.2, 2.0]), [4.0])
    np.testing.assert_allclose(closest_f64(v, f, [-1, 0, 0]), [1.0])
    np.testing.assert_allclose(closest_f64(v, f, [1, 1, 0]), [0.5])
