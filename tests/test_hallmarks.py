"""The hallmark estimators of dipfit.metrics, where the answer is known.

1. A linear Ornstein-Uhlenbeck relative phase, d psi = -k psi dt + sqrt(Q) dW about a mode: its
   stationary variance is Q / (2 k); the mean of psi over a window of length T (a cycle) has the
   variance Q / (2 k) 2 (k T - 1 + exp(-k T)) / (k T)^2; the mean deviation from psi0 is
   psi0 exp(-k t).
2. The noisy HKB model (Haken, Kelso & Bunz 1985, Biol Cybern 51:347; Schoener, Haken & Kelso
   1986, Biol Cybern 53:247): d phi = (-a sin phi - 2 b sin 2 phi) dt + sqrt(Q) dW. About
   anti-phase, phi = pi + psi: sin(pi + psi) = -sin psi and sin(2 pi + 2 psi) = sin 2 psi, so
   d psi = (a sin psi - 2 b sin 2 psi) dt = -(4 b - a) psi dt + (8 b / 3 - a / 6) psi^3 dt + ...:
   anti-phase is stable for b / a > 1/4 with the local stiffness lambda = 4 b - a, which vanishes at
   the bifurcation. So its relaxation time 1 / (4 b - a) diverges (critical slowing down) and its
   variance Q / (2 (4 b - a)) grows (critical fluctuations) as b / a falls to 1/4; in-phase keeps
   lambda = a + 4 b. Below 1/4 only in-phase persists. The cubic term (positive: the pitchfork is
   subcritical) corrects the variance by about 3 (8 b / 3 - a / 6) Var / lambda, kept below 1 %
   here by the noise levels chosen.

Each estimator's calibration is checked over many independent trials or ensembles, its standard
error asserted below a third of the tolerance.
"""

import math

import numpy as np
import pytest

from dipfit.errors import DataError
from dipfit.metrics import (
    cycle_phases,
    persistence,
    phase_fluctuations,
    relative_phase,
    relaxation_time,
    switching_time,
)

DT = 0.01  # s


def ou_paths(rng, k, q, n_steps, trials, psi0=None, dt=DT):
    """Exact samples of d psi = -k psi dt + sqrt(q) dW every ``dt`` [rad], (trials, n_steps)."""
    from scipy.signal import lfilter

    a = math.exp(-k * dt)
    sd = math.sqrt(q / (2 * k) * (1 - a * a))
    start = rng.standard_normal(trials) * math.sqrt(q / (2 * k)) if psi0 is None else np.full(trials, psi0)
    kicks = sd * rng.standard_normal((trials, n_steps - 1))
    rest = lfilter([1.0], [1.0, -a], kicks, axis=1, zi=(a * start)[:, None])[0]
    return np.hstack([start[:, None], rest])


