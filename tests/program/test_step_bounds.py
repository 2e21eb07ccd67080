"""Bounds per step (``compile(..., bound_budget=)``): the LP-tightened bounds are sound (rollouts
of random plans stay inside every step's bounds), the optimum does not change, the report says
what the LPs did, a budget of 0 does nothing and a tiny one stops."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import Nn2mipError
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.program.step_bounds import bigm_spread, check_budget

N, M, H = 3, 2, 4
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


@pytest.fixture(scope="module")
def dynamics():
    torch.manual_seed(1)
    return DynamicsMLP(obs_dim=N, action_dim=M, hidden=(12, 12), history=1, residual=True).double()


def plan(dyn, y0, budget, horizon=H):
    prog = nn2mip.compile(dyn, horizon=horizon, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=y0, bound_budget=budget)
    return prog


def test_budget_zero_does_nothing_and_none_reports_nothing(dynamics):
    y0 = np.array([0.3, -0.2, 0.1])
    off, zero = plan(dynamics, y0, None), plan(dynamics, y0, 0)
    assert off.bound_report is None
    rep = zero.bound_report
    assert rep.lps == 0 and rep.tightened == 0 and rep.seconds == 0 and len(rep.steps) == H
    assert rep.binaries_after == rep.binaries_before
    assert zero.binaries_per_step == off.binaries_per_step
    for a, b in zip(off.graphs, zero.graphs):
        for n in a.topo():
            np.testing.assert_array_equal(a.node(n)["lb"], b.node(n)["lb"])
            np.testing.assert_array_equal(a.node(n)["ub"], b.node(n)["ub"])


def test_lp_bounds_tighten_soundly_and_keep_the_optimum(dynamics):
    rng = np.random.default_rng(0)
    y0, goal = rng.uniform(-0.5, 0.5, N), rng.uniform(-1, 1, N)
    off, on = plan(dynamics, y0, None), plan(dynamics, y0, 30.0)
    rep = on.bound_report
    assert rep.lps > 0 and rep.tightened > 0 and rep.stopped == 0
    assert rep.binaries_after <= rep.binaries_before and rep.bigm_range_after < rep.bigm_range_before
    assert sum(on.binaries_per_step) <= sum(off.binaries_per_step)
    assert rep.binaries_after == sum(on.binaries_per_step)
    for a, b in zip(off.graphs, on.graphs):  # only ever tighter
        for n in a.topo():
            assert np.all(b.node(n)["lb"] >= a.node(n)["lb"] - 1e-9) and np.all(b.node(n)["ub"] <= a.node(n)["ub"] + 1e-9)
    # soundness: rollouts of random action sequences stay inside every node's bounds at every step
    for _ in range(200):
        y = y0.copy()
        for t, g in enumerate(on.graphs):
            u = rng.uniform(-1, 1, M) if rng.random() < 0.8 else rng.choice([-1.0, 1.0], M)
            x = np.concatenate([y, u])
            vals = g.evaluate_all(x)
            for n, v in vals.items():
                d = g.node(n)
                assert np.all(v[0] >= d["lb"] - 1e-7) and np.all(v[0] <= d["ub"] + 1e-7), (t, n)
            with torch.no_grad():
                y = dynamics(torch.tensor(x)).numpy()
    objs = []
    for prog in (off, on):
        prog.minimize_distance(goal, norm="l1")
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        objs.append(sol.objective)
    assert objs[1] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)


def test_a_tiny_budget_stops_and_says_so(dynamics):
    prog = plan(dynamics, np.zeros(N), 1e-9)
    rep = prog.bound_report
    assert rep.stopped >= 1 and len(rep.steps) == H
    assert rep.tightened <= rep.lps
    assert {s["stopped"] for s in rep.steps} <= {"time_limit", "budget", None}


def test_set_initial_re_tightens_with_the_budget(dynamics):
    prog = plan(dynamics, np.zeros(N), 5.0, horizon=2)
    first = prog.bound_report
    prog.set_initial(np.array([0.4, 0.4, -0.4]))
    assert prog.bound_report is not first and len(prog.bound_report.steps) == 2
    assert prog.bound_report.lps > 0


@pytest.mark.parametrize("lp_solver", ["highspy", "cbc"])
def test_network_compile_with_a_budget(lp_solver):
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Linear(16, 1)).double()
    objs = []
    for budget in (None, 10.0):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), bound_budget=budget, bound_solver=lp_solver)
        prog.model.objective = mip.maximize(prog.outputs[0] + 0)
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal"
        objs.append(sol.objective)
        if budget:
            rep = prog.bound_report
            assert rep.lps > 0 and rep.tightened > 0
            assert rep.binaries_after == bigm_spread(prog.graph)[0] == prog.stats["binaries"]
    assert objs[1] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("bad", [-1, float("nan"), float("inf"), "soon"])
def test_bad_budget_is_a_clear_error(bad):
    with pytest.raises(Nn2mipError, match="bound_budget"):
        check_budget(bad)
    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 1))
    with pytest.raises(Nn2mipError, match="bound_budget"):
        nn2mip.compile(net, input_bounds=(-1, 1), bound_budget=bad)
