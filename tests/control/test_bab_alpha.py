"""alpha-CROWN in the branch-and-bound planner's cost bounds: never below CROWN's, below every
sampled plan's cost, exact at point boxes, slopes kept in [0, 1], and BaB's certified bound
with it below the optimum the MIP proves."""

import numpy as np
import pytest
import torch

from nn2mip.control import MIPPlanner
from nn2mip.control.bab import BaBPlanner
from nn2mip.control.bab_bounds import cost_lower_bound
from nn2mip.control.costs import Cost
from nn2mip.control.rollout import evaluate
from tests.control.test_bab import mlp
from tests.control.test_bab_bounds import boxes, costs_of, setup


def bound(cost, hb, hist, goal, lo, hi, A, iters, record=None, pieces=True):
    """``cost_lower_bound`` with back-substitution and ``iters`` alpha-CROWN steps; ``record`` (a
    list) receives every slope tensor the back-substitution is called with."""
    forms, traces = hb.unroll(hist[0], hist[1], lo, hi)

    def back(lam, alphas=None):
        if record is not None and alphas is not None:
            record.extend(v.detach().clone() for d in alphas for v in d.values())
        return hb.backward(lam, traces, hist[0], hist[1], alphas)

    return cost_lower_bound(cost, forms, goal, lo, hi, A, backward=back, slopes=hb.crown_slopes(traces),
                            alpha_iters=iters, alpha_pieces=pieces)


COSTS = [Cost("l1"), Cost("l2sq"), Cost("l1", step_weights=[0.0, 0.5, 1.0], terminal_weight=2.0),
         Cost("l1", action_weight=0.3, action_diff=((0, 1),)), Cost("l2sq", action_weight=0.1)]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("cost", COSTS, ids=lambda c: f"{c.norm}-a{c.action_weight}-t{c.terminal_weight}")
