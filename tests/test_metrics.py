"""Metrics on signals whose answers are known analytically."""

import numpy as np
import pandas as pd
import pytest

from dipfit.metrics import moving_phase, relative_phase, step_metrics, transition_frequency
from dipfit.protocols import stepped


@pytest.mark.parametrize("lag_deg", [0.0, 30.0, 90.0, 150.0, 180.0])
def test_relative_phase_of_shifted_sines(lag_deg):
    t = np.arange(0, 100, 0.01)
    ankle = 0.05 + 0.02 * np.sin(2 * np.pi * 0.3 * t)  # the mean is removed before Hilbert
    hip = 0.1 * np.sin(2 * np.pi * 0.3 * t - np.radians(lag_deg))
    phi = relative_phase(ankle, hip)
    core = slice(1000, -1000)  # away from the ends of the Hilbert transform
    assert np.mean(np.abs(phi[core])) == pytest.approx(lag_deg, abs=0.5)
    assert np.all(np.abs(phi) <= 180.0)


def test_step_metrics_of_known_sines():
    p = stepped([0.2, 0.5], periods=6)
    t = np.arange(0, p.duration, 0.01)
    phase, labels = p.phase(t), p.step_labels(t)
    in_second = labels == 0.5
    ankle = np.radians(2.0) * np.sin(phase)  # 4 deg peak to peak
    hip = np.radians(5.0) * np.sin(phase - np.where(in_second, np.pi, 0.0))  # anti-phase in step 2
    tau_a, tau_h = 40.0 * np.sin(phase) - 30.0, 10.0 * np.sin(phase)
    cop = 0.03 + 0.02 * np.sin(phase)
    table = step_metrics(t, ankle, hip, labels, phase, ankle_torque=tau_a, hip_torque=tau_h, cop=cop)
    assert list(table.frequency_hz) == [0.2, 0.5]
    assert table.ankle_ptp_deg.tolist() == pytest.approx([4.0, 4.0], abs=0.01)
    assert table.hip_ptp_deg.tolist() == pytest.approx([10.0, 10.0], abs=0.01)
    # Torque amplitude = mean per-period max minus mean min: 80 N m whatever the mean (-30).
    assert table.ankle_torque_amp_nm.tolist() == pytest.approx([80.0, 80.0], abs=0.1)
    assert table.relative_phase_deg.iloc[0] < 5.0
    assert table.relative_phase_deg.iloc[1] > 170.0
    assert table.cop_max_m.iloc[0] == pytest.approx(0.05, abs=1e-4)
    assert table.cop_min_m.iloc[0] == pytest.approx(0.01, abs=1e-4)


def test_transition_frequency_interpolates_the_first_crossing():
    f = [0.1, 0.2, 0.3, 0.4, 0.5]
    assert transition_frequency(f, [10, 20, 60, 120, 170]) == pytest.approx(0.35)
    assert transition_frequency(f, [10, 20, 30, 40, 50]) is None
    # A down sweep crosses downward: from anti-phase at high frequency to in-phase.
    assert transition_frequency(f[::-1], [170, 150, 100, 80, 10]) == pytest.approx(0.25)
    assert transition_frequency(f[::-1], [10, 10, 10, 10, 10]) is None


def test_moving_phase_tracks_a_phase_that_switches():
    t = np.arange(0, 200, 0.01)
    freq = 0.3 + 0.002 * t
    phase = 2 * np.pi * (0.3 * t + 0.001 * t**2)
    ankle = np.sin(phase)
    hip = np.sin(phase - np.where(t > 100, np.pi, 0.0))
    window = moving_phase(t, ankle, hip, freq, window_s=10.0, step_s=1.0)
    assert window.phase_deg.iloc[10] < 10 and window.phase_deg.iloc[-10] > 170
    assert transition_frequency(window.frequency_hz, window.phase_deg) == pytest.approx(0.5, abs=0.01)


def test_a_fall_does_not_reach_back_into_the_steps_before_it(dip):
    # A run that diverges in its last step: the steps before the fall must read as the same run
    # without that step (the Hilbert phase is taken over the whole record, so the fall's samples,
    # thousands of degrees, would otherwise shift every earlier step's phase).
    from dataclasses import replace

    from dipfit.controller import ClosedLoop
    from dipfit.simulation import simulate

    protocol = stepped(frequencies=(0.2, 0.3, 0.4), periods=4)
    run = simulate(ClosedLoop(dip), protocol)
    last = np.flatnonzero(run.step == run.step[-1])
    fall = last[len(last) // 2]  # the body "falls" half-way through the last step
    q = run.q[: fall + 1].copy()
    q[-1] = np.radians([3959.8, -12826.5])  # as a diverged RK4 run's last sample
    fallen = replace(run, **{name: getattr(run, name)[: fall + 1] for name in
                             ("time", "target", "head", "dq", "tau", "cop", "frequency", "step", "phase")}, q=q)
    assert fallen.fell
    done = last[0]
    upright = replace(run, **{name: getattr(run, name)[:done] for name in
                              ("time", "target", "head", "q", "dq", "tau", "cop", "frequency", "step", "phase")})
    got, expected = fallen.steps(), upright.steps()
    assert list(got.frequency_hz) == [0.2, 0.3]  # the step of the fall is left out
    pd.testing.assert_frame_equal(got.reset_index(drop=True), expected.reset_index(drop=True))
    assert got.relative_phase_deg.abs().max() < 30  # the run is in phase there


def test_a_run_that_falls_in_its_first_step_has_no_step_to_report(dip):
    from dipfit.controller import ClosedLoop
    from dipfit.simulation import simulate

    run = simulate(ClosedLoop(dip), stepped([2.0, 0.3], periods=4, amplitude=0.5))
    assert run.fell and run.step[-1] == 2.0
    steps = run.steps()
    assert len(steps) == 0 and list(steps.columns)[:2] == ["frequency_hz", "relative_phase_deg"]
