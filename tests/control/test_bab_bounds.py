"""Soundness of the branch-and-bound planner's cost bounds: below every sampled plan in the box,
equal to the cost at a point box, tighter on smaller boxes; the IR rollout equals the torch model."""

import numpy as np
import pytest
import torch

from nn2mip.control.bab_bounds import HorizonBounds, StepNet, cost_lower_bound
from nn2mip.control.costs import Cost
from nn2mip.control.rollout import rollout
from nn2mip.lowering import lower


def mlp(inputs, outputs, hidden, seed):
    torch.manual_seed(seed)
    layers, d = [], inputs
    for h in hidden:
        layers += [torch.nn.Linear(d, h), torch.nn.ReLU()]
        d = h
    layers.append(torch.nn.Linear(d, outputs))
    return torch.nn.Sequential(*layers).double().eval()


def setup(seed, S=3, A=2, h=1, H=3, hidden=(16, 12)):
    model = mlp(h * (S + A), S, hidden, seed)
    hb = HorizonBounds(StepNet(lower(model, passes="default")), horizon=H, state_dim=S, action_dim=A, history=h)
    rng = np.random.default_rng(seed)
    hist = (rng.normal(size=(h, S)), rng.normal(size=(h - 1, A)))
    return model, hb, hist, rng.normal(size=S)


def boxes(seed, n, nf, max_width):
    g = torch.Generator().manual_seed(seed)
    lo = -1 + 2 * torch.rand((n, nf), generator=g, dtype=torch.float64)
    hi = torch.clamp(lo + max_width * torch.rand((n, nf), generator=g, dtype=torch.float64), max=1.0)
    return lo, hi


def costs_of(model, hist, cost, goal, plans, H, A):
    acts = plans.reshape(-1, H, A)
    with torch.no_grad():
        return cost.torch(rollout(model, hist[0], hist[1], acts), goal, acts)


COSTS = [Cost("l1"), Cost("l2sq"), Cost("linf"), Cost("l1", step_weights=[0.0, 0.5, 1.0], terminal_weight=2.0),
         Cost("l1", action_weight=0.3, action_diff=((0, 1),)), Cost("l2sq", action_weight=0.1)]


def bound(cost, hb, hist, goal, lo, hi, A, backward=True):
    forms, traces = hb.unroll(hist[0], hist[1], lo, hi)
    back = (lambda lam: hb.backward(lam, traces, hist[0], hist[1])) if backward else None
    return cost_lower_bound(cost, forms, goal, lo, hi, A, backward=back)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("cost", COSTS, ids=lambda c: f"{c.norm}-a{c.action_weight}-t{c.terminal_weight}")
