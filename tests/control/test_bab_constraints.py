"""Soundness of the obstacle and push-region bounds of branch and bound: below the penalty, the
violation and the region violation of every sampled plan in each box, exact at point boxes, and
the region's root box holds every projected plan."""

import numpy as np
import pytest
import torch

from nn2mip.control.bab_bounds import HorizonBounds, StepNet, UnsupportedCostError
from nn2mip.control.bab_constraints import ConstraintBounds, violations
from nn2mip.control.obstacles import ObstacleConstraint
from nn2mip.control.region import ProjectedModel, PushRegion
from nn2mip.control.rollout import rollout
from nn2mip.envs.push_t_obstacles import box
from nn2mip.lowering import lower


def step_model(S, A, hidden=12, seed=0):
    """A one-layer ReLU net equal to ``y + u (on the first A entries) + 0.3 W relu(random)``: the skip
    part as ``relu(z) - relu(-z)`` so that it stays an nn.Sequential (points move, ReLUs bend)."""
    torch.manual_seed(seed)
    skip = torch.zeros(S, S + A)
    skip[:, :S] = torch.eye(S)
    skip[:min(A, S), S:S + min(A, S)] = torch.eye(min(A, S))
    rnd = torch.nn.Linear(S + A, hidden)
    first = torch.nn.Linear(S + A, 2 * S + hidden)
    first.weight.data = torch.cat([skip, -skip, rnd.weight.data])
    first.bias.data = torch.cat([torch.zeros(2 * S), rnd.bias.data])
    last = torch.nn.Linear(2 * S + hidden, S)
    last.weight.data = torch.cat([torch.eye(S), -torch.eye(S), 0.3 * torch.randn(S, hidden)], 1)
    last.bias.data = 0.05 * torch.randn(S)
    return torch.nn.Sequential(first, torch.nn.ReLU(), last).double().eval()


def model_and_bounds(seed, S=4, A=2, H=3):
    model = step_model(S, A, seed=seed)
    hb = HorizonBounds(StepNet(lower(model, passes="default")), horizon=H, state_dim=S, action_dim=A)
    return model, hb


def constraint(S=4, A=2, **kw):
    # two points of the state (entries (0, 1) and (2, 3)), two boxes, action points on u itself
    polys = [box((0.5, 0.0), (0.4, 0.3)), box((-0.6, 0.4), (0.3, 0.3), angle=0.4)]
    return ObstacleConstraint(polys, [(0, 1), (2, 3)], state_dim=S, margin=0.05, weight=7.0,
                              action_points=np.eye(2)[None].repeat(1, 0) if A == 2 else None, **kw)


def sample_in(lo, hi, n, seed):
    g = torch.Generator().manual_seed(seed)
    u = torch.rand((lo.shape[0], n, lo.shape[1]), generator=g, dtype=lo.dtype)
    return lo[:, None] + u * (hi - lo)[:, None]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("kw", [{}, {"from_start": False}, {"max_step": 0.4}], ids=["start", "plain", "step"])
def test_constraint_bounds_below_sampled_plans_and_exact_at_points(seed, kw):
    S, A, H = 4, 2, 3
    model, hb = model_and_bounds(seed, S, A, H)
    con = constraint(**kw)
    cb = ConstraintBounds((con,), None, horizon=H, state_dim=S, action_dim=A)
    rng = np.random.default_rng(seed)
    y0 = rng.uniform(-0.8, 0.8, S)
    hist = (y0[None], np.zeros((0, A)))
    g = torch.Generator().manual_seed(seed)
    n_box = 24
    lo = -1 + 2 * torch.rand((n_box, H * A), generator=g, dtype=torch.float64)
    hi = torch.clamp(lo + 0.6 * torch.rand((n_box, H * A), generator=g, dtype=torch.float64), max=1.0)
    got = cb.lower(hb.states(hist[0], hist[1], lo, hi), y0, lo, hi)
    plans = sample_in(lo, hi, 300, seed)  # (B, n, nf)
    acts = plans.reshape(-1, H, A)
    with torch.no_grad():
        traj = rollout(model, hist[0], hist[1], acts)
    pen, viol = violations((con,), traj, acts)
    pen, viol = pen.reshape(n_box, -1), viol.reshape(n_box, -1)
    assert torch.all(got["penalty"] <= pen.min(1).values + 1e-9)
    assert torch.all(got["violation"] <= viol.min(1).values + 1e-9)
    assert torch.all(got["region"] == 0)
    assert pen.max() > 0  # the scenes do collide somewhere: the check has teeth
    # at point boxes the forms are exact: the bounds are the values
    pts = plans[:, 0]
    got = cb.lower(hb.states(hist[0], hist[1], pts, pts), y0, pts, pts)
    with torch.no_grad():
        traj = rollout(model, hist[0], hist[1], pts.reshape(-1, H, A))
    pen, viol = violations((con,), traj, pts.reshape(-1, H, A))
    assert got["penalty"] == pytest.approx(pen, abs=1e-7) and got["violation"] == pytest.approx(viol, abs=1e-7)
    assert float((got["penalty"] > 0).float().mean()) > 0.1  # several of the points collide


