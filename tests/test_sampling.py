"""Sampling: times printed to the file's precision read back on one grid, t0 + k / rate."""

import json

import numpy as np
import pandas as pd
import pytest

from dipfit.errors import DataError
from dipfit.fitting import Record
from dipfit.io import read_trial, write_trial

SUBJECT = {"id": "s", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}
RATES = [60.0, 100.0, 120.0, 150.0, 200.0, 240.0, 1000.0]


def sway(rate, t0=0.0, seconds=12.0, frequencies=(0.3, 0.5)):
    """Two steps of standing sway at ``rate`` [Hz]: times exactly t0 + k / rate."""
    n_step = int(round(seconds * rate))
    k = np.arange(n_step * len(frequencies))
    t = t0 + k / rate
    labels = np.repeat(frequencies, n_step)
    phase = 2 * np.pi * np.cumsum(np.full(t.size, 1 / rate) * labels)
    s = np.sin(phase)
    return pd.DataFrame({"time_s": t, "frequency_hz": labels, "target_m": 0.1 * s,
                         "ankle_rad": 0.02 * s, "hip_rad": 0.01 * s})


def write_printed(path, data, rate, time_format):
    """The trial with its times printed as a lab export or another program prints them."""
    text = data.to_csv(index=False, float_format="%.9g")
    lines = text.splitlines()
    rows = [f"{time_format % t}," + line.split(",", 1)[1] for t, line in zip(data.time_s, lines[1:], strict=True)]
    path.write_text("\n".join([lines[0], *rows]) + "\n")
    path.with_suffix(".json").write_text(json.dumps({"subject": SUBJECT, "sampling_rate_hz": rate,
                                                     "source": "test"}))
    return path


@pytest.mark.parametrize("rate", RATES)
@pytest.mark.parametrize("time_format", ["%.3f", "%.6f", "%.9g", "%r"])
def test_printed_times_read_back_on_one_grid_and_the_steps_fit_together(tmp_path, rate, time_format):
    t0 = 12.5
    data = sway(rate, t0)
    trial = read_trial(write_printed(tmp_path / "t.csv", data, rate, time_format))
    expected = t0 + np.arange(len(data)) / rate
    assert np.array_equal(trial.time, expected)
    steps = trial.fit_steps()
    assert len(steps) == 2 and len({s.dt for s in steps}) == 1
    record = Record.of_steps(steps)  # FitError if the steps' rates differed
    assert record.dt == 1 / rate


@pytest.mark.parametrize("rate", RATES)
def test_write_trial_reads_back_exactly(tmp_path, rate):
    data = sway(rate)
    trial = read_trial(write_trial(tmp_path / "t.csv", data, subject=SUBJECT, sampling_rate=rate, source="test"))
    assert np.array_equal(trial.time, np.arange(len(data)) / rate)
    Record.of_steps(trial.fit_steps())
    # The file itself holds the times exactly, snapping or not.
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0].startswith("time_s,")
    written = np.array([float(line.split(",")[0]) for line in lines[1:]])  # Python's exact parser
    assert np.array_equal(written, data.time_s.to_numpy())


def test_without_snapping_the_printed_steps_differ():
    # What the reader's snapping mends: times printed to 9 significant digits give steps whose
    # mean intervals differ, and a record over them is refused.
    from dipfit.errors import FitError
    from dipfit.fitting import Step

    data = sway(120.0, t0=12.5)
    printed = np.array([float(f"{t:.9g}") for t in data.time_s])
    half = 1000  # steps of unequal length, as a stepped protocol's are
    steps = [Step(printed[a:b], data.target_m[a:b], data[["ankle_rad", "hip_rad"]][a:b], f, start=a)
             for a, b, f in ((0, half, 0.3), (half, len(printed), 0.5))]
    assert steps[0].dt != steps[1].dt
    with pytest.raises(FitError, match="different rates"):
        Record.of_steps(steps)


@pytest.mark.parametrize("rate", [60.0, 120.0, 240.0])
@pytest.mark.parametrize("time_format", ["%.3f", "%.6f", "%.9g"])
def test_a_dropped_frame_is_refused(tmp_path, rate, time_format):
    data = sway(rate).drop(index=[300]).reset_index(drop=True)
    with pytest.raises(DataError, match=r"uneven sampling at row 302 .*resample to a constant rate"):
        read_trial(write_printed(tmp_path / "t.csv", data, rate, time_format))


@pytest.mark.parametrize("time_format, jitter", [("%.6f", 2e-5), ("%.9g", 2e-6), ("%r", 2e-7)])
def test_jitter_beyond_the_printed_digits_is_refused(tmp_path, time_format, jitter):
    rate = 120.0
    data = sway(rate)
    data.loc[500, "time_s"] += jitter  # far under 1 % of the interval, far over the rounding
    with pytest.raises(DataError, match=r"uneven sampling at row 502 \(time_s .* off the 120 Hz grid"):
        read_trial(write_printed(tmp_path / "t.csv", data, rate, time_format))


def test_jitter_within_the_printed_digits_is_rounding(tmp_path):
    rate = 120.0
    data = sway(rate)
    data["time_s"] += np.random.default_rng(0).uniform(-4e-7, 4e-7, len(data))  # under 0.5e-6
    trial = read_trial(write_printed(tmp_path / "t.csv", data, rate, "%.6f"))
    assert np.array_equal(trial.time, np.round(data.time_s[0], 6) + np.arange(len(data)) / rate)


def test_a_rate_other_than_the_sidecars_is_refused_with_both(tmp_path):
    data = sway(120.0)
    data["time_s"] *= 120.0 / 119.5  # 0.4 %: every interval looks even
    with pytest.raises(DataError, match=r"time_s is sampled at 119.5 Hz but the sidecar says sampling_rate_hz = 120"):
        read_trial(write_printed(tmp_path / "t.csv", data, 120.0, "%.9g"))
