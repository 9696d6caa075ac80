"""dipfit's errors: one base class, so that a caller can catch anything dipfit refused.

Every error dipfit raises on bad input derives from [`DipfitError`][dipfit.errors.DipfitError]
and from the built-in that fits it (``ValueError`` for a bad value, ``RuntimeError`` for a
computation that could not be carried out), so ``except ValueError`` keeps working. Each message
names the quantity or file, the value with its unit and the fix. The command line turns a
``DipfitError`` (or an ``OSError``) into one line and exit status 2; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "BodyError",
    "CommandError",
    "ControllerError",
    "DataError",
    "DataWarning",
    "DesignError",
    "DipfitError",
    "DipfitWarning",
    "FitError",
    "NoiseError",
    "OutputError",
    "ProtocolError",
    "ReportError",
    "SchedulerError",
    "UsageError",
]


class DipfitError(Exception):
    """Base of every error dipfit raises on purpose."""


class BodyError(DipfitError, ValueError):
    """An impossible or implausible body parameter. The message names field, value, unit, fix."""


class DataError(DipfitError, ValueError):
    """A file that cannot be used; the message names the file, the problem and the fix."""


class ControllerError(DipfitError, ValueError):
    """Impossible controller parameters (negative gains, unknown strategy, gains that cannot
    hold the body upright, ...)."""


class ProtocolError(DipfitError, ValueError):
    """A protocol that cannot be built (non-positive frequency, empty list, absurd length, ...)."""


class NoiseError(DipfitError, ValueError):
    """Noise that cannot be simulated as asked (a negative intensity, sensor noise without a
    correlation time, a seed that is not a whole number, ...)."""


class FitError(DipfitError, ValueError):
    """A fit that cannot be set up as asked (a step too short, unknown parameters, ...)."""


class DesignError(DipfitError, ValueError):
    """An experiment design that cannot be computed as asked (a twin that falls, an unknown
    criterion, a budget no safe step fits in, ...); the message names the problem and the fix."""


class CommandError(DipfitError, ValueError):
    """A problem with what the user asked the command line for, reported as one line."""


class OutputError(DipfitError, ValueError):
    """An output folder that cannot be written as asked: a file there that dipfit did not write
    would be replaced, an input would be overwritten, another run is writing into it, or the
    folder cannot be created. The message names the folder and file, and the fix."""


class ReportError(DipfitError, ValueError):
    """A report that cannot be made: a folder that is neither a fit nor a cohort, a file of it
    missing or damaged, fits of different trials set side by side. The message names the folder
    or file and the fix."""


class SchedulerError(DipfitError, ConnectionError):
    """A Dask scheduler that is not one, cannot be reached, or was lost during a run; the message
    names ``--scheduler``, the address and what was kept."""


class UsageError(DipfitError, TypeError):
    """A dipfit function given the wrong kind of object (a Body where a ClosedLoop is due, ...);
    the message names what was given and how to make what is due."""


class DipfitWarning(UserWarning):
    """Base of every warning dipfit gives: something it accepted but doubts. The command line
    prints each as one line on stderr, ``dipfit COMMAND: warning: ...``."""


class DataWarning(DipfitWarning):
    """Data that were read but that a check doubts without proving wrong (angles that are not
    standing sway of the subject, ...); the message names the file, what was seen and what to
    check. Also kept in ``Trial.notes``."""
