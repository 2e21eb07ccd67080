"""The push action trust region (nn2mip.control.region): MIP rows and sampler projection."""

import numpy as np
import pytest
import torch

from nn2mip.control.factory import make_planner
from nn2mip.control.region import ProjectedModel, PushRegion
from nn2mip.control.rollout import predict
from nn2mip.envs.push_t import PushTEnv

S, A = 8, 4
C, C0 = PushTEnv(render_mode=None).center_map()


def lure_model():
    """y' = y + 0.2 (start - 250) on every x (resp. y) keypoint coordinate, through a ReLU layer
    that is always active: the farther the push *starts* toward the goal, the better the
    model thinks it is — the off-support exploit the region must stop."""
    torch.manual_seed(0)
    l1, l2 = torch.nn.Linear(S + A, S + A), torch.nn.Linear(S + A, S)
    with torch.no_grad():
        l1.weight.copy_(torch.eye(S + A))
        l1.bias.fill_(1000.0)  # pre-activations > 0 on the whole box: the ReLUs pass through
        w = torch.zeros(S, S + A)
        w[:, :S] = torch.eye(S)
        w[0::2, S + 0] = 0.2
        w[1::2, S + 1] = 0.2
        l2.weight.copy_(w)
        l2.bias.copy_(-1000.0 * w.sum(1) - 0.2 * 250.0 * (w[:, S:] != 0).sum(1))
    return torch.nn.Sequential(l1, torch.nn.ReLU(), l2).double()


def setup():
    return {"state_dim": S, "action_dim": A, "history": 1, "action_low": np.zeros(A),
            "action_high": np.full(A, 500.0), "action_values": None,
            "state_bounds": (np.full(S, -300.0), np.full(S, 900.0))}


def start_state():
    return PushTEnv(render_mode=None).keypoints_of_pose([250.0, 250.0, 0.3])


REGION = PushRegion((C, C0), radius=60.0, max_push=40.0)


def test_lure_model_is_what_the_test_says():
    m, y = lure_model(), start_state()
    a = np.array([[300.0, 250.0, 300.0, 250.0]])
    y1 = predict(m, y[None], np.zeros((0, A)), a)[1]
    assert np.allclose(y1[0::2] - y[0::2], 0.2 * 50) and np.allclose(y1[1::2], y[1::2])


def test_project_is_inside_idempotent_and_keeps_inside_points():
    rng = np.random.default_rng(0)
    states = rng.uniform(100, 400, (50, S))
    acts = rng.uniform(0, 500, (50, A))
    p = REGION.project(states, acts)
    assert REGION.violation(states, acts).max() > 10  # random actions mostly lie outside
    assert REGION.violation(states, p).max() <= 1e-9
    assert np.allclose(REGION.project(states, p), p)
    assert np.all(p >= 0) and np.all(p <= 500)
    # torch and numpy agree
    pt = REGION.project(torch.as_tensor(states), torch.as_tensor(acts)).numpy()
    assert np.allclose(pt, p)


def test_fit_covers_the_quantile():
    rng = np.random.default_rng(1)
    states = rng.uniform(100, 400, (400, S))
    centre = states @ C.T
    start = centre + rng.uniform(-50, 50, (400, 2))
    acts = np.concatenate([start, start + rng.uniform(-30, 30, (400, 2))], 1)
    r = PushRegion.fit(states, acts, C, C0, quantile=0.9)
    assert 40 < r.radius[0] <= 50 and 24 < r.max_push[0] <= 30
    only_start = PushRegion((C, C0), radius=r.radius, max_push=None)
    assert np.mean(only_start.violation(states, acts) <= 1e-9) == pytest.approx(0.9, abs=0.01)
    assert 0.75 < np.mean(r.violation(states, acts) <= 1e-9) < 0.9


def _plan_violation(planner, model, y, goal):
    plan = planner.plan((y[None], np.zeros((0, A))), goal)
    pred = predict(model, y[None], np.zeros((0, A)), plan)
    return float(REGION.violation(pred[:-1], plan).max()), plan


