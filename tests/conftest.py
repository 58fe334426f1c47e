import numpy as np
import pytest

from dichroma.synth import DISSERTATION_INCIDENCE


@pytest.fixture
def incidence():
    """The dissertation's light positions: −90° … 90° every 0.75°."""
    return DISSERTATION_INCIDENCE.copy()


@pytest.fixture
def rng():
    return np.random.default_rng(20070323)
