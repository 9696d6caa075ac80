"""The ``dipfit`` command line. The only module that knows about terminals and exit codes.

Every command exits 0 on success. Every failure is one line on stderr, ``dipfit COMMAND: ...``:

- a [`DipfitError`][dipfit.errors.DipfitError] (bad input, an output folder that cannot take the results,
  a lost scheduler), an ``OSError`` or a ``MemoryError``: the line names the file or option, the
  problem and the fix; exit 2, and the output folder is left as it was (docs/failures.md);
- a bad option: argparse's message on one line; exit 2;
- Ctrl-C (SIGINT) or SIGTERM: "interrupted" / "terminated"; exit 130 / 143; nothing half-done
  is written (a cohort keeps the fits it finished and resumes from them);
- anything else is a bug in dipfit and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
import math
import re
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from dipfit._names import BOS_NAMES, GAIN_NAMES, MAX_STARTS, PASSIVE, PASSIVE_MODELS, STRATEGY_NAMES, STUDY_NAMES
from dipfit.anthropometrics import PAPER_SUBJECT, Body
from dipfit.errors import CommandError, DipfitError, DipfitWarning

#: What each command is known to write into --out before it runs (checked before the run starts,
#: so that a user's file of that name refuses the run at once; the full list is checked at the end).
PRODUCES = {
    "simulate-stepped": ("trajectory.csv", "steps.csv", "summary.json", "steps.png", "timeseries.png"),
    "simulate-chirp": ("trajectory.csv", "summary.json", "chirp.png", "hysteresis.png"),
    "fit": ("gains.csv", "correlations.csv", "gains.png", "summary.json"),
    "analyze": ("steps.csv", "torques.csv", "summary.json", "steps.png"),
    "cohort": ("cohort_gains.csv", "cohort_summary.csv", "cohort.png"),
    "demo": ("analysis/steps.csv", "analysis/summary.json", "fit/gains.csv", "stepped/trajectory.csv"),
    "design": ("design.csv", "target.csv", "predicted_se.csv", "predicted_steps.csv", "candidates.csv",
               "orders.csv", "summary.json"),
}


#: --help of --subject (body, simulate, import): one file format, described once.
SUBJECT_HELP = ("subject JSON: id, mass_kg, height_m, foot_length_m (optionally table, body), a trial sidecar, "
                "or `dipfit body --json`'s output (docs/data.md, 'Subject files')")

#: --help of --trust-posture (analyze, fit).
TRUST_POSTURE_HELP = ("read angles that look like degrees (a posture or a head motion no one standing makes, "
                      "mended by numpy.radians) or a head_m of reversed sign with a warning instead of refusing "
                      "the trial: for angles you know are right (docs/failures.md). Malformed files are "
                      "refused either way")


class _Parser(argparse.ArgumentParser):
    """argparse with its error on one line (usage is what ``--help`` is for)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Version(argparse.Action):
    """``--version``: "dipfit X.Y.Z", looked up only when asked (importlib.metadata is slow to import)."""

    def __init__(self, option_strings, dest, **options) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="show program's version number and exit")

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        import dipfit

        print(f"dipfit {dipfit.__version__}")
        parser.exit()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean-up runs."""


def _trial_inputs(path: str) -> list[Path]:
    trial = Path(path)
    return [trial, trial.with_suffix(".json")]


def _body_command(args: argparse.Namespace) -> int:
    if args.subject is not None:
        given = [f"--{name.replace('_', '-')}" for name in ("mass", "height", "foot_length", "table")
                 if getattr(args, name) is not None]
        if given:  # the file's body would be printed and the options dropped without a word
            raise CommandError(f"--subject {args.subject} and {', '.join(given)}: the file gives the whole body; "
                               "use one or the other")
        from dipfit.io.files import load_subject

        body = load_subject(args.subject)
    else:
        body = Body.from_anthropometrics(PAPER_SUBJECT["mass"] if args.mass is None else args.mass,
                                         PAPER_SUBJECT["height"] if args.height is None else args.height,
                                         foot_length=PAPER_SUBJECT["foot_length"] if args.foot_length is None
                                         else args.foot_length, table=args.table or "winter")
    if args.json:
        print(body.to_json())
        return 0
    rows = [
        ("legs", "mass", body.legs.mass, "kg"), ("legs", "length", body.legs.length, "m"),
        ("legs", "com", body.legs.com, "m from ankle"), ("legs", "inertia", body.legs.inertia, "kg m^2"),
        ("trunk", "mass", body.trunk.mass, "kg"), ("trunk", "length", body.trunk.length, "m"),
        ("trunk", "com", body.trunk.com, "m from hip"), ("trunk", "inertia", body.trunk.inertia, "kg m^2"),
        ("foot", "mass", body.foot.mass, "kg"), ("foot", "com_x", body.foot.com_x, "m from ankle"),
        ("foot", "ankle_height", body.foot.ankle_height, "m"), ("foot", "heel", body.foot.heel, "m"),
        ("foot", "toe", body.foot.toe, "m"),
    ]
    for part, field, value, unit in rows:
        print(f"{part + '.' + field:<18} {value:10.4f}  {unit}")
    print(f"{'total mass':<18} {body.mass:10.4f}  kg")
    return 0


def _frequencies(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give frequencies in Hz separated by commas") from None
    if not values:
        raise argparse.ArgumentTypeError("give at least one frequency in Hz")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise argparse.ArgumentTypeError(f"{text!r}: {', '.join(f'{v:g}' for v in twice)} Hz given more than once; "
                                         "give each frequency once")
    return values


def _starts(text: str) -> int:
    """--starts: 0 to MAX_STARTS space-filling starts a step (each a solve of its own)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_STARTS:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of starts from 0 to {MAX_STARTS}")
    return value


def _jobs(text: str) -> int:
    """--jobs: 1 or more workers, at most four per CPU (each worker is a process with its own NLPs)."""
    import os

    limit = 4 * (os.cpu_count() or 1)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= limit:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of workers from 1 to {limit} "
                                         f"(four per CPU of this machine)")
    return value


