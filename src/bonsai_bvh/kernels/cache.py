"""Numba's on-disk cache, keyed on everything a kernel is compiled from.

Numba checks a cached kernel against the source file of the decorated function only (a hash of
that one file). A kernel that calls, or inlines, helpers from other modules of this package is
then loaded stale after an edit of a helper (e.g. ``traversal/triangle.py`` edited, the cached
``traversal/wide.py`` batch driver still runs the old test), and so is a user's install upgraded
in place. Here the "source stamp" of a kernel is a SHA-256 over its own file **and every module
of the package it imports at module level, transitively** (found by reading the ``import``
statements with ``ast``; imports inside Python functions cannot reach a kernel), the package version, and Numba's and llvmlite's versions. Any edit of any module a
kernel depends on therefore invalidates exactly the kernels that depend on it; editing the CLI
or a loader recompiles nothing.

The cache files stay where Numba puts them (``__pycache__`` next to the source, or the user-wide
cache directory when that is not writable, or ``NUMBA_CACHE_DIR``); only the freshness test
differs. ``PackageFunctionCache`` is attached to each dispatcher by ``kernels/jit.py``; it does
not change how Numba caches anybody else's functions.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

import llvmlite
import numba
from numba.core import caching

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The ``bonsai_bvh`` package folder."""
PACKAGE = PACKAGE_ROOT.name


def _module_file(name: str) -> Path | None:
    """The source file of the package module ``name`` (dotted, relative to the package), or None."""
    parts = name.split(".") if name else []
    base = PACKAGE_ROOT.joinpath(*parts)
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _module_name(path: Path) -> str:
    rel = path.resolve().relative_to(PACKAGE_ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts and parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _module_level(tree: ast.AST):
    """The nodes of a module outside function bodies: only imports there can reach a kernel (a
    compiled function resolves its globals in its module's namespace)."""
    todo = list(ast.iter_child_nodes(tree))
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        yield node
        todo.extend(ast.iter_child_nodes(node))


@functools.lru_cache(maxsize=None)
def _direct_imports(path: Path, mtime_ns: int, size: int) -> tuple[str, ...]:
    """Package modules that ``path`` imports at module level. ``from pkg import name`` counts as
    ``pkg.name`` when that is a module, else as ``pkg``."""
    del mtime_ns, size  # part of the memo key only: a file edited while running is read again
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    tree = ast.parse(path.read_bytes(), str(path))
    found: set[str] = set()
    for node in _module_level(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                if node.level > 1:
                    base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            elif node.module and (node.module == PACKAGE or node.module.startswith(PACKAGE + ".")):
                mod = node.module[len(PACKAGE) + 1:]
            else:
                continue
            for alias in node.names:
                sub = f"{mod}.{alias.name}" if mod else alias.name
                found.add(sub if _module_file(sub) is not None else mod)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith(PACKAGE + "."):
                    found.add(alias.name[len(PACKAGE) + 1:])
    return tuple(sorted(found))


def dependency_files(path) -> list[Path]:
    """``path`` and every package source file it imports, transitively, sorted."""
    seen: dict[Path, None] = {}
    todo = [Path(path).resolve()]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen[p] = None
        st = p.stat()
        for name in _direct_imports(p, st.st_mtime_ns, st.st_size):
            f = _module_file(name)
            if f is not None and f not in seen:
                todo.append(f)
    return sorted(seen)


def source_stamp(path) -> str:
    """SHA-256 of ``path``'s dependency closure, the package version and the compiler versions."""
    from .._version import __version__

    h = hashlib.sha256()
    h.update(f"{__version__} numba {numba.__version__} llvmlite {llvmlite.__version__}".encode())
    for f in dependency_files(path):
        st = f.stat()
        h.update(str(f.relative_to(PACKAGE_ROOT)).encode())
        h.update(caching._hash_source_file(str(f), st.st_mtime, st.st_size))
    return h.hexdigest()


def _in_package(py_file) -> bool:
    try:
        Path(py_file).resolve().relative_to(PACKAGE_ROOT)
    except (ValueError, OSError):
        return False
    return True


class _PackageStamp:
    """Mixin: the source stamp of a kernel is its dependency closure's hash (:func:`source_stamp`)."""

    def get_source_stamp(self):
        return source_stamp(self._py_file)

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _in_package(py_file):
            return None
        return super().from_function(py_func, py_file)


def _locator(name: str):
    return getattr(caching, name, None) or getattr(caching, "_" + name)  # numba < 0.61: private names


class UserProvidedLocator(_PackageStamp, _locator("UserProvidedCacheLocator")):
    """``NUMBA_CACHE_DIR`` when set."""


class InTreeLocator(_PackageStamp, _locator("InTreeCacheLocator")):
    """``__pycache__`` next to the source when it is writable."""


class UserWideLocator(_PackageStamp, _locator("UserWideCacheLocator")):
    """The user-wide cache directory otherwise (a read-only install)."""


class _Impl(caching.CompileResultCacheImpl):
    _locator_classes = [UserProvidedLocator, InTreeLocator, UserWideLocator]


class PackageFunctionCache(caching.FunctionCache):
    """Numba's function cache with the package-wide freshness test."""

    _impl_class = _Impl


def enable(dispatcher):
    """Attach the package cache to a dispatcher made without ``cache=True``; returns it."""
    dispatcher._cache = PackageFunctionCache(dispatcher.py_func)
    return dispatcher


def cache_dirs() -> list[Path]:
    """Folders that hold this package's cache files: ``__pycache__`` folders in the package, and
    the folders Numba made for the package's folders under ``NUMBA_CACHE_DIR`` or the user-wide
    cache directory."""
    dirs = {p.parent for p in PACKAGE_ROOT.rglob("__pycache__/*.nbi")}
    roots = [Path(numba.config.CACHE_DIR)] if numba.config.CACHE_DIR else []
    try:
        from numba.misc.appdirs import AppDirs

        roots.append(Path(AppDirs(appname="numba", appauthor=False).user_cache_dir))
    except ImportError:  # pragma: no cover - appdirs moved
        pass
    folders = [PACKAGE_ROOT, *(p for p in PACKAGE_ROOT.rglob("*") if p.is_dir() and p.name != "__pycache__")]
    names = {caching._CacheLocator.get_suitable_cache_subpath(str(f / "x.py")) for f in folders}
    for root in roots:
        dirs.update(root / name for name in names if (root / name).is_dir())
    return sorted(dirs)
