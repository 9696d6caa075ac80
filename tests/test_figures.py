"""The figures say what they show: the step frequencies as run, units on every axis, flagged and
failed fits named on the fit figure, and decimated lines that keep every extreme."""

import re
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest

matplotlib.use("Agg")

from dipfit.controller import GAIN_NAMES, ClosedLoop, Gains
from dipfit.fitting import FitResult
from dipfit.plots import (
    chirp_figure,
    decimate,
    fit_figure,
    gains_figure,
    hysteresis_figure,
    save,
    steps_figure,
    timeseries_figure,
)
from dipfit.protocols import chirp, stepped
from dipfit.simulation import simulate

#: Frequencies whose interpolation between steps an automatic locator would label (0.15, 0.2,
#: 0.25 ...): none of them is a step.
FREQUENCIES = (0.12, 0.31, 0.47)
UNIT = re.compile(r"\[[^\]]+\]")


@pytest.fixture(scope="module")
def stepped_run(dip):
    return simulate(ClosedLoop(dip), stepped(FREQUENCIES, periods=2))


@pytest.fixture(scope="module")
def chirp_runs(dip):
    loop = ClosedLoop(dip)
    return (simulate(loop, chirp("up", duration=40.0)), simulate(loop, chirp("down", duration=40.0)))


def _top_axis(fig):
    tops = [child for ax in fig.axes for child in ax.child_axes]
    assert len(tops) == 1, "one frequency axis, on the top panel"
    return tops[0]


def _fit_result(*, success=True, flags=None, status="Solve_Succeeded", message="converged"):
    t = np.linspace(0, 10, 200)
    q = np.radians(np.stack([2 * np.sin(t), 3 * np.sin(t + 0.1)], axis=1))
    flags = flags or dict.fromkeys(GAIN_NAMES, "ok")
    gains = Gains(kp=(5000.0, 2600.0), kd=(520.0, 680.0), stiffness=(1000.0, 260.0), damping=(60.0, 24.0))
    return FitResult(frequency=0.3, success=success, status=status, message=message,
                     gains=gains if success else None, se=np.full(8, 1.0), correlation=np.eye(8), flags=flags,
                     rmse_deg=(0.1, 0.1), cost=1.0, iterations=10, seconds=0.1, time=t, measured=q, fitted=q)


def _texts(fig) -> str:
    parts = [t.get_text() for t in fig.texts]
    if fig._suptitle is not None:
        parts.append(fig._suptitle.get_text())
    for ax in fig.axes:
        parts += [ax.get_title(loc) for loc in ("left", "center", "right")]
        parts += [t.get_text() for t in ax.texts]
    return "\n".join(parts)


def test_stepped_time_series_labels_only_the_protocol_frequencies(stepped_run):
    for draw in (timeseries_figure, chirp_figure):
        fig = draw(stepped_run)
        fig.canvas.draw()
        top = _top_axis(fig)
        labels = [t.get_text() for t in top.get_xticklabels()]
        assert [float(label) for label in labels] == list(FREQUENCIES)
        assert UNIT.search(top.get_xlabel()).group() == "[Hz]"
        # each label sits inside its own step
        ticks = top.get_xticks()
        bounds = stepped_run.protocol.boundaries
        assert all(bounds[k] < ticks[k] < bounds[k + 1] for k in range(len(FREQUENCIES)))


def test_chirp_frequency_axis_is_the_linear_sweep(chirp_runs):
    up, _ = chirp_runs
    fig = timeseries_figure(up)
    top = _top_axis(fig)
    forward, _ = top._functions
    assert forward(np.array([0.0, 20.0, 40.0])) == pytest.approx([0.1, 0.55, 1.0])


def _figures(stepped_run, chirp_runs):
    steps = stepped_run.steps()
    flagged = dict.fromkeys(GAIN_NAMES, "ok") | {"kp_ankle": "at_bound"}
    table = pd.DataFrame([_fit_result(flags=flagged).to_row(), _fit_result().to_row() | {"frequency_hz": 0.5}])
    return {
        "steps": steps_figure(steps, transition=0.3),
        "timeseries": timeseries_figure(stepped_run),
        "chirp": chirp_figure(chirp_runs[0]),
        "hysteresis": hysteresis_figure(*chirp_runs),
        "fit": fit_figure(_fit_result(flags=flagged)),
        "fit_failed": fit_figure(_fit_result(success=False, status="Maximum_Iterations_Exceeded",
                                             message="Ipopt stopped after 500 iterations")),
        "gains": gains_figure(table),
    }


