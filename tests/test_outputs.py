"""Output folders: a run replaces only what dipfit wrote, all or nothing, under faults.

The invariants checked here, on generated folders and under SIGINT, SIGKILL and concurrent runs:
a file dipfit did not write (or that was changed since) is never replaced or removed; a run
that would do so is refused and leaves the folder byte for byte as it was; after a successful
run the manifest lists exactly its files; a file is never seen half-written or from two runs;
no staging folder or lock outlives the next run.
"""

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dipfit.errors import DipfitWarning, OutputError
from dipfit.io.outputs import INCOMPLETE_NAME, LOCK_NAME, MANIFEST_NAME, STAGING_PREFIX, output_folder, read_manifest

HIDDEN = (MANIFEST_NAME, LOCK_NAME)


def snapshot(folder: Path) -> dict:
    """Every file and folder under ``folder``: path -> bytes (None for a folder)."""
    if not folder.exists():
        return {}
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        out[rel] = None if path.is_dir() else path.read_bytes()
    return out


def run(folder: Path, files: dict, **options) -> None:
    """One run that writes ``files`` (relative path -> text) through output_folder."""
    with output_folder(folder, command="test", **options) as staging:
        for rel, text in files.items():
            (staging / rel).parent.mkdir(parents=True, exist_ok=True)
            (staging / rel).write_text(text)


def leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.startswith(STAGING_PREFIX) or p.name == LOCK_NAME]


# -- the manifest ------------------------------------------------------------------------------
def test_user_files_survive_and_a_second_run_replaces_exactly_the_first_runs_files(tmp_path):
    # The data loss: `dipfit demo --out p` deleted p/fit/my.py and p/analysis/nb.ipynb,
    # and a second fit left the first run's fit_0.65hz.png beside a gains.csv without that step.
    out = tmp_path / "p"
    (out / "fit").mkdir(parents=True)
    (out / "fit" / "my.py").write_text("print('mine')\n")
    (out / "notes.txt").write_text("mine\n")
    run(out, {"fit/gains.csv": "run 1", "fit/fit_0.60hz.png": "run 1", "fit/fit_0.65hz.png": "run 1",
              "analysis/steps.csv": "run 1"})
    assert (out / "fit" / "my.py").read_text() == "print('mine')\n"
    assert set(read_manifest(out)["files"]) == {"fit/gains.csv", "fit/fit_0.60hz.png", "fit/fit_0.65hz.png",
                                               "analysis/steps.csv"}
    (out / "analysis" / "nb.ipynb").write_text("{}")  # the user adds a notebook beside the results
    run(out, {"fit/gains.csv": "run 2", "fit/fit_0.60hz.png": "run 2"})
    assert not (out / "fit" / "fit_0.65hz.png").exists()  # no longer produced: removed
    assert not (out / "analysis" / "steps.csv").exists()
    assert (out / "analysis" / "nb.ipynb").read_text() == "{}"  # the user's folder keeps the user's file
    assert (out / "fit" / "gains.csv").read_text() == "run 2"
    assert (out / "notes.txt").read_text() == "mine\n" and (out / "fit" / "my.py").exists()
    assert set(read_manifest(out)["files"]) == {"fit/gains.csv", "fit/fit_0.60hz.png"}
    assert leftovers(out) == []


def test_a_folder_dipfit_made_and_no_longer_needs_is_removed_only_when_empty(tmp_path):
    out = tmp_path / "o"
    run(out, {"a/x.csv": "1", "b/y.csv": "1"})
    (out / "b" / "mine.txt").write_text("mine")
    run(out, {"c.csv": "2"})
    assert not (out / "a").exists()  # made by dipfit, now empty: gone
    assert (out / "b" / "mine.txt").read_text() == "mine" and not (out / "b" / "y.csv").exists()


