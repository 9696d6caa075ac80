"""The report of a fit and of a cohort: one self-contained, accessible HTML file, checked by its
structure (stdlib html.parser) and in a real headless Chromium (tests/browser.py), with
screenshots kept for a person to look at."""

from __future__ import annotations

import base64
import itertools
import json
import os
import re
import shutil
import struct
import zlib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import dipfit
from dipfit.cli import main
from dipfit.controller import GAIN_NAMES, ClosedLoop, Gains
from dipfit.fitting import fit
from dipfit.report import detect, write_cohort, write_report
from dipfit.report.words import FLAG_SENTENCES, GAINS_COLUMNS, REFERENCES
from dipfit.studies.cohort import make_synthetic_cohort

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAPER_TITLE = "A robotic closed-loop scheme to model human postural coordination"
#: Gains given as the truth of a saved fit (any: the report draws and tables what it is given).
TRUTH = Gains(kp=(3000.0, 2200.0), kd=(600.0, 800.0), stiffness=(1000.0, 290.0), damping=(60.0, 28.0))


class Page(HTMLParser):
    """What the structure tests read of a page: its tags in order, images, links, headings, text."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict]] = []
        self.headings: list[tuple[int, str]] = []
        self.text_parts: list[str] = []
        self._heading: list[str] | None = None
        self.feed(text)
        self.text = " ".join(" ".join(self.text_parts).split())

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if re.fullmatch(r"h[1-6]", tag):
            self._heading = []

    def handle_endtag(self, tag):
        if re.fullmatch(r"h[1-6]", tag) and self._heading is not None:
            self.headings.append((int(tag[1]), " ".join("".join(self._heading).split())))
            self._heading = None

    def handle_data(self, data):
        self.text_parts.append(data)
        if self._heading is not None:
            self._heading.append(data)

    def all(self, tag: str) -> list[dict]:
        return [attrs for name, attrs in self.tags if name == tag]


def _png_is_drawn(data: bytes) -> bool:
    """A PNG whose pixels are not all one colour (decoded here: 8-bit RGB or RGBA, as matplotlib writes)."""
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    idat, k = b"", 8
    while k < len(data):
        length, kind = struct.unpack(">I4s", data[k:k + 8])
        if kind == b"IDAT":
            idat += data[k + 8:k + 8 + length]
        k += 12 + length
    channels = {2: 3, 6: 4}[colour]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + width * channels)
    pixels = raw[:, 1:]  # the filter bytes aside: a one-colour image still filters to constant rows
    return depth == 8 and len(np.unique(pixels[:, : channels * 8])) + len(np.unique(pixels)) > 2


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A two-step synthetic subject (saturation off, 4 periods a step) fitted, saved and reported:
    (trial path, table, fit folder, report path)."""
    root = tmp_path_factory.mktemp("report")
    (trial,) = make_synthetic_cohort(root / "trials", 1, frequencies=(0.2, 0.5), periods=4)
    table = fit(trial, saturation=False, progress=False)
    folder = table.save(root / "fit")
    report = write_report(folder, root / "report.html")
    return trial, table, folder, report


def _check_page(page: Page, text: str) -> None:
    """What every page the report writes must hold: a language, one h1, no skipped heading
    level, every image inline with alt text, every header cell scoped, nothing fetched."""
    (html,) = page.all("html")
    assert html.get("lang") == "en"
    assert any(a.get("name") == "viewport" for a in page.all("meta"))
    levels = [level for level, _ in page.headings]
    assert levels.count(1) == 1 and levels[0] == 1
    assert all(b - a <= 1 for a, b in itertools.pairwise(levels)), page.headings
    for image in page.all("img"):  # (how many each page has is the caller's to check)
        assert len(image.get("alt", "").strip()) > 20, image.get("alt")
        assert image["src"].startswith("data:image/png;base64,")
        assert _png_is_drawn(base64.b64decode(image["src"].split(",", 1)[1]))
    for name, attrs in page.tags:
        if name == "th":
            assert attrs.get("scope") in ("col", "row"), attrs
        for key in ("src", "href"):
            value = attrs.get(key, "")
            assert not re.match(r"\s*(https?:)?//", value), f"<{name} {key}={value!r}> would be fetched"
    assert not page.all("script") and not page.all("link") and not page.all("iframe")
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", text) and "@import" not in text


