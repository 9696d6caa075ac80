"""The files of a fit: ``gains.csv``, ``correlations.csv``, ``summary.json`` and the figures.

One writer for both doors: [`GainTable.save`][dipfit.fitting.api.GainTable.save] (a notebook)
and ``dipfit fit`` (``dipfit.jobs.run_fit``) write the same files through it, byte for byte.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dipfit.fitting.api import GainTable

__all__ = ["FIT_FILES", "fit_summary", "write_fit_files"]

#: The files every fit writes (besides one ``fit_<f>hz.png`` per step).
FIT_FILES = ("gains.csv", "correlations.csv", "gains.png", "summary.json")


def write_fit_files(table: GainTable, out: str | Path) -> Path:
    """Write gains.csv, correlations.csv, the figures and summary.json of a fit into ``out``.

    The step figures are drawn by forked processes (``dipfit._drawing``, where it is safe) while
    this process writes the tables and draws the gains (benchmarks/bench_fit.py: the 12 step
    figures 4.2 s so, 5.8 s in one process). ``out`` is written into directly: give it a staging
    folder (``dipfit.io.output_folder``) for an all-or-nothing result, as ``GainTable.save`` does.

    Parameters
    ----------
    table
        The fit.
    out
        An existing folder.

    Returns
    -------
    Path
        ``out``.
    """
    from dipfit._drawing import Figures
    from dipfit.io.files import write_table
    from dipfit.plots import gains_figure, save

    out = Path(out)
    with Figures(parallel=True) as figures:
        for result in table.results:
            figures.draw(out / f"fit_{result.frequency:.2f}hz.png", "fit_figure", result)
        frame = table.to_dataframe()
        write_table(frame, out / "gains.csv")
        write_table(table.correlations(), out / "correlations.csv")
        save(gains_figure(frame, bounds=table.bounds), out / "gains.png")
    (out / "summary.json").write_text(json.dumps(fit_summary(table), indent=2, allow_nan=False) + "\n")
    return out


def fit_summary(table: GainTable) -> dict:
    """The trial-level results of a fit, as ``summary.json`` holds them.

    Parameters
    ----------
    table
        The fit.

    Returns
    -------
    dict
        ``mode``, ``passive``, ``shared``, ``steps``, ``steps_fitted``, ``aic``, ``bic`` (None
        if not finite), ``seconds``, ``takeover_events`` (kind, time [s], window [s], SE [s])
        and ``notes``.
    """
    def number(x):
        return None if x is None or not math.isfinite(x) else float(x)

    schedule = table.schedule
    events = []
    if schedule is not None:
        event_se: dict = {}
        for result in table.results:  # per step, the events its own NLP timed; the best-determined
            for k, se in result.extra.get("event_se_s", {}).items():
                event_se[k] = min(se, event_se.get(k, math.inf))
        for k, event in enumerate(schedule.events):
            events.append({"kind": event.kind, "time_s": float(event.time), "window_s": list(map(float, event.window)),
                           "se_s": number(event_se.get(k))})
    shared = list(table.results[0].extra.get("shared", ())) if table.results else []
    return {"mode": table.mode, "passive": table.passive, "shared": shared, "steps": len(table.results),
            "steps_fitted": sum(r.success for r in table.results),
            "aic": number(table.aic), "bic": number(table.bic), "seconds": round(float(table.seconds), 2),
            "takeover_events": events, "notes": list(table.notes)}
