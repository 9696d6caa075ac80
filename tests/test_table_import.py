"""``dipfit import`` of a lab's own table (CSV, TSV, text, Excel), then ``dipfit analyze``.

The tables are made from two steps of the shipped synthetic reference subject, written as a lab
might: its own column names, degrees and millimetres, times in ms, the ankle as the shank-foot
joint angle, the hip counted the other way, a trailing separator. Importing must give the
trial's own columns back.
"""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from dipfit import datasets
from dipfit.cli import main
from dipfit.io import read_trial

SUBJECT = {"id": "P03", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}
COLUMNS = "time=Time,ankle=Ankle (deg),hip=Hip (deg),target=Target (mm),head=Head X (mm)"
UNITS = "ankle=deg,hip=deg,target=mm,time=ms,head=mm"


def reference(steps=(0.3, 0.35)):
    data = pd.read_csv(datasets.path("reference_subject.csv"))
    return data[data.frequency_hz.isin(steps)].reset_index(drop=True)


def lab_table(data, *, shank=True, flip_hip=True):
    """The trial as a lab's export: degrees, mm, ms, its own names."""
    ankle = np.degrees(data.ankle_rad)
    return pd.DataFrame({"Time": data.time_s * 1000, "Target (mm)": data.target_m * 1000,
                         "Ankle (deg)": 90 - ankle if shank else ankle,
                         "Hip (deg)": np.degrees(data.hip_rad) * (-1 if flip_hip else 1),
                         "Head X (mm)": data.head_m * 1000})


def write_csv(path, table, *, sep=",", decimal=".", trailing=False):
    text = table.to_csv(index=False, sep=sep, decimal=decimal, float_format="%.6f")
    if trailing:
        text = text.replace("\n", f"{sep}\n")
    path.write_text(text)
    return path


@pytest.fixture
def subject(tmp_path):
    path = tmp_path / "subject.json"
    path.write_text(json.dumps(SUBJECT))
    return path


def imported(tmp_path, source, subject, *extra):
    out = tmp_path / "trial.csv"
    status = main(["import", str(source), "--out", str(out), "--subject", str(subject), "--columns", COLUMNS,
                   "--units", UNITS, *extra])
    return status, out


def assert_same_trial(out, data):
    trial = read_trial(out).data
    np.testing.assert_allclose(trial.time_s, data.time_s, atol=1e-9)
    np.testing.assert_allclose(trial.ankle_rad, data.ankle_rad, atol=1e-7)
    np.testing.assert_allclose(trial.hip_rad, data.hip_rad, atol=1e-7)
    np.testing.assert_allclose(trial.target_m, data.target_m, atol=1e-8)
    np.testing.assert_allclose(trial.head_m, data.head_m, atol=1e-8)


