"""MIPPlanner on known PWA systems: exact against brute force, never worse than samplers."""

import itertools

import numpy as np
import pytest
import torch

from nn2mip.control import CEM, MPPI, Cost, GradientDescent, InfeasiblePlanError, MIPPlanner, PlanningError
from nn2mip.control.mpc import run_episode
from nn2mip.control.rollout import evaluate, predict
from nn2mip.control.toy import pwa_env, pwa_model

VALUES = [-1.0, -0.5, 0.0, 0.5, 1.0]
H = 3


def brute_force(model, hist, goal, cost, values=VALUES, horizon=H, action_dim=1):
    seqs = np.array(list(itertools.product(values, repeat=horizon * action_dim))).reshape(-1, horizon, action_dim)
    c = evaluate(model, *hist, seqs, cost, goal)
    return c.min(), seqs[c.argmin()]


def mip(model=None, **kw):
    kw = {**dict(horizon=H, state_dim=1, action_dim=1, state_bounds=(-3.0, 3.0), gap=0.0, time_limit=20.0), **kw}
    return MIPPlanner(model if model is not None else pwa_model(), **kw)


@pytest.mark.parametrize("norm", ["l1", "linf"])
@pytest.mark.parametrize("retighten", [True, False])
def test_mip_plan_equals_brute_force(norm, retighten):
    model = pwa_model()
    cost = Cost(norm, step_weights=[0.5, 1.0, 1.0], terminal_weight=2.0)
    p = mip(model, action_values=VALUES, cost=cost, retighten=retighten)
    rng = np.random.default_rng(3)
    for _ in range(4):  # one compile, several initial states and goals
        y0, goal = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5, 1)
        hist = (np.array([[y0]]), np.zeros((0, 1)))
        plan = p.plan(hist, goal)
        best, _ = brute_force(model, hist, goal, cost)
        st = p.last_stats
        assert st["status"] == "optimal"
        assert set(plan.ravel()).issubset(VALUES)
        assert st["model_objective"] == pytest.approx(best, abs=1e-6)
        assert st["objective"] == pytest.approx(best, abs=1e-5)
        # the MIP's predicted states are the torch model's
        np.testing.assert_allclose(p.last_solution.states, predict(model, *hist, plan), atol=1e-6)


def test_l2sq_is_near_brute_force():
    model = pwa_model()
    cost = Cost("l2sq", breakpoints=33)
    p = mip(model, action_values=VALUES, cost=cost)
    hist = (np.array([[-2.2]]), np.zeros((0, 1)))
    goal = np.array([0.4])
    p.plan(hist, goal)
    best, _ = brute_force(model, hist, goal, cost)
    st = p.last_stats
    # tangent planes: the MIP objective is a lower bound of the true cost of its plan
    assert st["objective"] <= st["model_objective"] + 1e-6
    assert st["model_objective"] <= best + 0.05


def test_mip_never_worse_than_samplers_continuous():
    model = pwa_model()
    cost = Cost("l1", terminal_weight=1.0)
    hist = (np.array([[-2.7]]), np.zeros((0, 1)))
    goal = np.array([1.3])
    p = mip(model, cost=cost, horizon=4)
    p.plan(hist, goal)
    m_obj = p.last_stats["model_objective"]
    assert p.last_stats["status"] == "optimal"
    kw = dict(horizon=4, state_dim=1, action_dim=1, cost=cost, seed=0)
    for s in (MPPI(model, **kw), CEM(model, **kw), GradientDescent(model, restarts=4, steps=40, **kw)):
        s.plan(hist, goal)
        assert m_obj <= s.last_stats["objective"] + 1e-6, s.name


def test_history_two_model_matches_brute_force():
    """A random ReLU net with history 2: the action window convention is the rollout's."""
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1)).double()
    hist = (np.array([[0.2], [-0.3]]), np.array([[0.5]]))
    cost = Cost("l1")
    p = mip(net, history=2, horizon=2, action_values=VALUES, cost=cost, state_bounds=(-20.0, 20.0))
    p.plan(hist, [0.7])
    best, _ = brute_force(net, hist, [0.7], cost, horizon=2)
    assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)


def test_retighten_gives_fewer_binaries_same_optimum():
    model = pwa_model()
    hist = (np.array([[2.5]]), np.zeros((0, 1)))
    a, b = mip(model, retighten=True), mip(model, retighten=False)
    a.plan(hist, [-1.0])
    b.plan(hist, [-1.0])
    assert a.last_stats["objective"] == pytest.approx(b.last_stats["objective"], abs=1e-6)
    assert a.last_stats["relu_binaries"] < b.last_stats["relu_binaries"]


