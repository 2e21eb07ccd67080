"""nn2mip.experiments.rl.push (examples/push_vs_rl.py) on 2 goals with a tiny PPO policy trained here.

The recorded "planner" episodes come from push_experiment's own ``run_model`` (its episode
setup, not a copy of it), run with the same tiny policy: the script must then reproduce
them exactly -- same seeds, goals, start distances and, the policy being deterministic,
the same final distances (paired ratio 1, every goal a tie).
"""

import json

import numpy as np
import pytest

from nn2mip.experiments.push.compare import run_model
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.rl import push as push_vs_rl

GOALS = 2


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from nn2mip.baselines.rl import PolicyPlanner, RLSettings, RLTaskEnv, train_rl
    from nn2mip.envs import make

    tmp = tmp_path_factory.mktemp("push_vs_rl")
    script = push_vs_rl
    policy = train_rl("push_t", "ppo", budget=128, seed=0, progress=False, out_dir=tmp / "policies")
    cfg = Config()
    cfg.episodes = GOALS
    planner = PolicyPlanner(policy, RLTaskEnv(make("push_t"), RLSettings(**policy.nn2mip_info["settings"])),
                            name="ppo")
    run = tmp / "run"
    run.mkdir()
    log = run / f"episodes_relu24_h{cfg.horizon}.json"
    run_model(cfg, make("push_t"), {"mip": planner}, log,
                 {"seed": cfg.seed, "steps": cfg.steps, "horizon": cfg.horizon})
    zips = list((tmp / "policies").glob("*.zip"))
    args = ["--quick", "--algos", "ppo", "--ppo", str(zips[0]), "--run", str(run), "--models", "24",
            "--comparison", str(tmp / "none.json"), "--out", str(tmp / "out"), "--boot", "200"]
    return script, args, tmp, log


def test_same_goals_and_schema(setup):
    script, args, tmp, log = setup
    assert script.main(args) == 0
    res = json.loads((tmp / "out" / "push_same_goals_quick.json").read_text())
    assert (tmp / "out" / "push_same_goals_quick.png").stat().st_size > 0
    rec = json.loads(log.read_text())["planners"]["mip"]["episodes"]
    ppo = res["rl"]["ppo"]
    assert res["same_episodes_checked"] is True
    assert ppo["seeds"] == [e["seed"] for e in rec] == [1000 + k for k in range(GOALS)]
    np.testing.assert_allclose(ppo["goals"], [e["goal"] for e in rec], rtol=0, atol=1e-12)
    assert ppo["goals"][0] != ppo["goals"][1]
    assert ppo["initial_distances"] == pytest.approx([e["initial_metrics"]["distance"] for e in rec], abs=1e-9)
    # same deterministic policy, same episodes: the same final distances, to the last digit
    assert ppo["final_distances"] == pytest.approx([e["metrics"]["distance"] for e in rec], abs=1e-9)
    p = res["paired"]["24"]["mip"]["ppo"]
    assert p["goals"] == GOALS and p["ratio_ppo_over_mip"] == pytest.approx(1.0) and p["tie_fraction"] == 1.0
    assert set(res) >= {"generator", "command", "machine", "scale", "budget", "rl", "recorded", "paired",
                        "rl_own_episode_length", "initial_distance_mean"}
    assert res["scale"]["goals"] == GOALS and res["scale"]["pushes_per_goal"] == 10
    assert res["budget"]["rl"]["ppo"] == ppo["interactions"] >= 128
    assert res["recorded"]["24"]["mip"]["final_distances"] == ppo["final_distances"]


def test_refuses_to_overwrite(setup, capsys):
    script, args, tmp, _ = setup
    path = tmp / "out" / "push_same_goals_quick.json"
    if not path.exists():
        assert script.main(args) == 0
    before = path.read_bytes()
    assert script.main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert script.main(args + ["--force"]) == 0


def test_other_goals_are_refused(setup):
    script, args, tmp, log = setup
    bad = tmp / "bad_run"
    bad.mkdir(exist_ok=True)
    data = json.loads(log.read_text())
    data["planners"]["mip"]["episodes"][1]["goal"][0] += 1.0
    (bad / log.name).write_text(json.dumps(data))
    i = args.index("--run")
    argv = args[:i + 1] + [str(bad)] + args[i + 2:] + ["--out", str(tmp / "out_bad")]
    with pytest.raises(SystemExit, match="start/goal differ"):
        script.main(argv)
