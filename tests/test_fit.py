"""Identification: twin experiments, honest results (flags, failures, whiteness), the command line.

Twin experiments: simulate with known gains, add seeded 0.1 deg noise, fit, and check that the
parameters flagged ok lie within a few standard errors of the truth, that the RMSE matches the
noise, and that the standard errors are calibrated over noise seeds (RMS of z near 1).
"""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from dipfit import DIP, Body
from dipfit.controller import GAIN_NAMES, ClosedLoop, Gains
from dipfit.fitting import PASSIVE, Bounds, FitError, FitOptions, Step, estimate_schedule, fit, fit_step
from dipfit.fitting.statistics import (
    MAX_PROFILE_WIDENING,
    MAX_RELATIVE_SE,
    PROFILE_PROBES,
    correlation_of,
    covariance,
    information_criteria,
    ljung_box,
    lowband_excess,
)
from dipfit.io import read_trial, write_trial
from dipfit.protocols import stepped
from dipfit.simulation import simulate

#: The twin's truth: not the default gains, which are the fit's starting point.
TRUTH = Gains(kp=(3500.0, 2600.0), kd=(520.0, 680.0), stiffness=(1000.0, 260.0), damping=(60.0, 24.0))
NOISE = np.radians(0.1)


def twin(dip, frequency, *, saturation, seed=0, periods=10, gains=TRUTH):
    result = simulate(ClosedLoop(dip, saturation=saturation), stepped([frequency], periods=periods), gains=gains)
    noisy = result.q + np.random.default_rng(seed).normal(0.0, NOISE, result.q.shape)
    return Step(result.time, result.target, noisy, frequency), result


def z_scores(fit_result, truth=TRUTH):
    return (fit_result.gains.to_vector() - truth.to_vector()) / fit_result.se


def check_twin(fit_result, truth=TRUTH, limit=3.0):
    assert fit_result.success, fit_result.message
    ok = np.array([fit_result.flags[n] == "ok" for n in GAIN_NAMES])
    z = z_scores(fit_result, truth)
    assert np.all(np.abs(z[ok]) < limit), dict(zip(GAIN_NAMES, np.round(z, 2), strict=True))
    rmse = np.radians(np.asarray(fit_result.rmse_deg))
    assert np.all(np.abs(rmse / NOISE - 1) < 0.2)


@pytest.mark.parametrize("frequency", [0.2, 0.5])
def test_twin_without_saturation(dip, frequency):
    step, _ = twin(dip, frequency, saturation=False)
    result = fit_step(step, loop=ClosedLoop(dip, saturation=False))
    check_twin(result)
    assert all(flag == "ok" for flag in result.flags.values())
    corr = result.correlation
    assert np.all(np.abs(corr) <= 1.0) and np.allclose(np.diag(corr), 1.0)


def test_the_first_multipliers_start_does_not_change_the_iterates(saturated_trial):
    # FitOptions.ipopt_options starts the constraints' multipliers at zero instead of Ipopt's
    # least-squares estimate: with the Gauss-Newton Hessian a full step's multipliers do not depend
    # on their start. The saturated step of the take-over with the estimate put back: the same
    # iterations and estimate.
    trial = saturated_trial[0]
    ours = fit(trial, steps=[0.45], mode="per-step").results[0]
    estimated = fit(trial, steps=[0.45], mode="per-step",
                    options=FitOptions(ipopt=(("constr_mult_init_max", 1000.0),))).results[0]
    assert ours.success and estimated.success
    assert ours.iterations == estimated.iterations
    np.testing.assert_allclose(ours.vector(), estimated.vector(), rtol=1e-12)


def test_standard_errors_shrink_with_frequency_for_kp_ankle(dip):
    se = {f: fit_step(twin(dip, f, saturation=False)[0], loop=ClosedLoop(dip, saturation=False)).se[0]
          for f in (0.2, 0.5)}
    assert se[0.5] < se[0.2] / 1.5


def test_standard_errors_are_calibrated_over_noise_seeds(dip):
    # If the standard errors are right, z = (fit - truth) / se is about N(0, 1): its RMS over
    # 8 seeds x 8 parameters lies near 1 (0.6-1.5 allows for 64 correlated draws).
    loop = ClosedLoop(dip, saturation=False)
    result = simulate(loop, stepped([0.5], periods=10), gains=TRUTH)
    z = []
    for seed in range(8):
        noisy = result.q + np.random.default_rng(100 + seed).normal(0, NOISE, result.q.shape)
        z.append(z_scores(fit_step(Step(result.time, result.target, noisy, 0.5), loop=loop)))
    assert 0.6 < np.sqrt(np.mean(np.square(z))) < 1.5


