"""The passive joints: the linear model is the paper's loop unchanged, the Riener-Edrich model is
their published curves in dipfit's conventions, the cubic model is its formula, and all three
keep the paper's subject upright on the stepped protocol."""

import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dipfit
from dipfit import Body, Gains
from dipfit._names import GAIN_NAMES, PASSIVE
from dipfit.controller import (
    PASSIVE_MODELS,
    ClosedLoop,
    ControllerError,
    CubicPassive,
    LinearPassive,
    LoopTerms,
    RienerEdrich,
    passive_by_name,
)
from dipfit.protocols import stepped
from dipfit.simulation import simulate

SRC = str(Path(__file__).resolve().parents[1] / "src")
RNG = np.random.default_rng(14)


def passive_fn(passive):
    """The passive model as a numeric function (q, dq, stiffness, damping) -> tau [N m]."""
    q, dq, k, b = (ca.SX.sym(n, 2) for n in ("q", "dq", "k", "b"))
    return ca.Function("tau_p", [q, dq, k, b], [passive.torque(q, dq, k, b)])


def published_moments(hip_deg, knee_deg, ankle_deg):
    """Riener and Edrich 1999 (J Biomech 32:539-544), their double-exponential model, typed here
    from the equations on its own: degrees; hip flexion, knee flexion and ankle plantarflexion
    positive; one leg; moments [N m] positive towards the positive angle."""
    h, k, a = hip_deg, knee_deg, ankle_deg
    hip = math.exp(1.4655 - 0.0034 * k - 0.0750 * h) - math.exp(1.3403 - 0.0226 * k + 0.0305 * h) + 8.072
    ankle = math.exp(2.1016 - 0.0843 * a - 0.0176 * k) - math.exp(-7.9763 + 0.1949 * a + 0.0008 * k) - 1.792
    return hip, ankle


@pytest.fixture(scope="module")
def linear_loop(dip):
    return ClosedLoop(dip)


# -- the linear model is today's loop -----------------------------------------------------------
def test_linear_loop_is_bit_for_bit_the_papers_expression(dip, linear_loop):
    """The nominal and passive torques are the very expressions of the loop before passive models
    existed (dipfit 0.1: ``kp J+ e + kd J+ de - stiffness q - damping dq``), so every number the
    loop gives is unchanged to the last bit."""
    x, r, p = ca.SX.sym("x", linear_loop.n_states), ca.SX.sym("r", 4), ca.SX.sym("p", 8)
    q, dq = x[0:2], x[2:4]
    terms = LoopTerms(linear_loop, q, dq, r, p)
    jac = dip.head_jacobian_fn(q)
    e = r[0] - dip.head_position_fn(q)
    de = r[1] - ca.mtimes(jac, dq)
    pinv = jac.T / ca.mtimes(jac, jac.T)
    legacy = p[0:2] * pinv * e + p[2:4] * pinv * de - p[4:6] * q - p[6:8] * dq
    assert str(terms.tau0) == str(legacy)
    assert str(terms.passive) == str(-p[4:6] * q - p[6:8] * dq)


def test_linear_loop_outputs_are_identical_to_the_default_loop(dip, linear_loop):
    explicit = ClosedLoop(dip, passive=LinearPassive())
    named = ClosedLoop(dip, passive="linear")
    n = 50
    states = np.vstack([RNG.normal(0, 0.05, (2, n)), RNG.normal(0, 0.2, (2, n)),
                        np.zeros((linear_loop.n_states - 4, n))])
    r = np.vstack([RNG.normal(0.1, 0.05, n), RNG.normal(0, 0.1, n), np.zeros(n), np.full(n, 0.1)])
    p = linear_loop.gains.to_vector()
    base = linear_loop.outputs(states, r, p)
    for loop in (explicit, named):
        other = loop.outputs(states, r, p)
        for name in base:
            np.testing.assert_array_equal(other[name], base[name])
        np.testing.assert_array_equal(np.array(loop.ode_fn(states[:, 0], r[:, 0], p)),
                                      np.array(linear_loop.ode_fn(states[:, 0], r[:, 0], p)))
    assert repr(named) == repr(linear_loop) and "passive" not in repr(linear_loop)
    assert linear_loop.upright_growth_rate() == named.upright_growth_rate()


