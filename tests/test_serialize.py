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


# ------------------------------------------- every builder, boundaries, tampering (issues 9 and 10)

from pathlib import Path  # noqa: E402

from conftest import mixed_mesh  # noqa: E402
from reference import brute_force_closest  # noqa: E402

from bonsai_bvh.serialize import BVHFileError  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def mixed_rays():
    v, f = mixed_mesh(seed=4)
    o, d = rays_at(v, 300, seed=6)
    return v, f, o, d, brute_force_closest(v, f, o, d)


@pytest.mark.parametrize("method", bonsai_bvh.methods())
def test_every_builder_round_trips(method, mixed_rays, tmp_path):
    """Issue 9: every builder's tree saves and loads with all arrays equal, and traces the hits of
    testing every triangle."""
    v, f, o, d, (t, face, _, _) = mixed_rays
    bvh = bonsai_bvh.build(v, f, method=method, max_leaf_size=4)
    back = bonsai_bvh.BVH.load(bvh.save(tmp_path / f"{method}.npz"))
    for name in ("vertices", "faces", "prim_ids", "ref_lower", "ref_upper"):
        a, b = getattr(bvh, name), getattr(back, name)
        assert a.dtype == b.dtype and a.flags.c_contiguous and b.flags.c_contiguous
        np.testing.assert_array_equal(a, b)
    for a, b in zip(bvh.nodes, back.nodes):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert (back.method, back.options, back.depth, back.phases, back.build_stats) == \
        (method, bvh.options, bvh.depth, bvh.phases, bvh.build_stats)
    assert back.build_seconds == bvh.build_seconds and back.check() == []
    for width in (2, 4, 8):
        hits = back.intersect(o, d, width=width)
        np.testing.assert_array_equal(hits.face, face)
        np.testing.assert_array_equal(hits.t, t)


def test_file_written_by_version_1_still_loads():
    """A file of format version 1 written by bonsai-bvh 0.1.0 (tests/data/bvh_v1.npz, sbvh over a
    soup and one large split triangle): it keeps loading, whole and correct."""
    bvh = bonsai_bvh.BVH.load(DATA / "bvh_v1.npz")
    assert (bvh.method, bvh.n_triangles, bvh.n_references, bvh.n_nodes, bvh.depth) == ("sbvh", 151, 162, 185, 10)
    assert bvh.options["max_leaf_size"] == 4 and bvh.check() == []
    with np.load(DATA / "bvh_v1.npz") as z:
        assert json.loads(bytes(z["meta"]).decode())["version"] == 1
    o, d = rays_at(bvh.vertices, 400, seed=9)
    t, face, _, _ = brute_force_closest(bvh.vertices, bvh.faces, o, d)
    hits = bvh.intersect(o, d)
    np.testing.assert_array_equal(hits.face, face)
    np.testing.assert_array_equal(hits.t, t)
    assert (face >= 0).sum() > 100
    assert 1 in serialize.READS


def _last_leaf(a):
    leaf = np.flatnonzero(a["node_count"] > 0)
    return leaf[np.argmax(a["node_first"][leaf] + a["node_count"][leaf])]


def _set(a, name, index, value):
    x = a[name].copy()
    x[index] = value
    a[name] = x


BOUNDARY = {  # issue 9: edits at the edges of the index ranges, each with a matching digest
    "leaf ends at R + 1": (lambda a: _set(a, "node_count", _last_leaf(a), a["node_count"][_last_leaf(a)] + 1),
                           "a leaf's references are out of range"),
    "leaf starts at R": (lambda a: _set(a, "node_first", _last_leaf(a), a["prim_ids"].shape[0]),
                         "a leaf's references are out of range"),
    "leaf starts at -1": (lambda a: _set(a, "node_first", _last_leaf(a), -1), "a leaf's references are out of range"),
    "child index n": (lambda a: _set(a, "node_first", 0, a["node_first"].shape[0]), "children are out of range"),
    "child index n - 1": (lambda a: _set(a, "node_first", 0, a["node_first"].shape[0] - 1),
                          "children are out of range"),
    "child index -1": (lambda a: _set(a, "node_first", 0, -1), "children are out of range"),
    "negative count": (lambda a: _set(a, "node_count", _last_leaf(a), -1), "negative leaf count"),
    "most negative count": (lambda a: _set(a, "node_count", 0, np.iinfo(np.int32).min), "negative leaf count"),
    "reference to face F": (lambda a: _set(a, "prim_ids", 0, a["faces"].shape[0]), "face out of range"),
    "reference to face -1": (lambda a: _set(a, "prim_ids", 0, -1), "face out of range"),
    "face index V": (lambda a: _set(a, "faces", (0, 1), a["vertices"].shape[0]), "face index out of range"),
    "more references than leaves hold": (lambda a: a.update(prim_ids=np.append(a["prim_ids"], 0).astype(np.int32),
                                                            ref_lower=np.append(a["ref_lower"], a["ref_lower"][:1], 0),
                                                            ref_upper=np.append(a["ref_upper"], a["ref_upper"][:1], 0)),
                                         "do not tile"),
}


