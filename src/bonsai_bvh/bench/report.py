"""Tables of a benchmark run: plain text for the terminal, Markdown for BENCHMARKS.md."""

from __future__ import annotations

import math

RAY_COLUMNS = (("primary", "closest"), ("primary", "any"), ("ao", "any"), ("diffuse", "closest"))


def _rows(sc: dict):
    """(name, threads, row, is_peer) for every method and peer of a scene."""
    for p in sc["peers"]:
        yield p["peer"], p["threads"], p, True
    for r in sc["methods"]:
        yield r["method"], r["threads"], r, False


def _rate(row, ray_set, kind):
    return row["traces"][ray_set][f"{kind}_rays_per_s"] / 1e6


def _mem(row):
    m = row.get("memory") or {}
    v = m.get("peak_rss_bytes")
    return f"{v / 2**20:.0f}" if v is not None else "-"


def _mismatch(row):
    mm = row.get("mismatch")
    if not mm:
        return "ref"
    worst = max(v["hit_miss"] + v["distance"] for v in mm.values())
    return f"{worst:.1e}"


def table(sc: dict) -> str:
    """A plain-text table of one scene."""
    head = (f"{'':>10} {'thr':>3} {'build ms':>9} {'SAH':>8} {'refs/tri':>8} {'mem MiB':>7} "
            + " ".join(f"{a[:4]}/{k[:3]:>4}" for a, k in RAY_COLUMNS) + f" {'mismatch':>8}")
    lines = [f"{sc['scene']}: {sc['triangles']:,} triangles (Mrays/s per ray set and query)", head]
    for name, t, r, peer in _rows(sc):
        sah = "" if peer else f"{r['sah']:8.2f}"
        rpt = "" if peer else f"{r['references_per_triangle']:8.3f}"
        mem = (sc.get("peer_memory", {}).get(name) or {}).get("peak_rss_bytes") if peer else None
        mem_s = (f"{mem / 2**20:.0f}" if mem is not None else "-") if peer else _mem(r)
        lines.append(f"{name:>10} {t:>3} {r['build_seconds'] * 1e3:9.1f} {sah:>8} {rpt:>8} {mem_s:>7} "
                     + " ".join(f"{_rate(r, a, k):9.2f}" for a, k in RAY_COLUMNS) + f" {_mismatch(r):>8}")
    for name, why in sc.get("skipped_peers", {}).items():
        lines.append(f"  (peer {name} skipped: {why})")
    return "\n".join(lines)


