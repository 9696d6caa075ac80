"""The sensorimotor delay: the history buffer's integration, the delayed controller, and the
largest delay the upright loop tolerates against an independent derivation and simulation."""

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import fsolve

from dipfit.controller import ClosedLoop
from dipfit.errors import ControllerError
from dipfit.integrate import DelayedSteps
from dipfit.protocols import stepped
from dipfit.simulation import Simulation, simulate


def _scalar_delay_equation(a: float, delay: float, dt: float, substeps: int, until: float) -> float:
    """y' = -a y(t - delay), y = 1 before 0, integrated by DelayedSteps: the error at ``until``
    against the method-of-steps solution sum_k (-a)^k (t - (k - 1) delay)^k / k! (Bellman &
    Cooke 1963, Differential-Difference Equations, ch. 3)."""
    x, y, r, p = (ca.SX.sym(name, 1) for name in ("x", "y", "r", "p"))
    steps = DelayedSteps(ca.Function("f", [x, y, r, p], [-a * y]), delay, dt, substeps)
    history = ca.SX.sym("h", steps.n_history)
    stages = ca.SX.sym("s", 1, 2 * substeps + 1)
    nxt, hist, _ = steps.sample(x, history, stages, p)
    one = ca.Function("one", [x, history, stages, p], [nxt, hist])
    n = round(until / dt)
    state, buffer = np.array([1.0]), steps.history_at([1.0])
    for _ in range(n):
        state, buffer = (np.array(v).ravel() for v in one(state, buffer, np.zeros((1, 2 * substeps + 1)), 0.0))
    t = n * dt
    exact = sum((-a) ** k * (t - (k - 1) * delay) ** k / math.factorial(k) for k in range(int(t // delay) + 2))
    return float(state[0] - exact)


def test_history_buffer_keeps_fourth_order_on_a_delay_equation():
    # The delay a whole number of samples: RK4 with the Hermite history keeps order 4 (each
    # halving of the sample divides the error by 16); measured 3.5e-7, 2.2e-8, 1.4e-9.
    errors = [abs(_scalar_delay_equation(1.3, 0.5, dt, 1, 3.0)) for dt in (0.1, 0.05, 0.025)]
    assert errors[0] < 1e-6
    for coarse, fine in itertools.pairwise(errors):
        assert 12 < coarse / fine < 20
    # A delay between samples is interpolated, not rounded: still within 2e-5 at a sample of
    # 0.07 s (measured 1.1e-5; rounding 0.5 s to 0.49 s would move y(2.8) by 1e-2).
    assert abs(_scalar_delay_equation(1.3, 0.5, 0.07, 1, 2.8)) < 2e-5
    # A delay of exactly one sample reads the sample's own start.
    assert abs(_scalar_delay_equation(1.3, 0.1, 0.1, 2, 3.0)) < 1e-6


def test_delay_is_refused_when_it_cannot_be_used(dip):
    for bad in (-0.01, float("nan"), 5.0, "soon"):
        with pytest.raises(ControllerError, match="delay"):
            ClosedLoop(dip, delay=bad)
    with pytest.raises(ControllerError, match=r"sampling interval.*sample_rate"):
        Simulation(ClosedLoop(dip, saturation=False, delay=0.004), stepped([0.2], periods=1))
    with pytest.raises(ValueError, match="sampling interval"):
        DelayedSteps(ClosedLoop(dip).delayed_ode_fn, 0.004, 0.01, 3)


def test_delay_travels_with_the_loop(dip):
    loop = ClosedLoop(dip, delay=0.12)
    again = ClosedLoop.from_dict(loop.to_dict())
    assert again.delay == 0.12 and loop.variant(saturation=False).delay == 0.12
    assert "delay 120 ms" in repr(loop) and "delay" not in repr(ClosedLoop(dip))
    old = {k: v for k, v in ClosedLoop(dip).to_dict().items() if k != "delay"}  # an older dipfit's
    assert ClosedLoop.from_dict(old).delay == 0.0


def test_no_delay_is_the_loop_as_before(dip):
    protocol = stepped([0.2, 0.6], periods=2)
    before, now = simulate(ClosedLoop(dip), protocol), simulate(ClosedLoop(dip, delay=0.0), protocol)
    assert np.array_equal(before.q, now.q) and np.array_equal(before.tau, now.tau)


def test_controller_acts_on_the_state_of_delay_ago(dip):
    # Delay of 10 samples: the torque applied at sample n, less the passive joints' torque at n,
    # is the loop without delay evaluated on the body's state of sample n - 10 (its hidden states
    # and the target of sample n), less the passive torque there: the active torque is a delayed
    # copy, the passive one is not.
    k = 10
    loop = ClosedLoop(dip, delay=k / 100)
    sim = Simulation(loop, stepped([0.2, 0.6], periods=3))
    states, outputs = sim.integrate()
    tau = loop.unpack_outputs(outputs)["tau"]
    g = loop.gains
    passive = -(states[:2].T * g.stiffness) - states[2:4].T * g.damping  # (N, 2) [N m]
    seen = np.vstack([states[:4, :-k], states[4:, k:]])  # body of n - k, hidden states of n
    undelayed = loop.variant(delay=0.0).outputs(seen, sim.stages[k:, :4].T, loop.parameter_vector())["tau"]
    # Up to the fall: with 100 ms the take-over's hip mode does not hold the body (docs/studies.md).
    upright = np.flatnonzero(np.all(np.abs(states[:2]) < 1.0, axis=0))[-1] - k
    gap = tau[k:] - passive[k:] - (undelayed - passive[:-k])
    assert np.abs(gap[:upright]).max() < 1e-8
    # ... and the take-over did act before it (the check covers the saturation's estimate).
    assert loop.unpack_outputs(outputs)["takeover"][k:][:upright].max() > 0.9


def _joint_space_determinant(dip, loop: ClosedLoop):
    """det(s^2 M0 + s (D + e^{-s tau} Kd P) + S + G0 + e^{-s tau} Kp P) as a function of (s, tau),
    derived in joint space: M0 ddq + G0 q = tau about upright (M0, G0 the mass matrix and the
    potential's Hessian, dipfit.model.Linearization), the passive joints tau_p = -S q - D dq on
    the present state, and the head task delayed: tau_c = -diag(kp) J+ J q(t - tau) - diag(kd)
    J+ J dq(t - tau), J+ J = J^T J / (J J^T), the target at the upright head."""
    lin = dip.linearization
    jac = np.asarray(dip.head_jacobian(np.zeros(2))).reshape(1, 2)
    proj = jac.T @ jac / (jac @ jac.T).item()
    g = loop.gains
    kp, kd = np.diag(g.kp) @ proj, np.diag(g.kd) @ proj
    stiff = np.diag(g.stiffness) + lin.G0

    def det(s, tau):
        return np.linalg.det(s**2 * lin.M0 + s * np.diag(g.damping) + stiff + np.exp(-s * tau) * (kp + s * kd))

    return det


def _root(det, tau, guess):
    """The root s of det(s, tau) = 0 nearest ``guess`` (complex), by fsolve on (Re s, Im s)."""
    def residual(v):
        d = det(v[0] + 1j * v[1], tau)
        return [d.real, d.imag]

    v = fsolve(residual, [guess.real, guess.imag], xtol=1e-13)
    return complex(v[0], v[1])


def _joint_space_onset(dip, loop: ClosedLoop) -> tuple[float, float]:
    """(critical delay [s], frequency [rad/s]): the smallest delay with a root s = i w, found from
    a grid of starts without the loop's own search."""
    det = _joint_space_determinant(dip, loop)

    def residual(v):
        d = det(1j * v[0], v[1])
        return [d.real, d.imag]

    found = []
    for w0 in np.linspace(2.0, 40.0, 20):
        for tau0 in (0.05, 0.1, 0.2, 0.4):
            v, _, ok, _ = fsolve(residual, [w0, tau0], full_output=True, xtol=1e-13)
            if ok == 1 and v[0] > 0 and v[1] > 0 and abs(det(1j * v[0], v[1])) < 1e-9 * abs(det(1j * v[0], 0.0)):
                found.append((v[1] % (2 * np.pi / v[0]), v[0]))
    return min(found)


def test_critical_delay_matches_the_joint_space_characteristic_equation(dip):
    loop = ClosedLoop(dip, saturation=False)
    tau_c, w_c = _joint_space_onset(dip, loop)
    (delay, frequency), *_ = loop.delay_crossings()
    assert delay == pytest.approx(tau_c, rel=1e-6)
    assert 2 * np.pi * frequency == pytest.approx(w_c, rel=1e-6)
    assert loop.critical_delay() == delay
    # The paper's subject with its default gains: 201 ms at 1.29 Hz, within the 100-200 ms of
    # human loops (Peterka 2002) and so longer than the delays checked in the delay study.
    assert 0.19 < delay < 0.21 and 1.2 < frequency < 1.4


def test_critical_delay_on_bodies_the_project_does_not_contain():
    # Three adults drawn at random (tests/test_bodies.py's generator, another seed), each with its
    # default gains: the loop's search and the joint-space equation agree, and the hip alone
    # (the take-over's hip mode) tolerates far less than the whole upright loop.
    from dipfit.model import DIP
    from dipfit.studies.delay import hip_critical_delay
    from test_bodies import random_bodies

    for body in random_bodies(3, seed=20261220):
        dip = DIP(body)
        loop = ClosedLoop(dip, saturation=False)
        tau_c, w_c = _joint_space_onset(dip, loop)
        (delay, frequency), *_ = loop.delay_crossings()
        assert delay == pytest.approx(tau_c, rel=1e-6), (body.mass, body.height)
        assert 2 * np.pi * frequency == pytest.approx(w_c, rel=1e-6)
        assert hip_critical_delay(loop)[0] < 0.25 * delay


def test_simulated_sway_grows_past_the_critical_delay_and_decays_before(dip):
    # Just below and above the critical delay, a small lean sways at the rightmost root of the
    # characteristic equation (solved in joint space): its frequency, and its growth or decay.
    loop = ClosedLoop(dip, saturation=False)
    tau_c, (_, frequency) = loop.critical_delay(), loop.delay_crossings()[0]
    det = _joint_space_determinant(dip, loop)
    head = float(dip.head_position(np.zeros(2)))
    protocol = stepped([0.1], periods=1, amplitude=1e-9, offset=head)  # a target standing still
    for share in (0.95, 1.05):
        root = _root(det, share * tau_c, 2j * np.pi * frequency)
        assert (root.real < 0) == (share < 1)
        run = simulate(loop.variant(delay=share * tau_c), protocol, q0=[0.002, 0.0])
        ankle, t = run.q[:, 0], run.time
        window = (t > 2) & (t < 6)
        crossing = t[window][:-1][np.diff(np.sign(ankle[window])) != 0]
        measured = (len(crossing) - 1) / 2 / (crossing[-1] - crossing[0])
        assert measured == pytest.approx(root.imag / (2 * np.pi), rel=0.02)  # 1.451 / 1.201 Hz
        # The envelope's growth rate from 2-4 s to 6-8 s (measured -0.26 and 0.64 1/s against the
        # roots' -0.23 and 0.57: the other, faster decaying modes still add to the first window).
        growth = np.log(np.abs(ankle[(t > 6) & (t < 8)]).max() / np.abs(ankle[(t > 2) & (t < 4)]).max()) / 4.0
        assert growth == pytest.approx(root.real, abs=0.1)


def test_fit_refuses_a_delayed_loop(dip):
    from dipfit.errors import FitError
    from dipfit.fitting.api import fit_records

    with pytest.raises(FitError, match=r"delay of 100 ms.*variant\(delay=0\)"):
        fit_records(ClosedLoop(dip, memory="input", delay=0.1), [])


@pytest.mark.slow  # 20 s: eight stepped and chirp runs per delay, and a bisection at 1 kHz
def test_quick_delay_study(tmp_path):
    import subprocess
    import sys

    import pandas as pd

    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "study", "delay", "--quick", "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(tmp_path / "out" / "delay.csv").set_index("delay_s")
    limits = pd.read_csv(tmp_path / "out" / "delay_limits.csv").iloc[0]
    assert (tmp_path / "out" / "delay.png").stat().st_size > 10_000
    assert table.loc[0.0, "all_claims"]  # no delay: the paper's claims, as tests/test_paper_claims.py
    # 50 ms: the in-phase steps hold, but the take-over's hip mode does not (it falls at the switch).
    assert table.loc[0.05, "in_phase_low"] and not table.loc[0.05, "upright"]
    assert limits.decays_below and limits.grows_above
    assert limits.critical_delay_s == pytest.approx(0.2014, abs=5e-4)
    assert 0 <= limits.stepped_survives_up_to_s < limits.stepped_falls_at_s <= 0.05


def test_hip_alone_critical_delay_is_a_root_that_crosses(dip):
    # The take-over's hip mode: the trunk on the hip's own PD, the legs held. At the critical
    # delay s = i w solves I s^2 + d s + k + G + e^{-s tau} (kd s + kp) = 0, and the root moves
    # from the left half-plane (0.95 tau) to the right (1.05 tau). The paper's subject: 22 ms at
    # 11 Hz, far below the 201 ms of the whole upright loop.
    from dipfit.studies.delay import hip_critical_delay

    loop = ClosedLoop(dip)
    tau, frequency = hip_critical_delay(loop)
    lin, g = dip.linearization, loop.gains

    def det(s, t):
        return (lin.M0[1, 1] * s**2 + g.damping[1] * s + g.stiffness[1] + lin.G0[1, 1]
                + np.exp(-s * t) * (g.kd[1] * s + g.kp[1]))

    w = 2 * np.pi * frequency
    assert abs(det(1j * w, tau)) < 1e-8 * abs(g.kd[1] * w)
    below, above = _root(det, 0.95 * tau, 1j * w), _root(det, 1.05 * tau, 1j * w)
    assert below.real < 0 < above.real
    assert 0.015 < tau < 0.03 and 9 < frequency < 13


def test_delayed_run_is_the_same_without_a_compiler(dip, monkeypatch):
    # The history buffer rides in the state of CasADi's mapaccum where no C compiler exists; the
    # run keeps the loop's own rows there too.
    protocol = stepped([0.5], periods=1)
    compiled = simulate(ClosedLoop(dip, delay=0.1), protocol)  # the loop of the delayed-copy check
    monkeypatch.setenv("DIPFIT_NO_COMPILE", "1")
    virtual = simulate(ClosedLoop(dip, delay=0.1), protocol)
    assert virtual.q.shape == compiled.q.shape
    assert np.abs(virtual.q - compiled.q).max() < 1e-12 and np.abs(virtual.tau - compiled.tau).max() < 1e-9


@pytest.mark.slow  # three loops compiled at three sampling rates: 15 s on a cold cache
def test_delayed_loop_converges_at_fourth_order_across_a_frequency_change(dip):
    # The target's velocity jumps at a step's start (moved to a sample): the history keeps the
    # rate on each side of it, so RK4 with the interpolated history keeps its order there too.
    # Measured against a 2 kHz run: 2.2e-8 rad at 100 Hz, 1.4e-9 at 200 Hz (the largest just
    # after the change's delayed echo, t = 20.7 s); one rate per sample instead gives 4e-5 rad.
    loop = ClosedLoop(dip, saturation=False, delay=0.1)
    protocol = stepped([0.2, 0.6], periods=4)
    reference = Simulation(loop, protocol, sample_rate=2000.0, substeps=1).integrate()[0]
    errors = []
    for rate in (100, 200):
        run = Simulation(loop, protocol, sample_rate=float(rate)).integrate()[0]
        ref = reference[:2, :: 2000 // rate][:, : run.shape[1]]
        errors.append(np.abs(run[:2, : ref.shape[1]] - ref).max())
    assert errors[0] < 1e-7 and 10 < errors[0] / errors[1] < 25


def test_a_saved_delayed_run_records_its_delay(dip, tmp_path):
    from dipfit.simulation import write_simulation_files

    class NoFigures:  # the figures are another test's concern
        @staticmethod
        def draw(path, figure, *args, **options) -> None:
            pass

    protocol = stepped([0.2], periods=2)
    delayed = write_simulation_files(simulate(ClosedLoop(dip, delay=0.1), protocol), tmp_path, figures=NoFigures())
    plain = write_simulation_files(simulate(ClosedLoop(dip), protocol), tmp_path, figures=NoFigures())
    assert delayed["delay_s"] == 0.1 and "delay_s" not in plain


def test_a_still_body_stays_still_with_a_delay(dip):
    # The delay moves no equilibrium, and the history starts as the body standing still: from the
    # still posture, the target at rest (1e-9 m of motion), nothing moves. A history of zeros
    # (upright) instead feeds the controller a 1.5 deg error at the start (measured: 3.7 deg of sway).
    loop = ClosedLoop(dip, delay=0.1)
    protocol = stepped([0.1], periods=1, amplitude=1e-9)
    run = simulate(loop, protocol)
    still = loop.equilibrium(run.protocol.offset)
    assert np.abs(run.q - still).max() < 1e-7 and np.abs(run.dq).max() < 1e-7
