"""The ONNX frontend: models exported from torch and built with onnx.helper, compiled and solved
with the inputs fixed, agree with onnxruntime to 1e-6; unsupported ops are refused by name.

Models are float64 (onnxruntime runs every op used here in double), so the comparison measures
the MIP, not float32 rounding. Solver tolerances as in tests/test_exactness.py.
"""

import io
import warnings

import numpy as np
import onnx  # noqa: E402  (the onnx extra is part of dev: a missing install must fail, not skip)
import onnxruntime as ort  # noqa: E402
import pytest
import torch  # noqa: E402
from onnx import TensorProto, helper  # noqa: E402
from torch import nn  # noqa: E402

import nn2mip  # noqa: E402
from nn2mip import cli  # noqa: E402
from nn2mip.checkpoint import load_model  # noqa: E402
from nn2mip.errors import ModelFileError, UnsupportedModelError  # noqa: E402
from nn2mip.frontends import onnx as onnx_frontend  # noqa: E402
from nn2mip.registry import frontends as frontend_registry  # noqa: E402

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}
D = TensorProto.DOUBLE
#: onnxruntime runs LeakyRelu and PRelu in double only at opsets 16-18
ORT_DOUBLE_OPSET = 17


# ---------------------------------------------------------------------------- helpers
def run_ort(model, x):
    opts = ort.SessionOptions()  # no fusions: some fused kernels (FusedGemm) exist in float32 only
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    shape = [d if isinstance(d, int) else 1 for d in sess.get_inputs()[0].shape]
    outs = sess.run(None, {name: np.asarray(x, np.float64).reshape(shape)})
    return np.concatenate([np.ravel(o) for o in outs])


def mip_outputs(model, x, lo=-1.0, hi=1.0):
    prog = nn2mip.compile(model, input_bounds=(lo, hi))
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    return np.asarray(sol.outputs), prog


def assert_close(got, want, what=""):
    got, want = np.ravel(got), np.ravel(want)
    assert got.shape == want.shape, f"{what}: shapes {got.shape} vs {want.shape}"
    err = np.abs(got - want) / np.maximum(1.0, np.abs(want))
    assert err.max() <= 1e-6, f"{what}: MIP differs from onnxruntime by {err.max():.3g} (relative)"


def check_against_ort(model, n_in, seed=0, points=8):
    """The lowered graph on random points and the solved MIP on one point equal onnxruntime."""
    rng = np.random.default_rng(seed)
    graph = onnx_frontend.lower(model)
    for x in rng.uniform(-1, 1, (points, n_in)):
        assert_close(graph.evaluate(x), run_ort(model, x), "IR evaluate")
    x = rng.uniform(-1, 1, n_in)
    got, prog = mip_outputs(model, x)
    assert_close(got, run_ort(model, x), "MIP")
    return prog


def make_model(nodes, in_shape, inits=(), opset=17, out_names=("y",), in_name="x"):
    graph = helper.make_graph(list(nodes), "g", [helper.make_tensor_value_info(in_name, D, list(in_shape))],
                              [helper.make_tensor_value_info(o, D, None) for o in out_names],
                              initializer=[_tensor(k, v) for k, v in inits])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model = onnx.shape_inference.infer_shapes(model, strict_mode=True)  # the output shapes the checker wants
    onnx.checker.check_model(model)
    return model


def _tensor(name, value):
    value = np.asarray(value)
    if np.issubdtype(value.dtype, np.integer):
        return helper.make_tensor(name, TensorProto.INT64, value.shape, value.astype(np.int64).ravel())
    return helper.make_tensor(name, D, value.shape, value.astype(np.float64).ravel())


def node(op, ins, outs, name=None, **attrs):
    return helper.make_node(op, list(ins), list(outs), name=name or f"{op.lower()}_{outs[0]}", **attrs)


def torch_to_onnx(module, example):
    """torch's TorchScript exporter (dynamo=False: the dynamo exporter needs onnxscript), float64."""
    buf = io.BytesIO()
    with warnings.catch_warnings():  # it warns that it is the legacy exporter: not what is tested here
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), (example,), buf, dynamo=False, input_names=["x"], opset_version=ORT_DOUBLE_OPSET)
    return onnx.load_from_string(buf.getvalue())


