"""Bounds through time with symbolic forms (the default): sound on sampled rollouts, never
looser than the interval-only per-step bounds, fewer binaries where the wrapping effect bites,
and the compiled program still reproduces torch rollouts exactly."""

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.ir import Graph
from nn2mip.passes import IntervalBounds, LpBounds, StableRelu, SymbolicBounds, step_passes
from nn2mip.sparsify import FixedGate as Gate  # per-unit kinds, as the sparsifier makes

TOL = 1e-9
SOLVE_TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}




def mixed_net(seed, widths):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    layers = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2:
            layers.append(Gate(rng.choice(3, size=widths[i + 1], p=[0.6, 0.25, 0.15])))
    return nn.Sequential(*layers).double()


class Residual(nn.Module):
    """y_{t+1} = y_t + 0.5 f(window), lowered with a skip edge from the input."""

    def __init__(self, n, m, h, seed):
        super().__init__()
        self.n, self.h = n, h
        self.f = mixed_net(seed, [h * (n + m), 16, 16, n])

    def forward(self, x):
        return x[..., (self.h - 1) * self.n:self.h * self.n] + 0.5 * self.f(x)

    def nn2mip_lower(self, **_):
        from nn2mip.frontends import torch_sequential

        g = torch_sequential.lower(self.f)
        out = g.outputs[0]
        for p in g.parents(out):
            g.nx.edges[p, out]["W"] = 0.5 * g.nx.edges[p, out]["W"]
        g.node(out)["bias"] = 0.5 * g.node(out)["bias"]
        sel = np.zeros((self.n, g.node("x")["size"]))
        sel[:, (self.h - 1) * self.n:self.h * self.n] = np.eye(self.n)
        if g.nx.has_edge("x", out):
            g.nx.edges["x", out]["W"] = g.nx.edges["x", out]["W"] + sel
        else:
            g.nx.add_edge("x", out, W=sel)
        return g


def rotation_graph(c=1.5):
    """y' = R(45 deg) y + 0.1 u + 0.01 relu(y_0 + c): a box wraps by sqrt(2) per step."""
    R = np.array([[1.0, -1.0], [1.0, 1.0]]) / np.sqrt(2)
    g = Graph("rot")
    g.add_input("x", 4)
    W = np.zeros((3, 4))
    W[:2, :2], W[:2, 2:] = R, 0.1 * np.eye(2)
    W[2, 0] = 1.0
    g.add_affine("h", {"x": W}, [0.0, 0.0, c])
    g.add_activation("a", "h", [1, 1, 0])
    g.add_affine("out", {"a": [[1.0, 0.0, 0.01], [0.0, 1.0, 0.0]]})
    g.set_outputs(["out"])
    return g


def windows(prog, s_hist, a_hist, acts):
    h = prog.h
    S, A = list(s_hist), list(a_hist) + list(acts)
    xs = []
    for t in range(prog.H):
        x = np.concatenate(S[t:t + h] + A[t:t + h])
        xs.append(x)
        S.append(prog.base.evaluate(x))
    return xs, np.stack(S[h - 1:])


def assert_rollouts_inside(prog, sample_initial, n_samples=200, seed=0):
    """Sampled action sequences (and initial windows): every node value of every step inside
    that step's bounds, every state inside the per-step state bounds, for all rollouts that
    respect the state box (the MIP's feasible set)."""
    rng = np.random.default_rng(seed)
    lo, hi = prog.state_bounds_per_step
    checked = 0
    for k in range(n_samples):
        s_hist, a_hist = sample_initial(rng)
        acts = rng.uniform(prog.alo, prog.ahi, (prog.H, prog.m))
        if k % 4 == 0:  # corners: where linear relaxations are tight
            acts = np.where(rng.random(acts.shape) < 0.5, prog.alo, prog.ahi)
        xs, states = windows(prog, s_hist, a_hist, acts)
        if np.any(states < prog.slo) or np.any(states > prog.shi):
            continue  # leaves the state box: not a feasible plan
        checked += 1
        assert np.all(states >= lo - TOL) and np.all(states <= hi + TOL)
        for t, x in enumerate(xs):
            g = prog.graphs[t]
            vals = g.evaluate_all(x)
            for n in g.topo():
                d, v = g.node(n), vals[n][0]
                assert np.all(v >= d["lb"] - TOL * (1 + np.abs(v))), (t, n)
                assert np.all(v <= d["ub"] + TOL * (1 + np.abs(v))), (t, n)
    assert checked >= n_samples // 4, f"only {checked} sampled rollouts stayed in the state box"


CASES = [("mlp", 1), ("mlp", 2), ("residual", 1), ("residual", 2)]


def make(kind, h, n=3, m=2, seed=0):
    if kind == "mlp":
        return mixed_net(seed + h, [h * (n + m), 16, 16, n])
    return Residual(n, m, h, seed + h).double()


