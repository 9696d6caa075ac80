"""Work side by side, in one place with its rules: forked processes, the figure workers, and the
task runners on joblib workers or a Dask cluster.

Three kinds of parallel work, each with the constraints that keep it safe kept here, so that the
command line, the jobs, the fits and the studies only call this module:

- **Forks** ([`fork_map`][dipfit.parallel.fork_map], [`background`][dipfit.parallel.background]):
  independent pieces of one computation in forked processes (Linux). A fit's profile checks (one
  a step, 0.5-0.7 s each on the 12-step trial) are independent and use CasADi's compiled
  functions and NumPy on arrays the process already holds. Forked, each child inherits them
  without pickling or rebuilding; only the (small) answers come back, pickled through a pipe
  from a process of our own. The rule: work is forked only where it is safe
  ([`can_fork`][dipfit.parallel.can_fork]): Linux, and no other Python thread running (a
  notebook's kernel, a Dask or joblib worker's threads, a progress bar's monitor); elsewhere, and
  on one core, the plain loop runs. A pool's worker forks within its share of the cores
  ([`in_share_of`][dipfit.parallel.in_share_of], [`processes`][dipfit.parallel.processes]).
  Nothing outlives the call: a child that fails sends its exception, which is raised here; an
  interrupt (Ctrl-C, SIGTERM through the command line's handler) kills and reaps every child
  before it propagates. Children end with ``os._exit`` (never the parent's buffered output, its
  ``atexit`` or its ``with`` blocks).
- **Figure workers** ([`Figures`][dipfit.parallel.Figures]): the command line's figures drawn
  by forked processes while the caller goes on (below).
- **Tasks** ([`run_tasks`][dipfit.parallel.run_tasks]): ``function(*task)`` for every task, in
  this process, on joblib worker processes (each forking within its share of the cores) or on a
  Dask cluster (``tcp://HOST:PORT`` or a local one), with the scheduler's address checked
  ([`check_scheduler_address`][dipfit.parallel.check_scheduler_address],
  [`probe_scheduler`][dipfit.parallel.probe_scheduler]) and a lost worker or scheduler as one
  line (a [`SchedulerError`][dipfit.errors.SchedulerError]).

**The figure workers.** Importing matplotlib and drawing a figure take about as long as a stepped simulation and its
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
pyplot (a notebook's or a GUI's figures stay in their process;
[`can_fork_figures`][dipfit.parallel.can_fork_figures]). Anywhere else, and with
``parallel=False``, each figure is drawn at once in the calling process; the files are the same.

This module imports no stage above it: matplotlib and ``dipfit.plots`` are imported in the
figure worker, joblib and Dask when tasks are run, and the results a figure is given are
recognised by the modules already loaded that define them.
"""

from __future__ import annotations

import builtins
import contextlib
import dataclasses
import gc
import json
import os
import pickle
import queue
import signal
import socket
import struct
import sys
import threading
import time
import traceback
import types
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from dipfit.errors import CommandError, SchedulerError

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "NO_WORKER_TIMEOUT_S",
    "POLL_S",
    "SCHEDULER_TIMEOUT_S",
    "Background",
    "Figures",
    "background",
    "can_fork",
    "can_fork_figures",
    "check_scheduler",
    "check_scheduler_address",
    "fork",
    "fork_map",
    "in_share_of",
    "probe_scheduler",
    "processes",
    "read_to_end",
    "run_tasks",
]


# -- forks ---------------------------------------------------------------------------------------

#: The cores this process's forks may use, where it is one of a pool's workers side by side on
#: this machine (``in_share_of``); None: all of its cores.
_share: int | None = None