def test_alpha_bound_is_sound_and_never_below_crown(seed, cost):
    h = 1 + seed % 2  # history 1 and 2
    model, hb, hist, goal = setup(seed, h=h, hidden=(16, 12))
    H, A, n = 3, 2, 10
    lo, hi = boxes(seed, n, H * A, max_width=0.3 + 0.6 * (seed % 3))
    crown = bound(cost, hb, hist, goal, lo, hi, A, 0)
    seen = []
    alpha = bound(cost, hb, hist, goal, lo, hi, A, 8, record=seen)
    assert torch.all(alpha.lb >= crown.lb)
    assert seen and all(float(v.min()) >= 0.0 and float(v.max()) <= 1.0 for v in seen)
    u = torch.rand((n, 400, H * A), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    plans = lo[:, None] + u * (hi - lo)[:, None]
    plans[:, 0], plans[:, 1] = lo, hi
    c = costs_of(model, hist, cost, goal, plans, H, A).reshape(n, -1)
    assert torch.all(alpha.lb <= c.min(1).values + 1e-9)
    assert torch.all(alpha.lb <= costs_of(model, hist, cost, goal, alpha.corner, H, A) + 1e-9)
    # a point box: the bound is the cost (every ReLU stable: no slope to move)
    pt = bound(cost, hb, hist, goal, lo, lo.clone(), A, 8)
    exact = costs_of(model, hist, cost, goal, lo, H, A)
    assert torch.allclose(pt.lb, exact, rtol=1e-6, atol=1e-6) and torch.all(pt.lb <= exact + 1e-12)


@pytest.mark.parametrize("pieces", [False, True])
def test_alpha_tightens_wide_boxes(pieces):
    """On wide boxes of a random net (many unstable ReLUs) the optimised slopes raise the bound on
    average, and the cost's pieces (entries of unknown sign start at slope 0) raise it further."""
    model, hb, hist, goal = setup(3, hidden=(32, 32))
    lo, hi = boxes(3, 16, 6, max_width=1.5)
    crown = bound(Cost(), hb, hist, goal, lo, hi, 2, 0).lb
    alpha = bound(Cost(), hb, hist, goal, lo, hi, 2, 20, pieces=pieces).lb
    assert float((alpha - crown).mean()) > 0
    if pieces:
        slopes_only = bound(Cost(), hb, hist, goal, lo, hi, 2, 20, pieces=False).lb
        assert float((alpha - slopes_only).mean()) >= 0


def test_alpha_without_back_substitution_is_crown():
    """linf has no linear pieces to back-substitute: alpha_iters changes nothing."""
    model, hb, hist, goal = setup(1)
    lo, hi = boxes(1, 6, 6, max_width=0.8)
    a = bound(Cost("linf"), hb, hist, goal, lo, hi, 2, 0).lb
    b = bound(Cost("linf"), hb, hist, goal, lo, hi, 2, 5).lb
    assert torch.equal(a, b)


@pytest.mark.parametrize("iters,root_iters,rounds", [(10, None, None), (10, None, 0), (0, 50, None)],
                         ids=["every-round", "root-and-first", "root-only"])
def test_bab_with_alpha_brackets_the_mip_optimum(iters, root_iters, rounds):
    """A random 2-8-8-2 ReLU dynamics at H=2 (as tests/control/test_bab.py): with alpha-CROWN (every
    round, or the root only) BaB's certified bound <= the optimum CBC proves <= BaB's plan cost,
    and its bound is at least CROWN's run's with the same rounds."""
    model = mlp(2, 1, (8, 8), seed=3)
    cost = Cost("l1")
    kw = dict(horizon=2, state_dim=2, action_dim=1, action_low=-1.0, action_high=1.0, cost=cost)
    hist, goal = (np.array([0.2, -0.1]), np.zeros((0, 1))), np.array([0.5, 0.4])
    mip = MIPPlanner(model, state_bounds=(-50.0, 50.0), time_limit=60.0, gap=1e-6, warm_start=None, **kw)
    mip_plan = mip.plan(hist, goal)
    assert mip.last_stats["status"] == "optimal"
    mip_cost = float(evaluate(model, hist[0][None], hist[1], mip_plan[None], cost, goal)[0])
    common = dict(time_budget=30.0, max_rounds=6, warm_fraction=0.0, search_share=0.0, batch=4, **kw)
    crown = BaBPlanner(model, alpha_root_iters=0, **common)  # CROWN throughout
    crown.plan(hist, goal)
    bab = BaBPlanner(model, alpha_iters=iters, alpha_root_iters=root_iters, alpha_rounds=rounds, **common)
    plan = bab.plan(hist, goal)
    st = bab.last_stats
    assert st["best_bound"] <= mip_cost + 1e-7
    assert mip.last_stats["best_bound"] <= st["objective"] + 1e-6
    assert st["objective"] == pytest.approx(float(evaluate(model, hist[0][None], hist[1], plan[None], cost, goal)[0]))
    root = crown.lower_bounds(hist[0], hist[1], goal, torch.full((1, 2), -1.0, dtype=torch.float64),
                              torch.full((1, 2), 1.0, dtype=torch.float64))
    root_alpha = bab.lower_bounds(hist[0], hist[1], goal, torch.full((1, 2), -1.0, dtype=torch.float64),
                                  torch.full((1, 2), 1.0, dtype=torch.float64), alpha_iters=bab.alpha_root_iters)
    assert float(root_alpha.lb[0]) >= float(root.lb[0])


def test_history_two_planner_with_alpha_stays_below_sampled_plans():
    model = mlp(2, 2, (12,), seed=4, history=2)
    cost = Cost("l1", action_weight=0.2, action_diff=((0, 1),), terminal_weight=1.0)
    p = BaBPlanner(model, horizon=3, state_dim=2, action_dim=2, history=2, cost=cost, max_rounds=4,
                   time_budget=10.0, warm_fraction=0.01, alpha_iters=6)
    hist = (np.array([[0.0, 0.1], [0.1, 0.2]]), np.array([[0.3, -0.2]]))
    p.plan(hist, np.array([0.8, -0.4]))
    samples = np.random.default_rng(0).uniform(-1, 1, (2000, 3, 2))
    costs = evaluate(model, hist[0], hist[1], samples, cost, np.array([0.8, -0.4]))
    assert p.last_stats["best_bound"] <= costs.min() + 1e-7


def test_bad_alpha_options_are_refused():
    from nn2mip.errors import Nn2mipError

    model = mlp(2, 1, (4,))
    with pytest.raises(Nn2mipError, match="alpha_root_share"):
        BaBPlanner(model, horizon=2, state_dim=2, action_dim=1, alpha_root_share=0.0)
    with pytest.raises(ValueError, match="alpha_iters"):
        BaBPlanner(model, horizon=2, state_dim=2, action_dim=1, alpha_iters=-1)
    with pytest.raises(ValueError, match="alpha_lr"):
        BaBPlanner(model, horizon=2, state_dim=2, action_dim=1, alpha_iters=3, alpha_lr=0.0)
    with pytest.raises(ValueError, match="alpha_root_iters"):
        BaBPlanner(model, horizon=2, state_dim=2, action_dim=1, alpha_root_iters=-2)


def test_a_passed_deadline_leaves_crowns_bound():
    """No step starts after ``alpha_deadline``: a deadline already passed gives CROWN's bound."""
    model, hb, hist, goal = setup(3, hidden=(32, 32))
    lo, hi = boxes(3, 8, 6, max_width=1.5)
    forms, traces = hb.unroll(hist[0], hist[1], lo, hi)
    back = lambda lam, alphas=None: hb.backward(lam, traces, hist[0], hist[1], alphas)  # noqa: E731
    late = cost_lower_bound(Cost(), forms, goal, lo, hi, 2, backward=back, slopes=hb.crown_slopes(traces),
                            alpha_iters=50, alpha_deadline=0.0).lb
    assert torch.equal(late, bound(Cost(), hb, hist, goal, lo, hi, 2, 0).lb)


def test_factory_passes_the_alpha_options():
    from nn2mip.control.factory import make_planner
    from nn2mip.control.toy import pwa_model

    setup_ = {"state_dim": 1, "action_dim": 1, "history": 1, "action_low": np.array([-1.0]),
              "action_high": np.array([1.0]), "action_values": None}
    p = make_planner("bab", pwa_model(), setup_, horizon=2, time_limit=0.2, alpha_iters=5, alpha_root_iters=7,
                     alpha_rounds=1, alpha_lr=0.2)
    assert (p.alpha_iters, p.alpha_root_iters, p.alpha_rounds, p.alpha_lr) == (5, 7, 1, 0.2)
    p.plan((np.zeros(1), np.zeros((0, 1))), np.array([0.5]))
    assert p.last_stats["best_bound"] <= p.last_stats["objective"] + 1e-9