def markdown(sc: dict) -> str:
    """A Markdown table of one scene (for BENCHMARKS.md)."""
    cols = ["builder", "threads", "build ms", "+ to trace ms", "SAH", "refs/tri", "nodes", "peak MiB"] + [
        f"{a} {k}" for a, k in RAY_COLUMNS] + ["mismatch"]
    out = [f"#### {sc['scene']} ({sc['triangles']:,} triangles)", "",
           "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, t, r, peer in _rows(sc):
        mem = (sc.get("peer_memory", {}).get(name) or {}).get("peak_rss_bytes") if peer else (
            (r.get("memory") or {}).get("peak_rss_bytes"))
        prep = r.get("prepare_seconds")
        cells = [f"**{name}**" if not peer else name, str(t), f"{r['build_seconds'] * 1e3:.1f}",
                 "" if peer or prep is None else f"{prep * 1e3:.1f}",
                 "" if peer else f"{r['sah']:.2f}", "" if peer else f"{r['references_per_triangle']:.3f}",
                 "" if peer else f"{r['nodes']:,}", f"{mem / 2**20:.0f}" if mem is not None else ""]
        cells += [f"{_rate(r, a, k):.2f}" for a, k in RAY_COLUMNS] + [_mismatch(r)]
        out.append("| " + " | ".join(cells) + " |")
    skipped = sc.get("skipped_peers", {})
    if skipped:
        out.append("")
        out += [f"Peer `{n}` skipped: {w}" for n, w in skipped.items()]
    return "\n".join(out)


def _geomean(xs) -> float:
    return math.exp(sum(math.log(x) for x in xs) / len(xs)) if xs else float("nan")


SUMMARY_COLUMNS = (("primary", "closest"), ("diffuse", "closest"), ("ao", "any"))


def _pace(row: dict, reference: str):
    """The reference peer's build time and rates timed alternately with ``row`` (``bench/suite.py``,
    ``"paired"``: ``build_seconds`` and ``traces`` as in a peer row, its ``primary``
    ``closest_packet`` rate that of its single rays timed beside our packets); None for a row
    without them (older runs, peers) or paired with another peer."""
    p = row.get("paired")
    return p if p and p.get("peer") == reference else None


def summary_markdown(data: dict, reference: str = "embree", big: int = 200_000) -> str:
    """Geometric means over the scenes of a run, each method and peer against ``reference`` measured in
    the same run at the largest thread count: build time ratio (all scenes and scenes over ``big``
    triangles), ray-throughput ratios for :data:`SUMMARY_COLUMNS`, and primary rays traced in packets
    (``packets=True``) against the reference's single rays ("-" for a row without them). A method's
    row is compared with the reference's timings taken alternately with its own (``"paired"``)
    where the run has them, else with the reference's own row."""
    t = max(data["threads"])
    acc: dict[str, dict[str, list]] = {}
    for sc in data["scenes"]:
        rows = {name: r for name, th, r, _ in _rows(sc) if th == t}
        ref = rows.get(reference)
        if ref is None:
            continue
        for name, r in rows.items():
            if name == reference:
                continue
            a = acc.setdefault(name, {"build": [], "big": [], "packets": [],
                                      **{f"{s}/{k}": [] for s, k in SUMMARY_COLUMNS}})
            paired = _pace(r, reference)
            pace = paired or ref
            # ours: the build plus the traceable structure, as Embree's commit includes it
            ratio = r.get("ready_seconds", r["build_seconds"]) / pace["build_seconds"]
            a["build"].append(ratio)
            if sc["triangles"] > big:
                a["big"].append(ratio)
            for s, k in SUMMARY_COLUMNS:
                a[f"{s}/{k}"].append(_rate(r, s, k) / _rate(pace, s, k))
            if "closest_packet_rays_per_s" in r["traces"]["primary"]:  # ours with packets, against single rays
                a["packets"].append(_rate(r, "primary", "closest_packet")
                                    / _rate(pace, "primary", "closest_packet" if paired else "closest"))
    head = ["builder", f"build + structure / {reference}", f"build + structure / {reference} (> {big // 1000}K triangles)"] + [
        f"{s} {k} rays/s / {reference}" for s, k in SUMMARY_COLUMNS] + [f"primary closest, packets / {reference}"]
    out = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    names = [m for m in data.get("methods", []) if m in acc] + [p for p in acc if p not in data.get("methods", [])]
    for name in names:
        a = acc[name]
        cells = [name if name not in data.get("methods", []) else f"**{name}**"]
        cells += [f"{_geomean(a[c]):.2f}" for c in ("build", "big")]
        cells += [f"{_geomean(a[f'{s}/{k}']):.2f}" for s, k in SUMMARY_COLUMNS]
        cells.append(f"{_geomean(a['packets']):.2f}" if len(a["packets"]) == len(a["build"]) else "-")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def work_markdown(rows: list, methods, base: str = "sweep") -> str:
    """A Markdown table of trace work per ray (node visits + triangle tests, from
    ``benchmarks/bench_work.py``) relative to ``base``: primary / AO / diffuse per scene, and the
    geometric mean."""
    lines = ["| scene | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    ratios: dict[str, list] = {m: [] for m in methods}
    for r in rows:
        b = r["methods"][base]["work"]
        cells = []
        for m in methods:
            x = [v / w for v, w in zip(r["methods"][m]["work"], b)]
            ratios[m].append(x)
            cells.append(" / ".join(f"{v:.2f}" for v in x))
        lines.append(f"| {r['scene'].split('.')[0]} | " + " | ".join(cells) + " |")
    geo = [" / ".join(f"{_geomean([x[i] for x in ratios[m]]):.3f}" for i in range(3)) for m in methods]
    lines.append("| **geometric mean** | " + " | ".join(f"**{g}**" for g in geo) + " |")
    return "\n".join(lines)


WORK_SETS = (("primary", "closest"), ("ao", "any"), ("diffuse", "closest"))


def work_rows(data: dict) -> list:
    """The rows :func:`work_markdown` takes, from a ``bonsai-bvh bench`` run: per scene and method,
    node visits + triangle tests per ray for :data:`WORK_SETS` (the same for every thread count)."""
    rows = []
    for sc in data["scenes"]:
        methods = {}
        for r in sc["methods"]:
            if r["method"] in methods:
                continue
            tr = r["traces"]
            methods[r["method"]] = {"work": [tr[s][f"{k}_node_visits"] + tr[s][f"{k}_triangle_tests"]
                                             for s, k in WORK_SETS]}
        rows.append({"scene": sc["scene"], "methods": methods})
    return rows
