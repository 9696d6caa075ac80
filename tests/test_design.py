"""dipfit.design: predicted standard errors from the fit's sensitivities, and optimal protocols.

The checks: the covariance formula against Monte-Carlo least squares of a linear-Gaussian model
(white and low-passed noise); the sensitivities against finite differences of the fit's own run;
the analytic scalings (linear in the noise, one over the root of the periods); the ankle gains of
a saturated anti-phase step reported structurally unidentifiable (and identifiable without the
saturation); the exchange against a brute-force search; the files and the errors.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dipfit import DIP, Body, ClosedLoop, Gains, chirp, stepped
from dipfit._names import GAIN_NAMES
from dipfit.cli import PRODUCES, main
from dipfit.design import DESIGN_FILES, ORDERS, Noise, _arranged, criterion, optimal_design, predict
from dipfit.errors import DesignError, ProtocolError
from dipfit.fitting import nlp
from dipfit.fitting.assess import unknowns_jacobian
from dipfit.fitting.problem import Bounds
from dipfit.fitting.results import FitOptions
from dipfit.fitting.solve import Problem, parameter_reference
from dipfit.fitting.statistics import covariance
from dipfit.io.trial import Trial
from dipfit.metrics import butterworth
from dipfit.protocols import Protocol, read_protocol
from dipfit.records import Record
from dipfit.simulation import simulate
from twins import random_body


@pytest.fixture(scope="module")
def linear_loop():
    return ClosedLoop(DIP(Body.paper_subject()), saturation=False)


def test_the_covariance_of_least_squares_under_white_and_low_passed_noise_matches_monte_carlo():
    """A linear model y = J b + noise (two angles, sample-major rows): the predicted covariance
    against the scatter of the least-squares estimates over 400 noise draws (the low-pass applied
    to a recording 2 s longer than the samples fitted, as a lab filters a whole trial). One column
    varies at 8 Hz, above the 6 Hz low-pass: the white-noise formula would be wrong for it by far."""
    rate, n = 100.0, 3000
    t = np.arange(n) / rate
    columns = [np.sin(2 * np.pi * 0.3 * t), np.cos(2 * np.pi * 0.45 * t + 0.3), np.sin(2 * np.pi * 8.0 * t)]
    jacobian = np.zeros((2 * n, 3))
    jacobian[0::2, 0], jacobian[1::2, 0] = columns[0], 0.5 * columns[1]
    jacobian[0::2, 1], jacobian[1::2, 1] = 0.3 * columns[1], columns[0]
    jacobian[0::2, 2], jacobian[1::2, 2] = columns[2], 0.2 * columns[2]
    solve = np.linalg.pinv(jacobian)
    rng = np.random.default_rng(7)
    for noise in (Noise(0.1), Noise(0.1, lowpass_hz=6.0)):
        sigma = np.radians(noise.sd_deg)
        estimates = []
        for _ in range(400):
            e = rng.normal(0, sigma, (n + 400, 2))
            if noise.lowpass_hz is not None:  # the whole recording filtered, longer than the protocol
                e = butterworth(e, noise.lowpass_hz, rate, order=noise.order)
            estimates.append(solve @ e[200:-200].ravel())
        spread = np.std(estimates, axis=0, ddof=1)
        noisy = noise.noisy_jacobian(jacobian, rate, (n,))
        cov, _, undetermined = covariance(jacobian, np.zeros(2 * n), np.ones(3, bool), noisy_jacobian=noisy)
        predicted = np.sqrt(np.diag(cov))
        assert not undetermined.any()
        # 400 draws: the spread's own relative error is 3.5 %.
        np.testing.assert_allclose(spread, predicted, rtol=0.12)
        white = sigma * np.sqrt(np.diag(np.linalg.inv(jacobian.T @ jacobian)))
        if noise.lowpass_hz is not None:
            assert spread[2] < 0.2 * white[2]  # the 8 Hz column: the filter removes its noise
            np.testing.assert_allclose(spread[:2], white[:2], rtol=0.12)  # below the cut-off: as white


def _step_problem(loop, protocol):
    run = simulate(loop, protocol)
    data = run.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    step = Trial(Path("twin"), data, loop.dip.body, 100.0, "test").fit_steps()[0]
    fit_loop = loop.variant(memory="input")
    record = Record.of_step(step)
    p_ref = parameter_reference(fit_loop)
    problem = Problem(fit_loop, [record], None, (), Bounds.physiological(loop.dip.body), FitOptions(), p_ref)
    truth = fit_loop.parameter_vector(loop.gains)
    nodes = np.vstack([run.q.T, run.dq.T])[:, : record.n]
    w = problem.initial_w((truth / p_ref)[None, :], [nodes])
    w[problem.layout.params[0]] = truth / p_ref
    return problem, record, w, truth, p_ref


def test_the_sensitivities_are_finite_differences_of_the_fits_own_run(linear_loop):
    """Each gain's column of the Jacobian the prediction uses is the central difference of the fit's
    single-shooting run (nlp.rollout) from the same initial state."""
    problem, record, w, truth, p_ref = _step_problem(linear_loop, stepped([0.3], periods=3))
    jacobian, _, nodes = unknowns_jacobian(problem, w)
    x0 = nodes[0][:, 0]
    for j in (0, 3, 5, 6):  # kp_ankle, kd_hip, stiffness_hip, damping_ankle
        h = 1e-4 * truth[j]
        up, down = truth.copy(), truth.copy()
        up[j] += h
        down[j] -= h
        runs = [nlp.rollout(problem.loop, record, problem.inputs[0], x0, (p / p_ref)[None, :], tuple(p_ref))
                for p in (up, down)]
        fd = ((runs[0][0:2] - runs[1][0:2]) / (2 * h)).T.ravel()
        column = jacobian[:, 4 + j]
        np.testing.assert_allclose(column, fd, rtol=1e-4, atol=2e-5 * np.max(np.abs(fd)))


def test_predicted_standard_errors_are_linear_in_the_noise(linear_loop):
    short = predict(linear_loop, stepped([0.3], periods=4), mode="per-step")
    noisier = predict(linear_loop, stepped([0.3], periods=4), mode="per-step", noise=Noise(0.2))
    np.testing.assert_allclose(noisier.table.se, 2 * short.table.se, rtol=1e-9)
    assert (short.table.flag == "ok").all()
    longer = predict(linear_loop, stepped([0.3], periods=8), mode="per-step")
    assert (longer.table.se.to_numpy() <= short.table.se.to_numpy() * (1 + 1e-9)).all()


def test_a_sinusoids_steady_state_informs_four_combinations_of_the_gains_at_a_constant_rate(linear_loop):
    """Without the saturation the loop is nearly linear: at one frequency its steady state is each
    angle's amplitude and phase, four numbers. The information the periods add (8 to 16 against 4
    to 8) grows linearly, and it lies in four directions of the eight gains; the other four come
    from the step's transient only (more frequencies determine them, more periods do not)."""
    design = optimal_design(linear_loop, budget=100, frequencies=(0.3,), periods=(3, 16), amplitudes=(0.05,),
                            margin=0.0)
    info = design.information[0, 0, 0]
    early, late = info[8] - info[4], info[16] - info[8]
    assert np.linalg.norm(late - 2 * early) < 0.02 * np.linalg.norm(late)
    values = np.linalg.eigvalsh(late)[::-1]
    assert values[4] < 0.15 * values[3]
    assert values[:4].sum() > 0.999 * values.sum()


