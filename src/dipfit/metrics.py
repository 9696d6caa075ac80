"""Coordination metrics, plain NumPy/SciPy.

- [`relative_phase`][dipfit.metrics.relative_phase]: Hilbert relative phase between ankle and
  hip, degrees in [-180, 180].
- [`step_metrics`][dipfit.metrics.step_metrics]: per frequency step, the mean and SD of |relative phase| over the step's
  periods after the first, peak-to-peak joint amplitudes and torque amplitudes (mean of the
  per-period maxima minus the mean of the minima), and the CoP range.
- [`transition_frequency`][dipfit.metrics.transition_frequency]: where the mean |phase| first
  crosses 90 deg, interpolated linearly in frequency; [`moving_phase`][dipfit.metrics.moving_phase]
  gives the chirp's moving-window version.
- [`hysteresis_width`][dipfit.metrics.hysteresis_width]: up-sweep minus down-sweep transition frequency.
- [`joint_energetics`][dipfit.metrics.joint_energetics]: a joint's mean absolute mechanical power,
  integrated squared torque and a metabolic proxy (Margaria's efficiencies) over a window.
- [`sway_measures`][dipfit.metrics.sway_measures]: sway measures of a centre-of-pressure signal,
  as the PDS authors computed them (below).
- The hallmarks of coordination dynamics, for simulated and recorded data alike:
  [`cycle_phases`][dipfit.metrics.cycle_phases] (the relative phase per target cycle),
  [`phase_fluctuations`][dipfit.metrics.phase_fluctuations] (per step, the SD across cycles:
  critical fluctuations), [`relaxation_time`][dipfit.metrics.relaxation_time] (after a
  perturbation: critical slowing down), [`switching_time`][dipfit.metrics.switching_time] (when
  and how fast a record switches mode, on chirps of different rates) and
  [`persistence`][dipfit.metrics.persistence] (which mode, started inside the hysteresis band,
  persists: multistability). tests/test_hallmarks.py validates each on a linear
  Ornstein-Uhlenbeck phase and on the noisy HKB model (Haken, Kelso & Bunz 1985; Schoener,
  Haken & Kelso 1986), whose linearisation about anti-phase, d psi = -(4 b - a) psi dt + ...,
  gives the relaxation time 1 / (4 b - a) and the variance Q / (2 (4 b - a)).

Angles in, radians; phases out, degrees. The Hilbert transform is taken over the whole record
so that every step sees the same analytic signal, without edge effects at step boundaries.

The tables come out as pandas DataFrames; pandas is imported when one is made, and
[`step_columns`][dipfit.metrics.step_columns] and [`moving_phase_columns`][dipfit.metrics.moving_phase_columns]
give the same columns as NumPy arrays, for the command line, which writes and draws them
without importing pandas.

**Sway measures** ([`sway_measures`][dipfit.metrics.sway_measures],
[`SwayMeasures`][dipfit.metrics.SwayMeasures]) as the PDS authors computed their
per-trial values (``PDSinfoCOP.txt``; reproduced within 0.13 % for subject 13, ``tests/test_forceplate.py``):

- ``path_velocity_m_s``: length of the 2-D (AP, ML) CoP path over the duration (COPvelo;
  Prieto et al. 1996, IEEE Trans Biomed Eng 43:956, "MVELO");
- ``ellipse_area_m2``: area of the 95 % prediction ellipse, its semi-axes from the covariance's
  eigenvalues scaled by the F distribution (Chew 1966, J Am Stat Assoc 61:605; Duarte's
  ``hyperellipsoid``, BMClab) (COParea);
- ``mean_frequency_hz``: the spectral mean frequency of the 2-D CoP, sum f P(f) / sum P(f) of the
  AP and ML power spectra added (Welch: Hann window, segments of half the record, 50 % overlap,
  each segment's mean removed; BMClab ``psd``) (COPmfreq). Prieto's "MFREQ", path velocity over
  2 pi times the mean distance, is a different quantity: it is about twice COPmfreq on these data;
- the antero-posterior variants ``rms_ap_m``, ``range_ap_m``, ``path_velocity_ap_m_s`` and
  ``mean_frequency_ap_hz``.

dipfit 0.1's ``sway_statistics`` keys were AP only: ``rms_m``, ``range_m`` and
``mean_velocity_m_s`` are ``rms_ap_m``, ``range_ap_m`` and ``path_velocity_ap_m_s``;
[`sway_statistics`][dipfit.metrics.sway_statistics] still returns them, and
[`SwayMeasures`][dipfit.metrics.SwayMeasures] answers to them too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from dipfit.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "MARGARIA_EFFICIENCIES",
    "STEP_COLUMNS",
    "VISIT_COLUMNS",
    "Relaxation",
    "SwayMeasures",
    "Switch",
    "analytic_signal",
    "butterworth",
    "cycle_phases",
    "hysteresis_width",
    "joint_energetics",
    "moving_phase",
    "moving_phase_columns",
    "persistence",
    "phase_fluctuations",
    "relative_phase",
    "relaxation_time",
    "step_columns",
    "step_metrics",
    "step_runs",
    "step_visits",
    "sway_measures",
    "sway_statistics",
    "sweep_transitions",
    "switching_time",
    "transition_frequency",
    "whole_periods",
]

#: Columns of ``steps.csv``.
STEP_COLUMNS = (
    "frequency_hz",
    "relative_phase_deg",
    "relative_phase_sd_deg",
    "ankle_ptp_deg",
    "hip_ptp_deg",
    "ankle_torque_amp_nm",
    "hip_torque_amp_nm",
    "cop_min_m",
    "cop_max_m",
)


#: Columns a per-step table gains when a frequency recurs (an up-then-down sweep, a protocol run
#: twice): ``direction`` ("up" or "down": the step's frequency above or below the one before it;
#: the first step takes its successor's direction) and ``visit`` (1 for a frequency's first step,
#: 2 for its second, ...).
VISIT_COLUMNS = ("direction", "visit")


def step_runs(labels) -> list[tuple[int, int, float]]:
    """The steps of a labelling: each run of consecutive samples with one finite label.

    A frequency that comes back (0.10 to 0.65 Hz and down again) is a step at each visit, so
    that its coordination on the way up and on the way down are not averaged together.

    Parameters
    ----------
    labels : array (N,)
        Step frequency of each sample [Hz], NaN outside steps.

    Returns
    -------
    list of (int, int, float)
        ``(first, last + 1, frequency)`` of each run, in time order.
    """
    labels = np.asarray(labels, float)
    finite = np.isfinite(labels)
    change = np.flatnonzero((labels[1:] != labels[:-1]) | (finite[1:] != finite[:-1])) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [labels.size]])
    return [(int(a), int(b), float(labels[a])) for a, b in zip(starts, ends, strict=True)
            if labels.size and finite[a]]


def step_visits(frequencies) -> tuple[list[str], list[int]]:
    """Direction ("up"/"down") and visit number of each step of a sequence of step frequencies.

    Parameters
    ----------
    frequencies : sequence of float
        The steps' frequencies [Hz], in the order they were played.

    Returns
    -------
    (list of str, list of int)
        Each step's direction (the first takes the second's) and its visit of that frequency
        (1 for the first time it is played, 2 for the second, ...).
    """
    f = [float(v) for v in frequencies]
    direction = ["up" if k == 0 or f[k] >= f[k - 1] else "down" for k in range(len(f))]
    if len(f) > 1:
        direction[0] = "up" if f[1] >= f[0] else "down"
    seen: dict[float, int] = {}
    visit = []
    for v in f:
        seen[round(v, 6)] = seen.get(round(v, 6), 0) + 1
        visit.append(seen[round(v, 6)])
    return direction, visit


def sweep_transitions(steps, *, threshold: float = 90.0) -> dict[str, float | None]:
    """The transition frequency of each sweep of a per-step table: on the way up and down.

    The table's rows are cut into sweeps where the frequency turns (at the top, the step at
    the top ends the rise and begins the descent); each sweep's transition is
    [`transition_frequency`][dipfit.metrics.transition_frequency] in its own order. The first
    rising and the first falling sweep are returned.

    Parameters
    ----------
    steps : mapping or DataFrame
        ``frequency_hz`` and ``relative_phase_deg`` per step, in time order.
    threshold : float
        The crossing level [deg], default 90.

    Returns
    -------
    dict
        ``{"up": Hz or None, "down": Hz or None}``; None where there is no such sweep or it
        does not cross.
    """
    f = np.asarray(steps["frequency_hz"], float)
    p = np.asarray(steps["relative_phase_deg"], float)
    out: dict[str, float | None] = {"up": None, "down": None}
    start, found = 0, set()
    for k in range(1, f.size + 1):
        turning = k == f.size or (k >= start + 2 and (f[k] - f[k - 1]) * (f[k - 1] - f[k - 2]) < 0)
        if not turning:
            continue
        part = slice(start, k)
        way = "up" if f[k - 1] >= f[start] else "down"
        if way not in found and k - start >= 3:  # a jump back to the start is no sweep
            out[way] = transition_frequency(f[part], p[part], threshold=threshold)
            found.add(way)
        start = k - 1  # the turning step belongs to both sweeps
    return out


def butterworth(x, cutoff_hz: float, rate_hz: float, *, order: int = 4, kind: str = "low") -> np.ndarray:
    """Zero-phase Butterworth filter (``filtfilt``) along the first axis of ``x``: dipfit's one filter.

    Parameters
    ----------
    x : array (N, ...)
        Samples.
    cutoff_hz : float
        Cutoff frequency [Hz], below the Nyquist frequency.
    rate_hz : float
        Sampling rate [Hz].
    order : int
        Order of the Butterworth filter (doubled by the forward-backward pass).
    kind : str
        ``"low"`` or ``"high"``.

    Returns
    -------
    numpy.ndarray
        The filtered samples, same shape.
    """
    from scipy.signal import butter, filtfilt

    nyquist = 0.5 * rate_hz
    if not 0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {nyquist:g} Hz")
    b, a = butter(order, cutoff_hz / nyquist, btype=kind)
    return filtfilt(b, a, np.asarray(x, float), axis=0)


def analytic_signal(x) -> np.ndarray:
    """x + i H[x] by the FFT, as ``scipy.signal.hilbert`` computes it (tested against it).

    Kept here so that importing dipfit does not import scipy.signal (over half a second).

    Parameters
    ----------
    x : array (..., N)
        Real samples; the transform runs along the last axis.

    Returns
    -------
    numpy.ndarray of complex
        The analytic signal, same shape as ``x``.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    weights = np.zeros(n)
    weights[0] = 1.0
    if n % 2 == 0:
        weights[n // 2] = 1.0
        weights[1 : n // 2] = 2.0
    else:
        weights[1 : (n + 1) // 2] = 2.0
    return np.fft.ifft(np.fft.fft(x) * weights)


def relative_phase(ankle, hip) -> np.ndarray:
    """phi_rel = angle(hilbert(ankle - mean)) - angle(hilbert(hip - mean)), deg in [-180, 180].

    Parameters
    ----------
    ankle : array (N,)
        Ankle angle [rad].
    hip : array (N,)
        Hip angle [rad].

    Returns
    -------
    numpy.ndarray (N,)
        Relative phase of ankle to hip [deg], wrapped to [-180, 180].

    Examples
    --------
    An ankle a quarter period ahead of the hip, then the two in anti-phase (the median leaves
    out the transform's edges):

    >>> import numpy as np
    >>> from dipfit.metrics import relative_phase
    >>> t = np.arange(0, 20, 0.01)
    >>> hip = np.sin(2 * np.pi * 0.5 * t)
    >>> round(float(np.median(relative_phase(np.cos(2 * np.pi * 0.5 * t), hip))), 1)
    90.0
    >>> round(float(np.median(np.abs(relative_phase(-hip, hip)))), 1)
    180.0
    """
    ankle = np.asarray(ankle, dtype=float)
    hip = np.asarray(hip, dtype=float)
    phi = np.angle(analytic_signal(ankle - ankle.mean())) - np.angle(analytic_signal(hip - hip.mean()))
    return np.degrees(np.angle(np.exp(1j * phi)))


def whole_periods(step_phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(period number of each sample, mask of the samples analysed) for one step.

    ``step_phase`` is the target phase from the step's start [rad]. Period k holds the samples
    with k <= phase / 2 pi < k + 1. Kept are the periods after the first (the transient) that are
    complete: the step's phase span plus one sample covers them whole.

    Parameters
    ----------
    step_phase : array (N,)
        Target phase of the step's samples from the step's start [rad].

    Returns
    -------
    cycle : numpy.ndarray of int (N,)
        The period number of each sample.
    keep : numpy.ndarray of bool (N,)
        The samples of the complete periods after the first.
    """
    cycle = np.floor(step_phase / (2 * np.pi) + 1e-9).astype(int)
    span = step_phase[-1] + (step_phase[1] if step_phase.size > 1 else 0.0)
    complete = int(np.floor(span / (2 * np.pi) + 1e-6))
    return cycle, (cycle >= 1) & (cycle < complete)


def _period_extrema(signal: np.ndarray, cycle: np.ndarray) -> tuple[float, float]:
    """Mean of the per-period maxima and of the minima; ``cycle`` numbers the periods."""
    maxima, minima = [], []
    for k in np.unique(cycle):
        part = signal[cycle == k]
        maxima.append(part.max())
        minima.append(part.min())
    return float(np.mean(maxima)), float(np.mean(minima))


def step_metrics(
    time,
    ankle,
    hip,
    labels,
    phase,
    *,
    ankle_torque=None,
    hip_torque=None,
    cop=None,
) -> pd.DataFrame:
    """One row per frequency step with the columns ``STEP_COLUMNS``.

    ``labels`` is the step frequency [Hz] of each sample (NaN outside steps); ``phase`` the
    target phase [rad] (it numbers the periods: period k is ``floor(phase / 2 pi)`` counted
    from the step's start). The first period of each step is left out as the transient.
    Torque and CoP columns are NaN where those signals are not given.

    Parameters
    ----------
    time : array (N,)
        Sample times [s].
    ankle, hip : array (N,)
        Joint angles [rad].
    labels : array (N,)
        Step frequency of each sample [Hz], NaN outside steps.
    phase : array (N,)
        Target phase [rad].
    ankle_torque, hip_torque : array (N,), optional
        Joint torques [N m].
    cop : array (N,), optional
        Centre of pressure [m].

    Returns
    -------
    pandas.DataFrame
        A row per step (each run of samples of one label: a frequency that comes back is a
        step at each visit) with at least two samples in the periods kept, in time order;
        phases in degrees, peak-to-peak angles in degrees, torque amplitudes in N m, CoP range
        in m. When a frequency has more than one step the table also has ``VISIT_COLUMNS``
        (direction "up"/"down", visit 1, 2, ...).
    """
    import pandas as pd

    rows = _step_rows(time, ankle, hip, labels, phase, ankle_torque=ankle_torque, hip_torque=hip_torque, cop=cop)
    return pd.DataFrame(rows, columns=list(_columns(rows)))


def _columns(rows: list[dict]) -> tuple[str, ...]:
    """``STEP_COLUMNS``, and ``VISIT_COLUMNS`` when a frequency has more than one step."""
    return STEP_COLUMNS + VISIT_COLUMNS if any(row["visit"] > 1 for row in rows) else STEP_COLUMNS


def _step_rows(time, ankle, hip, labels, phase, *, ankle_torque=None, hip_torque=None, cop=None,
               phi=None) -> list[dict]:
    """The rows of [`step_metrics`][dipfit.metrics.step_metrics] as dicts (``STEP_COLUMNS``);
    ``phi`` the |relative phase| [deg] of the samples where the caller has it already."""
    ankle, hip = np.asarray(ankle, float), np.asarray(hip, float)
    labels, phase = np.asarray(labels, float), np.asarray(phase, float)
    phi = np.abs(relative_phase(ankle, hip)) if phi is None else phi
    rows = []
    runs = step_runs(labels)
    directions, visits = step_visits([freq for _, _, freq in runs])
    for (first, end, freq), direction, visit in zip(runs, directions, visits, strict=True):
        cycle, keep = whole_periods(phase[first:end] - phase[first])
        if keep.sum() < 2:
            continue
        cycle = cycle[keep]
        row = {"frequency_hz": float(freq), "direction": direction, "visit": visit}
        sel = np.arange(first, end)[keep]
        row["relative_phase_deg"] = float(np.mean(phi[sel]))
        row["relative_phase_sd_deg"] = float(np.std(phi[sel]))
        for name, signal in (("ankle", ankle), ("hip", hip)):
            hi, lo = _period_extrema(signal[sel], cycle)
            row[f"{name}_ptp_deg"] = float(np.degrees(hi - lo))
        for name, signal in (("ankle", ankle_torque), ("hip", hip_torque)):
            if signal is None:
                row[f"{name}_torque_amp_nm"] = np.nan
            else:
                hi, lo = _period_extrema(np.asarray(signal, float)[sel], cycle)
                row[f"{name}_torque_amp_nm"] = hi - lo
        if cop is None:
            row["cop_min_m"] = row["cop_max_m"] = np.nan
        else:
            part = np.asarray(cop, float)[sel]
            row["cop_min_m"], row["cop_max_m"] = float(part.min()), float(part.max())
        rows.append(row)
    return rows


def step_columns(time, ankle, hip, labels, phase, *, ankle_torque=None, hip_torque=None, cop=None,
                 phi=None) -> dict[str, np.ndarray]:
    """[`step_metrics`][dipfit.metrics.step_metrics] as a dict of ``STEP_COLUMNS`` arrays, without
    pandas (the command line writes and draws them so).

    Parameters
    ----------
    time, ankle, hip, labels, phase, ankle_torque, hip_torque, cop
        As [`step_metrics`][dipfit.metrics.step_metrics].
    phi : array (N,), optional
        The samples' |relative phase| [deg] where the caller has it already (else computed).

    Returns
    -------
    dict of str to ndarray
        ``STEP_COLUMNS`` -> one value per step, in time order (and ``VISIT_COLUMNS`` when a
        frequency has more than one step).
    """
    rows = _step_rows(time, ankle, hip, labels, phase, ankle_torque=ankle_torque, hip_torque=hip_torque, cop=cop,
                      phi=phi)
    return {name: np.array([row[name] for row in rows], dtype=object if name == "direction" else float)
            for name in _columns(rows)}


def transition_frequency(frequency, phase_deg, *, threshold: float = 90.0) -> float | None:
    """First frequency where ``phase_deg`` (mean |phi|) crosses ``threshold`` [deg].

    Linear interpolation between the two samples that bracket the crossing. ``frequency`` must
    be in the order of the sweep (increasing for an up sweep, decreasing for a down sweep): the
    crossing is the first one in that order, upward for an up sweep (in-phase to anti-phase)
    and downward for a down sweep. None if the phase never crosses.

    Parameters
    ----------
    frequency : array (K,)
        Step frequencies [Hz] in the order of the sweep.
    phase_deg : array (K,)
        Mean |relative phase| of each step [deg]; pairs with NaN are left out.
    threshold : float
        The crossing level [deg], default 90.

    Returns
    -------
    float or None
        The interpolated crossing frequency [Hz]; None with fewer than two finite samples, if
        the sweep starts past the threshold, or if the phase never crosses.

    Examples
    --------
    >>> from dipfit.metrics import transition_frequency
    >>> round(transition_frequency([0.30, 0.35, 0.40], [2.0, 10.0, 170.0]), 3)
    0.375
    >>> transition_frequency([0.30, 0.35], [2.0, 10.0]) is None
    True
    """
    f = np.asarray(frequency, dtype=float)
    p = np.asarray(phase_deg, dtype=float)
    ok = np.isfinite(f) & np.isfinite(p)
    f, p = f[ok], p[ok]
    if len(f) < 2:
        return None
    rising = f[-1] >= f[0]
    above = p >= threshold if rising else p < threshold
    start_state = above[0]
    if start_state:
        return None  # already past the threshold at the start of the sweep
    idx = np.flatnonzero(above)
    if idx.size == 0:
        return None
    k = idx[0]
    p0, p1 = p[k - 1], p[k]
    weight = (threshold - p0) / (p1 - p0) if p1 != p0 else 0.0
    return float(f[k - 1] + weight * (f[k] - f[k - 1]))


def moving_phase(time, ankle, hip, frequency, *, window_s: float = 20.0, step_s: float = 1.0) -> pd.DataFrame:
    """Moving-window mean |relative phase| for a chirp: columns time_s, frequency_hz, phase_deg.

    Windows of ``window_s`` seconds every ``step_s`` seconds; the frequency is the mean
    instantaneous target frequency in the window.

    Parameters
    ----------
    time : array (N,)
        Sample times [s], increasing.
    ankle, hip : array (N,)
        Joint angles [rad].
    frequency : array (N,)
        Instantaneous target frequency of each sample [Hz].
    window_s : float
        Window length [s], default 20.
    step_s : float
        Spacing of the window centres [s], default 1.

    Returns
    -------
    pandas.DataFrame
        A row per window: ``time_s`` (its centre [s]), ``frequency_hz`` [Hz] and ``phase_deg``
        [deg].
    """
    import pandas as pd

    return pd.DataFrame(moving_phase_columns(time, np.abs(relative_phase(ankle, hip)), frequency,
                                             window_s=window_s, step_s=step_s))


def moving_phase_columns(time, phi, frequency, *, window_s: float = 20.0, step_s: float = 1.0
                         ) -> dict[str, np.ndarray]:
    """The columns of [`moving_phase`][dipfit.metrics.moving_phase] as arrays, without pandas,
    from the samples' |relative phase| ``phi`` [deg].

    Parameters
    ----------
    time : array (N,)
        Sample times [s], increasing.
    phi : array (N,)
        |relative phase| of the samples [deg].
    frequency : array (N,)
        Target frequency of the samples [Hz].
    window_s, step_s : float
        As [`moving_phase`][dipfit.metrics.moving_phase].

    Returns
    -------
    dict of str to ndarray
        ``time_s`` (window centres), ``frequency_hz`` and ``phase_deg`` (window means).
    """
    time = np.asarray(time, float)
    frequency = np.asarray(frequency, float)
    centres = np.arange(time[0] + window_s / 2, time[-1] - window_s / 2 + 1e-9, step_s)
    cumulative = np.concatenate([[0.0], np.cumsum(phi)])
    cumulative_f = np.concatenate([[0.0], np.cumsum(frequency)])
    lo = np.searchsorted(time, centres - window_s / 2)
    hi = np.searchsorted(time, centres + window_s / 2)
    count = np.maximum(hi - lo, 1)
    return {
        "time_s": centres,
        "frequency_hz": (cumulative_f[hi] - cumulative_f[lo]) / count,
        "phase_deg": (cumulative[hi] - cumulative[lo]) / count,
    }


def hysteresis_width(up_transition: float | None, down_transition: float | None) -> float | None:
    """Up-sweep minus down-sweep transition frequency [Hz]; None if either is missing.

    Parameters
    ----------
    up_transition, down_transition : float or None
        Transition frequencies of the up and down sweeps [Hz]
        ([`transition_frequency`][dipfit.metrics.transition_frequency]).

    Returns
    -------
    float or None
        The hysteresis width [Hz].
    """
    if up_transition is None or down_transition is None:
        return None
    return float(up_transition - down_transition)


# -- hallmarks of coordination dynamics: fluctuations, relaxation, switching, multistability -----
# Plain arrays in (a simulated ensemble's or a subject's), so that the model and the people are
# measured alike. Phases in degrees; times in seconds.


def _complete_cycles(target_phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cycle number of each sample, the cycle numbers whose samples span the whole cycle)."""
    cycle = np.floor(target_phase / (2 * np.pi) + 1e-9).astype(int)
    advance = np.max(np.diff(target_phase)) * 1.01 if target_phase.size > 1 else 0.0
    numbers = np.unique(cycle)
    first = np.searchsorted(cycle, numbers, side="left")
    last = np.searchsorted(cycle, numbers, side="right") - 1
    whole = ((target_phase[first] - 2 * np.pi * numbers) <= advance) & \
            ((2 * np.pi * (numbers + 1) - target_phase[last]) <= advance)
    return cycle, numbers[whole]


def cycle_phases(time, phi_deg, target_phase) -> dict[str, np.ndarray]:
    """The relative phase per cycle of the target: its circular mean over each complete cycle.

    A cycle is a 2 pi turn of the target's phase (k <= phase / 2 pi < k + 1); a cycle the record
    cuts is left out.

    Parameters
    ----------
    time : array (N,)
        Sample times [s].
    phi_deg : array (N,)
        Relative phase [deg] ([`relative_phase`][dipfit.metrics.relative_phase]).
    target_phase : array (N,)
        The target's phase, unwrapped and increasing [rad] (a simulation's ``phase``; for a
        recorded target ``numpy.unwrap(numpy.angle(analytic_signal(target - target.mean())))``).

    Returns
    -------
    dict of numpy.ndarray (K,)
        ``cycle`` (its number), ``time_s`` (its middle [s]), ``phase_deg`` (the circular mean of
        the relative phase over it, in [-180, 180] deg), ``samples``.

    Raises
    ------
    DataError
        When the arrays differ in length or the target's phase decreases.
    """
    time, phi, phase = (np.asarray(a, dtype=float).ravel() for a in (time, phi_deg, target_phase))
    if not (time.size == phi.size == phase.size):
        raise DataError(f"time, phi_deg and target_phase have {time.size}, {phi.size} and {phase.size} samples: "
                        "give one value per sample in each")
    if phase.size > 1 and np.any(np.diff(phase) < 0):
        raise DataError("target_phase decreases: give the target's unwrapped phase [rad] (numpy.unwrap)")
    cycle, numbers = _complete_cycles(phase)
    keep = np.isin(cycle, numbers) & np.isfinite(phi)
    index = np.searchsorted(numbers, cycle[keep])
    counts = np.bincount(index, minlength=numbers.size)
    z = np.exp(1j * np.radians(phi[keep]))
    mean = np.bincount(index, z.real, numbers.size) + 1j * np.bincount(index, z.imag, numbers.size)
    centre = np.bincount(index, time[keep], numbers.size) / np.maximum(counts, 1)
    ok = counts > 0
    return {"cycle": numbers[ok], "time_s": centre[ok], "phase_deg": np.degrees(np.angle(mean[ok])),
            "samples": counts[ok]}


def _spread(values_deg: np.ndarray) -> tuple[float, float]:
    """(|circular mean|, SD about it) of phases [deg]: the values unwrapped about their circular
    mean, so that a mode near 180 deg is not folded."""
    centre = np.angle(np.mean(np.exp(1j * np.radians(values_deg))))
    unwrapped = np.degrees(np.angle(np.exp(1j * (np.radians(values_deg) - centre))))
    sd = float(np.std(unwrapped, ddof=1)) if unwrapped.size > 1 else float("nan")
    return abs(float(np.degrees(centre))), sd


def phase_fluctuations(time, phi_deg, target_phase, labels, *, skip: int = 1) -> dict[str, np.ndarray]:
    """Per frequency step: the SD across cycles of the per-cycle relative phase (critical fluctuations).

    Per step, the per-cycle relative phases ([`cycle_phases`][dipfit.metrics.cycle_phases]) after
    the step's first ``skip`` cycles (the transient of the frequency change) give ``sd_deg``, their
    SD about their circular mean (``ddof=1``), and ``phase_deg``, the |circular mean|. For a
    relative phase that fluctuates as a linear Ornstein-Uhlenbeck process of rate k and intensity
    Q about its mean, each cycle's value is a window mean over the period T and the SD is
    ``sqrt(Q / (2 k) 2 (k T - 1 + exp(-k T)) / (k T)^2)`` (tests/test_hallmarks.py).

    Parameters
    ----------
    time : array (N,)
        Sample times [s].
    phi_deg : array (N,)
        Relative phase [deg].
    target_phase : array (N,)
        The target's unwrapped phase [rad].
    labels : array (N,)
        Step label (the step's frequency [Hz]) of each sample.
    skip : int
        Cycles left out at the start of each step, default 1.

    Returns
    -------
    dict of numpy.ndarray
        A value per step in the order of the record: ``frequency_hz``, ``cycles`` (used),
        ``phase_deg``, ``sd_deg`` (NaN with fewer than 2 cycles).

    Raises
    ------
    DataError
        When the arrays differ in length.
    """
    time, phi, phase, labels = (np.asarray(a, dtype=float).ravel() for a in (time, phi_deg, target_phase, labels))
    if not (time.size == phi.size == phase.size == labels.size):
        raise DataError(f"time, phi_deg, target_phase and labels have {time.size}, {phi.size}, {phase.size} and "
                        f"{labels.size} samples: give one value per sample in each")
    rows = {"frequency_hz": [], "cycles": [], "phase_deg": [], "sd_deg": []}
    for start, stop, label in step_runs(labels):
        per = cycle_phases(time[start:stop], phi[start:stop], phase[start:stop] - phase[start])
        values = per["phase_deg"][per["cycle"] >= skip]
        mean, sd = _spread(values) if values.size else (float("nan"), float("nan"))
        for key, value in zip(rows, (label, values.size, mean, sd), strict=True):
            rows[key].append(value)
    return {key: np.asarray(value, dtype=float if key != "cycles" else int) for key, value in rows.items()}


@dataclass(frozen=True)
class Relaxation:
    """An exponential relaxation ``y(t) = amplitude exp(-(t - start) / time) + offset``
    ([`relaxation_time`][dipfit.metrics.relaxation_time])."""

    time: float
    """The relaxation time [s] (NaN when the fit failed)."""
    time_se: float
    """Its standard error from the fit [s] (residuals taken as independent: an ensemble's
    calibration, not one fit, says how far to trust it)."""
    amplitude: float
    """The deviation at ``start`` [unit of the input]."""
    offset: float
    """The value it relaxes to [unit of the input] (the one given, when fixed)."""
    success: bool
    """True when the fit converged to a positive time."""
    message: str
    """What happened, in words."""


def relaxation_time(time, deviation, *, start: float, window: float | None = None,
                    offset: float | None = 0.0) -> Relaxation:
    """The relaxation time of a deviation after a perturbation at ``start`` (critical slowing down).

    The deviation (of a relative phase from its settled value, say, per cycle or per sample) is
    averaged over the trials, then ``amplitude exp(-(t - start) / tau) + offset`` is fitted by
    least squares over ``start <= t <= start + window``, from a log-linear first guess. For a
    linear system relaxing at rate k the mean deviation is exactly ``A exp(-k t)``: tau = 1/k.
    Perturbed and unperturbed trials that share their noise (one seed) give a deviation with the
    noise cancelled to first order: its relaxation is the linear response's.

    Parameters
    ----------
    time : array (N,)
        Times [s].
    deviation : array (N,) or (trials, N)
        The deviation [any unit]; NaN (a fallen trial) is left out of the mean.
    start : float
        When the perturbation ended [s].
    window : float, optional
        How long after ``start`` to fit [s]; default to the end of the record.
    offset : float or None
        The value the deviation relaxes to: fixed (default 0), or None to fit it too.

    Returns
    -------
    Relaxation
        The fitted time, its SE, amplitude and offset.

    Raises
    ------
    DataError
        When ``deviation`` does not have one value per time, or fewer than 3 times fall in the window.
    """
    from scipy.optimize import curve_fit

    time = np.asarray(time, dtype=float).ravel()
    y = np.asarray(deviation, dtype=float)
    y = y[None, :] if y.ndim == 1 else y
    if y.ndim != 2 or y.shape[1] != time.size:
        raise DataError(f"deviation has shape {np.shape(deviation)}: give (N,) or (trials, N) for {time.size} times")
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(np.where(np.isfinite(y), y, np.nan), axis=0) if np.isfinite(y).any() else y[0]
    end = time[-1] if window is None else start + window
    use = (time >= start) & (time <= end) & np.isfinite(mean)
    if use.sum() < 3:
        raise DataError(f"only {int(use.sum())} times fall between start = {start} s and {end} s: give a window "
                        "with at least 3")
    s, v = time[use] - start, mean[use]
    base = 0.0 if offset is None else offset
    head = np.abs(v - base) > 0.2 * np.abs(v[0] - base)
    head[0] = True
    head = head & (np.cumsum(~head) == 0)  # the first run of samples above a fifth of the start
    if head.sum() >= 2:
        slope = np.polyfit(s[head], np.log(np.abs(v[head] - base)), 1)[0]
        guess = -1.0 / slope if slope < 0 else (s[-1] - s[0]) / 3
    else:
        guess = max(s[1] if s.size > 1 else 1.0, (s[-1] - s[0]) / 10)
    amplitude0 = v[0] - base
    try:
        if offset is None:
            params, cov = curve_fit(lambda t, a, tau, c: a * np.exp(-t / tau) + c, s, v, p0=[amplitude0, guess, base],
                                    maxfev=5000)
            a, tau, c = params
        else:
            params, cov = curve_fit(lambda t, a, tau: a * np.exp(-t / tau) + offset, s, v, p0=[amplitude0, guess],
                                    maxfev=5000)
            (a, tau), c = params, float(offset)
        se = float(np.sqrt(cov[1, 1])) if np.all(np.isfinite(cov)) else float("nan")
    except (RuntimeError, ValueError) as exc:
        return Relaxation(float("nan"), float("nan"), float("nan"), float("nan"), False, f"the fit failed: {exc}")
    ok = bool(np.isfinite(tau) and tau > 0)
    return Relaxation(float(tau), se, float(a), float(c), ok,
                      "relaxed" if ok else "no relaxation: the fitted time is not positive")


@dataclass(frozen=True)
class Switch:
    """A switch of coordination mode in a record ([`switching_time`][dipfit.metrics.switching_time]).
    Times [s] and frequencies [Hz] are None where the record does not reach them."""

    time: float | None
    """When |relative phase| crossed the threshold (90 deg) [s], interpolated."""
    frequency: float | None
    """The target's frequency then [Hz] (None without a frequency)."""
    onset: float | None
    """When it left its starting mode: crossed 90 -+ ``band`` on the way [s]."""
    end: float | None
    """When it reached the other: crossed 90 +- ``band`` [s]."""

    @property
    def duration(self) -> float | None:
        """``end - onset`` [s]: how long the switch took."""
        return None if self.onset is None or self.end is None else self.end - self.onset


def _crossing(time: np.ndarray, y: np.ndarray, level: float, rising: bool) -> float | None:
    """The first time ``y`` crosses ``level`` upward (``rising``) or downward, interpolated."""
    above = y >= level if rising else y <= level
    hits = np.flatnonzero(above[1:] & ~above[:-1]) + 1
    if above[0]:
        return float(time[0])
    if not hits.size:
        return None
    k = hits[0]
    return float(time[k - 1] + (level - y[k - 1]) * (time[k] - time[k - 1]) / (y[k] - y[k - 1]))


def switching_time(time, abs_phase_deg, frequency=None, *, threshold: float = 90.0, band: float = 45.0,
                   smooth_s: float = 0.0) -> Switch:
    """When and how fast a record switches mode: |relative phase| crossing ``threshold``.

    The direction is read from the start: below the threshold, an in-phase start rising to
    anti-phase (a chirp up); above it, the reverse. ``onset`` and ``end`` are the crossings of
    ``threshold -+ band`` before and after the switch (45 and 135 deg by default; the onset is the
    last crossing of the starting side's level before the switch), their difference the
    [`duration`][dipfit.metrics.Switch.duration]. Per-cycle values
    ([`cycle_phases`][dipfit.metrics.cycle_phases], their absolute values and middles) suit a
    noisy record; ``smooth_s`` averages per-sample values over a moving window instead.

    Parameters
    ----------
    time : array (N,)
        Times [s], increasing.
    abs_phase_deg : array (N,)
        |relative phase| [deg].
    frequency : array (N,), optional
        The target's frequency at each time [Hz].
    threshold : float
        The level that marks the switch [deg], default 90.
    band : float
        Half-width of the transition band [deg], default 45.
    smooth_s : float
        Moving-average window [s], default 0 (none).

    Returns
    -------
    Switch
        The crossing's time and frequency, the onset, the end.

    Raises
    ------
    DataError
        When the arrays differ in length, or the band does not fit inside [0, 180] deg.
    """
    time = np.asarray(time, dtype=float).ravel()
    y = np.asarray(abs_phase_deg, dtype=float).ravel()
    if y.size != time.size or (frequency is not None and np.size(frequency) != time.size):
        raise DataError(f"time and abs_phase_deg (and frequency) differ in length ({time.size}, {y.size}): give "
                        "one value per time")
    if not (0 < band and 0 <= threshold - band and threshold + band <= 180):
        raise DataError(f"threshold = {threshold} deg and band = {band} deg: the band must lie inside [0, 180] deg")
    if smooth_s > 0 and time.size > 1:
        width = max(1, int(round(smooth_s / np.median(np.diff(time)))))
        finite = np.isfinite(y)
        kernel = np.ones(width)
        # The mean of the finite values inside each window, the edges' windows cut short.
        with np.errstate(invalid="ignore"):
            y = np.convolve(np.where(finite, y, 0.0), kernel, mode="same") / np.convolve(finite * 1.0, kernel,
                                                                                         mode="same")
    ok = np.isfinite(y)
    time, y = time[ok], y[ok]
    f = None if frequency is None else np.asarray(frequency, dtype=float).ravel()[ok]
    if time.size < 2:
        return Switch(None, None, None, None)
    rising = y[0] < threshold
    crossed = _crossing(time, y, threshold, rising)
    if crossed is None:
        return Switch(None, None, None, None)
    k = int(np.searchsorted(time, crossed))
    start_level, end_level = (threshold - band, threshold + band) if rising else (threshold + band, threshold - band)
    before = y[: k + 1]
    # The onset: the last time before the switch that the phase was on its starting side.
    back = _crossing(time[: k + 1][::-1], before[::-1], start_level, not rising)
    onset = None if back is None else back
    end = _crossing(time[k:], y[k:], end_level, rising) if k < time.size else None
    freq = None if f is None else float(np.interp(crossed, time, f))
    return Switch(crossed, freq, onset, end)


def persistence(cycle_abs_phase_deg, start_deg: float, *, margin: float = 45.0) -> np.ndarray:
    """Per trial: whether a mode persisted, |relative phase| staying within ``margin`` of where it started.

    Multistability: trials started in each mode at the same frequency (inside the hysteresis
    band both persist; outside it one gives way).

    Parameters
    ----------
    cycle_abs_phase_deg : array (K,) or (trials, K)
        Per-cycle |relative phase| [deg] over the test; NaN (a fallen trial) counts as not persisting.
    start_deg : float
        The starting mode [deg]: 0 for in-phase, 180 for anti-phase.
    margin : float
        How far from it a cycle may lie [deg], default 45.

    Returns
    -------
    numpy.ndarray of bool (trials,)
        True where every cycle stayed within ``margin`` of ``start_deg``.

    Raises
    ------
    DataError
        For a margin outside (0, 90] deg or a start outside [0, 180] deg.
    """
    if not (0 < margin <= 90) or not (0 <= start_deg <= 180):
        raise DataError(f"start_deg = {start_deg} and margin = {margin}: need a start in [0, 180] deg and a margin "
                        "in (0, 90] deg")
    values = np.asarray(cycle_abs_phase_deg, dtype=float)
    values = values[None, :] if values.ndim == 1 else values
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(values - start_deg) <= margin, axis=1)


# -- sway measures of a centre-of-pressure signal -----------------------------------------------
@dataclass(frozen=True)
class SwayMeasures:
    """Sway measures of a CoP recording (module docstring, "Sway measures", for the definitions and sources).

    Attributes
    ----------
    path_velocity_m_s : float
        2-D (AP + ML) path length over the duration [m/s] (PDS COPvelo); NaN without ML.
    ellipse_area_m2 : float
        Area of the 95 % prediction ellipse [m^2] (PDS COParea); NaN without ML.
    mean_frequency_hz : float
        Spectral mean frequency of the 2-D CoP [Hz] (PDS COPmfreq); NaN without ML.
    rms_ap_m : float
        RMS distance of the AP CoP from its mean [m].
    range_ap_m : float
        Range (max - min) of the AP CoP [m].
    path_velocity_ap_m_s : float
        AP path length over the duration [m/s].
    mean_frequency_ap_hz : float
        Spectral mean frequency of the AP CoP [Hz].
    duration_s : float
        Last minus first sample time [s].
    samples : int
        Number of samples.
    """

    path_velocity_m_s: float
    ellipse_area_m2: float
    mean_frequency_hz: float
    rms_ap_m: float
    range_ap_m: float
    path_velocity_ap_m_s: float
    mean_frequency_ap_hz: float
    duration_s: float
    samples: int

    #: dipfit 0.1's AP-only keys, still answered by ``measures[key]``.
    OLD_KEYS: ClassVar[dict[str, str]] = {"rms_m": "rms_ap_m", "range_m": "range_ap_m",
                                          "mean_velocity_m_s": "path_velocity_ap_m_s"}

    def __getitem__(self, key: str) -> float:
        name = self.OLD_KEYS.get(key, key)
        if name not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, name)

    def to_dict(self) -> dict[str, float]:
        """The measures by name (SI units in the names).

        Returns
        -------
        dict
            Field name -> value: the nine fields, ``samples`` an int, the others floats.
        """
        return asdict(self)


def _mean_frequency(signals: list[np.ndarray], rate: float) -> float:
    from scipy.signal import welch

    n = signals[0].size
    power = None
    for signal in signals:
        frequency, p = welch(signal, rate, window="hann", nperseg=int(np.ceil(n / 2)), detrend="constant")
        power = p if power is None else power + p
    return float(np.trapezoid(frequency * power, frequency) / np.trapezoid(power, frequency))


def sway_measures(time, ap, ml=None) -> SwayMeasures:
    """Sway measures of an antero-posterior (and medio-lateral) CoP signal.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times [s], evenly spaced.
    ap, ml : array_like, shape (n,)
        CoP along the antero-posterior and medio-lateral axes [m]; without ``ml`` the 2-D
        measures are NaN.

    Returns
    -------
    SwayMeasures
        The measures of the module docstring.

    Raises
    ------
    DataError
        If the arrays are not 1-D of the same length, have fewer than 20 samples or a NaN, or
        time does not increase in even steps.
    """
    time, ap = np.asarray(time, float), np.asarray(ap, float)
    ml = None if ml is None else np.asarray(ml, float)
    signals = [ap] if ml is None else [ap, ml]
    if time.ndim != 1 or any(s.shape != time.shape for s in signals):
        raise DataError("sway measures: time and CoP must be 1-D arrays of the same length")
    if time.size < 20:
        raise DataError(f"sway measures: only {time.size} samples; give at least 20")
    bad = ~np.isfinite(time) | np.any([~np.isfinite(s) for s in signals], axis=0)
    if bad.any():
        raise DataError(f"sway measures: {int(bad.sum())} samples are NaN (the first at sample "
                        f"{int(np.flatnonzero(bad)[0])}): the CoP is undefined there (nobody, or not all of "
                        "the weight, on the plates); choose a stretch of frames without them")
    dt = np.diff(time)
    if np.any(dt <= 0) or np.ptp(dt) > 0.01 * np.median(dt):
        raise DataError("sway measures: time must increase in even steps; resample the CoP first")
    duration, rate = float(time[-1] - time[0]), float(1.0 / np.median(dt))
    ap_path = float(np.sum(np.abs(np.diff(ap))))
    ap_stats = {
        "rms_ap_m": float(np.sqrt(np.mean((ap - ap.mean()) ** 2))),
        "range_ap_m": float(ap.max() - ap.min()),
        "path_velocity_ap_m_s": ap_path / duration,
        "mean_frequency_ap_hz": _mean_frequency([ap], rate),
    }
    if ml is None:
        planar = {"path_velocity_m_s": np.nan, "ellipse_area_m2": np.nan, "mean_frequency_hz": np.nan}
    else:
        from scipy.stats import f as fisher

        n = time.size
        covariance = np.cov(np.vstack([ap, ml]))
        scale = fisher.ppf(0.95, 2, n - 2) * 2 * (n - 1) * (n + 1) / (n * (n - 2))
        planar = {
            "path_velocity_m_s": float(np.sum(np.hypot(np.diff(ap), np.diff(ml)))) / duration,
            "ellipse_area_m2": float(np.pi * scale * np.sqrt(np.linalg.det(covariance))),
            "mean_frequency_hz": _mean_frequency([ap, ml], rate),
        }
    return SwayMeasures(**planar, **ap_stats, duration_s=duration, samples=int(time.size))


def sway_statistics(time, cop) -> dict[str, float]:
    """dipfit 0.1's AP-only statistics: ``rms_m`` [m], ``range_m`` [m], ``mean_velocity_m_s``
    [m/s] (now [`sway_measures`][dipfit.metrics.sway_measures]' ``rms_ap_m``, ``range_ap_m``,
    ``path_velocity_ap_m_s``).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times [s], evenly spaced.
    cop : array_like, shape (n,)
        Antero-posterior CoP [m].

    Returns
    -------
    dict of str to float
        ``rms_m``, ``range_m`` and ``mean_velocity_m_s``.

    Raises
    ------
    DataError
        From [`sway_measures`][dipfit.metrics.sway_measures]: arrays of different
        lengths, fewer than 20 samples, NaN, or uneven time steps.
    """
    measures = sway_measures(time, cop)
    return {old: measures[old] for old in SwayMeasures.OLD_KEYS}


#: Muscle efficiencies of positive and negative mechanical work (Margaria 1968, "Positive and
#: negative work performances and their efficiencies in human locomotion", Int Z Angew Physiol
#: 25:339-351): 0.25 for shortening, -1.20 for lengthening contractions.
MARGARIA_EFFICIENCIES = (0.25, -1.20)


def joint_energetics(time, omega, tau, *, efficiencies: tuple[float, float] = MARGARIA_EFFICIENCIES) -> dict:
    """Mechanical and metabolic cost of one joint over a window (a step's steady periods).

    With the joint power ``P = tau * omega``, over the window's duration ``T``:

    - ``mean_abs_power_w``: ``(1/T) integral |P| dt`` [W];
    - ``positive_work_j``, ``negative_work_j``: ``integral max(P, 0) dt`` and ``integral
      min(P, 0) dt`` [J];
    - ``torque_squared_n2m2s``: ``integral tau^2 dt`` [N^2 m^2 s], and ``mean_squared_torque_n2m2``
      its mean over the window [N^2 m^2] (the effort criterion of Crowninshield & Brand 1981,
      J Biomech 14:793, on the joint torque);
    - ``metabolic_power_w``: ``(W+ / e+ + W- / e-) / T`` [W], the mechanical work charged at the
      efficiencies of positive and negative work (``e+ = 0.25``, ``e- = -1.20``, Margaria 1968).

    The torque is the net joint torque (as inverse dynamics gives it from a lab's recording); the
    passive joints' share is in it, so the proxy charges elastic work too: an upper bound of the
    active cost. Integrals by the trapezoidal rule.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times [s], increasing.
    omega : array_like, shape (n,)
        Joint angular velocity [rad/s].
    tau : array_like, shape (n,)
        Joint torque [N m].
    efficiencies : (float, float)
        Efficiencies of positive (> 0) and negative (< 0) work.

    Returns
    -------
    dict of str to float
        The keys above and ``duration_s``.

    Raises
    ------
    DataError
        For arrays of different lengths, fewer than two samples, values that are not finite,
        times that do not increase, or efficiencies of the wrong signs.
    """
    time, omega, tau = (np.asarray(a, dtype=float).ravel() for a in (time, omega, tau))
    if not (time.size == omega.size == tau.size):
        raise DataError(f"joint_energetics: time, omega and tau have {time.size}, {omega.size} and {tau.size} "
                        "samples; give one value of each per sample")
    if time.size < 2:
        raise DataError(f"joint_energetics: {time.size} sample(s); a window needs at least two")
    if not (np.all(np.isfinite(time)) and np.all(np.isfinite(omega)) and np.all(np.isfinite(tau))):
        raise DataError("joint_energetics: time, omega or tau has NaN or infinite values; cut the window "
                        "to the finite samples (a simulation that fell ends at the fall)")
    if np.any(np.diff(time) <= 0):
        raise DataError("joint_energetics: the times do not increase; give the samples in time order")
    positive, negative = efficiencies
    if not (positive > 0 and negative < 0):
        raise DataError(f"efficiencies = {efficiencies}: give (positive work's > 0, negative work's < 0), "
                        f"as Margaria's {MARGARIA_EFFICIENCIES}")
    power = tau * omega
    duration = float(time[-1] - time[0])
    w_pos = float(np.trapezoid(np.maximum(power, 0.0), time))
    w_neg = float(np.trapezoid(np.minimum(power, 0.0), time))
    squared = float(np.trapezoid(tau**2, time))
    return {"duration_s": duration, "mean_abs_power_w": float(np.trapezoid(np.abs(power), time)) / duration,
            "positive_work_j": w_pos, "negative_work_j": w_neg, "torque_squared_n2m2s": squared,
            "mean_squared_torque_n2m2": squared / duration,
            "metabolic_power_w": (w_pos / positive + w_neg / negative) / duration}
