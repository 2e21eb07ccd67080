"""Shared fixtures of the example-script smoke tests: the scripts loaded as modules and tiny settings."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

# far below --quick: a few hundred transitions and one or two epochs, so each script runs in seconds
TINY = ["--quick", "--transitions", "400", "--hidden", "16,16", "--epochs", "2", "--epochs-per-round", "1",
        "--schedule", "12,6", "--horizon", "4", "--no-progress"]


def load_example(name: str):
    """Import ``examples/<name>.py`` as a module (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def shared_work(tmp_path_factory):
    """One cache folder for both scripts, as in real use: the second reuses the first's stages."""
    return tmp_path_factory.mktemp("work")
