"""Program: bounds through time, binaries vs the naive build, set_initial, costs, statuses, write."""

import mip
import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import MissingBoundsError, Nn2mipError, ShapeError

N, M, H = 3, 2, 4


def dyn_net(seed=0, n=N, m=M, h=1, hidden=8):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(h * (n + m), hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n)).double()


def compile_dyn(net=None, **kw):
    kw.setdefault("state_bounds", (-10, 10))
    kw.setdefault("action_bounds", (-1, 1))
    return nn2mip.compile(net if net is not None else dyn_net(), horizon=kw.pop("horizon", H), state_dim=N,
                          action_dim=M, **kw)


def torch_rollout(net, y0, acts):
    ys = [np.asarray(y0, float)]
    with torch.no_grad():
        for a in acts:
            ys.append(net(torch.tensor(np.concatenate([ys[-1], a]))).numpy())
    return np.stack(ys)


def test_shapes_of_states_and_actions():
    prog = compile_dyn()
    assert prog.states.shape == (H + 1, N)
    assert prog.actions.shape == (H, M)
    assert prog.past_states.shape == (0, N)


def test_bounds_through_time():
    net = dyn_net(1)
    y0 = np.array([0.2, -0.1, 0.3])
    prog = compile_dyn(net, initial=y0)
    lo, hi = prog.state_bounds_per_step
    np.testing.assert_array_equal(lo[0], y0)
    np.testing.assert_array_equal(hi[0], y0)
    # states[0] is fixed in the model too
    assert all(v.lb == v.ub == y for v, y in zip(prog.states[0], y0))
    b = prog.binaries_per_step
    assert b[0] <= min(b[1:]), b
    # every true rollout under random admissible actions stays inside the per-step bounds
    rng = np.random.default_rng(0)
    for _ in range(50):
        acts = rng.uniform(-1, 1, (H, M))
        ys = torch_rollout(net, y0, acts)
        assert np.all(ys >= lo - 1e-9) and np.all(ys <= hi + 1e-9)
        np.testing.assert_allclose(prog.rollout(acts), ys, atol=1e-10)


def test_pipeline_never_increases_binaries_vs_naive():
    for seed in range(3):
        net = dyn_net(seed)
        y0 = np.random.default_rng(seed).uniform(-1, 1, N)
        naive = compile_dyn(net, initial=y0, passes=None)
        tight = compile_dyn(net, initial=y0)
        assert tight.stats["binaries"] <= naive.stats["binaries"]
        assert all(a <= b for a, b in zip(tight.binaries_per_step, naive.binaries_per_step))
        # plain networks too
        p0 = nn2mip.compile(net, input_bounds=(-1, 1), passes=None)
        p1 = nn2mip.compile(net, input_bounds=(-1, 1))
        assert p1.stats["binaries"] <= p0.stats["binaries"]
    assert tight.stats["binaries"] < naive.stats["binaries"]  # bounds through time do remove some


def test_stable_units_get_no_binary():
    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 1)).double()
    with torch.no_grad():
        # on [-1, 1]^2: unit 0 = x0 + 5 always on, 1 = x1 - 5 always off, 2 = x0 + x1 unstable, 3 = 5 constant
        net[0].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0]]))
        net[0].bias.copy_(torch.tensor([5.0, -5.0, 0.0, 5.0]))
    for passes in ("default", None):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), passes=passes)
        assert prog.stats["binaries"] == 1, passes
    g = nn2mip.lower(net, input_bounds=(-1, 1))
    s = g.summary()
    assert s.binaries == 1 and s.relu == 1


def test_naive_build_needs_state_bounds():
    with pytest.raises(MissingBoundsError):
        nn2mip.compile(dyn_net(), horizon=3, state_dim=N, action_dim=M, action_bounds=(-1, 1), passes=None)


def test_set_initial_retightens_and_reapplies_objective_and_builders():
    prog = compile_dyn()
    calls = []
    prog.add_constraint_builder(lambda p: calls.append(p.model.add_constr(p.actions[0][0] >= 0.5)))
    prog.minimize_distance(np.zeros(N), norm="l1")
    before = prog.stats["binaries"]
    y0 = np.array([0.5, 0.5, -0.5])
    prog.set_initial(y0)
    assert prog.stats["binaries"] < before
    assert len(calls) == 2  # builder re-run after the rebuild
    sol = prog.solve()
    assert sol.status == "optimal"
    assert sol.actions[0, 0] >= 0.5 - 1e-7
    np.testing.assert_allclose(sol.states[0], y0)
    assert np.isfinite(sol.objective) and abs(sol.objective - sol.objective_exact) < 1e-6


