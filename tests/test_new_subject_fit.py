"""A new subject's fit. Timing the take-over: the schedule's window holds a twin's real take-over, and the scan of the
step's model finds it from a start on the wrong side of a period.

Twins of random bodies (both tables, 48-110 kg, feet 0.20-0.30 m, gains within 25 % of each
body's defaults, the paper's stepped protocol): the simulation's own take-over drive says when
the hip took the task over. Some of them cross 90 deg of mean relative phase before their
take-over (the ankle strategy's phase lag grows with the frequency), which put the take-over
outside the window the fit searched and left the NLP in a local minimum a period away.

And the time a step that no start fits may take: its further starts stop at their budget.
"""

import numpy as np
import pytest

from dipfit import DIP, ClosedLoop, stepped
from dipfit.fitting import FitOptions, estimate_schedule, fit_step
from dipfit.fitting.solve import parameter_reference
from dipfit.fitting.starts import EVENT_SCAN_MAX_S, EVENT_SCAN_PERIODS, scanned_schedule
from dipfit.records import Step
from dipfit.simulation import simulate
from twins import random_body


def fitting_loop(body):
    """The loop the fit fits (the share read from the schedule), with its default sharpness."""
    return ClosedLoop(DIP(body), sharpness=FitOptions().sharpness, memory="input")


def random_twin(seed, k: int, rate: float):
    """(simulation, body) of a random body's twin at ``rate`` [Hz] (the calibration's draw)."""
    body, truth = random_body(seed, k)
    result = simulate(ClosedLoop(DIP(body), truth), stepped(), sample_rate=rate, substeps=max(1, round(300 / rate)))
    assert not result.fell
    return result, body


#: (seed, k, rate): two twins whose phase crosses 90 deg before the take-over (0.3 s and, at
#: 120 Hz, 1.9 s before it), one whose take-over comes first.
TWINS = [(7, 2, 100.0), (2026, 0, 120.0), (7, 5, 100.0)]


@pytest.fixture(scope="module", params=TWINS, ids=[f"{s}-{k}-{r:g}Hz" for s, k, r in TWINS])
def twin(request):
    result, body = random_twin(*request.param)
    drive = np.asarray(result.extra["drive"])
    assert drive.any() and drive[0] == 0
    switch = float(result.time[np.argmax(drive > 0.5)])
    schedule = estimate_schedule(result.time, result.q, result.frequency)
    return result, body, switch, schedule


def test_the_rise_window_holds_the_take_over(twin):
    result, _, switch, schedule = twin
    assert [e.kind for e in schedule.events] == ["rise"]
    low, high = schedule.events[0].window
    assert low < switch < high
    # ... and ends within a few periods of it: a window is not the whole record.
    period = 1 / result.frequency[np.searchsorted(result.time, switch)]
    assert high - switch < 4 * period


def test_the_scan_finds_the_take_over_from_the_wrong_side(twin):
    """Started at the window's first second (the wrong side of the take-over by one or more
    periods), with the estimate the fit's chain hands on (the preceding step's per-step fit,
    itself started from the body's defaults), the scan lands within two grid spacings of the
    take-over."""
    result, body, switch, schedule = twin
    at = np.isclose(result.step, result.step[np.searchsorted(result.time, switch)])
    before = np.isclose(result.step, result.step[np.flatnonzero(at)[0] - 1])
    steps = [Step(result.time[m], result.target[m], result.q[m], float(result.step[m][0])) for m in (before, at)]
    loop = fitting_loop(body)
    neighbour = fit_step(steps[0], loop=loop)
    assert neighbour.success
    event = schedule.events[0]
    wrong = schedule.with_time(0, event.window[0])
    found = scanned_schedule(loop, steps[1], wrong, neighbour.vector(), parameter_reference(loop))
    spacing = min(EVENT_SCAN_PERIODS / steps[1].frequency, EVENT_SCAN_MAX_S)
    assert abs(found.events[0].time - switch) <= 2 * spacing


