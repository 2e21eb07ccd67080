"""MILP-based bound tightening (``compile(..., bound_budget=s, bound_method="milp")``): the bounds
are sound (random rollouts stay inside every node's bounds at every step), at least as tight as
the LP stage's, the optimum does not change, no time left leaves the LP result, bad options fail
clearly."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import Nn2mipError
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.passes import LpBounds
from nn2mip.program.milp_bounds import HorizonMILP, MilpBounds, check_method, check_milp_time, milp_tighten
from nn2mip.program.step_bounds import bigm_spread

N, M, H = 3, 2, 3
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


@pytest.fixture(scope="module")
def dynamics():
    torch.manual_seed(1)
    return DynamicsMLP(obs_dim=N, action_dim=M, hidden=(12, 12), history=1, residual=True).double()


def plan(dyn, y0, budget, method="milp", scope="horizon", horizon=H, per_bound=0.2):
    return nn2mip.compile(dyn, horizon=horizon, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=y0, bound_budget=budget, bound_scope=scope,
                          bound_method=method, bound_milp_time=per_bound)


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    return rng.uniform(-0.5, 0.5, N), rng.uniform(-1, 1, N)


@pytest.fixture(scope="module")
def builds(dynamics, problem):
    y0, _ = problem
    return {m: plan(dynamics, y0, 60.0, method=m) for m in ("lp", "milp")}


def test_milp_stage_tightens_past_the_lp_stage(builds):
    lp, milp = builds["lp"].bound_report, builds["milp"].bound_report
    assert lp.method == "lp" and lp.mips == 0 and "mips" not in lp.as_dict()
    assert milp.method == "milp" and milp.mips > 0 and milp.milp_tightened > 0 and milp.stopped == 0
    # within the build, per step: the MIPs only tighten what the LPs left
    for step in milp.steps:
        assert step["bigm_range_after"] <= step["lp_bigm_range_after"] + 1e-9
        assert step["binaries_after"] <= step["lp_binaries_after"]
        assert step["mips"] + step["milp_skipped"] >= 0 and step["milp_seconds"] <= step["seconds"]
    assert milp.bigm_range_after < milp.lp_bigm_range_after
    assert milp.bigm_range_after < lp.bigm_range_after
    assert sum(builds["milp"].binaries_per_step) <= sum(builds["lp"].binaries_per_step)
    assert milp.binaries_after == sum(builds["milp"].binaries_per_step)
    # step 0 starts from the same window in both builds: every node's box is inside the LP one's
    a, b = builds["lp"].graphs[0], builds["milp"].graphs[0]
    for n in a.topo():
        assert np.all(b.node(n)["lb"] >= a.node(n)["lb"] - 1e-9) and np.all(b.node(n)["ub"] <= a.node(n)["ub"] + 1e-9)
    # step 0's first layer is an affine map of the action box: exact already, no MIP there
    assert milp.steps[0]["milp_skipped"] > 0


def test_milp_bounds_are_sound_on_random_rollouts(dynamics, problem, builds):
    y0, _ = problem
    rng = np.random.default_rng(3)
    prog = builds["milp"]
    for _ in range(200):
        y = y0.copy()
        for t, g in enumerate(prog.graphs):
            u = rng.uniform(-1, 1, M) if rng.random() < 0.8 else rng.choice([-1.0, 1.0], M)
            x = np.concatenate([y, u])
            for n, v in g.evaluate_all(x).items():
                d = g.node(n)
                assert np.all(v[0] >= d["lb"] - 1e-7) and np.all(v[0] <= d["ub"] + 1e-7), (t, n)
            with torch.no_grad():
                y = dynamics(torch.tensor(x)).numpy()


def _optimum(prog, goal):
    prog.minimize_distance(goal, norm="l1")
    sol = prog.solve(gap=0, tolerances=TOL)
    assert sol.status == "optimal", sol.message
    return sol.objective


@pytest.mark.parametrize("scope", ["horizon", pytest.param("step", marks=pytest.mark.slow)])
def test_milp_bounds_keep_the_optimum(dynamics, problem, builds, scope):
    y0, goal = problem
    off = _optimum(plan(dynamics, y0, None), goal)  # an independent solve: no bound tightening
    prog = builds["milp"] if scope == "horizon" else plan(dynamics, y0, 60.0, scope=scope)
    assert prog.bound_report.mips > 0
    assert _optimum(prog, goal) == pytest.approx(off, rel=1e-6, abs=1e-6)


def test_network_milp_bounds_nest_in_the_lp_ones_and_keep_the_optimum():
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Linear(16, 1)).double()
    progs, objs = {}, []
    for method in (None, "lp", "milp"):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), bound_budget=None if method is None else 30.0,
                              bound_method=method or "lp")
        prog.model.objective = mip.maximize(prog.outputs[0] + 0)
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal"
        objs.append(sol.objective)
        progs[method] = prog
    assert objs[1] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)
    assert objs[2] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)
    a, b = progs["lp"].graph, progs["milp"].graph  # the same LP stage, then the MIPs: nested boxes
    for n in a.topo():
        assert np.all(b.node(n)["lb"] >= a.node(n)["lb"] - 1e-9) and np.all(b.node(n)["ub"] <= a.node(n)["ub"] + 1e-9)
    rep = progs["milp"].bound_report
    assert rep.mips > 0 and rep.bigm_range_after < progs["lp"].bound_report.bigm_range_after
    assert rep.binaries_after == bigm_spread(b)[0] == progs["milp"].stats["binaries"]
    x = np.random.default_rng(5).uniform(-1, 1, (200, 3))
    for n, v in b.evaluate_all(x).items():
        assert np.all(v >= b.node(n)["lb"] - 1e-7) and np.all(v <= b.node(n)["ub"] + 1e-7), n


def _lp_graph():
    torch.manual_seed(4)
    net = nn.Sequential(nn.Linear(2, 10), nn.ReLU(), nn.Linear(10, 10), nn.ReLU(), nn.Linear(10, 1)).double()
    g = nn2mip.lower(net, input_bounds=(-1, 1))
    g, _ = LpBounds(progress=False).run(g)
    return g


def _boxes(g):
    return {n: (g.node(n)["lb"].copy(), g.node(n)["ub"].copy()) for n in g.topo()}


def test_no_time_left_leaves_the_lp_result():
    g = _lp_graph()
    before = _boxes(g)
    g, stats = milp_tighten(g, 0.0, 0.5)
    assert stats["stopped"] == "budget" and stats["mips"] == 0
    hm = HorizonMILP(0.5)
    window = hm.columns(g.node(g.inputs[0])["lb"], g.node(g.inputs[0])["ub"])
    g, stats, out = hm.tighten(g, window, 0.0)
    assert stats["mips"] == 0 and out.size == 1
    for n, (lo, hi) in _boxes(g).items():
        np.testing.assert_array_equal(lo, before[n][0])
        np.testing.assert_array_equal(hi, before[n][1])
    # with time, the same graph tightens
    g2, stats = milp_tighten(_lp_graph(), 30.0, 0.5)
    assert stats["mips"] > 0 and bigm_spread(g2)[1] <= bigm_spread(g)[1]


def test_tiny_budget_compiles_and_reports_the_stop(dynamics):
    prog = plan(dynamics, np.zeros(N), 1e-9)
    rep = prog.bound_report
    assert rep.method == "milp" and rep.stopped >= 1 and rep.mips == 0 and len(rep.steps) == H


@pytest.mark.parametrize("bad", ["mip", "MILP", None, 3])
def test_bad_method_is_a_clear_error(bad):
    with pytest.raises(Nn2mipError, match="bound_method"):
        check_method(bad)
    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 1))
    with pytest.raises(Nn2mipError, match="bound_method"):
        nn2mip.compile(net, input_bounds=(-1, 1), bound_budget=1.0, bound_method=bad)


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf"), "soon"])
def test_bad_milp_time_is_a_clear_error(bad, dynamics):
    with pytest.raises(Nn2mipError, match="bound_milp_time"):
        check_milp_time(bad)
    with pytest.raises(Nn2mipError, match="bound_milp_time"):
        plan(dynamics, np.zeros(N), 1.0, per_bound=bad)


def test_milp_bounds_refuse_cbc():
    with pytest.raises(Nn2mipError, match="highspy"):
        MilpBounds(solver="cbc")
