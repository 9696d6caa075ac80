"""Writes the synthetic files of this folder in OpenSim's layouts (README.md): run from here."""

from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
LEGS, TRUNK, SWAY_HZ = 0.90, 0.75, 1.0  # m, m, Hz: legs and trunk, the sway and the target


def posture(n: int, rate: float) -> dict:
    """Markers [mm] of a subject swaying at SWAY_HZ (x forward, y up, z right) and a target marker
    30 cm above the head point, moving with it."""
    t = np.arange(n) / rate
    a = 0.04 + 0.03 * np.sin(2 * np.pi * SWAY_HZ * t)
    h = 0.05 - 0.12 * np.sin(2 * np.pi * SWAY_HZ * t + 0.4)
    z = 0 * t

    def pt(f, v, side):
        return np.stack([350.0 + f, 80.0 + v, side + z])

    hf, hv = 1000 * LEGS * np.sin(a), 1000 * LEGS * np.cos(a)
    ff, fv = hf + 1000 * TRUNK * np.sin(a + h), hv + 1000 * TRUNK * np.cos(a + h)
    return {"R.Ankle": pt(z, z, 50), "L.Ankle": pt(z, z, -50), "R.GTR": pt(hf, hv, 90), "L.GTR": pt(hf, hv, -90),
            "R.Front.Head": pt(ff + 80, fv, 60), "L.Front.Head": pt(ff + 80, fv, -60),
            "R.Back.Head": pt(ff - 80, fv, 60), "L.Back.Head": pt(ff - 80, fv, -60),
            "R.Heel": pt(z - 70, z - 60, 60), "L.Heel": pt(z - 70, z - 60, -60),
            "R.Toe": pt(z + 150, z - 60, 80), "L.Toe": pt(z + 150, z - 60, -80), "Target": pt(ff, fv + 300, z)}


def trc(name, rate, n, rows, time_format, values_line, first_line, value_format):
    markers = posture(n, rate)
    names = list(markers)
    lines = [first_line.format(name=name),
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             values_line.format(n=n, m=len(names)),
             "Frame#\tTime\t" + "\t\t\t".join(names),
             "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(len(names))), ""]
    for f in range(rows):
        lines.append("\t".join([str(f + 1), time_format(f / rate)]
                               + [format(v, value_format) for label in names for v in markers[label][:, f]]))
    (HERE / name).write_text("\n".join(lines) + "\n")


# Gait2354 (Pipelines/Gait2354_Simbody/subject01_walk1.trc): single tabs, counts right-aligned in
# 10 characters, 60 Hz, times rounded to 1 ms and printed "%.6f".
GAIT2354 = "60.00\t60.00\t{n:>10}\t{m}\tmm\t60.00\t1\t{n:>10}"
trc("gait2354_layout_60hz.trc", 60.0, 180, 180, lambda t: f"{round(t, 3):.6f}", GAIT2354,
    "PathFileType\t4\t(X/Y/Z)\t{name}", ".6f")
# Rajagopal (Pipelines/Rajagopal/ExpData/static_walk_2.trc): "PathFileType  4", the header's values
# right-aligned and separated by two tabs, times "%.5f", coordinates "%.3f".
RAJAGOPAL = "  100.0\t\t  100.0\t\t{n:>7}\t\t{m:>6}\t\t mm\t  100.0\t      1\t{n:>7}"
trc("rajagopal_layout_100hz.trc", 100.0, 300, 300, lambda t: f"{t:.5f}", RAJAGOPAL,
    "PathFileType  4\t(X/Y/Z) C:\\data\\{name}", ".3f")
# Gait2354's layout declaring 300 frames, with 149 rows.
trc("cut_short.trc", 60.0, 300, 149, lambda t: f"{round(t, 3):.6f}", GAIT2354, "PathFileType\t4\t(X/Y/Z)\t{name}",
    ".6f")
# The header of an IK result (Gait10dof18musc OutputReference/IK/subject01_walk_IK.mot) declaring
# nRows=73, with 20 rows.
columns = ["time", "pelvis_tilt", "hip_flexion_r", "knee_angle_r", "ankle_angle_r", "lumbar_extension"]
lines = ["Coordinates", "version=1", "nRows=73", f"nColumns={len(columns)}", "inDegrees=yes", "",
         "Units are S.I. units (second, meters, Newtons, ...)", "Angles are in degrees.", "", "endheader",
         "\t".join(columns)]
for k in range(20):
    t = k / 60
    lines.append("\t".join(f"{v:16.8f}" for v in (t, -2.0, 3 + np.sin(t), 1.0, 4 + 0.5 * np.sin(t), 1.0)))
(HERE / "cut_short.mot").write_text("\n".join(lines) + "\n")
