"""Trial files: a CSV of samples and a JSON sidecar of the same stem.

Files are read as data only (JSON, CSV): no pickle, no eval.
"""

from __future__ import annotations

import io
import json
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._files import decode_text, did_you_mean, read_bytes
from dipfit.anthropometrics import Body
from dipfit.checks import (  # noqa: F401  (the constants were defined here: kept importable)
    DEGREES_SUSPECT,
    FLAT_RAD,
    HEAD_RANGE,
    HEAD_SLACK_M,
    POSTURE_CUTOFF_HZ,
    POSTURE_MARGIN,
    POSTURE_OUTLIERS,
    check_head_sign,
    check_metres,
    check_moving,
    check_standing,
    excursion,
    excursions,
)
from dipfit.errors import DataError, DataWarning, UsageError
from dipfit.io._atomic import staged
from dipfit.io._grid import GRID_SLACK, off_grid  # noqa: F401  (GRID_SLACK was defined here)
from dipfit.io._grid import time_rounding as _time_rounding
from dipfit.io.files import SIDECAR_KEYS, read_json, subject_from, write_table

__all__ = ["Trial", "detect_steps", "read_trial", "target_frequency", "write_trial"]

# -- trials ---------------------------------------------------------------------------------
REQUIRED_COLUMNS = ("time_s", "target_m", "ankle_rad", "hip_rad")
OPTIONAL_COLUMNS = ("frequency_hz", "head_m", "cop_m", "ankle_torque_nm", "hip_torque_nm")
#: Default low-pass cutoff of Trial.filtered [Hz] (Winter 2009, ch. 3: marker data).
FILTER_CUTOFF_HZ = 6.0
#: A step label may differ from the frequency the target itself has in that step by this much
#: (relative) or ``LABEL_TOLERANCE_HZ``, whichever is larger. detect_steps rounds to 0.01 Hz
#: (5 % at 0.1 Hz); the paper's neighbouring steps differ by 0.05 Hz (7.7 % at 0.65 Hz).
LABEL_TOLERANCE = 0.05
LABEL_TOLERANCE_HZ = 0.01
#: A target that moves less than this [m] peak to peak in a labelled step has no frequency.
FLAT_TARGET_M = 1e-3
#: What ``read_trial(checks=...)`` does with angles that conclusively look like degrees (or a
#: head_m whose sign is reversed against them): "strict" refuses them, "warn" reads them with a
#: ``DataWarning`` (data the user knows are right). Either way, doubts that prove nothing are
#: warnings and malformed files are refused.
CHECKS = ("strict", "warn")


