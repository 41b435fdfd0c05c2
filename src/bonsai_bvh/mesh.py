"""The triangle mesh value type shared by the loaders, the scenes and the builders.

A :class:`Mesh` is a plain pair of numpy arrays. Everything that produces a mesh (``load_mesh``,
``scenes.demo``) returns one, and ``build`` accepts one (or anything with ``vertices`` and
``faces`` attributes, such as a ``trimesh.Trimesh``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Mesh(NamedTuple):
    """An indexed triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float32, C-contiguous
        Vertex positions.
    faces : (F, 3) int32, C-contiguous
        Vertex indices of each triangle, each in ``[0, V)``.
    name : str
        A label (the file name for loaded meshes); informational only.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""

    @property
    def n_triangles(self) -> int:
        """Number of triangles ``F``."""
        return int(self.faces.shape[0])

    def bounds(self) -> np.ndarray:
        """Bounding box of the vertices that faces use, as a ``(2, 3)`` float32 array (lower, upper)."""
        used = self.vertices[self.faces.reshape(-1)] if self.faces.size else self.vertices
        if used.size == 0:
            return np.zeros((2, 3), np.float32)
        return np.stack([used.min(axis=0), used.max(axis=0)]).astype(np.float32)
