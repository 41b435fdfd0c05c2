"""The benchmark behind ``bonsai-bvh bench``: every method and every installed peer on the same
scenes and the same rays, in one run (DESIGN.md section 5).

Per scene:

* **Rays**, made once and shared by everyone: primary rays of a ``size`` x ``size`` pinhole camera
  (``view="auto"``: inside the scene when it is a room, found by ``views.py``, else framing
  the scene from outside; ``"outside"`` always frames it, ``"inside"`` requires a room); from their hits, ambient-occlusion rays (cosine-distributed, length
  ``ao_radius`` x the scene diagonal) and diffuse bounce rays (cosine-distributed, unbounded);
  ``n_views`` cameras (default 4: the chosen one and the same turned by 90, 180 and 270 degrees
  about the vertical axis, ``views.camera_set``), each ``size / 2`` pixels square. Each
  set is traced for the closest hit and for any hit (occlusion).
* **Per method and thread count**: a warm-up build (JIT excluded), then the median of ``repeats``
  builds with the time of each phase; SAH, references per triangle, nodes, depth, bytes; the
  throughput of each ray set (median of ``trace_repeats``) and the work per ray (mean node visits
  and triangle tests: a measure of tree quality that timing noise does not touch); the hits
  compared with the first peer's (or the first method's) on the same rays.
* **Peak memory** of one build per method in a child process (``bench/memory.py``): its peak
  resident set above the resident set before the build, plus what Python's allocators saw.
* **Peers** (``bench/peers.py``) built and traced on the same rays with the same thread counts;
  skipped peers are listed with the reason.
* **Paired timings**: the first peer that builds (the *pace*) is also built and traced alternately
  with every method, one round of each at a time (``_paired_times``), and its numbers from those
  rounds are kept in the method's row under ``"paired"``. The summary's ratios use them, so that
  a change of the machine's load between the peer's own measurement and ours (these machines are
  shared) falls on both sides of a ratio.

Results are returned as a dict (written as JSON with the machine's description), printed as a
table, and drawn as PNG plots (matplotlib, when installed).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .._runtime import thread_limit
from ..rays import random_rays, secondary_rays

RAY_SETS = ("primary", "ao", "diffuse")


def _vector_isa() -> dict:
    """The CPU as LLVM (so Numba) compiles for it: ``cpu_llvm`` (e.g. ``znver3``) and the widest
    vector extension, ``vector_isa`` (``avx512`` / ``avx2`` / ``sse`` on x86-64, ``neon`` / ``sve``
    on arm64). The same kernels run at different speeds relative to Embree on AVX2 and AVX-512
    (masked stores, for one, cost very different amounts): a run says which it had."""
    try:
        import llvmlite.binding as llvm

        name = llvm.get_host_cpu_name()
        feats = llvm.get_host_cpu_features()
    except Exception:  # an llvmlite without these
        return {"cpu_llvm": None, "vector_isa": None}
    isa = None
    for feat, label in (("avx512f", "avx512"), ("avx2", "avx2"), ("sse2", "sse"), ("sve", "sve"), ("neon", "neon")):
        if feats.get(feat, False):
            isa = label
            break
    return {"cpu_llvm": name, "vector_isa": isa}


def machine() -> dict:
    """What the numbers came from."""
    import numba

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        mem = int(Path("/proc/meminfo").read_text().split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return {"cpu": cpu, **_vector_isa(), "cores": os.cpu_count(), "memory_bytes": mem, "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__, "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "platform": platform.platform(), "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def make_rays(mesh, size: int, ao_radius: float, seed: int = 7, view: str = "auto", n_views: int = 1) -> dict:
    """The shared ray sets: ``{name: (origins, directions, t_max)}``, the scene diagonal ``"diag"``
    and the camera ``"view"`` (``views.choose_camera``'s description of it).

    ``n_views > 1``: the primary rays of ``views.camera_set``'s cameras (the chosen one turned by
    equal steps about the vertical axis), each ``size / sqrt(n_views)`` pixels square so that the
    total stays about ``size**2``; ``"views"`` lists them all, ``"view"`` is the first.

    Raises ``ValueError`` for an unknown ``view``, or ``view="inside"`` on a scene with no room."""
    from ..api import build
    from ..views import camera_set

    lo, hi = mesh.bounds()
    diag = float(np.linalg.norm(hi.astype(np.float64) - lo))
    ref = build(mesh, method="binned")
    side = size if n_views <= 1 else max(1, int(round(size / np.sqrt(n_views))))
    cams = camera_set(ref, lo, hi, side, side, view, n_views)
    info = cams[0][1]
    parts = [c.rays() for c, _ in cams]
    o = np.ascontiguousarray(np.concatenate([p[0] for p in parts]))
    d = np.ascontiguousarray(np.concatenate([p[1] for p in parts]))
    hits = ref.intersect(o, d)
    rng = np.random.default_rng(seed)
    so, sd, _ = secondary_rays(mesh.vertices, mesh.faces, o, d, hits, rng, offset=1e-5 * diag)
    if len(so) == 0:  # nothing hit: fall back to random rays inside the box
        so, sd = random_rays(lo, hi, len(o), rng)
    bo, bd, _ = secondary_rays(mesh.vertices, mesh.faces, o, d, hits, rng, offset=1e-5 * diag)
    if len(bo) == 0:
        bo, bd = random_rays(lo, hi, len(o), rng)
    return {"primary": (o, d, np.float32(np.inf)), "ao": (so, sd, np.float32(ao_radius * diag)),
            "diffuse": (bo, bd, np.float32(np.inf)), "diag": diag, "view": info,
            "views": [i for _, i in cams]}


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _paired_times(fn, peer_fn, repeats: int) -> tuple[float, float]:
    """Medians of ``repeats`` timings of ``fn`` and of ``peer_fn`` taken alternately, one of each
    per round, so that a change in the machine's load between them falls on both."""
    ts, tp = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        peer_fn()
        tp.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.median(tp))