def test_the_ankle_gains_of_a_saturated_anti_phase_step_are_structurally_unidentifiable(body):
    """With the saturation, the 0.6 Hz step of a whole trial holds the ankle torque at its limit:
    the ankle's active gains move nothing the data see. Reported not_identifiable with an infinite
    standard error and a note, not as a huge number; the same steps without the saturation (at half
    the amplitude, which that loop follows without falling) determine them."""
    protocol = stepped([0.4, 0.6], periods=6)
    saturated = predict(ClosedLoop(DIP(body)), protocol)
    step = saturated.table[saturated.table.frequency_hz == 0.6].set_index("parameter")
    assert step.loc["kp_ankle", "saturated"] > 0.9
    for name in ("kp_ankle", "kd_ankle"):
        assert step.loc[name, "flag"] == "not_identifiable"
        assert np.isinf(step.loc[name, "se"])
        assert "structurally unidentifiable" in step.loc[name, "note"]
    assert step.loc["kp_hip", "flag"] == "ok"
    free = predict(ClosedLoop(DIP(body), saturation=False), stepped([0.4, 0.6], periods=6, amplitude=0.05))
    assert (free.table.flag == "ok").all()
    assert np.isfinite(free.table.se).all()


def test_the_whole_trial_prediction_times_the_take_over(body):
    """The paper's protocol: the whole-trial fit estimates the mode change's time, and the
    prediction gives its standard error (in seconds, finite and small)."""
    prediction = predict(ClosedLoop(DIP(body)), stepped([0.25, 0.45], periods=6))
    assert len(prediction.events) == 1
    assert 0 < prediction.events.se_s.iloc[0] < 1.0
    pooled = prediction.pooled()
    assert list(pooled.parameter[:2]) == ["kp_ankle", "kp_hip"]
    assert (pooled.se > 0).all()


