"""``nn2mip sparsify``: supervised X/Y data and trajectory datasets, outputs, refusals."""

import json

import numpy as np
import pytest

import nn2mip
from nn2mip.cli import main
from nn2mip.envs import pwa
from nn2mip.sparsify import Spectrum


def test_supervised_npz_with_baseline(tmp_path, capsys):
    data = pwa.save_npz(tmp_path / "pwa.npz", "pwa1", n=200)
    out = tmp_path / "run"
    rc = main(["sparsify", str(data), "--hidden", "12,12", "--schedule", "6,3,1", "-o", str(out), "--quick",
               "--baseline", "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "budget" in text and "L1 channel pruning" in text
    spec = Spectrum.load(out)
    assert spec.budgets == [24, 6, 3, 1] and all(n <= b for n, b in zip(spec.relu_counts, spec.budgets))
    assert Spectrum.load(out / "pruned").relu_counts == [24, 6, 3, 1]
    index = json.loads((out / "spectrum.json").read_text())
    assert index["meta"]["method"] == "gumbel" and len(index["files"]) == 4
    # saved models work in raw units: the IR of the 1-ReLU model matches torch on raw inputs
    import torch
    m = spec[1]
    g = nn2mip.lower(m, input_bounds=(-np.ones(2), np.ones(2)))
    assert g.summary().binaries <= 1
    x = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    with torch.no_grad():
        assert np.allclose(g.evaluate(x), m(torch.as_tensor(x, dtype=torch.float32)).numpy(), atol=1e-5)
    # never overwrite without --force
    assert main(["sparsify", str(data), "--hidden", "12,12", "--schedule", "6,3", "-o", str(out), "--quick",
                 "--no-progress"]) == 2
    assert "--force" in capsys.readouterr().err


def test_trajectory_dataset(tmp_path, capsys):
    from nn2mip.data import save_dataset

    rng = np.random.default_rng(0)
    E, T = 6, 10
    obs = np.zeros((E, T + 1, 2), np.float32)
    act = rng.uniform(-1, 1, (E, T, 1)).astype(np.float32)
    obs[:, 0] = rng.uniform(-1, 1, (E, 2))
    for t in range(T):
        obs[:, t + 1] = obs[:, t] + 0.1 * np.c_[np.maximum(act[:, t, 0], 0), obs[:, t, 0]]
    data = save_dataset(tmp_path / "traj.npz", obs, act, {"task": "toy"})
    out = tmp_path / "run"
    assert main(["sparsify", str(data), "--hidden", "8,8", "--schedule", "4,2", "-o", str(out), "--quick",
                 "--no-progress"]) == 0
    spec = Spectrum.load(out)
    assert spec.relu_counts[0] == 16 and spec.relu_counts[-1] <= 2
    assert type(spec[2]).__name__ == "DynamicsMLP"


@pytest.mark.parametrize("bad", ["4,6", "a,b"])
def test_bad_schedules_are_refused(tmp_path, bad, capsys):
    data = pwa.save_npz(tmp_path / "pwa.npz", "pwa1", n=50)
    with pytest.raises(SystemExit) if bad == "a,b" else _no_raise():
        rc = main(["sparsify", str(data), "--hidden", "8", "--schedule", bad, "-o", str(tmp_path / "o"), "--quick",
                   "--no-progress"])
        assert rc == 2 and "decreasing" in capsys.readouterr().err


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
