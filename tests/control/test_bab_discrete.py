"""BaBPlanner's discrete branching: the sorting region (one object per push and step) and discrete
action values. The bounds stay below every feasible plan of a subdomain, the certified bound stays
below an optimum proven independently (CBC through MIPPlanner, or enumeration), and the plans
returned lie in the region or take allowed values."""

import itertools

import numpy as np
import pytest
import torch

from nn2mip.control import MIPPlanner
from nn2mip.control.bab import BaBPlanner
from nn2mip.control.costs import Cost
from nn2mip.control.rollout import evaluate, predict
from nn2mip.control.sorting_region import SortingRegion

N = 3  # objects


def pushing_mlp(n_objects=N, hidden=4, seed=0, scale=0.3):
    """``y' = y + scale * W2 relu(W1 (y, u) + b1)`` as one ReLU MLP on non-negative inputs: the
    identity passes through ReLUs (states and actions lie in [0, 10]), plus ``hidden`` random units."""
    g = torch.Generator().manual_seed(seed)
    s, a = 2 * n_objects, 4
    d = s + a
    W1 = torch.randn((hidden, d), generator=g, dtype=torch.float64) * 0.5
    b1 = torch.randn(hidden, generator=g, dtype=torch.float64)
    W2 = torch.randn((s, hidden), generator=g, dtype=torch.float64) * scale
    first = torch.nn.Linear(d, d + hidden).double()
    last = torch.nn.Linear(d + hidden, s).double()
    with torch.no_grad():
        first.weight.copy_(torch.cat([torch.eye(d, dtype=torch.float64), W1]))
        first.bias.copy_(torch.cat([torch.zeros(d, dtype=torch.float64), b1]))
        last.weight.copy_(torch.cat([torch.eye(s, d, dtype=torch.float64), W2], 1))
        last.bias.zero_()
    return torch.nn.Sequential(first, torch.nn.ReLU(), last).eval()


def region(n=N):
    return SortingRegion(n, radius=1.0, end_radius=1.2, max_push=1.5, action_low=0.0, action_high=10.0)


SCENE = np.array([2.0, 3.0, 7.0, 2.5, 5.0, 7.5])
GOAL = np.array([3.0, 3.5, 6.0, 2.0, 5.0, 6.5])


def planner_kw(h):
    return dict(horizon=h, state_dim=2 * N, action_dim=4, action_low=0.0, action_high=10.0, cost=Cost("l1"))


def _object_of(reg, states, plan):
    """Per step, the object whose box holds the push (the plan is in the region)."""
    c = reg.centers(states)  # (H, N, 2)
    a = plan[:, None, :]
    v = np.maximum(np.abs(a[..., :2] - c) - reg.radius, 0).max(-1)
    v = np.maximum(v, np.maximum(np.abs(a[..., 2:] - c) - reg.end_radius, 0).max(-1))
    return v.argmin(-1), v.min(-1)


