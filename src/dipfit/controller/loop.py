"""The closed loop (paper section III-B, Fig. 5): a body, its gains and a strategy, in CasADi.

Nominal torque, with e = x_target - x_head, de = dx_target - J dq and
J+ = J^T / (J J^T) the minimum-norm pseudoinverse of the head Jacobian::

    tau0 = diag(kp) J+ e + diag(kd) J+ de - diag(stiffness) q - diag(damping) dq

with the paper's linear passive joints (``passive="linear"``, the default); a nonlinear
[`Passive`][dipfit.controller.passive.Passive] model replaces the last two terms by its own
``tau_p(q, dq)`` (docs/controller.md, "Nonlinear passive joints").

A [`Strategy`][dipfit.controller.strategies.Strategy] turns ``tau0`` into the applied torque;
with the saturation off it is ``tau0`` exactly.

The thresholds of eqs. (2)-(3) have a closed form: at a fixed state and hip torque, ddq is
affine in tau_ankle, so ``x_cop = (n0 + n1 t) / (d0 + d1 t)`` with ``t = tau_ankle``, and
``x_cop = X`` at ``t = (X d0 - n0) / (n1 - X d1)``. Under our conventions x_cop decreases with
t, so the toe edge gives the lower threshold and the heel edge the upper one. There is no
algebraic loop and no "previous time step".

The base of support (``bos``) runs by default from the heel to the metatarsal heads
(``"functional"``): in stance the centre of pressure cannot move further forward than the
metatarsal heads, the toes carrying little load (docs/controller.md, "Base of support");
``"foot"`` gives the anatomical heel-to-toe-tip length.

``sharpness`` (beta, 1/(N m)) selects the smooth variant used inside an NLP: every clamp,
``max(0, .)``, ``|.|`` and switch is replaced by a softplus / smooth absolute value / tanh of
that sharpness (the same sharpness in metres through the body weight). It stays strictly inside
the thresholds and converges to the exact scheme as beta grows (tested). Use beta >= 3.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from dipfit._compile import compiled
from dipfit._names import BOS_NAMES, PASSIVE_MODELS
from dipfit.anthropometrics import METATARSAL_FROM_HEEL_FRACTION, Body
from dipfit.controller.gains import GAIN_NAMES, Gains
from dipfit.controller.passive import Passive, passive_by_name
from dipfit.controller.strategies import GivenShare, HiddenState, NoSaturation, Strategy, strategy_by_name
from dipfit.controller.terms import CopLine, LoopTerms
from dipfit.errors import ControllerError
from dipfit.model import DIP

__all__ = ["BASES_OF_SUPPORT", "ClosedLoop", "CopLine", "LoopTerms"]

#: Names of the bases of support ``ClosedLoop(bos=...)`` knows.
BASES_OF_SUPPORT = BOS_NAMES

#: Names, units and rows of the body's own states.
BODY_STATES = (
    HiddenState("theta_ankle", "rad", -np.pi / 3, np.pi / 3, 0.05, "legs from the vertical, + forward"),
    HiddenState("theta_hip", "rad", -np.pi / 3, np.pi / 3, 0.05, "trunk relative to the legs, + flexion"),
    HiddenState("omega_ankle", "rad/s", -10.0, 10.0, 0.1, "ankle angular velocity"),
    HiddenState("omega_hip", "rad/s", -10.0, 10.0, 0.1, "hip angular velocity"),
)


class ClosedLoop:
    """The DIP with its controller: CasADi functions of the state, the target and the gains.

    The state ``x`` is (theta_ankle, theta_hip, omega_ankle, omega_hip) followed by the
    strategy's hidden states ([`state_names`][dipfit.controller.loop.ClosedLoop.state_names],
    [`state_units`][dipfit.controller.loop.ClosedLoop.state_units]). The target input ``r``
    (4 rows) holds the target's position, velocity and acceleration and the centre it
    oscillates about [m, m/s, m/s^2, m]. The parameters ``p`` are the eight gains in the order
    of ``GAIN_NAMES``. A loop cannot be changed once built:
    [`variant`][dipfit.controller.loop.ClosedLoop.variant] makes a new one.

    Parameters
    ----------
    dip : DIP
        The body's double inverted pendulum.
    gains : Gains, optional
        The loop's gains; default [`Gains.default_for`][dipfit.controller.gains.Gains.default_for]
        the body.
    saturation : bool
        Hold the ankle torque inside the base of support (eqs. 2-3); False gives the paper's
        controller without it ([`NoSaturation`][dipfit.controller.strategies.NoSaturation]).
    strategy : str or Strategy
        ``"takeover"`` (default), ``"paper-clamp"`` or ``"paper-hip"``, or a strategy object
        with its own parameters (``Takeover(decay_time=10)``).
    sharpness : float, optional
        beta [1/(N m)] of the smooth variant for an NLP; None (default) for the exact scheme.
    bos : str or (float, float)
        ``"functional"`` (default: heel to metatarsal heads), ``"foot"`` (heel to toe tip), or
        explicit (heel, toe) limits [m from the ankle].
    passive : str or Passive
        The passive joints: ``"linear"`` (default: the paper's spring-damper, with the Gains'
        stiffness and damping), ``"riener-edrich"`` or ``"cubic"``, or a passive object with its
        own parameters (``CubicPassive(stiffening=1.0)``); docs/controller.md, "Nonlinear
        passive joints".
    memory : str
        ``"state"`` (default): the strategy's hidden states are states of the loop.
        ``"input"``: the take-over share ``z`` is read from a fifth row of ``r`` and the loop has
        the body's four states only ([`GivenShare`][dipfit.controller.strategies.GivenShare]), for
        an identification that estimates the share from the data.
    delay : float
        The sensorimotor delay [s], default 0. The controller (the head task's PD through the
        Jacobian, the saturation's CoP estimate, the take-over's triggers: everything the nervous
        system computes) acts on the body's angles and velocities of ``delay`` seconds ago, its
        own hidden states and the target at the present; the passive joints act on the present
        state and the body moves under the torque applied now
        ([`delayed_ode_fn`][dipfit.controller.loop.ClosedLoop.delayed_ode_fn]). Physiological
        loops have 0.1-0.2 s (Peterka 2002, J Neurophysiol 88:1097-1118; van der Kooij et al.
        1999, J Neurosci Methods 89:123-135). Largest before upright is lost:
        [`critical_delay`][dipfit.controller.loop.ClosedLoop.critical_delay]. At most 1 s.

    Raises
    ------
    TypeError
        When ``dip`` is not a [`DIP`][dipfit.model.DIP].
    ControllerError
        For an unknown strategy, passive model or base of support, a bad sharpness or delay, or
        gains that cannot hold the body upright (checked without the delay).

    Examples
    --------
    The paper's subject with its own default gains, the take-over and the functional base of
    support (heel to metatarsal heads, [m from the ankle]); the head's standing position [m from
    the ankle] and the posture that holds it [rad]; the same loop without the saturation:

    >>> import dipfit as dp
    >>> loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()))
    >>> loop.bos, type(loop.strategy).__name__
    ((-0.048, 0.116), 'Takeover')
    >>> centre = loop.standing_target()
    >>> round(centre, 3), [round(float(q), 4) for q in loop.equilibrium(centre)]
    (0.071, [0.0262, 0.0302])
    >>> type(loop.variant(saturation=False).strategy).__name__
    'NoSaturation'
    """

    def __init__(
        self,
        dip: DIP,
        gains: Gains | None = None,
        *,
        saturation: bool = True,
        strategy: str | Strategy = "takeover",
        sharpness: float | None = None,
        bos: str | tuple[float, float] = "functional",
        memory: str = "state",
        passive: str | Passive = "linear",
        delay: float = 0.0,
    ) -> None:
        if not isinstance(dip, DIP):
            raise TypeError(f"ClosedLoop needs a dipfit.DIP, got {type(dip).__name__}")
        if isinstance(strategy, str):
            strategy = strategy_by_name(strategy)
        elif not isinstance(strategy, Strategy):
            raise ControllerError(f"strategy must be a name or a Strategy, got {type(strategy).__name__}")
        if isinstance(passive, str):
            passive = passive_by_name(passive)
        elif not isinstance(passive, Passive):
            raise ControllerError(f"passive must be a name ({', '.join(PASSIVE_MODELS)}) or a Passive, "
                                  f"got {type(passive).__name__}")
        if sharpness is not None and not (np.isfinite(sharpness) and sharpness > 0):
            raise ControllerError(f"sharpness = {sharpness} 1/(N m): must be positive (or None for exact)")
        gains = Gains.default_for(dip.body, gravity=dip.gravity) if gains is None else gains
        if not isinstance(gains, Gains):
            raise ControllerError(f"gains must be a dipfit.Gains, got {type(gains).__name__}")
        self.dip = dip
        self.gains = gains
        #: The passive joint model (a [`Passive`][dipfit.controller.passive.Passive]).
        self.passive = passive
        self.saturation = bool(saturation)
        #: The strategy object the loop composes (NoSaturation when the saturation is off).
        self.strategy = strategy if self.saturation else NoSaturation()
        self._requested_strategy = strategy
        if memory not in ("state", "input"):
            raise ControllerError(f"memory = {memory!r}: choose 'state' or 'input'")
        self.memory = memory
        if memory == "input":
            self.strategy = GivenShare(base=self.strategy)
        #: Rows of the input r: the target (position, velocity, acceleration, centre), and the
        #: take-over share when ``memory="input"``.
        self.n_inputs = 4 if memory == "state" else 5
        self.sharpness = sharpness
        #: The sensorimotor delay [s]: the controller acts on the body's state of ``delay`` s ago.
        self.delay = _check_delay(delay)
        self.bos_name, self.bos = _base_of_support(dip, bos)
        self.hidden_states = self.strategy.hidden_states(self)
        self.states = BODY_STATES + self.hidden_states
        #: The loop's parameters: the eight gains, then the passive model's fitted fields.
        self.parameter_names = tuple(GAIN_NAMES) + tuple(passive.FITTED)
        self.n_params = len(self.parameter_names)
        self.n_states = len(self.states)
        self._build()
        self.check_upright(gains)
        self._frozen = True

    def __setattr__(self, name, value) -> None:
        if getattr(self, "_frozen", False) and name != "__dict__" and not name.startswith("_cached"):
            raise AttributeError(f"a ClosedLoop cannot be changed once built ({name}); use loop.variant({name}=...)")
        object.__setattr__(self, name, value)

    # -- description -------------------------------------------------------------------
    @property
    def strategy_name(self) -> str:
        """The name of the strategy ("takeover", "paper-clamp", "paper-hip", or
        "none" with the saturation off)."""
        return self.strategy.name

    @property
    def passive_name(self) -> str:
        """The name of the passive model ("linear", "riener-edrich" or "cubic")."""
        return self.passive.name

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the rows of the state ``x``: the body's four, then the hidden states."""
        return tuple(s.name for s in self.states)

    @property
    def state_units(self) -> tuple[str, ...]:
        """SI units of the rows of the state ``x`` ("rad", "rad/s", then the hidden states')."""
        return tuple(s.unit for s in self.states)

    @property
    def com_reference(self) -> float:
        """The middle of the base of support [m from the ankle]: where the standing posture puts
        the centre of mass, and where the take-over holds it."""
        return 0.5 * (self.bos[0] + self.bos[1])

    def __repr__(self) -> str:
        body = self.dip.body
        return (f"ClosedLoop({body.mass:.1f} kg, {body.height:.2f} m body; strategy {self.strategy_name}; "
                f"base of support {self.bos_name} [{self.bos[0]:.3f}, {self.bos[1]:.3f}] m; "
                + ("" if self.passive.linear else f"passive {self.passive_name}; ")
                + (f"delay {1e3 * self.delay:.4g} ms; " if self.delay else "") + f"{self.gains!r})")

    # -- symbolic construction ----------------------------------------------------------
    def _build(self) -> None:
        dip = self.dip
        x = ca.SX.sym("x", self.n_states)
        r = ca.SX.sym("r", self.n_inputs)
        p = ca.SX.sym("p", self.n_params)
        q, dq = x[0:2], x[2:4]
        terms = LoopTerms(self, q, dq, r, p)
        output = self.strategy.build(terms, x[4:])
        tau = output.tau
        line = terms.line(q, dq, tau[1])
        ddq = line.a0 + line.a1 * tau[0]
        dx = ca.vertcat(dq, ddq, *output.rates)
        if dx.numel() != self.n_states:
            raise ControllerError(f"strategy {self.strategy_name} gives {dx.numel() - 4} hidden rates for "
                                  f"{len(self.hidden_states)} hidden states")
        self.ode_fn = ca.Function("closed_loop", [x, r, p], [dx], ["x", "r", "p"], ["dx"])
        out = {"tau": tau, "cop": line.cop(tau[0]), "head": dip.head_position_fn(q), "tau_nominal": terms.tau0,
               **(output.signals or {})}
        # The acceleration the nominal loop gives at a body state: for the still posture.
        self._nominal_fn = ca.Function("nominal_acceleration", [x[0:4], r[0:4], p],
                                       [dip.forward_dynamics_fn(q, dq, terms.tau0)])
        #: The outputs stacked in one column, in the order of ``output_layout``.
        self.output_vector_fn = ca.Function("output_vector", [x, r, p],
                                            [ca.vertcat(*[ca.vec(v) for v in out.values()])])
        self.output_layout = tuple((name, value.numel()) for name, value in out.items())

    @cached_property
    def _cached_delayed(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """(delayed_ode_fn, delayed_output_vector_fn, the nominal delayed acceleration)."""
        x = ca.SX.sym("x", self.n_states)
        seen_state = ca.SX.sym("x_delayed", 4)
        r = ca.SX.sym("r", self.n_inputs)
        p = ca.SX.sym("p", self.n_params)
        q, dq = x[0:2], x[2:4]
        # What the nervous system computes, it computes from the body's state of `delay` ago
        # (its own memory, the hidden states, and the target are current) ...
        seen = LoopTerms(self, seen_state[0:2], seen_state[2:4], r, p)
        output = self.strategy.build(seen, x[4:])
        # ... and commands the active torque: its plan less the passive torque it expects there.
        # The spring-dampers act on the present state, the body moves under the present torque.
        passive_now = self.passive.torque(q, dq, seen.stiffness, seen.damping, seen.fitted)
        active = output.tau - seen.passive
        tau = active + passive_now
        line = seen.line(q, dq, tau[1])
        ddq = line.a0 + line.a1 * tau[0]
        dx = ca.vertcat(dq, ddq, *output.rates)
        ode = ca.Function("closed_loop_delayed", [x, seen_state, r, p], [dx], ["x", "x_delayed", "r", "p"], ["dx"])
        out = {"tau": tau, "cop": line.cop(tau[0]), "head": self.dip.head_position_fn(q),
               "tau_nominal": seen.tau0 - seen.passive + passive_now, **(output.signals or {})}
        layout = tuple((name, value.numel()) for name, value in out.items())
        if layout != self.output_layout:  # pragma: no cover - the strategies give the same signals
            raise ControllerError(f"the delayed loop's outputs {layout} differ from the loop's {self.output_layout}")
        outputs = ca.Function("output_vector_delayed", [x, seen_state, r, p],
                              [ca.vertcat(*[ca.vec(v) for v in out.values()])])
        nominal_tau = seen.tau0 - seen.passive + passive_now
        nominal = ca.Function("nominal_acceleration_delayed", [x[0:4], seen_state, r[0:4], p],
                              [self.dip.forward_dynamics_fn(q, dq, nominal_tau)])
        return ode, outputs, nominal

    @property
    def delayed_ode_fn(self) -> ca.Function:
        """``dx = f(x, x_delayed, r, p)``: the loop with its controller fed ``x_delayed``.

        ``x_delayed`` is the body's state (theta_ankle, theta_hip, omega_ankle, omega_hip) of
        ``delay`` seconds ago [rad, rad/s]. The strategy (with its saturation, built from the
        delayed state: the CoP it predicts is the nervous system's estimate) plans a torque
        ``tau_c``; the torque applied is ``tau_c - tau_p(x_delayed) + tau_p(x)``: the active
        part of the plan, plus the passive joints' torque at the present state. With
        ``x_delayed = x[:4]`` it is ``ode_fn``. A loop of any ``delay`` has it; a simulation
        uses it when ``delay > 0``.
        """
        return self._cached_delayed[0]

    @property
    def delayed_output_vector_fn(self) -> ca.Function:
        """``output_vector_fn`` of the delayed loop, ``(x, x_delayed, r, p) -> y`` (the same
        ``output_layout``; the torques are those applied, the CoP the one the ground gives)."""
        return self._cached_delayed[1]

    def delay_crossings(self, gains: Gains | None = None, *, max_frequency: float = 50.0) -> list[tuple[float, float]]:
        """Where the nominal loop linearised about upright, with a delay, has a root on the
        imaginary axis: the (delay [s], frequency [Hz]) pairs, smallest delay first.

        The linearised loop is ``dx = A0 x + A1 x(t - tau)`` (``A0`` the derivative of
        [`delayed_ode_fn`][dipfit.controller.loop.ClosedLoop.delayed_ode_fn]'s nominal loop by the
        present state, ``A1`` by the delayed one, at the still posture of
        [`upright_growth_rate`][dipfit.controller.loop.ClosedLoop.upright_growth_rate]). With
        ``x = (q, dq)`` and the lower blocks ``A0 = [Aq Ad]``, ``A1 = [Bq Bd]``, a root
        ``s = i w`` satisfies ``det(C(w) - mu E(w)) = 0``, ``C = -w^2 I - i w Ad - Aq``,
        ``E = i w Bd + Bq``, ``mu = exp(-i w tau)``: the two eigenvalues ``mu`` of ``E^-1 C`` are
        followed over ``w``, and each ``w`` where one has ``|mu| = 1`` (bracketed on a grid of
        4000 frequencies, then Brent's method) gives the delays ``tau = -arg(mu) / w`` modulo
        ``2 pi / w``, the smallest positive one listed.

        Parameters
        ----------
        gains : Gains, optional
            Default the loop's.
        max_frequency : float
            Highest frequency searched [Hz], default 50 Hz.

        Returns
        -------
        list of (float, float)
            (delay [s], frequency [Hz]) of each crossing; empty when no delay destabilises the
            linearised loop below ``max_frequency``.
        """
        from scipy.optimize import brentq

        lower = self._delay_linearisation(gains)
        if lower is None:
            return []
        aq, ad, bq, bd = lower

        def mus(w: float) -> np.ndarray:
            # det(C - mu E) = det C - mu (c11 e22 + c22 e11 - c12 e21 - c21 e12) + mu^2 det E; the
            # delayed PD acts through J+ J, of rank one, so det E vanishes and one mu is infinite.
            c = -(w**2) * np.eye(2) - 1j * w * ad - aq
            e = 1j * w * bd + bq
            cross = c[0, 0] * e[1, 1] + c[1, 1] * e[0, 0] - c[0, 1] * e[1, 0] - c[1, 0] * e[0, 1]
            det_c, det_e = np.linalg.det(c), np.linalg.det(e)
            if abs(det_e) <= 1e-10 * np.abs(e).max() ** 2:
                return np.array([det_c / cross, np.inf])
            return np.roots([det_e, -cross, det_c])

        def gap(w: float, which: int) -> float:
            return float(np.sort(np.abs(mus(w)))[which] - 1.0)

        grid = np.geomspace(1e-3, 2 * np.pi * max_frequency, 4000)
        crossings = []
        for which in (0, 1):
            values = np.array([gap(w, which) for w in grid])
            for k in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
                w = brentq(gap, grid[k], grid[k + 1], args=(which,), xtol=1e-14, rtol=1e-13)
                mu = mus(w)
                mu = mu[np.argmin(np.abs(np.abs(mu) - 1))]
                crossings.append((float(np.mod(-np.angle(mu), 2 * np.pi) / w), float(w / (2 * np.pi))))
        return sorted(crossings)

    def critical_delay(self, gains: Gains | None = None) -> float:
        """The largest delay [s] the loop holds upright with: the smallest at which a root of the
        linearised delayed loop reaches the imaginary axis
        ([`delay_crossings`][dipfit.controller.loop.ClosedLoop.delay_crossings]).

        The loop with no delay is stable (the constructor checks it), roots move continuously
        with the delay and can enter the right half-plane only through the imaginary axis (not
        at s = 0: the static stiffness does not depend on the delay), so the first crossing is
        the critical delay. Beyond it a small sway grows at the crossing's frequency; the
        nonlinear loop (saturation, take-over) acts only once the sway has grown (tested
        against simulations just below and above it).

        Parameters
        ----------
        gains : Gains, optional
            Default the loop's.

        Returns
        -------
        float
            The critical delay [s]; ``inf`` when no delay below 50 Hz destabilises the loop.
        """
        crossings = self.delay_crossings(gains)
        return crossings[0][0] if crossings else float("inf")

    def _delay_linearisation(self, gains: Gains | None):
        """(Aq, Ad, Bq, Bd): d ddq / d (q, dq) of the present and the delayed state at the still
        posture of ``upright_growth_rate``; None when there is none."""
        p = self.parameter_vector(gains)
        head = float(self.dip.head_position(np.zeros(2)))
        at = np.zeros(4)
        if not self.passive.linear:
            try:
                at[:2] = self.equilibrium(head, gains)
            except ControllerError:
                return None
        now, seen = ca.SX.sym("x", 4), ca.SX.sym("y", 4)
        acc = self._cached_delayed[2](now, seen, ca.DM([head, 0.0, 0.0, head]), p)
        jac = ca.Function("j", [now, seen], [ca.jacobian(acc, now), ca.jacobian(acc, seen)])
        a0, a1 = (np.array(v) for v in jac(at, at))
        return a0[:, :2], a0[:, 2:], a1[:, :2], a1[:, 2:]

    # -- numeric helpers ----------------------------------------------------------------
    @cached_property
    def _compiled_outputs(self) -> ca.Function:
        return compiled(self.output_vector_fn)

    def outputs(self, states: np.ndarray, r: np.ndarray, p) -> dict[str, np.ndarray]:
        """Torques, CoP, head position and internal signals for states (n_x, N), targets (4, N).

        Parameters
        ----------
        states : numpy.ndarray
            States, one column per sample, shape (n_states, N) [rad, rad/s, hidden states' units].
        r : numpy.ndarray
            Inputs, shape (n_inputs, N): target position, velocity, acceleration and centre
            [m, m/s, m/s^2, m], and the take-over share [1] when ``memory="input"``.
        p : array_like
            The eight gains in the order of ``GAIN_NAMES`` [N m/rad, N m s/rad], or all the
            loop's parameters (``parameter_names``).

        Returns
        -------
        dict of str to numpy.ndarray
            As [`unpack_outputs`][dipfit.controller.loop.ClosedLoop.unpack_outputs]: ``tau`` and
            ``tau_nominal`` (N, 2) [N m], ``cop`` (N,) [m], ``head`` (N,) [m], and the
            strategy's signals.
        """
        n = states.shape[1]
        stacked = np.array(self._compiled_outputs.map(n)(states, r, self.complete(p)))
        return self.unpack_outputs(stacked)

    def unpack_outputs(self, stacked: np.ndarray) -> dict[str, np.ndarray]:
        """Split the rows of ``output_vector_fn`` results (n_y, N) into named arrays.

        Parameters
        ----------
        stacked : numpy.ndarray
            The outputs stacked by rows in the order of ``output_layout``, shape (n_y, N).

        Returns
        -------
        dict of str to numpy.ndarray
            One entry per name of ``output_layout``: shape (N, size) for an output of several
            rows, (N,) for a single row.
        """
        result, row = {}, 0
        for name, size in self.output_layout:
            block = stacked[row : row + size]
            result[name] = block.T if size > 1 else block.ravel()
            row += size
        return result

    def upright_growth_rate(self, gains: Gains | None = None) -> float:
        """Largest real part [1/s] of the eigenvalues of the nominal loop linearised about upright,
        the head on a still target: negative when the gains hold the body up.

        Parameters
        ----------
        gains : Gains, optional
            The gains to test; default the loop's.

        Returns
        -------
        float
            The growth rate [1/s] of the nominal loop (``tau0``, no saturation). A nonlinear
            passive model is linearised at the still posture that holds the head over its
            upright position (its local stiffness ``-d tau_p / d q`` there: the Riener-Edrich
            moments are not zero upright), the linear one at upright, as before; ``inf`` when
            the nonlinear loop has no such still posture.
        """
        p = self.parameter_vector(gains)
        state = ca.SX.sym("s", 4)
        head = float(self.dip.head_position(np.zeros(2)))
        r = ca.DM([head, 0.0, 0.0, head])
        acceleration = self._nominal_fn(state, r, p)
        at = np.zeros(4)
        if not self.passive.linear:
            try:
                at[:2] = self.equilibrium(head, gains)
            except ControllerError:
                return float("inf")  # no still posture: the loop cannot hold the body
            if not np.all(np.abs(at[:2]) < np.pi / 2):  # Newton ran away: no still posture either
                return float("inf")
        jac = np.array(ca.Function("j", [state], [ca.jacobian(acceleration, state)])(at))
        if not np.all(np.isfinite(jac)):
            return float("inf")
        a = np.block([[np.zeros((2, 2)), np.eye(2)], [jac]])
        return float(np.max(np.linalg.eigvals(a).real))

    def check_upright(self, gains: Gains | None = None) -> None:
        """Raise ControllerError if ``gains`` (default: the loop's) cannot hold the body upright.

        Parameters
        ----------
        gains : Gains, optional
            The gains to test; default the loop's.

        Raises
        ------
        ControllerError
            When the upright growth rate is not negative (or not finite).
        """
        gains = gains or self.gains
        rate = self.upright_growth_rate(gains)
        if not np.isfinite(rate) or rate >= 0:
            body, g = self.dip.body, self.dip.gravity
            # The conditions a stable upright posture needs at each joint on its own, named where
            # they fail: the stiffness must outweigh the gravity stiffness of what the joint
            # carries (the whole body at the ankle, m g h; the trunk at the hip, m g c) and some
            # damping must act. Where each holds, the gains together are unstable.
            carried = {"ankle": ("m g h", body.moving_mass * g * body.upright_com_height),
                       "hip": ("the trunk's m g c", body.trunk.mass * g * body.trunk.com)}
            reasons = []
            for j, joint in enumerate(("ankle", "hip")):
                label, weight = carried[joint]
                stiffness = gains.kp[j] + gains.stiffness[j]
                if not stiffness > weight:
                    reasons.append(f"at the {joint} kp + stiffness = {stiffness:.4g} N m/rad must exceed "
                                   f"{label} = {weight:.0f} N m/rad")
                if not gains.kd[j] + gains.damping[j] > 0:
                    reasons.append(f"the {joint} has no damping (kd + damping = 0)")
            if not reasons:
                reasons.append("each joint's stiffness outweighs gravity and is damped, but "
                               + ("the passive joints' curves and the gains" if not self.passive.linear else
                                  "the gains together") + " are unstable through the controller's coupling")
            raise ControllerError(
                f"gains kp = ({gains.kp[0]:.4g}, {gains.kp[1]:.4g}), kd = ({gains.kd[0]:.4g}, {gains.kd[1]:.4g}), "
                f"stiffness = ({gains.stiffness[0]:.4g}, {gains.stiffness[1]:.4g}), damping = "
                f"({gains.damping[0]:.4g}, {gains.damping[1]:.4g})"
                + ("" if self.passive.linear else f" with the {self.passive_name} passive joints")
                + f" cannot hold the body upright (growth rate {rate:.3g} 1/s): {'; '.join(reasons)}; "
                "start from Gains.default_for(body)")

    def equilibrium(self, target_centre: float, gains: Gains | None = None) -> np.ndarray:
        """The still posture q [rad] the loop holds with the target at rest at ``target_centre``.

        Parameters
        ----------
        target_centre : float
            Target position, at rest [m, horizontal, from the ankle].
        gains : Gains, optional
            Default the loop's.

        Returns
        -------
        numpy.ndarray
            (theta_ankle, theta_hip) [rad], shape (2,), where the nominal loop's acceleration
            vanishes at rest (Newton's method from upright).

        Raises
        ------
        ControllerError
            When the root finder fails.
        """
        p = self.parameter_vector(gains)
        q = ca.SX.sym("q", 2)
        r = ca.vertcat(target_centre, 0, 0, target_centre)
        residual = self._nominal_fn(ca.vertcat(q, 0, 0), r, p)
        solve = ca.rootfinder("equilibrium", "newton", ca.Function("g", [q], [residual]))
        try:
            return np.array(solve(np.zeros(2))).ravel()
        except RuntimeError:
            raise ControllerError("no still posture holds the target: the gains cannot keep the body upright "
                                  "(are kp and stiffness zero?); give gains that balance the body") from None

    def standing_target(self, gains: Gains | None = None) -> float:
        """Target centre [m] whose still posture puts the whole-body CoM over the middle of the
        base of support.

        People stand with their centre of mass a few centimetres in front of the ankle, over the
        middle of the foot; the paper's target is centred on the subject's standing head position.

        Parameters
        ----------
        gains : Gains, optional
            Default the loop's.

        Returns
        -------
        float
            Target centre [m, horizontal, from the ankle] whose still posture puts the
            whole-body centre of mass at [`com_reference`][dipfit.controller.loop.ClosedLoop.com_reference].

        Raises
        ------
        ControllerError
            When the root finder fails.
        """
        p = self.parameter_vector(gains)
        unknown = ca.SX.sym("u", 3)  # q (2) and the target centre
        q, centre = unknown[0:2], unknown[2]
        r = ca.vertcat(centre, 0, 0, centre)
        residual = ca.vertcat(self._nominal_fn(ca.vertcat(q, 0, 0), r, p),
                              self.dip.com_fn(q)[0] - self.com_reference)
        solve = ca.rootfinder("standing", "newton", ca.Function("g", [unknown], [residual]))
        try:
            return float(np.array(solve([0.03, 0.0, 0.1]))[2, 0])
        except RuntimeError:
            raise ControllerError("no standing posture puts the centre of mass over mid-foot with these gains "
                                  "(are kp and stiffness zero?); give gains that balance the body, or "
                                  "--offset") from None

    def initial_state(self, target_centre: float, *, q0=None, gains: Gains | None = None) -> np.ndarray:
        """Still posture (or ``q0``), at rest, with the strategy's hidden states at rest.

        Parameters
        ----------
        target_centre : float
            Target position, at rest [m, horizontal, from the ankle]; it sets the still posture
            when ``q0`` is None.
        q0 : array_like, optional
            Joint angles (theta_ankle, theta_hip) [rad] to start from instead of the still
            posture.
        gains : Gains, optional
            Default the loop's.

        Returns
        -------
        numpy.ndarray
            Shape (n_states,): q [rad], zero velocities [rad/s], then the strategy's
            ``initial_hidden``.

        Raises
        ------
        ControllerError
            When ``q0`` is None and no still posture is found
            ([`equilibrium`][dipfit.controller.loop.ClosedLoop.equilibrium]).
        """
        q = self.equilibrium(target_centre, gains) if q0 is None else np.asarray(q0, float)
        dq = np.zeros(2)
        return np.concatenate([q, dq, self.strategy.initial_hidden(self, q, dq)])

    def parameter_vector(self, gains: Gains | None = None) -> np.ndarray:
        """The loop's parameters: ``gains`` (default the loop's) and the passive model's fitted fields.

        Parameters
        ----------
        gains : Gains, optional
            The gains; default the loop's.

        Returns
        -------
        numpy.ndarray
            Shape (n_params,), in the order of ``parameter_names`` [SI].
        """
        return np.concatenate([(gains or self.gains).to_vector(), self.passive.fitted_values()])

    def complete(self, p) -> np.ndarray:
        """The loop's whole parameter vector from ``p``: the eight gains alone get the passive
        model's own fitted fields appended; a whole vector is returned as it is.

        Parameters
        ----------
        p : array_like
            The eight gains [SI] (``GAIN_NAMES``), or all ``n_params`` parameters.

        Returns
        -------
        numpy.ndarray
            Shape (n_params,).
        """
        p = np.asarray(p, dtype=float).ravel()
        return np.concatenate([p, self.passive.fitted_values()]) if p.size == 8 < self.n_params else p

    def variant(self, **changes) -> ClosedLoop:
        """A new loop with some options changed (gains, saturation, strategy, sharpness, bos, passive).

        Parameters
        ----------
        **changes
            Keyword options of [`ClosedLoop`][dipfit.controller.loop.ClosedLoop] (``gains``,
            ``saturation``, ``strategy``, ``sharpness``, ``bos``, ``memory``, ``passive``, ``delay``);
            the others keep this loop's values.

        Returns
        -------
        ClosedLoop
            A new loop on the same [`DIP`][dipfit.model.DIP].

        Raises
        ------
        ControllerError
            As [`ClosedLoop`][dipfit.controller.loop.ClosedLoop], for an invalid option or gains
            that cannot hold the body upright.
        TypeError
            For an option name ``ClosedLoop`` does not take.
        """
        options = {"gains": self.gains, "saturation": self.saturation, "strategy": self._requested_strategy,
                   "sharpness": self.sharpness, "bos": self.bos if self.bos_name == "explicit" else self.bos_name,
                   "memory": self.memory, "passive": self.passive, "delay": self.delay, **changes}
        return ClosedLoop(self.dip, **options)


    def to_dict(self) -> dict:
        """The loop's description, from which [`from_dict`][dipfit.controller.loop.ClosedLoop.from_dict]
        builds the same loop (in another process: a joblib worker rebuilds the fit's loop from it).

        Returns
        -------
        dict
            ``"body"`` ([`Body.to_dict`][dipfit.anthropometrics.Body.to_dict]), ``"gravity"``
            [m/s^2], ``"gains"`` (the eight in the order of ``GAIN_NAMES``, SI), and the options
            of [`ClosedLoop`][dipfit.controller.loop.ClosedLoop]: ``"saturation"``,
            ``"strategy"`` and ``"passive"`` (the strategy and passive objects, frozen and
            picklable), ``"sharpness"`` [1/(N m)] or None, ``"bos"`` (its name, or (heel, toe)
            [m from the ankle]), ``"memory"`` and ``"delay"`` [s].
        """
        return {"body": self.dip.body.to_dict(), "gravity": self.dip.gravity,
                "gains": self.gains.to_vector().tolist(), "saturation": self.saturation,
                "strategy": self._requested_strategy, "sharpness": self.sharpness,
                "bos": self.bos if self.bos_name == "explicit" else self.bos_name, "memory": self.memory,
                "passive": self.passive, "delay": self.delay}

    @classmethod
    def from_dict(cls, data: dict) -> ClosedLoop:
        """The loop [`to_dict`][dipfit.controller.loop.ClosedLoop.to_dict] describes.

        Parameters
        ----------
        data : dict
            A loop's ``to_dict()`` (one without ``"delay"``, from an older dipfit, has none).

        Returns
        -------
        ClosedLoop
            A new loop on a new [`DIP`][dipfit.model.DIP] of the same body and gravity, with the
            same gains and options.

        Raises
        ------
        BodyError
            When the body's description is refused
            ([`Body.from_dict`][dipfit.anthropometrics.Body.from_dict]).
        ControllerError
            As [`ClosedLoop`][dipfit.controller.loop.ClosedLoop], for an invalid option.
        """
        dip = DIP(Body.from_dict(data["body"]), gravity=data["gravity"])
        return cls(dip, Gains.from_vector(data["gains"]), saturation=data["saturation"], strategy=data["strategy"],
                   sharpness=data["sharpness"], bos=data["bos"], memory=data["memory"], passive=data["passive"],
                   delay=data.get("delay", 0.0))


#: The longest delay a loop takes [s]: physiological loops have 0.1-0.2 s (Peterka 2002); beyond
#: a second no posture is held, and the history buffer grows with it.
MAX_DELAY = 1.0


def _check_delay(delay) -> float:
    """The delay [s] as a float, refused in one line when it is not a number in [0, MAX_DELAY]."""
    try:
        value = float(delay)
    except (TypeError, ValueError):
        raise ControllerError(f"delay = {delay!r}: give the sensorimotor delay in seconds (0.12 for 120 ms)") from None
    if not (np.isfinite(value) and 0 <= value <= MAX_DELAY):
        hint = " (in seconds: 120 ms is 0.12)" if value > MAX_DELAY else ""
        raise ControllerError(f"delay = {delay} s: must lie between 0 and {MAX_DELAY:g} s{hint}")
    return value


def _base_of_support(dip: DIP, bos) -> tuple[str, tuple[float, float]]:
    """(name, (heel, toe) [m from the ankle]) of a ``bos`` option."""
    foot = dip.body.foot
    if isinstance(bos, str):
        if bos == "functional":
            return bos, (foot.heel, foot.heel + METATARSAL_FROM_HEEL_FRACTION * foot.length)
        if bos == "foot":
            return bos, (foot.heel, foot.toe)
        raise ControllerError(f"bos = {bos!r}: unknown; choose {' or '.join(BASES_OF_SUPPORT)}, "
                              "or give (heel, toe) in m")
    try:
        heel, toe = (float(v) for v in bos)
    except (TypeError, ValueError):
        raise ControllerError(f"bos = {bos!r}: give a name or two numbers (heel, toe) in m") from None
    if not (np.isfinite(heel) and np.isfinite(toe) and heel < 0 < toe):
        raise ControllerError(f"bos = ({heel}, {toe}) m: need heel < 0 < toe, metres from the ankle")
    slack = 1e-9  # metres: a base of support given as the foot's own edges, round-off included
    if heel < foot.heel - slack or toe > foot.toe + slack:
        # The CoP cannot leave the foot: limits beyond it let the saturation hold a CoP the
        # ground cannot give (measured: bos=(-0.5, 0.9) put the CoP 0.41 m ahead of the ankle,
        # 0.26 m past the toe, and the run reported success and the CoP inside its BoS).
        raise ControllerError(f"bos = ({heel}, {toe}) m lies beyond the foot (heel {foot.heel:.4g} m, toe "
                              f"{foot.toe:.4g} m from the ankle): the CoP cannot leave the foot; give limits "
                              "within it, or bos='foot'")
    return "explicit", (heel, toe)