@pytest.fixture(scope="module")
def saturated_trial(dip, tmp_path_factory):
    """Four steps from 0.15 Hz, the ankle strategy first, the hip from the 0.45 Hz step on (the
    CoP reaches both edges of the base of support); the true onset of the take-over alongside."""
    path = tmp_path_factory.mktemp("saturated") / "trial.csv"
    result = simulate(ClosedLoop(dip), stepped([0.15, 0.3, 0.45, 0.55], periods=5), gains=TRUTH)
    data = result.to_dataframe()
    rng = np.random.default_rng(2)
    for column in ("ankle_rad", "hip_rad"):
        data[column] = data[column] + rng.normal(0, NOISE, len(data))
    subject = {"id": "twin", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}
    write_trial(path, data, subject=subject, sampling_rate=100.0, source="SYNTHETIC twin (tests)")
    z = result.extra["takeover"]
    return read_trial(path), result, float(result.time[np.argmax(z > 0.01)])


@pytest.fixture(scope="module")
def saturated_table(saturated_trial):
    return fit(saturated_trial[0], mode="per-step")


def test_twin_with_saturation_and_the_take_over(saturated_trial, saturated_table):
    # Saturation on: the data come from the exact clamp, the fit uses the smooth one.
    _, result, _ = saturated_trial
    assert result.cop.max() == pytest.approx(result.toe, abs=1e-6)  # the CoP reaches the toe edge
    assert result.cop_inside_bos()
    for fitted in saturated_table.results:
        check_twin(fitted, limit=3.5)


def test_a_saturated_step_sampled_too_coarsely_for_its_rk4_step_is_rejected_with_the_rate_it_needs(
        saturated_trial, saturated_table):
    # At 100 Hz no step is rejected for its step; resampled to 50 Hz (h = 20 ms, which MAX_DT
    # allows) the anti-phase step's fitted loop has the hip's fast mode (about -150 1/s with the
    # ankle saturated), which one RK4 step of 20 ms amplifies: the gains would describe the step.
    from dipfit.simulation import rk4_gain

    assert "Rejected_Unstable_Step" not in [r.status for r in saturated_table.results]
    coarse = saturated_trial[0].resampled(50.0)
    table = fit(coarse, steps=[0.55], mode="per-step")
    (result,) = table.results
    assert result.status == "Rejected_Unstable_Step" and not result.success and result.gains is None
    assert np.all(np.isnan(result.se)) and set(result.flags.values()) == {"failed"}
    rate = float(result.message.split("resample the trial to at least ")[1].split(" Hz")[0])
    mode = complex(result.message.split("mode of ")[1].split(" 1/s")[0].replace(" ", ""))
    assert mode.real < 0 and rk4_gain(0.02 * mode) > 1 >= rk4_gain(mode / rate)  # the rate it names holds it
    assert result.starts == 1  # no further starts: the sampling rate, not the start, is wrong


def test_the_profile_check_widens_only_and_flags_what_it_widens_beyond_twofold(saturated_table):
    for fitted in saturated_table.results:
        widening, ratio = fitted.extra["profile_widening"], fitted.extra["profile_ratio"]
        assert widening.shape == (8,) and ratio.shape == (8, 2 * len(PROFILE_PROBES))
        assert np.all(widening >= 1.0)  # a steep side never narrows a standard error
        for j, name in enumerate(GAIN_NAMES):
            if fitted.flags[name] == "ok":
                assert widening[j] <= MAX_PROFILE_WIDENING
                assert fitted.se[j] <= MAX_RELATIVE_SE * abs(fitted.gains.to_vector()[j])
            elif fitted.flags[name] == "at_bound":
                assert widening[j] == 1.0 and np.all(np.isnan(ratio[j]))  # not probed


def test_the_profile_checks_rule_sets_the_standard_errors_and_flags(saturated_trial, saturated_table, monkeypatch):
    # The rule as fit applies it, with the check's answer given: widened standard errors, and
    # "not_identifiable" for a widening beyond twofold or a widened standard error above 50 %.
    from dipfit.fitting import api, assess

    trial = saturated_trial[0]
    fitted = next(r for r in saturated_table.results if all(f == "ok" for f in r.flags.values()))
    before = replace(fitted, se=fitted.se / fitted.extra["profile_widening"],
                     extra={k: v for k, v in fitted.extra.items() if not k.startswith("profile")})
    relative = before.se / np.abs(before.gains.to_vector())
    widening = np.ones(4 + 8)  # the step's initial state, then its eight parameters
    widening[4 + 0] = 1.5  # kp_ankle: widened, stays ok
    widening[4 + 1] = 1.1 * MAX_PROFILE_WIDENING  # kp_hip: too far from its quadratic
    widening[4 + 2] = 1.01 * MAX_RELATIVE_SE / relative[2]  # kd_ankle: widened past 50 %
    nonlinear = widening > MAX_PROFILE_WIDENING
    monkeypatch.setattr(assess, "profile_check", lambda *args, **kwargs: (widening, nonlinear, np.ones((12, 4))))
    loop = api._fitting_loop(trial.body, saturation=True, strategy="takeover", bos="functional",
                             options=FitOptions())
    checked = api.profile_checked(loop, trial.fit_steps([fitted.frequency])[0], before, x0_free=True)
    np.testing.assert_allclose(checked.se, before.se * widening[4:])
    assert [checked.flags[n] for n in GAIN_NAMES[:3]] == ["ok", "not_identifiable", "not_identifiable"]
    assert all(checked.flags[n] == "ok" for n in GAIN_NAMES[3:])


