"""BaBPlanner: the search finds known optima, its certified bounds bracket the MIP's proven optimum,
the gap shrinks with rounds, GNN models, and refusals."""

import numpy as np
import pytest
import torch

from nn2mip.control import MIPPlanner
from nn2mip.control.bab import BaBPlanner
from nn2mip.control.bab_bounds import UnsupportedCostError
from nn2mip.control.base import PlanningError
from nn2mip.control.costs import Cost
from nn2mip.control.rollout import evaluate
from nn2mip.control.toy import pwa_model


def mlp(state_dim, action_dim, hidden, seed=0, history=1):
    torch.manual_seed(seed)
    layers, d = [], history * (state_dim + action_dim)
    for h in hidden:
        layers += [torch.nn.Linear(d, h), torch.nn.ReLU()]
        d = h
    layers.append(torch.nn.Linear(d, state_dim))
    return torch.nn.Sequential(*layers).double().eval()


def test_toy_optimum_found_and_certified():
    """y' = y + u - 0.5 relu(y - 1) + 0.3 relu(-y - 1) from y0 = 0 toward 3 in two steps with
    u in [-1, 1]: the best is u = (1, 1), y = (1, 2), cost |1 - 3| + |2 - 3| = 3."""
    p = BaBPlanner(pwa_model(), horizon=2, state_dim=1, action_dim=1, action_low=-1, action_high=1,
                   time_budget=20.0, warm_fraction=0.0, batch=8)
    plan = p.plan((np.zeros(1), np.zeros((0, 1))), np.array([3.0]))
    st = p.last_stats
    assert st["status"] == "optimal" and plan == pytest.approx(np.ones((2, 1)), abs=1e-3)
    assert st["objective"] == pytest.approx(3.0, abs=1e-3)
    assert st["best_bound"] <= 3.0 + 1e-7 and st["best_bound"] >= 3.0 - 1e-3
    assert st["gap"] <= 1e-4 and st["gap_abs"] == pytest.approx(st["objective"] - st["best_bound"])


def test_toy_optimum_inside_the_box():
    """An interior optimum (goal 0.3 reachable in one step): the incumbent converges to u = 0.3
    and the gap to ~0 (tolerance 1e-6 absolute)."""
    p = BaBPlanner(pwa_model(), horizon=1, state_dim=1, action_dim=1, action_low=-1, action_high=1,
                   time_budget=20.0, warm_fraction=0.0, batch=4)
    plan = p.plan((np.zeros(1), np.zeros((0, 1))), np.array([0.3]))
    assert p.last_stats["status"] == "optimal" and plan[0, 0] == pytest.approx(0.3, abs=1e-5)
    assert p.last_stats["objective"] <= 1e-5 and p.last_stats["best_bound"] <= p.last_stats["objective"]


@pytest.mark.parametrize("norm", ["l1", "l2sq"])
def test_bounds_bracket_the_mip_optimum(norm):
    """A random 2-8-8-2 ReLU dynamics at H=2: BaB's certified bound <= the true optimum <= the
    MIP's plan cost, and the MIP's bound <= the true optimum <= BaB's incumbent."""
    model = mlp(2, 1, (8, 8), seed=3)
    cost = Cost(norm, breakpoints=64)
    kw = dict(horizon=2, state_dim=2, action_dim=1, action_low=-1.0, action_high=1.0, cost=cost)
    hist, goal = (np.array([0.2, -0.1]), np.zeros((0, 1))), np.array([0.5, 0.4])
    mip = MIPPlanner(model, state_bounds=(-50.0, 50.0), time_limit=60.0, gap=1e-6, warm_start=None, **kw)
    mip_plan = mip.plan(hist, goal)
    assert mip.last_stats["status"] == "optimal"
    mip_cost = float(evaluate(model, hist[0][None], hist[1], mip_plan[None], cost, goal)[0])
    bab = BaBPlanner(model, time_budget=30.0, max_rounds=40, warm_fraction=0.0, **kw)
    bab_plan = bab.plan(hist, goal)
    st = bab.last_stats
    assert st["best_bound"] <= mip_cost + 1e-7
    assert mip.last_stats["best_bound"] <= st["objective"] + 1e-6
    assert st["objective"] == pytest.approx(float(evaluate(model, hist[0][None], hist[1], bab_plan[None], cost,
                                                           goal)[0]))
    if norm == "l1":  # the MIP is exact for l1: BaB's incumbent is close to its optimum
        assert st["objective"] <= mip_cost + 1e-2 * (1 + mip_cost)


def test_gap_shrinks_with_rounds():
    model = mlp(3, 2, (16, 16), seed=1)
    kw = dict(horizon=2, state_dim=3, action_dim=2, time_budget=60.0, warm_fraction=0.0, batch=16, seed=0,
              search_share=0.0)  # one local round per bounding round: repeatable
    hist, goal = (np.array([0.1, 0.2, -0.3]), np.zeros((0, 2))), np.array([1.0, -0.5, 0.5])
    gaps = []
    for rounds in (1, 5, 30):
        p = BaBPlanner(model, max_rounds=rounds, **kw)
        p.plan(hist, goal)
        gaps.append(p.last_stats["gap_abs"])
        assert p.last_stats["rounds"] <= rounds and p.last_stats["subdomains"] <= 1 + 2 * 16 * rounds
    assert gaps[0] > gaps[1] > gaps[2] >= 0


