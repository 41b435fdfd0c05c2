"""Built-in procedural scenes, so that building and tracing a BVH needs no mesh files.

:func:`icosphere` is a closed sphere (tests, the query benchmarks, generated datasets); :func:`demo` returns a deterministic city-and-park scene that mixes the triangle shapes for
which BVH quality depends on *splitting* triangles: two huge ground triangles, big box faces,
a dense object of tiny triangles, long thin diagonal wires, and large slanted triangles.
"""

from __future__ import annotations

import math

import numpy as np

from .mesh import Mesh

__all__ = ["demo", "icosphere"]

_SEED = 20240611
_GROUND_HALF = 150.0  # the ground square is [-150, 150] m in x and z; y is up


class _Parts:
    """Accumulates (vertices, faces) parts, offsetting indices, and records per-part counts."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.counts: dict[str, int] = {}
        self._n = 0

    def add(self, name: str, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices.append(np.asarray(vertices, np.float64).reshape(-1, 3))
        self.faces.append(np.asarray(faces, np.int64).reshape(-1, 3) + self._n)
        self._n += self.vertices[-1].shape[0]
        self.counts[name] = self.counts.get(name, 0) + self.faces[-1].shape[0]

    def mesh(self, name: str) -> Mesh:
        v = np.ascontiguousarray(np.concatenate(self.vertices), np.float32)
        f = np.ascontiguousarray(np.concatenate(self.faces), np.int32)
        return Mesh(v, f, name)


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two triangles per cell of a (rows+1) x (cols+1) vertex grid (row-major)."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = (r * (cols + 1) + c).ravel()
    b, d = a + 1, a + cols + 1
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, d + 1], 1)])


def _boxes(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned boxes standing on something (no bottom face): 10 triangles each, facing out.

    `lo` and `hi` are (N, 3) (or (3,)) lower and upper corners.
    """
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    corner = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], np.float64)
    v = lo[:, None, :] + corner[None] * (hi - lo)[:, None, :]  # (N, 8, 3); bit0 x, bit1 y, bit2 z
    q = np.array([(0, 4, 6, 2), (1, 3, 7, 5), (4, 5, 7, 6), (0, 2, 3, 1), (2, 6, 7, 3)])  # -x +x +z -z +y
    tri = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    faces = tri[None] + 8 * np.arange(lo.shape[0])[:, None, None]
    return v.reshape(-1, 3), faces.reshape(-1, 3)


