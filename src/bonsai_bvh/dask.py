"""Beyond one machine: ray batches and mesh datasets on Dask (``pip install "bonsai-bvh[dask]"``).

Two ways to outgrow one machine, both on Dask (``dask.array``, ``dask.bag``, ``distributed``), which
runs the same code on a laptop's processes and on a cluster:

- **One tree, many rays** (LiDAR, view factors, acoustics): :func:`intersect`, :func:`occluded`,
  :func:`count`, :func:`intersect_all`, and for points :func:`contains`, :func:`winding_number`,
  :func:`closest_point`, :func:`signed_distance`. They take dask arrays (or numpy arrays, which
  they cut into chunks of ``chunk_size`` rows) and return dask arrays, lazily: nothing runs until
  you ``compute`` them. Each chunk is one task, traced on a worker by the library's own batch
  tracer with ``n_threads`` Numba threads; the results are exactly the single-process ones, bit for
  bit, whatever the chunks, workers or threads.
- **Many meshes** (occupancy / signed-distance datasets): :func:`map_meshes` loads every file with
  ``load_mesh``'s limits, builds a tree and runs a function of yours on it, writing one file per
  mesh atomically; a rerun skips the meshes already written, and a mesh that fails is reported
  with its error (``report.jsonl``) without stopping the others. ``bonsai-bvh map`` is the
  command-line form, with the built-in queries of :class:`SampleQuery`.

Where the tree lives. ``tree`` (the first argument of the ray and point functions) is one of

- a :class:`~bonsai_bvh.BVH`: with a ``distributed`` client (``client=`` or the default one) it is
  pickled once on the client and held by the scheduler as the input of one task
  (:func:`scatter_tree`, remembered for the next call while the BVH lives and is not refit); the
  tasks depend on that key, so Dask moves the tree to each worker that runs them, once per
  computation at most, and never pickles it into a task. Each worker process unpickles it once and
  keeps it (with the layouts it derives at its first task). A copy lost with a dead worker is made
  again from the scheduler's. Without a client (or ``client=False``) it is one key of the graph,
  for the threaded or synchronous scheduler.
- a path (``str`` or ``os.PathLike``) to a file written by ``BVH.save`` on storage every worker
  sees: each worker process loads it once with ``BVH.load`` (all its checks) and keeps it,
  keyed on the path, size and modification time. This survives the loss of every worker.
- a ``distributed.Future`` of a BVH (:func:`scatter_tree`), used as it is.

Threads. ``n_threads=None`` traces with ``BONSAI_BVH_DASK_THREADS`` threads where the worker's
environment sets it (:func:`local_cluster` does: the cores divided among the workers), else with
the worker's Numba setting (``NUMBA_NUM_THREADS``, all cores unless set); an int is capped at
that. The compiled kernels of one worker process run one task at a time (a process-wide lock), so
several Dask threads per worker do not oversubscribe the cores: prefer one Dask thread per worker
process (``threads_per_worker=1``) and give it the cores through Numba.

Memory per worker: the tree (``bvh.nbytes`` plus the mesh and the layouts traced, made on the
worker at its first task) and, per task, its chunk of rays (24 bytes a ray as float32, more
while a float64 input is converted) and results (16 bytes a ray for :func:`intersect`).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
import time
import uuid
import weakref
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import dask
    import dask.array as da
    import dask.bag as db
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError("bonsai_bvh.dask needs Dask: pip install 'bonsai-bvh[dask]' "
                      "(dask[array,bag] and distributed)") from exc

from . import _validate
from .bvh import BVH, DEFAULT_WIDTH
from .queries import AllHits, ClosestPoints
from .traversal import Hits

__all__ = ["intersect", "occluded", "count", "intersect_all", "contains", "winding_number", "closest_point",
           "signed_distance", "scatter_tree", "forget_trees", "DaskHits", "DaskClosestPoints", "AllHitsChunk",
           "merge_all_hits", "map_meshes", "MapReport", "SampleQuery", "QUERIES", "mesh_rng", "local_cluster",
           "DEFAULT_CHUNK", "THREADS_ENV"]

DEFAULT_CHUNK = 1 << 20
"""Rows per chunk (task) when a numpy array is passed: 1,048,576 rays are 24 MiB of float32 rays
and 16 MiB of hits, a fraction of a second of tracing on one core."""

HIT_DTYPE = np.dtype([("t", np.float32), ("face", np.int32), ("u", np.float32), ("v", np.float32)])
CLOSEST_DTYPE = np.dtype([("point", np.float64, (3,)), ("face", np.int32), ("u", np.float64), ("v", np.float64),
                          ("distance", np.float64)])

# One compiled batch at a time per worker process: Numba's parallel kernels already use the cores
# (n_threads), and two of them at once from two Dask threads would only oversubscribe them.
_KERNEL_LOCK = threading.RLock()


# ====================================================================== the tree on the workers
_SCATTERED: "weakref.WeakKeyDictionary[BVH, list]" = weakref.WeakKeyDictionary()
_LOADED: dict = {}  # on a worker: ("path", path, size, mtime_ns) or ("scattered", token) -> BVH, most recent last
_LOADED_MAX = 4
_LOAD_LOCK = threading.Lock()


def _identity(bvh: BVH) -> tuple:
    """The arrays that define the tree: ``refit`` replaces them, so a scattered copy is stale when
    any of them is not the same object any more."""
    return (bvh.vertices, bvh.faces, bvh.prim_ids, bvh.ref_lower, bvh.ref_upper, *bvh.nodes)


def _default_client():
    try:
        from distributed import default_client
    except ImportError:
        return None
    try:
        return default_client()
    except ValueError:
        return None


def _check_client(client):
    if client is None:
        return None
    try:
        from distributed import Client
    except ImportError:
        raise TypeError(f"client must be a distributed.Client, got {type(client).__name__} (distributed is not "
                        "installed: pip install 'bonsai-bvh[dask]')") from None
    if not isinstance(client, Client):
        raise TypeError(f"client must be a distributed.Client or None, got {client!r} ({type(client).__name__})")
    return client


class _TreeBytes:
    """The value of :func:`scatter_tree`'s future on the workers: the pickled BVH and a token.

    A worker unpickles it once per process and keeps the BVH (with the layouts it derives at its
    first task) by token, so a copy moved to it again (Dask's memory manager keeps one replica
    of a key while no task waits for it) costs a transfer, not a rebuild."""

    __slots__ = ("token", "payload")

    def __init__(self, token: str, payload: bytes):
        self.token, self.payload = token, payload

    def __reduce__(self):
        return (_TreeBytes, (self.token, self.payload))


def scatter_tree(bvh: BVH, client=None):
    """Send ``bvh`` to the workers of ``client`` and return a ``distributed.Future`` of it.

    The ray and point functions do this themselves when given a BVH; call it to hold the future
    yourself. The BVH is pickled once here (``BVH.__reduce__``: the arrays ``save`` writes) and
    held by the scheduler as the input of one task, so that a copy lost with a worker is made
    again; each worker process unpickles it once and keeps it. The future is remembered per BVH
    and client and reused while the BVH lives and has not been refit (``refit`` replaces its
    arrays); releasing it (the BVH garbage-collected) frees the scheduler's copy.

    Parameters
    ----------
    bvh : BVH
    client : distributed.Client, optional
        Default: the current client (``distributed.default_client()``).

    Returns
    -------
    distributed.Future
        Pass it as ``tree`` to the functions of this module (its value is the pickled tree with a
        token, not a BVH: workers unpickle it through the module's cache).
    """
    import pickle

    if not isinstance(bvh, BVH):
        raise TypeError(f"bvh must be a bonsai_bvh.BVH, got {type(bvh).__name__}")
    client = _check_client(client) or _default_client()
    if client is None:
        raise ValueError("scatter_tree needs a distributed client: start one (distributed.Client(...)) or pass client=")
    ident = _identity(bvh)
    entries = _SCATTERED.setdefault(bvh, [])
    for i, (cid, arrays, fut) in enumerate(entries):
        if cid == client.id:
            if fut.status not in ("cancelled", "error") and all(a is b for a, b in zip(arrays, ident)):
                return fut
            del entries[i]
            break
    token = uuid.uuid4().hex
    payload = pickle.dumps(bvh, protocol=pickle.HIGHEST_PROTOCOL)
    # the one large task input there is, on purpose (the scheduler's copy is what makes a lost one again)
    with dask.config.set({"distributed.admin.large-graph-warning-threshold": f"{len(payload) + (64 << 20)}B"}):
        fut = client.submit(_TreeBytes, token, payload, key=f"bonsai-tree-{token}", pure=False)
    entries.append((client.id, ident, fut))
    return fut


def _tree_arg(tree, client):
    """What the tasks receive for ``tree``: a future, a shared path, or one graph key."""
    if client is False:  # asked for: the tree in the graph, whatever client there is
        if isinstance(tree, BVH):
            return dask.delayed(tree, traverse=False, pure=False)
    else:
        client = _check_client(client)
    if isinstance(tree, BVH):
        client = client or _default_client()
        if client is None:
            return dask.delayed(tree, traverse=False, pure=False)
        return scatter_tree(tree, client)
    if isinstance(tree, (str, os.PathLike)):
        path = os.fspath(tree)
        if not isinstance(path, str) or not path:
            raise TypeError(f"tree must be a BVH, a path to a saved BVH or a Future, got {tree!r}")
        return path
    try:
        from distributed import Future
    except ImportError:
        Future = ()
    if Future and isinstance(tree, Future):
        return tree
    raise TypeError(f"tree must be a bonsai_bvh.BVH, a path to a file written by BVH.save, or a distributed.Future "
                    f"of a BVH, got {type(tree).__name__}")


def _resolve(tree) -> BVH:
    """On a worker: the BVH a task was given (unpickled once per process, or the file loaded once)."""
    if isinstance(tree, BVH):
        return tree
    if isinstance(tree, _TreeBytes):
        return _unpickled(tree)
    if isinstance(tree, str):
        return _load_shared(tree)
    raise TypeError(f"tree must resolve to a bonsai_bvh.BVH on the worker, got {type(tree).__name__}")


def _remember(key, make):
    with _LOAD_LOCK:
        bvh = _LOADED.pop(key, None)
        if bvh is None:
            bvh = make()
        _LOADED[key] = bvh
        while len(_LOADED) > _LOADED_MAX:
            _LOADED.pop(next(iter(_LOADED)))
    return bvh


def _unpickled(tb: _TreeBytes) -> BVH:
    import pickle

    bvh = _remember(("scattered", tb.token), lambda: pickle.loads(tb.payload))
    if not isinstance(bvh, BVH):
        raise TypeError(f"the scattered tree is a {type(bvh).__name__}, not a bonsai_bvh.BVH")
    return bvh


def forget_trees(client=None) -> dict:
    """Drop the trees every worker process of ``client`` keeps (scattered or loaded from a path;
    at most 4 each, the least recently used go first anyway). Returns ``{worker: count}``."""
    client = _check_client(client) or _default_client()
    if client is None:
        raise ValueError("forget_trees needs a distributed client")
    return client.run(_forget)


def _forget() -> int:
    with _LOAD_LOCK:
        n = len(_LOADED)
        _LOADED.clear()
    return n


def _load_shared(path: str) -> BVH:
    st = os.stat(path)  # FileNotFoundError names the path
    return _remember(("path", os.path.abspath(path), st.st_size, st.st_mtime_ns), lambda: BVH.load(path))


def _threads(n_threads):
    """Check ``n_threads`` on the client (an int >= 1 or None); the worker caps it at its own."""
    if n_threads is None:
        return None
    return _validate.check_int(n_threads, "n_threads", 1)


THREADS_ENV = "BONSAI_BVH_DASK_THREADS"
"""Environment variable of a worker process: the Numba threads of its tasks when ``n_threads`` is
None (:func:`local_cluster` sets it; the worker's whole Numba setting when it is unset)."""


def _worker_threads(n_threads):
    from ._runtime import max_threads

    if n_threads is None:
        try:
            n_threads = int(os.environ[THREADS_ENV])
        except (KeyError, ValueError):
            return None
    return max(1, min(int(n_threads), max_threads()))


# ====================================================================== inputs as dask arrays
def _chunk_size(chunk_size):
    if chunk_size is None:
        return None
    return _validate.check_int(chunk_size, "chunk_size", 1)


def _as_dask_rows(x, name: str, chunk_size, allow_single: bool):
    """``x`` as a dask array of shape ``(n, 3)`` with one chunk across the columns, or a numpy
    ``(3,)`` array when it is a single row and ``allow_single``."""
    if isinstance(x, da.Array):
        if x.dtype == object or x.dtype.kind not in "iuf":
            raise TypeError(f"{name} must have a real or integer dtype, got a dask array of dtype {x.dtype}")
        if x.ndim == 1 and x.shape == (3,):
            if not allow_single:
                raise ValueError(f"{name} must have shape (n, 3), got (3,)")
            return np.asarray(x.compute())
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"{name} must have shape (n, 3){' or (3,)' if allow_single else ''}, got {x.shape}")
        if any(np.isnan(c) for c in x.chunks[0]):
            raise ValueError(f"{name} has unknown chunk sizes (got chunks {x.chunks}); call "
                             f"{name}.compute_chunk_sizes() first")
        if chunk_size is not None:
            x = x.rechunk({0: chunk_size, 1: 3})
        elif len(x.chunks[1]) != 1:
            x = x.rechunk({1: 3})
        return x
    arr = _validate._as_real_array(x, name)
    if arr.shape == (3,):
        if allow_single:
            return arr
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3) or (3,), got {arr.shape}")
    return da.from_array(arr, chunks=(chunk_size or DEFAULT_CHUNK, 3), name=False)