@pytest.mark.parametrize("name", ["mip", "mppi", "cem"])
def test_planners_violate_without_and_satisfy_with_the_region(name):
    model, y = lure_model(), start_state()
    goal = y + np.tile([150.0, 0.0], 4)  # far in +x: the model says "start the push at x = 500"
    kw = dict(horizon=2, time_limit=None if name != "mip" else 5.0)
    if name != "mip":
        kw["iterations"] = 5
    free = make_planner(name, model, setup(), **kw)
    v_free, _ = _plan_violation(free, model, y, goal)
    assert v_free > 50.0, f"{name} without the region should exploit the lure (violation {v_free})"
    boxed = make_planner(name, model, setup(), action_region=REGION, **kw)
    v_box, plan = _plan_violation(boxed, model, y, goal)
    assert v_box <= 1e-4, f"{name} with the region violates it by {v_box}"
    # and it still pushes toward the goal as far as the region allows (start at centre + radius)
    centre = REGION.center(y)
    assert plan[0, 0] > centre[0] + 0.8 * REGION.radius[0]
    if name == "mip":
        assert boxed.last_stats["status"] == "optimal"
        assert plan[0, 0] == pytest.approx(centre[0] + REGION.radius[0], abs=1e-3)


def test_projected_model_scores_the_projected_plan():
    model, y = lure_model(), start_state()
    plan = np.array([[500.0, 0.0, 0.0, 500.0], [0.0, 500.0, 500.0, 0.0]])
    proj = REGION.project_plan(model, y[None], np.zeros((0, A)), plan)
    a = predict(ProjectedModel(model, REGION, 1), y[None], np.zeros((0, A)), plan)
    b = predict(model, y[None], np.zeros((0, A)), proj)
    assert np.allclose(a, b)
    assert REGION.violation(b[:-1], proj).max() <= 1e-9


def test_bad_region_arguments_are_refused():
    with pytest.raises(ValueError, match="center_map"):
        PushRegion((np.zeros((3, S)), np.zeros(2)), radius=10)
    with pytest.raises(ValueError, match="positive"):
        PushRegion((C, C0), radius=0.0)


def test_end_radius_projection_and_box():
    r = PushRegion((C, C0), radius=60.0, max_push=80.0, end_radius=40.0)
    rng = np.random.default_rng(2)
    states = rng.uniform(100, 400, (100, S))
    p = r.project(states, rng.uniform(0, 500, (100, A)))
    assert r.violation(states, p).max() <= 1e-9
    assert np.abs(p[:, 2:] - states @ C.T).max() <= 40.0 + 1e-9
    lo, hi = r.action_box(states[0])
    c = r.center(states[0])
    assert np.allclose(lo, np.r_[c - 60, c - 40]) and np.allclose(hi, np.r_[c + 60, c + 40])
    assert np.all(p[0] >= lo - 1e-9) and np.all(p[0] <= hi + 1e-9)


def test_mip_with_tight_first_step_box_keeps_the_optimum():
    """The region's box bounds u_0 in the rebuild (tighter big-M): same optimal plan cost as
    without that tightening, and never more binaries."""
    model, y = lure_model(), start_state()
    goal = y + np.tile([150.0, 40.0], 4)
    r = PushRegion((C, C0), radius=60.0, max_push=40.0, end_radius=80.0)
    kw = dict(horizon=2, time_limit=5.0, warm_start=None)
    a = make_planner("mip", model, setup(), action_region=r, **kw)
    pa = a.plan((y[None], np.zeros((0, A))), goal)
    assert a.program.action_bounds_at[0][1][0] == pytest.approx(r.center(y)[0] + 60.0)
    b = make_planner("mip", model, setup(), action_region=r, **kw)
    b.action_region = _NoBox(r)  # the same rows, no step-0 box
    pb = b.plan((y[None], np.zeros((0, A))), goal)
    assert a.last_stats["status"] == b.last_stats["status"] == "optimal"
    assert a.last_stats["objective"] == pytest.approx(b.last_stats["objective"], rel=1e-6, abs=1e-6)
    assert a.last_stats["binaries"] <= b.last_stats["binaries"]
    for p in (pa, pb):
        pred = predict(model, y[None], np.zeros((0, A)), p)
        assert r.violation(pred[:-1], p).max() <= 1e-4


class _NoBox:
    def __init__(self, r):
        self.r = r

    def __getattr__(self, name):
        if name == "action_box":
            raise AttributeError(name)
        return getattr(self.r, name)


