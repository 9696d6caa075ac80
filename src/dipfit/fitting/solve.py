"""The solver session: a set of records set up once as one multiple-shooting NLP
([`dipfit.fitting.nlp`][dipfit.fitting.nlp]), its Ipopt solvers built once per damping, and the
solves from given starts, Ipopt's iterations reported as they go.

The parameters are scaled by [`parameter_reference`][dipfit.fitting.solve.parameter_reference]
(the body's default gains) and bounded by
[`parameter_bounds`][dipfit.fitting.solve.parameter_bounds].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from dipfit._interrupt import watching
from dipfit.controller import ClosedLoop, Gains
from dipfit.errors import FitError
from dipfit.fitting import nlp
from dipfit.fitting.problem import Bounds
from dipfit.fitting.results import SUCCESS_STATUSES, FitOptions, Status
from dipfit.progress import Progress
from dipfit.records import Record, ShareSchedule

__all__ = ["Problem", "Solved", "parameter_bounds", "parameter_reference"]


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
        self.first = None
        if self.progress is not None:
            nlp.iteration_report[0] = self._report
        return self

    def _report(self, count: int) -> None:
        # The callback counts the iterations of every solve of its (cached) solver: this solve's
        # count starts at its first report.
        if self.first is None:
            self.first = count - 1
        count -= self.first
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


# -- the solves -------------------------------------------------------------------------------
@dataclass
class Solved:
    """One solve of a [`Problem`][dipfit.fitting.solve.Problem]: where Ipopt stopped."""

    status: Status | str
    """Ipopt's return status (a [`Status`][dipfit.fitting.results.Status] where known)."""
    cost: float
    """The NLP's scaled cost at ``w``."""
    w: np.ndarray
    """The solution vector (the problem's ``layout``: scaled parameters, event times, nodes)."""
    iterations: int
    """Ipopt iterations over all attempts of FitOptions.damping."""
    start: int
    """Which of the starts it came from."""


