"""Exported programs through the whole compiler: the solved MIP matches torch (1e-6 relative).

A residual state-action model ``y + f(y, u)`` exported with ``torch.export`` is compiled
once as a plain network (inputs fixed) and as horizon-unrolled dynamics (actions fixed),
and compared with the torch forward pass / rollout.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip

torch.set_num_threads(1)
F64 = torch.float64
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}  # see tests/test_exactness.py


class ResidualYU(nn.Module):
    """``y_{t+1} = y + 0.5 * denorm(f(norm(cat(y, u))))``, two inputs (state, action)."""

    def __init__(self, n=3, m=2, h=12, seed=0):
        super().__init__()
        torch.manual_seed(seed)
        self.f = nn.Sequential(nn.Linear(n + m, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, n))
        self.register_buffer("mu", torch.randn(n + m) * 0.1)
        self.register_buffer("sd", torch.rand(n + m) + 0.5)
        self.register_buffer("out_sd", torch.rand(n) + 0.5)

    def forward(self, y, u):
        x = (torch.cat([y, u], dim=-1) - self.mu) / self.sd
        return y + 0.5 * self.f(x) * self.out_sd


def exported(seed=0, n=3, m=2):
    model = ResidualYU(n, m, seed=seed).to(F64).eval()
    ep = torch.export.export(model, (torch.zeros(1, n, dtype=F64), torch.zeros(1, m, dtype=F64)))
    return model, ep


def rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exported_network_mip_matches_torch(seed):
    model, ep = exported(seed)
    rng = np.random.default_rng(seed)
    prog = nn2mip.compile(ep, input_bounds=(-1.5, 1.5))
    assert prog.stats["binaries"] > 0  # not vacuous
    x = rng.uniform(-1.5, 1.5, size=5)
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    with torch.no_grad():
        want = model(torch.tensor(x[None, :3]), torch.tensor(x[None, 3:])).numpy().ravel()
    assert rel_err(sol.outputs, want) <= 1e-6


def test_exported_dynamics_rollout_matches_torch():
    n, m, H = 3, 2, 5
    model, ep = exported(3, n, m)
    rng = np.random.default_rng(3)
    y0 = rng.uniform(-0.5, 0.5, n)
    acts = rng.uniform(-1, 1, (H, m))
    prog = nn2mip.compile(ep, horizon=H, state_dim=n, action_dim=m, state_bounds=(-20, 20),
                          action_bounds=(-1, 1), initial=y0)
    prog.fix_actions(acts)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    states = [y0]
    with torch.no_grad():
        for t in range(H):
            states.append(model(torch.tensor(states[-1][None]), torch.tensor(acts[t][None])).numpy().ravel())
    assert rel_err(sol.states, np.stack(states)) <= 1e-6
