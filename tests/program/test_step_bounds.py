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


def plan(dyn, y0, budget, horizon=H, scope="horizon"):
    prog = nn2mip.compile(dyn, horizon=horizon, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=y0, bound_budget=budget, bound_scope=scope)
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


@pytest.mark.parametrize("scope", ["step", "horizon"])
def test_lp_bounds_tighten_soundly_and_keep_the_optimum(dynamics, scope):
    rng = np.random.default_rng(0)
    y0, goal = rng.uniform(-0.5, 0.5, N), rng.uniform(-1, 1, N)
    off, on = plan(dynamics, y0, None), plan(dynamics, y0, 30.0, scope=scope)
    rep = on.bound_report
    assert rep.lps > 0 and rep.tightened > 0 and rep.stopped == 0
    assert rep.binaries_after <= rep.binaries_before and rep.bigm_range_after < rep.bigm_range_before
    assert sum(on.binaries_per_step) <= sum(off.binaries_per_step)
    assert rep.binaries_after == sum(on.binaries_per_step)
    # per step the LPs only ever tighten; over the horizon a later step's symbolic bounds start
    # from forms built over other (tighter) bounds, and CROWN's relaxation choices are not
    # monotone in them: a few units come out slightly looser there while more turn stable
    for a, b in zip(off.graphs, on.graphs) if scope == "step" else ():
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
    on = plan(dynamics, y0, 30.0, horizon=3, scope=scope)  # the optimum at H=3: a quicker proof
    on.minimize_distance(goal, norm="l1")
    sol = on.solve(gap=0, tolerances=TOL)
    assert sol.status == "optimal", sol.message
    assert sol.objective == pytest.approx(off_optimum(dynamics, y0, goal), rel=1e-6, abs=1e-6)


_OPTIMA: dict = {}


def off_optimum(dyn, y0, goal):
    """The optimum without LP bounds (solved once for both scopes)."""
    key = (id(dyn), y0.tobytes(), goal.tobytes())
    if key not in _OPTIMA:
        prog = plan(dyn, y0, None, horizon=3)
        prog.minimize_distance(goal, norm="l1")
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        _OPTIMA[key] = sol.objective
    return _OPTIMA[key]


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


def test_horizon_scope_beats_the_step_boxes(dynamics):
    """One LP over the unroll knows the states are functions of the same actions: more ReLUs turn
    stable than with each step's window as a box, and the big-M spread is smaller."""
    y0 = np.array([0.3, -0.2, 0.1])
    step, horizon = plan(dynamics, y0, 30.0, scope="step"), plan(dynamics, y0, 30.0, scope="horizon")
    assert sum(horizon.binaries_per_step) < sum(step.binaries_per_step)
    assert horizon.bound_report.bigm_range_after < step.bound_report.bigm_range_after
    assert horizon.bound_report.stopped == 0


def test_horizon_scope_keeps_fixed_plans_exact_with_history():
    """history=2 (the past action is a fixed column of the LP): with a fixed plan the MIP's states
    equal the torch rollout, and the optimum equals the program's without LP bounds."""
    torch.manual_seed(4)
    dyn = DynamicsMLP(obs_dim=2, action_dim=1, hidden=(10, 10), history=2, residual=True).double()
    hist = (np.array([[0.1, -0.1], [0.2, 0.0]]), np.array([[0.3]]))
    kw = dict(horizon=3, state_dim=2, action_dim=1, history=2, state_bounds=(-4, 4), action_bounds=(-1, 1),
              initial=hist)
    off, on = nn2mip.compile(dyn, **kw), nn2mip.compile(dyn, bound_budget=30.0, **kw)
    assert on.bound_report.lps > 0 and sum(on.binaries_per_step) <= sum(off.binaries_per_step)
    goal = np.array([0.5, -0.5])
    objs = []
    for prog in (off, on):
        prog.minimize_distance(goal, norm="l1")
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        objs.append(sol.objective)
    assert objs[1] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)
    rng = np.random.default_rng(2)
    for _ in range(3):
        acts = rng.uniform(-1, 1, (3, 1))
        fixed = nn2mip.compile(dyn, bound_budget=30.0, **kw)
        fixed.fix_actions(acts)
        fixed.minimize_distance(goal, norm="l1")
        sol = fixed.solve(tolerances=TOL)
        assert sol.status == "optimal", sol.message
        np.testing.assert_allclose(sol.states, fixed.rollout(acts), atol=1e-6)
        s, a = list(hist[0]), list(hist[1]) + list(acts)
        with torch.no_grad():
            for t in range(3):
                s.append(dyn(torch.tensor(np.concatenate(s[t:t + 2] + a[t:t + 2]))).numpy())
        np.testing.assert_allclose(sol.states, np.stack(s[1:]), atol=1e-6)


def test_bad_scope_is_a_clear_error(dynamics):
    with pytest.raises(Nn2mipError, match="bound_scope"):
        plan(dynamics, np.zeros(N), 1.0, scope="everywhere")
