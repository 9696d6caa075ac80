"""What a strategy sees of the loop it is built into: the symbolic terms of one instant.

- [`LoopTerms`][dipfit.controller.terms.LoopTerms]: the state, target, gains, head error, passive
  and nominal torques of the loop at one instant, the CoP as a function of the ankle torque
  ([`CopLine`][dipfit.controller.terms.CopLine]), the thresholds of eqs. (2)-(3), and the exact or
  smooth clamps; with the body (``dip``) and the base of support (``bos``, ``com_reference``);
- ``LoopSetting``: what a strategy's other methods (its hidden states, their bounds, its gains)
  read of the loop: the body and the base of support. A
  [`ClosedLoop`][dipfit.controller.loop.ClosedLoop] has these fields, and so do the terms.

The strategies depend on this module only, and [`ClosedLoop`][dipfit.controller.loop.ClosedLoop]
composes both: strategies never see the loop's class. ``CopLine`` and ``LoopTerms`` are also
reachable from ``dipfit.controller.loop``, where dipfit 0.2 defined them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import casadi as ca

if TYPE_CHECKING:
    from dipfit.controller.passive import Passive
    from dipfit.model import DIP

__all__ = ["CopLine", "LoopTerms"]


class LoopSetting(Protocol):
    """What a strategy reads of the loop it is built into."""

    dip: DIP
    """The body's double inverted pendulum."""
    bos: tuple[float, float]
    """(heel, toe) edges of the base of support [m from the ankle]."""


class LoopParts(LoopSetting, Protocol):
    """What [`LoopTerms`][dipfit.controller.terms.LoopTerms] are built from: the setting, the
    passive joints and the smoothing (the fields of a ClosedLoop)."""

    passive: Passive
    """The passive joint model."""
    sharpness: float | None
    """beta [1/(N m)] of the smooth variant; None for the exact scheme."""


def _smooth(beta: float | None, weight: float):
    """(clip, pos, absval, step): exact, or smooth with the sharpness ``beta`` [1/(N m)] (and
    ``beta * weight`` [1/m] for lengths, ``weight`` the body weight [N])."""
    if beta is None:
        return (lambda t, lo, hi: ca.fmin(ca.fmax(t, lo), hi), lambda y: ca.fmax(y, 0),
                ca.fabs, lambda y: y > 0)

    def softplus(y, b=beta):
        return ca.fmax(y, 0) + ca.log1p(ca.exp(-ca.fabs(b * y))) / b

    return (lambda t, lo, hi: lo + softplus(t - lo) - softplus(t - hi),
            lambda y: softplus(y, beta * weight),
            lambda y: ca.sqrt(y**2 + (1.0 / (beta * weight)) ** 2),
            lambda y: 0.5 * (1 + ca.tanh(0.5 * beta * weight * y)))


@dataclass(frozen=True)
class CopLine:
    """At a fixed state and hip torque: ``ddq = a0 + a1 t`` and ``x_cop = (n0 + n1 t) / (d0 + d1 t)``,
    ``t`` the ankle torque (CasADi expressions)."""

    a0: ca.SX
    a1: ca.SX
    n0: ca.SX
    n1: ca.SX
    d0: ca.SX
    d1: ca.SX

    def cop(self, tau_ankle) -> ca.SX:
        """x_cop [m] at this ankle torque.

        Parameters
        ----------
        tau_ankle : casadi.SX or float
            Ankle torque t [N m].

        Returns
        -------
        casadi.SX
            ``(n0 + n1 t) / (d0 + d1 t)``: the CoP [m from the ankle, forward positive].
        """
        return (self.n0 + self.n1 * tau_ankle) / (self.d0 + self.d1 * tau_ankle)

    def torque_at(self, x_cop) -> ca.SX:
        """The ankle torque that puts the CoP at ``x_cop`` [m].

        Parameters
        ----------
        x_cop : casadi.SX or float
            Centre of pressure X [m from the ankle].

        Returns
        -------
        casadi.SX
            ``(X d0 - n0) / (n1 - X d1)`` [N m].
        """
        return (x_cop * self.d0 - self.n0) / (self.n1 - x_cop * self.d1)


