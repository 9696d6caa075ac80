"""dipfit._forking.fork_map: the plain loop's answers, in order, from forked processes; a child's
failure raised here; nothing left running; the plain loop where forking is not safe."""

import os
import sys
import threading

import numpy as np
import pytest

from dipfit._forking import can_fork, fork_map

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks on Linux only")


def _children() -> set[int]:
    """This process's live (not zombie) children."""
    found = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as handle:
                    fields = handle.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                found.add(int(entry))
    return found


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_the_answers_are_the_plain_loops_in_order_and_come_from_other_processes(n):
    rng = np.random.default_rng(n)
    arrays = [rng.normal(size=(50, 3)) for _ in range(n)]
    answers = fork_map(lambda a: (np.linalg.svd(a, compute_uv=False), os.getpid()), arrays, jobs=2)
    for (values, _), a in zip(answers, arrays, strict=True):
        np.testing.assert_array_equal(values, np.linalg.svd(a, compute_uv=False))
    pids = {pid for _, pid in answers}
    assert (os.getpid() in pids) is (n < 2 or not can_fork())
    assert _children() == set()


def test_a_childs_failure_is_raised_here_and_no_child_outlives_it():
    def work(k):
        if k == 3:
            raise ValueError(f"item {k} is bad")
        return k * k

    with pytest.raises(ValueError, match="item 3 is bad"):
        fork_map(work, list(range(6)), jobs=2)
    assert _children() == set()


def test_with_another_thread_running_the_plain_loop_runs_here():
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not can_fork()
        assert fork_map(lambda k: os.getpid(), [0, 1, 2], jobs=2) == [os.getpid()] * 3
    finally:
        stop.set()
        other.join()
