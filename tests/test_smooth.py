"""Smooth activations compiled as piecewise-linear interpolants (``approximate=``): the breakpoints
meet the stated error and realise it, the solved MIP with fixed inputs equals the interpolant
exactly and torch's / onnxruntime's forward pass within the tolerance, and everything else is
refused with a message saying what to do."""

import io
import warnings

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip import cli, smooth
from nn2mip.errors import Nn2mipError, UnsupportedModelError
from nn2mip.smooth import ApproximationError

F64 = torch.float64
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}
ACTS = {"tanh": nn.Tanh, "sigmoid": nn.Sigmoid, "softplus": nn.Softplus, "silu": nn.SiLU}


class XSigmoidX(nn.Module):
    """SiLU written out: x * sigmoid(x)."""

    def forward(self, x):
        return x * torch.sigmoid(x)


def one_layer(kind, seed=0, n_in=3, width=4, scale=2.0):
    torch.manual_seed(seed)
    lin = nn.Linear(n_in, width)
    with torch.no_grad():
        lin.weight.mul_(scale)
    act = XSigmoidX() if kind == "x*sigmoid(x)" else ACTS[kind]()
    return nn.Sequential(lin, act).to(F64).eval()


def torch_out(model, x):
    with torch.no_grad():
        return model(torch.as_tensor(np.atleast_2d(x), dtype=F64)).numpy()


def solve_at(prog, x):
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    return np.asarray(sol.outputs, float)


# ---------------------------------------------------------------------------- breakpoints and errors
@pytest.mark.parametrize("kind", smooth.KINDS)
@pytest.mark.parametrize("tol", [0.05, 0.003])
def test_interpolant_error_is_within_and_close_to_the_tolerance(kind, tol):
    fn = smooth.function(kind)
    rng = np.random.default_rng(1)
    lo, hi = rng.uniform(-6, 0.5, 12), rng.uniform(1, 6, 12)
    lo[0], hi[0] = -6.0, 6.0  # one wide interval: full cells, so the error reaches the tolerance
    ip = smooth.interpolate(fn, lo, hi, tol)
    x = np.linspace(0, 1, 40001)[:, None] * (hi - lo) + lo  # dense points in every unit's interval
    dense = np.abs(ip(x) - fn.f(x)).max(0)
    assert np.all(dense <= tol * (1 + 1e-9)), dense.max()
    np.testing.assert_allclose(ip.errors, dense, rtol=1e-4, atol=1e-12)  # the recorded error is the real one
    assert ip.errors[0] >= 0.999 * tol  # realised: the cells are as wide as the tolerance allows
    # exact at the breakpoints, and the ends of each interval
    for i, p in enumerate(ip.points):
        X = np.tile(lo, (p.size, 1))
        X[:, i] = p
        np.testing.assert_allclose(ip(X)[:, i], fn.f(p), atol=1e-12)


def test_grid_contains_the_inflection_points_and_gets_finer_with_the_tolerance():
    for kind in smooth.KINDS:
        fn = smooth.function(kind)
        g = smooth.grid(fn, -5, 5, 0.01)
        assert all(np.isclose(g, q).any() for q in fn.inflections)
        assert smooth.grid(fn, -5, 5, 0.001).size > g.size
    sharp = smooth.function("softplus", beta=3.0)
    g = smooth.grid(sharp, -2, 2, 0.01)
    assert g.size > 2 and not np.allclose(g, smooth.grid(smooth.function("softplus"), -2, 2, 0.01))
    assert smooth.realised_errors(sharp, [g])[0] <= 0.01


def test_softplus_beta_and_silu_functions_match_torch():
    x = torch.linspace(-8, 8, 1001, dtype=F64)
    np.testing.assert_allclose(smooth.function("softplus", 2.5).f(x.numpy()),
                               nn.functional.softplus(x, beta=2.5, threshold=1e9).numpy(), atol=1e-12)
    np.testing.assert_allclose(smooth.function("silu").f(x.numpy()), nn.functional.silu(x).numpy(), atol=1e-12)
    np.testing.assert_allclose(smooth.function("tanh").df(x.numpy()), 1 - torch.tanh(x).numpy() ** 2, atol=1e-12)