def _as_dask_bound(value, name: str, rows: da.Array, default: float):
    """A ray bound: a float (checked now) or an ``(n, 1)`` dask array chunked like ``rows``."""
    if value is None:
        value = default
    n = rows.shape[0]
    if isinstance(value, da.Array):
        if value.dtype == object or value.dtype.kind not in "iuf":
            raise TypeError(f"{name} must have a real or integer dtype, got a dask array of dtype {value.dtype}")
        if value.ndim == 0:
            return float(_validate.as_ray_bounds(value.compute(), 1, name, default)[0])
        if value.shape != (n,):
            raise ValueError(f"{name} must be a scalar or have shape ({n},), got {value.shape}")
        return value.rechunk((rows.chunks[0],))[:, None]
    arr = _validate._as_real_array(value, name)
    if arr.ndim == 0:
        return float(_validate.as_ray_bounds(arr, 1, name, default)[0])
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    return da.from_array(arr, chunks=(rows.chunks[0],), name=False)[:, None]


def _ray_inputs(origins, directions, t_min, t_max, chunk_size):
    """Blockwise arrays and constants of a ray query."""
    cs = _chunk_size(chunk_size)
    o = _as_dask_rows(origins, "origins", cs, True)
    d = _as_dask_rows(directions, "directions", cs, True)
    if isinstance(o, np.ndarray) and isinstance(d, np.ndarray):
        o = da.from_array(o[None], chunks=(1, 3), name=False)
    if isinstance(o, da.Array) and isinstance(d, da.Array):
        if o.shape[0] != d.shape[0]:
            raise ValueError(f"origins and directions must have the same number of rays, got {o.shape[0]} "
                             f"and {d.shape[0]}")
        if d.chunks[0] != o.chunks[0]:
            d = d.rechunk((o.chunks[0], 3))
    rows = o if isinstance(o, da.Array) else d
    arrays, consts = {}, {}
    for name, x in (("origins", o), ("directions", d)):
        (arrays if isinstance(x, da.Array) else consts)[name] = x
    for name, x, default in (("t_min", t_min, 0.0), ("t_max", t_max, np.inf)):
        b = _as_dask_bound(x, name, rows, default)
        (arrays if isinstance(b, da.Array) else consts)[name] = b
    return rows, arrays, consts


