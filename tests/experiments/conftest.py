"""Shared settings of the experiment drivers' smoke tests: tiny sizes and one cache folder."""

import pytest

# far below --quick: a few hundred transitions and one or two epochs, so each script runs in seconds
TINY = ["--quick", "--transitions", "400", "--hidden", "16,16", "--epochs", "2", "--epochs-per-round", "1",
        "--schedule", "12,6", "--horizon", "4", "--no-progress"]


@pytest.fixture(scope="session")
def shared_work(tmp_path_factory):
    """One cache folder for both scripts, as in real use: the second reuses the first's stages."""
    return tmp_path_factory.mktemp("work")
