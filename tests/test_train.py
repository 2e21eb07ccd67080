"""Dynamics training: the rollout loss, training on a known linear system, checkpoints, the CLI."""

import sys

import numpy as np
import pytest
import torch

from nn2mip.checkpoint import load_checkpoint, save_checkpoint
from nn2mip.data import Dataset, DatasetError, save_dataset
from nn2mip.frontends.dynamics_mlp import lower_dynamics_mlp
from nn2mip.models.mlp import DynamicsMLP
from nn2mip.train import WindowLoader, checkpoint_meta, evaluate_loss, rollout_loss, train_dynamics

torch.set_num_threads(1)  # the machine is shared; small models gain nothing from threads

A = np.array([[0.9, 0.2], [-0.1, 0.95]])
B = np.array([[0.5], [0.3]])


def _linear_dataset(E=30, T=15, seed=0, dtype=np.float32):
    rng = np.random.default_rng(seed)
    obs = np.zeros((E, T + 1, 2))
    act = rng.uniform(-1, 1, (E, T, 1))
    obs[:, 0] = rng.uniform(-1, 1, (E, 2))
    for t in range(T):
        obs[:, t + 1] = obs[:, t] @ A.T + act[:, t] @ B.T
    return Dataset(obs.astype(dtype), act.astype(dtype), {"task": "linear", "discrete_actions": None,
                                                          "action_low": [-1.0], "action_high": [1.0]})


def test_rollout_loss_matches_hand_computation():
    m = DynamicsMLP(1, 1, hidden=[], history=1, residual=False).double()
    a, b, c, s = 0.5, -2.0, 0.1, 2.0
    with torch.no_grad():
        m.net[0].weight.copy_(torch.tensor([[a, b]]))
        m.net[0].bias.fill_(c)
    m.set_normalization([0.0, 0.0], [1.0, 1.0], [0.0], [s])
    y0, y1, y2, u0, u1 = 1.0, 0.3, -0.4, 0.2, 0.7
    obs = torch.tensor([[[y0], [y1], [y2]]], dtype=torch.float64)
    act = torch.tensor([[[u0], [u1]]], dtype=torch.float64)
    p1 = s * (a * y0 + b * u0 + c)
    p2 = s * (a * p1 + b * u1 + c)  # the prediction is fed back, not y1
    expect = ((p1 - y1) ** 2 + (p2 - y2) ** 2) / 2 / s ** 2
    assert float(rollout_loss(m, (obs, act)).detach()) == pytest.approx(expect, rel=1e-12)
    # one-step windows give the one-step normalised MSE
    one_step = float(rollout_loss(m, (obs[:, :2], act[:, :1])).detach())
    assert one_step == pytest.approx((p1 - y1) ** 2 / s ** 2, rel=1e-12)


def test_rollout_loss_history_two_uses_the_window():
    torch.manual_seed(0)
    m = DynamicsMLP(2, 1, hidden=[4], history=2).double()
    obs, act = torch.randn(3, 5, 2, dtype=torch.float64), torch.randn(3, 4, 1, dtype=torch.float64)
    pred = m.rollout(obs[:, :2], act[:, :1], act[:, 1:])
    assert pred.shape == (3, 3, 2)
    assert float(rollout_loss(m, (obs, act)).detach()) == pytest.approx(float(((pred - obs[:, 2:]) ** 2).mean().detach()))
    with pytest.raises(ValueError, match="more than 2 states"):
        rollout_loss(m, (obs[:, :2], act[:, :1]))


def test_window_loader_covers_every_window_once_per_epoch():
    ds = _linear_dataset(E=3, T=6)
    loader = WindowLoader(ds, history=2, rollout=2, batch_size=4, seed=1)
    assert loader.windows == 3 * (7 - 4 + 1) and len(loader) == 3
    seen = torch.cat([o for o, _ in loader])
    assert seen.shape == (12, 4, 2)
    assert sorted(map(tuple, seen[:, 0].tolist())) == sorted(map(tuple, loader.obs[:, 0].tolist()))


