"""Convolutions and pooling (frontends/conv.py, through torch.export and ONNX): the sparse maps
equal torch's own ops, and small CNNs lowered, compiled and solved with fixed inputs equal
torch's forward pass and onnxruntime's to 1e-6; edge matrices stay sparse.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import torch
import torch.nn.functional as F
from torch import nn

import nn2mip
from nn2mip.frontends import conv, torch_export

torch.set_num_threads(1)
F64 = torch.float64
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}  # see tests/test_exactness.py


def rel_err(a, b) -> float:
    a, b = np.ravel(np.asarray(a, float)), np.ravel(np.asarray(b, float))
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


# ---------------------------------------------------------------------------- the sparse maps
@pytest.mark.parametrize("cin, cout, groups, k, stride, pad, dil, size", [
    (1, 3, 1, 3, 1, 0, 1, (6, 7)), (2, 4, 1, 3, 1, 1, 1, (7, 6)), (4, 4, 2, 3, 2, 0, 1, (9, 9)),
    (3, 6, 3, 2, 1, 2, 2, (8, 7)), (2, 2, 1, (1, 3), (2, 1), (0, 1), 1, (5, 6)),
    (2, 3, 1, 3, 2, 1, 1, (9,)), (1, 2, 1, 4, 3, 2, 2, (11,)),
])
def test_conv_matrix_equals_torch(cin, cout, groups, k, stride, pad, dil, size):
    rng = np.random.default_rng(0)
    d = len(size)
    ks = (k,) * d if isinstance(k, int) else k
    w = rng.normal(size=(cout, cin // groups) + ks)
    x = rng.normal(size=(cin,) + size)
    A, out = conv.conv_matrix(x.shape, w, stride, pad, None, dil, groups)
    f = F.conv1d if d == 1 else F.conv2d
    want = f(torch.tensor(x)[None], torch.tensor(w), stride=stride, padding=pad, dilation=dil, groups=groups)[0]
    assert tuple(want.shape) == out
    assert sp.issparse(A) and A.nnz <= int(np.prod(out)) * w[0].size
    assert rel_err(A @ x.ravel(), want.numpy()) < 1e-12


@pytest.mark.parametrize("k, s, p, ceil, cip", [(2, 2, 0, False, True), (3, 2, 1, True, False), (3, 2, 1, True, True),
                                                (3, 3, 1, True, True), (2, 1, 1, False, False), (3, 2, 0, True, True)])
def test_pool_maps_equal_torch(k, s, p, ceil, cip):
    x = np.random.default_rng(1).normal(size=(2, 7, 8))
    A, out = conv.avg_pool_matrix(x.shape, k, s, p, None, ceil, cip)
    want = F.avg_pool2d(torch.tensor(x)[None], k, s, p, ceil, cip)[0]
    assert tuple(want.shape) == out and rel_err(A @ x.ravel(), want.numpy()) < 1e-12
    ptr, idx, out = conv.pool_windows(x.shape, k, s, p, None, 1, ceil)
    want = F.max_pool2d(torch.tensor(x)[None], k, s, p, 1, ceil)[0]
    assert tuple(want.shape) == out
    assert rel_err(np.maximum.reduceat(x.ravel()[idx], ptr[:-1]), want.numpy()) == 0
    x1 = x[:, 0]
    ptr, idx, out = conv.pool_windows(x1.shape, k, s, p, None, 2, ceil)
    want = F.max_pool1d(torch.tensor(x1)[None], k, s, p, 2, ceil)[0]
    assert rel_err(np.maximum.reduceat(x1.ravel()[idx], ptr[:-1]), want.numpy()) == 0


@pytest.mark.parametrize("size", [(1, 1), (3, 4), (2, 3), (7, 8)])
def test_adaptive_pool_equals_torch(size):
    x = np.random.default_rng(2).normal(size=(2, 7, 8))
    A, out = conv.adaptive_avg_pool_matrix(x.shape, size)
    want = F.adaptive_avg_pool2d(torch.tensor(x)[None], size)[0]
    assert tuple(want.shape) == out and rel_err(A @ x.ravel(), want.numpy()) < 1e-12


# ---------------------------------------------------------------------------- torch.export CNNs
class CNN2d(nn.Module):
    """conv - relu - maxpool - conv - relu - avgpool - linear, with stride and padding options."""

    def __init__(self, c=(1, 3, 4), k=3, stride=1, pad=1, pool=2, seed=0, pad_mode=False):
        super().__init__()
        torch.manual_seed(seed)
        self.c1 = nn.Conv2d(c[0], c[1], k, stride=stride, padding=pad)
        self.c2 = nn.Conv2d(c[1], c[2], 2, padding=0)
        self.pool, self.pad_mode = pool, pad_mode
        self.head = nn.LazyLinear(3)

    def forward(self, x):
        if self.pad_mode:
            x = F.pad(x, (1, 0, 0, 1))
        h = F.max_pool2d(torch.relu(self.c1(x)), self.pool)
        h = F.avg_pool2d(torch.relu(self.c2(h)), 2, ceil_mode=True)
        return self.head(torch.flatten(h, 1))


class CNN1d(nn.Module):
    def __init__(self, seed=0, stride=1, pad=1, dil=1, groups=1):
        super().__init__()
        torch.manual_seed(seed)
        self.c1 = nn.Conv1d(2, 4, 3, stride=stride, padding=pad, dilation=dil, groups=groups)
        self.c2 = nn.Conv1d(4, 4, 2)
        self.head = nn.LazyLinear(2)

    def forward(self, x):
        h = F.max_pool1d(torch.relu(self.c1(x)), 2, stride=1)
        h = F.adaptive_avg_pool1d(torch.relu(self.c2(h)), 2)
        return self.head(h.flatten(1))


def build(model, shape):
    model = model.to(F64).eval()
    with torch.no_grad():
        model(torch.zeros(shape, dtype=F64))  # materialise the lazy head
    return model, torch.export.export(model, (torch.zeros(shape, dtype=F64),))


def check_exact(model, ep, shape, seed=0, lo=-1.0, hi=1.0, points=6):
    """The IR on random points and the solved MIP (inputs fixed) equal torch; returns the program."""
    rng = np.random.default_rng(seed)
    g = nn2mip.lower(ep, input_bounds=(lo, hi))
    g.lint(require_bounds=True)
    X = rng.uniform(lo, hi, (points, int(np.prod(shape))))
    with torch.no_grad():
        want = model(torch.tensor(X.reshape((points,) + tuple(shape[1:])))).numpy()
    assert rel_err(g.evaluate(X), want) < 1e-9
    prog = nn2mip.compile(ep, input_bounds=(lo, hi))
    prog.fix_inputs(X[0])
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    assert rel_err(sol.outputs, want[0]) <= 1e-6
    return prog, g


@pytest.mark.parametrize("kw", [dict(), dict(stride=2, pad=0), dict(k=2, pad=2, pool=3), dict(pad_mode=True)])
def test_cnn2d_mip_equals_torch(kw):
    model, ep = build(CNN2d(**kw), (1, 1, 10, 10))
    prog, g = check_exact(model, ep, (1, 1, 10, 10))
    assert prog.stats["binaries"] > 0  # not vacuous
    assert any(g.op(n) == "max" for n in g.topo()) or g.summary().max_units == 0


@pytest.mark.parametrize("kw", [dict(), dict(stride=2, pad=0), dict(dil=2, pad=2), dict(groups=2)])
def test_cnn1d_mip_equals_torch(kw):
    model, ep = build(CNN1d(**kw), (1, 2, 12))
    prog, _ = check_exact(model, ep, (1, 2, 12), seed=1)
    assert prog.stats["binaries"] > 0


@pytest.mark.parametrize("seed", range(5))
def test_random_conv_nets_equal_torch(seed):
    """Random small conv nets: channels, kernels, strides, paddings and pools drawn per seed."""
    rng = np.random.default_rng(100 + seed)
    d = int(rng.integers(1, 3))
    size = int(rng.integers(6, 10))
    cin, cmid = int(rng.integers(1, 3)), int(rng.integers(2, 4))
    k, s, p = int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(0, 2))
    Conv, Max, Avg = (nn.Conv1d, nn.MaxPool1d, nn.AvgPool1d) if d == 1 else (nn.Conv2d, nn.MaxPool2d, nn.AvgPool2d)
    torch.manual_seed(seed)
    layers = [Conv(cin, cmid, k, stride=s, padding=p), nn.ReLU()]
    layers += [Max(2, ceil_mode=bool(rng.integers(0, 2))) if rng.integers(0, 2) else Avg(2, padding=1)]
    layers += [Conv(cmid, 2, 1), nn.ReLU(), nn.Flatten(), nn.LazyLinear(2)]
    shape = (1, cin) + (size,) * d
    model, ep = build(nn.Sequential(*layers), shape)
    check_exact(model, ep, shape, seed=seed, points=4)


class Mixed(nn.Module):
    """Batch norm after a convolution, padding="same" with an even kernel, grouped convolution,
    a residual sum of two conv branches, a spatial mean, slices, cat and sum."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(3)
        self.a = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1), nn.BatchNorm2d(4))
        self.b = nn.Conv2d(2, 4, 4, padding="same")
        self.c = nn.Conv2d(4, 4, 3, groups=2, stride=2)

    def forward(self, x):
        h = torch.relu(self.a(x)) + self.b(x)
        h = F.max_pool2d(h, 2, stride=1, padding=1)
        z = torch.relu(self.c(h))
        return torch.cat([z.mean((2, 3)), h[:, :2, 1:3, ::2].flatten(1), x.flatten(1)[:, :3].sum(1, keepdim=True)], 1)