def test_fix_actions_pins_the_plan_through_rebuilds_and_checks_its_shape():
    prog = compile_dyn()
    acts = np.linspace(-0.8, 0.8, prog.H * M).reshape(prog.H, M)
    prog.fix_actions(acts)
    prog.minimize_distance(np.zeros(N), norm="l1")
    prog.set_initial(np.array([0.5, 0.5, -0.5]))  # a rebuild: the plan stays fixed
    sol = prog.solve()
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.actions, acts, atol=1e-7)
    np.testing.assert_allclose(sol.states, prog.rollout(acts), atol=1e-6)
    with pytest.raises(ShapeError, match=f"{prog.H} x {M} finite actions"):
        prog.fix_actions(np.zeros((prog.H + 1, M)))
    with pytest.raises(ShapeError, match="finite"):
        prog.fix_actions(np.full((prog.H, M), np.nan))


def test_set_initial_cheap_path_and_its_guard():
    prog = compile_dyn()
    n_vars = prog.stats["vars"]
    model = prog.model
    prog.set_initial(np.array([0.1, 0.2, 0.3]), retighten=False)
    assert prog.model is model and prog.stats["vars"] == n_vars
    with pytest.raises(ShapeError, match="outside"):
        prog.set_initial(np.array([100.0, 0, 0]), retighten=False)
    prog.set_initial(np.array([0.1, 0.2, 0.3]))  # rebuilt around the point
    with pytest.raises(ShapeError, match="retighten=True"):
        prog.set_initial(np.array([0.2, 0.2, 0.3]), retighten=False)


def test_raw_constraints_are_not_silently_lost():
    prog = compile_dyn()
    prog.model.add_constr(prog.actions[0][0] >= 0.1)
    with pytest.raises(Nn2mipError, match="add_constraint_builder"):
        prog.set_initial(np.zeros(N))


def test_shape_errors():
    prog = compile_dyn()
    with pytest.raises(ShapeError):
        prog.set_initial(np.zeros(N + 1))
    with pytest.raises(ShapeError):
        prog.minimize_distance(np.zeros(N + 2))
    with pytest.raises(ShapeError):
        prog.minimize_distance(np.zeros(N), step_weights=np.ones(H + 3))
    with pytest.raises(ShapeError):
        prog.solve(warm_start=np.zeros((H, M + 1)))
    with pytest.raises(ShapeError, match="concat"):
        nn2mip.compile(dyn_net(), horizon=3, state_dim=N + 1, action_dim=M, state_bounds=(-1, 1))
    h2 = nn2mip.compile(dyn_net(h=2), horizon=3, state_dim=N, action_dim=M, history=2,
                        state_bounds=(-5, 5), action_bounds=(-1, 1))
    with pytest.raises(ShapeError, match="actions_hist"):
        h2.set_initial(np.zeros((2, N)))
    h2.set_initial(np.zeros((2, N)), np.zeros((1, M)))
    assert h2.past_states.shape == (1, N) and h2.past_actions.shape == (1, M)


def test_infeasible_goal_constraint_is_a_status():
    prog = compile_dyn(initial=np.zeros(N))
    prog.minimize_distance(np.ones(N))
    lo, hi = prog.state_bounds_per_step
    prog.add_constraint_builder(lambda p: p.model.add_constr(p.states[H][0] >= float(hi[H][0]) + 1.0))
    sol = prog.solve()
    assert sol.status == "infeasible"
    assert np.all(np.isnan(sol.actions)) and np.all(np.isnan(sol.states[1:]))
    assert not sol.ok


def test_unreachable_state_bounds_are_infeasible_not_an_error():
    prog = nn2mip.compile(dyn_net(), horizon=3, state_dim=N, action_dim=M, state_bounds=(-1e-3, 1e-3),
                          action_bounds=(-1, 1), initial=np.zeros(N))
    sol = prog.solve()
    assert sol.status in ("infeasible", "optimal")
    if prog.bounds_empty:
        assert sol.status == "infeasible"


