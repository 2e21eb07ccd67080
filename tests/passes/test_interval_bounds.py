import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.ir import Graph
from nn2mip.passes import IntervalBounds

SETTINGS = settings(max_examples=40, deadline=None)


def assert_sound(graph, pts, tol=1e-9):
    """Every node's sampled values lie inside its bounds."""
    vals = graph.evaluate_all(pts)
    for n, v in vals.items():
        d = graph.node(n)
        assert np.all(v >= d["lb"] - tol * (1 + np.abs(d["lb"]))), n
        assert np.all(v <= d["ub"] + tol * (1 + np.abs(d["ub"]))), n


@SETTINGS
@given(data=st.data())
def test_interval_bounds_are_sound(gen, data):
    g = data.draw(gen.ir_graphs())
    g, _ = IntervalBounds().run(g)
    g.lint(require_bounds=True)
    assert_sound(g, gen.points(g, n=512))


def test_interval_exact_on_one_layer():
    g = Graph()
    g.add_input("x", 2, [-1, 0], [1, 2])
    g.add_affine("h", {"x": np.array([[1.0, -2.0]])}, [0.5])
    g.set_outputs("h")
    IntervalBounds().run(g)
    np.testing.assert_allclose(g.node("h")["lb"], [0.5 - 1 - 4], rtol=1e-8)
    np.testing.assert_allclose(g.node("h")["ub"], [0.5 + 1], rtol=1e-8)
    assert IntervalBounds().run(g)[1] is False
