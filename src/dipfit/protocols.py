"""Target protocols: the head tracks x_target(t) = offset + A sin(phi(t)), phase continuous.

- [`stepped`][dipfit.protocols.stepped]: the paper's protocol (section II-A): 0.10 to 0.65 Hz by 0.05 Hz, 10 periods
  at each frequency, 10 cm amplitude; or any list of frequencies.
- [`chirp`][dipfit.protocols.chirp]: frequency changing linearly in time (section V: "up-chirped from 0.1 Hz to
  1 Hz"; ``chirp("down")`` the reverse).
- [`read_protocol`][dipfit.protocols.read_protocol]: a designed stepped protocol from its CSV
  (``dipfit design`` writes ``design.csv``): each step its own frequency and periods.

A protocol knows its instantaneous frequency and phase at any time and labels each sample with
the step it belongs to (the step's frequency for stepped protocols, NaN for chirps).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dipfit.errors import ProtocolError
from dipfit.limits import require_memory, simulation_memory

__all__ = [
    "PAPER_AMPLITUDE",
    "PAPER_FREQUENCIES",
    "PAPER_PERIODS",
    "Protocol",
    "chirp",
    "protocol_by_name",
    "read_protocol",
    "stepped",
]

#: Target amplitude [m], paper section II-A ("sinusoidal with 10cm amplitude").
PAPER_AMPLITUDE = 0.10
#: Frequency steps [Hz], paper section II-A ("from 0.1Hz to 0.65Hz by 0.05Hz steps").
PAPER_FREQUENCIES = tuple(round(0.10 + 0.05 * k, 2) for k in range(12))
#: Periods per step, paper section II-A ("during 10 periods").
PAPER_PERIODS = 10
#: Chirp range [Hz], paper section V ("up-chirped from 0.1Hz to 1Hz").
CHIRP_RANGE = (0.1, 1.0)
#: Sampling rate [Hz] at which a protocol's size is estimated before it is built: the default
#: of ``dipfit.simulation.SAMPLE_RATE`` (simulate imports protocols, not the reverse).
ESTIMATE_RATE = 100.0
#: Default chirp duration [s]. The paper does not give it; 300 s makes the sweep slow
#: (0.003 Hz/s, about 3 periods per 0.01 Hz near 0.5 Hz) so the coordination has time to settle.
CHIRP_DURATION = 300.0


@dataclass(frozen=True)
class Protocol:
    """A target protocol. Times in s, frequencies in Hz, positions in m.

    ``kind`` is ``"stepped"``, ``"chirp-up"`` or ``"chirp-down"``. For stepped protocols
    ``frequencies`` are the steps and ``boundaries`` their start times plus the end time; for
    chirps ``frequencies`` is ``(f_start, f_end)`` and ``boundaries`` is ``(0, duration)``.
    """

    kind: str
    frequencies: tuple[float, ...]
    boundaries: tuple[float, ...]
    amplitude: float = PAPER_AMPLITUDE
    offset: float | None = None
    """Centre of the target [m from the ankle]. None: the subject's standing head position,
    chosen by [`simulate`][dipfit.simulation.simulate] (the posture with the centre of mass over mid-foot)."""

    @property
    def duration(self) -> float:
        """Total duration [s]."""
        return self.boundaries[-1]

    @property
    def is_chirp(self) -> bool:
        """True for ``chirp-up`` and ``chirp-down``, False for ``stepped``."""
        return self.kind.startswith("chirp")

    def _segment(self, t) -> np.ndarray:
        """Index of the step that contains each time (stepped protocols)."""
        index = np.searchsorted(self.boundaries, np.asarray(t, dtype=float), side="right") - 1
        return np.clip(index, 0, len(self.frequencies) - 1)

    def frequency(self, t, *, segment_time=None) -> np.ndarray:
        """Instantaneous frequency [Hz] at times t [s].

        ``segment_time`` (same shape as t) chooses the step by another time: an integrator
        evaluates all stages of a step with the step's own sinusoid, on both sides of a boundary.

        Parameters
        ----------
        t : float or array_like
            Times [s].
        segment_time : float or array_like, optional
            Times [s], same shape as ``t``, that choose the step of each entry (stepped
            protocols; ignored by chirps). Default: ``t`` itself.

        Returns
        -------
        numpy.ndarray
            Frequency [Hz], shape of ``t``. A chirp's is clipped to its range outside
            [0, duration]; a stepped protocol gives the first step before 0 and the last after
            the end.
        """
        t = np.asarray(t, dtype=float)
        if self.is_chirp:
            f0, f1 = self.frequencies
            return f0 + (f1 - f0) * np.clip(t, 0, self.duration) / self.duration
        return np.asarray(self.frequencies)[self._segment(t if segment_time is None else segment_time)]

    def phase(self, t, *, segment_time=None) -> np.ndarray:
        """Target phase phi(t) [rad], continuous, phi(0) = 0.

        Parameters
        ----------
        t : float or array_like
            Times [s].
        segment_time : float or array_like, optional
            Times [s] that choose the step of each entry, as in
            [`frequency`][dipfit.protocols.Protocol.frequency]. Default: ``t`` itself.

        Returns
        -------
        numpy.ndarray
            Phase [rad], shape of ``t``; continuous across the steps.
        """
        t = np.asarray(t, dtype=float)
        if self.is_chirp:
            f0, f1 = self.frequencies
            return 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / self.duration)
        return self._stepped_phase(t, self._segment(t if segment_time is None else segment_time))

    def _stepped_phase(self, t: np.ndarray, index: np.ndarray) -> np.ndarray:
        """The phase [rad] of a stepped protocol at times ``t`` in the steps ``index``."""
        starts = np.asarray(self.boundaries[:-1])
        freqs = np.asarray(self.frequencies)
        phase_at_start = 2 * np.pi * np.concatenate([[0.0], np.cumsum(freqs * np.diff(self.boundaries))])
        return phase_at_start[index] + 2 * np.pi * freqs[index] * (t - starts[index])

    def target(self, t, *, segment_time=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Target position [m], velocity [m/s] and acceleration [m/s^2] at times t.

        Parameters
        ----------
        t : float or array_like
            Times [s].
        segment_time : float or array_like, optional
            Times [s] that choose the step of each entry, as in
            [`frequency`][dipfit.protocols.Protocol.frequency]. Default: ``t`` itself.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray, numpy.ndarray)
            Position [m from the ankle, forward], velocity [m/s] and acceleration [m/s^2], each
            of the shape of ``t``. A chirp's acceleration includes the term of its changing
            frequency.

        Raises
        ------
        ProtocolError
            If ``offset`` is None (the target centre is not set).
        """
        if self.offset is None:
            raise ProtocolError("the target centre (offset) is not set: give offset= in metres, "
                                "or let dipfit.simulation choose the subject's standing position")
        if self.is_chirp:
            phi = self.phase(t)
            omega = 2 * np.pi * self.frequency(t)
        else:  # the step of each time found once for the phase and the frequency
            t = np.asarray(t, dtype=float)
            index = self._segment(t if segment_time is None else segment_time)
            phi = self._stepped_phase(t, index)
            omega = 2 * np.pi * np.asarray(self.frequencies)[index]
        a = self.amplitude
        sine, cosine = np.sin(phi), np.cos(phi)
        acceleration = -a * omega**2 * sine
        if self.is_chirp:  # d(omega)/dt term of the chirp
            f0, f1 = self.frequencies
            acceleration = acceleration + a * cosine * 2 * np.pi * (f1 - f0) / self.duration
        return self.offset + a * sine, a * omega * cosine, acceleration

    def aligned(self, dt: float) -> Protocol:
        """The same protocol with each frequency change moved to the nearest multiple of dt [s].

        The target velocity jumps where the frequency changes; a fixed-step integrator keeps
        its order only if no step straddles a jump. The shift is at most dt / 2 per boundary
        (5 ms at 100 Hz, 0.003 periods at 0.65 Hz). Chirps are returned unchanged.

        Parameters
        ----------
        dt : float
            Sampling interval [s].

        Returns
        -------
        Protocol
            A copy with ``boundaries`` rounded to multiples of ``dt``; ``self`` for a chirp.

        Raises
        ------
        ProtocolError
            If two boundaries round to the same sample (a step shorter than ``dt``).
        """
        if self.is_chirp:
            return self
        snapped = tuple(float(b) for b in np.round(np.asarray(self.boundaries) / dt) * dt)
        if len(set(snapped)) != len(snapped):
            raise ProtocolError(f"a step is shorter than the sampling interval {dt} s")
        return replace(self, boundaries=snapped)

    def step_labels(self, t) -> np.ndarray:
        """The step (its frequency, Hz) of each time; NaN for chirps and past the end.

        Parameters
        ----------
        t : float or array_like
            Times [s].

        Returns
        -------
        numpy.ndarray
            The frequency [Hz] of the step containing each time, shape of ``t``; NaN for a
            chirp and for times before 0 or after the end.
        """
        t = np.asarray(t, dtype=float)
        if self.is_chirp:
            return np.full(t.shape, np.nan)
        labels = self.frequency(t).astype(float)
        labels[(t < 0) | (t > self.duration)] = np.nan
        return labels


