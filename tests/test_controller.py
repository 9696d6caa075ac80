"""The controller: its torque law, the CoP thresholds, the smooth variant, and bad options."""

import numpy as np
import pytest

from dipfit.controller import (
    DEFAULT_GAINS,
    GAIN_NAMES,
    ClosedLoop,
    ControllerError,
    Gains,
    Takeover,
)
from dipfit.protocols import stepped
from dipfit.simulation import simulate

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def loops(dip):
    return {
        "off": ClosedLoop(dip, saturation=False),
        "takeover": ClosedLoop(dip),
        "paper-clamp": ClosedLoop(dip, strategy="paper-clamp"),
        "paper-hip": ClosedLoop(dip, strategy="paper-hip"),
    }


def nominal_torque(dip, gains, q, dq, x_t, dx_t):
    """The contracts' torque law, from the model's numeric helpers only."""
    jac = dip.head_jacobian(q)[0]
    pinv = jac / (jac @ jac)
    e = x_t - dip.head_position(q)
    de = dx_t - jac @ dq
    kp, kd = np.array(gains.kp), np.array(gains.kd)
    return kp * pinv * e + kd * pinv * de - np.array(gains.stiffness) * q - np.array(gains.damping) * dq


def random_inputs(loop, n):
    states = np.zeros((loop.n_states, n))
    states[0:2] = RNG.uniform(-0.15, 0.15, (2, n))
    states[2:4] = RNG.uniform(-0.5, 0.5, (2, n))
    targets = np.vstack([RNG.uniform(-0.1, 0.2, n), RNG.uniform(-0.5, 0.5, n),
                         RNG.uniform(-1, 1, n), np.full(n, 0.1)])
    return states, targets


def test_without_saturation_the_torque_is_exactly_pd_plus_passive(dip, loops):
    loop = loops["off"]
    states, targets = random_inputs(loop, 50)
    out = loop.outputs(states, targets, DEFAULT_GAINS.to_vector())
    for k in range(50):
        expected = nominal_torque(dip, DEFAULT_GAINS, states[0:2, k], states[2:4, k], *targets[0:2, k])
        np.testing.assert_allclose(out["tau"][k], expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ["paper-clamp", "paper-hip", "takeover"])
def test_saturated_cop_stays_in_the_foot_and_sits_on_the_edge_when_clamped(dip, loops, name):
    loop = loops[name]
    heel, toe = loop.bos
    states, targets = random_inputs(loop, 400)
    out = loop.outputs(states, targets, DEFAULT_GAINS.to_vector())
    cop, tau, tau_nominal = out["cop"], out["tau"], out["tau_nominal"]
    assert np.all(cop >= heel - 1e-9) and np.all(cop <= toe + 1e-9)
    # The CoP recomputed by the model from the applied torque is the same number.
    for k in range(0, 400, 37):
        q, dq = states[0:2, k], states[2:4, k]
        assert dip.center_of_pressure(q, dq, tau[k]) == pytest.approx(cop[k], abs=1e-12)
    if name == "paper-clamp":
        clamped = np.abs(tau[:, 0] - tau_nominal[:, 0]) > 1e-9
        assert 20 < clamped.sum() < 380  # the sample has both cases
        on_edge = np.isclose(cop[clamped], heel, atol=1e-9) | np.isclose(cop[clamped], toe, atol=1e-9)
        assert on_edge.all()
        # Probe notes: the toe limit is the LOWER ankle-torque bound (x_cop falls as tau_ankle grows).
        at_toe = np.isclose(cop[clamped], toe, atol=1e-9)
        assert np.all(tau[clamped][at_toe, 0] > tau_nominal[clamped][at_toe, 0])


