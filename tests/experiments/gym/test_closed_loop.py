"""examples/gym_closed_loop.py and its helpers: weighted coordinates are exact (torch and MIP),
returns are the RL returns, and a tiny CartPole run writes sane results and resumes."""

import json

import numpy as np
import pytest
import torch

import nn2mip
from nn2mip.experiments.gym import cases as gym_cases
from nn2mip.experiments.gym import closed_loop as gym_closed_loop
from nn2mip.experiments.gym.weights import (
    GYM_COST_WEIGHTS,
    WeightedTask,
    episode_return,
    weighted_dynamics,
    weighted_meta,
)
from nn2mip.models.mlp import DynamicsMLP


def _model(history=2, seed=0):
    torch.manual_seed(seed)
    m = DynamicsMLP(4, 1, hidden=(12, 12), history=history).double()
    rng = np.random.default_rng(seed)
    m.set_normalization(rng.normal(size=m.in_dim), rng.uniform(0.5, 2, m.in_dim), rng.normal(size=4),
                        rng.uniform(0.1, 1, 4))
    return m.eval()


def solve_with_fixed_actions(prog, model, s0, acts):
    """Solve ``prog`` with its actions fixed to ``acts``; its states must equal the torch rollout."""
    def fix(p):
        for v, x in zip(p.actions.ravel(), acts.ravel()):
            p.model.add_constr(v == float(x))
    prog.add_constraint_builder(fix)
    sol = prog.solve(tolerances={"integer_tol": 1e-9, "infeas_tol": 1e-9})
    assert sol.status == "optimal"
    with torch.no_grad():
        want = model.rollout(torch.as_tensor(s0)[None], torch.zeros(1, 0, acts.shape[1], dtype=torch.float64),
                             torch.as_tensor(acts)[None])[0].numpy()
    np.testing.assert_allclose(np.asarray(sol.states)[1:], want[-len(acts):], rtol=1e-6, atol=1e-6)
    return sol


@pytest.mark.parametrize("history", [1, 2])
def test_weighted_dynamics_is_the_model_in_scaled_coordinates(history):
    m = _model(history)
    w = np.array([1.0, 0.1, 10.0, 1.0])
    mw = weighted_dynamics(m, w)
    rng = np.random.default_rng(1)
    s = torch.as_tensor(rng.normal(size=(5, history, 4)))
    a = torch.as_tensor(rng.uniform(0, 1, size=(5, history, 1)))
    wt = torch.as_tensor(w)
    want = m.step(s, a) * wt
    got = mw.step(s * wt, a)
    assert torch.allclose(got, want, rtol=1e-12, atol=1e-12)
    assert not torch.allclose(m.step(s * wt, a), want)  # the scaling really matters
    assert torch.equal(m.in_std, _model(history).in_std)  # the original is untouched
    with pytest.raises(ValueError, match="positive"):
        weighted_dynamics(m, [1.0, 0.0, 1.0, 1.0])


def test_weighted_dynamics_compiles_exactly():
    """The MIP of the weighted copy computes what the torch copy computes (fixed actions)."""
    m = _model(1, seed=3)
    w = np.array(GYM_COST_WEIGHTS["cartpole"])
    mw = weighted_dynamics(m, w)
    H, s0 = 3, np.array([[0.1, -0.2, 0.05, 0.3]]) * w
    acts = np.array([[1.0], [0.0], [1.0]])
    prog = nn2mip.compile(mw, horizon=H, state_dim=4, action_dim=1, history=1, state_bounds=(-60, 60),
                          action_bounds=(0, 1), action_values=[0.0, 1.0], initial=(s0, np.zeros((0, 1))))

    solve_with_fixed_actions(prog, mw, s0, acts)


def test_weighted_task_and_meta():
    from nn2mip.envs import make

    env = make("cartpole")
    w = np.array([2.0, 1.0, 10.0, 1.0])
    wt = WeightedTask(env, w)
    obs, _ = wt.reset(seed=4)
    raw, _ = make("cartpole").reset(seed=4)
    np.testing.assert_allclose(obs, raw * w, rtol=1e-6)
    goal = wt.sample_goal(np.random.default_rng(0))
    assert wt.metrics(obs, goal)["distance"] == pytest.approx(env.metrics(raw, np.zeros(4))["distance"], rel=1e-6)
    assert wt.action_dim == 1 and wt.discrete_actions == [0.0, 1.0]  # forwarded
    meta = weighted_meta({"data_ranges": {"obs_min": [-1, -1, -1, -1], "obs_max": [1, 2, 3, 4]}}, w)
    assert meta["data_ranges"]["obs_max"] == [2.0, 2.0, 30.0, 4.0]


def test_episode_return():
    ep = {"steps": [{"distance": 0.5}, {"distance": 0.25}], "metrics": {"distance": 0.25}}
    assert episode_return("cartpole", ep) == 2.0
    assert episode_return("reacher", ep) == -0.75
    assert episode_return("push_t", ep) == -0.25


