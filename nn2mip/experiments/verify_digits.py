"""The digits verification workload: a small classifier on scikit-learn's bundled 8x8 digits
(``sklearn.datasets.load_digits``: no download), exported to ONNX with torch's exporter, and
certified on test images at several epsilons by :func:`nn2mip.verification.verify`.

Pixels are scaled to [0, 1] (the digits are 0..16), so an epsilon is a fraction of the pixel
range and the ball is clipped to [0, 1]. Architectures (:data:`ARCHS`): ``mlp`` (64-32-32-10
ReLU) and ``cnn`` (conv 3x3 x8 - relu - max pool 2 - dense 32 - relu - dense 10; convolution
and max pooling lower to sparse affine rows and exact ``max`` nodes).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

ARCHS = ("mlp", "cnn")
EPSILONS = (0.01, 0.02, 0.05)


def load_data(seed: int = 0, test_fraction: float = 0.25):
    """``(X_train, y_train, X_test, y_test)``: flat 64-pixel images in [0, 1] and their digits."""
    try:
        from sklearn.datasets import load_digits
    except ImportError:
        from nn2mip.errors import Nn2mipError

        raise Nn2mipError("the digits example needs scikit-learn: pip install 'nn2mip[verify]'") from None
    digits = load_digits()
    X = (digits.data / 16.0).astype(np.float32)
    y = digits.target.astype(np.int64)
    order = np.random.default_rng(seed).permutation(len(X))
    n_test = int(round(test_fraction * len(X)))
    test, train = order[:n_test], order[n_test:]
    return X[train], y[train], X[test], y[test]


def make_model(arch: str = "mlp", seed: int = 0):
    """A torch classifier of 8x8 digits with 10 logits; ``mlp`` reads flat (64,) images, ``cnn``
    reads (1, 8, 8) images."""
    import torch
    from torch import nn

    from nn2mip.errors import Nn2mipError

    torch.manual_seed(seed)
    if arch == "mlp":
        return nn.Sequential(nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU(), nn.Linear(32, 10))
    if arch == "cnn":
        # no padding: OMLT's ONNX reader refuses padded convolutions, and the benchmark reads one file
        return nn.Sequential(nn.Conv2d(1, 8, 3), nn.ReLU(), nn.MaxPool2d(2), nn.Flatten(),
                             nn.Linear(8 * 3 * 3, 32), nn.ReLU(), nn.Linear(32, 10))
    raise Nn2mipError(f"unknown architecture {arch!r}; use one of {', '.join(ARCHS)}")


def input_shape(arch: str) -> tuple:
    """The shape of one image as the architecture reads it."""
    return (64,) if arch == "mlp" else (1, 8, 8)


def train(model, X, y, arch: str = "mlp", epochs: int = 60, lr: float = 3e-3, seed: int = 0) -> dict:
    """Full-batch-free Adam on cross-entropy (a few seconds on a CPU); returns ``{"seconds", "loss"}``."""
    import torch

    torch.manual_seed(seed)
    Xt = torch.as_tensor(X).reshape(-1, *input_shape(arch))
    yt = torch.as_tensor(y)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    t0, loss = time.perf_counter(), None
    gen = torch.Generator().manual_seed(seed)
    model.train()
    for _ in range(epochs):
        for idx in torch.randperm(len(Xt), generator=gen).split(64):
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(model(Xt[idx]), yt[idx])
            loss.backward()
            opt.step()
    model.eval()
    return {"seconds": time.perf_counter() - t0, "loss": float(loss.detach())}


def accuracy(model, X, y, arch: str = "mlp") -> float:
    """Test accuracy of the torch model."""
    import torch

    with torch.no_grad():
        pred = model(torch.as_tensor(X).reshape(-1, *input_shape(arch))).argmax(1).numpy()
    return float((pred == y).mean())


def export_onnx(model, path, arch: str = "mlp", force: bool = False) -> Path:
    """Export with torch's ONNX exporter (the TorchScript route, opset 17, a dynamic batch axis) to
    exactly ``path``."""
    import torch

    from nn2mip.fileio import atomic_path

    dummy = torch.zeros(1, *input_shape(arch))
    with atomic_path(path, force=force) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter's notice
        torch.onnx.export(model, (dummy,), str(tmp), input_names=["image"], output_names=["logits"],
                          dynamic_axes={"image": {0: "batch"}, "logits": {0: "batch"}}, opset_version=17, dynamo=False)
    return Path(path)


def build(out_dir, arch: str = "mlp", seed: int = 0, epochs: int = 60, force: bool = False) -> dict:
    """Train and export the digits model into ``out_dir/digits_<arch>.onnx``; the test images go
    to ``out_dir/test_images.npy`` / ``test_labels.npy``. Returns what was made and the accuracy."""
    from nn2mip.fileio import atomic_path

    out_dir = Path(out_dir)
    X_train, y_train, X_test, y_test = load_data(seed)
    model = make_model(arch, seed)
    report = train(model, X_train, y_train, arch, epochs=epochs, seed=seed)
    path = export_onnx(model, out_dir / f"digits_{arch}.onnx", arch, force=force)
    for name, arr in (("test_images.npy", X_test.reshape(-1, *input_shape(arch))), ("test_labels.npy", y_test)):
        with atomic_path(out_dir / name, force=force) as tmp:
            np.save(tmp, arr)
    return {"model": str(path), "torch": model, "arch": arch, "train_seconds": report["seconds"],
            "test_accuracy": accuracy(model, X_test, y_test, arch), "X_test": X_test, "y_test": y_test}


def run(out_dir, arch: str = "mlp", n_images: int = 50, epsilons=EPSILONS, time_limit: float = 60.0,
        solver: str = "cbc", seed: int = 0, epochs: int = 60, force: bool = False, log=print) -> dict:
    """Train, export, then verify the first ``n_images`` test images (their true labels) at each
    epsilon; counterexamples are re-checked by onnxruntime. Returns the JSON-ready summary."""
    from nn2mip.verification import verify

    made = build(out_dir, arch, seed=seed, epochs=epochs, force=force)
    log(f"trained {arch} in {made['train_seconds']:.1f} s, test accuracy {made['test_accuracy']:.3f}; "
        f"exported {made['model']}")
    X = made["X_test"][:n_images].reshape(-1, *input_shape(arch))
    y = made["y_test"][:n_images]
    runs = []
    for eps in epsilons:
        res = verify(made["model"], X, eps, label=y, clip=(0.0, 1.0), time_limit=time_limit, solver=solver)
        n = res.counts
        log(f"eps {eps:g}: {n['verified']} verified, {n['counterexample']} counterexample, {n['unknown']} unknown "
            f"(build {sum(c.build_seconds for c in res.certificates):.1f} s, solve "
            f"{sum(c.solve_seconds for c in res.certificates):.1f} s)")
        runs.append(res.summary())
    return {"arch": arch, "model": made["model"], "test_accuracy": made["test_accuracy"],
            "train_seconds": made["train_seconds"], "n_images": int(len(X)), "solver": solver, "runs": runs}
