"""Bonsai specifics: the midpoint partition respects T and loses nothing, pruning never loses a
face, degenerate scenes terminate. (Hits, invariants and determinism: test_builders.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mixed_mesh, rays_at, triangle_soup
from reference import brute_force_closest

import bonsai_bvh
from bonsai_bvh.builders.bonsai import auto_mini_tree_size, midpoint_groups
from bonsai_bvh.kernels import bins
from bonsai_bvh.kernels.aabb import face_references


def grouped(lo, hi, face, t):
    """``midpoint_groups`` over the rows of ``lo, hi, face``, unpacked back into them."""
    rows = np.empty((len(face), 8), np.float32)
    bins.pack_rows(lo, hi, face, rows)
    groups = midpoint_groups(rows, t)
    bins.unpack_rows(rows, lo, hi, face)
    return groups


@pytest.mark.parametrize("t", [2, 16, 100, 1024])
def test_groups_respect_t_and_keep_every_reference(t):
    v, f = triangle_soup(5000, seed=1, spread=20)
    lo, hi, face = face_references(v, f)
    lo0, hi0 = lo.copy(), hi.copy()
    groups = grouped(lo, hi, face, t)
    sizes = groups[:, 1] - groups[:, 0]
    assert groups[0, 0] == 0 and groups[-1, 1] == len(face) and (groups[1:, 0] == groups[:-1, 1]).all()
    assert (sizes >= 1).all() and (sizes <= t).all()
    assert sorted(face.tolist()) == list(range(len(f)))  # a permutation: nothing lost or duplicated
    np.testing.assert_array_equal(lo, lo0[face])  # rows moved together with their face id
    np.testing.assert_array_equal(hi, hi0[face])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_plane_partition_against_numpy(axis):
    """``rows.partition_plane`` on a middle range: the split position, the rows on each side of the
    plane, nothing outside ``[b, e)`` moved, and each side's centroid bounds, all against numpy (the
    doubled centroids are float32 sums, as in the kernel; the bounds are kept in registers and
    written once, so a side grown from the wrong row, or a swap that skips one, must show here)."""
    from bonsai_bvh.kernels.rows import partition_plane

    v, f = triangle_soup(3000, seed=7 + axis, spread=20)
    lo, hi, face = face_references(v, f)
    lo0, hi0, face0 = lo.copy(), hi.copy(), face.copy()
    b, e = 100, 2900
    c = lo0 + hi0  # doubled centroids, float32
    plane2 = np.float32(np.median(c[b:e, axis]))
    cb = np.empty((2, 6), np.float32)
    m = partition_plane(lo, hi, face, b, e, axis, plane2, cb[0], cb[1])
    below = c[b:e, axis] < plane2
    assert m - b == int(below.sum())
    np.testing.assert_array_equal(face[:b], face0[:b])
    np.testing.assert_array_equal(face[e:], face0[e:])
    assert sorted(face[b:m].tolist()) == sorted(face0[b:e][below].tolist())
    np.testing.assert_array_equal(lo, lo0[np.argsort(face0)][face])  # rows moved whole
    np.testing.assert_array_equal(hi, hi0[np.argsort(face0)][face])
    for side, rows in ((0, slice(b, m)), (1, slice(m, e))):
        cs = lo[rows] + hi[rows]
        np.testing.assert_array_equal(cb[side, :3], cs.min(axis=0))
        np.testing.assert_array_equal(cb[side, 3:], cs.max(axis=0))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_row_plane_partition_equals_the_scalar_one(axis):
    """``bins.partition_row_plane`` (Bonsai's partition over 32-byte rows) against the scalar
    ``rows.partition_plane`` checked above: the same split position, the same rows in the same
    order, the same centroid bounds, on ties at the plane too (the plane is a centroid)."""
    from bonsai_bvh.kernels.rows import partition_plane

    v, f = triangle_soup(3000, seed=11 + axis, spread=20)
    lo, hi, face = face_references(v, f)
    lo[::7] = lo[3]  # repeated boxes: centroids equal to the plane
    hi[::7] = hi[3]
    rows = np.empty((len(face), 8), np.float32)
    bins.pack_rows(lo, hi, face, rows)
    rows0 = rows.copy()
    b, e = 100, 2900
    plane2 = np.float32(lo[3, axis] + hi[3, axis])
    cb_ref = np.empty((2, 6), np.float32)
    m_ref = partition_plane(lo, hi, face, b, e, axis, plane2, cb_ref[0], cb_ref[1])
    cb = np.full((2, 6), np.float32(7))
    m = bins.partition_row_plane(rows, b, e, axis, plane2, cb)
    assert m == m_ref and b < m < e
    np.testing.assert_array_equal(cb, cb_ref)
    back = (np.empty_like(lo), np.empty_like(hi), np.empty_like(face))
    bins.unpack_rows(rows, *back)
    np.testing.assert_array_equal(back[2], face)  # row for row the scalar partition's order
    np.testing.assert_array_equal(back[0], lo)
    np.testing.assert_array_equal(back[1], hi)
    np.testing.assert_array_equal(rows[:b], rows0[:b])
    np.testing.assert_array_equal(rows[e:], rows0[e:])


def test_unsplittable_group_stays_whole():
    v = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), (50, 1))  # 50 identical faces
    f = np.arange(150, dtype=np.int32).reshape(-1, 3)
    lo, hi, face = face_references(v, f)
    groups = grouped(lo, hi, face, 4)
    assert groups.tolist() == [[0, 50]]
    bvh = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=4)
    assert bvh.check() == [] and bvh.build_stats["groups_over_size"] == 1


@pytest.mark.parametrize("kw", [dict(pruning_threshold=0.01), dict(pruning_threshold=0.95),
                                dict(pruning_threshold=float("inf")), dict(pruning_repeat=True),
                                dict(mini_tree_size=64, pruning_repeat=True), dict(mini_tree_size=2)])
def test_pruning_never_loses_a_face(kw):
    v, f = mixed_mesh(seed=4)
    bvh = bonsai_bvh.build(v, f, method="bonsai", **kw)
    assert bvh.check() == []
    st = bvh.build_stats
    assert st["top_tree_leaves"] >= st["mini_trees"] or st["pruned_nodes"] == 0
    if kw.get("pruning_threshold") == float("inf"):
        assert st["pruned_nodes"] == 0 and st["top_tree_leaves"] == st["mini_trees"]
    o, d = rays_at(v, 150, seed=3)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


def test_pruning_opens_the_big_mini_trees():
    """A few huge triangles among many small ones: pruning must open the groups they spoil."""
    v, f = mixed_mesh(seed=5)
    off = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=64, pruning_threshold=float("inf"))
    on = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=64)
    assert on.build_stats["pruned_nodes"] > 0 and on.build_stats["mini_trees_pruned"] > 0
    assert off.build_stats["mini_trees_pruned"] == 0
    assert on.sah() < off.sah()


def test_repeat_rule_reaches_ten_leaves_per_mini_tree():
    v, f = triangle_soup(20000, seed=2, spread=40)
    bvh = bonsai_bvh.build(v, f, method="bonsai", mini_tree_size=512, pruning_repeat=True)
    st = bvh.build_stats
    assert st["top_tree_leaves"] >= 10 * st["mini_trees"] and st["pruning_rounds"] > 1
    assert bvh.check() == []


def test_auto_mini_tree_size():
    assert auto_mini_tree_size(1000) == 512
    assert auto_mini_tree_size(262_205) == 1024
    assert auto_mini_tree_size(262_205, 64) == 4096
    assert auto_mini_tree_size(10_000_000) == 8192
    for n in (10**4, 10**5, 10**6):
        t = auto_mini_tree_size(n)
        assert 512 <= t <= 8192 and t & (t - 1) == 0


@pytest.mark.parametrize("kw, exc", [(dict(mini_tree_size="big"), ValueError), (dict(mini_tree_size=1), ValueError),
                                     (dict(pruning_threshold=0.0), ValueError),
                                     (dict(pruning_threshold=-1.0), ValueError),
                                     (dict(pruning_repeat="yes"), TypeError)])
def test_bonsai_option_checks(kw, exc):
    v, f = triangle_soup(10)
    with pytest.raises(exc):
        bonsai_bvh.build(v, f, method="bonsai", **kw)


def test_bonsai_quality_close_to_sweep():
    """The paper: Bonsai's trees are about as good as the full sweep's."""
    v, f = triangle_soup(30000, seed=8, spread=60, size=0.5)
    sweep = bonsai_bvh.build(v, f, method="sweep").sah()
    bonsai = bonsai_bvh.build(v, f, method="bonsai").sah()
    assert bonsai <= sweep * 1.10


@pytest.mark.parametrize("method", ["bonsai", "bonsais"])
def test_top_treelets_never_raise_the_sah_and_keep_the_hits(method):
    v, f = mixed_mesh(seed=3)
    plain = bonsai_bvh.build(v, f, method=method, mini_tree_size=64, top_treelets=0)
    opt = bonsai_bvh.build(v, f, method=method, mini_tree_size=64, top_treelets=2)
    more = bonsai_bvh.build(v, f, method=method, mini_tree_size=64)  # the default, 4 passes
    assert more.options["top_treelets"] == 4 and plain.build_stats["top_treelets_replaced"] == 0
    assert opt.build_stats["top_treelets_replaced"] > 0
    assert opt.check() == [] and more.check() == []
    assert more.sah() <= opt.sah() * (1 + 1e-9) and opt.sah() <= plain.sah() * (1 + 1e-9)
    assert opt.n_references == plain.n_references and opt.nodes.count.shape == plain.nodes.count.shape
    o, d = rays_at(v, 200, seed=5)
    rt, rf, _, _ = brute_force_closest(v, f, o, d)
    hits = opt.intersect(o, d)
    np.testing.assert_array_equal(hits.face, rf)
    np.testing.assert_array_equal(hits.t, rt)


def test_treelet_optimum_on_small_trees():
    """The treelet search is exact: on trees of at most 7 leaves one pass finds the binary tree of
    least inner-node area, checked against every tree over the leaves (enumerated here)."""
    from bonsai_bvh.builders.treelet import optimize
    from bonsai_bvh.layouts.binary import BinaryNodes

    def area(lo, hi):
        d = np.maximum(hi.astype(np.float64) - lo, 0)
        return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]

    def best(boxes):  # least sum of inner areas over all binary trees on these boxes
        if len(boxes) == 1:
            return 0.0
        lo = np.min([b[0] for b in boxes], 0)
        hi = np.max([b[1] for b in boxes], 0)
        n = len(boxes)
        out = np.inf
        for mask in range(1, 1 << (n - 1)):  # the last box always on the right
            a = [boxes[i] for i in range(n) if mask >> i & 1]
            b = [boxes[i] for i in range(n) if not mask >> i & 1]
            out = min(out, best(a) + best(b))
        return out + area(lo, hi)

    rng = np.random.default_rng(4)
    for n_leaves in (3, 5, 7):
        for _ in range(5):
            c = rng.random((n_leaves, 3)) * 10
            lo = (c - rng.random((n_leaves, 3))).astype(np.float32)
            hi = (c + rng.random((n_leaves, 3))).astype(np.float32)
            # a chain: the worst kind of top tree
            k = 2 * n_leaves - 1
            L, U = np.empty((k, 3), np.float32), np.empty((k, 3), np.float32)
            first, count = np.zeros(k, np.int32), np.zeros(k, np.int32)
            for i in range(n_leaves - 1):  # node 2i: inner, children 2i+1 (leaf i), 2i+2
                first[2 * i] = 2 * i + 1
                count[2 * i + 1] = 1
                first[2 * i + 1] = i
            count[k - 1] = 1
            first[k - 1] = n_leaves - 1
            for i in range(k - 1, -1, -1):
                if count[i]:
                    L[i], U[i] = lo[first[i]], hi[first[i]]
                else:
                    L[i] = np.minimum(L[first[i]], L[first[i] + 1])
                    U[i] = np.maximum(U[first[i]], U[first[i] + 1])
            (nl, nu, nf, nc), _, _ = optimize(BinaryNodes(L, U, first, count), 7, 1)
            inner = nc == 0
            got = sum(area(nl[i], nu[i]) for i in np.flatnonzero(inner))
            assert sorted(nf[nc > 0].tolist()) == list(range(n_leaves))
            for i in np.flatnonzero(inner):  # boxes are the unions of the children's
                np.testing.assert_array_equal(nl[i], np.minimum(nl[nf[i]], nl[nf[i] + 1]))
                np.testing.assert_array_equal(nu[i], np.maximum(nu[nf[i]], nu[nf[i] + 1]))
            assert got == pytest.approx(best([(lo[i], hi[i]) for i in range(n_leaves)]), rel=1e-6)


def _random_tree(rng, n_leaves, clustered):
    """Binary nodes (root 0, siblings adjacent) over random leaf boxes, split at random counts:
    a poor tree, so that treelets keep being replaced over several passes."""
    from bonsai_bvh.layouts.binary import BinaryNodes

    c = rng.random((n_leaves, 3)) * (3 if clustered else 50)
    lo = (c - rng.random((n_leaves, 3))).astype(np.float32)
    hi = (c + rng.random((n_leaves, 3))).astype(np.float32)
    k = 2 * n_leaves - 1
    L, U = np.empty((k, 3), np.float32), np.empty((k, 3), np.float32)
    first, count = np.zeros(k, np.int32), np.zeros(k, np.int32)
    perm = rng.permutation(n_leaves)
    items, nxt = [(0, 0, n_leaves)], 1  # (node, begin, end) over perm
    while items:
        x, b, e = items.pop()
        if e - b == 1:
            count[x], first[x] = 1, perm[b]
            continue
        m = int(rng.integers(b + 1, e))
        first[x] = nxt
        items += [(nxt, b, m), (nxt + 1, m, e)]
        nxt += 2
    for i in range(k - 1, -1, -1):  # children have larger indices
        if count[i]:
            L[i], U[i] = lo[first[i]], hi[first[i]]
        else:
            L[i] = np.minimum(L[first[i]], L[first[i] + 1])
            U[i] = np.maximum(U[first[i]], U[first[i] + 1])
    return BinaryNodes(L, U, first, count)


@pytest.mark.parametrize("seed", range(4))
def test_treelet_memo_gives_the_same_trees(seed):
    """Skipping the searches of treelets that have not changed since they were last kept
    (``memo``, the default) gives the very trees of searching every treelet in every pass, with
    fewer searches."""
    from bonsai_bvh.builders.treelet import optimize

    rng = np.random.default_rng(seed)
    for n_leaves, clustered in ((40, True), (300, False), (600, True)):
        nodes = _random_tree(rng, n_leaves, clustered)
        for passes in (1, 3, 6):
            got, rep_memo, s_memo = optimize(nodes, 7, passes, memo=True)
            ref, rep_all, s_all = optimize(nodes, 7, passes, memo=False)
            assert rep_memo == rep_all and rep_all > 0
            for a, b in zip(got, ref):
                np.testing.assert_array_equal(a, b)
            assert s_memo <= s_all
            if passes > 1 and n_leaves >= 300:  # on 40 leaves every treelet may change each pass
                assert s_memo < s_all


@pytest.mark.parametrize("most", [1, 5, 40])
def test_treelet_subtrees_in_parallel_give_the_serial_trees(most):
    """The subtrees of at most ``most`` inner nodes searched in parallel before the nodes above
    them give the trees of one post-order pass on one thread (``most=0``), with the same counts,
    at 1 and 2 threads."""
    import numba

    from bonsai_bvh.builders.treelet import optimize

    rng = np.random.default_rng(11)
    before = numba.get_num_threads()
    try:
        for n_leaves, clustered in ((120, True), (500, False)):
            nodes = _random_tree(rng, n_leaves, clustered)
            for memo in (True, False):
                ref, rep_ref, s_ref = optimize(nodes, 7, 4, memo=memo, most=0)
                assert rep_ref > 0
                for threads in (1, 2):
                    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
                    got, rep_got, s_got = optimize(nodes, 7, 4, memo=memo, most=most)
                    assert (rep_got, s_got) == (rep_ref, s_ref)
                    for a, b in zip(got, ref):
                        np.testing.assert_array_equal(a, b)
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("method", ["bonsai", "bonsais"])
def test_both_kinds_of_mini_trees(method):
    """``mini_trees="binned"`` (the default: every group built by binned SAH over its rows) and
    ``"sweep"`` (the paper's improved sweep): sound trees, exact hits, other trees with SAHs
    within 5 % of each other."""
    from conftest import rays_at, triangle_soup
    from reference import brute_force_closest

    v, f = triangle_soup(30000, seed=3, spread=40)
    binned = bonsai_bvh.build(v, f, method=method)
    sweep = bonsai_bvh.build(v, f, method=method, mini_trees="sweep")
    assert binned.options["mini_trees"] == "binned" and sweep.options["mini_trees"] == "sweep"
    o, d = rays_at(v, 300, seed=4)
    ref = brute_force_closest(v, f, o, d)
    for bvh in (binned, sweep):
        assert bvh.check() == []
        np.testing.assert_array_equal(bvh.intersect(o, d).face, ref[1])
        np.testing.assert_array_equal(bvh.intersect(o, d).t, ref[0])
    assert binned.sah() != sweep.sah() and abs(binned.sah() / sweep.sah() - 1) < 0.05  # the option is used
    # the scratch each reports: 32 bytes of rows per reference against the sweep's 101
    assert binned.build_stats["allocated_bytes"] < sweep.build_stats["allocated_bytes"]
    with pytest.raises(ValueError, match="mini_trees must be one of"):
        bonsai_bvh.build(v, f, method=method, mini_trees="median")
