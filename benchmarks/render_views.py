"""A contact sheet of the cameras of a ``bonsai-bvh bench`` run: every scene rendered (shaded) from
the eye the run traced its primary rays from, so that a reader sees what was measured.

    python benchmarks/render_views.py bench-out/bench.json benchmarks/plots/views.png [--size 192]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import bonsai_bvh
from bonsai_bvh.rays import Camera
from bonsai_bvh.render import render, write_png


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("bench_json")
    ap.add_argument("out_png")
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--columns", type=int, default=5)
    a = ap.parse_args(argv)
    data = json.loads(Path(a.bench_json).read_text())
    tiles = []
    for sc in data["scenes"]:
        v = sc["view"]
        mesh = bonsai_bvh.load_mesh(sc["path"])
        cam = Camera(tuple(v["eye"]), tuple(v["target"]), (0.0, 1.0, 0.0), v["fov"], a.size, a.size)
        tiles.append(render(bonsai_bvh.build(mesh), cam, mode="shaded"))
        print(sc["scene"], v["kind"], flush=True)
    rows = -(-len(tiles) // a.columns)
    sheet = np.full((rows * a.size, a.columns * a.size, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, a.columns)
        sheet[r * a.size:(r + 1) * a.size, c * a.size:(c + 1) * a.size] = t[..., :3]
    print("wrote", write_png(a.out_png, sheet))


if __name__ == "__main__":
    main()