def test_sorting_bounds_are_sound_and_exact_at_points():
    """Region plans (random plans projected along their rollouts), each with the object its pushes
    go at: for boxes around them, the cost bound with that choice and undecided is below the plan's
    cost, the region bound is 0, and the cut box still holds the plan; at a point box the bound is the
    cost, and choosing an object whose box misses step 0's push proves the region broken."""
    H, reg, model = 2, region(), pushing_mlp()
    p = BaBPlanner(model, action_region=reg, warm_fraction=0.0, **planner_kw(H))
    hist = (SCENE[None], np.zeros((0, 4)))
    rng = np.random.default_rng(0)
    raw = rng.uniform(1.0, 9.0, size=(24, H, 4))
    plans = np.stack([reg.project_plan(model, *hist, r) for r in raw])
    costs = evaluate(model, *hist, plans, Cost("l1"), GOAL)
    choices, slack = zip(*(_object_of(reg, predict(model, *hist, q)[:-1], q) for q in plans))
    choices = torch.as_tensor(np.array(choices))
    assert np.max(slack) <= 1e-9
    f = torch.as_tensor(plans.reshape(len(plans), -1))
    width = torch.as_tensor(rng.uniform(0.05, 0.8, size=f.shape))
    lo, hi = (f - width).clamp(0.0, 10.0), (f + width).clamp(0.0, 10.0)
    for k in (choices, torch.full_like(choices, -1)):
        got = {}
        cb = p.lower_bounds(hist[0], hist[1], GOAL, lo, hi, k, out=got)
        assert np.all(cb.lb.numpy() <= costs + 1e-7) and np.all(np.isfinite(cb.lb.numpy()))
        reg_lb = p.cons.lower(got["forms"], SCENE, lo, hi, k)["region"]
        assert float(reg_lb.max()) <= 1e-9
        c_lo, c_hi, ok = p.cons.shrink_choices(got["forms"], SCENE, lo, hi, k)
        assert bool(ok.all()) and bool((c_lo <= f + 1e-9).all()) and bool((f <= c_hi + 1e-9).all())
        assert float((c_hi - c_lo).sum()) < float((hi - lo).sum())  # the cut does cut
    point = p.lower_bounds(hist[0], hist[1], GOAL, f, f, choices)
    assert point.lb.numpy() == pytest.approx(costs, rel=1e-7, abs=1e-7)
    # another object at step 0 whose box misses the push: the region bound proves the break
    centres = SCENE.reshape(N, 2)
    wrong = choices.clone()
    for i, q in enumerate(plans):
        far = np.abs(q[0, :2] - centres).max(1) - reg.radius[0]
        wrong[i, 0] = int(np.argmax(far))
    got = {}
    p.lower_bounds(hist[0], hist[1], GOAL, f, f, wrong, out=got)
    reg_lb = p.cons.lower(got["forms"], SCENE, f, f, wrong)["region"].numpy()
    # at a point box the bound is the exact violation of the chosen objects' boxes
    exact = []
    for i, q in enumerate(plans):
        c = reg.centers(predict(model, *hist, q)[:-1])[np.arange(H), wrong[i].numpy()]  # (H, 2)
        v = np.maximum(np.abs(q[:, :2] - c) - reg.radius, np.abs(q[:, 2:] - c) - reg.end_radius)
        exact.append(max(float(np.maximum(v, np.abs(q[:, 2:] - q[:, :2]) - reg.max_push).max()), 0.0))
    assert reg_lb == pytest.approx(np.array(exact), abs=1e-6) and np.all(reg_lb > 1.0)


@pytest.mark.parametrize("order", ["earliest", "influence"])
def test_sorting_branches_on_the_object_first(order):
    """One round from the root: N children, one per object of a step, each cut to its object's box;
    a second round: each child split decides the other step's object (N children again)."""
    reg = region()
    for rounds in (1, 2):
        p = BaBPlanner(pushing_mlp(), action_region=reg, warm_fraction=0.0, max_rounds=rounds, local_samples=0,
                       object_order=order, batch=1, **planner_kw(2))
        p.plan((SCENE[None], np.zeros((0, 4))), GOAL)
        more = p.last_stats["subdomains"] - (1 + N)
        assert more == 0 if rounds == 1 else (more > 0 and more % N == 0)
    with pytest.raises(ValueError, match="object_order"):
        BaBPlanner(pushing_mlp(), action_region=reg, object_order="latest", **planner_kw(2))
    lo, hi, ok = p.cons.shrink_choices(None, SCENE, torch.zeros((N, 8), dtype=torch.float64),
                                       torch.full((N, 8), 10.0, dtype=torch.float64),
                                       torch.tensor([[k, -1] for k in range(N)]))
    assert bool(ok.all())
    for k in range(N):  # step 0's start box is object k's, the undecided step 1 untouched
        c = SCENE[2 * k:2 * k + 2]
        assert lo[k, :2].numpy() == pytest.approx(c - 1.0) and hi[k, :2].numpy() == pytest.approx(c + 1.0)
        assert lo[k, 4:].numpy() == pytest.approx(0.0) and hi[k, 4:].numpy() == pytest.approx(10.0)


