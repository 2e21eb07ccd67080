import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.frontends.torch_sequential import lower
from nn2mip.ir import ID, RELU, Graph
from nn2mip.passes import DropZero, FoldIdentity
from nn2mip.pipeline import PassManager

SETTINGS = settings(max_examples=40, deadline=None)


@SETTINGS
@given(data=st.data(), growth=st.sampled_from([1.0, float("inf")]))
def test_fold_identity_preserves_function(gen, data, growth):
    g = data.draw(gen.ir_graphs())
    before = g.copy()
    g, _ = FoldIdentity(max_growth=growth).run(g)
    g.lint()
    gen.same(before, g, gen.points(before))


@SETTINGS
@given(data=st.data())
def test_fold_identity_on_torch_preserves_function(gen, data):
    net, g = data.draw(gen.torch_graphs())
    before = g.copy()
    g, _ = PassManager([DropZero(), FoldIdentity()]).run(g)
    gen.same(before, g, gen.points(before))
    s = g.summary()
    assert s.id == 0 and s.zero == 0
    assert s.nonzeros <= before.summary().nonzeros  # the default rule never grows nonzeros


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_all_id_network_becomes_one_affine_map(gen, data):
    net, g = data.draw(gen.torch_graphs(modes=("id",)))
    before = g.copy()
    g, _ = PassManager([DropZero(), FoldIdentity(max_growth=float("inf"))]).run(g)
    assert [g.op(n) for n in g.topo()] == ["input", "affine"]
    gen.same(before, g, gen.points(before))


def test_all_id_default_rule_merges_when_it_does_not_grow_nonzeros():
    # 12 -> 64 -> 64 -> 8, all identity: the product 8x12 is far smaller than the chain
    import torch
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(12, 64), torch.nn.Identity(), torch.nn.Linear(64, 64),
                              torch.nn.Linear(64, 8)).double()
    g = lower(net)
    g, _ = PassManager([DropZero(), FoldIdentity()]).run(g)
    assert g.summary().nodes == 2 and g.summary().nonzeros == 8 * 12


def test_bottleneck_is_not_merged_by_default():
    g = Graph()
    g.add_input("x", 16)
    g.add_affine("h", {"x": np.ones((1, 16))})
    g.add_affine("y", {"h": np.ones((16, 1))})
    g.set_outputs("y")
    g1, changed = FoldIdentity().run(g.copy())
    assert not changed and g1.summary().nonzeros == 32
    g2, changed = FoldIdentity(max_growth=float("inf")).run(g.copy())
    assert changed
    g2, _ = DropZero().run(g2)
    assert g2.summary().nodes == 2 and g2.summary().nonzeros == 256


def test_mixed_layer_identity_part_becomes_a_skip():
    rng = np.random.default_rng(3)
    g = Graph()
    g.add_input("x", 3, -1, 1)
    g.add_affine("h1", {"x": rng.normal(size=(6, 3))}, rng.normal(size=6))
    g.add_activation("a1", "h1", [RELU, ID, ID, RELU, ID, ID])
    g.add_affine("h2", {"a1": rng.normal(size=(5, 6))}, rng.normal(size=5))
    g.add_activation("a2", "h2", [ID, RELU, ID, ID, ID])
    g.add_affine("y", {"a2": rng.normal(size=(2, 5))})
    g.set_outputs("y")
    before = g.copy()
    g, _ = PassManager([DropZero(), FoldIdentity()]).run(g)
    s = g.summary()
    assert s.id == 0 and s.relu == 3
    # the relu layers remain, the identity parts became skips from earlier layers
    acts = [n for n in g.nx.nodes if g.op(n) == "act"]
    assert len(acts) == 2
    assert "x" in g.parents("y")  # y reads the input directly through the folded ID units
    x = rng.uniform(-1, 1, (100, 3))
    np.testing.assert_allclose(g.evaluate(x), before.evaluate(x), rtol=1e-9, atol=1e-9)
    assert s.nonzeros < before.summary().nonzeros
