"""The ``bonsai-bvh`` command line: ``demo``, ``info``, ``build``, ``render``, ``bench``, ``map``, ``methods``.

It calls the public API only. A ``MESH`` argument is a file ``load_mesh`` reads (.obj .ply .stl
.off .glb .gltf, optionally .gz, or an instance .json) or the word ``demo`` for the built-in scene.
Builder options are given as ``-O name=value`` and checked against the method like ``build``'s
keyword arguments.

Errors: a bad argument, an unreadable or hostile file, a file that cannot be written and running
out of memory all end as one line ``bonsai-bvh: error: ...`` on stderr and exit status 2
(argparse's own usage errors also exit with 2); Ctrl-C exits with 130. Output files (``-o``,
``--save``, ``--out``) get their folders created and the permissions of any new file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


#: Largest image side and pixel count of ``render``/``demo``/``bench`` ``--size`` (a 8192 x 8192
#: render takes about 10 GB: rays, hits and colours are whole-image arrays).
MAX_SIDE = 16384
MAX_PIXELS = 8192 * 8192


def _load(mesh_arg: str, args=None):
    from . import scenes
    from .io import load_mesh

    if mesh_arg == "demo":
        return scenes.demo()
    return load_mesh(mesh_arg, **_load_limits(args))


def _load_limits(args) -> dict:
    """``load_mesh``'s keywords from the command line's limit options (those given)."""
    limits = {name: getattr(args, name) for name in ("max_bytes", "max_triangles", "max_instances")
              if getattr(args, name, None) is not None}
    if getattr(args, "allow_outside", False):
        limits["allow_outside"] = True
    return limits


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


def _byte_count(text: str) -> int:
    """A byte count: ``1000000``, ``512M``, ``2G`` (K, M, G, T: powers of 1024)."""
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(text[-1:].upper(), 1)
    digits = text[:-1] if scale > 1 else text
    try:
        value = int(digits) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a byte count like 1000000, 512M or 2G, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive byte count, got {text!r}")
    return value


def _int_list(text: str) -> list[int]:
    try:
        values = [int(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, got {text!r}")
    return values


def _parse_value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def _options(pairs) -> dict:
    out = {}
    for p in pairs or []:
        k, eq, v = p.partition("=")
        if not eq or not k.strip():
            raise ValueError(f"option {p!r} must look like NAME=VALUE (-O max_leaf_size=4)")
        out[k.strip()] = _parse_value(v.strip())
    return out


def _build(mesh, method, opts, threads, progress):
    from .api import build

    if threads is not None:
        opts = dict(opts, n_threads=threads)
    return build(mesh.vertices, mesh.faces, method=method, progress=progress, **opts)


def _median_build(mesh, method, opts, threads, repeats):
    bvh = None
    times = []
    for _ in range(repeats):
        bvh = _build(mesh, method, opts, threads, None)
        times.append(bvh.build_seconds)
    return bvh, float(np.median(times))


def _rate(fn, n_rays, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n_rays / float(np.median(times)) / 1e6


def cmd_methods(args) -> int:
    from .api import method_options, methods
    from .registry import get_builder

    for m in methods():
        spec = get_builder(m)
        print(f"{m}: {spec.summary}\n    ({spec.reference})")
        for name, default, doc in method_options(m).describe():
            print(f"    {name} = {default!r}: {doc}")
    return 0


def cmd_info(args) -> int:
    mesh = _load(args.mesh, args)
    v, f = mesh.vertices, mesh.faces
    tri = v[f].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    lo, hi = mesh.bounds()
    nz = area[area > 0]
    info = {"mesh": mesh.name or args.mesh, "vertices": int(len(v)), "triangles": int(len(f)),
            "bounds": [lo.tolist(), hi.tolist()], "degenerate_triangles": int((area == 0).sum()),
            "total_area": float(area.sum()),
            "area_p99_over_p1": float(np.percentile(nz, 99) / np.percentile(nz, 1)) if nz.size else None,
            "largest_triangle_share": float(area.max() / area.sum()) if area.sum() > 0 else None}
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        for k, val in info.items():
            print(f"{k:>24}: {val}")
    return 0


def cmd_build(args) -> int:
    from .progress import Progress, prepare_kernels

    opts = _options(args.option)
    mesh = _load(args.mesh, args)
    if not args.quiet:
        prepare_kernels([args.method])
    progress = Progress(enabled=not args.quiet)
    bvh = _build(mesh, args.method, opts, args.threads, progress)
    progress.close()
    st = bvh.stats()
    if args.save:
        path = bvh.save(args.save)
        st["saved"] = str(path)
    if args.json:
        print(json.dumps(st, indent=2))
    else:
        for k, val in st.items():
            if isinstance(val, dict):
                val = ", ".join(f"{a}={b:.4g}" if isinstance(b, float) else f"{a}={b}" for a, b in val.items())
            elif isinstance(val, float):
                val = f"{val:.6g}"
            print(f"{k:>24}: {val}")
    return 0


def _camera_for(mesh, size):
    from .rays import frame_scene

    lo, hi = mesh.bounds()
    return frame_scene(lo, hi, size[0], size[1])


def _size(text: str):
    try:
        if "x" in text.lower():
            w, h = text.lower().split("x")
            w, h = int(w), int(h)
        else:
            w = h = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1024 or 1024x768, got {text!r}") from None
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE) or w * h > MAX_PIXELS:
        raise argparse.ArgumentTypeError(f"size must be 1 to {MAX_SIDE} pixels a side and at most {MAX_PIXELS:,} "
                                         f"pixels in all (8192x8192, about 10 GB to render), got {text!r}")
    return w, h


def cmd_render(args) -> int:
    from .progress import Progress, prepare_kernels
    from .render import image_format, render, write_image
    from .views import choose_camera

    image_format(args.output)  # an unwritable format fails now, not after the build
    opts = _options(args.option)
    mesh = _load(args.mesh, args)
    prepare_kernels([args.method])
    progress = Progress()
    bvh = _build(mesh, args.method, opts, args.threads, progress)
    progress.close()
    cam, info = choose_camera(bvh, *mesh.bounds(), args.size[0], args.size[1], args.view)
    img = render(bvh, cam, mode=args.mode, width=args.width)
    path = write_image(args.output, img)
    print(f"wrote {path} ({args.mode}, {img.shape[1]}x{img.shape[0]}, {bvh.method}, camera {info['kind']})")
    return 0


def cmd_demo(args) -> int:
    from . import scenes
    from .api import methods
    from .progress import prepare_kernels
    from .rays import secondary_rays
    from .render import render, write_png

    chosen = args.methods.split(",") if args.methods else methods()
    mesh = scenes.demo(detail=args.detail)
    print(f"bonsai-bvh demo: built-in scene, {mesh.n_triangles:,} triangles "
          f"(ground, buildings, a dense knot, a hill, long thin wires)")
    prepare_kernels(chosen)
    cam = _camera_for(mesh, args.size)
    o, d = cam.rays()
    rows = []
    best = None
    for m in chosen:
        bvh, ms = _median_build(mesh, m, {}, args.threads, args.repeats)
        st = bvh.stats()
        hits = bvh.intersect(o, d)
        prim = _rate(lambda: bvh.intersect(o, d), len(o))
        so, sd, _ = secondary_rays(bvh.vertices, bvh.faces, o, d, hits, np.random.default_rng(1),
                                   offset=1e-4 * float(np.linalg.norm(np.subtract(*mesh.bounds()[::-1]))))
        ao = _rate(lambda: bvh.occluded(so, sd, t_max=10.0), len(so)) if len(so) else float("nan")
        rows.append((m, ms * 1e3, st["sah"], st["references_per_triangle"], st["nodes"], st["depth"], prim, ao))
        if best is None or prim > best[1]:
            best = (bvh, prim)
    print(f"\n{'method':>10} {'build ms':>9} {'SAH':>8} {'refs/tri':>8} {'nodes':>9} {'depth':>5} "
          f"{'primary Mrays/s':>15} {'AO Mrays/s':>10}")
    for m, ms, sah, rpt, nodes, depth, prim, ao in rows:
        print(f"{m:>10} {ms:9.1f} {sah:8.2f} {rpt:8.3f} {nodes:9,d} {depth:5d} {prim:15.2f} {ao:10.2f}")
    threads = args.threads or __import__("numba").get_num_threads()
    print(f"({cam.width}x{cam.height} primary rays; AO rays from the primary hits, length 10; "
          f"{threads} threads; build time: median of {args.repeats})")
    out = Path(args.out)
    shaded = write_png(out / "demo_shaded.png", render(best[0], cam, "shaded"))
    heat = write_png(out / "demo_heat.png", render(best[0], cam, "heat"))
    print(f"\nwrote {shaded} and {heat} (traversal cost, {best[0].method})")
    return 0


def _scene_paths(items):
    """Scene arguments: files, folders (every mesh in them), or 'demo'."""
    from .io import SUPPORTED_SUFFIXES

    out = []
    for it in items:
        p = Path(it)
        if it == "demo":
            out.append("demo")
        elif p.is_dir():
            out += sorted(str(q) for q in p.iterdir()
                          if any(q.name.lower().endswith(s) or q.name.lower().endswith(s + ".gz")
                                 for s in SUPPORTED_SUFFIXES))
        elif p.exists():
            out.append(str(p))
        else:
            raise FileNotFoundError(f"{it}: no such scene file or folder")
    return out


def cmd_bench(args) -> int:
    from .api import methods
    from .bench import suite
    from .bench.report import table
    from .progress import prepare_kernels

    if args.queries:
        return _bench_queries(args)
    chosen = args.methods.split(",") if args.methods else methods()
    for m in chosen:
        if m not in methods():
            raise ValueError(f"unknown method {m!r}; valid methods: {', '.join(methods())}")
    peers = [p for p in args.peers.split(",") if p] if args.peers else []
    threads = args.threads
    paths = _scene_paths(args.scenes)
    prepare_kernels(chosen)
    res = suite.run(paths, chosen, peers, threads, out_dir=args.out, repeats=args.repeats,
                    trace_repeats=args.trace_repeats, size=args.size[0], memory=not args.no_memory,
                    view=args.view)
    for sc in res["scenes"]:
        print()
        print(table(sc))
    print(f"\nwrote {Path(args.out) / 'bench.json'}" + (f" and {len(res.get('plots', []))} plots" if res.get("plots") else
                                                        " (no plots: matplotlib is not installed)"))
    return 0


def _bench_queries(args) -> int:
    from .bench import queries

    threads = max(args.threads)
    res = queries.run(_scene_paths(args.scenes), threads=threads, out_dir=args.out, repeats=args.trace_repeats,
                      n_rays=args.query_rays, n_points=args.query_points)
    print()
    print(queries.table(res))
    print(f"\nwrote {Path(args.out) / 'queries.json'}")
    return 0


def _mesh_files(items):
    """``map``'s arguments: mesh files, and folders (their mesh files, sorted; not recursive)."""
    from .io import SUPPORTED_SUFFIXES

    out = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            out += sorted(str(q) for q in p.iterdir() if q.is_file()
                          and any(q.name.lower().endswith(s) or q.name.lower().endswith(s + ".gz")
                                  for s in SUPPORTED_SUFFIXES))
        elif p.exists():
            out.append(str(p))
        else:
            raise FileNotFoundError(f"{it}: no such mesh file or folder")
    if not out:
        raise ValueError(f"no mesh files ({', '.join(SUPPORTED_SUFFIXES)}, optionally .gz) in {', '.join(items)}")
    return out


