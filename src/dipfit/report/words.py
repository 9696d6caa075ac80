"""The fixed sentences of the report: what each flag, outcome and verdict means, the columns of
``gains.csv`` (its data dictionary, the same as docs/fit.md's), and the references of the
methods paragraph."""

from __future__ import annotations

__all__ = ["FLAG_SENTENCES", "GAINS_COLUMNS", "OUTCOME_SENTENCES", "REFERENCES", "WHITENESS_SENTENCES",
           "outcome_sentence"]

#: A parameter's flag (the ``<name>_flag`` columns) in one sentence.
FLAG_SENTENCES = {
    "ok": "ok: the data determine the estimate: it is free of its bounds, its standard error is at most half of "
          "it, and the cost around it is close to quadratic (the profile check), so estimate ± 2 SE is a fair "
          "95 % interval.",
    "at_bound": "at a bound: the estimate sits on the edge of the range searched, so the bound, not the data, "
                "holds it; it is not a free estimate and its standard error means nothing.",
    "not_identifiable": "not identifiable: the data do not pin the estimate down (a standard error above half of "
                        "it, a near-null direction of the cost, or a profile far from quadratic); read the value "
                        "as unknown, not as a change of the subject's control.",
    "failed": "failed: the step was not fitted (its outcome says why), so there is no estimate to flag.",
}

#: A step's outcome (the ``outcome`` column), by its start, in one sentence.
OUTCOME_SENTENCES = {
    "converged": "converged: Ipopt met dipfit's termination test (Solve_Succeeded or Solved_To_Acceptable_Level; "
                 "the acceptable level is the test dipfit asks for, not a second-best answer).",
    "rejected: poor fit": "rejected: poor fit: the solver converged but the model explains less than half of the "
                          "angles' variance, so no gain is reported.",
    "rejected: model mismatch": "rejected: model mismatch: the residuals are not white (power at the target's time "
                                "scale above 3 times the noise's): the model misses part of the motion.",
    "rejected: unstable step": "rejected: unstable step: the fitted loop has a mode that one integration step "
                               "of the sampling interval amplifies; a higher sampling rate is needed.",
    "failed": "failed: Ipopt stopped without a solution (the words after 'failed:' say how: an iteration or time "
              "limit, no feasible point, numerical trouble); no gain is reported.",
}

#: The whiteness verdict of a step's residual (``lowband_excess`` against its limit).
WHITENESS_SENTENCES = {
    "passed": "whiteness passed: the residual is white, as measurement noise is (lowband_excess, the residual "
              "power below 2 Hz over the noise's, at most 3; about 1 for a right model).",
    "failed": "whiteness failed: the residual keeps power at the target's time scale (lowband_excess above 3): "
              "the model misses part of the motion.",
    "not tested": "whiteness not tested: the step failed before the test, or its residual is below what motion "
                  "capture resolves (noiseless data).",
}


def outcome_sentence(outcome: str) -> str:
    """The sentence of an ``outcome`` value.

    Parameters
    ----------
    outcome : str
        "converged", "rejected: ..." or "failed: ..." (gains.csv's ``outcome``).

    Returns
    -------
    str
        Its sentence from ``OUTCOME_SENTENCES`` (any "failed: ..." gets the failed one).
    """
    text = str(outcome)
    if text in OUTCOME_SENTENCES:
        return OUTCOME_SENTENCES[text]
    if text.startswith("failed"):
        return OUTCOME_SENTENCES["failed"]
    return f"{text}: the step's status, as the solver gave it."


#: The data dictionary of ``gains.csv``: (column, unit, meaning), as docs/fit.md's table.
GAINS_COLUMNS = (
    ("frequency_hz", "Hz", "the step's target frequency"),
    ("direction, visit", "-", "up or down, and which visit of the frequency (trials whose frequencies come back)"),
    ("kp_ankle, kp_hip", "N m/rad", "proportional gain of the head-tracking controller"),
    ("kd_ankle, kd_hip", "N m s/rad", "derivative gain"),
    ("stiffness_ankle, stiffness_hip", "N m/rad", "passive joint stiffness"),
    ("damping_ankle, damping_hip", "N m s/rad", "passive joint damping"),
    ("<name>_se", "as <name>", "standard error of the estimate (inf: undetermined)"),
    ("rmse_ankle_deg, rmse_hip_deg", "deg", "root-mean-square of fitted minus measured angle"),
    ("cost", "-", "the scaled least-squares cost, 1/2 sum((q - y) / 1e-3 rad)^2"),
    ("status", "-", "Ipopt's return status or dipfit's rejection, as a code (Solve_Succeeded, ...)"),
    ("outcome", "-", "status in plain words: converged (both of Ipopt's converged codes), rejected: ..., "
                     "failed: ..."),
    ("iterations", "-", "Ipopt iterations"),
    ("seconds", "s", "wall time of the step's fit"),
    ("success", "-", "True when the step's gains are reported"),
    ("message", "-", "a sentence on the fit"),
    ("<name>_flag", "-", "ok, at_bound, not_identifiable or failed"),
    ("starts, starts_agreeing", "-", "starts tried, and those that agree with the best within one standard error"),
    ("aic, bic", "-", "information criteria of the step"),
    ("whiteness_p", "-", "Ljung-Box p-value of the residuals (the smaller joint's)"),
    ("lowband_excess", "noise power", "residual power at the target's time scale over the noise's (about 1 for a "
                                      "right model; above 3 rejected)"),
    ("noise_sd_deg", "deg", "residual standard deviation"),
    ("share_mean", "-", "mean share of the head task handed to the hip, 0 to 1 (NaN without the take-over)"),
)

#: The references of the methods paragraph, by key.
REFERENCES = {
    "paper": "V. Bonnet, P. Fraisse, N. Ramdani, J. Lagarde, S. Ramdani, B. G. Bardy, \"A robotic closed-loop "
             "scheme to model human postural coordination\", IEEE/RSJ International Conference on Intelligent "
             "Robots and Systems (IROS), 2009.",
    "winter": "D. A. Winter, Biomechanics and Motor Control of Human Movement, 4th ed., Wiley, 2009 (Table 4.1, "
              "Dempster's segment data).",
    "deleva": "P. de Leva, \"Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters\", Journal of "
              "Biomechanics 29(9):1223-1230, 1996.",
    "casadi": "J. A. E. Andersson, J. Gillis, G. Horn, J. B. Rawlings, M. Diehl, \"CasADi: a software framework "
              "for nonlinear optimization and optimal control\", Mathematical Programming Computation "
              "11:1-36, 2019.",
    "ipopt": "A. Wachter, L. T. Biegler, \"On the implementation of an interior-point filter line-search algorithm "
             "for large-scale nonlinear programming\", Mathematical Programming 106:25-57, 2006.",
}
