"""The stochastic integrator, the noise and the ensembles (dipfit.noise, dipfit.ensemble).

Convergence: an Ornstein-Uhlenbeck process dx = -k x dt + w dt, w the torque noise of dipfit
(white of intensity c, or itself Ornstein-Uhlenbeck of correlation time tau_c), integrated by the
same compiled stochastic step the ensembles use, at the simulation's step (h = 1/300 s: three
RK4 steps per 100 Hz sample). Its analytic stationary law:

- white: Var x = c^2 / (2 k), autocorrelation exp(-k t);
- coloured (w of correlation exp(-|t| / tau_c) and variance c^2 / (2 tau_c)): the spectrum of x is
  2 sigma^2 tau_c / ((1 + w^2 tau_c^2)(k^2 + w^2)), so
  C(t) = sigma^2 tau_c (exp(-k t) - k tau_c exp(-t / tau_c)) / (k (1 - k^2 tau_c^2)) and
  Var x = c^2 / (2 k (1 + k tau_c)).

The scheme itself, for the white case: RK4 of dx = -k x + w with w held over the step is
x' = R x + (1 - R) w / k, R = R4(-k h) the RK4 polynomial; with w = c dW / h the stationary
variance is c^2 (1 - R) / (k^2 h (1 + R)) = c^2 / (2 k) (1 - (k h)^2 / 12 + O(h^3)).

Each estimate is the mean over independent trials, its standard error their SD / sqrt(trials),
asserted below a quarter of the 2 % tolerance so that the tolerance is resolved.
"""

import math

import casadi as ca
import numpy as np
import pytest

import dipfit as dp
from dipfit._compile import rollout
from dipfit.errors import NoiseError, UsageError
from dipfit.noise import MotorNoise, noise_path, ou_step_means, stochastic_step

H_SAMPLE, SUBSTEPS = 0.01, 3
H = H_SAMPLE / SUBSTEPS  # the simulation's RK4 step [s]


def ou_runner():
    """The compiled stochastic step of dx = -k x + w (p = k), as the ensembles build theirs."""
    x, r, p, w = ca.SX.sym("x"), ca.SX.sym("r"), ca.SX.sym("p"), ca.SX.sym("w")
    ode = ca.Function("ou_test", [x, r, p, w], [-p * x + w])
    return rollout(stochastic_step(ode, H, SUBSTEPS, outputs=ca.Function("y", [x, r, p, w], [x])))


def ou_trials(k, c, tau_c, *, trials, duration, seed):
    """(trials, samples) of x after a burn-in of 10 relaxation times, started at 0."""
    run = ou_runner()
    burn = int(math.ceil(10 * max(1 / k, tau_c) / H_SAMPLE))
    m = burn + int(duration / H_SAMPLE)
    out = np.empty((trials, m - burn))
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(trials)):
        w = ou_step_means(np.random.default_rng(child), m * SUBSTEPS, H, [c], tau_c)
        columns = np.hstack([np.zeros((m, 2 * SUBSTEPS + 1)), w.reshape(m, SUBSTEPS)])
        states, _ = run(np.zeros(1), columns, np.array([k]))
        out[i] = states[burn:, 0]
    return out


def autocorrelation(x, lag):
    """Per trial: the lag-``lag`` autocovariance over the variance (the mean known to be 0)."""
    return np.mean(x[:, lag:] * x[:, :-lag], axis=1) / np.mean(x**2, axis=1)


def analytic(k, c, tau_c, t):
    """(variance, autocorrelation at t) of the driven Ornstein-Uhlenbeck process."""
    if tau_c == 0:
        return c**2 / (2 * k), math.exp(-k * t)
    a = k * tau_c
    return c**2 / (2 * k * (1 + a)), (math.exp(-k * t) - a * math.exp(-t / tau_c)) / (1 - a)


