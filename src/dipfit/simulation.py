"""Simulation of the closed loop: fixed-step RK4, one compiled call for the whole record.

A CasADi function advances the state by one output sample (``substeps`` RK4 steps of
``1 / (sample_rate * substeps)`` s) and returns the loop's outputs at the sample; it is generated
as C with a loop over all samples and called once (``mapaccum`` in CasADi's virtual machine
where no compiler exists), so no Python runs per step. The target enters as samples at the RK4
stages (start, middle, end of each step), computed in NumPy from the protocol.

Each frequency change of a stepped protocol is moved to the nearest output sample and every RK4
stage of a sample uses the sinusoid of that sample's step, so no step straddles the jump of the
target velocity and RK4 keeps its fourth order. The step function is compiled to C with a loop
over the samples, once, and cached on disk (``dipfit._compile``).

Accuracy of the default step (3.3 ms, ``SUBSTEPS``), against a 0.3 ms run over the paper's
stepped protocol: a few 1e-6 rad to 3e-5 rad with the saturation on, depending on the body (its
switches limit the order), 1e-9 rad with it off (benchmarks/bench_simulate.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from dipfit._compile import rollout
from dipfit.controller import ClosedLoop, Gains
from dipfit.errors import ControllerError, UsageError
from dipfit.integrate import FALL_WINDOW_S, STIFFNESS_STRIDE_S, DelayedSteps, StiffMode, rk4, rk4_gain, stiff_mode
from dipfit.protocols import Protocol

if TYPE_CHECKING:
    import pandas as pd

# rk4_gain, stiff_mode and StiffMode are defined in dipfit.integrate (below the simulation and the
# fit, which share them) and stay importable from here, where dipfit 0.2 defined them.
__all__ = ["CHIRP_FILES", "FALL_ANGLE", "STEPPED_FILES", "Simulation", "SimulationResult", "StiffMode", "rk4_gain",
           "simulate", "simulation_files", "stiff_mode", "write_simulation_files"]

#: A simulation "fell" when |theta_ankle| or |theta_hip| exceeds this [rad] (60 deg).
FALL_ANGLE = np.radians(60.0)

def _fallen(q: np.ndarray) -> np.ndarray:
    """Per sample of q (N, 2): True where a joint angle left +-60 deg or is not finite."""
    return ~np.all(np.isfinite(q), axis=1) | np.any(np.abs(q) > FALL_ANGLE, axis=1)


#: Default output sampling rate [Hz], that of the paper's motion capture (and of the trials).
SAMPLE_RATE = 100.0
#: Default RK4 sub-steps per output sample: 3, i.e. a 3.3 ms step at 100 Hz. The switches of the
#: saturation and of the take-over, not the step, limit the accuracy: across the panel of bodies
#: (dipfit.studies.bodies) 4 sub-steps are no closer to a 0.3 ms reference than 3 (both within
#: 6e-5 rad, 0.003 deg; benchmarks/bench_simulate.py), and 3 are a quarter faster.
SUBSTEPS = 3


@dataclass
class SimulationResult:
    """A simulated run. Arrays are per output sample; SI units; angles in rad."""

    time: np.ndarray
    """Sample times [s]."""
    target: np.ndarray
    """Target position [m from the ankle, forward]."""
    head: np.ndarray
    """Head position [m from the ankle, forward]."""
    q: np.ndarray
    """Joint angles (N, 2): theta_ankle, theta_hip [rad]."""
    dq: np.ndarray
    """Joint velocities (N, 2) [rad/s]."""
    tau: np.ndarray
    """Joint torques (N, 2) [N m], after the saturation."""
    cop: np.ndarray
    """Centre of pressure [m from the ankle, forward], eq. (1)."""
    frequency: np.ndarray
    """Target frequency at each sample [Hz]."""
    step: np.ndarray
    """Step label (step frequency, Hz) of each sample; NaN for chirps."""
    phase: np.ndarray
    """Target phase [rad]."""
    protocol: Protocol
    gains: Gains
    saturation: bool
    heel: float
    """Heel edge of the base of support the loop used [m from the ankle]."""
    toe: float
    """Toe edge of the base of support the loop used [m from the ankle] (the metatarsal heads for
    the default functional base of support)."""
    extra: dict = field(default_factory=dict)
    """Controller-internal signals by name (for example the hip take-over activation)."""
    unstable_step: str | None = None
    """Why the run's RK4 step cannot be trusted (a decaying mode of the loop that the step
    amplifies: [`stiff_mode`][dipfit.integrate.stiff_mode]), or None. Such a run is not a
    [`success`][dipfit.simulation.SimulationResult.success], whether or not it "fell"."""
    loop: ClosedLoop | None = None
    """The closed loop simulated (None for a result built by hand). With ``protocol`` (its
    ``kind`` is the protocol's name, ``"stepped"``, ``"chirp-up"`` or ``"chirp-down"``),
    ``saturation`` and ``gains`` it is what [`save`][dipfit.simulation.SimulationResult.save]
    records in ``summary.json``: the body, the strategy asked for, the passive joints and the
    base of support's name."""

    @property
    def fell(self) -> bool:
        """True if any joint angle left +-60 deg or the state became non-finite."""
        return bool(_fallen(self.q).any())

    @property
    def success(self) -> bool:
        """True if the run stayed upright (not [`fell`][dipfit.simulation.SimulationResult.fell])
        with a stable integration step (no ``unstable_step``)."""
        return not self.fell and self.unstable_step is None

    @property
    def message(self) -> str:
        """Why the run ended: an unstable integration step (with the fix), diverged, fell (with the
        time [s]) or stayed upright."""
        if self.unstable_step is not None:
            return f"{self.unstable_step}; give more substeps (or a higher sample_rate)"
        if not np.all(np.isfinite(self.q)):
            return "the state became non-finite: the closed loop diverged"
        if self.fell:
            t = self.time[np.argmax(_fallen(self.q))]
            return f"fell at t = {t:.2f} s (a joint angle passed 60 deg)"
        return "stayed upright"

    def cop_inside_bos(self, *, tolerance: float = 1e-6) -> bool:
        """True if the centre of pressure stayed within [heel, toe].

        Parameters
        ----------
        tolerance : float, optional
            Allowance [m] beyond each edge, default 1e-6 m (round-off of the saturation).

        Returns
        -------
        bool
            True if every sample of ``cop`` is finite and within
            [``heel`` - tolerance, ``toe`` + tolerance].
        """
        c = self.cop
        return bool(np.all(np.isfinite(c)) and c.min() >= self.heel - tolerance
                    and c.max() <= self.toe + tolerance)

    def steps(self) -> pd.DataFrame:
        """The per-step table (``steps.csv`` columns) of a stepped run
        ([`simulation_steps`][dipfit.analysis.simulation_steps]).

        Returns
        -------
        pandas.DataFrame
            A row per step; empty for a chirp.
        """
        from dipfit.analysis import simulation_steps

        if self.protocol.is_chirp:
            import pandas as pd

            from dipfit.metrics import STEP_COLUMNS

            return pd.DataFrame(columns=list(STEP_COLUMNS))
        return simulation_steps(self)

    def plot(self) -> np.ndarray:
        """The paper's figure of the run: Fig. 6 (per step) for a stepped protocol, Fig. 10/12
        (relative phase, torques and CoP against time) for a chirp.

        Returns
        -------
        numpy.ndarray of matplotlib.axes.Axes
            The figure's axes ([`steps_figure`][dipfit.plots.steps_figure] or
            [`chirp_figure`][dipfit.plots.chirp_figure]); ``axes[0].figure`` is the figure.
        """
        from dipfit.plots import chirp_figure, steps_figure

        if self.protocol.is_chirp:
            fig = chirp_figure(self)
        else:
            from dipfit.metrics import transition_frequency

            steps = self.steps()
            fig = steps_figure(steps, transition=transition_frequency(steps.frequency_hz, steps.relative_phase_deg))
        return np.array(fig.axes)

    def save(self, folder: str | Path, *, reverse: SimulationResult | None = None) -> Path:
        """Write the run's files into ``folder``, all or nothing, as ``dipfit simulate --out`` does:
        ``trajectory.csv``, ``summary.json`` and, for a stepped run, ``steps.csv``, ``steps.png``
        and ``timeseries.png``; for a chirp ``chirp.png``
        ([`write_simulation_files`][dipfit.simulation.write_simulation_files], through
        [`output_folder`][dipfit.io.outputs.output_folder]). The figures are drawn in this process.

        ``dipfit simulate`` also runs a chirp in the opposite direction, for ``hysteresis.png``
        and the summary's ``transition_up_hz``, ``transition_down_hz``, ``hysteresis_width_hz``
        and ``reverse_fell``. A chirp's result alone does not hold that run: give it as
        ``reverse`` (``simulate(run.loop, chirp("down", ...))`` with the same options) for the
        command's files, byte for byte; without it those four keys and the figure are left out.

        Parameters
        ----------
        folder
            The output folder; created if missing. Only files a previous dipfit run wrote there
            are replaced.
        reverse : SimulationResult, optional
            A chirp's run in the opposite direction, on the same loop.

        Returns
        -------
        Path
            ``folder``.

        Raises
        ------
        UsageError
            If the result has no ``loop`` (it was not made by [`simulate`][dipfit.simulation.simulate]),
            or ``reverse`` is not the opposite chirp.
        OutputError
            If the folder cannot be written, or a file in the way is not dipfit's.
        """
        from dipfit.io.outputs import output_folder

        _check_savable(self, reverse)
        with output_folder(folder, produces=simulation_files(self, reverse=reverse is not None),
                           command="SimulationResult.save") as staging:
            write_simulation_files(self, staging, reverse=reverse)
        return Path(folder)

    def __repr__(self) -> str:
        return (f"SimulationResult({self.protocol.kind}, {self.time[-1] if self.time.size else 0:.1f} s, "
                f"saturation {'on' if self.saturation else 'off'}: {self.message})")

    def to_dataframe(self) -> pd.DataFrame:
        """The ``trajectory.csv`` columns (SI units).

        Returns
        -------
        pandas.DataFrame
            A row per sample: time_s, frequency_hz, target_m, head_m, ankle_rad, hip_rad,
            ankle_torque_nm, hip_torque_nm, cop_m.
        """
        import pandas as pd

        return pd.DataFrame(self._columns())

    def _columns(self) -> dict[str, np.ndarray]:
        """The columns of [`to_dataframe`][dipfit.simulation.SimulationResult.to_dataframe] as
        arrays (``trajectory.csv`` without pandas)."""
        return {
            "time_s": self.time,
            "frequency_hz": self.frequency,
            "target_m": self.target,
            "head_m": self.head,
            "ankle_rad": self.q[:, 0],
            "hip_rad": self.q[:, 1],
            "ankle_torque_nm": self.tau[:, 0],
            "hip_torque_nm": self.tau[:, 1],
            "cop_m": self.cop,
        }


@lru_cache(maxsize=16)
def _integrator(loop: ClosedLoop, h: float, substeps: int):
    """``run(x0, stages, p) -> (states, outputs)``: ``substeps`` RK4 steps of size ``h`` per sample.

    ``stages`` (N, 4 (2 substeps + 1)) holds the target rows at t, t + h/2, t + h, ... of each
    sample; ``states`` (N, n_x) are the states after each sample and ``outputs`` (N, n_y) the
    loop's output vector at each sample's start (``dipfit._compile.rollout``).
    """
    x = ca.SX.sym("x", loop.n_states)
    p = ca.SX.sym("p", loop.n_params)
    stages = ca.SX.sym("r", 4, 2 * substeps + 1)
    xk = x
    for i in range(substeps):
        xk = rk4(loop.ode_fn, xk, stages[:, 2 * i], stages[:, 2 * i + 1], stages[:, 2 * i + 2], p, h)
    outputs = loop.output_vector_fn(x, stages[:, 0], p)
    return rollout(ca.Function("sample_step", [x, ca.vec(stages), p], [xk, outputs]))


@lru_cache(maxsize=16)
def _delayed_integrator(loop: ClosedLoop, dt: float, substeps: int):
    """(``run(x0 with its history, stages, p) -> (states, outputs)``, the DelayedSteps): the
    delayed loop's samples, its history buffer carried in the state of the compiled loop
    (``dipfit._compile.rollout`` keeps the loop's own n_x rows)."""
    steps = DelayedSteps(loop.delayed_ode_fn, loop.delay, dt, substeps)
    x = ca.SX.sym("x", loop.n_states)
    history = ca.SX.sym("history", steps.n_history)
    p = ca.SX.sym("p", loop.n_params)
    stages = ca.SX.sym("r", 4, 2 * substeps + 1)
    x_next, history_next, seen = steps.sample(x, history, stages, p)
    outputs = loop.delayed_output_vector_fn(x, seen, stages[:, 0], p)
    step = ca.Function("delayed_sample_step", [ca.vertcat(x, history), ca.vec(stages), p],
                       [ca.vertcat(x_next, history_next), outputs])
    return rollout(step, keep=loop.n_states), steps


class Simulation:
    """A prepared run: protocol resolved, stage targets sampled, integrator built.

    ``Simulation(loop, protocol).run()`` is [`simulate`][dipfit.simulation.simulate]. Keep the
    object to run the same protocol again with other gains (a sensitivity study, a fit's forward
    model) without rebuilding anything: ``run(gains)``; ``integrate(p)`` is the bare compiled call.

    A loop with a ``delay`` is integrated with a history buffer
    ([`DelayedSteps`][dipfit.integrate.DelayedSteps]: the delayed state interpolated between
    past samples, the body standing still before the run); with no delay the integration is the
    plain RK4.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (body, controller, saturation) to integrate.
    protocol : Protocol
        The target. If its ``offset`` is None the target is centred on the subject's standing
        head position ([`ClosedLoop.standing_target`][dipfit.controller.ClosedLoop.standing_target]
        with ``gains``); its frequency changes are moved to the nearest output sample
        ([`Protocol.aligned`][dipfit.protocols.Protocol.aligned]).
    gains : Gains or None, optional
        Default gains of ``run`` and ``integrate``; None (default) takes the loop's own.
    q0 : array_like of shape (2,), optional
        Initial posture (theta_ankle, theta_hip) [rad]; default the still posture the loop holds
        with the target at its centre.
    sample_rate : float, optional
        Output sampling rate [Hz], default ``SAMPLE_RATE`` (100 Hz).
    substeps : int, optional
        RK4 steps per output sample, default ``SUBSTEPS`` (3).

    Raises
    ------
    ValueError
        If ``sample_rate`` is not positive or ``substeps`` is not a positive whole number.
    ProtocolError
        If a step of the protocol is shorter than the sampling interval.
    ControllerError
        If the loop's delay is shorter than one sampling interval (but not 0).
    """

    def __init__(
        self,
        loop: ClosedLoop,
        protocol: Protocol,
        *,
        gains: Gains | None = None,
        q0=None,
        sample_rate: float = SAMPLE_RATE,
        substeps: int = SUBSTEPS,
    ) -> None:
        if not (sample_rate > 0) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"sample_rate = {sample_rate} Hz and substeps = {substeps}: "
                             "need a positive rate and a positive whole number of sub-steps")
        self.loop = loop
        self.gains = loop.gains if gains is None else gains
        if protocol.offset is None:
            protocol = replace(protocol, offset=loop.standing_target(self.gains))
        self.dt = 1.0 / sample_rate
        self.protocol = protocol.aligned(self.dt)
        self.n = round(self.protocol.duration * sample_rate)
        self.q0 = q0
        n, dt, h = self.n, self.dt, self.dt / substeps
        t_stage = (np.arange(n)[:, None] * dt + np.arange(2 * substeps + 1)[None, :] * (h / 2)).ravel()
        # Every stage of sample k uses the sinusoid of the step that contains the sample's middle,
        # so the velocity jump at a frequency change falls between two RK4 steps, not inside one.
        middle = np.repeat(np.arange(n) * dt + dt / 2, 2 * substeps + 1)
        targets = self.protocol.target(t_stage, segment_time=middle)
        # Column k: the target rows (x, dx, ddx, centre) at each RK4 stage of sample k, in the
        # order ca.vec of a 4 x (2 substeps + 1) matrix expects.
        rows = np.stack([*targets, np.full(t_stage.shape, self.protocol.offset)], axis=1)
        self.stages = rows.reshape(n, -1)
        self.substeps = int(substeps)
        #: The delayed steps (their history buffer) of a loop with a delay, else None.
        self.delayed = None
        if loop.delay > 0:
            if loop.delay < dt * (1 - 1e-9):
                raise ControllerError(f"delay = {1e3 * loop.delay:.4g} ms is shorter than the sampling interval "
                                      f"({1e3 * dt:.4g} ms at {sample_rate:g} Hz): give a delay of 0 or at least one "
                                      f"interval, or a sample_rate of at least {1 / loop.delay:.4g} Hz")
            self.integrator, self.delayed = _delayed_integrator(loop, dt, int(substeps))
        else:
            self.integrator = _integrator(loop, h, int(substeps))

    def initial_state(self, gains: Gains | None = None) -> np.ndarray:
        """The state the run starts from: ``q0`` (or the still posture), at rest.

        Parameters
        ----------
        gains : Gains or None, optional
            Gains whose still posture is sought; None (default) takes the simulation's.

        Returns
        -------
        numpy.ndarray of shape (n_x,)
            theta_ankle, theta_hip [rad], their velocities [rad/s] (zero), then the strategy's
            hidden states at rest.
        """
        return self.loop.initial_state(self.protocol.offset, q0=self.q0, gains=gains or self.gains)

    def integrate(self, p=None, x0=None) -> tuple[np.ndarray, np.ndarray]:
        """(states (n_x, N), output vectors (n_y, N)) at the N sample times, no post-processing.

        Parameters
        ----------
        p : array_like of shape (8,) or (n_params,), optional
            Gain vector in SI (``Gains.to_vector`` order), or the loop's whole parameter vector
            (``ClosedLoop.parameter_names``: the gains, then the passive model's fitted fields);
            default the simulation's gains.
        x0 : array_like of shape (n_x,), optional
            Initial state; default [`initial_state`][dipfit.simulation.Simulation.initial_state]
            for the gains ``p``.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            The states (n_x, N) at the sample times (column 0 is ``x0``) and the loop's output
            vectors (n_y, N) at each sample (``ClosedLoop.unpack_outputs`` names them). Nothing
            is cut at a fall.
        """
        p = self.loop.parameter_vector(self.gains) if p is None else self.loop.complete(p)
        x0 = self.initial_state(Gains.from_vector(p[:8])) if x0 is None else x0
        if self.delayed is None:
            states, samples = self.integrator(x0, self.stages, p)
        else:  # the body stood still at x0 before the run: the history buffer holds it
            start = np.concatenate([np.asarray(x0, float), self.delayed.history_at(x0)])
            states, samples = self.integrator(start, self.stages, p)
        # Sample k is the state at time k dt: x0, then the states after samples 0 .. n-2.
        states = np.vstack([np.asarray(x0, float)[None, :], states[: self.n - 1]]).T
        return states, samples.T

    def run(self, gains: Gains | None = None) -> SimulationResult:
        """Integrate with ``gains`` and return the result.

        Parameters
        ----------
        gains : Gains or None, optional
            The controller's gains; None (default) takes the simulation's.

        Returns
        -------
        SimulationResult
            The run, cut at the first sample where a joint angle passes 60 deg or the state
            becomes non-finite.
        """
        gains = gains or self.gains
        states, samples = self.integrate(self.loop.parameter_vector(gains), self.initial_state(gains))
        n = self.n
        # After a fall the record means nothing (and may overflow): keep it up to the fall.
        beyond = _fallen(states[:2].T)
        if beyond.any():
            n = int(np.argmax(beyond)) + 1
            states, samples = states[:, :n], samples[:, :n]
        time = np.arange(n) * self.dt
        protocol, loop = self.protocol, self.loop
        every = np.arange(0, n, max(1, round(STIFFNESS_STRIDE_S / self.dt)))
        if n < self.n:  # it fell: every sample of the seconds before
            every = np.union1d(every, np.arange(max(0, n - round(FALL_WINDOW_S / self.dt)), n))
        # With a delay, the modes checked are those of the loop without it: the step's stability
        # for the fast modes the controller and the passive joints give.
        verdict = stiff_mode(loop, states[:, every], self.stages[every, :4].T, loop.parameter_vector(gains),
                             self.dt / self.substeps, time[every], every_state=False)
        outputs = loop.unpack_outputs(samples)
        return SimulationResult(
            time=time,
            target=protocol.target(time)[0],
            head=outputs["head"],
            q=states[:2].T,
            dq=states[2:4].T,
            tau=outputs["tau"],
            cop=outputs["cop"],
            frequency=protocol.frequency(time),
            step=protocol.step_labels(time),
            phase=protocol.phase(time),
            protocol=protocol,
            gains=gains,
            saturation=loop.saturation,
            heel=loop.bos[0],
            toe=loop.bos[1],
            extra={k: v for k, v in outputs.items() if k not in ("head", "tau", "cop")},
            unstable_step=None if verdict is None else str(verdict),
            loop=loop,
        )


