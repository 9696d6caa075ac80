"""Trials whose frequencies come back: up to 0.65 Hz and down again, each visit its own step.

The up-then-down protocol (``stepped(direction="up-down")``) visits the top frequency once:
0.10 to 0.65 Hz and back to 0.10 Hz is 23 steps, 12 up and 11 down. With the saturation on,
the paper's subject leaves in-phase coordination later on the way up than it comes back to it
on the way down: the hysteresis a trial must show, not average away.
"""

import numpy as np
import pytest

import dipfit as dp
from dipfit.analysis import analyze
from dipfit.errors import ProtocolError
from dipfit.io.trial import read_trial, write_trial

SUBJECT = {"id": "paper-subject", "mass_kg": 75.0, "height_m": 1.80, "foot_length_m": 0.20}


@pytest.fixture(scope="module")
def up_down(tmp_path_factory):
    body = dp.Body.from_anthropometrics(75, 1.80, foot_length=0.20)
    run = dp.simulate(dp.ClosedLoop(dp.DIP(body)), dp.stepped(direction="up-down"))
    return run, run.to_dataframe()


def test_up_down_protocol():
    protocol = dp.stepped(direction="up-down")
    assert protocol.frequencies == dp.protocols.PAPER_FREQUENCIES + dp.protocols.PAPER_FREQUENCIES[-2::-1]
    with pytest.raises(ProtocolError, match="increasing order"):
        dp.stepped([0.3, 0.2], direction="up-down")
    with pytest.raises(ProtocolError, match="direction"):
        dp.stepped(direction="sideways")


def test_up_down_trial_without_labels_has_a_step_per_visit(up_down, tmp_path):
    run, data = up_down
    path = write_trial(tmp_path / "updown.csv", data.drop(columns="frequency_hz"), subject=SUBJECT,
                       sampling_rate=100.0, source="dipfit simulate")
    trial = read_trial(path, checks="warn")
    analysis = analyze(trial)
    steps = analysis.steps
    up = list(dp.protocols.PAPER_FREQUENCIES)
    assert list(steps.frequency_hz) == up + up[-2::-1]
    assert list(steps.direction) == ["up"] * 12 + ["down"] * 11
    assert list(steps.visit) == [1] * 12 + [2] * 11
    # the same table as the simulation's own, visit by visit
    np.testing.assert_allclose(steps.relative_phase_deg, run.steps().relative_phase_deg, atol=5.0)
    # hysteresis: anti-phase reached between 0.35 and 0.40 Hz on the way up, left between 0.30
    # and 0.25 Hz on the way down
    assert 0.35 < analysis.transitions["up"] < 0.40
    assert 0.25 < analysis.transitions["down"] < 0.30
    assert analysis.transition_frequency == analysis.transitions["up"]
    fit_steps = trial.fit_steps()
    assert len(fit_steps) == 23
    assert [(s.direction, s.visit) for s in fit_steps][11:13] == [("up", 1), ("down", 2)]
    assert [(s.direction, s.visit) for s in fit_steps][-1] == ("down", 2)
    assert len(trial.fit_steps([0.5])) == 2  # both visits of 0.5 Hz


def test_repeated_labels_in_separate_runs_are_visits(up_down, tmp_path):
    """A frequency_hz column whose labels come back (the protocol run up and down) is read as
    a step at each visit rather than refused."""
    _, data = up_down
    path = write_trial(tmp_path / "labelled.csv", data, subject=SUBJECT, sampling_rate=100.0,
                       source="dipfit simulate")
    trial = read_trial(path, checks="warn")
    assert len(trial.steps()) == 23
    assert "23 steps" in repr(trial)


def test_ordinary_trials_keep_their_columns():
    from dipfit.metrics import STEP_COLUMNS, step_metrics

    t = np.arange(0, 40, 0.01)
    labels = np.where(t < 20, 0.2, 0.4)
    phase = 2 * np.pi * np.where(t < 20, 0.2 * t, 4 + 0.4 * (t - 20))
    steps = step_metrics(t, np.sin(phase), np.sin(phase), labels, phase)
    assert tuple(steps.columns) == STEP_COLUMNS and len(steps) == 2
