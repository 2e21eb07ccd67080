"""Checkpoints and model files: round trips, weights_only loading, clear errors for non-models."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip import checkpoint
from nn2mip.checkpoint import load_checkpoint, load_model, save_checkpoint
from nn2mip.errors import ModelFileError
from nn2mip.models import register_model, registry

torch.set_num_threads(1)
F64 = torch.float64


class TinyCheckpointNet(nn.Sequential):
    """A tiny registered model class: Linear-ReLU-Linear with a config."""

    def __init__(self, n_in: int = 3, hidden: int = 5, n_out: int = 2):
        super().__init__(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, n_out))
        self._config = {"n_in": n_in, "hidden": hidden, "n_out": n_out}

    def config(self) -> dict:
        return dict(self._config)


if "TinyCheckpointNet" not in registry:
    register_model(TinyCheckpointNet)


class Evil:
    """Unpickling this would run code: weights_only loading must refuse it."""

    def __reduce__(self):
        return (pickle.loads, (b"not reached",))


def test_round_trip_keeps_weights_config_and_meta(tmp_path):
    torch.manual_seed(0)
    m = TinyCheckpointNet(4, 6, 3)
    meta = {"state_dim": 3, "action_dim": 1, "x_mean": [0.0, 1.0], "note": "tiny"}
    path = save_checkpoint(tmp_path / "m.pt", m, meta)
    back, meta2 = load_checkpoint(path)
    assert type(back) is TinyCheckpointNet and not back.training
    assert back.config() == {"n_in": 4, "hidden": 6, "n_out": 3} and meta2 == meta
    x = torch.randn(10, 4)
    assert torch.equal(back(x), m(x))
    back2, _ = load_model(path)  # load_model recognises a checkpoint by its content
    assert torch.equal(back2(x), m(x))
    g = nn2mip.lower(back2, input_bounds=(-1, 1))
    np.testing.assert_allclose(g.evaluate(x.double().numpy()), m(x).detach().double().numpy(), rtol=1e-5, atol=1e-5)


def test_save_refuses_overwrite_and_unregistered_classes(tmp_path):
    m = TinyCheckpointNet()
    path = save_checkpoint(tmp_path / "m.pt", m)
    with pytest.raises(FileExistsError, match="force"):
        save_checkpoint(path, m)
    save_checkpoint(path, m, force=True)
    with pytest.raises(ModelFileError, match="not a registered nn2mip model class"):
        save_checkpoint(tmp_path / "x.pt", nn.Linear(2, 2))


def test_loading_uses_weights_only(tmp_path, monkeypatch):
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("weights_only"))
        return real(*args, **kwargs)

    path = save_checkpoint(tmp_path / "m.pt", TinyCheckpointNet())
    monkeypatch.setattr(torch, "load", spy)
    load_checkpoint(path)
    assert calls == [True]


def test_pickled_arbitrary_object_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "nn2mip-checkpoint", "version": 1, "class": "TinyCheckpointNet", "config": Evil()}, path)
    for loader in (load_checkpoint, load_model):
        with pytest.raises(ModelFileError, match=r"weights_only=True.*Unsupported global"):
            loader(path)


@pytest.mark.parametrize("kind", ["text", "random", "npz", "plain_pickle", "torch_dict", "empty_zip"])
def test_non_model_files_are_clear_errors(tmp_path, kind):
    path = tmp_path / f"file_{kind}.pt"
    if kind == "text":
        path.write_text("this is not a model\n")
        needle = "not a zip archive"
    elif kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(2048))
        needle = "not a zip archive"
    elif kind == "npz":
        with open(path, "wb") as f:
            np.savez(f, obs=np.zeros((2, 3)))
        needle = "numpy archive"
    elif kind == "plain_pickle":
        path.write_bytes(pickle.dumps({"a": 1}))
        needle = "not a zip archive"
    elif kind == "torch_dict":
        torch.save({"weights": torch.zeros(3)}, path)
        needle = "not an nn2mip checkpoint"
    else:
        import zipfile
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("hello.txt", "hi")
        needle = "zip archive but not a model"
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    msg = str(info.value)
    assert needle in msg and str(path) in msg
    if kind != "torch_dict":
        assert "torch.export" in msg  # says what is expected


def test_missing_file_and_unknown_class(tmp_path):
    with pytest.raises(ModelFileError, match="no such file"):
        load_model(tmp_path / "nope.pt")
    path = tmp_path / "m.pt"
    torch.save({"format": "nn2mip-checkpoint", "version": 1, "class": "NoSuchNet", "config": {},
                "state_dict": {}, "meta": {}}, path)
    with pytest.raises(ModelFileError, match="'NoSuchNet', which is not a registered"):
        load_checkpoint(path)
    torch.save({"format": "nn2mip-checkpoint", "version": 99, "class": "NoSuchNet"}, path)
    with pytest.raises(ModelFileError, match="version 99"):
        load_checkpoint(path)


def test_mismatched_state_dict_is_a_model_file_error(tmp_path):
    m = TinyCheckpointNet(3, 5, 2)
    path = tmp_path / "m.pt"
    torch.save({"format": "nn2mip-checkpoint", "version": 1, "class": "TinyCheckpointNet",
                "config": {"n_in": 3, "hidden": 7, "n_out": 2}, "state_dict": m.state_dict(), "meta": {}}, path)
    with pytest.raises(ModelFileError, match="cannot rebuild TinyCheckpointNet"):
        load_checkpoint(path)


class Residual(nn.Module):
    def __init__(self):
        super().__init__()
        self.f = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2))
        self.register_buffer("scale", torch.tensor([0.5, 2.0], dtype=F64))

    def forward(self, y, u):
        return y + self.f(torch.cat([y, u], -1)) * self.scale


@pytest.mark.parametrize("suffix", [".pt2", ".model"])
def test_exported_program_file_loads_and_lowers(tmp_path, suffix):
    torch.manual_seed(1)
    m = Residual().to(F64).eval()
    ep = torch.export.export(m, (torch.zeros(1, 2, dtype=F64), torch.zeros(1, 1, dtype=F64)))
    path = tmp_path / f"dyn{suffix}"
    torch.export.save(ep, str(path) if suffix == ".pt2" else open(path, "wb"))
    loaded, meta = load_model(path)
    assert isinstance(loaded, torch.export.ExportedProgram) and meta == {}
    g = nn2mip.lower(loaded, input_bounds=(-1, 1))
    X = np.random.default_rng(2).uniform(-1, 1, size=(30, 3))
    with torch.no_grad():
        want = m(torch.tensor(X[:, :2]), torch.tensor(X[:, 2:])).numpy()
    np.testing.assert_allclose(g.evaluate(X), want, rtol=1e-9, atol=1e-9)


def test_export_loading_refuses_unpickling(tmp_path):
    """Inside the .pt2 reader torch.load is forced to weights_only=True and pickle loading fails."""
    evil = tmp_path / "evil.bin"
    torch.save({"x": Evil()}, evil)
    real_load = torch.load
    with checkpoint._weights_only_loading():
        with pytest.raises(pickle.UnpicklingError):
            torch.load(evil, weights_only=False)
        from torch.export.pt2_archive import _package
        with pytest.raises(pickle.UnpicklingError, match="refuses"):
            _package.pickle.loads(pickle.dumps(1))
    assert torch.load is real_load and _package.pickle is pickle  # restored afterwards


def test_concurrent_export_loads_restore_torch_load(tmp_path):
    """Two threads inside the patched block at once must not leave the patch installed."""
    import threading

    m = Residual().to(F64).eval()
    ep = torch.export.export(m, (torch.zeros(1, 2, dtype=F64), torch.zeros(1, 1, dtype=F64)))
    path = tmp_path / "dyn.pt2"
    torch.export.save(ep, str(path))
    real_load = torch.load
    errors = []

    def worker():
        try:
            for _ in range(3):
                load_model(path)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert torch.load is real_load


def test_refusal_drops_torchs_advice_to_load_unsafely(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"x": Evil()}, path)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    text = str(info.value)
    assert "Unsupported global" in text and "pickle" in text.lower()  # names the refused global
    for advice in ("weights_only=False", "weights_only` set to `False", "add_safe_globals", "trusted source"):
        assert advice not in text


def _exported_mlp(batch: int):
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(3, 6), nn.ReLU(), nn.Linear(6, 2)).eval()
    return net, torch.export.export(net, (torch.zeros(batch, 3),))


def test_exported_model_calls_any_batch_and_survives_pickling():
    """A .pt2 program exported with one row runs on any batch, pickles (as a worker process
    receives it) and lowers to the same function."""
    net, ep = _exported_mlp(1)
    model = checkpoint.ExportedModel(ep)
    x = torch.randn(7, 3)
    with torch.no_grad():
        want = net(x)
        np.testing.assert_allclose(model(x).numpy(), want.numpy(), rtol=1e-6, atol=1e-6)
        again = pickle.loads(pickle.dumps(model))
        np.testing.assert_allclose(again(x).numpy(), want.numpy(), rtol=1e-6, atol=1e-6)
    assert again.eval() is again and not again.training  # the exported module itself refuses train()
    g = nn2mip.lower(again, input_bounds=(-1, 1))
    X = np.random.default_rng(0).uniform(-1, 1, size=(20, 3))
    with torch.no_grad():
        np.testing.assert_allclose(g.evaluate(X), net(torch.tensor(X, dtype=torch.float32)).numpy(), atol=1e-5)


def test_exported_model_needs_one_row_and_one_input():
    with pytest.raises(ModelFileError, match="batch of 4 rows"):
        checkpoint.ExportedModel(_exported_mlp(4)[1])
    m = Residual().to(F64).eval()
    ep = torch.export.export(m, (torch.zeros(1, 2, dtype=F64), torch.zeros(1, 1, dtype=F64)))
    with pytest.raises(ModelFileError, match="takes 2 inputs"):
        checkpoint.ExportedModel(ep)
