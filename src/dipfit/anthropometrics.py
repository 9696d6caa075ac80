"""Body-segment parameters of the sagittal double inverted pendulum.

The model has two moving segments and a static foot:

- ``legs``: both thighs and shanks together, from the ankle (lateral malleolus) to the hip
  (greater trochanter). The feet are not part of it.
- ``trunk``: head, arms and trunk (HAT), from the hip to the top of the head, the point that
  tracks the target.
- ``foot``: both feet, fixed to the ground.

Everything is SI: kg, m, kg m^2.
[`Body.from_anthropometrics`][dipfit.anthropometrics.Body.from_anthropometrics] builds a body from
the published tables shipped in ``dipfit/data/anthropometry`` (see ``SOURCE.md`` there):

- ``"winter"`` (default): Winter DA (2009) *Biomechanics and Motor Control of Human Movement*,
  4th ed., Table 4.1 (Dempster's cadaver data), with the segment end heights of Winter's
  Fig. 4.1 as fractions of stature.
- ``"deleva"`` / ``"deleva-female"``: de Leva P (1996) *J Biomech* 29:1223-1230, Table 4, male
  or female, with the same Winter Fig. 4.1 heights for the segment ends.

How each number is obtained is written beside the code that computes it; the test
``tests/test_anthropometrics.py`` recomputes every field of the default subject by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from dipfit.errors import BodyError

__all__ = [
    "ANKLE_FROM_HEEL_FRACTION",
    "HEIGHT_FRACTIONS",
    "METATARSAL_FROM_HEEL_FRACTION",
    "PAPER_SUBJECT",
    "Body",
    "BodyError",
    "Foot",
    "Segment",
]


#: Heights of segment end points above the ground as fractions of stature H.
#: Winter (2009), Fig. 4.1 (also listed in ``data/anthropometry/SOURCE.md``).
HEIGHT_FRACTIONS = {
    "top_of_head": 1.000,
    "chin": 0.870,
    "shoulder": 0.818,
    "elbow": 0.630,
    "wrist": 0.485,
    "fingertip": 0.377,
    "greater_trochanter": 0.530,
    "knee": 0.285,
    "ankle": 0.039,
}

#: Foot length as a fraction of stature, Winter (2009), Fig. 4.1; used when no foot length is given.
FOOT_LENGTH_FRACTION = 0.152

#: Horizontal distance from the heel to the ankle joint as a fraction of foot length.
#: Neither table gives it. Measured on the static marker trial of subject 13 of the PDS data set
#: (dos Santos et al. 2017, PeerJ 5:e3626; ``data/human/PDS13static.txt``): the midpoint
#: of the malleoli lies 0.054 m (right) and 0.060 m (left) in front of the heel marker, for a
#: foot length of 0.2405 m, i.e. 0.22 and 0.25 of it; we take their mean, 0.24.
ANKLE_FROM_HEEL_FRACTION = 0.24

#: Horizontal distance from the heel to the second metatarsal head as a fraction of foot length,
#: from the same static trial (0.197 m behind both MT2 markers, 0.82 of 0.2405 m). It places
#: Dempster's foot centre of mass (halfway between malleolus and MT2) for the Winter table.
METATARSAL_FROM_HEEL_FRACTION = 0.82

#: The paper's typical subject (section II-B: 75 kg, 1.80 m; section IV: foot length 20 cm).
PAPER_SUBJECT = {"mass": 75.0, "height": 1.80, "foot_length": 0.20}

_TABLE_FILES = {
    "winter": "BSP_DempsterWinter.txt",
    "deleva": "BSPmale_ZdeLeva.txt",
    "deleva-female": "BSPfemale_ZdeLeva.txt",
}


def _require(condition: bool, field: str, value: float, unit: str, allowed: str) -> None:
    if not condition:
        raise BodyError(f"{field} = {value!r} {unit}: {allowed}")


def _finite(field: str, value: float, unit: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise BodyError(f"{field} = {value!r}: must be a number in {unit}") from None
    _require(math.isfinite(number), field, value, unit, "must be a finite number")
    return number


@dataclass(frozen=True)
class Segment:
    """A rigid segment rotating about its proximal joint.

    Raises
    ------
    BodyError
        For a field that is not a finite number, a mass, length or inertia that is not positive,
        a centre of mass off the segment, or an inertia above ``mass * (length/2)^2``.
    """

    mass: float
    """Mass [kg]."""
    length: float
    """Length from the proximal joint to the distal end [m] (for the trunk: hip to head point)."""
    com: float
    """Distance of the centre of mass from the proximal joint, along the segment [m]."""
    inertia: float
    """Moment of inertia about the segment's own centre of mass, sagittal axis [kg m^2]."""
    name: str = dataclasses.field(default="segment", compare=False, repr=False)
    """Label used in error messages only ("legs", "trunk"); not part of the value."""

    def __post_init__(self) -> None:
        n = self.name
        for field, unit in (("mass", "kg"), ("length", "m"), ("com", "m"), ("inertia", "kg m^2")):
            object.__setattr__(self, field, _finite(f"{n}.{field}", getattr(self, field), unit))
        _require(self.mass > 0, f"{n}.mass", self.mass, "kg", "must be positive")
        _require(self.length > 0, f"{n}.length", self.length, "m", "must be positive")
        _require(
            0 <= self.com <= self.length,
            f"{n}.com",
            self.com,
            "m",
            f"the centre of mass must lie on the segment, between 0 and length = {self.length} m",
        )
        _require(self.inertia > 0, f"{n}.inertia", self.inertia, "kg m^2", "must be positive")
        # A body of mass m and length L has at most m L^2 / 4 about any interior point... about
        # its centre of mass the largest possible is m (L/2)^2 (all mass at both ends).
        limit = self.mass * self.length**2 / 4
        _require(
            self.inertia <= limit * (1 + 1e-9),
            f"{n}.inertia",
            self.inertia,
            "kg m^2",
            f"exceeds mass * (length/2)^2 = {limit:.4g} kg m^2, impossible for a segment this size",
        )


