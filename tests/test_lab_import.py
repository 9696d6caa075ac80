"""``dipfit import``: a C3D (or OpenSim) file to a trial, then ``dipfit analyze`` and ``dipfit fit``.

The C3D file is made from the shipped synthetic reference subject (a DIP tracking trial: its
target, joint angles and CoP) by forward kinematics with the subject's own segment lengths,
facing -x in a z-up laboratory, with a type 2 plate in N mm at 1000 Hz: importing it must give
back the trial's columns.
"""

import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("ezc3d")

from c3d_synth import Plate, rectangle, write_c3d
from dipfit import Body, datasets
from dipfit.cli import main
from dipfit.io import read_trial
from dipfit.io.forceplate import GRAVITY
from test_opensim import write_mot, write_trc

FACTOR = 10
SUBJECT = {"id": "reference-synthetic", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}


def reference(steps=(0.3, 0.35)):
    data = pd.read_csv(datasets.path("reference_subject.csv"))
    return data[data.frequency_hz.isin(steps)].reset_index(drop=True)


def lab_file(tmp_path, data, *, off_plates=False):
    """Markers and a plate for the trial ``data`` (100 Hz), facing -x in a z-up laboratory."""
    body = Body.paper_subject()
    n = len(data)
    forward, up, lateral = np.array([-1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0])
    ankle = np.array([1.2, 0.4, body.foot.ankle_height])[:, None] + np.zeros(n)
    a, h = data.ankle_rad.to_numpy(), data.hip_rad.to_numpy()

    def at(f, v, side=0.0):
        return ankle + np.outer(forward, f) + np.outer(up, v) + np.outer(lateral, side + 0 * f)

    hip_f, hip_v = body.legs.length * np.sin(a), body.legs.length * np.cos(a)
    head_f, head_v = hip_f + body.trunk.length * np.sin(a + h), hip_v + body.trunk.length * np.cos(a + h)
    zero = np.zeros(n)
    markers = {
        "LANK": at(zero, zero, 0.05), "RANK": at(zero, zero, -0.05), "LGTR": at(hip_f, hip_v, 0.09),
        "RGTR": at(hip_f, hip_v, -0.09), "HEAD": at(head_f, head_v), "LHEE": at(zero - 0.06, zero - 0.06, 0.06),
        "RHEE": at(zero - 0.06, zero - 0.06, -0.06), "LTOE": at(zero + 0.15, zero - 0.06, 0.08),
        "RTOE": at(zero + 0.15, zero - 0.06, -0.08),
        "TARGET": at(data.target_m.to_numpy(), zero + 1.7),
    }
    from scipy.interpolate import CubicSpline

    t = data.time_s.to_numpy()
    fine = t[0] + np.arange(n * FACTOR) / (100.0 * FACTOR)
    cop_f = CubicSpline(t, data.cop_m.to_numpy())(fine)
    load = np.full(fine.size, body.mass * GRAVITY)
    if off_plates:
        load = load * np.clip((fine - fine[0] - 1.0) / 0.3, 0, 1)  # steps on after 1 s
    force = -np.outer(up, load)
    cop = ankle[:, :1] + np.outer(forward, cop_f) - np.outer(up, ankle[2, :1] + 0 * fine)
    plate = Plate(rectangle(ankle[:, 0] + 0.05 * forward - ankle[2, 0] * up, angle_deg=90.0), force, cop,
                  origin=np.array([0.0015, -0.0008, 0.0405]))
    return write_c3d(tmp_path / "trial.c3d", markers=markers, plates=[plate], factor=FACTOR), body, markers


def subject_file(tmp_path):
    path = tmp_path / "subject.json"
    path.write_text(json.dumps(SUBJECT))
    return path


