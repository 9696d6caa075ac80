"""The starts policy: which steps get further starts (failed, on a bound, or apart from both
neighbours), which starts (both neighbours' estimates, the body's defaults and space-filling
points within the bounds), and the refits from them, in turn or on joblib workers
(``FitOptions.jobs``, [`dipfit.parallel.run_tasks`][dipfit.parallel.run_tasks]); the lowest converged cost wins.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from dipfit.controller import GAIN_NAMES, ClosedLoop
from dipfit.fitting import nlp
from dipfit.fitting.assess import assess_solution, count_agreeing, probe_angles
from dipfit.fitting.problem import Bounds
from dipfit.fitting.results import SUCCESS_STATUSES, FitOptions, FitResult, Flag, Status
from dipfit.fitting.solve import Problem, parameter_bounds
from dipfit.parallel import run_tasks
from dipfit.progress import Progress
from dipfit.records import Record, ShareSchedule, Step

__all__: list[str] = []


def _space_filling(n: int, lower: np.ndarray, upper: np.ndarray, seed: int) -> np.ndarray:
    """n points of a Latin hypercube, log-uniform within the bounds (scaled units): each of the n
    strata of every parameter's log-range holds one point. In NumPy: scipy's Sobol sequence
    initialises its tables in compiled code that swallows a Ctrl-C arriving then (measured:
    ``dipfit fit`` went on and wrote its results)."""
    if n == 0:
        return np.empty((0, lower.size))
    rng = np.random.default_rng(seed)
    low = np.log(np.maximum(lower, 1e-3))
    high = np.log(np.maximum(upper, np.exp(low) * (1 + 1e-9)))
    strata = np.column_stack([rng.permutation(n) for _ in range(lower.size)])
    points = (strata + rng.uniform(size=(n, lower.size))) / n
    return np.exp(low + points * (high - low))


#: Spacing of the mode-change scan's grid [target periods of the step] (and at most
#: EVENT_SCAN_MAX_S): a take-over placed one period off fits the step's angles far worse than
#: one placed right, so a grid finer than a period finds the basin the NLP's local search
#: then refines.
EVENT_SCAN_PERIODS = 0.1
EVENT_SCAN_MAX_S = 0.25
#: At most this many grid points per event (a long decay window is scanned more coarsely).
EVENT_SCAN_POINTS = 80


def scanned_schedule(loop: ClosedLoop, step: Step, schedule: ShareSchedule | None, params: np.ndarray,
                     p_ref: np.ndarray) -> ShareSchedule | None:
    """The schedule with each mode change whose window lies in ``step`` moved to the grid time,
    within its window, at which a run of the step's model (single shooting from the data's first
    node, with ``params`` [SI], the fit's discretisation) fits the measured angles best.

    The NLP's event time is a local search: started on the wrong side of a period it settles in
    a local minimum (measured on a 120 Hz twin whose angles cross 90 deg of relative phase two
    seconds before its take-over: cost 8e5 there against 1e3 at the take-over), while the scan's
    runs cost a few milliseconds each. A record without such an event is returned unchanged."""
    if schedule is None or not schedule.events:
        return schedule
    t0, t1 = float(step.time[0]), float(step.time[-1])
    x0 = nlp.seed_nodes(Record.of_step(step))[:, :1]
    s = (np.asarray(params, float) / p_ref)[:, None]
    for e, event in enumerate(schedule.events):
        low, high = max(event.window[0], t0), min(event.window[1], t1)
        if high <= low:
            continue
        spacing = min(EVENT_SCAN_PERIODS / step.frequency, EVENT_SCAN_MAX_S)
        grid = np.linspace(low, high, int(np.clip(np.ceil((high - low) / spacing), 2, EVENT_SCAN_POINTS)) + 1)
        costs = []
        for t_e in grid:
            candidate = schedule.with_time(e, t_e)
            record = Record.of_step(step, candidate)
            with np.errstate(all="ignore"):
                angles = probe_angles(loop, record, record.stage_inputs(candidate), x0, s, tuple(p_ref))[:, :, 0]
                cost = float(np.sum((angles - record.q) ** 2))
            costs.append(cost if np.isfinite(cost) else np.inf)
        if np.isfinite(min(costs)):
            schedule = schedule.with_time(e, float(grid[int(np.argmin(costs))]))
    return schedule


def _needs_starts(result: FitResult, neighbours: list[FitResult]) -> bool:
    """A step gets further starts when it failed, ends on a bound, or disagrees with both
    converged neighbours by more than four standard errors in two or more parameters (the eight
    gains: a passive model's fitted fields, shared in the whole trial, may rest on a bound).
    A step whose discretisation is unstable does not: the sampling rate, not the start, is wrong."""
    if result.status == Status.REJECTED_UNSTABLE_STEP:
        return False
    if not result.success or Flag.AT_BOUND in [result.flags[n] for n in GAIN_NAMES]:
        return True
    good = [n for n in neighbours if n is not None and n.success]
    if len(good) < 1:
        return False
    mine = result.vector()
    disagree = []
    for n in good:
        z = np.abs(mine - n.vector()) / np.sqrt(result.se**2 + n.se**2)
        disagree.append(np.sum(z > 4) >= 2)
    return all(disagree)


def _further_starts(problem_starts: list[np.ndarray], result: FitResult, neighbours, p_ref, bounds, options, k):
    """Starts (SI) for a step that needs them: both neighbours, the defaults, space-filling points."""
    starts = [n.vector() for n in neighbours if n is not None and n.success]
    starts.append(p_ref.copy())
    lower, upper = bounds
    starts += list(_space_filling(options.starts, lower / p_ref, upper / p_ref, options.seed + k) * p_ref)
    return starts


#: Further starts always tried, whatever the time budget: both neighbours' estimates.
MIN_FURTHER_STARTS = 2


def _refit_step(loop: ClosedLoop, step: Step, schedule, bounds: Bounds, options: FitOptions, p_ref: np.ndarray,
                current: FitResult, candidates: list[np.ndarray], progress: Progress | None = None,
                budget: float = np.inf) -> FitResult:
    """A step refitted from further starts (SI), in turn, keeping the lowest converged cost; it
    stops as soon as another start reaches the best solution again (within one standard error),
    or, past MIN_FURTHER_STARTS, once ``budget`` seconds are spent (``extra["starts_budget_hit"]``).
    ``progress`` hears of each start (as a note) and of each solve's iterations."""
    started = time.perf_counter()
    problem = Problem(loop, [Record.of_step(step, schedule)], schedule, (), bounds, options, p_ref)
    best, agreeing, tried, iterations = current, 1 if current.success else 0, 0, current.iterations
    stopped = False
    for number, start in enumerate(candidates, start=1):
        if number > MIN_FURTHER_STARTS and time.perf_counter() - started > budget:
            stopped = True
            break
        if progress is not None:
            progress(0, 0, f"{step.frequency:.2f} Hz: further start {number} of at most {len(candidates)}, "
                           f"{time.perf_counter() - started:.0f} s")
        problem.label = f"{step.frequency:.2f} Hz, start {number}/{len(candidates)}"
        solved = problem.solve(problem.initial_w(np.asarray(start, float)[None, :] / p_ref), progress=progress)
        tried += 1
        iterations += solved.iterations
        if solved.status not in SUCCESS_STATUSES:
            continue
        candidate = assess_solution(problem, solved, 0.0, 1, 1)[0]
        if not candidate.success:
            continue
        if best.success and count_agreeing(best.vector() / p_ref, [candidate.vector() / p_ref], best.se / p_ref):
            agreeing += 1
            break  # found again from elsewhere: the best solution stands
        if not best.success or candidate.cost < best.cost:
            best, agreeing = candidate, 1
    if best is current:
        best = replace(current, extra=dict(current.extra))
    best.extra["starts_budget_hit"] = stopped
    best.extra["further_starts_offered"], best.extra["further_starts_tried"] = len(candidates), tried
    best.starts = current.starts + tried
    best.starts_agreeing = agreeing
    best.iterations = iterations
    best.seconds = current.seconds + time.perf_counter() - started
    return best


def _refit_job(args):
    """_refit_step in a joblib worker (the loop rebuilt from its description)."""
    described, step, schedule, bounds, options, p_ref, current, candidates, budget = args
    return _refit_step(ClosedLoop.from_dict(described), step, schedule, bounds, options, p_ref, current, candidates,
                       budget=budget)


def _neighbours(results: list[FitResult], k: int) -> list[FitResult | None]:
    """Step k's neighbours in the chain: the one before and the one after (None at an end)."""
    return [results[k - 1] if k > 0 else None, results[k + 1] if k + 1 < len(results) else None]


def needing_starts(results: list[FitResult]) -> list[int]:
    """The steps that need further starts (``_needs_starts``)."""
    return [k for k in range(len(results)) if _needs_starts(results[k], _neighbours(results, k))]


def with_more_starts(loop, steps, results, schedule, bounds, options, p_ref, progress,
                     notes: list | None = None) -> list[FitResult]:
    """Re-fit the steps that need it from further starts (_refit_step); keep each step's best.
    Each step's starts stop at FitOptions.starts_budget of the per-step fits' seconds; a step
    stopped there is named in ``notes``."""
    todo = needing_starts(results)
    if not todo:
        return results
    chain_seconds = sum(r.seconds for r in results)
    budget = np.inf if options.starts_budget is None else options.starts_budget * chain_seconds
    if progress is not None:
        progress(0, len(todo), f"further starts for {len(todo)} step(s): "
                               + ", ".join(f"{steps[k].frequency:.2f} Hz" for k in todo))
    jobs = []
    for k in todo:
        candidates = _further_starts([], results[k], _neighbours(results, k), p_ref, parameter_bounds(loop, bounds),
                                     options, k)
        jobs.append((steps[k], results[k], candidates))
    if options.jobs > 1:
        described = loop.to_dict()
        redone = run_tasks(_refit_job, [((described, step, schedule, bounds, options, p_ref, current, candidates,
                                          budget),)
                                        for step, current, candidates in jobs], jobs=options.jobs)
    else:
        redone = []
        for number, (step, current, candidates) in enumerate(jobs, start=1):
            redone.append(_refit_step(loop, step, schedule, bounds, options, p_ref, current, candidates, progress,
                                      budget=budget))
            if progress is not None:
                r = redone[-1]
                progress(number, len(jobs), f"further starts, {r.frequency:.2f} Hz: {r.starts} starts, "
                                            f"{r.starts_agreeing} agreeing, {'ok' if r.success else r.status}")
    for k, new in zip(todo, redone, strict=True):
        results[k] = new
        if new.extra.get("starts_budget_hit") and notes is not None:
            notes.append(f"{new.frequency:.2f} Hz: further starts stopped after {new.extra['further_starts_tried']} of "
                         f"{new.extra['further_starts_offered']} at the time budget ({options.starts_budget:g} of the "
                         f"per-step fits' {chain_seconds:.0f} s; FitOptions.starts_budget)")
    return results
