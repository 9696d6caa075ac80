"""Standard errors that stay calibrated when the measured angles are low-passed (coloured noise),
and when the model bends over the interval they claim (the profile check).

Checked on problems whose answer is known: a linear least-squares fit of slow sensitivities
(the motion's time scale, like the gains' sensitivities) to data with noise low-passed as motion
capture is, where over many seeds the z-scores (estimate - truth) / standard error must have
unit RMS; and an exponential relaxation, whose cost in its rate is not quadratic and whose exact
profile is known.
"""

import numpy as np
import pytest
from scipy.signal import butter, freqz

from dipfit.fitting.statistics import (
    MAX_PROFILE_WIDENING,
    PROFILE_PROBES,
    bound_coupling,
    covariance,
    effective_noise_variance,
    profile_check,
)
from dipfit.metrics import butterworth

RATE = 100.0
DT = 1.0 / RATE


def slow_jacobian(n: int) -> np.ndarray:
    """Rows sample-major (ankle, hip per sample), 4 unknowns acting at 0.2-0.6 Hz."""
    t = np.arange(n) * DT
    columns = [np.sin(2 * np.pi * 0.2 * t), np.cos(2 * np.pi * 0.35 * t), np.sin(2 * np.pi * 0.6 * t), t / t[-1]]
    jac = np.zeros((2 * n, 4))
    jac[0::2, :2] = np.column_stack(columns[:2])
    jac[1::2, 1:] = np.column_stack(columns[1:])  # the hip channel shares one unknown with the ankle
    return jac


