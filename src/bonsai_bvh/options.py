"""Builder options: one frozen dataclass per method, each field with a default and a one-line doc.

Shared fields come by inheritance from :class:`BuildOptions` (the cost model of
``DESIGN.md`` section 2 and the thread count), as madmann91/bvh's builder ``Config`` structs
inherit from each other. Each field declares its type and range once, in :func:`option`; the
check runs in ``__post_init__``, so an options object that exists is a valid one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields

from . import _validate


def option(default, doc: str, kind: str, low=None, high=None, choices=None, low_open=False):
    """A dataclass field with a documented default and a range check.

    ``kind`` is ``"int"``, ``"int_none"`` (None allowed), ``"float"``, ``"float_inf"`` (+inf
    allowed), ``"bool"``, ``"choice"`` (one of ``choices``, or an int in ``[low, high]`` when ``low``
    is given) or ``"threads"``.
    """
    return field(default=default, metadata={"doc": doc, "kind": kind, "low": low, "high": high,
                                            "choices": choices, "low_open": low_open})


def _check_field(f: dataclasses.Field, value):
    m = f.metadata
    kind = m.get("kind")
    name = f.name
    if kind == "int":
        return _validate.check_int(value, name, m["low"], m["high"])
    if kind == "float":
        return _validate.check_float(value, name, m["low"], m["high"], m["low_open"])
    if kind == "float_inf":  # like float, but +inf allowed (it switches the feature off)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value == float("inf"):
            return float(value)
        return _validate.check_float(value, name, m["low"], m["high"], m["low_open"])
    if kind == "int_none":
        return None if value is None else _validate.check_int(value, name, m["low"], m["high"])
    if kind == "bool":
        if not isinstance(value, bool):
            raise TypeError(f"{name} must be True or False, got {value!r}")
        return value
    if kind == "threads":
        if value is None:
            return None
        import numba

        return _validate.check_int(value, name, 1, numba.config.NUMBA_NUM_THREADS)
    if kind == "choice":
        # A choice may also be a number where the field allows it (e.g. mini_tree_size="auto" or 4096).
        if isinstance(value, str):
            if value not in m["choices"]:
                also = " or a number" if m["low"] is not None else ""
                raise ValueError(f"{name} must be one of {list(m['choices'])}{also}, got {value!r}")
            return value
        if m["low"] is not None:
            return _validate.check_int(value, name, m["low"], m["high"])
        raise ValueError(f"{name} must be one of {list(m['choices'])}, got {value!r}")
    return value


@dataclass(frozen=True)
class BuildOptions:
    """Options that every builder accepts (the cost model of DESIGN.md section 2 and threads)."""

    min_leaf_size: int | None = option(None, "nodes of at most this many references become leaves without a "
                                       "split search (None: 4, one leaf block of the SIMD tracer, or "
                                       "max_leaf_size if smaller)", "int_none", 1, 255)
    max_leaf_size: int = option(8, "largest leaf; above it a split is forced (median when the SAH finds none)",
                                "int", 1, 255)
    traversal_cost: float = option(1.0, "SAH cost C_t of visiting an inner node", "float", 0.0, 1e6)
    intersection_cost: float = option(1.0, "SAH cost C_i of one ray-triangle test", "float", 0.0, 1e6,
                                      low_open=True)
    n_threads: int | None = option(None, "threads for the build (None: Numba's default, all cores)", "threads")

    def __post_init__(self):
        for f in fields(self):
            object.__setattr__(self, f.name, _check_field(f, getattr(self, f.name)))
        if self.min_leaf_size is not None and self.min_leaf_size > self.max_leaf_size:
            raise ValueError(f"min_leaf_size ({self.min_leaf_size}) must not exceed max_leaf_size "
                             f"({self.max_leaf_size})")

    @property
    def min_leaf(self) -> int:
        """The effective ``min_leaf_size``: 4 by default, never above ``max_leaf_size``. The SIMD
        tracer tests a leaf's triangles four at a time (``layouts/packed.py``), so a leaf of up to four
        costs one block test, as Embree's ``minLeafSize`` of 4 assumes. Measured on Crytek Sponza
        (2 threads, quiet machine) against 2 (the old default): binned builds 132 -> 110 ms and
        bonsai 117 -> 100 ms (the smallest nodes skip their split search), the SIMD tracer ran 1 to
        8 % faster on primary, diffuse and AO rays at widths 4 and 8, half as many leaf blocks; the
        per-triangle SAH, which counts a leaf of four as four tests, rises 3 to 5 % (binned 75.9 ->
        78.5, bonsais 59.8 -> 63.0). Measured again on all 14 scenes of ``../shared/scenes``
        (``benchmarks/bench_min_leaf.py``, bonsai, SIMD 8-wide, 2 threads) against 1: builds 1.15x
        faster and rays/s x1.04 / x1.08 / x1.09 (primary / diffuse / AO), faster on 13 scenes;
        Staircase, whose large steps make leaves of four large triangles, traces 6 to 15 % faster
        with 1."""
        return min(4, self.max_leaf_size) if self.min_leaf_size is None else self.min_leaf_size

    def cost_args(self) -> tuple:
        """``(traversal_cost, intersection_cost, min_leaf_size, max_leaf_size)`` as kernel arguments."""
        return (float(self.traversal_cost), float(self.intersection_cost), int(self.min_leaf),
                int(self.max_leaf_size))

    @classmethod
    def describe(cls) -> list[tuple[str, object, str]]:
        """``(name, default, doc)`` for every field, for help texts and the README."""
        return [(f.name, f.default, f.metadata.get("doc", "")) for f in fields(cls)]

    def as_dict(self) -> dict:
        """The options as a plain dict (JSON-serialisable)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SweepOptions(BuildOptions):
    """Full sweep SAH: every split position between consecutive centroids on every axis."""


