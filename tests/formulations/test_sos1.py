"""The formulations without big-M: ``"sos1"`` (SOS1 complementarity, CBC and Gurobi) and
``"gurobi-max"`` (Gurobi's max_ general constraint). Exact against torch with fixed inputs, the
same optimum as big-M over the input box, and clear refusals where a solver cannot take them."""

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import MissingBoundsError, SolverError
from nn2mip.formulations import FORMULATIONS, FormulationError, GurobiMax, Sos1, get_formulation

F64 = torch.float64
TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}
SOS_TOL = {"integer_tol": 1e-8, "infeas_tol": 1e-9}  # CBC with SOS sets: see nn2mip.formulations.sos1


def random_net(seed, sizes=(3, 8, 6, 1)):
    torch.manual_seed(seed)
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1]).to(F64).eval()


def forward(model, x):
    with torch.no_grad():
        return model(torch.as_tensor(np.atleast_2d(x), dtype=F64)).numpy()[0]


def optimum(model, formulation, sense, solver="cbc"):
    prog = nn2mip.compile(model, input_bounds=(-1, 1), formulation=formulation, solver=solver)
    prog.model.objective = sense * prog.outputs[0]
    sol = prog.solve(tolerances=TOL if formulation == "bigm" else SOS_TOL, gap=0.0)
    assert sol.status == "optimal", sol.message
    x = np.asarray(sol.inputs, float)
    assert abs(sol.outputs[0] - forward(model, x)[0]) <= 1e-6  # the optimiser is a real input
    return sol.objective, prog


def test_registered_by_name():
    assert FORMULATIONS["sos1"] is Sos1 and FORMULATIONS["gurobi-max"] is GurobiMax
    assert isinstance(get_formulation("SOS1"), Sos1)


@pytest.mark.parametrize("seed", range(3))
def test_sos1_is_exact_on_fixed_inputs(seed):
    model = random_net(seed)
    prog = nn2mip.compile(model, input_bounds=(-1, 1), formulation="sos1")
    big = nn2mip.compile(model, input_bounds=(-1, 1))
    assert prog.stats["binaries"] == 0 < big.stats["binaries"]  # no binaries: the SOS sets branch
    for x in np.random.default_rng(seed).uniform(-1, 1, (3, 3)):
        prog.fix_inputs(x)
        sol = prog.solve(tolerances=SOS_TOL)
        assert sol.status == "optimal", sol.message
        np.testing.assert_allclose(sol.outputs, forward(model, x), atol=1e-7)


@pytest.mark.parametrize("seed", range(10, 16))  # 12 and 13: where CBC went wrong at integer_tol 1e-9
@pytest.mark.parametrize("sense", [1, -1])
def test_sos1_optimum_equals_big_m(seed, sense):
    model = random_net(seed, (2, 6, 5, 1))
    a, _ = optimum(model, "bigm", sense)
    b, _ = optimum(model, "sos1", sense)
    assert abs(a - b) <= 1e-6 * (1 + abs(a)), (a, b)


def test_sos1_warm_start_and_horizon_program():
    model = random_net(7, (3, 6, 2))  # dynamics: state 2 + action 1 -> next state 2
    objs = {}
    for f in ("bigm", "sos1"):
        prog = nn2mip.compile(model, horizon=2, state_dim=2, action_dim=1, state_bounds=(-3, 3),
                              action_bounds=(-1, 1), initial=np.array([0.3, -0.2]), formulation=f)
        prog.model.objective = prog.states[-1][0]
        sol = prog.solve(tolerances=SOS_TOL, warm_start=np.zeros((2, 1)))
        assert sol.status == "optimal", sol.message
        objs[f] = sol.objective
    assert abs(objs["bigm"] - objs["sos1"]) <= 1e-6


def test_refused_where_the_solver_cannot_take_it(tmp_path):
    with pytest.raises(FormulationError, match="HiGHS does not have.*'bigm'"):
        nn2mip.compile(random_net(0), input_bounds=(-1, 1), formulation="sos1", solver="highs")
    prog = nn2mip.compile(random_net(0), input_bounds=(-1, 1), formulation="sos1")
    with pytest.raises(FormulationError, match="HiGHS"):
        prog.solve(solver="highs")
    # CBC's SOS branching returned wrong optima at integer_tol 1e-9, and 'infeasible' with an infinite bound
    with pytest.raises(SolverError, match="integer_tol=1e-09.*wrong optima"):
        prog.solve(tolerances=TOL)
    with pytest.raises(MissingBoundsError, match="solver='gurobi'"):
        nn2mip.compile(random_net(0), formulation="sos1")
    # MPS/LP files drop SOS sets, and an isolated solve travels as one
    with pytest.raises(FormulationError, match="drop"):
        prog.write(tmp_path / "m.mps")
    with pytest.raises(SolverError, match="isolate"):
        prog.solve(isolate=True)


def test_gurobi_max_needs_gurobi():
    with pytest.raises(FormulationError, match="addGenConstrMax.*'sos1'"):
        nn2mip.compile(random_net(0), input_bounds=(-1, 1), formulation="gurobi-max", solver="cbc")