def _prior_members(text: str) -> int:
    """--prior of dipfit design: the subject and N-1 other members, a whole number N >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of members, at least 1 (1: the subject "
                                         "alone)")
    return value


def _parameter_names(text: str) -> list[str]:

    names = list(PASSIVE) if text.strip() == "passive" else [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in GAIN_NAMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown parameters {unknown}; choose from {', '.join(GAIN_NAMES)}")
    return names


def _protocol_name(text: str) -> str:
    """``--protocol``: a protocol's name, or a designed protocol's CSV."""
    if text in ("stepped", "chirp-up", "chirp-down") or text.endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: choose stepped, chirp-up, chirp-down or a design.csv file")


def _float_list(text: str) -> list[float]:
    """A comma-separated list of numbers."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give numbers separated by commas") from None
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r}: give at least one number")
    return values


def _period_range(text: str) -> tuple[int, int]:
    """``--periods FEWEST,MOST`` of dipfit design: two whole numbers, 3 <= FEWEST <= MOST."""
    try:
        low, high = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give the fewest and most periods, e.g. 3,20") from None
    if not 3 <= low <= high:
        raise argparse.ArgumentTypeError(f"{text!r}: need 3 <= fewest <= most (the fit needs a step to span two "
                                         "whole periods)")
    return low, high


def _design_command(args: argparse.Namespace) -> int:
    from dipfit.controller import ClosedLoop
    from dipfit.design import Noise, write_design
    from dipfit.io.files import load_gains, load_subject
    from dipfit.io.outputs import output_folder
    from dipfit.model import DIP

    body = load_subject(args.subject) if args.subject else Body.paper_subject()
    gains = load_gains(args.gains) if args.gains else None
    if args.objective == "targeted" and not args.parameters:
        raise CommandError("--objective targeted needs --parameters (for example stiffness_ankle,stiffness_hip)")
    if not (args.rate >= 50):  # NaN too; the fit needs at most 0.02 s between samples (50 Hz)
        raise CommandError(f"--rate {args.rate:g} Hz: give the lab's sampling rate, at least 50 Hz (the fit's limit)")
    noise = Noise(args.noise_sd, args.lowpass)
    loop = ClosedLoop(DIP(body), gains)
    inputs = [Path(p) for p in (args.subject, args.gains) if p]
    with output_folder(args.out, inputs=inputs, produces=PRODUCES["design"]) as staging:
        with _progress("design") as progress:
            summary = write_design(loop, staging, budget=args.budget, objective=args.objective,
                                   parameters=args.parameters, frequencies=args.frequencies, periods=args.periods,
                                   amplitudes=args.amplitudes, margin=args.margin,
                                   noise=noise, sample_rate=args.rate, prior=args.prior, order=args.order,
                                   progress=progress)
    paper = (f"{summary['paper_criterion']:.4g}" if math.isfinite(summary["paper_criterion"])
             else "not among the candidates")
    print(f"wrote {args.out}/: {summary['steps']} steps, {summary['duration_s']:.0f} s of a {summary['budget_s']:g} s "
          f"budget at {summary['amplitude_m']:g} m, run {summary['order']}; criterion {summary['objective']} "
          f"{summary['sequence_criterion']:.4g} predicted as one sequence ({summary['criterion']:.4g} from its steps "
          f"alone; the paper's protocol: {paper}); {summary['seconds']:.0f} s")
    for step in summary["dropped_steps"]:
        print(f"dipfit design: left out {step['frequency_hz']:g} Hz at {step['amplitude_m']:g} m: in every order "
              "tried the design's sequence took the centre of pressure past --margin there", file=sys.stderr)
    if not summary["sequence_safe"]:
        low, high = summary["sequence_cop_m"]
        print(f"dipfit design: warning: run as one sequence, the design takes the centre of pressure to "
              f"[{low:.3f}, {high:.3f}] m, beyond the --margin {args.margin:g} m inside the base of support "
              f"{summary['base_of_support_m']} m (each step alone stayed inside); try a larger --margin or smaller "
              "--amplitudes", file=sys.stderr)
    return 0


def _simulate_command(args: argparse.Namespace) -> int:
    import gc

    # A command of about a second: no garbage collection while it imports and simulates (a tenth
    # of the imports' time, measured), and none inherited by the figure worker.
    collecting = gc.isenabled()
    gc.disable()
    try:
        import numpy  # noqa: F401  (imported once, for this process and the figure worker)

        from dipfit.parallel import Figures

        # The figure worker forks now, so that it imports matplotlib while this process imports
        # CasADi and simulates (it is killed if the run fails before it is handed over).
        figures = Figures(parallel=True)
        try:
            return _simulate(args, figures)
        finally:
            figures.abort()
    finally:
        if collecting:
            gc.enable()


def _simulate(args: argparse.Namespace, figures) -> int:
    from dipfit.io.files import load_gains, read_subject
    from dipfit.io.outputs import output_folder
    from dipfit.jobs import run_simulation

    subject = read_subject(args.subject) if args.subject else None
    body = subject.body if subject is not None else Body.paper_subject()
    gains = load_gains(args.gains) if args.gains else None
    options = {}
    if args.amplitude is not None:
        options["amplitude"] = args.amplitude
    if args.offset is not None:
        options["offset"] = args.offset
    if args.protocol == "stepped":
        if args.frequencies is not None:
            options["frequencies"] = args.frequencies
        if args.periods is not None:
            if not args.periods >= 2:  # NaN too
                # The steps table measures each step over its whole periods after the first (the
                # transient): fewer than two leave it a header alone (measured: --periods 0.5).
                raise CommandError(f"--periods {args.periods:g}: give at least 2; each step is measured over its "
                                   "whole periods after the first")
            options["periods"] = args.periods
    elif args.frequencies is not None or args.periods is not None:
        raise CommandError("--frequencies and --periods apply to --protocol stepped only; "
                           "chirps take --chirp-duration")
    if args.protocol != "stepped" and args.chirp_duration is not None:
        options["duration"] = args.chirp_duration
    if args.protocol.endswith(".csv") and options:
        raise CommandError(f"--protocol {args.protocol}: a designed protocol gives its own steps and amplitude; "
                           "drop --amplitude, --offset and --chirp-duration")
    inputs = [Path(p) for p in (args.subject, args.gains, args.protocol if args.protocol.endswith(".csv") else None)
              if p]
    stepped = args.protocol == "stepped" or args.protocol.endswith(".csv")
    produces = PRODUCES["simulate-stepped" if stepped else "simulate-chirp"]
    with output_folder(args.out, inputs=inputs, produces=produces) as staging:
        try:
            summary = run_simulation(body, staging, protocol=args.protocol, gains=gains,
                                     saturation=not args.no_saturation, strategy=args.strategy, bos=args.bos,
                                     passive=args.passive, protocol_options=options, figures=figures,
                                     subject=str(subject.entry.get("id") or "") if subject is not None else "")
        except BaseException:
            # The figure worker stops before the staging folder is removed: a figure it saved
            # while the folder went would leave the folder, and --out, behind.
            figures.abort()
            raise
    _print_summary(summary, args.out)
    return 0


