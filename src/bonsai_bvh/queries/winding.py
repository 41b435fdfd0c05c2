"""Inside/outside: the generalised winding number (``BVH.winding_number``, ``BVH.contains``) and
the parity of exact ray crossings (``contains(..., method="parity")``).

Winding number (Jacobson, Kavan, Sorkine-Hornung 2013): ``w(q) = sum_f Omega_f(q) / 4 pi``, the
signed solid angles of the faces seen from ``q`` (Van Oosterom & Strackee 1983:
``tan(Omega / 2) = det[a b c] / (|a||b||c| + (a.b)|c| + (a.c)|b| + (b.c)|a|)``), positive on the
side the faces' normals point away from. It is 1 inside and 0 outside a closed, outward-wound
mesh, n inside n nested or overlapping closed shells, and varies smoothly elsewhere: across an
open mesh it jumps by 1, so ``w >= 0.5`` fills holes the way one would by eye. On the surface
itself it jumps, and rounding decides the side (a face seen exactly edge-on contributes 0).

Hierarchical evaluation (Barill, Dickson, Schmidt, Levin, Jacobson, "Fast winding numbers for
soups and clouds", SIGGRAPH 2018): every binary node stores the area-weighted centre ``c`` of its
faces, the sum of their area vectors ``a = sum area_f n_f`` (order 1, a dipole), the matrix
``M_ij = sum_f a_f,i (g_f - c)_j`` (order 2; ``g_f`` the centroid) and a radius ``r`` bounding
every vertex of its faces from ``c``. A node whose centre is farther than ``accuracy * r`` from
``q`` contributes its Taylor expansion ``grad G(c - q) . a + sum_ij H_ij(c - q) M_ij`` with
``G(x) = -1 / (4 pi |x|)``; nearer nodes are opened, and leaves are summed exactly. ``accuracy``
is Barill's beta (2 by default; larger is more exact and slower). For curved patches the
second-order term is as large as what the expansion leaves out, so the error falls about as
``accuracy ** -2`` (measured on a 5,120-face sphere: at most 0.065, 0.037, 0.0099, 0.0028 at 1.5,
2, 4, 8), small against the 0.5 that separates inside from outside on a closed mesh. A face split into several
references by the builder is counted once, by its first reference.

Everything is float64. The result does not depend on the thread count; the tree is summed in a
fixed order per point.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ..kernels.jit import batch_kernel, inline, parallel_kernel
from ..kernels.tasks import new_counter, next_block, workers
from ._common import BLOCK, TreeSchedule, chunks, owner_references

INV_4PI = 1.0 / (4.0 * np.pi)


class WindingData(NamedTuple):
    """Per binary node: ``center (N, 3)``, ``normal (N, 3)`` (area vector sum), ``moment (N, 9)``
    (row-major ``M``), ``radius (N,)`` (-1 for a node without faces), all float64; ``owned (R,)``
    bool marks the reference that counts each face."""

    center: np.ndarray
    normal: np.ndarray
    moment: np.ndarray
    radius: np.ndarray
    owned: np.ndarray


@inline
def _winding_node(i, first, count, tri, owned, center, normal, moment, radius, area, n_faces):
    """Moments of node ``i`` (see the module docstring); its children are done."""
    cnt = count[i]
    cx = 0.0
    cy = 0.0
    cz = 0.0
    nx = 0.0
    ny = 0.0
    nz = 0.0
    sa = 0.0
    nf = 0
    if cnt > 0:
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for r in range(first[i], first[i] + cnt):
            if not owned[r]:
                continue
            e1x = np.float64(tri[r, 3]) - tri[r, 0]
            e1y = np.float64(tri[r, 4]) - tri[r, 1]
            e1z = np.float64(tri[r, 5]) - tri[r, 2]
            e2x = np.float64(tri[r, 6]) - tri[r, 0]
            e2y = np.float64(tri[r, 7]) - tri[r, 1]
            e2z = np.float64(tri[r, 8]) - tri[r, 2]
            ax = 0.5 * (e1y * e2z - e1z * e2y)
            ay = 0.5 * (e1z * e2x - e1x * e2z)
            az = 0.5 * (e1x * e2y - e1y * e2x)
            ar = np.sqrt(ax * ax + ay * ay + az * az)
            mx = (np.float64(tri[r, 0]) + tri[r, 3] + tri[r, 6]) / 3.0
            my = (np.float64(tri[r, 1]) + tri[r, 4] + tri[r, 7]) / 3.0
            mz = (np.float64(tri[r, 2]) + tri[r, 5] + tri[r, 8]) / 3.0
            nx += ax
            ny += ay
            nz += az
            cx += ar * mx
            cy += ar * my
            cz += ar * mz
            gx += mx
            gy += my
            gz += mz
            sa += ar
            nf += 1
        if nf > 0:
            if sa > 0.0:
                cx /= sa
                cy /= sa
                cz /= sa
            else:
                cx = gx / nf
                cy = gy / nf
                cz = gz / nf
            for a in range(9):
                moment[i, a] = 0.0
            rad = 0.0
            for r in range(first[i], first[i] + cnt):
                if not owned[r]:
                    continue
                e1x = np.float64(tri[r, 3]) - tri[r, 0]
                e1y = np.float64(tri[r, 4]) - tri[r, 1]
                e1z = np.float64(tri[r, 5]) - tri[r, 2]
                e2x = np.float64(tri[r, 6]) - tri[r, 0]
                e2y = np.float64(tri[r, 7]) - tri[r, 1]
                e2z = np.float64(tri[r, 8]) - tri[r, 2]
                a0 = 0.5 * (e1y * e2z - e1z * e2y)
                a1 = 0.5 * (e1z * e2x - e1x * e2z)
                a2 = 0.5 * (e1x * e2y - e1y * e2x)
                d0 = (np.float64(tri[r, 0]) + tri[r, 3] + tri[r, 6]) / 3.0 - cx
                d1 = (np.float64(tri[r, 1]) + tri[r, 4] + tri[r, 7]) / 3.0 - cy
                d2 = (np.float64(tri[r, 2]) + tri[r, 5] + tri[r, 8]) / 3.0 - cz
                moment[i, 0] += a0 * d0
                moment[i, 1] += a0 * d1
                moment[i, 2] += a0 * d2
                moment[i, 3] += a1 * d0
                moment[i, 4] += a1 * d1
                moment[i, 5] += a1 * d2
                moment[i, 6] += a2 * d0
                moment[i, 7] += a2 * d1
                moment[i, 8] += a2 * d2
                for j in range(3):
                    qx = tri[r, 3 * j] - cx
                    qy = tri[r, 3 * j + 1] - cy
                    qz = tri[r, 3 * j + 2] - cz
                    dd = np.sqrt(qx * qx + qy * qy + qz * qz)
                    if dd > rad:
                        rad = dd
            radius[i] = rad
        else:
            radius[i] = -1.0
    else:
        lc = first[i]
        ok0 = radius[lc] >= 0.0
        ok1 = radius[lc + 1] >= 0.0
        if not ok0 and not ok1:
            radius[i] = -1.0
        else:
            gx = 0.0
            gy = 0.0
            gz = 0.0
            for ch in range(lc, lc + 2):
                if radius[ch] < 0.0:
                    continue
                nf += n_faces[ch]
                sa += area[ch]
                nx += normal[ch, 0]
                ny += normal[ch, 1]
                nz += normal[ch, 2]
                cx += area[ch] * center[ch, 0]
                cy += area[ch] * center[ch, 1]
                cz += area[ch] * center[ch, 2]
                gx += n_faces[ch] * center[ch, 0]
                gy += n_faces[ch] * center[ch, 1]
                gz += n_faces[ch] * center[ch, 2]
            if sa > 0.0:
                cx /= sa
                cy /= sa
                cz /= sa
            else:
                cx = gx / nf
                cy = gy / nf
                cz = gz / nf
            for a in range(9):
                moment[i, a] = 0.0
            rad = 0.0
            for ch in range(lc, lc + 2):
                if radius[ch] < 0.0:
                    continue
                s0 = center[ch, 0] - cx
                s1 = center[ch, 1] - cy
                s2 = center[ch, 2] - cz
                for a in range(3):
                    na = normal[ch, a]
                    moment[i, 3 * a] += moment[ch, 3 * a] + na * s0
                    moment[i, 3 * a + 1] += moment[ch, 3 * a + 1] + na * s1
                    moment[i, 3 * a + 2] += moment[ch, 3 * a + 2] + na * s2
                dd = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2) + radius[ch]
                if dd > rad:
                    rad = dd
            radius[i] = rad
    center[i, 0] = cx
    center[i, 1] = cy
    center[i, 2] = cz
    normal[i, 0] = nx
    normal[i, 1] = ny
    normal[i, 2] = nz
    area[i] = sa
    n_faces[i] = nf


@parallel_kernel
def _winding_nodes(first, count, tri, owned, post, sub_start, sub_end, top, center, normal, moment, radius, area,
                   n_faces):
    """Moments of every node: the subtrees of the schedule (``_common.TreeSchedule``) in parallel,
    then the nodes above them."""
    for s in prange(sub_start.shape[0]):
        for k in range(sub_start[s], sub_end[s]):
            _winding_node(post[k], first, count, tri, owned, center, normal, moment, radius, area, n_faces)
    for k in range(top.shape[0]):
        _winding_node(top[k], first, count, tri, owned, center, normal, moment, radius, area, n_faces)


def winding_data(nodes, tri, prim_ids, n_faces: int) -> WindingData:
    """Node moments for the winding number of the tree ``nodes`` (binary) with leaf triangles ``tri``."""
    n = nodes.first.shape[0]
    sch = TreeSchedule(nodes)
    owned = owner_references(prim_ids, n_faces)
    center = np.zeros((n, 3), np.float64)
    normal = np.zeros((n, 3), np.float64)
    moment = np.zeros((n, 9), np.float64)
    radius = np.full(n, -1.0, np.float64)
    area = np.zeros(n, np.float64)
    nf = np.zeros(n, np.int64)
    _winding_nodes(nodes.first, nodes.count, tri, owned, sch.post, sch.sub_start, sch.sub_end, sch.top, center, normal,
                   moment, radius, area, nf)
    return WindingData(center, normal, moment, radius, owned)


@inline
def solid_angle(tri, r, px, py, pz):
    """Signed solid angle of triangle row ``r`` seen from ``p`` (float64); 0 when ``p`` lies in
    its plane (a face seen edge-on, or ``p`` on the face)."""
    ax = np.float64(tri[r, 0]) - px
    ay = np.float64(tri[r, 1]) - py
    az = np.float64(tri[r, 2]) - pz
    bx = np.float64(tri[r, 3]) - px
    by = np.float64(tri[r, 4]) - py
    bz = np.float64(tri[r, 5]) - pz
    cx = np.float64(tri[r, 6]) - px
    cy = np.float64(tri[r, 7]) - py
    cz = np.float64(tri[r, 8]) - pz
    det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    if det == 0.0:
        return 0.0
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb
           + (bx * cx + by * cy + bz * cz) * la)
    return 2.0 * np.arctan2(det, den)


@inline
def winding_one(first, count, tri, center, normal, moment, radius, owned, px, py, pz, beta2, stack):
    """Generalised winding number of the mesh at ``p``; ``beta2`` is ``accuracy ** 2``."""
    w = 0.0
    stack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        i = stack[sp]
        rad = radius[i]
        if rad < 0.0:
            continue
        rx = center[i, 0] - px
        ry = center[i, 1] - py
        rz = center[i, 2] - pz
        d2 = rx * rx + ry * ry + rz * rz
        if d2 > beta2 * rad * rad:
            d = np.sqrt(d2)
            inv3 = 1.0 / (d2 * d)
            inv5 = inv3 / d2
            w1 = (rx * normal[i, 0] + ry * normal[i, 1] + rz * normal[i, 2]) * inv3
            tr = moment[i, 0] + moment[i, 4] + moment[i, 8]
            rmr = (rx * (moment[i, 0] * rx + moment[i, 1] * ry + moment[i, 2] * rz)
                   + ry * (moment[i, 3] * rx + moment[i, 4] * ry + moment[i, 5] * rz)
                   + rz * (moment[i, 6] * rx + moment[i, 7] * ry + moment[i, 8] * rz))
            w += (w1 + tr * inv3 - 3.0 * rmr * inv5) * INV_4PI
            continue
        cnt = count[i]
        if cnt > 0:
            for r in range(first[i], first[i] + cnt):
                if owned[r]:
                    w += solid_angle(tri, r, px, py, pz) * INV_4PI
            continue
        stack[sp] = first[i]
        stack[sp + 1] = first[i] + 1
        sp += 2
    return w


@batch_kernel
def _winding_worker(first, count, tri, center, normal, moment, radius, owned, pts, beta2, n_stack, block, counter,
                    out):
    """One worker of ``_winding_batch``: blocks of points taken from ``counter`` until none is left."""
    n = pts.shape[0]
    stack = np.empty(n_stack, np.int64)
    while True:
        lo, hi = next_block(counter, n, block)
        if lo >= hi:
            break
        for i in range(lo, hi):
            out[i] = winding_one(first, count, tri, center, normal, moment, radius, owned,
                                 pts[i, 0], pts[i, 1], pts[i, 2], beta2, stack)


@parallel_kernel
def _winding_batch(first, count, tri, center, normal, moment, radius, owned, pts, beta2, n_stack, block, out):
    counter = new_counter()
    for _w in prange(workers((pts.shape[0] + block - 1) // block)):
        _winding_worker(first, count, tri, center, normal, moment, radius, owned, pts, beta2, n_stack, block, counter,
                        out)


def winding_numbers(nodes, depth: int, tri, data: WindingData, pts, accuracy: float, progress=None) -> np.ndarray:
    """``(n,)`` float64 winding numbers of the validated points."""
    n = pts.shape[0]
    out = np.empty(n, np.float64)
    n_stack = int(depth) + 2
    for b, e in chunks(n):
        _winding_batch(nodes.first, nodes.count, tri, data.center, data.normal, data.moment, data.radius,
                       data.owned, pts[b:e], float(accuracy) ** 2, n_stack, BLOCK, out[b:e])
        if progress is not None:
            progress("winding_number", e / n)
    return out


PARITY_DIRECTION = np.array([0.5488135, 0.71518937, 0.43255147], np.float32)
"""Direction of the parity rays: not along an axis, a face diagonal or a space diagonal, so that
rays from points of axis-aligned meshes rarely lie in a face's plane (a face seen edge-on is
skipped; the tie rule handles edges and vertices exactly)."""