def test_the_profile_checks_runs_are_the_fits_single_shooting(saturated_trial):
    # The check's batched runs (PROBE_CHUNK intervals a call, runs side by side) against
    # nlp.rollout, the fit's own single shooting, for three initial states and parameter sets.
    from dipfit.fitting import api, nlp
    from dipfit.fitting.problem import Record

    trial = saturated_trial[0]
    loop = api._fitting_loop(trial.body, saturation=True, strategy="takeover", bos="functional",
                             options=FitOptions())
    step = trial.fit_steps([0.3])[0]
    record = Record.of_step(step)
    inputs = record.stage_inputs(None)
    p_ref = tuple(Gains.default_for(trial.body).to_vector())
    rng = np.random.default_rng(4)
    x0 = np.array([0.01, -0.02, 0.0, 0.05])[:, None] * rng.uniform(0.5, 1.5, (1, 3))
    s = (TRUTH.to_vector() / p_ref)[:, None] * rng.uniform(0.9, 1.1, (8, 3))
    runs = api.probe_angles(loop, record, inputs, x0, s, p_ref)
    for m in range(3):
        alone = nlp.rollout(loop, record, inputs, x0[:, m], s[:, m][None, :], p_ref)
        np.testing.assert_allclose(runs[:, :, m], alone[0:2].T, rtol=0, atol=1e-12)


def test_the_nlps_assembled_derivatives_are_casadis_automatic_ones(saturated_trial):
    # nlp.solver assembles the constraint Jacobian by hand from the compiled per-interval blocks
    # (node, parameter and event columns gathered into one sparse matrix) and the cost's gradient
    # by hand. Both against CasADi's own differentiation of the same cost and constraints, on a
    # two-step record with a shared parameter and a timed mode change, at a point off the optimum.
    import casadi as ca

    from dipfit.fitting import api
    from dipfit.fitting.problem import Record

    trial = saturated_trial[0]
    options = FitOptions()
    loop = api._fitting_loop(trial.body, saturation=True, strategy="takeover", bos="functional", options=options)
    schedule = estimate_schedule(trial.time, trial.data[["ankle_rad", "hip_rad"]].to_numpy(),
                                 trial.data.frequency_hz.to_numpy())
    record = Record.of_steps(trial.fit_steps([0.3, 0.45]), schedule)
    p_ref = api.parameter_reference(loop)
    problem = api._Problem(loop, [record], schedule, api.shared_index(loop, ("damping_hip",)),
                           Bounds.physiological(trial.body), options, p_ref)
    assert len(problem.events) == 1  # the take-over's onset is timed inside the 0.45 Hz step
    rng = np.random.default_rng(5)
    w = problem.initial_w(rng.uniform(0.8, 1.2, (2, len(p_ref))))
    w = np.clip(w + 1e-3 * rng.standard_normal(w.size), problem.lbw, problem.ubw)
    w[problem.layout.events] = 0.4
    solver = problem.solver(options.damping[0])
    g_of, jac_of, grad_of, f_of = (solver.get_function(name) for name in
                                   ("nlp_g", "nlp_jac_g", "nlp_grad_f", "nlp_f"))
    x, p = ca.MX.sym("x", w.size), ca.MX.sym("p", problem.data.size)
    automatic = ca.Function("automatic", [x, p], [ca.jacobian(g_of(x, p), x), ca.gradient(f_of(x, p), x)])
    jac_auto, grad_auto = automatic(w, problem.data)
    g_lin, jac = jac_of(w, problem.data)
    jac, jac_auto = jac.sparse(), jac_auto.sparse()
    assert jac.nnz == jac_auto.nnz and abs(jac[:, problem.layout.events]).max() > 0
    assert abs(jac - jac_auto).max() <= 1e-12 * abs(jac_auto).max()
    np.testing.assert_allclose(np.array(g_lin), np.array(g_of(w, problem.data)), rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.array(grad_of(w, problem.data)[1]), np.array(grad_auto), rtol=1e-12, atol=1e-9)


