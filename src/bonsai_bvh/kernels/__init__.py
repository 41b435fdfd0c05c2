"""Compiled helpers shared by several builders, layouts and traversals.

Nothing here validates input or touches Python objects: callers pass C-contiguous float32 /
int32 arrays (see ``_validate.py``). Every kernel is ``@njit(nogil=True)``, cached on disk with
the package-wide freshness test of :mod:`bonsai_bvh.kernels.cache`; the decorator arguments live
in :mod:`bonsai_bvh.kernels.jit` so that they are set in one place.
"""
