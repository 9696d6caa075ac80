"""Ensembles of noisy runs of one loop: many trials, one compiled integrator, all cores.

[`simulate_ensemble`][dipfit.ensemble.simulate_ensemble] runs ``n`` trials of a closed loop with
[`MotorNoise`][dipfit.noise.MotorNoise] and returns an [`Ensemble`][dipfit.ensemble.Ensemble]:
per-trial arrays (trial, sample, ...), a tidy DataFrame, each trial as a
[`SimulationResult`][dipfit.simulation.SimulationResult] and the per-step tables of all trials.

The stochastic integrator ([`stochastic_step`][dipfit.noise.stochastic_step]) is compiled to C
once with a loop over the samples (``dipfit._compile.rollout``, cached on disk) and called once
per trial, the noise being one more input per sample beside the target's RK4 stages. The calls
release Python's lock, so the trials run on ``jobs`` threads at once (all the processor's cores
by default). Trial i draws its noise from the i-th child of ``numpy.random.SeedSequence(seed)``:
a trial is the same whatever ``n``, ``jobs`` or the order the threads take them in.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from dipfit._compile import rollout
from dipfit.controller import ClosedLoop, Gains
from dipfit.errors import NoiseError, UsageError
from dipfit.integrate import STIFFNESS_STRIDE_S, stiff_mode
from dipfit.noise import MotorNoise, noise_path, noisy_loop, stochastic_step
from dipfit.protocols import Protocol
from dipfit.simulation import FALL_ANGLE, SAMPLE_RATE, SUBSTEPS, Simulation, SimulationResult

if TYPE_CHECKING:
    from collections.abc import Callable

    import pandas as pd

__all__ = ["Ensemble", "simulate_ensemble"]


@lru_cache(maxsize=16)
def _noisy_integrator(loop: ClosedLoop, h: float, substeps: int, sensor: bool):
    """``run(x0, columns, p) -> (states, outputs)`` of the loop with noise, compiled."""
    ode, outputs = noisy_loop(loop, sensor=sensor)
    return rollout(stochastic_step(ode, h, substeps, outputs=outputs))


@dataclass
class Ensemble:
    """Noisy trials of one loop on one protocol ([`simulate_ensemble`][dipfit.ensemble.simulate_ensemble]).

    Arrays are per trial and output sample, SI units, angles in rad; a trial's samples after it
    fell (a joint angle past 60 deg) are NaN.
    """

    time: np.ndarray
    """Sample times (N,) [s]."""
    target: np.ndarray
    """Target position (N,) [m from the ankle]."""
    frequency: np.ndarray
    """Target frequency (N,) [Hz]."""
    step: np.ndarray
    """Step label (N,) [Hz]; NaN for chirps."""
    phase: np.ndarray
    """Target phase (N,) [rad]."""
    q: np.ndarray
    """Joint angles (n, N, 2) [rad]."""
    dq: np.ndarray
    """Joint velocities (n, N, 2) [rad/s]."""
    tau: np.ndarray
    """Applied joint torques (n, N, 2) [N m], the noise included."""
    cop: np.ndarray
    """Centre of pressure (n, N) [m from the ankle]."""
    head: np.ndarray
    """Head position (n, N) [m from the ankle]."""
    takeover: np.ndarray | None
    """The hip take-over's share (n, N) [1] with the take-over strategy, else None."""
    fell: np.ndarray
    """(n,) bool: the trial fell."""
    protocol: Protocol
    gains: Gains
    noise: MotorNoise
    seed: int
    """The ensemble's seed: trial i is the i-th child of ``numpy.random.SeedSequence(seed)``."""
    loop: ClosedLoop
    unstable_step: str | None = None
    """Why the first trial's RK4 step cannot be trusted
    ([`stiff_mode`][dipfit.integrate.stiff_mode]), or None."""

    def __len__(self) -> int:
        return self.q.shape[0]

    def __repr__(self) -> str:
        return (f"Ensemble({len(self)} trials of {self.protocol.kind}, {self.time[-1] if self.time.size else 0:.1f} s, "
                f"{int(self.fell.sum())} fell; noise {self.noise.describe()})")

    def run(self, i: int) -> SimulationResult:
        """Trial ``i`` as a [`SimulationResult`][dipfit.simulation.SimulationResult] (cut at its fall).

        Parameters
        ----------
        i : int
            The trial, 0 to n - 1.

        Returns
        -------
        SimulationResult
            Its arrays; ``steps()``, ``plot()`` and ``save()`` work on it.
        """
        n = int(np.argmax(~np.isfinite(self.q[i, :, 0]))) if self.fell[i] else self.time.size
        n = max(n, 1)
        extra = {} if self.takeover is None else {"takeover": self.takeover[i, :n]}
        return SimulationResult(
            time=self.time[:n], target=self.target[:n], head=self.head[i, :n], q=self.q[i, :n], dq=self.dq[i, :n],
            tau=self.tau[i, :n], cop=self.cop[i, :n], frequency=self.frequency[:n], step=self.step[:n],
            phase=self.phase[:n], protocol=self.protocol, gains=self.gains, saturation=self.loop.saturation,
            heel=self.loop.bos[0], toe=self.loop.bos[1], extra=extra,
            unstable_step=self.unstable_step if i == 0 else None, loop=self.loop)

    def relative_phase(self) -> np.ndarray:
        """The Hilbert relative phase of every trial (n, N) [deg]
        ([`relative_phase`][dipfit.metrics.relative_phase]); NaN for a fallen trial.

        Returns
        -------
        numpy.ndarray
            (n, N) in [-180, 180] deg.
        """
        from dipfit.metrics import relative_phase

        out = np.full(self.cop.shape, np.nan)
        for i in np.flatnonzero(~self.fell):
            out[i] = relative_phase(self.q[i, :, 0], self.q[i, :, 1])
        return out

    def steps(self) -> pd.DataFrame:
        """The per-step table (``steps.csv`` columns) of every trial that stayed upright, with a
        ``trial`` column first.

        Returns
        -------
        pandas.DataFrame
            A row per trial and step; empty for a chirp.
        """
        import pandas as pd

        tables = [self.run(i).steps().assign(trial=i) for i in np.flatnonzero(~self.fell)]
        if not tables:
            from dipfit.metrics import STEP_COLUMNS

            return pd.DataFrame(columns=["trial", *STEP_COLUMNS])
        table = pd.concat(tables, ignore_index=True)
        return table[["trial", *[c for c in table.columns if c != "trial"]]]

    def to_dataframe(self) -> pd.DataFrame:
        """The trials as one tidy table: ``trial`` then the ``trajectory.csv`` columns.

        Returns
        -------
        pandas.DataFrame
            A row per trial and sample: trial, time_s, frequency_hz, target_m, head_m, ankle_rad,
            hip_rad, ankle_torque_nm, hip_torque_nm, cop_m.
        """
        import pandas as pd

        n, m = self.cop.shape
        return pd.DataFrame({
            "trial": np.repeat(np.arange(n), m), "time_s": np.tile(self.time, n),
            "frequency_hz": np.tile(self.frequency, n), "target_m": np.tile(self.target, n),
            "head_m": self.head.ravel(), "ankle_rad": self.q[:, :, 0].ravel(), "hip_rad": self.q[:, :, 1].ravel(),
            "ankle_torque_nm": self.tau[:, :, 0].ravel(), "hip_torque_nm": self.tau[:, :, 1].ravel(),
            "cop_m": self.cop.ravel()})


