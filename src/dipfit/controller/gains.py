"""Controller gains and passive joint parameters, and their defaults scaled to the body.

The eight parameters of the paper's controller (section III-B, Fig. 5 and section III-C) are
``kp``, ``kd`` (the joint-space PD acting through the pseudoinverse of the head Jacobian),
``stiffness`` and ``damping`` (the passive spring-dampers), each an (ankle, hip) pair in SI
units. [`Gains.default_for`][dipfit.controller.gains.Gains.default_for] gives every default in the
body's own units, so that one design holds for people of any size (docs/controller.md, "Default gains").
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from dipfit._names import GAIN_NAMES
from dipfit.anthropometrics import Body
from dipfit.errors import ControllerError
from dipfit.model import GRAVITY

__all__ = ["DEFAULT_GAINS", "GAIN_NAMES", "NORMALISED_DEFAULTS", "Gains", "body_units"]



def _pair(name: str, value) -> tuple[float, float]:
    try:
        a, h = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ControllerError(f"{name} = {value!r}: give two numbers, (ankle, hip)") from None
    if not (np.isfinite(a) and np.isfinite(h)) or a < 0 or h < 0:
        raise ControllerError(f"{name} = ({a}, {h}): must be finite and not negative")
    return a, h


def body_units(body: Body, gravity: float = GRAVITY) -> np.ndarray:
    """The body's unit of each parameter, in the order of ``GAIN_NAMES``.

    - ankle: ``m g h`` [N m/rad], the gravitational stiffness of the swaying segments about the
      ankle (m their mass, h the height of their centre of mass above the ankle, upright);
    - hip: ``m g c`` [N m/rad], that of the trunk about the hip (its mass and the height of its
      centre of mass above the hip);
    - derivative terms (kd, damping): the same times one second [N m s/rad].

    A gain divided by its unit is the same number for every body that the design treats alike.

    Parameters
    ----------
    body : Body
        The subject.
    gravity : float
        Gravitational acceleration [m/s^2]; default ``GRAVITY`` (9.81).

    Returns
    -------
    numpy.ndarray
        Shape (8,): ``m g h``, ``m g c`` for kp_ankle, kp_hip and stiffness_ankle, stiffness_hip
        [N m/rad], and the same numbers for kd_ankle, kd_hip and damping_ankle, damping_hip
        [N m s/rad].
    """
    mgh = body.moving_mass * gravity * body.upright_com_height
    mgc = body.trunk.mass * gravity * body.trunk.com
    return np.array([mgh, mgc, mgh, mgc, mgh, mgc, mgh, mgc])


#: The default gains in body units ([`body_units`][dipfit.controller.gains.body_units]), chosen so
#: that the paper's subject (75 kg, 1.80 m, Winter tables; m g h = 721.9 N m/rad, m g c = 161.9 N m/rad) keeps the
#: values dipfit 0.1 used for it (kp 3000/3000, kd 600/600, stiffness 900/300, damping 50/30)
#: to within 0.3 %:
#:
#: - kp 4.15 m g h (ankle), 18.5 m g c (hip); kd 0.83 m g h s, 3.7 m g c s: the paper-scale PD
#:   of the probe notes; its derivative-to-proportional ratio, 0.2 s, lies within the
#:   0.2-0.4 s of the corrective loop identified in quiet stance (Peterka 2002, J Neurophysiol
#:   88:1097-1118);
#: - stiffness 1.25 m g h at the ankle: passive and reflex stiffness together, as section III-C
#:   reads it; intrinsic ankle stiffness alone is 0.91 +- 0.23 m g h (Loram and Lakie 2002,
#:   J Physiol 545:1041-1053) and the total corrective stiffness of stance exceeds m g h
#:   (Peterka 2002); 1.85 m g c at the hip;
#: - damping 0.07 m g h s at the ankle, 0.185 m g c s at the hip: a small viscous part beside kd.
NORMALISED_DEFAULTS = {
    "kp_ankle": 4.15, "kp_hip": 18.5, "kd_ankle": 0.83, "kd_hip": 3.7,
    "stiffness_ankle": 1.25, "stiffness_hip": 1.85, "damping_ankle": 0.07, "damping_hip": 0.185,
}


@dataclass(frozen=True)
class Gains:
    """Controller gains and passive joint parameters, (ankle, hip) pairs in SI units.

    - ``kp``: proportional gain of the joint-space PD [N m/rad] acting on J+ e [rad];
    - ``kd``: derivative gain [N m s/rad] acting on J+ de [rad/s];
    - ``stiffness``: passive (and reflex) joint stiffness [N m/rad];
    - ``damping``: passive joint damping [N m s/rad].

    Each pair is stored as a tuple of two floats.

    Raises
    ------
    ControllerError
        For a field that is not two numbers, or a value that is not finite or is negative.
    """

    kp: tuple[float, float]
    kd: tuple[float, float]
    stiffness: tuple[float, float]
    damping: tuple[float, float]

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _pair(f.name, getattr(self, f.name)))

    @classmethod
    def default_for(cls, body: Body, *, gravity: float = GRAVITY) -> Gains:
        """The default gains of ``body``: ``NORMALISED_DEFAULTS`` times its
        [`body_units`][dipfit.controller.gains.body_units].

        Parameters
        ----------
        body : Body
            The subject.
        gravity : float
            Gravitational acceleration [m/s^2]; default ``GRAVITY`` (9.81).

        Returns
        -------
        Gains
            For the paper's subject, kp 2996/2995, kd 599/599, stiffness 902/299.5, damping
            50.5/29.9 (SI).

        Examples
        --------
        >>> import dipfit as dp
        >>> dp.Gains.default_for(dp.Body.paper_subject())
        Gains(kp=(2996, 2995), kd=(599.2, 599), stiffness=(902.4, 299.5), damping=(50.53, 29.95))
        """
        normalised = np.array([NORMALISED_DEFAULTS[name] for name in GAIN_NAMES])
        return cls.from_vector(normalised * body_units(body, gravity))

    def normalised(self, body: Body, *, gravity: float = GRAVITY) -> dict[str, float]:
        """The gains in ``body``'s units ([`body_units`][dipfit.controller.gains.body_units]), by name: dimensionless.

        Parameters
        ----------
        body : Body
            The subject whose units the gains are expressed in.
        gravity : float
            Gravitational acceleration [m/s^2]; default ``GRAVITY`` (9.81).

        Returns
        -------
        dict of str to float
            Each gain divided by its unit, keyed by the names of ``GAIN_NAMES``, in that order.
        """
        return dict(zip(GAIN_NAMES, (self.to_vector() / body_units(body, gravity)).tolist(), strict=True))

    def to_vector(self) -> np.ndarray:
        """The eight values in the order of ``GAIN_NAMES``.

        Returns
        -------
        numpy.ndarray
            Shape (8,), float: kp, kd, stiffness, damping, each (ankle, hip) [SI units:
            N m/rad, N m s/rad, N m/rad, N m s/rad].
        """
        return np.array([*self.kp, *self.kd, *self.stiffness, *self.damping], dtype=float)

    @classmethod
    def from_vector(cls, values) -> Gains:
        """Gains from eight values in the order of ``GAIN_NAMES`` (SI units).

        Parameters
        ----------
        values : array_like
            Eight numbers (any shape, flattened): kp, kd, stiffness, damping, each (ankle, hip)
            [N m/rad, N m s/rad, N m/rad, N m s/rad].

        Returns
        -------
        Gains
            The gains.

        Raises
        ------
        ControllerError
            When ``values`` does not hold exactly eight numbers, or one is not finite or is negative.
        """
        v = np.asarray(values, dtype=float).ravel()
        if v.size != len(GAIN_NAMES):
            names = ", ".join(GAIN_NAMES)
            raise ControllerError(f"gains: {v.size} values, expected {len(GAIN_NAMES)} ({names})")
        return cls(kp=v[0:2], kd=v[2:4], stiffness=v[4:6], damping=v[6:8])

    def to_dict(self) -> dict[str, float]:
        """The eight values by name (SI units).

        Returns
        -------
        dict of str to float
            Keyed by the names of ``GAIN_NAMES``, in that order [N m/rad, N m s/rad].
        """
        return dict(zip(GAIN_NAMES, self.to_vector().tolist(), strict=True))

    def __repr__(self) -> str:
        def pair(values):
            return f"({values[0]:.4g}, {values[1]:.4g})"

        return (f"Gains(kp={pair(self.kp)}, kd={pair(self.kd)}, stiffness={pair(self.stiffness)}, "
                f"damping={pair(self.damping)})")


def _paper_defaults() -> Gains:
    return Gains.default_for(Body.paper_subject())


#: The default gains of the paper's typical subject
#: ([`Gains.default_for`][dipfit.controller.gains.Gains.default_for] of
#: [`Body.paper_subject`][dipfit.anthropometrics.Body.paper_subject]). Other bodies get their own:
#: use ``Gains.default_for(body)``.
DEFAULT_GAINS = _paper_defaults()
