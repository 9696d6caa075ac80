"""How the ankle saturation and the hip take-over act: one small class per strategy.

A strategy turns the paper's nominal torque (``tau0`` of [`LoopTerms`][dipfit.controller.terms.LoopTerms]) into the
torque applied to the body, and declares the hidden states it needs (their names, units and
bounds, so that a simulation starts them right and an identification can estimate them).
[`ClosedLoop`][dipfit.controller.loop.ClosedLoop] composes a body, gains and one strategy (a strategy sees
the terms and the body and base of support, dipfit.controller.terms, never the loop's class):

- [`NoSaturation`][dipfit.controller.strategies.NoSaturation] (``saturation=False``): the torque is exactly ``tau0``;
- [`PaperClamp`][dipfit.controller.strategies.PaperClamp] (``"paper-clamp"``): the strict reading of the
  paper, the ankle torque clamped between the thresholds of eqs. (2)-(3), the hip torque left as it is;
- [`PaperHip`][dipfit.controller.strategies.PaperHip] (``"paper-hip"``): the strict reading with the
  take-over: while the ankle is clamped, the hip gets the whole head task;
- [`Takeover`][dipfit.controller.strategies.Takeover] (``"takeover"``, the default): dipfit's design
  (docs/controller.md).

Both strict readings fall within seconds of the first sustained saturation (docs/controller.md
gives the evidence; tests keep them selectable and check that they fall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, ClassVar

import casadi as ca
import numpy as np

from dipfit.errors import ControllerError

if TYPE_CHECKING:  # pragma: no cover
    from dipfit.controller.terms import LoopSetting, LoopTerms

__all__ = [
    "STRATEGIES",
    "GivenShare",
    "HiddenState",
    "NoSaturation",
    "PaperClamp",
    "PaperHip",
    "Strategy",
    "StrategyOutput",
    "Takeover",
    "strategy_by_name",
]


@dataclass(frozen=True)
class HiddenState:
    """A state of the controller beyond the body's angles and velocities."""

    name: str
    """Name of the state, as in the loop's ``state_names``."""
    unit: str
    """SI unit ("1" for a dimensionless share)."""
    lower: float
    """Smallest value the state can take (a bound for an identification)."""
    upper: float
    """Largest value the state can take."""
    scale: float
    """Typical size, for scaling an NLP and for weak priors."""
    description: str
    """What the state is, in words."""


@dataclass(frozen=True)
class StrategyOutput:
    """What a strategy gives the loop: the applied torque, the rates of its hidden states and
    named internal signals (CasADi expressions)."""

    tau: ca.SX
    """Applied torque (tau_ankle, tau_hip) [N m]."""
    rates: tuple = ()
    """Time derivatives of the hidden states, in the order of
    [`Strategy.hidden_states`][dipfit.controller.strategies.Strategy.hidden_states]."""
    signals: dict | None = None
    """Internal signals by name, written into the simulation result's ``extra``."""