def _print_summary(summary: dict, out) -> None:
    transition = summary["transition_frequency_hz"]
    text = "none" if transition is None else f"{transition:.3f} Hz"
    state = "fell" if summary["fell"] else "stayed upright"
    passive = summary.get("passive", {}).get("name", "linear")
    joints = "" if passive == "linear" else f", {passive} passive joints"
    print(f"{summary['protocol']}, saturation {'on' if summary['saturation'] else 'off'}{joints}: {state}, "
          f"CoP inside the base of support: {summary['cop_inside_bos']}, transition: {text}")
    if summary.get("hysteresis_width_hz") is not None:
        print(f"up-chirp {summary['transition_up_hz']:.3f} Hz, down-chirp {summary['transition_down_hz']:.3f} Hz, "
              f"hysteresis {summary['hysteresis_width_hz']:.3f} Hz")
    print(f"wrote {out}/")


def _fit_command(args: argparse.Namespace) -> int:
    from dipfit.io import output_folder, read_trial
    from dipfit.jobs import run_fit

    trial = read_trial(args.trial, checks="warn" if args.trust_posture else "strict")
    with output_folder(args.out, inputs=_trial_inputs(args.trial), produces=PRODUCES["fit"]) as staging:
        from dipfit.fitting import FitOptions

        options = FitOptions(starts=args.starts, jobs=max(args.jobs, 1))
        with _progress("fit") as progress:
            table = run_fit(trial, staging, saturation=not args.no_saturation, frequencies=args.steps,
                            mode=args.mode, shared=args.shared, options=options, passive=args.passive,
                            progress=progress)
    failed = [r for r in table.results if not r.success]
    print(f"wrote {args.out}/: {len(table.results) - len(failed)} of {len(table.results)} steps fitted "
          f"({table.mode}; AIC {table.aic:.1f}, BIC {table.bic:.1f}; {table.seconds:.1f} s)")
    for note in table.notes:
        print(f"note: {note}")
    for r in failed:
        print(f"dipfit fit: step {r.frequency:.2f} Hz failed: {r.message}", file=sys.stderr)
    return 1 if table.all_failed else 0


def _analyze_command(args: argparse.Namespace) -> int:
    from dipfit.io import output_folder, read_trial
    from dipfit.jobs import run_analyze

    trial = read_trial(args.trial, checks="warn" if args.trust_posture else "strict")
    with output_folder(args.out, inputs=_trial_inputs(args.trial), produces=PRODUCES["analyze"]) as staging:
        summary = run_analyze(trial, staging)
    transition = summary["transition_frequency_hz"]
    print(f"{summary['steps']} steps analysed; transition: "
          f"{'none' if transition is None else f'{transition:.3f} Hz'}; wrote {args.out}/")
    return 0


def _study_command(args: argparse.Namespace) -> int:
    from dipfit.io import output_folder
    from dipfit.studies import STUDIES

    if args.name == "cohort":
        from dipfit.parallel import check_scheduler_address

        if args.scheduler is not None:
            check_scheduler_address(args.scheduler)
        inputs = []
        if args.trials is not None:
            trials = Path(args.trials)
            if not trials.is_dir():
                raise CommandError(f"--trials {trials}: {'no such folder' if not trials.exists() else 'not a folder'}; "
                                   "give a folder of trials (CSV + JSON sidecars)")
            out = Path(args.out)
            if out.exists() and any(trials.resolve() == f.resolve() for f in (out, out / "fits")):
                raise CommandError(f"--trials {trials} and --out {out}: the cohort writes its tables and fits "
                                   "there, which a rerun would read as trials; choose an --out outside the trials")
            inputs = sorted(trials.glob("*.csv")) + sorted(trials.glob("*.json"))
        # Finished fits are kept in --out/fits as they complete (the run resumes from them); the
        # tables go through the staging folder and appear when the run ends.
        with output_folder(args.out, inputs=inputs, produces=PRODUCES["cohort"]) as staging:
            with _progress("cohort") as progress:
                table = STUDIES["cohort"](staging, work=Path(args.out), trials=args.trials, quick=args.quick,
                                          jobs=args.jobs, scheduler=args.scheduler, progress=progress)
        from dipfit.studies.cohort import fitted

        if not fitted(table).any():  # as dipfit fit: exit 1, the reasons kept
            print(f"dipfit study cohort: no step of the {table.subject.nunique()} trials was fitted; "
                  f"{args.out}/cohort_gains.csv gives each trial's reason", file=sys.stderr)
            return 1
    else:
        if args.trials:
            raise CommandError("--trials applies to the cohort study only")
        if args.scheduler and args.name not in ("coupling", "hallmarks", "delay", "energetics"):
            raise CommandError("--scheduler applies to the cohort, coupling, hallmarks, delay and energetics "
                               "studies only")
        if args.scheduler is not None:
            from dipfit.parallel import check_scheduler_address

            check_scheduler_address(args.scheduler)  # before anything is made
        parallel = ("coupling", "hallmarks", "delay", "energetics")
        options = {"jobs": args.jobs} if args.name in ("sensitivity", "bodies", *parallel) else {}
        if args.name in parallel:
            options["scheduler"] = args.scheduler
        if args.jobs != 1 and not options:
            raise CommandError("--jobs applies to the bodies, sensitivity, cohort, coupling, hallmarks, delay and "
                               "energetics studies")
        with output_folder(args.out) as staging:
            with _progress(args.name) as progress:
                table = STUDIES[args.name](staging, quick=args.quick, progress=progress, **options)
    print(f"study {args.name}: {len(table)} rows; wrote {args.out}/")
    return 0


