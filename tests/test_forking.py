"""dipfit.parallel.fork_map: the plain loop's answers, in order, from forked processes; a child's
failure raised here; nothing left running; the plain loop where forking is not safe.

The forking cases run in a fresh interpreter: a test session may hold threads of its own (a
progress bar's monitor), and then fork_map rightly runs the plain loop."""

import contextlib
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from dipfit.parallel import can_fork, fork_map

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
def test_the_answers_are_the_plain_loops_in_order_from_this_process_and_a_forked_one(n):
    _run(f'''
import numpy as np
from dipfit.parallel import can_fork, fork_map
assert can_fork()
rng = np.random.default_rng({n})
arrays = [rng.normal(size=(50, 3)) for _ in range({n})]
answers = fork_map(lambda a: (np.linalg.svd(a, compute_uv=False), os.getpid()), arrays, jobs=2)
for (values, _), a in zip(answers, arrays, strict=True):
    np.testing.assert_array_equal(values, np.linalg.svd(a, compute_uv=False))
pids = {{pid for _, pid in answers}}
assert os.getpid() in pids and len(pids) == min({n}, 2), pids
weighted = fork_map(lambda a: (np.linalg.svd(a, compute_uv=False), os.getpid()), arrays, jobs=2,
                    weights=list(range({n})))
assert all(np.array_equal(a[0], b[0]) for a, b in zip(answers, weighted, strict=True))
assert children() == set()
print("passed")
''')