@dataclass(frozen=True)
class Foot:
    """Both feet together, static on the ground; x measured from the ankle, forward positive.

    Raises
    ------
    BodyError
        For a field that is not a finite number, a negative mass, an ankle height that is not
        positive, a heel that is not negative or not behind the toe, a toe that is not positive,
        or a centre of mass outside [heel, toe].
    """

    mass: float
    """Mass of both feet [kg]."""
    com_x: float
    """Horizontal position of the feet's centre of mass from the ankle [m]."""
    ankle_height: float
    """Height of the ankle joint above the ground [m]."""
    heel: float
    """x of the heel edge of the base of support [m], negative (behind the ankle)."""
    toe: float
    """x of the toe edge of the base of support [m], positive (in front of the ankle)."""

    def __post_init__(self) -> None:
        units = {"mass": "kg", "com_x": "m", "ankle_height": "m", "heel": "m", "toe": "m"}
        for field, unit in units.items():
            object.__setattr__(self, field, _finite(f"foot.{field}", getattr(self, field), unit))
        _require(self.mass >= 0, "foot.mass", self.mass, "kg", "must not be negative")
        _require(self.ankle_height > 0, "foot.ankle_height", self.ankle_height, "m",
                 "must be positive (the ankle is above the ground)")
        _require(self.heel < self.toe, "foot.heel", self.heel, "m",
                 f"the heel must lie behind the toe (toe = {self.toe} m)")
        _require(self.heel < 0, "foot.heel", self.heel, "m",
                 "must be negative: the heel lies behind the ankle")
        _require(self.toe > 0, "foot.toe", self.toe, "m",
                 "must be positive: the toe lies in front of the ankle")
        _require(self.heel <= self.com_x <= self.toe, "foot.com_x", self.com_x, "m",
                 f"must lie between heel ({self.heel} m) and toe ({self.toe} m)")

    @property
    def length(self) -> float:
        """Length of the base of support, toe minus heel [m]."""
        return self.toe - self.heel


