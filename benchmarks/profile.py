"""Profile a build (and its traceable structure) or a trace with Linux ``perf``, kernels named.

Numba writes no perf map, so ``perf report`` shows its compiled kernels as bare addresses. This
script compiles every kernel in the process (a fresh, throw-away ``NUMBA_CACHE_DIR``: kernels loaded
from a cache keep no LLVM module to read names from), runs the work, then writes
``/tmp/perf-<pid>.map`` with the address range of every function of every compiled library (the
kernels, their inlined callees' out-of-line copies and the ``prange`` bodies), which ``perf report``
reads by itself::

    perf record -o /tmp/perf.data python benchmarks/profile.py ../shared/scenes/breakfast_room.ply.gz \\
        --method binned --repeats 100 --threads 1
    perf report -i /tmp/perf.data --no-children --sort sym

The compilation is in the profile too (``_PyEval_EvalFrameDefault``, ``gc_collect_main``, LLVM):
take enough repeats that the work dominates. ``--call-graph dwarf`` makes ``perf report`` take a
quarter of an hour on a 100 MB profile; the flat profile is the useful one.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time


def write_perf_map() -> int:
    """Write ``/tmp/perf-<pid>.map`` for the Numba kernels compiled in this process; returns the
    number of functions named."""
    import gc

    from numba.core.registry import CPUDispatcher

    libraries = {cres.library for obj in gc.get_objects() if isinstance(obj, CPUDispatcher)
                 for cres in obj.overloads.values()}
    addresses = {}
    for lib in libraries:
        module = getattr(lib, "_final_module", None)
        if module is None:
            continue
        for fn in module.functions:
            if fn.is_declaration:
                continue
            try:
                a = lib.get_pointer_to_function(fn.name)
            except Exception:  # a function LLVM dropped after inlining it everywhere
                continue
            if a:
                addresses[a] = fn.name
    items = sorted(addresses.items())
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        for (a, name), nxt in zip(items, items[1:] + [(items[-1][0] + 4096, "")] if items else []):
            fh.write(f"{a:x} {min(nxt[0] - a, 1 << 20):x} {name}\n")
    return len(items)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="a mesh file")
    ap.add_argument("--method", default="bonsais")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--trace", action="store_true", help="profile closest-hit tracing of 512 x 512 primary "
                    "rays (the benchmark's camera) instead of the build")
    args = ap.parse_args(argv)
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="bonsai-profile-")  # before numba is imported
    from bonsai_bvh.api import build
    from bonsai_bvh.io import load_mesh

    mesh = load_mesh(args.scene)
    bvh = build(mesh, method=args.method, n_threads=args.threads)
    if args.trace:
        from bonsai_bvh.bench.suite import make_rays

        o, d, _ = make_rays(mesh, 512, 0.1)["primary"]
        bvh.intersect(o, d, n_threads=args.threads)
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            bvh.intersect(o, d, n_threads=args.threads)
    else:
        bvh._packed(8)
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            build(mesh, method=args.method, n_threads=args.threads)._packed(8)
    dt = (time.perf_counter() - t0) / args.repeats
    n = write_perf_map()
    print(f"{'trace' if args.trace else 'build + structure'} {dt * 1e3:.1f} ms per repeat; "
          f"/tmp/perf-{os.getpid()}.map names {n} functions", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