def test_c3d_to_trial_to_analyze(tmp_path, capsys):
    data = reference()
    c3d, body, _ = lab_file(tmp_path, data)
    status = main(["import", str(c3d), "--out", str(tmp_path / "imported.csv"), "--subject",
                   str(subject_file(tmp_path)), "--target", "TARGET"])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "forward -x, vertical z" in out
    trial = read_trial(tmp_path / "imported.csv")
    imported = trial.data
    assert list(imported.columns[:6]) == ["time_s", "target_m", "ankle_rad", "hip_rad", "head_m", "cop_m"]
    np.testing.assert_allclose(imported.ankle_rad, data.ankle_rad, atol=1e-6)
    np.testing.assert_allclose(imported.hip_rad, data.hip_rad, atol=1e-6)
    np.testing.assert_allclose(imported.target_m, data.target_m, atol=1e-6)
    np.testing.assert_allclose(imported.cop_m, data.cop_m, atol=1e-3)  # the 1 mm
    head = body.legs.length * np.sin(data.ankle_rad) + body.trunk.length * np.sin(data.ankle_rad + data.hip_rad)
    np.testing.assert_allclose(imported.head_m, head, atol=1e-6)
    assert sorted(set(imported.frequency_hz.dropna())) == [0.3, 0.35]  # steps found from the target
    sidecar = json.loads((tmp_path / "imported.json").read_text())
    assert sidecar["subject"] == SUBJECT and sidecar["sampling_rate_hz"] == 100.0
    assert "forward -x" in sidecar["source"] and "force plates 1" in sidecar["source"]
    assert main(["analyze", str(tmp_path / "imported.csv"), "--out", str(tmp_path / "analysis")]) == 0
    steps = pd.read_csv(tmp_path / "analysis" / "steps.csv")
    assert steps.frequency_hz.tolist() == [0.3, 0.35]
    summary = json.loads((tmp_path / "analysis" / "summary.json").read_text())
    assert summary["cop_implied_vs_measured_rmse_m"] < 0.01


@pytest.mark.slow
def test_c3d_to_trial_to_fit(tmp_path):
    c3d, _, _ = lab_file(tmp_path, reference(steps=(0.3,)))
    assert main(["import", str(c3d), "--out", str(tmp_path / "t.csv"), "--subject", str(subject_file(tmp_path)),
                 "--target", "TARGET"]) == 0
    assert main(["fit", str(tmp_path / "t.csv"), "--out", str(tmp_path / "fit")]) == 0
    gains = pd.read_csv(tmp_path / "fit" / "gains.csv")
    assert gains.status.isin(["Solve_Succeeded", "Solved_To_Acceptable_Level"]).all()


def test_frames_off_the_plates_leave_cop_out_with_a_note(tmp_path, capsys):
    c3d, _, _ = lab_file(tmp_path, reference(steps=(0.3,)), off_plates=True)
    assert main(["import", str(c3d), "--out", str(tmp_path / "t.csv"), "--subject", str(subject_file(tmp_path)),
                 "--target", "TARGET"]) == 0
    out = capsys.readouterr().out
    assert "note: cop_m left out: no CoP in" in out and "the longest stretch being --frames" in out
    assert "cop_m" not in pd.read_csv(tmp_path / "t.csv").columns
    frames = out.split("the longest stretch being --frames ")[1].split()[0]
    assert frames.endswith(f":{len(reference(steps=(0.3,)))}")
    assert main(["import", str(c3d), "--out", str(tmp_path / "t2.csv"), "--subject", str(subject_file(tmp_path)),
                 "--target", "TARGET", "--frames", frames]) == 0
    assert "cop_m" in pd.read_csv(tmp_path / "t2.csv").columns


def test_opensim_files_import_too(tmp_path, capsys):
    data = reference(steps=(0.3,))
    _, _, markers = lab_file(tmp_path, data)
    trc = write_trc(tmp_path / "markers.trc", markers)
    assert main(["import", str(trc), "--out", str(tmp_path / "from_trc.csv"), "--subject",
                 str(subject_file(tmp_path)), "--target", "TARGET"]) == 0
    np.testing.assert_allclose(read_trial(tmp_path / "from_trc.csv").data.hip_rad, data.hip_rad, atol=1e-6)
    columns = {"time": data.time_s.to_numpy(), "ankle_angle_r": np.degrees(data.ankle_rad),
               "knee_angle_r": 0 * data.time_s, "hip_flexion_r": np.degrees(data.hip_rad),
               "target": data.target_m.to_numpy()}
    mot = write_mot(tmp_path / "ik.mot", columns)
    assert main(["import", str(mot), "--out", str(tmp_path / "from_mot.csv"), "--subject",
                 str(subject_file(tmp_path)), "--target", "target"]) == 0
    trial = read_trial(tmp_path / "from_mot.csv")
    np.testing.assert_allclose(trial.data.ankle_rad, data.ankle_rad, atol=1e-7)
    assert "lumbar" in json.loads((tmp_path / "from_mot.json").read_text())["source"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--target", "TARGET"], ["subject is needed"]),
        (["--subject", "S", "--target", "NOPE"], ["'NOPE' is neither a marker"]),
        (["--subject", "S"], ["needs its target", "--target"]),
        (["--subject", "S", "--target", "TARGET", "--forward", "x"], ["the subject faces -x", "forward='-x'"]),
        (["--subject", "S", "--target", "TARGET", "--markers", "ankle"], ["--markers", "ROLE=LABEL"]),
        (["--subject", "S", "--target", "TARGET", "--markers", "knee=LKNE"], ["unknown marker roles", "knee"]),
        (["--subject", "S", "--target", "TARGET", "--frames", "0:5"], ["would not be usable", "t.csv", "samples"]),
        (["--subject", "BAD", "--target", "TARGET"], ["height", "180"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, args, words):
    c3d, _, _ = lab_file(tmp_path, reference(steps=(0.3,)))
    subject = subject_file(tmp_path)
    bad = tmp_path / "bad_subject.json"
    bad.write_text(json.dumps(dict(SUBJECT, height_m=180)))
    args = [str(subject) if a == "S" else str(bad) if a == "BAD" else a for a in args]
    out = tmp_path / "out"
    out.mkdir()
    status = main(["import", str(c3d), "--out", str(out / "t.csv"), *args])
    err = capsys.readouterr().err
    assert status == 2
    assert len(err.strip().splitlines()) == 1, err
    for word in words:
        assert word in err, err
    assert list(out.iterdir()) == []


def test_unknown_file_types_are_refused(tmp_path, capsys):
    other = tmp_path / "trial.xls"  # .xlsx, .csv, .tsv and .txt are lab tables (tests/test_table_import.py)
    other.write_text("x")
    assert main(["import", str(other), "--out", str(tmp_path / "t.csv"), "--subject",
                 str(subject_file(tmp_path)), "--target", "T"]) == 2
    assert "dipfit imports .c3d, .trc, .mot, .sto, .csv, .tsv, .txt, .xlsx" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".c3d", ".trc", ".mot"])
