"""Progress of long work: one callback signature for fits, the demo, studies and cohorts.

Every long-running dipfit function takes ``progress``, a callable ``progress(done, total, message)``:
``done`` of ``total`` units (steps, subjects, grid points) are finished and ``message`` says what
just happened; ``total = 0`` is a note inside the current unit (an Ipopt iteration report). Two
ready-made ones:

- [`lines`][dipfit.progress.lines]: one printed line per call, ``[done/total] message`` (logs,
  files, pipes and tests);
- [`bar`][dipfit.progress.bar]: a tqdm progress bar with the elapsed time and an estimate of the
  time left, the messages printed above it (a terminal).

The command line uses the bar when stderr is a terminal and lines otherwise;
[`watched`][dipfit.progress.watched] gives the bar where a person watches (a terminal or a
notebook), which is what [`dipfit.fit`][dipfit.fitting.api.fit] shows by default.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TextIO

__all__ = ["Progress", "bar", "lines", "silent", "watched"]

#: ``progress(done, total, message)``: ``done`` of ``total`` units finished (``total = 0``: a note).
Progress = Callable[[int, int, str], None]


def lines(stream: TextIO | None = None, *, indent: str = "") -> Progress:
    """A progress callback printing one line per call.

    Parameters
    ----------
    stream : file, optional
        Where to print (default ``sys.stdout`` at the time of each call).
    indent : str
        Put before every line (nested work).

    Returns
    -------
    Progress
        ``progress(done, total, message)`` printing ``[done/total] message``, or ``message``
        alone for a note (``total = 0``).
    """

    def report(done: int, total: int, message: str) -> None:
        text = f"[{done}/{total}] {message}" if total else message
        print(indent + text, file=stream or sys.stdout, flush=True)

    return report


def silent(done: int, total: int, message: str) -> None:
    """A progress callback that says nothing.

    Parameters
    ----------
    done, total : int
        Ignored.
    message : str
        Ignored.
    """


class bar:
    """A tqdm progress bar as a progress callback: elapsed time, rate and time left.

    The bar's total follows the latest ``total`` given (a fit's steps, then its further starts);
    each message of a finished unit is printed above the bar (on stdout), notes (``total = 0``)
    are shown beside it. Use as a context manager, or call ``close()`` at the end.

    Parameters
    ----------
    description : str
        The bar's label (``"fit"``, ``"cohort"``).
    stream : file, optional
        Where the bar is drawn (default ``sys.stderr``).
    """

    def __init__(self, description: str = "", stream: TextIO | None = None) -> None:
        import shutil

        from tqdm.auto import tqdm

        # tqdm's monitor thread (it only retunes bars updated too rarely) would be a second Python
        # thread, and a fit's profile checks and figures are forked only without one: this bar's
        # class has none, leaving tqdm's own setting alone.
        quiet = type("MonitorlessTqdm", (tqdm,), {"monitor_interval": 0})
        width = shutil.get_terminal_size((100, 20)).columns or 100  # a pseudo-terminal may say 0
        self._tqdm = quiet(total=None, desc=description, file=stream or sys.stderr, unit="step", ncols=width,
                          bar_format="{desc}: {n_fmt}/{total_fmt} |{bar}| {elapsed}<{remaining} {postfix}",
                          leave=True, disable=False)

    def __call__(self, done: int, total: int, message: str) -> None:
        if not total:
            self._tqdm.set_postfix_str(message[:80], refresh=True)
            return
        if self._tqdm.total != total:
            self._tqdm.reset(total=total)
        self._tqdm.write(f"[{done}/{total}] {message}", file=sys.stdout)  # results to stdout, the bar beside
        self._tqdm.set_postfix_str("", refresh=False)
        self._tqdm.update(max(done - self._tqdm.n, 0))

    def close(self) -> None:
        """Finish the bar (it stays on the screen)."""
        self._tqdm.close()

    def __enter__(self) -> bar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def for_terminal(description: str, stream: TextIO | None = None) -> lines | bar:
    """The command line's choice: a bar when ``stream`` (default stderr) is a terminal, else lines.

    Parameters
    ----------
    description : str
        The bar's label.
    stream : file, optional
        The terminal to test (default ``sys.stderr``).

    Returns
    -------
    Progress
        A [`bar`][dipfit.progress.bar] or [`lines`][dipfit.progress.lines] callback.
    """
    return watched(description, stream) or lines()


def _in_notebook() -> bool:
    """Whether this process is a Jupyter kernel (IPython loaded with a kernel application)."""
    ipython = sys.modules.get("IPython")
    shell = getattr(ipython, "get_ipython", lambda: None)() if ipython is not None else None
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def watched(description: str, stream: TextIO | None = None) -> bar | None:
    """A [`bar`][dipfit.progress.bar] where a person watches: ``stream`` (default stderr) is a
    terminal, or this is a notebook's kernel; None elsewhere (scripts piped to files, workers).

    Parameters
    ----------
    description : str
        The bar's label.
    stream : file, optional
        The terminal to test (default ``sys.stderr``).

    Returns
    -------
    bar or None
    """
    stream = stream or sys.stderr
    if _in_notebook() or getattr(stream, "isatty", lambda: False)():
        return bar(description, stream)
    return None