def stepped(
    frequencies=PAPER_FREQUENCIES,
    *,
    periods: float = PAPER_PERIODS,
    amplitude: float = PAPER_AMPLITUDE,
    offset: float | None = None,
    direction: str = "up",
) -> Protocol:
    """Constant-frequency steps of ``periods`` periods each (paper section II-A by default).

    Parameters
    ----------
    frequencies : float or sequence of float, optional
        The steps' frequencies [Hz], in the order run; each given once, positive and at most
        5 Hz. Default ``PAPER_FREQUENCIES``, 0.10 to 0.65 Hz by 0.05 Hz.
    periods : float, optional
        Periods per step, default ``PAPER_PERIODS`` (10); a step lasts ``periods / f`` [s].
    amplitude : float, optional
        Target amplitude A [m], positive and at most 0.5 m; default ``PAPER_AMPLITUDE`` (0.10 m).
    offset : float or None, optional
        Target centre [m from the ankle], within 0.5 m of it; None (default) lets
        [`simulate`][dipfit.simulation.simulate] centre it on the subject's standing head position.
    direction : {"up", "up-down"}, optional
        ``"up"`` (default): the frequencies in the order given. ``"up-down"``: given in
        increasing order, they are run up and then back down, the top frequency once (0.10 to
        0.65 Hz and down to 0.10 Hz: 23 steps, 12 on the way up, 11 on the way down), to show
        the hysteresis of the transition in one trial.

    Returns
    -------
    Protocol
        Kind ``"stepped"``, its boundaries the steps' start times [s] plus the end time.

    Raises
    ------
    ProtocolError
        If ``frequencies`` is empty, holds a value that is not positive, above 5 Hz or given
        twice, or is not increasing with ``direction="up-down"``; if ``direction`` is unknown;
        if ``periods`` or ``amplitude`` is not positive, the amplitude above 0.5 m or the
        offset more than 0.5 m from the ankle; or if the protocol is too long to simulate in the
        memory of this machine.

    Examples
    --------
    The paper's protocol: 12 steps of 10 periods, 436 s; a short one of two steps:

    >>> import dipfit as dp
    >>> protocol = dp.stepped()
    >>> len(protocol.frequencies), round(protocol.boundaries[-1], 1)
    (12, 436.0)
    >>> dp.stepped([0.2, 0.5], periods=4).boundaries
    (0.0, 20.0, 28.0)
    """
    freqs = tuple(float(f) for f in np.atleast_1d(frequencies))
    if not freqs:
        raise ProtocolError("frequencies: empty; give at least one frequency in Hz")
    if direction not in ("up", "up-down"):
        raise ProtocolError(f"direction = {direction!r}: must be 'up' or 'up-down'")
    if not all(np.isfinite(f) and f > 0 for f in freqs):
        raise ProtocolError(f"frequencies = {freqs}: every frequency must be positive, in Hz")
    if max(freqs) > 5.0:
        raise ProtocolError(f"frequencies up to {max(freqs)} Hz: above 5 Hz is not a postural "
                            "tracking task; give frequencies in Hz, not rad/s or mHz")
    twice = sorted({f for f in freqs if freqs.count(f) > 1})
    if twice:
        raise ProtocolError(f"frequencies = {freqs}: {twice} Hz given more than once; a step is labelled by its "
                            "frequency, so every metric would merge them: give each frequency once (a down-sweep "
                            "is a second protocol, or direction='up-down')")
    if direction == "up-down":
        if list(freqs) != sorted(freqs):
            raise ProtocolError(f"frequencies = {freqs}: direction='up-down' runs them up and back down; give them "
                                "in increasing order")
        freqs = freqs + freqs[-2::-1]
    _check_positive("periods", periods, "")
    _check_amplitude(amplitude)
    with np.errstate(over="ignore"):
        durations = periods / np.asarray(freqs)
    _check_size(float(np.sum(durations)), f"{periods:g} periods of {', '.join(f'{f:g}' for f in freqs)} Hz",
                "give fewer periods or higher frequencies (the paper: 10 periods of 0.10-0.65 Hz, 436 s)")
    boundaries = tuple(np.concatenate([[0.0], np.cumsum(durations)]).tolist())
    return Protocol("stepped", freqs, boundaries, float(amplitude), _offset(offset))


