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

Only the seeds fitted in the mode predicted count: a whole-trial fit may fall back to per-step fits
(the table's ``mode``), and the summary says how many did. The take-over event times likewise: the
predicted standard error of each (``Prediction.events``) against the median fitted one and the
spread of the fitted times (a whole-trial fit's own NLP's: its results' ``schedule``).

Writes into ``--out``: ``design_validation.csv`` (a row per body, seed, step and gain),
``design_validation_summary.csv`` (a row per body, step and gain), ``design_validation_events.csv``
(a row per body, seed and event), ``design_validation_events_summary.csv`` and ``summary.md``.

Run: ``python studies/design_validation.py [--seeds 20] [--out study-design-validation]``;
``--quick`` (one body, 4 seeds) for a smoke run; ``--mode whole-trial`` for the whole-trial fit,
with ``--shared`` all eight gains common to all steps (as the design's answers are computed);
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


def run(out: Path, cases: list[dict], seeds: int, frequencies, periods: float, mode: str,
        shared: tuple[str, ...] = ()) -> tuple[pd.DataFrame, pd.DataFrame]:
    out.mkdir(parents=True, exist_ok=True)
    protocol = stepped(frequencies, periods=periods)
    rows, event_rows, started = [], [], time.perf_counter()
    for b, case in enumerate(cases):
        loop = ClosedLoop(DIP(case["body"]), case["gains"])
        gains = loop.gains
        prediction = predict(loop, protocol, noise=case["noise"], mode=mode, shared=shared)
        twin_fit = predict(loop, protocol, noise=case["noise"], mode=mode, shared=shared, at="fit")
        at_fit = twin_fit.table.set_index(["step", "parameter"])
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
            table = fit(trial, mode=mode, shared=shared or None, progress=False)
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
                                 "mode_predicted": mode, "shared": bool(p.shared), "seconds": seconds})
            event_rows += _fitted_events(case["name"], seed, table, prediction.events, twin_fit.events, mode)
            print(f"  seed {seed}: {sum(r.success for r in table.results)}/{len(table.results)} steps, {table.mode}, "
                  f"{seconds:.1f} s; elapsed {time.perf_counter() - started:.0f} s", flush=True)
            pd.DataFrame(rows).to_csv(out / "design_validation.csv", index=False)
            pd.DataFrame(event_rows).to_csv(out / "design_validation_events.csv", index=False)
    return pd.DataFrame(rows), pd.DataFrame(event_rows)


def _fitted_events(body: str, seed: int, table, predicted: pd.DataFrame, predicted_fit: pd.DataFrame,
                   mode: str) -> list[dict]:
    """A row per predicted take-over event: the fitted time [s] and its fitted SE [s] of the event
    of the same kind nearest the twin's own take-over whose window holds it. A whole-trial fit's are its own NLP's (its
    results' ``schedule`` and ``event_se_s``); a per-step fit's the trial's schedule, each event
    with the smallest SE of the steps that timed it."""
    if table.mode == "whole-trial":
        first = table.results[0]
        schedule, event_se = first.extra.get("schedule"), dict(first.event_se_s)
    else:
        schedule, event_se = table.schedule, {}
        for result in table.results:
            for e, se in result.event_se_s.items():
                event_se[e] = min(se, event_se.get(e, np.inf))
    rows = []
    for i, p in enumerate(predicted.itertuples()):
        near = p.twin_time_s if np.isfinite(p.twin_time_s) else p.time_s
        # Per step, each step whose window reaches the event timed it at the twin's fit: the nearest.
        same = predicted_fit[predicted_fit.kind == p.kind]
        q = same.iloc[int(np.argmin(np.abs(same.time_s.to_numpy() - near)))]
        found = [(abs(ev.time - near), e, ev) for e, ev in enumerate(schedule.events if schedule else ())
                 if ev.kind == p.kind and ev.window[0] <= near <= ev.window[1]]
        _, e, ev = min(found, key=lambda t: t[0]) if found else (None, None, None)
        table_time = (table.schedule.events[e].time if e is not None and table.schedule is not None
                      and e < len(table.schedule.events) else np.nan)
        rows.append({"body": body, "seed": seed, "event": i, "kind": p.kind, "time_predicted_s": p.time_s,
                     "twin_time_s": p.twin_time_s, "time_predicted_fit_s": q.time_s, "note_predicted": p.note,
                     "se_predicted_s": p.se_s, "se_predicted_fit_s": q.se_s,
                     "time_s": ev.time if ev is not None else np.nan,
                     "se_fit_s": event_se.get(e, np.nan) if e is not None else np.nan,
                     "table_time_s": table_time, "on_window_edge": bool(
                         ev is not None and min(ev.time - ev.window[0], ev.window[1] - ev.time) < 1e-3),
                     "mode": table.mode, "mode_predicted": mode})
    return rows


def summary(table: pd.DataFrame) -> pd.DataFrame:
    from scipy.stats import chi2

    out = []
    if "shared" in table and table.shared.any():
        # A shared gain is one estimate (and one prediction) for all steps: one row, the steps' notes joined.
        notes = (table.drop_duplicates(["body", "step", "parameter"]).groupby(["body", "parameter"], sort=False)
                 .note_predicted.agg(lambda n: "; ".join(dict.fromkeys(x for x in n if isinstance(x, str) and x))))
        table = table[~table.shared | (table.step == 0)].copy()
        table["note_predicted"] = [notes.get((b, q), "") for b, q in zip(table.body, table.parameter, strict=True)]
        table.loc[table.shared, "frequency_hz"] = np.nan
    for (body, _step, name), group in table.groupby(["body", "step", "parameter"], sort=False):
        # Only the seeds fitted in the mode predicted (a whole-trial fit may fall back to per-step).
        mode = group["mode_predicted"].iloc[0] if "mode_predicted" in group else group["mode"].iloc[0]
        fallback = int(np.sum(group["mode"] != mode))
        group = group[group["mode"] == mode]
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
                    "fallback_seeds": fallback,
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


def event_summary(events: pd.DataFrame) -> pd.DataFrame:
    """Per body and predicted take-over event, over the seeds fitted in the mode predicted whose
    fit timed it: the median fitted SE of its time and the spread of the fitted times against the
    predicted SE (at the truth and at the noise-free twin's fit)."""
    from scipy.stats import chi2

    out = []
    if events.empty:
        return pd.DataFrame(out)
    for (body, _event), group in events.groupby(["body", "event"], sort=False):
        same = group[group["mode"] == group["mode_predicted"]]
        timed = same[np.isfinite(same.time_s)]
        n = len(timed)
        spread = float(np.std(timed.time_s, ddof=1)) if n > 2 else np.nan
        fitted = float(np.median(timed.se_fit_s)) if n else np.nan
        predicted, predicted_fit = float(group.se_predicted_s.iloc[0]), float(group.se_predicted_fit_s.iloc[0])
        low, high = ((np.sqrt(chi2.ppf(0.05, n - 1) / (n - 1)), np.sqrt(chi2.ppf(0.95, n - 1) / (n - 1)))
                     if n > 2 else (np.nan, np.nan))
        out.append({"body": body, "kind": group.kind.iloc[0], "time_predicted_s": group.time_predicted_s.iloc[0],
                    "twin_time_s": group.twin_time_s.iloc[0],
                    "time_predicted_fit_s": group.time_predicted_fit_s.iloc[0],
                    "note_predicted": group.note_predicted.iloc[0],
                    "timed_seeds": n, "seeds": len(same), "fallback_seeds": len(group) - len(same),
                    "on_window_edge": int(timed.on_window_edge.sum()),
                    "mean_time_s": float(np.mean(timed.time_s)) if n else np.nan,
                    "se_predicted_s": predicted, "se_fit_median_s": fitted, "spread_s": spread,
                    "fit_over_predicted": fitted / predicted, "spread_over_predicted": spread / predicted,
                    "spread_interval_90": f"{low:.2f}-{high:.2f}", "se_predicted_fit_s": predicted_fit,
                    "fit_over_predicted_fit": fitted / predicted_fit,
                    "spread_over_predicted_fit": spread / predicted_fit,
                    # GainTable.schedule against the whole-trial NLP's own fitted times.
                    "table_time_differs": int(np.sum(~np.isclose(timed.table_time_s, timed.time_s, atol=1e-6)))})
    return pd.DataFrame(out)


def markdown(result: pd.DataFrame, command: str, events: pd.DataFrame | None = None) -> str:
    lines = [f"`{command}`", "",
             "| body | step [Hz] | gain | predicted | ok seeds | fitted SE / predicted | spread / predicted "
             "(90 % if 1) | at the twin's fit: fitted, spread | note |", "|---|---|---|---|---|---|---|---|---|"]
    for _, r in result.iterrows():
        note = r.note_predicted if isinstance(r.note_predicted, str) else ""
        step = "all" if np.isnan(r.frequency_hz) else f"{r.frequency_hz:.2f}"
        lines.append(f"| {r.body} | {step} | {r.parameter} | {r.se_predicted:.3g} "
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
    fallback = result.groupby("body", sort=False).fallback_seeds.max()
    if fallback.any():
        lines += ["", "Seeds whose fit fell back from the mode predicted (left out above): "
                  + ", ".join(f"{body} {n}" for body, n in fallback.items()) + "."]
    if events is not None and len(events):
        lines += ["", "| body | event | time predicted, twin's, twin's fit, mean fitted [s] | timed seeds "
                  "| predicted SE [ms] | fitted SE / predicted | spread / predicted (90 % if 1) "
                  "| at the twin's fit: fitted, spread |",
                  "|---|---|---|---|---|---|---|---|"]
        for _, r in events.iterrows():
            lines.append(f"| {r.body} | {r.kind} | {r.time_predicted_s:.2f}, {r.twin_time_s:.2f}, "
                         f"{r.time_predicted_fit_s:.2f}, {r.mean_time_s:.2f} | "
                         f"{r.timed_seeds}/{r.seeds} | {1e3 * r.se_predicted_s:.3g} | {r.fit_over_predicted:.2f} | "
                         f"{r.spread_over_predicted:.2f} ({r.spread_interval_90}) | {r.fit_over_predicted_fit:.2f}, "
                         f"{r.spread_over_predicted_fit:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=None, help="noise seeds per body (default 20; 4 with --quick)")
    parser.add_argument("--bodies", type=int, default=None, help="bodies (default 3; 1 with --quick)")
    parser.add_argument("--frequencies", default="0.2,0.5", help="the protocol's steps [Hz] (default 0.2,0.5)")
    parser.add_argument("--periods", type=float, default=6, help="periods per step (default 6)")
    parser.add_argument("--mode", choices=["per-step", "whole-trial"], default="per-step")
    parser.add_argument("--shared", action="store_true",
                        help="all eight gains common to all steps, in the prediction and the fit (whole-trial)")
    parser.add_argument("--quick", action="store_true", help="one body, 4 seeds")
    parser.add_argument("--out", default="study-design-validation")
    args = parser.parse_args(argv)
    seeds = args.seeds or (4 if args.quick else 20)
    count = args.bodies or (1 if args.quick else 3)
    frequencies = [float(f) for f in args.frequencies.split(",")]
    out = Path(args.out)
    if args.shared and args.mode != "whole-trial":
        parser.error("--shared needs --mode whole-trial")
    shared = tuple(GAIN_NAMES) if args.shared else ()
    table, events = run(out, bodies(count), seeds, frequencies, args.periods, args.mode, shared)
    result = summary(table)
    result.to_csv(out / "design_validation_summary.csv", index=False)
    timed = event_summary(events)
    timed.to_csv(out / "design_validation_events_summary.csv", index=False)
    text = markdown(result, "python studies/design_validation.py " + " ".join(sys.argv[1:] if argv is None else argv),
                    timed)
    (out / "summary.md").write_text(text + "\n", encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
