"""Profile a build (and its traceable structure) or a trace with Linux ``perf``, kernels named.

Numba writes no perf map, so ``perf report`` shows its compiled kernels as bare addresses. This
script compiles every kernel in the process (a fresh, throw-away ``NUMBA_CACHE_DIR``), runs the
work, then writes ``/tmp/perf-<pid>.map`` with the address range of every function of every
compiled library (the kernels, their out-of-line callees and the ``prange`` bodies; sizes from
the object code's symbol table, so ``nm`` from binutils is needed), which ``perf report`` reads
by itself::

    perf record -o /tmp/perf.data python benchmarks/profile.py ../shared/scenes/breakfast_room.ply.gz \\
        --method binned --repeats 100 --threads 1
    perf report -i /tmp/perf.data --no-children --sort sym

The compilation is in the profile too (``_PyEval_EvalFrameDefault``, ``gc_collect_main``, LLVM):
take enough repeats that the work dominates. Code that stays unnamed (bare addresses) lies outside
the dispatchers' libraries: at 2 threads most of it is two instructions of a waiting loop. ``--call-graph dwarf`` makes ``perf report`` take a
quarter of an hour on a 100 MB profile; the flat profile is the useful one.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def _symbols(lib):
    """``(offset, size, name)`` of the functions in ``lib``'s object code (``nm -S``), or None."""
    try:
        obj = lib._get_compiled_object()
    except Exception:
        return None
    with tempfile.NamedTemporaryFile(suffix=".o", delete=False) as fh:
        fh.write(obj)
    try:
        out = subprocess.run(["nm", "-S", "--defined-only", fh.name], capture_output=True, text=True).stdout
    except OSError:  # no binutils
        return None
    finally:
        os.unlink(fh.name)
    syms = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "tTwW":
            syms.append((int(parts[0], 16), int(parts[1], 16), parts[3]))
    return syms


def write_perf_map() -> int:
    """Write ``/tmp/perf-<pid>.map`` for the Numba kernels compiled in this process; returns the
    number of functions named.

    Each function gets its exact size from the symbol table of its library's object code (``nm``);
    the library's load address is the one most of its functions agree on (the ``NRT_*`` helpers
    that every library carries resolve to one shared copy and are left out of that vote). Sizes
    guessed from the distance to the next known function instead put other code's samples on
    whatever precedes it: a first version of this script charged a quarter of a build to
    ``NRT_decref`` that way."""
    import gc
    from collections import Counter

    from numba.core.registry import CPUDispatcher

    libraries = {cres.library for obj in gc.get_objects() if isinstance(obj, CPUDispatcher)
                 for cres in obj.overloads.values()}
    lines = []
    for lib in libraries:
        syms = _symbols(lib)
        if not syms:
            continue
        bases = Counter()
        for off, _, name in syms:
            if name.startswith("NRT_"):
                continue
            try:
                a = lib.get_pointer_to_function(name)
            except Exception:  # a function LLVM dropped after inlining it everywhere
                continue
            if a:
                bases[a - off] += 1
        if bases:
            base = bases.most_common(1)[0][0]
            lines += [f"{base + off:x} {size:x} {name}" for off, size, name in syms if size]
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return len(lines)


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
    else:  # the build with what tracing needs, as the benchmark times it (``BVH.prepare``)
        bvh.prepare()
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            build(mesh, method=args.method, n_threads=args.threads).prepare()
    dt = (time.perf_counter() - t0) / args.repeats
    n = write_perf_map()
    print(f"{'trace' if args.trace else 'build + structure'} {dt * 1e3:.1f} ms per repeat; "
          f"/tmp/perf-{os.getpid()}.map names {n} functions", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
