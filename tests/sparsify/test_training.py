"""Objective terms: the regularisers' values and what the optimiser trains."""

import pytest
import torch

from nn2mip.sparsify import SparseMLP, SparsifyError, fit, gate_regularizer, weight_regularizer
from nn2mip.sparsify.training import check_data, mse_loss, objective


def test_weight_regularizer_is_per_tensor_mean_l1_plus_l2_without_biases_or_logits():
    net = SparseMLP(3, 2, [4, 5])
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    expected = sum(m.weight.abs().mean() + (m.weight ** 2).mean() for m in lins)
    assert torch.allclose(weight_regularizer(net), expected)
    with torch.no_grad():
        for m in lins:
            m.bias.fill_(100.0)  # biases are not regularised
        net.gates[0].logits.fill_(50.0)  # nor are the gate logits
    assert torch.allclose(weight_regularizer(net), expected)


def test_gate_regularizer_sums_pi_over_free_units_only():
    net = SparseMLP(2, 1, [3, 2])
    with torch.no_grad():
        net.gates[0].logits.copy_(torch.log(torch.tensor([[0.5, 0.3, 0.2]] * 3)))
        net.gates[1].logits.copy_(torch.log(torch.tensor([[0.1, 0.6, 0.3]] * 2)))
    r, i = gate_regularizer(net)
    assert float(r.detach()) == pytest.approx(3 * 0.5 + 2 * 0.1, abs=1e-5)
    assert float(i.detach()) == pytest.approx(3 * 0.3 + 2 * 0.6, abs=1e-5)
    net.gates[0].fix([0, 1], "zero")
    r, i = gate_regularizer(net)
    assert float(r.detach()) == pytest.approx(0.5 + 2 * 0.1, abs=1e-5)
    assert float(i.detach()) == pytest.approx(0.3 + 2 * 0.6, abs=1e-5)


def test_objective_adds_the_weighted_terms():
    torch.manual_seed(0)
    net = SparseMLP(2, 1, [4]).eval()
    batch = (torch.randn(8, 2), torch.randn(8, 1))
    total, loss = objective(net, batch, mse_loss, lam_relu=0.1, lam_id=0.01, lam_reg=0.5)
    r, i = gate_regularizer(net)
    assert torch.allclose(total, loss + 0.1 * r + 0.01 * i + 0.5 * weight_regularizer(net))
    assert torch.allclose(loss, torch.mean((net(batch[0]) - batch[1]) ** 2))


def test_fit_lowers_the_loss_and_trains_free_logits_only():
    torch.manual_seed(0)
    X = torch.rand(256, 2) * 2 - 1
    Y = (X[:, :1] - 0.5 * X[:, 1:]).abs()
    net = SparseMLP(2, 1, [16])
    net.gates[0].fix(slice(None), "relu")
    before = mse_loss(net, (X, Y)).item()
    logits0 = net.gates[0].logits.detach().clone()
    fit(net, (X, Y), 30, lr=1e-2, batch_size=64, lam_relu=1.0)
    assert mse_loss(net.eval(), (X, Y)).item() < 0.5 * before
    assert torch.equal(net.gates[0].logits, logits0)  # all units fixed: the logits do not move
    net.gates[0].unfix()
    fit(net, (X, Y), 5, lr=1e-2, lr_gates=0.1, batch_size=64, lam_relu=1.0)
    assert not torch.equal(net.gates[0].logits, logits0)


def test_bad_data_errors_say_what_is_accepted():
    import numpy as np

    with pytest.raises(SparsifyError, match="torch tensors"):
        check_data((np.zeros((3, 2)), np.zeros((3, 1))), "train_data")
    with pytest.raises(Exception, match="disagree"):
        check_data((torch.zeros(3, 2), torch.zeros(4, 1)), "train_data")
    with pytest.raises(SparsifyError, match="iterable"):
        check_data(3, "train_data")