@pytest.mark.parametrize("probe", [False, True])
def test_mixed_ops_on_sparse_coefficients_equal_torch(probe, monkeypatch):
    """With ``probe`` every linear op without a sparse rule takes the unit-vector route (no densifying)."""
    from nn2mip.frontends import affine

    if probe:
        monkeypatch.setattr(affine, "DENSIFY_LIMIT", 0)
    model = Mixed().to(F64)
    model.train()
    with torch.no_grad():
        model(torch.randn(16, 2, 9, 9, dtype=F64))  # batch-norm statistics that are not the identity
    model.eval()
    ep = torch.export.export(model, (torch.zeros(1, 2, 9, 9, dtype=F64),))
    check_exact(model, ep, (1, 2, 9, 9), seed=4, points=4)


def test_28x28_edges_are_sparse():
    """A 3x3 convolution of a 28x28 image: a CSR edge of 9 nonzeros per row, never a 784-wide dense one."""
    torch.manual_seed(0)
    model = nn.Sequential(nn.Conv2d(1, 8, 3), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(8, 8, 3), nn.ReLU(),
                          nn.Flatten(), nn.Linear(8 * 11 * 11, 10)).to(F64).eval()
    ep = torch.export.export(model, (torch.zeros(1, 1, 28, 28, dtype=F64),))
    g = torch_export.lower(ep)
    first = g.weight("input", g.children("input")[0])
    assert sp.issparse(first) and first.shape == (8 * 26 * 26, 784) and first.nnz == 8 * 26 * 26 * 9
    conv2 = [g.weight(p, n) for n in g.topo() if g.op(n) == "affine" for p in g.parents(n) if g.op(p) == "max"]
    assert len(conv2) == 1 and sp.issparse(conv2[0]) and conv2[0].nnz == 8 * 11 * 11 * 8 * 9
    (m,) = [n for n in g.topo() if g.op(n) == "max"]
    assert g.node(m)["size"] == 8 * 13 * 13 and g.node(m)["idx"].size == 4 * 8 * 13 * 13
    X = np.random.default_rng(0).uniform(0, 1, (3, 784))
    with torch.no_grad():
        want = model(torch.tensor(X.reshape(3, 1, 28, 28))).numpy()
    assert rel_err(g.evaluate(X), want) < 1e-9
    s = g.summary()
    assert s.nonzeros == 8 * 26 * 26 * 9 + 8 * 11 * 11 * 8 * 9 + 10 * 8 * 11 * 11