def test_training_learns_a_linear_system():
    torch.manual_seed(0)
    ds = _linear_dataset()
    model, report = train_dynamics(ds, hidden=[16, 16], history=1, rollout=3, epochs=25, lr=3e-3,
                                   batch_size=64, patience=25, progress=False)
    assert report["best_val_loss"] < 0.05 * report["val_loss"][0]
    assert report["epochs_run"] == len(report["val_loss"]) and 1 <= report["best_epoch"] <= 25
    m = report["val_metrics"]
    assert m["horizon"] == 10 and m["one_step_pct"] < 2.0 and m["horizon_step_pct"] < 5.0
    assert m["one_step_pct"] < 0.3 * report["val_metrics_no_motion"]["one_step_pct"]
    assert not model.training and bool(model.normalization_fitted)
    # the model returned is the best epoch's: its validation loss is the best recorded
    _, val = ds.split(0.1, seed=0)
    assert evaluate_loss(model, WindowLoader(val, 1, 3, shuffle=False)) == pytest.approx(report["best_val_loss"],
                                                                                         rel=1e-5)


def test_early_stopping_stops():
    ds = _linear_dataset(E=6, T=8)
    _, report = train_dynamics(ds, hidden=[4], epochs=50, lr=1e-8, patience=2, progress=False)
    assert report["stopped_early"] and report["epochs_run"] < 50


def test_gated_model_trains_on_the_same_objective():
    ds = _linear_dataset(E=8, T=8)
    m = DynamicsMLP(2, 1, hidden=[8], gated=True)
    model, report = train_dynamics(ds, model=m, rollout=2, epochs=3, lr=1e-3, progress=False)
    assert model is m and np.isfinite(report["best_val_loss"])


def test_too_short_episodes_are_explained():
    with pytest.raises(DatasetError, match="lower --rollout"):
        train_dynamics(_linear_dataset(E=4, T=3), hidden=[4], rollout=5, epochs=1, progress=False)


