"""The exceptions raised when a mesh file exists but cannot be turned into a :class:`~bonsai_bvh.mesh.Mesh`."""

from __future__ import annotations

import os

__all__ = ["MeshLoadError", "MeshLimitError"]


class MeshLoadError(ValueError):
    """A mesh file is unsupported, truncated, corrupt, or holds no usable triangles.

    The message always starts with the path of the offending file, followed by the reason, for
    example ``"scenes/bunny.ply: header says 35947 vertex rows but the file ends after 120"``.

    Parameters
    ----------
    path : str or os.PathLike
        The file that could not be loaded.
    reason : str
        What is wrong with it, without the path.

    Attributes
    ----------
    path : str
        The file that could not be loaded.
    reason : str
        What is wrong with it.
    """

    def __init__(self, path: str | os.PathLike[str], reason: str = "") -> None:
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if reason else self.path)

    def __reduce__(self):  # keep pickling (e.g. across processes) working with two arguments
        return (type(self), (self.path, self.reason))


class MeshLimitError(MeshLoadError):
    """A mesh file would expand past one of ``load_mesh``'s limits.

    Raised before the expansion happens: the bytes read (after decompression) would pass
    ``max_bytes``, the triangles ``max_triangles``, or the mesh placements (glTF nodes, instance
    entries) ``max_instances``. The message names the limit and the keyword that raises it;
    ``MemoryError`` while loading is reported as this error too. A :class:`MeshLoadError`, so a
    ``ValueError``.
    """
