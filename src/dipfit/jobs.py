"""The command-line jobs as library functions: run, measure, and write tables and figures.

Each job writes into a folder it is given (the CLI gives a staging folder that only becomes the
user's ``--out`` on success) and returns the summary it wrote to ``summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from dipfit import datasets
from dipfit.analysis import analyze
from dipfit.anthropometrics import Body
from dipfit.controller import ClosedLoop, Gains
from dipfit.io.files import write_table
from dipfit.model import DIP
from dipfit.parallel import Figures
from dipfit.progress import Progress, lines
from dipfit.protocols import protocol_by_name
from dipfit.simulation import simulate, write_simulation_files

if TYPE_CHECKING:
    from dipfit.fitting import GainTable
    from dipfit.io import Trial

__all__ = ["run_analyze", "run_demo", "run_fit", "run_simulation"]


def run_simulation(
    body: Body,
    out: str | Path,
    *,
    protocol: str = "stepped",
    gains: Gains | None = None,
    saturation: bool = True,
    strategy: str = "takeover",
    bos: str = "functional",
    passive: str = "linear",
    protocol_options: dict | None = None,
    loop: ClosedLoop | None = None,
    figures: Figures | None = None,
    subject: str = "",
) -> dict:
    """Simulate, write ``trajectory.csv``, ``steps.csv`` (stepped), ``summary.json`` and figures
    (the writer of [`SimulationResult.save`][dipfit.simulation.SimulationResult.save]).

    A chirp is also run in the opposite direction to draw the Fig. 13 analogue and give the
    hysteresis width; only the requested direction's trajectory is written.

    Parameters
    ----------
    body : Body
        The subject simulated.
    out : str or Path
        An existing folder to write into.
    protocol : {"stepped", "chirp-up", "chirp-down"}
        The target protocol.
    gains : Gains, optional
        Controller gains, SI units; default ``Gains.default_for(body)`` (the loop's default).
    saturation : bool, default True
        Whether the ankle torque is held inside the thresholds that keep the CoP in the base of
        support.
    strategy : str, default "takeover"
        The saturation strategy, by name.
    bos : str, default "functional"
        The base of support of the loop (``"functional"`` or ``"foot"``).
    passive : str, default "linear"
        The passive joints (``"linear"``, ``"riener-edrich"`` or ``"cubic"``), recorded with
        their parameters in the summary's ``passive``.
    protocol_options : dict, optional
        Keyword options of the protocol (amplitude, duration, ...), passed on as they are.
    loop : ClosedLoop, optional
        A loop to simulate as it is; ``gains``, ``saturation``, ``strategy``, ``bos`` and
        ``passive`` then do not build it, and the summary records the loop's own.
    figures : dipfit.parallel.Figures, optional
        Where the figures are drawn: ``dipfit simulate`` passes the forked workers it started
        before its imports (``dipfit.parallel``), which draw them while the
        tables are written; closed (every figure written) before this returns. Default: drawn
        in this process. The files are the same.
    subject : str, optional
        The subject's id, named in the figures' titles.

    Returns
    -------
    dict
        The summary written to ``summary.json``
        ([`write_simulation_files`][dipfit.simulation.write_simulation_files]): the transition
        frequency, the protocol, the loop, the CoP and the target; for a chirp also
        ``transition_up_hz``, ``transition_down_hz`` and ``hysteresis_width_hz`` [Hz].

    Raises
    ------
    ProtocolError
        If the protocol is unknown or its options cannot build it.
    ControllerError
        If the loop cannot be built from the gains, strategy or base of support.
    """
    loop = loop or ClosedLoop(DIP(body), gains, saturation=saturation, strategy=strategy, bos=bos, passive=passive)
    options = dict(protocol_options or {})
    run = simulate(loop, protocol_by_name(protocol, **options))
    reverse = None
    if run.protocol.is_chirp:  # run while a worker draws the requested direction's figure
        opposite = "chirp-down" if protocol == "chirp-up" else "chirp-up"

        def reverse():
            return simulate(loop, protocol_by_name(opposite, **options))
    with figures or Figures(parallel=False) as figures:
        # The writer SimulationResult.save uses: the same files.
        return write_simulation_files(run, out, reverse=reverse, figures=figures, subject=subject)


def run_demo(out: str | Path, *, progress: Progress | None = None) -> dict[str, dict]:
    """The main job on the shipped reference subject: analyse it, fit it, simulate the fitted
    model; then the paper's subject with the default gains on the stepped protocol (saturation
    on and off) and on chirps. Each part writes into its own sub-folder of ``out``.

    Parameters
    ----------
    out : str or Path
        The folder to write into; it and its sub-folders are created as needed.
    progress : Progress, optional
        ``progress(done, total, message)`` at each of the six parts and during the fit
        ([`dipfit.progress`][dipfit.progress]); default one printed line per call.

    Returns
    -------
    dict of str to dict
        Each part's summary by its sub-folder: ``analysis``, ``fit`` (``steps``,
        ``succeeded``), ``fitted-model`` (absent when no step fitted), ``stepped``,
        ``stepped-no-saturation`` and ``chirp``.
    """
    import numpy as np

    from dipfit.io import read_trial

    progress = progress or lines()
    out = Path(out)
    reference = datasets.path("reference_subject.csv")
    trial = read_trial(reference)
    summaries: dict[str, dict] = {}
    progress(1, 6, f"analysing {reference.name} ({len(trial.data)} samples, synthetic reference subject)")
    (out / "analysis").mkdir(parents=True, exist_ok=True)
    summaries["analysis"] = run_analyze(trial, out / "analysis")
    progress(2, 6, "fitting the gains per frequency step (saturation on)")
    (out / "fit").mkdir(parents=True, exist_ok=True)
    table = run_fit(trial, out / "fit", truth=datasets.reference_truth(),
                    progress=lambda done, total, message: progress(2, 6, f"fit [{done}/{total}] {message}" if total
                                                                     else f"fit: {message}"))
    fitted = [r.gains.to_vector() for r in table.results if r.success]
    summaries["fit"] = {"steps": len(table.results), "succeeded": len(fitted)}
    dip = DIP(trial.body)
    defaults = Gains.default_for(trial.body)
    runs = [("fitted-model", dict(protocol="stepped", saturation=True), None),
            ("stepped", dict(protocol="stepped", saturation=True), defaults),
            ("stepped-no-saturation", dict(protocol="stepped", saturation=False), defaults),
            ("chirp", dict(protocol="chirp-up", saturation=True), defaults)]
    for k, (name, options, gains) in enumerate(runs, start=3):
        if gains is None:  # the fitted model: the median of the steps that fitted
            if not fitted:
                progress(k, 6, "no step fitted: skipping the simulation of the fitted model")
                continue
            gains = Gains.from_vector(np.median(fitted, axis=0))
        progress(k, 6, f"simulating {name}")
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        loop = ClosedLoop(dip, gains, saturation=options["saturation"])
        # the fitted model is the subject's; the others are the same body with the default gains
        summaries[name] = run_simulation(trial.body, folder, loop=loop, gains=gains,
                                         subject=subject_id(trial) if name == "fitted-model" else "", **options)
    return summaries


def subject_id(trial: Trial) -> str:
    """The subject's id from the trial's sidecar (``subject.id``), or "" where it has none.

    Parameters
    ----------
    trial : Trial
        A trial read from a file.

    Returns
    -------
    str
        The id, e.g. "reference-synthetic".
    """
    return trial.summary()["subject"]


def run_fit(trial: Trial, out: str | Path, *, saturation: bool = True, frequencies=None, mode: str = "auto",
            shared=None, options=None, passive: str = "linear", progress: Progress | None = None,
            truth: Gains | None = None) -> GainTable:
    """Fit ``trial`` (a [`Trial`][dipfit.io.trial.Trial], [`fit`][dipfit.fitting.api.fit]); write
    ``gains.csv``, ``correlations.csv``, a figure per step and the gains against frequency. Returns
    the GainTable.

    Parameters
    ----------
    trial : Trial
        The subject's trial.
    out : str or Path
        An existing folder to write into.
    saturation : bool, default True
        Fit the loop with the ankle saturation or without.
    frequencies : sequence of float, optional
        Only these steps [Hz]; default every step.
    mode : {"auto", "whole-trial", "per-step"}
        As [`fit`][dipfit.fitting.api.fit].
    shared : sequence of str, optional
        Parameters common to all steps (whole-trial mode); default as
        [`fit`][dipfit.fitting.api.fit] (none for the linear passive joints, the passive ones
        for a nonlinear model).
    options : FitOptions, optional
        Solver settings, as [`fit`][dipfit.fitting.api.fit].
    passive : str, default "linear"
        The passive joints fitted (``"linear"``, ``"riener-edrich"`` or ``"cubic"``).
    progress : Progress, optional
        ``progress(done, total, message)`` after each step and during long solves
        ([`dipfit.progress`][dipfit.progress]).
    truth : Gains, optional
        The gains that generated a synthetic trial, drawn in ``gains.png``.

    Returns
    -------
    GainTable
        The fit, a row per step.

    Raises
    ------
    FitError
        If the fit cannot be set up as asked (from [`fit`][dipfit.fitting.api.fit]).
    DataError
        If a step asked for is not in the trial.
    """
    from dipfit.fitting import fit
    from dipfit.fitting.results import write_fit_files

    out = Path(out)

    table = fit(trial, steps=frequencies, saturation=saturation, mode=mode,
                shared=None if shared is None else tuple(shared), options=options, passive=passive,
                progress=progress)
    write_fit_files(table, out, truth=truth, subject=subject_id(trial))  # the writer GainTable.save uses
    return table


def run_analyze(trial: Trial, out: str | Path) -> dict:
    """Write ``steps.csv``, ``torques.csv``, ``summary.json`` and the Fig. 2 analogue of a trial.

    Parameters
    ----------
    trial : Trial
        The subject's trial ([`analyze`][dipfit.analysis.analyze] is run on it).
    out : str or Path
        An existing folder to write into.

    Returns
    -------
    dict
        The summary written to ``summary.json``: ``trial`` (its path), ``source``,
        ``transition_frequency_hz`` (None if none), ``steps`` (their number), ``body``; for a
        trial whose frequencies come back (up then down), ``transition_up_hz`` and
        ``transition_down_hz`` (the hysteresis; None where the sweep does not cross); and,
        when the trial has ``cop_m``, ``cop_implied_vs_measured_rmse_m`` [m].
    """
    from dipfit.plots import save, steps_figure

    out = Path(out)
    analysis = analyze(trial)
    steps, samples = analysis.steps, analysis.samples
    write_table(steps, out / "steps.csv")
    columns = ["time_s", "frequency_hz", "ankle_torque_nm", "hip_torque_nm", "cop_implied_m"]
    columns += ["cop_m"] if "cop_m" in samples.columns else []
    write_table(samples[columns], out / "torques.csv")
    transition = analysis.transition_frequency
    save(steps_figure(steps, title=analysis.title, transition=transition), out / "steps.png")
    summary = {"trial": str(trial.path), "source": trial.source, "transition_frequency_hz": transition,
               "steps": len(steps), "body": trial.body.to_dict()}
    if analysis.transitions:  # a trial whose frequencies come back: the transition each way
        summary["transition_up_hz"] = analysis.transitions["up"]
        summary["transition_down_hz"] = analysis.transitions["down"]
    if "cop_m" in samples.columns:
        summary["cop_implied_vs_measured_rmse_m"] = float(
            ((samples.cop_implied_m - samples.cop_m) ** 2).mean() ** 0.5)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
