"""``nn2mip export`` and ``nn2mip inspect`` end to end (in-process through cli.main)."""

import numpy as np
import pytest
import torch

from nn2mip import cli
from nn2mip.checkpoint import save_checkpoint
from nn2mip.models.mlp import DynamicsMLP

N, M = 2, 1


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = DynamicsMLP(obs_dim=N, action_dim=M, hidden=(8, 8), history=1)
    path = tmp_path_factory.mktemp("models") / "dyn.pt"
    save_checkpoint(path, model, meta={"obs_dim": N, "action_dim": M, "history": 1})
    return path, model


def run_cli(args, capsys):
    rc = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def highs_optimum(path):
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    assert h.readModel(str(path)) == highspy.HighsStatus.kOk
    h.run()
    return h.getModelStatus(), h.getInfo().objective_function_value, h


def test_export_with_initial_and_goal_matches_in_process_solve(ckpt, tmp_path, capsys):
    import nn2mip
    path, model = ckpt
    out = tmp_path / "plan.mps"
    rc, stdout, err = run_cli(["export", path, "--horizon", 4, "--state-bounds=-5,5", "--action-bounds=-1,1",
                               "--initial", "0.1,-0.2", "--goal", "1,0.5", "--norm", "l1", "-o", out], capsys)
    assert rc == 0, err
    assert "wrote" in stdout and out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.mps"]
    prog = nn2mip.compile(model, horizon=4, state_dim=N, action_dim=M, state_bounds=(-5, 5), action_bounds=(-1, 1),
                          initial=np.array([0.1, -0.2]))
    prog.minimize_distance(np.array([1.0, 0.5]), norm="l1")
    sol = prog.solve()
    status, obj, _ = highs_optimum(out)
    assert sol.status == "optimal"
    assert abs(obj - sol.objective) < 1e-6


def test_export_without_initial_leaves_the_state_free(ckpt, tmp_path, capsys):
    path, _ = ckpt
    out = tmp_path / "dyn.lp"
    rc, stdout, err = run_cli(["export", path, "--horizon", 3, "--state-bounds=-5,5", "--action-bounds=-1,1",
                               "-o", out], capsys)
    assert rc == 0, err
    assert "initial state free" in stdout
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    assert h.readModel(str(out)) == highspy.HighsStatus.kOk
    lp = h.getLp()
    assert lp.num_col_ > 0 and lp.num_row_ > 0
    names = list(lp.col_names_)
    lo, hi = np.array(lp.col_lower_), np.array(lp.col_upper_)
    for i in range(N):
        k = names.index(f"s0_{i}")
        assert lo[k] == -5 and hi[k] == 5


def test_existing_output_needs_force(ckpt, tmp_path, capsys):
    path, _ = ckpt
    out = tmp_path / "plan.mps"
    out.write_text("keep me")
    args = ["export", path, "--horizon", 2, "--state-bounds=-5,5", "--action-bounds=-1,1", "-o", out]
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and "--force" in err and len(err.strip().splitlines()) == 1
    assert out.read_text() == "keep me"
    rc, _, err = run_cli(args + ["--force"], capsys)
    assert rc == 0, err
    assert out.read_text() != "keep me"


