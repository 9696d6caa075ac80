"""Figures, in the paper's layout. Degrees and millimetres appear only here and in CSV columns.

Each function takes results, returns a ``matplotlib.figure.Figure`` and changes no global
state (no ``rcParams``); [`save`][dipfit.plots.save] writes a PNG and closes the figure. Every
axis is labelled with its unit in brackets.

Figures are made without pyplot unless pyplot is already imported (a notebook, a script that
uses it), so that the command line does not pay for importing it (0.2-0.4 s); where it is
imported, the figures are pyplot's and show as usual. Importing this module leaves matplotlib's
backend alone (a notebook's or a script's choice stands; a figure made here saves through Agg
whatever the backend). Long time series are drawn decimated
([`decimate`][dipfit.plots.decimate]: the minimum and maximum of each bucket of samples, so
peaks and falls stay visible); the CSV files keep every sample.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from dipfit.metrics import moving_phase_columns, relative_phase

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["chirp_figure", "decimate", "fit_figure", "gains_figure", "hysteresis_figure", "save", "steps_figure",
           "timeseries_figure"]

ANKLE, HIP = "tab:blue", "tab:orange"
#: Most points drawn per line of a time-series figure. A 436 s record at 100 Hz has 43,600
#: samples; 4,000 points (2,000 buckets of 22 samples, each drawn by its minimum and maximum)
#: are more than a 8-inch panel at 110 dpi has pixel columns (about 900), and drawing them
#: takes a tenth of the time of the full record.
MAX_POINTS = 4000
#: The columns of the per-step table that [`steps_figure`][dipfit.plots.steps_figure] draws.
STEP_PANEL_COLUMNS = ("frequency_hz", "relative_phase_deg", "relative_phase_sd_deg", "ankle_ptp_deg", "hip_ptp_deg",
                      "ankle_torque_amp_nm", "hip_torque_amp_nm")


def _figure(nrows: int = 1, ncols: int = 1, *, figsize, layout: str | None = "constrained", **options):
    """(figure, axes) as ``pyplot.subplots`` gives them; pyplot's only if it is imported already."""
    if "matplotlib.pyplot" in sys.modules:
        import matplotlib.pyplot as plt

        return plt.subplots(nrows, ncols, figsize=figsize, layout=layout, **options)
    fig = Figure(figsize=figsize, layout=layout)
    return fig, fig.subplots(nrows, ncols, **options)


def save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG (110 dpi) and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure, from this module or made with pyplot.
    path : str or pathlib.Path
        File to write; its folder must exist.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    # zlib level 1: a tenth of the encoding time of the default 6, files a fifth larger
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 1})
    if "matplotlib.pyplot" in sys.modules:  # a pyplot figure: let pyplot forget it
        import matplotlib.pyplot as plt

        plt.close(fig)
    return path


