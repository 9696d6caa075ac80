"""What a solve is worth: a step's standard errors (free parameters only), its flags, the
residuals' whiteness, its information criteria and its verdict (the ``Rejected_*`` statuses);
the profile check of the reported steps; the agreement of a whole-trial step with its per-step
fit and of the starts with each other.

[`dipfit.fitting.statistics`][dipfit.fitting.statistics] holds the formulas; this module applies
them to a solve of [`dipfit.fitting.solve`][dipfit.fitting.solve].
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import casadi as ca
import numpy as np

from dipfit._compile import evaluate
from dipfit.controller import ClosedLoop, Gains
from dipfit.fitting import nlp
from dipfit.fitting.results import IPOPT_STATUS, SUCCESS_STATUSES, FitResult, Flag, Status
from dipfit.fitting.solve import Problem, Solved, parameter_reference
from dipfit.fitting.statistics import (
    MAX_RELATIVE_SE,
    bound_coupling,
    correlation_of,
    covariance,
    effective_noise_variance,
    information_criteria,
    ljung_box,
    lowband_excess,
    profile_check,
)
from dipfit.integrate import STIFFNESS_STRIDE_S, stiff_mode
from dipfit.parallel import fork_map
from dipfit.records import Record, Step

__all__ = ["unknowns_jacobian"]


#: Residual RMS [deg] below which a step's data count as noiseless: no motion capture resolves
#: joint angles this finely (0.1 mm of marker noise over a 0.5 m segment is 0.01 deg), so the
#: residual is the discretisation's, not a recording's noise, and its whiteness says nothing.
NOISELESS_SD_DEG = 0.005


def assess_solution(problem: Problem, solved: Solved, seconds: float, starts: int, agreeing: int) -> list[FitResult]:
    """FitResults of a solve: standard errors, flags, whiteness and information criteria per step."""
    lay, p_ref, options = problem.layout, problem.p_ref, problem.options
    names, npar = problem.loop.parameter_names, len(p_ref)
    s_all = problem.params_of(solved.w)
    converged = solved.status in SUCCESS_STATUSES
    finite = bool(np.all(np.isfinite(solved.w)))
    # Unknowns: each record's x0 (4), then the parameter and event entries of w.
    n_x0 = nlp.NX * len(problem.records)
    n_w = lay.n_unknown_params
    n_unknowns = n_x0 + n_w
    at_bound = np.zeros(n_unknowns, bool)
    span = problem.ubw[:n_w] - problem.lbw[:n_w]
    near = np.minimum(solved.w[:n_w] - problem.lbw[:n_w], problem.ubw[:n_w] - solved.w[:n_w])
    at_bound[n_x0:] = near <= 1e-5 * np.maximum(span, 1e-12)
    schedule = problem.schedule_of(solved.w) if finite else problem.schedule
    if schedule is not None:
        problem.set_schedule(schedule)
    jacobian, residuals, node_list = unknowns_jacobian(problem, solved.w, finite=finite)
    fits = list(zip(problem.records, node_list, strict=True))
    residual = np.concatenate(residuals)
    # Each angle's own noise level, coloured by the recording's low-pass: its effective variance.
    weights, colouring = [], []
    for r, (record, _) in zip(residuals, fits, strict=True):
        per_sample = np.empty(r.size)
        for j in range(2):
            per_sample[j::2], factor = effective_noise_variance(r[j::2], dt=record.dt) if finite else (np.nan, 1.0)
            colouring.append(factor)
        weights.append(per_sample)
    noise_variance = np.concatenate(weights)
    with np.errstate(over="ignore", invalid="ignore"):  # sensitivities an unstable step blew up: rejected below
        cov, sigma2, undetermined = (covariance(jacobian, residual, ~at_bound, noise_variance=noise_variance)
                                     if finite else (np.full((n_unknowns, n_unknowns), np.nan), np.nan,
                                                     np.zeros(n_unknowns, bool)))
    # A parameter whose standard error grows more than BOUND_COUPLING-fold once the parameters on
    # bounds are freed is held by a bound, not by the data: it is not identifiable either.
    # A bound's strongly correlated partners get the released problem's standard error.
    coupled, released_se = (bound_coupling(jacobian, residual, at_bound, cov, noise_variance=noise_variance)
                            if finite else (np.zeros(n_unknowns, bool), np.full(n_unknowns, np.nan)))
    event_se = {problem.event_index[c]: float(np.sqrt(cov[n_x0 + lay.events[c], n_x0 + lay.events[c]]))
                for c in range(len(problem.events))}
    event_edge = {problem.event_index[c]: bool(at_bound[n_x0 + lay.events[c]]) for c in range(len(problem.events))}
    results = []
    for b, (record, nodes) in enumerate(fits):
        for kk, step in enumerate(record.steps):
            k = problem.step_offsets[b] + kk
            index = n_x0 + lay.params[k]
            sel = record.step_samples(kk)
            fitted, measured = nodes[0:2, sel].T, record.q[sel]
            error = fitted - measured
            rss = float(np.sum(error**2))
            rmse = np.sqrt(np.mean(error**2, axis=0))
            explained = 1 - rss / np.sum((measured - measured.mean(axis=0)) ** 2) if finite else -np.inf
            span = int(round(0.5 / (step.frequency * record.dt)))  # half a period of the target
            whiteness = (min(ljung_box(error[:, j], dt=record.dt, span=span)[0] for j in range(2))
                         if finite else np.nan)
            excess = max(lowband_excess(error[:, j], dt=record.dt) for j in range(2)) if finite else np.nan
            cov_p = cov[np.ix_(index, index)]
            with np.errstate(all="ignore"):
                se = np.sqrt(np.diag(cov_p))
            released = ~np.isnan(released_se[index])
            se = np.where(released, np.fmax(se, released_se[index]), se)
            estimate = s_all[k] * p_ref
            flags = {}
            for j, name in enumerate(names):
                if at_bound[index[j]]:
                    flags[name] = Flag.AT_BOUND
                elif (undetermined[index[j]] or coupled[index[j]] or not np.isfinite(se[j])
                      or se[j] > MAX_RELATIVE_SE * abs(estimate[j])):
                    flags[name] = Flag.NOT_IDENTIFIABLE
                else:
                    flags[name] = Flag.OK
            n_free = int(np.sum(~at_bound[np.unique(index)])) + nlp.NX  # own parameters and x0
            aic, bic = information_criteria(rss, error.size, n_free)
            status, message = solved.status, IPOPT_STATUS.get(solved.status, solved.status)
            success = converged and finite
            noiseless = bool(np.max(rmse) < np.radians(NOISELESS_SD_DEG)) if finite else False
            # The real cause first: a model that misses the data (poor fit, residuals not white)
            # before the step size its fitted gains would need.
            if success and explained < options.min_explained:
                success, status = False, Status.REJECTED_POOR_FIT
                message = (f"rejected: the fitted model explains {100 * max(explained, 0):.0f} % of the angles' "
                           f"variance (at least {100 * options.min_explained:.0f} % needed)")
            elif success and not noiseless and not excess <= options.max_lowband_excess:
                success, status = False, Status.REJECTED_MODEL_MISMATCH
                message = (f"rejected: the residuals are not white: {excess:.1f} times the noise's power at the "
                           f"target's time scale (at most {options.max_lowband_excess:g}; Ljung-Box p = "
                           f"{whiteness:.2g}): the model misses part of the dynamics (the saturation or the strategy?)")
            unstable = _unstable_discretisation(problem, b, nodes, sel, estimate) if success else None
            if unstable is not None:
                # The fit's model is one RK4 step a sample: where it amplifies a decaying mode of
                # the fitted loop, the gains describe the step's artefact, not the body.
                success, status = False, Status.REJECTED_UNSTABLE_STEP
                message = (f"rejected: {unstable}; resample the trial to at least "
                           f"{np.ceil(1.2 / unstable.largest_step / 10) * 10:.0f} Hz (Trial.resampled)")
            elif success and noiseless:
                message = (f"{message}; noiseless data: no whiteness test (the fit's error is "
                           f"{np.degrees(np.max(rmse)):.2g} deg)")
            share = record.stage_inputs(problem.schedule)[:, 4] if problem.schedule is not None else None
            results.append(FitResult(
                frequency=step.frequency, direction=step.direction, visit=step.visit,
                success=success, status=status, message=message,
                gains=Gains.from_vector(estimate[:8]) if success else None,
                se=se if success else np.full(npar, np.nan),
                correlation=correlation_of(cov_p) if success else np.full((npar, npar), np.nan),
                flags=flags if success else dict.fromkeys(names, Flag.FAILED),
                rmse_deg=tuple(np.degrees(rmse)), cost=0.5 * rss / nlp.SIGMA_REF**2, iterations=solved.iterations,
                seconds=seconds, time=step.time, measured=measured, fitted=fitted,
                noise_sd=float(np.sqrt(sigma2)) if finite else np.nan, starts=starts, starts_agreeing=agreeing,
                aic=aic, bic=bic, whiteness_p=whiteness, lowband_excess=excess,
                share=None if share is None else np.append(share, share[-1])[sel],
                extra={"explained_variance": float(explained), "noise_colouring": max(colouring),
                       "x0": nodes[:, sel[0]], "nodes": nodes[:, sel],
                       "shared": [names[j] for j in problem.shared],
                       "estimate_if_failed": None if success else estimate,
                       "schedule": schedule, "event_se_s": event_se, "event_at_window_edge": event_edge,
                       "se_bound_released": [names[j] for j in range(npar) if released[j]]},
                names=names, passive=dict(zip(names[8:], estimate[8:].tolist(), strict=True)) if success else {},
                shared=tuple(names[j] for j in problem.shared), event_se_s=event_se,
            ))
    return results


def unknowns_jacobian(problem: Problem, w: np.ndarray, *, finite: bool = True
                      ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """(Jacobian, residuals per record, nodes per record) of a problem's fitted angles at ``w``.

    The Jacobian (n_obs, n_unknowns) holds d(fitted angles)/d(unknowns), the rows every
    record's samples (ankle, then hip angle, sample by sample), the columns each record's initial
    state (4), then the parameter entries of ``w`` in SI units (a shared entry sums over its
    steps) and each timed event's time [s]: the single-shooting sensitivity along the nodes of
    ``w`` ([`nlp.sensitivity`][dipfit.fitting.nlp.sensitivity]). The fit's covariance and
    [`dipfit.design`][dipfit.design]'s predicted one both start from it. The problem's schedule
    is what the event entries move (``problem.set_schedule`` first where ``w`` moved them).

    Parameters
    ----------
    problem : Problem
        The NLP as set up.
    w : numpy.ndarray (problem.layout.size,)
        A point of its decision vector (a solution, or the truth and its states).
    finite : bool
        False for a ``w`` that is not finite: the Jacobian is then left zero.

    Returns
    -------
    jacobian : numpy.ndarray (n_obs, n_unknowns)
        The sensitivity of the angles [rad] to the unknowns.
    residuals : list of numpy.ndarray (2 n,)
        Per record, the nodes' angles minus the measured ones [rad].
    nodes : list of numpy.ndarray (4, n)
        Per record, the node states of ``w``.
    """
    lay, p_ref = problem.layout, problem.p_ref
    npar = len(p_ref)
    s_all = problem.params_of(w)
    n_x0 = nlp.NX * len(problem.records)
    n_unknowns = n_x0 + lay.n_unknown_params
    jac_rows, residuals, node_list = [], [], []
    for b, record in enumerate(problem.records):
        nodes = problem.nodes_of(w, b)
        steps = range(problem.step_offsets[b], problem.step_offsets[b] + len(record.steps))
        s_record = s_all[list(steps)]
        jac = np.zeros((2 * record.n, n_unknowns))
        if finite:
            mine = [e for e, spec in enumerate(problem.events) if spec.record == b]
            local = nlp.sensitivity(problem.loop, record, problem.inputs[b], nodes, s_record, tuple(p_ref),
                                    events=tuple(problem.events[e] for e in mine),
                                    u=tuple(w[lay.events[e]] for e in mine))
            jac[:, nlp.NX * b : nlp.NX * (b + 1)] = local[:, : nlp.NX]
            # d/dp = d/ds / p_ref; shared entries sum over the steps.
            targets = n_x0 + lay.params[list(steps)].ravel()
            sources = nlp.NX + np.arange(npar * len(record.steps))
            if np.unique(targets).size == targets.size:  # nothing shared: one gather of the columns
                jac[:, targets] = local[:, sources] / np.tile(p_ref, len(record.steps))
            else:
                for kk, k in enumerate(steps):
                    for j in range(npar):
                        jac[:, n_x0 + lay.params[k, j]] += local[:, nlp.NX + npar * kk + j] / p_ref[j]
            for c, e in enumerate(mine):  # d/dt_e = d/du / window length
                column = nlp.NX + npar * len(record.steps) + c
                jac[:, n_x0 + lay.events[e]] = local[:, column] / problem.events[e].length
        jac_rows.append(jac)
        residuals.append((nodes[0:2].T - record.q).ravel())
        node_list.append(nodes)
    return (jac_rows[0] if len(jac_rows) == 1 else np.vstack(jac_rows)), residuals, node_list


def _unstable_discretisation(problem: Problem, b: int, nodes: np.ndarray, sel: np.ndarray, estimate: np.ndarray):
    """[`stiff_mode`][dipfit.integrate.stiff_mode] of the fitted loop along a step's fitted nodes
    (every STIFFNESS_STRIDE_S), with the NLP's step: one RK4 step of the record's interval."""
    record, loop = problem.records[b], problem.loop
    stride = max(1, round(STIFFNESS_STRIDE_S / record.dt))
    every = sel[sel < record.n - 1][::stride]
    inputs = problem.inputs[b][every, : loop.n_inputs].T  # the inputs at each interval's start
    return stiff_mode(loop, nodes[:, every], inputs, estimate, record.dt, record.time[every])


#: Sampling intervals per call of the profile check's batched runs: one compiled map of this
#: length serves every step (about 1 us per sample and run; a map over a whole step takes 0.4 s
#: to build, and the threaded map runs 7 times slower, measured on 32 runs of 3,333 samples).
PROBE_CHUNK = 100


@lru_cache(maxsize=16)
def _probe_map(loop: ClosedLoop, dt: float, p_ref: tuple[float, ...], runs: int) -> ca.Function:
    """PROBE_CHUNK intervals of ``runs`` single-shooting runs side by side: (x (4, runs), stage
    inputs (3 n_inputs, PROBE_CHUNK), s (n_params, runs)) -> states (4, PROBE_CHUNK runs), time-major."""
    phi, _ = nlp.blocks(loop, dt, p_ref)
    x = ca.MX.sym("x", loop.n_states, runs)
    r = ca.MX.sym("r", phi.size1_in(1))
    s = ca.MX.sym("s", phi.size1_in(2), runs)
    one = ca.Function("probe_step", [x, r, s], [phi.map(runs, "serial")(x, ca.repmat(r, 1, runs), s)])
    return one.mapaccum(PROBE_CHUNK)


def probe_angles(loop: ClosedLoop, record: Record, inputs: np.ndarray, x0: np.ndarray, s: np.ndarray,
                  p_ref: tuple[float, ...]) -> np.ndarray:
    """Angles (N, 2, M) of M single-shooting runs over a one-step record, from the states x0
    (4, M) with the scaled parameters s (n_params, M) (the fit's discretisation, as nlp.rollout)."""
    runs, n = x0.shape[1], record.n
    step = _probe_map(loop, record.dt, p_ref, runs)
    chunks = -(-(n - 1) // PROBE_CHUNK)
    padded = np.vstack([inputs, np.repeat(inputs[-1:], chunks * PROBE_CHUNK - (n - 1), axis=0)])
    angles = np.empty((n, 2, runs))
    angles[0] = x0[0:2]
    x = np.asarray(x0, float)
    for c in range(chunks):
        states = evaluate(step, x, padded[c * PROBE_CHUNK : (c + 1) * PROBE_CHUNK].T, s)[0]
        states = states.reshape(loop.n_states, PROBE_CHUNK, runs)
        first, last = 1 + c * PROBE_CHUNK, min(1 + (c + 1) * PROBE_CHUNK, n)
        angles[first:last] = states[0:2, : last - first].transpose(1, 0, 2)
        x = states[:, -1]
    return angles


def profile_checked(loop: ClosedLoop, step: Step, result: FitResult, *, x0_free: bool) -> FitResult:
    """``result`` after the profile check (statistics.profile_check) on the step's own samples.

    The profile lines run through the step's own free parameters (and its initial state when
    ``x0_free``: a step fitted on its own, or the first of a whole trial); the neighbours of a
    whole-trial step, the shared parameters and the event times stay at the estimate. The
    ``ok`` parameters are probed: their standard errors are widened by the check's factor, and
    those whose cost is far from quadratic, or whose widened standard error exceeds
    MAX_RELATIVE_SE, become "not_identifiable". ``extra`` gets ``profile_widening`` (n_params,),
    ``profile_ratio`` (n_params, 4) (NaN for parameters not probed) and ``quadratic_se``
    (n_params,), the standard errors before the check."""
    outcome = _profile_outcome(loop, step, result, x0_free=x0_free)
    return result if outcome is None else replace(result, **outcome)


def profile_checked_all(loop: ClosedLoop, steps: list[Step], results: list[FitResult],
                         x0_free: list[bool]) -> list[FitResult]:
    """``profile_checked`` of every step, shared by this
    process and forked ones (one a core, ``dipfit.parallel``), balanced by the
    steps' samples: the steps' checks are independent."""
    outcomes = fork_map(lambda job: _profile_outcome(loop, *job),
                        [(step, r, free) for step, r, free in zip(steps, results, x0_free, strict=True)],
                        weights=[step.time.size if r.success else 0 for step, r in zip(steps, results, strict=True)])
    return [r if outcome is None else replace(r, **outcome) for r, outcome in zip(results, outcomes, strict=True)]


def _profile_outcome(loop: ClosedLoop, step: Step, result: FitResult, x0_free: bool) -> dict | None:
    """What the profile check changes in ``result`` (``se``, ``flags``, ``extra``), or None for a
    step it does not check (failed, without its nodes, or checked already)."""
    if not result.success or result.extra.get("nodes") is None or "profile_widening" in result.extra:
        return None
    p_ref = parameter_reference(loop)
    names = loop.parameter_names
    schedule = result.extra.get("schedule")
    record = Record.of_step(step, schedule)
    inputs = record.stage_inputs(schedule)
    nodes = result.extra["nodes"]
    s = result.vector() / p_ref
    shared = set(result.shared)
    own = [j for j, name in enumerate(names)
           if result.flags[name] != Flag.AT_BOUND and name not in shared and np.isfinite(result.se[j])]
    n_x0 = nlp.NX if x0_free else 0
    jac = nlp.sensitivity(loop, record, inputs, nodes, s[None, :], tuple(p_ref))
    columns = list(range(n_x0)) + [nlp.NX + j for j in own]
    se = np.concatenate([np.full(n_x0, np.nan), result.se[own] / p_ref[own]])
    probed = np.array([False] * n_x0 + [result.flags[names[j]] == Flag.OK for j in own])

    def residual_of(delta: np.ndarray) -> np.ndarray:
        runs = delta.shape[1]
        x0 = np.repeat(nodes[:, :1], runs, axis=1) + (delta[:n_x0] if x0_free else 0.0)
        scaled = np.repeat(s[:, None], runs, axis=1)
        scaled[own] += delta[n_x0:]
        angles = probe_angles(loop, record, inputs, x0, scaled, tuple(p_ref))
        return (angles - record.q[:, :, None]).reshape(2 * record.n, runs)

    at_estimate = residual_of(np.zeros((len(columns), 1)))[:, 0]  # the runs' own discretisation
    widening, nonlinear, ratio = profile_check(residual_of, jac[:, columns], at_estimate, se, probed)
    estimate = result.vector()
    se_out, flags = result.se.copy(), dict(result.flags)
    widening_out, ratio_out = np.ones(len(names)), np.full((len(names), ratio.shape[1]), np.nan)
    for a, j in enumerate(own):
        c = n_x0 + a
        widening_out[j], ratio_out[j] = widening[c], ratio[c]
        if probed[c]:
            se_out[j] *= widening[c]
            if nonlinear[c] or not se_out[j] <= MAX_RELATIVE_SE * abs(estimate[j]):
                flags[names[j]] = Flag.NOT_IDENTIFIABLE
    return {"se": se_out, "flags": flags,
            "extra": {**result.extra, "profile_widening": widening_out, "profile_ratio": ratio_out,
                      "quadratic_se": result.se.copy()}}


def count_agreeing(best: np.ndarray, candidates: list[np.ndarray], se_scaled: np.ndarray) -> int:
    """How many candidate solutions lie within one standard error (or 1 %) of the best one."""
    tolerance = np.where(np.isfinite(se_scaled), np.maximum(se_scaled, 0.01 * np.abs(best)), 0.01 * np.abs(best))
    return int(sum(np.all(np.abs(c - best) <= tolerance) for c in candidates))


#: A whole-trial estimate and the per-step one of the same step come from nearly the same samples:
#: further apart than this many of the larger standard error, they are two solutions of the
#: step's data, and no standard error tells which is the body's.
AGREEMENT_SE = 2.0


def agreement_checked(result: FitResult) -> FitResult:
    """``result`` (a whole-trial step) with the parameters ok in both it and its per-step fit
    (``extra["per_step"]``) but further apart than AGREEMENT_SE standard errors flagged
    ``not_identifiable``, named in ``extra["per_step_disagrees"]`` and in the message.

    A parameter shared by all steps is not compared: its estimate is every step's, which one
    step's data alone do not determine (as the profile check leaves it), and a shared estimate
    must carry one flag, not one per step (flagged at one step and ok at another in 13 of 60
    twins of a two-step protocol, by the per-step fit that happened to scatter)."""
    per_step = result.extra.get("per_step")
    if not result.success or per_step is None or not per_step.success:
        return result
    ours, theirs = result.vector(), per_step.vector()
    with np.errstate(invalid="ignore"):
        z = np.abs(ours - theirs) / np.fmax(result.se, per_step.se)
    apart = [name for j, name in enumerate(result.names)
             if result.flags[name] == Flag.OK and per_step.flags.get(name) == Flag.OK and not z[j] <= AGREEMENT_SE
             and name not in result.shared]
    if not apart:
        return replace(result, extra={**result.extra, "per_step_disagrees": []})
    flags = {**result.flags, **dict.fromkeys(apart, Flag.NOT_IDENTIFIABLE)}
    said = ", ".join(f"{name} {ours[result.names.index(name)]:.4g} against {theirs[result.names.index(name)]:.4g}"
                     for name in apart)
    return replace(result, flags=flags, message=f"{result.message}; the per-step fit of this step found another "
                   f"solution ({said}): not identifiable",
                   extra={**result.extra, "per_step_disagrees": apart})


def trial_criteria(results: list[FitResult]) -> tuple[float, float]:
    ok = [r for r in results if np.isfinite(r.aic)]
    if not ok:
        return float("nan"), float("nan")
    rss = sum(float(np.sum((r.fitted - r.measured) ** 2)) for r in ok)
    n_obs = sum(r.measured.size for r in ok)
    k = sum(r.se.size + nlp.NX for r in ok)
    return information_criteria(rss, n_obs, k)
