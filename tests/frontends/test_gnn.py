"""The GNN frontend: the lowered IR computes exactly the torch GNN, for any N, per instance."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.frontends import gnn as gnn_frontend
from nn2mip.frontends.gnn import (
    binaries_table,
    format_binaries_table,
    instance_binaries,
    lower_for,
    lower_gnn,
)
from nn2mip.ir import ID, RELU, ZERO
from nn2mip.models.gnn import InteractionGNN

torch.set_num_threads(1)


class StandInGate(nn.Module):
    """A third-party per-unit activation: fixed kinds, exposing ``nn2mip_unit_kinds``."""

    def __init__(self, kinds):
        super().__init__()
        self.register_buffer("kinds", torch.as_tensor(kinds, dtype=torch.long))

    def nn2mip_unit_kinds(self):
        return self.kinds.numpy()

    def forward(self, x):
        k = self.kinds
        return torch.where(k == RELU, torch.relu(x), torch.where(k == ID, x, torch.zeros_like(x)))


def small_gnn(seed=0, history=1, feature_dim=0, absolute=False, gated=False):
    torch.manual_seed(seed)
    m = InteractionGNN(history=history, feature_dim=feature_dim, edge_hidden=[12, 10], pusher_hidden=[9],
                       node_hidden=[11, 8], effect_dim=6, absolute=absolute, gated=gated).double().eval()
    # non-trivial normalisation, so folding it into the IR is exercised
    m.set_normalization([0.3, -0.2], [1.7, 0.6], [0.05, -0.1], [0.4, 1.3])
    return m


def torch_out(m, x, feats=None):
    with torch.no_grad():
        return m(torch.as_tensor(x), None if feats is None else torch.as_tensor(feats)).numpy()


def rand_inputs(m, n, batch=16, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, size=(batch, m.input_dim(n, m.history)))


@pytest.mark.parametrize("n", [2, 3, 5, 8])
@pytest.mark.parametrize("history,feature_dim,absolute", [(1, 0, False), (2, 3, True)])
def test_lowered_ir_equals_torch(n, history, feature_dim, absolute):
    m = small_gnn(history=history, feature_dim=feature_dim, absolute=absolute)
    feats = np.random.default_rng(n).normal(size=(n, feature_dim))
    x = rand_inputs(m, n)
    g = lower_gnn(m, n_objects=n, features=feats)
    g.lint()
    assert g.input_size == history * (2 * n + 4) and g.output_size == 2 * n
    np.testing.assert_allclose(g.evaluate(x), torch_out(m, x, feats), rtol=1e-9, atol=1e-9)
    # after the default passes (bounds, stable units, folding), still the same function
    lo, hi = x.min(0) - 0.1, x.max(0) + 0.1
    g2 = nn2mip.lower(m, (lo, hi), n_objects=n, features=feats)
    g2.lint(require_bounds=True)
    np.testing.assert_allclose(g2.evaluate(x), torch_out(m, x, feats), rtol=1e-9, atol=1e-9)


def test_one_object_has_no_edges():
    m = small_gnn()
    x = rand_inputs(m, 1)
    g = lower_gnn(m, n_objects=1)
    assert not any(n.startswith("edge") or n.startswith("agg") for n in g.nx)
    np.testing.assert_allclose(g.evaluate(x), torch_out(m, x), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n", [3, 5])
def test_permuting_objects_permutes_outputs(n):
    m = small_gnn(history=2, feature_dim=2)
    rng = np.random.default_rng(7)
    feats = rng.normal(size=(n, 2))
    x = rand_inputs(m, n, batch=8)
    perm = rng.permutation(n)
    assert not np.array_equal(perm, np.arange(n))
    # permute the objects inside every history step; the pushes stay
    h = m.history
    pos = x[:, :h * 2 * n].reshape(-1, h, n, 2)[:, :, perm].reshape(-1, h * 2 * n)
    xp = np.concatenate([pos, x[:, h * 2 * n:]], axis=1)
    want = x_perm_out = torch_out(m, x, feats).reshape(-1, n, 2)[:, perm].reshape(-1, 2 * n)
    np.testing.assert_allclose(torch_out(m, xp, feats[perm]), want, rtol=1e-9, atol=1e-9)
    g, gp = lower_gnn(m, n_objects=n, features=feats), lower_gnn(m, n_objects=n, features=feats[perm])
    np.testing.assert_allclose(gp.evaluate(xp), x_perm_out, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(g.evaluate(x).reshape(-1, n, 2)[:, perm].reshape(-1, 2 * n), x_perm_out,
                               rtol=1e-9, atol=1e-9)


def test_gated_units_with_mixed_kinds_lower_exactly():
    m = small_gnn(gated=True)
    rng = np.random.default_rng(3)
    for gate in m.gates():
        kinds = rng.integers(0, 3, size=gate.num_units)
        for k in (RELU, ID, ZERO):
            gate.fix(np.flatnonzero(kinds == k), k)
    assert len(m.gates()) == 5
    counts = m.relu_counts()
    assert 0 < m.relu_count() < 12 + 10 + 9 + 11 + 8
    for n in (2, 4):
        x = rand_inputs(m, n)
        g = lower_gnn(m, n_objects=n)
        s = g.summary()
        assert s.relu == n * (n - 1) * counts["edge"] + n * (counts["pusher"] + counts["node"])
        assert s.id > 0 and s.zero > 0
        np.testing.assert_allclose(g.evaluate(x), torch_out(m, x), rtol=1e-9, atol=1e-9)
        g2 = nn2mip.lower(m, (x.min(0), x.max(0)), n_objects=n)
        np.testing.assert_allclose(g2.evaluate(x), torch_out(m, x), rtol=1e-9, atol=1e-9)
        assert g2.summary().binaries <= s.relu


def test_third_party_gate_module_lowers():
    m = small_gnn()
    rng = np.random.default_rng(5)
    for mlp in m.mlps().values():
        for i, mod in enumerate(list(mlp)):
            if isinstance(mod, nn.ReLU):
                mlp[i] = StandInGate(rng.integers(0, 3, size=mlp[i - 1].out_features))
    x = rand_inputs(m, 3)
    g = lower_gnn(m, n_objects=3)
    np.testing.assert_allclose(g.evaluate(x), torch_out(m, x), rtol=1e-9, atol=1e-9)
    assert g.summary().relu == m.binaries_upper_bound(3)


def test_bounds_are_sound_per_instance():
    m = small_gnn(history=2)
    n = 4
    g = lower_for(m, n, pos_bounds=([-1.0, -0.5], [1.0, 0.5]))
    g.lint(require_bounds=True)
    rng = np.random.default_rng(11)
    D = m.input_dim(n, 2)
    x = rng.uniform(np.tile([-1.0, -0.5], D // 2), np.tile([1.0, 0.5], D // 2), size=(500, D))
    vals = g.evaluate_all(x)
    for name, v in vals.items():
        d = g.node(name)
        assert np.all(v >= d["lb"] - 1e-9) and np.all(v <= d["ub"] + 1e-9), name


def test_binaries_without_bounds_follow_the_instance_count():
    m = small_gnn()
    rows = binaries_table(m, ns=range(1, 9))
    c = m.relu_counts()
    for r in rows:
        n = r["n_objects"]
        assert r["edges"] == n * (n - 1)
        assert r["binaries"] == n * (n - 1) * c["edge"] + n * (c["pusher"] + c["node"]) == r["upper_bound"]
    text = format_binaries_table(rows)
    assert len(text.splitlines()) == 1 + 8


def test_binaries_with_bounds_edges_scale_with_pairs():
    """Identical bounds for every object make every edge instance alike: the edge binaries
    are exactly (binaries of one edge) x N (N - 1); pusher binaries are (one) x N."""
    m = small_gnn(seed=4)
    per_edge = per_push = None
    for n in range(2, 9):
        g = lower_for(m, n, pos_bounds=(-1.0, 1.0))
        ib = instance_binaries(g)
        assert sum(ib.values()) == g.summary().binaries
        assert ib["other"] == 0
        if per_edge is None:
            per_edge, per_push = ib["edge"] // 2, ib["pusher"] // 2
            assert 0 < per_edge <= m.relu_counts()["edge"]
        assert ib["edge"] == per_edge * n * (n - 1)
        assert ib["pusher"] == per_push * n
        assert ib["node"] <= n * m.relu_counts()["node"]


def test_far_apart_objects_make_edge_units_stable():
    """Bounds are per instance: a ReLU that only fires when two objects are close has no
    binary on an edge between objects whose bounds keep them apart."""
    torch.manual_seed(0)
    m = InteractionGNN(edge_hidden=[2], pusher_hidden=[2], node_hidden=[2], effect_dim=1).double().eval()
    with torch.no_grad():
        first = m.edge_mlp[0]
        first.weight.zero_()
        first.weight[0, 0] = 1.0   # unit 0: relu(dx - 1) fires when the sender is > 1 to the right
        first.bias[0] = -1.0
        first.weight[1, 0] = -1.0  # unit 1: relu(-dx - 1)
        first.bias[1] = -1.0
    n = 3
    # object 0 in [0, 0.5]^2, object 1 in [0, 3] x [0, 0.5], object 2 in [5, 6] x [0, 0.5]
    lo = np.array([0, 0, 0, 0, 5, 0, 0, 0, 0, 0], float)
    hi = np.array([0.5, 0.5, 3, 0.5, 6, 0.5, 6, 6, 6, 6], float)
    g = nn2mip.lower(m, (lo, hi), n_objects=n)
    unstable = {}
    for a in g.nx:
        if a.startswith("edge") and g.op(a) == "act":
            unstable[a.split("/")[0]] = instance_binaries_of(g, a)
    # 0 and 1 may touch: one unit each way can go either way; every pair with 2 is apart
    assert unstable.get("edge1>0", 0) == 1 and unstable.get("edge0>1", 0) == 1
    assert all(unstable.get(e, 0) == 0 for e in ("edge2>0", "edge0>2", "edge2>1", "edge1>2"))
    assert instance_binaries(g)["edge"] == 2
    x = np.random.default_rng(0).uniform(lo, hi, size=(50, 10))
    np.testing.assert_allclose(g.evaluate(x), torch_out(m, x), rtol=1e-9, atol=1e-9)


def instance_binaries_of(g, act):
    (p,) = g.parents(act)
    lb, ub = g.node(p)["lb"], g.node(p)["ub"]
    return int(((g.node(act)["kinds"] == RELU) & (lb < 0) & (ub > 0)).sum())


def test_frontend_is_picked_and_options_are_checked():
    m = small_gnn()
    assert nn2mip.lowering.find_frontend(m) is gnn_frontend
    g = nn2mip.lower(m, n_objects=2, frontend="gnn")
    assert g.output_size == 4
    # n_objects inferred from the compiler's state_dim
    assert lower_gnn(m, state_dim=6).output_size == 6
    with pytest.raises(ShapeError, match="n_objects"):
        lower_gnn(m)
    with pytest.raises(ShapeError, match="disagrees"):
        lower_gnn(m, n_objects=3, state_dim=4)
    with pytest.raises(ShapeError, match="action_dim"):
        lower_gnn(m, n_objects=2, action_dim=2)
    with pytest.raises(ShapeError, match="history"):
        lower_gnn(m, n_objects=2, history=3)
    with pytest.raises(UnsupportedModelError, match="InteractionGNN"):
        lower_gnn(nn.Sequential(nn.Linear(2, 2)), n_objects=2)
    with pytest.raises(ShapeError, match="features"):
        lower_gnn(small_gnn(feature_dim=2), n_objects=2)


def test_summary_reports_binaries():
    m = small_gnn()
    g = lower_for(m, 3, pos_bounds=(-1, 1))
    text = str(g.summary())
    assert "binaries" in text and str(g.summary().binaries) in text


# ---------------------------------------------------------------------------- through the MIP
def solve_fixed(m, x, n, width=0.5):
    prog = nn2mip.compile(m, input_bounds=(x - width, x + width), n_objects=n)
    prog.fix_inputs(x)
    sol = prog.solve(solver="cbc", time_limit=60)
    assert sol.status == "optimal", sol.status
    return np.asarray(sol.outputs, dtype=float), prog


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_mip_with_fixed_inputs_equals_torch(n):
    m = small_gnn()
    x = np.random.default_rng(n).uniform(-1, 1, size=m.input_dim(n, 1))
    y, prog = solve_fixed(m, x, n)
    assert prog.stats["binaries"] > 0
    np.testing.assert_allclose(y, torch_out(m, x[None])[0], rtol=1e-6, atol=1e-6)


def test_mip_outputs_permute_with_the_objects():
    m = small_gnn(seed=2)
    n = 3
    x = np.random.default_rng(0).uniform(-1, 1, size=m.input_dim(n, 1))
    perm = np.array([2, 0, 1])
    xp = np.concatenate([x[:2 * n].reshape(n, 2)[perm].ravel(), x[2 * n:]])
    y, _ = solve_fixed(m, x, n)
    yp, _ = solve_fixed(m, xp, n)
    np.testing.assert_allclose(yp, y.reshape(n, 2)[perm].ravel(), rtol=1e-6, atol=1e-6)


def test_compiled_horizon_reproduces_the_torch_rollout():
    m = small_gnn(seed=3)
    n, H = 3, 2
    rng = np.random.default_rng(1)
    y0, acts = rng.uniform(-1, 1, size=2 * n), rng.uniform(-1, 1, size=(H, 4))
    prog = nn2mip.compile(m, horizon=H, state_dim=2 * n, action_dim=4, n_objects=n,
                          state_bounds=(-5, 5), action_bounds=(-1, 1), initial=y0)
    for k in range(H):
        for v, val in zip(prog.actions[k], acts[k]):
            v.lb, v.ub = float(val), float(val)
    prog.minimize_distance(np.zeros(2 * n), norm="l1")
    sol = prog.solve(solver="cbc", time_limit=60)
    assert sol.status == "optimal"
    with torch.no_grad():
        ref = m.rollout(torch.tensor(y0)[None, None], None, torch.tensor(acts)[None]).numpy()[0]
    np.testing.assert_allclose(sol.states[1:], ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(prog.rollout(acts)[1:], ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("passes", ["default", "interval"])
def test_binaries_table_equals_the_binaries_of_the_emitted_mip(passes):
    """What summary() prints for N objects is what the MIP holds: the binary variables of the
    compiled network, for N = 2, 3; also with interval bounds only (no stable-ReLU pass), where
    provably stable units keep the ReLU kind and get no binary."""
    from nn2mip.frontends.gnn import _xy_bounds
    from nn2mip.passes import IntervalBounds

    m = small_gnn(seed=5, gated=True)
    rng = np.random.default_rng(0)
    for gate in m.gates():
        kinds = rng.integers(0, 3, size=gate.num_units)
        for k in (RELU, ID, ZERO):
            gate.fix(np.flatnonzero(kinds == k), k)
    pos = ([-0.3, -0.15], [0.3, 0.15])  # narrow enough that interval bounds prove some units stable
    pl = "default" if passes == "default" else [IntervalBounds(reset=True)]
    rows = binaries_table(m, ns=(2, 3), pos_bounds=pos, passes=pl)
    stable_relus = 0
    for r in rows:
        n = r["n_objects"]
        prog = nn2mip.compile(m, input_bounds=_xy_bounds(pos, m.input_dim(n, 1)), n_objects=n, passes=pl)
        n_binary = sum(v.var_type == mip.BINARY for v in prog.model.vars)
        assert 0 < r["binaries"] == n_binary == prog.record.n_binaries <= r["relu_units"]
        g = lower_for(m, n, pos, passes=pl)
        stable_relus += sum(int(((g.node(a)["kinds"] == RELU) & ~g.binary_relus(a)[0]).sum())
                            for a in g.nx if g.op(a) == "act")
    # the interval-only lowering keeps stable ReLUs as ReLUs (the case the counts must skip)
    assert (stable_relus > 0) == (passes == "interval")
