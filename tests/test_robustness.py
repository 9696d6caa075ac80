"""Hostile and unlucky input: refused with one line that names the file and the fix, never a
hang, a traceback or a plausible wrong number (issue #12; docs/failures.md lists every class)."""

import contextlib
import http.server
import json
import os
import resource
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dipfit import Body, datasets
from dipfit.cli import main
from dipfit.errors import BodyError, DataError, DipfitError, FitError, ProtocolError, SchedulerError
from dipfit.io import read_trial
from dipfit.io.trial import _check_labels, _check_standing, _excursion, target_frequency
from dipfit.progress import lines, silent

SUBJECT = {"id": "s", "mass_kg": 70.0, "height_m": 1.75, "foot_length_m": 0.25}
META = {"subject": SUBJECT, "sampling_rate_hz": 100.0, "source": "test"}


def sway(seconds=15.0, frequency=0.2, *, ankle=(0.02, 0.01), hip=(0.03, -0.02), rate=100.0, seed=0):
    """A standing-sway trial: (amplitude, offset) [rad] of each angle, a 10 cm target."""
    t = np.arange(0, seconds, 1 / rate)
    s = np.sin(2 * np.pi * frequency * t)
    noise = np.random.default_rng(seed).normal(0, np.radians(0.1), (2, t.size))
    return pd.DataFrame({"time_s": t, "target_m": 0.1 + 0.1 * s, "ankle_rad": ankle[1] + ankle[0] * s + noise[0],
                         "hip_rad": hip[1] + hip[0] * s + noise[1], "frequency_hz": frequency})


def write(folder: Path, data: pd.DataFrame, meta=META, name="trial", **csv) -> Path:
    path = folder / f"{name}.csv"
    data.to_csv(path, index=False, **csv)
    path.with_suffix(".json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    return path


def one_line(capsys, code, expected_code=2):
    err = capsys.readouterr().err
    assert code == expected_code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- tables ------------------------------------------------------------------------------------
DIALECTS = [dict(sep=","), dict(sep=";"), dict(sep="\t"), dict(sep=";", decimal=","), dict(sep="\t", decimal=","),
            dict(sep="|")]


@pytest.mark.parametrize("dialect", DIALECTS, ids=lambda d: repr(d))
@pytest.mark.parametrize("bom", [False, True])
def test_csv_dialects_are_read_as_the_same_trial(tmp_path, dialect, bom):
    # The issue: semicolon, tab or decimal-comma files were reported as "missing columns".
    data = sway()
    reference = read_trial(write(tmp_path, data, name="plain")).data
    path = write(tmp_path, data, name="dialect", encoding="utf-8-sig" if bom else "utf-8", **dialect)
    pd.testing.assert_frame_equal(read_trial(path).data, reference, rtol=1e-12)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda text: text.replace("hip_rad", "ankle_rad", 1), ["'ankle_rad' appears 2 times", "keep one"]),
        (lambda text: text.replace(".", ","), ["decimal commas", "decimal point"]),
        (lambda text: text.replace("ankle_rad", "ankle_deg", 1), ["'ankle_deg'", "numpy.radians"]),
        (lambda text: text.replace("hip_rad", "hip_rads", 1), ["missing columns ['hip_rad']", "'hip_rads' hip_rad?"]),
        (lambda text: "," + text.replace("\n", "\n0,", text.count("\n") - 1), ["without a name", "index=False"]),
        (lambda text: "", ["empty"]),
        (lambda text: text.split("\n")[0] + "\n", ["only 0 samples"]),
    ],
    ids=["duplicate", "decimal-comma-with-commas", "degrees-column", "typo", "index", "empty", "header-only"],
)
def test_table_problems_are_named(tmp_path, change, words):
    path = write(tmp_path, sway())
    path.write_text(change(path.read_text()))
    with pytest.raises(DataError) as info:
        read_trial(path)
    assert str(info.value).startswith(str(path))
    for word in words:
        assert word in str(info.value)


CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=4),
                  st.sampled_from(["", "nan", "1,5", "1e400", '"', "\x00", "-"]))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    dialect=st.sampled_from(DIALECTS),
    columns=st.lists(st.sampled_from(["time_s", "target_m", "ankle_rad", "hip_rad", "frequency_hz", "cop_m",
                                      "knee", "ankle_rad "]), min_size=0, max_size=7),
    rows=st.integers(0, 60),
    junk=st.lists(st.tuples(st.integers(0, 200), st.integers(0, 8), CELLS), max_size=4),
    cut=st.one_of(st.none(), st.integers(0, 4000)),
    bom=st.booleans(),
)
def test_generated_malformed_tables_raise_one_data_error_naming_the_file(tmp_path, dialect, columns, rows, junk,
                                                                        cut, bom):
    data = sway(seconds=rows / 100).reindex(columns=[c.strip() for c in columns])
    data.columns = columns
    lines = data.to_csv(index=False, sep=dialect["sep"], decimal=dialect.get("decimal", ".")).split("\n")
    for row, column, cell in junk:
        if 0 < row < len(lines) and lines[row]:
            cells = lines[row].split(dialect["sep"])
            cells[column % len(cells)] = cell
            lines[row] = dialect["sep"].join(cells)
    text = "\n".join(lines)[:cut]
    path = tmp_path / "generated.csv"
    path.write_bytes(("\ufeff" if bom else "").encode() + text.encode("utf-8", "surrogatepass"))
    path.with_suffix(".json").write_text(json.dumps(META))
    try:
        read_trial(path)
    except DataError as exc:
        assert str(exc).startswith(str(path)) or str(exc).startswith(str(path.with_suffix(".json")))
        assert "\n" not in str(exc)


