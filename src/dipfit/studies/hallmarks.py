"""The hallmarks of coordination dynamics in the noisy model: fluctuations, relaxation, switching, multistability.

Bardy, Oullier, Bootsma & Stoffregen (2002, JEP:HPP 28:499-514) found in people tracking a target
with the head the signatures coordination dynamics predicts of a phase transition: besides the
transition itself and hysteresis, multistability, critical fluctuations (the relative phase's
variability rising before the switch) and critical slowing down (slower recovery of the pattern
after a perturbation near the switch). The deterministic model can show only the first two. With
motor noise ([`MotorNoise`][dipfit.noise.MotorNoise]) and ensembles of trials
([`simulate_ensemble`][dipfit.ensemble.simulate_ensemble]) this study measures the other ones on
each body with the estimators of [`dipfit.metrics`][dipfit.metrics] (validated on an
Ornstein-Uhlenbeck phase and the noisy HKB model, tests/test_hallmarks.py):

- **fluctuations** (``hallmarks_fluctuations.csv``): the paper's stepped protocol, per step the SD
  across cycles of the per-cycle relative phase (mean over the trials and its SE);
- **relaxation** (``hallmarks_relaxation.csv``): at each test frequency, a hip torque pulse
  (``PULSE_FRACTION`` of m g h for ``PULSE_S``) at the target's phase ``PULSE_PHASE_DEG`` of a cycle,
  and the relaxation time of |relative phase of the perturbed trial - of the same trial
  unperturbed| (the two share their noise, so the difference is the response to the pulse);
- **switching** (``hallmarks_switching.csv``): chirps up and down at several rates, per trial the
  frequency at which the per-cycle |relative phase| crosses 90 deg and how long the switch takes
  (45 to 135 deg);
- **multistability** (``hallmarks_multistability.csv``): at each test frequency, trials started in
  in-phase (after a step at 0.2 Hz) and in anti-phase (after one at 0.6 Hz), and the share of each
  whose mode persisted through the test step (every cycle after its first within 45 deg of it).

``hallmarks.csv`` says per body and hallmark whether the model shows it, with the numbers, and
``hallmarks.png`` draws the four measurements. ``dipfit study hallmarks`` runs it.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit.analysis import chirp_transition
from dipfit.controller import ClosedLoop
from dipfit.ensemble import simulate_ensemble
from dipfit.io.files import write_table
from dipfit.metrics import (
    cycle_phases,
    persistence,
    phase_fluctuations,
    relative_phase,
    relaxation_time,
    switching_time,
)
from dipfit.model import DIP
from dipfit.noise import MotorNoise
from dipfit.parallel import check_scheduler, run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import chirp, stepped
from dipfit.simulation import simulate
from dipfit.studies.bodies import PANEL, BodySpec

__all__ = ["HALLMARK_BODIES", "NOISE", "PULSE_FRACTION", "PULSE_PHASE_DEG", "PULSE_S", "study_hallmarks"]

#: The paper's subject and two bodies of the panel far from it (50 kg, 1.55 m, 0.16 m feet; 100 kg,
#: 1.95 m, 0.28 m feet).
HALLMARK_BODIES = (PANEL[0], PANEL[1], PANEL[2])
#: The study's default noise: Ornstein-Uhlenbeck torque at both joints of SD 0.2 % of m g h (1.4 N m
#: on the paper's subject) and correlation time 0.1 s. At 0.5 % (3.6 N m) 2 of 20 trials of the
#: stepped protocol fell at 0.30 Hz, at 0.2 % none did.
NOISE = MotorNoise.coloured(0.002, 0.1)
#: The relaxation's perturbation: a hip torque pulse of 5 % of m g h (36 N m on the paper's subject),
#: forward, for 0.2 s, starting at the target's phase 90 deg (its forward extreme) of the sixth cycle.
PULSE_FRACTION = 0.05
PULSE_S = 0.2
PULSE_PHASE_DEG = 90.0


@lru_cache(maxsize=8)
def _loop(spec: BodySpec) -> ClosedLoop:
    """The body's default loop, one per process (its compiled integrators are cached with it)."""
    return ClosedLoop(DIP(spec.body()))


