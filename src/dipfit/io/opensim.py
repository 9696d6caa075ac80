"""OpenSim's exports: ``.trc`` marker files and ``.mot`` / ``.sto`` joint angles.

**Markers** ([`read_trc`][dipfit.io.opensim.read_trc]): a ``.trc`` file (OpenSim's "PathFileType 4 (X/Y/Z)" format:
a header of DataRate, NumFrames, NumMarkers, Units, ...; a row of marker names; a row of X1 Y1
Z1 ...; then Frame#, Time and three coordinates a marker, an empty field where it is missing)
goes through the same marker code as a C3D file ([`dipfit.io.markers`][dipfit.io.markers]): roles, gaps, the
laboratory's axes (OpenSim's are usually y up and x forward; they are found from the markers
or checked against them) and the angles.

**Joint angles** ([`read_mot`][dipfit.io.opensim.read_mot]): a ``.mot`` or ``.sto`` table (a header ending in
``endheader``, ``inDegrees=yes|no`` in it; then a row of column names, ``time`` first) of
OpenSim coordinates, mapped to the DIP's two angles with the knees taken as locked. Sign
conventions (OpenSim's lower-limb models: Delp et al. 1990 gait2392, Rajagopal et al. 2016):

- ``ankle_angle_r``: dorsiflexion positive. With the foot flat, dorsiflexion is the shank
  leaning forward: lambda_shank = ankle_angle;
- ``knee_angle_r``: flexion positive (Rajagopal 2016; gait2392 counts flexion negative: pass
  ``knee_flexion_sign=-1``). Flexing the knee tilts the thigh back relative to the shank:
  lambda_thigh = lambda_shank - knee_flexion;
- ``hip_flexion_r``: flexion positive, the trunk tilting forward on the thigh;
  ``lumbar_extension`` (where the model has one): extension positive, the torso tilting back on
  the pelvis: lambda_trunk = lambda_thigh + hip_flexion - lumbar_extension.

The DIP's legs segment runs from the ankle to the hip, so theta_ankle is the lean of that chord,
atan2(l_s sin lambda_shank + l_t sin lambda_thigh, l_s cos lambda_shank + l_t cos lambda_thigh),
with the shank and thigh lengths in Winter's (2009, Fig. 4.1) proportions (knee - ankle : hip -
knee heights = 0.246 : 0.245 of stature), and theta_hip = lambda_trunk - theta_ankle. With the
knee locked these are ankle_angle and hip_flexion - lumbar_extension exactly. Left and right
are averaged where both are present (``side="r"`` or ``"l"`` for one).

The knee is the DIP's assumption: a note is written when it flexes beyond
``KNEE_NOTE_DEG`` (the chord is then 0.4 % shorter than the locked leg) and the file is
refused beyond ``KNEE_LIMIT_DEG`` (2.4 %), as it is when the knee reads more than
``HYPEREXTENSION_LIMIT_DEG`` of hyperextension, which in standing means the model counts
flexion negative.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._files import require_file
from dipfit.anthropometrics import HEIGHT_FRACTIONS
from dipfit.errors import DataError
from dipfit.io._grid import off_grid
from dipfit.io.c3d import LabRecording
from dipfit.io.forceplate import LENGTH_UNITS, unit_key
from dipfit.io.markers import MAX_GAP_S, angles_from_markers, fill_gaps, find_label

__all__ = ["HYPEREXTENSION_LIMIT_DEG", "KNEE_LIMIT_DEG", "KNEE_NOTE_DEG", "read_mot", "read_trc"]

#: Knee flexion beyond which a note says the knees are not locked [deg].
KNEE_NOTE_DEG = 10.0
#: Knee flexion beyond which the file is refused [deg].
KNEE_LIMIT_DEG = 25.0
#: Knee hyperextension beyond which the file is refused [deg] (standing knees hyperextend a few
#: degrees at most).
HYPEREXTENSION_LIMIT_DEG = 5.0
#: Shank and thigh lengths as fractions of stature (Winter 2009, Fig. 4.1).
SHANK_FRACTION = HEIGHT_FRACTIONS["knee"] - HEIGHT_FRACTIONS["ankle"]
THIGH_FRACTION = HEIGHT_FRACTIONS["greater_trochanter"] - HEIGHT_FRACTIONS["knee"]


def _lines(path: Path) -> list[str]:
    path = require_file(path, what="file from OpenSim (.trc, .mot or .sto)")  # a FIFO would block the read for good
    try:
        return path.read_text(errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as text ({exc})") from None


def read_trc(
    path: str | Path,
    *,
    markers: Mapping | None = None,
    forward: str | None = None,
    vertical: str | None = None,
    frames: tuple[int, int] | None = None,
    target: str | None = None,
    max_gap_s: float = MAX_GAP_S,
) -> LabRecording:
    """Read an OpenSim ``.trc`` marker file: the sagittal angles (and head, target).

    Parameters
    ----------
    path : str or Path
        The ``.trc`` file.
    markers, forward, vertical, frames, max_gap_s
        As [`read_c3d`][dipfit.io.c3d.read_c3d].
    target : str, optional
        A marker giving ``target_m`` (its position forward of the ankle).

    Returns
    -------
    LabRecording
        No CoP (a ``.trc`` has no force plates).

    Raises
    ------
    DataError
        If the file cannot be read or is not a ``.trc`` (header, units, rate, rows, Time
        column), ``frames`` is outside it, a marker is missing or has a gap that cannot be
        filled, or the axes cannot be found or contradict the markers.
    """
    path = Path(path)
    lines = _lines(path)
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise DataError(f"{path}: not an OpenSim .trc file (its first line should start with PathFileType)")
    # Header names and values are separated by runs of blanks: one tab (Gait2354's files), two
    # (Rajagopal's values line) or spaces; neither a name nor a value holds a blank.
    header = dict(zip(lines[1].split(), lines[2].split(), strict=False))
    try:
        rate, count = float(header["DataRate"]), int(float(header["NumMarkers"]))
        unit = header["Units"]
    except (KeyError, ValueError):
        raise DataError(f"{path}: the header lacks DataRate, NumMarkers or Units (line 2-3); re-export the file") \
            from None
    if unit_key(unit) not in LENGTH_UNITS:
        raise DataError(f"{path}: Units is {unit!r}; expected mm, cm or m")
    if not rate > 0:
        raise DataError(f"{path}: DataRate is {rate}; it must be positive (Hz)")
    names = [name.strip() for name in lines[3].split("\t")[2:] if name.strip()]
    width = 2 + 3 * count  # Frame#, Time and NumMarkers x (X, Y, Z); empty fields are missing samples
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    declared = _declared_count(header.get("NumFrames"))
    if declared is not None and len(rows) < declared:
        raise DataError(f"{path}: the header declares NumFrames = {declared} but the file holds {len(rows)} rows of "
                        "data: it is cut short; copy it again from the original export")
    try:
        table = np.array([[float(v) if v.strip() else np.nan for v in row[:width]] + [np.nan] * (width - len(row))
                          for row in rows])
    except ValueError as exc:
        raise DataError(f"{path}: a data row is not numeric ({exc}); the file is damaged") from None
    if table.ndim != 2 or table.shape[0] < 2:
        raise DataError(f"{path}: fewer than two frames of data")
    time = table[:, 1]
    if np.any(~np.isfinite(time)) or np.any(np.diff(time) <= 0):
        raise DataError(f"{path}: the Time column does not increase in every row; fix the file")
    # OpenSim prints times to 1 ms or so: a 60 Hz file advances by 16 and 17 ms. Each time must
    # be t0 + k / DataRate within the rounding of its printed digits, and is then set to it.
    grid, bad, off, allowed = off_grid(time, rate)
    if bad.size:
        row = int(bad[0])
        raise DataError(f"{path}: the Time column is off 1/DataRate = {1 / rate:.4g} s steps at frame {row + 1} "
                        f"(Time {time[row]:.6g} s, {off[row] * 1e3:+.3g} ms from t0 + k/DataRate, beyond the "
                        f"{allowed[row] * 1e3:.2g} ms its printed digits allow); fix the file or its DataRate")
    time = grid
    points = table[:, 2:].T.reshape(count, 3, -1).transpose(1, 0, 2) * LENGTH_UNITS[unit_key(unit)]
    first, last = (0, points.shape[2]) if frames is None else tuple(int(v) for v in frames)
    if not 0 <= first < last <= points.shape[2]:
        raise DataError(f"{path}: frames {first}:{last} are not inside the file's {points.shape[2]} frames")
    points = points[:, :, first:last]
    marked = angles_from_markers(names, points, rate, markers=markers, forward=forward, vertical=vertical,
                                 first=first, where=str(path), list_name="the marker names (line 4)",
                                 count_name="NumMarkers", max_gap_s=max_gap_s)
    data = pd.DataFrame({"time_s": time[first:last], **marked.angles})
    notes = list(marked.notes)
    used = dict(marked.used)
    if target is not None:
        index = find_label(names[:count], target, where=f"{path}: the marker names")
        if index is None:
            raise DataError(f"{path}: target marker {target!r} is not in the file; name one of its markers")
        xyz, count = fill_gaps(points[:, index], rate, label=target, where=str(path), first_frame=first,
                               max_gap_s=max_gap_s)
        forward_axis = marked.axes.forward_vector
        data["target_m"] = forward_axis @ xyz - forward_axis @ marked.positions["ankle"]
        used["target"] = (target,)
        notes.append(f"target_m from marker {target!r}" + (f", {count} frames filled" if count else ""))
    return LabRecording(data=data, rate_hz=rate, axes=marked.axes, markers=used, filled=dict(marked.filled),
                        cop=None, notes=notes, source=str(path))


def _declared_count(value) -> int | None:
    """A header's row count (NumFrames, nRows, datarows) as an int; None if absent or not a count."""
    try:
        count = float(value)
    except (TypeError, ValueError):
        return None
    return int(count) if np.isfinite(count) and count >= 0 and count == int(count) else None


