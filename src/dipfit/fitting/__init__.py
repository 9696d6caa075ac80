"""Identification of the closed loop from a subject's trial (paper section IV-A, eq. 4).

``dipfit.fit(trial)`` ([`fit`][dipfit.fitting.api.fit]) fits kp, kd, stiffness and damping per
frequency step by multiple shooting with Ipopt and returns a
[`GainTable`][dipfit.fitting.results.GainTable]. Modules:

- [`dipfit.records`][dipfit.records] (below the fit, re-exported here): the steps and records a
  fit reads, and the take-over schedule;
- [`dipfit.fitting.problem`][dipfit.fitting.problem]: bounds, and the take-over schedule
  estimated from the data;
- [`dipfit.fitting.nlp`][dipfit.fitting.nlp]: the multiple-shooting NLP and the sensitivity
  recursion;
- [`dipfit.fitting.statistics`][dipfit.fitting.statistics]: covariance, flags, whiteness,
  information criteria;
- [`dipfit.fitting.results`][dipfit.fitting.results]: [`FitOptions`][dipfit.fitting.results.FitOptions],
  [`FitResult`][dipfit.fitting.results.FitResult], [`GainTable`][dipfit.fitting.results.GainTable], and
  the fixed words they carry, [`Status`][dipfit.fitting.results.Status] and
  [`Flag`][dipfit.fitting.results.Flag];
- [`dipfit.fitting.solve`][dipfit.fitting.solve]: the solver session (the NLP set up once, its solves);
- ``dipfit.fitting.assess``: standard errors, flags, the profile check and the agreement checks;
- ``dipfit.fitting.starts``: which steps get further starts, and which;
- [`dipfit.fitting.api`][dipfit.fitting.api]: [`fit`][dipfit.fitting.api.fit],
  [`fit_step`][dipfit.fitting.api.fit_step], [`fit_records`][dipfit.fitting.api.fit_records].
"""

from dipfit._names import PASSIVE
from dipfit.errors import FitError
from dipfit.fitting.api import FitOptions, FitResult, GainTable, fit, fit_records, fit_step
from dipfit.fitting.problem import Bounds, estimate_schedule
from dipfit.fitting.results import Flag, Status
from dipfit.records import Record, ShareEvent, ShareSchedule, Step

__all__ = [
    "PASSIVE",
    "Bounds",
    "FitError",
    "FitOptions",
    "FitResult",
    "Flag",
    "GainTable",
    "Record",
    "ShareEvent",
    "ShareSchedule",
    "Status",
    "Step",
    "estimate_schedule",
    "fit",
    "fit_records",
    "fit_step",
]