@pytest.mark.parametrize("case", sorted(BOUNDARY))
def test_boundary_hostile_files_raise_a_named_error(saved, tmp_path, case):
    """Issue 9: a leaf ending at R + 1 (one reference past the end), a child index of n, negative
    counts ... are refused with BVHFileError before anything reads out of bounds. (The leaf-range
    test ``first + count > R`` was already right; this pins it.)"""
    edit, text = BOUNDARY[case]
    a = _arrays(saved[1])
    edit(a)
    bad = tmp_path / "edge.npz"
    _write(bad, a)
    with pytest.raises(BVHFileError, match=text):
        bonsai_bvh.BVH.load(bad)


def _tamper_inner_box(a):
    inner = np.flatnonzero(a["node_count"] == 0)
    x = a["node_upper"].copy()
    x[inner[1]] = a["node_lower"][inner[1]] + 0.5 * (a["node_upper"][inner[1]] - a["node_lower"][inner[1]])
    a["node_upper"] = x


def _tamper_leaf_box(a):
    leaf = np.flatnonzero(a["node_count"] > 0)[0]
    x = a["node_lower"].copy()
    x[leaf] = a["node_upper"][leaf]
    a["node_lower"] = x


def _move_vertex(a, k, by):
    x = a["vertices"].copy()
    x[a["faces"][k, 0]] += by
    a["vertices"] = x


TAMPERED = {  # issue 10, finding 7: loaded and gave wrong hits with a recomputed digest
    "inner box shrunk": (_tamper_inner_box, "child boxes stick out of their parent"),
    "leaf box shrunk": (_tamper_leaf_box, "reference boxes stick out of their leaf"),
    "vertex moved out": (lambda a: _move_vertex(a, 7, 3.0), "stick out|not covered"),
    "vertex moved in": (lambda a: _move_vertex(a, 7, -0.01 * np.sign(a["vertices"][a["faces"][7, 0]])),
                        "stick out|not covered"),
    "references swapped": (lambda a: a.update(prim_ids=a["prim_ids"][::-1].copy()), "stick out|not covered"),
    "reference box grown": (lambda a: _set(a, "ref_upper", 3, a["ref_upper"][3] + 1), "stick out"),
    "reference box empty": (lambda a: _set(a, "ref_lower", 3, a["ref_upper"][3] + 1), "stick out|empty"),
    "NaN node box": (lambda a: _set(a, "node_lower", 0, np.nan), "stick out"),
    "face unreferenced": (lambda a: _set(a, "prim_ids", np.flatnonzero(a["prim_ids"] == 0), 1), "no reference"),
}


@pytest.mark.parametrize("case", sorted(TAMPERED))
def test_tampered_trees_are_refused(saved, tmp_path, case):
    """Finding 7: boxes and vertices edited with a recomputed digest loaded and gave wrong hits;
    load now verifies the boxes (metrics.check.check_bvh and the faces' coverage)."""
    edit, text = TAMPERED[case]
    a = _arrays(saved[1])
    edit(a)
    bad = tmp_path / "tampered.npz"
    _write(bad, a)
    with pytest.raises(BVHFileError, match=text):
        bonsai_bvh.BVH.load(bad)


def _with_meta(path, tmp_path, **change):
    a = _arrays(path)
    meta = json.loads(bytes(a["meta"]).decode())
    for k, v in change.items():
        if v is KeyError:
            meta.pop(k)
        else:
            meta[k] = v
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    bad = tmp_path / "meta.npz"
    _write(bad, a, fix_digest=False)
    return bad