@pytest.mark.parametrize(("k", "tau_c"), [(10.0, 0.0), (100.0, 0.0), (10.0, 0.05), (10.0, 0.2)])
def test_ornstein_uhlenbeck_stationary_law_at_the_simulation_step(k, tau_c):
    """Variance and autocorrelation at two lags within 2 % of the analytic values; k = 100 1/s
    (k h = 0.33, as stiff as the loop's fast modes) carries the scheme's largest bias, 0.9 %."""
    c = 0.7
    x = ou_trials(k, c, tau_c, trials=64, duration=500.0, seed=int(k * 10 + tau_c * 100))
    lags = [round(0.5 / (k * H_SAMPLE)) or 1, round(1 / (k * H_SAMPLE)) or 2]
    variance, _ = analytic(k, c, tau_c, 0.0)
    per_trial = np.mean(x**2, axis=1) / variance
    estimates = [("variance", per_trial)] + [
        (f"autocorrelation at {lag * H_SAMPLE:.3g} s",
         autocorrelation(x, lag) / analytic(k, c, tau_c, lag * H_SAMPLE)[1]) for lag in lags]
    for name, values in estimates:
        mean, se = values.mean(), values.std(ddof=1) / math.sqrt(values.size)
        assert se < 0.02 / 4, f"{name}: standard error {se:.4f} does not resolve the 2 % tolerance"
        assert abs(mean - 1) < 0.02, f"{name}: {mean:.4f} of the analytic value (SE {se:.4f})"


def test_the_scheme_has_the_derived_stationary_variance():
    """White noise, k h = 0.33: the measured variance is the scheme's own, c^2 (1 - R) /
    (k^2 h (1 + R)), within 4 standard errors, and that is (1 - (k h)^2 / 12) of the exact one
    to O(h^3): the integrator is the one the module describes."""
    k, c = 100.0, 0.7
    x = ou_trials(k, c, 0.0, trials=40, duration=100.0, seed=7)
    z = -k * H
    big_r = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    scheme = c**2 * (1 - big_r) / (k**2 * H * (1 + big_r))
    exact = c**2 / (2 * k)
    assert abs(scheme / exact - (1 - (k * H) ** 2 / 12)) < 0.3 * (k * H) ** 3
    values = np.mean(x**2, axis=1) / scheme
    mean, se = values.mean(), values.std(ddof=1) / math.sqrt(values.size)
    assert abs(mean - 1) < 4 * se, f"{mean:.4f} of the scheme's variance (SE {se:.4f})"


def test_step_means_of_coloured_noise_have_the_exact_first_two_moments():
    """The held value is the process's mean over the step: its variance is
    (c^2 / (2 tau_c)) 2 (x - 1 + e^-x) / x^2, x = h / tau_c (the variance of an OU window mean),
    for tau_c far below, at and above the step; white noise gives c^2 / h."""
    rng = np.random.default_rng(3)
    c = 2.0
    for tau_c in (1e-5, H, 0.2):
        w = ou_step_means(rng, 200_000, H, [c], tau_c)[:, 0]
        x = H / tau_c
        expected = c**2 / (2 * tau_c) * 2 * (x - 1 + math.exp(-x)) / x**2
        se = expected * math.sqrt(2 * max(1.0, 2 * tau_c / H) / w.size)
        assert abs(w.var() - expected) < 5 * se, (tau_c, w.var() / expected)
    white = ou_step_means(rng, 200_000, H, [c], 0.0)[:, 0]
    assert abs(white.var() * H / c**2 - 1) < 5 * math.sqrt(2 / white.size)


def test_noise_is_scaled_by_the_bodys_m_g_h(body):
    """intensity is a fraction of m g h (moving mass, upright centre-of-mass height): the torque
    path's spectral density, and the coloured noise's SD, follow."""
    mgh = body.moving_mass * 9.81 * body.upright_com_height
    assert MotorNoise.scale(body) == pytest.approx(mgh)
    noise = MotorNoise((0.01, 0.002))
    w = noise_path(noise, np.random.default_rng(0), 100_000, H, body)
    assert np.sqrt(w.var(axis=0) * H) == pytest.approx([0.01 * mgh, 0.002 * mgh], rel=0.02)
    coloured = MotorNoise.coloured(0.02, 0.1)
    assert coloured.torque_sd(body) == pytest.approx([0.02 * mgh] * 2)


def test_bad_noise_is_refused_in_one_line():
    for bad, words in [(dict(intensity=-0.1), "not negative"), (dict(intensity=(0.1, 0.2, 0.3)), "ankle, hip"),
                       (dict(correlation_time=-1), "positive time"), (dict(sensor=(0.01, 0.0)), "correlation time"),
                       (dict(sensor=(float("nan"), 0.0), sensor_correlation_time=0.1), "finite")]:
        with pytest.raises(NoiseError, match=words) as info:
            MotorNoise(**{"intensity": 0.01, **bad})
        assert "\n" not in str(info.value)
    with pytest.raises(NoiseError, match="positive time"):
        MotorNoise.coloured(0.01, 0.0)