def _point_inputs(points, chunk_size):
    p = _as_dask_rows(points, "points", _chunk_size(chunk_size), False)
    return p, {"points": p}, {}


# ====================================================================== tasks
def _block(*blocks, tree, query, names, consts, opts, block_info=None):
    """One chunk on a worker: the library's own batch query on the chunk's rows."""
    bvh = _resolve(tree)
    kw = dict(consts)
    for name, b in zip(names, blocks):
        kw[name] = b[:, 0] if b.ndim == 2 and b.shape[1] == 1 else b
    opts = dict(opts)
    if "n_threads" in opts:
        opts["n_threads"] = _worker_threads(opts["n_threads"])
    start = block_info[None]["array-location"][0][0] if block_info else 0
    try:
        with _KERNEL_LOCK:
            return _run(bvh, query, kw, opts)
    except (ValueError, TypeError) as exc:
        if start:
            raise type(exc)(f"{exc} [rows counted from the start of this chunk, which is row {start} of the "
                            "batch]") from None
        raise


def _run(bvh: BVH, query: str, kw: dict, opts: dict):
    if query in ("intersect", "occluded", "count", "intersect_all"):
        args = (kw["origins"], kw["directions"], kw["t_min"], kw["t_max"])
        if query == "intersect":
            h = bvh.intersect(*args, **opts)
            out = np.empty(len(h), HIT_DTYPE)
            out["t"], out["face"], out["u"], out["v"] = h.t, h.face, h.u, h.v
            return out
        return getattr(bvh, query)(*args, **opts)
    pts = kw["points"]
    if query == "closest_point":
        c = bvh.closest_point(pts, **opts)
        out = np.empty(len(c.face), CLOSEST_DTYPE)
        out["point"], out["face"], out["u"], out["v"], out["distance"] = c.point, c.face, c.u, c.v, c.distance
        return out
    return getattr(bvh, query)(pts, **opts)


def _map_rows(tree, query, rows, arrays, consts, opts, dtype, client):
    """One task per chunk of ``rows``: a dask array of ``(n,)`` results of ``dtype``."""
    names = list(arrays)
    return da.map_blocks(_block, *arrays.values(), tree=_tree_arg(tree, client), query=query, names=names,
                         consts=consts, opts=opts, drop_axis=1 if rows.ndim == 2 else None, dtype=dtype,
                         meta=np.empty((0,), dtype), chunks=(rows.chunks[0],),
                         name=f"bonsai-{query.replace('_', '-')}-" + uuid.uuid4().hex[:12])


def _field(rec: da.Array, name: str) -> da.Array:
    sub = rec.dtype[name]
    if sub.shape:
        return rec.map_blocks(_take_field, name, dtype=sub.base, meta=np.empty((0,) + sub.shape, sub.base),
                              new_axis=list(range(1, 1 + len(sub.shape))),
                              chunks=(rec.chunks[0],) + tuple((k,) for k in sub.shape))
    return rec.map_blocks(_take_field, name, dtype=sub, meta=np.empty((0,), sub))


def _take_field(block, name):
    return np.ascontiguousarray(block[name])


# ====================================================================== results
@dataclass(frozen=True)
class DaskHits:
    """Closest hits of ``n`` rays as dask arrays (lazy): the fields of :class:`~bonsai_bvh.Hits`.

    Attributes
    ----------
    t : (n,) float32 dask array
        ``inf`` for a miss.
    face : (n,) int32 dask array
        -1 for a miss.
    u, v : (n,) float32 dask arrays
    records : (n,) dask array of ``HIT_DTYPE`` (the four fields of each ray: what a task returns)

    ``compute()`` traces once and returns a :class:`~bonsai_bvh.Hits`; computing the fields one
    by one traces again for each (``persist`` ``records`` first, or use ``dask.compute``).
    """

    t: da.Array
    face: da.Array
    u: da.Array
    v: da.Array
    records: da.Array = field(repr=False)

    @property
    def hit(self) -> da.Array:
        """``(n,)`` bool dask array: True where the ray hit a face."""
        return self.face >= 0

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def compute(self, **kwargs) -> Hits:
        """The hits as numpy arrays (one pass; ``kwargs`` go to ``dask.compute``)."""
        t, f, u, v = dask.compute(self.t, self.face, self.u, self.v, **kwargs)
        return Hits(t, f, u, v)