def test_takeover_at_rest_is_the_paper_controller(dip, loops):
    # With the take-over memory at zero the design torque is tau0 exactly (docs/controller.md).
    on, off = loops["takeover"], loops["off"]
    states, targets = random_inputs(on, 200)
    p = DEFAULT_GAINS.to_vector()
    a, b = on.outputs(states, targets, p), off.outputs(states[0:4], targets, p)
    inside = np.abs(a["tau"][:, 0] - a["tau_nominal"][:, 0]) < 1e-12
    assert inside.sum() > 20
    np.testing.assert_allclose(a["tau"][inside], b["tau"][inside], rtol=1e-12, atol=1e-9)


def test_standing_target_puts_the_com_over_mid_foot(dip, loops):
    loop = loops["takeover"]
    centre = loop.standing_target()
    q = loop.equilibrium(centre)
    assert dip.center_of_mass(q)[0] == pytest.approx(sum(loop.bos) / 2, abs=1e-9)
    assert dip.head_position(q) == pytest.approx(centre, abs=0.01)  # the head is near its target
    assert 0 < q[0] < np.radians(5) and 0 < q[1] < np.radians(5)  # a small forward lean
    r = np.array([centre, 0, 0, centre])
    x0 = loop.initial_state(centre)
    np.testing.assert_allclose(np.array(loop.ode_fn(x0, r, loop.gains.to_vector())).ravel(), 0.0, atol=1e-9)


def test_smooth_saturation_converges_to_the_exact_one(dip):
    protocol = stepped([0.35, 0.45], periods=8)
    exact = simulate(ClosedLoop(dip), protocol)
    errors = [np.abs(simulate(ClosedLoop(dip, sharpness=beta), protocol).q - exact.q).max()
              for beta in (3.0, 10.0, 30.0)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < np.radians(0.01)
    assert errors[1] < errors[0] / 4  # about O(beta^-2): at least a factor 4 per factor 3.3


def test_rk4_is_fourth_order_on_the_smooth_loop(loops):
    loop = loops["off"]
    protocol = stepped([0.3, 0.5], periods=5)
    reference = simulate(loop, protocol, substeps=32).q
    e1 = np.abs(simulate(loop, protocol, substeps=1).q - reference).max()
    e2 = np.abs(simulate(loop, protocol, substeps=2).q - reference).max()
    assert 10 < e1 / e2 < 24  # 2^4 = 16 for a fourth-order method, across the frequency change


def test_gains_round_trip_and_names():
    g = Gains(kp=(1, 2), kd=(3, 4), stiffness=(5, 6), damping=(7, 8))
    np.testing.assert_array_equal(g.to_vector(), np.arange(1, 9))
    assert Gains.from_vector(g.to_vector()) == g
    assert list(g.to_dict()) == list(GAIN_NAMES)


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda dip: Gains(kp=(-1, 2), kd=(1, 1), stiffness=(1, 1), damping=(1, 1)), "not negative"),
        (lambda dip: Gains(kp=(1,), kd=(1, 1), stiffness=(1, 1), damping=(1, 1)), "two numbers"),
        (lambda dip: Gains.from_vector([1, 2, 3]), "expected 8"),
        (lambda dip: ClosedLoop(dip, strategy="magic"), "unknown"),
        (lambda dip: ClosedLoop(dip, strategy="none"), "saturation=False"),
        (lambda dip: ClosedLoop(dip, sharpness=-1.0), "positive"),
        (lambda dip: Takeover(ankle_share=2.0), r"\[0, 1\]"),
        (lambda dip: Takeover(rise_time=float("nan")), "finite"),
        (lambda dip: Takeover(decay_time=0.0), "positive"),
        (lambda dip: Takeover(latch_share=0.0), r"\(0, 0.5\]"),  # a ramp of width 0: NaN states
        (lambda dip: Takeover(latch_share=0.6), r"\(0, 0.5\]"),  # never fully latched (z <= 1)
        (lambda dip: ClosedLoop(dip, bos="toes"), "unknown"),
        (lambda dip: ClosedLoop(dip, bos=(0.05, 0.2)), "heel < 0 < toe"),
        (lambda dip: ClosedLoop(dip, bos=(-0.5, 0.9)), "beyond the foot"),  # the CoP cannot leave the foot
        (lambda dip: ClosedLoop(dip, bos=(dip.body.foot.heel, dip.body.foot.toe + 0.01)), "beyond the foot"),
        (lambda dip: ClosedLoop(dip, Gains(kp=(0, 0), kd=(0, 0), stiffness=(0, 0), damping=(0, 0))), "upright"),
    ],
)
def test_bad_controller_options_are_refused(dip, make, words):
    with pytest.raises(ControllerError, match=words):
        make(dip)


