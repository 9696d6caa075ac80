"""Calibration of the identification on saturated twins: random bodies, lab rates, many noise seeds.

The standard errors of ``dipfit.fitting.fit`` are checked on twins with known gains: the paper's
whole stepped protocol is simulated once per body with the saturation and the take-over, then for
each noise seed white noise is added to the angles, the trial goes through the lab's file path
(``write_trial`` with the time column rounded to 6 decimals, as a lab export writes it, then
``read_trial``) and is fitted by the default ``fit(trial)`` (saturation on). Over the parameters
flagged ``ok``, z = (estimate - truth) / standard error should be standard normal.

Two sets of cases (``--cases``):

- ``random`` (default): bodies the project was not tuned to, drawn from a seeded generator
  (``--body-seed``; body i from its own stream, so the first bodies of a longer run are those of a
  shorter one): the three tables (``winter``, ``deleva``, ``deleva-female``) in turn, mass
  48-110 kg, a height within 1.50-1.95 m and a BMI within 17-32, a foot of 0.20-0.30 m within
  0.135-0.170 of the height, gains within 25 % of the body's defaults (redrawn while the twin
  falls) and 0.10-0.15 deg of white noise. Body i gets combination i (modulo 6) of the lab
  sampling rates 100, 120 and 200 Hz (simulated at that rate with an RK4 step of at most 3.3 ms)
  x raw angles or a 6 Hz 4th-order Butterworth low-pass (``dipfit.metrics.butterworth``) of the
  noisy angles; six bodies cover the six combinations once.
- ``reference``: the earlier study's two bodies (the 68 kg subject of the issue with its gains,
  an 85 kg de Leva subject with gains 10-20 % away from its defaults) at 100 Hz with 0.1 deg of
  white noise, each body its own noise stream (``default_rng([NOISE_SEED, body, seed])``), the
  time column as ``write_table`` writes it: ``--cases reference --seeds 20`` reproduces the table
  of docs/fit.md section 5.

Writes into ``--out``: ``fit_calibration.csv`` (a row per trial, step and parameter, rewritten
after every trial), ``fit_calibration_summary.csv`` and ``summary.md`` (per combination, or per
body for the reference cases, and over all, with the acceptance targets beside the overall line:
0 ok parameters beyond 4 SE, at most 0.5 % beyond 3 SE, RMS z within 0.8-1.3).

Run: ``python studies/fit_calibration.py [--seeds 5] [--jobs 1] [--out study-fit-calibration]``
(six bodies x five seeds, about an hour on this 2-core machine); ``--quick`` (two bodies, one
seed), ``--bodies N`` and ``--steps 0.3,0.35`` for smoke runs; ``--markdown`` prints the summary
as the markdown table for docs/fit.md.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit import DIP, Body, ClosedLoop, Gains, stepped
from dipfit.controller import GAIN_NAMES
from dipfit.fitting import fit
from dipfit.io import read_trial, write_trial
from dipfit.metrics import butterworth
from dipfit.simulation import simulate

#: Entropy of the noise streams: the reference cases' body b, seed s draws from
#: default_rng([NOISE_SEED, b, s]) (as the study always did); random body b from
#: default_rng([NOISE_SEED, RANDOM_STREAM, body_seed, b, s]).
NOISE_SEED = 1000
RANDOM_STREAM = 1
#: Default entropy of the random bodies: body i draws from default_rng([BODY_SEED, i]).
BODY_SEED = 2025
TABLES = ("winter", "deleva", "deleva-female")
RATES = (100.0, 120.0, 200.0)
#: The combinations of rate and low-pass, in the order the random bodies take them.
COMBINATIONS = [(rate, lowpass) for rate in RATES for lowpass in (False, True)]
LOWPASS_HZ = 6.0
#: Longest RK4 step of the twins' simulation [s] (the default step at 100 Hz).
MAX_STEP = 1 / 300
#: How often a body's gains are redrawn while its twin falls before the study gives up.
REDRAWS = 50
#: Acceptance targets over all trials.
TARGET_BEYOND_4 = 0
TARGET_BEYOND_3_PERCENT = 0.5
TARGET_RMS = (0.8, 1.3)


def substeps_for(rate: float) -> int:
    """RK4 steps per sample so that the step is at most ``MAX_STEP`` (3 at 100 and 120 Hz, 2 at 200 Hz)."""
    return max(1, math.ceil(round(1 / (rate * MAX_STEP), 9)))


def reference_cases() -> list[dict]:
    """The earlier study's two bodies, at 100 Hz, raw angles, 0.1 deg of noise."""
    body68 = Body.from_anthropometrics(68, 1.72, foot_length=0.25)
    body85 = Body.from_anthropometrics(85, 1.85, foot_length=0.27, table="deleva")
    bodies = [
        ("68 kg", body68, "winter", Gains(kp=(2600, 3600), kd=(500, 720), stiffness=(950, 240), damping=(55, 22))),
        ("85 kg", body85, "deleva", Gains.from_vector(Gains.default_for(body85).to_vector()
                                                      * [0.85, 1.2, 1.1, 0.9, 0.9, 1.15, 1.2, 0.8])),
    ]
    return [{"body": name, "index": b, "table": table, "body_obj": body, "mass": body.mass, "height": body.height,
             "foot": body.foot.length, "truth": truth, "rate": 100.0,
             "substeps": substeps_for(100.0), "lowpass": False, "noise_deg": 0.1, "round_time": False,
             "entropy": [NOISE_SEED, b]} for b, (name, body, table, truth) in enumerate(bodies)]


