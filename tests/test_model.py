"""Physics of the symbolic DIP: invariants, limits and an independent Newton-Euler derivation."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import newton_euler as ne
from dipfit import DIP, GRAVITY

RNG = np.random.default_rng(20261214)


def random_states(n):
    q = RNG.uniform(-0.8, 0.8, size=(n, 2))
    dq = RNG.uniform(-2.0, 2.0, size=(n, 2))
    tau = RNG.uniform(-400.0, 400.0, size=(n, 2))
    return q, dq, tau


def test_newton_euler_agrees_with_lagrange_to_round_off(dip, body):
    for q, dq, tau in zip(*random_states(200), strict=True):
        ddq = dip.forward_dynamics(q, dq, tau)
        reference = ne.forward_dynamics(body, q, dq, tau, g=GRAVITY)
        # Accelerations are O(10-100) rad/s^2: 1e-9 absolute is round-off after a 2x2 solve.
        np.testing.assert_allclose(ddq, reference, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(dip.inverse_dynamics(q, dq, ddq),
                                   ne.inverse_dynamics(body, q, dq, ddq, g=GRAVITY), atol=1e-9)
        fx, fy = dip.ground_reaction(q, dq, tau)
        np.testing.assert_allclose([fx, fy], ne.ground_reaction(body, q, dq, ddq, g=GRAVITY), atol=1e-8)
        assert dip.center_of_pressure(q, dq, tau) == pytest.approx(
            ne.center_of_pressure(body, q, dq, ddq, g=GRAVITY), abs=1e-10)


def test_inverse_dynamics_undoes_forward_dynamics(dip):
    q, dq, tau = random_states(500)
    ddq = dip.forward_dynamics(q, dq, tau)  # batched (N, 2) evaluation
    np.testing.assert_allclose(dip.inverse_dynamics(q, dq, ddq), tau, atol=1e-9)
    # Batched and one-by-one evaluation give the same numbers.
    np.testing.assert_allclose(ddq[7], dip.forward_dynamics(q[7], dq[7], tau[7]), rtol=1e-14)


def test_energy_is_conserved_without_torque(dip):
    x0 = np.array([0.5, -0.9, 1.0, -1.5])  # 29 deg lean, trunk 52 deg back, moving

    def rhs(_t, x):
        return np.concatenate([x[2:], dip.forward_dynamics(x[:2], x[2:], np.zeros(2))])

    sol = solve_ivp(rhs, (0.0, 2.0), x0, method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True)
    assert sol.success
    energy = dip.energy(sol.y[:2].T, sol.y[2:].T)
    # The body falls: kinetic energy grows from ~100 J to several hundred; the sum stays.
    kinetic = energy - np.array([float(dip._potential_fn(q)) for q in sol.y[:2].T])
    assert kinetic.max() > 3 * kinetic[0]
    drift = np.max(np.abs(energy - energy[0])) / np.max(np.abs(energy))
    assert drift < 1e-8


def test_energy_matches_newton_euler_reference(dip, body):
    for q, dq, _ in zip(*random_states(20), strict=True):
        assert dip.energy(q, dq) == pytest.approx(ne.energy(body, q, dq, g=GRAVITY), rel=1e-12)


def test_power_balance_torque_work_equals_energy_change(dip):
    # dE/dt = tau . dq for any state and torque (the passive system is conservative).
    for q, dq, tau in zip(*random_states(50), strict=True):
        ddq = dip.forward_dynamics(q, dq, tau)
        eps = 1e-6
        e_plus = dip.energy(q + eps * dq, dq + eps * ddq)
        e_minus = dip.energy(q - eps * dq, dq - eps * ddq)
        assert (e_plus - e_minus) / (2 * eps) == pytest.approx(tau @ dq, rel=1e-6, abs=1e-5)


@pytest.mark.parametrize("theta_hip", [0.0, 0.4, -0.7])
def test_locked_hip_is_a_single_rigid_pendulum(dip, body, theta_hip):
    # One rigid body: inertia about the ankle I_O = I1 + m1 c1^2 + I2 + m2 |r2|^2, gravity
    # moment g (m1 x1 + m2 x2), so I_O ddtheta = tau_ankle + g (m1 x1 + m2 x2).
    m1, c1, i1, l1 = body.legs.mass, body.legs.com, body.legs.inertia, body.legs.length
    m2, c2, i2 = body.trunk.mass, body.trunk.com, body.trunk.inertia
    r2_squared = l1**2 + c2**2 + 2 * l1 * c2 * np.cos(theta_hip)
    inertia = i1 + m1 * c1**2 + i2 + m2 * r2_squared

    def pendulum(theta, tau_ankle):
        x1 = c1 * np.sin(theta)
        x2 = l1 * np.sin(theta) + c2 * np.sin(theta + theta_hip)
        return (tau_ankle + GRAVITY * (m1 * x1 + m2 * x2)) / inertia

    def locked(theta, omega, tau_ankle):
        # Lock: dq_hip = ddq_hip = 0. The first row of M ddq + b = tau gives ddq_ankle.
        q, dq = np.array([theta, theta_hip]), np.array([omega, 0.0])
        m = dip.mass_matrix(q)
        bias = dip.inverse_dynamics(q, dq, np.zeros(2))
        return (tau_ankle - bias[0]) / m[0, 0]

    for theta, omega, tau in RNG.uniform([-0.5, -1.5, -300], [0.5, 1.5, 300], size=(20, 3)):
        assert locked(theta, omega, tau) == pytest.approx(pendulum(theta, tau), rel=1e-11)

    # And over time: the trajectory with the hip held by its constraint torque.
    def rhs_locked(_t, x):
        return [x[1], locked(x[0], x[1], 10.0)]

    def rhs_pendulum(_t, x):
        return [x[1], pendulum(x[0], 10.0)]

    a = solve_ivp(rhs_locked, (0, 1.0), [0.05, 0.0], rtol=1e-11, atol=1e-12)
    b = solve_ivp(rhs_pendulum, (0, 1.0), [0.05, 0.0], rtol=1e-11, atol=1e-12)
    assert a.y[0, -1] == pytest.approx(b.y[0, -1], rel=1e-8)
    assert abs(a.y[0, -1]) > 0.1  # it really fell, so the comparison is not of two zeros


@pytest.mark.parametrize("q", [(0.05, 0.0), (0.08, -0.15), (-0.03, 0.2)])
def test_static_lean_puts_cop_at_com_projection(dip, q):
    q = np.asarray(q)
    tau = dip.inverse_dynamics(q, np.zeros(2), np.zeros(2))  # the torque that holds the pose
    np.testing.assert_allclose(dip.forward_dynamics(q, np.zeros(2), tau), 0.0, atol=1e-12)
    x_cop = dip.center_of_pressure(q, np.zeros(2), tau)
    assert x_cop == pytest.approx(dip.center_of_mass(q)[0], abs=1e-12)
    fx, fy = dip.ground_reaction(q, np.zeros(2), tau)
    assert fx == pytest.approx(0.0, abs=1e-9)
    assert fy == pytest.approx(dip.body.mass * GRAVITY, rel=1e-12)  # feet's weight included


def test_forward_lean_needs_backward_ankle_torque_and_cop_moves_back_with_tau(dip):
    q = np.array([0.05, 0.0])
    tau = dip.inverse_dynamics(q, np.zeros(2), np.zeros(2))
    assert tau[0] < 0  # plantar-flexor effort, pulling the body back
    assert dip.center_of_pressure(q, np.zeros(2), tau) > 0.04
    # Probe notes: x_cop decreases as tau_ankle increases (the hip torque held fixed).
    cops = [dip.center_of_pressure(q, np.zeros(2), tau + [d, 0.0]) for d in (-20.0, 0.0, 20.0)]
    assert cops[0] > cops[1] > cops[2]


def test_linearisation_matches_hand_derived_matrices(dip, body):
    m1, c1, i1, l1 = body.legs.mass, body.legs.com, body.legs.inertia, body.legs.length
    m2, c2, i2 = body.trunk.mass, body.trunk.com, body.trunk.inertia
    m_hand = np.array([
        [i1 + m1 * c1**2 + i2 + m2 * (l1 + c2) ** 2, i2 + m2 * c2 * (l1 + c2)],
        [i2 + m2 * c2 * (l1 + c2), i2 + m2 * c2**2],
    ])
    g_hand = -GRAVITY * np.array([[m1 * c1 + m2 * (l1 + c2), m2 * c2], [m2 * c2, m2 * c2]])
    lin = dip.linearization
    np.testing.assert_allclose(lin.M0, m_hand, rtol=1e-13)
    np.testing.assert_allclose(lin.G0, g_hand, rtol=1e-13)
    # The linear model predicts the nonlinear accelerations for small motions (error O(q^2)).
    q, dq, tau = np.array([1e-3, -2e-3]), np.array([1e-3, 1e-3]), np.array([0.5, -0.2])
    x_dot = lin.A @ np.concatenate([q, dq]) + lin.B @ tau
    np.testing.assert_allclose(x_dot[2:], dip.forward_dynamics(q, dq, tau), rtol=1e-4, atol=1e-7)
    # Upright is unstable: the linearisation has an eigenvalue with positive real part.
    assert np.max(np.linalg.eigvals(lin.A).real) > 1.0


def test_head_jacobian_is_the_derivative_of_head_position(dip):
    for q, _, _ in zip(*random_states(20), strict=True):
        eps = 1e-6
        numeric = [(dip.head_position(q + eps * e) - dip.head_position(q - eps * e)) / (2 * eps)
                   for e in np.eye(2)]
        np.testing.assert_allclose(dip.head_jacobian(q)[0], numeric, rtol=1e-7, atol=1e-9)
    upright = dip.head_jacobian(np.zeros(2))
    assert upright.shape == (1, 2)
    # N samples at once: (N, 1, 2), each the single sample's Jacobian
    qs = np.array([q for q, _, _ in zip(*random_states(7), strict=True)])
    many = dip.head_jacobian(qs)
    assert many.shape == (7, 1, 2)
    for q, jac in zip(qs, many, strict=True):
        np.testing.assert_allclose(jac, dip.head_jacobian(q), rtol=1e-14)
    np.testing.assert_allclose(upright, [[dip.body.legs.length + dip.body.trunk.length,
                                          dip.body.trunk.length]], rtol=1e-14)


def test_com_includes_the_feet(dip, body):
    com = dip.center_of_mass(np.zeros(2))
    upper = body.legs.mass * body.legs.com + body.trunk.mass * (body.legs.length + body.trunk.com)
    assert com[0] == pytest.approx(body.foot.mass * body.foot.com_x / body.mass)
    assert com[1] == pytest.approx((upper - body.foot.mass * body.foot.ankle_height / 2) / body.mass)


def test_wrong_input_shapes_are_refused(dip):
    with pytest.raises(ValueError, match="expected 2"):
        dip.forward_dynamics([0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="rows"):
        dip.forward_dynamics(np.zeros((3, 2)), np.zeros((4, 2)), np.zeros(2))
    with pytest.raises(TypeError, match=r"dipfit\.Body"):
        DIP({"mass": 75})


@pytest.mark.parametrize("gravity", [-9.81, 0.0, float("nan"), float("inf"), "down"])
def test_gravity_must_be_a_positive_magnitude(body, gravity):
    from dipfit.errors import BodyError

    with pytest.raises(BodyError, match="positive number"):
        DIP(body, gravity=gravity)
    assert DIP(body, gravity=1.62).gravity == 1.62  # the Moon: another planet is a valid question
