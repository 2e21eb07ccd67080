"""examples/rope_control.py --quick: rope MIP vs MPPI with the push trust region, beside PPO."""

import json

import numpy as np

from nn2mip.experiments.gym import rope as rope_control


def test_rope_center_map_is_the_keypoint_mean():
    from nn2mip.envs import make

    for k in (4, 8):
        env = make("rope", n_keypoints=k)
        obs, _ = env.reset(seed=k)
        C, c0 = env.center_map()
        obs = np.asarray(obs, float)
        np.testing.assert_allclose(C @ obs + c0, obs.reshape(-1, 2).mean(0), rtol=1e-12)


def test_quick_rope_run(tmp_path):
    mod = rope_control
    argv = ["--quick", "--results", str(tmp_path / "res"), "--work", str(tmp_path / "work"),
            "--policies", str(tmp_path / "pol"), "--no-progress"]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "res" / "rope_quick.json").read_text())
    assert (tmp_path / "res" / "rope_quick.png").read_bytes()[:4] == b"\x89PNG"
    assert data["settings"]["region_quantile"] == 0.95 and data["region"]["radius"][0] > 0
    cases = data["cases"]
    sparse = data["spectrum"][1]["relus"]
    assert set(cases) == {"ppo", "sac", "mip-0-relu32", "mppi-0-relu32", f"mip-1-relu{sparse}", f"mppi-1-relu{sparse}"}
    assert cases["ppo"]["interactions"] >= 64 and cases["sac"]["interactions"] >= 64
    for name, c in cases.items():
        # the return is minus the final mean keypoint distance (workspace 500)
        assert len(c["returns"]) == 1 and -800 < c["returns"][0] < 0, name
        # a tiny model may predict states out of bounds for every push in the region (an infeasible
        # MIP); that step is logged and falls back, and nothing else may go wrong
        assert c.get("errors", 0) == c.get("fallbacks", 0), name
        assert all(m.startswith("InfeasiblePlanError") for m in c["error_messages"]), (name, c["error_messages"])
    assert cases[f"mip-1-relu{sparse}"]["step_seconds_median"] > 0