def _mode(phase_deg: float, sd_deg: float = 0.0) -> str:
    """A step's mode: in-phase under 45 deg, anti-phase over 135 deg, steadily (SD across cycles
    under 30 deg, as the bodies study reads a step); otherwise the step that switches."""
    if not sd_deg < 30:
        return "switching"
    return "in-phase" if phase_deg < 45 else "anti-phase" if phase_deg > 135 else "switching"


def _fluctuations(spec: BodySpec, noise: MotorNoise, n: int, seed: int, threads, quick: bool) -> list[dict]:
    loop = _loop(spec)
    protocol = stepped((0.15, 0.25, 0.5), periods=6) if quick else stepped()
    ens = simulate_ensemble(loop, protocol, noise=noise, n=n, seed=seed, jobs=threads)
    det = simulate(loop, protocol)
    phi = ens.relative_phase()
    per = [phase_fluctuations(ens.time, phi[i], ens.phase, ens.step) for i in np.flatnonzero(~ens.fell)]
    det_per = phase_fluctuations(det.time, relative_phase(det.q[:, 0], det.q[:, 1]), det.phase, det.step)
    frequencies = det_per["frequency_hz"]
    sd = np.array([p["sd_deg"] for p in per]) if per else np.full((1, frequencies.size), np.nan)
    phase = np.array([p["phase_deg"] for p in per]) if per else np.full((1, frequencies.size), np.nan)
    rows = []
    for k, f in enumerate(frequencies):
        rows.append({"body": spec.name, "frequency_hz": float(f), "phase_deg": float(np.nanmean(phase[:, k])),
                     "mode": _mode(float(np.nanmean(phase[:, k])), float(np.nanmean(sd[:, k]))),
                     "sd_deg": float(np.nanmean(sd[:, k])),
                     "sd_se_deg": float(np.nanstd(sd[:, k], ddof=1) / np.sqrt(max(1, np.isfinite(sd[:, k]).sum())))
                     if sd.shape[0] > 1 else float("nan"),
                     "sd_deterministic_deg": float(det_per["sd_deg"][k]), "trials": len(per),
                     "fell": int(ens.fell.sum())})
    return rows


def _relaxation(spec: BodySpec, frequency: float, noise: MotorNoise, n: int, seed: int, threads,
                quick: bool) -> list[dict]:
    loop = _loop(spec)
    settle = 4 if quick else 6
    protocol = stepped([frequency], periods=settle + (4 if quick else 6))
    start = (settle - 1 + PULSE_PHASE_DEG / 360) / frequency
    torque = PULSE_FRACTION * MotorNoise.scale(loop.dip.body, loop.dip.gravity)

    def pulse(t):
        out = np.zeros((t.size, 2))
        out[(t >= start) & (t < start + PULSE_S), 1] = torque
        return out

    calm = simulate_ensemble(loop, protocol, noise=noise, n=n, seed=seed, jobs=threads)
    kicked = simulate_ensemble(loop, protocol, noise=noise, n=n, seed=seed, jobs=threads, torque=pulse)
    phi_calm, phi_kicked = calm.relative_phase(), kicked.relative_phase()
    deviation = np.abs(np.degrees(np.angle(np.exp(1j * np.radians(phi_kicked - phi_calm)))))
    end = start + PULSE_S
    fit = relaxation_time(calm.time, deviation, start=end, window=min(4 / frequency, calm.time[-1] - end - 1.0))
    upright = ~(calm.fell | kicked.fell)
    after = calm.time >= end
    return [{"body": spec.name, "frequency_hz": frequency,
             "phase_deg": float(np.nanmean(np.abs(phi_calm[upright][:, after]))) if upright.any() else float("nan"),
             "relaxation_s": fit.time, "relaxation_se_s": fit.time_se, "relaxation_cycles": fit.time * frequency,
             "peak_deviation_deg": float(np.nanmax(np.nanmean(deviation[upright], axis=0)[after]))
             if upright.any() else float("nan"),
             "fit": fit.message, "trials": int(upright.sum()), "fell": int((calm.fell | kicked.fell).sum())}]


