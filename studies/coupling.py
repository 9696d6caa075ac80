"""The coupling study in full: `python studies/coupling.py [--quick] [--twins N] [--jobs N] [--scheduler ADDRESS]`.

Linear per-step fits of twins with nonlinear passive joints (drift, coupling with kp and kd) and
the model selection between the linear model per step and the nonlinear ones shared by all
steps (dipfit.studies.coupling). 12 minutes with --jobs 2 on a 2-core machine (docs/studies.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dipfit.studies import study_coupling

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--twins", type=int, help="twins per family (default 10)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--scheduler", help="a Dask scheduler address, or 'local'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("study-coupling"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    table = study_coupling(args.out, quick=args.quick, twins=args.twins, jobs=args.jobs, scheduler=args.scheduler,
                           seed=args.seed)
    print(table.to_string())
