"""Closed-loop data aggregation (nn2mip.control.aggregate): episodes of the planners' own
choices and noisy branches from the states they visit, in the dataset's format."""

import numpy as np
import pytest
import torch

from nn2mip.control.aggregate import AGGREGATE_SEED_OFFSET, branch_episode, closed_loop_data
from nn2mip.control.base import Planner
from nn2mip.control.factory import make_planner
from nn2mip.control.mpc import run_episode
from nn2mip.data import load_dataset, save_dataset
from nn2mip.envs.push_t import PushTEnv

REGION = {"radius": [100.0, 100.0], "max_push": [100.0, 100.0], "end_radius": [25.0, 25.0]}


class ThroughTheCentre(Planner):
    """Pushes from 60 left of the T's centre to 20 right of it (always the same rule), so a test
    knows which action the closed loop took at every visited state."""

    name = "centre"

    def _plan(self, states, actions, goal):
        c = states[-1].reshape(4, 2).mean(0)
        return np.tile(np.r_[c + [-60.0, 0.0], c + [20.0, 0.0]], (self.horizon, 1))


def planner(name="centre"):
    p = ThroughTheCentre(None, horizon=1, state_dim=8, action_dim=4, action_low=0.0, action_high=500.0)
    p.name = name
    return p


def env():
    return PushTEnv(render_mode=None, sample_region=REGION)


def test_episodes_have_the_dataset_length_and_replay_the_planners_actions():
    e, steps = env(), 4
    obs, actions, meta = closed_loop_data(e, {"a": planner("a"), "b": planner("b")}, episodes=2, steps=steps,
                                          branches=2, noise=5.0, progress=False)
    assert obs.shape == (2 * (1 + steps * 2), steps + 1, 8) and actions.shape == (2 * (1 + steps * 2), steps, 4)
    agg = meta["aggregation"]
    assert agg["closed_loop_episodes"] == 2 and agg["branch_episodes"] == 2 * steps * 2
    assert set(agg["final_distance_mean"]) == {"a", "b"}
    # the first episodes are the closed loops themselves: the same as run_episode on the same goal
    for k in range(2):
        seen = []
        log = run_episode(env(), planner(), steps=steps, seed=AGGREGATE_SEED_OFFSET + k, observations=seen)
        n = len(log["steps"])
        assert np.allclose(obs[k, :n + 1], np.array(seen), atol=1e-3)
        assert np.allclose(actions[k, :n], [r["action"] for r in log["steps"]], atol=1e-3)
        assert np.allclose(obs[k, -1], log["final_obs"], atol=1e-3) or n < steps


def test_branches_start_at_visited_states_with_the_noisy_planned_action():
    e, steps, branches, noise = env(), 3, 3, 4.0
    obs, actions, _ = closed_loop_data(e, {"c": planner()}, episodes=1, steps=steps, branches=branches, noise=noise,
                                       progress=False)
    loop_obs, loop_act = obs[0], actions[0]
    br_obs, br_act = obs[1:].reshape(steps, branches, steps + 1, 8), actions[1:].reshape(steps, branches, steps, 4)
    for t in range(steps):
        # restarted at the state the closed loop visited at step t (the pose refitted to its keypoints)
        assert np.abs(br_obs[t, :, 0] - loop_obs[t]).max() < 0.05
        dev = br_act[t, :, 0] - loop_act[t]
        assert 0 < np.abs(dev).max() < 6 * noise  # noisy, around the planned action
    # the rest are the task's own region pushes: ends within end_radius of the T's centre
    C, c0 = e.center_map()
    centres = br_obs[:, :, 1:-1] @ C.T + c0
    assert np.all(np.abs(br_act[:, :, 1:, 2:] - centres) <= 25.0 + 1e-3)


def test_noise_zero_branches_repeat_the_planned_push_exactly():
    obs, actions, _ = closed_loop_data(env(), {"c": planner()}, episodes=1, steps=2, branches=2, noise=0.0,
                                       progress=False)
    assert np.allclose(actions[1:3, 0], actions[0, 0]) and np.allclose(actions[3:5, 0], actions[0, 1])
    # the same push from the same state: the same next state (the simulator is deterministic)
    assert np.abs(obs[1:3, 1] - obs[0, 1]).max() < 0.05


def test_an_episode_that_reaches_its_goal_is_filled_up_to_the_length():
    e = env()
    real_step = e.step
    calls = {"n": 0}

    def step(a):  # the first push "reaches the goal": run_episode stops there
        calls["n"] += 1
        o, r, _term, trunc, info = real_step(a)
        return o, r, calls["n"] == 1, trunc, info

    e.step = step
    obs, actions, _ = closed_loop_data(e, {"c": planner()}, episodes=1, steps=4, branches=1, noise=1.0,
                                       progress=False)
    assert obs.shape == (1 + 1, 5, 8)  # one planned step, so one branch; the loop filled with 3 region pushes
    assert np.all(np.isfinite(obs))


def test_with_a_real_sampler_on_a_model_and_saved_as_a_dataset(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(12, 16), torch.nn.ReLU(), torch.nn.Linear(16, 8)).double()
    with torch.no_grad():  # identity dynamics plus a small learned-looking perturbation
        model[2].weight.mul_(0.01)
    setup = {"state_dim": 8, "action_dim": 4, "history": 1, "action_low": np.zeros(4),
             "action_high": np.full(4, 500.0), "action_values": None, "state_bounds": None}
    mppi = make_planner("mppi", model, setup, horizon=1, samples=32, iterations=1, seed=0)
    obs, actions, meta = closed_loop_data(env(), {"mppi": mppi}, episodes=1, steps=2, branches=1, progress=False)
    p = save_dataset(tmp_path / "agg.npz", obs, actions, {"task": "push_t", **meta})
    ds = load_dataset(p, task="push_t")
    assert ds.transitions == 2 * (1 + 2) and ds.meta["aggregation"]["planners"] == ["mppi"]


def test_bad_arguments_are_explained():
    with pytest.raises(ValueError, match="episodes >= 1"):
        closed_loop_data(env(), {"c": planner()}, episodes=0, steps=2)
    with pytest.raises(ValueError, match="at least one planner"):
        closed_loop_data(env(), {}, episodes=1, steps=2)

    class NoState:
        name = "toy"

    with pytest.raises(TypeError, match="set_state"):
        closed_loop_data(NoState(), {"c": planner()}, episodes=1, steps=2)
    with pytest.raises(TypeError, match="set_state"):
        branch_episode(NoState(), np.zeros(8), np.zeros(4), 2, np.random.default_rng(0))
