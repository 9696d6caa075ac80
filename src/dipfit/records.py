"""What a fit is fitted to: a trial's frequency steps, and the records the NLP sees.

- [`Step`][dipfit.records.Step]: one frequency step of a trial (samples of time, target and
  joint angles), as ``Trial.fit_steps`` cuts it;
- [`Record`][dipfit.records.Record]: consecutive samples covering one or more steps, as the NLP
  sees them: the target and the take-over share at the RK4 stages of every sampling interval,
  and the step each interval belongs to (whose gains it uses);
- [`ShareSchedule`][dipfit.records.ShareSchedule] ([`ShareEvent`][dipfit.records.ShareEvent]):
  the take-over share ``z(t)`` of a record, which ``dipfit.fitting.problem.estimate_schedule``
  estimates from the measured angles.

Plain data with its checks (NumPy only), beside the trial and below the fit: the trial cuts its
steps without importing the fit, and the fit reads them. ``dipfit.fitting`` and
``dipfit.fitting.problem``, where dipfit 0.2 defined these names, re-export them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np

from dipfit.errors import FitError

__all__ = ["MAX_DT", "Record", "ShareEvent", "ShareSchedule", "Step"]

#: Longest sampling interval the fit accepts [s]: one RK4 step per sample stays accurate to
#: h lambda = 0.35 for the fastest closed-loop pole upright (about 17 1/s). With the ankle
#: saturated the hip adds a mode of 150-230 1/s (dipfit.integrate.stiff_mode, measured on
#: three bodies), which RK4 holds only up to h = 12-19 ms: a step whose fitted loop one RK4 step
#: a sample amplifies is ``Rejected_Unstable_Step`` (docs/failures.md), checked at its nodes.
MAX_DT = 0.02


@dataclass
class Step:
    """One frequency step of a trial: samples of time [s], target [m] and joint angles [rad].

    ``start`` is the index of the step's first sample in its trial (None for a step on its own).
    ``rate`` is the trial's sampling rate [Hz] when known (``Trial.fit_steps`` gives it): the
    interval is then ``1 / rate`` exactly, the same for every step of the trial, rather than the
    mean of the step's own intervals, which differ in the last digits from step to step.

    Raises
    ------
    FitError
        If ``time``, ``target`` and ``q`` (N, 2) differ in length, the frequency is not positive,
        the step lasts fewer than two periods (or has fewer than three samples), the samples are
        not evenly spaced, the sampling interval exceeds ``MAX_DT`` or is not ``1 / rate``.
    """

    time: np.ndarray
    target: np.ndarray
    q: np.ndarray
    frequency: float
    start: int | None = None
    rate: float | None = None
    direction: str | None = None
    """"up" or "down" in a trial whose frequencies come back (an up-then-down sweep); else None."""
    visit: int = 1
    """Which visit of its frequency the step is (1, 2, ...)."""

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, float)
        self.target = np.asarray(self.target, float)
        self.q = np.asarray(self.q, float)
        n = self.time.size
        if self.q.shape != (n, 2) or self.target.shape != (n,):
            raise FitError(f"step at {self.frequency} Hz: time, target and q (N, 2) must have the same length")
        if not (np.isfinite(self.frequency) and self.frequency > 0):
            raise FitError(f"step frequency {self.frequency}: must be positive, in Hz")
        if n < 3 or self.time[-1] - self.time[0] < 2 / self.frequency:
            raise FitError(f"step at {self.frequency} Hz lasts {self.time[-1] - self.time[0]:.2f} s: "
                           f"fewer than two periods ({2 / self.frequency:.1f} s); it cannot be fitted")
        dt = np.diff(self.time)
        if np.any(np.abs(dt - dt.mean()) > 1e-6 * max(1.0, dt.mean())):
            raise FitError(f"step at {self.frequency} Hz: samples are not evenly spaced; resample first")
        if self.rate is not None:
            if not (np.isfinite(self.rate) and self.rate > 0):
                raise FitError(f"step at {self.frequency} Hz: sampling rate {self.rate} must be positive, in Hz")
            if abs(dt.mean() * self.rate - 1) > 1e-6:
                raise FitError(f"step at {self.frequency} Hz is sampled every {dt.mean():.6g} s, not at the "
                               f"{self.rate:g} Hz given; give the rate its times have")
        if dt.mean() > MAX_DT * (1 + 1e-9):  # a 50 Hz record's mean interval can round above 0.02 s
            raise FitError(f"step at {self.frequency} Hz is sampled at {1 / dt.mean():.3g} Hz: the fit takes one "
                           f"RK4 step per sample and needs at least {1 / MAX_DT:.0f} Hz; resample the trial")

    @property
    def dt(self) -> float:
        """Sampling interval [s]: ``1 / rate`` when the rate is given, else the mean interval
        rounded to 1e-12 s, so that one compiled NLP serves equal rates."""
        if self.rate is not None:
            return 1.0 / float(self.rate)
        return round(float(np.mean(np.diff(self.time))), 12)

    @property
    def n(self) -> int:
        return self.time.size

    @property
    def target_sinusoid(self) -> tuple[float, float, float]:
        """(centre, sine and cosine amplitudes) [m] of the target, least squares at the step's
        frequency: x_t = c + a sin(w (t - t0)) + b cos(w (t - t0))."""
        w = 2 * np.pi * self.frequency
        t = self.time - self.time[0]
        basis = np.column_stack([np.ones_like(t), np.sin(w * t), np.cos(w * t)])
        coef, *_ = np.linalg.lstsq(basis, self.target, rcond=None)
        return float(coef[0]), float(coef[1]), float(coef[2])

    def target_at(self, t) -> np.ndarray:
        """(len(t), 4): target position, velocity, acceleration and centre at times t [s] (trial
        time), from the step's sinusoid.

        Parameters
        ----------
        t : array (M,)
            Times [s], trial time.

        Returns
        -------
        numpy.ndarray (M, 4)
            Target position [m], velocity [m/s], acceleration [m/s^2] and the sinusoid's
            centre [m] at each time.
        """
        c, a, b = self.target_sinusoid
        w = 2 * np.pi * self.frequency
        s, co = np.sin(w * (t - self.time[0])), np.cos(w * (t - self.time[0]))
        return np.column_stack([c + a * s + b * co, w * (a * co - b * s), -w**2 * (a * s + b * co),
                                np.full(np.shape(t), c)])

    def stage_targets(self) -> np.ndarray:
        """(N-1, 12): target (x, dx, ddx, centre) at t_i, t_i + dt/2, t_i + dt of each interval.

        Returns
        -------
        numpy.ndarray (N-1, 12)
            Per sampling interval, the four columns of
            [`target_at`][dipfit.records.Step.target_at] at each of the three RK4 stages,
            stage by stage.
        """
        t0 = self.time[:-1]
        return np.hstack([self.target_at(t0 + offset) for offset in (0.0, self.dt / 2, self.dt)])


# -- the take-over share ----------------------------------------------------------------------
@dataclass(frozen=True)
class ShareEvent:
    """A change of coordination mode: the share starts to rise (``"rise"``, towards the hip
    strategy) or to decay (``"decay"``, back to the ankle strategy) at ``time`` [s]."""

    time: float
    kind: str
    window: tuple[float, float]
    """Where the event may lie [s]: the profile of the fit's cost searches it."""


