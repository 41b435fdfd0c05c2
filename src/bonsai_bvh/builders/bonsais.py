"""BonsaiS: Bonsai with SAH guided spatial split partitioning (Ganestam & Doggett, "SAH guided
spatial split partitioning for fast BVH construction", Eurographics 2016).

Phase A of Bonsai (the midpoint partition) is replaced by the split partition of
``split_partition.py``, which splits the triangles that straddle a group's plane when the SAH of
the split sets is lower than that of the plain partition; then mini trees over the references
(split pieces included), pruning and the top tree exactly as in ``bonsai.py``. Leaves reference
faces; a face may appear in several leaves.

Beyond the paper (issue 13, defaults chosen by the work per ray over 4 views of each of the 14
scenes, ``benchmarks/bench_bonsais.py``): the partition takes the cheapest of keeping all, splitting
all and deciding per straddler (``split_mode="mixed"``), and the top tree gets four passes of
treelet restructuring. ``partition_planes=k`` adds ``k`` binned object and spatial candidate planes
besides the midpoint on the first ``plane_levels`` levels. With 4-wide nodes and single-triangle
leaves (issue 13) 16 planes on 3 levels lowered the work per ray; with today's 8-wide nodes and
4-triangle leaf blocks they raise it, so the default is the paper's midpoint only (see
``split_partition.py``). Work per primary / AO / diffuse ray against the full sweep's, 8-wide:
0.849 / 0.839 / 0.844 (SBVH 0.877 / 0.879 / 0.845), the worst scene 1.11 / 1.23 / 1.04, with
the sweep's mini trees; the binned mini trees (the default since) and Embree's bin count on small
nodes change that by -0.9 to +0.8 % (``bonsai.py``, ``binned.py``).
"""

from __future__ import annotations


from ..kernels.rows import REF_BYTES
from ..options import BonsaiSOptions
from ..registry import register_builder
from .bonsai import auto_mini_tree_size, bonsai_build
from .common import BuildResult, PhaseTimer, References
from .split_partition import split_partition


AUTO_REFS_PER_GROUP = 128
"""``mini_tree_size="auto"`` of bonsais: the power of two nearest N/128 in [512, 8192]. Measured on
the 14 scenes with the benchmark's cameras inside (geometric means of the work per primary / AO /
diffuse ray against the sweep's): N/32 0.980 / 0.938 / 0.896 with 5.6 % extra references, N/64
0.968 / 0.935 / 0.895 with 7.2 %, N/128 0.916 / 0.920 / 0.882 with 9.3 %, N/256 0.916 / 0.926 /
0.883 with 11.1 %; build times within noise of each other up to N/128, N/256 9 % slower. (Measured
before the issue 13 defaults; not measured again since.)"""


def partition_for(refs: References, geometry, opts, timer: PhaseTimer, refs_per_group: int = AUTO_REFS_PER_GROUP):
    """Run the split partition with the options of ``bonsais`` or ``sweep_pre``; returns the
    :class:`~bonsai_bvh.builders.split_partition.Partition` and the ``T`` used (for "auto", the
    power of two nearest N / ``refs_per_group`` in [512, 8192])."""
    n = refs.face.shape[0]
    t = auto_mini_tree_size(n, refs_per_group) if opts.mini_tree_size == "auto" else int(opts.mini_tree_size)
    with timer.phase("split partition"):
        part = split_partition(refs, geometry, t, float(opts.growth), float(opts.max_references), opts.split_mode,
                               float(opts.huge_straddler), bool(opts.shrink_one_sided), opts.huge_mode == "aside", int(opts.partition_planes),
                               int(opts.plane_levels))
    return part, t


@register_builder("bonsais", BonsaiSOptions, summary="BonsaiS: Bonsai whose partition splits triangles when the "
                  "SAH says so (the paper)", reference="Ganestam & Doggett, SAH guided spatial split partitioning "
                  "for fast BVH construction, Eurographics 2016", splits=True)
def build_bonsais(refs: References, geometry, opts: BonsaiSOptions, progress, workspace=None) -> BuildResult:
    timer = PhaseTimer(progress)
    part, t = partition_for(refs, geometry, opts, timer)
    groups = part.groups.copy()
    groups[:, 1] += groups[:, 0]  # (b, n) -> (b, e)
    held = refs.face.shape[0] * REF_BYTES + int(part.stats["partition_result_bytes"])
    # the mini trees build on the partition's 32-byte rows as they are (no packing)
    return bonsai_build(None, opts, timer, groups=groups, t=t, extra_stats=part.stats, held_bytes=held,
                        workspace=workspace, rows=part.rows)
