"""The SIMD tracer (``traversal/vector.py`` over ``layouts/packed.py``) gives the scalar tracer's
answers bit for bit, and the same work per ray, on every builder, width, generated and real scene,
and on degenerate rays; and both equal the triangle test on every triangle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numba import njit
from conftest import grid_mesh, mixed_mesh, rays_at, scene_path, triangle_soup
from reference import brute_force_closest

import bonsai_bvh
from bonsai_bvh.kernels.simd import splat8f, vget
from bonsai_bvh.traversal.packet import (_corner_max, _corner_min, coherent, packet_count, packet_lanes, run_lanes,
                                         sign_split)

METHODS = bonsai_bvh.methods()
DATA = Path(__file__).resolve().parent / "data"


def same(bvh, o, d, width, **kw):
    a = bvh.intersect(o, d, width=width, tracer="scalar", **kw)
    b = bvh.intersect(o, d, width=width, tracer="simd", **kw)
    for x, y, name in zip((a.t, a.face, a.u, a.v), (b.t, b.face, b.u, b.v), "t face u v".split()):
        np.testing.assert_array_equal(y, x, err_msg=f"{name}, width {width}")
    np.testing.assert_array_equal(bvh.occluded(o, d, width=width, tracer="simd", **kw),
                                  bvh.occluded(o, d, width=width, tracer="scalar", **kw))
    for any_hit in (False, True):
        s1 = bvh.traversal_stats(o, d, width=width, tracer="scalar", any_hit=any_hit, **kw)
        s2 = bvh.traversal_stats(o, d, width=width, tracer="simd", any_hit=any_hit, **kw)
        np.testing.assert_array_equal(s2["node_visits"], s1["node_visits"])
        np.testing.assert_array_equal(s2["triangle_tests"], s1["triangle_tests"])
    return b


MESHES = {"soup": lambda: triangle_soup(1500, seed=3), "grid": lambda: grid_mesh(20, 20), "mixed": mixed_mesh}


@pytest.fixture(scope="module", params=list(MESHES))
def mesh(request):
    v, f = MESHES[request.param]()
    o, d = rays_at(v, 600, seed=7)
    return v, f, o, d, brute_force_closest(v, f, o, d)


@pytest.mark.parametrize("method", METHODS)
def test_simd_equals_scalar_on_every_builder(method, mesh):
    v, f, o, d, ref = mesh
    for max_leaf in (1, 7, 8):  # leaves of 1..8 triangles: full and partial blocks of 4
        bvh = bonsai_bvh.build(v, f, method=method, max_leaf_size=max_leaf)
        for width in (4, 8):
            hits = same(bvh, o, d, width)
            np.testing.assert_array_equal(hits.face, ref[1])
            np.testing.assert_array_equal(hits.t, ref[0])


def test_large_leaves_and_bounds():
    v, f = triangle_soup(3000, seed=12)
    o, d = rays_at(v, 800, seed=2)
    bvh = bonsai_bvh.build(v, f, method="sweep", max_leaf_size=64, traversal_cost=30.0)
    assert bvh.nodes.count.max() > 16
    rng = np.random.default_rng(1)
    for width in (4, 8):
        same(bvh, o, d, width)
        same(bvh, o, d, width, t_min=(rng.random(len(o)) * 5).astype(np.float32),
             t_max=(rng.random(len(o)) * 20).astype(np.float32))
        same(bvh, o, d, width, t_min=-np.inf)


def test_degenerate_rays():
    """Axis-aligned directions (zero components: infinite inverses), rays in a face plane, origins on
    faces, edges and vertices of a flat grid, either direction, with [0, 0] intervals too."""
    v, f = grid_mesh(12, 12, z_amp=0.0)
    v[:, 2] = 0
    bvh = bonsai_bvh.build(v, f, method="binned")
    rng = np.random.default_rng(4)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    pts = np.concatenate([v, (v[f[:, 0]] + v[f[:, 1]]) / 2, v[f].mean(1), rng.random((100, 3)) * [1, 1, 0]])
    pts = pts.astype(np.float32)
    o = np.repeat(pts, 6, axis=0)
    d = np.tile(axes, (len(pts), 1))
    o2 = (pts + np.float32([0, 0, 0.5])).astype(np.float32)
    d2 = np.column_stack([rng.standard_normal(len(pts)), rng.standard_normal(len(pts)), np.zeros(len(pts))])
    for width in (4, 8):
        for oo, dd in ((o, d), (o2, d2.astype(np.float32)), (pts, rng.standard_normal((len(pts), 3)).astype(np.float32))):
            same(bvh, oo, dd, width)
            same(bvh, oo, dd, width, t_min=0.0, t_max=0.0)
    ref = brute_force_closest(v, f, o, d)
    np.testing.assert_array_equal(bvh.intersect(o, d, width=8).face, ref[1])


@pytest.mark.parametrize("name", ["bathroom_corner", "sibenik.ply.gz"])
def test_real_scenes(name):
    path = DATA / "bathroom_corner.ply.gz" if name == "bathroom_corner" else scene_path(name)
    mesh = bonsai_bvh.load_mesh(path)
    from bonsai_bvh.rays import frame_scene, random_rays, secondary_rays

    lo, hi = mesh.bounds()
    o, d = frame_scene(lo, hi, 48, 48).rays()
    ro, rd = random_rays(lo, hi, 1500, np.random.default_rng(3))
    for method in ("bonsais", "sbvh"):
        bvh = bonsai_bvh.build(mesh, method=method)
        h = bvh.intersect(o, d)
        so, sd, _ = secondary_rays(bvh.vertices, bvh.faces, o, d, h, np.random.default_rng(5),
                                   offset=1e-4 * float(np.linalg.norm(hi - lo)))
        for width in (4, 8):
            same(bvh, o, d, width)
            same(bvh, ro, rd, width)
            same(bvh, so, sd, width, t_max=0.1 * float(np.linalg.norm(hi - lo)))


def test_tracer_argument():
    v, f = triangle_soup(50, seed=1)
    bvh = bonsai_bvh.build(v, f)
    o, d = np.zeros((1, 3)), np.ones((1, 3))
    with pytest.raises(ValueError, match="tracer must be one of"):
        bvh.intersect(o, d, tracer="fast")
    with pytest.raises(ValueError, match="tracer='simd' traces widths 4 and 8"):
        bvh.occluded(o, d, width=2, tracer="simd")
    phases = bonsai_bvh.build(v, f).prepare(8)
    assert set(phases) == {"collapse (width 8)", "pack (width 8)"}


@njit(cache=False)
def _coherent(d, b, e):
    lr = np.empty(64, np.int64)
    return coherent(d, lr, run_lanes(b, e, lr))


@pytest.mark.parametrize("method", ["binned", "bonsais", "sbvh"])
def test_packets_give_the_single_ray_hits(method):
    """Coherent runs of camera rays traced as packets (``traversal/packet.py``), incoherent ones and
    rays with zero direction components ray by ray: the same hits either way, bit for bit."""
    from bonsai_bvh.rays import Camera

    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method=method)
    cams = [Camera(eye=(0, 15, -45), target=(0, 2, 0), width=64, height=48, fov=8),
            Camera(eye=(30, 5, 30), target=(0, 0, 0), width=64, height=40, fov=6),
            Camera(eye=(0, 40, 0.01), target=(0, 0, 0), width=64, height=64, fov=6)]  # looking straight down
    rng = np.random.default_rng(0)
    for cam in cams:
        o, d = cam.rays()
        for b in range(0, len(d), 96):  # zero components in every third run of 32: those go ray by ray
            d[b:b + 32:7, 0] = 0
        packets = [_coherent(d, b, min(len(d), b + 32)) for b in range(0, len(d), 32)]
        # checked after the zeroing (before it, every run held a zero and no packet was traced)
        assert len(packets) // 4 < sum(packets) < len(packets), "the test should trace packets and single rays"
        t_max = np.where(rng.random(len(o)) < 0.2, np.float32(30.0), np.float32(np.inf)).astype(np.float32)
        for kw in ({}, {"t_max": t_max}, {"t_min": np.float32(20.0)}):
            a = bvh.intersect(o, d, width=8, packets=False, **kw)
            b = bvh.intersect(o, d, width=8, packets=True, **kw)
            for x, y in zip((a.t, a.face, a.u, a.v), (b.t, b.face, b.u, b.v)):
                np.testing.assert_array_equal(y, x)
            assert (a.face >= 0).mean() > 0.2
    ref = brute_force_closest(v, f, o, d)
    np.testing.assert_array_equal(bvh.intersect(o, d, packets=True, width=8).face, ref[1])


def _packet_targets():
    """A height field on the integer grid (integer heights) and runs of 32 rays aimed exactly at
    points of it, eighths of a cell apart: along the cells' edges (vertices every 8th ray), along
    their shared diagonals, and across their interiors; every ray of a run has one direction, so
    each run is a coherent packet whose groups of 8 mostly meet the same leaves (the packets'
    group leaf test; a vertex or an edge point gives an edge function exactly 0)."""
    n = 12
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    z = ((i * 7 + j * 3) % 3).astype(np.float32)
    v = np.stack([i, j, z], -1).reshape(-1, 3).astype(np.float32)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]).astype(np.int32)

    def height(x, y):  # the surface at (x, y), exact for eighths along edges and diagonals
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = x - x0, y - y0
        za, zb, zc, zd = z[x0, y0], z[x0 + 1, y0], z[x0 + 1, y0 + 1], z[x0, y0 + 1]
        lower = fx >= fy  # triangle (a, b, c) below the diagonal, (a, c, d) above
        return np.where(lower, za + (zb - za) * fx + (zc - zb) * fy, za + (zc - zd) * fx + (zd - za) * fy)

    k = np.arange(32) / 8.0
    pts = []
    for row in range(1, n - 5, 3):
        pts.append(np.stack([row + k, np.full(32, row), np.zeros(32)], -1))  # along an edge line
        pts.append(np.stack([row + k, row + k, np.zeros(32)], -1))  # along the diagonals
        pts.append(np.stack([row + k, np.full(32, row + 0.5), np.zeros(32)], -1))  # across cells
    pts = np.concatenate(pts)
    pts[:, 2] = height(pts[:, 0], pts[:, 1])
    return v, f, pts.astype(np.float32)


@pytest.mark.parametrize("method", ["binned", "bonsais", "sbvh"])
def test_packets_through_vertices_edges_and_mixed_axes(method):
    """Packets whose rays pass exactly through vertices and edges (the group leaf test hands those
    lanes to the float64 test, as the single-ray test does), bounded exactly at their hits
    (``t_max = t``, ``t_min = t``: closed intervals), and runs whose rays alternate between two
    dominant axes within one group of 8 (the rays then test leaves one by one): the single-ray
    hits bit for bit, and the brute-force faces."""
    v, f, pts = _packet_targets()
    bvh = bonsai_bvh.build(v, f, method=method)
    d1 = np.array([0.125, 0.0625, -1.0], np.float32)
    o1 = pts - np.float32(10.0) * d1  # exact: each ray reaches its point at t = 10
    # dominant axis z or x, alternating ray by ray (|dx| = 1 +- 2^-8 against |dz| = 1)
    s = np.where(np.arange(len(pts)) % 2 == 0, 1, -1).astype(np.float32)
    d2 = np.stack([np.float32(1.0) + s * np.float32(2.0 ** -8), np.full(len(pts), 0.0625, np.float32),
                   np.full(len(pts), -1.0, np.float32)], -1).astype(np.float32)
    o2 = (pts - np.float32(4.0) * d2).astype(np.float32)
    for o, d in ((o1, np.broadcast_to(d1, o1.shape).copy()), (o2, d2)):
        assert all(_coherent(d, b, b + 32) for b in range(0, len(d), 32))
        a = bvh.intersect(o, d, width=8, packets=False)
        assert (a.face >= 0).all()
        ref = brute_force_closest(v, f, o, d)
        np.testing.assert_array_equal(a.face, ref[1])
        for kw in ({}, {"t_max": a.t}, {"t_min": a.t}, {"t_max": np.nextafter(a.t, np.float32(0))}):
            x = bvh.intersect(o, d, width=8, packets=False, **kw)
            y = bvh.intersect(o, d, width=8, packets=True, **kw)
            for p, q, name in zip((x.t, x.face, x.u, x.v), (y.t, y.face, y.u, y.v), "t face u v".split()):
                np.testing.assert_array_equal(q, p, err_msg=f"{name} {kw.keys()}")
        assert (bvh.intersect(o, d, width=8, packets=True, t_max=a.t).face == a.face).all()


@njit(cache=False)
def _split(d, b, e):
    lr = np.empty(64, np.int64)
    return sign_split(lr, run_lanes(b, e, lr), d)


def _bits(lanes):
    """The int64 lane mask of ``lanes`` (lane 63 is the sign bit)."""
    return int(np.int64(np.uint64(sum(1 << j for j in lanes)).view(np.int64)))


def test_a_packet_is_split_at_a_sign_change_and_only_coherent_sides_are_packets():
    """``packet.sign_split`` of a packet that is not coherent: the lanes with its first ray's
    direction signs and the rest, each only with ``MIN_RUN`` rays or more, neither when all share
    one sign pattern (a zero component, a wide spread); and ``closest_packet`` refuses lanes that
    are not coherent, writing nothing, so that they go ray by ray."""
    from bonsai_bvh.traversal import packet

    n = 32
    base = np.stack([np.linspace(0.05, 0.1, n), np.full(n, 0.2), np.full(n, 1.0)], -1).astype(np.float32)
    assert _coherent(base, 0, n)
    for cut, first in ((12, True), (3, False)):
        d = base.copy()
        d[:cut, 0] *= -1
        assert not _coherent(d, 0, n)
        assert _split(d, 0, n) == ((_bits(range(cut)) if first else 0), _bits(range(cut, n)))
    d = base.copy()
    d[::3, 0] *= -1  # sides interleaved, as a tile's rows across a sign change give them
    assert _split(d, 0, n) == (_bits(range(0, n, 3)), _bits(j for j in range(n) if j % 3))
    zero = base.copy()
    zero[:, 0] = 0
    wide = base.copy()
    wide[:, 0] = np.linspace(0.01, 5.0, n)  # one sign, a wide spread
    for d in (zero, wide):
        assert not _coherent(d, 0, n) and _split(d, 0, n) == (0, 0)
    # closest_packet's own check: the refused lanes' outputs untouched
    v, f = triangle_soup(50, seed=1)
    bvh = bonsai_bvh.build(v, f, method="bonsais")
    data = bvh._packed(8)
    from bonsai_bvh.traversal.vector import ray_scratch
    from bonsai_bvh.traversal.wide import stack_size
    n_stack = stack_size(data.depth, 8)
    o = np.zeros((n, 3), np.float32)
    t0, t1 = np.zeros(n, np.float32), np.full(n, np.inf, np.float32)
    scratch = ray_scratch.py_func(n_stack)
    st_slot, o_near, o_far, *extra, lr = packet.packet_scratch.py_func(n_stack)
    for d, ok in ((base, True), (zero, False), (wide, False), (-base, True)):
        out = (np.full(n, 7, np.float32), np.full(n, 7, np.int32), np.full(n, 7, np.float32), np.full(n, 7, np.float32))
        sel = run_lanes.py_func(0, n, lr)
        st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = scratch
        entries, _ = packet.closest_packet(data.nodes, data.blocks, 8, o, d, t0, t1, lr, sel, *out, st_node, st_cnt,
                                           st_slot, st_t, dist, hd, hc, hn, hs, o_near, o_far, rk, *extra)
        assert (entries >= 0) == ok
        if not ok:
            assert all((x == 7).all() for x in out)


@njit(cache=False)
def _cover(n, row):
    """How often each ray is in a packet of ``packet_count(n, row)``, each packet's lane mask, the
    number of tiles and the lanes without a ray that name one."""
    n_tiles, per_row, tiled, n_packets = packet_count(n, row)
    lr = np.empty(64, np.int64)
    seen = np.zeros(n, np.int64)
    masks = np.zeros(n_packets, np.int64)
    stray = 0  # lanes without a ray that name one
    for p in range(n_packets):
        sel = packet_lanes(p, n, row, n_tiles, per_row, tiled, lr)
        masks[p] = sel
        for j in range(64):
            if (sel >> j) & 1:
                seen[lr[j]] += 1
            elif lr[j] != -1:
                stray += 1
    return seen, masks, n_tiles, stray


def test_row_width_finds_an_image_and_tiles_cover_every_ray_once():
    """``packet.row_width`` finds a camera's row length (odd sizes, several cameras one after the
    other) and refuses scattered rays, rows shorter than a tile, fewer rows than a tile's
    (``TILE_H``) and a single row; the tiles and the runs after them (``packet_count``,
    ``packet_lanes``) hold every ray exactly once, a tile's rows in its groups of 8."""
    from bonsai_bvh.rays import Camera
    from bonsai_bvh.traversal.packet import TILE_H, row_width

    def cam(w, h, eye=(0, 15, -45), fov=8):
        return Camera(eye=eye, target=(0, 2, 0), width=w, height=h, fov=fov).rays()[1]

    assert TILE_H == 8
    for w, h in ((64, 48), (61, 23), (8, 9), (200, 8), (512, 13)):
        assert row_width(cam(w, h)) == w, (w, h)
    two = np.concatenate([cam(40, 12), cam(40, 12, eye=(30, 5, 30), fov=30)])
    assert row_width(two) == 40
    rng = np.random.default_rng(0)
    assert row_width(rng.standard_normal((4000, 3)).astype(np.float32)) == 0
    for w, h in ((7, 23), (64, 7), (3000, 1)):
        assert row_width(cam(w, h)) == 0, (w, h)
    same_dir = np.tile(np.float32([[0.1, 0.2, 1.0]]), (500, 1))
    assert row_width(same_dir) == 0
    for n, row in ((61 * 23, 61), (64 * 48, 64), (61 * 23 + 5, 61), (1000, 0), (40, 8), (64 * 8, 64)):
        seen, masks, n_tiles, stray = _cover(n, row)
        assert (seen == 1).all() and stray == 0, (n, row)
        if row:
            assert n_tiles == (n // row // TILE_H) * -(-row // 8)
            full = _bits(j for g in range(TILE_H) for j in range(8 * g, 8 * g + min(8, row)))
            assert masks[0] == (full if n_tiles else _bits(range(min(n, 32))))
        if row == 61:  # 61 = 7 x 8 + 5
            assert masks[7] == _bits(j for g in range(TILE_H) for j in range(8 * g, 8 * g + 5))


def test_image_layout_finds_rows_that_start_inside_the_first_row():
    """``packet.image_layout`` gives ``(0, W)`` for a whole camera's rays, and for a slice that
    starts inside a row (a Dask chunk, a caller's slicing) where the cut row ends and ``W``; a
    slice that starts one ray before a row's end is found one row later; scattered rays give
    ``(0, 0)``. The tiles after the cut row give the single rays' hits."""
    from bonsai_bvh.rays import Camera
    from bonsai_bvh.traversal.packet import image_layout, row_width

    o, d = Camera(eye=(0, 15, -45), target=(0, 2, 0), width=61, height=40, fov=8).rays()
    assert image_layout(d) == (0, 61)
    for k in (2, 5, 30, 59, 61, 61 * 3 + 7):
        assert row_width(d[k:]) == (61 if k % 61 == 0 else 0), k  # a slice from a row's start is an image
        assert image_layout(d[k:]) == ((61 - k % 61) % 61, 61), k
    assert image_layout(d[60:]) == (62, 61)  # the cut row is one ray: found at the next row's end
    rng = np.random.default_rng(5)
    assert image_layout(rng.standard_normal((4000, 3)).astype(np.float32)) == (0, 0)
    assert image_layout(d[:100]) == (0, 0)  # fewer rows than a tile's
    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method="bonsais")
    for k in (0, 7, 200):
        a = bvh.intersect(o[k:], d[k:], width=8, packets=False)
        b = bvh.intersect(o[k:], d[k:], width=8, packets=True)
        for x, y in zip((a.t, a.face, a.u, a.v), (b.t, b.face, b.u, b.v)):
            np.testing.assert_array_equal(y, x)
    assert (b.face >= 0).mean() > 0.2