@pytest.mark.parametrize("horizon", [1, 2])
def test_sorting_bab_brackets_the_mip_optimum(horizon):
    """CBC with the region's selector binaries proves the optimum; BaB's certified bound is below it,
    its plan (in the region) costs at least as much, and at H=1 it closes the gap to it."""
    reg, model = region(), pushing_mlp()
    kw = planner_kw(horizon)
    hist = (SCENE[None], np.zeros((0, 4)))
    mip = MIPPlanner(model, state_bounds=(-5.0, 15.0), time_limit=60.0, gap=1e-7, warm_start=None,
                     action_region=reg, **kw)
    mip_plan = mip.plan(hist, GOAL)
    assert mip.last_stats["status"] == "optimal"
    opt = float(evaluate(model, *hist, mip_plan[None], kw["cost"], GOAL)[0])
    bab = BaBPlanner(model, action_region=reg, time_budget=60.0, max_rounds=60 if horizon == 1 else 25,
                     warm_fraction=0.0, batch=32, seed=0, **kw)
    plan = bab.plan(hist, GOAL)
    st = bab.last_stats
    assert st["best_bound"] <= opt + 1e-6
    assert st["objective"] >= opt - 1e-6 * (1 + opt)
    assert st["objective"] == pytest.approx(float(evaluate(model, *hist, plan[None], kw["cost"], GOAL)[0]))
    assert float(np.max(reg.violation(predict(model, *hist, plan)[:-1], plan))) <= 1e-9
    assert st["pruned"] > 0 and st["region_violation"] <= 1e-9
    if horizon == 1:
        assert st["objective"] <= opt + 1e-3 * (1 + opt) and st["gap"] <= 1e-3


# ---- discrete action values ---------------------------------------------------------------------
VALUES = [-1.0, -0.25, 0.5, 1.0]


def small_mlp(seed=2):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 8), torch.nn.ReLU(),
                               torch.nn.Linear(8, 2)).double().eval()


def _all_plans(values, h, a):
    return np.array(list(itertools.product(values, repeat=h * a)), float).reshape(-1, h, a)


def test_discrete_bounds_are_sound_over_value_hulls():
    """Boxes that are hulls of random value ranges: each bound is below the cost of every value plan
    inside (enumerated), and at a single value plan (a point box) it is the cost."""
    H, model = 3, small_mlp()
    kw = dict(horizon=H, state_dim=2, action_dim=1, action_values=VALUES, action_low=-1.0, action_high=1.0)
    p = BaBPlanner(model, warm_fraction=0.0, **kw)
    hist, goal = (np.array([0.3, -0.2]), np.zeros((0, 1))), np.array([1.0, 0.5])
    plans = _all_plans(VALUES, H, 1)
    costs = evaluate(model, hist[0][None], hist[1], plans, Cost(), goal)
    rng = np.random.default_rng(1)
    v = np.array(VALUES)
    ends = np.sort(rng.integers(0, len(v), size=(40, H, 2)), -1)
    lo, hi = torch.as_tensor(v[ends[..., 0]]), torch.as_tensor(v[ends[..., 1]])
    lb = p.lower_bounds(hist[0], hist[1], goal, lo, hi).lb.numpy()
    flat = plans.reshape(len(plans), -1)
    for i in range(len(lb)):
        inside = np.all((flat >= lo[i].numpy()) & (flat <= hi[i].numpy()), 1)
        assert inside.any() and lb[i] <= costs[inside].min() + 1e-7
    f = torch.as_tensor(flat[:10])
    assert p.lower_bounds(hist[0], hist[1], goal, f, f).lb.numpy() == pytest.approx(costs[:10], rel=1e-7, abs=1e-7)
    # the split: halves of the values in the box, each child the hull of its half
    up, down = p._split(torch.tensor([[-1.0, -1.0]]), torch.tensor([[1.0, 0.5]]), torch.tensor([1]))
    assert float(up[0]) == -0.25 and float(down[0]) == 0.5
    assert p._round(torch.tensor([[0.3, -0.7, 0.9]])).tolist() == [[0.5, -1.0, 1.0]]