def test_transposed_convolution_is_refused():
    model = nn.Sequential(nn.ConvTranspose2d(1, 2, 3)).to(F64).eval()
    ep = torch.export.export(model, (torch.zeros(1, 1, 4, 4, dtype=F64),))
    with pytest.raises(nn2mip.errors.UnsupportedModelError, match="transposed convolution"):
        nn2mip.lower(ep)


# ---------------------------------------------------------------------------- ONNX
import onnx  # noqa: E402  (the onnx extra is part of dev: a missing install must fail, not skip)
import onnxruntime as ort  # noqa: E402
from onnx import TensorProto, helper  # noqa: E402

# onnxruntime has no double Conv kernel: the ONNX models are float32 with dyadic weights and
# inputs (multiples of 1/16), whose sums and products float32 holds exactly, so the comparison
# at 1e-6 still measures the MIP and not float32 rounding
D = TensorProto.FLOAT


def dyadic(a):
    return np.round(np.asarray(a) * 16) / 16


def run_ort(model, x, shape):
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    outs = sess.run(None, {sess.get_inputs()[0].name: np.asarray(x, np.float32).reshape(shape)})
    return np.concatenate([np.ravel(o) for o in outs]).astype(np.float64)


def check_ort(model, shape, seed=0, points=4):
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape))
    g = nn2mip.lower(model, input_bounds=(-1, 1))
    X = dyadic(rng.uniform(-1, 1, (points, n)))
    for x in X:
        assert rel_err(g.evaluate(x), run_ort(model, x, shape)) < 1e-6
    prog = nn2mip.compile(model, input_bounds=(-1, 1))
    prog.fix_inputs(X[0])
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    assert rel_err(sol.outputs, run_ort(model, X[0], shape)) <= 1e-6
    return prog


