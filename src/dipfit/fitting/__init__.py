"""Identification of the closed loop from a subject's trial (paper section IV-A, eq. 4).

``dipfit.fit(trial)`` ([`fit`][dipfit.fitting.api.fit]) fits kp, kd, stiffness and damping per
frequency step by multiple shooting with Ipopt and returns a
[`GainTable`][dipfit.fitting.results.GainTable]. Modules:

- [`dipfit.fitting.problem`][dipfit.fitting.problem]: steps, records, bounds and the take-over
  schedule;
- [`dipfit.fitting.nlp`][dipfit.fitting.nlp]: the multiple-shooting NLP and the sensitivity
  recursion;
- [`dipfit.fitting.statistics`][dipfit.fitting.statistics]: covariance, flags, whiteness,
  information criteria;
- [`dipfit.fitting.api`][dipfit.fitting.api]: [`fit`][dipfit.fitting.api.fit],
  [`FitOptions`][dipfit.fitting.results.FitOptions], [`GainTable`][dipfit.fitting.results.GainTable].
"""

from dipfit._names import PASSIVE
from dipfit.errors import FitError
from dipfit.fitting.api import FitOptions, FitResult, GainTable, fit, fit_records, fit_step
from dipfit.fitting.problem import Bounds, Record, ShareEvent, ShareSchedule, Step, estimate_schedule

__all__ = [
    "PASSIVE",
    "Bounds",
    "FitError",
    "FitOptions",
    "FitResult",
    "GainTable",
    "Record",
    "ShareEvent",
    "ShareSchedule",
    "Step",
    "estimate_schedule",
    "fit",
    "fit_records",
    "fit_step",
]