@pytest.mark.parametrize("method", ["bonsais", "sbvh"])
def test_tiled_packets_give_the_single_ray_hits(method, monkeypatch):
    """Images whose width is not a multiple of 8 nor their height of 8 (narrow last tiles, rows
    left over for runs), traced in chunks of whole bands of rows (``traversal.CHUNK`` made small),
    with per-ray intervals: the single-ray hits bit for bit, and brute force's faces."""
    from bonsai_bvh import traversal
    from bonsai_bvh.rays import Camera
    from bonsai_bvh.traversal.packet import row_width

    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method=method)
    rng = np.random.default_rng(2)
    for w, h, eye in ((61, 23, (0, 15, -45)), (37, 30, (30, 5, 30)), (64, 40, (0, 40, 0.01))):
        o, d = Camera(eye=eye, target=(0, 2, 0), width=w, height=h, fov=8).rays()
        assert row_width(d) == w
        t_max = np.where(rng.random(len(o)) < 0.2, np.float32(30.0), np.float32(np.inf)).astype(np.float32)
        for chunk in (1 << 16, 600):
            monkeypatch.setattr(traversal, "CHUNK", chunk)
            for kw in ({}, {"t_max": t_max}, {"t_min": np.float32(20.0)}):
                a = bvh.intersect(o, d, width=8, packets=False, **kw)
                b = bvh.intersect(o, d, width=8, packets=True, **kw)
                for x, y in zip((a.t, a.face, a.u, a.v), (b.t, b.face, b.u, b.v)):
                    np.testing.assert_array_equal(y, x)
        np.testing.assert_array_equal(b.face, brute_force_closest(v, f, o, d)[1])
        assert (b.face >= 0).mean() > 0.2


