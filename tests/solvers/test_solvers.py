"""Solver availability, isolation, statuses, and the export round trip through highspy."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip import solvers
from nn2mip.errors import SolverError
from nn2mip.solvers import options as solver_options


def small_plan(solver="cbc", seed=0):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    prog = nn2mip.compile(net, horizon=3, state_dim=2, action_dim=1, state_bounds=(-5, 5), action_bounds=(-1, 1),
                          initial=np.array([0.4, -0.2]), solver=solver)
    prog.minimize_distance(np.array([1.0, 0.5]), norm="l1")
    return prog


def test_cbc_and_highs_load():
    assert solvers.available("cbc")
    assert solvers.available("highs")
    assert solvers.solver_info("HiGHS").mip_name == "HIGHS"
    assert (solvers.backend("cbc"), solvers.backend("HiGHS")) == ("CBC", "HIGHS")


def test_unknown_solver():
    with pytest.raises(SolverError, match="known"):
        solvers.make_model("cplexx")
    with pytest.raises(SolverError):
        small_plan().solve(solver="nope")


def test_gurobi_loads_or_says_why():
    if solvers.available("gurobi"):
        sol = small_plan().solve(solver="gurobi")
        assert sol.status == "optimal" and sol.solver == "gurobi"
    else:
        with pytest.raises(SolverError, match="gurobipy|licence"):
            solvers.make_model("gurobi")


def test_gurobi_without_gurobipy_names_the_package(monkeypatch):
    from nn2mip.solvers import gurobi as solvers_gurobi

    monkeypatch.setattr(solvers_gurobi, "gurobipy_module", lambda: None)
    try:
        model = solvers.make_model("gurobi")
    except SolverError as exc:
        assert "pip install gurobipy" in str(exc) and "solver='cbc'" in str(exc)
    else:  # python-mip's own Gurobi backend loaded: a full licence on this machine
        assert model.solver_name.upper() == "GRB"
    with pytest.raises(SolverError, match="pip install gurobipy"):
        solvers_gurobi.env()


@pytest.mark.parametrize("solver", ["cbc", "highs"])
def test_isolated_maximisation_keeps_its_sense(solver):
    """MPS files carry no objective sense: the child process must not minimise a maximisation."""
    torch.manual_seed(4)
    net = nn.Sequential(nn.Linear(2, 12), nn.ReLU(), nn.Linear(12, 1)).double()
    prog = nn2mip.compile(net, input_bounds=(-1, 1), solver=solver)
    import mip

    prog.model.objective = mip.maximize(prog.outputs[0] + 3.0)
    a, b = prog.solve(), prog.solve(isolate=True)
    assert a.status == b.status == "optimal", b.message
    assert abs(a.objective - b.objective) < 1e-6, (a.objective, b.objective)
    with torch.no_grad():
        assert abs(net(torch.tensor(b.inputs)).item() + 3.0 - b.objective) < 1e-6


@pytest.mark.parametrize("solver", ["cbc", "highs"])
@pytest.mark.parametrize("ext", [".mps", ".lp"])
def test_export_round_trip_through_highspy(tmp_path, solver, ext):
    import highspy  # a dependency of nn2mip: its absence is a failure, not a skip

    prog = small_plan(solver)
    sol = prog.solve()
    assert sol.status == "optimal"
    path = tmp_path / f"plan{ext}"
    assert prog.write(path) == path
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    assert h.readModel(str(path)) == highspy.HighsStatus.kOk
    h.run()
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    assert abs(h.getInfo().objective_function_value - sol.objective) < 1e-6 * max(1, abs(sol.objective))


def test_isolated_solve_matches_in_process():
    prog = small_plan()
    a = prog.solve()
    b = prog.solve(isolate=True, warm_start=a.actions)
    assert b.status == "optimal", b.message
    assert abs(a.objective - b.objective) < 1e-6
    np.testing.assert_allclose(a.states, b.states, atol=1e-6)


def test_isolated_solver_crash_is_status_error(monkeypatch):
    monkeypatch.setenv("NN2MIP_TEST_CRASH_SOLVER", "1")
    sol = small_plan().solve(isolate=True)
    assert sol.status == "error"
    assert "died" in sol.message
    assert np.all(np.isnan(sol.actions))


def test_time_limit_returns_incumbent_or_no_solution():
    prog = small_plan()
    sol = prog.solve(time_limit=0.5, gap=0.5)
    assert sol.status in ("optimal", "feasible", "no_solution")
    if sol.ok:
        assert np.isfinite(sol.objective) and np.all(np.isfinite(sol.actions))
        assert sol.best_bound <= sol.objective + 1e-9


def test_network_program_warm_start():
    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(2, 6), nn.ReLU(), nn.Linear(6, 1)).double()
    prog = nn2mip.compile(net, input_bounds=(-1, 1))
    prog.model.objective = prog.outputs[0]
    sol = prog.solve(warm_start=np.array([0.1, 0.2]))
    assert sol.status == "optimal"
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41)), -1).reshape(-1, 2)
    with torch.no_grad():
        assert sol.objective <= net(torch.tensor(grid)).min().item() + 1e-8


def test_no_cyclic_gc_holds_the_collector_off_and_restores_it():
    import gc

    from nn2mip.solvers import no_cyclic_gc

    assert gc.isenabled()
    with no_cyclic_gc():
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with no_cyclic_gc():
            pass
        assert not gc.isenabled()  # a caller that disabled it keeps it disabled
    finally:
        gc.enable()


# ---------------------------------------------------------------------- solver options
def test_cbc_options_reach_the_model_and_keep_the_optimum():
    ref = small_plan().solve()
    prog = small_plan()
    sol = prog.solve(solver_options={"cuts": 0, "preprocess": 0, "emphasis": "optimality", "seed": 7,
                                     "cbc:heur": "off"})
    m = prog.model
    assert (m.cuts, m.preprocess, m.seed) == (0, 0, 7)
    assert m.emphasis == mip.SearchEmphasis.OPTIMALITY
    assert sol.status == ref.status == "optimal"
    assert sol.objective == pytest.approx(ref.objective, abs=1e-6)


def test_cbc_option_values_are_converted():
    opts = solver_options.check_solver_options("cbc", {"cuts": "0", "emphasis": 2, "round_int_vars": "off",
                                               "opt_tol": "1e-7", "cbc:rins": False})
    assert opts == {"cuts": 0, "emphasis": mip.SearchEmphasis.OPTIMALITY, "round_int_vars": False,
                    "opt_tol": 1e-7, "cbc:rins": "off"}


@pytest.mark.parametrize("options, match", [
    ({"cut": 0}, r"unknown solver option 'cut' for cbc.*did you mean 'cuts'.*valid: cuts, cut_passes"),
    ({"cbc:heurx": "off"}, r"'cbc:heurx'.*CBC does not know the parameter 'heurx'"),
    ({"cuts": "lots"}, r"'cuts' \(cbc\): 'lots' is not a valid value"),
    ({"emphasis": "fast"}, r"'emphasis' \(cbc\): 'fast' is not a valid value"),
    ({"max_seconds": 3}, r"'max_seconds' \(cbc\): set it with solve's time_limit="),
])
def test_bad_cbc_options_are_clear_errors_before_solving(options, match):
    prog = small_plan()
    with pytest.raises(SolverError, match=match):
        prog.solve(solver_options=options)
    with pytest.raises(SolverError, match=match):  # the child process is never started
        prog.solve(solver_options=options, isolate=True)


def test_options_travel_to_the_isolated_solve():
    prog = small_plan()
    assert prog.solve(isolate=True).status == "optimal"
    # a cutoff below the optimum leaves no solution: only if the option reached the child
    sol = prog.solve(isolate=True, solver_options={"cutoff": -1e6})
    assert sol.status in ("infeasible", "no_solution")


def test_highs_options_reach_highs():
    prog = small_plan("highs")  # HiGHS (highsbox) is a core dependency: no skip
    ref = small_plan("highs").solve()
    sol = prog.solve(solver_options={"mip_heuristic_effort": 0.2, "presolve": "off", "random_seed": 3})
    s = prog.model.solver
    assert s._get_double_option_value("mip_heuristic_effort") == pytest.approx(0.2)
    assert s._get_int_option_value("random_seed") == 3
    assert sol.objective == pytest.approx(ref.objective, abs=1e-6)
    with pytest.raises(SolverError, match=r"unknown solver option 'mip_heuristic_efort' for highs"):
        prog.solve(solver_options={"mip_heuristic_efort": 0.2})
    with pytest.raises(SolverError, match=r"'random_seed' \(highs\): 'x' is not a valid int"):
        prog.solve(solver_options={"random_seed": "x"})
    with pytest.raises(SolverError, match="gap="):
        prog.solve(solver_options={"mip_rel_gap": 0.1})


def test_solver_options_must_be_a_dict():
    with pytest.raises(SolverError, match="dict"):
        solver_options.check_solver_options("cbc", [("cuts", 0)])


# ---------------------------------------------------------------------- proven bounds
def deep_net(seed, width):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(4, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(),
                         nn.Linear(width, 1)).double()


def maximised(net, solver="cbc"):
    import mip

    prog = nn2mip.compile(net, input_bounds=(-1, 1), solver=solver)
    prog.model.objective = mip.maximize(prog.outputs[0])
    return prog


def sampled_max(net, n=1 << 16, seed=0):
    """max of the network over random points of the box: no valid upper bound lies below it."""
    x = np.random.default_rng(seed).uniform(-1, 1, size=(n, 4))
    with torch.no_grad():
        return net(torch.tensor(x)).max().item()


def assert_sound(sol, net, floor):
    """The solution is the network's value at its inputs, and its bound is a bound: at least
    ``floor`` (a value the network reaches) and at least the incumbent."""
    if sol.ok:
        with torch.no_grad():
            assert net(torch.tensor(sol.inputs)).item() == pytest.approx(sol.objective, abs=1e-6)
    if sol.bound_source:
        assert np.isfinite(sol.best_bound)
        assert sol.best_bound >= floor - 1e-6, (sol.status, sol.best_bound, sol.bound_source, floor)
        if sol.ok:
            assert sol.best_bound >= sol.objective - 1e-6
            assert sol.gap == pytest.approx((sol.best_bound - sol.objective) / max(abs(sol.objective), 1e-10))
    else:
        assert np.isnan(sol.best_bound) and np.isnan(sol.gap)
    if sol.status == "optimal":
        assert sol.objective >= floor - 1e-6


def test_a_time_limit_inside_the_root_reports_only_a_proven_bound():
    """CBC stopped by its limit in the root cut loop of this 4-32-32-1 maximisation claimed a
    gap of 0 on a suboptimal point (0.17256 for an optimum of 0.24578). Its root (LP,
    heuristics, then about 2 s of cut passes here) spans the limits below on a slow or a fast
    machine; wherever each stops, every reported bound must be one (the sampled maximum is
    a value the network reaches). The rule itself is tested deterministically below."""
    net = deep_net(0, 32)
    floor = sampled_max(net)
    prog = maximised(net)
    sols = [prog.solve(time_limit=1.0), prog.solve(time_limit=2.5), prog.solve(time_limit=1.5, isolate=True),
            prog.solve(solver="highs", time_limit=1.0)]
    for sol in sols:
        assert sol.status in ("feasible", "no_solution"), (sol.status, sol.message)  # nobody proves it in 1 s
        assert_sound(sol, net, floor)
        if sol.ok and sol.objective < floor - 1e-4:  # a suboptimal incumbent: a gap is left
            assert sol.gap > 1e-4


def test_a_stopped_cbc_root_falls_back_to_the_lp_relaxation(monkeypatch):
    """The policy, made deterministic: a stopped CBC search's bound counts only after a node
    was processed, and never when it claims a gap of 0 (CBC's clamp of a false bound)."""
    import mip

    net = deep_net(1, 12)
    prog = maximised(net)
    ref = prog.solve()
    assert ref.status == "optimal" and ref.bound_source == "solver"
    relax = prog.model.copy()
    relax.verbose = 0
    assert relax.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
    for nodes in (0, 7):  # root unfinished / a node done, but the bound equals the incumbent
        monkeypatch.setattr(solvers.cbc, "node_count", lambda model, n=nodes: n)
        res = solvers.solve._collect(prog.model, "feasible")
        assert res.bound_source == "lp_relaxation"
        assert res.best_bound == pytest.approx(relax.objective_value, abs=1e-6)
        assert res.best_bound >= ref.objective and res.gap > 0
    monkeypatch.setattr(solvers.cbc, "node_count", lambda model: None)  # a CBC that does not say
    assert solvers.solve._collect(prog.model, "feasible").bound_source == "lp_relaxation"


def test_completed_and_node_limited_solves_keep_the_solvers_proven_bound():
    net = deep_net(1, 12)
    opt = maximised(net, "highs").solve()
    assert opt.status == "optimal" and opt.bound_source == "solver"
    prog = maximised(net)
    done = prog.solve()
    assert done.status == "optimal" and done.bound_source == "solver"
    assert done.objective == pytest.approx(opt.objective, abs=1e-6)
    assert done.best_bound == pytest.approx(done.objective, abs=1e-6) and done.gap <= 1e-4
    # a node limit stops CBC after its root: the B&B bound stands, and it is a bound
    part = prog.solve(solver_options={"max_nodes": 3})
    assert part.status == "feasible" and part.bound_source == "solver", part
    assert part.best_bound >= opt.objective - 1e-6 and part.gap > 0
    assert solvers.cbc.node_count(prog.model) >= 1


# ---------------------------------------------------------------------- solve limits
@pytest.mark.parametrize("kw, match", [
    ({"time_limit": -1}, r"time_limit=-1\.0 .*seconds > 0"),
    ({"time_limit": 0}, r"time_limit=0\.0 .*seconds > 0"),
    ({"time_limit": float("nan")}, r"time_limit=nan .*seconds > 0"),
    ({"time_limit": float("inf")}, r"time_limit=inf .*finite.*None for no limit"),
    ({"time_limit": "1"}, r"time_limit must be a number, got '1'"),
    ({"time_limit": True}, r"time_limit must be a number, got True"),
    ({"gap": -0.1}, r"gap=-0\.1 .*>= 0"),
    ({"gap": float("nan")}, r"gap=nan .*>= 0"),
    ({"gap": float("inf")}, r"gap=inf .*finite"),
    ({"gap": [0.1]}, r"gap must be a number, got \[0\.1\]"),
])
def test_bad_limits_are_clear_errors_before_solving(kw, match):
    prog = small_plan()
    for isolate in (False, True):
        with pytest.raises(SolverError, match=match):
            prog.solve(isolate=isolate, **kw)
    with pytest.raises(SolverError, match=match):
        solvers.solve_model(prog.model, **kw)
    with pytest.raises(SolverError, match=match):  # before the rebuild on another backend
        prog.solve(solver="highs", **kw)
    assert prog.solver == "cbc"


def test_good_limits_are_accepted():
    assert solvers.check_limits(None, None) == (None, None)
    assert solvers.check_limits(np.float32(0.5), 0) == (0.5, 0.0)
    sol = small_plan().solve(time_limit=2, gap=0)
    assert sol.status == "optimal" and sol.bound_source == "solver"


def test_highs_models_print_no_fallback_note():
    """python-mip logs "HiGHS C API not accessible ... Falling back to highsbox" when it loads
    HiGHS through highsbox, which nn2mip does on purpose: nn2mip's calls show no such note."""
    import subprocess
    import sys

    code = "from nn2mip.solvers import make_model; m = make_model('highs'); print(m.solver_name)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "HIGHS" in proc.stdout.upper()
    assert "C API not accessible" not in proc.stderr and "Falling back" not in proc.stderr


def test_a_gap_0_cbc_optimum_is_the_optimum_not_within_cbcs_cutoff_increment():
    """CBC prunes nodes that cannot beat the incumbent by its cutoff increment; with its default,
    this 3-2-1 net's gap-0 maximum came back "optimal" 2e-5 below the true one. Checked against
    HiGHS on the same program, and against the net at CBC's own inputs."""
    torch.manual_seed(519)
    net = nn.Sequential(nn.Linear(3, 2), nn.ReLU(), nn.Linear(2, 1)).double()
    c = float(np.random.default_rng(519).normal(size=1)[0])
    tol = {"integer_tol": 1e-9, "infeas_tol": 1e-9}
    found = {}
    for solver in ("cbc", "highs"):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), solver=solver)
        prog.model.objective = mip.maximize(c * prog.outputs[0])
        sol = prog.solve(gap=0, tolerances=tol)
        assert sol.status == "optimal", sol.message
        with torch.no_grad():
            assert c * net(torch.tensor(sol.inputs)).item() == pytest.approx(sol.objective, abs=1e-9)
        found[solver] = sol.objective
    assert found["cbc"] == pytest.approx(found["highs"], abs=1e-8)


@pytest.mark.parametrize("solver", ["cbc", "highs"])
def test_an_lp_solved_to_optimality_is_its_own_bound(solver):
    """A model without integers (every ReLU stable): HiGHS' MIP dual bound is 0.0 there, not a
    bound of the optimum; the reported bound is the LP optimum."""
    m = solvers.make_model(solver, "lp")
    x = m.add_var(lb=1.0, ub=3.0)
    y = m.add_var(lb=2.0, ub=5.0)
    m.add_constr(x + y >= 4.5)
    m.objective = mip.minimize(2 * x + 3 * y + 10)
    res = solvers.solve_model(m, solver=solver)
    assert res.status == "optimal" and res.objective == pytest.approx(2 * 2.5 + 3 * 2 + 10)
    assert res.best_bound == pytest.approx(res.objective) and res.bound_source == "solver"