@dataclass(frozen=True)
class DaskClosestPoints:
    """Closest points of ``n`` query points as dask arrays: the fields of
    :class:`~bonsai_bvh.ClosestPoints` (``point (n, 3) float64``, ``face (n,) int32``, ``u, v,
    distance (n,) float64``); ``compute()`` returns a ``ClosestPoints`` in one pass."""

    point: da.Array
    face: da.Array
    u: da.Array
    v: da.Array
    distance: da.Array
    records: da.Array = field(repr=False)

    def __len__(self) -> int:
        return int(self.face.shape[0])

    def compute(self, **kwargs) -> ClosestPoints:
        return ClosestPoints(*dask.compute(self.point, self.face, self.u, self.v, self.distance, **kwargs))


class AllHitsChunk(tuple):
    """One chunk of :func:`intersect_all`: ``(start, hits)``, the rays ``start .. start +
    len(hits) - 1`` of the batch and their :class:`~bonsai_bvh.AllHits` (offsets from 0)."""

    __slots__ = ()

    def __new__(cls, start: int, hits: AllHits):
        return tuple.__new__(cls, (int(start), hits))

    def __reduce__(self):
        return (AllHitsChunk, (self[0], self[1]))

    @property
    def start(self) -> int:
        return self[0]

    @property
    def hits(self) -> AllHits:
        return self[1]


def merge_all_hits(chunks: Iterable[AllHitsChunk]) -> AllHits:
    """Join the chunks of :func:`intersect_all` (any order) into one :class:`~bonsai_bvh.AllHits`
    of the whole batch. They must cover the rays ``0 .. n - 1`` without gaps or overlaps."""
    parts = sorted(chunks, key=lambda c: c[0])
    if not parts:
        raise ValueError("chunks is empty: nothing to merge")
    offsets, t, face, u, v = [np.zeros(1, np.int64)], [], [], [], []
    expect, total = 0, 0
    for c in parts:
        if not isinstance(c, tuple) or len(c) != 2 or not isinstance(c[1], AllHits):
            raise TypeError(f"chunks must hold AllHitsChunk values (start, AllHits), got {type(c).__name__}")
        start, h = c
        if start != expect:
            raise ValueError(f"chunks must cover the rays without gaps or overlaps: a chunk starts at ray {start}, "
                             f"expected {expect}")
        offsets.append(h.offsets[1:] + total)
        t.append(h.t), face.append(h.face), u.append(h.u), v.append(h.v)
        total += int(h.offsets[-1])
        expect += len(h)
    cat = np.concatenate
    return AllHits(cat(offsets), cat(t), cat(face), cat(u), cat(v))


def _all_hits_part(o, d, tmin, tmax, start, *, tree, consts, opts):
    kw = dict(consts)
    for name, b in (("origins", o), ("directions", d), ("t_min", tmin), ("t_max", tmax)):
        if b is not None:
            kw[name] = b[:, 0] if b.ndim == 2 and b.shape[1] == 1 else b
    opts = dict(opts, n_threads=_worker_threads(opts.get("n_threads")))
    try:
        with _KERNEL_LOCK:
            h = _resolve(tree).intersect_all(kw["origins"], kw["directions"], kw["t_min"], kw["t_max"], **opts)
    except (ValueError, TypeError) as exc:
        if start:
            raise type(exc)(f"{exc} [rows counted from the start of this chunk, which is row {start} of the "
                            "batch]") from None
        raise
    return [AllHitsChunk(start, h)]


# ====================================================================== the ray queries
def _ray_opts(width, n_threads, **extra):
    from .bvh import _check_width

    return dict(width=_check_width(width), n_threads=_threads(n_threads), **extra)


def intersect(tree, origins, directions, t_min=0.0, t_max=np.inf, *, chunk_size: int | None = None,
              width: int = DEFAULT_WIDTH, n_threads: int | None = None, tracer: str = "auto", packets="auto",
              client=None) -> DaskHits:
    """Closest hit of every ray, on Dask: :meth:`BVH.intersect <bonsai_bvh.BVH.intersect>` per chunk.

    Parameters
    ----------
    tree : BVH, path or distributed.Future
        The tree (scattered once per worker), a file written by ``BVH.save`` that every worker
        can read (loaded once per worker process), or a future from :func:`scatter_tree`.
    origins, directions : (n, 3) dask or numpy arrays of a real dtype
        Converted to float32 per chunk. One of them may be a single ``(3,)`` ray. A numpy array
        is cut into chunks of ``chunk_size`` rows (and becomes part of the graph: for batches
        larger than the client's memory, make the rays on the workers as dask arrays).
    t_min, t_max : float or (n,) dask or numpy array
        The ray interval, ``t_min <= t <= t_max``.
    chunk_size : int, optional
        Rows per task: default the dask arrays' own chunks, or :data:`DEFAULT_CHUNK` (1,048,576)
        for numpy input; given, the arrays are rechunked to it.
    width, tracer, packets
        As for ``BVH.intersect`` (the results do not depend on them).
    n_threads : int, optional
        Numba threads per task (default: the worker's, see the module docstring; capped at its
        Numba setting).
    client : distributed.Client or False, optional
        Where to scatter a BVH (default: the current client). With no client, or ``False``, a BVH
        is one key of the graph instead (for the threaded and synchronous schedulers).

    Returns
    -------
    DaskHits
        ``t (n,) float32``, ``face (n,) int32``, ``u, v (n,) float32`` dask arrays, chunked like
        the rays; ``.compute()`` gives a :class:`~bonsai_bvh.Hits`.

    Raises
    ------
    TypeError, ValueError
        Now for wrong dtypes, shapes and options; at compute time for bad values (NaN, inf
        origins, zero directions), naming the row within its chunk and the chunk's first row.
    """
    from .bvh import TRACERS, _check_packets

    if tracer not in TRACERS:
        raise ValueError(f"tracer must be one of {TRACERS}, got {tracer!r}")
    opts = _ray_opts(width, n_threads, tracer=tracer, packets=_check_packets(packets))
    rows, arrays, consts = _ray_inputs(origins, directions, t_min, t_max, chunk_size)
    rec = _map_rows(tree, "intersect", rows, arrays, consts, opts, HIT_DTYPE, client)
    return DaskHits(_field(rec, "t"), _field(rec, "face"), _field(rec, "u"), _field(rec, "v"), rec)


