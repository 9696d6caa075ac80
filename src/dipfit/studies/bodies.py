"""The paper's claims across a panel of bodies, each with its own default gains.

The paper's model reproduces the human coordination of one typical subject (75 kg, 1.80 m,
0.20 m foot). A model of human balance should do so for people in general: this study runs
every body of ``PANEL`` (or any body) on the stepped protocol, extended to 0.9 Hz, and on
both chirps, with and without the saturation, and checks each claim of the paper
(``CLAIMS``). It also checks that the strict readings of the paper still fall for each body
(docs/controller.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit.analysis import chirp_transition, simulation_steps
from dipfit.anthropometrics import Body
from dipfit.controller import ClosedLoop
from dipfit.io.files import write_table
from dipfit.metrics import transition_frequency
from dipfit.model import DIP
from dipfit.parallel import run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import PAPER_FREQUENCIES, chirp, stepped
from dipfit.simulation import simulate

__all__ = ["CLAIMS", "EXTENDED_FREQUENCIES", "PANEL", "BodySpec", "evaluate_body", "study_bodies"]

#: The paper's frequency steps extended to 0.9 Hz, so that the loop without the saturation has
#: room to switch (the paper: about 0.6 Hz, Fig. 12).
EXTENDED_FREQUENCIES = PAPER_FREQUENCIES + (0.70, 0.75, 0.80, 0.85, 0.90)

#: Each claim by its column in the study's table, with its source in the paper.
CLAIMS = {
    "upright": "never falls: stepped protocol and both chirps, with and without the saturation",
    "in_phase_low": "|relative phase| < 20 deg at every step up to 0.25 Hz, saturation on (Fig. 6a)",
    "anti_phase_high": "|relative phase| > 150 deg at every step from 0.60 Hz, saturation on (Fig. 6a)",
    "transition_in_range": "stepped transition within 0.30-0.60 Hz, saturation on (humans about 0.4 Hz, "
                           "the paper's model 0.5 Hz; 0.35-0.60 Hz for the paper's subject)",
    "later_without_saturation": "without the saturation the loop still switches, later (Figs. 10 and 12)",
    "cop_inside": "the CoP stays inside the base of support, saturation on (Fig. 10c)",
    "hysteresis": "up-chirp minus down-chirp transition at least 0.03 Hz (Fig. 13)",
    "torque_pattern": "ankle torque amplitude above the hip's at every in-phase step (|phase| < 45 deg), "
                      "below it at every anti-phase step (> 135 deg), steps that switch mode aside (Fig. 6c)",
    "amplitude_pattern": "hip amplitude above the ankle's at every anti-phase step (Fig. 6b)",
}


@dataclass(frozen=True)
class BodySpec:
    """A named subject built from the anthropometric tables."""

    name: str
    mass: float
    """Body mass [kg]."""
    height: float
    """Stature [m]."""
    foot_length: float
    """Foot length [m]."""
    table: str = "winter"
    """``winter``, ``deleva`` or ``deleva-female``."""

    @property
    def sex(self) -> str:
        """``"female"`` for the ``deleva-female`` table, else ``"male"``."""
        return "female" if self.table == "deleva-female" else "male"

    def body(self) -> Body:
        """The subject built from the tables.

        Returns
        -------
        Body
            ``Body.from_anthropometrics(mass, height, foot_length=foot_length, table=table)``.
        """
        return Body.from_anthropometrics(self.mass, self.height, foot_length=self.foot_length, table=self.table)


#: Ten bodies spanning 50-100 kg, 1.55-1.95 m and feet of 0.16-0.28 m, both tables, female and
#: male; the first is the paper's subject, the fourth the 95 kg subject whose hysteresis the
#: release rule of dipfit 0.1 reversed.
PANEL = (
    BodySpec("paper subject", 75.0, 1.80, 0.20, "winter"),
    BodySpec("small, small feet", 50.0, 1.55, 0.16, "deleva-female"),
    BodySpec("large", 100.0, 1.95, 0.28, "deleva"),
    BodySpec("tall, long feet", 95.0, 1.92, 0.28, "winter"),
    BodySpec("light female", 55.0, 1.60, 0.22, "deleva-female"),
    BodySpec("medium", 68.0, 1.72, 0.25, "winter"),
    BodySpec("heavy", 85.0, 1.85, 0.27, "deleva"),
    BodySpec("female", 62.0, 1.65, 0.24, "deleva-female"),
    BodySpec("short, heavy", 92.0, 1.68, 0.25, "deleva"),
    BodySpec("tall, light", 58.0, 1.84, 0.27, "winter"),
)


def _step_rows(steps: pd.DataFrame) -> pd.DataFrame:
    return steps.set_index("frequency_hz")


def evaluate_body(
    body: Body,
    *,
    strategy="takeover",
    bos: str = "functional",
    transition_range: tuple[float, float] = (0.30, 0.60),
    strict: bool = True,
    passive="linear",
    delay: float = 0.0,
) -> tuple[dict, pd.DataFrame]:
    """Run ``body`` with its default gains and check every claim of ``CLAIMS``.

    Parameters
    ----------
    body : Body
        The subject.
    strategy : str or Strategy
        The saturation strategy (default the take-over).
    bos : str
        The base of support (``"functional"`` or ``"foot"``).
    transition_range : (float, float)
        Where the stepped transition with the saturation must lie [Hz].
    strict : bool
        Also run the strict readings (``paper-clamp``, ``paper-hip``) and record where they fall.
    passive : str or Passive
        The passive joints of every run (default ``"linear"``, the paper's).
    delay : float
        The sensorimotor delay of every run [s] (default 0; ``ClosedLoop(delay=...)``).

    Returns
    -------
    (dict, pandas.DataFrame)
        One row of measurements and claim booleans (the keys of ``CLAIMS``, each True when
        the claim holds), and the per-step table of both stepped runs (column ``saturation``).
    """
    dip = DIP(body)
    on = ClosedLoop(dip, strategy=strategy, bos=bos, passive=passive, delay=delay)
    off = on.variant(saturation=False)
    protocol = stepped(EXTENDED_FREQUENCIES)
    runs = {"on": simulate(on, protocol), "off": simulate(off, protocol),
            "up": simulate(on, chirp("up")), "down": simulate(on, chirp("down")),
            "up_off": simulate(off, chirp("up")), "down_off": simulate(off, chirp("down"))}
    steps_on, steps_off = simulation_steps(runs["on"]), simulation_steps(runs["off"])
    paper_range = steps_on[steps_on.frequency_hz <= max(PAPER_FREQUENCIES) + 1e-9]
    f_on = None if runs["on"].fell else transition_frequency(paper_range.frequency_hz, paper_range.relative_phase_deg)
    f_off = None if runs["off"].fell else transition_frequency(steps_off.frequency_hz, steps_off.relative_phase_deg)
    f_up = None if runs["up"].fell else chirp_transition(runs["up"])
    f_down = None if runs["down"].fell else chirp_transition(runs["down"])
    phase = _step_rows(paper_range).relative_phase_deg
    # A step in a mode: |phase| under 45 deg (in-phase) or over 135 deg (anti-phase), steadily (SD
    # under 30 deg); a step in which the coordination switches is in neither, its amplitudes mix
    # the two modes.
    steady = paper_range.relative_phase_sd_deg < 30
    in_phase = paper_range[steady & (paper_range.relative_phase_deg < 45)]
    anti = paper_range[steady & (paper_range.relative_phase_deg > 135)]
    row = {
        "mass_kg": body.mass, "height_m": body.height, "foot_length_m": body.foot.length,
        "bos_heel_m": on.bos[0], "bos_toe_m": on.bos[1],
        "transition_hz": f_on, "transition_no_saturation_hz": f_off,
        "transition_up_hz": f_up, "transition_down_hz": f_down,
        "hysteresis_width_hz": None if f_up is None or f_down is None else f_up - f_down,
        "max_phase_to_0.25_deg": float(phase[phase.index <= 0.25 + 1e-9].max()),
        "min_phase_from_0.60_deg": float(phase[phase.index >= 0.60 - 1e-9].min()),
        "cop_min_m": float(min(runs[k].cop.min() for k in ("on", "up", "down"))),
        "cop_max_m": float(max(runs[k].cop.max() for k in ("on", "up", "down"))),
        "fell": ", ".join(name for name, run in runs.items() if run.fell) or "none",
    }
    low, high = transition_range
    row.update({
        "upright": not any(run.fell for run in runs.values()),
        "in_phase_low": row["max_phase_to_0.25_deg"] < 20,
        "anti_phase_high": row["min_phase_from_0.60_deg"] > 150,
        "transition_in_range": f_on is not None and low <= f_on <= high,
        "later_without_saturation": f_on is not None and f_off is not None and f_off > f_on,
        "cop_inside": all(runs[k].cop_inside_bos() for k in ("on", "up", "down")),
        "hysteresis": row["hysteresis_width_hz"] is not None and row["hysteresis_width_hz"] >= 0.03,
        "torque_pattern": bool(len(in_phase) and len(anti)
                               and (in_phase.ankle_torque_amp_nm > in_phase.hip_torque_amp_nm).all()
                               and (anti.ankle_torque_amp_nm < anti.hip_torque_amp_nm).all()),
        "amplitude_pattern": bool(len(anti) and (anti.hip_ptp_deg > anti.ankle_ptp_deg).all()),
    })
    row["all_claims"] = all(row[name] for name in CLAIMS)
    if strict:
        for name in ("paper-clamp", "paper-hip"):
            run = simulate(ClosedLoop(dip, strategy=name, bos=bos, passive=passive, delay=delay), stepped())
            row[f"{name}_falls_at_hz"] = float(run.frequency[-1]) if run.fell else None
    steps = pd.concat([steps_on.assign(saturation=True), steps_off.assign(saturation=False)], ignore_index=True)
    return row, steps


def _evaluate_spec(spec: BodySpec) -> tuple[dict, pd.DataFrame]:
    # The paper's subject has its own, narrower range (the paper's section IV).
    window = (0.35, 0.60) if spec.name == "paper subject" else (0.30, 0.60)
    row, steps = evaluate_body(spec.body(), transition_range=window)
    head = {"body": spec.name, "table": spec.table, "sex": spec.sex}
    return {**head, **row}, steps.assign(body=spec.name)


def study_bodies(out: str | Path, *, quick: bool = False, jobs: int = 1,
                 progress: Progress | None = None) -> pd.DataFrame:
    """Every claim of the paper for every body of ``PANEL`` (three with ``quick``).

    Writes ``bodies.csv`` (a row a body: measurements, one boolean column per claim, where the
    strict readings fall), ``bodies_steps.csv`` (the per-step metrics of every body, saturation
    on and off) and ``bodies.png``; returns the first table.

    Parameters
    ----------
    out : str or pathlib.Path
        Folder (existing) for the tables and the figure.
    quick : bool, optional
        The first three bodies of ``PANEL`` only. Default False.
    jobs : int, optional
        joblib worker processes, default 1 (in this process, with a line per body).
    progress : Progress, optional
        ``progress(done, total, message)`` ([`dipfit.progress`][dipfit.progress]); default one
        printed line per call.

    Returns
    -------
    pandas.DataFrame
        ``bodies.csv``: a row per body (body, table, sex, then the columns of
        [`evaluate_body`][dipfit.studies.bodies.evaluate_body]'s row).

    Raises
    ------
    SchedulerError
        If a worker process dies (``jobs`` > 1).
    """
    progress = progress or lines()
    out = Path(out)
    specs = PANEL[:3] if quick else PANEL
    progress(0, 0, f"{len(specs)} bodies on {jobs} worker(s): stepped to 0.9 Hz and both chirps, with and without "
             "the saturation, and the strict readings")
    if jobs > 1:
        results = run_tasks(_evaluate_spec, [(spec,) for spec in specs], jobs=jobs)
    else:
        results = []
        for k, spec in enumerate(specs, start=1):
            results.append(_evaluate_spec(spec))
            state = "all claims hold" if results[-1][0]["all_claims"] else "a claim FAILS"
            progress(k, len(specs), f"{spec.name}: {state}")
    table = pd.DataFrame([row for row, _ in results])
    steps = pd.concat([s for _, s in results], ignore_index=True)
    write_table(table, out / "bodies.csv")
    write_table(steps, out / "bodies_steps.csv")
    save(_figure(table, steps), out / "bodies.png")
    failing = [f"{r.body}: {', '.join(c for c in CLAIMS if not r[c])}" for r in table.itertuples() if not r.all_claims]
    progress(0, 0, "every claim holds for every body" if not failing else "claims failing: " + "; ".join(failing))
    return table


def _figure(table: pd.DataFrame, steps: pd.DataFrame):
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.5), layout="constrained")
    ax = axes[0]
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(table)))
    for color, row in zip(colors, table.itertuples(), strict=True):
        mine = steps[steps.body == row.body]
        for saturation, style in ((True, "-"), (False, ":")):
            part = mine[mine.saturation == saturation]
            ax.plot(part.frequency_hz, part.relative_phase_deg, style, color=color, lw=1.2,
                    label=row.body if saturation else None)
    ax.axhline(90, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("target frequency [Hz]")
    ax.set_ylabel("|relative phase| [deg]")
    ax.set_ylim(-5, 185)
    ax.set_yticks([0, 45, 90, 135, 180])
    ax.set_title("(a) relative phase: saturation on (solid), off (dotted)", loc="left")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    ax = axes[1]
    y = np.arange(len(table))
    ax.plot(table.transition_hz, y, "o", color="k", label="stepped, saturation on")
    ax.plot(table.transition_no_saturation_hz, y, "s", mfc="none", color="k", label="stepped, saturation off")
    for k, row in enumerate(table.itertuples()):
        if row.transition_up_hz is not None and row.transition_down_hz is not None:
            ax.annotate("", xy=(row.transition_down_hz, k), xytext=(row.transition_up_hz, k),
                        arrowprops={"arrowstyle": "->", "color": "tab:purple"})
    ax.plot([], [], color="tab:purple", label="up-chirp to down-chirp transition (hysteresis)")
    ax.axvspan(0.30, 0.60, color="tab:green", alpha=0.08, label="claimed range with the saturation")
    ax.set_yticks(y, [f"{r.body} ({r.mass_kg:.0f} kg, {r.height_m:.2f} m, {r.foot_length_m:.2f} m)"
                      for r in table.itertuples()], fontsize=8)
    ax.invert_yaxis()
    values = table[["transition_hz", "transition_no_saturation_hz", "transition_up_hz", "transition_down_hz"]]
    values = values.to_numpy(dtype=float)
    ax.set_xlim(min(0.30, np.nanmin(values)) - 0.03, max(0.60, np.nanmax(values)) + 0.03)
    ax.set_xlabel("transition frequency [Hz]")
    ax.set_title("(b) transitions and hysteresis per body", loc="left")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    ax.grid(alpha=0.3)
    return fig