@pytest.mark.parametrize(
    ("prepare", "words"),
    [
        (lambda out: (out / "gains.csv").write_text("the user's"), ["gains.csv", "not written by dipfit"]),
        (lambda out: run(out, {"gains.csv": "1"}) or (out / "gains.csv").write_text("edited"),
         ["gains.csv", "changed since dipfit wrote it"]),
        (lambda out: run(out, {"gains.csv": "1", "old.png": "1"}) or (out / "old.png").write_text("edited"),
         ["old.png", "changed since", "remove"]),
        (lambda out: (out / "fit").write_text("a file where a folder goes"), ["fit", "in the way"]),
        (lambda out: (out / "gains.csv").mkdir(), ["gains.csv", "folder is in the way"]),
        (lambda out: ((out / MANIFEST_NAME).write_text("{broken"), (out / "gains.csv").write_text("x")),
         ["gains.csv", "manifest is unreadable"]),
    ],
)
def test_a_run_that_would_replace_a_users_file_is_refused_and_changes_nothing(tmp_path, prepare, words):
    out = tmp_path / "o"
    out.mkdir()
    prepare(out)
    before = snapshot(out)
    with pytest.raises(OutputError) as info:
        run(out, {"gains.csv": "new", "fit/fit_0.60hz.png": "new"})
    for word in words:
        assert word in str(info.value)
    assert snapshot(out) == before


def test_refused_when_known_outputs_collide_before_the_run_starts(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "trajectory.csv").write_text("the user's")
    started = []
    with pytest.raises(OutputError, match=r"trajectory\.csv"), \
            output_folder(out, produces=["trajectory.csv"]):
        started.append(True)
    assert not started  # refused on entry: no minutes of simulation wasted


def test_an_input_that_the_run_would_overwrite_or_remove_is_refused(tmp_path):
    # The issue: `dipfit analyze s/steps.csv --out s` overwrote its own input trial.
    out = tmp_path / "s"
    out.mkdir()
    trial = out / "steps.csv"
    trial.write_text("time_s,...")
    before = snapshot(out)
    with pytest.raises(OutputError, match="overwrite its own input"):
        run(out, {"steps.csv": "table"}, inputs=[trial], produces=["steps.csv"])
    with pytest.raises(OutputError, match="overwrite its own input"):
        run(out, {"steps.csv": "table"}, inputs=[trial])  # not announced: caught when moving in
    assert snapshot(out) == before
    run(out / "r", {"trajectory.csv": "1"})
    with pytest.raises(OutputError, match="written by the last dipfit run"):
        run(out / "r", {"other.csv": "2"}, inputs=[out / "r" / "trajectory.csv"])  # would remove it


def test_a_failed_run_leaves_the_folder_as_it_was_and_removes_what_it_created(tmp_path):
    out = tmp_path / "new" / "deeper"
    with pytest.raises(ZeroDivisionError), output_folder(out) as staging:
        (staging / "half.csv").write_text("x")
        1 / 0  # noqa: B018
    assert not (tmp_path / "new").exists()
    existing = tmp_path / "old"
    run(existing, {"a.csv": "1"})
    before = snapshot(existing)
    with pytest.raises(KeyboardInterrupt), output_folder(existing) as staging:
        (staging / "a.csv").write_text("2")
        raise KeyboardInterrupt
    assert snapshot(existing) == before