# -- sidecars ----------------------------------------------------------------------------------
JSON = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=5),
                    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=5), children,
                                                                                       max_size=3), max_leaves=8)
KEYS = ["subject", "sampling_rate_hz", "source", "body", "sampling_rate", "subjects", "notes", "mass_kg"]
SUBJECT_KEYS = ["id", "mass_kg", "height_m", "foot_length_m", "foot_len_m", "mass", "height"]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    top=st.dictionaries(st.sampled_from(KEYS), JSON, max_size=5),
    subject=st.one_of(st.none(), st.dictionaries(st.sampled_from(SUBJECT_KEYS), JSON | st.floats(0.1, 300),
                                                 max_size=5)),
    encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16"]),
)
def test_generated_sidecars_raise_one_data_error_naming_the_sidecar(tmp_path, top, subject, encoding):
    path = write(tmp_path, sway(seconds=10), name="side")
    meta = dict(top)
    if subject is not None:
        meta["subject"] = subject
    path.with_suffix(".json").write_text(json.dumps(meta), encoding=encoding)
    try:
        trial = read_trial(path)
    except DataError as exc:
        assert "side.json" in str(exc) or "side.csv" in str(exc), exc
        assert "\n" not in str(exc)
    else:  # accepted only when every key is known
        assert set(meta) <= {"subject", "sampling_rate_hz", "source", "body"}
        assert trial.sampling_rate > 0


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda m: m["subject"].update(foot_len_m=m["subject"].pop("foot_length_m")),
         ["unknown key 'foot_len_m' in subject", "did you mean 'foot_length_m'?"]),
        (lambda m: m.update(sampling_rate=m.pop("sampling_rate_hz")), ["'sampling_rate'", "'sampling_rate_hz'?"]),
        (lambda m: m.update(body={"legs": {}, "trunk": {}, "fot": {}}), ["'fot'", "did you mean 'foot'?"]),
        (lambda m: m["subject"].update(mass_kg="75"), ["subject.mass_kg = '75'", "number"]),
    ],
)
def test_misspelt_sidecar_keys_are_refused_with_a_did_you_mean(tmp_path, change, words):
    # The issue: a misspelt foot_len_m was ignored and the table's foot used, a silent wrong body.
    meta = json.loads(json.dumps(META))
    change(meta)
    with pytest.raises(DataError) as info:
        read_trial(write(tmp_path, sway(), meta))
    for word in words:
        assert word in str(info.value)


def test_a_sidecar_with_a_bom_is_accepted_and_a_key_given_twice_is_not(tmp_path):
    path = write(tmp_path, sway())
    for encoding in ("utf-8-sig", "utf-16"):
        path.with_suffix(".json").write_text(json.dumps(META), encoding=encoding)
        assert read_trial(path).body == Body.from_anthropometrics(70.0, 1.75, foot_length=0.25)
    path.with_suffix(".json").write_text('{"sampling_rate_hz": 100, "sampling_rate_hz": 50, "subject": {}}')
    with pytest.raises(DataError, match="'sampling_rate_hz' is given twice"):
        read_trial(path)


# -- files that block --------------------------------------------------------------------------
def run_cli(*args, cwd, timeout=60):
    return subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


@pytest.mark.parametrize(
    ("setup", "args", "words"),
    [
        (lambda d: os.mkfifo(d / "t.csv"), ["fit", "t.csv", "--out", "o"], ["t.csv", "FIFO", "not a file"]),
        (lambda d: (write(d, sway(), name="t"), (d / "t.json").unlink(), os.mkfifo(d / "t.json")),
         ["analyze", "t.csv", "--out", "o"], ["t.json", "FIFO"]),
        (lambda d: os.mkfifo(d / "g.json"), ["simulate", "--gains", "g.json", "--out", "o"], ["g.json", "FIFO"]),
        (lambda d: None, ["simulate", "--gains", "/dev/zero", "--out", "o"], ["/dev/zero", "character device"]),
        (lambda d: (d / "x.csv").mkdir(), ["fit", "x.csv", "--out", "o"], ["x.csv", "is a folder"]),
        (lambda d: os.mkfifo(d / "s.json"), ["body", "--subject", "s.json"], ["s.json", "FIFO"]),
    ],
    ids=["fifo-trial", "fifo-sidecar", "fifo-gains", "device", "folder", "fifo-subject"],
)
def test_inputs_that_would_block_are_refused_before_reading(tmp_path, setup, args, words):
    # The issue: a FIFO as the trial blocked for good. timeout= makes a hang a failure here.
    setup(tmp_path)
    result = run_cli(*args, cwd=tmp_path, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "o").exists()


