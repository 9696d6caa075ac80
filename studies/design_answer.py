"""How far the paper's protocol is from the best one for the passive stiffnesses: measured by design.

For each body (the paper's subject and bodies drawn as in ``studies/design_validation.py``):

1. the predicted standard errors of the stiffnesses (ankle and hip) from the paper's protocol
   (12 steps of 10 periods, 0.10 m, 436 s), pooled over the steps (the whole-trial fit with the
   gains shared: ``dipfit.design.predict(..., shared=GAIN_NAMES)``);
2. the targeted design of the stiffnesses in the paper's 436 s (``optimal_design``, the CoP kept
   inside the base of support as the paper's protocol keeps it: ``--margin 0``), and its
   predicted standard errors (the designed protocol simulated and predicted as a whole);
3. the shortest budget (bisected to ``--resolution``) whose design reaches the paper's precision for both;
4. with ``--seeds N``: the Monte-Carlo confirmation, N noisy twins of the paper's protocol, of
   the 436 s design and of the shortest design fitted whole-trial with the gains shared, the
   spread of the stiffness estimates against the prediction (``monte_carlo.csv`` keeps each fit:
   a run resumes where it stopped).

Writes ``design_answer.csv`` and ``summary.md`` into ``--out``. Run:
``python studies/design_answer.py [--bodies 3] [--seeds 0] [--out study-design-answer]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dipfit import DIP, ClosedLoop, stepped
from dipfit.controller import GAIN_NAMES
from dipfit.design import optimal_design, predict
from dipfit.errors import DesignError
from dipfit.fitting import fit
from dipfit.io.trial import Trial
from dipfit.metrics import butterworth
from dipfit.protocols import Protocol
from dipfit.simulation import simulate

TARGET = ("stiffness_ankle", "stiffness_hip")
NOISE_SEED = 2026


def _bodies(count: int) -> list[dict]:
    import importlib.util

    spec = importlib.util.spec_from_file_location("design_validation", Path(__file__).with_name("design_validation.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.bodies(count)


def pooled_se(loop, protocol, noise) -> pd.Series:
    return predict(loop, protocol, noise=noise, shared=GAIN_NAMES).pooled().set_index("parameter").se


def _protocol_key(protocol) -> str:
    """A protocol's steps and amplitude, as the Monte-Carlo cache keys them."""
    return (";".join(f"{f:g}" for f in protocol.frequencies) + "|"
            + ";".join(f"{b:.6f}" for b in protocol.boundaries) + f"|{protocol.amplitude:g}")


