"""The digits workload: data in [0, 1], a trained MLP that beats chance, its ONNX export equal to
torch, a tiny verification run whose counterexamples reproduce, and the CNN (convolution and max
pooling through the ONNX frontend) with exact, sound margins."""

import numpy as np
import onnxruntime as ort  # the verify and onnx extras are part of dev: a missing install must fail, not skip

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


def test_the_cnn_verifies_through_onnx_with_exact_margins(tmp_path):
    """conv-relu-maxpool-dense through the ONNX frontend: the exact minimum margin over a tiny
    ball is close to the margin at the image, every sampled point of a larger ball has a margin
    at least the proven bound, and a counterexample found reproduces in onnxruntime."""
    from nn2mip.verification import verify

    model = vd.make_model("cnn")
    path = vd.export_onnx(model, tmp_path / "cnn.onnx", "cnn")
    X_train, y_train, X_test, y_test = vd.load_data()
    x = X_test[:1].reshape(1, 1, 8, 8).astype(np.float32)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    tiny = verify(str(path), x, 1e-4, clip=(0, 1), time_limit=30).certificates[0]
    assert tiny.exact, tiny.note
    if tiny.margin_at_input > 0.05:  # a margin the 1e-4 ball cannot close
        assert tiny.status == "verified"
    assert tiny.margin_lower <= tiny.margin_at_input + 1e-6
    assert tiny.margin_at_input - tiny.margin_lower < 0.05  # a 1e-4 ball moves the logits little
    big = verify(str(path), x, 0.05, clip=(0, 1), time_limit=20).certificates[0]
    assert big.status in ("verified", "counterexample", "unknown")
    rng = np.random.default_rng(0)
    pts = np.clip(x + rng.uniform(-0.05, 0.05, size=(500, 1, 8, 8)), 0, 1).astype(np.float32)
    logits = sess.run(None, {"image": pts})[0]
    lab = big.label
    others = np.delete(logits, lab, axis=1)
    sampled = (logits[:, lab] - others.max(1)).min()
    if np.isfinite(big.margin_lower):  # a proven bound lies below every sampled margin
        assert big.margin_lower <= sampled + 1e-4
    if big.status == "verified":
        assert sampled > 0
    if big.status == "counterexample":
        got = sess.run(None, {"image": big.counterexample.reshape(1, 1, 8, 8).astype(np.float32)})[0][0]
        assert got[lab] - np.delete(got, lab).max() < 0