# -- Riener and Edrich --------------------------------------------------------------------------
@pytest.mark.parametrize("ankle_deg, hip_deg", [(0, 0), (-5, 5), (5, -5), (-10, 20), (15, -10), (-20, 40)])
def test_riener_edrich_torque_is_the_published_curves_converted(ankle_deg, hip_deg):
    """Published angles (plantarflexion positive) -> dipfit's q (forward lean positive: a forward
    lean is dorsiflexion), published moments (one leg, plantarflexing positive) -> tau (both legs,
    a plantarflexing moment turns the legs backwards)."""
    m_hip, m_ankle = published_moments(hip_deg, 0.0, ankle_deg)
    expected = np.array([-2 * m_ankle, 2 * m_hip])
    q = np.array([-math.radians(ankle_deg), math.radians(hip_deg)])
    tissues = RienerEdrich(reflex=0.0)
    tau = np.array(passive_fn(tissues)(q, np.zeros(2), [900.0, 300.0], [50.0, 30.0])).ravel()
    np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-12)
    # With damping, the Gains' linear damping is added.
    dq = np.array([0.3, -0.2])
    tau_d = np.array(passive_fn(tissues)(q, dq, [900.0, 300.0], [50.0, 30.0])).ravel()
    np.testing.assert_allclose(tau_d, expected - np.array([50.0, 30.0]) * dq, rtol=1e-12, atol=1e-12)


def test_riener_edrich_relaxed_joints_rest_in_plantarflexion_and_hip_flexion():
    """The published curves cross zero with the knee straight near 18 deg of plantarflexion and
    27 deg of hip flexion (their resting angles): in dipfit, a backward lean of the legs and a
    forward flexion of the trunk. A sign error in the conversion moves them to the other side."""
    fn = passive_fn(RienerEdrich(reflex=0.0))
    ankle = [float(fn([a, 0.0], [0, 0], [0, 0], [0, 0])[0]) for a in np.radians([-30, -18, -10, 0, 10])]
    hip = [float(fn([0.0, h], [0, 0], [0, 0], [0, 0])[1]) for h in np.radians([-10, 0, 20, 27, 35])]
    assert ankle[0] > 0 and ankle[2] < 0 and abs(ankle[1]) < 2 and ankle[3] < ankle[2] < 0 and ankle[4] < ankle[3]
    assert hip[0] > hip[1] > 0 and hip[2] > 0 and abs(hip[3]) < 1 and hip[4] < 0
    # Restoring about the rest angles: d tau / d q < 0 (stiffness positive) at both joints.
    k_re = RienerEdrich().upright_stiffness()
    assert 60 < k_re[0] < 100 and 40 < k_re[1] < 60  # two legs [N m/rad]


def test_riener_edrich_reflex_spring_keeps_the_gains_stiffness_upright():
    model, stiffness = RienerEdrich(), np.array([900.0, 300.0])
    q = ca.SX.sym("q", 2)
    tau = model.torque(q, ca.DM.zeros(2), ca.DM(stiffness), ca.DM([50.0, 30.0]))
    local = -np.diag(np.array(ca.Function("k", [q], [ca.jacobian(tau, q)])(np.zeros(2))))
    np.testing.assert_allclose(local, stiffness, rtol=1e-12)
    q0 = np.array([0.03, -0.05])
    tissues = np.array(passive_fn(RienerEdrich(reflex=0.0))(q0, [0, 0], stiffness, [0, 0])).ravel()
    full = np.array(passive_fn(model)(q0, [0, 0], stiffness, [0, 0])).ravel()
    np.testing.assert_allclose(full - tissues, -(stiffness - model.upright_stiffness()) * q0, rtol=1e-12)


def test_relaxed_tissues_alone_cannot_hold_the_default_gains_up(dip):
    with pytest.raises(ControllerError, match="riener-edrich passive joints cannot hold the body upright"):
        ClosedLoop(dip, passive=RienerEdrich(reflex=0.0))


# -- cubic ----------------------------------------------------------------------------------------
def test_cubic_torque_is_its_formula_and_linearises_to_k0():
    model = CubicPassive()
    k0, b0 = np.array([900.0, 300.0]), np.array([50.0, 30.0])
    k2 = model.stiffening * k0 / model.reference_angle**2
    b1 = model.damping_growth * b0 / model.reference_rate
    fn = passive_fn(model)
    for _ in range(5):
        q, dq = RNG.normal(0, 0.1, 2), RNG.normal(0, 0.5, 2)
        expected = -(k0 + k2 * q**2) * q - (b0 + b1 * np.sqrt(dq**2 + model.velocity_epsilon**2)) * dq
        np.testing.assert_allclose(np.array(fn(q, dq, k0, b0)).ravel(), expected, rtol=1e-12)
    # The secant stiffness has grown by `stiffening` at the reference angle (5 deg).
    angle = model.reference_angle
    tau = np.array(fn([angle, angle], [0, 0], k0, b0)).ravel()
    np.testing.assert_allclose(-tau / angle, k0 * (1 + model.stiffening), rtol=1e-12)
    q, dq, k, b = (ca.SX.sym(n, 2) for n in ("q", "dq", "k", "b"))
    jac = ca.Function("j", [q, dq, k, b], [ca.jacobian(model.torque(q, dq, k, b), q)])
    np.testing.assert_allclose(-np.array(jac([0, 0], [0, 0], k0, b0)), np.diag(k0), atol=1e-12)


