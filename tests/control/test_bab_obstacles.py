"""BaBPlanner with obstacle constraints and a push region: its certified bound <= the MIP's proven
optimum (CBC, exact obstacle rows) <= its own plan's cost, plans clear of the obstacle, the penalty
mode's bound below sampled plans, and region plans inside the region."""

import numpy as np
import pytest
import torch

from nn2mip.control import MIPPlanner
from nn2mip.control.bab import BaBPlanner
from nn2mip.control.costs import Cost
from nn2mip.control.obstacles import ObstacleConstraint
from nn2mip.control.region import ProjectedModel, PushRegion
from nn2mip.control.rollout import evaluate, predict, rollout
from nn2mip.envs.push_t_obstacles import box
from tests.control.test_bab_constraints import step_model

H = 3
HIST = (np.zeros(2), np.zeros((0, 2)))
GOAL = np.array([2.0, 0.0])


def obstacle(weight=100.0):
    # a box across the straight line from the start (0, 0) to the goal (2, 0)
    return ObstacleConstraint([box((1.0, 0.0), (0.3, 0.45))], [(0, 1)], state_dim=2, margin=0.05, weight=weight)


KW = dict(horizon=H, state_dim=2, action_dim=2, action_low=-1.0, action_high=1.0)


@pytest.fixture(scope="module")
def model():
    return step_model(2, 2, hidden=6, seed=5)


@pytest.fixture(scope="module")
def mip_optimum(model):
    cost = Cost("l1", constraints=(obstacle(),))
    mip = MIPPlanner(model, state_bounds=(-20.0, 20.0), time_limit=60.0, gap=1e-7, warm_start=None, cost=cost, **KW)
    plan = mip.plan(HIST, GOAL)
    assert mip.last_stats["status"] == "optimal"
    pred = predict(model, HIST[0][None], HIST[1], plan)
    assert float(obstacle().violation(pred)) <= 1e-5  # the MIP's plan keeps clear under the model
    return float(evaluate(model, HIST[0][None], HIST[1], plan[None], Cost("l1"), GOAL)[0])


def test_hard_mode_brackets_the_mip_optimum(model, mip_optimum):
    free = BaBPlanner(model, cost=Cost("l1"), time_budget=20.0, max_rounds=30, warm_fraction=0.0, **KW)
    free.plan(HIST, GOAL)
    assert free.last_stats["objective"] < mip_optimum - 0.05  # the obstacle is in the way: it costs
    bab = BaBPlanner(model, cost=Cost("l1", constraints=(obstacle(),)), time_budget=30.0, max_rounds=120,
                     warm_fraction=0.05, batch=32, seed=0, **KW)
    plan = bab.plan(HIST, GOAL)
    st = bab.last_stats
    assert st["feasible"] and st["penetration"] <= 1e-6 and st["constraint_mode"] == "hard"
    assert st["best_bound"] <= mip_optimum + 1e-6 <= st["objective"] + 2e-6
    assert st["objective"] == pytest.approx(float(evaluate(model, HIST[0][None], HIST[1], plan[None], Cost("l1"),
                                                           GOAL)[0]))
    assert st["pruned"] > 0 and st["objective"] <= mip_optimum * 1.05  # infeasible boxes went; the plan is close
    assert float(obstacle().violation(predict(model, HIST[0][None], HIST[1], plan))) <= 1e-6


def test_penalty_mode_bound_below_every_sampled_plan(model, mip_optimum):
    cost = Cost("l1", constraints=(obstacle(weight=3.0),))
    bab = BaBPlanner(model, cost=cost, constraint_mode="penalty", time_budget=20.0, max_rounds=40,
                     warm_fraction=0.0, **KW)
    bab.plan(HIST, GOAL)
    st = bab.last_stats
    samples = np.random.default_rng(0).uniform(-1, 1, (4000, H, 2))
    costs = evaluate(model, HIST[0][None], HIST[1], samples, cost, GOAL)
    assert st["best_bound"] <= costs.min() + 1e-7 and st["best_bound"] <= st["objective"]
    assert st["objective"] == pytest.approx(st["goal_cost"] + st["penalty"])
    # penalised, a plan may cut the corner: never worse than the exact optimum (which has no penalty)
    assert st["objective"] <= mip_optimum + 1e-6


