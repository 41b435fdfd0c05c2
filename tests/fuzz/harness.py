"""Running fuzz cases and classifying what happened.

An :class:`Outcome` is ``"ok"`` (a valid result that passed the fuzzer's checks), ``"refused"``
(the library raised one of its documented errors) or ``"finding"`` (anything else: an
undocumented exception, a result that breaks an invariant, a file read outside its folder, a
worker killed by a signal or the memory cap, a case over the timeout). Findings are what the
fuzzers exist to report; the test suite asserts there are none.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import resource
import shutil
import tempfile
import time
import traceback
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Case:
    """One fuzz case: files to write (relative path -> bytes, or ``("symlink", target)``), the
    file to open, keyword arguments, and labels for the report."""

    files: dict
    entry: str
    kwargs: dict = field(default_factory=dict)
    kind: str = ""  # the seed format or tree
    mutation: str = ""  # what was done to it


@dataclass
class Outcome:
    verdict: str  # "ok", "refused" or "finding"
    detail: str = ""
    seconds: float = 0.0
    peak_mb: float = 0.0


def pick(rng, seq):
    """One element of ``seq`` (any types, unlike ``Generator.choice``), as is."""
    seq = list(seq)
    return seq[int(rng.integers(len(seq)))]


def write_case(case: Case, folder: Path) -> Path:
    """Write the case's files under ``folder``; returns the entry's path."""
    for rel, data in case.files.items():
        p = folder / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, tuple) and data[0] == "symlink":
            if p.is_symlink() or p.exists():
                p.unlink()
            p.symlink_to(data[1])
        else:
            p.write_bytes(data)
    return folder / case.entry


def finding(exc: BaseException) -> Outcome:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
    return Outcome("finding", f"{type(exc).__name__}{where}: {str(exc)[:300]}")


# ------------------------------------------------------------------------------ worker side


def _peak_reset() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")  # reset the peak resident set (VmHWM)
    except OSError:
        pass


def _peak_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def run_one(module, seed: int, index: int, root: Path) -> Outcome:
    """Make and run one case in a fresh folder under ``root`` (in this process)."""
    folder = Path(tempfile.mkdtemp(prefix=f"{index}-", dir=root))
    try:
        case = module.make_case(seed, index)
        base = _rss_mb()
        _peak_reset()
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            try:
                out = module.run_case(case, folder)
            except Exception as exc:  # noqa: BLE001 - a fuzzer's own bug is a finding too
                out = finding(exc)
        out.seconds = time.perf_counter() - t0
        ours = [w for w in caught if issubclass(w.category, RuntimeWarning) and "bonsai_bvh" in str(w.filename)]
        if ours and out.verdict != "finding":  # an overflow or a cast of NaN inside the library: undefined values
            w = ours[0]
            out = Outcome("finding", f"RuntimeWarning at {Path(w.filename).name}:{w.lineno}: {w.message} "
                                     f"(then {out.verdict}: {out.detail[:80]})")
        out.peak_mb = max(0.0, _peak_mb() - base)
        return out
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _worker(name: str, seed: int, memory_mb: int, conn) -> None:
    if memory_mb:
        resource.setrlimit(resource.RLIMIT_AS, (memory_mb << 20, memory_mb << 20))
    module = _module(name)
    root = Path(tempfile.mkdtemp(prefix=f"fuzz-{name}-"))
    try:
        if hasattr(module, "warm_up"):
            module.warm_up()
        conn.send("ready")
        while True:
            index = conn.recv()
            if index is None:
                break
            out = run_one(module, seed, index, root)
            conn.send((out.verdict, out.detail, out.seconds, out.peak_mb))
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _module(name: str):
    from . import FUZZERS

    return FUZZERS[name]


# ------------------------------------------------------------------------------ driver


def run(name: str, n_cases: int, seed: int = 0, *, isolate: bool = False, timeout: float = 60.0,
        memory_mb: int = 0, minutes: float | None = None, out_dir: Path | None = None, start: int = 0,
        progress=None) -> dict:
    """Run cases ``start .. start + n_cases - 1`` of fuzzer ``name``; returns the report (a dict).

    ``isolate``: in a worker process (spawned) with ``RLIMIT_AS`` of ``memory_mb`` (0: none),
    restarted after a crash or a case over ``timeout`` seconds. ``minutes`` stops early. Cases
    that give findings are written to ``out_dir/<name>/<index>/`` with ``case.json``.
    """
    module = _module(name)
    counts: Counter = Counter()
    by_kind: Counter = Counter()
    findings: list[dict] = []
    slowest: list[tuple[float, int, str]] = []
    peaks: list[tuple[float, int, str]] = []
    deadline = time.monotonic() + 60 * minutes if minutes else None
    worker = conn = None
    ctx = mp.get_context("spawn")

    def spawn():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(name, seed, memory_mb, child), daemon=True)
        proc.start()
        child.close()
        if not parent.poll(600):
            raise RuntimeError("the fuzz worker did not start")
        parent.recv()
        return proc, parent

    root = Path(tempfile.mkdtemp(prefix=f"fuzz-{name}-"))
    done = 0
    try:
        for index in range(start, start + n_cases):
            if deadline is not None and time.monotonic() > deadline:
                break
            try:
                case = module.make_case(seed, index)
            except Exception as exc:  # noqa: BLE001 - a generator bug: report it, go on
                case = Case({}, "", kind="generator", mutation="error")
                counts["finding"] += 1
                findings.append({"index": index, "kind": "generator", "mutation": "error", "detail": finding(exc).detail,
                                 "kwargs": {}})
                continue
            label = f"{case.kind}/{case.mutation}"
            if not isolate:
                out = run_one(module, seed, index, root)
            else:
                if worker is None:
                    worker, conn = spawn()
                conn.send(index)
                if conn.poll(timeout):
                    try:
                        verdict, detail, seconds, peak = conn.recv()
                        out = Outcome(verdict, detail, seconds, peak)
                    except EOFError:
                        out = None
                else:
                    worker.kill()
                    worker.join()
                    worker = None
                    out = Outcome("finding", f"timeout: over {timeout:.0f} s", timeout)
                if out is None:
                    worker.join()
                    code = worker.exitcode
                    worker = None
                    out = Outcome("finding", f"worker died (exit code {code}: a crash, or the {memory_mb} MB cap)")
            done += 1
            counts[out.verdict] += 1
            by_kind[f"{label} {out.verdict}"] += 1
            slowest = sorted(slowest + [(out.seconds, index, label)], reverse=True)[:5]
            peaks = sorted(peaks + [(out.peak_mb, index, label)], reverse=True)[:5]
            if out.verdict == "finding":
                findings.append({"index": index, "kind": case.kind, "mutation": case.mutation, "detail": out.detail,
                                 "kwargs": {k: str(v) for k, v in case.kwargs.items()}})
                if out_dir is not None:
                    _keep(case, Path(out_dir) / name / str(index), out)
            if progress is not None:
                progress(done, counts)
    finally:
        if worker is not None:
            conn.send(None)
            worker.join(10)
            if worker.is_alive():
                worker.kill()
        shutil.rmtree(root, ignore_errors=True)
    return {"fuzzer": name, "seed": seed, "cases": done, "outcomes": dict(counts), "by_kind": dict(sorted(by_kind.items())),
            "findings": findings, "slowest_seconds": slowest, "largest_peak_mb": peaks}


def _keep(case: Case, folder: Path, out: Outcome) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    write_case(case, folder / "files")
    info = {"entry": case.entry, "kwargs": {k: str(v) for k, v in case.kwargs.items()}, "kind": case.kind,
            "mutation": case.mutation, "detail": out.detail}
    (folder / "case.json").write_text(json.dumps(info, indent=2))


def summary(report: dict) -> str:
    lines = [f"{report['fuzzer']}: {report['cases']} cases (seed {report['seed']}): "
             + ", ".join(f"{k} {v}" for k, v in sorted(report["outcomes"].items()))]
    kinds = Counter()
    for key, n in report["by_kind"].items():
        kinds[key.split("/")[0]] += n
    lines.append("  by seed: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    muts = Counter()
    for key, n in report["by_kind"].items():
        for m in key.split("/", 1)[1].rsplit(" ", 1)[0].split("+"):
            muts[m] += n
    lines.append("  by mutation: " + ", ".join(f"{k} {v}" for k, v in sorted(muts.items())))
    lines.append("  slowest: " + ", ".join(f"#{i} {lab} {s:.2f}s" for s, i, lab in report["slowest_seconds"]))
    lines.append("  largest peak: " + ", ".join(f"#{i} {lab} {m:.0f}MB" for m, i, lab in report["largest_peak_mb"]))
    for f in report["findings"][:20]:
        lines.append(f"  FINDING #{f['index']} {f['kind']}/{f['mutation']}: {f['detail']}")
    return "\n".join(lines)