def _jobs(jobs) -> int:
    if jobs is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - not Linux
            return max(1, os.cpu_count() or 1)
    if int(jobs) != jobs or jobs < 1:
        raise NoiseError(f"jobs = {jobs!r}: give a positive whole number of threads (or None for all cores)")
    return int(jobs)


def simulate_ensemble(
    loop: ClosedLoop,
    protocol: Protocol,
    *,
    noise: MotorNoise,
    n: int = 100,
    seed: int = 0,
    gains: Gains | None = None,
    q0=None,
    torque: Callable[[np.ndarray], np.ndarray] | None = None,
    sample_rate: float = SAMPLE_RATE,
    substeps: int = SUBSTEPS,
    jobs: int | None = None,
) -> Ensemble:
    """``n`` noisy trials of ``loop`` following ``protocol``, in one compiled integrator on all cores.

    Each trial starts from the same state as [`simulate`][dipfit.simulation.simulate] (``q0`` or
    the still posture) and draws its own noise. With zero noise every trial is the deterministic
    run (to round-off: the noisy loop computes the accelerations by the forward dynamics rather
    than the loop's CoP line).

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop.
    protocol : Protocol
        The target protocol ([`stepped`][dipfit.protocols.stepped], [`chirp`][dipfit.protocols.chirp]).
    noise : MotorNoise
        The torque (and sensor) noise.
    n : int
        Number of trials, default 100.
    seed : int
        The seed (a whole number >= 0): trial i draws from the i-th child of
        ``numpy.random.SeedSequence(seed)``.
    gains : Gains, optional
        Default the loop's.
    q0 : array_like of shape (2,), optional
        Initial posture [rad]; default the still posture.
    torque : callable, optional
        A deterministic torque ``torque(t) -> (len(t), 2)`` [N m] added at both joints, ``t`` [s]
        the middle of each RK4 step (held over the step): a perturbation such as a pulse. Its
        edges are exact where they fall on the steps' boundaries.
    sample_rate : float
        Output sampling rate [Hz], default 100.
    substeps : int
        RK4 steps per output sample, default 3 (a 3.3 ms step at 100 Hz).
    jobs : int, optional
        Threads; default every core this process may use.

    Returns
    -------
    Ensemble
        The trials.

    Raises
    ------
    UsageError
        If ``loop``, ``protocol`` or ``noise`` is not of its type.
    NoiseError
        For a bad ``n``, ``seed``, ``jobs`` or ``torque``, or a loop with a sensorimotor delay.

    Examples
    --------
    Eight trials of the paper's subject with coloured torque noise (SD 0.2 % of m g h, 1.4 N m,
    correlation time 0.1 s): the trials' shape and how many fell:

    >>> import dipfit as dp
    >>> loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()))
    >>> runs = dp.simulate_ensemble(loop, dp.stepped([0.2, 0.6], periods=6), n=8, seed=1,
    ...                             noise=dp.MotorNoise.coloured(0.002, 0.1))
    >>> runs.q.shape, int(runs.fell.sum())
    ((8, 4000, 2), 0)
    """
    if not isinstance(loop, ClosedLoop):
        raise UsageError(f"simulate_ensemble needs a ClosedLoop, got a {type(loop).__name__}")
    if not isinstance(protocol, Protocol):
        raise UsageError(f"simulate_ensemble needs a Protocol (dp.stepped() or dp.chirp()), got a "
                         f"{type(protocol).__name__}")
    if not isinstance(noise, MotorNoise):
        raise UsageError(f"noise must be a dp.MotorNoise, got a {type(noise).__name__}")
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise NoiseError(f"n = {n!r}: give a positive whole number of trials")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise NoiseError(f"seed = {seed!r}: give a whole number >= 0, so that the ensemble can be run again")
    n, threads = int(n), _jobs(jobs)
    sim = Simulation(loop, protocol, gains=gains, q0=q0, sample_rate=sample_rate, substeps=substeps)
    gains = sim.gains
    h, s, m = sim.dt / sim.substeps, sim.substeps, sim.n
    integrator = _noisy_integrator(loop, h, s, noise.has_sensor)
    p = loop.parameter_vector(gains)
    x0 = sim.initial_state(gains)
    extra_torque = None
    if torque is not None:
        t_mid = (np.arange(m * s) + 0.5) * h
        try:
            extra_torque = np.asarray(torque(t_mid), dtype=float).reshape(m * s, 2)
        except (TypeError, ValueError) as exc:
            raise NoiseError(f"torque(t) must return an array of shape (len(t), 2) in N m: {exc}") from None
        if not np.all(np.isfinite(extra_torque)):
            raise NoiseError("torque(t) returned values that are not finite")
    body, gravity = loop.dip.body, loop.dip.gravity
    children = np.random.SeedSequence(int(seed)).spawn(n)
    q, dq = np.empty((n, m, 2)), np.empty((n, m, 2))
    first = np.empty((m, loop.n_states))  # the first trial's whole state, for the step's check
    layout = dict(loop.output_layout)
    rows = {}
    row = 0
    for name, size in loop.output_layout:
        rows[name] = slice(row, row + size)
        row += size
    tau, cop, head = np.empty((n, m, 2)), np.empty((n, m)), np.empty((n, m))
    takeover = np.empty((n, m)) if "takeover" in layout else None

    def one(i: int) -> None:
        w = noise_path(noise, np.random.default_rng(children[i]), m * s, h, body, gravity)
        if extra_torque is not None:
            w[:, :2] += extra_torque
        columns = np.hstack([sim.stages, w.reshape(m, s * noise.channels)])
        states, outputs = integrator(x0, columns, p)
        q[i, 0], dq[i, 0] = x0[0:2], x0[2:4]
        q[i, 1:], dq[i, 1:] = states[: m - 1, 0:2], states[: m - 1, 2:4]
        if i == 0:
            first[0], first[1:] = x0, states[: m - 1]
        tau[i] = outputs[:, rows["tau"]]
        cop[i] = outputs[:, rows["cop"]][:, 0]
        head[i] = outputs[:, rows["head"]][:, 0]
        if takeover is not None:
            takeover[i] = outputs[:, rows["takeover"]][:, 0]

    if threads == 1 or n == 1:
        for i in range(n):
            one(i)
    else:
        with ThreadPoolExecutor(max_workers=min(threads, n)) as pool:
            list(pool.map(one, range(n)))
    beyond = ~np.all(np.isfinite(q), axis=2) | np.any(np.abs(q) > FALL_ANGLE, axis=2)  # (n, m)
    fell = beyond.any(axis=1)
    for i in np.flatnonzero(fell):
        k = int(np.argmax(beyond[i])) + 1  # keep the sample that passed 60 deg, as simulate does
        for a in (q, dq, tau, cop, head) + ((takeover,) if takeover is not None else ()):
            a[i, k:] = np.nan
    time = np.arange(m) * sim.dt
    # The step's stability along the first trial (every trial sees the same loop and step; the
    # noise moves the states it is checked at by little).
    first = first[np.all(np.isfinite(first), axis=1)]
    every = np.arange(0, first.shape[0], max(1, round(STIFFNESS_STRIDE_S / sim.dt)))
    verdict = stiff_mode(loop, first[every].T, sim.stages[every, :4].T, p, h, time[every], every_state=False)
    protocol = sim.protocol
    return Ensemble(time=time, target=protocol.target(time)[0], frequency=protocol.frequency(time),
                    step=protocol.step_labels(time), phase=protocol.phase(time), q=q, dq=dq, tau=tau, cop=cop,
                    head=head, takeover=takeover, fell=fell, protocol=protocol, gains=gains, noise=noise,
                    seed=int(seed), loop=loop, unstable_step=None if verdict is None else str(verdict))