def test_no_feasible_plan_is_reported():
    """An obstacle over everything the plans can reach: no incumbent, gap inf, the least-penalty plan."""
    model = step_model(2, 2, hidden=6, seed=5)
    con = ObstacleConstraint([box((0.0, 0.0), (9.0, 9.0))], [(0, 1)], state_dim=2, from_start=False)
    bab = BaBPlanner(model, cost=Cost("l1", constraints=(con,)), time_budget=5.0, max_rounds=5, warm_fraction=0.0,
                     **KW)
    plan = bab.plan(HIST, GOAL)
    st = bab.last_stats
    assert plan.shape == (H, 2) and not st["feasible"] and st["gap"] == np.inf
    assert st["status"] == "infeasible" and st["best_bound"] == np.inf and st["penetration"] > 1.0


def test_region_plans_stay_in_the_region_and_bound_the_mip(model):
    """Pushes as actions (start, end) of a point object: the start within 0.4 of the predicted point,
    the push at most 0.6 long; the object moves by the push's first coordinates."""
    S, A = 2, 4
    m = step_model(S, A, hidden=6, seed=2)
    region = PushRegion((np.eye(2), np.zeros(2)), radius=0.4, max_push=0.6, action_low=-3.0, action_high=3.0)
    kw = dict(horizon=2, state_dim=S, action_dim=A, action_low=-3.0, action_high=3.0)
    cost = Cost("l1", constraints=(obstacle(),))
    hist, goal = (np.zeros(S), np.zeros((0, A))), np.array([1.5, 0.2])
    mip = MIPPlanner(m, state_bounds=(-20.0, 20.0), time_limit=60.0, gap=1e-7, warm_start=None, cost=cost,
                     action_region=region, **kw)
    mip_plan = mip.plan(hist, goal)
    assert mip.last_stats["status"] == "optimal"
    mip_cost = float(evaluate(m, hist[0][None], hist[1], mip_plan[None], Cost("l1"), goal)[0])
    bab = BaBPlanner(m, cost=cost, action_region=region, time_budget=30.0, max_rounds=60, warm_fraction=0.05, **kw)
    plan = bab.plan(hist, goal)
    st = bab.last_stats
    pred = predict(m, hist[0][None], hist[1], plan)
    assert float(np.max(region.violation(pred[:-1], plan))) <= 1e-9 and st["region_violation"] <= 1e-9
    assert st["feasible"] and st["best_bound"] <= mip_cost + 1e-6 <= st["objective"] + 2e-6
    # every plan of the region costs at least the bound (random pushes, projected into the region)
    raw = torch.as_tensor(np.random.default_rng(1).uniform(-3, 3, (3000, 2, A)))
    with torch.no_grad():
        traj = rollout(ProjectedModel(m, region, 1), hist[0][None], hist[1], raw)
    proj = region.project(traj[:, :-1], raw).numpy()
    ok = obstacle().violation(traj.numpy()) <= 1e-9
    costs = evaluate(m, hist[0][None], hist[1], proj[ok], Cost("l1"), goal)
    assert ok.sum() > 100 and st["best_bound"] <= costs.min() + 1e-7


def test_factory_passes_the_region():
    from nn2mip.control.factory import make_planner

    m = step_model(2, 4, hidden=4, seed=0)
    region = PushRegion((np.eye(2), np.zeros(2)), radius=0.4, max_push=0.6, action_low=-3.0, action_high=3.0)
    setup = {"state_dim": 2, "action_dim": 4, "history": 1, "action_low": np.full(4, -3.0),
             "action_high": np.full(4, 3.0), "action_values": None}
    p = make_planner("bab", m, setup, horizon=2, time_limit=0.2, action_region=region)
    assert isinstance(p, BaBPlanner) and p.action_region is region
    plan = p.plan((np.zeros(2), np.zeros((0, 4))), np.array([1.0, 0.0]))
    assert float(np.max(region.violation(predict(m, np.zeros((1, 2)), np.zeros((0, 4)), plan)[:-1], plan))) <= 1e-9


def test_search_goes_on_until_it_finds_a_feasible_plan():
    """Start and goal inside an obstacle (no ``from_start`` allowance): the box centre and the bound's
    corner enter it, so there is no incumbent at the root; the branching finds plans that leave."""
    model = step_model(2, 2, hidden=6, seed=5)
    con = ObstacleConstraint([box((0.0, 0.0), (0.5, 0.5))], [(0, 1)], state_dim=2, from_start=False)
    bab = BaBPlanner(model, cost=Cost("l1", constraints=(con,)), time_budget=20.0, max_rounds=20, warm_fraction=0.0,
                     local_samples=0, **KW)
    plan = bab.plan(HIST, np.zeros(2))
    st = bab.last_stats
    assert st["rounds"] == 20 and st["feasible"] and st["penetration"] <= 1e-6
    assert float(con.violation(predict(model, HIST[0][None], HIST[1], plan))) <= 1e-6
    assert 0 < st["best_bound"] <= st["objective"]  # every feasible plan leaves the box: it costs