def fit_once(seed: int, cutoff: float | None, coloured_se: bool, n: int = 3000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    jac, truth = slow_jacobian(n), np.array([0.02, -0.01, 0.015, 0.005])
    noise = rng.normal(0, [np.radians(0.1), np.radians(0.3)], size=(n, 2))  # hip noisier
    if cutoff is not None:
        noise = np.column_stack([butterworth(noise[:, j], cutoff, RATE) for j in range(2)])
    y = jac @ truth + noise.ravel()
    estimate, *_ = np.linalg.lstsq(jac, y, rcond=None)
    residual = jac @ estimate - y
    weights = None
    if coloured_se:
        weights = np.empty(residual.size)
        for j in range(2):
            weights[j::2] = effective_noise_variance(residual[j::2], dt=DT)[0]
    cov, _, _ = covariance(jac, residual, np.ones(4, bool), noise_variance=weights)
    return (estimate - truth) / np.sqrt(np.diag(cov))


@pytest.mark.parametrize("cutoff", [None, 6.0, 10.0])
def test_standard_errors_are_calibrated_over_seeds_for_white_and_low_passed_noise(cutoff):
    z = np.array([fit_once(seed, cutoff, coloured_se=True) for seed in range(200)])
    rms = np.sqrt(np.mean(z**2))
    # 800 z-scores: the RMS of unit normals lies within 1 +- 0.08 (4 standard errors of it).
    assert 0.85 < rms < 1.15, rms
    assert np.mean(np.abs(z) < 1.96) == pytest.approx(0.95, abs=0.04)


def test_the_white_noise_formula_understates_them_for_low_passed_angles():
    # The defect the coloured correction removes: 6 Hz at 100 Hz, z RMS about sqrt(50 / 6).
    z = np.array([fit_once(seed, 6.0, coloured_se=False) for seed in range(100)])
    assert np.sqrt(np.mean(z**2)) > 2.0


@pytest.mark.parametrize("cutoff", [5.0, 6.0, 8.0, 12.0])
def test_the_colouring_factor_is_the_filters_noise_bandwidth(cutoff):
    # Independent derivation: white noise through the zero-phase filter |H|^2 (filtfilt squares
    # the response) has its variance reduced by mean(|H|^4) over 0..Nyquist while its density
    # at low frequency is kept, so the factor is 1 / mean(|H|^4).
    b, a = butter(4, cutoff / (RATE / 2))
    _, h = freqz(b, a, worN=8192)
    expected = 1.0 / np.mean(np.abs(h) ** 4)
    rng = np.random.default_rng(int(cutoff))
    factors = [effective_noise_variance(butterworth(rng.normal(size=6000), cutoff, RATE), dt=DT)[1]
               for _ in range(20)]
    assert np.median(factors) == pytest.approx(expected, rel=0.1)


def test_white_noise_is_not_inflated():
    rng = np.random.default_rng(5)
    factors = [effective_noise_variance(rng.normal(size=3000), dt=DT)[1] for _ in range(50)]
    assert np.median(factors) < 1.15


# -- the profile check: is the cost quadratic where the interval lies? -------------------------
# A problem whose answer is known: a relaxation y = a exp(-k t) (a joint released from a lean,
# say), 20 samples over 1 s. Its response bends with k, the more the faster the decay: the cost
# is steeper on the side of slow decays and flatter on the side of fast ones, where the samples
# see less and less of the motion.
DECAY_TIME = np.linspace(0.05, 1.0, 20)


def decay(a, k):
    """Model values (n, M) for amplitudes a and rates k (M each)."""
    return np.atleast_1d(a)[None, :] * np.exp(-np.outer(DECAY_TIME, np.atleast_1d(k)))


def fit_rate(y, rate, *, amplitude=None):
    """Least squares of the rate (and the amplitude unless given) by Gauss-Newton; the
    estimate, the residual, the Jacobian and the standard errors."""
    p = np.array([1.0 if amplitude is None else amplitude, rate])
    free = [0, 1] if amplitude is None else [1]
    for _ in range(50):
        e = np.exp(-p[1] * DECAY_TIME)
        jac = np.column_stack([e, -p[0] * DECAY_TIME * e])[:, free]
        step = np.linalg.lstsq(jac, p[0] * e - y, rcond=None)[0]
        p[free] -= step
        if np.all(np.abs(step) < 1e-12 * np.abs(p[free])):
            break
    e = np.exp(-p[1] * DECAY_TIME)
    jac = np.column_stack([e, -p[0] * DECAY_TIME * e])[:, free]
    residual = p[0] * e - y
    cov, _, _ = covariance(jac, residual, np.ones(len(free), bool))
    return p, residual, jac, np.sqrt(np.diag(cov))


def test_a_linear_model_passes_the_profile_check_unchanged():
    rng = np.random.default_rng(3)
    jac = slow_jacobian(2000)
    residual = rng.normal(0, np.radians(0.1), jac.shape[0])
    residual -= jac @ np.linalg.lstsq(jac, residual, rcond=None)[0]  # a least-squares optimum
    se = np.sqrt(np.diag(covariance(jac, residual, np.ones(4, bool))[0]))
    widening, nonlinear, ratio = profile_check(lambda d: residual[:, None] + jac @ d, jac, residual, se,
                                               np.ones(4, bool))
    # A linear model's cost is exactly its quadratic: every ratio 1, nothing widened or flagged.
    np.testing.assert_allclose(ratio, 1.0, atol=1e-8)
    np.testing.assert_allclose(widening, 1.0)
    assert not nonlinear.any()


def test_a_side_where_the_model_cannot_be_run_counts_as_steep():
    jac = slow_jacobian(500)
    residual = np.zeros(jac.shape[0])

    def residual_of(delta):  # the model "falls" for any decrease of the first unknown
        out = residual[:, None] + jac @ delta
        out[:, delta[0] < 0] = np.nan
        return out

    widening, nonlinear, ratio = profile_check(residual_of, jac, residual, np.full(4, 0.1), np.eye(4, dtype=bool)[0])
    assert np.all(np.isinf(ratio[0, 0::2])) and np.allclose(ratio[0, 1::2], 1.0)
    assert widening[0] == 1.0 and not nonlinear[0]


@pytest.mark.parametrize("seed", range(6))
def test_the_reoptimised_profile_is_the_exact_one_where_the_quadratic_line_is_not(seed):
    # Independent derivation as below: the exact profile of the cost in the rate k, the amplitude
    # re-optimised by linear least squares. With the probe's own Jacobian the check's cost at each
    # probe is that profile (to the Gauss-Newton step's second-order error); along the estimate's
    # quadratic line, with its Jacobian, it is higher wherever the model bends.
    y = decay(1.0, 6.0)[:, 0] + np.random.default_rng(seed).normal(0, 0.1, DECAY_TIME.size)
    (a, k), residual, jac, se = fit_rate(y, 6.0)

    def residual_of(delta):
        return decay(a + delta[0], k + delta[1]) - y[:, None]

    def profile(rate):
        e = np.exp(-rate * DECAY_TIME)
        return np.sum((e @ y / (e @ e) * e - y) ** 2) - residual @ residual

    per_se2 = se[1] ** 2 / np.linalg.inv(jac.T @ jac)[1, 1]
    exact = np.array([profile(k + t * se[1]) / (t**2 * per_se2) for c in PROFILE_PROBES for t in (-c, c)])
    _, _, reoptimised = profile_check(residual_of, jac, residual, se, np.array([False, True]))
    _, _, chord = profile_check(residual_of, jac, residual, se, np.array([False, True]), reoptimisations=0)
    np.testing.assert_allclose(reoptimised[1], exact, rtol=0.02)
    assert np.max(np.abs(chord[1] - exact) / exact) > 5 * np.max(np.abs(reoptimised[1] - exact) / exact)


def test_a_profile_that_falls_back_towards_another_solution_is_not_identifiable():
    # The cost of a linear model, but with a second solution 4 standard errors above the first in
    # the first unknown: there its residuals shrink to a fifth. The rise at 4 standard errors is
    # then below that at 2 (a fall towards the other solution): not unimodal, flagged.
    rng = np.random.default_rng(5)
    jac = slow_jacobian(2000)
    residual = rng.normal(0, np.radians(0.1), jac.shape[0])
    residual -= jac @ np.linalg.lstsq(jac, residual, rcond=None)[0]
    se = np.sqrt(np.diag(covariance(jac, residual, np.ones(4, bool))[0]))

    def residual_of(delta):
        shrink = 1 - 0.8 * np.exp(-(((delta[0] - 4 * se[0]) / (0.7 * se[0])) ** 2))
        return (residual[:, None] + jac @ delta) * shrink

    widening, nonlinear, ratio = profile_check(residual_of, jac, residual, se, np.eye(4, dtype=bool)[0])
    assert ratio[0, 3] * 16 < ratio[0, 1] * 4  # the fall: the rise at +4 below that at +2
    assert nonlinear[0] and np.isinf(widening[0])
    widening, nonlinear, _ = profile_check(lambda d: residual[:, None] + jac @ d, jac, residual, se,
                                           np.eye(4, dtype=bool)[0])
    assert not nonlinear[0]  # the same model without the second solution passes


@pytest.mark.parametrize("seed", range(6))
def test_the_widened_interval_follows_the_exact_profile_of_a_decay_rate(seed):
    # Independent derivation: for a fixed rate k the best amplitude is linear least squares,
    # a(k) = e.y / e.e with e = exp(-k t), so the exact profile of the cost in k is known and
    # its interval at level c (where the rise reaches c^2 times the quadratic's per standard
    # error) is found by root finding. The check's half-width lies between the quadratic's and
    # the exact one, and closes most of the gap.
    from scipy.optimize import brentq

    y = decay(1.0, 6.0)[:, 0] + np.random.default_rng(seed).normal(0, 0.1, DECAY_TIME.size)
    (a, k), residual, jac, se = fit_rate(y, 6.0)

    def residual_of(delta):
        return decay(a + delta[0], k + delta[1]) - y[:, None]

    widening, nonlinear, _ = profile_check(residual_of, jac, residual, se, np.array([False, True]))
    per_se2 = se[1] ** 2 / np.linalg.inv(jac.T @ jac)[1, 1]  # the quadratic's rise per SE^2

    def profile(rate):
        e = np.exp(-rate * DECAY_TIME)
        return np.sum((e @ y / (e @ e) * e - y) ** 2) - residual @ residual

    exact = max(brentq(lambda t, c=c, side=side: profile(k + side * t * se[1]) - c**2 * per_se2, 1e-9, 50.0) / c
                for c in PROFILE_PROBES for side in (-1, 1))
    assert exact > 1.2  # the quadratic misses the interval by more than a fifth here
    if nonlinear[1]:
        assert exact > MAX_PROFILE_WIDENING * 0.9  # flagged: the interval is about twice or more
    else:
        assert 1 + 0.7 * (exact - 1) <= widening[1] <= 1.02 * exact


def test_the_widened_standard_errors_remove_the_heavy_tail_of_a_bent_model():
    # Over noise seeds, z = (k - truth) / se has a heavier tail than a normal's with the
    # quadratic's standard error (the fast-decay side), and none beyond it once widened.
    from scipy.stats import norm

    z, widened, flagged = [], [], 0
    for seed in range(600):
        y = decay(1.0, 8.0)[:, 0] + np.random.default_rng(1000 + seed).normal(0, 0.1, DECAY_TIME.size)
        (_, k), residual, jac, se = fit_rate(y, 8.0, amplitude=1.0)
        widening, nonlinear, _ = profile_check(lambda d, k=k, y=y: decay(1.0, k + d[0]) - y[:, None], jac, residual,
                                               se, np.ones(1, bool))
        z.append((k - 8.0) / se[0])
        if nonlinear[0]:
            flagged += 1
        else:
            widened.append(z[-1] / widening[0])
    z, widened = np.abs(z), np.abs(widened)
    normal = 2 * norm.sf(2.5)  # 1.2 %
    # 600 draws: a normal's count beyond 2.5 is 7.5 +- 2.7; the quadratic's lies 2.5 of those
    # above it, the widened one at or below it.
    assert np.sum(z > 2.5) > 600 * normal + 2.5 * np.sqrt(600 * normal)
    assert np.sum(widened > 2.5) <= 600 * normal
    assert flagged < 0.1 * 600  # the check flags the few fits far out on the flat side only


def test_a_cost_that_dips_again_beyond_the_probe_is_widened_from_the_further_probe():
    # A constructed cost: the quadratic below the estimate, 90 % of it above up to 4 standard
    # errors, then falling by 3 se^2 per standard error (another valley further out). The
    # second probe at 4 / sqrt(0.9) sees a lower signed root than the first: the half-width is
    # the first-order estimate from that further probe, not the secant (which would turn back).
    se = 0.1

    def rise(t):  # the cost's rise in se^2, t in standard errors
        return np.where(t < 0, t**2, np.where(t <= 4, 0.9 * t**2, 0.9 * 16 - 3 * (t - 4)))

    def residual_of(delta):
        return np.vstack([np.sqrt(rise(delta[0] / se)) * se, np.zeros(delta.shape[1])])

    widening, nonlinear, _ = profile_check(residual_of, np.array([[1.0], [0.0]]), np.zeros(2), np.array([se]),
                                           np.ones(1, bool))
    t1 = 4 / np.sqrt(0.9)
    assert widening[0] == pytest.approx(t1 / np.sqrt(rise(t1)), rel=1e-9) and not nonlinear[0]


def test_a_decay_too_fast_for_the_samples_is_not_identifiable():
    # A rate whose decay is over within the first samples: the faster, the less the data change,
    # so the cost flattens to a plateau on that side and no interval closes there.
    y = decay(1.0, 80.0)[:, 0] + np.random.default_rng(1).normal(0, 0.05, DECAY_TIME.size)
    (_, k), residual, jac, se = fit_rate(y, 80.0, amplitude=1.0)
    widening, nonlinear, ratio = profile_check(lambda d: decay(1.0, k + d[0]) - y[:, None], jac, residual, se,
                                               np.ones(1, bool))
    assert nonlinear[0] and widening[0] > MAX_PROFILE_WIDENING
    assert np.all(ratio[0, 1::2] < 1) and np.all(ratio[0, 0::2] > 1)  # flat for faster decays, steep for slower


def test_a_bounds_correlated_partner_gets_the_released_standard_error_and_it_covers():
    # Two unknowns whose columns are correlated at r = 0.95, the first held on a bound 3 standard
    # errors from its truth. Over 400 seeds the partner's own standard error (the first taken as
    # known) under-covers badly; the released one, computed independently here as the 2x2
    # least-squares covariance, is what bound_coupling reports, and its z has a spread near 1
    # about the bias the held bound causes.
    rng = np.random.default_rng(11)
    n, sigma = 400, 0.1
    base = rng.normal(size=n)
    jac = np.column_stack([base, 0.95 * base + np.sqrt(1 - 0.95**2) * rng.normal(size=n)])
    truth = np.array([1.0, 2.0])
    full = sigma**2 * np.linalg.inv(jac.T @ jac)
    held_first = truth[0] - 3 * np.sqrt(full[0, 0])  # the bound, below the truth
    z_own, z_released = [], []
    for seed in range(400):
        y = jac @ truth + np.random.default_rng([5, seed]).normal(0, sigma, n)
        second = jac[:, 1] @ (y - jac[:, 0] * held_first) / (jac[:, 1] @ jac[:, 1])
        residual = jac @ np.array([held_first, second]) - y
        at_bound = np.array([True, False])
        cov, _, _ = covariance(jac, residual, ~at_bound)
        coupled, released_se = bound_coupling(jac, residual, at_bound, cov)
        assert not coupled[1] or np.sqrt(full[1, 1] / cov[1, 1]) > 2
        assert np.isnan(released_se[0])
        np.testing.assert_allclose(released_se[1], np.sqrt(full[1, 1]), rtol=0.2)  # sigma from 400 residuals
        z_own.append((second - truth[1]) / np.sqrt(cov[1, 1]))
        z_released.append((second - truth[1]) / released_se[1])
    # Held at 3 SE off, the partner is biased by r * 3 of its released SE (2.85) and its own SE
    # is sqrt(1 - r^2) = 0.31 of the released: z about 9 with its own, about 3 with the released.
    assert np.mean(np.abs(z_own)) > 2.5 * np.mean(np.abs(z_released))
    assert abs(np.std(z_released) - np.sqrt(1 - 0.95**2)) < 0.05  # the noise part, in released SEs


def test_unknowns_without_a_strong_partner_on_a_bound_keep_their_own_errors():
    rng = np.random.default_rng(2)
    jac = rng.normal(size=(300, 3))  # nearly orthogonal columns
    residual = rng.normal(0, 0.1, 300)
    at_bound = np.array([True, False, False])
    cov, _, _ = covariance(jac, residual, ~at_bound)
    coupled, released_se = bound_coupling(jac, residual, at_bound, cov)
    assert not coupled.any() and np.all(np.isnan(released_se))
    coupled, released_se = bound_coupling(jac, residual, np.zeros(3, bool), cov)
    assert not coupled.any() and np.all(np.isnan(released_se))
