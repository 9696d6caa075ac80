"""The paper's claims, reproduced by the default subject with the default gains.

Bonnet et al., sections IV and V: in-phase at low frequencies and anti-phase at high ones
(Fig. 6a), ankle torque larger in-phase and hip torque larger anti-phase (Fig. 6c), hip
amplitude larger anti-phase (Fig. 6b), the CoP kept in the base of support by the saturation
(Fig. 10c), an earlier transition with the saturation than without (Figs. 10 and 12: 0.5 against
0.6 Hz) and hysteresis between up and down chirps (Fig. 13).

Each claim is checked twice: against the paper's own window (the issue's acceptance criteria,
with the paper's section or figure), and pinned to what dipfit measured for this subject, so that
a regression far inside the paper's window (a phase of 2 deg becoming 40) still fails. The pins'
tolerances (``PIN``) are the resolution at which the project states these numbers (README, "What
the model reproduces"; docs/controller.md): half a unit of the last printed digit. They are far
above what can legitimately vary: the runs are deterministic (fixed-step RK4), and a step four
times finer moves the phases by 1e-5 deg, the transitions by 1e-6 Hz, the CoP by 5e-10 m and
the torque and amplitude ratios by 1e-5 (measured, substeps 3 against 12); platform float
differences are about 1e-9 relative. A change beyond a pin is a change of the model: update the
pinned value together with the README and docs that print it.
"""

import numpy as np
import pytest

from dipfit.analysis import chirp_transition, simulation_steps
from dipfit.controller import ClosedLoop
from dipfit.metrics import transition_frequency
from dipfit.protocols import chirp, stepped
from dipfit.simulation import simulate

#: Tolerances of the pinned values (see the module's docstring): half a unit of the printed digit.
PIN = {"phase_deg": 0.05,        # in-phase angles printed to 0.1 deg (README: 1.7 deg)
       "anti_phase_deg": 0.5,    # anti-phase printed in whole degrees (README: 176 deg)
       "hz": 0.0005,             # transitions printed to 1 mHz (README: 0.374, 0.637, 0.366/0.239 Hz)
       "ratio": 0.005,           # torque and amplitude ratios: 0.5 % (printed as "at every step")
       "cop_m": 0.0005,          # CoP printed to 1 mm (README: [-0.048, 0.116] m)
       "fall_s": 1.0}            # time of a fall: a step 4x finer moves it 0.16 s (321.36 -> 321.20)


@pytest.fixture(scope="module")
def runs(dip):
    on, off = ClosedLoop(dip), ClosedLoop(dip, saturation=False)
    result = {"on": simulate(on, stepped()), "off": simulate(off, stepped()),
              "up": simulate(on, chirp("up")), "down": simulate(on, chirp("down"))}
    result["steps_on"] = simulation_steps(result["on"]).set_index("frequency_hz")
    result["steps_off"] = simulation_steps(result["off"]).set_index("frequency_hz")
    return result


def test_saturation_keeps_the_body_up_and_the_cop_in_the_foot(runs):
    # Fig. 10c: with the saturation the CoP stays in the base of support; here it reaches both
    # ends of the functional one, [-0.048, 0.116] m (to 1e-9 m: the clamp is exact).
    for name in ("on", "up", "down"):
        assert not runs[name].fell, runs[name].message
        assert runs[name].cop_inside_bos(tolerance=1e-9)
        assert (runs[name].cop.min(), runs[name].cop.max()) == pytest.approx((-0.048, 0.116), abs=1e-9)
    # Without the constraint the CoP demand leaves the 20 cm foot (probe notes: past any foot):
    # measured -0.1823 to 0.2486 m, 13 cm beyond the toes at 0.65 Hz.
    assert not runs["off"].cop_inside_bos()
    assert runs["off"].cop.min() == pytest.approx(-0.1823, abs=PIN["cop_m"])
    assert runs["off"].cop.max() == pytest.approx(0.2486, abs=PIN["cop_m"])


def test_in_phase_at_low_and_anti_phase_at_high_frequency(runs):
    steps = runs["steps_on"]
    # The paper (Fig. 6a, section IV): in phase at low frequencies, anti-phase at high ones.
    assert (steps.loc[:0.25, "relative_phase_deg"] < 45).all()
    assert (steps.loc[[0.60, 0.65], "relative_phase_deg"] > 135).all()
    # Measured (old window: < 45 and > 135 deg only). The last step's phase is 2 deg lower than
    # in the study's extended protocol (175.8 deg there): the Hilbert transform's end effect.
    measured_low = {0.10: 1.337, 0.15: 1.653, 0.20: 1.669, 0.25: 1.150}
    measured_high = {0.60: 176.39, 0.65: 174.54}
    for frequency, phase in measured_low.items():
        assert steps.loc[frequency, "relative_phase_deg"] == pytest.approx(phase, abs=PIN["phase_deg"]), frequency
    for frequency, phase in measured_high.items():
        assert steps.loc[frequency, "relative_phase_deg"] == pytest.approx(phase, abs=PIN["anti_phase_deg"]), frequency


