"""Benchmark of the delayed simulation (history buffer) against the undelayed one.

Measured in one process, paper's subject, on the paper's stepped protocol (436 s of motion)
with the saturation off (with it on, a delay of 50 ms or more falls at the switch:
docs/studies.md, "Sensorimotor delay"):

1. Speed: the warm integration call (``Simulation.integrate``) with ``delay`` 0.1 s against the
   same loop with no delay, medians of ``--repeats`` runs; the ratio.
2. Accuracy of the interpolated history: max |q - q_ref| of the default 100 Hz run (3 RK4 steps a
   sample, the delayed state interpolated between samples 10 ms apart) against a 1 kHz reference
   with the same delay (the protocol's frequency changes on the 100 Hz grid for both), for a
   delay that is a whole number of samples (0.1 s) and one that is not (0.105 s).

Nothing is asserted; figures are printed with the ratios. Run from the project root:
``python benchmarks/bench_delay.py`` (about a minute).
"""

from __future__ import annotations

import argparse

import numpy as np
from _host import median_time

import dipfit
from dipfit.controller import ClosedLoop
from dipfit.protocols import stepped
from dipfit.simulation import Simulation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    loop = ClosedLoop(dipfit.DIP(dipfit.Body.paper_subject()), saturation=False)
    protocol = stepped().aligned(0.01)  # its frequency changes on the 100 Hz grid, which 1 kHz keeps
    plain = Simulation(loop, protocol)
    delayed = Simulation(loop.variant(delay=0.1), protocol)
    plain.integrate(), delayed.integrate()  # warm: compiled and loaded
    t_plain = median_time(plain.integrate, args.repeats)
    t_delayed = median_time(delayed.integrate, args.repeats)
    print(f"integrate, 436 s stepped protocol: no delay {t_plain:.3f} s, delay 0.1 s {t_delayed:.3f} s "
          f"(ratio {t_delayed / t_plain:.2f}), medians of {args.repeats}")
    for delay in (0.1, 0.105):
        run = Simulation(loop.variant(delay=delay), protocol).integrate()[0]
        reference = Simulation(loop.variant(delay=delay), protocol, sample_rate=1000.0, substeps=1).integrate()[0]
        error = np.abs(run[:2] - reference[:2, ::10]).max()
        print(f"delay {delay} s: max |q - q_ref| = {error:.2e} rad (100 Hz, 3 sub-steps, against 1 kHz)")


if __name__ == "__main__":
    main()
