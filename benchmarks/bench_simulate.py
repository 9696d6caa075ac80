"""Benchmark of dipfit's simulation on the paper's stepped protocol (436 s of motion).

Measured in one process, paper's subject, default closed loop (saturation and take-over on;
``--no-saturation`` for the plain PD loop):

1. dipfit: the first build of a :class:`dipfit.simulation.Simulation` (CasADi graph, C code,
   compilation unless the library is in the disk cache, loading), then warm: the compiled
   integration call alone (``Simulation.integrate``) and the whole ``simulate()`` call, medians
   of ``--repeats`` runs. Target: at most 0.2 s after build.
2. Baseline: ``scipy.integrate.solve_ivp(method="RK45", rtol=1e-6, atol=1e-8)`` on the same
   closed loop as a NumPy callable (``loop.ode_fn`` evaluated per right-hand side call, the target
   from the same aligned protocol), output on the same 100 Hz grid. Target: baseline / dipfit >= 50.
3. Accuracy: max |q - q_ref| of the default run (3.3 ms RK4 step) and of the baseline against a
   0.33 ms RK4 reference; with ``--panel``, the default run's error against the reference with 3
   and with 4 sub-steps for every body of the panel (dipfit.studies.bodies).

Nothing is asserted; figures are printed with the ratios. Run from the project root:
``python benchmarks/bench_simulate.py`` (about a minute), ``--quick`` for a 28 s protocol.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
from _host import Steal
from scipy.integrate import solve_ivp

import dipfit
from dipfit.controller import ClosedLoop
from dipfit.protocols import stepped
from dipfit.simulation import Simulation, simulate


def timed(fn, repeats: int = 1) -> tuple[float, object]:
    """(median wall time [s] of ``repeats`` calls, last result)."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def baseline(loop: ClosedLoop, sim: Simulation, *, rtol: float, atol: float):
    """solve_ivp RK45 on the same loop, the target from the same (aligned) protocol."""
    protocol, p = sim.protocol, sim.gains.to_vector()
    ode = loop.ode_fn

    def rhs(t, x):
        position, velocity, acceleration = protocol.target(t)
        return np.array(ode(x, [position, velocity, acceleration, protocol.offset], p)).ravel()

    t_eval = np.arange(sim.n) * sim.dt
    return solve_ivp(rhs, (0.0, t_eval[-1]), sim.initial_state(), method="RK45", rtol=rtol, atol=atol,
                     t_eval=t_eval)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 28 s protocol (0.2 and 0.5 Hz, 4 periods)")
    parser.add_argument("--no-saturation", action="store_true")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--panel", action="store_true", help="also the accuracy for every body of the panel")
    args = parser.parse_args()

    dip = dipfit.DIP(dipfit.Body.paper_subject())
    loop = ClosedLoop(dip, saturation=not args.no_saturation)
    protocol = stepped([0.2, 0.5], periods=4) if args.quick else stepped()
    print(f"dipfit {dipfit.__version__}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    print(f"loop: paper subject, default gains, saturation {'off' if args.no_saturation else 'on'}, "
          f"{loop.n_states} states; protocol {protocol.duration:.1f} s")

    t_build, sim = timed(lambda: Simulation(loop, protocol))
    t_first, _ = timed(sim.integrate)
    t_integrate, _ = timed(sim.integrate, args.repeats)
    t_simulate, result = timed(lambda: simulate(loop, protocol), args.repeats)
    print(f"first build {t_build:.3f} s (compilation included unless cached), first call {t_first:.3f} s")

    rtol, atol = 1e-6, 1e-8
    t_base, base = timed(lambda: baseline(loop, sim, rtol=rtol, atol=atol))
    print(f"solve_ivp RK45 rtol {rtol:g} atol {atol:g}: {t_base:.2f} s, {base.nfev} evaluations, "
          f"status {base.status} ({base.message})")

    reference = simulate(loop, protocol, substeps=30)
    error = np.abs(result.q - reference.q).max()
    base_error = np.abs(base.y[:2].T - reference.q).max()

    print(f"\n{'':<44}{'median s':>10}{'baseline/this':>15}")
    for label, seconds in (("integration call, warm", t_integrate), ("simulate(), warm", t_simulate),
                           ("solve_ivp RK45 baseline (1 run)", t_base)):
        print(f"{label:<44}{seconds:>10.4f}{t_base / seconds:>15.1f}")
    print(f"\nsimulate() at most 0.2 s: {'yes' if t_simulate <= 0.2 else 'NO'} ({t_simulate:.3f} s); "
          f"integration alone {t_integrate:.3f} s")
    print(f"speed-up over solve_ivp >= 50: {'yes' if t_base / t_simulate >= 50 else 'NO'} "
          f"({t_base / t_simulate:.0f}x)")
    print(f"max |q - q_ref| (0.33 ms RK4 reference): dipfit {error:.2e} rad, solve_ivp {base_error:.2e} rad")
    if args.panel:
        from dipfit.studies.bodies import PANEL

        print(f"\n{'body':<22}{'3 sub-steps':>14}{'4 sub-steps':>14}  (max |q - q_ref| [rad], stepped protocol)")
        for spec in PANEL:
            body_loop = ClosedLoop(dipfit.DIP(spec.body()), saturation=not args.no_saturation)
            ref = simulate(body_loop, protocol, substeps=30).q
            errors = [np.abs(simulate(body_loop, protocol, substeps=k).q - ref).max() for k in (3, 4)]
            print(f"{spec.name:<22}{errors[0]:>14.2e}{errors[1]:>14.2e}")


if __name__ == "__main__":
    with Steal() as steal:
        main()
    print(f"{steal} (the hypervisor's share of this machine's CPU time: other guests on its cores)")