R = np.random.default_rng(1234)


def rand(*shape, scale=1.0):
    return R.normal(0, scale, shape)


# ---------------------------------------------------------------------------- torch-exported models
class Mixed(nn.Module):
    """Skips, slices, concatenation, transposes and the piecewise-linear ops torch offers."""

    def __init__(self):
        super().__init__()
        self.a = nn.Linear(4, 6)
        self.b = nn.Linear(6, 6)
        self.bn = nn.BatchNorm1d(6)
        self.c = nn.Linear(9, 3)
        with torch.no_grad():
            self.bn.running_mean.uniform_(-0.5, 0.5)
            self.bn.running_var.uniform_(0.5, 2.0)
            self.bn.weight.uniform_(0.5, 1.5)

    def forward(self, x):
        h = torch.relu(self.a(x))
        h = self.bn(nn.functional.leaky_relu(self.b(h), 0.2) + h)
        g = torch.cat([h, x[:, 1:].abs()], dim=1)
        g = torch.maximum(g, -g.flip(1) * 0.5).clamp(-1.0, 1.5)
        t = g.reshape(1, 3, 3).transpose(1, 2).flatten(1)
        return self.c(t) - torch.minimum(t[:, :3], 0.25 * x[:, :3])


TORCH_MODELS = {
    "sequential": lambda: nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 8), nn.LeakyReLU(0.1),
                                        nn.BatchNorm1d(8), nn.Linear(8, 4), nn.Hardtanh(-0.5, 0.5),
                                        nn.Linear(4, 2)),
    "prelu_flatten": lambda: nn.Sequential(nn.Unflatten(1, (2, 2)), nn.Flatten(), nn.Linear(4, 5), nn.PReLU(5),
                                           nn.Dropout(0.3), nn.Linear(5, 2)),
    "mixed": Mixed,
}


@pytest.mark.parametrize("which", sorted(TORCH_MODELS))
def test_torch_exported_models_match_onnxruntime_and_torch(which):
    torch.manual_seed(0)
    module = TORCH_MODELS[which]().double().eval()
    n_in = 4 if which != "sequential" else 3
    model = torch_to_onnx(module, torch.zeros(1, n_in, dtype=torch.float64))
    prog = check_against_ort(model, n_in, seed=3)
    x = np.random.default_rng(5).uniform(-1, 1, n_in)
    with torch.no_grad():
        want = module(torch.tensor(x)[None]).numpy()
    assert_close(run_ort(model, x), want, "onnxruntime vs torch")
    assert prog.stats["binaries"] > 0  # the MIP has binaries to get right


