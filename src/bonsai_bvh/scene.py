"""Several meshes and instances of them: :class:`Scene`, a top-level BVH over instance boxes.

A scene is a list of instances, each a mesh (or a BVH already built) placed by a 4x4 affine
matrix, ``world = M @ [x, y, z, 1]``. Each distinct mesh gets one BVH, however many instances use
it; the top-level BVH is built over the instances' world boxes (the root box of the mesh's BVH
with its 8 corners transformed) by the ordinary builder, as a mesh of degenerate triangles
``(lower, upper, lower)`` whose boxes are exactly the instance boxes.

A ray reaching an instance is transformed into the mesh's frame, ``o' = M^-1 o``, ``d' = M^-1 d``
(float64, then rounded to float32); ``d'`` is not normalised, so ``t`` is the same in both frames
and hits of different instances compare directly. Inside an instance the hit is the watertight
closest hit of ``BVH.intersect`` for the transformed ray. Ties in ``t`` go to the smallest
instance id, then the smallest face id. Rotations, scales (also non-uniform) and reflections are
fine; projective matrices (last row other than ``0 0 0 1``) and singular ones are refused.

For the kernels, the wide trees of the distinct meshes are concatenated into one set of arrays
(child and reference indices offset), traversed from each mesh's own root.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from . import _validate
from ._runtime import thread_limit
from .kernels.jit import batch_kernel, inline, parallel_kernel
from .kernels.tasks import new_counter, next_block, workers
from .queries._common import BLOCK, F0, chunks, slab
from .traversal.triangle import leaf_triangles, ray_setup, watertight

MARGIN = np.float32(1.0 + 2.0**-16)


@inline
def _closest_from(bounds, child, count, tri, ref_face, root, ox, oy, oz, dx, dy, dz, t_min, t_max,
                  st_node, st_cnt, st_t, hit_d, hit_c, hit_n):
    """Closest hit in the wide tree whose root is node ``root`` (as ``traversal.wide.closest_one``)."""
    width = child.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    best_t = t_max
    cull = t_max * MARGIN
    best_f = -1
    best_u = F0
    best_v = F0
    st_node[0] = root
    st_cnt[0] = 0
    st_t[0] = t_min
    sp = 1
    while sp > 0:
        sp -= 1
        if st_t[sp] > cull:
            continue
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)
                if hit and t <= best_t:
                    f = ref_face[r]
                    if t < best_t or best_f < 0 or f < best_f:
                        best_t = t
                        best_f = f
                        best_u = u
                        best_v = v
                        cull = best_t * MARGIN
            continue
        node = st_node[sp]
        nh = 0
        for c in range(width):
            if count[node, c] < 0:
                continue
            t0, t1 = slab(bounds, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, cull)
            if t0 <= t1:
                j = nh
                while j > 0 and hit_d[j - 1] > t0:
                    hit_d[j] = hit_d[j - 1]
                    hit_c[j] = hit_c[j - 1]
                    hit_n[j] = hit_n[j - 1]
                    j -= 1
                hit_d[j] = t0
                hit_c[j] = child[node, c]
                hit_n[j] = count[node, c]
                nh += 1
        for j in range(nh - 1, -1, -1):
            st_node[sp] = hit_c[j]
            st_cnt[sp] = hit_n[j]
            st_t[sp] = hit_d[j]
            sp += 1
    return best_t, best_f, best_u, best_v


@inline
def _to_object(m, k, ox, oy, oz, dx, dy, dz):
    """The ray in instance ``k``'s mesh frame: ``m[k]`` is the inverse matrix's top 3 rows (12 values)."""
    x = np.float64(ox)
    y = np.float64(oy)
    z = np.float64(oz)
    a = np.float64(dx)
    b = np.float64(dy)
    c = np.float64(dz)
    o0 = np.float32(m[k, 0] * x + m[k, 1] * y + m[k, 2] * z + m[k, 3])
    o1 = np.float32(m[k, 4] * x + m[k, 5] * y + m[k, 6] * z + m[k, 7])
    o2 = np.float32(m[k, 8] * x + m[k, 9] * y + m[k, 10] * z + m[k, 11])
    d0 = np.float32(m[k, 0] * a + m[k, 1] * b + m[k, 2] * c)
    d1 = np.float32(m[k, 4] * a + m[k, 5] * b + m[k, 6] * c)
    d2 = np.float32(m[k, 8] * a + m[k, 9] * b + m[k, 10] * c)
    return o0, o1, o2, d0, d1, d2


@inline
def scene_closest_one(tb, tc, tn, top_ref, ob, oc, on, tri, ref_face, obj_root, inst_obj, inv,
                      ox, oy, oz, dx, dy, dz, t_min, t_max, any_hit,
                      st_node, st_cnt, st_t, s2_node, s2_cnt, s2_t, hit_d, hit_c, hit_n):
    """Closest (or, with ``any_hit``, any) hit of one world ray: ``(t, face, u, v, instance)``."""
    width = tc.shape[1]
    ix, iy, iz, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    nx = 0 if ix >= F0 else 3
    ny = 1 if iy >= F0 else 4
    nz = 2 if iz >= F0 else 5
    fx = 3 - nx
    fy = 5 - ny
    fz = 7 - nz
    best_t = t_max
    cull = t_max * MARGIN
    best_f = -1
    best_i = -1
    best_u = F0
    best_v = F0
    st_node[0] = 0
    st_cnt[0] = 0
    st_t[0] = t_min
    sp = 1
    while sp > 0:
        sp -= 1
        if st_t[sp] > cull:
            continue
        cnt = st_cnt[sp]
        if cnt > 0:
            first = st_node[sp]
            for r in range(first, first + cnt):
                k = top_ref[r]
                o0, o1, o2, d0, d1, d2 = _to_object(inv, k, ox, oy, oz, dx, dy, dz)
                t, f, u, v = _closest_from(ob, oc, on, tri, ref_face, obj_root[inst_obj[k]], o0, o1, o2,
                                           d0, d1, d2, t_min, best_t, s2_node, s2_cnt, s2_t, hit_d, hit_c, hit_n)
                if f >= 0 and (t < best_t or best_i < 0 or k < best_i):
                    best_t = t
                    best_f = f
                    best_i = k
                    best_u = u
                    best_v = v
                    cull = best_t * MARGIN
                    if any_hit:
                        return best_t, best_f, best_u, best_v, best_i
            continue
        node = st_node[sp]
        nh = 0
        for c in range(width):
            if tn[node, c] < 0:
                continue
            t0, t1 = slab(tb, node, c, nx, ny, nz, fx, fy, fz, ox, oy, oz, ix, iy, iz, t_min, cull)
            if t0 <= t1:
                j = nh
                while j > 0 and hit_d[j - 1] > t0:
                    hit_d[j] = hit_d[j - 1]
                    hit_c[j] = hit_c[j - 1]
                    hit_n[j] = hit_n[j - 1]
                    j -= 1
                hit_d[j] = t0
                hit_c[j] = tc[node, c]
                hit_n[j] = tn[node, c]
                nh += 1
        for j in range(nh - 1, -1, -1):
            st_node[sp] = hit_c[j]
            st_cnt[sp] = hit_n[j]
            st_t[sp] = hit_d[j]
            sp += 1
    if best_f < 0:
        return np.float32(np.inf), -1, F0, F0, -1
    return best_t, best_f, best_u, best_v, best_i


@batch_kernel
def _scene_worker(tb, tc, tn, top_ref, ob, oc, on, tri, ref_face, obj_root, inst_obj, inv, org, dirs, t_min, t_max,
                  any_hit, n_top, n_obj, block, counter, out_t, out_f, out_u, out_v, out_i):
    """One worker of ``_scene_batch``: blocks of rays taken from ``counter`` until none is left."""
    n = org.shape[0]
    width = max(tc.shape[1], oc.shape[1])
    st_node = np.empty(n_top, np.int32)
    st_cnt = np.empty(n_top, np.int32)
    st_t = np.empty(n_top, np.float32)
    s2_node = np.empty(n_obj, np.int32)
    s2_cnt = np.empty(n_obj, np.int32)
    s2_t = np.empty(n_obj, np.float32)
    hit_d = np.empty(width, np.float32)
    hit_c = np.empty(width, np.int32)
    hit_n = np.empty(width, np.int32)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            t, f, u, v, k = scene_closest_one(tb, tc, tn, top_ref, ob, oc, on, tri, ref_face, obj_root, inst_obj,
                                              inv,
                                              org[i, 0], org[i, 1], org[i, 2], dirs[i, 0], dirs[i, 1], dirs[i, 2],
                                              t_min[i], t_max[i], any_hit, st_node, st_cnt, st_t,
                                              s2_node, s2_cnt, s2_t, hit_d, hit_c, hit_n)
            out_t[i] = t
            out_f[i] = f
            out_u[i] = u
            out_v[i] = v
            out_i[i] = k


@parallel_kernel
def _scene_batch(tb, tc, tn, top_ref, ob, oc, on, tri, ref_face, obj_root, inst_obj, inv, org, dirs, t_min, t_max,
                 any_hit, n_top, n_obj, block, out_t, out_f, out_u, out_v, out_i):
    counter = new_counter()
    for _w in prange(workers((org.shape[0] + block - 1) // block)):
        _scene_worker(tb, tc, tn, top_ref, ob, oc, on, tri, ref_face, obj_root, inst_obj, inv, org, dirs, t_min,
                      t_max, any_hit, n_top, n_obj, block, counter, out_t, out_f, out_u, out_v, out_i)


@parallel_kernel
def _scene_geometry(vert, faces, face_base, inst_obj, fwd, cof, face, u, v, inst, normalize, out_p, out_n):
    """World positions and normals of instance hits (float64 sums, float32 out; NaN for misses)."""
    for i in prange(face.shape[0]):
        f = face[i]
        k = inst[i]
        if f < 0 or k < 0:
            for a in range(3):
                out_p[i, a] = np.nan
                out_n[i, a] = np.nan
            continue
        g = face_base[inst_obj[k]] + f
        p0 = faces[g, 0]
        p1 = faces[g, 1]
        p2 = faces[g, 2]
        uu = np.float64(u[i])
        vv = np.float64(v[i])
        ww = 1.0 - uu - vv
        x = np.empty(3, np.float64)
        e1 = np.empty(3, np.float64)
        e2 = np.empty(3, np.float64)
        for a in range(3):
            x[a] = ww * vert[p0, a] + uu * vert[p1, a] + vv * vert[p2, a]
            e1[a] = np.float64(vert[p1, a]) - vert[p0, a]
            e2[a] = np.float64(vert[p2, a]) - vert[p0, a]
        nx = e1[1] * e2[2] - e1[2] * e2[1]
        ny = e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        for a in range(3):
            out_p[i, a] = np.float32(fwd[k, 4 * a] * x[0] + fwd[k, 4 * a + 1] * x[1] + fwd[k, 4 * a + 2] * x[2]
                                     + fwd[k, 4 * a + 3])
        wx = cof[k, 0] * nx + cof[k, 1] * ny + cof[k, 2] * nz
        wy = cof[k, 3] * nx + cof[k, 4] * ny + cof[k, 5] * nz
        wz = cof[k, 6] * nx + cof[k, 7] * ny + cof[k, 8] * nz
        if normalize:
            ln = np.sqrt(wx * wx + wy * wy + wz * wz)
            if ln > 0.0:
                wx /= ln
                wy /= ln
                wz /= ln
        out_n[i, 0] = np.float32(wx)
        out_n[i, 1] = np.float32(wy)
        out_n[i, 2] = np.float32(wz)


@dataclass(frozen=True)
class SceneHits:
    """Closest hits of ``n`` rays in a :class:`Scene`.

    Attributes
    ----------
    t : (n,) float32
        Distance along the world ray in units of its direction's length; ``inf`` for a miss.
    face : (n,) int32
        Face of the instance's mesh; -1 for a miss.
    u, v : (n,) float32
        Barycentric coordinates on that face (the same in the mesh's frame and in the world).
    instance : (n,) int32
        Index of the instance hit (its position in the scene's list); -1 for a miss.
    """

    t: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    instance: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """``(n,)`` bool, True where the ray hit something."""
        return self.face >= 0

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def points(self, scene: "Scene") -> np.ndarray:
        """``(n, 3)`` float32 world positions of the hits (NaN rows for misses)."""
        return scene._geometry(self, True)[0]

    def normals(self, scene: "Scene", normalize: bool = True) -> np.ndarray:
        """``(n, 3)`` float32 world geometric normals: the mesh's ``(v1 - v0) x (v2 - v0)`` carried
        by the inverse transpose of the instance's matrix, so a face's outside stays outside under
        reflections too (unit length unless ``normalize=False``; NaN rows for misses)."""
        return scene._geometry(self, normalize)[1]


def _as_matrix(m, where: str) -> np.ndarray:
    if m is None:
        return np.eye(4)
    arr = _validate._as_real_array(m, where)
    if arr.shape != (4, 4):
        raise ValueError(f"{where} must be a 4x4 matrix, got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{where} must be finite, got {arr.tolist()}")
    if not np.array_equal(arr[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{where} must be affine (last row 0 0 0 1), got last row {arr[3].tolist()}")
    cond = np.linalg.cond(arr[:3, :3])
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f"{where} is singular or nearly so (condition number {cond:.3g}): its 3x3 part "
                         f"must be invertible")
    return arr


class Scene:
    """Instances of meshes placed by 4x4 affine matrices, with a top-level BVH over them.

    Parameters
    ----------
    instances : sequence
        Each item is ``(mesh, matrix)`` or a bare ``mesh`` (identity). A mesh is a
        :class:`~bonsai_bvh.BVH`, anything with ``vertices`` and ``faces`` (``Mesh``,
        ``trimesh.Trimesh``) or a ``(vertices, faces)`` tuple; the same object used by several
        instances is built once. ``matrix`` is ``(4, 4)`` row-major, ``world = M @ [x, y, z, 1]``.
    method : str
        Builder for the meshes that are not BVHs yet (default ``"binned"``), and ``**options``
        its options.
    width : {2, 4, 8}
        Branching factor of the traversed layouts.

    Attributes
    ----------
    bvhs : list of BVH
        The distinct meshes' BVHs.
    instance_mesh : (K,) int32
        Index into ``bvhs`` of each instance.
    matrices : (K, 4, 4) float64
        Each instance's matrix.
    top : BVH
        The top-level BVH over the instance boxes.
    """

    def __init__(self, instances, method: str = "binned", *, width: int = 4, **options):
        from .api import build
        from .bvh import BVH, WIDTHS

        if isinstance(width, bool) or width not in WIDTHS:
            raise ValueError(f"width must be one of {WIDTHS}, got {width!r}")
        try:
            items = list(instances)
        except TypeError:
            raise TypeError(f"instances must be a sequence of (mesh, matrix) pairs, got "
                            f"{type(instances).__name__}") from None
        if not items:
            raise ValueError("instances is empty: a scene needs at least one instance")
        bvhs: list = []
        index: dict[int, int] = {}
        inst_mesh = []
        mats = []
        for k, item in enumerate(items):
            if isinstance(item, tuple) and len(item) == 2 and not _is_array_pair(item):
                mesh, m = item
            else:
                mesh, m = item, None
            mats.append(_as_matrix(m, f"instances[{k}] matrix"))
            key = id(mesh)
            if key not in index:
                if isinstance(mesh, BVH):
                    b = mesh
                elif _is_array_pair(mesh):
                    b = build(mesh[0], mesh[1], method=method, **options)
                elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
                    b = build(mesh, method=method, **options)
                else:
                    raise TypeError(f"instances[{k}]: a mesh must be a BVH, a mesh with vertices and faces, or a "
                                    f"(vertices, faces) tuple, got {type(mesh).__name__}")
                index[key] = len(bvhs)
                bvhs.append(b)
            inst_mesh.append(index[key])
        self.bvhs = bvhs
        self.width = int(width)
        self.instance_mesh = np.asarray(inst_mesh, np.int32)
        self.matrices = np.stack(mats)
        self._keep = [it[0] if isinstance(it, tuple) and len(it) == 2 and not _is_array_pair(it) else it
                      for it in items]  # the objects keyed by id() stay alive
        self._prepare(build)

    def _prepare(self, build):
        w = self.width
        wides = [b.wide(w) for b in self.bvhs]
        n_nodes = np.array([x.child.shape[0] for x in wides], np.int64)
        n_refs = np.array([b.n_references for b in self.bvhs], np.int64)
        node_base = np.concatenate([[0], np.cumsum(n_nodes)[:-1]])
        ref_base = np.concatenate([[0], np.cumsum(n_refs)[:-1]])
        child = []
        for x, nb, rb in zip(wides, node_base, ref_base):
            c = x.child.astype(np.int64)
            c = np.where(x.count == 0, c + nb, np.where(x.count > 0, c + rb, 0))
            child.append(c.astype(np.int32))
        if node_base[-1] + n_nodes[-1] >= 2**31 or ref_base[-1] + n_refs[-1] >= 2**31:
            raise ValueError("the scene's meshes hold too many nodes or references for int32 indices")
        self._bounds = np.ascontiguousarray(np.concatenate([x.bounds for x in wides]))
        self._child = np.ascontiguousarray(np.concatenate(child))
        self._count = np.ascontiguousarray(np.concatenate([x.count for x in wides]))
        self._tri = np.ascontiguousarray(np.concatenate([leaf_triangles(b.vertices, b.faces, b.prim_ids)
                                                         for b in self.bvhs]))
        self._ref_face = np.ascontiguousarray(np.concatenate([b.prim_ids for b in self.bvhs]))
        self._root = node_base.astype(np.int32)
        self._n_obj = int(max(x.depth for x in wides) * w + 2)
        m = self.matrices
        inv = np.linalg.inv(m)
        self._inv = np.ascontiguousarray(inv[:, :3, :].reshape(-1, 12))
        self._fwd = np.ascontiguousarray(m[:, :3, :].reshape(-1, 12))
        self._cof = np.ascontiguousarray(np.transpose(inv[:, :3, :3], (0, 2, 1)).reshape(-1, 9))
        # world boxes of the instances: the 8 corners of each mesh's root box, transformed
        lo = np.array([b.nodes.lower[0] for b in self.bvhs], np.float64)
        hi = np.array([b.nodes.upper[0] for b in self.bvhs], np.float64)
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64)
        ilo, ihi = lo[self.instance_mesh], hi[self.instance_mesh]
        pts = ilo[:, None, :] + corners[None] * (ihi - ilo)[:, None, :]
        world = np.einsum("kij,kcj->kci", m[:, :3, :3], pts) + m[:, None, :3, 3]
        wlo = np.nextafter(world.min(1).astype(np.float32), np.float32(-np.inf))  # float32, outward-rounded
        whi = np.nextafter(world.max(1).astype(np.float32), np.float32(np.inf))
        k = len(self.instance_mesh)
        tv = np.empty((2 * k, 3), np.float32)
        tv[0::2] = wlo
        tv[1::2] = whi
        tf = np.stack([np.arange(k) * 2, np.arange(k) * 2 + 1, np.arange(k) * 2], 1).astype(np.int32)
        self.top = build(tv, tf, method="binned", max_leaf_size=2, min_leaf_size=1)
        tw = self.top.wide(w)
        self._top = (tw.bounds, tw.child, tw.count, self.top.prim_ids)
        self._n_top = int(tw.depth * w + 2)
        # the meshes' vertices and faces, concatenated, for hit positions and normals
        vb = np.concatenate([[0], np.cumsum([len(b.vertices) for b in self.bvhs])[:-1]])
        self._vert = np.ascontiguousarray(np.concatenate([b.vertices for b in self.bvhs]))
        self._faces = np.ascontiguousarray(np.concatenate([b.faces + np.int32(o) for b, o in zip(self.bvhs, vb)]))
        self._face_base = np.concatenate([[0], np.cumsum([b.n_triangles for b in self.bvhs])[:-1]]).astype(np.int64)

    @property
    def n_instances(self) -> int:
        """Number of instances ``K``."""
        return int(self.instance_mesh.shape[0])

    def __repr__(self) -> str:
        return f"Scene(instances={self.n_instances}, meshes={len(self.bvhs)}, width={self.width})"

    def _trace(self, origins, directions, t_min, t_max, any_hit, n_threads, progress):
        from .bvh import _threads

        org, dirs = _validate.as_rays(origins, directions)
        n = org.shape[0]
        tmin = _validate.as_ray_bounds(t_min, n, "t_min", 0.0)
        tmax = _validate.as_ray_bounds(t_max, n, "t_max", np.inf)
        out_t = np.empty(n, np.float32)
        out_f = np.empty(n, np.int32)
        out_u = np.empty(n, np.float32)
        out_v = np.empty(n, np.float32)
        out_i = np.empty(n, np.int32)
        tb, tc, tn, tr = self._top
        with thread_limit(_threads(n_threads)):
            for b, e in chunks(n):
                _scene_batch(tb, tc, tn, tr, self._bounds, self._child, self._count, self._tri, self._ref_face,
                             self._root, self.instance_mesh, self._inv, org[b:e], dirs[b:e], tmin[b:e], tmax[b:e],
                             any_hit, self._n_top, self._n_obj, BLOCK, out_t[b:e], out_f[b:e], out_u[b:e],
                             out_v[b:e], out_i[b:e])
                if progress is not None:
                    progress("trace", e / n)
        return SceneHits(out_t, out_f, out_u, out_v, out_i)

    def intersect(self, origins, directions, t_min=0.0, t_max=np.inf, *, n_threads: int | None = None,
                  progress=None) -> SceneHits:
        """Closest hit of every world ray (arguments as for ``BVH.intersect``): a
        :class:`SceneHits` with ``t, face, u, v`` and ``instance``, all ``(n,)``."""
        return self._trace(origins, directions, t_min, t_max, False, n_threads, progress)

    def occluded(self, origins, directions, t_min=0.0, t_max=np.inf, *, n_threads: int | None = None,
                 progress=None) -> np.ndarray:
        """Whether each ray hits anything with ``t_min <= t <= t_max``: ``(n,)`` bool."""
        return self._trace(origins, directions, t_min, t_max, True, n_threads, progress).face >= 0

    def _geometry(self, hits: SceneHits, normalize: bool):
        f = np.ascontiguousarray(hits.face, np.int32)
        k = np.ascontiguousarray(hits.instance, np.int32)
        if f.shape != k.shape or f.ndim != 1:
            raise ValueError("hits.face and hits.instance must be (n,) arrays of the same length")
        if k.size and (k.max() >= self.n_instances or k.min() < -1):
            raise ValueError(f"hits name instances outside [0, {self.n_instances}): not hits of this scene")
        ok = k >= 0
        if ok.any():
            nf = np.array([b.n_triangles for b in self.bvhs])[self.instance_mesh[k[ok]]]
            if (f[ok] >= nf).any() or (f[ok] < 0).any():
                raise ValueError("hits name faces their instance's mesh does not have: not hits of this scene")
        out_p = np.empty((len(f), 3), np.float32)
        out_n = np.empty((len(f), 3), np.float32)
        _scene_geometry(self._vert, self._faces, self._face_base, self.instance_mesh, self._fwd, self._cof, f,
                        np.ascontiguousarray(hits.u, np.float32), np.ascontiguousarray(hits.v, np.float32), k,
                        bool(normalize), out_p, out_n)
        return out_p, out_n


def _is_array_pair(x) -> bool:
    """A ``(vertices, faces)`` tuple of arrays (not a ``(mesh, matrix)`` pair)."""
    if not (isinstance(x, tuple) and len(x) == 2):
        return False
    a, b = x
    if hasattr(a, "vertices") or hasattr(a, "nodes"):
        return False
    try:
        sa, sb = np.shape(a), np.shape(b)
    except Exception:
        return False
    return len(sa) == 2 and sa[1:] == (3,) and len(sb) == 2 and sb[1:] == (3,)  # a matrix is (4, 4)