def test_the_mode_change_is_timed_from_the_data(saturated_trial):
    # The share of the task handed to the hip is the controller's hidden state: its mode change is
    # seen in the angles' coordination, then timed by the NLP to within a few samples.
    trial, _, true_onset = saturated_trial
    schedule = estimate_schedule(trial.time, trial.data[["ankle_rad", "hip_rad"]].to_numpy(),
                                 trial.data.frequency_hz.to_numpy())
    assert schedule.initial == 0 and [e.kind for e in schedule.events] == ["rise"]
    assert abs(schedule.events[0].time - true_onset) < 1.5  # the data's guess: within a period
    step = trial.fit_steps([0.45])[0]
    fitted = fit_step(step, loop=ClosedLoop(DIP(trial.body)), schedule=schedule)
    timed = fitted.extra["schedule"].events[0].time
    assert abs(timed - true_onset) < 0.05, (timed, true_onset)
    assert fitted.extra["event_se_s"][0] < 0.05


@pytest.mark.parametrize("edge", ["lower", "upper"])
def test_poor_initial_guess_reaches_the_same_optimum(dip, edge):
    step, _ = twin(dip, 0.5, saturation=False)
    loop = ClosedLoop(dip, saturation=False)
    reference = fit_step(step, loop=loop)
    bounds = Bounds.physiological(dip.body)
    start = Gains.from_vector(getattr(bounds, edge))  # every gain at its bound
    result = fit_step(step, loop=loop, gains0=start)
    assert result.success
    np.testing.assert_allclose(result.gains.to_vector(), reference.gains.to_vector(), atol=0, rtol=1e-3)


def test_pure_noise_is_reported_as_failed_with_nan_everywhere(dip):
    step, _ = twin(dip, 0.5, saturation=False)
    noise = Step(step.time, step.target, np.random.default_rng(3).normal(0, np.radians(1), step.q.shape), 0.5)
    result = fit_step(noise, loop=ClosedLoop(dip, saturation=False))
    assert not result.success
    assert result.status == "Rejected_Poor_Fit" and "variance" in result.message
    assert result.gains is None  # no plausible-looking number in the object
    assert np.all(np.isnan(result.se)) and np.all(np.isnan(result.correlation))
    assert set(result.flags.values()) == {"failed"}
    row = result.to_row()
    assert all(np.isnan(row[name]) and np.isnan(row[f"{name}_se"]) for name in GAIN_NAMES)


def test_a_parameter_pinned_by_a_bound_is_flagged(dip):
    step, _ = twin(dip, 0.5, saturation=False)
    # The truth's hip damping (24 N m s/rad) lies above the narrowed bound: the estimate ends on it.
    bounds = Bounds.physiological(dip.body).replace(damping_hip=(0.0, 20.0))
    result = fit_step(step, loop=ClosedLoop(dip, saturation=False), bounds=bounds)
    assert result.success, result.message
    assert result.flags["damping_hip"] == "at_bound"
    assert result.gains.damping[1] == pytest.approx(20.0, rel=1e-4)


def test_a_step_that_cannot_determine_a_parameter_flags_it(dip):
    # Two periods at 0.1 Hz with 1 deg of noise: the damping cannot be told apart from kd.
    result = simulate(ClosedLoop(dip, saturation=False), stepped([0.1], periods=2.2), gains=TRUTH)
    noisy = result.q + np.random.default_rng(5).normal(0, np.radians(1.0), result.q.shape)
    fitted = fit_step(Step(result.time, result.target, noisy, 0.1), loop=ClosedLoop(dip, saturation=False))
    assert fitted.success
    flagged = [name for name, flag in fitted.flags.items() if flag == "not_identifiable"]
    assert flagged
    widening = fitted.extra["profile_widening"]
    for name in flagged:  # by its standard error, or by its re-optimised profile (not quadratic)
        k = GAIN_NAMES.index(name)
        assert (not np.isfinite(fitted.se[k]) or fitted.se[k] > 0.5 * fitted.gains.to_vector()[k]
                or not widening[k] <= MAX_PROFILE_WIDENING)
    assert np.all(np.nan_to_num(np.abs(fitted.correlation)) <= 1.0)


def test_covariance_finds_an_undetermined_direction():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(500, 3))
    jac = np.column_stack([jac, jac[:, 0] + jac[:, 1]])  # the fourth unknown is a combination
    residual = rng.normal(0, 0.01, 500)
    cov, sigma2, undetermined = covariance(jac, residual, np.ones(4, bool))
    assert sigma2 == pytest.approx(np.mean(residual**2), rel=0.02)
    assert undetermined[[0, 1, 3]].all() and not undetermined[2]
    assert np.isfinite(cov[2, 2]) and np.isinf(cov[3, 3])
    corr = correlation_of(cov)
    assert np.nanmax(np.abs(corr)) <= 1.0


