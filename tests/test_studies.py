"""Each study runs with --quick and writes a CSV and a figure whose numbers make sense."""

import subprocess
import sys

import pandas as pd
import pytest

from dipfit.progress import silent


@pytest.mark.parametrize("name", ["hysteresis", "saturation", "sensitivity", "identifiability", "cohort",
                                  "hallmarks"])
def test_quick_study_writes_csv_and_figure(tmp_path, name):
    jobs = ["--jobs", "2"] if name == "sensitivity" else []  # the sweep on two joblib workers
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "study", name, "--quick", *jobs, "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    csv = {"cohort": "cohort_gains.csv"}.get(name, f"{name}.csv")
    table = pd.read_csv(tmp_path / "out" / csv)
    assert (tmp_path / "out" / f"{name}.png").stat().st_size > 10_000
    if name == "hysteresis":
        # Up above down at every rate and amplitude; a fast down sweep may still be anti-phase at
        # its end, which bounds the width from below.
        assert (table.hysteresis_width_at_least_hz > 0).all()
        returned = table[table.down_sweep_returned]
        assert len(returned) >= 2 and (returned.hysteresis_width_hz > 0).all()
    if name == "saturation":
        on = table[table.saturation].set_index("foot_length_m")
        off = table[~table.saturation].set_index("foot_length_m")
        assert (on.transition_hz < off.transition_hz).all()  # the constraint advances the switch
        assert on.transition_hz.is_monotonic_increasing  # a longer foot delays it
    if name == "sensitivity":
        assert len(table) == 4 and table.transition_stepped_hz.notna().all()
        assert (tmp_path / "out" / "sensitivity_local.csv").exists()
    if name == "cohort":
        assert table.subject.nunique() == 5 and table.success.all()
    if name == "identifiability":
        # The Kp/stiffness correlation per step, and a profile that agrees with the standard
        # error (delta chi2 of the quadratic at +-1.5 se, 2.25, within a factor 1.5).
        assert {"kp_ankle", "kd_ankle"} <= set(table.parameter)
        assert table.correlation_with_partner.between(-1, 1).all()
        profiles = pd.read_csv(tmp_path / "out" / "identifiability_profiles.csv")
        mid = profiles[profiles.z.abs() == 1.5]
        assert ((mid.delta_chi2 / mid.quadratic).between(1 / 1.5, 1.5)).all()
        kd = profiles[profiles.parameter == "kd_ankle"].sort_values("value")
        assert kd.partner_value.is_monotonic_decreasing  # the kd/damping trade-off, seen directly
    if name == "hallmarks":
        # The paper's subject, 4 trials: the in-phase fluctuations grow towards the transition,
        # both modes hold at 0.30 Hz (inside its hysteresis band, 0.26-0.36 Hz on 400 s chirps),
        # every up chirp switches near the deterministic 0.377 Hz.
        steps = pd.read_csv(tmp_path / "out" / "hallmarks_fluctuations.csv").set_index("frequency_hz")
        assert list(steps["mode"]) == ["in-phase", "in-phase", "anti-phase"]
        assert steps.sd_deg[0.25] > steps.sd_deg[0.15] + 2 * max(steps.sd_se_deg[0.25], steps.sd_se_deg[0.15])
        both = pd.read_csv(tmp_path / "out" / "hallmarks_multistability.csv")
        assert (both.persisted == 1.0).all() and set(both.start) == {"in-phase", "anti-phase"}
        chirps = pd.read_csv(tmp_path / "out" / "hallmarks_switching.csv").set_index("direction")
        assert chirps.switched["up"] == chirps.trials["up"] == 4
        assert abs(chirps.switch_hz["up"] - chirps.deterministic_hz["up"]) < 0.02
        relaxation = pd.read_csv(tmp_path / "out" / "hallmarks_relaxation.csv")
        assert (relaxation.relaxation_s > 0).all()
        assert set(table.hallmark) == {"critical fluctuations", "critical slowing down", "switching against sweep rate",
                                       "hysteresis", "multistability"}


