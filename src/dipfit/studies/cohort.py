"""Cohorts: fit a folder of trials in parallel (joblib or Dask), resumable, never trusting a
result file it cannot verify.

Each fit is kept in ``fits/`` as it completes, in two files written whole (a temporary file,
fsync, rename): ``<stem>.csv``, the rows, then ``<stem>.done.json``, its completion record (row
count, SHA-256 of the CSV, SHA-256 of the trial and its sidecar, the saturation setting). A rerun
skips a fit only when its record matches its CSV and its trial; a CSV cut short by a crash, a
record missing or damaged, or a trial changed since, and the fit is recomputed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit._files import read_bytes
from dipfit.anthropometrics import Body
from dipfit.controller import ClosedLoop, Gains
from dipfit.errors import CommandError, DataError, DipfitError, SchedulerError
from dipfit.io._atomic import staged_folder, write_atomic
from dipfit.io.files import write_table
from dipfit.model import DIP
from dipfit.parallel import check_scheduler, run_tasks
from dipfit.parallel import check_scheduler_address as check_scheduler_address  # moved; importable here still
from dipfit.parallel import probe_scheduler as probe_scheduler
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import stepped
from dipfit.simulation import simulate


# -- cohorts ------------------------------------------------------------------------------------
def make_synthetic_cohort(folder: str | Path, n: int = 5, *, seed: int = 0, frequencies=(0.2, 0.4, 0.6),
                          periods: float = 6) -> list[Path]:
    """Write ``n`` synthetic subjects' trials (varied body and gains, saturation off, 0.1 deg
    noise) into ``folder``: a cohort to test the pipeline on. Labelled synthetic in the sidecars.

    Parameters
    ----------
    folder : str or pathlib.Path
        Folder for the trials, made if missing.
    n : int, optional
        Number of subjects, default 5.
    seed : int, optional
        Seed of the random bodies (60-90 kg, 1.65-1.90 m), gains (+-15 % of a reference set,
        scaled by mass) and noise. Default 0.
    frequencies : sequence of float, optional
        Steps of each trial [Hz], default (0.2, 0.4, 0.6).
    periods : float, optional
        Periods per step, default 6.

    Returns
    -------
    list of pathlib.Path
        The trial CSVs written, ``subject_00.csv`` onwards, each with its JSON sidecar.
    """
    from dipfit.io import write_trial

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for k in range(n):
        mass, height = float(rng.uniform(60, 90)), float(rng.uniform(1.65, 1.90))
        body = Body.from_anthropometrics(mass, height, foot_length=0.152 * height)
        scale = rng.uniform(0.85, 1.15, 8)
        gains = Gains.from_vector(np.array([3500, 2600, 520, 680, 1000, 260, 60, 24]) * scale * mass / 75)
        result = simulate(ClosedLoop(DIP(body), saturation=False), stepped(frequencies, periods=periods),
                          gains=gains)
        data = result.to_dataframe()
        for column in ("ankle_rad", "hip_rad"):
            data[column] += rng.normal(0, np.radians(0.1), len(data))
        subject = {"id": f"synthetic-{k:02d}", "mass_kg": mass, "height_m": height, "foot_length_m": 0.152 * height}
        source = f"SYNTHETIC cohort member {k} (dipfit.studies.make_synthetic_cohort, seed {seed})"
        paths.append(write_trial(folder / f"subject_{k:02d}.csv", data, subject=subject, sampling_rate=100.0,
                                 source=source))
    return paths


#: Suffix of a fit's completion record in ``fits/``.
RECORD_SUFFIX = ".done.json"


def _digest(*chunks: bytes) -> str:
    digest = hashlib.sha256()
    for chunk in chunks:
        digest.update(chunk)
    return digest.hexdigest()


def _trial_digest(trial_path: Path) -> str | None:
    """SHA-256 of a trial CSV and its sidecar, or None if they cannot be read (never blocks)."""
    try:
        sidecar = trial_path.with_suffix(".json")
        side = read_bytes(sidecar) if sidecar.exists() else b""
        return _digest(read_bytes(trial_path), b"\0sidecar\0", side)
    except DipfitError:
        return None


def result_state(trial_path: str | Path, results: str | Path, saturation: bool = False) -> tuple[bool, str]:
    """Whether the fit of ``trial_path`` kept in ``results`` can be trusted, and if not why.

    Parameters
    ----------
    trial_path
        The trial CSV.
    results
        The ``fits/`` folder.
    saturation
        The setting the fit must have been made with.

    Returns
    -------
    (bool, str)
        (True, "") for a complete, verified result; (False, reason) otherwise, reason ""
        when there is no result at all.
    """
    trial_path, results = Path(trial_path), Path(results)
    table, record = results / f"{trial_path.stem}.csv", results / f"{trial_path.stem}{RECORD_SUFFIX}"
    if not table.exists() and not record.exists():
        return False, ""
    try:
        data = table.read_bytes()
    except OSError:
        return False, "its result file is missing"
    try:
        entry = json.loads(record.read_text())
        if not isinstance(entry, dict):
            raise ValueError
    except (OSError, ValueError):
        return False, "its result has no completion record (a run stopped while writing it)"
    if not data:
        return False, "its result file is empty (a run stopped while writing it)"
    rows = data.count(b"\n") - 1
    if entry.get("sha256") != _digest(data) or entry.get("rows") != rows:
        return False, (f"its result file does not match its completion record ({rows} rows, "
                       f"{entry.get('rows')} recorded)")
    if entry.get("saturation") != bool(saturation):
        return False, f"its result was fitted with the saturation {'on' if entry.get('saturation') else 'off'}"
    if entry.get("trial_sha256") != _trial_digest(trial_path):
        return False, "its trial changed since it was fitted"
    return True, ""


def _write_whole(path: Path, data: bytes) -> None:
    """``path`` written whole or not at all (``dipfit.io._atomic``), its temporary named ``*.part``
    so that the next run recognises a killed run's leftover."""
    write_atomic(path, data, suffix=".part")