def test_non_model_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a model")
    rc, _, err = run_cli(["export", bad, "--horizon", 2, "--state-dim", 2, "--action-dim", 1, "-o",
                          tmp_path / "x.mps"], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "not a model file" in err
    assert not (tmp_path / "x.mps").exists()


def test_bad_vectors_are_clear_errors(ckpt, tmp_path, capsys):
    path, _ = ckpt
    rc, _, err = run_cli(["export", path, "--horizon", 2, "--state-bounds=-5,5", "--initial", "1,2,3",
                          "--action-bounds=-1,1", "-o", tmp_path / "x.mps"], capsys)
    assert rc == 2 and "states_hist" in err
    rc, _, err = run_cli(["export", path, "--horizon", 2, "--state-bounds=-5,oops", "-o", tmp_path / "x.mps"], capsys)
    assert rc == 2 and "comma-separated" in err


def test_npy_inputs(ckpt, tmp_path, capsys):
    path, _ = ckpt
    np.save(tmp_path / "b.npy", np.array([[-5.0, -4.0], [5.0, 4.0]]))
    np.save(tmp_path / "y0.npy", np.array([0.0, 0.1]))
    rc, _, err = run_cli(["export", path, "--horizon", 2, "--state-bounds", tmp_path / "b.npy", "--action-bounds=-1,1",
                          "--initial", tmp_path / "y0.npy", "-o", tmp_path / "p.mps"], capsys)
    assert rc == 0, err


def test_torch_export_program(tmp_path, capsys):
    torch.manual_seed(1)
    net = torch.nn.Sequential(torch.nn.Linear(N + M, 6), torch.nn.ReLU(), torch.nn.Linear(6, N))
    ep = torch.export.export(net, (torch.zeros(1, N + M),))
    pt2 = tmp_path / "net.pt2"
    torch.export.save(ep, str(pt2))
    rc, stdout, err = run_cli(["export", pt2, "--horizon", 2, "--state-dim", N, "--action-dim", M,
                               "--state-bounds=-3,3", "--action-bounds=-1,1", "--initial", "0,0", "-o",
                               tmp_path / "p.mps"], capsys)
    assert rc == 0, err


def test_inspect_prints_passes_and_summary(ckpt, capsys):
    path, _ = ckpt
    rc, out, err = run_cli(["inspect", path, "--input-bounds=-1,1"], capsys)
    assert rc == 0, err
    assert "lowered by frontend" in out and "interval_bounds" in out and "stable_relu" in out
    assert "binaries" in out and "before" in out and "after" in out
    rc, out, _ = run_cli(["inspect", path, "--summary-only"], capsys)
    assert rc == 0 and "lowered by" not in out and "--input-bounds" in out


def test_inspect_runs_the_pipeline_given_by_name(ckpt, capsys):
    path, _ = ckpt
    rc, out, err = run_cli(["inspect", path, "--input-bounds=-1,1", "--passes", "interval_bounds,stable_relu"],
                           capsys)
    assert rc == 0, err
    assert "interval_bounds" in out and "stable_relu" in out and "drop_zero" not in out and "symbolic" not in out
    rc, out, err = run_cli(["inspect", path, "--passes", "interval_bounds,stable_relus"], capsys)
    assert rc == 2 and "unknown pass 'stable_relus'; known:" in err and "symbolic_bounds" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_export_ideal_formulation_writes_its_cuts_and_keeps_the_optimum(ckpt, tmp_path, capsys):
    args = [ckpt[0], "--horizon", 3, "--state-bounds=-5,5", "--action-bounds=-1,1", "--initial", "0.1,-0.2",
            "--goal", "1,0.5"]
    rows = {}
    for f in ("bigm", "ideal"):
        out = tmp_path / f"{f}.mps"
        rc, _, err = run_cli(["export", *args, "--formulation", f, "-o", out], capsys)
        assert rc == 0, err
        status, obj, h = highs_optimum(out)
        rows[f] = (h.getNumRow(), obj)
    assert rows["ideal"][0] > rows["bigm"][0]
    assert abs(rows["ideal"][1] - rows["bigm"][1]) < 1e-6


def test_export_unknown_formulation_is_one_line_error(ckpt, tmp_path, capsys):
    rc, _, err = run_cli(["export", ckpt[0], "--horizon", 2, "--state-bounds=-5,5", "--action-bounds=-1,1",
                          "--formulation", "hull", "-o", tmp_path / "x.mps"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "bigm, ideal" in err and not (tmp_path / "x.mps").exists()


def test_export_partition_formulation_and_bound_budget_keep_the_optimum(ckpt, tmp_path, capsys):
    args = [ckpt[0], "--horizon", 3, "--state-bounds=-5,5", "--action-bounds=-1,1", "--initial", "0.1,-0.2",
            "--goal", "1,0.5"]
    rows = {}
    for name, extra in (("bigm", []), ("partition", ["--formulation", "partition"]),
                        ("partition_lp", ["--formulation", "partition", "--bound-budget", "5"])):
        out = tmp_path / f"{name}.mps"
        rc, _, err = run_cli(["export", *args, *extra, "-o", out], capsys)
        assert rc == 0, err
        status, obj, h = highs_optimum(out)
        rows[name] = (h.getNumRow(), obj)
    assert rows["partition"][0] > rows["bigm"][0]
    assert abs(rows["partition"][1] - rows["bigm"][1]) < 1e-6
    assert abs(rows["partition_lp"][1] - rows["bigm"][1]) < 1e-6
    rc, _, err = run_cli(["export", *args, "--bound-budget", "-1", "-o", tmp_path / "bad.mps"], capsys)
    assert rc == 2 and "bound_budget" in err and len(err.strip().splitlines()) == 1


def test_export_milp_bounds_keep_the_optimum(ckpt, tmp_path, capsys):
    args = [ckpt[0], "--horizon", 3, "--state-bounds=-5,5", "--action-bounds=-1,1", "--initial", "0.1,-0.2",
            "--goal", "1,0.5"]
    objs = {}
    for name, extra in (("bigm", []), ("milp", ["--bound-budget", "10", "--bound-method", "milp",
                                                 "--bound-milp-time", "0.2"])):
        out = tmp_path / f"{name}.mps"
        rc, _, err = run_cli(["export", *args, *extra, "-o", out], capsys)
        assert rc == 0, err
        objs[name] = highs_optimum(out)[1]
    assert abs(objs["milp"] - objs["bigm"]) < 1e-6
    rc, _, err = run_cli(["export", *args, "--bound-budget", "1", "--bound-method", "milp", "--bound-milp-time", "0",
                          "-o", tmp_path / "bad.mps"], capsys)
    assert rc == 2 and "bound_milp_time" in err and len(err.strip().splitlines()) == 1
