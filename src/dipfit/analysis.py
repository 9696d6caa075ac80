"""The analysis of a record, as the paper's section II analyses its subjects.

- [`simulation_steps`][dipfit.analysis.simulation_steps]: the per-step table (``steps.csv``
  columns) of a stepped simulation;
- [`chirp_transition`][dipfit.analysis.chirp_transition]: where a chirp's coordination crosses
  90 deg;
- [`analyze`][dipfit.analysis.analyze]: a subject's trial, per step, with joint torques by inverse
  dynamics of the subject's own body and the centre of pressure they imply (eq. 1): an
  [`Analysis`][dipfit.analysis.Analysis].

``SimulationResult.steps()`` and ``Trial.steps()`` return the same tables. The functions read
their argument's fields, not its class: a run is anything with a ``SteppedRun``'s fields (a
``SimulationResult`` has them), a trial anything with a ``Recording``'s (a ``Trial``), so that
this module imports neither the simulation nor the trial format, which call it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from dipfit.errors import DataError
from dipfit.metrics import (
    STEP_COLUMNS,
    analytic_signal,
    butterworth,
    moving_phase_columns,
    relative_phase,
    step_columns,
    step_metrics,
    sweep_transitions,
    transition_frequency,
)

if TYPE_CHECKING:
    from pathlib import Path

    import pandas as pd

    from dipfit.anthropometrics import Body

__all__ = ["DERIVATIVE_CUTOFF_HZ", "Analysis", "analyze", "chirp_transition", "simulation_step_columns",
           "simulation_steps"]

#: Low-pass cutoff [Hz] of the angles before they are differentiated for the inverse dynamics:
#: about four times the paper's highest target frequency (0.65 Hz). A 6 Hz motion-capture filter
#: leaves 0.1 deg of marker noise amplified (2 pi 6 Hz)^2-fold in the accelerations, which
#: doubles the torque amplitudes of the shipped reference subject; at 2.5 Hz they are 0-19 %
#: above the generating model's (noise still widens the per-period extremes).
DERIVATIVE_CUTOFF_HZ = 2.5


class SteppedRun(Protocol):
    """What the per-step analysis reads of a run, per output sample, SI units (the fields of
    ``dipfit.simulation.SimulationResult``)."""

    time: np.ndarray
    """Sample times (N,) [s]."""
    q: np.ndarray
    """Joint angles (N, 2): theta_ankle, theta_hip [rad]."""
    tau: np.ndarray
    """Joint torques (N, 2) [N m]."""
    cop: np.ndarray
    """Centre of pressure (N,) [m from the ankle]."""
    step: np.ndarray
    """Step label (step frequency [Hz]) of each sample."""
    phase: np.ndarray
    """Target phase (N,) [rad]."""
    frequency: np.ndarray
    """Target frequency at each sample (N,) [Hz]."""

    @property
    def fell(self) -> bool:
        """Whether the run fell (its last step is then left out)."""
        ...


class Recording(Protocol):
    """What [`analyze`][dipfit.analysis.analyze] reads of a trial (the fields of
    ``dipfit.io.trial.Trial``)."""

    path: Path
    """The trial's file (named in messages and titles)."""
    data: pd.DataFrame
    """The samples: time_s, frequency_hz, target_m, ankle_rad, hip_rad [SI]."""
    body: Body
    """The subject's body."""
    sampling_rate: float
    """Samples per second [Hz]."""


def simulation_steps(result: SteppedRun) -> pd.DataFrame:
    """Per-step metrics (``steps.csv`` columns) of a stepped
    [`SimulationResult`][dipfit.simulation.SimulationResult].

    Parameters
    ----------
    result : SimulationResult
        A run of a stepped protocol (or anything with its fields: ``SteppedRun``).

    Returns
    -------
    pandas.DataFrame
        A row per step. After a fall the step in which the body fell is left out: its numbers
        describe the fall, not a coordination mode.
    """
    import pandas as pd

    columns = simulation_step_columns(result)
    return pd.DataFrame(columns, columns=list(columns) or list(STEP_COLUMNS))


def simulation_step_columns(result: SteppedRun, *, phi=None) -> dict[str, np.ndarray]:
    """[`simulation_steps`][dipfit.analysis.simulation_steps] as a dict of ``STEP_COLUMNS`` arrays,
    without pandas (the command line writes and draws them so).

    Parameters
    ----------
    result : SteppedRun
        A run of a stepped protocol (a SimulationResult, or anything with its fields).
    phi : array (N,), optional
        The run's |relative phase| [deg] where the caller has it already (else computed).

    Returns
    -------
    dict of str to ndarray
        ``STEP_COLUMNS`` -> one value per step; after a fall the step of the fall is left out.
    """
    kept = slice(None)
    if result.fell:
        # Only the steps completed before the fall are analysed: the samples of the fall (a
        # diverged run's last one reached 1e4 deg) would enter every earlier step's Hilbert phase
        # through the record's mean and the transform's long tails (measured: 88 deg reported at
        # 0.10 Hz for a run whose angles there were in phase).
        before = np.flatnonzero(result.step != result.step[-1])
        if not before.size:  # it fell in its first step: no step to analyse
            return {name: np.array([]) for name in STEP_COLUMNS}
        kept, phi = slice(0, int(before[-1]) + 1), None
    steps = step_columns(result.time[kept], result.q[kept, 0], result.q[kept, 1], result.step[kept],
                          result.phase[kept], ankle_torque=result.tau[kept, 0], hip_torque=result.tau[kept, 1],
                          cop=result.cop[kept], phi=phi)
    return steps


