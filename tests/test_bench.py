"""The benchmark machinery on a small generated scene: shared rays, every number present, hits
compared, memory measured in a child process, JSON and tables written."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import mixed_mesh

from bonsai_bvh.bench import report, suite
from bonsai_bvh.cli import main


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    v, f = mixed_mesh(seed=2)
    p = tmp_path_factory.mktemp("bench") / "mixed.obj"
    with open(p, "w") as fh:
        fh.writelines(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in v)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    return p


def test_bench_scene(scene_file):
    sc = suite.bench_scene(str(scene_file), ["binned", "bonsais"], [], [1, 2], repeats=2, trace_repeats=1,
                           size=48, memory=True, log=lambda *a: None)
    assert sc["triangles"] == len(mixed_mesh(seed=2)[1]) and sc["rays"]["primary"] == 48 * 48
    assert sc["rays"]["ao"] > 0 and sc["rays"]["diffuse"] > 0
    assert len(sc["methods"]) == 4
    for row in sc["methods"]:
        assert row["build_seconds"] > 0 and row["phases"] and row["sah"] > 0 and row["nodes"] > 0
        for name in suite.RAY_SETS:
            assert row["traces"][name]["closest_rays_per_s"] > 0 and row["traces"][name]["any_rays_per_s"] > 0
        if row is not sc["methods"][0]:  # compared with the first tracer: exact for our builders
            for name in suite.RAY_SETS:
                assert row["mismatch"][name]["hit_miss"] == 0 and row["mismatch"][name]["distance"] == 0
                assert row["occluded_mismatch"][name] == 0
        mem = row["memory"]
        assert "error" not in mem, mem
        assert mem["traced_peak_bytes"] > 0 and mem["structure_bytes"] > 0
        assert mem["peak_rss_bytes"] is None or mem["peak_rss_bytes"] >= 0
    assert [r for r in sc["methods"] if r["method"] == "bonsais"][0]["references_per_triangle"] > 1
    text = report.table(sc)
    assert "binned" in text and "bonsais" in text
    md = report.markdown(sc)
    assert md.count("\n|") >= 5


def test_compare_hits():
    t = np.array([1.0, 2.0, np.inf, 3.0], np.float32)
    f = np.array([0, 1, -1, 2], np.int32)
    same = suite.compare_hits(t, f, t, f, 10.0)
    assert same == {"hit_miss": 0.0, "distance": 0.0, "face": 0.0}
    g = np.array([0, 5, 3, 2], np.int32)
    other = suite.compare_hits(np.array([1.0, 2.0, 4.0, 3.0], np.float32), g,
                               np.array([1.0, 2.0, 4.0, 3.5], np.float32), g, 10.0)
    assert other["distance"] == 0.25  # ray 3: t differs by 0.5 > 1e-3
    mixed = suite.compare_hits(t, f, np.array([1.0, 2.0, 4.0, 3.0], np.float32), np.array([0, 7, 3, 2]), 10.0)
    assert mixed == {"hit_miss": 0.25, "distance": 0.0, "face": 0.25}


def test_bench_command(scene_file, tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["bench", str(scene_file), "--methods", "binned", "--peers", "nosuchpeer", "--threads", "1",
                 "--size", "32", "--repeats", "1", "--trace-repeats", "1", "--no-memory", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "binned" in text and "nosuchpeer skipped" in text
    data = json.loads((out / "bench.json").read_text())
    assert data["machine"]["cores"] >= 1 and data["scenes"][0]["skipped_peers"]["nosuchpeer"]
    pytest.importorskip("matplotlib")
    assert (out / "mixed_build_vs_trace.png").exists()
    assert main(["bench", str(tmp_path / "none.obj"), "--no-memory"]) == 2


def _row(name, build, rate, peer=False):
    traces = {s: {"closest_rays_per_s": rate, "any_rays_per_s": rate} for s in ("primary", "ao", "diffuse")}
    r = {"threads": 2, "build_seconds": build, "traces": traces}
    r["peer" if peer else "method"] = name
    return r


def test_summary_is_geometric_mean_against_embree():
    # two scenes: the builder takes 2x and 8x Embree's build (geomean 4), traces at 0.5x and 0.5x
    scenes = [{"triangles": 10, "peers": [_row("embree", 1.0, 4e6, True)], "methods": [_row("binned", 2.0, 2e6)]},
              {"triangles": 300_000, "peers": [_row("embree", 0.5, 8e6, True)],
               "methods": [_row("binned", 4.0, 4e6)]}]
    md = report.summary_markdown({"threads": [1, 2], "methods": ["binned"], "scenes": scenes})
    row = [ln for ln in md.splitlines() if "binned" in ln][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:] == ["4.00", "8.00", "0.50", "0.50", "0.50", "-"]  # no packet rates: "-"
    # packets at 1x and 4x the single rays: against Embree's single rays 0.5 and 2.0, geomean 1
    for sc, k in zip(scenes, (1, 4)):
        tr = sc["methods"][0]["traces"]["primary"]
        tr["closest_packet_rays_per_s"] = k * tr["closest_rays_per_s"]
    md = report.summary_markdown({"threads": [1, 2], "methods": ["binned"], "scenes": scenes})
    row = [ln for ln in md.splitlines() if "binned" in ln][0]
    assert [c.strip() for c in row.strip("|").split("|")][-1] == "1.00"


def test_work_table_relative_to_sweep():
    rows = [{"scene": "a.ply", "methods": {"sweep": {"work": [2.0, 4.0, 8.0]}, "bonsais": {"work": [1.0, 4.0, 16.0]}}}]
    md = report.work_markdown(rows, ["sweep", "bonsais"])
    assert "| a | 1.00 / 1.00 / 1.00 | 0.50 / 1.00 / 2.00 |" in md
    assert "**0.500 / 1.000 / 2.000**" in md
