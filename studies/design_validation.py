"""Validation of dipfit.design's predicted standard errors against fits of noisy twins.

For each body (the paper's subject and two bodies drawn from a seeded generator, bodies the
project does not contain), a short stepped protocol is simulated once with the body's gains; the
design predicts the standard error of every gain at every step (``dipfit.design.predict``, the
same fit mode); then for each noise seed the noise of the body's noise model is added to the
angles (white, or white then a 6 Hz low-pass as motion capture filters) and the trial is fitted
by ``dipfit.fitting.fit``. Per body, step and gain over the seeds where the fit calls the gain
``ok``: the median of the fitted standard errors and the standard deviation of the estimates,
each against the prediction. The acceptance window is 0.8-1.25; with 20 seeds the spread's own
sampling error is about 16 % (its 90 % interval for a true ratio of 1 is printed beside it), so
a spread ratio outside the window is not by itself a disagreement.

Writes into ``--out``: ``design_validation.csv`` (a row per body, seed, step and gain),
``design_validation_summary.csv`` (a row per body, step and gain) and ``summary.md``.

Run: ``python studies/design_validation.py [--seeds 20] [--out study-design-validation]``;
``--quick`` (one body, 4 seeds) for a smoke run; ``--mode whole-trial`` for the whole-trial fit;
``--frequencies 0.2,0.5 --periods 6`` (the default) sets the protocol.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit import DIP, Body, ClosedLoop, Gains, stepped
from dipfit.controller import GAIN_NAMES
from dipfit.design import Noise, predict
from dipfit.fitting import fit
from dipfit.io.trial import Trial
from dipfit.metrics import butterworth
from dipfit.simulation import simulate

#: Entropy of the random bodies and of the noise streams.
BODY_SEED = 2612
NOISE_SEED = 26
WINDOW = (0.8, 1.25)


def bodies(count: int) -> list[dict]:
    """The paper's subject (0.1 deg white noise), then random bodies: mass 50-100 kg, gains
    within 20 % of their defaults; the second random body's noise low-passed at 6 Hz."""
    cases = [{"name": "paper subject", "body": Body.paper_subject(), "gains": None, "noise": Noise(0.1)}]
    rng = np.random.default_rng(BODY_SEED)
    tables = ("deleva-female", "deleva")
    for i in range(count - 1):
        mass = float(rng.uniform(50, 100))
        height = float(np.clip(np.sqrt(mass / rng.uniform(19, 27)), 1.5, 1.95))
        body = Body.from_anthropometrics(round(mass, 1), round(height, 3), foot_length=round(0.15 * height, 3),
                                         table=tables[i % 2])
        gains = Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.8, 1.2, 8))
        noise = Noise(float(rng.uniform(0.08, 0.15)), 6.0 if i % 2 else None)
        cases.append({"name": f"random body {i + 1} ({body.mass:g} kg, {body.height:g} m)", "body": body,
                      "gains": gains, "noise": noise})
    return cases


def run(out: Path, cases: list[dict], seeds: int, frequencies, periods: float, mode: str) -> pd.DataFrame:
    out.mkdir(parents=True, exist_ok=True)
    protocol = stepped(frequencies, periods=periods)
    rows, started = [], time.perf_counter()
    for b, case in enumerate(cases):
        loop = ClosedLoop(DIP(case["body"]), case["gains"])
        gains = loop.gains
        prediction = predict(loop, protocol, noise=case["noise"], mode=mode)
        at_fit = predict(loop, protocol, noise=case["noise"], mode=mode, at="fit").table
        at_fit = at_fit.set_index(["step", "parameter"])
        clean = simulate(loop, protocol)
        data = clean.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
        truth = gains.to_vector()
        predicted = prediction.table.set_index(["step", "parameter"])
        print(f"{case['name']}: predicted in {prediction.seconds:.2f} s ({case['noise'].describe()})", flush=True)
        for seed in range(seeds):
            rng = np.random.default_rng([NOISE_SEED, b, seed])
            noisy = data.copy()
            angles = data[["ankle_rad", "hip_rad"]].to_numpy() + rng.normal(0, np.radians(case["noise"].sd_deg),
                                                                           (len(data), 2))
            if case["noise"].lowpass_hz is not None:
                angles = butterworth(angles, case["noise"].lowpass_hz, 100.0, order=case["noise"].order)
            noisy[["ankle_rad", "hip_rad"]] = angles
            trial = Trial(Path(f"twin-{b}-{seed}"), noisy, case["body"], 100.0, "design validation twin")
            t0 = time.perf_counter()
            table = fit(trial, mode=mode, progress=False)
            seconds = time.perf_counter() - t0
            for k, result in enumerate(table.results):
                estimate = result.gains.to_vector() if result.success else np.full(8, np.nan)
                for j, name in enumerate(GAIN_NAMES):
                    p, q = predicted.loc[(k, name)], at_fit.loc[(k, name)]
                    rows.append({"body": case["name"], "seed": seed, "step": k, "frequency_hz": result.frequency,
                                 "parameter": name, "truth": truth[j], "estimate": estimate[j],
                                 "se_fit": result.se[j] if result.success else np.nan,
                                 "flag": result.flags[name], "se_predicted": p.se, "se_predicted_fit": q.se,
                                 "bias_predicted": q["at"] - truth[j],
                                 "flag_predicted": p.flag, "note_predicted": p.note, "mode": table.mode,
                                 "seconds": seconds})
            print(f"  seed {seed}: {sum(r.success for r in table.results)}/{len(table.results)} steps, {table.mode}, "
                  f"{seconds:.1f} s; elapsed {time.perf_counter() - started:.0f} s", flush=True)
            pd.DataFrame(rows).to_csv(out / "design_validation.csv", index=False)
    return pd.DataFrame(rows)