def simulate(
    loop: ClosedLoop,
    protocol: Protocol,
    *,
    gains: Gains | None = None,
    q0=None,
    sample_rate: float = SAMPLE_RATE,
    substeps: int = SUBSTEPS,
) -> SimulationResult:
    """Simulate ``loop`` following ``protocol``; returns a [`SimulationResult`][dipfit.simulation.SimulationResult].

    ``q0`` is the initial posture [rad] (default: the still posture the loop holds with the
    target at its centre). ``gains`` default to the loop's own. If ``protocol.offset`` is None the
    target is centred on the subject's standing head position
    ([`ClosedLoop.standing_target`][dipfit.controller.ClosedLoop.standing_target]).

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (body, controller, saturation).
    protocol : Protocol
        The target protocol ([`stepped`][dipfit.protocols.stepped],
        [`chirp`][dipfit.protocols.chirp]).
    gains : Gains or None, optional
        The controller's gains; None (default) takes the loop's own.
    q0 : array_like of shape (2,), optional
        Initial posture (theta_ankle, theta_hip) [rad].
    sample_rate : float, optional
        Output sampling rate [Hz], default ``SAMPLE_RATE`` (100 Hz).
    substeps : int, optional
        RK4 steps per output sample, default ``SUBSTEPS`` (3: a 3.3 ms step at 100 Hz).

    Returns
    -------
    SimulationResult
        Per-sample arrays in SI, cut at a fall (``fell``, ``message``).

    Raises
    ------
    ValueError
        If ``sample_rate`` is not positive or ``substeps`` is not a positive whole number.
    ProtocolError
        If a step of the protocol is shorter than the sampling interval.
    UsageError
        If ``loop`` is not a ClosedLoop or ``protocol`` not a Protocol.

    Examples
    --------
    Two steps of the paper's subject: in phase at 0.2 Hz, anti-phase at 0.6 Hz (relative phase
    [deg], the ankle's and the hip's peak-to-peak [deg]):

    >>> import dipfit as dp
    >>> loop = dp.ClosedLoop(dp.DIP(dp.Body.paper_subject()))
    >>> run = dp.simulate(loop, dp.stepped([0.2, 0.6], periods=6))
    >>> run.fell
    False
    >>> steps = run.steps()[["frequency_hz", "relative_phase_deg", "ankle_ptp_deg", "hip_ptp_deg"]]
    >>> steps.round({"relative_phase_deg": 0, "ankle_ptp_deg": 1, "hip_ptp_deg": 1})
       frequency_hz  relative_phase_deg  ankle_ptp_deg  hip_ptp_deg
    0           0.2                 3.0            4.6          4.6
    1           0.6               174.0            5.0         26.2
    """
    if not isinstance(loop, ClosedLoop):
        hint = {"Body": ": make one with dp.ClosedLoop(dp.DIP(body))",
                "DIP": ": make one with dp.ClosedLoop(dip)"}.get(type(loop).__name__, "")
        raise UsageError(f"simulate needs a ClosedLoop, got a {type(loop).__name__}{hint}")
    if not isinstance(protocol, Protocol):
        raise UsageError(f"simulate needs a Protocol (dp.stepped() or dp.chirp()), got a {type(protocol).__name__}")
    return Simulation(loop, protocol, gains=gains, q0=q0, sample_rate=sample_rate, substeps=substeps).run()


