"""Smoke test of examples/pruning_ablation.py at tiny settings: both methods at every budget."""

import json

from nn2mip.experiments import ablation

from .conftest import TINY
from .test_prediction import _trained_stages


def test_pruning_ablation_compares_both_methods_at_the_same_budgets(tmp_path, shared_work):
    mod = ablation
    argv = TINY + ["--tasks", "push_t,sorting", "--results", str(tmp_path), "--work", str(shared_work)]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "pruning_quick.json").read_text())
    png = (tmp_path / "pruning_quick.png").read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) < 300_000
    assert "sorting" in data["not_covered"] and "GNN" in data["not_covered"]["sorting"]
    cases = data["cases"]
    full = cases["push_t/ours/full"]
    # both methods start from the same full model
    assert cases["push_t/l1_prune/full"]["one_step_pct"] == full["one_step_pct"]
    for b in (12, 6):
        ours, l1 = cases[f"push_t/ours/relu{b}"], cases[f"push_t/l1_prune/relu{b}"]
        assert l1["relu_count"] == b  # pruning keeps exactly the budget's units
        assert ours["relu_count"] <= b
        for e in (ours, l1):
            assert e["one_step_pct"] > 0 and e["horizon_step_pct"] > 0 and e["val_rollout_loss"] > 0
    # L1 pruning also ran at every ReLU count our models ended with: the same-count comparison
    l1 = {e["relu_count"] for n, e in cases.items() if n.startswith("push_t/l1_prune/relu")}
    ours = {e["relu_count"] for n, e in cases.items() if n.startswith("push_t/ours/relu")}
    assert {12, 6} | {n for n in ours if n > 0} == l1
    rows = {r["relus"]: r for r in data["table"]}
    assert set(rows) == {12, 6} and all({"ours", "l1_prune"} <= set(r) for r in rows.values())
    for r in rows.values():
        if r["ours"]["relu_count"] > 0:
            assert r["l1_prune_same_count"]["relu_count"] == r["ours"]["relu_count"]


def test_pruning_ablation_closed_loop_runs_mip_mpc_with_both_models(tmp_path, shared_work):
    mod = ablation
    argv = [a for a in TINY] + ["--tasks", "push_t", "--results", str(tmp_path), "--work", str(shared_work),
                                "--region-quantile", "0.95",
                                "--closed-loop", "--episodes", "1", "--steps", "1", "--mpc-horizon", "2",
                                "--time-limit", "1"]
    argv[argv.index("12,6") ] = "8"  # one budget keeps the MIP part to a few seconds
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "pruning_quick.json").read_text())
    cl = data["cases"]["push_t/closed_loop/relu8"]
    for method in ("ours", "l1_prune"):
        s = cl["summary"][method]
        assert s["episodes"] == 1 and s["errors"] == 0
        assert s["distance_mean"] >= 0 and s["initial_distance_mean"] > 0
    # the planned pushes are restricted to the data's push trust region (fitted on the training data)
    assert cl["region"] is not None and all(r > 0 for r in cl["region"]["radius"])
    # both planners start from the same state and goal
    assert cl["summary"]["ours"]["initial_distance_mean"] == cl["summary"]["l1_prune"]["initial_distance_mean"]
    assert data["table"][0]["closed_loop_final_distance"].keys() == {"ours", "l1_prune"}


def test_pruning_ablation_on_an_existing_spectrum_prunes_its_full_model_and_runs_the_push_protocol(tmp_path,
                                                                                                   shared_work):
    """--spectrum/--data: 'ours' is the given spectrum, L1 prunes its full model exactly as the trained
    chain does (same numbers); --protocol push_experiment runs push_experiment.py's planners and region."""
    mod = ablation
    assert mod.main(TINY + ["--tasks", "push_t", "--results", str(tmp_path / "trained"),
                            "--work", str(shared_work)]) == 0
    trained = json.loads((tmp_path / "trained" / "pruning_quick.json").read_text())["cases"]
    data, spec = _trained_stages(shared_work)
    work = tmp_path / "work"
    argv = ["--quick", "--horizon", "4", "--epochs-per-round", "1", "--no-progress", "--tasks", "push_t",
            "--spectrum", str(spec), "--data", str(data), "--name", "given", "--results", str(tmp_path / "given"),
            "--work", str(work), "--closed-loop", "--protocol", "push_experiment", "--episodes", "1", "--steps", "1",
            "--time-limit", "0.5"]
    assert mod.main(argv) == 0
    res = json.loads((tmp_path / "given" / "pruning_given.json").read_text())
    assert (tmp_path / "given" / "pruning_given.png").read_bytes()[:4] == b"\x89PNG"
    cases = res["cases"]
    # ours is the given spectrum; L1 pruning of its (gated, all-ReLU) full model reproduces the trained chain's
    for name, e in trained.items():
        assert cases[name]["percentiles_pct"] == e["percentiles_pct"], name
        assert cases[name]["relu_count"] == e["relu_count"], name
    for b in (12, 6):
        cl = cases[f"push_t/closed_loop/relu{b}"]
        assert cl["goals"] == 1 and cl["settings"]["protocol"] == "push_experiment"
        assert cl["settings"]["horizon"] == 2 and cl["settings"]["time_limit"] == 0.5  # Config's H, our limit
        assert cl["settings"]["planner_options"]["mip"]["warm_planner"] == "mppi"  # the MIP as push_experiment runs it
        assert cl["region"]["end_radius"] == [25.0, 25.0]
        assert cl["relu_counts"]["l1_prune"] == b and cl["relu_counts"]["ours"] <= b
        s = {m: cl["summary"][m] for m in ("ours", "l1_prune")}
        assert s["ours"]["initial_distance_mean"] == s["l1_prune"]["initial_distance_mean"] > 0  # same goal
        assert all(v["errors"] == 0 and v["distance_mean"] >= 0 for v in s.values())
        assert cl["paired"]["goals"] == 1
        assert (work / "push_t" / "spectrum" / f"closed_loop_relu{b}.json").exists()  # the resumable episode log
    # a rerun finds every case done: nothing is planned again
    before = (tmp_path / "given" / "pruning_given.json").read_text()
    assert mod.main(argv) == 0
    after = json.loads((tmp_path / "given" / "pruning_given.json").read_text())
    assert after["cases"] == json.loads(before)["cases"]