# ---------------------------------------------------------------------------- one model per op
def _op_models():
    """name -> (model, input size). Each exercises one op (ReLUs around it make the MIP non-trivial)."""
    W = rand(4, 5)
    m = {}
    m["Gemm"] = make_model([node("Gemm", ["x", "W", "c"], ["g"], alpha=0.7, beta=-1.3),
                            node("Relu", ["g"], ["y"])], [1, 4], [("W", W), ("c", rand(5))])
    m["Gemm_transposed"] = make_model([node("Transpose", ["x"], ["xt"]),
                                       node("Gemm", ["xt", "Wt"], ["y"], transA=1, transB=1)],
                                      [1, 4], [("Wt", W.T)])
    m["Gemm_constant_A"] = make_model([node("Transpose", ["x"], ["xt"]), node("Gemm", ["A", "xt"], ["y"])],
                                      [1, 4], [("A", rand(3, 4))])
    m["MatMul"] = make_model([node("MatMul", ["x", "W"], ["h"]), node("Relu", ["h"], ["y"])], [1, 4], [("W", W)])
    m["MatMul_batched"] = make_model([node("Reshape", ["x", "s"], ["x3"]), node("MatMul", ["x3", "W3"], ["y"])],
                                     [1, 4], [("s", np.array([2, 1, 2])), ("W3", rand(2, 2, 3))])
    for op in ("Add", "Sub"):
        m[op] = make_model([node("Relu", ["x"], ["r"]), node(op, ["r", "x"], ["h"]),
                            node(op, ["h", "c"], ["y"])], [1, 4], [("c", rand(4))])
    m["Mul"] = make_model([node("Mul", ["c", "x"], ["h"]), node("Relu", ["h"], ["y"])], [1, 4], [("c", rand(1, 4))])
    m["Div"] = make_model([node("Div", ["x", "c"], ["h"]), node("Relu", ["h"], ["y"])], [1, 4],
                          [("c", np.array([2.0, -4.0, 0.5, 3.0]))])
    m["Neg"] = make_model([node("Neg", ["x"], ["h"]), node("Relu", ["h"], ["y"])], [1, 4])
    m["Relu"] = make_model([node("Relu", ["x"], ["y"])], [1, 4])
    m["LeakyRelu"] = make_model([node("LeakyRelu", ["x"], ["y"], alpha=0.3)], [1, 4])
    m["LeakyRelu_negative_slope"] = make_model([node("LeakyRelu", ["x"], ["y"], alpha=-1.5)], [1, 4])
    m["PRelu"] = make_model([node("PRelu", ["x", "s"], ["y"])], [1, 4], [("s", np.array([0.1, -0.5, 2.0, 0.0]))])
    m["Clip"] = make_model([node("Clip", ["x", "lo", "hi"], ["y"])], [1, 4],
                           [("lo", np.array(-0.3)), ("hi", np.array(0.6))])
    m["Clip_min_only"] = make_model([node("Clip", ["x", "lo"], ["y"])], [1, 4], [("lo", np.array(0.2))])
    m["Clip_max_only"] = make_model([node("Clip", ["x", "", "hi"], ["y"])], [1, 4], [("hi", np.array(-0.1))])
    m["Abs"] = make_model([node("Abs", ["x"], ["y"])], [1, 4])
    m["Max"] = make_model([node("Neg", ["x"], ["n"]), node("Max", ["x", "n", "c"], ["y"])], [1, 4],
                          [("c", rand(4, scale=0.3))])
    m["Min"] = make_model([node("Mul", ["x", "c"], ["n"]), node("Min", ["x", "n"], ["y"])], [1, 4],
                          [("c", rand(4))])
    m["Identity"] = make_model([node("Identity", ["x"], ["i"]), node("Relu", ["i"], ["y"])], [1, 4])
    m["Flatten"] = make_model([node("Reshape", ["x", "s"], ["x3"]), node("Flatten", ["x3"], ["f"], axis=2),
                               node("MatMul", ["f", "W"], ["y"])], [1, 4],
                              [("s", np.array([2, 1, 2])), ("W", rand(2, 3))])
    m["Reshape"] = make_model([node("Reshape", ["x", "s"], ["r"]), node("Relu", ["r"], ["h"]),
                               node("Reshape", ["h", "s2"], ["y"])], [1, 4],
                              [("s", np.array([0, 2, -1])), ("s2", np.array([-1]))])
    m["Transpose"] = make_model([node("Reshape", ["x", "s"], ["r"]), node("Transpose", ["r"], ["y"], perm=[2, 0, 1])],
                                [1, 4], [("s", np.array([1, 2, 2]))])
    m["Concat"] = make_model([node("Relu", ["x"], ["r"]), node("Concat", ["r", "c", "x"], ["y"], axis=-1)],
                             [1, 4], [("c", rand(1, 2))])
    m["Slice"] = make_model([node("Slice", ["x", "st", "en", "ax", "sp"], ["a"]),
                             node("Slice", ["x", "st2", "en2"], ["b"]), node("Concat", ["a", "b"], ["y"], axis=1)],
                            [1, 4], [("st", np.array([-1])), ("en", np.array([-(2**63)])), ("ax", np.array([1])),
                                     ("sp", np.array([-2])), ("st2", np.array([0, 1])), ("en2", np.array([1, 99]))])
    m["Squeeze_Unsqueeze"] = make_model([node("Unsqueeze", ["x", "a"], ["u"]), node("Relu", ["u"], ["r"]),
                                         node("Squeeze", ["r", "a"], ["s"]), node("Squeeze", ["s"], ["y"])],
                                        [1, 4], [("a", np.array([0, -1]))])
    m["BatchNormalization"] = make_model([node("Reshape", ["x", "s"], ["r"]),
                                          node("BatchNormalization", ["r", "g", "b", "mu", "var"], ["bn"], epsilon=1e-3),
                                          node("Relu", ["bn"], ["y"])], [1, 4],
                                         [("s", np.array([1, 2, 1, 2])), ("g", rand(2)), ("b", rand(2)),
                                          ("mu", rand(2)), ("var", np.array([0.5, 2.0]))])
    m["Constant"] = make_model([node("Constant", [], ["c"], value=_tensor("v", rand(4))),
                                node("Add", ["x", "c"], ["h"]), node("Relu", ["h"], ["y"])], [1, 4])
    m["Shape"] = make_model([node("Reshape", ["x", "s"], ["r"]), node("Shape", ["r"], ["shp"]),
                             node("Relu", ["r"], ["h"]), node("Reshape", ["h", "shp"], ["y"])], [1, 4],
                            [("s", np.array([2, 2]))])
    return m