def test_whiteness_tests_are_calibrated_and_see_structure():
    from scipy.signal import butter, filtfilt

    rng = np.random.default_rng(11)
    b, a = butter(4, 6 / 50)
    white = [ljung_box(rng.normal(size=2500))[0] for _ in range(200)]
    # Under the null, p is uniform: about 0.1 % of draws below 1e-3 (none of 200, or one).
    assert np.mean(np.array(white) < 1e-3) <= 0.01
    t = np.arange(2500) * 0.01
    # A misfit at the target's frequency, a third of the residual's variance: seen and measured.
    structured = 1.0 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(size=2500)
    assert ljung_box(structured, span=100)[0] < 1e-6
    # Against the noise estimate: about 1 for noise, white or filtered; far above 3 for the misfit.
    white_excess = [lowband_excess(rng.normal(size=2000)) for _ in range(200)]
    coloured_excess = [lowband_excess(filtfilt(b, a, rng.normal(size=2000))) for _ in range(200)]
    assert 0.85 < np.median(white_excess) < 1.15 and max(white_excess) < 2.5
    assert 0.85 < np.median(coloured_excess) < 1.15 and max(coloured_excess) < 2.5
    assert lowband_excess(structured) > 10  # the sinusoid: half the noise variance, all below 2 Hz


def test_information_criteria_penalise_parameters():
    aic_a, bic_a = information_criteria(1.0, 1000, 4)
    aic_b, bic_b = information_criteria(1.0, 1000, 8)
    assert aic_b - aic_a == pytest.approx(8) and bic_b - bic_a == pytest.approx(4 * np.log(1000))


def test_bounds_are_checked_and_overridable(dip):
    bounds = Bounds.physiological(dip.body)
    mgh = 722.0  # N m/rad for the default subject (docs/controller.md)
    assert bounds.upper[4] == pytest.approx(4 * mgh, rel=0.01)
    narrow = bounds.replace(kp_ankle=(1000.0, 2000.0))
    assert narrow.lower[0] == 1000.0 and narrow.upper[1] == bounds.upper[1]
    with pytest.raises(FitError, match="unknown parameter"):
        bounds.replace(kp_knee=(1.0, 2.0))
    with pytest.raises(FitError, match="fewer than two periods"):
        Step(np.arange(0, 3, 0.01), np.zeros(300), np.zeros((300, 2)), 0.2)
    with pytest.raises(FitError, match="mode"):
        fit(None, mode="sideways")
    with pytest.raises(FitError, match="max_iter"):
        FitOptions(max_iter=0.5)


def make_trial(dip, path, *, noise_only=False, saturation=False, frequencies=(0.3, 0.5), periods=6,
               gains=TRUTH, seed=1):
    result = simulate(ClosedLoop(dip, saturation=saturation), stepped(list(frequencies), periods=periods),
                      gains=gains)
    data = result.to_dataframe()
    rng = np.random.default_rng(seed)
    for column in ("ankle_rad", "hip_rad"):
        data[column] = (0 if noise_only else data[column]) + rng.normal(0, NOISE, len(data))
    subject = {"id": "twin", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}
    return write_trial(path, data, subject=subject, sampling_rate=100.0, source="SYNTHETIC twin (tests)")


def test_whole_trial_fit_is_continuous_and_shares_the_passive_parameters(dip, tmp_path):
    trial = read_trial(make_trial(dip, tmp_path / "trial.csv", frequencies=(0.2, 0.35, 0.5)))
    per_step = fit(trial, saturation=False, mode="per-step")
    whole = fit(trial, saturation=False, mode="whole-trial", shared=PASSIVE)
    assert per_step.mode == "per-step" and whole.mode == "whole-trial"
    rows = whole.to_dataframe()
    shared = [GAIN_NAMES.index(n) for n in PASSIVE]
    for name in PASSIVE:  # one value for all steps
        assert rows[name].nunique() == 1
    for alone, together in zip(per_step.results, whole.results, strict=True):
        check_twin(together)
        # Pooling the steps' information: the shared parameters' errors shrink at every step.
        assert np.all(together.se[shared] < alone.se[shared])
    assert np.isfinite(whole.aic) and np.isfinite(whole.bic)


