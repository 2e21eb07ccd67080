"""Push-T with obstacles: scenes, determinism, contacts counted by the simulator, body points."""

import numpy as np
import pytest

from nn2mip.envs import make
from nn2mip.envs.push_t_obstacles import PushTObstaclesEnv, box, penetration


def test_scenes_are_seeded_clear_and_inside_the_workspace():
    env = make("push_t_obstacles")
    a, _ = env.reset(seed=3)
    obst = [o.copy() for o in env.obstacles]
    goal = env.goal.copy()
    b, _ = env.reset(seed=3)
    assert np.array_equal(a, b) and np.array_equal(goal, env.goal)
    assert all(np.array_equal(o, p) for o, p in zip(obst, env.obstacles))
    env.reset(seed=4)
    assert not np.allclose(goal, env.goal)
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        assert len(env.obstacles) == 2 and info["collisions"]["contacts"] == 0
        assert all(np.all((o >= 0) & (o <= env.workspace)) for o in env.obstacles)
        for pose in (env.pose, env.pose_of_keypoints(env.goal)):
            pts = env._body_points_of_pose(pose)
            assert all(penetration(pts, o, env.clearance - 1e-6).max() == 0 for o in env.obstacles)
        # the gate stands between start and goal: the midpoint of the line lies between the boxes
        mid = (obs.reshape(4, 2).mean(0) + env.goal.reshape(4, 2).mean(0)) / 2
        c0, c1 = (o.mean(0) for o in env.obstacles)
        assert np.dot(mid - c0, c1 - c0) > 0 and np.dot(mid - c1, c0 - c1) > 0
        d = env.metrics(obs, env.goal)
        assert d["distance"] > 100 and not d["success"]


def test_pushing_into_an_obstacle_is_counted_and_blocked():
    wall = box((250.0, 300.0), (100.0, 20.0))
    env = PushTObstaclesEnv(obstacles=[wall])
    env.reset(seed=0)
    env.set_pose((250.0, 150.0, 0.0))  # the bar below the wall, the stem tip at y=255, 25 short of it
    _, _, _, _, info = env.step([250.0, 120.0, 250.0, 140.0])  # a short push: no contact
    assert info["collisions"] == {"contacts": 0, "t_contacts": 0, "pusher_contacts": 0, "steps": 0}
    y_before = env.pose[1]
    _, _, _, _, info = env.step([250.0, 110.0, 250.0, 220.0])  # would carry the stem tip 60 into the wall
    c = info["collisions"]
    assert c["t_contacts"] >= 1 and c["steps"] == 1 and c["pusher_contacts"] == 0
    tip = env._observe()[7]
    assert tip <= 280.0 + 2.0 and env.pose[1] > y_before  # stopped at the wall's face (y=280)
    # the pusher's own contacts count too
    env.set_pose((100.0, 100.0, 0.0))
    _, _, _, _, info = env.step([250.0, 250.0, 250.0, 330.0])
    assert info["collisions"]["pusher_contacts"] >= 1 and info["collisions"]["steps"] == 2
    env.reset(seed=0)
    assert env.collisions["contacts"] == 0  # reset with the episode


def test_body_points_are_points_of_the_t_and_keypoints_are_among_them():
    env = make("push_t_obstacles")
    obs, _ = env.reset(seed=1)
    maps = env.body_point_maps()
    pts = maps @ obs.astype(float)
    kp = obs.reshape(4, 2)
    for k in kp:  # every keypoint is one of the points
        assert np.min(np.linalg.norm(pts - k, axis=1)) < 1e-3
    # every point lies inside the T's body (on its bar or stem axis)
    for p in pts:
        inside = [penetration(p, poly) > 0 or np.min(np.abs(p - poly).sum(1)) < 1e-3
                  for poly in env._t_polygons(env.pose)]
        assert any(inside) or np.min(np.linalg.norm(kp - p, axis=1)) < 1e-3


def test_pusher_points_run_along_the_push():
    env = make("push_t_obstacles")
    maps = env.pusher_point_maps(3)
    a = np.array([10.0, 20.0, 110.0, 60.0])
    assert np.allclose(maps @ a, [[10.0, 20.0], [60.0, 40.0], [110.0, 60.0]])


def test_bad_obstacles_are_refused():
    with pytest.raises(ValueError, match="convex"):
        PushTObstaclesEnv(obstacles=[[(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)]])
    with pytest.raises(ValueError, match="n_obstacles"):
        PushTObstaclesEnv(n_obstacles=3)


