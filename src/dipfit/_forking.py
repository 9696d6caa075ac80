"""Independent pieces of one computation run side by side in forked processes (Linux).

A fit's profile checks (one a step, 0.5-0.7 s each on the 12-step trial) are independent and
use CasADi's compiled functions and NumPy on arrays the process already holds. Forked, each child
inherits them without pickling or rebuilding; only the (small) answers come back, pickled
through a pipe from a process of our own. [`fork_map`][dipfit._forking.fork_map] falls back to a
plain loop where forking is not safe: not Linux, another Python thread running (a notebook's
kernel, a Dask or joblib worker's threads), or one core.

Nothing outlives the call: a child that fails sends its exception, which is raised here; an
interrupt (Ctrl-C, SIGTERM through the command line's handler) kills and reaps every child
before it propagates. Children end with ``os._exit`` (never the parent's buffered output, its
``atexit`` or its ``with`` blocks).
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence

__all__ = ["can_fork", "fork", "fork_map", "processes", "read_to_end"]


def processes() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def can_fork() -> bool:
    """Whether work can be forked here: Linux, fork available, no other Python thread running."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


class _NoFork(Exception):
    """Not every child could be forked."""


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


def fork_map(fn: Callable, items: Sequence, *, jobs: int | None = None) -> list:
    """``[fn(item) for item in items]``, the items shared among up to ``jobs`` forked processes.

    Parameters
    ----------
    fn : callable
        Called on each item in a child; its result must pickle.
    items : sequence
        The work, in order.
    jobs : int, optional
        Processes at most; default one a core ([`processes`][dipfit._forking.processes]).

    Returns
    -------
    list
        The results in the order of ``items``.

    Raises
    ------
    Exception
        The first failure of a child (in the order of the items it held), as raised by ``fn``.
    """
    jobs = min(jobs or processes(), len(items))
    if jobs < 2 or not can_fork():
        return [fn(item) for item in items]
    children: list[tuple[int, int]] = []
    try:
        for c in range(jobs):
            try:
                read_fd, write_fd = os.pipe()
            except OSError:  # no descriptors left: the plain loop
                break
            try:
                pid = fork()
            except OSError:  # no process or memory to fork with: the plain loop
                os.close(read_fd)
                os.close(write_fd)
                break
            if pid == 0:  # the child: its share of the items, then its answer, then exit
                code = 1
                try:
                    os.close(read_fd)
                    signal.signal(signal.SIGINT, signal.SIG_DFL)  # the parent reports an interrupt
                    signal.signal(signal.SIGTERM, signal.SIG_DFL)
                    try:
                        answer = ("ok", [fn(item) for item in items[c::jobs]])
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
            os.close(write_fd)
            children.append((pid, read_fd))
        if len(children) < jobs:
            raise _NoFork
        answers = []
        for _pid, fd in children:
            data = read_to_end(fd)
            answers.append(pickle.loads(data) if data else ("failed", RuntimeError("a forked process died")))
    except BaseException as exc:
        for pid, _ in children:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        if not isinstance(exc, _NoFork):
            raise
        answers = None
    finally:
        for pid, fd in children:
            os.close(fd)
            os.waitpid(pid, 0)
    if answers is None:  # fewer processes than asked could start: the plain loop
        return [fn(item) for item in items]
    out: list = [None] * len(items)
    for c, (state, value) in enumerate(answers):
        if state != "ok":
            raise value
        out[c::jobs] = value
    return out
