"""Short runs of the file fuzzers (``tests/fuzz``: mesh files and saved trees) and the replay of
the hostile corpus in ``tests/data/hostile``. The long runs: ``python -m tests.fuzz --help``."""

from __future__ import annotations

import re

import pytest
from fuzz import corpus, harness


def test_mesh_fuzzer_short_run():
    """About 600 mutated mesh files in every format, path attacks and bombs: each loads a valid
    mesh holding nothing from outside its folder, or raises MeshLoadError / FileNotFoundError."""
    report = harness.run("mesh", 600, seed=20251215)
    assert report["findings"] == [], harness.summary(report)
    assert report["outcomes"].get("ok", 0) > 50 and report["outcomes"].get("refused", 0) > 300
    kinds = {key.split("/")[0] for key in report["by_kind"]}
    assert {"obj", "ply_ascii", "ply_le", "ply_be", "stl_ascii", "stl_binary", "off", "gltf", "gltf_datauri", "glb",
            "json", "obj_gz", "glb_gz"} <= kinds


def test_npz_fuzzer_short_run():
    """Damaged and tampered saved trees of every builder: each raises BVHFileError or loads a
    sound tree that traces the hits of a fresh one."""
    from fuzz import npz

    npz.warm_up()
    report = harness.run("npz", 80, seed=20251215)
    assert report["findings"] == [], harness.summary(report)
    assert report["outcomes"].get("refused", 0) > 30


@pytest.mark.parametrize("name", sorted(corpus.MANIFEST))
def test_hostile_corpus(name):
    """Each file of tests/data/hostile raises its error, naming nothing outside, without a
    RuntimeWarning from the library on the way."""
    import warnings

    _, _, kind, pattern = corpus.MANIFEST[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        exc = corpus.replay(name)
    assert type(exc).__name__ == kind, f"{name}: {exc!r}"
    assert re.search(pattern, str(exc)), str(exc)
    assert "bvh_v1" not in str(exc) and "bathroom" not in str(exc) and "passwd" not in str(exc)


def test_fuzz_cases_are_deterministic():
    from fuzz import files

    a, b = files.make_case(7, 123), files.make_case(7, 123)
    assert (a.files, a.entry, a.kwargs, a.mutation) == (b.files, b.entry, b.kwargs, b.mutation)
    assert files.make_case(7, 124).files != a.files
