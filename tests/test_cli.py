"""The command line: help, version, and one clear line for bad input."""

import json
import subprocess
import sys

import pytest

import dipfit
from dipfit.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "dipfit.cli", *args], capture_output=True, text=True)


def test_help_and_version():
    result = run("--help")
    assert result.returncode == 0
    assert "usage: dipfit" in result.stdout
    result = run("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == f"dipfit {dipfit.__version__}"


def test_body_prints_the_default_subject(capsys):
    assert main(["body"]) == 0
    out = capsys.readouterr().out
    assert "legs.mass" in out
    assert "21.9750" in out  # 2 x (0.100 + 0.0465) x 75 kg, Winter Table 4.1


def test_body_json_round_trips_through_subject(tmp_path, capsys):
    assert main(["body", "--json", "--mass", "68", "--height", "1.70"]) == 0
    path = tmp_path / "subject.json"
    path.write_text(capsys.readouterr().out)
    assert main(["body", "--subject", str(path), "--json"]) == 0
    assert dipfit.Body.from_json(capsys.readouterr().out) == dipfit.Body.from_json(path)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["body", "--height", "180"], ["height = 180.0 m", "metres"]),
        (["body", "--mass", "-5"], ["mass = -5.0 kg"]),
        (["body", "--subject", "no/such/file.json"], ["no/such/file.json", "cannot read"]),
        # options that were dropped without a word
        (["body", "--subject", "s.json", "--mass", "120"], ["--subject s.json and --mass", "one or the other"]),
        (["body", "--subject", "s.json", "--table", "deleva"], ["and --table"]),
        (["simulate", "--periods", "0.5", "--out", "o"], ["--periods 0.5: give at least 2"]),
        (["simulate", "--periods", "nan", "--out", "o"], ["--periods nan: give at least 2"]),
        (["fit", "t.csv", "--jobs", "100000", "--out", "o"], ["--jobs", "'100000'", "four per CPU"]),
        (["fit", "t.csv", "--jobs", "0", "--out", "o"], ["--jobs", "'0'", "from 1 to"]),
        # 10^9 starts filled 8 GB of memory before the first solve
        (["fit", "t.csv", "--starts", "1000000000", "--out", "o"], ["--starts", "'1000000000'", "from 0 to 64"]),
        (["fit", "t.csv", "--starts", "-1", "--out", "o"], ["--starts", "'-1'", "from 0 to 64"]),
    ],
)
def test_bad_input_is_one_line_without_traceback(args, words):
    result = run(*args)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0]


def test_fit_options_refuse_the_starts_the_command_refuses():
    from dipfit.fitting import FitError, FitOptions

    assert FitOptions(starts=0).starts == 0 and FitOptions(starts=64).starts == 64
    for starts in (65, 1_000_000_000, -1, 2.5):
        with pytest.raises(FitError, match=f"FitOptions.starts = {starts}: .*from 0 to 64"):
            FitOptions(starts=starts)