def test_the_take_over_sits_at_the_twins_own_and_the_twins_fit_converges():
    """A body of the validation study (random body 1), 0.2 then 0.5 Hz per step: the take-over
    the angles' coordination places lies 1.5 s before the twin's own (32.53 s against 34.03 s);
    there the saturated step's standard errors were off the fits' by up to 1.9 and the noise-free
    twin's fit ended at Ipopt's iteration limit. The prediction at the truth takes the twin's own
    take-over; the twin's fit starts it where the fit would (the scan of runs of the model) and
    converges: no fallback note, the event at the twin's take-over, the gains near the truth."""
    from dipfit.design import _scanned, _twin
    from dipfit.fitting.api import _fitting_loop as fitting_loop

    body = Body.from_anthropometrics(75.2, 1.847, foot_length=0.277, table="deleva-female")
    gains = Gains.from_vector([2771.124, 2443.167, 658.1173, 466.6253, 873.4831, 235.8087, 41.24236, 25.51025])
    loop = ClosedLoop(DIP(body), gains)
    protocol = stepped([0.2, 0.5], periods=6)
    truth = predict(loop, protocol, noise=Noise(0.133), mode="per-step")
    run = truth.extra["run"]
    takeover = run.time[np.flatnonzero(np.diff(run.extra["takeover"]) > 0)[0]]
    assert abs(truth.events.time_s.iloc[0] - takeover) < 0.015
    assert truth.events.twin_time_s.iloc[0] == truth.events.time_s.iloc[0]
    # From the coordination's estimate (1.5 s early) the scan the fit starts from finds it too.
    _, steps, schedule = _twin(loop, protocol, gains, 100.0)
    early = schedule.with_time(0, 32.53)
    fit_loop = fitting_loop(body, saturation=True, strategy="takeover", bos="functional", options=FitOptions())
    found = _scanned(fit_loop, [Record.of_step(steps[1], early)], early, fit_loop.parameter_vector(gains),
                     parameter_reference(fit_loop))
    assert abs(found.events[0].time - takeover) < 0.25
    prediction = predict(loop, protocol, noise=Noise(0.133), mode="per-step", at="fit")
    assert not prediction.table.note.str.contains("noise-free twin's fit ended").any()
    event = prediction.events[prediction.events.steps == "[1]"]
    assert abs(event.time_s.iloc[0] - takeover) < 0.1
    step = prediction.table[prediction.table.step == 1]
    assert np.all(np.abs(step["at"] / step.truth - 1) < 0.02)