def test_every_axis_of_every_figure_has_a_unit(stepped_run, chirp_runs):
    for name, fig in _figures(stepped_run, chirp_runs).items():
        assert fig.axes, name
        for ax in fig.axes:
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert UNIT.search(label), f"{name}: axis label {label!r} has no [unit]"
        for top in (child for ax in fig.axes for child in ax.child_axes):
            assert UNIT.search(top.get_xlabel()), f"{name}: the top axis has no [unit]"


def test_fit_figure_names_the_flagged_parameters():
    flags = dict.fromkeys(GAIN_NAMES, "ok") | {"kp_ankle": "at_bound", "damping_hip": "not_identifiable"}
    text = _texts(fit_figure(_fit_result(flags=flags)))
    assert re.search(r"at a bound: kp_ankle = 5000 N m/rad", text)
    assert "not identifiable: damping_hip" in text
    assert "kd_ankle" not in text  # an "ok" parameter is not flagged
    assert "every parameter determined" in _texts(fit_figure(_fit_result()))


def test_fit_figure_of_a_failed_step_says_it_failed_and_why():
    fig = fit_figure(_fit_result(success=False, flags=dict.fromkeys(GAIN_NAMES, "failed"),
                                 status="Rejected_Poor_Fit", message="the residuals are not white"))
    text = _texts(fig)
    assert "FIT FAILED" in text
    assert "Rejected_Poor_Fit" in text
    assert "the residuals are not white" in text


def test_decimation_keeps_the_extremes_and_the_ends():
    rng = np.random.default_rng(0)
    t = np.arange(43_600) / 100.0
    y = np.sin(2 * np.pi * 0.3 * t) + 0.01 * rng.normal(size=t.size)
    y[12_345] = 5.0  # a single-sample spike a stride would miss
    y[30_001] = -4.0
    td, yd = decimate(t, y, 4000)
    assert td.size <= 4002
    assert np.all(np.diff(td) > 0)
    assert yd.max() == y.max() and yd.min() == y.min()
    assert (td[0], td[-1]) == (t[0], t[-1])
    # every bucket (ceil(N / 2000) = 22 samples) keeps its own minimum and maximum
    kept = set(td.tolist())
    for start in range(0, t.size, 22):
        bucket = slice(start, start + 22)
        assert t[bucket][np.argmax(y[bucket])] in kept and t[bucket][np.argmin(y[bucket])] in kept
    short = np.arange(10.0)
    assert decimate(short, short)[1].tolist() == short.tolist()


def test_decimation_keeps_a_gap():
    y = np.ones(10_000)
    y[4000:6000] = np.nan
    _, yd = decimate(np.arange(y.size), y, 1000)
    assert np.isnan(yd).any() and np.isfinite(yd).any()


def test_time_series_draws_decimated_lines_and_the_csv_keeps_every_sample(dip):
    result = simulate(ClosedLoop(dip), stepped((0.1, 0.2), periods=10))  # 150 s, 15,000 samples
    fig = timeseries_figure(result)
    lengths = [np.size(line.get_xdata()) for ax in fig.axes for line in ax.get_lines()]
    assert max(lengths) <= 4002
    assert len(result.to_dataframe()) == result.time.size == 15_000


def test_save_writes_a_png_and_closes(tmp_path, stepped_run):
    path = save(steps_figure(stepped_run.steps()), tmp_path / "steps.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_importing_the_figures_leaves_matplotlibs_backend_alone(tmp_path):
    """A notebook's or a script's backend stands (it was switched to Agg on import)."""
    import os
    import subprocess
    import sys

    code = ("import matplotlib, dipfit.plots as p, dipfit as dp; "
            "ax = dp.datasets.reference_subject().plot(); print(matplotlib.get_backend())")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                            env={**os.environ, "MPLBACKEND": "svg"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().lower() == "svg"


def test_every_figure_of_a_simulation_names_the_subject_given(dip, tmp_path):
    """The figures a simulation writes carry the subject's id in their titles where one is given
    (a --subject file's id), beside the body in words."""
    from dipfit.simulation import write_simulation_files

    class Recorder:
        def __init__(self):
            self.calls = []

        def draw(self, path, figure, *args, **options):
            self.calls.append((Path(path).name, options))

    result = simulate(ClosedLoop(dip), stepped((0.3,), periods=2))
    figures = Recorder()
    write_simulation_files(result, tmp_path, figures=figures, subject="s01")
    assert {name for name, _ in figures.calls} == {"timeseries.png", "steps.png"}
    for name, options in figures.calls:
        assert "s01 (paper's subject)" in options["title"], name