def monte_carlo(loop, protocol, noise, seeds: int, body_index: int, tag: int,
                cache: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness estimates and their fitted standard errors (seeds, 2) of noisy twins fitted
    whole-trial with the gains shared.

    With ``cache`` (a CSV), each twin's fit is appended to it as it ends and is read back instead
    of refitted when the same body, protocol, noise and seed come again: a long run can be
    resumed, and the paper's protocol is fitted once for all the designs it is compared with.
    """
    key = _protocol_key(protocol)
    done = {}
    if cache is not None and cache.exists():
        old = pd.read_csv(cache, keep_default_na=True)
        old = old[(old.body == body_index) & (old.protocol == key) & (old.noise == noise.describe())]
        done = {int(r.seed): r for r in old.itertuples()}
    clean = simulate(loop, protocol)
    data = clean.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    out, ses = [], []
    for seed in range(seeds):
        if seed in done:
            r = done[seed]
            out.append([r.stiffness_ankle, r.stiffness_hip])
            ses.append([r.stiffness_ankle_se, r.stiffness_hip_se])
            continue
        rng = np.random.default_rng([NOISE_SEED, body_index, tag, seed])
        noisy = data.copy()
        angles = data[["ankle_rad", "hip_rad"]].to_numpy() + rng.normal(0, np.radians(noise.sd_deg), (len(data), 2))
        if noise.lowpass_hz is not None:  # as the motion capture filters, and as the prediction assumed
            angles = butterworth(angles, noise.lowpass_hz, 100.0, order=noise.order)
        noisy[["ankle_rad", "hip_rad"]] = angles
        trial = Trial(Path(f"twin-{body_index}-{tag}-{seed}"), noisy, loop.dip.body, 100.0, "design twin")
        started = time.perf_counter()
        table = fit(trial, mode="whole-trial", shared=GAIN_NAMES, progress=False)
        first = table.results[0]
        values = [first.gains.to_vector()[GAIN_NAMES.index(n)] if first.success else np.nan for n in TARGET]
        se = [first.se[GAIN_NAMES.index(n)] if first.success else np.nan for n in TARGET]
        seconds = time.perf_counter() - started
        print(f"    seed {seed}: {table.mode}, {first.status}, {seconds:.0f} s, "
              f"{', '.join(f'{v:.2f}' for v in values)}", flush=True)
        out.append(values)
        ses.append(se)
        if cache is not None:
            row = pd.DataFrame([{"body": body_index, "protocol": key, "noise": noise.describe(), "seed": seed,
                                 "status": first.status, "seconds": seconds,
                                 "stiffness_ankle": values[0], "stiffness_hip": values[1],
                                 "stiffness_ankle_se": se[0], "stiffness_hip_se": se[1]}])
            row.to_csv(cache, mode="a", header=not cache.exists(), index=False)
    return np.array(out), np.array(ses)


def _shortest(loop, paper: pd.Series, noise, margin: float, resolution: float, full):
    """(budget [s], design, its pooled SEs) of the shortest targeted design found, by bisection
    between no time and the paper's 436 s, whose predicted SEs of both stiffnesses are at most the
    paper's protocol's; None if even the 436 s design (``full``: it and its SEs) does not reach
    them."""
    def attempt(budget):
        design = optimal_design(loop, budget=budget, objective="targeted", parameters=TARGET, margin=margin,
                                noise=noise)
        se = pooled_se(loop, design.protocol, noise)
        reached = all(se[n] <= paper[n] for n in TARGET)
        print(f"  {budget:.0f} s: {'reaches' if reached else 'misses'} the paper's precision "
              f"({', '.join(f'{se[n]:.3f}' for n in TARGET)})", flush=True)
        return reached, design, se

    low, high = 0.0, float(stepped().duration)
    design, se = full
    if not all(se[n] <= paper[n] for n in TARGET):
        return None
    best = (high, design, se)
    while high - low > resolution:
        middle = 0.5 * (low + high)
        try:
            reached, design, se = attempt(middle)
        except DesignError:  # too short for any safe step
            reached = False
        if reached:
            high, best = middle, (middle, design, se)
        else:
            low = middle
    return best


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bodies", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=0, help="Monte-Carlo twins per protocol (default none)")
    parser.add_argument("--resolution", type=float, default=15.0,
                        help="the shortest budget reaching the paper's precision is bisected to this [s]")
    parser.add_argument("--margin", type=float, default=0.0)
    parser.add_argument("--only", help="the bodies to run, by index (0: the paper's subject), e.g. 1,2")
    parser.add_argument("--cache", help="the Monte-Carlo fits' cache (default OUT/monte_carlo.csv)")
    parser.add_argument("--from-cache", metavar="CSV",
                        help="no run: the Monte-Carlo table and figure of the fits in this cache, into --out")
    parser.add_argument("--report", nargs="+", metavar="CSV",
                        help="no run: the summary and figure of these design_answer.csv files, into --out")
    parser.add_argument("--out", default="study-design-answer")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_cache:
        table = cache_table(Path(args.from_cache), args.bodies)
        table.to_csv(out / "design_answer_cache.csv", index=False)
        cache_report(table, out)
        return
    if args.report:
        report(pd.concat([pd.read_csv(path) for path in args.report], ignore_index=True), out)
        return
    cache = Path(args.cache) if args.cache else out / "monte_carlo.csv"
    only = {int(i) for i in args.only.split(",")} if args.only else None
    rows = []
    for b, case in enumerate(_bodies(args.bodies)):
        if only is not None and b not in only:
            continue
        loop = ClosedLoop(DIP(case["body"]), case["gains"])
        noise = case["noise"]
        started = time.perf_counter()
        paper = pooled_se(loop, stepped(), noise)
        design = optimal_design(loop, budget=436.0, objective="targeted", parameters=TARGET, margin=args.margin,
                                noise=noise)
        designed = pooled_se(loop, design.protocol, noise)
        print(design.orders[["order", "sequence_value", "safe", "chosen"]].to_string(index=False)
              + f"\n  (the steps from standing: {design.value:.4g})", flush=True)
        shortest = _shortest(loop, paper, noise, args.margin, args.resolution, (design, designed))
        row = {"body": case["name"], "noise": noise.describe(),
               "design_436": "; ".join(f"{f:g} Hz x {p}" for f, p in zip(design.steps.frequency_hz,
                                                                         design.steps.periods, strict=True)),
               "design_amplitude_m": design.protocol.amplitude, "design_seconds": design.seconds,
               "design_order": design.order,
               "shortest_budget_s": shortest[0] if shortest else np.nan,
               "shortest_design": ("; ".join(f"{f:g} Hz x {p}" for f, p in zip(shortest[1].steps.frequency_hz,
                                                                               shortest[1].steps.periods, strict=True))
                                   + f" at {shortest[1].protocol.amplitude:g} m, {shortest[1].order}")
               if shortest else ""}
        for n in TARGET:
            row[f"{n}_paper_se"] = paper[n]
            row[f"{n}_design_se"] = designed[n]
            row[f"{n}_gain"] = paper[n] / designed[n]
            row[f"{n}_shortest_se"] = shortest[2][n] if shortest else np.nan
        print(f"{case['name']}: {time.perf_counter() - started:.0f} s; paper {paper[list(TARGET)].round(3).tolist()}, "
              f"design {designed[list(TARGET)].round(3).tolist()} ({row['design_436']} at "
              f"{design.protocol.amplitude:g} m); the paper's precision in {row['shortest_budget_s']} s", flush=True)
        if args.seeds:
            runs = [("paper", stepped(), paper), ("design", design.protocol, designed)]
            if shortest and shortest[0] < stepped().duration:
                runs.append(("shortest", shortest[1].protocol, shortest[2]))
            for tag, (name, protocol, predicted) in enumerate(runs):
                print(f"  Monte-Carlo, {name} protocol:", flush=True)
                estimates, fitted = monte_carlo(loop, protocol, noise, args.seeds, b, tag,
                                                 cache=cache)
                for j, n in enumerate(TARGET):
                    row[f"{n}_{name}_fitted_se"] = float(np.nanmedian(fitted[:, j]))
                    row[f"{n}_{name}_spread"] = float(np.nanstd(estimates[:, j], ddof=1))
                    row[f"{n}_{name}_spread_over_predicted"] = row[f"{n}_{name}_spread"] / predicted[n]
                    row[f"{n}_{name}_predicted_se"] = float(predicted[n])
                row[f"{name}_converged"] = int(np.sum(np.isfinite(estimates[:, 0])))
                row[f"{name}_seeds"] = args.seeds
        rows.append(row)
        pd.DataFrame(rows).to_csv(out / "design_answer.csv", index=False)
    report(pd.DataFrame(rows), out)


def _protocol_of(key: str) -> Protocol:
    """The protocol a Monte-Carlo cache key names (``_protocol_key``)."""
    freqs, bounds, amplitude = key.split("|")
    return Protocol("stepped", tuple(float(f) for f in freqs.split(";")),
                    tuple(float(b) for b in bounds.split(";")), float(amplitude))


def _steps_text(protocol: Protocol) -> str:
    periods = np.diff(protocol.boundaries) * np.asarray(protocol.frequencies)
    return "; ".join(f"{f:g} Hz x {p:.0f}" for f, p in zip(protocol.frequencies, periods, strict=True))


def cache_table(cache: Path, count: int) -> pd.DataFrame:
    """The Monte-Carlo confirmation from the fits in ``cache`` alone, whatever number of seeds each
    protocol reached: per body, its protocols (the paper's; of the others, the longest is the
    436 s design, a shorter one the shortest design), each protocol's predicted pooled SEs of the
    stiffnesses (predicted again here), the spread of the converged fits' estimates and their
    median fitted SE."""
    fits = pd.read_csv(cache)
    paper_key = _protocol_key(stepped())
    cases = _bodies(count)
    rows = []
    for b, group in fits.groupby("body"):
        case = cases[int(b)]
        loop = ClosedLoop(DIP(case["body"]), case["gains"])
        keys = sorted(group.protocol.unique(), key=lambda k: -_protocol_of(k).duration)
        others = [k for k in keys if k != paper_key]
        tags = {paper_key: "paper"} | dict(zip(others, ("design", "shortest"), strict=False))
        row = {"body": case["name"], "noise": case["noise"].describe()}
        for key, tag in tags.items():
            protocol = _protocol_of(key)
            done = group[group.protocol == key].drop_duplicates("seed")
            ok = done[np.isfinite(done.stiffness_ankle)]
            predicted = pooled_se(loop, protocol, case["noise"])
            row[f"{tag}_protocol"] = _steps_text(protocol) + f" at {protocol.amplitude:g} m"
            row[f"{tag}_duration_s"] = protocol.duration
            row[f"{tag}_converged"], row[f"{tag}_seeds"] = len(ok), len(done)
            row[f"{tag}_statuses"] = ", ".join(f"{k} {v}" for k, v in done.status.value_counts().items())
            for n in TARGET:
                row[f"{n}_{tag}_se"] = float(predicted[n])
                row[f"{n}_{tag}_spread"] = float(np.std(ok[n], ddof=1)) if len(ok) > 2 else np.nan
                row[f"{n}_{tag}_fitted_se"] = float(np.median(ok[f"{n}_se"])) if len(ok) else np.nan
                row[f"{n}_{tag}_spread_over_predicted"] = row[f"{n}_{tag}_spread"] / row[f"{n}_{tag}_se"]
        row["shortest_budget_s"] = row.get("shortest_duration_s", np.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def cache_report(table: pd.DataFrame, out: Path) -> None:
    """summary.md (the Monte-Carlo table) and design_answer.png of ``cache_table``."""
    lines = ["| body | protocol | s | converged | predicted SE (ankle, hip) [N m/rad] | spread | spread / predicted | "
             "fitted SE (median) / predicted |", "|---|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        for tag in ("paper", "design", "shortest"):
            if not isinstance(r.get(f"{tag}_protocol"), str):
                continue
            lines.append(f"| {r.body} | {tag} | {r[f'{tag}_duration_s']:.0f} | {r[f'{tag}_converged']:.0f}/"
                         f"{r[f'{tag}_seeds']:.0f} ({r[f'{tag}_statuses']}) | "
                         + ", ".join(f"{r[f'{n}_{tag}_se']:.3g}" for n in TARGET) + " | "
                         + ", ".join(f"{r[f'{n}_{tag}_spread']:.3g}" for n in TARGET) + " | "
                         + ", ".join(f"{r[f'{n}_{tag}_spread_over_predicted']:.2f}" for n in TARGET) + " | "
                         + ", ".join(f"{r[f'{n}_{tag}_fitted_se'] / r[f'{n}_{tag}_se']:.2f}" for n in TARGET)
                         + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    answer_figure(table, out / "design_answer.png")


def report(table: pd.DataFrame, out: Path) -> None:
    """summary.md (the answer and its Monte-Carlo confirmation) and design_answer.png into ``out``."""
    lines = ["| body | SE paper (ankle, hip) [N m/rad] | SE design 436 s | gain | design | paper's precision in |",
             "|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        lines.append(f"| {r.body} | {r.stiffness_ankle_paper_se:.3g}, {r.stiffness_hip_paper_se:.3g} | "
                     f"{r.stiffness_ankle_design_se:.3g}, {r.stiffness_hip_design_se:.3g} | "
                     f"{r.stiffness_ankle_gain:.2f}, {r.stiffness_hip_gain:.2f} | {r.design_436} at "
                     f"{r.design_amplitude_m:g} m, {r.design_order} | {r.shortest_budget_s:.0f} s "
                     f"({r.shortest_design}) |")
    lines += ["", "| body | protocol | converged | spread (ankle, hip) [N m/rad] | spread / predicted | "
              "fitted SE (median) / predicted |", "|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        for tag in ("paper", "design", "shortest"):
            if f"{tag}_converged" not in r or not np.isfinite(r[f"{tag}_converged"]):
                continue
            lines.append(f"| {r.body} | {tag} | {r[f'{tag}_converged']:.0f}/{r[f'{tag}_seeds']:.0f} | "
                         + ", ".join(f"{r[f'{n}_{tag}_spread']:.3g}" for n in TARGET) + " | "
                         + ", ".join(f"{r[f'{n}_{tag}_spread_over_predicted']:.2f}" for n in TARGET) + " | "
                         + ", ".join(f"{r[f'{n}_{tag}_fitted_se'] / r[f'{n}_{tag}_predicted_se']:.2f}"
                                     for n in TARGET) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    if "paper_converged" in table:
        answer_figure(table, out / "design_answer.png")


def figure(path: Path) -> None:
    """docs/img/design_paper_se.png: the paper's protocol's predicted relative standard errors per
    step (whole-trial fit, the paper's subject, 0.1 deg white noise), not-identifiable marked."""
    from matplotlib.figure import Figure

    from dipfit import Body

    loop = ClosedLoop(DIP(Body.paper_subject()))
    table = predict(loop, stepped()).table
    fig = Figure(figsize=(9, 4.2), layout="constrained")
    ax = fig.add_subplot()
    top = 1.0
    for name, group in table.groupby("parameter", sort=False):
        shown = group.relative_se.replace(np.inf, np.nan)
        line, = ax.semilogy(group.frequency_hz, 100 * shown, "o-", label=name, ms=4)
        gone = group[~np.isfinite(group.relative_se)]
        if len(gone):
            ax.plot(gone.frequency_hz, np.full(len(gone), 100 * top), "x", color=line.get_color(), ms=8)
    ax.set_xlabel("step frequency [Hz]")
    ax.set_ylabel("predicted standard error [% of the value]")
    ax.set_title("The paper's protocol, its subject, 0.1 deg of noise: x = structurally unidentifiable")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.savefig(path, dpi=110)


def answer_figure(table: pd.DataFrame, path: Path) -> None:
    """docs/img/design_answer.png: per body and stiffness, the predicted standard error of the
    paper's protocol, of the 436 s design and of the shortest design reaching the paper's
    precision (bars), and the spread of the Monte-Carlo twins' estimates (dots, with the 90 %
    interval of a standard deviation from that many converged fits)."""
    from matplotlib.figure import Figure
    from scipy.stats import chi2

    protocols = [("paper", "the paper's 436 s", "0.75"), ("design", "design, 436 s", "tab:blue"),
                 ("shortest", "the shortest design reaching the paper's precision (budget below)", "tab:orange")]
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    x = np.arange(len(table))
    for ax, name in zip(axes, TARGET, strict=True):
        for i, (tag, label, colour) in enumerate(protocols):
            if f"{name}_{tag}_se" not in table:
                continue
            predicted = table[f"{name}_{tag}_se"].to_numpy(float)
            ax.bar(x + (i - 1) * 0.27, predicted, 0.25, color=colour, label=f"{label}: predicted")
            spread = table.get(f"{name}_{tag}_spread")
            if spread is None:
                continue
            n = table[f"{tag}_converged"].to_numpy(float)
            spread = spread.to_numpy(float)
            low = spread * np.sqrt((n - 1) / chi2.ppf(0.95, n - 1))
            high = spread * np.sqrt((n - 1) / chi2.ppf(0.05, n - 1))
            shown = np.isfinite(spread)
            ax.errorbar((x + (i - 1) * 0.27)[shown], spread[shown],
                        yerr=[(spread - low)[shown], (high - spread)[shown]], fmt="o", color="k", ms=4,
                        capsize=2, label="Monte-Carlo spread (90 % interval)" if i == 0 else None)
        names = [f"{b.split(' (')[0]}\nshortest {s:.0f} s" if np.isfinite(s) else f"{b.split(' (')[0]}\nnot reached"
                 for b, s in zip(table.body, table.shortest_budget_s, strict=True)]
        ax.set_xticks(x, names, fontsize=8)
        ax.set_ylabel(f"standard error of {name} [N m/rad]")
        ax.set_title(name.replace("_", " "))
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