def test_a_lab_csv_imports_and_analyzes_from_the_command_line(tmp_path, subject):
    data = reference()
    source = write_csv(tmp_path / "export.csv", lab_table(data), trailing=True)
    out = tmp_path / "trial.csv"
    command = [sys.executable, "-m", "dipfit.cli"]
    done = subprocess.run([*command, "import", str(source), "--out", str(out), "--subject", str(subject),
                           "--columns", COLUMNS, "--units", UNITS, "--ankle-from", "shank", "--signs", "hip=-1"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "9000 frames at 100 Hz" in done.stdout or "frames at 100 Hz" in done.stdout, done.stdout
    assert "empty column left out" in done.stdout  # the trailing separator, not an unknown column
    assert_same_trial(out, data)
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert sidecar["subject"] == SUBJECT and sidecar["sampling_rate_hz"] == 100.0
    assert "ankle=Ankle (deg)" in sidecar["source"] and "90 deg - the shank-foot angle" in sidecar["source"]
    done = subprocess.run([*command, "analyze", str(out), "--out", str(tmp_path / "analysis")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    steps = pd.read_csv(tmp_path / "analysis" / "steps.csv")
    assert steps.frequency_hz.tolist() == [0.3, 0.35]


@pytest.mark.slow
def test_a_lab_csv_imports_and_fits(tmp_path, subject):
    source = write_csv(tmp_path / "export.csv", lab_table(reference(steps=(0.2,))))
    status, out = imported(tmp_path, source, subject, "--ankle-from", "shank", "--flip", "hip")
    assert status == 0
    assert main(["fit", str(out), "--steps", "0.2", "--out", str(tmp_path / "fit")]) == 0
    gains = pd.read_csv(tmp_path / "fit" / "gains.csv")
    assert gains.status.isin(["Solve_Succeeded", "Solved_To_Acceptable_Level"]).all()


def test_tsv_with_decimal_commas_txt_with_semicolons_and_the_flip_option(tmp_path, subject):
    data = reference(steps=(0.3,))
    for name, sep in (("export.tsv", "\t"), ("export.txt", ";")):
        source = write_csv(tmp_path / name, lab_table(data), sep=sep, decimal=",")
        status, out = imported(tmp_path, source, subject, "--ankle-from", "shank", "--flip", "hip")
        assert status == 0, name
        assert_same_trial(out, data)


def test_an_excel_sheet_with_the_ankle_from_the_vertical_and_a_map_file(tmp_path, subject, capsys):
    data = reference(steps=(0.3,))
    table = lab_table(data, shank=False, flip_hip=False)
    source = tmp_path / "export.xlsx"
    with pd.ExcelWriter(source, engine="openpyxl") as book:
        pd.DataFrame({"note": ["calibration"]}).to_excel(book, sheet_name="Notes", index=False)
        table.to_excel(book, sheet_name="Trial 1", index=False)
    lab_map = tmp_path / "lab.json"
    lab_map.write_text(json.dumps({"columns": {"time": "Time", "ankle": "Ankle (deg)", "hip": "Hip (deg)",
                                               "target": "Target (mm)", "head": "Head X (mm)"},
                                   "units": {"time": "ms", "ankle": "deg", "hip": "deg", "target": "mm",
                                             "head": "mm"}}))
    out = tmp_path / "trial.csv"
    args = ["import", str(source), "--out", str(out), "--subject", str(subject), "--map", str(lab_map)]
    assert main([*args, "--sheet", "Trial 1"]) == 0
    assert_same_trial(out, data)
    capsys.readouterr()
    assert main([*args, "--sheet", "Trail 1"]) == 2
    err = capsys.readouterr().err
    assert "no sheet 'Trail 1' (did you mean 'Trial 1'?)" in err and "'Notes', 'Trial 1'" in err


def test_no_time_column_takes_the_rate(tmp_path, subject):
    data = reference(steps=(0.3,))
    data = data.assign(time_s=data.time_s - data.time_s.iloc[0])
    source = write_csv(tmp_path / "export.csv", lab_table(data).drop(columns="Time"))
    out = tmp_path / "trial.csv"
    assert main(["import", str(source), "--out", str(out), "--subject", str(subject), "--columns",
                 COLUMNS.replace("time=Time,", ""), "--units", UNITS.replace(",time=ms", ""), "--rate", "100",
                 "--ankle-from", "shank", "--signs", "hip=-1"]) == 0
    assert_same_trial(out, data)


def test_every_subject_form_imports(tmp_path, capsys):
    data = reference(steps=(0.3,))
    source = write_csv(tmp_path / "export.csv", lab_table(data))
    assert main(["body", "--json"]) == 0
    forms = {"flat": SUBJECT, "sidecar": {"subject": SUBJECT, "sampling_rate_hz": 50.0, "source": "x"},
             "body": json.loads(capsys.readouterr().out)}
    for name, form in forms.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(form))
        status, out = imported(tmp_path, source, path, "--ankle-from", "shank", "--flip", "hip")
        assert status == 0, capsys.readouterr().err
        sidecar = json.loads(out.with_suffix(".json").read_text())
        assert sidecar["subject"]["mass_kg"] == pytest.approx(75.0)
        assert ("body" in sidecar) == (name == "body")


@pytest.mark.parametrize(
    ("change", "args", "words"),
    [
        # a column that is not in the file: its columns listed, the closest suggested
        (None, ["--columns", COLUMNS.replace("Ankle (deg)", "ankle deg")],
         ["no column 'ankle deg' (for ankle)", "did you mean 'Ankle (deg)'?", "'Time', 'Target (mm)'",
          "fix --columns ankle=NAME"]),
        (None, ["--columns", COLUMNS.replace("hip=", "hips=")], ["unknown role 'hips'", "did you mean 'hip'?"]),
        (None, ["--columns", "time=Time,ankle=Ankle (deg)"], ["no column named for target, hip"]),
        (None, ["--units", UNITS.replace("ankle=deg", "ankle=degs")],
         ["unknown unit 'degs' for ankle", "give --units ankle=UNIT", "rad, deg"]),
        (None, ["--units", UNITS.replace("target=mm", "target=inch")], ["unknown unit 'inch' for target", "mm"]),
        (None, ["--units", "mm"], ["--units 'mm'", "ROLE=UNIT"]),
        (None, ["--signs", "hip=2"], ["sign 2 for hip", "1 or -1"]),
        (None, ["--flip", "time"], ["'time' has no sign to flip"]),
        (None, ["--sheet", "Trial 1"], ["--sheet applies to .xlsx"]),
        (None, ["--target", "Target (mm)"], ["--target apply to C3D and OpenSim", "--columns"]),
        # the ankle as the shank-foot angle, read as the angle from the vertical
        (None, ["--ankle-from", "vertical"], ["median of 88", "shank and foot", "--ankle-from shank"]),
        # degrees given as rad, and rad given as deg
        (None, ["--units", UNITS.replace("hip=deg", "hip=rad"), "--ankle-from", "shank"],
         ["'Hip (deg)'", "read as rad", "--units hip=deg"]),
        (lambda t: t.assign(**{"Hip (deg)": np.radians(t["Hip (deg)"])}), ["--ankle-from", "shank"],
         ["'Hip (deg)'", "read as degrees: these look like radians", "--units hip=rad"]),
        (lambda t: t.assign(**{"Ankle (deg)": 90 - t["Ankle (deg)"]}), ["--ankle-from", "shank"],
         ["--ankle-from shank expects the shank-foot angle", "--ankle-from vertical"]),
        # millimetres given as metres: the trial's own check, with the options that mend it
        (None, ["--units", UNITS.replace("target=mm", "target=m"), "--ankle-from", "shank"],
         ["would not be usable", "target_m", "check --units for target"]),
        (lambda t: t.assign(**{"Hip (deg)": t["Hip (deg)"].astype(object).where(t.index != 7, "n/a")}),
         ["--ankle-from", "shank"], ["'Hip (deg)' (for hip) is 'n/a' in row 8 (line 9)", "a number in every row"]),
        (lambda t: t.assign(Time=t.Time[::-1].to_numpy()), ["--ankle-from", "shank"], ["'Time' does not increase"]),
        (lambda t: t.assign(**{"Ankle (deg)": np.radians(t["Ankle (deg)"])}), ["--ankle-from", "shank"],
         ["'Ankle (deg)' has a median of 1.5", "look like radians", "--units ankle=rad"]),
        (lambda t: pd.concat([t, t[["Hip (deg)"]]], axis=1), ["--ankle-from", "shank"],
         ["'Hip (deg)' (for hip) appears more than once", "rename one"]),
    ],
)
def test_a_bad_table_or_option_is_one_line_and_writes_nothing(tmp_path, subject, capsys, change, args, words):
    table = lab_table(reference(steps=(0.3,)), flip_hip=False)
    if change is not None:
        table = change(table)
    source = write_csv(tmp_path / "export.csv", table)
    out = tmp_path / "out"
    out.mkdir()
    options = {"--columns": COLUMNS, "--units": UNITS}
    for k in range(0, len(args), 2):
        options[args[k]] = args[k + 1]
    status = main(["import", str(source), "--out", str(out / "t.csv"), "--subject", str(subject),
                   *[item for pair in options.items() for item in pair]])
    err = capsys.readouterr().err
    assert status == 2
    assert len(err.strip().splitlines()) == 1, err
    assert str(source) in err or "--" in err, err
    for word in words:
        assert word in err, err
    assert list(out.iterdir()) == []


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"", ["the file is empty"]),
        (b"\x00\x01\x02binary\xff\xfe", ["export"]),
        (b"Time,Ankle (deg)\n1,2\n", ["no column 'Hip (deg)'"]),
        (b"Time,Target (mm),Ankle (deg),Hip (deg),Head X (mm)\n0,1,90,1,2\n", ["1 rows of data"]),
    ],
)
def test_hostile_tables_are_refused_in_one_line(tmp_path, subject, capsys, content, words):
    source = tmp_path / "export.csv"
    source.write_bytes(content)
    status, out = imported(tmp_path, source, subject, "--ankle-from", "shank")
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    for word in words:
        assert word in err, err
    assert not out.exists()