def _switching(spec: BodySpec, duration: float, direction: str, noise: MotorNoise, n: int, seed: int,
               threads) -> list[dict]:
    loop = _loop(spec)
    protocol = chirp(direction, duration=duration)
    det = simulate(loop, protocol)
    ens = simulate_ensemble(loop, protocol, noise=noise, n=n, seed=seed, jobs=threads)
    phi = ens.relative_phase()
    found = []
    for i in np.flatnonzero(~ens.fell):
        cycles = cycle_phases(ens.time, phi[i], ens.phase)
        switch = switching_time(cycles["time_s"], np.abs(cycles["phase_deg"]),
                                np.interp(cycles["time_s"], ens.time, ens.frequency))
        if switch.time is not None:
            found.append((switch.frequency, switch.duration if switch.duration is not None else np.nan))
    values = np.array(found, dtype=float).reshape(-1, 2)
    low, high = protocol.frequencies
    return [{"body": spec.name, "direction": direction, "duration_s": duration,
             "rate_hz_per_s": (high - low) / duration,
             "switch_hz": float(np.mean(values[:, 0])) if len(found) else float("nan"),
             "switch_sd_hz": float(np.std(values[:, 0], ddof=1)) if len(found) > 1 else float("nan"),
             "switch_duration_s": float(np.nanmean(values[:, 1])) if len(found) else float("nan"),
             "switch_duration_sd_s": float(np.nanstd(values[:, 1], ddof=1)) if len(found) > 1 else float("nan"),
             "switched": len(found), "trials": int((~ens.fell).sum()), "fell": int(ens.fell.sum()),
             "deterministic_hz": None if det.fell else chirp_transition(det)}]


def _multistability(spec: BodySpec, frequency: float, start: str, noise: MotorNoise, n: int, seed: int, threads,
                    quick: bool) -> list[dict]:
    loop = _loop(spec)
    before = 0.2 if start == "in-phase" else 0.6
    protocol = stepped([before, frequency], periods=6 if quick else 12)
    target = 0.0 if start == "in-phase" else 180.0
    det = simulate(loop, protocol)
    ens = simulate_ensemble(loop, protocol, noise=noise, n=n, seed=seed, jobs=threads)

    def kept(time, phi, phase, step) -> bool | None:
        test = step == frequency
        cycles = cycle_phases(time[test], phi[test], phase[test] - phase[test][0])
        values = np.abs(cycles["phase_deg"][cycles["cycle"] >= 1])
        return bool(persistence(values, target)[0]) if values.size else None

    phi = ens.relative_phase()
    persisted = [kept(ens.time, phi[i], ens.phase, ens.step) for i in np.flatnonzero(~ens.fell)]
    persisted = [p for p in persisted if p is not None]
    det_kept = None if det.fell else kept(det.time, relative_phase(det.q[:, 0], det.q[:, 1]), det.phase, det.step)
    return [{"body": spec.name, "frequency_hz": frequency, "start": start,
             "persisted": float(np.mean(persisted)) if persisted else float("nan"), "trials": len(persisted),
             "fell": int(ens.fell.sum()), "deterministic_persisted": det_kept}]


def _task(kind: str, spec: BodySpec, args: tuple, noise: MotorNoise, n: int, seed: int, threads, quick: bool):
    """One measurement, by name (a module-level function: joblib and Dask workers import it)."""
    if kind == "fluctuations":
        return kind, _fluctuations(spec, noise, n, seed, threads, quick)
    if kind == "relaxation":
        return kind, _relaxation(spec, *args, noise, n, seed, threads, quick)
    if kind == "switching":
        return kind, _switching(spec, *args, noise, n, seed, threads)
    return kind, _multistability(spec, *args, noise, n, seed, threads, quick)