def processes() -> int:
    """The cores this process may run on (its share of them in a pool's worker).

    Returns
    -------
    int
        At least 1.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return cores if _share is None else max(1, min(cores, _share))


def in_share_of(cores: int, function: Callable, *args) -> object:
    """``function(*args)`` with this process's forks held to ``cores`` cores.

    For a pool's worker, one of several on a machine: a cohort's ``--jobs 2`` on two cores ran
    four processes when each worker's fit forked its second chain and its profile checks.

    Parameters
    ----------
    cores : int
        The worker's share of the machine's cores (at least 1).
    function : callable
        What the worker runs, with ``args``.

    Returns
    -------
    object
        What ``function`` returns.
    """
    global _share
    before, _share = _share, max(1, int(cores))
    try:
        return function(*args)
    finally:
        _share = before


def can_fork() -> bool:
    """Whether work can be forked here: Linux, fork available, no other Python thread running.

    Returns
    -------
    bool
    """
    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


def fork() -> int:
    """``os.fork()``, without the warning Python 3.12+ gives in a process with threads: the only
    other threads here are OpenBLAS's, which it stops before a fork (pthread_atfork) and restarts.

    Returns
    -------
    int
        0 in the child, the child's pid in the parent.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return os.fork()


def read_to_end(fd: int) -> bytes:
    """Every byte from ``fd`` until its writers have closed it (a child's answer).

    Parameters
    ----------
    fd : int
        The read end of a pipe.

    Returns
    -------
    bytes
        What was written (empty if nothing was).
    """
    parts = []
    while part := os.read(fd, 1 << 16):
        parts.append(part)
    return b"".join(parts)


def _child(work: Callable, read_fd: int, write_fd: int) -> None:
    """A forked child's whole life: ``work()``, its answer (or exception) pickled to ``write_fd``,
    then ``os._exit`` (never the parent's buffered output, atexit or with blocks)."""
    code = 1
    try:
        os.close(read_fd)
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # the parent reports an interrupt
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        try:
            answer = ("ok", work())
        except Exception as exc:  # sent to the parent, which raises it
            answer = ("failed", exc)
        try:
            data = pickle.dumps(answer)
        except Exception as exc:  # an answer or exception that does not pickle
            data = pickle.dumps(("failed", RuntimeError(f"a forked process's answer: {exc!r}")))
        view = memoryview(data)
        while view:
            view = view[os.write(write_fd, view):]
        code = 0
    finally:
        os._exit(code)


class Background:
    """``fn()`` running in a forked child (``background``).

    Parameters
    ----------
    pid : int
        The child's process id.
    fd : int
        The read end of the pipe the child writes its pickled result to.
    """

    def __init__(self, pid: int, fd: int) -> None:
        self.pid, self.fd = pid, fd

    def result(self) -> object:
        """Wait for the child and return what ``fn()`` returned (or raise what it raised).

        Returns
        -------
        object
            ``fn()``'s value, unpickled.
        """
        try:
            data = read_to_end(self.fd)
        except BaseException:  # an interrupt while waiting: the child must not run on to its end
            self._reap(kill=True)
            raise
        self._reap(kill=False)
        state, value = pickle.loads(data) if data else ("failed", RuntimeError("a forked process died"))
        if state != "ok":
            raise value
        return value

    def _reap(self, *, kill: bool) -> None:
        """Kill (if asked), close the pipe and wait for the child; each step at most once, so that
        a second interrupt inside it neither closes the descriptor twice nor leaves a zombie."""
        if self.pid is None:
            return
        if kill:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except OSError:
                pass
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)
        os.waitpid(self.pid, 0)
        self.pid = None


@contextlib.contextmanager
def background(fn: Callable) -> Iterator[Background | None]:
    """``fn()`` in a forked child while the caller goes on; ``job.result()`` waits for it.

    Yields None where forking is not safe or there is one core: the caller then runs ``fn()``
    itself. A child whose result was not taken (the caller failed, or was interrupted) is killed
    and reaped on the way out: nothing outlives the block.

    Parameters
    ----------
    fn : callable
        Called without arguments in the child; its result must pickle.

    Yields
    ------
    Background or None
        The running child, or None.
    """
    job = _start(fn) if processes() >= 2 and can_fork() else None
    try:
        yield job
    finally:
        if job is not None:
            job._reap(kill=True)


def _start(fn: Callable) -> Background | None:
    """A forked child running ``fn()``, or None where no pipe or process could be made."""
    try:
        read_fd, write_fd = os.pipe()
    except OSError:  # no descriptors left
        return None
    try:
        pid = fork()
    except OSError:  # no process or memory to fork with
        os.close(read_fd)
        os.close(write_fd)
        return None
    if pid == 0:
        _child(fn, read_fd, write_fd)
    os.close(write_fd)
    return Background(pid, read_fd)


