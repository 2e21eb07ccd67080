"""solver="gurobi" through gurobipy directly (nn2mip.solvers.gurobi).

The whole module skips, saying why, when gurobipy is not installed or no licence starts
(``pip install gurobipy`` brings a free size-limited licence). Exactness is checked
against torch as in test_exactness.py, and optima against CBC and HiGHS.
"""

import math
import sys

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip import solvers
from nn2mip.errors import SolverError
from nn2mip.program import costs
from nn2mip.solvers import gurobi as solvers_gurobi

try:
    import gurobipy  # noqa: F401
except ImportError as exc:  # not installed, or a broken install
    pytest.skip(f"gurobipy cannot be imported ({exc}); pip install gurobipy", allow_module_level=True)
try:
    solvers_gurobi.env()
except SolverError as exc:  # installed, but no licence starts here
    pytest.skip(f"gurobipy cannot start a licence: {exc}", allow_module_level=True)

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


def random_net(seed, widths, scale=None):
    g = torch.Generator().manual_seed(seed)
    layers = []
    for i in range(len(widths) - 1):
        lin = nn.Linear(widths[i], widths[i + 1])
        with torch.no_grad():
            lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) * (scale or 1 / np.sqrt(widths[i])))
            lin.bias.copy_(torch.randn(lin.bias.shape, generator=g) * (scale or 0.3))
        layers += [lin, nn.ReLU()]
    return nn.Sequential(*layers[:-1]).double()


def assert_close(a, b, what=""):
    a, b = np.asarray(a, float), np.asarray(b, float)
    err = np.abs(a - b) / np.maximum(1.0, np.abs(b))
    assert err.max() <= 1e-6, f"{what}: differs by {err.max():.3g} (relative)"


def small_plan(solver, norm="l1", seed=0, goal=(1.0, 0.5)):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    prog = nn2mip.compile(net, horizon=3, state_dim=2, action_dim=1, state_bounds=(-5, 5), action_bounds=(-1, 1),
                          initial=np.array([0.4, -0.2]), solver=solver)
    prog.minimize_distance(np.array(goal), norm=norm)
    return prog


def hard_plan(solver="gurobi"):
    """Loose box bounds (no bounds through time), 96 binaries: Gurobi needs seconds to prove
    optimality here, so short time limits end with a gap."""
    net = random_net(3, [4, 16, 3], scale=0.5)
    prog = nn2mip.compile(net, horizon=6, state_dim=3, action_dim=1, state_bounds=(-3, 3), action_bounds=(-1, 1),
                          solver=solver, bounds_through_time=False, initial=np.array([0.1, 0.2, -0.1]))
    goal = np.array([2.0, -2.0, 1.0])
    prog.minimize_distance(goal, norm="l1")
    return prog, goal


def test_routes_through_gurobipy():
    assert solvers.available("gurobi")
    model = solvers.make_model("gurobi")
    assert model.solver_name.upper() == "CBC" == solvers.backend("gurobi")  # built on CBC (fast bulk rows), solved by gurobipy


@pytest.mark.parametrize("seed,widths", [(0, [3, 16, 16, 2]), (1, [5, 32, 4]), (2, [2, 8, 8, 8, 3])])
def test_network_outputs_match_torch_and_cbc(seed, widths):
    net = random_net(seed, widths)
    rng = np.random.default_rng(seed)
    lo, hi = -rng.uniform(0.5, 2, widths[0]), rng.uniform(0.5, 2, widths[0])
    x = rng.uniform(lo, hi)
    sols = {}
    for s in ("gurobi", "cbc"):  # two programs: fix_inputs sets bounds, which a solver switch would rebuild away
        prog = nn2mip.compile(net, input_bounds=(lo, hi), solver=s)
        assert prog.stats["binaries"] > 0
        prog.fix_inputs(x)
        sols[s] = prog.solve(tolerances=TOL)
        assert sols[s].status == "optimal", sols[s].message
    assert sols["gurobi"].solver == "gurobi"
    with torch.no_grad():
        assert_close(sols["gurobi"].outputs, net(torch.tensor(x)).numpy(), f"widths {widths}")
    assert_close(sols["gurobi"].outputs, sols["cbc"].outputs, "gurobi vs cbc")