def draw_body(i: int, body_seed: int = BODY_SEED) -> dict:
    """Random body ``i``: its table, mass, height, foot, noise and gains, its twin standing.

    Every draw comes from ``default_rng([body_seed, i])``, so body i does not depend on how many
    bodies are drawn, nor on how often another body's gains had to be redrawn.
    """
    rng = np.random.default_rng([body_seed, i])
    table = TABLES[i % len(TABLES)]
    rate, lowpass = COMBINATIONS[i % len(COMBINATIONS)]
    mass = float(rng.uniform(48, 110))
    low, high = max(1.50, math.sqrt(mass / 32)), min(1.95, math.sqrt(mass / 17))  # BMI 17-32
    height = float(rng.uniform(low, high))
    foot = float(rng.uniform(max(0.20, 0.135 * height), min(0.30, 0.170 * height)))
    noise_deg = float(rng.uniform(0.10, 0.15))
    mass, height, foot = round(mass, 1), round(height, 3), round(foot, 3)
    body = Body.from_anthropometrics(mass, height, foot_length=foot, table=table)
    defaults = Gains.default_for(body).to_vector()
    substeps = substeps_for(rate)
    redraws = 0
    while True:
        truth = Gains.from_vector(defaults * rng.uniform(0.75, 1.25, 8))
        clean = simulate(ClosedLoop(DIP(body), truth), stepped(), sample_rate=rate, substeps=substeps)
        if not clean.fell:
            break
        redraws += 1
        if redraws == REDRAWS:
            raise SystemExit(f"body {i} ({table}, {mass:.1f} kg): the twin fell with {REDRAWS} draws of its gains")
    return {"body": f"body {i}", "index": i, "table": table, "body_obj": body, "mass": mass, "height": height,
            "foot": foot, "truth": truth, "rate": rate,
            "substeps": substeps, "lowpass": lowpass, "noise_deg": noise_deg, "round_time": True,
            "entropy": [NOISE_SEED, RANDOM_STREAM, body_seed, i], "redraws": redraws, "clean": clean}


def with_clean(case: dict) -> dict:
    """The case with its clean twin (simulated here unless the draw already did)."""
    if "clean" not in case:
        case["clean"] = simulate(ClosedLoop(DIP(case["body_obj"]), case["truth"]), stepped(),
                                 sample_rate=case["rate"], substeps=case["substeps"])
        if case["clean"].fell:
            raise SystemExit(f"{case['body']}: the twin fell ({case['clean'].message})")
    case["data"] = case.pop("clean").to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    return case


def describe(case: dict) -> str:
    return (f"{case['body']} ({case['table']}, {case['mass']:g} kg, {case['height']:g} m, foot {case['foot']:g} m, "
            f"{case['rate']:g} Hz x{case['substeps']}, {'6 Hz low-pass' if case['lowpass'] else 'raw'}, "
            f"noise {case['noise_deg']:.3f} deg)")