def fork_map(fn: Callable, items: Sequence, *, jobs: int | None = None,
             weights: Sequence[float] | None = None) -> list:
    """``[fn(item) for item in items]``, the items shared among up to ``jobs`` processes: this
    one and ``jobs - 1`` forked children.

    Parameters
    ----------
    fn : callable
        Called on each item; a child's results must pickle.
    items : sequence
        The work, in order.
    jobs : int, optional
        Processes at most, this one included; default one a core
        (``processes``).
    weights : sequence of float, optional
        Each item's expected cost: the shares are balanced by it (the largest item first to the
        least loaded share). Default: every ``jobs``-th item to the same share.

    Returns
    -------
    list
        The results in the order of ``items``.

    Raises
    ------
    Exception
        The first failure, as raised by ``fn``: of this process's share, then of each child's
        (in the order of the items it held).
    """
    jobs = min(jobs or processes(), len(items))
    if jobs < 2 or not can_fork():
        return [fn(item) for item in items]
    shares = _shares(len(items), jobs, weights)
    children: list[Background] = []
    try:
        for share in shares[1:]:  # a child: its share of the items, then its answer, then exit
            child = _start(lambda share=share: [fn(items[i]) for i in share])
            if child is None:  # fewer processes than asked could start: the plain loop
                break
            children.append(child)
        if len(children) == jobs - 1:
            out: list = [None] * len(items)
            for i in shares[0]:  # this process's own share while the children run
                out[i] = fn(items[i])
            for share, child in zip(shares[1:], children, strict=True):
                for i, value in zip(share, child.result(), strict=True):
                    out[i] = value
            return out
    finally:
        for child in children:  # the rest killed and reaped, whatever happened
            child._reap(kill=True)
    return [fn(item) for item in items]


def _shares(n: int, jobs: int, weights: Sequence[float] | None) -> list[list[int]]:
    """The item indices of each of ``jobs`` shares, each in ascending order."""
    if weights is None:
        return [list(range(c, n, jobs)) for c in range(jobs)]
    shares: list[list[int]] = [[] for _ in range(jobs)]
    loads = [0.0] * jobs
    for i in sorted(range(n), key=lambda i: -float(weights[i])):
        c = loads.index(min(loads))
        shares[c].append(i)
        loads[c] += float(weights[i])
    return [sorted(share) for share in shares]


# -- the figure workers --------------------------------------------------------------------------

_LENGTH = struct.Struct("<Q")
#: Drawing processes a worker runs at once: one a core (a fit's dozen figures, a cohort's more).
_DRAWING_AT_ONCE = processes()


def can_fork_figures() -> bool:
    """Whether figures can be drawn in forked workers here: where work can be forked
    (``can_fork``: Linux, one Python thread) and
    pyplot is not imported.

    Returns
    -------
    bool
    """
    return can_fork() and "matplotlib.pyplot" not in sys.modules


# -- messages: JSON with the arrays as raw bytes after it ---------------------------------------
def _encode(value, arrays: list[np.ndarray]):
    import numpy as np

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
    simulation = sys.modules.get("dipfit.simulation")  # loaded wherever a SimulationResult exists
    if simulation is not None and isinstance(value, simulation.SimulationResult):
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


_FIT_FIELDS = ("frequency", "success", "status", "message", "rmse_deg", "time", "measured", "fitted", "names",
               "lowband_excess")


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
    data = read_to_end(fd)
    return json.loads(data) if data else None


def _figure_child(work, status_fd: int) -> None:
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