def test_horizon_rollout_matches_torch():
    n, m, H = 3, 2, 5
    dyn = random_net(11, [n + m, 24, 24, n])
    rng = np.random.default_rng(0)
    s0, acts = rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, (H, m))
    prog = nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, state_bounds=(-50, 50),
                          action_bounds=(-1, 1), initial=s0, solver="gurobi")
    assert prog.stats["binaries"] > 0
    prog.fix_actions(acts)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    S = [s0]
    with torch.no_grad():
        for t in range(H):
            S.append(dyn(torch.tensor(np.concatenate([S[-1], acts[t]]))).numpy())
    for t in range(H + 1):
        assert_close(sol.states[t], S[t], f"step {t}")


@pytest.mark.parametrize("norm", ["l1", "linf"])
def test_same_optimum_as_cbc_and_highs(norm):
    sols = {s: small_plan(s, norm).solve(tolerances=TOL) for s in ("cbc", "highs", "gurobi")}
    for s, sol in sols.items():
        assert sol.status == "optimal", (s, sol.message)
    g = sols["gurobi"]
    assert g.solver == "gurobi" and g.gap <= 1e-4
    for s in ("cbc", "highs"):
        assert abs(g.objective - sols[s].objective) <= 1e-6 * max(1, abs(g.objective)), (s, g.objective,
                                                                                         sols[s].objective)
    # the plan is a real one: its states are the IR rollout of its actions
    prog = small_plan("gurobi", norm)
    np.testing.assert_allclose(prog.rollout(g.actions), g.states, atol=1e-6)


def test_switching_a_cbc_program_to_gurobi():
    prog = small_plan("cbc")
    a = prog.solve()
    b = prog.solve(solver="gurobi")
    assert b.status == "optimal" and b.solver == "gurobi"
    assert abs(a.objective - b.objective) <= 1e-6 * max(1, abs(a.objective))


def test_objective_sense_and_constant_survive_the_hand_over():
    """MPS carries neither the objective sense nor its constant: both are restored."""
    res = {}
    for s in ("cbc", "gurobi"):
        m = solvers.make_model(s)
        x = m.add_var("x", lb=-2, ub=3)
        y = m.add_var("y", var_type=mip.BINARY)
        z = m.add_var("z", var_type=mip.INTEGER, lb=-5, ub=5)
        m += x + y + z <= 4.5
        m += x - z >= -1
        m.objective = mip.maximize(x + 2 * y + z + 7)
        res[s] = solvers.solve_model(m, solver=s)
    assert res["gurobi"].status == "optimal"
    assert abs(res["gurobi"].objective - 12.5) < 1e-9 and abs(res["cbc"].objective - 12.5) < 1e-9
    assert abs(res["gurobi"].best_bound - 12.5) < 1e-6
    np.testing.assert_allclose(res["gurobi"].x, [2.5, 1.0, 1.0], atol=1e-9)


def test_network_maximisation_matches_cbc_in_process_and_isolated():
    net = random_net(4, [2, 12, 1])
    out = {}
    for s in ("cbc", "gurobi"):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), solver=s)
        prog.model.objective = mip.maximize(prog.outputs[0])
        out[s] = prog.solve(tolerances=TOL)
        iso = prog.solve(isolate=True, tolerances=TOL)
        assert iso.status == "optimal", iso.message
        assert abs(iso.objective - out[s].objective) < 1e-7, s
    assert out["gurobi"].status == "optimal"
    assert abs(out["gurobi"].objective - out["cbc"].objective) < 1e-7
    with torch.no_grad():
        assert_close(out["gurobi"].outputs, net(torch.tensor(out["gurobi"].inputs)).numpy(), "argmax")