def test_the_whole_trial_from_the_defaults_reaches_the_per_step_starts_optimum(dip, tmp_path, monkeypatch):
    # Without a take-over schedule the whole trial is first solved from the body's defaults (its
    # nodes from the data); it must land where the whole trial started from the per-step fits does.
    from dipfit.fitting import api

    trial = read_trial(make_trial(dip, tmp_path / "trial.csv", frequencies=(0.2, 0.35, 0.5), seed=4))
    lines = []
    direct = fit(trial, saturation=False, progress=lambda d, t, m: lines.append(m))
    assert direct.mode == "whole-trial" and not direct.notes
    assert all("per_step" not in r.extra for r in direct.results)
    assert [m for m in lines if m.startswith("step ")][-1].startswith("step 0.50 Hz: ok")
    monkeypatch.setattr(api, "_whole_first", lambda *args: None)
    chained = fit(trial, saturation=False)
    assert chained.mode == "whole-trial" and all("per_step" in r.extra for r in chained.results)
    for a, b in zip(direct.results, chained.results, strict=True):
        check_twin(a)
        assert a.flags == b.flags
        assert np.max(np.abs(a.vector() - b.vector()) / b.se) < 0.01
        assert abs(a.cost - b.cost) <= 1e-6 * b.cost


def test_a_whole_trial_from_the_defaults_that_is_not_clean_gives_way_to_the_per_step_route(dip, tmp_path):
    # The plain loop fitted to a saturated trial: the whole trial from the defaults leaves the
    # anti-phase steps rejected, so the per-step fits run; they find the mismatch, and the table
    # says both.
    trial = read_trial(make_trial(dip, tmp_path / "sat.csv", saturation=True, frequencies=(0.15, 0.5, 0.6),
                                  periods=4))
    table = fit(trial, saturation=False, options=FitOptions(starts=0))
    assert table.mode == "per-step"
    assert any(n.startswith("the whole trial from the body's defaults") for n in table.notes), table.notes
    assert any("Rejected_Model_Mismatch" in n for n in table.notes), table.notes
    assert not any(r.success for r in table.results if r.frequency >= 0.5)
    few = fit(trial, saturation=False, options=FitOptions(starts=0, max_iter=3))  # the user's limit holds
    assert "the whole trial from the body's defaults did not converge within 3 iterations" in few.notes[0]


