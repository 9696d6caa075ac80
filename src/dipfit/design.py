"""Plan an experiment before anyone is recorded: the standard errors a protocol will give, and the
protocol that makes them smallest.

A fit's covariance comes from the sensitivity of the fitted angles to the unknowns (the initial
state, the gains of each step, the take-over event times:
[`unknowns_jacobian`][dipfit.fitting.assess.unknowns_jacobian]) and the noise. Here the same
sensitivity is evaluated on the subject's noise-free twin: the protocol is simulated with the
subject's gains, cut into the steps the fit would cut, set up as the fit's own NLP (the same
loop, schedule, layout and timed events), and its Jacobian evaluated at the truth. With the
noise's covariance ``Sigma`` the fit's least-squares estimate has the covariance

    C = (J^T J)^-1 J^T Sigma J (J^T J)^-1

([`covariance`][dipfit.fitting.statistics.covariance], the fit's formula): ``Sigma = sigma^2 I``
for white noise, ``sigma^2 F F^T`` for white noise passed through the motion capture's zero-phase
low-pass ``F`` (the Jacobian is passed through the same filter: ``J^T Sigma J = sigma^2 (F J)^T
(F J)``, exact away from the record's ends where the filter's impulse response is symmetric).

- [`predict`][dipfit.design.predict]: the predicted standard errors of a protocol, per step of
  the whole-trial fit (shared parameters and the take-over event times included) or of per-step
  fits, with the fit's flags: a parameter on a direction the data do not determine (the eigenvalue
  test of [`covariance`][dipfit.fitting.statistics.covariance], ``RANK_TOLERANCE`` and
  ``NULL_LOADING``) is ``not_identifiable`` with an infinite standard error, as is one whose
  predicted standard error exceeds ``MAX_RELATIVE_SE`` of its value. Where the prediction may
  not hold the note says so: a truth within ``NEAR_BOUND_SE`` standard errors of a bound (the fit
  will often end on it), a step whose ankle saturates (the cost bends there, and the profile
  check may widen the fitted standard error). Each take-over mode change sits at the twin's own
  take-over (the fit's estimates scatter around it); with ``at="fit"`` the twin's fit starts it
  where the fit would, at the time where runs of the model fit the angles best.
- [`optimal_design`][dipfit.design.optimal_design]: an exchange algorithm over candidate steps
  (frequency, periods, one amplitude within a comfortable range) under a time budget and the
  subject's safety (the simulated centre of pressure stays ``margin`` inside the base of
  support), minimising the A-, D- or a targeted criterion of the gains pooled over the steps,
  optionally averaged over a prior of bodies and gains; then the order of the steps (``ORDERS``),
  each order predicted as one sequence, its hysteresis and frequency jumps included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._names import GAIN_NAMES
from dipfit.controller import ClosedLoop, Gains, GivenShare, Takeover
from dipfit.errors import DesignError, DipfitError
from dipfit.fitting.assess import unknowns_jacobian
from dipfit.fitting.problem import Bounds, estimate_schedule
from dipfit.fitting.results import SUCCESS_STATUSES, FitOptions
from dipfit.fitting.solve import Problem, parameter_reference, shared_index
from dipfit.fitting.statistics import MAX_RELATIVE_SE, covariance
from dipfit.io.trial import Trial
from dipfit.protocols import PAPER_FREQUENCIES, Protocol, stepped
from dipfit.records import Record
from dipfit.simulation import SAMPLE_RATE, simulate

__all__ = [
    "CRITERIA",
    "DEFAULT_AMPLITUDES",
    "DEFAULT_MARGIN",
    "DESIGN_FILES",
    "MIN_PERIODS",
    "NEAR_BOUND_SE",
    "ORDERS",
    "TRUNCATED_SHARE",
    "Design",
    "Noise",
    "Prediction",
    "criterion",
    "optimal_design",
    "predict",
    "prior_members",
    "write_design",
]

#: The files ``dipfit design`` writes ([`write_design`][dipfit.design.write_design]).
DESIGN_FILES = ("design.csv", "target.csv", "predicted_se.csv", "predicted_steps.csv", "candidates.csv",
                "orders.csv", "summary.json")

#: A truth within this many predicted standard errors of a bound: the fit will often end on the
#: bound there (``at_bound``), and the spread of its estimates is narrower than predicted.
NEAR_BOUND_SE = 2.0
#: Share of the fits expected to flag a parameter not_identifiable (its estimate small against its
#: standard error) above which the prediction notes that the ok estimates are a truncated sample.
TRUNCATED_SHARE = 0.05
#: Target amplitudes the design may choose [m]: within the comfortable range of a standing
#: subject's head excursions (the paper's 0.10 m in the middle).
DEFAULT_AMPLITUDES = (0.06, 0.08, 0.10, 0.12)
#: Distance [m] the simulated centre of pressure must keep from the edges of the base of support
#: for a candidate step to be safe.
DEFAULT_MARGIN = 0.005
#: The design criteria: A (the sum of the relative variances), D (the log-determinant of the
#: relative covariance), targeted (A over the named parameters only).
CRITERIA = ("A", "D", "targeted")
#: Fewest periods of a designed step: a step of two periods spans one sample less than two
#: periods between its first and last sample, which the fit refuses (records.Step).
MIN_PERIODS = 3
#: How a design's steps may be run: in increasing or decreasing frequency, up every other step
#: and back down through the others (``up-down``), or from the top down every other step and back
#: up (``down-up``); ``best`` predicts each of them as a whole and runs the best safe one. The
#: order matters: within the bistable band a step reached from above runs anti-phase, from below
#: in-phase (the hysteresis), and a jump of frequency is a transient the CoP must survive.
ORDERS = ("best", "increasing", "decreasing", "up-down", "down-up")
#: Times a design is chosen again without the step where, in every order, the sequence took the
#: CoP past the margin, before the design is returned unsafe (``Design.sequence_safe``).
MAX_REPAIRS = 4
#: A twin's take-over share further than this from the schedule the fit reads from its angles,
#: for longer than ``MISSED_SECONDS``: the fit's model does not reproduce the twin there, will
#: reject the steps as a mismatch and on the whole trial may not converge. Descending orders
#: return partly to the ankle strategy in ways the schedule follows only roughly: random body 1's
#: 0.40-0.25 Hz descent decayed its share to 0.38 unseen (apart by more than 0.3 for 12.8 s: 0 of
#: 2 whole-trial fits converged); random body 2's, seen as a decay but apart by more than 0.1 for
#: 17.6 s, had its 0.40 and 0.30 Hz steps' own fits rejected as a mismatch (residuals 7.6 and 97
#: times the noise's power) and 2 of 12 whole-trial fits fail; the paper's subject's down-up
#: order, apart by more than 0.1 for 18 s, 1 of 11. The paper's protocol and increasing designs:
#: 0 s (every fit converged).
SCHEDULE_MISMATCH = 0.1
MISSED_SECONDS = 2.0
#: Draws of the prior's bodies and gains before it is given up (``prior_members``): an implausible body or
#: gains that cannot hold it upright are drawn again.
MAX_PRIOR_DRAWS = 1000
#: Longest RK4 step of the twin's simulation [s] (the default step at 100 Hz).
MAX_STEP = 1 / 300
#: Cut-off periods of zero padding either side of a record when its Jacobian is low-passed
#: (Noise.noisy_jacobian): the 4th-order Butterworth's response has decayed to 1e-7 by then.
FILTER_TAIL = 10.0
#: Ankle torque this far [N m] below its nominal (unsaturated) value counts as saturated.
SATURATED_NM = 1e-3


@dataclass(frozen=True)
class Noise:
    """The measurement noise of the joint angles: white, of ``sd_deg`` per angle, optionally
    low-passed (zero-phase Butterworth of ``order``, doubled by the forward-backward pass, at
    ``lowpass_hz``: [`butterworth`][dipfit.metrics.butterworth], as motion capture filters).

    Raises
    ------
    DesignError
        If ``sd_deg`` is not positive or the cut-off not positive.
    """

    sd_deg: float = 0.1
    """Standard deviation [deg] of the white noise on each angle, before any low-pass."""
    lowpass_hz: float | None = None
    """Cut-off of the low-pass [Hz], or None for white noise."""
    order: int = 4

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sd_deg) and self.sd_deg > 0):
            raise DesignError(f"noise sd = {self.sd_deg} deg: must be positive, in degrees")
        if self.lowpass_hz is not None and not (np.isfinite(self.lowpass_hz) and self.lowpass_hz > 0):
            raise DesignError(f"noise low-pass = {self.lowpass_hz} Hz: must be positive, in Hz")

    def noisy_jacobian(self, jacobian: np.ndarray, rate: float, sizes: tuple[int, ...]) -> np.ndarray:
        """``G`` with ``G^T G = J^T Sigma J``: the Jacobian times sigma, passed through the filter.

        The low-passed noise is taken as stationary (the recording is filtered as a whole, longer
        than the protocol): ``Sigma = sigma^2 H H^T`` with ``H`` the zero-phase filter's (symmetric)
        convolution, so ``G = sigma H^T J`` is the Jacobian, zero-padded by ``FILTER_TAIL``
        cut-off periods at either end, filtered forward and backward from rest (the filter
        [`butterworth`][dipfit.metrics.butterworth] applies), every padded row kept.

        Parameters
        ----------
        jacobian : numpy.ndarray (n_obs, n_unknowns)
            Rows sample by sample (ankle, then hip) of the records of ``sizes`` samples.
        rate : float
            Sampling rate [Hz].
        sizes : tuple of int
            Samples of each record (each filtered on its own).

        Returns
        -------
        numpy.ndarray (n_rows, n_unknowns)
            ``n_obs`` rows for white noise; the padded rows too for low-passed noise.

        Raises
        ------
        DesignError
            If the low-pass is not below the Nyquist frequency.
        """
        from scipy.signal import butter, lfilter

        sigma = np.radians(self.sd_deg)
        if self.lowpass_hz is None:
            return sigma * jacobian
        if not self.lowpass_hz < 0.5 * rate:
            raise DesignError(f"noise low-pass {self.lowpass_hz:g} Hz: must lie below the Nyquist frequency "
                              f"{0.5 * rate:g} Hz of the {rate:g} Hz rate")
        b, a = butter(self.order, self.lowpass_hz / (0.5 * rate))
        pad = int(np.ceil(FILTER_TAIL / self.lowpass_hz * rate))
        out, row = [], 0
        for n in sizes:
            block = jacobian[row : row + 2 * n].reshape(n, 2, -1)
            padded = np.concatenate([np.zeros((pad, *block.shape[1:])), block, np.zeros((pad, *block.shape[1:]))])
            filtered = lfilter(b, a, lfilter(b, a, padded, axis=0)[::-1], axis=0)[::-1]
            out.append(filtered.reshape(-1, jacobian.shape[1]))
            row += 2 * n
        return sigma * np.vstack(out)

    def describe(self) -> str:
        """The noise in words.

        Returns
        -------
        str
            For example ``"0.1 deg white noise, 6 Hz low-pass"``.
        """
        lowpass = "" if self.lowpass_hz is None else f", {self.lowpass_hz:g} Hz low-pass"
        return f"{self.sd_deg:g} deg white noise{lowpass}"


@dataclass
class Prediction:
    """Predicted standard errors of a protocol ([`predict`][dipfit.design.predict])."""

    table: pd.DataFrame
    """A row per step and parameter: ``step``, ``frequency_hz``, ``direction``, ``visit``,
    ``parameter``, ``truth`` [SI], ``at`` (where the sensitivities were evaluated [SI]: the truth,
    or the noise-free twin's fit), ``se`` [SI] (inf where not identifiable), ``relative_se``,
    ``flag`` (``ok`` or ``not_identifiable``), ``shared``, ``saturated`` (the share of the step's
    samples with the ankle saturated) and ``note`` (why the fit may disagree)."""
    events: pd.DataFrame
    """A row per timed take-over event: ``kind``, ``time_s`` (where the sensitivities were
    evaluated: the twin's own take-over, or the twin's fit's), ``se_s``, ``steps``,
    ``twin_time_s`` (when the twin's own take-over share starts to move) and ``note``."""
    mode: str
    """``"whole-trial"`` or ``"per-step"``."""
    protocol: Protocol
    noise: Noise
    sample_rate: float
    seconds: float
    """Wall time of the prediction [s]."""
    extra: dict = field(default_factory=dict)
    """``schedule``, ``run`` (the twin), ``records``; in whole-trial mode ``covariance``: the
    covariance [SI] of the first step's parameters (the shared ones are every step's) and the mask
    of those on an undetermined direction."""

    def se(self, parameter: str) -> np.ndarray:
        """The predicted standard errors of one parameter at each step.

        Parameters
        ----------
        parameter : str
            A name of ``table.parameter`` (``"kp_ankle"``, ...).

        Returns
        -------
        numpy.ndarray
            One per step, in order [SI]; inf where not identifiable.
        """
        return self.table[self.table.parameter == parameter].se.to_numpy()

    def pooled(self) -> pd.DataFrame:
        """Per parameter: the standard error of the steps' estimates pooled by inverse variance.

        Returns
        -------
        pandas.DataFrame
            A row per parameter: ``parameter``, ``truth``, ``se`` (over the identifiable steps,
            ``1 / sqrt(sum 1 / se^2)``; a shared parameter's own), ``relative_se``, ``ok_steps``,
            ``steps``.
        """
        rows = []
        for name, group in self.table.groupby("parameter", sort=False):
            ok = group[group.flag == "ok"]
            if group.shared.iloc[0]:
                se = float(group.se.iloc[0])
            else:
                se = float(1 / np.sqrt(np.sum(1 / ok.se.to_numpy() ** 2))) if len(ok) else np.inf
            truth = float(np.mean(group.truth))
            rows.append({"parameter": name, "truth": truth, "se": se, "relative_se": se / abs(truth),
                         "ok_steps": len(ok), "steps": len(group)})
        return pd.DataFrame(rows)


def _fitting_loop(loop: ClosedLoop, options: FitOptions) -> ClosedLoop:
    """The loop the fit fits to data of ``loop``: the take-over share as an input, the smooth
    saturation of the fit (fit_step's rule)."""
    if loop.memory == "input":
        return loop
    return loop.variant(memory="input", sharpness=loop.sharpness if loop.sharpness or not loop.saturation
                        else options.sharpness)


def _substeps(rate: float) -> int:
    return max(1, int(np.ceil(round(1 / (rate * MAX_STEP), 9))))


def _twin(loop: ClosedLoop, protocol: Protocol, gains: Gains | None, sample_rate: float):
    """(run, steps, schedule): the noise-free twin of the protocol, cut as the fit cuts a trial."""
    if not isinstance(loop, ClosedLoop):
        raise DesignError(f"a design needs a ClosedLoop (dp.ClosedLoop(dp.DIP(body), gains)), got a "
                          f"{type(loop).__name__}")
    if not isinstance(protocol, Protocol):
        raise DesignError(f"a design needs a Protocol (dp.stepped(...)), got a {type(protocol).__name__}")
    if protocol.is_chirp:
        raise DesignError("the fit fits stepped protocols only (its gains are per frequency step): predicted "
                          "standard errors need a stepped protocol; give dp.stepped(...)")
    run = simulate(loop, protocol, gains=gains, sample_rate=sample_rate, substeps=_substeps(sample_rate))
    if not run.success:
        raise DesignError(f"the subject's twin does not complete the protocol ({run.message}): no fit, no "
                          "standard errors; give a smaller amplitude or other frequencies")
    data = run.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    trial = Trial(Path("twin"), data, loop.dip.body, float(sample_rate), "design twin")
    steps = trial.fit_steps()
    schedule = None
    strategy = loop.strategy
    base = strategy.base if isinstance(strategy, GivenShare) else strategy
    if isinstance(base, Takeover) and loop.saturation:
        schedule = estimate_schedule(trial.time, data[["ankle_rad", "hip_rad"]].to_numpy(),
                                     data.frequency_hz.to_numpy(), rise_time=base.rise_time,
                                     decay_time=base.decay_time)
        schedule = _own_takeovers(run, schedule)
    return run, steps, schedule


def _own_takeovers(run, schedule):
    """The schedule with each mode change at the twin's own take-over.

    The truth of each mode change is the twin's own take-over, which the fit's estimates scatter
    around; the angles' coordination can place it a second or more off (the validation's bodies:
    0.41, 1.50 and 0.77 s), and a saturated step's sensitivities move with it (standard errors by
    up to a factor of 2.4 there, of ten at the paper's 0.40 Hz step)."""
    for e, event in enumerate(schedule.events):
        own = _twin_takeover(run, event)
        if np.isfinite(own):
            schedule = schedule.with_time(e, own)
    return schedule


def _states(run, record: Record) -> np.ndarray:
    """The twin's body states (4, n) at the record's samples."""
    index = np.round(record.time * (1.0 / (run.time[1] - run.time[0]))).astype(int)
    return np.vstack([run.q[index].T, run.dq[index].T])


def _saturated(run, step) -> float:
    """The share of a step's samples at which the twin's ankle torque is saturated."""
    index = step.start + np.arange(step.n)
    nominal = run.extra.get("tau_nominal")
    if nominal is None:
        return 0.0
    return float(np.mean(np.abs(run.tau[index, 0] - np.asarray(nominal)[index, 0]) > SATURATED_NM))


def _record_of(steps, schedule) -> Record:
    return Record.of_step(steps[0], schedule) if len(steps) == 1 else Record.of_steps(steps, schedule)


def _scanned(fit_loop, records, schedule, truth, p_ref):
    """The schedule with each mode change moved to where runs of the step's model from the truth
    fit the twin's angles best ([`scanned_schedule`][dipfit.fitting.starts.scanned_schedule], the
    start the fit gives it, not knowing the twin's take-over): preferably a time inside a step's
    span, from the step holding its current time. Started instead where the angles' coordination
    placed it, 1.5 s off the twin's take-over (random body 1 of the validation, 0.5 Hz), the NLP's
    local search of the event time ended at the iteration limit far from the truth."""
    from dipfit.fitting.starts import scanned_schedule

    if schedule is None or not schedule.events:
        return schedule
    steps = [step for r in records for step in r.steps]
    for e, event in enumerate(schedule.events):
        reached = [st for st in steps if event.window[0] < st.time[-1] and st.time[0] < event.window[1]]
        found = []  # (inside its step's span, the step holds the estimate, time)
        for st in reached:
            t_e = scanned_schedule(fit_loop, st, schedule, truth, p_ref).events[e].time
            found.append((st.time[0] + st.dt < t_e < st.time[-1] - st.dt, st.time[0] <= event.time <= st.time[-1],
                          t_e))
        if found:
            schedule = schedule.with_time(e, max(found, key=lambda f: (f[0], f[1]))[2])
    return schedule


def _missed_share(run, schedule, step=None) -> float:
    """Seconds, over a step or the whole run, during which the twin's own take-over share is more
    than ``SCHEDULE_MISMATCH`` from the schedule's (the one the fit reads from the angles); 0
    without a take-over."""
    own = run.extra.get("takeover")
    if own is None or schedule is None:
        return 0.0
    index = slice(None) if step is None else slice(step.start, step.start + step.n)
    apart = np.abs(schedule.share(run.time[index]) - np.asarray(own)[index]) > SCHEDULE_MISMATCH
    return float(np.count_nonzero(apart) * (run.time[1] - run.time[0]))


def _twin_takeover(run, event) -> float:
    """The time [s] the twin's own take-over share starts to move as ``event`` (rise or decay)
    within its window; NaN if it does not (or the run has no take-over)."""
    share = run.extra.get("takeover")
    if share is None:
        return np.nan
    inside = (run.time[:-1] >= event.window[0]) & (run.time[:-1] <= event.window[1])
    moving = np.flatnonzero(inside & ((1 if event.kind == "rise" else -1) * np.diff(share) > 1e-6))
    return float(run.time[moving[0]]) if moving.size else np.nan


def _problem_prediction(fit_loop, records, schedule, shared, bounds, options, p_ref, truth, run, noise,
                        sample_rate, timed_events, at):
    """(covariance of the unknowns, undetermined mask, problem, parameters per step [SI], a note) of
    the fit's NLP at the truth, or (``at="fit"``) at the fit of the noise-free twin (at the truth,
    with the note saying why, where that fit fails)."""
    if at == "fit":
        from dipfit.fitting.api import fit_records

        # The fit's route: each mode change started where runs of the model fit the angles best.
        schedule = _scanned(fit_loop, records, schedule, truth, p_ref)
        records = [_record_of(r.steps, schedule) for r in records]
        nodes = [_states(run, r) for r in records]
        n_steps = sum(len(r.steps) for r in records)
        _, problem, solved = fit_records(fit_loop, records, schedule=schedule, shared=shared, bounds=bounds,
                                         options=options, starts=[np.tile(truth, (n_steps, 1))], nodes=nodes,
                                         timed_events=timed_events)
        w = solved.w
        if problem.schedule is not None and problem.events:
            problem.set_schedule(problem.schedule_of(w))
    else:
        problem = Problem(fit_loop, records, schedule, shared_index(fit_loop, shared), bounds, options, p_ref,
                          timed_events)
        s = np.tile(truth / p_ref, (problem.n_steps, 1))
        w = problem.initial_w(s, [_states(run, r) for r in records])
        # initial_w clips to the bounds: the truth itself, wherever it lies.
        for k in range(problem.n_steps):
            w[problem.layout.params[k]] = truth / p_ref
    values = problem.params_of(w) * p_ref
    jacobian, _, _ = unknowns_jacobian(problem, w, finite=bool(np.all(np.isfinite(w))))
    if at == "fit" and not (solved.status in SUCCESS_STATUSES and np.all(np.isfinite(jacobian))):
        # The noise-free twin's fit failed or ended where its model is unstable: the truth instead.
        cov, undetermined, problem, values, _ = _problem_prediction(
            fit_loop, records, schedule, shared, bounds, options, p_ref, truth, run, noise, sample_rate,
            timed_events, "truth")
        return cov, undetermined, problem, values, f"the noise-free twin's fit ended {solved.status}: at the truth"
    if not np.all(np.isfinite(jacobian)):
        raise DesignError("the sensitivities of the twin's angles are not finite: its fitted model is unstable "
                          "on this protocol; give a smaller amplitude or other frequencies")
    free = np.ones(jacobian.shape[1], bool)
    zero = np.zeros(jacobian.shape[0])
    if noise.lowpass_hz is None:  # white: sigma^2 (J^T J)^-1
        cov, _, undetermined = covariance(jacobian, zero, free,
                                          noise_variance=np.full(jacobian.shape[0], np.radians(noise.sd_deg) ** 2))
    else:
        noisy = noise.noisy_jacobian(jacobian, sample_rate, tuple(r.n for r in records))
        cov, _, undetermined = covariance(jacobian, zero, free, noisy_jacobian=noisy)
    return cov, undetermined, problem, values, ""


def predict(loop: ClosedLoop, protocol: Protocol, *, gains: Gains | None = None, noise: Noise | None = None,
            sample_rate: float = SAMPLE_RATE, mode: str = "whole-trial", shared=(), bounds: Bounds | None = None,
            options: FitOptions | None = None, at: str = "truth") -> Prediction:
    """The standard errors the fit will give for a subject on a protocol, before anyone is recorded.

    Parameters
    ----------
    loop : ClosedLoop
        The subject: body, gains (unless ``gains``), saturation, strategy, passive joints.
    protocol : Protocol
        A stepped protocol ([`stepped`][dipfit.protocols.stepped], or
        [`read_protocol`][dipfit.protocols.read_protocol]'s).
    gains : Gains, optional
        The subject's gains (default the loop's).
    noise : Noise, optional
        The angles' noise (default 0.1 deg white).
    sample_rate : float
        The lab's sampling rate [Hz], default 100.
    mode : {"whole-trial", "per-step"}
        One NLP over the whole record (the default fit of a stepped trial) or each step on its own.
    shared : sequence of str
        Parameters common to all steps (whole-trial mode).
    bounds : Bounds, optional
        The fit's bounds (default the body's physiological ones).
    options : FitOptions, optional
        The fit's options (its smooth saturation, whether the event times are estimated per step).
    at : {"truth", "fit"}
        Where the sensitivities are evaluated: at the subject's gains and states (default, no
        solve), or at the fit of the noise-free twin (one solve: the values the fit's estimates
        scatter around where its smooth saturation does not reproduce the twin's exactly, the
        table's ``at`` column; its difference from ``truth`` is the fit's bias). Where that fit
        fails, the truth, and the note says so.

    Returns
    -------
    Prediction
        The table of standard errors and flags, the event times' standard errors.

    Raises
    ------
    DesignError
        If the loop or protocol is not one, the protocol is a chirp, the twin falls, the mode is
        unknown, or ``shared`` names an unknown parameter (or is given per step).

    Examples
    --------
    >>> import dipfit as dp
    >>> from dipfit.design import predict
    >>> loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()), saturation=False)
    >>> p = predict(loop, dp.stepped([0.2, 0.3], periods=4))
    >>> bool((p.table.flag == "ok").any())
    True
    """
    import time

    started = time.perf_counter()
    noise = noise or Noise()
    options = options or FitOptions()
    if mode not in ("whole-trial", "per-step"):
        raise DesignError(f"mode = {mode!r}: choose 'whole-trial' or 'per-step'")
    if at not in ("truth", "fit"):
        raise DesignError(f"at = {at!r}: choose 'truth' or 'fit'")
    fit_loop = _fitting_loop(loop, options)
    names = fit_loop.parameter_names
    unknown = [n for n in shared if n not in names]
    if unknown:
        raise DesignError(f"shared: unknown parameters {unknown}; the parameters are {', '.join(names)}")
    if shared and mode != "whole-trial":
        raise DesignError("shared parameters need the whole-trial fit (mode='whole-trial')")
    gains = gains or loop.gains
    run, steps, schedule = _twin(loop, protocol, gains, sample_rate)
    body = loop.dip.body
    bounds = bounds or Bounds.physiological(body, loop.dip.gravity)
    p_ref = parameter_reference(fit_loop)
    truth = fit_loop.parameter_vector(gains)
    shared_at = shared_index(fit_loop, shared)
    lower, upper = (np.asarray(b, float) for b in _bounds_of(fit_loop, bounds))
    rows, event_rows = [], []
    if mode == "whole-trial":
        records = [Record.of_steps(steps, schedule)]
        groups = [(records, list(range(len(steps))), True)]
    else:
        groups = [([Record.of_step(step, schedule)], [k], options.profile_events) for k, step in enumerate(steps)]
        records = None
    for recs, indices, timed in groups:
        cov, undetermined, problem, values, where = _problem_prediction(
            fit_loop, recs, schedule, tuple(shared), bounds, options, p_ref, truth, run, noise, sample_rate, timed, at)
        n_x0 = 4 * len(recs)
        if mode == "whole-trial":
            first = n_x0 + problem.layout.params[0]
            extra_cov = (cov[np.ix_(first, first)], undetermined[first])
        for local, k in enumerate(indices):
            step = steps[k]
            index = n_x0 + problem.layout.params[local]
            se = np.sqrt(np.diag(cov)[index])
            saturated = _saturated(run, step)
            missed = _missed_share(run, schedule, step)
            for j, name in enumerate(names):
                structural = bool(undetermined[index[j]])
                value = float(truth[j])
                weak = not structural and not se[j] <= MAX_RELATIVE_SE * abs(value)
                notes = [where] if where else []
                if structural:
                    notes.append("structurally unidentifiable: a direction of the information the data do not "
                                 "determine (rank test)")
                elif weak:
                    notes.append(f"predicted relative SE above {MAX_RELATIVE_SE:.0%}")
                elif min(values[local, j] - lower[j], upper[j] - values[local, j]) < NEAR_BOUND_SE * se[j]:
                    notes.append(f"truth within {NEAR_BOUND_SE:g} SE of a bound: the fit may end on it (at_bound)")
                if not structural and not weak:
                    # The fit flags an estimate whose SE exceeds MAX_RELATIVE_SE of it: estimates below
                    # se / MAX_RELATIVE_SE, a share Phi((se / MAX_RELATIVE_SE - |truth|) / se) of them.
                    share = 0.5 * math.erfc((abs(value) - se[j] / MAX_RELATIVE_SE) / (se[j] * math.sqrt(2)))
                    if share > TRUNCATED_SHARE:
                        notes.append(f"the fit will call it not_identifiable in about {share:.0%} of trials (its "
                                     "smaller estimates): the ok estimates are a truncated sample, their spread "
                                     "narrower than predicted")
                if saturated > 0 and not structural:
                    notes.append(f"ankle saturated {saturated:.0%} of the step: the cost bends there, the fit's "
                                 "profile check may widen the SE")
                if missed > MISSED_SECONDS:
                    notes.append(f"the fit's take-over schedule follows the twin's mode change here only roughly, or "
                                 f"misses it (their shares over {SCHEDULE_MISMATCH:g} apart for {missed:.1f} s): the "
                                 "fit may reject this step as a mismatch, and a whole-trial fit may not converge")
                rows.append({"step": k, "frequency_hz": step.frequency, "direction": step.direction,
                             "visit": step.visit, "parameter": name, "truth": value,
                             "at": float(values[local, j]),
                             "se": np.inf if structural else float(se[j]),
                             "relative_se": np.inf if structural else float(se[j] / abs(value)),
                             "flag": "not_identifiable" if structural or weak else "ok",
                             "shared": j in shared_at, "saturated": saturated, "note": "; ".join(notes)})
        for _spec, e, col in zip(problem.events, problem.event_index, problem.layout.events, strict=True):
            event = problem.schedule.events[e]
            event_rows.append({"kind": event.kind, "time_s": event.time,
                               "se_s": float(np.sqrt(cov[n_x0 + col, n_x0 + col])), "steps": str(indices),
                               "twin_time_s": _twin_takeover(run, event), "note": where})
    table = pd.DataFrame(rows)
    events = pd.DataFrame(event_rows, columns=["kind", "time_s", "se_s", "steps", "twin_time_s", "note"])
    if mode == "per-step" and len(events):
        events = events.sort_values("se_s").drop_duplicates(["kind", "time_s"]).sort_values("time_s")
    return Prediction(table, events.reset_index(drop=True), mode, run.protocol, noise, float(sample_rate),
                      time.perf_counter() - started,
                      extra={"schedule": schedule, "run": run, "records": records,
                             "covariance": extra_cov if mode == "whole-trial" else None,
                             "schedule_mismatch": _missed_share(run, schedule)})


def _bounds_of(loop: ClosedLoop, bounds: Bounds):
    from dipfit.fitting.solve import parameter_bounds

    return parameter_bounds(loop, bounds)


# -- optimal designs ---------------------------------------------------------------------------
@dataclass
class Design:
    """An optimal protocol ([`optimal_design`][dipfit.design.optimal_design])."""

    protocol: Protocol
    steps: pd.DataFrame
    """A row per step in the order run: ``frequency_hz``, ``periods``, ``duration_s``,
    ``start_s``, ``amplitude_m``."""
    objective: str
    parameters: tuple[str, ...]
    value: float
    """The criterion of the design's steps, their information summed as each was simulated from
    standing (what the exchange minimised; averaged over the prior). ``sequence_value`` is the
    design's run as one sequence."""
    paper_value: float
    """The criterion of the paper's protocol (10 periods of 0.10-0.65 Hz at 0.10 m) on the same
    candidates, whether or not its steps are safe by the margin (NaN where the candidates do not
    hold it)."""
    seconds: float
    candidates: pd.DataFrame
    """Each candidate step (frequency, amplitude): safe, the CoP's extremes [m]."""
    information: np.ndarray = field(default=None, repr=False)
    """The candidates' Fisher information of the gains relative to their values after each whole
    number of periods: (prior members, amplitudes, frequencies, most periods + 1, 8, 8), zero
    below the fewest periods."""
    meat: np.ndarray = field(default=None, repr=False)
    """Under low-passed noise, the candidates' projected meat of the fit's sandwich covariance
    (``_candidate``; same shape as ``information``; None for white noise, where it equals the
    information)."""
    order: str = "increasing"
    """The order the steps run in (one of ``ORDERS`` but ``best``)."""
    sequence_value: float = np.nan
    """The criterion of the protocol predicted as a whole, in its order (the whole-trial fit with
    the gains shared; averaged over the prior): where ``value`` sums the candidates' information
    from standing, this follows the sequence's hysteresis and frequency jumps."""
    sequence_safe: bool = True
    """Whether, run as one sequence, the CoP keeps the margin for the subject and every member of
    the prior."""
    orders: pd.DataFrame = field(default=None, repr=False)
    """Each order tried: ``order``, ``frequencies_hz`` (as run), ``sequence_value``, ``safe``,
    ``cop_min_m``, ``cop_max_m`` (the subject's), ``chosen``, ``note``."""
    dropped: tuple = ()
    prediction: Prediction | None = field(default=None, repr=False)
    """The subject's prediction of ``protocol`` as run (whole-trial, the gains shared), made when
    the order was chosen; None where its twin fell or its model was unstable."""
    """(frequency [Hz], amplitude [m]) of the candidate steps left out because every order of a
    design holding them took the CoP past the margin."""


def criterion(information: np.ndarray, objective: str, parameters: tuple[int, ...]) -> float:
    """The design criterion (smaller is better) of a relative information matrix.

    Parameters
    ----------
    information : numpy.ndarray (P, P)
        The Fisher information of the parameters relative to their values (``D M D``,
        ``D = diag(truth)``).
    objective : {"A", "D", "targeted"}
        A: the sum of the relative variances of ``parameters``; D: the log-determinant of their
        relative covariance; targeted: as A (over the parameters named).
    parameters : tuple of int
        The parameters the criterion is about (the others are nuisance: marginalised).

    Returns
    -------
    float
        The criterion; inf where the information is singular.
    """
    return _sandwich_criterion(information, None, objective, parameters)


def _sandwich_criterion(information: np.ndarray, meat: np.ndarray | None, objective: str,
                        parameters: tuple[int, ...]) -> float:
    """The criterion of the covariance ``M^-1 T M^-1`` (``_candidate``: the fit's sandwich under
    low-passed noise) of the relative information ``M`` and meat ``T``, ``M^-1`` where ``T`` is
    None (white noise); inf where ``M`` is singular."""
    values = np.linalg.eigvalsh(information)
    if not values[0] > 1e-12 * max(values[-1], 1e-300):
        return np.inf
    inverse = np.linalg.inv(information)
    cov = inverse if meat is None else inverse @ meat @ inverse
    return _covariance_value(cov[np.ix_(parameters, parameters)], objective)


def _covariance_value(cov: np.ndarray, objective: str) -> float:
    """A relative covariance's criterion: its log-determinant (``D``, inf where not positive) or
    its trace (``A``, ``targeted``)."""
    if objective == "D":
        sign, logdet = np.linalg.slogdet(cov)
        return float(logdet) if sign > 0 else np.inf
    return float(np.trace(cov))


def _inside_margin(run, margin: float) -> tuple[bool, float, float]:
    """(safe, CoP min, CoP max [m]): whether a run stayed upright with its centre of pressure
    ``margin`` inside the base of support (within 1 um: the saturation's own edge)."""
    cop_min, cop_max = (float(np.min(run.cop)), float(np.max(run.cop))) if run.cop.size else (np.nan, np.nan)
    return bool(run.success and not np.any(_outside_margin(run, margin))), cop_min, cop_max


def _outside_margin(run, margin: float) -> np.ndarray:
    """Per sample, whether the run's centre of pressure is less than ``margin`` inside the base of
    support (beyond 1 um: the saturation's own edge)."""
    cop = np.asarray(run.cop)
    return (cop < run.heel + margin - 1e-6) | (cop > run.toe - margin + 1e-6)


def _candidate(loop, gains, frequency, amplitude, max_periods, sample_rate, noise, options, margin):
    """(information, meat, safe, CoP min, CoP max) of a step of ``frequency`` after each whole
    number of periods P, relative to the truth, its initial state and event times marginalised.

    The fit is unweighted least squares, so its covariance is the sandwich
    ``A^-1 B A^-1`` (``A = J^T J / sigma^2``, ``B = J^T Sigma J / sigma^4``). With the unknowns
    split into the gains ``g`` (shared by the steps) and the step's own nuisances ``n``, the gains'
    block of the sandwich over several steps is ``M^-1 T M^-1`` with ``M = sum S_k`` and
    ``T = sum T_k``: each step's Schur complement ``S = A_gg - A_gn A_nn^+ A_ng`` (the
    information) and projected meat ``T = P B P^T``, ``P = [I, -A_gn A_nn^+]``. Both add over
    steps. For white noise ``B = A`` and ``T = S``; the meat is returned as None then.
    """
    protocol = stepped([frequency], periods=max_periods, amplitude=amplitude)
    run = simulate(loop, protocol, gains=gains, sample_rate=sample_rate, substeps=_substeps(sample_rate))
    safe, cop_min, cop_max = _inside_margin(run, margin)
    info = np.zeros((max_periods + 1, 8, 8))
    meat = None if noise.lowpass_hz is None else np.zeros_like(info)
    if not run.success:
        return info, meat, False, cop_min, cop_max
    fit_loop = _fitting_loop(loop, options)
    data = run.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    step = Trial(Path("candidate"), data, loop.dip.body, float(sample_rate), "design candidate").fit_steps()[0]
    schedule = None
    base = loop.strategy.base if isinstance(loop.strategy, GivenShare) else loop.strategy
    if isinstance(base, Takeover) and loop.saturation:
        schedule = _own_takeovers(run, estimate_schedule(step.time, step.q, np.full(step.n, frequency),
                                                         rise_time=base.rise_time, decay_time=base.decay_time))
    record = Record.of_step(step, schedule)
    p_ref = parameter_reference(fit_loop)
    truth = fit_loop.parameter_vector(gains)
    problem = Problem(fit_loop, [record], schedule, (), Bounds.physiological(loop.dip.body, loop.dip.gravity),
                      options, p_ref, options.profile_events)
    w = problem.initial_w(np.tile(truth / p_ref, (1, 1)), [_states(run, record)])
    w[problem.layout.params[0]] = truth / p_ref
    jacobian, _, _ = unknowns_jacobian(problem, w)
    if not np.all(np.isfinite(jacobian)):
        return info, meat, False, cop_min, cop_max
    sigma2 = np.radians(noise.sd_deg) ** 2
    cols = 4 + problem.layout.params[0][:8]
    # Relative units: d angle / d ln p.
    jacobian = jacobian.copy()
    jacobian[:, cols] *= truth[:8]
    nuisance = np.setdiff1d(np.arange(jacobian.shape[1]), cols)
    order = np.concatenate([cols, nuisance])
    rows = jacobian[:, order].reshape(record.n, 2, -1)
    per_sample = np.einsum("nai,naj->nij", rows, rows) / sigma2
    cumulative = np.cumsum(per_sample, axis=0)
    if meat is not None:  # the filtered Jacobian's rows, the record's padding either side
        filtered = noise.noisy_jacobian(jacobian[:, order], sample_rate, (record.n,))
        filtered = filtered.reshape(-1, 2, filtered.shape[1])
        pad = (len(filtered) - record.n) // 2
        cumulative_meat = np.cumsum(np.einsum("nai,naj->nij", filtered, filtered), axis=0) / sigma2 ** 2
    for periods in range(2, max_periods + 1):
        n = min(int(round(periods / frequency * sample_rate)) + 1, record.n) - 1
        full = cumulative[n]
        a, b, c = full[:8, :8], full[:8, 8:], full[8:, 8:]
        projection = b @ np.linalg.pinv(c, hermitian=True)
        info[periods] = a - projection @ b.T
        if meat is not None:
            p_k = np.hstack([np.eye(8), -projection])
            meat[periods] = p_k @ cumulative_meat[pad + n] @ p_k.T
    return info, meat, safe, cop_min, cop_max


def prior_members(loop: ClosedLoop, gains: Gains, members: int, spread: float, seed: int) -> list:
    """The prior a design's criterion is averaged over: the subject, then ``members - 1`` bodies
    and gain sets drawn around it.

    A member is the subject's loop (its gravity, saturation, strategy, base of support, memory,
    passive model and delay) on another body: the mass within ``spread`` of the subject's, height
    and foot length a fifth as much (segments from Winter's table), each of the eight gains within
    ``spread``. A draw that is not a body or whose gains cannot hold it upright is drawn again.

    Parameters
    ----------
    loop : ClosedLoop
        The subject.
    gains : Gains
        The subject's gains.
    members : int
        Members, the subject included.
    spread : float
        Relative spread of the mass and the gains (0.25: within 25 %).
    seed : int
        Seed of the draws.

    Returns
    -------
    list of (ClosedLoop, Gains)
        The subject first.

    Raises
    ------
    DesignError
        If fewer than ``members`` could be drawn in ``MAX_PRIOR_DRAWS`` draws.
    """
    from dipfit.anthropometrics import Body
    from dipfit.model import DIP

    out = [(loop, gains)]
    rng = np.random.default_rng(seed)
    body = loop.dip.body
    for _ in range(MAX_PRIOR_DRAWS):
        if len(out) == members:
            break
        scale = rng.uniform(1 - spread, 1 + spread, 3)
        try:
            other = Body.from_anthropometrics(body.mass * scale[0], body.height * (1 + (scale[1] - 1) / 5),
                                              foot_length=body.foot.length * (1 + (scale[2] - 1) / 5))
        except DipfitError:  # an implausible draw: drawn again
            continue
        other_gains = Gains.from_vector(gains.to_vector() * rng.uniform(1 - spread, 1 + spread, 8))
        try:
            member = ClosedLoop(DIP(other, gravity=loop.dip.gravity), other_gains, saturation=loop.saturation,
                                strategy=loop._requested_strategy, sharpness=loop.sharpness,
                                bos=loop.bos if loop.bos_name == "explicit" else loop.bos_name,
                                memory=loop.memory, passive=loop.passive, delay=loop.delay)
        except DipfitError:  # gains that cannot hold this body upright: drawn again
            continue
        out.append((member, other_gains))
    if len(out) < members:
        raise DesignError(f"the prior: {len(out)} of {members} members in {MAX_PRIOR_DRAWS} draws within {spread:.0%} "
                          "of the subject could stand; give a smaller spread or fewer members")
    return out


def optimal_design(loop: ClosedLoop, *, budget: float, objective: str = "A", parameters=None,
                   gains: Gains | None = None, frequencies=None, periods=(MIN_PERIODS, 20),
                   amplitudes=DEFAULT_AMPLITUDES, margin: float = DEFAULT_MARGIN, noise: Noise | None = None,
                   sample_rate: float = SAMPLE_RATE, prior: int = 1, spread: float = 0.25, seed: int = 0,
                   order: str = "best", options: FitOptions | None = None, progress=None) -> Design:
    """The stepped protocol of at most ``budget`` seconds that minimises the criterion of the gains.

    Each candidate step (a frequency of ``frequencies`` at an amplitude of ``amplitudes``) is
    simulated once from standing, for the largest number of periods, and its Fisher information
    after each whole number of periods is taken from the fit's sensitivity (its initial state and
    event times marginalised). A protocol's information is the sum over its steps: the
    information of the gains pooled over the steps (the whole-trial fit with shared gains; for
    gains per step, the inverse-variance pooled estimate). The exchange algorithm starts from the
    paper's frequencies with as many periods as fit the budget, then repeatedly makes the best of
    the moves that change one step's periods (to zero: the step leaves; from zero: a step joins)
    or move periods between two steps, within the budget, until none improves the criterion, at
    each amplitude; the amplitude whose design is best is kept. The chosen steps are then run in
    each order of ``ORDERS`` and predicted as a whole (the hysteresis and the frequency jumps
    included), and the best order whose CoP keeps the margin throughout is run. Where no order
    keeps it, the step where the best order left it is dropped from the candidates and the design
    chosen again (at most ``MAX_REPAIRS`` times; then ``Design.sequence_safe`` is False).

    Parameters
    ----------
    loop : ClosedLoop
        The subject (its gains unless ``gains``).
    budget : float
        The longest protocol [s].
    objective : {"A", "D", "targeted"}
        The criterion ([`criterion`][dipfit.design.criterion]).
    parameters : sequence of str, optional
        The gains the criterion is about (default all eight; ``targeted`` needs them).
    gains : Gains, optional
        The subject's gains (default the loop's).
    frequencies : sequence of float, optional
        Candidate frequencies [Hz] (default 0.10 to 0.80 by 0.05).
    periods : (int, int)
        Fewest and most periods of a step (at least ``MIN_PERIODS``).
    amplitudes : sequence of float
        Candidate amplitudes [m] (one per design).
    margin : float
        Distance [m] the centre of pressure keeps from the base of support's edges.
    noise : Noise, optional
        The angles' noise (its variance before the low-pass sets the information).
    sample_rate : float
        The lab's sampling rate [Hz].
    prior : int
        Members of the prior (1: the subject alone): the subject and ``prior - 1`` bodies and
        gains drawn within ``spread``; the criterion is averaged over them.
    spread : float
        The prior's relative spread of the mass and gains (0.25: within 25 %).
    seed : int
        Seed of the prior's draws.
    order : {"best", "increasing", "decreasing", "up-down", "down-up"}
        The order the steps run in (``ORDERS``); ``best`` predicts each and keeps the best safe one.
    options : FitOptions, optional
        The fit's options.
    progress : callable, optional
        ``progress(done, total, message)`` after each candidate.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        If the objective is unknown, ``targeted`` lacks parameters, a parameter is unknown, the
        budget cannot hold the fewest periods of any safe candidate, or no candidate is safe.
    """
    import time

    started = time.perf_counter()
    if objective not in CRITERIA:
        raise DesignError(f"objective {objective!r}: choose {', '.join(CRITERIA)}")
    if order not in ORDERS:
        raise DesignError(f"order {order!r}: choose {', '.join(ORDERS)}")
    if objective == "targeted" and not parameters:
        raise DesignError("objective targeted needs the parameters it targets (--parameters stiffness_ankle,...)")
    parameters = tuple(parameters or GAIN_NAMES)
    unknown = [p for p in parameters if p not in GAIN_NAMES]
    if unknown:
        raise DesignError(f"parameters {unknown}: unknown; choose from {', '.join(GAIN_NAMES)}")
    if not (np.isfinite(budget) and budget > 0):
        raise DesignError(f"budget = {budget} s: must be positive, in seconds")
    low_p, high_p = int(periods[0]), int(periods[1])
    if not MIN_PERIODS <= low_p <= high_p:
        raise DesignError(f"periods {periods}: need {MIN_PERIODS} <= fewest <= most (the fit needs a step to span two "
                          "whole periods between its first and last sample)")
    noise = noise or Noise()
    options = options or FitOptions()
    gains = gains or loop.gains
    frequencies = tuple(round(0.10 + 0.05 * k, 2) for k in range(15)) if frequencies is None else tuple(frequencies)
    index = tuple(GAIN_NAMES.index(p) for p in parameters)
    if not (float(prior).is_integer() and prior >= 1):
        raise DesignError(f"prior = {prior}: the members of the prior, a whole number of at least 1 (1: the subject "
                          "alone)")
    if not 0 <= spread < 1:
        raise DesignError(f"spread = {spread}: the prior's relative spread, at least 0 and below 1 (0.25: within "
                          "25 %)")
    members = prior_members(loop, gains, int(prior), spread, seed)
    total = len(members) * len(frequencies) * len(amplitudes)
    infos = np.zeros((len(members), len(amplitudes), len(frequencies), high_p + 1, 8, 8))
    meats = None if noise.lowpass_hz is None else np.zeros_like(infos)
    safe = np.zeros((len(amplitudes), len(frequencies)), bool)
    candidate_rows, done = [], 0
    for m, (member, member_gains) in enumerate(members):
        for a, amplitude in enumerate(amplitudes):
            for f, frequency in enumerate(frequencies):
                info, meat, ok, cop_min, cop_max = _candidate(member, member_gains, frequency, amplitude, high_p,
                                                        sample_rate, noise, options, margin)
                infos[m, a, f] = info
                if meats is not None:
                    meats[m, a, f] = meat
                safe[a, f] = ok if m == 0 else safe[a, f] and ok
                if m == 0:
                    candidate_rows.append({"frequency_hz": frequency, "amplitude_m": amplitude, "safe": ok,
                                           "cop_min_m": cop_min, "cop_max_m": cop_max})
                done += 1
                if progress is not None:
                    progress(done, total, f"candidate {frequency:.2f} Hz at {amplitude:.2f} m "
                                          f"({'safe' if ok else 'unsafe'})")
    # A candidate is used where it is safe for the subject and every member of the prior.
    candidates = pd.DataFrame(candidate_rows).assign(safe_for_prior=safe.ravel().copy())
    duration = 1.0 / np.asarray(frequencies)

    def value(a: int, counts: np.ndarray) -> float:
        if not np.any(counts):
            return np.inf
        used = np.flatnonzero(counts)
        total_info = infos[:, a, used, counts[used]].sum(axis=1)
        total_meat = [None] * len(members) if meats is None else meats[:, a, used, counts[used]].sum(axis=1)
        return float(np.mean([_sandwich_criterion(total_info[m], total_meat[m], objective, index)
                              for m in range(len(members))]))

    dropped = []
    for _ in range(MAX_REPAIRS + 1):
        best = None
        for a in range(len(amplitudes)):
            allowed = safe[a]
            if not allowed.any():
                continue
            counts = _start(frequencies, allowed, budget, low_p, high_p)
            if counts is None:
                continue
            counts, current = _exchange(value, a, counts, allowed, duration, budget, low_p, high_p)
            if best is None or current < best[0]:
                best = (current, a, counts)
        if best is None:
            raise DesignError(f"no design fits: no candidate step is safe (the CoP within {margin:g} m of the base "
                              f"of support's edges) at amplitudes {list(amplitudes)} m with {low_p} periods within "
                              f"the {budget:g} s budget; give a longer budget, smaller amplitudes or a smaller "
                              "margin")
        current, a, counts = best
        if progress is not None:
            progress(done, total, "the steps' orders, each predicted as a whole")
        protocol, run_order, orders, unsafe, prediction = _order_design(
            members, frequencies, counts, amplitudes[a], order, noise, sample_rate, margin, objective, index, options)
        if unsafe is None or len(dropped) == MAX_REPAIRS or np.count_nonzero(safe[a]) == 1:
            break
        # Every order took the CoP past the margin: the step where the best one left it goes.
        safe[a, unsafe] = False
        dropped.append((float(frequencies[unsafe]), float(amplitudes[a])))
        if progress is not None:
            progress(done, total, f"the {frequencies[unsafe]:g} Hz step leaves the margin in every order: chosen "
                                  "again without it")
    chosen = orders[orders.chosen].iloc[0]
    freqs = list(protocol.frequencies)
    durations = list(np.diff(protocol.boundaries))
    boundaries = protocol.boundaries
    steps = pd.DataFrame({"frequency_hz": freqs, "periods": [int(counts[f]) for f in run_order],
                          "duration_s": durations, "start_s": boundaries[:-1],
                          "amplitude_m": float(amplitudes[a])})
    paper_value = _paper_value(value, frequencies, amplitudes, high_p)
    return Design(protocol, steps, objective, parameters, current, paper_value, time.perf_counter() - started,
                  candidates, infos, meat=meats, order=str(chosen.order), sequence_value=float(chosen.sequence_value),
                  sequence_safe=bool(chosen.safe), orders=orders, dropped=tuple(dropped), prediction=prediction)


def _arranged(n: int, order: str) -> list[int]:
    """The positions, in increasing frequency, of ``n`` steps in the order run."""
    up = list(range(n))
    if order == "increasing":
        return up
    if order == "decreasing":
        return up[::-1]
    if order == "up-down":
        return up[0::2] + up[1::2][::-1]
    down = up[::-1]
    return down[0::2] + down[1::2][::-1]  # down-up


def _covariance_criterion(cov: np.ndarray, undetermined: np.ndarray, truth: np.ndarray, objective: str,
                          parameters: tuple[int, ...]) -> float:
    """The design criterion of the gains' covariance [SI] (as [`criterion`][dipfit.design.criterion]
    of its inverse, relative to ``truth``); inf where a parameter named is undetermined."""
    index = list(parameters)
    if np.any(undetermined[index]):
        return np.inf
    return _covariance_value(cov[np.ix_(index, index)] / np.outer(truth[index], truth[index]), objective)


def _first_exit(run, margin: float, protocol: Protocol) -> int | None:
    """The step (its position in the protocol) in which the run's CoP first passes the margin, or
    first fails; None if it keeps it."""
    outside = _outside_margin(run, margin)
    if np.any(outside):
        t = float(run.time[np.argmax(outside)])
    elif not run.success:
        t = float(run.time[-1]) if len(run.time) else 0.0
    else:
        return None
    return int(np.clip(np.searchsorted(protocol.boundaries, t, side="right") - 1, 0, len(protocol.frequencies) - 1))


def _sequence(members, protocol: Protocol, noise, sample_rate, margin, objective, index, options):
    """The protocol run and predicted as a whole for each member of the prior: (criterion averaged
    over the members, safe for all, the subject's CoP extremes, the step the CoP first left the
    margin in, a note, the subject's prediction or None where it could not be made)."""
    values, safe, cop, exit_step, mine = [], True, (np.nan, np.nan), None, None
    for m, (member, member_gains) in enumerate(members):
        try:
            prediction = predict(member, protocol, gains=member_gains, noise=noise, sample_rate=sample_rate,
                                 shared=GAIN_NAMES, options=options)
        except DesignError as exc:  # the twin falls, or its fitted model is unstable on the sequence
            run = simulate(member, protocol, gains=member_gains, sample_rate=sample_rate,
                           substeps=_substeps(sample_rate))
            step = _first_exit(run, margin, protocol)
            return np.inf, False, cop if m else _inside_margin(run, margin)[1:], step, str(exc), mine
        mine = prediction if m == 0 else mine
        run = prediction.extra["run"]
        if prediction.extra["schedule_mismatch"] > MISSED_SECONDS:
            # The fit would not follow this sequence's take-over: its predicted precision is not the fit's.
            note = (f"the fit's take-over schedule follows a mode change of the twin only roughly, or misses it "
                    f"(their shares over {SCHEDULE_MISMATCH:g} apart for {prediction.extra['schedule_mismatch']:.1f} "
                    "s): the fit would not reproduce this order")
            ok, low, high = _inside_margin(run, margin)
            return np.inf, ok and safe, cop if m else (low, high), exit_step, note, mine
        ok, low, high = _inside_margin(run, margin)
        if m == 0:
            cop = (low, high)
        if not ok:
            safe = False
            exit_step = _first_exit(run, margin, protocol) if exit_step is None else exit_step
        cov, undetermined = prediction.extra["covariance"]
        values.append(_covariance_criterion(cov[:8, :8], undetermined[:8], member_gains.to_vector(), objective,
                                            index))
    return float(np.mean(values)), safe, cop, exit_step, "", mine


def _order_design(members, frequencies, counts, amplitude, order, noise, sample_rate, margin, objective, index,
                  options):
    """(the protocol in the best safe order, its steps' candidate indices in that order, a row per
    order tried, the step that left the margin in the best-valued order where none is safe, the
    subject's prediction of the protocol or None)."""
    used = [int(f) for f in np.flatnonzero(counts)]
    tried = ORDERS[1:] if order == "best" else (order,)
    rows, seen, protocols = [], set(), {}
    for name in tried:
        run_order = tuple(used[i] for i in _arranged(len(used), name))
        if run_order in seen:
            continue
        seen.add(run_order)
        freqs = tuple(float(frequencies[f]) for f in run_order)
        durations = [counts[f] / frequencies[f] for f in run_order]
        boundaries = tuple(np.concatenate([[0.0], np.cumsum(durations)]).tolist())
        protocol = Protocol("stepped", freqs, boundaries, float(amplitude))
        value, safe, cop, exit_step, note, prediction = _sequence(members, protocol, noise, sample_rate, margin,
                                                                  objective, index, options)
        protocols[name] = (protocol, run_order, exit_step, prediction)
        rows.append({"order": name, "frequencies_hz": " ".join(f"{f:g}" for f in freqs), "sequence_value": value,
                     "safe": safe, "cop_min_m": cop[0], "cop_max_m": cop[1], "chosen": False, "note": note})
    table = pd.DataFrame(rows)
    pool = table[table.safe] if table.safe.any() else table
    chosen = pool.sequence_value.idxmin() if np.isfinite(pool.sequence_value).any() else pool.index[0]
    table.loc[chosen, "chosen"] = True
    protocol, run_order, exit_step, prediction = protocols[table.order[chosen]]
    unsafe_step = None if table.safe.any() or exit_step is None else run_order[exit_step]
    return protocol, run_order, table, unsafe_step, prediction


def _paper_value(value, frequencies, amplitudes, high_p) -> float:
    """The criterion of the paper's protocol (10 periods of 0.10-0.65 Hz at 0.10 m) on the candidates."""
    if 0.10 not in amplitudes or high_p < 10:
        return np.nan
    a = list(amplitudes).index(0.10)
    counts = np.zeros(len(frequencies), int)
    for f, frequency in enumerate(frequencies):
        if any(abs(frequency - p) < 1e-9 for p in PAPER_FREQUENCIES):
            counts[f] = 10
    if np.count_nonzero(counts) != len(PAPER_FREQUENCIES):
        return np.nan
    return value(a, counts)


def _start(frequencies, allowed, budget, low_p, high_p) -> np.ndarray | None:
    """The starting design: the allowed frequencies with the same periods, as many as fit the budget
    (the highest frequencies first where even the fewest periods of all do not fit)."""
    counts = np.zeros(len(frequencies), int)
    order = [f for f in np.argsort(frequencies)[::-1] if allowed[f]]
    chosen = []
    for f in order:
        if sum(low_p / frequencies[g] for g in [*chosen, f]) <= budget:
            chosen.append(f)
    if not chosen:
        return None
    per = budget / sum(1 / frequencies[g] for g in chosen)
    for g in chosen:
        counts[g] = int(np.clip(np.floor(per), low_p, high_p))
    return counts


def _exchange(value, a, counts, allowed, duration, budget, low_p, high_p):
    """Best-improvement exchange over one-step and two-step changes of the periods."""
    current = value(a, counts)
    levels = np.arange(low_p, high_p + 1)
    choices = np.concatenate([[0], levels])
    for _ in range(200):
        spent = float(counts @ duration)
        best = (current, None)
        singles = []
        for f in np.flatnonzero(allowed):
            for p in choices:
                if p == counts[f]:
                    continue
                trial = counts.copy()
                trial[f] = p
                if trial @ duration <= budget + 1e-9:
                    singles.append((f, p))
                    v = value(a, trial)
                    if v < best[0] - 1e-12 * abs(best[0]):
                        best = (v, trial)
        # Pairs: one step shorter (or gone), another longer (or new), within the budget.
        for f in np.flatnonzero(allowed & (counts > 0)):
            for p in choices[choices < counts[f]]:
                freed = (counts[f] - p) * duration[f]
                for g in np.flatnonzero(allowed):
                    if g == f:
                        continue
                    room = budget - spent + freed
                    top = int(np.floor(room / duration[g] + 1e-9)) + counts[g]
                    q = min(top, high_p)
                    if q <= counts[g] or q < low_p:
                        continue
                    trial = counts.copy()
                    trial[f], trial[g] = p, q
                    v = value(a, trial)
                    if v < best[0] - 1e-12 * abs(best[0]):
                        best = (v, trial)
        if best[1] is None:
            break
        current, counts = best
    return counts, current



def write_design(loop: ClosedLoop, out, *, budget: float, objective: str = "A", parameters=None,
                 gains: Gains | None = None, frequencies=None, periods=(MIN_PERIODS, 20), amplitudes=DEFAULT_AMPLITUDES,
                 margin: float = DEFAULT_MARGIN,
                 noise: Noise | None = None, sample_rate: float = SAMPLE_RATE, prior: int = 1,
                 order: str = "best", progress=None) -> dict:
    """The optimal design of ``budget`` seconds and its predicted standard errors beside the paper's
    protocol's, written into the folder ``out`` (``dipfit design``).

    Writes ``DESIGN_FILES``: ``design.csv`` (a row per step: ``frequency_hz``, ``periods``,
    ``duration_s``, ``start_s``, ``amplitude_m``, ``offset_m``; ``dipfit simulate --protocol
    design.csv`` runs it), ``target.csv`` (``time_s``, ``target_m`` at the lab's rate, for the
    display software), ``predicted_se.csv`` (per gain: the truth, the pooled standard error of
    the design and of the paper's protocol, whole-trial fits with the gains shared, their flags
    and ratio), ``predicted_steps.csv`` (the design's per-step standard errors, the default
    whole-trial fit with gains per step), ``candidates.csv``, ``orders.csv`` (each order of the
    steps tried, predicted as a whole: ``Design.orders``) and ``summary.json``. The design is
    simulated as one sequence as well: ``summary.json``'s ``sequence_safe`` says whether the
    centre of pressure stays ``margin`` inside the base of support through its frequency jumps
    too (``sequence_cop_m``: its extremes), as each candidate did from standing.

    Parameters
    ----------
    loop : ClosedLoop
        The subject.
    out : str or Path
        An existing folder.
    budget, objective, parameters, gains, frequencies, periods, amplitudes, margin, noise, sample_rate, prior, order
        As [`optimal_design`][dipfit.design.optimal_design].
    progress : callable, optional
        ``progress(done, total, message)``.

    Returns
    -------
    dict
        The summary written to ``summary.json``.

    Raises
    ------
    DesignError
        As [`optimal_design`][dipfit.design.optimal_design] and [`predict`][dipfit.design.predict].
    """
    import json

    from dipfit.io.files import write_table

    out = Path(out)
    noise = noise or Noise()
    gains = gains or loop.gains
    design = optimal_design(loop, budget=budget, objective=objective, parameters=parameters, gains=gains,
                            frequencies=frequencies, periods=periods, amplitudes=amplitudes, margin=margin,
                            noise=noise, sample_rate=sample_rate, prior=prior, order=order, progress=progress)
    offset = loop.standing_target(gains)
    protocol = replace(design.protocol, offset=offset)
    steps = design.steps.assign(offset_m=offset)
    write_table(steps, out / "design.csv")
    time = np.arange(round(protocol.duration * sample_rate) + 1) / sample_rate
    write_table({"time_s": time, "target_m": protocol.target(time)[0]}, out / "target.csv", exact=("time_s",))
    if progress is not None:
        progress(0, 0, "predicted standard errors of the design and of the paper's protocol")
    # The candidates were each simulated from standing; the design was predicted as the sequence a
    # subject will stand through, frequency jumps included, when its order was chosen: its run is
    # judged against the same margin. Where that prediction could not be made, making it again
    # says why.
    prediction = design.prediction or predict(loop, protocol, gains=gains, noise=noise, sample_rate=sample_rate,
                                              shared=GAIN_NAMES)
    run = prediction.extra["run"]
    sequence_safe, *cop = _inside_margin(run, margin)
    mine = prediction.pooled()
    try:
        paper = predict(loop, stepped(), gains=gains, noise=noise, sample_rate=sample_rate, shared=GAIN_NAMES).pooled()
        paper_note = ""
    except DesignError as exc:  # the paper's protocol is not the design's: its twin may fall
        paper = mine.assign(se=np.nan, relative_se=np.nan)
        paper_note = str(exc)
    per_step = predict(loop, protocol, gains=gains, noise=noise, sample_rate=sample_rate)
    table = pd.DataFrame({"parameter": mine.parameter, "truth": mine.truth, "se_design": mine.se,
                          "relative_se_design": mine.relative_se, "se_paper": paper.se,
                          "relative_se_paper": paper.relative_se, "paper_over_design": paper.se / mine.se})
    write_table(table, out / "predicted_se.csv")
    write_table(per_step.table, out / "predicted_steps.csv")
    write_table(design.candidates, out / "candidates.csv")
    write_table(design.orders, out / "orders.csv")
    summary = {
        "budget_s": float(budget), "duration_s": float(protocol.duration),
        "paper_duration_s": float(stepped().duration),
        "objective": objective, "parameters": list(design.parameters), "criterion": design.value,
        "paper_criterion": design.paper_value, "amplitude_m": float(protocol.amplitude), "offset_m": float(offset),
        "margin_m": float(margin), "noise": noise.describe(), "sample_rate_hz": float(sample_rate),
        "prior_members": int(prior), "steps": len(design.steps), "seconds": design.seconds,
        "paper_note": paper_note, "order": design.order, "sequence_criterion": design.sequence_value,
        "dropped_steps": [{"frequency_hz": f, "amplitude_m": a} for f, a in design.dropped],
        "sequence_safe": sequence_safe, "sequence_cop_m": list(cop),
        "base_of_support_m": [float(run.heel), float(run.toe)],
        "paper_steps_unsafe_hz": [float(f) for f in design.candidates[
            (~design.candidates.safe) & np.isclose(design.candidates.amplitude_m, 0.10)
            & design.candidates.frequency_hz.isin(PAPER_FREQUENCIES)].frequency_hz],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n", encoding="utf-8")
    return summary
