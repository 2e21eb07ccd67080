"""The sorting action trust region (nn2mip.control.sorting_region.SortingRegion)."""

import mip
import numpy as np
import pytest
import torch

from nn2mip.control.sorting_region import SortingRegion


def _region(n=3, max_push=80.0):
    return SortingRegion(n, radius=50.0, end_radius=70.0, max_push=max_push, action_low=0.0, action_high=500.0)


def _states(rng, n, batch):
    return rng.uniform(60, 440, size=(batch, 2 * n))


@pytest.mark.parametrize("max_push", [None, 80.0])
def test_projection_lands_in_the_region_and_keeps_actions_inside(max_push):
    rng = np.random.default_rng(0)
    reg = _region(3, max_push)
    s = _states(rng, 3, 200)
    a = rng.uniform(0, 500, size=(200, 4))
    p = reg.project(s, a)
    assert np.all(reg.violation(s, p) <= 1e-9)
    assert np.mean(reg.violation(s, a) > 0) > 0.5  # most random pushes were outside
    # an action already inside stays where it is
    np.testing.assert_allclose(reg.project(s, p), p, atol=1e-9)
    # torch and numpy agree
    pt = reg.project(torch.as_tensor(s), torch.as_tensor(a)).numpy()
    np.testing.assert_allclose(pt, p, atol=1e-9)


def test_projection_is_the_nearest_box_without_max_push():
    rng = np.random.default_rng(1)
    reg = _region(4, None)
    s = _states(rng, 4, 50)
    a = rng.uniform(0, 500, size=(50, 4))
    p = reg.project(s, a)
    # no point of any object's box is closer: sample many feasible points, none beats the projection
    for i in range(50):
        cand = reg.project(np.repeat(s[i:i + 1], 2000, 0), rng.uniform(0, 500, size=(2000, 4)))
        assert np.min(((cand - a[i]) ** 2).sum(1)) >= ((p[i] - a[i]) ** 2).sum() - 1e-6


def test_fit_takes_the_quantiles_of_the_pushes_at_the_nearest_object():
    rng = np.random.default_rng(2)
    s = _states(rng, 2, 500)
    k = rng.integers(2, size=500)
    c = s.reshape(500, 2, 2)[np.arange(500), k]
    off = rng.uniform(-30, 30, size=(500, 2))
    a = np.concatenate([c + off, c - off], 1)
    reg = SortingRegion.fit(s, a, n_objects=5, quantile=1.0)
    assert reg.n_objects == 5
    np.testing.assert_allclose(reg.radius, np.abs(off).max(1).max(), rtol=0.05)
    assert np.all(reg.for_objects(2).violation(s, a) <= 1e-9)


def _mip_feasible(reg, state, action) -> bool:
    """Fix the state and the action in a python-mip model with the region's rows: feasible?"""
    m = mip.Model(solver_name="CBC")
    m.verbose = 0
    S = np.array([[m.add_var(lb=float(v), ub=float(v)) for v in state]], dtype=object)
    A = np.array([[m.add_var(lb=float(v) - 1e-7, ub=float(v) + 1e-7) for v in action]], dtype=object)
    reg.add_to_mip(m, S, A)
    m.objective = mip.minimize(mip.xsum(A[0]))
    return m.optimize(max_seconds=10) in (mip.OptimizationStatus.OPTIMAL, mip.OptimizationStatus.FEASIBLE)


def test_mip_rows_accept_exactly_the_region():
    rng = np.random.default_rng(3)
    reg = _region(3)
    for _ in range(6):
        s = _states(rng, 3, 1)[0]
        a = rng.uniform(0, 500, size=4)
        p = reg.project(s[None], a[None])[0]
        assert _mip_feasible(reg, s, p)
        if reg.violation(s[None], a[None])[0] > 1e-3:
            assert not _mip_feasible(reg, s, a)


def test_mip_picks_the_object_whose_box_reaches_furthest():
    """With the start free, maximising start_x selects the rightmost object's box."""
    reg = _region(3, None)
    state = np.array([100, 200, 400, 250, 250, 300.0])
    m = mip.Model(solver_name="CBC")
    m.verbose = 0
    S = np.array([[m.add_var(lb=v, ub=v) for v in state]], dtype=object)
    A = np.array([[m.add_var(lb=0, ub=500) for _ in range(4)]], dtype=object)
    reg.add_to_mip(m, S, A)
    m.objective = mip.maximize(A[0, 0])
    assert m.optimize(max_seconds=10) == mip.OptimizationStatus.OPTIMAL
    assert A[0, 0].x == pytest.approx(450.0, abs=1e-5)
    assert [round(z.x) for z in reg.selectors[0]] == [0, 1, 0]


@pytest.mark.parametrize("horizon", [1, 2])
def test_mip_planner_with_the_region_plans_pushes_at_an_object(horizon):
    """The MIP planner (with the region-aware warm-start check) on a small GNN: its plan lies in
    the region along its own predicted states, and the MIP objective is the torch model's cost."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.rollout import evaluate, predict
    from nn2mip.control.sorting_region import region_checked_mip_class
    from nn2mip.models.gnn import InteractionGNN

    torch.manual_seed(0)
    gnn = InteractionGNN(edge_hidden=(3,), pusher_hidden=(3,), node_hidden=(3,), effect_dim=2).eval()
    gnn.set_normalization([250, 250], [100, 100], [0, 0], [10, 10])
    reg = _region(2)
    planner = region_checked_mip_class()(
        gnn, horizon=horizon, state_dim=4, action_dim=4, history=1, action_low=np.zeros(4),
        action_high=np.full(4, 500.0), cost=Cost("l1"), state_bounds=(np.zeros(4), np.full(4, 500.0)),
        time_limit=20.0, compile_model=gnn, compile_options={"n_objects": 2}, action_region=reg)
    state = np.array([[200.0, 240.0, 320.0, 260.0]])
    goal = np.array([90.0, 250.0, 410.0, 250.0])
    plan = planner.plan((state, np.zeros((0, 4))), goal)
    pred = predict(gnn, state, np.zeros((0, 4)), plan)
    assert np.all(reg.violation(pred[:-1], plan) <= 1e-5)
    st = planner.last_stats
    assert st["status"] == "optimal" and st["plan_source"] in ("solver", "warm_start")
    cost = evaluate(gnn, state, np.zeros((0, 4)), plan[None], Cost("l1"), goal)[0]
    assert cost == pytest.approx(st["objective"], rel=1e-4, abs=1e-3)