def test_action_cost_and_history_two():
    """History 2 and a push-length action term: the bound stays below the sampled plans' cost and the
    incumbent is at least as good as the warm start's MPPI plan."""
    model = mlp(2, 2, (12,), seed=4, history=2)
    cost = Cost("l1", action_weight=0.2, action_diff=((0, 1),), terminal_weight=1.0)
    p = BaBPlanner(model, horizon=3, state_dim=2, action_dim=2, history=2, cost=cost, max_rounds=10,
                   time_budget=10.0, warm_fraction=0.01)
    hist = (np.array([[0.0, 0.1], [0.1, 0.2]]), np.array([[0.3, -0.2]]))
    plan = p.plan(hist, np.array([0.8, -0.4]))
    st = p.last_stats
    assert plan.shape == (3, 2) and np.all(np.abs(plan) <= 1.0)
    assert st["best_bound"] <= st["objective"] <= st["warm_objective"] + 1e-9
    rng = np.random.default_rng(0)
    samples = rng.uniform(-1, 1, (2000, 3, 2))
    costs = evaluate(model, hist[0], hist[1], samples, cost, np.array([0.8, -0.4]))
    assert st["best_bound"] <= costs.min() + 1e-7


def test_gnn_model_plans_with_a_certified_bound():
    from nn2mip.control.factory import WithFeatures
    from nn2mip.models.gnn import InteractionGNN

    torch.manual_seed(0)
    gnn = InteractionGNN(feature_dim=2, edge_hidden=[6], pusher_hidden=[6], node_hidden=[6], effect_dim=3)
    gnn = gnn.double().eval()
    feats = np.eye(2)
    model = WithFeatures(gnn, feats).double()
    kw = dict(horizon=2, state_dim=4, action_dim=4, action_low=-1.0, action_high=1.0)
    p = BaBPlanner(model, compile_model=gnn, compile_options={"n_objects": 2, "features": feats},
                   max_rounds=5, time_budget=10.0, warm_fraction=0.01, **kw)
    hist, goal = (np.array([0.1, 0.2, -0.3, 0.4]), np.zeros((0, 4))), np.array([0.5, 0.5, -0.5, -0.5])
    plan = p.plan(hist, goal)
    st = p.last_stats
    assert plan.shape == (2, 4) and st["rounds"] == 5
    samples = np.random.default_rng(1).uniform(-1, 1, (1000, 2, 4))
    costs = evaluate(model, hist[0][None], hist[1], samples, Cost(), goal)
    assert st["best_bound"] <= costs.min() + 1e-7 and st["best_bound"] <= st["objective"]


def test_refusals_are_clear():
    model = mlp(2, 1, (4,))
    kw = dict(horizon=2, state_dim=2, action_dim=1)
    # discrete values are searched (tests/control/test_bab_discrete.py); values outside the box are not
    with pytest.raises(PlanningError, match="action value"):
        BaBPlanner(model, action_values=[2.0, 3.0], action_low=-1.0, action_high=1.0, **kw)
    with pytest.raises(UnsupportedCostError, match="non-negative"):
        BaBPlanner(model, cost=Cost("l1", step_weights=-1.0), **kw)

    class Custom(Cost):
        pass

    with pytest.raises(UnsupportedCostError, match="TERM_BOUNDS"):
        BaBPlanner(model, cost=Custom(), **kw)


def test_factory_and_registry_build_bab():
    from nn2mip.control.factory import PLANNER_NAMES, make_planner
    from nn2mip.registry import planners

    assert "bab" in PLANNER_NAMES and planners.get("bab") is BaBPlanner
    setup = {"state_dim": 1, "action_dim": 1, "history": 1, "action_low": np.array([-1.0]),
             "action_high": np.array([1.0]), "action_values": None}
    p = make_planner("bab", pwa_model(), setup, horizon=2, time_limit=0.1)
    assert isinstance(p, BaBPlanner) and p.time_budget == pytest.approx(0.1)
    plan = p.plan((np.zeros(1), np.zeros((0, 1))), np.array([0.5]))
    assert plan.shape == (2, 1) and p.last_stats["best_bound"] <= p.last_stats["objective"]


def test_control_command_runs_bab(tmp_path):
    import json

    from nn2mip.cli import main

    out = tmp_path / "r.json"
    assert main(["control", "toy-pwa", "--planner", "bab,mppi", "--episodes", "1", "--steps", "3", "--horizon", "2",
                 "--time-limit", "0.1", "-o", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    steps = res["planners"]["bab"]["episodes"][0]["steps"]
    assert steps and all(s["best_bound"] <= s["objective"] + 1e-9 and s["gap"] >= 0 for s in steps)
