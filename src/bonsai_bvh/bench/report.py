"""Tables of a benchmark run: plain text for the terminal, Markdown for BENCHMARKS.md."""

from __future__ import annotations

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
    cols = ["builder", "threads", "build ms", "SAH", "refs/tri", "nodes", "peak MiB"] + [
        f"{a} {k}" for a, k in RAY_COLUMNS] + ["mismatch"]
    out = [f"#### {sc['scene']} ({sc['triangles']:,} triangles)", "",
           "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, t, r, peer in _rows(sc):
        mem = (sc.get("peer_memory", {}).get(name) or {}).get("peak_rss_bytes") if peer else (
            (r.get("memory") or {}).get("peak_rss_bytes"))
        cells = [f"**{name}**" if not peer else name, str(t), f"{r['build_seconds'] * 1e3:.1f}",
                 "" if peer else f"{r['sah']:.2f}", "" if peer else f"{r['references_per_triangle']:.3f}",
                 "" if peer else f"{r['nodes']:,}", f"{mem / 2**20:.0f}" if mem is not None else ""]
        cells += [f"{_rate(r, a, k):.2f}" for a, k in RAY_COLUMNS] + [_mismatch(r)]
        out.append("| " + " | ".join(cells) + " |")
    skipped = sc.get("skipped_peers", {})
    if skipped:
        out.append("")
        out += [f"Peer `{n}` skipped: {w}" for n, w in skipped.items()]
    return "\n".join(out)
