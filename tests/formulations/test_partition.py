"""The partition-based formulation: parts and their bounds, validity at integer points, optima
equal to big-M's (solved independently on HiGHS), exactness against torch at fixed inputs, warm
starts, horizons, and a root LP bound never weaker than big-M's (and strictly tighter somewhere)."""

import mip
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import nn2mip
from nn2mip.errors import Nn2mipError
from nn2mip.formulations import FORMULATIONS, Partition, get_formulation
from nn2mip.formulations.partition import part_bounds, part_units, split
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.solvers.cbc import _quiet_stdout

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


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


def lp_bound(prog):
    with _quiet_stdout():
        assert prog.model.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
    return prog.model.objective_value


def test_registered_and_options():
    assert "partition" in FORMULATIONS
    f = get_formulation("partition")
    assert isinstance(f, Partition) and f.n == 2 and f.strategy == "sorted"
    assert repr(Partition(n=3, strategy="random", seed=4)) == "Partition(n=3, strategy='random', seed=4)"
    with pytest.raises(Nn2mipError, match=r"whole number of parts >= 1"):
        Partition(n=0)
    with pytest.raises(Nn2mipError, match=r"unknown partition strategy 'even'; choose one of sorted, random"):
        Partition(strategy="even")


def test_split_is_equal_size_and_covers_every_input():
    w = np.array([3.0, -1.0, 0.5, 2.0, -4.0])
    parts = split(w, 2)
    assert [p.tolist() for p in parts] == [[4, 1, 2], [3, 0]]  # sorted by weight, then halved
    rnd = split(w, 3, "random", np.random.default_rng(0))
    assert sorted(np.concatenate(rnd).tolist()) == list(range(5)) and sorted(map(len, rnd)) == [1, 2, 2]
    assert len(split(w, 9)) == 5  # never more parts than inputs
    assert part_bounds(np.array([2.0, -1.0]), np.array([-1.0, 0.0]), np.array([1.0, 3.0])) == (-5.0, 2.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), n_in=st.integers(1, 7), n_parts=st.integers(1, 4))
def test_every_integer_feasible_point_satisfies_the_rows(seed, n_in, n_parts):
    """At any x in the box with the binary at the ReLU's phase, p_n = a * v_n satisfies every row."""
    rng = np.random.default_rng(seed)
    w, b = rng.normal(size=n_in), float(rng.normal())
    lo = rng.uniform(-2, 0.5, n_in)
    hi = lo + rng.uniform(0.01, 3, n_in)
    parts = split(w, n_parts)
    for x in rng.uniform(lo, hi, (30, n_in)):
        pre = float(w @ x + b)
        for a in [1.0] * (pre >= 0) + [0.0] * (pre <= 0):
            total = 0.0
            for S in parts:
                lo_s, hi_s = part_bounds(w[S], lo[S], hi[S])
                v = float(w[S] @ x[S])
                p = a * v
                total += p
                assert a * lo_s - 1e-9 <= p <= a * hi_s + 1e-9
                assert (1 - a) * lo_s - 1e-9 <= v - p <= (1 - a) * hi_s + 1e-9
            assert total + b * a == pytest.approx(max(pre, 0.0), abs=1e-9)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), width=st.integers(2, 10), depth=st.integers(1, 2), outs=st.integers(1, 2),
       n_parts=st.integers(1, 4), strategy=st.sampled_from(["sorted", "random"]))
def test_partition_optimum_equals_big_m_on_highs(seed, width, depth, outs, n_parts, strategy):
    net = random_mlp(seed, [3] + [width] * depth + [outs])
    c = np.random.default_rng(seed).normal(size=outs)
    ref = nn2mip.compile(net, input_bounds=(-1, 1), solver="highs")
    maximise(ref, c)
    want = ref.solve(gap=0)
    prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation=Partition(n=n_parts, strategy=strategy, seed=seed))
    maximise(prog, c)
    sol = prog.solve(gap=0, tolerances=TOL)
    assert want.status == sol.status == "optimal", (want.message, sol.message)
    assert sol.objective == pytest.approx(want.objective, rel=1e-6, abs=1e-6)
    with torch.no_grad():
        out = net(torch.tensor(sol.inputs)).numpy()
    np.testing.assert_allclose(sol.outputs, out, rtol=1e-6, atol=1e-6)


def test_fixed_inputs_give_the_torch_outputs():
    net = random_mlp(5, [4, 24, 24, 3])
    rng = np.random.default_rng(0)
    prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation=Partition(n=3))
    maximise(prog, rng.normal(size=3))
    for _ in range(4):
        x = rng.uniform(-1, 1, 4)
        prog.fix_inputs(x)
        sol = prog.solve(gap=0, tolerances=TOL)
        assert sol.status == "optimal", sol.message
        with torch.no_grad():
            want = net(torch.tensor(x)).numpy()
        np.testing.assert_allclose(sol.outputs, want, rtol=1e-6, atol=1e-6)


