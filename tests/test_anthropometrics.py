"""Body parameters: every number of the default body recomputed by hand, and bad bodies refused."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from dipfit import Body, BodyError, Foot, Segment
from dipfit.anthropometrics import ANKLE_FROM_HEEL_FRACTION, METATARSAL_FROM_HEEL_FRACTION

M, H, FOOT = 75.0, 1.80, 0.20


def test_winter_masses_are_table_4_1_fractions(body):
    # Winter (2009) Table 4.1: thigh 0.100, leg (shank) 0.0465, HAT 0.678, foot 0.0145 of M.
    assert body.legs.mass == pytest.approx(2 * (0.100 + 0.0465) * M)  # 21.975 kg
    assert round(body.legs.mass, 2) == 21.98
    assert body.trunk.mass == pytest.approx(0.678 * M)  # 50.85 kg
    assert body.foot.mass == pytest.approx(2 * 0.0145 * M)  # 2.175 kg
    # The three parts cover the whole body: 2 x 0.161 (total leg incl. foot) + 0.678 = 1.
    assert body.mass == pytest.approx(M)


def test_winter_geometry_every_field_by_hand(body):
    # Winter (2009) Fig. 4.1 heights: ankle 0.039 H, knee 0.285 H, greater trochanter 0.530 H,
    # shoulder 0.818 H, top of head 1.000 H.
    ankle, knee, hip, shoulder = 0.039 * H, 0.285 * H, 0.530 * H, 0.818 * H
    thigh_len, shank_len = hip - knee, knee - ankle  # 0.441 m, 0.4428 m
    assert body.legs.length == pytest.approx(hip - ankle)  # 0.8838 m
    assert body.trunk.length == pytest.approx(H - hip)  # 0.846 m, hip to top of head
    assert body.height == pytest.approx(H)

    # Legs' centre of mass above the ankle: thigh CoM at 0.433 of its length from the hip
    # (Table 4.1 "CM prox"), shank CoM at 0.433 from the knee.
    thigh_m, shank_m = 2 * 0.100 * M, 2 * 0.0465 * M
    thigh_c = (knee - ankle) + (1 - 0.433) * thigh_len  # 0.69285 m
    shank_c = (1 - 0.433) * shank_len  # 0.25107 m
    legs_c = (thigh_m * thigh_c + shank_m * shank_c) / (thigh_m + shank_m)
    assert body.legs.com == pytest.approx(legs_c, rel=1e-12)
    assert body.legs.com == pytest.approx(0.5526, abs=5e-5)  # the probe notes' 0.553 m

    # Legs' inertia about their own CoM: radii of gyration 0.323 (thigh) and 0.302 (shank) of
    # the segment length about each CoM, shifted by the parallel-axis theorem.
    legs_i = (thigh_m * (0.323 * thigh_len) ** 2 + thigh_m * (thigh_c - legs_c) ** 2
              + shank_m * (0.302 * shank_len) ** 2 + shank_m * (shank_c - legs_c) ** 2)
    assert body.legs.inertia == pytest.approx(legs_i, rel=1e-12)
    assert body.legs.inertia == pytest.approx(1.358, abs=5e-4)  # the probe notes' value

    # HAT (GTR-SJC): CoM 0.626 of the GTR-SJC length from the hip, radius of gyration 0.496.
    hat_len = shoulder - hip  # 0.5184 m
    assert body.trunk.com == pytest.approx(0.626 * hat_len, rel=1e-12)  # 0.3245 m
    assert body.trunk.inertia == pytest.approx(0.678 * M * (0.496 * hat_len) ** 2, rel=1e-12)  # 3.362

    # Feet: ankle height 0.039 H; ankle 0.24 of the foot length in front of the heel; the
    # Dempster foot CoM halfway between malleolus (x = 0) and MT2 head (0.82 L from the heel).
    assert body.foot.ankle_height == pytest.approx(ankle)  # 0.0702 m
    assert body.foot.heel == pytest.approx(-0.24 * FOOT)  # -0.048 m
    assert body.foot.toe == pytest.approx(0.76 * FOOT)  # 0.152 m
    assert body.foot.length == pytest.approx(FOOT)
    assert body.foot.com_x == pytest.approx(0.5 * (0.82 - 0.24) * FOOT)  # 0.058 m


def test_ankle_position_on_the_foot_matches_the_pds_static_trial(pds):
    # dos Santos et al. (2017) PeerJ 5:e3626, subject 13, foot length 0.2405 m (SOURCE.md).
    markers = pd.read_csv(pds("PDS13static.txt"), sep="\t").mean()
    ankle_heel, mt2_heel = [], []
    for side in "RL":
        ankle = (markers[f"{side}.Ankle_X"] + markers[f"{side}.Ankle.Medial_X"]) / 2
        ankle_heel.append((ankle - markers[f"{side}.Heel_X"]) / 0.2405)
        mt2_heel.append((markers[f"{side}.MT2_X"] - markers[f"{side}.Heel_X"]) / 0.2405)
    # The constants are the two sides' means rounded to two decimals.
    assert np.mean(ankle_heel) == pytest.approx(ANKLE_FROM_HEEL_FRACTION, abs=0.005)
    assert np.mean(mt2_heel) == pytest.approx(METATARSAL_FROM_HEEL_FRACTION, abs=0.005)


def test_deleva_whole_body_mass_and_plausible_segments():
    male = Body.from_anthropometrics(M, H, foot_length=FOOT, table="deleva")
    female = Body.from_anthropometrics(60.0, 1.65, table="deleva-female")
    # de Leva (1996) Table 4 mass fractions add up to one (male 1.0000, female 1.0000 +- 1e-4).
    assert male.mass == pytest.approx(M, rel=1e-3)
    assert female.mass == pytest.approx(60.0, rel=1e-3)
    # Legs (thighs and shanks) 2 x (0.1416 + 0.0433) of M for men (de Leva Table 4).
    assert male.legs.mass == pytest.approx(2 * (0.1416 + 0.0433) * M)
    # Both tables place the HAT centre of mass a little above a third of hip-to-head.
    winter = Body.paper_subject()
    assert male.trunk.com == pytest.approx(winter.trunk.com, rel=0.1)
    assert female.foot.length == pytest.approx(0.152 * 1.65)  # Winter Fig. 4.1 default


def test_json_round_trip(body, tmp_path):
    path = tmp_path / "body.json"
    body.to_json(path)
    assert Body.from_json(path) == body
    assert Body.from_json(body.to_json()) == body
    assert json.loads(body.to_json())["foot"]["heel"] == body.foot.heel


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda b: dataclasses.replace(b.legs, mass=-3.0), ["legs.mass", "-3.0", "kg", "positive"]),
        (lambda b: dataclasses.replace(b.trunk, com=1.2), ["trunk.com", "1.2", "m", "between 0 and"]),
        (lambda b: dataclasses.replace(b.legs, com=-0.1), ["legs.com", "-0.1", "m"]),
        (lambda b: dataclasses.replace(b.foot, heel=0.2, toe=0.1),
         ["foot.heel", "0.2", "m", "behind the toe"]),
        (lambda b: dataclasses.replace(b.foot, ankle_height=0.0), ["foot.ankle_height", "0.0", "m"]),
        (lambda b: dataclasses.replace(b.trunk, inertia=100.0), ["trunk.inertia", "100.0", "kg m^2"]),
        (lambda b: dataclasses.replace(b.legs, length=float("nan")), ["legs.length", "nan", "finite"]),
        (lambda b: dataclasses.replace(b.foot, com_x=0.5), ["foot.com_x", "0.5", "m", "between heel"]),
    ],
)
def test_impossible_body_is_refused_with_field_value_unit(body, make, words):
    with pytest.raises(BodyError) as info:
        make(body)
    assert isinstance(info.value, ValueError)
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"mass": 75000.0, "height": 1.8}, ["mass", "75000.0", "kg"]),
        ({"mass": 75.0, "height": 180.0}, ["height", "180.0", "m", "metres"]),
        ({"mass": 75.0, "height": 1.8, "foot_length": 20.0}, ["foot_length", "20.0", "m"]),
        ({"mass": 75.0, "height": 1.8, "table": "dempster"}, ["table", "dempster", "winter"]),
    ],
)
def test_implausible_subject_is_refused(kwargs, words):
    with pytest.raises(BodyError) as info:
        Body.from_anthropometrics(**kwargs)
    for word in words:
        assert word in str(info.value)


def test_json_with_missing_or_unknown_fields_is_refused(body):
    data = body.to_dict()
    del data["foot"]["toe"]
    with pytest.raises(BodyError, match=r"missing fields \['toe'\]"):
        Body.from_dict(data)
    with pytest.raises(BodyError, match="colour"):
        Body.from_dict({**body.to_dict(), "legs": {**body.to_dict()["legs"], "colour": 1}})
    with pytest.raises(BodyError, match="not valid JSON"):
        Body.from_json("{not json")


def test_segments_are_frozen_and_compare_by_value(body):
    with pytest.raises(dataclasses.FrozenInstanceError):
        body.legs.mass = 1.0  # type: ignore[misc]
    twin = Segment(body.legs.mass, body.legs.length, body.legs.com, body.legs.inertia)
    assert twin == body.legs
    assert isinstance(body.foot, Foot)
    assert np.isfinite(body.foot.length)


def test_upright_com_height_is_the_swaying_segments_centre_of_mass(body):
    # m g h of docs/controller.md: 722 N m/rad for the default subject, CoM 1.01 m above the ankle.
    upper = body.legs.mass * body.legs.com + body.trunk.mass * (body.legs.length + body.trunk.com)
    assert body.upright_com_height == pytest.approx(upper / (body.legs.mass + body.trunk.mass), rel=1e-14)
    assert body.moving_mass * 9.81 * body.upright_com_height == pytest.approx(722.0, abs=1.0)


@pytest.mark.parametrize(("mass", "height"), [(250.0, 1.0), (20.0, 2.5), (120.0, 1.05)])
def test_a_mass_and_height_no_person_has_together_are_refused(mass, height):
    # Each within its own range; together a body-mass index outside 10-100 kg/m^2.
    with pytest.raises(BodyError, match=rf"body-mass index of {mass / height**2:.3g} kg/m\^2"):
        Body.from_anthropometrics(mass, height)


@pytest.mark.parametrize(("mass", "height"), [(30.0, 1.35), (250.0, 2.5), (20.0, 1.0), (45.0, 2.1)])
def test_thin_heavy_small_and_tall_people_are_bodies(mass, height):
    body = Body.from_anthropometrics(mass, height)
    assert body.mass == pytest.approx(mass, rel=1e-3)


@pytest.mark.parametrize("value", ["21", True])
def test_a_body_field_that_is_text_or_a_bool_is_refused(value):
    data = Body.paper_subject().to_dict()
    data["legs"]["mass"] = value
    with pytest.raises(BodyError, match=r"legs\.mass = .*must be a number"):
        Body.from_dict(data)
