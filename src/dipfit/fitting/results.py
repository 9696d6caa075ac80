"""What a fit returns and how it is asked for: [`FitOptions`][dipfit.fitting.results.FitOptions],
a step's [`FitResult`][dipfit.fitting.results.FitResult] and the trial's
[`GainTable`][dipfit.fitting.results.GainTable], with the fixed words they carry: a step's
[`Status`][dipfit.fitting.results.Status] and a parameter's [`Flag`][dipfit.fitting.results.Flag].
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._names import MAX_STARTS
from dipfit.controller import GAIN_NAMES, Gains
from dipfit.errors import FitError
from dipfit.fitting.problem import Bounds
from dipfit.fitting.statistics import MAX_LOWBAND_EXCESS
from dipfit.records import ShareSchedule

__all__ = ["FIT_FILES", "IPOPT_STATUS", "OUTCOMES", "SUCCESS_STATUSES", "FitOptions", "FitResult", "Flag", "GainTable",
           "Status", "fit_summary", "outcome", "write_fit_files"]


class _Word(str, enum.Enum):
    """A fixed word that is its own text: equal to, hashed, printed and written (CSV, JSON) as
    its value, so ``Status.SOLVE_SUCCEEDED == "Solve_Succeeded"`` and files read back compare."""

    __str__ = str.__str__
    __format__ = str.__format__
    __hash__ = str.__hash__


class Status(_Word):
    """A step's status (``FitResult.status``, the ``status`` column of gains.csv): Ipopt's
    return status, or the verdict of the assessment that rejected a converged fit."""

    SOLVE_SUCCEEDED = "Solve_Succeeded"
    SOLVED_TO_ACCEPTABLE_LEVEL = "Solved_To_Acceptable_Level"
    MAXIMUM_ITERATIONS_EXCEEDED = "Maximum_Iterations_Exceeded"
    MAXIMUM_CPUTIME_EXCEEDED = "Maximum_CpuTime_Exceeded"
    MAXIMUM_WALLTIME_EXCEEDED = "Maximum_WallTime_Exceeded"
    RESTORATION_FAILED = "Restoration_Failed"
    INFEASIBLE_PROBLEM_DETECTED = "Infeasible_Problem_Detected"
    ERROR_IN_STEP_COMPUTATION = "Error_In_Step_Computation"
    INVALID_NUMBER_DETECTED = "Invalid_Number_Detected"
    SEARCH_DIRECTION_BECOMES_TOO_SMALL = "Search_Direction_Becomes_Too_Small"
    DIVERGING_ITERATES = "Diverging_Iterates"
    USER_REQUESTED_STOP = "User_Requested_Stop"
    FEASIBLE_POINT_FOUND = "Feasible_Point_Found"
    NOT_ENOUGH_DEGREES_OF_FREEDOM = "Not_Enough_Degrees_Of_Freedom"
    INVALID_PROBLEM_DEFINITION = "Invalid_Problem_Definition"
    INVALID_OPTION = "Invalid_Option"
    UNRECOVERABLE_EXCEPTION = "Unrecoverable_Exception"
    NONIPOPT_EXCEPTION_THROWN = "NonIpopt_Exception_Thrown"
    INSUFFICIENT_MEMORY = "Insufficient_Memory"
    INTERNAL_ERROR = "Internal_Error"
    REJECTED_POOR_FIT = "Rejected_Poor_Fit"
    """Converged, but the model explains less than ``FitOptions.min_explained`` of the variance."""
    REJECTED_MODEL_MISMATCH = "Rejected_Model_Mismatch"
    """Converged, but the residuals are not white (``FitOptions.max_lowband_excess``)."""
    REJECTED_UNSTABLE_STEP = "Rejected_Unstable_Step"
    """Converged, but one RK4 step a sample amplifies a decaying mode of the fitted loop."""

    @classmethod
    def of(cls, text: str) -> Status | str:
        """The status named ``text`` (Ipopt's ``return_status``).

        Parameters
        ----------
        text : str
            A status's text.

        Returns
        -------
        Status or str
            The member, or ``text`` itself for a status this version does not know (a newer
            Ipopt's), so that nothing an Ipopt says is lost.
        """
        try:
            return cls(text)
        except ValueError:
            return text


class Flag(_Word):
    """A parameter's flag (``FitResult.flags``, the ``<name>_flag`` columns of gains.csv)."""

    OK = "ok"
    AT_BOUND = "at_bound"
    NOT_IDENTIFIABLE = "not_identifiable"
    FAILED = "failed"
    """The step failed: no estimate to flag."""


#: Ipopt's return statuses as a reader is told them.
IPOPT_STATUS = {
    Status.SOLVE_SUCCEEDED: "converged",
    Status.SOLVED_TO_ACCEPTABLE_LEVEL: "converged to the acceptable tolerance",
    Status.MAXIMUM_ITERATIONS_EXCEEDED: "stopped at the iteration limit without converging",
    Status.RESTORATION_FAILED: "failed: Ipopt's restoration phase could not find a feasible point",
    Status.INFEASIBLE_PROBLEM_DETECTED: "failed: the continuity constraints could not be met",
    Status.ERROR_IN_STEP_COMPUTATION: "failed: numerical trouble in the step computation",
    Status.INVALID_NUMBER_DETECTED: "failed: the model produced NaN or Inf (the body fell?)",
    Status.MAXIMUM_CPUTIME_EXCEEDED: "stopped at the time limit",
}
#: The statuses of a converged solve.
SUCCESS_STATUSES = (Status.SOLVE_SUCCEEDED, Status.SOLVED_TO_ACCEPTABLE_LEVEL)
#: A step's status in plain words (the ``outcome`` column of gains.csv; the ``status`` column keeps
#: the code). Both of Ipopt's converged statuses read "converged": Ipopt's "acceptable" level is
#: dipfit's termination test (FitOptions), not a second-best answer.
OUTCOMES = {
    Status.SOLVE_SUCCEEDED: "converged",
    Status.SOLVED_TO_ACCEPTABLE_LEVEL: "converged",
    Status.MAXIMUM_ITERATIONS_EXCEEDED: "failed: iteration limit",
    Status.MAXIMUM_CPUTIME_EXCEEDED: "failed: time limit",
    Status.MAXIMUM_WALLTIME_EXCEEDED: "failed: time limit",
    Status.RESTORATION_FAILED: "failed: no feasible point",
    Status.INFEASIBLE_PROBLEM_DETECTED: "failed: no feasible point",
    Status.ERROR_IN_STEP_COMPUTATION: "failed: numerical trouble",
    Status.INVALID_NUMBER_DETECTED: "failed: NaN or Inf in the model",
    Status.SEARCH_DIRECTION_BECOMES_TOO_SMALL: "failed: no progress",
    Status.DIVERGING_ITERATES: "failed: diverging",
    Status.USER_REQUESTED_STOP: "failed: stopped",
    Status.REJECTED_POOR_FIT: "rejected: poor fit",
    Status.REJECTED_MODEL_MISMATCH: "rejected: model mismatch",
    Status.REJECTED_UNSTABLE_STEP: "rejected: unstable step",
}


def outcome(status: Status | str) -> str:
    """A step's status in plain words (``OUTCOMES``).

    Parameters
    ----------
    status : Status or str
        Ipopt's return status or dipfit's verdict.

    Returns
    -------
    str
        "converged" for both converged statuses, "rejected: ..." for dipfit's verdicts,
        "failed: ..." otherwise (the code in lower case for a status without words).
    """
    return OUTCOMES.get(status, f"failed: {str(status).replace('_', ' ').lower()}")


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
    starts_budget: float | None = 0.25
    """Seconds one step's further starts may take, as a share of the per-step fits' own time
    (all steps' first fits); past it no new start is begun (the neighbours' two are always
    tried) and the trial's notes say how many were. None: no limit. Without it one step whose
    model does not fit can take most of a fit's time (measured: 8 starts, 141 s of a 193 s
    fit)."""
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
        if self.starts_budget is not None and not (np.isfinite(self.starts_budget) and self.starts_budget > 0):
            raise FitError(f"FitOptions.starts_budget = {self.starts_budget}: give a positive share of the "
                           "per-step fits' time, or None for no limit")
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
    status: Status | str
    """Ipopt's return status, or Rejected_Poor_Fit / Rejected_Model_Mismatch /
    Rejected_Unstable_Step ([`Status`][dipfit.fitting.results.Status]; equal to its text)."""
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
    """Per parameter: "ok", "at_bound", "not_identifiable" (or "failed"), as
    [`Flag`][dipfit.fitting.results.Flag]s (equal to their text)."""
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
    shared: tuple = ()
    """The parameters (of ``names``) common to all steps of the fit (a whole trial's ``shared``
    and a nonlinear passive model's fitted fields); also ``extra["shared"]``."""
    event_se_s: dict = field(default_factory=dict)
    """Standard error [s] of each take-over mode change this step's NLP timed, by the event's
    index in the schedule (empty without timed events); also ``extra["event_se_s"]``."""
    direction: str | None = None
    """"up" or "down" where the trial's frequencies come back (its step's ``direction``; the
    ``direction`` column of gains.csv), else None."""
    visit: int = 1
    """Which visit of its frequency the step is (the ``visit`` column, with ``direction``)."""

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
        """One row of ``gains.csv``: the parameters, their standard errors and the solver's
        columns, then success, message, the flags, starts, starts_agreeing, AIC, BIC, the
        whiteness p-value, the noise and the share.

        Returns
        -------
        dict
            Column name to value: the eight parameters [SI] and their standard errors (NaN for a
            failed step), ``rmse_ankle_deg`` and ``rmse_hip_deg`` [deg], ``cost``, ``status``,
            ``outcome`` (the status in plain words), ``iterations``, ``seconds``, ``success``, ``message``,
            ``<name>_flag``, ``starts``,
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
        # The contracted columns end with seconds; dipfit's own come after them.
        row.update({"rmse_ankle_deg": self.rmse_deg[0], "rmse_hip_deg": self.rmse_deg[1], "cost": self.cost,
                    "status": self.status, "iterations": self.iterations, "seconds": self.seconds,
                    "outcome": outcome(self.status), "success": self.success, "message": self.message})
        if self.direction is not None:  # a trial whose frequencies come back: which visit
            row.update({"direction": self.direction, "visit": self.visit})
        row.update({f"{n}_flag": self.flags.get(n, Flag.FAILED) if ok else Flag.FAILED for n in GAIN_NAMES})
        row.update({"starts": self.starts, "starts_agreeing": self.starts_agreeing, "aic": self.aic,
                    "bic": self.bic, "whiteness_p": self.whiteness_p, "lowband_excess": self.lowband_excess,
                    "noise_sd_deg": float(np.degrees(self.noise_sd)),
                    "share_mean": float(np.mean(self.share)) if self.share is not None else np.nan})
        for j, name in enumerate(self.names[8:], start=8):
            row.update({name: values[j], f"{name}_se": se[j],
                        f"{name}_flag": self.flags.get(name, Flag.FAILED) if ok else Flag.FAILED})
        return row

    def __repr__(self) -> str:
        state = "ok" if self.success else f"FAILED ({self.status})"
        flagged = [n for n, f in self.flags.items() if f != Flag.OK] if self.success else []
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
        The bounds the fit used (drawn by [`plot`][dipfit.fitting.results.GainTable.plot]).
    notes : tuple of str
        What the fit had to say (e.g. why the whole-trial fit was not used).
    passive : str
        The passive model fitted (default ``"linear"``).
    subject : str
        The subject's id (its trial sidecar's ``subject.id``; [`fit`][dipfit.fitting.api.fit]
        sets it), named in the figures' titles and the report; default "".
    truth : Gains, optional
        The gains that generated the data, where known (a twin, a synthetic subject), drawn in
        ``gains.png`` and the report.
    trial : dict, optional
        What the trial was ([`Trial.summary`][dipfit.io.trial.Trial.summary]: path, rate,
        duration, provenance, the checks' notes, the body); [`fit`][dipfit.fitting.api.fit]
        sets it, ``summary.json`` keeps it and the report reads it.
    saturation : bool, optional
        Whether the loop fitted had the ankle saturation (None: not recorded);
        [`fit`][dipfit.fitting.api.fit] sets it.
    """

    def __init__(self, results: list[FitResult], *, mode: str = "per-step", schedule: ShareSchedule | None = None,
                 aic: float = float("nan"), bic: float = float("nan"), seconds: float = float("nan"),
                 bounds: Bounds | None = None, notes: tuple = (), passive: str = "linear", subject: str = "",
                 truth: Gains | None = None, trial: dict | None = None, saturation: bool | None = None) -> None:
        self.results = list(results)
        self.mode, self.schedule, self.aic, self.bic, self.seconds = mode, schedule, aic, bic, seconds
        self.bounds, self.notes, self.passive = bounds, tuple(notes), passive
        self.subject, self.truth, self.trial, self.saturation = subject, truth, trial, saturation

    def save(self, folder: str | Path, *, truth: Gains | None = None, subject: str | None = None) -> Path:
        """Write the fit's files into ``folder``, all or nothing, as ``dipfit fit --out`` does:
        ``gains.csv``, ``correlations.csv``, ``summary.json``, ``gains.png`` and a figure per step
        ([`write_fit_files`][dipfit.fitting.results.write_fit_files], through
        [`output_folder`][dipfit.io.outputs.output_folder]).

        Parameters
        ----------
        folder
            The output folder; created if missing. Only files a previous dipfit run wrote there
            are replaced.
        truth : Gains, optional
            The generating gains, drawn in ``gains.png``; default the table's ``truth``.
        subject : str, optional
            The subject's id in the figures' titles; default the table's ``subject``.

        Returns
        -------
        Path
            ``folder``.

        Raises
        ------
        OutputError
            If the folder cannot be written, or a file in the way is not dipfit's.
        """
        from dipfit.io.outputs import output_folder

        with output_folder(folder, produces=FIT_FILES, command="GainTable.save") as staging:
            write_fit_files(self, staging, truth=truth, subject=subject)
        return Path(folder)

    def report(self, path: str | Path, *, truth: Gains | None = None, subject: str | None = None,
               compare=()) -> Path:
        """Write the fit's report: one self-contained HTML file (figures inline, nothing fetched),
        as ``dipfit report`` writes it ([`write_report`][dipfit.report.write_report]).

        The fit's files are written to a temporary folder ([`save`][dipfit.fitting.results.GainTable.save])
        and the report is read from them, so that the report of a table and the report of its saved
        folder are the same page. Where the table knows its trial (``trial``, set by
        [`fit`][dipfit.fitting.api.fit]) and the file is still there, the report analyses it too.

        Parameters
        ----------
        path
            The HTML file to write (written whole or not at all); its folder must exist.
        truth : Gains, optional
            The generating gains, drawn and tabled; default the table's ``truth``.
        subject : str, optional
            The subject's id; default the table's ``subject``.
        compare : sequence of paths, optional
            Other fit folders of the same trial (another passive model, the saturation off), whose
            AIC and BIC the report sets beside this fit's.

        Returns
        -------
        Path
            ``path``.

        Raises
        ------
        ReportError
            If ``path`` cannot be written or a folder of ``compare`` is not a fit of the same trial.
        """
        import tempfile

        from dipfit.report import write_report

        with tempfile.TemporaryDirectory(prefix="dipfit-report-") as folder:
            self.save(Path(folder) / "fit", truth=truth, subject=subject)
            return write_report(Path(folder) / "fit", path, compare=compare, kept=False)

    def to_dataframe(self) -> pd.DataFrame:
        """The table of ``gains.csv``.

        Returns
        -------
        pandas.DataFrame
            A row per step: [`FitResult.to_row`][dipfit.fitting.results.FitResult.to_row].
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

    def _summary_line(self) -> str:
        ok = sum(r.success for r in self.results)
        joints = "" if self.passive == "linear" else f", {self.passive} passive joints"
        return (f"GainTable({len(self.results)} steps, {ok} fitted, mode {self.mode}{joints}, AIC {self.aic:.1f}, "
                f"{self.seconds:.1f} s)")

    def _rows(self) -> tuple[list[str], list[list[str]]]:
        """The compact table of ``__repr__`` and ``_repr_html_``: a row per step with its
        frequency, its outcome in words (the code in brackets) and each gain with its flag."""
        header = ["f [Hz]", "outcome", *GAIN_NAMES]
        rows = []
        for r in self.results:
            values = r.vector()
            cells = [f"{r.frequency:.2f}", f"{outcome(r.status)} ({r.status})"]
            for k, name in enumerate(GAIN_NAMES):
                flag = r.flags.get(name, Flag.FAILED) if r.success else Flag.FAILED
                cells.append("-" if not np.isfinite(values[k]) else f"{values[k]:.4g} {_FLAG_WORDS.get(flag, flag)}")
            rows.append(cells)
        return header, rows

    def __repr__(self) -> str:
        header, rows = self._rows()
        if not rows:
            return self._summary_line()
        widths = [max(len(c) for c in column) for column in zip(header, *rows, strict=True)]
        lines = [self._summary_line(), "  ".join(h.rjust(w) if k != 1 else h.ljust(w)
                                                 for k, (h, w) in enumerate(zip(header, widths, strict=True)))]
        lines += ["  ".join(c.rjust(w) if k != 1 else c.ljust(w) for k, (c, w) in enumerate(zip(row, widths,
                                                                                                  strict=True)))
                  for row in rows]
        return "\n".join(lines) + "\n(ok: determined; n/i: not identifiable; bound: at a bound; SI units)"

    def _repr_html_(self) -> str:
        from html import escape

        header, rows = self._rows()
        head = "".join(f"<th>{escape(h)}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in rows)
        return (f"<p>{escape(self._summary_line())}</p><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody>"
                "</table><p>ok: determined; n/i: not identifiable; bound: at a bound; SI units</p>")


#: A parameter's flag as the compact table prints it.
_FLAG_WORDS = {Flag.OK: "ok", Flag.NOT_IDENTIFIABLE: "n/i", Flag.AT_BOUND: "bound", Flag.FAILED: "failed"}


#: The files every fit writes (besides one ``fit_<f>hz.png`` per step).
def _visit_suffix(result: FitResult) -> str:
    """"_up1", "_down2", ... for a step of a trial whose frequencies come back (so that the
    figures of two visits of one frequency do not overwrite each other); "" otherwise."""
    return "" if result.direction is None else f"_{result.direction}{result.visit}"


FIT_FILES = ("gains.csv", "correlations.csv", "gains.png", "summary.json")


def write_fit_files(table: GainTable, out: str | Path, *, truth: Gains | None = None,
                    subject: str | None = None) -> Path:
    """Write gains.csv, correlations.csv, the figures and summary.json of a fit into ``out``.

    The step figures are drawn by forked processes (``dipfit.parallel``, where it is safe) while
    this process writes the tables and draws the gains (benchmarks/bench_fit.py: the 12 step
    figures 4.2 s so, 5.8 s in one process). ``out`` is written into directly: give it a staging
    folder (``dipfit.io.output_folder``) for an all-or-nothing result, as ``GainTable.save`` does.

    Parameters
    ----------
    table
        The fit.
    out
        An existing folder.
    truth : Gains, optional
        The gains that generated the data (a synthetic subject's), drawn in ``gains.png``;
        default the table's ``truth``.
    subject : str, optional
        The subject's id, named in the figures' titles; default the table's ``subject``.

    Returns
    -------
    Path
        ``out``.
    """
    from dipfit.io.files import write_table
    from dipfit.parallel import Figures
    from dipfit.plots import gains_figure, save

    out = Path(out)
    truth = table.truth if truth is None else truth
    subject = table.subject if subject is None else subject
    with Figures(parallel=True) as figures:
        for result in table.results:
            figures.draw(out / f"fit_{result.frequency:.2f}hz{_visit_suffix(result)}.png", "fit_figure", result,
                          subject=subject)
        frame = table.to_dataframe()
        write_table(frame, out / "gains.csv")
        write_table(table.correlations(), out / "correlations.csv")
        save(gains_figure(frame, bounds=table.bounds, truth=truth, subject=subject), out / "gains.png")
    summary = fit_summary(table)
    summary.update({"subject": subject, "truth": None if truth is None else truth.to_dict()})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return out


def fit_summary(table: GainTable) -> dict:
    """The trial-level results of a fit, as ``summary.json`` holds them.

    Parameters
    ----------
    table
        The fit.

    Returns
    -------
    dict
        ``mode``, ``passive``, ``shared``, ``steps``, ``steps_fitted``, ``aic``, ``bic`` (None
        if not finite), ``seconds``, ``takeover_events`` (kind, time [s], window [s], SE [s])
        and ``notes``; then what a report reads: ``subject`` (the id, "" if unknown),
        ``saturation`` (the loop's, None if unknown),
        ``trial`` (the table's [`Trial.summary`][dipfit.io.trial.Trial.summary], None if
        unknown), ``bounds`` (``lower`` and ``upper`` by parameter, SI; None if unknown),
        ``truth`` (the generating gains' ``Gains.to_dict``, None if unknown) and
        ``dipfit_version``.
    """
    import dipfit

    def number(x):
        return None if x is None or not math.isfinite(x) else float(x)

    schedule = table.schedule
    events = []
    if schedule is not None:
        event_se: dict = {}
        for result in table.results:  # per step, the events its own NLP timed; the best-determined
            for k, se in result.event_se_s.items():
                event_se[k] = min(se, event_se.get(k, math.inf))
        for k, event in enumerate(schedule.events):
            events.append({"kind": event.kind, "time_s": float(event.time), "window_s": list(map(float, event.window)),
                           "se_s": number(event_se.get(k))})
    shared = list(table.results[0].shared) if table.results else []
    return {"mode": table.mode, "passive": table.passive, "shared": shared, "steps": len(table.results),
            "steps_fitted": sum(r.success for r in table.results),
            "aic": number(table.aic), "bic": number(table.bic), "seconds": round(float(table.seconds), 2),
            "takeover_events": events, "notes": list(table.notes),
            "subject": table.subject, "trial": table.trial, "saturation": table.saturation,
            "bounds": None if table.bounds is None else {
                "lower": dict(zip(GAIN_NAMES, map(number, table.bounds.lower[:8]), strict=True)),
                "upper": dict(zip(GAIN_NAMES, map(number, table.bounds.upper[:8]), strict=True))},
            "truth": None if table.truth is None else table.truth.to_dict(),
            "dipfit_version": dipfit.__version__}
