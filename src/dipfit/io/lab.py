"""Laboratory files to a dipfit trial: what ``dipfit import`` does.

[`import_trial`][dipfit.io.lab.import_trial] reads a C3D file ([`read_c3d`][dipfit.io.c3d.read_c3d]),
an OpenSim ``.trc`` ([`read_trc`][dipfit.io.opensim.read_trc]) or ``.mot`` / ``.sto``
([`read_mot`][dipfit.io.opensim.read_mot]),
adds the target and the subject, and writes a trial in dipfit's format (docs/data.md, "Trial
files": the CSV with ``time_s``, ``target_m``, ``ankle_rad``, ``hip_rad`` and, where measured,
``head_m`` and ``cop_m``; the JSON sidecar with the subject, the rate and a ``source`` that says
how every column was obtained), ready for ``dipfit analyze`` and ``dipfit fit``.

Nothing is written unless everything succeeded: the trial is written under a temporary name
beside the target, read back with [`read_trial`][dipfit.io.trial.read_trial] (every check a trial must pass),
and only then renamed. A CoP with frames where it is undefined (the subject off the plates) is
left out of the trial, with a note naming the frames to choose to keep it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit.anthropometrics import Body
from dipfit.errors import DataError
from dipfit.io._atomic import commit, temporary_beside
from dipfit.io.c3d import LabRecording, read_c3d
from dipfit.io.files import read_subject
from dipfit.io.opensim import read_mot, read_trc
from dipfit.io.tables import SUFFIXES as TABLE_SUFFIXES
from dipfit.io.tables import TableMap, read_table
from dipfit.io.trial import read_trial, write_trial

__all__ = ["SUFFIXES", "ImportResult", "import_trial", "read_lab_file"]

#: File types ``dipfit import`` reads: C3D, OpenSim, and a lab's own tables
#: ([`read_table`][dipfit.io.tables.read_table]).
SUFFIXES = (".c3d", ".trc", ".mot", ".sto", *TABLE_SUFFIXES)


@dataclass(frozen=True)
class ImportResult:
    """What [`import_trial`][dipfit.io.lab.import_trial] wrote.

    Attributes
    ----------
    path : Path
        The trial CSV (its sidecar has the same stem, ``.json``).
    recording : LabRecording
        What was read from the laboratory file.
    columns : tuple of str
        The trial's columns.
    notes : tuple of str
        What was assumed, filled or left out (also in the sidecar's ``source``).
    """

    path: Path
    recording: LabRecording
    columns: tuple[str, ...]
    notes: tuple[str, ...]


def _subject(subject, where: str) -> tuple[dict, Body | None]:
    """The sidecar's subject entry, and the explicit body if one is given, from a dict or a JSON
    file in any form [`read_subject`][dipfit.io.files.read_subject] reads (the checks a trial's
    sidecar gets: an impossible body is refused here)."""
    if isinstance(subject, str | Path):
        read = read_subject(subject)
    elif isinstance(subject, Mapping):
        read = read_subject(subject, name=where)
        read.entry.setdefault("id", Path(where).stem)
    else:
        raise DataError(f"{where}: the subject is needed (mass_kg, height_m, foot_length_m): pass --subject FILE.json")
    return dict(read.entry), (read.body if read.explicit else None)


def read_lab_file(path: str | Path, *, markers: Mapping | None = None, target: str | None = None,
                  forward: str | None = None, vertical: str | None = None, frames: tuple[int, int] | None = None,
                  body_mass: float | None = None, side: str = "both", knee_flexion_sign: int = 1,
                  units: str | None = None, table: TableMap | None = None) -> LabRecording:
    """Read a ``.c3d``, ``.trc``, ``.mot``, ``.sto`` file or a lab table (``.csv``, ``.tsv``,
    ``.txt``, ``.xlsx``) by its suffix (options as the readers').

    Parameters
    ----------
    path : str or Path
        The laboratory file; its suffix (any case) chooses the reader.
    markers, target, forward, vertical, frames
        As [`read_c3d`][dipfit.io.c3d.read_c3d] and [`read_trc`][dipfit.io.opensim.read_trc];
        ``target`` and ``frames`` also as [`read_mot`][dipfit.io.opensim.read_mot]. Markers and
        axes apply to marker files only.
    body_mass : float, optional
        The subject's mass [kg], for a C3D file's force-plate load rules; ignored otherwise.
    side, knee_flexion_sign
        As [`read_mot`][dipfit.io.opensim.read_mot]; ignored for marker files.
    units : str, optional
        A C3D file's length unit where POINT:UNITS is missing or wrong; C3D files only.
    table : TableMap, optional
        A lab table's columns, units and conventions ([`TableMap`][dipfit.io.tables.TableMap]);
        needed for a table, refused for the other files.

    Returns
    -------
    LabRecording
        What the reader returned.

    Raises
    ------
    DataError
        If the suffix is not one of ``SUFFIXES``, an option is given that does not apply to
        the file type, or the reader refuses the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in TABLE_SUFFIXES:
        extra = [name for name, value in (("markers", markers), ("forward", forward), ("vertical", vertical),
                                          ("target", target)) if value is not None]
        if side != "both" or knee_flexion_sign != 1:
            extra.append("side" if side != "both" else "knee-flexion-sign")
        if extra:
            raise DataError(f"{path}: --{', --'.join(extra)} apply to C3D and OpenSim files; a table names its "
                            "columns with --columns (target=NAME among them)")
        if table is None:
            raise DataError(f"{path}: name the table's columns: --columns time=NAME,ankle=NAME,hip=NAME,target=NAME "
                            "with --units (e.g. ankle=deg,hip=deg,target=mm), or --map MAP.json")
        return read_table(path, table, frames=frames)
    if table is not None:
        raise DataError(f"{path}: --columns, --map, --sheet, --rate, --ankle-from and --signs apply to tables "
                        f"({', '.join(TABLE_SUFFIXES)}), not to a {suffix or 'suffix-less'} file")
    if suffix == ".c3d":
        return read_c3d(path, markers=markers, forward=forward, vertical=vertical, frames=frames, target=target,
                        body_mass=body_mass, units=units)
    if suffix == ".trc":
        if units is not None:
            raise DataError(f"{path}: units apply to C3D files; a .trc states its Units in its header")
        return read_trc(path, markers=markers, forward=forward, vertical=vertical, frames=frames, target=target)
    if suffix in (".mot", ".sto"):
        extra = [name for name, value in (("markers", markers), ("forward", forward), ("vertical", vertical),
                                          ("units", units)) if value is not None]
        if extra:
            raise DataError(f"{path}: {', '.join(extra)} apply to marker files (.c3d, .trc), not to joint angles")
        return read_mot(path, frames=frames, target=target, side=side, knee_flexion_sign=knee_flexion_sign)
    raise DataError(f"{path}: cannot import a {suffix or 'suffix-less'} file; dipfit imports {', '.join(SUFFIXES)} "
                    "(a spreadsheet saves its sheet as .xlsx or .csv)")


def _spans(mask: np.ndarray, first: int) -> str:
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    spans = [f"{first + a}-{first + b - 1}" for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1),
                                                             strict=True)]
    return ", ".join(spans[:4]) + (" ..." if len(spans) > 4 else "")


