"""Figures drawn by forked worker processes while the caller goes on (the command line's jobs).

Importing matplotlib and drawing a figure take about as long as a stepped simulation and its
tables (``dipfit simulate``: 0.5 s of imports and 0.3-0.4 s a figure, against 0.4 s of
simulation and 0.15 s of CSV). A ``Figures`` opened with
``parallel=True`` forks a worker that imports ``dipfit.plots`` while the caller simulates; each
figure handed to it is then drawn by a process of its own, forked from the worker (matplotlib
already imported), while the caller writes its tables. On the two cores of a small machine the
figures cost the command little more than the longest of them.

Nothing is left half-done. The workers write only the files they are given (the command's
staging folder); ``close`` returns once every figure is written
and raises the first failure (an ``OSError`` as itself, so that a full disk is the command's
one-line error); leaving the ``with`` block on an exception (Ctrl-C included) kills the workers
(their own process group, so no grandchild outlives them) and reaps them before the caller's
clean-up removes the folder. A worker whose parent dies finds the end of its pipe and exits.

The figures and their data go to the worker through a pipe as JSON and raw arrays (no pickle):
a [`SimulationResult`][dipfit.simulation.SimulationResult], a
[`FitResult`][dipfit.fitting.api.FitResult] (the fields its figure reads), a mapping of column
arrays, an array, numbers, strings, None and tuples. A worker runs one drawing process a core at
a time. Warnings a worker raises are raised again in the caller.

Forking is used only where it is safe and cheap: Linux, no other Python thread running, and no
pyplot (a notebook's or a GUI's figures stay in their process). Anywhere else, and with
``parallel=False``, each figure is drawn at once in the calling process; the files are the same.
"""

from __future__ import annotations

import builtins
import dataclasses
import gc
import json
import os
import queue
import signal
import struct
import sys
import threading
import traceback
import types
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from dipfit import _forking

if TYPE_CHECKING:
    import numpy as np

__all__ = ["Figures", "can_fork"]

_LENGTH = struct.Struct("<Q")
#: Drawing processes a worker runs at once: one a core (a fit's dozen figures, a cohort's more).
_DRAWING_AT_ONCE = _forking.processes()


def can_fork() -> bool:
    """Whether figures can be drawn in forked workers here: where work can be forked
    (``dipfit._forking.can_fork``: Linux, one Python thread) and
    pyplot is not imported."""
    return _forking.can_fork() and "matplotlib.pyplot" not in sys.modules


# -- messages: JSON with the arrays as raw bytes after it ---------------------------------------
def _encode(value, arrays: list[np.ndarray]):
    import numpy as np

    from dipfit.simulation import SimulationResult

    if isinstance(value, np.ndarray):
        arrays.append(np.ascontiguousarray(value))
        return {"$array": len(arrays) - 1}
    fitting = sys.modules.get("dipfit.fitting.api")  # loaded wherever a FitResult exists (not by simulate)
    if fitting is not None and isinstance(value, fitting.FitResult):
        # What fit_figure reads of a step's fit (its extra, schedule and correlations stay here).
        fields = {name: getattr(value, name) for name in _FIT_FIELDS}
        fields["gains"] = None if value.gains is None else value.gains.to_vector()
        fields["flags"] = {str(k): str(v) for k, v in value.flags.items()}
        return {"$fit": _encode(fields, arrays)}
    if isinstance(value, SimulationResult):
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        fields["protocol"] = dataclasses.asdict(value.protocol)
        fields["gains"] = value.gains.to_vector()
        return {"$result": _encode(fields, arrays)}
    if isinstance(value, dict):
        return {"$dict": {str(k): _encode(v, arrays) for k, v in value.items()}}
    if isinstance(value, tuple | list):
        return {"$tuple": [_encode(v, arrays) for v in value]}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"a figure's argument cannot be sent to a worker: {type(value).__name__}")