@dataclass
class Trial:
    """A subject's tracking trial: samples (SI units) and the subject's body."""

    path: Path
    data: pd.DataFrame
    body: Body
    sampling_rate: float
    source: str
    #: What reading the trial noted (one line each, also issued as a ``DataWarning``): checks
    #: of the angles that doubt them without proving them wrong, steps found from the target.
    notes: tuple[str, ...] = ()

    @property
    def time(self) -> np.ndarray:
        return self.data.time_s.to_numpy()

    def filtered(self, cutoff_hz: float = FILTER_CUTOFF_HZ) -> Trial:
        """The trial with its signals low-passed: zero-phase 4th-order Butterworth at ``cutoff_hz``.

        The default 6 Hz is Winter's (2009, ch. 3) usual cutoff for marker data; the target's
        highest frequency here is 0.65 Hz. Time and frequency labels are left as they are.

        Parameters
        ----------
        cutoff_hz : float, default 6.0
            Cutoff frequency [Hz] (``FILTER_CUTOFF_HZ``); strictly between 0 and the Nyquist
            frequency, half the sampling rate.

        Returns
        -------
        Trial
            A copy with every column but ``time_s`` and ``frequency_hz`` filtered; the path,
            body, rate and source are kept.

        Raises
        ------
        DataError
            If ``cutoff_hz`` is not strictly between 0 and the Nyquist frequency.
        """
        from dipfit.metrics import butterworth

        nyquist = 0.5 * self.sampling_rate
        if not 0 < cutoff_hz < nyquist:
            raise DataError(f"{self.path}: cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist "
                            f"frequency {nyquist:g} Hz")
        data = self.data.copy()
        for column in data.columns:
            if column not in ("time_s", "frequency_hz"):
                data[column] = butterworth(data[column].to_numpy(), cutoff_hz, self.sampling_rate)
        return replace(self, data=data)

    def resampled(self, rate_hz: float) -> Trial:
        """The trial at ``rate_hz`` [Hz]: signals by cubic splines, step labels from the original samples.

        Down-sampling low-passes first (at 0.4 of the new rate) so that nothing aliases.

        Parameters
        ----------
        rate_hz : float
            The new sampling rate [Hz]; finite and positive.

        Returns
        -------
        Trial
            A copy sampled every ``1 / rate_hz`` s from the first sample time to the last, with
            ``sampling_rate`` set to ``rate_hz``. A sample's step label is that of the first
            original sample at or after its time.

        Raises
        ------
        DataError
            If ``rate_hz`` is not finite and positive.
        """
        from scipy.interpolate import CubicSpline

        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise DataError(f"{self.path}: rate {rate_hz} Hz must be positive")
        source = self.filtered(0.4 * rate_hz) if rate_hz < self.sampling_rate else self
        time = source.time
        new_time = np.arange(time[0], time[-1] + 1e-9, 1.0 / rate_hz)
        data = pd.DataFrame({"time_s": new_time})
        for column in source.data.columns:
            if column == "time_s":
                continue
            values = source.data[column].to_numpy()
            if column == "frequency_hz":
                index = np.clip(np.searchsorted(time, new_time), 0, len(time) - 1)
                data[column] = values[index]
            else:
                data[column] = CubicSpline(time, values)(new_time)
        return replace(self, data=data, sampling_rate=float(rate_hz))

    def steps(self) -> pd.DataFrame:
        """The per-step table of the trial (the ``steps.csv`` columns), as ``dipfit analyze`` writes it.

        Returns
        -------
        pandas.DataFrame
            A row per step: relative phase, joint and torque amplitudes (torques by inverse
            dynamics of the subject's body), the CoP range ([`analyze`][dipfit.analysis.analyze]).
        """
        from dipfit.analysis import analyze

        return analyze(self).steps

    def plot(self) -> np.ndarray:
        """The Fig. 2 analogue of the trial (relative phase, joint and torque amplitudes per step).

        Returns
        -------
        numpy.ndarray of matplotlib.axes.Axes
            The figure's axes ([`Analysis.plot`][dipfit.analysis.Analysis.plot]).
        """
        from dipfit.analysis import analyze

        return analyze(self).plot()

    def summary(self) -> dict:
        """What a report says of the trial: where it came from and how it was sampled.

        Returns
        -------
        dict
            ``path`` (str), ``name``, ``subject`` (the sidecar's ``subject.id``, "" if none),
            ``subject_table`` (the anthropometric table named in the sidecar, "" if none),
            ``mass_kg``, ``height_m``, ``foot_length_m`` (the sidecar's, None if not given),
            ``body_given`` (True where the sidecar gives the segments themselves, no table),
            ``samples``, ``sampling_rate_hz`` [Hz], ``duration_s`` [s] (samples over rate),
            ``steps`` (their number), ``frequencies_hz`` (each step's, in order), ``columns``,
            ``source`` (the sidecar's provenance: how it was recorded, filled and filtered),
            ``notes`` (the doubts of the plausibility checks) and ``body``
            ([`Body.to_dict`][dipfit.anthropometrics.Body.to_dict]).
        """
        from dipfit.metrics import step_runs

        subject: dict = {}
        meta = None
        try:
            meta = json.loads(Path(self.path).with_suffix(".json").read_text(encoding="utf-8"))
            subject = (meta.get("subject") or {}) if isinstance(meta, dict) else {}
        except (OSError, ValueError):
            subject = {}
        if not isinstance(subject, dict):
            subject = {}
        explicit = isinstance(meta, dict) and isinstance(meta.get("body"), dict)
        runs = step_runs(self.data.frequency_hz.to_numpy())

        def number(key):
            try:
                return float(subject[key])
            except (KeyError, TypeError, ValueError):
                return None

        return {"path": str(Path(self.path).resolve()), "name": Path(self.path).name,
                "subject": str(subject.get("id", "") or ""), "subject_table": str(subject.get("table", "") or ""),
                "mass_kg": number("mass_kg"), "height_m": number("height_m"), "foot_length_m": number("foot_length_m"),
                "body_given": explicit,
                "samples": len(self.data), "sampling_rate_hz": float(self.sampling_rate),
                "duration_s": len(self.data) / float(self.sampling_rate), "steps": len(runs),
                "frequencies_hz": [float(f) for _, _, f in runs], "columns": list(self.data.columns),
                "source": self.source, "notes": list(self.notes), "body": self.body.to_dict()}

    def __repr__(self) -> str:
        from dipfit.metrics import step_runs

        n_steps = len(step_runs(self.data.frequency_hz.to_numpy()))
        return (f"Trial({self.path.name}: {len(self.data)} samples at {self.sampling_rate:g} Hz, {n_steps} steps, "
                f"subject {self.body.mass:.1f} kg, {self.body.height:.2f} m)")

    def fit_steps(self, frequencies=None) -> list:
        """The trial's frequency steps as [`Step`][dipfit.records.Step] objects, for a fit.

        Parameters
        ----------
        frequencies : sequence of float, optional
            The steps wanted [Hz], each once; one that is not in the trial is an error naming it
            and listing the trial's steps. Default: every step.

        Returns
        -------
        list of Step
            One per step wanted, in the order the steps appear in the trial. A frequency that
            comes back (an up-then-down sweep) gives a step at each visit, each with its
            ``direction`` ("up"/"down") and ``visit`` (1, 2, ...); asking for the frequency
            gives all its visits. In a trial where no frequency comes back, ``direction`` is None.

        Raises
        ------
        DataError
            If a step is asked for twice or is not in the trial.
        FitError
            If a step cannot be fitted (fewer than two periods, sampled too slowly; the
            message is prefixed with the trial's path).
        """
        from dipfit.metrics import step_runs, step_visits
        from dipfit.records import Step

        labels = self.data.frequency_hz.to_numpy()
        runs = step_runs(labels)
        directions, visits = step_visits([f for _, _, f in runs])
        recurring = any(v > 1 for v in visits)
        found = sorted(round(float(f), 4) for f in pd.unique(labels[np.isfinite(labels)]))
        wanted = None
        if frequencies is not None:
            wanted = [round(float(f), 4) for f in np.atleast_1d(frequencies)]
            twice = sorted({f for f in wanted if wanted.count(f) > 1})
            if twice:
                raise DataError(f"{self.path}: steps {twice} Hz are asked for more than once; give each step once")
            absent = [f for f in wanted if f not in found]
            if absent:
                raise DataError(f"{self.path}: steps {absent} Hz are not in the trial (it has {found}); "
                                "choose among those")
        out = []
        for (first, end, f), direction, visit in zip(runs, directions, visits, strict=True):
            if wanted is not None and round(float(f), 4) not in wanted:
                continue
            sel = slice(first, end)
            try:
                out.append(Step(self.time[sel], self.data.target_m.to_numpy()[sel],
                                self.data[["ankle_rad", "hip_rad"]].to_numpy()[sel], float(f),
                                start=first, rate=self.sampling_rate,
                                direction=direction if recurring else None, visit=visit))
            except ValueError as exc:
                raise type(exc)(f"{self.path}: {exc}") from None
        return out