class Strategy:
    """Base class: a strategy has a ``name`` and builds its torque from LoopTerms."""

    name: ClassVar[str] = ""
    """The name (``--strategy``)."""
    saturation: ClassVar[bool] = True
    """Whether the strategy holds the ankle torque inside the base of support."""

    def hidden_states(self, loop: LoopSetting) -> tuple[HiddenState, ...]:
        """The hidden states this strategy adds to the loop (none by default).

        Parameters
        ----------
        loop : ClosedLoop
            The loop being built (its body and base of support may set the states' bounds).

        Returns
        -------
        tuple of HiddenState
            In the order they follow the body's four states in the loop's state vector.
        """
        return ()

    def initial_hidden(self, loop: LoopSetting, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The hidden states at the start of a run from the posture (q, dq): at rest.

        Parameters
        ----------
        loop : ClosedLoop
            The loop the run uses.
        q : numpy.ndarray
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,).
        dq : numpy.ndarray
            Joint angular velocities [rad/s], shape (2,).

        Returns
        -------
        numpy.ndarray
            One value per hidden state, shape (n_hidden,): zeros here.
        """
        return np.zeros(len(self.hidden_states(loop)))

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:  # pragma: no cover
        """The applied torque, as CasADi expressions of ``terms`` and the hidden states.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states, (n_hidden, 1), in the order of
            [`hidden_states`][dipfit.controller.strategies.Strategy.hidden_states].

        Returns
        -------
        StrategyOutput
            The applied torque, the hidden states' rates and named signals.

        Raises
        ------
        NotImplementedError
            Always, in the base class: each strategy defines its own.
        """
        raise NotImplementedError

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                continue
            if not (math.isfinite(value) and value >= 0):
                raise ControllerError(f"{type(self).__name__}.{f.name} = {value}: must be finite and not negative")


@dataclass(frozen=True)
class NoSaturation(Strategy):
    """The saturation off: the torque is the paper's nominal torque ``tau0``, exactly."""

    name: ClassVar[str] = "none"
    saturation: ClassVar[bool] = False

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:
        """The applied torque: ``tau0``, unchanged.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states: none (unused).

        Returns
        -------
        StrategyOutput
            ``tau`` = ``terms.tau0`` [N m]; no rates, no signals.
        """
        return StrategyOutput(tau=terms.tau0)


@dataclass(frozen=True)
class PaperClamp(Strategy):
    """The strict reading: clamp tau_ankle between the thresholds of eqs. (2)-(3)."""

    name: ClassVar[str] = "paper-clamp"

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:
        """The applied torque: ``tau0`` with its ankle component clamped between the thresholds.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states: none (unused).

        Returns
        -------
        StrategyOutput
            ``tau`` = (clamped tau0_ankle, tau0_hip) [N m], the thresholds taken at tau0_hip; no rates,
            no signals.
        """
        tau0 = terms.tau0
        lo, hi = terms.thresholds(terms.line(terms.q, terms.dq, tau0[1]))
        return StrategyOutput(tau=ca.vertcat(terms.clip(tau0[0], lo, hi), tau0[1]))


@dataclass(frozen=True)
class PaperHip(Strategy):
    """The strict reading with the take-over: while the ankle is clamped the hip gets the whole
    head task, ``tau_hip = (kp_hip e + kd_hip de) / J_hip - stiffness_hip q_hip - damping_hip dq_hip``."""

    name: ClassVar[str] = "paper-hip"

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:
        """The applied torque: the hip takes the head task while tau0_ankle lies outside the thresholds.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states: none (unused).

        Returns
        -------
        StrategyOutput
            ``tau`` = (tau_ankle clamped between the thresholds at the new tau_hip, tau_hip) [N m];
            no rates, no signals.
        """
        tau0, q, dq = terms.tau0, terms.q, terms.dq
        lo, hi = terms.thresholds(terms.line(q, dq, tau0[1]))
        clamped = ca.logic_or(tau0[0] > hi, tau0[0] < lo)
        hip_task = (terms.kp[1] * terms.e + terms.kd[1] * terms.de) / terms.jacobian[1] + terms.passive[1]
        tau_hip = ca.if_else(clamped, hip_task, tau0[1])
        lo, hi = terms.thresholds(terms.line(q, dq, tau_hip))
        return StrategyOutput(tau=ca.vertcat(terms.clip(tau0[0], lo, hi), tau_hip))