def _fork_figure(work) -> tuple[int, int]:
    """(pid, status fd) of a forked process running ``work``."""
    read_fd, write_fd = os.pipe()
    try:
        pid = fork()
    except OSError:
        os.close(read_fd)
        os.close(write_fd)
        raise
    if pid == 0:
        os.close(read_fd)
        _figure_child(work, write_fd)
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
            drawing.append(_fork_figure(lambda h=header, a=args, o=options: _draw(h["path"], h["figure"], a, o)))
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
    """Figures to draw, in forked workers (``parallel=True`` where ``can_fork_figures``)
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
        self.parallel = parallel and can_fork_figures()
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
            pid, self._status_fd = _fork_figure(worker)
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


# -- tasks: joblib workers or a Dask cluster -----------------------------------------------------
#: Seconds to wait for a Dask scheduler to accept the connection and answer its handshake.
SCHEDULER_TIMEOUT_S = 10.0
#: Seconds a Dask scheduler may go without any worker before the run is given up.
NO_WORKER_TIMEOUT_S = 60.0
#: Seconds between checks of the cluster while waiting for fits.
POLL_S = 2.0


def check_scheduler_address(address: str) -> tuple[str, int] | None:
    """Refuse a ``--scheduler`` that is not ``tcp://HOST:PORT`` (or "local").

    Parameters
    ----------
    address
        The address given.

    Returns
    -------
    (str, int) or None
        (host, port), or None for "local".
    """
    if address == "local":
        return None
    fix = "give tcp://HOST:PORT as `dask scheduler` prints it (e.g. tcp://127.0.0.1:8786), or 'local'"
    parts = urlsplit(address)
    if parts.scheme != "tcp" or not parts.hostname or parts.path not in ("", "/") or parts.query:
        raise CommandError(f"--scheduler {address!r}: not a Dask scheduler address; {fix}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not port:
        raise CommandError(f"--scheduler {address!r}: no valid port (1-65535); {fix}")
    return parts.hostname, port


def probe_scheduler(address: str) -> None:
    """Check that a Dask scheduler answers at ``address`` before handing it to dask.

    A plain TCP connection first, so that a refused port or an unknown host is one line at once
    rather than retries until the Dask timeout. Then the handshake: a Dask scheduler sends its
    handshake frames as soon as it accepts a connection (measured: within 10 us), whereas a web
    server waits for a request, and ``Client(address, timeout=...)`` then waits for ever (the
    timeout covers the connection, not the handshake: a ``python -m http.server`` kept it
    waiting past 40 s with ``timeout=5``). No bytes within ``SCHEDULER_TIMEOUT_S``, or text,
    and it is not a Dask scheduler.

    Parameters
    ----------
    address
        The scheduler's address, ``tcp://host:port`` or ``host:port``.

    Raises
    ------
    SchedulerError
        If nothing answers there, or what answers is not a Dask scheduler.
    """
    host, port = check_scheduler_address(address)
    try:
        connection = socket.create_connection((host, port), timeout=SCHEDULER_TIMEOUT_S)
    except socket.gaierror:
        raise SchedulerError(f"--scheduler {address}: the host {host!r} is not known; check the address") from None
    except OSError as exc:
        what = ("connection refused: nothing listens there" if isinstance(exc, ConnectionRefusedError)
                else f"no answer within {SCHEDULER_TIMEOUT_S:g} s" if isinstance(exc, TimeoutError)
                else exc.strerror or str(exc))
        raise SchedulerError(f"--scheduler {address}: {what}; start a scheduler there (`dask scheduler`) "
                             "or use --scheduler local") from None
    with connection:
        first = _first_bytes(connection)
    if first is None:
        raise SchedulerError(f"--scheduler {address}: something listens there but sent no Dask handshake within "
                             f"{SCHEDULER_TIMEOUT_S:g} s (a web server?); give the address `dask scheduler` prints")
    if not first:
        raise SchedulerError(f"--scheduler {address}: the connection was closed at once; not a Dask scheduler, "
                             "or one refusing this client; check the address")
    text = first[:40].decode("ascii", "replace").strip()
    if first[:40].isascii() and text.isprintable():  # a banner, as SSH, SMTP or FTP servers send
        raise SchedulerError(f"--scheduler {address}: not a Dask scheduler (it says {text!r}); give the "
                             "address `dask scheduler` prints")
    if not _dask_framing(first):  # without this, dask read a huge frame length and ran out of memory
        raise SchedulerError(f"--scheduler {address} is not a Dask scheduler (it answered with bytes that are not "
                             "Dask's protocol); give the address `dask scheduler` prints")


def _first_bytes(connection: socket.socket) -> bytes | None:
    """The first bytes a server sends on connect: at least the 24 of a Dask message's header if
    they come within ``SCHEDULER_TIMEOUT_S``; None if nothing came, b"" if it closed at once."""
    deadline = time.monotonic() + SCHEDULER_TIMEOUT_S
    data = b""
    while len(data) < 24:
        connection.settimeout(max(deadline - time.monotonic(), 0.001))
        try:
            chunk = connection.recv(256)
        except TimeoutError:
            break
        except OSError:
            chunk = b""
        if not chunk:
            break
        data += chunk
    return None if not data and time.monotonic() >= deadline else data


#: Largest first message (bytes) taken for a Dask handshake (a real one is about 60 bytes).
_MAX_HANDSHAKE = 1 << 20


def _dask_framing(data: bytes) -> bool:
    """Whether ``data`` can begin a Dask TCP message: a little-endian uint64 length of the rest,
    then the number of frames (uint64) and their lengths, which add up to it (distributed's
    ``TCP.read`` and ``unpack_frames``); the first frame of the handshake is a msgpack map."""
    if len(data) < 24:
        return False
    total, frames = int.from_bytes(data[:8], "little"), int.from_bytes(data[8:16], "little")
    if not 16 <= total <= _MAX_HANDSHAKE or not 1 <= frames <= 64 or 8 * (1 + frames) > total:
        return False
    header_end = 8 + 8 * (1 + frames)
    if len(data) >= header_end:
        lengths = [int.from_bytes(data[16 + 8 * k: 24 + 8 * k], "little") for k in range(frames)]
        if 8 * (1 + frames) + sum(lengths) != total:
            return False
        if len(data) > header_end and lengths[0] and not (0x80 <= data[header_end] <= 0x8F
                                                          or data[header_end] in (0xDE, 0xDF)):
            return False
    return True


def check_scheduler(scheduler: str | None) -> None:
    """Refuse a ``--scheduler`` that is not an address, and probe a remote one, before anything is
    made (a wrong address then costs nothing); None (joblib) and "local" pass.

    Parameters
    ----------
    scheduler : str or None
        ``tcp://HOST:PORT``, ``"local"`` or None.

    Raises
    ------
    CommandError
        If ``scheduler`` is not a scheduler address.
    SchedulerError
        If nothing answers there, or what answers is not a Dask scheduler.
    """
    if scheduler is not None and check_scheduler_address(scheduler) is not None:
        probe_scheduler(scheduler)


@contextlib.contextmanager
def _quiet_dask():
    """Dask's own log lines off (a lost connection is logged as a traceback): dipfit says it in one."""
    import logging

    names = ["distributed", "tornado", "asyncio"]
    names += [n for n in logging.Logger.manager.loggerDict if n.startswith(("distributed.", "tornado."))]
    loggers = [logging.getLogger(name) for name in names]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


