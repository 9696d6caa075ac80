"""The report's pages: a fit folder (or a cohort) read from its files and rendered by the Jinja2
templates of ``templates/`` into HTML that needs nothing else.

The report reads files, never the classes that wrote them: a fit folder's ``gains.csv``,
``summary.json`` and figures (``dipfit fit --out``, ``GainTable.save``), a cohort's
``cohort_gains.csv`` and its ``fits/``, and, where the fit recorded it and it is still there,
the trial itself (analysed again for the per-step phase, amplitudes and torques). Every figure is
a PNG inlined as a ``data:`` URI; the style sheet is inlined; nothing is fetched, so the page
opens from a USB stick or an e-mail attachment alike.
"""

from __future__ import annotations

import base64
import io
import json
import math
import re
import struct
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit._names import GAIN_NAMES
from dipfit.errors import DipfitError, ReportError
from dipfit.fitting.statistics import MAX_LOWBAND_EXCESS  # the whiteness limit (FitOptions' default)
from dipfit.io._atomic import write_atomic
from dipfit.report.words import (
    FLAG_SENTENCES,
    GAINS_COLUMNS,
    REFERENCES,
    WHITENESS_SENTENCES,
    outcome_sentence,
)

__all__ = ["FitSource", "check_out", "detect", "read_cohort", "read_fit_folder", "render_cohort", "render_fit",
           "write_cohort", "write_report"]

#: The parameters' units, by the name's start.
UNITS = {"kp": "N m/rad", "kd": "N m s/rad", "stiffness": "N m/rad", "damping": "N m s/rad"}
#: What a table shows for a number that is not there (NaN): an en dash.
DASH = "\u2013"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: What a folder of fit folders' sub-folder must hold to be one.
FIT_MARKERS = ("gains.csv", "summary.json")


# -- what a page is made from ------------------------------------------------------------------
@dataclass
class FitSource:
    """One subject's fit as the report reads it: the ``gains.csv`` rows, the ``summary.json``
    entries (what is known), the figures (PNG bytes) and where they came from."""

    label: str
    """The subject's id, or the folder's name where the fit does not record one."""
    frame: pd.DataFrame
    summary: dict
    folder: Path | None = None
    gains_png: bytes | None = None
    step_pngs: list = field(default_factory=list)
    """Per row of ``frame``: the step figure's PNG bytes, or None where the source keeps none (a
    cohort keeps only the rows)."""
    trial_path: Path | None = None
    """The trial to analyse again (None: not known, or not there any more)."""
    notes: list = field(default_factory=list)
    """What the report could not show, and why."""