# ---------------------------------------------------------------------------- the spec
@pytest.mark.parametrize("bad, match", [
    ({"relu": 0.1}, "key 'relu'"), ({"tanh": -0.01}, "finite number > 0"), ({"tanh": 0}, "finite number > 0"),
    ({"tanh": float("nan")}, "finite number > 0"), ({"tanh": "x"}, "must be a number"), ({}, "empty"),
    (0.01, "takes a dict"), ("tanh", "not NAME=TOL"), ("gelu=0.1", "key 'gelu'"),
])
def test_bad_specs_are_refused_clearly(bad, match):
    with pytest.raises(ApproximationError, match=match) as err:
        nn2mip.compile(one_layer("tanh"), input_bounds=(-1, 1), approximate=bad)
    assert isinstance(err.value, Nn2mipError)


def test_cli_form_parses():
    assert smooth.as_spec("tanh=0.01, SiLU=2e-3").tolerances == {"tanh": 0.01, "silu": 0.002}


# ---------------------------------------------------------------------------- torch: exactness
@pytest.mark.parametrize("kind", ["tanh", "sigmoid", "softplus", "silu", "x*sigmoid(x)"])
def test_torch_mip_equals_the_interpolant_and_is_within_tolerance_of_torch(kind):
    tol = 0.01
    model = one_layer(kind)
    key = "silu" if kind == "x*sigmoid(x)" else kind
    prog = nn2mip.compile(model, input_bounds=(-1, 1), approximate={key: tol})
    (rec,) = prog.graph.meta["approximations"]
    assert rec["op"] == key and rec["units"] == 4 and rec["tolerance"] == tol
    assert 0.5 * tol <= rec["max_error"] <= tol  # the weights spread the intervals over several cells
    assert 0 < prog.stats["binaries"] <= rec["relus"]  # one per ReLU, less any the passes prove stable
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (400, 3))
    ir, ref = prog.graph.evaluate(X), torch_out(model, X)
    assert np.abs(ir - ref).max() <= tol + 1e-9
    assert np.abs(ir - ref).max() >= 0.2 * tol  # random points do see the approximation
    for x in X[:3]:
        got = solve_at(prog, x)
        np.testing.assert_allclose(got, prog.graph.evaluate(x), atol=1e-7)  # exactly the interpolant
        assert np.abs(got - torch_out(model, x)[0]).max() <= tol + 1e-7


def test_softplus_beta_and_deeper_nets_are_exact_to_their_interpolant():
    torch.manual_seed(3)
    model = nn.Sequential(nn.Linear(2, 5), nn.Softplus(beta=2.0), nn.Linear(5, 4), nn.Tanh(), nn.Linear(4, 2),
                          nn.Sigmoid()).to(F64).eval()
    tol = 0.005
    prog = nn2mip.compile(model, input_bounds=(-2, 2), approximate={"softplus": tol, "tanh": tol, "sigmoid": tol})
    recs = prog.graph.meta["approximations"]
    assert [r["op"] for r in recs] == ["softplus(beta=2)", "tanh", "sigmoid"]
    assert all(r["max_error"] <= tol for r in recs)
    X = np.random.default_rng(1).uniform(-2, 2, (300, 2))
    # the errors compound through the later layers: |W| times the earlier ones, still small
    assert np.abs(prog.graph.evaluate(X) - torch_out(model, X)).max() <= 0.05
    for x in X[:2]:
        np.testing.assert_allclose(solve_at(prog, x), prog.graph.evaluate(x), atol=1e-7)


