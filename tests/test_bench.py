"""The benchmark machinery on a small generated scene: shared rays, every number present, hits
compared, memory measured in a child process, JSON and tables written."""

from __future__ import annotations

import json
import platform

import numpy as np
import pytest
from conftest import mixed_mesh

from bonsai_bvh.bench import peers, report, suite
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
    if platform.machine() in ("x86_64", "AMD64"):  # which vector code the kernels were compiled to
        assert data["machine"]["vector_isa"] in ("avx512", "avx2", "sse") and data["machine"]["cpu_llvm"]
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


class _CountingPeer(peers.Peer):
    """A peer that misses every ray and records its calls, to check the paired timings."""

    name = "counting"
    calls: list = []

    @classmethod
    def available(cls):
        return True, ""

    def build(self, vertices, faces):
        self.calls.append("build")
        return 0.25

    def intersect(self, origins, directions, threads=1):
        self.calls.append("intersect")
        return np.full(len(origins), np.inf, np.float32), np.full(len(origins), -1, np.int32)

    def occluded(self, origins, directions, t_max, threads=1):
        self.calls.append("occluded")
        return np.zeros(len(origins), bool)


def test_bench_times_the_first_peer_beside_each_method(scene_file, monkeypatch):
    monkeypatch.setitem(peers.PEERS, "counting", _CountingPeer)
    _CountingPeer.calls = []
    sc = suite.bench_scene(str(scene_file), ["binned"], ["counting"], [1], repeats=3, trace_repeats=2, size=32,
                           memory=False, log=lambda *a: None)
    own = list(_CountingPeer.calls)
    # its own row: a first build, 3 timed builds, then per ray set one untimed and 2 timed queries of each kind
    assert own[:4] == ["build"] * 4
    row = sc["methods"][0]
    p = row["paired"]
    assert p["peer"] == "counting" and p["build_seconds"] == 0.25
    for name in suite.RAY_SETS:  # the same queries as ours, each timed beside ours
        assert set(p["traces"][name]) == {k for k in row["traces"][name] if k.endswith("_rays_per_s")}
    assert "closest_packet_rays_per_s" in p["traces"]["primary"]
    # 3 builds beside ours, and 2 of each query per ray set (3 sets x 2 kinds + packets)
    assert own.count("build") == 4 + 3
    assert own.count("intersect") == 3 * (1 + 2) + 3 * 2 + 2 and own.count("occluded") == 3 * (1 + 2) + 3 * 2
    # the summary takes the paired numbers, not the peer's own row
    row["paired"]["build_seconds"] = row.get("ready_seconds", row["build_seconds"]) / 3.0
    md = report.summary_markdown({"threads": [1], "methods": ["binned"], "scenes": [sc]}, reference="counting")
    cells = [c.strip() for c in [ln for ln in md.splitlines() if "binned" in ln][0].strip("|").split("|")]
    assert cells[1] == "3.00"


def test_summary_prefers_paired_timings():
    sc = {"triangles": 10, "peers": [_row("embree", 1.0, 4e6, True)], "methods": [_row("binned", 2.0, 2e6)]}
    sc["methods"][0]["paired"] = {"peer": "embree", "build_seconds": 0.5,
                                  "traces": {s: {"closest_rays_per_s": 1e6, "any_rays_per_s": 8e6}
                                             for s in ("primary", "ao", "diffuse")}}
    md = report.summary_markdown({"threads": [1, 2], "methods": ["binned"], "scenes": [sc]})
    cells = [c.strip() for c in [ln for ln in md.splitlines() if "binned" in ln][0].strip("|").split("|")]
    assert cells[1] == "4.00" and cells[3:6] == ["2.00", "2.00", "0.25"]  # primary / diffuse / AO
    sc["methods"][0]["paired"]["peer"] = "other"  # pairs with another peer: the reference's own row
    md = report.summary_markdown({"threads": [1, 2], "methods": ["binned"], "scenes": [sc]})
    cells = [c.strip() for c in [ln for ln in md.splitlines() if "binned" in ln][0].strip("|").split("|")]
    assert cells[1] == "2.00" and cells[3:6] == ["0.50", "0.50", "0.50"]
