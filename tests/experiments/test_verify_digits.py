"""The digits workload: data in [0, 1], a trained MLP that beats chance, its ONNX export equal to
torch, a tiny verification run whose counterexamples reproduce, and the CNN refused by the ONNX
frontend with its 'not supported' message until convolutions are lowered."""

import numpy as np
import pytest

pytest.importorskip("sklearn", reason="the digits ship with scikit-learn (the verify extra)")
ort = pytest.importorskip("onnxruntime", reason="the export is checked with onnxruntime (the onnx extra)")

from nn2mip.experiments import verify_digits as vd  # noqa: E402


def test_the_data_are_flat_pixels_in_the_unit_range():
    X_train, y_train, X_test, y_test = vd.load_data()
    assert X_train.shape[1] == 64 and X_test.shape[1] == 64 and len(X_train) + len(X_test) == 1797
    assert X_train.min() >= 0 and X_train.max() <= 1 and set(np.unique(y_test)) == set(range(10))


def test_train_export_and_verify_a_few_images(tmp_path):
    made = vd.build(tmp_path, "mlp", epochs=5)
    assert made["test_accuracy"] > 0.8  # chance is 0.1
    sess = ort.InferenceSession(made["model"], providers=["CPUExecutionProvider"])
    import torch

    X = made["X_test"][:8]
    with torch.no_grad():
        ref = made["torch"](torch.as_tensor(X)).numpy()
    got = sess.run(None, {"image": X.astype(np.float32)})[0]
    np.testing.assert_allclose(got, ref, atol=1e-5)
    summary = vd.run(tmp_path, "mlp", n_images=2, epsilons=(0.01, 0.3), time_limit=20, epochs=5, force=True,
                    log=lambda m: None)
    small, large = summary["runs"]
    assert small["counts"]["verified"] >= 1  # 1 % of the pixel range: robust for a trained model
    assert large["counts"]["counterexample"] >= 1  # 30 %: some image falls
    for entry in small["inputs"] + large["inputs"]:
        if entry["status"] == "counterexample":
            assert entry["counterexample_margin"] < 0 and entry["runtime"] == "onnxruntime"


def test_the_cnn_is_refused_by_the_onnx_frontend_until_convolutions_are_lowered(tmp_path):
    from nn2mip.errors import UnsupportedModelError
    from nn2mip.verification import verify

    model = vd.make_model("cnn")
    path = vd.export_onnx(model, tmp_path / "cnn.onnx", "cnn")
    x = np.zeros((1, 8, 8), dtype=np.float32)
    try:
        res = verify(str(path), x, 0.01, clip=(0, 1), time_limit=10)
    except UnsupportedModelError as exc:
        assert "Conv" in str(exc) and "not" in str(exc)
    else:  # convolutions lowered: the CNN verifies like the MLP
        assert len(res.certificates) == 1