@dataclass(frozen=True)
class BinnedOptions(BuildOptions):
    """Binned SAH (Wald 2007) with ``n_bins`` bins per axis."""

    n_bins: int = option(32, "bins per axis for the SAH evaluation (Embree uses 32)", "int", 2, 256)


def make_options(options_cls: type[BuildOptions], method: str, options: BuildOptions | None,
                 kwargs: dict) -> BuildOptions:
    """Build the options object of ``method`` from keyword arguments or an options instance.

    Raises ``TypeError`` for an unknown keyword (listing the valid ones), for an options object
    of another class, or when both an object and keywords are given.
    """
    if options is not None:
        if kwargs:
            raise TypeError(f"pass either options= or keyword options, not both (got options= and {sorted(kwargs)})")
        if type(options) is not options_cls:
            raise TypeError(f"method {method!r} takes options of type {options_cls.__name__}, "
                            f"got {type(options).__name__}")
        return options
    valid = [f.name for f in fields(options_cls)]
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise TypeError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                        f"for method {method!r}; valid options: {', '.join(valid)}")
    return options_cls(**kwargs)


@dataclass(frozen=True)
class BonsaiOptions(BuildOptions):
    """Bonsai mini trees (JCGT 2015): midpoint partition into groups, mini trees in parallel (binned
    SAH by default, the paper's sweep SAH as an option), pruning, sweep SAH top tree."""

    mini_tree_size: int | str = option("auto", "largest group of the midpoint partition (mini tree size T); "
                                       "'auto': the power of two nearest N/256 (bonsai) or N/128 (bonsais) "
                                       "in [512, 8192]",
                                       "choice", 2, 1 << 24, choices=("auto",))
    pruning_threshold: float = option(0.95, "open mini-tree nodes whose area exceeds this fraction of the mean "
                                      "mini-tree root area (the authors' 0.95; inf: no pruning)", "float_inf", 0.0,
                                      None, low_open=True)
    pruning_repeat: bool = option(False, "the authors' last variant: multiply the threshold by 0.4 until there "
                                  "are 10 times as many top-tree leaves as mini trees", "bool")
    top_treelets: int = option(4, "passes of treelet restructuring (Karras & Aila 2013, 7 leaves, exact) over "
                               "the top tree (0: the sweep's top tree as it is; measured on the 14 scenes, 8-wide: 2 "
                               "passes do 3-4 % less work per ray than 0, 4 another 1 % less, the build as fast)",
                               "int", 0, 16)
    mini_trees: str = option("binned", "how each group's mini tree is built: 'binned' (binned SAH over 32-byte "
                             "rows, the binned builder's vector kernels; measured on the 14 scenes, 8-wide: work "
                             "per ray 0.99-1.00 of the sweep's, build 0.81-0.85) or 'sweep' (the paper's improved "
                             "sweep SAH)", "choice", None, None, choices=("binned", "sweep"))