@pytest.fixture(scope="module")
def short_loop(body):
    return dp.ClosedLoop(dp.DIP(body))


def test_zero_noise_is_the_deterministic_run(short_loop):
    """Noise zero: every trial is simulate's run, to round-off (1e-12 rad)."""
    protocol = dp.stepped([0.2, 0.6], periods=3)
    run = dp.simulate(short_loop, protocol)
    ens = dp.simulate_ensemble(short_loop, protocol, noise=MotorNoise(0.0), n=2, seed=0)
    assert np.abs(ens.q - run.q[None]).max() < 1e-12
    assert np.abs(ens.tau - run.tau[None]).max() < 1e-9
    assert np.abs(ens.cop - run.cop[None]).max() < 1e-12


def test_trials_are_reproducible_from_the_seed(short_loop):
    """Trial i is the same whatever n and the threads; another seed gives other trials."""
    protocol = dp.stepped([0.3], periods=3)
    noise = MotorNoise.coloured(0.005, 0.1, sensor=(1e-3, 1e-2), sensor_correlation_time=0.05)
    a = dp.simulate_ensemble(short_loop, protocol, noise=noise, n=3, seed=11, jobs=2)
    b = dp.simulate_ensemble(short_loop, protocol, noise=noise, n=2, seed=11, jobs=1)
    c = dp.simulate_ensemble(short_loop, protocol, noise=noise, n=1, seed=12)
    np.testing.assert_array_equal(a.q[:2], b.q)
    assert np.abs(a.q[0] - c.q[0]).max() > 1e-4
    assert np.abs(a.q[0] - a.q[1]).max() > 1e-4
    table = a.to_dataframe()
    assert len(table) == 3 * a.time.size and list(table.trial.unique()) == [0, 1, 2]
    assert a.run(1).q.shape == a.q[1].shape


def test_ensemble_refuses_bad_arguments_in_one_line(short_loop, body):
    protocol = dp.stepped([0.3], periods=2)
    noise = MotorNoise(0.01)
    for kwargs, error, words in [
        (dict(n=0), NoiseError, "positive whole"), (dict(seed=-1), NoiseError, "whole number"),
        (dict(seed=1.5), NoiseError, "whole number"), (dict(jobs=0), NoiseError, "threads"),
        (dict(noise=0.01), UsageError, "MotorNoise"), (dict(torque=lambda t: np.zeros(3)), NoiseError, "shape"),
    ]:
        with pytest.raises(error, match=words) as info:
            dp.simulate_ensemble(short_loop, protocol, **{"noise": noise, **kwargs})
        assert "\n" not in str(info.value)
    with pytest.raises(UsageError, match="ClosedLoop"):
        dp.simulate_ensemble(body, protocol, noise=noise)


@pytest.mark.parametrize(("who", "coloured"), [("paper", False), pytest.param("paper", True, marks=pytest.mark.slow),
                                               pytest.param("other", False, marks=pytest.mark.slow)])