TINY = ["--quick", "--tasks", "cartpole", "--transitions", "300", "--hidden", "8,8", "--schedule", "4",
        "--epochs", "2", "--epochs-search", "1", "--epochs-per-round", "1", "--steps", "6", "--horizon", "2",
        "--time-limit", "0.05", "--mb-ppo-steps", "64", "--no-progress"]


def test_tiny_cartpole_run_writes_results_and_resumes(tmp_path, capsys, monkeypatch):
    mod = gym_closed_loop
    argv = TINY + ["--results", str(tmp_path / "res"), "--work", str(tmp_path / "work"),
                   "--policies", str(tmp_path / "pol")]
    assert mod.main(argv) == 0
    js = tmp_path / "res" / "cartpole_quick.json"
    data = json.loads(js.read_text())
    assert (tmp_path / "res" / "cartpole_quick.png").read_bytes()[:4] == b"\x89PNG"
    cases = data["cases"]
    # the full model (16 ReLUs) and the sparse one: MIP (<= 64 ReLUs), MPPI and model-based PPO on each; PPO once
    assert set(cases) == {"ppo", "mip-0-relu16", "mppi-0-relu16", "mb_ppo-0-relu16",
                          f"mip-1-relu{data['spectrum'][1]['relus']}", f"mppi-1-relu{data['spectrum'][1]['relus']}",
                          f"mb_ppo-1-relu{data['spectrum'][1]['relus']}"}
    assert data["spectrum"][1]["relus"] <= 4
    for name, c in cases.items():
        assert len(c["returns"]) == 1 and 1 <= c["returns"][0] <= 6, name  # steps balanced, capped
        assert c["return_mean"] == c["returns"][0]
    assert cases["ppo"]["interactions"] >= 300
    assert cases["mb_ppo-0-relu16"]["real_interactions"] == 300
    assert cases["mip-0-relu16"]["errors"] == 0  # every MIP step planned
    assert list((tmp_path / "pol").glob("cartpole_ppo_300_seed0.zip"))
    capsys.readouterr()
    names = set(cases)

    # interrupted before the last case finished: the rerun computes that case only, trains nothing
    del data["cases"]["mppi-1-relu" + str(data["spectrum"][1]["relus"])]
    js.write_text(json.dumps(data))
    calls = []
    real = mod.mpc_case
    monkeypatch.setattr(mod, "mpc_case", lambda *a: calls.append(a[4]) or real(*a))
    monkeypatch.setattr(mod, "rl_case", lambda *a: pytest.fail("a finished RL case was recomputed"))
    monkeypatch.setattr(mod, "mb_ppo_case", lambda *a: pytest.fail("a finished model-based PPO case was recomputed"))
    assert mod.main(argv) == 0
    out = capsys.readouterr().out
    assert "training" not in out and "sparsifying" not in out and "collecting" not in out
    assert calls == ["mppi"]
    again = json.loads(js.read_text())["cases"]
    assert set(again) == names
    # other settings are refused, not mixed in
    from nn2mip.experiments.common import ExperimentError

    with pytest.raises(ExperimentError, match="other settings"):
        mod.main(argv + ["--episodes", "2"])


def _reacher_model(seed=0):
    torch.manual_seed(seed)
    m = DynamicsMLP(10, 2, hidden=(8, 8), history=1).double()
    rng = np.random.default_rng(seed)
    # as training leaves a zero-spread delta (the target's): unit output scale there
    m.set_normalization(rng.normal(size=m.in_dim) * 0.1, rng.uniform(0.5, 2, m.in_dim), np.zeros(10),
                        np.r_[rng.uniform(0.01, 0.1, 4), 0.0, 0.0, rng.uniform(0.5, 2, 2), rng.uniform(0.01, 0.1, 2)])
    return m.eval()


def test_hold_constant_outputs_keeps_the_target_and_compiles_exactly():
    from nn2mip.envs import make

    env = make("reacher")
    m = _reacher_model()
    assert float(m.out_std[4]) == 1.0  # the zero spread became 1: the model can drift the target
    hold = gym_cases.hold_constant_outputs(m, env.constant_dims)
    assert float(m.out_std[4]) == 1.0  # the original is untouched
    rng = np.random.default_rng(2)
    s = torch.as_tensor(rng.normal(size=(6, 1, 10)) * 0.2)
    a = torch.as_tensor(rng.uniform(-1, 1, size=(6, 5, 2)))
    with torch.no_grad():
        drift = m.rollout(s, torch.zeros(6, 0, 2, dtype=torch.float64), a)[:, :, 4:6] - s[:, :, 4:6]
        kept = hold.rollout(s, torch.zeros(6, 0, 2, dtype=torch.float64), a)
    assert drift.abs().max() > 1e-3  # the unheld model moves the target ...
    assert torch.equal(kept[:, :, 4:6], s[:, :, 4:6].expand(-1, 5, -1))  # ... the held one never
    # the other outputs are the original model's for one step from the same state
    with torch.no_grad():
        one = m.step(s, a[:, :1])
        one_held = hold.step(s, a[:, :1])
    keep = [i for i in range(10) if i not in (4, 5)]
    assert torch.equal(one[:, keep], one_held[:, keep])

    # the MIP of the held, weighted model computes what torch computes (fixed actions)
    w = env.planning_weights
    mw = weighted_dynamics(hold, w)
    H, s0 = 3, np.array([[0.9, 0.2, 0.4, 0.98, 0.1, -0.05, 3.0, -2.0, 0.12, 0.07]]) * w
    acts = rng.uniform(-1, 1, size=(H, 2))
    prog = nn2mip.compile(mw, horizon=H, state_dim=10, action_dim=2, history=1, state_bounds=(-5, 5),
                          action_bounds=(-1, 1), initial=(s0, np.zeros((0, 2))))

    sol = solve_with_fixed_actions(prog, mw, s0, acts)
    np.testing.assert_allclose(np.asarray(sol.states)[1:, 4:6], np.repeat(s0[:, 4:6], H, 0), atol=1e-8)  # solver tolerance
    with pytest.raises(ValueError, match="residual"):
        gym_cases.hold_constant_outputs(DynamicsMLP(10, 2, hidden=(4,), residual=False), (4, 5))
    assert gym_cases.hold_constant_outputs(m, ()) is m


