"""Plausibility of a trial: are these angles and positions standing sway of this subject, in SI?

[`read_trial`][dipfit.io.trial.read_trial] reads the format (columns, grid, labels); the checks
here ask whether the numbers can be what the format says, against the subject's body and the
double-inverted-pendulum model:

- [`check_metres`][dipfit.checks.check_metres]: positions in metres from the ankle (not mm or cm);
- [`check_moving`][dipfit.checks.check_moving]: each angle moves, over the trial and in each step;
- [`check_standing`][dipfit.checks.check_standing]: the angles are standing sway in radians (the
  posture, the centre of pressure and the head they imply, [`excursions`][dipfit.checks.excursions]),
  with the degrees hint when converting a column mends them;
- [`check_head_sign`][dipfit.checks.check_head_sign]: head_m sways with the head its angles give.

Each refuses with a one-line [`DataError`][dipfit.errors.DataError] naming the file, the value and
the fix; the doubts that prove nothing come back as warning texts for the reader to raise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dipfit.anthropometrics import Body
from dipfit.errors import DataError

__all__ = ["DEGREES_SUSPECT", "FLAT_RAD", "HEAD_RANGE", "HEAD_SLACK_M", "POSTURE_CUTOFF_HZ", "POSTURE_MARGIN",
           "POSTURE_OUTLIERS", "check_head_sign", "check_metres", "check_moving", "check_standing", "excursion",
           "excursions"]

#: Joint angles beyond this [rad] (69 deg) are not standing sway (degrees, if reading them so mends the trial).
DEGREES_SUSPECT = 1.2
#: An angle column (or a step of it) whose peak-to-peak is below this [rad] (0.006 deg, a
#: twentieth of motion-capture marker noise) does not move: its relative phase is undefined.
FLAT_RAD = 1e-4
#: How far beyond the base of support, as a fraction of the foot's length, the centre of mass
#: of the swaying segments and the centre of pressure implied by the angles may go before the
#: trial is refused as not standing sway in radians. Standing, both stay inside the feet. A
#: quarter of a foot (0.05 m for the paper's subject) for the centre of mass leaves room for
#: marker offsets and table anthropometry; half a foot for the centre of pressure, which inverse
#: dynamics of noisy angles also spreads. The shipped reference subject and the real static
#: posture of PDS subject 13 stay inside their base of support (tests/test_robustness.py).
POSTURE_MARGIN = {"centre of mass": 0.25, "centre of pressure": 0.5}
#: The head (the trunk's end point, which tracks the target) may move at most this many times the
#: target's peak-to-peak, plus ``HEAD_SLACK_M``. Anti-phase sway keeps the centre of mass and the
#: centre of pressure still even for hip swings no one makes standing (0.8 rad read from degrees
#: at 0.5 Hz passes both); the head then moves 0.8 m for a 0.2 m target. The shipped reference
#: subject's head moves 1.0-1.1 times the target.
HEAD_RANGE = 2.0
HEAD_SLACK_M = 0.05
#: Share of the samples allowed beyond these limits (a glitch, a filter edge): 1 %.
POSTURE_OUTLIERS = 0.01
#: Low-pass cutoff [Hz] of the angles before they are differentiated for the implied CoP, as in
#: ``dipfit.analysis.DERIVATIVE_CUTOFF_HZ`` (four times the paper's highest target frequency).
POSTURE_CUTOFF_HZ = 2.5


def check_metres(path: Path, data: pd.DataFrame, body: Body) -> None:
    """Positions in metres from the ankle: the head and the target it tracks within the subject's
    height of the ankle (a standing body reaches no further), the CoP within half of it (a
    model without the saturation puts it up to 0.3 m past the toe; no person further). A column
    in mm or cm (or one wild sample) lies far beyond: measured before, a trial whose target_m and
    head_m were in mm was analysed as 200 m of sway.

    Parameters
    ----------
    path
        The trial's CSV, named in the messages.
    data
        The trial's columns (SI: ``ankle_rad``, ``hip_rad``, ``target_m``, ...).
    body
        The subject's body (its height, feet and segments).

    Raises
    ------
    DataError
        If a position lies further from the ankle than its limit.
    """
    limits = {"target_m": (body.height, f"the subject's height ({body.height:g} m)"),
              "head_m": (body.height, f"the subject's height ({body.height:g} m)"),
              "cop_m": (body.height / 2, f"half the subject's height ({body.height / 2:.3g} m)")}
    for column, (limit, what) in limits.items():
        if column not in data:
            continue
        values = data[column].to_numpy()
        row = int(np.argmax(np.abs(values)))
        if abs(values[row]) > limit:
            unit = " (mm or cm?)" if abs(values[row]) > 5 * limit else ""
            raise DataError(f"{path}: {column} reaches {values[row]:.4g} m at row {row + 2}, further from the ankle "
                            f"than {what}{unit}: give positions in metres from the ankle, and check that sample")


def check_moving(path: Path, data: pd.DataFrame) -> None:
    """Every angle moves, over the trial and in each step: otherwise its phase is undefined.

    Parameters
    ----------
    path
        The trial's CSV, named in the messages.
    data
        The trial's columns, with ``frequency_hz`` (NaN between steps).

    Raises
    ------
    DataError
        If an angle does not move over the trial or in a step.
    """
    labels = data.frequency_hz.to_numpy()
    for column in ("ankle_rad", "hip_rad"):
        values = data[column].to_numpy()
        if np.ptp(values) < FLAT_RAD:
            raise DataError(f"{path}: {column} does not move ({np.degrees(np.ptp(values)):.2g} deg peak to peak "
                            "over the trial): its relative phase is undefined; check that the column holds "
                            "the joint angle")
        for f in pd.unique(labels[np.isfinite(labels)]):
            step = values[labels == f]
            if np.ptp(step) < FLAT_RAD:
                raise DataError(f"{path}: {column} does not move in the {f:g} Hz step "
                                f"({np.degrees(np.ptp(step)):.2g} deg peak to peak): its relative phase is "
                                "undefined; check the column or leave the step out")


def excursions(body: Body, q: np.ndarray, rate: float, target: np.ndarray | None = None,
                labels: np.ndarray | None = None) -> list[tuple[str, float, str]]:
    """Every way the angles ``q`` (N, 2) [rad] are not standing sway of ``body``, as (what, metres
    beyond the limit, what was seen in words):

    - "angle": an angle beyond ``DEGREES_SUSPECT`` (69 deg; no one stands so),
    - "centre of mass": the centre of mass of the swaying segments beyond the base of support
      widened by ``POSTURE_MARGIN`` (a posture no one holds standing),
    - "centre of pressure": the centre of pressure their motion implies (inverse dynamics of
      the low-passed angles, as ``dipfit.analysis.analyze``) beyond it (a motion the feet of a
      person cannot produce; a model without the saturation produces it),
    - "head": the head moving more than ``HEAD_RANGE`` times the ``target`` plus ``HEAD_SLACK_M``,

    each ignoring ``POSTURE_OUTLIERS`` of the samples of each step (``labels``, the step of each
    sample; the whole trial is one step without them): a step is judged on its own samples,
    whatever the other steps of the file. Empty when all hold.

    Parameters
    ----------
    body
        The subject's body.
    q
        Ankle and hip angles [rad], shape (N, 2).
    rate
        Sampling rate [Hz].
    target
        The target [m], shape (N,), for the head's check; None to skip it.
    labels
        The step of each sample [Hz], NaN between steps; None for one step.

    Returns
    -------
    list of tuple
        (what, metres beyond the limit, what was seen in words), one per kind of excursion.
    """
    from dipfit.metrics import butterworth
    from dipfit.model import DIP

    raw = q
    dt = 1.0 / rate
    if len(q) > 30:
        q = butterworth(q, min(POSTURE_CUTOFF_HZ, 0.4 * rate), rate)
    ankle, trunk = q[:, 0], q[:, 0] + q[:, 1]  # trunk angle from the vertical
    legs, hat, foot = body.legs, body.trunk, body.foot
    com = (legs.mass * legs.com * np.sin(ankle)
           + hat.mass * (legs.length * np.sin(ankle) + hat.com * np.sin(trunk))) / body.moving_mass
    dq = np.gradient(q, dt, axis=0)
    ddq = np.gradient(dq, dt, axis=0)
    dip = DIP(body)
    cop = np.asarray(dip.center_of_pressure(q, dq, dip.inverse_dynamics(q, dq, ddq)), float).ravel()
    head = legs.length * np.sin(ankle) + hat.length * np.sin(trunk)
    share = [100 * POSTURE_OUTLIERS, 100 * (1 - POSTURE_OUTLIERS)]
    if labels is None or not np.isfinite(labels).any():
        groups = [(None, np.ones(len(q), bool))]
    else:
        groups = [(float(f), labels == f) for f in pd.unique(labels[np.isfinite(labels)])]
    found: dict[str, tuple[float, str, list]] = {}

    def add(what, beyond, seen, step):
        if beyond <= 0:
            return
        worst, text, steps = found.get(what, (0.0, "", []))
        if beyond > worst:
            worst, text = beyond, seen
        found[what] = (worst, text, steps if step in steps else [*steps, step])

    names = ("ankle_rad", "hip_rad")
    for step, sel in groups:
        for c, name in enumerate(names):
            peak = float(np.max(np.abs(raw[sel, c])))
            add("angle", peak - DEGREES_SUSPECT, f"{name} reaches {peak:.3g} rad ({np.degrees(peak):.0f} deg), "
                f"beyond the {np.degrees(DEGREES_SUSPECT):.0f} deg of any standing posture", step)
        for name, x in (("centre of mass", com[sel]), ("centre of pressure", cop[sel])):
            margin = POSTURE_MARGIN[name] * foot.length
            low, high = np.percentile(x, share)
            for beyond, position, edge in ((high - foot.toe - margin, high, "toe"),
                                           (foot.heel - margin - low, low, "heel")):
                where = f"{abs(position):.2f} m {'in front of' if position > 0 else 'behind'} the ankle"
                add(name, beyond, f"the angles put the {name} {where}, {abs(position - getattr(foot, edge)):.2f} m "
                    f"beyond the {edge} ({getattr(foot, edge):+.3f} m)", step)
        if target is not None and len(target) == len(q):
            moved = np.subtract(*np.percentile(head[sel], share[::-1]))
            tracked = np.subtract(*np.percentile(target[sel], share[::-1]))
            add("head", moved - (HEAD_RANGE * tracked + HEAD_SLACK_M),
                f"the angles move the head {moved:.2f} m peak to peak while the target moves {tracked:.2f} m "
                f"(a trunk swinging {np.degrees(np.ptp(q[sel, 1])):.0f} deg at the hip)", step)
    out = []
    for what, (worst, text, steps) in found.items():
        if steps and steps[0] is not None:
            shown = ", ".join(f"{f:g}" for f in steps[:6]) + (", ..." if len(steps) > 6 else "")
            text = f"{text} (in {'the step' if len(steps) == 1 else f'{len(steps)} steps:'} {shown} Hz)"
        out.append((what, worst, text))
    return out


def excursion(body: Body, q: np.ndarray, rate: float, target: np.ndarray | None = None) -> tuple[float, str]:
    """The first of [`excursions`][dipfit.checks.excursions] over the whole trial as (metres beyond,
    in words); (0, "") when all hold.

    Parameters
    ----------
    body
        The subject's body.
    q
        Ankle and hip angles [rad], shape (N, 2).
    rate
        Sampling rate [Hz].
    target
        The target [m], shape (N,); None to skip the head's check.

    Returns
    -------
    tuple of (float, str)
        Metres beyond the limit and the excursion in words.
    """
    found = excursions(body, q, rate, target)
    return (found[0][1], found[0][2]) if found else (0.0, "")


def check_head_sign(path: Path, data: pd.DataFrame, body: Body, checks: str = "strict") -> list[str]:
    """Refuse a head_m that sways against the head position its own angles give (correlation
    below -0.5 about their means): one of the two has its sign reversed. Before, a trial whose
    angles were negated was analysed as it was, a CoP misfit of 0.12 m its only trace. A head
    marker off the model's head moves with it (a positive correlation, whatever its offset), so
    only a reversal is refused (a warning, returned, with ``checks="warn"``).

    Parameters
    ----------
    path
        The trial's CSV, named in the messages.
    data
        The trial's columns (SI: ``ankle_rad``, ``hip_rad``, ``target_m``, ...).
    body
        The subject's body (its height, feet and segments).
    checks
        "strict" refuses what is conclusive; "warn" returns it as a warning text instead.

    Returns
    -------
    list of str
        The warning, with ``checks="warn"``; empty otherwise.

    Raises
    ------
    DataError
        If head_m is reversed against the angles and ``checks`` is "strict".
    """
    if "head_m" not in data.columns:
        return []
    from dipfit.model import DIP

    model = DIP(body).head_position(data[["ankle_rad", "hip_rad"]].to_numpy())
    measured = data.head_m.to_numpy()
    a, b = model - model.mean(), measured - measured.mean()
    if not (np.std(a) > 0 and np.std(b) > 0):
        return []
    correlation = float(np.mean(a * b) / (np.std(a) * np.std(b)))
    if correlation < -0.5:
        message = (f"{path}: head_m sways against the head position its angles give (correlation "
                   f"{correlation:.2f}): the sign of the angles (or of head_m) is reversed; dipfit's angles "
                   "and positions are positive forward")
        if checks != "warn":
            raise DataError(message)
        return [message]
    return []


def check_standing(path: Path, data: pd.DataFrame, body: Body, rate: float, checks: str = "strict") -> list[str]:
    """Angles that are not standing sway in radians of this subject: refused when the evidence
    is conclusive, the doubts returned as warnings otherwise.

    Conclusive: the angles hold a posture or move the head as no one standing does (an angle
    beyond 69 deg, the centre of mass beyond the feet, the head far beyond the target,
    [`excursions`][dipfit.checks.excursions]) and reading a column in degrees makes every check pass: that column is
    named with numpy.radians as the fix (refused; a warning with ``checks="warn"``). Degrees
    small enough to pass the 1.2 rad check (a 1.1 deg sway written in degrees reads as 63 deg)
    are caught so. A centre of pressure beyond the feet alone proves nothing about units (a model
    without the saturation puts it there at high frequencies, noise differentiated twice
    spreads it), nor does a failure no conversion mends: those are warnings.

    Parameters
    ----------
    path
        The trial's CSV, named in the messages.
    data
        The trial's columns (SI: ``ankle_rad``, ``hip_rad``, ``target_m``, ...).
    body
        The subject's body (its height, feet and segments).
    rate
        Sampling rate [Hz].
    checks
        "strict" refuses what is conclusive; "warn" returns it as a warning text instead.

    Returns
    -------
    list of str
        The warnings (doubts, or conclusive findings with ``checks="warn"``); empty when all hold.

    Raises
    ------
    DataError
        If the angles are conclusively not radians of standing sway and ``checks`` is "strict".
    """
    q = data[["ankle_rad", "hip_rad"]].to_numpy()
    target = data.target_m.to_numpy() if "target_m" in data.columns else None
    labels = data.frequency_hz.to_numpy() if "frequency_hz" in data.columns else None
    found = excursions(body, q, rate, target, labels)
    if not found:
        return []
    telling = [text for what, _, text in found if what != "centre of pressure"]
    seen = (telling or [found[0][2]])[0]  # the first that tells the most
    problem = f"{path}: {seen}: not standing sway in radians of this subject"
    names = ("ankle_rad", "hip_rad")
    if any(what != "centre of pressure" for what, _, _ in found):
        for columns in ([0], [1], [0, 1]):
            converted = q.copy()
            converted[:, columns] = np.radians(converted[:, columns])
            if not excursions(body, converted, rate, target, labels):
                peaks = ", ".join(f"{names[c]} peaks at {np.max(np.abs(q[:, c])):.3g}" for c in columns)
                which = "it is" if len(columns) == 1 else "they are"
                message = f"{problem}; {peaks}: if {which} in degrees, convert with numpy.radians"
                if checks != "warn":
                    raise DataError(f"{message} (if the angles are right: --trust-posture, or "
                                    "read_trial(..., checks='warn'))")
                return [message]
    if not telling:
        return [f"{path}: {seen}, a motion the feet of a person cannot produce (a model without the saturation can); "
                "if these are a person's angles, check that they are forward positive and that the sidecar "
                "describes this subject"]
    return [f"{path}: {seen}: this may not be standing sway in radians of this subject; check that ankle_rad and "
            "hip_rad are in radians, the ankle the legs' angle from the vertical and the hip the trunk's relative "
            "to the legs, forward positive, and that the sidecar describes this subject"]
