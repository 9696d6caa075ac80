"""Does averaging the design criterion over a prior make a design robust to gains not known in advance?

For each body (the paper's subject, then random bodies of ``studies/design_validation.py``'s
``bodies()``), two designs of ``--budget`` seconds targeted at the two passive stiffnesses
(``objective="targeted"``, ``margin=0``): one for the nominal subject alone (``prior=1``) and
one averaged over the subject and ``--members - 1`` bodies and gain sets drawn within
``--spread`` (``prior=--members``). Each design is then evaluated, as one whole sequence
(``dipfit.design.predict``, the whole-trial fit with the gains shared), on ``--draws`` fresh
members of the same prior drawn with another seed: bodies and gains neither design saw. The
targeted criterion is the sum of the two stiffnesses' squared relative standard errors (smaller
is better). Per body and design: the nominal subject's own criterion, and the mean, median and
worst over the fresh draws; and the ratio of the prior design's to the nominal design's.

A fresh member whose twin does not complete a design's protocol counts as an infinite criterion
(and is reported as such).

Writes into ``--out``: ``design_prior.csv`` (a row per body, design and member: the nominal
subject is member -1), ``design_prior_summary.csv`` (a row per body and design),
``design_prior_steps.csv`` (the designs' steps) and ``summary.md`` (with, draw by draw, the
median ratio of the two designs' criteria and the draws on which the prior's design is better).

Run: ``python studies/design_prior.py [--bodies 2] [--members 8] [--draws 20] [--out study-design-prior]``;
``--quick`` (the paper's subject, 3 members, 3 draws, 3 frequencies) for a smoke run;
``--summarise`` rewrites summary.md from the tables already in ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit import DIP, ClosedLoop
from dipfit.controller import GAIN_NAMES
from dipfit.design import DEFAULT_AMPLITUDES, optimal_design, predict, prior_members
from dipfit.errors import DesignError

#: The gains the designs target.
TARGETED = ("stiffness_ankle", "stiffness_hip")
#: Seed of the designs' own prior (optimal_design's default) and of the fresh draws they are judged on.
DESIGN_SEED = 0
FRESH_SEED = 2027


def bodies(count: int) -> list[dict]:
    """The paper's subject and random bodies: studies/design_validation.py's ``bodies``."""
    path = Path(__file__).resolve().parent / "design_validation.py"
    spec = importlib.util.spec_from_file_location("design_validation", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.bodies(count)


def targeted(loop, protocol, gains, noise) -> float:
    """The sum of the targeted gains' squared relative standard errors of ``protocol`` for one member
    (inf where its twin does not complete the protocol or a stiffness is not identifiable)."""
    try:
        pooled = predict(loop, protocol, gains=gains, noise=noise, shared=GAIN_NAMES).pooled()
    except DesignError:
        return np.inf
    relative = pooled.set_index("parameter").relative_se
    return float(sum(relative[name] ** 2 for name in TARGETED))


def run(out: Path, cases: list[dict], *, members: int, draws: int, spread: float, budget: float,
        frequencies=None, amplitudes=DEFAULT_AMPLITUDES) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    out.mkdir(parents=True, exist_ok=True)
    rows, summary_rows, step_rows = [], [], []
    started = time.perf_counter()
    for case in cases:
        loop = ClosedLoop(DIP(case["body"]), case["gains"])
        gains, noise = loop.gains, case["noise"]
        fresh = prior_members(loop, gains, draws + 1, spread, FRESH_SEED)[1:]
        designs = {}
        for prior in (1, members):
            def progress(done, total, message, prior=prior, name=case["name"]):
                if done % 20 == 0 or done == total:
                    print(f"  {name}, prior {prior}: {done}/{total} candidates "
                          f"({time.perf_counter() - started:.0f} s)", flush=True)

            design = optimal_design(loop, budget=budget, objective="targeted", parameters=TARGETED, gains=gains,
                                    frequencies=frequencies, amplitudes=amplitudes, margin=0.0, noise=noise,
                                    prior=prior, spread=spread, seed=DESIGN_SEED, progress=progress)
            designs[prior] = design
            steps = ", ".join(f"{f:g} Hz x{p}" for f, p in zip(design.steps.frequency_hz, design.steps.periods,
                                                                  strict=True))
            print(f"{case['name']}: prior {prior} design in {design.seconds:.0f} s: {steps} at "
                  f"{design.protocol.amplitude:g} m ({design.protocol.duration:.0f} s)", flush=True)
            step_rows.extend({"body": case["name"], "prior": prior, **row}
                             for row in design.steps.to_dict("records"))
        for prior, design in designs.items():
            nominal = targeted(loop, design.protocol, gains, noise)
            rows.append({"body": case["name"], "prior": prior, "member": -1, "mass_kg": loop.dip.body.mass,
                         "criterion": nominal})
            values = []
            for k, (member, member_gains) in enumerate(fresh):
                value = targeted(member, design.protocol, member_gains, noise)
                values.append(value)
                rows.append({"body": case["name"], "prior": prior, "member": k, "mass_kg": member.dip.body.mass,
                             "criterion": value})
            values = np.array(values)
            summary_rows.append({"body": case["name"], "prior": prior, "duration_s": design.protocol.duration,
                                 "amplitude_m": design.protocol.amplitude, "steps": len(design.steps),
                                 "design_value": design.value, "nominal": nominal, "mean": float(np.mean(values)),
                                 "median": float(np.median(values)), "worst": float(np.max(values)),
                                 "infinite": int(np.sum(~np.isfinite(values)))})
            print(f"{case['name']}: prior {prior} design on the nominal subject {nominal:.4g}, on {draws} fresh "
                  f"draws mean {np.mean(values):.4g}, median {np.median(values):.4g}, worst {np.max(values):.4g} "
                  f"({time.perf_counter() - started:.0f} s)", flush=True)
    table, summary, steps = pd.DataFrame(rows), pd.DataFrame(summary_rows), pd.DataFrame(step_rows)
    table.to_csv(out / "design_prior.csv", index=False)
    summary.to_csv(out / "design_prior_summary.csv", index=False)
    steps.to_csv(out / "design_prior_steps.csv", index=False)
    return table, summary, steps


def paired(table: pd.DataFrame, members: int) -> pd.DataFrame:
    """Per body, over the fresh draws: the median of the per-draw ratio prior design / nominal design
    (an infinite criterion of the nominal design and a finite one of the prior's: ratio 0), the
    number of draws on which the prior design is the better, and each design's infinite criteria."""
    fresh = table[table.member >= 0].pivot_table(index=["body", "member"], columns="prior", values="criterion",
                                                 sort=False)
    ratio = fresh[members] / fresh[1]
    by_body = fresh.groupby(level="body", sort=False)
    return pd.DataFrame({"median_ratio": ratio.groupby(level="body", sort=False).median(),
                         "better": (fresh[members] < fresh[1]).groupby(level="body", sort=False).sum(),
                         "draws": ratio.groupby(level="body", sort=False).size(),
                         "infinite_nominal": by_body[1].apply(lambda v: int(np.sum(~np.isfinite(v)))),
                         "infinite_prior": by_body[members].apply(lambda v: int(np.sum(~np.isfinite(v))))})


def _ratio(a: float, b: float) -> str:
    if np.isfinite(a) and np.isfinite(b):
        return f"{a / b:.3f}"
    return "-" if not np.isfinite(a) else "0 (prior 1 infinite)"


def markdown(table: pd.DataFrame, summary: pd.DataFrame, steps: pd.DataFrame, *, members: int, draws: int,
             spread: float, budget: float) -> str:
    lines = [f"# Designs for gains not known in advance ({budget:g} s, targeted at the stiffnesses)", "",
             f"The criterion: the sum of the two stiffnesses' squared relative standard errors (smaller is better), "
             f"predicted for the design run as one sequence. `prior 1`: designed for the nominal subject; "
             f"`prior {members}`: averaged over the subject and {members - 1} bodies and gains within "
             f"{spread:.0%}. Judged on {draws} fresh draws of the same prior that neither design saw.", "",
             "| body | design | nominal subject | fresh mean | fresh median | fresh worst |",
             "|---|---|---|---|---|---|"]
    for body, group in summary.groupby("body", sort=False):
        group = group.set_index("prior")
        for prior, row in group.iterrows():
            lines.append(f"| {body} | prior {prior} | {row.nominal:.3g} | {row['mean']:.3g} | {row['median']:.3g} | "
                         f"{row.worst:.3g} |")
        cells = [_ratio(group.loc[members, k], group.loc[1, k]) for k in ("nominal", "mean", "median", "worst")]
        lines.append(f"| {body} | ratio prior {members} / prior 1 | {' | '.join(cells)} |")
    pairs = paired(table, members)
    lines += ["", f"Draw by draw (the same fresh members for both designs): the prior {members} design over the "
              "nominal one (infinite: a stiffness not identifiable on that draw, or its twin fell).", "",
              "| body | median ratio | draws where the prior design is better | infinite, prior 1 | infinite, "
              f"prior {members} |", "|---|---|---|---|---|"]
    for body, row in pairs.iterrows():
        lines.append(f"| {body} | {row.median_ratio:.3f} | {int(row.better)} of {int(row.draws)} | "
                     f"{int(row.infinite_nominal)} | {int(row.infinite_prior)} |")
    lines += ["", "## The designs", "", "| body | design | steps (frequency x periods) | amplitude [m] | "
              "duration [s] |", "|---|---|---|---|---|"]
    for (body, prior), group in steps.groupby(["body", "prior"], sort=False):
        text = ", ".join(f"{f:g} Hz x{p}" for f, p in zip(group.frequency_hz, group.periods, strict=True))
        lines.append(f"| {body} | prior {prior} | {text} | {group.amplitude_m.iloc[0]:g} | "
                     f"{group.duration_s.sum():.0f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bodies", type=int, default=2, help="the paper's subject and BODIES - 1 random bodies")
    parser.add_argument("--skip", type=int, default=0, help="leave out the first SKIP of the bodies (to run the "
                                                              "others in another folder)")
    parser.add_argument("--members", type=int, default=8, help="members of the robust design's prior")
    parser.add_argument("--draws", type=int, default=20, help="fresh members each design is judged on")
    parser.add_argument("--spread", type=float, default=0.25)
    parser.add_argument("--budget", type=float, default=200.0)
    parser.add_argument("--amplitudes", default=",".join(f"{a:g}" for a in DEFAULT_AMPLITUDES))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--summarise", action="store_true", help="write summary.md from --out's tables only")
    parser.add_argument("--out", default="study-design-prior")
    args = parser.parse_args()
    amplitudes = tuple(float(a) for a in args.amplitudes.split(","))
    frequencies = None
    if args.quick:
        args.bodies, args.members, args.draws, args.budget = 1, 3, 3, 40.0
        frequencies, amplitudes = (0.2, 0.3, 0.4), (0.08,)
    out = Path(args.out)
    if args.summarise:
        table, summary, steps = (pd.read_csv(out / f"design_prior{name}.csv") for name in ("", "_summary", "_steps"))
        args.members = int(summary.prior.max())
        args.draws = int(table.member.max()) + 1
    else:
        table, summary, steps = run(out, bodies(args.bodies)[args.skip :], members=args.members, draws=args.draws,
                                    spread=args.spread, budget=args.budget, frequencies=frequencies,
                                    amplitudes=amplitudes)
    text = markdown(table, summary, steps, members=args.members, draws=args.draws, spread=args.spread,
                    budget=args.budget)
    (out / "summary.md").write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
