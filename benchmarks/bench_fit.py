"""Benchmark of the identification (dipfit.fitting), printed against baselines run here too.

Printed, nothing asserted; medians where repeated:

1. **Saturated steps, in-process**: the twelve steps of the shipped reference subject (saturation
   and take-over on, the paper's whole stepped protocol) fitted one by one with
   ``fit(trial, steps=[f], mode="per-step")``, warm (compiled blocks from the disk cache, one
   warm-up fit first). Target: median at most 3 s a step.
2. **Whole process, saturation against none**: ``dipfit fit reference_subject.csv`` and the same
   with ``--no-saturation``, as subprocesses, the time of each and their ratio. Target: the
   saturated fit at most 5 times the unsaturated one.
3. **Whole-trial fit without the saturation** of a 43,600-sample twin of the stepped protocol
   (the paper's subject, saturation off, known gains, 0.1 deg noise): ``fit(mode="whole-trial")``
   end to end, and its whole-trial NLP alone (from the body's defaults, as the fit first solves
   it). Target: at most 15 s. Its ratio to a fixed workload of the same kinds
   (``host_reference``) compares between runs of a drifting host. Then that NLP's twelve profile
   checks one after the other against forked (``dipfit.parallel``), and its twelve step figures
   drawn in this process against the figure workers (``dipfit.parallel.Figures``), with their ratios.
4. ``--baseline``: one 0.4 Hz step of the same twin fitted by scipy's ``least_squares`` over a
   ``solve_ivp`` single shooting (RK45, rtol 1e-8) of the same loop, 12 unknowns, the same start,
   against dipfit's per-step fit: both times, their ratio and the parameter differences (minutes).

Run from the project root: ``python benchmarks/bench_fit.py [--baseline]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _host import Steal
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

import dipfit
from dipfit import datasets
from dipfit.controller import GAIN_NAMES, ClosedLoop, Gains
from dipfit.fitting import Bounds, FitOptions, Step, fit, fit_step
from dipfit.io import Trial, read_trial
from dipfit.protocols import stepped
from dipfit.simulation import simulate

TRUTH = Gains(kp=(3500.0, 2600.0), kd=(520.0, 680.0), stiffness=(1000.0, 260.0), damping=(60.0, 24.0))


def timed(fn, repeats: int = 1):
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def host_reference() -> float:
    """Seconds of a fixed workload of the whole-trial fit's kinds, median of 3: a sparse LU (as
    MUMPS's factorisations) and 20,000 small NumPy products (as the sensitivity chain's). This
    shared host's speed drifts by a third within an hour at 0 % steal: the fit's time over this
    one is what compares between runs."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(300, 300))
    matrix = sp.kronsum(lap, lap).tocsc()
    blocks = np.random.default_rng(0).normal(size=(20_000, 4, 4)) / 4
    times = []
    for _ in range(3):
        start = time.perf_counter()
        spl.splu(matrix).solve(np.ones(matrix.shape[0]))
        sens = np.eye(4, 100)
        for block in blocks:
            sens = block @ sens
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def unsaturated_twin(folder: Path) -> Trial:
    """The paper's subject without the saturation, as a Trial built in memory: at the high
    frequencies the plain loop's implied CoP leaves the foot (the reason for the saturation), which
    read_trial rightly refuses as not standing sway of this subject."""
    body = dipfit.Body.paper_subject()
    result = simulate(ClosedLoop(dipfit.DIP(body), saturation=False), stepped(), gains=TRUTH)
    data = result.to_dataframe()[["time_s", "frequency_hz", "target_m", "ankle_rad", "hip_rad"]]
    rng = np.random.default_rng(0)
    for column in ("ankle_rad", "hip_rad"):
        data[column] = data[column] + rng.normal(0, np.radians(0.1), len(data))
    return Trial(folder / "twin.csv", data.reset_index(drop=True), body, 100.0, "SYNTHETIC twin")


def scipy_baseline(loop: ClosedLoop, step: Step, x0_guess: np.ndarray, bounds: Bounds, p_ref: np.ndarray):
    """least_squares over (8 scaled gains, 4 initial states), each residual a solve_ivp run."""
    centre, a, b = step.target_sinusoid
    w = 2 * np.pi * step.frequency
    t0 = step.time[0]

    def target(t):
        s, c = np.sin(w * (t - t0)), np.cos(w * (t - t0))
        return [centre + a * s + b * c, w * (a * c - b * s), -w * w * (a * s + b * c), centre]

    def residuals(theta):
        p = theta[:8] * p_ref
        sol = solve_ivp(lambda t, x: np.array(loop.ode_fn(x, target(t), p)).ravel(), (step.time[0], step.time[-1]),
                        theta[8:], method="RK45", rtol=1e-8, atol=1e-10, t_eval=step.time)
        if not sol.success or sol.y.shape[1] != step.time.size:
            return np.full(2 * step.time.size, 1.0)
        return (sol.y[:2].T - step.q).ravel()

    lower = np.r_[np.asarray(bounds.lower) / p_ref, np.full(4, -np.inf)]
    upper = np.r_[np.asarray(bounds.upper) / p_ref, np.full(4, np.inf)]
    return least_squares(residuals, np.r_[np.ones(8), x0_guess], bounds=(lower, upper), x_scale="jac", ftol=1e-8,
                         xtol=1e-10)