@dataclass(frozen=True)
class BonsaiSOptions(BonsaiOptions):
    """BonsaiS (EG 2016): Bonsai whose midpoint partition splits triangles when the SAH says so."""

    growth: float = option(0.2, "reference memory: triangles x (1 + growth) at first, and this much more room "
                           "whenever splits do not fit (the slides' +20 %)", "float", 0.0, 10.0)
    max_references: float = option(2.0, "hard cap on references, as a multiple of the triangle count; above it "
                                   "no more triangles are split", "float", 1.0, 64.0)
    split_mode: str = option("mixed", "'per_reference': decide each straddler on its own; 'all': split every "
                             "straddler of a group or none (the two costs as written); 'mixed' (measured best): "
                             "the cheapest of keep all, split all and per reference", "choice",
                             None, None, choices=("per_reference", "all", "mixed"))
    huge_straddler: float = option(float("inf"), "never split a straddler whose box has more than this fraction "
                                   "of its group's box area (inf: no such rule)", "float_inf", 0.0, None,
                                   low_open=True)
    shrink_one_sided: bool = option(False, "per reference: a straddler whose triangle lies on one side inside "
                                    "its box (an earlier piece) takes that piece's box", "bool")
    huge_mode: str = option("keep", "what huge_straddler does: 'keep' the straddler whole; 'aside': leave every "
                            "huge row out of the costs, always split huge straddlers, and give each huge row a "
                            "top-tree leaf of its own", "choice", None, None, choices=("keep", "aside"))
    partition_planes: int = option(0, "candidate planes of the partition besides the midpoint: with k > 0 the "
                                   "best of k object bins and of k spatial bins per axis, the cheapest outcome "
                                   "wins (0: the midpoint only, the paper; 16 on 3 levels cost 35 % more build "
                                   "time for 1-3 % more work per ray, 8-wide)", "int", 0, 64)
    plane_levels: int = option(3, "partition_planes applies to the first this many levels of the partition "
                               "(the midpoint below; on every level it cost Staircase 44 % more work per ray)",
                               "int", 1, 64)


@dataclass(frozen=True)
class SweepPreOptions(SweepOptions):
    """SweepPre (EG 2016): BonsaiS's split partition as a pre-splitting pass, then full sweep SAH."""

    mini_tree_size: int | str = option("auto", "the split partition stops at groups of this size "
                                       "('auto': the power of two nearest N/64 in [512, 8192])", "choice", 2, 1 << 24,
                                       choices=("auto",))
    growth: float = option(0.2, "as for bonsais", "float", 0.0, 10.0)
    max_references: float = option(2.0, "as for bonsais", "float", 1.0, 64.0)
    split_mode: str = option("per_reference", "as for bonsais", "choice", None, None,
                             choices=("per_reference", "all", "mixed"))
    huge_straddler: float = option(float("inf"), "as for bonsais", "float_inf", 0.0, None, low_open=True)
    shrink_one_sided: bool = option(False, "as for bonsais", "bool")
    huge_mode: str = option("keep", "as for bonsais", "choice", None, None, choices=("keep", "aside"))
    partition_planes: int = option(0, "as for bonsais", "int", 0, 64)
    plane_levels: int = option(64, "as for bonsais", "int", 1, 64)


@dataclass(frozen=True)
class SBVHOptions(BinnedOptions):
    """SBVH (Stich, Friedrich, Dietrich 2009), the paper's BinnedS: binned object splits and, where
    the object split's children overlap, binned spatial splits with triangles clipped into the bins."""

    spatial_bins: int = option(16, "bins per axis for spatial splits (Embree uses 16)", "int", 2, 256)
    alpha: float = option(1e-5, "try a spatial split when the best object split's children overlap by at "
                          "least alpha times the root's area (Stich et al.'s 1e-5)", "float", 0.0, 1.0)
    max_references: float = option(2.0, "budget: references at most this multiple of the triangle count",
                                   "float", 1.0, 64.0)
    unsplitting: bool = option(True, "reference unsplitting: keep a straddler whole on one side when that "
                               "is cheaper than splitting it", "bool")
    variant: str = option("sbvh", "'sbvh': as above; 'binneds': Embree 2.7's BinnedS, the paper's baseline "
                          "(spatial splits only where the object children overlap by >= 0.2 of the node's area, "
                          "no unsplitting, each triangle a budget of 4 + min(123, ceil(10 N A_i / sum A)) "
                          "references, no global cap: alpha, unsplitting and max_references are ignored)",
                          "choice", None, None, choices=("sbvh", "binneds"))


@dataclass(frozen=True)
class BinnedPreOptions(BinnedOptions):
    """Embree-style pre-splitting (the paper's BinnedPre), then binned SAH."""

    presplit_factor: float = option(1.5, "reference budget as a multiple of the triangle count (Embree 2.7: 1.5)",
                                    "float", 1.0, 64.0)
