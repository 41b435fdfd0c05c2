"""bonsai-bvh bench --queries on a small generated mesh (peers used when installed)."""

from __future__ import annotations

import json

from test_queries_reference import icosphere

from bonsai_bvh.bench import queries
from bonsai_bvh.cli import main


def _obj(tmp_path):
    v, f = icosphere(2)
    p = tmp_path / "sphere.obj"
    p.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v)
                 + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    return p


def test_adversarial_set_has_no_wrong_sign_for_the_winding_number():
    for row in queries.adversarial(threads=1, log=lambda *a: None):
        assert row["ours_winding_wrong"] == 0, row
        assert row["points"] > 1000


def test_cli_runs_and_writes_json(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["bench", "--queries", str(_obj(tmp_path)), "--threads", "1", "--trace-repeats", "1",
               "--query-rays", "300", "--query-points", "200", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "queries.json").read_text())
    sc = res["scenes"][0]
    assert sc["rays"] == 300 and sc["points"] == 200
    assert {"intersect_all", "closest_point", "contains", "refit"} <= set(sc)
    assert [r["method"] for r in sc["refit"]] == ["binned", "bonsai", "sbvh"]
    text = capsys.readouterr().out
    assert "intersect_all 300 rays" in text and "adversarial" in text