BAD_META = [
    (dict(version=True), "format version True"), (dict(version="1"), "format version '1'"),
    (dict(version=2), "format version 2"), (dict(method=5), "'method' must be a short string"),
    (dict(method=""), "'method'"), (dict(options=[1]), "'options' must be an object"),
    (dict(options={"traversal_cost": "x"}), "'traversal_cost' must be a finite number"),
    (dict(options={"intersection_cost": -1}), "'intersection_cost' must be a finite number"),
    (dict(options={"max_leaf_size": 2.5}), "'max_leaf_size' must be a positive integer"),
    (dict(options={"max_leaf_size": True}), "'max_leaf_size' must be a positive integer"),
    (dict(options={"x": {"nested": 1}}), "option 'x' must be a JSON number"),
    (dict(options={"traversal_cost": 1e308}), "'traversal_cost' is out of the builders' range: .* <= 1000000"),
    (dict(options={"intersection_cost": 0}), "'intersection_cost' is out of the builders' range"),
    (dict(options={"max_leaf_size": 1000}), "'max_leaf_size' is out of the builders' range"),
    (dict(build_seconds="fast"), "'build_seconds'"), (dict(build_seconds=-1), "'build_seconds'"),
    (dict(phases={"a": "b"}), "'phases'"), (dict(phases=[1]), "'phases'"),
    (dict(build_stats=[1, 2]), "'build_stats' must be an object"),
    (dict(sha256=12), "'sha256' must be 64 hex digits"), (dict(sha256=KeyError), "'sha256'"),
]


BAD_META.append((dict(options={"max_leaf_size": 1, "traversal_cost": 1.0}), "more than max_leaf_size=1"))  # npz fuzzer


@pytest.mark.parametrize("change, text", BAD_META, ids=[t for _, t in BAD_META])
def test_metadata_fields_are_type_checked(saved, tmp_path, change, text):
    """Finding 7: bad metadata raised bare TypeError, or loaded and failed later in stats()."""
    with pytest.raises(BVHFileError, match=text):
        bonsai_bvh.BVH.load(_with_meta(saved[1], tmp_path, **change))


def test_metadata_nan_and_unknown_fields(saved, tmp_path):
    path = tmp_path / "nan.npz"
    a = _arrays(saved[1])
    meta = json.loads(bytes(a["meta"]).decode())
    text = json.dumps(meta).replace('"build_seconds": ' + json.dumps(meta["build_seconds"]), '"build_seconds": NaN')
    a["meta"] = np.frombuffer(text.encode(), np.uint8)
    _write(path, a, fix_digest=False)
    with pytest.raises(BVHFileError, match="'build_seconds'"):
        bonsai_bvh.BVH.load(path)
    back = bonsai_bvh.BVH.load(_with_meta(saved[1], tmp_path, comment="from the future"))  # ignored
    assert back.stats()["triangles"] == saved[0].n_triangles


def _zip_members(path):
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def _write_zip(path, members, compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression) as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_zip_directory_is_checked_first(saved, tmp_path):
    """Finding 7: an unknown zip compression raised NotImplementedError; extra, duplicate and
    encrypted members are refused too."""
    members = _zip_members(saved[1])
    for method, text in ((zipfile.ZIP_BZIP2, "compression method 12"), (zipfile.ZIP_LZMA, "compression method 14")):
        _write_zip(tmp_path / "c.npz", members, method)
        with pytest.raises(BVHFileError, match=text):
            bonsai_bvh.BVH.load(tmp_path / "c.npz")
    _write_zip(tmp_path / "stored.npz", members)
    data = bytearray((tmp_path / "stored.npz").read_bytes())
    for sig, at in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):  # method 99 in every header
        i = data.find(sig)
        while i >= 0:
            data[i + at : i + at + 2] = (99).to_bytes(2, "little")
            i = data.find(sig, i + 4)
    (tmp_path / "m99.npz").write_bytes(bytes(data))
    with pytest.raises(BVHFileError, match="compression method 99"):
        bonsai_bvh.BVH.load(tmp_path / "m99.npz")
    _write_zip(tmp_path / "x.npz", dict(members, **{"extra.npy": members["meta.npy"]}))
    with pytest.raises(BVHFileError, match=r"unexpected members \['extra.npy'\]"):
        bonsai_bvh.BVH.load(tmp_path / "x.npz")
    with pytest.warns(UserWarning, match="Duplicate name"):
        _write_zip(tmp_path / "d.npz", members)
        with zipfile.ZipFile(tmp_path / "d.npz", "a") as z:
            z.writestr("vertices.npy", members["vertices.npy"])
    with pytest.raises(BVHFileError, match="twice"):
        bonsai_bvh.BVH.load(tmp_path / "d.npz")
    with pytest.raises(BVHFileError, match="is a directory"):
        bonsai_bvh.BVH.load(tmp_path)


