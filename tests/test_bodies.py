"""The paper's claims for people in general: the panel of bodies, bodies drawn at random, and the
release rule that the hysteresis rests on.

Every body runs with its own default gains (Gains.default_for) and the functional base of
support. The claims and their sources are dipfit.studies.bodies.CLAIMS (the paper's Figs. 6,
10, 12 and 13); the numeric windows are the issue's acceptance criteria, and stay the outer check.
Inside them, each body's measurements are pinned to what dipfit measured (``MEASURED``), to the
tolerances of tests/test_paper_claims.py's ``PIN``: half a unit of the digit the README prints,
far above the integrator's error (1e-5 deg, 1e-6 Hz for a step four times finer) and float noise.
The claims' windows are 10-40 times wider than the spread over the panel (in phase: 1.6-2.3 deg
against a window of 20; transition 0.32-0.47 Hz against 0.30-0.60), so a regression for one body
would pass them unseen.
"""

import numpy as np
import pandas as pd
import pytest

from dipfit import DIP, Body, ClosedLoop, Gains
from dipfit.controller import NORMALISED_DEFAULTS, Takeover, body_units
from dipfit.protocols import chirp, stepped
from dipfit.simulation import simulate
from dipfit.studies.bodies import CLAIMS, EXTENDED_FREQUENCIES, PANEL, evaluate_body

#: Tolerances of the pinned values (tests/test_paper_claims.py's PIN, same reasons).
PIN = {"transition_hz": 0.0005, "transition_no_saturation_hz": 0.0005, "transition_up_hz": 0.0005,
       "transition_down_hz": 0.0005, "max_phase_to_0.25_deg": 0.05, "min_phase_from_0.60_deg": 0.5,
       "paper-clamp_falls_at_hz": 1e-9, "paper-hip_falls_at_hz": 1e-9}  # a fall's step: exact

#: What each body of the panel measured (``dipfit study bodies``, the extended stepped protocol),
#: in the order of ``PIN``: transitions with and without the saturation, of the up and down
#: chirps [Hz], the largest phase up to 0.25 Hz and the smallest from 0.60 Hz [deg], the steps
#: [Hz] in which the two strict readings fall.
MEASURED = {
    "paper subject": (0.3742, 0.6371, 0.3633, 0.2388, 1.67, 175.77, 0.40, 0.40),
    "small, small feet": (0.3249, 0.7251, 0.3414, 0.1956, 2.25, 178.01, 0.35, 0.35),
    "large": (0.4733, 0.6370, 0.4732, 0.3523, 2.06, 174.85, 0.50, 0.50),
    "tall, long feet": (0.4251, 0.6140, 0.4513, 0.3329, 1.62, 174.38, 0.45, 0.45),
    "light female": (0.4246, 0.7106, 0.4461, 0.3050, 2.22, 177.75, 0.45, 0.45),
    "medium": (0.4243, 0.6533, 0.4422, 0.3157, 1.72, 176.51, 0.45, 0.45),
    "heavy": (0.4735, 0.6563, 0.4765, 0.3506, 2.12, 175.90, 0.50, 0.50),
    "female": (0.4734, 0.6965, 0.4658, 0.3298, 2.19, 177.46, 0.50, 0.50),
    "short, heavy": (0.4739, 0.6956, 0.4775, 0.3425, 2.23, 177.24, 0.50, 0.50),
    "tall, light": (0.4251, 0.6298, 0.4487, 0.3289, 1.64, 175.35, 0.45, 0.45),
}

#: The same for the three bodies drawn at random by the default suite (seed 20261214; NumPy's
#: default_rng streams are stable across versions), without the strict readings.
MEASURED_RANDOM = [
    (0.4738, 0.6840, 0.4774, 0.3455, 2.19, 176.88),
    (0.4319, 0.6582, 0.4559, 0.3298, 2.13, 175.98),
    (0.4319, 0.6591, 0.4558, 0.3284, 2.09, 176.29),
]


def assert_measures(row, measured, label):
    names = list(PIN)[:len(measured)]
    got = {name: row[name] for name in names}
    off = {name: (got[name], value) for name, value in zip(names, measured, strict=True)
           if got[name] is None or abs(got[name] - value) > PIN[name]}
    assert not off, f"{label}: (measured now, pinned) beyond the pins' tolerances: {off}"


