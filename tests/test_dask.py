"""bonsai_bvh.dask on a distributed.LocalCluster of 2 worker processes (1 thread each): results bit
for bit equal to the single-process ones, the tree shipped once per worker, a worker killed mid-run,
a corrupt mesh in a dataset, a rerun after an interrupted run, and the ``map`` command.

Skipped with a reason when Dask is not installed (``pip install -e ".[dask]"``); ``-m "not dask"``
skips them too.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import grid_mesh, rays_at, triangle_soup

pytestmark = pytest.mark.dask

HIT_FIELDS = ("t", "face", "u", "v")


def test_core_does_not_import_dask():
    """``import bonsai_bvh`` (and a build and a trace) keeps to numpy and numba."""
    code = ("import sys, numpy as np, bonsai_bvh\n"
            "v = np.array([[0,0,0],[1,0,0],[0,1,0]], np.float32); f = np.array([[0,1,2]], np.int32)\n"
            "bonsai_bvh.build(v, f).intersect(np.array([0.2,0.2,1.0]), np.array([0,0,-1.0]))\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', 'bonsai_bvh.dask'))\n"
            "assert not bad and 'bonsai_bvh.dask' not in sys.modules, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


distributed = pytest.importorskip("distributed", reason="Dask is not installed: pip install -e '.[dask]' "
                                  "(dask[array,bag] and distributed) to run the Dask tests")
da = pytest.importorskip("dask.array", reason="dask[array] is not installed: pip install -e '.[dask]'")
import cloudpickle  # noqa: E402  (comes with distributed)

import bonsai_bvh  # noqa: E402
from bonsai_bvh import dask as bd  # noqa: E402
from bonsai_bvh.io import load_mesh  # noqa: E402

# the helpers below run on the workers, which cannot import this test module: send them by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def client():
    with bd.local_cluster(2, n_threads=1) as cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(2, timeout=120)
        yield c


@pytest.fixture(scope="module")
def soup_bvh():
    v, f = triangle_soup(3000, seed=5)
    return bonsai_bvh.build(v, f, method="bonsai")


@pytest.fixture(scope="module")
def closed_bvh():
    """A closed mesh (an icosphere-ish blob from a grid wrapped on a sphere is not closed: use a
    cube subdivided), so that contains / sdf are meaningful."""
    return bonsai_bvh.build(*_cube(6), method="binned")


def _cube(n: int):
    """A closed cube of ``12 n^2`` triangles (outward winding), vertices shared."""
    vs, fs = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, w = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
            p = np.zeros(u.shape + (3,))
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            p[..., axis], p[..., a1], p[..., a2] = sign, u, w
            base = sum(len(x) for x in vs)
            vs.append(p.reshape(-1, 3))
            idx = base + np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            t1 = np.stack([a, b, c], -1).reshape(-1, 3)
            t2 = np.stack([a, c, d], -1).reshape(-1, 3)
            tris = np.concatenate([t1, t2])
            fs.append(tris if sign > 0 else tris[:, ::-1])
    v = np.concatenate(vs).astype(np.float32)
    f = np.concatenate(fs).astype(np.int32)
    # weld the shared edge vertices so that the cube is closed
    _, inv = np.unique(np.round(v, 6), axis=0, return_inverse=True)
    uniq = np.zeros((inv.max() + 1, 3), np.float32)
    uniq[inv.ravel()] = v
    return uniq, inv.ravel()[f].astype(np.int32)


def _same_hits(a, b):
    for k in HIT_FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y), k


# ---------------------------------------------------------------------------------------- rays
# Each test computes its single-process answers first: the kernels are then compiled once, here,
# and the workers load them from the disk cache instead of each compiling them again.
def test_rays_bit_for_bit(client, soup_bvh):
    v = soup_bvh.vertices
    o, d = rays_at(v, 20_000, seed=2)
    tmax = np.random.default_rng(0).random(len(o)).astype(np.float32) * 30
    ref_hits = soup_bvh.intersect(o, d, 0.0, tmax)
    ref_w8, ref_one = soup_bvh.intersect(o, d, width=8), soup_bvh.intersect(o[0], d)
    ref_occ, ref_count = soup_bvh.occluded(o, d, t_max=tmax), soup_bvh.count(o, d)
    ref_all = soup_bvh.intersect_all(o, d)
    od, dd = da.from_array(o, chunks=(3000, 3)), da.from_array(d.astype(np.float64), chunks=(2000, 3))
    h = bd.intersect(soup_bvh, od, dd, 0.0, tmax)
    assert h.t.chunks == od.chunks[:1] and len(h) == len(o)
    _same_hits(h.compute(), ref_hits)
    _same_hits(bd.intersect(soup_bvh, o, d, chunk_size=4096, width=8, n_threads=1).compute(), ref_w8)
    _same_hits(bd.intersect(soup_bvh, o[0], d, chunk_size=5000).compute(), ref_one)
    assert np.array_equal(bd.occluded(soup_bvh, od, dd, t_max=tmax).compute(), ref_occ)
    assert np.array_equal(bd.count(soup_bvh, o, d, chunk_size=3000).compute(), ref_count)
    bag = bd.intersect_all(soup_bvh, od, dd)
    assert bag.npartitions == len(od.chunks[0])
    merged = bd.merge_all_hits(bag.compute())
    for k in ("offsets",) + HIT_FIELDS:
        assert np.array_equal(getattr(merged, k), getattr(ref_all, k)), k


def test_points_bit_for_bit(client, closed_bvh):
    pts = np.random.default_rng(1).uniform(-1.3, 1.3, (12_000, 3))
    b = closed_bvh
    names = ("contains", "winding_number", "signed_distance")
    refs = {name: getattr(b, name)(pts) for name in names}
    ref_parity, ref_cp = b.contains(pts, method="parity"), b.closest_point(pts, 0.25)
    for name in names:
        got = getattr(bd, name)(b, pts, chunk_size=2500).compute()
        assert np.array_equal(got, refs[name]), name
    inside = bd.contains(b, da.from_array(pts, chunks=(5000, 3)), method="parity").compute()
    assert np.array_equal(inside, ref_parity)
    assert inside.mean() > 0.2  # the cube holds about (2 / 2.6)^3 of the points
    cp = bd.closest_point(b, pts, 0.25, chunk_size=2500)
    assert cp.point.shape == (len(pts), 3)
    got = cp.compute()
    for k in ref_cp._fields:
        assert np.array_equal(getattr(got, k), getattr(ref_cp, k), equal_nan=True), k


def _count_unpickles():
    """On a worker: count the BVHs unpickled from now on (pickle finds the function by name)."""
    import bonsai_bvh.bvh as m

    if not hasattr(m, "_original_from_state"):
        m._original_from_state = m._bvh_from_state
        m._unpickled = 0

        def counting(cls, state):
            m._unpickled += 1
            return m._original_from_state(cls, state)

        m._bvh_from_state = counting
    return m._unpickled


def _unpickled():
    import bonsai_bvh.bvh as m

    return getattr(m, "_unpickled", 0)


def _kept_trees():
    from bonsai_bvh import dask as m

    return sum(1 for k in m._LOADED if k[0] == "scattered")


def test_tree_sent_once_per_worker(client):
    v, f = grid_mesh(30, 30, seed=4)
    bvh = bonsai_bvh.build(v, f)
    before = client.run(_count_unpickles)
    o, d = rays_at(v, 8000, seed=3)
    for _ in range(2):
        _same_hits(bd.intersect(bvh, o, d, chunk_size=500).compute(), bvh.intersect(o, d))  # 16 tasks each
    fut = bd.scatter_tree(bvh)
    assert fut is bd.scatter_tree(bvh)  # remembered
    counts = {w: n - before[w] for w, n in client.run(_unpickled).items()}
    assert all(n <= 1 for n in counts.values()) and sum(counts.values()) >= 1, counts  # once per worker, not per task
    assert all(n >= 1 for n in client.run(_kept_trees).values())
    bvh.refit(bvh.vertices * np.float32(2.0))  # a refit tree is sent again
    assert bd.scatter_tree(bvh) is not fut
    _same_hits(bd.intersect(bvh, o * 2, d, chunk_size=2000).compute(), bvh.intersect(o * 2, d))
    assert sum(bd.forget_trees().values()) >= 2 and not any(client.run(_kept_trees).values())
    _same_hits(bd.intersect(bvh, o * 2, d, chunk_size=2000).compute(), bvh.intersect(o * 2, d))  # unpickled again


def test_shared_path(client, soup_bvh, tmp_path):
    path = soup_bvh.save(tmp_path / "tree.npz")
    o, d = rays_at(soup_bvh.vertices, 6000, seed=7)
    _same_hits(bd.intersect(str(path), o, d, chunk_size=1000).compute(), soup_bvh.intersect(o, d))
    pts = np.random.default_rng(2).random((3000, 3)) * 10
    assert np.array_equal(bd.winding_number(path, pts, chunk_size=1000).compute(), soup_bvh.winding_number(pts))
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        bd.intersect(tmp_path / "missing.npz", o, d).compute()


def test_no_client_threads(soup_bvh):
    """With client=False (or no client) the BVH is one key of the graph (threaded scheduler)."""
    import dask

    o, d = rays_at(soup_bvh.vertices, 3000, seed=9)
    with dask.config.set(scheduler="threads"):
        h = bd.intersect(soup_bvh, o, d, chunk_size=700, client=False)
        _same_hits(h.compute(), soup_bvh.intersect(o, d))


def test_bad_input(client, soup_bvh):
    o, d = rays_at(soup_bvh.vertices, 100)
    with pytest.raises(ValueError, match=r"origins must have shape \(n, 3\) or \(3,\), got \(100, 2\)"):
        bd.intersect(soup_bvh, o[:, :2], d)
    with pytest.raises(ValueError, match="same number of rays, got 100 and 99"):
        bd.intersect(soup_bvh, o, d[:99])
    with pytest.raises(TypeError, match="directions must have a real or integer dtype"):
        bd.intersect(soup_bvh, o, da.from_array(d.astype(complex)))
    with pytest.raises(ValueError, match=r"t_max must be a scalar or have shape \(100,\)"):
        bd.occluded(soup_bvh, o, d, t_max=np.ones(3))
    with pytest.raises(ValueError, match="t_min must not be NaN"):
        bd.intersect(soup_bvh, o, d, t_min=np.nan)
    with pytest.raises(ValueError, match=r"chunk_size must be in \[1, inf\], got 0"):
        bd.intersect(soup_bvh, o, d, chunk_size=0)
    with pytest.raises(TypeError, match="tree must be a bonsai_bvh.BVH, a path"):
        bd.intersect(42, o, d)
    with pytest.raises(TypeError, match="client must be a distributed.Client"):
        bd.intersect(soup_bvh, o, d, client="tcp://x")
    with pytest.raises(ValueError, match="width must be one of"):
        bd.count(soup_bvh, o, d, width=3)
    with pytest.raises(ValueError, match="unknown chunk sizes"):
        x = da.from_array(o, chunks=(10, 3))
        bd.intersect(soup_bvh, x[x[:, 0] > 0], d)
    with pytest.raises(ValueError, match=r"points must have shape \(n, 3\)"):
        bd.contains(soup_bvh, np.ones((4, 4)))
    bad = o.copy()
    bad[57] = np.inf
    with pytest.raises(ValueError, match="origins must be finite.*row 7.*row 50 of the batch"):
        bd.intersect(soup_bvh, bad, d, chunk_size=50).compute()


# ---------------------------------------------------------------------------------------- killed worker
def _slow_rays(block, marker_dir, block_info=None):
    """Rays made on the worker, slowly, leaving a marker file per chunk run."""
    lo = block_info[None]["array-location"][0][0]
    Path(marker_dir, f"{lo}-{os.getpid()}-{time.monotonic_ns()}").touch()
    time.sleep(0.15)
    rng = np.random.default_rng(lo)
    o = (rng.random((block.shape[0], 3)) * 10).astype(np.float32)
    return o


def _wait_markers(marker_dir: Path, n: int, timeout: float = 60):
    t0 = time.monotonic()
    while len(list(marker_dir.iterdir())) < n:
        assert time.monotonic() - t0 < timeout, "the run did not start"
        time.sleep(0.02)


def _kill_one_worker(client):
    pids = client.run(os.getpid)
    addr = sorted(pids)[0]
    os.kill(pids[addr], signal.SIGKILL)
    return addr


def test_worker_killed_mid_run(client, soup_bvh, tmp_path):
    n, chunk = 24 * 1000, 1000
    markers = tmp_path / "markers"
    markers.mkdir()
    base = da.zeros((n, 3), chunks=(chunk, 3), dtype=np.float32)
    o = base.map_blocks(_slow_rays, str(markers), dtype=np.float32)
    d = np.array([0.3, -0.2, 1.0])
    fut = client.compute(bd.intersect(soup_bvh, o, d).records)
    _wait_markers(markers, 4)
    _kill_one_worker(client)
    started = len(list(markers.iterdir()))
    rec = fut.result(timeout=120)
    assert started < n // chunk, "the kill came after the run"
    o_np = np.concatenate([_slow_rays(np.zeros((chunk, 3)), str(tmp_path),
                                      {None: {"array-location": [(i, i + chunk)]}}) for i in range(0, n, chunk)])
    ref = soup_bvh.intersect(o_np, d)
    assert len(rec) == n  # nothing lost or doubled, and in order
    for k in HIT_FIELDS:
        assert np.array_equal(rec[k], getattr(ref, k)), k
    client.wait_for_workers(2, timeout=120)


# ---------------------------------------------------------------------------------------- datasets
def _write_obj(path: Path, v, f):
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def _dataset(folder: Path, n: int = 5, corrupt: bool = True):
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        v, f = _cube(2 + i)
        v = v * np.float32(1 + 0.3 * i) + np.float32(i)
        p = folder / f"cube_{i}.obj"
        _write_obj(p, v, f)
        paths.append(str(p))
    if corrupt:
        bad = folder / "broken.obj"
        bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")  # a face refers to a vertex that is not there
        paths.insert(2, str(bad))
    return paths


def _expected(path: str, query: bd.SampleQuery, seed: int = 0) -> dict:
    mesh = load_mesh(path)
    bvh = bonsai_bvh.build(mesh, method="binned")
    return query(bvh, mesh, bd.mesh_rng(Path(path).name, seed))


def test_dataset_with_a_corrupt_mesh(client, tmp_path):
    paths = _dataset(tmp_path / "meshes")
    query = bd.SampleQuery("sdf", 500)
    out = tmp_path / "out"
    report = bd.map_meshes(paths, query, out, progress=False)
    assert len(report.done) == 5 and len(report.failed) == 1 and not report.skipped and not report.ok
    bad = report.failed[0]
    assert bad["mesh"].endswith("broken.obj") and bad["stage"] == "load"
    assert "MeshLoadError" in bad["error"] and "vertex 6" in bad["error"]
    assert not (out / "broken.obj.npz").exists()
    for p in paths:
        if p.endswith("broken.obj"):
            continue
        with np.load(out / (Path(p).name + ".npz")) as z:
            want = _expected(p, query)
            assert set(z.files) == set(want) | {"meta"}
            for k, a in want.items():
                assert np.array_equal(z[k], a), (p, k)
            assert json.loads(str(z["meta"]))["mesh"] == Path(p).name
    lines = [json.loads(x) for x in (out / "report.jsonl").read_text().splitlines()]
    assert lines[0]["to_do"] == 6 and sorted(r["status"] for r in lines[1:]) == ["done"] * 5 + ["failed"]
    # the occupancy query of the same meshes is another job: refused in the same folder
    with pytest.raises(ValueError, match="holds the results of another job"):
        bd.map_meshes(paths, bd.SampleQuery("occupancy", 500), out, progress=False)


def test_zarr_format(client, tmp_path):
    zarr = pytest.importorskip("zarr", reason="zarr is not installed (format='zarr' needs it)")
    paths = _dataset(tmp_path / "meshes", n=2, corrupt=False)
    query = bd.SampleQuery("occupancy", 400)
    report = bd.map_meshes(paths, query, tmp_path / "out", format="zarr", progress=False)
    assert report.ok and len(report.done) == 2
    for p in paths:
        g = zarr.open_group(str(tmp_path / "out" / (Path(p).name + ".zarr")), mode="r")
        want = _expected(p, query)
        for k, a in want.items():
            assert np.array_equal(g[k][...], a), k
        assert g.attrs["meta"]["mesh"] == Path(p).name
    again = bd.map_meshes(paths, query, tmp_path / "out", format="zarr", progress=False)
    assert len(again.skipped) == 2 and not again.done


class _SlowQuery:
    """A query that takes a while and leaves a marker per call (to see what ran, and where)."""

    def __init__(self, marker_dir, sleep):
        self.marker_dir, self.sleep = str(marker_dir), sleep

    def __call__(self, bvh, mesh, rng):
        Path(self.marker_dir, f"{mesh.name}-{os.getpid()}-{time.monotonic_ns()}").touch()
        time.sleep(self.sleep)
        return bd.SampleQuery("occupancy", 300)(bvh, mesh, rng)


def _calls(marker_dir: Path) -> list[str]:
    return sorted(p.name.split("-")[0] for p in marker_dir.iterdir())


def test_rerun_after_interrupted_run(client, tmp_path):
    paths = _dataset(tmp_path / "meshes", n=8, corrupt=False)
    markers = tmp_path / "markers"
    markers.mkdir()
    out = tmp_path / "out"
    fn = _SlowQuery(markers, 0.2)

    def interrupt(rec, n, total):
        if n == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bd.map_meshes(paths, fn, out, key="slow", progress=interrupt)
    time.sleep(0.5)  # tasks already running when it was interrupted may still finish their write
    written = sorted(p.name[:-4] for p in out.glob("*.npz"))
    assert 3 <= len(written) < 8
    missing = sorted(Path(p).name for p in paths if Path(p).name not in written)
    (out / f".{missing[0]}.npz.abc123.tmp").write_bytes(b"PK\x03\x04 half a zip")  # an interrupted write
    for m in markers.iterdir():
        m.unlink()
    report = bd.map_meshes(paths, fn, out, key="slow", progress=False)
    assert sorted(Path(p).name for p in report.skipped) == written
    assert sorted(Path(r["mesh"]).name for r in report.done) == missing == _calls(markers)
    assert not list(out.glob(".*.tmp"))
    for p in paths:
        with np.load(out / (Path(p).name + ".npz")) as z:
            assert np.array_equal(z["inside"], _expected(p, bd.SampleQuery("occupancy", 300))["inside"])


def test_worker_killed_during_map(client, tmp_path):
    paths = _dataset(tmp_path / "meshes", n=10, corrupt=False)
    markers = tmp_path / "markers"
    markers.mkdir()
    out = tmp_path / "out"
    fn = _SlowQuery(markers, 0.3)
    killed = []

    def kill_after_two(rec, n, total):
        if n == 2:
            killed.append(_kill_one_worker(client))

    report = bd.map_meshes(paths, fn, out, key="slow", progress=kill_after_two)
    assert killed and report.ok and len(report.done) == 10
    assert sorted(r["mesh"] for r in report.done) == sorted(paths)  # each once: nothing lost or doubled
    lines = [json.loads(x) for x in (out / "report.jsonl").read_text().splitlines()[1:]]
    assert sorted(r["mesh"] for r in lines) == sorted(paths)
    for p in paths:
        with np.load(out / (Path(p).name + ".npz")) as z:
            assert np.array_equal(z["inside"], _expected(p, bd.SampleQuery("occupancy", 300))["inside"])
    client.wait_for_workers(2, timeout=120)


def test_map_bad_arguments(client, tmp_path):
    paths = _dataset(tmp_path / "m", n=1, corrupt=False)
    q = bd.SampleQuery("closest", 10)
    with pytest.raises(ValueError, match="query must be one of"):
        bd.SampleQuery("volume", 10)
    with pytest.raises(ValueError, match="n_points must be in"):
        bd.SampleQuery("sdf", 0)
    with pytest.raises(TypeError, match="fn must be callable"):
        bd.map_meshes(paths, "sdf", tmp_path / "o")
    with pytest.raises(ValueError, match="paths is empty"):
        bd.map_meshes([], q, tmp_path / "o")
    (tmp_path / "n").mkdir()
    (tmp_path / "n" / "cube_0.obj").write_text((tmp_path / "m" / "cube_0.obj").read_text())
    with pytest.raises(ValueError, match="two meshes of the same file name"):
        bd.map_meshes(paths + [str(tmp_path / "n" / "cube_0.obj")], q, tmp_path / "o")
    with pytest.raises(TypeError, match="build_options has unknown options"):
        bd.map_meshes(paths, q, tmp_path / "o", build_options={"leaf": 3})
    with pytest.raises(TypeError, match="load_options has unknown keys"):
        bd.map_meshes(paths, q, tmp_path / "o", load_options={"max_size": 3})
    with pytest.raises(ValueError, match="format must be one of"):
        bd.map_meshes(paths, q, tmp_path / "o", format="hdf5")
    # a limit of load_mesh applies on the workers: the mesh is reported, not loaded
    r = bd.map_meshes(paths, q, tmp_path / "lim", load_options={"max_triangles": 10}, progress=False)
    assert r.failed and "MeshLimitError" in r.failed[0]["error"] and "max_triangles" in r.failed[0]["error"]


def test_cli_map(client, tmp_path, capsys):
    from bonsai_bvh.cli import main

    folder = tmp_path / "meshes"
    paths = _dataset(folder, n=3)
    out = tmp_path / "out"
    addr = client.scheduler.address
    status = main(["map", str(folder), "--query", "closest", "--points", "200", "--out", str(out),
                   "--scheduler", addr, "--quiet"])
    cap = capsys.readouterr()
    assert status == 1  # broken.obj failed
    assert "3 done, 1 failed, 0 skipped" in cap.out and "broken.obj (load): MeshLoadError" in cap.out
    for p in paths:
        if not p.endswith("broken.obj"):
            with np.load(out / (Path(p).name + ".npz")) as z:
                want = _expected(p, bd.SampleQuery("closest", 200))
                for k in ("points", "closest", "face", "distance"):
                    assert np.array_equal(z[k], want[k]), k
    status = main(["map", str(folder), "--query", "closest", "--points", "200", "--out", str(out),
                   "--scheduler", addr, "--quiet"])
    assert status == 1 and "0 done, 1 failed, 3 skipped" in capsys.readouterr().out
    assert main(["map", str(tmp_path / "nothing"), "--out", str(out), "--scheduler", addr]) == 2
    assert "no such mesh file or folder" in capsys.readouterr().err
