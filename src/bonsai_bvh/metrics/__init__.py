"""Tree quality metrics and structural checks, computed from the final arrays alone."""

from .check import check_bvh
from .sah import sah_cost

__all__ = ["sah_cost", "check_bvh"]