def test_the_foot_itself_is_a_valid_explicit_base_of_support(dip):
    foot = dip.body.foot
    assert ClosedLoop(dip, bos=(foot.heel, foot.toe)).bos == (foot.heel, foot.toe)
    assert ClosedLoop(dip, bos=(foot.heel / 2, foot.toe / 2)).bos == (foot.heel / 2, foot.toe / 2)


def test_gains_that_cannot_stand_are_refused_with_the_joint_and_condition_that_fail(dip):
    # Each message follows from the body alone: m g h of everything above the ankle, m g c of the
    # trunk about the hip (gains.body_units), computed here from the segments.
    body, g = dip.body, dip.gravity
    mgc = body.trunk.mass * g * body.trunk.com
    default = Gains.default_for(body)
    weak_hip = Gains(kp=(default.kp[0], 0.5 * mgc), kd=default.kd, stiffness=(default.stiffness[0], 0.0),
                     damping=default.damping)
    with pytest.raises(ControllerError) as refused:
        ClosedLoop(dip, weak_hip)
    message = str(refused.value)
    assert f"at the hip kp + stiffness = {0.5 * mgc:.4g} N m/rad must exceed the trunk's m g c = {mgc:.0f}" in message
    assert "ankle" not in message.split("):", 1)[1]  # the ankle holds: not named as a cause
    undamped = Gains(kp=default.kp, kd=(0, 0), stiffness=default.stiffness, damping=(0, 0))
    with pytest.raises(ControllerError, match=r"the ankle has no damping .*the hip has no damping"):
        ClosedLoop(dip, undamped)
    # Both joints pass their own conditions, so the message must not blame one of them.
    coupled = Gains(kp=(1e9, default.kp[1]), kd=(1e9, default.kd[1]), stiffness=default.stiffness,
                    damping=default.damping)
    with pytest.raises(ControllerError, match="gains together are unstable"):
        ClosedLoop(dip, coupled)


