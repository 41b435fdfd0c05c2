"""Saving and loading: exact round trip, and damaged or hostile files raise instead of crashing."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from conftest import rays_at, triangle_soup

import bonsai_bvh
from bonsai_bvh import serialize


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    v, f = triangle_soup(800, seed=2)
    bvh = bonsai_bvh.build(v, f, method="sweep", max_leaf_size=4)
    path = bvh.save(tmp_path_factory.mktemp("bvh") / "tree.npz")
    return bvh, path


def test_round_trip(saved, tmp_path):
    bvh, path = saved
    back = bonsai_bvh.BVH.load(path)
    for a, b in zip(bvh.nodes, back.nodes):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(bvh.prim_ids, back.prim_ids)
    np.testing.assert_array_equal(bvh.ref_lower, back.ref_lower)
    assert back.method == "sweep" and back.options == bvh.options and back.depth == bvh.depth
    assert back.stats()["sah"] == bvh.stats()["sah"]
    o, d = rays_at(bvh.vertices, 200)
    h1, h2 = bvh.intersect(o, d), back.intersect(o, d)
    np.testing.assert_array_equal(h1.face, h2.face)
    np.testing.assert_array_equal(h1.t, h2.t)
    assert back.check() == []
    # the suffix is added when missing, and nothing temporary is left behind
    p = bvh.save(tmp_path / "other")
    assert p.name == "other.npz" and sorted(x.name for x in tmp_path.iterdir()) == ["other.npz"]


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(path, arrays, fix_digest=True):
    arrays = dict(arrays)
    if fix_digest:
        meta = json.loads(bytes(arrays["meta"]).decode())
        meta["sha256"] = serialize._digest(arrays)
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_truncated_and_garbage_files(saved, tmp_path):
    _, path = saved
    data = path.read_bytes()
    for cut in (0, 10, len(data) // 2, len(data) - 5):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="not a valid bonsai-bvh file"):
            bonsai_bvh.BVH.load(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"hello" * 100)
    with pytest.raises(ValueError, match="not a valid bonsai-bvh file"):
        bonsai_bvh.BVH.load(junk)
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        bonsai_bvh.BVH.load(tmp_path / "nope.npz")


def test_bit_flips_are_detected(saved, tmp_path):
    _, path = saved
    arrays = _arrays(path)
    for name in ("node_first", "node_lower", "prim_ids", "vertices"):
        a = dict(arrays)
        x = a[name].copy()
        x.reshape(-1)[3] += 1
        a[name] = x
        bad = tmp_path / f"flip_{name}.npz"
        _write(bad, a, fix_digest=False)
        with pytest.raises(ValueError, match="checksum mismatch"):
            bonsai_bvh.BVH.load(bad)


@pytest.mark.parametrize("edit, text", [
    (lambda a: a.update(node_first=np.where(a["node_count"] == 0, 10**6, a["node_first"]).astype(np.int32)),
     "children are out of range"),
    (lambda a: a.update(node_first=np.where(a["node_count"] == 0, 0, a["node_first"]).astype(np.int32)),
     "children are out of range"),
    (lambda a: a.update(node_count=np.where(a["node_count"] > 0, 10**6, a["node_count"]).astype(np.int32)),
     "leaf's references are out of range"),
    (lambda a: a.update(prim_ids=(a["prim_ids"] + 10**6).astype(np.int32)), "face out of range"),
    (lambda a: a.update(faces=(a["faces"] + 10**6).astype(np.int32)), "face index out of range"),
    (lambda a: a.update(node_count=a["node_count"].astype(np.int64)), "node_count has dtype int64"),
    (lambda a: a.update(vertices=a["vertices"][:, :2].copy()), "array vertices has dtype float32 and shape"),
    (lambda a: a.update(vertices=np.full_like(a["vertices"], np.nan)), "non-finite vertices"),
    (lambda a: a.pop("prim_ids"), "missing arrays"),
])
def test_hostile_files_raise(saved, tmp_path, edit, text):
    _, path = saved
    arrays = _arrays(path)
    edit(arrays)
    bad = tmp_path / "hostile.npz"
    if "prim_ids" in arrays:
        _write(bad, arrays)
    else:
        _write(bad, arrays, fix_digest=False)
    with pytest.raises(ValueError, match=text):
        bonsai_bvh.BVH.load(bad)


def test_shared_child_is_rejected(saved, tmp_path):
    """Two inner nodes pointing at the same children (a DAG, not a tree) is refused."""
    _, path = saved
    a = _arrays(path)
    first, count = a["node_first"].copy(), a["node_count"]
    i, j = np.flatnonzero(count == 0)[1:3]
    first[j] = first[i]  # node j now claims node i's children: every index in range, but shared
    a["node_first"] = first
    bad = tmp_path / "dag.npz"
    _write(bad, a)
    with pytest.raises(ValueError, match="do not form one tree"):
        bonsai_bvh.BVH.load(bad)


def test_version_and_format_checked(saved, tmp_path):
    _, path = saved
    for change, text in ((dict(version=99), "format version 99"), (dict(format="other"), "does not name")):
        a = _arrays(path)
        meta = json.loads(bytes(a["meta"]).decode())
        meta.update(change)
        a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        bad = tmp_path / "meta.npz"
        _write(bad, a, fix_digest=False)
        with pytest.raises(ValueError, match=text):
            bonsai_bvh.BVH.load(bad)


def test_no_pickle_in_the_file(saved):
    _, path = saved
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            with z.open(name) as fh:
                header = fh.read(200)
            assert b"'descr': '|O'" not in header
