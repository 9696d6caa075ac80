"""Names the command line needs before anything heavy is imported (kept in one place; the
modules that own them import them from here, and the tests check that they agree)."""

#: The eight controller parameters, in the order of ``Gains.to_vector`` and gains.csv.
GAIN_NAMES = (
    "kp_ankle", "kp_hip", "kd_ankle", "kd_hip",
    "stiffness_ankle", "stiffness_hip", "damping_ankle", "damping_hip",
)
#: The passive parameters, the usual choice of ``shared`` in a whole-trial fit.
PASSIVE = ("stiffness_ankle", "stiffness_hip", "damping_ankle", "damping_hip")
#: The strategy names (dipfit.controller.STRATEGIES).
STRATEGY_NAMES = ("takeover", "paper-clamp", "paper-hip")
#: The passive joint models ClosedLoop(passive=...) knows by name (dipfit.controller.passive).
PASSIVE_MODELS = ("linear", "riener-edrich", "cubic")
#: The bases of support ClosedLoop(bos=...) knows by name.
BOS_NAMES = ("functional", "foot")
#: The studies ``dipfit study NAME`` runs (dipfit.studies.STUDIES).
STUDY_NAMES = ("bodies", "sensitivity", "identifiability", "hysteresis", "saturation", "cohort", "coupling",
               "hallmarks", "delay", "energetics")
#: The most space-filling starts a fit tries for a step (FitOptions.starts, ``dipfit fit
#: --starts``): each is a solve of its own, so 64 already takes minutes a step, and an unbounded
#: count only fills memory with starts that are never reached.
MAX_STARTS = 64
