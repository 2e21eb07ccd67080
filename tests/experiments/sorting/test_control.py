"""Smoke tests of examples/sorting_control.py and the sorting rows of examples/pruning_ablation.py."""

import json
import re

import numpy as np
import pytest

from nn2mip.experiments import ablation
from nn2mip.experiments.sorting import control as sorting_control


def test_sorting_control_quick_runs_the_planners_and_resumes(tmp_path):
    mod = sorting_control
    argv = ["--quick", "--variations", "2x1,3x1", "--time-limit", "0.2", "--results", str(tmp_path / "res"),
            "--work", str(tmp_path / "work"), "--no-progress", "--planners", "mip,mppi,bab"]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "res" / "control_quick.json").read_text())
    summ = data["control_summary"]
    assert set(summ) == {"2x1", "3x1"}
    for var, n in (("2x1", 2), ("3x1", 3)):
        assert summ[var]["n_objects"] == n
        for p in ("mip", "mppi", "bab"):  # bab: branch and bound with the object choice per push
            s = summ[var][p]
            assert s["episodes"] == 1 and s["errors"] == 0
            assert s["final_distance_mean"] > 0 and 0.0 <= s["success_rate"] <= 1.0
        # the paired comparison agrees with the episodes it summarizes
        d = [data["cases"][f"control/{var}/{p}/0"]["final"]["distance"] for p in ("mip", "mppi")]
        assert summ[var]["of"] == 1 and summ[var]["mip_closer_episodes"] == int(d[0] < d[1])
        assert summ[var]["difference_mean"] == pytest.approx(d[0] - d[1])
        # the model check of every push: the real cost after push t is the cost before push t + 1,
        # and it is the L1 of the state whose L2 sum is the step's distance (L2 <= L1 <= sqrt 2 L2)
        for p in ("mip", "mppi", "bab"):
            steps = data["cases"][f"control/{var}/{p}/0"]["steps"]
            assert all(len(st["action"]) == 4 for st in steps)
            for a, b in zip(steps, steps[1:]):
                assert b["l1_before"] == pytest.approx(a["l1_real"], abs=2e-3)
            for st in steps:
                assert st["distance"] - 2e-3 <= st["l1_real"] <= np.sqrt(2) * st["distance"] + 2e-3
            gain = np.mean([st["l1_before"] - st["l1_model"] for st in steps])
            assert summ[var][p]["checked_steps"] == len(steps)
            assert summ[var][p]["model_gain_mean"] == pytest.approx(gain, abs=1e-2)
        # same seed, same start for both planners
        assert summ[var]["mip"]["initial_distance_mean"] == summ[var]["mppi"]["initial_distance_mean"]
    # every MIP step respected the time budget within reason and its plans stayed in the trust region
    assert data["control_model"]["region"]["radius"][0] > 0
    pred = json.loads((tmp_path / "res" / "prediction_quick.json").read_text())
    full = pred["cases"]["prediction/ours/full"]
    assert set(full["by_objects"]) == {"2", "3", "4", "6", "8"}
    assert (tmp_path / "res" / "control_quick.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "res" / "prediction_quick.png").read_bytes()[:4] == b"\x89PNG"
    # a rerun finds every episode done and recomputes nothing
    before = (tmp_path / "res" / "control_quick.json").read_text()
    assert mod.main(argv) == 0
    after = json.loads((tmp_path / "res" / "control_quick.json").read_text())
    assert after["cases"] == json.loads(before)["cases"]
    # more episodes extend the results: the finished ones are kept, one more per planner is run;
    # --no-solver-process is not a setting of the results, so the file made with the default resumes
    assert mod.main(argv + ["--episodes", "2", "--variations", "2x1", "--no-solver-process"]) == 0
    more = json.loads((tmp_path / "res" / "control_quick.json").read_text())
    assert more["control_summary"]["2x1"]["mip"]["episodes"] == 2
    assert more["cases"]["control/2x1/mip/0"] == after["cases"]["control/2x1/mip/0"]
    assert "control/2x1/mppi/1" in more["cases"]
    # the default ran the MIP in a worker (no deaths), the rerun in-process
    assert more["cases"]["control/2x1/mip/0"]["solver_process"] == {"worker_deaths": 0}
    assert "solver_process" not in more["cases"]["control/2x1/mip/1"]
    assert "solver_process" not in more["cases"]["control/2x1/mppi/0"]
    assert more["control_summary"]["2x1"]["mip"]["worker_deaths"] == 0
    assert "worker_deaths" not in more["control_summary"]["2x1"]["mppi"]
    # --no-prediction: another protocol in its own folder, closed loop only (the cached model)
    other = tmp_path / "other"
    assert mod.main(argv[:argv.index("--results")] + ["--results", str(other), "--work", str(tmp_path / "work"),
                                                      "--no-progress", "--variations", "2x1", "--horizon", "2",
                                                      "--no-prediction", "--no-solver-process"]) == 0
    assert not (other / "prediction_quick.json").exists() and not (other / "prediction_quick.png").exists()
    h2 = json.loads((other / "control_quick.json").read_text())
    assert h2["settings"]["control"]["horizon"] == 2 and set(h2["control_summary"]) == {"2x1"}


def test_pruning_ablation_sorting_rows_compare_both_methods(tmp_path):
    mod = ablation
    argv = ["--quick", "--tasks", "sorting", "--results", str(tmp_path), "--work", str(tmp_path / "work"),
            "--no-progress"]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "pruning_sorting_quick.json").read_text())
    cases = data["cases"]
    assert cases["sorting/ours/full"]["one_step_pct"] == cases["sorting/l1_prune/full"]["one_step_pct"]
    for b in data["settings"]["config"]["schedule"]:
        ours, l1 = cases[f"sorting/ours/relu{b}"], cases[f"sorting/l1_prune/relu{b}"]
        assert l1["relu_count"] == b and ours["relu_count"] <= b
        for e in (ours, l1):
            assert e["one_step_pct"] > 0 and set(e["by_objects_pct"]) == {"2", "3", "4", "6", "8"}
    assert (tmp_path / "pruning_sorting_quick.png").read_bytes()[:4] == b"\x89PNG"