def _png(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReportError(f"{path}: cannot be read ({exc.strerror}); fit the trial again to write it") from None
    if not data.startswith(PNG_MAGIC) or len(data) < 24:
        raise ReportError(f"{path}: not a PNG image (damaged?); fit the trial again to write it")
    return data


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk."""
    return struct.unpack(">II", data[16:24])


def _figure_png(fig) -> bytes:
    """A matplotlib figure as PNG bytes (110 dpi, as the saved figures), closed."""
    import sys

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    if "matplotlib.pyplot" in sys.modules:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return buffer.getvalue()


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ReportError(f"{path}: cannot be read as a table ({str(exc).splitlines()[0] if str(exc) else exc!r}); "
                          "fit the trial again to write it") from None


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReportError(f"{path}: cannot be read ({exc.strerror}); fit the trial again to write it") from None
    except ValueError as exc:
        raise ReportError(f"{path}: not JSON ({exc}); fit the trial again to write it") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: not a fit's summary (a JSON object); fit the trial again to write it")
    return data


def _check_rows(path: Path, frame: pd.DataFrame) -> None:
    missing = [c for c in ("frequency_hz", "success", *GAIN_NAMES) if c not in frame.columns]
    if missing:
        raise ReportError(f"{path}: not a gains table (no column {', '.join(missing)}); give the gains.csv "
                          "dipfit fit writes")


def step_figure_name(row) -> str:
    """The file of a step's figure in a fit folder: ``fit_<f>hz.png``, ``fit_<f>hz_up1.png``."""
    direction = row.get("direction") if hasattr(row, "get") else None
    suffix = "" if direction is None or (isinstance(direction, float) and math.isnan(direction)) \
        else f"_{direction}{int(row.get('visit', 1))}"
    return f"fit_{float(row['frequency_hz']):.2f}hz{suffix}.png"


def read_fit_folder(folder: str | Path, *, trial: str | Path | None = None) -> FitSource:
    """A fit folder (``dipfit fit --out``, ``GainTable.save``) as the report reads it.

    Parameters
    ----------
    folder
        The folder.
    trial : path, optional
        The trial to analyse; default the one the fit recorded (``summary.json``'s
        ``trial.path``), where it is still there.

    Returns
    -------
    FitSource
        Its rows, summary and figures.

    Raises
    ------
    ReportError
        If the folder is missing or not a fit's, or one of its files (the tables, ``gains.png``,
        a step's figure) is missing or damaged.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReportError(f"{folder}: {'no such folder' if not folder.exists() else 'not a folder'}; give the --out "
                          "folder of dipfit fit, a cohort's folder or a trial CSV")
    missing = [name for name in FIT_MARKERS if not (folder / name).is_file()]
    if missing:
        raise ReportError(f"{folder}: not a fit folder ({' and '.join(missing)} missing); give the --out folder of "
                          "dipfit fit (dipfit demo's fit/), a cohort's folder (dipfit study cohort) or a trial CSV")
    frame = _read_csv(folder / "gains.csv")
    _check_rows(folder / "gains.csv", frame)
    summary = _read_json(folder / "summary.json")
    gains_png = _png(folder / "gains.png")
    steps = []
    for _, row in frame.iterrows():
        path = folder / step_figure_name(row)
        if not path.is_file():
            raise ReportError(f"{path}: the step's figure is missing from the fit folder; fit the trial again to "
                              "write it")
        steps.append(_png(path))
    label = str(summary.get("subject") or "") or folder.resolve().name
    source = FitSource(label, frame, summary, folder=folder, gains_png=gains_png, step_pngs=steps)
    _find_trial(source, trial)
    return source


def _find_trial(source: FitSource, trial) -> None:
    recorded = (source.summary.get("trial") or {}).get("path") if isinstance(source.summary.get("trial"), dict) \
        else None
    if trial is not None:
        source.trial_path = Path(trial)
        if not source.trial_path.is_file():
            raise ReportError(f"--trial {trial}: no such file; give the trial CSV the fit was made from")
    elif recorded and Path(recorded).is_file():
        source.trial_path = Path(recorded)
    elif recorded:
        source.notes.append(f"The trial the fit was made from ({recorded}) is not there any more: the analysis "
                            "of its steps is left out (give it with --trial).")
    else:
        source.notes.append("The fit does not record its trial: the trial's quality and the analysis of its steps "
                            "are left out (give the trial with --trial).")


# -- numbers in words --------------------------------------------------------------------------
def _number(value, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits, written out (3069, 0.07571, 150; never 1.5e+02)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(x):
        return DASH
    if math.isinf(x):
        return "inf"
    if x == 0:
        return "0"
    return np.format_float_positional(x, precision=digits, unique=False, fractional=False, trim="-")


def _fixed(value, decimals: int = 2) -> str:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return DASH if not math.isfinite(x) else f"{x:.{decimals}f}"


def _is_true(value) -> bool:
    return str(value).strip().lower() == "true"


def whiteness(row) -> str:
    """"passed", "failed" or "not tested": the step's residual against the whiteness limit."""
    excess = pd.to_numeric(pd.Series([row.get("lowband_excess", np.nan)]), errors="coerce").iloc[0]
    if not np.isfinite(excess):
        return "not tested"
    if row.get("status") == "Rejected_Model_Mismatch" or excess > MAX_LOWBAND_EXCESS:
        return "failed"
    return "passed"


def _flag(row, name: str) -> str:
    if not _is_true(row.get("success")):
        return "failed"
    flag = row.get(f"{name}_flag", "ok")
    return "ok" if not isinstance(flag, str) else flag


def _step_name(row) -> str:
    frequency = pd.to_numeric(pd.Series([row.get("frequency_hz")]), errors="coerce").iloc[0]
    if not np.isfinite(frequency):  # a cohort's record of a trial that could not be read
        return "no step"
    text = f"{frequency:.2f} Hz"
    direction = row.get("direction")
    if isinstance(direction, str):
        text += f" ({direction}, visit {int(row.get('visit', 1))})"
    return text


def _outcome(row) -> str:
    if isinstance(row.get("outcome"), str):
        return row["outcome"]
    return "converged" if _is_true(row.get("success")) else f"failed: {str(row.get('status', '')).lower()}"


# -- the sections ------------------------------------------------------------------------------
def _image(data: bytes, alt: str, caption: str = "") -> dict:
    width, height = _png_size(data)
    return {"src": "data:image/png;base64," + base64.b64encode(data).decode("ascii"), "alt": alt,
            "caption": caption, "width": width, "height": height}


def _trial_section(source: FitSource) -> dict | None:
    facts = source.summary.get("trial")
    if not isinstance(facts, dict):
        return None
    body = facts.get("body") or {}
    rows = []
    columns = (("mass", "mass [kg]"), ("length", "length [m]"), ("com", "centre of mass [m from its lower joint]"),
               ("inertia", "inertia about the centre of mass [kg m²]"))
    for part in ("legs", "trunk"):
        if part in body:
            rows.append({"part": part, "cells": [_number(body[part].get(k)) for k, _ in columns]})
    foot = body.get("foot", {})
    foot_rows = [(words, _number(foot.get(k))) for k, words in (
        ("mass", "mass [kg]"), ("com_x", "centre of mass [m ahead of the ankle]"),
        ("ankle_height", "ankle height [m]"), ("heel", "heel [m from the ankle, negative behind]"),
        ("toe", "toe tip [m ahead of the ankle]")) if k in foot]
    mass = facts.get("mass_kg")
    if mass is None and body:
        mass = sum(float(body.get(p, {}).get("mass", 0.0)) for p in ("legs", "trunk")) + \
            2 * float(foot.get("mass", 0.0))
    table = facts.get("subject_table") or ""
    if facts.get("body_given"):
        segments = "the segments as the subject file gives them"
    else:
        segments = {"winter": "Winter's (2009) table", "deleva": "de Leva's (1996) table, male",
                    "deleva-female": "de Leva's (1996) table, female", "": "Winter's (2009) table"}.get(
            table, f"the {table} table")
        segments = f"the segments scaled from {segments}"
    return {
        "name": facts.get("name", ""), "path": facts.get("path", ""), "samples": facts.get("samples"),
        "rate": _number(facts.get("sampling_rate_hz"), 4), "duration": _fixed(facts.get("duration_s"), 1),
        "steps": facts.get("steps"), "frequencies": ", ".join(f"{f:.2f}" for f in facts.get("frequencies_hz", [])),
        "columns": ", ".join(facts.get("columns", [])), "source": facts.get("source", ""),
        "notes": list(facts.get("notes", [])), "body": rows, "body_columns": [w for _, w in columns],
        "foot": foot_rows, "mass": _number(mass, 3) if mass is not None else "",
        "height": _number(facts.get("height_m"), 3) if facts.get("height_m") else "",
        "foot_length": _number(facts.get("foot_length_m"), 3) if facts.get("foot_length_m") else "",
        "segments": segments, "table": "" if facts.get("body_given") else (table or "winter"),
    }


def _analysis_section(source: FitSource) -> dict | None:
    if source.trial_path is None:
        return None
    from dipfit.analysis import analyze
    from dipfit.io.trial import read_trial
    from dipfit.plots import steps_figure

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the checks' doubts are in the trial's section already
            trial = read_trial(source.trial_path, checks="warn")
        analysis = analyze(trial)
    except DipfitError as exc:
        source.notes.append(f"The trial could not be analysed again: {exc}")
        return None
    steps = analysis.steps
    rows = []
    for _, row in steps.iterrows():
        rows.append({"step": _step_name(row), "phase": _fixed(row.get("relative_phase_deg"), 1),
                     "phase_sd": _fixed(row.get("relative_phase_sd_deg"), 1),
                     "ankle": _fixed(row.get("ankle_ptp_deg"), 2), "hip": _fixed(row.get("hip_ptp_deg"), 2),
                     "ankle_torque": _fixed(row.get("ankle_torque_amp_nm"), 1),
                     "hip_torque": _fixed(row.get("hip_torque_amp_nm"), 1)})
    transition = analysis.transition_frequency
    figure = _figure_png(steps_figure(steps, title=analysis.title, transition=transition))
    words = "none: the relative phase does not cross 90 deg" if transition is None else f"{transition:.3f} Hz"
    hysteresis = None
    if analysis.transitions:
        up, down = analysis.transitions.get("up"), analysis.transitions.get("down")
        hysteresis = {"up": "none" if up is None else f"{up:.3f} Hz",
                      "down": "none" if down is None else f"{down:.3f} Hz",
                      "width": DASH if up is None or down is None else f"{up - down:.3f} Hz"}
    return {"rows": rows, "transition": words, "hysteresis": hysteresis,
            "figure": _image(figure, f"Per-step analysis of {source.label}: ankle-hip relative phase, peak-to-peak "
                                     f"joint angles and joint torque amplitudes against the target frequency; "
                                     f"transition {words}.",
                             "The trial analysed as the paper's section II: (a) |relative phase| between ankle "
                             "and hip (mean ± SD over the step), (b) peak-to-peak joint angles, (c) joint torque "
                             "amplitudes by inverse dynamics of the subject's body.")}


def _gains_section(source: FitSource) -> dict:
    frame = source.frame
    names = [n for n in GAIN_NAMES if n in frame.columns]
    truth = source.summary.get("truth") if isinstance(source.summary.get("truth"), dict) else None
    rows, flags_seen, outcomes_seen, verdicts_seen = [], set(), [], set()
    for _, row in frame.iterrows():
        cells = []
        for name in names:
            flag = _flag(row, name)
            flags_seen.add(flag)
            cells.append({"value": _number(row.get(name)), "se": _number(row.get(f"{name}_se"), 2)
                          if np.isfinite(pd.to_numeric(pd.Series([row.get(name)]), errors="coerce").iloc[0]) else "",
                          "flag": flag, "words": {"ok": "ok", "at_bound": "at bound", "not_identifiable":
                                                  "not identifiable", "failed": "failed"}.get(flag, flag)})
        outcome = _outcome(row)
        if outcome not in outcomes_seen:
            outcomes_seen.append(outcome)
        verdict = whiteness(row)
        verdicts_seen.add(verdict)
        rows.append({"step": _step_name(row), "outcome": outcome, "status": str(row.get("status", "")),
                     "cells": cells, "rmse": f"{_fixed(row.get('rmse_ankle_deg'), 3)} / "
                                             f"{_fixed(row.get('rmse_hip_deg'), 3)}",
                     "whiteness": verdict, "excess": _fixed(row.get("lowband_excess"), 2),
                     "starts": f"{_number(row.get('starts_agreeing'))} of {_number(row.get('starts'))}",
                     "message": str(row.get("message", "")) if not isinstance(row.get("message"), float) else ""})
    order = ("ok", "at_bound", "not_identifiable", "failed")
    return {
        "names": [{"name": n, "unit": UNITS[n.rsplit("_", 1)[0]]} for n in names], "rows": rows,
        "truth": None if truth is None else [_number(truth.get(n)) for n in names],
        "flags": [FLAG_SENTENCES[f] for f in order if f in flags_seen],
        "outcomes": [outcome_sentence(o) for o in outcomes_seen],
        "whiteness": [WHITENESS_SENTENCES[v] for v in ("passed", "failed", "not tested") if v in verdicts_seen],
        "figure": None if source.gains_png is None else _image(
            source.gains_png, f"Fitted gains of {source.label} against the target frequency: kp, kd, stiffness and "
                              "damping of ankle and hip with ±1 standard error; open marks are not identifiable, "
                              "triangles at a bound" + (", dashed lines the truth" if truth else ""),
            "Filled marks: ok, joined between consecutive ok steps (±1 standard error); open marks: not "
            "identifiable; triangles: at a bound; a gap: a failed step" + ("; dashed: the truth" if truth else "")
            + "."),
    }


def _steps_section(source: FitSource) -> list[dict]:
    out = []
    for k, (_, row) in enumerate(source.frame.iterrows()):
        png = source.step_pngs[k] if k < len(source.step_pngs) else None
        verdict = whiteness(row)
        name = _step_name(row)
        item = {"step": name, "outcome": _outcome(row), "whiteness": verdict,
                "sentence": WHITENESS_SENTENCES[verdict], "excess": _fixed(row.get("lowband_excess"), 2),
                "rmse": f"ankle {_fixed(row.get('rmse_ankle_deg'), 3)} deg, "
                        f"hip {_fixed(row.get('rmse_hip_deg'), 3)} deg",
                "figure": None}
        if png is not None:
            item["figure"] = _image(png, f"Step {name} of {source.label}: measured (thin black) and fitted (colour) "
                                         f"ankle and hip angles against time, and the residual below; whiteness "
                                         f"{verdict}.",
                                    f"Step {name}: measured and fitted angles, and the residual (fitted minus "
                                    "measured).")
        out.append(item)
    return out


def _events(source: FitSource) -> list[dict]:
    out = []
    for event in source.summary.get("takeover_events") or []:
        window = event.get("window_s") or [math.nan, math.nan]
        se = event.get("se_s")
        out.append({"kind": str(event.get("kind", "")).replace("_", " "), "time": _fixed(event.get("time_s"), 2),
                    "window": f"{_fixed(window[0], 1)} to {_fixed(window[1], 1)}",
                    "se": "not timed (held at its schedule)" if se is None else _number(se, 2)})
    return out


def _model(source: FitSource, compare: list[FitSource]) -> dict:
    summary = source.summary
    fits = [source, *compare]
    rows = []
    aics = [s.summary.get("aic") for s in fits]
    best = min((a for a in aics if a is not None), default=None)
    bics = [s.summary.get("bic") for s in fits]
    best_bic = min((b for b in bics if b is not None), default=None)
    for s, aic, bic in zip(fits, aics, bics, strict=True):
        rows.append({"label": "this fit" if s is source else (s.folder.name if s.folder else s.label),
                     "passive": s.summary.get("passive", "linear"), "mode": s.summary.get("mode", ""),
                     "fitted": f"{s.summary.get('steps_fitted', DASH)} of {s.summary.get('steps', DASH)}",
                     "aic": _fixed(aic, 1) if aic is not None else DASH,
                     "bic": _fixed(bic, 1) if bic is not None else DASH,
                     "daic": DASH if aic is None or best is None else _fixed(aic - best, 1),
                     "dbic": DASH if bic is None or best_bic is None else _fixed(bic - best_bic, 1),
                     "best": aic is not None and aic == best and len(fits) > 1})
    mode = summary.get("mode", "")
    mode = {"whole-trial": "whole trial: one fit of every step together, the record continuous",
            "per-step": "per step: each step fitted on its own"}.get(mode, mode or DASH)
    return {"passive": summary.get("passive", "linear"), "mode": mode,
            "shared": ", ".join(summary.get("shared") or []) or "none",
            "aic": _fixed(summary.get("aic"), 1) if summary.get("aic") is not None else DASH,
            "bic": _fixed(summary.get("bic"), 1) if summary.get("bic") is not None else DASH,
            "seconds": _fixed(summary.get("seconds"), 1), "notes": list(summary.get("notes") or []),
            "rows": rows if len(fits) > 1 else []}


def _methods(source: FitSource, trial: dict | None, version: str) -> dict:
    summary = source.summary
    frame = source.frame
    fitted = int(sum(_is_true(v) for v in frame.get("success", [])))
    frequencies = sorted(float(f) for f in frame.frequency_hz if np.isfinite(f))
    span = f"{frequencies[0]:.2f} to {frequencies[-1]:.2f} Hz" if frequencies else "no step"
    table = (trial or {}).get("table") or ""
    table_key = "deleva" if "leva" in table.lower() else ("winter" if table.lower() == "winter" else "")
    refs = [("paper", REFERENCES["paper"]), ("casadi", REFERENCES["casadi"]), ("ipopt", REFERENCES["ipopt"])]
    if table_key:
        refs.insert(1, (table_key, REFERENCES[table_key]))
    refs.append(("dipfit", f"dipfit {version}, a Python toolkit for the closed-loop double inverted pendulum model "
                           "of human postural coordination."))
    numbers = {key: k + 1 for k, (key, _) in enumerate(refs)}
    recorded = ""
    if trial:
        recorded = (f"The trial ({trial['samples']:,} samples at {trial['rate']} Hz, {trial['duration']} s, "
                    f"{trial['steps']} frequency steps) ")
    body = ""
    if table_key:
        which = "de Leva's (1996)" if table_key == "deleva" else "Winter's (2009, Dempster's data)"
        who = f"{trial['mass']} kg, {trial['height']} m subject" if trial and trial["mass"] and trial["height"] \
            else "subject"
        body = f"The body-segment parameters of the {who} were scaled from {which} anthropometric table " \
               f"[{numbers[table_key]}]. "
    elif trial and trial.get("table") == "":
        body = "The body-segment parameters were those the subject file gives. "
    passive = summary.get("passive", "linear")
    passive_words = ("linear spring-damper passive joints" if passive == "linear"
                     else f"the {passive} model of the passive joints")
    mode = summary.get("mode", "per-step")
    mode_words = ("each frequency step fitted on its own" if mode == "per-step"
                  else "all steps fitted together as one continuous record")
    saturation = summary.get("saturation")
    loop = {True: " and the adaptive ankle-torque saturation that keeps the centre of pressure in the base of "
                  "support (the hip taking over the head task while the ankle saturates)",
            False: ", without the ankle-torque saturation"}.get(saturation, "")
    text = (
        f"{recorded or 'The trial '}was fitted with dipfit {version} [{numbers['dipfit']}] to the closed-loop double "
        f"inverted pendulum model of Bonnet et al. [{numbers['paper']}]: a PD controller acting through the "
        f"pseudoinverse of the head Jacobian, with {passive_words}{loop}. {body}The proportional and derivative "
        f"gains and the passive "
        f"stiffness and damping of ankle and hip were estimated by least squares on the joint angles (the paper's "
        f"eq. 4), {mode_words}, by multiple shooting with CasADi [{numbers['casadi']}] and Ipopt "
        f"[{numbers['ipopt']}]. Standard errors come from the Gauss-Newton covariance scaled by the residual "
        f"variance and checked against the profile of the cost. An estimate was taken as determined only where it "
        f"was free of its bounds, with a relative standard error of at most 50 % and a cost close to quadratic "
        f"around it (otherwise it is flagged at a bound or not identifiable), and a step's fit was accepted only "
        f"where its residuals were white (residual power at the target's time scale at most "
        f"{MAX_LOWBAND_EXCESS:g} times the noise's) and the model explained at least half of the angles' variance. "
        f"{fitted} of {len(frame)} steps ({span}) were fitted.")
    return {"text": text, "references": [{"key": key, "number": numbers[key], "text": words} for key, words in refs]}


def _dictionary() -> list[dict]:
    return [{"column": c, "unit": u, "meaning": m} for c, u, m in GAINS_COLUMNS]


def _environment():
    from jinja2 import Environment, PackageLoader, StrictUndefined

    return Environment(loader=PackageLoader("dipfit.report", "templates"), autoescape=True,
                       undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def _version() -> str:
    import dipfit

    return dipfit.__version__


def render_fit(source: FitSource, *, compare: list[FitSource] = (), back: str | None = None) -> str:
    """The report of one fit as HTML text.

    Parameters
    ----------
    source : FitSource
        The fit ([`read_fit_folder`][dipfit.report.build.read_fit_folder]).
    compare : list of FitSource
        Other fits of the same trial, set beside it in the model choice.
    back : str, optional
        A link back to the cohort's index (its relative address), for a cohort's member.

    Returns
    -------
    str
        The page.
    """
    version = _version()
    trial = _trial_section(source)
    analysis = _analysis_section(source)
    gains = _gains_section(source)
    page = {
        "title": f"dipfit report: {source.label}", "subject": source.label, "version": version,
        "fitted_with": source.summary.get("dipfit_version"), "trial": trial, "analysis": analysis, "gains": gains,
        "steps": _steps_section(source), "events": _events(source), "model": _model(source, list(compare)),
        "methods": _methods(source, trial, version), "dictionary": _dictionary(), "notes": source.notes,
        "back": back, "folder": str(source.folder) if source.folder else "",
        "takeover": source.summary.get("takeover_events") is not None,
        "saturation": source.summary.get("saturation"),
    }
    return _environment().get_template("fit.html.j2").render(page=page)


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that is a folder or lies in a folder that does not exist (before any work).

    Parameters
    ----------
    out : Path
        The HTML file to be written.

    Raises
    ------
    ReportError
        If so, naming the fix.
    """
    if out.is_dir():
        raise ReportError(f"--out {out}: is a folder; give the HTML file to write, e.g. {out / 'report.html'}")
    if not out.parent.is_dir():
        raise ReportError(f"--out {out}: its folder {out.parent} does not exist; create it or choose another --out")


def write_report(folder: str | Path, out: str | Path, *, trial: str | Path | None = None, compare=(),
                 kept: bool = True) -> Path:
    """Write the report of a fit folder: one self-contained HTML file, whole or not at all.

    Parameters
    ----------
    folder
        The fit folder (``dipfit fit --out``, ``GainTable.save``).
    out
        The HTML file to write; its folder must exist.
    trial : path, optional
        The trial to analyse (default the one the fit recorded, if it is still there).
    compare : sequence of paths
        Other fit folders of the same trial, whose AIC and BIC the model choice sets beside.
    kept : bool
        Whether ``folder`` stays after the report (default True); a temporary fit folder
        (a trial fitted for its report) is not named on the page.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ReportError
        If a folder is not a fit's, a file of it is missing or damaged, a fit compared is of
        another trial, or ``out`` is a folder or in a folder that does not exist.
    """
    out = Path(out)
    check_out(out)
    source = read_fit_folder(folder, trial=trial)
    others = [read_fit_folder(other) for other in compare]
    own = _trial_key(source)
    for other in others:
        theirs = _trial_key(other)
        if own and theirs and own != theirs:
            raise ReportError(f"{other.folder}: a fit of {theirs}, not of {own}; compare fits of the same trial")
    if not kept:
        source = replace(source, folder=None)
    return write_atomic(out, render_fit(source, compare=others))


def _trial_key(source: FitSource) -> str:
    facts = source.summary.get("trial")
    return str(facts.get("path", "")) if isinstance(facts, dict) else ""


# -- cohorts -----------------------------------------------------------------------------------
def detect(path: str | Path) -> str:
    """What ``dipfit report PATH`` was given: "trial" (a CSV), "fit" (a fit folder), "cohort"
    (``dipfit study cohort``'s folder) or "fits" (a folder of fit folders).

    Parameters
    ----------
    path
        What the command was given.

    Returns
    -------
    str
        One of "trial", "fit", "cohort", "fits". A folder holding any of a fit's files is "fit"
        (and [`read_fit_folder`][dipfit.report.build.read_fit_folder] says what it lacks).

    Raises
    ------
    ReportError
        If ``path`` is none of these.
    """
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() == ".csv" and path.with_suffix(".json").is_file():
            return "trial"
        raise ReportError(f"{path}: not a trial (a CSV with its JSON sidecar) nor a folder; give a fit folder, a "
                          "cohort's folder or a trial CSV")
    if not path.is_dir():
        raise ReportError(f"{path}: no such file or folder; give a fit folder, a cohort's folder or a trial CSV")
    if any((path / name).is_file() for name in (*FIT_MARKERS, "gains.png", "correlations.csv")):
        return "fit"  # a fit folder, or a damaged one (read_fit_folder says what is missing)
    if (path / "cohort_gains.csv").is_file():
        return "cohort"
    if _fit_folders(path):
        return "fits"
    present = sorted(p.name for p in path.iterdir())[:5]
    raise ReportError(f"{path}: neither a fit folder (gains.csv and summary.json), a cohort (cohort_gains.csv) nor a "
                      f"folder of fit folders (it holds {', '.join(present) if present else 'nothing'}); give the "
                      "--out folder of dipfit fit or dipfit study cohort")


def _fit_folders(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".")
                  and all((p / name).is_file() for name in FIT_MARKERS))


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "subject"


def read_cohort(path: str | Path) -> list[FitSource]:
    """A cohort's members: ``dipfit study cohort``'s rows (``cohort_gains.csv``; each subject's
    trial in ``trials/`` where it is there) or each fit folder of a folder of them.

    Parameters
    ----------
    path
        The cohort's folder.

    Returns
    -------
    list of FitSource
        A member per subject, in the order of their names.

    Raises
    ------
    ReportError
        If ``path`` is not a cohort, or a member's files are missing or damaged.
    """
    path = Path(path)
    kind = detect(path)
    if kind == "fits":
        return [read_fit_folder(p) for p in _fit_folders(path)]
    if kind != "cohort":
        raise ReportError(f"{path}: not a cohort; give dipfit study cohort's --out or a folder of fit folders")
    from dipfit.plots import gains_figure

    table = _read_csv(path / "cohort_gains.csv")
    if "subject" not in table.columns:
        raise ReportError(f"{path / 'cohort_gains.csv'}: no subject column; give dipfit study cohort's --out")
    members = []
    for stem, rows in table.groupby("subject", sort=True):
        rows = rows.drop(columns="subject").reset_index(drop=True)
        trial = path / "trials" / f"{stem}.csv"
        label, facts = str(stem), None
        if trial.is_file() and trial.with_suffix(".json").is_file():
            try:
                from dipfit.io.trial import read_trial

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    facts = read_trial(trial, checks="warn").summary()
                label = facts["subject"] or label
            except DipfitError:
                facts = None
        fitted = int(sum(_is_true(v) for v in rows.get("success", [])))
        record = path / "fits" / f"{stem}.done.json"  # the fit's completion record: its saturation setting
        try:
            saturation = json.loads(record.read_text(encoding="utf-8")).get("saturation")
        except (OSError, ValueError, AttributeError):
            saturation = None
        summary = {"subject": label, "trial": facts, "steps": len(rows), "steps_fitted": fitted,
                   "mode": "", "passive": "linear", "takeover_events": None,
                   "saturation": saturation if isinstance(saturation, bool) else None}
        source = FitSource(label, rows, summary, folder=None, trial_path=trial if facts else None)
        source.notes.append("A cohort keeps each subject's gains, not the fitted angles: fit the subject with "
                            "dipfit fit for the per-step figures, the model's AIC and the take-over events.")
        if all(c in rows.columns for c in GAIN_NAMES) and fitted:
            source.gains_png = _figure_png(gains_figure(rows, subject=label))
        members.append(source)
    return members


def render_cohort(path: Path, members: list[FitSource], links: list[str]) -> str:
    """The cohort's index page: a link to each subject's report and everyone's gains.

    Parameters
    ----------
    path : Path
        The cohort's folder (its ``cohort.png`` is shown where there is one).
    members : list of FitSource
        Its subjects ([`read_cohort`][dipfit.report.build.read_cohort]).
    links : list of str
        Each member's page, relative to the index.

    Returns
    -------
    str
        The page.
    """
    names = list(GAIN_NAMES)
    subjects, rows = [], []
    for member, link in zip(members, links, strict=True):
        frame = member.frame
        fitted = int(sum(_is_true(v) for v in frame.get("success", [])))
        flagged = sum(_flag(r, n) in ("at_bound", "not_identifiable") for _, r in frame.iterrows() for n in names)
        subjects.append({"label": member.label, "link": link, "fitted": f"{fitted} of {len(frame)}",
                         "flagged": flagged})
        for _, row in frame.iterrows():
            if not np.isfinite(pd.to_numeric(pd.Series([row.get("frequency_hz")]), errors="coerce").iloc[0]):
                rows.append({"subject": member.label, "link": link, "step": "no step",
                             "outcome": f"{row.get('status', '')}: {row.get('message', '')}",
                             "cells": [{"value": DASH, "flag": "failed", "words": "failed"} for _ in names]})
                continue
            rows.append({"subject": member.label, "link": link, "step": _step_name(row), "outcome": _outcome(row),
                         "cells": [{"value": _number(row.get(n)), "flag": _flag(row, n),
                                    "words": {"ok": "ok", "at_bound": "at bound", "not_identifiable":
                                              "not identifiable", "failed": "failed"}.get(_flag(row, n))}
                                   for n in names]})
    figure = None
    if (path / "cohort.png").is_file():
        figure = _image(_png(path / "cohort.png"), "Every subject's gains against the target frequency: the mean and "
                                                   "SD across subjects per step, each subject's in grey.",
                        "The cohort's gains per step: mean ± SD across subjects; each subject in grey.")
    page = {"title": f"dipfit cohort report: {path.resolve().name}", "name": path.resolve().name,
            "folder": str(path), "subjects": subjects,
            "rows": rows, "names": [{"name": n, "unit": UNITS[n.rsplit("_", 1)[0]]} for n in names],
            "figure": figure, "version": _version(),
            "flags": [FLAG_SENTENCES[f] for f in ("ok", "at_bound", "not_identifiable", "failed")],
            "dictionary": _dictionary()}
    return _environment().get_template("cohort.html.j2").render(page=page)


def write_cohort(path: str | Path, out: str | Path | None = None) -> Path:
    """Write a cohort's reports into the folder ``out`` (default ``PATH/report``): ``index.html``
    and a page per subject, all or nothing ([`output_folder`][dipfit.io.outputs.output_folder]).

    Parameters
    ----------
    path
        The cohort: ``dipfit study cohort``'s ``--out``, or a folder of fit folders.
    out
        The folder of pages (default ``path/report``).

    Returns
    -------
    Path
        ``out/index.html``.

    Raises
    ------
    ReportError
        If ``path`` is not a cohort or a member's files are missing or damaged.
    OutputError
        If ``out`` cannot take the files.
    """
    from dipfit.io.outputs import output_folder

    path = Path(path)
    out = path / "report" if out is None else Path(out)
    members = read_cohort(path)
    if not members:
        raise ReportError(f"{path}: the cohort has no subject; run dipfit study cohort first")
    links, used = [], set()
    for member in members:
        name = _slug(member.label)
        while f"{name}.html" in used or name == "index":
            name += "_"
        used.add(f"{name}.html")
        links.append(f"{name}.html")
    pages = {link: render_fit(member, back="index.html") for member, link in zip(members, links, strict=True)}
    pages["index.html"] = render_cohort(path, members, links)
    with output_folder(out, produces=tuple(pages), command="dipfit report") as staging:
        for name, text in pages.items():
            (Path(staging) / name).write_text(text, encoding="utf-8")
    return out / "index.html"