def test_transition_earlier_with_saturation_than_without(runs):
    on, off = runs["steps_on"], runs["steps_off"]
    f_on = transition_frequency(on.index, on.relative_phase_deg)
    f_off = transition_frequency(off.index, off.relative_phase_deg)
    # The paper: humans switch at about 0.4 Hz, its model at 0.5 Hz (section IV), and later without
    # the saturation (Figs. 10 and 12: 0.5 against 0.6 Hz); the window 0.35-0.60 Hz.
    assert 0.35 <= f_on <= 0.60
    assert f_off is None or f_off >= f_on + 0.02
    # Measured: 0.3742 Hz (functional base of support) and 0.6367 Hz.
    assert f_on == pytest.approx(0.3742, abs=PIN["hz"])
    assert f_off == pytest.approx(0.6367, abs=PIN["hz"])


def test_torque_and_amplitude_pattern_of_the_two_modes(runs):
    steps = runs["steps_on"]
    in_phase = steps[steps.relative_phase_deg < 45]
    anti_phase = steps[steps.relative_phase_deg > 135]
    # Fig. 6c: ankle torque larger in phase, hip torque larger anti-phase; Fig. 6b: the hip moves
    # more anti-phase.
    assert len(in_phase) >= 5 and len(anti_phase) >= 2
    assert (in_phase.ankle_torque_amp_nm > in_phase.hip_torque_amp_nm).all()
    assert (anti_phase.ankle_torque_amp_nm < anti_phase.hip_torque_amp_nm).all()
    assert (anti_phase.hip_ptp_deg > anti_phase.ankle_ptp_deg).all()
    # Measured: 0.10-0.35 Hz in phase, 0.40-0.65 Hz anti-phase; the ankle's torque 2.67-3.10 times
    # the hip's in phase, 0.40-0.70 times anti-phase; the hip's amplitude 5.15-5.25 times the
    # ankle's anti-phase (the old checks only asked for more than 1).
    assert in_phase.index.tolist() == pytest.approx([0.10, 0.15, 0.20, 0.25, 0.30, 0.35])
    assert anti_phase.index.tolist() == pytest.approx([0.40, 0.45, 0.50, 0.55, 0.60, 0.65])
    torque_in = in_phase.ankle_torque_amp_nm / in_phase.hip_torque_amp_nm
    torque_anti = anti_phase.ankle_torque_amp_nm / anti_phase.hip_torque_amp_nm
    amplitude_anti = anti_phase.hip_ptp_deg / anti_phase.ankle_ptp_deg
    assert (torque_in.min(), torque_in.max()) == pytest.approx((2.669, 3.102), rel=PIN["ratio"])
    assert (torque_anti.min(), torque_anti.max()) == pytest.approx((0.4043, 0.7041), rel=PIN["ratio"])
    assert (amplitude_anti.min(), amplitude_anti.max()) == pytest.approx((5.154, 5.255), rel=PIN["ratio"])


def test_hysteresis_between_up_and_down_chirps(runs):
    up, down = chirp_transition(runs["up"]), chirp_transition(runs["down"])
    # Fig. 13: the up chirp switches later than the down chirp (the issue: by 0.03 Hz at least).
    assert up is not None and down is not None
    assert up - down >= 0.03
    # Measured: 0.3633 against 0.2388 Hz (README and docs/controller.md's first table still print
    # 0.366 for the up chirp; docs/controller.md's passive-joints table has 0.363).
    assert up == pytest.approx(0.3633, abs=PIN["hz"])
    assert down == pytest.approx(0.2388, abs=PIN["hz"])


@pytest.mark.parametrize("strategy", ["paper-clamp", "paper-hip"])
def test_the_strict_readings_of_the_paper_fall(dip, strategy):
    # Evidence for docs/controller.md: clamping the ankle (with or without handing the task to
    # the hip) loses balance once the saturation lasts (probe notes, 'Saturation variants').
    result = simulate(ClosedLoop(dip, strategy=strategy), stepped())
    assert result.fell
    assert 0.35 <= result.frequency[-1] <= 0.5
    assert np.all(np.isfinite(result.q))
    # Measured: both fall in the 0.40 Hz step, under 3 s into it (at 321.4 and 321.2 s; it starts at 318.6 s).
    assert result.frequency[-1] == pytest.approx(0.40)
    fall = {"paper-clamp": 321.36, "paper-hip": 321.23}[strategy]
    assert result.time[-1] == pytest.approx(fall, abs=PIN["fall_s"])