class LoopTerms:
    """The symbolic pieces a strategy builds its torque from (one instant of the loop).

    Attributes: ``q``, ``dq`` (the body's state), ``x_t``, ``dx_t``, ``ddx_t``, ``x_c`` (target
    position, velocity, acceleration, centre), ``kp``, ``kd``, ``stiffness``, ``damping``
    (2-vectors), ``jacobian`` (J, 1x2), ``e``, ``de``, ``passive`` (the loop's passive torque
    ``tau_p(q, dq)``) and ``tau0`` (the paper's nominal torque), and the smooth or exact
    ``clip``, ``pos``, ``absval`` and ``step``.

    Parameters
    ----------
    loop : ClosedLoop
        The loop being built: its ``dip``, ``passive``, ``bos`` and ``sharpness`` are read (and
        kept as attributes, the passive model as ``passive_model``); the terms hold no
        reference to the loop.
    q : casadi.SX
        Joint angles (theta_ankle, theta_hip) [rad], (2, 1).
    dq : casadi.SX
        Joint angular velocities [rad/s], (2, 1).
    r : casadi.SX
        The input: target position, velocity, acceleration and centre [m, m/s, m/s^2, m]
        (4 rows), and the take-over share [1] as a fifth row when ``memory="input"``.
    p : casadi.SX
        The loop's parameters (``ClosedLoop.parameter_names``): the eight gains in the order of
        ``GAIN_NAMES`` [N m/rad, N m s/rad], then the passive model's ``FITTED`` fields.
    """

    def __init__(self, loop: LoopParts, q, dq, r, p) -> None:
        #: The body's double inverted pendulum ([`DIP`][dipfit.model.DIP]).
        self.dip = dip = loop.dip
        #: The passive joint model ([`Passive`][dipfit.controller.passive.Passive]).
        self.passive_model = loop.passive
        #: (heel, toe) edges of the base of support [m from the ankle].
        self.bos = (heel, toe) = loop.bos
        #: The middle of the base of support [m from the ankle]: where the standing posture puts
        #: the centre of mass, and where the take-over holds it.
        self.com_reference = 0.5 * (heel + toe)
        #: beta [1/(N m)] of the smooth variant, or None for the exact scheme.
        self.sharpness = loop.sharpness
        self.q, self.dq = q, dq
        self.x_t, self.dx_t, self.ddx_t, self.x_c = r[0], r[1], r[2], r[3]
        self.kp, self.kd, self.stiffness, self.damping = p[0:2], p[2:4], p[4:6], p[6:8]
        self.jacobian = dip.head_jacobian_fn(q)
        self.e = self.x_t - dip.head_position_fn(q)
        self.de = self.dx_t - ca.mtimes(self.jacobian, dq)
        #: The passive model's fitted fields (the loop's parameters after the gains), or None.
        self.fitted = p[8:] if p.numel() > 8 else None
        self.passive = self.passive_model.torque(q, dq, self.stiffness, self.damping, self.fitted)
        #: The take-over share given as an input (row 5 of r), or None when it is a state.
        self.share = r[4] if r.numel() > 4 else None
        self.tau0 = self.nominal(q, dq)
        self.clip, self.pos, self.absval, self.step = _smooth(self.sharpness, dip.body.mass * dip.gravity)

    def ramp(self, y, width: float) -> ca.SX:
        """0 for y <= 0, 1 for y >= width, linear between (y and width in metres); smoothed by
        the loop's sharpness in the NLP variant.

        Parameters
        ----------
        y : casadi.SX
            The argument [m].
        width : float
            Width of the ramp [m], positive.

        Returns
        -------
        casadi.SX
            ``(pos(y) - pos(y - width)) / width``, in [0, 1].
        """
        return (self.pos(y) - self.pos(y - width)) / width

    def nominal(self, q, dq) -> ca.SX:
        """The paper's nominal torque tau0 at the state (q, dq) (the same target and gains).

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).

        Returns
        -------
        casadi.SX
            ``diag(kp) J+ e + diag(kd) J+ de + tau_p(q, dq)`` [N m], (2, 1); with the linear
            passive joints ``tau_p = -diag(stiffness) q - diag(damping) dq``.
        """
        dip = self.dip
        jac = dip.head_jacobian_fn(q)
        e = self.x_t - dip.head_position_fn(q)
        de = self.dx_t - ca.mtimes(jac, dq)
        pinv = jac.T / ca.mtimes(jac, jac.T)
        return self.passive_model.add_to(self.kp * pinv * e + self.kd * pinv * de, q, dq, self.stiffness, self.damping,
                                        self.fitted)

    def line(self, q, dq, tau_hip) -> CopLine:
        """The accelerations and the CoP as functions of the ankle torque at (q, dq, tau_hip).

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        tau_hip : casadi.SX
            Hip torque [N m].

        Returns
        -------
        CopLine
            ``a0`` [rad/s^2], ``a1`` [rad/s^2 per N m] and the CoP's coefficients.
        """
        dip = self.dip
        foot = dip.body.foot
        minv = ca.inv(dip.mass_matrix_fn(q))
        bias = dip.bias_fn(q, dq)
        ddq = ca.SX.sym("ddq", 2)
        force = dip.ground_reaction_fn(q, dq, ddq)
        per_ddq = ca.jacobian(force, ddq)
        free = ca.substitute(force, ddq, ca.DM.zeros(2))
        a0 = ca.mtimes(minv, ca.vertcat(0, tau_hip) - bias)
        a1 = minv[:, 0]
        f0 = free + ca.mtimes(per_ddq, a0)
        f1 = ca.mtimes(per_ddq, a1)
        weight_moment = foot.mass * dip.gravity * foot.com_x
        return CopLine(a0, a1, weight_moment - foot.ankle_height * f0[0], -foot.ankle_height * f1[0] - 1, f0[1], f1[1])

    def thresholds(self, line: CopLine) -> tuple[ca.SX, ca.SX]:
        """(lower, upper) ankle torque keeping x_cop in the base of support, eqs. (2)-(3): the
        toe edge gives the lower one.

        Parameters
        ----------
        line : CopLine
            The CoP as a function of the ankle torque (from [`line`][dipfit.controller.terms.LoopTerms.line]).

        Returns
        -------
        tuple of (casadi.SX, casadi.SX)
            The ankle torques [N m] that put the CoP at the toe edge and at the heel edge.
        """
        heel, toe = self.bos
        return line.torque_at(toe), line.torque_at(heel)

    def com(self, q) -> tuple[ca.SX, ca.SX]:
        """(x_com [m], d x_com / d q [m/rad], 1x2) of the whole body, feet included.

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).

        Returns
        -------
        x_com : casadi.SX
            Horizontal position of the whole-body centre of mass [m from the ankle].
        jacobian : casadi.SX
            Its derivative with respect to q [m/rad], (1, 2).
        """
        x = self.dip.com_fn(q)[0]
        return x, ca.jacobian(x, q)
