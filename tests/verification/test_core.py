"""verify / certify: verified below a computable epsilon and a reproduced counterexample above it,
proven bounds below every sampled margin (soundness), exact minima, the ONNX and torch routes,
and the queries that are refused."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from nn2mip.errors import Nn2mipError, ShapeError
from nn2mip.verification import (
    COUNTEREXAMPLE,
    UNKNOWN,
    VERIFIED,
    ReferenceForward,
    VerificationError,
    margin,
    split_inputs,
    verify,
)

X0 = np.array([0.3, -0.5])  # threshold 1 - 0.5 = 0.5 against every class, 0.7 against class 1


@pytest.mark.parametrize("solver", ["cbc", "highs"])
@pytest.mark.parametrize("eps", [0.2, 0.45])
def test_below_the_threshold_is_verified_with_the_exact_minimum(absnet, solver, eps):
    res = verify(absnet, X0, eps, solver=solver, time_limit=30)
    (c,) = res.certificates
    assert c.status == VERIFIED and c.label == 0 and c.predicted == 0
    assert c.margin_lower == pytest.approx(0.5 - eps, abs=1e-6)
    assert c.margin_upper == pytest.approx(0.5 - eps, abs=1e-6) and c.exact
    assert c.margin_at_input == pytest.approx(0.5)
    assert res.counts == {VERIFIED: 1, COUNTEREXAMPLE: 0, UNKNOWN: 0}


@pytest.mark.parametrize("eps", [0.55, 0.9])
def test_above_the_threshold_a_counterexample_that_the_torch_model_reproduces(absnet, eps):
    (c,) = verify(absnet, X0, eps, time_limit=30, complete=True).certificates
    assert c.status == COUNTEREXAMPLE
    x_adv = c.counterexample
    assert np.all(np.abs(x_adv - X0) <= eps + 1e-12)  # inside the ball
    with torch.no_grad():
        logits = absnet(torch.as_tensor(x_adv).reshape(1, 2)).numpy()[0]
    assert logits[0] - max(logits[1], logits[2]) < 0  # recomputed here, independently of the library
    assert c.counterexample_margin == pytest.approx(logits[0] - max(logits[1:]))
    assert c.margin_lower == pytest.approx(0.5 - eps, abs=1e-6)  # complete: every class solved, exact
    assert c.margin_upper == pytest.approx(0.5 - eps, abs=1e-6)


def test_without_complete_the_search_stops_at_the_first_counterexample(absnet):
    (c,) = verify(absnet, X0, 0.8).certificates
    assert c.status == COUNTEREXAMPLE and len(c.classes) == 1 and math.isnan(c.margin_lower)
    assert c.classes[0].other == 2  # the runner-up at x (|x2| = 0.5 > |x1| = 0.3) first


def test_a_target_asks_only_about_that_class(absnet):
    ok, = verify(absnet, X0, 0.6, target=1).certificates  # 1 - |x1| - eps = 0.1 > 0
    bad, = verify(absnet, X0, 0.75, target=1).certificates
    assert ok.status == VERIFIED and ok.margin_lower == pytest.approx(0.1, abs=1e-6) and len(ok.classes) == 1
    assert bad.status == COUNTEREXAMPLE and bad.counterexample_margin < 0


def test_the_clip_range_cuts_the_ball(absnet):
    (c,) = verify(absnet, X0, 0.9, clip=(-0.6, 0.6)).certificates  # |x'| <= 0.6: margin >= 0.4
    assert c.status == VERIFIED and c.margin_lower == pytest.approx(0.4, abs=1e-6)


def test_a_given_label_that_the_model_gets_wrong_is_a_counterexample_at_once(absnet):
    (c,) = verify(absnet, np.array([1.5, 0.0]), 0.01, label=0).certificates  # logit1 = 1.5 > 1
    assert c.predicted == 1 and c.label == 0 and c.margin_at_input < 0 and c.status == COUNTEREXAMPLE


def test_a_batch_gives_one_certificate_each_with_labels(absnet):
    X = np.array([[0.3, -0.5], [0.0, 0.0], [0.9, 0.1]])
    res = verify(absnet, X, 0.2, label=[0, 0, 0])
    assert [c.status for c in res.certificates] == [VERIFIED, VERIFIED, COUNTEREXAMPLE]
    assert [c.index for c in res.certificates] == [0, 1, 2]
    s = res.summary()
    assert s["counts"] == {VERIFIED: 2, COUNTEREXAMPLE: 1, UNKNOWN: 0} and len(s["inputs"]) == 3
    assert "2 verified, 1 counterexample, 0 unknown of 3" in res.table()


def _random_net(seed):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 4)).double().eval()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_proven_bound_is_below_every_sampled_margin_and_exact(seed):
    """Soundness: no point of the ball has a margin below the proven bound; exactness: the MIP's
    incumbent (a point in the ball) reaches the bound."""
    net = _random_net(seed)
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, 3)
    eps = 0.3
    (c,) = verify(net, x, eps, complete=True, time_limit=60).certificates
    assert c.exact and math.isfinite(c.margin_lower)
    pts = x + rng.uniform(-eps, eps, size=(4000, 3))
    pts = np.vstack([pts, x + eps * rng.choice([-1.0, 1.0], size=(500, 3))])  # corners too
    with torch.no_grad():
        logits = net(torch.as_tensor(pts)).numpy()
    sampled = logits[:, c.label] - np.delete(logits, c.label, axis=1).max(1)
    assert sampled.min() >= c.margin_lower - 1e-6
    assert c.margin_upper == pytest.approx(c.margin_lower, rel=1e-3, abs=1e-5)
    assert sampled.min() >= c.margin_upper - 1e-6 - abs(c.margin_upper) * 1e-3


def test_the_onnx_route_rechecks_in_onnxruntime(absnet_onnx):
    import onnxruntime as ort

    ok, = verify(str(absnet_onnx), X0, 0.3).certificates
    bad, = verify(absnet_onnx, X0, 0.7).certificates
    assert ok.status == VERIFIED and ok.runtime == "onnxruntime"
    assert ok.margin_lower == pytest.approx(0.2, abs=1e-5)
    assert bad.status == COUNTEREXAMPLE
    sess = ort.InferenceSession(str(absnet_onnx), providers=["CPUExecutionProvider"])
    logits = sess.run(None, {"x": bad.counterexample.reshape(1, 2).astype(np.float32)})[0][0]
    assert logits[0] - max(logits[1:]) < 0


def test_an_exported_program_is_checked_by_torch(absnet):
    ep = torch.export.export(absnet, (torch.zeros(1, 2, dtype=torch.float64),))
    (c,) = verify(ep, X0, 0.6).certificates
    assert c.status == COUNTEREXAMPLE and c.runtime == "torch" and c.counterexample_margin < 0


def test_a_point_the_runtime_does_not_confirm_is_not_a_counterexample(absnet, monkeypatch):
    """The status rests on the reference forward pass, not on the MIP's word."""
    real = ReferenceForward.logits
    calls = []

    def lying(self, x):
        calls.append(1)
        return real(self, x) if len(calls) == 1 else np.array([10.0, 0.0, 0.0])  # the point looks safe

    monkeypatch.setattr(ReferenceForward, "logits", lying)
    (c,) = verify(absnet, X0, 0.8, complete=True).certificates
    assert c.status == UNKNOWN and c.counterexample is None and "not counted" in c.note


