"""bench/obstacles_open_loop.py: the plan scores, the ratio summary and the targets it reports
(the planning itself is a benchmark)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

BENCH = Path(__file__).resolve().parents[2] / "bench" / "obstacles_open_loop.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("obstacles_open_loop", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_score_charges_the_penetration_at_the_penalty_weight(bench):
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.envs.push_t_obstacles import box

    # a model that does not move the state: only the pusher's path can enter the box
    model = torch.nn.Sequential(torch.nn.Linear(2 + 2, 2)).double()
    model[0].weight.data = torch.cat([torch.eye(2), torch.zeros(2, 2)], 1).double()
    model[0].bias.data.zero_()
    con = ObstacleConstraint([box((5.0, 5.0), (1.0, 1.0))], [(0, 1)], state_dim=2,
                             action_points=np.eye(2)[None], action_margin=0.5)
    hist, goal = (np.zeros((1, 2)), np.zeros((0, 2))), np.array([1.0, 1.0])
    clear = bench.score(model, con, 100.0, hist, goal, np.zeros((2, 2)))
    assert clear["clear"] and clear["penetration"] == 0 and clear["cost"] == pytest.approx(clear["goal_cost"])
    assert clear["goal_cost"] == pytest.approx(4.0)  # |0 - 1| + |0 - 1| at both steps
    inside = bench.score(model, con, 100.0, hist, goal, np.array([[5.0, 5.2], [0.0, 0.0]]))
    assert not inside["clear"] and inside["penetration"] == pytest.approx(1.3)  # 1 + 0.5 - 0.2 from the top face
    assert inside["cost"] == pytest.approx(inside["goal_cost"] + 100.0 * 1.3)


def rows():
    r = []
    for s, (mip, bab, mppi) in enumerate([(10.0, 9.0, 10.0), (20.0, 18.0, 30.0), (None, 5.0, 5.0)]):
        r += [{"planner": "mip", "scene": s, "horizon": 10, "cost": mip, "goal_cost": mip, "clear": True,
               "seconds": 2.0, "status": "optimal" if s == 0 else "feasible", "gap": 0.0 if s == 0 else 0.5}]
        r += [{"planner": "bab", "scene": s, "horizon": 10, "cost": bab, "goal_cost": bab, "clear": True,
               "seconds": 2.0, "status": "feasible", "gap": 0.1}]
        r += [{"planner": "mppi", "scene": s, "horizon": 10, "cost": mppi, "goal_cost": mppi - 1, "clear": s != 1,
               "seconds": 2.0, "status": "feasible", "gap": None}]
    r[6].pop("cost")  # scene 2's MIP failed
    return r


def test_summary_is_per_scene_ratio_to_mppi(bench):
    s = bench.summarize(rows(), boot=200)
    assert s["bab"]["ratio_to_mppi_median"] == pytest.approx(0.9)  # 0.9, 0.6, 1.0
    assert s["bab"]["ratio_to_mppi_mean"] == pytest.approx((0.9 + 0.6 + 1.0) / 3)
    lo, hi = s["bab"]["ratio_mean_interval_95"]
    assert 0.6 <= lo <= s["bab"]["ratio_to_mppi_mean"] <= hi <= 1.0
    assert s["mip"]["errors"] == 1 and s["mip"]["plans"] == 3 and s["mip"]["optimal_share"] == pytest.approx(1 / 3)
    assert s["mppi"]["clear_share"] == pytest.approx(2 / 3) and s["mppi"]["ratio_to_mppi_median"] == 1.0
    assert s["mppi"]["gap_median"] is None and s["mip"]["gap_median"] == pytest.approx(0.5)  # 0, 0.5, 0.5


def test_targets_compare_with_mppi_and_the_proven_mip(bench):
    t = bench.targets(rows(), 10)
    assert t["evaluated"] and t["ten_percent_below"] and t["mip_proved_scenes"] == [0]
    assert t["bab_worse_than_proved_mip"] == [] and t["met"]
    worse = rows()
    worse[1]["cost"] = 10.5  # BaB above the MIP's proven optimum on scene 0
    t = bench.targets(worse, 10)
    assert t["bab_worse_than_proved_mip"] == [0] and not t["met"]
    assert bench.targets(rows(), 5) == {"evaluated": False}


def test_a_crashing_planner_is_an_error_not_the_end(bench):
    import os

    class Planner:
        last_stats = {"status": "optimal"}

        def plan(self, hist, goal):
            if goal == "abort":
                os.abort()  # as CBC's SIGABRT
            if goal == "raise":
                raise ValueError("no plan")
            return np.ones((2, 1))

    plan, st = bench.plan_forked(Planner(), None, "fine")
    assert plan.shape == (2, 1) and st == {"status": "optimal"}
    with pytest.raises(RuntimeError, match="ValueError: no plan"):
        bench.plan_forked(Planner(), None, "raise")
    with pytest.raises(RuntimeError, match="exit code -6"):
        bench.plan_forked(Planner(), None, "abort")


def test_quick_run_on_a_scene_preset_with_its_margin(bench, tmp_path):
    out = tmp_path / "summary.json"
    res = bench.main(["--quick", "--scene", "wall", "--margin", "45", "--clearance", "20", "--planners", "mppi,gd",
                      "-o", str(out)])
    assert res["scene"] == "wall" and res["margin"] == 45.0 and res["clearance"] == 20.0
    assert [c["horizon"] for c in res["cases"]] == [2]
    assert set(res["cases"][0]["summary"]) == {"mppi", "gd"}
    assert out.exists()
    from nn2mip.envs.push_t_obstacles import SceneError

    with pytest.raises(SceneError, match="unknown scene"):
        bench.main(["--quick", "--scene", "maze", "--planners", "mppi"])
