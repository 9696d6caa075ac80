"""The README's headline figures for the paper's subject, recomputed and checked against its text.

README.md, "What the model reproduces, for people in general": a table whose rows are the paper's
claims and whose last column is what dipfit gives for the paper's subject (75 kg, 1.80 m, 0.20 m
foot; ``dipfit study bodies``' first row). Each row is found by the words its first cell starts
with and its last cell's numbers are read, so that the README may be reworded and reordered
around them; a printed number must equal the model's to the digits printed (half a unit of its
last digit), a word (``yes``, ``at every step``) must be what the model's claim says.
"""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")
WORD = re.compile(r"[\w'-]+")


def table_rows(text: str) -> list[list[str]]:
    """The cells of every Markdown table row of ``text`` (separator rows left out)."""
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if not (line.startswith("|") and line.endswith("|")):
            continue
        cells = [cell.strip() for cell in line[1:-1].split("|")]
        if all(set(cell) <= set("-: ") for cell in cells):
            continue
        rows.append(cells)
    return rows


def last_cell(claim: str) -> str:
    """The last cell of the README's one table row whose first cell starts with ``claim``."""
    words = WORD.findall(claim.lower())
    found = [row for row in table_rows(README.read_text(encoding="utf-8"))
             if WORD.findall(row[0].lower())[:len(words)] == words]  # markup and punctuation aside
    assert len(found) == 1, f"README.md: {len(found)} table rows start with {claim!r}; expected one"
    return found[0][-1].replace("\u2212", "-")  # a typographic minus reads as a minus


def printed_numbers(claim: str) -> list[str]:
    return NUMBER.findall(last_cell(claim))


def assert_printed(printed: str, value: float, what: str) -> None:
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    half_unit = 0.5 * 10.0**-decimals
    assert value is not None, f"{what}: the model gives none; the README prints {printed}"
    assert abs(value - float(printed)) <= half_unit + 1e-12, (
        f"{what}: the README prints {printed}, the model gives {value:.6g}")


#: claim (the words the row's first cell starts with) -> the row's keys, one per printed number.
NUMBERS = {
    "in-phase at low frequency": ["max_phase_to_0.25_deg"],
    "anti-phase at high frequency": ["min_phase_from_0.60_deg"],
    "transition with the saturation": ["transition_hz"],
    "later without it": ["transition_no_saturation_hz"],
    "CoP inside the base of support": ["cop_min_m", "cop_max_m"],
    "hysteresis": ["transition_up_hz", "transition_down_hz"],
    "the paper's strict readings fall": ["paper-clamp_falls_at_hz"],
}

#: claim -> (the row's claim key, the words the README prints when it holds).
WORDS = {
    "ankle torque larger in-phase": ("torque_pattern", "at every step"),
    "hip amplitude larger anti-phase": ("amplitude_pattern", "yes"),
    "never falls": ("upright", "yes"),
}

@pytest.mark.parametrize("claim", list(NUMBERS))
def test_the_readme_prints_the_paper_subjects_numbers(paper_subject_claims, claim):
    row = paper_subject_claims[0]
    printed = printed_numbers(claim)
    keys = NUMBERS[claim]
    assert len(printed) == len(keys), f"README row {claim!r}: numbers {printed}, expected {len(keys)}"
    for text, key in zip(printed, keys, strict=True):
        assert_printed(text, row[key], f"{claim} ({key})")


def test_both_strict_readings_fall_where_the_readme_says(paper_subject_claims):
    row = paper_subject_claims[0]
    (printed,) = printed_numbers("the paper's strict readings fall")
    assert_printed(printed, row["paper-hip_falls_at_hz"], "the strict readings fall (paper-hip)")


@pytest.mark.parametrize("claim", list(WORDS))
def test_the_readme_says_what_the_paper_subjects_claims_give(paper_subject_claims, claim):
    key, words = WORDS[claim]
    assert words in last_cell(claim).lower()
    assert paper_subject_claims[0][key], f"README says {words!r} for {claim!r}; the model's {key} is False"


def test_the_parser_finds_rows_by_their_first_words_and_reads_their_last_cell():
    text = ("| claim | panel | subject |\n|---|---|---|\n| **in-phase** at low frequency (Fig. 6a) | 2.3 | "
            "1.7 deg |\n| CoP inside | always | [\u22120.048, 0.116] m |\n")
    rows = table_rows(text)
    assert rows[0] == ["claim", "panel", "subject"] and len(rows) == 3
    assert NUMBER.findall(rows[2][-1].replace("\u2212", "-")) == ["-0.048", "0.116"]
    assert_printed("1.7", 1.668, "rounding")
    with pytest.raises(AssertionError):
        assert_printed("1.7", 1.64, "rounding")