# ---------------------------------------------------------------------------- on Gurobi
def _gurobi():
    pytest.importorskip("gurobipy", reason="the Gurobi paths need gurobipy (pip install gurobipy; an optional "
                                           "dependency, nn2mip[gurobi]), which is not installed here")
    from nn2mip.solvers import gurobi

    try:
        gurobi.env()
    except SolverError as exc:
        pytest.skip(f"gurobipy cannot start a licence: {exc}")


@pytest.mark.parametrize("formulation", ["sos1", "gurobi-max"])
def test_on_gurobi_exact_and_equal_to_big_m(formulation):
    _gurobi()
    for seed in range(10, 14):  # 12 and 13: where CBC's SOS branching went wrong
        model = random_net(seed, (2, 6, 5, 1))
        for sense in (1, -1):
            a, _ = optimum(model, "bigm", sense)
            b, _ = optimum(model, formulation, sense, solver="gurobi")
            assert abs(a - b) <= 1e-6 * (1 + abs(a)), (formulation, seed, a, b)
    model = random_net(1)
    prog = nn2mip.compile(model, input_bounds=(-1, 1), formulation=formulation, solver="gurobi")
    x = np.array([0.2, -0.7, 0.5])
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    np.testing.assert_allclose(sol.outputs, forward(model, x), atol=1e-6)
    with pytest.raises(FormulationError):
        prog.solve(solver="cbc" if formulation == "gurobi-max" else "highs")


@pytest.mark.parametrize("formulation", ["sos1", "gurobi-max"])
def test_on_gurobi_unbounded_units_are_emitted(formulation):
    _gurobi()
    model = random_net(0)
    prog = nn2mip.compile(model, formulation=formulation, solver="gurobi")  # no input bounds at all
    x = np.array([0.4, 0.1, -0.9])
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=TOL)
    assert sol.status == "optimal", sol.message
    np.testing.assert_allclose(sol.outputs, forward(model, x), atol=1e-6)


def small_cnn(seed):
    """conv 2x2 x2 - relu - max pool 2 (overlapping, stride 1) - dense 1 on a 1x4x4 input."""
    torch.manual_seed(seed)
    model = nn.Sequential(nn.Conv2d(1, 2, 2), nn.ReLU(), nn.MaxPool2d(2, stride=1), nn.Flatten(),
                          nn.Linear(2 * 2 * 2, 1)).to(F64).eval()
    return model, torch.export.export(model, (torch.zeros(1, 1, 4, 4, dtype=F64),))


def cnn_optimum(net, formulation, sense, solver="cbc"):
    model, ep = net
    prog = nn2mip.compile(ep, input_bounds=(-1, 1), formulation=formulation, solver=solver)
    prog.model.objective = sense * prog.outputs[0]
    sol = prog.solve(tolerances=TOL if formulation == "bigm" else SOS_TOL, gap=0.0)
    assert sol.status == "optimal", sol.message
    x = np.asarray(sol.inputs, float).reshape(1, 1, 4, 4)
    with torch.no_grad():
        ref = model(torch.as_tensor(x)).numpy()[0]
    assert abs(sol.outputs[0] - ref[0]) <= 1e-6  # the optimiser is a real input
    return sol.objective, prog


def _max_windows_without_binaries(prog) -> bool:
    names = [v.name for v in prog.model.vars if v.var_type == "B"]
    return not any("_z" in n for n in names)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sos1_max_pooling_is_exact_and_equals_big_m(seed):
    """Max pooling in the SOS1 encoding (y - x_j = s_j, SOS1 {s_j, lam_j}, sum lam = 1): no
    big-M binary for any window, and the optimum over the box equals big-M's."""
    net = small_cnn(seed)
    for sense in (1, -1):
        a, _ = cnn_optimum(net, "bigm", sense)
        b, prog = cnn_optimum(net, "sos1", sense)
        assert abs(a - b) <= 1e-6 * (1 + abs(a)), (seed, sense, a, b)
        assert _max_windows_without_binaries(prog)
    model, ep = net
    prog = nn2mip.compile(ep, input_bounds=(-1, 1), formulation="sos1")
    x = np.random.default_rng(seed).uniform(-1, 1, 16)
    prog.fix_inputs(x)
    sol = prog.solve(tolerances=SOS_TOL)
    with torch.no_grad():
        ref = model(torch.as_tensor(x.reshape(1, 1, 4, 4))).numpy()[0]
    np.testing.assert_allclose(sol.outputs, ref, atol=1e-6)


@pytest.mark.parametrize("formulation", ["sos1", "gurobi-max"])
def test_on_gurobi_max_pooling_equals_big_m(formulation):
    _gurobi()
    for seed in (0, 1):
        net = small_cnn(seed)
        for sense in (1, -1):
            a, _ = cnn_optimum(net, "bigm", sense)
            b, prog = cnn_optimum(net, formulation, sense, solver="gurobi")
            assert abs(a - b) <= 1e-6 * (1 + abs(a)), (formulation, seed, sense, a, b)
            assert _max_windows_without_binaries(prog)
