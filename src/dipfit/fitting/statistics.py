"""What a fit's numbers are worth: covariance, flags, residual whiteness, information criteria.

- [`covariance`][dipfit.fitting.statistics.covariance]: the Gauss-Newton covariance
  ``sigma^2 (S^T S)^-1`` of the free unknowns from the single-shooting sensitivity ``S``,
  through an eigen-decomposition of the column-scaled information matrix with a rank check: a
  direction whose eigenvalue is below ``RANK_TOLERANCE`` of the largest is not determined by the
  data, and any parameter that loads on it is flagged ``not_identifiable`` (its standard error is
  infinite, its correlations NaN). Parameters on a bound are not free: they are flagged
  ``at_bound`` and left out.
- [`profile_check`][dipfit.fitting.statistics.profile_check]: whether the cost is quadratic over
  the interval a standard error claims. The cost is evaluated along each parameter's profile
  line at ``PROFILE_PROBES`` standard errors on either side; where it rises less than the
  quadratic predicts, the standard error is widened to the profile interval's half-width, and
  where that is more than ``MAX_PROFILE_WIDENING`` times the quadratic's, the parameter is
  ``not_identifiable``.
- [`lowband_excess`][dipfit.fitting.statistics.lowband_excess]: the residuals' whiteness against
  the noise estimate, in the frequency domain: a fit whose residual holds more than
  ``MAX_LOWBAND_EXCESS`` times the noise's power at the target's time scale misses part of the
  dynamics (``Rejected_Model_Mismatch``). [`ljung_box`][dipfit.fitting.statistics.ljung_box]
  reports the classical test too (on residuals decimated to half a period over its lags), for
  information: with thousands of samples it also sees the small misfits of a right model (the
  smooth saturation), which do not bias the estimates.
- [`information_criteria`][dipfit.fitting.statistics.information_criteria]: AIC and BIC of a
  Gaussian fit, to compare models (saturation on or off, strategies) on the same data.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BOUND_COUPLING",
    "BOUND_PARTNER_CORRELATION",
    "FLAGS",
    "MAX_PROFILE_WIDENING",
    "MAX_RELATIVE_SE",
    "PROFILE_PROBES",
    "RANK_TOLERANCE",
    "WHITENESS_ALPHA",
    "bound_coupling",
    "covariance",
    "effective_noise_variance",
    "information_criteria",
    "ljung_box",
    "lowband_excess",
    "profile_check",
]

#: The parameter flags of gains.csv (``<name>_flag``); a failed step is "failed".
FLAGS = ("ok", "at_bound", "not_identifiable")
#: Relative standard error above which a parameter is "not_identifiable".
MAX_RELATIVE_SE = 0.5
#: Eigenvalue of the column-scaled information matrix, relative to the largest, below which a
#: direction counts as undetermined (the data fix it to less than 1e-5 of the best-determined one).
RANK_TOLERANCE = 1e-10
#: Loading of a parameter on an undetermined direction above which it is "not_identifiable".
NULL_LOADING = 0.1
#: Significance level of the whiteness test for "Rejected_Model_Mismatch".
WHITENESS_ALPHA = 1e-3
#: Low-band excess (``lowband_excess``) above which a fit is "Rejected_Model_Mismatch": its
#: residual holds three times the noise's power at the target's time scale.
MAX_LOWBAND_EXCESS = 3.0
#: Where the residual spectra measure the noise's density [Hz]: above the target's frequencies
#: and their first harmonics (0.1-0.65 Hz, up to 2 Hz), below the usual low-pass cut-offs (6 Hz).
NOISE_BAND_HZ = (2.0, 4.0)
#: Welch segment of the residual spectra [s] (Hann windows; 0.25 Hz resolution).
WELCH_SEGMENT_S = 4.0
#: Where the cost is probed along a parameter's profile line [standard errors either side]: the
#: ends of the 95 % interval (2) and of the widest claim a standard error is held to (4: the
#: calibration asks that no ``ok`` parameter lies further from the truth).
PROFILE_PROBES = (2.0, 4.0)
#: Widening of a standard error (profile_check) beyond which a parameter is "not_identifiable":
#: its profile interval is more than twice as wide as the quadratic's on one side, where the
#: cost no longer bends as a standard error assumes (and may not close at all).
MAX_PROFILE_WIDENING = 2.0
#: A ratio this close below 1 is the quadratic to round-off (the rise is a difference of sums of
#: squares: relative errors of 1e-12 on a whole trial's 87,000 residuals).
FLAT_TOLERANCE = 1e-6
#: Gauss-Newton corrections of the other unknowns at each probe, with the estimate's Jacobian:
#: one brings the cost to within 3 % of the profile's (two change it by less than 0.5 %,
#: measured on a saturated twin's 0.30 Hz step).
PROFILE_CORRECTIONS = 1
#: Gauss-Newton steps of the other unknowns at each probe with the Jacobian of the probe's own
#: point (forward differences of ``FD_STEP`` of their standard errors), after the corrections
#: above: the profile is then the cost re-optimised, not its value along the estimate's quadratic
#: line. Where the model bends, the estimate's Jacobian points the others the wrong way and the
#: cost's rise is overstated: the profile looks steep where the data hold a second solution (a
#: per-step fit of a saturated 54 kg twin's kd_hip, 6.3 standard errors from the truth, ok).
PROFILE_REOPTIMISATIONS = 1
#: A free unknown whose standard error grows more than this factor when the unknowns on their
#: bounds are freed too is "not_identifiable": the bound, not the data, holds it.
BOUND_COUPLING = 2.0
#: A free unknown correlated at least this strongly (|r|, with the bounds released) with one on
#: its bound gets the released problem's standard error: with the partner held, its own is
#: computed as if the partner were known (a 63 kg subject's damping_ankle, r = -0.96 with
#: kd_ankle on its lower bound: 31.7 +- 2.96, the truth 45, 4.5 standard errors away).
BOUND_PARTNER_CORRELATION = 0.9
#: Forward-difference step of the re-optimisation's Jacobian, in standard errors of each unknown.
FD_STEP = 0.1


def covariance(jacobian: np.ndarray, residual: np.ndarray, free: np.ndarray, *,
               noise_variance: np.ndarray | None = None,
               noisy_jacobian: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """(covariance of all unknowns, sigma^2, undetermined mask) from the sensitivity.

    Without ``noise_variance``: the Gauss-Newton covariance ``sigma^2 (J^T J)^-1`` of white noise
    of one variance. With it (one effective variance per row,
    [`effective_noise_variance`][dipfit.fitting.statistics.effective_noise_variance]): the sandwich
    ``(J^T J)^-1 J^T W J (J^T J)^-1``, ``W = diag(noise_variance)``, which holds when
    each angle has its own noise level and that noise is coloured by the recording's low-pass.

    Parameters
    ----------
    jacobian : array (n_obs, n_unknowns)
        d(fitted angles)/d(unknowns), in the units the covariance is wanted in.
    residual : array (n_obs,)
        Fitted minus measured angles [rad].
    free : array of bool (n_unknowns,)
        Unknowns that are free (not on a bound); the others get NaN rows and columns.
    noise_variance : array (n_obs,), optional
        The noise's effective variance at each observation [rad^2]: its power density at the
        motion's frequencies times the sampling rate over two.
    noisy_jacobian : array (n_obs, n_unknowns), optional
        Instead of ``noise_variance``, a matrix ``G`` with ``G^T G = J^T Sigma J`` for a noise
        covariance ``Sigma`` that need not be diagonal (``G = Sigma^(1/2) J``, or the Jacobian
        passed through the noise's filter: [`dipfit.design`][dipfit.design]); the sandwich is
        then ``(J^T J)^-1 G^T G (J^T J)^-1``.

    Returns
    -------
    (array (n_unknowns, n_unknowns), float, array of bool (n_unknowns,))
        The covariance (infinite variance and NaN covariances for unknowns on undetermined
        directions), the residual variance RSS / (n_obs - n_free) [rad^2], and which unknowns
        load on an undetermined direction.
    """
    n_obs, n = jacobian.shape
    free = np.asarray(free, bool)
    cov = np.full((n, n), np.nan)
    undetermined = np.zeros(n, bool)
    k = int(free.sum())
    sigma2 = float(residual @ residual / max(n_obs - k, 1))
    if k == 0 or not np.all(np.isfinite(jacobian[:, free])):
        return cov, sigma2, undetermined
    jf = jacobian if free.all() else jacobian[:, free]
    scale = np.linalg.norm(jf, axis=0)
    scale[scale == 0] = 1.0
    js = jf / scale  # the columns scaled once: a whole trial's Jacobian is 87,200 x 100
    info = js.T @ js
    values, vectors = np.linalg.eigh(info)
    top = max(values[-1], np.finfo(float).tiny)
    null = values < RANK_TOLERANCE * top
    loading = np.abs(vectors[:, null]).max(axis=1) if null.any() else np.zeros(k)
    bad = loading > NULL_LOADING
    inverse = (vectors[:, ~null] / values[~null]) @ vectors[:, ~null].T
    if noisy_jacobian is not None:
        weighted = (noisy_jacobian if free.all() else noisy_jacobian[:, free]) / scale
        cov_free = inverse @ (weighted.T @ weighted) @ inverse / np.outer(scale, scale)
    elif noise_variance is None:
        cov_free = sigma2 * inverse / np.outer(scale, scale)
    elif np.all(np.asarray(noise_variance) == np.asarray(noise_variance).flat[0]):
        # One variance at every observation: the sandwich is that variance times the inverse.
        cov_free = float(np.asarray(noise_variance).flat[0]) * inverse / np.outer(scale, scale)
    else:
        weighted = js * np.sqrt(np.asarray(noise_variance, float))[:, None]
        cov_free = inverse @ (weighted.T @ weighted) @ inverse / np.outer(scale, scale)
    cov_free[bad, :] = np.nan
    cov_free[:, bad] = np.nan
    cov_free[bad, bad] = np.inf
    index = np.flatnonzero(free)
    cov[np.ix_(index, index)] = cov_free
    undetermined[index[bad]] = True
    return cov, sigma2, undetermined


def profile_check(residual_of, jacobian: np.ndarray, residual: np.ndarray, se: np.ndarray, probed: np.ndarray, *,
                  probes: tuple[float, ...] = PROFILE_PROBES, corrections: int = PROFILE_CORRECTIONS,
                  reoptimisations: int = PROFILE_REOPTIMISATIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(widening, nonlinear, ratio): is the cost quadratic where a parameter's interval lies?

    A standard error from the Jacobian (``covariance``) describes the cost as a quadratic bowl
    around the estimate. Where the model bends, the cost is steeper on one side and flatter on
    the other, and the estimate scatters further towards the flat side than its standard error
    says (a saturated twin's 0.30 Hz step: 4 standard errors above kd_ankle's estimate the cost
    rose by 48 % of the quadratic's, and the truth lay 5.1 standard errors away on that side).

    For each ``probed`` unknown ``j`` this follows its profile line: ``j`` moved by ``t se_j``,
    the other unknowns to the values that keep the cost lowest (to first order,
    ``d = H^-1 e_j / (H^-1)_jj``, ``H = J^T J``, then ``corrections`` Gauss-Newton steps of the
    others with the estimate's Jacobian and ``reoptimisations`` with the Jacobian at the probe,
    each kept only where it lowers the cost: the others re-optimised), and compares the cost's
    rise with the quadratic's,
    ``t^2 se_j^2 / (H^-1)_jj``, at ``t = -c`` and ``+c`` for each level ``c`` in ``probes``:

        ratio(t) = [|r(t)|^2 - |r|^2 - 2 g^T delta(t)] / [t^2 se_j^2 / (H^-1)_jj],  g = J^T r

    (``g`` is zero at a minimum of this cost; where these residuals are part of a longer record,
    it keeps the rest of the record's pull). A ratio of 1 is the quadratic. Where it is below 1
    the profile interval at level ``c`` is wider than ``c`` standard errors; its half-width ``h``
    is where the signed root ``s(t) = |t| sqrt(ratio(t))`` reaches ``c``: a second probe at
    ``t1 = c / sqrt(ratio(c))`` (where ``s`` would reach ``c`` if the ratio stayed), and ``h`` by
    the secant through ``s(c)`` and ``s(t1)`` (``t1`` itself if the model cannot be run there;
    ``c t1 / s(t1)``, the first-order estimate from the further probe, if the cost dips again
    between them).
    Below a ratio of ``MAX_PROFILE_WIDENING^-2`` that first estimate ``t1`` is the answer: it
    is already beyond the flag's limit.
    The rule, per unknown:

    - ``widening = max(1, max h / c)`` over the levels and sides: the standard error becomes the
      half-width of the widest profile interval probed over its level (never narrower than the
      quadratic's: a steep side is left alone);
    - ``nonlinear`` when ``widening`` exceeds ``MAX_PROFILE_WIDENING`` (or the cost does not
      rise on a side: a lower cost there), or when the profile is not unimodal over the probes
      (its rise at a farther level on a side is below that at a nearer one: the cost falls
      towards another solution): the interval is more than twice the quadratic's, the cost no
      longer bends as a standard error assumes, and the parameter is ``not_identifiable``.

    A probe whose residuals are not finite (the model cannot be run there: it falls) is a steep
    side, ratio infinite.

    Parameters
    ----------
    residual_of : callable
        ``residual_of(delta)``, ``delta`` (n_unknowns, M) changes of the unknowns from the
        estimate, returns the residuals (n_obs, M) there.
    jacobian : numpy.ndarray (n_obs, n_unknowns)
        d(residual)/d(unknowns) at the estimate, in the units of ``se``.
    residual : numpy.ndarray (n_obs,)
        The residuals at the estimate.
    se : numpy.ndarray (n_unknowns,)
        Standard errors of the unknowns (those of the probed ones are used).
    probed : numpy.ndarray of bool (n_unknowns,)
        The unknowns to check; the others take part in the profiles.
    probes : tuple of float
        Probe levels [standard errors], default ``PROFILE_PROBES``.
    corrections : int
        Gauss-Newton steps of the other unknowns at each probe with the estimate's Jacobian,
        default ``PROFILE_CORRECTIONS``.
    reoptimisations : int
        Gauss-Newton steps of the other unknowns at each probe with the probe's own Jacobian
        (forward differences), default ``PROFILE_REOPTIMISATIONS``.

    Returns
    -------
    widening : numpy.ndarray (n_unknowns,)
        The factor (at least 1; 1 for unknowns not probed, inf where the cost does not rise)
        that takes the standard error to the profile interval's half-width over its level.
    nonlinear : numpy.ndarray of bool (n_unknowns,)
        Unknowns whose widening exceeds ``MAX_PROFILE_WIDENING``.
    ratio : numpy.ndarray (n_unknowns, 2 len(probes))
        The ratios at ``-c`` and ``+c`` for each level in order (NaN for unknowns not probed).
    """
    jacobian, residual, se = (np.asarray(a, float) for a in (jacobian, residual, se))
    n = jacobian.shape[1]
    probed = np.flatnonzero(np.asarray(probed, bool) & np.isfinite(se) & (se > 0))
    levels = np.array([side * c for c in probes for side in (-1.0, 1.0)])
    widening, nonlinear = np.ones(n), np.zeros(n, bool)
    ratio = np.full((n, levels.size), np.nan)
    if probed.size == 0:
        return widening, nonlinear, ratio
    profile = _Profile(residual_of, jacobian, residual, se, corrections, reoptimisations)
    first = [(j, t) for j in probed for t in levels]
    ratios = profile.ratios(first)
    ratio[probed] = ratios.reshape(probed.size, levels.size)
    # Unimodal: on each side the rise (t^2 ratio) grows with the level; where it falls back the
    # cost descends towards another solution, and no standard error describes the estimate.
    rises = ratio[probed] * levels**2
    for side in (0, 1):
        along = rises[:, side::2]
        falls = np.any(np.diff(along, axis=1) <= 0, axis=1) if along.shape[1] > 1 else np.zeros(probed.size, bool)
        widening[probed[falls]] = np.inf
    # Flat sides get a second probe; where the first already widens beyond MAX_PROFILE_WIDENING
    # (or the cost does not rise at all: no interval closes there) the verdict is in.
    flat = [m for m, value in enumerate(ratios) if MAX_PROFILE_WIDENING**-2 <= value < 1 - FLAT_TOLERANCE]
    for m, value in enumerate(ratios):
        if value < MAX_PROFILE_WIDENING**-2:
            widening[first[m][0]] = max(widening[first[m][0]], 1 / np.sqrt(value) if value > 0 else np.inf)
    second = [(first[m][0], first[m][1] / np.sqrt(ratios[m])) for m in flat]
    further = profile.ratios(second) if second else np.empty(0)
    for m, (j, t1), value in zip(flat, second, further, strict=True):
        c = abs(first[m][1])
        t1 = abs(t1)
        s_c, s_1 = c * np.sqrt(ratios[m]), t1 * np.sqrt(max(value, 0.0))
        if not np.isfinite(value):
            half = t1  # the model cannot be run at t1: the level is reached before it
        elif s_1 > s_c:
            half = c + (c - s_c) * (t1 - c) / (s_1 - s_c)
        else:  # the cost dips again beyond c: the first-order estimate from the further probe
            half = c * t1 / s_1 if s_1 > 0 else np.inf
        widening[j] = max(widening[j], half / c)
    nonlinear[probed] = ~(widening[probed] <= MAX_PROFILE_WIDENING)
    return widening, nonlinear, ratio


class _Profile:
    """The cost's rise along profile lines, against the quadratic's (profile_check)."""

    def __init__(self, residual_of, jacobian: np.ndarray, residual: np.ndarray, se: np.ndarray,
                 corrections: int, reoptimisations: int = 0) -> None:
        self.residual_of, self.jacobian, self.residual, self.se = residual_of, jacobian, residual, se
        self.corrections, self.reoptimisations = corrections, reoptimisations
        self.scale = np.linalg.norm(jacobian, axis=0)
        self.scale[self.scale == 0] = 1.0
        info = (jacobian / self.scale).T @ (jacobian / self.scale)
        self.inverse = np.linalg.pinv(info, rcond=RANK_TOLERANCE, hermitian=True) / np.outer(self.scale, self.scale)
        self.gradient = jacobian.T @ residual

    def ratios(self, pairs: list[tuple[int, float]]) -> np.ndarray:
        """ratio(t) for each (unknown j, t in its standard errors); inf where not finite."""
        n = self.jacobian.shape[1]
        delta, quadratic = np.zeros((n, len(pairs))), np.empty(len(pairs))
        for m, (j, t) in enumerate(pairs):
            delta[:, m] = self.inverse[:, j] / self.inverse[j, j] * self.se[j] * t
            quadratic[m] = t**2 * self.se[j] ** 2 / self.inverse[j, j]
        for _ in range(self.corrections):  # the others to their lowest cost, Gauss-Newton
            residuals = self.residual_of(delta)
            for m, (j, _) in enumerate(pairs):
                others = np.flatnonzero(np.arange(n) != j)
                scale = self.scale[others]
                jo = self.jacobian[:, others] / scale
                pull = jo.T @ residuals[:, m] - self.gradient[others] / scale
                change = np.linalg.pinv(jo.T @ jo, rcond=RANK_TOLERANCE, hermitian=True) @ pull / scale
                delta[others, m] -= np.where(np.isfinite(change), change, 0.0)
        residuals = self.residual_of(delta)
        for _ in range(self.reoptimisations):
            delta, residuals = self._reoptimised(pairs, delta, residuals)
        with np.errstate(all="ignore"):
            ratios = (self._cost(residuals, delta) - self.residual @ self.residual) / quadratic
        ratios[~np.isfinite(ratios)] = np.inf
        return ratios

    def _cost(self, residuals: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The profiled cost at each column: |r|^2 less the rest of the record's linear pull."""
        with np.errstate(all="ignore"):
            return np.sum(residuals**2, axis=0) - 2 * self.gradient @ delta

    def _reoptimised(self, pairs: list[tuple[int, float]], delta: np.ndarray,
                     residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Gauss-Newton step of the other unknowns at every probe with the probe's own
        Jacobian (forward differences, all probes in one batch of runs), kept where it lowers
        the profiled cost."""
        n = delta.shape[0]
        with np.errstate(all="ignore"):
            sigma = np.sqrt(self.residual @ self.residual / max(self.residual.size, 1))
            steps = FD_STEP * sigma * np.sqrt(np.abs(np.diag(self.inverse)))
        steps = np.where(np.isfinite(steps) & (steps > 0), steps, 1e-6)
        others = [np.flatnonzero(np.arange(n) != j) for j, _ in pairs]
        shifted = np.hstack([delta[:, [m]] + np.eye(n)[:, o] * steps[o] for m, o in enumerate(others)])
        moved = self.residual_of(shifted)
        candidate = delta.copy()
        column = 0
        for m, o in enumerate(others):
            jac = (moved[:, column : column + o.size] - residuals[:, [m]]) / steps[o]
            column += o.size
            if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(residuals[:, m]))):
                continue  # the model cannot be run near this probe: its value stands
            scale = np.linalg.norm(jac, axis=0)
            scale[scale == 0] = 1.0
            js = jac / scale
            pull = js.T @ residuals[:, m] - self.gradient[o] / scale
            change = np.linalg.pinv(js.T @ js, rcond=RANK_TOLERANCE, hermitian=True) @ pull / scale
            candidate[o, m] -= np.where(np.isfinite(change), change, 0.0)
        tried = self.residual_of(candidate)
        better = self._cost(tried, candidate) < self._cost(residuals, delta)
        delta, residuals = delta.copy(), residuals.copy()
        delta[:, better], residuals[:, better] = candidate[:, better], tried[:, better]
        return delta, residuals


def bound_coupling(jacobian: np.ndarray, residual: np.ndarray, at_bound: np.ndarray, cov: np.ndarray, *,
                   noise_variance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(coupled, released_se): what the unknowns on their bounds do to the free ones' errors.

    ``cov`` is the covariance with the unknowns on their bounds held
    ([`covariance`][dipfit.fitting.statistics.covariance] with them not free): a free unknown's
    standard error there is computed as if its partners on bounds were known. With the bounds
    released (every unknown free, the same Jacobian):

    - ``coupled``: free unknowns whose standard error grows more than ``BOUND_COUPLING``-fold:
      the bound, not the data, holds them (flagged ``not_identifiable``);
    - ``released_se``: for free unknowns correlated at least ``BOUND_PARTNER_CORRELATION``
      (|r|, released) with an unknown on its bound, the released problem's standard error (inf
      where it is undetermined there); NaN for the others, which keep their own.

    Parameters
    ----------
    jacobian, residual, noise_variance
        As for [`covariance`][dipfit.fitting.statistics.covariance].
    at_bound : numpy.ndarray of bool (n_unknowns,)
        The unknowns on a bound.
    cov : numpy.ndarray (n_unknowns, n_unknowns)
        The covariance with those held.

    Returns
    -------
    (numpy.ndarray of bool (n_unknowns,), numpy.ndarray (n_unknowns,))
    """
    at_bound = np.asarray(at_bound, bool)
    n = at_bound.size
    coupled, released_se = np.zeros(n, bool), np.full(n, np.nan)
    if not at_bound.any():
        return coupled, released_se
    released, _, _ = covariance(jacobian, residual, np.ones(n, bool), noise_variance=noise_variance)
    with np.errstate(all="ignore"):
        wide = np.sqrt(np.diag(released))
        coupled = ~at_bound & ~(wide / np.sqrt(np.diag(cov)) <= BOUND_COUPLING)
    partnered = ~at_bound & np.any(np.abs(np.nan_to_num(correlation_of(released)[:, at_bound]))
                                   >= BOUND_PARTNER_CORRELATION, axis=1)
    released_se[partnered] = np.where(np.isfinite(wide[partnered]), wide[partnered], np.inf)
    return coupled, released_se


def correlation_of(cov: np.ndarray) -> np.ndarray:
    """The correlation matrix of a covariance, clipped to [-1, 1]; NaN where undefined.

    Parameters
    ----------
    cov : numpy.ndarray (n, n)
        A covariance matrix (NaN or inf entries allowed).

    Returns
    -------
    numpy.ndarray (n, n)
        The correlations; the diagonal is 1 where the variance is finite, NaN elsewhere.
    """
    with np.errstate(all="ignore"):
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, np.where(np.isfinite(sd), 1.0, np.nan))
    return np.clip(corr, -1.0, 1.0)


def correlation_length(x: np.ndarray, *, dt: float = 0.01, highpass_hz: float = 2.0, level: float = 0.1,
                       max_lag: int = 100) -> int:
    """The lag [samples] beyond which the noise in ``x`` is uncorrelated (|autocorrelation| below
    ``level`` at every longer lag up to ``max_lag``), measured on ``x`` high-passed at
    ``highpass_hz``: the structure a misfit leaves at the target's frequencies (0.1-0.65 Hz and
    their first harmonics) does not count, a measurement filter's colouring does.

    Parameters
    ----------
    x : numpy.ndarray (N,)
        The samples (a residual).
    dt : float
        Sampling interval [s], default 0.01.
    highpass_hz : float
        High-pass cutoff [Hz] (2nd-order zero-phase Butterworth), default 2; skipped when at or
        above the Nyquist frequency.
    level : float
        |Autocorrelation| below which the noise counts as uncorrelated, default 0.1.
    max_lag : int
        Longest lag looked at [samples], default 100, at most N / 4.

    Returns
    -------
    int
        The correlation length [samples], at least 1 (1 for fewer than 60 samples).
    """
    from dipfit.metrics import butterworth

    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    if n < 60:
        return 1
    if highpass_hz < 0.5 / dt:
        x = butterworth(x, highpass_hz, 1.0 / dt, order=2, kind="high")
    max_lag = min(max_lag, n // 4)
    spectrum = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[: max_lag + 1]
    if acf[0] <= 0:
        return 1
    above = np.flatnonzero(np.abs(acf[1:] / acf[0]) >= level)
    return int(above[-1] + 2) if above.size else 1


def effective_noise_variance(residual: np.ndarray, *, dt: float = 0.01,
                             reference_hz: tuple[float, float] = NOISE_BAND_HZ) -> tuple[float, float]:
    """(effective variance [rad^2], colouring factor) of the noise in one angle's residual.

    A parameter's estimate is a weighted sum of the residuals whose weights vary at the motion's
    time scale (below 2 Hz), so its variance depends on the noise's power density there, not on
    the noise's variance: ``S(f_low) / (2 dt)`` for a one-sided density ``S``. Motion-capture
    angles are low-passed (6 Hz is usual), which concentrates the noise's power below the cut-off:
    at 100 Hz a 6 Hz low-pass raises the density by 50 / 6, and the white-noise formula would
    understate the standard errors by sqrt(8.3) = 2.9. The density is measured in
    ``reference_hz`` (Welch, Hann windows of 4 s): above the target's frequencies and their first
    harmonics, where a misfit leaves little, and below the usual cut-offs. The colouring factor
    (the density over that of white noise of the residual's variance) is floored at 1.

    Parameters
    ----------
    residual : array (N,)
        Fitted minus measured angle [rad].
    dt : float
        Sampling interval [s].
    reference_hz : (float, float)
        The band where the noise's density is measured [Hz].

    Returns
    -------
    (float, float)
        The effective variance (the residual's variance times the factor) and the factor; the
        plain variance and 1 for a residual too short for a spectrum (under 4 s).
    """
    residual = np.asarray(residual, float) - np.mean(residual)
    variance = float(residual @ residual / max(residual.size, 1))
    if residual.size < int(round(WELCH_SEGMENT_S / dt)) or variance <= 0 or reference_hz[1] >= 0.5 / dt:
        return variance, 1.0
    frequency, density = _spectrum(residual, dt)
    factor = max(_band_density(frequency, density, reference_hz) / (2.0 * variance * dt), 1.0)
    return variance * factor, factor


def _spectrum(residual: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies [Hz], one-sided power density [rad^2/Hz]) of a residual by Welch's method,
    segments of ``WELCH_SEGMENT_S`` (or the whole residual if shorter)."""
    from scipy.signal import welch

    return welch(residual, fs=1.0 / dt, nperseg=min(residual.size, int(round(WELCH_SEGMENT_S / dt))))


def _band_density(frequency: np.ndarray, density: np.ndarray, band: tuple[float, float]) -> float:
    """Mean power density within ``band`` [Hz] (0 where the spectrum has no frequency there)."""
    inside = (frequency >= band[0]) & (frequency <= band[1])
    return float(np.mean(density[inside])) if inside.any() else 0.0


def ljung_box(residual: np.ndarray, *, lags: int = 20, dt: float = 0.01, span: int | None = None) -> tuple[float, int]:
    """(p-value, decimation) of the Ljung-Box test that ``residual`` is white.

    The residual is first decimated by the correlation length of its noise
    ([`correlation_length`][dipfit.fitting.statistics.correlation_length]: a measurement low-pass
    makes noise correlated over a few samples; a model that misses part of the dynamics leaves
    structure at the target's frequencies, which survives the decimation), then
    Q = n (n + 2) sum_{k=1..h} rho_k^2 / (n - k) is compared with chi^2(h), h = min(lags, n / 5).
    ``span`` [samples], if given, is the longest lag to cover (half a period of the target: the
    time scale of a misfit); the decimation is then at least span / lags.

    Parameters
    ----------
    residual : numpy.ndarray (N,)
        The residual of one joint [rad].
    lags : int
        Number of lags h of the test, default 20 (at most n / 5 of the decimated residual).
    dt : float
        Sampling interval [s], default 0.01.
    span : int, optional
        Longest lag to cover [samples].

    Returns
    -------
    p_value : float
        The test's p-value; NaN if the decimated residual is too short (h < 1) or all zero.
    decimation : int
        The decimation step [samples]: the correlation length capped at 10, raised to
        ceil(span / lags) when ``span`` asks for more.
    """
    from scipy.stats import chi2

    residual = np.asarray(residual, float)
    step = min(correlation_length(residual, dt=dt), 10)  # noise decorrelates within 0.1 s at 100 Hz
    if span is not None:
        step = max(step, int(np.ceil(span / lags)))
    x = residual[::step] - residual[::step].mean()
    n = x.size
    h = int(min(lags, n // 5))
    if h < 1 or not np.any(x):
        return float("nan"), step
    denominator = x @ x
    rho = np.array([x[k:] @ x[:-k] / denominator for k in range(1, h + 1)])
    q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, h + 1)))
    return float(chi2.sf(q, h)), step


def lowband_excess(residual: np.ndarray, *, dt: float = 0.01, band_hz: float = 2.0,
                   reference_hz: tuple[float, float] = NOISE_BAND_HZ) -> float:
    """How many times the noise alone the residual's power is at the target's time scale.

    A whiteness test against the noise estimate, in the frequency domain: measurement noise is
    flat up to the low-pass of the motion capture (6 Hz or more for marker data, or white), so
    the residual of a right model has the same power density below ``band_hz`` as in the
    ``reference_hz`` band; a model that misses part of the dynamics leaves power at the target's
    frequencies (0.1-0.65 Hz and their harmonics). Returns the power below ``band_hz`` over the
    reference band's density times ``band_hz`` (Welch, Hann windows of 4 s): about 1 (+-0.2 for
    a 20 s step) for noise, white or low-passed at 6 Hz; the plain PD loop fitted to anti-phase
    steps with the take-over leaves 9 to 1000 times the noise.

    Parameters
    ----------
    residual : numpy.ndarray (N,)
        The residual of one joint [rad].
    dt : float
        Sampling interval [s], default 0.01.
    band_hz : float
        Upper edge of the low band [Hz], default 2.
    reference_hz : (float, float)
        The reference band [Hz] whose mean density estimates the noise's, default (2, 4).

    Returns
    -------
    float
        The low-band excess; NaN for fewer than 64 samples or an all-zero residual, inf if the
        reference band holds no power.
    """
    residual = np.asarray(residual, float) - np.mean(residual)
    if residual.size < 64 or not np.any(residual):
        return float("nan")
    frequency, density = _spectrum(residual, dt)
    df = frequency[1] - frequency[0]
    low = (frequency > 0) & (frequency < band_hz)
    noise_density = _band_density(frequency, density, reference_hz)
    if noise_density <= 0:
        return float("inf")
    return float(np.sum(density[low]) * df / (noise_density * df * low.sum()))


def information_criteria(rss: float, n_obs: int, k: int) -> tuple[float, float]:
    """(AIC, BIC) of a least-squares fit with Gaussian errors of unknown variance:
    n log(RSS / n) + 2 k and n log(RSS / n) + k log n, ``k`` the number of free unknowns.

    Parameters
    ----------
    rss : float
        Residual sum of squares [rad^2].
    n_obs : int
        Number of observations n.
    k : int
        Number of free unknowns.

    Returns
    -------
    aic : float
        Akaike's criterion; NaN unless ``rss`` is finite and positive and ``n_obs`` positive.
    bic : float
        The Bayesian (Schwarz) criterion; NaN likewise.
    """
    if not (np.isfinite(rss) and rss > 0 and n_obs > 0):
        return float("nan"), float("nan")
    base = n_obs * np.log(rss / n_obs)
    return float(base + 2 * k), float(base + k * np.log(n_obs))