@dataclass(frozen=True)
class Takeover(Strategy):
    """dipfit's take-over: a memory of lost balance hands the head task to the hip.

    The ankle torque is always held inside the thresholds of eqs. (2)-(3). On top of the paper's
    controller, a memory ``z`` in [0, 1] (the share of the task handed to the hip):

    - **rises** (``rise_time``) while the extrapolated centre of mass of the body,
      ``X = x_com + v_com / omega_0`` with ``omega_0 = sqrt(g / l)`` (Hof, Gazendam and Sinke
      2005, J Biomech 38:1-8), lies beyond the base of support: there even a CoP held at the edge
      of the foot cannot stop the centre of mass, the ankle strategy has lost balance;
    - moves the head task to the hip through a weighted pseudoinverse (the ankle's weight goes
      from 1 to ``ankle_share``) and recruits a centre-of-mass term in the null space of the head
      task, ``z N_W Jc+ f_com``, ``f_com = -k_c (x_com - x_mid) - d_c v_com``, with
      ``k_c = m (r omega_p)^2`` and ``d_c = 2 zeta m r omega_p`` (m and omega_p = sqrt(g / h)
      the swaying segments' mass and pendulum frequency, r = ``com_frequency_ratio``,
      zeta = ``com_damping_ratio``);
    - is **released** (decays with ``decay_time``) only where the ankle strategy would fit inside
      the base of support: an internal model of the paper's unsaturated loop (the shadow
      ``q_s, dq_s``, driven by the same target with the same gains) gives the CoP the ankle
      strategy would need, ``c_s``, by eq. (1) and the same thresholds that saturate the ankle
      torque; an envelope ``E`` [m] follows the peaks of its distance from the middle of the
      base of support (capped at the half-length), and ``z`` may decay only while ``E`` is below
      the half-length (a smooth gate of width ``gate_width``).

    With ``z = 0`` the torque is the paper's ``tau0`` exactly, and the shadow moves exactly as
    the body does until the ankle first saturates. Why the down-switch cannot lie above the
    up-switch, for any body: docs/controller.md, "Release and hysteresis".

    Raises
    ------
    ControllerError
        For a parameter that is negative or not finite, ``ankle_share`` outside [0, 1], or a
        rise, decay, trigger or gate parameter (``rise_time``, ``decay_time``, ``envelope_rise``,
        ``envelope_decay``, ``trigger_width``, ``gate_width``) that is not positive.
    """

    name: ClassVar[str] = "takeover"

    rise_time: float = 0.2
    """Rise time of the memory z while the extrapolated CoM is beyond the base of support [s]."""
    decay_time: float = 20.0
    """Decay time of z once released [s]: slow, as mode switches in humans persist."""
    trigger_width: float = 0.005
    """Distance of the extrapolated CoM beyond the edge that drives z at tanh(1) of its rate [m]."""
    ankle_share: float = 0.0
    """Weight of the ankle in J+_W at full take-over (0: the hip carries the whole head task)."""
    com_frequency_ratio: float = 3.36
    """Natural frequency of the centre-of-mass term over the body's pendulum frequency sqrt(g/h)."""
    com_damping_ratio: float = 0.65
    """Damping ratio of the centre-of-mass term."""
    envelope_rise: float = 0.05
    """Rise time of the envelope E of the shadow's CoP excursion [s]: it follows peaks."""
    envelope_decay: float = 5.0
    """Decay time of E [s]: longer than a period, so that E holds the peak between peaks."""
    gate_width: float = 0.001
    """Width of the smooth release gate [m of CoP beyond the edge]."""
    tolerance: float = 0.10
    """Excess of the envelope E beyond the edge, as a share of the base of support's half-length,
    that the clamped ankle strategy absorbs: beyond it z rises [1]."""
    latch_share: float = 0.02
    """Share above which (twice it: fully) a take-over that has begun completes while the ankle
    strategy does not fit [1]."""
    emergency: bool = True
    """Also raise z, while E is beyond the gate, when the extrapolated CoM projected over
    ``rise_time`` leaves the base of support; False: only E beyond ``tolerance`` (and the latch)
    raises z."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.ankle_share <= 1:
            raise ControllerError(f"Takeover.ankle_share = {self.ankle_share}: must lie in [0, 1]")
        for name in ("rise_time", "decay_time", "envelope_rise", "envelope_decay", "trigger_width",
                     "gate_width"):
            if getattr(self, name) <= 0:
                raise ControllerError(f"Takeover.{name} = {getattr(self, name)}: must be positive")
        if not 0 < self.latch_share <= 0.5:
            # The latch's ramp runs from latch_share to twice it, and z lies in [0, 1]: at 0 the
            # ramp divides by zero (the loop's states became NaN), above 0.5 it never completes.
            raise ControllerError(f"Takeover.latch_share = {self.latch_share}: must lie in (0, 0.5] "
                                  "(the take-over latches between it and twice it, and z is at most 1)")

    def hidden_states(self, loop: LoopSetting) -> tuple[HiddenState, ...]:
        """The memory z, the envelope E and the shadow loop's state.

        Parameters
        ----------
        loop : ClosedLoop
            The loop being built: its base of support's half-length bounds E.

        Returns
        -------
        tuple of HiddenState
            Six states: ``takeover`` (z) [1], ``cop_envelope`` (E) [m], ``shadow_ankle``,
            ``shadow_hip`` [rad], ``shadow_ankle_rate``, ``shadow_hip_rate`` [rad/s].
        """
        half = 0.5 * (loop.bos[1] - loop.bos[0])
        return (
            HiddenState("takeover", "1", 0.0, 1.0, 0.3, "share of the head task handed to the hip"),
            HiddenState("cop_envelope", "m", 0.0, half, 0.01,
                        "recent peak of the shadow's CoP beyond the base of support, capped at its half-length"),
            HiddenState("shadow_ankle", "rad", -math.pi / 3, math.pi / 3, 0.05,
                        "internal model of the ankle strategy: its ankle angle"),
            HiddenState("shadow_hip", "rad", -math.pi / 3, math.pi / 3, 0.05, "its hip angle"),
            HiddenState("shadow_ankle_rate", "rad/s", -10.0, 10.0, 0.1, "its ankle angular velocity"),
            HiddenState("shadow_hip_rate", "rad/s", -10.0, 10.0, 0.1, "its hip angular velocity"),
        )

    def initial_hidden(self, loop: LoopSetting, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The hidden states at rest: no take-over, the envelope empty, the shadow where the body is.

        Parameters
        ----------
        loop : ClosedLoop
            The loop the run uses.
        q : numpy.ndarray
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,).
        dq : numpy.ndarray
            Joint angular velocities [rad/s], shape (2,).

        Returns
        -------
        numpy.ndarray
            Shape (6,): (0, 0, q, dq), in the order of ``hidden_states``.
        """
        # At rest: no take-over, the envelope empty, the internal model where the body is.
        return np.concatenate([[0.0, 0.0], np.asarray(q, float), np.asarray(dq, float)])

    def pendulum_frequency(self, loop: LoopSetting) -> float:
        """omega_p = sqrt(g / h) of the swaying segments about the ankle [rad/s].

        Parameters
        ----------
        loop : ClosedLoop or LoopTerms
            The loop (or its terms) whose body and gravity are used (h: ``Body.upright_com_height``).

        Returns
        -------
        float
            omega_p [rad/s].
        """
        return math.sqrt(loop.dip.gravity / loop.dip.body.upright_com_height)

    def extrapolation_frequency(self, loop: LoopSetting) -> float:
        """omega_0 = sqrt(g / l) of the extrapolated CoM, l the CoM height above the ground [rad/s].

        Parameters
        ----------
        loop : ClosedLoop or LoopTerms
            The loop (or its terms) whose body and gravity are used (l: the swaying segments'
            upright centre of mass height above the ankle plus the ankle height).

        Returns
        -------
        float
            omega_0 [rad/s].
        """
        body = loop.dip.body
        return math.sqrt(loop.dip.gravity / (body.upright_com_height + body.foot.ankle_height))

    def com_gains(self, loop: LoopSetting) -> tuple[float, float]:
        """(k_c [N/m], d_c [N s/m]) of the centre-of-mass term.

        ``k_c = m (r omega_p)^2`` and ``d_c = 2 zeta m r omega_p``, m the swaying segments' mass,
        r = ``com_frequency_ratio``, zeta = ``com_damping_ratio``.

        Parameters
        ----------
        loop : ClosedLoop or LoopTerms
            The loop (or its terms) whose body and gravity are used.

        Returns
        -------
        tuple of (float, float)
            k_c [N/m] and d_c [N s/m].
        """
        mass = loop.dip.body.moving_mass
        omega = self.com_frequency_ratio * self.pendulum_frequency(loop)
        return mass * omega**2, 2 * self.com_damping_ratio * mass * omega

    def torque(self, terms: LoopTerms, z) -> tuple[ca.SX, ca.SX]:
        """(applied torque, torque before the clamp) at the take-over share ``z`` [N m].

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        z : casadi.SX or float
            The share of the head task handed to the hip, dimensionless, in [0, 1].

        Returns
        -------
        tau : casadi.SX
            Applied torque (tau_ankle, tau_hip) [N m], (2, 1): the ankle torque clamped between
            the thresholds of eqs. (2)-(3).
        tau_d : casadi.SX
            The same torque before the clamp [N m], (2, 1).
        """
        q, dq, jac = terms.q, terms.dq, terms.jacobian
        middle = terms.com_reference
        # The head task shifted to the hip, and the centre of mass held over the foot.
        nu = 1 - z * (1 - self.ankle_share)
        w_inv = ca.diag(ca.vertcat(nu, 1))
        pinv_w = ca.mtimes(w_inv, jac.T) / ca.mtimes([jac, w_inv, jac.T])
        null = ca.SX.eye(2) - ca.mtimes(pinv_w, jac)
        x_com, jac_com = terms.com(q)
        v_com = ca.mtimes(jac_com, dq)
        k_c, d_c = self.com_gains(terms)
        f_com = -k_c * (x_com - middle) - d_c * v_com
        com_term = z * ca.mtimes(null, jac_com.T / ca.mtimes(jac_com, jac_com.T)) * f_com
        tau_d = (terms.kp * pinv_w * terms.e + terms.kd * pinv_w * terms.de + terms.passive + com_term)
        lo, hi = terms.thresholds(terms.line(q, dq, tau_d[1]))
        return ca.vertcat(terms.clip(tau_d[0], lo, hi), tau_d[1]), tau_d

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:
        """The applied torque at the share z, and the rates of z, E and the shadow loop.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states, (6, 1), in the order of ``hidden_states``.

        Returns
        -------
        StrategyOutput
            ``tau`` as [`torque`][dipfit.controller.strategies.Takeover.torque] at z [N m]; ``rates``
            (dz [1/s], dE [m/s], dq_s [rad/s], ddq_s [rad/s^2]); ``signals`` ``takeover``,
            ``xcom``, ``cop_shadow``, ``fits``, ``drive``, ``envelope``.
        """
        z, envelope = hidden[0], hidden[1]
        q_s, dq_s = hidden[2:4], hidden[4:6]
        q, dq = terms.q, terms.dq
        heel, toe = terms.bos
        middle, half = 0.5 * (heel + toe), 0.5 * (toe - heel)
        tau, _ = self.torque(terms, z)
        x_com, jac_com = terms.com(q)
        v_com = ca.mtimes(jac_com, dq)

        # The CoP the ankle strategy (the unsaturated loop, run as an internal model) would need,
        # by eq. (1), against the same base of support that saturates the ankle torque.
        tau_s = terms.nominal(q_s, dq_s)
        line_s = terms.line(q_s, dq_s, tau_s[1])
        ddq_s = line_s.a0 + line_s.a1 * tau_s[0]
        cop_s = line_s.cop(tau_s[0])
        excess = terms.pos(terms.absval(cop_s - middle) - half)  # beyond the base of support [m]
        reach = half - terms.pos(half - excess)  # capped at the half-length
        rising = terms.step(reach - envelope)
        d_envelope = (reach - envelope) * (rising / self.envelope_rise + (1 - rising) / self.envelope_decay)
        # One signal decides: the envelope E of how far the ankle strategy's CoP would lie
        # beyond the base of support. Below one gate width it fits: z may decay, never rise.
        fits = 1 - terms.ramp(envelope, self.gate_width)
        saturated = terms.ramp(envelope - self.gate_width, self.gate_width)
        # Above it, z rises when the demand exceeds the edge by more than the clamped ankle
        # strategy absorbs (tolerance) ...
        planned = terms.ramp(envelope - self.tolerance * half, self.gate_width)
        # ... or when the extrapolated centre of mass is about to leave the base of support within
        # the hip's rise time, the CoP staying where it is.
        omega0 = self.extrapolation_frequency(terms)
        xcom = x_com + v_com / omega0
        cop = terms.line(q, dq, tau[1]).cop(tau[0])
        probe = xcom + self.rise_time * omega0 * (xcom - cop)
        urgent = saturated * ca.tanh((terms.pos(probe - toe) + terms.pos(heel - probe)) / self.trigger_width)
        drive = 1 - (1 - planned) * (1 - urgent) if self.emergency else planned
        # Once begun while the ankle strategy does not fit, the take-over completes: the two
        # coordination modes are the stable states, a share in between is not.
        latch = saturated * terms.ramp(z - self.latch_share, self.latch_share)
        drive = 1 - (1 - drive) * (1 - latch)
        dz = drive * (1 - z) / self.rise_time - (1 - drive) * fits * z / self.decay_time
        signals = {"takeover": z, "xcom": xcom, "cop_shadow": cop_s, "fits": fits, "drive": drive, "envelope": envelope}
        return StrategyOutput(tau=tau, rates=(dz, d_envelope, dq_s, ddq_s), signals=signals)


