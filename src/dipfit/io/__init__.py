"""Files in and out: trials, subjects and gains, C3D motion capture, force plates, static
trials, and the output folders the commands write.

- [`dipfit.io.trial`][dipfit.io.trial]: the trial format (CSV + JSON sidecar), reading with validation;
- [`dipfit.io.files`][dipfit.io.files]: subject and gains JSON, CSV tables;
- [`dipfit.io.outputs`][dipfit.io.outputs]: output folders written all-or-nothing;
- [`dipfit.io.c3d`][dipfit.io.c3d], [`dipfit.io.forceplate`][dipfit.io.forceplate],
  [`dipfit.io.static`][dipfit.io.static], [`dipfit.io.tables`][dipfit.io.tables]: lab files.

Names are imported when first used (as in ``dipfit`` itself): ``dipfit simulate`` writes its
tables and folders without importing pandas, which only the trial format needs (0.3 s).
"""

from importlib import import_module

#: Public name -> module that defines it.
_NAMES = {
    "DataError": "dipfit.errors",
    "Trial": "dipfit.io.trial",
    "detect_steps": "dipfit.io.trial",
    "load_gains": "dipfit.io.files",
    "load_subject": "dipfit.io.files",
    "output_folder": "dipfit.io.outputs",
    "read_json": "dipfit.io.files",
    "read_trial": "dipfit.io.trial",
    "write_table": "dipfit.io.files",
    "write_trial": "dipfit.io.trial",
}

#: The sub-modules, reachable as attributes once imported (``dipfit.io.trial``).
_MODULES = ("c3d", "files", "forceplate", "lab", "markers", "opensim", "outputs", "static", "tables", "trial")

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    module_name = _NAMES.get(name)
    if module_name is None:
        if name not in _MODULES:
            raise AttributeError(f"module 'dipfit.io' has no attribute {name!r}")
        return import_module(f"dipfit.io.{name}")  # the import binds it here
    value = getattr(import_module(module_name), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_NAMES) | set(_MODULES))
