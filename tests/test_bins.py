"""The vector binning kernels over 32-byte rows (``kernels/bins.py``; for the SBVH, over rows
assembled from ``(n, 3)`` arrays) against the scalar kernels of ``builders/binned.py``, value for value, on generated references with ties, flat and zero-extent
axes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, triangle_soup

from bonsai_bvh.builders import binned
from bonsai_bvh.kernels import bins
from bonsai_bvh.kernels.aabb import face_references


def refs_of(kind):
    v, f = grid_mesh(14, 14, z_amp=0.0) if kind == "grid" else triangle_soup(700, seed=2)
    if kind == "tiny":  # areas underflow float32 to 0: every boundary costs 0, and the tie rule decides
        v = v * np.float32(1e-30)
    lower, upper, face = face_references(v.astype(np.float32), f.astype(np.int32))
    return lower, upper, face


@pytest.mark.parametrize("kind", ["soup", "grid", "tiny"])
@pytest.mark.parametrize("nb", [4, 13, 32])
def test_binning_sweep_and_partition_equal_the_scalar_kernels(kind, nb):
    lower, upper, face = refs_of(kind)
    n = len(face)
    rows = np.empty((n, 8), np.float32)
    bins.pack_rows(lower, upper, face, rows)
    b, e = 17, n - 5
    cb = np.empty(6, np.float32)
    bins.rows_centroid_bounds(rows, b, e, cb)
    from bonsai_bvh.kernels.rows import centroid_bounds

    cb_ref = np.empty(6, np.float32)
    centroid_bounds(lower, upper, b, e, cb_ref)
    np.testing.assert_array_equal(cb, cb_ref)
    sc = binned.new_scratch(32)
    vs = binned.new_row_scratch(32)
    binned.bin_scales(cb, nb, sc[5])
    binned.bin_scales(cb, nb, vs[5])
    binned.clear_bins(sc[0], sc[1], nb)
    binned.accumulate_bins(lower, upper, b, e, cb, sc[5], nb, sc[0], sc[1])
    filled = sc[1][:, :nb] > 0
    # the SBVH's: the same rows assembled from the (n, 3) arrays (up to the last row)
    xs = binned.new_row_scratch(32)
    binned.bin_scales(cb, nb, xs[5])
    bins.clear_row_bins(xs[0], xs[1], nb)
    bins.accumulate_xyz_bins(lower, upper, b, n, cb, xs[5], nb, xs[0], xs[1])
    sx = binned.new_scratch(32)
    binned.bin_scales(cb, nb, sx[5])
    binned.clear_bins(sx[0], sx[1], nb)
    binned.accumulate_bins(lower, upper, b, n, cb, sx[5], nb, sx[0], sx[1])
    np.testing.assert_array_equal(xs[1][:, :nb], sx[1][:, :nb])
    fx = sx[1][:, :nb] > 0
    np.testing.assert_array_equal(-xs[0][:, :nb, :3][fx], sx[0][:, :nb, :3][fx])
    np.testing.assert_array_equal(xs[0][:, :nb, 4:7][fx], sx[0][:, :nb, 3:6][fx])
    bins.clear_row_bins(vs[0], vs[1], nb)
    bins.accumulate_row_bins(rows, b, e, cb, vs[5], nb, vs[0], vs[1])
    # bins holding earlier rows grow by later ones (bin_root's chunks): in two parts, or two sets
    # of bins merged, the same boxes and counts, in lane 7 (int32 bits) and in the count arrays
    for m in (b, b + 1, (b + e) // 2, e):
        ps, qs = binned.new_row_scratch(32), binned.new_row_scratch(32)
        ps[0].fill(np.float32(7.0))
        ps[1].fill(-5)
        ps[5][:], qs[5][:] = vs[5], vs[5]
        bins.clear_row_bins(ps[0], ps[1], nb)
        bins.accumulate_row_bins(rows, b, m, cb, ps[5], nb, ps[0], ps[1])
        bins.clear_row_bins(qs[0], qs[1], nb)
        bins.accumulate_row_bins(rows, m, e, cb, qs[5], nb, qs[0], qs[1])
        merged = binned.new_row_scratch(32)
        bins.clear_row_bins(merged[0], merged[1], nb)
        bins.merge_row_bins(merged[0], ps[0], nb)
        bins.merge_row_bins(merged[0], qs[0], nb)
        bins.read_bin_counts(merged[0], merged[1], nb)
        bins.accumulate_row_bins(rows, m, e, cb, ps[5], nb, ps[0], ps[1])
        for got in (ps, merged):
            np.testing.assert_array_equal(got[1][:, :nb], vs[1][:, :nb])
            np.testing.assert_array_equal(got[0][:, :nb, 7].view(np.int32), vs[1][:, :nb])
            np.testing.assert_array_equal(got[0][:, :nb, :3], vs[0][:, :nb, :3])
            np.testing.assert_array_equal(got[0][:, :nb, 4:7], vs[0][:, :nb, 4:7])
    np.testing.assert_array_equal(vs[1][:, :nb], sc[1][:, :nb])
    np.testing.assert_array_equal(-vs[0][:, :nb, :3][filled], sc[0][:, :nb, :3][filled])
    np.testing.assert_array_equal(vs[0][:, :nb, 4:7][filled], sc[0][:, :nb, 3:6][filled])
    got = bins.sweep_row_bins(e - b, nb, vs[5], vs[0], vs[1], vs[2], vs[3])
    want = binned.sweep_bins(e - b, nb, sc[5], sc[0], sc[1], sc[2], sc[3])
    assert got == want
    axis, split_bin, _ = want
    assert axis >= 0, "every case bins hundreds of spread references: a split exists"
    if kind == "tiny":  # all costs 0: the most balanced boundary of any axis wins
        n_node = e - b
        counts = sc[1][:, :nb]
        offs = [abs(2 * int(counts[a, :j].sum()) - n_node) for a in range(3) if sc[5][a] != 0
                for j in range(1, nb) if 0 < counts[a, :j].sum() < n_node]
        assert want[2] == 0.0 and abs(2 * int(counts[axis, :split_bin].sum()) - n_node) == min(offs)
    np.testing.assert_array_equal(-vs[3][:, :3], sc[3][:, :3])
    np.testing.assert_array_equal(vs[3][:, 4:7], sc[3][:, 3:6])
    lo2, hi2, f2 = lower.copy(), upper.copy(), face.copy()
    m_ref = binned.partition_rows(lo2, hi2, f2, b, e, axis, split_bin, cb[axis], sc[5][axis], nb, sc[4])
    m = bins.partition_row_bins(rows, b, e, axis, split_bin, cb[axis], vs[5][axis], nb, vs[4])
    assert m == m_ref
    np.testing.assert_array_equal(vs[4], sc[4])
    back = (np.empty_like(lower), np.empty_like(upper), np.empty_like(face))
    bins.unpack_rows(rows, *back)
    np.testing.assert_array_equal(back[2], f2)  # the same Hoare partition, row for row
    np.testing.assert_array_equal(back[0], lo2)
    np.testing.assert_array_equal(back[1], hi2)


def test_bin_indices_clamp_in_float():
    for c, want in ((np.float32(np.nan), 0), (np.float32(-5.0), 0), (np.float32(1e30), 7), (np.float32(3.5), 3)):
        assert bins.bin_index(c, np.float32(0.0), np.float32(1.0), 8) == want
