"""Where a camera stands: inside the scene when the scene is a room, outside it otherwise (used by
``bonsai-bvh bench`` and ``bonsai-bvh render --view``).

A camera framing the scene from outside (``rays.frame_scene``) sees a room's outer walls and roof,
and the ambient-occlusion and bounce rays from those hits leave into empty space: on the interiors of
``../shared/scenes`` only 2 to 6 % of them hit anything, so they measure rays escaping past a hull
rather than the rays a renderer traces. The papers measure from viewpoints inside the scenes. The
scenes do not come with cameras, so :func:`inside_view` looks for one:

1. Candidate eyes on a regular grid inside the scene's box and on one inside the box of the middle
   96 % of its vertices per axis (``grid**3`` points each, away from the faces of the boxes): a
   small room on a huge ground plane is found by the second.
2. From each, probe rays in ``n_probe`` fixed directions (a Fibonacci sphere) for the closest hit.
3. A candidate is *enclosed* when at least ``enclosed`` of its probes hit, and *in a room* when at
   least ``front`` of the hits see the front of the face (geometric normal against the ray); the
   inside of a closed object (a bunny, a dragon) sees the backs of its faces and is rejected.
4. Of the candidates in a room, the one whose free distance is largest at its 20th percentile
   wins: open space all around, not a gap between two curtains that sees far along its length.
5. It looks horizontally towards the median of the vertices (where the geometry is), or, when it
   stands within a tenth of the scene's size of that point, along the near-horizontal probe
   (``|d . up| <= 0.35``) whose cone of 35 degrees has the largest mean free distance.

Every step is deterministic (fixed grid, fixed directions, ties by candidate order), so a scene
always gets the same camera. When no candidate qualifies the caller frames the scene from outside.
"""

from __future__ import annotations

import numpy as np

from .rays import Camera, face_normals, frame_scene

VIEWS = ("auto", "inside", "outside")
"""Where :func:`choose_camera` puts the eye: inside a room when there is one, else outside (auto);
inside (an error when there is no room); outside, framing the scene."""


def fibonacci_directions(n: int) -> np.ndarray:
    """``(n, 3)`` float64 unit vectors spread evenly over the sphere (deterministic)."""
    k = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), z, r * np.sin(phi)])  # y (index 1) is up


def _grid(lo, ext, grid):
    f = (np.arange(grid, dtype=np.float64) + 0.5) / grid
    return np.array([lo + ext * np.array([x, y, z]) for x in f for y in f for z in f])


def inside_view(bvh, lower, upper, width: int, height: int, *, grid: int = 6, n_probe: int = 256,
                enclosed: float = 0.97, front: float = 0.6, fov: float = 70.0, up=(0.0, 1.0, 0.0)):
    """A camera inside the scene of ``bvh`` (see the module docstring), or ``None``.

    Parameters
    ----------
    bvh : bonsai_bvh.BVH
        Any tree over the scene (used for the probe rays).
    lower, upper : (3,) array_like
        The scene's box.
    width, height : int
        Image size of the returned camera.

    Returns
    -------
    (Camera, dict) or None
        The camera and what the search found (``enclosed``, ``front``, ``free_p20``: of the
        chosen eye; ``candidates``, ``in_room``: counts).
    """
    lo = np.asarray(lower, np.float64)
    hi = np.asarray(upper, np.float64)
    ext = hi - lo
    if not np.all(ext > 0):
        return None
    v = np.asarray(bvh.vertices, np.float64)
    core_lo, core_hi = np.percentile(v, 2, axis=0), np.percentile(v, 98, axis=0)
    eyes = _grid(lo, ext, grid)
    if np.all(core_hi > core_lo):
        eyes = np.concatenate([eyes, _grid(core_lo, core_hi - core_lo, grid)])
    dirs = fibonacci_directions(n_probe)
    o = np.repeat(eyes, n_probe, axis=0).astype(np.float32)
    d = np.tile(dirs, (len(eyes), 1)).astype(np.float32)
    hits = bvh.intersect(o, d)
    hit = (hits.face >= 0).reshape(len(eyes), n_probe)
    t = np.where(hit, hits.t.reshape(len(eyes), n_probe), np.nan)
    nrm = np.zeros((len(o), 3), np.float32)
    ok = hits.face >= 0
    nrm[ok] = face_normals(bvh.vertices, bvh.faces, hits.face[ok])
    facing = ((nrm * d).sum(axis=1) < 0).reshape(len(eyes), n_probe) & hit
    frac_hit = hit.mean(axis=1)
    frac_front = facing.sum(axis=1) / np.maximum(hit.sum(axis=1), 1)
    good = (frac_hit >= enclosed) & (frac_front >= front)
    if not good.any():
        return None
    free = np.full(len(eyes), -np.inf)
    tt = np.where(hit, t, 0.0)
    free[good] = np.percentile(tt[good], 20, axis=1)
    best = int(np.argmax(free))  # first of equals: deterministic
    eye = eyes[best]
    up_v = np.asarray(up, np.float64)
    to_core = np.median(v, axis=0) - eye
    to_core -= (to_core @ up_v) * up_v
    if np.linalg.norm(to_core) > 0.1 * np.linalg.norm(ext):
        look = to_core / np.linalg.norm(to_core)
    else:
        level = np.flatnonzero(np.abs(dirs @ up_v) <= 0.35)
        tb = np.where(hit[best], t[best], np.nanmax(t[best]))  # a miss counts as the farthest hit
        cone = (dirs[level] @ dirs.T) >= np.cos(np.radians(35.0))
        score = (cone * tb[None, :]).sum(axis=1) / cone.sum(axis=1)
        look = dirs[int(level[int(np.argmax(score))])]
    cam = Camera(tuple(eye), tuple(eye + look), tuple(up_v), fov, width, height)
    info = {"eye": [float(x) for x in eye], "direction": [float(x) for x in look],
            "enclosed": float(frac_hit[best]), "front": float(frac_front[best]),
            "free_p20": float(free[best]), "candidates": int(len(eyes)), "in_room": int(good.sum())}
    return cam, info


