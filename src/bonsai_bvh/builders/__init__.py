"""The BVH builders, one algorithm per module; importing this package registers them all.

Each module registers its builder with ``registry.register_builder``; the order here is the
order of ``bonsai_bvh.methods()`` (and of the CLI's tables).
"""

from . import sweep, binned, bonsai, bonsais, sweep_pre, presplit, sbvh  # noqa: F401  (registration)
