"""Sorting: colours, metric and success, pushes, set_state."""

import numpy as np
import pytest

from nn2mip.envs.sorting import SortingEnv


def test_colours_observation_and_goal_layout():
    env = SortingEnv(n_colors=3, n_per_color=2)
    obs, info = env.reset(seed=0)
    assert obs.shape == (12,) and env.n_objects == 6
    assert env.colors.tolist() == [0, 0, 1, 1, 2, 2]
    assert info["node_features"].shape == (6, 3) and np.array_equal(info["node_features"].argmax(1), env.colors)
    goal = env.sample_goal()
    assert np.allclose(goal.reshape(6, 2), env.goal_centers[env.colors])
    pts = obs.reshape(6, 2)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(6) * 1e3
    assert d.min() >= 2 * env.object_radius  # no overlap at reset


def test_metric_is_sum_of_distances_and_success_when_all_inside():
    env = SortingEnv(n_colors=2, n_per_color=2)
    env.reset(seed=1)
    goal = env.sample_goal()
    g = goal.reshape(4, 2)
    inside = g + np.array([[10.0, 0.0], [-10.0, 0.0], [0.0, 20.0], [0.0, -25.0]])
    m = env.metrics(inside.reshape(-1), goal)
    assert m["distance"] == pytest.approx(10 + 10 + 20 + 25) and m["success"] and m["n_inside"] == 4
    one_out = inside.copy()
    one_out[3] = g[3] + (env.goal_radius + 1.0, 0.0)
    m = env.metrics(one_out.reshape(-1), goal)
    assert not m["success"] and m["n_inside"] == 3
    # swapping colours is not success: object 0 (colour 0) in colour 1's region
    swapped = g[[2, 3, 0, 1]]
    assert not env.metrics(swapped.reshape(-1), goal)["success"]
    # step's reward and termination use the same metric
    env.set_state(inside.reshape(-1))
    obs, reward, terminated, _, _ = env.step([0.0, 0.0, 5.0, 0.0])
    assert terminated and reward == pytest.approx(-65.0, abs=1e-3)


def test_push_moves_the_object_and_leaves_far_ones_alone():
    env = SortingEnv(n_colors=2, n_per_color=1)
    env.reset(seed=0)
    env.set_state([200.0, 250.0, 400.0, 400.0])
    obs, *_ = env.step([150.0, 250.0, 230.0, 250.0])
    assert obs[0] > 200.0 + 20.0 and abs(obs[1] - 250.0) < 2.0
    assert np.array_equal(obs[2:], np.array([400.0, 400.0], dtype=np.float32))


@pytest.mark.parametrize("kw", [{"n_colors": 4}, {"n_per_color": 0}, {"n_per_color": 5}])
def test_bad_variants_are_refused(kw):
    with pytest.raises(ValueError, match="n_"):
        SortingEnv(**kw)
