"""SweepPre: BonsaiS's SAH guided split partition used as a stand-alone pre-splitting pass, then a
full sweep SAH build from the root over the references it produced (Ganestam & Doggett,
Eurographics 2016, "may as well be used as a stand alone pre-split pass").
"""

from __future__ import annotations

from ..options import SweepPreOptions
from ..registry import register_builder
from .bonsais import partition_for
from .common import BuildResult, PhaseTimer, References
from .sweep import sweep_build

AUTO_REFS_PER_GROUP = 64
"""``mini_tree_size="auto"`` of sweep_pre: the power of two nearest N/64 in [512, 8192] (the groups
only decide where the pre-splitting pass stops; not re-measured when bonsais moved to N/128)."""


@register_builder("sweep_pre", SweepPreOptions, summary="the BonsaiS partition as a pre-splitting pass, then full "
                  "sweep SAH (the paper's SweepPre)", reference="Ganestam & Doggett, Eurographics 2016", splits=True)
def build_sweep_pre(refs: References, geometry, opts: SweepPreOptions, progress, workspace=None) -> BuildResult:
    timer = PhaseTimer(progress)
    part, t = partition_for(refs, geometry, opts, timer, AUTO_REFS_PER_GROUP)
    # the partition leaves its groups compact (they tile the rows): the sweep takes them as they
    # are, unpacked (the rows are let go before it runs)
    with timer.phase("unpack"):
        refs_out = References(*part.references())
        part.rows = None
    result = sweep_build(refs_out, opts, timer, workspace)
    result.stats.update(part.stats, mini_tree_size=t)
    return result
