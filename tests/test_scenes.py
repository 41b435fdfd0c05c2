"""Tests for bonsai_bvh.scenes.demo: determinism, layout, size, and the triangle-shape mix."""

from __future__ import annotations


import numpy as np
import pytest

from bonsai_bvh.mesh import Mesh
from bonsai_bvh.scenes import demo


@pytest.fixture(scope="module")
def scene() -> Mesh:
    return demo()


def triangle_shapes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(area, aspect = longest edge / height on it, unit longest-edge direction) per triangle."""
    corners = mesh.vertices.astype(np.float64)[mesh.faces]
    edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 1], corners[:, 0] - corners[:, 2]], 1)
    lengths = np.linalg.norm(edges, axis=2)
    area = 0.5 * np.linalg.norm(np.cross(edges[:, 0], edges[:, 1]), axis=1)
    longest = lengths.argmax(axis=1)
    direction = edges[np.arange(len(edges)), longest] / lengths.max(axis=1)[:, None]
    with np.errstate(divide="ignore"):
        aspect = lengths.max(axis=1) ** 2 / (2 * area)
    return area, aspect, direction


def test_deterministic(scene):
    again = demo()
    np.testing.assert_array_equal(scene.vertices, again.vertices)
    np.testing.assert_array_equal(scene.faces, again.faces)


def test_types_layout_and_validity(scene):
    assert isinstance(scene, Mesh) and scene.name == "demo"
    assert scene.vertices.dtype == np.float32 and scene.vertices.flags.c_contiguous
    assert scene.faces.dtype == np.int32 and scene.faces.flags.c_contiguous
    assert scene.vertices.ndim == 2 and scene.vertices.shape[1] == 3
    assert scene.faces.ndim == 2 and scene.faces.shape[1] == 3
    assert scene.faces.min() >= 0 and scene.faces.max() < len(scene.vertices)
    assert np.isfinite(scene.vertices).all()
    assert len(np.unique(scene.faces)) == len(scene.vertices)  # no unused vertices


def test_documented_size_and_extent(scene):
    assert scene.n_triangles == 170_892  # as documented in demo()'s docstring
    assert 150_000 <= scene.n_triangles <= 250_000
    lo, hi = scene.bounds()
    np.testing.assert_allclose([lo[0], lo[2], hi[0], hi[2]], [-150, -150, 150, 150])
    assert lo[1] >= 0.0 and 80 < hi[1] < 200  # y is up; nothing below the ground


def test_detail_scales_the_dense_parts():
    small, large = demo(detail=0.1), demo(detail=2)
    assert small.n_triangles == 27_638
    assert 20_000 < small.n_triangles < demo().n_triangles < large.n_triangles < 400_000
    for bad in (0, -1, float("nan"), float("inf"), "big", None, True):
        with pytest.raises(ValueError, match="detail"):
            demo(detail=bad)


def test_no_degenerate_triangles_and_huge_size_range(scene):
    area, _, _ = triangle_shapes(scene)
    assert area.min() > 1e-3  # no zero-area (or nearly so) triangles, even in float32
    assert area.max() / area.min() > 1e6
    assert (area > 10_000).sum() >= 2  # the ground
    assert (area < 0.05).sum() > 50_000  # the dense object


def test_long_thin_diagonal_triangles(scene):
    _, aspect, direction = triangle_shapes(scene)
    diagonal = np.abs(direction).max(axis=1) < 0.99  # longest edge not along any axis
    thin = (aspect > 100) & diagonal
    assert thin.sum() >= 1000
    assert aspect[thin].max() > 1000
    assert aspect.max() < 1e5  # thin, but not degenerate