def test_discrete_actions():
    net = dyn_net(4)
    prog = compile_dyn(net, horizon=3, action_values=[-1.0, 1.0], initial=np.array([0.3, 0.0, -0.2]))
    prog.minimize_distance(np.zeros(N), norm="l1")
    sol = prog.solve()
    assert sol.status == "optimal"
    assert np.all(np.isin(np.round(sol.actions, 9), [-1.0, 1.0]))
    # brute force over all 2^(H*M) plans is too many; check against enumerating the first two steps
    prog2 = compile_dyn(net, horizon=2, action_values=[-1.0, 1.0], initial=np.array([0.3, 0.0, -0.2]))
    prog2.minimize_distance(np.zeros(N), norm="l1")
    sol2 = prog2.solve()
    best = np.inf
    for bits in range(2 ** (2 * M)):
        acts = np.array([1.0 if bits >> k & 1 else -1.0 for k in range(2 * M)]).reshape(2, M)
        ys = torch_rollout(net, [0.3, 0.0, -0.2], acts)
        best = min(best, np.abs(ys[1:]).sum())
    assert abs(sol2.objective - best) < 1e-6


def test_warm_start_and_time_limit_incumbent():
    prog = compile_dyn(dyn_net(5), horizon=3, initial=np.array([0.5, -0.5, 0.2]))
    prog.minimize_distance(np.zeros(N), norm="linf")
    acts = np.zeros((3, M))
    sol = prog.solve(time_limit=30, warm_start=acts)
    assert sol.ok
    assert sol.objective <= prog_cost(prog, acts) + 1e-6
    assert sol.gap >= 0 or np.isnan(sol.gap)
    assert sol.seconds > 0


def prog_cost(prog, acts):
    from nn2mip.program.costs import exact_cost
    spec = prog._objective_spec
    return exact_cost(prog.rollout(acts)[1:], spec["goal"], spec["norm"], spec["weights"])


def test_solve_limits_are_checked_before_anything_is_built():
    prog = compile_dyn(initial=np.zeros(N))
    prog.minimize_distance(np.ones(N), norm="l1")
    from nn2mip.errors import SolverError

    with pytest.raises(SolverError, match=r"time_limit=0\.0 is not a valid time limit: give seconds > 0"):
        prog.solve(time_limit=0)
    with pytest.raises(SolverError, match=r"gap=-1\.0 is not a valid relative MIP gap"):
        prog.solve(gap=-1, solver="highs")
    assert prog.solver == "cbc"
    sol = prog.solve(time_limit=5.0, gap=0.0)
    assert sol.status == "optimal" and sol.bound_source == "solver" and sol.gap <= 1e-9


def test_solve_on_another_solver_rebuilds():
    prog = compile_dyn(initial=np.zeros(N))
    prog.minimize_distance(np.ones(N), norm="l1")
    a = prog.solve(solver="cbc")
    b = prog.solve(solver="highs")
    assert b.solver == "highs" and a.status == b.status == "optimal"
    assert abs(a.objective - b.objective) < 1e-6


