"""bench/solve.py: the per-cell summary and the root bound it reports."""

import importlib.util
from pathlib import Path

import pytest
import torch
from torch import nn

BENCH = Path(__file__).resolve().parents[2] / "bench" / "solve.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_solve", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cell_summary_counts_proofs_within_each_limit(bench):
    rows = [{"status": "optimal", "wall_s": 0.5, "root_gap": 0.1, "gap": 0.0, "binaries": 10},
            {"status": "optimal", "wall_s": 5.0, "root_gap": 0.3, "gap": 0.0, "binaries": 12},
            {"status": "feasible", "wall_s": 60.0, "root_gap": None, "gap": 0.2, "binaries": 14}]
    s = bench.cell_summary(rows)
    assert s["proven_within_1s"] == pytest.approx(1 / 3)
    assert s["proven_within_10s"] == pytest.approx(2 / 3)
    assert s["median_time_to_optimal_s"] is None  # not every problem proven: no median time to optimality
    assert s["median_root_gap"] == pytest.approx(0.2)
    assert s["median_binaries"] == 12


def test_root_bound_is_a_valid_bound_below_the_optimum(bench):
    """The root LP bound of a minimisation lies at or below the proven optimum."""
    import nn2mip

    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    prog = nn2mip.compile(net, horizon=2, state_dim=2, action_dim=1, state_bounds=([-3, -3], [3, 3]),
                          action_bounds=([-1], [1]), initial=[0.5, -0.5])
    prog.minimize_distance([1.0, 1.0], norm="l1")
    root = bench.root_bound(prog, 5.0)
    sol = prog.solve(time_limit=30)
    assert sol.status == "optimal"
    assert root <= sol.objective + 1e-7