def test_a_folder_named_like_a_trial_in_a_cohort_is_recorded_as_failed(tmp_path, monkeypatch):
    monkeypatch.setattr("dipfit.fitting.fit", fake_fit)
    trials = tmp_path / "trials"
    trials.mkdir()
    write(trials, sway(), name="a")
    (trials / "x.csv").mkdir()
    os.mkfifo(trials / "y.csv")
    from dipfit.studies import study_cohort

    table = study_cohort(tmp_path / "out", trials=trials, progress=silent)
    bad = table.set_index("subject").loc[["x", "y"]]
    assert not bad.success.any() and bad.message.str.contains("not a file").all()


def test_a_cohort_whose_every_trial_fails_exits_1_with_each_reason_in_its_table(tmp_path, capsys):
    # Before: a KeyError traceback (the failed records hold no gain columns) and a fits/ folder left.
    from dipfit.cli import main

    trials = tmp_path / "trials"
    trials.mkdir()
    write(trials, sway().drop(columns=["hip_rad"]), name="no_hip")
    (trials / "x.csv").mkdir()
    out = tmp_path / "out"
    assert main(["study", "cohort", "--quick", "--trials", str(trials), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (f"dipfit study cohort: no step of the 2 trials was fitted; "
                                            f"{out}/cohort_gains.csv gives each trial's reason")
    table = pd.read_csv(out / "cohort_gains.csv").set_index("subject")
    assert not table.success.any()
    assert "missing columns ['hip_rad']" in table.loc["no_hip", "message"]
    assert "not a file" in table.loc["x", "message"]
    summary = pd.read_csv(out / "cohort_summary.csv")
    assert len(summary) == 0 and "kp_ankle_mean" in summary.columns


# -- the degrees hint --------------------------------------------------------------------------
def test_the_shipped_reference_and_a_real_standing_posture_are_standing_sway():
    trial = read_trial(datasets.path("reference_subject.csv"))
    assert _excursion(trial.body, trial.data[["ankle_rad", "hip_rad"]].to_numpy(), 100.0)[0] == 0
    # PDS subject 13's static trial (dos Santos et al. 2017, shipped): ankle from the malleoli to
    # the greater trochanter, hip from there to the shoulder, relative to the legs.
    static = pd.read_csv(datasets.path("PDS13static.txt"), sep="\t")

    def marker(name, axis):
        return ((static[f"R.{name}_{axis}"] + static[f"L.{name}_{axis}"]) / 2).to_numpy()

    forward = np.sign(marker("MT2", "X").mean() - marker("Heel", "X").mean())
    ankle_x = (marker("Ankle", "X") + marker("Ankle.Medial", "X")) / 2
    ankle_y = (marker("Ankle", "Y") + marker("Ankle.Medial", "Y")) / 2
    legs = np.arctan2(forward * (marker("GTR", "X") - ankle_x), marker("GTR", "Y") - ankle_y)
    trunk = np.arctan2(forward * (marker("Shoulder", "X") - marker("GTR", "X")),
                       marker("Shoulder", "Y") - marker("GTR", "Y"))
    q = np.column_stack([legs, trunk - legs])
    assert 0 < np.degrees(legs.mean()) < 10  # a real, slightly forward posture
    body = Body.from_anthropometrics(65.35, 1.75, foot_length=0.2405)  # subject 13 (SOURCE.md)
    assert _excursion(body, q, 100.0)[0] == 0
    _check_standing(Path("PDS13static.txt"), pd.DataFrame(q, columns=["ankle_rad", "hip_rad"]), body, 100.0)


@pytest.fixture(scope="module")
def reference():
    return read_trial(datasets.path("reference_subject.csv"))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(step=st.integers(0, 11), scale=st.floats(0.3, 1.5), mass=st.floats(50, 110), height=st.floats(1.55, 2.0),
       in_degrees=st.floats(0.26, 1.2))
def test_standing_sway_passes_and_the_same_sway_in_degrees_is_refused(reference, step, scale, mass, height,
                                                                      in_degrees):
    # The issue: angles in degrees small enough to pass the 1.2 rad check gave a 90 deg hip
    # swing and a CoP 0.22 m beyond the toe, exit 0. Sway a body can make: a step of the shipped
    # reference subject (the closed loop, in- or anti-phase), scaled, on another body.
    frequency = sorted(reference.data.frequency_hz.unique())[step]
    data = reference.data[reference.data.frequency_hz == frequency].reset_index(drop=True)
    data = data.assign(ankle_rad=data.ankle_rad * scale, hip_rad=data.hip_rad * scale)
    body = Body.from_anthropometrics(mass, height, foot_length=0.111 * height)  # 0.20 m at 1.80 m
    _check_standing(Path("t.csv"), data, body, 100.0)  # radians: standing sway, accepted
    q = np.degrees(data[["ankle_rad", "hip_rad"]].to_numpy())
    q *= in_degrees / np.abs(q).max()  # a sway whose values in degrees peak at in_degrees: under 1.2
    degrees = data.assign(ankle_rad=q[:, 0], hip_rad=q[:, 1])
    in_phase = np.corrcoef(data.ankle_rad, data.hip_rad)[0, 1] > 0  # the step's own mode, not its frequency
    assume(in_phase or in_degrees > 0.65)  # anti-phase sway below 0.65 reads as plausible radians
    with pytest.raises(DataError) as info:
        _check_standing(Path("t.csv"), degrees, body, 100.0)
    message = str(info.value)
    assert "not standing sway in radians" in message and "numpy.radians" in message
    assert "ankle_rad peaks at" in message or "hip_rad peaks at" in message


def test_the_column_in_degrees_is_the_one_named(tmp_path):
    data = sway(20, 0.5, ankle=(np.radians(2), 0.02), hip=(np.radians(0.8), 0.0))
    hip_in_degrees = data.assign(hip_rad=np.degrees(data.hip_rad))
    with pytest.raises(DataError, match=r"hip_rad peaks at [01]\.\d+: if it is in degrees, convert with numpy"):
        read_trial(write(tmp_path, hip_in_degrees))
    both = data.assign(ankle_rad=np.degrees(data.ankle_rad) / 3, hip_rad=np.degrees(data.hip_rad))
    with pytest.raises(DataError, match="they are in degrees"):
        read_trial(write(tmp_path, both))


# -- step labels -------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(frequency=st.floats(0.1, 0.65), ratio=st.floats(0.5, 2.0), noise=st.floats(0, 0.002))
def test_a_label_that_contradicts_the_target_is_refused_with_both_numbers(frequency, ratio, noise):
    # The issue: a 0.30 Hz label on a 0.60 Hz target was fitted "successfully" with wrong gains.
    label = round(frequency * ratio, 3)
    assume(label > 0)
    data = sway(max(12.0, 3 / frequency), frequency, seed=1)
    data["target_m"] += np.random.default_rng(2).normal(0, noise, len(data))
    data["frequency_hz"] = label
    assert abs(target_frequency(data.time_s.to_numpy(), data.target_m.to_numpy()) - frequency) < 0.01 * frequency
    tolerance = max(0.05 * label, 0.01)
    gap = abs(label - frequency)
    assume(abs(gap - tolerance) > 0.1 * tolerance)  # away from the boundary, where estimation noise decides
    if gap > tolerance:
        with pytest.raises(DataError) as info:
            _check_labels(Path("t.csv"), data)
        import re

        estimated = float(re.search(r"oscillating at ([\d.]+) Hz", str(info.value)).group(1))
        assert f"labelled {label:g} Hz" in str(info.value) and abs(estimated - frequency) < 0.01 * frequency
    else:
        _check_labels(Path("t.csv"), data)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d: d.assign(frequency_hz=-d.frequency_hz), ["frequency_hz = -0.2 at row 2", "positive"]),
        (lambda d: d.assign(frequency_hz=0.0), ["frequency_hz = 0 at row 2", "positive"]),
        (lambda d: d.assign(target_m=0.1), ["target_m does not move"]),
        (lambda d: d.assign(ankle_rad=0.0, hip_rad=0.0), ["ankle_rad does not move", "undefined"]),
        (lambda d: d.assign(hip_rad=np.where(d.time_s < 7.5, d.hip_rad, 0.01), frequency_hz=np.where(
            d.time_s < 7.5, 0.2, 0.21)), ["hip_rad does not move in the 0.21 Hz step"]),
    ],
    ids=["negative", "zero", "flat-target", "flat-angles", "flat-step"],
)
def test_labels_and_angles_analyze_would_have_misread_are_refused(tmp_path, change, words):
    # The issue: analyze wrote steps at -0.6 Hz, merged two steps labelled 0 Hz and called
    # all-zero angles in-phase.
    with pytest.raises(DataError) as info:
        read_trial(write(tmp_path, change(sway(15, 0.2))))
    for word in words:
        assert word in str(info.value)


