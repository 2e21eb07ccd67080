"""The obstacle experiment: statistics and the target on known records, the scene-following
planner wrapper, and a quick closed loop on a tiny model that writes its JSON and plot."""

import json

import numpy as np
import pytest
import torch

from nn2mip.experiments.obstacles import ObstaclesConfig, main, summarize, targets
from nn2mip.experiments.stats import paired_difference


def _rec(planner, seed, success, distance, contacts=0, entering=0):
    return {"planner": planner, "seed": seed, "success": success, "reached": success or contacts > 0,
            "distance": distance, "contacts": contacts, "contact_steps": contacts, "plans": 5,
            "plans_entering": entering, "max_plan_depth": float(entering), "step_seconds_median": 0.5,
            "fallbacks": 0, "errors": 0, "fallback_plans": 0, "fallback_plans_entering": 0,
            "fallback_plans_unaudited": 0}


def test_paired_difference_interval():
    a, b = np.ones(20), np.zeros(20)
    r = paired_difference(a, b, boot=500)
    assert r["difference"] == 1.0 and r["ci95"] == [1.0, 1.0] and r["excludes_zero"]
    r = paired_difference([1, 0] * 10, [0, 1] * 10, boot=500)
    assert r["difference"] == 0.0 and not r["excludes_zero"] and r["ci95"][0] < 0 < r["ci95"][1]
    with pytest.raises(ValueError, match="equal-length"):
        paired_difference([1, 0], [1])


def test_summary_and_target_read_the_records():
    recs = []
    for s in range(20):
        recs.append(_rec("mip", s, s < 12, 10.0 + s))
        recs.append(_rec("mppi", s, s < 4, 20.0 + s, contacts=int(s % 3 == 0), entering=int(s % 2)))
    summ = summarize(recs, ["mip", "mppi"], "mppi", boot=500)
    assert summ["goals"] == 20
    assert summ["planners"]["mip"]["success_rate"] == 0.6 and summ["planners"]["mppi"]["success_rate"] == 0.2
    assert summ["planners"]["mppi"]["episodes_with_contact"] == 7 and summ["planners"]["mppi"]["plans_entering"] == 10
    d = summ["paired"]["mip"]["success_minus_mppi"]
    assert d["difference"] == pytest.approx(0.4) and d["excludes_zero"]
    t = targets(summ)
    assert t["best_exact"] == "mip" and t["two_x"] and t["no_plan_enters"] and t["met"]
    recs[0]["plans_entering"] = 1  # one MIP plan entering an obstacle fails the target
    assert not targets(summarize(recs, ["mip", "mppi"], "mppi", boot=500))["met"]
    recs[0]["plans_entering"] = 0
    recs[2]["fallback_plans_entering"] = 1  # so does an executed fallback plan that enters one
    summ = summarize(recs, ["mip", "mppi"], "mppi", boot=500)
    assert summ["planners"]["mip"]["fallback_plans_entering"] == 1 and not targets(summ)["met"]
    recs[2]["fallback_plans_entering"] = 0
    del recs[4]["fallback_plans_entering"]  # a record without the audit: unknown, not clear
    summ = summarize(recs, ["mip", "mppi"], "mppi", boot=500)
    assert summ["planners"]["mip"]["fallback_plans_entering"] is None and not targets(summ)["no_plan_enters"]


def test_quick_closed_loop_writes_its_json_and_plot(tmp_path, monkeypatch):
    monkeypatch.setattr(ObstaclesConfig, "quick", classmethod(lambda cls: cls(
        transitions=300, hidden=(8, 8), rollout=2, epochs_initial=1, schedule=(4,), epochs_per_round=1, relus=4,
        goals=1, steps=2, time_limit=0.2, penalty_weight=10.0, tune_goals=0, planners=("mip", "mppi"), workers=1,
        boot=100)))
    out = tmp_path / "out"
    assert main(["--quick", "-o", str(out), "--model-dir", str(tmp_path / "model")]) == 0
    res = json.loads((out / "closed_loop.json").read_text())
    assert (out / "closed_loop.png").stat().st_size > 1000
    assert [r["planner"] for r in res["records"]] == ["mip", "mppi"]
    assert res["records"][0]["seed"] == res["records"][1]["seed"]  # the same scene for both
    assert len(res["scenes"]) == 1 and len(res["scenes"][0]["obstacles"]) == 2
    for r in res["records"]:
        assert r["steps"] >= 1 and len(r["centres"]) == r["steps"] + 1
        assert r["success"] == (r["reached"] and r["contacts"] == 0)
    # the MIP's plans are clear under the model (its rows are exact); the target is evaluated
    assert res["records"][0]["plans_entering"] == 0
    assert res["targets"]["evaluated"] and res["penalty_weight"] == 10.0
    assert res["planner_weights"] == {"mip": 1000.0, "mppi": 10.0}