@dataclass(frozen=True)
class ShareSchedule:
    """The take-over share z(t) of a record: ``initial`` at its start, then the events.

    After a rise at t_e, z = 1 - (1 - z_e) exp(-(t - t_e) / rise_time); after a decay,
    z = z_e exp(-(t - t_e) / decay_time): the take-over memory's own dynamics (dz/dt of
    [`Takeover`][dipfit.controller.strategies.Takeover] with the drive full on, or released). The onset is
    smoothed over ``onset_width`` seconds (a softplus) so that the share is differentiable in the
    event's time.
    """

    initial: float
    events: tuple[ShareEvent, ...] = ()
    rise_time: float = 0.2
    decay_time: float = 20.0
    onset_width: float = 0.01

    def share(self, t) -> np.ndarray:
        """z at times t [s] (trial time): in [0, 1].

        Parameters
        ----------
        t : array_like
            Times [s], trial time.

        Returns
        -------
        numpy.ndarray
            The share at each time, same shape as ``t``, in [0, 1].
        """
        t = np.asarray(t, float)
        z = np.full(t.shape, float(self.initial))
        for event in sorted(self.events, key=lambda e: e.time):
            x = (t - event.time) / self.onset_width
            lag = self.onset_width * (np.maximum(x, 0) + np.log1p(np.exp(-np.abs(x))))  # softplus(t - t_e)
            if event.kind == "rise":
                z = 1 - (1 - z) * np.exp(-lag / self.rise_time)
            else:
                z = z * np.exp(-lag / self.decay_time)
        return np.clip(z, 0.0, 1.0)

    def with_time(self, index: int, time: float) -> ShareSchedule:
        """The schedule with event ``index`` moved to ``time`` [s].

        Parameters
        ----------
        index : int
            Position of the event in ``events``.
        time : float
            Its new time [s], trial time.

        Returns
        -------
        ShareSchedule
            A copy with that event moved (the others and the time constants unchanged).
        """
        events = list(self.events)
        events[index] = replace(events[index], time=float(time))
        return replace(self, events=tuple(events))

    def describe(self) -> str:
        """The schedule in words.

        Returns
        -------
        str
            The strategy at the start (hip if ``initial`` >= 0.5, else ankle) and each event's
            direction and time [s], e.g. ``"ankle strategy at the start; to the hip at 41.20 s"``.
        """
        text = f"{'hip' if self.initial >= 0.5 else 'ankle'} strategy at the start"
        for e in self.events:
            text += f"; {'to the hip' if e.kind == 'rise' else 'back to the ankle'} at {e.time:.2f} s"
        return text