def test_impossible_goal_is_a_clear_error():
    p = mip(terminal_tolerance=0.01, horizon=2)
    with pytest.raises(InfeasiblePlanError, match="terminal_tolerance"):
        p.plan((np.array([[-2.5]]), np.zeros((0, 1))), [2.9])  # at most +1 per step
    with pytest.raises(PlanningError, match="NaN"):
        p.plan((np.array([[np.nan]]), np.zeros((0, 1))), [0.0])
    # a reachable goal still works on the same planner
    plan = p.plan((np.array([[-0.5]]), np.zeros((0, 1))), [0.5])
    assert abs(predict(p.model, np.array([[-0.5]]), np.zeros((0, 1)), plan)[-1, 0] - 0.5) <= 0.01 + 1e-6


def test_trust_region_keeps_states_in_box():
    p = mip(trust_region=(-1.0, 1.0), horizon=3)
    hist = (np.array([[0.0]]), np.zeros((0, 1)))
    plan = p.plan(hist, [2.5])
    states = predict(p.model, *hist, plan)
    assert np.all(states[1:] <= 1.0 + 1e-6) and states[-1, 0] == pytest.approx(1.0, abs=1e-6)


def test_warm_start_from_mppi_and_shift():
    p = mip(warm_start="mppi", horizon=3)
    hist = (np.array([[0.0]]), np.zeros((0, 1)))
    p.plan(hist, [1.5])
    assert p.last_stats["warm_start"] == "mppi"
    p.plan(hist, [1.5])
    assert p.last_stats["warm_start"] in ("mppi", "shift")
    q = mip(horizon=3, warm_start="shift")
    q.plan(hist, [1.5])
    assert q.last_stats["warm_start"] is None
    q.plan(hist, [1.5])
    assert q.last_stats["warm_start"] == "shift"


def test_mip_closed_loop_reaches_goal():
    env = pwa_env(start=[-2.5])
    p = mip(horizon=3, time_limit=2.0, gap=1e-6)
    ep = run_episode(env, p, goal=[1.8], steps=6, seed=0)
    assert ep["metrics"]["success"], ep["metrics"]
    assert ep["errors"] == 0 and all(r["status"] == "optimal" for r in ep["steps"])
    assert all(r["binaries"] >= 0 for r in ep["steps"])


def test_highs_backend_gives_the_same_plan():
    hist = (np.array([[-2.0]]), np.zeros((0, 1)))
    a, b = mip(solver="highs"), mip(solver="cbc")
    pa, pb = a.plan(hist, [0.3]), b.plan(hist, [0.3])
    assert a.last_stats["status"] == "optimal"
    # the objective the solver reports is the torch rollout's cost of its plan (the goal reached the solver)
    assert a.last_stats["objective"] == pytest.approx(a.last_stats["model_objective"], abs=1e-6)
    assert a.last_stats["objective"] == pytest.approx(b.last_stats["objective"], abs=1e-6)
    assert evaluate(pwa_model(), *hist, pa[None], Cost(), [0.3])[0] == pytest.approx(
        evaluate(pwa_model(), *hist, pb[None], Cost(), [0.3])[0], abs=1e-6)


def test_time_out_without_incumbent_returns_the_warm_start():
    """A solver with no incumbent at the time limit: the (feasible) warm start is the plan,
    marked as such; without a warm start it is a clear error."""
    p = mip(horizon=3, warm_start="mppi")
    hist = (np.array([[0.0]]), np.zeros((0, 1)))

    class NoSolution:
        status, actions, objective, best_bound, gap, seconds, message = "no_solution", None, None, None, None, 0.1, ""

    p.program.solve = lambda **kw: NoSolution()
    plan = p.plan(hist, [1.5])
    assert p.last_stats["plan_source"] == "warm_start" and p.last_stats["status"] == "no_solution"
    assert p.last_stats["model_objective"] == pytest.approx(evaluate(p.model, *hist, plan[None], p.cost, [1.5])[0])
    q = mip(horizon=3, warm_start=None)
    q.program.solve = lambda **kw: NoSolution()
    with pytest.raises(PlanningError, match="no feasible warm start"):
        q.plan(hist, [1.5])


def test_solver_options_reach_cbc_every_step_and_keep_the_plan():
    from nn2mip.errors import SolverError

    model = pwa_model()
    cost = Cost("l1")
    plain = mip(model, action_values=VALUES, cost=cost)
    tuned = mip(model, action_values=VALUES, cost=cost, solver_options={"cuts": 0, "cbc:heur": "off"})
    rng = np.random.default_rng(5)
    for _ in range(3):  # each plan rebuilds the program (retighten): the options must follow
        hist = (np.array([[rng.uniform(-2.5, 2.5)]]), np.zeros((0, 1)))
        goal = rng.uniform(-2.5, 2.5, 1)
        plain.plan(hist, goal)
        tuned.plan(hist, goal)
        assert tuned.program.model.cuts == 0
        assert tuned.last_stats["status"] == "optimal"
        assert tuned.last_stats["model_objective"] == pytest.approx(plain.last_stats["model_objective"], abs=1e-6)
    with pytest.raises(SolverError, match="unknown solver option 'cut' for cbc"):  # at build time
        mip(model, action_values=VALUES, solver_options={"cut": 0})


