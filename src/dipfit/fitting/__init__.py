"""Identification of the closed loop from a subject's trial (paper section IV-A, eq. 4).

``dipfit.fit(trial)`` ([`fit`][dipfit.fitting.api.fit]) fits kp, kd, stiffness and damping per
frequency step by multiple shooting with Ipopt and returns a
[`GainTable`][dipfit.fitting.api.GainTable]. Modules:

- [`dipfit.records`][dipfit.records] (below the fit, re-exported here): the steps and records a
  fit reads, and the take-over schedule;
- [`dipfit.fitting.problem`][dipfit.fitting.problem]: bounds, and the take-over schedule
  estimated from the data;
- [`dipfit.fitting.nlp`][dipfit.fitting.nlp]: the multiple-shooting NLP and the sensitivity
  recursion;
- [`dipfit.fitting.statistics`][dipfit.fitting.statistics]: covariance, flags, whiteness,
  information criteria;
- [`dipfit.fitting.api`][dipfit.fitting.api]: [`fit`][dipfit.fitting.api.fit],
  [`FitOptions`][dipfit.fitting.api.FitOptions], [`GainTable`][dipfit.fitting.api.GainTable].
"""

from dipfit._names import PASSIVE
from dipfit.errors import FitError
from dipfit.fitting.api import FitOptions, FitResult, GainTable, fit, fit_records, fit_step
from dipfit.fitting.problem import Bounds, estimate_schedule
from dipfit.records import Record, ShareEvent, ShareSchedule, Step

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