def occluded(tree, origins, directions, t_min=0.0, t_max=np.inf, *, chunk_size: int | None = None,
             width: int = DEFAULT_WIDTH, n_threads: int | None = None, tracer: str = "auto", client=None) -> da.Array:
    """Whether each ray hits any face with ``t_min <= t <= t_max``: an ``(n,)`` bool dask array.
    Parameters as for :func:`intersect`."""
    from .bvh import TRACERS

    if tracer not in TRACERS:
        raise ValueError(f"tracer must be one of {TRACERS}, got {tracer!r}")
    opts = _ray_opts(width, n_threads, tracer=tracer)
    rows, arrays, consts = _ray_inputs(origins, directions, t_min, t_max, chunk_size)
    return _map_rows(tree, "occluded", rows, arrays, consts, opts, np.dtype(bool), client)


def count(tree, origins, directions, t_min=0.0, t_max=np.inf, *, unique: bool = True,
          chunk_size: int | None = None, width: int = DEFAULT_WIDTH, n_threads: int | None = None,
          client=None) -> da.Array:
    """Hits per ray (``BVH.count``): an ``(n,)`` int32 dask array. ``unique`` as for
    ``BVH.intersect_all``; the other parameters as for :func:`intersect`."""
    from .bvh import _check_bool

    opts = _ray_opts(width, n_threads, unique=_check_bool(unique, "unique"))
    rows, arrays, consts = _ray_inputs(origins, directions, t_min, t_max, chunk_size)
    return _map_rows(tree, "count", rows, arrays, consts, opts, np.dtype(np.int32), client)


def intersect_all(tree, origins, directions, t_min=0.0, t_max=np.inf, *, unique: bool = True,
                  chunk_size: int | None = None, width: int = DEFAULT_WIDTH, n_threads: int | None = None,
                  client=None) -> "db.Bag":
    """Every hit of every ray (``BVH.intersect_all``), one bag element per chunk of rays.

    The number of hits per ray is not known before tracing, so the result is a ``dask.bag.Bag``
    with one partition per chunk, each holding one :class:`AllHitsChunk` ``(start, AllHits)``:
    reduce it where it is (``bag.map(lambda c: ...)``: histograms, per-chunk files), or
    ``merge_all_hits(bag.compute())`` to get one ``AllHits`` of the whole batch (which must fit
    the client). For the counts alone, :func:`count` is a plain dask array and stores no hits.
    Parameters as for :func:`count`.
    """
    from .bvh import _check_bool

    opts = _ray_opts(width, n_threads, unique=_check_bool(unique, "unique"))
    rows, arrays, consts = _ray_inputs(origins, directions, t_min, t_max, chunk_size)
    tree_arg = _tree_arg(tree, client)
    blocks = {k: v.to_delayed().ravel() for k, v in arrays.items()}
    starts = np.concatenate([[0], np.cumsum(rows.chunks[0])[:-1]]).astype(int)
    part = dask.delayed(_all_hits_part, pure=True)
    parts = []
    for i, s in enumerate(starts):
        b = [blocks[k][i] if k in blocks else None for k in ("origins", "directions", "t_min", "t_max")]
        parts.append(part(*b, int(s), tree=tree_arg, consts=consts, opts=opts,
                          dask_key_name=f"bonsai-intersect-all-{uuid.uuid4().hex[:12]}-{i}"))
    return db.from_delayed(parts)


# ====================================================================== the point queries
def contains(tree, points, *, method: str = "winding", accuracy: float = 2.0, surface_distance: float = 0.0,
             chunk_size: int | None = None, width: int = DEFAULT_WIDTH, n_threads: int | None = None,
             client=None) -> da.Array:
    """Whether each point is inside the mesh (``BVH.contains``): an ``(n,)`` bool dask array.

    ``points`` is an ``(n, 3)`` dask or numpy array of a real dtype (float64 per chunk); ``method``,
    ``accuracy`` and ``surface_distance`` as for ``BVH.contains``; the rest as for :func:`intersect`.
    """
    from .bvh import _check_width
    from .queries._common import check_nonneg

    if method not in ("winding", "parity"):
        raise ValueError(f"method must be 'winding' or 'parity', got {method!r}")
    opts = dict(method=method, accuracy=_validate.check_float(accuracy, "accuracy", 1.0),
                surface_distance=check_nonneg(surface_distance, "surface_distance", allow_inf=False),
                width=_check_width(width), n_threads=_threads(n_threads))
    rows, arrays, consts = _point_inputs(points, chunk_size)
    return _map_rows(tree, "contains", rows, arrays, consts, opts, np.dtype(bool), client)


def winding_number(tree, points, *, accuracy: float = 2.0, chunk_size: int | None = None,
                   n_threads: int | None = None, client=None) -> da.Array:
    """Generalised winding number at each point (``BVH.winding_number``): ``(n,)`` float64 dask
    array. Parameters as for :func:`contains`."""
    opts = dict(accuracy=_validate.check_float(accuracy, "accuracy", 1.0), n_threads=_threads(n_threads))
    rows, arrays, consts = _point_inputs(points, chunk_size)
    return _map_rows(tree, "winding_number", rows, arrays, consts, opts, np.dtype(np.float64), client)


def closest_point(tree, points, max_distance: float = np.inf, *, chunk_size: int | None = None,
                  width: int = DEFAULT_WIDTH, n_threads: int | None = None, client=None) -> DaskClosestPoints:
    """The closest point on the mesh to each point (``BVH.closest_point``), as dask arrays.

    Returns a :class:`DaskClosestPoints`: ``point (n, 3) float64``, ``face (n,) int32`` (-1 where
    none is within ``max_distance``), ``u, v, distance (n,) float64``. Parameters as for
    :func:`contains`; ``max_distance`` as for ``BVH.closest_point``.
    """
    from .bvh import _check_width
    from .queries._common import check_nonneg

    opts = dict(max_distance=check_nonneg(max_distance, "max_distance"), width=_check_width(width),
                n_threads=_threads(n_threads))
    rows, arrays, consts = _point_inputs(points, chunk_size)
    rec = _map_rows(tree, "closest_point", rows, arrays, consts, opts, CLOSEST_DTYPE, client)
    return DaskClosestPoints(*(_field(rec, f) for f in ("point", "face", "u", "v", "distance")), rec)


def signed_distance(tree, points, *, accuracy: float = 2.0, chunk_size: int | None = None,
                    width: int = DEFAULT_WIDTH, n_threads: int | None = None, client=None) -> da.Array:
    """Distance to the surface, negative inside (``BVH.signed_distance``): ``(n,)`` float64 dask
    array. Parameters as for :func:`contains`."""
    from .bvh import _check_width

    opts = dict(accuracy=_validate.check_float(accuracy, "accuracy", 1.0), width=_check_width(width),
                n_threads=_threads(n_threads))
    rows, arrays, consts = _point_inputs(points, chunk_size)
    return _map_rows(tree, "signed_distance", rows, arrays, consts, opts, np.dtype(np.float64), client)


