"""The identification's entry point: [`fit`][dipfit.fitting.api.fit] a trial, get a
[`GainTable`][dipfit.fitting.api.GainTable].

How a trial is fitted (docs/fit.md gives the measurements behind each choice):

1. **The take-over schedule.** With the take-over strategy, the share of the head task handed to
   the hip, ``z``, is the controller's hidden state. The coordination seen in the measured angles
   says where it is (in-phase: the ankle strategy, z = 0; anti-phase: the hip, z = 1); between
   mode changes z follows the strategy's own dynamics
   ([`ShareSchedule`][dipfit.fitting.problem.ShareSchedule]).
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
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd

from dipfit._compile import evaluate
from dipfit._forking import background, fork_map
from dipfit._interrupt import watching
from dipfit._names import MAX_STARTS, PASSIVE
from dipfit.controller import GAIN_NAMES, ClosedLoop, Gains, GivenShare, Takeover
from dipfit.controller.passive import passive_by_name
from dipfit.errors import FitError, UsageError
from dipfit.fitting import nlp
from dipfit.fitting.problem import Bounds, Record, ShareSchedule, Step, estimate_schedule
from dipfit.fitting.statistics import (
    MAX_LOWBAND_EXCESS,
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
from dipfit.limits import require_fit_memory
from dipfit.model import DIP
from dipfit.progress import Progress, watched

__all__ = ["FitOptions", "FitResult", "GainTable", "fit", "fit_records", "fit_step", "parameter_bounds",
           "parameter_reference"]

IPOPT_STATUS = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged to the acceptable tolerance",
    "Maximum_Iterations_Exceeded": "stopped at the iteration limit without converging",
    "Restoration_Failed": "failed: Ipopt's restoration phase could not find a feasible point",
    "Infeasible_Problem_Detected": "failed: the continuity constraints could not be met",
    "Error_In_Step_Computation": "failed: numerical trouble in the step computation",
    "Invalid_Number_Detected": "failed: the model produced NaN or Inf (the body fell?)",
    "Maximum_CpuTime_Exceeded": "stopped at the time limit",
}
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Residual RMS [deg] below which a step's data count as noiseless: no motion capture resolves
#: joint angles this finely (0.1 mm of marker noise over a 0.5 m segment is 0.01 deg), so the
#: residual is the discretisation's, not a recording's noise, and its whiteness says nothing.
NOISELESS_SD_DEG = 0.005
#: Ipopt iterations of each attempt of FitOptions.damping but the last: a step whose Gauss-Newton
#: steps cycle at a small damping goes on with a larger one instead of spending the whole
#: FitOptions.max_iter there (a 54 kg twin's 0.10 Hz step: 100 iterations, 25 s, cycling at 1.0
#: before converging in 16 with 10; the usual step converges in 10-40).
ATTEMPT_ITERATIONS = 40
#: Seconds between two progress reports of the same solve.
REPORT_EVERY_S = 5.0
#: Iterations a solve usually takes (the estimate of the time left before it has its own).
TYPICAL_ITERATIONS = 15


class _reporting:
    """Context: Ipopt's iterations reported to ``progress`` every REPORT_EVERY_S seconds, with an
    estimate of the time left (from the time per iteration so far and TYPICAL_ITERATIONS)."""

    def __init__(self, progress: Progress | None, label: str, done: int, limit: int) -> None:
        self.progress, self.label, self.done, self.limit = progress, label, done, limit

    def __enter__(self):
        self.start = self.last = time.perf_counter()
        if self.progress is not None:
            nlp.iteration_report[0] = self._report
        return self

    def _report(self, count: int) -> None:
        now = time.perf_counter()
        if now - self.last < REPORT_EVERY_S:
            return
        self.last = now
        per_iteration = (now - self.start) / count
        done = count + self.done
        # Before the usual count, that count; past it, as many again as done so far (a solve that
        # has run n iterations is as likely to need n more as fewer), within the limits' bound:
        # the estimate grows with the iterations seen, never by a jump to the bound.
        expected = min(max(TYPICAL_ITERATIONS, 2 * done), self.limit)
        left = (f"about {max(expected - done, 0) * per_iteration:.0f} s left (at most "
                f"{max(self.limit - done, 0) * per_iteration:.0f} s: iteration limit {self.limit})")
        self.progress(0, 0, f"{self.label}: Ipopt iteration {done}, {now - self.start:.0f} s, {left}")

    def __exit__(self, *exc) -> None:
        nlp.iteration_report[0] = None





@dataclass(frozen=True)
class FitOptions:
    """How the NLP is solved and judged; every field has its unit or its reason.

    The termination: Ipopt stops at its "acceptable" level once the relative change of the cost
    stays below ``acceptable_obj_change_tol`` for ``acceptable_iter`` iterations with the
    constraints met to ``acceptable_constr_viol_tol``. With the Gauss-Newton Hessian the dual
    infeasibility only halves per iteration: the parameters move by less than 0.002 standard
    errors over the 20 further iterations that ``tol`` alone would take at 0.1 Hz (measured).
    """

    sharpness: float = 10.0
    """Sharpness of the smooth saturation inside the NLP [1/(N m)] (docs/controller.md)."""
    tol: float = 1e-8
    max_iter: int = 100
    """Ipopt iterations per attempt (FitOptions.damping)."""
    acceptable_tol: float = 1e-2
    acceptable_iter: int = 2
    acceptable_obj_change_tol: float = 1e-9
    acceptable_constr_viol_tol: float = 1e-8
    starts: int = 4
    """Space-filling starts within the bounds, tried (with both neighbours' estimates and the
    body's defaults) where a step fails, ends on a bound or disagrees with its neighbours; 0 to
    64."""
    further_starts: bool = True
    """Retry the steps that need it (above); False keeps each step's one start (a comparison of
    candidate models, where a wrong model's local minima do not change the choice)."""
    jobs: int = 1
    """Joblib workers for the further starts."""
    seed: int = 0
    """Seed of the space-filling starts."""
    min_explained: float = 0.5
    """A fit must explain this fraction of the angles' variance about their means."""
    max_lowband_excess: float = MAX_LOWBAND_EXCESS
    """Residual power at the target's time scale, in units of the noise's, above which a fit is
    ``Rejected_Model_Mismatch`` (statistics.lowband_excess)."""
    profile_events: bool = True
    """Estimate the time of each change of coordination mode (within its window) in the NLP."""
    ipopt: tuple = ()
    """Further Ipopt options as (name, value) pairs."""
    damping: tuple = (1.0, 10.0, 100.0)
    """Levenberg-Marquardt damping added to the Gauss-Newton Hessian on the velocities and scaled
    parameters (units of the scaled cost), tried in turn: a solve that does not converge within
    ``max_iter`` goes on from its last iterate with the next one. Without it the Gauss-Newton steps
    cycle where the smooth clamp bends the constraints sharply (a twin's 0.40 Hz step, CoP on the
    edge of the foot: 200 iterations without converging, against 26 with 1.0); a 0.10 Hz step of
    another seed cycled with 1.0 and converged in 17 iterations with 10. The optimum is the same."""

    def __post_init__(self) -> None:
        for name in ("sharpness", "tol", "acceptable_tol"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise FitError(f"FitOptions.{name} = {getattr(self, name)}: must be positive")
        if not self.damping or not all(np.isfinite(d) and d >= 0 for d in self.damping):
            raise FitError(f"FitOptions.damping = {self.damping}: give one or more non-negative numbers")
        for name in ("max_iter", "jobs", "acceptable_iter"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < (1 if name == "jobs" else 0):
                raise FitError(f"FitOptions.{name} = {getattr(self, name)}: must be a whole number")
        if int(self.starts) != self.starts or not 0 <= self.starts <= MAX_STARTS:
            raise FitError(f"FitOptions.starts = {self.starts}: give a whole number of starts from 0 to {MAX_STARTS}")

    def ipopt_options(self) -> tuple:
        """The Ipopt options of a solve: MUMPS settings, the termination fields, then ``ipopt``.

        Returns
        -------
        tuple of (str, value) pairs
            Sorted by name (hashable, so that equal options share one cached solver); the
            pairs of ``ipopt`` override the others.
        """
        # MUMPS with the AMD ordering and without its scalings: on the 43,600-sample whole trial
        # 3 times faster than QAMD with the default scalings (16 against 52 s, the same iterates).
        # No least-squares estimate of the constraints' first multipliers (constr_mult_init_max
        # 0: they start at zero): with the Gauss-Newton Hessian, which does not depend on them, a
        # full step's multipliers do not depend on where they started, so only the first
        # iterate's error measure changes; the estimate costs a factorisation of its own, 0.45 s
        # of the whole trial's 5.05 s solve (median of 4), with the same iterates to the last
        # digit there and in all twelve saturated steps of the reference subject (measured).
        options = {"mumps_pivot_order": 0, "mumps_permuting_scaling": 0, "mumps_scaling": 0,
                   "constr_mult_init_max": 0.0,
                   "tol": self.tol, "max_iter": int(self.max_iter), "acceptable_tol": self.acceptable_tol,
                   "acceptable_iter": int(self.acceptable_iter),
                   "acceptable_obj_change_tol": self.acceptable_obj_change_tol,
                   "acceptable_constr_viol_tol": self.acceptable_constr_viol_tol, **dict(self.ipopt)}
        return tuple(sorted(options.items()))


@dataclass
class FitResult:
    """The fit of one step. Failed steps have ``gains`` None and NaN standard errors,
    correlations and flags "failed"."""

    frequency: float
    success: bool
    status: str
    """Ipopt's return status, or Rejected_Poor_Fit / Rejected_Model_Mismatch /
    Rejected_Unstable_Step."""
    message: str
    gains: Gains | None
    se: np.ndarray
    """Standard errors of the parameters (``names``: the eight gains, then a nonlinear passive
    model's fitted fields), SI units (inf: undetermined); from [`fit`][dipfit.fitting.api.fit]
    and [`fit_step`][dipfit.fitting.api.fit_step], those of the ``ok`` parameters widened by the
    profile check (``extra["profile_widening"]``)."""
    correlation: np.ndarray
    """Correlation matrix of the parameters (``names`` x ``names``), within [-1, 1] (NaN where
    undefined)."""
    flags: dict
    """Per parameter: "ok", "at_bound", "not_identifiable" (or "failed")."""
    rmse_deg: tuple[float, float]
    cost: float
    """The NLP's scaled cost of the step, 1/2 sum((q - y) / 1e-3 rad)^2."""
    iterations: int
    seconds: float
    time: np.ndarray
    measured: np.ndarray
    fitted: np.ndarray
    """Fitted joint angles (N, 2) [rad]: the single-shooting trajectory of the fit."""
    noise_sd: float = float("nan")
    """Residual standard deviation [rad] (the noise estimate behind the standard errors)."""
    starts: int = 1
    starts_agreeing: int = 1
    """Converged starts whose estimate lies within one standard error of the best one."""
    aic: float = float("nan")
    bic: float = float("nan")
    whiteness_p: float = float("nan")
    """Ljung-Box p-value of the residuals (the smaller of the two joints')."""
    lowband_excess: float = float("nan")
    """Residual power at the target's time scale in units of the noise's (the larger joint's):
    about 1 for a right model."""
    share: np.ndarray | None = None
    """Take-over share z at each sample (None without the take-over)."""
    extra: dict = field(default_factory=dict)
    names: tuple = GAIN_NAMES
    """The parameters of ``se``, ``correlation`` and ``flags``: the loop's ``parameter_names``."""
    passive: dict = field(default_factory=dict)
    """A nonlinear passive model's fitted fields and their estimates [their units] (empty for the
    linear and Riener-Edrich models, whose passive parameters are the Gains')."""

    def vector(self) -> np.ndarray:
        """All estimated parameters in the order of ``names`` [SI] (NaN for a failed step).

        Returns
        -------
        numpy.ndarray
            The eight gains, then the passive model's fitted fields; shape (len(names),).
        """
        if not self.success or self.gains is None:
            return np.full(len(self.names), np.nan)
        return np.concatenate([self.gains.to_vector(), [self.passive[n] for n in self.names[8:]]])

    def to_row(self) -> dict:
        """One row of ``gains.csv``: the contracted columns, then success, message, the flags,
        starts, starts_agreeing, AIC, BIC, the whiteness p-value, the noise and the share.

        Returns
        -------
        dict
            Column name to value: the eight parameters [SI] and their standard errors (NaN for a
            failed step), ``rmse_ankle_deg`` and ``rmse_hip_deg`` [deg], ``cost``, ``status``,
            ``iterations``, ``seconds``, ``success``, ``message``, ``<name>_flag``, ``starts``,
            ``starts_agreeing``, ``aic``, ``bic``, ``whiteness_p``, ``lowband_excess``,
            ``noise_sd_deg`` [deg] and ``share_mean`` (NaN without the take-over); then, for a
            nonlinear passive model's fitted fields, ``<name>``, ``<name>_se`` and
            ``<name>_flag``.
        """
        ok = self.success and self.gains is not None
        values = self.vector()
        se = self.se if ok else np.full(len(self.names), np.nan)
        row = {"frequency_hz": self.frequency}
        row.update(dict(zip(GAIN_NAMES, values[:8], strict=True)))
        row.update({f"{n}_se": v for n, v in zip(GAIN_NAMES, se[:8], strict=True)})
        row.update({"rmse_ankle_deg": self.rmse_deg[0], "rmse_hip_deg": self.rmse_deg[1], "cost": self.cost,
                    "status": self.status, "iterations": self.iterations, "seconds": self.seconds,
                    "success": self.success, "message": self.message})
        row.update({f"{n}_flag": self.flags.get(n, "failed") if ok else "failed" for n in GAIN_NAMES})
        row.update({"starts": self.starts, "starts_agreeing": self.starts_agreeing, "aic": self.aic,
                    "bic": self.bic, "whiteness_p": self.whiteness_p, "lowband_excess": self.lowband_excess,
                    "noise_sd_deg": float(np.degrees(self.noise_sd)),
                    "share_mean": float(np.mean(self.share)) if self.share is not None else np.nan})
        for j, name in enumerate(self.names[8:], start=8):
            row.update({name: values[j], f"{name}_se": se[j],
                        f"{name}_flag": self.flags.get(name, "failed") if ok else "failed"})
        return row

    def __repr__(self) -> str:
        state = "ok" if self.success else f"FAILED ({self.status})"
        flagged = [n for n, f in self.flags.items() if f != "ok"] if self.success else []
        return (f"FitResult({self.frequency:.2f} Hz, {state}, rmse {self.rmse_deg[0]:.3f}/{self.rmse_deg[1]:.3f} deg"
                + (f", flagged {flagged}" if flagged else "") + ")")


class GainTable:
    """Per-step fits as a table (a row a step, the ``gains.csv`` columns) plus the results and the
    trial's own numbers (``mode``, ``schedule``, ``aic``, ``bic``, ``seconds``).

    Parameters
    ----------
    results : list of FitResult
        A result per step, in the order of the steps.
    mode : str
        ``"per-step"`` (default) or ``"whole-trial"``: how the results were fitted.
    schedule : ShareSchedule, optional
        The take-over schedule of the fit (None without the take-over).
    aic, bic : float
        The trial's information criteria (default NaN).
    seconds : float
        Wall time of the fit [s] (default NaN).
    bounds : Bounds, optional
        The bounds the fit used (drawn by [`plot`][dipfit.fitting.api.GainTable.plot]).
    notes : tuple of str
        What the fit had to say (e.g. why the whole-trial fit was not used).
    passive : str
        The passive model fitted (default ``"linear"``).
    """

    def __init__(self, results: list[FitResult], *, mode: str = "per-step", schedule: ShareSchedule | None = None,
                 aic: float = float("nan"), bic: float = float("nan"), seconds: float = float("nan"),
                 bounds: Bounds | None = None, notes: tuple = (), passive: str = "linear") -> None:
        self.results = list(results)
        self.mode, self.schedule, self.aic, self.bic, self.seconds = mode, schedule, aic, bic, seconds
        self.bounds, self.notes, self.passive = bounds, tuple(notes), passive

    def save(self, folder: str | Path) -> Path:
        """Write the fit's files into ``folder``, all or nothing, as ``dipfit fit --out`` does:
        ``gains.csv``, ``correlations.csv``, ``summary.json``, ``gains.png`` and a figure per step
        ([`dipfit.fitting.files`][dipfit.fitting.files], through
        [`output_folder`][dipfit.io.outputs.output_folder]).

        Parameters
        ----------
        folder
            The output folder; created if missing. Only files a previous dipfit run wrote there
            are replaced.

        Returns
        -------
        Path
            ``folder``.

        Raises
        ------
        OutputError
            If the folder cannot be written, or a file in the way is not dipfit's.
        """
        from dipfit.fitting.files import FIT_FILES, write_fit_files
        from dipfit.io.outputs import output_folder

        with output_folder(folder, produces=FIT_FILES, command="GainTable.save") as staging:
            write_fit_files(self, staging)
        return Path(folder)

    def to_dataframe(self) -> pd.DataFrame:
        """The table of ``gains.csv``.

        Returns
        -------
        pandas.DataFrame
            A row per step: [`FitResult.to_row`][dipfit.fitting.api.FitResult.to_row].
        """
        return pd.DataFrame([r.to_row() for r in self.results])

    def correlations(self) -> pd.DataFrame:
        """Tidy correlations: frequency_hz, parameter_a, parameter_b, correlation (NaN for failed steps).

        Returns
        -------
        pandas.DataFrame
            64 rows per step, one per ordered pair of parameters (GAIN_NAMES; more with a
            nonlinear passive model's fitted fields).
        """
        rows = []
        for r in self.results:
            for i, a in enumerate(r.names):
                for j, b in enumerate(r.names):
                    rows.append({"frequency_hz": r.frequency, "parameter_a": a, "parameter_b": b,
                                 "correlation": r.correlation[i, j] if r.success else np.nan})
        return pd.DataFrame(rows)

    @property
    def all_failed(self) -> bool:
        return not any(r.success for r in self.results)

    def plot(self, *, truth: Gains | None = None, ax=None) -> np.ndarray:
        """Gains against frequency with standard errors, the bounds, the truth when known, gaps at
        failed steps and flagged parameters marked; returns the matplotlib axes (2 x 2).

        Parameters
        ----------
        truth : Gains, optional
            The generating gains of a twin experiment, drawn dashed.
        ax : array of matplotlib.axes.Axes (2, 2), optional
            Axes to draw on (kp, kd, stiffness, damping); default a new figure.

        Returns
        -------
        numpy.ndarray of matplotlib.axes.Axes (2, 2)
            The axes; ``ax`` itself when given.
        """
        from dipfit.plots import gains_figure

        fig = gains_figure(self.to_dataframe(), bounds=self.bounds, truth=truth, axes=ax)
        return np.array(fig.axes).reshape(2, 2) if ax is None else ax

    def __len__(self) -> int:
        return len(self.results)

    def __repr__(self) -> str:
        ok = sum(r.success for r in self.results)
        joints = "" if self.passive == "linear" else f", {self.passive} passive joints"
        return (f"GainTable({len(self.results)} steps, {ok} fitted, mode {self.mode}{joints}, AIC {self.aic:.1f}, "
                f"{self.seconds:.1f} s)")

    def _repr_html_(self) -> str:
        columns = ["frequency_hz", *GAIN_NAMES, "status"]
        return self.to_dataframe()[columns].to_html(index=False, float_format=lambda v: f"{v:.4g}")


# -- the solves -------------------------------------------------------------------------------
@dataclass
class _Solved:
    status: str
    cost: float
    w: np.ndarray
    iterations: int
    start: int


class _Problem:
    """Records, their inputs and the solver, set up once per set of records."""

    def __init__(self, loop: ClosedLoop, records: list[Record], schedule: ShareSchedule | None, shared: tuple,
                 bounds: Bounds, options: FitOptions, p_ref: np.ndarray, timed_events: bool = True) -> None:
        self.loop, self.records, self.schedule = loop, records, schedule
        self.shared, self.bounds, self.options, self.p_ref = tuple(shared), bounds, options, p_ref
        offsets = np.cumsum([0] + [len(r.steps) for r in records])[:-1].tolist()
        self.step_offsets = offsets
        self.n_steps = sum(len(r.steps) for r in records)
        dts = {r.dt for r in records}
        if len(dts) > 1:
            raise FitError(f"records sampled at different rates {sorted(dts)} s cannot be fitted together; resample")
        self.dt = dts.pop()
        self.events, self.event_index = _event_specs(records, schedule, self.dt) if timed_events else ((), ())
        self.layout, runs = nlp.layout(records, offsets, self.n_steps, self.shared, len(self.events), len(p_ref))
        self._runs = runs
        self._solvers: dict[float, object] = {}
        #: Where long solves report their iterations, and what they are called there.
        self.progress: Progress | None = None
        self.label = (f"{records[0].steps[0].frequency:.2f} Hz" if self.n_steps == 1 else
                      f"{self.n_steps} steps, {sum(r.n for r in records)} samples")
        self.set_schedule(schedule)
        lower, upper = parameter_bounds(loop, bounds)
        lower, upper = lower / p_ref, upper / p_ref
        self.lbw, self.ubw = np.full(self.layout.size, -np.inf), np.full(self.layout.size, np.inf)
        for k in range(self.n_steps):
            self.lbw[self.layout.params[k]], self.ubw[self.layout.params[k]] = lower, upper
        self.lbw[self.layout.events], self.ubw[self.layout.events] = 0.0, 1.0
        self.lower, self.upper = lower, upper

    def set_schedule(self, schedule: ShareSchedule | None) -> None:
        self.schedule = schedule
        self.inputs = [r.stage_inputs(schedule) for r in self.records]
        self.data = np.concatenate([nlp.record_data(r, u) for r, u in zip(self.records, self.inputs, strict=True)])

    def initial_w(self, s_per_step: np.ndarray, nodes: list[np.ndarray] | None = None) -> np.ndarray:
        w = np.zeros(self.layout.size)
        for k in range(self.n_steps):  # shared entries: the mean over steps
            w[self.layout.params[k]] = np.clip(s_per_step[k], self.lower, self.upper)
        for j in self.shared:
            w[self.layout.params[0, j]] = np.clip(np.mean(s_per_step[:, j]), self.lower[j], self.upper[j])
        for b, record in enumerate(self.records):
            seeds = nlp.seed_nodes(record) if nodes is None or nodes[b] is None else nodes[b]
            w[self.layout.node_slice(b)] = seeds.ravel(order="F")
        for spec, e, index in zip(self.events, self.event_index, self.layout.events, strict=True):
            start = self.records[spec.record].time[0] + spec.start
            w[index] = np.clip((self.schedule.events[e].time - start) / spec.length, 0.0, 1.0)
        return w

    def schedule_of(self, w: np.ndarray) -> ShareSchedule | None:
        """The schedule with the event times of a solution."""
        schedule = self.schedule
        for spec, e, index in zip(self.events, self.event_index, self.layout.events, strict=True):
            start = self.records[spec.record].time[0] + spec.start
            schedule = schedule.with_time(e, start + w[index] * spec.length)
        return schedule

    def attempt_limits(self) -> tuple[int, ...]:
        """Ipopt's iteration limit for each attempt of FitOptions.damping: ATTEMPT_ITERATIONS
        (at most FitOptions.max_iter) for all but the last, which has max_iter; an ``ipopt``
        max_iter of the options is every attempt's."""
        given = dict(self.options.ipopt).get("max_iter")
        last = int(given if given is not None else self.options.max_iter)
        early = last if given is not None else min(last, ATTEMPT_ITERATIONS)
        return tuple([early] * (len(self.options.damping) - 1) + [last])

    def solver(self, damping: float, max_iter: int | None = None):
        """The Ipopt solver with this Levenberg-Marquardt damping and iteration limit (built once)."""
        key = (damping, max_iter)
        if key not in self._solvers:
            options = dict(self.options.ipopt_options())
            if max_iter is not None:
                options["max_iter"] = int(max_iter)
            self._solvers[key] = nlp.solver(self.loop, self.dt, tuple(self.p_ref), self.layout.sizes, self._runs,
                                            self.n_steps, self.shared, tuple(sorted(options.items())), self.events,
                                            damping)
        return self._solvers[key]

    def solve(self, w0: np.ndarray, start: int = 0, progress: Progress | None = None) -> _Solved:
        """Solve from w0 with the first damping of FitOptions.damping; where that does not converge,
        go on from where it stopped with the next, larger one (Levenberg-Marquardt's remedy).
        ``progress`` (or the problem's own) hears of the iterations every few seconds."""
        iterations, best, w = 0, None, w0
        progress = progress or self.progress
        limits = self.attempt_limits()
        for damping, attempt_limit in zip(self.options.damping, limits, strict=True):
            solver = self.solver(damping, attempt_limit)
            limit = sum(limits)
            with watching() as interrupted, _reporting(progress, self.label, iterations, limit):
                solution = solver(x0=w, lbx=self.lbw, ubx=self.ubw, lbg=0, ubg=0, p=self.data)
            interrupted.reraise()  # Ipopt swallows Ctrl-C: re-raise it (dipfit._interrupt)
            stats = solver.stats()
            iterations += int(stats["iter_count"])
            w = np.clip(np.array(solution["x"]).ravel(), self.lbw, self.ubw)  # Ipopt may overstep relaxed bounds
            best = _Solved(stats["return_status"], float(solution["f"]), w, iterations, start)
            if best.status in SUCCESS_STATUSES or not np.all(np.isfinite(w)):
                break
        return best

    def params_of(self, w: np.ndarray) -> np.ndarray:
        """(n_steps, n_params) scaled parameters of a solution."""
        return w[self.layout.params]

    def nodes_of(self, w: np.ndarray, b: int) -> np.ndarray:
        return w[self.layout.node_slice(b)].reshape(nlp.NX, self.records[b].n, order="F")


#: Intervals after an event's window whose share still moves with its time: this many time
#: constants (exp(-8) = 3e-4 of the change is left).
EVENT_TAIL = 8.0


def _event_specs(records: list[Record], schedule: ShareSchedule | None, dt: float):
    """(EventSpec per timed event, the schedule's index of each): the events whose window lies in
    a record; overlapping ones keep the first and leave the others where they are."""
    if schedule is None or not schedule.events:
        return (), ()
    specs, indices, taken = [], [], []
    for e, event in enumerate(schedule.events):
        for b, record in enumerate(records):
            t0, t1 = record.time[0], record.time[-1]
            low, high = max(event.window[0], t0), min(event.window[1], t1)
            if high <= low:
                continue
            tau = schedule.rise_time if event.kind == "rise" else schedule.decay_time
            first = int(np.clip(np.floor((low - t0) / dt) - 2, 0, record.n - 2))
            end = int(np.clip(np.ceil((high + EVENT_TAIL * tau - t0) / dt) + 1, first + 1, record.n - 1))
            if any(b == tb and first < te and end > tf for tb, tf, te in taken):
                continue
            others = replace(schedule, events=tuple(x for i, x in enumerate(schedule.events) if i != e))
            before = float(others.share(np.array([low]))[0])
            specs.append(nlp.EventSpec(b, first, end, event.kind, before, tau, schedule.onset_width,
                                       float(low - t0), float(high - low)))
            indices.append(e)
            taken.append((b, first, end))
            break
    return tuple(specs), tuple(indices)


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


def _assess(problem: _Problem, solved: _Solved, seconds: float, starts: int, agreeing: int) -> list[FitResult]:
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
    jac_rows, residuals, fits = [], [], []
    for b, record in enumerate(problem.records):
        nodes = problem.nodes_of(solved.w, b)
        steps = range(problem.step_offsets[b], problem.step_offsets[b] + len(record.steps))
        s_record = s_all[list(steps)]
        jac = np.zeros((2 * record.n, n_unknowns))
        if finite:
            mine = [e for e, spec in enumerate(problem.events) if spec.record == b]
            local = nlp.sensitivity(problem.loop, record, problem.inputs[b], nodes, s_record, tuple(p_ref),
                                    events=tuple(problem.events[e] for e in mine),
                                    u=tuple(solved.w[lay.events[e]] for e in mine))
            jac[:, nlp.NX * b : nlp.NX * (b + 1)] = local[:, : nlp.NX]
            for kk, k in enumerate(steps):
                for j in range(npar):  # d/dp = d/ds / p_ref; shared entries sum over the steps
                    jac[:, n_x0 + lay.params[k, j]] += local[:, nlp.NX + npar * kk + j] / p_ref[j]
            for c, e in enumerate(mine):  # d/dt_e = d/du / window length
                column = nlp.NX + npar * len(record.steps) + c
                jac[:, n_x0 + lay.events[e]] = local[:, column] / problem.events[e].length
        jac_rows.append(jac)
        residuals.append((nodes[0:2].T - record.q).ravel())
        fits.append((record, nodes))
    jacobian, residual = np.vstack(jac_rows), np.concatenate(residuals)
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
                    flags[name] = "at_bound"
                elif (undetermined[index[j]] or coupled[index[j]] or not np.isfinite(se[j])
                      or se[j] > MAX_RELATIVE_SE * abs(estimate[j])):
                    flags[name] = "not_identifiable"
                else:
                    flags[name] = "ok"
            n_free = int(np.sum(~at_bound[np.unique(index)])) + nlp.NX  # own parameters and x0
            aic, bic = information_criteria(rss, error.size, n_free)
            status, message = solved.status, IPOPT_STATUS.get(solved.status, solved.status)
            success = converged and finite
            noiseless = bool(np.max(rmse) < np.radians(NOISELESS_SD_DEG)) if finite else False
            # The real cause first: a model that misses the data (poor fit, residuals not white)
            # before the step size its fitted gains would need.
            if success and explained < options.min_explained:
                success, status = False, "Rejected_Poor_Fit"
                message = (f"rejected: the fitted model explains {100 * max(explained, 0):.0f} % of the angles' "
                           f"variance (at least {100 * options.min_explained:.0f} % needed)")
            elif success and not noiseless and not excess <= options.max_lowband_excess:
                success, status = False, "Rejected_Model_Mismatch"
                message = (f"rejected: the residuals are not white: {excess:.1f} times the noise's power at the "
                           f"target's time scale (at most {options.max_lowband_excess:g}; Ljung-Box p = "
                           f"{whiteness:.2g}): the model misses part of the dynamics (the saturation or the strategy?)")
            unstable = _unstable_discretisation(problem, b, nodes, sel, estimate) if success else None
            if unstable is not None:
                # The fit's model is one RK4 step a sample: where it amplifies a decaying mode of
                # the fitted loop, the gains describe the step's artefact, not the body.
                success, status = False, "Rejected_Unstable_Step"
                message = (f"rejected: {unstable}; resample the trial to at least "
                           f"{np.ceil(1.2 / unstable.largest_step / 10) * 10:.0f} Hz (Trial.resampled)")
            elif success and noiseless:
                message = (f"{message}; noiseless data: no whiteness test (the fit's error is "
                           f"{np.degrees(np.max(rmse)):.2g} deg)")
            share = record.stage_inputs(problem.schedule)[:, 4] if problem.schedule is not None else None
            results.append(FitResult(
                frequency=step.frequency, success=success, status=status, message=message,
                gains=Gains.from_vector(estimate[:8]) if success else None,
                se=se if success else np.full(npar, np.nan),
                correlation=correlation_of(cov_p) if success else np.full((npar, npar), np.nan),
                flags=flags if success else dict.fromkeys(names, "failed"),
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
            ))
    return results


def _unstable_discretisation(problem: _Problem, b: int, nodes: np.ndarray, sel: np.ndarray, estimate: np.ndarray):
    """[`stiff_mode`][dipfit.simulation.stiff_mode] of the fitted loop along a step's fitted nodes
    (every STIFFNESS_STRIDE_S), with the NLP's step: one RK4 step of the record's interval."""
    from dipfit.simulation import STIFFNESS_STRIDE_S, stiff_mode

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


def _probe_angles(loop: ClosedLoop, record: Record, inputs: np.ndarray, x0: np.ndarray, s: np.ndarray,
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


def _profile_checked(loop: ClosedLoop, step: Step, result: FitResult, *, x0_free: bool) -> FitResult:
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


def _profile_checked_all(loop: ClosedLoop, steps: list[Step], results: list[FitResult],
                         x0_free: list[bool]) -> list[FitResult]:
    """``_profile_checked`` of every step, shared by this
    process and forked ones (one a core, ``dipfit._forking``), balanced by the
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
    shared = set(result.extra.get("shared", ()))
    own = [j for j, name in enumerate(names)
           if result.flags[name] != "at_bound" and name not in shared and np.isfinite(result.se[j])]
    n_x0 = nlp.NX if x0_free else 0
    jac = nlp.sensitivity(loop, record, inputs, nodes, s[None, :], tuple(p_ref))
    columns = list(range(n_x0)) + [nlp.NX + j for j in own]
    se = np.concatenate([np.full(n_x0, np.nan), result.se[own] / p_ref[own]])
    probed = np.array([False] * n_x0 + [result.flags[names[j]] == "ok" for j in own])

    def residual_of(delta: np.ndarray) -> np.ndarray:
        runs = delta.shape[1]
        x0 = np.repeat(nodes[:, :1], runs, axis=1) + (delta[:n_x0] if x0_free else 0.0)
        scaled = np.repeat(s[:, None], runs, axis=1)
        scaled[own] += delta[n_x0:]
        angles = _probe_angles(loop, record, inputs, x0, scaled, tuple(p_ref))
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
                flags[names[j]] = "not_identifiable"
    return {"se": se_out, "flags": flags,
            "extra": {**result.extra, "profile_widening": widening_out, "profile_ratio": ratio_out,
                      "quadratic_se": result.se.copy()}}


def _agreeing(best: np.ndarray, candidates: list[np.ndarray], se_scaled: np.ndarray) -> int:
    """How many candidate solutions lie within one standard error (or 1 %) of the best one."""
    tolerance = np.where(np.isfinite(se_scaled), np.maximum(se_scaled, 0.01 * np.abs(best)), 0.01 * np.abs(best))
    return int(sum(np.all(np.abs(c - best) <= tolerance) for c in candidates))


def _solve_from(problem: _Problem, starts: list[np.ndarray], nodes=None, progress=None) -> tuple[_Solved, list]:
    """Solve from each start (scaled parameters per step, (n_steps, n_params)); the lowest converged
    cost wins. Returns (best, the converged parameter vectors)."""
    best, converged = None, []
    for k, s0 in enumerate(starts):
        solved = problem.solve(problem.initial_w(s0, nodes), start=k)
        if solved.status in SUCCESS_STATUSES:
            converged.append(problem.params_of(solved.w))
        ok = solved.status in SUCCESS_STATUSES
        if best is None or (ok and (best.status not in SUCCESS_STATUSES or solved.cost < best.cost)):
            best = solved
    return best, converged


def fit_records(loop: ClosedLoop, records: list[Record], *, schedule: ShareSchedule | None = None,
                shared=(), bounds: Bounds | None = None, options: FitOptions | None = None,
                starts: list[np.ndarray] | None = None, nodes=None, timed_events: bool = True,
                progress: Progress | None = None) -> tuple[list[FitResult], _Problem, _Solved]:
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
    problem : _Problem
        The NLP as set up (layout, inputs, solvers).
    solved : _Solved
        The best solve: Ipopt's status, the cost, the solution vector, the iterations.

    Raises
    ------
    FitError
        If a name in ``shared`` is not a parameter, or the records are sampled at different
        rates.
    """
    options = options or FitOptions()
    body = loop.dip.body
    bounds = bounds or Bounds.physiological(body, loop.dip.gravity)
    names = loop.parameter_names
    unknown = [name for name in shared if name not in names]
    if unknown:
        raise FitError(f"shared: unknown parameters {unknown}; the parameters are {', '.join(names)}")
    shared_index = _shared_index(loop, shared)
    p_ref = parameter_reference(loop)
    start_time = time.perf_counter()
    problem = _Problem(loop, records, schedule, shared_index, bounds, options, p_ref, timed_events)
    problem.progress = progress
    n_steps = problem.n_steps
    starts = [np.tile(p_ref, (n_steps, 1))] if starts is None else starts
    scaled = [_full_start(loop, s, n_steps) / p_ref for s in starts]
    best, converged = _solve_from(problem, scaled, nodes, progress)
    results = _assess(problem, best, time.perf_counter() - start_time, len(scaled), 1)
    if converged and results[0].success:
        se = np.array([r.se / p_ref for r in results])
        agreeing = _agreeing(problem.params_of(best.w).ravel(), [c.ravel() for c in converged], se.ravel())
        for r in results:
            r.starts_agreeing = agreeing
    elif not converged:
        for r in results:
            r.starts_agreeing = 0
    return results, problem, best


def _shared_index(loop: ClosedLoop, shared) -> tuple[int, ...]:
    """Indices in the loop's parameter names of the parameters common to all steps: ``shared``
    and a nonlinear passive model's fitted fields."""
    names = loop.parameter_names
    return tuple(sorted({names.index(name) for name in (*shared, *loop.passive.FITTED)}))


def parameter_reference(loop: ClosedLoop) -> np.ndarray:
    """The scale of each of the loop's parameters in the NLP [SI]: the body's default gains, then
    a nonlinear passive model's fitted fields at their class defaults (1 where that is 0).

    Parameters
    ----------
    loop : ClosedLoop
        The loop to fit.

    Returns
    -------
    numpy.ndarray
        Shape (loop.n_params,), in the order of ``loop.parameter_names``.
    """
    gains = Gains.default_for(loop.dip.body, gravity=loop.dip.gravity).to_vector()
    defaults = type(loop.passive)().fitted_values()
    return np.concatenate([gains, np.where(np.abs(defaults) > 0, np.abs(defaults), 1.0)])


def parameter_bounds(loop: ClosedLoop, bounds: Bounds) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of all the loop's parameters [SI]: ``bounds`` for the eight gains,
    the passive model's ``PARAMETERS`` bounds for its fitted fields.

    Parameters
    ----------
    loop : ClosedLoop
        The loop to fit.
    bounds : Bounds
        The gains' bounds.

    Returns
    -------
    lower, upper : numpy.ndarray
        Shape (loop.n_params,) each.
    """
    extra = loop.passive.fitted_parameters()
    return (np.concatenate([np.asarray(bounds.lower, float), [p.lower for p in extra]]),
            np.concatenate([np.asarray(bounds.upper, float), [p.upper for p in extra]]))


def _full_start(loop: ClosedLoop, start, n_steps: int) -> np.ndarray:
    """A start (n_steps, n_params) [SI] from one of 8 gains per step (the passive model's own
    fitted fields appended) or of all the loop's parameters."""
    start = np.atleast_2d(np.asarray(start, float))
    return np.array([loop.complete(row) for row in start]).reshape(n_steps, loop.n_params)


def _needs_starts(result: FitResult, neighbours: list[FitResult]) -> bool:
    """A step gets further starts when it failed, ends on a bound, or disagrees with both
    converged neighbours by more than four standard errors in two or more parameters (the eight
    gains: a passive model's fitted fields, shared in the whole trial, may rest on a bound).
    A step whose discretisation is unstable does not: the sampling rate, not the start, is wrong."""
    if result.status == "Rejected_Unstable_Step":
        return False
    if not result.success or "at_bound" in [result.flags[n] for n in GAIN_NAMES]:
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


def _refit_step(loop: ClosedLoop, step: Step, schedule, bounds: Bounds, options: FitOptions, p_ref: np.ndarray,
                current: FitResult, candidates: list[np.ndarray], progress: Progress | None = None) -> FitResult:
    """A step refitted from further starts (SI), in turn, keeping the lowest converged cost; it
    stops as soon as another start reaches the best solution again (within one standard error).
    ``progress`` hears of each start (as a note) and of each solve's iterations."""
    started = time.perf_counter()
    problem = _Problem(loop, [Record.of_step(step, schedule)], schedule, (), bounds, options, p_ref)
    best, agreeing, tried, iterations = current, 1 if current.success else 0, 0, current.iterations
    for number, start in enumerate(candidates, start=1):
        if progress is not None:
            progress(0, 0, f"{step.frequency:.2f} Hz: further start {number} of at most {len(candidates)}, "
                           f"{time.perf_counter() - started:.0f} s")
        problem.label = f"{step.frequency:.2f} Hz, start {number}/{len(candidates)}"
        solved = problem.solve(problem.initial_w(np.asarray(start, float)[None, :] / p_ref), progress=progress)
        tried += 1
        iterations += solved.iterations
        if solved.status not in SUCCESS_STATUSES:
            continue
        candidate = _assess(problem, solved, 0.0, 1, 1)[0]
        if not candidate.success:
            continue
        if best.success and _agreeing(best.vector() / p_ref, [candidate.vector() / p_ref], best.se / p_ref):
            agreeing += 1
            break  # found again from elsewhere: the best solution stands
        if not best.success or candidate.cost < best.cost:
            best, agreeing = candidate, 1
    best.starts = current.starts + tried
    best.starts_agreeing = agreeing
    best.iterations = iterations
    best.seconds = current.seconds + time.perf_counter() - started
    return best


def _refit_job(args):
    """_refit_step in a joblib worker (the loop rebuilt from its description)."""
    loop_spec, step, schedule, bounds, options, p_ref, current, candidates = args
    return _refit_step(_loop_from_spec(loop_spec), step, schedule, bounds, options, p_ref, current, candidates)


def _loop_spec(loop: ClosedLoop) -> dict:
    base = loop.strategy.base if isinstance(loop.strategy, GivenShare) else loop.strategy
    return {"body": loop.dip.body.to_dict(), "gravity": loop.dip.gravity, "saturation": loop.saturation,
            "strategy": base if loop.saturation else "takeover", "sharpness": loop.sharpness,
            "bos": loop.bos, "gains": loop.gains.to_vector().tolist(), "passive": loop.passive}


def _loop_from_spec(spec: dict) -> ClosedLoop:
    from dipfit.anthropometrics import Body

    dip = DIP(Body.from_dict(spec["body"]), gravity=spec["gravity"])
    return ClosedLoop(dip, Gains.from_vector(spec["gains"]), saturation=spec["saturation"], strategy=spec["strategy"],
                      sharpness=spec["sharpness"], bos=spec["bos"], memory="input", passive=spec["passive"])


def _neighbours(results: list[FitResult], k: int) -> list[FitResult | None]:
    """Step k's neighbours in the chain: the one before and the one after (None at an end)."""
    return [results[k - 1] if k > 0 else None, results[k + 1] if k + 1 < len(results) else None]


def _needing_starts(results: list[FitResult]) -> list[int]:
    """The steps that need further starts (``_needs_starts``)."""
    return [k for k in range(len(results)) if _needs_starts(results[k], _neighbours(results, k))]


def _with_more_starts(loop, steps, results, schedule, bounds, options, p_ref, progress) -> list[FitResult]:
    """Re-fit the steps that need it from further starts (_refit_step); keep each step's best."""
    todo = _needing_starts(results)
    if not todo:
        return results
    if progress is not None:
        progress(0, len(todo), f"further starts for {len(todo)} step(s): "
                               + ", ".join(f"{steps[k].frequency:.2f} Hz" for k in todo))
    jobs = []
    for k in todo:
        candidates = _further_starts([], results[k], _neighbours(results, k), p_ref, parameter_bounds(loop, bounds),
                                     options, k)
        jobs.append((steps[k], results[k], candidates))
    if options.jobs > 1:
        from joblib import Parallel, delayed

        spec = _loop_spec(loop)
        redone = Parallel(n_jobs=options.jobs)(
            delayed(_refit_job)((spec, step, schedule, bounds, options, p_ref, current, candidates))
            for step, current, candidates in jobs)
    else:
        redone = []
        for number, (step, current, candidates) in enumerate(jobs, start=1):
            redone.append(_refit_step(loop, step, schedule, bounds, options, p_ref, current, candidates, progress))
            if progress is not None:
                r = redone[-1]
                progress(number, len(jobs), f"further starts, {r.frequency:.2f} Hz: {r.starts} starts, "
                                            f"{r.starts_agreeing} agreeing, {'ok' if r.success else r.status}")
    for k, new in zip(todo, redone, strict=True):
        results[k] = new
    return results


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
    """[`fit`][dipfit.fitting.api.fit] with its progress callback resolved."""
    from pathlib import Path

    from dipfit.io.trial import Trial, read_trial

    options = options or FitOptions()
    if mode not in ("auto", "whole-trial", "per-step"):
        raise FitError(f"mode = {mode!r}: choose 'whole-trial', 'per-step' or 'auto'")
    if isinstance(passive, str):
        passive = passive_by_name(passive)  # an unknown name: one line, before the trial is read
    if isinstance(trial, (str, Path)):
        trial = read_trial(trial)  # a path: read and check it first
    elif not isinstance(trial, Trial):
        raise UsageError(f"fit needs a Trial (dp.read_trial(path)) or a trial's path, got a {type(trial).__name__}")
    started = time.perf_counter()
    body = trial.body
    loop = _fitting_loop(body, saturation=saturation, strategy=strategy, bos=bos, options=options, passive=passive)
    bounds = bounds or Bounds.physiological(body)
    p_ref = parameter_reference(loop)
    step_list = trial.fit_steps(steps)
    if not step_list:
        raise FitError(f"{trial.path}: no step to fit")
    schedule = None
    if _has_takeover(loop):
        takeover = loop.strategy.base
        schedule = estimate_schedule(trial.time, trial.data[["ankle_rad", "hip_rad"]].to_numpy(),
                                     trial.data.frequency_hz.to_numpy(), rise_time=takeover.rise_time,
                                     decay_time=takeover.decay_time)
    notes = []
    continuous = True
    try:
        Record.of_steps(step_list)
    except FitError as exc:
        continuous = False
        if mode == "whole-trial":
            raise FitError(f"{trial.path}: {exc}") from None
        notes.append(str(exc))
    whole = mode == "whole-trial" or (mode == "auto" and continuous and len(step_list) > 1)
    require_fit_memory(step_list, str(trial.path), joint=whole, rate=trial.sampling_rate)
    if shared is None:
        shared = () if loop.passive.linear or not whole else PASSIVE
    if shared and not whole:
        raise FitError(f"shared parameters {list(shared)} need the whole-trial mode (a continuous record)")

    # 0. Without a take-over schedule (no mode change to time step after step) and nothing shared,
    # the whole trial is first solved from the body's defaults, its nodes seeded by the data. Where
    # every step of it comes out clean, that is the answer, without the per-step fits below.
    if whole and schedule is None and not shared:
        table = _whole_first(loop, step_list, bounds, options, progress, started, notes)
        if table is not None:
            return table

    # 1. Per-step fits, each from its predecessor's estimate (or the defaults). Without a take-over
    # schedule the steps share nothing but that start: the later part of the chain runs in a forked
    # process beside the earlier one, from the defaults (measured on the 43,600-sample twin). The
    # parent first builds the whole trial's solver (fit_records finds it cached), so it fits fewer
    # steps than the child.
    split = _chain_split(step_list, head_start=BUILD_SHARE if whole else 0.0) if schedule is None else None
    with background(lambda: _step_chain(loop, step_list[split:], None, bounds, options, None, split,
                                        len(step_list))[0]) if split else contextlib.nullcontext() as job:
        if job is None:
            results, schedule = _step_chain(loop, step_list, schedule, bounds, options, progress, 0, len(step_list))
        else:
            if whole:
                prebuilt = _Problem(loop, [Record.of_steps(step_list)], None, _shared_index(loop, shared), bounds,
                                    options, parameter_reference(loop))
                prebuilt.solver(options.damping[0], prebuilt.attempt_limits()[0])
            results, _ = _step_chain(loop, step_list[:split], None, bounds, options, progress, 0, len(step_list))
            later = job.result()
            for k, r in enumerate(later, start=split):
                _report_step(progress, k, len(step_list), r)
            results = results + later
    if options.further_starts:
        results = _with_more_starts(loop, step_list, results, schedule, bounds, options, p_ref, progress)
    schedule = _timed_schedule(schedule, step_list, results)

    def per_step_table(why: str | None = None) -> GainTable:
        """The per-step fits as the trial's table; ``why`` (a note, also reported) if whole-trial was due."""
        if why is not None:
            notes.append(why)
            if progress is not None:
                progress(len(step_list), len(step_list), why)
        aic, bic = _trial_criteria(results)
        checked = _profile_checked_all(loop, step_list, results, [True] * len(results))
        return GainTable(checked, mode="per-step", schedule=schedule, aic=aic, bic=bic,
                         seconds=time.perf_counter() - started, bounds=bounds, notes=notes, passive=loop.passive_name)

    if not whole:
        return per_step_table()
    mismatched = [r.frequency for r in results if r.status == "Rejected_Model_Mismatch"]
    if mismatched and mode == "auto":
        # The model misses the dynamics of these steps: one NLP over the whole record would carry
        # their misfit across the step boundaries into the steps it does explain (and, measured on
        # the reference subject without the saturation, take minutes to fail).
        return per_step_table(f"no whole-trial fit: the model is rejected at "
                              f"{', '.join(f'{f:.2f}' for f in mismatched)} Hz (Rejected_Model_Mismatch); "
                              "the per-step fits are reported")

    # 2. The whole trial in one NLP, started from the per-step fits.
    if progress is not None:
        progress(len(step_list), len(step_list), "whole-trial fit over every sample")
    start = np.array([r.vector() if r.success else np.nan * p_ref for r in results])
    for k in range(len(start)):  # failed steps start from the nearest fitted one, or the defaults
        if not np.all(np.isfinite(start[k])):
            fitted = [j for j in range(len(start)) if results[j].success]
            start[k] = start[min(fitted, key=lambda j: abs(j - k))] if fitted else p_ref
    record = Record.of_steps(step_list, schedule)
    seeds = np.hstack([_fitted_nodes(r, step) for r, step in zip(results, step_list, strict=True)])
    whole_results, problem, solved = fit_records(loop, [record], schedule=schedule, shared=shared, bounds=bounds,
                                                 options=options, starts=[start], nodes=[seeds], progress=progress)
    if solved.status not in SUCCESS_STATUSES and not shared:
        # The whole trial did not converge: the per-step fits stand, and the table says so.
        return per_step_table(f"the whole-trial fit did not converge ({IPOPT_STATUS.get(solved.status, solved.status)}"
                              f", {solved.iterations} iterations): the per-step fits are reported")
    whole_ok, per_step_ok = sum(r.success for r in whole_results), sum(r.success for r in results)
    if whole_ok < per_step_ok and not shared:
        # One NLP over every sample can settle where some steps are explained worse than by their
        # own fits (a twin's 0.55 and 0.60 Hz steps rejected after a step between failed): the
        # table keeps the fits that explain more steps, and says so.
        rejected = [f"{r.frequency:.2f}" for r, p in zip(whole_results, results, strict=True)
                    if p.success and not r.success]
        return per_step_table(f"the whole-trial fit explains {whole_ok} steps, the per-step fits {per_step_ok} "
                              f"(it rejects {', '.join(rejected)} Hz): the per-step fits are reported")
    for r, per_step in zip(whole_results, results, strict=True):
        r.starts, r.starts_agreeing = per_step.starts, per_step.starts_agreeing
        r.extra["per_step"] = per_step
    return _whole_table(loop, record, whole_results, problem, schedule, bounds, notes, started)


def _whole_table(loop: ClosedLoop, record: Record, results: list[FitResult], problem: _Problem,
                 schedule: ShareSchedule | None, bounds: Bounds, notes: list, started: float) -> GainTable:
    """The whole trial's table: its AIC and BIC, its steps profile-checked (the first with its
    initial state free)."""
    rss = float(sum(np.sum((r.fitted - r.measured) ** 2) for r in results))
    n_obs = sum(r.measured.size for r in results)
    k_free = len(problem.shared) + len(problem.layout.own) * problem.n_steps + nlp.NX
    aic, bic = information_criteria(rss, n_obs, k_free)
    results = _profile_checked_all(loop, record.steps, results, [k == 0 for k in range(len(results))])
    results = [_agreement_checked(r) for r in results]
    return GainTable(results, mode="whole-trial", schedule=schedule, aic=aic, bic=bic,
                     seconds=time.perf_counter() - started, bounds=bounds, notes=notes, passive=loop.passive_name)


#: A whole-trial estimate and the per-step one of the same step come from nearly the same samples:
#: further apart than this many of the larger standard error, they are two solutions of the
#: step's data, and no standard error tells which is the body's.
AGREEMENT_SE = 2.0


def _agreement_checked(result: FitResult) -> FitResult:
    """``result`` (a whole-trial step) with the parameters ok in both it and its per-step fit
    (``extra["per_step"]``) but further apart than AGREEMENT_SE standard errors flagged
    ``not_identifiable``, named in ``extra["per_step_disagrees"]`` and in the message."""
    per_step = result.extra.get("per_step")
    if not result.success or per_step is None or not per_step.success:
        return result
    ours, theirs = result.vector(), per_step.vector()
    with np.errstate(invalid="ignore"):
        z = np.abs(ours - theirs) / np.fmax(result.se, per_step.se)
    apart = [name for j, name in enumerate(result.names)
             if result.flags[name] == "ok" and per_step.flags.get(name) == "ok" and not z[j] <= AGREEMENT_SE]
    if not apart:
        return replace(result, extra={**result.extra, "per_step_disagrees": []})
    flags = {**result.flags, **dict.fromkeys(apart, "not_identifiable")}
    said = ", ".join(f"{name} {ours[result.names.index(name)]:.4g} against {theirs[result.names.index(name)]:.4g}"
                     for name in apart)
    return replace(result, flags=flags, message=f"{result.message}; the per-step fit of this step found another "
                   f"solution ({said}): not identifiable",
                   extra={**result.extra, "per_step_disagrees": apart})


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
    unclean = [results[k].frequency for k in _needing_starts(results)]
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
    for k, step in enumerate(steps):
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


def _trial_criteria(results: list[FitResult]) -> tuple[float, float]:
    ok = [r for r in results if np.isfinite(r.aic)]
    if not ok:
        return float("nan"), float("nan")
    rss = sum(float(np.sum((r.fitted - r.measured) ** 2)) for r in ok)
    n_obs = sum(r.measured.size for r in ok)
    k = sum(r.se.size + nlp.NX for r in ok)
    return information_criteria(rss, n_obs, k)


def fit_step(step: Step, body=None, *, gains0: Gains | None = None, bounds: Bounds | None = None,
             saturation: bool = True, loop: ClosedLoop | None = None, options: FitOptions | None = None,
             schedule: ShareSchedule | None = None) -> FitResult:
    """Fit one step on its own (the per-step building block; [`fit`][dipfit.fitting.api.fit] is
    the entry point).

    ``loop`` (a ``memory="input"`` loop, or any loop: one is derived) wins over ``body`` and
    ``saturation``. Without a ``schedule`` the take-over share of a step is estimated from its
    own angles.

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
    results, _, _ = fit_records(loop, [Record.of_step(step, schedule)], schedule=schedule, bounds=bounds,
                                options=options, starts=starts, timed_events=options.profile_events)
    return _profile_checked(loop, step, results[0], x0_free=True)


def replace_options(options: FitOptions, **changes) -> FitOptions:
    """``options`` with some fields changed."""
    return replace(options, **changes)