def test_penalty_bound_tightens_where_every_plan_collides():
    """A box of plans that drive the point into an obstacle and keep it there: a positive bound."""
    S, A, H = 4, 2, 2
    model, hb = model_and_bounds(0, S, A, H)
    con = ObstacleConstraint([box((0.0, 0.0), (2.0, 2.0))], [(0, 1)], state_dim=S, from_start=False)
    cb = ConstraintBounds((con,), None, horizon=H, state_dim=S, action_dim=A)
    y0 = np.zeros(S)
    lo = torch.full((1, H * A), -0.05, dtype=torch.float64)
    hi = -lo
    got = cb.lower(hb.states(y0[None], np.zeros((0, A)), lo, hi), y0, lo, hi)
    assert float(got["penalty"][0]) > 1.0 and float(got["violation"][0]) > 1.0


def region(S=4):
    C = np.zeros((2, S))
    C[0, 0] = C[1, 1] = 1.0
    return PushRegion((C, np.zeros(2)), radius=0.3, max_push=0.4, end_radius=0.5, action_low=-5.0, action_high=5.0)


@pytest.mark.parametrize("seed", range(3))
def test_region_bounds_and_root_box_hold_every_plan_of_the_region(seed):
    S, A, H = 4, 4, 3
    model, hb = model_and_bounds(seed, S, A, H)
    reg = region(S)
    cb = ConstraintBounds((), reg, horizon=H, state_dim=S, action_dim=A)
    y0 = np.random.default_rng(seed).uniform(-0.5, 0.5, S)
    hist = (y0[None], np.zeros((0, A)))
    lo0 = torch.full((1, H * A), -5.0, dtype=torch.float64)  # the region's action box (the centre stays inside)
    lo, hi = cb.tighten(lambda a, b: hb.states(hist[0], hist[1], a, b), y0, lo0, -lo0)
    assert float((hi - lo)[0, :A].max()) <= 1.0 + 1e-9  # u_0 at the known state: within radius + max_push
    raw = sample_in(lo0, -lo0, 3000, seed)[0].reshape(-1, H, A)
    with torch.no_grad():
        traj = rollout(ProjectedModel(model, reg, 1), hist[0], hist[1], raw)
    proj = reg.project(traj[:, :-1], raw).reshape(-1, H * A)
    assert np.max(reg.violation(traj[:, :-1].numpy(), proj.reshape(-1, H, A).numpy())) <= 1e-9
    assert torch.all(proj >= lo - 1e-9) and torch.all(proj <= hi + 1e-9)
    # the rows' bound: below the region violation of every plan in each box, 0 for boxes of region plans
    g = torch.Generator().manual_seed(seed)
    blo = -1 + 2 * torch.rand((16, H * A), generator=g, dtype=torch.float64)
    bhi = torch.clamp(blo + 0.5 * torch.rand((16, H * A), generator=g, dtype=torch.float64), max=1.0)
    got = cb.lower(hb.states(hist[0], hist[1], blo, bhi), y0, blo, bhi)["region"]
    plans = sample_in(blo, bhi, 200, seed + 1).reshape(-1, H, A)
    with torch.no_grad():
        traj = rollout(model, hist[0], hist[1], plans)
    v = reg.violation(traj[:, :-1].numpy(), plans.numpy()).max(-1).reshape(16, -1).min(1)
    assert np.all(got.numpy() <= v + 1e-9) and float(got.max()) > 0
    pts = proj[:5]
    got = cb.lower(hb.states(hist[0], hist[1], pts, pts), y0, pts, pts)["region"]
    assert float(got.max()) <= 1e-7


def test_refuses_other_constraints_and_regions():
    with pytest.raises(UnsupportedCostError, match="ObstacleConstraint"):
        ConstraintBounds((object(),), None, horizon=1, state_dim=2, action_dim=2)

    class Other(PushRegion):
        pass

    with pytest.raises(UnsupportedCostError, match="PushRegion"):
        ConstraintBounds((), Other(*_region_args()), horizon=1, state_dim=4, action_dim=4)


def _region_args():
    C = np.zeros((2, 4))
    return ((C, np.zeros(2)), 0.3)