def compare_hits(t_a, f_a, t_b, f_b, diag: float) -> dict:
    """Disagreements between two tracers on the same rays: ``hit_miss`` (one hits, the other not),
    ``distance`` (both hit, |dt| > 1e-4 of the scene diagonal), ``face`` (another face at the same t:
    coplanar or edge ties), as fractions of the rays."""
    n = max(len(f_a), 1)
    ha, hb = f_a >= 0, f_b >= 0
    both = ha & hb
    with np.errstate(invalid="ignore"):  # inf - inf where both miss
        far = both & (np.abs(t_a.astype(np.float64) - t_b) > 1e-4 * diag)
    return {"hit_miss": float((ha != hb).sum() / n), "distance": float(far.sum() / n),
            "face": float((both & ~far & (f_a != f_b)).sum() / n)}


def _trace_ours(bvh, rays, threads, repeats, pace=None):
    """Our traces of every ray set. With ``pace`` (a built peer), each timing alternates with the
    same query of that peer (``_paired_times``); the peer's rates go under ``"paired"``."""
    out = {}
    paired = {}
    for name in RAY_SETS:
        o, d, tmax = rays[name]
        hits = bvh.intersect(o, d, t_max=tmax, n_threads=threads)
        occ = bvh.occluded(o, d, t_max=tmax, n_threads=threads)
        work = {}
        for kind, any_hit in (("closest", False), ("any", True)):
            st = bvh.traversal_stats(o, d, t_max=tmax, any_hit=any_hit, n_threads=threads)
            work[f"{kind}_node_visits"] = st["mean_node_visits"]
            work[f"{kind}_triangle_tests"] = st["mean_triangle_tests"]
        queries = {"closest": (lambda: bvh.intersect(o, d, t_max=tmax, n_threads=threads, packets=False),
                               lambda: pace.intersect(o, d, threads=threads)),
                   "any": (lambda: bvh.occluded(o, d, t_max=tmax, n_threads=threads),
                           lambda: pace.occluded(o, d, tmax, threads=threads))}
        if name == "primary":  # camera rays in row order: the packet tracer's case (tiles of 8 x 4 pixels)
            queries["closest_packet"] = (lambda: bvh.intersect(o, d, t_max=tmax, n_threads=threads, packets=True),
                                         queries["closest"][1])
        out[name] = {**work, "_hits": (hits.t, hits.face), "_occ": occ}
        for kind, (ours, theirs) in queries.items():
            if pace is None:
                out[name][f"{kind}_rays_per_s"] = len(o) / _median_time(ours, repeats)
            else:
                a, b = _paired_times(ours, theirs, repeats)
                out[name][f"{kind}_rays_per_s"] = len(o) / a
                paired.setdefault(name, {})[f"{kind}_rays_per_s"] = len(o) / b
    return out, paired


