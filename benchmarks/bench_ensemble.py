"""Benchmark of noisy ensembles: 100 noisy trials of the paper's stepped protocol (436 s of motion each).

Measured in one process, paper's subject, default closed loop (saturation and take-over on):

1. Baseline: one deterministic run, ``simulate(loop, stepped())`` warm (its integrator built and
   loaded), median of ``--repeats`` calls.
2. dipfit: ``simulate_ensemble(loop, stepped(), noise=..., n=100)`` warm (the noisy integrator
   built once before), median of ``--repeats`` calls, on ``--jobs`` threads (default all cores),
   and on one thread for the speed-up of the threads. Target: at most 60 s for the 100 trials.

Printed: each median, the ensemble's time over the deterministic run's (per trial and in all), the
load average and the CPU steal; nothing is asserted. Run from the project root:
``python benchmarks/bench_ensemble.py`` (a few minutes), ``--quick`` for 10 trials of a 28 s protocol.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from _host import Steal

import dipfit as dp


def timed(fn, repeats: int = 1) -> tuple[float, object]:
    """(median wall time [s] of ``repeats`` calls, last result)."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 trials of a 28 s stepped protocol")
    parser.add_argument("--repeats", type=int, default=3, help="calls per median (default 3)")
    parser.add_argument("--jobs", type=int, default=None, help="threads (default all cores)")
    parser.add_argument("--serial", action="store_true", help="also time the ensemble on one thread")
    args = parser.parse_args()
    loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()))
    protocol = dp.stepped([0.2, 0.6], periods=7) if args.quick else dp.stepped()
    n = 10 if args.quick else 100
    noise = dp.MotorNoise.coloured(0.005, 0.1)  # SD 0.5 % of m g h (3.6 N m), 0.1 s
    start = time.perf_counter()
    dp.simulate(loop, protocol)
    dp.simulate_ensemble(loop, protocol, noise=noise, n=1, seed=0)
    print(f"build (both integrators, compiled or from the cache): {time.perf_counter() - start:.2f} s")
    with Steal() as steal:
        t_one, run = timed(lambda: dp.simulate(loop, protocol), args.repeats)
        t_ens, ens = timed(lambda: dp.simulate_ensemble(loop, protocol, noise=noise, n=n, seed=1, jobs=args.jobs),
                           args.repeats)
        t_serial = None
        if args.serial:
            t_serial, _ = timed(lambda: dp.simulate_ensemble(loop, protocol, noise=noise, n=n, seed=1, jobs=1),
                                args.repeats)
    print(f"protocol {protocol.kind}, {protocol.duration:.0f} s of motion; noise {noise.describe()}")
    print(f"one deterministic run (simulate):      {t_one:8.3f} s  ({run.message})")
    print(f"{n} noisy trials (simulate_ensemble):  {t_ens:8.3f} s  ({int(ens.fell.sum())} fell)"
          f"  target <= 60 s for 100")
    print(f"ratio ensemble / one run:              {t_ens / t_one:8.1f}  (per trial {t_ens / t_one / n:.2f})")
    if t_serial is not None:
        print(f"{n} trials on one thread:               {t_serial:8.3f} s  (threads' speed-up {t_serial / t_ens:.2f})")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {steal}")


if __name__ == "__main__":
    main()
