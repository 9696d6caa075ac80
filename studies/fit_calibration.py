"""Calibration of the identification on saturated twins: many noise seeds, two bodies.

For each body (the 68 kg subject of the issue with its gains, and an 85 kg de Leva subject with
gains 10-20 % away from its defaults), the paper's whole stepped protocol is simulated once with
the saturation and the take-over; then, for each noise seed, 0.1 deg of white noise is added to
the angles and the trial is fitted by ``dipfit.fitting.fit`` (whole-trial mode). Each body draws
its noise from its own stream (``NOISE_SEED``, the body's index, the seed): the same seed gives
the two bodies independent noise. Reported per body and over all: steps that succeed,
parameters flagged ok, the RMS and the largest |z| of the ok parameters, z = (estimate - truth)
/ standard error, how many lie beyond 3 and 4 standard errors, and the time per trial.

Run: ``python studies/fit_calibration.py [--seeds 20] [--out study-fit-calibration]`` (about a
minute per trial on this 2-core machine).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit import DIP, Body, ClosedLoop, Gains, stepped
from dipfit.controller import GAIN_NAMES
from dipfit.fitting import fit
from dipfit.io import read_trial, write_trial
from dipfit.simulation import simulate

NOISE = np.radians(0.1)
#: Entropy of the noise streams: body b's seed s draws from default_rng([NOISE_SEED, b, s]).
NOISE_SEED = 1000


def cases():
    body68 = Body.from_anthropometrics(68, 1.72, foot_length=0.25)
    body85 = Body.from_anthropometrics(85, 1.85, foot_length=0.27, table="deleva")
    return {
        "68 kg": (body68, Gains(kp=(2600, 3600), kd=(500, 720), stiffness=(950, 240), damping=(55, 22))),
        "85 kg": (body85, Gains.from_vector(Gains.default_for(body85).to_vector()
                                            * [0.85, 1.2, 1.1, 0.9, 0.9, 1.15, 1.2, 0.8])),
    }


def run(out: Path, seeds: int) -> pd.DataFrame:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for b, (name, (body, truth)) in enumerate(cases().items()):
        clean = simulate(ClosedLoop(DIP(body), truth), stepped())
        if clean.fell:
            raise SystemExit(f"{name}: the twin fell ({clean.message})")
        for seed in range(seeds):
            data = clean.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
            rng = np.random.default_rng([NOISE_SEED, b, seed])
            for column in ("ankle_rad", "hip_rad"):
                data[column] = data[column] + rng.normal(0, NOISE, len(data))
            path = out / f"twin_{name.replace(' ', '')}_{seed}.csv"
            subject = {"id": "twin", "mass_kg": body.mass, "height_m": body.height,
                       "foot_length_m": body.foot.length}
            write_trial(path, data, subject=subject, sampling_rate=100.0, source="SYNTHETIC twin", body=body)
            started = time.perf_counter()
            table = fit(read_trial(path))
            seconds = time.perf_counter() - started
            for result in table.results:
                row = {"body": name, "seed": seed, "frequency_hz": result.frequency, "success": result.success,
                       "status": result.status, "mode": table.mode, "seconds": seconds}
                for j, parameter in enumerate(GAIN_NAMES):
                    row[f"{parameter}_flag"] = result.flags[parameter]
                    row[f"{parameter}_z"] = ((result.gains.to_vector()[j] - truth.to_vector()[j]) / result.se[j]
                                             if result.success else np.nan)
                    # The profile check: its widening, and whether the parameter was ok before it
                    # (probed): z times the widening is the quadratic standard error's z.
                    ratio = result.extra.get("profile_ratio") if result.success else None
                    row[f"{parameter}_widening"] = result.extra["profile_widening"][j] if ratio is not None else np.nan
                    row[f"{parameter}_probed"] = bool(ratio is not None and np.isfinite(ratio[j]).any())
                    row[f"{parameter}_z_quadratic"] = ((result.gains.to_vector()[j] - truth.to_vector()[j])
                                                       / result.extra["quadratic_se"][j] if ratio is not None
                                                       else np.nan)
                rows.append(row)
            path.unlink()
            path.with_suffix(".json").unlink()
            ok = sum(r.success for r in table.results)
            print(f"{name} seed {seed}: {ok}/12 steps, {table.mode}, {seconds:.0f} s", flush=True)
            pd.DataFrame(rows).to_csv(out / "fit_calibration.csv", index=False)
    return pd.DataFrame(rows)


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per body and over all: steps fitted, the share of parameters ok, and the z of the ok ones
    (RMS, largest, beyond 3 and 4 standard errors), with the profile check (as reported) and
    without it (``_quadratic``: the parameters ok before the check, with the quadratic's standard
    errors; in a table without ``<name>_z_quadratic`` columns those the check widened
    infinitely are left out and counted in ``unbounded``)."""
    rows = []
    for name, group in [*table.groupby("body"), ("all", table)]:
        trials = group.groupby("seed").ngroups if name != "all" else group.groupby(["body", "seed"]).ngroups
        row = {"body": name, "trials": trials,
               "steps_ok_min": int(group.groupby(["body", "seed"]).success.sum().min()),
               "steps_ok_mean": float(group.groupby(["body", "seed"]).success.sum().mean())}
        for suffix in ("", "_quadratic"):
            z = []
            for parameter in GAIN_NAMES:
                if suffix and f"{parameter}_z_quadratic" in group:
                    ok = group[group.success & group[f"{parameter}_probed"]]
                    z += list(ok[f"{parameter}_z_quadratic"])
                elif suffix:  # a table from before quadratic_se: z times the widening, where finite
                    ok = group[group.success & group[f"{parameter}_probed"]]
                    bounded = np.isfinite(ok[f"{parameter}_widening"])
                    row["unbounded"] = row.get("unbounded", 0) + int(np.sum(~bounded))
                    z += list(ok[f"{parameter}_z"][bounded] * ok[f"{parameter}_widening"][bounded])
                else:
                    ok = group[group.success & (group[f"{parameter}_flag"] == "ok")]
                    z += list(ok[f"{parameter}_z"])
            z = np.asarray(z)
            row.update({f"params_ok_fraction{suffix}": z.size / (8 * len(group)),
                        f"rms_z{suffix}": float(np.sqrt(np.mean(z**2))), f"max_abs_z{suffix}": float(np.abs(z).max()),
                        f"beyond_3_se{suffix}": int(np.sum(np.abs(z) > 3)),
                        f"beyond_4_se{suffix}": int(np.sum(np.abs(z) > 4))})
        row["seconds_median"] = float(group.groupby(["body", "seed"]).seconds.first().median())
        rows.append(row)
    return pd.DataFrame(rows)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("study-fit-calibration"))
    args = parser.parse_args()
    result = summary(run(args.out, args.seeds))
    result.to_csv(args.out / "fit_calibration_summary.csv", index=False)
    print(result.to_string(index=False))