def test_a_text_file_named_xlsx_and_a_table_without_columns_are_refused(tmp_path, subject, capsys):
    fake = tmp_path / "export.xlsx"
    fake.write_text("Time,Ankle\n")
    status, _ = imported(tmp_path, fake, subject)
    assert status == 2 and "not an Excel workbook" in capsys.readouterr().err
    source = write_csv(tmp_path / "export.csv", lab_table(reference(steps=(0.3,))))
    assert main(["import", str(source), "--out", str(tmp_path / "t.csv"), "--subject", str(subject)]) == 2
    err = capsys.readouterr().err
    assert "name the table's columns: --columns time=NAME" in err and "--map MAP.json" in err


def test_fit_and_analyze_of_a_lab_table_point_at_dipfit_import(tmp_path, subject, capsys):
    source = write_csv(tmp_path / "export.csv", lab_table(reference(steps=(0.3,))))
    source.with_suffix(".json").write_text(json.dumps({"subject": SUBJECT, "sampling_rate_hz": 100.0, "source": "x"}))
    assert main(["analyze", str(source), "--out", str(tmp_path / "analysis")]) == 2
    err = capsys.readouterr().err
    assert "missing columns" in err and "convert it with dipfit import FILE --columns" in err


def test_a_trial_with_a_trailing_separator_reads_as_without(tmp_path):
    data = reference(steps=(0.3,))
    plain, trailing = tmp_path / "plain.csv", tmp_path / "trailing.csv"
    for path in (plain, trailing):
        path.with_suffix(".json").write_text(json.dumps({"subject": SUBJECT, "sampling_rate_hz": 100.0,
                                                         "source": "x"}))
    write_csv(plain, data)
    write_csv(trailing, data, trailing=True)
    pd.testing.assert_frame_equal(read_trial(trailing).data, read_trial(plain).data)