def test_asking_for_a_step_twice_or_one_not_in_the_trial(tmp_path, capsys):
    path = write(tmp_path, sway(15, 0.2))
    trial = read_trial(path)
    with pytest.raises(DataError, match=r"steps \[0\.2\] Hz are asked for more than once"):
        trial.fit_steps([0.2, 0.2])
    with pytest.raises(DataError, match=r"steps \[0\.3\] Hz are not in the trial \(it has \[0\.2\]\)"):
        trial.fit_steps([0.3])
    with pytest.raises(SystemExit) as exit_info:  # argparse's own exit, with its message on one line
        main(["fit", str(path), "--steps", "0.2,0.2", "--out", str(tmp_path / "o")])
    line = one_line(capsys, exit_info.value.code)
    assert "0.2 Hz given more than once" in line  # not "steps [] Hz are not in the trial"


# -- sizes -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "options",
    [dict(frequencies=[1e-6]), dict(periods=1e9), dict(frequencies=[1e-300], periods=1e308)],
    ids=["1e-6 Hz", "1e9 periods", "overflow"],
)
def test_absurd_protocols_are_refused_before_allocating(options):
    from dipfit.protocols import stepped

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    with pytest.raises(ProtocolError, match=r"memory|does not end"):
        stepped(**options)
    assert time.perf_counter() - start < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000  # kB: nothing allocated


