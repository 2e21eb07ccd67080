"""bench/search_advantage.py: the ratio summary it reports (the planning itself is a benchmark)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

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


def test_gain_ratio_is_over_holding_still(bench):
    """gain = (still - sampler) / (still - MIP), only where the MIP gains anything."""
    rows = [{"planner": "mip", "problem": 0, "objective": 6.0, "still_cost": 10.0, "status": "optimal", "seconds": 1},
            {"planner": "mip", "problem": 1, "objective": 5.0, "still_cost": 5.0, "status": "optimal", "seconds": 1},
            {"planner": "mppi", "problem": 0, "objective": 8.0, "still_cost": 10.0},
            {"planner": "mppi", "problem": 1, "objective": 5.0, "still_cost": 5.0}]
    r = bench.ratios(rows, boot=100)
    assert r["mppi"]["problems"] == 2  # the cost ratio counts both
    assert r["mppi"]["gain"]["problems"] == 1  # problem 1: the MIP gains nothing, no gain ratio
    assert r["mppi"]["gain"]["mean"] == pytest.approx(0.5)


def test_certified_summary_compares_bounds_with_the_mip(bench):
    rows = [{"planner": "mip", "problem": 0, "objective": 10.0, "best_bound": 4.0, "status": "feasible", "seconds": 1},
            {"planner": "mip", "problem": 1, "objective": 8.0, "best_bound": 8.0, "status": "optimal", "seconds": 1},
            {"planner": "bab", "problem": 0, "objective": 10.0, "best_bound": 6.0, "gap": 0.4, "status": "feasible"},
            {"planner": "bab", "problem": 1, "objective": 8.0, "best_bound": 8.0, "gap": 0.0, "status": "optimal"},
            {"planner": "mppi", "problem": 0, "objective": 11.0}]
    r = bench.ratios(rows, boot=50)
    c = r["bab"]["certified"]
    assert c["problems"] == 2 and c["median_gap"] == pytest.approx(0.2) and c["optimal_share"] == 0.5
    assert c["median_bound_over_mip_bound"] == pytest.approx(1.25) and c["tighter_than_mip_share"] == 0.5
    assert "certified" not in r["mppi"]


def test_sorting_rows_keep_every_plan_in_the_push_region(bench, small_sorting_task):
    """plan_all with the sorting push region: every planner's plan lies in it (rows in the MIP,
    projection for the samplers), each row records it, and where the MIP proves its optimum no
    sampler's plan costs less under the model."""
    task = small_sorting_task(2, problems=2)
    probs = [((y0[None], np.zeros((0, 4))), goal) for y0, goal in task.problems]
    rows = bench.plan_all(task.model, task.setup(), probs, 1, 0.3, "bigm", 0, ("mppi", "gd", "bab"), task.region)
    assert len(rows) == 4 * 2 and all(r["error"] is None for r in rows)
    assert all(r["region_violation"] <= 1e-5 for r in rows)
    mip = {r["problem"]: r for r in rows if r["planner"] == "mip"}
    for r in rows:
        m = mip[r["problem"]]
        assert r["still_cost"] == pytest.approx(float(np.abs(probs[r["problem"]][0][0][-1] - probs[r["problem"]][1])
                                                      .sum()))
        if m["status"] == "optimal":
            assert m["objective"] <= r["objective"] + 1e-6 * (1 + abs(r["objective"]))
        if r["planner"] == "bab":  # branch and bound on the same region: a certified bound below its plan
            assert r["best_bound"] <= r["objective"] + 1e-9
            if m["status"] == "optimal":
                assert r["best_bound"] <= m["objective"] + 1e-6 * (1 + abs(m["objective"]))
    summary = bench.ratios(rows, boot=100)
    assert summary["max_region_violation"] <= 1e-5 and 0.0 <= summary["mip_solver_plan_share"] <= 1.0


@pytest.mark.slow
def test_quick_sorting_run(bench, tmp_path, monkeypatch):
    """The whole --task sorting path at --quick size (trains the quick GNN under tmp_path)."""
    monkeypatch.chdir(tmp_path)
    res = bench.main(["--quick", "--task", "sorting", "--plot", str(tmp_path / "f.png")])
    assert res["task"] == "sorting" and res["model"]["n_objects"] == 3
    assert [c["horizon"] for c in res["cases"]] == [1, 2]
    for c in res["cases"]:
        assert {"mppi", "cem", "gd"} <= {k for k, v in c["ratios"].items() if v}
        assert c["ratios"]["max_region_violation"] <= 1e-5
    assert (tmp_path / "f.png").stat().st_size > 0


def test_push_run_plans_with_a_given_checkpoint(bench, tmp_path):
    """--model: the push_t comparison on a saved checkpoint (its ReLUs counted), no training."""
    from nn2mip.checkpoint import save_checkpoint
    from nn2mip.models.mlp import DynamicsMLP

    torch.manual_seed(0)
    ranges = {"obs_min": [0.0] * 8, "obs_max": [500.0] * 8, "action_min": [0.0] * 4, "action_max": [500.0] * 4}
    path = save_checkpoint(tmp_path / "m.pt", DynamicsMLP(8, 4, hidden=[5]).double(),
                           {"obs_dim": 8, "action_dim": 4, "history": 1, "data_ranges": ranges})
    res = bench.main(["--model", str(path), "--horizons", "1", "--goals", "2", "--budgets", "0.3",
                      "--planners", "mppi", "-o", str(tmp_path / "r.json")])
    assert res["model"] == {"checkpoint": str(path), "relus": 5}
    rows = res["cases"][0]["rows"]
    assert {r["planner"] for r in rows} == {"mip", "mppi"} and len(rows) == 4
    with pytest.raises(SystemExit):
        bench.main(["--model", str(path), "--task", "cartpole", "--goals", "1"])