def test_a_fit_report_is_one_self_contained_accessible_page(fitted):
    _, table, _, report = fitted
    text = report.read_text(encoding="utf-8")
    page = Page(text)
    _check_page(page, text)
    titles = [title for level, title in page.headings if level == 2]
    for section in ("Subject and body", "The trial's quality", "The analysis", "The gains",
                    "Each step: measured and fitted", "The model", "Methods, to cite", "The columns of gains.csv"):
        assert section in titles
    # figures: the analysis, the gains, and one per step (measured, fitted and the residual)
    assert len(page.all("img")) == 2 + len(table)
    assert page.text.count("whiteness passed") + page.text.count("whiteness failed") >= len(table)
    # the gain table: a row per step, every gain with its flag in words
    rows = [attrs for name, attrs in page.tags if name == "tr" and attrs.get("class") == "step"]
    assert len(rows) == len(table) == 2
    for result in table.results:
        assert f"{result.frequency:.2f} Hz" in page.text
    flags = {f for r in table.results for f in r.flags.values()}
    for flag in flags:
        assert FLAG_SENTENCES[flag] in page.text
    assert "synthetic-00" in page.headings[0][1]
    assert "2,800 samples at 100 Hz, 28.0 s" in page.text  # the trial's rate and duration
    assert "SYNTHETIC cohort member 0" in page.text  # its provenance
    # the methods paragraph: the paper, the table, dipfit's version; without the saturation as fitted
    (methods,) = [attrs for name, attrs in page.tags if attrs.get("id") == "methods-text"]
    assert methods is not None
    assert PAPER_TITLE in page.text and REFERENCES["winter"] in page.text
    assert f"dipfit {dipfit.__version__}" in page.text
    assert "without the ankle-torque saturation" in page.text


def test_the_data_dictionary_covers_gains_csv_and_agrees_with_the_docs(fitted):
    _, _, folder, report = fitted
    named = set()
    for column, _, _ in GAINS_COLUMNS:
        named |= {c.strip() for c in column.split(",")}
    for column in pd.read_csv(folder / "gains.csv").columns:
        generic = re.sub(r"^({})_(se|flag)$".format("|".join(GAIN_NAMES)), r"<name>_\2", column)
        assert column in named or generic in named, f"gains.csv's {column} is not in the report's data dictionary"
    # docs/fit.md's table, row by row
    docs = (DOCS / "fit.md").read_text(encoding="utf-8")
    table = docs[docs.index("| column | unit | meaning |"):].split("\n\n")[0].splitlines()[2:]
    rows = [[cell.strip().replace("`", "") for cell in line.strip("|").split("|")] for line in table]
    assert [tuple(r) for r in rows] == list(GAINS_COLUMNS)
    assert "Data dictionary of gains.csv" in report.read_text(encoding="utf-8")


def test_a_gain_table_reports_itself_as_its_saved_folder_does(fitted, tmp_path):
    _, table, _, report = fitted
    path = table.report(tmp_path / "table.html")
    mine, theirs = Page(path.read_text(encoding="utf-8")), Page(report.read_text(encoding="utf-8"))
    assert [h for h in mine.headings] == [h for h in theirs.headings]
    assert len(mine.all("img")) == len(theirs.all("img"))
    assert sorted(os.listdir(tmp_path)) == ["table.html"]  # the fit's files went to a temporary folder
    assert "dipfit-report-" not in path.read_text(encoding="utf-8")  # ... which the page does not name
    assert "Fit folder:" in report.read_text(encoding="utf-8")  # a kept folder is named