def test_the_interpolant_is_over_the_propagated_bounds():
    model = one_layer("tanh")
    narrow = nn2mip.compile(model, input_bounds=(-0.2, 0.2), approximate={"tanh": 0.01})
    wide = nn2mip.compile(model, input_bounds=(-1, 1), approximate={"tanh": 0.01})
    n, w = narrow.graph.meta["approximations"][0], wide.graph.meta["approximations"][0]
    assert w["interval"][0] < n["interval"][0] < n["interval"][1] < w["interval"][1]
    assert n["relus"] < w["relus"]


def test_optimisation_over_the_box_agrees_with_the_interpolant():
    """Maximise an output over the input box: the optimum is attained by the returned input."""
    model = one_layer("sigmoid", seed=4)
    prog = nn2mip.compile(model, input_bounds=(-1, 1), approximate={"sigmoid": 0.01})
    prog.model.objective = -prog.outputs[0]  # minimise the negative
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal"
    x = np.asarray(sol.inputs, float)
    assert abs(sol.outputs[0] - prog.graph.evaluate(x)[0]) <= 1e-7
    grid = np.random.default_rng(0).uniform(-1, 1, (2000, 3))
    assert sol.outputs[0] >= prog.graph.evaluate(grid)[:, 0].max() - 1e-7


# ---------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("kind", ["tanh", "sigmoid", "softplus", "silu"])
def test_without_approximate_smooth_activations_are_refused_naming_the_option(kind):
    ep = torch.export.export(one_layer(kind), (torch.zeros(1, 3, dtype=F64),))
    with pytest.raises(UnsupportedModelError) as err:
        nn2mip.compile(ep, input_bounds=(-1, 1))
    msg = str(err.value)
    assert f"aten.{kind}" in msg and "approximate=" in msg and "nonlinear" in msg


def test_an_activation_missing_from_the_spec_is_refused():
    with pytest.raises(UnsupportedModelError, match=r"\(tanh\).*approximate=\{'tanh'"):
        nn2mip.compile(one_layer("tanh"), input_bounds=(-1, 1), approximate={"sigmoid": 0.01})


def test_unbounded_inputs_are_refused():
    with pytest.raises(UnsupportedModelError, match="infinite pre-activation bound.*input_bounds"):
        nn2mip.compile(one_layer("tanh"), approximate={"tanh": 0.01})


def test_horizon_programs_are_refused():
    with pytest.raises(ApproximationError, match="plain networks"):
        nn2mip.compile(one_layer("tanh", n_in=3, width=2), horizon=2, state_dim=2, action_dim=1,
                       state_bounds=(-1, 1), action_bounds=(-1, 1), approximate={"tanh": 0.01})


def test_a_frontend_without_the_option_is_refused():
    g = nn2mip.lower(nn.Sequential(nn.Linear(2, 2), nn.ReLU()).to(F64), input_bounds=(-1, 1))
    from nn2mip.lowering import _approximate_option

    class Plain:
        name = "plain"

        @staticmethod
        def lower(model):
            return g

    with pytest.raises(UnsupportedModelError, match="does not approximate"):
        _approximate_option(Plain, {"tanh": 0.1}, (-1, 1))


def test_input_bounds_of_the_wrong_size_are_a_clear_error():
    with pytest.raises(Nn2mipError, match="input_bounds must be a pair.*length 3"):
        nn2mip.compile(one_layer("tanh"), input_bounds=(np.zeros(2), np.ones(2)), approximate={"tanh": 0.01})


# ---------------------------------------------------------------------------- ONNX
import onnx  # noqa: E402  (part of dev: a missing install must fail, not skip)
import onnxruntime as ort  # noqa: E402


def to_onnx(model, n_in):
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model.eval(), (torch.zeros(1, n_in, dtype=F64),), buf, dynamo=False, input_names=["x"],
                          opset_version=17)
    return onnx.load_from_string(buf.getvalue())


def run_ort(model, X):
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    return np.stack([sess.run(None, {name: np.asarray(x, np.float64)[None]})[0][0] for x in X])