def test_a_tampered_manifest_never_reaches_outside_the_folder(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    manifest = {"files": {"../victim.txt": {"size": 4, "sha256": None}, "/etc/passwd": {"size": 1},
                          f"{MANIFEST_NAME}": {}}, "folders": [".."], "complete": True}
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    run(out, {"a.csv": "1"})
    assert victim.read_text() == "keep" and Path("/etc/passwd").exists()
    assert set(read_manifest(out)["files"]) == {"a.csv"}


NAMES = ["a.csv", "b.png", "fit", "fit/gains.csv", "fit/my.py", "fit/x/deep.csv", "notes.txt", "analysis/s.csv"]


def consistent(paths) -> list[str]:
    """Drop paths that cannot coexist as files (a file that is another's folder)."""
    kept = []
    for p in paths:
        if any(p.startswith(q + "/") or q.startswith(p + "/") for q in kept) or p in kept:
            continue
        kept.append(p)
    return kept


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    user=st.lists(st.sampled_from(NAMES), max_size=4),
    runs=st.lists(st.tuples(st.lists(st.sampled_from(NAMES), min_size=1, max_size=4), st.booleans()),
                  min_size=1, max_size=4),
)
def test_generated_folders_keep_every_users_file(tmp_path_factory, user, runs):
    out = tmp_path_factory.mktemp("o")
    user = consistent(user)
    for rel in user:
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(f"user {rel}")
    theirs = {rel: f"user {rel}" for rel in user}
    current: dict[str, str] = {}  # dipfit's files now in the folder
    edited: set[str] = set()  # dipfit's files the user changed: each refuses every later run
    for k, (names, edit) in enumerate(runs):
        if edit and current:  # the user edits one of dipfit's files: from now on it is theirs
            rel = sorted(current)[0]
            (out / rel).write_text(f"edited {rel}")
            theirs[rel] = f"edited {rel}"
            edited.add(rel)
            del current[rel]
        files = {rel: f"run {k} {rel}" for rel in consistent(names)}
        before = snapshot(out)
        clash = any(rel in theirs or any(t.startswith(rel + "/") or rel.startswith(t + "/") for t in theirs)
                    for rel in files)
        clash |= bool(edited)  # replaced or removed by any run: refused until the user moves it
        try:
            run(out, files)
        except OutputError:
            assert clash, (files, theirs)
            assert snapshot(out) == before
            continue
        assert not clash, (files, theirs)
        current = dict(files)
        visible = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - set(HIDDEN)
        assert visible == set(current) | set(theirs)
        for rel, text in {**current, **theirs}.items():
            assert (out / rel).read_text() == text
        assert set(read_manifest(out)["files"]) == set(current)
        assert leftovers(out) == []


# -- the lock ----------------------------------------------------------------------------------
HOLDER = textwrap.dedent("""
    import sys, time
    from dipfit.io.outputs import output_folder
    with output_folder(sys.argv[1], command="holder") as staging:
        (staging / "half.csv").write_text("half")
        print("holding", flush=True)
        time.sleep(60)
""")


