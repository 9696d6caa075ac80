"""OpenSim exports: .trc markers (through the C3D marker code) and .mot joint angles.

The .mot tests build a posture by forward kinematics (shank, thigh and trunk leaning by known
amounts, Winter's segment proportions) and write the OpenSim coordinates that describe it by the
models' conventions (dorsiflexion, knee flexion, hip flexion, lumbar extension positive); dipfit
must give back the posture's own legs and trunk angles, measured on the points.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dipfit.anthropometrics import HEIGHT_FRACTIONS
from dipfit.io import DataError
from dipfit.io.opensim import read_mot, read_trc
from test_c3d import posture

RATE = 100.0


def write_trc(path, markers: dict, *, rate=RATE, units="mm", drop=()):
    """OpenSim's .trc layout; ``drop`` lists (label, frame) samples left empty."""
    names = list(markers)
    n = next(iter(markers.values())).shape[1]
    scale = {"mm": 1000.0, "m": 1.0}[units]
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:g}\t{rate:g}\t{n}\t{len(names)}\t{units}\t{rate:g}\t1\t{n}",
             "Frame#\tTime\t" + "\t\t\t".join(names),
             "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(len(names))), ""]
    for frame in range(n):
        fields = [str(frame + 1), f"{frame / rate:.5f}"]
        for name in names:
            if (name, frame) in drop:
                fields += ["", "", ""]
            else:
                fields += [f"{v * scale:.6f}" for v in markers[name][:, frame]]
        lines.append("\t".join(fields))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_pds_static_trial_as_a_trc_file(pds, tmp_path):
    """Real markers (PDS subject 13, static standing; Y up, facing +X): the facing direction and
    the vertical are found, and the angles equal a direct computation on the table."""
    table = pd.read_csv(pds("PDS13static.txt"), sep="\t")
    labels = sorted({c.rsplit("_", 1)[0] for c in table.columns if c != "Time"})
    markers = {label: table[[f"{label}_X", f"{label}_Y", f"{label}_Z"]].to_numpy().T for label in labels}
    recording = read_trc(write_trc(tmp_path / "static.trc", markers, units="m"))
    assert (recording.axes.forward, recording.axes.vertical) == ("x", "y")
    assert recording.markers["ankle"] == ("L.Ankle", "R.Ankle")

    def mean(*names):
        return sum(table[[f"{n}_X", f"{n}_Y"]].to_numpy() for n in names) / len(names)

    ankle, hip = mean("L.Ankle", "R.Ankle"), mean("L.GTR", "R.GTR")
    head = mean("L.Front.Head", "R.Front.Head", "L.Back.Head", "R.Back.Head")
    legs = np.arctan2(hip[:, 0] - ankle[:, 0], hip[:, 1] - ankle[:, 1])
    trunk = np.arctan2(head[:, 0] - hip[:, 0], head[:, 1] - hip[:, 1])
    np.testing.assert_allclose(recording.data.ankle_rad, legs, atol=1e-6)
    np.testing.assert_allclose(recording.data.hip_rad, trunk - legs, atol=1e-6)
    # Standing still: the legs lean forward 3.4-5.6 deg (lateral malleolus to trochanter), steadily.
    assert 2.0 < np.degrees(recording.data.ankle_rad.mean()) < 7.0
    assert np.degrees(recording.data.ankle_rad.std()) < 0.5


def test_trc_and_c3d_give_the_same_angles(tmp_path):
    from c3d_synth import write_c3d
    from dipfit.io.c3d import read_c3d

    markers, truth = posture(facing="-x")
    markers["TARGET"] = markers["HEAD"] + np.array([[-0.3], [0.0], [0.0]])
    trc = read_trc(write_trc(tmp_path / "a.trc", markers, drop={("HEAD", 50), ("HEAD", 51)}), target="TARGET")
    c3d = read_c3d(write_c3d(tmp_path / "a.c3d", markers=markers), target="TARGET")
    assert trc.axes.forward == c3d.axes.forward == "-x"
    assert trc.filled == {"HEAD": 2}
    for column in ("ankle_rad", "hip_rad", "head_m", "target_m"):
        np.testing.assert_allclose(trc.data[column], c3d.data[column], atol=1e-5)
    np.testing.assert_allclose(trc.data.ankle_rad, truth["ankle_rad"], atol=1e-5)


