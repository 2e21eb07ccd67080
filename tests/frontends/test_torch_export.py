"""torch_export frontend: exported programs lower to IR graphs that compute the same function.

Models are float64 so the IR (numpy float64) must match torch to ~1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import nn2mip
from nn2mip.errors import UnsupportedModelError
from nn2mip.frontends import torch_export
from nn2mip.ir import RELU

torch.set_num_threads(1)
F64 = torch.float64
SETTINGS = settings(max_examples=20, deadline=None)  # each example exports (~0.1-0.3 s)


def export(model, *example):
    return torch.export.export(model.to(F64).eval(), tuple(example))


def torch_out(model, inputs: list[np.ndarray], shapes) -> np.ndarray:
    """Flattened, concatenated model outputs for one point."""
    args = [torch.tensor(x, dtype=F64).reshape(s) for x, s in zip(inputs, shapes)]
    with torch.no_grad():
        out = model(*args)
    outs = out if isinstance(out, (tuple, list)) else (out,)
    return np.concatenate([o.reshape(-1).numpy() for o in outs])


def assert_same(model, graph, shapes, n=40, seed=0, scale=2.0):
    rng = np.random.default_rng(seed)
    sizes = [int(np.prod(s)) for s in shapes]
    X = rng.uniform(-scale, scale, size=(n, sum(sizes)))
    got = graph.evaluate(X)
    splits = np.cumsum(sizes)[:-1]
    want = np.stack([torch_out(model, np.split(x, splits), shapes) for x in X])
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def random_mlp(widths, seed):
    torch.manual_seed(seed)
    layers = []
    for a, b in zip(widths[:-2], widths[1:-1]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    layers.append(nn.Linear(widths[-2], widths[-1]))
    return nn.Sequential(*layers).to(F64).eval()


mlp_widths = st.lists(st.integers(1, 64), min_size=2, max_size=5)  # depth 1-4 linear layers


@SETTINGS
@given(widths=mlp_widths, seed=st.integers(0, 10_000), batch=st.booleans())
def test_exported_mlp_is_exact(widths, seed, batch):
    model = random_mlp(widths, seed)
    shape = (1, widths[0]) if batch else (widths[0],)
    g = torch_export.lower(export(model, torch.zeros(shape, dtype=F64)))
    g.lint()
    assert g.input_size == widths[0] and g.output_size == widths[-1]
    # one affine + one act node per hidden layer, one output affine: chains do not add nodes
    relu_units = sum(int((g.node(n)["kinds"] == RELU).sum()) for n in g.nx if g.op(n) == "act")
    assert relu_units == sum(widths[1:-1])
    assert g.nx.number_of_nodes() == 1 + 2 * (len(widths) - 2) + 1
    assert_same(model, g, [shape], seed=seed)


class Residual(nn.Module):
    """y_{t+1} = y + f(cat(y, u)), with cat, slice, sub, neg, mul by constant, normalisation."""

    def __init__(self, ny=3, nu=2, h=16):
        super().__init__()
        self.f = nn.Sequential(nn.Linear(ny + nu, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, ny))
        self.register_buffer("x_mean", torch.randn(ny + nu))
        self.register_buffer("x_std", torch.rand(ny + nu) + 0.5)
        self.register_buffer("y_mean", torch.randn(ny))
        self.y_std = torch.rand(ny) + 0.5  # a plain tensor attribute: a lifted constant
        self.ny = ny

    def forward(self, y, u):
        x = (torch.cat([y, u], dim=-1) - self.x_mean) / self.x_std
        d = self.f(x) * self.y_std + self.y_mean
        head = y[..., : self.ny - 1] - (-d[..., : self.ny - 1]) * 0.5
        tail = y.narrow(-1, self.ny - 1, 1) + d[..., self.ny - 1:] / 2.0
        return torch.cat([head, tail], dim=-1) + 0.5 * d.sub(d)


@SETTINGS
@given(seed=st.integers(0, 10_000), h=st.integers(1, 32))
def test_residual_state_action_module(seed, h):
    torch.manual_seed(seed)
    m = Residual(h=h).to(F64).eval()
    y, u = torch.zeros(1, 3, dtype=F64), torch.zeros(1, 2, dtype=F64)
    g = torch_export.lower(export(m, y, u))
    assert g.inputs == ["y", "u"] and g.input_size == 5 and g.output_size == 3
    assert_same(m, g, [(1, 3), (1, 2)], seed=seed)


class Reshapes(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1 = nn.Linear(6, 8)
        self.l2 = nn.Linear(4, 3)

    def forward(self, x):  # x: (1, 2, 3)
        z = self.l1(x.reshape(1, 6)).view(2, 4)          # reshape/view
        z = torch.relu(z).permute(1, 0).transpose(0, 1)   # permute/transpose of variables
        z = self.l2(z).flatten().unsqueeze(0).squeeze(0)  # (6,)
        w = z[1:5].sum() - z.mean()                        # slice, sum, mean
        s = torch.stack([z[0], w, x[0, 1, 2]])             # select, stack
        return s @ torch.tensor([[1.0, 2.0], [0.5, -1.0], [3.0, 0.0]], dtype=F64), x.t() if x.dim() == 2 else x[0].T


def test_reshapes_slices_and_constant_matmul():
    torch.manual_seed(1)
    m = Reshapes().to(F64).eval()
    g = torch_export.lower(export(m, torch.zeros(1, 2, 3, dtype=F64)))
    assert g.input_size == 6 and g.output_size == 2 + 6
    assert_same(m, g, [(1, 2, 3)])


class Gated(nn.Module):
    """Eval-mode gated activation: relu(x)*m1 + x*m2 (per-unit ReLU / identity / zero)."""

    def __init__(self, n_in, h, n_out, kinds):
        super().__init__()
        self.l1, self.l2 = nn.Linear(n_in, h), nn.Linear(h, n_out)
        k = torch.as_tensor(kinds)
        self.register_buffer("m_relu", (k == 0).to(F64))
        self.register_buffer("m_id", (k == 1).to(F64))

    def forward(self, x):
        z = self.l1(x)
        z = torch.relu(z) * self.m_relu + z * self.m_id
        return self.l2(z)


@SETTINGS
@given(data=st.data(), n_in=st.integers(1, 8), h=st.integers(1, 32), seed=st.integers(0, 1000))
def test_gated_masks(data, n_in, h, seed):
    torch.manual_seed(seed)
    kinds = data.draw(st.lists(st.integers(0, 2), min_size=h, max_size=h))
    m = Gated(n_in, h, 2, kinds).to(F64).eval()
    g = torch_export.lower(export(m, torch.zeros(1, n_in, dtype=F64)))
    assert_same(m, g, [(1, n_in)], seed=seed)


class KindsGate(nn.Module):
    """The torch_sequential view of the same gate: per-unit kinds."""

    def __init__(self, kinds):
        super().__init__()
        self.kinds = np.asarray(kinds)

    def nn2mip_unit_kinds(self):
        return self.kinds

    def forward(self, x):  # pragma: no cover - only lowered, never run
        raise NotImplementedError


def test_gated_export_needs_no_more_binaries_than_sequential_after_passes():
    rng = np.random.default_rng(7)
    kinds = rng.integers(0, 3, size=24)
    torch.manual_seed(7)
    m = Gated(4, 24, 3, kinds).to(F64).eval()
    seq = nn.Sequential(m.l1, KindsGate(kinds), m.l2)
    g_exp = nn2mip.lower(export(m, torch.zeros(1, 4, dtype=F64)), input_bounds=(-1, 1))
    g_seq = nn2mip.lower(seq, input_bounds=(-1, 1))
    assert g_exp.summary().binaries == g_seq.summary().binaries <= int((kinds == 0).sum())
    X = rng.uniform(-1, 1, size=(100, 4))
    np.testing.assert_allclose(g_exp.evaluate(X), g_seq.evaluate(X), rtol=1e-9, atol=1e-9)


class Masked(nn.Module):
    def __init__(self):
        super().__init__()
        self.l = nn.Linear(4, 4)
        self.register_buffer("mask", torch.tensor([True, False, True, False]))

    def forward(self, x):
        z = self.l(x)
        return torch.where(self.mask, torch.relu(z), -z) + z.masked_fill(self.mask, 2.0) + torch.zeros_like(z)


class PiecewiseOps(nn.Module):
    def __init__(self):
        super().__init__()
        self.l = nn.Linear(3, 6)
        self.bn = nn.BatchNorm1d(6)
        self.drop = nn.Dropout(0.3)

    def forward(self, x):
        z = self.drop(self.bn(self.l(x)))
        a = torch.clamp(z, -0.5, 0.7) + nn.functional.hardtanh(z) + nn.functional.relu6(3 * z)
        b = nn.functional.leaky_relu(z, 0.1) + z.abs() + torch.clamp(z, min=0.2) + torch.clamp(z, max=0.1)
        return torch.maximum(a, b) - torch.minimum(a, 0.3 * b)


@pytest.mark.parametrize("cls, shape", [(Masked, (1, 4)), (PiecewiseOps, (1, 3))])
@pytest.mark.parametrize("decompose", [False, True])
def test_masks_and_piecewise_linear_ops(cls, shape, decompose):
    torch.manual_seed(2)
    m = cls().to(F64).eval()
    if cls is PiecewiseOps:
        m.bn.running_mean.normal_()
        m.bn.running_var.uniform_(0.5, 2.0)
    g = torch_export.lower(export(m, torch.zeros(shape, dtype=F64)), decompose=decompose)
    assert_same(m, g, [shape], n=200)


class InPlace(nn.Module):
    """In-place ops and slice assignment: lowered through the functional (decomposed) program."""

    def __init__(self):
        super().__init__()
        self.l = nn.Linear(3, 2)

    def forward(self, x):
        out = torch.zeros(1, 4, dtype=F64)
        y = self.l(x)
        y.relu_()
        y.add_(1.0)
        out[:, :2] = y
        out[:, 2:] = x[:, :2] * 3
        return out


class Contractions(nn.Module):
    def __init__(self):
        super().__init__()
        self.W = nn.Parameter(torch.randn(3, 4, dtype=F64))

    def forward(self, x):  # x: (3,) without a batch dimension
        return torch.einsum("i,ij->j", x, self.W) + self.W.T @ x + nn.functional.linear(x, self.W.T)


class Indexing(nn.Module):
    def forward(self, x):
        return x[[0, 2]], x.index_select(0, torch.tensor([1, 1])), x.flip(0), x.repeat(2), torch.ones(2, dtype=F64)


class Identity(nn.Module):
    def forward(self, x):
        return x


class ShapeRefs(nn.Module):
    """``expand_as`` / ``view_as`` where the variable is only the shape reference, or the source."""

    def __init__(self):
        super().__init__()
        self.c = torch.tensor([1.0, 2.0, 3.0], dtype=F64)

    def forward(self, x):
        return self.c.expand_as(x) + x.view_as(self.c) + x.reshape_as(torch.zeros(3, 1)).flatten()


@pytest.mark.parametrize("cls, shape", [(InPlace, (1, 3)), (Contractions, (3,)), (Indexing, (3,)),
                                        (Identity, (1, 4)), (ShapeRefs, (3,))])
def test_misc_ops(cls, shape):
    torch.manual_seed(5)
    m = cls().to(F64).eval()
    g = torch_export.lower(export(m, torch.zeros(shape, dtype=F64)))
    assert_same(m, g, [shape])
    if cls is Identity:
        assert g.outputs == g.inputs  # no node created for a pure pass-through


def test_dynamic_shapes_are_refused():
    batch = torch.export.Dim("batch")
    ep = torch.export.export(nn.Linear(3, 2).to(F64), (torch.zeros(4, 3, dtype=F64),), dynamic_shapes=({0: batch},))
    with pytest.raises(UnsupportedModelError, match="dynamic shape"):
        torch_export.lower(ep)


def test_lower_with_bounds_and_default_passes():
    torch.manual_seed(3)
    m = Residual(h=12).to(F64).eval()
    ep = export(m, torch.zeros(1, 3, dtype=F64), torch.zeros(1, 2, dtype=F64))
    naive = nn2mip.lower(ep, passes=None)
    g = nn2mip.lower(ep, input_bounds=(-1.0, 1.0))
    g.lint(require_bounds=True)
    lb, ub = g.output_bounds()
    assert np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))
    assert g.summary().binaries <= naive.summary().binaries
    X = np.random.default_rng(0).uniform(-1, 1, size=(100, 5))
    np.testing.assert_allclose(g.evaluate(X), naive.evaluate(X), rtol=1e-9, atol=1e-9)
    Y = g.evaluate(X)
    assert np.all(Y >= lb - 1e-9) and np.all(Y <= ub + 1e-9)  # sound output bounds
    assert_same(m, g, [(1, 3), (1, 2)])


def test_supported_ops_list():
    ops = torch_export.supported_ops()
    assert {"relu", "linear", "addmm", "cat", "slice", "view", "where", "mul", "add"} <= set(ops)
    assert {"conv1d", "conv2d", "max_pool2d", "avg_pool2d", "adaptive_avg_pool2d", "constant_pad_nd"} <= set(ops)
    assert not {"tanh", "sigmoid", "conv_transpose2d"} & set(ops)


def test_frontend_is_found_and_records_shapes():
    m = Residual(h=4).to(F64).eval()
    ep = export(m, torch.zeros(1, 3, dtype=F64), torch.zeros(1, 2, dtype=F64))
    assert nn2mip.lowering.find_frontend(ep).name == "torch_export"
    g = nn2mip.lower(ep, input_bounds=(-1, 1), debug=True)  # debug: every pass re-checked
    assert g.meta["input_shapes"] == {"y": (1, 3), "u": (1, 2)}


def test_module_with_example_inputs_is_exported_for_the_user():
    m = Residual(h=6).to(F64).train()
    g = nn2mip.lower(m, frontend="torch_export", passes=None,
                     example_inputs=(torch.zeros(1, 3, dtype=F64), torch.zeros(1, 2, dtype=F64)))
    assert m.training  # the caller's mode is restored
    assert_same(m.eval(), g, [(1, 3), (1, 2)])


def test_float32_model_lowers_in_float64():
    torch.manual_seed(4)
    m = random_mlp([3, 8, 2], 4).float()
    g = torch_export.lower(torch.export.export(m, (torch.zeros(1, 3),)))
    X = np.random.default_rng(1).normal(size=(20, 3))
    want = m(torch.tensor(X, dtype=torch.float32)).detach().numpy()
    np.testing.assert_allclose(g.evaluate(X), want, rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------------------- errors
class WithTanh(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(3, 3), nn.Tanh())

    def forward(self, x):
        return self.body(x)


class Square(nn.Module):
    def forward(self, x):
        return x * x


class ConvTranspose(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.ConvTranspose2d(1, 2, 3)

    def forward(self, x):
        return self.conv(x)


class Sigmoid(nn.Module):
    def forward(self, x):
        return torch.sigmoid(x) + 1


@pytest.mark.parametrize("cls, shape, op, why", [
    (WithTanh, (1, 3), "tanh", "nonlinear"),
    (Square, (1, 3), "mul", "two variable tensors"),
    (Sigmoid, (1, 3), "sigmoid", "nonlinear"),
    (ConvTranspose, (1, 1, 4, 4), "conv_transpose2d", "transposed convolution"),
])
def test_unsupported_ops_name_op_node_and_location(cls, shape, op, why):
    ep = export(cls(), torch.zeros(shape, dtype=F64))
    with pytest.raises(UnsupportedModelError) as info:
        nn2mip.lower(ep)
    msg = str(info.value)
    assert f"op aten.{op}" in msg and "node '" in msg and why in msg
    assert "test_torch_export.py" in msg  # the source line of the op
    assert "Supported" in msg and "relu" in msg and "linear" in msg
    if cls is WithTanh:
        assert "body.1" in msg and "Tanh" in msg  # the module the op sits in


def test_train_mode_dropout_is_refused():
    m = nn.Sequential(nn.Linear(2, 2), nn.Dropout(0.5)).to(F64).train()
    ep = torch.export.export(m, (torch.zeros(1, 2, dtype=F64),))
    with pytest.raises(UnsupportedModelError, match="dropout|random|eval"):
        torch_export.lower(ep)


def test_dense_size_limit_is_a_clear_error(monkeypatch):
    # an input's own coefficients are a sparse identity; a dense layer's are dense and counted
    monkeypatch.setattr(torch_export, "MAX_COEFFICIENTS", 1000)
    ep = export(random_mlp([40, 30], 0), torch.zeros(1, 40, dtype=F64))
    with pytest.raises(UnsupportedModelError, match=r"dense coefficients exceed the frontend's limit of 1e\+03"):
        torch_export.lower(ep)


def test_unknown_option_is_an_error():
    ep = export(random_mlp([2, 2], 0), torch.zeros(1, 2, dtype=F64))
    with pytest.raises(TypeError, match="input_size"):
        nn2mip.lower(ep, input_size=2)
