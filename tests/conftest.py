import numpy as np
import pytest

from dichroma import config
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE


@pytest.fixture(params=config.BACKENDS)
def backend(request):
    """Runs the test once per kernel backend: the compiled twins and the NumPy references."""
    with config.kernels(request.param):
        yield request.param


@pytest.fixture
def incidence():
    """The dissertation's light positions: −90° … 90° every 0.75°."""
    return DISSERTATION_INCIDENCE.copy()


@pytest.fixture
def rng():
    return np.random.default_rng(20070323)


@pytest.fixture(scope="session")
def default_demo(tmp_path_factory):
    """The default demo (simulate → calibrate → estimate → pictures → report), run once."""
    from dichroma.demo import run

    return run(tmp_path_factory.mktemp("demo"))
