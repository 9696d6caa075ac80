"""Benchmark: a new subject's default fit against the shipped subject's, per sample, in one process.

Printed, nothing asserted. The shipped reference subject (100 Hz) is fitted with the defaults
(``dipfit.fit(trial)``: saturation and take-over on), then subjects the project does not contain:
bodies drawn at random (both tables, 48-110 kg, feet 0.20-0.30 m), gains within 25 % of each
body's defaults, the stepped protocol at a lab rate (120 or 200 Hz), 0.12 deg of noise, low-passed
at 6 Hz, times written to 6 decimals as a lab export writes them. For each: the fit's seconds per
1,000 samples and its ratio to the shipped subject's (target: at most 2), the mode
(whole-trial), and the largest share of the fit's time one step's own per-step fit took
(target: at most 25 %).

Run from the project root: ``python benchmarks/bench_new_subject.py [--subjects 2]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _host import Steal

from dipfit import DIP, Body, ClosedLoop, Gains, datasets, stepped
from dipfit.fitting import fit
from dipfit.io import read_trial, write_trial
from dipfit.metrics import butterworth
from dipfit.simulation import simulate

TABLES = ("winter", "deleva", "deleva-female")


def new_subject(folder: Path, k: int):
    """A trial of a random body at a lab rate, written as a lab export (times to 6 decimals)."""
    rng = np.random.default_rng([2026, k])
    rate = (120.0, 200.0)[k % 2]
    while True:
        mass, foot = rng.uniform(48, 110), rng.uniform(0.20, 0.30)
        height = float(np.clip(np.sqrt(mass / rng.uniform(19, 28)), 1.50, 1.95))
        body = Body.from_anthropometrics(mass, height, foot_length=foot, table=TABLES[k % 3])
        truth = Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.75, 1.25, 8))
        clean = simulate(ClosedLoop(DIP(body), truth), stepped(), sample_rate=rate, substeps=max(1, round(300 / rate)))
        if not clean.fell:
            break
    data = clean.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    for column in ("ankle_rad", "hip_rad"):
        noisy = data[column].to_numpy() + rng.normal(0, np.radians(0.12), len(data))
        data[column] = butterworth(noisy, 6.0, rate)
    data["time_s"] = data["time_s"].round(6)
    path = folder / f"subject{k}.csv"
    subject = {"id": f"subject{k}", "mass_kg": body.mass, "height_m": body.height, "foot_length_m": body.foot.length}
    write_trial(path, data, subject=subject, sampling_rate=rate, source="SYNTHETIC twin", body=body)
    return read_trial(path), f"{TABLES[k % 3]} {mass:.0f} kg, {height:.2f} m, foot {foot:.2f} m, {rate:g} Hz"


def timed_fit(trial):
    started = time.perf_counter()
    table = fit(trial, progress=False)
    seconds = time.perf_counter() - started
    # A step's own fit: its per-step fit before the whole trial (or, reported per step, the step itself).
    own = [(r.extra.get("per_step") or r).seconds for r in table.results]
    if table.mode == "per-step":  # each result carries the seconds of its own fit
        own = [r.seconds for r in table.results]
    return seconds, table, (max(own) / seconds if own else float("nan"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=2)
    args = parser.parse_args()
    with Steal() as steal, tempfile.TemporaryDirectory() as tmp:
        shipped = datasets.reference_subject()
        seconds, table, share = timed_fit(shipped)
        base = seconds / len(shipped.data) * 1000
        print(f"shipped subject: {len(shipped.data)} samples, {seconds:.1f} s ({base:.2f} s per 1,000 samples), "
              f"{table.mode}, largest step share {100 * share:.0f} %")
        for k in range(args.subjects):
            trial, label = new_subject(Path(tmp), k)
            seconds, table, share = timed_fit(trial)
            rate = seconds / len(trial.data) * 1000
            print(f"new subject {k} ({label}): {len(trial.data)} samples, {seconds:.1f} s ({rate:.2f} s per 1,000 "
                  f"samples, {rate / base:.2f} x the shipped subject's; target at most 2), {table.mode}, "
                  f"{sum(r.success for r in table.results)}/{len(table.results)} steps, largest step share "
                  f"{100 * share:.0f} % (target at most 25 %)" + "".join(f"; note: {n}" for n in table.notes))
    print(steal)


if __name__ == "__main__":
    main()
