"""examples/rl_baselines.py --quick on CartPole: cases, resume, summary and plot."""

import json

from nn2mip.experiments.rl.baselines import main


def test_quick_cartpole_run_and_resume(tmp_path, capsys):
    argv = ["--quick", "--tasks", "cartpole", "--backend", "serial", "--out", str(tmp_path)]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "summary_quick.json").read_text())
    assert (tmp_path / "rl_baselines_quick.png").stat().st_size > 1000
    rows = {r["algo"]: r for r in summary["rows"]}
    assert set(rows) == {"ppo", "mb_ppo"}  # no SAC on a discrete action space
    assert rows["ppo"]["interactions"] == 256 and rows["mb_ppo"]["interactions"] == 1000
    assert 1 <= rows["ppo"]["length_mean"] <= 500
    assert summary["machine"]["stable_baselines3"] and summary["generator"] == "examples/rl_baselines.py"
    cases = sorted((tmp_path / "cases").glob("*.json"))
    assert len(cases) == 2
    stamps = [p.stat().st_mtime_ns for p in cases]
    assert main(argv) == 0  # resumed: nothing recomputed
    assert [p.stat().st_mtime_ns for p in cases] == stamps
    assert json.loads((tmp_path / "summary_quick.json").read_text())["rows"] == summary["rows"]


def test_refuses_to_overwrite_a_foreign_summary(tmp_path):
    (tmp_path / "summary_quick.json").write_text("{}")
    assert main(["--quick", "--tasks", "cartpole", "--out", str(tmp_path)]) == 2