def _grid(quick: bool) -> dict:
    if quick:
        return {"trials": 4, "relaxation": (0.2, 0.5), "chirps": (100.0,), "multistability": (0.3,)}
    return {"trials": 40, "relaxation": (0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6), "chirps": (100.0, 200.0, 400.0),
            "multistability": (0.22, 0.25, 0.28, 0.31, 0.34, 0.37, 0.40)}


def _summary(tables: dict[str, pd.DataFrame], bodies) -> pd.DataFrame:
    """Per body and hallmark: whether the model shows it, and the numbers that say so."""
    rows = []
    for spec in bodies:
        fl = tables["fluctuations"].query("body == @spec.name")
        in_phase = fl[fl["mode"] == "in-phase"]
        anti = fl[fl["mode"] == "anti-phase"]
        first_anti = anti.frequency_hz.min() if len(anti) else np.inf
        before = in_phase[in_phase.frequency_hz < first_anti]
        if len(before) >= 2:
            a, b = before.iloc[0], before.iloc[-1]
            ratio = b.sd_deg / a.sd_deg
            se = np.hypot(a.sd_se_deg, b.sd_se_deg)
            shown = bool(ratio > 1.5 and b.sd_deg - a.sd_deg > 3 * se)
            text = (f"in-phase SD across cycles {a.sd_deg:.2f} +- {a.sd_se_deg:.2f} deg at {a.frequency_hz:.2f} Hz, "
                    f"{b.sd_deg:.2f} +- {b.sd_se_deg:.2f} deg at {b.frequency_hz:.2f} Hz (x{ratio:.1f}); anti-phase "
                    + (f"{anti.sd_deg.iloc[0]:.2f} deg at {anti.frequency_hz.iloc[0]:.2f} Hz" if len(anti) else "none"))
        else:
            shown, text = False, "fewer than two in-phase steps before the transition"
        rows.append({"body": spec.name, "hallmark": "critical fluctuations", "shown": shown, "evidence": text})

        rx = tables["relaxation"].query("body == @spec.name")
        rx_in = rx[rx.phase_deg < 45].sort_values("frequency_hz")
        rx_anti = rx[rx.phase_deg > 135].sort_values("frequency_hz")
        if len(rx_in) >= 2:
            a, b = rx_in.iloc[0], rx_in.iloc[-1]
            ratio = b.relaxation_s / a.relaxation_s
            shown = bool(ratio > 1.5)
            text = (f"in-phase relaxation {a.relaxation_s:.2f} s at {a.frequency_hz:.2f} Hz, {b.relaxation_s:.2f} s at "
                    f"{b.frequency_hz:.2f} Hz (x{ratio:.1f}); anti-phase "
                    + (", ".join(f"{r.relaxation_s:.2f} s at {r.frequency_hz:.2f} Hz" for r in rx_anti.itertuples())
                       if len(rx_anti) else "none"))
        else:
            shown, text = False, "fewer than two in-phase test frequencies"
        rows.append({"body": spec.name, "hallmark": "critical slowing down", "shown": shown, "evidence": text})

        sw = tables["switching"].query("body == @spec.name").sort_values("duration_s")
        up, down = sw[sw.direction == "up"], sw[sw.direction == "down"]
        text = "; ".join(f"{r.direction} {r.duration_s:.0f} s: {r.switch_hz:.3f} +- {r.switch_sd_hz:.3f} Hz, "
                         f"switch {r.switch_duration_s:.1f} s ({r.switched}/{r.trials} switched)"
                         for r in sw.itertuples())
        rows.append({"body": spec.name, "hallmark": "switching against sweep rate",
                     "shown": bool(len(up) and up.switched.min() > 0), "evidence": text})
        widths = [(u.duration_s, u.switch_hz - d.switch_hz) for u in up.itertuples() for d in down.itertuples()
                  if d.duration_s == u.duration_s and np.isfinite(u.switch_hz) and np.isfinite(d.switch_hz)]
        rows.append({"body": spec.name, "hallmark": "hysteresis", "shown": bool(widths and widths[-1][1] > 0),
                     "evidence": "; ".join(f"{w:.3f} Hz up - down at {d:.0f} s" for d, w in widths) or
                                 "the down chirps did not switch back"})

        ms = tables["multistability"].query("body == @spec.name")
        both = [f for f, g in ms.groupby("frequency_hz") if len(g) == 2 and (g.persisted >= 0.9).all()]
        text = "; ".join(f"{f:.2f} Hz: in-phase {g[g.start == 'in-phase'].persisted.iloc[0]:.0%}, anti-phase "
                         f"{g[g.start == 'anti-phase'].persisted.iloc[0]:.0%} persisted"
                         for f, g in ms.groupby("frequency_hz") if len(g) == 2)
        rows.append({"body": spec.name, "hallmark": "multistability", "shown": bool(both),
                     "evidence": (f"both modes persist (>= 90 % of trials) at "
                                  f"{', '.join(f'{f:.2f}' for f in both)} Hz; "
                                  if both else "no frequency where both modes persist; ") + text})
    return pd.DataFrame(rows)


