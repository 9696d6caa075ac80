"""Plausibility checks of the angles: refuse what is conclusively wrong, warn about doubts."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from dipfit import datasets
from dipfit.cli import main
from dipfit.errors import DataError, DataWarning, UsageError
from dipfit.io import read_trial, write_trial

SUBJECT = {"id": "sim", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}  # dipfit simulate's default


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """What dipfit simulate writes, each protocol with and without the saturation, as trials
    (a sidecar beside the trajectory, 0.1 deg of noise on the angles)."""
    folder = tmp_path_factory.mktemp("simulated")
    trials = {}
    for protocol in ("stepped", "chirp-up", "chirp-down"):
        for saturation in (True, False):
            name = f"{protocol}-{'sat' if saturation else 'nosat'}"
            out = folder / name
            assert main(["simulate", "--protocol", protocol, *([] if saturation else ["--no-saturation"]),
                         "--out", str(out)]) == 0
            data = pd.read_csv(out / "trajectory.csv")
            rng = np.random.default_rng(0)
            for column in ("ankle_rad", "hip_rad"):
                data[column] += rng.normal(0, np.radians(0.1), len(data))
            trials[name] = write_trial(folder / f"{name}.csv", data, subject=SUBJECT, sampling_rate=100.0,
                                       source="SYNTHETIC dipfit simulate")
    return trials


def warning_lines(err, command):
    lines = err.strip().splitlines()
    assert all(line.startswith(f"dipfit {command}: warning: ") for line in lines), err
    return lines


@pytest.mark.parametrize("name", ["stepped-sat", "stepped-nosat", "chirp-up-sat", "chirp-up-nosat",
                                  "chirp-down-sat", "chirp-down-nosat"])
def test_what_simulate_writes_is_analysed(simulated, name, tmp_path, capsys):
    capsys.readouterr()
    assert main(["analyze", str(simulated[name]), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    lines = warning_lines(err, "analyze")  # doubts, one line each, never the degrees hint
    assert not any("numpy.radians" in line for line in lines)
    assert (tmp_path / "a" / "steps.csv").exists()
    trial = read_trial(simulated[name])
    if name.endswith("-sat"):  # the saturation keeps the CoP on the feet: no doubt about the angles
        assert not any("centre of pressure" in note for note in trial.notes)
    if name == "stepped-nosat":  # the unsaturated loop puts the CoP behind the heel at 0.6 Hz and up
        assert any("centre of pressure" in note and "0.65" in note for note in trial.notes)


def test_an_unsaturated_step_is_fitted(simulated, tmp_path, capsys):
    capsys.readouterr()
    assert main(["fit", str(simulated["stepped-nosat"]), "--no-saturation", "--steps", "0.2", "--starts", "0",
                 "--out", str(tmp_path / "f")]) == 0
    assert pd.read_csv(tmp_path / "f" / "gains.csv").frequency_hz.tolist() == [0.2]


def test_a_steps_verdict_is_its_own(simulated, tmp_path):
    # Judged on the trial's samples as a whole, the 0.65 Hz step's CoP passed in a whole
    # trial and was refused in a file of that step alone.
    data = pd.read_csv(simulated["stepped-nosat"])
    for steps in ([0.2], [0.2, 0.65], [0.65], None):
        part = data if steps is None else data[data.frequency_hz.isin(steps)].reset_index(drop=True)
        part = part.assign(time_s=np.arange(len(part)) / 100.0)
        path = write_trial(tmp_path / "part.csv", part, subject=SUBJECT, sampling_rate=100.0, source="test")
        notes = [n for n in read_trial(path).notes if "centre of pressure" in n]
        if steps == [0.2]:
            assert notes == []
        else:
            assert len(notes) == 1 and "0.65" in notes[0] and "0.2," not in notes[0]


def degrees_trial(tmp_path):
    """The shipped reference's 0.2 Hz step with the hip in degrees: under 1.2, a 60 deg hip."""
    reference = datasets.reference_subject()
    data = reference.data[reference.data.frequency_hz == 0.2].reset_index(drop=True)
    data = data[["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz"]]
    data = data.assign(hip_rad=np.degrees(data.hip_rad) * 1.0 / np.degrees(data.hip_rad).abs().max())
    meta = json.loads(reference.path.with_suffix(".json").read_text())
    path = tmp_path / "deg.csv"
    data.to_csv(path, index=False)
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def test_conclusive_degrees_are_refused_and_trust_posture_reads_them_with_a_warning(tmp_path, capsys):
    path = degrees_trial(tmp_path)
    with pytest.raises(DataError, match=r"hip_rad peaks at 1: if it is in degrees, convert with numpy.radians "
                                        r"\(if the angles are right: --trust-posture"):
        read_trial(path)
    with pytest.warns(DataWarning, match="hip_rad peaks at 1: if it is in degrees"):
        trial = read_trial(path, checks="warn")
    assert len(trial.notes) == 1 and "numpy.radians" in trial.notes[0]
    capsys.readouterr()
    assert main(["analyze", str(path), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dipfit analyze: error: ") and "--trust-posture" in err[0]
    assert not (tmp_path / "a").exists()
    assert main(["analyze", str(path), "--trust-posture", "--out", str(tmp_path / "a")]) == 0
    lines = warning_lines(capsys.readouterr().err, "analyze")
    assert len(lines) == 1 and "numpy.radians" in lines[0]


def test_a_centre_of_pressure_off_the_feet_alone_warns_without_the_degrees_hint(simulated):
    # The unsaturated loop's chirp: the CoP leaves the feet at high frequency; reading the
    # angles as degrees would shrink them until it returns (a hint that fixed nothing).
    from dipfit.io.trial import _excursions

    with pytest.warns(DataWarning) as caught:
        trial = read_trial(simulated["chirp-up-nosat"])
    assert [str(w.message) for w in caught] == list(trial.notes)
    doubts = [n for n in trial.notes if "centre of pressure" in n]
    assert len(doubts) == 1 and "numpy.radians" not in doubts[0] and "without the saturation" in doubts[0]
    q = trial.data[["ankle_rad", "hip_rad"]].to_numpy()
    assert not _excursions(trial.body, np.radians(q), 100.0, trial.data.target_m.to_numpy(),
                           trial.data.frequency_hz.to_numpy())


def test_angles_beyond_a_full_turn_are_refused_whatever_the_checks(tmp_path):
    reference = datasets.reference_subject()
    data = reference.data[["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz"]]
    path = write_trial(tmp_path / "t.csv", data.assign(hip_rad=np.degrees(data.hip_rad) * 10), subject=SUBJECT,
                       sampling_rate=100.0, source="test")
    for checks in ("strict", "warn"):
        with pytest.raises(DataError, match=r"hip_rad has values up to .*beyond a full turn \(2 pi rad\)"):
            read_trial(path, checks=checks)


def test_a_reversed_head_is_refused_unless_trusted(tmp_path):
    reference = datasets.reference_subject()
    data = reference.data[["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz", "head_m"]].copy()
    data["head_m"] = 2 * data.head_m.mean() - data.head_m
    path = write_trial(tmp_path / "t.csv", data, subject=SUBJECT, sampling_rate=100.0, source="test")
    with pytest.raises(DataError, match="sways against the head position"):
        read_trial(path)
    with pytest.warns(DataWarning, match="sways against the head position"):
        read_trial(path, checks="warn")


def test_malformed_files_are_refused_whatever_the_checks(tmp_path):
    reference = datasets.reference_subject()
    data = reference.data[["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz"]].copy()
    data.loc[20, "ankle_rad"] = np.nan
    path = write_trial(tmp_path / "t.csv", data, subject=SUBJECT, sampling_rate=100.0, source="test")
    with pytest.raises(DataError, match="every value must be a finite number"):
        read_trial(path, checks="warn")
    with pytest.raises(UsageError, match="checks='lenient'"):
        read_trial(path, checks="lenient")


def test_the_option_is_documented():
    from pathlib import Path

    import dipfit.cli as cli

    for command in ("analyze", "fit"):
        parser = cli.build_parser()
        text = parser._subparsers._group_actions[0].choices[command].format_help()
        assert "--trust-posture" in text
    failures = (Path(__file__).resolve().parents[1] / "docs" / "failures.md").read_text()
    assert "--trust-posture" in failures and "checks=\"warn\"" in failures


def test_the_shipped_reference_reads_without_a_doubt():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        assert datasets.reference_subject().notes == ()
