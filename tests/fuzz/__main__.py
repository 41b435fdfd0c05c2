"""``python -m tests.fuzz NAME ...``: run a fuzzer at length (see ``tests/fuzz/__init__.py``).

Examples (from the repository root)::

    python -m tests.fuzz mesh --cases 20000                # isolated worker, memory cap, timeout
    python -m tests.fuzz npz --cases 5000 --seed 3
    python -m tests.fuzz all --minutes 30 --out fuzz-out   # every fuzzer, 30 minutes each
    python -m tests.fuzz mesh --replay 1234                # one case, in this process, verbose

Findings are printed, written with their files to ``--out`` (default ``fuzz-out/``), and the
full report to ``--out/<name>.json``; the exit status is 1 when there is any finding.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from . import FUZZERS, harness


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("name", choices=[*FUZZERS, "all"], help="which fuzzer")
    p.add_argument("--cases", type=int, default=2000, help="cases per fuzzer (default 2000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", type=int, default=0, help="first case index")
    p.add_argument("--minutes", type=float, default=None, help="stop each fuzzer after this long")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds a case may take (default 60)")
    p.add_argument("--memory", type=int, default=6144, help="address-space cap of the worker in MB (0: none)")
    p.add_argument("--in-process", action="store_true", help="no worker: faster, but a crash stops the run")
    p.add_argument("--out", default="fuzz-out", help="folder for findings and reports")
    p.add_argument("--replay", type=int, default=None, help="run case REPLAY alone, here, and print its outcome")
    a = p.parse_args(argv)
    names = list(FUZZERS) if a.name == "all" else [a.name]
    if a.replay is not None:
        import tempfile

        for name in names:
            with tempfile.TemporaryDirectory() as tmp:
                case = FUZZERS[name].make_case(a.seed, a.replay)
                print(f"{name} #{a.replay}: {case.kind}/{case.mutation} {case.kwargs}")
                out = harness.run_one(FUZZERS[name], a.seed, a.replay, Path(tmp))
                print(f"  {out.verdict} in {out.seconds:.2f} s, peak +{out.peak_mb:.0f} MB: {out.detail}")
        return 0
    bad = 0
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        t0 = time.monotonic()

        def progress(done, counts, _t0=t0, _name=name):
            if done % 250 == 0:
                print(f"  {_name}: {done} cases, {dict(counts)}, {time.monotonic() - _t0:.0f} s", flush=True)

        report = harness.run(name, a.cases, a.seed, isolate=not a.in_process, timeout=a.timeout, memory_mb=a.memory,
                             minutes=a.minutes, out_dir=out_dir, start=a.start, progress=progress)
        report["seconds"] = round(time.monotonic() - t0, 1)
        (out_dir / f"{name}.json").write_text(json.dumps(report, indent=1, default=str))
        print(harness.summary(report) + f"\n  ({report['seconds']} s)", flush=True)
        bad += len(report["findings"])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
