"""What an identification is fitted to: bounds, and the take-over schedule seen in the data.

- [`Bounds`][dipfit.fitting.problem.Bounds]: the physiological bounds of the eight parameters.
- [`estimate_schedule`][dipfit.fitting.problem.estimate_schedule]: the take-over share ``z(t)``
  of the whole trial (a [`ShareSchedule`][dipfit.records.ShareSchedule]). The share is a hidden
  state of the take-over strategy; dipfit estimates it from the data: the coordination mode is
  seen in the measured angles (in-phase while the ankle strategy holds, anti-phase once the hip
  has taken the task over), and between mode changes ``z`` follows the strategy's own dynamics
  (it rises to 1 with the rise time and decays to 0 with the decay time). The time of each mode
  change is estimated by profiling the fit's cost ([`dipfit.fitting.api`][dipfit.fitting.api]).

The data a fit reads, [`Step`][dipfit.records.Step], [`Record`][dipfit.records.Record],
[`ShareSchedule`][dipfit.records.ShareSchedule], ``ShareEvent`` and ``MAX_DT``, live in
[`dipfit.records`][dipfit.records], below the fit (a trial cuts its steps without importing it);
they are imported here, where dipfit 0.2 defined them, and ``from dipfit.fitting.problem import
Step`` keeps working.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dipfit.anthropometrics import Body
from dipfit.controller import GAIN_NAMES
from dipfit.errors import FitError
from dipfit.metrics import relative_phase
from dipfit.model import GRAVITY
from dipfit.records import MAX_DT, Record, ShareEvent, ShareSchedule, Step

__all__ = ["MAX_DT", "Bounds", "Record", "ShareEvent", "ShareSchedule", "Step", "estimate_schedule"]


@dataclass(frozen=True)
class Bounds:
    """Lower and upper bounds of the eight parameters (order of GAIN_NAMES), SI units.

    Raises
    ------
    FitError
        Unless there are 8 lower and 8 upper values with 0 <= lower <= upper.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    source: str = ""

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (8,) or hi.shape != (8,) or np.any(lo > hi) or np.any(lo < 0):
            raise FitError(f"bounds: need 8 lower and 8 upper values, 0 <= lower <= upper ({', '.join(GAIN_NAMES)})")

    @classmethod
    def physiological(cls, body: Body, gravity: float = GRAVITY) -> Bounds:
        """The default bounds, scaled by the subject's m g h (ankle) and m g c (hip).

        - stiffness: ankle 0 to 4 m g h, hip 0 to 4 m g c. Intrinsic ankle stiffness is about
          0.9 m g h (Loram and Lakie 2002, J Physiol 545:1041) and the total corrective
          stiffness of stance 1 to 2 m g h (Peterka 2002, J Neurophysiol 88:1097): 4 leaves room;
        - kp: 0.1 to 40 m g h (ankle and hip alike: J+ shares the head error between the joints);
        - kd: 0.005 to 8 m g h s;
        - damping: 0 to 1.5 m g h s at the ankle, 0 to 1.5 m g c s at the hip (Peterka 2002's
          derivative gains are 0.2 to 0.4 m g h s).

        Parameters
        ----------
        body : Body
            The subject: its moving mass, upright centre-of-mass height and trunk give m g h and
            m g c [N m/rad].
        gravity : float
            Gravitational acceleration [m/s^2], default ``GRAVITY`` (9.81).

        Returns
        -------
        Bounds
            The bounds in SI units ([N m/rad] for kp and stiffness, [N m s/rad] for kd and
            damping), with their ``source``.
        """
        mgh = body.moving_mass * gravity * body.upright_com_height
        mgc = body.trunk.mass * gravity * body.trunk.com
        lower = (0.1 * mgh, 0.1 * mgh, 0.005 * mgh, 0.005 * mgh, 0.0, 0.0, 0.0, 0.0)
        upper = (40 * mgh, 40 * mgh, 8 * mgh, 8 * mgh, 4 * mgh, 4 * mgc, 1.5 * mgh, 1.5 * mgc)
        return cls(lower, upper, source="Bounds.physiological: Loram & Lakie 2002; Peterka 2002")

    def replace(self, **limits: tuple[float, float]) -> Bounds:
        """Override some parameters: ``bounds.replace(kp_ankle=(500, 8000))``.

        Parameters
        ----------
        **limits : tuple of (float, float)
            New (lower, upper) bounds [SI] by parameter name (GAIN_NAMES).

        Returns
        -------
        Bounds
            A copy with those bounds replaced, its ``source`` noting the overridden names.

        Raises
        ------
        FitError
            If a name is not one of GAIN_NAMES, or the new bounds are not 0 <= lower <= upper.
        """
        lower, upper = list(self.lower), list(self.upper)
        for name, (lo, hi) in limits.items():
            if name not in GAIN_NAMES:
                raise FitError(f"bounds: unknown parameter {name!r}; the parameters are {', '.join(GAIN_NAMES)}")
            k = GAIN_NAMES.index(name)
            lower[k], upper[k] = float(lo), float(hi)
        return Bounds(tuple(lower), tuple(upper), source=self.source + " (overridden: " + ", ".join(limits) + ")")