@pytest.mark.parametrize("route", ["rows", "matrix", "mps"])
def test_every_hand_over_route_gives_the_same_model(monkeypatch, route):
    """CBC's matrix copied row by row, as one scipy matrix, or through MPS: the same solve."""
    prog, ref = small_plan("gurobi", "linf"), small_plan("cbc", "linf").solve(tolerances=TOL)
    with monkeypatch.context() as patch:  # only around the hand-over: nn2mip itself needs scipy to compile
        if route == "rows":
            patch.setitem(sys.modules, "scipy.sparse", None)  # "import scipy.sparse" raises ImportError
        elif route == "mps":
            patch.setattr(solvers_gurobi, "_cbc_internals", lambda model: False)
        g = solvers_gurobi.to_gurobipy(prog.model)
        m = prog.model
        assert (g.NumVars, g.NumIntVars, g.NumConstrs, g.NumNZs) == (m.num_cols, m.num_int, m.num_rows, m.num_nz)
        sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal"
    assert abs(sol.objective - ref.objective) <= 1e-7 * max(1, abs(ref.objective))


def test_infeasible_goal_is_a_status():
    prog = small_plan("gurobi")
    prog.add_constraint_builder(lambda p: p.model.add_constr(p.states[-1][0] >= 100.0))  # outside ±5
    sol = prog.solve()
    assert sol.status == "infeasible"
    assert not sol.ok and np.all(np.isnan(sol.actions)) and math.isnan(sol.objective)


def test_time_limit_statuses_and_warm_start():
    prog, goal = hard_plan()
    assert prog.stats["binaries"] > 50
    none = prog.solve(time_limit=1e-4, threads=1)  # the smallest limit solve() takes: stops before any incumbent
    assert none.status == "no_solution" and np.all(np.isnan(none.actions)), none.message
    ws = np.zeros((6, 1))
    ws_cost = costs.exact_cost(prog.rollout(ws)[1:], goal, "l1")
    sol = prog.solve(time_limit=0.3, threads=1, warm_start=ws)
    # the warm start is an incumbent from the start; the time limit ends the search with a gap
    assert sol.status in ("feasible", "optimal"), sol.message
    assert sol.objective <= ws_cost + 1e-6
    assert sol.best_bound <= sol.objective + 1e-6
    if sol.status == "feasible":
        assert sol.gap > 0 and "TIME_LIMIT" in sol.message
    np.testing.assert_allclose(prog.rollout(sol.actions), sol.states, atol=1e-5)


def test_isolated_solve_matches_in_process():
    prog = small_plan("gurobi")
    a = prog.solve()
    b = prog.solve(isolate=True, warm_start=a.actions)
    assert b.status == "optimal", b.message
    assert abs(a.objective - b.objective) < 1e-6
    np.testing.assert_allclose(a.states, b.states, atol=1e-6)


def test_tolerance_out_of_gurobi_range_is_a_clear_error():
    with pytest.raises(SolverError, match="IntFeasTol"):
        small_plan("gurobi").solve(tolerances={"integer_tol": 1e-12})
    with pytest.raises(SolverError, match="unknown tolerance"):
        small_plan("gurobi").solve(tolerances={"mip_focus": 1})


def _restricted_licence() -> bool:
    return solvers_gurobi.size_limited()


@pytest.mark.parametrize("hidden", [700, 900])  # rows above the limit only; variables too
def test_size_limited_licence_says_what_and_how(hidden):
    if not _restricted_licence():
        pytest.skip("this Gurobi licence is not size-limited")
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(), nn.Linear(hidden, 1)).double()
    prog = nn2mip.compile(net, input_bounds=(-1, 1), solver="gurobi")
    prog.model.objective = prog.outputs[0]
    n, rows = prog.stats["vars"], prog.stats["rows"]
    assert rows > 2000 and (n > 2000) == (hidden == 900)
    with pytest.raises(SolverError) as err:
        prog.solve()
    text = str(err.value)
    with pytest.raises(SolverError) as early:  # the same, before any solve (for planners)
        solvers.check_fits(prog.model, "gurobi")
    assert str(early.value) == text
    solvers.check_fits(prog.model, "cbc")  # no limit there
    assert f"{n} variables" in text and f"{rows} constraints" in text
    assert "at most 2000 variables and 2000 constraints" in text
    assert "full Gurobi licence" in text and "solver='cbc'" in text
    if hidden == 900:
        with pytest.raises(SolverError, match="at most 2000 variables"):  # the same from a child process
            prog.solve(isolate=True)