OP_MODELS = _op_models()


@pytest.mark.parametrize("which", sorted(OP_MODELS))
def test_each_op_matches_onnxruntime(which):
    check_against_ort(OP_MODELS[which], 4, seed=len(which))


def test_every_supported_op_has_a_model():
    used = {n.op_type for m in OP_MODELS.values() for n in m.graph.node}
    # the window ops have their models in tests/frontends/test_conv.py (ONNX_CASES)
    from tests.frontends.test_conv import ONNX_CASES

    used |= {op for ops, _, _ in ONNX_CASES.values() for op, _, _ in ops}
    assert set(onnx_frontend.SUPPORTED_OPS) <= used, set(onnx_frontend.SUPPORTED_OPS) - used


@pytest.mark.parametrize("opset", [13, 15, 18, 21])
def test_opsets_13_to_21(opset):
    model = make_model([node("Gemm", ["x", "W"], ["g"]), node("Clip", ["g", "lo", "hi"], ["c"]),
                        node("Unsqueeze", ["c", "a"], ["u"]), node("Squeeze", ["u", "a"], ["y"])], [1, 4],
                       [("W", rand(4, 3)), ("lo", np.array(-0.5)), ("hi", np.array(0.5)), ("a", np.array([0]))],
                       opset=opset)
    check_against_ort(model, 4)


def test_older_opset_is_converted():
    """Opset 11 (Squeeze axes as an attribute) is converted to 13 with onnx.version_converter."""
    model = make_model([node("MatMul", ["x", "W"], ["g"]), node("Unsqueeze", ["g"], ["u"], axes=[0]),
                        node("Relu", ["u"], ["r"]), node("Squeeze", ["r"], ["y"], axes=[0])], [1, 4],
                       [("W", rand(4, 3))], opset=11)
    check_against_ort(model, 4)


def test_dynamic_batch_dimension_is_one_sample():
    model = make_model([node("Gemm", ["x", "W"], ["g"]), node("Relu", ["g"], ["y"])], ["N", 4], [("W", rand(4, 2))])
    graph = onnx_frontend.lower(model)
    assert graph.input_size == 4 and graph.meta["input_shapes"] == {"x": (1, 4)}
    check_against_ort(model, 4)


def test_several_outputs_concatenate_in_order():
    model = make_model([node("Relu", ["x"], ["a"]), node("Neg", ["x"], ["b"])], [1, 3], out_names=("b", "a"))
    x = np.array([0.5, -0.25, 1.0])
    got, _ = mip_outputs(model, x)
    assert_close(got, np.concatenate([-x, np.maximum(x, 0)]))