def test_steps_and_a_cop_with_gaps_come_through(tmp_path, subject, capsys):
    data = reference(steps=(0.3, 0.35))
    table = lab_table(data).assign(**{"Step (Hz)": data.frequency_hz, "CoP (cm)": data.cop_m * 100})
    table.loc[:49, "CoP (cm)"] = np.nan  # off the plate for the first half second
    source = write_csv(tmp_path / "export.csv", table)
    status, out = imported(tmp_path, source, subject, "--ankle-from", "shank", "--flip", "hip", "--columns",
                           COLUMNS + ",frequency=Step (Hz),cop=CoP (cm)", "--units", UNITS + ",cop=cm")
    assert status == 0
    assert "cop_m left out: no CoP in 50 frames (0-49)" in capsys.readouterr().out
    assert "--frames 50:" in json.loads(out.with_suffix(".json").read_text())["source"]
    np.testing.assert_array_equal(read_trial(out).data.frequency_hz, data.frequency_hz)
    status, out = imported(tmp_path, source, subject, "--ankle-from", "shank", "--flip", "hip", "--columns",
                           COLUMNS + ",frequency=Step (Hz),cop=CoP (cm)", "--units", UNITS + ",cop=cm",
                           "--frames", f"50:{len(table)}")
    assert status == 0
    np.testing.assert_allclose(read_trial(out).data.cop_m, data.cop_m[50:], atol=1e-8)