def test_the_exchange_reaches_the_brute_force_optimum_of_a_small_candidate_set(linear_loop):
    frequencies, periods, budget = (0.2, 0.3, 0.4), (3, 6), 30.0
    design = optimal_design(linear_loop, budget=budget, objective="A", frequencies=frequencies, periods=periods,
                            amplitudes=(0.05,), margin=0.0, order="increasing")
    info = design.information[0, 0]
    index = tuple(range(8))
    best = np.inf
    for counts in itertools.product([0, 3, 4, 5, 6], repeat=3):
        if sum(c / f for c, f in zip(counts, frequencies, strict=True)) > budget + 1e-9 or not any(counts):
            continue
        total = sum(info[f, c] for f, c in enumerate(counts) if c)
        best = min(best, criterion(total, "A", index))
    assert design.value == pytest.approx(best, rel=1e-9)
    assert design.protocol.duration <= budget + 1e-9
    assert list(design.steps.frequency_hz) == sorted(design.steps.frequency_hz)
    assert (design.steps.periods >= 3).all()


def test_under_low_passed_noise_the_exchange_minimises_the_fits_sandwich_covariance(linear_loop):
    """The fit is unweighted least squares: under low-passed noise its covariance is the sandwich
    A^-1 B A^-1, not the inverse information. A one-step design's criterion, from the candidate's
    information and meat, is the whole prediction's (which filters the Jacobian), to 1e-3; the
    white-noise formula misses it by more than 5 % at a 2 Hz low-pass."""
    noise = Noise(0.1, lowpass_hz=2.0)
    design = optimal_design(linear_loop, budget=14, objective="A", frequencies=(0.3,), periods=(4, 4),
                            amplitudes=(0.05,), margin=0.0, noise=noise)
    pooled = predict(linear_loop, design.protocol, noise=noise, shared=GAIN_NAMES).pooled()
    predicted = float(np.sum(pooled.relative_se ** 2))
    assert design.value == pytest.approx(predicted, rel=1e-3)
    white = criterion(design.information[0, 0, 0, 4], "A", tuple(range(8)))
    assert abs(white / predicted - 1) > 0.05


def test_the_orders_are_permutations_that_go_up_and_down_by_at_most_two_steps():
    for n in range(1, 9):
        for order in ORDERS[1:]:
            run = _arranged(n, order)
            assert sorted(run) == list(range(n))
            assert np.max(np.abs(np.diff(run)), initial=0) <= (1 if order in ("increasing", "decreasing") else 2)
        if n >= 3:
            up_down, down_up = np.diff(_arranged(n, "up-down")), np.diff(_arranged(n, "down-up"))
            top, bottom = _arranged(n, "up-down").index(n - 1), _arranged(n, "down-up").index(0)
            assert (up_down[:top] > 0).all() and (up_down[top:] < 0).all()
            assert (down_up[:bottom] < 0).all() and (down_up[bottom:] > 0).all()


