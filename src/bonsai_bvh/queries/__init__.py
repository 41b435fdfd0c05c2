"""The queries beyond the closest hit, one module each, over the same trees as ``BVH.intersect``.

* ``all_hits``: every hit along each ray (``BVH.intersect_all``) and the count (``BVH.count``);
* ``winding``: generalised winding numbers, hierarchical (``BVH.winding_number``, ``BVH.contains``);
* ``closest``: closest point on the mesh (``BVH.closest_point``, ``BVH.signed_distance``);
* ``geometry``: hit positions and geometric normals as arrays (``Hits.points``, ``Hits.normals``);
* ``refit``: new boxes for moved vertices (``BVH.refit``);
* ``per_ray``: ``closest_hit``, ``any_hit`` and ``closest_point`` for your own ``@numba.njit`` code,
  over ``BVH.query_data()`` (see that module's docstring for an example).

``_common`` holds what they share (validation, chunking, the bottom-up node order and the
half-open ray-triangle test that reports a crossing through a shared edge once).
"""

from .all_hits import AllHits
from .closest import ClosestPoints
from .per_ray import QueryData, any_hit, closest_hit, closest_point

__all__ = ["AllHits", "ClosestPoints", "QueryData", "any_hit", "closest_hit", "closest_point"]