def test_simulate_writes_the_contracted_files(tmp_path):
    import json

    import pandas as pd

    out = tmp_path / "sim"
    assert main(["simulate", "--frequencies", "0.2,0.6", "--periods", "4", "--out", str(out)]) == 0
    trajectory = pd.read_csv(out / "trajectory.csv")
    assert list(trajectory.columns) == ["time_s", "frequency_hz", "target_m", "head_m", "ankle_rad",
                                        "hip_rad", "ankle_torque_nm", "hip_torque_nm", "cop_m"]
    steps = pd.read_csv(out / "steps.csv")
    assert list(steps.columns) == ["frequency_hz", "relative_phase_deg", "relative_phase_sd_deg",
                                   "ankle_ptp_deg", "hip_ptp_deg", "ankle_torque_amp_nm",
                                   "hip_torque_amp_nm", "cop_min_m", "cop_max_m"]
    assert steps.frequency_hz.tolist() == [0.2, 0.6]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("transition_frequency_hz", "fell", "cop_inside_bos", "saturation", "protocol"):
        assert key in summary
    assert summary["saturation"] is True and summary["protocol"] == "stepped"
    assert (out / "steps.png").stat().st_size > 10_000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_simulate_chirp_writes_hysteresis(tmp_path):
    import json

    out = tmp_path / "chirp"
    assert main(["simulate", "--protocol", "chirp-down", "--chirp-duration", "120", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"] == "chirp-down"
    assert {"transition_up_hz", "transition_down_hz", "hysteresis_width_hz"} <= set(summary)
    assert (out / "hysteresis.png").exists() and (out / "chirp.png").exists()


def _files(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name != ".dipfit-manifest.json"}


@pytest.mark.parametrize(("args", "protocol", "options"), [
    (["--frequencies", "0.2,0.6", "--periods", "4"], "stepped", {"frequencies": [0.2, 0.6], "periods": 4}),
    (["--protocol", "chirp-up", "--chirp-duration", "40", "--no-saturation"], "chirp-up", {"duration": 40}),
])
def test_a_simulation_result_saves_the_files_dipfit_simulate_writes(tmp_path, args, protocol, options):
    from dipfit.cli import PRODUCES
    from dipfit.protocols import protocol_by_name

    assert main(["simulate", *args, "--out", str(tmp_path / "cli")]) == 0
    loop = dipfit.ClosedLoop(dipfit.DIP(dipfit.Body.paper_subject()), saturation="--no-saturation" not in args)
    run = dipfit.simulate(loop, protocol_by_name(protocol, **options))
    reverse = None
    if run.protocol.is_chirp:  # the command's extra run, given to save for its files
        reverse = dipfit.simulate(run.loop, protocol_by_name("chirp-down", **options))
    assert run.save(tmp_path / "saved", reverse=reverse) == tmp_path / "saved"
    cli, saved = _files(tmp_path / "cli"), _files(tmp_path / "saved")
    assert set(saved) == set(cli) and set(PRODUCES["simulate-" + protocol.split("-")[0]]) <= set(saved)
    for name in cli:
        assert saved[name] == cli[name], name
    if reverse is not None:  # without the opposite run: what the result alone gives
        import json

        run.save(tmp_path / "alone")
        alone = json.loads((tmp_path / "alone" / "summary.json").read_text())
        full = json.loads(cli["summary.json"])
        assert set(full) - set(alone) == {"transition_up_hz", "transition_down_hz", "hysteresis_width_hz",
                                          "reverse_fell"}
        assert all(alone[key] == full[key] for key in alone)
        assert "hysteresis.png" not in _files(tmp_path / "alone")


def test_a_simulation_result_without_its_loop_or_with_a_wrong_reverse_is_refused(tmp_path):
    from dataclasses import replace

    loop = dipfit.ClosedLoop(dipfit.DIP(dipfit.Body.paper_subject()))
    run = dipfit.simulate(loop, dipfit.stepped([0.2], periods=2))
    with pytest.raises(dipfit.UsageError, match="no loop"):
        replace(run, loop=None).save(tmp_path / "a")
    with pytest.raises(dipfit.UsageError, match="chirps only"):
        run.save(tmp_path / "b", reverse=run)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.parametrize(
    ("setup", "args", "words"),
    [
        (None, ["--gains", "missing.json"], ["missing.json", "no such file"]),
        ("gains.json:{\"kp\": [1, 2]}", ["--gains", "gains.json"], ["gains.json", "missing gains"]),
        ("gains.json:{\"kp\": [-1, 2], \"kd\": [1, 1], \"stiffness\": [1, 1], \"damping\": [1, 1]}",
         ["--gains", "gains.json"], ["gains.json", "not negative"]),
        ("subject.json:{\"subject\": {\"mass_kg\": 75, \"height_m\": 180}}", ["--subject", "subject.json"],
         ["subject.json", "height = 180", "metres"]),
        ("subject.json:not json", ["--subject", "subject.json"], ["subject.json", "not valid JSON"]),
        (None, ["--frequencies", "0.2,-0.5"], ["positive"]),
        (None, ["--protocol", "chirp-up", "--periods", "3"], ["--periods", "stepped"]),
        (None, ["--offset", "5"], ["offset = 5.0 m"]),
    ],
)
def test_simulate_bad_input_is_one_line_and_writes_nothing(tmp_path, setup, args, words):
    if setup:
        name, text = setup.split(":", 1)
        (tmp_path / name).write_text(text)
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "simulate", *args, "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_the_names_the_command_line_knows_early_agree_with_their_owners():
    # dipfit._names keeps the command line's choices without importing the heavy modules.
    from dipfit import _names
    from dipfit.controller import GAIN_NAMES, STRATEGIES
    from dipfit.controller.passive import PASSIVES
    from dipfit.fitting import PASSIVE
    from dipfit.studies import STUDIES

    assert _names.GAIN_NAMES == GAIN_NAMES and _names.PASSIVE == PASSIVE
    assert set(_names.STUDY_NAMES) == set(STUDIES)
    assert set(_names.STRATEGY_NAMES) <= set(STRATEGIES)
    assert set(_names.PASSIVE_MODELS) == set(PASSIVES)


@pytest.mark.parametrize("name", ["two\nlines.csv", "esc\x1b[31mred.csv", "tab\there.csv"])
def test_an_error_naming_a_hostile_file_name_stays_one_printable_line(tmp_path, name):
    (tmp_path / name).write_text("time_s,target_m\n0,0\n")
    done = subprocess.run([sys.executable, "-m", "dipfit.cli", "analyze", name, "--out", "out"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].isprintable(), done.stderr  # no raw newline, escape or tab
    assert repr(name)[1:-1] in lines[0]  # the name shown escaped, as Python writes it


def test_an_error_quoting_a_huge_value_is_cut_to_a_line_that_keeps_its_start_and_its_fix(tmp_path):
    (tmp_path / "t.csv").write_text("time_s,target_m,ankle_rad,hip_rad," + "x" * 9_000 + "\n0,0,0,0,0\n")
    (tmp_path / "t.json").write_text('{"subject": {"id": "s", "mass_kg": 70, "height_m": 1.75, "foot_length_m": 0.26},'
                                     ' "sampling_rate_hz": 100, "source": "test"}')
    done = subprocess.run([sys.executable, "-m", "dipfit.cli", "analyze", "t.csv", "--out", "out"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode == 2
    (line,) = done.stderr.splitlines()
    from dipfit.cli import MAX_LINE

    assert len(line) <= MAX_LINE + 60 and line.startswith("dipfit analyze: error: t.csv: ")
    assert "characters ...]" in line


def test_the_cut_of_a_long_line_counts_what_it_leaves_out():
    from dipfit.cli import MAX_LINE, _one_line

    text = "".join(chr(65 + k % 26) for k in range(2400))
    line = _one_line(text)
    head, rest = line.split(" [... ", 1)
    count, tail = rest.split(" characters ...] ", 1)
    assert text.startswith(head) and text.endswith(tail)
    assert len(head) + int(count) + len(tail) == len(text) and len(line) <= MAX_LINE + 40


def test_an_os_error_outside_out_does_not_blame_out(tmp_path):
    import errno

    from dipfit.cli import _os_error_line

    home = tmp_path / "home" / ".config" / "x"
    line = _os_error_line(OSError(errno.EROFS, "Read-only file system", str(home)), str(tmp_path / "out"))
    assert "--out" in line and "choose another --out" not in line and str(home.parent) in line
    inside = _os_error_line(OSError(errno.EACCES, "Permission denied", str(tmp_path / "out" / "a.csv")),
                            str(tmp_path / "out"))
    assert inside.endswith("choose another --out")


SUBJECT = {"id": "S07", "mass_kg": 68.0, "height_m": 1.72, "foot_length_m": 0.26}


def subject_forms(tmp_path, capsys):
    """The three forms of a subject file (docs/data.md, "Subject files"), each of the same person."""
    assert main(["body", "--json", "--mass", "68", "--height", "1.72", "--foot-length", "0.26"]) == 0
    forms = {"flat": SUBJECT, "sidecar": {"subject": SUBJECT, "sampling_rate_hz": 100.0, "source": "lab"},
             "body-json": json.loads(capsys.readouterr().out)}
    paths = {}
    for name, data in forms.items():
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(data))
    return paths


def test_every_subject_option_reads_the_three_forms(tmp_path, capsys):
    from dipfit.io.files import read_subject

    paths = subject_forms(tmp_path, capsys)
    bodies = {name: read_subject(path).body for name, path in paths.items()}
    assert bodies["flat"] == bodies["sidecar"] == bodies["body-json"]
    assert read_subject(paths["flat"]).entry == read_subject(paths["sidecar"]).entry == SUBJECT
    entry = read_subject(paths["body-json"]).entry  # the body's own measures, named after the file
    assert entry["id"] == "body-json" and entry["mass_kg"] == pytest.approx(68.0)
    assert entry["height_m"] == pytest.approx(1.72) and entry["foot_length_m"] == pytest.approx(0.26)
    for path in paths.values():
        assert main(["body", "--subject", str(path), "--json"]) == 0
        assert dipfit.Body.from_json(capsys.readouterr().out) == bodies["flat"]
    # the table, flat, reaches the body; the explicit body overrides it
    deleva = tmp_path / "deleva.json"
    deleva.write_text(json.dumps({**SUBJECT, "table": "deleva"}))
    assert read_subject(deleva).body == dipfit.Body.from_anthropometrics(68.0, 1.72, foot_length=0.26, table="deleva")
    both = tmp_path / "both.json"
    both.write_text(json.dumps({**SUBJECT, "body": bodies["flat"].to_dict()}))
    assert read_subject(both).explicit and read_subject(both).body == bodies["flat"]


def test_simulate_takes_the_flat_subject_import_writes(tmp_path, capsys):
    # Refused before with "unknown key 'id' (did you mean 'id'?)".
    path = subject_forms(tmp_path, capsys)["flat"]
    assert main(["simulate", "--subject", str(path), "--frequencies", "0.5", "--periods", "2",
                 "--out", str(tmp_path / "sim")]) == 0
    assert "stayed upright" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("data", "words"),
    [
        ({"ide": "S07", "mass_kg": 68.0, "height_m": 1.72}, ["unknown key 'ide'", "did you mean 'id'?"]),
        ({**SUBJECT, "foot_len_m": 0.26}, ["unknown key 'foot_len_m'", "did you mean 'foot_length_m'?"]),
        ({"subject": SUBJECT, "mass_kg": 68.0}, ["'mass_kg' is given beside 'subject'", "not both"]),
        ({"id": "S07"}, ["missing ['mass_kg', 'height_m']"]),
        ({**SUBJECT, "table": "dempster"}, ["table = 'dempster'", "deleva"]),
        ({**SUBJECT, "mass_kg": "68"}, ["subject.mass_kg = '68'", "must be a number"]),
        ({}, ["an empty object", "Subject files"]),
    ],
)
def test_a_bad_subject_file_is_one_line_never_suggesting_its_own_key(tmp_path, capsys, data, words):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    for command in (["body", "--subject", str(path)],
                    ["simulate", "--subject", str(path), "--out", str(tmp_path / "sim")]):
        assert main(command) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and str(path) in err, err
        for word in words:
            assert word in err, err
        key = err.split("unknown key ", 1)[-1].split(" ", 1)[0] if "unknown key" in err else None
        assert key is None or f"did you mean {key}" not in err
    assert not (tmp_path / "sim").exists()
