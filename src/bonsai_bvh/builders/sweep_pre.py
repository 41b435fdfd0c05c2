"""SweepPre: BonsaiS's SAH guided split partition used as a stand-alone pre-splitting pass, then a
full sweep SAH build from the root over the references it produced (Ganestam & Doggett,
Eurographics 2016, "may as well be used as a stand alone pre-split pass").
"""

from __future__ import annotations

import numpy as np

from ..kernels.jit import kernel
from ..options import SweepPreOptions
from ..registry import register_builder
from .bonsais import partition_for
from .common import BuildResult, PhaseTimer, References
from .sweep import sweep_build

AUTO_REFS_PER_GROUP = 64
"""``mini_tree_size="auto"`` of sweep_pre: the power of two nearest N/64 in [512, 8192] (the groups
only decide where the pre-splitting pass stops; not re-measured when bonsais moved to N/128)."""


@kernel
def gather_groups(lower, upper, face, groups, total):
    """The references of the groups ``(b, n)``, without the free space between them."""
    lo = np.empty((total, 3), np.float32)
    hi = np.empty((total, 3), np.float32)
    fc = np.empty(total, np.int32)
    k = 0
    for g in range(groups.shape[0]):
        for r in range(groups[g, 0], groups[g, 0] + groups[g, 1]):
            for c in range(3):
                lo[k, c] = lower[r, c]
                hi[k, c] = upper[r, c]
            fc[k] = face[r]
            k += 1
    return lo, hi, fc


@register_builder("sweep_pre", SweepPreOptions, summary="the BonsaiS partition as a pre-splitting pass, then full "
                  "sweep SAH (the paper's SweepPre)", reference="Ganestam & Doggett, Eurographics 2016", splits=True)
def build_sweep_pre(refs: References, geometry, opts: SweepPreOptions, progress) -> BuildResult:
    timer = PhaseTimer(progress)
    part, t = partition_for(refs, geometry, opts, timer, AUTO_REFS_PER_GROUP)
    with timer.phase("gather"):
        split_refs = References(*gather_groups(part.lower, part.upper, part.face, part.groups,
                                               int(part.stats["references_after_partition"])))
    result = sweep_build(split_refs, opts, timer)
    result.stats.update(part.stats, mini_tree_size=t)
    return result