def helper_model(nodes, shape, inits=(), opset=17, outputs=("y",)):
    tensors = [helper.make_tensor(k, TensorProto.INT64 if k == "p" else D, v.shape, v.ravel().tolist())
               for k, v in inits]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", D, list(shape))],
                              [helper.make_tensor_value_info(o, D, None) for o in outputs], initializer=tensors)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model = onnx.shape_inference.infer_shapes(model, strict_mode=True)
    onnx.checker.check_model(model)
    return model


def test_torch_cnn_exported_to_onnx_equals_onnxruntime():
    model, _ = build(CNN2d(c=(2, 3, 3), stride=1, pad=1), (1, 2, 8, 8))
    model = model.float()
    with torch.no_grad():
        for prm in model.parameters():
            prm.copy_(torch.tensor(dyadic(prm.numpy())))
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(1, 2, 8, 8),), buf, dynamo=False, input_names=["x"], opset_version=17)
    m = onnx.load_from_string(buf.getvalue())
    ops = {n.op_type for n in m.graph.node}
    assert {"Conv", "MaxPool", "AveragePool"} <= ops, ops
    prog = check_ort(m, (1, 2, 8, 8))
    assert prog.stats["binaries"] > 0


_R = np.random.default_rng(7)


class R:  # dyadic random weights (see D)
    @staticmethod
    def normal(size):
        return dyadic(_R.normal(size=size))