def test_passive_parameters_are_checked_and_named():
    assert tuple(PASSIVE_MODELS) == ("linear", "riener-edrich", "cubic")
    for name in PASSIVE_MODELS:
        assert passive_by_name(name).name == name
    with pytest.raises(ControllerError, match="choose one of linear, riener-edrich, cubic"):
        passive_by_name("quadratic")
    with pytest.raises(ControllerError, match=r"CubicPassive.stiffening = -1.0 1: must lie in \[0, 10\]"):
        CubicPassive(stiffening=-1.0)
    with pytest.raises(ControllerError, match=r"RienerEdrich\.legs"):
        RienerEdrich(legs=3.0)
    for cls in (CubicPassive, RienerEdrich):
        assert {p.name for p in cls.PARAMETERS} == set(cls().describe()) - {"name"}
        assert all(p.unit for p in cls.PARAMETERS)


# -- the loop with each model ----------------------------------------------------------------------
def test_loop_with_a_nonlinear_model_is_immutable_and_keeps_it_in_variants(dip):
    loop = ClosedLoop(dip, passive="cubic")
    assert loop.passive_name == "cubic" and "passive cubic" in repr(loop)
    with pytest.raises(AttributeError, match="cannot be changed"):
        loop.passive = LinearPassive()
    assert loop.variant(saturation=False).passive_name == "cubic"
    assert loop.variant(passive="riener-edrich").passive_name == "riener-edrich"
    with pytest.raises(ControllerError, match="choose one of linear, riener-edrich, cubic"):
        ClosedLoop(dip, passive="quadratic")


@pytest.mark.parametrize("name", ["riener-edrich", "cubic"])
def test_smooth_variant_builds_with_a_nonlinear_model(dip, name):
    loop = ClosedLoop(dip, passive=name, sharpness=5.0, memory="input")
    x = np.array([0.02, 0.01, 0.1, -0.1])
    r = np.array([0.15, 0.05, 0.0, 0.15, 0.0])
    out = loop.outputs(x[:, None], r[:, None], loop.gains.to_vector())
    assert np.all(np.isfinite(out["tau"]))


@pytest.mark.parametrize("name", PASSIVE_MODELS)
def test_each_model_keeps_the_paper_subject_upright_on_the_stepped_protocol(dip, name):
    result = simulate(ClosedLoop(dip, passive=name), stepped())
    assert not result.fell, result.message
    assert result.cop_inside_bos()


def _twin(tmp_path, body, gains, passive, seed, frequencies=(0.2, 0.5), periods=3):
    """A noisy twin (0.1 deg white noise, no saturation) with ``passive`` joints, as a trial file."""
    from dipfit.studies.coupling import Twin, write_twin

    return write_twin(Twin("test", seed, body, gains, passive, seed), tmp_path, frequencies, periods)


def test_the_loop_carries_a_nonlinear_models_fitted_fields_as_parameters(dip):
    cubic = ClosedLoop(dip, saturation=False, passive=CubicPassive(stiffening=1.5, damping_growth=0.25))
    assert cubic.parameter_names[8:] == ("stiffening", "damping_growth")
    assert np.allclose(cubic.parameter_vector()[8:], [1.5, 0.25])
    assert ClosedLoop(dip, passive="riener-edrich").n_params == 8
    # The parameter vector drives the torque: a stiffening given there equals the field's.
    other = ClosedLoop(dip, saturation=False, passive=CubicPassive(stiffening=0.2, damping_growth=0.25))
    x, r = np.array([[0.05], [0.02], [0.1], [-0.1]]), np.array([[0.1], [0.0], [0.0], [0.1]])
    by_field = cubic.outputs(x, r, cubic.parameter_vector())["tau_nominal"]
    by_vector = other.outputs(x, r, cubic.parameter_vector())["tau_nominal"]
    assert np.allclose(by_field, by_vector, rtol=1e-12)
    assert not np.allclose(by_field, other.outputs(x, r, other.parameter_vector())["tau_nominal"])


