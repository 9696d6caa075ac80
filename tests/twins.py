"""Random adults the project does not contain, drawn the way the fit's calibration draws them
(both anthropometric tables, 48-110 kg, feet 0.20-0.30 m, gains within 25 % of the body's
defaults). Tests that share a draw share its compiled model code too."""

from __future__ import annotations

import numpy as np

from dipfit import Body, Gains

TABLES = ("winter", "deleva", "deleva-female")


def random_body(seed: int, k: int) -> tuple[Body, Gains]:
    """(body, gains) of the ``k``-th draw of ``seed``."""
    rng = np.random.default_rng([seed, k])
    mass, foot = rng.uniform(48, 110), rng.uniform(0.20, 0.30)
    height = float(np.clip(np.sqrt(mass / rng.uniform(19, 28)), 1.50, 1.95))
    body = Body.from_anthropometrics(mass, height, foot_length=foot, table=TABLES[k % 3])
    return body, Gains.from_vector(Gains.default_for(body).to_vector() * rng.uniform(0.75, 1.25, 8))