def chirp_transition(result: SteppedRun) -> float | None:
    """First 90 deg crossing of the 20 s moving mean of |relative phase| of a chirp.

    Parameters
    ----------
    result : SimulationResult
        A run of a chirp protocol (its ``time``, ``q`` and ``frequency`` are read).

    Returns
    -------
    float or None
        The target frequency at the crossing [Hz]; None if the coordination never crosses.
    """
    phi = np.abs(relative_phase(result.q[:, 0], result.q[:, 1]))
    window = moving_phase_columns(result.time, phi, result.frequency)
    return transition_frequency(window["frequency_hz"], window["phase_deg"])


@dataclass
class Analysis:
    """A trial analysed as the paper's section II.

    Attributes
    ----------
    steps : pandas.DataFrame
        A row per step, the ``steps.csv`` columns (torques by inverse dynamics, the implied CoP).
    samples : pandas.DataFrame
        The trial's samples with ``ankle_torque_nm``, ``hip_torque_nm`` [N m] and
        ``cop_implied_m`` [m from the ankle] added.
    transition_frequency : float or None
        Where the per-step relative phase crosses 90 deg [Hz] (on the first sweep up).
    transitions : dict
        Where a trial whose frequencies come back (an up-then-down sweep) crosses 90 deg on
        the way ``"up"`` and on the way ``"down"`` [Hz, None where it does not]: the
        hysteresis; empty for a trial whose steps each have their own frequency.
    title : str
        Title of the relative-phase panel of [`plot`][dipfit.analysis.Analysis.plot] (default
        ``""``: the plot's own).
    """

    steps: pd.DataFrame
    samples: pd.DataFrame
    transition_frequency: float | None
    title: str = ""
    transitions: dict = field(default_factory=dict)

    def plot(self) -> np.ndarray:
        """The Fig. 2 analogue (relative phase, joint amplitudes, torque amplitudes per step).

        Returns
        -------
        numpy.ndarray of matplotlib.axes.Axes (3,)
            The figure's axes: relative phase, peak-to-peak angles, torque amplitudes.
        """
        from dipfit.plots import steps_figure

        fig = steps_figure(self.steps, title=self.title, transition=self.transition_frequency)
        return np.array(fig.axes)

    def __repr__(self) -> str:
        def shown(value):
            return "none" if value is None else f"{value:.3f} Hz"

        if self.transitions:
            return (f"Analysis({len(self.steps)} steps, transition {shown(self.transitions.get('up'))} up, "
                    f"{shown(self.transitions.get('down'))} down)")
        return f"Analysis({len(self.steps)} steps, transition {shown(self.transition_frequency)})"


def analyze(trial: Recording) -> Analysis:
    """Section II's analysis of a trial: per-step metrics with torques by inverse dynamics.

    Parameters
    ----------
    trial : Trial
        A subject's trial ([`read_trial`][dipfit.io.trial.read_trial]; its ``path``, ``data``,
        ``body`` and ``sampling_rate`` are read).

    Returns
    -------
    Analysis
        Velocities and accelerations come from central differences of the angles low-passed at
        ``DERIVATIVE_CUTOFF_HZ`` (zero-phase 4th-order Butterworth); the angles themselves are
        used as they are for the phase and amplitudes. Torques: the subject's DIP inverse
        dynamics; the CoP those torques imply: eq. (1).

    Raises
    ------
    DataError
        If the trial is sampled below 4 ``DERIVATIVE_CUTOFF_HZ`` (10 Hz).
    """
    from dipfit.model import DIP

    if not trial.sampling_rate >= 4 * DERIVATIVE_CUTOFF_HZ:  # the cutoff at most half the Nyquist frequency
        raise DataError(f"{trial.path}: sampled at {trial.sampling_rate:g} Hz; the analysis low-passes the angles at "
                        f"{DERIVATIVE_CUTOFF_HZ:g} Hz before differentiating them and needs at least "
                        f"{4 * DERIVATIVE_CUTOFF_HZ:g} Hz: record at a higher rate (motion capture: 100 Hz)")
    dip = DIP(trial.body)
    data = trial.data
    q = data[["ankle_rad", "hip_rad"]].to_numpy()
    dt = 1.0 / trial.sampling_rate
    smooth = butterworth(q, DERIVATIVE_CUTOFF_HZ, trial.sampling_rate)
    dq = np.gradient(smooth, dt, axis=0)
    ddq = np.gradient(dq, dt, axis=0)
    tau = dip.inverse_dynamics(smooth, dq, ddq)
    cop = dip.center_of_pressure(smooth, dq, tau)  # the torques give back ddq: eq. (1) at them
    target = data.target_m.to_numpy()
    phase = np.unwrap(np.angle(analytic_signal(target - target.mean())))
    steps = step_metrics(data.time_s.to_numpy(), q[:, 0], q[:, 1], data.frequency_hz.to_numpy(), phase,
                         ankle_torque=tau[:, 0], hip_torque=tau[:, 1], cop=cop)
    samples = data.assign(ankle_torque_nm=tau[:, 0], hip_torque_nm=tau[:, 1], cop_implied_m=cop)
    transition = transition_frequency(steps.frequency_hz, steps.relative_phase_deg)
    transitions = sweep_transitions(steps) if "direction" in steps.columns else {}
    # The subject's id where the trial knows it (a trial file's sidecar), so every figure says whose it is.
    describe = getattr(trial, "summary", None)
    subject = describe().get("subject", "") if callable(describe) else ""
    who = f"{subject}, " if subject else ""
    return Analysis(steps, samples, transition, title=f"(a) relative phase, {who}{trial.path.name}",
                    transitions=transitions)
