"""Studies of the closed loop: what moves the transition and the hysteresis.

Each study is a function ``study_NAME(out, *, quick=False, progress=None) -> pandas.DataFrame``
(``progress(done, total, message)``, dipfit.progress)
that writes a tidy CSV and figures into ``out``; ``dipfit study NAME [--quick] --out DIR`` and
``studies/NAME.py`` call it. ``quick`` runs a small grid (seconds, for the test suite).

- ``hysteresis``: up- and down-chirp transitions and the hysteresis width against the chirp's
  rate and the target's amplitude (paper Fig. 13, "the gain values of the controller and the
  dynamics of the reference target influence the hysteresis region").
- ``saturation``: the stepped transition with the saturation on and off, and against the foot
  length (the size of the base of support), the ankle at 0.24 of the foot from the heel.
- ``sensitivity``: the stepped transition and the hysteresis width over a grid of the passive
  ankle and hip stiffness (heat maps).
- ``identifiability``: per step, the correlations of the fitted parameters and the profile
  likelihoods of the coupled pairs (kp/stiffness, kd/damping at the ankle), on a twin or a trial.
- ``cohort``: fit a folder of trials in parallel (joblib or Dask), resumable, with the gains'
  mean and SD across subjects per step.
- ``hallmarks``: with motor noise, ensembles of trials measure the hallmarks of coordination
  dynamics on three bodies: critical fluctuations (per-step SD across cycles), relaxation after a
  torque pulse (critical slowing down), switching on chirps of several rates, and multistability.
- ``delay``: every claim of the paper at sensorimotor delays of 0-150 ms, the critical delay of
  the upright loop and the largest delay the stepped protocol survives, per body.
- ``energetics``: the mechanical power, squared torque and a metabolic proxy of each mode held
  inside the bistable band (in-phase and anti-phase at the same frequency), per body.
- ``coupling``: the paper's linear fits of twins with nonlinear passive joints (how the fitted
  stiffness and damping drift and couple with kp and kd), and the model selection between the
  linear model per step and the nonlinear ones shared by all steps (joblib or Dask).

Every grid point reuses one prepared [`Simulation`][dipfit.simulation.Simulation] per protocol where only
the gains change, so a point costs the integration alone (about 0.15 s for 436 s of motion).
"""

from dipfit.studies.bodies import study_bodies
from dipfit.studies.cohort import fit_subject, make_synthetic_cohort, map_tasks, study_cohort
from dipfit.studies.coupling import study_coupling
from dipfit.studies.delay import study_delay
from dipfit.studies.energetics import study_energetics
from dipfit.studies.hallmarks import study_hallmarks
from dipfit.studies.hysteresis import study_hysteresis
from dipfit.studies.identifiability import study_identifiability
from dipfit.studies.saturation import study_saturation
from dipfit.studies.sensitivity import local_sensitivities, study_sensitivity

#: Every study by the name ``dipfit study NAME`` knows it by: the one registry.
STUDIES = {
    "bodies": study_bodies,
    "hysteresis": study_hysteresis,
    "saturation": study_saturation,
    "sensitivity": study_sensitivity,
    "identifiability": study_identifiability,
    "cohort": study_cohort,
    "coupling": study_coupling,
    "hallmarks": study_hallmarks,
    "delay": study_delay,
    "energetics": study_energetics,
}

__all__ = [
    "STUDIES",
    "fit_subject",
    "local_sensitivities",
    "make_synthetic_cohort",
    "map_tasks",
    "study_bodies",
    "study_cohort",
    "study_coupling",
    "study_delay",
    "study_energetics",
    "study_hallmarks",
    "study_hysteresis",
    "study_identifiability",
    "study_saturation",
    "study_sensitivity",
]
