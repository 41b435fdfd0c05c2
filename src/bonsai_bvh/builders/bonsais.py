"""BonsaiS: Bonsai with SAH guided spatial split partitioning (Ganestam & Doggett, "SAH guided
spatial split partitioning for fast BVH construction", Eurographics 2016).

Phase A of Bonsai (the midpoint partition) is replaced by the split partition of
``split_partition.py``, which splits the triangles that straddle a group's plane when the SAH of
the split sets is lower than that of the plain partition; then mini trees over the references
(split pieces included), pruning and the top tree exactly as in ``bonsai.py``. Leaves reference
faces; a face may appear in several leaves.
"""

from __future__ import annotations


from ..options import BonsaiSOptions
from ..registry import register_builder
from .bonsai import auto_mini_tree_size, bonsai_build
from .common import BuildResult, PhaseTimer, References
from .split_partition import split_partition


def partition_for(refs: References, geometry, opts, timer: PhaseTimer):
    """Run the split partition with the options of ``bonsais`` or ``sweep_pre``; returns the
    :class:`~bonsai_bvh.builders.split_partition.Partition` and the ``T`` used."""
    n = refs.face.shape[0]
    t = auto_mini_tree_size(n, 64) if opts.mini_tree_size == "auto" else int(opts.mini_tree_size)
    with timer.phase("split partition"):
        part = split_partition(refs, geometry, t, float(opts.growth), float(opts.max_references),
                               opts.split_mode == "per_reference")
    return part, t


@register_builder("bonsais", BonsaiSOptions, summary="BonsaiS: Bonsai whose partition splits triangles when the "
                  "SAH says so (the paper)", reference="Ganestam & Doggett, SAH guided spatial split partitioning "
                  "for fast BVH construction, Eurographics 2016", splits=True)
def build_bonsais(refs: References, geometry, opts: BonsaiSOptions, progress) -> BuildResult:
    timer = PhaseTimer(progress)
    part, t = partition_for(refs, geometry, opts, timer)
    groups = part.groups.copy()
    groups[:, 1] += groups[:, 0]  # (b, n) -> (b, e)
    return bonsai_build(References(part.lower, part.upper, part.face), opts, timer, groups=groups, t=t,
                        extra_stats=part.stats)
