"""dipfit: a closed-loop double-inverted-pendulum model of human postural coordination.

Implements Bonnet et al., "A robotic closed-loop scheme to model human postural coordination":
a sagittal double inverted pendulum built symbolically with CasADi, fitted to human joint
trajectories with a multiple-shooting NLP and Ipopt. Everything a notebook needs is here::

    import dipfit as dp

    body = dp.Body.paper_subject()                 # 75 kg, 1.80 m, 0.20 m foot
    loop = dp.ClosedLoop(dp.DIP(body))             # its own default gains, the take-over
    run = dp.simulate(loop, dp.stepped())          # the paper's stepped protocol
    run.steps(); run.plot()                        # the Fig. 6 table and figure
    trial = dp.datasets.reference_subject()        # the shipped (synthetic) subject
    table = dp.fit(trial)                          # gains per step, flags, standard errors
    table.plot()

The modules follow the data: ``anthropometrics`` -> ``model`` -> ``controller`` -> ``simulation``
-> ``metrics`` / ``analysis`` -> ``fitting`` -> ``studies``, with ``io``, ``plots`` and ``cli`` at
the edges. Names are imported when first used, so that ``import dipfit`` (and ``dipfit --help``)
stays quick.
"""

from importlib import import_module

#: Public name -> module that defines it (a module itself where the name is the module).
_NAMES = {
    "Body": "dipfit.anthropometrics", "Segment": "dipfit.anthropometrics", "Foot": "dipfit.anthropometrics",
    "PAPER_SUBJECT": "dipfit.anthropometrics",
    "DIP": "dipfit.model", "GRAVITY": "dipfit.model", "STATE_NAMES": "dipfit.model", "Linearization": "dipfit.model",
    "ClosedLoop": "dipfit.controller", "Gains": "dipfit.controller", "DEFAULT_GAINS": "dipfit.controller",
    "GAIN_NAMES": "dipfit.controller", "Takeover": "dipfit.controller", "PaperClamp": "dipfit.controller",
    "PaperHip": "dipfit.controller", "LinearPassive": "dipfit.controller", "RienerEdrich": "dipfit.controller",
    "CubicPassive": "dipfit.controller",
    "stepped": "dipfit.protocols", "chirp": "dipfit.protocols",
    "simulate": "dipfit.simulation", "Simulation": "dipfit.simulation", "SimulationResult": "dipfit.simulation",
    "simulate_ensemble": "dipfit.ensemble", "Ensemble": "dipfit.ensemble", "MotorNoise": "dipfit.noise",
    "analyze": "dipfit.analysis", "Analysis": "dipfit.analysis",
    "fit": "dipfit.fitting", "FitOptions": "dipfit.fitting", "FitResult": "dipfit.fitting",
    "GainTable": "dipfit.fitting", "Bounds": "dipfit.fitting", "Status": "dipfit.fitting", "Flag": "dipfit.fitting",
    "read_trial": "dipfit.io", "write_trial": "dipfit.io", "Trial": "dipfit.io",
    "read_c3d": "dipfit.io.c3d",
    "DipfitError": "dipfit.errors", "BodyError": "dipfit.errors", "DataError": "dipfit.errors",
    "DipfitWarning": "dipfit.errors", "DataWarning": "dipfit.errors",
    "UsageError": "dipfit.errors", "FitError": "dipfit.errors", "ControllerError": "dipfit.errors",
    "datasets": "dipfit.datasets",
}

__all__ = ["__version__", *sorted(_NAMES)]


def _version() -> str:
    """The installed distribution's version (importlib.metadata costs 0.05 s to import: only
    when asked)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dipfit")
    except PackageNotFoundError:  # running from a source tree that was not installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    module_name = _NAMES.get(name)
    if module_name is None:
        raise AttributeError(f"module 'dipfit' has no attribute {name!r}")
    module = import_module(module_name)
    value = module if module_name.rsplit(".", 1)[-1] == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_NAMES) | {"__version__"})