# ---------------------------------------------------------------------------- random graphs
def random_graph(seed):
    """A seeded random composition of the supported ops on (1, k) tensors."""
    rng = np.random.default_rng(seed)
    n_in = int(rng.integers(2, 6))
    nodes, inits, avail = [], [], [("x", n_in)]
    counter = iter(range(10_000))

    def fresh(p):
        return f"{p}{next(counter)}"

    def const(value):
        nm = fresh("c")
        inits.append((nm, value))
        return nm

    ops = ["Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Relu", "LeakyRelu", "PRelu", "Clip", "Abs", "Max", "Min",
           "Identity", "Neg", "Concat", "Slice", "Reshape", "Flatten", "Transpose", "Unsqueeze", "BatchNormalization"]
    for _ in range(int(rng.integers(2, 7))):
        t, k = avail[int(rng.integers(len(avail)))]
        same = [a for a in avail if a[1] == k and a[0] != t]
        op = ops[int(rng.integers(len(ops)))]
        out = fresh(op.lower())
        if op == "Gemm":
            m_ = int(rng.integers(1, 7))
            nodes.append(node("Gemm", [t, const(rng.normal(0, 1, (k, m_)) / np.sqrt(k)), const(rng.normal(0, .3, m_))],
                              [out]))
            k = m_
        elif op == "MatMul":
            m_ = int(rng.integers(1, 7))
            nodes.append(node("MatMul", [t, const(rng.normal(0, 1, (k, m_)) / np.sqrt(k))], [out]))
            k = m_
        elif op in ("Add", "Sub", "Max", "Min"):
            other = same[0][0] if same and rng.random() < 0.6 else const(rng.normal(0, .5, k))
            nodes.append(node(op, [t, other], [out]))
        elif op == "Mul":
            nodes.append(node(op, [t, const(rng.normal(0, 1, (1, k)))], [out]))
        elif op == "Div":
            nodes.append(node(op, [t, const(rng.choice([-1, 1], k) * rng.uniform(0.5, 2, k))], [out]))
        elif op in ("Relu", "Abs", "Identity", "Neg"):
            nodes.append(node(op, [t], [out]))
        elif op == "LeakyRelu":
            nodes.append(node(op, [t], [out], alpha=float(rng.uniform(-1, 1))))
        elif op == "PRelu":
            nodes.append(node(op, [t, const(rng.uniform(-1, 1, k))], [out]))
        elif op == "Clip":
            lo = float(rng.uniform(-1, 0.2))
            nodes.append(node(op, [t, const(np.array(lo)), const(np.array(lo + rng.uniform(0, 1)))], [out]))
        elif op == "Concat":
            o, ko = avail[int(rng.integers(len(avail)))]
            nodes.append(node(op, [t, o], [out], axis=1))
            k += ko
        elif op == "Slice":
            step = int(rng.choice([1, 2, -1]))
            start = int(rng.integers(0, k)) if step > 0 else int(rng.integers(0, k)) - k
            end = k + 5 if step > 0 else -(k + 5)
            nodes.append(node(op, [t, const(np.array([start])), const(np.array([end])), const(np.array([1])),
                                   const(np.array([step]))], [out]))
            k = len(range(*slice(start, end, step).indices(k)))
        elif op in ("Reshape", "Transpose", "Flatten", "Unsqueeze"):
            mid = fresh("mid")
            if op == "Reshape":
                nodes.append(node("Reshape", [t, const(np.array([k, 1]))], [mid]))
                nodes.append(node("Reshape", [mid, const(np.array([1, -1]))], [out]))
            elif op == "Transpose":
                nodes.append(node("Reshape", [t, const(np.array([k, 1]))], [mid]))
                nodes.append(node("Transpose", [mid], [out], perm=[1, 0]))
            elif op == "Flatten":
                nodes.append(node("Unsqueeze", [t, const(np.array([2]))], [mid]))
                nodes.append(node("Flatten", [mid], [out]))
            else:
                nodes.append(node("Unsqueeze", [t, const(np.array([0]))], [mid]))
                nodes.append(node("Squeeze", [mid, const(np.array([0]))], [out]))
        else:  # BatchNormalization on (N, C)
            nodes.append(node(op, [t, const(rng.uniform(.5, 1.5, k)), const(rng.normal(0, .3, k)),
                                   const(rng.normal(0, .3, k)), const(rng.uniform(.5, 2, k))], [out]))
        avail.append((out, k))
    outs = [avail[-1][0]] + ([avail[-2][0]] if len(avail) > 2 and rng.random() < 0.3 else [])
    leaky = any(n.op_type in ("LeakyRelu", "PRelu") for n in nodes)
    opset = int(rng.integers(16, 19) if leaky else rng.integers(13, 22))  # ORT_DOUBLE_OPSET's reason
    return make_model(nodes, [1, n_in], inits, opset=opset, out_names=outs), n_in


