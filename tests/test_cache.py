"""The kernel cache is keyed on every module a kernel depends on (``kernels/cache.py``): editing a
callee in another file recompiles its callers, editing an unrelated module recompiles nothing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import bonsai_bvh
from bonsai_bvh.kernels import cache

PKG = Path(bonsai_bvh.__file__).resolve().parent

# box_area (kernels/rows.py) calls half_area (kernels/aabb.py): a cross-file callee
PROBE = ("import numpy as np; from bonsai_bvh.kernels.rows import box_area; "
         "print(box_area(np.array([0, 0, 0, 1, 2, 3], np.float32)))")


def _copy_package(tmp: Path) -> Path:
    dst = tmp / "bonsai_bvh"
    shutil.copytree(PKG, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def _run(tmp: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(tmp))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=300,
                         cwd=tmp)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_editing_a_callee_in_another_file_recompiles_the_caller(tmp_path):
    pkg = _copy_package(tmp_path)
    assert _run(tmp_path) == "11.0"  # 1*2 + 2*3 + 3*1
    assert list((pkg / "kernels" / "__pycache__").glob("rows.box_area-*.nbi")), "the kernel was not cached"
    aabb = pkg / "kernels" / "aabb.py"
    src = aabb.read_text()
    edited = src.replace("    return dx * dy + dy * dz + dz * dx\n\n\n@kernel\ndef half_area32",
                         "    return 2.0 * (dx * dy + dy * dz + dz * dx)\n\n\n@kernel\ndef half_area32", 1)
    assert edited != src
    aabb.write_text(edited)
    assert _run(tmp_path) == "22.0", "the cached caller still runs the old callee"


def test_stamp_depends_on_imported_modules_only(tmp_path, monkeypatch):
    pkg = _copy_package(tmp_path)
    monkeypatch.setattr(cache, "PACKAGE_ROOT", pkg)
    rows = pkg / "kernels" / "rows.py"
    before = cache.source_stamp(rows)
    deps = {p.relative_to(pkg).as_posix() for p in cache.dependency_files(rows)}
    assert {"kernels/rows.py", "kernels/aabb.py", "kernels/jit.py"} <= deps
    assert "cli.py" not in deps and "traversal/wide.py" not in deps
    cli = pkg / "cli.py"
    cli.write_text(cli.read_text() + "\n# an unrelated edit\n")
    assert cache.source_stamp(rows) == before
    aabb = pkg / "kernels" / "aabb.py"
    aabb.write_text(aabb.read_text() + "\n# a callee edited\n")
    assert cache.source_stamp(rows) != before


def test_traversal_depends_on_the_triangle_test():
    deps = {p.relative_to(PKG).as_posix() for p in cache.dependency_files(PKG / "traversal" / "wide.py")}
    assert "traversal/triangle.py" in deps


def test_clear_cache_removes_the_package_cache_files(tmp_path, monkeypatch):
    pkg = _copy_package(tmp_path)
    _run(tmp_path)
    monkeypatch.setattr(cache, "PACKAGE_ROOT", pkg)
    assert any(d.glob("*.nbi") for d in cache.cache_dirs())
    assert bonsai_bvh.clear_cache() >= 2  # index and data of box_area at least
    assert not list((pkg / "kernels" / "__pycache__").glob("*.nb*"))
