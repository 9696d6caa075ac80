"""A laboratory's own table (CSV, TSV, text or Excel) read as joint angles: ``dipfit import`` of a
``.csv``, ``.tsv``, ``.txt`` or ``.xlsx`` file.

A lab's export names its columns its own way (``Ankle (deg)``), in its own units (degrees,
millimetres, milliseconds) and conventions (the ankle joint angle between shank and foot, 90 deg
at upright; angles positive backward). A [`TableMap`][dipfit.io.tables.TableMap] says which
column is which, in what unit and convention; [`read_table`][dipfit.io.tables.read_table] reads
the file with pandas (the separator and a decimal comma detected for text files, a sheet of a
workbook with ``pandas.read_excel``) and gives the columns in dipfit's SI conventions
(docs/model.md) as a [`LabRecording`][dipfit.io.c3d.LabRecording], which
[`import_trial`][dipfit.io.lab.import_trial] writes as a trial after every check a trial gets.

Conventions (docs/data.md, "Lab tables"):

- ``ankle_from="vertical"`` (default): the ankle column is theta_ankle itself, the legs' angle
  from the vertical, positive when the body leans forward (the hip moves forward);
- ``ankle_from="shank"``: the ankle column is the ankle joint angle between the shank and the
  top of the foot, 90 deg standing upright and smaller as the shank tilts forward over a flat
  foot; theta_ankle = 90 deg - angle (the knee taken as straight, the foot flat);
- ``signs``: each column multiplied by +1 or -1 after the unit and the convention, for a lab whose
  angles or positions count the other way (hip extension positive, x backward).
"""

from __future__ import annotations

import difflib
import io
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._files import decode_text, did_you_mean, read_bytes
from dipfit.checks import DEGREES_SUSPECT
from dipfit.errors import DataError
from dipfit.io.c3d import LabRecording

__all__ = ["ANKLE_CONVENTIONS", "ROLES", "SUFFIXES", "UNITS", "TableMap", "read_table"]

#: Table files ``dipfit import`` reads.
SUFFIXES = (".csv", ".tsv", ".txt", ".xlsx")

#: Column roles -> the trial column each becomes.
ROLES = {"time": "time_s", "target": "target_m", "ankle": "ankle_rad", "hip": "hip_rad", "head": "head_m",
         "cop": "cop_m", "frequency": "frequency_hz"}
#: Roles a trial must have (time may be replaced by a sampling rate).
REQUIRED_ROLES = ("time", "target", "ankle", "hip")

_ANGLE = {"rad": 1.0, "deg": math.pi / 180}
_LENGTH = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Units each role may be given in -> the factor to SI.
UNITS = {"time": {"s": 1.0, "ms": 0.001, "min": 60.0}, "target": _LENGTH, "ankle": _ANGLE, "hip": _ANGLE,
         "head": _LENGTH, "cop": _LENGTH, "frequency": {"hz": 1.0}}
#: Other spellings of the units.
_SPELLINGS = {"degree": "deg", "degrees": "deg", "°": "deg", "radian": "rad", "radians": "rad", "sec": "s",
              "second": "s", "seconds": "s", "msec": "ms", "millisecond": "ms", "milliseconds": "ms",
              "metre": "m", "meter": "m", "metres": "m", "meters": "m", "millimetre": "mm", "millimeter": "mm",
              "centimetre": "cm", "centimeter": "cm"}

#: What the ankle column measures: the legs' angle from the vertical, or the shank-to-foot angle.
ANKLE_CONVENTIONS = ("vertical", "shank")

#: Roles whose sign may be flipped.
SIGNED_ROLES = ("target", "ankle", "hip", "head", "cop")

#: Largest table [bytes]: a trial's samples (dipfit.io.trial.MAX_TRIAL_BYTES).
MAX_TABLE_BYTES = 500_000_000