def _report_command(args: argparse.Namespace) -> int:
    from dipfit.report import detect, write_cohort, write_report

    kind = detect(args.path)
    given = [name for name, value in (("--no-saturation", args.no_saturation), ("--steps", args.steps),
                                      ("--passive", args.passive != "linear"), ("--mode", args.mode != "auto"),
                                      ("--trust-posture", args.trust_posture)) if value]
    if kind != "trial" and given:
        raise CommandError(f"{', '.join(given)}: fit options apply when the report is given a trial to fit; "
                           f"{args.path} is {'a fit folder' if kind == 'fit' else 'a cohort'} already fitted")
    if kind in ("cohort", "fits"):
        if args.trial or args.compare:
            raise CommandError("--trial and --compare apply to one fit's report, not to a cohort's")
        index = write_cohort(args.path, args.out)
        print(f"wrote {index} and a report per subject")
        return 0
    out = Path(args.out) if args.out else (Path(args.path) / "report.html" if kind == "fit"
                                           else Path(f"{Path(args.path).stem}-report.html"))
    if kind == "fit":
        write_report(args.path, out, trial=args.trial, compare=args.compare or ())
        print(f"wrote {out}")
        return 0
    # A trial: fit it first, with the fit command's options, into a folder that is removed after.
    import tempfile

    from dipfit.fitting import FitOptions
    from dipfit.io import read_trial
    from dipfit.jobs import run_fit
    from dipfit.report.build import check_out

    if args.trial:
        raise CommandError(f"--trial: {args.path} is the trial already")
    check_out(Path(out))  # before the fit: a bad --out is refused at once
    trial = read_trial(args.path, checks="warn" if args.trust_posture else "strict")
    with tempfile.TemporaryDirectory(prefix="dipfit-report-") as folder:
        with _progress("fit") as progress:
            table = run_fit(trial, folder, saturation=not args.no_saturation, frequencies=args.steps,
                            mode=args.mode, options=FitOptions(starts=args.starts, jobs=max(args.jobs, 1)),
                            passive=args.passive, progress=progress)
        write_report(folder, out, compare=args.compare or (), kept=False)
    print(f"wrote {out}: {sum(r.success for r in table.results)} of {len(table.results)} steps fitted")
    return 1 if table.all_failed else 0


def _demo_command(args: argparse.Namespace) -> int:
    from dipfit.io import output_folder
    from dipfit.jobs import run_demo

    with output_folder(args.out, produces=PRODUCES["demo"]) as staging:
        with _progress("demo") as progress:
            summaries = run_demo(staging, progress=progress)
    analysis, fit = summaries.pop("analysis"), summaries.pop("fit")
    transition = analysis["transition_frequency_hz"]
    print(f"-- analysis: {analysis['steps']} steps, transition "
          f"{'none' if transition is None else f'{transition:.3f} Hz'}; wrote {args.out}/analysis/")
    print(f"-- fit: {fit['succeeded']} of {fit['steps']} steps fitted; wrote {args.out}/fit/")
    for name, summary in summaries.items():
        print(f"-- {name}")
        _print_summary(summary, f"{args.out}/{name}")
    return 0


def _pairs(option: str, text: str | None, example: str, *, number: bool = False) -> dict:
    """``ROLE=VALUE,...`` as a dict (a value may hold commas: a new pair starts at ``,WORD=``)."""
    if text is None:
        return {}
    out = {}
    for item in re.split(r",(?=\s*\w+\s*=)", text):
        role, sep, value = item.partition("=")
        role, value = role.strip(), value.strip()
        if not sep or not role or not value:
            raise CommandError(f"{option} {text!r}: give ROLE=VALUE pairs separated by commas, e.g. {example}")
        if role in out:
            raise CommandError(f"{option} {text!r}: {role} is given twice; give it once")
        if number:
            try:
                value = int(value)
            except ValueError:
                raise CommandError(f"{option} {text!r}: {role}={value}: give 1 or -1") from None
        out[role] = value
    return out


def _table_map(args: argparse.Namespace):
    """The lab table's map from --map and the options that extend or override it (None if none given)."""
    from dipfit.io.tables import SIGNED_ROLES, TableMap

    units = args.units if args.units is not None and "=" in args.units else None
    given = [name for name, value in (("--columns", args.columns), ("--map", args.map), ("--units", units),
                                      ("--sheet", args.sheet), ("--rate", args.rate),
                                      ("--ankle-from", args.ankle_from), ("--signs", args.signs),
                                      ("--flip", args.flip)) if value is not None]
    table = Path(args.file).suffix.lower() in (".csv", ".tsv", ".txt", ".xlsx")
    if not table:
        if given:
            raise CommandError(f"{args.file}: {', '.join(given)} apply to lab tables (.csv, .tsv, .txt, .xlsx); "
                               "this file's options are --target and --markers")
        return None
    if args.units is not None and units is None:
        raise CommandError(f"--units {args.units!r}: a table's units are ROLE=UNIT pairs, e.g. "
                           "ankle=deg,hip=deg,target=mm,time=ms")
    columns = _pairs("--columns", args.columns, "time=Time,ankle=Ankle (deg),hip=Hip (deg),target=Target (mm)")
    units = _pairs("--units", units, "ankle=deg,hip=deg,target=mm,time=ms")
    signs = _pairs("--signs", args.signs, "ankle=-1,hip=-1", number=True)
    for role in (r.strip() for r in (args.flip or "").split(",")):
        if not role:
            continue
        if role not in SIGNED_ROLES:
            raise CommandError(f"--flip {args.flip!r}: {role!r} has no sign to flip; choose among "
                               f"{', '.join(SIGNED_ROLES)}")
        signs[role] = -signs.get(role, 1)
    if args.map is not None:
        return TableMap.from_json(args.map, columns=columns, units=units, signs=signs, sheet=args.sheet,
                                  rate=args.rate, ankle_from=args.ankle_from)
    if not columns:
        raise CommandError(f"{args.file}: name the table's columns: --columns time=NAME,ankle=NAME,hip=NAME,"
                           "target=NAME (with --units, e.g. ankle=deg,hip=deg,target=mm), or --map MAP.json")
    return TableMap(columns=columns, units=units, signs=signs, sheet=args.sheet, rate=args.rate,
                    ankle_from=args.ankle_from or "vertical", source=args.file)