def fit_subject(trial_path: str | Path, results: str | Path, saturation: bool = False) -> str:
    """Fit one trial and keep the result on disk: ``results/<stem>.csv`` and its completion
    record ``results/<stem>.done.json`` (module docstring), each written whole. A trial that
    cannot be read or fitted is recorded as failed in the same files. Returns "done",
    "skipped" (a verified result is already on disk) or "failed".

    Parameters
    ----------
    trial_path : str or pathlib.Path
        The trial CSV (with its JSON sidecar).
    results : str or pathlib.Path
        Existing folder for the result and its completion record.
    saturation : bool, optional
        Fit the model with the saturation on. Default False.

    Returns
    -------
    str
        ``"done"`` (at least one step fitted), ``"skipped"`` (a verified result for this trial
        and ``saturation`` is already there) or ``"failed"`` (no step fitted, or the trial could
        not be read: a ``DipfitError`` is recorded, not raised).
    """
    from dipfit.fitting import fit
    from dipfit.io import read_trial

    trial_path, results = Path(trial_path), Path(results)
    if result_state(trial_path, results, saturation)[0]:
        return "skipped"
    digest = _trial_digest(trial_path)  # before reading: a trial changed meanwhile is redone next time
    try:
        trial = read_trial(trial_path)
        table = fit(trial, saturation=saturation).to_dataframe()
        state = "done" if table.success.any() else "failed"
    except DipfitError as exc:  # a bad file: record why, keep going
        table = pd.DataFrame([{"frequency_hz": np.nan, "status": "Unreadable", "success": False,
                               "message": str(exc)}])
        state = "failed"
    table.insert(0, "subject", trial_path.stem)
    data = table.to_csv(index=False).encode()
    _write_whole(results / f"{trial_path.stem}.csv", data)
    record = {"format": 1, "rows": data.count(b"\n") - 1, "sha256": _digest(data), "trial": trial_path.name,
              "trial_sha256": digest, "saturation": bool(saturation), "state": state}
    _write_whole(results / f"{trial_path.stem}{RECORD_SUFFIX}", (json.dumps(record, indent=1) + "\n").encode())
    return state