def test_body_sway_has_the_variance_of_the_linearised_loop(body, who, coloured):
    """A body without the saturation, the target still (1 um), small torque noise:
    the joint angles' stationary variances are those of the loop linearised about its still
    posture, by the Lyapunov equation A P + P A' + G S G' = 0 (noise entering through M(q)^-1;
    coloured noise as two more Ornstein-Uhlenbeck states), within 3 % (the estimate's SE is
    asserted below 1 %). An independent check of the units (m g h) and of the integrator on the
    body's own modes (paper's subject: -2.3 +- 4.8j, -8.3 and -17 1/s). Also a body and a noise
    level the project does not ship (63 kg, 1.69 m, 0.23 m foot, de Leva female; 0.3 % and
    0.15 %)."""
    import scipy.linalg

    if who == "other":
        body = dp.Body.from_anthropometrics(63.0, 1.69, foot_length=0.23, table="deleva-female")
    dip = dp.DIP(body)
    loop = dp.ClosedLoop(dip, saturation=False)
    protocol = dp.stepped([0.2], periods=40, amplitude=1e-6)  # 200 s
    noise = MotorNoise.coloured((0.004, 0.002), 0.05) if coloured else MotorNoise(
        (0.003, 0.0015) if who == "other" else (0.002, 0.001))
    det = dp.simulate(loop, protocol)
    ens = dp.simulate_ensemble(loop, protocol, noise=noise, n=64, seed=5)
    centre = det.protocol.offset
    q_still = loop.equilibrium(centre)
    x = ca.SX.sym("x", 4)
    a = np.array(ca.Function("a", [x], [ca.jacobian(loop.ode_fn(x, ca.DM([centre, 0, 0, centre]),
                                                                  loop.parameter_vector()), x)])(np.r_[q_still, 0, 0]))
    b = np.vstack([np.zeros((2, 2)), np.linalg.inv(np.array(dip.mass_matrix_fn(q_still)))])
    density = np.diag(noise.torque_density(body) ** 2)
    if coloured:
        tau_c = noise.correlation_time
        a = np.block([[a, b], [np.zeros((2, 4)), -np.eye(2) / tau_c]])
        b = np.vstack([np.zeros((4, 2)), np.eye(2) / tau_c])
    p = scipy.linalg.solve_continuous_lyapunov(a, -b @ density @ b.T)
    deviation = (ens.q - det.q[None])[:, 500:]  # after 5 s, 11 times the slowest mode's time
    ratio = np.mean(deviation**2, axis=1) / np.diag(p)[:2]  # (trials, joints)
    mean, se = ratio.mean(axis=0), ratio.std(axis=0, ddof=1) / math.sqrt(ratio.shape[0])
    assert np.all(se < 0.01), se
    assert np.all(np.abs(mean - 1) < 0.03), (mean, se)


@pytest.mark.slow
def test_sensor_noise_sway_has_the_variance_of_the_linearised_loop(body):
    """Sensor noise only (angles 0.05 deg, velocities 0.2 deg/s, 0.05 s), the saturation off, the
    target still: the joint angles' variances are the Lyapunov ones of the loop linearised in its
    state and its sensed-state error, the error an Ornstein-Uhlenbeck state, within 3 %."""
    import scipy.linalg

    from dipfit.noise import noisy_loop

    loop = dp.ClosedLoop(dp.DIP(body), saturation=False)
    protocol = dp.stepped([0.2], periods=40, amplitude=1e-6)
    tau_s = 0.05
    noise = MotorNoise(0.0, sensor=(np.radians(0.05), np.radians(0.2)), sensor_correlation_time=tau_s)
    det = dp.simulate(loop, protocol)
    ens = dp.simulate_ensemble(loop, protocol, noise=noise, n=64, seed=9)
    centre = det.protocol.offset
    ode, _ = noisy_loop(loop, sensor=True)
    x, w = ca.SX.sym("x", 4), ca.SX.sym("w", 6)
    dx = ode(x, ca.DM([centre, 0, 0, centre]), loop.parameter_vector(), w)
    at = (np.r_[loop.equilibrium(centre), 0, 0], np.zeros(6))
    a = np.array(ca.Function("a", [x, w], [ca.jacobian(dx, x)])(*at))
    g = np.array(ca.Function("g", [x, w], [ca.jacobian(dx, w)])(*at))[:, 2:]  # the four sensed errors
    angle, velocity = noise.sensor
    density = np.diag((np.array([angle, angle, velocity, velocity]) * math.sqrt(2 * tau_s)) ** 2)
    big_a = np.block([[a, g], [np.zeros((4, 4)), -np.eye(4) / tau_s]])
    big_b = np.vstack([np.zeros((4, 4)), np.eye(4) / tau_s])
    p = scipy.linalg.solve_continuous_lyapunov(big_a, -big_b @ density @ big_b.T)
    deviation = (ens.q - det.q[None])[:, 500:]
    ratio = np.mean(deviation**2, axis=1) / np.diag(p)[:2]
    mean, se = ratio.mean(axis=0), ratio.std(axis=0, ddof=1) / math.sqrt(ratio.shape[0])
    assert np.all(se < 0.01), se
    assert np.all(np.abs(mean - 1) < 0.03), (mean, se)


def test_a_delayed_loop_with_noise_is_refused_in_one_line(dip):
    """The noisy integrator feeds the controller the present state: a delayed loop would be
    simulated without its delay, so it is refused."""
    from dipfit.noise import noisy_loop

    with pytest.raises(NoiseError, match="delay") as caught:
        noisy_loop(dp.ClosedLoop(dip, delay=0.1))
    assert "\n" not in str(caught.value)
