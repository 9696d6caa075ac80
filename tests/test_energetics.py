"""The energetic cost of a joint, and of the two coordination modes inside the bistable band."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from dipfit.errors import DataError
from dipfit.metrics import MARGARIA_EFFICIENCIES, joint_energetics


def test_joint_energetics_of_a_sinusoid_matches_the_integrals():
    # tau = A sin(w t), omega = B cos(w t): P = (A B / 2) sin(2 w t), so over whole periods
    # mean |P| = A B / pi, W+ = -W- = T A B / (2 pi), integral tau^2 = A^2 T / 2, and the
    # metabolic proxy (W+ / 0.25 + W- / -1.20) / T = A B / (2 pi) (4 + 1 / 1.2).
    a, b, f = 30.0, 0.4, 0.35
    time = np.linspace(0.0, 6 / f, 60_001)
    w = 2 * np.pi * f
    cost = joint_energetics(time, b * np.cos(w * time), a * np.sin(w * time))
    t = time[-1]
    assert cost["duration_s"] == pytest.approx(t)
    assert cost["mean_abs_power_w"] == pytest.approx(a * b / np.pi, rel=1e-6)
    assert cost["positive_work_j"] == pytest.approx(t * a * b / (2 * np.pi), rel=1e-6)
    assert cost["negative_work_j"] == pytest.approx(-t * a * b / (2 * np.pi), rel=1e-6)
    assert cost["torque_squared_n2m2s"] == pytest.approx(a**2 * t / 2, rel=1e-6)
    assert cost["mean_squared_torque_n2m2"] == pytest.approx(a**2 / 2, rel=1e-6)
    assert cost["metabolic_power_w"] == pytest.approx(a * b / (2 * np.pi) * (1 / 0.25 + 1 / 1.2), rel=1e-6)
    # Margaria 1968: positive work at 25 % efficiency, negative at -120 %.
    assert MARGARIA_EFFICIENCIES == (0.25, -1.20)
    # Pure positive work (a motor driving the joint forward) costs four times its power.
    push = joint_energetics(time, np.full(time.size, 0.5), np.full(time.size, 10.0))
    assert push["metabolic_power_w"] == pytest.approx(4 * 5.0) and push["negative_work_j"] == 0.0


@pytest.mark.parametrize(("time", "omega", "tau", "match"), [
    (np.arange(5.0), np.zeros(4), np.zeros(5), "samples"),
    (np.arange(1.0), np.zeros(1), np.zeros(1), "at least two"),
    (np.arange(5.0), np.array([0, 1, np.nan, 0, 0]), np.zeros(5), "NaN"),
    (np.array([0, 1, 1, 2, 3.0]), np.zeros(5), np.zeros(5), "time order"),
])
def test_joint_energetics_refuses_bad_windows(time, omega, tau, match):
    with pytest.raises(DataError, match=match):
        joint_energetics(time, omega, tau)
    with pytest.raises(DataError, match="efficiencies"):
        joint_energetics(np.arange(3.0), np.zeros(3), np.zeros(3), efficiencies=(0.25, 1.2))


def test_quick_energetics_study_holds_both_modes_inside_the_band(tmp_path):
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "study", "energetics", "--quick", "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(tmp_path / "out" / "energetics.csv")
    summary = pd.read_csv(tmp_path / "out" / "energetics_summary.csv").iloc[0]
    assert (tmp_path / "out" / "energetics.png").stat().st_size > 10_000
    rows = table.set_index(["frequency_hz", "sweep"])
    # Below the band the down sweep has returned to in-phase, above it the up sweep has switched;
    # inside it (0.30 Hz, between the stepped sweeps' switches) each sweep keeps its mode.
    assert rows.loc[(0.2, "down"), "mode"] == "in-phase" and rows.loc[(0.45, "up"), "mode"] == "anti-phase"
    assert rows.loc[(0.3, "up"), "mode"] == "in-phase" and rows.loc[(0.3, "down"), "mode"] == "anti-phase"
    assert summary.transition_down_hz < 0.3 < summary.transition_up_hz
    # Where both are held the anti-phase costs more mechanical power (measured 1.9x at 0.30 Hz)
    # and less squared net torque (0.56x): no cost crosses inside the band. The active torques
    # alone (the passive joints' share taken out) make the anti-phase dearer still (7x).
    assert summary.metabolic_anti_over_in_min > 1.5 and summary.torque_anti_over_in_max < 0.7
    assert summary.active_metabolic_anti_over_in_min > 3 and summary.active_torque_anti_over_in_min > 3
    # In a periodic state the joint's net work is zero (W+ = -W-), so the metabolic proxy is
    # mean |P| times (1/0.25 + 1/1.2) / 2 = 2.417 at every held mode.
    held = table[table.held]
    ratio = held.total_metabolic_power_w / held.total_mean_abs_power_w
    assert ratio.to_numpy() == pytest.approx((1 / 0.25 + 1 / 1.2) / 2, rel=0.01)
