"""The ideal formulation: separation against brute force over all subsets, validity at integer
points, optima equal to big-M's, exactness against torch, and a root LP bound no weaker."""

import itertools

import mip
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import nn2mip
from nn2mip.formulations.ideal import ReluUnits, cut_row, oriented_bounds, separate
from nn2mip.models.mlp import DynamicsMLP

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


def one_unit(w, b):
    """A ReluUnits of one unit over columns 0..n-1 (inputs), n (y) and n+1 (z)."""
    n = len(w)
    return ReluUnits(y=np.array([n]), z=np.array([n + 1]), b=np.array([b], float),
                     starts=np.array([0, n]), cols=np.arange(n), w=np.asarray(w, float))


def rhs_of_subset(w, b, lo, hi, x, z, subset):
    L, U = oriented_bounds(w, lo, hi)
    inside = np.zeros(len(w), bool)
    inside[list(subset)] = True
    return float(np.sum(w[inside] * (x[inside] - L[inside] * (1 - z))) + (b + np.sum(w[~inside] * U[~inside])) * z)


def random_unit(rng, n):
    w = rng.normal(size=n) * rng.choice([0.1, 1, 5])
    w[rng.random(n) < 0.2] *= -1
    lo = rng.uniform(-2, 0.5, n)
    hi = lo + rng.uniform(0.01, 3, n)
    return w, float(rng.normal()), lo, hi


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(1, 7))
def test_separation_finds_the_most_violated_inequality(seed, n):
    rng = np.random.default_rng(seed)
    w, b, lo, hi = random_unit(rng, n)
    x = rng.uniform(lo, hi)
    z = float(rng.uniform())
    y = float(rng.uniform(0, 3))
    point = np.concatenate([x, [y, z]])
    box_lo, box_hi = np.concatenate([lo, [0, 0]]), np.concatenate([hi, [10, 1]])
    viol, in_I = separate(one_unit(w, b), point, box_lo, box_hi)
    best = min(rhs_of_subset(w, b, lo, hi, x, z, s) for r in range(n + 1) for s in itertools.combinations(range(n), r))
    assert viol[0] == pytest.approx(y - best, abs=1e-9)
    # the row it writes is that inequality: its slack at the point is minus the violation
    cols, coefs, rhs = cut_row(one_unit(w, b), 0, in_I, box_lo, box_hi)
    assert float(coefs @ point[cols]) - rhs == pytest.approx(viol[0], abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(1, 6))
def test_every_inequality_holds_at_every_integer_feasible_point(seed, n):
    rng = np.random.default_rng(seed)
    w, b, lo, hi = random_unit(rng, n)
    corners = rng.random((20, n)) < 0.5
    xs = np.concatenate([rng.uniform(lo, hi, (20, n)), np.where(corners, lo, hi)])
    for x in xs:
        pre = float(w @ x + b)
        # big-M's integer points: z = 1 with y = pre >= 0, z = 0 with y = 0 and pre <= 0 (both at pre = 0)
        for z in [1.0] * (pre >= 0) + [0.0] * (pre <= 0):
            y = max(pre, 0.0)
            for r in range(n + 1):
                for s in itertools.combinations(range(n), r):
                    assert y <= rhs_of_subset(w, b, lo, hi, x, z, s) + 1e-9


def random_mlp(seed, widths):
    torch.manual_seed(seed)
    layers = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers).double()


def maximise(prog, c):
    prog.model.objective = mip.maximize(mip.xsum(float(ci) * o for ci, o in zip(c, prog.outputs)))


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), width=st.integers(2, 10), depth=st.integers(1, 2), outs=st.integers(1, 2))
def test_ideal_optimum_equals_big_m(seed, width, depth, outs):
    net = random_mlp(seed, [3] + [width] * depth + [outs])
    c = np.random.default_rng(seed).normal(size=outs)
    objs = []
    for f in ("bigm", "ideal"):
        prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation=f)
        maximise(prog, c)
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        objs.append(sol.objective)
        # the optimum's outputs are what torch computes at its inputs
        with torch.no_grad():
            want = net(torch.tensor(sol.inputs)).numpy()
        np.testing.assert_allclose(sol.outputs, want, rtol=1e-6, atol=1e-6)
    assert objs[1] == pytest.approx(objs[0], rel=1e-6, abs=1e-6)


def test_ideal_cuts_tighten_the_root_lp_bound():
    """Maximisation: the LP bound with the cuts is <= big-M's, and strictly below it somewhere."""
    gains = []
    for seed in range(4):
        net = random_mlp(seed, [4, 16, 16, 1])
        bigm = nn2mip.compile(net, input_bounds=(-1, 1))
        maximise(bigm, [1.0])
        assert bigm.model.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
        lp_bigm = bigm.model.objective_value
        ideal = nn2mip.compile(net, input_bounds=(-1, 1), formulation="ideal")
        maximise(ideal, [1.0])
        report = ideal.strengthen()
        assert report.bounds[0] == pytest.approx(lp_bigm, abs=1e-7)  # the same model before cuts
        assert report.root_bound <= lp_bigm + 1e-7
        assert report.cuts > 0 and 0 < report.kept <= report.cuts
        # the cuts left after pruning the slack ones still give that bound
        assert ideal.model.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
        assert ideal.model.objective_value == pytest.approx(report.root_bound, abs=1e-6)
        assert ideal.model.num_rows == bigm.model.num_rows + report.kept
        gains.append(lp_bigm - report.root_bound)
    assert max(gains) > 1e-3