#: A number written with a decimal comma ("0,25", "-1,5e-3").
_DECIMAL_COMMA = re.compile(r"^\s*[-+]?\d*,\d+([eE][-+]?\d+)?\s*$")
#: Separators tried on the header line; None: runs of blanks.
_SEPARATORS = (",", ";", "\t", "|", None)


def _unit(role: str, unit: str, where: str) -> float:
    name = str(unit).strip().lower()
    name = _SPELLINGS.get(name, name)
    known = UNITS[role]
    if name not in known:
        raise DataError(f"{where}: unknown unit {unit!r} for {role}{did_you_mean(name, known)}; give --units "
                        f"{role}=UNIT, the units for {role} being {', '.join(known)}")
    return known[name]


@dataclass(frozen=True)
class TableMap:
    """Which of a lab table's columns is which, and in what unit and convention.

    Attributes
    ----------
    columns : dict of str to str
        Role (``time``, ``target``, ``ankle``, ``hip``, and optionally ``head``, ``cop``,
        ``frequency``) -> the column's name in the file, as its header spells it.
    units : dict of str to str
        Role -> unit (``time``: s, ms, min; ``ankle``, ``hip``: rad, deg; ``target``, ``head``,
        ``cop``: m, cm, mm; ``frequency``: Hz). A role left out is in SI (s, rad, m).
    ankle_from : str
        ``"vertical"`` (default): the ankle column is the legs' angle from the vertical, forward
        positive; ``"shank"``: the ankle joint angle between shank and foot, 90 deg at upright
        (theta_ankle = 90 deg - angle).
    signs : dict of str to int
        Role -> +1 or -1, applied after the unit and the convention (default +1).
    sheet : str or int, optional
        The Excel sheet, by name or number from 0 (default: the first).
    rate : float, optional
        The sampling rate [Hz]: for a table without a time column, or to state it (default: from
        the time column).
    source : str
        What to name in messages: the table (the command line's options), or the map file.

    Raises
    ------
    DataError
        On an unknown role, unit, convention or sign, a required role missing, or a column
        given to two roles.
    """

    columns: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    ankle_from: str = "vertical"
    signs: dict = field(default_factory=dict)
    sheet: str | int | None = None
    rate: float | None = None
    source: str = "table map"

    def __post_init__(self) -> None:
        where = self.source
        for what, given in (("--columns", self.columns), ("--units", self.units), ("--signs", self.signs)):
            if not isinstance(given, Mapping):
                raise DataError(f"{where}: {what[2:]} must be an object of role: value")
            unknown = [role for role in given if role not in ROLES]
            if unknown:
                raise DataError(f"{where}: unknown role {unknown[0]!r} in {what}{did_you_mean(unknown[0], ROLES)}; "
                                f"the roles are {', '.join(ROLES)}")
        missing = [r for r in REQUIRED_ROLES if r not in self.columns and not (r == "time" and self.rate is not None)]
        if missing:
            raise DataError(f"{where}: no column named for {', '.join(missing)}; give --columns "
                            "time=NAME,ankle=NAME,hip=NAME,target=NAME (or --rate HZ for a table without times)")
        for role, name in self.columns.items():
            if not isinstance(name, str) or not name.strip():
                raise DataError(f"{where}: the column for {role} is {name!r}; give its name as the file's header "
                                "spells it")
        names = [n.strip() for n in self.columns.values()]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            roles = [r for r, n in self.columns.items() if n.strip() == twice[0]]
            raise DataError(f"{where}: column {twice[0]!r} is given for {' and '.join(roles)}; give each role its "
                            "own column")
        for role, unit in self.units.items():
            if role not in self.columns:
                raise DataError(f"{where}: a unit is given for {role} but no column; name it in --columns or "
                                "drop its unit")
            _unit(role, unit, where)
        if self.ankle_from not in ANKLE_CONVENTIONS:
            raise DataError(f"{where}: ankle_from = {self.ankle_from!r}; choose vertical (the legs' angle from the "
                            "vertical) or shank (the shank-foot joint angle, 90 deg upright)")
        for role, sign in self.signs.items():
            if role not in SIGNED_ROLES or isinstance(sign, bool) or sign not in (1, -1):
                fix = (f"{role}'s sign is not a choice: the roles with one are {', '.join(SIGNED_ROLES)}"
                       if role not in SIGNED_ROLES else "give 1 or -1")
                raise DataError(f"{where}: sign {sign!r} for {role}; {fix}")
        if self.rate is not None and not (isinstance(self.rate, int | float) and self.rate > 0
                                          and math.isfinite(self.rate)):
            raise DataError(f"{where}: rate {self.rate!r}: give the sampling rate as a positive number in Hz")

    def factor(self, role: str) -> float:
        """The factor taking ``role``'s column to SI.

        Parameters
        ----------
        role : str
            One of ``ROLES``.

        Returns
        -------
        float
            1 for a role given in SI.
        """
        return _unit(role, self.units[role], self.source) if role in self.units else 1.0

    def describe(self) -> str:
        """The map in one line, for the trial's ``source``.

        Returns
        -------
        str
            Columns, units, the ankle convention and the signs.
        """
        parts = ["columns " + ", ".join(f"{role}={name}" for role, name in self.columns.items())]
        if self.units:
            parts.append("units " + ", ".join(f"{role}={unit}" for role, unit in self.units.items()))
        if self.ankle_from == "shank":
            parts.append("ankle_rad = 90 deg - the shank-foot angle")
        flipped = [role for role, sign in self.signs.items() if sign == -1]
        if flipped:
            parts.append("sign flipped: " + ", ".join(flipped))
        if self.sheet is not None:
            parts.append(f"sheet {self.sheet}")
        return "; ".join(parts)

    @classmethod
    def from_json(cls, path: str | Path, **overrides) -> TableMap:
        """A map a lab reuses: ``{"columns": {...}, "units": {...}}``, optionally ``"ankle_from"``,
        ``"signs"``, ``"sheet"``, ``"rate"``.

        Parameters
        ----------
        path : str or Path
            The JSON file.
        **overrides
            Entries that replace or extend the file's (``columns`` and ``units`` and ``signs``
            merged role by role, the others replaced), as the command line's options do.

        Returns
        -------
        TableMap
            The map.

        Raises
        ------
        DataError
            If the file cannot be read as JSON, has an unknown key, or the map is refused.
        """
        from dipfit.io.files import read_json

        data = read_json(path)
        allowed = ("columns", "units", "ankle_from", "signs", "sheet", "rate")
        unknown = [k for k in data if k not in allowed]
        if unknown:
            raise DataError(f"{path}: unknown key {unknown[0]!r}{did_you_mean(unknown[0], allowed)}; a map holds "
                            f"{', '.join(allowed)}")
        for key in ("columns", "units", "signs"):
            if key in data and not isinstance(data[key], dict):
                raise DataError(f"{path}: {key} must be an object of role: value, e.g. "
                                '{"ankle": "Ankle (deg)"}')
            data[key] = {**data.get(key, {}), **overrides.pop(key, {})}
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**data, source=str(path))


