"""The long fuzz profile: every reader fed many damaged files (truncated, bit-flipped, ...).

Run: ``.venv/bin/python experiments/benchmarks/fuzz_readers.py [--cases 10000] [--only NAME]
[--seed 0] [--jobs 2]``. The targets, mutations and contracts are those of
``tests/test_fuzz.py`` (the short profile in ``make test``); here the cases come from a seeded
generator, so a run is reproducible. Per reader it prints the cases, the valid results, the
labkit errors, the crashes (any other exception, or the process dying, e.g. a segfault in a
library) and the silent garbage (a result that breaks the reader's contract), then the first
few failing cases. Exit code 1 on any crash or garbage.

Each reader runs in its own child process; a child that dies is restarted after the case that
killed it, which is counted as a crash.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def worker(name: str, start: int, stop: int, seed: int, status: Path) -> None:
    """Run cases ``start .. stop-1`` of one reader; append one JSON line a failing case and a
    summary line to stdout; write the case in progress to ``status`` (for a segfault)."""
    sys.path.insert(0, str(REPO))
    from tests.test_fuzz import KINDS, TARGETS, Garbage, corpus, mutate, prepare, run_case

    warnings.simplefilter("ignore")
    target = TARGETS[name]
    with tempfile.TemporaryDirectory() as tmp:
        others = corpus(Path(tmp) / "corpus")
        path, valid = prepare(target, Path(tmp) / "case")
        counts = {"valid": 0, "labkit_error": 0, "crash": 0, "garbage": 0}
        for i in range(start, stop):
            kind = KINDS[i % len(KINDS)]
            case_seed = seed * 1_000_003 + i
            status.write_text(json.dumps({"case": i, "kind": kind, "seed": case_seed,
                                          "counts": counts}))  # fmt: skip
            damaged = mutate(valid, kind, case_seed, others)
            try:
                counts[run_case(target, path, valid, damaged)] += 1
            except Garbage as exc:
                counts["garbage"] += 1
                _report(i, kind, case_seed, "garbage", str(exc))
            except Exception as exc:  # noqa: BLE001 - a crash is what we count
                path.write_bytes(valid)
                counts["crash"] += 1
                tb = traceback.extract_tb(exc.__traceback__)[-1]
                where = f"{Path(tb.filename).name}:{tb.lineno}"
                _report(i, kind, case_seed, "crash", f"{type(exc).__name__} at {where}: {exc}")
        print(json.dumps({"summary": counts}), flush=True)


def _report(i: int, kind: str, seed: int, what: str, msg: str) -> None:
    print(json.dumps({"case": i, "kind": kind, "seed": seed, what: msg[:300]}), flush=True)


def run_reader(name: str, cases: int, seed: int) -> tuple[dict[str, int], list[dict]]:
    """All cases of one reader in child processes (restarted after a case that kills one)."""
    counts = {"cases": cases, "valid": 0, "labkit_error": 0, "crash": 0, "garbage": 0}
    failures: list[dict] = []
    start = 0
    with tempfile.TemporaryDirectory() as tmp:
        status = Path(tmp) / "status"
        while start < cases:
            cmd = [sys.executable, __file__, "--worker", name, "--start", str(start),
                   "--stop", str(cases), "--seed", str(seed), "--status", str(status)]  # fmt: skip
            res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 text=True, errors="replace", cwd=REPO)  # fmt: skip
            for line in res.stdout.splitlines():
                if not line.startswith("{"):
                    continue
                d = json.loads(line)
                if "summary" in d:
                    for k, v in d["summary"].items():
                        counts[k] += v
                else:
                    failures.append(d)
            if res.returncode == 0:
                break
            died = json.loads(status.read_text())  # the case that killed the child
            for k, v in died.pop("counts").items():
                counts[k] += v
            counts["crash"] += 1
            failures.append({**died, "crash": f"the process died (exit {res.returncode})"})
            start = died["case"] + 1
    return counts, failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", type=int, default=10_000, help="cases per reader")
    ap.add_argument("--only", action="append", help="run only this reader (repeatable)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2)))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--start", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--stop", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--status", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker, args.start, args.stop, args.seed, args.status)
        return 0
    sys.path.insert(0, str(REPO))
    from tests.test_fuzz import TARGETS

    names = args.only or list(TARGETS)
    unknown = sorted(set(names) - set(TARGETS))
    if unknown:
        ap.error(f"unknown reader(s) {unknown}; known: {sorted(TARGETS)}")
    with ThreadPoolExecutor(args.jobs) as pool:
        results = dict(zip(names, pool.map(lambda n: run_reader(n, args.cases, args.seed),
                                           names), strict=True))  # fmt: skip
    cols = ("cases", "valid", "labkit_error", "crash", "garbage")
    print(f"{'reader':<18}" + "".join(f"{c:>14}" for c in cols))
    bad = 0
    for name, (counts, _) in results.items():
        print(f"{name:<18}" + "".join(f"{counts[c]:>14}" for c in cols))
        bad += counts["crash"] + counts["garbage"]
    for name, (_, failures) in results.items():
        for f in failures[:5]:
            print(f"  {name}: {json.dumps(f)}")
    print(f"total crashes + garbage: {bad} (seed {args.seed}, {args.cases} cases per reader)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
