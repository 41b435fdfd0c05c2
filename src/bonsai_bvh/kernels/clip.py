"""Splitting a reference at an axis-aligned plane: the exact bounds of the two parts of its triangle.

The triangle's polygon is clipped at the plane ``x[axis] = p`` by walking its three edges (each
vertex goes to the side(s) it lies on, each edge crossing the plane adds its intersection point
to both sides), as Embree's ``splitTriangle`` does. Each side's bounds are then intersected with
the reference's current box, so a reference can be split again deeper down and its parts never
grow beyond it (nor beyond the triangle's box).

Vertices are float32 and enter the bounds exactly; intersection points are computed in float64 and
rounded outwards to float32 with room to spare (``round_down`` / ``round_up``): a part's box always
contains the true part of the triangle, so no ray that hits the triangle can miss every part's box.
``clip_box`` works on scalars (the SBVH's spatial binning calls it per bin); ``split_reference`` is
the same for a mesh face and a box given as arrays.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

INF32 = np.float32(np.inf)


ROUND_REL = np.float32(2.0 ** -22)
ROUND_MAG = np.float32(2.0 ** -44)
ROUND_ABS = np.float32(2.0 ** -126)


@kernel
def round_down(x, mag):
    """A float32 below the float64 ``x`` with room to spare (conservative rounding).

    ``x`` is a crossing point computed in float64 from float32 vertices of magnitude at most
    ``mag``, so its error is far below ``mag 2^-48``; ``float32(x)`` is within half an ulp of it.
    Subtracting ``|f| 2^-22`` (at least two ulps), ``mag 2^-44`` (the float64 error, also where
    cancellation makes ``x`` much smaller than the vertices) and the smallest normal (zero and
    subnormals) leaves at least one float32 ulp to spare. A few flops: ``np.nextafter`` is a libm
    call of about 18 ns, and a clip needs a dozen."""
    f = np.float32(x)
    return f - (abs(f) * ROUND_REL + mag * ROUND_MAG + ROUND_ABS)


@kernel
def round_up(x, mag):
    """A float32 above the float64 ``x`` with room to spare (see ``round_down``)."""
    f = np.float32(x)
    return f + (abs(f) * ROUND_REL + mag * ROUND_MAG + ROUND_ABS)


@kernel
def tri_coords(vertices, faces, fc):
    """The nine float32 coordinates of triangle ``fc``."""
    i0, i1, i2 = faces[fc, 0], faces[fc, 1], faces[fc, 2]
    return (vertices[i0, 0], vertices[i0, 1], vertices[i0, 2], vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2])


@kernel
def _mag(a, b, c):
    return max(abs(a), max(abs(b), abs(c)))


@kernel
def clip_box(x0, y0, z0, x1, y1, z1, x2, y2, z2, axis, p, l0, l1, l2, h0, h1, h2):
    """Split the reference with box ``l, h`` of the triangle ``(x0 .. z2)`` at ``x[axis] = p``.

    Scalars in and out, no allocation: the triangle's polygon is clipped at the plane (each vertex goes to its side(s), each edge crossing
    the plane adds its intersection point, computed in float64, to both), each side's bounds are
    intersected with the reference's box and clamped to the plane. Vertices are float32 already
    and enter exactly; crossing points are rounded outwards (``round_down`` / ``round_up``).
    Returns ``(left_ok, right_ok, left box (6 floats), right box (6 floats))``.
    """
    pd = np.float64(p)
    al0 = al1 = al2 = INF32
    ah0 = ah1 = ah2 = -INF32
    bl0 = bl1 = bl2 = INF32
    bh0 = bh1 = bh2 = -INF32
    ql0 = ql1 = ql2 = np.inf
    qh0 = qh1 = qh2 = -np.inf
    for k in range(3):
        if k == 0:
            a0, a1, a2, b0, b1, b2 = x0, y0, z0, x1, y1, z1
        elif k == 1:
            a0, a1, a2, b0, b1, b2 = x1, y1, z1, x2, y2, z2
        else:
            a0, a1, a2, b0, b1, b2 = x2, y2, z2, x0, y0, z0
        if axis == 0:
            av, bv = a0, b0
        elif axis == 1:
            av, bv = a1, b1
        else:
            av, bv = a2, b2
        if av <= p:
            al0 = min(al0, a0)
            al1 = min(al1, a1)
            al2 = min(al2, a2)
            ah0 = max(ah0, a0)
            ah1 = max(ah1, a1)
            ah2 = max(ah2, a2)
        if av >= p:
            bl0 = min(bl0, a0)
            bl1 = min(bl1, a1)
            bl2 = min(bl2, a2)
            bh0 = max(bh0, a0)
            bh1 = max(bh1, a1)
            bh2 = max(bh2, a2)
        if (av < p and bv > p) or (av > p and bv < p):
            t = (pd - np.float64(av)) / (np.float64(bv) - np.float64(av))
            q0 = np.float64(a0) + t * (np.float64(b0) - np.float64(a0))
            q1 = np.float64(a1) + t * (np.float64(b1) - np.float64(a1))
            q2 = np.float64(a2) + t * (np.float64(b2) - np.float64(a2))
            ql0 = min(ql0, q0)
            ql1 = min(ql1, q1)
            ql2 = min(ql2, q2)
            qh0 = max(qh0, q0)
            qh1 = max(qh1, q1)
            qh2 = max(qh2, q2)
    if ql0 <= qh0:  # crossing points: rounded outwards, on both sides
        m0 = _mag(x0, x1, x2)
        m1 = _mag(y0, y1, y2)
        m2 = _mag(z0, z1, z2)
        r0 = round_down(ql0, m0)
        r1 = round_down(ql1, m1)
        r2 = round_down(ql2, m2)
        r3 = round_up(qh0, m0)
        r4 = round_up(qh1, m1)
        r5 = round_up(qh2, m2)
        al0 = min(al0, r0)
        al1 = min(al1, r1)
        al2 = min(al2, r2)
        ah0 = max(ah0, r3)
        ah1 = max(ah1, r4)
        ah2 = max(ah2, r5)
        bl0 = min(bl0, r0)
        bl1 = min(bl1, r1)
        bl2 = min(bl2, r2)
        bh0 = max(bh0, r3)
        bh1 = max(bh1, r4)
        bh2 = max(bh2, r5)
    L0 = max(al0, l0)
    L1 = max(al1, l1)
    L2 = max(al2, l2)
    L3 = min(ah0, h0)
    L4 = min(ah1, h1)
    L5 = min(ah2, h2)
    R0 = max(bl0, l0)
    R1 = max(bl1, l1)
    R2 = max(bl2, l2)
    R3 = min(bh0, h0)
    R4 = min(bh1, h1)
    R5 = min(bh2, h2)
    if axis == 0:
        L3 = min(L3, p)
        R0 = max(R0, p)
    elif axis == 1:
        L4 = min(L4, p)
        R1 = max(R1, p)
    else:
        L5 = min(L5, p)
        R2 = max(R2, p)
    left_ok = L0 <= L3 and L1 <= L4 and L2 <= L5
    right_ok = R0 <= R3 and R1 <= R4 and R2 <= R5
    return left_ok, right_ok, L0, L1, L2, L3, L4, L5, R0, R1, R2, R3, R4, R5


@kernel
def split_face_box(vertices, faces, face, axis, p, l0, l1, l2, h0, h1, h2, out):
    """``clip_box`` for triangle ``face`` of the mesh and the reference box ``l, h`` (scalars):
    writes ``out[0]`` (the part below, ``x <= p``) and ``out[1]`` (above) as 6 floats each (lower
    xyz, upper xyz) and returns ``(left_ok, right_ok)``."""
    x0, y0, z0, x1, y1, z1, x2, y2, z2 = tri_coords(vertices, faces, face)
    lok, rok, a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5 = clip_box(
        x0, y0, z0, x1, y1, z1, x2, y2, z2, axis, p, l0, l1, l2, h0, h1, h2)
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4], out[0, 5] = a0, a1, a2, a3, a4, a5
    out[1, 0], out[1, 1], out[1, 2], out[1, 3], out[1, 4], out[1, 5] = b0, b1, b2, b3, b4, b5
    return lok, rok


@kernel
def split_reference(vertices, faces, face, axis, p, ref_lo, ref_hi, out):
    """:func:`split_face_box` for a reference box given as two ``(3,)`` float32 arrays."""
    return split_face_box(vertices, faces, face, axis, p, ref_lo[0], ref_lo[1], ref_lo[2], ref_hi[0], ref_hi[1],
                          ref_hi[2], out)
