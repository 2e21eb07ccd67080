"""The MeanEnsemble frontend: members lowered by their own frontends; others refused by name."""

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import UnsupportedModelError
from nn2mip.lowering import find_frontend
from nn2mip.models.ensemble import MeanEnsemble
from nn2mip.models.mlp import DynamicsMLP


class WindowLinear(nn.Module):
    """A flat-window model (the ensemble's shape attributes) that no member frontend lowers."""

    def __init__(self):
        super().__init__()
        self.obs_dim, self.action_dim, self.history, self.in_dim = 2, 1, 1, 3
        self.lin = nn.Linear(3, 2)

    def forward(self, x):
        return self.lin(x)


def test_the_ensemble_frontend_takes_the_ensemble():
    torch.manual_seed(0)
    ens = MeanEnsemble([DynamicsMLP(2, 1, hidden=[4]), DynamicsMLP(2, 1, hidden=[3])]).double().eval()
    assert find_frontend(ens).name == "ensemble"
    assert find_frontend(ens.members[0]).name == "dynamics_mlp"
    g = nn2mip.lower(ens, input_bounds=(-1.0, 1.0))
    x = np.random.default_rng(0).uniform(-1, 1, (30, 3))
    np.testing.assert_allclose(g.evaluate(x), ens(torch.as_tensor(x)).detach().numpy(), atol=1e-9)


def test_a_member_no_frontend_lowers_is_named():
    ens = MeanEnsemble([DynamicsMLP(2, 1, hidden=[4]), WindowLinear()])
    with pytest.raises(UnsupportedModelError, match="member 1 is a WindowLinear"):
        nn2mip.lower(ens)
