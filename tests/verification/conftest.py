"""Small classifiers with known answers, built by hand."""

import warnings

import pytest
import torch
from torch import nn


def abs_net() -> nn.Sequential:
    """logits(x) = (1, |x1|, |x2|) through four ReLUs: at x = (a, b) the margin of class 0 over the
    l-inf ball of radius eps is 1 - max(|a|, |b|) - eps (unclipped), so it is robust exactly for
    eps < 1 - max(|a|, |b|); against class 1 alone the threshold is 1 - |a|."""
    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 3)).double()
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 0], [-1, 0], [0, 1], [0, -1]]))
        net[0].bias.zero_()
        net[2].weight.copy_(torch.tensor([[0.0, 0, 0, 0], [1, 1, 0, 0], [0, 0, 1, 1]]))
        net[2].bias.copy_(torch.tensor([1.0, 0, 0]))
    return net.eval()


@pytest.fixture
def absnet():
    return abs_net()


@pytest.fixture(scope="module")
def absnet_onnx(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "absnet.onnx"
    net = abs_net().float()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter's notice
        torch.onnx.export(net, (torch.zeros(1, 2),), str(path), input_names=["x"], output_names=["logits"],
                          opset_version=17, dynamo=False)
    return path