def test_the_command_reports_a_fit_and_compares_fits_of_the_same_trial(fitted, cohorts, tmp_path, capsys):
    _, _, folder, _ = fitted
    other = shutil.copytree(cohorts[0] / "subject_b", tmp_path / "again")  # another fit of the same trial
    out = tmp_path / "page.html"
    assert main(["report", str(folder), "--out", str(out), "--compare", str(other)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    page = Page(out.read_text(encoding="utf-8"))
    assert "Model choice" in [title for _, title in page.headings]
    assert "(lowest AIC)" in page.text
    # a fit of another trial is not set beside it
    summary = json.loads((other / "summary.json").read_text())
    summary["trial"]["path"] = str(tmp_path / "another.csv")
    (other / "summary.json").write_text(json.dumps(summary))
    assert main(["report", str(folder), "--out", str(tmp_path / "no.html"), "--compare", str(other)]) == 2
    assert "compare fits of the same trial" in capsys.readouterr().err
    assert not (tmp_path / "no.html").exists()


@pytest.mark.parametrize("damage, words", [
    (lambda fit: (fit / "gains.csv").unlink(), "not a fit folder (gains.csv missing)"),
    (lambda fit: (fit / "gains.png").unlink(), "gains.png"),
    (lambda fit: (fit / "fit_0.50hz.png").write_bytes(b"not a png"), "fit_0.50hz.png: not a PNG image"),
    (lambda fit: (fit / "summary.json").write_text("{"), "summary.json: not JSON"),
])
def test_a_damaged_fit_folder_is_one_line_and_writes_nothing(fitted, tmp_path, capsys, damage, words):
    _, _, folder, _ = fitted
    copy = shutil.copytree(folder, tmp_path / "fit")
    damage(copy)
    out = tmp_path / "page.html"
    assert main(["report", str(copy), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dipfit report: error: ") and words in err
    assert not out.exists() and not list(tmp_path.glob(".page.html*"))


def test_what_is_not_a_fit_nor_a_cohort_is_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    for path, words in ((tmp_path / "empty", "neither a fit folder"), (tmp_path / "missing", "no such file"),
                        (tmp_path / "notes.txt", "not a trial")):
        assert main(["report", str(path), "--out", str(tmp_path / "x.html")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err
    assert not (tmp_path / "x.html").exists()


def test_an_out_in_a_missing_folder_is_refused(fitted, tmp_path, capsys):
    _, _, folder, _ = fitted
    assert main(["report", str(folder), "--out", str(tmp_path / "nowhere" / "x.html")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.fixture(scope="module")
def cohorts(fitted, tmp_path_factory) -> tuple[Path, Path]:
    """A folder of two fit folders, and a folder shaped as dipfit study cohort writes it."""
    trial, table, folder, _ = fitted
    root = tmp_path_factory.mktemp("cohorts")
    fits = root / "fits-folder"
    shutil.copytree(folder, fits / "subject_a")
    table.save(fits / "subject_b", subject="synthetic-b", truth=TRUTH)
    cohort = root / "cohort"
    (cohort / "trials").mkdir(parents=True)
    shutil.copy(trial, cohort / "trials" / trial.name)
    shutil.copy(trial.with_suffix(".json"), cohort / "trials" / trial.with_suffix(".json").name)
    unreadable = pd.DataFrame([{"frequency_hz": np.nan, "status": "Unreadable", "success": False,
                                "message": "subject_10.csv: no such file; check the path"}])
    rows = pd.concat([table.to_dataframe().assign(subject=trial.stem),
                      table.to_dataframe().assign(subject="subject_09"), unreadable.assign(subject="subject_10")])
    rows.insert(0, "subject", rows.pop("subject"))
    rows.to_csv(cohort / "cohort_gains.csv", index=False)
    return fits, cohort


def test_a_cohort_gets_an_index_linking_each_subject_and_everyones_gains(cohorts, capsys):
    fits, cohort = cohorts
    assert detect(fits) == "fits" and detect(cohort) == "cohort"
    for path, subjects in ((fits, ("synthetic-00", "synthetic-b")),
                           (cohort, ("synthetic-00", "subject_09", "subject_10"))):
        assert main(["report", str(path)]) == 0
        index = path / "report" / "index.html"
        assert f"wrote {index}" in capsys.readouterr().out
        text = index.read_text(encoding="utf-8")
        page = Page(text)
        links = [a["href"] for a in page.all("a")]
        for subject in subjects:
            assert subject in page.text
        for link in set(links):
            member = (index.parent / link).read_text(encoding="utf-8")
            _check_page(Page(member), member)
            assert 'href="index.html"' in member
            # a fitted member's gains are drawn; one whose trial could not be read has no figure
            assert bool(Page(member).all("img")) == ("subject_10" not in link)
        # everyone's gains: a row per subject and step; a trial that could not be read says why
        assert page.text.count("0.20 Hz") == page.text.count("0.50 Hz") == 2
        assert ("Unreadable: subject_10.csv: no such file" in page.text) == (path == cohort)
        _check_page(page, text)


def test_a_truth_given_to_save_is_drawn_and_tabled(cohorts, tmp_path):
    fits, _ = cohorts
    summary = json.loads((fits / "subject_b" / "summary.json").read_text())
    assert summary["subject"] == "synthetic-b" and summary["truth"] == TRUTH.to_dict()
    page = Page(write_report(fits / "subject_b", tmp_path / "b.html").read_text(encoding="utf-8"))
    assert [attrs for name, attrs in page.tags if name == "tr" and attrs.get("class") == "truth"]
    assert "the generating gains 3000 2200 600 800 1000 290 60 28" in page.text
    assert "dashed lines the truth" in page.all("img")[1]["alt"]


def test_a_trial_that_sweeps_back_down_shows_its_hysteresis(fitted, tmp_path, dip):
    """The analysis of an up-and-down trial names the transition each way (the paper's Fig. 13
    in one trial), as the trial's analysis computes it."""
    from dipfit.analysis import analyze
    from dipfit.io import read_trial, write_trial
    from dipfit.protocols import stepped
    from dipfit.report.build import read_fit_folder, render_fit
    from dipfit.simulation import simulate

    _, _, folder, _ = fitted
    run = simulate(ClosedLoop(dip), stepped((0.1, 0.2, 0.3, 0.4, 0.5, 0.6), periods=3, direction="up-down"))
    subject = {"id": "sweeper", "mass_kg": 75.0, "height_m": 1.8, "foot_length_m": 0.2}
    path = write_trial(tmp_path / "sweep.csv", run.to_dataframe(), subject=subject, sampling_rate=100.0,
                       source="SYNTHETIC up-down sweep (tests)")
    transitions = analyze(read_trial(path)).transitions
    assert transitions["up"] is not None and transitions["down"] is not None
    page = Page(render_fit(read_fit_folder(folder, trial=path)))
    assert "Hysteresis" in [title for _, title in page.headings]
    assert f"on the way up: {transitions['up']:.3f} Hz" in page.text
    assert f"on the way down: {transitions['down']:.3f} Hz" in page.text
    assert "0.30 Hz (down, visit 2)" in page.text  # the per-step table names each visit's direction


def test_fit_options_apply_to_a_trial_only_and_a_bad_out_is_refused_before_the_fit(fitted, tmp_path, capsys):
    trial, _, folder, _ = fitted
    assert main(["report", str(folder), "--no-saturation"]) == 2
    assert "fit options apply when the report is given a trial" in capsys.readouterr().err
    assert main(["report", str(trial), "--out", str(tmp_path / "nowhere" / "x.html")]) == 2
    assert "does not exist" in capsys.readouterr().err  # at once: no fit was run


@pytest.mark.slow
def test_a_trial_is_fitted_and_reported_in_one_command(fitted, tmp_path, capsys):
    trial, table, _, _ = fitted
    out = tmp_path / "t.html"
    assert main(["report", str(trial), "--out", str(out), "--no-saturation"]) == 0
    assert f"wrote {out}: {len(table)} of {len(table)} steps fitted" in capsys.readouterr().out
    text = out.read_text(encoding="utf-8")
    _check_page(Page(text), text)
    assert sorted(os.listdir(tmp_path)) == ["t.html"]


@pytest.mark.slow
def test_the_demo_fit_reports_with_its_truth_and_take_over(tmp_path):
    """The demo's fit (the shipped synthetic subject, 12 steps with the take-over) reported: its
    truth tabled, its take-over event timed with a standard error, every step's figure drawn."""
    from dipfit import datasets
    from dipfit.io import read_trial
    from dipfit.jobs import run_fit

    trial = read_trial(datasets.path("reference_subject.csv"))
    (tmp_path / "fit").mkdir()
    table = run_fit(trial, tmp_path / "fit", truth=datasets.reference_truth())
    text = write_report(tmp_path / "fit", tmp_path / "demo.html").read_text(encoding="utf-8")
    page = Page(text)
    _check_page(page, text)
    assert len(page.all("img")) == 2 + len(table) == 14
    assert "Take-over events" in [title for _, title in page.headings]
    assert "the generating gains 3500 2600 520 680 1000 260 60 24" in page.text


def test_the_analysis_figure_names_the_subject(fitted):
    from dipfit.analysis import analyze
    from dipfit.io import read_trial

    trial, *_ = fitted
    assert "synthetic-00" in analyze(read_trial(trial)).title


# -- in a real browser ---------------------------------------------------------------------------
def _artifacts(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("DIPFIT_ARTIFACTS") or tmp_path) / "report-screenshots"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


#: In the page: each image decoded and drawn to a canvas, and the spread of its pixels' values.
DRAWN = """Promise.all([...document.images].map(async (img) => {
  await img.decode();
  const c = document.createElement('canvas');
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const g = c.getContext('2d'); g.drawImage(img, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data;
  let sum = 0, sq = 0; const n = d.length / 4;
  for (let k = 0; k < d.length; k += 4) { const v = (d[k] + d[k + 1] + d[k + 2]) / 3; sum += v; sq += v * v; }
  return {complete: img.complete, width: img.naturalWidth, variance: sq / n - (sum / n) ** 2};
}))"""


def test_the_report_loads_in_chromium_without_an_error_and_draws_every_figure(fitted, cohorts, tmp_path):
    from browser import Browser

    _, _, _, report = fitted
    fits, _ = cohorts
    index = write_cohort(fits)
    shots = _artifacts(tmp_path)
    with Browser() as browser:
        member = index.parent / Page(index.read_text(encoding="utf-8")).all("a")[0]["href"]
        for name, page in (("fit", report), ("cohort", index), ("cohort-member", member)):
            browser.open(page.resolve().as_uri())
            images = browser.evaluate(DRAWN)
            assert bool(images) == (name != "cohort")  # a folder of fits has no cohort figure: a table
            assert all(i["complete"] and i["width"] > 0 for i in images)
            assert all(i["variance"] > 10 for i in images), images  # no blank figure
            assert browser.problems() == []
            fetched = [u for u in browser.requests() if not u.startswith(("file://", "data:"))]
            assert fetched == []
            assert browser.evaluate("document.documentElement.lang") == "en"
            # a phone's width: nothing wider than the screen but the tables' own scroll regions
            browser.screenshot(shots / f"{name}-laptop.png", width=1280)
            browser.screenshot(shots / f"{name}-phone.png", width=390, height=844, mobile=True)
            overflow = browser.evaluate("document.documentElement.scrollWidth")
            assert overflow <= 390, f"the {name} page is {overflow} px wide on a 390 px phone"
            widest = browser.evaluate("Math.max(0, ...[...document.images].map(i => i.getBoundingClientRect().width))")
            assert widest <= 390
    for shot in shots.glob("*.png"):
        assert _png_is_drawn(shot.read_bytes())
    print(f"report screenshots: {shots}")