def test_action_cost_reaches_every_planner_and_the_mip_stays_exact():
    """An action term in the cost (e.g. push length) is charged by the MIP, the samplers, GD
    and evaluate alike: the MIP's plan is still the brute-force optimum of the full cost, and
    a heavy action weight makes the optimum shorter."""
    model = pwa_model()
    cost = Cost("l1", action_weight=0.4)
    p = mip(model, action_values=VALUES, cost=cost)
    rng = np.random.default_rng(5)
    for _ in range(3):
        y0, goal = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5, 1)
        hist = (np.array([[y0]]), np.zeros((0, 1)))
        plan = p.plan(hist, goal)
        best, _ = brute_force(model, hist, goal, cost)
        assert p.last_stats["status"] == "optimal"
        assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)
        plain = evaluate(model, *hist, plan[None], Cost("l1"), goal)[0]
        assert best == pytest.approx(plain + 0.4 * np.abs(plan).sum(), abs=1e-6)
    hist, goal = (np.array([[0.0]]), np.zeros((0, 1))), np.array([2.5])
    heavy = mip(model, action_values=VALUES, cost=Cost("l1", action_weight=50.0)).plan(hist, goal)
    assert np.abs(heavy).sum() == 0.0  # every action costs more than any state gain
    plans = torch.as_tensor(np.array(list(itertools.product(VALUES, repeat=H))).reshape(-1, H, 1))
    box = dict(horizon=H, state_dim=1, action_dim=1, action_low=[-1.0], action_high=[1.0])
    for sampler in (MPPI(model, cost=cost, **box), CEM(model, cost=cost, **box)):
        scored = sampler._score(*hist, goal, plans.to(sampler.dtype)).double().numpy()
        np.testing.assert_allclose(scored, evaluate(model, *hist, plans.numpy(), cost, goal), rtol=1e-5, atol=1e-5)
    gd = GradientDescent(model, cost=Cost("l1", action_weight=50.0), **box).plan(hist, goal)
    assert np.abs(gd).max() < 0.05  # the action term's gradient drives every action to 0


def test_ideal_formulation_plan_equals_brute_force_through_the_factory():
    from nn2mip.control.factory import make_planner

    model = pwa_model()
    cost = Cost("l1")
    setup = {"state_dim": 1, "action_dim": 1, "history": 1, "action_low": np.array([-1.0]),
             "action_high": np.array([1.0]), "action_values": VALUES, "state_bounds": (np.array([-3.0]), np.array([3.0]))}
    p = make_planner("mip", model, setup, horizon=H, time_limit=20.0, gap=0.0, cost=cost, formulation="ideal")
    assert p.program.formulation.name == "ideal"
    rng = np.random.default_rng(5)
    for _ in range(3):
        y0, goal = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5, 1)
        hist = (np.array([[y0]]), np.zeros((0, 1)))
        plan = p.plan(hist, goal)
        best, _ = brute_force(model, hist, goal, cost)
        assert p.last_stats["status"] == "optimal"
        assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)
        np.testing.assert_allclose(p.last_solution.states, predict(model, *hist, plan), atol=1e-6)


def test_partition_with_bounds_per_step_plan_equals_brute_force():
    model = pwa_model()
    cost = Cost("l1")
    p = mip(model, action_values=VALUES, cost=cost, formulation="partition", bound_budget=2.0)
    assert p.program.formulation.name == "partition" and p.program.bound_budget == 2.0
    rng = np.random.default_rng(7)
    for _ in range(3):
        y0, goal = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5, 1)
        hist = (np.array([[y0]]), np.zeros((0, 1)))
        p.plan(hist, goal)
        best, _ = brute_force(model, hist, goal, cost)
        assert p.last_stats["status"] == "optimal"
        assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)
        assert len(p.program.bound_report.steps) == H  # re-tightened with the budget at every plan


def test_bound_budget_is_off_by_default_and_runs_on_cbc():
    assert mip().program.bound_budget is None and mip().program.bound_report is None
    off = mip(bound_budget=0)
    assert off.program.bound_report.lps == 0
    on = mip(bound_budget=5.0)
    assert on.program.bound_solver == "cbc"


def test_milp_bounds_through_compile_options_plan_equals_brute_force():
    model = pwa_model()
    cost = Cost("l1")
    p = mip(model, action_values=VALUES, cost=cost, bound_budget=2.0, compile_options={"bound_method": "milp"})
    assert p.program.bound_method == "milp"
    rng = np.random.default_rng(8)
    for _ in range(2):
        y0, goal = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5, 1)
        hist = (np.array([[y0]]), np.zeros((0, 1)))
        p.plan(hist, goal)
        best, _ = brute_force(model, hist, goal, cost)
        assert p.last_stats["status"] == "optimal"
        assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)
        rep = p.program.bound_report
        assert rep.method == "milp" and rep.mips > 0 and len(rep.steps) == H
