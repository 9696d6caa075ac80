"""Markers to sagittal angles: labels, gaps, the laboratory's axes and the subject's facing.

Shared by the C3D reader ([`dipfit.io.c3d`][dipfit.io.c3d]) and OpenSim's ``.trc`` marker files
([`dipfit.io.opensim`][dipfit.io.opensim]). Positions come in as ``(3, frames)`` arrays in metres, in the
laboratory's axes.

**Roles.** dipfit needs an ``ankle`` marker (lateral malleolus), a ``hip`` marker (greater
trochanter) and a ``head`` or, failing that, a ``shoulder`` marker; ``heel`` and ``toe`` markers
tell which way the subject faces. ``ROLE_LABELS`` lists the labels of common marker sets
(Vicon Plug-in Gait, Qualisys sports set, the PDS data set, BTS, dipfit's own); where a set has
a left and a right marker, the role is their mean (the mid-sagittal plane). Any role can be
mapped to one label or several (averaged).

**Axes.** ``forward`` and ``vertical`` are signed laboratory axes: ``x, -x, y, -y, z, -z``.
Left unset, the vertical is the axis nearest the body's long axis (ankle to head) and the
forward axis the horizontal axis nearest the feet's heel-to-toe direction; both are refused, with
the angle found, when no axis lies within ``AXIS_TOLERANCE_DEG`` of them. A given axis is
checked against the same markers, so a subject facing -x with ``forward="x"`` is an error, not
an ankle angle of the wrong sign.

**Angles** (docs/model.md, "Frames and signs"): with f and v the positions along forward and
vertical, theta_ankle = atan2(f_hip - f_ankle, v_hip - v_ankle) (legs from the vertical,
positive forward) and theta_hip = atan2(f_top - f_hip, v_top - v_hip) - theta_ankle (trunk
relative to the legs, positive when it flexes forward), "top" the head marker or the shoulder.

**Gaps** (missing samples: NaN, or all three coordinates exactly 0, which some systems write
instead) up to ``MAX_GAP_S`` are filled by a cubic spline through the marker's recorded
samples and counted; longer gaps, and gaps at either end of the recording (a spline would
extrapolate), are refused with their frame range so that a range of frames without them can be
chosen.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dipfit.errors import DataError

__all__ = [
    "AXES",
    "AXIS_TOLERANCE_DEG",
    "BODY_AXIS_RANGE_M",
    "MAX_GAP_S",
    "ROLE_LABELS",
    "LabAxes",
    "MarkerAngles",
    "angles_from_markers",
    "axis_vector",
    "detect_axes",
    "fill_gaps",
    "find_label",
    "resolve_roles",
    "sagittal_angles",
]

#: Signed laboratory axes accepted for ``forward`` and ``vertical``.
AXES = {
    "x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}
#: An axis is taken from the markers only if it lies within this angle of the direction they
#: give [deg]. Toe-out of one foot is 5-15 deg in standing (both feet averaged cancel it); 30 deg
#: is halfway between two laboratory axes' bisector (45 deg) and that.
AXIS_TOLERANCE_DEG = 30.0
#: Longest gap filled by a cubic spline [s]. Quiet-standing sway has almost all of its power
#: below 2 Hz (Prieto et al. 1996, IEEE Trans Biomed Eng 43:956); over 0.1 s a spline through
#: the neighbouring samples follows it to well under a millimetre.
MAX_GAP_S = 0.1
#: Heel-to-toe horizontal distances below this [m] are too short to tell the facing direction.
MIN_FOOT_LENGTH_M = 0.03
#: The ankle-to-head (or shoulder) distance of a standing person [m]: about 0.85 (0.78) of the
#: stature (Winter 2009, Fig. 4.1), 0.6-2.1 m for statures of 0.8-2.5 m. Outside this wider range
#: the file's length unit is wrong (a factor of 10, 25.4 or 1000): its markers are not read.
BODY_AXIS_RANGE_M = (0.3, 3.0)

#: Labels looked for, role by role, in this order; a tuple is one marker set's left and right
#: markers (their mean is used, or the one present). Matching ignores case and any
#: ``Subject:`` prefix.
ROLE_LABELS: dict[str, tuple[tuple[str, ...], ...]] = {
    "ankle": (("LMAL", "RMAL"), ("LANK", "RANK"), ("L_FAL", "R_FAL"), ("L.Ankle", "R.Ankle"),
              ("l mall", "r mall"), ("LLM", "RLM"), ("ANKLE",)),
    "hip": (("GTR",), ("LGTR", "RGTR"), ("L_FTC", "R_FTC"), ("L.GTR", "R.GTR"), ("LGT", "RGT"),
            ("LTRO", "RTRO"), ("HIP",)),
    "head": (("HEAD",), ("LFHD", "RFHD", "LBHD", "RBHD"), ("L_HDF", "R_HDF", "L_HDB", "R_HDB"),
             ("L.Front.Head", "R.Front.Head", "L.Back.Head", "R.Back.Head"), ("VERTEX",)),
    "shoulder": (("SHO",), ("LSHO", "RSHO"), ("L_SAJ", "R_SAJ"), ("L.Shoulder", "R.Shoulder"),
                 ("l should", "r should"), ("LACR", "RACR")),
    "heel": (("LHEE", "RHEE"), ("L_FCC", "R_FCC"), ("L.Heel", "R.Heel"), ("l heel", "r heel"),
             ("LCAL", "RCAL"), ("HEEL",)),
    "toe": (("LTOE", "RTOE"), ("L_FM2", "R_FM2"), ("L.MT2", "R.MT2"), ("L_FM1", "R_FM1", "L_FM5", "R_FM5"),
            ("l met", "r met"), ("LMT2", "RMT2"), ("TOE",)),
}
REQUIRED_ROLES = ("ankle", "hip")


def axis_vector(name: str, what: str) -> np.ndarray:
    """The unit vector of a signed axis name (``"x"``, ``"-z"``, ...); DataError otherwise.

    Parameters
    ----------
    name : str
        One of x, -x, y, -y, z, -z (case and blanks ignored, ``"+x"`` read as ``"x"``).
    what : str
        What the axis is (``"forward"``, ``"vertical"``), for the message.

    Returns
    -------
    numpy.ndarray, shape (3,)
        The unit vector in laboratory coordinates.

    Raises
    ------
    DataError
        If ``name`` is not a signed axis.
    """
    key = str(name).strip().lower().replace("+", "")
    if key not in AXES:
        raise DataError(f"{what} = {name!r}: give one of {', '.join(AXES)}")
    return np.array(AXES[key])


def _axis_name(vector: np.ndarray) -> str:
    for name, unit in AXES.items():
        if np.allclose(vector, unit):
            return name
    raise ValueError(vector)  # pragma: no cover - only called with axis vectors


@dataclass(frozen=True)
class LabAxes:
    """The subject's sagittal plane in laboratory axes.

    ``forward`` and ``vertical`` are signed axis names (x, -x, y, -y, z, -z); ``how`` says
    where each came from (given, or which markers gave it and at what angle).
    """

    forward: str
    vertical: str
    how: str = "given"

    @property
    def forward_vector(self) -> np.ndarray:
        """Unit vector of the forward axis (laboratory coordinates)."""
        return axis_vector(self.forward, "forward")

    @property
    def vertical_vector(self) -> np.ndarray:
        """Unit vector of the upward axis (laboratory coordinates)."""
        return axis_vector(self.vertical, "vertical")


def _normal(label: str) -> str:
    return label.strip().split(":")[-1].strip().casefold()


def find_label(labels: Sequence[str], wanted: str, *, where: str) -> int | None:
    """Index of ``wanted`` in ``labels``: exactly, else ignoring case and a ``Subject:`` prefix.

    Returns None if absent; raises DataError naming the label if it appears more than once.
    ``where`` names the list in messages (``"path: POINT:LABELS"``).

    Parameters
    ----------
    labels : sequence of str
        The file's labels.
    wanted : str
        The label looked for.
    where : str
        The list, for messages.

    Returns
    -------
    int or None
        The 0-based index of the match, None if there is none.

    Raises
    ------
    DataError
        If ``wanted`` matches more than one label (exactly, or else by the loose match).
    """
    exact = [k for k, label in enumerate(labels) if label.strip() == wanted.strip()]
    found = exact or [k for k, label in enumerate(labels) if _normal(label) == _normal(wanted)]
    if len(found) > 1:
        places = ", ".join(f"{k + 1} ({labels[k].strip()!r})" for k in found)
        raise DataError(f"{where}: label {wanted!r} appears {len(found)} times (entries {places}); "
                        "rename the duplicates in the capture software or map the full label")
    return found[0] if found else None


def _as_labels(value) -> tuple[str, ...]:
    if isinstance(value, str):
        return tuple(part.strip() for part in value.split("+") if part.strip())
    return tuple(str(v).strip() for v in value)


def resolve_roles(labels: Sequence[str], overrides: Mapping | None, *, where: str,
                  roles: Sequence[str] = ("ankle", "hip", "head", "shoulder", "heel", "toe")
                  ) -> dict[str, tuple[int, ...]]:
    """Which entries of ``labels`` play each role: ``{role: (index, ...)}``.

    ``overrides`` maps a role to a label, several labels (a sequence or ``"A+B"``, averaged) or
    None (the role unused). Without an override the first marker set of ``ROLE_LABELS``
    found is used. A missing ankle or hip, or neither head nor shoulder, is a DataError naming
    the labels looked for and the fix; so is an override naming an absent label.

    Parameters
    ----------
    labels : sequence of str
        The file's marker labels.
    overrides : mapping or None
        Role -> label(s) or None, as above; a role not in ``ROLE_LABELS`` is refused.
    where : str
        The file and its label list, for messages.
    roles : sequence of str, default ("ankle", "hip", "head", "shoulder", "heel", "toe")
        The roles looked for.

    Returns
    -------
    dict of str to tuple of int
        Each role found -> the 0-based indices of its markers in ``labels`` (a set's left and
        right markers where both are present); roles not found, or mapped to None, are absent.

    Raises
    ------
    DataError
        On an unknown role, a duplicated label, an override naming an absent label, a missing
        ankle or hip marker, or neither head nor shoulder marker.
    """
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(ROLE_LABELS))
    if unknown:
        raise DataError(f"{where}: unknown marker roles {unknown}; the roles are {', '.join(ROLE_LABELS)} "
                        "(the target is named by target=, dipfit import --target)")
    shown = ", ".join(repr(label.strip()) for label in labels[:25]) + (" ..." if len(labels) > 25 else "")
    found: dict[str, tuple[int, ...]] = {}
    for role in roles:
        if role in overrides:
            if overrides[role] is None:
                continue
            wanted = _as_labels(overrides[role])
            indices = []
            for label in wanted:
                index = find_label(labels, label, where=where)
                if index is None:
                    raise DataError(f"{where}: marker {label!r} ({role}) is missing; the file has {shown}; "
                                    f"map the {role} to one of them (markers={{'{role}': NAME}}, "
                                    f"dipfit import --markers {role}=NAME)")
                indices.append(index)
            found[role] = tuple(indices)
            continue
        for marker_set in ROLE_LABELS[role]:
            indices = [find_label(labels, label, where=where) for label in marker_set]
            present = tuple(k for k in indices if k is not None)
            if present:
                found[role] = present
                break
    for role in REQUIRED_ROLES:
        if role not in found:
            options = " or ".join("/".join(s) for s in ROLE_LABELS[role][:5])
            raise DataError(f"{where}: no {role} marker: none of {options} is in the file (it has {shown}); "
                            f"map it with markers={{'{role}': NAME}} (dipfit import --markers {role}=NAME)")
    if "ankle" in roles and "head" not in found and "shoulder" not in found:
        raise DataError(f"{where}: no head or shoulder marker (looked for "
                        f"{' or '.join('/'.join(s) for s in ROLE_LABELS['head'][:3])} and "
                        f"{' or '.join('/'.join(s) for s in ROLE_LABELS['shoulder'][:3])}); the file has {shown}; "
                        "map one with markers={'head': NAME} (dipfit import --markers head=NAME)")
    return found


def fill_gaps(xyz: np.ndarray, rate: float, *, label: str, where: str, first_frame: int = 0,
              max_gap_s: float = MAX_GAP_S) -> tuple[np.ndarray, int]:
    """A marker's ``(3, n)`` positions with its gaps filled, and the number of frames filled.

    Missing samples are NaN or all-zero. Interior gaps of at most ``max_gap_s`` [s] (counted as
    missing frames / rate) are filled by a cubic spline through every recorded sample (not-a-knot
    ends); a longer gap, or one touching either end, raises DataError with its frame range
    (numbered from the recording's first frame plus ``first_frame``) and the fix.

    Parameters
    ----------
    xyz : numpy.ndarray, shape (3, n)
        The marker's positions [m]; not modified.
    rate : float
        Frame rate [Hz].
    label : str
        The marker's label, for messages.
    where : str
        The file, for messages.
    first_frame : int, default 0
        Number of the first of the ``n`` frames in the recording, for messages.
    max_gap_s : float, default 0.1
        Longest gap filled [s] (``MAX_GAP_S``).

    Returns
    -------
    xyz : numpy.ndarray, shape (3, n)
        A copy with the gaps filled.
    filled : int
        Number of frames filled (0 without gaps).

    Raises
    ------
    DataError
        If the marker is missing in every frame, at the first or the last frame, or for
        longer than ``max_gap_s``.
    """
    from scipy.interpolate import CubicSpline

    xyz = np.array(xyz, dtype=float)
    missing = ~np.all(np.isfinite(xyz), axis=0) | np.all(xyz == 0.0, axis=0)
    if not missing.any():
        return xyz, 0
    n = missing.size
    if missing.all():
        raise DataError(f"{where}: marker {label!r} is missing in every frame; map another marker")
    edges = np.diff(np.concatenate([[0], missing.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # gap = [start, end)
    longest = int(np.floor(max_gap_s * rate + 1e-9))
    recorded = np.flatnonzero(~missing)
    for start, end in zip(starts, ends, strict=True):
        span = f"frames {first_frame + start}-{first_frame + end - 1} ({(end - start) / rate:.3g} s)"
        if start == 0 or end == n:
            a, b = first_frame + recorded[0], first_frame + recorded[-1] + 1
            raise DataError(f"{where}: marker {label!r} is missing at the {'start' if start == 0 else 'end'} of "
                            f"the recording, {span}; a spline cannot extrapolate: choose frames inside the "
                            f"recorded span (frames=({a}, {b}), dipfit import --frames {a}:{b})")
        if end - start > longest:
            raise DataError(f"{where}: marker {label!r} has a gap of {span}, longer than the {max_gap_s:g} s a "
                            "spline may fill; choose a range of frames without it (dipfit import --frames "
                            "FIRST:LAST) or fill it in the capture software")
    spline = CubicSpline(recorded, xyz[:, recorded], axis=1)
    xyz[:, missing] = spline(np.flatnonzero(missing))
    return xyz, int(missing.sum())


def _nearest_axis(direction: np.ndarray, candidates) -> tuple[str, float]:
    unit = direction / np.linalg.norm(direction)
    scores = {name: float(np.dot(unit, AXES[name])) for name in candidates}
    best = max(scores, key=scores.get)
    return best, float(np.degrees(np.arccos(np.clip(scores[best], -1.0, 1.0))))


def detect_axes(positions: Mapping[str, np.ndarray], *, forward: str | None = None,
                vertical: str | None = None, where: str,
                tolerance_deg: float = AXIS_TOLERANCE_DEG) -> LabAxes:
    """The forward and vertical axes, given or found from the markers, and checked against them.

    ``positions`` maps roles (ankle, hip, head or shoulder, optionally heel and toe) to
    ``(3, n)`` positions [m] without gaps. The vertical is the axis nearest the mean ankle-to-head
    (or shoulder) direction; forward the axis nearest the mean heel-to-toe direction (or
    ankle-to-toe, heel-to-ankle) in the horizontal plane. Raises DataError when the markers
    are ambiguous (no axis within ``tolerance_deg``), contradict a given axis, or are absent
    where forward must be found.

    Parameters
    ----------
    positions : mapping of str to numpy.ndarray
        Role -> ``(3, n)`` positions [m], laboratory coordinates; ``ankle`` and ``head`` or
        ``shoulder`` are needed.
    forward, vertical : str, optional
        Signed axes (x, -x, y, -y, z, -z); found from the markers if not given, checked against
        them if given.
    where : str
        The file, for messages.
    tolerance_deg : float, default 30.0
        Largest angle [deg] between a found axis and the markers' direction
        (``AXIS_TOLERANCE_DEG``).

    Returns
    -------
    LabAxes
        The axes and how each was found.

    Raises
    ------
    DataError
        As above, and when a given axis is not a signed axis or ``forward`` is not horizontal.
    """
    top = positions.get("head", positions.get("shoulder"))
    body_axis = np.nanmean(top - positions["ankle"], axis=1)
    length = float(np.linalg.norm(body_axis))
    if not BODY_AXIS_RANGE_M[0] <= length <= BODY_AXIS_RANGE_M[1]:
        role = "head" if "head" in positions else "shoulder"
        raise DataError(f"{where}: the ankle and {role} markers are {length:.4g} m apart when read in the file's "
                        f"declared length unit, where a standing person's are {BODY_AXIS_RANGE_M[0]:g}-"
                        f"{BODY_AXIS_RANGE_M[1]:g} m: the unit is wrong (metres labelled mm, or mm labelled "
                        "metres?); correct the file's unit (C3D POINT:UNITS, .trc Units)")
    how = []
    if vertical is None:
        vertical, angle = _nearest_axis(body_axis, AXES)
        if angle > tolerance_deg:
            raise DataError(f"{where}: the body's long axis (ankle to head) is {angle:.0f} deg from the nearest "
                            f"laboratory axis {vertical}: cannot tell the vertical; pass vertical= (dipfit "
                            "import --vertical AXIS)")
        how.append(f"vertical {vertical} from the ankle-to-head markers ({angle:.0f} deg off)")
    else:
        up = axis_vector(vertical, "vertical")
        _, angle = _nearest_axis(body_axis, [_axis_name(up)])
        if angle > 45.0:
            raise DataError(f"{where}: vertical = {vertical!r} but the body's long axis (ankle to head) is "
                            f"{angle:.0f} deg from it; give the laboratory's upward axis (or leave vertical unset "
                            "to find it from the markers)")
        vertical = _axis_name(up)
    up = axis_vector(vertical, "vertical")
    horizontal = [name for name, unit in AXES.items() if abs(np.dot(unit, up)) < 0.5]

    foot = None
    for tail, head in (("heel", "toe"), ("ankle", "toe"), ("heel", "ankle")):
        if tail in positions and head in positions:
            with warnings.catch_warnings():  # a marker missing in every frame gives NaN: skipped
                warnings.simplefilter("ignore", RuntimeWarning)
                direction = np.nanmean(positions[head] - positions[tail], axis=1)
            if not np.all(np.isfinite(direction)):
                continue
            foot = (direction - np.dot(direction, up) * up, f"{tail}-to-{head}")
            break
    if foot is not None and np.linalg.norm(foot[0]) < MIN_FOOT_LENGTH_M:
        if forward is None:
            raise DataError(f"{where}: the {foot[1]} markers are {100 * np.linalg.norm(foot[0]):.1f} cm apart "
                            "horizontally: cannot tell which way the subject faces; pass forward= (dipfit import "
                            "--forward AXIS) or map the heel and toe markers")
        foot = None
    if forward is None:
        if foot is None:
            raise DataError(f"{where}: no heel or toe marker, so the facing direction is unknown; pass forward= "
                            f"(one of {', '.join(horizontal)}; dipfit import --forward AXIS) or map them with "
                            "markers={'heel': NAME, 'toe': NAME}")
        forward, angle = _nearest_axis(foot[0], horizontal)
        if angle > tolerance_deg:
            raise DataError(f"{where}: the feet ({foot[1]} markers) point {angle:.0f} deg from {forward}, the "
                            f"nearest horizontal axis: the facing direction is ambiguous; pass forward= "
                            "(dipfit import --forward AXIS)")
        how.append(f"forward {forward} from the {foot[1]} markers ({angle:.0f} deg off)")
    else:
        unit = axis_vector(forward, "forward")
        if abs(np.dot(unit, up)) > 0.5:
            raise DataError(f"forward = {forward!r} and vertical = {vertical!r}: forward must be horizontal "
                            f"(one of {', '.join(horizontal)})")
        forward = _axis_name(unit)
        if foot is not None:
            _, angle = _nearest_axis(foot[0], [forward])
            if angle > 90.0:
                opposite = _nearest_axis(foot[0], horizontal)[0]
                raise DataError(f"{where}: forward = {forward!r} but the feet ({foot[1]} markers) point along "
                                f"{opposite}: the subject faces {opposite}; pass forward={opposite!r} or check "
                                "the heel and toe markers")
    return LabAxes(forward=forward, vertical=vertical, how="; ".join(how) or "given")


def sagittal_angles(positions: Mapping[str, np.ndarray], axes: LabAxes) -> dict[str, np.ndarray]:
    """``ankle_rad``, ``hip_rad`` and, with a head marker, ``head_m`` (m forward of the ankle).

    The angles are those of the module docstring ("Angles"), in the plane of ``axes``.

    Parameters
    ----------
    positions : mapping of str to numpy.ndarray
        Role -> ``(3, n)`` positions [m], without gaps: ``ankle``, ``hip`` and ``head`` or
        ``shoulder`` (the head is used where both are given).
    axes : LabAxes
        The forward and vertical axes.

    Returns
    -------
    dict of str to numpy.ndarray
        ``ankle_rad``, ``hip_rad`` [rad] and, with a head marker, ``head_m`` [m], each ``(n,)``.
    """
    forward, up = axes.forward_vector, axes.vertical_vector

    def plane(xyz):
        return forward @ xyz, up @ xyz

    ankle, hip = plane(positions["ankle"]), plane(positions["hip"])
    top = plane(positions["head"] if "head" in positions else positions["shoulder"])
    theta_ankle = np.arctan2(hip[0] - ankle[0], hip[1] - ankle[1])
    theta_trunk = np.arctan2(top[0] - hip[0], top[1] - hip[1])
    out = {"ankle_rad": theta_ankle, "hip_rad": theta_trunk - theta_ankle}
    if "head" in positions:
        out["head_m"] = top[0] - ankle[0]
    return out


@dataclass(frozen=True)
class MarkerAngles:
    """What [`angles_from_markers`][dipfit.io.markers.angles_from_markers] found.

    Attributes
    ----------
    angles : dict
        ``ankle_rad``, ``hip_rad`` [rad] and, with a head marker, ``head_m`` [m], each ``(n,)``.
    axes : LabAxes
        The forward and vertical axes and how they were found.
    positions : dict
        Role -> ``(3, n)`` positions [m] after gap filling (the mean of the role's markers).
    used : dict
        Role -> the labels used.
    filled : dict
        Label -> frames filled by the spline.
    notes : tuple of str
        What was filled.
    """

    angles: dict
    axes: LabAxes
    positions: dict
    used: dict
    filled: dict
    notes: tuple[str, ...]


def angles_from_markers(labels: Sequence[str], points: np.ndarray, rate: float, *, markers: Mapping | None = None,
                        forward: str | None = None, vertical: str | None = None, first: int = 0, where: str,
                        list_name: str, count_name: str, max_gap_s: float = MAX_GAP_S) -> MarkerAngles:
    """Sagittal angles from a file's markers.

    Parameters
    ----------
    labels : sequence of str
        The file's marker labels (possibly more than it has data for).
    points : ndarray, shape (3, markers, n)
        Positions [m], laboratory axes, the frames chosen.
    rate : float
        Frame rate [Hz].
    markers : mapping, optional
        Role -> label(s) overrides ([`resolve_roles`][dipfit.io.markers.resolve_roles]).
    forward, vertical : str, optional
        Signed axes, found from the markers if not given
        ([`detect_axes`][dipfit.io.markers.detect_axes]).
    first : int
        Number of the first frame chosen (for messages).
    where : str
        The file, for messages.
    list_name, count_name : str
        How the file calls its label list and its marker count (``"POINT:LABELS"``,
        ``"POINT:USED"``), for messages.
    max_gap_s : float
        Longest gap filled [s].

    Returns
    -------
    MarkerAngles
        The angles, the axes, the positions used and what was filled.

    Raises
    ------
    DataError
        From [`resolve_roles`][dipfit.io.markers.resolve_roles],
        [`fill_gaps`][dipfit.io.markers.fill_gaps] and [`detect_axes`][dipfit.io.markers.detect_axes],
        and when a role's label has no data (its entry beyond ``count_name``).
    """
    roles = resolve_roles(labels, markers, where=f"{where}: {list_name}")
    if "head" in roles:
        roles.pop("shoulder", None)  # the head marker is the trunk's top; the shoulder is the fallback
    n_points = points.shape[1]
    filled, positions, used = {}, {}, {}
    for role, indices in roles.items():
        for index in indices:
            if index >= n_points:
                raise DataError(f"{where}: marker {labels[index]!r} ({role}) is entry {index + 1} of {list_name} but "
                                f"the file holds data for {n_points} markers ({count_name}): the label list is longer "
                                f"than the data; map a marker among the first {n_points} labels")
        tracks = []
        for index in indices:
            xyz = points[:, index]
            if role in ("heel", "toe"):  # only their mean direction is used: gaps do not matter
                tracks.append(np.where(np.all(xyz == 0.0, axis=0), np.nan, xyz))
                continue
            xyz, count = fill_gaps(xyz, rate, label=labels[index], where=where, first_frame=first,
                                   max_gap_s=max_gap_s)
            if count:
                filled[labels[index]] = count
            tracks.append(xyz)
        if role in ("heel", "toe"):
            with warnings.catch_warnings():  # a frame where every heel marker is missing stays NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                positions[role] = np.nanmean(tracks, axis=0)
        else:
            positions[role] = np.mean(tracks, axis=0)
        used[role] = tuple(labels[k] for k in indices)
    notes = ("gaps filled by cubic spline: " + ", ".join(f"{k} {v} frames" for k, v in filled.items()),) \
        if filled else ()
    axes = detect_axes(positions, forward=forward, vertical=vertical, where=where)
    return MarkerAngles(sagittal_angles(positions, axes), axes, positions, used, filled, notes)