def chirp(
    direction: str = "up",
    *,
    f_range: tuple[float, float] = CHIRP_RANGE,
    duration: float = CHIRP_DURATION,
    amplitude: float = PAPER_AMPLITUDE,
    offset: float | None = None,
) -> Protocol:
    """Linear chirp over ``f_range`` [Hz] in ``duration`` [s]; ``"down"`` sweeps it in reverse.

    Parameters
    ----------
    direction : {"up", "down"}, optional
        ``"up"`` (default) sweeps from the low to the high frequency, ``"down"`` the reverse.
    f_range : (float, float), optional
        Lowest and highest frequency [Hz], 0 < low < high; default ``CHIRP_RANGE``, (0.1, 1.0) Hz
        (paper section V).
    duration : float, optional
        Sweep duration [s], positive; default ``CHIRP_DURATION`` (300 s).
    amplitude : float, optional
        Target amplitude A [m], positive and at most 0.5 m; default ``PAPER_AMPLITUDE`` (0.10 m).
    offset : float or None, optional
        Target centre [m from the ankle], within 0.5 m of it; None (default) lets
        [`simulate`][dipfit.simulation.simulate] centre it on the subject's standing head position.

    Returns
    -------
    Protocol
        Kind ``"chirp-up"`` or ``"chirp-down"``, its frequencies (f_start, f_end) [Hz] and its
        boundaries (0, duration) [s].

    Raises
    ------
    ProtocolError
        If ``direction`` is not ``"up"`` or ``"down"``, ``f_range`` is not 0 < low < high,
        ``duration`` or ``amplitude`` is not positive, the amplitude is above 0.5 m, the offset
        more than 0.5 m from the ankle, or the chirp too long to simulate in this machine's memory.
    """
    if direction not in ("up", "down"):
        raise ProtocolError(f"direction = {direction!r}: must be 'up' or 'down'")
    low, high = (float(f) for f in f_range)
    if not (0 < low < high):
        raise ProtocolError(f"f_range = {f_range}: need 0 < low < high, in Hz")
    _check_positive("duration", duration, "s")
    _check_amplitude(amplitude)
    _check_size(float(duration), "a chirp", "give a shorter --chirp-duration (default 300 s)")
    freqs = (low, high) if direction == "up" else (high, low)
    return Protocol(f"chirp-{direction}", freqs, (0.0, float(duration)), float(amplitude), _offset(offset))