# ====================================================================== local clusters
def local_cluster(n_workers: int | None = None, *, n_threads: int | None = None, threads_per_worker: int = 1,
                  dashboard_address=None, **kwargs):
    """A ``distributed.LocalCluster`` of worker processes set up for tracing.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: the machine's cores).
    n_threads : int, optional
        Numba threads of each task (``BONSAI_BVH_DASK_THREADS`` in the workers' environment, what
        ``n_threads=None`` means there; default the cores divided among the workers, at least 1).
    threads_per_worker : int
        Dask threads per worker (default 1: the kernels of one process run one task at a time).
    dashboard_address : str, optional
        ``None`` (default): no dashboard; ``":8787"`` for one (needs ``bokeh``).
    **kwargs
        Passed to ``LocalCluster``.

    Use it as ``with local_cluster(2) as cluster, distributed.Client(cluster) as client: ...``.
    """
    from distributed import LocalCluster

    cores = os.cpu_count() or 1
    n_workers = cores if n_workers is None else _validate.check_int(n_workers, "n_workers", 1)
    tpw = _validate.check_int(threads_per_worker, "threads_per_worker", 1)
    nt = max(1, cores // n_workers) if n_threads is None else _validate.check_int(n_threads, "n_threads", 1)
    env = dict(kwargs.pop("env", None) or {}, **{THREADS_ENV: str(nt)})
    return LocalCluster(n_workers=n_workers, threads_per_worker=tpw, processes=True,
                        dashboard_address=dashboard_address, env=env, **kwargs)


# ====================================================================== mesh datasets
FORMATS = ("npz", "zarr")
REPORT_NAME = "report.jsonl"
MANIFEST_NAME = "map.json"
_LOAD_KEYS = ("allow_outside", "max_bytes", "max_triangles", "max_instances")


def mesh_rng(name: str, seed: int = 0) -> np.random.Generator:
    """The random generator :func:`map_meshes` gives the function for the mesh file ``name``
    (a file name, not a path: moving the dataset keeps the samples): seeded by the SHA-256 of the
    name and ``seed``, so the same on every machine, worker and run."""
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__}")
    seed = _validate.check_int(seed, "seed", 0)
    h = int.from_bytes(hashlib.sha256(name.encode("utf-8", "surrogateescape")).digest()[:16], "little")
    return np.random.default_rng(np.random.SeedSequence([seed, h]))


class SampleQuery:
    """The built-in per-mesh queries of :func:`map_meshes` and ``bonsai-bvh map``.

    Each samples ``n_points`` points uniformly in the mesh's bounding box grown by ``padding``
    times its size on every side (float32 points, from the mesh's own generator, so the same on
    every run) and writes ``points (n, 3) float32``, ``bounds (2, 3) float32`` (the box sampled)
    and, by query:

    - ``"sdf"``: ``sdf (n,) float64``, the signed distance (negative inside, sign from the winding
      number: ``BVH.signed_distance``);
    - ``"occupancy"`` (or ``"contains"``): ``inside (n,) bool`` (``BVH.contains``, winding number
      >= 0.5);
    - ``"closest"``: ``closest (n, 3) float64``, ``face (n,) int32``, ``distance (n,) float64``
      (``BVH.closest_point``).

    Parameters
    ----------
    query : {"sdf", "occupancy", "contains", "closest"}
    n_points : int
    padding : float
        Fraction of the box size added on each side (default 0.05; 0 samples the box itself).
    accuracy : float
        The winding number's accuracy (``sdf``, ``occupancy``).
    """

    def __init__(self, query: str = "sdf", n_points: int = 100_000, padding: float = 0.05, accuracy: float = 2.0):
        if query not in QUERIES:
            raise ValueError(f"query must be one of {tuple(QUERIES)}, got {query!r}")
        self.query = "occupancy" if query == "contains" else query
        self.n_points = _validate.check_int(n_points, "n_points", 1)
        self.padding = _validate.check_float(padding, "padding", 0.0)
        self.accuracy = _validate.check_float(accuracy, "accuracy", 1.0)

    def describe(self) -> dict:
        return {"query": self.query, "n_points": self.n_points, "padding": self.padding, "accuracy": self.accuracy}

    def __repr__(self) -> str:
        return "SampleQuery(" + ", ".join(f"{k}={v!r}" for k, v in self.describe().items()) + ")"

    def __call__(self, bvh: BVH, mesh, rng: np.random.Generator) -> dict:
        lo, hi = mesh.bounds().astype(np.float64)
        ext = hi - lo
        lo, hi = lo - self.padding * ext, hi + self.padding * ext
        pts = (lo + rng.random((self.n_points, 3)) * (hi - lo)).astype(np.float32)
        out = {"points": pts, "bounds": np.stack([lo, hi]).astype(np.float32)}
        if self.query == "sdf":
            out["sdf"] = bvh.signed_distance(pts, accuracy=self.accuracy)
        elif self.query == "occupancy":
            out["inside"] = bvh.contains(pts, accuracy=self.accuracy)
        else:
            c = bvh.closest_point(pts)
            out["closest"], out["face"], out["distance"] = c.point, c.face, c.distance
        return out


QUERIES = {"sdf": "signed distance, negative inside: sdf (n,) float64",
           "occupancy": "inside or not (winding number >= 0.5): inside (n,) bool",
           "contains": "the same as occupancy",
           "closest": "closest point: closest (n, 3) float64, face (n,) int32, distance (n,) float64"}
"""The built-in queries of :class:`SampleQuery` and what each writes besides ``points`` and ``bounds``."""


