"""Mutation testing: does the suite catch a deliberate bug in the kernels?

For each mutant of ``mutants.py``: copy ``src/`` and ``tests/`` of a commit (HEAD by default, with
the working tree's compiled-kernel caches, so only what the mutant touches is recompiled: the cache
is keyed on every module a kernel imports, ``kernels/cache.py``) into a temporary folder, apply the
mutant's text replacements there, and run its tests against the copy (``PYTHONPATH`` puts the copy
first; the working tree is never edited). The unmutated copy must pass every test set first. A
mutant is *caught* when pytest fails; a survivor means a bug the suite would let land.

Run from the repository root, on demand (not in CI; a few minutes per mutant on 2 cores)::

    python tests/mutation/run.py                 # every mutant
    python tests/mutation/run.py -k slab -k bin  # mutants whose name contains one of the words
    python tests/mutation/run.py --file traversal/  # mutants of the files whose path contains this
    python tests/mutation/run.py --list

Exit status 0 when every non-equivalent mutant was caught.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutants import MUTANTS  # noqa: E402


def apply(mutant, src_root: Path) -> None:
    path = src_root / "bonsai_bvh" / mutant.file
    text = path.read_text()
    for old, new in mutant.edits:
        k = text.count(old)
        if k != 1:
            raise RuntimeError(f"mutant {mutant.name!r} is stale: {old[:60]!r} occurs {k} times in {mutant.file}")
        text = text.replace(old, new)
    compile(text, str(path), "exec")  # a mutant must be valid Python: a syntax error is not a caught bug
    path.write_text(text)


def make_copy(top: Path, source: str) -> Path:
    """A copy of the repository's ``src/``, ``tests/`` and ``pyproject.toml`` at ``top/repo``, taken from
    git (``source`` a commit, normally HEAD: other work in progress in the working tree stays out) or
    from the working tree (``source == "worktree"``), with the working tree's kernel caches (stale
    ones are recompiled: the cache checks every module a kernel imports). ``top/shared`` links to
    ``../shared``, where the tests look for the scenes."""
    tmp = top / "repo"
    if source == "worktree":
        shutil.copytree(ROOT / "src", tmp / "src", ignore=shutil.ignore_patterns("*.egg-info"))
        shutil.copytree(ROOT / "tests", tmp / "tests", ignore=shutil.ignore_patterns(".pytest_cache"))
        shutil.copy2(ROOT / "pyproject.toml", tmp / "pyproject.toml")
    else:
        tmp.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", source, "src", "tests", "pyproject.toml"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        for cache in (ROOT / "src").rglob("__pycache__"):
            dst = tmp / cache.relative_to(ROOT)
            if dst.parent.exists():
                shutil.copytree(cache, dst, dirs_exist_ok=True)
    if (ROOT.parent / "shared").exists():
        (top / "shared").symlink_to(ROOT.parent / "shared")
    return tmp


def pytest_in(tmp: Path, tests: list, timeout: int):
    env = dict(os.environ, PYTHONPATH=str(tmp / "src"))
    env.pop("NUMBA_CACHE_DIR", None)
    return subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests], cwd=tmp,
                          env=env, capture_output=True, text=True, timeout=timeout)


def run_one(mutant, timeout: int, base: Path) -> tuple[str, float, str]:
    """Mutate a copy of the warm baseline copy ``base`` (its kernel caches are fresh, so only what
    the mutant touches is recompiled) and run the mutant's tests there."""
    with tempfile.TemporaryDirectory(prefix="bonsai-mutant-") as top:
        top = Path(top)
        tmp = top / "repo"
        shutil.copytree(base, tmp, symlinks=True)
        if (base.parent / "shared").exists():
            (top / "shared").symlink_to((base.parent / "shared").resolve())
        apply(mutant, tmp / "src")
        t0 = time.perf_counter()
        try:
            out = pytest_in(tmp, mutant.tests, timeout)
        except subprocess.TimeoutExpired:
            return "caught (timeout)", time.perf_counter() - t0, ""
        seconds = time.perf_counter() - t0
        lines = (out.stdout + out.stderr).strip().splitlines()
        failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
        if out.returncode == 0:
            return "SURVIVED", seconds, "\n".join(lines[-2:])
        if out.returncode == 1 and failed:
            return "caught", seconds, failed[0][:160]
        return f"error (pytest exit {out.returncode})", seconds, "\n".join(lines[-4:])