def _read_table(path: Path) -> tuple[dict, pd.DataFrame]:
    lines = _lines(path)
    end = next((k for k, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise DataError(f"{path}: no 'endheader' line: not an OpenSim .mot/.sto file")
    header = {}
    for line in lines[:end]:
        if "=" in line:
            key, value = line.split("=", 1)
            header[key.strip().lower()] = value.strip()
        elif line.strip().lower().startswith("datarows"):  # the older .mot header: "datarows 73"
            header["nrows"] = line.split()[-1]
    body = [line for line in lines[end + 1:] if line.strip()]
    declared = _declared_count(header.get("nrows"))
    if declared is not None and len(body) - 1 < declared:
        raise DataError(f"{path}: the header declares nRows = {declared} but the file holds {max(len(body) - 1, 0)} "
                        "rows of data: it is cut short; copy it again from the original export")
    if len(body) < 3:
        raise DataError(f"{path}: fewer than two rows of data after endheader")
    columns = body[0].split("\t") if "\t" in body[0] else body[0].split()
    columns = [c.strip() for c in columns]
    rows = [line.split() for line in body[1:]]
    for k, row in enumerate(rows):
        if len(row) != len(columns):
            raise DataError(f"{path}: data row {k + 1} has {len(row)} values, the header row names {len(columns)} "
                            "columns; the file is cut short or damaged")
    try:
        values = np.array([[float(v) for v in row] for row in rows])
    except ValueError as exc:
        raise DataError(f"{path}: a data row is not numeric ({exc}); the file is damaged") from None
    return header, pd.DataFrame(values, columns=columns)


def read_mot(
    path: str | Path,
    *,
    side: str = "both",
    knee_flexion_sign: int = 1,
    frames: tuple[int, int] | None = None,
    target: str | None = None,
) -> LabRecording:
    """Read OpenSim joint angles (``.mot`` / ``.sto``) as the DIP's ankle and hip angles.

    Parameters
    ----------
    path : str or Path
        The file.
    side : {"both", "r", "l"}
        Which leg's coordinates to use (both: their mean).
    knee_flexion_sign : {1, -1}
        +1 where ``knee_angle`` counts flexion positive (Rajagopal 2016), -1 where negative
        (gait2392).
    frames : (int, int), optional
        First and last row, 0-based, last excluded.
    target : str, optional
        A column giving ``target_m`` as it is (metres forward of the ankle, dipfit's convention).

    Returns
    -------
    LabRecording
        ``ankle_rad`` and ``hip_rad``; no axes, CoP or head.

    Raises
    ------
    DataError
        If the file cannot be read or is not a ``.mot`` / ``.sto`` table, lacks inDegrees,
        ``time`` or a coordinate needed, ``side``, ``knee_flexion_sign`` or ``frames`` is
        invalid, the knee flexes beyond ``KNEE_LIMIT_DEG`` or hyperextends beyond
        ``HYPEREXTENSION_LIMIT_DEG``, the target column is absent, time does not increase, or
        the angles used hold NaN.
    """
    path = Path(path)
    header, table = _read_table(path)
    degrees = header.get("indegrees", "").lower()
    if degrees not in ("yes", "no"):
        raise DataError(f"{path}: the header has no inDegrees=yes or inDegrees=no line; add the one that says "
                        "whether the angles are in degrees")
    if "time" not in table.columns:
        raise DataError(f"{path}: no 'time' column; the columns are {list(table.columns)[:12]}")
    if side not in ("both", "r", "l"):
        raise DataError(f"side = {side!r}: give 'both', 'r' or 'l'")
    if knee_flexion_sign not in (1, -1):
        raise DataError(f"knee_flexion_sign = {knee_flexion_sign!r}: give 1 or -1")
    if frames is not None:
        first, last = (int(v) for v in frames)
        if not 0 <= first < last <= len(table):
            raise DataError(f"{path}: rows {first}:{last} are not inside the file's {len(table)} rows")
        table = table.iloc[first:last].reset_index(drop=True)
    to_rad = math.pi / 180 if degrees == "yes" else 1.0
    sides = ("r", "l") if side == "both" else (side,)

    def coordinate(name: str, *, required: bool = True):
        present = [f"{name}_{s}" for s in sides if f"{name}_{s}" in table.columns]
        if not present:
            if required:
                raise DataError(f"{path}: no {' or '.join(f'{name}_{s}' for s in sides)} column; the dipfit angles "
                                f"need ankle_angle, knee_angle and hip_flexion (the columns are "
                                f"{list(table.columns)[:15]})")
            return None, ()
        return table[present].to_numpy().mean(axis=1) * to_rad, tuple(present)

    ankle, ankle_cols = coordinate("ankle_angle")
    knee, knee_cols = coordinate("knee_angle")
    hip, hip_cols = coordinate("hip_flexion")
    knee = knee_flexion_sign * knee
    lumbar = table["lumbar_extension"].to_numpy() * to_rad if "lumbar_extension" in table.columns else None
    notes = []
    flexion = np.degrees(knee)
    if flexion.min() < -HYPEREXTENSION_LIMIT_DEG:
        raise DataError(f"{path}: {'/'.join(knee_cols)} reads {-flexion.min():.0f} deg of hyperextension with flexion "
                        f"counted {'positive' if knee_flexion_sign > 0 else 'negative'}: if the model counts knee "
                        "flexion the other way (gait2392 counts it negative), pass knee_flexion_sign="
                        f"{-knee_flexion_sign} (dipfit import --knee-flexion-sign {-knee_flexion_sign})")
    if flexion.max() > KNEE_LIMIT_DEG:
        raise DataError(f"{path}: the knee flexes to {flexion.max():.0f} deg ({'/'.join(knee_cols)}); the double "
                        f"inverted pendulum assumes locked knees (dipfit accepts up to {KNEE_LIMIT_DEG:g} deg): "
                        "choose frames where the subject stands with straight legs")
    if flexion.max() > KNEE_NOTE_DEG:
        notes.append(f"the knee flexes to {flexion.max():.0f} deg: the legs are not straight and the ankle-hip chord "
                     "is shorter than the model's legs")
    shank = ankle
    thigh = ankle - knee
    theta_ankle = np.arctan2(SHANK_FRACTION * np.sin(shank) + THIGH_FRACTION * np.sin(thigh),
                             SHANK_FRACTION * np.cos(shank) + THIGH_FRACTION * np.cos(thigh))
    trunk = thigh + hip - (lumbar if lumbar is not None else 0.0)
    data = pd.DataFrame({"time_s": table["time"].to_numpy(), "ankle_rad": theta_ankle,
                         "hip_rad": trunk - theta_ankle})
    if "pelvis_tilt" in table.columns:
        pitch = np.degrees(np.median(table["pelvis_tilt"].to_numpy() * to_rad + hip - knee + ankle))
        if abs(pitch) > 5.0:
            notes.append(f"pelvis_tilt + hip_flexion - knee flexion + ankle_angle gives the foot a pitch of "
                         f"{pitch:.0f} deg: the foot is not flat in the model, and dipfit's angles assume it is")
    mapping = {"ankle": ankle_cols, "knee": knee_cols, "hip": hip_cols}
    if lumbar is not None:
        mapping["lumbar"] = ("lumbar_extension",)
    else:
        notes.append("no lumbar_extension column: the trunk is taken as rigid with the pelvis")
    if target is not None:
        if target not in table.columns:
            raise DataError(f"{path}: target column {target!r} is not in the file")
        data["target_m"] = table[target].to_numpy()
        mapping["target"] = (target,)
        notes.append(f"target_m from column {target!r}, taken as metres forward of the ankle")
    time = data.time_s.to_numpy()
    step = np.diff(time)
    if np.any(step <= 0):
        raise DataError(f"{path}: time does not increase at row {int(np.flatnonzero(step <= 0)[0]) + 2}; sort the rows")
    values = data.drop(columns="time_s").to_numpy()
    if not np.all(np.isfinite(values)):
        raise DataError(f"{path}: NaN in the angles used; fill or cut those rows")
    return LabRecording(data=data, rate_hz=float(1 / np.median(step)), axes=None, markers=mapping, filled={},
                        cop=None, notes=notes, source=str(path))