@pytest.fixture(scope="module")
def panel(paper_subject_claims):
    rows = {}
    for spec in PANEL:
        if spec.name == "paper subject":  # computed once for this module and the README's test
            rows[spec.name] = paper_subject_claims[0]
            continue
        rows[spec.name] = evaluate_body(spec.body(), transition_range=(0.30, 0.60))[0]
    return pd.DataFrame.from_dict(rows, orient="index")


def test_the_panel_spans_the_requested_people():
    masses = [s.mass for s in PANEL]
    heights = [s.height for s in PANEL]
    feet = [s.foot_length for s in PANEL]
    assert len(PANEL) >= 8
    assert min(masses) <= 50 and max(masses) >= 100
    assert min(heights) <= 1.55 and max(heights) >= 1.95
    assert min(feet) <= 0.16 and max(feet) >= 0.28
    assert {s.table for s in PANEL} == {"winter", "deleva", "deleva-female"}
    assert {s.sex for s in PANEL} == {"female", "male"}


@pytest.mark.parametrize("claim", list(CLAIMS))
def test_every_claim_holds_for_every_body_of_the_panel(panel, claim):
    failing = panel.index[~panel[claim].astype(bool)].tolist()
    assert not failing, f"{CLAIMS[claim]}: fails for {failing}\n{panel.loc[failing].T}"


def test_every_body_of_the_panel_measures_what_it_measured(panel):
    assert set(panel.index) == set(MEASURED)
    for name, measured in MEASURED.items():
        assert_measures(panel.loc[name], measured, name)
    # The spread over the panel, as the README prints it ("What the model reproduces").
    assert panel["max_phase_to_0.25_deg"].max() < 2.3
    assert panel["min_phase_from_0.60_deg"].min() > 174
    assert panel.hysteresis_width_hz.between(0.115, 0.150).all()


@pytest.mark.parametrize("strategy", ["paper-clamp", "paper-hip"])
def test_the_strict_readings_still_fall_for_every_body(panel, strategy):
    # docs/controller.md: clamping the ankle, with or without handing the task to the hip,
    # loses balance once the saturation lasts; here for every body, between 0.3 and 0.55 Hz.
    falls = panel[f"{strategy}_falls_at_hz"]
    assert falls.notna().all(), falls
    assert falls.between(0.3, 0.55).all(), falls


def test_the_release_rule_puts_the_down_switch_below_the_up_switch(panel):
    # The argument of docs/controller.md, "Release and hysteresis", checked on its outcome.
    assert (panel.transition_down_hz < panel.transition_up_hz).all()


def test_the_demand_of_the_ankle_strategy_grows_with_frequency():
    # The argument's one assumption: the CoP excursion the unsaturated loop (the internal model)
    # needs grows with the target's frequency, for every body of the panel.
    for spec in PANEL:
        loop = ClosedLoop(DIP(spec.body()), saturation=False)
        run = simulate(loop, stepped(EXTENDED_FREQUENCIES, periods=4))
        middle = loop.com_reference
        reach = [np.max(np.abs(run.cop[run.step == f] - middle)) for f in EXTENDED_FREQUENCIES]
        assert np.all(np.diff(reach) > 0), (spec.name, np.round(reach, 4))


def random_bodies(n, seed):
    """Adults the project does not contain: height and body-mass index uniform over the adult
    range, foot length 0.135-0.165 of stature (Winter's 0.152 +- 2 sd), any table."""
    rng = np.random.default_rng(seed)
    bodies = []
    while len(bodies) < n:
        height = rng.uniform(1.55, 1.95)
        mass = rng.uniform(18.0, 33.0) * height**2
        if 50 <= mass <= 100:
            table = rng.choice(["winter", "deleva", "deleva-female"])
            bodies.append(Body.from_anthropometrics(mass, height, foot_length=height * rng.uniform(0.135, 0.165),
                                                    table=table))
    return bodies


def check_claims(body):
    row, _ = evaluate_body(body, strict=False)
    failing = [claim for claim in CLAIMS if not row[claim]]
    assert not failing, (f"{body.mass:.1f} kg, {body.height:.3f} m, foot {body.foot.length:.3f} m: "
                         f"{failing}; {row}")
    return row