def test_absurd_protocols_on_the_command_line_are_one_line(capsys):
    chirp = ["--protocol", "chirp-up", "--chirp-duration", "1e9"]
    for args in (["--frequencies", "1e-6"], ["--periods", "1e9"], chirp):
        line = one_line(capsys, main(["simulate", *args, "--out", "unused"]))
        assert "would need about" in line and "memory" in line
    assert not Path("unused").exists()


def step(samples: int, frequency=0.1):
    from dipfit.fitting import Step

    t = np.arange(samples) / 100.0
    return Step(t, 0.1 * np.sin(2 * np.pi * frequency * t), np.zeros((samples, 2)), frequency)


def test_oversized_fit_steps_are_refused_before_any_nlp_is_built(monkeypatch):
    # The issue: a 500,000-sample step ended in std::bad_alloc after 7.5 GB.
    from dipfit import limits

    with pytest.raises(FitError, match="500000 samples, more than the 100000"):
        limits.require_fit_memory([step(500_000)], "big.csv", rate=100.0)
    monkeypatch.setattr(limits, "available_memory", lambda: 1e9)  # a small machine
    with pytest.raises(FitError, match=r"0\.1 Hz step of small\.csv \(50000 samples\) would need about 1\.4 GB"):
        limits.require_fit_memory([step(50_000)], "small.csv", rate=100.0)
    with pytest.raises(FitError, match="in one NLP"):
        limits.require_fit_memory([step(20_000), step(20_000, 0.2)], "small.csv", joint=True)
    limits.require_fit_memory([step(10_000)], "small.csv")  # the paper's longest step: fine


def test_available_memory_is_a_plausible_number():
    from dipfit.limits import available_memory

    assert 1e8 < available_memory() < 1e14


# -- gains and bodies --------------------------------------------------------------------------
GAINS = {"kp_ankle": 3500, "kp_hip": 2600, "kd_ankle": 520, "kd_hip": 680, "stiffness_ankle": 1000,
         "stiffness_hip": 260, "damping_ankle": 60, "damping_hip": 24}


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ({k: v for k, v in GAINS.items() if k != "damping_hip"}, ["missing gains ['damping_hip']"]),
        ({"kp": [1, 2], "kd": [1, 2], "stiffness": [1, 2]}, ["missing gains ['damping']"]),
        ({**GAINS, "damping_hp": 1}, ["'damping_hp'", "did you mean 'damping_hip'?"]),
        ({"kp": [1, 2], "kd": [1, 2], "stiffness": [1, 2], "damping": [1]}, ["damping = [1]", "[ankle, hip]"]),
        ({**GAINS, "kp_hip": "fast"}, ["kp_hip = 'fast'", "number"]),
        ([1, 2], ["JSON object", "list"]),
    ],
)
def test_gains_files_name_what_is_wrong(tmp_path, capsys, content, words):
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(content))
    line = one_line(capsys, main(["simulate", "--gains", str(path), "--out", str(tmp_path / "o")]))
    for word in words:
        assert word in line
    assert not (tmp_path / "o").exists()


def test_body_from_json_tells_text_from_paths(tmp_path):
    with pytest.raises(BodyError, match=r"'not json' is neither JSON text .* nor an existing file"):
        Body.from_json("not json")
    body = Body.paper_subject()
    path = tmp_path / "body.json"
    path.write_text("\ufeff" + body.to_json())
    assert Body.from_json(path) == body == Body.from_json(str(path)) == Body.from_json("\ufeff" + body.to_json())
    os.mkfifo(tmp_path / "fifo.json")
    with pytest.raises(BodyError, match="FIFO"):
        Body.from_json(tmp_path / "fifo.json")


# -- the command line: one line, exit 2, or a bug -----------------------------------------------
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["fit", "missing.csv", "--out", "o"], ["missing.csv", "no such file"]),
        (["simulate", "--out", ""], ["--out is empty"]),
        (["simulate", "--bogus", "--out", "o"], ["unrecognized arguments: --bogus", "--help"]),
        (["study", "cohort", "--scheduler", "foo:bar", "--out", "o"], ["--scheduler 'foo:bar'", "tcp://HOST:PORT"]),
        (["study", "cohort", "--trials", "nowhere", "--out", "o"], ["--trials nowhere", "no such folder"]),
        (["study", "cohort", "--trials", ".", "--out", "."], ["--trials", "outside the trials"]),
    ],
)
def test_command_line_failures_are_one_line_with_exit_2(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "o").exists()