def _import_command(args: argparse.Namespace) -> int:
    from dipfit.io.lab import import_trial

    table = _table_map(args)
    if args.units is not None and table is None and args.units not in ("mm", "cm", "m"):
        raise CommandError(f"--units {args.units!r}: a C3D file's length unit is mm, cm or m")
    markers = {}
    for item in (args.markers or "").split(","):
        if not item.strip():
            continue
        role, sep, labels = item.partition("=")
        if not sep or not role.strip() or not labels.strip():
            raise CommandError(f"--markers {args.markers!r}: give ROLE=LABEL pairs separated by commas, e.g. "
                               "ankle=LMAL+RMAL,hip=LGTR+RGTR,head=HEAD")
        markers[role.strip()] = None if labels.strip().lower() == "none" else labels.strip()
    frames = None
    if args.frames is not None:
        first, sep, last = args.frames.partition(":")
        try:
            frames = (int(first), int(last))
        except ValueError:
            raise CommandError(f"--frames {args.frames!r}: give FIRST:LAST, frame numbers from 0, LAST excluded") \
                from None
    if args.subject is None:
        raise CommandError(f"{args.file}: the subject is needed: --subject FILE.json with mass_kg, height_m and "
                           "foot_length_m (a trial sidecar or `dipfit body --json`'s output works too)")
    result = import_trial(args.file, args.out, subject=args.subject, target=args.target, markers=markers or None,
                          forward=args.forward, vertical=args.vertical, frames=frames, side=args.side,
                          knee_flexion_sign=args.knee_flexion_sign, units=None if table else args.units,
                          table=table)
    recording = result.recording
    facing = (f", forward {recording.axes.forward}, vertical {recording.axes.vertical}"
              if recording.axes is not None else "")
    print(f"wrote {result.path} and {result.path.with_suffix('.json').name}: {len(recording.data)} frames at "
          f"{recording.rate_hz:g} Hz{facing}; columns {', '.join(result.columns)}")
    for note in result.notes:
        print(f"note: {note}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="dipfit",
        description="Closed-loop double-inverted-pendulum model of human postural coordination.",
    )
    parser.add_argument("--version", action=_Version)
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    body = commands.add_parser(
        "body", help="print a subject's body-segment parameters",
        description="Body-segment parameters from anthropometric tables (Winter 2009 or de Leva "
                    "1996), or from a JSON file of explicit fields.")
    body.add_argument("--mass", type=float, help="body mass [kg] (default 75)")
    body.add_argument("--height", type=float, help="stature [m] (default 1.80)")
    body.add_argument("--foot-length", type=float, help="foot length [m] (default 0.20)")
    body.add_argument("--table", choices=["winter", "deleva", "deleva-female"], help="segment table (default winter)")
    body.add_argument("--subject", metavar="FILE", help=SUBJECT_HELP + "; instead of --mass, --height, --foot-length")
    body.add_argument("--json", action="store_true", help="print JSON (readable by --subject)")
    body.set_defaults(run=_body_command)

    sim = commands.add_parser(
        "simulate", help="simulate the closed loop on a protocol and write trajectories, metrics, figures",
        description="Simulate the closed-loop model (paper sections IV-V) and write trajectory.csv, "
                    "steps.csv (stepped protocol), summary.json and PNG figures into --out.")
    sim.add_argument("--protocol", type=_protocol_name, default="stepped",
                     metavar="{stepped,chirp-up,chirp-down,FILE.csv}",
                     help="the target protocol (default stepped), or a designed protocol's CSV (dipfit design's "
                          "design.csv)")
    sim.add_argument("--no-saturation", action="store_true", help="switch the adaptive ankle saturation off")
    sim.add_argument("--strategy", choices=list(STRATEGY_NAMES), default="takeover",
                     help="how the hip takes over while the ankle saturates (default: takeover; "
                          "paper-clamp and paper-hip are the strict readings, which fall)")
    sim.add_argument("--bos", choices=list(BOS_NAMES), default="functional",
                     help="base of support: heel to metatarsal heads (functional, default) or to the toe tip (foot)")
    sim.add_argument("--passive", choices=list(PASSIVE_MODELS), default="linear",
                     help="passive joints: the paper's linear spring-damper (linear, default), Riener and Edrich's "
                          "measured moment-angle curves (riener-edrich) or a cubic spring with speed-dependent "
                          "damping (cubic); docs/controller.md, 'Nonlinear passive joints'")
    sim.add_argument("--subject", metavar="FILE", help=SUBJECT_HELP + " (default: the paper's subject)")
    sim.add_argument("--gains", metavar="FILE", help="gains JSON: kp, kd, stiffness, damping as [ankle, hip] "
                                                     "(default: the subject's own, Gains.default_for)")
    sim.add_argument("--frequencies", type=_frequencies, metavar="F1,F2,...",
                     help="stepped frequencies [Hz] (default 0.10 to 0.65 by 0.05)")
    sim.add_argument("--periods", type=float, help="periods per step (default 10)")
    sim.add_argument("--chirp-duration", type=float, metavar="S", help="chirp duration [s] (default 300)")
    sim.add_argument("--amplitude", type=float, metavar="M", help="target amplitude [m] (default 0.10)")
    sim.add_argument("--offset", type=float, metavar="M",
                     help="target centre [m from the ankle] (default: standing posture, CoM over mid-foot)")
    sim.add_argument("--out", required=True, metavar="DIR", help="output folder")
    sim.set_defaults(run=_simulate_command)

    fit = commands.add_parser(
        "fit", help="fit the gains per frequency step to a trial (multiple shooting, Ipopt)",
        description="Fit kp, kd, stiffness and damping (ankle and hip) per frequency step to a trial's "
                    "joint angles (paper eq. 4); write gains.csv, correlations.csv and figures into --out.")
    fit.add_argument("trial", metavar="TRIAL.csv", help="trial CSV with its JSON sidecar (docs/data.md)")
    fit.add_argument("--no-saturation", action="store_true", help="fit the loop without the ankle saturation")
    fit.add_argument("--steps", type=_frequencies, metavar="F1,F2,...", help="fit only these steps [Hz]")
    fit.add_argument("--mode", choices=["auto", "whole-trial", "per-step"], default="auto",
                     help="whole-trial: one NLP over the continuous record; per-step: each step on its own; "
                          "auto (default): whole-trial for a continuous stepped record")
    fit.add_argument("--starts", type=_starts, default=4, metavar="N",
                     help="space-filling starts tried where a step fails, ends on a bound or disagrees with its "
                          f"neighbours, 0 to {MAX_STARTS} (default 4)")
    fit.add_argument("--jobs", type=_jobs, default=1, metavar="N", help="parallel workers for the further starts")
    fit.add_argument("--shared", type=_parameter_names, metavar="NAMES",
                     help="whole-trial fit with these parameters common to all steps, e.g. "
                          "stiffness_ankle,stiffness_hip,damping_ankle,damping_hip (or 'passive'); default none, "
                          "or 'passive' with a nonlinear --passive model")
    fit.add_argument("--passive", choices=list(PASSIVE_MODELS), default="linear",
                     help="passive joints fitted: the paper's spring-damper (linear, default), riener-edrich or "
                          "cubic (their passive parameters shared by all steps; docs/fit.md)")
    fit.add_argument("--trust-posture", action="store_true", help=TRUST_POSTURE_HELP)
    fit.add_argument("--out", required=True, metavar="DIR", help="output folder")
    fit.set_defaults(run=_fit_command)

    analyze = commands.add_parser(
        "analyze", help="analyse a trial as the paper's section II: phase, amplitudes, torques, CoP",
        description="Per-step relative phase, peak-to-peak joint amplitudes, joint torques by inverse "
                    "dynamics of the subject's body and the CoP they imply; steps.csv, torques.csv, "
                    "summary.json and the Fig. 2 analogue into --out.")
    analyze.add_argument("trial", metavar="TRIAL.csv", help="trial CSV with its JSON sidecar (docs/data.md)")
    analyze.add_argument("--trust-posture", action="store_true", help=TRUST_POSTURE_HELP)
    analyze.add_argument("--out", required=True, metavar="DIR", help="output folder")
    analyze.set_defaults(run=_analyze_command)

    study = commands.add_parser(
        "study", help="run a study: bodies, sensitivity, identifiability, hysteresis, saturation, cohort, coupling, "
                      "hallmarks, delay or energetics",
        description="Studies of the closed loop (docs: dipfit.studies); tidy CSV and figures into --out.")
    study.add_argument("name", choices=list(STUDY_NAMES))
    study.add_argument("--quick", action="store_true", help="a small grid, in seconds")
    study.add_argument("--trials", metavar="DIR", help="cohort: a folder of trials (default: a synthetic cohort)")
    study.add_argument("--jobs", type=_jobs, default=1, metavar="N",
                       help="bodies, sensitivity, cohort, coupling, hallmarks, delay and energetics: parallel workers "
                            "(joblib)")
    study.add_argument("--scheduler", metavar="ADDRESS",
                       help="cohort, coupling, hallmarks, delay and energetics: a Dask scheduler address, or 'local' "
                            "for a LocalCluster of --jobs workers")
    study.add_argument("--out", required=True, metavar="DIR", help="output folder")
    study.set_defaults(run=_study_command)

    imp = commands.add_parser(
        "import", help="import a C3D, OpenSim (.trc, .mot, .sto) or lab table (.csv, .tsv, .txt, .xlsx) as a trial",
        description="Read markers, force plates, OpenSim joint angles or a lab's own table of joint angles and "
                    "write a trial (CSV + JSON sidecar) for dipfit analyze and fit: sagittal ankle and hip angles, "
                    "the target, the head and the net CoP. Nothing is written unless the trial passes every check. "
                    "A table: dipfit import export.csv --out trial.csv --subject subject.json --columns "
                    "time=Time,ankle=Ankle (deg),hip=Hip (deg),target=Target (mm) --units "
                    "ankle=deg,hip=deg,target=mm (docs/data.md, 'Lab tables').")
    imp.add_argument("file", metavar="FILE", help="a .c3d, .trc, .mot, .sto, .csv, .tsv, .txt or .xlsx file")
    imp.add_argument("--out", required=True, metavar="TRIAL.csv", help="the trial to write (and its .json)")
    imp.add_argument("--subject", metavar="FILE.json", help=SUBJECT_HELP)
    imp.add_argument("--target", metavar="NAME", help="marker, analog channel (C3D) or column (.mot) of the target")
    imp.add_argument("--markers", metavar="ROLE=LABEL,...",
                     help="map marker roles (ankle, hip, head, shoulder, heel, toe) to labels; A+B averages two")
    imp.add_argument("--forward", metavar="AXIS", help="the subject's forward axis: x, -x, y, -y, z or -z "
                     "(default: from the heel and toe markers)")
    imp.add_argument("--vertical", metavar="AXIS", help="the laboratory's upward axis (default: from the markers)")
    imp.add_argument("--frames", metavar="FIRST:LAST", help="frames (a table's rows) to import, from 0, LAST excluded")
    imp.add_argument("--units", metavar="UNITS",
                     help="C3D: the length unit (mm, cm, m), if POINT:UNITS is missing; a table: each column's "
                          "unit as ROLE=UNIT pairs, time in s, ms or min, angles in rad or deg, target, head and "
                          "cop in m, cm or mm, e.g. ankle=deg,hip=deg,target=mm,time=ms (default SI)")
    imp.add_argument("--side", choices=["both", "r", "l"], default="both",
                     help=".mot/.sto: which leg's coordinates (default: the mean of both)")
    imp.add_argument("--knee-flexion-sign", type=int, choices=[1, -1], default=1,
                     help=".mot/.sto: 1 if knee_angle counts flexion positive (Rajagopal 2016), -1 if "
                          "negative (gait2392)")
    imp.add_argument("--columns", metavar="ROLE=NAME,...",
                     help="a table: the column of each role, as the header spells it: time, ankle, hip, target, "
                          "and optionally head, cop, frequency (the step in Hz)")
    imp.add_argument("--map", metavar="MAP.json",
                     help="a table: the columns and units a lab reuses, {\"columns\": {ROLE: NAME}, \"units\": "
                          "{ROLE: UNIT}}, optionally ankle_from, signs, sheet, rate; options given beside it "
                          "override it")
    imp.add_argument("--sheet", metavar="NAME", help="an .xlsx table: the sheet, by name or number from 0 "
                                                     "(default the first)")
    imp.add_argument("--rate", type=float, metavar="HZ",
                     help="a table: the sampling rate [Hz] (default: from the time column; needed without one)")
    imp.add_argument("--ankle-from", choices=["vertical", "shank"],
                     help="a table: what the ankle column measures: vertical (default), the legs' angle from the "
                          "vertical, positive leaning forward; shank, the ankle joint angle between shank and "
                          "foot, 90 deg standing upright (the angle used is 90 deg minus it)")
    imp.add_argument("--signs", metavar="ROLE=SIGN,...",
                     help="a table: 1 or -1 for target, ankle, hip, head or cop, for columns that count the other "
                          "way (backward lean or hip extension positive), e.g. ankle=-1,hip=-1")
    imp.add_argument("--flip", metavar="ROLE,...", help="a table: the same as --signs ROLE=-1 for each role named")
    imp.set_defaults(run=_import_command)

    report = commands.add_parser(
        "report", help="one self-contained HTML report of a fit (or a trial, fitted first, or a cohort)",
        description="Write a report to share: one HTML file with every figure inside it (it opens from a USB "
                    "stick, nothing is fetched): the subject and body, the trial's quality, the analysis, the "
                    "gain table with every flag explained, each step's measured and fitted angles with the "
                    "residual, the take-over events, the model and a methods paragraph with its references. "
                    "PATH is a fit folder (dipfit fit --out; default --out PATH/report.html), a trial CSV "
                    "(fitted first with the fit options below; default --out STEM-report.html), or a cohort "
                    "(dipfit study cohort --out, or a folder of fit folders: an index page and a page per "
                    "subject into --out, default PATH/report/).")
    report.add_argument("path", metavar="PATH", help="a fit folder, a trial CSV or a cohort's folder")
    report.add_argument("--out", metavar="FILE", help="the HTML file to write (a cohort: the folder)")
    report.add_argument("--trial", metavar="TRIAL.csv",
                        help="the trial of a fit folder, where the one it recorded has moved")
    report.add_argument("--compare", nargs="+", metavar="DIR",
                        help="other fit folders of the same trial (another --passive model, --no-saturation) "
                             "whose AIC and BIC the model choice sets beside this fit's")
    report.add_argument("--no-saturation", action="store_true", help="a trial: fit without the ankle saturation")
    report.add_argument("--steps", type=_frequencies, metavar="F1,F2,...", help="a trial: fit only these steps [Hz]")
    report.add_argument("--mode", choices=["auto", "whole-trial", "per-step"], default="auto",
                        help="a trial: as dipfit fit --mode")
    report.add_argument("--starts", type=_starts, default=4, metavar="N", help="a trial: as dipfit fit --starts")
    report.add_argument("--jobs", type=_jobs, default=1, metavar="N", help="a trial: as dipfit fit --jobs")
    report.add_argument("--passive", choices=list(PASSIVE_MODELS), default="linear",
                        help="a trial: as dipfit fit --passive")
    report.add_argument("--trust-posture", action="store_true", help="a trial: " + TRUST_POSTURE_HELP)
    report.set_defaults(run=_report_command)
    design = commands.add_parser(
        "design", help="plan a protocol: the steps that make the gains' standard errors smallest in a time budget",
        description="Choose the stepped protocol (frequencies, periods, amplitude) of at most --budget seconds "
                    "whose predicted standard errors of the gains are smallest, keeping the simulated centre of "
                    "pressure inside the base of support; write design.csv (dipfit simulate --protocol design.csv "
                    "runs it), the target signal at the lab's rate, and the predicted standard errors beside those "
                    "of the paper's protocol into --out (docs/design.md).")
    design.add_argument("--subject", metavar="FILE", help=SUBJECT_HELP + " (default: the paper's subject)")
    design.add_argument("--gains", metavar="FILE", help="gains JSON: kp, kd, stiffness, damping as [ankle, hip] "
                                                        "(default: the subject's own, Gains.default_for)")
    design.add_argument("--budget", type=float, required=True, metavar="SECONDS", help="longest protocol [s]")
    design.add_argument("--objective", choices=["A", "D", "targeted"], default="A",
                        help="A: the sum of the relative variances; D: their log-determinant; targeted: A over "
                             "--parameters only (default A)")
    design.add_argument("--parameters", type=_parameter_names, metavar="NAMES",
                        help="the gains the criterion is about, comma-separated (default all eight)")
    design.add_argument("--frequencies", type=_frequencies, metavar="F1,F2,...",
                        help="candidate step frequencies [Hz] (default 0.10 to 0.80 by 0.05)")
    design.add_argument("--periods", type=_period_range, default=(3, 20), metavar="FEWEST,MOST",
                        help="the fewest and most periods of a step (default 3,20)")
    design.add_argument("--amplitudes", type=_float_list, default=[0.06, 0.08, 0.10, 0.12], metavar="M1,M2,...",
                        help="candidate target amplitudes [m] (default 0.06,0.08,0.10,0.12)")
    design.add_argument("--margin", type=float, default=0.005, metavar="M",
                        help="distance the CoP keeps from the base of support's edges [m] (default 0.005)")
    design.add_argument("--noise-sd", type=float, default=0.1, metavar="DEG",
                        help="white noise on each joint angle [deg] (default 0.1)")
    design.add_argument("--lowpass", type=float, metavar="HZ", help="the motion capture's low-pass [Hz] (default none)")
    design.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="the lab's sampling rate [Hz] "
                                                                               "(default 100)")
    design.add_argument("--order", choices=["best", "increasing", "decreasing", "up-down", "down-up"],
                        default="best",
                        help="the order the steps run in; best (default) predicts each order as one sequence, "
                             "hysteresis and frequency jumps included, and keeps the best whose CoP keeps --margin")
    design.add_argument("--prior", type=_prior_members, default=1, metavar="N",
                        help="average the criterion over the subject and N-1 bodies and gains within 25 %% "
                             "(default 1: the subject alone)")
    design.add_argument("--out", required=True, metavar="DIR", help="output folder")
    design.set_defaults(run=_design_command)

    demo = commands.add_parser(
        "demo", help="the main job end to end on the shipped reference subject, with figures",
        description="Analyse the shipped synthetic reference subject, fit its gains per step, simulate "
                    "the fitted model; then the paper's subject with the default gains (stepped, with and "
                    "without the saturation, and chirps). Every table and figure goes into --out.")
    demo.add_argument("--out", default="dipfit-demo", metavar="DIR", help="output folder (default dipfit-demo)")
    demo.set_defaults(run=_demo_command)

    cache = commands.add_parser(
        "cache", help="show or empty the cache of compiled model code",
        description="dipfit compiles the closed loop and the fit's blocks to C once and keeps the libraries "
                    "in $DIPFIT_CACHE_DIR or the user cache folder ($XDG_CACHE_HOME/dipfit or ~/.cache/dipfit "
                    "on Linux). 'info' shows the folder, its size and any damaged library; 'clear' deletes "
                    "the libraries dipfit wrote there (nothing else).")
    cache.add_argument("action", choices=["info", "clear"])
    cache.set_defaults(run=_cache_command)
    return parser


