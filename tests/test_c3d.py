"""C3D files written by ezc3d (tests/c3d_synth.py), read back by dipfit.io.c3d.

Every force-plate case is compared with ezc3d's own platform CoP (``extract_forceplat_data``,
converted to metres and to the subject's forward axis) and with the CoP the file was made from:
the issue's acceptance is 1 mm. Angles are compared with the posture the markers were made from.
"""

import numpy as np
import pytest

ezc3d = pytest.importorskip("ezc3d")

from c3d_synth import Plate, ezc3d_cop, rectangle, set_float_parameter, write_c3d  # noqa: E402
from dipfit.errors import DataWarning  # noqa: E402
from dipfit.io import DataError  # noqa: E402
from dipfit.io.c3d import read_c3d  # noqa: E402
from dipfit.io.forceplate import GRAVITY, LoadRules  # noqa: E402

RATE, FACTOR, FRAMES = 100.0, 10, 400
MASS = 75.0
LEGS, TRUNK = 0.88, 0.85
AXIS = {"x": np.array([1.0, 0, 0]), "-x": np.array([-1.0, 0, 0]), "y": np.array([0, 1.0, 0]),
        "-y": np.array([0, -1.0, 0]), "z": np.array([0, 0, 1.0])}


def posture(facing="x", up="z", ankle=(0.35, 0.10, 0.07)):
    """Markers of a swaying subject and the truth: angles, the ankle, the lab's axes."""
    t = np.arange(FRAMES) / RATE
    theta_ankle = 0.04 + 0.03 * np.sin(2 * np.pi * 0.3 * t)
    theta_hip = 0.05 - 0.12 * np.sin(2 * np.pi * 0.3 * t + 0.4)
    forward, vertical = AXIS[facing], AXIS[up]
    lateral = np.cross(vertical, forward)
    ankle = np.asarray(ankle, float)[:, None] + 0 * t

    def point(f, v, side=0.0):
        return ankle + np.outer(forward, f) + np.outer(vertical, v) + np.outer(lateral, side + 0 * t)

    hip_f, hip_v = LEGS * np.sin(theta_ankle), LEGS * np.cos(theta_ankle)
    head_f = hip_f + TRUNK * np.sin(theta_ankle + theta_hip)
    head_v = hip_v + TRUNK * np.cos(theta_ankle + theta_hip)
    markers = {
        "LMAL": point(0 * t, 0 * t, 0.05), "RMAL": point(0 * t, 0 * t, -0.05),
        "LGTR": point(hip_f, hip_v, 0.09), "RGTR": point(hip_f, hip_v, -0.09),
        "HEAD": point(head_f, head_v),
        "LHEE": point(-0.07 + 0 * t, -0.06 + 0 * t, 0.06), "RHEE": point(-0.07 + 0 * t, -0.06 + 0 * t, -0.06),
        "LTOE": point(0.15 + 0 * t, -0.06 + 0 * t, 0.08), "RTOE": point(0.15 + 0 * t, -0.06 + 0 * t, -0.08),
    }
    return markers, {"ankle_rad": theta_ankle, "hip_rad": theta_hip, "ankle": ankle[:, 0],
                     "forward": forward, "vertical": vertical, "lateral": lateral, "head_m": head_f}


def analog_time():
    return np.arange(FRAMES * FACTOR) / (RATE * FACTOR)


def standing_load(truth, *, share=1.0, centre=0.04, amplitude=0.03, frequency=0.3, side=0.0):
    """Force of the feet on a plate (down, plus small shear) and its CoP, at the analog rate."""
    t = analog_time()
    cop_f = centre + amplitude * np.sin(2 * np.pi * frequency * t)
    cop = (truth["ankle"][:, None] + np.outer(truth["forward"], cop_f) + np.outer(truth["lateral"], side + 0 * t)
           - np.outer(truth["vertical"], truth["ankle"] @ truth["vertical"] + 0 * t))  # on the floor
    weight = share * MASS * GRAVITY * (1 + 0.02 * np.sin(2 * np.pi * 0.6 * t))
    force = (-np.outer(truth["vertical"], weight) + np.outer(truth["forward"], 5 * np.cos(t))
             + np.outer(truth["lateral"], 2 + 0 * t))
    return force, cop, cop_f


def forward_cop(path, truth, weights=None):
    """ezc3d's CoP along forward from the ankle at each point frame: the force-weighted mean of
    its plates (weights: which plates to count)."""
    plates = ezc3d_cop(path)
    plates = plates if weights is None else [p for p, w in zip(plates, weights, strict=True) if w]
    loads = [np.abs(force.T @ truth["vertical"]) for _, force in plates]
    net = sum(cop * load for (cop, _), load in zip(plates, loads, strict=True)) / sum(loads)
    return (truth["forward"] @ net - truth["forward"] @ truth["ankle"])[::FACTOR]