#: A moving mean of |relative phase| above this [deg] is clearly anti-phase: a take-over lies
#: before it (the rise's window ends half a period after it).
ANTI_PHASE_CLEAR_DEG = 150.0
#: ... and at most this many target periods after the 90 deg crossing.
RISE_WINDOW_PERIODS = 3.0


def estimate_schedule(time, q, frequency, *, rise_time: float = 0.2, decay_time: float = 20.0,
                      min_periods: float = 2.0) -> ShareSchedule:
    """The take-over schedule seen in the measured angles.

    Parameters
    ----------
    time : array (N,)
        Sample times [s].
    q : array (N, 2)
        Measured ankle and hip angles [rad].
    frequency : array (N,)
        The target frequency of each sample [Hz] (NaN where unknown: 0.5 Hz is assumed).
    rise_time : float
        The take-over memory's rise time [s]
        ([`Takeover`][dipfit.controller.strategies.Takeover]), default 0.2.
    decay_time : float
        Its decay time [s], default 20.
    min_periods : float
        A mode must last this many target periods to count (shorter flips are ignored).

    Returns
    -------
    ShareSchedule
        The share at the start (1 if the record starts anti-phase) and one event per mode change:
        a rise about one second before the moving mean of |relative phase| crosses 90 deg upward
        (its window from two periods before that crossing to half a period after the mean
        exceeds ANTI_PHASE_CLEAR_DEG, at most RISE_WINDOW_PERIODS after the crossing),
        a decay ``decay_time`` ln 2 before a downward crossing (z must fall below about one half
        before the ankle takes the task back), each with the window its profile searches.
    """
    time, q = np.asarray(time, float), np.asarray(q, float)
    frequency = np.where(np.isfinite(frequency), frequency, 0.5)
    phase = np.abs(relative_phase(q[:, 0], q[:, 1]))
    dt = float(np.median(np.diff(time)))
    # Moving mean over one period of the local target frequency.
    window = np.maximum(1, np.round(1.0 / (frequency * dt))).astype(int)
    cumulative = np.concatenate([[0.0], np.cumsum(phase)])
    index = np.arange(time.size)
    lo = np.clip(index - window // 2, 0, time.size)
    hi = np.clip(index + window // 2 + 1, 0, time.size)
    smooth = (cumulative[hi] - cumulative[lo]) / (hi - lo)
    anti = smooth >= 90.0
    # Ignore flips shorter than min_periods.
    changes = np.flatnonzero(np.diff(anti.astype(int))) + 1
    segments = np.split(np.arange(time.size), changes)
    mode = anti.copy()
    for k, segment in enumerate(segments):
        if 0 < k < len(segments) - 1:
            period = 1.0 / float(np.median(frequency[segment]))
            if time[segment[-1]] - time[segment[0]] < min_periods * period:
                mode[segment] = mode[segments[k - 1][-1]]
    events = []
    for k in np.flatnonzero(np.diff(mode.astype(int))) + 1:
        crossing, period = float(time[k]), 1.0 / float(frequency[k])
        if mode[k]:
            # The mean phase can cross 90 deg before the take-over (a lag that grows with the
            # frequency in the ankle strategy): the window reaches past the crossing to where
            # the coordination is clearly anti-phase (ANTI_PHASE_CLEAR_DEG), half a period on.
            clear = np.flatnonzero(smooth[k:] >= ANTI_PHASE_CLEAR_DEG)
            after = float(time[k + clear[0]]) - crossing if clear.size else 0.0
            late = crossing + float(np.clip(after, 0.0, RISE_WINDOW_PERIODS * period)) + 0.5 * period
            guess, window_ = crossing - 1.0, (crossing - 2.0 * period, late)
        else:
            guess = crossing - decay_time * math.log(2)
            window_ = (crossing - 3.0 * decay_time, crossing + period)
        window_ = (max(window_[0], float(time[0])), min(window_[1], float(time[-1])))
        events.append(ShareEvent(float(np.clip(guess, *window_)), "rise" if mode[k] else "decay", window_))
    return ShareSchedule(initial=float(mode[0]), events=tuple(events), rise_time=rise_time, decay_time=decay_time)
