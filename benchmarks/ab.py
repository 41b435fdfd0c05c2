"""Paired A/B build timing of two versions of the package in one process.

This 2-core shared machine's noise between sequential runs reaches +-20 % within minutes (the
same build 95 ms, then 117 ms), so two versions timed one after the other tell little. This script
imports both versions side by side and builds alternately (A then B, then B then A, ...), each
build followed by the traceable structure (``BVH.prepare()``, as the benchmark times it), and
reports the median of the per-round ratios B / A, which was stable to 1-2 % here.

Each version is ``src/bonsai_bvh`` of a git ref (``git archive``) or of the working tree
(``WORKTREE``), copied under a cache directory as a package of its own name (``bvh_<key>``: the
package uses relative imports only). The copies keep their Numba caches between runs; a version's
first run compiles its kernels (minutes). It checks that both versions build the same tree
(node boxes, children and references equal) unless ``--no-check``::

    python benchmarks/ab.py HEAD WORKTREE ../shared/scenes/breakfast_room.ply.gz \\
        --methods binned,bonsai --threads 1,2 --rounds 7

``--trace`` times the traces of both versions' trees instead (the benchmark's ray sets, hits
required equal), alternating in the same way.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CACHE = Path(os.environ.get("BONSAI_AB_CACHE", Path(tempfile.gettempdir()) / "bonsai-ab"))


def _tree_key(files: dict[str, bytes]) -> str:
    h = hashlib.sha1()
    for name in sorted(files):
        h.update(name.encode())
        h.update(files[name])
    return h.hexdigest()[:12]


def _files_of(ref: str) -> dict[str, bytes]:
    """``{relative path: bytes}`` of ``src/bonsai_bvh`` at a git ref, or in the working tree."""
    if ref == "WORKTREE":
        base = ROOT / "src" / "bonsai_bvh"
        return {str(p.relative_to(base)): p.read_bytes() for p in base.rglob("*")
                if p.is_file() and "__pycache__" not in p.parts}
    data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", ref, "src/bonsai_bvh"],
                          check=True, capture_output=True).stdout
    files = {}
    with tempfile.TemporaryFile() as fh:
        fh.write(data)
        fh.seek(0)
        with tarfile.open(fileobj=fh) as tar:
            for m in tar.getmembers():
                if m.isfile():
                    files[m.name[len("src/bonsai_bvh/"):]] = tar.extractfile(m).read()
    return files


def load_version(ref: str):
    """Import ``src/bonsai_bvh`` of ``ref`` as a package of its own; returns ``(module, name)``."""
    files = _files_of(ref)
    name = "bvh_" + _tree_key(files)
    pkg = CACHE / name / name
    if not pkg.exists():
        tmp = CACHE / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        for rel, data in files.items():
            p = tmp / name / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        tmp.rename(CACHE / name)
    sys.path.insert(0, str(CACHE / name))
    return importlib.import_module(name), name


def _same_tree(a, b) -> bool:
    pairs = [(a.nodes.lower, b.nodes.lower), (a.nodes.upper, b.nodes.upper), (a.nodes.first, b.nodes.first),
             (a.nodes.count, b.nodes.count), (a.prim_ids, b.prim_ids), (a.ref_lower, b.ref_lower),
             (a.ref_upper, b.ref_upper)]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs)


def _trace_pairs(A, B, mesh, path, args) -> int:
    """Paired trace timings of A's and B's trees (each version traces its own tree of the same
    rays); returns the number of ray sets whose hits differ."""
    rays = importlib.import_module(A.__name__ + ".bench.suite").make_rays(mesh, args.size, 0.1)
    bad = 0
    for method in args.methods.split(","):
        for th in [int(t) for t in args.threads.split(",")]:
            trees = {k: m.build(mesh.vertices, mesh.faces, method=method, n_threads=th) for k, m in (("A", A), ("B", B))}
            for t in trees.values():
                t.prepare()
            for name in ("primary", "ao", "diffuse"):
                o, d, tmax = rays[name]
                kinds = {"closest": lambda t: t.intersect(o, d, t_max=tmax, n_threads=th, packets=False),
                         "any": lambda t: t.occluded(o, d, t_max=tmax, n_threads=th)}
                if name == "primary":
                    kinds["packets"] = lambda t: t.intersect(o, d, t_max=tmax, n_threads=th, packets=True)
                for kind, fn in kinds.items():
                    ra, rb = fn(trees["A"]), fn(trees["B"])
                    same = (np.array_equal(ra, rb) if kind == "any" else
                            np.array_equal(ra.t, rb.t) and np.array_equal(ra.face, rb.face))
                    if not same:
                        print(f"{path}: {method}: {name} {kind}: the two versions hit differently", flush=True)
                        bad += 1
                    ts = {"A": [], "B": []}
                    for r in range(args.rounds):
                        for key in (("A", "B") if r % 2 == 0 else ("B", "A")):
                            t0 = time.perf_counter()
                            fn(trees[key])
                            ts[key].append(time.perf_counter() - t0)
                    a, b = np.array(ts["A"]), np.array(ts["B"])
                    print(f"{Path(path).name[:22]:22s} {method:8s} {th}T  {name:8s} {kind:8s} A {len(o) / np.median(a) / 1e6:6.2f}"
                          f"  B {len(o) / np.median(b) / 1e6:6.2f} Mrays/s  B/A time paired median {np.median(b / a):.3f}",
                          flush=True)
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="git ref of version A, or WORKTREE")
    ap.add_argument("b", help="git ref of version B, or WORKTREE")
    ap.add_argument("scenes", nargs="+", help="mesh files")
    ap.add_argument("--methods", default="binned,bonsai,bonsais,sbvh")
    ap.add_argument("--threads", default="2", help="comma-separated thread counts")
    ap.add_argument("--rounds", type=int, default=7, help="timed rounds (after one warm-up round)")
    ap.add_argument("--no-check", action="store_true", help="do not require equal trees")
    ap.add_argument("--trace", action="store_true",
                    help="time the traces instead of the builds: the benchmark's primary, AO and diffuse rays "
                         "(closest and any hit; primary also in packets), hits required equal")
    ap.add_argument("--size", type=int, default=512, help="--trace: primary rays size x size (default 512)")
    ap.add_argument("--phases", action="store_true",
                    help="also print each phase's paired median (bvh.phases and the traceable structure's)")
    args = ap.parse_args(argv)
    A, name_a = load_version(args.a)
    B, name_b = load_version(args.b)
    print(f"A = {args.a} ({name_a}), B = {args.b} ({name_b}); compiling on first use", flush=True)
    bad = 0
    for path in args.scenes:
        mesh = importlib.import_module(name_a + ".io").load_mesh(path)
        if args.trace:
            bad += _trace_pairs(A, B, mesh, path, args)
            continue
        for method in args.methods.split(","):
            for th in [int(t) for t in args.threads.split(",")]:
                ts = {"A": [], "B": []}
                ph = {"A": [], "B": []}
                for r in range(args.rounds + 1):
                    order = (("A", A), ("B", B)) if r % 2 == 0 else (("B", B), ("A", A))
                    built = {}
                    for key, mod in order:
                        t0 = time.perf_counter()
                        bvh = mod.build(mesh.vertices, mesh.faces, method=method, n_threads=th)
                        bvh.prepare()
                        t = time.perf_counter() - t0
                        if r > 0:
                            ts[key].append(t)
                            ph[key].append({**bvh.phases, **bvh.trace_phases})
                        built[key] = bvh
                        del bvh
                    if r == 0 and not args.no_check and not _same_tree(built["A"], built["B"]):
                        print(f"{path}: {method}: the two versions build different trees", flush=True)
                        bad += 1
                    del built
                a, b = np.array(ts["A"]), np.array(ts["B"])
                print(f"{Path(path).name[:22]:22s} {method:8s} {th}T  A {1e3 * np.median(a):7.1f}  "
                      f"B {1e3 * np.median(b):7.1f} ms  B/A paired median {np.median(b / a):.3f}  "
                      f"(min/min {b.min() / a.min():.3f})", flush=True)
                if args.phases:
                    for name in ph["A"][0]:
                        pa = np.array([p[name] for p in ph["A"]])
                        pb = np.array([p.get(name, np.nan) for p in ph["B"]])
                        print(f"{'':22s}   {name:26s} A {1e3 * np.median(pa):7.2f}  B {1e3 * np.median(pb):7.2f} ms  "
                              f"B/A paired median {np.median(pb / pa):.3f}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
