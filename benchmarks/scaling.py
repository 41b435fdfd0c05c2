"""Paired thread scaling: the build (and its traceable structure) at two thread counts, alternated.

The benchmark times every thread count of a builder one after the other, so its 1 -> 2 thread
ratios carry the machine's drift between those minutes (on this shared 2-core machine the same
ratio read 1.22x and 2.69x in one run, BENCHMARKS.md). Here each round builds at both counts, in
alternating order (1, 2, then 2, 1, ...), each build followed by ``BVH.prepare()`` as the benchmark
times it, and the speed-up is the median of the per-round ratios ``time(lo) / time(hi)``; each
phase's ratio likewise, so the phases that do not scale show::

    python benchmarks/scaling.py ../shared/scenes/crytek_sponza.ply.gz --methods bonsai,bonsais \\
        --threads 1,2 --rounds 9 [--json out.json]

The trees at both counts must be equal (the builders' contract); the script checks it once per
scene and method.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import bonsai_bvh
from bonsai_bvh._runtime import thread_limit
from bonsai_bvh.io import load_mesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab import _same_tree  # noqa: E402  (the trees' comparison of benchmarks/ab.py)


def _timed(mesh, method, threads):
    t0 = time.perf_counter()
    bvh = bonsai_bvh.build(mesh.vertices, mesh.faces, method=method, n_threads=threads)
    with thread_limit(threads):
        bvh.prepare()
    return time.perf_counter() - t0, {**bvh.phases, **bvh.trace_phases}, bvh


def scaling(mesh, method, lo, hi, rounds):
    """``{"speedup": median of time(lo) / time(hi) per round, "time_lo", "time_hi": medians (s),
    "phases": {phase: [median time at lo, at hi, paired speed-up]}, "same_tree": bool}``."""
    _, _, a = _timed(mesh, method, lo)  # warm-up (compilation), and the trees compared
    _, _, b = _timed(mesh, method, hi)
    same = _same_tree(a, b)
    del a, b
    t = {lo: [], hi: []}
    ph = {lo: [], hi: []}
    for r in range(rounds):
        for th in ((lo, hi) if r % 2 == 0 else (hi, lo)):
            s, p, bvh = _timed(mesh, method, th)
            del bvh
            t[th].append(s)
            ph[th].append(p)
    a, b = np.array(t[lo]), np.array(t[hi])
    phases = {}
    for name in ph[lo][0]:
        pa = np.array([p[name] for p in ph[lo]])
        pb = np.array([p.get(name, np.nan) for p in ph[hi]])
        phases[name] = [float(np.median(pa)), float(np.median(pb)), float(np.median(pa / pb))]
    return {"speedup": float(np.median(a / b)), "time_lo": float(np.median(a)), "time_hi": float(np.median(b)),
            "phases": phases, "same_tree": bool(same)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+", help="mesh files")
    ap.add_argument("--methods", default="bonsai,bonsais")
    ap.add_argument("--threads", default="1,2", help="the two thread counts, low,high")
    ap.add_argument("--rounds", type=int, default=9, help="timed rounds (after one warm-up build at each count)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.threads.split(","))
    out, bad = [], 0
    for path in args.scenes:
        mesh = load_mesh(path)
        for method in args.methods.split(","):
            r = scaling(mesh, method, lo, hi, args.rounds)
            bad += not r["same_tree"]
            out.append({"scene": Path(path).name, "triangles": int(mesh.faces.shape[0]), "method": method,
                        "threads": [lo, hi], "rounds": args.rounds, **r})
            print(f"{Path(path).name[:22]:22s} {method:8s} {lo}T {1e3 * r['time_lo']:7.1f}  {hi}T "
                  f"{1e3 * r['time_hi']:7.1f} ms  speed-up paired median {r['speedup']:.2f}x"
                  + ("" if r["same_tree"] else "  THE TREES DIFFER"), flush=True)
            for name, (pa, pb, s) in r["phases"].items():
                print(f"{'':22s}   {name:26s} {1e3 * pa:7.2f}  {1e3 * pb:7.2f} ms  {s:5.2f}x", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
