"""Shared pieces of the bench tests: loading a bench script, a small sorting task."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _load_bench(name: str):
    """``bench/<name>.py`` as a module, registered under ``name`` (the scripts import their
    siblings by that name, e.g. ``sorting_task``)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@pytest.fixture(scope="session")
def load_bench():
    """``load_bench(name)``: ``bench/<name>.py`` as a module (see :func:`_load_bench`)."""
    return _load_bench


@pytest.fixture
def small_sorting_task():
    """``make(n=2, problems=2)``: bench/sorting_task.py's SortingTask on an untrained small GNN
    (no training), with a sorting push region and start scenes near the centre."""
    def make(n: int = 2, problems: int = 2):
        from nn2mip.control.sorting_region import SortingRegion
        from nn2mip.models.gnn import InteractionGNN

        torch.manual_seed(0)
        gnn = InteractionGNN(edge_hidden=(3,), pusher_hidden=(3,), node_hidden=(3,), effect_dim=2).double().eval()
        gnn.set_normalization([250, 250], [100, 100], [0, 0], [10, 10])
        region = SortingRegion(n, radius=40.0, end_radius=60.0, max_push=80.0, action_low=0.0, action_high=500.0)
        rng = np.random.default_rng(0)
        goal = np.tile([100.0, 250.0], n)
        probs = [(rng.uniform(180, 320, size=2 * n), goal) for _ in range(problems)]
        return _load_bench("sorting_task").SortingTask(
            model=gnn, relus=9, n_objects=n, state_bounds=(np.zeros(2 * n), np.full(2 * n, 500.0)),
            action_bounds=(np.zeros(4), np.full(4, 500.0)), region=region, problems=probs)

    return make
