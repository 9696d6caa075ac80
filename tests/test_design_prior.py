"""dipfit.design's prior: a design averaged over the subject and bodies and gains drawn around it.

The checks: the prior's members (the subject first, the others within the spread, seeded,
implausible draws drawn again, the subject's loop options kept); the exchange reaches the
brute-force optimum of the member-averaged criterion; a member's candidate information is what a
design for that member alone computes, and what the whole-step prediction gives; ``dipfit design
--prior``.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from dipfit import DIP, Body, ClosedLoop, stepped
from dipfit.anthropometrics import Body as BodyClass
from dipfit.cli import main
from dipfit.controller import GAIN_NAMES
from dipfit.design import criterion, optimal_design, predict, prior_members
from dipfit.errors import DipfitError

FREQUENCIES, PERIODS, AMPLITUDES, BUDGET = (0.2, 0.3, 0.4), (3, 6), (0.05,), 30.0


@pytest.fixture(scope="module")
def linear_loop():
    return ClosedLoop(DIP(Body.paper_subject()), saturation=False)


@pytest.fixture(scope="module")
def prior_design(linear_loop):
    """The A-optimal design of a small candidate set averaged over a prior of three members."""
    return optimal_design(linear_loop, budget=BUDGET, objective="A", frequencies=FREQUENCIES, periods=PERIODS,
                          amplitudes=AMPLITUDES, margin=0.0, prior=3)


def _describe(members):
    return [(m.dip.body.mass, m.dip.body.height, m.dip.body.foot.length, *g.to_vector()) for m, g in members]


def test_the_prior_is_the_subject_then_members_within_the_spread(linear_loop):
    gains = linear_loop.gains
    members = prior_members(linear_loop, gains, 12, 0.25, 0)
    assert len(members) == 12
    assert members[0][0] is linear_loop and members[0][1] is gains
    body = linear_loop.dip.body
    for member, member_gains in members[1:]:
        other = member.dip.body
        assert abs(other.mass / body.mass - 1) <= 0.25 + 1e-9
        # Height and foot length vary a fifth as much as the mass.
        assert abs(other.height / body.height - 1) <= 0.05 + 1e-6
        assert abs(other.foot.length / body.foot.length - 1) <= 0.05 + 1e-6
        assert np.all(np.abs(member_gains.to_vector() / gains.to_vector() - 1) <= 0.25 + 1e-9)
        assert member.saturation is False and member.gains == member_gains
    # Members differ from the subject and from each other.
    described = np.array(_describe(members))
    assert len(np.unique(described[:, 0])) == 12
    assert np.ptp(described[1:, 3:] / gains.to_vector(), axis=0).min() > 0.1
    # Seeded: the same seed the same members, another seed others.
    assert _describe(prior_members(linear_loop, gains, 4, 0.25, 0)) == _describe(members[:4])
    other_seed = _describe(prior_members(linear_loop, gains, 4, 0.25, 1))
    assert other_seed[0] == _describe(members[:1])[0]
    assert all(a != b for a, b in zip(other_seed[1:], _describe(members[1:4]), strict=True))


def test_an_implausible_draw_is_drawn_again(monkeypatch):
    """A 22 kg subject: a quarter less is below the 20 kg a body may weigh; such draws are drawn
    again (counted here), not an error, and every member is a body within the spread."""
    subject = ClosedLoop(DIP(Body.from_anthropometrics(22.0, 1.20)), saturation=False)
    original = BodyClass.from_anthropometrics.__func__
    refused = []

    def counting(cls, *args, **kwargs):
        try:
            return original(cls, *args, **kwargs)
        except DipfitError:
            refused.append(args)
            raise

    monkeypatch.setattr(BodyClass, "from_anthropometrics", classmethod(counting))
    members = prior_members(subject, subject.gains, 8, 0.25, 0)
    assert len(members) == 8
    assert refused, "no draw was implausible: the test no longer tests the redraw"
    for member, _ in members[1:]:
        assert 20.0 <= member.dip.body.mass <= 22.0 * 1.25 + 1e-9


def test_gains_that_cannot_stand_are_drawn_again(linear_loop, monkeypatch):
    """A spread of 90 %: a draw's gains cannot hold its body upright (counted here); it is drawn
    again, and every member can stand."""
    import dipfit.design

    refused = []

    class Counting(ClosedLoop):
        def __init__(self, *args, **kwargs):
            try:
                super().__init__(*args, **kwargs)
            except DipfitError as exc:
                refused.append(exc)
                raise

    monkeypatch.setattr(dipfit.design, "ClosedLoop", Counting)
    members = prior_members(linear_loop, linear_loop.gains, 10, 0.9, 3)
    assert len(members) == 10
    assert refused, "no draw's gains were refused: the test no longer tests the redraw"
    for member, member_gains in members:
        member.check_upright(member_gains)  # raises where not


def test_the_members_keep_the_subjects_loop_options():
    """Gravity, delay, strategy and base of support are the subject's; only body and gains differ."""
    subject = ClosedLoop(DIP(Body.paper_subject(), gravity=9.7), strategy="paper-clamp", delay=0.05)
    for member, _ in prior_members(subject, subject.gains, 3, 0.25, 0)[1:]:
        assert member.dip.gravity == 9.7
        assert member.delay == 0.05
        assert member.strategy_name == "paper-clamp"
        assert member.saturation and member.bos_name == subject.bos_name
        assert member.memory == subject.memory and member.passive_name == subject.passive_name