def test_margin_and_input_shapes():
    assert margin([3.0, 1.0, 2.5], 0) == pytest.approx(0.5)
    assert margin([3.0, 1.0, 2.5], 0, target=1) == pytest.approx(2.0)
    batch, shape = split_inputs(np.zeros((5, 1, 2, 2)), 4)
    assert batch.shape == (5, 4) and shape == (1, 2, 2)
    batch, shape = split_inputs(np.zeros((2, 2)), 4)
    assert batch.shape == (1, 4) and shape == (2, 2)


@pytest.mark.parametrize("kw,err,match", [
    ({"epsilon": 0.0}, VerificationError, r"epsilon=0.0 must be a finite number > 0"),
    ({"epsilon": -0.1}, VerificationError, r"> 0"),
    ({"epsilon": float("nan")}, VerificationError, r"finite"),
    ({"epsilon": "big"}, VerificationError, r"must be a number"),
    ({"norm": "l2"}, VerificationError, r"norm 'l2' is not supported: only 'linf'"),
    ({"x": np.array([0.1, np.nan])}, ShapeError, r"non-finite entry nan at position 1"),
    ({"x": np.zeros(3)}, ShapeError, r"shape \(3,\).*takes 2 numbers"),
    ({"x": np.zeros((0, 2))}, ShapeError, r"empty batch"),
    ({"label": 5}, VerificationError, r"label 5 is not a class.*3 outputs"),
    ({"label": 0.5}, VerificationError, r"class index"),
    ({"label": [0, 1, 2]}, VerificationError, r"3 labels for 1 inputs"),
    ({"target": 0}, VerificationError, r"target 0 is the label itself"),
    ({"clip": (1, 0)}, VerificationError, r"not a range"),
    ({"clip": (0, 1)}, VerificationError, r"entry 1 = -0.5 outside the clip range"),
    ({"time_limit": 0}, Nn2mipError, r"time_limit"),
    ({"solver": "nosuch"}, Nn2mipError, r"nosuch"),
])
def test_bad_queries_are_refused_naming_the_problem(absnet, kw, err, match):
    args = {"x": X0, "epsilon": 0.1, **kw}
    x, eps = args.pop("x"), args.pop("epsilon")
    with pytest.raises(err, match=match):
        verify(absnet, x, eps, **args)


def test_a_model_with_two_outputs_is_refused():
    class Two(nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = nn.Linear(2, 2), nn.Linear(2, 2)

        def forward(self, x):
            return self.a(x), self.b(x)

    ep = torch.export.export(Two(), (torch.zeros(1, 2),))
    with pytest.raises(ShapeError, match="one input and one output"):
        verify(ep, X0, 0.1)


@pytest.mark.parametrize("eps,status", [(0.2, VERIFIED), (0.45, VERIFIED), (0.55, COUNTEREXAMPLE)])
def test_decide_mode_settles_the_same_statuses(absnet, eps, status):
    (c,) = verify(absnet, X0, eps, decide=True, complete=True).certificates
    assert c.status == status and not c.exact
    if status == VERIFIED:  # every class proven above tol by an infeasible MIP, or by its bound
        assert all(k.bound_source == "infeasible" or k.bound > 1e-6 for k in c.classes)
        assert c.margin_lower >= 1e-6
    else:  # a feasible cut-off MIP still finds the exact minimum
        assert c.margin_upper == pytest.approx(0.5 - eps, abs=1e-6) and c.counterexample_margin < 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_decide_agrees_with_the_exact_margins_sign(seed):
    net = _random_net(seed)
    x = np.random.default_rng(seed).uniform(-1, 1, 3)
    for eps in (0.05, 0.3):
        exact, = verify(net, x, eps, complete=True).certificates
        fast, = verify(net, x, eps, decide=True).certificates
        assert fast.status == exact.status
        assert exact.status == (VERIFIED if exact.margin_lower > 1e-6 else COUNTEREXAMPLE)
