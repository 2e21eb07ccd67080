"""examples/sorting_vs_rl.py: the starts of the recorded sorting closed loop, and a tiny end-to-end run.

The recorded episodes are tests/examples/data/sorting_control_sample.json (the first 3
episodes of each variation and planner of sorting_control.py's default run): the
script's episode setup must reproduce every recorded start of every variation, and a wrong
seed must be caught.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from nn2mip.experiments.rl import sorting as sorting_vs_rl

CONTROL = Path(__file__).resolve().parent / "sorting_control_sample.json"


@pytest.fixture(scope="module")
def script():
    return sorting_vs_rl


def _starts(script, control, var, seeds):
    """Episode-log stand-ins: the initial distance of a fresh SortingEnv reset with each seed."""
    from nn2mip.envs import make

    nc, npc = script.parse_variation(var)
    env = make("sorting", n_colors=nc, n_per_color=npc)
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        out.append({"seed": s, "initial_metrics": env.metrics(obs, env.sample_goal())})
    return out


def test_every_recorded_start_is_reproduced_and_a_wrong_seed_is_caught(script):
    control = script.load_control(CONTROL)
    assert set(control["episodes"]) == {"2x1", "3x1", "2x2", "3x2", "2x3", "2x4"}
    for var, planners in control["episodes"].items():
        nc, npc = script.parse_variation(var)
        n = len(planners["mip"])
        rec = script.recorded_for(control, var, n)
        seeds = script.episode_seeds(control["seed"], nc * npc, n)
        assert [e["seed"] for e in rec["mip"]] == seeds == [e["seed"] for e in rec["mppi"]]
        script.check_same_starts(_starts(script, control, var, seeds), rec, var)
        with pytest.raises(script.StartMismatchError, match=f"{var} seed"):
            script.check_same_starts(_starts(script, control, var, [s + 1 for s in seeds]), rec, var)
    # a seed that is right but a start that is not (another variation's layout) is caught too
    rec = script.recorded_for(control, "2x1", 3)
    wrong = _starts(script, control, "3x1", script.episode_seeds(control["seed"], 2, 3))
    with pytest.raises(script.StartMismatchError):
        script.check_same_starts(wrong, rec, "2x1")
    assert script.episode_steps(control["steps_per_object"], 4) == 8


def test_quick_run_end_to_end(script, tmp_path):
    pol, out = tmp_path / "policies", tmp_path / "out"
    args = ["--quick", "--control", str(CONTROL), "--policies", str(pol), "--out", str(out), "--boot", "200", "--budget", "128",
            "--no-progress"]
    assert script.main(args + ["--no-train"]) == 2 and not pol.exists()  # nothing saved, nothing trained
    assert script.main(args) == 0
    assert sorted(p.name for p in pol.glob("*.zip")) == ["sorting2x1_ppo_128_seed0.zip", "sorting2x1_sac_128_seed0.zip"]
    res = json.loads((out / "sorting_same_starts_quick.json").read_text())
    assert (out / "sorting_same_starts_quick.png").stat().st_size > 0
    v = res["variations"]["2x1"]
    assert v["starts_checked"] and v["steps"] == 4 and v["seeds"] == [2000, 2001] and not v["missing_policies"]
    assert res["scale"]["episodes"] == {"2x1": 2}
    rec = json.loads(CONTROL.read_text())["cases"]
    for p in ("mip", "mppi"):
        finals = [rec[f"control/2x1/{p}/{k}"]["final"]["distance"] for k in range(2)]
        assert v["recorded"][p]["final_distances"] == finals
        for a in ("ppo", "sac"):
            q = v["paired"][a][p]
            assert q["goals"] == 2
            assert q[f"ratio_{a}_over_{p}"] == pytest.approx(np.mean(v["rl"][a]["final_distances"]) / np.mean(finals))
    for a in ("ppo", "sac"):
        r = v["rl"][a]
        assert r["interactions"] >= 128 and r["trained_in_this_run"] and r["summary"]["pushes_mean"] <= 4
        assert r["initial_distances"] == pytest.approx([rec[f"control/2x1/mip/{k}"]["initial"]["distance"]
                                                        for k in range(2)], abs=1e-2)
    assert "NOT the model-based budget" in res["budget"]["statement"]
    # outputs are not overwritten without --force; with it the saved policies are loaded and act alike
    assert script.main(args) == 2
    assert script.main(args + ["--force"]) == 0
    again = json.loads((out / "sorting_same_starts_quick.json").read_text())["variations"]["2x1"]["rl"]
    for a in ("ppo", "sac"):
        assert not again[a]["trained_in_this_run"]
        assert again[a]["final_distances"] == v["rl"][a]["final_distances"]
    # --no-train leaves a missing policy out and says so
    (pol / "sorting2x1_sac_128_seed0.zip").unlink()
    assert script.main(args + ["--force", "--no-train"]) == 0
    v = json.loads((out / "sorting_same_starts_quick.json").read_text())["variations"]["2x1"]
    assert set(v["rl"]) == {"ppo"} and v["missing_policies"] == [str(pol / "sorting2x1_sac_128_seed0.zip")]


def test_unknown_variation_is_refused(script, tmp_path):
    assert script.main(["--quick", "--control", str(CONTROL), "--variations", "3x4", "--policies",
                        str(tmp_path), "--out", str(tmp_path)]) == 2


def test_budget_per_algorithm_and_variation(script):
    args = script.parse(["--budget", "60000", "--sac-budget", "2x2=30000,3x1=5000"])
    assert script.budget_of(args, "ppo", "2x2") == 60000 and script.budget_of(args, "sac", "2x1") == 60000
    assert script.budget_of(args, "sac", "2x2") == 30000 and script.budget_of(args, "sac", "3x1") == 5000
    args = script.parse(["--budget", "60000", "--sac-budget", "20000"])
    assert script.budget_of(args, "sac", "2x4") == 20000 and script.budget_of(args, "ppo", "2x4") == 60000
    assert script.policy_path(args, "2x4", "sac").name == "sorting2x4_sac_20000_seed0.zip"
