"""Motor and sensor noise of the closed loop, and the stochastic integrator that carries it.

- [`MotorNoise`][dipfit.noise.MotorNoise]: additive torque noise at both joints, white or
  coloured (Ornstein-Uhlenbeck with a correlation time), its intensity in units of the body
  (m g h), and optional sensor noise on the state the controller is fed;
- [`noise_path`][dipfit.noise.noise_path]: one realisation of the noise as the integrator holds
  it, one value per RK4 step and channel, reproducible from a NumPy generator;
- [`noisy_loop`][dipfit.noise.noisy_loop]: the loop's right-hand side and outputs with the noise
  as an input, ``(x, r, p, w) -> dx``;
- [`stochastic_step`][dipfit.noise.stochastic_step]: one output sample of the stochastic
  integrator (``substeps`` RK4 steps, [`rk4`][dipfit.integrate.rk4], with the noise held over
  each step), the CasADi function that [`simulate_ensemble`][dipfit.ensemble.simulate_ensemble]
  compiles with a C loop over the samples and runs for every trial.

**The noise.** With m the body's moving mass (legs and trunk, the feet excluded), g gravity and
h the height of its centre of mass above the ankle when upright (``Body.moving_mass`` and
``Body.upright_com_height``; m g h = 7.2e2 N m for the paper's subject), the torque noise at
joint j is ``w_j(t) = intensity_j m g h xi_j(t)`` with ``xi_j`` unit white noise
(``<xi(t) xi(t')> = delta(t - t')``): ``intensity`` is the square root of the torque's two-sided
power spectral density as a fraction of m g h, in s^(1/2). The same m g h scales both joints, so
that the two intensities compare directly. Coloured noise (``correlation_time`` tau_c > 0) is the
Ornstein-Uhlenbeck torque ``tau_c dw = -w dt + intensity m g h dW``, with the same spectral
density at low frequency and the stationary SD ``intensity m g h / sqrt(2 tau_c)``
([`MotorNoise.coloured`][dipfit.noise.MotorNoise.coloured] takes that SD instead). The torque is
added to the torque the strategy applies (after the saturation: the muscles' error about the
command), so the centre of pressure moves with it and may pass the edge of the base of support by
about the noise torque over the body weight. Sensor noise is Ornstein-Uhlenbeck noise of given SD
and correlation time added to the angles [rad] and velocities [rad/s] the controller (and the
saturation's thresholds) are computed from; the body moves with its true state.

**The integrator.** Over each RK4 step of size h the noise is held at one value: for white noise
``intensity m g h Delta W / h`` (Delta W the Wiener increment over the step), for coloured noise the
Ornstein-Uhlenbeck torque's exact mean over the step, drawn jointly with its value at the step's
end from their Gaussian transition. The noise's integral over each step is therefore exact in
distribution for any tau_c, white noise being the limit tau_c -> 0. For additive noise the scheme
is of strong order 1 (as Euler-Maruyama is for additive noise) and of second order in the moments
of a linear system: a mode of rate k driven by white noise has the stationary variance
``(1 - (k h)^2 / 12 + O(h^3))`` times the exact one (derived in tests/test_noise.py, where an
Ornstein-Uhlenbeck process integrated by this integrator at the simulation's step matches its
analytic stationary variance and autocorrelation within 2 %). The torque noise enters the
accelerations through the inverse mass matrix, which depends on the angles only: Ito and
Stratonovich readings agree. The torque noise is added after the saturation's clamp, so no clamp
or switch of the strategy acts on white noise; sensor noise, which the strategy does see, is
always coloured (continuous), as the integrator needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dipfit.controller import ClosedLoop
from dipfit.controller.terms import LoopTerms
from dipfit.errors import NoiseError
from dipfit.integrate import rk4

__all__ = ["MotorNoise", "noise_path", "noisy_loop", "ou_step_means", "stochastic_step"]


def _pair(value, name: str, unit: str) -> tuple[float, float]:
    """(ankle, hip) from a number or two; refused in one line if not finite and >= 0."""
    try:
        values = np.broadcast_to(np.asarray(value, dtype=float), (2,))
    except (TypeError, ValueError):
        raise NoiseError(f"{name} = {value!r}: give one number or two (ankle, hip) in {unit}") from None
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise NoiseError(f"{name} = {value!r} {unit}: must be finite and not negative")
    return float(values[0]), float(values[1])


@dataclass(frozen=True)
class MotorNoise:
    """Additive torque noise at both joints and, optionally, noise on the fed-back state.

    ``MotorNoise(0.01)`` is white torque noise of intensity 0.01 s^(1/2) times m g h at both
    joints; ``MotorNoise(0.01, correlation_time=0.1)`` the Ornstein-Uhlenbeck torque of the same
    low-frequency spectral density; ``MotorNoise.coloured(0.02, 0.1)`` the one whose SD is 2 % of
    m g h (the module's docstring defines m, g and h, and the integrator).

    Examples
    --------
    The stationary torque SD [N m] of coloured noise on the paper's subject:

    >>> import dipfit as dp
    >>> noise = dp.MotorNoise.coloured(0.02, 0.1)
    >>> [round(float(s), 1) for s in noise.torque_sd(dp.Body.paper_subject())]
    [14.4, 14.4]
    """

    intensity: tuple[float, float] | float = 0.0
    """sqrt of the two-sided power spectral density of the torque noise at (ankle, hip), as a
    fraction of the body's m g h [s^(1/2)]; one number for both joints."""
    correlation_time: float = 0.0
    """tau_c of the Ornstein-Uhlenbeck torque [s]; 0 for white noise."""
    sensor: tuple[float, float] = (0.0, 0.0)
    """Stationary SD of the noise on the fed-back angles [rad] and angular velocities [rad/s]
    (the same at both joints, independent channels); (0, 0) for none."""
    sensor_correlation_time: float | None = None
    """Correlation time of the sensor noise [s], needed (positive) when ``sensor`` is not zero:
    white noise on a fed-back state would have an infinite variance."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "intensity", _pair(self.intensity, "intensity", "s^(1/2) of m g h"))
        tau = self.correlation_time
        if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau >= 0):
            raise NoiseError(f"correlation_time = {tau!r} s: give 0 for white noise or a positive time")
        try:
            angle, velocity = (float(v) for v in self.sensor)
        except (TypeError, ValueError):
            raise NoiseError(f"sensor = {self.sensor!r}: give two SDs (angle in rad, velocity in rad/s)") from None
        if not (math.isfinite(angle) and math.isfinite(velocity) and angle >= 0 and velocity >= 0):
            raise NoiseError(f"sensor = {self.sensor!r}: the SDs must be finite and not negative (rad, rad/s)")
        object.__setattr__(self, "sensor", (angle, velocity))
        if angle or velocity:
            tau_s = self.sensor_correlation_time
            if tau_s is None or not (math.isfinite(tau_s) and tau_s > 0):
                raise NoiseError(f"sensor_correlation_time = {tau_s!r} s: sensor noise needs a positive correlation "
                                 "time (white noise on a fed-back state has an infinite variance), e.g. 0.02")

    @classmethod
    def coloured(cls, sd, correlation_time: float, **options) -> MotorNoise:
        """Ornstein-Uhlenbeck torque noise given by its stationary SD as a fraction of m g h.

        Parameters
        ----------
        sd : float or (float, float)
            Stationary SD of the torque at (ankle, hip), as a fraction of m g h (dimensionless).
        correlation_time : float
            tau_c [s], positive.
        **options
            ``sensor`` and ``sensor_correlation_time``, as for the class.

        Returns
        -------
        MotorNoise
            The noise with ``intensity = sd sqrt(2 tau_c)``.

        Raises
        ------
        NoiseError
            For a correlation time that is not positive, or a bad SD.
        """
        if not (isinstance(correlation_time, (int, float)) and math.isfinite(correlation_time)
                and correlation_time > 0):
            raise NoiseError(f"correlation_time = {correlation_time!r} s: coloured noise needs a positive time")
        sd = np.asarray(_pair(sd, "sd", "of m g h"))
        return cls(tuple(sd * math.sqrt(2 * correlation_time)), correlation_time=correlation_time, **options)

    @property
    def has_sensor(self) -> bool:
        """True when the fed-back state carries noise."""
        return any(self.sensor)

    @property
    def channels(self) -> int:
        """Noise inputs of the loop: 2 (the torques), 6 with sensor noise (then the two angles
        and the two velocities)."""
        return 6 if self.has_sensor else 2

    @staticmethod
    def scale(body, gravity: float = 9.81) -> float:
        """m g h of ``body`` [N m]: its moving mass, gravity and the upright height of its centre
        of mass above the ankle.

        Parameters
        ----------
        body : Body
            The body.
        gravity : float
            [m/s^2], default 9.81.

        Returns
        -------
        float
            m g h [N m].
        """
        return float(body.moving_mass * gravity * body.upright_com_height)

    def torque_density(self, body, gravity: float = 9.81) -> np.ndarray:
        """sqrt of the torque noise's two-sided spectral density at (ankle, hip) [N m s^(1/2)].

        Parameters
        ----------
        body : Body
            The body whose m g h scales the intensity.
        gravity : float
            [m/s^2], default 9.81.

        Returns
        -------
        numpy.ndarray
            Shape (2,).
        """
        return np.asarray(self.intensity) * self.scale(body, gravity)

    def torque_sd(self, body, gravity: float = 9.81) -> np.ndarray:
        """Stationary SD of the torque noise at (ankle, hip) [N m]; inf for white noise.

        Parameters
        ----------
        body : Body
            The body whose m g h scales the intensity.
        gravity : float
            [m/s^2], default 9.81.

        Returns
        -------
        numpy.ndarray
            Shape (2,): ``intensity m g h / sqrt(2 tau_c)``.
        """
        density = self.torque_density(body, gravity)
        if self.correlation_time == 0:
            return np.where(density > 0, np.inf, 0.0)
        return density / math.sqrt(2 * self.correlation_time)

    def describe(self) -> dict:
        """The noise as plain numbers, for a summary file.

        Returns
        -------
        dict
            ``intensity`` [s^(1/2) of m g h], ``correlation_time_s``, ``sensor`` [rad, rad/s] and
            ``sensor_correlation_time_s``.
        """
        return {"intensity": list(self.intensity), "correlation_time_s": self.correlation_time,
                "sensor": list(self.sensor), "sensor_correlation_time_s": self.sensor_correlation_time}


def ou_step_means(rng: np.random.Generator, n_steps: int, h: float, density, correlation_time: float) -> np.ndarray:
    """The mean over each of ``n_steps`` steps of an Ornstein-Uhlenbeck process (or of white noise).

    The process is ``tau_c dw = -w dt + c dW`` per channel, started from its stationary law
    (SD ``c / sqrt(2 tau_c)``); with ``correlation_time`` 0 it is white noise ``c xi(t)`` and a
    step's mean is ``c Delta W / h``. For tau_c > 0 the value at a step's end and the integral
    over the step are drawn jointly from their exact Gaussian transition (a = exp(-h / tau_c)):
    ``w_end = a w + e1``, ``integral = tau_c (1 - a) w + e2``, with Var e1 = c^2 (1 - a^2) / (2 tau_c),
    Var e2 = c^2 (h - 2 tau_c (1 - a) + tau_c (1 - a^2) / 2) and Cov = c^2 (1 - a)^2 / 2.

    Parameters
    ----------
    rng : numpy.random.Generator
        The source of the draws.
    n_steps : int
        Number of steps.
    h : float
        The step [s].
    density : array_like (channels,)
        c per channel, the sqrt of the two-sided spectral density [unit s^(1/2)].
    correlation_time : float
        tau_c [s]; 0 for white noise.

    Returns
    -------
    numpy.ndarray
        (n_steps, channels): each step's mean value [unit].
    """
    c = np.asarray(density, dtype=float).ravel()
    if correlation_time == 0:
        return rng.standard_normal((n_steps, c.size)) * (c / math.sqrt(h))
    from scipy.signal import lfilter

    tau, x = correlation_time, h / correlation_time
    one_a, one_a2 = -math.expm1(-x), -math.expm1(-2 * x)  # 1 - a, 1 - a^2, without cancellation
    a = 1.0 - one_a
    var1 = one_a2 / (2 * tau)
    # h - 2 tau (1 - a) + tau (1 - a^2) / 2 = tau (x^3/3 - x^4/4 + ...): a series where it cancels.
    var2 = tau * (x**3 / 3 - x**4 / 4 + 7 * x**5 / 60) if x < 1e-3 else h - 2 * tau * one_a + tau * one_a2 / 2
    cov = one_a**2 / 2
    l11 = math.sqrt(var1)
    l21 = cov / l11
    l22 = math.sqrt(max(var2 - l21**2, 0.0))
    xi = rng.standard_normal((2, n_steps + 1, c.size))
    start = xi[0, 0] * math.sqrt(1 / (2 * tau))  # stationary: SD 1 / sqrt(2 tau) per unit c
    e1, e2 = l11 * xi[0, 1:], l21 * xi[0, 1:] + l22 * xi[1, 1:]
    # w_{n+1} = a w_n + e1_n; w_0 = start.
    w_end = lfilter([1.0], [1.0, -a], e1, axis=0, zi=(a * start)[None, :])[0]
    w_start = np.vstack([start[None, :], w_end[:-1]])
    return (tau * one_a * w_start + e2) / h * c


def noise_path(noise: MotorNoise, rng: np.random.Generator, n_steps: int, h: float, body,
               gravity: float = 9.81) -> np.ndarray:
    """One realisation of ``noise`` as the integrator holds it: a value per RK4 step and channel.

    Parameters
    ----------
    noise : MotorNoise
        The noise.
    rng : numpy.random.Generator
        The source of the draws (one generator per trial makes a trial reproducible on its own).
    n_steps : int
        Number of RK4 steps.
    h : float
        The RK4 step [s].
    body : Body
        The body whose m g h scales the torque intensity.
    gravity : float
        [m/s^2], default 9.81.

    Returns
    -------
    numpy.ndarray
        (n_steps, ``noise.channels``): the ankle and hip torques [N m], then, with sensor noise,
        the errors of the fed-back angles [rad] and velocities [rad/s], each the step's mean.
    """
    torque = ou_step_means(rng, n_steps, h, noise.torque_density(body, gravity), noise.correlation_time)
    if not noise.has_sensor:
        return torque
    tau_s = noise.sensor_correlation_time
    angle, velocity = noise.sensor
    density = np.array([angle, angle, velocity, velocity]) * math.sqrt(2 * tau_s)
    return np.hstack([torque, ou_step_means(rng, n_steps, h, density, tau_s)])


def noisy_loop(loop: ClosedLoop, *, sensor: bool = False) -> tuple[ca.Function, ca.Function]:
    """The loop's right-hand side and output vector with the noise as an input.

    The strategy is built on the sensed state (the true one plus the sensor noise, when
    ``sensor``), and the torque it applies plus the torque noise drives the body's true state.
    With the noise zero both are the loop's own ``ode_fn`` and ``output_vector_fn``.

    Parameters
    ----------
    loop : ClosedLoop
        The loop.
    sensor : bool
        Whether the noise input carries the sensor noise (6 rows) or the torques alone (2).

    Returns
    -------
    ode : casadi.Function
        ``(x, r, p, w) -> dx``.
    outputs : casadi.Function
        ``(x, r, p, w) -> y``, the rows of ``loop.output_layout``: the applied torque (noise
        included) [N m], the CoP [m] it gives the true state, the head [m], the nominal torque
        (on the sensed state) [N m] and the strategy's signals.

    Raises
    ------
    NoiseError
        If ``loop`` is not a ClosedLoop, or has a sensorimotor delay (not supported with noise).
    """
    if not isinstance(loop, ClosedLoop):
        raise NoiseError(f"noisy_loop needs a ClosedLoop, got a {type(loop).__name__}")
    if getattr(loop, "delay", 0.0):
        raise NoiseError(f"motor noise with a sensorimotor delay ({loop.delay:g} s) is not supported: the noisy "
                         "integrator feeds the controller the present state; simulate the noisy loop with delay=0, "
                         "or the delayed one without noise")
    dip = loop.dip
    x = ca.SX.sym("x", loop.n_states)
    r = ca.SX.sym("r", loop.n_inputs)
    p = ca.SX.sym("p", loop.n_params)
    w = ca.SX.sym("w", 6 if sensor else 2)
    q, dq = x[0:2], x[2:4]
    # The controller as a function of the state it is fed (its derivatives, such as the head
    # Jacobian, need a symbolic state), then called on the sensed one.
    seen = ca.SX.sym("x_seen", loop.n_states)
    terms = LoopTerms(loop, seen[0:2], seen[2:4], r, p)
    output = loop.strategy.build(terms, seen[4:])
    signals = output.signals or {}
    parts = [output.tau, terms.tau0, *output.rates, *signals.values()]
    controller = ca.Function("controller", [seen, r, p], parts)
    fed = ca.vertcat(q + w[2:4], dq + w[4:6], x[4:]) if sensor else x
    tau_c, tau0, *rest = controller(fed, r, p)
    rates, values = rest[: len(output.rates)], rest[len(output.rates):]
    tau = tau_c + w[0:2]
    ddq = dip.forward_dynamics_fn(q, dq, tau)
    dx = ca.vertcat(dq, ddq, *rates)
    cop = LoopTerms(loop, q, dq, r, p).line(q, dq, tau[1]).cop(tau[0])
    out = {"tau": tau, "cop": cop, "head": dip.head_position_fn(q), "tau_nominal": tau0,
           **dict(zip(signals, values, strict=True))}
    if tuple((k, v.numel()) for k, v in out.items()) != loop.output_layout:
        raise NoiseError(f"the noisy loop's outputs differ from the loop's ({loop.output_layout})")
    ode = ca.Function("noisy_closed_loop", [x, r, p, w], [dx], ["x", "r", "p", "w"], ["dx"])
    vector = ca.Function("noisy_output_vector", [x, r, p, w], [ca.vertcat(*[ca.vec(v) for v in out.values()])])
    return ode, vector


def stochastic_step(ode: ca.Function, h: float, substeps: int, *, outputs: ca.Function | None = None) -> ca.Function:
    """One output sample of the stochastic integrator: ``substeps`` RK4 steps of size ``h`` with
    the noise held over each.

    Parameters
    ----------
    ode : casadi.Function
        ``(x, r, p, w) -> dx``: ``r`` the deterministic input (the target), ``w`` the noise.
    h : float
        The RK4 step [s].
    substeps : int
        RK4 steps per output sample.
    outputs : casadi.Function, optional
        ``(x, r, p, w) -> y`` evaluated at the sample's start; default none (an empty output).

    Returns
    -------
    casadi.Function
        ``noisy_sample_step(x, column, p) -> (x_next, y)``, ``column`` the stacked
        ``vec(stages)`` (the input r at t, t + h/2, t + h, ... of the sample, ``n_r`` by
        ``2 substeps + 1``) and ``vec(noise)`` (the held noise of each step, ``n_w`` by
        ``substeps``): the layout ``dipfit._compile.rollout`` runs over
        the samples.
    """
    n_x, n_r, n_p, n_w = ode.size1_in(0), ode.size1_in(1), ode.size1_in(2), ode.size1_in(3)
    x = ca.SX.sym("x", n_x)
    p = ca.SX.sym("p", n_p)
    stages = ca.SX.sym("r", n_r, 2 * substeps + 1)
    held = ca.SX.sym("w", n_w, substeps)
    xk = x
    for i in range(substeps):
        w_i = held[:, i]

        def f(x_, r_, p_, w_i=w_i):
            return ode(x_, r_, p_, w_i)

        xk = rk4(f, xk, stages[:, 2 * i], stages[:, 2 * i + 1], stages[:, 2 * i + 2], p, h)
    y = outputs(x, stages[:, 0], p, held[:, 0]) if outputs is not None else ca.SX(0, 1)
    return ca.Function("noisy_sample_step", [x, ca.vertcat(ca.vec(stages), ca.vec(held)), p], [xk, y])