def cli(*args) -> float:
    start = time.perf_counter()
    out = tempfile.mkdtemp(prefix="bench-fit-")
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "fit", *args, "--out", out], capture_output=True,
                            text=True)
    seconds = time.perf_counter() - start
    if result.returncode not in (0, 1):
        raise SystemExit(result.stderr)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", action="store_true", help="also run the scipy baseline (minutes)")
    args = parser.parse_args()
    print(f"dipfit {dipfit.__version__}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")

    reference = datasets.path("reference_subject.csv")
    trial = read_trial(reference)
    fit(trial, steps=[0.4], mode="per-step")  # warm-up: compile or load the blocks
    per_step = []
    for frequency in sorted({s.frequency for s in trial.fit_steps()}):
        seconds, table = timed(lambda f=frequency: fit(trial, steps=[f], mode="per-step"))
        per_step.append(seconds)
        print(f"  saturated step {frequency:.2f} Hz: {seconds:.2f} s, {table.results[0].iterations} iterations, "
              f"{table.results[0].status}")
    print(f"1. saturated steps, in-process: median {statistics.median(per_step):.2f} s a step "
          f"(max {max(per_step):.2f} s); target <= 3 s")

    t_sat = cli(str(reference))
    t_off = cli(str(reference), "--no-saturation")
    print(f"2. whole process, reference subject: saturation on {t_sat:.1f} s, off {t_off:.1f} s, ratio "
          f"{t_sat / t_off:.2f}; target <= 5")

    with tempfile.TemporaryDirectory() as folder:
        twin = unsaturated_twin(Path(folder))
        fit(twin, steps=[0.1, 0.15], saturation=False, mode="whole-trial")  # warm-up
        t_whole, table = timed(lambda: fit(twin, saturation=False, mode="whole-trial"))
        ok = sum(r.success for r in table.results)
        from dipfit.fitting import Record
        from dipfit.fitting.api import (
            WHOLE_FIRST_ITERATIONS,
            _fitting_loop,
            fit_records,
            profile_checked,
            profile_checked_all,
            replace_options,
        )
        from dipfit.parallel import Figures, processes

        steps = twin.fit_steps()
        options = FitOptions()
        loop = _fitting_loop(twin.body, saturation=False, strategy="takeover", bos="functional", options=options)
        first = replace_options(options, max_iter=WHOLE_FIRST_ITERATIONS, damping=options.damping[:1])
        # The NLP as the fit solves it: from the body's defaults, the nodes from the data.
        t_nlp, (unchecked, _, solved) = timed(lambda: fit_records(loop, [Record.of_steps(steps)], options=first))
        reference = host_reference()
        print(f"3. whole-trial fit without the saturation, {sum(s.n for s in steps)} samples: {t_whole:.1f} s end to "
              f"end ({ok}/12 steps), its whole-trial NLP alone {t_nlp:.1f} s ({solved.iterations} iterations); "
              f"target <= 15 s")
        print(f"   this host's reference workload (host_reference) {reference:.3f} s: the fit is "
              f"{t_whole / reference:.0f} times it")
        free = [k == 0 for k in range(len(steps))]
        t_serial, serial = timed(lambda: [profile_checked(loop, s, r, x0_free=f)
                                          for s, r, f in zip(steps, unchecked, free, strict=True)])
        t_forked, forked = timed(lambda: profile_checked_all(loop, steps, unchecked, free))
        same = all(np.array_equal(a.se, b.se) and a.flags == b.flags for a, b in zip(serial, forked, strict=True))
        print(f"   its profile checks (12 steps): one after the other {t_serial:.1f} s, forked "
              f"(dipfit.parallel, {processes()} processes) {t_forked:.1f} s, ratio {t_serial / t_forked:.2f}; "
              f"the same answers: {same}")
        with tempfile.TemporaryDirectory() as pictures:
            def figures(parallel: bool) -> None:
                with Figures(parallel=parallel) as drawing:
                    for r in table.results:
                        drawing.draw(Path(pictures) / f"fit_{r.frequency:.2f}hz.png", "fit_figure", r)

            t_one, _ = timed(lambda: figures(False))
            t_workers, _ = timed(lambda: figures(True))
        print(f"   its 12 step figures: in this process {t_one:.1f} s, by the figure workers {t_workers:.1f} s, "
              f"ratio {t_one / t_workers:.2f}")

        if args.baseline:
            step = twin.fit_steps([0.4])[0]
            body = twin.body
            p_ref = Gains.default_for(body).to_vector()
            dip_loop = ClosedLoop(dipfit.DIP(body), saturation=False)
            t_dipfit, mine = timed(lambda: fit_step(step, loop=dip_loop))
            x0_guess = np.r_[step.q[0], np.gradient(step.q[:3], step.dt, axis=0)[0]]
            t_base, base = timed(lambda: scipy_baseline(dip_loop, step, x0_guess, Bounds.physiological(body), p_ref))
            diff = 100 * (base.x[:8] * p_ref / mine.gains.to_vector() - 1)
            print(f"4. 0.4 Hz step: scipy least_squares + solve_ivp {t_base:.1f} s ({base.nfev} evaluations), dipfit "
                  f"{t_dipfit:.2f} s: ratio {t_base / t_dipfit:.0f}x; parameter differences [%]: "
                  + ", ".join(f"{n} {d:+.2f}" for n, d in zip(GAIN_NAMES, diff, strict=True)))


if __name__ == "__main__":
    with Steal() as steal:
        main()
    print(f"{steal} (the hypervisor's share of this machine's CPU time: other guests on its cores)")