def test_the_default_scenes_are_those_of_before_the_presets():
    """The default ("gate") sampler draws as it did: seed 0's boxes, pinned from the committed
    closed-loop results (results/push_obstacles/closed_loop.json, scene seed 0)."""
    env = make("push_t_obstacles")
    env.reset(seed=0)
    assert env.scene == "gate" and env.gate is not None
    assert np.allclose(env.obstacles[0][0], [442.1158027317692, 94.83917704094492], atol=1e-9)
    assert np.allclose(env.obstacles[1][2], [118.85218837733943, 316.4550566305339], atol=1e-9)
    assert np.allclose(env.goal[:2], [353.11679754709553, 339.8327973976936], atol=1e-9)
    env = PushTObstaclesEnv(scene="gate", gap=(190.0, 230.0))  # an explicit option equal to the preset's
    env.reset(seed=0)
    assert np.allclose(env.obstacles[0][0], [442.1158027317692, 94.83917704094492], atol=1e-9)


@pytest.mark.parametrize("scene", ["narrow_gate", "offset_gate", "wall"])
def test_scene_presets_are_feasible_and_start_and_goal_clear(scene):
    env = make("push_t_obstacles", scene=scene)
    lo_gap, hi_gap = env.gap
    blocked = 0
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        assert info["collisions"]["contacts"] == 0 and len(env.obstacles) == 2
        gap = env.gate["gap"]
        assert lo_gap <= gap <= hi_gap and gap >= 160.0
        # the boxes' inner faces are the gap apart, across the start-goal line
        c0, c1 = (o.mean(0) for o in env.obstacles)
        inner = np.linalg.norm(c1 - c0) - 2 * env.half_size[1]
        assert inner == pytest.approx(gap, abs=1e-6)
        for pose in (env.pose, env.pose_of_keypoints(env.goal)):
            pts = env._body_points_of_pose(pose)
            assert all(penetration(pts, o, env.clearance - 1e-6).max() == 0 for o in env.obstacles)
        # the T fits through: in the opening with its bar across it keeps (gap - 120) / 2 from both boxes
        pts = env._body_points_of_pose(env.passage_pose())
        room = (gap - 120.0) / 2
        assert room >= 20.0
        assert all(penetration(pts, o, room - 1e-6).max() == 0 for o in env.obstacles)
        assert any(penetration(pts, o, room + 1.0).max() > 0 for o in env.obstacles)  # and no more
        # ... and the simulator agrees: the T placed there touches nothing
        env.set_pose(env.passage_pose())
        far = [5.0, 5.0, 5.0, 6.0] if env.pose[0] > 100 or env.pose[1] > 100 else [495.0, 495.0, 495.0, 494.0]
        _, _, _, _, info = env.step(far)
        assert info["collisions"]["contacts"] == 0
        if scene == "wall":
            # the wall runs past the workspace on both sides: no way around it
            assert all(np.any((o < 0) | (o > env.workspace)) for o in env.obstacles)
        else:
            assert all(np.all((o >= 0) & (o <= env.workspace)) for o in env.obstacles)
        blocked += env._blocks(env.pose, env.pose_of_keypoints(env.goal)[:2], env.obstacles)
    if env.blocked:  # offset scenes: the straight push from start to goal runs into a box, every time
        assert blocked == 12


def test_offset_scenes_put_the_gate_off_the_line_and_the_default_does_not_block():
    env = make("push_t_obstacles", scene="offset_gate")
    sides = set()
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        start, goal = env.pose[:2], env.pose_of_keypoints(env.goal)[:2]
        d = (goal - start) / np.linalg.norm(goal - start)
        off = np.dot(env.gate["centre"] - (start + goal) / 2, np.array([-d[1], d[0]]))
        assert 110.0 - 1e-6 <= abs(off) <= 150.0 + 1e-6
        sides.add(np.sign(off))
    assert sides == {-1.0, 1.0}
    env = make("push_t_obstacles")  # the default gate: near the line, most straight pushes pass
    free = 0
    for seed in range(12):
        env.reset(seed=seed)
        free += not env._blocks(env.pose, env.pose_of_keypoints(env.goal)[:2], env.obstacles)
    assert free >= 6


def test_bad_scene_options_are_refused():
    from nn2mip.envs.push_t_obstacles import SceneError
    from nn2mip.errors import Nn2mipError

    with pytest.raises(SceneError, match="unknown scene 'maze'"):
        PushTObstaclesEnv(scene="maze")
    with pytest.raises(Nn2mipError, match="positive"):
        PushTObstaclesEnv(scene="wall", gap=(0.0, 10.0))
    with pytest.raises(SceneError, match="does not let the T"):
        PushTObstaclesEnv(scene="narrow_gate", gap=(100.0, 170.0))
