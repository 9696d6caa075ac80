"""Trial files: the shipped reference subject, analysis, and refusal of bad input."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dipfit import Body, datasets
from dipfit.analysis import analyze
from dipfit.io import DataError, detect_steps, read_trial

REFERENCE = datasets.path("reference_subject.csv")


@pytest.fixture(scope="module")
def reference():
    return read_trial(REFERENCE)


def test_the_shipped_reference_is_labelled_synthetic(reference):
    assert reference.source.startswith("SYNTHETIC")
    assert "SYNTHETIC" in (REFERENCE.parent / "README.md").read_text()
    assert len(reference.fit_steps()) == 12


def test_analysis_recovers_the_generating_relative_phase(reference):
    # Issue acceptance: within 5 deg of the generating model at every step (measured: 0.11 deg).
    analysis = analyze(reference)
    steps, samples = analysis.steps, analysis.samples
    truth = pd.read_csv(REFERENCE.parent / "reference_subject_truth.csv")
    np.testing.assert_allclose(steps.frequency_hz, truth.frequency_hz)
    assert np.max(np.abs(steps.relative_phase_deg - truth.relative_phase_deg)) < 5.0
    # Torques by inverse dynamics: the amplitudes within 25 % of the generating model's (noise
    # widens the per-period extremes; docs in dipfit.analysis.DERIVATIVE_CUTOFF_HZ).
    ratio = steps.ankle_torque_amp_nm / truth.ankle_torque_amp_nm
    assert ratio.between(0.95, 1.25).all()
    # The CoP those torques imply follows the recorded one to within a centimetre (RMS).
    assert np.sqrt(np.mean((samples.cop_implied_m - samples.cop_m) ** 2)) < 0.01


def test_steps_are_found_from_the_target_when_frequency_is_missing(reference):
    labels = detect_steps(reference.time, reference.data.target_m.to_numpy())
    found = sorted(set(np.round(labels[np.isfinite(labels)], 2)))
    assert found == [round(0.1 + 0.05 * k, 2) for k in range(12)]
    true = reference.data.frequency_hz.to_numpy()
    agree = np.isclose(labels, true) | np.isnan(labels)
    assert agree.mean() > 0.97  # only samples near the step boundaries differ


def write(tmp_path, data, meta, name="trial"):
    csv = tmp_path / f"{name}.csv"
    data.to_csv(csv, index=False)
    if meta is not None:
        csv.with_suffix(".json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    return csv


def small_trial():
    t = np.arange(0, 30, 0.01)
    target = 0.1 + 0.1 * np.sin(2 * np.pi * 0.2 * t)
    data = pd.DataFrame({"time_s": t, "target_m": target, "ankle_rad": 0.02 * np.sin(2 * np.pi * 0.2 * t),
                         "hip_rad": 0.03 * np.sin(2 * np.pi * 0.2 * t), "frequency_hz": 0.2})
    meta = {"subject": {"id": "s", "mass_kg": 70.0, "height_m": 1.75, "foot_length_m": 0.25},
            "sampling_rate_hz": 100.0, "source": "test"}
    return data, meta


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d, m: (d, None), ["sidecar", "missing"]),
        (lambda d, m: (d, "{broken"), ["not valid JSON"]),
        (lambda d, m: (d, {**m, "sampling_rate_hz": "fast"}), ["sampling_rate_hz", "positive number"]),
        (lambda d, m: (d, {k: v for k, v in m.items() if k != "subject"}), ["subject", "missing"]),
        (lambda d, m: (d, {**m, "subject": {**m["subject"], "mass_kg": -70}}), ["mass = -70", "kg"]),
        (lambda d, m: (d, {**m, "subject": {**m["subject"], "foot_length_m": 25}}), ["foot_length = 25"]),
        (lambda d, m: (d.assign(hip_rad="x"), m), ["hip_rad", "number", "holds 'x'"]),
        (lambda d, m: (d.assign(ankle_rad=np.where(d.index == 7, np.nan, d.ankle_rad)), m),
         ["column ankle_rad, row 9 holds nan:"]),  # the value as a user writes it, not np.float64(nan)
        (lambda d, m: (d.head(5), m), ["only 5 samples"]),
        # 0.09 s of a 0.2 Hz step: no period whole (its analysis filter failed with a traceback)
        (lambda d, m: (d.head(10), m), ["10 samples span 0.1 s", "at least two periods"]),
        # positions in mm, cm, or one wild sample: further from the ankle than the body reaches
        (lambda d, m: (d.assign(target_m=d.target_m * 1000), m), ["target_m reaches 200 m", "(mm or cm?)",
                                                                  "metres from the ankle"]),
        (lambda d, m: (d.assign(target_m=d.target_m * 100), m), ["target_m reaches 20 m", "(mm or cm?)"]),
        (lambda d, m: (d.assign(head_m=d.target_m * 1000), m), ["head_m reaches 200 m"]),
        (lambda d, m: (d.assign(cop_m=0.03 * np.sin(d.time_s) * 1000), m),
         ["cop_m reaches", "half the subject's height (0.875 m)"]),
        # an explicit body that is not the subject: a 5000 kg trunk beside mass_kg = 70
        (lambda d, m: (d, {**m, "body": {**Body.from_anthropometrics(70.0, 1.75, foot_length=0.25).to_dict(),
                                         "trunk": {**Body.from_anthropometrics(70.0, 1.75).to_dict()["trunk"],
                                                   "mass": 5000.0}}}),
         ["segments weigh 50", "kg but subject.mass_kg is 70 kg", "agree within 5 %"]),
        (lambda d, m: (d.assign(target_m=np.where(d.index == 50, 1e200, d.target_m)), m),
         ["target_m reaches 1e+200 m at row 52", "check that sample"]),
    ],
)
def test_bad_trials_are_refused(tmp_path, change, words):
    data, meta = change(*small_trial())
    path = write(tmp_path, data, meta)
    with pytest.raises(DataError) as info:
        read_trial(path)
    message = str(info.value)
    assert "trial" in message  # names the file (the CSV or its sidecar)
    for word in words:
        assert word in message


def test_not_a_csv_and_a_short_step(tmp_path):
    (tmp_path / "x.xlsx").write_text("x")
    with pytest.raises(DataError, match=r"not a \.csv"):
        read_trial(tmp_path / "x.xlsx")
    data, meta = small_trial()
    data.loc[data.time_s > 25, "frequency_hz"] = 0.3  # a 0.3 Hz "step" of 5 s: 1.5 periods
    trial = read_trial(write(tmp_path, data, meta))
    from dipfit.fitting import FitError

    with pytest.raises(FitError, match="fewer than two periods"):
        trial.fit_steps()


def test_analyze_command_writes_steps_with_the_simulate_columns(tmp_path):
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "analyze", str(REFERENCE), "--out", "a"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    steps = pd.read_csv(tmp_path / "a" / "steps.csv")
    from dipfit.metrics import STEP_COLUMNS

    assert tuple(steps.columns) == STEP_COLUMNS
    assert (tmp_path / "a" / "steps.png").exists()


COLUMNS = ["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz", "cop_m", "knee"]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    columns=st.lists(st.sampled_from(COLUMNS), min_size=0, max_size=6, unique=True),
    rows=st.integers(0, 40),
    values=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3)),
    shuffle=st.booleans(),
)
def test_random_malformed_tables_raise_only_data_errors(tmp_path, columns, rows, values, shuffle):
    # Whatever the table, the reader either returns a trial or raises DataError (ValueError) with
    # a message naming the file: never another exception.
    rng = np.random.default_rng(rows)
    data = pd.DataFrame({c: rng.normal(size=rows) for c in columns})
    if rows and columns:
        data[columns[0]] = data[columns[0]].astype(object)
        data.iloc[rows // 2, 0] = values
    if shuffle and rows:
        data = data.sample(frac=1.0, random_state=1)
    meta = {"subject": {"id": "s", "mass_kg": 70.0, "height_m": 1.75, "foot_length_m": 0.25},
            "sampling_rate_hz": 100.0, "source": "hypothesis"}
    path = write(tmp_path, data, meta, name="random")
    try:
        read_trial(path)
    except DataError as exc:
        assert "random" in str(exc)


@pytest.mark.parametrize("command", ["analyze", "fit"])
@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d, m: (d.drop(columns=["target_m"]), m), ["missing columns", "target_m"]),
        (lambda d, m: (d.assign(ankle_rad=np.degrees(d.ankle_rad) * 10), m), ["ankle_rad", "degrees"]),
        (lambda d, m: (d, None), ["sidecar", "missing"]),
        (lambda d, m: (d.assign(target_m=d.target_m * 1000), m), ["target_m reaches", "metres"]),
    ],
)
def test_every_command_that_reads_trials_refuses_bad_ones(tmp_path, command, change, words):
    data, meta = change(*small_trial())
    write(tmp_path, data, meta)
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", command, "trial.csv", "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "out").exists()


def test_filtering_and_resampling(tmp_path):
    data, meta = small_trial()
    rng = np.random.default_rng(0)
    clean = data.ankle_rad.to_numpy()
    data["ankle_rad"] = clean + rng.normal(0, np.radians(0.2), len(data))
    trial = read_trial(write(tmp_path, data, meta))
    smooth = trial.filtered()  # 6 Hz removes most of the white noise, keeps the 0.2 Hz motion
    core = slice(100, -100)
    assert np.std((smooth.data.ankle_rad - clean)[core]) < 0.5 * np.std((trial.data.ankle_rad - clean)[core])
    slow = smooth.resampled(50.0)
    assert slow.sampling_rate == 50.0 and np.allclose(np.diff(slow.time), 0.02)
    # 50 Hz samples fall on every other 100 Hz sample; the anti-alias filter (20 Hz) leaves the
    # 6 Hz-filtered signal as it was, to well under the 0.07 deg of residual noise.
    same = smooth.data.ankle_rad.to_numpy()[::2][: len(slow.data)]
    assert np.max(np.abs(slow.data.ankle_rad - same)[25:-25]) < np.radians(0.01)
    assert set(slow.data.frequency_hz) == {0.2}
    with pytest.raises(DataError, match="Nyquist"):
        trial.filtered(80.0)


def test_write_trial_round_trips_and_a_failed_write_leaves_the_trial_there_as_it_was(tmp_path, reference,
                                                                                      monkeypatch):
    from dipfit.io import trial as trial_module
    from dipfit.io import write_trial

    subject = {"id": "S01", "mass_kg": 70.0, "height_m": 1.75, "foot_length_m": 0.26}
    data = reference.data.iloc[:2000]
    path = write_trial(tmp_path / "s01.csv", data, subject=subject, sampling_rate=100.0, source="test")
    again = read_trial(path)
    np.testing.assert_allclose(again.data.ankle_rad, data.ankle_rad, rtol=1e-8)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def interrupted(table, where, **options):  # half a file, then Ctrl-C
        with open(where, "w") as handle:
            handle.write("time_s,target_m\n0.0,")
        raise KeyboardInterrupt

    monkeypatch.setattr(trial_module, "write_table", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_trial(path, data.iloc[:10], subject={**subject, "id": "other"}, sampling_rate=50.0, source="x")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_analyze_refuses_a_trial_too_slow_to_differentiate(tmp_path):
    # 5 Hz: the analysis filter's 2.5 Hz cutoff would sit on the Nyquist frequency (a traceback before)
    data, meta = small_trial()
    data = data.iloc[::20].reset_index(drop=True)
    write(tmp_path, data, {**meta, "sampling_rate_hz": 5.0})
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "analyze", "trial.csv", "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip() == ("dipfit analyze: error: trial.csv: sampled at 5 Hz; the analysis low-passes the "
                                     "angles at 2.5 Hz before differentiating them and needs at least 10 Hz: record "
                                     "at a higher rate (motion capture: 100 Hz)")
    assert not (tmp_path / "out").exists()


def test_files_too_big_to_be_a_trial_are_refused_before_they_are_parsed(tmp_path, monkeypatch):
    import dipfit.io.trial as trial_module

    data, meta = small_trial()
    path = write(tmp_path, data, meta)
    with path.open("a") as handle:
        handle.write("1," * 20_000 + "\n")  # one 40 kB line: no trial's row
    with pytest.raises(DataError, match=r"a line of 40,000 bytes.*is this a CSV of samples\?"):
        read_trial(path)
    path = write(tmp_path, data, meta)
    read_trial(path)  # 3000 samples: a trial
    monkeypatch.setattr(trial_module, "MAX_SAMPLES", 2999)  # the same check as at two million, sooner
    with pytest.raises(DataError, match=r"3,001 lines, more than the 2,999 samples a trial may hold"):
        read_trial(path)


def test_angles_whose_sign_is_reversed_against_the_head_are_refused(tmp_path, reference):
    # The shipped subject with both angles negated: its head_m now sways against them.
    data = reference.data.copy()
    data[["ankle_rad", "hip_rad"]] *= -1
    meta = json.loads(reference.path.with_suffix(".json").read_text())
    path = write(tmp_path, data.drop(columns=[c for c in data.columns if c not in
                                              ("time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz", "head_m",
                                               "cop_m")]), meta)
    with pytest.raises(DataError, match=r"against the head position its angles give \(correlation -(0\.9\d|1\.00)\)"):
        read_trial(path)


def test_a_csv_whose_lines_end_in_a_lone_cr_is_read(tmp_path):
    # Excel for Mac's "Macintosh CSV"; the line-length guard must count CR as a line break too.
    data, meta = small_trial()
    path = write(tmp_path, data, meta)
    text = path.read_text()
    path.write_bytes(text.replace("\n", "\r").encode())
    assert len(read_trial(path).data) == len(data)