def _check_replaceable(out: Path) -> None:
    """Refuse to replace ``out`` or its sidecar unless each is absent or part of a dipfit trial
    (a CSV whose header starts with ``time_s``, a JSON object with ``sampling_rate_hz`` and
    ``subject``): an import re-run into its trial replaces it, a user's own file is never lost
    (measured before: ``--out mine.csv`` replaced a user's mine.csv and mine.json)."""
    import json

    from dipfit._files import read_bytes, require_file

    sidecar = out.with_suffix(".json")
    for path, kind in ((out, "CSV"), (sidecar, "JSON")):
        if not os.path.lexists(path):
            continue
        try:
            if kind == "CSV":  # its header line is enough, whatever the trial's length
                with open(require_file(path, what="trial CSV"), "rb") as handle:
                    data = handle.read(65536)
            else:
                data = read_bytes(path, what="trial JSON", limit=1_000_000)
        except DataError as exc:
            raise DataError(f"{exc}; dipfit import replaces only a trial (a previous import's): choose another "
                            "--out") from None
        except OSError as exc:
            raise DataError(f"{path}: cannot read ({exc.strerror}); choose another --out") from None
        if kind == "CSV":
            first = data.lstrip(b"\xef\xbb\xbf").split(b"\n", 1)[0].strip()
            ours = first.split(b",")[0].strip() == b"time_s"
        else:
            try:
                meta = json.loads(data)
            except ValueError:
                meta = None
            ours = isinstance(meta, dict) and {"sampling_rate_hz", "subject"} <= meta.keys()
        if not ours:
            raise DataError(f"{path}: exists and is not part of a dipfit trial; dipfit import replaces only a trial "
                            "(a previous import's): choose another --out, or move the file away")


