"""Sample times on a grid: the precision a file printed its times with, and the times snapped
to ``t0 + k / rate`` within it.

Shared by the trial format (``dipfit.io.trial``) and the OpenSim reader
(``dipfit.io.opensim``): a 60 Hz file whose times are printed to 1 ms has
intervals of 16 and 17 ms, even within the rounding of its digits.
"""

from __future__ import annotations

import numpy as np

#: Deviation from the sampling grid [in sampling intervals] allowed beyond the rounding of the
#: printed times: what summing the intervals of a long trial in floating point accumulates
#: (43,600 intervals of 10 ms: 1e-11 s), far below any clock's jitter.
GRID_SLACK = 1e-6


def time_rounding(time: np.ndarray) -> np.ndarray:
    """Half a unit of the last digit each time was printed with [s]: the file's precision.

    The digits are inferred from the values (the fewest decimals that give each value back to
    within two units in the last place, so that a parser's last bit does not count): with D the
    most decimals of any value and S the most significant digits, a value is taken to have been
    printed with min(D, S - 1 - its exponent) decimals. That is D for a file of fixed decimals
    ("%.6f", a lab export) and S significant digits for one of significant digits ("%.9g",
    dipfit's own files)."""
    t = np.abs(np.asarray(time, float))
    ulp = np.spacing(np.maximum(t, np.finfo(float).tiny))
    decimals = np.full(t.shape, 17)
    for d in range(17, -1, -1):  # the fewest decimals that give the value back
        exact = np.abs(np.round(t, d) - t) <= 2 * ulp
        decimals[exact] = d
    nonzero = t > 0
    exponent = np.floor(np.log10(np.where(nonzero, t, 1.0))).astype(int)
    digits = np.where(nonzero, decimals + 1 + exponent, 1)
    most_decimals, most_digits = int(decimals.max()), int(digits.max())
    printed = np.minimum(most_decimals, np.where(nonzero, most_digits - 1 - exponent, most_decimals))
    return 0.5 * 10.0 ** (-printed.astype(float))


def off_grid(time: np.ndarray, rate: float, rounding: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid ``t0 + k / rate`` of the times, and the samples off it.

    ``t0`` is the first time; each time may be off its place on the grid by its own rounding and
    that of the first (``time_rounding``), plus ``GRID_SLACK`` of
    an interval.

    Parameters
    ----------
    time : numpy.ndarray, shape (n,)
        The times as read [s].
    rate : float
        The declared sampling rate [Hz].
    rounding : numpy.ndarray, shape (n,), optional
        Half a unit of each time's last printed digit [s]; default: inferred from the values.

    Returns
    -------
    grid : numpy.ndarray, shape (n,)
        ``t0 + k / rate`` [s].
    bad : numpy.ndarray of int
        The indices of the times further off their place than allowed (empty: on the grid).
    off : numpy.ndarray, shape (n,)
        Each time minus its place on the grid [s].
    allowed : numpy.ndarray, shape (n,)
        How far each time may be off [s].
    """
    time = np.asarray(time, float)
    if rounding is None:
        rounding = time_rounding(time)
    grid = time[0] + np.arange(time.size) / rate
    off = time - grid
    allowed = rounding + rounding[0] + GRID_SLACK / rate
    return grid, np.flatnonzero(np.abs(off) > allowed), off, allowed