def test_the_order_is_chosen_on_the_sequence_whose_hysteresis_keeps_a_step_anti_phase():
    """The paper's subject: 0.3 Hz from standing runs in-phase, after 0.45 Hz anti-phase with the
    ankle saturated (the hysteresis of the take-over). The design's two orders are each predicted
    as a whole, and differ; the one kept is the better, and its criterion is that of an
    independent prediction of each order's protocol. A jump from 0.3 to 0.6 Hz throws the twin
    (it falls 1.8 s into the 0.6 Hz step, though each step alone is safe): that order is
    ruled out."""
    loop = ClosedLoop(DIP(Body.paper_subject()))
    target = ("stiffness_ankle", "stiffness_hip")
    design = optimal_design(loop, budget=40.0, objective="targeted", parameters=target, frequencies=(0.3, 0.45),
                            periods=(4, 6), amplitudes=(0.10,), margin=0.0)
    orders = design.orders.set_index("order")
    assert list(orders.index) == ["increasing", "decreasing"]
    assert orders.safe.all()
    assert design.order == orders.sequence_value.idxmin()
    assert orders.loc[design.order, "chosen"] and orders.chosen.sum() == 1
    assert abs(np.log(orders.sequence_value.increasing / orders.sequence_value.decreasing)) > 0.5
    assert list(design.steps.frequency_hz) == list(design.protocol.frequencies)
    saturated = {}
    periods = dict(zip(design.steps.frequency_hz, design.steps.periods, strict=True))
    for name in ("increasing", "decreasing"):
        freqs = [float(f) for f in orders.frequencies_hz[name].split()]
        p = predict(loop, _protocol(freqs, [periods[f] for f in freqs], 0.10), shared=GAIN_NAMES)
        saturated[name] = float(p.table[p.table.frequency_hz == 0.3].saturated.iloc[0])
        pooled = p.pooled().set_index("parameter")
        value = float(np.sum((pooled.se[list(target)] / pooled.truth[list(target)]) ** 2))
        assert value == pytest.approx(orders.sequence_value[name], rel=1e-6)
    assert saturated["increasing"] < 0.05 and saturated["decreasing"] > 0.5
    thrown = optimal_design(loop, budget=40.0, objective="targeted", parameters=target, frequencies=(0.3, 0.6),
                            periods=(4, 6), amplitudes=(0.10,), margin=0.0).orders.set_index("order")
    assert not thrown.safe.increasing and "fell" in thrown.note.increasing
    assert thrown.safe.decreasing and thrown.chosen.decreasing


@pytest.mark.parametrize(("seed", "k"), [(7, 2), (7, 5)])
def test_on_bodies_the_project_does_not_contain_the_order_kept_is_the_best_safe_sequence(seed, k):
    """Random adults (tests/twins.py, the new-subject fit's): every order tried is a permutation
    of the design's steps, the order run is the best of the safe ones, and its criterion is an
    independent whole-trial prediction of the protocol run."""
    body, gains = random_body(seed, k)
    loop = ClosedLoop(DIP(body), gains)
    design = optimal_design(loop, budget=45.0, objective="A", frequencies=(0.2, 0.35, 0.5), periods=(3, 5),
                            amplitudes=(0.08,), margin=0.0)
    orders = design.orders
    for row in orders.itertuples():
        assert sorted(float(f) for f in row.frequencies_hz.split()) == sorted(design.steps.frequency_hz)
    pool = orders[orders.safe] if orders.safe.any() else orders
    assert orders[orders.chosen].order.iloc[0] == pool.order[pool.sequence_value.idxmin()] == design.order
    p = predict(loop, design.protocol, shared=GAIN_NAMES).pooled()
    assert float(np.sum(p.relative_se ** 2)) == pytest.approx(design.sequence_value, rel=1e-6)


def test_a_sequence_whose_take_over_the_fit_cannot_follow_is_not_chosen():
    """The paper's subject, 0.2 Hz, then 0.5, 0.3 and 0.15 Hz: during the descent the twin's
    take-over share decays to about 0.5, unseen in the angles' coordination (the schedule the fit
    reads holds the hip strategy). From 0.1 Hz, then 0.5, 0.3 and 0.2 Hz, the return is seen as a
    decay, but the schedule's decay follows the twin's partial return only roughly (apart by more
    than 0.1 for 17.6 s; random body 2's such descent had its steps' own fits rejected as a
    mismatch). The prediction says so at the steps concerned, and a design's sequence is given an
    infinite criterion. An ascent through the take-over is followed."""
    import dipfit.design as design_module

    loop = ClosedLoop(DIP(Body.paper_subject()))
    members = [(loop, loop.gains)]
    for freqs, periods in (([0.2, 0.5, 0.3, 0.15], [4, 8, 6, 3]), ([0.1, 0.5, 0.3, 0.2], [3, 10, 8, 6])):
        protocol = _protocol(freqs, periods, 0.10)
        p = predict(loop, protocol, shared=GAIN_NAMES)
        assert p.extra["schedule_mismatch"] > design_module.MISSED_SECONDS
        noted = p.table[p.table.note.str.contains("the fit's take-over schedule follows")]
        assert len(noted) and set(noted.frequency_hz) <= set(freqs[2:])
        value, *_, note, _ = design_module._sequence(members, protocol, Noise(), 100.0, 0.0, "A", tuple(range(8)),
                                                  FitOptions())
        assert value == np.inf and "would not reproduce" in note
    q = predict(loop, _protocol([0.2, 0.5], [4, 8], 0.10), shared=GAIN_NAMES)
    assert [e.kind for e in q.extra["schedule"].events] == ["rise"]
    assert q.extra["schedule_mismatch"] == 0 and not q.table.note.str.contains("schedule follows").any()


