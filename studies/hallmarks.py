"""The hallmarks study in full: `python studies/hallmarks.py [--quick] [--out DIR] [--noise-sd F] [--trials N]`
(see dipfit.studies.hallmarks): critical fluctuations, relaxation, switching and multistability of the
noisy model on three bodies; ``--noise-sd`` (a fraction of m g h) and ``--correlation-time`` [s] set
another noise than the study's default (0.002, 0.1 s)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipfit.noise import MotorNoise
from dipfit.studies import study_hallmarks

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("study-hallmarks"))
    parser.add_argument("--noise-sd", type=float, default=0.002, help="torque SD as a fraction of m g h")
    parser.add_argument("--correlation-time", type=float, default=0.1, help="the torque noise's correlation time [s]")
    parser.add_argument("--trials", type=int, default=None, help="trials per ensemble (default 40; 4 with --quick)")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    noise = MotorNoise.coloured(args.noise_sd, args.correlation_time)
    print(study_hallmarks(args.out, quick=args.quick, noise=noise, trials=args.trials, jobs=args.jobs).to_string())
