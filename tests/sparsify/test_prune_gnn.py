"""L1 channel pruning of the sorting GNN (nn2mip.sparsify.prune.prune_gnn_to / prune_gnn_l1)."""

import copy

import numpy as np
import pytest
import torch

from nn2mip.models.gnn import InteractionGNN, rollout_loss
from nn2mip.sparsify.prune import _gnn_layers, allocate, prune_gnn_l1, prune_gnn_to
from nn2mip.sparsify.training import SparsifyError


def _gnn(seed=0, width=6, gated=True):
    torch.manual_seed(seed)
    m = InteractionGNN(gated=gated, edge_hidden=(width, width, width), pusher_hidden=(width, width),
                       node_hidden=(width, width, width), effect_dim=4)
    m.set_normalization([250, 250], [80, 90], [0.5, -0.3], [7, 9])
    return m.eval()


def _x(n, batch=16, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, InteractionGNN.input_dim(n), generator=g) * 500


def _masked_copy(model, budget):
    """The original model with the pruned units' outgoing weights zeroed: what pruning must compute."""
    m = copy.deepcopy(model)
    layers = _gnn_layers(m)
    hidden = [lin for _, lins in layers for lin in lins[:-1]]
    kept = allocate([lin.weight.detach().abs().sum(1).numpy() for lin in hidden], budget)
    k = 0
    with torch.no_grad():
        for _, lins in layers:
            for i in range(len(lins) - 1):
                drop = np.setdiff1d(np.arange(lins[i].out_features), kept[k + i])
                lins[i + 1].weight[:, torch.as_tensor(drop, dtype=torch.long)] = 0.0
            k += len(lins) - 1
    return m


@pytest.mark.parametrize("budget", [40, 17, 8])
def test_pruned_gnn_keeps_the_budget_and_computes_the_masked_network(budget):
    full = _gnn()
    pruned = prune_gnn_to(full, budget)
    assert pruned.relu_count() == budget
    # every one of the 8 hidden layers keeps at least one unit while the budget allows
    assert min(pruned.edge_hidden + pruned.pusher_hidden + pruned.node_hidden) >= 1
    ref = _masked_copy(full, budget)
    for n in (2, 3, 5):
        x = _x(n)
        with torch.no_grad():
            assert torch.allclose(pruned(x), ref(x), atol=1e-4)
            # and it is not the unpruned model (the test can fail)
            assert not torch.allclose(pruned(x), full(x), atol=1e-4)


def test_pruned_gnn_lowers_exactly_for_several_object_counts():
    import nn2mip
    from nn2mip.frontends.gnn import _xy_bounds

    pruned = prune_gnn_to(_gnn(seed=3), 12).double()
    for n in (2, 4):
        D = InteractionGNN.input_dim(n)
        g = nn2mip.lower(pruned, _xy_bounds((0.0, 500.0), D), n_objects=n)
        x = _x(n, 8, seed=n).double()
        with torch.no_grad():
            want = pruned(x).numpy()
        got = g.evaluate(x.numpy())
        got = got if isinstance(got, np.ndarray) else np.concatenate([np.asarray(v) for v in got], -1)
        np.testing.assert_allclose(got, want, atol=1e-7)


def test_prune_gnn_l1_spectrum_and_errors():
    full = _gnn(width=8)
    B = 64
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(B, 2, 4, generator=g) * 500
    act = torch.rand(B, 1, 4, generator=g) * 500
    data = [(obs, act)]
    spec = prune_gnn_l1(full, data, data, [30, 10], epochs_per_round=2, lr=1e-3, loss_fn=rollout_loss,
                        progress=False)
    assert spec.relu_counts == [64, 30, 10] and spec.budgets == [64, 30, 10]
    assert all(np.isfinite(spec.val_errors))
    assert spec.meta["method"] == "l1_prune" and len(spec.meta["rounds"]) == 2
    with pytest.raises(SparsifyError, match="strictly decreasing"):
        prune_gnn_l1(full, data, data, [10, 30], epochs_per_round=1, lr=1e-3, loss_fn=rollout_loss,
                     progress=False)
    with pytest.raises(SparsifyError, match="InteractionGNN"):
        prune_gnn_to(torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.ReLU(), torch.nn.Linear(3, 1)), 2)
