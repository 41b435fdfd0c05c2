"""Splitting a reference at an axis-aligned plane: the exact bounds of the two parts of its triangle.

The triangle's polygon is clipped at the plane ``x[axis] = p`` by walking its three edges (each
vertex goes to the side(s) it lies on, each edge crossing the plane adds its intersection point
to both sides), as Embree's ``splitTriangle`` does. Each side's bounds are then intersected with
the reference's current box, so a reference can be split again deeper down and its parts never
grow beyond it (nor beyond the triangle's box).

Intersection points are computed in float64 and each side's bounds are rounded outwards to float32
with one ulp to spare: a part's box always contains the true part of the triangle, so no ray that
hits the triangle can miss every part's box.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

F32_INF = np.float32(np.inf)


@kernel
def _down(x):
    f = np.float32(x)
    if f > x:
        f = np.nextafter(f, -F32_INF)
    return np.nextafter(f, -F32_INF)


@kernel
def _up(x):
    f = np.float32(x)
    if f < x:
        f = np.nextafter(f, F32_INF)
    return np.nextafter(f, F32_INF)


@kernel
def split_reference(vertices, faces, face, axis, p, ref_lo, ref_hi, out):
    """Split the reference of triangle ``face`` with box ``ref_lo, ref_hi`` (two ``(3,)`` float32
    arrays) at ``x[axis] = p`` (float32).

    Writes ``out[0]`` (the part below, ``x <= p``) and ``out[1]`` (above) as 6 floats each
    (lower xyz, upper xyz). Returns ``(left_ok, right_ok)``: whether each part is non-empty.
    """
    lo = np.empty((2, 3), np.float64)
    hi = np.empty((2, 3), np.float64)
    for s in range(2):
        for c in range(3):
            lo[s, c] = np.inf
            hi[s, c] = -np.inf
    pd = np.float64(p)
    for k in range(3):
        ia = faces[face, k]
        ib = faces[face, (k + 1) % 3]
        a0 = np.float64(vertices[ia, 0])
        a1 = np.float64(vertices[ia, 1])
        a2 = np.float64(vertices[ia, 2])
        b0 = np.float64(vertices[ib, 0])
        b1 = np.float64(vertices[ib, 1])
        b2 = np.float64(vertices[ib, 2])
        av = a0 if axis == 0 else (a1 if axis == 1 else a2)
        bv = b0 if axis == 0 else (b1 if axis == 1 else b2)
        # the vertex goes to the side(s) it lies on
        if av <= pd:
            lo[0, 0] = min(lo[0, 0], a0)
            lo[0, 1] = min(lo[0, 1], a1)
            lo[0, 2] = min(lo[0, 2], a2)
            hi[0, 0] = max(hi[0, 0], a0)
            hi[0, 1] = max(hi[0, 1], a1)
            hi[0, 2] = max(hi[0, 2], a2)
        if av >= pd:
            lo[1, 0] = min(lo[1, 0], a0)
            lo[1, 1] = min(lo[1, 1], a1)
            lo[1, 2] = min(lo[1, 2], a2)
            hi[1, 0] = max(hi[1, 0], a0)
            hi[1, 1] = max(hi[1, 1], a1)
            hi[1, 2] = max(hi[1, 2], a2)
        # an edge crossing the plane adds its intersection point to both sides
        if (av < pd and bv > pd) or (av > pd and bv < pd):
            t = (pd - av) / (bv - av)
            q0 = a0 + t * (b0 - a0)
            q1 = a1 + t * (b1 - a1)
            q2 = a2 + t * (b2 - a2)
            if axis == 0:
                q0 = pd
            elif axis == 1:
                q1 = pd
            else:
                q2 = pd
            for s in range(2):
                lo[s, 0] = min(lo[s, 0], q0)
                lo[s, 1] = min(lo[s, 1], q1)
                lo[s, 2] = min(lo[s, 2], q2)
                hi[s, 0] = max(hi[s, 0], q0)
                hi[s, 1] = max(hi[s, 1], q1)
                hi[s, 2] = max(hi[s, 2], q2)
    left_ok = True
    right_ok = True
    for s in range(2):
        ok = True
        for c in range(3):
            if lo[s, c] > hi[s, c]:  # no vertex on this side
                ok = False
                out[s, c] = F32_INF
                out[s, 3 + c] = -F32_INF
                continue
            l32 = max(_down(lo[s, c]), ref_lo[c])
            h32 = min(_up(hi[s, c]), ref_hi[c])
            if c == axis:
                if s == 0:
                    h32 = min(h32, p)
                else:
                    l32 = max(l32, p)
            out[s, c] = l32
            out[s, 3 + c] = h32
            if l32 > h32:
                ok = False
        if s == 0:
            left_ok = ok
        else:
            right_ok = ok
    return left_ok, right_ok
