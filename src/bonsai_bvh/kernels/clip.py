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
def _vertex(vertices, i, axis):
    x = np.float64(vertices[i, 0])
    y = np.float64(vertices[i, 1])
    z = np.float64(vertices[i, 2])
    return x, y, z, (x if axis == 0 else (y if axis == 1 else z))


@kernel
def _side_box(lx, ly, lz, hx, hy, hz, s, axis, p, ref_lo, ref_hi, out):
    """Write one part's box (float64 bounds, rounded outwards, clipped to the reference box and to
    its side of the plane) into ``out[s]``; returns whether it is non-empty."""
    lo = (lx, ly, lz)
    hi = (hx, hy, hz)
    ok = True
    for c in range(3):
        if lo[c] > hi[c]:  # no vertex on this side
            out[s, c] = F32_INF
            out[s, 3 + c] = -F32_INF
            ok = False
            continue
        l32 = max(_down(lo[c]), ref_lo[c])
        h32 = min(_up(hi[c]), ref_hi[c])
        if c == axis:
            if s == 0:
                h32 = min(h32, p)
            else:
                l32 = max(l32, p)
        out[s, c] = l32
        out[s, 3 + c] = h32
        if l32 > h32:
            ok = False
    return ok


@kernel
def split_reference(vertices, faces, face, axis, p, ref_lo, ref_hi, out):
    """Split the reference of triangle ``face`` with box ``ref_lo, ref_hi`` (two ``(3,)`` float32
    arrays) at ``x[axis] = p`` (float32).

    Writes ``out[0]`` (the part below, ``x <= p``) and ``out[1]`` (above) as 6 floats each
    (lower xyz, upper xyz). Returns ``(left_ok, right_ok)``: whether each part is non-empty.
    (Scalar accumulators: no allocation per call.)
    """
    inf = np.inf
    l0x = l0y = l0z = inf  # part below
    h0x = h0y = h0z = -inf
    l1x = l1y = l1z = inf  # part above
    h1x = h1y = h1z = -inf
    pd = np.float64(p)
    for k in range(3):
        ax, ay, az, av = _vertex(vertices, faces[face, k], axis)
        bx, by, bz, bv = _vertex(vertices, faces[face, (k + 1) % 3], axis)
        # the vertex goes to the side(s) it lies on
        if av <= pd:
            l0x, l0y, l0z = min(l0x, ax), min(l0y, ay), min(l0z, az)
            h0x, h0y, h0z = max(h0x, ax), max(h0y, ay), max(h0z, az)
        if av >= pd:
            l1x, l1y, l1z = min(l1x, ax), min(l1y, ay), min(l1z, az)
            h1x, h1y, h1z = max(h1x, ax), max(h1y, ay), max(h1z, az)
        # an edge crossing the plane adds its intersection point to both sides
        if (av < pd and bv > pd) or (av > pd and bv < pd):
            t = (pd - av) / (bv - av)
            qx = pd if axis == 0 else ax + t * (bx - ax)
            qy = pd if axis == 1 else ay + t * (by - ay)
            qz = pd if axis == 2 else az + t * (bz - az)
            l0x, l0y, l0z = min(l0x, qx), min(l0y, qy), min(l0z, qz)
            h0x, h0y, h0z = max(h0x, qx), max(h0y, qy), max(h0z, qz)
            l1x, l1y, l1z = min(l1x, qx), min(l1y, qy), min(l1z, qz)
            h1x, h1y, h1z = max(h1x, qx), max(h1y, qy), max(h1z, qz)
    left_ok = _side_box(l0x, l0y, l0z, h0x, h0y, h0z, 0, axis, p, ref_lo, ref_hi, out)
    right_ok = _side_box(l1x, l1y, l1z, h1x, h1y, h1z, 1, axis, p, ref_lo, ref_hi, out)
    return left_ok, right_ok