def test_checkpoint_round_trip_with_meta(tmp_path):
    ds = _linear_dataset(E=6, T=8)
    model, report = train_dynamics(ds, hidden=[6], history=2, rollout=2, epochs=2, progress=False)
    meta = checkpoint_meta(model, ds, report, dataset_path=tmp_path / "d.npz")
    path = save_checkpoint(tmp_path / "m.pt", model, meta)
    back, meta2 = load_checkpoint(path)
    assert isinstance(back, DynamicsMLP) and back.config() == model.config()
    x = torch.randn(5, model.in_dim)
    torch.testing.assert_close(back(x), model(x))
    assert meta2["history"] == 2 and meta2["obs_dim"] == 2 and meta2["action_dim"] == 1 and meta2["residual"]
    assert meta2["task"] == "linear" and meta2["discrete_actions"] is None
    np.testing.assert_allclose(meta2["data_ranges"]["obs_min"], ds.obs.min(axis=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(meta2["data_ranges"]["action_max"], ds.actions.max(axis=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(meta2["normalization"]["in_std"], model.in_std.numpy(), rtol=1e-6)
    assert meta2["val_metrics"]["one_step"] >= 0 and meta2["dataset"].endswith("d.npz")
    with pytest.raises(FileExistsError):
        save_checkpoint(path, model, meta)


def test_cli_train_writes_checkpoint_and_refuses_overwrite(tmp_path, monkeypatch, capsys):
    from nn2mip.cli import main

    ds = _linear_dataset(E=6, T=12)
    data = save_dataset(tmp_path / "lin.npz", ds.obs, ds.actions, ds.meta)
    out = tmp_path / "runs" / "lin.pt"
    argv = ["train", str(data), "--hidden", "8,8", "--history", "1", "--rollout", "2", "--epochs", "2",
            "--no-progress", "-o", str(out)]
    monkeypatch.setattr(sys, "argv", ["nn2mip"])
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "1-step" in text and "10-step" in text and "% of range" in text
    model, meta = load_checkpoint(out)
    assert model.hidden == [8, 8] and meta["train"]["config"]["rollout"] == 2
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err
    assert main([*argv, "--force", "--quick"]) == 0


def test_split_windows_matches_the_training_split():
    from nn2mip.train import split_windows

    ds = _linear_dataset(E=10, T=6)
    (otr, atr), (ova, ava) = split_windows(ds, history=2, rollout=3, val_fraction=0.2, seed=4)
    per_ep = 7 - 5 + 1
    assert otr.shape == (8 * per_ep, 5, 2) and atr.shape == (8 * per_ep, 4, 1) and ova.shape[0] == 2 * per_ep
    _, val = ds.split(0.2, seed=4)
    np.testing.assert_array_equal(ova[0].numpy(), val.obs[0, :5])
    m = DynamicsMLP(2, 1, hidden=[4], history=2)
    assert torch.isfinite(rollout_loss(m, (otr[:7], atr[:7])))


def test_sparsifier_trains_a_dynamics_mlp_on_the_rollout_loss(tmp_path):
    from nn2mip.sparsify import Spectrum, sparsify
    from nn2mip.train import fit_normalization, split_windows

    ds = _linear_dataset(E=12, T=8)
    net = DynamicsMLP(2, 1, hidden=[8, 8], gated=True)
    fit_normalization(net, ds.split(0.1, seed=0)[0])
    train, val = split_windows(ds, history=1, rollout=2)
    spectrum = sparsify(net, train, val, schedule=[6, 2], epochs_initial=2, epochs_per_round=1, loss_fn=rollout_loss,
                        batch_size=32, progress=False)
    assert spectrum.relu_counts[0] == 16 and all(n <= b for n, b in zip(spectrum.relu_counts, spectrum.budgets))
    small = spectrum[2]
    assert isinstance(small, DynamicsMLP) and small.relu_count() <= 2 and bool(small.normalization_fitted)
    x = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(lower_dynamics_mlp(small).evaluate(x), small.double()(torch.as_tensor(x)).detach().numpy(),
                               atol=1e-9)
    spectrum.save(tmp_path / "spec")
    back = Spectrum.load(tmp_path / "spec")
    assert [type(m).__name__ for m in back.models] == ["DynamicsMLP"] * len(spectrum.models)


def test_cli_train_object_frame_for_a_pushing_task(tmp_path, monkeypatch, capsys):
    """``--frame object`` trains a model on the task's object frame (translation invariant);
    a task without one is refused with the fix."""
    from nn2mip.cli import main
    from nn2mip.envs import make

    rng = np.random.default_rng(0)
    obs = rng.uniform(100, 400, (4, 6, 8)).astype(np.float32)
    meta = {"task": "push_t", "env_kwargs": make("push_t").env_kwargs(), "discrete_actions": None,
            "action_low": [0.0] * 4, "action_high": [500.0] * 4}
    data = save_dataset(tmp_path / "push.npz", obs, rng.uniform(0, 500, (4, 5, 4)).astype(np.float32), meta)
    out = tmp_path / "push.pt"
    monkeypatch.setattr(sys, "argv", ["nn2mip"])
    assert main(["train", str(data), "--hidden", "6", "--rollout", "2", "--epochs", "1", "--frame", "object",
                 "--no-progress", "-o", str(out)]) == 0
    model, _ = load_checkpoint(out)
    np.testing.assert_allclose(model.input_map.numpy(), make("push_t").object_frame_map(1), atol=1e-7)
    lin = _linear_dataset(E=4, T=6)
    lin_path = save_dataset(tmp_path / "lin.npz", lin.obs, lin.actions, lin.meta)
    assert main(["train", str(lin_path), "--frame", "object", "--epochs", "1", "--no-progress",
                 "-o", str(tmp_path / "lin.pt")]) == 2
    err = capsys.readouterr().err
    assert "--frame world" in err and not (tmp_path / "lin.pt").exists()


@pytest.mark.parametrize("kw,match", [({"epochs": 0}, "epochs must be at least 1"),
                                      ({"patience": 0}, "patience must be at least 1"),
                                      ({"lr": float("nan")}, "lr must be a positive number")])
def test_an_empty_training_budget_is_refused(kw, match):
    """Zero epochs used to return (and the CLI to save) an untrained model."""
    from nn2mip.train import TrainingArgumentError

    with pytest.raises(TrainingArgumentError, match=match):
        train_dynamics(_linear_dataset(E=4, T=6), hidden=[4], rollout=2, progress=False, **kw)