def fitted(table: pd.DataFrame) -> pd.Series:
    """The rows of a cohort's gains table that are fitted steps (``success`` read back from the
    per-trial CSVs: a bool, or its text where a failed trial's record made the column text).

    Parameters
    ----------
    table : pandas.DataFrame
        ``cohort_gains.csv``'s rows.

    Returns
    -------
    pandas.Series of bool
        True where the step was fitted.
    """
    return table.success.astype(str).str.lower().eq("true")


def study_cohort(out: str | Path, *, trials: str | Path | None = None, quick: bool = False, jobs: int = 1,
                 scheduler: str | None = None, saturation: bool = False, progress: Progress | None = None,
                 work: str | Path | None = None) -> pd.DataFrame:
    """Fit every trial of a folder (default: a synthetic cohort made in ``work/trials``), in
    parallel with joblib (``jobs``) or on a Dask cluster (``scheduler``: ``tcp://HOST:PORT``, or
    "local" for a LocalCluster), keep each fit on disk as it completes (``work/fits``), resume
    without redoing verified fits (a damaged or incomplete one is recomputed), and summarise per
    step in ``out``: mean and SD across subjects of every gain.

    ``work`` (default ``out``) holds the resumable part; the command line gives ``--out`` as
    ``work`` and a staging folder as ``out``, so that the tables appear only when the run ends.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for ``cohort_gains.csv``, ``cohort_summary.csv`` and ``cohort.png``.
    trials : str or pathlib.Path or None, optional
        Folder of trials (CSV + JSON sidecars); None (default) makes, or reuses, a synthetic
        cohort of 5 subjects in ``work/trials``.
    quick : bool, optional
        For the synthetic cohort: steps at 0.2 and 0.5 Hz of 4 periods, instead of 0.2, 0.35,
        0.5 and 0.65 Hz of 8 periods. Default False.
    jobs : int, optional
        joblib worker processes (or Dask workers of a local cluster), default 1.
    scheduler : str or None, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"``; None (default) uses joblib.
    saturation : bool, optional
        Fit the model with the saturation on. Default False.
    progress : Progress, optional
        ``progress(done, total, message)`` ([`dipfit.progress`][dipfit.progress]); default one
        printed line per call.
    work : str or pathlib.Path or None, optional
        Folder of the resumable part (``trials/``, ``fits/``); None (default) is ``out``.

    Returns
    -------
    pandas.DataFrame
        ``cohort_gains.csv``: every subject's ``gains.csv`` rows, with a first column
        ``subject``.

    Raises
    ------
    CommandError
        If ``trials`` is not a folder or ``scheduler`` is not a scheduler address.
    DataError
        If ``trials`` holds no trial CSV, or a fit's result is missing after the run.
    SchedulerError
        If the Dask scheduler cannot be reached, loses its workers or its connection, or a
        joblib worker dies.
    """
    progress = progress or lines()
    out = Path(out)
    work = out if work is None else Path(work)
    check_scheduler(scheduler)  # before anything is made: a wrong address leaves nothing behind
    if trials is None:
        trials = work / "trials"
        if not any(trials.glob("*.csv")):
            progress(0, 0, "making a synthetic cohort of 5 subjects")
            _make_complete(trials, lambda folder: make_synthetic_cohort(
                folder, 5, frequencies=(0.2, 0.5) if quick else (0.2, 0.35, 0.5, 0.65), periods=4 if quick else 8))
    trials = Path(trials)
    if not trials.is_dir():
        raise CommandError(f"{trials}: {'no such folder' if not trials.exists() else 'not a folder'}; "
                           "give --trials a folder of trials (CSV + JSON sidecars)")
    paths = sorted(p for p in trials.glob("*.csv") if not p.name.startswith("."))
    if not paths:
        raise DataError(f"{trials}: no trial CSV files; give a folder of trials (CSV + JSON sidecars)")
    results = work / "fits"
    made = not results.exists()
    results.mkdir(parents=True, exist_ok=True)
    for stale in list(results.glob(".*.part")) + list(results.glob("*.part")):
        with contextlib.suppress(OSError):
            stale.unlink()  # a killed run's half-written file
    try:
        states = _run_all(paths, results, saturation=saturation, jobs=jobs, scheduler=scheduler, progress=progress)
    except BaseException:
        if made:
            with contextlib.suppress(OSError):
                results.rmdir()  # only if no fit finished
        raise
    frames = []
    for path in paths:
        trusted, why = result_state(path, results, saturation)
        if not trusted:
            raise DataError(f"{results}: the result of {path.name} is not there after the run ({why or 'missing'}); "
                            "are the workers writing to another file system? rerun to recompute it")
        frames.append(pd.read_csv(results / f"{path.stem}.csv"))
    table = pd.concat(frames, ignore_index=True)
    write_table(table, out / "cohort_gains.csv")
    from dipfit.controller import GAIN_NAMES

    ok = table[fitted(table)]
    # Where no trial was fitted (every file refused, every step failed) the records hold no gain
    # columns: the summary and the figure are empty, and the table says why for each trial.
    ok = ok.reindex(columns=list(dict.fromkeys([*ok.columns, "subject", "frequency_hz", *GAIN_NAMES])))
    summary = ok.groupby("frequency_hz")[list(GAIN_NAMES)].agg(["mean", "std", "count"])
    summary.columns = [f"{name}_{stat}" for name, stat in summary.columns]
    write_table(summary.reset_index(), out / "cohort_summary.csv")
    fig, axes = plt.subplots(2, 4, figsize=(14.0, 6.0), sharex=True, layout="constrained")
    for ax, name in zip(axes.ravel(), GAIN_NAMES, strict=True):
        ax.errorbar(summary.index, summary[f"{name}_mean"], yerr=summary[f"{name}_std"], fmt="o-", capsize=3)
        for _, subject in ok.groupby("subject"):
            ax.plot(subject.frequency_hz, subject[name], color="0.7", lw=0.7, zorder=0)
        ax.set_title(name, loc="left")
        ax.set_ylabel(f"{name} [{'N m/rad' if name.startswith(('kp', 'stiffness')) else 'N m s/rad'}]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("target frequency [Hz]")
    save(fig, out / "cohort.png")
    counts = pd.Series(states).value_counts().to_dict()
    progress(0, 0, f"cohort: {len(paths)} subjects, {counts}")
    return table


def _make_complete(folder: Path, make: Callable[[Path], object]) -> None:
    """Make ``folder`` with ``make`` in a hidden sibling, then rename it into place: a run killed
    meanwhile leaves no half cohort to be mistaken for one (the hidden sibling is removed by the
    next run). An existing ``folder`` is never removed: only an empty one is replaced."""
    import shutil

    folder.parent.mkdir(parents=True, exist_ok=True)
    for stale in folder.parent.glob(f".{folder.name}.*.partial"):
        shutil.rmtree(stale, ignore_errors=True)
    if folder.exists() and any(folder.iterdir()):
        raise DataError(f"{folder}: holds files but no trial CSV; move them, or give the trials with --trials")
    with staged_folder(folder, suffix=".partial") as partial:
        make(partial)


def _run_all(paths, results, *, saturation, jobs, scheduler, progress) -> list[str]:
    total = len(paths)
    states, todo = [], []
    for path in paths:
        trusted, why = result_state(path, results, saturation)
        if trusted:
            states.append("skipped")
            progress(len(states), total, f"{path.stem}: skipped")
        else:
            if why:
                progress(0, 0, f"{path.stem}: recomputing, {why}")
            todo.append(path)
    if not todo:
        return states
    done_before = len(states)

    def finished(k: int, state: str) -> None:
        states.append(state)
        progress(len(states), total, f"{todo[k].stem}: {state}")

    def lost(what: str) -> SchedulerError:
        kept = done_before + sum(result_state(p, results, saturation)[0] for p in todo)
        if not kept:
            return SchedulerError(f"{what}; no fit had finished")
        rerun = "rerun, with fewer --jobs, to resume" if scheduler is None else "rerun the same command to resume"
        return SchedulerError(f"{what}; the {kept} finished fits are kept in {results}: {rerun}")

    # Absolute paths: a worker started elsewhere must write where this process reads.
    tasks = [(str(p.resolve()), str(results.resolve()), saturation) for p in todo]
    run_tasks(fit_subject, tasks, jobs=jobs, scheduler=scheduler, on_result=finished, lost=lost)
    return states


#: [`dipfit.parallel.run_tasks`][dipfit.parallel.run_tasks], by its earlier name.
map_tasks = run_tasks
