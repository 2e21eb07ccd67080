import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.ir import ID, RELU, ZERO, Graph
from nn2mip.passes import DropZero

SETTINGS = settings(max_examples=40, deadline=None)


@SETTINGS
@given(data=st.data())
def test_drop_zero_preserves_function(gen, data):
    g = data.draw(gen.ir_graphs())
    before = g.copy()
    g, _ = DropZero().run(g)
    g.lint()
    gen.same(before, g, gen.points(before))
    assert g.output_size == before.output_size and g.input_size == before.input_size


@SETTINGS
@given(data=st.data())
def test_drop_zero_on_torch_preserves_function_and_removes_zero_units(gen, data):
    net, g = data.draw(gen.torch_graphs())
    before = g.copy()
    g, _ = DropZero().run(g)
    gen.same(before, g, gen.points(before))
    assert g.summary().zero == 0  # sequential nets: every zero unit sits before a Linear
    assert g.summary().nodes <= before.summary().nodes


def _net():
    g = Graph()
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.array([[1.0, 2], [3, 4], [5, 6], [7, 8]])}, [0.1, 0.2, 0.3, 0.4])
    g.add_activation("a", "h", [RELU, ZERO, RELU, ID])
    # unit 2 (relu) has an all-zero outgoing column: dead
    g.add_affine("y", {"a": np.array([[1.0, 5, 0, 2], [0, 1, 0, 3]])}, [0.0, 1])
    g.set_outputs("y")
    return g


def test_zero_and_unused_units_vanish():
    g = _net()
    before = g.copy()
    g, changed = DropZero().run(g)
    assert changed
    assert g.node("a")["size"] == 2 and list(g.node("a")["kinds"]) == [RELU, ID]
    assert g.weight("a", "y").shape == (2, 2)
    assert g.weight("x", "h").shape == (2, 2)
    x = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    np.testing.assert_allclose(g.evaluate(x), before.evaluate(x))
    assert DropZero().run(g)[1] is False  # fixpoint


def test_constant_units_fold_into_bias_and_disconnected_nodes_go():
    g = Graph()
    g.add_input("x", 1, -1, 1)
    g.add_affine("c", {"x": np.zeros((2, 1))}, [2.0, -3.0])  # a constant layer
    g.add_activation("r", "c", "relu")  # relu(2)=2, relu(-3)=0
    g.add_affine("side", {"x": np.ones((3, 1))})  # reaches no output
    g.add_affine("y", {"r": np.array([[1.0, 1.0]]), "x": np.array([[1.0]])})
    g.set_outputs("y")
    before = g.copy()
    g, _ = DropZero().run(g)
    assert set(g.nx.nodes) == {"x", "y"}
    np.testing.assert_allclose(g.node("y")["bias"], [2.0])
    np.testing.assert_allclose(g.evaluate(np.array([[0.5]])), before.evaluate(np.array([[0.5]])))


def test_output_sizes_are_kept_even_when_constant():
    g = Graph()
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.ones((3, 2))})
    g.add_activation("a", "h", [ZERO, ZERO, ZERO])
    g.set_outputs("a")
    g, _ = DropZero().run(g)
    g.lint()
    assert g.output_size == 3
    np.testing.assert_allclose(g.evaluate(np.ones(2)), 0.0)


def test_all_zero_output_affine_stays_attached():
    g = Graph()
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.ones((3, 2))})
    g.add_activation("a", "h", [ZERO, ZERO, ZERO])
    g.add_affine("y", {"a": np.ones((2, 3))}, [1.0, 2.0])
    g.set_outputs("y")
    g, _ = DropZero().run(g)
    g.lint()
    assert set(g.nx.nodes) == {"x", "y"}
    np.testing.assert_allclose(g.evaluate(np.zeros(2)), [1.0, 2.0])


def test_split_parent_frees_the_units_an_activation_does_not_read():
    # h feeds a (relu units 0,1 read) and y directly through units 2,3: a's units 2,3 are dead
    g = Graph()
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.arange(8.0).reshape(4, 2) - 3})
    g.add_activation("a", "h", [RELU, RELU, ID, ID])
    g.add_affine("y", {"a": np.array([[1.0, 1, 0, 0]]), "h": np.array([[0.0, 0, 1, 1]])})
    g.set_outputs("y")
    before = g.copy()
    g, _ = DropZero().run(g)
    g.lint()
    assert g.summary().id == 0 and g.summary().relu == 2
    x = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    np.testing.assert_allclose(g.evaluate(x), before.evaluate(x))
    assert g.summary().nonzeros == before.summary().nonzeros  # rows moved, none copied
    assert DropZero().run(g)[1] is False