@pytest.mark.parametrize("seed", range(60))
def test_random_graphs_match_onnxruntime(seed):
    model, n_in = random_graph(seed)
    check_against_ort(model, n_in, seed=seed, points=16)


def test_random_graphs_cover_the_supported_ops():
    used = {n.op_type for s in range(60) for n in random_graph(s)[0].graph.node}
    # the window ops (on (N, C, *spatial) tensors) are covered by tests/frontends/test_conv.py
    windows = {"AveragePool", "Conv", "GlobalAveragePool", "GlobalMaxPool", "MaxPool", "Pad"}
    assert used >= set(onnx_frontend.SUPPORTED_OPS) - {"Constant", "Shape"} - windows, \
        set(onnx_frontend.SUPPORTED_OPS) - used - windows


# ---------------------------------------------------------------------------- refusals
REFUSED = {
    "ConvTranspose": lambda: make_model([node("Reshape", ["x", "s"], ["r"]),
                                         node("ConvTranspose", ["r", "w"], ["y"], name="deconv1")],
                                        [1, 4], [("s", np.array([1, 1, 2, 2])), ("w", rand(1, 1, 1, 1))]),
    "LpPool": lambda: make_model([node("Reshape", ["x", "s"], ["r"]),
                                  node("LpPool", ["r"], ["y"], name="pool", kernel_shape=[2, 2])],
                                 [1, 4], [("s", np.array([1, 1, 2, 2]))]),
    "Sigmoid": lambda: make_model([node("Relu", ["x"], ["r"]), node("Sigmoid", ["r"], ["y"], name="sig")], [1, 4]),
    "Tanh": lambda: make_model([node("Tanh", ["x"], ["y"], name="act")], [1, 4]),
    "Softmax": lambda: make_model([node("Softmax", ["x"], ["y"], name="soft")], [1, 4]),
    "Exp": lambda: make_model([node("Exp", ["x"], ["y"], name="exp")], [1, 4]),
    "LSTM": lambda: make_model([node("Reshape", ["x", "s"], ["r"]),
                                node("LSTM", ["r", "W", "R"], ["y"], name="rnn", hidden_size=1)], [1, 4],
                               [("s", np.array([1, 1, 4])), ("W", rand(1, 4, 4)), ("R", rand(1, 4, 1))]),
    "Mul": lambda: make_model([node("Relu", ["x"], ["r"]), node("Mul", ["x", "r"], ["y"], name="square")], [1, 4]),
    "Div": lambda: make_model([node("Relu", ["x"], ["r"]), node("Div", ["c", "x"], ["y"], name="inv")], [1, 4],
                              [("c", rand(4))]),
    "MatMul": lambda: make_model([node("Transpose", ["x"], ["t"]), node("MatMul", ["t", "x"], ["y"], name="outer")],
                                 [1, 4]),
}


@pytest.mark.parametrize("op", sorted(REFUSED))
def test_unsupported_ops_are_refused_by_name(op):
    model = REFUSED[op]()
    bad = next((i, n) for i, n in enumerate(model.graph.node) if n.op_type == op and n.name)
    with pytest.raises(UnsupportedModelError) as err:
        nn2mip.compile(model, input_bounds=(-1, 1))
    msg = str(err.value)
    assert f"op {op} (node {bad[1].name!r}, #{bad[0]})" in msg, msg
    assert "Supported ops" in msg and "Gemm" in msg and "BatchNormalization" in msg
    if op in ("ConvTranspose", "LpPool"):
        assert "convolution or pooling" in msg


def test_ops_on_constants_alone_are_folded():
    """A Sigmoid of a constant is a constant: only input-dependent values must be piecewise linear."""
    model = make_model([node("Sigmoid", ["c"], ["s"]), node("Add", ["x", "s"], ["h"]), node("Relu", ["h"], ["y"])],
                       [1, 4], [("c", rand(4))])
    check_against_ort(model, 4)