def _text_table(path: Path, raw: bytes, wanted: list[str]) -> pd.DataFrame:
    """A text table: the separator that finds the most wanted names in the header (else the most
    fields), a decimal comma if the values use one and the separator is not a comma."""
    text = decode_text(raw, path)
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise DataError(f"{path}: the file is empty; give the table with its header line")

    def split(line: str, sep: str | None) -> list[str]:
        cells = line.split() if sep is None else line.split(sep)
        return [c.strip().strip('"').strip() for c in cells]

    scores = [(sum(n in wanted for n in split(lines[0], sep)), len(split(lines[0], sep))) for sep in _SEPARATORS]
    if path.suffix.lower() == ".tsv" and scores[2][0] == max(s[0] for s in scores):
        sep = "\t"
    else:
        best = max(range(len(_SEPARATORS)), key=lambda k: (scores[k][0], scores[k][1] if k < 4 else 0))
        sep = _SEPARATORS[best]
    sample = [split(line, sep) for line in lines[1:51]]
    decimal = "."
    if sep != "," and any(_DECIMAL_COMMA.match(cell) for cells in sample for cell in cells):
        decimal = ","
    try:
        data = pd.read_csv(io.StringIO(text), sep=r"\s+" if sep is None else sep, decimal=decimal,
                           skipinitialspace=True, skip_blank_lines=True, keep_default_na=False, na_values=[""],
                           engine="python" if sep is None else "c")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        raise DataError(f"{path}: not a readable table ({str(exc).splitlines()[0]}); columns separated by "
                        f"{'blanks' if sep is None else repr(sep)}: check the file") from None
    return data


