"""Smoke test of examples/pruning_ablation.py at tiny settings: both methods at every budget."""

import json

from .conftest import TINY, load_example


def test_pruning_ablation_compares_both_methods_at_the_same_budgets(tmp_path, shared_work):
    mod = load_example("pruning_ablation")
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
    mod = load_example("pruning_ablation")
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