def run_trial(case: dict, seed: int, folder: Path, steps=None) -> list[dict]:
    """One noise seed of one case: noise (and the low-pass), through the files, the fit; its rows."""
    data = case["data"].copy()
    rng = np.random.default_rng([*case["entropy"], seed])
    # A column at a time, ankle first: the reference cases' noise as the study always drew it.
    angles = np.column_stack([data[column].to_numpy() + rng.normal(0, np.radians(case["noise_deg"]), len(data))
                              for column in ("ankle_rad", "hip_rad")])
    if case["lowpass"]:
        angles = butterworth(angles, LOWPASS_HZ, case["rate"])
    data[["ankle_rad", "hip_rad"]] = angles
    if case["round_time"]:
        data["time_s"] = data["time_s"].round(6)
    body = case["body_obj"]
    path = folder / f"twin_{case['body'].replace(' ', '')}_{seed}.csv"
    subject = {"id": "twin", "mass_kg": body.mass, "height_m": body.height, "foot_length_m": body.foot.length}
    write_trial(path, data, subject=subject, sampling_rate=case["rate"], source="SYNTHETIC twin", body=body)
    try:
        started = time.perf_counter()
        table = fit(read_trial(path), steps=steps)
        seconds = time.perf_counter() - started
    finally:
        path.unlink(missing_ok=True)
        path.with_suffix(".json").unlink(missing_ok=True)
    truth = case["truth"].to_vector()
    notes = "; ".join(table.notes)
    rows = []
    for result in table.results:
        estimate = result.gains.to_vector() if result.success else np.full(8, np.nan)
        # z only where the standard error is finite (an undetermined parameter's inf gives no z).
        se = np.where(np.isfinite(result.se[:8]), result.se[:8], np.nan) if result.success else np.full(8, np.nan)
        quadratic = (np.asarray(result.extra["quadratic_se"], float)[:8] if result.success
                     and "quadratic_se" in result.extra else np.full(8, np.nan))
        checked = result.success and result.extra.get("profile_ratio") is not None
        for j, parameter in enumerate(GAIN_NAMES):
            ratio = result.extra["profile_ratio"] if checked else None
            rows.append({
                "body": case["body"], "table": case["table"], "mass": case["mass"], "height": case["height"],
                "foot": case["foot"], "rate": case["rate"], "lowpass": case["lowpass"], "seed": seed,
                "frequency": result.frequency, "parameter": parameter, "flag": result.flags[parameter],
                "estimate": estimate[j], "truth": truth[j], "se": result.se[j] if result.success else np.nan,
                "z": (estimate[j] - truth[j]) / se[j],
                "mode": table.mode, "seconds": seconds,
                "success": result.success, "status": result.status, "noise_deg": case["noise_deg"],
                "substeps": case["substeps"],
                # The profile check: its widening, whether it probed the parameter (ok before it),
                # and z with the quadratic standard error from before the check.
                "widening": result.extra["profile_widening"][j] if checked else np.nan,
                "probed": bool(ratio is not None and np.isfinite(ratio[j]).any()),
                "z_quadratic": ((estimate[j] - truth[j]) / quadratic[j]
                                if ratio is not None and np.isfinite(ratio[j]).any() else np.nan),
                "notes": notes,
            })
    return rows


def run(out: Path, cases: list[dict], seeds: int, *, jobs: int = 1, steps=None) -> pd.DataFrame:
    """Every case x seed, ``jobs`` trials at a time; the CSV rewritten after each trial."""
    out.mkdir(parents=True, exist_ok=True)
    folder = out / "trials"
    folder.mkdir(exist_ok=True)
    tasks = [(case, seed) for case in cases for seed in range(seeds)]
    started = time.perf_counter()
    rows = []
    if jobs == 1:
        finished = ((case, seed, run_trial(case, seed, folder, steps)) for case, seed in tasks)
    else:
        from joblib import Parallel, delayed

        def task(case, seed):
            return case, seed, run_trial(case, seed, folder, steps)

        finished = Parallel(n_jobs=jobs, return_as="generator_unordered")(
            delayed(task)(case, seed) for case, seed in tasks)
    for k, (case, seed, trial_rows) in enumerate(finished, start=1):
        rows += trial_rows
        trial = pd.DataFrame(trial_rows)
        fitted = trial.groupby("frequency").success.first()
        ok = int((trial.success & (trial.flag == "ok")).sum())
        note = f"; {trial.notes.iloc[0]}" if trial.notes.iloc[0] else ""
        print(f"[{k}/{len(tasks)}] {case['body']} ({case['table']}, {case['rate']:g} Hz, "
              f"{'low-pass' if case['lowpass'] else 'raw'}) seed {seed}: {int(fitted.sum())}/{len(fitted)} steps, "
              f"{ok} ok, max |z| {np.nanmax(np.abs(trial.z[trial.flag == 'ok']), initial=0):.2f}, "
              f"{trial['mode'].iloc[0]}, {trial.seconds.iloc[0]:.0f} s; elapsed {time.perf_counter() - started:.0f} s"
              f"{note}", flush=True)
        pd.DataFrame(rows).to_csv(out / "fit_calibration.csv", index=False)
    try:
        folder.rmdir()
    except OSError:
        pass
    return pd.DataFrame(rows)