def summary(table: pd.DataFrame) -> pd.DataFrame:
    from scipy.stats import chi2

    out = []
    for (body, _step, name), group in table.groupby(["body", "step", "parameter"], sort=False):
        ok = group[group.flag == "ok"]
        n = len(ok)
        spread = float(np.std(ok.estimate, ddof=1)) if n > 2 else np.nan
        predicted = float(group.se_predicted.iloc[0])
        predicted_fit = float(group.se_predicted_fit.iloc[0])
        fitted = float(np.median(ok.se_fit)) if n else np.nan
        # 90 % interval of the spread ratio for a true ratio of 1 with n - 1 degrees of freedom.
        low, high = ((np.sqrt(chi2.ppf(0.05, n - 1) / (n - 1)), np.sqrt(chi2.ppf(0.95, n - 1) / (n - 1)))
                     if n > 2 else (np.nan, np.nan))
        out.append({"body": body, "frequency_hz": group.frequency_hz.iloc[0], "parameter": name,
                    "flag_predicted": group.flag_predicted.iloc[0], "ok_seeds": n, "seeds": len(group),
                    "se_predicted": predicted, "se_fit_median": fitted, "spread": spread,
                    "fit_over_predicted": fitted / predicted, "spread_over_predicted": spread / predicted,
                    "spread_interval_90": f"{low:.2f}-{high:.2f}",
                    "se_predicted_fit": predicted_fit, "fit_over_predicted_fit": fitted / predicted_fit,
                    "spread_over_predicted_fit": spread / predicted_fit,
                    "bias_over_predicted": float(group.bias_predicted.iloc[0]) / predicted,
                    "mean_error_over_predicted": float(np.mean(ok.estimate - ok.truth)) / predicted if n else np.nan,
                    "within_window": bool(WINDOW[0] <= fitted / predicted <= WINDOW[1]
                                          and WINDOW[0] <= spread / predicted <= WINDOW[1]),
                    "note_predicted": group.note_predicted.iloc[0]})
    return pd.DataFrame(out)


def markdown(result: pd.DataFrame, command: str) -> str:
    lines = [f"`{command}`", "",
             "| body | step [Hz] | gain | predicted | ok seeds | fitted SE / predicted | spread / predicted "
             "(90 % if 1) | at the twin's fit: fitted, spread | note |", "|---|---|---|---|---|---|---|---|---|"]
    for _, r in result.iterrows():
        note = r.note_predicted if isinstance(r.note_predicted, str) else ""
        lines.append(f"| {r.body} | {r.frequency_hz:.2f} | {r.parameter} | {r.se_predicted:.3g} "
                     f"({r.flag_predicted}) | {r.ok_seeds}/{r.seeds} | {r.fit_over_predicted:.2f} | "
                     f"{r.spread_over_predicted:.2f} ({r.spread_interval_90}) | {r.fit_over_predicted_fit:.2f}, "
                     f"{r.spread_over_predicted_fit:.2f} | {note} |")
    ok = result[result.flag_predicted == "ok"]
    fit_in = np.mean((ok.fit_over_predicted >= WINDOW[0]) & (ok.fit_over_predicted <= WINDOW[1]))
    spread_in = np.mean((ok.spread_over_predicted >= WINDOW[0]) & (ok.spread_over_predicted <= WINDOW[1]))
    fit_in_at = np.mean((ok.fit_over_predicted_fit >= WINDOW[0]) & (ok.fit_over_predicted_fit <= WINDOW[1]))
    spread_in_at = np.mean((ok.spread_over_predicted_fit >= WINDOW[0]) & (ok.spread_over_predicted_fit <= WINDOW[1]))
    lines += ["", f"Over the {len(ok)} step-gains predicted ok: fitted SE within {WINDOW[0]}-{WINDOW[1]} of the "
              f"prediction for {100 * fit_in:.0f} %, the spread for {100 * spread_in:.0f} %; median ratios "
              f"{np.nanmedian(ok.fit_over_predicted):.3f} (fitted) and {np.nanmedian(ok.spread_over_predicted):.3f} "
              f"(spread). Predicted at the noise-free twin's fit: {100 * fit_in_at:.0f} % and {100 * spread_in_at:.0f} "
              f"%; medians {np.nanmedian(ok.fit_over_predicted_fit):.3f} and "
              f"{np.nanmedian(ok.spread_over_predicted_fit):.3f}."]
    return "\n".join(lines)


def main(argv=None) -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=None, help="noise seeds per body (default 20; 4 with --quick)")
    parser.add_argument("--bodies", type=int, default=None, help="bodies (default 3; 1 with --quick)")
    parser.add_argument("--frequencies", default="0.2,0.5", help="the protocol's steps [Hz] (default 0.2,0.5)")
    parser.add_argument("--periods", type=float, default=6, help="periods per step (default 6)")
    parser.add_argument("--mode", choices=["per-step", "whole-trial"], default="per-step")
    parser.add_argument("--quick", action="store_true", help="one body, 4 seeds")
    parser.add_argument("--out", default="study-design-validation")
    args = parser.parse_args(argv)
    seeds = args.seeds or (4 if args.quick else 20)
    count = args.bodies or (1 if args.quick else 3)
    frequencies = [float(f) for f in args.frequencies.split(",")]
    out = Path(args.out)
    table = run(out, bodies(count), seeds, frequencies, args.periods, args.mode)
    result = summary(table)
    result.to_csv(out / "design_validation_summary.csv", index=False)
    text = markdown(result, "python studies/design_validation.py " + " ".join(sys.argv[1:] if argv is None else argv))
    (out / "summary.md").write_text(text + "\n", encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