def write_mot(path, columns: dict, *, degrees=True, header_extra=""):
    n = len(columns["time"])
    lines = [path.stem, "version=1", f"nRows={n}", f"nColumns={len(columns)}"]
    lines += [f"inDegrees={'yes' if degrees else 'no'}"] if degrees is not None else []
    lines += [header_extra, "endheader", "\t".join(columns)] if header_extra else ["endheader", "\t".join(columns)]
    rows = np.column_stack(list(columns.values()))
    lines += ["\t".join(f"{v:.8f}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


SHANK = HEIGHT_FRACTIONS["knee"] - HEIGHT_FRACTIONS["ankle"]
THIGH = HEIGHT_FRACTIONS["greater_trochanter"] - HEIGHT_FRACTIONS["knee"]


def chain(shank_lean, knee_flexion, hip_flexion, lumbar=0.0):
    """Points of the posture (x forward, y up, ankle at 0) and the DIP's angles measured on them."""
    thigh_lean = shank_lean - knee_flexion
    trunk_lean = thigh_lean + hip_flexion - lumbar
    knee = np.stack([SHANK * np.sin(shank_lean), SHANK * np.cos(shank_lean)])
    hip = knee + np.stack([THIGH * np.sin(thigh_lean), THIGH * np.cos(thigh_lean)])
    head = hip + 0.47 * np.stack([np.sin(trunk_lean), np.cos(trunk_lean)])
    legs = np.arctan2(hip[0], hip[1])
    return legs, np.arctan2(head[0] - hip[0], head[1] - hip[1]) - legs, hip


def test_a_forward_lean_is_positive_and_the_chain_is_followed(tmp_path):
    t = np.arange(0, 8, 1 / RATE)
    dorsiflexion = np.radians(4 + 2 * np.sin(2 * np.pi * 0.3 * t))
    knee = np.radians(2 + 1.5 * np.sin(2 * np.pi * 0.3 * t + 1))
    hip = np.radians(-3 + 8 * np.sin(2 * np.pi * 0.3 * t + 2))
    lumbar = np.radians(2 + 2 * np.sin(2 * np.pi * 0.3 * t))
    legs, trunk, hip_point = chain(dorsiflexion, knee, hip, lumbar)
    assert np.all(hip_point[0] > 0)  # dorsiflexion over a flat foot puts the hip in front of the ankle
    columns = {"time": t}
    for s, offset in (("r", 0.5), ("l", -0.5)):  # the two sides differ; their mean is the posture
        columns.update({f"ankle_angle_{s}": np.degrees(dorsiflexion) + offset, f"knee_angle_{s}": np.degrees(knee),
                        f"hip_flexion_{s}": np.degrees(hip) - offset})
    columns["lumbar_extension"] = np.degrees(lumbar)
    recording = read_mot(write_mot(tmp_path / "ik.mot", columns))
    np.testing.assert_allclose(recording.data.ankle_rad, legs, atol=1e-4)
    np.testing.assert_allclose(recording.data.hip_rad, trunk, atol=1e-4)
    assert (recording.data.ankle_rad > 0).all()
    assert recording.markers["ankle"] == ("ankle_angle_r", "ankle_angle_l")
    # knees locked: the DIP angles are the ankle angle and hip flexion minus lumbar extension
    locked = dict(columns, knee_angle_r=0 * t, knee_angle_l=0 * t)
    straight = read_mot(write_mot(tmp_path / "locked.sto", locked, degrees=True), side="r")
    np.testing.assert_allclose(straight.data.ankle_rad, dorsiflexion + np.radians(0.5), atol=1e-7)
    np.testing.assert_allclose(straight.data.hip_rad, hip - np.radians(0.5) - lumbar, atol=1e-7)


def test_knees_far_from_locked_and_their_sign(tmp_path):
    t = np.arange(0, 4, 1 / RATE)
    base = {"time": t, "ankle_angle_r": 3 + 0 * t, "hip_flexion_r": 5 + 0 * t}
    bent = read_mot(write_mot(tmp_path / "bent.mot", dict(base, knee_angle_r=15 + 0 * t)))
    assert "the knee flexes to 15 deg" in bent.notes[0]
    with pytest.raises(DataError, match=r"knee flexes to 30 deg.*locked knees"):
        read_mot(write_mot(tmp_path / "squat.mot", dict(base, knee_angle_r=30 + 0 * t)))
    gait2392 = write_mot(tmp_path / "gait2392.mot", dict(base, knee_angle_r=-8 + 0 * t))
    with pytest.raises(DataError, match=r"8 deg of hyperextension.*--knee-flexion-sign -1"):
        read_mot(gait2392)
    legs, _, _ = chain(np.radians(3.0), np.radians(8.0), 0.0)
    np.testing.assert_allclose(read_mot(gait2392, knee_flexion_sign=-1).data.ankle_rad, legs, atol=1e-7)


def test_bad_mot_files(tmp_path):
    t = np.arange(0, 2, 1 / RATE)
    columns = {"time": t, "ankle_angle_r": 0.05 + 0 * t, "knee_angle_r": 0 * t, "hip_flexion_r": 0.1 + 0 * t}
    with pytest.raises(DataError, match="no inDegrees=yes or inDegrees=no"):
        read_mot(write_mot(tmp_path / "a.mot", columns, degrees=None))
    radians = read_mot(write_mot(tmp_path / "b.mot", columns, degrees=False))
    np.testing.assert_allclose(radians.data.ankle_rad, 0.05, atol=1e-9)
    with pytest.raises(DataError, match="no ankle_angle_l column"):
        read_mot(tmp_path / "b.mot", side="l")
    (tmp_path / "c.mot").write_text("no header here\n1 2 3\n")
    with pytest.raises(DataError, match="no 'endheader' line"):
        read_mot(tmp_path / "c.mot")
    with pytest.raises(DataError, match=r"not an OpenSim \.trc file"):
        read_trc(tmp_path / "c.mot")
    cut = (tmp_path / "b.mot").read_text().splitlines()
    cut[-1] = cut[-1].rsplit("\t", 1)[0]  # the last row cut short (a copy that stopped)
    (tmp_path / "d.mot").write_text("\n".join(cut) + "\n")
    with pytest.raises(DataError, match=rf"d\.mot: data row {len(t)} has 3 values, the header row names 4 columns"):
        read_mot(tmp_path / "d.mot")


OPENSIM_DATA = Path(__file__).parent / "data" / "opensim"
#: The excerpt of opensim-models' Gait10dof18musc static trial has no GTR or head markers of
#: dipfit's lists: its lateral malleoli, the pelvis markers' mean and the temples stand for them.
GAIT10DOF_MARKERS = {"ankle": ("L.Ankle.Lat", "R.Ankle.Lat"), "hip": ("L.ASIS", "R.ASIS", "V.Sacral"),
                     "head": ("L.Temple", "R.Temple")}


def test_opensim_example_trc_with_times_printed_to_the_millisecond():
    """OpenSim's own example (60 Hz, times to 1 ms: steps of 16 and 17 ms) is read, and its times
    are set to t0 + k / DataRate."""
    path = OPENSIM_DATA / "gait10dof18musc_subject01_static_excerpt.trc"
    raw = np.loadtxt(path, skiprows=6, usecols=1)
    assert set(np.round(np.diff(raw), 6)) == {0.016, 0.017}
    recording = read_trc(path, markers=GAIT10DOF_MARKERS)
    assert recording.rate_hz == 60.0 and len(recording.data) == 120
    np.testing.assert_allclose(recording.data.time_s, np.arange(120) / 60.0, atol=1e-12)
    assert (recording.axes.forward, recording.axes.vertical) == ("x", "y")
    # standing still: legs leaning forward a few degrees, steadily
    assert 2.0 < np.degrees(recording.data.ankle_rad.mean()) < 10.0
    assert np.degrees(recording.data.ankle_rad.std()) < 0.5


@pytest.mark.parametrize(("name", "rate"), [("gait2354_layout_60hz.trc", 60.0), ("rajagopal_layout_100hz.trc", 100.0)])
def test_trc_in_opensim_layouts(name, rate):
    """Gait2354's layout (ms times at 60 Hz) and Rajagopal's (header values between two tabs)
    give back the posture written."""
    recording = read_trc(OPENSIM_DATA / name)
    assert recording.rate_hz == rate
    t = recording.data.time_s.to_numpy()
    np.testing.assert_allclose(t, np.arange(t.size) / rate, atol=1e-12)
    np.testing.assert_allclose(recording.data.ankle_rad, 0.04 + 0.03 * np.sin(2 * np.pi * 1.0 * t), atol=2e-5)
    np.testing.assert_allclose(recording.data.hip_rad, 0.05 - 0.12 * np.sin(2 * np.pi * 1.0 * t + 0.4), atol=2e-5)


def test_trc_times_off_the_grid_beyond_their_digits(tmp_path):
    lines = (OPENSIM_DATA / "gait2354_layout_60hz.trc").read_text().splitlines()
    fields = lines[6 + 40].split("\t")
    fields[1] = "0.670000"  # frame 41 belongs at 0.667 s: 3 ms off, beyond 1 ms rounding
    lines[6 + 40] = "\t".join(fields)
    (tmp_path / "jitter.trc").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"jitter\.trc: the Time column is off 1/DataRate .* at frame 41"):
        read_trc(tmp_path / "jitter.trc")


def test_opensim_files_cut_short_are_refused():
    with pytest.raises(DataError, match=r"cut_short\.trc: the header declares NumFrames = 300 but the file holds "
                                        r"149 rows of data: it is cut short; copy it again"):
        read_trc(OPENSIM_DATA / "cut_short.trc")
    with pytest.raises(DataError, match=r"cut_short\.mot: the header declares nRows = 73 but the file holds 20 rows "
                                        r"of data: it is cut short; copy it again"):
        read_mot(OPENSIM_DATA / "cut_short.mot")