def test_every_dipfit_error_and_os_error_is_one_line_and_anything_else_a_traceback(monkeypatch, capsys):
    import dipfit.cli as cli

    for error, code in ((DataError("x.csv: broken; fix it"), 2), (OSError(28, "No space left on device", "o"), 2),
                        (MemoryError(), 2), (KeyboardInterrupt(), 130)):
        def fail(args, error=error):
            raise error

        monkeypatch.setattr(cli, "_body_command", fail)
        line = one_line(capsys, cli.main(["body"]), code)
        assert line.startswith("dipfit body: ")
    monkeypatch.setattr(cli, "_body_command", lambda args: 1 / 0)
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        cli.main(["body"])


def test_dipfit_errors_derive_from_the_builtins_they_resemble():
    from dipfit import errors

    for name in errors.__all__:
        cls = getattr(errors, name)
        if issubclass(cls, Warning):  # what dipfit accepts but doubts: one base, a UserWarning
            assert issubclass(cls, errors.DipfitWarning) and issubclass(cls, UserWarning)
            assert not issubclass(cls, errors.DipfitError)
            continue
        assert issubclass(cls, errors.DipfitError)
        assert cls is errors.DipfitError or issubclass(cls, ValueError | RuntimeError | OSError | TypeError)


# -- cohort resume -----------------------------------------------------------------------------
def fake_fit(trial, saturation=True, **options):
    """A fit in microseconds with the real table layout: gains from the body's mass."""
    from dipfit.controller import GAIN_NAMES

    rows = []
    body = trial.body
    for s in trial.fit_steps():
        rows.append({"frequency_hz": s.frequency, **{n: body.mass * (k + 1) + s.frequency for k, n in
                                                      enumerate(GAIN_NAMES)}, "status": "Solve_Succeeded",
                     "success": True, "message": "fake"})

    class Table:
        def to_dataframe(self):
            return pd.DataFrame(rows)

    return Table()


def damage_truncate(fits, trial, fraction):
    path = fits / "a.csv"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


DAMAGES = {
    "truncated": damage_truncate,
    "empty": lambda fits, trial, f: (fits / "a.csv").write_bytes(b""),
    "digit changed": lambda fits, trial, f: (fits / "a.csv").write_text(
        (fits / "a.csv").read_text().replace("70.2", "71.2", 1)),
    "record missing": lambda fits, trial, f: (fits / "a.done.json").unlink(),
    "record broken": lambda fits, trial, f: (fits / "a.done.json").write_text("{"),
    "trial changed": lambda fits, trial, f: trial.write_text(trial.read_text().replace("\n0.01,", "\n0.010,", 1)),
}


@pytest.fixture(scope="module")
def finished_cohort(tmp_path_factory):
    """A cohort of two trials fitted (by the fake fit) once; tests damage copies of it."""
    import dipfit.fitting
    from dipfit.studies import study_cohort

    folder = tmp_path_factory.mktemp("finished")
    trials = folder / "trials"
    trials.mkdir()
    write(trials, sway(15, 0.2), name="a")
    write(trials, sway(15, 0.2, seed=3), {**META, "subject": {**SUBJECT, "mass_kg": 80.0}}, name="b")
    real, dipfit.fitting.fit = dipfit.fitting.fit, fake_fit
    try:
        table = study_cohort(folder / "out", trials=trials, progress=silent)
    finally:
        dipfit.fitting.fit = real
    return folder, table


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=st.sampled_from(sorted(DAMAGES)), fraction=st.floats(0.0, 0.999))
def test_a_damaged_or_incomplete_cohort_result_is_recomputed_never_trusted(tmp_path_factory, monkeypatch,
                                                                           finished_cohort, damage, fraction):
    # The issue: a result file cut short by a crash was "skipped" and trusted; its empty success
    # counted as a success, or a truncated number entered the means.
    import shutil

    import matplotlib.pyplot as plt

    from dipfit.studies import cohort

    source, fresh = finished_cohort
    tmp_path = tmp_path_factory.mktemp("cohort")
    shutil.copytree(source, tmp_path, dirs_exist_ok=True)
    trials, fits = tmp_path / "trials", tmp_path / "out" / "fits"
    monkeypatch.setattr("dipfit.fitting.fit", fake_fit)
    monkeypatch.setattr(cohort, "save", lambda figure, path: (plt.close(figure), path.write_bytes(b"figure")))
    untouched = (fits / "b.csv").read_bytes()
    DAMAGES[damage](fits, trials / "a.csv", fraction)
    (fits / ".a.csv.999.part").write_text("half")  # a killed run's leftover
    messages = []
    again = cohort.study_cohort(tmp_path / "out", trials=trials,
                                progress=lambda d, t, m: messages.append(f"[{d}/{t}] {m}" if t else m))
    assert any(m.startswith("a: recomputing") for m in messages), messages
    assert "[1/2] b: skipped" in messages and (fits / "b.csv").read_bytes() == untouched
    pd.testing.assert_frame_equal(again, fresh)
    assert again.success.dtype == bool and again.success.all()
    summary = pd.read_csv(tmp_path / "out" / "cohort_summary.csv")
    assert (summary.kp_ankle_count == 2).all()
    assert np.allclose(summary.kp_ankle_mean, fresh.groupby("frequency_hz").kp_ankle.mean())
    assert not list(fits.glob("*.part")) and not list(fits.glob(".*.part"))