def test_packets_auto_follows_the_rays_coherence():
    """``packets="auto"`` (the default) traces packets for a camera's rays in row order and not for
    scattered ones (``packet.coherent_share`` of 64 sampled runs against ``AUTO_PACKETS``), with
    the same hits as either choice; a value other than True, False and "auto" is refused."""
    from bonsai_bvh.rays import Camera
    from bonsai_bvh.traversal import AUTO_PACKETS
    from bonsai_bvh.traversal.packet import coherent_share

    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method="bonsais")
    o, d = Camera(eye=(0, 15, -45), target=(0, 2, 0), width=64, height=48, fov=8).rays()
    rng = np.random.default_rng(3)
    d_scattered = rng.standard_normal(d.shape).astype(np.float32)
    assert coherent_share(d, 64) >= AUTO_PACKETS > coherent_share(d_scattered, 64)
    assert coherent_share(d[:20], 64) == 1.0 and coherent_share(d[:0], 64) == 0.0  # fewer rays than a run, none
    for dd in (d, d_scattered):
        ref = bvh.intersect(o, dd, width=8, packets=False)
        for packets in ("auto", True):
            got = bvh.intersect(o, dd, width=8, packets=packets)
            for x, y in zip((ref.t, ref.face, ref.u, ref.v), (got.t, got.face, got.u, got.v)):
                np.testing.assert_array_equal(y, x)
    # which driver "auto" calls: the packets' for the camera, the single rays' for the scattered
    from bonsai_bvh.traversal import packet
    calls = []
    real = packet.closest_batch
    try:
        packet.closest_batch = lambda *a: (calls.append(1), real(*a))[1]
        bvh.intersect(o, d, width=8)
        assert len(calls) == 1
        bvh.intersect(o, d_scattered, width=8)
        bvh.intersect(o, d, width=8, packets=False)
        assert len(calls) == 1
        bvh.intersect(o, d_scattered, width=8, packets=True)
        assert len(calls) == 2
    finally:
        packet.closest_batch = real
    with pytest.raises(ValueError, match="packets must be True, False or 'auto', got 'yes'"):
        bvh.intersect(o, d, packets="yes")
    with pytest.raises(TypeError, match="packets must be True, False or 'auto', got 1"):
        bvh.intersect(o, d, packets=1)


