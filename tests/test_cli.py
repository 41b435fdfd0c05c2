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
