"""CartPole / Reacher wrappers: shapes, discrete actions, bounds, set_state, determinism."""

import numpy as np
import pytest
import torch

from nn2mip.envs import make


def test_cartpole_discrete_action_and_shapes():
    env = make("cartpole")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,) and obs.dtype == np.float32
    assert env.action_dim == 1 and env.discrete_actions == [0.0, 1.0]
    assert env.action_space.n == 2  # gymnasium's Discrete(2) stays
    o1, *_ = env.step(1)
    env.set_state(obs)
    o0, *_ = env.step(np.array([0.0]))
    assert o1[1] > o0[1]  # pushing right accelerates the cart to the right
    with pytest.raises(ValueError, match="discrete"):
        env.step([0.5])
    with pytest.raises(ValueError, match="outside"):
        env.step([2.0])
    assert env.render().shape == (256, 256, 3)


def test_cartpole_keeps_stepping_after_the_pole_falls():
    env = make("cartpole")
    env.reset(seed=0)
    terminated = False
    for _ in range(200):
        obs, _, terminated, _, _ = env.step([1.0])
        if terminated:
            break
    assert terminated
    obs2, *_ = env.step([1.0])  # no error: random-data episodes have a fixed length
    assert np.all(np.isfinite(obs2)) and not np.array_equal(obs, obs2)


@pytest.mark.parametrize("version, dim", [(5, 10), (4, 11)])
def test_reacher_shapes_bounds_set_state(version, dim):
    env = make("reacher", version=version)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (dim,) and env.action_dim == 2
    assert np.allclose(env.action_low, -1) and np.allclose(env.action_high, 1)
    with pytest.raises(ValueError, match="outside"):
        env.step([1.5, 0.0])
    o1, *_ = env.step([0.5, -0.5])
    back = env.set_state(obs)
    assert np.allclose(back, obs, atol=1e-5)
    o1b, *_ = env.step([0.5, -0.5])
    assert np.allclose(o1, o1b, atol=1e-5)  # set_state restores the dynamics' state
    m = env.metrics(obs)
    assert m["distance"] == pytest.approx(np.linalg.norm(obs[8:]), rel=1e-5)
    w = env.cost_weights
    assert m["distance"] == pytest.approx(np.linalg.norm(w * (obs - env.sample_goal())), rel=1e-5)


def test_gym_tasks_are_deterministic_by_seed():
    a, b = make("reacher"), make("reacher")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    rng1, rng2 = np.random.default_rng(1), np.random.default_rng(1)
    for _ in range(5):
        oa, *_ = a.step(a.sample_action(rng1))
        ob, *_ = b.step(b.sample_action(rng2))
    assert np.array_equal(oa, ob)


@pytest.mark.parametrize("version", [5, 4])
def test_reacher_constant_dims_never_change(version):
    env = make("reacher", version=version)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    dims = list(env.constant_dims)
    for _ in range(30):
        o, *_ = env.step(env.sample_action(rng))
        assert np.array_equal(o[dims], obs[dims])
    w = env.planning_weights
    assert w.shape == (env.obs_dim,) and np.all(w > 0) and np.all(w[8:10] == 1.0) and np.all(np.delete(w, [8, 9]) < 0.01)


def test_simulator_model_steps_like_the_env():
    from nn2mip.envs.gym_tasks import SimulatorModel

    env = make("reacher")
    w = env.planning_weights
    sim = SimulatorModel(env, w)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = env.sample_action(rng)
        x = torch.as_tensor(np.concatenate([obs * w, a])[None], dtype=torch.float64)
        y = sim(x)[0].numpy() / w
        obs, *_ = env.step(a)
        np.testing.assert_allclose(y, obs, atol=1e-5)
    with pytest.raises(ValueError, match="positive"):
        SimulatorModel(env, np.zeros(env.obs_dim))


def _reacher_episodes(planner_of, episodes=2, steps=20):
    """(returns, final distances) of MPC episodes on Reacher in ``planning_weights`` coordinates."""
    from nn2mip.control.mpc import run_episodes
    from nn2mip.experiments.gym.weights import WeightedTask, episode_return

    raw = make("reacher", render_mode=None)
    env = WeightedTask(raw, raw.planning_weights)
    res = run_episodes(env, planner_of(raw), episodes=episodes, steps=steps, seed=0, progress=False)
    return (np.array([episode_return("reacher", e) for e in res["episodes"]]),
            np.array([e["metrics"]["distance"] for e in res["episodes"]]))


def _mppi(weights, horizon=10):
    from nn2mip.control.costs import Cost
    from nn2mip.control.sampling import MPPI
    from nn2mip.envs.gym_tasks import SimulatorModel

    def planner_of(raw):
        w = raw.planning_weights if weights is None else np.asarray(weights, float)
        return MPPI(SimulatorModel(raw, w), state_dim=10, action_dim=2, history=1, action_low=raw.action_low,
                    action_high=raw.action_high, horizon=horizon, cost=Cost("l1"), samples=24, iterations=2, seed=0)
    return planner_of


def test_mpc_on_the_true_reacher_beats_random_torques_clearly():
    """The planning cost reaches: MPPI on the true simulator with ``planning_weights`` (H=10)
    ends at the target and sums far less distance than random torques. The earlier cost
    (joint-velocity weight 0.01, H=5) kept the arm nearly still and fails both checks: here
    returns -2.7 / -5.6 vs random -2.7 / -5.2, final distances 0.11 / 0.28 (this cost: -1.1 /
    -2.8, 0.007 / 0.007); 2 episodes x 20 steps, 24 samples x 2 rounds (about 15 s)."""

    class Random:
        name, history, action_dim, action_values, last_stats = "random", 1, 2, None, {}

        def __init__(self, raw):
            self.raw, self.action_low, self.action_high = raw, raw.action_low, raw.action_high

        def reset(self):
            self.rng = np.random.default_rng(0)

        def plan(self, history, goal):
            return self.raw.sample_action(self.rng)[None]

    random_ret, _ = _reacher_episodes(Random)
    mpc_ret, mpc_final = _reacher_episodes(_mppi(None))
    assert mpc_ret.mean() > 0.6 * random_ret.mean(), (mpc_ret, random_ret)  # negative returns: 40% less distance
    assert np.all(mpc_final < 0.03), mpc_final  # at the target (radius 0.02 + fingertip 0.01)
