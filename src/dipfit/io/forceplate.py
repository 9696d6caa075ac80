"""Force plates: the centre of pressure of C3D plates and of the PDS files.

**C3D plates** ([`c3d_force_plates`][dipfit.io.forceplate.c3d_force_plates],
[`centre_of_pressure`][dipfit.io.forceplate.centre_of_pressure]) follow ezc3d's force-platform model
(``ezc3d.c3d(path, extract_forceplat_data=True)``, module ``ForcePlatforms.cpp``), vectorised and in
SI units:

- geometry from ``FORCE_PLATFORM``: CORNERS (laboratory coordinates, POINT:UNITS) give the
  plate's centre and axes, x = corner 1 - corner 2, y = corner 1 - corner 4, z = x cross y;
  ORIGIN is read, as ezc3d does, as the vector from the surface centre to the transducer's
  origin in plate axes when its z is positive and as the opposite vector otherwise (the
  transducer lies below the surface);
- channels from FORCE_PLATFORM:CHANNEL, each converted to SI from its ANALOG:UNITS (N, kN; N mm,
  N m; mm, m), where ezc3d leaves them in the file's units;
- type 1: Fx, Fy, Fz, CoPx, CoPy, Tz (the CoP given by the plate, about its centre); type 2:
  Fx, Fy, Fz, Mx, My, Mz about the transducer origin; type 4: the same after CAL_MATRIX;
  type 3 (Kistler): fx12, fx34, fy14, fy23, fz1 ... fz4 with ORIGIN = (a, b, az0), the sensor
  offsets (taken as |a|, |b| and -|az0|, the surface above the sensors; ezc3d negates all three
  when az0 is stored positive, which mirrors the CoP), and the CoP correction polynomial
  FPCOPPOLY when present, applied to the CoP in millimetres (the unit of the files that carry
  it, in which ezc3d applies it too). Types 5-7, 11, 12 and 21 are not supported (neither by
  ezc3d).
  A type 4 plate's outputs, and a channel whose ANALOG:UNITS is not a force, moment or length,
  are taken in N and N times POINT:UNITS, ezc3d's convention; the result's notes say so.

The moment about the surface centre C is M_C = M_O + r x F (r from C to the origin O), and in
plate axes the CoP is (-M_Cy / F_z, M_Cx / F_z, 0) from C. Analog signals are brought to the
point rate before the ratio is taken: forces and moments are low-passed and decimated by a
zero-phase polyphase filter (scipy.signal.resample_poly, Kaiser window), so that the value of a
point frame is the signal at that frame's instant (C3D: the first analog sample of a frame is
simultaneous with its points), not the mean of the frame's samples (half a frame late).

Each plate is filtered within each of its loaded stretches (the samples where it carries more than
``LoadRules.unloaded_n``, 20 N, and ``plate_fraction`` of the weight), each stretch extended by odd
reflection at its own ends, so that a foot landing or leaving does not leak into the frames before
or after it; outside its stretches a plate gives no CoP. A plate reading exactly 0 in every sample
gets a note and a ``DataWarning``; vertical forces no person gives (a median above 3000 N, below
200 N for a load that comes and goes, 20 % off the subject's weight in quiet standing) or a CoP
off its plate in most loaded frames are refused, naming the likely cause (the analog scale, the
units, samples read as integers).

The **net CoP** of several plates is the mean of the loaded plates' CoPs weighted by their vertical
loads (their surfaces in one plane, the moments add). [`LoadRules`][dipfit.io.forceplate.LoadRules]
decides which frames have one: a plate counts when it carries more than ``plate_fraction`` of the
body weight (its unloaded offset, up to about 100 N on the C3D.org sample plates, is not a foot); a
frame whose counted plates carry less than ``total_fraction`` of the body weight (the subject
stepping on or off, or partly beside the plates), or in which a loaded plate's CoP falls outside the
plate, has a NaN CoP, not a number.

**PDS files** ([`read_pds_grf`][dipfit.io.forceplate.read_pds_grf]): the quiet-standing files of the
PDS data set (dos Santos DA, Fukuchi CA, Fukuchi RK, Duarte M (2017) PeerJ 5:e3626; CC BY 4.0; one
is shipped in ``data/human/``): tab-separated, two plates, forces in N, CoP in m, laboratory axes X
antero-posterior, Y vertical, Z medio-lateral. The net CoP is the plates' CoPs weighted by their
vertical forces.

The **sway measures** (``sway_measures``, ``SwayMeasures``, ``sway_statistics``) are in
[`dipfit.metrics`][dipfit.metrics], with the PDS authors' definitions; they are importable from
here too, as before.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit.errors import DataError, DataWarning
from dipfit.metrics import SwayMeasures, sway_measures, sway_statistics  # re-exported: their old home

__all__ = [
    "ForcePlate",
    "ForcePlateRecording",
    "LoadRules",
    "NetCop",
    "SwayMeasures",
    "c3d_force_plates",
    "centre_of_pressure",
    "read_pds_grf",
    "sway_measures",
    "sway_statistics",
]

#: Standard gravity used to turn a body mass into a weight [m/s^2] (dipfit.model.GRAVITY).
GRAVITY = 9.81
_FORCE_UNITS = {"n": 1.0, "kn": 1e3}
_MOMENT_UNITS = {"nmm": 1e-3, "ncm": 1e-2, "nm": 1.0, "knm": 1e3}
#: Metres per length unit of a C3D file (POINT:UNITS, ANALOG:UNITS), by ``unit_key``.
LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: Channels per plate type; what each channel is.
_PLATE_CHANNELS = {
    1: ("force", "force", "force", "length", "length", "moment"),
    2: ("force", "force", "force", "moment", "moment", "moment"),
    3: ("force",) * 8,
    4: ("raw",) * 6,
}
_UNSUPPORTED = {5: "type 5", 6: "type 6", 7: "type 7", 11: "a Kistler split-belt treadmill (type 11)",
                12: "a Kistler split-belt treadmill (type 12)", 21: "AMTI stairs (type 21)"}


def unit_key(text: str) -> str:
    """A unit name without spaces, dots, hyphens or stars, case-folded: ``"N.mm"`` -> ``"nmm"``."""
    return re.sub(r"[\s.*·\-]", "", str(text)).casefold()


def _param(c3d, group: str, name: str):
    try:
        return c3d["parameters"][group][name]["value"]
    except KeyError:
        return None


def _per_plate(value, rows: int) -> np.ndarray:
    """A FORCE_PLATFORM array parameter as (rows, ..., plates), from its column-major values."""
    flat = np.asarray(value, dtype=float).ravel(order="F")
    return flat.reshape(rows, -1, order="F") if flat.size else np.zeros((rows, 0))


@dataclass(frozen=True)
class ForcePlate:
    """One force plate of a C3D file, in SI units and laboratory axes.

    Attributes
    ----------
    number : int
        1-based, as in FORCE_PLATFORM.
    type : int
        C3D plate type (1-4 supported).
    corners : ndarray, shape (3, 4)
        Corner positions [m], laboratory coordinates, in the file's order.
    rotation : ndarray, shape (3, 3)
        Columns: the plate's x, y and z axes in laboratory coordinates.
    origin : ndarray, shape (3,)
        From the surface centre to the transducer's origin [m], plate axes (types 2 and 4);
        (a, b, az0) of a type 3 plate.
    channels : tuple of int
        0-based analog channel indices, in the type's order.
    scales : tuple of float
        Factor from each channel's unit to SI (N, N m, m).
    cal_matrix : ndarray or None
        6 x 6 calibration matrix (type 4).
    cop_poly : ndarray or None
        The 12 FPCOPPOLY coefficients (type 3).
    problem : str or None
        Why the plate cannot be used (geometry, type), or None.
    """

    number: int
    type: int
    corners: np.ndarray
    rotation: np.ndarray
    origin: np.ndarray
    channels: tuple[int, ...]
    scales: tuple[float, ...]
    cal_matrix: np.ndarray | None = None
    cop_poly: np.ndarray | None = None
    problem: str | None = None

    @property
    def centre(self) -> np.ndarray:
        """Centre of the working surface [m], laboratory coordinates (mean of the corners)."""
        return self.corners.mean(axis=1)

    @property
    def half_size(self) -> np.ndarray:
        """Half the plate's length along its x and y axes [m]."""
        local = self.rotation.T @ (self.corners - self.centre[:, None])
        return np.abs(local[:2]).max(axis=1)

    def wrench(self, analogs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Force [N] and moment about the surface centre [N m], plate axes, ``(3, samples)`` each.

        ``analogs`` holds every analog channel of the file, ``(channels, samples)``, in the
        file's units.

        Parameters
        ----------
        analogs : numpy.ndarray, shape (channels, samples)
            Every analog channel of the file, in its units; the plate's ``channels`` are taken
            from it, passed through ``cal_matrix`` (type 4) and scaled to SI by ``scales``.

        Returns
        -------
        force : numpy.ndarray, shape (3, samples)
            The force the plate measures [N], plate axes.
        moment : numpy.ndarray, shape (3, samples)
            Its moment about the centre of the working surface [N m], plate axes.
        """
        ch = analogs[list(self.channels)]
        if self.type == 4:
            ch = self.cal_matrix @ ch
        ch = ch * np.asarray(self.scales)[:, None]
        if self.type == 1:
            force = ch[0:3]
            x, y = ch[3], ch[4]  # the plate's CoP about its centre
            moment = np.stack([y * force[2], -x * force[2], ch[5]])
            return force, moment
        if self.type == 3:
            a, b, az0 = np.abs(self.origin[0]), np.abs(self.origin[1]), -np.abs(self.origin[2])
            fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = ch
            force = np.stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4])
            moment = np.stack([b * (fz1 + fz2 - fz3 - fz4), a * (fz2 + fz3 - fz1 - fz4),
                               b * (fx34 - fx12) + a * (fy14 - fy23)])
            # to the surface centre, az0 (negative) above the sensors' plane: M_C = M_O + F x (0, 0, az0)
            moment = moment + np.cross(force, np.array([0.0, 0.0, az0])[:, None], axis=0)
            return force, moment
        force, moment = ch[0:3], ch[3:6]
        return force, moment + np.cross(self.origin[:, None], force, axis=0)

    def cop_local(self, force: np.ndarray, moment: np.ndarray) -> np.ndarray:
        """CoP in plate axes from the surface centre [m], ``(3, n)``; NaN where F_z is 0.

        Parameters
        ----------
        force : numpy.ndarray, shape (3, n)
            Force [N], plate axes ([`wrench`][dipfit.io.forceplate.ForcePlate.wrench]).
        moment : numpy.ndarray, shape (3, n)
            Moment about the surface centre [N m], plate axes.

        Returns
        -------
        numpy.ndarray, shape (3, n)
            (-M_y / F_z, M_x / F_z, 0) [m], corrected by FPCOPPOLY for a type 3 plate that has
            non-zero coefficients; NaN in the frames where F_z is exactly 0.
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            cop = np.stack([-moment[1] / force[2], moment[0] / force[2], np.zeros(force.shape[1])])
        if self.type == 3 and self.cop_poly is not None and np.any(self.cop_poly):
            p = self.cop_poly
            x, y = cop[0] * 1e3, cop[1] * 1e3  # the coefficients are for millimetres
            dx = (p[0] * y**4 + p[1] * y**2 + p[2]) * x**3 + (p[3] * y**4 + p[4] * y**2 + p[5]) * x
            dy = (p[6] * x**4 + p[7] * x**2 + p[8]) * y**3 + (p[9] * x**4 + p[10] * x**2 + p[11]) * y
            cop[0], cop[1] = (x - dx) * 1e-3, (y - dy) * 1e-3
        cop[:, force[2] == 0] = np.nan
        return cop


def c3d_force_plates(c3d, *, length_scale: float, where: str) -> tuple[list[ForcePlate], list[str]]:
    """The force plates of an ezc3d ``c3d`` object and notes on what was assumed.

    Parameters
    ----------
    c3d : ezc3d.c3d
        The opened file.
    length_scale : float
        Metres per POINT:UNITS unit (1e-3 for mm).
    where : str
        The file, for messages.

    Returns
    -------
    plates : list of ForcePlate
        Every plate of FORCE_PLATFORM:USED; a plate that cannot be used has its ``problem`` set.
    notes : list of str
        Units assumed and plates left out.

    Raises
    ------
    DataError
        If the FORCE_PLATFORM parameters are damaged: TYPE, CHANNEL or CORNERS missing or
        too short for FORCE_PLATFORM:USED, a channel beyond the file's analog channels, or a
        type 4 plate without its CAL_MATRIX.
    """
    used = _param(c3d, "FORCE_PLATFORM", "USED")
    count = int(np.asarray(used).ravel()[0]) if used is not None and np.size(used) else 0
    if count == 0:
        return [], []
    missing = [name for name in ("TYPE", "CHANNEL", "CORNERS") if _param(c3d, "FORCE_PLATFORM", name) is None]
    if missing:
        raise DataError(f"{where}: FORCE_PLATFORM:USED is {count} but {', '.join(missing)} is missing; the "
                        "force-plate parameters are damaged: re-export the file")
    types = np.asarray(_param(c3d, "FORCE_PLATFORM", "TYPE")).ravel().astype(int)
    channel_param = _param(c3d, "FORCE_PLATFORM", "CHANNEL")
    rows = np.asarray(channel_param).shape[0] if np.ndim(channel_param) >= 1 and np.size(channel_param) else 0
    channels = _per_plate(channel_param, max(rows, 1)).astype(int)
    corners_all = np.asarray(_param(c3d, "FORCE_PLATFORM", "CORNERS"), dtype=float).ravel(order="F")
    origin_param = _param(c3d, "FORCE_PLATFORM", "ORIGIN")
    origins = _per_plate(origin_param, 3) if origin_param is not None else np.zeros((3, 0))
    cal = _param(c3d, "FORCE_PLATFORM", "CAL_MATRIX")
    cal = np.asarray(cal, dtype=float).ravel(order="F") if cal is not None else np.zeros(0)
    poly = _param(c3d, "FORCE_PLATFORM", "FPCOPPOLY")
    poly = np.asarray(poly, dtype=float).ravel(order="F") if poly is not None else np.zeros(0)
    analog_units = [str(u).strip() for u in (_param(c3d, "ANALOG", "UNITS") or [])]
    analog_labels = [str(u).strip() for u in (_param(c3d, "ANALOG", "LABELS") or [])]
    n_analog = np.asarray(c3d["data"]["analogs"]).shape[1]
    point_unit = {1e-3: "mm", 1e-2: "cm", 1.0: "m"}.get(length_scale, f"{length_scale:g} m")
    plates, notes = [], []
    if types.size < count:
        raise DataError(f"{where}: FORCE_PLATFORM:USED is {count} but TYPE lists {types.size} plates; "
                        "the force-plate parameters are damaged: re-export the file")
    for k in range(count):
        number, kind = k + 1, int(types[k])
        problem = None
        if kind in _UNSUPPORTED or kind not in _PLATE_CHANNELS:
            problem = f"is {_UNSUPPORTED.get(kind, f'of unknown type {kind}')}, not supported"
            plates.append(ForcePlate(number, kind, np.full((3, 4), np.nan), np.eye(3), np.zeros(3), (), (),
                                     problem=problem))
            continue
        kinds = _PLATE_CHANNELS[kind]
        if channels.shape[1] <= k or channels.shape[0] < len(kinds):
            raise DataError(f"{where}: FORCE_PLATFORM:CHANNEL has no {len(kinds)} channels for plate {number} "
                            f"(type {kind}); the force-plate parameters are damaged: re-export the file")
        chans = tuple(int(c) - 1 for c in channels[: len(kinds), k])
        bad = [c + 1 for c in chans if not 0 <= c < n_analog]
        if bad:
            raise DataError(f"{where}: FORCE_PLATFORM:CHANNEL of plate {number} names analog channels {bad} but "
                            f"the file has {n_analog}; the force-plate parameters are damaged: re-export the file")
        if corners_all.size < 12 * (k + 1):
            raise DataError(f"{where}: FORCE_PLATFORM:CORNERS has no corners for plate {number}; re-export the file")
        corners = corners_all[12 * k: 12 * (k + 1)].reshape(3, 4, order="F") * length_scale
        origin = origins[:, k] * length_scale if origins.shape[1] > k else np.zeros(3)
        axis_x, axis_y = corners[:, 0] - corners[:, 1], corners[:, 0] - corners[:, 3]
        axis_z = np.cross(axis_x, axis_y)
        axis_y = np.cross(axis_z, axis_x)
        sides = np.array([np.linalg.norm(corners[:, j] - corners[:, (j + 1) % 4]) for j in range(4)])
        diagonals = np.array([np.linalg.norm(corners[:, 0] - corners[:, 2]),
                              np.linalg.norm(corners[:, 1] - corners[:, 3])])
        if (not np.all(np.isfinite(corners)) or sides.min() < 0.05 or sides.max() > 5.0
                or abs(sides[0] - sides[2]) > 0.01 * sides.max() or abs(sides[1] - sides[3]) > 0.01 * sides.max()
                or abs(diagonals[0] - diagonals[1]) > 0.01 * diagonals.max()):
            problem = (f"has FORCE_PLATFORM:CORNERS that are not a plate-sized rectangle (sides "
                       f"{', '.join(f'{s:.3g}' for s in sides)} m)")
            rotation = np.eye(3)
        else:
            rotation = np.stack([v / np.linalg.norm(v) for v in (axis_x, axis_y, axis_z)], axis=1)
        if kind in (2, 4):
            origin = origin if origin[2] > 0 else -origin  # ezc3d: the transducer lies below the surface
        cal_matrix = None
        if kind == 4:
            if cal.size < 36 * (k + 1):
                raise DataError(f"{where}: plate {number} is of type 4 but FORCE_PLATFORM:CAL_MATRIX has no 6 x 6 "
                                "matrix for it; re-export the file with the calibration matrix")
            cal_matrix = cal[36 * k: 36 * (k + 1)].reshape(6, 6, order="F")
        cop_poly = poly[12 * k: 12 * (k + 1)] if kind == 3 and poly.size >= 12 * (k + 1) else None
        scales, assumed = [], []
        for c, what in zip(chans, kinds, strict=True):
            unit = unit_key(analog_units[c]) if c < len(analog_units) else ""
            table = {"force": _FORCE_UNITS, "moment": _MOMENT_UNITS, "length": LENGTH_UNITS}.get(what)
            if table is not None and unit in table:
                scales.append(table[unit])
                continue
            fallback = {"force": 1.0, "moment": length_scale, "length": length_scale, "raw": 1.0}[what]
            scales.append(fallback)
            if what != "raw":
                name = analog_labels[c] if c < len(analog_labels) else f"channel {c + 1}"
                given = analog_units[c] if c < len(analog_units) else "missing"
                assumed.append(f"{name} ({given!r})")
        if kind == 4:
            scales = [1.0, 1.0, 1.0, length_scale, length_scale, length_scale]
            notes.append(f"plate {number} (type 4): forces and moments after CAL_MATRIX taken in N and "
                         f"N {point_unit} (ezc3d's convention)")
        elif assumed:
            notes.append(f"plate {number}: ANALOG:UNITS of {', '.join(assumed)} is not a force, moment or "
                         f"length unit; taken as N, N {point_unit} and {point_unit} (ezc3d's convention)")
        plates.append(ForcePlate(number, kind, corners, rotation, origin, chans, tuple(scales),
                                 cal_matrix=cal_matrix, cop_poly=cop_poly, problem=problem))
    return plates, notes


def to_point_rate(signals: np.ndarray, factor: int) -> np.ndarray:
    """Analog samples ``(k, factor * n)`` at the point rate ``(k, n)``: each frame's first sample
    instant, after a zero-phase anti-alias low-pass (scipy.signal.resample_poly: a Kaiser-windowed
    FIR of 20 ``factor`` + 1 taps cutting at the point rate's Nyquist frequency). The ends are
    extended by odd reflection (value and slope continue, as scipy's filtfilt does), which keeps
    the end frames within 0.01 mm on a 3 cm, 0.3 Hz sway. ``factor`` = 1 returns the signals."""
    signals = np.asarray(signals, dtype=float)
    if factor == 1:
        return signals
    from scipy.signal import resample_poly

    pad = 10 * factor  # the filter's half-length
    if signals.shape[1] <= pad:
        return resample_poly(signals, 1, factor, axis=1, padtype="line")
    head = 2 * signals[:, :1] - signals[:, pad:0:-1]
    tail = 2 * signals[:, -1:] - signals[:, -2:-pad - 2:-1]
    out = resample_poly(np.hstack([head, signals, tail]), 1, factor, axis=1)
    return out[:, 10: 10 + signals.shape[1] // factor]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The (start, end) of each run of True in ``mask``, end excluded."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def to_point_rate_within(signals: np.ndarray, loaded: np.ndarray, factor: int) -> np.ndarray:
    """[`to_point_rate`][dipfit.io.forceplate.to_point_rate] within each stretch of samples where
    ``loaded`` holds, each extended by odd reflection at its own ends: a load change does not
    leak into the frames before or after it. Frames whose instant (their first sample) lies
    outside every stretch are NaN; a stretch of at most ``factor`` samples is taken unfiltered.

    Parameters
    ----------
    signals : numpy.ndarray, shape (k, factor * n)
        Analog samples.
    loaded : numpy.ndarray of bool, shape (factor * n,)
        The samples to keep (a plate's loaded samples).
    factor : int
        Analog samples per point frame.

    Returns
    -------
    numpy.ndarray, shape (k, n)
        Each frame's value at its instant, NaN outside the stretches.
    """
    signals = np.asarray(signals, dtype=float)
    n = signals.shape[1] // factor
    out = np.full((signals.shape[0], n), np.nan)
    if factor == 1:
        out[:, loaded[:n]] = signals[:, :n][:, loaded[:n]]
        return out
    from scipy.signal import resample_poly

    for start, end in _runs(loaded[: n * factor]):
        first, last = -(-start // factor), -(-end // factor)  # frames whose instants lie in the stretch
        if last <= first:
            continue
        segment = signals[:, start:end]
        if end - start <= factor:
            out[:, first:last] = segment[:, first * factor - start:: factor][:, : last - first]
            continue
        pad = min(10 * factor, end - start - 1)  # the filter's half-length, or what the stretch allows
        head = 2 * segment[:, :1] - segment[:, pad:0:-1]
        tail = 2 * segment[:, -1:] - segment[:, -2:-pad - 2:-1]
        at = pad + first * factor - start  # the first frame instant in the extended segment
        skip = at % factor
        filtered = resample_poly(np.hstack([head, segment, tail])[:, skip:], 1, factor, axis=1, padtype="line")
        out[:, first:last] = filtered[:, (at - skip) // factor: (at - skip) // factor + last - first]
    return out


@dataclass(frozen=True)
class LoadRules:
    """When a frame has a centre of pressure.

    Attributes
    ----------
    plate_fraction : float
        A plate counts when its vertical load exceeds this fraction of the body weight (0.15:
        above the 20-99 N that unloaded plates of the C3D.org sample read, for subjects over
        67 kg; a foot in standing carries far more).
    total_fraction : float
        A frame has a CoP when its counted plates carry at least this fraction of the body
        weight (0.8: quiet standing and slow sway keep the vertical force within about 5 % of
        the weight; stepping on or off, or a foot beside the plates, does not).
    margin_m : float
        How far outside its plate a loaded plate's CoP may fall before the frame is refused [m].
    unloaded_n : float
        Below this vertical force [N] a plate is unloaded, whatever the body weight (20 N: a
        foot that touches a plate loads it with far more; unloaded plates read up to about
        100 N, which ``plate_fraction`` covers). A plate is loaded in a sample when its vertical
        force exceeds both this and ``plate_fraction`` of the weight; it is filtered within each
        loaded stretch and gives no CoP outside them.
    """

    plate_fraction: float = 0.15
    total_fraction: float = 0.8
    margin_m: float = 0.02
    unloaded_n: float = 20.0

    def __post_init__(self):
        if not (0 < self.plate_fraction < 1 and 0 < self.total_fraction <= 1.5 and self.margin_m >= 0
                and self.unloaded_n >= 0):
            raise DataError(f"LoadRules({self.plate_fraction}, {self.total_fraction}, {self.margin_m}, "
                            f"{self.unloaded_n}): the fractions must lie in (0, 1) and (0, 1.5], the margin and "
                            "the unloaded force be 0 or more")


@dataclass
class NetCop:
    """The net centre of pressure of a file's plates, at the point rate.

    Attributes
    ----------
    cop : ndarray, shape (3, n)
        Laboratory coordinates [m]; NaN where ``valid`` is False.
    load : ndarray, shape (n,)
        Vertical load on the counted plates [N].
    valid : ndarray of bool, shape (n,)
        Frames with a CoP.
    weight_n : float
        Body weight the rules were applied to [N].
    weight_from : str
        ``"subject"`` (its mass times g) or ``"plates"`` (estimated from the loads).
    plates_used : tuple of int
        Plates counted in at least one frame.
    notes : list of str
        What was assumed or left out.
    force : ndarray, shape (3, n), or None
        The force the feet exert on the counted plates [N], laboratory axes (each plate in the
        frames it is loaded, filtered within its loaded stretches).
    """

    cop: np.ndarray
    load: np.ndarray
    valid: np.ndarray
    weight_n: float
    weight_from: str
    plates_used: tuple[int, ...]
    notes: list[str] = field(default_factory=list)
    force: np.ndarray | None = None

    @property
    def invalid_frames(self) -> int:
        """Number of frames without a CoP."""
        return int((~self.valid).sum())


def centre_of_pressure(plates: list[ForcePlate], analogs: np.ndarray, factor: int, *, up: np.ndarray,
                       body_mass: float | None = None, rules: LoadRules | None = None,
                       where: str) -> NetCop | None:
    """The net CoP of the usable plates at the point rate; None if no plate can be used.

    Parameters
    ----------
    plates : list of ForcePlate
        From [`c3d_force_plates`][dipfit.io.forceplate.c3d_force_plates].
    analogs : ndarray, shape (channels, factor * frames)
        The file's analog channels in its own units.
    factor : int
        Analog samples per point frame.
    up : ndarray, shape (3,)
        The laboratory's upward unit vector.
    body_mass : float, optional
        The subject's mass [kg]; without it the weight is estimated from the plates: the median
        total load of the frames carrying over half its 99th percentile, less the median of the
        frames carrying under 30 % of it (the plates' offsets, when the subject steps off).
    rules : LoadRules, optional
        Which frames have a CoP (default ``LoadRules()``).
    where : str
        The file, for messages.

    Returns
    -------
    NetCop or None

    Raises
    ------
    DataError
        If the plates read what no person on them gives: a median vertical force in the loaded
        frames above ``MAX_WEIGHT_N`` or, for a load that comes and goes, below
        ``MIN_WEIGHT_N``; in quiet standing, a median over ``WEIGHT_TOLERANCE`` from the
        subject's weight; a plate whose CoP lies off the plate in most of its loaded frames.
        The message names the file, the plate, the force or distance and the likely cause.
    """
    rules = LoadRules() if rules is None else rules
    notes = [f"plate {p.number} left out: it {p.problem}" for p in plates if p.problem]
    usable = [p for p in plates if p.problem is None]
    upright = []
    for plate in usable:
        tilt = np.degrees(np.arccos(np.clip(abs(plate.rotation[:, 2] @ up), 0.0, 1.0)))
        if tilt > 10.0:
            notes.append(f"plate {plate.number} left out: its normal is {tilt:.0f} deg from the vertical")
        else:
            upright.append(plate)
    broken = [p for p in plates if p.problem and p.channels]
    if not upright:
        return None
    n = analogs.shape[1] // factor
    wrenches, vertical = [], []
    for plate in upright:
        force, moment = plate.wrench(analogs[:, : n * factor])
        wrenches.append(np.vstack([force, moment]))
        vertical.append(np.abs((plate.rotation @ force).T @ up))
        if not np.any(force) and not np.any(moment):
            note = (f"{where}: plate {plate.number} reads exactly 0 in every sample of its channels: it was not "
                    "recorded (amplifier off, channels not exported); any load on it is missing from the CoP")
            notes.append(note)
            warnings.warn(note, DataWarning, stacklevel=3)
    vertical = np.array(vertical)  # (plates, analog samples), unfiltered
    instant = vertical[:, : n * factor: factor]  # at each frame's instant
    total = instant.sum(axis=0)
    _check_plausible_loads(upright, instant, body_mass, rules, where)
    if body_mass is not None:
        weight, weight_from = float(body_mass) * GRAVITY, "subject"
        high = np.percentile(total, 99) if total.size else 0.0
        if high < rules.total_fraction * weight:
            notes.append(f"the plates carry {high:.0f} N at most (99th percentile) but the subject weighs "
                         f"{weight:.0f} N: no frame has {rules.total_fraction:.0%} of the weight on the plates; "
                         "check FORCE_PLATFORM:CHANNEL and the channels' units, or the subject's mass")
    else:
        high = np.percentile(total, 99) if total.size else 0.0
        weight, weight_from = float(np.median(total[total > 0.5 * high])) if high > 0 else 0.0, "plates"
        empty = total[total < 0.3 * high]  # frames with nobody on the plates give their offsets
        if empty.size >= 0.01 * total.size and weight > 0:
            weight -= float(np.median(empty))
        if weight < MIN_WEIGHT_N:
            notes.append(f"the plates never carry more than {high:.0f} N: nobody stands on them")
            weight = np.inf
        else:
            notes.append(f"body weight estimated from the plates: {weight:.0f} N ({weight / GRAVITY:.1f} kg)")
    threshold = max(rules.unloaded_n, rules.plate_fraction * weight)
    loads, cops, forces = [], [], []
    for plate, wrench, pushed in zip(upright, wrenches, vertical, strict=True):
        filtered = to_point_rate_within(wrench, pushed > threshold, factor)  # NaN outside the loaded stretches
        force, moment = filtered[:3], filtered[3:]
        load = np.abs((plate.rotation @ force).T @ up)
        loads.append(np.where(load > rules.unloaded_n, load, np.nan))
        local = plate.cop_local(force, moment)
        cops.append((plate, local, plate.centre[:, None] + plate.rotation @ local))
        forces.append(plate.rotation @ force)
    loads = np.array(loads)
    counted = np.isfinite(loads)
    loads = np.nan_to_num(loads)
    load = loads.sum(axis=0)
    valid = load >= rules.total_fraction * weight
    weighted = np.zeros((3, n))
    pushed = np.zeros((3, n))
    outside = np.zeros(n, bool)
    for k, (plate, local, cop) in enumerate(cops):
        use = counted[k]
        beyond = np.any(np.abs(local[:2]) > plate.half_size[:, None] + rules.margin_m, axis=0)
        beyond |= ~np.isfinite(cop).all(axis=0)
        off = use & beyond
        _check_on_plate(plate, local, use, off, where)
        outside |= off
        weighted += np.where(use, np.nan_to_num(cop) * loads[k], 0.0)
        pushed += np.where(use, np.nan_to_num(forces[k]), 0.0)
        if off.any():
            notes.append(f"plate {plate.number}: {int(off.sum())} loaded frames have a CoP outside the "
                         f"plate (by more than {rules.margin_m * 100:g} cm): those frames have no CoP")
    for plate in broken:
        raw_load = np.abs(to_point_rate(plate.wrench(analogs[:, : n * factor])[0][2:3], factor)[0])
        hidden = raw_load > threshold
        if hidden.any():
            outside |= hidden
            notes.append(f"plate {plate.number} carries load in {int(hidden.sum())} frames but cannot be used: "
                         "those frames have no CoP")
    valid &= ~outside
    with np.errstate(divide="ignore", invalid="ignore"):
        net = weighted / load
    net[:, ~valid] = np.nan
    used = tuple(p.number for p, row in zip(upright, counted, strict=True) if row.any())
    return NetCop(net, load, valid, weight, weight_from, used, notes, force=pushed)


#: The largest and smallest median vertical force a person standing on the plates gives [N]
#: (306 kg, 20 kg): a median beyond them is the file's scale or units, not a subject.
MAX_WEIGHT_N = 3000.0
MIN_WEIGHT_N = 200.0
#: How far the median vertical force of a quiet-standing trial may lie from the subject's weight.
WEIGHT_TOLERANCE = 0.2
#: Where the plates' readings are read wrong (the scale factors, the units, the sample format).
_SCALE_CAUSE = ("the analog scale (ANALOG:SCALE, ANALOG:GEN_SCALE) or the force channels' ANALOG:UNITS are likely "
                "wrong, or the file's float samples were read as 16-bit integers (the sign of POINT:SCALE or of "
                "the header's scale factor)")


def _check_plausible_loads(plates, instant, body_mass, rules, where) -> None:
    """Refuse vertical forces no person standing on the plates gives: a median beyond
    ``MAX_WEIGHT_N``, or below ``MIN_WEIGHT_N`` for a load that comes and goes (the total's 5th
    to 95th percentile over the trial spanning over 2.5 ``rules.unloaded_n``: not an unloaded
    plate's constant offset), in the frames the plates read more than ``rules.unloaded_n``; with
    a mass, a quiet-standing trial (the total's interquartile range within 20 % of its median)
    whose median lies more than ``WEIGHT_TOLERANCE`` from m g."""
    total = instant.sum(axis=0)
    on = total > rules.unloaded_n
    if not on.any():
        return
    median = float(np.median(total[on]))
    shares = [float(np.median(row[on])) for row in instant]
    plate = plates[int(np.argmax(shares))]
    which = f"plate {plate.number} {max(shares):.0f} N of it"
    if median > MAX_WEIGHT_N:
        raise DataError(f"{where}: the plates' vertical force has a median of {median:.0f} N in the loaded frames "
                        f"({which}), more than any person weighs ({MAX_WEIGHT_N:.0f} N): "
                        f"{_SCALE_CAUSE}")
    low, high = np.percentile(total, [5, 95])  # over the trial: stepping on and off, not an offset
    if median < MIN_WEIGHT_N and high - low > 2.5 * rules.unloaded_n:
        raise DataError(f"{where}: the plates' vertical force has a median of {median:.0f} N in the loaded frames "
                        f"({which}), a load that comes and goes but less than any person "
                        f"weighs ({MIN_WEIGHT_N:.0f} N): {_SCALE_CAUSE}")
    if body_mass is None:
        return
    weight = float(body_mass) * GRAVITY
    whole = float(np.median(total))
    first, third = np.percentile(total, [25, 75])
    if whole > rules.unloaded_n and third - first <= WEIGHT_TOLERANCE * whole \
            and abs(whole - weight) > WEIGHT_TOLERANCE * weight:
        raise DataError(f"{where}: in quiet standing the plates' vertical force has a median of {whole:.0f} N "
                        f"({which}) but the subject weighs {weight:.0f} N ({body_mass:g} kg x "
                        f"{GRAVITY} m/s^2), {abs(whole / weight - 1):.0%} off: the subject's mass, a plate not "
                        f"recorded, or {_SCALE_CAUSE}")


def _check_on_plate(plate, local, use, off, where) -> None:
    """Refuse a plate whose CoP falls outside it in most of its loaded frames (at least ten):
    its channels are read wrong, not its subject's feet beside it."""
    if use.sum() < 10 or off.sum() <= 0.5 * use.sum():
        return
    distance = np.linalg.norm(np.nan_to_num(local[:2, off], nan=np.inf), axis=0)
    size = 2e3 * plate.half_size
    raise DataError(f"{where}: plate {plate.number}'s CoP lies outside the plate in {int(off.sum())} of its "
                    f"{int(use.sum())} loaded frames (median {1e3 * np.median(distance):.0f} mm from its centre, the "
                    f"plate {size[0]:.0f} x {size[1]:.0f} mm): its moment or CoP channels' ANALOG:UNITS, "
                    f"FORCE_PLATFORM:ORIGIN or CHANNEL, or {_SCALE_CAUSE}")


# -- PDS files and sway measures ------------------------------------------------------------------
_PDS_COLUMNS = ("Time", "RGRF_X", "RGRF_Y", "LGRF_X", "LGRF_Y", "RCOP_X", "LCOP_X", "RCOP_Z", "LCOP_Z")


@dataclass
class ForcePlateRecording:
    """A CoP recording.

    Attributes
    ----------
    time : ndarray
        Sample times [s].
    cop : ndarray
        Antero-posterior CoP [m, laboratory frame].
    fx, fy : ndarray
        Ground reaction along the AP axis and vertical [N].
    source : str
        Where it came from.
    cop_ml : ndarray or None
        Medio-lateral CoP [m, laboratory frame], when recorded.
    notes : tuple of str
        What was assumed or left out in reading it.
    """

    time: np.ndarray
    cop: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    source: str
    cop_ml: np.ndarray | None = None
    notes: tuple[str, ...] = ()

    def sway(self) -> SwayMeasures:
        """Sway measures of the recording ([`sway_measures`][dipfit.io.forceplate.sway_measures]).

        Returns
        -------
        SwayMeasures
            From ``time``, ``cop`` (AP) and ``cop_ml`` (the 2-D measures NaN without it).

        Raises
        ------
        DataError
            From [`sway_measures`][dipfit.io.forceplate.sway_measures], the message prefixed with
            ``source``.
        """
        try:
            return sway_measures(self.time, self.cop, self.cop_ml)
        except DataError as exc:
            raise DataError(f"{self.source}: {exc}") from None


def read_pds_grf(path: str | Path) -> ForcePlateRecording:
    """Read a PDS ``*grf.txt`` file; DataError naming the file and the column if it is not one.

    The net AP and ML CoPs are the two plates' CoPs weighted by their vertical forces.

    Parameters
    ----------
    path : str or Path
        The tab-separated PDS force file, with the columns Time, RGRF_X, RGRF_Y, LGRF_X,
        LGRF_Y, RCOP_X, LCOP_X, RCOP_Z and LCOP_Z.

    Returns
    -------
    ForcePlateRecording
        ``time`` [s] from Time; ``cop`` (X, antero-posterior) and ``cop_ml`` (Z,
        medio-lateral) [m], laboratory axes; ``fx`` the sum of the plates' X forces and ``fy``
        of their vertical (Y) forces [N].

    Raises
    ------
    DataError
        If the file cannot be read as tab-separated text, lacks a column, holds a non-numeric
        value, or its total vertical force is not positive at every sample.
    """
    path = Path(path)
    try:
        data = pd.read_csv(path, sep="\t")
    except (OSError, pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: cannot read as a tab-separated PDS force file ({str(exc).splitlines()[0]})") from None
    missing = [c for c in _PDS_COLUMNS if c not in data.columns]
    if missing:
        raise DataError(f"{path}: missing columns {missing}; expected a PDS *grf.txt file (two plates)")
    values = data[list(_PDS_COLUMNS)].apply(pd.to_numeric, errors="coerce")
    if values.isna().any().any():
        column = values.columns[values.isna().any()][0]
        raise DataError(f"{path}: column {column} has non-numeric values; the file is damaged")
    right, left = values.RGRF_Y.to_numpy(), values.LGRF_Y.to_numpy()
    if np.any(right + left <= 0):
        raise DataError(f"{path}: the total vertical force is not positive at some sample: nobody on the plates")
    total = right + left
    cop = (values.RCOP_X.to_numpy() * right + values.LCOP_X.to_numpy() * left) / total
    cop_ml = (values.RCOP_Z.to_numpy() * right + values.LCOP_Z.to_numpy() * left) / total
    return ForcePlateRecording(time=values.Time.to_numpy(), cop=cop,
                               fx=values.RGRF_X.to_numpy() + values.LGRF_X.to_numpy(), fy=total,
                               source=str(path), cop_ml=cop_ml)