def _sidecar(path: Path) -> tuple[Body, float, str]:
    sidecar = path.with_suffix(".json")
    if not sidecar.exists():
        raise DataError(f"{path}: its sidecar {sidecar.name} is missing; write one with subject (mass_kg, "
                        "height_m, foot_length_m), sampling_rate_hz and source")
    meta = read_json(sidecar)
    unknown = [k for k in meta if k not in SIDECAR_KEYS]
    if unknown:
        raise DataError(f"{sidecar}: unknown key {unknown[0]!r}{did_you_mean(unknown[0], SIDECAR_KEYS)}; "
                        f"the keys are {', '.join(SIDECAR_KEYS)}")
    if "sampling_rate_hz" not in meta:
        raise DataError(f"{sidecar}: 'sampling_rate_hz' is missing; add the sampling rate in Hz")
    if "subject" not in meta and "body" not in meta:
        raise DataError(f"{sidecar}: 'subject' is missing; add mass_kg, height_m and foot_length_m")
    rate = meta["sampling_rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not np.isfinite(rate) or rate <= 0:
        raise DataError(f"{sidecar}: sampling_rate_hz = {rate!r}: must be a positive number in Hz")
    return subject_from(meta, sidecar), float(rate), str(meta.get("source", ""))


def detect_steps(time: np.ndarray, target: np.ndarray, *, tolerance: float = 0.03) -> np.ndarray:
    """Step labels (Hz) from the target alone: the period between upward crossings of its mean,
    consecutive periods within ``tolerance`` (relative) grouped into one step, the step's mean
    frequency rounded to 0.01 Hz given to each of its samples (NaN before the first crossing).

    Parameters
    ----------
    time : numpy.ndarray, shape (n,)
        Sample times [s], increasing.
    target : numpy.ndarray, shape (n,)
        Target positions [m].
    tolerance : float, default 0.03
        Largest relative difference between a period and the mean period of the step being
        grown for the period to join that step.

    Returns
    -------
    numpy.ndarray, shape (n,)
        The step frequency [Hz] of each sample; NaN before the first upward crossing and from
        the last one on, and everywhere when the target crosses its mean upwards fewer than
        three times.
    """
    centred = target - np.mean(target)
    up = np.flatnonzero((centred[:-1] < 0) & (centred[1:] >= 0))
    labels = np.full(time.shape, np.nan)
    if up.size < 3:
        return labels
    crossings = time[up] - centred[up] * (time[up + 1] - time[up]) / (centred[up + 1] - centred[up])
    periods = np.diff(crossings)
    groups, current = [], [0]
    for k in range(1, periods.size):
        if abs(periods[k] - np.mean(periods[current])) <= tolerance * np.mean(periods[current]):
            current.append(k)
        else:
            groups.append(current)
            current = [k]
    groups.append(current)
    for group in groups:
        start, end = crossings[group[0]], crossings[group[-1] + 1]
        frequency = round(1.0 / float(np.mean(periods[group])), 2)
        labels[(time >= start) & (time < end)] = frequency
    return labels


def read_trial(path: str | Path, *, checks: str = "strict") -> Trial:
    """Read and validate a trial (a CSV and its JSON sidecar, docs/data.md).

    Every problem raises [`DataError`][dipfit.errors.DataError] naming the file, the column or
    row, the value and the fix:

    - the file: only a regular file is read (a FIFO, a device or a folder would block or make
      no sense); the separator (comma, semicolon, tab) and a decimal comma are detected;
      a UTF BOM is accepted; a column given twice is refused by name;
    - the samples: numbers only, finite, time increasing and evenly sampled at the sidecar's
      rate: each time within the rounding of its printed digits of ``t0 + k / rate`` (16 and
      17 ms steps of a 60 Hz file printed in ms are even), then set to exactly that, so that
      every step shares one sampling interval;
    - the steps: labels positive, each run of samples of one label a step (a label that comes
      back later, as in an up-then-down sweep, is another visit of that frequency), each
      agreeing with the frequency the target itself has in that step (``LABEL_TOLERANCE``);
      a ``frequency_hz`` that changes at almost every sample (a chirp's) is replaced by steps
      found from the target;
    - the angles: within a full turn (beyond 2 pi rad they are degrees), moving, and standing
      sway in radians of this subject, judged step by step: an angle under 69 deg, the centre
      of mass and the centre of pressure they imply near the feet (``POSTURE_MARGIN``), the
      head moving about as much as the target. When reading a column in degrees mends a
      posture no one holds, the trial is refused naming the column and numpy.radians as the
      fix; a doubt that proves nothing (a centre of pressure beyond the feet, which a model
      without the saturation produces) is a warning.

    Parameters
    ----------
    path : str or Path
        The trial CSV; its sidecar is the ``.json`` file of the same stem beside it.
    checks : {"strict", "warn"}, default "strict"
        "warn" reads angles that look like degrees (and a ``head_m`` whose sign is reversed
        against them) with a warning instead of refusing them: for data known to be right.
        Malformed files are refused either way.

    Returns
    -------
    Trial
        The samples in SI units, ``frequency_hz`` filled in by [`detect_steps`][dipfit.io.trial.detect_steps]
        when the CSV has no such column; the body from the sidecar, its sampling rate [Hz],
        source and ``notes``: the doubts of the checks, each also issued as a
        [`DataWarning`][dipfit.errors.DataWarning].

    Raises
    ------
    DataError
        For any of the problems above, in the CSV or in its sidecar.
    UsageError
        If ``checks`` is neither "strict" nor "warn".

    Examples
    --------
    A simulated step written with [`write_trial`][dipfit.io.trial.write_trial] (a CSV and its
    JSON sidecar) and read back, checked; the angles come back to the 9 digits written:

    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> import dipfit as dp
    >>> run = dp.simulate(dp.ClosedLoop(dp.DIP(dp.Body.paper_subject())), dp.stepped([0.5], periods=4))
    >>> subject = {"id": "paper-subject", "mass_kg": 75.0, "height_m": 1.80, "foot_length_m": 0.20}
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = dp.write_trial(Path(folder) / "run.csv", run.to_dataframe(), subject=subject,
    ...                           sampling_rate=100.0, source="dipfit simulate")
    ...     trial = dp.read_trial(path)
    >>> trial
    Trial(run.csv: 800 samples at 100 Hz, 1 steps, subject 75.0 kg, 1.80 m)
    >>> bool(np.allclose(trial.data.ankle_rad, run.q[:, 0], rtol=1e-8, atol=1e-12))
    True
    """
    path = Path(path)
    if checks not in CHECKS:
        raise UsageError(f"read_trial: checks={checks!r}; give one of {', '.join(map(repr, CHECKS))}")
    try:
        path.stat()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file; check the path") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror}); check the path") from None
    if path.suffix.lower() != ".csv":
        raise DataError(f"{path}: not a .csv file; a trial is a CSV with a JSON sidecar of the same name")
    data = _read_table(path)
    # A trailing separator on every line (a spreadsheet's export) is an empty column, not a saved index.
    data = data.drop(columns=[c for c in data.columns if c.startswith("Unnamed: ") and data[c].isna().all()])
    missing = [c for c in REQUIRED_COLUMNS if c not in data.columns]
    unknown = [c for c in data.columns if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if missing:
        hints = "".join(f"; is {u!r} {m} in degrees? convert it with numpy.radians and name it {m}"
                        if u.lower() == m.replace("_rad", "_deg") else f"; is {u!r} {m}?"
                        for m in missing for u in unknown
                        if u.lower() == m.replace("_rad", "_deg") or did_you_mean(u, [m], cutoff=0.8))
        if not hints and len(missing) == len(REQUIRED_COLUMNS):  # none of a trial's columns: a lab's own table
            hints = ("; a lab's own table? convert it with dipfit import FILE --columns time=NAME,ankle=NAME,"
                     "hip=NAME,target=NAME --units ... (docs/data.md, 'Lab tables')")
        raise DataError(f"{path}: missing columns {missing}; a trial needs {list(REQUIRED_COLUMNS)}{hints}")
    if unknown:
        name = unknown[0]
        hint = did_you_mean(name, REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
        if name.startswith("Unnamed: "):
            hint = " (a column without a name: a saved DataFrame index? save with index=False)"
        raise DataError(f"{path}: unknown columns {unknown}{hint}; "
                        f"allowed: {list(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)}")
    for column in data.columns:
        values = pd.to_numeric(data[column], errors="coerce")
        # frequency_hz may be empty between steps; nothing may be text or infinite.
        allowed_empty = data[column].isna() if column == "frequency_hz" else np.zeros(len(data), bool)
        bad = (values.isna() & ~allowed_empty) | np.isinf(values.fillna(0.0))
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            value = data[column].iloc[row]
            hint = (" (a decimal comma? write numbers with a decimal point)"
                    if isinstance(value, str) and _DECIMAL_COMMA.match(value) else "")
            shown = repr(value) if isinstance(value, str) else str(value)  # 'abc' quoted; nan, not np.float64(nan)
            raise DataError(f"{path}: column {column}, row {row + 2} holds {shown}{hint}: "
                            "every value must be a finite number (no NaN, no text); fill or remove the sample")
        data[column] = values
    if len(data) < 10:
        raise DataError(f"{path}: only {len(data)} samples; a trial needs at least two periods of the target")
    time = data.time_s.to_numpy()
    dt = np.diff(time)
    if np.any(dt <= 0):
        row = int(np.flatnonzero(dt <= 0)[0]) + 3
        raise DataError(f"{path}: time_s does not increase at row {row} ({time[row - 3]} then {time[row - 2]} s); "
                        "sort the samples by time and remove duplicates")
    rounding = _time_rounding(time)
    # Each interval may be off by the rounding of its two ends (16 and 17 ms steps of a 60 Hz
    # file printed in ms); a dropped frame or a clock that jitters is off by far more.
    slack = rounding[1:] + rounding[:-1]
    uneven = np.abs(dt - np.median(dt)) > 0.01 * np.median(dt) + slack
    if np.any(uneven):
        row = int(np.flatnonzero(uneven)[0]) + 3
        raise DataError(f"{path}: uneven sampling at row {row} (step {dt[row - 3]:.4g} s, typical "
                        f"{np.median(dt):.4g} s); resample to a constant rate")
    for column in ("ankle_rad", "hip_rad"):
        peak = float(np.max(np.abs(data[column])))
        if peak > 2 * np.pi:  # beyond a full turn: no angle in radians, whatever the posture
            raise DataError(f"{path}: {column} has values up to {peak:.4g}, beyond a full turn (2 pi rad): this is "
                            "degrees; convert with numpy.radians")
    body, rate, source = _sidecar(path)
    if abs(np.median(dt) - 1.0 / rate) > 0.01 / rate + 2 * float(np.median(rounding)):
        raise DataError(f"{path}: time_s is sampled at {1 / np.median(dt):.4g} Hz but the sidecar says "
                        f"sampling_rate_hz = {rate}; fix one of them")
    time = _on_the_grid(path, time, rate, rounding)
    data["time_s"] = time
    dt = np.diff(time)
    notes: list[str] = []
    if "frequency_hz" in data.columns and _is_chirp(data.frequency_hz.to_numpy()):
        notes.append(f"{path}: frequency_hz changes at almost every sample (a chirp's frequency, as dipfit simulate "
                     "writes it): the steps were found from target_m")
        data = data.drop(columns="frequency_hz")
    if "frequency_hz" in data.columns:
        _check_labels(path, data)
    else:
        data["frequency_hz"] = detect_steps(time, data.target_m.to_numpy())
    if not np.isfinite(data.frequency_hz).any():
        raise DataError(f"{path}: no frequency step found in target_m; add a frequency_hz column")
    fastest = float(np.nanmax(data.frequency_hz))
    span = len(data) * np.median(dt)  # each sample stands for one interval
    if span * fastest < 2 - 1e-9:
        raise DataError(f"{path}: {len(data)} samples span {span:.3g} s, {span * fastest:.2g} periods of its fastest "
                        f"step ({fastest:g} Hz); a trial needs at least two periods of the target")
    check_metres(path, data, body)
    check_moving(path, data)
    notes += check_standing(path, data, body, rate, checks)
    notes += check_head_sign(path, data, body, checks)
    for note in notes:
        warnings.warn(note, DataWarning, stacklevel=2)
    return Trial(path, data, body, rate, source, tuple(notes))


def _is_chirp(labels: np.ndarray) -> bool:
    """A frequency_hz that changes at more than half of the samples: a chirp's instantaneous
    frequency, not step labels (a step holds its label for two periods at least)."""
    finite = labels[np.isfinite(labels)]
    return finite.size > 10 and np.count_nonzero(np.diff(finite)) > finite.size / 2


def _on_the_grid(path: Path, time: np.ndarray, rate: float, rounding: np.ndarray) -> np.ndarray:
    """The times snapped to ``t0 + k / rate``: every step of the trial then has one interval.

    ``t0`` is the first time; each time may be off its place on the grid by its own rounding and
    that of the first, plus ``GRID_SLACK`` of an interval (``dipfit.io._grid.off_grid``). Times further off
    (a dropped frame, jitter beyond the printed digits, a rate that is not the sidecar's) are
    refused with the row and the fix."""
    grid, bad, off, allowed = off_grid(time, rate, rounding)
    if bad.size == 0:
        return grid
    k = np.arange(time.size)
    # A rate other than the sidecar's puts the times on a line of another slope.
    slope, intercept = np.polyfit(k.astype(float), time, 1)
    if np.all(np.abs(time - (intercept + slope * k)) <= 2 * allowed):
        raise DataError(f"{path}: time_s is sampled at {1 / slope:.7g} Hz but the sidecar says "
                        f"sampling_rate_hz = {rate:g}; fix one of them")
    row = int(bad[0])
    step = time[row] - time[row - 1] if row > 0 else time[1] - time[0]
    raise DataError(f"{path}: uneven sampling at row {row + 2} (time_s {time[row]:.9g} s is {off[row] * 1e3:+.3g} ms "
                    f"off the {rate:g} Hz grid, beyond the {allowed[row] * 1e3:.2g} ms its printed digits allow; step "
                    f"{step:.6g} s, typical {1 / rate:.6g} s); resample to a constant rate")


#: A number written with a decimal comma ("0,25", "-1,5e-3").
_DECIMAL_COMMA = re.compile(r"^\s*[-+]?\d*,\d+([eE][-+]?\d+)?\s*$")
#: Separators tried on the header line, in order of preference on a tie; None: runs of blanks.
_SEPARATORS = (",", ";", "\t", "|", None)


def _split(line: str, sep: str | None) -> list[str]:
    cells = line.split() if sep is None else line.split(sep)
    return [cell.strip().strip('"').strip("'").strip() for cell in cells]


#: Largest trial CSV [bytes], longest line [bytes] and most samples a trial may hold: the
#: paper's protocol is 43,600 samples (5 MB); two million are 5.6 hours at 100 Hz, or the
#: protocol at 4.6 kHz. A file beyond them is not a trial (a whole session's export, a
#: binary file saved as CSV) and would take minutes and gigabytes before any check.
MAX_TRIAL_BYTES = 500_000_000
MAX_LINE_BYTES = 10_000
MAX_SAMPLES = 2_000_000


def _read_table(path: Path) -> pd.DataFrame:
    """The CSV as a DataFrame of text and numbers, its dialect detected from the header line:
    the separator that yields the most known column names, a decimal comma if the values use one."""
    raw = read_bytes(path, what="trial CSV", limit=MAX_TRIAL_BYTES)
    codes = np.frombuffer(raw, np.uint8)
    newlines = np.flatnonzero(codes == 10)
    # A line ends at LF, CR LF or a lone CR (a "Macintosh CSV"); in UTF-16 or UTF-32 the bytes of
    # a line break are the same, with zero bytes beside them.
    breaks = np.flatnonzero((codes == 10) | (codes == 13))
    longest = int(np.max(np.diff(np.concatenate([[-1], breaks, [len(raw)]])))) - 1
    if newlines.size == 0:  # lone CRs
        newlines = breaks
    if longest > MAX_LINE_BYTES:  # pandas would hold gigabytes for one such line (measured: 12.9 GB for 200 MB)
        raise DataError(f"{path}: a line of {longest:,} bytes; a trial's lines are its header and one row a sample "
                        f"(at most {MAX_LINE_BYTES:,} bytes): is this a CSV of samples?")
    if newlines.size > MAX_SAMPLES + 1:
        raise DataError(f"{path}: {newlines.size:,} lines, more than the {MAX_SAMPLES:,} samples a trial may hold "
                        "(the paper's protocol is 43,600 at 100 Hz); cut the file to the trial")
    text = decode_text(raw, path)
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise DataError(f"{path}: the file is empty; a trial is a CSV with the columns {list(REQUIRED_COLUMNS)}")
    known = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
    scores = [sum(name in known for name in _split(lines[0], sep)) for sep in _SEPARATORS]
    sep = _SEPARATORS[int(np.argmax(scores))] if max(scores) > 0 else ","
    names = _split(lines[0], sep)
    for name in names:
        if names.count(name) > 1 and name:
            where = [k + 1 for k, n in enumerate(names) if n == name]
            raise DataError(f"{path}: column {name!r} appears {len(where)} times (columns "
                            f"{', '.join(map(str, where))}); keep one")
    sample = [_split(line, sep) for line in lines[1:51]]
    decimal = "."
    if sep != "," and any(_DECIMAL_COMMA.match(cell) for cells in sample for cell in cells):
        decimal = ","
    if sep == ",":
        wider = next((k for k, cells in enumerate(sample) if len(cells) > len(names)), None)
        if wider is not None and any(_DECIMAL_COMMA.match(",".join(sample[wider][i:i + 2]))
                                     for i in range(len(sample[wider]) - 1)):
            raise DataError(f"{path}: row {wider + 2} has {len(sample[wider])} fields but the header "
                            f"{len(names)}: decimal commas in a comma-separated file? save the CSV with a "
                            "decimal point, or with ';' between the columns")
    try:
        data = pd.read_csv(io.StringIO(text), sep=r"\s+" if sep is None else sep, decimal=decimal,
                           skipinitialspace=True, skip_blank_lines=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        raise DataError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]}); "
                        f"columns separated by {'blanks' if sep is None else repr(sep)}") from None
    data.columns = [str(c).strip() for c in data.columns]
    # Trailing separators (a spreadsheet's export) make columns without a name or a value: not columns.
    while len(data.columns) and _is_unnamed(data.columns[-1]) and data.iloc[:, -1].isna().all():
        data = data.iloc[:, :-1]
    return data


