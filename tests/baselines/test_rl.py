"""RL baselines: the RL view of the tasks, training at a tiny budget, evaluation in the MPC format."""

import sys

import numpy as np
import pytest

from nn2mip.baselines.rl import (
    TASK_SETTINGS,
    MissingExtraError,
    RLBaselineError,
    RLSettings,
    RLTaskEnv,
    _rollout_length,
    evaluate_policy,
    load_policy,
    sb3,
    train_rl,
)
from nn2mip.control.mpc import run_episode
from nn2mip.envs import make


def test_goal_wrapper_observation_reward_and_episode_length():
    task = make("push_t")
    env = RLTaskEnv(task, RLSettings(episode_steps=3, goal_in_obs=True, obs_scale=500.0, reward_scale=0.5))
    obs, _ = env.reset(seed=4)
    assert env.observation_space.shape == (16,) and obs.shape == (16,) and obs.dtype == np.float32
    goal = task.goal.copy()
    assert not np.allclose(goal, task._observe())  # a real goal, not the start
    np.testing.assert_allclose(obs * 500.0, np.concatenate([task._observe(), goal]), rtol=1e-5)
    # agent actions live in [-1, 1]^4 and map onto the workspace box
    np.testing.assert_allclose(env.task_action([-1, -1, 1, 0]), [0, 0, 500, 250])
    for t in range(3):
        kp = task._observe().reshape(4, 2)
        action = np.concatenate([kp[0] - 40, kp[2]]) / 250.0 - 1.0  # a push towards the bar's centre
        obs, reward, terminated, truncated, _ = env.step(action)
        d = np.linalg.norm((obs[:8] * 500.0 - goal).reshape(4, 2), axis=1).mean()
        assert reward == pytest.approx(-0.5 * d, rel=1e-4)
        np.testing.assert_allclose(obs[8:] * 500.0, goal, rtol=1e-5)  # the goal stays put
        assert truncated == (t == 2)


def test_default_wrapper_reward_is_minus_mean_keypoint_distance():
    task = make("push_t")
    env = RLTaskEnv(task)
    env.reset(seed=1)
    obs, reward, *_ = env.step(np.zeros(4))
    assert reward == pytest.approx(-task.metrics(obs[:8] * task.workspace, task.goal)["distance"], rel=1e-5)


def test_cartpole_view_is_the_gymnasium_task():
    env = RLTaskEnv(make("cartpole"), TASK_SETTINGS["cartpole"])
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,) and env.action_space.n == 2
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(1)  # always right: the pole falls soon
        total += r
        done = term or trunc
    assert term and 5 <= total < 100 and abs(obs[2]) > 0.2  # fell past 12 degrees


def test_unknown_algo_and_task():
    with pytest.raises(RLBaselineError, match="ppo, sac"):
        train_rl("cartpole", "dqn", budget=8, progress=False)
    with pytest.raises(Exception, match="unknown task"):
        train_rl("nope", "ppo", budget=8, progress=False)


def test_missing_sb3_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # makes the import fail
    with pytest.raises(MissingExtraError, match=r"pip install -e '\.\[rl\]'"):
        sb3()


def test_ppo_rollouts_fit_the_budget():
    assert _rollout_length(256) == 256
    assert _rollout_length(50_000) * 25 == 50_000
    assert _rollout_length(5000) <= 2048




def test_sac_on_cartpole_is_a_clear_error():
    with pytest.raises(RLBaselineError, match="continuous action space"):
        train_rl("cartpole", "sac", budget=64, progress=False)


def test_ppo_cartpole_trains_saves_loads_and_evaluates(tmp_path):
    policy = train_rl("cartpole", "ppo", budget=256, seed=0, progress=False, out_dir=tmp_path)
    assert policy.num_timesteps == 256 and policy.nn2mip_info["interactions"] == 256
    path = tmp_path / "cartpole_ppo_256_seed0.zip"
    assert path.exists() and (tmp_path / "cartpole_ppo_256_seed0.json").exists()
    with pytest.raises(FileExistsError, match="force"):
        train_rl("cartpole", "ppo", budget=256, seed=0, progress=False, out_dir=tmp_path)
    res = evaluate_policy("cartpole", policy, episodes=2, seed=3, progress=False)
    assert set(res) == {"meta", "episodes", "summary"}
    s = res["summary"]
    assert s["episodes"] == 2 and {"distance_mean", "success_mean", "step_seconds_median", "length_mean"} <= set(s)
    ep = res["episodes"][0]
    assert ep["planner"] == "ppo" and ep["seed"] == 3 and len(ep["steps"]) >= 1
    assert all(r["action"][0] in (0.0, 1.0) for r in ep["steps"])
    # the loaded policy acts identically
    again = evaluate_policy("cartpole", load_policy(path), episodes=2, seed=3, progress=False)
    assert [[r["action"] for r in e["steps"]] for e in again["episodes"]] == \
        [[r["action"] for r in e["steps"]] for e in res["episodes"]]


def test_sac_push_t_evaluates_like_an_mpc_planner():
    policy = train_rl("push_t", "sac", budget=120, seed=1, progress=False, batch_size=32)
    assert policy.num_timesteps == 120
    res = evaluate_policy("push_t", policy, episodes=2, seed=5, progress=False)
    assert res["summary"]["episodes"] == 2 and res["summary"]["length_mean"] <= 10
    # the same initial state and goal as an MPC episode of the same seed
    from nn2mip.baselines.rl import PolicyPlanner
    env = RLTaskEnv(make("push_t"), TASK_SETTINGS["push_t"])
    ep = run_episode(env.task, PolicyPlanner(policy, env, name="sac"), steps=10, seed=5)
    assert ep["goal"] == res["episodes"][0]["goal"]
    assert ep["initial_metrics"] == res["episodes"][0]["initial_metrics"]
    assert [r["action"] for r in ep["steps"]] == [r["action"] for r in res["episodes"][0]["steps"]]
    for r in ep["steps"]:
        assert all(0.0 <= a <= 500.0 for a in r["action"])
    assert res["meta"]["task"] == "push_t" and res["meta"]["budget"] == 120


