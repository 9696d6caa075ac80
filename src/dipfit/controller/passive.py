"""The passive joints: the paper's linear spring-damper and two nonlinear alternatives.

A passive model gives the passive torque ``tau_p(q, dq)`` [N m] that the nominal torque of
[`LoopTerms`][dipfit.controller.terms.LoopTerms] adds to the active PD terms::

    tau0 = diag(kp) J+ e + diag(kd) J+ de + tau_p(q, dq)

[`ClosedLoop`][dipfit.controller.loop.ClosedLoop] composes one (``passive=``), as it composes a
strategy:

- [`LinearPassive`][dipfit.controller.passive.LinearPassive] (``"linear"``, the default): the
  paper's spring-damper, ``tau_p = -diag(stiffness) q - diag(damping) dq``, exactly as before;
- [`RienerEdrich`][dipfit.controller.passive.RienerEdrich] (``"riener-edrich"``): the measured
  double-exponential moment-angle relations of the relaxed hip and ankle (Riener and Edrich
  1999), the knee locked, plus the Gains' linear damping;
- [`CubicPassive`][dipfit.controller.passive.CubicPassive] (``"cubic"``): stiffness
  ``k0 + k2 theta^2`` and damping ``b0 + b1 |dtheta|`` per joint, ``k0`` and ``b0`` the Gains'.

A model's ``FITTED`` fields are parameters of the loop beside the eight gains (its
``parameter_names``): the identification (``dipfit.fitting``) estimates them, shared by all steps
of a whole-trial fit; its other fields are fixed numbers of the loop (docs/controller.md,
"Nonlinear passive joints"; docs/fit.md, "Nonlinear passive joints").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

import casadi as ca
import numpy as np

from dipfit._names import PASSIVE_MODELS
from dipfit.errors import ControllerError

__all__ = [
    "PASSIVE_MODELS",
    "CubicPassive",
    "LinearPassive",
    "Passive",
    "PassiveParameter",
    "RienerEdrich",
    "passive_by_name",
    "riener_edrich_moments",
]


@dataclass(frozen=True)
class PassiveParameter:
    """Unit, bounds and meaning of one parameter of a passive model."""

    name: str
    """The field's name."""
    unit: str
    """SI unit ("1" for a dimensionless number)."""
    lower: float
    """Smallest value allowed."""
    upper: float
    """Largest value allowed."""
    description: str
    """What it is, in words."""


