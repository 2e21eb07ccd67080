import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.errors import SolverError
from nn2mip.passes import IntervalBounds, LpBounds, StableRelu, default_passes
from nn2mip.pipeline import PassManager

SETTINGS = settings(max_examples=30, deadline=None)


def _sound(graph, pts, tol=1e-6):
    vals = graph.evaluate_all(pts)
    for n, v in vals.items():
        d = graph.node(n)
        assert np.all(v >= d["lb"] - tol * (1 + np.abs(d["lb"]))), n
        assert np.all(v <= d["ub"] + tol * (1 + np.abs(d["ub"]))), n


@SETTINGS
@given(data=st.data())
def test_lp_bounds_sound_and_at_least_as_tight_as_interval(gen, data):
    g = data.draw(gen.ir_graphs(max_width=16, max_depth=3))
    g, _ = IntervalBounds().run(g)
    interval = g.copy()
    g, _ = LpBounds().run(g)
    g.lint(require_bounds=True)
    _sound(g, gen.points(g, n=512))
    for n in g.nx.nodes:
        assert np.all(g.node(n)["lb"] >= interval.node(n)["lb"])
        assert np.all(g.node(n)["ub"] <= interval.node(n)["ub"])
    before = g.copy()
    g, _ = StableRelu().run(g)  # relabelling by the LP bounds keeps the function
    gen.same(before, g, gen.points(g, n=256, seed=4))
    assert g.summary().binaries <= interval.summary().binaries


@settings(max_examples=10, deadline=None)
@given(data=st.data(), solver=st.sampled_from(["cbc", "highs"]))
def test_python_mip_backends_agree_with_highspy(gen, data, solver):
    net, g = data.draw(gen.torch_graphs(modes=("relu",), max_width=8, max_depth=3))
    IntervalBounds().run(g)
    a, _ = LpBounds().run(g.copy())
    b, _ = LpBounds(solver=solver).run(g.copy())
    for n in g.nx.nodes:
        np.testing.assert_allclose(a.node(n)["lb"], b.node(n)["lb"], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(a.node(n)["ub"], b.node(n)["ub"], rtol=1e-5, atol=1e-5)


def _deep_net(seed=0):
    import torch

    from nn2mip.frontends.torch_sequential import lower
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(4, 24), torch.nn.ReLU(), torch.nn.Linear(24, 24), torch.nn.ReLU(),
                              torch.nn.Linear(24, 24), torch.nn.ReLU(), torch.nn.Linear(24, 2)).double()
    g = lower(net)
    g.set_input_bounds(-1, 1)
    return net, g


def test_lp_bounds_strictly_tighter_on_a_deep_net_and_removes_binaries(gen):
    net, g = _deep_net()
    g, _ = PassManager(default_passes()).run(g)
    b0 = g.summary().binaries
    lp = LpBounds()
    tight, changed = lp.run(g.copy())
    assert changed and lp.stats["tightened"] > 0 and lp.stats["lps"] >= lp.stats["units"]
    _sound(tight, gen.points(tight, n=2000))
    widths = [(g.node(n)["ub"] - g.node(n)["lb"]).sum() for n in g.topo()]
    widths_lp = [(tight.node(n)["ub"] - tight.node(n)["lb"]).sum() for n in tight.topo()]
    assert sum(widths_lp) < sum(widths)
    pm = PassManager(default_passes() + [LpBounds()], debug=True)
    after, _ = pm.run(tight)
    assert after.summary().binaries <= b0
    assert pm.log[-1].iteration < 4 and not any(r.changed for r in pm.log if r.iteration == pm.log[-1].iteration)


def test_max_units_and_time_limit_stop_early():
    net, g = _deep_net()
    IntervalBounds().run(g)
    lp = LpBounds(max_units=5)
    lp.run(g.copy())
    assert lp.stats["units"] == 5 and lp.stats["stopped"] == "max_units"
    lp = LpBounds(time_limit=0.0)
    lp.run(g.copy())
    assert lp.stats["units"] == 0 and lp.stats["stopped"] == "time_limit"


def test_skip_proven_unstable_does_fewer_lps_and_is_sound(gen):
    net, g = _deep_net(1)
    IntervalBounds().run(g)
    full, fast = LpBounds(), LpBounds(skip_proven_unstable=True)
    a, _ = full.run(g.copy())
    b, _ = fast.run(g.copy())
    assert fast.stats["lps"] < full.stats["lps"]
    _sound(b, gen.points(b, n=1000))
    assert a.summary().binaries <= b.summary().binaries


def test_unknown_solver_is_a_clear_error():
    with pytest.raises(SolverError, match="unknown"):
        LpBounds(solver="gurobi-lp")


def test_lp_bounds_still_tighten_after_another_highspy_solve_in_the_process():
    """HiGHS starts one scheduler per process; a solve with the default thread count before
    LpBounds (which asks for one thread) used to make every LP fail, so nothing tightened."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 2)
    h.addCols(1, np.array([1.0]), np.array([0.0]), np.array([1.0]), 0, np.zeros(1, np.int32),
              np.zeros(0, np.int32), np.zeros(0))
    h.run()
    net, g = _deep_net()
    g, _ = PassManager(default_passes()).run(g)
    lp = LpBounds()
    _, changed = lp.run(g.copy())
    assert changed and lp.stats["tightened"] > 0


def test_lp_bounds_on_a_conv_net_with_max_pooling_are_sound(monkeypatch):
    """Sparse convolution edges and max nodes in the LP: sound, never looser than intervals."""
    import torch
    from torch import nn

    from nn2mip.frontends import affine, torch_export
    from nn2mip.passes.interval_bounds import propagate
    from nn2mip.pipeline import random_points

    monkeypatch.setattr(affine, "SPARSE_EDGE_MIN", 0)
    torch.manual_seed(5)
    m = nn.Sequential(nn.Conv2d(1, 2, 3), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(2, 2, 2), nn.ReLU(),
                      nn.Flatten(), nn.Linear(4, 1)).double().eval()
    g = torch_export.lower(torch.export.export(m, (torch.zeros(1, 1, 7, 8, dtype=torch.float64),)))
    g.set_input_bounds(-1.0, 1.0)
    propagate(g, reset=True)
    loose = g.copy()
    lp = LpBounds()
    g, _ = lp.run(g)
    assert lp.stats["lps"] > 0
    vals = g.evaluate_all(random_points(g, n=2000, seed=0))
    for n in g.topo():
        d = g.node(n)
        assert np.all(vals[n] >= d["lb"] - 1e-6) and np.all(vals[n] <= d["ub"] + 1e-6), n
        assert np.all(d["lb"] >= loose.node(n)["lb"] - 1e-9) and np.all(d["ub"] <= loose.node(n)["ub"] + 1e-9), n
