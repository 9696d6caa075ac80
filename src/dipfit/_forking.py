"""Independent pieces of one computation run side by side in forked processes (Linux).

A fit's profile checks (one a step, 0.5-0.7 s each on the 12-step trial) are independent and
use CasADi's compiled functions and NumPy on arrays the process already holds. Forked, each child
inherits them without pickling or rebuilding; only the (small) answers come back, pickled
through a pipe from a process of our own. ``fork_map`` falls back to a
plain loop where forking is not safe: not Linux, another Python thread running (a notebook's
kernel, a Dask or joblib worker's threads), or one core.

Nothing outlives the call: a child that fails sends its exception, which is raised here; an
interrupt (Ctrl-C, SIGTERM through the command line's handler) kills and reaps every child
before it propagates. Children end with ``os._exit`` (never the parent's buffered output, its
``atexit`` or its ``with`` blocks).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence

__all__ = ["Background", "background", "can_fork", "fork", "fork_map", "in_share_of", "processes", "read_to_end"]

#: The cores this process's forks may use, where it is one of a pool's workers side by side on
#: this machine (``in_share_of``); None: all of its cores.
_share: int | None = None


def processes() -> int:
    """The cores this process may run on (its share of them in a pool's worker)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return cores if _share is None else max(1, min(cores, _share))


def in_share_of(cores: int, function: Callable, *args):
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
    """Whether work can be forked here: Linux, fork available, no other Python thread running."""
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
    """``fn()`` running in a forked child (``background``)."""

    def __init__(self, pid: int, fd: int) -> None:
        self.pid, self.fd = pid, fd

    def result(self):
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