ONNX_CASES = {
    "conv_pads_group_dilation": ([("Conv", ["x", "w", "b"], dict(pads=[1, 0, 2, 1], group=2, dilations=[1, 2],
                                                                   strides=[2, 1]))],
                                 (1, 2, 7, 8), [("w", R.normal(size=(4, 1, 3, 2))), ("b", R.normal(size=4))]),
    "conv_same_upper": ([("Conv", ["x", "w"], dict(auto_pad="SAME_UPPER", strides=[2, 2]))], (1, 1, 7, 6),
                        [("w", R.normal(size=(2, 1, 2, 3)))]),
    "conv_same_lower": ([("Conv", ["x", "w"], dict(auto_pad="SAME_LOWER"))], (1, 1, 5, 6),
                        [("w", R.normal(size=(2, 1, 2, 2)))]),
    "conv1d": ([("Conv", ["x", "w"], dict(pads=[2, 1], strides=[2]))], (1, 2, 9), [("w", R.normal(size=(3, 2, 3)))]),
    "avgpool_include_pad": ([("AveragePool", ["x"], dict(kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1],
                                                          count_include_pad=1))], (1, 2, 7, 8), []),
    "avgpool_exclude_pad_ceil": ([("AveragePool", ["x"], dict(kernel_shape=[2, 3], strides=[2, 2], pads=[0, 1, 0, 1],
                                                               ceil_mode=1))], (1, 2, 7, 8), []),
    "maxpool": ([("MaxPool", ["x"], dict(kernel_shape=[2, 2], strides=[2, 2]))], (1, 2, 6, 6), []),
    "maxpool_pads_dilation": ([("MaxPool", ["x"], dict(kernel_shape=[2, 2], strides=[1, 2], pads=[1, 0, 0, 1],
                                                        dilations=[2, 1]))], (1, 1, 6, 7), []),
    "maxpool_ceil": ([("MaxPool", ["x"], dict(kernel_shape=[3], strides=[2], ceil_mode=1))], (1, 2, 8), []),
    "global_average": ([("GlobalAveragePool", ["x"], {})], (1, 3, 4, 5), []),
    "global_max": ([("GlobalMaxPool", ["x"], {})], (1, 3, 3, 2), []),
    "pad_flatten": ([("Pad", ["x", "p", "v"], dict(mode="constant")), ("Flatten", ["x1"], dict(axis=1))], (1, 2, 3, 3),
                    [("p", np.array([0, 0, 1, 0, 0, 0, 0, 2])), ("v", np.array(0.0))]),
}


@pytest.mark.parametrize("case", sorted(ONNX_CASES))
def test_onnx_window_ops_equal_onnxruntime(case):
    ops, shape, inits = ONNX_CASES[case]
    nodes, prev = [], "x"
    for k, (op, ins, attrs) in enumerate(ops):
        out = "y" if k == len(ops) - 1 else f"x{k + 1}"
        ins = [prev] + ins[1:]
        nodes.append(helper.make_node(op, ins, [out], name=f"{op}_{k}", **attrs))
        prev = out
    # a ReLU in front: the max pooling then has binaries, the MIP is not a plain LP
    nodes.insert(0, helper.make_node("Relu", ["x"], ["xr"], name="relu0"))
    nodes[1].input[0] = "xr"
    check_ort(helper_model(nodes, shape, inits), shape)


def test_onnx_maxpool_indices_output_is_refused():
    node = helper.make_node("MaxPool", ["x"], ["y", "i"], name="mp", kernel_shape=[2, 2])
    graph = helper.make_graph([node], "g", [helper.make_tensor_value_info("x", D, [1, 1, 4, 4])],
                              [helper.make_tensor_value_info("y", D, [1, 1, 2, 2]),
                               helper.make_tensor_value_info("i", TensorProto.INT64, [1, 1, 2, 2])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    with pytest.raises(nn2mip.errors.UnsupportedModelError, match="Indices"):
        nn2mip.lower(model)
