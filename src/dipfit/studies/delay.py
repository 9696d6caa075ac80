"""The paper's claims under a sensorimotor delay, and the largest delay each body tolerates.

Every claim of ``CLAIMS`` (dipfit.studies.bodies) is rechecked with the controller fed the
body's state of 0, 50, 100 and 150 ms ago (``ClosedLoop(delay=...)``) on the paper's subject and
two other bodies of the panel. Two limits are measured per body:

- the critical delay of the upright loop
  ([`ClosedLoop.critical_delay`][dipfit.controller.loop.ClosedLoop.critical_delay], from the
  linearised loop's characteristic equation), checked by simulation: a small lean
  decays at 0.95 of it and grows at 1.05;
- the largest delay the stepped protocol survives with the saturation and the take-over, by
  bisection on simulations (sampled at 1 kHz so that delays of a few ms can be given), beside the
  critical delay of the hip alone ([`hip_critical_delay`][dipfit.studies.delay.hip_critical_delay]),
  which the take-over's hip mode meets.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit.controller import ClosedLoop
from dipfit.io.files import write_table
from dipfit.model import DIP
from dipfit.parallel import run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import stepped
from dipfit.simulation import simulate
from dipfit.studies.bodies import CLAIMS, PANEL, BodySpec, evaluate_body

__all__ = ["DELAYS", "delay_limits", "hip_critical_delay", "study_delay"]

#: The delays the claims are rechecked at [s]: physiological loops have 0.1-0.2 s (Peterka 2002).
DELAYS = (0.0, 0.05, 0.10, 0.15)


def hip_critical_delay(loop: ClosedLoop) -> tuple[float, float]:
    """(critical delay [s], frequency [Hz]) of the hip alone, the legs held, under its own gains.

    Once the ankle saturates, the take-over hands the head task to the hip: the trunk then
    follows the hip's PD about its own joint. With the legs held, about upright:
    ``I s^2 + d s + k + G + exp(-s tau) (kd s + kp) = 0`` (I = M0[1, 1] the trunk's inertia
    about the hip, G = G0[1, 1] its gravity stiffness, k and d the passive hip's stiffness and
    damping, kp and kd the hip's gains on the delayed state). At ``s = i w`` the moduli balance,
    ``|-I w^2 + i d w + k + G| = |kp + i kd w|``, which gives ``w`` (Brent's method, the
    smallest root), and the phases give ``tau``.

    Parameters
    ----------
    loop : ClosedLoop
        The loop (its body and gains).

    Returns
    -------
    (float, float)
        The critical delay [s] and the frequency [Hz] at which the trunk starts to oscillate
        (``inf`` and NaN when no delay destabilises it).
    """
    from scipy.optimize import brentq

    lin, g = loop.dip.linearization, loop.gains
    inertia, gravity = lin.M0[1, 1], lin.G0[1, 1]

    def body(w):
        return -inertia * w**2 + 1j * g.damping[1] * w + g.stiffness[1] + gravity

    def gap(w):
        return abs(body(w)) - abs(g.kp[1] + 1j * g.kd[1] * w)

    grid = np.geomspace(0.01, 2 * np.pi * 200, 20000)
    values = np.array([gap(w) for w in grid])
    change = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))
    if not change.size:
        return float("inf"), float("nan")
    w = brentq(gap, grid[change[0]], grid[change[0] + 1], xtol=1e-14)
    tau = np.mod(-np.angle(-body(w) / (g.kp[1] + 1j * g.kd[1] * w)), 2 * np.pi) / w
    return float(tau), float(w / (2 * np.pi))


def delay_limits(spec: BodySpec, iterations: int = 6) -> dict:
    """The two limits of one body: the upright loop's critical delay (checked by simulation) and
    the largest delay the stepped protocol survives with the take-over (bisection).

    Parameters
    ----------
    spec : BodySpec
        The body.
    iterations : int
        Bisection steps (each halves the bracket, which runs from 0 to twice the hip's own
        critical delay, or from there to the upright loop's where the run survives it).

    Returns
    -------
    dict
        body, critical_delay_s, onset_frequency_hz, decays_below (a lean of 2 mrad at 0.95 of
        the critical delay, the saturation off, sways less at 14-18 s than at 4-8 s), grows_above
        (at 1.05 it sways more),
        hip_critical_delay_s and hip_onset_frequency_hz
        ([`hip_critical_delay`][dipfit.studies.delay.hip_critical_delay]), and
        stepped_survives_up_to_s and stepped_falls_at_s (the bisection's bracket).
    """
    dip = DIP(spec.body())
    loop = ClosedLoop(dip)
    crossings = loop.delay_crossings()
    critical, onset = crossings[0] if crossings else (float("inf"), float("nan"))
    head = float(dip.head_position(np.zeros(2)))
    still = stepped([0.05], periods=1, amplitude=1e-9, offset=head)  # 20 s of a target standing still
    sway = {}
    for share in (0.95, 1.05):
        run = simulate(loop.variant(saturation=False, delay=share * critical), still, q0=[0.002, 0.0])
        ankle, t = np.abs(run.q[:, 0]), run.time
        # The envelope from 4-8 s (the lean's faster modes gone) to 14-18 s.
        sway[share] = run.fell or ankle[(t >= 14) & (t < 18)].max() > ankle[(t >= 4) & (t < 8)].max()
    hip, hip_onset = hip_critical_delay(loop)

    def survives(delay: float) -> bool:
        return simulate(loop.variant(delay=delay), stepped(), sample_rate=1000.0, substeps=1).success

    # The bracket: from no delay to twice the hip's own limit (the take-over's hip mode), or to
    # the upright loop's where the stepped run survives that.
    low, high = 0.0, min(critical, 2 * hip)
    if high < critical and survives(high):
        low, high = high, critical
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if survives(middle) else (low, middle)
    return {"body": spec.name, "critical_delay_s": critical, "onset_frequency_hz": onset,
            "decays_below": not sway[0.95], "grows_above": bool(sway[1.05]),
            "hip_critical_delay_s": hip, "hip_onset_frequency_hz": hip_onset,
            "stepped_survives_up_to_s": low, "stepped_falls_at_s": high}


def _claims_at(spec: BodySpec, delay: float) -> tuple[dict, pd.DataFrame]:
    window = (0.35, 0.60) if spec.name == "paper subject" else (0.30, 0.60)
    row, steps = evaluate_body(spec.body(), transition_range=window, strict=False, delay=delay)
    return {"body": spec.name, "delay_s": delay, **row}, steps.assign(body=spec.name, delay_s=delay)


def study_delay(out: str | Path, *, quick: bool = False, jobs: int = 1, scheduler: str | None = None,
                progress: Progress | None = None) -> pd.DataFrame:
    """The claims at each delay of ``DELAYS`` and the limits of each body.

    Writes ``delay.csv`` (a row per body and delay: the measurements and claims of
    [`evaluate_body`][dipfit.studies.bodies.evaluate_body]), ``delay_steps.csv`` (the per-step
    metrics of every run), ``delay_limits.csv`` ([`delay_limits`][dipfit.studies.delay.delay_limits]
    per body) and ``delay.png``; returns the first table.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for the tables and the figure.
    quick : bool, optional
        The paper's subject alone, delays 0 and 50 ms, three bisection steps. Default False: the
        first three bodies of the panel.
    jobs : int, optional
        joblib worker processes (default 1: in this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"``.
    progress : Progress, optional
        ``progress(done, total, message)``; default one printed line per call.

    Returns
    -------
    pandas.DataFrame
        ``delay.csv``.
    """
    progress = progress or lines()
    out = Path(out)
    specs = PANEL[:1] if quick else PANEL[:3]
    delays = DELAYS[:2] if quick else DELAYS
    tasks = [(spec, delay) for spec in specs for delay in delays]
    progress(0, 0, f"{len(specs)} bodies at delays {', '.join(f'{1e3 * d:g}' for d in delays)} ms on {jobs} worker(s)")

    def done(k, result):
        row = result[0]
        failing = [c for c in CLAIMS if not row[c]]
        progress(k + 1, len(tasks) + len(specs), f"{row['body']}, {1e3 * row['delay_s']:g} ms: "
                 + ("all claims hold" if not failing else "fails " + ", ".join(failing)))

    results = run_tasks(_claims_at, tasks, jobs=jobs, scheduler=scheduler, on_result=done)
    def limited(k, r):
        progress(len(tasks) + k + 1, len(tasks) + len(specs), f"{r['body']}: critical delay "
                 f"{1e3 * r['critical_delay_s']:.1f} ms, stepped survives {1e3 * r['stepped_survives_up_to_s']:.1f} ms")

    limits = run_tasks(delay_limits, [(spec, 3 if quick else 6) for spec in specs], jobs=jobs, scheduler=scheduler,
                       on_result=limited)
    table = pd.DataFrame([row for row, _ in results])
    steps = pd.concat([s for _, s in results], ignore_index=True)
    limits = pd.DataFrame(limits)
    write_table(table, out / "delay.csv")
    write_table(steps, out / "delay_steps.csv")
    write_table(limits, out / "delay_limits.csv")
    save(_figure(table, steps, limits), out / "delay.png")
    return table


def _figure(table: pd.DataFrame, steps: pd.DataFrame, limits: pd.DataFrame):
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.5), layout="constrained")
    ax = axes[0]
    first = table.body.iloc[0]
    mine = steps[(steps.body == first) & steps.saturation]
    delays = sorted(mine.delay_s.unique())
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(delays)))
    for color, delay in zip(colors, delays, strict=True):
        part = mine[mine.delay_s == delay]
        ax.plot(part.frequency_hz, part.relative_phase_deg, "o-", ms=3, color=color, label=f"{1e3 * delay:g} ms")
        off = steps[(steps.body == first) & ~steps.saturation & (steps.delay_s == delay)]
        ax.plot(off.frequency_hz, off.relative_phase_deg, ":", color=color)
    ax.axhline(90, color="0.6", lw=0.8, ls="--")
    ax.set_ylim(-5, 185)
    ax.set_yticks([0, 45, 90, 135, 180])
    ax.set_xlabel("target frequency [Hz]")
    ax.set_ylabel("|relative phase| [deg]")
    ax.set_title(f"(a) {first}: saturation on (solid, up to a fall), off (dotted)", loc="left")
    ax.legend(title="delay", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    names = list(CLAIMS)
    rows = [(body, delay) for body in table.body.unique() for delay in sorted(table.delay_s.unique())]
    grid = np.array([[float(table[(table.body == b) & (table.delay_s == d)][c].iloc[0]) for c in names]
                     for b, d in rows])
    ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(names)), [n.replace("_", " ") for n in names], rotation=40, ha="right", fontsize=8)
    labels = []
    for b, d in rows:
        limit = limits[limits.body == b].iloc[0]
        labels.append(f"{b}, {1e3 * d:g} ms" + (f" (critical {1e3 * limit.critical_delay_s:.0f}, stepped "
                                                 f"{1e3 * limit.stepped_survives_up_to_s:.0f} ms)" if d == 0 else ""))
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.set_title("(b) claims: held (green), failed (red)", loc="left")
    return fig
