"""The command line, run in-process on small generated meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import grid_mesh

from bonsai_bvh import BVH
from bonsai_bvh.cli import main


@pytest.fixture(scope="module")
def obj_file(tmp_path_factory):
    v, f = grid_mesh(12, 12)
    p = tmp_path_factory.mktemp("cli") / "grid.obj"
    with open(p, "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in v)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    return p


def test_methods(capsys):
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    assert "binned" in out and "max_leaf_size" in out


def test_info(obj_file, capsys):
    assert main(["info", str(obj_file), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["triangles"] == 288 and info["vertices"] == 169


def test_build_json_and_save(obj_file, tmp_path, capsys):
    out = tmp_path / "t.npz"
    assert main(["build", str(obj_file), "-m", "sweep", "-O", "max_leaf_size=2", "--json", "-q",
                 "--save", str(out)]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["method"] == "sweep" and st["options"]["max_leaf_size"] == 2 and st["triangles"] == 288
    assert BVH.load(out).stats()["sah"] == st["sah"]


def test_build_errors_are_reported(obj_file, tmp_path, capsys):
    assert main(["build", str(obj_file), "-m", "nope", "-q"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["build", str(obj_file), "-O", "max_leafsize=2", "-q"]) == 2
    assert "unknown option 'max_leafsize'" in capsys.readouterr().err
    assert main(["build", str(tmp_path / "missing.obj"), "-q"]) == 2
    assert "missing.obj" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["shaded", "depth", "heat"])
def test_render(obj_file, tmp_path, mode, capsys):
    out = tmp_path / f"{mode}.png"
    assert main(["render", str(obj_file), "-o", str(out), "--mode", mode, "--size", "48x32"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    PIL = pytest.importorskip("PIL.Image")
    img = np.asarray(PIL.open(out))
    assert img.shape == (32, 48, 3) and img.std() > 0  # not a blank image


def test_render_view_inside(tmp_path, capsys):
    from test_views import room

    v, f = room()
    mesh = tmp_path / "room.obj"
    with open(mesh, "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in v)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    out = tmp_path / "inside.png"
    assert main(["render", str(mesh), "-o", str(out), "--size", "16", "--view", "inside"]) == 0
    assert "camera inside" in capsys.readouterr().out
    box = tmp_path / "box.obj"
    with open(box, "w") as fh:  # a closed box seen from outside only: no room
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in v[8:])
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f[12:] - 8)
    assert main(["render", str(box), "-o", str(out), "--size", "16", "--view", "auto"]) == 0
    assert "camera outside" in capsys.readouterr().out
    assert main(["render", str(box), "-o", str(out), "--size", "16", "--view", "inside"]) == 2
    assert "no viewpoint inside a room" in capsys.readouterr().err


def test_demo_small(tmp_path, capsys):
    assert main(["demo", "--detail", "0.05", "--size", "32", "--repeats", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for m in ("sweep", "binned"):
        assert m in out
    assert (tmp_path / "demo_shaded.png").exists() and (tmp_path / "demo_heat.png").exists()


def test_png_writer_without_pillow(tmp_path, monkeypatch):
    import builtins
    import zlib

    from bonsai_bvh.render import write_png

    real_import = builtins.__import__

    def no_pil(name, *a, **k):
        if name.startswith("PIL"):
            raise ImportError("no PIL")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pil)
    img = (np.arange(4 * 5 * 3) % 256).astype(np.uint8).reshape(4, 5, 3)
    p = write_png(tmp_path / "x.png", img)
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    idat = data[data.index(b"IDAT") + 4:data.index(b"IEND") - 8]
    raw = zlib.decompress(idat)
    rows = np.frombuffer(raw, np.uint8).reshape(4, 1 + 15)
    np.testing.assert_array_equal(rows[:, 1:].reshape(4, 5, 3), img)


# ------------------------------------------------------------ errors and outputs (issue 10, finding 8)

import os  # noqa: E402
import stat  # noqa: E402


def _usage_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("argv, text", [
    (["render", "MESH", "-o", "OUT", "--size", "0"], "size must be 1 to 16384 pixels a side"),
    (["render", "MESH", "-o", "OUT", "--size", "100000"], "at most 67,108,864 pixels"),
    (["render", "MESH", "-o", "OUT", "--size", "16384x8192"], "at most 67,108,864 pixels"),
    (["render", "MESH", "-o", "OUT", "--size", "0x4"], "size must be"),
    (["demo", "--repeats", "0"], "--repeats: must be a positive integer"),
    (["demo", "--detail", "nan"], "--detail: must be a positive finite number"),
    (["build", "MESH", "--threads", "0"], "--threads/-t: must be a positive integer"),
    (["build", "MESH", "--max-bytes", "lots"], "--max-bytes: must be a byte count"),
    (["bench", "demo", "--threads", "1,x"], "--threads: must be comma-separated positive integers"),
    (["bench", "demo", "--trace-repeats", "0"], "--trace-repeats: must be a positive integer"),
])
def test_bad_values_are_usage_errors(obj_file, tmp_path, capsys, argv, text):
    """Finding 8: --size 0 divided by zero, --size 100000 asked for 149 GiB, --repeats 0 crashed."""
    argv = [str(obj_file) if a == "MESH" else str(tmp_path / "o.png") if a == "OUT" else a for a in argv]
    err = _usage_error(argv, capsys)
    assert text in err and "Traceback" not in err
    assert not (tmp_path / "o.png").exists()


def test_option_without_equals_is_an_error(obj_file, capsys):
    """Finding 8: -O noequals raised a SystemExit of another format and status."""
    for bad in ("noequals", "=3"):
        assert main(["build", str(obj_file), "-q", "-O", bad]) == 2
        assert capsys.readouterr().err == f"bonsai-bvh: error: option {bad!r} must look like NAME=VALUE " \
                                          f"(-O max_leaf_size=4)\n"


def test_outputs_make_folders_and_follow_the_umask(obj_file, tmp_path, capsys):
    """Finding 8: render created a missing -o folder but build --save failed; files came out 0600."""
    old = os.umask(0o022)
    try:
        tree = tmp_path / "a" / "b" / "t.npz"
        assert main(["build", str(obj_file), "-q", "--save", str(tree)]) == 0
        image = tmp_path / "c" / "d" / "r.png"
        assert main(["render", str(obj_file), "-o", str(image), "--size", "8"]) == 0
        for p in (tree, image):
            assert stat.S_IMODE(p.stat().st_mode) == 0o644
        assert sorted(x.name for x in tree.parent.iterdir()) == ["t.npz"]  # no temporary left
    finally:
        os.umask(old)


def test_save_error_names_the_target(obj_file, tmp_path, capsys):
    """Finding 8: a --save error named the temporary file."""
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "t.npz"
    assert main(["build", str(obj_file), "-q", "--save", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"bonsai-bvh: error: {target}: ") and ".tmp" not in err
    assert main(["render", str(obj_file), "-o", str(tmp_path / "afile" / "r.png"), "--size", "8"]) == 2
    err = capsys.readouterr().err  # after the progress output
    assert err.endswith(f"bonsai-bvh: error: {tmp_path / 'afile' / 'r.png'}: Not a directory\n")


def test_render_writes_the_format_its_suffix_names(obj_file, tmp_path, capsys):
    """Finding 8: -o x.jpg wrote PNG bytes."""
    PIL = pytest.importorskip("PIL.Image")
    for suffix, magic in ((".jpg", b"\xff\xd8\xff"), (".JPEG", b"\xff\xd8\xff"), (".bmp", b"BM"), (".png", b"\x89PNG")):
        out = tmp_path / f"r{suffix}"
        assert main(["render", str(obj_file), "-o", str(out), "--size", "12x10"]) == 0
        assert out.read_bytes()[: len(magic)] == magic
        assert PIL.open(out).size == (12, 10)
    assert main(["render", str(obj_file), "-o", str(tmp_path / "r.xyz"), "--size", "8"]) == 2
    assert "no image format for the suffix '.xyz'" in capsys.readouterr().err
    assert not (tmp_path / "r.xyz").exists()


def test_write_png_refuses_another_formats_suffix(tmp_path):
    from bonsai_bvh.render import write_image, write_png

    img = np.zeros((2, 3, 3), np.uint8)
    with pytest.raises(ValueError, match="write_png writes PNG, but the name ends in .jpg"):
        write_png(tmp_path / "x.jpg", img)
    with pytest.raises(ValueError, match="non-empty uint8"):
        write_image(tmp_path / "x.png", np.zeros((0, 3, 3), np.uint8))


def test_memory_and_os_errors_end_as_one_line(obj_file, tmp_path, capsys, monkeypatch):
    """Finding 8: every OSError and MemoryError ends as 'bonsai-bvh: error: ...' with status 2."""
    import bonsai_bvh.cli as cli

    def no_memory(*a, **k):
        raise MemoryError

    monkeypatch.setattr(cli, "_load", no_memory)
    assert main(["info", str(obj_file)]) == 2
    assert capsys.readouterr().err.startswith("bonsai-bvh: error: out of memory")
    monkeypatch.undo()
    unreadable = tmp_path / "dir.obj"
    unreadable.mkdir()
    assert main(["info", str(unreadable)]) == 2
    assert capsys.readouterr().err.startswith("bonsai-bvh: error: ")


def test_mesh_limits_and_outside_files_from_the_command_line(obj_file, tmp_path, capsys):
    assert main(["info", str(obj_file), "--max-triangles", "100"]) == 2
    assert "max_triangles=100" in capsys.readouterr().err
    assert main(["info", str(obj_file), "--max-bytes", "1K"]) == 2
    assert "max_bytes=1,024" in capsys.readouterr().err
    scene = tmp_path / "scene"
    scene.mkdir()
    (scene / "s.json").write_text(json.dumps({"instances": [{"file": f"../{obj_file.name}"}]}))
    os.symlink(obj_file, tmp_path / obj_file.name)
    assert main(["info", str(scene / "s.json")]) == 2
    assert "'..'" in capsys.readouterr().err
    assert main(["info", str(scene / "s.json"), "--allow-outside", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["triangles"] == 288