def cal_matrix():
    rng = np.random.default_rng(3)
    return np.diag([500.0, 500.0, 1000.0, 80000.0, 60000.0, 30000.0]) + rng.normal(0, 20.0, (6, 6))


CASES = {
    "type 2, N mm, plate axes along the lab's": dict(kind=2, angle=0.0, origin=(0.0, 0.0, 0.040)),
    "type 2, corners rotated 90 deg": dict(kind=2, angle=90.0, origin=(0.0, 0.0, 0.040)),
    "type 2, offset origin, rotated 30 deg": dict(kind=2, angle=30.0, origin=(0.012, -0.021, 0.035)),
    "type 2, origin stored negative": dict(kind=2, angle=-90.0, origin=(-0.012, 0.021, -0.035)),
    "type 4, calibration matrix": dict(kind=4, angle=90.0, origin=(0.001, 0.002, 0.041), cal=cal_matrix()),
    "type 1, CoP channels": dict(kind=1, angle=180.0, origin=(0.0, 0.0, 0.0)),
    "type 3, Kistler channels": dict(kind=3, angle=0.0, origin=(0.21, 0.35, -0.053)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_one_plate_cop_within_a_millimetre_of_ezc3d_and_of_the_truth(tmp_path, case):
    spec = dict(CASES[case])
    markers, truth = posture()
    force, cop, cop_f = standing_load(truth)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    plate = Plate(rectangle(centre, angle_deg=spec.pop("angle")), force, cop, origin=np.array(spec.pop("origin")),
                  **spec)
    path = write_c3d(tmp_path / "trial.c3d", markers=markers, plates=[plate], factor=FACTOR)
    recording = read_c3d(path, body_mass=MASS)
    data = recording.data
    np.testing.assert_allclose(data.ankle_rad, truth["ankle_rad"], atol=1e-6)
    np.testing.assert_allclose(data.hip_rad, truth["hip_rad"], atol=1e-6)
    np.testing.assert_allclose(data.head_m, truth["head_m"], atol=1e-6)
    assert recording.cop.invalid_frames == 0
    theirs = forward_cop(path, truth)
    # the acceptance is 1 mm; the resampling filter leaves under 0.01 mm on this sway
    assert np.max(np.abs(data.cop_m - theirs)) < 1e-5
    assert np.max(np.abs(data.cop_m - cop_f[::FACTOR])) < 1e-3


def test_kistler_cop_polynomial_is_applied_as_ezc3d_does(tmp_path):
    markers, truth = posture()
    force, cop, _ = standing_load(truth, side=0.05)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    poly = np.array([1e-16, 2e-11, 3e-7, -1e-11, 3e-6, -1e-1, 2e-16, -2e-11, -7e-7, -3e-11, 3e-6, 5e-2])
    plate = Plate(rectangle(centre), force, cop, kind=3, origin=np.array([0.21, 0.35, -0.053]), cop_poly=poly)
    path = write_c3d(tmp_path / "kistler.c3d", markers=markers, plates=[plate], factor=FACTOR)
    data = read_c3d(path, body_mass=MASS).data
    theirs = forward_cop(path, truth)
    assert np.max(np.abs(data.cop_m - theirs)) < 1e-3
    # the correction is a few millimetres here, so the comparison can tell it was applied
    plain = Plate(rectangle(centre), force, cop, kind=3, origin=np.array([0.21, 0.35, -0.053]))
    uncorrected = read_c3d(write_c3d(tmp_path / "plain.c3d", markers=markers, plates=[plain]), body_mass=MASS)
    assert np.max(np.abs(uncorrected.data.cop_m - data.cop_m)) > 2e-3


def feet_plates(truth):
    """One plate under each foot, the weight shifting between them at 0.2 Hz."""
    t = analog_time()
    share = 0.4 + 0.1 * np.sin(2 * np.pi * 0.2 * t)
    plates = []
    for side, part in ((0.12, share), (-0.12, 1 - share)):
        force, cop, _ = standing_load(truth, side=side)
        centre = truth["ankle"] + 0.04 * truth["forward"] + 0.19 * np.sign(side) * truth["lateral"] \
            - 0.07 * truth["vertical"]
        plates.append(Plate(rectangle(centre, size=(0.5, 0.2)), force * part, cop))
    return plates


def test_two_plates_give_the_force_weighted_cop_of_ezc3ds_plates(tmp_path):
    markers, truth = posture()
    path = write_c3d(tmp_path / "two.c3d", markers=markers, plates=feet_plates(truth), factor=FACTOR)
    recording = read_c3d(path, body_mass=MASS)
    assert recording.cop.plates_used == (1, 2)
    theirs = forward_cop(path, truth)
    assert np.max(np.abs(recording.data.cop_m - theirs)) < 1e-3


def test_unloaded_plates_with_offsets_and_stepping_on_and_off(tmp_path):
    """A third plate nobody stands on reads 60 N and some moment (as the C3D.org sample's 20-99 N):
    it is not counted. The subject steps onto the plates over 0.3 s at 0.5 s and off at 3.2 s:
    frames with under 80 % of the weight have no CoP, and the others agree with ezc3d."""
    markers, truth = posture()
    t = analog_time()
    on = np.clip((t - 0.5) / 0.3, 0, 1) * np.clip((3.5 - t) / 0.3, 0, 1)
    idle = Plate(rectangle(truth["ankle"] + 0.8 * truth["forward"] - 0.07 * truth["vertical"], size=(0.5, 0.4)),
                 np.zeros((3, t.size)), np.zeros((3, t.size)) + truth["ankle"][:, None],
                 offset=[3.0, -2.0, 60.0, 4000.0, -7000.0, 100.0])
    plates = feet_plates(truth)
    for plate in plates:
        plate.force = plate.force * on
        plate.offset = np.array([1.5, -1.0, 25.0, 900.0, 1500.0, 30.0])  # the feet's plates read 25 N unloaded
    plates.append(idle)
    path = write_c3d(tmp_path / "steps.c3d", markers=markers, plates=plates, factor=FACTOR)
    recording = read_c3d(path, body_mass=MASS)
    cop = recording.data.cop_m.to_numpy()
    load = (on * MASS * GRAVITY)[::FACTOR] + 2 * 25.0  # the two feet's plates with their offsets
    assert np.all(np.isnan(cop[load < 0.75 * MASS * GRAVITY]))
    assert np.all(np.isfinite(cop[load > 0.85 * MASS * GRAVITY]))
    assert recording.cop.plates_used == (1, 2)
    # ezc3d on the same frames, the two feet's plates: their offsets stay in both results
    theirs = forward_cop(path, truth, weights=[True, True, False])
    valid = np.isfinite(cop)
    assert np.max(np.abs(cop[valid] - theirs[valid])) < 1e-3
    # the old test (|Fz| < 1e-6 N) could never fire: ezc3d's idle plate reads a CoP metres away
    idle_cop, _ = ezc3d_cop(path)[2]
    assert np.max(np.abs(idle_cop[:2] - idle.corners.mean(axis=1)[:2, None])) > 0.1
    # the whole recording still imports; without the mass, the weight is estimated from the plates
    estimated = read_c3d(path)
    assert estimated.cop.weight_n == pytest.approx(MASS * GRAVITY, rel=0.03)
    assert "estimated from the plates" in " ".join(estimated.notes)


def test_a_subject_facing_minus_x(tmp_path):
    markers, truth = posture(facing="-x")
    force, cop, cop_f = standing_load(truth)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    path = write_c3d(tmp_path / "minus_x.c3d", markers=markers,
                     plates=[Plate(rectangle(centre, angle_deg=90), force, cop)], factor=FACTOR)
    recording = read_c3d(path, body_mass=MASS)
    assert recording.axes.forward == "-x" and "heel-to-toe" in recording.axes.how
    # leaning forward is a positive ankle angle whichever way the subject faces (the issue: -7.4 deg)
    np.testing.assert_allclose(recording.data.ankle_rad, truth["ankle_rad"], atol=1e-6)
    assert recording.data.ankle_rad.mean() > 0
    np.testing.assert_allclose(recording.data.cop_m, cop_f[::FACTOR], atol=1e-3)
    np.testing.assert_allclose(recording.data.cop_m, forward_cop(path, truth), atol=1e-3)
    assert np.allclose(read_c3d(path, forward="-x").data.ankle_rad, recording.data.ankle_rad)
    with pytest.raises(DataError, match=r"forward = 'x' but the feet .* point along -x: the subject faces -x"):
        read_c3d(path, forward="x")


def test_a_laboratory_with_y_up_and_z_forward(tmp_path):
    markers, truth = posture(facing="z", up="y", ankle=(0.2, 0.07, 0.5))
    force, cop, _ = standing_load(truth)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][1] * truth["vertical"]
    path = write_c3d(tmp_path / "y_up.c3d", markers=markers,
                     plates=[Plate(rectangle(centre, up="y"), force, cop)], factor=FACTOR)
    recording = read_c3d(path, body_mass=MASS)
    assert (recording.axes.forward, recording.axes.vertical) == ("z", "y")
    np.testing.assert_allclose(recording.data.ankle_rad, truth["ankle_rad"], atol=1e-6)
    np.testing.assert_allclose(recording.data.cop_m, forward_cop(path, truth), atol=1e-3)
    with pytest.raises(DataError, match="vertical = 'z' but the body's long axis"):
        read_c3d(path, vertical="z", forward="x")


def test_analog_samples_are_taken_at_the_frame_instant_not_averaged(tmp_path):
    """1000 Hz plate, 100 Hz markers, the CoP moving at 2 Hz (0.38 m/s at most): the mean of a
    frame's ten samples lies 4.5 ms late, 1.7 mm; the frame's first sample is the C3D instant."""
    markers, truth = posture()
    force, cop, cop_f = standing_load(truth, frequency=2.0)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    path = write_c3d(tmp_path / "fast.c3d", markers=markers, plates=[Plate(rectangle(centre), force, cop)],
                     factor=FACTOR)
    data = read_c3d(path, body_mass=MASS).data
    block_mean = cop_f.reshape(FRAMES, FACTOR).mean(axis=1)
    assert np.max(np.abs(block_mean - cop_f[::FACTOR])) > 1e-3  # what averaging would have given
    assert np.max(np.abs(data.cop_m - cop_f[::FACTOR])) < 1e-4


def test_moments_in_newton_metres_with_points_in_millimetres(tmp_path):
    """ANALOG:UNITS says N m: dipfit converts; ezc3d takes moments as N x POINT:UNITS (N mm)."""
    markers, truth = posture()
    force, cop, cop_f = standing_load(truth)
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    path = write_c3d(tmp_path / "nm.c3d", markers=markers,
                     plates=[Plate(rectangle(centre), force, cop, moment_unit="Nm")], factor=FACTOR)
    data = read_c3d(path, body_mass=MASS).data
    assert np.max(np.abs(data.cop_m - cop_f[::FACTOR])) < 1e-3
    assert np.max(np.abs(forward_cop(path, truth) - cop_f[::FACTOR])) > 0.01


def test_label_lists_longer_than_the_data(tmp_path):
    markers, _ = posture()
    path = write_c3d(tmp_path / "labels.c3d", markers=markers, extra_labels=("SPARE1", "HEAD2"))
    assert len(ezc3d.c3d(str(path))["parameters"]["POINT"]["LABELS"]["value"]) == len(markers) + 2
    with pytest.raises(DataError, match=r"marker 'HEAD2' \(head\) is entry 11 of POINT:LABELS but the file holds "
                                        r"data for 9 markers \(POINT:USED\)"):
        read_c3d(path, markers={"head": "HEAD2"})
    assert np.isfinite(read_c3d(path).data.ankle_rad).all()  # the labels with data still read


def test_duplicated_and_missing_labels_are_named(tmp_path):
    markers, _ = posture()
    markers["A:HEAD"] = markers["B:HEAD"] = markers.pop("HEAD")
    path = write_c3d(tmp_path / "dup.c3d", markers=markers)
    with pytest.raises(DataError, match="label 'HEAD' appears 2 times"):
        read_c3d(path)
    data = read_c3d(path, markers={"head": "A:HEAD"}).data  # the full label is unique
    assert np.isfinite(data.hip_rad).all()
    with pytest.raises(DataError, match=r"marker 'NOSE' \(head\) is missing; the file has .*--markers head=NAME"):
        read_c3d(path, markers={"head": "NOSE"})
    markers.pop("A:HEAD"), markers.pop("B:HEAD")
    with pytest.raises(DataError, match="no head or shoulder marker"):
        read_c3d(write_c3d(tmp_path / "nohead.c3d", markers=markers))


def test_gaps_are_filled_up_to_a_tenth_of_a_second_and_refused_beyond(tmp_path):
    markers, truth = posture()
    markers["LGTR"][:, 100:108] = np.nan  # 8 frames, 0.08 s
    markers["HEAD"][:, 200:204] = 0.0  # written as zeros by some systems
    recording = read_c3d(write_c3d(tmp_path / "short.c3d", markers=markers), body_mass=MASS)
    assert recording.filled == {"LGTR": 8, "HEAD": 4}
    np.testing.assert_allclose(recording.data.ankle_rad, truth["ankle_rad"], atol=1e-5)
    markers["LGTR"][:, 100:125] = np.nan  # 25 frames
    path = write_c3d(tmp_path / "long.c3d", markers=markers)
    with pytest.raises(DataError, match=r"marker 'LGTR' has a gap of frames 100-124 \(0.25 s\).*--frames"):
        read_c3d(path)
    later = read_c3d(path, frames=(130, 400))  # a range without it
    assert later.data.time_s.iloc[0] == pytest.approx(1.30)
    np.testing.assert_allclose(later.data.ankle_rad, truth["ankle_rad"][130:], atol=1e-5)
    markers["LGTR"][:, 100:125] = markers["RGTR"][:, 100:125]
    markers["RMAL"][:, :3] = np.nan
    with pytest.raises(DataError, match=r"'RMAL' is missing at the start .*frames 0-2.*--frames 3:400"):
        read_c3d(write_c3d(tmp_path / "edge.c3d", markers=markers))


def test_targets_from_a_marker_or_an_analog_channel(tmp_path):
    markers, truth = posture()
    t = np.arange(FRAMES) / RATE
    target_f = 0.12 + 0.1 * np.sin(2 * np.pi * 0.3 * t)
    markers["TARGET"] = truth["ankle"][:, None] + np.outer(truth["forward"], target_f) + np.outer(truth["vertical"],
                                                                                                  1.8 + 0 * t)
    analog = 1000 * 0.1 * np.sin(2 * np.pi * 0.3 * analog_time())  # mm, zero at mid-range
    path = write_c3d(tmp_path / "target.c3d", markers=markers, extra_analogs={"TGT": (analog, "mm"),
                                                                             "SYNC": (analog, "V")})
    np.testing.assert_allclose(read_c3d(path, target="TARGET").data.target_m, target_f, atol=1e-6)
    from_channel = read_c3d(path, target="TGT").data
    np.testing.assert_allclose(from_channel.target_m - from_channel.target_m.mean(), target_f - target_f.mean(),
                               atol=1e-5)
    assert from_channel.target_m.mean() == pytest.approx(from_channel.head_m.mean())
    with pytest.raises(DataError, match="'SYNC' is in 'V', not a length"):
        read_c3d(path, target="SYNC")
    with pytest.raises(DataError, match="'NOPE' is neither a marker"):
        read_c3d(path, target="NOPE")


def test_axes_and_facing_need_markers_or_a_choice(tmp_path):
    markers, _ = posture()
    for label in ("LHEE", "RHEE", "LTOE", "RTOE"):
        markers.pop(label)
    path = write_c3d(tmp_path / "nofeet.c3d", markers=markers)
    with pytest.raises(DataError, match="no heel or toe marker, so the facing direction is unknown"):
        read_c3d(path)
    assert read_c3d(path, forward="x").axes.forward == "x"
    with pytest.raises(DataError, match="forward = 'w': give one of x, -x, y, -y, z, -z"):
        read_c3d(path, forward="w")
    with pytest.raises(DataError, match="forward must be horizontal"):
        read_c3d(path, forward="z")


@pytest.mark.parametrize("scale, units", [(1e-3, "mm"), (1e3, "m"), (1e-2, "mm"), (25.4, "m")])
def test_markers_in_another_unit_than_the_file_declares_are_refused_with_the_reason(tmp_path, scale, units):
    # Metres labelled mm (the markers then span 1.5 mm), mm labelled metres (1.5 km), and the
    # factors of cm and inches: a standing person's ankle-to-head distance says the unit is wrong.
    markers, _ = posture()
    path = write_c3d(tmp_path / "units.c3d", markers={k: v * scale for k, v in markers.items()}, units=units)
    with pytest.raises(DataError, match=r"units\.c3d: the ankle and head markers are .* m apart .* the unit is "
                                        r"wrong .*POINT:UNITS"):
        read_c3d(path)
    assert read_c3d(write_c3d(tmp_path / "right.c3d", markers=markers, units=units)).axes.vertical == "z"


def test_load_rules_are_checked():
    with pytest.raises(DataError, match="fractions must lie"):
        LoadRules(plate_fraction=1.5)


def test_not_a_c3d_file(tmp_path):
    bad = tmp_path / "bad.c3d"
    bad.write_text("hello")
    with pytest.raises(DataError, match="not a readable C3D"):
        read_c3d(bad)
    with pytest.raises(DataError, match="no such file"):
        read_c3d(tmp_path / "absent.c3d")


def test_plates_alone_give_a_force_plate_recording_for_sway_measures(tmp_path):
    from dipfit.io.c3d import read_c3d_plates
    from dipfit.io.forceplate import sway_measures

    markers, truth = posture(facing="-x")
    force, cop, cop_f = standing_load(truth, side=0.03)
    cop = cop + np.outer(truth["lateral"], 0.01 * np.sin(2 * np.pi * 0.2 * analog_time()))  # and sideways
    centre = truth["ankle"] + 0.04 * truth["forward"] - truth["ankle"][2] * truth["vertical"]
    path = write_c3d(tmp_path / "plates.c3d", markers=markers, plates=[Plate(rectangle(centre, angle_deg=90), force,
                                                                             cop)], factor=FACTOR)
    recording = read_c3d_plates(path, forward="-x")
    ahead = truth["forward"] @ truth["ankle"]
    np.testing.assert_allclose(recording.cop - ahead, cop_f[::FACTOR], atol=1e-5)
    np.testing.assert_allclose(recording.cop_ml, truth["lateral"] @ cop[:, ::FACTOR], atol=1e-5)
    np.testing.assert_allclose(recording.fy, -(truth["vertical"] @ force)[::FACTOR], rtol=1e-4)  # pushes up
    expected = sway_measures(np.arange(FRAMES) / RATE, cop_f[::FACTOR], truth["lateral"] @ cop[:, ::FACTOR])
    assert recording.sway().ellipse_area_m2 == pytest.approx(expected.ellipse_area_m2, rel=1e-3)
    with pytest.raises(DataError, match="is not horizontal"):
        read_c3d_plates(path, forward="z")


def test_a_plate_with_damaged_corners_is_left_out_and_its_load_not_guessed(tmp_path):
    """As FP_Type1.c3d of ezc3d's test files, whose CORNERS of plates 2-4 hold values like 1e10:
    the plate is left out with a note; frames in which it carries load have no CoP."""
    markers, truth = posture()
    plates = feet_plates(truth)
    plates[1].stored_corners = plates[1].corners * np.array([[1.0], [3e10], [1.0]])
    recording = read_c3d(write_c3d(tmp_path / "damaged.c3d", markers=markers, plates=plates), body_mass=MASS)
    assert any("plate 2 left out" in note and "not a plate-sized rectangle" in note for note in recording.notes)
    assert any("plate 2 carries load" in note for note in recording.notes)
    assert recording.cop.invalid_frames == FRAMES  # the right foot's load cannot be placed
    plates[1].force = plates[1].force * 0.0  # nobody on the damaged plate: the left foot carries it all
    plates[0].force = standing_load(truth, side=0.12)[0]
    recording = read_c3d(write_c3d(tmp_path / "one.c3d", markers=markers, plates=plates), body_mass=MASS)
    assert recording.cop.invalid_frames == 0 and recording.cop.plates_used == (1,)


@pytest.mark.parametrize("cut", ["half", "last frame"])
def test_a_truncated_c3d_is_refused_not_read_short(tmp_path, cut):
    # ezc3d reads what is there and rewrites the header's count to it: before, a file cut to
    # half its bytes came in as a 1664-frame recording of a 3333-frame trial without a word.
    markers, _ = posture()
    path = write_c3d(tmp_path / "trial.c3d", markers=markers, plates=[], factor=FACTOR)
    whole = path.read_bytes()
    assert len(read_c3d(path).data) == FRAMES  # the file as written reads whole
    import struct

    points, analogs, _, _, _, scale, start = struct.unpack("<HHHHHfH", whole[2:18])  # header words 2-9
    frame_bytes = (4 * points + analogs) * (4 if scale < 0 else 2)  # float or integer samples
    data_end = 512 * (start - 1) + FRAMES * frame_bytes  # the file is padded to 512-byte blocks after it
    keep = len(whole) // 2 if cut == "half" else data_end - frame_bytes // 2
    path.write_bytes(whole[:keep])
    with pytest.raises(DataError, match=rf"header declares {FRAMES} frames but the file holds \d+: it is truncated"):
        read_c3d(path)


SCALE_CAUSE = r"the analog scale \(ANALOG:SCALE, ANALOG:GEN_SCALE\) or the force channels' ANALOG:UNITS"


def test_a_flipped_scale_sign_or_a_wrong_analog_scale_is_refused_with_the_reason(tmp_path):
    """The header's scale factor stored positive makes ezc3d read the float samples as 16-bit
    integers: before, read_c3d_plates gave 194 frames of garbage CoP (1451 kg estimated without a
    mass) with two notes and no error. A scale that puts thousands of newtons, or a few dozen, on
    the plates, or a mass 20 % off the plates' quiet-standing force, is refused too."""
    from dipfit.io.c3d import read_c3d_plates

    markers, truth = posture()
    path = write_c3d(tmp_path / "good.c3d", markers=markers, plates=feet_plates(truth), factor=FACTOR)
    good = path.read_bytes()
    flipped = bytearray(good)
    flipped[15] ^= 0x80  # the sign of the header's scale factor (words 7-8)
    bad = tmp_path / "flipped.c3d"
    bad.write_bytes(bytes(flipped))
    for mass in (MASS, None):
        with pytest.raises(DataError, match=r"flipped\.c3d: the plates' vertical force has a median of \d+ N in "
                                            r"the loaded frames \(plate \d \d+ N of it\), more than any person "
                                            r"weighs \(3000 N\): " + SCALE_CAUSE + r".*16-bit integers"):
            read_c3d_plates(bad, forward="x", body_mass=mass)
    for scale, mass, words in ((10.0, None, "more than any person weighs"),
                               (2.0, MASS, r"in quiet standing .* a median of 14\d\d N .* but the subject weighs 736 N "
                                           r"\(75 kg x 9.81 m/s\^2\), 10\d% off: the subject's mass"),
                               (1.0, 50.0, r"weighs 490 N \(50 kg .*, 5\d% off")):
        path.write_bytes(good)
        set_float_parameter(path, "ANALOG", "SCALE", scale)
        with pytest.raises(DataError, match=words):
            read_c3d(path, body_mass=mass)
    assert read_c3d(path, body_mass=75.0 * 1.15).cop.invalid_frames == 0  # 15 % off is within reach
    path.write_bytes(good)
    set_float_parameter(path, "ANALOG", "SCALE", 2.0)
    assert read_c3d(path).cop.weight_n == pytest.approx(2 * MASS * GRAVITY, rel=0.03)  # 150 kg is a person
    # a tenth of the weight on plates the subject steps on and off: no person weighs 74 N
    t = analog_time()
    on = np.clip((t - 0.5) / 0.3, 0, 1) * np.clip((3.5 - t) / 0.3, 0, 1)
    plates = feet_plates(truth)
    for plate in plates:
        plate.force = plate.force * on
    path = write_c3d(tmp_path / "tenth.c3d", markers=markers, plates=plates, factor=FACTOR)
    set_float_parameter(path, "ANALOG", "SCALE", 0.1)
    with pytest.raises(DataError, match=r"a median of 7\d N .* less than any person weighs \(200 N\)"):
        read_c3d(path)
    # moments a thousand times too large put the CoP off the plate in every loaded frame
    path = write_c3d(tmp_path / "moments.c3d", markers=markers, plates=feet_plates(truth), factor=FACTOR)
    set_float_parameter(path, "ANALOG", "SCALE", [1, 1, 1, 1e3, 1e3, 1e3, 1, 1, 1, 1, 1, 1])
    with pytest.raises(DataError, match=r"moments\.c3d: plate 1's CoP lies outside the plate in 400 of its 400 "
                                        r"loaded frames \(median \d+ mm from its centre, the plate 500 x 200 mm\): "
                                        r"its moment or CoP channels' ANALOG:UNITS"):
        read_c3d(path, body_mass=MASS)


#: Two plates one step apart, each loaded twice: the foot lands at 60 % of the weight in one
#: sample, rolls heel to toe, and leaves from 60 % in one sample.
CONTACTS = [(1, 0.30, 1.30), (2, 1.10, 2.10), (1, 1.90, 2.90), (2, 2.70, 3.70)]


def gait_plates(truth):
    t = analog_time()
    ahead, side, up = truth["forward"], truth["lateral"], truth["vertical"]
    centres = {1: truth["ankle"] + 0.30 * ahead + 0.10 * side, 2: truth["ankle"] + 0.85 * ahead - 0.10 * side}
    plates = []
    for k, centre in centres.items():
        centre = centre - (centre @ up) * up
        force, cop = np.zeros((3, t.size)), np.repeat(centre[:, None], t.size, axis=1)
        for plate, on, off in CONTACTS:
            inside = (t >= on) & (t < off) & (plate == k)
            s = (t[inside] - on) / (off - on)
            weight = (0.6 + 0.4 * np.clip(np.minimum(s, 1 - s) / 0.2, 0.0, 1.0)) * MASS * GRAVITY
            force[:, inside] = -np.outer(up, weight) + np.outer(ahead, 40 * (0.5 - s))
            cop[:, inside] = centre[:, None] + np.outer(ahead, -0.12 + 0.24 * s)
        plates.append(Plate(rectangle(centre, size=(0.5, 0.4)), force, cop))
    return plates


def loaded_cop(path, truth, unloaded=20.0):
    """ezc3d's instantaneous CoP at each frame: its plates' CoPs weighted by their vertical
    forces, each plate counted where it reads more than ``unloaded`` newtons."""
    weighted, load = 0.0, 0.0
    for cop, force in ezc3d_cop(path):
        vertical = np.abs(force.T @ truth["vertical"])
        use = vertical > unloaded
        weighted = weighted + np.where(use, np.nan_to_num(cop) * vertical, 0.0)
        load = load + np.where(use, vertical, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (truth["forward"] @ (weighted / load))[::FACTOR]


def near_a_stretch_end(seconds=0.02):
    """Frames within ``seconds`` of either end of a plate's loaded stretch, inside it."""
    t = np.arange(FRAMES) / RATE
    near = np.zeros(FRAMES, bool)
    for _, on, off in CONTACTS:
        near |= ((t >= on) & (t < on + seconds)) | ((t < off) & (t >= off - seconds))
    return near


def test_a_load_change_does_not_leak_into_the_neighbouring_frames(tmp_path):
    """Before, the low-pass spread each foot's landing and leaving over the filter's 100 ms: the
    frame at a toe-off (1 and 2 frames after it: the other plate alone) was 159 mm off ezc3d's
    instantaneous CoP. Filtered within each loaded stretch, every frame outside the first and
    last 20 ms of a stretch is within 5 mm of it (0.1 mm here)."""
    from dipfit.io.c3d import read_c3d_plates

    markers, truth = posture()
    path = write_c3d(tmp_path / "gait.c3d", markers=markers, plates=gait_plates(truth), factor=FACTOR)
    theirs = loaded_cop(path, truth)
    for mass in (MASS, None):
        recording = read_c3d_plates(path, forward="x", body_mass=mass)
        mine = recording.cop
        check = np.isfinite(mine) & ~near_a_stretch_end()
        assert check.sum() > 250
        assert np.max(np.abs(mine[check] - theirs[check])) < 5e-3
        assert np.max(np.abs(mine[check] - theirs[check])) < 2e-4
    t = np.arange(FRAMES) / RATE
    for _, _, off in CONTACTS[:3]:  # the frame at a toe-off has the other plate alone
        frame = int(round(off * RATE))
        assert abs(mine[frame] - theirs[frame]) < 2e-4, t[frame]


def test_a_plate_reading_zero_throughout_is_noted_and_an_unloaded_plate_gives_no_cop(tmp_path):
    """Before, a plate whose channels hold 0 in every sample (amplifier off) read without a word.
    A plate under 20 N (LoadRules.unloaded_n) never lends its CoP, whatever plate_fraction says."""
    from dipfit.io.c3d import read_c3d_plates

    markers, truth = posture()
    plates = gait_plates(truth)
    plates[1].force = plates[1].force * 0.0
    path = write_c3d(tmp_path / "dead.c3d", markers=markers, plates=plates, factor=FACTOR)
    with pytest.warns(DataWarning, match=r"dead\.c3d: plate 2 reads exactly 0 in every sample of its channels"):
        recording = read_c3d_plates(path, forward="x", body_mass=MASS)
    assert sum("plate 2 reads exactly 0" in note for note in recording.notes) == 1
    assert all("\n" not in note for note in recording.notes)
    # a light touch (15 N, far forward) on plate 2 while plate 1 carries the subject
    t = analog_time()
    plates = gait_plates(truth)
    touch = (t > 0.5) & (t < 1.0)
    plates[1].force[:, touch] = -np.outer(truth["vertical"], 15.0 + 0 * t[touch])
    plates[1].cop[:, touch] = plates[1].corners.mean(axis=1)[:, None] + np.outer(truth["forward"], 0.2 + 0 * t[touch])
    path = write_c3d(tmp_path / "touch.c3d", markers=markers, plates=plates, factor=FACTOR)
    light = LoadRules(plate_fraction=0.01)  # 7 N: the 20 N floor decides
    mine = read_c3d_plates(path, forward="x", body_mass=MASS, rules=light).cop
    plate_one = (truth["forward"] @ ezc3d_cop(path)[0][0])[::FACTOR]
    frames = touch[::FACTOR] & ~near_a_stretch_end()
    assert np.max(np.abs(mine[frames] - plate_one[frames])) < 2e-4