def test_packets_that_do_not_pay_go_ray_by_ray():
    """A fine sphere seen whole from afar: each ray of a run of 32 takes its own path, so packets
    there enter boxes few of their rays need (``active < MIN_SHARED * entries``) and the packets
    after them are traced ray by ray; packets through empty space stay packets. The hits are the
    single-ray ones either way."""
    from bonsai_bvh.rays import Camera
    from bonsai_bvh.scenes import icosphere
    from bonsai_bvh.traversal import packet
    from bonsai_bvh.traversal.vector import ray_scratch
    from bonsai_bvh.traversal.wide import stack_size

    v, f = icosphere(5)  # 20480 faces
    bvh = bonsai_bvh.build(v, f, method="bonsais")
    o, d = Camera(eye=(0.05, 0.3, -12), target=(0, 0, 0), width=128, height=96, fov=12).rays()
    a = bvh.intersect(o, d, width=8)
    b = bvh.intersect(o, d, width=8, packets=True)
    for x, y in zip((a.t, a.face, a.u, a.v), (b.t, b.face, b.u, b.v)):
        np.testing.assert_array_equal(y, x)
    np.testing.assert_array_equal(b.face, brute_force_closest(v, f, o, d)[1])
    # which packets pay: (entries, active) of every coherent run of 32, traced as a packet
    data = bvh._packed(8)
    n_stack = stack_size(data.depth, 8)
    out = (np.empty(len(o), np.float32), np.empty(len(o), np.int32), np.empty(len(o), np.float32),
           np.empty(len(o), np.float32))
    st_node, st_cnt, st_t, dist, hd, hc, hn, hs, rk = ray_scratch.py_func(n_stack)
    st_slot, o_near, o_far, *extra, lr = packet.packet_scratch.py_func(n_stack)
    t0, t1 = np.zeros(len(o), np.float32), np.full(len(o), np.inf, np.float32)
    pays = []
    for s in range(0, len(o), 32):
        if not _coherent(d, s, s + 32):  # the column where a direction component changes sign
            continue
        sel = run_lanes.py_func(s, s + 32, lr)
        entries, active = packet.closest_packet(data.nodes, data.blocks, 8, o, d, t0, t1, lr, sel, *out, st_node,
                                                st_cnt, st_slot, st_t, dist, hd, hc, hn, hs, o_near, o_far, rk, *extra)
        pays.append(active >= packet.MIN_SHARED * entries)
        for x, y in zip((a.t, a.face, a.u, a.v), out):
            np.testing.assert_array_equal(y[s:s + 32], x[s:s + 32])
    assert 0 < sum(pays) < len(pays), "the test should see packets that pay and packets that do not"


