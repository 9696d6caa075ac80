"""Benchmark of dipfit.design: predicted standard errors of the paper's protocol, and an optimal design.

In one process, warm (the compiled code cached, each call run once first), medians of
``--repeats`` runs:

1. the baseline: one simulation of the paper's stepped protocol (``simulate``, 436 s of motion);
2. ``predict`` of the paper's protocol for the paper's subject (whole-trial, the take-over timed):
   target at most 2 s;
3. ``predict`` of the same with a 6 Hz low-pass noise model;
4. ``optimal_design`` of a 400 s protocol (15 candidate frequencies, 4 amplitudes, up to 20
   periods): target at most 2 min (run once; ``--no-design`` leaves it out).

Each line gives the median wall time and its ratio to the baseline measured here, with the load
average and the CPU steal of the run. Nothing is asserted. Run from the project root:
``python benchmarks/bench_design.py``.
"""

from __future__ import annotations

import argparse
import os
import time

from _host import Steal, median_time

import dipfit as dp
from dipfit.design import Noise, optimal_design, predict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-design", action="store_true", help="leave the 400 s optimal design out")
    args = parser.parse_args()
    loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()))
    protocol = dp.stepped()
    with Steal() as steal:
        base = median_time(lambda: dp.simulate(loop, protocol), args.repeats, warm=True)
        white = median_time(lambda: predict(loop, protocol), args.repeats, warm=True)
        lowpass = median_time(lambda: predict(loop, protocol, noise=Noise(0.1, lowpass_hz=6.0)), args.repeats,
                              warm=True)
        design = None
        if not args.no_design:
            start = time.perf_counter()
            optimal_design(loop, budget=400)
            design = time.perf_counter() - start
    print(f"load average {os.getloadavg()[0]:.2f}, {steal}")
    print(f"baseline: simulate the paper's protocol          {base:7.3f} s")
    print(f"predict, paper's protocol, white noise (<= 2 s)  {white:7.3f} s  ({white / base:5.1f} x baseline)")
    print(f"predict, paper's protocol, 6 Hz low-pass         {lowpass:7.3f} s  ({lowpass / base:5.1f} x baseline)")
    if design is not None:
        print(f"optimal_design, 400 s (<= 120 s)                 {design:7.1f} s  ({design / base:5.0f} x baseline)")


if __name__ == "__main__":
    main()