def test_a_result_fitted_with_the_other_saturation_setting_is_recomputed(finished_cohort, tmp_path, monkeypatch):
    import shutil

    from dipfit.studies import cohort

    shutil.copytree(finished_cohort[0], tmp_path, dirs_exist_ok=True)
    monkeypatch.setattr("dipfit.fitting.fit", fake_fit)
    trusted, why = cohort.result_state(tmp_path / "trials" / "a.csv", tmp_path / "out" / "fits", saturation=True)
    assert not trusted and "saturation off" in why


# -- Dask --------------------------------------------------------------------------------------
@pytest.mark.parametrize("address", ["foo:bar", "127.0.0.1:8786", "http://127.0.0.1:8786", "tcp://127.0.0.1",
                                     "tcp://:8786", "tcp://127.0.0.1:99999", "tcp://127.0.0.1:8786/x"])
def test_scheduler_addresses_that_are_not_tcp_host_port_are_refused(address):
    from dipfit.parallel import check_scheduler_address

    with pytest.raises(DipfitError, match="--scheduler"):
        check_scheduler_address(address)
    assert check_scheduler_address("tcp://127.0.0.1:8786") == ("127.0.0.1", 8786)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serving(handler_class):
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler_class)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


class Banner(http.server.BaseHTTPRequestHandler):
    def setup(self):
        super().setup()
        self.wfile.write(b"SSH-2.0-OpenSSH_9.6\r\n")
        self.wfile.flush()


@pytest.fixture
def cohort_trials(tmp_path):
    trials = tmp_path / "trials"
    trials.mkdir()
    write(trials, sway(15, 0.2), name="a")
    return trials


def test_a_refused_port_a_web_server_and_another_service_are_one_line_at_once(tmp_path, cohort_trials, monkeypatch):
    # The issue: --scheduler pointed at a web server printed nothing for minutes.
    from dipfit import parallel
    from dipfit.studies import cohort

    monkeypatch.setattr(parallel, "SCHEDULER_TIMEOUT_S", 1.0)
    cases = [(f"tcp://127.0.0.1:{free_port()}", "connection refused")]
    with serving(http.server.SimpleHTTPRequestHandler) as web, serving(Banner) as ssh:
        cases += [(web, "sent no Dask handshake within 1 s"), (ssh, "it says 'SSH-2.0-OpenSSH_9.6'")]
        for address, words in cases:
            start = time.monotonic()
            with pytest.raises(SchedulerError) as info:
                cohort.study_cohort(tmp_path / "out", trials=cohort_trials, scheduler=address, progress=lines())
            assert time.monotonic() - start < 5
            assert str(info.value).startswith(f"--scheduler {address}: ") and words in str(info.value)
    assert not (tmp_path / "out" / "fits").exists()


@contextlib.contextmanager
def garbage_server(payload: bytes):
    """A TCP server on 127.0.0.1 that writes ``payload`` to each connection (bounded: 20 s at most)."""
    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(0.2)
    stop = threading.Event()

    def serve():
        deadline = time.monotonic() + 20
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                connection, _ = listener.accept()
            except OSError:
                continue
            with connection, contextlib.suppress(OSError):
                connection.sendall(payload)
                time.sleep(0.5)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(5)
        listener.close()


def test_a_server_that_sends_bytes_not_dask_is_named_not_out_of_memory(tmp_path, cohort_trials, monkeypatch, capsys):
    # Before: dask read a frame length from the garbage, and the cohort said "out of memory".
    from dipfit import parallel
    from dipfit.cli import main

    monkeypatch.setattr(parallel, "SCHEDULER_TIMEOUT_S", 2.0)
    garbage = bytes(range(256)) * 4
    with garbage_server(garbage) as address:
        with pytest.raises(SchedulerError) as info:
            parallel.probe_scheduler(address)
        assert str(info.value).startswith(f"--scheduler {address} is not a Dask scheduler (it answered with bytes "
                                          "that are not Dask's protocol)")
        start = time.monotonic()
        assert main(["study", "cohort", "--trials", str(cohort_trials), "--scheduler", address,
                     "--out", str(tmp_path / "out")]) == 2
        assert time.monotonic() - start < 30
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "is not a Dask scheduler" in err and "memory" not in err


def test_a_dask_handshake_passes_the_framing_check():
    from dipfit.parallel import _dask_framing

    handshake = (b":\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00*\x00\x00\x00\x00\x00\x00\x00"
                 b"\x83\xabcompression\xc0\xa6python\x93\x03\x0b\x07\xafpickle-protocol\x05")  # distributed 2026.11
    assert _dask_framing(handshake) and _dask_framing(handshake[:24])
    assert not _dask_framing(bytes(range(256))) and not _dask_framing(b"\xff" * 64)


