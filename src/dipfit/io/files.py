"""Subject and gains JSON files, and CSV tables: read as data only (no pickle, no eval)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from dipfit._files import did_you_mean, read_text
from dipfit.anthropometrics import Body
from dipfit.controller import GAIN_NAMES, Gains
from dipfit.errors import BodyError, DataError

__all__ = ["load_gains", "load_subject", "read_json", "subject_from", "write_table"]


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


def load_subject(path: str | Path) -> Body:
    """A Body from a JSON file: either explicit Body fields (``dipfit body --json``) or a trial
    sidecar (``{"subject": {"mass_kg", "height_m", "foot_length_m"}, ...}``, optionally with a
    ``"body"`` entry of explicit fields that overrides the tables).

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
        If the file cannot be read as JSON ([`read_json`][dipfit.io.files.read_json]), has an
        unknown key, lacks the subject's mass or height, or describes an impossible body.
    """
    return subject_from(read_json(path), path)


#: Keys of a trial sidecar and of its ``subject`` entry.
SIDECAR_KEYS = ("subject", "sampling_rate_hz", "source", "body")
SUBJECT_KEYS = ("id", "mass_kg", "height_m", "foot_length_m")
BODY_KEYS = {"legs": ("mass", "length", "com", "inertia"), "trunk": ("mass", "length", "com", "inertia"),
             "foot": ("mass", "com_x", "ankle_height", "heel", "toe")}


def _unknown(path, where: str, data: dict, allowed) -> None:
    """Refuse keys dipfit does not know: a misspelt one (``foot_len_m``) would be ignored and a
    default used in its place, a plausible-looking wrong result."""
    unknown = [k for k in data if k not in allowed]
    if unknown:
        key = unknown[0]
        raise DataError(f"{path}: unknown key {key!r} in {where}{did_you_mean(key, allowed)}; "
                        f"the keys are {', '.join(allowed)}")


#: Largest relative difference between a sidecar's explicit body mass and its subject.mass_kg:
#: the published segment tables sum to within 0.1 % of the whole body (de Leva 1996 female:
#: 99.99 %); a scale's reading and a model's segments within 5 %.
MASS_AGREEMENT = 0.05


def subject_from(data: dict, path: str | Path) -> Body:
    """The Body of an already-parsed subject JSON (see [`load_subject`][dipfit.io.files.load_subject]).

    Unknown keys are refused with a did-you-mean, at the top level of a sidecar, in its
    ``subject`` and in its ``body``.

    Parameters
    ----------
    data : dict
        The parsed JSON: a trial sidecar (``subject`` with ``mass_kg`` [kg], ``height_m`` [m]
        and optionally ``foot_length_m`` [m], built from the tables; or ``body``, explicit
        fields, which takes precedence) or the Body fields ``legs``, ``trunk`` and ``foot``.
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
    try:
        if "body" in data or "subject" in data:
            _unknown(path, "the sidecar", data, SIDECAR_KEYS)
        if "body" in data:
            body = data["body"]
            if isinstance(body, dict):
                _unknown(path, "body", body, tuple(BODY_KEYS))
                for part, fields in BODY_KEYS.items():
                    if isinstance(body.get(part), dict):
                        _unknown(path, f"body.{part}", body[part], fields)
            explicit = Body.from_dict(body, source=f"{path}: body")
            stated = data.get("subject", {}).get("mass_kg") if isinstance(data.get("subject"), dict) else None
            if isinstance(stated, int | float) and not isinstance(stated, bool) and stated > 0 \
                    and abs(explicit.mass - stated) > MASS_AGREEMENT * stated:
                # Both given, they must describe one person (measured before: a 5000 kg trunk beside
                # subject.mass_kg = 75 was analysed as 9354 N m of ankle torque).
                raise DataError(f"{path}: the body's segments weigh {explicit.mass:.4g} kg but subject.mass_kg is "
                                f"{stated:g} kg; fix the one that is wrong (they must agree within "
                                f"{100 * MASS_AGREEMENT:g} %)")
            return explicit
        if "subject" in data:
            subject = data["subject"]
            if not isinstance(subject, dict):
                raise DataError(f"{path}: 'subject' must be an object with mass_kg, height_m, foot_length_m")
            _unknown(path, "subject", subject, SUBJECT_KEYS)
            missing = [k for k in ("mass_kg", "height_m") if k not in subject]
            if missing:
                raise DataError(f"{path}: subject is missing {missing}; add them (kg, m)")
            for key in ("mass_kg", "height_m", "foot_length_m"):
                value = subject.get(key)
                if isinstance(value, bool) or (value is not None and not isinstance(value, int | float)):
                    raise DataError(f"{path}: subject.{key} = {value!r}: must be a number "
                                    f"({'kg' if key == 'mass_kg' else 'm'})")
            return Body.from_anthropometrics(subject["mass_kg"], subject["height_m"],
                                             foot_length=subject.get("foot_length_m"))
        if isinstance(data, dict):
            stray = [k for k in data if k not in BODY_KEYS]
            if stray:
                key = stray[0]
                hint = did_you_mean(key, (*BODY_KEYS, *SIDECAR_KEYS, *SUBJECT_KEYS))
                raise DataError(f"{path}: unknown key {key!r}{hint}; a subject file holds either "
                                "'subject' (mass_kg, height_m, foot_length_m) as a trial sidecar does, or "
                                "the Body fields legs, trunk and foot as `dipfit body --json` writes them")
            for part, fields in BODY_KEYS.items():
                if isinstance(data.get(part), dict):
                    _unknown(path, part, data[part], fields)
        return Body.from_dict(data, source=str(path))
    except BodyError as exc:
        message = str(exc)
        raise DataError(message if message.startswith(str(path)) else f"{path}: {message}") from None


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