@dataclass
class MapReport:
    """What :func:`map_meshes` did.

    Attributes
    ----------
    done, failed : list of dict
        One record per mesh computed in this run (the lines it appended to ``report.jsonl``):
        ``mesh`` (the path given), ``out`` (the file written), ``status`` (``"done"`` or
        ``"failed"``), ``triangles``, ``seconds`` (``load``, ``build``, ``query``, ``write``),
        ``cpu_seconds`` (of the worker process meanwhile), ``bytes`` (written), ``worker``; a failure has ``stage`` (``load``, ``build``, ``query``, ``write`` or
        ``worker``) and ``error`` (the exception's type and message) instead.
    skipped : list of str
        The meshes whose output was already there (done by an earlier run).
    seconds : float
        Wall-clock time of the run.
    report : Path
        The JSON lines log.
    """

    done: list
    failed: list
    skipped: list
    seconds: float
    report: Path

    @property
    def ok(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        n = len(self.done)
        rate = f", {n / self.seconds:.2f} meshes/s" if n and self.seconds > 0 else ""
        return (f"{n} done, {len(self.failed)} failed, {len(self.skipped)} skipped (already done) in "
                f"{self.seconds:.1f} s{rate}; report: {self.report}")


def _out_name(path: str, fmt: str) -> str:
    return f"{Path(path).name}.{fmt}"


def _is_done(out: Path) -> bool:
    return out.exists()


def _write_result(out: Path, arrays: dict, fmt: str, meta: dict) -> int:
    """Write ``arrays`` to ``out`` atomically (a temporary name, then a rename); returns bytes."""
    from ._atomic import write_atomic

    clean = {}
    for k, v in arrays.items():
        if not isinstance(k, str) or not k.isidentifier() or k == "meta":
            raise ValueError(f"the function's result keys must be identifiers other than 'meta', got {k!r}")
        a = np.asarray(v)
        if a.dtype == object or a.dtype.kind not in "biufc":
            raise TypeError(f"the function's result {k!r} must be a numeric or bool array, got dtype {a.dtype}")
        clean[k] = a
    if fmt == "npz":
        clean["meta"] = np.array(json.dumps(meta, sort_keys=True))
        write_atomic(out, lambda fh: np.savez(fh, **clean))
        return out.stat().st_size
    import shutil

    import zarr

    for k, a in clean.items():
        if a.ndim == 0:
            raise ValueError(f"the function's result {k!r} is a 0-d array: zarr stores arrays of one dimension or "
                             "more (return shape (1,))")
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        zarr.save_group(str(tmp), **clean)
        zarr.open_group(str(tmp), mode="r+").attrs["meta"] = meta  # the group's attributes (no 0-d strings)
        if out.exists():  # overwrite: move the old one aside first (a directory is not replaced)
            old = out.parent / f".{out.name}.{uuid.uuid4().hex[:8]}.old"
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
        tmp = None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return sum(f.stat().st_size for f in out.rglob("*") if f.is_file())


def _map_one(path: str, out: str, *, fn, method, build_options, load_options, fmt, n_threads, seed):
    """One mesh on a worker: load, build, ``fn``, write. Returns its record; never raises for
    the mesh's own failures (they are the record)."""
    from ._runtime import thread_limit
    from .api import build
    from .io import load_mesh

    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        worker = None
    rec = {"mesh": path, "out": out, "worker": worker, "seconds": {}}
    stage = "load"
    c0 = time.process_time()
    t0 = time.perf_counter()
    try:
        mesh = load_mesh(path, **load_options)
        rec["triangles"] = mesh.n_triangles
        rec["seconds"]["load"] = round(time.perf_counter() - t0, 4)
        nt = _worker_threads(n_threads)
        with _KERNEL_LOCK, thread_limit(nt):
            stage = "build"
            t0 = time.perf_counter()
            opts = dict(build_options)
            if nt is not None:
                opts.setdefault("n_threads", nt)
            bvh = build(mesh, method=method, **opts)
            rec["seconds"]["build"] = round(time.perf_counter() - t0, 4)
            stage = "query"
            t0 = time.perf_counter()
            result = fn(bvh, mesh, mesh_rng(Path(path).name, seed))
            if not isinstance(result, Mapping):
                raise TypeError(f"the function must return a dict of arrays, got {type(result).__name__}")
            rec["seconds"]["query"] = round(time.perf_counter() - t0, 4)
        stage = "write"
        t0 = time.perf_counter()
        meta = {"mesh": Path(path).name, "triangles": mesh.n_triangles, "method": method, "seed": seed}
        rec["bytes"] = _write_result(Path(out), dict(result), fmt, meta)
        rec["seconds"]["write"] = round(time.perf_counter() - t0, 4)
        rec["status"] = "done"
    except Exception as exc:  # noqa: BLE001 - a mesh's failure is its record, the others go on
        rec.update(status="failed", stage=stage, error=f"{type(exc).__name__}: {exc}")
    rec["cpu_seconds"] = round(time.process_time() - c0, 4)  # of the worker process, while it ran this mesh
    return rec


def _check_manifest(out_dir: Path, manifest: dict, overwrite: bool):
    from ._atomic import write_atomic

    path = out_dir / MANIFEST_NAME
    if path.exists() and not overwrite:
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: cannot be read as the manifest of an earlier run ({exc}); remove it or pass "
                             "overwrite=True") from None
        diff = {k: (old.get(k), v) for k, v in manifest.items() if old.get(k) != v}
        if diff:
            shown = "; ".join(f"{k}: {a!r} before, {b!r} now" for k, (a, b) in diff.items())
            raise ValueError(f"{out_dir} holds the results of another job ({shown}): use another out_dir, or "
                             "overwrite=True (bonsai-bvh map --overwrite) to recompute every mesh")
    write_atomic(path, lambda fh: fh.write((json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()))


def _progress_sink(progress, total: int):
    """``(update(record), close())`` for the progress option."""
    if callable(progress) and not isinstance(progress, bool):
        state = {"n": 0}

        def update(rec):
            state["n"] += 1
            progress(rec, state["n"], total)
        return update, lambda: None
    if not progress:
        return (lambda rec: None), (lambda: None)
    try:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="mesh", desc="meshes", file=sys.stderr)

        def update(rec):
            bar.update(1)
            if rec.get("status") == "failed":
                bar.set_postfix_str(f"failed: {Path(rec['mesh']).name}", refresh=False)
        return update, bar.close
    except ImportError:
        state = {"n": 0, "last": 0.0}

        def update(rec):
            state["n"] += 1
            now = time.monotonic()
            if now - state["last"] > 2 or state["n"] == total:
                state["last"] = now
                print(f"  {state['n']}/{total} meshes", file=sys.stderr, flush=True)
        return update, lambda: None