def test_mip_warm_start_check_uses_the_state_each_action_is_taken_in():
    """``_satisfies_constraints`` checks action t against predicted state t (0..H-1): at H=3
    it used to compare 2 states with 3 actions (a broadcast error on every plan). An
    in-region warm start passes; one whose later push leaves the region fails."""
    model, y = lure_model(), start_state()
    goal = y + np.tile([150.0, 0.0], 4)
    p = make_planner("mip", model, setup(), horizon=3, time_limit=5.0, action_region=REGION)
    hist = (y[None], np.zeros((0, A)))
    plan = p.plan(hist, goal)
    assert p.last_stats["status"] == "optimal"
    assert p._satisfies_constraints(hist[0], hist[1], plan, goal)
    bad = plan.copy()
    pred = predict(model, y[None], np.zeros((0, A)), plan)
    bad[2, 0] = REGION.center(pred[2])[0] + REGION.radius[0] + 30.0  # push 3 starts outside
    bad[2, 2] = bad[2, 0]
    assert not p._satisfies_constraints(hist[0], hist[1], bad, goal)
    # the solver improved on (or kept) its warm start: the plan costs no more under the model
    assert p.last_stats["warm_objective"] is not None
    assert p.last_stats["model_objective"] <= p.last_stats["warm_objective"] + 1e-6


def test_mip_reset_resets_its_warm_start_planner():
    model, y = lure_model(), start_state()
    goal = y + np.tile([150.0, 0.0], 4)
    p = make_planner("mip", model, setup(), horizon=2, time_limit=2.0, action_region=REGION)
    p.plan((y[None], np.zeros((0, A))), goal)
    assert p.warm_planner.previous is not None
    p.reset()
    assert p.warm_planner.previous is None and p.previous is None


def end_lure_model():
    """y' = y + 0.2 (end_x - 250) on every x keypoint coordinate: the model believes a push
    that *ends* farther in +x moves the T farther (the planner puts the end at the box edge)."""
    l1, l2 = torch.nn.Linear(S + A, S + A), torch.nn.Linear(S + A, S)
    with torch.no_grad():
        l1.weight.copy_(torch.eye(S + A))
        l1.bias.fill_(1000.0)
        w = torch.zeros(S, S + A)
        w[:, :S] = torch.eye(S)
        w[0::2, S + 2] = 0.2
        l2.weight.copy_(w)
        l2.bias.copy_(-1000.0 * w.sum(1) - 0.2 * 250.0 * (w[:, S:] != 0).sum(1))
    return torch.nn.Sequential(l1, torch.nn.ReLU(), l2).double()


@pytest.mark.parametrize("name", ["mip", "mppi"])
def test_adaptive_region_shrinks_after_failed_pushes_and_grows_after_good_ones(name):
    import copy

    from nn2mip.control.region import AdaptiveRegion

    model, y = end_lure_model(), start_state()
    goal = y + np.tile([150.0, 0.0], 4)
    region = PushRegion((C, C0), radius=60.0, max_push=80.0, end_radius=40.0)
    kw = dict(horizon=1, time_limit=5.0) if name == "mip" else dict(horizon=1, time_limit=None, iterations=5)
    inner = make_planner(name, model, setup(), action_region=region, **kw)
    planner = AdaptiveRegion(inner, region, model, min_scale=0.25)
    centre = region.center(y)
    history = (y[None], np.zeros((0, A)))
    ends = []
    for _ in range(4):  # the world does not move: every promised gain fails (rho = 0)
        plan = planner.plan(history, goal)
        ends.append(plan[0, 2] - centre[0])
    assert planner.last_stats["region_scale"] == 0.25
    assert planner.last_stats["rho"] == pytest.approx(0.0)
    tol = 1e-3 if name == "mip" else 0.15 * 40.0
    assert ends[0] == pytest.approx(40.0, abs=tol) and ends[1] == pytest.approx(20.0, abs=tol)
    assert ends[2] == pytest.approx(10.0, abs=tol) and ends[3] == pytest.approx(10.0, abs=tol)  # min_scale
    assert all(e <= b + 1e-6 for e, b in zip(ends, (40.0, 20.0, 10.0, 10.0)))  # inside the shrunk region
    # the model's promise comes true (the next state is the predicted one): the region grows back
    pred = predict(model, y[None], np.zeros((0, A)), plan[:1])[1]
    planner.plan((pred[None], np.zeros((0, A))), goal)
    assert planner.last_stats["rho"] == pytest.approx(1.0) and planner.last_stats["region_scale"] == 0.5
    planner.reset()
    assert planner.scale == 1.0 and np.allclose(region.end_radius, 40.0)
    assert planner.name == inner.name  # behaves as the inner planner otherwise
    with pytest.raises(ValueError, match="shrink"):
        AdaptiveRegion(inner, copy.deepcopy(region), model, shrink=1.5)
