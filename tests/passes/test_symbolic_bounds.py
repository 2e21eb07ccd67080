"""SymbolicBounds: sound (sampling), never looser than intervals, tighter where correlations matter,
function and binaries preserved, linear forms of free variables carried to the outputs."""

import numpy as np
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