def _trace_peer(peer, rays, threads, repeats):
    out = {}
    for name in RAY_SETS:
        o, d, tmax = rays[name]
        t, f = peer.intersect(o, d, threads=threads)
        if np.isfinite(tmax):
            f = np.where(t <= tmax, f, -1).astype(np.int32)
            t = np.where(t <= tmax, t, np.inf).astype(np.float32)
        occ = peer.occluded(o, d, tmax, threads=threads)
        out[name] = {"closest_rays_per_s": len(o) / _median_time(lambda: peer.intersect(o, d, threads=threads), repeats),
                     "any_rays_per_s": len(o) / _median_time(lambda: peer.occluded(o, d, tmax, threads=threads),
                                                               repeats),
                     "_hits": (t, f), "_occ": occ}
    return out


def memory_of(scene_path: str, method: str | None, threads: int, peer: str | None = None, timeout: float = 1800):
    """Peak memory of one build in a child process (``bench/memory.py``); None when it failed."""
    cmd = [sys.executable, "-m", "bonsai_bvh.bench.memory", scene_path, "--threads", str(threads)]
    cmd += ["--peer", peer] if peer else ["--method", method]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if r.returncode != 0:
            return {"error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"}
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, json.JSONDecodeError, IndexError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def _public(d: dict) -> dict:
    return {k: v for k, v in d.items() if not k.startswith("_")}


