"""Benchmark of the everyday commands, whole process, warm cache (issue 13's targets).

Each command runs as a subprocess, ``--repeats`` times after one warm-up run (which fills the
compile cache and Python's bytecode cache: ``PYTHONDONTWRITEBYTECODE`` is removed from the
commands' environment, as in a user's shell); the median wall time is printed with its ratio to
the baseline measured in the same run: a bare interpreter that imports numpy
(``python -c "import numpy"``), the floor of any Python command line here.

1. ``dipfit --help``: target at most 0.3 s.
2. ``dipfit simulate --out DIR`` (the paper's stepped protocol, 436 s of motion, both figures):
   target at most 1.2 s.
3. ``dipfit demo --out DIR`` (analysis, fit of the shipped reference subject, four simulations,
   every figure): target at most 60 s. ``--no-demo`` leaves it out (about a minute a run).

Nothing is asserted. Run from the project root: ``python benchmarks/bench_everyday.py``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _host import Steal

#: The commands run as a user's shell runs them: Python caches the modules' bytecode (a sandbox or CI
#: that sets PYTHONDONTWRITEBYTECODE recompiles every module edited since its cache on each run,
#: 0.1-0.2 s of a one-second command). The warm-up run writes the cache.
ENVIRONMENT = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def timed_run(args: list[str], repeats: int, cwd: Path, clean: Path | None = None, env=None) -> float:
    """Median wall time [s] of ``repeats`` runs of ``args`` (after one warm-up run)."""
    times = []
    for k in range(repeats + 1):
        if clean is not None:
            shutil.rmtree(clean, ignore_errors=True)
        start = time.perf_counter()
        result = subprocess.run(args, cwd=cwd, capture_output=True, text=True,
                                env=ENVIRONMENT if env is None else env)
        elapsed = time.perf_counter() - start
        if result.returncode != 0:
            raise SystemExit(f"{' '.join(args)} failed: {result.stderr.strip()}")
        if k:
            times.append(elapsed)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-demo", action="store_true", help="leave the demo out")
    args = parser.parse_args()
    dipfit = [sys.executable, "-m", "dipfit.cli"]
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; medians of {args.repeats} runs")
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        floor = timed_run([sys.executable, "-c", "import numpy"], args.repeats, work)
        print(f"baseline: python -c 'import numpy' {floor:.2f} s")
        rows = [("dipfit --help", [*dipfit, "--help"], None, 0.3),
                ("dipfit simulate", [*dipfit, "simulate", "--out", "sim"], work / "sim", 1.2)]
        if not args.no_demo:
            rows.append(("dipfit demo", [*dipfit, "demo", "--out", "demo"], work / "demo", 60.0))
        for k, (name, command, out, target) in enumerate(rows, start=1):
            repeats = 1 if name == "dipfit demo" else args.repeats
            seconds = timed_run(command, repeats, work, clean=out)
            verdict = "meets" if seconds <= target else "MISSES"
            print(f"{k}. {name}: {seconds:.2f} s, {seconds / floor:.1f} x the baseline; target <= {target:g} s "
                  f"({verdict})")
            if name == "dipfit simulate" and "PYTHONDONTWRITEBYTECODE" in os.environ:
                uncached = timed_run(command, repeats, work, clean=out, env=dict(os.environ))
                print(f"   the same with this environment's PYTHONDONTWRITEBYTECODE: {uncached:.2f} s "
                      "(the edited modules compiled on every run)")


if __name__ == "__main__":
    with Steal() as steal:
        main()
    print(f"{steal} (the hypervisor's share of this machine's CPU time: other guests on its cores)")