def test_big_m_adds_nothing_and_keeps_no_rows():
    net = random_mlp(0, [3, 8, 1])
    prog = nn2mip.compile(net, input_bounds=(-1, 1))
    maximise(prog, [1.0])
    rows = prog.model.num_rows
    assert prog.strengthen() is None and prog.model.num_rows == rows
    assert prog.record.affine == {}
    prog.solve()
    assert prog.model.num_rows == rows and prog.cut_report is None


def test_fixed_inputs_stay_exact_with_cuts():
    net = random_mlp(5, [4, 24, 24, 3])
    rng = np.random.default_rng(0)
    prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation="ideal")
    maximise(prog, rng.normal(size=3))
    for _ in range(3):  # the cuts of one solve are dropped before the next, whose box differs
        x = rng.uniform(-1, 1, 4)
        prog.fix_inputs(x)
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        with torch.no_grad():
            want = net(torch.tensor(x)).numpy()
        np.testing.assert_allclose(sol.outputs, want, rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------ horizon-unrolled dynamics MLP
N, M, H = 3, 2, 3


@pytest.fixture(scope="module")
def dynamics():
    torch.manual_seed(1)
    return DynamicsMLP(obs_dim=N, action_dim=M, hidden=(12, 12), history=1, residual=True).double()


def plan(dyn, formulation, y0, goal, retighten_from=None):
    prog = nn2mip.compile(dyn, horizon=H, state_dim=N, action_dim=M, state_bounds=(-3, 3), action_bounds=(-1, 1),
                          formulation=formulation)
    prog.minimize_distance(goal, norm="l1")
    if retighten_from is not None:  # the cheap path: bounds fixed without a rebuild
        prog.set_initial(retighten_from, retighten=False)
        prog.solve(gap=0, tolerances=TOL)
    prog.set_initial(y0, retighten=retighten_from is None)
    return prog, prog.solve(gap=0, tolerances=TOL)


def rollout(dyn, y0, actions):
    ys = [np.asarray(y0, float)]
    with torch.no_grad():
        for a in actions:
            ys.append(dyn(torch.tensor(np.concatenate([ys[-1], a]))).numpy())
    return np.stack(ys)


@pytest.mark.parametrize("cheap", [False, True])
def test_horizon_plan_optimum_equals_big_m_and_matches_torch(dynamics, cheap):
    rng = np.random.default_rng(3)
    y0, goal = rng.uniform(-0.5, 0.5, N), rng.uniform(-1, 1, N)
    other = rng.uniform(-0.5, 0.5, N) if cheap else None
    (_, ref), (prog, sol) = plan(dynamics, "bigm", y0, goal, other), plan(dynamics, "ideal", y0, goal, other)
    assert ref.status == sol.status == "optimal"
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-6)
    assert sum(prog.binaries_per_step) > 0 and prog.cut_report.cuts > 0
    np.testing.assert_allclose(sol.states, rollout(dynamics, y0, sol.actions), rtol=1e-6, atol=1e-6)


def test_ideal_program_rebuilds_on_another_solver(dynamics):
    prog = nn2mip.compile(dynamics, horizon=2, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=np.zeros(N), formulation="ideal")
    prog.minimize_distance(np.ones(N), norm="l1")
    cbc = prog.solve(gap=0, tolerances=TOL)
    highs = prog.solve(solver="highs", gap=0)
    assert cbc.status == highs.status == "optimal"
    assert highs.objective == pytest.approx(cbc.objective, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_conv_net_with_max_pooling_optimum_in_every_formulation(seed):
    """Maximise an output of a tiny CNN (conv - relu - maxpool - conv - maxpool - linear) over a
    box: big-M and ideal on CBC and big-M on HiGHS agree, the optimal input reproduces the optimum
    in torch, and no sample of the box beats it."""
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Conv2d(1, 2, 2), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(2, 1, 1), nn.MaxPool2d((2, 1)),
                        nn.Flatten(), nn.Linear(1, 2)).double().eval()
    ep = torch.export.export(net, (torch.zeros(1, 1, 5, 4, dtype=torch.float64),))
    optima = {}
    for form, solver in (("bigm", "cbc"), ("ideal", "cbc"), ("bigm", "highs")):
        prog = nn2mip.compile(ep, input_bounds=(-0.5, 0.5), formulation=form, solver=solver)
        assert prog.stats["binaries"] > 0 and prog.record.maxes  # max pooling binaries
        prog.model.objective = mip.maximize(prog.outputs[0] + 0)
        sol = prog.solve(tolerances={"integer_tol": 1e-9, "infeas_tol": 1e-9}, gap=0.0)
        assert sol.status == "optimal", sol.message
        optima[(form, solver)] = sol.objective
        with torch.no_grad():
            at = net(torch.tensor(np.asarray(sol.inputs).reshape(1, 1, 5, 4))).numpy().ravel()[0]
        assert at == pytest.approx(sol.objective, abs=1e-6)
    assert max(optima.values()) - min(optima.values()) <= 1e-6, optima
    X = np.random.default_rng(seed).uniform(-0.5, 0.5, (20000, 1, 5, 4))
    X[:1000] = np.sign(X[:1000]) * 0.5  # the box's corners too
    with torch.no_grad():
        best = net(torch.tensor(X)).numpy()[:, 0].max()
    assert best <= optima[("bigm", "cbc")] + 1e-7