def _excel_table(path: Path, raw: bytes, sheet) -> pd.DataFrame:
    try:
        import openpyxl  # noqa: F401  (pandas' reader of .xlsx)
    except ImportError:
        raise DataError(f"{path}: reading .xlsx needs openpyxl; pip install 'dipfit[excel]', or save the sheet as "
                        "CSV") from None
    try:
        book = pd.ExcelFile(io.BytesIO(raw), engine="openpyxl")
    except Exception as exc:  # openpyxl raises zipfile, KeyError and its own errors for a non-workbook
        raise DataError(f"{path}: not an Excel workbook ({type(exc).__name__}); give an .xlsx saved by a "
                        "spreadsheet, or the sheet as CSV") from None
    names = list(book.sheet_names)
    if sheet is None:
        sheet = 0
    elif isinstance(sheet, str) and sheet not in names:
        if sheet.isdigit():
            sheet = int(sheet)
        else:
            raise DataError(f"{path}: no sheet {sheet!r}{did_you_mean(sheet, names)}; the sheets are "
                            f"{', '.join(map(repr, names))}: give --sheet NAME")
    if isinstance(sheet, int) and not 0 <= sheet < len(names):
        raise DataError(f"{path}: sheet {sheet} does not exist (the workbook has {len(names)}, numbered from 0: "
                        f"{', '.join(map(repr, names))}); give --sheet NAME")
    try:
        return pd.read_excel(book, sheet_name=sheet)
    except Exception as exc:  # a sheet openpyxl cannot read
        raise DataError(f"{path}: sheet {sheet!r} cannot be read ({type(exc).__name__}: {exc}); save it as CSV") \
            from None


def _closest(name: str, columns: list[str]) -> str:
    """" (did you mean 'x'?)", matching without regard to case, spaces and brackets too."""
    hint = did_you_mean(name, columns)
    if hint:
        return hint

    def key(s):
        return re.sub(r"[\s_()\[\]]+", "", s.lower())

    keys = {key(c): c for c in columns}
    close = difflib.get_close_matches(key(name), list(keys), n=1, cutoff=0.6)
    return f" (did you mean {keys[close[0]]!r}?)" if close else ""