class _progress:
    """The command's progress: a tqdm bar on a terminal, one line per event otherwise."""

    def __init__(self, description: str) -> None:
        from dipfit.progress import for_terminal

        self.report = for_terminal(description)

    def __enter__(self):
        return self.report

    def __exit__(self, *exc) -> None:
        close = getattr(self.report, "close", None)
        if close is not None:
            close()


def _cache_command(args: argparse.Namespace) -> int:
    from dipfit._compile import cache_info, clear_cache

    info = cache_info()
    if info["problem"]:
        raise CommandError(f"{info['folder']}: the compiled-code cache folder {info['problem']}; set "
                           "DIPFIT_CACHE_DIR to another folder")
    if args.action == "clear":
        removed = clear_cache()
        print(f"removed {removed} compiled libraries from {info['folder']}")
        return 0
    damaged = info["damaged"]
    print(f"{info['folder']}: {info['libraries']} compiled libraries, {info['bytes'] / 1e6:.1f} MB"
          f"{f', {len(damaged)} damaged (built again when next used)' if damaged else ''}")
    for file, damage in damaged.items():
        print(_one_line(f"{Path(info['folder']) / file}: damaged: {damage}"))
    return 0


def _os_error_line(exc: OSError, out: str | None = None) -> str:
    """An OSError as "FILE: what happened; what to do". "choose another --out" only where the file
    is in ``--out``: a read-only home or folder elsewhere is named as the one to fix."""
    what = exc.strerror or str(exc) or type(exc).__name__
    inside = False
    if exc.filename and out:
        try:
            inside = Path(exc.filename).resolve().is_relative_to(Path(out).resolve())
        except (OSError, ValueError):
            inside = False
    folder = Path(exc.filename).parent if exc.filename else None
    other = ("choose another --out" if inside or folder is None
             else f"this is not in --out: make {folder} writable, or point the setting that chose it elsewhere")
    hint = {errno.ENOSPC: f"free some space or {other}" if inside or folder is None else f"free some space in {folder}",
            errno.EROFS: f"the file system is read-only; {other}",
            errno.EACCES: f"check the permissions, or {other}",
            errno.EPERM: f"check the permissions, or {other}",
            errno.ENOENT: "check the path",
            errno.ENAMETOOLONG: "choose a shorter path",
            errno.ELOOP: "a symbolic link points back at itself; fix it"}.get(exc.errno)
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{what}{'; ' + hint if hint else ''}"