def test_mip_planner_on_gurobi_equals_brute_force():
    """The MPC planner runs unchanged on solver="gurobi" (a known PWA system, discrete actions)."""
    import itertools

    from nn2mip.control import Cost, MIPPlanner
    from nn2mip.control.rollout import evaluate
    from nn2mip.control.toy import pwa_model

    values, H = [-1.0, -0.5, 0.0, 0.5, 1.0], 3
    model, cost = pwa_model(), Cost("l1", step_weights=[0.5, 1.0, 1.0], terminal_weight=2.0)
    p = MIPPlanner(model, horizon=H, state_dim=1, action_dim=1, state_bounds=(-3.0, 3.0), gap=0.0, time_limit=20.0,
                   action_values=values, cost=cost, solver="gurobi")
    seqs = np.array(list(itertools.product(values, repeat=H))).reshape(-1, H, 1)
    rng = np.random.default_rng(3)
    for _ in range(3):
        hist = (np.array([[rng.uniform(-2.5, 2.5)]]), np.zeros((0, 1)))
        goal = rng.uniform(-2.5, 2.5, 1)
        plan = p.plan(hist, goal)
        best = evaluate(model, *hist, seqs, cost, goal).min()
        assert p.last_stats["status"] == "optimal"
        assert p.last_solution.solver == "gurobi"
        assert set(plan.ravel()).issubset(values)
        assert p.last_stats["model_objective"] == pytest.approx(best, abs=1e-6)



def test_mip_planner_too_big_for_the_licence_fails_when_built():
    """A planner whose MIP exceeds the free licence raises once, at construction, not at every step."""
    from nn2mip.control import MIPPlanner

    if not _restricted_licence():
        pytest.skip("this Gurobi licence is not size-limited")
    net = random_net(3, [4, 64, 64, 3], scale=0.5)
    with pytest.raises(SolverError, match="variables"):
        MIPPlanner(net, horizon=10, state_dim=3, action_dim=1, state_bounds=(-3.0, 3.0),
                   action_low=-1.0, action_high=1.0, solver="gurobi")


# ---------------------------------------------------------------------- exact squared L2 (MIQP)
def _value(expr, x):
    if isinstance(expr, mip.Var):
        return x[expr.idx]
    return expr.const + sum(c * x[v.idx] for v, c in expr.expr.items())


def _l2sq_terms(prog, goal):
    return [(prog.states[t][i], goal[i], 1.0) for t in range(1, prog.H + 1) for i in range(prog.n)]


def test_exact_l2sq_is_the_true_optimum():
    """minimize sum_t |s_t - goal|^2 exactly: no better plan on a fine action grid, never worse
    than the tangent-plane plan, and its objective is the true cost of its states."""
    goal, seed = np.array([0.3, -0.3]), 10  # an optimum inside the action box, not at a corner
    prog = small_plan("gurobi", "l2sq", seed, goal)
    assert prog.stats["vars"] <= solvers_gurobi.RESTRICTED_LIMITS["quadratic_variables"]
    res = solvers.solve_model(prog.model, solver="gurobi", quadratic=_l2sq_terms(prog, goal), tolerances=TOL)
    assert res.status == "optimal", res.message
    states = np.array([[_value(e, res.x) for e in row] for row in prog.states])
    actions = np.array([[_value(e, res.x) for e in row] for row in prog.actions])
    np.testing.assert_allclose(prog.rollout(actions), states, atol=1e-6)
    exact = costs.exact_cost(states[1:], goal, "l2sq")
    assert abs(res.objective - exact) <= 1e-6 * max(1, exact)
    assert res.best_bound <= res.objective + 1e-9
    tangent = small_plan("cbc", "l2sq", seed, goal).solve(tolerances=TOL)
    assert tangent.objective <= res.objective + 1e-7  # tangent planes: a lower bound ...
    assert res.objective <= costs.exact_cost(tangent.states[1:], goal, "l2sq") + 1e-7  # ... of a worse plan
    # brute force over a 41^3 action grid with torch
    assert np.all(np.abs(actions) < 1 - 1e-3)
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()  # small_plan's network
    grid = torch.tensor(np.stack(np.meshgrid(*[np.linspace(-1, 1, 41)] * 3, indexing="ij"), -1).reshape(-1, 3))
    s, cost = torch.tensor([0.4, -0.2]).expand(len(grid), 2), 0.0
    with torch.no_grad():
        for t in range(3):
            s = net(torch.cat([s, grid[:, t:t + 1]], 1))
            cost = cost + ((s - torch.tensor(goal)) ** 2).sum(1)
    assert res.objective <= cost.min().item() * (1 + 1e-7)
    iso = solvers.solve_model(prog.model, solver="gurobi", quadratic=_l2sq_terms(prog, goal), tolerances=TOL,
                              isolate=True)
    assert iso.status == "optimal" and abs(iso.objective - res.objective) < 1e-7


