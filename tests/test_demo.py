"""The front door: ``nn2mip demo --quick`` runs the pushing pipeline end to end."""

import json

from nn2mip.cli import main


def test_quick_push_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    budgets = summary["config"]["schedule"]
    counts = summary["spectrum"]["relu_counts"]
    assert len(counts) == len(budgets) + 1
    assert all(n <= b for n, b in zip(counts[1:], budgets))
    # the compiled sparse model: the default passes never add binaries to the naive build
    assert summary["compiled"]["default"]["binaries"] <= summary["compiled"]["naive"]["binaries"]
    for planner in ("mip", "mppi"):
        s = summary["control"][planner]
        assert s["episodes"] == summary["config"]["episodes"]
        assert s["distance_mean"] >= 0
    for name in ("push_t.npz", "full.pt", "episodes.json"):
        assert (out / name).exists()
    assert "closed loop" in capsys.readouterr().out
    # a second run into the same folder is refused without --force
    assert main(["demo", "--quick", "--out", str(out), "--no-progress"]) == 2
