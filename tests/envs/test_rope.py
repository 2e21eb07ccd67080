"""Rope: stays connected with its segment lengths, moves when pushed, keypoints, metric."""

import numpy as np
import pytest

from nn2mip.envs.rope import RopeEnv


def _joint_gaps(env):
    half = env.seg_len / 2
    return np.array([np.linalg.norm(np.array(a.local_to_world((half, 0.0))) - np.array(b.local_to_world((-half, 0.0))))
                     for a, b in zip(env.bodies[:-1], env.bodies[1:])])


def test_rope_stays_connected_and_keeps_its_length_under_random_pushes():
    env = RopeEnv()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    moved = 0
    obs = env._observe()
    for _ in range(8):
        new, *_ = env.step(env.sample_action(rng))
        moved += np.abs(new - obs).max() > 0.5
        obs = new
        assert _joint_gaps(env).max() < 1.5  # joints hold (segments are 20 long)
        pts = env.centerline()
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)  # joint to joint: segment + joint gap
        assert np.allclose(lengths, env.seg_len, atol=0.5)
        assert abs(lengths.sum() - env.length) < 0.02 * env.length
        # the keypoints stay on a rope of the right length: end-to-end no longer than it
        kp = obs.reshape(-1, 2)
        assert np.linalg.norm(kp[-1] - kp[0]) <= env.length + 1.5 * env.n_segments
    assert moved >= 5


def test_push_moves_the_rope_near_it_and_not_when_far():
    env = RopeEnv()
    env.reset(seed=1)
    obs0 = env._observe()
    far, *_ = env.step([5.0, 5.0, 40.0, 5.0])
    assert np.array_equal(far, obs0.astype(np.float32))
    mid = env.bodies[env.n_segments // 2]
    p = np.array(mid.position)
    normal = np.array([np.cos(mid.angle + np.pi / 2), np.sin(mid.angle + np.pi / 2)])
    start, end = p - 40 * normal, p + 40 * normal
    obs, *_ = env.step(np.concatenate([start, end]))
    assert np.linalg.norm(env.centerline()[env.n_segments // 2] - obs0.reshape(-1, 2)[0]) > 0  # sanity
    kp_mid_before = obs0.reshape(-1, 2).mean(0)
    assert (obs.reshape(-1, 2).mean(0) - kp_mid_before) @ normal > 3.0  # pushed along the normal


def test_eight_keypoints_evenly_spaced_and_metric():
    env = RopeEnv(n_keypoints=8)
    obs, _ = env.reset(seed=2)
    assert obs.shape == (16,)
    kp = obs.reshape(8, 2)
    pts = env.centerline()
    assert np.allclose(kp[0], pts[0], atol=1e-3) and np.allclose(kp[-1], pts[-1], atol=1e-3)
    m = env.metrics(obs, obs)
    assert m["distance"] == 0.0 and m["success"]
    goal = env.sample_goal(np.random.default_rng(0))
    g = goal.reshape(8, 2)
    # a goal shape is a rope of the same length: consecutive keypoints no farther apart than the arc
    assert np.all(np.linalg.norm(np.diff(g, axis=0), axis=1) <= env.length / 7 + 1e-6)
    assert env.metrics(obs, goal)["distance"] > 0


def test_bad_parameters():
    with pytest.raises(ValueError, match="n_keypoints"):
        RopeEnv(n_keypoints=1)