def run_tasks(function: Callable, tasks: list[tuple], *, jobs: int = 1, scheduler: str | None = None,
              on_result: Callable[[int, object], None] | None = None,
              lost: Callable[[str], SchedulerError] | None = None) -> list:
    """``function(*task)`` for every task: in this process, on joblib workers or on a Dask cluster.

    Parameters
    ----------
    function : callable
        A module-level function (workers import it); its arguments and result must pickle.
    tasks : list of tuple
        The argument tuples.
    jobs : int, optional
        joblib worker processes (default 1: in this process), or the workers of
        ``scheduler="local"``.
    scheduler : str or None, optional
        ``tcp://HOST:PORT`` of a Dask scheduler, or ``"local"`` (a cluster of ``jobs`` workers
        on this machine); None (default) uses joblib.
    on_result : callable, optional
        ``on_result(k, result)`` as task k finishes (progress, a result file).
    lost : callable, optional
        ``lost(what) -> SchedulerError``: the error for a dead worker or a lost scheduler (what
        was lost, in words); default a SchedulerError of ``what`` alone.

    Returns
    -------
    list
        The results, in the order of ``tasks``.

    Raises
    ------
    SchedulerError
        If a worker dies, or the Dask scheduler cannot be reached, loses its workers or its
        connection (one line, from ``lost``).
    """
    lost = lost or SchedulerError
    results: list = [None] * len(tasks)

    def done(k: int, value) -> None:
        results[k] = value
        if on_result is not None:
            on_result(k, value)

    if scheduler is not None:
        _run_on_dask(function, tasks, scheduler, jobs, done, lost)
    elif jobs == 1:
        for k, task in enumerate(tasks):
            done(k, function(*task))
    else:
        from joblib import Parallel, delayed
        from joblib.externals.loky.process_executor import TerminatedWorkerError

        share = max(1, processes() // jobs)  # each worker's forks keep to its share of the cores
        try:
            for k, value in enumerate(Parallel(n_jobs=jobs, return_as="generator")(
                    delayed(in_share_of)(share, function, *task) for task in tasks)):
                done(k, value)
        except TerminatedWorkerError:
            raise lost(f"--jobs {jobs}: a worker process died (killed, or out of memory?)") from None
    return results


def _run_on_dask(function, tasks, scheduler, jobs, done, lost) -> None:
    from dask.distributed import Client, LocalCluster, wait

    name = "--scheduler local" if scheduler == "local" else f"--scheduler {scheduler}"

    def error(what: str) -> SchedulerError:
        return lost(f"{name}: {what}")

    with _quiet_dask():
        cluster = client = None
        try:
            if scheduler == "local":
                cluster = LocalCluster(n_workers=max(jobs, 1), threads_per_worker=1, dashboard_address=None)
                client = Client(cluster, timeout=SCHEDULER_TIMEOUT_S)
            else:
                probe_scheduler(scheduler)
                try:
                    client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
                except MemoryError:  # a length read from bytes that are not Dask's
                    raise SchedulerError(f"{name} is not a Dask scheduler (it answered with bytes that are not "
                                         "Dask's protocol); give the address `dask scheduler` prints") from None
                except (OSError, TimeoutError) as exc:
                    raise SchedulerError(f"{name}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S:g} s "
                                         f"({type(exc).__name__}: a web server or another service listens "
                                         "there?); give the address `dask scheduler` prints") from None
            futures = {client.submit(function, *task, pure=False): k for k, task in enumerate(tasks)}
            pending, idle_since = set(futures), None
            while pending:
                try:
                    finished, pending = wait(list(pending), timeout=POLL_S, return_when="FIRST_COMPLETED")
                    pending = set(pending)
                except TimeoutError:
                    finished = set()
                for future in finished:
                    if future.status == "finished":
                        done(futures[future], future.result())
                    elif future.status == "error":
                        future.result()  # the task's own exception: re-raised as it is
                    else:
                        raise error(f"the connection to the scheduler was lost ({future.status})")
                if finished or not pending:
                    continue
                if client.status not in ("running", "connecting"):
                    raise error("the connection to the scheduler was lost")
                try:
                    workers = client.scheduler_info().get("workers", {})
                except (OSError, TimeoutError) as exc:
                    raise error(f"the scheduler does not answer ({type(exc).__name__})") from None
                if workers:
                    idle_since = None
                elif idle_since is None:
                    idle_since = time.monotonic()
                elif time.monotonic() - idle_since > NO_WORKER_TIMEOUT_S:
                    raise error(f"the scheduler has had no worker for {NO_WORKER_TIMEOUT_S:g} s; start workers "
                                f"(`dask worker {scheduler}`)")
        except SchedulerError:
            raise
        except (OSError, TimeoutError) as exc:
            raise error(f"the connection to the scheduler failed ({type(exc).__name__}: {exc})") from None
        except Exception as exc:
            from concurrent.futures import CancelledError

            from distributed.scheduler import KilledWorker

            if isinstance(exc, KilledWorker):
                raise error(f"the workers died on a task ({exc})") from None
            if isinstance(exc, CancelledError):
                raise error(f"the connection to the scheduler was lost, its tasks cancelled ({type(exc).__name__})"
                            ) from None
            raise
        finally:
            if client is not None:
                with contextlib.suppress(Exception):
                    client.close(timeout=5)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=5)