@pytest.mark.parametrize("kind", ["folder", "fifo"])
def test_a_folder_or_fifo_named_like_a_lab_file_is_refused_at_once(tmp_path, suffix, kind):
    # Measured before: a folder named x.c3d made ezc3d spin at full CPU, deaf to Ctrl-C and
    # SIGTERM; a FIFO blocked the reader for good. Run in a child so that a hang fails the test.
    import os
    import subprocess
    import sys

    source = tmp_path / f"x{suffix}"
    source.mkdir() if kind == "folder" else os.mkfifo(source)
    done = subprocess.run([sys.executable, "-m", "dipfit.cli", "import", str(source), "--out", "t.csv", "--subject",
                           str(subject_file(tmp_path)), "--target", "TARGET"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    what = "a folder" if kind == "folder" else "a FIFO (named pipe)"
    expected = "C3D file" if suffix == ".c3d" else "file from OpenSim (.trc, .mot or .sto)"
    assert done.stderr.strip().splitlines() == [f"dipfit import: error: {source}: is {what}, not a file; give the "
                                                f"path of a {expected}"]
    assert not (tmp_path / "t.csv").exists()


def test_import_replaces_its_own_trial_but_never_a_users_file(tmp_path, capsys):
    c3d, _, _ = lab_file(tmp_path, reference(steps=(0.3,)))
    subject = str(subject_file(tmp_path))
    args = ["--subject", subject, "--target", "TARGET"]
    assert main(["import", str(c3d), "--out", str(tmp_path / "t.csv"), *args]) == 0
    first = (tmp_path / "t.csv").read_bytes()
    assert main(["import", str(c3d), "--out", str(tmp_path / "t.csv"), *args]) == 0  # a re-run replaces its trial
    assert (tmp_path / "t.csv").read_bytes() == first
    capsys.readouterr()
    for mine in ("mine.csv", "notes.json"):  # a user's file at the trial's path or at its sidecar's
        (tmp_path / mine).write_text("precious\n")
        out = tmp_path / (mine.split(".")[0] + ".csv")
        assert main(["import", str(c3d), "--out", str(out), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err == (f"dipfit import: error: {tmp_path / mine}: exists and is not part of a dipfit trial; dipfit "
                       "import replaces only a trial (a previous import's): choose another --out, or move the file "
                       "away")
        assert (tmp_path / mine).read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(("mine", "notes"))) == ["mine.csv",
                                                                                                 "notes.json"]


def test_a_refused_import_leaves_no_folder_it_made(tmp_path, capsys):
    # The trial is refused after the lab file is read (its frames too few to be usable): the
    # folders made for --out must go with it (an empty one was left before).
    c3d, _, _ = lab_file(tmp_path, reference(steps=(0.3,)))
    out = tmp_path / "new" / "deeper" / "t.csv"
    status = main(["import", str(c3d), "--out", str(out), "--subject", str(subject_file(tmp_path)),
                   "--target", "TARGET", "--frames", "0:5"])
    assert status == 2 and "would not be usable" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