@pytest.mark.parametrize("norm", ["l1", "l2sq"])
def test_discrete_bab_is_exact_against_enumeration_and_the_mip(norm):
    """Two action dimensions, values {-1, -0.25, 0.5, 1}, H=2 (256 plans): BaB closes the gap on
    the enumerated optimum, its plan takes allowed values; CBC over the same values (exact for l1)
    proves the same optimum."""
    torch.manual_seed(5)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2)).double().eval()
    H = 2
    cost = Cost(norm, breakpoints=64)
    kw = dict(horizon=H, state_dim=2, action_dim=2, action_values=VALUES, action_low=-1.0, action_high=1.0,
              cost=cost)
    hist, goal = (np.array([0.1, 0.4]), np.zeros((0, 2))), np.array([-0.6, 0.9])
    plans = _all_plans(VALUES, H, 2)
    costs = evaluate(model, hist[0][None], hist[1], plans, cost, goal)
    opt = float(costs.min())
    bab = BaBPlanner(model, time_budget=60.0, warm_fraction=0.0, batch=8, local_samples=0, **kw)
    plan = bab.plan(hist, goal)
    st = bab.last_stats
    assert set(np.unique(plan)) <= set(VALUES)
    assert st["status"] == "optimal" and st["objective"] == pytest.approx(opt, rel=1e-9, abs=1e-9)
    assert st["best_bound"] <= opt + 1e-7 and st["subdomains"] < 2 * len(plans)
    if norm == "l1":
        mip = MIPPlanner(model, state_bounds=(-50.0, 50.0), time_limit=60.0, gap=1e-7, warm_start=None, **kw)
        mip_plan = mip.plan(hist, goal)
        assert mip.last_stats["status"] == "optimal" and set(np.unique(mip_plan)) <= set(VALUES)
        mip_cost = float(evaluate(model, hist[0][None], hist[1], mip_plan[None], cost, goal)[0])
        assert st["best_bound"] <= mip_cost + 1e-7 and mip_cost == pytest.approx(opt, abs=1e-6)


def test_discrete_bab_with_local_search_and_warm_start_takes_values():
    """The default search (MPPI warm start over the values, the local search redrawing entries) on a
    longer horizon: every plan it returns takes allowed values and its bound stays below the best of
    many random value plans; a second plan from the shifted one works as well."""
    H, model = 5, small_mlp(3)
    kw = dict(horizon=H, state_dim=2, action_dim=1, action_values=[0.0, 1.0], action_low=0.0, action_high=1.0)
    p = BaBPlanner(model, time_budget=0.6, **kw)
    hist, goal = (np.array([0.2, 0.1]), np.zeros((0, 1))), np.array([0.8, -0.3])
    for _ in range(2):
        plan = p.plan(hist, goal)
        st = p.last_stats
        assert set(np.unique(plan)) <= {0.0, 1.0} and st["best_bound"] <= st["objective"]
    plans = _all_plans([0.0, 1.0], H, 1)
    costs = evaluate(model, hist[0][None], hist[1], plans, Cost(), goal)
    assert st["best_bound"] <= costs.min() + 1e-7 and st["objective"] <= costs.min() + 1e-6 * (1 + costs.min())


def test_factory_and_control_command_build_discrete_bab(tmp_path, capsys):
    """``make_planner('bab')`` with the setup's action values, and ``nn2mip control cartpole --planner bab``
    (a small exported model of CartPole's size) plan with the values {0, 1}."""
    import json

    from nn2mip.cli import main
    from nn2mip.control.factory import make_planner

    setup = {"state_dim": 2, "action_dim": 1, "history": 1, "action_low": np.array([0.0]),
             "action_high": np.array([1.0]), "action_values": np.array([0.0, 1.0])}
    p = make_planner("bab", small_mlp(), setup, horizon=3, time_limit=0.2)
    plan = p.plan((np.zeros(2), np.zeros((0, 1))), np.array([0.5, 0.5]))
    assert set(np.unique(plan)) <= {0.0, 1.0}
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.ReLU(), torch.nn.Linear(8, 4)).eval()
    path = tmp_path / "cartpole.pt2"
    torch.export.save(torch.export.export(net, (torch.zeros(1, 5),)), str(path))
    out = tmp_path / "log.json"
    rc = main(["control", "cartpole", "--model", str(path), "--planner", "bab", "--episodes", "1", "--steps", "3",
               "--horizon", "3", "--time-limit", "0.2", "-o", str(out), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    steps = json.loads(out.read_text())["episodes"][0]["steps"]
    assert len(steps) == 3 and all(s["error"] is None and s["best_bound"] <= s["objective"] + 1e-9 for s in steps)