def bench_scene(path: str, methods, peers, threads, repeats=5, trace_repeats=3, size=1024, ao_radius=0.1,
                memory=True, view="auto", n_views=4, log=print) -> dict:
    """Benchmark one scene (see the module docstring); returns its results as a dict."""
    from ..api import build
    from ..io import load_mesh
    from ..scenes import demo
    from .peers import PEERS

    mesh = demo() if path == "demo" else load_mesh(path)
    rays = make_rays(mesh, size, ao_radius, view=view, n_views=n_views)
    diag = rays["diag"]
    scene = {"scene": Path(path).name, "path": str(path), "triangles": mesh.n_triangles,
             "rays": {k: int(len(rays[k][0])) for k in RAY_SETS}, "ao_length": float(rays["ao"][2]),
             "view": rays["view"], "views": rays["views"],
             "methods": [], "peers": [], "skipped_peers": {}}
    log(f"{scene['scene']}: {mesh.n_triangles:,} triangles; camera {rays['view']['kind']}; rays: "
        + ", ".join(f"{k} {v:,}" for k, v in scene["rays"].items()))
    reference = None  # (name, traces) the others are compared with
    pace = None  # (name, peer): the first peer that built, timed alternately with every method
    for name in peers:
        cls = PEERS.get(name)
        if cls is None:
            scene["skipped_peers"][name] = f"unknown peer; known: {', '.join(PEERS)}"
            continue
        ok, why = cls.available()
        if not ok:
            scene["skipped_peers"][name] = why
            log(f"  peer {name} skipped: {why}")
            continue
        peer = cls()
        try:
            peer.build(mesh.vertices, mesh.faces)
            b = float(np.median([peer.build(mesh.vertices, mesh.faces) for _ in range(repeats)]))
            for t in threads:
                tr = _trace_peer(peer, rays, t, trace_repeats)
                row = {"peer": name, "description": cls.description, "threads": t, "build_seconds": b,
                       "traces": {k: _public(v) for k, v in tr.items()}}
                if reference is None:
                    reference = (name, tr)
                else:
                    row["mismatch"] = {k: compare_hits(*tr[k]["_hits"], *reference[1][k]["_hits"], diag)
                                       for k in RAY_SETS}
                scene["peers"].append(row)
            if pace is None:
                pace = (name, peer)
                log(f"  {name:>10} t={t} build {b * 1e3:8.1f} ms  " + "  ".join(
                    f"{k} {row['traces'][k]['closest_rays_per_s'] / 1e6:6.2f}/{row['traces'][k]['any_rays_per_s'] / 1e6:6.2f}"
                    for k in RAY_SETS) + " Mrays/s (closest/any)")
            if memory:
                scene.setdefault("peer_memory", {})[name] = memory_of(path, None, max(threads), peer=name)
        except Exception as exc:  # a peer failing must not lose the other results
            scene["skipped_peers"][name] = f"failed: {type(exc).__name__}: {exc}"
            log(f"  peer {name} failed: {exc}")
    for m in methods:
        for t in threads:
            build(mesh, method=m, n_threads=t)  # warm-up (JIT compilation excluded)
            # each build, then its traceable structure (collapse, node records, leaf blocks: part
            # of what Embree's commit does, timed at the build's thread count), then a build of
            # the pace peer in the same round. Only the last BVH is kept alive, as a peer's next
            # build replaces its last scene (our next build may reuse the freed memory:
            # layouts/memory.py)
            builds, prep, pace_builds = [], [], []
            bvh = None
            for _ in range(repeats):
                bvh = None  # freed before the next build, not after it
                bvh = build(mesh, method=m, n_threads=t)
                with thread_limit(t):
                    prep.append(sum(bvh.prepare().values()))
                builds.append((bvh.build_seconds, dict(bvh.phases), dict(bvh.trace_phases)))
                if pace is not None:
                    pace_builds.append(pace[1].build(mesh.vertices, mesh.faces))
            st = bvh.stats()
            phases = {k: float(np.median([b[1].get(k, 0.0) for b in builds])) for k in bvh.phases}
            phases.update({k: float(np.median([b[2].get(k, 0.0) for b in builds])) for k in bvh.trace_phases})
            tr, pace_tr = _trace_ours(bvh, rays, t, trace_repeats, pace[1] if pace else None)
            row = {"method": m, "threads": t, "build_seconds": float(np.median([b[0] for b in builds])),
                   "build_seconds_all": [b[0] for b in builds], "prepare_seconds": float(np.median(prep)),
                   "ready_seconds": float(np.median([b[0] + p for b, p in zip(builds, prep)])),
                   "phases": phases,
                   "sah": st["sah"], "references": st["references"], "references_per_triangle": st["references_per_triangle"],
                   "nodes": st["nodes"], "depth": st["depth"], "bytes": st["bytes"], "builder": st["builder"],
                   "traces": {k: _public(v) for k, v in tr.items()}}
            if pace is not None:
                row["paired"] = {"peer": pace[0], "build_seconds": float(np.median(pace_builds)), "traces": pace_tr}
            if reference is None:
                reference = (m, tr)
            else:
                row["mismatch"] = {k: compare_hits(*tr[k]["_hits"], *reference[1][k]["_hits"], diag) for k in RAY_SETS}
                row["occluded_mismatch"] = {k: float((tr[k]["_occ"] != reference[1][k]["_occ"]).mean())
                                            for k in RAY_SETS}
            row["compared_with"] = reference[0]
            scene["methods"].append(row)
            log(f"  {m:>10} t={t} build {row['build_seconds'] * 1e3:8.1f} ms (+{row['prepare_seconds'] * 1e3:.1f} to trace)  "
                f"SAH {row['sah']:8.2f}  "
                f"refs {row['references_per_triangle']:5.3f}  " + "  ".join(
                    f"{k} {row['traces'][k]['closest_rays_per_s'] / 1e6:6.2f}/{row['traces'][k]['any_rays_per_s'] / 1e6:6.2f}"
                    for k in RAY_SETS))
        if memory:
            mem = memory_of(path, m, max(threads))
            for row in scene["methods"]:
                if row["method"] == m:
                    row["memory"] = mem
            if mem and mem.get("peak_rss_bytes") is not None:
                log(f"  {m:>10} peak memory of the build: {mem['peak_rss_bytes'] / 2**20:8.1f} MiB "
                    f"(traced {mem['traced_peak_bytes'] / 2**20:.1f} MiB)")
    scene["reference_tracer"] = reference[0] if reference else None
    return scene


def run(paths, methods, peers, threads, out_dir=None, log=print, **kw) -> dict:
    """Benchmark every scene; write ``bench.json`` and the plots into ``out_dir``."""
    out = {"machine": machine(), "argv": sys.argv, "methods": list(methods), "peers": list(peers),
           "threads": list(threads), "settings": {k: v for k, v in kw.items() if k != "log"}, "scenes": []}
    out_dir = Path(out_dir) if out_dir else None
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
    for p in paths:
        out["scenes"].append(bench_scene(p, methods, peers, threads, log=log, **kw))
        if out_dir:  # after every scene: an interrupted run keeps what it measured
            _write_json(out_dir / "bench.json", out)
    if out_dir:
        from .plots import plot_all

        out["plots"] = [str(x) for x in plot_all(out, out_dir)]
        _write_json(out_dir / "bench.json", out)
    return out


def _write_json(path: Path, data):
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    os.replace(tmp, path)