def import_trial(source: str | Path, out: str | Path, *, subject, target: str | None = None,
                 markers: Mapping | None = None, forward: str | None = None, vertical: str | None = None,
                 frames: tuple[int, int] | None = None, side: str = "both",
                 knee_flexion_sign: int = 1, units: str | None = None,
                 table: TableMap | None = None) -> ImportResult:
    """Import a laboratory file as a dipfit trial (CSV + JSON sidecar), all or nothing.

    Parameters
    ----------
    source : str or Path
        A ``.c3d``, ``.trc``, ``.mot`` or ``.sto`` file, or a lab table (``.csv``, ``.tsv``,
        ``.txt``, ``.xlsx``) with ``table``.
    out : str or Path
        The trial CSV to write (``.csv``); its sidecar gets the same stem.
    subject : dict or str or Path
        ``{"id", "mass_kg", "height_m", "foot_length_m"}``, or a JSON file holding that or a
        trial sidecar (``{"subject": ..., "body": ...}``).
    target : str
        A marker, an analog channel (C3D) or a column (``.mot``) giving ``target_m``.
    markers, forward, vertical, frames
        As [`read_c3d`][dipfit.io.c3d.read_c3d] (markers and axes for marker files only).
    side, knee_flexion_sign
        As [`read_mot`][dipfit.io.opensim.read_mot] (joint-angle files only).
    units : str, optional
        A C3D file's length unit where POINT:UNITS is missing or wrong.
    table : TableMap, optional
        A lab table's columns, units and conventions (the target among its columns).

    Returns
    -------
    ImportResult
        The trial written, the recording read, the trial's columns and the notes.

    Raises
    ------
    DataError
        If ``out`` is not a ``.csv``, the subject or the target is missing or refused, the
        laboratory file is refused, the trial read back fails a trial's checks, or the trial
        cannot be written.
    """
    source, out = Path(source), Path(out)
    if out.suffix.lower() != ".csv":
        raise DataError(f"{out}: a trial is a .csv file (with a .json sidecar); give --out NAME.csv")
    entry, body = _subject(subject, str(source))
    if target is None and source.suffix.lower() not in TABLE_SUFFIXES:
        raise DataError(f"{source}: a trial needs its target (target_m): name the marker, analog channel or column "
                        "that holds it (dipfit import --target NAME)")
    mass = entry.get("mass_kg")
    recording = read_lab_file(source, markers=markers, target=target, forward=forward, vertical=vertical,
                              frames=frames, body_mass=mass, side=side, knee_flexion_sign=knee_flexion_sign,
                              units=units, table=table)
    data = recording.data
    notes = list(recording.notes)
    if "cop_m" in data and data.cop_m.isna().any():
        missing = data.cop_m.isna().to_numpy()
        if table is not None:  # a table's --frames are its rows, from 0
            first = frames[0] if frames else 0
        else:
            first = int(round(data.time_s.iloc[0] * recording.rate_hz))
        edges = np.diff(np.concatenate([[0], (~missing).astype(int), [0]]))
        runs = list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))
        start, end = max(runs, key=lambda run: run[1] - run[0]) if runs else (0, 0)
        keep = (f"; to keep it choose frames with a CoP, the longest stretch being --frames {first + start}:"
                f"{first + end}" if runs else "")
        notes.append(f"cop_m left out: no CoP in {int(missing.sum())} frames ({_spans(missing, first)}){keep}")
        data = data.drop(columns="cop_m")
    columns = [c for c in ("time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz", "head_m", "cop_m")
               if c in data]
    trial = pd.DataFrame({c: data[c].to_numpy() for c in columns})
    how = [f"{source.name} read by dipfit import"]
    if recording.axes is not None:
        how.append(f"forward {recording.axes.forward}, vertical {recording.axes.vertical} ({recording.axes.how})")
    if table is not None:
        how.append(table.describe())
    else:
        how.append("markers " if recording.axes is not None else "columns ")
        how[-1] += ", ".join(f"{role}={'+'.join(labels)}" for role, labels in recording.markers.items())
    if recording.cop is not None and "cop_m" in trial:
        how.append(f"cop_m from force plates {', '.join(map(str, recording.cop.plates_used))} (net CoP, SI)")
    description = "; ".join(how + notes)

    _check_replaceable(out)
    staging = temporary_beside(out, suffix=".importing.csv")  # a trial of its own: CSV and sidecar
    made = [p for p in (out.parent, *out.parent.parents) if not p.exists()]  # folders this import creates
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_trial(staging, trial, subject=entry, sampling_rate=recording.rate_hz, source=description, body=body)
        try:
            read_trial(staging)
        except DataError as exc:
            message = str(exc).replace(str(staging.with_suffix(".json")), str(out.with_suffix(".json")))
            message = message.replace(str(staging), str(out))
            if table is not None:  # the options that convert a table are what mends most of these
                from dipfit.io.tables import ROLES

                named = [role for role, column in ROLES.items() if column in message and role in table.columns]
                message += f"; check --units{' for ' + ', '.join(named) if named else ''}, --ankle-from and --signs"
            raise DataError(f"{source}: the imported trial would not be usable: {message}") from None
        commit([(staging.with_suffix(".json"), out.with_suffix(".json")), (staging, out)])
    except OSError as exc:
        raise DataError(f"{out}: cannot write the trial ({exc.strerror}); choose another --out") from None
    finally:
        for leftover in (staging, staging.with_suffix(".json")):
            leftover.unlink(missing_ok=True)
        if not out.exists():  # refused: the folders made for it go too (an empty one was left)
            for folder in made:
                with contextlib.suppress(OSError):
                    folder.rmdir()  # only if empty
    return ImportResult(out, recording, tuple(columns), tuple(notes))
