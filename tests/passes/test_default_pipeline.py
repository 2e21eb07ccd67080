"""The default pipeline: function preserved, binaries never up, no ID/ZERO units left."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.ir import RELU
from nn2mip.lowering import run_passes
from nn2mip.passes import default_passes
from nn2mip.pipeline import PassManager

SETTINGS = settings(max_examples=40, deadline=None)


def _check_pipeline(gen, g, expect_clean):
    naive = run_passes(g.copy(), passes=None)  # interval bounds only: the naive build
    pm = PassManager(default_passes(), debug=True)  # debug: lint + function check after every pass
    opt, _ = pm.run(g.copy())
    gen.same(g, opt, gen.points(g, n=256, seed=7))
    s, s0 = opt.summary(), naive.summary()
    assert s.binaries <= s0.binaries
    assert s.relu == s.binaries  # every remaining ReLU is unstable: stable units got no binary
    for n in opt.nx.nodes:
        if opt.op(n) == "act":
            (p,) = opt.parents(n)
            relu = opt.node(n)["kinds"] == RELU
            lb, ub = opt.node(p)["lb"][relu], opt.node(p)["ub"][relu]
            assert not np.any(lb >= 0) and not np.any(ub <= 0)
    if expect_clean:
        assert s.id == 0 and s.zero == 0
    else:  # ID/ZERO units may stay only where an output or an aligned parent row needs them
        for n in opt.nx.nodes:
            if opt.op(n) != "act" or n in opt.outputs:
                continue
            dead = opt.node(n)["kinds"] != RELU
            for c in opt.children(n):
                if opt.op(c) == "affine":
                    assert not np.any(opt.weight(n, c)[:, dead])
    again, changed = PassManager(default_passes()).run(opt.copy())
    assert not changed  # a fixpoint
    return opt


@SETTINGS
@given(data=st.data())
def test_default_pipeline_on_torch(gen, data):
    net, g = data.draw(gen.torch_graphs())
    _check_pipeline(gen, g, expect_clean=True)


@SETTINGS
@given(data=st.data())
def test_default_pipeline_on_ir_without_affine_skips(gen, data):
    g = data.draw(gen.ir_graphs(affine_skips=False))
    _check_pipeline(gen, g, expect_clean=len(g.outputs) == 1)


@SETTINGS
@given(data=st.data())
def test_default_pipeline_on_ir_with_skips(gen, data):
    g = data.draw(gen.ir_graphs())
    _check_pipeline(gen, g, expect_clean=False)


def test_relu_network_with_only_relus_between_affines_has_fewer_nodes(gen):
    import torch
    torch.manual_seed(1)
    # wide first layer on a small box: many units become stable, then fold away
    net = torch.nn.Sequential(torch.nn.Linear(2, 32), torch.nn.ReLU(), torch.nn.Linear(32, 32),
                              torch.nn.ReLU(), torch.nn.Linear(32, 3)).double()
    from nn2mip.frontends.torch_sequential import lower
    g = lower(net)
    g.set_input_bounds(-0.1, 0.1)
    opt = _check_pipeline(gen, g, expect_clean=True)
    assert opt.summary().binaries < run_passes(g.copy(), passes=None).summary().binaries
    x = np.random.default_rng(0).uniform(-0.1, 0.1, (64, 2))
    np.testing.assert_allclose(opt.evaluate(x), net(torch.tensor(x)).detach().numpy(), rtol=1e-9, atol=1e-9)




def test_every_pass_is_registered_by_name():
    from nn2mip.passes import (
        DataBounds,
        DominatedMax,
        DropZero,
        FoldIdentity,
        IntervalBounds,
        LpBounds,
        StableRelu,
        SymbolicBounds,
        registry,
    )

    for cls in (DropZero, FoldIdentity, IntervalBounds, StableRelu, SymbolicBounds, LpBounds, DataBounds,
                DominatedMax):
        assert registry.get(cls.name) is cls
    assert [p.name for p in default_passes()] == ["drop_zero", "fold_identity", "interval_bounds", "stable_relu",
                                                  "symbolic_bounds", "dominated_max"]


@pytest.mark.parametrize("seed, pool", [(0, True), (1, True), (0, False), (1, False)])
def test_default_pipeline_on_conv_nets_keeps_the_function(seed, pool, monkeypatch):
    """Sparse convolution edges and max nodes through drop_zero, fold_identity (stable ReLUs
    become ID units folded into sparse skips), the bounds and dominated_max: same function,
    no more binaries."""
    import torch
    from torch import nn

    from nn2mip.frontends import affine, torch_export
    from nn2mip.pipeline import random_points

    monkeypatch.setattr(affine, "SPARSE_EDGE_MIN", 0)
    torch.manual_seed(seed)
    # with pool=False the ID units are read by a convolution: fold_identity moves them into sparse skips
    m = nn.Sequential(nn.Conv2d(1, 3, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2) if pool else nn.AvgPool2d(2),
                      nn.Conv2d(3, 3, 2), nn.ReLU(), nn.AvgPool2d(2), nn.Flatten(), nn.Linear(3, 2)).double().eval()
    with torch.no_grad():
        m[0].bias[:2] += 1.5  # channels that are mostly active: stable ReLUs, ID units to fold
        m[3].bias[0] -= 3.0  # a dead channel: ZERO units to drop
    ep = torch.export.export(m, (torch.zeros(1, 1, 6, 6, dtype=torch.float64),))
    naive = torch_export.lower(ep)
    naive.set_input_bounds(0.0, 1.0)
    g, _ = PassManager(default_passes()).run(naive.copy())
    g.lint(require_bounds=True)
    X = random_points(g, n=300, seed=seed)
    np.testing.assert_allclose(g.evaluate(X), naive.evaluate(X), rtol=1e-9, atol=1e-9)
    with torch.no_grad():
        want = m(torch.tensor(X.reshape(-1, 1, 6, 6))).numpy()
    np.testing.assert_allclose(g.evaluate(X), want, rtol=1e-9, atol=1e-9)
    assert g.summary().binaries <= naive.summary().binaries
