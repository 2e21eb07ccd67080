"""Push-T: determinism, pushes that move (or do not move) the T, start points inside it, metrics."""

import numpy as np
import pytest

from nn2mip.envs.push_t import PushTEnv


def _rollout(seed, n=5):
    env = PushTEnv()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out, acts = [obs], []
    for _ in range(n):
        a = env.sample_action(rng)
        obs, *_ = env.step(a)
        out.append(obs)
        acts.append(a)
    return np.array(out), np.array(acts)


def test_same_seed_same_episode_and_different_seed_differs():
    o1, a1 = _rollout(3)
    o2, a2 = _rollout(3)
    o3, _ = _rollout(4)
    assert np.array_equal(o1, o2) and np.array_equal(a1, a2)
    assert not np.allclose(o1, o3)
    assert o1.shape == (6, 8) and o1.dtype == np.float32


def test_push_moves_the_t_along_the_push():
    env = PushTEnv()
    env.reset(seed=0)
    env.set_pose((250.0, 250.0, 0.0))
    assert np.allclose(env.pose, [250.0, 250.0, 0.0])
    # along +y through the centre of gravity: the bar's bottom (y=235) is met at pusher y=225,
    # then the pusher travels 35 more
    obs, _, _, _, info = env.step([250.0, 180.0, 250.0, 260.0])
    d = env.pose - np.array([250.0, 250.0, 0.0])
    assert 35.0 - 1.0 <= d[1] <= 35.0 + 10.0, d  # nearly quasi-static: slides a few units at most
    assert abs(d[0]) < 1.0 and abs(d[2]) < 0.01
    assert not info["start_adjusted"] and info["push_steps"] > 0
    assert np.all(np.isfinite(obs))


def test_off_centre_push_turns_the_t_the_right_way():
    env = PushTEnv()
    env.reset(seed=0)
    env.set_pose((250.0, 250.0, 0.0))
    # along +x at the bar's left end, below the centre of gravity (y=290.7): turns counter-clockwise
    env.step([150.0, 240.0, 240.0, 240.0])
    d = env.pose - np.array([250.0, 250.0, 0.0])
    assert d[0] > 30.0 and d[2] > 0.05, d
    env.set_pose((250.0, 250.0, 0.0))
    env.step([350.0, 240.0, 260.0, 240.0])  # mirror image: clockwise
    d = env.pose - np.array([250.0, 250.0, 0.0])
    assert d[0] < -30.0 and d[2] < -0.05, d


def test_t_far_from_the_pusher_does_not_move():
    env = PushTEnv()
    obs0, _ = env.reset(seed=1)
    env.set_pose((300.0, 300.0, 0.5))
    obs0 = env._observe().astype(np.float32)
    obs, *_ = env.step([10.0, 10.0, 90.0, 20.0])
    assert np.array_equal(obs, obs0)


def test_start_inside_the_t_is_moved_to_the_nearest_free_point():
    env = PushTEnv()
    env.reset(seed=0)
    env.set_pose((250.0, 250.0, 0.0))
    _, _, _, _, info = env.step([250.0, 245.0, 250.0, 200.0])  # start inside the bar, pull away
    start = info["start"]
    assert info["start_adjusted"]
    # the nearest free point is below the bar (bar bottom y=235, pusher radius 10)
    assert start[1] == pytest.approx(235.0 - env.pusher_radius, abs=1.0)
    assert start[0] == pytest.approx(250.0, abs=1.0)
    # no shape within the pusher's radius of it
    hits = [q for q in env.space.point_query(tuple(start), env.pusher_radius, __import__("pymunk").ShapeFilter())
            if q.shape.body is not env.pusher and q.distance < env.pusher_radius - 1e-6]
    assert not hits


def test_pose_and_keypoints_round_trip_and_metrics():
    env = PushTEnv()
    poses = np.array([[100.0, 200.0, 0.3], [250.0, 260.0, -2.9]])
    kp = env.keypoints_of_pose(poses)
    assert kp.shape == (2, 8)
    assert np.allclose(env.pose_of_keypoints(kp), poses)
    m = env.metrics(kp[0], kp[0])
    assert m["distance"] == pytest.approx(0.0) and m["success"]
    shifted = env.keypoints_of_pose([110.0, 200.0, 0.3])
    m = env.metrics(shifted, kp[0])
    assert m["distance"] == pytest.approx(10.0) and m["position_error"] == pytest.approx(10.0)
    assert m["angle_error"] == pytest.approx(0.0, abs=1e-9) and m["success"]  # threshold 15
    rotated = env.keypoints_of_pose([100.0, 200.0, 0.3 + np.pi / 2])
    m = env.metrics(rotated, kp[0])
    assert m["angle_error"] == pytest.approx(np.pi / 2) and not m["success"]
    batch = env.metrics(kp, kp[::-1])
    assert batch["distance"].shape == (2,)


def test_random_actions_mostly_touch_and_render():
    env = PushTEnv()
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(30):
        new, reward, *_ = env.step(env.sample_action(rng))
        moved += np.abs(new - obs).max() > 0.5
        obs = new
    assert moved >= 20
    assert reward == pytest.approx(-env.metrics(obs, env.goal)["distance"], rel=1e-5)
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8 and img.std() > 0


def test_region_pushes_lie_in_the_planners_region_and_touch():
    from nn2mip.control.region import PushRegion

    region = {"radius": 100.0, "max_push": 100.0, "end_radius": 25.0}
    env = PushTEnv(sample_region=region)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(1)
    box = PushRegion(env.center_map(), 100.0, 100.0, end_radius=25.0)
    moved = 0
    for _ in range(30):
        a = env.sample_action(rng)
        assert box.violation(obs, a) <= 1e-9  # exactly the set the planners choose from
        new, *_ = env.step(a)
        moved += np.abs(new - obs).max() > 0.5
        obs = new
    assert moved >= 27  # every push ends within 25 of the T's centre: nearly all move it
    plain = PushTEnv()
    plain.reset(seed=2)
    outside = sum(box.violation(plain._observe(), plain.sample_action(rng)) > 0 for _ in range(30))
    assert outside >= 10  # the default data mostly push elsewhere


@pytest.mark.parametrize("region,match", [({"radius": 10.0, "max_push": 10.0}, "end_radius"),
                                          ({"radius": 10.0, "max_push": -1.0, "end_radius": 5.0}, "positive"),
                                          ({"radius": 5.0, "max_push": 5.0, "end_radius": 20.0}, "raise radius")])
def test_bad_sample_regions_are_explained(region, match):
    with pytest.raises(ValueError, match=match):
        PushTEnv(sample_region=region)


def test_object_frame_map_ignores_where_the_t_is():
    env = PushTEnv()
    P = env.object_frame_map(history=1)
    obs, _ = env.reset(seed=0)
    x = np.concatenate([obs, [100.0, 120.0, 150.0, 160.0]])
    shift = np.tile([31.0, -17.0], 6)
    np.testing.assert_allclose(P @ (x + shift), P @ x, atol=1e-9)
    assert not np.allclose(P @ x, x)