def hkb_paths(rng, a, b, q, phi0, n_steps, trials, dt=0.005, every=2):
    """Euler-Maruyama of the noisy HKB model (dt 5 ms, variance bias about lambda dt / 2 < 0.3 %),
    recorded every ``every`` steps (DT); ``b`` a number or a function of time [1/s]."""
    phi = np.full(trials, float(phi0))
    out = np.empty((trials, n_steps))
    sq = math.sqrt(q * dt)
    for i in range(n_steps * every):
        if i % every == 0:
            out[:, i // every] = phi
        b_now = b(i * dt) if callable(b) else b
        phi = phi + (-a * np.sin(phi) - 2 * b_now * np.sin(2 * phi)) * dt + sq * rng.standard_normal(trials)
    return out


def window_variance(k, q, period):
    x = k * period
    return q / (2 * k) * 2 * (x - 1 + math.exp(-x)) / x**2


def fluctuations_of(paths_rad, period, centre_deg=180.0, dt=DT):
    """phase_fluctuations of relative phases ``centre + psi`` with cycles of ``period`` s."""
    n = paths_rad.shape[1]
    time = np.arange(n) * dt
    phase = 2 * np.pi * time / period
    labels = np.full(n, 1.0 / period)
    sds = []
    for psi in paths_rad:
        phi = np.degrees(np.angle(np.exp(1j * (np.radians(centre_deg) + psi))))
        sds.append(phase_fluctuations(time, phi, phase, labels, skip=1)["sd_deg"][0])
    return np.array(sds)


def test_per_cycle_sd_of_an_ornstein_uhlenbeck_phase_is_the_window_means():
    """Anti-phase with SD 8 deg (the values cross +-180 deg: the estimator must not fold them):
    the per-cycle SD's square is the window-mean variance within 3 % (SE below 1 %). Sampled every
    50 ms (k dt = 0.1): a cycle's mean of 40 samples is its integral's to (k dt)^2 / 12 < 0.1 %."""
    rng = np.random.default_rng(1)
    k, period, dt = 2.0, 2.0, 0.05
    q = 2 * k * np.radians(8.0) ** 2
    paths = ou_paths(rng, k, q, n_steps=int(800 * period / dt), trials=40, dt=dt)
    ratio = (np.radians(fluctuations_of(paths, period, dt=dt)) ** 2) / window_variance(k, q, period)
    mean, se = ratio.mean(), ratio.std(ddof=1) / math.sqrt(ratio.size)
    assert se < 0.03 / 3
    assert abs(mean - 1) < 0.03, (mean, se)


def test_per_cycle_sd_from_joint_angles_through_the_hilbert_phase():
    """Ankle and hip sinusoids at 0.5 Hz whose relative phase is 180 deg plus a slow OU
    fluctuation (k = 0.5 1/s, SD 10 deg): relative_phase and the per-cycle SD recover the
    window-mean SD within 5 % (the Hilbert phase of a phase-modulated sinusoid is its phase to
    the order of the modulation's bandwidth over the carrier's)."""
    rng = np.random.default_rng(2)
    k, f = 0.5, 0.5
    q = 2 * k * np.radians(10.0) ** 2
    n = int(600 / DT)
    time = np.arange(n) * DT
    phase = 2 * np.pi * f * time
    ratios = []
    for psi in ou_paths(rng, k, q, n, trials=64):
        ankle, hip = np.sin(phase), np.sin(phase + np.pi + psi)
        phi = relative_phase(0.05 * ankle, 0.05 * hip)
        sd = phase_fluctuations(time, phi, phase, np.full(n, f))["sd_deg"][0]
        ratios.append(np.radians(sd) ** 2 / window_variance(k, q, 1 / f))
    ratios = np.array(ratios)
    mean, se = ratios.mean(), ratios.std(ddof=1) / math.sqrt(ratios.size)
    assert se < 0.05 / 3
    assert abs(mean - 1) < 0.05, (mean, se)


def test_relaxation_time_of_an_ornstein_uhlenbeck_deviation_is_one_over_k():
    """Ensembles of 200 OU trials from psi0 = 10 SD: the fitted time of the ensemble mean is
    1/k over 30 ensembles within 3 % (SE below 1 %)."""
    rng = np.random.default_rng(3)
    k, q = 0.8, 2 * 0.8 * 0.015**2
    n = int(4 / k / DT)
    time = np.arange(n) * DT
    taus = [relaxation_time(time, ou_paths(rng, k, q, n, 200, psi0=0.15), start=0.0).time for _ in range(30)]
    taus = np.array(taus) * k
    mean, se = taus.mean(), taus.std(ddof=1) / math.sqrt(taus.size)
    assert se < 0.03 / 3
    assert abs(mean - 1) < 0.03, (mean, se)


@pytest.mark.parametrize("ratio", [0.5, pytest.param(0.4, marks=pytest.mark.slow), 0.3])
def test_hkb_critical_slowing_down_and_fluctuations_follow_the_linearisation(ratio):
    """Noisy HKB started 0.05 rad off anti-phase: the relaxation time is 1 / (4 b - a) (noise SD
    0.005 rad; 12 ensembles of 100 trials) and the per-cycle variance the OU window variance of
    lambda = 4 b - a (noise SD 0.02 rad: the cubic term's correction 3 c3 Var / lambda < 1 %), both
    within 5 %, growing five-fold from b/a = 0.5 to 0.3 as the bifurcation (b/a = 1/4) nears."""
    rng = np.random.default_rng(int(ratio * 100))
    a = 1.0
    b = ratio * a
    lam = 4 * b - a
    n = int(3 / lam / DT)
    time = np.arange(n) * DT
    paths = hkb_paths(rng, a, b, 2 * lam * 0.005**2, np.pi + 0.05, n, 12 * 100)
    taus = np.array([relaxation_time(time, group - np.pi, start=0.0).time * lam
                     for group in paths.reshape(12, 100, n)])
    assert taus.std(ddof=1) / math.sqrt(taus.size) < 0.05 / 3
    assert abs(taus.mean() - 1) < 0.05, taus.mean()
    q = 2 * lam * 0.02**2
    period, every = 1.0, 10  # recorded every 50 ms
    paths = hkb_paths(rng, a, b, q, np.pi, int(max(400, 60 / lam) * period / 0.05), 128, every=every)
    variance = np.radians(fluctuations_of(paths - np.pi, period, dt=0.05)) ** 2 / window_variance(lam, q, period)
    assert variance.std(ddof=1) / math.sqrt(variance.size) < 0.05 / 3
    assert abs(variance.mean() - 1) < 0.05, variance.mean()


def test_hkb_multistability_both_modes_persist_above_the_bifurcation_only():
    """b/a = 0.5: started in either mode, every trial stays (bistable); b/a = 0.15: anti-phase
    gives way in every trial, in-phase stays (monostable)."""
    rng = np.random.default_rng(5)
    n = int(60 / DT)
    time = np.arange(n) * DT
    phase = 2 * np.pi * time  # 1 s "cycles"
    q = 0.02
    for ratio, expected in [(0.5, (1.0, 1.0)), (0.15, (1.0, 0.0))]:
        for start, want in zip((0.0, 180.0), expected, strict=True):
            paths = hkb_paths(rng, 1.0, ratio, q, np.radians(start), n, 40)
            values = np.array([np.abs(cycle_phases(time, np.degrees(np.angle(np.exp(1j * p))), phase)["phase_deg"])
                               for p in paths])
            assert persistence(values, start).mean() == want, (ratio, start)


def test_switching_time_of_a_known_switch():
    """|phi| = 90 + 90 tanh((t - t_s) / w) with noise: the 90 deg crossing is t_s, the 45-135 deg
    duration 2 w atanh(1/2); within 2 % of w over 50 noisy records; the frequency at the crossing
    is read off the given sweep."""
    rng = np.random.default_rng(6)
    time = np.arange(0, 100, 0.1)
    t_s, w = 61.3, 4.0
    times, durations = [], []
    for _ in range(50):
        y = np.clip(90 + 90 * np.tanh((time - t_s) / w) + 3 * rng.standard_normal(time.size), 0, 180)
        s = switching_time(time, y, 0.1 + 0.009 * time, smooth_s=2.0)
        times.append(s.time)
        durations.append(s.duration)
    assert abs(np.mean(times) - t_s) < 0.02 * w
    assert abs(np.mean(durations) - 2 * w * math.atanh(0.5)) < 0.05 * w
    assert s.frequency == pytest.approx(0.1 + 0.009 * s.time)
    down = switching_time(time, 180 - 90 - 90 * np.tanh((time - t_s) / w))
    assert down.time == pytest.approx(t_s, abs=0.01)
    assert down.duration == pytest.approx(2 * w * math.atanh(0.5), rel=0.01)
    assert switching_time(time, np.full(time.size, 10.0)).time is None


def test_hkb_switch_lags_the_bifurcation_more_on_a_faster_sweep():
    """b/a swept down from 0.5 through 1/4 at three rates: the switch from anti-phase comes after
    the bifurcation, and the faster the sweep the further past it in b/a (a delayed bifurcation:
    the anti-phase mode's stiffness 4 b - a must turn negative for long enough to carry psi out)."""
    rng = np.random.default_rng(7)
    lags = []
    for duration in (20.0, 40.0, 80.0):
        rate = 0.5 / duration  # b/a per second, from 0.5 to 0

        def b(t, rate=rate):
            return max(0.0, 0.5 - rate * t)

        n = int((duration + 15) / DT)  # then 15 s at b = 0, where anti-phase repels at rate a
        time = np.arange(n) * DT
        paths = hkb_paths(rng, 1.0, b, 1e-4, np.pi, n, 60)
        switched = [switching_time(time, np.abs(np.degrees(np.angle(np.exp(1j * p)))), smooth_s=0.2).time
                    for p in paths]
        assert all(t is not None for t in switched)
        b_at = 0.5 - rate * np.array(switched)  # below 0 past the sweep's end
        assert np.all(b_at < 0.25)
        lags.append(0.25 - b_at.mean())
    assert lags[0] > lags[1] > lags[2] > 0, lags


def test_bad_input_is_refused_in_one_line():
    t = np.arange(10.0)
    for call, words in [
        (lambda: cycle_phases(t, t, t[:5]), "samples"),
        (lambda: cycle_phases(t, t, -t), "decreases"),
        (lambda: phase_fluctuations(t, t, t, t[:3]), "samples"),
        (lambda: relaxation_time(t, np.ones(5), start=0.0), "shape"),
        (lambda: relaxation_time(t, np.ones(10), start=9.5), "at least 3"),
        (lambda: switching_time(t, t, band=100), "band"),
        (lambda: persistence(np.ones(3), 200.0), "start"),
    ]:
        with pytest.raises(DataError, match=words) as info:
            call()
        assert "\n" not in str(info.value)