@pytest.mark.slow  # 35 s a seed: the default suite keeps the Riener-Edrich twin (7 s)
@pytest.mark.parametrize("seed", [11, 12])
def test_a_cubic_twin_is_fitted_with_its_passive_parameters_shared(tmp_path, seed):
    """Whole-trial fit of a cubic twin of an invented body: the shared stiffening and damping
    growth are recovered within 4 standard errors, the gains per step likewise, and the
    residuals are white; the paper's linear model fits the same trial worse by BIC."""
    rng = np.random.default_rng(seed)
    body = Body.from_anthropometrics(float(rng.uniform(55, 90)), float(rng.uniform(1.6, 1.9)), foot_length=0.27)
    gains = Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.9, 1.1, 8))
    passive = CubicPassive(stiffening=float(rng.uniform(0.8, 1.6)), damping_growth=float(rng.uniform(0.4, 1.0)))
    path = _twin(tmp_path, body, gains, passive, seed)
    table = dipfit.fit(path, saturation=False, passive="cubic")
    assert table.mode == "whole-trial" and all(r.success for r in table.results), table.results
    truth = np.concatenate([gains.to_vector(), passive.fitted_values()])
    for r in table.results:
        assert r.names[8:] == ("stiffening", "damping_growth")
        assert set(r.extra["shared"]) == {"stiffness_ankle", "stiffness_hip", "damping_ankle", "damping_hip",
                                          "stiffening", "damping_growth"}
        ok = np.array([r.flags[n] == "ok" for n in r.names])
        z = (r.vector() - truth) / r.se
        assert np.all(np.abs(z[ok]) < 4), dict(zip(r.names, np.round(z, 2), strict=True))
        assert r.flags["stiffening"] == "ok"
    row = table.to_dataframe().iloc[0]
    assert {"stiffening", "stiffening_se", "stiffening_flag", "damping_growth_se"} <= set(row.index)
    linear = dipfit.fit(path, saturation=False, passive="linear", shared=PASSIVE)
    assert table.bic < linear.bic


def test_a_riener_edrich_twin_is_fitted_and_the_linear_model_is_rejected(tmp_path):
    body = Body.from_anthropometrics(74, 1.78, foot_length=0.27)
    gains = Gains.default_for(body)
    path = _twin(tmp_path, body, gains, RienerEdrich(), 5)
    table = dipfit.fit(path, saturation=False, passive="riener-edrich")
    assert all(r.success for r in table.results)
    assert table.results[0].names == GAIN_NAMES  # its curves are fixed: the Gains are its parameters
    for r in table.results:
        z = (r.vector() - gains.to_vector()) / r.se
        ok = np.array([r.flags[n] == "ok" for n in r.names])
        assert np.all(np.abs(z[ok]) < 4)
    # The linear model cannot give the relaxed joints' moments upright (their rest angles):
    # its residuals are structured, whatever its per-step parameters.
    linear = dipfit.fit(path, saturation=False, passive="linear")
    assert any(r.status == "Rejected_Model_Mismatch" for r in linear.results)


def test_fitting_an_unknown_passive_model_is_one_line(tmp_path):
    with pytest.raises(ControllerError, match="passive = 'muscle': unknown; choose one of linear"):
        dipfit.fit(tmp_path / "no_such_trial.csv", passive="muscle")


# -- the command line -------------------------------------------------------------------------------
def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env={"PYTHONPATH": SRC, "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"})


def test_simulate_passive_writes_its_outputs_and_records_the_model(tmp_path):
    result = run_cli("simulate", "--passive", "riener-edrich", "--frequencies", "0.2,0.6", "--periods", "4",
                     "--out", "sim", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "sim"
    for name in ("trajectory.csv", "steps.csv", "summary.json", "steps.png", "timeseries.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passive"] == {"name": "riener-edrich", "legs": 2.0, "knee": 0.0, "reflex": 1.0}
    assert summary["fell"] is False


def test_simulate_bad_passive_name_is_one_line_listing_the_choices(tmp_path):
    result = run_cli("simulate", "--passive", "quadratic", "--out", "sim", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "quadratic" in lines[0] and all(name in lines[0] for name in PASSIVE_MODELS)
    assert not (tmp_path / "sim").exists()
