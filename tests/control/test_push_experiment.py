"""examples/push_experiment.py's closed-loop stage machinery on a toy system: planners built
from the config's options, goal-by-goal resume of an episode log, compact MIP step stats."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

from nn2mip.control.toy import point_mass_env, point_mass_model

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("push_experiment", ROOT / "examples" / "push_experiment.py")
px = importlib.util.module_from_spec(spec)
sys.modules.setdefault("push_experiment", px)  # dataclasses look their module up there
spec.loader.exec_module(px)


def _setup(env):
    return {"state_dim": env.obs_dim, "action_dim": env.action_dim, "history": 1,
            "action_low": env.action_low, "action_high": env.action_high, "action_values": None,
            "state_bounds": (env.state_low - 1.0, env.state_high + 1.0)}


def _cfg(episodes):
    return px.Config(episodes=episodes, steps=2, horizon=2, time_limit=0.2, planners=("mip", "mppi"),
                     planner_options={"mppi": {"samples": 64}, "mip": {"warm_planner": "mppi", "warm_time": 0.05}})


def test_planners_take_the_config_options_and_the_mip_its_warm_sampler():
    env = point_mass_env()
    ps = px._planners(_cfg(1), ("mip", "mppi"), point_mass_model(), _setup(env), None)
    assert ps["mppi"].samples == 64 and ps["mppi"].time_budget == 0.2
    assert ps["mip"].warm_planner.samples == 64 and ps["mip"].warm_planner.time_budget == 0.05
    assert ps["mip"].time_limit == 0.2


def test_run_model_resumes_goal_by_goal(tmp_path):
    env, log = point_mass_env(), tmp_path / "episodes.json"
    cfg = _cfg(1)
    fp = px._fingerprint(cfg, 0, ("mip", "mppi"), False)
    ps = px._planners(cfg, ("mip", "mppi"), point_mass_model(), _setup(env), None)
    first = px.run_model(cfg, env, ps, log, fp)
    assert all(len(first["planners"][n]["episodes"]) == 1 for n in ps)
    saved = json.loads(log.read_text())
    cfg2 = _cfg(2)
    second = px.run_model(cfg2, env, ps, log, fp)  # same fingerprint: goal 1 kept, goal 2 run
    for n in ps:
        eps = second["planners"][n]["episodes"]
        assert len(eps) == 2 and eps[0] == saved["planners"][n]["episodes"][0]
        assert eps[1]["seed"] == 1000 + cfg2.seed + 1
    other = px._fingerprint(px.Config(**{**vars(cfg2), "horizon": 3}), 0, ("mip", "mppi"), False)
    third = px.run_model(_cfg(1), env, ps, log, other)  # another config: starts afresh
    assert len(third["planners"]["mip"]["episodes"]) == 1
    stats = px._mip_step_stats(second["planners"]["mip"]["episodes"])
    assert stats["steps"] == 4 and 0.0 <= stats["optimal_fraction"] <= 1.0
    assert stats["binaries_median"] is not None and np.isfinite(stats["step_seconds_median"])


def test_paired_ratio_interval_and_targets():
    fd = {"mip": [10.0, 20.0, 30.0, 40.0], "mppi": [20.0, 40.0, 60.0, 80.0]}
    p = px.paired(fd, "mip", "mppi", boot=200)
    assert p["ratio_mppi_over_mip"] == 2.0 and p["ratio_ci95"] == [2.0, 2.0] and p["mip_closer_fraction"] == 1.0
    result = {"config": {"horizon": 2, "time_limit": 1.0}, "models": {
        "24": {"summary": {"mip": {"distance_mean": 25.0}, "mppi": {"distance_mean": 50.0}},
               "final_distances": fd, "ratio_mppi_over_mip": 2.0,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.25, "step_seconds_median": 0.9}},
        "35": {"summary": {"mip": {"distance_mean": 30.0}, "mppi": {"distance_mean": 33.0}},
               "final_distances": {"mip": [30.0], "mppi": [33.0]}, "ratio_mppi_over_mip": 1.1,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.0, "step_seconds_median": 1.0}}}}
    t = px.add_paired(result)["targets"]
    assert t["best_model_relus"] == 24 and t["two_x_met"] and t["mip_optimal_fraction_le24"] == 0.25
    assert set(t["mip_step_seconds_median_le24"]) == {"24"}