def _check_angles(path: Path, mapping: TableMap, role: str, values: np.ndarray) -> None:
    """Refuse angle columns whose values contradict their unit or convention, naming the option
    that mends them."""
    unit = "rad" if mapping.factor(role) == 1.0 else "deg"
    centre, peak = float(np.median(values)), float(np.max(np.abs(values)))
    column = mapping.columns[role]
    shank = role == "ankle" and mapping.ankle_from == "shank"
    upright = 90.0 if unit == "deg" else math.pi / 2
    if role == "ankle" and not shank and abs(centre - 90.0) < 30 and unit == "deg":
        raise DataError(f"{path}: {column!r} has a median of {centre:.3g} deg: that is the ankle joint angle "
                        "between shank and foot (90 deg upright), not the legs' angle from the vertical; give "
                        "--ankle-from shank")
    if unit == "rad" and (abs(centre) > 30 or (not shank and peak > DEGREES_SUSPECT)):
        shank_hint = (" and --ankle-from shank (the shank-foot angle, 90 deg upright)"
                      if role == "ankle" and not shank and abs(centre - 90.0) < 30 else "")
        raise DataError(f"{path}: {column!r} has values up to {peak:.4g} (median {centre:.4g}) read as rad: these "
                        f"look like degrees; give --units {role}=deg{shank_hint}")
    # Radians about pi/2 sway by tenths at most; degrees of lean from the vertical near 1.6 sway by degrees.
    if shank and unit == "deg" and abs(centre - math.pi / 2) < 0.3 and float(np.ptp(values)) < 0.35:
        raise DataError(f"{path}: {column!r} has a median of {centre:.3g} read as degrees, the shank-foot angle "
                        f"being about 90 deg standing: these look like radians; give --units {role}=rad")
    if shank and abs(centre) < 0.3 * upright:
        raise DataError(f"{path}: {column!r} has a median of {centre:.3g} {unit} but --ankle-from shank expects the "
                        f"shank-foot angle, about {upright:.3g} {unit} standing: this looks like the angle from the "
                        "vertical; give --ankle-from vertical")
    if shank and unit == "rad" and abs(centre - upright) > 1.0:
        raise DataError(f"{path}: {column!r} has a median of {centre:.4g} read as rad, the shank-foot angle being "
                        f"about {upright:.3g} rad standing: these look like degrees; give --units {role}=deg")
    sway = values - (upright if shank else 0.0)
    if unit == "deg" and 0 < float(np.max(np.abs(sway))) < 0.25 and float(np.ptp(values)) > 0:
        raise DataError(f"{path}: {column!r} stays within {np.max(np.abs(sway)):.3g} deg of "
                        f"{'upright' if shank else 'zero'} read as degrees: these look like radians; give "
                        f"--units {role}=rad")