def cmd_map(args) -> int:
    try:
        import distributed

        from . import dask as bdask
    except ImportError as exc:
        raise ValueError(f"map needs Dask: pip install 'bonsai-bvh[dask]' ({exc})") from None
    paths = _mesh_files(args.meshes)
    query = bdask.SampleQuery(args.query, args.points, padding=args.padding)
    opts = _options(args.option)
    load = _load_limits(args)
    cluster = None
    if args.scheduler:
        client = distributed.Client(args.scheduler, timeout="30s")
        where = f"scheduler {args.scheduler}, {len(client.nthreads())} workers"
    else:
        cluster = bdask.local_cluster(args.workers, n_threads=args.threads)
        client = distributed.Client(cluster)
        where = f"local cluster of {len(cluster.workers)} worker processes"
    try:
        print(f"map: {len(paths)} meshes, query {query.query}, {query.n_points:,} points each, {args.method} trees, "
              f"-> {args.out} ({where})", file=sys.stderr)
        report = bdask.map_meshes(paths, query, args.out, method=args.method, build_options=opts, load_options=load,
                                  format=args.format, seed=args.seed,
                                  n_threads=args.threads if args.scheduler else None, overwrite=args.overwrite,
                                  client=client, progress=not args.quiet)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    print(report.summary())
    for rec in report.failed:
        print(f"  failed: {rec['mesh']} ({rec['stage']}): {rec['error']}")
    return 0 if report.ok else 1


