"""Tree-quality pins: what every builder gives on fixed scenes, recorded in ``tests/data/quality_pins.json``.

For each scene and builder: the SAH, the references, the nodes and depth, and the mean work per ray
(node visits and triangle tests) at widths 2, 4 and 8, for closest hits of a camera's rays and of
random rays and for any hits of the random rays. All of it is deterministic (the tree does not
depend on the thread count, the rays are seeded), so a change of a kernel that makes trees worse or
traversal do more work shows up here even when every hit stays right.

``test_quality_pins.py`` compares against the file with a relative tolerance of ``TOLERANCE``.
When a change improves the trees on purpose, record the new values deliberately and say why in the
commit message::

    python tests/quality.py --update                       # every scene and builder
    python tests/quality.py --update --methods bonsais     # one builder
    python tests/quality.py --show                         # print the differences only
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PINS = HERE / "data" / "quality_pins.json"
TOLERANCE = 1e-3
"""Relative tolerance of every pinned value (the values are deterministic: it only absorbs
differences of float rounding between machines)."""
WIDTHS = (2, 4, 8)
EXTRA = {"bonsai/sweep_mini_trees": ("bonsai", {"mini_trees": "sweep"})}
"""Pinned configurations beyond every method's defaults, ``name -> (method, options)``: code paths
that no default takes any more (Bonsai's mini trees by the paper's sweep)."""


def configurations() -> dict:
    """Every pinned configuration, ``name -> (method, options)``: each method with its defaults,
    then :data:`EXTRA`."""
    import bonsai_bvh

    return {**{m: (m, {}) for m in bonsai_bvh.methods()}, **EXTRA}


def _generated():
    sys.path.insert(0, str(HERE))
    from conftest import grid_mesh, mixed_mesh, triangle_soup

    return {"soup": lambda: triangle_soup(4000, seed=31, spread=20),
            "grid": lambda: grid_mesh(48, 48, z_amp=0.4, seed=5),
            "mixed": lambda: mixed_mesh(seed=2)}


def _real():
    shared = HERE.parents[1] / "shared" / "scenes"
    return {"bathroom_corner": HERE / "data" / "bathroom_corner.ply.gz",
            "sibenik": shared / "sibenik.ply.gz",
            "sponza_dabrovic": shared / "sponza_dabrovic.obj.gz"}


def scene_names() -> list[str]:
    return list(_generated()) + list(_real())


def load_scene(name: str):
    """``(vertices, faces)`` of a pinned scene, or None when its file is absent."""
    import bonsai_bvh

    gen = _generated()
    if name in gen:
        return gen[name]()
    path = _real()[name]
    if not path.exists():
        return None
    mesh = bonsai_bvh.load_mesh(path)
    return mesh.vertices, mesh.faces


def ray_sets(v):
    """The scene's rays: a 48 x 48 camera framing it, and 2000 random rays in its box."""
    from bonsai_bvh.rays import frame_scene, random_rays

    lo, hi = v.min(0), v.max(0)
    cam = frame_scene(lo, hi, 48, 48)
    co, cd = cam.rays()
    ro, rd = random_rays(lo, hi, 2000, np.random.default_rng(17))
    return (co, cd), (ro, rd)


def measure(v, f, method: str) -> dict:
    """The pinned values of one configuration (a method, or a name of :data:`EXTRA`) on one mesh."""
    import bonsai_bvh

    name, opts = configurations().get(method, (method, {}))
    bvh = bonsai_bvh.build(v, f, method=name, **opts)
    (co, cd), (ro, rd) = ray_sets(v)
    out = {"sah": bvh.sah(), "references": bvh.n_references, "nodes": bvh.n_nodes, "depth": bvh.depth}
    for w in WIDTHS:
        cam = bvh.traversal_stats(co, cd, width=w)
        rnd = bvh.traversal_stats(ro, rd, width=w)
        anyh = bvh.traversal_stats(ro, rd, width=w, any_hit=True)
        out[f"w{w}"] = {"camera_visits": cam["mean_node_visits"], "camera_tests": cam["mean_triangle_tests"],
                        "random_visits": rnd["mean_node_visits"], "random_tests": rnd["mean_triangle_tests"],
                        "any_visits": anyh["mean_node_visits"], "any_tests": anyh["mean_triangle_tests"]}
    return out


def flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, x in d.items():
        if isinstance(x, dict):
            out.update(flat(x, f"{prefix}{k}."))
        else:
            out[prefix + k] = x
    return out


def differences(got: dict, pinned: dict, tol: float = TOLERANCE) -> list[str]:
    """Human-readable list of the values that moved by more than ``tol`` (relative)."""
    g, p = flat(got), flat(pinned)
    diffs = []
    for key in sorted(set(g) | set(p)):
        if key not in g or key not in p:
            diffs.append(f"{key}: {p.get(key)} pinned, {g.get(key)} now")
            continue
        a, b = float(g[key]), float(p[key])
        if abs(a - b) > tol * max(abs(b), 1e-12):
            diffs.append(f"{key}: {b:.6g} pinned, {a:.6g} now ({(a / b - 1) * 100 if b else float('inf'):+.2f} %)")
    return diffs


def read_pins() -> dict:
    return json.loads(PINS.read_text()) if PINS.exists() else {}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--update", action="store_true", help="write the measured values into the pins file")
    ap.add_argument("--show", action="store_true", help="print what differs from the pins")
    ap.add_argument("--methods", default=",".join(configurations()), help="methods or EXTRA names")
    ap.add_argument("--scenes", default=",".join(scene_names()))
    args = ap.parse_args(argv)
    pins = read_pins()
    for name in args.scenes.split(","):
        mesh = load_scene(name)
        if mesh is None:
            print(f"{name}: absent, skipped")
            continue
        for m in args.methods.split(","):
            got = measure(*mesh, m)
            old = pins.get(name, {}).get(m)
            diffs = differences(got, old) if old else ["(not pinned yet)"]
            print(f"{name} / {m}: " + ("unchanged" if not diffs else "; ".join(diffs[:6])
                                       + (f" ... ({len(diffs)} values)" if len(diffs) > 6 else "")))
            if args.update:
                pins.setdefault(name, {})[m] = got
    if args.update:
        PINS.write_text(json.dumps(pins, indent=1, sort_keys=True) + "\n")
        print(f"wrote {PINS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
