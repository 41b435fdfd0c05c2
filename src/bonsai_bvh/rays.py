"""Ray sets for rendering and benchmarks: a pinhole camera framing a scene, ambient-occlusion rays
from primary hits, diffuse bounce rays, and random rays in a box (DESIGN.md section 5).

Everything returns C-contiguous float32 arrays and is deterministic for a given seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    eye, target, up : (3,) float
        Position, point looked at, approximate up direction.
    fov : float
        Vertical field of view in degrees.
    width, height : int
        Image size in pixels.
    """

    eye: tuple
    target: tuple
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 50.0
    width: int = 1024
    height: int = 1024

    def basis(self):
        """``(forward, right, up)`` unit vectors."""
        eye, target, up = (np.asarray(x, np.float64) for x in (self.eye, self.target, self.up))
        fwd = target - eye
        norm = np.linalg.norm(fwd)
        if norm == 0:
            raise ValueError("camera eye and target coincide")
        fwd /= norm
        right = np.cross(fwd, up)
        if np.linalg.norm(right) < 1e-12:  # looking along up: pick another up
            right = np.cross(fwd, [1.0, 0.0, 0.0] if abs(fwd[0]) < 0.9 else [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        return fwd, right, np.cross(right, fwd)

    def rays(self):
        """Primary rays through pixel centres, row-major from the top-left pixel.

        Returns ``origins, directions``: ``(width * height, 3)`` float32 (unit directions).
        """
        fwd, right, up = self.basis()
        h = np.tan(np.radians(self.fov) / 2)
        aspect = self.width / self.height
        ys, xs = np.mgrid[0:self.height, 0:self.width]
        px = ((xs + 0.5) / self.width * 2 - 1) * h * aspect
        py = (1 - (ys + 0.5) / self.height * 2) * h
        d = fwd + px[..., None] * right + py[..., None] * up
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        d = np.ascontiguousarray(d.reshape(-1, 3), np.float32)
        o = np.ascontiguousarray(np.broadcast_to(np.asarray(self.eye, np.float32), d.shape))
        return o, d


def frame_scene(lower, upper, width: int = 1024, height: int = 1024, direction=(0.55, 0.45, 0.7),
                fov: float = 45.0) -> Camera:
    """A camera outside the box ``lower, upper`` looking at its centre from ``direction``, at the
    smallest distance from which all eight corners of the box are in view (plus 5 %)."""
    lower = np.asarray(lower, np.float64)
    upper = np.asarray(upper, np.float64)
    centre = (lower + upper) / 2
    d = np.asarray(direction, np.float64)
    d /= np.linalg.norm(d)
    probe = Camera(tuple(centre + d), tuple(centre), (0.0, 1.0, 0.0), fov, width, height)
    fwd, right, up = probe.basis()
    th = np.tan(np.radians(fov) / 2)
    corners = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                        for z in (lower[2], upper[2])]) - centre
    along = corners @ d  # towards the camera
    need = np.maximum(np.abs(corners @ right) / (th * width / height), np.abs(corners @ up) / th) + along
    dist = max(float(need.max()) * 1.05, float(np.abs(along).max()) * 1.05, 1e-30)
    return Camera(tuple(centre + d * dist), tuple(centre), (0.0, 1.0, 0.0), fov, width, height)


def face_normals(vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray) -> np.ndarray:
    """Unit geometric normals ``(n, 3)`` float32 of the given faces (zero for degenerate ones)."""
    tri = vertices[faces[face_ids]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(ln > 0, n / ln, 0.0)
    return n.astype(np.float32)


def _hemisphere(normals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Cosine-distributed directions around each normal."""
    n = normals.astype(np.float64)
    u1, u2 = rng.random(len(n)), rng.random(len(n))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - u1))
    a = np.where(np.abs(n[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(n, a)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    b = np.cross(n, t)
    return (x[:, None] * t + y[:, None] * b + z[:, None] * n).astype(np.float32)


def secondary_rays(vertices, faces, origins, directions, hits, rng: np.random.Generator, offset: float):
    """Rays leaving the primary hits: origins on the surface (pushed ``offset`` off it, towards the
    viewer's side), cosine-distributed directions in the visible hemisphere.

    Returns ``origins, directions, normals`` for the rays that hit (``(m, 3)`` float32 each).
    """
    hit = hits.face >= 0
    o = origins[hit].astype(np.float64)
    d = directions[hit].astype(np.float64)
    p = o + d * hits.t[hit, None].astype(np.float64)
    nrm = face_normals(vertices, faces, hits.face[hit]).astype(np.float64)
    flip = (nrm * d).sum(1) > 0
    nrm[flip] *= -1  # face the side the ray came from
    org = (p + nrm * offset).astype(np.float32)
    dirs = _hemisphere(nrm.astype(np.float32), rng)
    return np.ascontiguousarray(org), np.ascontiguousarray(dirs), nrm.astype(np.float32)


def random_rays(lower, upper, n: int, rng: np.random.Generator):
    """``n`` rays with origins uniform in the box and directions uniform on the sphere."""
    lower = np.asarray(lower, np.float64)
    upper = np.asarray(upper, np.float64)
    o = lower + rng.random((n, 3)) * (upper - lower)
    d = rng.standard_normal((n, 3))
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)
