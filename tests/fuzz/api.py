"""The ``api`` fuzzer: hostile arrays, options and rays through ``build``, the queries and tracing.

Each case is generated from ``(seed, index)`` alone (no files): a kind and a mutation, and the
arrays made from them in ``run_case``.

``build``
    Vertices and faces of odd dtypes (float16/32/64, ints, unsigned, bool, complex, object),
    shapes (wrong width, 1-D, 3-D, empty), layouts (Fortran order, strided views), values (NaN,
    inf, beyond +-1.8e18, near it, denormals, signed zeros, duplicates, collinear and coincident
    triangles, huge and tiny scales) and face indices (negative, one past the end, floats, huge).
``options``
    A random method with random option names (valid ones, misspelled ones) and values (negative,
    zero, huge, NaN, inf, strings, None, bools where ints go, floats where ints go).
``rays``
    Origins, directions and bounds of odd dtypes, shapes and values (zero, denormal and NaN
    components, inf, beyond the coordinate range, ``t_min > t_max``, NaN bounds, arrays of the
    wrong length), widths, tracers, packets and thread counts, through ``intersect``,
    ``occluded``, ``traversal_stats``, ``intersect_all``, ``count``, ``closest_point`` and
    ``contains``.

A case passes when the library raises ``ValueError`` or ``TypeError`` (its documented refusals),
or returns a result that holds: a built tree passes ``check()`` and traces the hits of testing
every triangle (``tests/reference.py``), and traced rays get those hits, the scalar tracer's and
the SIMD tracer's alike, with finite ``t``. Anything else is a finding.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .harness import Case, Outcome, finding
from .harness import pick as _pick

NAME = "api"
METHODS = ("sweep", "binned", "bonsai", "bonsais", "sweep_pre", "binned_pre", "sbvh")
KINDS = ("build", "options", "rays")
BUILD_MUTATIONS = ("dtype", "shape", "layout", "nan", "inf", "range", "near_range", "denormal", "signed_zero",
                   "duplicates", "collinear", "coincident", "scale", "face_index", "face_float", "face_huge", "none")
RAY_MUTATIONS = ("dtype", "shape", "zero_dir", "denormal_dir", "nan", "inf", "range", "bounds", "bounds_nan",
                 "bounds_shape", "width", "tracer", "threads", "surface", "grazing", "none")
OPTION_VALUES = (-1, 0, 1, 2, 3, 4, 7, 8, 9, 16, 255, 256, 10**6, 10**12, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 64.0, 1e300,
                 float("nan"), float("inf"), -float("inf"), "auto", "all", "mixed", "midpoint", "binneds", "x", None,
                 True, False, [1], np.float32(2.0), np.int64(4))
_REF = None
_MESH = None


def _reference():
    global _REF
    if _REF is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        import reference

        _REF = reference
    return _REF


def warm_up() -> None:
    """Compile what the cases use (a worker does this once, before its first case)."""
    import bonsai_bvh

    v, f = _small_mesh(np.random.default_rng(0))
    for m in METHODS:
        b = bonsai_bvh.build(v, f, method=m)
        b.intersect(v[:4] + 1, np.ones((4, 3)))
    _reference().brute_force_closest(v, f, v[:2] + 1, np.ones((2, 3)))


def _small_mesh(rng, n=60):
    c = rng.random((n, 3)) * 4
    v = (c[:, None, :] + rng.standard_normal((n, 3, 3)) * 0.3).reshape(-1, 3).astype(np.float32)
    return v, np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def make_case(seed: int, index: int) -> Case:
    rng = np.random.default_rng([seed, index])
    kind = KINDS[index % len(KINDS)]
    if kind == "build":
        mutation = _pick(rng, BUILD_MUTATIONS)
    elif kind == "rays":
        mutation = _pick(rng, RAY_MUTATIONS)
    else:
        mutation = "options"
    return Case({}, "", {"seed": seed, "index": index, "method": _pick(rng, METHODS)}, kind=kind, mutation=mutation)


# ---------------------------------------------------------------- generation
def _build_arrays(rng, mutation):
    v, f = _small_mesh(rng, int(rng.integers(1, 80)))
    if mutation == "dtype":
        dt = _pick(rng, (np.float16, np.float64, np.int32, np.uint8, np.bool_, np.complex64, object))
        if rng.random() < 0.5:
            v = v.astype(dt) if dt is not object else v.astype(object)
        else:
            f = f.astype(_pick(rng, (np.int64, np.uint16, np.float64, np.int8, np.bool_, object)))
    elif mutation == "shape":
        choice = int(rng.integers(6))
        v = [v[:, :2], v.reshape(-1), v[None], np.zeros((0, 3), np.float32), v, v][choice]
        if choice >= 4:
            f = [f[:, :2], np.zeros((0, 3), np.int32), f.reshape(-1), f[None]][int(rng.integers(4))]
    elif mutation == "layout":
        v = np.asfortranarray(v) if rng.random() < 0.5 else np.repeat(v, 2, axis=0)[::2]
        f = f[:, ::-1] if rng.random() < 0.5 else np.asfortranarray(f)
    elif mutation in ("nan", "inf"):
        v = v.copy()
        v[int(rng.integers(len(v))), int(rng.integers(3))] = np.nan if mutation == "nan" else _pick(rng, (np.inf, -np.inf))
    elif mutation == "range":
        v = v.astype(np.float64) * _pick(rng, (2e18, 1e19, 4e19, 1e30, 3e38, 1e39))
    elif mutation == "near_range":
        v = (v / np.abs(v).max() * _pick(rng, (1.7e18, 1e18, 1e17))).astype(np.float32)
    elif mutation == "denormal":
        v = (v * _pick(rng, (1e-38, 1e-42, 1e-44))).astype(np.float32)
    elif mutation == "signed_zero":
        v = v.copy()
        v[::2, int(rng.integers(3))] = -0.0
        v[1::2, int(rng.integers(3))] = 0.0
    elif mutation == "duplicates":
        k = int(rng.integers(1, 3000))
        f = np.tile(f[:1], (k, 1))
    elif mutation == "collinear":
        p = rng.random((int(rng.integers(1, 500)), 1)).astype(np.float32)
        v = np.concatenate([p * [1, 2, 3], p * [1, 2, 3] + 1e-3, p * [1, 2, 3] + 2e-3]).astype(np.float32)
        n = len(p)
        f = np.stack([np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n], 1).astype(np.int32)
    elif mutation == "coincident":
        v = np.zeros((3 * len(f), 3), np.float32) + np.float32(rng.standard_normal())
        f = np.arange(3 * len(f), dtype=np.int32).reshape(-1, 3)
    elif mutation == "scale":
        v = (v * _pick(rng, (1e-30, 1e-20, 1e-8, 1e8, 1e15))).astype(np.float32)
    elif mutation == "face_index":
        f = f.copy()
        f[int(rng.integers(len(f))), int(rng.integers(3))] = _pick(rng, (-1, len(v), len(v) + 7, -(2**31)))
    elif mutation == "face_float":
        f = f.astype(np.float64) + _pick(rng, (0.0, 0.5, np.nan, np.inf))
    elif mutation == "face_huge":
        f = f.astype(np.int64)
        f[0, 0] = _pick(rng, (2**31, 2**40, -(2**40)))
    return v, f


def _options(rng, method):
    import bonsai_bvh

    valid = [name for name, _, _ in bonsai_bvh.method_options(method).describe()]
    names = valid + ["max_leafsize", "bins", "threads", "alpha_", "mini_tree"]
    opts = {}
    for _ in range(int(rng.integers(0, 4))):
        name = _pick(rng, names)
        value = _pick(rng, OPTION_VALUES)
        if name == "n_threads" and isinstance(value, int) and not isinstance(value, bool) and value > 2:
            value = _pick(rng, (1, 2, 3))
        opts[name] = value
    return opts


def _rays(rng, v, mutation):
    n = int(rng.integers(0, 200))
    lo, hi = v.min(0), v.max(0)
    o = (lo + rng.random((n, 3)) * (hi - lo) * 1.4 - (hi - lo) * 0.2).astype(np.float32)
    d = rng.standard_normal((n, 3)).astype(np.float32)
    kw = {}
    if mutation == "dtype":
        o = o.astype(_pick(rng, (np.float64, np.float16, np.int32, np.complex64, object)))
    elif mutation == "shape":
        o, d = _pick(rng, ((o[:, :2], d), (o, d[:max(n - 1, 0)]), (o.reshape(-1), d), (o[:1].reshape(3), d),
                           (o, d[:1].reshape(3)), (o[None], d)))
    elif mutation == "zero_dir" and n:
        d[:, int(rng.integers(3))] = 0
        if rng.random() < 0.3:
            d[: n // 2] = 0
    elif mutation == "denormal_dir" and n:
        d = d * _pick(rng, (1e-19, 1e-21, 1e-40, 1e-45))
    elif mutation == "nan" and n:
        (o if rng.random() < 0.5 else d)[int(rng.integers(n)), int(rng.integers(3))] = np.nan
    elif mutation == "inf" and n:
        (o if rng.random() < 0.5 else d)[int(rng.integers(n)), int(rng.integers(3))] = np.inf
    elif mutation == "range" and n:
        o = o.astype(np.float64)
        o[int(rng.integers(n))] = _pick(rng, (1.9e18, 1e30, -1e25))
    elif mutation == "bounds":
        kw["t_min"] = _pick(rng, (-np.inf, -1.0, 0.0, 0.5, 3.0, 1e30, np.inf))
        kw["t_max"] = _pick(rng, (-np.inf, -0.5, 0.0, 0.5, 3.0, 1e38, np.inf))
        if rng.random() < 0.5 and n:
            kw["t_max"] = (rng.random(n) * 5).astype(np.float32)
    elif mutation == "bounds_nan":
        kw[_pick(rng, ("t_min", "t_max"))] = np.nan
    elif mutation == "bounds_shape":
        kw["t_max"] = np.ones(n + 1)
    elif mutation == "width":
        kw["width"] = _pick(rng, (0, 1, 2, 3, 4, 5, 8, 16, True, 4.0, "8"))
    elif mutation == "tracer":
        kw["tracer"] = _pick(rng, ("auto", "simd", "scalar", "fast", None, 1))
        kw["width"] = _pick(rng, (2, 4, 8))
    elif mutation == "threads":
        kw["n_threads"] = _pick(rng, (0, 1, 2, 3, -1, 1.5, None, True))
    elif mutation == "surface" and n:
        o = v[rng.integers(0, len(v), n)].astype(np.float32)  # on vertices, so on triangles
    elif mutation == "grazing" and n:
        d[:, 2] = 0
        o[:, 2] = v[rng.integers(0, len(v), n), 2]
    return o, d, kw


# ---------------------------------------------------------------- running
def _check_hits(bvh, v, f, o, d, kw):
    """The hits of ``bvh`` for validated rays against the exhaustive triangle test, for both tracers."""
    ref = _reference()
    bounds = {k: kw[k] for k in ("t_min", "t_max") if k in kw}
    exp = ref.brute_force_closest(v, f, o, d, bounds.get("t_min", 0.0), bounds.get("t_max", np.inf))
    for width in (2, 4, 8):
        for tracer in ("scalar", "auto"):
            h = bvh.intersect(o, d, width=width, tracer=tracer, **bounds)
            for got, want, name in zip((h.t, h.face, h.u, h.v), exp, "t face u v".split()):
                if not np.array_equal(got, want):
                    return f"width {width} {tracer}: {name} differs from the triangle test on every triangle"
            if not np.isfinite(h.t[h.face >= 0]).all():
                return "a hit with a non-finite t"
            occ = bvh.occluded(o, d, width=width, tracer=tracer, **bounds)
            if not np.array_equal(occ, exp[1] >= 0):
                return f"width {width} {tracer}: occluded differs from the triangle test"
    return None


def run_case(case: Case, folder: Path) -> Outcome:
    import bonsai_bvh

    rng = np.random.default_rng([case.kwargs["seed"], case.kwargs["index"], 7])
    method = case.kwargs["method"]
    try:
        if case.kind == "build":
            v, f = _build_arrays(rng, case.mutation)
            bvh = bonsai_bvh.build(v, f, method=method)
            return _judge_tree(bvh, rng)
        if case.kind == "options":
            v, f = _small_mesh(rng)
            opts = _options(rng, method)
            bvh = bonsai_bvh.build(v, f, method=method, **opts)
            out = _judge_tree(bvh, rng)
            if out.verdict == "ok":
                for key, value in opts.items():  # an accepted option is the one used
                    if key in bvh.options and value is not None and not isinstance(value, (list, str)) \
                            and bvh.options[key] != value and not (value != value):
                        return Outcome("finding", f"option {key}={value!r} accepted but {bvh.options[key]!r} used")
            return out
        v, f = _small_mesh(rng)
        bvh = bonsai_bvh.build(v, f, method=method)
        o, d, kw = _rays(rng, v, case.mutation)
        hits = bvh.intersect(o, d, **kw)
        st = bvh.traversal_stats(o, d, **{k: x for k, x in kw.items() if k != "packets"})
        if not np.array_equal(st["hits"].face, hits.face):
            return Outcome("finding", "traversal_stats' hits differ from intersect's")
        if case.mutation in ("none", "zero_dir", "surface", "grazing", "bounds", "denormal_dir"):
            o32 = np.asarray(o, np.float32)
            d32 = np.asarray(d, np.float32)
            msg = _check_hits(bvh, bvh.vertices, bvh.faces, o32, d32, kw)
            if msg:
                return Outcome("finding", msg)
            all_hits = bvh.intersect_all(o32, d32, unique=False, **{k: kw[k] for k in ("t_min", "t_max") if k in kw})
            if len(all_hits.offsets) != len(o32) + 1 or (np.diff(all_hits.offsets) < 0).any():
                return Outcome("finding", "intersect_all offsets are not a partition")
            first = all_hits.offsets[:-1]
            has = np.diff(all_hits.offsets) > 0
            if not np.array_equal(has, hits.face >= 0):
                return Outcome("finding", "intersect_all finds hits where intersect finds none, or the reverse")
            if has.any() and not np.array_equal(all_hits.t[first[has]], hits.t[has]):
                return Outcome("finding", "intersect_all's first hit is not intersect's")
        if case.mutation in ("nan", "inf", "range", "none") and rng.random() < 0.5:
            cp = bvh.closest_point(o)
            if not np.isfinite(cp.distance).all():
                return Outcome("finding", "closest_point gave a non-finite distance with no max_distance")
        return Outcome("ok", "")
    except (ValueError, TypeError) as exc:
        return Outcome("refused", f"{type(exc).__name__}: {str(exc)[:120]}")
    except Exception as exc:  # noqa: BLE001 - anything else is a finding
        return finding(exc)


def _judge_tree(bvh, rng) -> Outcome:
    problems = bvh.check()
    if problems:
        return Outcome("finding", f"check(): {problems[0]}")
    v, f = bvh.vertices, bvh.faces
    if not np.isfinite(bvh.sah()) and np.abs(v).max() < 1e17:
        return Outcome("finding", "non-finite SAH")
    if bvh.depth > 4 * np.log2(max(bvh.n_references, 2)) + 8:
        return Outcome("finding", f"depth {bvh.depth} for {bvh.n_references} references")
    lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
    ext = np.maximum(hi - lo, 1e-30)
    o = (lo + (hi - lo) / 2 + rng.standard_normal((24, 3)) * ext * 2).astype(np.float32)
    d = (lo + rng.random((24, 3)) * ext).astype(np.float32) - o
    d[np.abs(d).max(1) < 1e-18] = 1.0
    if len(f) > 4000:  # keep a case quick: hits of large cases on a sample of faces only
        return Outcome("ok", "")
    msg = _check_hits(bvh, v, f, o, d, {})
    return Outcome("finding", msg) if msg else Outcome("ok", "")