class Problem:
    """Records, their inputs and the solver, set up once per set of records (the solver session).

    Parameters
    ----------
    loop : ClosedLoop
        A loop with ``memory="input"``.
    records : list of Record
        One NLP block each, sampled at one rate.
    schedule : ShareSchedule or None
        The take-over share.
    shared : tuple of int
        Indices (in ``loop.parameter_names``) of the parameters common to all steps.
    bounds : Bounds
        The gains' bounds.
    options : FitOptions
        Solver settings.
    p_ref : numpy.ndarray
        The parameters' scales [SI] ([`parameter_reference`][dipfit.fitting.solve.parameter_reference]).
    timed_events : bool
        Estimate the times of the schedule's mode changes within their windows.

    Raises
    ------
    FitError
        If the records are sampled at different rates.
    """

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
        """Take ``schedule``: the records' stage inputs and the NLP's data follow it.

        Parameters
        ----------
        schedule : ShareSchedule or None
            The take-over share.
        """
        self.schedule = schedule
        self.inputs = [r.stage_inputs(schedule) for r in self.records]
        self.data = np.concatenate([nlp.record_data(r, u) for r, u in zip(self.records, self.inputs, strict=True)])

    def initial_w(self, s_per_step: np.ndarray, nodes: list[np.ndarray] | None = None) -> np.ndarray:
        """The NLP's starting vector.

        Parameters
        ----------
        s_per_step : numpy.ndarray
            Scaled parameters per step, (n_steps, n_params) (shared ones: their mean).
        nodes : list of numpy.ndarray (4, n) or None, optional
            Node seeds per record (default from the data).

        Returns
        -------
        numpy.ndarray
            Shape (layout.size,), within the bounds.
        """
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
        """The schedule with the event times of a solution.

        Parameters
        ----------
        w : numpy.ndarray
            A solution vector.

        Returns
        -------
        ShareSchedule or None
            The problem's schedule with the timed events moved to ``w``'s times.
        """
        schedule = self.schedule
        for spec, e, index in zip(self.events, self.event_index, self.layout.events, strict=True):
            start = self.records[spec.record].time[0] + spec.start
            schedule = schedule.with_time(e, start + w[index] * spec.length)
        return schedule

    def attempt_limits(self) -> tuple[int, ...]:
        """Ipopt's iteration limit for each attempt of FitOptions.damping: ATTEMPT_ITERATIONS
        (at most FitOptions.max_iter) for all but the last, which has max_iter; an ``ipopt``
        max_iter of the options is every attempt's.

        Returns
        -------
        tuple of int
            One limit per damping of FitOptions.damping.
        """
        given = dict(self.options.ipopt).get("max_iter")
        last = int(given if given is not None else self.options.max_iter)
        early = last if given is not None else min(last, ATTEMPT_ITERATIONS)
        return tuple([early] * (len(self.options.damping) - 1) + [last])

    def solver(self, damping: float, max_iter: int | None = None) -> object:
        """The Ipopt solver with this Levenberg-Marquardt damping and iteration limit (built once).

        Parameters
        ----------
        damping : float
            Levenberg-Marquardt damping (units of the scaled cost).
        max_iter : int, optional
            Ipopt's iteration limit (default the options').

        Returns
        -------
        casadi.Function
            The ``nlpsol`` solver.
        """
        key = (damping, max_iter)
        if key not in self._solvers:
            options = dict(self.options.ipopt_options())
            if max_iter is not None:
                options["max_iter"] = int(max_iter)
            self._solvers[key] = nlp.solver(self.loop, self.dt, tuple(self.p_ref), self.layout.sizes, self._runs,
                                            self.n_steps, self.shared, tuple(sorted(options.items())), self.events,
                                            damping)
        return self._solvers[key]

    def solve(self, w0: np.ndarray, start: int = 0, progress: Progress | None = None) -> Solved:
        """Solve from w0 with the first damping of FitOptions.damping; where that does not converge
        (or its iterates cycle between two points: nlp.cycling), go on from where it stopped with
        the next, larger one (Levenberg-Marquardt's remedy).
        ``progress`` (or the problem's own) hears of the iterations every few seconds.

        Parameters
        ----------
        w0 : numpy.ndarray
            The starting vector ([`initial_w`][dipfit.fitting.solve.Problem.initial_w]).
        start : int
            The start's number, kept in the result.
        progress : Progress, optional
            Where the iterations are reported.

        Returns
        -------
        Solved
            The last attempt's solve.
        """
        iterations, best, w = 0, None, w0
        progress = progress or self.progress
        limits = self.attempt_limits()
        for attempt, (damping, attempt_limit) in enumerate(zip(self.options.damping, limits, strict=True)):
            solver = self.solver(damping, attempt_limit)
            limit = sum(limits)
            # An attempt but the last stops where its iterates cycle (nlp.cycling): more damping ends it.
            callback = getattr(solver, "_dipfit_callback", None)
            if callback is not None:
                callback.begin(stop_cycles=attempt + 1 < len(limits))
            with watching() as interrupted, _reporting(progress, self.label, iterations, limit):
                solution = solver(x0=w, lbx=self.lbw, ubx=self.ubw, lbg=0, ubg=0, p=self.data)
            interrupted.reraise()  # Ipopt swallows Ctrl-C: re-raise it (dipfit._interrupt)
            stats = solver.stats()
            iterations += int(stats["iter_count"])
            w = np.clip(np.array(solution["x"]).ravel(), self.lbw, self.ubw)  # Ipopt may overstep relaxed bounds
            best = Solved(Status.of(stats["return_status"]), float(solution["f"]), w, iterations, start)
            if best.status in SUCCESS_STATUSES or not np.all(np.isfinite(w)):
                break
        return best

    def params_of(self, w: np.ndarray) -> np.ndarray:
        """The scaled parameters of a solution.

        Parameters
        ----------
        w : numpy.ndarray
            A solution vector.

        Returns
        -------
        numpy.ndarray
            Shape (n_steps, n_params).
        """
        return w[self.layout.params]

    def nodes_of(self, w: np.ndarray, b: int) -> np.ndarray:
        """Record ``b``'s node states of a solution.

        Parameters
        ----------
        w : numpy.ndarray
            A solution vector.
        b : int
            The record's index.

        Returns
        -------
        numpy.ndarray
            Shape (4, n): angles [rad] and angular velocities [rad/s] at each sample.
        """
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


def solve_from(problem: Problem, starts: list[np.ndarray], nodes=None, progress=None) -> tuple[Solved, list]:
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


def shared_index(loop: ClosedLoop, shared) -> tuple[int, ...]:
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


def full_start(loop: ClosedLoop, start, n_steps: int) -> np.ndarray:
    """A start (n_steps, n_params) [SI] from one of 8 gains per step (the passive model's own
    fitted fields appended) or of all the loop's parameters."""
    start = np.atleast_2d(np.asarray(start, float))
    return np.array([loop.complete(row) for row in start]).reshape(n_steps, loop.n_params)