def test_a_no_saturation_fit_of_a_saturated_trial_is_flagged_a_mismatch(dip, tmp_path):
    # Anti-phase steps with the take-over: the plain PD loop cannot produce them, and the
    # residuals show it; the gains are not reported.
    path = make_trial(dip, tmp_path / "sat.csv", saturation=True, frequencies=(0.15, 0.5, 0.6), periods=4)
    trial = read_trial(path)
    off = fit(trial, saturation=False, mode="per-step", options=FitOptions(starts=0))
    on = fit(trial, saturation=True, mode="per-step", options=FitOptions(starts=0))
    assert all(r.success for r in on.results)
    anti = [r for r in off.results if r.frequency >= 0.5]
    assert not any(r.success for r in anti)
    assert {r.status for r in anti} <= {"Rejected_Model_Mismatch", "Rejected_Poor_Fit", "Maximum_Iterations_Exceeded"}
    assert any(r.status == "Rejected_Model_Mismatch" for r in anti)
    # Information criteria compare the two models on the same data: the saturated loop wins.
    assert on.aic < off.aic or not np.isfinite(off.aic)


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_fit_writes_gains_correlations_and_figures(dip, tmp_path):
    make_trial(dip, tmp_path / "trial.csv")
    result = run_cli("fit", "trial.csv", "--no-saturation", "--out", "out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "[2/2]" in result.stdout and "whole-trial" in result.stdout  # progress per step, then the trial
    gains = pd.read_csv(tmp_path / "out" / "gains.csv")
    contracted = (["frequency_hz", *GAIN_NAMES, *[f"{n}_se" for n in GAIN_NAMES]]
                  + ["rmse_ankle_deg", "rmse_hip_deg", "cost", "status", "iterations", "seconds"])
    assert list(gains.columns[: len(contracted)]) == contracted  # dipfit's additions come after
    for column in ("success", "message", "starts", "starts_agreeing", "aic", "bic", "whiteness_p",
                   *[f"{n}_flag" for n in GAIN_NAMES]):
        assert column in gains.columns
    assert gains.frequency_hz.tolist() == [0.3, 0.5]
    assert gains.status.isin(["Solve_Succeeded", "Solved_To_Acceptable_Level"]).all()
    assert set(gains[[f"{n}_flag" for n in GAIN_NAMES]].to_numpy().ravel()) <= {"ok", "at_bound",
                                                                               "not_identifiable"}
    correlations = pd.read_csv(tmp_path / "out" / "correlations.csv")
    assert len(correlations) == 2 * 64 and correlations.correlation.abs().max() <= 1.0
    for name in ("fit_0.30hz.png", "fit_0.50hz.png", "gains.png"):
        assert (tmp_path / "out" / name).exists()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["mode"] == "whole-trial" and summary["steps"] == summary["steps_fitted"] == 2
    assert summary["aic"] < summary["bic"] < 0 and summary["takeover_events"] == []  # no saturation: no take-over


def test_cli_fit_of_noise_fails_every_step_and_exits_non_zero(dip, tmp_path):
    make_trial(dip, tmp_path / "noise.csv", noise_only=True)
    result = run_cli("fit", "noise.csv", "--no-saturation", "--mode", "per-step", "--starts", "0", "--out", "out",
                     cwd=tmp_path)
    assert result.returncode == 1
    assert "failed" in result.stderr and "variance" in result.stderr
    gains = pd.read_csv(tmp_path / "out" / "gains.csv")
    assert (gains.status == "Rejected_Poor_Fit").all()
    assert gains.kp_ankle.isna().all() and gains.kp_ankle_se.isna().all()
    assert (gains.kp_ankle_flag == "failed").all()


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d, m: d.drop(columns=["hip_rad"]), ["missing columns", "hip_rad"]),
        (lambda d, m: d.assign(hip_rad=np.degrees(d.hip_rad)), ["hip_rad", "degrees", "numpy.radians"]),
        (lambda d, m: d.assign(ankle_rad=d.ankle_rad.where(d.index != 40)), ["ankle_rad", "row 42", "number"]),
        (lambda d, m: d.iloc[::-1], ["time_s does not increase"]),
        (lambda d, m: d.drop(index=[50, 51, 52]), ["uneven sampling"]),
        (lambda d, m: d.assign(knee_rad=0.0), ["unknown columns", "knee_rad"]),
        (lambda d, m: m.update(sampling_rate_hz=250) or d, ["sampling_rate_hz = 250"]),
        (lambda d, m: m["subject"].update(height_m=180) or d, ["height = 180", "metres"]),
    ],
)
def test_cli_fit_refuses_bad_trials_with_one_line(dip, tmp_path, change, words):
    path = make_trial(dip, tmp_path / "trial.csv")
    data = pd.read_csv(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    data = change(data, meta)
    data.to_csv(path, index=False)
    path.with_suffix(".json").write_text(json.dumps(meta))
    result = run_cli("fit", "trial.csv", "--out", "out", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and ("trial.csv" in lines[0] or "trial.json" in lines[0]), result.stderr
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "out").exists()


# -- the saturated twins of the acceptance (slow: a whole stepped trial each) ----------
def twin_trial(path, body, gains, seed):
    result = simulate(ClosedLoop(DIP(body), gains), stepped())
    assert not result.fell
    data = result.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    rng = np.random.default_rng(seed)
    for column in ("ankle_rad", "hip_rad"):
        data[column] = data[column] + rng.normal(0, NOISE, len(data))
    subject = {"id": "twin", "mass_kg": body.mass, "height_m": body.height, "foot_length_m": body.foot.length}
    return read_trial(write_trial(path, data, subject=subject, sampling_rate=100.0, source="SYNTHETIC twin",
                                  body=body))


def check_saturated_twin(table, truth):
    ok_steps = sum(r.success for r in table.results)
    assert ok_steps >= 11, [(r.frequency, r.status) for r in table.results]
    z, flagged = [], 0
    for r in table.results:
        if not r.success:
            flagged += 8
            continue
        for j, name in enumerate(GAIN_NAMES):
            if r.flags[name] == "ok":
                z.append((r.gains.to_vector()[j] - truth.to_vector()[j]) / r.se[j])
            else:
                flagged += 1
    z = np.array(z)
    assert np.abs(z).max() <= 4.0, np.round(z, 1)
    assert np.sqrt(np.mean(z**2)) <= 1.6
    assert z.size >= 0.75 * 8 * len(table.results)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["68 kg", "85 kg"])
def test_saturated_twins_of_the_whole_stepped_protocol(tmp_path, case):
    if case == "68 kg":
        body = Body.from_anthropometrics(68, 1.72, foot_length=0.25)
        truth = Gains(kp=(2600, 3600), kd=(500, 720), stiffness=(950, 240), damping=(55, 22))
    else:
        body = Body.from_anthropometrics(85, 1.85, foot_length=0.27, table="deleva")
        truth = Gains.from_vector(Gains.default_for(body).to_vector() * [0.85, 1.2, 1.1, 0.9, 0.9, 1.15, 1.2, 0.8])
    table = fit(twin_trial(tmp_path / "twin.csv", body, truth, seed=3))
    assert table.mode == "whole-trial"
    check_saturated_twin(table, truth)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_saturated_twins_the_project_does_not_contain(tmp_path, seed):
    # A body and gains drawn at random (gains within +-25 % of the body's defaults).
    rng = np.random.default_rng(900 + seed)
    height = rng.uniform(1.6, 1.9)
    body = Body.from_anthropometrics(rng.uniform(21, 29) * height**2, height,
                                     foot_length=height * rng.uniform(0.14, 0.16),
                                     table=rng.choice(["winter", "deleva", "deleva-female"]))
    truth = Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.75, 1.25, 8))
    check_saturated_twin(fit(twin_trial(tmp_path / "twin.csv", body, truth, seed=seed)), truth)