def protocol_by_name(name: str, **options) -> Protocol:
    """``"stepped"``, ``"chirp-up"`` or ``"chirp-down"`` with keyword options.

    Parameters
    ----------
    name : {"stepped", "chirp-up", "chirp-down"} or str
        The protocol, as ``dipfit simulate --protocol`` names it, or the path of a designed
        protocol's CSV (ending ``.csv``: [`read_protocol`][dipfit.protocols.read_protocol]).
    **options
        Keyword options of [`stepped`][dipfit.protocols.stepped] or
        [`chirp`][dipfit.protocols.chirp] (not ``direction``, which the name gives).

    Returns
    -------
    Protocol
        The protocol built by ``stepped(**options)`` or ``chirp(direction, **options)``.

    Raises
    ------
    ProtocolError
        If ``name`` is unknown, or as [`stepped`][dipfit.protocols.stepped] and
        [`chirp`][dipfit.protocols.chirp] raise for bad options.
    """
    if name.endswith(".csv"):
        if options:
            raise ProtocolError(f"{name}: a designed protocol gives its own steps and amplitude; drop "
                                f"{', '.join(sorted(options))}")
        return read_protocol(name)
    if name == "stepped":
        return stepped(**options)
    if name in ("chirp-up", "chirp-down"):
        return chirp(name.split("-")[1], **options)
    raise ProtocolError(f"protocol {name!r}: unknown; choose stepped, chirp-up or chirp-down")


def _offset(offset: float | None) -> float | None:
    if offset is None:
        return None
    if not np.isfinite(offset) or abs(offset) > 0.5:
        raise ProtocolError(f"offset = {offset} m: the target centre must lie within 0.5 m of the ankle; "
                            "give it in metres")
    return float(offset)