@njit(cache=False)
def _packet_bounds(x0, x1, i0, i1):
    lo = _corner_min(splat8f(x0), splat8f(x1), splat8f(i0), splat8f(i1))
    hi = _corner_max(splat8f(x0), splat8f(x1), splat8f(i0), splat8f(i1))
    return vget(lo, 0), vget(hi, 0)


def test_packet_interval_bounds_enclose_every_ray():
    """The packet's entry and exit of a slab (``packet._corner_min`` / ``_corner_max``) bound the
    product ``(plane - origin) * inverse direction`` of every ray whose origin lies in the packet's
    origin interval and whose inverse direction in its interval (one sign): the packet enters a
    child whenever one of its rays does. Planes in front of, behind and between the origins."""
    rng = np.random.default_rng(5)
    for _ in range(400):
        o = np.sort(rng.standard_normal(2).astype(np.float32) * 3)
        inv = np.sort(rng.uniform(0.2, 5.0, 2).astype(np.float32)) * np.float32(rng.choice([-1, 1]))
        inv = np.sort(inv)
        plane = np.float32(rng.standard_normal() * 4)
        x0, x1 = np.float32(plane - o[1]), np.float32(plane - o[0])
        lo, hi = _packet_bounds(x0, x1, inv[0], inv[1])
        os_ = np.concatenate([o, rng.uniform(o[0], o[1], 6).astype(np.float32)])
        is_ = np.concatenate([inv, rng.uniform(inv[0], inv[1], 6).astype(np.float32)])
        t = (plane - os_[:, None]).astype(np.float32) * is_[None, :]
        assert lo <= t.min() and hi >= t.max(), (x0, x1, inv, lo, hi, t.min(), t.max())
