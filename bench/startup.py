"""Benchmark: how long the cheap commands spend importing, as a user starts them.

    .venv/bin/python bench/startup.py [--repeat 5]

Each command runs ``--repeat`` times in a fresh interpreter under ``python -X importtime``; the
figure is the sum of the top-level cumulative import times (every module the process loads,
Python's own start-up modules included), beside the whole process's wall time. A bare
``python -c pass`` is timed the same way as the floor. Medians and ranges are printed with the
load average, since other jobs on the machine inflate both. Figures go in the README.
"""

from __future__ import annotations

import argparse
import os
import re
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
    ("tdbm db upgrade", ["db", "upgrade"]),
    ("tdbm features --help", ["features", "--help"]),
)
LINE = re.compile(r"import time:\s+\d+ \|\s+(\d+) \| (\s*)\S")


def import_seconds(stderr: str) -> float:
    """Sum of the cumulative times of the top-level imports in ``-X importtime`` output [s]."""
    total = 0
    for line in stderr.splitlines():
        m = LINE.match(line)
        if m and len(m.group(2)) == 0:
            total += int(m.group(1))
    return total / 1e6


def measure(args: list[str], env: dict[str, str], code: str = ENTRY) -> tuple[float, float]:
    """(import seconds, wall seconds) of one fresh process."""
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
    return import_seconds(done.stderr), wall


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
        print(f"{'command':<24}{'imports, median (range)':>30}{'process wall':>30}")
        for name, argv, code in rows:
            runs = [measure(argv, env, code) for _ in range(args.repeat)]
            imports = [r[0] for r in runs]
            walls = [r[1] for r in runs]
            print(f"{name:<24}{_fmt(imports):>30}{_fmt(walls):>30}")
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