@pytest.fixture
def scheduler():
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                "--port", str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
            break
        time.sleep(0.2)
    yield process, f"tcp://127.0.0.1:{port}"
    process.kill()
    process.wait()


def test_a_scheduler_without_workers_or_lost_mid_run_is_one_line_naming_it(tmp_path, cohort_trials, scheduler,
                                                                           monkeypatch):
    from dipfit import parallel
    from dipfit.studies import cohort

    monkeypatch.setattr(parallel, "NO_WORKER_TIMEOUT_S", 2.0)
    monkeypatch.setattr(parallel, "POLL_S", 0.5)
    process, address = scheduler
    with pytest.raises(SchedulerError, match=rf"--scheduler {address}: the scheduler has had no worker for 2 s"):
        cohort.study_cohort(tmp_path / "a", trials=cohort_trials, scheduler=address, progress=silent)
    monkeypatch.setattr(parallel, "NO_WORKER_TIMEOUT_S", 600.0)
    threading.Timer(3.0, process.kill).start()  # the scheduler dies while the fits wait for it
    start = time.monotonic()
    with pytest.raises(SchedulerError) as info:
        cohort.study_cohort(tmp_path / "b", trials=cohort_trials, scheduler=address, progress=silent)
    assert time.monotonic() - start < 60
    assert str(info.value).startswith(f"--scheduler {address}: ") and "lost" in str(info.value)
    assert "no fit had finished" in str(info.value)


def test_stderr_of_a_refused_run_is_exactly_one_line(tmp_path):
    # Everything printed on stderr counts: no warning, no logging, no usage text.
    path = write(tmp_path, sway().assign(frequency_hz=0.4))
    result = run_cli("fit", str(path), "--out", "o", cwd=tmp_path)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and "labelled 0.4 Hz" in result.stderr and "at 0.200 Hz" in result.stderr


def test_a_synthetic_cohort_appears_whole_and_never_replaces_a_folder_of_yours(tmp_path):
    from dipfit.studies.cohort import _make_complete

    def half(folder):
        folder.mkdir()
        (folder / "subject_00.csv").write_text("half")
        raise KeyboardInterrupt  # Ctrl-C while the cohort is being made

    with pytest.raises(KeyboardInterrupt):
        _make_complete(tmp_path / "trials", half)
    assert list(tmp_path.iterdir()) == []  # no half cohort, visible or hidden
    (tmp_path / ".trials.999.partial").mkdir()  # a killed run's leftover
    mine = tmp_path / "trials"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="holds files but no trial CSV"):
        _make_complete(mine, lambda folder: (folder.mkdir(), (folder / "a.csv").write_text("x")))
    assert (mine / "notes.txt").read_text() == "mine" and not (tmp_path / ".trials.999.partial").exists()
    mine.joinpath("notes.txt").unlink()
    _make_complete(mine, lambda folder: (folder.mkdir(), (folder / "a.csv").write_text("x")))
    assert [p.name for p in mine.iterdir()] == ["a.csv"]


def test_a_newcomers_wrong_objects_get_one_dipfit_error_with_the_fix(tmp_path):
    import dipfit as dp

    body = dp.Body.from_anthropometrics(70.0, 1.75)
    with pytest.raises(dp.UsageError, match=r"needs a ClosedLoop, got a Body: make one with dp.ClosedLoop"):
        dp.simulate(body, dp.stepped())
    with pytest.raises(dp.UsageError, match="needs a Protocol"):
        dp.simulate(dp.ClosedLoop(dp.DIP(body)), [0.2, 0.3])
    with pytest.raises(dp.UsageError, match="fit needs a Trial"):
        dp.fit({"ankle_rad": [0.0]})
    with pytest.raises(TypeError):  # a UsageError is a TypeError too: existing handlers keep working
        dp.fit(3)
    with pytest.raises(dp.DataError, match="no such file"):  # a path is read, and checked, first
        dp.fit(tmp_path / "missing.csv")


@pytest.mark.parametrize("sep", [",", ";"])
def test_trailing_empty_columns_are_ignored(tmp_path, sep):
    # A spreadsheet's export ends each line with separators: pandas named them 'Unnamed: 5' ... and
    # the trial was refused as having an index column.
    path = write(tmp_path, sway(15, 0.2), sep=sep)
    clean = read_trial(path)
    path.write_text("".join(f"{line}{sep * 3}\n" for line in path.read_text().splitlines()))
    trial = read_trial(path)
    assert list(trial.data.columns) == list(clean.data.columns)
    path.write_text("".join(f"{line}{sep}{'1' if k == 3 else ''}\n"
                            for k, line in enumerate(path.read_text().splitlines())))
    with pytest.raises(DataError, match="a column without a name"):  # one value: a column after all
        read_trial(path)
