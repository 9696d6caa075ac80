"""Synthetic C3D files written by ezc3d for the tests: markers, and force plates of types 1-4.

A plate is described by what happens on it (the force the feet exert, in laboratory axes, and
the CoP on its surface) and how it is installed (corners, ORIGIN, type, units); the analog
channels are what such a plate would record:

- in plate axes (x = corner 1 - corner 2, y = corner 1 - corner 4, z = x cross y, the C3D
  convention), F_p = R^T F and the CoP from the surface centre c_p = R^T (CoP - centre);
- the moment about the surface centre is c_p x F_p (no free moment), about the transducer
  M_O = M_C - r x F_p, r from the centre to the transducer: ORIGIN when its z is positive, minus
  ORIGIN otherwise (the reading ezc3d uses);
- type 1 records F_p, c_p and Tz = 0; type 2 F_p, M_O; type 4 C^-1 (F_p, M_O); type 3 the
  eight Kistler channels with the smallest norm giving F_p and M_O (about the sensors' plane).

Nothing here is dipfit code: the tests compare dipfit's reading of these files with ezc3d's own
``extract_forceplat_data`` result and with the CoP the file was made from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ezc3d = __import__("ezc3d")
core = ezc3d.ezc3d

UNIT = {"mm": 1e-3, "m": 1.0}
MOMENT = {"Nmm": 1e-3, "Nm": 1.0}


@dataclass
class Plate:
    """A plate and what happens on it; every length in metres, laboratory coordinates."""

    corners: np.ndarray  # (3, 4)
    force: np.ndarray  # (3, samples): force of the feet on the plate [N]
    cop: np.ndarray  # (3, samples): where it acts [m]
    kind: int = 2
    origin: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.04]))  # ORIGIN as stored [m]
    moment_unit: str = "Nmm"
    cal: np.ndarray | None = None  # type 4
    cop_poly: np.ndarray | None = None  # type 3, 12 values
    offset: np.ndarray | None = None  # added to each channel (the plate's unloaded reading)
    stored_corners: np.ndarray | None = None  # written to CORNERS instead of the true corners (damaged files)

    @property
    def rotation(self):
        x = self.corners[:, 0] - self.corners[:, 1]
        y = self.corners[:, 0] - self.corners[:, 3]
        z = np.cross(x, y)
        y = np.cross(z, x)
        return np.stack([v / np.linalg.norm(v) for v in (x, y, z)], axis=1)

    def channels(self, length_unit: str) -> tuple[np.ndarray, list[str]]:
        """Analog channels (rows) in the file's units and their ANALOG:UNITS."""
        rot = self.rotation
        centre = self.corners.mean(axis=1)
        force = rot.T @ self.force
        local = rot.T @ (self.cop - centre[:, None])
        local[2] = 0.0
        moment_centre = np.cross(local, force, axis=0)
        if self.kind == 1:
            tz = np.zeros(force.shape[1])
            rows = np.vstack([force, local[:2] / UNIT[length_unit], tz / MOMENT[self.moment_unit]])
            units = ["N", "N", "N", length_unit, length_unit, self.moment_unit]
        elif self.kind == 3:
            a, b, az0 = self.origin
            moment = moment_centre - np.cross(force, np.array([0.0, 0.0, az0])[:, None], axis=0)
            # rows: Fx, Fy, Fz, Mx, My, Mz as functions of fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4
            combine = np.array([
                [1, 1, 0, 0, 0, 0, 0, 0], [0, 0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 1, 1, 1],
                [0, 0, 0, 0, b, b, -b, -b], [0, 0, 0, 0, -a, a, a, -a], [-b, b, a, -a, 0, 0, 0, 0]], float)
            rows = np.linalg.pinv(combine) @ np.vstack([force, moment])
            units = ["N"] * 8
        else:
            r = self.origin if self.origin[2] > 0 else -self.origin
            moment = moment_centre - np.cross(r[:, None], force, axis=0)
            if self.kind == 4:
                # the calibrated outputs are in N and N x (point unit)
                rows = np.linalg.solve(self.cal, np.vstack([force, moment / UNIT[length_unit]]))
                units = ["V"] * 6
            else:
                rows = np.vstack([force, moment / MOMENT[self.moment_unit]])
                units = ["N", "N", "N"] + [self.moment_unit] * 3
        if self.offset is not None:
            rows = rows + np.asarray(self.offset, float)[:, None]
        return rows, units


def rectangle(centre, size=(0.6, 0.4), *, angle_deg=0.0, up="z"):
    """Corners of a plate with its x axis at ``angle_deg`` from the lab's first horizontal axis,
    its z axis pointing down (corners clockwise seen from above, as AMTI and Kistler plates)."""
    hx, hy = size[0] / 2, size[1] / 2
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]).T  # corner 1 in +x +y
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    # plate y mirrored so that x cross y points down
    horizontal = np.array([[c, s], [s, -c]]) @ local
    corners = np.zeros((3, 4))
    if up == "z":
        corners[0], corners[1], corners[2] = horizontal[0], horizontal[1], 0.0
    else:  # y up: the horizontal axes are z and x (so that x cross y points down again)
        corners[2], corners[0], corners[1] = horizontal[0], horizontal[1], 0.0
    return corners + np.asarray(centre, float)[:, None]


