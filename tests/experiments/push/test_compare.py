"""nn2mip.experiments.push.compare: run_model: the closed loop's episode log resumed goal by goal."""

import json

import numpy as np

from nn2mip.control.toy import point_mass_env, point_mass_model
from nn2mip.experiments.push.compare import fingerprint, mip_step_stats, run_model
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.planners import build_planners

from .conftest import toy_config, toy_setup


def test_run_model_resumes_goal_by_goal(tmp_path):
    env, log = point_mass_env(), tmp_path / "episodes.json"
    cfg = toy_config(1)
    fp = fingerprint(cfg, 0, ("mip", "mppi"), False)
    ps = build_planners(cfg, ("mip", "mppi"), point_mass_model(), toy_setup(env), None)
    first = run_model(cfg, env, ps, log, fp)
    assert all(len(first["planners"][n]["episodes"]) == 1 for n in ps)
    saved = json.loads(log.read_text())
    cfg2 = toy_config(2)
    second = run_model(cfg2, env, ps, log, fp)  # same fingerprint: goal 1 kept, goal 2 run
    for n in ps:
        eps = second["planners"][n]["episodes"]
        assert len(eps) == 2 and eps[0] == saved["planners"][n]["episodes"][0]
        assert eps[1]["seed"] == 1000 + cfg2.seed + 1
    other = fingerprint(Config(**{**vars(cfg2), "horizon": 3}), 0, ("mip", "mppi"), False)
    before = log.read_text()
    third = run_model(toy_config(1), env, ps, log, other)  # another config: starts afresh ...
    assert len(third["planners"]["mip"]["episodes"]) == 1
    aside = list(tmp_path.glob("episodes.replaced-*.json"))  # ... and the other protocol's log is kept
    assert len(aside) == 1 and aside[0].read_text() == before
    assert json.loads(log.read_text())["meta"] == other
    stats = mip_step_stats(second["planners"]["mip"]["episodes"])
    assert stats["steps"] == 4 and 0.0 <= stats["optimal_fraction"] <= 1.0
    assert stats["binaries_median"] is not None and np.isfinite(stats["step_seconds_median"])
