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


def test_sorting_build_holds_pushes_to_the_region_and_stays_exact(bench, small_sorting_task):
    """build() with the GNN's lowering options and the push region: the solve is optimal, its
    objective the torch cost of its plan, the root bound below it, and the region binds (the
    optimum is no better than the unrestricted one)."""
    import numpy as np

    from nn2mip.control.costs import Cost
    from nn2mip.control.rollout import evaluate, predict

    task = small_sorting_task(2)
    problem = task.problems[1]
    boxes = (task.state_bounds, task.action_bounds)
    prog, _ = bench.build(task.model, problem, 2, boxes, "bigm", "symbolic", None, {"n_objects": 2}, task.region)
    root = bench.root_bound(prog, 5.0)
    rec = bench.solve_one(prog, "cbc", 60.0, threads=1)
    assert rec["status"] == "optimal" and rec["binaries"] >= 2 * 2  # the selectors at least
    assert root <= rec["objective"] + 1e-7
    plan = np.asarray(prog.solve(solver="cbc", time_limit=60).actions, float).reshape(2, 4)
    y0, goal = problem
    hist = (y0[None], np.zeros((0, 4)))
    assert evaluate(task.model, *hist, plan[None], Cost("l1"), goal)[0] == pytest.approx(rec["objective"], abs=1e-6)
    assert np.max(task.region.violation(predict(task.model, *hist, plan)[:-1], plan)) <= 1e-5
    free, _ = bench.build(task.model, problem, 2, boxes, "bigm", "symbolic", None, {"n_objects": 2})
    assert bench.solve_one(free, "cbc", 60.0)["objective"] <= rec["objective"] + 1e-6


def test_unknown_model_name_is_refused(bench):
    with pytest.raises(SystemExit, match="unknown model 'push99'"):
        bench.main(["--models", "push99", "--horizons", "1", "--problems", "1"])


@pytest.mark.slow
def test_quick_run_of_the_sorting_model(bench, tmp_path, monkeypatch):
    """The whole sort3 path at --quick size (a minute: trains the quick GNN under tmp_path)."""
    monkeypatch.chdir(tmp_path)
    res = bench.main(["--quick", "--models", "sort3", "--formulations", "bigm", "--bounds", "symbolic"])
    assert res["models"]["sort3"]["n_objects"] == 3 and res["models"]["sort3"]["relus"] <= 8
    assert {c["horizon"] for c in res["cells"]} == {1, 2}
    assert all(not c["errors"] for c in res["cells"])
    assert sum(p["disagreements"] for p in res["problems"]) == 0