#: Set when the command line's SIGTERM handler ran: an import that the signal interrupted may turn
#: the Terminated it raised into an ImportError (NumPy's, when the signal lands inside its C
#: extension's own imports), which is then still a termination.
_terminated = []


#: Longest error line printed [characters]: longer ones keep their start (the file, the problem)
#: and their end (the fix) around an ellipsis. A value quoted from a hostile file (a 200 kB
#: column name, a line of NUL bytes) made a 20-200 kB "line".
MAX_LINE = 1000


def _one_line(text: str) -> str:
    """``text`` as one printable line: control characters (a newline or an escape sequence in a
    file's name, NUL bytes in its data) shown escaped, and at most MAX_LINE characters."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
    head, tail = MAX_LINE * 3 // 5, MAX_LINE // 3
    if len(text) > MAX_LINE:
        text = f"{text[:head]} [... {len(text) - head - tail} characters ...] {text[len(text) - tail:]}"
    return text


def _raise_terminated(signum, frame):
    _terminated.append(signum)
    raise Terminated


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 1 every fit step failed, 2 a
    refused input or a failure, 130 interrupted, 143 terminated).

    Parameters
    ----------
    argv
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    name = f"dipfit {args.command}"
    previous = None
    _terminated.clear()
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        try:
            with warnings.catch_warnings():
                shown = warnings.showwarning

                def one_line_warning(message, category, filename, lineno, file=None, line=None):
                    if issubclass(category, DipfitWarning):  # one line, as the errors
                        print(f"{name}: warning: {_one_line(message)}", file=sys.stderr)
                    else:
                        shown(message, category, filename, lineno, file, line)

                warnings.showwarning = one_line_warning
                return args.run(args)
        except Exception:
            if _terminated:  # the signal's exception, replaced on its way out (an interrupted import)
                raise Terminated from None
            raise
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        kept = ""
        if args.command == "study" and getattr(args, "name", None) == "cohort":
            finished = len(list((Path(args.out) / "fits").glob("*.done.json")))
            kept = (f"; the {finished} finished fits are kept in {args.out}/fits: run the same command again "
                    "to resume") if finished else "; no fit had finished"
        elif getattr(args, "out", None):
            kept = f"; nothing was written to {args.out}"
        print(_one_line(f"{name}: {'terminated' if terminated else 'interrupted'}{kept}"), file=sys.stderr)
        return 143 if terminated else 130
    except DipfitError as exc:  # bad input, an output folder in the way, a lost scheduler: one line
        print(f"{name}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"{name}: error: out of memory; give a smaller job (fewer or shorter steps, a shorter protocol, "
              "fewer --jobs) or use a machine with more memory", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{name}: error: {_one_line(_os_error_line(exc, getattr(args, 'out', None)))}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