#: The files a stepped run writes ([`SimulationResult.save`][dipfit.simulation.SimulationResult.save],
#: ``dipfit simulate``).
STEPPED_FILES = ("trajectory.csv", "steps.csv", "summary.json", "steps.png", "timeseries.png")
#: The files a chirp writes; ``hysteresis.png`` too with the opposite chirp's run.
CHIRP_FILES = ("trajectory.csv", "summary.json", "chirp.png")


def simulation_files(result: SimulationResult, *, reverse: bool = False) -> tuple[str, ...]:
    """The files [`write_simulation_files`][dipfit.simulation.write_simulation_files] writes for
    ``result``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    reverse : bool, default False
        Whether the opposite chirp's run is given (``hysteresis.png``).

    Returns
    -------
    tuple of str
        ``STEPPED_FILES`` or ``CHIRP_FILES`` (with ``hysteresis.png`` for ``reverse``).
    """
    if not result.protocol.is_chirp:
        return STEPPED_FILES
    return (*CHIRP_FILES, "hysteresis.png") if reverse else CHIRP_FILES


def _check_savable(result: SimulationResult, reverse) -> None:
    """Refuse, in one line, a result without its loop or a ``reverse`` that is not the opposite chirp."""
    if result.loop is None:
        raise UsageError("this SimulationResult has no loop (it was not made by dp.simulate): its summary "
                         "records the loop's body, strategy and passive joints; simulate the run to save it")
    if reverse is None:
        return
    opposite = {"chirp-up": "chirp-down", "chirp-down": "chirp-up"}.get(result.protocol.kind)
    if callable(reverse) and opposite is not None:
        return  # a function that runs it: checked once it has
    if not isinstance(reverse, SimulationResult) or opposite is None or reverse.protocol.kind != opposite:
        got = reverse.protocol.kind if isinstance(reverse, SimulationResult) else type(reverse).__name__
        want = f"the {opposite} run on the same loop" if opposite else "none: it applies to chirps only"
        raise UsageError(f"reverse = {got}: for a {result.protocol.kind} run give {want}")