@pytest.mark.parametrize("k", range(3))
def test_every_claim_holds_for_bodies_drawn_at_random(k):
    body = random_bodies(3, seed=20261214)[k]
    row = check_claims(body)
    assert_measures(row, MEASURED_RANDOM[k], f"random body {k} ({body.mass:.1f} kg, {body.height:.3f} m)")


@pytest.mark.slow
@pytest.mark.parametrize("k", range(20))
def test_every_claim_holds_for_twenty_more_random_bodies(k):
    check_claims(random_bodies(20, seed=7)[k])


def test_hidden_states_stay_within_their_declared_bounds_and_units(dip):
    loop = ClosedLoop(dip)
    assert [h.unit for h in loop.hidden_states] == ["1", "m", "rad", "rad", "rad/s", "rad/s"]
    for protocol in (stepped(), chirp("down")):
        run = simulate(loop, protocol)
        # z and E come out of the compiled step as outputs of the loop's state via extra signals.
        z = run.extra["takeover"]
        assert z.min() >= -1e-12 and z.max() <= 1 + 1e-12
        envelope = run.extra["envelope"]
        half = 0.5 * (loop.bos[1] - loop.bos[0])
        assert envelope.min() >= -1e-12 and envelope.max() <= half + 1e-9  # metres of CoP, within the foot


def test_the_internal_model_moves_exactly_as_the_body_until_the_ankle_saturates(dip):
    loop = ClosedLoop(dip)
    run = simulate(loop, stepped([0.1, 0.2, 0.3], periods=6))  # never saturates (max phase 2 deg)
    assert np.abs(run.tau[:, 0] - run.extra["tau_nominal"][:, 0]).max() < 1e-9  # never clamped
    np.testing.assert_allclose(run.extra["cop_shadow"], run.cop, atol=1e-12)
    assert np.all(run.extra["takeover"] == 0.0)  # the memory stays exactly at rest


def test_a_larger_tolerance_moves_the_up_switch_later_and_never_below_the_down_switch(dip):
    # The tolerance is what the clamped ankle strategy absorbs; the release does not depend on it.
    ups, downs = [], []
    for tolerance in (0.0, 0.1):
        loop = ClosedLoop(dip, strategy=Takeover(tolerance=tolerance))
        from dipfit.analysis import chirp_transition

        ups.append(chirp_transition(simulate(loop, chirp("up"))))
        downs.append(chirp_transition(simulate(loop, chirp("down"))))
    assert ups[1] >= ups[0]
    assert all(d < u for d, u in zip(downs, ups, strict=True))


def test_default_gains_are_the_same_numbers_in_every_body_s_units():
    paper = Gains.default_for(Body.paper_subject())
    # dipfit 0.1's values for the paper's subject, kept within 0.3 % (the issue: "within rounding").
    np.testing.assert_allclose(paper.to_vector(), [3000, 3000, 600, 600, 900, 300, 50, 30], rtol=0.011)
    np.testing.assert_allclose(paper.to_vector()[:6], [3000, 3000, 600, 600, 900, 300], rtol=0.003)
    for spec in PANEL:
        body = spec.body()
        normalised = Gains.default_for(body).normalised(body)
        assert normalised == pytest.approx(NORMALISED_DEFAULTS, rel=1e-12)
        mgh = body.moving_mass * 9.81 * body.upright_com_height
        assert body_units(body)[0] == pytest.approx(mgh)  # the ankle's unit is m g h


def test_the_functional_base_of_support_ends_at_the_metatarsal_heads(dip):
    foot = dip.body.foot
    functional, anatomical = ClosedLoop(dip), ClosedLoop(dip, bos="foot")
    assert functional.bos == pytest.approx((foot.heel, foot.heel + 0.82 * foot.length))
    assert anatomical.bos == pytest.approx((foot.heel, foot.toe))
    # The standing posture puts the centre of mass over the middle of the base of support used.
    for loop in (functional, anatomical):
        q = loop.equilibrium(loop.standing_target())
        assert dip.center_of_mass(q)[0] == pytest.approx(sum(loop.bos) / 2, abs=1e-9)