@pytest.mark.parametrize("kind,h", CASES)
@pytest.mark.parametrize("fixed", [True, False])
def test_sampled_rollouts_inside_symbolic_bounds(kind, h, fixed):
    n, m, H = 3, 2, 6
    dyn = make(kind, h, n, m)
    rng = np.random.default_rng(1)
    s0, a0 = rng.uniform(-0.5, 0.5, (h, n)), rng.uniform(-1, 1, (h - 1, m))
    prog = nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=h, state_bounds=(-3, 3),
                          action_bounds=(-1, 1), initial=(s0, a0) if fixed else None)
    if fixed:
        assert_rollouts_inside(prog, lambda r: (s0, a0))
    else:  # the initial window is free in its box: its entries are free variables of the forms
        assert_rollouts_inside(prog, lambda r: (r.uniform(-0.5, 0.5, (h, n)), r.uniform(-1, 1, (h - 1, m))))


@pytest.mark.parametrize("kind,h", CASES)
def test_never_looser_than_interval_bounds_through_time(kind, h):
    n, m, H = 3, 2, 8
    dyn = make(kind, h, n, m, seed=3)
    rng = np.random.default_rng(2)
    init = (rng.uniform(-0.5, 0.5, (h, n)), rng.uniform(-1, 1, (h - 1, m)))
    kw = dict(horizon=H, state_dim=n, action_dim=m, history=h, state_bounds=(-3, 3), action_bounds=(-1, 1),
              initial=init)
    old = nn2mip.compile(dyn, step_passes=step_passes(symbolic=False), **kw)
    new = nn2mip.compile(dyn, **kw)
    naive = nn2mip.compile(dyn, passes=None, **kw)
    (olo, ohi), (nlo, nhi) = old.state_bounds_per_step, new.state_bounds_per_step
    assert np.all(nlo >= olo) and np.all(nhi <= ohi)
    assert all(b1 <= b0 for b0, b1 in zip(old.binaries_per_step, new.binaries_per_step))
    assert new.stats["binaries"] <= old.stats["binaries"] <= naive.stats["binaries"]
    # the naive build keeps its static boxes
    slo, shi = naive.state_bounds_per_step
    assert np.all(slo[1:] == -3) and np.all(shi[1:] == 3)


def test_forms_beat_the_wrapping_effect():
    g = rotation_graph()
    y0 = np.array([0.3, -0.2])
    kw = dict(horizon=10, state_dim=2, action_dim=2, state_bounds=(-100, 100), action_bounds=(-1, 1), initial=y0)
    old = nn2mip.compile(g, step_passes=step_passes(symbolic=False), **kw)
    new = nn2mip.compile(g, **kw)
    assert sum(old.binaries_per_step) >= 4, old.binaries_per_step  # intervals wrap: late steps unstable
    assert sum(new.binaries_per_step) == 0, new.binaries_per_step  # forms: y_t stays within 1.3 of 0
    w_old = np.subtract(*old.state_bounds_per_step[::-1])[-1]
    w_new = np.subtract(*new.state_bounds_per_step[::-1])[-1]
    assert np.all(w_new < w_old / 5)
    assert_rollouts_inside(new, lambda r: (y0[None], np.zeros((0, 2))))


def test_set_initial_retightens_to_the_compiled_with_initial_bounds():
    n, m, H = 3, 2, 5
    dyn = make("residual", 1, n, m, seed=7)
    kw = dict(horizon=H, state_dim=n, action_dim=m, state_bounds=(-3, 3), action_bounds=(-1, 1))
    y0 = np.array([0.2, -0.3, 0.1])
    prog = nn2mip.compile(dyn, **kw)
    free_bins = prog.stats["binaries"]
    prog.set_initial(y0)
    ref = nn2mip.compile(dyn, initial=y0, **kw)
    assert prog.stats["binaries"] == ref.stats["binaries"] <= free_bins
    for a, b in zip(prog.state_bounds_per_step, ref.state_bounds_per_step):
        np.testing.assert_array_equal(a, b)


def test_user_step_passes_get_the_forms_and_only_tighten():
    n, m, H = 3, 2, 5
    dyn = make("mlp", 1, n, m, seed=9)
    y0 = np.array([0.1, 0.4, -0.2])
    kw = dict(horizon=H, state_dim=n, action_dim=m, state_bounds=(-3, 3), action_bounds=(-1, 1), initial=y0)
    new = nn2mip.compile(dyn, **kw)
    lp = nn2mip.compile(dyn, step_passes=[IntervalBounds(reset=True), SymbolicBounds(), LpBounds(), StableRelu()],
                        **kw)
    (a, b), (c, d) = new.state_bounds_per_step, lp.state_bounds_per_step
    assert np.all(c >= a - 1e-6) and np.all(d <= b + 1e-6)
    assert lp.stats["binaries"] <= new.stats["binaries"]
    assert_rollouts_inside(lp, lambda r: (y0[None], np.zeros((0, m))), n_samples=100)