# -- records ----------------------------------------------------------------------------------
@dataclass
class Record:
    """Consecutive samples covering ``steps`` (one NLP block): what the NLP is fitted to.

    ``interval_step[i]`` is the step whose gains the interval from sample i to i + 1 uses.
    """

    time: np.ndarray
    q: np.ndarray
    steps: list[Step]
    interval_step: np.ndarray
    sample_step: np.ndarray
    schedule: ShareSchedule | None = None
    extra: dict = field(default_factory=dict)

    @classmethod
    def of_step(cls, step: Step, schedule: ShareSchedule | None = None) -> Record:
        """The record of one step on its own.

        Parameters
        ----------
        step : Step
            The step.
        schedule : ShareSchedule, optional
            The take-over share (None: zero).

        Returns
        -------
        Record
            A record whose intervals and samples all belong to step 0.
        """
        n = step.n
        return cls(step.time, step.q, [step], np.zeros(n - 1, int), np.zeros(n, int), schedule)

    @classmethod
    def of_steps(cls, steps: list[Step], schedule: ShareSchedule | None = None) -> Record:
        """One record over consecutive steps of a trial (``Step.start`` gives their places):
        FitError if they do not follow each other sample by sample.

        Parameters
        ----------
        steps : list of Step
            The steps, in any order: they are sorted by ``start``.
        schedule : ShareSchedule, optional
            The take-over share (None: zero).

        Returns
        -------
        Record
            The record over the steps in order of ``start``; the interval from a step's last
            sample to the next step's first uses the earlier step's gains.

        Raises
        ------
        FitError
            If the steps do not follow each other sample by sample (or a ``start`` is None), or
            they are sampled at different rates.
        """
        steps = sorted(steps, key=lambda s: s.start if s.start is not None else -1)
        for a, b in itertools.pairwise(steps):
            if a.start is None or b.start is None or b.start != a.start + a.n:
                raise FitError(f"steps {a.frequency:g} and {b.frequency:g} Hz do not follow each other sample by "
                               "sample: a whole-trial fit needs a continuous record; fit them per step")
        # One rate: intervals equal to 1e-9 (relative). A trial's steps share their rate exactly;
        # steps built from times alone may differ in the last digits of their mean intervals.
        dts = sorted({s.dt for s in steps})
        if dts[-1] - dts[0] > 1e-9 * dts[0]:
            raise FitError(f"steps sampled at different rates {dts} s cannot be fitted together; resample")
        if len(dts) > 1:  # the record's interval is the first step's: give every step that one
            steps = [replace(s, rate=1.0 / steps[0].dt) for s in steps]
        time = np.concatenate([s.time for s in steps])
        q = np.vstack([s.q for s in steps])
        sample_step = np.concatenate([np.full(s.n, k) for k, s in enumerate(steps)])
        return cls(time, q, steps, sample_step[:-1].copy(), sample_step, schedule)

    @property
    def n(self) -> int:
        return self.time.size

    @property
    def dt(self) -> float:
        return self.steps[0].dt

    def stage_inputs(self, schedule: ShareSchedule | None = None) -> np.ndarray:
        """(N-1, 15): per interval the inputs (target x, dx, ddx, centre, share) at its three RK4
        stages t_i, t_i + dt/2, t_i + dt; each interval uses its step's target sinusoid.

        Parameters
        ----------
        schedule : ShareSchedule, optional
            The take-over share; default the record's own ``schedule`` (the share is zero
            without either).

        Returns
        -------
        numpy.ndarray (N-1, 15)
            Per stage, five columns: target position [m], velocity [m/s], acceleration
            [m/s^2], centre [m] and the share z [-].
        """
        schedule = schedule if schedule is not None else self.schedule
        t0 = self.time[:-1]
        blocks = []
        for offset in (0.0, self.dt / 2, self.dt):
            t = t0 + offset
            target = np.empty((t.size, 4))
            for k, step in enumerate(self.steps):
                sel = self.interval_step == k
                target[sel] = step.target_at(t[sel])
            share = schedule.share(t) if schedule is not None else np.zeros(t.size)
            blocks.append(np.column_stack([target, share]))
        return np.hstack(blocks)

    def step_samples(self, k: int) -> np.ndarray:
        """Indices of the samples of step k in the record.

        Parameters
        ----------
        k : int
            Index of the step in ``steps``.

        Returns
        -------
        numpy.ndarray of int
            The sample indices, increasing.
        """
        return np.flatnonzero(self.sample_step == k)