def _is_unnamed(name: str) -> bool:
    """Whether pandas named the column for an empty header cell (``Unnamed: 7``)."""
    return name == "" or re.fullmatch(r"Unnamed: \d+", name) is not None


def _runs(index: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) of each run of consecutive integers in a sorted index."""
    breaks = np.flatnonzero(np.diff(index) > 1)
    starts = np.concatenate([[index[0]], index[breaks + 1]])
    ends = np.concatenate([index[breaks], [index[-1]]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def target_frequency(time: np.ndarray, target: np.ndarray) -> float:
    """The frequency [Hz] the target oscillates at: the median period between its upward
    crossings of its centre, a crossing counted only when the target goes from below -0.3 to
    above +0.3 of its amplitude (so that noise near the centre adds none). NaN with fewer than
    two crossings.

    Parameters
    ----------
    time : numpy.ndarray, shape (n,)
        Sample times [s], increasing.
    target : numpy.ndarray, shape (n,)
        Target positions [m].

    Returns
    -------
    float
        The frequency in Hz, or NaN.
    """
    x = np.asarray(target, float) - np.median(target)
    amplitude = 0.5 * (np.percentile(x, 95) - np.percentile(x, 5))
    if not amplitude > 0:
        return float("nan")
    state = np.where(x > 0.3 * amplitude, 1, np.where(x < -0.3 * amplitude, -1, 0))
    marked = np.flatnonzero(state)
    if marked.size < 2:
        return float("nan")
    rises = np.flatnonzero((state[marked[:-1]] == -1) & (state[marked[1:]] == 1))
    crossings = []
    for r in rises:
        a, b = marked[r], marked[r + 1]
        k = a + int(np.flatnonzero(x[a:b] < 0)[-1])  # last sample below the centre
        crossings.append(time[k] - x[k] * (time[k + 1] - time[k]) / (x[k + 1] - x[k]))
    if len(crossings) < 2:
        return float("nan")
    return float(1.0 / np.median(np.diff(crossings)))


def _check_labels(path: Path, data: pd.DataFrame) -> None:
    """frequency_hz: positive, and each run of rows of one label (a step; a label that comes back
    in another run is another visit of that frequency) at the target's own frequency."""
    labels = data.frequency_hz.to_numpy()
    bad = np.flatnonzero(np.isfinite(labels) & (labels <= 0))
    if bad.size:
        row = int(bad[0])
        raise DataError(f"{path}: frequency_hz = {labels[row]:g} at row {row + 2}: a step's frequency must be "
                        "positive, in Hz; leave the cell empty for samples between steps")
    time, target = data.time_s.to_numpy(), data.target_m.to_numpy()
    from dipfit.metrics import step_runs

    for a, end, f in step_runs(labels):
        b = end - 1
        x = target[a:b + 1]
        if np.ptp(x) < FLAT_TARGET_M:
            raise DataError(f"{path}: target_m does not move in the step labelled {f:g} Hz (rows {a + 2}-{b + 2}, "
                            f"{np.ptp(x) * 1e3:.2g} mm peak to peak); a step needs the sinusoidal target")
        own = target_frequency(time[a:b + 1], x)
        if np.isfinite(own) and abs(own - f) > max(LABEL_TOLERANCE * f, LABEL_TOLERANCE_HZ):
            raise DataError(f"{path}: the step labelled {f:g} Hz (rows {a + 2}-{b + 2}) has a target oscillating "
                            f"at {own:.3f} Hz; correct frequency_hz there (or drop the column to have the steps "
                            "found from target_m)")