def test_rows_and_variables_written_per_part():
    net = random_mlp(2, [3, 6, 6, 1])
    bigm = nn2mip.compile(net, input_bounds=(-1, 1))
    prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation=Partition(n=2))
    units = part_units(prog.graph, prog.record)
    assert units, "the second layer has unstable units"
    parts = sum(len(split(u.w, 2)) for u in units)
    assert prog.stats["binaries"] == bigm.stats["binaries"]  # one binary per unit, big-M's
    assert prog.stats["vars"] == bigm.stats["vars"] + parts
    assert prog.stats["rows"] == bigm.stats["rows"] + 4 * parts + len(units)
    assert len(prog.record.extra["partition"]) == parts
    assert bigm.record.extra == {}


def test_root_lp_bound_is_never_weaker_than_big_m():
    """Maximisation: the relaxation's bound is <= big-M's on every net, strictly below on some,
    and more parts never loosen it (n = fan-in is each unit's convex hull over its box)."""
    gains = []
    for seed in range(4):
        net = random_mlp(seed, [4, 16, 16, 1])
        bounds = []
        for f in ["bigm", Partition(n=1), Partition(n=2), Partition(n=4), Partition(n=16)]:
            prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation=f)
            maximise(prog, [1.0])
            bounds.append(lp_bound(prog))
        assert bounds[1] == pytest.approx(bounds[0], abs=1e-7)  # n = 1 adds interval big-M: no gain
        assert bounds[2] <= bounds[0] + 1e-7
        assert bounds[4] <= bounds[3] + 1e-7 <= bounds[2] + 2e-7
        gains.append(bounds[0] - bounds[2])
    assert max(gains) > 1e-3


def test_warm_start_completes_the_parts():
    net = random_mlp(1, [3, 10, 10, 1])
    prog = nn2mip.compile(net, input_bounds=(-1, 1), formulation="partition")
    maximise(prog, [1.0])
    x = np.array([0.2, -0.4, 0.7])
    start = prog._start(x)
    pairs = {v.idx: (v, val) for v, val in start}
    prog.formulation.complete_start(prog._emit_records(), pairs)
    assert all(p.idx in pairs for p, *_ in prog.record.extra["partition"])
    # the completed start satisfies every row of the model (a feasible MIP start)
    vals = np.zeros(prog.model.num_cols)
    for idx, (_, val) in pairs.items():
        vals[idx] = val
    assert len(pairs) == prog.model.num_cols
    for c in prog.model.constrs:
        e = c.expr
        lhs = sum(coef * vals[v.idx] for v, coef in e.expr.items()) + e.const
        if e.sense == "<":
            assert lhs <= 1e-7, c.name
        elif e.sense == ">":
            assert lhs >= -1e-7, c.name
        else:
            assert abs(lhs) <= 1e-7, c.name
    sol = prog.solve(gap=0, warm_start=x, tolerances=TOL)
    assert sol.status == "optimal"


# ------------------------------------------------------------ horizon-unrolled dynamics MLP
N, M, H = 3, 2, 3


@pytest.fixture(scope="module")
def dynamics():
    torch.manual_seed(1)
    return DynamicsMLP(obs_dim=N, action_dim=M, hidden=(12, 12), history=1, residual=True).double()


def rollout(dyn, y0, actions):
    ys = [np.asarray(y0, float)]
    with torch.no_grad():
        for a in actions:
            ys.append(dyn(torch.tensor(np.concatenate([ys[-1], a]))).numpy())
    return np.stack(ys)


@pytest.mark.parametrize("cheap", [False, True])
def test_horizon_plan_optimum_equals_big_m_and_matches_torch(dynamics, cheap):
    rng = np.random.default_rng(3)
    y0, goal, other = rng.uniform(-0.5, 0.5, N), rng.uniform(-1, 1, N), rng.uniform(-0.5, 0.5, N)
    sols = []
    for f in ("bigm", "partition"):
        prog = nn2mip.compile(dynamics, horizon=H, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                              action_bounds=(-1, 1), formulation=f)
        prog.minimize_distance(goal, norm="l1")
        if cheap:  # fixed without a rebuild: the parts' box is the one built, still sound
            prog.set_initial(other, retighten=False)
            prog.solve(gap=0, tolerances=TOL)
            prog.set_initial(y0, retighten=False)
        else:
            prog.set_initial(y0)
        sols.append(prog.solve(gap=0, tolerances=TOL, solver="highs" if f == "bigm" else None))
        if f == "partition":
            assert sum(len(r.extra["partition"]) for r in prog.records) > 0
    ref, sol = sols
    assert ref.status == sol.status == "optimal"
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(sol.states, rollout(dynamics, y0, sol.actions), rtol=1e-6, atol=1e-6)


def test_partition_program_rebuilds_on_another_solver_and_writes(dynamics, tmp_path):
    prog = nn2mip.compile(dynamics, horizon=2, state_dim=N, action_dim=M, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=np.zeros(N), formulation="partition")
    prog.minimize_distance(np.ones(N), norm="l1")
    cbc = prog.solve(gap=0, tolerances=TOL, warm_start=np.zeros((2, M)))
    rows = prog.model.num_rows
    highs = prog.solve(solver="highs", gap=0)
    assert cbc.status == highs.status == "optimal"
    assert highs.objective == pytest.approx(cbc.objective, rel=1e-6, abs=1e-6)
    assert prog.model.num_rows == rows  # the rebuild writes the parts again
    path = prog.write(tmp_path / "plan.lp")
    assert "_psum" in path.read_text()
