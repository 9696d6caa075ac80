"""The sagittal double inverted pendulum, built symbolically with CasADi.

Conventions (docs/model.md, "Frames and signs"): x forward, y up, origin at the ankle; the ground at
y = -ankle_height. ``q = (theta_ankle, theta_hip)``: the legs' angle from the vertical and the
trunk's angle relative to the legs, both positive forward. ``tau`` is conjugate to ``q``.

Equations of motion by Lagrange's equations, differentiated symbolically::

    p_legs  = c1 u1,           u1 = (sin qa, cos qa)
    p_trunk = l1 u1 + c2 u2,   u2 = (sin(qa + qh), cos(qa + qh))
    T = 1/2 sum_i (m_i |dp_i|^2 + I_i w_i^2),  w_legs = dqa, w_trunk = dqa + dqh
    V = g (m1 p_legs,y + m2 p_trunk,y)
    M(q) ddq + b(q, dq) = tau,   b = dM/dt dq - dT/dq + dV/dq

Ground reaction on the feet (Newton's second law for the moving segments, the feet being
static): ``f = sum_i m_i a_i + (m0 + m1 + m2) g e_y``.

Centre of pressure (eq. 1 of the paper under our conventions). The feet are static, so the
moments on them about the ankle vanish: the ground force ``(fx, fy)`` acting at
``(x_cop, -h)`` gives ``x_cop fy + h fx``; the feet's weight at ``com_x`` gives ``-m0 g com_x``;
the legs act on the feet with the reaction of ``tau_ankle``, a moment ``+tau_ankle`` in the
counter-clockwise sense (a positive ``tau_ankle`` turns the legs clockwise, forward). Hence::

    x_cop = (m0 g com_x - h fx - tau_ankle) / fy

which is the paper's eq. (1) with ``Gamma_1 = -tau_ankle``, ``d = h`` and ``k0 = com_x``. A
static forward lean needs ``tau_ankle < 0`` and puts the CoP in front of the ankle.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from dipfit.anthropometrics import Body
from dipfit.errors import BodyError

__all__ = ["DIP", "GRAVITY", "STATE_NAMES", "Linearization"]

#: Gravitational acceleration [m/s^2]: standard gravity 9.80665 rounded as in Winter (2009) and
#: most biomechanics texts.
GRAVITY = 9.81

#: Layout of the state vector x = (q, dq), named once.
STATE_NAMES = ("theta_ankle", "theta_hip", "omega_ankle", "omega_hip")


@dataclass(frozen=True)
class Linearization:
    """Small motions about upright: ``M0 ddq + G0 q = tau`` and ``dx = A x + B tau``.

    ``M0`` is the mass matrix at q = 0 [kg m^2]; ``G0`` the gravity stiffness ``d^2V/dq^2`` at
    q = 0 [N m/rad], negative definite for an inverted pendulum; ``A`` (4x4) and ``B`` (4x2)
    act on ``x = (q, dq)``.
    """

    M0: np.ndarray
    G0: np.ndarray
    A: np.ndarray
    B: np.ndarray


class DIP:
    """Double inverted pendulum of a [`Body`][dipfit.anthropometrics.Body].

    The numeric helpers take and return NumPy arrays: ``q``, ``dq``, ``ddq``, ``tau`` of shape
    ``(2,)``, or ``(N, 2)`` for N samples at once (evaluated by a CasADi map). The
    ``casadi.Function`` objects behind them are attributes ending in ``_fn`` and are meant to be
    composed by the controller and the NLP (call them on SX or MX symbols):

    ======================  =======================  ==========================
    function                inputs                   outputs
    ======================  =======================  ==========================
    ``mass_matrix_fn``      q                        M (2x2)
    ``bias_fn``             q, dq                    b (2), Coriolis + gravity
    ``forward_dynamics_fn`` q, dq, tau               ddq
    ``inverse_dynamics_fn`` q, dq, ddq               tau
    ``head_position_fn``    q                        x_head
    ``head_jacobian_fn``    q                        J (1x2)
    ``com_fn``              q                        (x, y) whole body, feet incl.
    ``com_jacobian_fn``     q                        Jc (2x2)
    ``ground_reaction_fn``  q, dq, ddq               (fx, fy)
    ``cop_fn``              q, dq, ddq, tau_ankle    x_cop
    ``energy_fn``           q, dq                    E
    ======================  =======================  ==========================

    A helper given an input with the wrong number of values, or inputs with different numbers
    of rows, raises ValueError naming the function and the input.

    Parameters
    ----------
    body : Body
        The subject's segments and feet.
    gravity : float
        Gravitational acceleration [m/s^2] (default ``GRAVITY``, 9.81).

    Raises
    ------
    TypeError
        When ``body`` is not a [`Body`][dipfit.anthropometrics.Body].
    BodyError
        When ``gravity`` is not a positive number (it acts downwards; its sign is not a
        convention to choose).

    Examples
    --------
    Upright, the head is straight above the ankle; leaning both joints 5 deg forward moves it
    and the centre of mass forward [m]:

    >>> import numpy as np
    >>> import dipfit as dp
    >>> dip = dp.DIP(dp.Body.paper_subject())
    >>> dip
    DIP(75.0 kg, 1.80 m body; g = 9.81 m/s^2)
    >>> float(dip.head_position([0.0, 0.0]))
    0.0
    >>> lean = np.radians([5.0, 0.0])
    >>> round(float(dip.head_position(lean)), 3), np.round(dip.center_of_mass(lean), 3).tolist()
    (0.151, [0.087, 0.976])
    """

    def __init__(self, body: Body, *, gravity: float = GRAVITY) -> None:
        if not isinstance(body, Body):
            raise TypeError(f"DIP needs a dipfit.Body, got {type(body).__name__}")
        try:
            gravity = float(gravity)
        except (TypeError, ValueError):
            gravity = float("nan")
        if not (np.isfinite(gravity) and gravity > 0):
            raise BodyError(f"gravity = {gravity} m/s^2: give its magnitude, a positive number (9.81 on Earth)")
        self.body = body
        self.gravity = gravity
        self._build()

    def __repr__(self) -> str:
        return f"DIP({self.body.mass:.1f} kg, {self.body.height:.2f} m body; g = {self.gravity:g} m/s^2)"

    # -- symbolic construction ------------------------------------------------------------
    def _build(self) -> None:
        b, g = self.body, self.gravity
        m1, l1, c1, i1 = b.legs.mass, b.legs.length, b.legs.com, b.legs.inertia
        m2, l2, c2, i2 = b.trunk.mass, b.trunk.length, b.trunk.com, b.trunk.inertia
        m0, h, k0 = b.foot.mass, b.foot.ankle_height, b.foot.com_x

        theta_ankle, theta_hip = ca.SX.sym("theta_ankle"), ca.SX.sym("theta_hip")
        omega_ankle, omega_hip = ca.SX.sym("omega_ankle"), ca.SX.sym("omega_hip")
        q = ca.vertcat(theta_ankle, theta_hip)
        dq = ca.vertcat(omega_ankle, omega_hip)
        ddq = ca.SX.sym("ddq", 2)
        tau = ca.SX.sym("tau", 2)
        tau_ankle = ca.SX.sym("tau_ankle")

        u1 = ca.vertcat(ca.sin(theta_ankle), ca.cos(theta_ankle))
        u2 = ca.vertcat(ca.sin(theta_ankle + theta_hip), ca.cos(theta_ankle + theta_hip))
        p_legs = c1 * u1
        p_trunk = l1 * u1 + c2 * u2
        p_head = l1 * u1 + l2 * u2

        def velocity(p):
            return ca.jtimes(p, q, dq)

        def acceleration(p):
            # d/dt (J dq) = J ddq + (dJ/dt) dq
            v = velocity(p)
            return ca.jtimes(p, q, ddq) + ca.jtimes(v, q, dq)

        kinetic = 0.5 * (
            m1 * ca.sumsqr(velocity(p_legs))
            + m2 * ca.sumsqr(velocity(p_trunk))
            + i1 * omega_ankle**2
            + i2 * (omega_ankle + omega_hip) ** 2
        )
        potential = g * (m1 * p_legs[1] + m2 * p_trunk[1])

        mass_matrix = ca.hessian(kinetic, dq)[0]
        momentum = ca.gradient(kinetic, dq)
        # Lagrange: d/dt(dT/ddq) - dT/dq + dV/dq = tau, with d/dt(dT/ddq) = M ddq + (dM/dt) dq.
        bias = ca.jtimes(momentum, q, dq) - ca.gradient(kinetic, q) + ca.gradient(potential, q)
        bias = ca.simplify(bias)
        forward = ca.solve(mass_matrix, tau - bias)
        inverse = ca.mtimes(mass_matrix, ddq) + bias

        total = m0 + m1 + m2
        force = m1 * acceleration(p_legs) + m2 * acceleration(p_trunk) + ca.vertcat(0, total * g)
        cop = (m0 * g * k0 - h * force[0] - tau_ankle) / force[1]
        # The feet's centre of mass is taken at ground level + half the ankle height; it only
        # enters y_com, which no equation of motion uses.
        com = (m1 * p_legs + m2 * p_trunk + m0 * ca.vertcat(k0, -h / 2)) / total
        head_x = p_head[0]

        self.mass_matrix_fn = ca.Function("mass_matrix", [q], [mass_matrix], ["q"], ["M"])
        self.bias_fn = ca.Function("bias", [q, dq], [bias], ["q", "dq"], ["b"])
        self.forward_dynamics_fn = ca.Function(
            "forward_dynamics", [q, dq, tau], [forward], ["q", "dq", "tau"], ["ddq"])
        self.inverse_dynamics_fn = ca.Function(
            "inverse_dynamics", [q, dq, ddq], [inverse], ["q", "dq", "ddq"], ["tau"])
        self.head_position_fn = ca.Function("head_position", [q], [head_x], ["q"], ["x_head"])
        self.head_jacobian_fn = ca.Function(
            "head_jacobian", [q], [ca.jacobian(head_x, q)], ["q"], ["J"])
        self.com_fn = ca.Function("com", [q], [com], ["q"], ["com"])
        self.com_jacobian_fn = ca.Function("com_jacobian", [q], [ca.jacobian(com, q)], ["q"], ["Jc"])
        self.ground_reaction_fn = ca.Function(
            "ground_reaction", [q, dq, ddq], [force], ["q", "dq", "ddq"], ["f"])
        self.cop_fn = ca.Function(
            "center_of_pressure", [q, dq, ddq, tau_ankle], [cop],
            ["q", "dq", "ddq", "tau_ankle"], ["x_cop"])
        self.energy_fn = ca.Function("energy", [q, dq], [kinetic + potential], ["q", "dq"], ["E"])
        self._potential_fn = ca.Function("potential", [q], [potential])

    # -- numeric helpers ------------------------------------------------------------------
    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        """Joint accelerations ddq [rad/s^2] under generalised forces tau [N m].

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).
        dq : array_like
            Joint angular velocities [rad/s], shape (2,) or (N, 2).
        tau : array_like
            Joint torques (tau_ankle, tau_hip) [N m], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            ddq [rad/s^2], shape (2,) or (N, 2).
        """
        return _call(self.forward_dynamics_fn, q, dq, tau)

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """Generalised forces tau [N m] that produce ddq [rad/s^2].

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).
        dq : array_like
            Joint angular velocities [rad/s], shape (2,) or (N, 2).
        ddq : array_like
            Joint angular accelerations [rad/s^2], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            tau (tau_ankle, tau_hip) [N m], shape (2,) or (N, 2).
        """
        return _call(self.inverse_dynamics_fn, q, dq, ddq)

    def mass_matrix(self, q) -> np.ndarray:
        """Mass matrix M(q) [kg m^2], shape (2, 2).

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,): one sample.

        Returns
        -------
        numpy.ndarray
            M [kg m^2], shape (2, 2).
        """
        return np.array(self.mass_matrix_fn(np.asarray(q, float)))

    def ground_reaction(self, q, dq, tau) -> tuple[np.ndarray, np.ndarray]:
        """Force of the ground on the feet (fx, fy) [N]; fy includes the feet's weight.

        The accelerations are those of [`forward_dynamics`][dipfit.model.DIP.forward_dynamics] under ``tau``.

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).
        dq : array_like
            Joint angular velocities [rad/s], shape (2,) or (N, 2).
        tau : array_like
            Joint torques (tau_ankle, tau_hip) [N m], shape (2,) or (N, 2).

        Returns
        -------
        fx : numpy.ndarray
            Horizontal force [N], forward positive; shape () for one sample, (N,) for N.
        fy : numpy.ndarray
            Vertical force [N], up positive; shape () or (N,).
        """
        ddq = self.forward_dynamics(q, dq, tau)
        force = _call(self.ground_reaction_fn, q, dq, ddq)
        return force[..., 0], force[..., 1]

    def center_of_pressure(self, q, dq, tau) -> np.ndarray:
        """Centre of pressure x_cop [m] from the ankle, eq. (1) under our conventions.

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).
        dq : array_like
            Joint angular velocities [rad/s], shape (2,) or (N, 2).
        tau : array_like
            Joint torques (tau_ankle, tau_hip) [N m], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            x_cop [m from the ankle, forward positive], shape () for one sample, (N,) for N.
        """
        tau = np.asarray(tau, float)
        ddq = self.forward_dynamics(q, dq, tau)
        return _call(self.cop_fn, q, dq, ddq, tau[..., 0])[..., 0]

    def head_position(self, q) -> np.ndarray:
        """Horizontal head position x_head [m].

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            x_head [m from the ankle, forward positive], shape () for one sample, (N,) for N.
        """
        return _call(self.head_position_fn, q)[..., 0]

    def head_jacobian(self, q) -> np.ndarray:
        """d x_head / d q [m/rad], shape (1, 2) (or (N, 1, 2)).

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            J [m/rad], shape (1, 2) for one sample, (N, 1, 2) for N.
        """
        return _call(self.head_jacobian_fn, q)[..., None, :]

    def center_of_mass(self, q) -> np.ndarray:
        """Whole-body centre of mass (x, y) [m], feet included.

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            (x, y) [m, from the ankle], shape (2,) or (N, 2).
        """
        return _call(self.com_fn, q)

    def energy(self, q, dq) -> np.ndarray:
        """Kinetic plus gravitational potential energy [J], zero potential at ankle height.

        Parameters
        ----------
        q : array_like
            Joint angles (theta_ankle, theta_hip) [rad], shape (2,) or (N, 2).
        dq : array_like
            Joint angular velocities [rad/s], shape (2,) or (N, 2).

        Returns
        -------
        numpy.ndarray
            E [J], shape () for one sample, (N,) for N.
        """
        return _call(self.energy_fn, q, dq)[..., 0]

    @cached_property
    def linearization(self) -> Linearization:
        """The linearisation about upright, q = dq = 0 (see [`Linearization`][dipfit.model.Linearization])."""
        q = ca.SX.sym("q", 2)
        stiffness = ca.Function("G", [q], [ca.hessian(self._potential_fn(q), q)[0]])
        m0 = self.mass_matrix(np.zeros(2))
        g0 = np.array(stiffness(np.zeros(2)))
        minv = np.linalg.inv(m0)
        a = np.block([[np.zeros((2, 2)), np.eye(2)], [-minv @ g0, np.zeros((2, 2))]])
        b = np.vstack([np.zeros((2, 2)), minv])
        return Linearization(M0=m0, G0=g0, A=a, B=b)


def _call(fun: ca.Function, *args) -> np.ndarray:
    """Evaluate ``fun`` on one sample or on N samples at once.

    Each argument is one sample (shape ``(n_in,)``, or a scalar for a scalar input) or N rows
    (shape ``(N, n_in)``, or ``(N,)`` for a scalar input); single samples are repeated to match.
    Returns shape ``(n_out,)`` for one sample, ``(N, n_out)`` for N.
    """
    arrays = [np.asarray(a, dtype=float) for a in args]
    widths = [fun.numel_in(i) for i in range(len(arrays))]
    rows = {a.shape[0] for a, w in zip(arrays, widths, strict=True)
            if a.ndim == 2 or (w == 1 and a.ndim == 1 and a.size > 1)}
    if not rows:
        for i, (a, w) in enumerate(zip(arrays, widths, strict=True)):
            if a.size != w:
                raise ValueError(f"{fun.name()}: {fun.name_in(i)} has {a.size} values, expected {w}")
        return np.array(fun(*arrays)).ravel()
    if len(rows) > 1:
        raise ValueError(f"{fun.name()}: inputs have different numbers of rows {sorted(rows)}")
    n = rows.pop()
    columns = []
    for i, (a, w) in enumerate(zip(arrays, widths, strict=True)):
        if a.size % w:
            raise ValueError(f"{fun.name()}: {fun.name_in(i)} has rows of {a.shape[-1]} values, expected {w}")
        a = a.reshape(-1, w)
        columns.append(np.broadcast_to(a, (n, w)).T if a.shape[0] == 1 else a.T)
    # The map lays the samples' (r x c) outputs side by side, (r, c n): one row of r c values a
    # sample, each in the single sample's order (row-major, as ravel above).
    r, c = fun.size1_out(0), fun.size2_out(0)
    return np.array(fun.map(n)(*columns)).reshape(r, n, c).transpose(1, 0, 2).reshape(n, r * c)