def write_trial(path: str | Path, data: pd.DataFrame, *, subject: dict, sampling_rate: float, source: str,
                body: Body | None = None) -> Path:
    """Write a trial CSV and its JSON sidecar (docs/data.md).

    Only the trial columns of ``data`` are written, in dipfit's column order, numbers with 9
    significant digits and ``time_s`` with every digit it needs to read back exactly; the data are not
    checked (read the trial back with [`read_trial`][dipfit.io.trial.read_trial] for that).
    Both files are written under temporary names and renamed into place: a failed or
    interrupted write leaves an existing trial at ``path`` as it was.

    Parameters
    ----------
    path : str or Path
        The CSV to write; the sidecar is written beside it with the suffix ``.json``.
    data : pandas.DataFrame
        The samples, in SI units; columns other than the trial's (``time_s``, ``target_m``,
        ``ankle_rad``, ``hip_rad`` and the optional ones) are left out.
    subject : dict
        The sidecar's ``subject`` entry: ``id``, ``mass_kg`` [kg], ``height_m`` [m],
        ``foot_length_m`` [m].
    sampling_rate : float
        Sampling rate [Hz], written as ``sampling_rate_hz``.
    source : str
        Where the samples came from, written as ``source``.
    body : Body, optional
        Explicit body parameters, written as the sidecar's ``body`` entry (they then override
        the tables when the trial is read).

    Returns
    -------
    Path
        ``path``, the CSV written.
    """
    path = Path(path)
    columns = [c for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in data.columns]
    meta = {"subject": subject, "sampling_rate_hz": float(sampling_rate), "source": source}
    if body is not None:
        meta["body"] = body.to_dict()
    # Whole or not at all: both files are written beside their places under temporary names,
    # then renamed (the sidecar first), so that an interrupted or failed write leaves a trial
    # already there as it was.
    with staged(path.with_suffix(".json"), path) as (staged_json, staged_csv):
        write_table(data[columns], staged_csv, exact=("time_s",))  # times that read back exactly
        staged_json.write_text(json.dumps(meta, indent=2) + "\n")
    return path


# The checks' names before they moved to dipfit.checks, for callers (tests) that still use them.
_check_standing, _excursion, _excursions = check_standing, excursion, excursions