def read_table(path: str | Path, mapping: TableMap, *, frames: tuple[int, int] | None = None) -> LabRecording:
    """Read a lab table as a recording in dipfit's SI conventions.

    Parameters
    ----------
    path : str or Path
        A ``.csv``, ``.tsv`` or ``.txt`` (separator and decimal comma detected) or ``.xlsx`` file,
        one header line then one row a sample.
    mapping : TableMap
        Which column is which, the units and conventions.
    frames : tuple of int, optional
        ``(first, last)``: the rows to keep, from 0, ``last`` excluded (default all).

    Returns
    -------
    LabRecording
        ``data`` with the trial columns of the roles given (SI), ``rate_hz`` from the time
        column (or ``mapping.rate``), ``markers`` the column of each role, ``notes`` what was
        left out or assumed.

    Raises
    ------
    DataError
        One line naming the file, the problem and the fix: a file that cannot be read, a column
        that is not in it (its columns listed, the closest suggested), a value that is not a
        number or is missing, angles that look like another unit or convention, times that do
        not increase.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise DataError(f"{path}: a lab table is {', '.join(SUFFIXES)}; convert the file or rename it")
    what = "Excel workbook" if suffix == ".xlsx" else "lab table"
    raw = read_bytes(path, what=what, limit=MAX_TABLE_BYTES)
    if suffix == ".xlsx":
        table = _excel_table(path, raw, mapping.sheet)
    else:
        if mapping.sheet is not None:
            raise DataError(f"{path}: --sheet applies to .xlsx workbooks; a {suffix} file has one table")
        table = _text_table(path, raw, [n.strip() for n in mapping.columns.values()])
    table.columns = [str(c).strip() for c in table.columns]
    notes = []
    # Trailing separators and empty spreadsheet columns: pandas names them "Unnamed: 7".
    empty = [c for c in table.columns if c.startswith("Unnamed:") and table[c].isna().all()]
    table = table.drop(columns=empty).dropna(how="all").reset_index(drop=True)
    columns = list(table.columns)
    for role, name in mapping.columns.items():
        if name.strip() in columns and f"{name.strip()}.1" in columns:
            raise DataError(f"{path}: the column {name.strip()!r} (for {role}) appears more than once (pandas read "
                            f"the second as '{name.strip()}.1'); rename one in the file")
        if name.strip() not in columns:
            listed = ", ".join(repr(c) for c in columns[:20]) + (" ..." if len(columns) > 20 else "")
            raise DataError(f"{path}: no column {name.strip()!r} (for {role}){_closest(name.strip(), columns)}; the "
                            f"file's columns are {listed}: fix --columns {role}=NAME")
    if frames is not None:
        first, last = frames
        if not 0 <= first < last <= len(table):
            raise DataError(f"{path}: --frames {first}:{last} is outside the table's {len(table)} rows; give "
                            f"FIRST:LAST with 0 <= FIRST < LAST <= {len(table)}")
        table = table.iloc[first:last].reset_index(drop=True)
    if len(table) < 2:
        raise DataError(f"{path}: {len(table)} rows of data; a trial needs its samples, one row each")
    data = {}
    for role, name in mapping.columns.items():
        column = table[name.strip()]
        values = pd.to_numeric(column, errors="coerce").to_numpy(dtype=float)
        # Empty cells are allowed where a trial allows them (a CoP off the plates, between steps).
        may_be_empty = role in ("cop", "frequency")
        bad = np.flatnonzero(~np.isfinite(values) & ~(column.isna().to_numpy() & may_be_empty))
        if bad.size:
            row = int(bad[0])
            cell = column.iloc[row]
            shown = "empty" if pd.isna(cell) else f"{cell!r}"
            line = "" if suffix == ".xlsx" else f" (line {row + 2 + (frames[0] if frames else 0)})"
            raise DataError(f"{path}: {name.strip()!r} (for {role}) is {shown} in row {row + 1}{line}"
                            f"{f', and {bad.size - 1} more rows' if bad.size > 1 else ''}; give a number in every "
                            "row, or cut the rows with --frames")
        if role in ("ankle", "hip"):
            _check_angles(path, mapping, role, values[np.isfinite(values)])
        factor = mapping.factor(role)
        # ms and mm divided by 1000 rather than multiplied by 0.001: 166670 ms is 166.67 s exactly
        # as printed, not 166.67000000000002.
        divisor = 1 / factor
        values = values / round(divisor) if abs(divisor - round(divisor)) < 1e-9 else values * factor
        if role == "ankle" and mapping.ankle_from == "shank":
            values = math.pi / 2 - values
        data[ROLES[role]] = values * mapping.signs.get(role, 1)
    if "time_s" in data:
        step = np.diff(data["time_s"])
        typical = float(np.median(step))
        if not typical > 0:
            raise DataError(f"{path}: {mapping.columns['time']!r} does not increase (median step {typical:g}); give "
                            "the time column, or --rate HZ without one")
        rate = 1.0 / typical
        if mapping.rate is not None:
            if abs(rate - mapping.rate) > 0.01 * mapping.rate:
                raise DataError(f"{path}: the time column gives {rate:.6g} Hz but --rate is {mapping.rate:g}; "
                                f"check --units time=... or drop --rate")
            rate = float(mapping.rate)
        else:
            rate = float(np.round(rate, 6))
    else:
        rate = float(mapping.rate)
        data["time_s"] = np.arange(len(table)) / rate
        notes.append(f"time_s from --rate {rate:g} Hz")
    if empty:
        notes.append(f"{len(empty)} empty column{'s' if len(empty) > 1 else ''} left out (a trailing separator "
                     "or blank spreadsheet columns)")
    frame = pd.DataFrame(data)
    return LabRecording(frame, rate, None, {role: (name.strip(),) for role, name in mapping.columns.items()}, {},
                        None, notes, str(path))