def choose_camera(bvh, lower, upper, width: int, height: int, view: str = "auto"):
    """The camera for ``view`` (one of :data:`VIEWS`) and a dict describing it: ``kind`` ("inside" or
    "outside"), ``eye``, ``target``, ``fov``, and for an inside view what :func:`inside_view` found.

    Raises ``ValueError`` for an unknown ``view``, or for ``"inside"`` when the scene has no room."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}; got {view!r}")
    found = inside_view(bvh, lower, upper, width, height) if view != "outside" else None
    if found is None and view == "inside":
        raise ValueError("view='inside': no viewpoint inside a room was found in this scene")
    if found is not None:
        cam, info = found[0], {"kind": "inside", **found[1]}
    else:
        cam, info = frame_scene(lower, upper, width, height), {"kind": "outside"}
    info.update(eye=[float(x) for x in cam.eye], target=[float(x) for x in cam.target], fov=float(cam.fov))
    return cam, info


def turned(cam: Camera, degrees: float, up=(0.0, 1.0, 0.0), about=None) -> Camera:
    """``cam`` turned by ``degrees`` about the vertical axis: through its eye (an inside view looks
    elsewhere in the room) or, with ``about``, through that point (an outside view walks around the
    scene, still looking at it)."""
    u = np.asarray(up, np.float64)
    u = u / np.linalg.norm(u)
    a = np.radians(degrees)
    rot = np.cos(a) * np.eye(3) + np.sin(a) * np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]]) \
        + (1 - np.cos(a)) * np.outer(u, u)
    eye, target = np.asarray(cam.eye, np.float64), np.asarray(cam.target, np.float64)
    if about is None:
        return Camera(tuple(eye), tuple(eye + rot @ (target - eye)), cam.up, cam.fov, cam.width, cam.height)
    c = np.asarray(about, np.float64)
    return Camera(tuple(c + rot @ (eye - c)), tuple(c + rot @ (target - c)), cam.up, cam.fov, cam.width, cam.height)


def camera_set(bvh, lower, upper, width: int, height: int, view: str = "auto", n_views: int = 4):
    """``n_views`` cameras for one scene: :func:`choose_camera`'s, then the same turned by
    ``360 / n_views`` degree steps about the vertical axis: an inside camera stays at its eye and
    looks round the room; an outside camera walks round the scene's box centre. Deterministic (it is
    :func:`choose_camera` plus fixed rotations). One camera decides little: on Conference the four
    directions from the same eye gave bonsais/sweep work per primary ray 1.20, 0.79, 1.30, 1.01
    (issue 13). Returns a list of ``(Camera, info)``."""
    cam, info = choose_camera(bvh, lower, upper, width, height, view)
    centre = None if info["kind"] == "inside" else (np.asarray(lower, np.float64) + np.asarray(upper, np.float64)) / 2
    out = []
    for k in range(max(1, int(n_views))):
        c = cam if k == 0 else turned(cam, 360.0 * k / n_views, about=centre)
        d = dict(info, turn_degrees=360.0 * k / n_views, eye=[float(x) for x in c.eye],
                 target=[float(x) for x in c.target])
        out.append((c, d))
    return out