class _InProcess:
    """Figures drawn at once in this process (what ``dipfit._drawing.Figures(parallel=False)``
    does; that module imports this one, so it is not imported here)."""

    @staticmethod
    def draw(path, figure: str, /, *args, **options) -> None:
        from dipfit import plots

        plots.save(getattr(plots, figure)(*args, **options), path)


def _who(body) -> str:
    """Whose body a simulation is: "paper's subject" for the paper's, else the body in words."""
    from dipfit.anthropometrics import Body

    if body == Body.paper_subject():
        return "paper's subject"
    return f"{body.mass:.1f} kg, {body.height:.2f} m body"


def _run_words(saturation: bool, strategy: str, body, subject: str = "") -> str:
    """A run in words for the figures' titles: whose body (the subject's id where given), the
    saturation and, where it acts, the strategy."""
    strategies = {"takeover": "the hip takes over", "paper-clamp": "the ankle torque clamped (the paper's)",
                  "paper-hip": "the hip compensates (the paper's)", "none": ""}
    if not saturation:
        words = "without the saturation"  # no saturation: nothing for the hip to take over
    else:
        how = strategies.get(strategy, f"{strategy.replace('_', ' ')} strategy")
        words = "with the ankle saturation" + (f", {how}" if how else "")
    who = f"{subject} ({_who(body)})" if subject else _who(body)
    return f"{who}, {words}"


