"""The planners on nn2mip's own DynamicsMLP (normalised, residual, history 2): the MIP's
objective is the torch rollout's, and never worse than the samplers' at gap 0."""

import numpy as np
import pytest
import torch

from nn2mip.control import CEM, MPPI, Cost, MIPPlanner
from nn2mip.control.rollout import evaluate, predict
from nn2mip.models import mlp as models


def _model():
    torch.manual_seed(1)
    m = models.DynamicsMLP(obs_dim=2, action_dim=1, hidden=[4], history=2, residual=True)
    m.set_normalization(torch.full((6,), 0.1), torch.full((6,), 2.0), torch.zeros(2), torch.full((2,), 0.5))
    return m.eval()


def test_mip_on_dynamics_mlp_matches_torch_and_beats_samplers():
    model = _model()
    hist = (np.array([[0.1, -0.2], [0.3, 0.0]]), np.array([[0.2]]))
    goal = np.array([1.0, -1.0])
    cost = Cost("l1")
    kw = dict(horizon=3, state_dim=2, action_dim=1, history=2, cost=cost)
    p = MIPPlanner(model, state_bounds=(-10.0, 10.0), gap=0.0, time_limit=20.0, **kw)
    plan = p.plan(hist, goal)
    st = p.last_stats
    assert st["status"] == "optimal"
    assert st["objective"] == pytest.approx(st["model_objective"], abs=1e-4)
    np.testing.assert_allclose(p.last_solution.states, predict(model, *hist, plan), atol=1e-4)
    for s in (MPPI(model, seed=0, **kw), CEM(model, seed=0, **kw)):
        s.plan(hist, goal)
        assert st["model_objective"] <= s.last_stats["objective"] + 1e-4, s.name
    assert evaluate(model, *hist, plan[None], cost, goal)[0] == pytest.approx(st["model_objective"])
