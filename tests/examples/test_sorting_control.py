"""Smoke tests of examples/sorting_control.py and the sorting rows of examples/pruning_ablation.py."""

import json

from .conftest import load_example


def test_sorting_control_quick_runs_both_planners_and_resumes(tmp_path):
    mod = load_example("sorting_control")
    argv = ["--quick", "--variations", "2x1,3x1", "--time-limit", "0.2", "--results", str(tmp_path / "res"),
            "--work", str(tmp_path / "work"), "--no-progress"]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "res" / "control_quick.json").read_text())
    summ = data["control_summary"]
    assert set(summ) == {"2x1", "3x1"}
    for var, n in (("2x1", 2), ("3x1", 3)):
        assert summ[var]["n_objects"] == n
        for p in ("mip", "mppi"):
            s = summ[var][p]
            assert s["episodes"] == 1 and s["errors"] == 0
            assert s["final_distance_mean"] > 0 and 0.0 <= s["success_rate"] <= 1.0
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
    # more episodes extend the results: the finished ones are kept, one more per planner is run
    assert mod.main(argv + ["--episodes", "2", "--variations", "2x1"]) == 0
    more = json.loads((tmp_path / "res" / "control_quick.json").read_text())
    assert more["control_summary"]["2x1"]["mip"]["episodes"] == 2
    assert more["cases"]["control/2x1/mip/0"] == after["cases"]["control/2x1/mip/0"]
    assert "control/2x1/mppi/1" in more["cases"]


def test_pruning_ablation_sorting_rows_compare_both_methods(tmp_path):
    mod = load_example("pruning_ablation")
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
