"""``nn2mip verify`` end to end: the table, the JSON summary, the saved counterexample (which the
model reproduces), --out refusing to overwrite, and the ONNX route."""

import json
import warnings

import numpy as np
import pytest
import torch

from nn2mip import cli


def _absnet():
    from tests.verification.conftest import abs_net

    return abs_net()


@pytest.fixture
def files(tmp_path, monkeypatch):
    net = _absnet()
    ep = torch.export.export(net, (torch.zeros(1, 2, dtype=torch.float64),))
    torch.export.save(ep, tmp_path / "abs.pt2")
    np.save(tmp_path / "x.npy", np.array([[0.3, -0.5], [0.9, 0.1]]))
    monkeypatch.chdir(tmp_path)
    return tmp_path, net


def run(argv, capsys):
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_verify_writes_the_table_json_and_a_counterexample_that_reproduces(files, capsys):
    d, net = files
    rc, out, err = run(["verify", "abs.pt2", "--input", "x.npy", "--epsilon", 0.2, "--out", "res"], capsys)
    assert rc == 0, err
    assert "1 verified, 1 counterexample, 0 unknown of 2" in out and "wrote res/verify.json" in out
    assert "input 0: verified" in err and "input 1: counterexample" in err  # progress on stderr
    summary = json.loads((d / "res" / "verify.json").read_text())
    assert summary["counts"] == {"verified": 1, "counterexample": 1, "unknown": 0}
    first, second = summary["inputs"]
    assert first["margin_lower"] == pytest.approx(0.3, abs=1e-6)  # 1 - 0.5 - 0.2
    assert second["counterexample_file"] == "counterexample_1.npy"
    x_adv = np.load(d / "res" / "counterexample_1.npy")
    assert np.all(np.abs(x_adv - [0.9, 0.1]) <= 0.2 + 1e-12)
    with torch.no_grad():
        logits = net(torch.as_tensor(x_adv).reshape(1, 2)).numpy()[0]
    assert logits[0] - max(logits[1:]) < 0
    # a second run into the same folder is refused before any work, then --force overwrites
    rc, _out, err = run(["verify", "abs.pt2", "--input", "x.npy", "--epsilon", 0.2, "--out", "res"], capsys)
    assert rc == 2 and "exists" in err and "--force" in err
    rc, _out, err = run(["verify", "abs.pt2", "--input", "x.npy", "--epsilon", 0.2, "--out", "res", "--force"],
                        capsys)
    assert rc == 0, err


def test_verify_target_label_and_clip(files, capsys):
    rc, out, err = run(["verify", "abs.pt2", "--input", "x.npy", "--epsilon", 0.6, "--target", 1, "--label", "0,0",
                        "--clip=-1,1", "--solver", "highs"], capsys)
    assert rc == 0, err
    # against class 1 only: 1 - |0.3| - 0.6 > 0 verified; 1 - min(0.9 + 0.6, 1) = 0 is not above 0
    assert "1 verified" in out and "counterexample" in out.splitlines()[-1]
    lines = out.splitlines()
    assert "verified" in lines[1] and "unknown" in lines[2]  # margin exactly 0: neither proof nor counterexample


def test_verify_an_onnx_model(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(_absnet().float(), (torch.zeros(1, 2),), "abs.onnx", dynamo=False, opset_version=17)
    np.save("x.npy", np.array([0.3, -0.5], dtype=np.float32))
    rc, out, err = run(["verify", "abs.onnx", "--input", "x.npy", "--epsilon", 0.7, "--out", "o"], capsys)
    assert rc == 0, err
    assert "0 verified, 1 counterexample" in out
    assert json.loads((tmp_path / "o" / "verify.json").read_text())["inputs"][0]["runtime"] == "onnxruntime"
    assert np.load(tmp_path / "o" / "counterexample_0.npy").shape == (2,)


def test_decide_prints_only_the_table_on_stdout(files, capfd):
    """CBC logs its infeasible LPs on the C stdout even when quiet; none of it reaches the table."""
    try:
        rc = cli.main(["verify", "abs.pt2", "--input", "x.npy", "--epsilon", "0.2", "--decide"])
    except SystemExit as exc:
        rc = exc.code
    out = capfd.readouterr().out
    assert rc == 0
    assert out.splitlines()[0].split()[:2] == ["input", "status"] and len(out.splitlines()) == 4, out
