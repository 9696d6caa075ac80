"""The identification's entry point: [`fit`][dipfit.fitting.api.fit] a trial, get a
[`GainTable`][dipfit.fitting.results.GainTable].

How a trial is fitted (docs/fit.md gives the measurements behind each choice):

1. **The take-over schedule.** With the take-over strategy, the share of the head task handed to
   the hip, ``z``, is the controller's hidden state. The coordination seen in the measured angles
   says where it is (in-phase: the ankle strategy, z = 0; anti-phase: the hip, z = 1); between
   mode changes z follows the strategy's own dynamics
   ([`ShareSchedule`][dipfit.records.ShareSchedule]).
   The time of each mode change is estimated by profiling the fit's cost over it.
2. **Per-step fits**: each step on its own, multiple shooting with Ipopt
   ([`dipfit.fitting.nlp`][dipfit.fitting.nlp]),
   starting from the previous step's estimate or the body's defaults. A step that fails, ends on a
   bound or disagrees with its neighbours gets further starts (both neighbours, the defaults and
   space-filling points within the bounds, on joblib workers with ``jobs``); the lowest cost wins.
3. **Whole-trial fit** (``mode="whole-trial"``, the default for a continuous stepped record): one NLP
   over every sample, the node states continuous across step boundaries, kp and kd per step, the
   passive parameters per step or ``shared`` by all steps, started from the per-step fits. A
   nonlinear passive model (``passive="riener-edrich"`` or ``"cubic"``) shares its passive
   parameters, and its own fitted fields (the cubic's stiffening and damping growth), by all steps.
4. **Honest results** ([`dipfit.fitting.statistics`][dipfit.fitting.statistics]): standard errors of the free parameters
   only, a flag per parameter (``ok``, ``at_bound``, ``not_identifiable``), a residual whiteness
   test (``Rejected_Model_Mismatch``), AIC and BIC per step and per trial. A failed step has NaN
   gains, standard errors and correlations, in the files and in the result objects.
5. **The profile check** of the reported steps
   ([`profile_check`][dipfit.fitting.statistics.profile_check]): the cost of each step's own
   samples along each ``ok`` parameter's profile line at 2 and 4 standard errors; a standard
   error is widened where the cost is flatter than its quadratic, and the parameter flagged
   ``not_identifiable`` where it is much flatter.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, replace

import numpy as np

from dipfit._names import PASSIVE
from dipfit.controller import ClosedLoop, Gains, GivenShare, Takeover
from dipfit.controller.passive import passive_by_name
from dipfit.errors import FitError, UsageError
from dipfit.fitting import nlp
from dipfit.fitting.assess import (  # noqa: F401  (AGREEMENT_SE, NOISELESS_SD_DEG, PROBE_CHUNK: re-exported)
    AGREEMENT_SE,
    NOISELESS_SD_DEG,
    PROBE_CHUNK,
    agreement_checked,
    assess_solution,
    count_agreeing,
    probe_angles,
    profile_checked,
    profile_checked_all,
    trial_criteria,
)
from dipfit.fitting.problem import Bounds, estimate_schedule
from dipfit.fitting.results import IPOPT_STATUS, SUCCESS_STATUSES, FitOptions, FitResult, GainTable, Status
from dipfit.fitting.solve import (  # noqa: F401  (ATTEMPT_ITERATIONS, EVENT_TAIL: re-exported)
    ATTEMPT_ITERATIONS,
    EVENT_TAIL,
    Problem,
    Solved,
    full_start,
    parameter_bounds,
    parameter_reference,
    shared_index,
    solve_from,
)
from dipfit.fitting.starts import needing_starts, scanned_schedule, with_more_starts
from dipfit.fitting.statistics import information_criteria
from dipfit.limits import require_fit_memory
from dipfit.model import DIP
from dipfit.parallel import background
from dipfit.progress import Progress, watched
from dipfit.records import Record, ShareSchedule, Step

#: The solver session's old private names (tests and benchmarks import them from here).
_Problem, _Solved = Problem, Solved

__all__ = ["FitOptions", "FitResult", "GainTable", "fit", "fit_records", "fit_step", "parameter_bounds",
           "parameter_reference"]


def fit_records(loop: ClosedLoop, records: list[Record], *, schedule: ShareSchedule | None = None,
                shared=(), bounds: Bounds | None = None, options: FitOptions | None = None,
                starts: list[np.ndarray] | None = None, nodes=None, timed_events: bool = True,
                progress: Progress | None = None) -> tuple[list[FitResult], Problem, Solved]:
    """Fit ``records`` in one NLP (the building block of [`fit`][dipfit.fitting.api.fit]).

    Parameters
    ----------
    loop : ClosedLoop
        A loop with ``memory="input"`` (the take-over share read from the schedule).
    records : list of Record
        One NLP block each; their steps are numbered in order.
    schedule : ShareSchedule, optional
        The take-over share (None: zero; loops without the take-over ignore it).
    shared : sequence of str
        Parameter names common to all steps (a nonlinear passive model's fitted fields always
        are).
    bounds : Bounds, optional
        Default [`Bounds.physiological`][dipfit.fitting.problem.Bounds.physiological] of the
        loop's body (a passive model's fitted fields: their ``PARAMETERS`` bounds).
    options : FitOptions, optional
        Solver settings and the tests' thresholds (default ``FitOptions()``).
    starts : list of arrays (n_steps, 8) or (n_steps, n_params), optional
        Starting parameters [SI]; default the body's default gains (and the passive model's own
        fitted fields).
    nodes : list of arrays (4, n), optional
        Node seeds per record (default from the data).
    timed_events : bool
        Estimate the times of the schedule's mode changes within their windows in the NLP.

    Returns
    -------
    results : list of FitResult
        A result per step, records in order.
    problem : Problem
        The NLP as set up (layout, inputs, solvers).
    solved : Solved
        The best solve: Ipopt's status, the cost, the solution vector, the iterations.

    Raises
    ------
    FitError
        If a name in ``shared`` is not a parameter, the records are sampled at different
        rates, or the loop has a sensorimotor delay (the fit's shooting nodes carry no history).
    """
    if loop.delay:
        raise FitError(f"the loop has a delay of {1e3 * loop.delay:.4g} ms: the fit identifies the loop without "
                       "delay (its multiple shooting carries no history buffer); fit loop.variant(delay=0), and "
                       "simulate the delayed loop with dp.simulate")
    options = options or FitOptions()
    body = loop.dip.body
    bounds = bounds or Bounds.physiological(body, loop.dip.gravity)
    names = loop.parameter_names
    unknown = [name for name in shared if name not in names]
    if unknown:
        raise FitError(f"shared: unknown parameters {unknown}; the parameters are {', '.join(names)}")
    shared_at = shared_index(loop, shared)
    p_ref = parameter_reference(loop)
    start_time = time.perf_counter()
    problem = Problem(loop, records, schedule, shared_at, bounds, options, p_ref, timed_events)
    problem.progress = progress
    n_steps = problem.n_steps
    starts = [np.tile(p_ref, (n_steps, 1))] if starts is None else starts
    scaled = [full_start(loop, s, n_steps) / p_ref for s in starts]
    best, converged = solve_from(problem, scaled, nodes, progress)
    results = assess_solution(problem, best, time.perf_counter() - start_time, len(scaled), 1)
    if converged and results[0].success:
        se = np.array([r.se / p_ref for r in results])
        agreeing = count_agreeing(problem.params_of(best.w).ravel(), [c.ravel() for c in converged], se.ravel())
        for r in results:
            r.starts_agreeing = agreeing
    elif not converged:
        for r in results:
            r.starts_agreeing = 0
    return results, problem, best


def _fitting_loop(body, *, saturation: bool, strategy, bos, options: FitOptions, passive="linear") -> ClosedLoop:
    return ClosedLoop(DIP(body), saturation=saturation, strategy=strategy, bos=bos,
                      sharpness=options.sharpness if saturation else None, memory="input", passive=passive)


def _has_takeover(loop: ClosedLoop) -> bool:
    return isinstance(loop.strategy, GivenShare) and isinstance(loop.strategy.base, Takeover)


def fit(trial, *, steps=None, saturation: bool = True, strategy="takeover", mode: str = "auto", shared=None,
        bounds: Bounds | None = None, options: FitOptions | None = None, bos: str = "functional",
        passive="linear", progress="auto") -> GainTable:
    """Fit the closed loop to a trial: kp, kd, stiffness and damping per frequency step (eq. 4).

    Parameters
    ----------
    trial : Trial or str or Path
        The subject's trial ([`read_trial`][dipfit.io.trial.read_trial]), or the path of one.
    steps : sequence of float, optional
        Only these steps [Hz].
    saturation : bool
        Fit the loop with the ankle saturation (the paper's model) or without.
    strategy : str or Strategy
        The saturation strategy (default the take-over).
    mode : str
        ``"whole-trial"``: one NLP over the continuous record; ``"per-step"``: each step on its
        own; ``"auto"`` (default): whole-trial for a continuous stepped record.
    shared : sequence of str, optional
        Parameters common to all steps (whole-trial mode; ``PASSIVE`` for the passive ones).
        Default none for the linear passive joints, ``PASSIVE`` for a nonlinear model (whose
        fitted fields are always shared).
    bounds : Bounds, optional
        Default [`Bounds.physiological`][dipfit.fitting.problem.Bounds.physiological] of the
        subject.
    options : FitOptions, optional
        Solver settings, starts and the tests' thresholds.
    bos : str
        Base of support of the loop (``"functional"`` or ``"foot"``).
    passive : str or Passive
        The passive joints: ``"linear"`` (the paper's, default), ``"riener-edrich"`` or
        ``"cubic"`` (or a [`Passive`][dipfit.controller.passive.Passive] object with its fixed
        fields). A nonlinear model's passive parameters are shared by all steps of the whole
        trial by default, and its ``FITTED`` fields (the cubic's stiffening and damping growth)
        are estimated beside the gains, with their own columns in the table.
    progress : Progress or "auto" or False or None
        Called after each step, during long solves and for each further start. ``"auto"``
        (default): a progress bar where a person watches (a terminal or a notebook,
        [`watched`][dipfit.progress.watched]), nothing elsewhere; ``False`` or None: silent.

    Returns
    -------
    GainTable
        A row per step; ``mode``, ``schedule``, trial ``aic`` and ``bic``. The reported steps'
        ``ok`` parameters have passed the profile check
        ([`profile_check`][dipfit.fitting.statistics.profile_check]): their standard errors are
        widened where the cost is flatter than its quadratic (``extra["profile_widening"]``).

    Raises
    ------
    FitError
        If ``passive`` is unknown, ``mode`` is unknown, there is no step to fit,
        ``mode="whole-trial"`` is asked for a record that is not continuous, ``shared`` is given
        without the whole-trial mode, or the steps have more samples than a fit is built for or
        than this machine has memory for.
    DataError
        If ``steps`` names a step twice or one the trial does not have, or the trial's file
        (given as a path) is refused by [`read_trial`][dipfit.io.trial.read_trial].
    UsageError
        If ``trial`` is neither a Trial nor a path.
    """
    shown = None  # the bar this call shows, closed when it returns
    if isinstance(progress, str):
        if progress != "auto":
            raise UsageError(f"progress = {progress!r}: give a callback progress(done, total, message), "
                             "'auto' or False")
        progress = shown = watched("fit")
    elif progress is False:
        progress = None
    try:
        return _fit_trial(trial, steps=steps, saturation=saturation, strategy=strategy, mode=mode, shared=shared,
                          bounds=bounds, options=options, bos=bos, passive=passive, progress=progress)
    finally:
        if shown is not None:
            shown.close()


def _fit_trial(trial, *, steps, saturation: bool, strategy, mode: str, shared, bounds: Bounds | None,
               options: FitOptions | None, bos: str, passive, progress: Progress | None) -> GainTable:
    """[`fit`][dipfit.fitting.api.fit] with its progress callback resolved: the trial read and
    checked, fitted, and the table told whose trial it was (its ``subject`` and ``trial``)."""
    trial, passive = _read_and_check(trial, mode, passive)
    table = _fit_checked(trial, steps=steps, saturation=saturation, strategy=strategy, mode=mode, shared=shared,
                         bounds=bounds, options=options, bos=bos, passive=passive, progress=progress)
    facts = trial.summary()
    table.subject, table.trial, table.saturation = facts["subject"], facts, bool(saturation)
    return table


def _fit_checked(trial, *, steps, saturation: bool, strategy, mode: str, shared, bounds: Bounds | None,
                 options: FitOptions | None, bos: str, passive, progress: Progress | None) -> GainTable:
    """The fit of a trial read and checked, stage by stage."""
    run = _set_up(trial, steps, saturation=saturation, strategy=strategy, bos=bos, passive=passive, bounds=bounds,
                  options=options or FitOptions(), progress=progress)
    schedule = _takeover_schedule(run.loop, trial)
    whole, shared = _whole_or_per_step(run, trial, mode, shared)
    # Without a take-over schedule (no mode change to time step after step) and nothing shared, the
    # whole trial from the body's defaults first: where every step of it comes out clean, that is it.
    if whole and schedule is None and not shared:
        table = _whole_first(run.loop, run.steps, run.bounds, run.options, run.progress, run.started, run.notes)
        if table is not None:
            return table
    results, schedule = _per_step_chain(run, schedule, whole=whole, shared=shared)
    if run.options.further_starts:
        results = with_more_starts(run.loop, run.steps, results, schedule, run.bounds, run.options, run.p_ref,
                                   run.progress, run.notes)
    schedule = _timed_schedule(schedule, run.steps, results)
    if not whole:
        return _per_step_table(run, results, schedule)
    return _whole_trial_or_per_step(run, results, schedule, mode=mode, shared=shared)


@dataclass
class _TrialFit:
    """What the stages of one trial's fit share: the loop fitted, its steps, bounds and solver
    options, the progress callback, the reference parameters (the scale of the NLP's unknowns),
    when the fit began (the table's ``seconds``) and the notes gathered so far."""

    loop: ClosedLoop
    steps: list[Step]
    bounds: Bounds
    options: FitOptions
    progress: Progress | None
    p_ref: np.ndarray
    started: float
    notes: list[str] = field(default_factory=list)


def _read_and_check(trial, mode: str, passive):
    """(trial, passive): the options refused in one line before the trial is read, then the trial
    read and checked (a path) or taken as it is (a Trial)."""
    from pathlib import Path

    from dipfit.io.trial import Trial, read_trial

    if mode not in ("auto", "whole-trial", "per-step"):
        raise FitError(f"mode = {mode!r}: choose 'whole-trial', 'per-step' or 'auto'")
    if isinstance(passive, str):
        passive = passive_by_name(passive)  # an unknown name: one line, before the trial is read
    if isinstance(trial, (str, Path)):
        trial = read_trial(trial)  # a path: read and check it first
    elif not isinstance(trial, Trial):
        raise UsageError(f"fit needs a Trial (dp.read_trial(path)) or a trial's path, got a {type(trial).__name__}")
    return trial, passive


def _set_up(trial, steps, *, saturation: bool, strategy, bos: str, passive, bounds: Bounds | None,
            options: FitOptions, progress: Progress | None) -> _TrialFit:
    """The clock started, the loop fitted, the bounds (default the subject's physiological ones)
    and the steps asked for (at least one)."""
    started = time.perf_counter()
    body = trial.body
    loop = _fitting_loop(body, saturation=saturation, strategy=strategy, bos=bos, options=options, passive=passive)
    bounds = bounds or Bounds.physiological(body)
    p_ref = parameter_reference(loop)
    step_list = trial.fit_steps(steps)
    if not step_list:
        raise FitError(f"{trial.path}: no step to fit")
    return _TrialFit(loop, step_list, bounds, options, progress, p_ref, started)


def _takeover_schedule(loop: ClosedLoop, trial) -> ShareSchedule | None:
    """The take-over share over the whole record, its mode changes placed where the measured
    coordination changes (None without the take-over)."""
    if not _has_takeover(loop):
        return None
    takeover = loop.strategy.base
    return estimate_schedule(trial.time, trial.data[["ankle_rad", "hip_rad"]].to_numpy(),
                             trial.data.frequency_hz.to_numpy(), rise_time=takeover.rise_time,
                             decay_time=takeover.decay_time)


def _whole_or_per_step(run: _TrialFit, trial, mode: str, shared) -> tuple[bool, tuple]:
    """(whole, shared): whether the trial is fitted in one NLP (``"auto"``: a continuous record
    of more than one step; a record that is not continuous gets a note, or is refused for
    ``"whole-trial"``), within this machine's memory, and the parameters all steps share
    (default none for the linear passive joints, ``PASSIVE`` for a nonlinear model's whole trial)."""
    continuous = True
    try:
        Record.of_steps(run.steps)
    except FitError as exc:
        continuous = False
        if mode == "whole-trial":
            raise FitError(f"{trial.path}: {exc}") from None
        run.notes.append(str(exc))
    whole = mode == "whole-trial" or (mode == "auto" and continuous and len(run.steps) > 1)
    require_fit_memory(run.steps, str(trial.path), joint=whole, rate=trial.sampling_rate)
    if shared is None:
        shared = () if run.loop.passive.linear or not whole else PASSIVE
    if shared and not whole:
        raise FitError(f"shared parameters {list(shared)} need the whole-trial mode (a continuous record)")
    return whole, shared


def _per_step_chain(run: _TrialFit, schedule: ShareSchedule | None, *, whole: bool,
                    shared) -> tuple[list[FitResult], ShareSchedule | None]:
    """(results, schedule): per-step fits, each from its predecessor's estimate (or the defaults).

    Without a take-over schedule the steps share nothing but that start: the later part of the
    chain runs in a forked process beside the earlier one, from the defaults (measured on the
    43,600-sample twin). The parent first builds the whole trial's solver (fit_records finds it
    cached), so it fits fewer steps than the child."""
    loop, steps, bounds, options, progress = run.loop, run.steps, run.bounds, run.options, run.progress
    split = _chain_split(steps, head_start=BUILD_SHARE if whole else 0.0) if schedule is None else None
    with background(lambda: _step_chain(loop, steps[split:], None, bounds, options, None, split,
                                        len(steps))[0]) if split else contextlib.nullcontext() as job:
        if job is None:
            return _step_chain(loop, steps, schedule, bounds, options, progress, 0, len(steps))
        if whole:
            prebuilt = Problem(loop, [Record.of_steps(steps)], None, shared_index(loop, shared), bounds,
                               options, parameter_reference(loop))
            prebuilt.solver(options.damping[0], prebuilt.attempt_limits()[0])
        results, _ = _step_chain(loop, steps[:split], None, bounds, options, progress, 0, len(steps))
        later = job.result()
        for k, r in enumerate(later, start=split):
            _report_step(progress, k, len(steps), r)
    return results + later, schedule


def _per_step_table(run: _TrialFit, results: list[FitResult], schedule: ShareSchedule | None,
                    why: str | None = None) -> GainTable:
    """The per-step fits as the trial's table; ``why`` (a note, also reported) if whole-trial was due."""
    if why is not None:
        run.notes.append(why)
        if run.progress is not None:
            run.progress(len(run.steps), len(run.steps), why)
    aic, bic = trial_criteria(results)
    checked = profile_checked_all(run.loop, run.steps, results, [True] * len(results))
    return GainTable(checked, mode="per-step", schedule=schedule, aic=aic, bic=bic,
                     seconds=time.perf_counter() - run.started, bounds=run.bounds, notes=run.notes,
                     passive=run.loop.passive_name)


def _whole_trial_or_per_step(run: _TrialFit, results: list[FitResult], schedule: ShareSchedule | None, *,
                             mode: str, shared) -> GainTable:
    """The whole trial in one NLP, started from the per-step fits, as the trial's table; or the
    per-step fits' table with the reason they stand (the model rejected at a step, the whole trial
    not converged, or explaining fewer steps than the per-step fits)."""
    mismatched = [r.frequency for r in results if r.status == Status.REJECTED_MODEL_MISMATCH]
    if mismatched and mode == "auto":
        # The model misses the dynamics of these steps: one NLP over the whole record would carry
        # their misfit across the step boundaries into the steps it does explain (and, measured on
        # the reference subject without the saturation, take minutes to fail).
        return _per_step_table(run, results, schedule,
                               f"no whole-trial fit: the model is rejected at "
                               f"{', '.join(f'{f:.2f}' for f in mismatched)} Hz (Rejected_Model_Mismatch); "
                               "the per-step fits are reported")
    record, (whole_results, problem, solved) = _whole_trial(run, results, schedule, shared)
    if solved.status not in SUCCESS_STATUSES and not shared:
        # The whole trial did not converge: the per-step fits stand, and the table says so.
        return _per_step_table(run, results, schedule,
                               f"the whole-trial fit did not converge ({IPOPT_STATUS.get(solved.status, solved.status)}"
                               f", {solved.iterations} iterations): the per-step fits are reported")
    whole_ok, per_step_ok = sum(r.success for r in whole_results), sum(r.success for r in results)
    if whole_ok < per_step_ok and not shared:
        # One NLP over every sample can settle where some steps are explained worse than by their
        # own fits (a twin's 0.55 and 0.60 Hz steps rejected after a step between failed): the
        # table keeps the fits that explain more steps, and says so.
        rejected = [f"{r.frequency:.2f}" for r, p in zip(whole_results, results, strict=True)
                    if p.success and not r.success]
        return _per_step_table(run, results, schedule,
                               f"the whole-trial fit explains {whole_ok} steps, the per-step fits {per_step_ok} "
                               f"(it rejects {', '.join(rejected)} Hz): the per-step fits are reported")
    for r, per_step in zip(whole_results, results, strict=True):
        r.starts, r.starts_agreeing = per_step.starts, per_step.starts_agreeing
        r.extra["per_step"] = per_step
    return _whole_table(run.loop, record, whole_results, problem, schedule, run.bounds, run.notes, run.started)


def _whole_trial(run: _TrialFit, results: list[FitResult], schedule: ShareSchedule | None, shared):
    """(record, (results, problem, solved)): the whole trial in one NLP, each step started from its
    per-step fit (a failed step from the nearest fitted one, or the defaults), the nodes seeded by
    the per-step fits."""
    if run.progress is not None:
        run.progress(len(run.steps), len(run.steps), "whole-trial fit over every sample")
    p_ref = run.p_ref
    start = np.array([r.vector() if r.success else np.nan * p_ref for r in results])
    for k in range(len(start)):  # failed steps start from the nearest fitted one, or the defaults
        if not np.all(np.isfinite(start[k])):
            fitted = [j for j in range(len(start)) if results[j].success]
            start[k] = start[min(fitted, key=lambda j: abs(j - k))] if fitted else p_ref
    record = Record.of_steps(run.steps, schedule)
    seeds = np.hstack([_fitted_nodes(r, step) for r, step in zip(results, run.steps, strict=True)])
    return record, fit_records(run.loop, [record], schedule=schedule, shared=shared, bounds=run.bounds,
                               options=run.options, starts=[start], nodes=[seeds], progress=run.progress)


def _whole_table(loop: ClosedLoop, record: Record, results: list[FitResult], problem: Problem,
                 schedule: ShareSchedule | None, bounds: Bounds, notes: list, started: float) -> GainTable:
    """The whole trial's table: its AIC and BIC, its steps profile-checked (the first with its
    initial state free)."""
    rss = float(sum(np.sum((r.fitted - r.measured) ** 2) for r in results))
    n_obs = sum(r.measured.size for r in results)
    k_free = len(problem.shared) + len(problem.layout.own) * problem.n_steps + nlp.NX
    aic, bic = information_criteria(rss, n_obs, k_free)
    results = profile_checked_all(loop, record.steps, results, [k == 0 for k in range(len(results))])
    results = [agreement_checked(r) for r in results]
    return GainTable(results, mode="whole-trial", schedule=schedule, aic=aic, bic=bic,
                     seconds=time.perf_counter() - started, bounds=bounds, notes=notes, passive=loop.passive_name)


#: Iterations the whole trial's first solve, from the body's defaults, may take before the
#: per-step fits take over (the 43,600-sample twin's converges in 11; a model that misses the
#: data's dynamics took minutes to fail).
WHOLE_FIRST_ITERATIONS = 30


def _whole_first(loop: ClosedLoop, steps: list[Step], bounds: Bounds, options: FitOptions,
                 progress: Progress | None, started: float, notes: list) -> GainTable | None:
    """The whole trial solved from the body's defaults (nodes from the data, the first damping,
    at most WHOLE_FIRST_ITERATIONS or FitOptions.max_iter iterations), as the trial's table
    where every step is clean: fitted, no gain on a bound, agreeing with a neighbour (the rule
    that would give a per-step fit further starts, ``_needs_starts``). None otherwise, with a
    note of why: the per-step route follows.

    Measured on the 43,600-sample twin: 11 iterations to the optimum the per-step starts reach
    (the same cost), against per-step fits of all twelve steps and then 7 iterations."""
    if progress is not None:
        progress(0, len(steps), "whole-trial fit from the body's defaults over every sample")
    limit = min(options.max_iter, WHOLE_FIRST_ITERATIONS)
    first = replace_options(options, max_iter=limit, damping=options.damping[:1])
    record = Record.of_steps(steps)
    results, problem, solved = fit_records(loop, [record], bounds=bounds, options=first, progress=progress)
    unclean = [results[k].frequency for k in needing_starts(results)]
    if solved.status not in SUCCESS_STATUSES or unclean:
        why = (f"did not converge within {limit} iterations" if solved.status not in SUCCESS_STATUSES
               else f"left {', '.join(f'{f:.2f}' for f in unclean)} Hz failed, on a bound or apart from its neighbours")
        notes.append(f"the whole trial from the body's defaults {why}: the per-step fits start it instead")
        return None
    for k, r in enumerate(results):
        _report_step(progress, k, len(results), r)
    return _whole_table(loop, record, results, problem, None, bounds, notes, started)


#: The build of a whole trial's solver costs about what the per-step fits of this fraction of its
#: samples cost (the 43,600-sample twin: 1.6 s against 10.8 s for all twelve per-step fits).
BUILD_SHARE = 0.15


def _chain_split(steps: list[Step], head_start: float = 0.0) -> int | None:
    """Where a chain of independent per-step fits splits into two of about equal work (the fit's
    cost grows with the samples), the first part's process also doing work worth ``head_start``
    of all the samples first; None for fewer than four steps."""
    if len(steps) < 4:
        return None
    samples = np.cumsum([step.time.size for step in steps])
    return int(np.clip(np.argmin(np.abs(samples - samples[-1] * (1 - head_start) / 2)) + 1, 1, len(steps) - 1))


def _step_chain(loop: ClosedLoop, steps: list[Step], schedule: ShareSchedule | None, bounds: Bounds,
                options: FitOptions, progress: Progress | None, offset: int, total: int):
    """(per-step results, schedule): each step fitted on its own from its predecessor's estimate
    (the first from the defaults), the schedule's mode changes timed by the steps as they come;
    ``progress`` hears of step ``offset + k`` of ``total``."""
    results: list[FitResult] = []
    guess = loop.parameter_vector()  # the body's default gains and the passive model's own fields
    p_ref = parameter_reference(loop)
    for k, step in enumerate(steps):
        schedule = scanned_schedule(loop, step, schedule, guess, p_ref)  # a mode change here: its basin
        record = Record.of_step(step, schedule)
        step_results, _, _ = fit_records(loop, [record], schedule=schedule, bounds=bounds, options=options,
                                         starts=[guess[None, :]], timed_events=options.profile_events,
                                         progress=progress)
        schedule = _timed_schedule(schedule, steps[: k + 1], results + step_results)
        results.append(step_results[0])
        if results[-1].success:
            guess = results[-1].vector()
        _report_step(progress, offset + k, total, results[-1])
    return results, schedule


def _report_step(progress: Progress | None, k: int, total: int, r: FitResult) -> None:
    if progress is not None:
        state = "ok" if r.success else "FAILED: " + r.message
        progress(k + 1, total, f"step {r.frequency:.2f} Hz: {state} ({r.iterations} iterations, {r.seconds:.1f} s)")


def _timed_schedule(schedule: ShareSchedule | None, steps: list[Step], results: list[FitResult]):
    """The schedule with each mode change where the step that determines it best (the smallest
    standard error of its time, the change inside the step) put it. A step whose data barely see a
    change (it lies at the edge of its record) leaves it to its neighbour."""
    if schedule is None:
        return None
    for e in range(len(schedule.events)):
        candidates = []
        for step, result in zip(steps, results, strict=True):
            found = result.extra.get("schedule")
            if not result.success or found is None or result.extra.get("event_at_window_edge", {}).get(e, True):
                continue
            se = result.extra.get("event_se_s", {}).get(e, np.inf)
            if step.time[0] < found.events[e].time < step.time[-1] and np.isfinite(se):
                candidates.append((se, found.events[e].time))
        if candidates:
            schedule = schedule.with_time(e, min(candidates)[1])
    return schedule


def _fitted_nodes(result: FitResult, step: Step) -> np.ndarray:
    """Node seeds (4, n) of a step: its per-step fit's nodes, or the data's if it failed."""
    if result.success and result.extra.get("nodes") is not None:
        return result.extra["nodes"]
    return nlp.seed_nodes(Record.of_step(step))


def fit_step(step: Step, body=None, *, gains0: Gains | None = None, bounds: Bounds | None = None,
             saturation: bool = True, loop: ClosedLoop | None = None, options: FitOptions | None = None,
             schedule: ShareSchedule | None = None) -> FitResult:
    """Fit one step on its own (the per-step building block; [`fit`][dipfit.fitting.api.fit] is
    the entry point).

    ``loop`` (a ``memory="input"`` loop, or any loop: one is derived) wins over ``body`` and
    ``saturation``. Without a ``schedule`` the take-over share of a step is estimated from its
    own angles; a mode change inside the step starts where runs of the step's model from the
    starting gains fit its angles best, on a grid over its window.

    Parameters
    ----------
    step : Step
        The step.
    body : Body, optional
        The subject's body (needed without ``loop``); the loop built from it uses the take-over
        strategy and the functional base of support.
    gains0 : Gains, optional
        Starting gains; default the body's default gains.
    bounds : Bounds, optional
        Default [`Bounds.physiological`][dipfit.fitting.problem.Bounds.physiological] of the body.
    saturation : bool
        Fit the loop with the ankle saturation (default) or without.
    loop : ClosedLoop, optional
        The loop to fit.
    options : FitOptions, optional
        Solver settings and the tests' thresholds (default ``FitOptions()``).
    schedule : ShareSchedule, optional
        The take-over share.

    Returns
    -------
    FitResult
        The step's fit (from one start: the further starts are [`fit`][dipfit.fitting.api.fit]'s),
        after the profile check of its ``ok`` parameters
        ([`profile_check`][dipfit.fitting.statistics.profile_check]).

    Raises
    ------
    FitError
        If neither ``body`` nor ``loop`` is given (or the fit refuses the step).
    """
    options = options or FitOptions()
    if loop is None:
        if body is None:
            raise FitError("fitting needs a body or a closed loop")
        loop = _fitting_loop(body, saturation=saturation, strategy="takeover", bos="functional", options=options)
    elif loop.memory != "input":
        loop = loop.variant(memory="input", sharpness=loop.sharpness if loop.sharpness or not loop.saturation
                            else options.sharpness)
    if schedule is None and _has_takeover(loop):
        takeover = loop.strategy.base
        schedule = estimate_schedule(step.time, step.q, np.full(step.n, step.frequency),
                                     rise_time=takeover.rise_time, decay_time=takeover.decay_time)
    starts = None if gains0 is None else [gains0.to_vector()[None, :]]
    start = loop.parameter_vector() if starts is None else full_start(loop, starts[0], 1)[0]
    schedule = scanned_schedule(loop, step, schedule, start, parameter_reference(loop))
    results, _, _ = fit_records(loop, [Record.of_step(step, schedule)], schedule=schedule, bounds=bounds,
                                options=options, starts=starts, timed_events=options.profile_events)
    return profile_checked(loop, step, results[0], x0_free=True)


def replace_options(options: FitOptions, **changes) -> FitOptions:
    """``options`` with some fields changed."""
    return replace(options, **changes)
