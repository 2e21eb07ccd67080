"""Exactness: the emitted MIP computes exactly what the torch model computes.

Inputs are fixed in the MIP (compiled with box bounds, so binaries exist, then the input
variables' bounds are fixed), the MIP is solved, and its outputs are compared with the
float64 torch forward pass to 1e-6 relative. Solver tolerances are tightened to
``integer_tol = infeas_tol = 1e-9``: with the defaults (1e-6) a fractional binary lets a
big-M row drift by ``u * 1e-6``.
"""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import nn2mip
from nn2mip.ir import Graph
from nn2mip.sparsify import FixedGate as Gate  # per-unit kinds, as the sparsifier makes

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}




def random_net(seed, widths, mixed=True):
    """An nn.Sequential Linear/Gate stack, float64, with mixed unit kinds."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    layers = []
    for i in range(len(widths) - 1):
        lin = nn.Linear(widths[i], widths[i + 1])
        with torch.no_grad():
            lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) / np.sqrt(widths[i]))
            lin.bias.copy_(torch.randn(lin.bias.shape, generator=g) * 0.3)
        layers.append(lin)
        if i < len(widths) - 2:
            kinds = rng.choice(3, size=widths[i + 1], p=[0.6, 0.25, 0.15]) if mixed else np.zeros(widths[i + 1], int)
            layers.append(Gate(kinds))
    return nn.Sequential(*layers).double()


def assert_close(mip_vals, torch_vals, what=""):
    mip_vals, torch_vals = np.asarray(mip_vals), np.asarray(torch_vals)
    err = np.abs(mip_vals - torch_vals) / np.maximum(1.0, np.abs(torch_vals))
    assert err.max() <= 1e-6, f"{what}: MIP differs from torch by {err.max():.3g} (relative)"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), depth=st.integers(1, 4), data=st.data())
def test_network_outputs_match_torch(seed, depth, data):
    widths = [data.draw(st.integers(1, 8), label="input")]
    widths += [data.draw(st.integers(1, 64), label=f"hidden{i}") for i in range(depth - 1)]
    widths.append(data.draw(st.integers(1, 6), label="output"))
    net = random_net(seed, widths)
    rng = np.random.default_rng(seed + 1)
    lo = -rng.uniform(0.5, 2.0, widths[0])
    hi = rng.uniform(0.5, 2.0, widths[0])
    x = rng.uniform(lo, hi)
    passes = data.draw(st.sampled_from(["default", None]), label="passes")
    prog = nn2mip.compile(net, input_bounds=(lo, hi), passes=passes)
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    with torch.no_grad():
        y = net(torch.tensor(x)).numpy()
    assert_close(sol.outputs, y, f"widths {widths}")


def test_box_bounds_create_binaries():
    """The exactness test is not vacuous: with box bounds the MIP has binaries to get right."""
    net = random_net(3, [4, 32, 32, 2])
    prog = nn2mip.compile(net, input_bounds=(-1, 1))
    assert prog.stats["binaries"] > 10
    assert prog.stats["binaries"] == nn2mip.lower(net, input_bounds=(-1, 1)).summary().binaries


# ---------------------------------------------------------------------- horizon rollouts
class ResidualDyn(nn.Module):
    """y_{t+1} = y_t + f(window): lowers itself with a skip edge from the input."""

    def __init__(self, state_dim, action_dim, history, hidden=16, seed=0):
        super().__init__()
        self.n, self.m, self.h = state_dim, action_dim, history
        self.f = random_net(seed, [history * (state_dim + action_dim), hidden, hidden, state_dim])

    def forward(self, x):
        last = x[..., (self.h - 1) * self.n:self.h * self.n]
        return last + self.f(x)

    def nn2mip_lower(self, **_):
        from nn2mip.frontends import torch_sequential

        g: Graph = torch_sequential.lower(self.f)
        out = g.outputs[0]
        sel = np.zeros((self.n, g.node("x")["size"]))
        sel[:, (self.h - 1) * self.n:self.h * self.n] = np.eye(self.n)
        if g.nx.has_edge("x", out):
            g.nx.edges["x", out]["W"] = g.nx.edges["x", out]["W"] + sel
        else:
            g.nx.add_edge("x", out, W=sel)
        return g


def torch_rollout(model, s_hist, a_hist, actions, h):
    S, A = list(s_hist), list(a_hist) + list(actions)
    with torch.no_grad():
        for t in range(len(actions)):
            x = np.concatenate(S[t:t + h] + A[t:t + h])
            S.append(model(torch.tensor(x)).numpy())
    return np.stack(S[h - 1:])


@pytest.mark.parametrize("kind,history", [("mlp", 1), ("mlp", 2), ("residual", 1), ("residual", 3)])
def test_horizon_rollout_matches_torch(kind, history):
    n, m, H = 3, 2, 6
    if kind == "mlp":
        dyn = random_net(11 + history, [history * (n + m), 24, 24, n])
    else:
        dyn = ResidualDyn(n, m, history, seed=5 + history).double()
    rng = np.random.default_rng(history)
    s_hist = rng.uniform(-0.5, 0.5, (history, n))
    a_hist = rng.uniform(-1, 1, (history - 1, m))
    acts = rng.uniform(-1, 1, (H, m))
    prog = nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=history,
                          state_bounds=(-50, 50), action_bounds=(-1, 1), initial=(s_hist, a_hist))
    assert prog.stats["binaries"] > 0
    prog.fix_actions(acts)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    want = torch_rollout(dyn, s_hist, a_hist, acts, history)
    for t in range(H + 1):
        assert_close(sol.states[t], want[t], f"{kind} history {history}, step {t}")
    assert_close(sol.actions, acts, "actions")


def test_rollout_with_free_initial_state_box():
    """Compiled with a box for the initial state (cheap set_initial path), still exact."""
    n, m, H = 2, 1, 4
    dyn = ResidualDyn(n, m, 1, seed=2).double()
    prog = nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, state_bounds=(-20, 20), action_bounds=(-1, 1))
    y0 = np.array([0.3, -0.4])
    acts = np.array([[0.5], [-1.0], [0.2], [1.0]])
    prog.set_initial(y0, retighten=False)
    prog.fix_actions(acts)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal"
    assert_close(sol.states, torch_rollout(dyn, [y0], [], acts, 1), "box-initial rollout")
