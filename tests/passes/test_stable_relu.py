import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.ir import ID, RELU, ZERO, Graph
from nn2mip.passes import IntervalBounds, StableRelu

SETTINGS = settings(max_examples=40, deadline=None)


@SETTINGS
@given(data=st.data())
def test_stable_relu_preserves_function_inside_the_bounds(gen, data):
    net, g = data.draw(gen.torch_graphs(modes=("relu", "mixed")))
    g, _ = IntervalBounds().run(g)
    before = g.copy()
    g, _ = StableRelu().run(g)
    gen.same(before, g, gen.points(g))
    assert g.summary().binaries <= before.summary().binaries


def test_stable_units_become_id_or_zero_and_get_no_binary():
    g = Graph()
    g.add_input("x", 1, 1.0, 2.0)
    g.add_affine("h", {"x": np.array([[1.0], [-1.0], [1.0]])}, [0.0, 0.0, -1.5])
    g.add_activation("a", "h", "relu")
    g.set_outputs("a")
    IntervalBounds().run(g)
    assert g.summary().binaries == 1
    g, changed = StableRelu().run(g)
    assert changed and list(g.node("a")["kinds"]) == [ID, ZERO, RELU]
    assert g.summary().binaries == 1 and g.summary().relu == 1
    assert StableRelu().run(g)[1] is False