def _npy(shape, dtype="<f4", fortran=False, data=b""):
    header = {"descr": dtype, "fortran_order": fortran, "shape": shape}
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


def test_array_headers_are_checked_before_allocation(saved, tmp_path):
    """Finding 3: an npz declaring a (10**12, 3) array raised a raw MemoryError; headers are read
    and matched against the members' sizes before any array is made."""
    import tracemalloc

    members = _zip_members(saved[1])
    cases = {
        "huge": (_npy((10**12, 3), data=b"\0" * 48), r"declares shape \(1000000000000, 3\) of <f4"),
        "fortran": (_npy((2, 3), fortran=True, data=b"\0" * 24), "Fortran order"),
        "big endian": (_npy((2, 3), ">f4", data=b"\0" * 24), "dtype >f4"),
        "object": (_npy((2,), "|O", data=b"\0" * 16), "dtype"),
        "garbage header": (b"\x93NUMPY\x01\x00\x10\x00{'descr': nope}\n", "unreadable .npy header"),
        "not npy": (b"hello world", "unreadable .npy header"),
    }
    for name, (blob, text) in cases.items():
        _write_zip(tmp_path / "h.npz", dict(members, **{"vertices.npy": blob}))
        tracemalloc.start()
        try:
            with pytest.raises(BVHFileError, match=text):
                bonsai_bvh.BVH.load(tmp_path / "h.npz")
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 1 << 20, name


def test_metadata_and_sizes_are_checked_before_the_arrays_are_read(saved, tmp_path):
    """Finding 3: a 3 MB npz reached 3.1 GB before its metadata was checked."""
    import tracemalloc

    a = _arrays(saved[1])
    a["vertices"] = np.zeros((16 << 20, 3), np.float32)  # 192 MiB of zeros, deflated to a few hundred KB
    meta = json.loads(bytes(a["meta"]).decode())
    meta["version"] = 7
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    bomb = tmp_path / "bomb.npz"
    np.savez_compressed(bomb, **a)
    assert bomb.stat().st_size < 1 << 20
    tracemalloc.start()
    try:
        with pytest.raises(BVHFileError, match="format version 7"):
            bonsai_bvh.BVH.load(bomb)
        with pytest.raises(BVHFileError, match=r"declare 201,\d+,\d+ bytes, more than max_bytes=1,000,000"):
            bonsai_bvh.BVH.load(bomb, max_bytes=1_000_000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 << 20
    big_meta = dict(_zip_members(saved[1]), **{"meta.npy": _npy(((1 << 20) + 1,), "|u1", data=b" " * ((1 << 20) + 1))})
    _write_zip(tmp_path / "m.npz", big_meta)
    with pytest.raises(BVHFileError, match="the metadata declares"):
        bonsai_bvh.BVH.load(tmp_path / "m.npz")
    with pytest.raises(ValueError, match="max_bytes must be a positive integer"):
        bonsai_bvh.BVH.load(saved[1], max_bytes=0)


def test_errors_are_bvh_file_errors_and_pickle(saved, tmp_path):
    import pickle

    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04" + b"\0" * 100)
    with pytest.raises(BVHFileError) as info:
        bonsai_bvh.BVH.load(tmp_path / "junk.npz")
    again = pickle.loads(pickle.dumps(info.value))
    assert isinstance(again, ValueError) and str(again) == str(info.value) and again.path == str(tmp_path / "junk.npz")


def test_save_permissions_folders_and_errors(saved, tmp_path):
    """Finding 8: saved files were 0600 whatever the umask, a missing folder failed while render
    made it, and a failed save named the temporary file."""
    import os
    import stat

    bvh = saved[0]
    old = os.umask(0o022)
    try:
        p = bvh.save(tmp_path / "new" / "folder" / "t.npz")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        os.umask(0o077)
        q = bvh.save(tmp_path / "private.npz")
        assert stat.S_IMODE(q.stat().st_mode) == 0o600
        os.chmod(p, 0o640)
        bvh.save(p)  # replacing a file keeps its permissions
        assert stat.S_IMODE(p.stat().st_mode) == 0o640
    finally:
        os.umask(old)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OSError) as info:
        bvh.save(tmp_path / "afile" / "t.npz")
    assert info.value.filename == str(tmp_path / "afile" / "t.npz") and ".tmp" not in str(info.value)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["afile", "new", "private.npz"]
