"""nn2mip.experiments.pruning: the L1 pruning of dynamics models."""


import numpy as np
import torch

import nn2mip
from nn2mip.experiments.pruning import gated_copy, prune_l1_dynamics
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.sparsify import count_relus


def _model(seed=0):
    torch.manual_seed(seed)
    m = DynamicsMLP(3, 2, hidden=[10, 6], history=2)
    m.set_normalization(np.arange(10) * 0.1, np.linspace(0.5, 2, 10), np.ones(3) * 0.2, np.ones(3) * 0.3)
    return m.eval()


def test_gated_copy_computes_the_same_function():
    m = _model()
    g = gated_copy(m)
    x = torch.randn(50, m.in_dim)
    assert count_relus(g) == 16
    torch.testing.assert_close(g(x), m(x))


def _windows(model, n=64, seed=0):
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, model.history + 2, model.obs_dim, generator=gen)
    act = torch.randn(n, model.history + 1, model.action_dim, generator=gen)
    return obs, act


def test_pruning_without_fine_tuning_drops_the_lowest_l1_units_exactly():
    m = _model()
    data = _windows(m)
    spec = prune_l1_dynamics(m, data, data, [8, 4], epochs_per_round=0, lr=1e-3, progress=False)
    assert spec.relu_counts == [16, 8, 4]
    # the reference: the full model with the same units' outgoing weights zeroed
    ref = gated_copy(m)
    lins = [x for x in ref.net if isinstance(x, torch.nn.Linear)]
    p8 = spec.models[1]
    assert p8.hidden == [5, 3]  # the same ratio in both layers
    with torch.no_grad():
        # each layer keeps the units with the largest incoming L1 norms (5 of 10, 3 of 6), scored
        # on the weights before any column is removed (nn2mip.sparsify.prune.prune_to)
        keep2 = torch.argsort(lins[1].weight.abs().sum(1), descending=True)[:3]
        keep1 = torch.argsort(lins[0].weight.abs().sum(1), descending=True)[:5]
        mask1 = torch.zeros(10, dtype=torch.bool)
        mask1[keep1] = True
        lins[1].weight[:, ~mask1] = 0
        mask2 = torch.zeros(6, dtype=torch.bool)
        mask2[keep2] = True
        lins[2].weight[:, ~mask2] = 0
    x = torch.randn(40, m.in_dim)
    torch.testing.assert_close(p8(x), ref(x))
    # normalisation and history survive, and the pruned model lowers to the same function
    assert p8.history == 2 and torch.equal(p8.in_std, m.in_std)
    g = nn2mip.lower(p8, (-5.0, 5.0))
    xs = np.random.default_rng(0).uniform(-2, 2, (30, m.in_dim))
    np.testing.assert_allclose(g.evaluate(xs), p8(torch.as_tensor(xs, dtype=torch.float32)).detach().numpy(),
                               rtol=1e-4, atol=1e-4)


def test_pruning_fine_tunes_on_the_rollout_loss():
    m = _model()
    data = _windows(m, n=128)
    spec = prune_l1_dynamics(m, data, data, [6], epochs_per_round=30, lr=1e-2, progress=False, batch_size=32)
    untuned = prune_l1_dynamics(m, data, data, [6], epochs_per_round=0, lr=1e-2, progress=False)
    assert spec.val_errors[1] < untuned.val_errors[1]