def _check_amplitude(amplitude: float) -> None:
    _check_positive("amplitude", amplitude, "m")
    if amplitude > 0.5:
        raise ProtocolError(f"amplitude = {amplitude} m: a head-tracking target moves centimetres (the paper: "
                            "0.10 m); give it in metres")


def _check_size(duration: float, what: str, fix: str) -> None:
    """Refuse a protocol too long to simulate on this machine, from its number of samples at
    ``ESTIMATE_RATE``, before anything is allocated (dipfit.limits has the measured figures)."""
    if not np.isfinite(duration):
        raise ProtocolError(f"the protocol ({what}) does not end: its duration is {duration} s; {fix}")
    samples = duration * ESTIMATE_RATE
    require_memory(simulation_memory(samples),
                   f"the protocol ({what}: {duration:.4g} s, {samples:.3g} samples at {ESTIMATE_RATE:g} Hz)", fix,
                   ProtocolError)


def _check_positive(name: str, value: float, unit: str) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ProtocolError(f"{name} = {value} {unit}: must be positive".replace("  ", " "))


#: The columns of a designed protocol's CSV (``dipfit design``'s ``design.csv``).
DESIGN_COLUMNS = ("frequency_hz", "periods", "amplitude_m")


def read_protocol(path) -> Protocol:
    """The stepped protocol of a ``design.csv`` (what ``dipfit design`` writes): a row per step
    in the order run, columns ``frequency_hz``, ``periods`` and ``amplitude_m`` (one value for every
    step), optionally ``offset_m`` (the target's centre [m from the ankle]; default the subject's
    standing position); other columns are ignored.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    Protocol
        Kind ``"stepped"``, each step lasting its ``periods / frequency_hz`` seconds.

    Raises
    ------
    ProtocolError
        If the file is not a table with those columns, a value is not a number, a frequency is
        given twice or is not positive, a step has fewer than two periods, the amplitudes differ or
        the offsets differ.
    OSError
        If the file cannot be read.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from dipfit.protocols import read_protocol
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "design.csv"
    >>> _ = path.write_text("frequency_hz,periods,amplitude_m\\n0.2,4,0.08\\n0.5,6,0.08\\n")
    >>> read_protocol(path).boundaries
    (0.0, 20.0, 32.0)
    """
    import pandas as pd

    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"{path}: not a CSV table ({str(exc).splitlines()[0]}); give the design.csv "
                            "that dipfit design wrote") from None
    missing = [c for c in DESIGN_COLUMNS if c not in table.columns]
    if missing:
        raise ProtocolError(f"{path}: no column {', '.join(missing)}; a designed protocol has the columns "
                            f"{', '.join(DESIGN_COLUMNS)} (dipfit design writes them)")
    if table.empty:
        raise ProtocolError(f"{path}: no step; give a row per step")
    try:
        values = {c: table[c].to_numpy(float) for c in (*DESIGN_COLUMNS, "offset_m") if c in table.columns}
    except ValueError:
        raise ProtocolError(f"{path}: a value of {', '.join(DESIGN_COLUMNS)} is not a number; give numbers "
                            "(Hz, periods, m)") from None
    periods = values["periods"]
    if not np.all(np.isfinite(periods) & (periods >= 2)):
        raise ProtocolError(f"{path}: periods {periods.tolist()}: every step needs at least 2 periods (the fit "
                            "needs two)")
    amplitudes = values["amplitude_m"]
    if np.ptp(amplitudes) > 0:
        raise ProtocolError(f"{path}: amplitudes {sorted(set(amplitudes.tolist()))} m differ; a protocol has one "
                            "amplitude: give the same amplitude_m on every row")
    offset = None
    if "offset_m" in values:
        if np.ptp(values["offset_m"]) > 0 or not np.isfinite(values["offset_m"][0]):
            raise ProtocolError(f"{path}: offset_m must be one number on every row [m from the ankle]")
        offset = float(values["offset_m"][0])
    freqs = values["frequency_hz"]
    base = stepped(freqs, periods=1.0, amplitude=float(amplitudes[0]), offset=offset)  # the frequencies' checks
    durations = periods / freqs
    _check_size(float(np.sum(durations)), f"the design {path}", "give fewer periods")
    boundaries = tuple(np.concatenate([[0.0], np.cumsum(durations)]).tolist())
    return replace(base, boundaries=boundaries)