def _figure(tables: dict[str, pd.DataFrame], noise_words: str):
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
    fl, rx, sw, ms = (tables[k] for k in ("fluctuations", "relaxation", "switching", "multistability"))
    colours = {}
    for name, group in fl.groupby("body", sort=False):
        line, = axes[0, 0].plot(group.frequency_hz, group.sd_deg, "o-", ms=3, label=name)
        colours[name] = line.get_color()
        switching = group[group["mode"] == "switching"]
        axes[0, 0].plot(switching.frequency_hz, switching.sd_deg, "x", color=line.get_color(), ms=7)
    axes[0, 0].set_yscale("log")
    axes[0, 0].set(xlabel="target frequency [Hz]", ylabel="SD across cycles of the relative phase [deg]",
                   title="(a) fluctuations per step (x: the step that switches)")
    for name, group in rx.groupby("body", sort=False):
        axes[0, 1].errorbar(group.frequency_hz, group.relaxation_s, yerr=group.relaxation_se_s, fmt="-", lw=1,
                            color=colours.get(name), label=name)
        anti = group.phase_deg > 90
        axes[0, 1].plot(group.frequency_hz[~anti], group.relaxation_s[~anti], "o", ms=4, color=colours.get(name))
        axes[0, 1].plot(group.frequency_hz[anti], group.relaxation_s[anti], "o", ms=4, mfc="white",
                        color=colours.get(name))
    axes[0, 1].set(xlabel="target frequency [Hz]", ylabel="relaxation time after a hip pulse [s]",
                   title="(b) relaxation of the relative phase (open: anti-phase)")
    for (name, direction), group in sw.groupby(["body", "direction"], sort=False):
        axes[1, 0].errorbar(group.rate_hz_per_s.abs() * 1000, group.switch_hz, yerr=group.switch_sd_hz,
                            fmt="o-" if direction == "up" else "s--", ms=4, color=colours.get(name),
                            label=f"{name}, {direction}")
    axes[1, 0].set(xlabel="chirp rate |df/dt| [mHz/s]", ylabel="switching frequency [Hz] (SD across trials)",
                   title="(c) switching on chirps of different rates (up: solid, down: dashed)")
    for (name, start), group in ms.groupby(["body", "start"], sort=False):
        axes[1, 1].plot(group.frequency_hz, 100 * group.persisted, "o-" if start == "in-phase" else "s--", ms=4,
                        color=colours.get(name), label=f"{name}, from {start}")
    axes[1, 1].set(xlabel="test frequency [Hz]", ylabel="trials whose mode persisted [%]",
                   title="(d) multistability: each mode started at the test frequency")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Hallmarks of coordination dynamics in the model, {noise_words}", x=0.01, ha="left")
    return fig


