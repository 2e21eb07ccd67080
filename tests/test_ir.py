import numpy as np
import pytest
import torch

from nn2mip.errors import IRLintError, ShapeError
from nn2mip.frontends.torch_sequential import lower
from nn2mip.ir import ID, RELU, ZERO, Graph, as_kinds
from nn2mip.passes import IntervalBounds


def _net():
    g = Graph("t")
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.array([[1.0, 0], [0, 1], [1, 1]])}, [0.0, -5.0, 0.5])
    g.add_activation("a", "h", [RELU, ID, ZERO])
    g.add_affine("y", {"a": np.ones((1, 3)), "x": np.array([[2.0, 0]])})
    g.set_outputs("y")
    return g


def test_lint_accepts_a_good_graph_and_catches_missing_bounds():
    g = _net()
    g.lint()
    with pytest.raises(IRLintError, match="infinite pre-activation bounds"):
        g.lint(require_bounds=True)
    IntervalBounds().run(g)
    g.lint(require_bounds=True)


def test_lint_catches_bad_shapes():
    g = _net()
    g.nx.edges["a", "y"]["W"] = np.ones((1, 2))
    with pytest.raises(IRLintError, match="weight shape"):
        g.lint()
    g = _net()
    g.node("h")["lb"] = np.zeros(2)
    with pytest.raises(IRLintError, match="lb has shape"):
        g.lint()
    g = _net()
    g.node("h")["lb"], g.node("h")["ub"] = np.ones(3), np.zeros(3)
    with pytest.raises(IRLintError, match="lower bound exceeds"):
        g.lint()
    with pytest.raises(ShapeError, match="expected"):
        _net().add_affine("z", {"a": np.ones((2, 2))})
    with pytest.raises(ShapeError, match="kinds has"):
        as_kinds([0, 1], 3)


def test_lint_catches_cycles_and_structure():
    g = _net()
    g.nx.add_edge("y", "h", W=np.ones((3, 1)))
    with pytest.raises(IRLintError, match="cycle"):
        g.lint()
    g = _net()
    g.nx.add_edge("x", "a")
    with pytest.raises(IRLintError, match="exactly one parent"):
        g.lint()
    g = _net()
    g.outputs = []
    with pytest.raises(IRLintError, match="no outputs"):
        g.lint()


def test_summary_counts_units_and_binaries():
    g = _net()
    IntervalBounds().run(g)
    s = g.summary()
    assert (s.relu, s.id, s.zero) == (1, 1, 1)
    assert s.affine_units == 4 and s.inputs == 2 and s.outputs == 1
    assert s.nonzeros == 4 + 3 + 1
    assert s.binaries == 1  # h[0] in [-1, 1] straddles 0
    g.node("h")["lb"][0] = 0.0
    assert g.summary().binaries == 0  # a stable ReLU gets no binary
    text = str(g.summary(before=_net()))
    assert "before" in text and "binaries" in text


def test_str_is_readable():
    text = str(_net())
    assert "x = input(2)" in text and "act(h) {relu:1, id:1, zero:1}" in text
    assert "affine(1) W(1, 3)@a + W(1, 2)@x + b" in text


def test_evaluate_matches_hand_and_torch():
    g = _net()
    x = np.array([[0.5, -0.3], [-1.0, 1.0]])
    h = x @ np.array([[1.0, 0], [0, 1], [1, 1]]).T + [0.0, -5.0, 0.5]
    a = np.stack([np.maximum(h[:, 0], 0), h[:, 1], 0 * h[:, 2]], 1)
    np.testing.assert_allclose(g.evaluate(x), a.sum(1, keepdims=True) + 2 * x[:, :1])
    assert g.evaluate(x[0]).shape == (1,)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.ReLU(), torch.nn.Linear(16, 7),
                              torch.nn.ReLU(), torch.nn.Linear(7, 3)).double()
    gt = lower(net)
    xs = np.random.default_rng(0).normal(size=(64, 5))
    np.testing.assert_allclose(gt.evaluate(xs), net(torch.tensor(xs)).detach().numpy(), rtol=1e-12, atol=1e-12)
    assert set(gt.evaluate_all(xs)) == set(gt.nx.nodes)


def test_meta_is_a_dict_copied_with_the_graph():
    g = _net()
    g.meta["unsound_bounds"] = True
    c = g.copy()
    c.meta["x"] = 1
    assert g.meta == {"unsound_bounds": True} and c.meta["unsound_bounds"] is True