def test_a_childs_failure_is_raised_here_and_no_child_outlives_it():
    _run('''
from dipfit.parallel import fork_map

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


@contextlib.contextmanager
def another_thread():
    """Another Python thread runs during the block (as a notebook kernel's would)."""
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        yield
    finally:
        stop.set()
        other.join()


def test_with_another_thread_running_the_plain_loop_runs_here():
    with another_thread():
        assert not can_fork()
        assert fork_map(lambda k: os.getpid(), [0, 1, 2], jobs=2) == [os.getpid()] * 3


def test_background_runs_in_another_process_and_gives_its_answer_or_its_error():
    _run('''
import time
from dipfit.parallel import background

with background(lambda: (os.getpid(), sum(range(10)))) as job:
    assert job is not None
    child = job.pid
    pid, value = job.result()
assert pid == child != os.getpid() and value == 45 and children() == set()

def bad():
    raise KeyError("no such step")

with background(bad) as job:
    try:
        job.result()
    except KeyError as exc:
        assert "no such step" in str(exc)
    else:
        raise AssertionError("no error")
assert children() == set()

try:  # the caller fails before it takes the result: the child is killed, not left running
    with background(lambda: time.sleep(60)) as job:
        raise RuntimeError("the caller's own failure")
except RuntimeError:
    pass
assert children() == set()
print("passed")
''')


def test_an_interrupt_while_waiting_for_the_background_child_kills_it_at_once():
    # Before: the wait reaped without killing, so SIGTERM to the parent alone (the command line's
    # Terminated) came out only when the child had run its whole half of the chain.
    _run('''
import signal, time
from dipfit.parallel import background

class Stop(KeyboardInterrupt):
    pass

def stop(signum, frame):
    raise Stop

signal.signal(signal.SIGALRM, stop)
start = time.perf_counter()
try:
    with background(lambda: time.sleep(30)) as job:
        signal.setitimer(signal.ITIMER_REAL, 0.5, 0.3)  # and again while it is being reaped
        job.result()
except Stop:
    pass
signal.setitimer(signal.ITIMER_REAL, 0)
assert time.perf_counter() - start < 10, time.perf_counter() - start
assert children() == set()
print("passed")
''')


def test_background_yields_none_where_it_cannot_fork():
    from dipfit.parallel import background

    with another_thread(), background(lambda: 1) as job:
        assert job is None


def test_the_two_chains_of_independent_step_fits_give_the_one_chains_answers():
    # Without a take-over schedule the later half of the per-step chain runs in a forked process
    # from the defaults (dipfit.fitting.api._chain_split); its estimates must be the one chain's.
    _run('''
import numpy as np
import dipfit as dp
from dipfit.fitting import api
from dipfit.controller import ClosedLoop, Gains
from dipfit.io import read_trial, write_trial
import tempfile, pathlib
body = dp.Body.paper_subject()
truth = Gains(kp=(3500.0, 2600.0), kd=(520.0, 680.0), stiffness=(1000.0, 260.0), damping=(60.0, 24.0))
protocol = dp.stepped([0.15, 0.2, 0.25, 0.3], periods=4)
run = dp.simulate(ClosedLoop(dp.DIP(body), saturation=False), protocol, gains=truth)
data = run.to_dataframe()
rng = np.random.default_rng(3)
for c in ("ankle_rad", "hip_rad"):
    data[c] += rng.normal(0, np.radians(0.1), len(data))
path = pathlib.Path(tempfile.mkdtemp()) / "t.csv"
write_trial(path, data, subject={"id": "t", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2},
            sampling_rate=100.0, source="SYNTHETIC twin (tests)")
trial = read_trial(path)
lines = []
two = dp.fit(trial, saturation=False, mode="per-step", progress=lambda d, t, m: lines.append((d, t, m)))
assert api._chain_split(trial.fit_steps()) == 2 and children() == set()
assert [(d, t) for d, t, m in lines if m.startswith("step ")] == [(k, 4) for k in range(1, 5)]  # each, in order
api._chain_split = lambda steps, head_start=0.0: None
one = dp.fit(trial, saturation=False, mode="per-step")
for a, b in zip(one.results, two.results, strict=True):
    assert a.success and b.success
    assert np.max(np.abs(a.vector() - b.vector()) / a.se) < 0.05, (a.frequency, a.vector(), b.vector())
print("passed")
''')


def test_the_chain_splits_into_equal_work_after_the_first_parts_head_start():
    # Four equal steps split two and two; a head start worth half of all the samples leaves the
    # first part one step; the stepped protocol's twelve steps (fewer samples each as the
    # frequency rises) give the first part fewer of them once it first builds the whole solver.
    from types import SimpleNamespace

    from dipfit.fitting import api
    from dipfit.protocols import stepped

    def steps(sizes):
        return [SimpleNamespace(time=np.zeros(n)) for n in sizes]

    assert api._chain_split(steps([100] * 4)) == 2
    assert api._chain_split(steps([100] * 4), head_start=0.5) == 1
    assert api._chain_split(steps([100] * 3)) is None
    sizes = [int(round(100 * 10 / f)) for f in stepped().frequencies]
    even, ahead = api._chain_split(steps(sizes)), api._chain_split(steps(sizes), head_start=api.BUILD_SHARE)
    assert 1 <= ahead < even < len(sizes)
    assert abs(sum(sizes[:even]) - sum(sizes[even:])) <= max(sizes)


def test_a_cohorts_joblib_workers_fork_within_their_share_of_the_cores():
    # Two joblib workers on a 2-core machine each get one core: their fits run the per-step chain
    # as one and the profile checks in a plain loop, instead of four processes on two cores.
    from dipfit import parallel as _forking
    from dipfit.parallel import run_tasks

    cores = _forking.processes()
    assert run_tasks(_forking.processes, [(), (), ()], jobs=2) == [max(1, cores // 2)] * 3
    assert _forking.in_share_of(1, _forking.processes) == 1 and _forking.processes() == cores

    def no_child() -> bool:
        with _forking.background(lambda: 1) as job:
            return job is None

    assert _forking.in_share_of(1, no_child)  # in a share of one core: no child
    assert _forking.in_share_of(1, lambda: _forking.fork_map(lambda x: os.getpid(), [1, 2])) == [os.getpid()] * 2


def test_weighted_shares_balance_the_cost():
    # The largest item first to the least loaded share: one long step and many short ones split
    # evenly, where every other item would give one share most of the work.
    from dipfit.parallel import _shares

    weights = [10000, 6667, 5000, 4000, 3333, 2857, 2500, 2222, 2000, 1818, 1667, 1538]
    even = [sum(weights[i] for i in share) for share in _shares(len(weights), 2, None)]
    balanced = [sum(weights[i] for i in share) for share in _shares(len(weights), 2, weights)]
    assert sorted(i for share in _shares(len(weights), 2, weights) for i in share) == list(range(12))
    assert max(balanced) - min(balanced) <= min(weights) < max(even) - min(even)
    assert _shares(5, 2, None) == [[0, 2, 4], [1, 3]]


def test_the_old_private_modules_are_the_parallel_modules_names():
    # dipfit._forking and dipfit._drawing moved into dipfit.parallel; code importing them gets the
    # same objects (one share of the cores, one thread rule), and studies.cohort's runner names.
    from dipfit import _drawing, _forking, parallel
    from dipfit.studies import cohort, map_tasks

    for name in _forking.__all__:
        assert getattr(_forking, name) is getattr(parallel, name), name
    assert _drawing.Figures is parallel.Figures and _drawing.can_fork is parallel.can_fork_figures
    assert map_tasks is cohort.map_tasks is parallel.run_tasks
    assert cohort.check_scheduler_address is parallel.check_scheduler_address
    assert cohort.probe_scheduler is parallel.probe_scheduler
