"""The fixed-step RK4 integrator of the closed loop and its stability check.

- [`rk4`][dipfit.integrate.rk4]: one classical RK4 step of ``dx = f(x, r, p)`` (CasADi), the step
  that [`simulate`][dipfit.simulation.simulate] repeats and the fit's multiple shooting
  (dipfit.fitting.nlp) takes once per sampling interval;
- [`rk4_gain`][dipfit.integrate.rk4_gain]: RK4's amplification of a linear mode over one step;
- [`stiff_mode`][dipfit.integrate.stiff_mode] ([`StiffMode`][dipfit.integrate.StiffMode]): the
  decaying mode of a loop that a step amplifies along a run or a fit's nodes, or None.

Below both the simulation and the fit, which share the step and its check; the names are also
reachable from ``dipfit.simulation``, where dipfit 0.2 defined them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dipfit._compile import compiled_all, evaluate, mapped
from dipfit.controller import ClosedLoop

__all__ = ["FALL_WINDOW_S", "STIFFNESS_STRIDE_S", "StiffMode", "rk4", "rk4_gain", "stiff_mode"]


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