@dataclass(frozen=True)
class Body:
    """The subject: legs, trunk (HAT) and feet, in SI units.

    Raises
    ------
    BodyError
        When ``legs`` or ``trunk`` is not a [`Segment`][dipfit.anthropometrics.Segment] or
        ``foot`` not a [`Foot`][dipfit.anthropometrics.Foot].
    """

    legs: Segment
    trunk: Segment
    foot: Foot

    def __post_init__(self) -> None:
        for field, kind in (("legs", Segment), ("trunk", Segment), ("foot", Foot)):
            value = getattr(self, field)
            if not isinstance(value, kind):
                raise BodyError(f"body.{field} is a {type(value).__name__}: must be a {kind.__name__}")

    def __repr__(self) -> str:
        return (f"Body({self.mass:.1f} kg, {self.height:.2f} m; legs {self.legs.mass:.2f} kg, trunk "
                f"{self.trunk.mass:.2f} kg, feet {self.foot.mass:.2f} kg; foot [{self.foot.heel:.3f}, "
                f"{self.foot.toe:.3f}] m from the ankle)")

    @property
    def mass(self) -> float:
        """Total mass, feet included [kg]."""
        return self.legs.mass + self.trunk.mass + self.foot.mass

    @property
    def moving_mass(self) -> float:
        """Mass of legs and trunk, the segments that sway (feet excluded) [kg]."""
        return self.legs.mass + self.trunk.mass

    @property
    def upright_com_height(self) -> float:
        """Height of the swaying segments' centre of mass above the ankle, upright [m]: the h of
        m g h, the gravitational stiffness of the body about the ankle."""
        moment = self.legs.mass * self.legs.com + self.trunk.mass * (self.legs.length + self.trunk.com)
        return moment / self.moving_mass

    @property
    def height(self) -> float:
        """Standing height, ground to head point, upright [m]."""
        return self.foot.ankle_height + self.legs.length + self.trunk.length

    @classmethod
    def paper_subject(cls, *, table: str = "winter") -> Body:
        """The paper's typical subject: 75 kg, 1.80 m, 0.20 m foot (sections II-B and IV).

        Parameters
        ----------
        table : str
            ``"winter"`` (default), ``"deleva"`` or ``"deleva-female"``.

        Returns
        -------
        Body
            [`from_anthropometrics`][dipfit.anthropometrics.Body.from_anthropometrics] of ``PAPER_SUBJECT``.

        Raises
        ------
        BodyError
            For an unknown table.
        """
        return cls.from_anthropometrics(**PAPER_SUBJECT, table=table)

    @classmethod
    def from_anthropometrics(
        cls,
        mass: float,
        height: float,
        *,
        foot_length: float | None = None,
        table: str = "winter",
    ) -> Body:
        """Scale a published body-segment table to a subject of ``mass`` [kg] and ``height`` [m].

        Segment lengths come from the Winter (2009) Fig. 4.1 end heights (fractions of stature):
        legs from the ankle (0.039 H) to the greater trochanter (0.530 H), trunk from there to the
        top of the head (1.000 H). The foot length defaults to 0.152 H (same figure).

        Mass, centre of mass and inertia of a segment made of parts are combined exactly:
        ``m = sum m_i``, ``c = sum m_i c_i / m`` and, by the parallel-axis theorem,
        ``I = sum (m_i (rho_i L_i)^2 + m_i (c_i - c)^2)`` with ``rho_i`` a part's radius of
        gyration about its own centre of mass as a fraction of its length ``L_i`` and ``c_i`` the
        position of its centre of mass along the segment. The parts are collinear (knees locked,
        arms hanging beside the trunk), which is what makes the offsets purely longitudinal.

        - ``winter``: legs = 2 x (thigh GTR-KJC + leg KJC-MMAL). Trunk = HAT (GTR-SJC): mass
          0.678 M, centre of mass 0.626 of the GTR-SJC length from the hip and radius of
          gyration 0.496 of that length; HAT has an entry of its own, so no combination is needed.
          Feet: 2 x 0.0145 M, centre of mass halfway between malleolus and MT2 head (Dempster).
        - ``deleva`` (male), ``deleva-female``: legs = 2 x (thigh HJC-KJC + shank KJC-AJC);
          trunk = head (VERT-MIDG, top of head to chin), trunk (SUPR-MIDH, shoulder to hip) and
          2 x (upper arm, forearm, hand) hanging from the shoulder; de Leva's centres of mass
          are measured from the cranial end point; sagittal radii of gyration. Feet: 2 x foot,
          centre of mass at 0.4415 (male) of the heel-to-toe length from the heel.

        The ankle sits ``ANKLE_FROM_HEEL_FRACTION`` (0.24) of the foot length in front of the heel,
        measured on the PDS static trial (see the constant); ankle height is 0.039 H.

        Parameters
        ----------
        mass : float
            Body mass M [kg], 20-250.
        height : float
            Stature H [m], 1.0-2.5.
        foot_length : float, optional
            Heel-to-toe length [m], 0.08-0.25 H; default (None) 0.152 H.
        table : str
            ``"winter"`` (default), ``"deleva"`` or ``"deleva-female"``.

        Returns
        -------
        Body
            Legs, trunk and feet scaled to the subject.

        Raises
        ------
        BodyError
            For a mass, height or foot length that is not a finite number or lies outside its
            plausible range (the message names the unit to use), a mass and height whose
            body-mass index lies outside 10-100 kg/m^2, or an unknown table.

        Examples
        --------
        The paper's typical subject; lengths [m] and masses [kg] of its two segments, and its feet
        [m from the ankle]:

        >>> import dipfit as dp
        >>> body = dp.Body.from_anthropometrics(75, 1.80, foot_length=0.20)
        >>> round(body.legs.length, 3), round(body.trunk.length, 3)
        (0.884, 0.846)
        >>> round(body.legs.mass, 2), round(body.trunk.mass, 2), round(body.foot.mass, 2)
        (21.98, 50.85, 2.18)
        >>> round(body.foot.heel, 3), round(body.foot.toe, 3)
        (-0.048, 0.152)
        """
        mass = _finite("mass", mass, "kg")
        height = _finite("height", height, "m")
        _require(20 <= mass <= 250, "mass", mass, "kg",
                 "outside the plausible adult range 20-250 kg; give the mass in kilograms")
        _require(1.0 <= height <= 2.5, "height", height, "m",
                 "outside the plausible adult range 1.0-2.5 m; give the height in metres")
        # Each in range, the two together can still describe no one: 250 kg at 1.0 m (BMI 250)
        # or 20 kg at 2.5 m (BMI 3.2) were scaled and simulated as people. WHO's classes run from
        # "severe thinness" below 16 to "obese class III" from 40 kg/m^2 (WHO, Obesity: preventing
        # and managing the global epidemic, TRS 894, 2000); 10-100 spans the standing adults
        # described at both extremes.
        bmi = mass / height**2
        _require(10 <= bmi <= 100, "mass", mass, "kg",
                 f"with a height of {height} m this is a body-mass index of {bmi:.3g} kg/m^2, outside the "
                 "10-100 kg/m^2 a standing person has; check the mass (kg) and the height (m)")
        if foot_length is None:
            foot_length = FOOT_LENGTH_FRACTION * height
        foot_length = _finite("foot_length", foot_length, "m")
        _require(0.08 * height <= foot_length <= 0.25 * height, "foot_length", foot_length, "m",
                 f"implausible for a height of {height} m (expected 0.08-0.25 of it, about "
                 f"{FOOT_LENGTH_FRACTION * height:.3f} m); give the foot length in metres")
        if table not in _TABLE_FILES:
            raise BodyError(f"table = {table!r}: unknown; choose one of {sorted(_TABLE_FILES)}")
        rows = _read_table(table)
        h = {k: v * height for k, v in HEIGHT_FRACTIONS.items()}
        hip, knee, ankle = h["greater_trochanter"], h["knee"], h["ankle"]
        legs_length = hip - ankle
        trunk_length = h["top_of_head"] - hip
        heel = -ANKLE_FROM_HEEL_FRACTION * foot_length
        toe = foot_length + heel

        if table == "winter":
            # Table 4.1 columns: Mass, CM prox, CM dist, Rg CM, Rg prox, Rg dist.
            thigh, shank, foot, hat = (rows[k] for k in ("Thigh", "Leg", "Foot", "HAT"))
            thigh_len, shank_len = hip - knee, knee - ankle
            legs = _combine([
                # (mass, centre of mass height above the ankle, inertia about own centre of mass)
                _part(2 * thigh["Mass"] * mass, knee - ankle + (1 - thigh["CM prox"]) * thigh_len,
                      thigh["Rg CM"] * thigh_len),
                _part(2 * shank["Mass"] * mass, (1 - shank["CM prox"]) * shank_len,
                      shank["Rg CM"] * shank_len),
            ])
            hat_len = h["shoulder"] - hip  # GTR-SJC
            trunk = _part(hat["Mass"] * mass, hat["CM prox"] * hat_len, hat["Rg CM"] * hat_len)
            foot_mass = 2 * foot["Mass"] * mass
            foot_com_x = 0.5 * (METATARSAL_FROM_HEEL_FRACTION * foot_length + heel)
        else:
            # de Leva Table 4 columns: Mass, CM Long (from the cranial end), Rg Sag.
            thigh_len, shank_len = hip - knee, knee - ankle
            legs = _combine([
                _part(2 * rows["Thigh"]["Mass"] * mass,
                      hip - ankle - rows["Thigh"]["CM Long"] * thigh_len,
                      rows["Thigh"]["Rg Sag"] * thigh_len),
                _part(2 * rows["Shank"]["Mass"] * mass,
                      shank_len - rows["Shank"]["CM Long"] * shank_len,
                      rows["Shank"]["Rg Sag"] * shank_len),
            ])
            # Heights above the hip of the parts' cranial end points, and their lengths.
            head_len = h["top_of_head"] - h["chin"]
            trunk_len = h["shoulder"] - hip
            arm = (("Upper arm", h["shoulder"], h["shoulder"] - h["elbow"]),
                   ("Forearm", h["elbow"], h["elbow"] - h["wrist"]),
                   ("Hand", h["wrist"], h["wrist"] - h["fingertip"]))
            parts = [
                _part(rows["Head"]["Mass"] * mass, trunk_length - rows["Head"]["CM Long"] * head_len,
                      rows["Head"]["Rg Sag"] * head_len),
                _part(rows["Trunk"]["Mass"] * mass, trunk_len - rows["Trunk"]["CM Long"] * trunk_len,
                      rows["Trunk"]["Rg Sag"] * trunk_len),
            ]
            for name, top, length in arm:
                r = rows[name]
                parts.append(_part(2 * r["Mass"] * mass, top - hip - r["CM Long"] * length,
                                   r["Rg Sag"] * length))
            trunk = _combine(parts)
            foot_mass = 2 * rows["Foot"]["Mass"] * mass
            foot_com_x = rows["Foot"]["CM Long"] * foot_length + heel

        return cls(
            legs=Segment(mass=legs[0], length=legs_length, com=legs[1], inertia=legs[2], name="legs"),
            trunk=Segment(mass=trunk[0], length=trunk_length, com=trunk[1], inertia=trunk[2],
                          name="trunk"),
            foot=Foot(mass=foot_mass, com_x=foot_com_x, ankle_height=ankle, heel=heel, toe=toe),
        )

    def to_dict(self) -> dict[str, dict[str, float]]:
        """The explicit fields, nested as in the trial sidecar's ``"body"`` entry.

        Returns
        -------
        dict of str to dict
            ``"legs"`` and ``"trunk"`` (``mass`` [kg], ``length``, ``com`` [m], ``inertia``
            [kg m^2]) and ``"foot"`` (``mass`` [kg], ``com_x``, ``ankle_height``, ``heel``,
            ``toe`` [m]); a segment's ``name`` is left out.
        """
        return {
            "legs": _fields(self.legs),
            "trunk": _fields(self.trunk),
            "foot": _fields(self.foot),
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "body") -> Body:
        """Build from [`to_dict`][dipfit.anthropometrics.Body.to_dict]'s layout; unknown or missing fields are errors.

        Parameters
        ----------
        data : dict
            ``{"legs": {...}, "trunk": {...}, "foot": {...}}`` with every field of
            [`Segment`][dipfit.anthropometrics.Segment] (but ``name``) and
            [`Foot`][dipfit.anthropometrics.Foot], in SI units.
        source : str
            What ``data`` came from, for the messages (default ``"body"``).

        Returns
        -------
        Body
            The body; its segments are named ``"legs"`` and ``"trunk"``.

        Raises
        ------
        BodyError
            When ``data`` is not a dict, has an unknown, missing or non-dict entry, an entry with
            missing or unknown fields, a field that is text or a bool, or a field value a segment
            or foot refuses.
        """
        if not isinstance(data, dict):
            raise BodyError(f"{source}: must be an object with 'legs', 'trunk' and 'foot'")
        expected = {"legs": Segment, "trunk": Segment, "foot": Foot}
        unknown = set(data) - set(expected)
        if unknown:
            raise BodyError(f"{source}: unknown entries {sorted(unknown)}; allowed: {sorted(expected)}")
        parts = {}
        for key, kind in expected.items():
            entry = data.get(key)
            names = [f.name for f in dataclasses.fields(kind) if f.name != "name"]
            if not isinstance(entry, dict):
                raise BodyError(f"{source}.{key}: missing; give an object with fields {names}")
            missing = [n for n in names if n not in entry]
            extra = sorted(set(entry) - set(names))
            if missing or extra:
                problems = ([f"missing fields {missing}"] if missing else []) + (
                    [f"unknown fields {extra}"] if extra else [])
                raise BodyError(f"{source}.{key}: {', '.join(problems)}; the fields are {names}")
            for n in names:  # a JSON string ("21") or bool is not a measurement, even where float() reads it
                if isinstance(entry[n], str | bool):
                    raise BodyError(f"{source}.{key}.{n} = {entry[n]!r}: must be a number (SI units), not "
                                    f"{'text' if isinstance(entry[n], str) else 'a bool'}")
            if kind is Segment:
                parts[key] = Segment(**{n: entry[n] for n in names}, name=key)
            else:
                parts[key] = Foot(**{n: entry[n] for n in names})
        return cls(**parts)

    def to_json(self, path: str | Path | None = None) -> str:
        """JSON text of [`to_dict`][dipfit.anthropometrics.Body.to_dict]; also written to ``path`` when given.

        Parameters
        ----------
        path : str or pathlib.Path, optional
            File to write (the text and a final newline); None (default) writes nothing.

        Returns
        -------
        str
            The JSON text, indented by two spaces.
        """
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            Path(path).write_text(text + "\n")
        return text

    @classmethod
    def from_json(cls, text_or_path: str | bytes | Path) -> Body:
        """Read [`to_json`][dipfit.anthropometrics.Body.to_json] output, from a path or from the JSON text itself.

        Parameters
        ----------
        text_or_path : str, bytes or pathlib.Path
            A ``pathlib.Path`` is always a file. A string is JSON text when it starts with
            ``{`` (after blanks and a BOM) and a path otherwise; a string that is neither JSON
            nor an existing file is refused as such, not reported as a missing file. Bytes are
            decoded (UTF-8, or as their BOM says) and then read as a string.

        Returns
        -------
        Body
            The body.

        Raises
        ------
        BodyError
            Names the source, the problem and the fix: neither JSON nor an existing file, a file
            that cannot be read (or is over 10 MB), invalid JSON, or a layout
            [`from_dict`][dipfit.anthropometrics.Body.from_dict] refuses.
        """
        from dipfit._files import decode_text, read_bytes

        source = "body"
        if isinstance(text_or_path, bytes):
            text_or_path = decode_text(text_or_path, "body", error=BodyError)
        text = str(text_or_path)
        looks_like_json = text.lstrip("\ufeff \t\r\n").startswith("{")
        if isinstance(text_or_path, Path) or not looks_like_json:
            source = str(text_or_path)
            if not isinstance(text_or_path, Path) and ("\n" in text or not Path(text).exists()):
                shown = text if len(text) <= 40 else text[:37] + "..."
                raise BodyError(f"{shown!r} is neither JSON text (it does not start with '{{') nor an "
                                "existing file; give the text of Body.to_json() or the path of a file holding it")
            text = decode_text(read_bytes(text_or_path, what="body JSON file", limit=10_000_000, error=BodyError),
                               source, error=BodyError)
        try:
            data = json.loads(text.lstrip("\ufeff"))
        except json.JSONDecodeError as exc:
            raise BodyError(f"{source}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        except RecursionError:
            raise BodyError(f"{source}: nested too deeply to be a body") from None
        return cls.from_dict(data, source=source)


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.name != "name"}


def _part(mass: float, com: float, radius_of_gyration: float) -> tuple[float, float, float]:
    """(mass [kg], centre-of-mass position along the segment [m], inertia about it [kg m^2])."""
    return mass, com, mass * radius_of_gyration**2


def _combine(parts: list[tuple[float, float, float]]) -> tuple[float, float, float]:
    """Collinear parts to one rigid segment: total mass, mass-weighted centre, parallel axis."""
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    inertia = sum(i + m * (c - com) ** 2 for m, c, i in parts)
    return mass, com, inertia


def _read_table(table: str) -> dict[str, dict[str, float]]:
    """Rows of a shipped tab-separated table by segment name, numeric columns as floats."""
    text = resources.files("dipfit").joinpath("data", "anthropometry", _TABLE_FILES[table]).read_text()
    lines = [line.split("\t") for line in text.splitlines() if line.strip()]
    header = [h.strip() for h in lines[0]]
    rows = {}
    for cells in lines[1:]:
        row = {}
        for name, cell in zip(header[2:], cells[2:], strict=False):
            row[name] = float(cell)
        rows[cells[0].strip()] = row
    return rows
