"""The energetic cost of the two coordination modes, where both can be held.

The paper's "current work": does the switch from in-phase to anti-phase happen where anti-phase
becomes the cheaper mode? Inside the bistable band (between the down- and the up-sweep
transitions) the mode depends on the loop's history, which the take-over's state carries
(docs/controller.md, "Release and hysteresis"). So each frequency ``f`` of a grid across and
around the band is reached twice, as the paper's stepped protocol and the hysteresis study
reach it: sweeping up (steps of 0.05 Hz from 0.10 Hz, then ``f``; the loop arrives in-phase)
and sweeping down (from 0.65 Hz; it arrives anti-phase), 10 periods a step (the paper's). The
mode each run holds at ``f`` is read off the step's last periods, and a mode's cost is reported
where the run held the mode it arrived in.

The cost ([`joint_energetics`][dipfit.metrics.joint_energetics]) over the last ``KEPT_PERIODS``
periods of the step at ``f``, per joint and summed: mean absolute mechanical power, mean squared
torque and the metabolic proxy of Margaria's efficiencies.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit.analysis import chirp_transition
from dipfit.controller import ClosedLoop
from dipfit.io.files import write_table
from dipfit.metrics import joint_energetics, relative_phase
from dipfit.model import DIP
from dipfit.parallel import run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import chirp, stepped
from dipfit.simulation import simulate
from dipfit.studies.bodies import PANEL, BodySpec

__all__ = ["COSTS", "KEPT_PERIODS", "PERIODS", "SWEEP", "compare_modes", "mode_costs", "study_energetics", "sweep_to"]

#: The summed costs compared, by the name of their column in the summary: of the net joint
#: torques, and the metabolic proxy of the active torques alone (the passive joints' torque
#: taken out: elastic work is returned, and damping costs no metabolic energy).
COSTS = {"metabolic": "total_metabolic_power_w", "power": "total_mean_abs_power_w",
         "torque": "total_mean_squared_torque_n2m2", "active_metabolic": "total_active_metabolic_power_w",
         "active_torque": "total_active_mean_squared_torque_n2m2"}

#: Periods per step (the paper's), and the last ones of the step at the frequency studied whose
#: cost is reported (the first four hold the transient of the step's change).
PERIODS, KEPT_PERIODS = 10, 6
#: The sweeps' grid [Hz]: up from the lowest, down from the highest (the paper's range).
SWEEP = tuple(np.round(np.arange(0.10, 0.651, 0.05), 2))


def sweep_to(frequency: float, direction: str) -> tuple[float, ...]:
    """The steps [Hz] of a sweep that arrives at ``frequency``.

    Parameters
    ----------
    frequency : float
        The frequency arrived at [Hz].
    direction : str
        ``"up"``: the ``SWEEP`` steps below it, increasing; ``"down"``: those above it,
        decreasing.

    Returns
    -------
    tuple of float
        The steps in the order run, ``frequency`` last.
    """
    if direction == "up":
        before = [f for f in SWEEP if f < frequency - 1e-9]
    else:
        before = [f for f in SWEEP[::-1] if f > frequency + 1e-9]
    return (*before, float(frequency))


def mode_costs(spec: BodySpec, frequencies) -> tuple[list[dict], dict]:
    """Both modes' costs of one body at each frequency, reached by an up and a down sweep.

    Parameters
    ----------
    spec : BodySpec
        The body (its default gains, the take-over, the functional base of support).
    frequencies : sequence of float
        Target frequencies [Hz].

    Returns
    -------
    (list of dict, dict)
        A row per (frequency, sweep): body, frequency_hz, sweep ("up" or "down"), arrived (the
        mode the sweep brings: "in-phase" up, "anti-phase" down), fell, relative_phase_deg and
        relative_phase_sd_deg (mean and SD of |relative phase| over the kept periods), mode
        (the one held there), held (the mode it arrived in), then per joint (``ankle_``,
        ``hip_``) and summed (``total_``) mean_abs_power_w, mean_squared_torque_n2m2 and
        metabolic_power_w of the net joint torque, and the same of the active torque (the
        passive joints' torque taken out: ``ankle_active_metabolic_power_w``, ...); and the
        body's chirp transitions (transition_up_hz, transition_down_hz).
    """
    loop = ClosedLoop(DIP(spec.body()))
    passive = _passive_torque(loop)
    f_up = chirp_transition(simulate(loop, chirp("up")))
    f_down = chirp_transition(simulate(loop, chirp("down")))
    rows = []
    for frequency in frequencies:
        for sweep, arrived in (("up", "in-phase"), ("down", "anti-phase")):
            protocol = stepped(sweep_to(frequency, sweep), periods=PERIODS)
            run = simulate(loop, protocol)
            row = {"body": spec.name, "frequency_hz": float(frequency), "sweep": sweep, "arrived": arrived,
                   "fell": run.fell}
            if not run.fell:
                start = protocol.boundaries[-2] + (PERIODS - KEPT_PERIODS) / frequency
                kept = run.time >= start - 1e-9
                phase = np.abs(relative_phase(run.q[:, 0], run.q[:, 1]))[kept]
                mode = "anti-phase" if phase.mean() > 90 else "in-phase"
                row.update({"relative_phase_deg": float(phase.mean()), "relative_phase_sd_deg": float(phase.std()),
                            "mode": mode, "held": mode == arrived})
                active = run.tau[kept] - passive(run.q[kept], run.dq[kept])
                total = {}
                for j, joint in enumerate(("ankle", "hip")):
                    for kind, tau in (("", run.tau[kept, j]), ("active_", active[:, j])):
                        cost = joint_energetics(run.time[kept], run.dq[kept, j], tau)
                        for key in ("mean_abs_power_w", "mean_squared_torque_n2m2", "metabolic_power_w"):
                            row[f"{joint}_{kind}{key}"] = cost[key]
                            total[kind + key] = total.get(kind + key, 0.0) + cost[key]
                row.update({f"total_{key}": value for key, value in total.items()})
            rows.append(row)
    return rows, {"body": spec.name, "transition_up_hz": f_up, "transition_down_hz": f_down}


def _passive_torque(loop: ClosedLoop):
    """``passive(q, dq) -> (N, 2)`` [N m]: the loop's passive joint torque at each sample."""
    import casadi as ca

    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    p = loop.parameter_vector()
    fitted = ca.DM(p[8:]) if p.size > 8 else None
    one = ca.Function("passive", [q, dq], [loop.passive.torque(q, dq, ca.DM(p[4:6]), ca.DM(p[6:8]), fitted)])

    def passive(angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
        return np.array(one.map(angles.shape[0])(angles.T, rates.T)).T

    return passive


def compare_modes(table: pd.DataFrame, column: str = "total_metabolic_power_w") -> dict:
    """Anti-phase against in-phase by the cost ``column`` at the frequencies where both were held.

    Parameters
    ----------
    table : pandas.DataFrame
        One body's rows of [`mode_costs`][dipfit.studies.energetics.mode_costs].
    column : str
        The cost compared.

    Returns
    -------
    dict
        ``ratio_min`` and ``ratio_max``: the smallest and largest anti-phase over in-phase cost
        (None where no frequency held both), and ``cheaper_from_hz``: the frequency where the
        anti-phase becomes the cheaper, interpolated linearly between two frequencies that
        held both, or None where one mode is the cheaper at every one of them.
    """
    held = table[table.held.eq(True)]
    both = held.pivot_table(index="frequency_hz", columns="mode", values=column)
    if not {"in-phase", "anti-phase"} <= set(both.columns) or both.dropna().empty:
        return {"ratio_min": None, "ratio_max": None, "cheaper_from_hz": None}
    both = both.dropna()
    ratio = (both["anti-phase"] / both["in-phase"]).to_numpy()
    f = both.index.to_numpy()
    cheaper = None
    change = np.flatnonzero((ratio[:-1] > 1) & (ratio[1:] <= 1))
    if change.size:
        k = change[0]
        cheaper = float(f[k] + (f[k + 1] - f[k]) * (ratio[k] - 1) / (ratio[k] - ratio[k + 1]))
    return {"ratio_min": float(ratio.min()), "ratio_max": float(ratio.max()), "cheaper_from_hz": cheaper}


def study_energetics(out: str | Path, *, quick: bool = False, jobs: int = 1, scheduler: str | None = None,
                     progress: Progress | None = None) -> pd.DataFrame:
    """Each mode's cost where it is held, on the paper's subject and two other bodies.

    Writes ``energetics.csv`` (a row per body, frequency and sweep:
    [`mode_costs`][dipfit.studies.energetics.mode_costs]), ``energetics_summary.csv`` (per body:
    the chirp transitions, the frequencies where both modes were held and, for each cost of
    ``COSTS``, [`compare_modes`][dipfit.studies.energetics.compare_modes]) and
    ``energetics.png``; returns the first table.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for the tables and the figure.
    quick : bool, optional
        The paper's subject at four frequencies. Default False: three bodies of the panel, 0.15
        to 0.625 Hz by 0.025 Hz.
    jobs : int, optional
        joblib worker processes (default 1: in this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"``.
    progress : Progress, optional
        ``progress(done, total, message)``; default one printed line per call.

    Returns
    -------
    pandas.DataFrame
        ``energetics.csv``.
    """
    progress = progress or lines()
    out = Path(out)
    specs = PANEL[:1] if quick else PANEL[:3]
    frequencies = (0.2, 0.3, 0.35, 0.45) if quick else tuple(np.round(np.arange(0.15, 0.6251, 0.025), 3))
    progress(0, 0, f"{len(specs)} bodies, {len(frequencies)} frequencies, both starts, on {jobs} worker(s)")
    results = run_tasks(mode_costs, [(spec, frequencies) for spec in specs], jobs=jobs, scheduler=scheduler,
                        on_result=lambda k, r: progress(k + 1, len(specs), f"{r[1]['body']}: done"))
    table = pd.DataFrame([row for rows, _ in results for row in rows])
    summary = []
    for rows, bands in results:
        mine = pd.DataFrame(rows)
        row = dict(bands)
        for name, column in COSTS.items():
            compared = compare_modes(mine, column)
            row.update({f"{name}_anti_over_in_min": compared["ratio_min"],
                        f"{name}_anti_over_in_max": compared["ratio_max"],
                        f"{name}_anti_phase_cheaper_from_hz": compared["cheaper_from_hz"]})
        row["both_held_hz"] = " ".join(f"{f:g}" for f in sorted(
            set(mine[mine.held.eq(True) & (mine.sweep == "up")].frequency_hz)
            & set(mine[mine.held.eq(True) & (mine.sweep == "down")].frequency_hz)))
        summary.append(row)
    summary = pd.DataFrame(summary)
    write_table(table, out / "energetics.csv")
    write_table(summary, out / "energetics_summary.csv")
    save(_figure(table, summary), out / "energetics.png")
    for row in summary.itertuples():
        progress(0, 0, f"{row.body}: both modes held at {row.both_held_hz or 'no frequency'} Hz; anti-phase over "
                 f"in-phase: metabolic proxy {row.metabolic_anti_over_in_min:.2f}-"
                 f"{row.metabolic_anti_over_in_max:.2f}, "
                 f"squared torque {row.torque_anti_over_in_min:.2f}-{row.torque_anti_over_in_max:.2f}"
                 if row.both_held_hz else f"{row.body}: no frequency held both modes")
    return table


def _figure(table: pd.DataFrame, summary: pd.DataFrame):
    bodies = list(summary.body)
    keys = (("total_metabolic_power_w", "metabolic proxy [W]"),
            ("total_active_metabolic_power_w", "metabolic proxy, active torque [W]"),
            ("total_mean_squared_torque_n2m2", "mean squared torque [N^2 m^2]"))
    fig, axes = plt.subplots(len(keys), len(bodies), figsize=(4.2 * len(bodies), 8.0), layout="constrained",
                             squeeze=False)
    for c, body in enumerate(bodies):
        mine = table[(table.body == body) & table.held.eq(True)]
        band = summary[summary.body == body].iloc[0]
        for r, (key, label) in enumerate(keys):
            ax = axes[r, c]
            for mode, style in (("in-phase", "o-"), ("anti-phase", "s--")):
                part = mine[mine["mode"] == mode].sort_values("frequency_hz")
                ax.plot(part.frequency_hz, part[key], style, ms=4, label=f"{mode} (held)")
            for f, name in ((band.transition_up_hz, "up-chirp switch"), (band.transition_down_hz, "down-chirp switch")):
                if f is not None and np.isfinite(f):
                    ax.axvline(f, color="0.5", ls=":" if "down" in name else "-.", lw=1, label=name)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"({chr(97 + c)}) {body}", loc="left")
            if r == len(keys) - 1:
                ax.set_xlabel("target frequency [Hz]")
        axes[0, c].legend(fontsize=7)
    return fig
