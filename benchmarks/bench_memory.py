"""Memory of one build, measured one way for every builder and for the peers: peak resident set,
and (``bench/memory.py --count-allocations``) the bytes allocated over the build (the paper's
Valgrind measure) and the most bytes held at once, each in a fresh child process.

    python benchmarks/bench_memory.py [SCENE] [--threads 2] [--json out.json]

SCENE defaults to ``../shared/scenes/composite_sponza_dragons.json``. Rows: every registered
builder at its defaults, ``sbvh`` with ``variant="binneds"`` (Embree 2.7's BinnedS, the paper's
baseline), and the Mitsuba peer (Embree at high quality, spatial splits) when it is installed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import bonsai_bvh

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def child(scene, threads, method=None, options=None, peer=None):
    cmd = [sys.executable, "-m", "bonsai_bvh.bench.memory", str(scene), "--threads", str(threads),
           "--count-allocations"]
    cmd += ["--peer", peer] if peer else ["--method", method, "--options", json.dumps(options or {})]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?", default=str(SCENES / "composite_sponza_dragons.json"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json")
    ap.add_argument("--methods", default=",".join(bonsai_bvh.methods()) + ",sbvh:binneds")
    ap.add_argument("--peers", default="mitsuba")
    a = ap.parse_args(argv)
    rows = []
    for m in a.methods.split(","):
        method, _, variant = m.partition(":")
        opts = {"variant": variant} if variant else {}
        rows.append({"name": m, **child(a.scene, a.threads, method, opts)})
        print(json.dumps(rows[-1]), flush=True)
    for p in filter(None, a.peers.split(",")):
        from bonsai_bvh.bench.peers import PEERS

        ok, why = PEERS[p].available()
        rows.append({"name": p, **(child(a.scene, a.threads, peer=p) if ok else {"error": why})})
        print(json.dumps(rows[-1]), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    mib = 2 ** 20
    print(f"{'build':>14} {'allocated MiB':>14} {'peak held MiB':>14} {'peak RSS MiB':>13} {'tree MiB':>9}")
    for r in rows:
        if "error" in r:
            print(f"{r['name']:>14} error: {r['error']}")
            continue
        print(f"{r['name']:>14} {r['heap_allocated_bytes'] / mib:14.1f} {r['heap_peak_bytes'] / mib:14.1f} "
              f"{(r['peak_rss_bytes'] or 0) / mib:13.1f} {r.get('structure_bytes', 0) / mib:9.1f}")


if __name__ == "__main__":
    main()
