"""The stiffness coupling: transitions over a stiffness grid, and local sensitivities."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit.anthropometrics import Body
from dipfit.controller import DEFAULT_GAINS, ClosedLoop, Gains
from dipfit.io import write_table
from dipfit.model import DIP
from dipfit.parallel import run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import chirp, stepped
from dipfit.simulation import Simulation
from dipfit.studies.common import transitions


def _stiffness_rows(points: list[tuple[float, float]]) -> list[dict]:
    """Transitions at some (ankle, hip) stiffness points: one worker's share of the grid. The
    loop and the three prepared simulations are built once per worker (compiled code comes
    from the disk cache)."""
    loop = ClosedLoop(DIP(Body.paper_subject()))
    centre = loop.standing_target()
    sims = {"stepped": Simulation(loop, stepped(offset=centre)),
            "up": Simulation(loop, chirp("up", offset=centre)),
            "down": Simulation(loop, chirp("down", offset=centre))}
    return [{"stiffness_ankle": a, "stiffness_hip": h,
             **transitions(loop, dataclasses.replace(DEFAULT_GAINS, stiffness=(a, h)), sims)} for a, h in points]


def study_sensitivity(out: str | Path, *, quick: bool = False, jobs: int = 1,
                      progress: Progress | None = None) -> pd.DataFrame:
    """Transition and hysteresis width over a grid of passive ankle and hip stiffness, with
    ``jobs`` joblib workers; and the local sensitivities of the per-step metrics.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for ``sensitivity.csv``, ``sensitivity_local.csv`` and their figures.
    quick : bool, optional
        A 2 x 2 grid (ankle 800, 1000; hip 200, 400 N m/rad) instead of 6 x 5 (ankle
        700-1200, hip 150-450 N m/rad), and local sensitivities on steps at 0.2 and 0.5 Hz of
        6 periods instead of the paper's protocol. Default False.
    jobs : int, optional
        joblib worker processes for the grid, default 1.
    progress : Progress, optional
        ``progress(done, total, message)`` ([`dipfit.progress`][dipfit.progress]); default one
        printed line per call.

    Returns
    -------
    pandas.DataFrame
        ``sensitivity.csv``: a row per grid point, stiffness_ankle, stiffness_hip [N m/rad],
        transition_stepped_hz, transition_up_hz, transition_down_hz, hysteresis_width_hz, fell.

    Raises
    ------
    SchedulerError
        If a worker process dies (``jobs`` > 1).
    """
    progress = progress or lines()
    out = Path(out)
    ankle = (800.0, 1000.0) if quick else (700.0, 800.0, 900.0, 1000.0, 1100.0, 1200.0)
    hip = (200.0, 400.0) if quick else (150.0, 225.0, 300.0, 375.0, 450.0)
    grid = [(a, h) for a in ankle for h in hip]
    shares = [grid[k::jobs] for k in range(jobs)] if jobs > 1 else [grid]
    progress(0, 0, f"{len(grid)} stiffness points on {len(shares)} worker(s)")
    if jobs > 1:
        parts = run_tasks(_stiffness_rows, [(share,) for share in shares], jobs=jobs)
    else:
        parts = [_stiffness_rows(grid)]
    rows = sorted((row for part in parts for row in part), key=lambda r: (r["stiffness_ankle"], r["stiffness_hip"]))
    table = pd.DataFrame(rows)
    write_table(table.astype(float), out / "sensitivity.csv")
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), layout="constrained")
    for ax, column, title in ((axes[0], "transition_stepped_hz", "stepped transition [Hz]"),
                              (axes[1], "hysteresis_width_hz", "hysteresis width [Hz]")):
        grid_values = table.pivot(index="stiffness_hip", columns="stiffness_ankle", values=column).astype(float)
        image = ax.pcolormesh(grid_values.columns, grid_values.index, grid_values.to_numpy(), cmap="viridis",
                              shading="nearest")  # one cell centred on each grid point
        fig.colorbar(image, ax=ax, label=title)
        ax.set_xlabel("ankle stiffness [N m/rad]")
        ax.set_ylabel("hip stiffness [N m/rad]")
        ax.set_title(title, loc="left")
    save(fig, out / "sensitivity.png")

    progress(0, 0, "local sensitivities (CasADi derivatives) of the per-step metrics, smooth saturation")
    smooth = ClosedLoop(DIP(Body.paper_subject()), sharpness=10.0)
    local = local_sensitivities(smooth, stepped([0.2, 0.5], periods=6) if quick else stepped())
    write_table(local, out / "sensitivity_local.csv")
    phase = local[local.metric == "relative_phase_deg"].pivot(index="parameter", columns="frequency_hz",
                                                                values="elasticity")
    fig, ax = plt.subplots(figsize=(8.0, 4.0), layout="constrained")
    limit = np.nanmax(np.abs(phase.to_numpy())) or 1.0
    image = ax.imshow(phase.to_numpy(), aspect="auto", cmap="coolwarm", vmin=-limit, vmax=limit)
    ax.set_yticks(range(len(phase.index)), phase.index)
    ax.set_xticks(range(len(phase.columns)), [f"{f:.2f}" for f in phase.columns])
    ax.set_xlabel("target frequency [Hz]")
    fig.colorbar(image, ax=ax, label="elasticity of |relative phase|")
    ax.set_title("Local sensitivity of the relative phase (d ln phase / d ln p)", loc="left")
    save(fig, out / "sensitivity_local.png")
    return table




# -- local sensitivities ------------------------------------------------------------------------
def local_sensitivities(loop: ClosedLoop, protocol, gains: Gains = DEFAULT_GAINS) -> pd.DataFrame:
    """d(metric)/d(parameter) per step for the relative phase and the joint amplitudes.

    The trajectory's sensitivity to the eight parameters comes from CasADi's exact derivatives
    of one RK4 step (10 ms, the fit's discretisation), chained along the record,
    S_{i+1} = A_i S_i + B_i. The metrics are differentiated analytically: the Hilbert phase by
    d angle(h) = Im(conj(h) dh) / |h|^2 with dh the analytic signal of dx (the transform is
    linear), the peak-to-peak amplitudes at their per-period extremes (envelope theorem).
    The start posture is held fixed (a finite difference that re-solves it differs by under
    1 % for the stiffness and not at all for kd or damping; tested). Columns: frequency_hz,
    metric, parameter, value, derivative (per SI unit of the parameter), elasticity (relative
    change of the metric per relative change of the parameter).

    Parameters
    ----------
    loop : ClosedLoop
        The loop to differentiate (a smooth saturation, ``sharpness``, keeps it differentiable).
    protocol : Protocol
        A stepped protocol (the metrics are per step).
    gains : Gains, optional
        The point of the derivatives, default ``DEFAULT_GAINS``.

    Returns
    -------
    pandas.DataFrame
        Long format, a row per (step, metric, parameter): frequency_hz, metric
        (``relative_phase_deg``, ``ankle_ptp_deg``, ``hip_ptp_deg``), parameter, value [deg],
        derivative [deg per SI unit of the parameter], elasticity (NaN where the value is 0).
    """
    from dipfit.controller import GAIN_NAMES
    from dipfit.fitting.nlp import blocks, chain, interval_blocks
    from dipfit.metrics import analytic_signal, relative_phase, whole_periods

    sim = Simulation(loop, protocol, gains=gains, substeps=1)  # one RK4 step per sample, as in the fit
    dt, stages, n = sim.dt, sim.stages, sim.n  # stages (n, 12): the target at t, t + dt/2, t + dt
    p_ref = tuple(gains.to_vector())  # scaled parameters of 1 at the point of the sensitivities
    s = np.ones(8)
    phi, _ = blocks(loop, dt, p_ref)
    x0 = sim.initial_state(gains)
    states = np.hstack([x0[:, None], np.array(phi.mapaccum(n - 1)(x0, stages[:-1].T, s))])
    jac_blocks = interval_blocks(loop, dt, p_ref, states, stages[:-1], np.tile(s[:, None], (1, n - 1)))
    # d q / d s along the record; x0 does not depend on s here (fixed start)
    sens = chain(jac_blocks, np.zeros(n - 1, int), 1, with_x0=False)
    sens = sens / np.asarray(p_ref)  # per SI unit of each parameter
    q = states[0:2].T
    labels = sim.protocol.step_labels(np.arange(n) * dt)
    phase = sim.protocol.phase(np.arange(n) * dt)
    h_ankle, h_hip = analytic_signal(q[:, 0] - q[:, 0].mean()), analytic_signal(q[:, 1] - q[:, 1].mean())
    phi_rel = relative_phase(q[:, 0], q[:, 1])
    rows = []
    d_phase = np.zeros((n, 8))
    for k in range(8):
        da, dh = sens[:, 0, k], sens[:, 1, k]
        dh_ankle, dh_hip = analytic_signal(da - da.mean()), analytic_signal(dh - dh.mean())
        d_angle = (np.imag(np.conj(h_ankle) * dh_ankle) / np.abs(h_ankle) ** 2
                   - np.imag(np.conj(h_hip) * dh_hip) / np.abs(h_hip) ** 2)
        d_phase[:, k] = np.sign(phi_rel) * np.degrees(d_angle)
    for frequency in pd.unique(labels[np.isfinite(labels)]):
        sel = np.flatnonzero(labels == frequency)
        cycle, keep = whole_periods(phase[sel] - phase[sel][0])
        idx, cyc = sel[keep], cycle[keep]
        metrics = {"relative_phase_deg": (float(np.mean(np.abs(phi_rel[idx]))), d_phase[idx].mean(axis=0))}
        for joint, j in (("ankle", 0), ("hip", 1)):
            highs = [idx[cyc == c][np.argmax(q[idx[cyc == c], j])] for c in np.unique(cyc)]
            lows = [idx[cyc == c][np.argmin(q[idx[cyc == c], j])] for c in np.unique(cyc)]
            value = np.degrees(np.mean(q[highs, j]) - np.mean(q[lows, j]))
            derivative = np.degrees(sens[highs, j, :].mean(axis=0) - sens[lows, j, :].mean(axis=0))
            metrics[f"{joint}_ptp_deg"] = (float(value), derivative)
        for metric, (value, derivative) in metrics.items():
            for k, name in enumerate(GAIN_NAMES):
                p = gains.to_vector()[k]
                rows.append({"frequency_hz": float(frequency), "metric": metric, "parameter": name, "value": value,
                             "derivative": float(derivative[k]),
                             "elasticity": float(derivative[k] * p / value) if value else np.nan})
    return pd.DataFrame(rows)