def test_the_default_per_step_pipeline_is_step_passes():
    """compile's default per-step pipeline is nn2mip.passes.step_passes(), and giving it by
    name builds the same bounds and binaries (to a fixpoint, which it already is)."""
    n, m, H = 3, 2, 4
    dyn = make("mlp", 1, n, m, seed=4)
    kw = dict(horizon=H, state_dim=n, action_dim=m, state_bounds=(-3, 3), action_bounds=(-1, 1),
              initial=np.array([0.3, -0.1, 0.2]))
    default = nn2mip.compile(dyn, **kw)
    named = nn2mip.compile(dyn, step_passes=step_passes(), **kw)
    assert [type(p) for p in step_passes()] == [IntervalBounds, SymbolicBounds, StableRelu]
    assert default.step_passes is None and named.binaries_per_step == default.binaries_per_step
    for a, b in zip(named.state_bounds_per_step, default.state_bounds_per_step):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)

def _fix_actions(acts):
    def builder(prog):
        for v, a in zip(prog.actions.ravel(), np.asarray(acts).ravel()):
            prog.model.add_constr(v == float(a))
    return builder


@pytest.mark.parametrize("kind,h", [("mlp", 2), ("residual", 1)])
def test_compiled_program_matches_torch_rollouts(kind, h):
    n, m, H = 3, 2, 6
    dyn = make(kind, h, n, m, seed=11)
    rng = np.random.default_rng(h)
    s0, a0 = rng.uniform(-0.5, 0.5, (h, n)), rng.uniform(-1, 1, (h - 1, m))
    for trial in range(2):
        acts = rng.uniform(-1, 1, (H, m))
        prog = nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=h, state_bounds=(-50, 50),
                              action_bounds=(-1, 1), initial=(s0, a0))
        assert prog.stats["binaries"] > 0
        prog.add_constraint_builder(_fix_actions(acts))
        sol = prog.solve(tolerances=SOLVE_TOL)
        assert sol.status == "optimal", sol.message
        S, A = list(s0), list(a0) + list(acts)
        with torch.no_grad():
            for t in range(H):
                S.append(dyn(torch.tensor(np.concatenate(S[t:t + h] + A[t:t + h]))).numpy())
        want = np.stack(S[h - 1:])
        err = np.abs(sol.states - want) / np.maximum(1.0, np.abs(want))
        assert err.max() <= 1e-6, (trial, err.max())


def test_tight_step0_action_box_and_discrete_actions_stay_sound():
    """The push planner's ``action_bounds_at`` box at t=0 and CartPole's discrete actions: the
    free variables' box follows them, and sampled plans inside them stay inside the bounds."""
    n, m, H = 3, 2, 5
    dyn = make("residual", 1, n, m, seed=13)
    y0 = np.array([0.3, 0.0, -0.4])
    kw = dict(horizon=H, state_dim=n, action_dim=m, state_bounds=(-3, 3), action_bounds=(-1, 1))
    prog = nn2mip.compile(dyn, **kw)
    box = (np.array([0.2, -0.1]), np.array([0.4, 0.1]))
    prog.action_bounds_at = {0: box}
    prog.set_initial(y0)
    wide = nn2mip.compile(dyn, initial=y0, **kw)
    assert np.all(np.subtract(*prog.state_bounds_per_step[::-1])[1] < np.subtract(*wide.state_bounds_per_step[::-1])[1])
    rng = np.random.default_rng(4)
    lo, hi = prog.state_bounds_per_step
    for _ in range(200):
        acts = rng.uniform(-1, 1, (H, m))
        acts[0] = rng.uniform(*box)
        xs, states = windows(prog, y0[None], np.zeros((0, m)), acts)
        if np.any(np.abs(states) > 3):
            continue
        assert np.all(states >= lo - TOL) and np.all(states <= hi + TOL)
    disc = nn2mip.compile(dyn, action_values=[-1.0, 0.0, 1.0], initial=y0, **kw)
    assert_rollouts_inside(disc, lambda r: (y0[None], np.zeros((0, m))), n_samples=100)
    lo, hi = disc.state_bounds_per_step
    for _ in range(100):  # the discrete plans themselves
        acts = rng.choice([-1.0, 0.0, 1.0], size=(H, m))
        _, states = windows(disc, y0[None], np.zeros((0, m)), acts)
        if np.all(np.abs(states) <= 3):
            assert np.all(states >= lo - TOL) and np.all(states <= hi + TOL)