@pytest.mark.parametrize("kind", ["tanh", "sigmoid", "softplus", "silu"])
def test_onnx_mip_equals_the_interpolant_and_is_within_tolerance_of_onnxruntime(kind):
    tol = 0.01
    torch_model = one_layer(kind, seed=2)
    model = to_onnx(torch_model, 3)
    if kind == "silu":  # torch writes SiLU as Mul(x, Sigmoid(x))
        assert {"Sigmoid", "Mul"} <= {n.op_type for n in model.graph.node}
    prog = nn2mip.compile(model, input_bounds=(-1, 1), approximate={kind: tol})
    (rec,) = prog.graph.meta["approximations"]
    assert rec["op"] == kind and rec["max_error"] <= tol

    def reference(X):  # onnxruntime has no float64 Softplus kernel: torch's forward pass there
        return torch_out(torch_model, X) if kind == "softplus" else run_ort(model, X)

    X = np.random.default_rng(5).uniform(-1, 1, (200, 3))
    assert np.abs(prog.graph.evaluate(X) - reference(X)).max() <= tol + 1e-9
    for x in X[:2]:
        got = solve_at(prog, x)
        np.testing.assert_allclose(got, prog.graph.evaluate(x), atol=1e-7)
        assert np.abs(got - reference([x])[0]).max() <= tol + 1e-7


def _helper_model(nodes):
    from onnx import TensorProto, helper

    D = TensorProto.DOUBLE
    W = helper.make_tensor("W", D, (3, 2), np.random.default_rng(0).normal(0, 2, 6).tolist())
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "W"], ["z"])] + nodes, "g",
                              [helper.make_tensor_value_info("x", D, [1, 3])],
                              [helper.make_tensor_value_info("y", D, None)], initializer=[W])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    return onnx.shape_inference.infer_shapes(model, strict_mode=True)


def test_onnx_silu_in_either_operand_order_and_a_shared_sigmoid():
    from onnx import helper

    silu = _helper_model([helper.make_node("Sigmoid", ["z"], ["s"]), helper.make_node("Mul", ["s", "z"], ["y"])])
    prog = nn2mip.compile(silu, input_bounds=(-1, 1), approximate={"silu": 0.01})
    assert [r["op"] for r in prog.graph.meta["approximations"]] == ["silu"]
    # a Sigmoid used elsewhere too is a sigmoid, and the product of two variables is refused
    shared = _helper_model([helper.make_node("Sigmoid", ["z"], ["s"]), helper.make_node("Mul", ["s", "z"], ["m"]),
                            helper.make_node("Add", ["m", "s"], ["y"])])
    with pytest.raises(UnsupportedModelError, match="op Mul.*two input-dependent"):
        nn2mip.compile(shared, input_bounds=(-1, 1), approximate={"silu": 0.01, "sigmoid": 0.01})


def test_onnx_refusal_names_the_option():
    from onnx import helper

    model = _helper_model([helper.make_node("Tanh", ["z"], ["y"], name="act")])
    with pytest.raises(UnsupportedModelError) as err:
        nn2mip.compile(model, input_bounds=(-1, 1))
    assert "op Tanh (node 'act', #1)" in str(err.value) and "approximate=" in str(err.value)


def test_inspect_and_export_take_approximate(tmp_path, capsys):
    path = tmp_path / "m.onnx"
    onnx.save(to_onnx(one_layer("tanh"), 3), str(path))
    assert cli.main(["inspect", str(path), "--input-bounds", "-1,1", "--approximate", "tanh=0.02",
                     "--summary-only"]) == 0
    out = capsys.readouterr().out
    assert "approximated activations" in out and "tanh" in out and "tol 0.02" in out and "max error" in out
    assert cli.main(["inspect", str(path), "--approximate", "tanh=0.02"]) == 2
    assert "--approximate needs --input-bounds" in capsys.readouterr().err
    mps = tmp_path / "m.mps"
    assert cli.main(["export", str(path), "--input-bounds", "-1,1", "--approximate", "tanh=0.02",
                     "-o", str(mps)]) == 0
    assert mps.exists() and mps.stat().st_size > 0