def test_bound_below_sampled_plans_and_exact_at_points(seed, cost):
    h = 1 + seed % 2
    model, hb, hist, goal = setup(seed, h=h)
    H, A, n = 3, 2, 12
    lo, hi = boxes(seed, n, H * A, max_width=0.2 + 0.6 * (seed % 3))
    cb = bound(cost, hb, hist, goal, lo, hi, A, backward=seed % 2 == 0 or cost.norm == "l1")
    u = torch.rand((n, 400, H * A), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    plans = lo[:, None] + u * (hi - lo)[:, None]
    plans[:, 0], plans[:, 1] = lo, hi  # the corners, where a box's extremes often are
    c = costs_of(model, hist, cost, goal, plans, H, A).reshape(n, -1)
    assert torch.all(cb.lb <= c.min(1).values + 1e-9)
    corner_cost = costs_of(model, hist, cost, goal, cb.corner, H, A)
    assert torch.all(cb.lb <= corner_cost + 1e-9)
    # a point box: every ReLU is stable, the bound is the cost (up to the outward widening)
    pt = bound(cost, hb, hist, goal, lo, lo.clone(), A)
    exact = costs_of(model, hist, cost, goal, lo, H, A)
    assert torch.allclose(pt.lb, exact, rtol=1e-6, atol=1e-6) and torch.all(pt.lb <= exact + 1e-12)


def test_back_substitution_tightens_the_forward_bound():
    """Back-substituting the cost's pieces through the unroll (CROWN) never loosens the bound (the
    best is kept) and, on small boxes of a random net, tightens it on average."""
    model, hb, hist, goal = setup(11, hidden=(32, 32))
    lo, hi = boxes(11, 24, 6, max_width=0.2)
    fwd = bound(Cost(), hb, hist, goal, lo, hi, 2, backward=False).lb
    both = bound(Cost(), hb, hist, goal, lo, hi, 2, backward=True).lb
    assert torch.all(both >= fwd - 1e-9) and float((both - fwd).mean()) > 0


def test_smaller_boxes_give_higher_bounds_on_average():
    model, hb, hist, goal = setup(7)
    H, A = 3, 2
    lo, hi = boxes(7, 32, H * A, max_width=1.0)
    mid = 0.5 * (lo + hi)
    wide = cost_lower_bound(Cost(), hb.states(hist[0], hist[1], lo, hi), goal, lo, hi, A).lb
    narrow = cost_lower_bound(Cost(), hb.states(hist[0], hist[1], lo, mid), goal, lo, mid, A).lb
    assert float((narrow - wide).mean()) > 0


def test_ir_rollout_and_forward_match_the_torch_model():
    model, hb, hist, _ = setup(2, h=2)
    plans = torch.rand((50, 3, 2), dtype=torch.float64) * 2 - 1
    ours = hb.rollout(hist[0], hist[1], plans)
    with torch.no_grad():
        ref = rollout(model, hist[0], hist[1], plans)
    assert torch.allclose(ours, ref, atol=1e-10)


def test_state_forms_contain_the_reachable_states():
    model, hb, hist, _ = setup(5, hidden=(24, 24))
    H, A = 3, 2
    lo, hi = boxes(5, 6, H * A, max_width=0.5)
    forms = hb.states(hist[0], hist[1], lo, hi)
    u = torch.rand((6, 300, H * A), dtype=torch.float64)
    plans = lo[:, None] + u * (hi - lo)[:, None]
    with torch.no_grad():
        traj = rollout(model, hist[0], hist[1], plans.reshape(-1, H, A)).reshape(6, 300, H + 1, -1)
    for t, y in enumerate(forms):
        val = traj[:, :, t + 1]
        assert torch.all(val >= y.l[:, None] - 1e-9) and torch.all(val <= y.u[:, None] + 1e-9)
        low = torch.einsum("bsn,bnk->bsk", plans, y.Al) + y.cl[:, None]
        up = torch.einsum("bsn,bnk->bsk", plans, y.Au) + y.cu[:, None]
        assert torch.all(low <= val + 1e-9) and torch.all(val <= up + 1e-9)


def test_gnn_bounds_are_sound():
    from nn2mip.control.factory import WithFeatures
    from nn2mip.models.gnn import InteractionGNN

    torch.manual_seed(1)
    gnn = InteractionGNN(feature_dim=2, edge_hidden=[8], pusher_hidden=[8], node_hidden=[8], effect_dim=4)
    gnn = gnn.double().eval()
    feats = np.eye(3, 2)
    model = WithFeatures(gnn, feats).double()
    hb = HorizonBounds(StepNet(lower(gnn, passes="default", n_objects=3, features=feats)), horizon=2,
                       state_dim=6, action_dim=4)
    hist, goal = (np.linspace(-0.5, 0.5, 6)[None], np.zeros((0, 4))), np.zeros(6)
    lo, hi = boxes(3, 8, 8, max_width=0.6)
    cb = cost_lower_bound(Cost(), hb.states(hist[0], hist[1], lo, hi), goal, lo, hi, 4)
    u = torch.rand((8, 300, 8), dtype=torch.float64)
    c = costs_of(model, hist, Cost(), goal, lo[:, None] + u * (hi - lo)[:, None], 2, 4).reshape(8, -1)
    assert torch.all(cb.lb <= c.min(1).values + 1e-9)
    pt = cost_lower_bound(Cost(), hb.states(hist[0], hist[1], lo, lo.clone()), goal, lo, lo.clone(), 4)
    assert torch.allclose(pt.lb, costs_of(model, hist, Cost(), goal, lo, 2, 4), rtol=1e-6, atol=1e-6)
