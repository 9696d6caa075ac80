"""The command line's figures drawn by forked workers (dipfit.parallel) are the files drawn in
one process, and a failed, refused or interrupted run leaves neither files nor processes behind."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers fork on Linux only")

SHORT = ["--frequencies", "0.2,0.5", "--periods", "3"]
CHIRP = ["--protocol", "chirp-up", "--chirp-duration", "40"]


def _python(code: str, **options) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, **options)


def _serial(out: Path, protocol: str, options: dict) -> None:
    """run_simulation in a fresh process, every figure drawn there (no workers)."""
    code = ("from dipfit import Body; from dipfit.jobs import run_simulation; "
            f"run_simulation(Body.paper_subject(), {str(out)!r}, protocol={protocol!r}, protocol_options={options!r})")
    out.mkdir()
    result = _python(code)
    assert result.returncode == 0, result.stderr


def _session_processes(sid: int) -> list[int]:
    """The processes still alive in session ``sid``."""
    alive = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                alive.append(int(entry.name))
    return alive


@pytest.mark.parametrize(("args", "protocol", "options"), [
    (SHORT, "stepped", {"frequencies": [0.2, 0.5], "periods": 3.0}),
    (CHIRP, "chirp-up", {"duration": 40.0}),
])
def test_the_workers_draw_the_files_one_process_draws(tmp_path, args, protocol, options):
    parallel, serial = tmp_path / "parallel", tmp_path / "serial"
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "simulate", *args, "--out", str(parallel)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    _serial(serial, protocol, options)
    names = sorted(p.name for p in serial.iterdir())
    assert names == sorted(p.name for p in parallel.iterdir() if p.name != ".dipfit-manifest.json")
    assert any(name.endswith(".png") for name in names)
    for name in names:
        assert (parallel / name).read_bytes() == (serial / name).read_bytes(), name


def test_a_worker_failure_is_raised_in_the_caller_and_no_worker_outlives_it(tmp_path):
    missing, unknown = tmp_path / "missing" / "a.png", tmp_path / "b.png"
    code = f"""
import os, numpy as np
from dipfit.parallel import Figures
steps = {{k: np.arange(3.0) for k in ("frequency_hz", "relative_phase_deg", "relative_phase_sd_deg",
         "ankle_ptp_deg", "hip_ptp_deg", "ankle_torque_amp_nm", "hip_torque_amp_nm")}}
for path, figure in (({str(missing)!r}, "steps_figure"), ({str(unknown)!r}, "nothing")):
    try:
        with Figures(parallel=True) as figures:
            assert figures.parallel
            figures.draw(path, figure, steps)
    except OSError as exc:
        print("OSError", exc.errno, exc.filename)
    except RuntimeError as exc:
        print("RuntimeError", "nothing" in str(exc))
print("children", open(f"/proc/{{os.getpid()}}/task/{{os.getpid()}}/children").read().split())
"""
    result = _python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"OSError 2 {missing}", "RuntimeError True",
                                          "children []"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("delay", [0.0, 0.3, 0.8])
def test_an_interrupted_simulate_leaves_no_files_and_no_workers(tmp_path, delay):
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "dipfit.cli", "simulate", *SHORT, "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    # The delay counts from the staging folder's creation: the worker is running by then, and the
    # command has its signal handlers (a signal during the interpreter's start kills it outright).
    deadline = time.monotonic() + 60
    while not list(out.glob(".dipfit-staging-*")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(delay)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    deadline = time.monotonic() + 5
    while _session_processes(process.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _session_processes(process.pid) == []
    if process.returncode in (0, -signal.SIGTERM):
        # Finished before the signal, or the signal came after the output was in place (main()
        # had returned and given SIGTERM back to its default): the whole output.
        assert (out / "steps.png").is_file() and (out / "steps.csv").is_file()
    else:
        assert process.returncode == 143, stderr
        assert stderr.strip() == f"dipfit simulate: terminated; nothing was written to {out}"
        assert not out.exists()
    assert not [p for p in tmp_path.rglob("*") if ".dipfit-staging" in p.name]


_FIT_FIGURES = """
import sys
from pathlib import Path

import numpy as np

from dipfit import Body
from dipfit.parallel import Figures, can_fork_figures
from dipfit.controller import GAIN_NAMES, Gains
from dipfit.fitting import FitResult


def made_up(frequency, success, flagged=None):
    # A FitResult of a made-up step (its figure reads the angles, the flags and the state).
    rng = np.random.default_rng(int(100 * frequency))
    time_s = np.arange(0, 10 / frequency, 0.01)
    wave = 0.02 * np.sin(2 * np.pi * frequency * time_s)[:, None] * [1.0, -1.5]
    measured = wave + rng.normal(0, 1e-3, (time_s.size, 2))
    flags = {n: "ok" for n in GAIN_NAMES}
    if flagged:
        flags[flagged] = "at_bound"
    return FitResult(frequency=frequency, success=success,
                     status="Solve_Succeeded" if success else "Maximum_Iterations_Exceeded",
                     message="" if success else "200 iterations",
                     gains=Gains.default_for(Body.paper_subject()) if success else None, se=np.full(8, 10.0),
                     correlation=np.eye(8), flags=flags if success else {n: "failed" for n in GAIN_NAMES},
                     rmse_deg=(0.06, 0.07), cost=1.0, iterations=9, seconds=0.5, time=time_s + 100.0,
                     measured=measured, fitted=measured * 0.98)


assert can_fork_figures()
results = [made_up(0.25, True), made_up(0.4, True, "kp_hip"), made_up(0.55, False), made_up(0.6, True),
           made_up(0.65, True)]
for parallel in (True, False):
    folder = Path(sys.argv[1]) / str(parallel)
    folder.mkdir()
    with Figures(parallel=parallel) as figures:
        assert figures.parallel is parallel
        for r in results:
            figures.draw(folder / f"fit_{r.frequency:.2f}hz.png", "fit_figure", r)
"""


def test_fit_figures_drawn_by_the_workers_are_the_files_one_process_draws(tmp_path):
    """A fit's step figures (FitResults sent to the worker as the fields their figure reads): a
    fitted step, one with a parameter at its bound and a failed one, more figures than cores; in
    a fresh process (forking needs the only Python thread, which a test session may not have)."""
    result = subprocess.run([sys.executable, "-c", _FIT_FIGURES, str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    names = sorted(p.name for p in (tmp_path / "False").iterdir())
    assert len(names) == 5
    assert names == sorted(p.name for p in (tmp_path / "True").iterdir())
    for name in names:
        assert (tmp_path / "True" / name).read_bytes() == (tmp_path / "False" / name).read_bytes(), name
