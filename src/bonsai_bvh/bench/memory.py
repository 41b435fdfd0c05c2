"""Peak memory of one build, measured in a child process (``python -m bonsai_bvh.bench.memory``).

The child loads the scene, compiles (or loads) the kernels with a one-triangle build, resets the
kernel's peak-RSS counter (``/proc/self/clear_refs``, value 5, Linux), runs the build once under
``tracemalloc``, and prints one JSON line:

* ``peak_rss_bytes``: the build's peak resident set above the resident set just before it
  (VmHWM after - VmRSS before), which counts everything: numpy arrays, arrays allocated inside
  Numba kernels, allocator slack;
* ``traced_peak_bytes``: the peak of what Python's allocators saw during the build (numpy arrays
  created in the Python drivers; not those allocated inside kernels);
* ``structure_bytes``: the finished tree (``BVH.nbytes``), and the builder's own report.

The same is available for a peer (``--peer embree``): its build inside the child.
"""

from __future__ import annotations

import argparse
import json
import sys
import tracemalloc
from pathlib import Path


def _status(key: str) -> int:
    """A ``/proc/self/status`` field in bytes (0 where there is no procfs)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def measure(scene: str, method: str | None, threads: int, peer: str | None = None, options: dict | None = None) -> dict:
    import numpy as np

    import bonsai_bvh

    mesh = bonsai_bvh.load_mesh(scene) if scene != "demo" else bonsai_bvh.scenes.demo()
    tiny_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    tiny_f = np.array([[0, 1, 2]], np.int32)
    if peer is None:
        bonsai_bvh.build(tiny_v, tiny_f, method=method, n_threads=threads, **(options or {}))
    else:
        from .peers import PEERS

        p = PEERS[peer]()
        p.build(tiny_v, tiny_f)
    reset = _reset_peak()
    before = _status("VmRSS")
    tracemalloc.start()
    if peer is None:
        bvh = bonsai_bvh.build(mesh, method=method, n_threads=threads, **(options or {}))
    else:
        p = PEERS[peer]()
        p.build(mesh.vertices, mesh.faces)
        bvh = None
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    peak = _status("VmHWM")
    out = {"scene": Path(scene).name, "method": method, "peer": peer, "threads": threads,
           "peak_rss_bytes": max(0, peak - before) if reset else None, "traced_peak_bytes": int(traced),
           "rss_before_bytes": before}
    if bvh is not None:
        out["structure_bytes"] = bvh.nbytes
        out["builder"] = {k: v for k, v in bvh.build_stats.items() if "bytes" in k or k == "reference_capacity"}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--method")
    ap.add_argument("--peer")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--options", default="{}", help="builder options as JSON")
    a = ap.parse_args(argv)
    print(json.dumps(measure(a.scene, a.method, a.threads, a.peer, json.loads(a.options))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