def test_scene_planner_follows_the_env_obstacles():
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.envs import make
    from nn2mip.experiments.obstacles import ScenePlanner

    class Still:  # a planner that pushes nowhere
        name, state_dim, action_dim, history, last_stats = "still", 8, 4, 1, {}

        def reset(self):
            self.was_reset = True

        def plan(self, history, goal):
            return np.zeros((1, 4))

    env = make("push_t_obstacles")
    env.reset(seed=0)
    con = ObstacleConstraint(env.obstacles, env.body_point_maps(), margin=5.0)
    model = lambda x: x[..., :8]  # noqa: E731 - nothing moves
    p = ScenePlanner(Still(), env, con, model)
    obs, _ = env.reset(seed=1)
    p.reset()
    assert all(np.array_equal(a, b) for a, b in zip(con.polygons, env.obstacles)) and p.inner.was_reset
    p.plan((obs[None].astype(float), np.zeros((0, 4))), env.goal)
    assert p.audit[-1]["depth"] == 0.0  # the T starts clear and stays


def _part(first, goals, weight=10.0):
    from nn2mip.envs.push_t_obstacles import box

    cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(ObstaclesConfig(
        planners=("mip", "mppi"), first_goal=first, goals=goals, boot=200, scene="wall")).items()}
    recs, scenes = [], []
    for s in range(first, first + goals):
        for n in ("mip", "mppi"):
            r = _rec(n, s, success=(n == "mip" and s % 2 == 0), distance=5.0 + s)
            r["centres"] = [[100.0, 100.0], [150.0, 120.0 + s]]
            if n == "mip":
                r.update(statuses={"feasible": 4, "optimal": 1}, solver_plans=3, gaps=[0.5, 0.25],
                         solve_seconds=[0.9, 0.8], constraint_binaries_median=90.0, optimal_fraction=0.2)
            recs.append(r)
        scenes.append({"seed": s, "obstacles": [box((250.0, 250.0), (20.0, 40.0)).tolist()],
                       "goal": [300.0, 300.0, 420.0, 300.0, 360.0, 300.0, 360.0, 405.0], "start": [100.0, 100.0]})
    return {"config": cfg, "penalty_weight": weight, "records": recs, "scenes": scenes, "seconds": 1.0}


def test_merge_joins_the_parts_of_a_split_run(tmp_path):
    from nn2mip.experiments.obstacles import MergeError, merge

    paths = []
    for first, goals in ((0, 3), (3, 2)):
        paths.append(tmp_path / f"part{first}.json")
        paths[-1].write_text(json.dumps(_part(first, goals)))
    res = merge(paths, tmp_path, "closed_loop_wall")
    assert (tmp_path / "closed_loop_wall.png").stat().st_size > 1000
    on_disk = json.loads((tmp_path / "closed_loop_wall.json").read_text())
    assert on_disk["summary"] == json.loads(json.dumps(res["summary"]))
    assert [s["seed"] for s in res["scenes"]] == [0, 1, 2, 3, 4] and res["config"]["goals"] == 5
    pl = res["summary"]["planners"]
    assert res["summary"]["goals"] == 5 and pl["mip"]["success_rate"] == 0.6 and pl["mppi"]["success_rate"] == 0.0
    # the MIP's per-step solve statistics, summed over every plan of both parts
    solve = pl["mip"]["solve"]
    assert solve["statuses"] == {"feasible": 20, "optimal": 5} and solve["solver_plan_fraction"] == 15 / 25
    assert solve["gap_median"] == pytest.approx(0.375) and solve["solve_seconds_median"] == pytest.approx(0.85)
    assert "solve" not in pl["mppi"]
    assert res["summary"]["paired"]["mip"]["success_minus_mppi"]["difference"] == pytest.approx(0.6)
    slim = merge(paths, tmp_path / "slim", "closed_loop_wall", slim=True)
    assert slim["summary"] == res["summary"] and all("centres" not in r for r in slim["records"])
    assert sum("obstacles" in sc for sc in slim["scenes"]) == 1  # the plotted scene's polygons only
    again = summarize(slim["records"], ["mip", "mppi"], "mppi", boot=200)  # the scalars suffice
    assert again["paired"] == res["summary"]["paired"]
    # parts that overlap, or come from different settings, are refused
    (tmp_path / "dup.json").write_text(json.dumps(_part(2, 2)))
    with pytest.raises(MergeError, match="share goals"):
        merge([paths[0], tmp_path / "dup.json"], tmp_path, "x")
    (tmp_path / "other.json").write_text(json.dumps(_part(5, 2, weight=100.0)))
    with pytest.raises(MergeError, match="differ"):
        merge([paths[0], tmp_path / "other.json"], tmp_path, "x")


