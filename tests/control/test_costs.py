import mip
import numpy as np
import pytest
import torch

from nn2mip.control.costs import Cost


def _states():
    return np.array([[0.0, 0.0], [1.0, -2.0], [0.5, 0.25], [-1.0, 3.0]])


@pytest.mark.parametrize("norm,expected", [
    ("l1", 3.0 * (3 + 1.25) + 0.0 + 2.0 * 4.0),  # set by hand from the formula below
])
def test_torch_cost_by_hand(norm, expected):
    # goal (0, 1): |d| per step: (1,3) (0.5,0.75) (1,2); weights (3,3,3) + terminal 2 on step 3
    # l1: 3*4 + 3*1.25 + 3*3 + 2*3 = 12 + 3.75 + 9 + 6
    c = Cost(norm=norm, step_weights=3.0, terminal_weight=2.0)
    assert c.numpy(_states(), [0.0, 1.0]) == pytest.approx(12 + 3.75 + 9 + 6)


def test_linf_and_l2sq_values():
    s, g = _states(), [0.0, 1.0]
    assert Cost("linf").numpy(s, g) == pytest.approx(3 + 0.75 + 2)
    assert Cost("l2sq").numpy(s, g) == pytest.approx((1 + 9) + (0.25 + 0.5625) + (1 + 4))
    w = [0.0, 0.0, 1.0]
    assert Cost("l1", step_weights=w).numpy(s, g) == pytest.approx(3.0)


def test_unknown_norm_and_bad_weights():
    with pytest.raises(ValueError, match="unknown norm"):
        Cost("l3")
    with pytest.raises(ValueError):
        Cost(step_weights=[1.0, 2.0]).weights(3)


@pytest.mark.parametrize("norm", ["l1", "linf", "l2sq"])
def test_mip_cost_matches_torch_cost(norm):
    """The MIP objective at fixed states equals the torch cost (l2sq: a lower bound,
    within the tangent-plane error, exact at breakpoints)."""
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, (4, 3))
    goal = rng.uniform(-1, 1, 3)
    cost = Cost(norm, step_weights=[1.0, 0.5, 2.0], terminal_weight=1.5, breakpoints=41)
    m = mip.Model(solver_name="CBC")
    m.verbose = 0
    svars = np.array([[m.add_var(lb=v, ub=v) for v in row] for row in states], dtype=object)
    gvars = [m.add_var(lb=v, ub=v) for v in goal]
    cost.add_to_mip(m, svars, gvars, diff_bounds=(-2.0, 2.0))
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    exact = cost.numpy(states, goal)
    if norm == "l2sq":
        step = 4.0 / 40  # breakpoint spacing: the tangent error is at most (step/2)^2 per entry
        assert exact - 3 * 5.0 * (step / 2) ** 2 - 1e-6 <= m.objective_value <= exact + 1e-6
    else:
        assert m.objective_value == pytest.approx(exact, abs=1e-6)


def test_batched_torch_cost_shape():
    c = Cost("l1")
    out = c.torch(torch.zeros(7, 4, 2), [1.0, 1.0])
    assert out.shape == (7,) and torch.allclose(out, torch.full((7,), 6.0))


@pytest.mark.parametrize("norm", ["l1", "linf", "l2sq"])
def test_same_cost_as_the_compilers(norm):
    """The planners' cost and nn2mip.program.costs (Program.minimize_distance) agree on the meaning
    of step and terminal weights: Cost.weights(H) is the compiler's per-step weight vector."""
    from nn2mip.program import costs

    rng = np.random.default_rng(2)
    states, goal = rng.normal(size=(5, 3)), rng.normal(size=3)
    c = Cost(norm, step_weights=[0.5, 1.0, 2.0, 1.5], terminal_weight=3.0)
    assert c.numpy(states, goal) == pytest.approx(costs.exact_cost(states[1:], goal, norm, c.weights(4)))


@pytest.mark.parametrize("diff", [((2, 0), (3, 1)), None])
def test_action_term_by_hand_and_in_the_mip(diff):
    """The push-length (or |u|) term: set by hand, the same in the MIP at fixed actions, and
    a caller that passes no actions gets an error instead of a cost without the term."""
    states, goal = _states(), [0.0, 1.0]
    acts = np.array([[10.0, 20.0, 13.0, 16.0], [0.0, 0.0, -5.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    c = Cost("l1", action_weight=0.5, action_diff=diff)
    # push lengths |end - start|_1 per step: 3+4, 5+0, 0; or |u|_1 per step: 59, 5, 4
    term = (7 + 5 + 0) if diff else (59 + 5 + 4)
    base = Cost("l1").numpy(states, goal)
    assert c.numpy(states, goal, acts) == pytest.approx(base + 0.5 * term)
    with pytest.raises(ValueError, match="passed no actions"):
        c.numpy(states, goal)
    m = mip.Model(solver_name="CBC")
    m.verbose = 0
    svars = np.array([[m.add_var(lb=v, ub=v) for v in row] for row in states], dtype=object)
    avars = np.array([[m.add_var(lb=v, ub=v) for v in row] for row in acts], dtype=object)
    gvars = [m.add_var(lb=v, ub=v) for v in goal]
    with pytest.raises(ValueError, match="no action variables"):
        c.add_to_mip(m, svars, gvars)
    c.add_to_mip(m, svars, gvars, actions=avars)
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    assert m.objective_value == pytest.approx(c.numpy(states, goal, acts), abs=1e-6)
    # without the weight nothing changes: the callers that pass no actions keep working
    assert Cost("l1").numpy(states, goal, acts) == pytest.approx(base)


def test_one_tangent_plane_default_for_the_planners_and_the_program():
    """Cost (MIPPlanner) and Program.minimize_distance share nn2mip.program.costs' default number of
    l2sq tangent planes, under one parameter name."""
    import inspect

    from nn2mip.program import Program, costs

    param = inspect.signature(Program.minimize_distance).parameters["breakpoints"]
    assert Cost().breakpoints == param.default == costs.DEFAULT_BREAKPOINTS


@pytest.mark.parametrize("norm", ["l1", "linf"])
def test_planner_cost_and_minimize_distance_reach_the_same_optimum(norm):
    """The same distance written by Cost.add_to_mip (goal in variables, H step weights plus a
    terminal weight) and by Program.minimize_distance (goal as numbers, H-1 step weights and a
    terminal weight) on the same program: the same optimal objective."""
    from torch import nn

    import nn2mip

    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    kw = dict(horizon=3, state_dim=2, action_dim=1, state_bounds=(-4, 4), action_bounds=(-1, 1),
              initial=np.array([0.3, -0.2]))
    goal = np.array([1.0, -0.5])
    prog = nn2mip.compile(net, **kw)
    prog.minimize_distance(goal, norm=norm, step_weights=[0.5, 1.0], terminal_weight=2.0)
    by_program = prog.solve()
    plan = nn2mip.compile(net, **kw)
    gvars = [plan.model.add_var(lb=g, ub=g) for g in goal]
    Cost(norm, step_weights=[0.5, 1.0, 0.0], terminal_weight=2.0).add_to_mip(plan.model, plan.states, gvars)
    by_planner = plan.solve()
    assert by_program.status == by_planner.status == "optimal"
    assert by_planner.objective == pytest.approx(by_program.objective, abs=1e-6)