class _Result(types.SimpleNamespace):
    """A [`SimulationResult`][dipfit.simulation.SimulationResult]'s fields as a worker's figures read
    them: its arrays, ``protocol`` (a Protocol), ``heel``, ``toe``, ``saturation``, ``extra``, and
    ``gains`` as the vector of ``Gains.to_vector``. The class itself lives in ``dipfit.simulation``,
    whose CasADi stack the worker does not import (0.1 s before it could draw); the figure
    functions read fields only, and a test draws every figure both ways and compares the files."""


_FIT_FIELDS = ("frequency", "success", "status", "message", "rmse_deg", "time", "measured", "fitted", "names")


class _Gains:
    """A step's gains as a worker's fit figure reads them: ``to_vector()``."""

    def __init__(self, vector: np.ndarray) -> None:
        self._vector = vector

    def to_vector(self) -> np.ndarray:
        return self._vector


class _Fit(types.SimpleNamespace):
    """A [`FitResult`][dipfit.fitting.api.FitResult]'s fields as [`fit_figure`][dipfit.plots.fit_figure]
    reads them (``_FIT_FIELDS``, ``flags``, and ``gains`` with its ``to_vector``); a test draws the
    figure both ways and compares the files."""


def _decode(value, arrays: list[np.ndarray]):
    if not isinstance(value, dict):
        return value
    if "$array" in value:
        return arrays[value["$array"]]
    if "$tuple" in value:
        return tuple(_decode(v, arrays) for v in value["$tuple"])
    if "$dict" in value:
        return {k: _decode(v, arrays) for k, v in value["$dict"].items()}
    if "$fit" in value:
        fields = _decode(value["$fit"], arrays)
        fields["gains"] = None if fields["gains"] is None else _Gains(fields["gains"])
        return _Fit(**fields)
    from dipfit.protocols import Protocol

    fields = _decode(value["$result"], arrays)
    fields["protocol"] = Protocol(**fields["protocol"])
    return _Result(**fields)


def _message(header: dict, arrays: list[np.ndarray]) -> bytes:
    header = {**header, "arrays": [[a.dtype.str, list(a.shape)] for a in arrays]}
    text = json.dumps(header).encode()
    return b"".join([_LENGTH.pack(len(text)), text, *(a.tobytes() for a in arrays)])


def _read_exactly(fd: int, size: int) -> bytes | None:
    """``size`` bytes from ``fd``; None at the end of the pipe before the first byte."""
    parts, left = [], size
    while left:
        part = os.read(fd, min(left, 1 << 20))
        if not part:
            if left == size:
                return None
            raise EOFError("a worker's pipe ended inside a message")
        parts.append(part)
        left -= len(part)
    return b"".join(parts)


def _read_message(fd: int) -> tuple[dict, list[np.ndarray]] | None:
    import numpy as np

    prefix = _read_exactly(fd, _LENGTH.size)
    if prefix is None:
        return None
    header = json.loads(_read_exactly(fd, _LENGTH.unpack(prefix)[0]))
    arrays = []
    for dtype, shape in header.pop("arrays"):
        dtype = np.dtype(dtype)
        size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        data = _read_exactly(fd, size) if size else b""
        arrays.append(np.frombuffer(data, dtype=dtype).reshape(shape))
    return header, arrays


# -- the processes ------------------------------------------------------------------------------
def _draw(path: str | Path, figure: str, args: tuple, options: dict) -> None:
    from dipfit import plots

    plots.save(getattr(plots, figure)(*args, **options), path)


