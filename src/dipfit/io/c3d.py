"""Motion capture: sagittal ankle and hip angles and the CoP from a C3D file (through ezc3d).

[`read_c3d`][dipfit.io.c3d.read_c3d] reads the markers ([`dipfit.io.markers`][dipfit.io.markers]:
roles, gaps, the facing direction, the angles) and the force plates
([`dipfit.io.forceplate`][dipfit.io.forceplate]: ezc3d's platform model, in SI), and returns a
[`LabRecording`][dipfit.io.c3d.LabRecording]:

- ``ankle_rad``, ``hip_rad`` (legs from the vertical, trunk relative to the legs,
  positive forward) and ``head_m`` (head marker forward of the ankle) at the point rate;
- ``cop_m``: the net CoP of the loaded plates, metres along the subject's forward axis from the
  ankle marker (both malleoli's mean where there are two), NaN in frames without one
  ([`LoadRules`][dipfit.io.forceplate.LoadRules]);
- ``target_m`` when ``target`` names a marker (its position forward of the ankle) or an analog
  channel in a length unit (a displacement of unknown zero: centred on the mean head position,
  or the shoulder's where there is no head marker).

Labels are read from POINT:LABELS, LABELS2, ...; only the first POINT:USED of them have data,
and a label beyond those, a label listed twice or a missing one is a DataError naming it.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from dipfit._files import require_file
from dipfit.errors import DataError
from dipfit.io.forceplate import (
    LENGTH_UNITS,
    ForcePlateRecording,
    LoadRules,
    NetCop,
    c3d_force_plates,
    centre_of_pressure,
    to_point_rate,
    unit_key,
)
from dipfit.io.markers import MAX_GAP_S, LabAxes, angles_from_markers, axis_vector, fill_gaps, find_label

if TYPE_CHECKING:
    import ezc3d

__all__ = ["MARKERS", "LabRecording", "open_c3d", "point_labels", "read_c3d", "read_c3d_plates"]

#: dipfit 0.1's default marker names, still tried first (see ``dipfit.io.markers.ROLE_LABELS``).
MARKERS = {"ankle": "LMAL", "hip": "GTR", "head": "HEAD", "shoulder": "SHO"}


@dataclass
class LabRecording:
    """Sagittal angles (and CoP, target) read from a laboratory file.

    Attributes
    ----------
    data : pandas.DataFrame
        ``time_s``, ``ankle_rad``, ``hip_rad`` and, where available, ``head_m``, ``cop_m``
        (NaN in frames without a CoP), ``target_m``; SI units, dipfit's conventions (docs/model.md).
    rate_hz : float
        Sampling rate [Hz].
    axes : LabAxes or None
        The forward and vertical axes used and how they were found (None for joint angles).
    markers : dict
        Role -> the labels used for it.
    filled : dict
        Marker label -> number of frames filled by the spline (only markers that had gaps).
    cop : NetCop or None
        The force plates' result (None without usable plates).
    notes : list of str
        What was assumed, left out or filled.
    source : str
        The file read.
    """

    data: pd.DataFrame
    rate_hz: float
    axes: LabAxes | None
    markers: dict[str, tuple[str, ...]]
    filled: dict[str, int]
    cop: NetCop | None
    notes: list[str] = field(default_factory=list)
    source: str = ""

    def to_dataframe(self) -> pd.DataFrame:
        """A copy of ``data``.

        Returns
        -------
        pandas.DataFrame
            The samples, SI units; changing it leaves the recording as it was.
        """
        return self.data.copy()

    def __repr__(self) -> str:
        span = f"{len(self.data)} frames at {self.rate_hz:g} Hz"
        facing = f", forward {self.axes.forward}, vertical {self.axes.vertical}" if self.axes else ""
        return f"LabRecording({self.source!r}: {span}{facing}, columns {list(self.data.columns)})"


def open_c3d(path: str | Path) -> ezc3d.c3d:
    """The ezc3d ``c3d`` object of a file; DataError if ezc3d is absent or the file unreadable.

    Parameters
    ----------
    path : str or Path
        The C3D file.

    Returns
    -------
    ezc3d.c3d
        The opened file (parameters, points and analogs in the file's units).

    Raises
    ------
    DataError
        If ezc3d is not installed, the file does not exist, or ezc3d cannot read it.
    """
    try:
        import ezc3d
    except ImportError:  # pragma: no cover - ezc3d is a dependency of the c3d and test extras
        raise DataError(f"{path}: reading C3D needs ezc3d; pip install 'dipfit[c3d]'") from None
    path = require_file(path, what="C3D file")  # a folder or FIFO would hang ezc3d
    try:
        c3d = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable C3D file ({exc})") from None
    declared = _declared_frames(path)
    held = np.asarray(c3d["data"]["points"]).shape[2]
    if declared is not None and held < declared:
        # ezc3d reads what is there and rewrites the header's count to it: a file cut short (a copy
        # interrupted, a download) would otherwise come in as a shorter recording without a word.
        raise DataError(f"{path}: the header declares {declared} frames but the file holds {held}: it is "
                        "truncated; copy it again from the lab's original")
    return c3d


def _declared_frames(path: Path) -> int | None:
    """The frame count a C3D file's own header declares (words 4 and 5: first and last frame),
    or None where it cannot say (a count beyond the 16-bit words, an unknown processor type)."""
    with open(path, "rb") as handle:  # a regular file: require_file checked it
        header = handle.read(512)
        if len(header) < 10 or header[1] != 0x50:
            return None
        handle.seek((header[0] - 1) * 512)
        parameters = handle.read(4)
    if len(parameters) < 4:
        return None
    order = {84: "<", 85: "<", 86: ">"}.get(parameters[3])  # Intel, DEC, MIPS (C3D User Guide, ch. 2)
    if order is None:
        return None
    first, last = struct.unpack(f"{order}HH", header[6:10])
    if last == 0xFFFF or last < first:
        return None
    return last - first + 1


def _values(c3d, group: str, name: str, default=None):
    try:
        return c3d["parameters"][group][name]["value"]
    except KeyError:
        return default


def point_labels(c3d) -> list[str]:
    """POINT:LABELS followed by LABELS2, LABELS3, ... (files with more than 255 points).

    Parameters
    ----------
    c3d : ezc3d.c3d
        The opened file ([`open_c3d`][dipfit.io.c3d.open_c3d]).

    Returns
    -------
    list of str
        Every label, stripped of blanks, in the file's order; possibly more than POINT:USED
        (only the first POINT:USED have data). Empty without POINT:LABELS.
    """
    labels = [str(v).strip() for v in _values(c3d, "POINT", "LABELS", [])]
    k = 2
    while _values(c3d, "POINT", f"LABELS{k}") is not None:
        labels += [str(v).strip() for v in _values(c3d, "POINT", f"LABELS{k}")]
        k += 1
    return labels


def _length_scale(c3d, path: Path, units: str | None) -> float:
    given = _values(c3d, "POINT", "UNITS", [])
    unit = units if units is not None else (str(given[0]).strip() if len(given) else "")
    if not unit:
        raise DataError(f"{path}: POINT:UNITS is missing, so lengths cannot be converted to metres; "
                        "pass units='mm' (or 'm', 'cm'; dipfit import --units mm) for the file's lengths")
    if unit_key(unit) not in LENGTH_UNITS:
        raise DataError(f"{path}: POINT:UNITS is {unit!r}; expected mm, cm or m")
    return LENGTH_UNITS[unit_key(unit)]


def _frame_range(frames, n: int, path: Path) -> tuple[int, int]:
    if frames is None:
        return 0, n
    try:
        first, last = (int(v) for v in frames)
    except (TypeError, ValueError):
        raise DataError(f"frames = {frames!r}: give (first, last), 0-based, last excluded") from None
    if not 0 <= first < last <= n or last - first < 2:
        raise DataError(f"{path}: frames {first}:{last} are not inside the recording's {n} frames (0:{n}); "
                        "give FIRST:LAST with 0 <= FIRST < LAST <= the frame count")
    return first, last


def read_c3d(
    path: str | Path,
    *,
    markers: Mapping | None = None,
    forward: str | None = None,
    vertical: str | None = None,
    frames: tuple[int, int] | None = None,
    target: str | None = None,
    body_mass: float | None = None,
    rules: LoadRules | None = None,
    max_gap_s: float = MAX_GAP_S,
    units: str | None = None,
) -> LabRecording:
    """Read a C3D file: sagittal angles, head, CoP and target at the point rate.

    Parameters
    ----------
    path : str or Path
        The C3D file.
    markers : mapping, optional
        Role (ankle, hip, head, shoulder, heel, toe) -> a label, several labels (averaged;
        a list or ``"A+B"``) or None; other roles are looked up in
        ``dipfit.io.markers.ROLE_LABELS``.
    forward, vertical : str, optional
        Signed laboratory axes (x, -x, y, -y, z, -z); found from the markers if not given, and
        checked against them if given.
    frames : (int, int), optional
        First and last frame, 0-based from the first recorded frame, last excluded.
    target : str, optional
        A marker label or an analog channel label giving ``target_m``.
    body_mass : float, optional
        The subject's mass [kg], for the load rules; estimated from the plates if not given.
    rules : LoadRules, optional
        Which frames have a CoP (default ``LoadRules()``).
    max_gap_s : float
        Longest marker gap filled by a spline [s].
    units : str, optional
        The file's length unit when POINT:UNITS is missing or wrong.

    Returns
    -------
    LabRecording
        ``time_s`` (from the first recorded frame), ``ankle_rad``, ``hip_rad`` and, where
        available, ``head_m``, ``cop_m`` and ``target_m``, at the point rate.

    Raises
    ------
    DataError
        Naming the file and the marker, channel or parameter on bad input.
    """
    path = Path(path)
    rules = LoadRules() if rules is None else rules
    c3d = open_c3d(path)
    where = str(path)
    rate = float(np.asarray(_values(c3d, "POINT", "RATE", [0])).ravel()[0])
    if not rate > 0:
        raise DataError(f"{path}: POINT:RATE is {rate}: the file has no marker data to read angles from")
    scale = _length_scale(c3d, path, units)
    points = np.asarray(c3d["data"]["points"])[:3] * scale  # (3, points, frames)
    n_points, n_frames = points.shape[1], points.shape[2]
    first, last = _frame_range(frames, n_frames, path)
    labels = point_labels(c3d)
    marked = angles_from_markers(labels, points[:, :, first:last], rate, markers=markers, forward=forward,
                                 vertical=vertical, first=first, where=where, list_name="POINT:LABELS",
                                 count_name="POINT:USED", max_gap_s=max_gap_s)
    axes, positions, used, filled = marked.axes, marked.positions, marked.used, marked.filled
    notes = list(marked.notes)
    data = pd.DataFrame({"time_s": np.arange(first, last) / rate, **marked.angles})
    ankle_forward = axes.forward_vector @ positions["ankle"]

    analogs = np.asarray(c3d["data"]["analogs"])[0] if np.asarray(c3d["data"]["analogs"]).size else np.zeros((0, 0))
    factor = analogs.shape[1] // n_frames if n_frames else 0
    if analogs.size and (factor < 1 or analogs.shape[1] != factor * n_frames):
        raise DataError(f"{path}: {analogs.shape[1]} analog samples for {n_frames} point frames: not a whole number "
                        "per frame; the file is damaged")
    plates, plate_notes = c3d_force_plates(c3d, length_scale=scale, where=where) if analogs.size else ([], [])
    notes += plate_notes
    cop = None
    if plates:
        cop = centre_of_pressure(plates, analogs, factor, up=axes.vertical_vector, body_mass=body_mass,
                                 rules=rules, where=where)
    if cop is not None:
        cop.cop, cop.load, cop.valid = cop.cop[:, first:last], cop.load[first:last], cop.valid[first:last]
        data["cop_m"] = axes.forward_vector @ cop.cop - ankle_forward
        notes += cop.notes
        if cop.invalid_frames and np.isfinite(cop.weight_n):
            notes.append(f"{cop.invalid_frames} of {last - first} frames have no CoP (under "
                         f"{rules.total_fraction:.0%} of {cop.weight_n:.0f} N on the plates, or a CoP off its plate)")
    elif plates:
        notes.append("no force plate could be used: " + "; ".join(f"plate {p.number} {p.problem}" for p in plates))
    if target is not None:
        data["target_m"], how = _target(c3d, path, target, labels, points[:, :n_points, first:last], rate,
                                         first, max_gap_s, axes, ankle_forward, data, positions, analogs, factor,
                                         scale)
        used["target"] = (target,)
        notes.append(how)
    return LabRecording(data=data, rate_hz=rate, axes=axes, markers=used, filled=filled, cop=cop, notes=notes,
                        source=where)


def _target(c3d, path, target, labels, points, rate, first, max_gap_s, axes, ankle_forward, data, positions,
            analogs, factor, scale):
    index = find_label(labels, target, where=f"{path}: POINT:LABELS")
    if index is not None and index >= points.shape[1]:
        raise DataError(f"{path}: target marker {target!r} is entry {index + 1} of POINT:LABELS but the file holds "
                        f"data for {points.shape[1]} markers (POINT:USED): the label list is longer than the data")
    if index is not None:
        xyz, count = fill_gaps(points[:, index], rate, label=target, where=str(path), first_frame=first,
                               max_gap_s=max_gap_s)
        filled = f", {count} frames filled" if count else ""
        return axes.forward_vector @ xyz - ankle_forward, f"target_m from marker {target!r}{filled}"
    analog_labels = [str(v).strip() for v in _values(c3d, "ANALOG", "LABELS", [])]
    channel = find_label(analog_labels, target, where=f"{path}: ANALOG:LABELS")
    if channel is None:
        raise DataError(f"{path}: target {target!r} is neither a marker (POINT:LABELS) nor an analog channel "
                        "(ANALOG:LABELS); name one of them with --target")
    units = [str(v).strip() for v in _values(c3d, "ANALOG", "UNITS", [])]
    unit = units[channel] if channel < len(units) else ""
    if unit_key(unit) not in LENGTH_UNITS:
        raise DataError(f"{path}: target channel {target!r} is in {unit or 'no unit'!r}, not a length; record the "
                        "target as a marker, or as a channel in m, cm or mm")
    signal = to_point_rate(analogs[channel: channel + 1], factor)[0] * LENGTH_UNITS[unit_key(unit)]
    signal = signal[first: first + len(data)]
    if not np.all(np.isfinite(signal)):
        raise DataError(f"{path}: target channel {target!r} has NaN samples; fill them or choose other frames")
    if "head_m" in data:
        centre, what = float(data.head_m.mean()), "the head marker"
    else:
        centre = float(np.mean(axes.forward_vector @ positions["shoulder"] - ankle_forward))
        what = "the shoulder marker"
    return (signal - signal.mean() + centre,
            f"target_m from analog channel {target!r} ({unit}), a displacement of unknown zero, centred on the mean "
            f"forward position of {what}")


def read_c3d_plates(
    path: str | Path,
    *,
    forward: str,
    vertical: str | None = None,
    body_mass: float | None = None,
    frames: tuple[int, int] | None = None,
    rules: LoadRules | None = None,
    units: str | None = None,
) -> ForcePlateRecording:
    """The net CoP of a C3D file's plates as a [`ForcePlateRecording`][dipfit.io.forceplate.ForcePlateRecording]
    (for sway measures).

    Parameters
    ----------
    path : str or Path
        The C3D file (markers are not needed).
    forward : str
        The subject's forward (antero-posterior) axis: x, -x, y, -y, z or -z.
    vertical : str, optional
        The upward axis; by default the axis along which every plate's normal lies.
    body_mass, frames, rules, units
        As [`read_c3d`][dipfit.io.c3d.read_c3d] (frames count point frames; analog samples
        without points).

    Returns
    -------
    ForcePlateRecording
        At the point rate (the analog rate if the file has no points): ``cop`` along forward
        and ``cop_ml`` along vertical x forward (the subject's left), laboratory origin [m];
        ``fx``, ``fy`` the ground reaction on the subject along forward and up [N]; NaN in
        frames without a CoP.

    Raises
    ------
    DataError
        If the file cannot be read, has no analog channels or no usable force plate, its
        rates or frame counts do not agree, ``forward`` is not horizontal, or ``frames`` is
        outside the recording.
    """
    path = Path(path)
    rules = LoadRules() if rules is None else rules
    c3d = open_c3d(path)
    analogs = np.asarray(c3d["data"]["analogs"])
    if not analogs.size:
        raise DataError(f"{path}: no analog channels, so no force plates; record them with the markers")
    analogs = analogs[0]
    rate = float(np.asarray(_values(c3d, "POINT", "RATE", [0])).ravel()[0])
    n_frames = np.asarray(c3d["data"]["points"]).shape[2]
    if rate > 0 and n_frames:
        factor = analogs.shape[1] // n_frames
        if factor < 1 or factor * n_frames != analogs.shape[1]:
            raise DataError(f"{path}: {analogs.shape[1]} analog samples for {n_frames} point frames; the file is "
                            "damaged")
    else:
        rate = float(np.asarray(_values(c3d, "ANALOG", "RATE", [0])).ravel()[0])
        factor, n_frames = 1, analogs.shape[1]
        if not rate > 0:
            raise DataError(f"{path}: neither POINT:RATE nor ANALOG:RATE is positive; the file is damaged")
    plates, notes = c3d_force_plates(c3d, length_scale=_length_scale(c3d, path, units), where=str(path))
    good = [p for p in plates if p.problem is None]
    if not good:
        raise DataError(f"{path}: no usable force plate"
                        + (": " + "; ".join(f"plate {p.number} {p.problem}" for p in plates) if plates else ""))
    if vertical is None:
        normals = np.array([p.rotation[:, 2] for p in good])
        axis = int(np.argmax(np.abs(normals).sum(axis=0)))
        up = np.zeros(3)
        up[axis] = 1.0  # the plates' z axes point down or up: only the axis matters for the load
    else:
        up = axis_vector(vertical, "vertical")
    ahead = axis_vector(forward, "forward")
    if abs(ahead @ up) > 0.5:
        raise DataError(f"{path}: forward = {forward!r} is not horizontal (the plates' normals give the vertical)")
    first, last = _frame_range(frames, n_frames, path)
    cop = centre_of_pressure(plates, analogs, factor, up=up, body_mass=body_mass, rules=rules, where=str(path))
    grf = -cop.force[:, first:last]  # the plates measure the feet's push; the ground pushes back
    if vertical is None and np.nanmean(up @ grf) < 0:
        up = -up  # the ground reaction points up
    lateral = np.cross(up, ahead)
    return ForcePlateRecording(time=np.arange(first, last) / rate, cop=ahead @ cop.cop[:, first:last],
                               fx=ahead @ grf, fy=up @ grf, source=str(path), cop_ml=lateral @ cop.cop[:, first:last],
                               notes=tuple(notes + cop.notes))
