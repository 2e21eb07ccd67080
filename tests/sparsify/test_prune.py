"""The L1 channel-pruning baseline: counts, allocation, exactness of unit removal."""

import numpy as np
import pytest
import torch

import nn2mip
from nn2mip.sparsify import PrunedMLP, SparseMLP, prune_l1
from nn2mip.sparsify.prune import allocate, prune_to, to_pruned_mlp


def test_allocate_prunes_every_layer_by_the_same_ratio_keeping_largest_l1():
    rng = np.random.default_rng(0)
    scores = [rng.random(96), rng.random(192), rng.random(192), rng.random(96)]
    kept = allocate(scores, 24)
    assert [len(k) for k in kept] == [4, 8, 8, 4]
    for s, k in zip(scores, kept):
        assert set(k) == set(np.argsort(-s)[:len(k)])
    assert [len(k) for k in allocate(scores, 25)] in ([5, 8, 8, 4], [4, 9, 8, 4], [4, 8, 9, 4], [4, 8, 8, 5])
    assert [len(k) for k in allocate(scores, 4)] == [1, 1, 1, 1]
    assert [len(k) for k in allocate(scores, 6)] == [1, 2, 2, 1]
    kept = allocate(scores, 2)  # fewer units than layers: some layer ends empty
    assert sum(len(k) for k in kept) == 2


def test_prune_to_equals_masking_the_removed_units():
    torch.manual_seed(0)
    net = to_pruned_mlp(SparseMLP(3, 2, [8, 6]))
    small = prune_to(net, 5)
    assert small.relu_count() == 5
    # the pruned model computes the original with the removed units' outputs set to zero
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    scores = [m.weight.detach().abs().sum(1).numpy() for m in lins[:-1]]
    kept = allocate(scores, 5)
    x = torch.randn(16, 3)
    h = x
    with torch.no_grad():
        for i, m in enumerate(lins[:-1]):
            h = torch.relu(m(h))
            mask = torch.zeros(m.out_features)
            mask[torch.as_tensor(kept[i])] = 1
            h = h * mask
        ref = lins[-1](h)
        assert torch.allclose(small(x), ref, atol=1e-6)


def test_prune_l1_spectrum_counts_and_compiles():
    torch.manual_seed(0)
    X = torch.rand(128, 2) * 2 - 1
    Y = torch.relu(X[:, :1] - X[:, 1:])
    spec = prune_l1(SparseMLP(2, 1, [12, 12]), (X, Y), (X, Y), schedule=[10, 4, 2, 1], epochs_initial=3,
                    epochs_per_round=2, batch_size=64, progress=False)
    assert spec.budgets == [24, 10, 4, 2, 1]
    assert spec.relu_counts == [24, 10, 4, 2, 1]
    assert all(isinstance(m, PrunedMLP) for m in spec.models)
    assert spec.models[2].config()["hidden"] and sum(spec.models[2].config()["hidden"]) == 4
    for k in (4, 2, 1):
        g = nn2mip.lower(spec[k], input_bounds=(-np.ones(2), np.ones(2)))
        assert g.summary().binaries <= k
        with torch.no_grad():
            assert np.allclose(g.evaluate(X.numpy()), spec[k](X).numpy(), atol=1e-5)


def test_pruned_spectrum_round_trips(tmp_path):
    torch.manual_seed(0)
    X = torch.rand(64, 2)
    spec = prune_l1(SparseMLP(2, 1, [6, 6]), (X, X[:, :1]), (X, X[:, :1]), schedule=[3, 1], epochs_initial=1,
                    epochs_per_round=1, progress=False)
    spec.save(tmp_path)
    back = type(spec).load(tmp_path)
    for a, b in zip(spec.models, back.models):
        assert torch.equal(a(X), b(X))


def test_prune_l1_rejects_non_mlps():
    from nn2mip.sparsify import SparsifyError

    with pytest.raises(SparsifyError, match="MLP"):
        prune_l1(torch.nn.Sequential(torch.nn.ReLU()), (torch.zeros(2, 1), torch.zeros(2, 1)),
                 (torch.zeros(2, 1), torch.zeros(2, 1)), schedule=[1], progress=False)