def _failure(exc: BaseException) -> dict:
    """A failure as the status a worker sends its parent."""
    status = {"ok": False, "type": type(exc).__name__,
              "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}
    if isinstance(exc, OSError):
        status.update(errno=exc.errno, strerror=exc.strerror, filename=None if exc.filename is None
                      else str(exc.filename))
    return status


def _write_status(fd: int, status: dict) -> None:
    data = json.dumps(status).encode()
    while data:
        data = data[os.write(fd, data):]


def _read_status(fd: int) -> dict | None:
    data = _forking.read_to_end(fd)
    return json.loads(data) if data else None


def _child(work, status_fd: int) -> None:
    """Run ``work()`` in this forked process, send its status (with the warnings) and exit.

    ``work`` returns None or a status of its own (the worker's: its drawing processes')."""
    code = 1
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                status = work() or {"ok": True}
            except BaseException as exc:  # a failure goes to the parent, which raises it
                status = _failure(exc)
        status["warnings"] = status.get("warnings", []) + [
            [w.category.__name__, str(w.message), w.filename, w.lineno] for w in caught]
        _write_status(status_fd, status)
        code = 0 if status["ok"] else 1
    finally:
        os._exit(code)  # never the parent's clean-up: its with-blocks, atexit, buffered output


def _fork(work) -> tuple[int, int]:
    """(pid, status fd) of a forked process running ``work``."""
    read_fd, write_fd = os.pipe()
    try:
        pid = _forking.fork()
    except OSError:
        os.close(read_fd)
        os.close(write_fd)
        raise
    if pid == 0:
        os.close(read_fd)
        _child(work, write_fd)
    os.close(write_fd)
    return pid, read_fd


def _worker(jobs_fd: int) -> dict:
    """The worker: import the plots, then fork a drawing process for each figure sent; returns
    the first failure of its drawing processes (or success), with all their warnings."""
    os.setpgid(0, 0)  # its own process group, which the parent kills on a failure
    # No garbage collection in the worker and its drawing processes: importing matplotlib spends
    # a tenth of its time (0.06-0.1 s) collecting, and each process lives for one command, then
    # exits without freeing anything.
    gc.disable()
    # While the parent simulates: the figures' modules, the backend and PNG writer that saving a
    # figure imports, the font every label uses; each drawing process inherits them.
    from matplotlib.backends import backend_agg  # noqa: F401
    from matplotlib.font_manager import FontProperties, findfont, get_font
    from PIL import PngImagePlugin  # noqa: F401

    import dipfit.plots
    import dipfit.protocols  # noqa: F401  (what a result's protocol is decoded into)

    get_font(findfont(FontProperties()))

    drawing, finished, outcome, caught = [], [], {"ok": True}, []
    while (message := _read_message(jobs_fd)) is not None:
        header, arrays = message
        args = _decode(header["args"], arrays)
        options = _decode(header["options"], arrays)
        while len(drawing) - len(finished) >= _DRAWING_AT_ONCE:  # one process a core at most
            finished.append(_finish(*drawing[len(finished)]))
        try:
            drawing.append(_fork(lambda h=header, a=args, o=options: _draw(h["path"], h["figure"], a, o)))
        except OSError:  # no process to fork: the worker draws it (a failure propagates as any other)
            _draw(header["path"], header["figure"], args, options)
    finished += [_finish(pid, fd) for pid, fd in drawing[len(finished):]]
    for status in finished:
        caught += status.pop("warnings", [])
        if not status["ok"] and outcome["ok"]:
            outcome = status
    return {**outcome, "warnings": caught}


def _finish(pid: int, fd: int) -> dict:
    """The status of a drawing process, once it has exited (reaped)."""
    status = _read_status(fd) or {"ok": False, "type": "RuntimeError", "traceback": "a drawing process died"}
    os.close(fd)
    os.waitpid(pid, 0)
    return status


def _category(name: str) -> type[Warning]:
    category = getattr(builtins, name, None)
    return category if isinstance(category, type) and issubclass(category, Warning) else UserWarning


def _raise(status: dict, figure_names: list[str]) -> None:
    if status.get("errno") is not None:
        raise OSError(status["errno"], status.get("strerror") or "", status.get("filename"))
    raise RuntimeError(f"drawing {', '.join(figure_names)} failed in a worker process:\n"
                       f"{status.get('traceback', '').rstrip()}")


class Figures:
    """Figures to draw, in forked workers (``parallel=True`` where ``can_fork``)
    or at once in this process.

    Use as ``with Figures(parallel=True) as figures: figures.draw(path, "steps_figure", steps)``;
    the block's end waits for every figure (``close``).

    Parameters
    ----------
    parallel : bool
        Fork a worker (where it is safe) that imports matplotlib at once and draws each figure in
        a process of its own; False draws every figure in the calling process.
    """

    def __init__(self, *, parallel: bool) -> None:
        self.parallel = parallel and can_fork()
        self._names: list[str] = []
        self._pid = None
        if not self.parallel:
            return
        try:
            jobs_read, jobs_write = os.pipe()
        except OSError:  # no descriptors left: draw here
            self.parallel = False
            return

        def worker() -> dict:
            os.close(jobs_write)
            return _worker(jobs_read)

        try:
            pid, self._status_fd = _fork(worker)
        except OSError:  # no process or memory to fork with: draw here
            os.close(jobs_read)
            os.close(jobs_write)
            self.parallel = False
            return
        os.close(jobs_read)
        try:
            os.setpgid(pid, pid)  # the worker does the same: one group to kill, whoever runs first
        except OSError:
            pass  # it already exited or set it
        self._pid, self._jobs_fd = pid, jobs_write
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._writer = threading.Thread(target=self._send, name="dipfit-figures", daemon=True)
        self._writer.start()

    def _send(self) -> None:
        """The writer thread: messages to the worker (which may still be importing matplotlib)."""
        try:
            while (data := self._queue.get()) is not None:
                view = memoryview(data)
                while view:
                    view = view[os.write(self._jobs_fd, view):]
        except OSError:
            pass  # the worker is gone: close() reports it
        finally:
            os.close(self._jobs_fd)

    def draw(self, path: str | Path, figure: str, /, *args, **options) -> None:
        """Draw ``dipfit.plots.<figure>(*args, **options)`` and save it to ``path`` (PNG).

        Parameters
        ----------
        path : str or Path
            The file to write.
        figure : str
            The name of a figure function of [`dipfit.plots`][dipfit.plots].
        *args, **options
            Its arguments: SimulationResults, FitResults, mappings of column arrays, arrays,
            numbers, strings, None, tuples.
        """
        self._names.append(Path(path).name)
        if not self.parallel:
            _draw(path, figure, args, options)
            return
        arrays: list = []
        header = {"path": str(path), "figure": figure, "args": _encode(args, arrays),
                  "options": _encode(options, arrays)}
        self._queue.put(_message(header, arrays))

    def close(self) -> None:
        """Wait until every figure is written; raise the first failure (an OSError as itself).

        Raises
        ------
        OSError
            If a figure could not be written (the worker's error, with its errno and file).
        RuntimeError
            If drawing a figure failed otherwise (the worker's traceback in the message).
        """
        if self._pid is None:
            return
        try:
            self._queue.put(None)
            self._writer.join()
            status = _read_status(self._status_fd)
        except BaseException:  # Ctrl-C while waiting: the workers go too
            self.abort()
            raise
        self._reap()
        if status is None:
            status = {"ok": False, "type": "RuntimeError", "traceback": "the figure worker died"}
        for category, message, filename, lineno in status.get("warnings", []):
            warnings.warn_explicit(message, _category(category), filename, lineno)
        if not status["ok"]:
            _raise(status, self._names)

    def abort(self) -> None:
        """Kill the workers and reap them (nothing of theirs runs after this returns)."""
        if self._pid is None:
            return
        for kill in (os.killpg, os.kill):  # the group; the worker alone if it has none yet
            try:
                kill(self._pid, signal.SIGKILL)
                break
            except OSError:
                continue
        self._queue.put(None)
        self._writer.join()
        self._reap()

    def _reap(self) -> None:
        os.close(self._status_fd)
        os.waitpid(self._pid, 0)
        self._pid = None

    def __enter__(self) -> Figures:
        return self

    def __exit__(self, kind, value, tb) -> bool:
        if kind is None:
            self.close()
        else:
            self.abort()
        return False