def map_meshes(paths, fn: Callable, out_dir, *, method: str = "binned", build_options: dict | None = None,
               load_options: dict | None = None, format: str = "npz", seed: int = 0, n_threads: int | None = None,
               key=None, overwrite: bool = False, client=None, progress=True) -> MapReport:
    """For each mesh file: load it, build a tree, run ``fn`` on a worker, write its arrays to one file.

    Parameters
    ----------
    paths : iterable of str or os.PathLike
        Mesh files (anything ``load_mesh`` reads), visible to every worker at these paths. Their
        file names must differ (they name the outputs).
    fn : callable ``fn(bvh, mesh, rng) -> dict[str, array_like]``
        Runs on the worker with the tree (``BVH``), the loaded ``Mesh`` and the mesh's own
        ``numpy.random.Generator`` (:func:`mesh_rng`: seeded by the file name and ``seed``).
        Returns numeric or bool arrays by name. It is pickled (cloudpickle) once per task: a
        module-level function or a :class:`SampleQuery`.
    out_dir : str or os.PathLike
        Folder of the outputs (created), visible to every worker: ``<file name>.npz`` per mesh
        (``.zarr`` for ``format="zarr"``), with the arrays and ``meta`` (file name, triangles,
        method, seed: a JSON string array in the npz, the group's attributes in zarr);
        ``report.jsonl`` (a line per mesh computed, appended by every run, with a first line per
        run) and ``map.json`` (what the job is, checked on a rerun).
    method, build_options
        The builder and its options (``bonsai_bvh.build``).
    load_options : dict, optional
        ``load_mesh``'s keywords: ``max_bytes``, ``max_triangles``, ``max_instances``,
        ``allow_outside`` (its defaults otherwise).
    format : {"npz", "zarr"}
        ``"zarr"`` needs ``zarr`` on the workers.
    seed : int
        Mixed into every mesh's generator.
    n_threads : int, optional
        Numba threads per mesh on a worker (default: the worker's, as for :func:`intersect`).
    key : JSON value, optional
        A description of ``fn`` and its parameters, kept in ``map.json``; a rerun into the same
        folder with another ``key``, method, options, format or seed raises instead of mixing
        results (a :class:`SampleQuery` gives its own).
    overwrite : bool
        Recompute every mesh (default False: skip those whose output exists).
    client : distributed.Client, optional
        Default: the current client. Required: this function submits tasks and collects them as
        they finish.
    progress : bool or callable
        True: a progress bar on stderr (tqdm, or a line every 2 s without it); a callable is
        called as ``progress(record, n_finished, n_total)``.

    Returns
    -------
    MapReport

    Notes
    -----
    Resumable: an output is written to a temporary name and renamed, so it exists only when it is
    complete, and a mesh counts as done exactly when its output exists; an interrupted run
    (Ctrl-C, a killed client) leaves complete outputs and the log of what finished, and a rerun
    computes only the rest (left-over temporary files of the meshes still to do are removed).
    A failure of one mesh (it does not load, exceeds a limit, fails to build, ``fn`` raises, the
    write fails, or the worker running it died ``distributed.scheduler.allowed-failures`` times) is
    its record; the others go on. A worker that dies while others run is replaced and its tasks
    are run again; outputs are deterministic, so a mesh computed twice is written twice with the
    same content and logged once.
    """
    from .api import method_options

    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    try:
        paths = [os.fspath(p) for p in paths]
    except TypeError:
        raise TypeError("paths must be an iterable of str or os.PathLike mesh files") from None
    if not paths:
        raise ValueError("paths is empty: no meshes to map")
    if not callable(fn):
        raise TypeError(f"fn must be callable as fn(bvh, mesh, rng), got {type(fn).__name__}")
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    if format == "zarr":
        import importlib.util

        if importlib.util.find_spec("zarr") is None:
            raise ImportError("format='zarr' needs zarr (pip install zarr) on the client and the workers")
    seed = _validate.check_int(seed, "seed", 0)
    n_threads = _threads(n_threads)
    from .bvh import _check_bool

    overwrite = _check_bool(overwrite, "overwrite")
    build_options = dict(build_options or {})
    opts = method_options(method)  # unknown method: ValueError naming the valid ones
    valid = {name for name, _, _ in opts.describe()}
    unknown = sorted(set(build_options) - valid)
    if unknown:
        raise TypeError(f"build_options has unknown options {unknown} for method {method!r}; valid: {sorted(valid)}")
    load_options = dict(load_options or {})
    unknown = sorted(set(load_options) - set(_LOAD_KEYS))
    if unknown:
        raise TypeError(f"load_options has unknown keys {unknown}; valid: {list(_LOAD_KEYS)}")
    try:
        json.dumps(key)
    except (TypeError, ValueError):
        raise TypeError(f"key must be JSON-serialisable, got {type(key).__name__}") from None
    client = _check_client(client) or _default_client()
    if client is None:
        raise ValueError("map_meshes needs a distributed client: start one (distributed.Client(...), or "
                         "bonsai_bvh.dask.local_cluster()) or pass client=")
    out_dir = Path(out_dir)
    names: dict[str, str] = {}
    for p in paths:
        nm = _out_name(p, format)
        if nm in names:
            raise ValueError(f"paths holds two meshes of the same file name, {names[nm]!r} and {p!r}: their "
                             "outputs would collide (map them into different out_dir)")
        names[nm] = p
    out_dir.mkdir(parents=True, exist_ok=True)
    if key is None and isinstance(fn, SampleQuery):
        key = fn.describe()
    manifest = {"key": key, "method": method, "build_options": build_options, "format": format, "seed": seed}
    _check_manifest(out_dir, manifest, overwrite)

    t_start = time.perf_counter()
    todo, skipped = [], []
    for nm, p in names.items():
        out = out_dir / nm
        if not overwrite and _is_done(out):
            skipped.append(p)
            continue
        for stale in out_dir.glob(f".{nm}.*.tmp"):  # an interrupted write of an earlier run
            if stale.is_dir():
                import shutil

                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)
        todo.append((p, str(out)))

    def size(p):
        try:
            return os.stat(p).st_size
        except OSError:
            return 0
    todo.sort(key=lambda po: -size(po[0]))  # largest first: fewer stragglers at the end

    report_path = out_dir / REPORT_NAME
    done, failed = [], []
    run_id = uuid.uuid4().hex[:12]
    with open(report_path, "a", encoding="utf-8") as log:
        log.write(json.dumps({"run": run_id, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "meshes": len(paths),
                              "to_do": len(todo), "skipped": len(skipped), **manifest}) + "\n")
        log.flush()
        if todo:
            from distributed import as_completed

            update, close = _progress_sink(progress, len(todo))
            futures = client.map(_map_one, [p for p, _ in todo], [o for _, o in todo], pure=False,
                                 key=[f"bonsai-map-{run_id}-{i}" for i in range(len(todo))], fn=fn, method=method,
                                 build_options=build_options, load_options=load_options, fmt=format,
                                 n_threads=n_threads, seed=seed)
            where = {f.key: po for f, po in zip(futures, todo)}
            try:
                for fut in as_completed(futures):
                    try:
                        rec = fut.result()
                    except Exception as exc:  # noqa: BLE001 - KilledWorker, fn not unpicklable on the worker...
                        p, o = where[fut.key]
                        rec = {"mesh": p, "out": o, "status": "failed", "stage": "worker",
                               "error": f"{type(exc).__name__}: {exc}"}
                    rec["run"] = run_id
                    (done if rec["status"] == "done" else failed).append(rec)
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    update(rec)
                    fut.release()
            except BaseException:
                client.cancel(futures)
                raise
            finally:
                close()
    return MapReport(done, failed, skipped, time.perf_counter() - t_start, report_path)