def make_parser() -> argparse.ArgumentParser:
    import textwrap

    from . import __version__
    from .views import VIEWS

    p = argparse.ArgumentParser(prog="bonsai-bvh", description="Build BVHs over triangle meshes and trace rays "
                                "through them (Bonsai, BonsaiS, SBVH, sweep and binned SAH).")
    p.add_argument("--version", action="version", version=f"bonsai-bvh {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def limit_args(sp, title):
        limits = sp.add_argument_group(title)
        limits.add_argument("--max-bytes", type=_byte_count, default=None,
                            help="most bytes read after decompression, over every file referred to (default 512M)")
        limits.add_argument("--max-triangles", type=_positive_int, default=None,
                            help="most triangles, counted before they are built (default 33554432)")
        limits.add_argument("--max-instances", type=_positive_int, default=None,
                            help="most mesh placements: glTF nodes, instance entries (default 1000000)")
        limits.add_argument("--allow-outside", action="store_true",
                            help="read files a glTF or instance file refers to outside its folder")

    def mesh_args(sp, method=True):
        sp.add_argument("mesh", help="mesh file, or 'demo' for the built-in scene")
        if method:
            sp.add_argument("--method", "-m", default="binned", help="builder (see 'bonsai-bvh methods')")
            sp.add_argument("--option", "-O", action="append", metavar="NAME=VALUE", help="builder option")
            sp.add_argument("--threads", "-t", type=_positive_int, default=None, help="threads (default: all cores)")
        limit_args(sp, "limits of the mesh file (load_mesh's keywords)")

    sp = sub.add_parser("demo", help="the main job: build the built-in scene with every method, compare, render")
    sp.add_argument("--methods", help="comma-separated methods (default: all)")
    sp.add_argument("--size", type=_size, default=(512, 512), help="image size (default 512)")
    sp.add_argument("--detail", type=_positive_float, default=1.0, help="scene detail (1 = about 171K triangles)")
    sp.add_argument("--repeats", type=_positive_int, default=3, help="builds per method (median reported)")
    sp.add_argument("--threads", "-t", type=_positive_int, default=None)
    sp.add_argument("--out", default="bonsai-demo", help="folder for the images (default ./bonsai-demo)")
    sp.set_defaults(func=cmd_demo)

    sp = sub.add_parser("info", help="mesh statistics")
    mesh_args(sp, method=False)
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("build", help="build a BVH and print its statistics")
    mesh_args(sp)
    sp.add_argument("--json", action="store_true", help="print the statistics as JSON")
    sp.add_argument("--save", help="also save the BVH to this .npz file")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    sp.set_defaults(func=cmd_build)

    sp = sub.add_parser("render", help="render the mesh to a PNG")
    mesh_args(sp)
    sp.add_argument("-o", "--output", required=True,
                    help="output image; its suffix names the format (.png, or .jpg, .bmp, .tif ... with Pillow)")
    sp.add_argument("--mode", choices=("shaded", "depth", "heat"), default="shaded")
    sp.add_argument("--size", type=_size, default=(1024, 1024))
    sp.add_argument("--width", type=int, choices=(2, 4, 8), default=4, help="BVH width traced")
    sp.add_argument("--view", choices=VIEWS, default="outside",
                    help="camera framing the scene from outside (default), inside it when it is a room (auto), "
                         "or inside (error when there is no room)")
    sp.set_defaults(func=cmd_render)

    sp = sub.add_parser("bench", help="every method and peer on the same scenes and rays: times, SAH, memory, rays/s")
    sp.add_argument("scenes", nargs="+", help="mesh files, folders of meshes, or 'demo'")
    sp.add_argument("--methods", help="comma-separated methods (default: all)")
    sp.add_argument("--peers", default="embree,open3d,mitsuba",
                    help="comma-separated peers (default embree,open3d,mitsuba; '' for none)")
    sp.add_argument("--threads", type=_int_list, default=[1, 2], help="thread counts (default 1,2)")
    sp.add_argument("--out", default="bench-out", help="folder for bench.json and the plots")
    sp.add_argument("--repeats", type=_positive_int, default=5, help="timed builds after the warm-up (median)")
    sp.add_argument("--trace-repeats", type=_positive_int, default=3, help="timed traces per ray set (median)")
    sp.add_argument("--size", type=_size, default=(1024, 1024), help="primary rays: size x size (default 1024)")
    sp.add_argument("--no-memory", action="store_true", help="skip the peak-memory child processes")
    sp.add_argument("--view", choices=VIEWS, default="auto",
                    help="camera: inside the scene when it is a room (auto, default), always outside framing "
                         "the scene, or inside (error when the scene has no room)")
    sp.add_argument("--queries", action="store_true",
                    help="benchmark the queries instead (all hits, closest point, contains, refit) against Open3D, "
                         "libigl and trimesh, plus the adversarial inside/outside set; uses the largest --threads")
    sp.add_argument("--query-rays", type=int, default=250_000, help="rays for --queries' all hits (default 250000)")
    sp.add_argument("--query-points", type=int, default=100_000,
                    help="points for --queries' closest point and contains (default 100000)")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser(
        "map", help="a dataset on Dask: per mesh file, build a tree, sample points, write their sdf / occupancy / "
        "closest point (needs bonsai-bvh[dask])", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="\n".join([textwrap.fill(
            "For every mesh file: load it (with the limits below), build a tree, sample --points points uniformly "
            "in its bounding box grown by --padding on every side (seeded by the file name and --seed: the same "
            "points on every run and machine) and write OUT/<file name>.npz (.zarr with --format zarr) with "
            "points (n, 3) float32, bounds (2, 3) float32 (the box sampled), meta (JSON) and, by --query:", 79),
            "  sdf        sdf (n,) float64: signed distance, negative inside (winding-number sign)",
            "  occupancy  inside (n,) bool: winding number >= 0.5 ('contains' is the same)",
            "  closest    closest (n, 3) float64, face (n,) int32, distance (n,) float64",
            textwrap.fill(
                "OUT/report.jsonl gets a line per mesh (done, or failed with its error: a mesh that fails does not "
                "stop the others) and OUT/map.json says what the job is. A rerun skips the meshes already written "
                "(outputs are written atomically) and refuses to mix another job into OUT unless --overwrite. "
                "Without --scheduler it starts a local cluster of --workers processes (Ctrl-C stops it). Exit "
                "status 1 when a mesh failed.", 79)]))
    sp.add_argument("meshes", nargs="+", metavar="FOLDER", help="folders of mesh files (not recursive) or files")
    sp.add_argument("--query", choices=("sdf", "occupancy", "contains", "closest"), default="sdf")
    sp.add_argument("--points", type=_positive_int, default=100_000, help="points per mesh (default 100000)")
    sp.add_argument("--out", required=True, help="output folder (created)")
    sp.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask scheduler, e.g. tcp://10.0.0.1:8786 (default: start a local cluster)")
    sp.add_argument("--workers", type=_positive_int, default=None,
                    help="worker processes of the local cluster (default: the cores)")
    sp.add_argument("--threads", "-t", type=_positive_int, default=None,
                    help="Numba threads per worker (default: local cluster: cores / workers; a scheduler: each "
                         "worker's own setting)")
    sp.add_argument("--method", "-m", default="binned", help="builder (see 'bonsai-bvh methods')")
    sp.add_argument("--option", "-O", action="append", metavar="NAME=VALUE", help="builder option")
    sp.add_argument("--padding", type=float, default=0.05,
                    help="fraction of the box size added on each side of the sampled box (default 0.05)")
    sp.add_argument("--seed", type=int, default=0, help="mixed into every mesh's seed (default 0)")
    sp.add_argument("--format", choices=("npz", "zarr"), default="npz", help="output format (zarr needs zarr)")
    sp.add_argument("--overwrite", action="store_true", help="recompute every mesh, even those already written")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    limit_args(sp, "limits of the mesh files (load_mesh's keywords)")
    sp.set_defaults(func=cmd_map)

    sp = sub.add_parser("methods", help="list the builders and their options")
    sp.set_defaults(func=cmd_methods)
    return p


def _describe(exc: BaseException) -> str:
    """One line for an error: OSErrors as 'path: reason', MemoryError said plainly."""
    if isinstance(exc, MemoryError):
        return "out of memory" + (f" ({exc})" if str(exc) else "") + "; try a smaller mesh, image or limit"
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc) or type(exc).__name__


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError, MemoryError) as exc:
        print(f"bonsai-bvh: error: {_describe(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bonsai-bvh: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