def baseline(tmp: Path, test_sets, timeout: int) -> list[str]:
    """Run every test file the mutants use, once, on the unmutated copy ``tmp`` (which compiles its
    kernel caches): a mutant only counts as caught by tests that pass without it. Returns what
    fails."""
    files = sorted({f for tests in test_sets for f in tests})
    env = dict(os.environ, PYTHONPATH=str(tmp / "src"))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *files], cwd=tmp,
                         env=env, capture_output=True, text=True, timeout=timeout * 4)
    if out.returncode == 0:
        return []
    lines = (out.stdout + out.stderr).strip().splitlines()
    return [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))] or lines[-3:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-k", action="append", default=[], help="run mutants whose name contains this word")
    ap.add_argument("--file", action="append", default=[], help="run mutants of the files whose path (under "
                    "src/bonsai_bvh) contains this string, e.g. --file traversal/")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--timeout", type=int, default=1800, help="seconds per mutant (a hang counts as caught)")
    ap.add_argument("--source", default="HEAD", help="the commit to mutate (default HEAD), or 'worktree' for the "
                    "working tree as it is")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if (not args.k or any(k in m.name for k in args.k))
              and (not args.file or any(p in m.file for p in args.file))]
    if args.list:
        for m in chosen:
            print(f"{m.name:45} {m.file:28} {'(equivalent) ' if m.equivalent else ''}{m.why}")
        return 0
    sets = sorted({tuple(m.tests) for m in chosen if not m.equivalent})
    survivors, errors = [], []
    stale = []
    for m in chosen:  # every mutant must still apply to the source, before anything long runs
        with tempfile.TemporaryDirectory(prefix="bonsai-mutant-check-") as top:
            tmp = Path(top)
            for part in Path(m.file).parents:
                (tmp / "bonsai_bvh" / part).mkdir(parents=True, exist_ok=True)
            text = subprocess.run(["git", "-C", str(ROOT), "show", f"{args.source}:src/bonsai_bvh/{m.file}"],
                                  capture_output=True, text=True).stdout if args.source != "worktree" else \
                (ROOT / "src" / "bonsai_bvh" / m.file).read_text()
            (tmp / "bonsai_bvh" / m.file).write_text(text)
            try:
                apply(m, tmp)
            except (RuntimeError, SyntaxError) as exc:
                stale.append(f"{m.name}: {exc}")
    if stale:
        print("stale mutants (update tests/mutation/mutants.py):\n  " + "\n  ".join(stale))
        return 2
    with tempfile.TemporaryDirectory(prefix="bonsai-mutant-base-") as top:
        base = make_copy(Path(top), args.source)
        t0 = time.perf_counter()
        bad = baseline(base, sets, args.timeout)
        print(f"baseline: {len(sets)} test sets pass on the unmutated copy ({time.perf_counter() - t0:.0f} s)"
              if not bad else "", flush=True)
        if bad:
            print("the unmutated copy fails these tests, so no mutant can be judged by them:\n  " + "\n  ".join(bad))
            return 2
        for m in chosen:
            if m.equivalent:
                print(f"{'skipped (equivalent)':22} {m.name}")
                continue
            verdict, seconds, tail = run_one(m, args.timeout, base)
            print(f"{verdict:22} {seconds:6.0f} s  {m.name}  [{m.file}]", flush=True)
            if verdict == "caught":
                print(f"    by {tail}")
            elif verdict == "SURVIVED":
                survivors.append(m.name)
                print("    " + tail.replace("\n", "\n    "))
            elif verdict.startswith("error"):
                errors.append(m.name)
                print("    " + tail.replace("\n", "\n    "))
    ran = sum(not m.equivalent for m in chosen)
    print(f"\n{ran - len(survivors) - len(errors)} of {ran} mutants caught; survivors: {survivors or 'none'}; "
          f"errors: {errors or 'none'}")
    return 1 if survivors or errors else 0


if __name__ == "__main__":
    sys.exit(main())
