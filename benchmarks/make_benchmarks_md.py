"""Write BENCHMARKS.md from a ``bonsai-bvh bench`` run: the tables of every scene, the machine, the
command, and for each claim of the paper whether these numbers confirm it.

    python benchmarks/make_benchmarks_md.py bench-out/bench.json [--work work.json] [--notes notes.md] [--appendix queries.md] > BENCHMARKS.md

The table of trace work per ray comes from the run itself, or with ``--work`` from the JSON of
``benchmarks/bench_work.py --json``;
``--notes`` inserts a hand-written Markdown file (the discussion of the numbers) after the summary.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bonsai_bvh.bench.report import markdown, summary_markdown, work_markdown, work_rows

CLAIMS = "seed-slides.txt, slides 22-24 and 29"


def _rows(sc, threads):
    return {r["method"]: r for r in sc["methods"] if r["threads"] == threads}


def _rate(r, ray_set="primary", kind="closest"):
    return r["traces"][ray_set][f"{kind}_rays_per_s"]


def claims(data) -> list[str]:
    t = max(data["threads"])
    out = []
    scenes = data["scenes"]
    # 1. BonsaiS among the two best tracers
    for ray_set in ("primary", "diffuse"):
        top2 = 0
        total = 0
        detail = []
        for sc in scenes:
            rows = _rows(sc, t)
            if "bonsais" not in rows:
                continue
            total += 1
            ranking = sorted(rows, key=lambda m: -_rate(rows[m], ray_set))
            if ranking.index("bonsais") < 2:
                top2 += 1
            detail.append(f"{sc['scene'].split('.')[0]} #{ranking.index('bonsais') + 1}")
        if total:
            out.append(f"- **BonsaiS is one of the two best tracers** ({ray_set} rays, closest hit, among our "
                       f"{len(rows)} builders, {t} threads): top two on **{top2} of {total}** scenes "
                       f"(the paper: 10 of 12). Rank per scene: {', '.join(detail)}.")
    # 2. fewer split triangles than the splitting builders
    lines = []
    fewer = 0
    n = 0
    for sc in scenes:
        rows = _rows(sc, t)
        if not {"bonsais", "sbvh", "binned_pre"} <= set(rows):
            continue
        n += 1
        b, s, p = (rows[m]["references_per_triangle"] - 1 for m in ("bonsais", "sbvh", "binned_pre"))
        fewer += b < s and b < p
        lines.append(f"{sc['scene'].split('.')[0]} {100 * b:.1f} % / {100 * s:.1f} % / {100 * p:.1f} %")
    if n:
        out.append(f"- **Fewer split triangles** (extra references of bonsais / sbvh / binned_pre): fewer than both "
                   f"on **{fewer} of {n}** scenes: " + "; ".join(lines) + ".")
    # 3. lower SAH
    lower = 0
    n = 0
    lines = []
    for sc in scenes:
        rows = _rows(sc, t)
        if "bonsais" not in rows:
            continue
        n += 1
        best_other = min((rows[m]["sah"], m) for m in rows if m != "bonsais")
        lower += rows["bonsais"]["sah"] <= best_other[0]
        lines.append(f"{sc['scene'].split('.')[0]} {rows['bonsais']['sah']:.1f} vs {best_other[0]:.1f} ({best_other[1]})")
    if n:
        out.append(f"- **Lower SAH**: BonsaiS has the lowest SAH of all our builders on **{lower} of {n}** scenes: "
                   + "; ".join(lines) + ".")
    lower = 0
    lines = []
    others = ("sweep", "binned", "bonsai", "binned_pre")
    for sc in scenes:
        rows = _rows(sc, t)
        if "bonsais" not in rows or not set(others) <= set(rows):
            continue
        best = min((rows[m]["sah"], m) for m in others)
        lower += rows["bonsais"]["sah"] < best[0]
        lines.append(f"{sc['scene'].split('.')[0]} {100 * (rows['bonsais']['sah'] / best[0] - 1):+.1f} %")
    if lines:
        out.append(f"- **Lower SAH than the builders without spatial splits and than pre-splitting** "
                   f"(sweep, binned, bonsai, binned_pre; the slides' comparison): lower on **{lower} of {len(lines)}** "
                   f"scenes; BonsaiS against the best of them: " + ", ".join(lines) + ".")
    # BonsaiS against Bonsai and SweepSAH (the paper: it traces faster on scenes with mixed sizes)
    for ray_set in ("primary", "diffuse"):
        lines = []
        wins = 0
        for sc in scenes:
            rows = _rows(sc, t)
            if not {"bonsais", "bonsai", "sweep"} <= set(rows):
                continue
            r = _rate(rows["bonsais"], ray_set)
            ref = max(_rate(rows["bonsai"], ray_set), _rate(rows["sweep"], ray_set))
            wins += r > ref
            lines.append(f"{sc['scene'].split('.')[0]} x{r / ref:.2f}")
        if lines:
            out.append(f"- **BonsaiS traces faster than Bonsai and SweepSAH** ({ray_set} rays, closest hit, against the "
                       f"faster of the two): on **{wins} of {len(lines)}** scenes: " + ", ".join(lines) + ".")
    # 4. builds faster than pre-splitting
    faster = 0
    n = 0
    lines = []
    for sc in scenes:
        rows = _rows(sc, t)
        if not {"bonsais", "binned_pre"} <= set(rows):
            continue
        n += 1
        ratio = rows["binned_pre"]["build_seconds"] / rows["bonsais"]["build_seconds"]
        faster += ratio > 1
        lines.append(f"{sc['scene'].split('.')[0]} x{ratio:.2f}")
    if n:
        out.append(f"- **Builds faster than pre-splitting** (binned_pre build time / bonsais build time): faster on "
                   f"**{faster} of {n}** scenes: " + ", ".join(lines) + ".")
    # 5. memory against SBVH-style splitting
    ratios = []
    lines = []
    for sc in scenes:
        rows = _rows(sc, t)
        if not {"bonsais", "sbvh"} <= set(rows):
            continue
        mb = (rows["bonsais"].get("memory") or {}).get("peak_rss_bytes")
        ms = (rows["sbvh"].get("memory") or {}).get("peak_rss_bytes")
        if mb and ms:
            ratios.append(ms / mb)
            lines.append(f"{sc['scene'].split('.')[0]} {ms / 2**20:.0f} / {mb / 2**20:.0f} MiB")
    if ratios:
        out.append(f"- **Memory against SBVH-style splitting** (peak resident memory of the build, sbvh / bonsais): "
                   f"x{np.median(ratios):.1f} median, x{min(ratios):.1f} to x{max(ratios):.1f} (the paper: x34 on "
                   f"Arabic City with Embree's BinnedS). " + "; ".join(lines) + ".")
    return out


def work_claims(rows) -> list[str]:
    """The tracing claims again, judged by trace work per ray (deterministic) instead of rays/s."""
    out = []
    for i, ray_set in enumerate(("primary", "AO", "diffuse")):
        top2 = wins = 0
        rank, vs = [], []
        for r in rows:
            w = {m: v["work"][i] for m, v in r["methods"].items()}
            if not {"bonsais", "bonsai", "sweep"} <= set(w):
                continue
            order = sorted(w, key=lambda m: w[m])
            top2 += order.index("bonsais") < 2
            rank.append(f"{r['scene'].split('.')[0]} #{order.index('bonsais') + 1}")
            ref = min(w["bonsai"], w["sweep"])
            wins += w["bonsais"] < ref
            vs.append(f"{r['scene'].split('.')[0]} x{w['bonsais'] / ref:.2f}")
        if rank:
            out.append(f"- **By trace work** ({ray_set} rays, node visits + triangle tests per ray): BonsaiS is among "
                       f"the two lowest of our builders on **{top2} of {len(rank)}** scenes ({', '.join(rank)}) and "
                       f"below both Bonsai and SweepSAH on **{wins} of {len(vs)}** ({', '.join(vs)}).")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("bench_json")
    ap.add_argument("--work", help="JSON written by benchmarks/bench_work.py --json")
    ap.add_argument("--notes", help="a Markdown file inserted after the summary")
    ap.add_argument("--appendix", action="append", default=[],
                    help="a Markdown file printed at the end (repeatable), e.g. benchmarks/queries.md")
    a = ap.parse_args(argv)
    data = json.loads(Path(a.bench_json).read_text())
    m = data["machine"]
    print("# Benchmarks\n")
    print("Every builder of bonsai-bvh and the peers a Python user would pick instead, on the scenes in "
          "`../shared/scenes`, measured in one run on one machine. Generated by "
          "`benchmarks/make_benchmarks_md.py` from the JSON of that run.\n")
    isa = f" ({m['cpu_llvm']}, {m['vector_isa']})" if m.get("cpu_llvm") else ""
    print(f"- Machine: {m['cpu']}{isa}, {m['cores']} cores, {m.get('memory_bytes', 0) / 2**30:.0f} GiB; Python {m['python']}, "
          f"numpy {m['numpy']}, numba {m['numba']}; {m['platform']}.")
    print(f"- Command of this run: `bonsai-bvh {' '.join(data['argv'][1:])}`. To reproduce the whole page: "
          "that command with `--out bench-out`, then `python benchmarks/make_benchmarks_md.py "
          "bench-out/bench.json --notes benchmarks/notes.md --appendix benchmarks/queries.md > BENCHMARKS.md`. This run's JSON is "
          "`benchmarks/results/bench.json`, its plots are in `benchmarks/plots/`.")
    descr = {}
    for sc in data["scenes"]:
        for p in sc["peers"]:
            descr.setdefault(p["peer"], p.get("description", p["peer"]))
    print("- Peers: " + "; ".join(f"`{k}`: {v}" for k, v in descr.items()) + ".")
    print(f"- Settings: {json.dumps(data['settings'])}; threads {data['threads']}.")
    print("- Columns: build time (median of the builds after a warm-up; peers: their build proper), SAH (C_t = C_i = 1), "
          "references per triangle, peak resident memory of one build above the process before it (child process), "
          "then Mrays/s for primary rays (closest / any hit), AO rays (any hit, bounded) and diffuse bounce rays "
          "(closest hit); mismatch: the worst fraction of rays, over the ray sets, whose hit differs from the "
          "reference tracer's (the first row) by a hit/miss or by a distance over 1e-4 of the scene diagonal.\n")
    print(f"## Summary\n\nGeometric means over the {len(data['scenes'])} scenes, each builder and peer against Embree 4 at "
          f"medium quality through embreex measured in the same run, at {max(data['threads'])} threads (our builders on "
          "Numba threads, embreex's build on its own TBB threads and its tracing on Python threads). A ratio below 1 "
          "is a shorter build, above 1 more rays per second.\n")
    if any(r.get("paired") for sc in data["scenes"] for r in sc["methods"]):
        print("Each ratio is taken against Embree's build and traces timed alternately with that builder's own, "
              "one round of each at a time (`\"paired\"` in the JSON), so that the machine's load, which changes "
              "within a run on this shared machine, falls on both sides; the per-scene tables below give each "
              "tracer's own measurement.\n")
    print(summary_markdown(data))
    print()
    if a.notes:
        print(Path(a.notes).read_text().rstrip() + "\n")
    rows = json.loads(Path(a.work).read_text()) if a.work else work_rows(data)
    methods = list(rows[0]["methods"])
    base = "sweep" if "sweep" in methods else methods[0]  # a run without the sweep: its first builder
    print("## Trace work per ray\n")
    print("Node visits plus triangle tests per ray (the traversal's statistics mode, deterministic, so it "
          f"compares the trees where timings on a shared machine are noisy), relative to `{base}`: primary "
          "(closest hit) / AO (any hit) / diffuse (closest hit) rays" + (
              f", from `{Path(a.work).name}` (`python benchmarks/bench_work.py --json work.json`)" if a.work
              else ", on the rays of this run") + ".\n")
    print(work_markdown(rows, methods, base=base))
    print()
    print("## The paper's claims against these numbers\n")
    print("\n".join(claims(data)))
    print("\n".join(work_claims(rows)))
    print("\n## Tables\n")
    for sc in data["scenes"]:
        print(markdown(sc))
        print()
    if data.get("plots"):
        print("## Plots\n")
        for p in data["plots"]:
            print(f"![{Path(p).stem}](benchmarks/plots/{Path(p).name})")
    for extra in a.appendix:
        print("\n" + Path(extra).read_text().rstrip())


if __name__ == "__main__":
    main()