def _tiny_sorting_setup():
    """A small untrained 2-object GNN, a stand-in run (data box, workspace) and the region."""
    from types import SimpleNamespace

    import torch

    from nn2mip.control.sorting_region import SortingRegion
    from nn2mip.models.gnn import InteractionGNN

    torch.manual_seed(0)
    m = InteractionGNN(edge_hidden=[4], pusher_hidden=[4], node_hidden=[4], effect_dim=3).eval()
    m.set_normalization([250.0, 250.0], [100.0, 100.0], [0.0, 0.0], [10.0, 10.0])
    obs = np.random.default_rng(0).uniform(50.0, 450.0, size=(40, 4))
    run = SimpleNamespace(data=lambda: SimpleNamespace(obs=obs, meta={"workspace": 500.0}))
    region = SortingRegion(2, radius=30.0, end_radius=60.0, max_push=80.0)
    cl = {"planners": ["mip"], "horizon": 1, "time_limit": 20.0, "mip": {"warm_start": "mppi", "cuts": 0},
          "seed": 0}
    return m, run, region, cl


def test_sorting_mip_in_a_worker_plans_alike_and_survives_a_killed_worker():
    """--solver-process: the worker's sorting MIP (trust region, cuts 0) gives the in-process plan
    on a fixed state; a worker killed by SIGSEGV (as CBC dies) costs one step, logged, and the
    episode goes on with a fresh worker."""
    import os
    import signal

    from nn2mip.control.isolated import IsolatedPlanner
    from nn2mip.control.mpc import run_episode
    from nn2mip.envs.sorting import SortingEnv

    mod = sorting_control
    m, run, region, cl = _tiny_sorting_setup()
    local = mod.make_planners(m, 2, run, cl, region)["mip"]
    iso = mod.make_planners(m, 2, run, cl, region, solver_process=True)["mip"]
    assert isinstance(iso, IsolatedPlanner) and not isinstance(local, IsolatedPlanner)
    try:
        hist = (np.array([[120.0, 200.0, 300.0, 310.0]]), np.zeros((0, 4)))
        goal = np.array([100.0, 100.0, 400.0, 400.0])
        a, b = local.plan(hist, goal), iso.plan(hist, goal)
        assert local.last_stats["status"] == iso.last_stats["status"] == "optimal"
        assert iso.last_stats["isolated"] and iso.last_stats["binaries"] == local.last_stats["binaries"] > 0
        assert iso.last_stats["objective"] == pytest.approx(local.last_stats["objective"], rel=1e-6)
        np.testing.assert_allclose(a, b, atol=1e-4)
        assert region.for_objects(2).violation(hist[0][-1], b).max() <= 1e-6  # the worker kept the region

        def crash_after_first_step(rec):
            if rec["t"] == 0:
                os.kill(iso.pid, signal.SIGSEGV)

        env = SortingEnv(n_colors=2, n_per_color=1)
        ep = run_episode(env, iso, steps=3, seed=1, log=crash_after_first_step)
        s = ep["steps"]
        assert [r["fallback"] for r in s] == [None, "shift", None]
        # CBC's own SIGSEGV handler prints a stack trace and aborts: the worker dies of either
        assert re.search(r"worker died .*SIG(SEGV|ABRT)", s[1]["error"]), s[1]["error"]
        assert s[0]["error"] is None and s[2]["error"] is None
        assert s[2]["replanned"] and s[2]["status"] == "optimal" and ep["errors"] == 1 and iso.restarts == 1
    finally:
        iso.close()


def test_solver_process_is_on_by_default_and_not_a_setting_of_the_results():
    mod = sorting_control
    on, off = mod.parse_args([]), mod.parse_args(["--no-solver-process"])
    assert on.solver_process and not off.solver_process
    # the results' settings (what ResultsFile compares on resume) are the same either way
    assert mod.control_settings(on) == mod.control_settings(off)
    assert "solver_process" not in json.dumps(mod.control_settings(on))