def test_default_settings_follow_the_task():
    env = RLTaskEnv(make("cartpole"))
    assert env.settings.reward == "alive" and env.observation_space.shape == (4,)
    env = RLTaskEnv(make("reacher"))
    assert env.settings.episode_steps == 50 and not env.settings.goal_in_obs
    env = RLTaskEnv(make("push_t", workspace=400.0))
    assert env.obs_scale == 400.0 and env.settings.reward_scale == 1.0


@pytest.mark.slow  # ~15 s: two worker processes import torch and stable-baselines3
def test_rl_sweep_is_identical_on_process_and_serial(tmp_path):
    from nn2mip.baselines import run_case
    from nn2mip.experiments.sweep import run_sweep

    cases = [{"task": "cartpole", "algo": "ppo", "seed": s, "budget": 128, "episodes": 2} for s in (0, 1)]
    serial = run_sweep(run_case, cases, tmp_path / "s", backend="serial", progress=False)
    proc = run_sweep(run_case, cases, tmp_path / "p", backend="process", workers=2, progress=False)
    assert [r["status"] for r in serial + proc] == ["ok"] * 4
    assert [r["result"]["episodes"] for r in serial] == [r["result"]["episodes"] for r in proc]
    assert serial[0]["result"]["episodes"] != serial[1]["result"]["episodes"]  # seeds matter


def test_unknown_setting_is_named():
    with pytest.raises(RLBaselineError, match="episode_stepz"):
        train_rl("cartpole", "ppo", budget=8, progress=False, settings={"episode_stepz": 3})


def test_sorting_view_per_variation_observation_reward_and_success():
    from nn2mip.baselines.rl import task_tag

    task = make("sorting", n_colors=3, n_per_color=2)
    env = RLTaskEnv(task, RLSettings(episode_steps=12, goal_in_obs=True, obs_scale=None, reward_scale=1.0))
    obs, _ = env.reset(seed=7)
    assert env.observation_space.shape == (24,) and obs.shape == (24,) and env.obs_scale == 500.0
    goal = task.goal.copy()
    np.testing.assert_allclose(goal, task.goal_centers[task.colors].reshape(-1))
    np.testing.assert_allclose(obs * 500.0, np.concatenate([task._observe(), goal]), rtol=1e-6)
    # a push from a corner to a corner touches nothing: the reward is minus the unchanged distance
    obs, r, term, trunc, _ = env.step(np.array([-1.0, -1.0, -0.9, -1.0]))
    assert r == pytest.approx(-task.metrics(obs[:12] * 500.0, goal)["distance"], rel=1e-5)
    assert r == pytest.approx(-task.metrics(task._observe(), goal)["distance"], rel=1e-5) and not term
    # every object inside its colour's goal disc: the episode ends on the next push
    task.set_state(goal + np.tile([-25.0, 0.0, 25.0, 0.0], 3))  # two discs side by side per goal
    obs, r, term, trunc, _ = env.step(np.array([-1.0, -1.0, -0.9, -1.0]))
    assert term and not trunc and r == pytest.approx(-6 * 25.0, rel=1e-3)
    assert task_tag("sorting", {"n_colors": 3, "n_per_color": 2}) == "sorting3x2"
    assert task_tag("sorting") == "sorting2x1" and task_tag("push_t", {"n_colors": 3}) == "push_t"


def test_sorting_policy_is_saved_per_variation_and_evaluated_on_it(tmp_path):
    kw = {"n_colors": 2, "n_per_color": 2}
    train_rl("sorting", "ppo", budget=64, seed=0, progress=False, out_dir=tmp_path, settings={"episode_steps": 8},
             env_kwargs=kw)
    assert (tmp_path / "sorting2x2_ppo_64_seed0.zip").exists() and not (tmp_path / "sorting_ppo_64_seed0.zip").exists()
    loaded = load_policy(tmp_path / "sorting2x2_ppo_64_seed0.zip")
    assert loaded.nn2mip_info["env_kwargs"] == kw and loaded.observation_space.shape == (16,)
    res = evaluate_policy("sorting", loaded, episodes=2, seed=4000, progress=False)  # the 2x2 env, from the sidecar
    assert res["summary"]["length_mean"] <= 8
    env = make("sorting", **kw)
    for k, e in enumerate(res["episodes"]):
        obs, _ = env.reset(seed=4000 + k)
        assert len(e["final_obs"]) == 8
        assert e["initial_metrics"]["distance"] == pytest.approx(env.metrics(obs, env.goal)["distance"], abs=1e-9)


def test_rl_case_on_a_sorting_variation_records_its_env_and_hyperparameters(tmp_path):
    from nn2mip.baselines import run_case

    case = {"task": "sorting", "algo": "sac", "seed": 0, "budget": 48, "episodes": 1, "eval_seed": 3000,
            "policy_dir": str(tmp_path), "settings": {"episode_steps": 6}, "env_kwargs": {"n_colors": 3},
            "algo_kwargs": {"train_freq": 2, "batch_size": 16}}
    out = run_case(case)
    assert out["info"]["env_kwargs"] == {"n_colors": 3} and out["info"]["algo_kwargs"]["train_freq"] == 2
    assert (tmp_path / "sorting3x1_sac_48_seed0.zip").exists()
    ep = out["episodes"][0]
    assert ep["seed"] == 3000 and ep["length"] <= 6 and len(ep["metrics"]["object_distances"]) == 3