def test_cohort_on_joblib_and_dask_agree_and_a_restart_redoes_nothing(tmp_path):
    from dipfit.controller import GAIN_NAMES
    from dipfit.studies import make_synthetic_cohort, study_cohort

    trials = tmp_path / "trials"
    make_synthetic_cohort(trials, 5, frequencies=(0.2, 0.5), periods=4)
    local = study_cohort(tmp_path / "joblib", trials=trials, jobs=2, progress=silent)
    dask = study_cohort(tmp_path / "dask", trials=trials, jobs=2, scheduler="local", progress=silent)
    assert len(local) == 10 and local.success.all()
    pd.testing.assert_frame_equal(local[["subject", "frequency_hz", *GAIN_NAMES]],
                                  dask[["subject", "frequency_hz", *GAIN_NAMES]], rtol=1e-9)

    # Interrupted run: two fits finished (their files and completion records on disk), the
    # process was killed. A restart fits only the three others and leaves the two untouched.
    resumed = tmp_path / "resumed"
    (resumed / "fits").mkdir(parents=True)
    for name in ("subject_00.csv", "subject_00.done.json", "subject_01.csv", "subject_01.done.json"):
        (resumed / "fits" / name).write_bytes((tmp_path / "joblib" / "fits" / name).read_bytes())
    before = {p.name: p.stat().st_mtime_ns for p in (resumed / "fits").iterdir()}
    messages = []
    study_cohort(resumed, trials=trials, progress=lambda d, t, m: messages.append(f"[{d}/{t}] {m}" if t else m))
    per_trial = [m for m in messages if m.startswith("[")]
    assert sum(m.endswith("skipped") for m in per_trial) == 2 and sum(m.endswith("done") for m in per_trial) == 3
    assert all((resumed / "fits" / name).stat().st_mtime_ns == t for name, t in before.items())
    assert not list((resumed / "fits").glob("*.part"))


def test_cohort_records_a_broken_trial_as_failed_and_goes_on(tmp_path):
    from dipfit.studies import make_synthetic_cohort, study_cohort

    trials = tmp_path / "trials"
    make_synthetic_cohort(trials, 2, frequencies=(0.3,), periods=4)
    (trials / "broken.csv").write_text("time_s,target_m\n0,0\n")
    table = study_cohort(tmp_path / "out", trials=trials, progress=silent)
    broken = table[table.subject == "broken"]
    assert len(broken) == 1 and not broken.success.iloc[0] and "missing columns" in broken.message.iloc[0]
    assert table[table.subject != "broken"].success.all()


def test_local_sensitivities_agree_with_finite_differences(dip):
    import numpy as np

    from dipfit.analysis import simulation_steps
    from dipfit.controller import DEFAULT_GAINS, GAIN_NAMES, ClosedLoop, Gains
    from dipfit.protocols import stepped
    from dipfit.simulation import simulate
    from dipfit.studies import local_sensitivities

    loop = ClosedLoop(dip, saturation=False)
    protocol = stepped([0.2, 0.5], periods=6)
    table = local_sensitivities(loop, protocol)

    def metrics(gains):
        return simulation_steps(simulate(loop, protocol, gains=gains, substeps=1)).set_index("frequency_hz")

    base = metrics(DEFAULT_GAINS)
    for name in ("kd_ankle", "damping_hip"):  # these do not move the start posture
        k = GAIN_NAMES.index(name)
        values = DEFAULT_GAINS.to_vector()
        h = values[k] * 1e-4
        values[k] += h
        moved = metrics(Gains.from_vector(values))
        for metric in ("relative_phase_deg", "ankle_ptp_deg", "hip_ptp_deg"):
            numeric = ((moved[metric] - base[metric]) / h).to_numpy()
            exact = table[(table.metric == metric) & (table.parameter == name)].derivative.to_numpy()
            np.testing.assert_allclose(exact, numeric, rtol=0.02, atol=1e-6)