def test_a_step_without_a_mode_change_is_left_alone(twin):
    result, body, _, schedule = twin
    at = np.isclose(result.step, result.step[0])
    step = Step(result.time[at], result.target[at], result.q[at], float(result.step[0]))
    loop = fitting_loop(body)
    assert scanned_schedule(loop, step, schedule, loop.parameter_vector(), parameter_reference(loop)) == schedule
    assert scanned_schedule(loop, step, None, loop.parameter_vector(), parameter_reference(loop)) is None


def test_further_starts_stop_at_their_time_budget(dip):
    """A step that no start can fit (two Ipopt iterations each) takes both neighbours' starts and
    then stops at the budget, and the trial's notes name it; without a budget every start runs."""
    from dipfit.fitting import Bounds
    from dipfit.fitting.starts import MIN_FURTHER_STARTS, with_more_starts

    run = simulate(ClosedLoop(dip, saturation=False), stepped([0.30, 0.35, 0.40], periods=3))
    steps = [Step(run.time[m], run.target[m], run.q[m], f)
             for f in (0.30, 0.35, 0.40) for m in [np.isclose(run.step, f)]]
    loop = ClosedLoop(dip, saturation=False, memory="input")
    for budget, expected in ((1e-9, MIN_FURTHER_STARTS), (None, None)):
        options = FitOptions(max_iter=2, damping=(1.0,), starts=3, starts_budget=budget)
        first = [fit_step(step, loop=loop, options=options) for step in steps]
        assert not any(r.success for r in first)
        notes = []
        redone = with_more_starts(loop, steps, first, None, Bounds.physiological(dip.body), options,
                                  parameter_reference(loop), None, notes)
        for r in redone:
            offered = r.extra["further_starts_offered"]
            assert r.extra["further_starts_tried"] == (offered if expected is None else expected)
            assert r.extra["starts_budget_hit"] == (expected is not None)
        assert len(notes) == (3 if expected is not None else 0)
        assert all(f"further starts stopped after {MIN_FURTHER_STARTS} of" in note for note in notes)


def test_a_two_cycle_of_costs_is_told_from_convergence():
    from dipfit.fitting.nlp import CYCLE_ITERATIONS, cycling

    two = [20613.817, 20613.135] * (CYCLE_ITERATIONS // 2 + 1)
    assert cycling([2.1e4, 2.09e4] + two)
    assert not cycling(two[: CYCLE_ITERATIONS + 1])  # too short to tell
    converging = list(2.0e4 + 100 * 0.5 ** np.arange(12))
    assert not cycling(converging)
    damped = list(2.0e4 + 50 * (-0.7) ** np.arange(12))  # alternating, but each swing smaller
    assert not cycling(damped)
    assert not cycling([1.0, float("nan")] * 6)


def test_a_cycling_attempt_goes_on_with_more_damping(dip, monkeypatch):
    """Where the first damping's iterates cycle, its solve stops there and the next damping
    goes on from its last iterate to the same optimum (the cycle detector forced on after three
    iterations: the wiring, not the criterion)."""
    from dipfit.fitting import Bounds, nlp
    from dipfit.fitting.solve import Problem
    from dipfit.records import Record

    run = simulate(ClosedLoop(dip, saturation=False), stepped([0.30], periods=4))
    rng = np.random.default_rng(3)
    step = Step(run.time, run.target, run.q + rng.normal(0, np.radians(0.1), run.q.shape), 0.30)
    loop = ClosedLoop(dip, saturation=False, memory="input")
    options = FitOptions(damping=(1.0, 10.0))
    p_ref = parameter_reference(loop)

    def solved(problem):
        return problem.solve(problem.initial_w(loop.parameter_vector()[None, :] / p_ref))

    plain = solved(Problem(loop, [Record.of_step(step)], None, (), Bounds.physiological(dip.body), options, p_ref))
    monkeypatch.setattr(nlp, "cycling", lambda costs: len(costs) >= 3)
    problem = Problem(loop, [Record.of_step(step)], None, (), Bounds.physiological(dip.body), options, p_ref)
    stopped = solved(problem)
    first = problem.solver(1.0, problem.attempt_limits()[0])._dipfit_callback
    assert first.stopped_cycling and stopped.iterations > 2  # stopped at the first damping, went on with 10
    assert stopped.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert stopped.cost == pytest.approx(plain.cost, rel=1e-6)
