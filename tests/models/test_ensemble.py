"""MeanEnsemble: the mean of K dynamics models, exact in the IR and in the horizon MIP."""

import numpy as np
import pytest
import torch

import nn2mip
from nn2mip.checkpoint import load_checkpoint, save_checkpoint
from nn2mip.errors import ShapeError
from nn2mip.frontends.ensemble import lower_ensemble
from nn2mip.ir import ID, RELU, ZERO
from nn2mip.models import registry
from nn2mip.models.ensemble import MeanEnsemble
from nn2mip.models.mlp import DynamicsMLP

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


def _sparse_member(seed, history=1, obs=3, act=2, hidden=(10, 6)):
    """A gated DynamicsMLP with random weights, normalisation and mixed unit kinds."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    m = DynamicsMLP(obs, act, hidden=list(hidden), history=history, gated=True).double()
    with torch.no_grad():
        for lin in (x for x in m.net if isinstance(x, torch.nn.Linear)):
            lin.weight.normal_(0, 0.6)
            lin.bias.normal_(0, 0.4)
    m.set_normalization(rng.normal(size=m.in_dim), rng.uniform(0.5, 2, m.in_dim),
                        rng.normal(size=obs), rng.uniform(0.5, 2, obs))
    for gate in m.gates():
        kinds = rng.integers(0, 3, gate.num_units)
        kinds[:3] = [RELU, ID, ZERO]
        for kind in (RELU, ID, ZERO):
            gate.fix(np.flatnonzero(kinds == kind), kind)
    return m.eval()


def test_forward_is_the_mean_and_the_lowering_is_exact():
    members = [_sparse_member(s) for s in range(3)]
    ens = MeanEnsemble(members).eval()
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(100, ens.in_dim)) * 2)
    want = torch.stack([m(x) for m in members]).mean(0)
    torch.testing.assert_close(ens(x), want)
    graph = lower_ensemble(ens)
    graph.lint()
    np.testing.assert_allclose(graph.evaluate(x.numpy()), want.detach().numpy(), rtol=0, atol=1e-9)
    # every member keeps its own units: the ensemble's ReLUs are the members' sum
    assert graph.summary().relu == ens.relu_count() == sum(m.relu_count() for m in members)
    assert graph.inputs == ["x"] and len(graph.outputs) == 1


@pytest.mark.parametrize("history", [1, 2])
def test_horizon_mip_with_fixed_actions_matches_the_torch_rollout(history):
    members = [_sparse_member(10 + s, history=history) for s in range(2)]
    ens = MeanEnsemble(members).eval()
    rng = np.random.default_rng(history)
    s_hist, a_hist = rng.uniform(-0.5, 0.5, (history, 3)), rng.uniform(-1, 1, (history - 1, 2))
    acts = rng.uniform(-1, 1, (3, 2))
    prog = nn2mip.compile(ens, horizon=3, state_dim=3, action_dim=2, history=history, state_bounds=(-60, 60),
                          action_bounds=(-1, 1), initial=(s_hist, a_hist))
    assert prog.stats["binaries"] > 0
    prog.fix_actions(acts)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    S, A = list(s_hist), list(a_hist) + list(acts)  # the flat-window contract, rolled out by hand
    with torch.no_grad():
        for t in range(len(acts)):
            S.append(ens(torch.as_tensor(np.concatenate(S[t:t + history] + A[t:t + history]))).numpy())
    want = np.stack(S[history:])
    np.testing.assert_allclose(np.asarray(sol.states)[1:], np.asarray(want), rtol=1e-6, atol=1e-6)


def test_checkpoint_round_trip(tmp_path):
    ens = MeanEnsemble([_sparse_member(s) for s in range(2)]).eval()
    assert registry.get("MeanEnsemble") is MeanEnsemble
    path = save_checkpoint(tmp_path / "ens.pt", ens, meta={"note": "two members"})
    back, meta = load_checkpoint(path)
    assert isinstance(back, MeanEnsemble) and meta["note"] == "two members"
    x = torch.randn(20, ens.in_dim, dtype=torch.float64)
    # rebuilt in float32 (as every checkpointed model), so float32 precision
    torch.testing.assert_close(back.double()(x), ens(x), rtol=1e-5, atol=1e-5)
    assert [type(m).__name__ for m in back.members] == ["DynamicsMLP", "DynamicsMLP"]


def test_bad_members_are_explained():
    with pytest.raises(ShapeError, match="at least 2 members"):
        MeanEnsemble([_sparse_member(0)])
    with pytest.raises(ShapeError, match="member 1 has history=2"):
        MeanEnsemble([_sparse_member(0), _sparse_member(1, history=2)])
    with pytest.raises(ShapeError, match="member 1 has obs_dim=4"):
        MeanEnsemble([_sparse_member(0), _sparse_member(1, obs=4)])
    with pytest.raises(ShapeError, match="models or"):
        MeanEnsemble([_sparse_member(0), "runs/model.pt"])


def test_members_must_be_flat_window_models():
    from nn2mip.errors import UnsupportedModelError

    with pytest.raises(UnsupportedModelError, match="member 1 .*Linear.* has no obs_dim"):
        MeanEnsemble([_sparse_member(0), torch.nn.Linear(5, 3)])