def test_killed_cohort_resumes_without_redoing_finished_fits(tmp_path):
    import signal
    import time

    from dipfit.studies import make_synthetic_cohort

    trials = tmp_path / "trials"
    make_synthetic_cohort(trials, 5, frequencies=(0.2, 0.5), periods=4)
    command = [sys.executable, "-m", "dipfit.cli", "study", "cohort", "--trials", str(trials), "--out", "out"]
    process = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    fits = tmp_path / "out" / "fits"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(fits.glob("*.done.json"))) < 2:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)  # no chance to clean up: as a crash or a pulled plug
    process.wait()
    # A fit is finished when its completion record is written (after its CSV).
    finished = {p.name: p.stat().st_mtime_ns for p in fits.glob("*.csv")
                if p.with_name(p.stem + ".done.json").exists()}
    assert 2 <= len(finished) < 5, finished
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    skipped = [line for line in result.stdout.splitlines() if line.startswith("[") and line.endswith("skipped")]
    assert len(skipped) == len(finished)
    assert all((fits / name).stat().st_mtime_ns == t for name, t in finished.items())
    assert len(list(fits.glob("*.csv"))) == 5
    assert len(pd.read_csv(tmp_path / "out" / "cohort_gains.csv")) == 10


@pytest.mark.slow  # 52 s of fits: the default suite keeps the study's refusals and map_tasks
def test_quick_coupling_study_chooses_each_generating_family_and_sees_the_drift(tmp_path):
    """``dipfit study coupling --quick --jobs 2``: one twin of each family. By BIC (among the
    candidates white at the most steps) each twin's own family is chosen; the paper's linear
    model fitted step by step keeps one stiffness for the linear twin (chi-square test of one
    value, p > 0.001) and not for the cubic one, whose secant stiffness grows with the sway."""
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "study", "coupling", "--quick", "--jobs", "2",
                             "--out", "out"], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    selection = pd.read_csv(out / "coupling_selection.csv")
    assert len(selection) == 3 * 4  # three twins, four candidates
    chosen = selection[selection.chosen_bic]
    assert (chosen.family == chosen.candidate_family).all(), chosen[["twin", "candidate"]]
    own = selection[selection.family == selection.candidate_family]
    assert (own.groupby("twin").white_steps.max() == 2).all()  # each family's own fit is white
    drift = pd.read_csv(out / "coupling_drift.csv").set_index(["family", "parameter"])
    assert drift.loc[("linear", "stiffness_ankle"), "drift_p"] > 1e-3
    # The describing function of k0 q + k2 q^3 at a sway A is k0 (1 + 3/4 stiffening (A / 5 deg)^2):
    # at the quick twin's sways of 2-4 deg, 10 % stiffer at least.
    assert drift.loc[("cubic", "stiffness_ankle"), "relative_max"] > 0.1
    assert (out / "coupling.png").stat().st_size > 10_000
    assert len(list((out / "twins").glob("*.csv"))) == 3


def test_map_tasks_gives_the_same_results_in_order_on_every_backend():
    import operator

    from dipfit.studies import map_tasks

    tasks = [(k, 3) for k in range(6)]
    seen = []
    serial = map_tasks(operator.pow, tasks, on_result=lambda k, value: seen.append(k))
    assert serial == [k**3 for k in range(6)] and seen == list(range(6))
    assert map_tasks(operator.pow, tasks, jobs=2) == serial
    assert map_tasks(operator.pow, tasks, jobs=2, scheduler="local") == serial


@pytest.mark.parametrize(("args", "message"), [
    (["coupling", "--quick", "--scheduler", "127.0.0.1:8786"], "not a Dask scheduler address"),
    (["sensitivity", "--quick", "--scheduler", "local"],
     "--scheduler applies to the cohort, coupling, hallmarks, delay and energetics studies"),
    (["hallmarks", "--quick", "--scheduler", "127.0.0.1:8786"], "not a Dask scheduler address"),
    (["coupling", "--quick", "--trials", "."], "--trials applies to the cohort study only"),
])
def test_study_options_that_do_not_apply_are_refused_in_one_line(tmp_path, args, message):
    result = subprocess.run([sys.executable, "-m", "dipfit.cli", "study", *args, "--out", "out"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "out").exists()