def test_write_exact_path_and_force(tmp_path):
    prog = compile_dyn(initial=np.zeros(N))
    for name in ("plan.mps", "plan.lp", "plan.mps.gz"):
        path = tmp_path / name
        prog.write(path)
        assert path.exists()
        with pytest.raises(FileExistsError, match="force"):
            prog.write(path)
        prog.write(path, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.lp", "plan.mps", "plan.mps.gz"]
    with pytest.raises(Nn2mipError, match="format"):
        prog.write(tmp_path / "plan.txt")


def read_and_solve(path, reader):
    """The optimum of the model file at ``path`` as ``reader`` reads it (integrality kept)."""
    if reader == "highspy":
        import highspy

        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        assert h.readModel(str(path)) == highspy.HighsStatus.kOk
        assert highspy.HighsVarType.kInteger in h.getLp().integrality_  # the binaries survived the file
        h.run()
        assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
        return h.getInfo().objective_function_value
    m = mip.Model(solver_name=reader)
    m.verbose = 0
    m.read(str(path))
    if reader == "CBC":  # (python-mip's HiGHS wrapper reports a read model's columns as continuous)
        assert m.num_int > 0
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    return m.objective_value


@pytest.mark.parametrize("solver", ["cbc", "highs"])
@pytest.mark.parametrize("ext", [".mps", ".lp", ".mps.gz"])
def test_written_maximisation_reads_back_as_the_same_problem(tmp_path, solver, ext):
    """A maximisation written on either backend is maximised by every reader, with the
    original optimum (CBC's writers dropped the sense; HiGHS's LP sections lost CBC's binaries)."""
    torch.manual_seed(4)
    net = nn.Sequential(nn.Linear(2, 12), nn.ReLU(), nn.Linear(12, 1)).double()
    prog = nn2mip.compile(net, input_bounds=(-1, 1), solver=solver)
    prog.model.objective = mip.maximize(prog.outputs[0])
    sol = prog.solve()
    assert sol.status == "optimal"
    minimum = nn2mip.compile(net, input_bounds=(-1, 1), solver=solver)
    minimum.model.objective = mip.minimize(minimum.outputs[0])
    assert minimum.solve().objective < sol.objective - 0.1  # a file read as a minimisation would show
    path = prog.write(tmp_path / f"net{ext}")
    readers = ["CBC"] if ext == ".mps.gz" else ["highspy", "CBC", "HIGHS"]
    for reader in readers:
        assert read_and_solve(path, reader) == pytest.approx(sol.objective, abs=1e-6), reader


def test_warm_start_is_a_complete_feasible_solution():
    """The IR rollout of the warm-start actions gives every emitted variable a consistent value."""
    prog = compile_dyn(dyn_net(6), horizon=3, initial=np.array([0.1, 0.4, -0.3]))
    prog.minimize_distance(np.zeros(N), norm="l1")
    acts = np.random.default_rng(0).uniform(-1, 1, (3, M))
    start = prog._start(acts)
    emitted = {v.idx for rec in prog.records for V, _ in rec.values.values() for v in V if v is not None}
    emitted |= {a.idx for rec in prog.records for _, bins in rec.binaries.values() for a in bins}
    assert emitted <= {v.idx for v, _ in start}
    for v, val in start:  # fix everything: the LP that remains must be feasible, at the plan's cost
        prog._fix(v, val)
    sol = prog.solve(tolerances={"infeas_tol": 1e-7})
    assert sol.status == "optimal", sol.message
    assert abs(sol.objective - prog_cost(prog, acts)) < 1e-6


def test_stats_reads_as_a_dict_or_a_call():
    prog = compile_dyn(horizon=2)
    assert prog.stats == prog.stats() and set(prog.stats) == {"vars", "binaries", "rows", "nonzeros"}
    assert prog.stats["rows"] == prog.model.num_rows


def test_a_solver_switch_keeps_fixed_inputs_and_a_direct_objective():
    """Rebuilding on another backend (cbc -> highs) must not drop fix_inputs or an objective
    written on prog.model directly (both used to vanish silently)."""
    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(2, 6), torch.nn.ReLU(), torch.nn.Linear(6, 1)).double()
    x = np.array([0.3, -0.4])
    prog = nn2mip.compile(net, input_bounds=(-1, 1))
    prog.fix_inputs(x)
    prog.model.objective = mip.maximize(prog.outputs[0] + 0)
    a = prog.solve(solver="cbc")
    b = prog.solve(solver="highs")
    with torch.no_grad():
        want = float(net(torch.tensor(x)[None])[0, 0])
    assert a.status == b.status == "optimal"
    np.testing.assert_allclose([a.objective, b.objective], [want, want], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b.inputs, x, atol=1e-9)


def test_solver_options_survive_the_retightening_rebuild_and_keep_exactness():
    """``prog.solver_options`` is applied at every solve, so a ``set_initial`` rebuild (a new
    mip.Model) keeps it; the optimum and the torch forward pass are unchanged by it."""
    net = dyn_net(seed=3, hidden=6)
    goal = np.array([0.5, -0.5, 0.2])
    ref = compile_dyn(net, initial=np.zeros(N), horizon=2)
    ref.minimize_distance(goal)
    prog = compile_dyn(net, initial=np.zeros(N), horizon=2)
    prog.minimize_distance(goal)
    prog.solver_options = {"cuts": 0, "preprocess": 0, "cbc:heur": "off"}
    for y0 in (np.zeros(N), np.array([0.3, -0.2, 0.1])):
        ref.set_initial(y0)
        old = prog.model
        prog.set_initial(y0)
        assert prog.model is not old and prog.model.cuts == -1  # a fresh model: not set until the solve
        a, b = ref.solve(gap=0.0, time_limit=20), prog.solve(gap=0.0, time_limit=20)
        assert (prog.model.cuts, prog.model.preprocess) == (0, 0)
        assert a.status == b.status == "optimal"
        assert b.objective == pytest.approx(a.objective, abs=1e-6)
        np.testing.assert_allclose(b.states, torch_rollout(net, y0, b.actions), atol=1e-6)
    # per-call options go over the program's, for that solve
    prog.solve(solver_options={"cuts": 1})
    assert prog.model.cuts == 1 and prog.solver_options["cuts"] == 0
    with pytest.raises(Nn2mipError, match="unknown solver option 'cutz'"):
        prog.solve(solver_options={"cutz": 1})