def test_dynamic_inner_dimension_and_integer_inputs_are_refused():
    model = make_model([node("Relu", ["x"], ["y"])], [1, "K"])
    with pytest.raises(UnsupportedModelError, match="dynamic dimension 1"):
        onnx_frontend.lower(model)
    graph = helper.make_graph([node("Identity", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.INT64, [1, 2])],
                              [helper.make_tensor_value_info("y", TensorProto.INT64, [1, 2])])
    with pytest.raises(UnsupportedModelError, match="not floating point"):
        onnx_frontend.lower(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]))


# ---------------------------------------------------------------------------- files, registry, CLI
def test_accepts_model_protos_and_onnx_paths(tmp_path):
    model = OP_MODELS["Relu"]
    assert onnx_frontend.accepts(model) and onnx_frontend.accepts("a/b.onnx") and onnx_frontend.accepts(tmp_path / "m.ONNX")
    assert not onnx_frontend.accepts("m.pt2") and not onnx_frontend.accepts(model.graph)


def test_registered_through_the_entry_point():
    assert "onnx" in frontend_registry
    assert "entry point onnx = nn2mip.frontends.onnx" in frontend_registry.origin("onnx")
    assert nn2mip.lowering.find_frontend(OP_MODELS["Relu"]) is onnx_frontend


def test_compile_and_load_model_read_onnx_files(tmp_path):
    path = tmp_path / "m.onnx"
    onnx.save(OP_MODELS["Gemm"], str(path))
    model, meta = load_model(path)
    assert meta == {} and onnx_frontend.accepts(model)
    x = np.array([0.1, -0.4, 0.9, -1.0])
    for source in (str(path), path):
        got, _ = mip_outputs(source, x)
        assert_close(got, run_ort(OP_MODELS["Gemm"], x))


def test_bad_onnx_files_are_clear_errors(tmp_path):
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x00\xffnot protobuf at all\x01")
    with pytest.raises(ModelFileError, match="not an ONNX model"):
        load_model(garbage)
    invalid = tmp_path / "invalid.onnx"
    bad = helper.make_model(helper.make_graph([node("Relu", ["nowhere"], ["y"])], "g",
                                              [helper.make_tensor_value_info("x", D, [1, 2])],
                                              [helper.make_tensor_value_info("y", D, None)]),
                            opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(bad, str(invalid))
    with pytest.raises(ModelFileError, match="not a valid ONNX model"):
        load_model(invalid)
    with pytest.raises(ModelFileError, match="no such file"):
        nn2mip.compile(str(tmp_path / "missing.onnx"), input_bounds=(-1, 1))


def run_cli(args, capsys):
    rc = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_inspect_and_export_read_onnx(tmp_path, capsys):
    path = tmp_path / "m.onnx"
    onnx.save(OP_MODELS["MatMul"], str(path))
    rc, out, _ = run_cli(["inspect", path, "--input-bounds=-1,1", "--summary-only"], capsys)
    assert rc == 0 and "ONNX model (opset 17" in out and "binaries" in out
    lp = tmp_path / "m.lp"
    rc, out, _ = run_cli(["export", path, "--input-bounds=-1,1", "-o", lp], capsys)
    assert rc == 0 and lp.exists() and "5 binary" in out
    (tmp_path / "bad.onnx").write_text("hello")
    rc, _, err = run_cli(["inspect", tmp_path / "bad.onnx"], capsys)
    assert rc == 2 and "not an ONNX model" in err and "Traceback" not in err


def test_without_onnx_the_frontend_loads_and_says_what_to_install(tmp_path):
    """The entry point must load where onnx is absent (else every frontend lookup would fail)."""
    import subprocess
    import sys

    path = tmp_path / "m.onnx"
    onnx.save(OP_MODELS["Relu"], str(path))
    code = ("import sys; sys.modules['onnx'] = None\n"
            "import nn2mip\nfrom nn2mip.errors import UnsupportedModelError\n"
            "from nn2mip.registry import frontends\nassert 'onnx' in frontends.names()\n"
            "try:\n    nn2mip.lower(sys.argv[1])\nexcept UnsupportedModelError as exc:\n    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "pip install 'nn2mip[onnx]'" in out.stdout
