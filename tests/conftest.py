"""Shared fixtures: the paper's subject, its model, and the real (PDS) recordings the tests read."""

from pathlib import Path

import pytest
from hypothesis import settings

from dipfit import DIP, Body

# Property tests draw the same examples on every run (a CI run must not fail on an example that
# no run before it drew); `pytest --hypothesis-profile=explore` draws new ones, as a developer
# should before changing a check.
settings.register_profile("default", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile("default")


# The PDS recordings (dos Santos et al. 2017, CC BY 4.0) the tests read travel with the checkout:
# two are shipped in data/human/, the rest (only what the tests use) in tests/data/pds/, each folder
# with its licence and attribution. A plain clone therefore runs these tests instead of skipping them.
PDS_FOLDERS = (Path(__file__).resolve().parents[1] / "data" / "human", Path(__file__).resolve().parent / "data" / "pds")


@pytest.fixture(scope="session")
def body() -> Body:
    """The paper's typical subject (75 kg, 1.80 m, 0.20 m foot), Winter table."""
    return Body.paper_subject()


@pytest.fixture(scope="session")
def dip(body) -> DIP:
    return DIP(body)


@pytest.fixture(scope="session")
def paper_subject_claims():
    """``evaluate_body`` of the paper's subject (its row, its per-step table): the runs behind the
    panel's first row (tests/test_bodies.py) and the README's paper-subject column
    (tests/test_readme_claims.py), computed once for both."""
    from dipfit.studies.bodies import evaluate_body

    return evaluate_body(Body.paper_subject(), transition_range=(0.35, 0.60))


def pds_path(name: str) -> Path:
    """The PDS file ``name`` (``PDS13static.txt``, ``PDS13CR1grf.txt.xz``, ...) in the checkout.

    A missing file is an error, not a skip: the data are part of the repository."""
    for folder in PDS_FOLDERS:
        if (folder / name).is_file():
            return folder / name
    raise FileNotFoundError(f"{name} is in none of {[str(f) for f in PDS_FOLDERS]}")


@pytest.fixture(scope="session")
def pds():
    """``pds(name)``: the path of a PDS file shipped with the checkout (see ``pds_path``)."""
    return pds_path