def _protocol(frequencies, periods, amplitude):
    durations = np.asarray(periods) / np.asarray(frequencies)
    boundaries = tuple(np.concatenate([[0.0], np.cumsum(durations)]).tolist())
    return Protocol("stepped", tuple(frequencies), boundaries, amplitude)


def test_a_step_whose_sequence_leaves_the_margin_in_every_order_is_dropped(linear_loop, monkeypatch):
    """The repair, wired: a sequence holding 0.4 Hz is judged unsafe in every order (as a frequency
    jump could make it); the design is chosen again without it, and says so."""
    import dipfit.design as design_module

    real = design_module._sequence

    def judged(members, protocol, *args):
        value, safe, cop, step, note, prediction = real(members, protocol, *args)
        if 0.4 in protocol.frequencies:
            return value, False, cop, protocol.frequencies.index(0.4), note, prediction
        return value, safe, cop, step, note, prediction

    monkeypatch.setattr(design_module, "_sequence", judged)
    design = optimal_design(linear_loop, budget=30.0, objective="A", frequencies=(0.2, 0.3, 0.4), periods=(3, 6),
                            amplitudes=(0.05,), margin=0.0)
    assert design.dropped == ((0.4, 0.05),)
    assert 0.4 not in design.protocol.frequencies and design.sequence_safe


def test_design_refuses_what_it_cannot_compute(linear_loop):
    with pytest.raises(DesignError, match="stepped protocol"):
        predict(linear_loop, chirp())
    with pytest.raises(DesignError, match="positive"):
        Noise(-0.1)
    with pytest.raises(DesignError, match="mode"):
        predict(linear_loop, stepped([0.3], periods=3), mode="both")
    with pytest.raises(DesignError, match="unknown parameters"):
        predict(linear_loop, stepped([0.3], periods=3), shared=("kp_knee",))
    with pytest.raises(DesignError, match="objective"):
        optimal_design(linear_loop, budget=100, objective="E")
    with pytest.raises(DesignError, match="--parameters"):
        optimal_design(linear_loop, budget=100, objective="targeted")
    with pytest.raises(DesignError, match="whole number of at least 1"):
        optimal_design(linear_loop, budget=100, prior=0)
    with pytest.raises(DesignError, match="spread"):
        optimal_design(linear_loop, budget=100, prior=3, spread=1.5)
    with pytest.raises(DesignError, match="order"):
        optimal_design(linear_loop, budget=100, order="random")
    with pytest.raises(DesignError, match="no design fits"):
        optimal_design(linear_loop, budget=1.0, frequencies=(0.3,), periods=(3, 4), amplitudes=(0.05,))


def test_read_protocol_reads_a_design_and_refuses_bad_tables(tmp_path):
    good = tmp_path / "design.csv"
    good.write_text("frequency_hz,periods,amplitude_m\n0.2,4,0.08\n0.5,6,0.08\n")
    protocol = read_protocol(good)
    assert protocol.frequencies == (0.2, 0.5)
    assert protocol.boundaries == pytest.approx((0.0, 20.0, 32.0))
    assert protocol.amplitude == 0.08
    for text, match in [("frequency_hz,periods\n0.2,4\n", "no column amplitude_m"),
                        ("frequency_hz,periods,amplitude_m\n0.2,4,0.08\n0.5,6,0.1\n", "amplitudes"),
                        ("frequency_hz,periods,amplitude_m\n0.2,1,0.08\n", "at least 2 periods"),
                        ("frequency_hz,periods,amplitude_m\n0.2,4,0.08\n0.2,4,0.08\n", "more than once")]:
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(ProtocolError, match=match):
            read_protocol(bad)