def test_the_solve_gives_each_damping_but_the_last_a_share_of_the_iterations(dip):
    # A step that converges takes the first attempt; one that cycles moves on to the next damping
    # after ATTEMPT_ITERATIONS, and the last attempt keeps the whole FitOptions.max_iter.
    from dipfit.fitting.api import ATTEMPT_ITERATIONS, _Problem, parameter_reference
    from dipfit.fitting.problem import Record

    step, _ = twin(dip, 0.3, saturation=False, periods=3)
    loop = ClosedLoop(dip, saturation=False)
    problem = _Problem(loop, [Record.of_step(step)], None, (), Bounds.physiological(dip.body), FitOptions(),
                       parameter_reference(loop))
    assert problem.attempt_limits() == (ATTEMPT_ITERATIONS, ATTEMPT_ITERATIONS, FitOptions().max_iter)
    given = _Problem(loop, [Record.of_step(step)], None, (), Bounds.physiological(dip.body),
                     FitOptions(ipopt=(("max_iter", 7),)), parameter_reference(loop))
    assert given.attempt_limits() == (7, 7, 7)  # the user's Ipopt limit is every attempt's
    capped = fit_step(step, loop=loop, options=FitOptions(max_iter=3, damping=(1.0, 10.0), further_starts=False))
    assert capped.iterations <= 3 + 3


def test_a_noiseless_step_is_not_tested_for_whiteness_and_says_so(dip):
    # Without noise the residual is the discretisation's (the simulation's three RK4 steps a sample
    # against the fit's one), far below any recording's noise: no mismatch verdict from it.
    result = simulate(ClosedLoop(dip, saturation=False), stepped([0.3], periods=4), gains=TRUTH)
    fitted = fit_step(Step(result.time, result.target, result.q, 0.3), loop=ClosedLoop(dip, saturation=False))
    assert fitted.success, fitted.message
    assert "noiseless data: no whiteness test" in fitted.message
    assert max(fitted.rmse_deg) < 0.005


def test_a_whole_trial_step_apart_from_its_per_step_fit_is_not_identifiable():
    from dipfit.fitting.api import AGREEMENT_SE, agreement_checked

    names = tuple(GAIN_NAMES)
    se = np.full(8, 10.0)
    base = fit_result_like(np.full(8, 100.0), se, names)
    near = fit_result_like(np.full(8, 100.0) + 0.5 * AGREEMENT_SE * se, se, names)
    apart = fit_result_like(np.r_[100.0 + 1.5 * AGREEMENT_SE * 10.0, np.full(7, 100.0)], se, names)
    agreed = agreement_checked(replace(base, extra={"per_step": near}))
    assert all(flag == "ok" for flag in agreed.flags.values()) and agreed.extra["per_step_disagrees"] == []
    split = agreement_checked(replace(base, extra={"per_step": apart}))
    assert split.flags["kp_ankle"] == "not_identifiable" and split.extra["per_step_disagrees"] == ["kp_ankle"]
    assert all(split.flags[n] == "ok" for n in names[1:])
    assert "another solution" in split.message and "kp_ankle" in split.message
    # A shared estimate is every step's: one step's own fit does not judge it.
    shared = agreement_checked(replace(base, shared=("kp_ankle",), extra={"per_step": apart}))
    assert shared.flags["kp_ankle"] == "ok" and shared.extra["per_step_disagrees"] == []


def fit_result_like(values, se, names):
    """A successful FitResult with these parameter values and standard errors, all ok."""
    from dipfit.fitting.api import FitResult

    return FitResult(frequency=0.3, success=True, status="Solve_Succeeded", message="converged",
                     gains=Gains.from_vector(values), se=np.asarray(se, float), correlation=np.eye(8),
                     flags=dict.fromkeys(names, "ok"), rmse_deg=(0.1, 0.1), cost=1.0, iterations=10, seconds=1.0,
                     time=np.zeros(2), measured=np.zeros((2, 2)), fitted=np.zeros((2, 2)), noise_sd=0.001,
                     starts=1, starts_agreeing=1, aic=0.0, bic=0.0, whiteness_p=0.5, lowband_excess=1.0,
                     share=None, extra={}, names=names, passive={})
