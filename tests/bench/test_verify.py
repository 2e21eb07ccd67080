"""bench/verify.py's OMLT route answers the same questions as nn2mip's: equal minimum margins
on the same ONNX model and ball, and the same statuses with the decide row."""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

pytest.importorskip("omlt", reason="the OMLT comparison needs the bench extra (omlt, pyomo)")

from nn2mip.verification import ReferenceForward, ball, certify  # noqa: E402
from nn2mip.verification.core import Nn2mipMargins  # noqa: E402

BENCH = Path(__file__).resolve().parents[2] / "bench" / "verify.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_verify", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def onnx_net(tmp_path_factory):
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 3)).eval()
    path = tmp_path_factory.mktemp("bench") / "net.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(net, (torch.zeros(1, 4),), str(path), dynamo=False, opset_version=17,
                          input_names=["x"], output_names=["y"], dynamic_axes={"x": {0: "b"}, "y": {0: "b"}})
    return path


@pytest.mark.parametrize("eps", [0.05, 0.4])
def test_omlt_and_nn2mip_find_the_same_minimum_margins(bench, onnx_net, eps):
    x = np.random.default_rng(0).uniform(0.2, 0.8, 4)
    lo, hi = ball(x, eps, (0.0, 1.0))
    omlt, ours = bench.OmltMargins(onnx_net, lo, hi), Nn2mipMargins(str(onnx_net), lo, hi, solver="highs")
    for label, other in ((0, 1), (0, 2), (1, 2)):
        a, b = omlt.solve(label, other, 30), ours.solve(label, other, 30)
        assert a.status == b.status == "optimal"
        assert a.value == pytest.approx(b.value, abs=1e-5)
        assert np.all(a.x >= lo - 1e-7) and np.all(a.x <= hi + 1e-7)


@pytest.mark.parametrize("decide", [False, True])
def test_the_routes_give_the_same_statuses(bench, onnx_net, decide):
    forward = ReferenceForward(str(onnx_net))
    rng = np.random.default_rng(1)
    for x in rng.uniform(0.2, 0.8, size=(3, 4)):
        for eps in (0.02, 0.3):
            lo, hi = ball(x, eps, (0.0, 1.0))
            got = [certify(m, forward, x, lo, hi, epsilon=eps, time_limit=30, decide=decide).status
                   for m in (bench.OmltMargins(onnx_net, lo, hi), Nn2mipMargins(str(onnx_net), lo, hi))]
            assert got[0] == got[1] != "unknown"
