"""bonsai_bvh.dask against the single-process tracer, and the dataset recipe (issue 15).

    python benchmarks/bench_dask.py rays [SCENE] [--rays 100000000] [--chunk 1048576] [--workers 1,2]
        [--threads 2] [--repeats 1] [--method binned] [--no-trim] [--json rays.json]
    python benchmarks/bench_dask.py meshes [FOLDER ...] [--generated 24] [--points 20000] [--query sdf]
        [--workers 1,2] [--repeats 1] [--json meshes.json]

``rays``: primary rays of a ``--rays`` pixel image of SCENE (default Crytek Sponza) from the camera
``views.choose_camera`` picks (inside the room), made chunk by chunk by a parallel Numba kernel
(the same kernel and threads in every run) and traced

- in one process with ``--threads`` Numba threads, chunk after chunk (the baseline, timed two
  ways: ``bvh.intersect`` alone, and the rays made and traced);
- on a ``local_cluster`` of each ``--workers`` count of worker processes, one Dask thread each and
  ``--threads`` divided among them (1 each for 2 workers on 2 threads), the rays made on the
  workers, the hits reduced there to a count and a CRC-32 per chunk, which must equal the
  baseline's (bit for bit).

The single-process pass and the cluster's pass take turns ``--repeats`` times (the cluster idle
during the first, on a shared machine both see the same load). It reports rays/s, the ratio of
each dask pass to the single-process pass just before it (the issue's target: at least 0.85 with 2
workers), the peak RSS (VmHWM) of each worker process and of the baseline process, and the tree's
bytes.

``meshes``: ``bonsai_bvh.dask.map_meshes`` with ``SampleQuery(--query, --points)`` over the meshes
of the FOLDERs (default ``../shared/scenes``), ``--generated`` generated closed meshes of 320 to
82 K triangles, one of 328 K, and 3 broken files (a truncated PLY, an OBJ with a face out of
range, an instance file placing the 328 K mesh 10 times, over ``max_triangles``); in this process
(1 thread, no Dask), then on each ``--workers`` count of 1-thread workers, in turns ``--repeats``
times: meshes/s, triangles/s, the failures with their errors, the worker-seconds spent (which
grow when other work shares the cores), and the estimate for N machines from the measured work
(the largest mesh bounds the makespan).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numba
import numpy as np

import bonsai_bvh
from bonsai_bvh import dask as bd
from bonsai_bvh.scenes import icosphere

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


# ============================================================================ rays
@numba.njit(parallel=True)
def _camera_dirs(start, n, width, height, fwd, right, up, h, aspect, out):
    """Unit directions of the pixels ``start .. start + n - 1`` (row-major) of a pinhole camera."""
    for k in numba.prange(n):
        i = start + k
        y = i // width
        x = i - y * width
        px = ((x + 0.5) / width * 2.0 - 1.0) * h * aspect
        py = (1.0 - (y + 0.5) / height * 2.0) * h
        dx = fwd[0] + px * right[0] + py * up[0]
        dy = fwd[1] + px * right[1] + py * up[1]
        dz = fwd[2] + px * right[2] + py * up[2]
        s = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        out[k, 0] = dx * s
        out[k, 1] = dy * s
        out[k, 2] = dz * s
    return out


def _camera_args(cam):
    fwd, right, up = cam.basis()
    return (int(cam.width), int(cam.height), fwd, right, up, float(np.tan(np.radians(cam.fov) / 2)),
            cam.width / cam.height)


def make_dirs(start, n, cam_args, n_threads):
    with bonsai_bvh._runtime.thread_limit(n_threads):
        return _camera_dirs(start, n, *cam_args, np.empty((n, 3), np.float32))


def _dirs_block(cam_args, n_threads, block_info=None):
    lo, hi = block_info[None]["array-location"][0]
    return make_dirs(lo, hi - lo, cam_args, bd._worker_threads(n_threads))


def _digest(rec: np.ndarray) -> np.ndarray:
    """Per chunk: rays, hits, CRC-32 of the (t, face, u, v) records."""
    return np.array([[len(rec), int((rec["face"] >= 0).sum()), zlib.crc32(rec.tobytes())]], np.int64)


def _peak_rss() -> int:
    """Peak resident memory of this process since it started its program (``VmHWM``: unlike
    ``ru_maxrss``, not inherited from the process that forked it, here the cluster's parent)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def bench_rays(a) -> dict:
    import dask.array as da
    from distributed import Client

    from bonsai_bvh.views import choose_camera

    scene = Path(a.scene)
    mesh = bonsai_bvh.load_mesh(scene)
    bvh = bonsai_bvh.build(mesh, method=a.method, n_threads=a.threads)
    width = 10_000 if a.rays >= 10_000 else a.rays
    height = max(1, a.rays // width)
    n = width * height
    cam, info = choose_camera(bvh, *mesh.bounds(), width, height, "auto")
    cam_args = _camera_args(cam)
    eye = np.asarray(cam.eye, np.float32)
    bvh.prepare(a.width)
    tree_bytes = int(bvh.nbytes + bvh.vertices.nbytes + bvh.faces.nbytes
                     + sum(np.asarray(x).nbytes for x in bvh._packed(a.width) if isinstance(x, np.ndarray)))
    chunks = [(b, min(n, b + a.chunk)) for b in range(0, n, a.chunk)]
    print(f"{scene.name}: {mesh.n_triangles:,} triangles, {a.method}, camera {info['kind']}; {n:,} rays "
          f"({width}x{height}) in {len(chunks)} chunks of {a.chunk:,}; tree + mesh + packed layout "
          f"{tree_bytes / 2**20:.0f} MiB", flush=True)

    # ------------------------------------------------ single process, then each cluster, in turns
    d0 = make_dirs(0, min(n, a.chunk), cam_args, a.threads)
    bvh.intersect(eye, d0, width=a.width, n_threads=a.threads)  # warm
    del d0

    def single():
        trace_s, digests = 0.0, []
        t_all = time.perf_counter()
        for b, e in chunks:
            d = make_dirs(b, e - b, cam_args, a.threads)
            t0 = time.perf_counter()
            h = bvh.intersect(eye, d, width=a.width, n_threads=a.threads)
            trace_s += time.perf_counter() - t0
            rec = np.empty(len(h), bd.HIT_DTYPE)
            rec["t"], rec["face"], rec["u"], rec["v"] = h.t, h.face, h.u, h.v
            digests.append(_digest(rec)[0])
        return trace_s, time.perf_counter() - t_all, np.array(digests)

    base_runs, runs, digests = [], [], None
    import dask

    trim = {} if a.trim else {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
    for w in a.workers:
        nt = max(1, a.threads // w)
        with dask.config.set(trim), bd.local_cluster(w, n_threads=nt) as cluster, Client(cluster) as client:
            client.wait_for_workers(w)

            def graph(k, size=None):
                sizes = tuple(e - b for b, e in chunks[:k]) if size is None else (size,) * k
                dirs = da.map_blocks(_dirs_block, cam_args, None, chunks=(sizes, (3,)), dtype=np.float32,
                                     meta=np.empty((0, 3), np.float32))
                rec = bd.intersect(bvh, eye, dirs, width=a.width).records
                return rec.map_blocks(_digest, dtype=np.int64, chunks=((1,) * len(sizes), (3,)), new_axis=1,
                                      meta=np.empty((0, 3), np.int64))

            t0 = time.perf_counter()
            graph(4 * w, 4096).compute()  # warm: kernels, the tree on every worker, its layout (small chunks)
            warm_s = time.perf_counter() - t0
            rss_warm = client.run(_peak_rss)
            for rep in range(a.repeats):
                trace_s, total_s, dig = single()
                digests = dig if digests is None else digests
                base = {"workers_beside": w, "repeat": rep, "trace_seconds": trace_s,
                        "rays_per_s_trace_only": n / trace_s, "made_and_traced_seconds": total_s,
                        "rays_per_s_made_and_traced": n / total_s, "bit_for_bit_with_first": bool(
                            np.array_equal(dig, digests))}
                base_runs.append(base)
                t0 = time.perf_counter()
                got = graph(len(chunks)).compute()
                dt = time.perf_counter() - t0
                rss = client.run(_peak_rss)
                same = bool(np.array_equal(got, digests))
                run = {"workers": w, "threads_per_worker": nt, "repeat": rep, "seconds": dt, "rays_per_s": n / dt,
                       "warm_up_seconds": warm_s, "ratio_to_trace_only": (n / dt) / base["rays_per_s_trace_only"],
                       "ratio_to_made_and_traced": (n / dt) / base["rays_per_s_made_and_traced"],
                       "peak_rss_bytes_per_worker": sorted(rss.values()),
                       "peak_rss_bytes_per_worker_after_warm_up": sorted(rss_warm.values()), "bit_for_bit": same}
                runs.append(run)
                print(f"  [{rep + 1}/{a.repeats}] single process, {a.threads} threads: "
                      f"{base['rays_per_s_trace_only'] / 1e6:.2f} Mrays/s tracing alone, "
                      f"{base['rays_per_s_made_and_traced'] / 1e6:.2f} made and traced; then dask, {w} workers x "
                      f"{nt} threads: {n / dt / 1e6:.2f} Mrays/s = x{run['ratio_to_trace_only']:.3f} / "
                      f"x{run['ratio_to_made_and_traced']:.3f}; peak RSS per worker "
                      f"{', '.join(f'{r / 2**20:.0f}' for r in sorted(rss.values()))} MiB (after the warm-up "
                      f"{', '.join(f'{r / 2**20:.0f}' for r in sorted(rss_warm.values()))}); hits "
                      f"{'identical' if same else 'DIFFERENT'}", flush=True)
        ratios = [r["ratio_to_trace_only"] for r in runs if r["workers"] == w]
        print(f"  {w} workers: median x{np.median(ratios):.3f} of the single process tracing alone "
              f"(min x{min(ratios):.3f}, max x{max(ratios):.3f})", flush=True)
    base = {"threads": a.threads, "runs": base_runs, "peak_rss_bytes": _peak_rss(),
            "hits": int(digests[:, 1].sum())}
    return {"scene": scene.name, "triangles": mesh.n_triangles, "method": a.method, "width": a.width, "rays": n,
            "chunk": a.chunk, "camera": info["kind"], "tree_bytes": tree_bytes, "single_process": base, "dask": runs}


# ============================================================================ meshes
def _blob(n_sub: int, seed: int):
    """A closed, bumpy sphere of ``20 * 4**n_sub`` triangles (``scenes.icosphere``, pushed in and out)."""
    v, f = icosphere(n_sub)
    v = v.astype(np.float64)
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 3))
    bump = 1 + 0.15 * np.sin(v @ k.T).sum(1) / 3
    return (v * bump[:, None]).astype(np.float32), f.astype(np.int32)


def _write_ply(path: Path, v, f):
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = np.empty(len(f), [("n", "u1"), ("i", "<i4", (3,))])
    rows["n"], rows["i"] = 3, f
    path.write_bytes(head.encode() + v.astype("<f4").tobytes() + rows.tobytes())


def make_dataset(folder: Path, n_generated: int) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n_generated):
        v, f = _blob(2 + i % 4, seed=i)  # 320 .. 20,480 triangles
        if i % 6 == 5:
            v, f = _blob(6, seed=i)  # 81,920
        p = folder / f"blob_{i:03d}.ply"
        _write_ply(p, v * np.float32(1 + i % 5), f)
        paths.append(str(p))
    v, f = _blob(3, seed=99)
    _write_ply(folder / "truncated.ply", v, f)
    data = (folder / "truncated.ply").read_bytes()
    (folder / "truncated.ply").write_bytes(data[: len(data) // 2])
    (folder / "bad_index.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    v, f = _blob(7, seed=7)  # 327,680 triangles, fine alone; placed 10 times: over max_triangles (3 M)
    _write_ply(folder / "blob_big.ply", v, f)
    inst = []
    for k in range(10):
        m = np.eye(4)
        m[0, 3] = 3.0 * k
        inst.append({"file": "blob_big.ply", "matrix": m.tolist()})
    (folder / "bomb.json").write_text(json.dumps({"instances": inst}))
    return paths + [str(folder / "blob_big.ply")] + [str(folder / x) for x in ("truncated.ply", "bad_index.obj",
                                                                                "bomb.json")]


def bench_meshes(a) -> dict:
    from distributed import Client

    from bonsai_bvh.cli import _mesh_files

    tmp = Path(tempfile.mkdtemp(prefix="bench-dask-"))
    try:
        paths = _mesh_files(a.folders) if a.folders else _mesh_files([str(SCENES)])
        n_real = len(paths)
        paths += make_dataset(tmp / "generated", a.generated)
        query = bd.SampleQuery(a.query, a.points)
        load = {"max_triangles": a.max_triangles}
        print(f"{len(paths)} meshes ({n_real} from {a.folders or [str(SCENES)]}, {len(paths) - n_real - 3} generated, "
              f"3 broken), {query}, max_triangles {a.max_triangles:,}", flush=True)
        _warm(query)
        passes, per_mesh = [], {}
        for rep in range(a.repeats):
            # in this process: the same work, one thread, no Dask
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            recs = [bd._map_one(p, str(tmp / f"serial-{rep}" / bd._out_name(p, "npz")), fn=query, method=a.method,
                                build_options={}, load_options=load, fmt="npz", n_threads=1, seed=0) for p in paths]
            serial_s = time.perf_counter() - t0
            done = [r for r in recs if r["status"] == "done"]
            work = sum(sum(r["seconds"].values()) for r in recs)
            cpu = sum(r["cpu_seconds"] for r in recs)
            per_mesh = {Path(r["mesh"]).name: r for r in recs} if rep == 0 else per_mesh
            passes.append({"workers": 0, "repeat": rep, "seconds": serial_s, "done": len(done),
                           "failed": len(recs) - len(done), "meshes_per_s": len(done) / serial_s,
                           "triangles_per_s": sum(r["triangles"] for r in done) / serial_s, "work_seconds": work,
                           "cpu_seconds": cpu, "load_average_before": load0})
            print(f"  [{rep + 1}/{a.repeats}] one process, 1 thread, no Dask: {len(done)} done in {serial_s:.1f} s "
                  f"({len(done) / serial_s:.2f} meshes/s, {passes[-1]['triangles_per_s'] / 1e6:.2f} M triangles/s; "
                  f"work {work:.1f} s, CPU {cpu:.1f} s; load average {load0:.1f} before)", flush=True)
            for w in a.workers:
                out = tmp / f"out-{w}-{rep}"
                with bd.local_cluster(w, n_threads=1) as cluster, Client(cluster) as client:
                    client.wait_for_workers(w)
                    client.run(_warm, query)
                    load0 = os.getloadavg()[0]
                    rep_ = bd.map_meshes(paths, query, out, method=a.method, load_options=load, client=client,
                                         progress=False)
                    rss = client.run(_peak_rss)
                same = all(_same_npz(tmp / f"serial-{rep}" / Path(r["out"]).name, Path(r["out"])) for r in rep_.done)
                work = sum(sum(r.get("seconds", {}).values()) for r in rep_.done + rep_.failed)
                cpu = sum(r.get("cpu_seconds", 0.0) for r in rep_.done + rep_.failed)
                run = {"workers": w, "repeat": rep, "seconds": rep_.seconds, "done": len(rep_.done),
                       "failed": len(rep_.failed), "meshes_per_s": len(rep_.done) / rep_.seconds,
                       "triangles_per_s": sum(r["triangles"] for r in rep_.done) / rep_.seconds,
                       "work_seconds": work, "cpu_seconds": cpu, "load_average_before": load0,
                       "failures": [{"mesh": Path(r["mesh"]).name, "stage": r["stage"], "error": r["error"]}
                                    for r in rep_.failed],
                       "peak_rss_bytes_per_worker": sorted(rss.values()), "same_as_one_process": same}
                passes.append(run)
                print(f"  [{rep + 1}/{a.repeats}] dask, {w} workers x 1 thread: {rep_.summary()}; "
                      f"{run['triangles_per_s'] / 1e6:.2f} M triangles/s; work {work:.1f} worker-seconds, CPU {cpu:.1f} s; outputs "
                      f"{'identical' if same else 'DIFFERENT'} to the single process'; peak RSS per worker "
                      f"{', '.join(f'{r / 2**20:.0f}' for r in sorted(rss.values()))} MiB; load average "
                      f"{load0:.1f} before", flush=True)
                if rep == 0:
                    for f in run["failures"]:
                        print(f"    failed: {f['mesh']} ({f['stage']}): {f['error'][:200]}")
        work = {k: sum(r["seconds"].values()) for k, r in per_mesh.items()}
        total, largest = sum(work.values()), max(work.values())
        for w in [0] + a.workers:
            sec = [p["seconds"] for p in passes if p["workers"] == w]
            print(f"  {'no Dask' if w == 0 else f'{w} workers'}: median {np.median(sec):.1f} s "
                  f"({', '.join(f'{x:.1f}' for x in sec)})")
        estimate = [{"machines": m, "cores": m * a.cores_per_machine,
                     "seconds": max(total / (m * a.cores_per_machine), largest)} for m in (1, 2, 4, 8, 16, 64)]
        print(f"  paper estimate (work {total:.1f} core-seconds in one process, largest mesh {largest:.1f} s "
              f"({max(work, key=work.get)}), {a.cores_per_machine} cores a machine): "
              + ", ".join(f"{e['machines']} -> {e['seconds']:.1f} s" for e in estimate))
        return {"meshes": len(paths), "query": query.describe(), "method": a.method, "passes": passes,
                "per_mesh": per_mesh, "work_core_seconds": total, "largest_mesh_seconds": largest,
                "estimate": estimate}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _warm(query):
    """Load the kernels on a worker (a tiny mesh through the same build and query)."""
    v, f = _blob(1, 0)
    query(bonsai_bvh.build(v, f), bonsai_bvh.Mesh(v, f, "warm"), np.random.default_rng(0))
    return True


def _same_npz(a: Path, b: Path) -> bool:
    with np.load(a) as x, np.load(b) as y:
        return set(x.files) == set(y.files) and all(np.array_equal(x[k], y[k]) for k in x.files)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("rays")
    r.add_argument("scene", nargs="?", default=str(SCENES / "crytek_sponza.ply.gz"))
    r.add_argument("--rays", type=int, default=100_000_000)
    r.add_argument("--chunk", type=int, default=bd.DEFAULT_CHUNK)
    r.add_argument("--workers", type=lambda s: [int(x) for x in s.split(",")], default=[1, 2])
    r.add_argument("--threads", type=int, default=2, help="threads in all (the baseline's; divided among workers)")
    r.add_argument("--method", default="binned")
    r.add_argument("--width", type=int, default=4)
    r.add_argument("--repeats", type=int, default=1, help="single-process and dask passes, in turns")
    r.add_argument("--no-trim", dest="trim", action="store_false",
                   help="start the workers without the MALLOC_TRIM_THRESHOLD_ the nanny sets by default")
    r.add_argument("--json")
    m = sub.add_parser("meshes")
    m.add_argument("folders", nargs="*")
    m.add_argument("--generated", type=int, default=24)
    m.add_argument("--points", type=int, default=20_000)
    m.add_argument("--query", default="sdf")
    m.add_argument("--method", default="binned")
    m.add_argument("--max-triangles", type=int, default=3_000_000)
    m.add_argument("--workers", type=lambda s: [int(x) for x in s.split(",")], default=[1, 2])
    m.add_argument("--cores-per-machine", type=int, default=2)
    m.add_argument("--repeats", type=int, default=1, help="passes of each kind, in turns")
    m.add_argument("--json")
    a = ap.parse_args(argv)
    res = bench_rays(a) if a.what == "rays" else bench_meshes(a)
    res["machine"] = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                      "python": platform.python_version(), "numba": numba.__version__,
                      "bonsai_bvh": bonsai_bvh.__version__, "load_average": os.getloadavg()}
    import dask
    import distributed

    res["machine"].update(dask=dask.__version__, distributed=distributed.__version__)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=str))
        print(f"wrote {a.json}")


if __name__ == "__main__":
    sys.exit(main())