def study_hallmarks(out: str | Path, *, quick: bool = False, jobs: int = 1, scheduler: str | None = None,
                    noise: MotorNoise | None = None, trials: int | None = None, seed: int = 0,
                    bodies=None, progress: Progress | None = None) -> pd.DataFrame:
    """Critical fluctuations, relaxation, switching and multistability of the noisy model, body by body.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for ``hallmarks.csv``, ``hallmarks_fluctuations.csv``,
        ``hallmarks_relaxation.csv``, ``hallmarks_switching.csv``,
        ``hallmarks_multistability.csv`` and ``hallmarks.png``.
    quick : bool, optional
        4 trials, short protocols, one chirp rate and one test frequency (for the suite).
    jobs : int, optional
        joblib worker processes (or the workers of ``scheduler="local"``), default 1: in this
        process, each ensemble on threads over every core.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"``; None (default) uses joblib.
    noise : MotorNoise, optional
        Default ``NOISE`` (SD 0.2 % of m g h, 0.1 s).
    trials : int, optional
        Trials per ensemble (default 40; 4 with ``quick``).
    seed : int, optional
        Seed of every ensemble (default 0).
    bodies : sequence of BodySpec, optional
        Default ``HALLMARK_BODIES``.
    progress : Progress, optional
        ``progress(done, total, message)`` after each measurement.

    Returns
    -------
    pandas.DataFrame
        ``hallmarks.csv``: a row per body and hallmark (body, hallmark, shown, evidence).

    Raises
    ------
    CommandError
        If ``scheduler`` is not a scheduler address.
    SchedulerError
        If a worker dies or the scheduler is lost.
    """
    check_scheduler(scheduler)  # before anything runs: a wrong address costs nothing
    progress = progress or lines()
    out = Path(out)
    noise = NOISE if noise is None else noise
    bodies = tuple(HALLMARK_BODIES[:1] if quick else HALLMARK_BODIES) if bodies is None else tuple(bodies)
    grid = _grid(quick)
    n = grid["trials"] if trials is None else int(trials)
    threads = None if jobs == 1 and scheduler is None else 1  # the threads of one process, or its workers'
    tasks = []
    for spec in bodies:
        tasks.append(("fluctuations", spec, ()))
        tasks += [("relaxation", spec, (f,)) for f in grid["relaxation"]]
        tasks += [("switching", spec, (d, direction)) for d in grid["chirps"] for direction in ("up", "down")]
        tasks += [("multistability", spec, (f, start)) for f in grid["multistability"]
                  for start in ("in-phase", "anti-phase")]
    progress(0, len(tasks), f"{len(bodies)} bodies, {n} trials per ensemble, noise {noise.describe()}")

    def done(k: int, result) -> None:
        kind, spec, args = tasks[k]
        progress(k + 1, len(tasks), f"{spec.name}: {kind} {' '.join(str(a) for a in args)}".strip())

    results = run_tasks(_task, [(kind, spec, args, noise, n, seed, threads, quick) for kind, spec, args in tasks],
                        jobs=jobs, scheduler=scheduler, on_result=done)
    tables = {kind: pd.DataFrame([row for k, rows in results if k == kind for row in rows])
              for kind in ("fluctuations", "relaxation", "switching", "multistability")}
    for kind, table in tables.items():
        write_table(table, out / f"hallmarks_{kind}.csv")
    summary = _summary(tables, bodies)
    write_table(summary, out / "hallmarks.csv")
    sd = noise.torque_sd(bodies[0].body())
    words = (f"torque noise SD {sd[0]:.2g} N m on the {bodies[0].name}, {noise.correlation_time:g} s"
             if noise.correlation_time else f"white torque noise of intensity {noise.intensity[0]:g} s^1/2 m g h")
    save(_figure(tables, f"{n} trials per point, {words}"), out / "hallmarks.png")
    return summary