def test_quadratic_objective_needs_gurobi_and_fits_the_licence():
    goal = np.array([1.0, 0.5])
    prog = small_plan("cbc", "l2sq")
    with pytest.raises(SolverError, match="solver='gurobi'"):
        solvers.solve_model(prog.model, solver="cbc", quadratic=_l2sq_terms(prog, goal))
    if not _restricted_licence():
        pytest.skip("this Gurobi licence is not size-limited")
    big, goal3 = hard_plan()
    n = big.stats["vars"]
    assert 200 < n <= 2000  # solvable as a linear model, too big as a quadratic one
    with pytest.raises(SolverError, match="200 variables with a quadratic objective") as err:
        solvers.solve_model(big.model, solver="gurobi", quadratic=_l2sq_terms(big, goal3))
    assert f"{n} variables" in str(err.value)
    solvers.check_fits(big.model, "gurobi")  # fits as a linear model
    with pytest.raises(SolverError, match="quadratic"):
        solvers.check_fits(big.model, "gurobi", quadratic=True)
    solvers.check_fits(prog.model, "gurobi", quadratic=True)


def test_minimize_distance_exact_l2sq_through_program_solve():
    """prog.minimize_distance(norm='l2sq', exact=True): Program.solve sends the true squared
    distance to Gurobi; the objective equals the exact cost of the returned states and is no
    worse than the tangent-plane plan's true cost. Off Gurobi it is a clear SolverError."""
    goal, seed = np.array([0.3, -0.3]), 10
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    kw = dict(horizon=3, state_dim=2, action_dim=1, state_bounds=(-5, 5), action_bounds=(-1, 1),
              initial=np.array([0.4, -0.2]))
    prog = nn2mip.compile(net, solver="gurobi", **kw)
    prog.minimize_distance(goal, norm="l2sq", exact=True)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    assert abs(sol.objective - sol.objective_exact) <= 1e-6 * max(1.0, sol.objective_exact)
    tangent = nn2mip.compile(net, **kw)
    tangent.minimize_distance(goal, norm="l2sq")
    t = tangent.solve(tolerances=TOL)
    assert sol.objective_exact <= t.objective_exact + 1e-7
    with pytest.raises(SolverError, match="solver='gurobi'"):
        prog.solve(solver="cbc")
    with pytest.raises(nn2mip.ShapeError, match="exact=True"):
        prog.minimize_distance(goal, norm="l1", exact=True)


def test_gurobi_options_reach_gurobi():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    prog = nn2mip.compile(net, horizon=3, state_dim=2, action_dim=1, state_bounds=(-5, 5), action_bounds=(-1, 1),
                          initial=np.array([0.4, -0.2]))
    prog.minimize_distance(np.array([1.0, 0.5]), norm="l1")
    ref = prog.solve()
    g = solvers_gurobi.to_gurobipy(prog.model)
    res = solvers_gurobi.optimize(g, options={"MIPFocus": 2, "Heuristics": 0.0})
    assert (g.Params.MIPFocus, g.Params.Heuristics) == (2, 0.0)
    assert res.objective == pytest.approx(ref.objective, abs=1e-6)
    assert prog.solve(solver="gurobi", solver_options={"MIPFocus": 1}).objective == pytest.approx(ref.objective,
                                                                                                   abs=1e-6)
    with pytest.raises(SolverError, match=r"unknown solver option 'MIPFocs' for gurobi.*did you mean 'MIPFocus'"):
        prog.solve(solver="gurobi", solver_options={"MIPFocs": 1})
    with pytest.raises(SolverError, match="Gurobi refused option MIPFocus=9"):
        prog.solve(solver="gurobi", solver_options={"MIPFocus": 9})