def write_simulation_files(result: SimulationResult, out: str | Path, *, reverse=None, figures=None,
                           subject: str = "") -> dict:
    """Write ``trajectory.csv``, ``steps.csv`` (stepped), ``summary.json`` and the figures of a run
    into ``out``: the one writer of ``dipfit simulate`` and
    [`SimulationResult.save`][dipfit.simulation.SimulationResult.save].

    ``out`` is written into directly: give it a staging folder
    ([`output_folder`][dipfit.io.outputs.output_folder]) for an all-or-nothing result, as ``save``
    and the command do. Each figure is handed to ``figures`` as soon as its data exists, so that a
    worker draws it while the tables are written (and the opposite chirp runs).

    Parameters
    ----------
    result : SimulationResult
        The run, with its ``loop`` (as [`simulate`][dipfit.simulation.simulate] gives it).
    out : str or Path
        An existing folder.
    reverse : SimulationResult or callable, optional
        For a chirp: the run in the opposite direction on the same loop, or a function of no
        arguments that returns it (called once the run's own figure and trajectory are handed
        out). It adds ``hysteresis.png`` (the Fig. 13 analogue) and the summary's hysteresis keys.
    figures : optional
        Where the figures are drawn: an object with ``draw(path, figure, *args, **options)``
        (``dipfit._drawing.Figures``, whose forked workers ``dipfit simulate`` starts before its
        imports; the caller closes it). Default: each drawn at once in this process. The files
        are the same.
    subject : str, optional
        The subject's id (a ``--subject`` file's ``id``), named in every figure's title beside
        the body; default none (the body in words alone).

    Returns
    -------
    dict
        The summary written to ``summary.json``: ``transition_frequency_hz`` (None if none),
        ``protocol``, ``saturation``, ``strategy`` (the strategy asked for, by name), ``passive``
        (the passive model's name and parameters), ``fell``, ``message``, ``cop_inside_bos``, the
        CoP range and base of support [m] and its name, the target's centre and amplitude [m], the
        gains (SI and normalised), the body; for a chirp ``chirp_duration_s`` [s] and, with
        ``reverse``, ``transition_up_hz``, ``transition_down_hz``, ``hysteresis_width_hz`` [Hz]
        and ``reverse_fell``; ``delay_s`` [s] for a loop with a sensorimotor delay.

    Raises
    ------
    UsageError
        If ``result`` has no loop, or ``reverse`` is not the opposite chirp.
    """
    from dipfit.analysis import chirp_transition, simulation_step_columns
    from dipfit.io.files import write_table
    from dipfit.metrics import hysteresis_width, relative_phase, transition_frequency

    _check_savable(result, reverse)
    out, figures = Path(out), figures or _InProcess()
    loop, protocol, body = result.loop, result.protocol.kind, result.loop.dip.body
    # The figure workers read a result's fields as data; the loop (CasADi functions) stays here.
    drawn = replace(result, loop=None)
    strategy = loop.to_dict()["strategy"].name  # the one asked for ("none" is the loop's with the saturation off)
    label = _run_words(result.saturation, strategy, body, subject) + (
        "" if loop.passive.linear else f", {loop.passive_name} passive joints") + (
        f", {1e3 * loop.delay:.4g} ms delay" if loop.delay else "")
    phase = abs(relative_phase(result.q[:, 0], result.q[:, 1]))  # |relative phase| [deg], for both figures
    if protocol == "stepped":
        figures.draw(out / "timeseries.png", "timeseries_figure", drawn,
                     title=f"(a) relative phase over time, stepped protocol, {label}", phase=phase,
                     toe_tip=body.foot.toe)
        steps = simulation_step_columns(result, phi=phase)
        transition = transition_frequency(steps["frequency_hz"], steps["relative_phase_deg"])
        figures.draw(out / "steps.png", "steps_figure", steps, title=f"(a) relative phase, {label}",
                     transition=transition)
        write_table(steps, out / "steps.csv")
    else:
        figures.draw(out / "chirp.png", "timeseries_figure", drawn, title=f"(a) relative phase, {protocol}, {label}",
                     phase=phase, toe_tip=body.foot.toe)
        transition = chirp_transition(result)
    write_table(result._columns(), out / "trajectory.csv")
    summary = {
        "transition_frequency_hz": transition,
        "protocol": protocol,
        "saturation": result.saturation,
        "strategy": strategy,
        "passive": loop.passive.describe(),
        "fell": result.fell,
        "message": result.message,
        "cop_inside_bos": result.cop_inside_bos(),
        "cop_min_m": float(result.cop.min()),
        "cop_max_m": float(result.cop.max()),
        "base_of_support_m": [result.heel, result.toe],
        "base_of_support": loop.bos_name,
        "target_centre_m": result.protocol.offset,
        "target_amplitude_m": result.protocol.amplitude,
        "gains": result.gains.to_dict(),
        "gains_normalised": result.gains.normalised(body),
        "body": body.to_dict(),
    }
    if loop.delay:  # a loop without delay writes the summary it always did
        summary["delay_s"] = loop.delay
    if result.protocol.is_chirp:
        if reverse is not None:
            reverse = reverse if isinstance(reverse, SimulationResult) else reverse()
            _check_savable(result, reverse)
            other = chirp_transition(reverse)
            up, down = (drawn, replace(reverse, loop=None))[:: 1 if protocol == "chirp-up" else -1]
            f_up, f_down = (transition, other) if protocol == "chirp-up" else (other, transition)
            figures.draw(out / "hysteresis.png", "hysteresis_figure", up, down, transitions=(f_up, f_down),
                         subject=f"{subject} ({_who(body)})" if subject else _who(body))
            summary.update({"transition_up_hz": f_up, "transition_down_hz": f_down,
                            "hysteresis_width_hz": hysteresis_width(f_up, f_down)})
        summary["chirp_duration_s"] = result.protocol.duration
        if reverse is not None:
            summary["reverse_fell"] = reverse.fell
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
