"""CartPole / Reacher wrappers: shapes, discrete actions, bounds, set_state, determinism."""

import numpy as np
import pytest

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
