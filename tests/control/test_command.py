"""`nn2mip control` on the toy systems (no trained model needed)."""

import json

import pytest

from nn2mip.cli import main


def test_control_command_writes_log(tmp_path, capsys):
    out = tmp_path / "r.json"
    png = tmp_path / "ep.png"
    rc = main(["control", "toy-pwa", "--planner", "mip", "--episodes", "2", "--steps", "4", "--horizon", "3",
               "--time-limit", "1", "-o", str(out), "--plot", str(png)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert len(res["episodes"]) == 2 and res["meta"]["planner"] == "mip"
    assert res["summary"]["optimal_fraction"] == 1.0 and png.stat().st_size > 0
    assert "distance_mean" in capsys.readouterr().out


@pytest.mark.parametrize("planner", ["mppi", "cem", "gd", "random"])
def test_control_command_samplers(tmp_path, planner):
    out = tmp_path / "r.json"
    rc = main(["control", "toy-point", "--planner", planner, "--episodes", "1", "--steps", "2", "--horizon", "2",
               "--time-limit", "0.02", "-o", str(out)])
    assert rc == 0 and json.loads(out.read_text())["summary"]["episodes"] == 1


def test_control_command_refuses_overwrite_and_missing_model(tmp_path, capsys):
    out = tmp_path / "r.json"
    out.write_text("{}")
    assert main(["control", "toy-pwa", "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["control", "cartpole", "-o", str(tmp_path / "x.json")]) == 2
    assert "--model" in capsys.readouterr().err


def test_control_command_compares_planners_side_by_side(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["control", "toy-pwa", "--planner", "mip,random", "--episodes", "2", "--steps", "3", "--horizon", "2",
               "--time-limit", "0.05", "-o", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert set(res["planners"]) == {"mip", "random"}
    mip_eps, rnd_eps = res["planners"]["mip"]["episodes"], res["planners"]["random"]["episodes"]
    assert [e["goal"] for e in mip_eps] == [e["goal"] for e in rnd_eps]  # same goals
    ratio = res["comparison"]["mip"]["ratio_to_mip"]  # None when the reference's distance is exactly 0
    assert ratio is None or ratio == pytest.approx(1.0)
    assert "ratio_to_mip" in res["comparison"]["random"]
    assert "ratio_to_mip" in capsys.readouterr().out
    assert main(["control", "toy-pwa", "--planner", "mip,foo", "-o", str(tmp_path / "y.json")]) == 2


def test_control_command_no_retighten(tmp_path):
    out = tmp_path / "r.json"
    assert main(["control", "toy-pwa", "--planner", "mip", "--no-retighten", "--episodes", "1", "--steps", "2",
                 "--horizon", "2", "--time-limit", "1", "-o", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert res["meta"]["retighten"] is False and res["summary"]["optimal_fraction"] == 1.0


def test_mip_planner_solves_in_a_worker_process_by_default(tmp_path):
    """A CBC crash or hang must not end an MPC run: the MIP planner runs in a worker process
    unless --no-solver-process; the samplers run in-process."""
    out = tmp_path / "r.json"
    assert main(["control", "toy-pwa", "--planner", "mip,random", "--episodes", "1", "--steps", "2", "--horizon", "2",
                 "--time-limit", "1", "-o", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    meta = res.get("meta") or res["planners"]["mip"]["meta"]
    assert meta["solver_process"] == {"mip": True, "random": False}
    out2 = tmp_path / "r2.json"
    assert main(["control", "toy-pwa", "--planner", "mip", "--no-solver-process", "--episodes", "1", "--steps", "2",
                 "--horizon", "2", "--time-limit", "1", "-o", str(out2), "--no-progress"]) == 0
    res2 = json.loads(out2.read_text())
    assert res2["meta"]["solver_process"] == {"mip": False} and res2["summary"]["optimal_fraction"] == 1.0


def test_control_command_solver_options(tmp_path, capsys):
    from nn2mip.commands.control import parse_solver_options

    assert parse_solver_options(["cuts=0", "cbc:heur=off", "opt_tol=1e-7", "round_int_vars=false"]) == {
        "cuts": 0, "cbc:heur": "off", "opt_tol": 1e-7, "round_int_vars": False}
    out = tmp_path / "r.json"
    assert main(["control", "toy-pwa", "--planner", "mip", "--episodes", "1", "--steps", "2", "--horizon", "2",
                 "--time-limit", "1", "--solver-option", "cuts=0", "--solver-option", "preprocess=0",
                 "--no-solver-process", "-o", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert res["meta"]["solver_options"] == {"cuts": 0, "preprocess": 0}
    assert res["summary"]["optimal_fraction"] == 1.0
    bad = tmp_path / "bad.json"
    assert main(["control", "toy-pwa", "--planner", "mip", "--solver-option", "cutz=0", "-o", str(bad)]) == 2
    assert "unknown solver option 'cutz'" in capsys.readouterr().err and not bad.exists()
    assert main(["control", "toy-pwa", "--planner", "mip", "--solver-option", "cuts", "-o", str(bad)]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_control_command_plans_on_the_mean_of_repeated_models(tmp_path, capsys):
    """``--model A --model B``: the planners run on the MeanEnsemble; the log names both files
    and the state bounds cover both checkpoints' data ranges."""
    import numpy as np

    from nn2mip.checkpoint import save_checkpoint
    from nn2mip.commands.control import load_task
    from nn2mip.models.ensemble import MeanEnsemble
    from nn2mip.models.mlp import DynamicsMLP

    paths = []
    for k, (lo, hi) in enumerate([(0.0, 400.0), (50.0, 500.0)]):
        ranges = {"obs_min": [lo] * 8, "obs_max": [hi] * 8, "action_min": [lo] * 4, "action_max": [hi] * 4}
        meta = {"obs_dim": 8, "action_dim": 4, "history": 1, "data_ranges": ranges}
        paths.append(save_checkpoint(tmp_path / f"m{k}.pt", DynamicsMLP(8, 4, hidden=[6]), meta))
    _, model, meta = load_task("push_t", [str(p) for p in paths])
    assert isinstance(model, MeanEnsemble) and len(model.members) == 2
    assert meta["data_ranges"]["obs_min"] == [0.0] * 8 and meta["data_ranges"]["obs_max"] == [500.0] * 8
    assert meta["ensemble"] == [str(p) for p in paths]
    out = tmp_path / "r.json"
    rc = main(["control", "push_t", "--model", str(paths[0]), "--model", str(paths[1]), "--planner", "mppi",
               "--episodes", "1", "--steps", "1", "--horizon", "1", "--time-limit", "0.05", "-o", str(out),
               "--no-progress"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["meta"]["model"] == [str(p) for p in paths] and len(res["episodes"]) == 1
    assert np.isfinite(res["episodes"][0]["metrics"]["distance"])
    # a toy task has its own dynamics: a --model there is refused, not ignored
    assert main(["control", "toy-pwa", "--model", str(paths[0]), "-o", str(tmp_path / "t.json")]) == 2
    assert "drop --model" in capsys.readouterr().err
    wrong = save_checkpoint(tmp_path / "w.pt", DynamicsMLP(3, 4, hidden=[6]), {"obs_dim": 3, "action_dim": 4})
    assert main(["control", "push_t", "--model", str(paths[0]), "--model", str(wrong),
                 "-o", str(tmp_path / "w.json")]) == 2
    assert "obs_dim=3" in capsys.readouterr().err


@pytest.mark.parametrize("worker", [True, False], ids=["worker", "in_process"])
def test_control_runs_a_torch_export_model(tmp_path, capsys, worker):
    """A .pt2 dynamics model plans like a checkpoint: in the MIP worker process (the program is
    sent to it as its saved bytes) and in process (called through program.module()); no step
    falls back."""
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(12, 8), torch.nn.ReLU(), torch.nn.Linear(8, 8)).eval()
    path = tmp_path / "push.pt2"  # push_t: 8 states, 4 actions, a finite observation box for the bounds
    torch.export.save(torch.export.export(net, (torch.zeros(1, 12),)), str(path))
    out = tmp_path / "log.json"
    planners = "mip" if worker else "mip,mppi"
    rc = main(["control", "push_t", "--model", str(path), "--planner", planners, "--episodes", "1", "--steps", "2",
               "--horizon", "2", "--time-limit", "0.5", "--warm-start", "shift", "-o", str(out), "--no-progress",
               "--solver-process" if worker else "--no-solver-process"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    runs = [res] if worker else list(res["planners"].values())
    for run in runs:
        steps = [s for e in run["episodes"] for s in e["steps"]]
        assert len(steps) == 2 and all(s["error"] is None and s["fallback"] is None for s in steps), steps


def test_control_refuses_a_torch_export_model_of_another_size(tmp_path, capsys):
    import torch

    net = torch.nn.Sequential(torch.nn.Linear(3, 4)).eval()
    path = tmp_path / "small.pt2"
    torch.export.save(torch.export.export(net, (torch.zeros(1, 3),)), str(path))
    assert main(["control", "cartpole", "--model", str(path), "-o", str(tmp_path / "o.json")]) == 2
    assert "takes 3 inputs" in capsys.readouterr().err
