"""dipfit._forking.fork_map: the plain loop's answers, in order, from forked processes; a child's
failure raised here; nothing left running; the plain loop where forking is not safe.

The forking cases run in a fresh interpreter: a test session may hold threads of its own (a
progress bar's monitor), and then fork_map rightly runs the plain loop."""

import os
import subprocess
import sys
import threading

import pytest

from dipfit._forking import can_fork, fork_map

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks on Linux only")

_CHILDREN = '''
import os

def children():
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
'''


def _run(code: str) -> None:
    result = subprocess.run([sys.executable, "-c", _CHILDREN + code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("passed"), result.stdout


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_the_answers_are_the_plain_loops_in_order_and_come_from_other_processes(n):
    _run(f'''
import numpy as np
from dipfit._forking import can_fork, fork_map
assert can_fork()
rng = np.random.default_rng({n})
arrays = [rng.normal(size=(50, 3)) for _ in range({n})]
answers = fork_map(lambda a: (np.linalg.svd(a, compute_uv=False), os.getpid()), arrays, jobs=2)
for (values, _), a in zip(answers, arrays, strict=True):
    np.testing.assert_array_equal(values, np.linalg.svd(a, compute_uv=False))
pids = {{pid for _, pid in answers}}
assert (os.getpid() in pids) is ({n} < 2), pids
assert len(pids) == min({n}, 2)
assert children() == set()
print("passed")
''')


def test_a_childs_failure_is_raised_here_and_no_child_outlives_it():
    _run('''
from dipfit._forking import fork_map

def work(k):
    if k == 3:
        raise ValueError(f"item {k} is bad")
    return os.getpid()

try:
    fork_map(work, list(range(6)), jobs=2)
except ValueError as exc:
    assert str(exc) == "item 3 is bad"
else:
    raise AssertionError("no error")
assert children() == set()
assert fork_map(work, [0, 1, 2, 4], jobs=2) != [os.getpid()] * 4
print("passed")
''')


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
