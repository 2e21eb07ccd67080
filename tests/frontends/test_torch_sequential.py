"""torch_sequential frontend: exact lowering of Sequential MLPs (float64) and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import nn2mip
from nn2mip.errors import UnsupportedModelError
from nn2mip.frontends import torch_sequential
from nn2mip.ir import ID, RELU, ZERO

torch.set_num_threads(1)
F64 = torch.float64


class Gate(nn.Module):
    """A per-unit activation with fixed kinds, as the sparsifier's gates are in eval mode."""

    def __init__(self, kinds):
        super().__init__()
        self.register_buffer("kinds", torch.as_tensor(kinds))

    def nn2mip_unit_kinds(self):
        return self.kinds.numpy()

    def forward(self, x):
        k = self.kinds
        return torch.where(k == RELU, torch.relu(x), torch.where(k == ID, x, torch.zeros_like(x)))


def build(widths, seed, gates=None):
    torch.manual_seed(seed)
    layers = []
    for i, (a, b) in enumerate(zip(widths[:-2], widths[1:-1])):
        layers += [nn.Linear(a, b), Gate(gates[i]) if gates else nn.ReLU()]
    layers.append(nn.Linear(widths[-2], widths[-1]))
    return nn.Sequential(*layers).to(F64).eval()


def check(model, graph, n_in, seed=0):
    X = np.random.default_rng(seed).uniform(-3, 3, size=(50, n_in))
    with torch.no_grad():
        want = model(torch.tensor(X, dtype=F64)).numpy()
    np.testing.assert_allclose(graph.evaluate(X), want, rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(widths=st.lists(st.integers(1, 64), min_size=2, max_size=5), seed=st.integers(0, 10_000))
def test_random_mlp_is_exact(widths, seed):
    model = build(widths, seed)
    g = torch_sequential.lower(model)
    g.lint()
    assert (g.input_size, g.output_size) == (widths[0], widths[-1])
    check(model, g, widths[0], seed)


@settings(max_examples=30, deadline=None)
@given(data=st.data(), widths=st.lists(st.integers(1, 32), min_size=3, max_size=5), seed=st.integers(0, 1000))
def test_gated_units_mix_relu_id_zero(data, widths, seed):
    gates = [data.draw(st.lists(st.sampled_from([RELU, ID, ZERO]), min_size=w, max_size=w)) for w in widths[1:-1]]
    model = build(widths, seed, gates)
    g = nn2mip.lower(model, passes=None)
    kinds = np.concatenate([g.node(n)["kinds"] for n in g.topo() if g.op(n) == "act"])
    assert np.array_equal(kinds, np.concatenate(gates))
    check(model, g, widths[0], seed)


def test_nested_sequential_identity_flatten_and_eval_dropout():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Flatten(), nn.Sequential(nn.Linear(4, 5), nn.ReLU()), nn.Dropout(0.2), nn.Identity(),
                          nn.Linear(5, 2)).to(F64).eval()
    g = nn2mip.lower(model, input_bounds=(-1, 1))
    check(model, g, 4)
    assert torch_sequential.lower(model, graph_name="dyn").name == "dyn"


@pytest.mark.parametrize("model, where, what", [
    (nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Tanh()), "layer 2", "Tanh"),
    (nn.Sequential(nn.Conv2d(1, 1, 3)), "layer 0", "Conv2d"),
    (nn.Sequential(nn.Linear(2, 3), nn.Sequential(nn.ReLU(), nn.Sigmoid())), "layer 1.1", "Sigmoid"),
])
def test_unsupported_layer_is_named_with_its_position(model, where, what):
    with pytest.raises(UnsupportedModelError) as info:
        nn2mip.lower(model)
    msg = str(info.value)
    assert f"{where} ({what})" in msg
    assert "supported layers: nn.Linear, nn.ReLU" in msg
    assert "torch.export.export" in msg  # the way out


def test_train_mode_dropout_and_size_mismatch_are_errors():
    with pytest.raises(UnsupportedModelError, match=r"layer 1 \(Dropout\) is dropout in training mode"):
        nn2mip.lower(nn.Sequential(nn.Linear(2, 2), nn.Dropout(0.5)).train())
    with pytest.raises(UnsupportedModelError, match=r"layer 1 .* expects 4 inputs but receives 3"):
        nn2mip.lower(nn.Sequential(nn.Linear(2, 3), nn.Linear(4, 1)))
    with pytest.raises(UnsupportedModelError, match="input_size="):
        nn2mip.lower(nn.Sequential(nn.ReLU()))
    g = nn2mip.lower(nn.Sequential(nn.ReLU()), input_size=3, passes=None)
    assert g.input_size == 3