def decimate(x, y, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The samples of the line (x, y) that a drawing of at most ``max_points`` points needs.

    The samples are cut into ``max_points // 2`` buckets of equal length; each bucket keeps the
    samples of its minimum and its maximum, in their order, so a drawn line reaches every peak
    and trough of the full record (a plain stride would skip them). The first and last samples
    are kept. NaN samples are kept only where a bucket holds nothing else (a gap stays a gap).

    Parameters
    ----------
    x : array_like of shape (N,)
        Abscissae (time [s]), increasing.
    y : array_like of shape (N,)
        Ordinates, any unit.
    max_points : int, optional
        Most points returned (about), default ``MAX_POINTS`` (4,000); at least 4.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The kept samples of x and y, in order; x and y themselves (as arrays) if N is at most
        ``max_points``.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = y.size
    if n <= max_points:
        return x, y
    size = int(np.ceil(n / max(max_points // 2, 2)))
    buckets = int(np.ceil(n / size))
    padded = np.full(buckets * size, np.nan)
    padded[:n] = y
    rows = padded.reshape(buckets, size)
    low = np.where(np.isnan(rows), np.inf, rows).argmin(axis=1)
    high = np.where(np.isnan(rows), -np.inf, rows).argmax(axis=1)
    offsets = np.arange(buckets) * size
    keep = np.unique(np.concatenate([[0, n - 1], offsets + low, offsets + high]))
    keep = keep[keep < n]
    return x[keep], y[keep]


def steps_figure(steps: pd.DataFrame | dict, *, title: str = "", transition: float | None = None) -> Figure:
    """Fig. 2 / Fig. 6 analogue: relative phase, peak-to-peak angles, torque amplitudes per step.

    Parameters
    ----------
    steps : pandas.DataFrame or mapping of str to array
        The per-step table (``steps.csv`` columns): frequency_hz, relative_phase_deg,
        relative_phase_sd_deg, ankle_ptp_deg, hip_ptp_deg, ankle_torque_amp_nm, hip_torque_amp_nm
        (the torque panel stays empty where these are all NaN); a DataFrame or its columns.
    title : str, optional
        Title of the top panel; default "(a) ankle-hip relative phase".
    transition : float or None, optional
        Transition frequency [Hz], drawn as a vertical line when given.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels against the target frequency [Hz]: |relative phase| [deg] (mean +- SD),
        peak-to-peak angles [deg], torque amplitudes [N m].
    """
    # Fixed margins and titles at y = 1 (nothing above the panels to clear): the automatic
    # placements measure every label of the figure, and take half of its drawing time.
    fig, axes = _figure(3, 1, figsize=(6.4, 8.0), sharex=True, layout=None)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.06, top=0.96, hspace=0.42)
    steps = {name: np.asarray(steps[name], dtype=float) for name in STEP_PANEL_COLUMNS}
    f = steps["frequency_hz"]
    ax = axes[0]
    ax.errorbar(f, steps["relative_phase_deg"], yerr=steps["relative_phase_sd_deg"], fmt="o-", color="k",
                capsize=3)
    ax.axhline(90, color="0.6", lw=0.8, ls="--")
    if transition is not None:
        ax.axvline(transition, color="tab:red", lw=1, label=f"transition {transition:.2f} Hz")
        ax.legend(loc="lower right")
    ax.set_ylim(-5, 185)
    ax.set_yticks([0, 45, 90, 135, 180])
    ax.set_ylabel("|relative phase| [deg]")
    ax.set_title(title or "(a) ankle-hip relative phase", loc="left", y=1.0)
    ax = axes[1]
    ax.plot(f, steps["ankle_ptp_deg"], "o-", color=ANKLE, label="ankle")
    ax.plot(f, steps["hip_ptp_deg"], "s-", color=HIP, label="hip")
    ax.set_ylabel("peak-to-peak angle [deg]")
    ax.legend()
    ax.set_title("(b) joint amplitudes", loc="left", y=1.0)
    ax = axes[2]
    if not np.isnan(steps["ankle_torque_amp_nm"]).all():
        ax.plot(f, steps["ankle_torque_amp_nm"], "o-", color=ANKLE, label="ankle")
        ax.plot(f, steps["hip_torque_amp_nm"], "s-", color=HIP, label="hip")
        ax.legend()
    ax.set_ylabel("torque amplitude [N m]")
    ax.set_title("(c) joint torque amplitudes (max - min)", loc="left", y=1.0)
    for ax in axes:
        ax.set_xlabel("target frequency [Hz]")
        ax.tick_params(labelbottom=True)
        ax.grid(alpha=0.3)
    return fig


def timeseries_figure(result, *, title: str = "", phase=None, toe_tip: float | None = None) -> Figure:
    """Fig. 10 / 12 analogue: relative phase, torques and CoP against time, BoS limits drawn.

    The top axis gives the target frequency: for a stepped protocol a tick at the middle of each
    step labelled with the step's frequency (only the protocol's own frequencies; the steps'
    boundaries are drawn as faint lines), for a chirp the frequency's linear scale. The lines
    are drawn decimated ([`decimate`][dipfit.plots.decimate], at most ``MAX_POINTS`` each).

    Parameters
    ----------
    result : SimulationResult
        A run of any protocol ([`simulate`][dipfit.simulation.simulate]).
    title : str, optional
        Title of the top panel; default "(a) ankle-hip relative phase".
    phase : array (N,), optional
        The run's |relative phase| [deg] ([`relative_phase`][dipfit.metrics.relative_phase] of its
        angles) where the caller has it already; default computed here.
    toe_tip : float, optional
        The toe tip [m from the ankle] (the body's foot), drawn beside the functional limit (the
        metatarsal heads, ``result.toe``) when the run's base of support ends short of it.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels against time [s]: |relative phase| [deg] (instantaneous and the 20 s moving
        mean), joint torques [N m], centre of pressure [m from the ankle] with the heel and the
        front edge of the base of support (the metatarsal heads, the functional limit, and the
        toe tip where given).
    """
    fig, axes = _figure(3, 1, figsize=(8.0, 8.0), sharex=True, layout=None)
    fig.subplots_adjust(left=0.10, right=0.97, bottom=0.06, top=0.87, hspace=0.45)
    time = result.time
    phi = np.abs(relative_phase(result.q[:, 0], result.q[:, 1])) if phase is None else np.asarray(phase, float)
    window = moving_phase_columns(time, phi, result.frequency)
    axes[0].plot(*decimate(time, phi), color="0.7", lw=0.5, label="instantaneous")
    axes[0].plot(window["time_s"], window["phase_deg"], color="k", lw=1.5, label="20 s moving mean")
    axes[0].axhline(90, color="0.6", lw=0.8, ls="--")
    axes[0].set_ylim(-5, 185)
    axes[0].set_yticks([0, 45, 90, 135, 180])
    axes[0].set_ylabel("|relative phase| [deg]")
    axes[0].legend(loc="upper left")
    # Above the frequency axis, placed by hand (as in steps_figure, the automatic placement costs).
    fig.text(0.10, 0.99, title or "(a) ankle-hip relative phase", ha="left", va="top", fontsize="large")
    axes[1].plot(*decimate(time, result.tau[:, 0]), color=ANKLE, lw=0.7, label="ankle")
    axes[1].plot(*decimate(time, result.tau[:, 1]), color=HIP, lw=0.7, label="hip")
    axes[1].set_ylabel("torque [N m]")
    axes[1].legend(loc="upper left")
    axes[1].set_title("(b) joint torques", loc="left", y=1.0)
    axes[2].plot(*decimate(time, result.cop), color="k", lw=0.7)
    end = time[-1] if time.size else 0.0
    tip = toe_tip
    # the loop's limit is the metatarsal heads unless it was run to the toe tip ("foot")
    functional = tip is None or result.toe < tip - 1e-9
    limits = [(result.heel, "heel", "bottom", "--")]
    if functional:
        limits.append((result.toe, f"metatarsal heads (functional limit) {result.toe:.3f} m", "top", "--"))
        if tip is not None:
            limits.append((tip, f"toe tip {tip:.3f} m", "bottom", ":"))
    else:
        limits.append((result.toe, f"toe tip {result.toe:.3f} m", "top", "--"))
    for limit, name, va, ls in limits:
        axes[2].axhline(limit, color="tab:red", lw=1, ls=ls)
        axes[2].annotate(name, (end, limit), ha="right", color="tab:red", va=va, backgroundcolor="white",
                         fontsize=8)
    axes[2].set_ylabel("centre of pressure [m]")
    axes[2].set_title("(c) centre of pressure and base of support", loc="left", y=1.0)
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.tick_params(labelbottom=True)
        ax.grid(alpha=0.3)
    _frequency_axis(axes[0], result.protocol, time[-1] if time.size else 0.0)
    return fig


def chirp_figure(result, *, title: str = "") -> Figure:
    """The time-series figure of a run: [`timeseries_figure`][dipfit.plots.timeseries_figure].

    The name of dipfit 0.1, kept working; it draws stepped runs as well as chirps.

    Parameters
    ----------
    result : SimulationResult
        A run of any protocol.
    title : str, optional
        Title of the top panel.

    Returns
    -------
    matplotlib.figure.Figure
        As [`timeseries_figure`][dipfit.plots.timeseries_figure].
    """
    return timeseries_figure(result, title=title)


def _frequency_axis(ax, protocol, end: float) -> None:
    """A top axis of target frequency [Hz] on ``ax`` (time [s] below): the steps' own
    frequencies at their middles for a stepped protocol, a linear scale for a chirp."""
    if protocol.is_chirp:
        f0, f1 = protocol.frequencies
        rate = (f1 - f0) / protocol.duration  # Hz/s, exact: the chirp is linear in time
        top = ax.secondary_xaxis("top", functions=(lambda t: f0 + rate * t, lambda f: (f - f0) / rate))
        top.set_xlabel("target frequency [Hz]")
        return
    starts = np.asarray(protocol.boundaries[:-1])
    ends = np.asarray(protocol.boundaries[1:])
    ran = starts < end  # a run cut by a fall shows the steps it reached
    inner = [b for b in protocol.boundaries[1:-1] if b < end]
    for panel in ax.figure.axes:  # one collection a panel: 11 lines cost as much to draw as one
        panel.vlines(inner, 0, 1, transform=panel.get_xaxis_transform(), colors="0.85", lw=0.6, zorder=0)
    top = ax.secondary_xaxis("top")
    middles = (starts[ran] + np.minimum(ends[ran], end)) / 2
    top.set_xticks(middles, [f"{f:.2f}" for f in np.asarray(protocol.frequencies)[ran]], rotation=90,
                   fontsize=8)
    top.set_xlabel("step frequency [Hz]")


def hysteresis_figure(up, down, *, transitions: tuple = (None, None), subject: str = "") -> Figure:
    """Fig. 13 analogue: moving-window relative phase against frequency, up and down sweeps.

    Parameters
    ----------
    up, down : SimulationResult
        Runs of the up- and the down-chirp.
    transitions : (float or None, float or None), optional
        Their transition frequencies [Hz], drawn as dotted lines where given and printed in the
        title ("up 0.363 Hz, down 0.239 Hz"); arrows along each curve show the sweep's direction.
    subject : str, optional
        Whose body it is, named in the title.

    Returns
    -------
    matplotlib.figure.Figure
        One panel: 20 s moving mean of |relative phase| [deg] against the target frequency [Hz].
    """
    fig, ax = _figure(figsize=(6.4, 4.0))
    for result, color, label, f_t in ((up, "tab:green", "up-chirp", transitions[0]),
                                      (down, "tab:purple", "down-chirp", transitions[1])):
        phi = np.abs(relative_phase(result.q[:, 0], result.q[:, 1]))
        window = moving_phase_columns(result.time, phi, result.frequency)
        f, phase = np.asarray(window["frequency_hz"], float), np.asarray(window["phase_deg"], float)
        ax.plot(f, phase, color=color, label=f"{label} ({'->' if label == 'up-chirp' else '<-'})")
        ok = np.flatnonzero(np.isfinite(f) & np.isfinite(phase))
        for i in ok[:: max(ok.size // 5, 1)][1:]:  # arrows along the sweep's direction
            j = min(i + max(ok.size // 50, 1), ok[-1])
            ax.annotate("", (f[j], phase[j]), (f[i], phase[i]),
                        arrowprops=dict(arrowstyle="-|>", color=color, lw=1.2, mutation_scale=14))
        if f_t is not None:
            ax.axvline(f_t, color=color, ls=":", lw=1)
            ax.annotate(f"{'up' if label == 'up-chirp' else 'down'} {f_t:.3f} Hz", (f_t, 175), color=color,
                        ha="left" if label == "up-chirp" else "right", va="top", fontsize=8, rotation=90)
    ax.axhline(90, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("target frequency [Hz]")
    ax.set_ylabel("|relative phase| [deg], 20 s moving mean")
    ax.set_ylim(-5, 185)
    ax.set_yticks([0, 45, 90, 135, 180])
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    words = ", ".join(f"{way} {f:.3f} Hz" if f is not None else f"{way}: none" for way, f in
                      zip(("up", "down"), transitions, strict=True))
    ax.set_title(f"Hysteresis{', ' + subject if subject else ''}: transition {words}", loc="left", fontsize=10)
    return fig


def fit_figure(result, *, subject: str = "") -> Figure:
    """Figs. 7-9 analogue: measured against fitted joint angles of one step, and the residual.

    The fitted trajectory is drawn in colour and the measured one on top of it as a thin black
    line, so that both show where they agree. A line under the title says how the fit stands:
    "FIT FAILED" with the solver's status and message (red), the parameters flagged at a bound or
    not identifiable with their values (orange), or that every parameter is determined. The
    bottom panel is the residual (fitted minus measured) with the whiteness verdict
    (``lowband_excess`` against its limit) in its title.

    Parameters
    ----------
    result : FitResult
        The fit of one step ([`fit_step`][dipfit.fitting.fit_step]): its ``time`` [s],
        ``measured`` and ``fitted`` angles (N, 2) [rad], ``flags``, ``success``, ``status``,
        ``message``, ``rmse_deg``, ``lowband_excess``.
    subject : str, optional
        The subject's id, named in the title.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels against the time in the step [s]: ankle and hip angle [deg], residual [deg].
    """
    fig, axes = _figure(3, 1, figsize=(8.0, 7.0), sharex=True, height_ratios=(1.0, 1.0, 0.8))
    t = result.time - result.time[0]
    for k, (ax, name, color) in enumerate(zip(axes, ("ankle", "hip"), (ANKLE, HIP), strict=False)):
        ax.plot(t, np.degrees(result.fitted[:, k]), color=color, lw=2.2, alpha=0.8, label="fitted" if result.success
                else "fitted (rejected)")
        ax.plot(t, np.degrees(result.measured[:, k]), color="k", lw=0.6, label="measured")
        ax.set_ylabel(f"{name} angle [deg]")
        ax.legend(loc="upper right")
    residual = np.degrees(np.asarray(result.fitted) - np.asarray(result.measured))
    axes[2].plot(t, residual[:, 0], color=ANKLE, lw=0.6, label="ankle")
    axes[2].plot(t, residual[:, 1], color=HIP, lw=0.6, label="hip")
    axes[2].axhline(0, color="0.5", lw=0.8)
    axes[2].set_ylabel("fitted - measured [deg]")
    axes[2].legend(loc="upper right")
    axes[2].set_title(_whiteness(result), loc="left", fontsize=9)
    for ax in axes:
        ax.set_xlabel("time in step [s]")
        ax.tick_params(labelbottom=True)
        ax.grid(alpha=0.3)
    text, color = _fit_state(result)
    fig.suptitle(text, x=0.01, ha="left", fontsize=9, color=color)
    who = f"{subject}, " if subject else ""
    axes[0].set_title(f"{who}{result.frequency:.2f} Hz: RMSE ankle {result.rmse_deg[0]:.3f} deg, "
                      f"hip {result.rmse_deg[1]:.3f} deg", loc="left", fontsize=10)
    return fig


def _whiteness(result) -> str:
    """The residual panel's title: the low-band excess and whether the whiteness test passed."""
    from dipfit.fitting.statistics import MAX_LOWBAND_EXCESS

    excess = float(getattr(result, "lowband_excess", float("nan")))
    if not np.isfinite(excess):
        return "residual (whiteness not tested)"
    passed = result.status != "Rejected_Model_Mismatch" and excess <= MAX_LOWBAND_EXCESS
    verdict = "passed: white, as noise" if passed else "failed: the model misses part of the motion"
    return f"residual; whiteness {verdict} (lowband_excess {excess:.2f}, limit {MAX_LOWBAND_EXCESS:g})"


def _fit_state(result) -> tuple[str, str]:
    """What [`fit_figure`][dipfit.plots.fit_figure] says of a fit, and in which colour.

    Parameters
    ----------
    result : FitResult
        The fit of one step.

    Returns
    -------
    (str, str)
        The text (one or more lines) and a matplotlib colour: red for a failed fit, orange for
        flagged parameters, dark green when every parameter is "ok".
    """
    if not result.success:
        why = textwrap.fill(f"FIT FAILED ({result.status}): {result.message}", 110)
        return why, "tab:red"
    from dipfit.controller import GAIN_NAMES

    units = dict(GAIN_PANELS)
    values = result.gains.to_vector() if result.gains is not None else None
    lines = []
    for kind, words in (("at_bound", "at a bound"), ("not_identifiable", "not identifiable"), ("failed", "failed")):
        names = [name for name, flag in result.flags.items() if flag == kind]
        if names:
            described = []
            for name in names:
                if values is not None and name in GAIN_NAMES:
                    unit = units[name.rsplit("_", 1)[0]]
                    described.append(f"{name} = {values[GAIN_NAMES.index(name)]:.4g} {unit}")
                else:
                    described.append(name)
            lines.append(f"{words}: {', '.join(described)}")
    other = sorted({flag for flag in result.flags.values() if flag not in ("ok", "at_bound", "not_identifiable",
                                                                             "failed")})
    lines += [f"{flag.replace('_', ' ')}: {', '.join(n for n, f in result.flags.items() if f == flag)}"
              for flag in other]
    if not lines:
        return "fit: every parameter determined", "darkgreen"
    return textwrap.fill("FLAGGED: " + "; ".join(lines), 110), "tab:orange"


GAIN_PANELS = (("kp", "N m/rad"), ("kd", "N m s/rad"), ("stiffness", "N m/rad"), ("damping", "N m s/rad"))


def gains_figure(table: pd.DataFrame, *, bounds=None, truth=None, axes=None, subject: str = "") -> Figure:
    """Fitted parameters against frequency, +-1 standard error (clipped at zero), the bounds and
    the truth when given.

    Only estimates flagged ``ok`` are joined, and only between consecutive ``ok`` steps: a step
    whose estimate is not identifiable (open marker) or at a bound (open triangle) is drawn as a
    mark alone, and a failed step leaves a gap.

    Parameters
    ----------
    table : pandas.DataFrame
        The ``gains.csv`` table (``GainTable.to_dataframe()`` of a [`GainTable`][dipfit.fitting.GainTable]):
        frequency_hz, the eight parameters and their ``_se`` in SI, optionally their ``_flag``.
    bounds : Bounds or None, optional
        The fit's bounds (``lower``, ``upper`` in ``GAIN_NAMES`` order, SI), drawn as dotted lines
        in the joint's colour ("ankle bound", "hip bound" in the legend, with their values; a
        bound far above the estimates is given in the legend only).
    truth : Gains or None, optional
        The true gains of a twin experiment or a synthetic subject, drawn dashed.
    axes : array of 2 x 2 matplotlib.axes.Axes or None, optional
        Axes to draw into (kp, kd, stiffness, damping); None (default) makes a figure.
    subject : str, optional
        Whose fit it is (the subject's id), named in the title.

    Returns
    -------
    matplotlib.figure.Figure
        The figure of ``axes``: kp [N m/rad], kd [N m s/rad], stiffness [N m/rad] and damping
        [N m s/rad] against the target frequency [Hz].
    """
    from dipfit.controller import GAIN_NAMES

    if axes is None:
        fig, axes = _figure(2, 2, figsize=(10.0, 7.5), sharex=True)
    else:
        fig = np.ravel(axes)[0].figure
    f = table.frequency_hz.to_numpy()
    legend: dict = {}  # one legend for the four panels, each label once
    for ax, (name, unit) in zip(np.ravel(axes), GAIN_PANELS, strict=True):
        finite = table[[f"{name}_ankle", f"{name}_hip"]].to_numpy(dtype=float)
        finite = finite[np.isfinite(finite)]
        top = 1.3 * finite.max() if finite.size else None
        off_scale = []
        for joint, color, marker in (("ankle", ANKLE, "o"), ("hip", HIP, "s")):
            column = f"{name}_{joint}"
            value = table[column].to_numpy(dtype=float)  # NaN at failed steps
            se = table[f"{column}_se"].to_numpy(dtype=float)
            flag = table[f"{column}_flag"].to_numpy() if f"{column}_flag" in table else np.full(f.size, "ok")
            good = (flag == "ok") & np.isfinite(value)
            # joined only from one ok step to the next: a flagged or failed step breaks the line
            ax.plot(f, np.where(good, value, np.nan), "-", color=color, lw=1.2)
            lower = np.clip(value - se, 0, None)
            ax.errorbar(f[good], value[good], yerr=[value[good] - lower[good], se[good]], fmt=marker, color=color,
                        capsize=3, ms=5, label=f"{joint} (ok)")
            for kind, style, words in (("not_identifiable", dict(marker=marker), "not identifiable"),
                                       ("at_bound", dict(marker="^"), "at a bound")):
                sel = flag == kind
                if sel.any():
                    ax.plot(f[sel], value[sel], ls="none", color=color, mfc="none", mew=1.4, ms=8, **style,
                            label=f"{joint}: {words}")
            k = GAIN_NAMES.index(column)
            if bounds is not None:  # the ankle's broad and pale, the hip's dotted on it: both show where equal
                style = dict(lw=3.0, ls="-", alpha=0.3) if joint == "ankle" else dict(lw=1.2, ls=":")
                for b in (bounds.lower[k], bounds.upper[k]):
                    if top is None or b <= top:
                        ax.axhline(b, color=color, **style)
                    else:
                        off_scale.append(f"{joint} {b:.3g}")
                ax.plot([], [], color=color, **style, label=f"{joint} bound")
            if truth is not None:
                ax.axhline(truth.to_vector()[k], color=color, lw=1.0, ls="--", label=f"{joint} truth")
        if top is not None:  # the scale follows the estimates; a bound at zero stays in sight
            ax.set_ylim(-0.03 * top, top)
        if off_scale:
            ax.text(0.01, 0.98, "upper bound above the scale: " + ", ".join(off_scale), transform=ax.transAxes,
                    ha="left", va="top", fontsize=7, color="0.35")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    for ax in np.ravel(axes):
        ax.set_xlabel("target frequency [Hz]")
        ax.tick_params(labelbottom=True)
    words = "filled: ok, joined between consecutive ok steps (+-1 standard error); open: not identifiable; " \
            "triangle: at a bound; gap: failed step"
    fig.suptitle((f"Fitted gains per step, {subject}" if subject else "Fitted gains per step") + f"\n{words}",
                 fontsize=10)
    order = sorted(legend, key=lambda label: (label.split(" ", 1)[0] != "ankle", label))
    fig.legend([legend[label] for label in order], order, loc="outside lower center", ncol=5, fontsize=8)
    return fig