def start_holder(tmp_path, out):
    script = tmp_path / "holder.py"
    script.write_text(HOLDER)
    process = subprocess.Popen([sys.executable, str(script), str(out)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "holding"
    return process


def test_a_second_run_is_refused_while_one_writes_and_a_killed_runs_leftovers_are_cleaned(tmp_path):
    out = tmp_path / "o"
    holder = start_holder(tmp_path, out)
    try:
        with pytest.raises(OutputError, match=rf"another dipfit run, PID {holder.pid} \(`holder`"):
            run(out, {"a.csv": "1"})
    finally:
        holder.send_signal(signal.SIGKILL)  # as kill -9: no clean-up at all
        holder.wait()
    assert {LOCK_NAME} <= set(os.listdir(out)) and leftovers(out)  # the killed run's staging and lock
    run(out, {"a.csv": "1"})  # stale lock taken over, staging with its half-written file removed
    assert leftovers(out) == [] and (out / "a.csv").read_text() == "1"


def dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


@pytest.mark.parametrize(
    ("holder", "refused"),
    [
        (lambda: {"pid": dead_pid(), "host": os.uname().nodename}, False),  # a killed run
        (lambda: {"pid": os.getppid(), "host": os.uname().nodename, "start": "1"}, False),  # PID reused
        (lambda: "garbage, not JSON", False),
        (lambda: {"pid": os.getppid(), "host": os.uname().nodename}, True),  # alive, no kernel lock seen
    ],
)
def test_stale_locks_are_recognised_by_pid_and_start_time(tmp_path, holder, refused):
    import socket

    if not Path(f"/proc/{os.getpid()}/stat").exists():
        pytest.skip("process start times come from /proc")

    out = tmp_path / "o"
    out.mkdir()
    content = holder()
    if isinstance(content, dict):
        content["host"] = socket.gethostname()
    (out / LOCK_NAME).write_text(content if isinstance(content, str) else json.dumps(content))
    if refused:
        with pytest.raises(OutputError, match="another dipfit run"):
            run(out, {"a.csv": "1"})
        assert (out / LOCK_NAME).exists()
    else:
        run(out, {"a.csv": "1"})
        assert not (out / LOCK_NAME).exists()


WRITER = textwrap.dedent("""
    import sys, time
    try:  # an interrupt while Python imports (long on a loaded machine) is an interrupt too
        from dipfit.errors import DipfitWarning, OutputError
        from dipfit.io.outputs import output_folder
    except KeyboardInterrupt:
        sys.exit(130)
    out, tag, n, pause = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    try:
        with output_folder(out, command="writer " + tag) as staging:
            (staging / "sub").mkdir()
            for k in range(n):
                path = staging / ("sub" if k % 3 == 0 else ".") / f"f{k:03d}.txt"
                path.write_text((tag + "\\n") * 5000)
                time.sleep(pause)
    except OutputError as exc:
        print(exc, file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
""")


def writer(tmp_path, out, tag, n=40, pause=0.0, **options):
    script = tmp_path / "writer.py"
    if not script.exists():
        script.write_text(WRITER)
    return subprocess.Popen([sys.executable, str(script), str(out), tag, str(n), str(pause)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **options)


def check_whole(out: Path, tags: set[str]) -> set[str]:
    """Every visible file holds one run's content, whole; returns the tags seen."""
    seen = set()
    for path in out.rglob("*.txt"):
        if path.name in ("mine.txt", INCOMPLETE_NAME):
            continue
        lines = set(path.read_text().splitlines())
        assert len(lines) == 1 and lines <= tags and len(path.read_text()) == 5000 * (len(next(iter(lines))) + 1), path
        seen |= lines
    return seen


def test_concurrent_runs_into_one_folder_never_mix(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "mine.txt").write_text("mine")
    processes = {f"run{k}": writer(tmp_path, out, f"run{k}", n=30, pause=0.01) for k in range(6)}
    results = {tag: (p.wait(timeout=120), p.stderr.read()) for tag, p in processes.items()}
    succeeded = [tag for tag, (code, _) in results.items() if code == 0]
    assert succeeded
    for code, err in results.values():
        assert code == 0 or (code == 2 and "another dipfit run" in err and len(err.strip().splitlines()) == 1), err
    assert len(check_whole(out, set(succeeded))) == 1  # one run's files, all of them from it
    assert (out / "mine.txt").read_text() == "mine" and leftovers(out) == []
    assert len(read_manifest(out)["files"]) == 30


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(delay=st.floats(0.0, 1.6), kind=st.sampled_from(["SIGKILL", "SIGINT"]))
def test_a_run_killed_or_interrupted_at_any_moment_leaves_whole_files_and_the_next_run_cleans_up(
        tmp_path_factory, delay, kind):
    tmp_path = tmp_path_factory.mktemp("kill")
    out = tmp_path / "o"
    run(out, {"previous.csv": "x"})  # a previous run's file, removed by the runs below
    (out / "mine.txt").write_text("mine")
    assert writer(tmp_path, out, "old", n=60).wait(timeout=60) == 0
    # Many files and no pause: the move into place takes long enough to be hit.
    victim = writer(tmp_path, out, "new", n=300, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    victim.send_signal(getattr(signal, kind))
    code = victim.wait(timeout=60)
    assert code in (0, 130, -signal.SIGINT, -signal.SIGKILL), victim.stderr.read()
    seen = check_whole(out, {"old", "new"})
    if code in (0, 130):
        assert len(seen) == 1 and leftovers(out) == []  # all old or all new, nothing left behind
    assert (out / "mine.txt").read_text() == "mine"
    assert writer(tmp_path, out, "next", n=10).wait(timeout=60) == 0
    assert check_whole(out, {"next"}) == {"next"} and leftovers(out) == []
    assert (out / "mine.txt").read_text() == "mine"
    assert set(read_manifest(out)["files"]) == {f"{'sub/' if k % 3 == 0 else ''}f{k:03d}.txt" for k in range(10)}


def test_a_run_killed_while_moving_its_files_in_is_completed_by_the_next(tmp_path):
    # Stop a commit between its two manifest writes, as kill -9 at that instant would.
    import dipfit.io.outputs as outputs

    out = tmp_path / "o"
    run(out, {"a.txt": "old", "gone.txt": "old"})
    real = outputs._place
    calls = []

    def place_then_die(source, target):
        calls.append(target)
        if len(calls) == 2:
            raise SystemExit("killed")  # not caught as an error: the process would be gone
        real(source, target)

    outputs._place = place_then_die
    try:
        folder = output_folder(out, command="victim")
        staging = folder.__enter__()
        for name in ("a.txt", "b.txt", "c.txt"):
            (staging / name).write_text("new")
        with pytest.raises(SystemExit):
            folder._commit()  # what __exit__ runs; the clean-up of a live process is skipped
    finally:
        outputs._place = real
    folder._lock.release()  # the kernel would drop it with the process
    assert not read_manifest(out)["complete"]
    run(out, {"d.txt": "next"})  # completes the victim's move first, then replaces it
    assert snapshot(out).keys() >= {"d.txt"} and not (out / "gone.txt").exists()
    assert {p.name for p in out.iterdir()} == {"d.txt", MANIFEST_NAME}


KILL_AFTER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from dipfit.io import outputs
    out, k, tag = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    real, placed = outputs._place, []
    def place(source, target):
        real(source, target)
        placed.append(target)
        if len(placed) == k:
            os.kill(os.getpid(), signal.SIGKILL)  # kill -9 right after the k-th rename
    outputs._place = place
    with outputs.output_folder(out, command=f"dipfit simulate --out {out}") as staging:
        for name in ("a.csv", "b.csv", "c.csv"):
            (staging / name).write_text(tag)
""")


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_run_killed_between_the_renames_says_so_in_a_visible_file_and_on_the_next_runs_stderr(tmp_path, k):
    # Before: a.csv new, b.csv and c.csv old, and only the hidden manifest knew.
    script = tmp_path / "kill_after.py"
    script.write_text(KILL_AFTER)
    out = tmp_path / "o"
    subprocess.run([sys.executable, str(script), str(out), "0", "old"], check=True, timeout=60)
    assert not (out / INCOMPLETE_NAME).exists()
    victim = subprocess.run([sys.executable, str(script), str(out), str(k), "new"], timeout=60)
    assert victim.returncode == -signal.SIGKILL
    contents = [(out / n).read_text() for n in ("a.csv", "b.csv", "c.csv")]
    assert contents == ["new"] * k + ["old"] * (3 - k)
    note = (out / INCOMPLETE_NAME).read_text()
    assert "mixes the files of two runs" in note and f"dipfit simulate --out {out}" in note
    with pytest.warns(DipfitWarning, match=r"did not finish moving its results in; this run completed") as w:
        run(out, {"a.csv": "next"})
    assert len(w) == 1 and str(out) in str(w[0].message)
    assert {p.name for p in out.iterdir()} == {"a.csv", MANIFEST_NAME}


# -- file systems ------------------------------------------------------------------------------
def mount_tmpfs(path: Path, *options: str):
    path.mkdir(parents=True, exist_ok=True)
    sizes = [o for o in options if o.startswith("size=")] or ["size=2m"]
    options = [*sizes, *(o for o in options if not o.startswith("size="))]
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(path)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip() or result.returncode})")


@pytest.fixture
def tmpfs(tmp_path):
    mounted = []

    def make(name, *options):
        path = tmp_path / name
        mount_tmpfs(path, *options)
        mounted.append(path)
        return path

    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    yield make
    for path in reversed(mounted):
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_out_on_another_file_system_a_mount_point_or_a_symlink_to_one(tmp_path, tmpfs):
    # The issue: --out on another filesystem than its parent always failed with
    # "Invalid cross-device link".
    mount = tmpfs("volume")
    run(mount, {"a.csv": "1"})
    assert (mount / "a.csv").read_text() == "1" and leftovers(mount) == []
    (tmp_path / "link").symlink_to(mount)
    run(tmp_path / "link", {"a.csv": "2", "fit/b.csv": "2"})
    assert (mount / "fit" / "b.csv").read_text() == "2"
    inner = tmpfs("outer/inner")  # a mount point inside the output folder
    run(tmp_path / "outer", {"inner/x.csv": "3", "y.csv": "3"})
    assert (inner / "x.csv").read_text() == "3"


def test_a_full_disk_or_a_read_only_folder_is_one_line_and_changes_nothing(tmp_path, tmpfs):
    tiny = tmpfs("tiny", "size=200k")
    result = cli("simulate", "--frequencies", "0.3,0.5", "--periods", "4", "--out", str(tiny / "o"), cwd=tmp_path)
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if "Warning" not in line and "savefig" not in line]
    assert len(lines) == 1 and "no space left on device" in lines[0] and "nothing was written" in lines[0], lines
    assert list(tiny.iterdir()) == []
    read_only = tmpfs("ro", "ro")
    for out in (read_only, read_only / "sub"):
        result = cli("simulate", "--frequencies", "0.3", "--periods", "3", "--out", str(out), cwd=tmp_path)
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
        assert "Read-only file system" in result.stderr and "choose another --out" in result.stderr


# -- the command line under interrupts ---------------------------------------------------------
def small_trial(folder: Path) -> Path:
    """The shipped reference subject's 0.60 and 0.65 Hz steps (3205 samples)."""
    import pandas as pd

    from dipfit import datasets

    reference = datasets.path("reference_subject.csv")
    data = pd.read_csv(reference)
    data[data.frequency_hz >= 0.6].to_csv(folder / "trial.csv", index=False)
    shutil.copy(reference.with_suffix(".json"), folder / "trial.json")
    return folder / "trial.csv"


def test_ctrl_c_inside_an_ipopt_solve_raises_instead_of_failing_the_step(tmp_path):
    # CasADi swallows the interrupt in the solver: before, fit_step returned after the signal
    # with status NonIpopt_Exception_Thrown and the next step ran.
    small_trial(tmp_path)
    script = tmp_path / "solve.py"
    script.write_text(textwrap.dedent("""
        import os, signal, sys, threading, time
        from dipfit.io import read_trial
        from dipfit.fitting import FitOptions, fit_step
        trial = read_trial("trial.csv")
        step = trial.fit_steps([0.6])[0]
        fit_step(step, trial.body, options=FitOptions(max_iter=1))  # compiled and cached: next call straight to Ipopt
        threading.Timer(float(sys.argv[1]), lambda: os.kill(os.getpid(), signal.SIGINT)).start()
        start = time.monotonic()
        try:  # a solve that cannot stop by itself (no acceptable level, an unreachable tolerance)
            result = fit_step(step, trial.body, options=FitOptions(max_iter=5000, tol=1e-15, acceptable_iter=0,
                                                                    damping=(1.0,)))
        except KeyboardInterrupt:
            print(f"interrupted after {time.monotonic() - start:.2f} s")
            sys.exit(130)
        print("returned", result.status)
    """))
    delay = random.Random(12).uniform(0.5, 2.0)
    # SIGINT restored in the child: a shell's background job (CI's, a nohup run) ignores it, and
    # a Python started with SIGINT ignored never raises KeyboardInterrupt.
    result = subprocess.run([sys.executable, str(script), str(delay)], capture_output=True, text=True, cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert result.returncode == 130, result.stdout + result.stderr
    assert float(result.stdout.split()[2]) < delay + 1.0  # stopped at once, not at the end of the solve
    assert "KeyboardInterruptException" not in result.stderr  # CasADi's notice dropped: one line


def test_ctrl_c_during_dipfit_fit_stops_the_command_with_exit_130_and_keeps_the_previous_results(tmp_path):
    small_trial(tmp_path)
    out = tmp_path / "out"
    run(out, {"gains.csv": "previous run"})
    before = snapshot(out)
    process = subprocess.Popen([sys.executable, "-m", "dipfit.cli", "fit", "trial.csv", "--out", "out"],
                               cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Interrupt once the first step is fitted (a warm cache makes the whole fit take 3 s, so a
    # fixed delay could miss it): the rest (the second step, the starts, the whole trial) runs.
    first = process.stdout.readline()
    assert first.startswith("[1/2]"), first
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    stdout = first + stdout
    assert process.returncode == 130, stdout + stderr
    assert stderr.strip() == "dipfit fit: interrupted; nothing was written to out"
    assert "wrote" not in stdout
    assert snapshot(out) == before  # manifest untouched, previous results intact, no staging


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    small_trial(tmp_path)
    process = subprocess.Popen([sys.executable, "-m", "dipfit.cli", "fit", "trial.csv", "--out", "out"],
                               cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.stdout.readline().startswith("[1/2]")  # fitting: the first step is done
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143 and stderr.strip() == "dipfit fit: terminated; nothing was written to out"
    assert not (tmp_path / "out").exists()


def test_sigterm_that_an_import_turns_into_an_import_error_is_still_a_termination(tmp_path, monkeypatch, capsys):
    # Measured: SIGTERM 0.08 s into `dipfit simulate` lands inside NumPy's C-level imports, which
    # turn the handler's exception into an ImportError ("PyCapsule_Import could not import module
    # datetime"); the command then exited 1 with NumPy's thirty-line install advice.
    from dipfit import cli

    def run(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)  # the handler raises here
        except KeyboardInterrupt:
            raise ImportError('PyCapsule_Import could not import module "datetime"') from None
        raise AssertionError("the SIGTERM handler did not run")

    monkeypatch.setattr(cli, "_simulate_command", run)
    assert cli.main(["simulate", "--out", str(tmp_path / "o")]) == 143
    assert capsys.readouterr().err.strip() == f"dipfit simulate: terminated; nothing was written to {tmp_path / 'o'}"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # given back


def test_an_import_error_without_a_signal_is_not_called_a_termination(monkeypatch):
    from dipfit import cli

    def run(args):
        raise ImportError("no module named something")

    monkeypatch.setattr(cli, "_simulate_command", run)
    with pytest.raises(ImportError, match="something"):
        cli.main(["simulate", "--out", "o"])


def test_a_move_that_fails_half_way_is_one_line_and_the_next_run_finishes_it(tmp_path, monkeypatch):
    import errno

    import dipfit.io.outputs as outputs

    out = tmp_path / "o"
    run(out, {"a.txt": "old", "b.txt": "old"})
    real, calls = outputs._place, []

    def place(source, target):
        calls.append(target)
        if len(calls) == 2:
            raise OSError(errno.EIO, "Input/output error", str(target))
        real(source, target)

    monkeypatch.setattr(outputs, "_place", place)
    with pytest.raises(OutputError, match="the next run into the folder completes the move"):
        run(out, {"a.txt": "new", "b.txt": "new", "c.txt": "new"})
    monkeypatch.setattr(outputs, "_place", real)
    assert not read_manifest(out)["complete"] and not (out / LOCK_NAME).exists()
    with output_folder(out, command="next") as staging:  # completes the move on entry
        assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {"a.txt", "b.txt", "c.txt"}
        assert all((out / n).read_text() == "new" for n in ("a.txt", "b.txt", "c.txt"))
        (staging / "d.txt").write_text("next")
    assert {p.name for p in out.iterdir()} == {"d.txt", MANIFEST_NAME}


def test_an_unwritable_parent_of_out_is_the_folder_named(tmp_path, monkeypatch):
    # Before: "OUT/a/b: cannot create the output folder (Read-only file system)", naming a folder
    # that does not exist rather than the one that refuses it.
    import errno

    def read_only(self, *args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    monkeypatch.setattr(Path, "mkdir", read_only)
    with pytest.raises(OutputError) as info:
        run(tmp_path / "a" / "b", {"x.txt": "x"})
    assert str(info.value).startswith(f"{tmp_path}: cannot create the output folder {tmp_path / 'a' / 'b'} in it")
    assert f"make {tmp_path} writable" in str(info.value)
