"""Shared fixtures: simulated paper setups (seeded), built once per test session."""

import pytest

from planecal.models.simulate import paper_spec, simulate


@pytest.fixture(scope="session")
def paper_data():
    """The paper's Sect. 5 simulation: PUMA 560, three base-aligned planes x 40 touches."""
    return simulate(paper_spec(seed=0))


@pytest.fixture(scope="session")
def paper_data_gauge():
    """The same with a gauge plane Z2 200 mm above Z."""
    return simulate(paper_spec(gauge=True, seed=0))