def _quads(origin, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Parallelograms origin + [0,1]u + [0,1]v, two triangles each; inputs (N, 3)."""
    o, u, v = (np.atleast_2d(a) for a in (origin, u, v))
    verts = np.stack([o, o + u, o + u + v, o + v], 1)
    base = 4 * np.arange(o.shape[0])[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    return verts.reshape(-1, 3), faces


def _windows(lo: np.ndarray, hi: np.ndarray, floor: float, bay: float) -> tuple[np.ndarray, np.ndarray]:
    """Window panes (small quads, 5 cm proud of the walls) on the four walls of one building."""
    origins, us, vs = [], [], []
    levels = np.arange(1.0, hi[1] - lo[1] - floor, floor) + lo[1]
    for axis, side in ((0, 0), (0, 1), (2, 0), (2, 1)):  # wall normal along x or z, low/high side
        along = 2 - axis
        length = hi[along] - lo[along]
        n_bays = int(length // bay)
        if n_bays < 1 or not levels.size:
            continue
        starts = lo[along] + (length - n_bays * bay) / 2 + bay * (np.arange(n_bays) + 0.2)
        s, y = np.meshgrid(starts, levels, indexing="ij")
        o = np.zeros((s.size, 3))
        o[:, along], o[:, 1] = s.ravel(), y.ravel()
        o[:, axis] = hi[axis] + 0.05 if side else lo[axis] - 0.05
        u = np.zeros_like(o)
        u[:, along] = 0.6 * bay
        vv = np.zeros_like(o)
        vv[:, 1] = 0.55 * floor
        if (axis == 0) == bool(side):  # keep the panes facing outwards
            u, o = -u, o.copy()
            o[:, along] += 0.6 * bay
        origins.append(o)
        us.append(u)
        vs.append(vv)
    if not origins:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return _quads(np.concatenate(origins), np.concatenate(us), np.concatenate(vs))


def _hill_height(x, z):
    """Height of the park hill (0 outside its patch), in metres."""
    cx, cz, half = 85.0, -95.0, 55.0
    dx, dz = (np.asarray(x) - cx) / half, (np.asarray(z) - cz) / half
    window = np.clip(1 - dx**2, 0, None) * np.clip(1 - dz**2, 0, None)
    bumps = 14 * np.exp(-4 * ((dx + 0.2) ** 2 + (dz - 0.1) ** 2))
    bumps += 5 * np.exp(-9 * ((dx - 0.45) ** 2 + (dz + 0.4) ** 2))
    return window**2 * (bumps + 1.5 * np.sin(7 * dx) * np.cos(5 * dz) + 1.5) + 0.05


def _hill(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, z = np.meshgrid(np.linspace(30, 140, n + 1), np.linspace(-150, -40, n + 1), indexing="ij")
    verts = np.stack([x, _hill_height(x, z), z], -1).reshape(-1, 3)
    faces = _grid_faces(n, n)
    return verts, faces[:, [0, 2, 1]]  # upward-facing winding


def _torus_knot(n_u: int, n_v: int, center, radius: float, tube: float) -> tuple[np.ndarray, np.ndarray]:
    """A (2, 3) torus-knot tube of n_u x n_v quads, standing upright at `center`."""
    t = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
    path = np.stack([(2 + np.cos(3 * t)) * np.cos(2 * t), (2 + np.cos(3 * t)) * np.sin(2 * t), np.sin(3 * t)], 1)
    tangent = np.roll(path, -1, 0) - np.roll(path, 1, 0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    a = np.linspace(0, 2 * np.pi, n_v, endpoint=False)
    ring = np.cos(a)[None, :, None] * normal[:, None] + np.sin(a)[None, :, None] * binormal[:, None]
    pts = (path[:, None] * (radius / 3) + tube * ring).reshape(-1, 3)
    tilt = math.radians(70)  # stand the knot up: rotate its z axis towards the horizontal
    rot = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    pts = pts @ rot.T
    pts[:, 1] -= pts[:, 1].min()  # rest the lowest point on `center`
    pts += np.asarray(center, np.float64)
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    a0 = i * n_v + j
    a1 = ((i + 1) % n_u) * n_v + j
    b0 = i * n_v + (j + 1) % n_v
    b1 = ((i + 1) % n_u) * n_v + (j + 1) % n_v
    faces = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    return pts, faces


def _prisms(p0: np.ndarray, p1: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Thin open triangular prisms (cables) from p0[i] to p1[i]: 6 long thin triangles each."""
    d = p1 - p0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    helper = np.where(np.abs(d[:, 1:2]) > 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    ang = np.radians([90.0, 210.0, 330.0])
    ring = radius * (np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * w[:, None])  # (S, 3, 3)
    verts = np.concatenate([p0[:, None] + ring, p1[:, None] + ring], 1)  # (S, 6, 3)
    k = np.arange(3)
    side = np.concatenate([np.stack([k, (k + 1) % 3, 3 + (k + 1) % 3], 1), np.stack([k, 3 + (k + 1) % 3, 3 + k], 1)])
    faces = side[None] + 6 * np.arange(p0.shape[0])[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def _power_line(parts: _Parts, start, end, n_poles: int, heights, sag: float, segments: int = 3) -> None:
    """Poles with cross-arms from `start` to `end` (x, z) and three sagging cables per span."""
    xz = np.linspace(start, end, n_poles)
    ground = _hill_height(xz[:, 0], xz[:, 1])
    ground = np.where(ground > 0.06, ground, 0.0)
    direction = np.subtract(end, start) / np.linalg.norm(np.subtract(end, start))
    across = np.array([-direction[1], direction[0]])  # horizontal, perpendicular to the line
    tops = []
    for (x, z), g, h in zip(xz, ground, heights):
        parts.add("poles", *_boxes([x - 0.15, g, z - 0.15], [x + 0.15, g + h, z + 0.15]))
        arm = np.array([[x + s * 1.6 * across[0], g + h - 0.8, z + s * 1.6 * across[1]] for s in (-1, 1)])
        parts.add("poles", *_prisms(arm[:1], arm[1:], 0.1))  # cross-arm, across the line
        tops.append([[x + s * 1.4 * across[0], g + h - 0.65, z + s * 1.4 * across[1]] for s in (-1, 0, 1)])
    tops = np.asarray(tops)  # (poles, 3 cables, 3)
    t = np.linspace(0, 1, segments + 1)
    a, b = tops[:-1], tops[1:]  # spans
    pts = a[..., None, :] + (b - a)[..., None, :] * t[:, None]
    pts[..., 1] -= 4 * sag * t * (1 - t)
    parts.add("wires", *_prisms(pts[..., :-1, :].reshape(-1, 3), pts[..., 1:, :].reshape(-1, 3), 0.025))


_ICOSAHEDRON_T = (1 + 5 ** 0.5) / 2
_ICOSAHEDRON_V = [[-1, _ICOSAHEDRON_T, 0], [1, _ICOSAHEDRON_T, 0], [-1, -_ICOSAHEDRON_T, 0], [1, -_ICOSAHEDRON_T, 0],
                  [0, -1, _ICOSAHEDRON_T], [0, 1, _ICOSAHEDRON_T], [0, -1, -_ICOSAHEDRON_T], [0, 1, -_ICOSAHEDRON_T],
                  [_ICOSAHEDRON_T, 0, -1], [_ICOSAHEDRON_T, 0, 1], [-_ICOSAHEDRON_T, 0, -1], [-_ICOSAHEDRON_T, 0, 1]]
_ICOSAHEDRON_F = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
                  [6, 2, 10], [8, 6, 7], [9, 8, 1]]


def icosphere(level: int = 2, radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-wound, welded sphere of ``20 * 4**level`` triangles: an icosahedron whose
    faces are split in four ``level`` times, each new vertex pushed onto the sphere.

    Returns ``(vertices, faces)``: ``(V, 3)`` float32 and ``(20 * 4**level, 3)`` int32. Every vertex
    lies on the sphere of ``radius`` about ``center`` (to float32 rounding), the faces inside it.
    """
    v = np.array(_ICOSAHEDRON_V, np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(_ICOSAHEDRON_F, np.int64)
    for _ in range(level):
        # one new vertex per edge, shared by the edge's two faces
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(v) + inv.ravel().reshape(3, -1).T  # per face: the vertices of ab, bc, ca
        p = v[uniq[:, 0]] + v[uniq[:, 1]]
        v = np.concatenate([v, p / np.linalg.norm(p, axis=1, keepdims=True)])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1), np.stack([c, ca, bc], 1),
                            np.stack([ab, bc, ca], 1)])
    verts = v * float(radius) + np.asarray(center, np.float64)
    return verts.astype(np.float32), f.astype(np.int32)


def demo(detail: float = 1.0) -> Mesh:
    """A deterministic procedural city-and-park scene (Y up, metres), no files needed.

    The scene covers a 300 m x 300 m square and is made to stress BVH triangle splitting:
    triangle areas range from 0.014 m^2 to 45,000 m^2 (ratio about 3e6), and about 1,600 long,
    thin, diagonal triangles have aspect ratios (longest edge / height) of 150 to 3,100.
    Triangle counts at the default ``detail=1.0``, 170,892 in all, in this order:

    * ground (2): two huge triangles spanning [-150, 150]^2 at y = 0;
    * buildings (480): 48 boxes of 8-75 m height on a street grid (x < -15, z < 0), including a
      95 m tower at the plaza corner; each wall and roof is 2 big triangles;
    * windows (9,024): 4,512 small window panes on 25 of the buildings, 5 cm proud of the walls;
    * knot (108,010): a (2, 3) torus-knot sculpture, a tube of 1,000 x 54 quads of tiny
      triangles (108,000), standing on a 10-triangle plinth in the plaza;
    * hill (51,200): a 160 x 160 cell height-field park hill in the (+x, -z) corner;
    * poles (542): 32 power-line poles (boxes) with thin cross-arm prisms, a mast on the
      tower, and two billboard legs;
    * wires (1,614): 3 power lines crossing the scene diagonally (3 cables sagging over each
      span, 3 straight segments per span) and 8 stay cables from the tower mast down to the
      ground, all as open triangular prisms of 2.5 cm radius, 6 to 134 m long;
    * slanted (20): 4 large tilted shade sails, a ramp, a tilted billboard, and 12 long thin
      fins leaning against the tower.

    There are no zero-area triangles (not even in float32) and all indices are valid. The
    scene reads well from a camera outside the square, e.g. at (180, 140, 180) looking at
    (0, 10, 0). A fixed random seed makes every call return identical arrays.

    Parameters
    ----------
    detail : float, default 1.0
        Scales the triangle counts of the two dense parts, the knot (``round(1000 * sqrt(detail))
        x round(54 * sqrt(detail))`` quads) and the hill (``round(160 * sqrt(detail))`` cells
        square), roughly linearly; the other 11,692 triangles are fixed. ``detail=0.1`` gives
        27,638 triangles, ``detail=4`` gives 648,492.

    Returns
    -------
    Mesh
        ``vertices`` (V, 3) float32, ``faces`` (F, 3) int32 (both C-contiguous), name ``"demo"``.

    Raises
    ------
    ValueError
        If `detail` is not a positive finite number.
    """
    try:
        scale = float(detail)
    except (TypeError, ValueError):
        scale = math.nan
    if isinstance(detail, bool) or not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"detail must be a positive finite number, got {detail!r}")
    rng = np.random.default_rng(_SEED)
    parts = _Parts()
    g = _GROUND_HALF
    parts.add("ground", [[-g, 0, -g], [-g, 0, g], [g, 0, g], [g, 0, -g]], [[0, 1, 2], [0, 2, 3]])

    # city: 6 x 8 lots of 18 m in x in [-123, -15], z in [-144, 0]
    lots_x, lots_z = np.meshgrid(np.arange(6), np.arange(8), indexing="ij")
    cx = -123 + 18 * lots_x.ravel() + 9.0
    cz = -144 + 18 * lots_z.ravel() + 9.0
    half = rng.uniform(4.0, 7.0, (cx.size, 2))
    height = np.round(np.clip(rng.lognormal(3.0, 0.5, cx.size), 8.0, 75.0), 1)
    tower = int(np.argmin((cx + 24) ** 2 + (cz + 9) ** 2))  # the lot at the plaza corner
    height[tower], half[tower] = 95.0, [7.5, 7.5]
    lo = np.stack([cx - half[:, 0], np.zeros_like(cx), cz - half[:, 1]], 1)
    hi = np.stack([cx + half[:, 0], height, cz + half[:, 1]], 1)
    parts.add("buildings", *_boxes(lo, hi))
    for i in np.flatnonzero(rng.random(cx.size) < 0.5):
        parts.add("windows", *_windows(lo[i], hi[i], floor=3.0, bay=1.5))

    # plaza sculpture: a dense knot on a plinth
    n_u, n_v = max(16, round(1000 * math.sqrt(scale))), max(6, round(54 * math.sqrt(scale)))
    parts.add("knot", *_boxes([24, 0, 27], [66, 1.2, 73]))
    parts.add("knot", *_torus_knot(n_u, n_v, center=[45.0, 1.2, 50.0], radius=18.0, tube=2.2))

    # park hill
    parts.add("hill", *_hill(max(4, round(160 * math.sqrt(scale)))))

    # power lines crossing the scene diagonally, and stay cables from the tower top
    _power_line(parts, (-140.0, 140.0), (140.0, 75.0), 10, rng.uniform(10, 14, 10), sag=1.2)
    _power_line(parts, (-5.0, -145.0), (20.0, 140.0), 12, rng.uniform(11, 13, 12), sag=1.0)
    _power_line(parts, (10.0, -20.0), (145.0, -140.0), 10, rng.uniform(9, 15, 10), sag=0.9)
    top = np.array([cx[tower], 95.0, cz[tower]])
    parts.add("poles", *_boxes(top + [-0.5, 0, -0.5], top + [0.5, 20, 0.5]))  # mast on the tower
    ang = np.radians(np.linspace(-50, 110, 8))  # stays fan out over the open side (+x, +z)
    anchors = top * [1, 0, 1] + 70 * np.stack([np.cos(ang), np.full(8, 0.03 / 70), np.sin(ang)], 1)
    parts.add("wires", *_prisms(np.repeat(top[None] + [0, 19.5, 0], 8, 0), anchors, 0.025))

    # large slanted triangles: shade sails, a ramp, a billboard, thin fins around the tower
    sails = np.array([
        [[72, 4, 2], [100, 9, 8], [82, 12, 26]],
        [[98, 5, 12], [120, 11, 0], [114, 7, 32]],
        [[74, 10, 34], [102, 4, 28], [94, 13, 56]],
        [[106, 12, 36], [132, 5, 44], [120, 9, 64]],
    ], np.float64)  # fmt: skip
    parts.add("slanted", sails.reshape(-1, 3), np.arange(12).reshape(4, 3))
    parts.add("slanted", *_quads([20.0, 0.0, 80.0], [0.0, 0.0, 24.0], [14.0, 7.0, 0.0]))
    parts.add("slanted", *_quads([60.0, 3.0, 120.0], [30.0, 0.0, -4.0], [0.0, 7.5, 3.5]))
    parts.add("poles", *_boxes([[64.0, 0, 119.0], [86.0, 0, 116.0]], [[64.4, 3.2, 119.4], [86.4, 3.2, 116.4]]))
    fin_ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)  # fins: 2.5 m at the foot, 60 m tall
    base = top[None] * [1, 0, 1] + 11 * np.stack([np.cos(fin_ang), np.zeros(12), np.sin(fin_ang)], 1)
    apex = top[None] * [1, 0, 1] + [0, 60.0, 0] + 9 * np.stack([np.cos(fin_ang), np.zeros(12), np.sin(fin_ang)], 1)
    fins = np.stack([base + [0, 0.5, 0], base + [0, 3.0, 0], apex], 1)
    parts.add("slanted", fins.reshape(-1, 3), np.arange(36).reshape(12, 3))
    return parts.mesh("demo")
