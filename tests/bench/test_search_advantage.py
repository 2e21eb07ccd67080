"""bench/search_advantage.py: the ratio summary it reports (the planning itself is a benchmark)."""

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "search_advantage.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("search_advantage", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ratios_are_per_problem_sampler_over_mip(bench):
    rows = [{"planner": "mip", "problem": 0, "objective": 2.0, "status": "optimal", "seconds": 0.5},
            {"planner": "mip", "problem": 1, "objective": 4.0, "status": "feasible", "seconds": 1.0},
            {"planner": "mppi", "problem": 0, "objective": 3.0},
            {"planner": "mppi", "problem": 1, "objective": 4.0},
            {"planner": "cem", "problem": 0, "objective": None},  # a failed plan is left out, not counted as 0
            {"planner": "cem", "problem": 1, "objective": 2.0}]
    r = bench.ratios(rows, boot=200)
    assert r["mppi"]["problems"] == 2
    assert r["mppi"]["mean"] == pytest.approx((1.5 + 1.0) / 2)
    assert r["mppi"]["median"] == pytest.approx(1.25)
    assert r["mppi"]["mip_better_share"] == pytest.approx(0.5)
    lo, hi = r["mppi"]["mean_interval_95"]
    assert 1.0 <= lo <= r["mppi"]["mean"] <= hi <= 1.5
    assert r["cem"]["problems"] == 1 and r["cem"]["mean"] == pytest.approx(0.5)
    assert r["gd"] is None
    assert r["mip_proven_optimal_share"] == pytest.approx(0.5)