def test_virtual_machine_fallback_gives_the_compiled_result(dip, monkeypatch):
    # Without a C compiler the same step runs as a CasADi mapaccum; the numbers must not change.
    from dipfit import simulation as simulate_module

    protocol = stepped([0.3, 0.6], periods=3)
    compiled_run = simulate(ClosedLoop(dip), protocol)
    monkeypatch.setenv("DIPFIT_NO_COMPILE", "1")
    simulate_module._integrator.cache_clear()
    try:
        vm_run = simulate(ClosedLoop(dip), protocol)
    finally:
        simulate_module._integrator.cache_clear()
    np.testing.assert_allclose(vm_run.q, compiled_run.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(vm_run.cop, compiled_run.cop, rtol=0, atol=1e-12)


def test_rk4_gain_is_the_series_of_exp_and_holds_real_modes_to_2_785():
    from dipfit.simulation import rk4_gain

    z = np.array([0.01, -0.02 + 0.01j, 0.005j])
    np.testing.assert_allclose(rk4_gain(z), np.abs(np.exp(z)), rtol=1e-10)  # R(z) = e^z + O(z^5)
    # RK4's stability interval on the negative real axis ends at -2.7853 (Hairer & Wanner, Solving
    # Ordinary Differential Equations II, section IV.2, Fig. 2.1); on the imaginary axis at 2 sqrt 2.
    assert rk4_gain(-2.78) < 1 < rk4_gain(-2.79)
    assert rk4_gain(2.82j) < 1 < rk4_gain(2.84j)


def test_a_step_too_coarse_for_the_saturated_loop_says_so_instead_of_reporting_a_fall(dip):
    from dipfit.simulation import Simulation

    loop = ClosedLoop(dip)
    coarse = Simulation(loop, stepped(), sample_rate=50, substeps=1).run()  # h = 20 ms
    assert not coarse.success and coarse.unstable_step is not None
    assert coarse.message.startswith("the RK4 step h = 20 ms is unstable") and "give more substeps" in coarse.message
    # The mode it names is one of the loop's, at a state of the run before it diverged: a decaying
    # mode that h = 20 ms amplifies, held by the step the message gives.
    mode = complex(coarse.message.split("mode of ")[1].split(" 1/s")[0].replace(" ", ""))
    limit = float(coarse.message.split("up to h = ")[1].split(" ms")[0]) * 1e-3
    from dipfit.simulation import rk4_gain

    assert mode.real < 0 and rk4_gain(0.020 * mode) > 1 and abs(rk4_gain(limit * mode) - 1) < 0.01
    # At the fit's step (one RK4 step a 100 Hz sample) the same run is stable and matches the default.
    fine = Simulation(loop, stepped(), sample_rate=100, substeps=1).run()
    reference = simulate(loop, stepped())
    assert fine.success and fine.unstable_step is None
    np.testing.assert_allclose(fine.steps().relative_phase_deg, reference.steps().relative_phase_deg, atol=0.05)


def test_a_fall_of_the_paper_clamp_is_still_a_fall_not_a_step_artefact(loops):
    run = simulate(loops["paper-clamp"], stepped())  # probe notes: the clamp alone cannot hold 0.4 Hz
    assert run.fell and run.unstable_step is None and run.message.startswith("fell at t =")


@pytest.mark.parametrize("options", [
    {},  # the defaults: the take-over, the functional base of support, the state memory
    {"strategy": Takeover(decay_time=10.0), "sharpness": 10.0, "bos": (-0.04, 0.1), "memory": "input",
     "passive": "cubic"},
    {"saturation": False, "memory": "input", "passive": "riener-edrich"},
])
def test_a_loop_built_from_its_dict_is_the_same_loop(dip, options):
    # to_dict / from_dict carry the fit's loop into a joblib worker: the rebuilt loop must have the
    # same parameters and give the same closed-loop dynamics, at a random state and input.
    gains = Gains.from_vector(Gains.default_for(dip.body).to_vector() * RNG.uniform(0.95, 1.05, 8))
    loop = ClosedLoop(dip, gains, **options)
    again = ClosedLoop.from_dict(loop.to_dict())
    assert again is not loop and again.dip is not loop.dip
    assert again.parameter_names == loop.parameter_names and again.state_names == loop.state_names
    np.testing.assert_array_equal(again.parameter_vector(), loop.parameter_vector())
    assert (again.saturation, again.strategy_name, again.passive_name, again.memory, again.bos_name, again.bos,
            again.sharpness, again.n_inputs) == (loop.saturation, loop.strategy_name, loop.passive_name,
                                                 loop.memory, loop.bos_name, loop.bos, loop.sharpness, loop.n_inputs)
    x = np.concatenate([RNG.uniform(-0.05, 0.05, 2), RNG.uniform(-0.2, 0.2, 2),
                        RNG.uniform(0, 0.5, loop.n_states - 4)])
    r = np.concatenate([RNG.uniform(-0.02, 0.05, 4), RNG.uniform(0, 1, loop.n_inputs - 4)])
    p = loop.parameter_vector()
    np.testing.assert_array_equal(np.array(again.ode_fn(x, r, p)), np.array(loop.ode_fn(x, r, p)))