def test_cost_weights_per_task():
    from nn2mip.envs import make

    mod = gym_closed_loop
    # CartPole: the table, as before; Reacher: the task's own (no weight above 1e-3 beside the fingertip)
    np.testing.assert_array_equal(gym_cases.cost_weights("cartpole", make("cartpole")), GYM_COST_WEIGHTS["cartpole"])
    r = make("reacher")
    np.testing.assert_array_equal(gym_cases.cost_weights("reacher", r), r.planning_weights)
    assert mod.DEFAULTS["cartpole"] == dict(steps=500, horizon=10, margin=0.5)
    st = mod.settings_of("cartpole", mod.parse_args(["--tasks", "cartpole"]))
    assert "cost_weights" not in st and "held_constant_dims" not in st  # CartPole's results files still match
    st = mod.settings_of("reacher", mod.parse_args(["--tasks", "reacher"]))
    assert st["held_constant_dims"] == [4, 5] and st["horizon"] == 10


@pytest.mark.slow  # about 110 s on 2 loaded cores (SAC and a child process per MIP solve); CI keeps the two above
def test_tiny_reacher_run_has_references_and_held_models(tmp_path):
    mod = gym_closed_loop
    argv = ["--quick", "--tasks", "reacher", "--transitions", "300", "--hidden", "8,8", "--schedule", "4",
            "--epochs", "2", "--epochs-search", "1", "--epochs-per-round", "1", "--steps", "5", "--horizon", "2",
            "--time-limit", "0.05", "--no-progress", "--results", str(tmp_path / "res"),
            # a 2-epoch model leaves the data box within 2 steps: wide bounds keep its MIP feasible; and CBC once
            # aborted (double free) on such an infeasible MIP and hung, so the solves run in a child process
            "--margin", "5", "--solver-process",
            "--work", str(tmp_path / "work"), "--policies", str(tmp_path / "pol")]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "res" / "reacher_quick.json").read_text())
    cases, st = data["cases"], data["settings"]
    n = data["spectrum"][1]["relus"]
    assert set(cases) == {"random", "mppi_true", "ppo", "sac", "mip-0-relu16", "mppi-0-relu16", f"mip-1-relu{n}",
                          f"mppi-1-relu{n}"}
    assert st["held_constant_dims"] == [4, 5] and st["cost_weights"][8:] == [1.0, 1.0]
    for name, c in cases.items():
        assert len(c["returns"]) == 1 and -5 * 0.5 < c["returns"][0] < 0, name  # 5 distances, each below 0.5
    assert cases[f"mip-1-relu{n}"]["errors"] == 0
    assert (tmp_path / "res" / "reacher_quick.png").read_bytes()[:4] == b"\x89PNG"


def test_the_shared_reacher_weights_are_the_tasks_planning_weights():
    # one table must not keep the velocity weight that kept the arm still (0.01)
    from nn2mip.envs import make

    np.testing.assert_array_equal(GYM_COST_WEIGHTS["reacher"], make("reacher").planning_weights)


def test_weighted_dynamics_with_an_input_map():
    """With an input map the scaling moves into the map's columns; still M'(w y) = w M(y)."""
    from nn2mip.models.mlp import DynamicsMLP, relative_input_map

    P = relative_input_map(4, 2, 1, np.array([[0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5]]), [(0, 1), (2, 3)], [(0, 1)])
    m = DynamicsMLP(4, 2, hidden=[6], input_map=P).double().eval()
    w = np.array([1.0, 0.5, 2.0, 1.0])
    mw = weighted_dynamics(m, w)
    rng = np.random.default_rng(2)
    s, a = torch.as_tensor(rng.normal(size=(5, 1, 4))), torch.as_tensor(rng.normal(size=(5, 1, 2)))
    wt = torch.as_tensor(w)
    assert torch.allclose(mw.step(s * wt, a), m.step(s, a) * wt, rtol=1e-12, atol=1e-12)
    assert torch.equal(m.input_map, torch.as_tensor(P))  # the original is untouched
