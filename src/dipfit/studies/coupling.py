"""The paper's open question: does a muscle-like passive model explain the stiffness coupling?

The paper fits its linear spring-damper step by step and finds the passive stiffness and damping
strongly coupled with kp and kd and drifting from step to step, "a strong coupling ... that
could be induced by a non linear function such as a muscle model". This study tests that
explanation on twins whose passive joints are known:

1. **Twins** of three families, ``linear`` (the paper's spring-damper), ``riener-edrich`` (the
   relaxed joints of Riener and Edrich 1999 plus a linear reflex spring) and ``cubic``
   (stiffness ``k0 + k2 q^2``, damping ``b0 + b1 |dq|``): random bodies (55-95 kg, 1.55-1.95 m,
   two twins a body, the same bodies in every family), gains within 15 % of each body's
   defaults, the cubic's stiffening and damping growth drawn in [0.5, 2] and [0.3, 1.5], the
   stepped protocol (``TWIN_FREQUENCIES``, ``TWIN_PERIODS`` periods each; the loop without the
   saturation, so that the passive joints alone differ), and 0.1 deg of white noise on the
   angles.
2. **The paper's fit of every twin** (linear passive joints, every parameter per step): how far
   the fitted stiffness and damping drift with frequency from the twin's upright values (a
   chi-square test of one value for all steps, with the standard errors) and how strongly they
   correlate with kp and kd (``coupling_drift.csv``, ``coupling_correlations.csv``).
3. **Model selection** (``coupling_selection.csv``): each twin fitted by every candidate of
   ``CANDIDATES`` (the linear model per step and shared, each nonlinear model with its passive
   parameters shared by all steps), each a whole-trial NLP over the same samples; the chosen
   candidate has the lowest BIC among those whose residuals are white at the most steps. How
   often the generating family is chosen, by BIC and by AIC: ``coupling_choice.csv``.
4. **The reference subject** (the shipped trial, with the paper's saturation): the same
   candidates (not with ``quick``): ``coupling_reference.csv``.

The fits run on joblib workers (``jobs``) or on a Dask cluster (``scheduler``), as the cohort's.
Run: ``dipfit study coupling [--quick] [--jobs 2] --out DIR`` or ``python studies/coupling.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dipfit._names import GAIN_NAMES, PASSIVE
from dipfit.anthropometrics import Body
from dipfit.controller import ClosedLoop, Gains
from dipfit.controller.passive import CubicPassive, LinearPassive, Passive, RienerEdrich
from dipfit.errors import ControllerError
from dipfit.io.files import write_table
from dipfit.model import DIP
from dipfit.parallel import check_scheduler, run_tasks
from dipfit.plots import save
from dipfit.progress import Progress, lines
from dipfit.protocols import stepped
from dipfit.simulation import simulate

__all__ = ["CANDIDATES", "FAMILIES", "Twin", "choose", "fit_candidate", "make_twins", "study_coupling"]

#: The generating families of the twins.
FAMILIES = ("linear", "riener-edrich", "cubic")
#: The candidate models: (family, passive model, parameters shared by all steps).
CANDIDATES = {
    "linear per-step": ("linear", "linear", ()),
    "linear shared": ("linear", "linear", PASSIVE),
    "riener-edrich": ("riener-edrich", "riener-edrich", PASSIVE),
    "cubic": ("cubic", "cubic", PASSIVE),
}
#: The twins' steps [Hz] and periods per step: 34 s of motion, from in-phase to anti-phase.
TWIN_FREQUENCIES = (0.2, 0.35, 0.5, 0.65)
TWIN_PERIODS = 3
#: The steps of the reference subject the candidates are fitted to [Hz]: its last two, 32 s of
#: the anti-phase coordination (10 periods each) with the saturation and the take-over.
REFERENCE_STEPS = (0.6, 0.65)
#: Noise on the twins' angles [rad]: 0.1 deg, white.
NOISE = float(np.radians(0.1))
#: The pairs whose correlation the paper reports as coupled.
PAIRS = (("kp_ankle", "stiffness_ankle"), ("kd_ankle", "damping_ankle"), ("kp_hip", "stiffness_hip"),
         ("kd_hip", "damping_hip"))


@dataclass(frozen=True)
class Twin:
    """A twin of the study: its family, body, gains, passive model and noise seed."""

    family: str
    index: int
    body: Body
    gains: Gains
    passive: Passive
    seed: int

    @property
    def name(self) -> str:
        """``<family>-<index>``, the stem of its trial file."""
        return f"{self.family}-{self.index:02d}"


def make_twins(n: int, *, seed: int = 0, bodies: int | None = None) -> list[Twin]:
    """``n`` twins of each family: random bodies, gains and noise, every loop standing upright.

    The bodies are drawn once and shared by the families (twin k of each family has body
    ``k % bodies``): each body's fit functions are compiled once for all its twins, and every
    family is seen on the same people.

    Parameters
    ----------
    n : int
        Twins per family.
    seed : int, optional
        Seed of the bodies, gains, passive parameters and noise (default 0).
    bodies : int, optional
        Distinct bodies (default ``ceil(n / 2)``: two twins a body, each with its own gains,
        passive parameters and noise).

    Returns
    -------
    list of Twin
        Family by family, ``n`` each.
    """
    rng = np.random.default_rng(seed)
    people = []
    for _ in range(bodies or max(1, (n + 1) // 2)):
        mass, height = float(rng.uniform(55, 95)), float(rng.uniform(1.55, 1.95))
        people.append(Body.from_anthropometrics(mass, height, foot_length=0.152 * height))
    twins = []
    for family in FAMILIES:
        made = 0
        while made < n:
            body = people[made % len(people)]
            gains = Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.85, 1.15, 8))
            passive = {"linear": None, "riener-edrich": RienerEdrich(),
                       "cubic": CubicPassive(stiffening=float(rng.uniform(0.5, 2.0)),
                                             damping_growth=float(rng.uniform(0.3, 1.5)))}[family]
            noise_seed = int(rng.integers(2**31))
            try:
                ClosedLoop(DIP(body), gains, saturation=False, passive=passive or "linear")
            except ControllerError:
                continue  # these gains cannot hold this body upright: draw again
            twins.append(Twin(family, made, body, gains, passive or LinearPassive(), noise_seed))
            made += 1
    return twins


def write_twin(twin: Twin, folder: Path, frequencies=TWIN_FREQUENCIES, periods: float = TWIN_PERIODS) -> Path:
    """Simulate a twin on the stepped protocol, add its noise and write its trial.

    Parameters
    ----------
    twin : Twin
        The twin.
    folder : pathlib.Path
        Where its ``<name>.csv`` and sidecar go.
    frequencies : sequence of float, optional
        The steps [Hz], default ``TWIN_FREQUENCIES``.
    periods : float, optional
        Periods per step, default ``TWIN_PERIODS``.

    Returns
    -------
    pathlib.Path
        The trial's CSV.
    """
    from dipfit.io import write_trial

    loop = ClosedLoop(DIP(twin.body), twin.gains, saturation=False, passive=twin.passive)
    data = simulate(loop, stepped(frequencies, periods=periods)).to_dataframe()
    data = data[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]].copy()
    rng = np.random.default_rng(twin.seed)
    for column in ("ankle_rad", "hip_rad"):
        data[column] += rng.normal(0.0, NOISE, len(data))
    subject = {"id": f"twin-{twin.name}", "mass_kg": twin.body.mass, "height_m": twin.body.height,
               "foot_length_m": twin.body.foot.length}
    path = Path(folder) / f"{twin.name}.csv"
    write_trial(path, data, subject=subject, sampling_rate=100.0,
                source=f"SYNTHETIC twin of the coupling study, {twin.passive.name} passive joints", body=twin.body)
    return path


def fit_candidate(trial_path: str, candidate: str, saturation: bool = False, steps=None) -> dict:
    """Fit one candidate model to a trial in one whole-trial NLP (a task of the study).

    Parameters
    ----------
    trial_path : str
        The trial's CSV.
    candidate : str
        A key of ``CANDIDATES``.
    saturation : bool, optional
        Fit the loop with the paper's saturation (default False, as the twins).
    steps : sequence of float, optional
        Only these steps [Hz] (contiguous: one whole-trial NLP); default all.

    Returns
    -------
    dict
        ``rows`` (a dict per step: frequency, the estimates, standard errors, flags, the
        coupled pairs' correlations, status, lowband excess) and the trial's ``rss`` [rad^2],
        ``n_obs``, ``k`` (free unknowns), ``white_steps``, ``fitted_steps``, ``converged_steps``
        (Ipopt converged), ``seconds``,
        ``mode``.
    """
    from dipfit.fitting import FitOptions, Flag, fit
    from dipfit.fitting.statistics import MAX_LOWBAND_EXCESS

    _, passive, shared = CANDIDATES[candidate]
    # The whiteness test does not reject here: a candidate's structured residuals are part of
    # the comparison (white_steps), and the paper's linear fits of nonlinear twins keep their
    # estimates for the drift table (each step's lowband_excess says how well it fits).
    # One Levenberg-Marquardt damping of 10 and no further starts: a candidate that misfits
    # converges three times faster so (measured on a cubic twin's linear fit: 25 against 75 s),
    # the well-specified ones reach the same optimum, and each candidate's convergence is
    # reported (converged_steps). The saturated loop keeps the ladder that stops the
    # Gauss-Newton cycling at the CoP edge (docs/fit.md).
    options = FitOptions(max_lowband_excess=np.inf, further_starts=False,
                         **({} if saturation else {"damping": (10.0,)}))
    table = fit(trial_path, steps=steps, saturation=saturation, passive=passive, shared=shared, mode="whole-trial",
                options=options)
    rows, rss, n_obs = [], 0.0, 0
    for r in table.results:
        rss += float(np.sum((r.fitted - r.measured) ** 2))
        n_obs += int(r.measured.size)
        row = {"frequency_hz": r.frequency, "status": r.status, "success": r.success,
               "lowband_excess": r.lowband_excess, "white": bool(r.lowband_excess <= MAX_LOWBAND_EXCESS)}
        values = r.vector()
        for j, name in enumerate(r.names):
            row[name], row[f"{name}_se"] = values[j], r.se[j]
            row[f"{name}_flag"] = r.flags.get(name, Flag.FAILED)
        for a, b in PAIRS:
            row[f"corr_{a}_{b}"] = r.correlation[r.names.index(a), r.names.index(b)] if r.success else np.nan
        rows.append(row)
    names = table.results[0].names
    n_shared = len(table.results[0].shared)
    steps = len(table.results)
    if table.mode == "whole-trial":
        k = n_shared + (len(names) - n_shared) * steps + 4
    else:
        k = (len(names) + 4) * steps
    white = sum(row["white"] for row in rows)
    from dipfit.fitting.api import SUCCESS_STATUSES

    return {"rows": rows, "rss": rss, "n_obs": n_obs, "k": k, "white_steps": white,
            "fitted_steps": sum(r.success for r in table.results),
            "converged_steps": sum(r.status in SUCCESS_STATUSES for r in table.results),
            "seconds": table.seconds, "mode": table.mode}


def choose(selection: pd.DataFrame, criterion: str = "bic") -> pd.Series:
    """The chosen candidate of one trial's rows: the lowest ``criterion`` among the candidates
    whose residuals are white at the most steps.

    Parameters
    ----------
    selection : pandas.DataFrame
        One trial's rows of ``coupling_selection.csv`` (columns candidate, white_steps and the
        criterion).
    criterion : str, optional
        ``"bic"`` (default) or ``"aic"``.

    Returns
    -------
    pandas.Series
        The chosen row.
    """
    best = selection[selection.white_steps == selection.white_steps.max()]
    return best.loc[best[criterion].idxmin()]


def _criteria(result: dict) -> tuple[float, float]:
    from dipfit.fitting.statistics import information_criteria

    return information_criteria(result["rss"], result["n_obs"], result["k"])


def _drift(rows: pd.DataFrame, twin: Twin) -> list[dict]:
    """Per passive parameter of a linear per-step fit: the spread of the estimates about the
    twin's upright value and a chi-square test of one value for all steps. Every converged step
    with a finite standard error counts (a ``not_identifiable`` one weighs little); a parameter
    on a bound has no standard error and does not."""
    from scipy.stats import chi2

    truth = dict(zip(GAIN_NAMES, twin.gains.to_vector(), strict=True))
    out = []
    for name in PASSIVE:
        se_all = rows[f"{name}_se"].to_numpy(float)
        ok = rows[rows[f"{name}_flag"].isin(("ok", "not_identifiable")) & np.isfinite(se_all) & (se_all > 0)]
        estimate, se = ok[name].to_numpy(float), ok[f"{name}_se"].to_numpy(float)
        entry = {"family": twin.family, "twin": twin.name, "parameter": name, "upright": truth[name],
                 "steps_used": len(ok), "steps_ok": int((rows[f"{name}_flag"] == "ok").sum())}
        if len(ok) >= 2:
            weights = 1 / se**2
            mean = float(np.sum(weights * estimate) / np.sum(weights))
            statistic = float(np.sum(((estimate - mean) / se) ** 2))
            slope = float(np.polyfit(ok.frequency_hz, estimate / truth[name], 1, w=truth[name] / se)[0])
            entry.update({"relative_min": float(estimate.min() / truth[name] - 1),
                          "relative_max": float(estimate.max() / truth[name] - 1),
                          "slope_per_hz": slope, "chi2": statistic, "dof": len(ok) - 1,
                          "drift_p": float(chi2.sf(statistic, len(ok) - 1))})
        out.append(entry)
    return out


def study_coupling(out: str | Path, *, quick: bool = False, twins: int | None = None, jobs: int = 1,
                   scheduler: str | None = None, seed: int = 0, reference: bool | None = None,
                   progress: Progress | None = None) -> pd.DataFrame:
    """Linear fits of nonlinear twins (drift, coupling) and the model selection both ways.

    Parameters
    ----------
    out : str or pathlib.Path
        Output folder: ``coupling_selection.csv``, ``coupling_choice.csv``, ``coupling_drift.csv``,
        ``coupling_correlations.csv``, ``coupling_steps.csv``, ``coupling_reference.csv`` (with
        the reference subject), ``coupling.png`` and the twins' trials in ``twins/``.
    quick : bool, optional
        One twin per family on two steps of 3 periods, no reference subject (for the suite).
    twins : int, optional
        Twins per family (default 10; 1 with ``quick``).
    jobs : int, optional
        joblib workers (or the workers of ``scheduler="local"``), default 1.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"``; None (default) uses joblib.
    seed : int, optional
        Seed of the twins (default 0).
    reference : bool, optional
        Fit the shipped reference subject too (default: unless ``quick``).
    progress : Progress, optional
        ``progress(done, total, message)`` after each fit.

    Returns
    -------
    pandas.DataFrame
        ``coupling_selection.csv``: a row per trial and candidate (family, twin, candidate,
        candidate_family, rss, n_obs, k, aic, bic, white_steps, fitted_steps, converged_steps,
        seconds, mode, chosen_bic, chosen_aic).

    Raises
    ------
    CommandError
        If ``scheduler`` is not a scheduler address.
    SchedulerError
        If a worker dies or the scheduler is lost.
    """
    check_scheduler(scheduler)  # before any twin is simulated: a wrong address costs nothing
    progress = progress or lines()
    out = Path(out)
    (out / "twins").mkdir(parents=True, exist_ok=True)
    n = twins if twins is not None else (1 if quick else 10)
    frequencies, periods = ((0.2, 0.6), 3) if quick else (TWIN_FREQUENCIES, TWIN_PERIODS)
    made = make_twins(n, seed=seed)
    paths = {twin.name: write_twin(twin, out / "twins", frequencies, periods) for twin in made}
    tasks = [(str(paths[twin.name].resolve()), candidate, False) for twin in made for candidate in CANDIDATES]
    labels = [f"{twin.name}, {candidate}" for twin in made for candidate in CANDIDATES]
    with_reference = (not quick) if reference is None else reference
    if with_reference:
        from dipfit import datasets

        reference_path = str(datasets.path("reference_subject.csv").resolve())
        tasks += [(reference_path, candidate, True, REFERENCE_STEPS) for candidate in CANDIDATES]
        labels += [f"reference subject, {candidate}" for candidate in CANDIDATES]
    progress(0, 0, f"coupling: {len(made)} twins written ({', '.join(f'{n} {f}' for f in FAMILIES)}), "
                   f"{len(tasks)} fits" + (" (with the reference subject's)" if with_reference else ""))
    finished = []

    def report(k: int, result: dict) -> None:
        finished.append(k)
        progress(len(finished), len(tasks), f"{labels[k]}: {result['white_steps']} of {len(result['rows'])} steps "
                                            f"white, {result['seconds']:.0f} s")

    results = run_tasks(fit_candidate, tasks, jobs=jobs, scheduler=scheduler, on_result=report)

    selection, steps, drift = [], [], []
    trials = [(twin.family, twin.name, twin) for twin in made] + ([("reference", "reference subject", None)]
                                                                 if with_reference else [])
    for t, (family, name, twin) in enumerate(trials):
        for c, candidate in enumerate(CANDIDATES):
            result = results[t * len(CANDIDATES) + c]
            aic, bic = _criteria(result)
            selection.append({"family": family, "twin": name, "candidate": candidate,
                              "candidate_family": CANDIDATES[candidate][0], "rss": result["rss"],
                              "n_obs": result["n_obs"], "k": result["k"], "aic": aic, "bic": bic,
                              "white_steps": result["white_steps"], "fitted_steps": result["fitted_steps"],
                              "converged_steps": result["converged_steps"],
                              "seconds": result["seconds"], "mode": result["mode"]})
            rows = pd.DataFrame(result["rows"])
            steps += [{"family": family, "twin": name, "candidate": candidate, **row} for row in result["rows"]]
            if candidate == "linear per-step" and twin is not None:
                drift += _drift(rows, twin)
    selection = pd.DataFrame(selection)
    selection["chosen_bic"] = False
    selection["chosen_aic"] = False
    for _, group in selection.groupby("twin", sort=False):
        selection.loc[choose(group, "bic").name, "chosen_bic"] = True
        selection.loc[choose(group, "aic").name, "chosen_aic"] = True
    steps = pd.DataFrame(steps)
    drift = pd.DataFrame(drift)
    twins_only = selection[selection.family != "reference"]
    choice = []
    for family, group in twins_only.groupby("family", sort=False):
        for criterion in ("bic", "aic"):
            chosen = group[group[f"chosen_{criterion}"]]
            counts = chosen.candidate_family.value_counts()
            choice.append({"family": family, "criterion": criterion, "twins": len(chosen),
                           "generating_chosen": int(counts.get(family, 0)),
                           **{f"chose_{f}": int(counts.get(f, 0)) for f in FAMILIES}})
    choice = pd.DataFrame(choice)
    linear_fits = steps[(steps.candidate == "linear per-step") & (steps.family != "reference")]
    correlations = []
    for (family, name), group in linear_fits.groupby(["family", "twin"], sort=False):
        for a, b in PAIRS:
            values = group[f"corr_{a}_{b}"].to_numpy(float)
            correlations.append({"family": family, "twin": name, "pair": f"{a}/{b}",
                                 "median": float(np.nanmedian(values)) if np.isfinite(values).any() else np.nan,
                                 "min": float(np.nanmin(values)) if np.isfinite(values).any() else np.nan,
                                 "max": float(np.nanmax(values)) if np.isfinite(values).any() else np.nan})
    correlations = pd.DataFrame(correlations)
    write_table(selection, out / "coupling_selection.csv")
    write_table(choice, out / "coupling_choice.csv")
    write_table(drift, out / "coupling_drift.csv")
    write_table(correlations, out / "coupling_correlations.csv")
    write_table(steps, out / "coupling_steps.csv")
    if with_reference:
        write_table(selection[selection.family == "reference"], out / "coupling_reference.csv")
    _figure(linear_fits, made, choice, out / "coupling.png")
    for _, row in choice[choice.criterion == "bic"].iterrows():
        progress(0, 0, f"coupling: {row.family} twins: the {row.family} family chosen by BIC for "
                       f"{row.generating_chosen} of {row.twins}")
    return selection


def _figure(linear_fits: pd.DataFrame, twins: list[Twin], choice: pd.DataFrame, path: Path) -> None:
    """The paper's linear fits of each family's twins (stiffness and damping relative to the
    upright values, against frequency) and how often each family is chosen."""
    truth = {twin.name: dict(zip(GAIN_NAMES, twin.gains.to_vector(), strict=True)) for twin in twins}
    colours = dict(zip(FAMILIES, ("0.35", "tab:red", "tab:blue"), strict=True))
    fig, axes = plt.subplots(1, 5, figsize=(17.0, 3.8), layout="constrained")
    for ax, name in zip(axes[:4], PASSIVE, strict=True):
        for (family, twin), group in linear_fits.groupby(["family", "twin"], sort=False):
            ok = group[group[f"{name}_flag"] == "ok"]
            ax.plot(ok.frequency_hz, 100 * (ok[name] / truth[twin][name] - 1), "o-", ms=3, lw=0.9,
                    color=colours[family], label=family)
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))
        ax.legend(unique.values(), unique.keys(), fontsize=7)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(f"linear per-step fit: {name}", loc="left", fontsize=9)
        ax.set_xlabel("target frequency [Hz]")
        ax.set_ylabel("estimate / upright value - 1 [%]")
        ax.grid(alpha=0.3)
    bic = choice[choice.criterion == "bic"].set_index("family")
    bottom = np.zeros(len(bic))
    for family in FAMILIES:
        counts = bic[f"chose_{family}"].to_numpy(float)
        axes[4].bar(bic.index, counts, bottom=bottom, color=colours[family], label=f"chose {family}")
        bottom += counts
    axes[4].set_xlabel("generating family")
    axes[4].set_ylabel("twins [count]")
    axes[4].set_title("model chosen by BIC", loc="left", fontsize=9)
    axes[4].legend(fontsize=7)
    save(fig, path)
