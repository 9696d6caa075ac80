"""The postural controller (paper section III-B, Fig. 5): gains, strategies and the closed loop.

- [`dipfit.controller.gains`][dipfit.controller.gains]: [`Gains`][dipfit.controller.gains.Gains]
  and their body-scaled defaults;
- [`dipfit.controller.terms`][dipfit.controller.terms]: what a strategy sees of the loop, the
  symbolic terms of one instant ([`LoopTerms`][dipfit.controller.terms.LoopTerms]);
- [`dipfit.controller.strategies`][dipfit.controller.strategies]: how the ankle saturation and the
  hip take-over act;
- [`dipfit.controller.passive`][dipfit.controller.passive]: the passive joints, the paper's
  linear spring-damper and the nonlinear Riener-Edrich and cubic models;
- [`dipfit.controller.loop`][dipfit.controller.loop]: [`ClosedLoop`][dipfit.controller.loop.ClosedLoop],
  which composes a body, gains, a strategy and a base of support into CasADi functions.
"""

from dipfit.controller.gains import DEFAULT_GAINS, GAIN_NAMES, NORMALISED_DEFAULTS, Gains, body_units
from dipfit.controller.loop import BASES_OF_SUPPORT, ClosedLoop
from dipfit.controller.passive import (
    PASSIVE_MODELS,
    CubicPassive,
    LinearPassive,
    Passive,
    PassiveParameter,
    RienerEdrich,
    passive_by_name,
    riener_edrich_moments,
)
from dipfit.controller.strategies import (
    STRATEGIES,
    GivenShare,
    HiddenState,
    NoSaturation,
    PaperClamp,
    PaperHip,
    Strategy,
    StrategyOutput,
    Takeover,
    strategy_by_name,
)
from dipfit.controller.terms import CopLine, LoopTerms
from dipfit.errors import ControllerError

__all__ = [
    "BASES_OF_SUPPORT",
    "DEFAULT_GAINS",
    "GAIN_NAMES",
    "NORMALISED_DEFAULTS",
    "PASSIVE_MODELS",
    "STRATEGIES",
    "ClosedLoop",
    "ControllerError",
    "CopLine",
    "CubicPassive",
    "Gains",
    "GivenShare",
    "HiddenState",
    "LinearPassive",
    "LoopTerms",
    "NoSaturation",
    "PaperClamp",
    "PaperHip",
    "Passive",
    "PassiveParameter",
    "RienerEdrich",
    "Strategy",
    "StrategyOutput",
    "Takeover",
    "body_units",
    "passive_by_name",
    "riener_edrich_moments",
    "strategy_by_name",
]