def _z_figures(z: np.ndarray, params: int, suffix: str = "") -> dict:
    z = z[np.isfinite(z)]
    return {f"ok{suffix}": int(z.size), f"ok_percent{suffix}": 100 * z.size / params if params else np.nan,
            f"rms_z{suffix}": float(np.sqrt(np.mean(z**2))) if z.size else np.nan,
            f"beyond_3{suffix}": int(np.sum(np.abs(z) > 3)),
            f"beyond_3_percent{suffix}": 100 * np.mean(np.abs(z) > 3) if z.size else np.nan,
            f"beyond_4{suffix}": int(np.sum(np.abs(z) > 4)),
            f"beyond_4_percent{suffix}": 100 * np.mean(np.abs(z) > 4) if z.size else np.nan,
            f"max_abs_z{suffix}": float(np.abs(z).max()) if z.size else np.nan}


def summary(table: pd.DataFrame, by: str = "combination") -> pd.DataFrame:
    """Per group (``combination``: rate and low-pass; ``body``) and over all: trials, steps fitted,
    the parameters ok (count and share of all fitted steps' parameters), the RMS and largest |z|
    of the ok ones, how many lie beyond 3 and 4 standard errors, the median seconds per trial and
    the share of trials fitted whole-trial; and the same over the parameters the profile check
    probed with their quadratic standard errors (``_quadratic``: the fits without the check)."""
    table = table.copy()
    table["combination"] = [f"{rate:g} Hz, {'6 Hz low-pass' if lowpass else 'raw'}"
                            for rate, lowpass in zip(table.rate, table.lowpass, strict=True)]
    if by == "combination":
        groups = [(group.combination.iloc[0], group) for _, group in table.groupby(["rate", "lowpass"])]
    else:
        groups = list(table.groupby("body", sort=False))
    rows = []
    for name, group in [*groups, ("all", table)]:
        trials = group.groupby(["body", "seed"])
        steps = group.drop_duplicates(["body", "seed", "frequency"])
        ok = group[group.success & (group.flag == "ok")]
        probed = group[group.success & group.probed]
        labels = group.drop_duplicates("body")
        bodies = ", ".join(f"{b} ({t}, {m:.0f} kg, {h:.2f} m)" for b, t, m, h in
                           zip(labels.body, labels.table, labels.mass, labels.height, strict=True))
        row = {"group": name, "bodies": bodies, "trials": trials.ngroups,
               "steps": len(steps), "steps_fitted": int(steps.success.sum()),
               "steps_fitted_min": int(steps.groupby(["body", "seed"]).success.sum().min())}
        row.update(_z_figures(ok.z.to_numpy(float), 8 * row["steps"]))
        row.update(_z_figures(probed.z_quadratic.to_numpy(float), 8 * row["steps"], "_quadratic"))
        row["seconds_median"] = float(trials.seconds.first().median())
        row["whole_trial_percent"] = 100 * float((trials["mode"].first() == "whole-trial").mean())
        rows.append(row)
    return pd.DataFrame(rows)


def targets(overall: pd.Series) -> str:
    """The acceptance targets beside the overall figures, each met or missed."""
    checks = [
        (f"ok beyond 4 SE: {overall.beyond_4} (target {TARGET_BEYOND_4})", overall.beyond_4 <= TARGET_BEYOND_4),
        (f"beyond 3 SE: {overall.beyond_3_percent:.2f} % (target at most {TARGET_BEYOND_3_PERCENT} %)",
         overall.beyond_3_percent <= TARGET_BEYOND_3_PERCENT),
        (f"RMS z: {overall.rms_z:.2f} (target {TARGET_RMS[0]}-{TARGET_RMS[1]})",
         TARGET_RMS[0] <= overall.rms_z <= TARGET_RMS[1]),
    ]
    return "; ".join(f"{text} {'met' if met else 'MISSED'}" for text, met in checks)