def _set(c3d, group, name, value, kind):
    if group not in c3d["parameters"]:
        c3d["parameters"]._storage[group] = {"__METADATA__": {"DESCRIPTION": "", "IS_LOCKED": False}}
    c3d["parameters"][group][name] = {"type": kind, "description": "", "is_locked": False, "value": value}


def write_c3d(path, *, markers: dict, rate: float = 100.0, factor: int = 10, plates=(), units: str = "mm",
              extra_labels=(), extra_analogs: dict | None = None):
    """Write markers ({label: (3, n) m}) and plates (:class:`Plate`, ``factor`` analog samples a
    frame) with ezc3d; ``extra_labels`` are appended to POINT:LABELS without data;
    ``extra_analogs`` maps a channel label to (samples, unit)."""
    labels = list(markers)
    n = next(iter(markers.values())).shape[1]
    points = np.ones((4, len(labels), n))
    for k, label in enumerate(labels):
        points[:3, k] = markers[label] / UNIT[units]
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c3d["data"]["points"] = points
    rows, analog_labels, analog_units, channel_table, types = [], [], [], [], []
    for k, plate in enumerate(plates):
        values, plate_units = plate.channels(units)
        channel_table.append(np.arange(len(rows), len(rows) + len(values)) + 1)
        rows += list(values)
        analog_labels += [f"FP{k + 1}_{j + 1}" for j in range(len(values))]
        analog_units += plate_units
        types.append(plate.kind)
    for label, (samples, unit) in (extra_analogs or {}).items():
        rows.append(samples)
        analog_labels.append(label)
        analog_units.append(unit)
    if rows:
        c3d["parameters"]["ANALOG"]["RATE"]["value"] = [rate * factor]
        c3d["parameters"]["ANALOG"]["LABELS"]["value"] = analog_labels
        c3d["parameters"]["ANALOG"]["UNITS"]["value"] = analog_units
        c3d["data"]["analogs"] = np.array(rows)[None]
    if plates:
        width = max(len(t) for t in channel_table)
        channel = np.zeros((width, len(plates)), int)
        for k, t in enumerate(channel_table):
            channel[: len(t), k] = t
        _set(c3d, "FORCE_PLATFORM", "USED", np.array([len(plates)]), core.INT)
        _set(c3d, "FORCE_PLATFORM", "TYPE", np.array(types), core.INT)
        _set(c3d, "FORCE_PLATFORM", "CHANNEL", channel, core.INT)
        stored = [p.corners if p.stored_corners is None else p.stored_corners for p in plates]
        _set(c3d, "FORCE_PLATFORM", "CORNERS", np.stack([c / UNIT[units] for c in stored], axis=2), core.FLOAT)
        _set(c3d, "FORCE_PLATFORM", "ORIGIN", np.stack([p.origin / UNIT[units] for p in plates], axis=1),
             core.FLOAT)
        if any(p.cal is not None for p in plates):
            cal = np.stack([p.cal if p.cal is not None else np.zeros((6, 6)) for p in plates], axis=2)
            _set(c3d, "FORCE_PLATFORM", "CAL_MATRIX", cal, core.FLOAT)
        if any(p.cop_poly is not None for p in plates):
            poly = np.stack([p.cop_poly if p.cop_poly is not None else np.zeros(12) for p in plates], axis=1)
            _set(c3d, "FORCE_PLATFORM", "FPCOPPOLY", poly, core.FLOAT)
    c3d.write(str(path))
    if extra_labels:
        swig = core.c3d(str(path))
        parameter = core.Parameter("LABELS")
        parameter.set(core.VecString(labels + list(extra_labels)))
        swig.parameter("POINT", parameter)
        swig.write(str(path))
    return path


def ezc3d_cop(path, *, weights=True):
    """ezc3d's own platform result: per plate (CoP [m], force [N]) at the analog rate, converted
    to metres from its ``unit_position``."""
    result = ezc3d.c3d(str(path), extract_forceplat_data=True)
    out = []
    for platform in result["data"]["platform"]:
        scale = UNIT[platform["unit_position"]]
        out.append((platform["center_of_pressure"] * scale, platform["force"]))
    return out


def set_float_parameter(path, group, name, values):
    """Overwrite a float parameter's values in place in a written file, bytes and all (ezc3d's
    writer would rescale the data to match): ``values`` a number for every entry or a list."""
    import struct

    data = bytearray(open(path, "rb").read())
    pos = (data[0] - 1) * 512 + 4
    groups, params = {}, []
    while True:
        size, ident = struct.unpack("bb", data[pos: pos + 2])
        if size == 0:
            break
        label = data[pos + 2: pos + 2 + abs(size)].decode()
        link = pos + 2 + abs(size)
        step = struct.unpack("<h", data[link: link + 2])[0]
        if ident < 0:
            groups[-ident] = label
        else:
            kind, dims = struct.unpack("bB", data[link + 2: link + 4])
            shape = list(data[link + 4: link + 4 + dims])
            params.append((ident, label, kind, int(np.prod(shape)) if shape else 1, link + 4 + dims))
        if step == 0:
            break
        pos = link + step
    found = [p for p in params if groups.get(p[0]) == group and p[1] == name and p[2] == 4]
    if not found:
        raise KeyError(f"{group}:{name} is not a float parameter of {path}")
    _, _, _, count, start = found[0]
    values = np.broadcast_to(np.asarray(values, float), (count,))
    data[start: start + 4 * count] = struct.pack(f"<{count}f", *values)
    open(path, "wb").write(data)
    return path
