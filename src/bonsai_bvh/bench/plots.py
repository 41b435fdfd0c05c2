"""Plots of a benchmark run (matplotlib, optional): per scene, build time against trace time of
every method and peer, and build time against thread count of every method."""

from __future__ import annotations

import re
from pathlib import Path


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name.split(".")[0])


def plot_all(results: dict, out_dir) -> list[Path]:
    """Write the PNGs into ``out_dir``; returns their paths ([] without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    out_dir = Path(out_dir)
    files = []
    for sc in results["scenes"]:
        slug = _slug(sc["scene"])
        t_max = max(results["threads"])
        # build time against trace time (primary rays, closest hit, most threads)
        fig, ax = plt.subplots(figsize=(7, 5))
        rows = [(r["method"], r) for r in sc["methods"] if r["threads"] == t_max]
        rows += [(p["peer"], p) for p in sc["peers"] if p["threads"] == t_max]
        for name, r in rows:
            n_rays = sc["rays"]["primary"]
            trace_ms = n_rays / r["traces"]["primary"]["closest_rays_per_s"] * 1e3
            build_ms = r["build_seconds"] * 1e3
            is_peer = "peer" in r
            ax.scatter([build_ms], [trace_ms], marker="s" if is_peer else "o", s=60)
            ax.annotate(name, (build_ms, trace_ms), textcoords="offset points", xytext=(5, 4), fontsize=9)
        ax.set_xscale("log")
        ax.set_xlabel("build time (ms, log)")
        ax.set_ylabel(f"trace time of {sc['rays']['primary']:,} primary rays (ms)")
        ax.set_title(f"{sc['scene']} ({sc['triangles']:,} triangles), {t_max} threads")
        ax.grid(True, alpha=0.3)
        p = out_dir / f"{slug}_build_vs_trace.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
        # build time against thread count
        if len(results["threads"]) > 1:
            fig, ax = plt.subplots(figsize=(7, 5))
            for m in dict.fromkeys(r["method"] for r in sc["methods"]):
                pts = sorted((r["threads"], r["build_seconds"] * 1e3) for r in sc["methods"] if r["method"] == m)
                ax.plot([a for a, _ in pts], [b for _, b in pts], marker="o", label=m)
            for name in dict.fromkeys(p["peer"] for p in sc["peers"]):
                b = [p["build_seconds"] * 1e3 for p in sc["peers"] if p["peer"] == name][0]
                ax.axhline(b, linestyle="--", linewidth=1, label=f"{name} (its own threads)")
            ax.set_xlabel("threads")
            ax.set_ylabel("build time (ms)")
            ax.set_xticks(sorted(results["threads"]))
            ax.set_title(f"{sc['scene']}: build time against thread count")
            ax.legend(fontsize=8)
            ax.grid(True, alpha=0.3)
            p = out_dir / f"{slug}_threads.png"
            fig.tight_layout()
            fig.savefig(p, dpi=110)
            plt.close(fig)
            files.append(p)
    return files
