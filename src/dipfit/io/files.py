"""Subject and gains JSON files, and CSV tables: read as data only (no pickle, no eval)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipfit._files import did_you_mean, read_text
from dipfit.anthropometrics import Body
from dipfit.controller import GAIN_NAMES, Gains
from dipfit.errors import BodyError, DataError

__all__ = ["Subject", "load_gains", "load_subject", "read_json", "read_subject", "subject_from", "write_table"]


#: Largest JSON file read [bytes]: a subject, gains or sidecar file is a few hundred bytes.
JSON_LIMIT = 10_000_000


def read_json(path: str | Path) -> dict:
    """The JSON object in ``path``.

    Only a regular file is opened (a FIFO or a device would block), a UTF BOM is accepted (a
    CSV with one is, too), and a key given twice is refused rather than silently keeping the
    last value. [`DataError`][dipfit.errors.DataError] names the file, the problem and the fix.

    Parameters
    ----------
    path : str or Path
        The JSON file; at most ``JSON_LIMIT`` bytes (10 MB).

    Returns
    -------
    dict
        The top-level object.

    Raises
    ------
    DataError
        If the file cannot be read, is not a regular file, is too large, is not UTF text or
        valid JSON, gives a key twice, is nested too deeply, or holds something other than an
        object at the top level.
    """
    path = Path(path)
    text = read_text(path, what="JSON file", limit=JSON_LIMIT)
    try:
        data = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}); "
                        "fix the file or regenerate it with `dipfit body --json`") from None
    except _DuplicateKey as exc:
        raise DataError(f"{path}: the key {exc.args[0]!r} is given twice; keep one") from None
    except RecursionError:
        raise DataError(f"{path}: nested too deeply to be a dipfit JSON file; check the file") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object at the top level, found a {type(data).__name__}")
    return data


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs):
    keys = [k for k, _ in pairs]
    for key in keys:
        if keys.count(key) > 1:
            raise _DuplicateKey(key)
    return dict(pairs)


#: Keys of a trial sidecar and of its ``subject`` entry (``table``: the segment table the body is
#: scaled from, ``winter`` when left out).
SIDECAR_KEYS = ("subject", "sampling_rate_hz", "source", "body")
SUBJECT_KEYS = ("id", "mass_kg", "height_m", "foot_length_m", "table")
BODY_KEYS = {"legs": ("mass", "length", "com", "inertia"), "trunk": ("mass", "length", "com", "inertia"),
             "foot": ("mass", "com_x", "ankle_height", "heel", "toe")}

#: Where the subject file's three forms are described, for the messages.
SUBJECT_DOCS = "docs/data.md, 'Subject files'"


def _unknown(path, where: str, data: dict, allowed, *, fix: str = "") -> None:
    """Refuse keys dipfit does not know: a misspelt one (``foot_len_m``) would be ignored and a
    default used in its place, a plausible-looking wrong result."""
    unknown = [k for k in data if k not in allowed]
    if unknown:
        key = unknown[0]
        raise DataError(f"{path}: unknown key {key!r} in {where}{did_you_mean(key, allowed)}; "
                        f"the keys are {', '.join(allowed)}{fix}")


#: Largest relative difference between a sidecar's explicit body mass and its subject.mass_kg:
#: the published segment tables sum to within 0.1 % of the whole body (de Leva 1996 female:
#: 99.99 %); a scale's reading and a model's segments within 5 %.
MASS_AGREEMENT = 0.05


@dataclass(frozen=True)
class Subject:
    """A subject as a ``--subject`` file or a trial sidecar gives it
    ([`read_subject`][dipfit.io.files.read_subject]).

    Attributes
    ----------
    entry : dict
        What a trial sidecar's ``subject`` holds: ``id``, ``mass_kg`` [kg], ``height_m`` [m],
        ``foot_length_m`` [m] and, when given, ``table``. For a file of Body fields alone
        (``dipfit body --json``) they are the body's own (its mass, height and base of support).
    body : Body
        The subject's body, SI units: the explicit fields when given, else scaled from the table.
    explicit : bool
        True when the body's fields were given (a sidecar then keeps them as its ``body``).
    """

    entry: dict
    body: Body
    explicit: bool


def _form(data: dict, path) -> tuple[dict | None, object]:
    """The subject entry (None if absent) and the explicit body (None if absent) of any of the
    three forms: flat, nested as a trial sidecar, or the Body fields of ``dipfit body --json``."""
    fix = f" ({SUBJECT_DOCS})"
    if "subject" in data or any(k in data for k in ("sampling_rate_hz", "source")):  # a trial sidecar
        flat = [k for k in data if k in SUBJECT_KEYS]
        if flat:
            raise DataError(f"{path}: {flat[0]!r} is given beside 'subject'; give the subject's keys either at the "
                            f"top level or inside 'subject', not both{fix}")
        _unknown(path, "the sidecar", data, SIDECAR_KEYS, fix=fix)
        subject = data.get("subject")
        if subject is not None and not isinstance(subject, dict):
            raise DataError(f"{path}: 'subject' must be an object with mass_kg, height_m, foot_length_m")
        return subject, data.get("body")
    if data and all(k in BODY_KEYS for k in data):  # dipfit body --json
        return None, data
    if not any(k in data for k in (*SUBJECT_KEYS, "body")):
        key = next(iter(data), None)
        what = f"unknown key {key!r}{did_you_mean(key, (*SUBJECT_KEYS, *BODY_KEYS, 'subject'))}" if key \
            else "an empty object"
        raise DataError(f"{path}: {what}; a subject file gives id, mass_kg, height_m, foot_length_m (and "
                        f"optionally table or body), or is a trial sidecar, or is `dipfit body --json`'s output{fix}")
    _unknown(path, "the subject", data, (*SUBJECT_KEYS, "body"), fix=fix)
    return {k: v for k, v in data.items() if k != "body"}, data.get("body")


def _subject(data: dict, path) -> Subject:
    entry, explicit = _form(data, path)
    if entry is not None:
        _unknown(path, "subject", entry, SUBJECT_KEYS, fix=f" ({SUBJECT_DOCS})")
        for key in ("mass_kg", "height_m", "foot_length_m"):
            value = entry.get(key)
            if isinstance(value, bool) or (value is not None and not isinstance(value, int | float)):
                raise DataError(f"{path}: subject.{key} = {value!r}: must be a number "
                                f"({'kg' if key == 'mass_kg' else 'm'})")
        for key in ("id", "table"):
            if key in entry and not isinstance(entry[key], str):
                raise DataError(f"{path}: subject.{key} = {entry[key]!r}: must be text"
                                + ("" if key == "id" else ", one of winter, deleva, deleva-female"))
    if explicit is not None:
        if isinstance(explicit, dict):
            where = "body" if entry is not None or "body" in data else None
            _unknown(path, where or "the body", explicit, tuple(BODY_KEYS))
            for part, fields in BODY_KEYS.items():
                if isinstance(explicit.get(part), dict):
                    _unknown(path, f"{where}.{part}" if where else part, explicit[part], fields)
        body = Body.from_dict(explicit, source=f"{path}: body" if "body" in data else str(path))
        stated = (entry or {}).get("mass_kg")
        if isinstance(stated, int | float) and not isinstance(stated, bool) and stated > 0 \
                and abs(body.mass - stated) > MASS_AGREEMENT * stated:
            # Both given, they must describe one person (measured before: a 5000 kg trunk beside
            # subject.mass_kg = 75 was analysed as 9354 N m of ankle torque).
            raise DataError(f"{path}: the body's segments weigh {body.mass:.4g} kg but subject.mass_kg is "
                            f"{stated:g} kg; fix the one that is wrong (they must agree within "
                            f"{100 * MASS_AGREEMENT:g} %)")
        derived = {"mass_kg": round(body.mass, 6), "height_m": round(body.height, 6),
                   "foot_length_m": round(body.foot.length, 6)}
        return Subject({**derived, **(entry or {})}, body, True)
    if entry is None:
        raise DataError(f"{path}: 'subject' is missing; add mass_kg, height_m and foot_length_m")
    missing = [k for k in ("mass_kg", "height_m") if k not in entry]
    if missing:
        raise DataError(f"{path}: subject is missing {missing}; add them (kg, m)")
    body = Body.from_anthropometrics(entry["mass_kg"], entry["height_m"], foot_length=entry.get("foot_length_m"),
                                     table=entry.get("table", "winter"))
    return Subject(dict(entry), body, False)


def read_subject(source, *, name: str | None = None) -> Subject:
    """The subject of a ``--subject`` file, in any of its three forms (docs/data.md, "Subject files").

    The one reader of subject files: ``dipfit import``, ``dipfit simulate`` and ``dipfit body``
    use it, and a trial's sidecar is read by it too. The forms:

    - flat: ``{"id", "mass_kg", "height_m", "foot_length_m"}``, optionally ``"table"``
      (``winter``, ``deleva`` or ``deleva-female``) and ``"body"`` (explicit Body fields that
      then override the table);
    - a trial sidecar: ``{"subject": {...as above...}, "body": ..., "sampling_rate_hz": ...,
      "source": ...}``;
    - the Body fields alone (``{"legs", "trunk", "foot"}``, what ``dipfit body --json`` prints).

    Unknown keys are refused with a did-you-mean; an explicit body must weigh what ``mass_kg``
    says (within ``MASS_AGREEMENT``).

    Parameters
    ----------
    source : str, Path or dict
        The JSON file, or its already-parsed object.
    name : str, optional
        What to call ``source`` in messages when it is a dict (default ``"subject"``).

    Returns
    -------
    Subject
        The sidecar's subject entry (``id`` from the file's name when not given), the body and
        whether its fields were explicit.

    Raises
    ------
    DataError
        If the file cannot be read as JSON, has an unknown key, gives the subject twice, lacks the
        mass or height, gives a value that is not a number, or describes an impossible body.
    """
    if isinstance(source, Mapping):
        data, path = dict(source), name or "subject"
    else:
        data, path = read_json(source), source
    try:
        subject = _subject(data, path)
    except BodyError as exc:
        message = str(exc)
        raise DataError(message if message.startswith(str(path)) else f"{path}: {message}") from None
    if "id" not in subject.entry and not isinstance(source, Mapping):
        subject.entry["id"] = Path(source).stem
    return subject


def load_subject(path: str | Path) -> Body:
    """A Body from a subject JSON file in any of its forms ([`read_subject`][dipfit.io.files.read_subject]).

    Parameters
    ----------
    path : str or Path
        The JSON file.

    Returns
    -------
    Body
        The subject's body, SI units.

    Raises
    ------
    DataError
        If [`read_subject`][dipfit.io.files.read_subject] refuses the file.
    """
    return read_subject(path).body


def subject_from(data: dict, path: str | Path) -> Body:
    """The Body of an already-parsed subject JSON, in any of the forms
    [`read_subject`][dipfit.io.files.read_subject] reads.

    Parameters
    ----------
    data : dict
        The parsed JSON: a trial sidecar, a flat subject or the Body fields.
    path : str or Path
        The file the data came from, for messages.

    Returns
    -------
    Body
        The subject's body, SI units.

    Raises
    ------
    DataError
        On an unknown key, a missing mass or height, a value that is not a number, or an
        impossible body (a ``BodyError`` is turned into a DataError naming ``path``).
    """
    return read_subject(data, name=str(path)).body


def load_gains(path: str | Path) -> Gains:
    """Gains from JSON: ``{"kp": [ankle, hip], "kd": [...], "stiffness": [...], "damping": [...]}``
    or flat names (``kp_ankle``, ...), SI units (N m/rad, N m s/rad).

    The form is decided by the keys given; a missing key is named alone, an unknown one with a
    did-you-mean, a pair that is not two numbers with its value.

    Parameters
    ----------
    path : str or Path
        The JSON file.

    Returns
    -------
    Gains
        The controller gains, SI units.

    Raises
    ------
    DataError
        If the file cannot be read as JSON, a key is missing or unknown, a value is not a
        number (or a pair not two numbers), or the gains are refused by ``Gains``.
    """
    data = read_json(path)
    pairs = ("kp", "kd", "stiffness", "damping")
    try:
        if any(k in data for k in pairs) and not any(k in data for k in GAIN_NAMES):
            _unknown(path, "the gains", data, pairs)
            missing = [k for k in pairs if k not in data]
            if missing:
                raise DataError(f"{path}: missing gains {missing}; give kp, kd, stiffness and damping, each as an "
                                "[ankle, hip] pair in SI units")
            for key in pairs:
                value = data[key]
                if (not isinstance(value, list) or len(value) != 2
                        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
                    raise DataError(f"{path}: {key} = {value!r}: give an [ankle, hip] pair of numbers (SI)")
            return Gains(kp=data["kp"], kd=data["kd"], stiffness=data["stiffness"], damping=data["damping"])
        _unknown(path, "the gains", data, GAIN_NAMES)
        missing = [n for n in GAIN_NAMES if n not in data]
        if missing:
            raise DataError(f"{path}: missing gains {missing}; give all of {', '.join(GAIN_NAMES)} in SI units "
                            "(or kp, kd, stiffness and damping as [ankle, hip] pairs)")
        for name in GAIN_NAMES:
            value = data[name]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise DataError(f"{path}: {name} = {value!r}: must be a number in SI units")
        return Gains.from_vector([data[n] for n in GAIN_NAMES])
    except (TypeError, ValueError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: {exc}") from None


def write_table(table, path: str | Path, *, exact: tuple[str, ...] = ()) -> None:
    """Write a table as CSV: numbers with 9 significant digits, NaN as ``nan``, no index.

    The one CSV writer of dipfit's outputs. A table of numbers only is formatted as numpy.savetxt
    formats it (``%.9g``), a block of rows at a time (six times faster than DataFrame.to_csv for
    the 43,600-row trajectories); a table with text columns (flags, statuses) goes through
    DataFrame.to_csv with the same number format.

    Parameters
    ----------
    table : pandas.DataFrame or mapping of str to array_like
        The table; its columns become the header. A mapping of column names to 1-D arrays of
        one length (what ``dipfit simulate`` writes, without importing pandas) is written as
        the DataFrame of those columns would be.
    path : str or Path
        The file to write.
    exact : tuple of str, optional
        Columns written with every digit they need to read back exactly (Python's ``repr``),
        such as a trial's ``time_s``.
    """
    if isinstance(table, Mapping):
        columns = {name: np.asarray(values) for name, values in table.items()}
        if all(column.dtype.kind in "iuf" for column in columns.values()):
            numbers = np.column_stack(list(columns.values())) if columns else np.empty((0, 0))
            _write_numbers(numbers.astype(float, copy=False), list(columns), path, exact)
            return
        import pandas as pd

        table = pd.DataFrame(columns)
    from pandas.api.types import is_bool_dtype, is_numeric_dtype

    if all(is_numeric_dtype(dtype) and not is_bool_dtype(dtype) for dtype in table.dtypes):
        _write_numbers(table.to_numpy(dtype=float), list(table.columns), path, exact)
    else:
        table = table.assign(**{c: table[c].map(lambda v: repr(float(v))) for c in exact if c in table.columns})
        table.to_csv(path, index=False, float_format="%.9g", na_rep="nan")


#: Rows formatted by one ``%`` operation in [`write_table`][dipfit.io.files.write_table].
_BLOCK_ROWS = 256


def _write_numbers(numbers: np.ndarray, names: list, path: str | Path, exact: tuple[str, ...] = ()) -> None:
    """A 2-D float array as CSV under the header ``names``, each number as ``%.9g`` (the
    columns named in ``exact`` as ``%r``, every digit that reads back exactly).

    The text is numpy.savetxt's, byte for byte, in half its time: savetxt applies one ``%`` per
    row (43,600 for a trajectory), this one per block of ``_BLOCK_ROWS`` rows.
    """
    rows, width = numbers.shape
    line = ",".join("%r" if name in exact else "%.9g" for name in names) + "\n"
    flat = numbers.ravel().tolist()
    header = ",".join(map(str, names))
    parts = [header + "\n"] if header else []  # savetxt leaves out an empty header
    if width:
        step = _BLOCK_ROWS * width
        block = line * _BLOCK_ROWS
        whole = len(flat) - len(flat) % step
        parts += [block % tuple(flat[k : k + step]) for k in range(0, whole, step)]
        parts.append(line * (rows - whole // width) % tuple(flat[whole:]))
    else:
        parts.append("\n" * rows)
    with open(path, "w") as handle:
        handle.write("".join(parts))
