"""The fixed-step RK4 integrator of the closed loop and its stability check.

- [`rk4`][dipfit.integrate.rk4]: one classical RK4 step of ``dx = f(x, r, p)`` (CasADi), the step
  that [`simulate`][dipfit.simulation.simulate] repeats and the fit's multiple shooting
  (dipfit.fitting.nlp) takes once per sampling interval;
- [`rk4_gain`][dipfit.integrate.rk4_gain]: RK4's amplification of a linear mode over one step;
- [`stiff_mode`][dipfit.integrate.stiff_mode] ([`StiffMode`][dipfit.integrate.StiffMode]): the
  decaying mode of a loop that a step amplifies along a run or a fit's nodes, or None;
- [`DelayedSteps`][dipfit.integrate.DelayedSteps]: the same RK4 for a delayed right-hand side
  ``dx = f(x, y, r, p)``, ``y`` the first rows of the state ``delay`` seconds ago, read from a
  history buffer of past samples by cubic Hermite interpolation.

Below both the simulation and the fit, which share the step and its check; the names are also
reachable from ``dipfit.simulation``, where dipfit 0.2 defined them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dipfit._compile import compiled_all, evaluate, mapped
from dipfit.controller import ClosedLoop

__all__ = ["FALL_WINDOW_S", "STIFFNESS_STRIDE_S", "DelayedSteps", "StiffMode", "rk4", "rk4_gain", "stiff_mode"]


def rk4(f: ca.Function, x, r0, r_half, r1, p, h: float) -> ca.SX:
    """One classical RK4 step of ``dx = f(x, r, p)`` with the input r at t, t + h/2 and t + h.

    Parameters
    ----------
    f : casadi.Function
        The right-hand side ``(x, r, p) -> dx`` (a loop's ``ode_fn``).
    x : casadi.SX or casadi.MX
        The state at t.
    r0, r_half, r1 : casadi.SX or casadi.MX
        The input at t, t + h/2 and t + h.
    p : casadi.SX or casadi.MX
        The parameters.
    h : float
        The step [s].

    Returns
    -------
    casadi.SX or casadi.MX
        The state at t + h, of the type of the arguments.
    """
    k1 = f(x, r0, p)
    k2 = f(x + h / 2 * k1, r_half, p)
    k3 = f(x + h / 2 * k2, r_half, p)
    k4 = f(x + h * k3, r1, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class DelayedSteps:
    """RK4 for a delayed right-hand side, ``dx(t) = f(x(t), y(t - delay), r(t), p)``, one output
    sample (``substeps`` steps of ``h``) at a time, with a history buffer of past samples.

    ``y`` is the first ``n_delayed`` rows of the state. The buffer holds, for each of the last
    ``depth`` output samples (newest first), ``y`` and its rate ``dy/dt`` (the first rows of
    ``f``) on each side of the sample: after it, RK4's first stage of the sample; before it,
    ``f`` at the sample's state with the previous sample's input, evaluated at the end of the
    previous sample (its last rows: the rate before the sample to come). The two differ where
    the rate jumps at a sample: at the run's start, from rest (0) to the loop's, and at a
    frequency change of a stepped protocol, where the target's velocity jumps (moved to a
    sample, so that no interval straddles it). Each RK4 stage needs ``y`` at ``t - delay`` (t the
    stage's time); that time lies between two buffered samples, or on one, and ``y`` there is
    the cubic Hermite interpolant of the two samples' values and rates: exact for a
    cubic, its error at most ``dt**4 / 384`` times the largest fourth derivative of ``y``
    (``dt`` the sampling interval), so RK4 keeps its fourth order (tested on a delay equation
    with a known solution). The delay is used as given, not rounded to a step: only the
    interpolation weights depend on it. Before the run starts (``t < 0``) the buffer holds the
    initial state at rest (rate 0): the body has been standing still.

    The delay must be at least one sampling interval, so that every stage's delayed time lies
    in samples already computed (the sample's own start for a delay of exactly one interval).

    Parameters
    ----------
    f : casadi.Function
        ``(x, y, r, p) -> dx``.
    delay : float
        The delay [s], at least ``dt``.
    dt : float
        The sampling interval [s]; the step is ``h = dt / substeps``.
    substeps : int
        RK4 steps per sample.

    Raises
    ------
    ValueError
        When the delay is shorter than ``dt`` or not finite.
    """

    def __init__(self, f: ca.Function, delay: float, dt: float, substeps: int) -> None:
        if not (math.isfinite(delay) and delay >= dt * (1 - 1e-9)):
            raise ValueError(f"delay = {delay} s: a delayed step needs at least one sampling interval ({dt} s)")
        self.f, self.delay, self.dt, self.substeps = f, float(delay), float(dt), int(substeps)
        self.h = dt / substeps
        self.n_x, self.n_delayed = f.size1_in(0), f.size1_in(1)
        #: Past samples the buffer holds: the oldest stage reads ``delay`` s back.
        self.depth = int(math.ceil(delay / dt - 1e-9))
        #: Rows of the buffer: ``depth`` samples of (y, dy/dt after, dy/dt before), then dy/dt
        #: before the sample to come.
        self.n_history = 3 * self.n_delayed * self.depth + self.n_delayed

    def _where(self, offset: float) -> tuple[int, float]:
        """(m, theta): ``offset`` [s] after the sample's start, less the delay, is sample m (0 the
        current one, -1 the one before, ...) plus theta sampling intervals, 0 <= theta < 1."""
        u = (offset - self.delay) / self.dt
        m = math.floor(u + 1e-9)
        theta = u - m
        return m, (0.0 if theta < 1e-9 else theta)

    def history_at(self, x0) -> np.ndarray:
        """The buffer of a run that starts from ``x0`` after standing still: ``y0`` at every past
        sample, at rest.

        Parameters
        ----------
        x0 : array_like
            The initial state, shape (n_x,).

        Returns
        -------
        numpy.ndarray
            Shape (n_history,).
        """
        y0 = np.asarray(x0, float)[: self.n_delayed]
        return np.append(np.tile(np.concatenate([y0, np.zeros(2 * self.n_delayed)]), self.depth),
                         np.zeros(self.n_delayed))

    def sample(self, x, history, stages, p) -> tuple[ca.SX, ca.SX, ca.SX]:
        """One output sample: (state after it, buffer after it, ``y`` delayed at its start).

        Parameters
        ----------
        x : casadi.SX
            The state at the sample's start, (n_x, 1).
        history : casadi.SX
            The buffer, (n_history, 1), newest sample first.
        stages : casadi.SX
            The input at t, t + h/2, ..., t + dt: (n_r, 2 substeps + 1).
        p : casadi.SX
            The parameters.

        Returns
        -------
        (casadi.SX, casadi.SX, casadi.SX)
            The state after the sample, the buffer after it, and ``y(t - delay)`` at the
            sample's start t.
        """
        nd, h, dt = self.n_delayed, self.h, self.dt
        w = 3 * nd
        # Each past sample: (y, its rate after the sample, its rate before it), newest first.
        past = [(history[w * k: w * k + nd], history[w * k + nd: w * k + 2 * nd], history[w * k + 2 * nd: w * (k + 1)])
                for k in range(self.depth)]
        # The rate just before this sample: at rest (0) before the run, else the previous
        # sample's input at this state.
        now = {"y": x[:nd], "after": None, "before": history[self.n_history - nd:]}

        def node(m: int):
            return (now["y"], now["after"], now["before"]) if m == 0 else past[-m - 1]

        def delayed(offset: float):
            m, theta = self._where(offset)
            y0, v0, _ = node(m)
            if theta == 0.0:
                return y0
            y1, _, v1 = node(m + 1)  # the current sample's rate is known from its first stage on
            t2, t3 = theta * theta, theta * theta * theta
            return ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + theta) * dt * v0
                    + (3 * t2 - 2 * t3) * y1 + (t3 - t2) * dt * v1)

        xk, first = x, None
        for i in range(self.substeps):
            t0 = i * h
            if i == 0:
                first = delayed(0.0)
                k1 = self.f(xk, first, stages[:, 0], p)
                now["after"] = k1[:nd]
            else:
                k1 = self.f(xk, delayed(t0), stages[:, 2 * i], p)
            y_half = delayed(t0 + h / 2)
            k2 = self.f(xk + h / 2 * k1, y_half, stages[:, 2 * i + 1], p)
            k3 = self.f(xk + h / 2 * k2, y_half, stages[:, 2 * i + 1], p)
            y_end = delayed(t0 + h)
            k4 = self.f(xk + h * k3, y_end, stages[:, 2 * i + 2], p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # The rate before the next sample: this sample's input at the state it ends in.
        before_next = self.f(xk, y_end, stages[:, 2 * self.substeps], p)[:nd]
        newest = ca.vertcat(x[:nd], now["after"], now["before"])
        older = history[: w * (self.depth - 1)] if self.depth > 1 else ca.SX(0, 1)
        return xk, ca.vertcat(newest, older, before_next), first


def rk4_gain(z: np.ndarray) -> np.ndarray:
    """|R(z)|, RK4's amplification of a linear mode ``dx = lambda x`` over one step, z = h lambda
    (R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24; the step is stable for the mode where it is at most 1).

    Parameters
    ----------
    z : array_like
        h lambda, complex.

    Returns
    -------
    numpy.ndarray
        |R(z)|, the same shape.
    """
    z = np.asarray(z, dtype=complex)
    return np.abs(1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4))))


#: Time between two checks of the step's stability along a run [s] (0.06 s of a 0.4 s run of the
#: stepped protocol): the fast mode that the take-over opens (the hip carrying the task with the
#: ankle clamped) lasts while the ankle stays saturated, and on the paper's subject is met at
#: every sample after the transition. Before a fall every sample of the last FALL_WINDOW is
#: checked: a step that amplifies a mode brings the body down within a second of meeting it.
STIFFNESS_STRIDE_S = 0.25
FALL_WINDOW_S = 3.0


@lru_cache(maxsize=16)
def _state_jacobian(loop: ClosedLoop):
    """d dx / d x of the closed loop at one state, (x, r, p) -> (n_x, n_x), compiled (cached on
    disk like the integrator): in CasADi's virtual machine it took 45 of a stepped run's 240 ms,
    compiled about 2 ms (the same numbers)."""
    x, r, p = ca.SX.sym("x", loop.n_states), ca.SX.sym("r", loop.ode_fn.size1_in(1)), ca.SX.sym("p", loop.n_params)
    one = ca.Function("state_jacobian", [x, r, p], [ca.jacobian(loop.ode_fn(x, r, p), x)])
    return compiled_all([one], "state_jacobian", flags=("-O1",))[0]


@dataclass(frozen=True)
class StiffMode:
    """The decaying mode of the loop that limits an RK4 step most, where the step amplifies it
    ([`stiff_mode`][dipfit.integrate.stiff_mode])."""

    rate: complex
    """The mode's eigenvalue lambda [1/s] (Re lambda < 0)."""
    time: float
    """Where it was met [s]."""
    step: float
    """The RK4 step that was tried [s]."""
    largest_step: float
    """The largest step RK4 holds it with [s] (|R(h lambda)| = 1): the largest that holds every
    decaying mode at every state checked."""

    def __str__(self) -> str:
        mode = f"{self.rate.real:.4g}" + (f" {self.rate.imag:+.3g}j" if abs(self.rate.imag) > 1e-9 * abs(self.rate)
                                          else "")
        return (f"the RK4 step h = {1e3 * self.step:.3g} ms is unstable for the loop's mode of {mode} 1/s (met at "
                f"t = {self.time:.2f} s), which RK4 holds only up to h = {1e3 * self.largest_step:.3g} ms: the numbers "
                "are an artefact of the step")


def stiff_mode(loop: ClosedLoop, states: np.ndarray, inputs: np.ndarray, p: np.ndarray, h: float,
               time: np.ndarray, *, every_state: bool = True) -> StiffMode | None:
    """The decaying mode of the loop that an RK4 step of ``h`` amplifies most along a run, or None.

    The closed loop is linearised at the given states; a mode that decays (Re lambda < 0) but
    that RK4 amplifies (|R(h lambda)| > 1, [`rk4_gain`][dipfit.integrate.rk4_gain]) grows
    numerically where the body would not: the run, or a fit's discretisation, is an artefact of
    the step. Measured on the paper's subject: with the ankle saturated, the hip carrying the task
    adds a mode of -165 1/s, which RK4 holds up to h = 16.9 ms; at h = 20 ms the stepped run
    "fell" at t = 320 s, at 10 ms it stayed upright and matched a 3.3 ms run to 0.01 deg.

    Parameters
    ----------
    loop : ClosedLoop
        The loop.
    states : numpy.ndarray (n_x, M)
        States to linearise at.
    inputs : numpy.ndarray (n_inputs, M)
        The loop's inputs at those states.
    p : numpy.ndarray (n_params,)
        The loop's parameters [SI].
    h : float
        The RK4 step [s].
    time : numpy.ndarray (M,)
        The states' times [s].
    every_state : bool
        Take the limiting mode over every state (default: a fit's nodes, which follow the data),
        or only up to the first state where the step amplifies a mode (a simulated run, whose
        later states the numerical growth has made).

    Returns
    -------
    StiffMode or None
        The decaying mode that limits the step most over all the states (the smallest largest
        stable step; its ``str`` is a sentence for a message), or None when the step holds
        every decaying mode at every state.
    """
    finite = np.all(np.isfinite(states), axis=0) & np.all(np.isfinite(inputs), axis=0)
    if not finite.any():
        return None
    states, inputs, time = states[:, finite], inputs[:, finite], np.asarray(time)[finite]
    m, n_x = states.shape[1], states.shape[0]
    jac = evaluate(mapped(_state_jacobian(loop), m), states, inputs, p)[0].reshape(n_x, m, n_x).transpose(1, 0, 2)
    ok = np.all(np.isfinite(jac), axis=(1, 2))
    if not ok.any():
        return None
    lam = np.linalg.eigvals(jac[ok])  # (states, modes)
    decaying = lam.real < 0
    if not np.any(np.where(decaying, rk4_gain(h * lam), 0.0) > 1.0):
        return None  # the step holds every decaying mode: no bound to find (the usual case)
    # The largest stable step of every decaying mode, |R(h lambda)| = 1, by bisection on all at
    # once: each ray from 0 into the left half-plane leaves RK4's stability region once, at
    # |h lambda| between 2.6 and 3 (2.785 on the real axis).
    size = np.where(decaying, np.abs(lam), 1.0)
    lo, hi = np.zeros(lam.shape), 3.0 / size
    for _ in range(60):
        mid = (lo + hi) / 2
        stable = rk4_gain(mid * lam) <= 1.0
        lo, hi = np.where(stable, mid, lo), np.where(stable, hi, mid)
    largest = np.where(decaying, lo, np.inf)
    amplified = np.flatnonzero(np.any(h > largest, axis=1))
    if not amplified.size:
        return None
    if not every_state:  # a run's states after the first amplified mode are the artefact's own
        largest = largest[: amplified[0] + 1]
    k, i = np.unravel_index(np.argmin(largest), largest.shape)
    return StiffMode(rate=complex(lam[k, i]), time=float(time[ok][k]), step=h, largest_step=float(largest[k, i]))
