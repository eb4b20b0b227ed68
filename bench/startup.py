"""Benchmark: how long the cheap commands spend importing, as a user starts them.

    .venv/bin/python bench/startup.py [--repeat 5]

Each command runs ``--repeat`` times in a fresh interpreter under ``python -X importtime``; the
figure is the sum of the top-level cumulative import times (every module the process loads,
Python's own start-up modules included), beside the whole process's wall time and its CPU time
(user + system). A bare ``python -c pass`` is timed the same way as the floor. ``tdbm db
upgrade`` is timed twice: on a database already at head (the fast path of app/revision.py, what a
deployment's every start does) and on a new file per run (Alembic migrates it). Medians and
ranges are printed with the load average: other jobs on the machine inflate the wall and import
times, much less the CPU time, which is what the process costs on an idle core. Figures go in
a dated docs/results file, linked from docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The entry point exactly as the `tdbm` script calls it.
ENTRY = "import sys; from app.cli import main; sys.argv[0] = 'tdbm'; sys.exit(main())"
COMMANDS = (
    ("tdbm --help", ["--help"]),
    ("tdbm serve --help", ["serve", "--help"]),
    ("tdbm db upgrade", ["db", "upgrade"]),  # at head after the first run: the fast path
    ("tdbm features --help", ["features", "--help"]),
)
#: Timed with a new database file per run, so Alembic really migrates it.
FRESH = ("tdbm db upgrade, new db", ["db", "upgrade"])
LINE = re.compile(r"import time:\s+\d+ \|\s+(\d+) \| (\s*)\S")


def import_seconds(stderr: str) -> float:
    """Sum of the cumulative times of the top-level imports in ``-X importtime`` output [s]."""
    total = 0
    for line in stderr.splitlines():
        m = LINE.match(line)
        if m and len(m.group(2)) == 0:
            total += int(m.group(1))
    return total / 1e6


def child_cpu_seconds() -> float:
    """User + system CPU time of every child process waited for so far [s]."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(args: list[str], env: dict[str, str], code: str = ENTRY) -> tuple[float, float, float]:
    """(import seconds, wall seconds, CPU seconds) of one fresh process."""
    cpu0 = child_cpu_seconds()
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code, *args],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{args} failed ({done.returncode}): {done.stderr[-2000:]}")
    return import_seconds(done.stderr), wall, child_cpu_seconds() - cpu0


def _fmt(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} s ({min(values):.3f}–{max(values):.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="tdbm-startup-") as tmp:
        env = {**os.environ, "TDBM_DATABASE_URL": f"sqlite:///{Path(tmp) / 'startup.db'}"}
        rows = [("python -c pass", [], "pass"), *((n, a, ENTRY) for n, a in COMMANDS)]
        print(f"{'command':<22}{'imports, median (range)':>28}{'process wall':>28}{'CPU':>28}")
        measure(["db", "upgrade"], env)  # the at-head rows then time the no-op they claim
        for name, argv, code in rows:
            runs = [measure(argv, env, code) for _ in range(args.repeat)]
            imports, walls, cpus = ([r[i] for r in runs] for i in range(3))
            print(f"{name:<22}{_fmt(imports):>28}{_fmt(walls):>28}{_fmt(cpus):>28}")
        name, argv = FRESH
        runs = [
            measure(argv, {**env, "TDBM_DATABASE_URL": f"sqlite:///{Path(tmp) / f'new{i}.db'}"})
            for i in range(args.repeat)
        ]
        imports, walls, cpus = ([r[i] for r in runs] for i in range(3))
        print(f"{name:<22}{_fmt(imports):>28}{_fmt(walls):>28}{_fmt(cpus):>28}")
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
