"""The energetics study in full: `python studies/energetics.py [--quick] [--jobs N] [--out DIR]`
(see dipfit.studies)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipfit.studies import study_energetics

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("study-energetics"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(study_energetics(args.out, quick=args.quick, jobs=args.jobs).to_string())
