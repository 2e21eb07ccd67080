"""SymbolicBounds: sound (sampling), never looser than intervals, tighter where correlations matter,
function and binaries preserved, linear forms of free variables carried to the outputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.ir import ID, RELU, Graph
from nn2mip.passes import IntervalBounds, StableRelu, SymbolicBounds
from nn2mip.passes.interval_bounds import propagate
from nn2mip.passes.symbolic_bounds import LinearForms, propagate_symbolic
from nn2mip.pipeline import PassManager, random_points

TOL = 1e-9


def assert_inside(graph, vals):
    for n in graph.topo():
        d, v = graph.node(n), vals[n]
        assert np.all(v >= d["lb"] - TOL * (1 + np.abs(v))), (n, float((v - d["lb"]).min()))
        assert np.all(v <= d["ub"] + TOL * (1 + np.abs(v))), (n, float((d["ub"] - v).min()))


def assert_not_looser(tight, loose):
    for n in loose.topo():
        a, b = tight.node(n), loose.node(n)
        assert np.all(a["lb"] >= b["lb"]) and np.all(a["ub"] <= b["ub"]), n


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_sound_and_never_looser_than_intervals(gen, data):
    g = data.draw(gen.ir_graphs())
    propagate(g, reset=True)
    interval = g.copy()
    g, _ = SymbolicBounds().run(g)
    assert_not_looser(g, interval)
    # every sampled value (box corners included) lies inside the symbolic bounds
    assert_inside(g, g.evaluate_all(random_points(g, n=512, seed=3)))


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_function_preserved_and_binaries_never_increase(gen, data):
    g = data.draw(gen.ir_graphs())
    before = g.copy()
    pm = PassManager([IntervalBounds(), StableRelu()])
    ref, _ = pm.run(g.copy())
    opt, _ = PassManager([IntervalBounds(), StableRelu(), SymbolicBounds()], debug=True).run(g)
    pts = random_points(before, n=256, seed=5)
    np.testing.assert_allclose(opt.evaluate(pts), before.evaluate(pts), rtol=1e-9, atol=1e-9)
    assert opt.summary().binaries <= ref.summary().binaries


def _cancel_graph():
    """out = relu((x + 0.5) - x): intervals see [-1.5, 2.5] for a constant 0.5."""
    g = Graph("cancel")
    g.add_input("x", 1, -1.0, 1.0)
    g.add_affine("h", {"x": [[1.0], [1.0]]}, [0.5, 0.0])
    g.add_activation("a", "h", "id")
    g.add_affine("z", {"a": [[1.0, -1.0]]}, [0.0])
    g.add_activation("r", "z", "relu")
    g.add_affine("out", {"r": [[1.0]]})
    g.set_outputs(["out"])
    return g


def test_correlation_makes_a_unit_stable_that_intervals_cannot():
    g = _cancel_graph()
    ref, _ = PassManager([IntervalBounds(), StableRelu()]).run(g.copy())
    assert ref.summary().binaries == 1
    opt, _ = PassManager([IntervalBounds(), StableRelu(), SymbolicBounds()]).run(g)
    assert opt.summary().binaries == 0
    assert opt.node("r")["kinds"][0] == ID
    np.testing.assert_allclose([opt.node("z")["lb"][0], opt.node("z")["ub"][0]], 0.5, atol=1e-6)


def test_relu_relaxation_bounds_through_unstable_units():
    # z = relu(x) - relu(x - 0.2) on x in [-1, 2]: in [0, 0.2]; intervals give [-1.8, 2],
    # the DeepPoly relaxations (lower slopes 1 here) [-1, 1.2]
    g = Graph("diff")
    g.add_input("x", 1, -1.0, 2.0)
    g.add_affine("h", {"x": [[1.0], [1.0]]}, [0.0, -0.2])
    g.add_activation("a", "h", "relu")
    g.add_affine("z", {"a": [[1.0, -1.0]]})
    g.add_activation("r", "z", "relu")
    g.add_affine("out", {"r": [[1.0]]})
    g.set_outputs(["out"])
    propagate(g, reset=True)
    wide = g.node("z")["ub"][0] - g.node("z")["lb"][0]
    g, changed = SymbolicBounds().run(g)
    assert changed
    assert wide > 3.7
    np.testing.assert_allclose([g.node("z")["lb"][0], g.node("z")["ub"][0]], [-1.0, 1.2], atol=1e-6)
    assert_inside(g, g.evaluate_all(np.linspace(-1, 2, 401)[:, None]))


def test_infinite_input_sides_stay_sound_without_nan():
    g = _cancel_graph()
    g.set_input_bounds(-np.inf, 1.0)
    propagate(g, reset=True)
    g, _ = SymbolicBounds().run(g)
    for n in g.topo():
        assert not np.isnan(g.node(n)["lb"]).any() and not np.isnan(g.node(n)["ub"]).any()
    # x - x cancels even on an unbounded input: z = 0.5 exactly
    assert g.node("z")["lb"][0] > 0.49 and g.node("z")["ub"][0] < 0.51
    assert_inside(g, g.evaluate_all(np.linspace(-1e3, 1, 101)[:, None]))
    unbounded = Graph("free")
    unbounded.add_input("x", 2)
    unbounded.add_affine("h", {"x": np.eye(2)})
    unbounded.set_outputs(["h"])
    assert SymbolicBounds().run(unbounded)[1] is False  # nothing to substitute into


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_input_forms_and_output_forms_are_sound(gen, data):
    """Inputs as linear forms of free variables f (x = P f + q, bounds loosened by a slack):
    the node bounds hold for every sampled f, and the returned output forms bound the output."""
    g = data.draw(gen.ir_graphs())
    k = g.input_size
    seed = data.draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    nf = int(rng.integers(1, 6))
    P = rng.normal(size=(k, nf))
    q = rng.normal(size=k)
    slack = rng.uniform(0, 0.3, k)
    f_lo = rng.uniform(-1, 0, nf)
    f_hi = f_lo + rng.uniform(0.1, 2, nf)
    forms = LinearForms(P, q - slack, P.copy(), q + slack)
    x_lo, x_hi = forms.concretize(f_lo, f_hi)
    g.set_input_bounds(x_lo, x_hi)
    propagate(g, reset=True)
    interval = g.copy()
    _, out = propagate_symbolic(g, forms, (f_lo, f_hi), want_output_forms=True)
    assert_not_looser(g, interval)
    F = rng.uniform(f_lo, f_hi, size=(512, nf))
    F[:128] = np.where(rng.random((128, nf)) < 0.5, f_lo, f_hi)
    X = F @ P.T + q + rng.uniform(-1, 1, size=(512, k)) * slack
    vals = g.evaluate_all(X)
    assert_inside(g, vals)
    y = g.evaluate(X)
    assert out.size == y.shape[1]
    lo = F @ out.A_lo.T + out.c_lo
    hi = F @ out.A_hi.T + out.c_hi
    assert np.all(y >= lo - TOL * (1 + np.abs(y))) and np.all(y <= hi + TOL * (1 + np.abs(y)))


def test_forms_carry_correlation_that_a_box_loses():
    """x = (f, f) as forms: x0 - x1 = 0 is exact through forms, a box of x sees [-2, 2]."""
    g = Graph("pair")
    g.add_input("x", 2, -1.0, 1.0)
    g.add_affine("z", {"x": [[1.0, -1.0]]}, [0.1])
    g.add_activation("r", "z", "relu")
    g.add_affine("out", {"r": [[1.0]]})
    g.set_outputs(["out"])
    propagate(g, reset=True)
    assert g.node("z")["lb"][0] < 0 < g.node("z")["ub"][0]
    forms = LinearForms(np.ones((2, 1)), np.zeros(2), np.ones((2, 1)), np.zeros(2))
    sym = SymbolicBounds(input_forms=forms, free_bounds=(np.array([-1.0]), np.array([1.0])), output_forms=True)
    g, _ = sym.run(g)
    g, _ = StableRelu().run(g)
    assert g.node("r")["kinds"][0] == ID
    np.testing.assert_allclose(sym.result_forms.A_lo, 0.0, atol=1e-12)
    np.testing.assert_allclose([sym.result_forms.c_lo[0], sym.result_forms.c_hi[0]], 0.1, atol=1e-6)
    assert g.node("r")["kinds"].dtype == np.int8 and RELU not in g.node("r")["kinds"]


def _cnn_graph(seed, monkeypatch):
    """A small CNN (conv - relu - maxpool - conv - maxpool of the affine conv - linear) lowered by
    torch.export with every coefficient block stored sparse."""
    import torch
    from torch import nn

    from nn2mip.frontends import affine, torch_export

    monkeypatch.setattr(affine, "SPARSE_EDGE_MIN", 0)
    torch.manual_seed(seed)
    m = nn.Sequential(nn.Conv2d(1, 3, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(3, 2, 2),
                      nn.MaxPool2d(2, ceil_mode=True), nn.Flatten(), nn.Linear(8, 2)).double().eval()
    ep = torch.export.export(m, (torch.zeros(1, 1, 8, 8, dtype=torch.float64),))
    g = torch_export.lower(ep)
    g.set_input_bounds(-1.0, 1.0)
    return g


@pytest.mark.parametrize("seed", range(3))
def test_conv_and_max_nodes_bounds_are_sound(seed, monkeypatch):
    """Random inputs in the box lie inside the interval and the symbolic bounds of every node,
    max nodes and sparse edges included; symbolic bounds are never looser."""
    import scipy.sparse as sp

    g = _cnn_graph(seed, monkeypatch)
    assert {g.op(n) for n in g.topo()} == {"input", "affine", "act", "max"}
    edges = [g.weight(p, n) for n in g.topo() if g.op(n) == "affine" for p in g.parents(n)]
    assert sum(sp.issparse(W) for W in edges) >= 2  # the convolutions (the linear head is dense)
    propagate(g, reset=True)
    vals = g.evaluate_all(random_points(g, n=3000, seed=seed))
    assert_inside(g, vals)
    loose = g.copy()
    SymbolicBounds().run(g)
    assert_inside(g, vals)
    assert_not_looser(g, loose)


def test_max_relaxation_keeps_the_correlation_with_its_elements():
    """``z = max(x0, x1) - x0`` is >= 0: intervals say >= -1, the lower bound ``y >= x0`` proves 0;
    ``w = x0 + x1 - max(x0, x1)`` is <= 1 (the upper bound ``y <= max u``)."""
    g = Graph("m")
    g.add_input("x", 2, 0.0, 1.0)
    g.add_max("y", "x", [[0, 1]])
    g.add_affine("z", {"y": np.array([[1.0], [-1.0]]), "x": np.array([[-1.0, 0.0], [1.0, 1.0]])}, [0.0, 0.0])
    g.add_activation("r", "z", "relu")
    g.set_outputs("r")
    propagate(g, reset=True)
    assert g.node("z")["lb"][0] == pytest.approx(-1.0, abs=1e-6)
    SymbolicBounds().run(g)
    assert g.node("z")["lb"][0] >= -1e-8 and g.node("z")["ub"][1] <= 2.0 + 1e-8
    assert_inside(g, g.evaluate_all(random_points(g, n=2000, seed=0)))