def test_the_config_picks_the_scene_and_the_results_file():
    from nn2mip.experiments.obstacles import result_name, scene_env

    cfg = ObstaclesConfig(scene="wall", gap=(240.0, 270.0), shift=(100.0, 110.0))
    env = scene_env(cfg)
    assert (env.scene, env.gap, env.shift, env.inside) == ("wall", (240.0, 270.0), (100.0, 110.0), False)
    env.reset(seed=0)
    assert 240.0 <= env.gate["gap"] <= 270.0
    assert result_name(cfg) == "closed_loop_wall" and result_name(ObstaclesConfig()) == "closed_loop"
    assert scene_env(ObstaclesConfig()).gap == (190.0, 230.0)  # the default gate
    env = scene_env(ObstaclesConfig(scene="wall", distance=(260.0, 300.0), clearance=50.0))
    assert (env.distance, env.clearance) == ((260.0, 300.0), 50.0)
    obs, _ = env.reset(seed=1)
    assert 260.0 <= np.linalg.norm(env.pose[:2] - env.pose_of_keypoints(env.goal)[:2]) <= 300.0


def test_scene_planner_audits_the_fallback_plan_after_a_failed_call():
    from nn2mip.control.base import PlanningError
    from nn2mip.control.mpc import run_episode
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.envs import make
    from nn2mip.experiments.obstacles import ScenePlanner, episode_record

    class FailsOnCall:  # plans a push toward an obstacle, then fails on the calls in `fail`
        name, state_dim, action_dim, history, last_stats = "flaky", 8, 4, 1, {}
        action_values, action_low, action_high = None, np.zeros(4), np.full(4, 512.0)

        def __init__(self, fail, plan):
            self.fail, self.calls, self.fixed = set(fail), 0, plan

        def reset(self):
            self.calls = 0

        def plan(self, history, goal):
            self.calls += 1
            if self.calls in self.fail:
                raise PlanningError("no plan")
            return self.fixed

    env = make("push_t_obstacles")
    env.reset(seed=0)
    con = ObstacleConstraint(env.obstacles, env.body_point_maps(), margin=5.0)
    # a model that moves the T by the push's end - start: the plan's second action enters an obstacle
    centre = np.asarray(env.obstacles[0], float).mean(0)

    def model(x):
        x = torch.as_tensor(x)
        s, a = x[..., :8], x[..., 8:12]
        return s + (a[..., 2:4] - a[..., 0:2]).repeat(*([1] * (s.dim() - 1)), 4)

    obs, _ = env.reset(seed=0)
    t_centre = np.asarray(obs, float).reshape(4, 2).mean(0)
    towards = np.concatenate([t_centre, t_centre + (centre - t_centre)])  # one push onto the obstacle's centre
    plan = np.stack([np.concatenate([t_centre, t_centre]), towards])  # stand still, then push in
    p = ScenePlanner(FailsOnCall({2}, plan), env, con, model)
    ep = run_episode(env, p, steps=3, seed=0)
    assert ep["fallbacks"] == 1 and [a["fallback"] for a in p.audit] == [False, True, False]
    # the first plan stands still for one step, then pushes in: it enters; so does its shift
    assert p.audit[0]["depth"] > 0 and p.audit[1]["depth"] > 0
    rec = episode_record(env, p, ep, [obs] * (len(ep["steps"]) + 1))
    assert rec["plans"] == 2 and rec["fallback_plans"] == 1 and rec["fallback_plans_entering"] == 1
    assert rec["fallback_plans_unaudited"] == 0
    # a failure on the first call has no previous plan: the loop takes a random action, unaudited
    p = ScenePlanner(FailsOnCall({1}, plan), env, con, model)
    ep = run_episode(env, p, steps=2, seed=0)
    assert p.audit[0]["fallback"] and p.audit[0]["depth"] is None
    rec = episode_record(env, p, ep, [obs] * (len(ep["steps"]) + 1))
    assert rec["fallback_plans_unaudited"] == 1 and rec["plans"] == 1