@dataclass(frozen=True)
class GivenShare(Strategy):
    """A strategy's torque law with the take-over share ``z`` given as an input, not a state.

    For the identification: the share is estimated from the data (dipfit.fitting), and the loop
    reads it from a fifth row of its input ``r``. A strategy without a memory ignores it.
    """

    base: Strategy = None  # type: ignore[assignment]

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.base.name

    @property
    def saturation(self) -> bool:  # type: ignore[override]
        return self.base.saturation

    def build(self, terms: LoopTerms, hidden: ca.SX) -> StrategyOutput:
        """The base strategy's torque, a Takeover's at the share read from ``terms.share``.

        Parameters
        ----------
        terms : LoopTerms
            The symbolic pieces of the loop at one instant.
        hidden : casadi.SX
            The hidden states, passed on to a base that is not a Takeover.

        Returns
        -------
        StrategyOutput
            For a Takeover base: ``tau`` at the given share [N m], no rates, the ``takeover``
            signal; otherwise the base's own output.
        """
        if isinstance(self.base, Takeover):
            tau, _ = self.base.torque(terms, terms.share)
            return StrategyOutput(tau=tau, signals={"takeover": terms.share})
        return self.base.build(terms, hidden)


#: The strategies by their names (``--strategy``).
STRATEGIES = {cls.name: cls for cls in (Takeover, PaperClamp, PaperHip)}


def strategy_by_name(name: str) -> Strategy:
    """The strategy called ``name`` with its default parameters.

    Parameters
    ----------
    name : str
        A key of ``STRATEGIES``: ``"takeover"``, ``"paper-clamp"`` or ``"paper-hip"``.

    Returns
    -------
    Strategy
        A new instance of that strategy's class.

    Raises
    ------
    ControllerError
        For an unknown name.
    """
    if name not in STRATEGIES:
        hint = ("; the loop without the saturation is saturation=False (dipfit simulate|fit --no-saturation)"
                if str(name).lower().replace("_", "-") in ("none", "no-saturation", "off", "nosaturation") else "")
        raise ControllerError(f"strategy = {name!r}: unknown; choose one of {', '.join(STRATEGIES)}{hint}")
    return STRATEGIES[name]()