def markdown(result: pd.DataFrame, by: str, command: str) -> str:
    """The summary as the markdown table of docs/fit.md, with the command and the targets."""
    head = by if by == "body" else "rate, angles"
    lines = [f"| {head} | bodies | trials | steps fitted | parameters `ok` | RMS z | beyond 3 SE | beyond 4 SE "
             "| largest abs z | s per trial (median) | whole-trial |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    def line(row, name, suffix=""):
        fitted = (f"{row.steps_fitted} of {row.steps}" if row.steps_fitted < row.steps
                  else f"{row.steps} of {row.steps}")
        return (f"| {name} | {row.bodies if name != 'all' and not suffix else ''} | {row.trials} | {fitted} "
                f"| {row[f'ok_percent{suffix}']:.1f} % ({row[f'ok{suffix}']:,}) | {row[f'rms_z{suffix}']:.2f} "
                f"| {row[f'beyond_3{suffix}']} ({row[f'beyond_3_percent{suffix}']:.2f} %) "
                f"| {row[f'beyond_4{suffix}']} ({row[f'beyond_4_percent{suffix}']:.2f} %) "
                f"| {row[f'max_abs_z{suffix}']:.1f} | {row.seconds_median:.0f} | {row.whole_trial_percent:.0f} % |")

    for _, row in result.iterrows():
        lines.append(line(row, row.group))
    overall = result.iloc[-1]
    lines.append(line(overall, "all, the same fits without the profile check", "_quadratic"))
    return "\n".join([*lines, "", f"Targets over all: {targets(overall)}.", "", f"(`{command}`)", ""])


def main(argv=None) -> None:
    import shlex
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", choices=("random", "reference"), default="random",
                        help="random bodies at lab rates (default), or the earlier study's two bodies at 100 Hz")
    parser.add_argument("--seeds", type=int, default=None, help="noise seeds per body (default 5; 1 with --quick)")
    parser.add_argument("--bodies", type=int, default=None,
                        help="random bodies (default 6, covering every rate x low-pass once; 2 with --quick)")
    parser.add_argument("--body-seed", type=int, default=BODY_SEED, help="entropy of the random bodies")
    parser.add_argument("--steps", type=lambda text: [float(f) for f in text.split(",")], default=None,
                        help="only these steps [Hz], comma-separated (smoke runs)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="trials run in parallel (joblib); the fits fork themselves, so keep 1 on 2 cores")
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 bodies (the reference: both), 1 seed")
    parser.add_argument("--markdown", action="store_true", help="print the summary as markdown (summary.md anyway)")
    parser.add_argument("--out", type=Path, default=Path("study-fit-calibration"))
    args = parser.parse_args(argv)
    seeds = args.seeds if args.seeds is not None else (1 if args.quick else 5)
    if seeds < 1 or args.jobs < 1 or (args.bodies is not None and args.bodies < 1):
        parser.error("--seeds, --bodies and --jobs must be at least 1")
    started = time.perf_counter()
    if args.cases == "reference":
        cases = reference_cases()[:args.bodies]
    else:
        cases = [draw_body(i, args.body_seed) for i in range(args.bodies or (2 if args.quick else 6))]
    for case in cases:
        with_clean(case)
        redraws = f", gains redrawn {case['redraws']} times" if case.get("redraws") else ""
        print(f"{describe(case)}: truth {np.round(case['truth'].to_vector(), 1).tolist()}{redraws}", flush=True)
    by = "body" if args.cases == "reference" else "combination"
    result = summary(run(args.out, cases, seeds, jobs=args.jobs, steps=args.steps), by)
    result.to_csv(args.out / "fit_calibration_summary.csv", index=False)
    command = "python studies/fit_calibration.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    text = markdown(result, by, command.strip())
    (args.out / "summary.md").write_text(text)
    print()
    if args.markdown:
        print(text)
    else:
        columns = ["group", "trials", "steps", "steps_fitted", "ok", "ok_percent", "rms_z", "beyond_3",
                   "beyond_3_percent", "beyond_4", "beyond_4_percent", "max_abs_z", "seconds_median",
                   "whole_trial_percent"]
        print(result[columns].to_string(index=False, float_format=lambda v: f"{v:.2f}"))
        print(f"targets over all: {targets(result.iloc[-1])}")
    print(f"{len(result) - 1} groups, {time.perf_counter() - started:.0f} s; wrote {args.out}/fit_calibration.csv, "
          f"fit_calibration_summary.csv, summary.md")


if __name__ == "__main__":
    main()