def test_binary_relus_is_lb_below_zero_below_ub():
    from nn2mip.ir import binary_relus

    inf = np.inf
    lb = np.array([-1.0, 0.0, -2.0, 0.0, -inf, -1.0, -inf, -inf, np.nan, -1.0, -1.0])
    ub = np.array([1.0, inf, 0.0, 0.0, 0.0, inf, 1.0, inf, 1.0, 1.0, 1.0])
    kinds = np.array([RELU] * 9 + [ID, ZERO])
    needs, unbounded = binary_relus(kinds, lb, ub)
    assert needs.tolist() == [True, False, False, False, False, True, True, True, True, False, False]
    assert unbounded.tolist() == [False, False, False, False, False, True, True, True, True, False, False]
    g = _net()
    IntervalBounds().run(g)
    assert [m.tolist() for m in g.binary_relus("a")] == [[True, False, False], [False, False, False]]


# ---------------------------------------------------------------------------- sparse edges, max nodes
def _pool_net(sparse: bool):
    import scipy.sparse as sp

    rng = np.random.default_rng(0)
    W = rng.normal(size=(6, 4)) * (rng.random((6, 4)) < 0.5)
    g = Graph("p")
    g.add_input("x", 4, -1, 1)
    g.add_affine("h", {"x": sp.csr_array(W) if sparse else W}, rng.normal(size=6))
    g.add_activation("a", "h", "relu")
    g.add_max("m", "a", [[0, 1, 2], [3, 4], [5], [0, 5]])
    g.add_affine("y", {"m": rng.normal(size=(2, 4)), "x": sp.csr_array(np.eye(2, 4)) if sparse else np.eye(2, 4)})
    g.set_outputs("y")
    return g


def test_sparse_edges_evaluate_and_count_like_dense_ones():
    import scipy.sparse as sp

    dense, sparse = _pool_net(False), _pool_net(True)
    assert sp.issparse(sparse.weight("x", "h")) and not sp.issparse(dense.weight("x", "h"))
    X = np.random.default_rng(1).uniform(-1, 1, (50, 4))
    np.testing.assert_allclose(sparse.evaluate(X), dense.evaluate(X), atol=1e-12)
    assert sparse.summary().nonzeros == dense.summary().nonzeros
    IntervalBounds().run(dense)
    IntervalBounds().run(sparse)
    for n in dense.topo():
        np.testing.assert_allclose(sparse.node(n)["lb"], dense.node(n)["lb"])
        np.testing.assert_allclose(sparse.node(n)["ub"], dense.node(n)["ub"])
    c = sparse.copy()
    assert sp.issparse(c.weight("x", "h")) and c.weight("x", "h") is not sparse.weight("x", "h")
    sparse.nx.edges["x", "h"]["W"].data[0] = np.nan
    with pytest.raises(IRLintError, match="non-finite"):
        sparse.lint()


def test_max_node_evaluates_bounds_and_lints():
    g = _pool_net(False)
    vals = g.evaluate_all(np.random.default_rng(2).uniform(-1, 1, (40, 4)))
    a = vals["a"]
    want = np.stack([a[:, :3].max(1), a[:, 3:5].max(1), a[:, 5], np.maximum(a[:, 0], a[:, 5])], 1)
    np.testing.assert_array_equal(vals["m"], want)
    g.node("a")["kinds"] = np.full(6, ID)  # the max node is then the first with infinite bounds
    with pytest.raises(IRLintError, match="max node 'm': .* infinite bounds"):
        g.lint(require_bounds=True)
    g.node("a")["kinds"] = np.full(6, RELU)
    IntervalBounds().run(g)
    g.lint(require_bounds=True)
    assert np.all(vals["m"] >= g.node("m")["lb"] - 1e-12) and np.all(vals["m"] <= g.node("m")["ub"] + 1e-12)
    s = g.summary()
    assert s.max_units == 4 and 0 < s.max_binaries <= 7 and s.binaries == s.unstable_relu + s.max_binaries
    assert "max units" in str(s) and "max(a)" in str(g)
    bad = g.copy()
    bad.node("m")["idx"] = bad.node("m")["idx"] + 5
    with pytest.raises(IRLintError, match="outside the parent"):
        bad.lint()
    bad = g.copy()
    bad.node("m")["ptr"] = np.array([0, 3, 3, 6, 8])
    with pytest.raises(IRLintError, match="malformed"):
        bad.lint()
    with pytest.raises(ShapeError, match="at least one element"):
        g.add_max("m2", "a", [[0], []])
    with pytest.raises(ShapeError, match="parent's units"):
        g.add_max("m3", "a", [[0, 6]])
