"""Costs: L1 / L-infinity exact; squared L2 a lower bound, exact at breakpoints."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import MissingBoundsError, ShapeError
from nn2mip.program import costs
from nn2mip.solvers import make_model


def fixed_states(values):
    """A model whose 'states' are variables fixed to ``values`` (T, d)."""
    m = make_model("cbc")
    vs = np.array([[m.add_var(lb=float(v), ub=float(v)) for v in row] for row in values], dtype=object)
    return m, vs


def solve_cost(m, expr):
    m.objective = mip.minimize(expr)
    m.infeas_tol = 1e-9
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    return m.objective_value


@pytest.mark.parametrize("norm", ["l1", "linf"])
def test_l1_linf_exact_on_fixed_states(norm):
    rng = np.random.default_rng(0)
    vals, goal = rng.normal(size=(4, 3)), rng.normal(size=3)
    sw, dw = np.array([0.5, 1.0, 0.0, 2.0]), np.array([1.0, 3.0, 0.5])
    m, vs = fixed_states(vals)
    expr, info = costs.add_cost(m, vs, goal, norm, step_weights=sw, dim_weights=dw)
    assert info.norm == norm and info.aux
    got = solve_cost(m, expr)
    want = costs.exact_cost(vals, goal, norm, sw, dw)
    if norm == "l1":
        assert abs(want - (np.abs(vals - goal) * dw).sum(1) @ sw) < 1e-12
    else:
        assert abs(want - (np.abs(vals - goal) * dw).max(1) @ sw) < 1e-12
    assert abs(got - want) < 1e-8


def test_l2sq_lower_bound_and_exact_at_breakpoints():
    rng = np.random.default_rng(1)
    lo, hi, goal = -2.0, 3.0, np.array([0.5, -1.0])
    count = 6
    # random states: the MIP cost is a lower bound within the advertised error
    for _ in range(10):
        vals = rng.uniform(lo, hi, (3, 2))
        m, vs = fixed_states(vals)
        expr, info = costs.l2sq_cost(m, vs, goal, lo, hi, breakpoints=count)
        got = solve_cost(m, expr)
        true = costs.exact_cost(vals, goal, "l2sq")
        assert got <= true + 1e-8
        assert true - got <= info.max_error + 1e-8
    # on breakpoints it is exact
    bps = info.breakpoints  # (T, d, count) of d = s - g
    vals = goal + bps[:, :, 2]
    m, vs = fixed_states(vals)
    expr, info = costs.l2sq_cost(m, vs, goal, lo, hi, breakpoints=count)
    assert abs(solve_cost(m, expr) - costs.exact_cost(vals, goal, "l2sq")) < 1e-8
    # the worst case is (spacing / 2)^2 per term
    spacing = (hi - lo) / (count - 1)
    assert abs(info.max_error - 6 * (spacing / 2) ** 2) < 1e-12



@pytest.mark.parametrize("norm", ["l1", "linf", "l2sq"])
def test_goal_variables_cost_what_a_numeric_goal_costs(norm):
    """A goal held in variables' bounds (the planners' way: a new goal moves bounds, no
    rebuild) gives the objective the same goal as numbers gives; moving the bounds moves it."""
    rng = np.random.default_rng(3)
    vals = rng.uniform(-1, 1, (3, 2))
    sw, band = np.array([1.0, 0.5, 2.0]), (-3.0, 3.0)
    for goal in (rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)):
        m, vs = fixed_states(vals)
        expr, _ = costs.add_cost(m, vs, goal, norm, step_weights=sw, breakpoints=7, diff_bounds=band)
        numeric = solve_cost(m, expr)
        m, vs = fixed_states(vals)
        gvars = np.array([m.add_var(lb=float(g), ub=float(g)) for g in goal], dtype=object)
        expr, _ = costs.add_cost(m, vs, gvars, norm, step_weights=sw, breakpoints=7, diff_bounds=band)
        assert abs(solve_cost(m, expr) - numeric) < 1e-8
        if norm != "l2sq":
            assert abs(numeric - costs.exact_cost(vals, goal, norm, sw)) < 1e-8


def test_l2sq_with_goal_variables_needs_the_range_of_the_difference():
    m, vs = fixed_states(np.zeros((2, 2)))
    gvars = [m.add_var(), m.add_var()]
    with pytest.raises(MissingBoundsError, match="diff_bounds"):
        costs.l2sq_cost(m, vs, gvars, -1.0, 1.0)
    with pytest.raises(MissingBoundsError, match="lo=, hi="):
        costs.l2sq_cost(m, vs, np.zeros(2))

def test_l2sq_needs_finite_bounds():
    m, vs = fixed_states(np.zeros((1, 2)))
    with pytest.raises(MissingBoundsError, match="state_bounds"):
        costs.l2sq_cost(m, vs, np.zeros(2), -np.inf, 1.0)


def test_cost_shape_errors():
    m, vs = fixed_states(np.zeros((2, 2)))
    with pytest.raises(ShapeError):
        costs.l1_cost(m, vs, np.zeros(3))
    with pytest.raises(ShapeError):
        costs.l1_cost(m, vs, np.zeros(2), step_weights=[1, 2, 3])
    with pytest.raises(ShapeError, match="non-negative"):
        costs.l1_cost(m, vs, np.zeros(2), dim_weights=[-1, 1])
    with pytest.raises(ShapeError):
        costs.add_cost(m, vs, np.zeros(2), "l3")


def test_program_objective_exact_reports_the_l2sq_gap():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 6), nn.ReLU(), nn.Linear(6, 2)).double()
    prog = nn2mip.compile(net, horizon=3, state_dim=2, action_dim=1, state_bounds=(-5, 5), action_bounds=(-1, 1),
                          initial=np.array([0.2, -0.3]))
    prog.minimize_distance(np.array([1.0, 1.0]), norm="l2sq", breakpoints=4)
    sol = prog.solve()
    assert sol.status == "optimal"
    true = costs.exact_cost(prog.rollout(sol.actions)[1:], np.ones(2), "l2sq")
    assert abs(sol.objective_exact - true) < 1e-6
    assert sol.objective <= sol.objective_exact + 1e-7
    assert sol.objective_exact - sol.objective <= prog.cost_info.max_error + 1e-7
    # terminal-only weighting
    prog.minimize_distance(np.array([1.0, 1.0]), norm="l1", step_weights=0.0, terminal_weight=2.0)
    sol = prog.solve()
    ys = prog.rollout(sol.actions)
    assert abs(sol.objective - 2 * np.abs(ys[-1] - 1).sum()) < 1e-6