class Passive:
    """Base class: a passive model has a ``name`` and gives the passive torque."""

    name: ClassVar[str] = ""
    """The name (``--passive``)."""
    linear: ClassVar[bool] = False
    """True for the paper's linear spring-damper (the model the identification fits)."""
    PARAMETERS: ClassVar[tuple[PassiveParameter, ...]] = ()
    """The model's own parameters (its fields), with units and bounds."""
    FITTED: ClassVar[tuple[str, ...]] = ()
    """The fields that are parameters of the loop (after the eight gains): the identification
    estimates them within their ``PARAMETERS`` bounds."""

    def fitted_values(self) -> np.ndarray:
        """The values of the ``FITTED`` fields, in their order [their units].

        Returns
        -------
        numpy.ndarray
            Shape (len(FITTED),).
        """
        return np.array([float(getattr(self, name)) for name in self.FITTED])

    def fitted_parameters(self) -> tuple[PassiveParameter, ...]:
        """The ``PARAMETERS`` entries of the ``FITTED`` fields, in their order.

        Returns
        -------
        tuple of PassiveParameter
            Names, units and bounds of the loop's extra parameters.
        """
        by_name = {p.name: p for p in self.PARAMETERS}
        return tuple(by_name[name] for name in self.FITTED)

    def torque(self, q, dq, stiffness, damping, fitted=None) -> ca.SX:  # pragma: no cover
        """The passive torque at the state (q, dq).

        Parameters
        ----------
        q : casadi.SX
            Joint angles (theta_ankle, theta_hip) [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            The Gains' stiffness (ankle, hip) [N m/rad], (2, 1).
        damping : casadi.SX
            The Gains' damping (ankle, hip) [N m s/rad], (2, 1).
        fitted : casadi.SX, optional
            The values of the ``FITTED`` fields (the loop's parameters after the gains); default
            the model's own.

        Returns
        -------
        casadi.SX
            (tau_ankle, tau_hip) [N m], (2, 1), conjugate to q.

        Raises
        ------
        NotImplementedError
            Always, in the base class.
        """
        raise NotImplementedError

    def add_to(self, active, q, dq, stiffness, damping, fitted=None) -> ca.SX:
        """``active + torque(q, dq, stiffness, damping, fitted)``: the nominal torque of the loop.

        Parameters
        ----------
        active : casadi.SX
            The active PD torque ``diag(kp) J+ e + diag(kd) J+ de`` [N m], (2, 1).
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            The Gains' stiffness [N m/rad], (2, 1).
        damping : casadi.SX
            The Gains' damping [N m s/rad], (2, 1).
        fitted : casadi.SX, optional
            The values of the ``FITTED`` fields; default the model's own.

        Returns
        -------
        casadi.SX
            The nominal torque tau0 [N m], (2, 1).
        """
        return active + self.torque(q, dq, stiffness, damping, fitted)

    def describe(self) -> dict:
        """The model's name and parameters, for summary.json.

        Returns
        -------
        dict
            ``{"name": ..., <parameter>: value, ...}`` in SI units.
        """
        return {"name": self.name, **{f.name: getattr(self, f.name) for f in fields(self)}}

    def __post_init__(self) -> None:
        for p in self.PARAMETERS:
            value = getattr(self, p.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or not p.lower <= value <= p.upper:
                raise ControllerError(f"{type(self).__name__}.{p.name} = {value!r} {p.unit}: must lie in "
                                      f"[{p.lower:g}, {p.upper:g}] {p.unit} ({p.description})")


@dataclass(frozen=True)
class LinearPassive(Passive):
    """The paper's passive spring-damper: ``tau_p = -diag(stiffness) q - diag(damping) dq``."""

    name: ClassVar[str] = "linear"
    linear: ClassVar[bool] = True

    def torque(self, q, dq, stiffness, damping, fitted=None) -> ca.SX:
        """``-stiffness * q - damping * dq`` (element-wise).

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            Stiffness (ankle, hip) [N m/rad], (2, 1).
        damping : casadi.SX
            Damping (ankle, hip) [N m s/rad], (2, 1).
        fitted : None
            Unused (the model has no fitted fields).

        Returns
        -------
        casadi.SX
            The passive torque [N m], (2, 1).
        """
        return -stiffness * q - damping * dq

    def add_to(self, active, q, dq, stiffness, damping, fitted=None) -> ca.SX:
        """``active - stiffness * q - damping * dq``, in the order of dipfit 0.1's expression, so
        that the linear loop is bit for bit the one before passive models existed.

        Parameters
        ----------
        active : casadi.SX
            The active PD torque [N m], (2, 1).
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            Stiffness [N m/rad], (2, 1).
        damping : casadi.SX
            Damping [N m s/rad], (2, 1).
        fitted : None
            Unused.

        Returns
        -------
        casadi.SX
            The nominal torque tau0 [N m], (2, 1).
        """
        return active - stiffness * q - damping * dq


def riener_edrich_moments(hip_deg, knee_deg, ankle_deg) -> tuple:
    """The passive hip and ankle moments of one relaxed leg, as published (Riener and Edrich 1999).

    Riener R, Edrich T (1999) Identification of passive elastic joint moments in the lower
    extremities. J Biomech 32:539-544, doi:10.1016/S0021-9290(99)00009-3, their double-exponential
    model, in their units and conventions: angles in **degrees**, hip flexion, knee flexion and
    ankle **plantar**flexion positive, 0 at the neutral standing posture (trunk and thigh aligned,
    knee straight, foot at right angles to the shank); each moment [N m] positive towards its
    joint's positive angle (hip: flexing; ankle: plantarflexing)::

        M_hip   = exp(1.4655 - 0.0034 k - 0.0750 h) - exp(1.3403 - 0.0226 k + 0.0305 h) + 8.072
        M_ankle = exp(2.1016 - 0.0843 a - 0.0176 k) - exp(-7.9763 + 0.1949 a + 0.0008 k) - 1.792

    Coefficients as reproduced, identically, in several public implementations found through
    dipfit's code search: a MATLAB ``RienerEdrich_PassiveMoments.m`` (angles in degrees), the
    ``rienerEdrich1999PassiveHipMoment.m`` / ``rienerEdrich1999PassiveAnkleMoment.m`` pair written
    for the sprinting simulations of Miller et al. 2012 (which flip the ankle to dorsiflexion
    positive), a passive-elastic ``stiffnessTorque_1`` in a humanoid balance simulation (MATLAB
    and its Python port), and a Python ``riener_edrich(hip, knee, ankle)`` that cites the same
    coefficients in Gasparutto, Jacquelin and Dumas 2018; docs/controller.md lists them.
    Measured over roughly hip -30 to 110 deg, ankle -40 to 50 deg: far beyond the DIP's sway.

    Parameters
    ----------
    hip_deg : float or casadi.SX
        Hip flexion h [deg].
    knee_deg : float or casadi.SX
        Knee flexion k [deg] (0: straight).
    ankle_deg : float or casadi.SX
        Ankle plantarflexion a [deg].

    Returns
    -------
    m_hip : float or casadi.SX
        Passive hip moment of one leg [N m], positive flexing.
    m_ankle : float or casadi.SX
        Passive ankle moment of one leg [N m], positive plantarflexing.
    """
    h, k, a = hip_deg, knee_deg, ankle_deg
    m_hip = ca.exp(1.4655 - 0.0034 * k - 0.0750 * h) - ca.exp(1.3403 - 0.0226 * k + 0.0305 * h) + 8.072
    m_ankle = ca.exp(2.1016 - 0.0843 * a - 0.0176 * k) - ca.exp(-7.9763 + 0.1949 * a + 0.0008 * k) - 1.792
    return m_hip, m_ankle


@dataclass(frozen=True)
class RienerEdrich(Passive):
    """The relaxed hip and ankle of Riener and Edrich (1999), both legs, the knee locked, plus
    the Gains' linear damping (and, by default, a linear reflex spring).

    Conversion to dipfit's q (docs/model.md, "Frames and signs"; docs/controller.md, "Nonlinear
    passive joints"): the DIP's feet are flat, so a forward lean of the legs, theta_ankle > 0, is
    ankle **dorsi**flexion: the published plantarflexion angle is ``a = -degrees(theta_ankle)``;
    theta_hip > 0 flexes the trunk on the legs, hip flexion: ``h = degrees(theta_hip)``; the knee
    is at ``k = degrees(knee)`` (0: straight, as the DIP assumes). A plantarflexing moment on the
    shank, with the foot on the ground, turns the legs backwards, so it is a negative tau_ankle;
    a flexing hip moment is a positive tau_hip. The published moments are one leg's; the DIP's
    joints carry ``legs`` of them::

        tau_RE = (-legs M_ankle(a, k), +legs M_hip(h, k))
        tau_p  = tau_RE - reflex (stiffness - k_RE) q - damping dq

    ``k_RE = -d tau_RE / d q`` at q = 0 (``upright_stiffness``: about 80 N m/rad at the ankle,
    51 N m/rad at the hip, for two straight legs). The relaxed tissues alone are far below the
    m g h = 722 N m/rad of gravity at the ankle of the paper's subject: with ``reflex=0`` the
    head task's null-space mode (ankle forward, hip back, the head still) has no still posture
    with the default gains, and the loop refuses them. The Gains' stiffness stands for passive
    and reflex stiffness together (docs/controller.md, "Default gains"), so by default
    (``reflex=1``) the part of it the tissues do not supply, ``stiffness - k_RE``, acts as a
    linear reflex spring: the loop then has the linear model's stiffness upright, and the
    tissues' curvature and rest angles on top. The moments are not zero upright (-12.8 N m at
    the ankle, +17.2 N m at the hip for two legs: relaxed joints rest in plantarflexion and in
    hip flexion); the loop's still posture and standing target absorb them.

    Raises
    ------
    ControllerError
        For ``legs``, ``knee`` or ``reflex`` outside their bounds (``PARAMETERS``).
    """

    name: ClassVar[str] = "riener-edrich"
    PARAMETERS: ClassVar[tuple[PassiveParameter, ...]] = (
        PassiveParameter("legs", "1", 1.0, 2.0, "number of legs whose moments the DIP's joints carry"),
        PassiveParameter("knee", "rad", 0.0, math.radians(60.0), "knee flexion of the locked knee (0: straight)"),
        PassiveParameter("reflex", "1", 0.0, 1.0, "share of the Gains' stiffness beyond the tissues' kept as "
                                                  "a linear reflex spring"),
    )

    legs: float = 2.0
    """How many legs' moments the DIP's joints carry [1]: 2, the DIP's legs are both legs."""
    knee: float = 0.0
    """Flexion of the locked knee [rad]: 0, straight, as the DIP assumes."""
    reflex: float = 1.0
    """Share of ``stiffness - k_RE`` added as a linear spring [1]: 1 keeps the Gains' stiffness
    upright; 0 gives the relaxed tissues alone."""

    def tissue_torque(self, q) -> ca.SX:
        """The published moments at the converted angles, both legs: ``tau_RE(q)``.

        Parameters
        ----------
        q : casadi.SX or array_like
            Joint angles (theta_ankle, theta_hip) [rad], (2, 1).

        Returns
        -------
        casadi.SX
            ``(-legs M_ankle(a, k), legs M_hip(h, k))`` [N m], (2, 1).
        """
        deg = 180.0 / math.pi
        m_hip, m_ankle = riener_edrich_moments(q[1] * deg, self.knee * deg, -q[0] * deg)
        return ca.vertcat(-self.legs * m_ankle, self.legs * m_hip)

    def upright_stiffness(self) -> np.ndarray:
        """``k_RE = -d tau_RE / d q`` at q = 0, per joint [N m/rad].

        Returns
        -------
        numpy.ndarray
            (ankle, hip) [N m/rad], shape (2,): the tissues' local stiffness upright.
        """
        q = ca.SX.sym("q", 2)
        jac = ca.Function("k_re", [q], [ca.diag(ca.jacobian(self.tissue_torque(q), q))])
        return -np.array(jac(np.zeros(2))).ravel()

    def torque(self, q, dq, stiffness, damping, fitted=None) -> ca.SX:
        """``tau_RE(q) - reflex (stiffness - k_RE) q - damping dq``.

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            The Gains' stiffness [N m/rad], (2, 1): tissues and reflexes together upright.
        damping : casadi.SX
            Damping (ankle, hip) [N m s/rad], (2, 1).
        fitted : None
            Unused: the published curves are fixed; the fit estimates the Gains' stiffness and
            damping.

        Returns
        -------
        casadi.SX
            The passive torque [N m], (2, 1).
        """
        k_re = ca.DM(self.upright_stiffness())
        return self.tissue_torque(q) - self.reflex * (stiffness - k_re) * q - damping * dq


#: The sway amplitude of the paper's protocol the cubic model's defaults refer to [rad].
SWAY_AMPLITUDE = math.radians(5.0)


@dataclass(frozen=True)
class CubicPassive(Passive):
    """Stiffness growing with the angle and damping growing with the speed, per joint::

        tau_p = -(k0 + k2 q^2) q - (b0 + b1 |dq|) dq      (element-wise)

    with ``k0``, ``b0`` the Gains' stiffness and damping and ``|x|`` the smooth
    ``sqrt(x^2 + eps^2)`` (``eps`` = ``velocity_epsilon``), so that CasADi's derivatives exist
    everywhere. ``k2`` [N m/rad^3] and ``b1`` [N m s^2/rad^2] follow from two fractions that
    hold for any body: the secant stiffness ``tau/q`` grows by ``stiffening`` at
    ``reference_angle``, and the damping by ``damping_growth`` at ``reference_rate``::

        k2 = stiffening k0 / reference_angle^2,   b1 = damping_growth b0 / reference_rate

    The defaults (docs/controller.md, "Nonlinear passive joints"): half again the stiffness at
    5 deg, the sway of the paper's protocol, and half again the damping at the peak speed of a
    5 deg sway at 0.5 Hz (the transition), 2 pi 0.5 Hz 5 deg = 0.274 rad/s. The derivative of
    the torque with respect to q at q = 0 is ``-k0``: linearised, the model is the paper's.

    Raises
    ------
    ControllerError
        For a parameter outside its bounds (``PARAMETERS``).
    """

    name: ClassVar[str] = "cubic"
    FITTED: ClassVar[tuple[str, ...]] = ("stiffening", "damping_growth")
    PARAMETERS: ClassVar[tuple[PassiveParameter, ...]] = (
        PassiveParameter("stiffening", "1", 0.0, 10.0, "growth of the secant stiffness at reference_angle"),
        PassiveParameter("reference_angle", "rad", 1e-3, 0.5,
                         "angle at which the stiffness has grown by stiffening"),
        PassiveParameter("damping_growth", "1", 0.0, 10.0, "growth of the damping at reference_rate"),
        PassiveParameter("reference_rate", "rad/s", 1e-3, 10.0,
                         "speed at which the damping has grown by damping_growth"),
        PassiveParameter("velocity_epsilon", "rad/s", 1e-9, 0.1, "smoothing of |dq|: sqrt(dq^2 + eps^2)"),
    )

    stiffening: float = 0.5
    """Growth of the secant stiffness at ``reference_angle`` [1]: 0.5, half again."""
    reference_angle: float = SWAY_AMPLITUDE
    """The angle of that growth [rad]: 5 deg, the sway of the paper's protocol."""
    damping_growth: float = 0.5
    """Growth of the damping at ``reference_rate`` [1]: 0.5, half again."""
    reference_rate: float = 2 * math.pi * 0.5 * SWAY_AMPLITUDE
    """The speed of that growth [rad/s]: peak speed of a 5 deg sway at 0.5 Hz, 0.274 rad/s."""
    velocity_epsilon: float = 1e-3
    """Smoothing of |dq| [rad/s]: it adds at most b1 eps to the damping at rest."""

    def coefficients(self, stiffness, damping, fitted=None) -> tuple:
        """``(k2, b1)`` per joint from the Gains' stiffness and damping.

        Parameters
        ----------
        stiffness : casadi.SX or array_like
            k0 (ankle, hip) [N m/rad].
        damping : casadi.SX or array_like
            b0 (ankle, hip) [N m s/rad].
        fitted : casadi.SX or array_like, optional
            (stiffening, damping_growth) [1]; default the model's own.

        Returns
        -------
        k2 : same type as stiffness
            [N m/rad^3].
        b1 : same type as damping
            [N m s^2/rad^2].
        """
        stiffening, growth = (self.stiffening, self.damping_growth) if fitted is None else (fitted[0], fitted[1])
        k2 = (stiffening / self.reference_angle**2) * stiffness
        return k2, (growth / self.reference_rate) * damping

    def torque(self, q, dq, stiffness, damping, fitted=None) -> ca.SX:
        """``-(k0 + k2 q^2) q - (b0 + b1 sqrt(dq^2 + eps^2)) dq``, element-wise.

        Parameters
        ----------
        q : casadi.SX
            Joint angles [rad], (2, 1).
        dq : casadi.SX
            Joint angular velocities [rad/s], (2, 1).
        stiffness : casadi.SX
            k0 (ankle, hip) [N m/rad], (2, 1).
        damping : casadi.SX
            b0 (ankle, hip) [N m s/rad], (2, 1).
        fitted : casadi.SX, optional
            (stiffening, damping_growth) [1], the loop's parameters 9 and 10; default the
            model's own.

        Returns
        -------
        casadi.SX
            The passive torque [N m], (2, 1).
        """
        k2, b1 = self.coefficients(stiffness, damping, fitted)
        speed = ca.sqrt(dq**2 + self.velocity_epsilon**2)
        return -(stiffness + k2 * q**2) * q - (damping + b1 * speed) * dq


#: The passive models by name.
PASSIVES = {cls.name: cls for cls in (LinearPassive, RienerEdrich, CubicPassive)}


def passive_by_name(name: str) -> Passive:
    """The passive model called ``name`` with its default parameters.

    Parameters
    ----------
    name : str
        ``"linear"``, ``"riener-edrich"`` or ``"cubic"`` (``PASSIVE_MODELS``).

    Returns
    -------
    Passive
        A new instance of that model's class.

    Raises
    ------
    ControllerError
        For an unknown name (the message lists the choices).
    """
    if name not in PASSIVES:
        raise ControllerError(f"passive = {name!r}: unknown; choose one of {', '.join(PASSIVE_MODELS)}")
    return PASSIVES[name]()