def test_dipfit_design_writes_a_protocol_that_dipfit_simulate_runs(tmp_path, capsys):
    out = tmp_path / "design"
    assert main(["design", "--budget", "20", "--frequencies", "0.3,0.4", "--periods", "3,4", "--amplitudes", "0.05",
                 "--out", str(out)]) == 0
    steps = pd.read_csv(out / "design.csv")
    assert steps.duration_s.sum() <= 20 + 1e-6
    target = pd.read_csv(out / "target.csv")
    assert np.allclose(np.diff(target.time_s), 0.01)
    assert target.target_m.max() - target.target_m.min() == pytest.approx(0.10, abs=2e-3)
    table = pd.read_csv(out / "predicted_se.csv")
    assert list(table.columns[:3]) == ["parameter", "truth", "se_design"]
    assert (table.se_paper > 0).all()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["budget_s"] == 20
    assert PRODUCES["design"] == DESIGN_FILES and all((out / name).exists() for name in DESIGN_FILES)
    orders = pd.read_csv(out / "orders.csv")
    assert summary["order"] == orders[orders.chosen].order.iloc[0]
    assert [float(f) for f in orders[orders.chosen].frequencies_hz.iloc[0].split()] == list(steps.frequency_hz)
    # The design as one sequence, simulated here from its own file: the summary's CoP extremes
    # and verdict against the 5 mm default margin.
    whole = simulate(ClosedLoop(DIP(Body.paper_subject())), read_protocol(out / "design.csv"))
    assert summary["sequence_cop_m"] == pytest.approx([whole.cop.min(), whole.cop.max()], abs=1e-9)
    inside = whole.heel + 0.005 - 1e-6 <= whole.cop.min() and whole.cop.max() <= whole.toe - 0.005 + 1e-6
    assert summary["sequence_safe"] is bool(whole.success and inside)
    run = tmp_path / "run"
    assert main(["simulate", "--protocol", str(out / "design.csv"), "--out", str(run)]) == 0
    assert len(pd.read_csv(run / "steps.csv")) == len(steps)
    # An impossible budget: one line, exit 2, nothing written.
    failed = tmp_path / "failed"
    assert main(["design", "--budget", "1", "--frequencies", "0.3", "--periods", "3,4", "--out", str(failed)]) == 2
    assert "no design fits" in capsys.readouterr().err
    assert not failed.exists() or not any(p for p in failed.iterdir() if not p.name.startswith("."))


@pytest.mark.slow
def test_predicted_standard_errors_match_the_fits_of_noisy_twins(tmp_path):
    """studies/design_validation.py on the paper's subject, 12 seeds, an unsaturated 0.2 Hz step
    and a saturated 0.5 Hz one (per-step fits): the median fitted standard error of every ok gain
    within 0.8-1.25 of the prediction at the twin's fit; the spread of the estimates within the
    wider window its 12-seed sampling error allows (0.6-1.5) at the unsaturated step, and 0.5-1.5
    at the saturated one (its kp_ankle scatters 0.70 of the prediction over 20 seeds: the
    disagreement at the saturation's edge that the prediction's note names)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "studies" / "design_validation.py"
    spec = importlib.util.spec_from_file_location("design_validation", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    table, _ = module.run(tmp_path, module.bodies(1), 12, [0.2, 0.5], 6, "per-step")
    result = module.summary(table)
    ok = result[(result.flag_predicted == "ok") & (result.ok_seeds >= 10)]
    assert len(ok) >= 14
    assert ok.fit_over_predicted_fit.between(0.8, 1.25).all()
    low = np.where(ok.frequency_hz < 0.3, 0.6, 0.5)
    assert ((ok.spread_over_predicted_fit >= low) & (ok.spread_over_predicted_fit <= 1.5)).all()
    assert ok[ok.frequency_hz > 0.3].note_predicted.str.contains("saturated").all()
