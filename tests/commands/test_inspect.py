"""``nn2mip inspect``: the model file's description (dimensions, task, normalisation, ReLUs, what
export and control read) for a trained dynamics checkpoint, a plain network and a torch.export program."""

import re

import pytest
import torch
from torch import nn

from nn2mip import cli
from nn2mip.checkpoint import save_checkpoint
from nn2mip.envs.collect import collect
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.train import checkpoint_meta


def run_cli(args, capsys):
    rc = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def field(text: str, name: str) -> str:
    """The value printed on the ``name`` line of the description."""
    m = re.search(rf"^  {re.escape(name)} +(.*)$", text, flags=re.M)
    assert m, f"no {name!r} line in:\n{text}"
    return m.group(1)


@pytest.fixture(scope="module")
def dynamics_ckpt(tmp_path_factory):
    ds = collect("sorting", transitions=20, episode_length=5, seed=0, progress=False, n_per_color=2)
    torch.manual_seed(0)
    model = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=(6, 5), history=2)
    model.set_normalization(torch.zeros(model.in_dim), 2 * torch.ones(model.in_dim), torch.zeros(ds.obs_dim),
                            torch.ones(ds.obs_dim))
    path = tmp_path_factory.mktemp("models") / "dyn.pt"
    save_checkpoint(path, model, meta=checkpoint_meta(model, ds, dataset_path="data/sorting.npz"))
    return path, ds


def test_inspect_prints_what_export_and_control_need(dynamics_ckpt, capsys):
    path, ds = dynamics_ckpt
    rc, out, err = run_cli(["inspect", path, "--summary-only"], capsys)
    assert rc == 0, err
    assert out.startswith(f"{path}: nn2mip checkpoint of a DynamicsMLP")
    assert field(out, "task").startswith("sorting")
    assert field(out, "obs_dim") == str(ds.obs_dim) == "8" and field(out, "action_dim") == str(ds.action_dim) == "4"
    assert field(out, "history") == "2 (input: 2 x (8 states + 4 actions) = 24)"
    assert field(out, "hidden") == "6,5 (11 ReLU, 0 identity, 0 zero units)"
    assert field(out, "residual").startswith("yes")
    assert "fitted on the training data" in field(out, "normalisation")
    assert "raw units" in field(out, "normalisation")
    lo, hi = ds.meta["action_low"][0], ds.meta["action_high"][0]
    assert field(out, "actions") == f"[{lo:g}, {hi:g}] each"
    assert "widened by 10%" in field(out, "state bounds")
    assert f"nn2mip export {path} --horizon H -o plan.mps" in out
    assert f"nn2mip control sorting --model {path} -o log.json" in out
    assert "summary of" in out  # the IR summary still follows


def test_inspect_names_what_the_metadata_lacks(tmp_path, capsys):
    model = DynamicsMLP(3, 1, hidden=(4,))
    path = tmp_path / "bare.pt"
    save_checkpoint(path, model, meta={})
    rc, out, err = run_cli(["inspect", path, "--summary-only"], capsys)
    assert rc == 0, err
    assert field(out, "task").startswith("not recorded")
    assert field(out, "obs_dim") == "3 (the model's; not in the metadata: export needs --state-dim)"
    assert field(out, "action_dim") == "1 (the model's; not in the metadata: export needs --action-dim)"
    assert field(out, "normalisation").startswith("none fitted")
    assert field(out, "actions").startswith("range not recorded")
    assert field(out, "state bounds").endswith("export needs --state-bounds")
    assert f"nn2mip export {path} --horizon H --state-dim N --action-dim N -o plan.mps" in out
    assert "--model" not in out  # no control line without a task


def test_inspect_a_torch_export_program(tmp_path, capsys):
    net = nn.Sequential(nn.Linear(3, 5), nn.ReLU(), nn.Linear(5, 2)).eval()
    path = tmp_path / "net.pt2"
    torch.export.save(torch.export.export(net, (torch.zeros(1, 3),)), str(path))
    rc, out, err = run_cli(["inspect", path, "--summary-only", "--input-bounds=-1,1"], capsys)
    assert rc == 0, err
    assert out.startswith(f"{path}: torch.export program")
    assert field(out, "input, output") == "3, 2 numbers"
    assert field(out, "hidden") == "5 ReLU, 0 identity, 0 zero units"
    assert field(out, "obs_dim") == "not recorded: export needs --state-dim"


def test_a_closed_stdout_pipe_ends_quietly(dynamics_ckpt):
    """``nn2mip inspect m.pt | head -1``: the reader leaves early; no BrokenPipeError traceback."""
    import subprocess
    import sys

    path, _ = dynamics_ckpt
    proc = subprocess.Popen([sys.executable, "-m", "nn2mip.cli", "inspect", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.read(1)  # the command has started printing
    proc.stdout.close()  # the reader goes away, like `head` after its first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) in (0, 141), err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