def test_the_exchange_minimises_the_criterion_averaged_over_the_prior(prior_design):
    """Every design of the candidates within the budget, enumerated: the design's value is the
    smallest member-averaged criterion, computed here from the members' information."""
    info = prior_design.information
    assert info.shape == (3, 1, len(FREQUENCIES), PERIODS[1] + 1, 8, 8)
    index = tuple(range(8))
    best, best_counts, best_nominal = np.inf, None, np.inf
    for counts in itertools.product([0, *range(PERIODS[0], PERIODS[1] + 1)], repeat=len(FREQUENCIES)):
        if sum(c / f for c, f in zip(counts, FREQUENCIES, strict=True)) > BUDGET + 1e-9 or not any(counts):
            continue
        per_member = [criterion(sum(info[m, 0, f, c] for f, c in enumerate(counts) if c), "A", index)
                      for m in range(3)]
        if np.mean(per_member) < best:
            best, best_counts = float(np.mean(per_member)), counts
        best_nominal = min(best_nominal, per_member[0])
    assert prior_design.value == pytest.approx(best, rel=1e-9)
    chosen = dict(zip(prior_design.steps.frequency_hz, prior_design.steps.periods, strict=True))
    assert chosen == {f: c for f, c in zip(FREQUENCIES, best_counts, strict=True) if c}
    # The average is not the subject's own criterion: the members' information differs.
    assert best != pytest.approx(best_nominal, rel=1e-6)


def test_a_members_information_is_its_own_design_and_its_own_prediction(linear_loop, prior_design):
    """Member 1's candidates in the prior's information: the same as a design for that member
    alone computes; and, at 6 periods of 0.3 Hz, the inverse of the relative covariance that the
    whole-step prediction gives (its own simulation and NLP)."""
    members = prior_members(linear_loop, linear_loop.gains, 3, 0.25, 0)
    member, member_gains = members[1]
    alone = optimal_design(member, budget=BUDGET, objective="A", gains=member_gains, frequencies=FREQUENCIES,
                           periods=PERIODS, amplitudes=AMPLITUDES, margin=0.0, prior=1)
    np.testing.assert_allclose(prior_design.information[1], alone.information[0], rtol=1e-9,
                               atol=1e-12 * np.abs(alone.information).max())
    nominal = optimal_design(linear_loop, budget=BUDGET, objective="A", frequencies=FREQUENCIES, periods=PERIODS,
                             amplitudes=AMPLITUDES, margin=0.0, prior=1)
    np.testing.assert_allclose(prior_design.information[0], nominal.information[0], rtol=1e-9,
                               atol=1e-12 * np.abs(nominal.information).max())
    assert not np.allclose(prior_design.information[1], prior_design.information[0], rtol=1e-3)
    prediction = predict(member, stepped([0.3], periods=6, amplitude=0.05), gains=member_gains,
                         shared=GAIN_NAMES).pooled().set_index("parameter")
    predicted = np.diag(np.linalg.inv(prior_design.information[1, 0, FREQUENCIES.index(0.3), 6]))
    np.testing.assert_allclose(np.sqrt(predicted), prediction.loc[list(GAIN_NAMES), "relative_se"], rtol=1e-3)


def test_dipfit_design_averages_over_a_prior(tmp_path):
    out = tmp_path / "design"
    assert main(["design", "--budget", "20", "--frequencies", "0.3,0.4", "--periods", "3,4", "--amplitudes", "0.05",
                 "--prior", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["prior_members"] == 3
    assert summary["duration_s"] <= 20 + 1e-6


@pytest.mark.parametrize("value", ["0", "-2", "2.5", "many"])
def test_dipfit_design_refuses_a_prior_that_is_not_a_whole_number_of_members(tmp_path, capsys, value):
    out = tmp_path / "design"
    with pytest.raises(SystemExit) as exit_:
        main(["design", "--budget", "20", "--prior", value, "--out", str(out)])
    assert exit_.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert f"--prior: '{value}'" in lines[0] and "at least 1" in lines[0]
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.slow
def test_the_prior_study_runs_and_judges_both_designs_on_the_same_fresh_draws(tmp_path):
    """studies/design_prior.py --quick: the nominal and the prior's design, each judged on the
    nominal subject and the same three fresh members; every criterion finite and positive."""
    import subprocess
    import sys
    from pathlib import Path

    import pandas as pd

    script = Path(__file__).resolve().parents[1] / "studies" / "design_prior.py"
    result = subprocess.run([sys.executable, str(script), "--quick", "--out", str(tmp_path)], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(tmp_path / "design_prior.csv")
    assert sorted(table.prior.unique()) == [1, 3]
    for _, group in table.groupby("prior"):
        assert list(group.member) == [-1, 0, 1, 2]
    assert (table.groupby("member").mass_kg.nunique() == 1).all()  # the same members for both designs
    assert np.isfinite(table.criterion).all() and (table.criterion > 0).all()
    assert "draws where the prior design is better" in (tmp_path / "summary.md").read_text()
